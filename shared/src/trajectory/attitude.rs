//! Attitude pieces of the trajectory: roll-pitch-yaw to a rotation, and the right Jacobian of
//! the SO(3) exponential with its time derivative, which turn the derivatives of a curve in a
//! tangent space into body angular velocity and acceleration.
//!
//! On a segment the attitude is `R(τ) = R_i exp(r(τ)^)` with `r` a curve in ℝ³ (rad). Then the
//! body angular velocity is `ω = J_r(r) ṙ` and its derivative `α = J_r(r) r̈ + J̇_r ṙ`, with the
//! right Jacobian `J_r(r) = I − a(θ) r̂ + b(θ) r̂²`, `θ = ‖r‖`, `a = (1 − cos θ)/θ²`,
//! `b = (θ − sin θ)/θ³`.

use nalgebra::{Matrix3, Vector3};

use crate::lie::se3::one_minus_alpha_over_sq;
use crate::lie::so3::{one_minus_cos_over_sq, th_minus_sin_over_cube, SMALL_ANGLE};
use crate::lie::{hat3, rot_x, rot_y, rot_z};

/// The attitude (body → world) of roll `φ`, pitch `θ`, yaw `ψ` (rad):
/// `R = R_z(ψ) R_y(θ) R_x(φ)`, the z-y′-x″ (yaw, then pitch, then roll about the moved axes)
/// convention of the firmware's references and of nalgebra's `from_euler_angles`, here in the
/// z-up world and FLU body frames. Yaw is about world z, counter-clockwise seen from above.
pub fn rot_of_rpy(rpy_rad: &[f64; 3]) -> Matrix3<f64> {
    rot_z(rpy_rad[2]) * rot_y(rpy_rad[1]) * rot_x(rpy_rad[0])
}

/// `a′(θ)/θ` for `a(θ) = (1 − cos θ)/θ²`: `(θ sin θ − 2(1 − cos θ))/θ⁴`, by series near zero.
fn da_over_th(th: f64) -> f64 {
    let t2 = th * th;
    if th < SMALL_ANGLE {
        -1.0 / 12.0 + t2 * (1.0 / 180.0 + t2 * (-1.0 / 6720.0 + t2 / 453_600.0))
    } else {
        let (s, c) = libm::sincos(th);
        (th * s - 2.0 * (1.0 - c)) / (t2 * t2)
    }
}

/// `b′(θ)/θ` for `b(θ) = (θ − sin θ)/θ³`: `(θ(1 − cos θ) − 3(θ − sin θ))/θ⁵`, by series near
/// zero.
fn db_over_th(th: f64) -> f64 {
    let t2 = th * th;
    if th < SMALL_ANGLE {
        -1.0 / 60.0 + t2 * (1.0 / 1260.0 + t2 * (-1.0 / 60_480.0 + t2 / 4_989_600.0))
    } else {
        let (s, c) = libm::sincos(th);
        (th * (1.0 - c) - 3.0 * (th - s)) / (t2 * t2 * th)
    }
}

/// The right Jacobian of the SO(3) exponential: `exp((r + δ)^) ≈ exp(r^) exp((J_r(r) δ)^)`.
pub(crate) fn right_jacobian(r: &Vector3<f64>) -> Matrix3<f64> {
    let th = r.norm();
    let h = hat3(r);
    Matrix3::identity() - h * one_minus_cos_over_sq(th) + h * h * th_minus_sin_over_cube(th)
}

/// The inverse of [`right_jacobian`]: `I + r̂/2 + (1/θ² − cot(θ/2)/(2θ)) r̂²`, finite for
/// `θ < 2π`.
pub(crate) fn right_jacobian_inv(r: &Vector3<f64>) -> Matrix3<f64> {
    let th = r.norm();
    let h = hat3(r);
    Matrix3::identity() + h * 0.5 + h * h * one_minus_alpha_over_sq(th)
}

