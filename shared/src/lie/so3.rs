//! SO(3) and its Lie algebra so(3).

use nalgebra::{Matrix3, Vector3};

use super::cayley::LieError;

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

/// Below this angle (rad) the exp/log/Cayley coefficient functions switch from their closed
/// forms to Taylor series (no 0/0 at zero; the series are accurate to rounding here).
pub const SMALL_ANGLE: f64 = 0.1;

/// `sin θ / θ`, exact at `θ = 0`.
#[inline]
pub(crate) fn sinc(th: f64) -> f64 {
    if th.abs() < SMALL_ANGLE {
        let t2 = th * th;
        1.0 - t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0)))
    } else {
        libm::sin(th) / th
    }
}

/// `(1 − cos θ)/θ²`, exact at `θ = 0` (evaluated as `2 sin²(θ/2)/θ²`, no cancellation).
#[inline]
pub(crate) fn one_minus_cos_over_sq(th: f64) -> f64 {
    let h = 0.5 * sinc(0.5 * th);
    2.0 * h * h
}

/// `(θ − sin θ)/θ³`, exact at `θ = 0`.
#[inline]
pub(crate) fn th_minus_sin_over_cube(th: f64) -> f64 {
    if th.abs() < SMALL_ANGLE {
        let t2 = th * th;
        (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0 * (1.0 - t2 / 110.0)))) / 6.0
    } else {
        (th - libm::sin(th)) / (th * th * th)
    }
}

/// The exponential map so(3) → SO(3), Rodrigues' formula (2.8):
/// `exp(ω̂) = I + (sin θ/θ) ω̂ + ((1 − cos θ)/θ²) ω̂²`, `θ = ‖ω‖` (rad).
///
/// `w` is a rotation vector (axis times angle, rad). Total on finite inputs; the coefficients
/// switch to their Taylor series below [`SMALL_ANGLE`] so `w = 0` gives exactly `I`.
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let th = w.norm();
    let h = hat3(w);
    Matrix3::identity() + h * sinc(th) + h * h * one_minus_cos_over_sq(th)
}

/// Below this `‖vee((R − Rᵀ)/2)‖ = sin θ`, a near-half-turn logarithm ignores the skew part's sign.
pub const HALF_TURN_SIGN_TOL: f64 = 1e-12;

/// The logarithm SO(3) → so(3) as a rotation vector (axis times angle, rad), the inverse of
/// [`exp_so3`] on angles in `[0, π]` (section 2.1.3).
///
/// `r` is assumed to be a rotation matrix (use [`project_to_so3`] on measured matrices); only
/// finite inputs give finite outputs, and every finite input gives a finite output. Three regimes:
/// - small angle: `ω = (θ/sin θ)·a` with `a = vee((R − Rᵀ)/2)`, `θ/sin θ` by its series, so no
///   0/0 and `log(I) = 0` exactly;
/// - generic: the same formula with `θ = atan2(‖a‖, (tr R − 1)/2)`;
/// - near and at a half turn (`cos θ < −0.9`, including `tr R = −1`): the axis is read from the
///   symmetric part `(R + Rᵀ)/2 = cos θ I + (1 − cos θ) u uᵀ`, its sign from `a`. At exactly
///   `θ = π` both `±π u` are logarithms; the one returned is a representative whose
///   largest-magnitude component is positive. The norm of the result is then `π`. The same
///   representative is used when `‖a‖ = sin θ ≤` [`HALF_TURN_SIGN_TOL`] (within about `1e-12` rad
///   of a half turn), where the sign of `a` is rounding noise; the two candidates then differ
///   by a rotation of at most `2e-12` rad.
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let a = vee3(r);
    let s = a.norm();
    let c = (0.5 * (r.trace() - 1.0)).clamp(-1.0, 1.0);
    let th = libm::atan2(s, c);
    if c > -0.9 {
        // θ/sin θ with sin θ = s; θ < 2.7 here so s > 0 unless θ = 0.
        let k = if th < SMALL_ANGLE {
            1.0 / sinc(th)
        } else if s > 0.0 {
            th / s
        } else {
            0.0 // only reachable for non-rotation input
        };
        return a * k;
    }
    // Near a half turn: u uᵀ = (sym(R) − cos θ I)/(1 − cos θ), with 1 − cos θ ≥ 1.9.
    let sym = (r + r.transpose()) * 0.5;
    let b = (sym - Matrix3::identity() * c) / (1.0 - c);
    let mut k = 0;
    for i in 1..3 {
        if b[(i, i)] > b[(k, k)] {
            k = i;
        }
    }
    let bkk = b[(k, k)];
    let mut u: Vector3<f64> = if bkk > 0.0 {
        b.column(k) / libm::sqrt(bkk)
    } else {
        // Not a rotation matrix; return a finite, documented-as-meaningless axis.
        Vector3::x()
    };
    let un = u.norm();
    if un > 0.0 {
        u /= un;
    }
    // Within HALF_TURN_SIGN_TOL of π the sign of `a` is rounding noise: use the representative.
    let d = u.dot(&a);
    if (s > HALF_TURN_SIGN_TOL && d < 0.0) || (s <= HALF_TURN_SIGN_TOL && u[u.iamax()] < 0.0) {
        u = -u;
    }
    u * th
}

