//! The Cayley map of SE(3) and SO(3) (2.10) and its closed-form relation to exp/log (2.11), (2.12).
//!
//! The SO(3) Cayley map used here is `R(η) = (I − η̂)⁻¹(I + η̂) = I + 2(η̂ + η̂²)/(1 + ‖η‖²)`,
//! where `η` is the (Gibbs/Rodrigues) parameter `η = tan(θ/2)·u` of the rotation by `θ` rad about
//! the unit axis `u`. It is total on ℝ³; its inverse fails at half turns (`tr R = −1`).

use nalgebra::{Matrix3, Vector3, Vector6};

use super::se3::{one_minus_alpha_over_sq, Se3};
use super::so3::{hat3, vee3, SMALL_ANGLE};

/// Half-turn threshold of the Cayley parameter: a rotation counts as singular when
/// `1 + tr R ≤ CAY_SINGULAR_TOL`. `1 + tr R = 4cos²(θ/2)` lies in `[0, 4]`, so this is `2.5e-10`
/// relative to its range; it rejects rotations within about `3.2e-5` rad of a half turn, where
/// `‖η⊙‖ = |tan(θ/2)|` would exceed about `6.3e4`. The same test, written as `4cos²(θ/2)`, guards
/// the exp-coordinate maps [`exp_to_cay`] and [`cay_a_matrix`].
pub const CAY_SINGULAR_TOL: f64 = 1e-9;

/// Errors of the Lie-group maps (Cayley inverse, exp→Cayley conversion, projection onto SO(3)).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LieError {
    /// The rotation is a half turn or too close to one (`1 + tr R ≤` [`CAY_SINGULAR_TOL`]), where
    /// the Cayley parameter is unbounded, or the requested map is otherwise singular at the input
    /// (see each function).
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

/// The inverse SO(3) Cayley map (2.10): the Rodrigues parameter
/// `η = vee((R + I)⁻¹(R − I)) = vee(R − Rᵀ)/(1 + tr R)` (`= tan(θ/2)·u`).
///
/// `r` is assumed to be a rotation; only its skew part and trace are read.
/// Errors: [`LieError::NonFinite`] for a non-finite entry, [`LieError::Singular`] when
/// `1 + tr R ≤` [`CAY_SINGULAR_TOL`] (a half turn or too close to one).
pub fn cay_inv_so3(r: &Matrix3<f64>) -> Result<Vector3<f64>, LieError> {
    if !r.iter().all(|x| x.is_finite()) {
        return Err(LieError::NonFinite);
    }
    let d = 1.0 + r.trace();
    if d <= CAY_SINGULAR_TOL {
        return Err(LieError::Singular);
    }
    Ok(vee3(r) * (2.0 / d))
}

/// The SE(3) Cayley map (2.10), `Cay(ψ̂⊙) = (I − ψ̂⊙)⁻¹(I + ψ̂⊙)`, in closed form:
/// `R = ` [`cay_so3`]`(η⊙)`, `p = (R + I) ξ⊙` (equal to `2(I − η̂⊙)⁻¹ ξ⊙`).
///
/// `psi_c = [ξ⊙; η⊙]` is the Cayley parameter (ξ⊙ in metres, η⊙ dimensionless). Total on finite
/// inputs.
pub fn cay(psi_c: &Vector6<f64>) -> Se3 {
    let xi: Vector3<f64> = psi_c.fixed_rows::<3>(0).into_owned();
    let eta: Vector3<f64> = psi_c.fixed_rows::<3>(3).into_owned();
    let rot = cay_so3(&eta);
    Se3 {
        rot,
        pos: rot * xi + xi,
    }
}

