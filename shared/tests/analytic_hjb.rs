//! Theorem 4.1 against independent truths: the HJB residual (4.10) with ∂U/∂q, ∂U/∂V written
//! out here and q̇ from the kinematics (inverse right Jacobian of SO(3)); the value against the
//! quadratic form (4.13) and its finite-difference gradient; the feedforward against its matrix
//! form (4.6).

use std::f64::consts::PI;

use fahex_core::analytic::{AnalyticError, CubeRootWeight, ErrorCoords, OptimalPd};
use nalgebra::{Matrix3, Matrix6, Rotation3, SMatrix, Vector3, Vector6};
use proptest::prelude::*;

mod analytic_common;
use analytic_common::{jr_inv, rotvec, skew, v3, v6};

/// Diagonal weights spread over five decades, as the hexarotor's are (1e-5 … 1).
fn weight() -> impl Strategy<Value = Vector6<f64>> {
    proptest::array::uniform6(-5.0..1.0f64)
        .prop_map(|e| Vector6::from_iterator(e.iter().map(|x| 10f64.powf(*x))))
}

struct Case {
    law: OptimalPd,
    coords: ErrorCoords,
    m: Vector6<f64>,
    q: Vector6<f64>,
    v: Vector6<f64>,
    qdot: Vector6<f64>,
    c: f64,
}

fn case(m: Vector6<f64>, psi: Vector3<f64>, p: Vector3<f64>, v: Vector6<f64>) -> Case {
    let r = Rotation3::new(psi);
    let law = OptimalPd::new(CubeRootWeight::new(&m).unwrap());
    let coords = ErrorCoords::from_pose(r.matrix(), &p).unwrap();
    let x = r.matrix().transpose() * p;
    let q = Vector6::new(x.x, x.y, x.z, psi.x, psi.y, psi.z);
    let lin = Vector3::new(v[0], v[1], v[2]);
    let w = Vector3::new(v[3], v[4], v[5]);
    let qt = lin - w.cross(&x);
    let qr = jr_inv(&psi) * w;
    let qdot = Vector6::new(qt.x, qt.y, qt.z, qr.x, qr.y, qr.z);
    let y = psi.norm();
    let c = 1.0 / (y * y) - (1.0 + y.cos()) / (2.0 * y * y.sin());
    Case {
        law,
        coords,
        m,
        q,
        v,
        qdot,
        c,
    }
}

