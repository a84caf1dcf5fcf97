//! Error coordinates q(g) and the log-derivative coefficients of chapter 4, against
//! independent formulas (nalgebra's axis-angle exp/log, the inverse right Jacobian, central
//! finite differences along the flow).

use std::f64::consts::PI;

use fahex_core::analytic::{alpha, dlog_coeff, AnalyticError, ErrorCoords};
use nalgebra::{Matrix3, Rotation3, Vector3, Vector6};
use proptest::prelude::*;

mod analytic_common;
use analytic_common::{flow, jr_inv, rotvec, v3, v6};

#[test]
fn alpha_and_coefficient_limits() {
    assert_eq!(alpha(0.0), 1.0);
    assert!((dlog_coeff(0.0) - 1.0 / 12.0).abs() < 1e-16);
    assert!(alpha(PI).abs() < 1e-15);
    assert!((dlog_coeff(PI) - 1.0 / (PI * PI)).abs() < 1e-15);
    // Out-of-range and NaN readings stay finite.
    assert!(alpha(f64::NAN).is_finite() && dlog_coeff(f64::NAN).is_finite());
    assert!((alpha(-0.5) - alpha(0.5)).abs() < 1e-16);
    assert!((alpha(7.0) - alpha(PI)).abs() < 1e-16);
    // Seed values: α(π/2) = (π/4)·cot(π/4) = π/4.
    assert!((alpha(PI / 2.0) - PI / 4.0).abs() < 1e-15);
}

#[test]
fn series_and_closed_form_agree_across_the_switch() {
    // The closed form (1 − (y/2)cot(y/2))/y² evaluated in extended care on both sides of the
    // series threshold 0.1 rad.
    for &y in &[0.02f64, 0.05, 0.0999999, 0.1, 0.1000001, 0.2] {
        let closed = (1.0 - 0.5 * y / (0.5 * y).tan()) / (y * y);
        // The closed form loses ~1e-16/(1 − α) ≈ 1e-13 relative to cancellation at y ≈ 0.1.
        assert!(
            (dlog_coeff(y) - closed).abs() < 1e-12,
            "y = {y}: {}",
            dlog_coeff(y) - closed
        );
        assert!(
            (alpha(y) - 0.5 * y / (0.5 * y).tan()).abs() < 1e-15,
            "y = {y}"
        );
    }
}

#[test]
fn rejects_non_rotations_and_non_finite_poses() {
    let p = Vector3::new(1.0, 2.0, 3.0);
    let bad = Matrix3::identity() * 1.01;
    assert_eq!(
        ErrorCoords::from_pose(&bad, &p),
        Err(AnalyticError::NotRotation)
    );
    let reflect = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
    assert_eq!(
        ErrorCoords::from_pose(&reflect, &p),
        Err(AnalyticError::NotRotation)
    );
    let mut nan = Matrix3::identity();
    nan[(0, 1)] = f64::NAN;
    assert_eq!(
        ErrorCoords::from_pose(&nan, &p),
        Err(AnalyticError::NonFinite)
    );
    let inf = Vector3::new(f64::INFINITY, 0.0, 0.0);
    assert_eq!(
        ErrorCoords::from_pose(&Matrix3::identity(), &inf),
        Err(AnalyticError::NonFinite)
    );
}

