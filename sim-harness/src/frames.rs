//! Conversions between fahex's frames (world z-up: x north, y west, z up; body z along the
//! untilted thrust) and MAVLink's NED / FRD. Both conversions are the rotation by π about x,
//! so every map here is its own inverse. Used only where messages are built or read.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// World z-up position or vector → NED: `(x, −y, −z)`. Also body → FRD for body vectors.
pub fn flip(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// `R_ned_frd = Rx(π) · R · Rx(π)` (and back, the map is an involution).
pub fn flip_rotation(r: &Matrix3<f64>) -> Matrix3<f64> {
    let f = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    f * r * f
}

/// MAVLink attitude quaternion `[w, x, y, z]` (rotation NED → FRD, i.e. the body attitude in
/// NED) of a world attitude `r`.
pub fn quat_ned_frd(r: &Matrix3<f64>) -> [f32; 4] {
    let q =
        UnitQuaternion::from_matrix_eps(&flip_rotation(r), 1e-15, 50, UnitQuaternion::identity());
    let q = q.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [
        (s * q.w) as f32,
        (s * q.i) as f32,
        (s * q.j) as f32,
        (s * q.k) as f32,
    ]
}

/// World attitude from a MAVLink quaternion `[w, x, y, z]` (NED → FRD). Returns `None` unless
/// the quaternion is finite and of unit norm within 1e-3.
pub fn rotation_from_quat_ned_frd(q: &[f32; 4]) -> Option<Matrix3<f64>> {
    let q = Quaternion::new(
        f64::from(q[0]),
        f64::from(q[1]),
        f64::from(q[2]),
        f64::from(q[3]),
    );
    let n = q.norm();
    if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
        return None;
    }
    let r = UnitQuaternion::from_quaternion(q)
        .to_rotation_matrix()
        .into_inner();
    Some(flip_rotation(&r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::from_rpy;

    #[test]
    fn level_attitudes_map_to_identity_and_yaw_flips_sign() {
        assert_eq!(quat_ned_frd(&Matrix3::identity()), [1.0, 0.0, 0.0, 0.0]);
        // A yaw of +0.5 rad about world z-up (towards west) is a yaw of -0.5 rad about NED down.
        let q = quat_ned_frd(&from_rpy(&Vector3::new(0.0, 0.0, 0.5)));
        assert!((q[0] - 0.25f32.cos()).abs() < 1e-6 && (q[3] + 0.25f32.sin()).abs() < 1e-6);
    }

    #[test]
    fn quaternion_round_trip_and_vector_consistency() {
        let r = from_rpy(&Vector3::new(0.4, -0.3, 2.2));
        let back = rotation_from_quat_ned_frd(&quat_ned_frd(&r)).unwrap();
        assert!((back - r).norm() < 1e-6);
        // A body vector expressed in the world frame, converted to NED, equals the FRD vector
        // rotated by R_ned_frd.
        let b = Vector3::new(0.3, 0.7, -1.1);
        let lhs = flip(&(r * b));
        let rhs = flip_rotation(&r) * flip(&b);
        assert!((lhs - rhs).norm() < 1e-12);
        assert!(rotation_from_quat_ned_frd(&[2.0, 0.0, 0.0, 0.0]).is_none());
        assert!(rotation_from_quat_ned_frd(&[f32::NAN, 0.0, 0.0, 0.0]).is_none());
    }
}
