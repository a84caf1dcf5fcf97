//! SO(3) and its Lie algebra so(3).

use nalgebra::{Matrix3, Vector3};

/// The hat map so(3) ← ℝ³: `hat3(ω) · x = ω × x` (section 2.1.1).
#[inline]
pub fn hat3(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// The vee map ℝ³ ← so(3), the inverse of [`hat3`]. Reads the skew part of `m`
/// (`vee3(m) = vee3((m - mᵀ)/2)`), so it is exact on skew matrices and well defined on any.
#[inline]
pub fn vee3(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// Rotation by `a` rad about the x axis, `R_x(a)`.
#[inline]
pub fn rot_x(a: f64) -> Matrix3<f64> {
    let (s, c) = libm::sincos(a);
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation by `a` rad about the y axis, `R_y(a)`.
#[inline]
pub fn rot_y(a: f64) -> Matrix3<f64> {
    let (s, c) = libm::sincos(a);
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation by `a` rad about the z axis, `R_z(a)`.
#[inline]
pub fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = libm::sincos(a);
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v3() -> impl Strategy<Value = Vector3<f64>> {
        (-5.0..5.0f64, -5.0..5.0f64, -5.0..5.0f64).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    }

    proptest! {
        #[test]
        fn hat_is_cross_product(w in v3(), x in v3()) {
            prop_assert!((hat3(&w) * x - w.cross(&x)).norm() < 1e-12);
        }

        #[test]
        fn vee_inverts_hat(w in v3()) {
            prop_assert!((vee3(&hat3(&w)) - w).norm() < 1e-15);
        }

        #[test]
        fn axis_rotations_match_axis_angle(a in -7.0..7.0f64) {
            let ax = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), a);
            let ay = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), a);
            let az = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), a);
            prop_assert!((rot_x(a) - ax.matrix()).norm() < 1e-14);
            prop_assert!((rot_y(a) - ay.matrix()).norm() < 1e-14);
            prop_assert!((rot_z(a) - az.matrix()).norm() < 1e-14);
        }
    }
}
