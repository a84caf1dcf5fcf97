//! Attitude measures and the roll-pitch-yaw convention of the scenario files, on top of the
//! core's Lie groups.

use fahex_core::lie::{log_so3, rot_x, rot_y, rot_z};
use nalgebra::{Matrix3, Vector3};

/// Tilt angle of the body z axis from the world z axis (rad), in `[0, π]`.
pub fn tilt(r: &Matrix3<f64>) -> f64 {
    r[(2, 2)].clamp(-1.0, 1.0).acos()
}

/// Geodesic distance on SO(3) between `a` and `b` (rad), `‖log(aᵀb)‖`.
pub fn rotation_distance(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    log_so3(&(a.transpose() * b)).norm()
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
    use fahex_core::lie::exp_so3;

    #[test]
    fn rpy_round_trip() {
        let e = Vector3::new(0.3, -0.4, 2.0);
        assert!((rpy(&from_rpy(&e)) - e).norm() < 1e-12);
    }

    #[test]
    fn distance_is_the_angle_of_the_relative_rotation() {
        let a = from_rpy(&Vector3::new(0.3, -0.4, 2.0));
        let w = Vector3::new(0.2, -0.5, 0.1);
        let b = a * exp_so3(&w);
        assert!((rotation_distance(&a, &b) - w.norm()).abs() < 1e-12);
        assert!(rotation_distance(&a, &a) == 0.0);
        // Tilt: a pure yaw does not tilt; a roll of 0.3 tilts by 0.3.
        assert!(tilt(&rot_z(1.0)).abs() < 1e-7);
        assert!((tilt(&(rot_z(1.0) * rot_x(0.3))) - 0.3).abs() < 1e-12);
    }
}