/// The inverse SE(3) Cayley map (2.10), `Cay⁻¹(g) = (g + I)⁻¹(g − I)`, in closed form:
/// `η⊙ = ` [`cay_inv_so3`]`(R)`, `ξ⊙ = (R + I)⁻¹ p = (p − η⊙ × p)/2`.
///
/// Assumes `g.rot` is a rotation. Errors as [`cay_inv_so3`]: singular at and near half turns.
pub fn cay_inv(g: &Se3) -> Result<Vector6<f64>, LieError> {
    if !g.pos.iter().all(|x| x.is_finite()) {
        return Err(LieError::NonFinite);
    }
    let eta = cay_inv_so3(&g.rot)?;
    let xi = (g.pos - eta.cross(&g.pos)) * 0.5;
    Ok(Vector6::new(xi.x, xi.y, xi.z, eta.x, eta.y, eta.z))
}

impl Se3 {
    /// The Cayley map (2.10); see [`cay`].
    pub fn cay(psi_c: &Vector6<f64>) -> Se3 {
        cay(psi_c)
    }

    /// The inverse Cayley map (2.10); see [`cay_inv`].
    pub fn cay_inv(&self) -> Result<Vector6<f64>, LieError> {
        cay_inv(self)
    }
}

/// `tan(θ/2)/θ`, exact at `θ = 0` (no cancellation in the closed form; the series only avoids
/// 0/0). Caller guarantees `cos(θ/2) ≠ 0`.
fn tan_half_over(th: f64) -> f64 {
    if th < 1e-3 {
        let t2 = th * th;
        0.5 + t2 * (1.0 / 24.0 + t2 / 240.0)
    } else {
        libm::tan(0.5 * th) / th
    }
}

/// `k(θ) = (1/2 − tan(θ/2)/θ)/θ²`, so that `A(η) = I/2 + k η̂²`; `−1/24` at `θ = 0`.
fn a_matrix_k(th: f64) -> f64 {
    if th < SMALL_ANGLE {
        let t2 = th * th;
        -(1.0 / 24.0
            + t2 * (1.0 / 240.0
                + t2 * (17.0 / 40320.0 + t2 * (31.0 / 725_760.0 + t2 * 691.0 / 159_667_200.0))))
    } else {
        (0.5 - libm::tan(0.5 * th) / th) / (th * th)
    }
}

/// Checks a rotation vector (rad) for the Cayley half-turn singularity: `Err(Singular)` when
/// `1 + tr exp(η̂) = 4cos²(θ/2) ≤` [`CAY_SINGULAR_TOL`]. Returns `θ = ‖η‖`.
fn check_exp_coords(eta: &Vector3<f64>) -> Result<f64, LieError> {
    if !eta.iter().all(|x| x.is_finite()) {
        return Err(LieError::NonFinite);
    }
    let th = eta.norm();
    if !th.is_finite() {
        return Err(LieError::NonFinite);
    }
    let c = libm::cos(0.5 * th);
    if 4.0 * c * c <= CAY_SINGULAR_TOL {
        return Err(LieError::Singular);
    }
    Ok(th)
}

/// The matrix `A(η)` of (2.11), `ξ⊙ = A(η) ξ`:
/// `A = ηηᵀ/(2θ²) − (tan(θ/2)/θ) η̂²/θ² = I/2 + ((1/2 − tan(θ/2)/θ)/θ²) η̂²`, `θ = ‖η‖` (rad).
///
/// `A(0) = I/2` (the series is used below [`SMALL_ANGLE`]). It is symmetric with eigenvalue
/// `1/2` along `η` and `tan(θ/2)/θ` across it. Errors: [`LieError::Singular`] where the
/// rotation `exp(η̂)` is a half turn or too close (see [`CAY_SINGULAR_TOL`]), where `A` is
/// unbounded; [`LieError::NonFinite`] for non-finite input.
pub fn cay_a_matrix(eta: &Vector3<f64>) -> Result<Matrix3<f64>, LieError> {
    let th = check_exp_coords(eta)?;
    let h = hat3(eta);
    Ok(Matrix3::identity() * 0.5 + h * h * a_matrix_k(th))
}

