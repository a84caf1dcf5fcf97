//! Frame conversions at the MAVLink boundary.
//!
//! fahex computes in a z-up world frame (x north, y west, z up) and a body frame with x
//! forward, y left, z along the thrust of an untilted rotor. MAVLink uses NED (north, east,
//! down) and FRD (forward, right, down). Both conversions are the rotation by π about x, so:
//! a world point `p` is `(x, −y, −z)` in NED; a body vector (rates, forces) is `(x, −y, −z)` in
//! FRD; the attitude `R` (body → world) is `Rx(π)·R·Rx(π)` as FRD → NED, whose quaternion is
//! `(w, x, −y, −z)` for `q = (w, x, y, z)`. Every map here is its own inverse.

use nalgebra::{Matrix3, Vector3};

/// A world-frame point or vector (z-up) ↔ NED.
#[inline]
pub fn world_to_ned(p: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(p.x, -p.y, -p.z)
}

/// NED ↔ world-frame (z-up); the same map as [`world_to_ned`].
#[inline]
pub fn ned_to_world(p: &Vector3<f64>) -> Vector3<f64> {
    world_to_ned(p)
}

/// A body-frame vector (angular rate, force) ↔ FRD.
#[inline]
pub fn body_to_frd(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// FRD ↔ body frame; the same map as [`body_to_frd`].
#[inline]
pub fn frd_to_body(v: &Vector3<f64>) -> Vector3<f64> {
    body_to_frd(v)
}

/// Attitude (body → world, z-up) ↔ attitude FRD → NED: `Rx(π)·R·Rx(π)`.
#[inline]
pub fn rot_to_ned_frd(r: &Matrix3<f64>) -> Matrix3<f64> {
    // Rx(π) = diag(1, −1, −1): flip the sign of the entries with exactly one index in {y, z}.
    let mut m = *r;
    for i in 0..3 {
        for j in 0..3 {
            if (i == 0) != (j == 0) {
                m[(i, j)] = -m[(i, j)];
            }
        }
    }
    m
}

/// Attitude quaternion `(w, x, y, z)` (body → world, z-up) ↔ FRD → NED: `(w, x, −y, −z)`.
#[inline]
pub fn quat_to_ned_frd(q: [f64; 4]) -> [f64; 4] {
    [q[0], q[1], -q[2], -q[3]]
}

/// Quaternion `(w, x, y, z)` (FRD → NED) ↔ body → world (z-up); same map as
/// [`quat_to_ned_frd`].
#[inline]
pub fn quat_from_ned_frd(q: [f64; 4]) -> [f64; 4] {
    quat_to_ned_frd(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::{exp_so3, rot_x};
    use nalgebra::{Quaternion, UnitQuaternion};
    use proptest::prelude::*;

    fn v3() -> impl Strategy<Value = Vector3<f64>> {
        proptest::array::uniform3(-3.0..3.0f64).prop_map(Vector3::from)
    }

    proptest! {
        #[test]
        fn conversions_are_the_half_turn_about_x(p in v3(), w in v3()) {
            let rx = rot_x(core::f64::consts::PI);
            prop_assert!((world_to_ned(&p) - rx * p).norm() < 1e-12);
            prop_assert!((body_to_frd(&p) - rx * p).norm() < 1e-12);
            let r = exp_so3(&w);
            prop_assert!((rot_to_ned_frd(&r) - rx * r * rx).norm() < 1e-12);
            prop_assert!((ned_to_world(&world_to_ned(&p)) - p).norm() == 0.0);
            prop_assert!((frd_to_body(&body_to_frd(&p)) - p).norm() == 0.0);
        }

        /// A vector expressed in the body frame and rotated to the world frame equals the same
        /// vector expressed in FRD rotated to NED, then converted back.
        #[test]
        fn attitude_and_vectors_stay_consistent(w in v3(), b in v3()) {
            let r = exp_so3(&w);
            let lhs = world_to_ned(&(r * b));
            let rhs = rot_to_ned_frd(&r) * body_to_frd(&b);
            prop_assert!((lhs - rhs).norm() < 1e-12);
            let q = UnitQuaternion::from_matrix(&r);
            let qn = quat_to_ned_frd([q.w, q.i, q.j, q.k]);
            let rn = UnitQuaternion::from_quaternion(Quaternion::new(qn[0], qn[1], qn[2], qn[3]))
                .to_rotation_matrix()
                .into_inner();
            prop_assert!((rn - rot_to_ned_frd(&r)).norm() < 1e-9);
            prop_assert_eq!(quat_from_ned_frd(qn), [q.w, q.i, q.j, q.k]);
        }
    }
}
