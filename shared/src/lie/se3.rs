//! SE(3), its Lie algebra se(3), exp/log (2.7)-(2.9) and the adjoint.
//!
//! A pose `g = [[R, p], [0, 1]]` maps body-frame coordinates to the reference (world) frame:
//! `x_world = R x_body + p`, with `p` in metres. Elements of se(3) are six-vectors ordered
//! `[linear; angular]`, `ψ = [ξ; η]` (ξ in metres, η in rad; for a twist, m/s and rad/s).

use core::ops::Mul;

use nalgebra::{Matrix3, Matrix4, Matrix6, Vector3, Vector6};

use super::so3::{
    exp_so3, hat3, log_so3, one_minus_cos_over_sq, orthonormality_error, th_minus_sin_over_cube,
    vee3, SMALL_ANGLE,
};

/// The hat map se(3) ← ℝ⁶: `ψ = [ξ; η] ↦ [[η̂, ξ], [0, 0]]` (section 2.1.2).
pub fn hat6(psi: &Vector6<f64>) -> Matrix4<f64> {
    let xi = psi.fixed_rows::<3>(0);
    let h = hat3(&psi.fixed_rows::<3>(3).into_owned());
    Matrix4::new(
        h[(0, 0)],
        h[(0, 1)],
        h[(0, 2)],
        xi[0],
        h[(1, 0)],
        h[(1, 1)],
        h[(1, 2)],
        xi[1],
        h[(2, 0)],
        h[(2, 1)],
        h[(2, 2)],
        xi[2],
        0.0,
        0.0,
        0.0,
        0.0,
    )
}

/// The vee map ℝ⁶ ← se(3), the inverse of [`hat6`]. Reads the last column for `ξ` and the skew
/// part of the upper-left block for `η`; the bottom row is ignored.
pub fn vee6(m: &Matrix4<f64>) -> Vector6<f64> {
    let w = vee3(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Vector6::new(m[(0, 3)], m[(1, 3)], m[(2, 3)], w.x, w.y, w.z)
}

/// `(1 − α(θ))/θ²` with `α(y) = (y/2)cot(y/2)` (2.9), exact at `θ = 0`; finite for
/// `θ ∈ [0, 2π)` (at `θ = π` it is `1/π²`).
pub(crate) fn one_minus_alpha_over_sq(th: f64) -> f64 {
    if th.abs() < SMALL_ANGLE {
        let t2 = th * th;
        1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 * (1.0 / 30240.0 + t2 / 1_209_600.0))
    } else {
        let (s, c) = libm::sincos(0.5 * th);
        (1.0 - 0.5 * th * c / s) / (th * th)
    }
}

/// A rigid-body pose, an element of SE(3): rotation `rot` (body → reference) and position `pos`
/// (m, of the body origin in the reference frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Se3 {
    /// Rotation matrix `R` (body axes expressed in the reference frame).
    pub rot: Matrix3<f64>,
    /// Position `p` of the body origin in the reference frame (m).
    pub pos: Vector3<f64>,
}

impl Default for Se3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Se3 {
    /// The identity pose.
    pub fn identity() -> Self {
        Self {
            rot: Matrix3::identity(),
            pos: Vector3::zeros(),
        }
    }

    /// A pose from its rotation and position. `rot` is taken as given (not re-orthonormalised).
    pub fn new(rot: Matrix3<f64>, pos: Vector3<f64>) -> Self {
        Self { rot, pos }
    }

    /// Reads the upper 3×4 block of a homogeneous matrix; the bottom row is ignored.
    pub fn from_matrix4(m: &Matrix4<f64>) -> Self {
        Self {
            rot: m.fixed_view::<3, 3>(0, 0).into_owned(),
            pos: m.fixed_view::<3, 1>(0, 3).into_owned(),
        }
    }