proptest! {
    #[test]
    fn hjb_residual_vanishes(m in weight(), psi in rotvec(PI - 0.05), p in v3(3.0), v in v6(3.0)) {
        let k = case(m, psi, p, v);
        let m13 = k.m.map(f64::cbrt);
        let m23 = m13.component_mul(&m13);
        let s3 = 3f64.sqrt();
        let du_dq = k.q * s3 + m13.component_mul(&k.v);
        let du_dv = m23.component_mul(&k.v) * s3 + m13.component_mul(&k.q);
        // u* minimises ½‖u‖²_M + ∂U/∂V·u (4.8): u* = −M⁻¹ ∂U/∂V (4.9).
        let u = k.law.input(&k.coords, &k.v);
        let u_star = -du_dv.component_div(&k.m);
        prop_assert!((u - u_star).norm() < 1e-9 * (1.0 + u_star.norm()));
        let u_ff = k.law.feedforward(&k.coords, &k.v);
        let l = 0.5 * (k.q.component_mul(&k.q).component_div(&m13).sum()
            + k.v.component_mul(&k.v).dot(&m13)
            + u.component_mul(&u).dot(&k.m));
        let h = l + du_dq.dot(&k.qdot) + du_dv.dot(&(u - u_ff));
        let scale = l + du_dq.abs().dot(&k.qdot.abs()) + du_dv.abs().dot(&(u.abs() + u_ff.abs()));
        prop_assert!(h.abs() < 1e-9, "residual {h:e} (scale {scale:e})");
        // The library's stage cost is the same L.
        prop_assert!((k.law.stage_cost(&k.coords, &k.v, &u) - l).abs() < 1e-12 * (1.0 + l));
    }

    #[test]
    fn feedforward_matches_matrix_form(m in weight(), psi in rotvec(PI - 0.05), p in v3(3.0), v in v6(3.0)) {
        let k = case(m, psi, p, v);
        let m13 = Matrix6::from_diagonal(&k.m.map(f64::cbrt));
        let mi13 = Matrix6::from_diagonal(&k.m.map(|x| 1.0 / x.cbrt()));
        let w = Vector3::new(v[3], v[4], v[5]);
        let mut blk = Matrix6::zeros();
        blk.fixed_view_mut::<3, 3>(0, 0).copy_from(&skew(&w));
        blk.fixed_view_mut::<3, 3>(3, 3).copy_from(&(skew(&w) * 0.5 + skew(&(skew(&psi) * w)) * k.c));
        let expect = mi13 * blk * m13 * v;
        let got = k.law.feedforward(&k.coords, &k.v);
        prop_assert!((got - expect).norm() < 1e-9 * (1.0 + expect.norm()), "{got} vs {expect}");
    }

    #[test]
    fn value_is_the_quadratic_form_and_positive(m in weight(), psi in rotvec(PI - 0.05), p in v3(3.0), v in v6(3.0)) {
        let k = case(m, psi, p, v);
        let m13 = Matrix6::from_diagonal(&k.m.map(f64::cbrt));
        let s3 = 3f64.sqrt();
        let mut pm = SMatrix::<f64, 12, 12>::zeros();
        pm.fixed_view_mut::<6, 6>(0, 0).copy_from(&(Matrix6::identity() * s3));
        pm.fixed_view_mut::<6, 6>(0, 6).copy_from(&m13);
        pm.fixed_view_mut::<6, 6>(6, 0).copy_from(&m13);
        pm.fixed_view_mut::<6, 6>(6, 6).copy_from(&(m13 * m13 * s3));
        let x = SMatrix::<f64, 12, 1>::from_iterator(k.q.iter().chain(k.v.iter()).copied());
        let u = 0.5 * (x.transpose() * pm * x)[(0, 0)];
        let got = k.law.value(&k.coords, &k.v);
        prop_assert!((got - u).abs() < 1e-10 * (1.0 + u.abs()));
        prop_assert!(got > 0.0);
        // P(M) is positive definite: det = det(2M^{2/3}) > 0 by the Schur complement.
        prop_assert!(pm.cholesky().is_some());
    }
}

#[test]
fn value_gradient_matches_finite_differences() {
    // ∂U/∂(q, V) of the library's value, by central differences in (q, V) space, against the
    // expressions used for the residual (Theorem 4.1's proof).
    let m = Vector6::new(0.02, 0.05, 0.3, 1e-4, 2e-4, 7e-5);
    let law = OptimalPd::new(CubeRootWeight::new(&m).unwrap());
    let q = Vector6::new(0.7, -1.2, 0.4, 0.3, -0.2, 0.5);
    let v = Vector6::new(1.0, 0.5, -0.3, 0.8, -0.1, 0.2);
    // Build a pose whose coordinates are exactly (q) and evaluate U through the public API.
    let value_at = |q: &Vector6<f64>, v: &Vector6<f64>| {
        let psi = Vector3::new(q[3], q[4], q[5]);
        let r = Rotation3::new(psi);
        let p = r.matrix() * Vector3::new(q[0], q[1], q[2]);
        let c = ErrorCoords::from_pose(r.matrix(), &p).unwrap();
        law.value(&c, v)
    };
    let m13 = m.map(f64::cbrt);
    let s3 = 3f64.sqrt();
    let du_dq = q * s3 + m13.component_mul(&v);
    let du_dv = m13.component_mul(&m13).component_mul(&v) * s3 + m13.component_mul(&q);
    let h = 1e-6;
    for i in 0..6 {
        let e = Vector6::ith(i, h);
        let fq = (value_at(&(q + e), &v) - value_at(&(q - e), &v)) / (2.0 * h);
        let fv = (value_at(&q, &(v + e)) - value_at(&q, &(v - e))) / (2.0 * h);
        assert!((fq - du_dq[i]).abs() < 1e-7, "q{i}: {fq} vs {}", du_dq[i]);
        assert!((fv - du_dv[i]).abs() < 1e-7, "v{i}: {fv} vs {}", du_dv[i]);
    }
}