/// The inverse `A(η)⁻¹ = 2I + (2(1 − α(θ))/θ²) η̂²` of [`cay_a_matrix`], `α(y) = (y/2)cot(y/2)`:
/// eigenvalue `2` along `η` and `θ cot(θ/2)` across it. Series below [`SMALL_ANGLE`]
/// (`A(0)⁻¹ = 2I`).
///
/// Finite at `θ = π` (where `A` itself is unbounded; there `A⁻¹ = 2ηηᵀ/π²`, rank one). Errors:
/// [`LieError::Singular`] when `θ > π` and `4sin²(θ/2) ≤` [`CAY_SINGULAR_TOL`] (θ a nonzero
/// multiple of 2π, where `A` is not invertible); [`LieError::NonFinite`] for non-finite input.
pub fn cay_a_matrix_inv(eta: &Vector3<f64>) -> Result<Matrix3<f64>, LieError> {
    if !eta.iter().all(|x| x.is_finite()) {
        return Err(LieError::NonFinite);
    }
    let th = eta.norm();
    if !th.is_finite() {
        return Err(LieError::NonFinite);
    }
    let s = libm::sin(0.5 * th);
    if th > core::f64::consts::PI && 4.0 * s * s <= CAY_SINGULAR_TOL {
        return Err(LieError::Singular);
    }
    let h = hat3(eta);
    Ok(Matrix3::identity() * 2.0 + h * h * (2.0 * one_minus_alpha_over_sq(th)))
}

/// Exponential coordinates to Cayley parameter, `ψ ↦ ψ⊙ = Cay⁻¹(exp(ψ̂))∨`, in the closed form
/// (2.11), (2.12): `ξ⊙ = A(η) ξ`, `η⊙ = (tan(θ/2)/θ) η`, `θ = ‖η‖`; `ψ⊙ = [ξ/2; 0]` at `η = 0`.
///
/// `psi = [ξ; η]` (m, rad). Any `θ` is accepted (for `θ > π` the result is that of the
/// equivalent rotation). Errors: [`LieError::Singular`] when `exp(η̂)` is at or too close to a
/// half turn (`4cos²(θ/2) ≤` [`CAY_SINGULAR_TOL`]), [`LieError::NonFinite`] for non-finite
/// input.
pub fn exp_to_cay(psi: &Vector6<f64>) -> Result<Vector6<f64>, LieError> {
    let xi: Vector3<f64> = psi.fixed_rows::<3>(0).into_owned();
    let eta: Vector3<f64> = psi.fixed_rows::<3>(3).into_owned();
    if !xi.iter().all(|x| x.is_finite()) {
        return Err(LieError::NonFinite);
    }
    let th = check_exp_coords(&eta)?;
    let h = hat3(&eta);
    let xi_c = xi * 0.5 + h * (h * xi) * a_matrix_k(th);
    let eta_c = eta * tan_half_over(th);
    let out = Vector6::new(xi_c.x, xi_c.y, xi_c.z, eta_c.x, eta_c.y, eta_c.z);
    if out.iter().all(|x| x.is_finite()) {
        Ok(out)
    } else {
        Err(LieError::NonFinite)
    }
}