/// Orthonormality error `‖RᵀR − I‖` (Frobenius norm); zero for an exact rotation.
#[inline]
pub fn orthonormality_error(r: &Matrix3<f64>) -> f64 {
    (r.transpose() * r - Matrix3::identity()).norm()
}

/// Whether `r` is a finite rotation matrix within `tol`: `‖RᵀR − I‖ ≤ tol` and
/// `|det R − 1| ≤ tol`.
pub fn is_rotation(r: &Matrix3<f64>, tol: f64) -> bool {
    r.iter().all(|x| x.is_finite())
        && orthonormality_error(r) <= tol
        && (r.determinant() - 1.0).abs() <= tol
}

/// The rotation nearest to `m` in the Frobenius norm: `U diag(1, 1, det(UVᵀ)) Vᵀ` from the SVD
/// `m = U Σ Vᵀ` (the special orthogonal Procrustes solution). Use it to sanitise measured or
/// drifted attitude matrices.
///
/// Errors: [`LieError::NonFinite`] if `m` has a non-finite entry; [`LieError::Singular`] if the SVD
/// does not converge or `m` has rank below 2 (the nearest rotation is then not unique).
pub fn project_to_so3(m: &Matrix3<f64>) -> Result<Matrix3<f64>, LieError> {
    if !m.iter().all(|x| x.is_finite()) {
        return Err(LieError::NonFinite);
    }
    let scale = m.amax();
    if scale == 0.0 {
        return Err(LieError::Singular);
    }
    // Scale to unit size so the SVD's absolute tolerance is meaningful.
    let svd = (m / scale)
        .try_svd(true, true, f64::EPSILON, 200)
        .ok_or(LieError::Singular)?;
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return Err(LieError::Singular),
    };
    let sv = svd.singular_values;
    // Rank test: the two largest singular values must be non-negligible.
    let mut sorted = [sv[0].abs(), sv[1].abs(), sv[2].abs()];
    sorted.sort_unstable_by(|x, y| y.partial_cmp(x).unwrap_or(core::cmp::Ordering::Equal));
    if sorted[1] <= 1e-12 * sorted[0] {
        return Err(LieError::Singular);
    }
    let d = (u * v_t).determinant();
    // Flip the direction of the smallest singular value when UVᵀ is a reflection.
    let mut imin = 0;
    for i in 1..3 {
        if sv[i].abs() < sv[imin].abs() {
            imin = i;
        }
    }
    let mut dg = Vector3::new(1.0, 1.0, 1.0);
    if d < 0.0 {
        dg[imin] = -1.0;
    }
    let r = u * Matrix3::from_diagonal(&dg) * v_t;
    if r.iter().all(|x| x.is_finite()) {
        Ok(r)
    } else {
        Err(LieError::NonFinite)
    }
}

