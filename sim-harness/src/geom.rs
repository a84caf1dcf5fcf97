//! SE(3) helpers the integrator needs on top of the core's Lie groups: the bracket of se(3) and
//! the truncated inverse of dexp used by the Lie-group Runge-Kutta step; attitude measures.
//!
//! Twists are ordered `[v; ω]` (linear first), as everywhere in fahex.

use fahex_core::lie::Se3;
use nalgebra::{Matrix3, UnitQuaternion, Vector3, Vector6};

pub use fahex_core::lie::{exp_so3, hat3, rot_x, rot_y, rot_z};

/// `exp(ψ̂)` on SE(3) for `ψ = [ξ; η]` as `(R, p)` (the core's [`Se3::exp`], (2.7)).
pub fn exp_se3(psi: &Vector6<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    let g = Se3::exp(psi);
    (g.rot, g.pos)
}

/// The Lie bracket on se(3), `ad_a b = [a, b]` with `a = [v; ω]`:
/// `[ω_a × v_b + v_a × ω_b; ω_a × ω_b]`.
pub fn ad(a: &Vector6<f64>, b: &Vector6<f64>) -> Vector6<f64> {
    let va = a.fixed_rows::<3>(0);
    let wa = a.fixed_rows::<3>(3);
    let vb = b.fixed_rows::<3>(0);
    let wb = b.fixed_rows::<3>(3);
    let lin = wa.cross(&vb) + va.cross(&wb);
    let ang = wa.cross(&wb);
    Vector6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
}

/// Truncated `dexp⁻¹` for the body-frame (right) trivialisation: if `g(t) = g₀ exp(Ω(t))` and
/// `ġ = g V̂`, then `Ω̇ = V + ½[Ω, V] + (1/12)[Ω, [Ω, V]] + O(Ω³)`. The terms kept are the ones a
/// fourth-order Munthe-Kaas step needs.
pub fn dexp_inv_body(omega: &Vector6<f64>, v: &Vector6<f64>) -> Vector6<f64> {
    let a1 = ad(omega, v);
    let a2 = ad(omega, &a1);
    v + a1 * 0.5 + a2 * (1.0 / 12.0)
}

/// Projects a nearly orthonormal matrix back onto SO(3) (via the nearest unit quaternion).
pub fn reorthonormalize(r: &Matrix3<f64>) -> Matrix3<f64> {
    let q = UnitQuaternion::from_matrix_eps(r, 1e-15, 50, UnitQuaternion::identity());
    q.to_rotation_matrix().into_inner()
}

/// Tilt angle of the body z axis from the world z axis (rad), in `[0, π]`.
pub fn tilt(r: &Matrix3<f64>) -> f64 {
    r[(2, 2)].clamp(-1.0, 1.0).acos()
}

/// Geodesic distance on SO(3) between `a` and `b` (rad), `‖log(aᵀb)‖`.
pub fn rotation_distance(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let c = ((a.transpose() * b).trace() - 1.0) * 0.5;
    c.clamp(-1.0, 1.0).acos()
}

/// Roll-pitch-yaw (x-y-z extrinsic, `R = R_z(yaw) R_y(pitch) R_x(roll)`) of a rotation, rad.
pub fn rpy(r: &Matrix3<f64>) -> Vector3<f64> {
    let pitch = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    Vector3::new(roll, pitch, yaw)
}

/// `R_z(yaw) R_y(pitch) R_x(roll)`.
pub fn from_rpy(rpy: &Vector3<f64>) -> Matrix3<f64> {
    rot_z(rpy.z) * rot_y(rpy.y) * rot_x(rpy.x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hat6(x: &Vector6<f64>) -> nalgebra::Matrix4<f64> {
        let mut m = nalgebra::Matrix4::zeros();
        let w = Vector3::new(x[3], x[4], x[5]);
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&hat3(&w));
        m[(0, 3)] = x[0];
        m[(1, 3)] = x[1];
        m[(2, 3)] = x[2];
        m
    }

    #[test]
    fn bracket_matches_matrix_commutator() {
        let a = Vector6::new(0.3, -0.2, 0.5, 0.4, -0.7, 1.1);
        let b = Vector6::new(-1.0, 0.4, 0.2, 0.1, 0.9, -0.3);
        let c = hat6(&a) * hat6(&b) - hat6(&b) * hat6(&a);
        assert!((c - hat6(&ad(&a, &b))).norm() < 1e-12);
    }

    #[test]
    fn rpy_round_trip() {
        let e = Vector3::new(0.3, -0.4, 2.0);
        assert!((rpy(&from_rpy(&e)) - e).norm() < 1e-12);
    }
}