/// Cayley parameter to exponential coordinates, `ψ⊙ ↦ ψ = log(Cay(ψ̂⊙))∨`, the inverse of
/// [`exp_to_cay`]: with `n = ‖η⊙‖`, `θ = 2 atan(n) ∈ [0, π)`, `η = (θ/n) η⊙` and
/// `ξ = A(η)⁻¹ ξ⊙ = (θ/n) ξ⊙ + (2 − θ/n) u uᵀ ξ⊙` (`u = η⊙/n`).
///
/// Total: every finite input gives a finite output (large `n` is handled with the unit axis,
/// small `n` with series), and the rotation angle of the result is below `π`, so this is the
/// principal logarithm of `Cay(ψ̂⊙)`.
pub fn cay_to_exp(psi_c: &Vector6<f64>) -> Vector6<f64> {
    let xi_c: Vector3<f64> = psi_c.fixed_rows::<3>(0).into_owned();
    let eta_c: Vector3<f64> = psi_c.fixed_rows::<3>(3).into_owned();
    let m = eta_c.amax();
    let (eta, xi) = if m == 0.0 {
        (Vector3::zeros(), xi_c * 2.0)
    } else {
        let um = eta_c / m;
        let n = m * um.norm();
        if n < 1e-3 {
            let n2 = n * n;
            // θ/n = 2atan(n)/n and (2 − θ/n)/n², both by series.
            let q = 2.0 * (1.0 - n2 * (1.0 / 3.0 - n2 * (1.0 / 5.0 - n2 / 7.0)));
            let w = 2.0 * (1.0 / 3.0 - n2 * (1.0 / 5.0 - n2 * (1.0 / 7.0 - n2 / 9.0)));
            (eta_c * q, xi_c * q + eta_c * (eta_c.dot(&xi_c) * w))
        } else {
            let u = um / um.norm();
            let th = 2.0 * libm::atan(n);
            let q = th / n;
            (u * th, xi_c * q + u * (u.dot(&xi_c) * (2.0 - q)))
        }
    };
    Vector6::new(xi.x, xi.y, xi.z, eta.x, eta.y, eta.z)
}

#[cfg(test)]
mod tests {
    use super::super::se3::hat6;
    use super::super::so3::{is_rotation, rot_x};
    use super::*;
    use core::f64::consts::PI;
    use nalgebra::Matrix4;
    use proptest::prelude::*;

    fn six(x: Vector3<f64>, e: Vector3<f64>) -> Vector6<f64> {
        Vector6::new(x.x, x.y, x.z, e.x, e.y, e.z)
    }

    fn top(v: &Vector6<f64>) -> Vector3<f64> {
        v.fixed_rows::<3>(0).into_owned()
    }

    fn bottom(v: &Vector6<f64>) -> Vector3<f64> {
        v.fixed_rows::<3>(3).into_owned()
    }

    /// Rotation vector with angle in `[lo, hi)` rad.
    fn rotvec(lo: f64, hi: f64) -> impl Strategy<Value = Vector3<f64>> {
        (v3(1.0), lo..hi).prop_map(|(w, th)| {
            let n = w.norm();
            let u = if n > 1e-3 { w / n } else { Vector3::y() };
            u * th
        })
    }

    /// ψ = [ξ; η] with ‖ξ‖∞ < 5 m and rotation angle in `[lo, hi)`.
    fn psi(lo: f64, hi: f64) -> impl Strategy<Value = Vector6<f64>> {
        (v3(5.0), rotvec(lo, hi)).prop_map(|(x, e)| six(x, e))
    }

    /// Cayley parameter with ‖η⊙‖ spread over many decades.
    fn psi_c(max_lg: f64) -> impl Strategy<Value = Vector6<f64>> {
        (v3(5.0), v3(1.0), -6.0..max_lg).prop_map(|(x, e, lg)| six(x, e * libm::pow(10.0, lg)))
    }

    /// Direct (I − ψ̂)⁻¹(I + ψ̂) with a numeric 4×4 inverse.
    fn cay_direct(p: &Vector6<f64>) -> Matrix4<f64> {
        let h = hat6(p);
        (Matrix4::identity() - h).try_inverse().unwrap() * (Matrix4::identity() + h)
    }

    /// Direct (g + I)⁻¹(g − I) with a numeric 4×4 inverse.
    fn cay_inv_direct(g: &Se3) -> Vector6<f64> {
        let m = g.to_matrix4();
        let x = (m + Matrix4::identity()).try_inverse().unwrap() * (m - Matrix4::identity());
        super::super::se3::vee6(&x)
    }