/// Matrix exponential by scaling and squaring of the Taylor series: an independent reference
/// for the closed forms in tests (nalgebra's `exp` needs its `std` feature).
#[cfg(test)]
pub(crate) fn expm<const D: usize>(
    m: &nalgebra::SMatrix<f64, D, D>,
) -> nalgebra::SMatrix<f64, D, D> {
    let nrm = m.norm();
    let mut s = 0;
    while nrm / f64::from(1u32 << s) > 0.5 {
        s += 1;
    }
    let a = m / f64::from(1u32 << s);
    let mut term = nalgebra::SMatrix::<f64, D, D>::identity();
    let mut sum = term;
    for k in 1..30 {
        term = term * a / f64::from(k);
        sum += term;
    }
    for _ in 0..s {
        sum = sum * sum;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v3() -> impl Strategy<Value = Vector3<f64>> {
        (-5.0..5.0f64, -5.0..5.0f64, -5.0..5.0f64).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    }

    fn rot_strategy() -> impl Strategy<Value = Matrix3<f64>> {
        (v3(), 0.0..core::f64::consts::PI).prop_map(|(w, th)| {
            let n = w.norm();
            let u = if n > 1e-3 { w / n } else { Vector3::z() };
            exp_so3(&(u * th))
        })
    }

    /// Rotation vector with norm below `max` (rad), uniform-ish in direction.
    fn rotvec(max: f64) -> impl Strategy<Value = Vector3<f64>> {
        (v3(), 0.0..max).prop_map(|(w, th)| {
            let n = w.norm();
            let u = if n > 1e-3 { w / n } else { Vector3::x() };
            u * th
        })
    }

    #[test]
    fn exp_at_zero_and_small_angles() {
        assert_eq!(exp_so3(&Vector3::zeros()), Matrix3::identity());
        assert_eq!(log_so3(&Matrix3::identity()), Vector3::zeros());
        for &th in &[1e-9, 1e-5, 1e-3, 0.0999, 0.1001] {
            let w = Vector3::new(1.0, -2.0, 0.5).normalize() * th;
            let r = exp_so3(&w);
            let truth = nalgebra::Rotation3::new(w);
            assert!((r - truth.matrix()).norm() < 1e-15, "th {th}");
            let back = log_so3(&r);
            assert!(
                (back - w).norm() < 1e-15 * (1.0 + th) + 1e-16,
                "th {th}: {back:?}"
            );
        }
    }

    #[test]
    fn series_match_closed_forms_at_switch() {
        let th = SMALL_ANGLE;
        let below = th * (1.0 - 1e-12);
        assert!((sinc(below) - libm::sin(th) / th).abs() < 1e-14);
        assert!(
            (th_minus_sin_over_cube(below) - (th - libm::sin(th)) / (th * th * th)).abs() < 1e-12
        );
        assert!((one_minus_cos_over_sq(th) - (1.0 - libm::cos(th)) / (th * th)).abs() < 1e-14);
    }

    #[test]
    fn log_at_half_turn_has_norm_pi() {
        let pi = core::f64::consts::PI;
        for r in [
            rot_x(pi),
            rot_y(pi),
            rot_z(pi),
            exp_so3(&(Vector3::new(1.0, 2.0, -2.0) / 3.0 * pi)),
        ] {
            let w = log_so3(&r);
            assert!(w.iter().all(|x| x.is_finite()));
            assert!((w.norm() - pi).abs() < 1e-12, "{w:?}");
            assert!((exp_so3(&w) - r).norm() < 1e-12);
            // Representative: the largest component is positive.
            assert!(w[w.iamax()] > 0.0);
        }
        // Exact trace −1 built by hand: diag(1, −1, −1).
        let w = log_so3(&Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)));
        assert!((w - Vector3::new(pi, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn log_near_half_turn_keeps_axis_sign() {
        let pi = core::f64::consts::PI;
        let u = Vector3::new(-0.3, 0.8, 0.2).normalize();
        for &eps in &[1e-3, 1e-6, 1e-9, 1e-11] {
            let w = u * (pi - eps);
            let back = log_so3(&exp_so3(&w));
            assert!((back - w).norm() < 1e-9, "eps {eps}: {back:?}");
        }
        // Inside the sign tolerance the result is still a logarithm of the matrix.
        let r = exp_so3(&(u * (pi - 1e-13)));
        let back = log_so3(&r);
        assert!((back.norm() - pi).abs() < 1e-12 && (exp_so3(&back) - r).norm() < 1e-11);
    }

    #[test]
    fn log_of_finite_non_rotation_is_finite() {
        for m in [
            Matrix3::zeros(),
            Matrix3::identity() * -1.0,
            Matrix3::repeat(3.0),
            -rot_x(1.0),
        ] {
            assert!(log_so3(&m).iter().all(|x| x.is_finite()), "{m:?}");
        }
    }

    #[test]
    fn projection_errors_and_fixed_points() {
        assert_eq!(project_to_so3(&Matrix3::zeros()), Err(LieError::Singular));
        let mut m = Matrix3::identity();
        m[(1, 2)] = f64::NAN;
        assert_eq!(project_to_so3(&m), Err(LieError::NonFinite));
        let rank1 = Vector3::new(1.0, 2.0, 3.0) * Vector3::new(0.5, -1.0, 2.0).transpose();
        assert_eq!(project_to_so3(&rank1), Err(LieError::Singular));
        let r = rot_x(0.3) * rot_z(-2.0);
        assert!((project_to_so3(&r).unwrap() - r).norm() < 1e-14);
        // A reflection projects to a rotation.
        let p = project_to_so3(&-r).unwrap();
        assert!(is_rotation(&p, 1e-13));
    }

    proptest! {
        #[test]
        fn exp_matches_nalgebra_rotation(w in rotvec(10.0)) {
            let truth = nalgebra::Rotation3::new(w);
            prop_assert!((exp_so3(&w) - truth.matrix()).norm() < 1e-13);
            prop_assert!(is_rotation(&exp_so3(&w), 1e-13));
        }

        #[test]
        fn exp_matches_matrix_exponential(w in rotvec(3.0)) {
            prop_assert!((exp_so3(&w) - expm(&hat3(&w))).norm() < 1e-12);
        }

        #[test]
        fn log_inverts_exp(w in rotvec(core::f64::consts::PI - 1e-6)) {
            prop_assert!((log_so3(&exp_so3(&w)) - w).norm() < 1e-9);
        }

        #[test]
        fn log_near_half_turn_round_trips(w in v3(), d in 0.0..1e-3f64) {
            prop_assume!(w.norm() > 1e-3);
            let th = core::f64::consts::PI - d;
            let r = exp_so3(&(w.normalize() * th));
            let back = log_so3(&r);
            prop_assert!(back.iter().all(|x| x.is_finite()));
            prop_assert!((back.norm() - th).abs() < 1e-12);
            prop_assert!((exp_so3(&back) - r).norm() < 1e-12);
        }

        #[test]
        fn exp_inverts_log(r in rot_strategy()) {
            let w = log_so3(&r);
            prop_assert!(w.norm() <= core::f64::consts::PI + 1e-12);
            prop_assert!((exp_so3(&w) - r).norm() < 1e-12);
        }

        #[test]
        fn projection_recovers_perturbed_rotation(
            r in rot_strategy(),
            e in (v3(), v3(), v3()).prop_map(|(a, b, c)| Matrix3::from_columns(&[a, b, c])),
        ) {
            let m = r + e * 1e-4;
            let p = project_to_so3(&m).unwrap();
            prop_assert!(is_rotation(&p, 1e-13));
            prop_assert!((p - r).norm() < 5e-3);
            // Nearest: no other rotation nearby is closer (check a few perturbed ones).
            let d0 = (p - m).norm();
            for k in 0..3 {
                let mut dw = Vector3::zeros();
                dw[k] = 1e-3;
                prop_assert!((p * exp_so3(&dw) - m).norm() >= d0 - 1e-15);
                prop_assert!((p * exp_so3(&-dw) - m).norm() >= d0 - 1e-15);
            }
        }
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