/// `J̇_r ṙ`, the time derivative of the right Jacobian along `r(t)` applied to `ṙ`:
/// `−(a′/θ)(r·ṙ)(r × ṙ) + (b′/θ)(r·ṙ)(r × (r × ṙ)) + b ṙ × (r × ṙ)`.
pub(crate) fn right_jacobian_dot_times(r: &Vector3<f64>, rd: &Vector3<f64>) -> Vector3<f64> {
    let th = r.norm();
    let rr = r.dot(rd);
    let c = r.cross(rd);
    c * (-da_over_th(th) * rr)
        + r.cross(&c) * (db_over_th(th) * rr)
        + rd.cross(&c) * th_minus_sin_over_cube(th)
}

/// Body angular velocity (rad/s) and acceleration (rad/s²) of `R_i exp(r(t)^)` from
/// `r, ṙ, r̈` (rad, rad/s, rad/s²).
pub(crate) fn body_rates(
    r: &Vector3<f64>,
    rd: &Vector3<f64>,
    rdd: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let j = right_jacobian(r);
    (j * rd, j * rdd + right_jacobian_dot_times(r, rd))
}

/// The tangent-space derivatives `(ṙ, r̈)` at the end `r = φ` of a segment that meet body
/// rates `ω` (rad/s) and `α` (rad/s²): `ṙ = J_r⁻¹(φ) ω`, `r̈ = J_r⁻¹(φ)(α − J̇_r ṙ)`.
pub(crate) fn tangent_rates(
    phi: &Vector3<f64>,
    omega: &Vector3<f64>,
    alpha: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let ji = right_jacobian_inv(phi);
    let rd = ji * omega;
    let rdd = ji * (alpha - right_jacobian_dot_times(phi, &rd));
    (rd, rdd)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::exp_so3;
    use nalgebra::UnitQuaternion;

    #[test]
    fn rpy_matches_nalgebra_euler_angles() {
        for rpy in [[0.1, -0.4, 2.0], [-1.2, 0.7, -3.0], [0.0, 0.0, 0.5]] {
            let q = UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]);
            assert!((rot_of_rpy(&rpy) - q.to_rotation_matrix().into_inner()).norm() < 1e-14);
            // The firmware's yaw read-out.
            let r = rot_of_rpy(&[0.0, 0.0, rpy[2]]);
            assert!((libm::atan2(r[(1, 0)], r[(0, 0)]) - rpy[2]).abs() < 1e-14);
        }
    }

    #[test]
    fn jacobians_against_finite_differences() {
        let h = 1e-6;
        for r in [
            Vector3::new(0.3, -0.2, 0.9),
            Vector3::new(1e-3, 2e-3, -1e-3),
            Vector3::new(0.05, 0.02, 0.0),
            Vector3::new(-2.0, 1.0, 1.5),
        ] {
            let j = right_jacobian(&r);
            assert!((j * right_jacobian_inv(&r) - Matrix3::identity()).norm() < 1e-13);
            let rd = Vector3::new(0.4, 1.1, -0.7);
            // exp(r)ᵀ exp(r + h ṙ) ≈ exp(h J_r ṙ).
            let d = crate::lie::log_so3(&(exp_so3(&r).transpose() * exp_so3(&(r + rd * h)))) / h;
            assert!((d - j * rd).norm() < 1e-5, "{r:?}");
            let jd = (right_jacobian(&(r + rd * h)) - right_jacobian(&(r - rd * h))) / (2.0 * h);
            assert!(
                (jd * rd - right_jacobian_dot_times(&r, &rd)).norm() < 1e-8,
                "{r:?}"
            );
        }
    }

    #[test]
    fn series_meet_closed_forms() {
        let lo = SMALL_ANGLE * (1.0 - 1e-12);
        let hi = SMALL_ANGLE;
        assert!((da_over_th(lo) - da_over_th(hi)).abs() < 1e-10);
        assert!((db_over_th(lo) - db_over_th(hi)).abs() < 1e-10);
    }
}