    /// A(η) as printed in (2.11), valid for η ≠ 0.
    fn a_printed(eta: &Vector3<f64>) -> Matrix3<f64> {
        let th = eta.norm();
        let h = hat3(eta);
        eta * eta.transpose() / (2.0 * th * th) - h * h * (libm::tan(th / 2.0) / (th * th * th))
    }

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

    #[test]
    fn small_angle_conversions_match_series() {
        let xi = Vector3::new(1.0, -0.5, 2.0);
        let u = Vector3::new(0.2, 0.9, -0.4).normalize();
        for &th in &[0.0, 1e-9, 1e-5, 1e-3, 0.05] {
            let eta = u * th;
            let h = hat3(&eta);
            let t2 = th * th;
            // A = I/2 − η̂²/24 − θ²η̂²/240 + O(θ⁶), tan(θ/2)/θ = 1/2 + θ²/24 + θ⁴/240 + O(θ⁶).
            let a_series = Matrix3::identity() * 0.5 - h * h * (1.0 / 24.0 + t2 / 240.0);
            let a = cay_a_matrix(&eta).unwrap();
            assert!(
                (a - a_series).norm() < 1e-3 * t2 * t2 * t2 + 1e-16,
                "th {th}"
            );
            let ainv = cay_a_matrix_inv(&eta).unwrap();
            assert!((a * ainv - Matrix3::identity()).norm() < 1e-15, "th {th}");
            let pc = exp_to_cay(&six(xi, eta)).unwrap();
            assert!(pc.iter().all(|x| x.is_finite()));
            let eta_c = eta * (0.5 + t2 / 24.0 + t2 * t2 / 240.0);
            assert!((bottom(&pc) - eta_c).norm() < 1e-16 + 1e-3 * t2 * t2 * t2 * th);
            assert!((top(&pc) - a_series * xi).norm() < 1e-15 + 1e-2 * t2 * t2 * t2);
            let back = cay_to_exp(&pc);
            assert!((back - six(xi, eta)).norm() < 1e-15, "th {th}: {back:?}");
        }
        assert_eq!(
            exp_to_cay(&six(xi, Vector3::zeros())).unwrap(),
            six(xi * 0.5, Vector3::zeros())
        );
        assert_eq!(
            cay_to_exp(&six(xi, Vector3::zeros())),
            six(xi * 2.0, Vector3::zeros())
        );
        assert_eq!(cay_inv(&Se3::identity()).unwrap(), Vector6::zeros());
        assert_eq!(cay(&Vector6::zeros()), Se3::identity());
    }

    #[test]
    fn series_switches_are_continuous() {
        let th = SMALL_ANGLE;
        let closed = (0.5 - libm::tan(0.5 * th) / th) / (th * th);
        assert!((a_matrix_k(th * (1.0 - 1e-12)) - closed).abs() < 1e-13);
        let th = 1e-3;
        assert!((tan_half_over(th * (1.0 - 1e-12)) - libm::tan(0.5 * th) / th).abs() < 1e-15);
        let n = 1e-3;
        let eps = 1e-12;
        let below = cay_to_exp(&Vector6::new(1.0, 2.0, 3.0, n * (1.0 - eps), 0.0, 0.0));
        let above = cay_to_exp(&Vector6::new(1.0, 2.0, 3.0, n, 0.0, 0.0));
        assert!((below - above).norm() < 1e-13);
    }

