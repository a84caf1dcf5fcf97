//! The Cayley map of SE(3) and SO(3) (2.10) and its closed-form relation to exp/log (2.11), (2.12).
//!
//! The SO(3) Cayley map used here is `R(η) = (I − η̂)⁻¹(I + η̂) = I + 2(η̂ + η̂²)/(1 + ‖η‖²)`,
//! where `η` is the (Gibbs/Rodrigues) parameter `η = tan(θ/2)·u` of the rotation by `θ` rad about
//! the unit axis `u`. It is total on ℝ³; its inverse fails at half turns (`tr R = −1`).

use nalgebra::{Matrix3, Vector3};

use super::so3::hat3;

/// Errors of the Lie-group maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LieError {
    /// The rotation is a half turn or too close to one (`1 + tr R ≤` [`CAY_SINGULAR_TOL`]), where
    /// the Cayley parameter is unbounded, or the requested map is singular at the input.
    Singular,
    /// An input (or an intermediate result) is not finite.
    NonFinite,
}

impl core::fmt::Display for LieError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LieError::Singular => {
                f.write_str("rotation at or too close to a half turn (tr R = -1)")
            }
            LieError::NonFinite => f.write_str("non-finite value"),
        }
    }
}

/// The SO(3) Cayley map (2.10) in Rodrigues-parameter form:
/// `R(η) = (I − η̂)⁻¹(I + η̂) = I + 2(η̂ + η̂²)/(1 + ‖η‖²)`.
///
/// `eta` is dimensionless (`tan(θ/2)` times the unit axis). Total on finite inputs: for very
/// large `‖η‖` the formula is evaluated with the unit axis so nothing overflows, and the result
/// tends to the half turn about `η/‖η‖`.
pub fn cay_so3(eta: &Vector3<f64>) -> Matrix3<f64> {
    let n2 = eta.norm_squared();
    if n2 <= 1.0 {
        let h = hat3(eta);
        Matrix3::identity() + (h + h * h) * (2.0 / (1.0 + n2))
    } else {
        // ‖η‖ > 1: factor out the norm, 2η̂/(1+n²) = c1·û, 2η̂²/(1+n²) = c2·û².
        let m = eta.amax();
        let um = eta / m;
        let n = m * um.norm();
        let u = um / um.norm();
        let h = hat3(&u);
        let c1 = 2.0 / (n + 1.0 / n);
        let c2 = 2.0 / (1.0 + 1.0 / (n * n));
        Matrix3::identity() + h * c1 + h * h * c2
    }
}

/// `R(η)ᵀ c` and its Jacobian `∂(R(η)ᵀ c)/∂η` (3×3), with `R = ` [`cay_so3`].
///
/// Used to rotate a world-frame vector `c` (e.g. gravity) into the body frame of the attitude
/// whose Cayley parameter is `η`. With `s = 1 + ‖η‖²` and `h = c × η + η(ηᵀc) − ‖η‖² c`,
/// `R(η)ᵀ c = c + 2h/s` and
/// `∂/∂η = (2/s)(ĉ + (ηᵀc) I + η cᵀ − 2 c ηᵀ) − (4/s²) h ηᵀ`.
pub fn cay_so3_transpose_act(eta: &Vector3<f64>, c: &Vector3<f64>) -> (Vector3<f64>, Matrix3<f64>) {
    let n2 = eta.norm_squared();
    let s = 1.0 + n2;
    let ec = eta.dot(c);
    let h = c.cross(eta) + eta * ec - c * n2;
    let y = c + h * (2.0 / s);
    let dh = hat3(c) + Matrix3::identity() * ec + eta * c.transpose() - c * eta.transpose() * 2.0;
    let jac = dh * (2.0 / s) - h * eta.transpose() * (4.0 / (s * s));
    (y, jac)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-r..r, -r..r, -r..r).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    }

    /// Direct (I − η̂)⁻¹(I + η̂) with a numeric inverse.
    fn cay_so3_direct(eta: &Vector3<f64>) -> Matrix3<f64> {
        let h = hat3(eta);
        (Matrix3::identity() - h).try_inverse().unwrap() * (Matrix3::identity() + h)
    }

    #[test]
    fn cay_so3_at_zero_is_identity() {
        assert_eq!(cay_so3(&Vector3::zeros()), Matrix3::identity());
    }

    #[test]
    fn cay_so3_is_rotation_by_twice_atan() {
        // η = tan(θ/2) ẑ is the rotation by θ about z.
        for &th in &[0.1, 1.0, 2.5, 3.0] {
            let eta = Vector3::new(0.0, 0.0, libm::tan(th / 2.0));
            assert!((cay_so3(&eta) - super::super::so3::rot_z(th)).norm() < 1e-14);
        }
    }

    #[test]
    fn cay_so3_huge_parameter_is_finite_half_turn() {
        let eta = Vector3::new(0.0, 1e200, 0.0);
        let r = cay_so3(&eta);
        assert!(r.iter().all(|x| x.is_finite()));
        let half = super::super::so3::rot_y(core::f64::consts::PI);
        assert!((r - half).norm() < 1e-12);
    }

    proptest! {
        #[test]
        fn cay_so3_equals_direct_formula(eta in v3(5.0)) {
            let r = cay_so3(&eta);
            prop_assert!((r - cay_so3_direct(&eta)).norm() < 1e-12);
            prop_assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-13);
            prop_assert!((r.determinant() - 1.0).abs() < 1e-13);
        }

        #[test]
        fn transpose_act_value_and_jacobian(eta in v3(3.0), c in v3(10.0)) {
            let (y, jac) = cay_so3_transpose_act(&eta, &c);
            prop_assert!((y - cay_so3(&eta).transpose() * c).norm() < 1e-12);
            let d = 1e-6;
            for k in 0..3 {
                let mut ep = eta;
                let mut em = eta;
                ep[k] += d;
                em[k] -= d;
                let fd = (cay_so3_transpose_act(&ep, &c).0 - cay_so3_transpose_act(&em, &c).0)
                    / (2.0 * d);
                prop_assert!((fd - jac.column(k)).norm() < 1e-7 * (1.0 + c.norm()),
                    "column {}: fd {:?} analytic {:?}", k, fd, jac.column(k));
            }
        }
    }
}