    /// The homogeneous 4×4 matrix `[[R, p], [0, 1]]`.
    pub fn to_matrix4(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rot);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.pos);
        m
    }

    /// Composition `self · other` (apply `other` first, then `self`).
    pub fn compose(&self, other: &Se3) -> Se3 {
        Se3 {
            rot: self.rot * other.rot,
            pos: self.rot * other.pos + self.pos,
        }
    }

    /// The inverse pose `[[Rᵀ, −Rᵀp], [0, 1]]` (assumes `rot` is a rotation).
    pub fn inverse(&self) -> Se3 {
        let rt = self.rot.transpose();
        Se3 {
            rot: rt,
            pos: -(rt * self.pos),
        }
    }

    /// Transforms a point: `R x + p` (body coordinates → reference coordinates).
    pub fn act(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rot * x + self.pos
    }

    /// Orthonormality error of the rotation block, `‖RᵀR − I‖` (Frobenius).
    pub fn orthonormality_error(&self) -> f64 {
        orthonormality_error(&self.rot)
    }

    /// Whether every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.rot
            .iter()
            .chain(self.pos.iter())
            .all(|x| x.is_finite())
    }

    /// The exponential map se(3) → SE(3) (2.7): `R = exp(η̂)` (2.8) and
    /// `p = (I + ((1 − cos θ)/θ²) η̂ + ((θ − sin θ)/θ³) η̂²) ξ`, `θ = ‖η‖`, which equals the
    /// printed `((I − exp(η̂)) η̂ ξ + η ηᵀ ξ)/θ²` for `θ ≠ 0` and `p = ξ` at `θ = 0`.
    ///
    /// Total on finite inputs; the coefficients use Taylor series below
    /// [`SMALL_ANGLE`] so there is no 0/0.
    pub fn exp(psi: &Vector6<f64>) -> Se3 {
        let xi: Vector3<f64> = psi.fixed_rows::<3>(0).into_owned();
        let eta: Vector3<f64> = psi.fixed_rows::<3>(3).into_owned();
        let th = eta.norm();
        let h = hat3(&eta);
        let hxi = h * xi;
        let pos = xi + hxi * one_minus_cos_over_sq(th) + h * hxi * th_minus_sin_over_cube(th);
        Se3 {
            rot: exp_so3(&eta),
            pos,
        }
    }

    /// The logarithm SE(3) → se(3) as the six-vector `ψ = [ξ; η]` (2.9):
    /// `η = log(R)∨` by [`log_so3`], `ξ = (I − η̂/2 + ((1 − α(θ))/θ²) η̂²) p` with
    /// `α(y) = (y/2)cot(y/2)`, `θ = ‖η‖ ∈ [0, π]`.
    ///
    /// The `α` term uses its series at small angles, so `log(identity) = 0` exactly. At a half
    /// turn (`tr R = −1`) the rotation part is the representative chosen by [`log_so3`] (norm
    /// `π`) and the translation part is the one consistent with it (`α(π) = 0`), so
    /// `exp(log(g)) = g` still holds there. Assumes `rot` is a rotation matrix.
    pub fn log(&self) -> Vector6<f64> {
        let eta = log_so3(&self.rot);
        let th = eta.norm();
        let h = hat3(&eta);
        let hp = h * self.pos;
        let xi = self.pos - hp * 0.5 + h * hp * one_minus_alpha_over_sq(th);
        Vector6::new(xi.x, xi.y, xi.z, eta.x, eta.y, eta.z)
    }

    /// The adjoint `Ad_g = [[R, p̂R], [0, R]]` in the `[linear; angular]` ordering
    /// (section 2.1.2): `Ad_g V = (g V̂ g⁻¹)∨`. It maps a twist in the body frame of `g` to the
    /// reference frame.
    pub fn adjoint(&self) -> Matrix6<f64> {
        let mut m = Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rot);
        m.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(hat3(&self.pos) * self.rot));
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.rot);
        m
    }
}

impl Mul for Se3 {
    type Output = Se3;
    /// `a * b` is [`Se3::compose`].
    fn mul(self, rhs: Se3) -> Se3 {
        self.compose(&rhs)
    }
}

impl Mul<&Se3> for &Se3 {
    type Output = Se3;
    fn mul(self, rhs: &Se3) -> Se3 {
        self.compose(rhs)
    }
}

#[cfg(test)]
mod tests {
    use super::super::so3::{expm, is_rotation};
    use super::*;
    use proptest::prelude::*;