#[test]
fn half_turn_is_finite_and_documented() {
    // tr R = −1 exactly (no skew part at all): the coordinates pick the axis whose largest
    // component is positive.
    for (diag, expect) in [
        (Vector3::new(1.0, -1.0, -1.0), Vector3::new(PI, 0.0, 0.0)),
        (Vector3::new(-1.0, 1.0, -1.0), Vector3::new(0.0, PI, 0.0)),
        (Vector3::new(-1.0, -1.0, 1.0), Vector3::new(0.0, 0.0, PI)),
    ] {
        let r = Matrix3::from_diagonal(&diag);
        let c = ErrorCoords::from_pose(&r, &Vector3::zeros()).unwrap();
        assert_eq!(c.rotation_vector(), expect);
        assert_eq!(c.half_turn_distance(), 0.0);
        assert!((c.dlog_coeff() - 1.0 / (PI * PI)).abs() < 1e-15);
        let w = Vector6::new(0.0, 0.0, 0.0, 0.3, -0.2, 0.1);
        assert!(c.rate(&w).iter().all(|x| x.is_finite()));
    }
    // A general exact half turn about a = (2, −1, 2)/3: R = 2aaᵀ − I.
    let a = Vector3::new(2.0, -1.0, 2.0) / 3.0;
    let r = a * a.transpose() * 2.0 - Matrix3::identity();
    let c = ErrorCoords::from_pose(&r, &Vector3::zeros()).unwrap();
    assert!((c.rotation_vector() - a * PI).norm() < 1e-12);
    // A rounded half turn about −z (skew part ~1e-16, rounding noise) reads as the
    // representative +πz; 1e-6 rad short of it, the skew part's sign decides: −z.
    let r = Rotation3::from_axis_angle(&-Vector3::z_axis(), PI);
    let c = ErrorCoords::from_pose(r.matrix(), &Vector3::zeros()).unwrap();
    assert!((c.rotation_vector() - Vector3::new(0.0, 0.0, PI)).norm() < 1e-12);
    let r = Rotation3::from_axis_angle(&-Vector3::z_axis(), PI - 1e-6);
    let c = ErrorCoords::from_pose(r.matrix(), &Vector3::zeros()).unwrap();
    assert!((c.rotation_vector() - Vector3::new(0.0, 0.0, -(PI - 1e-6))).norm() < 1e-12);
    // Just short of the half turn the rotation vector is still the exact one.
    let axis = Vector3::new(1.0, -2.0, 0.5).normalize();
    let psi = axis * (PI - 1e-9);
    let r = Rotation3::new(psi);
    let c = ErrorCoords::from_pose(r.matrix(), &Vector3::zeros()).unwrap();
    assert!((c.rotation_vector() - psi).norm() < 1e-7);
}

proptest! {
    #[test]
    fn coordinates_invert_exp(psi in rotvec(PI - 1e-6), p in v3(5.0)) {
        let r = Rotation3::new(psi);
        let c = ErrorCoords::from_pose(r.matrix(), &p).unwrap();
        prop_assert!((c.rotation_vector() - psi).norm() < 1e-9 * (1.0 + 1.0 / (PI - psi.norm())));
        prop_assert!((c.body_position() - r.matrix().transpose() * p).norm() < 1e-12);
        prop_assert!((c.angle() - psi.norm()).abs() < 1e-9);
        let y = psi.norm();
        if y > 1e-3 {
            let closed = 1.0 / (y * y) - (1.0 + y.cos()) / (2.0 * y * y.sin());
            prop_assert!((c.dlog_coeff() - closed).abs() < 1e-9);
        }
    }

    #[test]
    fn coordinate_rate_matches_inverse_right_jacobian(psi in rotvec(3.0), p in v3(3.0), v in v6(2.0)) {
        let r = Rotation3::new(psi);
        let c = ErrorCoords::from_pose(r.matrix(), &p).unwrap();
        let rate = c.rate(&v);
        let lin = Vector3::new(v[0], v[1], v[2]);
        let w = Vector3::new(v[3], v[4], v[5]);
        let x = r.matrix().transpose() * p;
        let expect_t = lin - w.cross(&x);
        let expect_r = jr_inv(&c.rotation_vector()) * w;
        prop_assert!((rate.fixed_rows::<3>(0) - expect_t).norm() < 1e-12);
        prop_assert!((rate.fixed_rows::<3>(3) - expect_r).norm() < 1e-9 * (1.0 + w.norm()));
    }

    #[test]
    fn coordinate_rate_matches_finite_differences(psi in rotvec(3.0), p in v3(3.0), v in v6(2.0)) {
        // Flow g(t) = g·exp(tV̂): R(t) = R·exp(tω̂), p(t) = p + R·J(tω)·t v.
        let r = Rotation3::new(psi);
        let at = |t: f64| {
            let (rt, pt) = flow(r.matrix(), &p, &v, t);
            ErrorCoords::from_pose(&rt, &pt).unwrap().q()
        };
        let h = 1e-5;
        let fd = (at(h) - at(-h)) / (2.0 * h);
        let c = ErrorCoords::from_pose(r.matrix(), &p).unwrap();
        prop_assert!((c.rate(&v) - fd).norm() < 1e-6 * (1.0 + fd.norm()), "{} vs {}", c.rate(&v), fd);
    }
}