    #[test]
    fn half_turn_threshold_both_sides() {
        // 1 + tr R = 4 sin²(δ/2) ≈ δ² for the rotation by π − δ: the threshold 1e-9 sits at
        // δ ≈ 3.162e-5 rad.
        let u = Vector3::new(0.6, -0.0, 0.8);
        let xi = Vector3::new(0.1, 0.2, 0.3);
        for &(delta, ok) in &[
            (3.3e-5, true),
            (1e-3, true),
            (3.0e-5, false),
            (1e-8, false),
            (0.0, false),
        ] {
            let eta = u * (PI - delta);
            let g = Se3::exp(&six(xi, eta));
            let r = g.rot;
            let c1 = cay_inv_so3(&r);
            let c2 = cay_inv(&g);
            let c3 = exp_to_cay(&six(xi, eta));
            let c4 = cay_a_matrix(&eta);
            if ok {
                let e1 = c1.unwrap();
                assert!(e1.iter().all(|x| x.is_finite()));
                assert!((e1.norm() - libm::tan((PI - delta) / 2.0)).abs() < 1e-6 * e1.norm());
                let e2 = c2.unwrap();
                assert!(e2.iter().all(|x| x.is_finite()));
                let e3 = c3.unwrap();
                assert!(
                    (e3 - e2).norm() < 1e-6 * e3.norm(),
                    "δ {delta}: {e3:?} vs {e2:?}"
                );
                assert!(c4.unwrap().iter().all(|x| x.is_finite()));
                // Back through the total maps.
                assert!((cay(&e2).to_matrix4() - g.to_matrix4()).norm() < 1e-9);
                assert!((cay_to_exp(&e3) - six(xi, eta)).norm() < 1e-9);
            } else {
                assert_eq!(c1, Err(LieError::Singular), "δ {delta}");
                assert_eq!(c2, Err(LieError::Singular));
                assert_eq!(c3, Err(LieError::Singular));
                assert_eq!(c4, Err(LieError::Singular));
            }
        }
        // Exact half turns, built without rounding.
        let half = Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, -1.0));
        assert_eq!(cay_inv_so3(&half), Err(LieError::Singular));
        assert_eq!(cay_inv_so3(&rot_x(PI)), Err(LieError::Singular));
        // Beyond π the exp coordinates are valid again (an equivalent rotation below π).
        let eta = u * (PI + 0.5);
        let e = exp_to_cay(&six(xi, eta)).unwrap();
        assert!((e - cay_inv(&Se3::exp(&six(xi, eta))).unwrap()).norm() < 1e-12);
    }

    #[test]
    fn a_inverse_at_pi_and_two_pi() {
        let u = Vector3::new(2.0, -1.0, 2.0) / 3.0;
        let ainv = cay_a_matrix_inv(&(u * PI)).unwrap();
        assert!((ainv - u * u.transpose() * 2.0).norm() < 1e-14);
        assert_eq!(cay_a_matrix_inv(&(u * 2.0 * PI)), Err(LieError::Singular));
        assert_eq!(cay_a_matrix_inv(&(u * 4.0 * PI)), Err(LieError::Singular));
        assert!(cay_a_matrix_inv(&(u * (2.0 * PI - 1e-3))).is_ok());
    }

    #[test]
    fn non_finite_inputs_are_rejected() {
        let nan = Vector6::new(0.0, f64::NAN, 0.0, 0.1, 0.0, 0.0);
        let inf = Vector6::new(0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0);
        assert_eq!(exp_to_cay(&nan), Err(LieError::NonFinite));
        assert_eq!(exp_to_cay(&inf), Err(LieError::NonFinite));
        assert_eq!(cay_a_matrix(&bottom(&inf)), Err(LieError::NonFinite));
        assert_eq!(cay_a_matrix_inv(&bottom(&inf)), Err(LieError::NonFinite));
        let mut r = Matrix3::identity();
        r[(2, 0)] = f64::NAN;
        assert_eq!(cay_inv_so3(&r), Err(LieError::NonFinite));
        let g = Se3::new(Matrix3::identity(), Vector3::new(f64::INFINITY, 0.0, 0.0));
        assert_eq!(cay_inv(&g), Err(LieError::NonFinite));
        // Overflowing norm of a finite vector.
        let big = Vector3::new(1e300, 1e300, 0.0);
        assert_eq!(cay_a_matrix(&big), Err(LieError::NonFinite));
    }

    #[test]
    fn cay_to_exp_total_on_extremes() {
        for &n in &[0.0, 1e-300, 1e-9, 1e-5, 1.0, 1e5, 1e9, 1e200, 1e300] {
            let pc = Vector6::new(1.0, -2.0, 0.5, n, -n, 0.5 * n);
            let p = cay_to_exp(&pc);
            assert!(p.iter().all(|x| x.is_finite()), "n {n}: {p:?}");
            assert!(bottom(&p).norm() < PI);
            let g = cay(&pc);
            assert!(g.is_finite() && is_rotation(&g.rot, 1e-13), "n {n}");
        }
    }

    #[test]
    fn transpose_act_jacobian_at_zero() {
        let c = Vector3::new(0.0, 0.0, -9.81);
        let (y, jac) = cay_so3_transpose_act(&Vector3::zeros(), &c);
        assert_eq!(y, c);
        // d(Rᵀc)/dη at η = 0 is 2ĉ.
        assert!((jac - hat3(&c) * 2.0).norm() < 1e-15);
    }

    proptest! {
        #[test]
        fn cay_equals_direct_formula(p in psi_c(3.0)) {
            let g = cay(&p);
            let d = cay_direct(&p);
            prop_assert!((g.to_matrix4() - d).norm() < 1e-10 * (1.0 + top(&p).norm()));
            prop_assert!(is_rotation(&g.rot, 1e-12));
        }

        #[test]
        fn cay_inv_equals_direct_formula(p in psi(0.0, PI - 0.05)) {
            let g = Se3::exp(&p);
            let c = cay_inv(&g).unwrap();
            let d = cay_inv_direct(&g);
            prop_assert!((c - d).norm() < 1e-9 * (1.0 + d.norm()));
        }

        #[test]
        fn cay_round_trips(p in psi_c(4.0)) {
            let g = cay(&p);
            let back = cay_inv(&g).unwrap();
            prop_assert!((back - p).norm() < 1e-11 * (1.0 + p.norm()) * (1.0 + bottom(&p).norm_squared()));
            let g2 = cay(&back);
            prop_assert!((g2.to_matrix4() - g.to_matrix4()).norm() < 1e-11 * (1.0 + p.norm()));
        }

        #[test]
        fn exp_to_cay_equals_cay_inv_of_exp(p in psi(0.0, 2.0 * PI - 0.01)) {
            let th = bottom(&p).norm();
            prop_assume!((th - PI).abs() > 0.05);
            let closed = exp_to_cay(&p).unwrap();
            let direct = cay_inv(&Se3::exp(&p)).unwrap();
            prop_assert!((closed - direct).norm() < 1e-9 * (1.0 + direct.norm()));
            // A(η) as printed in (2.11) (η ≠ 0).
            prop_assume!(th > 1e-3);
            let a = cay_a_matrix(&bottom(&p)).unwrap();
            prop_assert!((a - a_printed(&bottom(&p))).norm() < 1e-9 * (1.0 + a.norm()));
            let ainv = cay_a_matrix_inv(&bottom(&p)).unwrap();
            prop_assert!((a * ainv - Matrix3::identity()).norm() < 1e-9 * (1.0 + a.norm()));
        }

        #[test]
        fn cay_to_exp_inverts_exp_to_cay(p in psi(0.0, PI - 0.05)) {
            let back = cay_to_exp(&exp_to_cay(&p).unwrap());
            prop_assert!((back - p).norm() < 1e-11 * (1.0 + p.norm()));
        }

        #[test]
        fn exp_to_cay_inverts_cay_to_exp(pc in psi_c(4.0)) {
            let p = cay_to_exp(&pc);
            // cay_to_exp is the principal log of Cay(ψ⊙).
            let log = cay(&pc).log();
            prop_assert!((p - log).norm() < 1e-8 * (1.0 + p.norm()));
            let back = exp_to_cay(&p).unwrap();
            let n2 = bottom(&pc).norm_squared();
            prop_assert!((back - pc).norm() < 1e-11 * (1.0 + pc.norm()) * (1.0 + n2));
        }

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