    fn v3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-r..r, -r..r, -r..r).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    }

    fn rotvec(max: f64) -> impl Strategy<Value = Vector3<f64>> {
        (v3(1.0), 0.0..max).prop_map(|(w, th)| {
            let n = w.norm();
            let u = if n > 1e-3 { w / n } else { Vector3::x() };
            u * th
        })
    }

    /// ψ with rotation angle below `max` (rad) and translation within ±5 m.
    fn psi(max: f64) -> impl Strategy<Value = Vector6<f64>> {
        (v3(5.0), rotvec(max)).prop_map(|(x, e)| Vector6::new(x.x, x.y, x.z, e.x, e.y, e.z))
    }

    fn pose() -> impl Strategy<Value = Se3> {
        psi(3.1).prop_map(|p| Se3::exp(&p))
    }

    fn six(x: Vector3<f64>, e: Vector3<f64>) -> Vector6<f64> {
        Vector6::new(x.x, x.y, x.z, e.x, e.y, e.z)
    }

    #[test]
    fn identity_and_zero() {
        assert_eq!(Se3::exp(&Vector6::zeros()), Se3::identity());
        assert_eq!(Se3::identity().log(), Vector6::zeros());
        let t = Vector6::new(1.0, -2.0, 3.0, 0.0, 0.0, 0.0);
        assert_eq!(
            Se3::exp(&t),
            Se3::new(Matrix3::identity(), Vector3::new(1.0, -2.0, 3.0))
        );
        assert_eq!(Se3::exp(&t).log(), t);
    }

    #[test]
    fn small_angles_match_matrix_exponential() {
        let xi = Vector3::new(0.4, -1.0, 2.0);
        let u = Vector3::new(1.0, 2.0, -0.5).normalize();
        for &th in &[1e-9, 1e-5, 1e-3, SMALL_ANGLE * 0.999, SMALL_ANGLE * 1.001] {
            let p = six(xi, u * th);
            let g = Se3::exp(&p);
            assert!((g.to_matrix4() - expm(&hat6(&p))).norm() < 1e-14, "th {th}");
            assert!((g.log() - p).norm() < 1e-14, "th {th}");
        }
    }

    #[test]
    fn alpha_series_matches_closed_form_at_switch() {
        let th = SMALL_ANGLE;
        let closed = (1.0 - 0.5 * th / libm::tan(0.5 * th)) / (th * th);
        assert!((one_minus_alpha_over_sq(th * (1.0 - 1e-12)) - closed).abs() < 1e-11);
    }

    #[test]
    fn log_at_half_turn_is_finite_and_inverts() {
        let pi = core::f64::consts::PI;
        for axis in [Vector3::x(), Vector3::new(1.0, -2.0, 2.0) / 3.0] {
            let g = Se3::new(exp_so3(&(axis * pi)), Vector3::new(0.3, 2.0, -1.0));
            let p = g.log();
            assert!(p.iter().all(|x| x.is_finite()));
            assert!((p.fixed_rows::<3>(3).norm() - pi).abs() < 1e-12);
            let back = Se3::exp(&p);
            assert!((back.to_matrix4() - g.to_matrix4()).norm() < 1e-12);
        }
    }

    #[test]
    fn matrix4_round_trip_and_inverse() {
        let g = Se3::exp(&Vector6::new(1.0, 2.0, 3.0, 0.3, -0.2, 0.9));
        assert_eq!(Se3::from_matrix4(&g.to_matrix4()), g);
        let m = g.to_matrix4().try_inverse().unwrap();
        assert!((g.inverse().to_matrix4() - m).norm() < 1e-14);
    }

    proptest! {
        #[test]
        fn hat_vee_round_trip(p in psi(10.0)) {
            prop_assert_eq!(vee6(&hat6(&p)), p);
            let m = hat6(&p);
            prop_assert_eq!(hat6(&vee6(&m)), m);
        }

        #[test]
        fn exp_equals_matrix_exponential(p in psi(6.0)) {
            let e = expm(&hat6(&p));
            prop_assert!((Se3::exp(&p).to_matrix4() - e).norm() < 1e-11 * (1.0 + p.norm()));
        }

        #[test]
        fn exp_matches_printed_formula(p in psi(6.0)) {
            // (2.7) as printed, valid for η ≠ 0.
            let xi: Vector3<f64> = p.fixed_rows::<3>(0).into_owned();
            let eta: Vector3<f64> = p.fixed_rows::<3>(3).into_owned();
            prop_assume!(eta.norm() > 1e-2);
            let r = exp_so3(&eta);
            let pos = ((Matrix3::identity() - r) * hat3(&eta) * xi + eta * eta.dot(&xi))
                / eta.norm_squared();
            prop_assert!((Se3::exp(&p).pos - pos).norm() < 1e-11 * (1.0 + xi.norm()));
        }

        #[test]
        fn log_inverts_exp(p in psi(core::f64::consts::PI - 1e-6)) {
            prop_assert!((Se3::exp(&p).log() - p).norm() < 1e-8 * (1.0 + p.norm()));
        }

        #[test]
        fn exp_inverts_log(g in pose(), dp in v3(3.0)) {
            let g = Se3::new(g.rot, g.pos + dp);
            let back = Se3::exp(&g.log());
            prop_assert!((back.to_matrix4() - g.to_matrix4()).norm() < 1e-11);
        }

        #[test]
        fn group_axioms(a in pose(), b in pose(), x in v3(5.0)) {
            let ab = a * b;
            prop_assert!((ab.to_matrix4() - a.to_matrix4() * b.to_matrix4()).norm() < 1e-12);
            prop_assert!((ab.act(&x) - a.act(&b.act(&x))).norm() < 1e-12);
            let e = a * a.inverse();
            prop_assert!((e.to_matrix4() - Matrix4::identity()).norm() < 1e-12);
            prop_assert!(is_rotation(&ab.rot, 1e-12));
        }

        #[test]
        fn adjoint_conjugates_twists(g in pose(), v in psi(5.0)) {
            let lhs = g.adjoint() * v;
            let rhs = vee6(&(g.to_matrix4() * hat6(&v) * g.inverse().to_matrix4()));
            prop_assert!((lhs - rhs).norm() < 1e-11 * (1.0 + v.norm()));
        }

        #[test]
        fn adjoint_is_homomorphism(g in pose(), h in pose()) {
            let lhs = (g * h).adjoint();
            let rhs = g.adjoint() * h.adjoint();
            prop_assert!((lhs - rhs).norm() < 1e-11);
            let inv = g.inverse().adjoint() * g.adjoint();
            prop_assert!((inv - Matrix6::identity()).norm() < 1e-11);
        }

        #[test]
        fn adjoint_commutes_with_exp(g in pose(), v in psi(2.0)) {
            // g exp(V̂) g⁻¹ = exp((Ad_g V)^)
            let lhs = g * Se3::exp(&v) * g.inverse();
            let rhs = Se3::exp(&(g.adjoint() * v));
            prop_assert!((lhs.to_matrix4() - rhs.to_matrix4()).norm() < 1e-10);
        }
    }
}