#[test]
fn hexarotor_weight_and_errors() {
    let ggt = Vector6::new(4.0, 4.0, 7.1, 3642.0, 3642.0, 1352.0);
    let law = OptimalPd::for_hexarotor(&ggt, 0.1).unwrap();
    for i in 0..6 {
        assert!((law.weight().diag()[i] - 0.1 / ggt[i]).abs() < 1e-15);
        let k = law.weight().cbrt()[i];
        assert!((k * k * k - 0.1 / ggt[i]).abs() < 1e-15);
    }
    // (4.14): u* = −μ^{-2/3}(ΓΓᵀ)^{2/3} q − √3 μ^{-1/3}(ΓΓᵀ)^{1/3} V.
    let c = ErrorCoords::from_pose(&Matrix3::identity(), &Vector3::new(1.0, 0.0, 0.0)).unwrap();
    let v = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let u = law.input(&c, &v);
    assert!((u[0] + (4.0f64 / 0.1).powf(2.0 / 3.0)).abs() < 1e-12);
    assert!((u[5] + 3f64.sqrt() * (1352.0f64 / 0.1).cbrt()).abs() < 1e-10);

    let mut full = Matrix6::from_diagonal(&ggt);
    assert!(OptimalPd::from_gamma_gamma_t(&full, 0.1).is_ok());
    full[(0, 3)] = 1e-3;
    assert_eq!(
        OptimalPd::from_gamma_gamma_t(&full, 0.1),
        Err(AnalyticError::NotDiagonal)
    );
    assert_eq!(
        OptimalPd::for_hexarotor(&ggt, 0.0),
        Err(AnalyticError::NotPositive)
    );
    assert_eq!(
        OptimalPd::for_hexarotor(&ggt, f64::NAN),
        Err(AnalyticError::NonFinite)
    );
    assert_eq!(CubeRootWeight::new(&-ggt), Err(AnalyticError::NotPositive));
    let twist_nan = Vector6::new(f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0);
    assert_eq!(
        law.evaluate(&Matrix3::identity(), &Vector3::zeros(), &twist_nan),
        Err(AnalyticError::NonFinite)
    );
    // Overflowing states are refused rather than returned as infinities.
    let huge = Vector6::new(1e300, 0.0, 0.0, 0.0, 0.0, 0.0);
    assert_eq!(
        law.evaluate(&Matrix3::identity(), &Vector3::zeros(), &huge),
        Err(AnalyticError::NonFinite)
    );
}

#[test]
fn evaluate_is_consistent_and_finite_at_the_origin_and_half_turn() {
    let law = OptimalPd::new(CubeRootWeight::new(&Vector6::repeat(0.5)).unwrap());
    let out = law
        .evaluate(&Matrix3::identity(), &Vector3::zeros(), &Vector6::zeros())
        .unwrap();
    assert_eq!(out.u_c, Vector6::zeros());
    assert_eq!(out.u_ff, Vector6::zeros());
    assert_eq!(out.value, 0.0);
    let half = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let v = Vector6::new(0.1, 0.2, 0.3, 0.4, 0.5, 0.6);
    let out = law
        .evaluate(&half, &Vector3::new(1.0, 2.0, 3.0), &v)
        .unwrap();
    assert_eq!(out.angle, PI);
    assert_eq!(out.accel, out.u_c - out.u_ff);
    assert!(out.accel.iter().all(|x| x.is_finite()));
}
