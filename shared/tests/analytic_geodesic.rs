//! Proposition 4.2: the double-geodesic PD law with the body-frame position error, and the
//! stability condition (4.3).

use std::f64::consts::PI;

use fahex_core::analytic::{AnalyticError, ClosedLoopState, ErrorCoords, GeodesicPd};
use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use proptest::prelude::*;

mod analytic_common;
use analytic_common::v3;

#[test]
fn acceleration_is_the_pd_law() {
    let k_v = Matrix3::new(2.0, 0.5, 0.0, 0.5, 3.0, 0.1, 0.0, 0.1, 1.0);
    let k_w = Matrix3::from_diagonal(&Vector3::new(4.0, 5.0, 6.0));
    let k_d = Matrix6::from_diagonal(&Vector6::new(1.0, 1.5, 2.0, 2.5, 3.0, 3.5));
    let pd = GeodesicPd::new(k_v, k_w, k_d).unwrap();
    assert!((pd.k_w_min() - 4.0).abs() < 1e-12);
    let psi = Vector3::new(0.3, -0.4, 0.2);
    let r = Rotation3::new(psi);
    let p = Vector3::new(1.0, -2.0, 0.5);
    let v = Vector6::new(0.1, 0.2, 0.3, -0.1, 0.4, 0.0);
    let c = ErrorCoords::from_pose(r.matrix(), &p).unwrap();
    let a = pd.acceleration(&c, &v);
    let t = -(k_v * (r.matrix().transpose() * p));
    let rr = -(k_w * psi);
    let expect = Vector6::new(t.x, t.y, t.z, rr.x, rr.y, rr.z) - k_d * v;
    assert!((a - expect).norm() < 1e-12);
}

#[test]
fn gains_must_be_symmetric_positive_definite() {
    let i3 = Matrix3::identity();
    let i6 = Matrix6::identity();
    assert!(GeodesicPd::new(i3, i3, i6).is_ok());
    let indefinite = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
    assert_eq!(
        GeodesicPd::new(indefinite, i3, i6),
        Err(AnalyticError::NotPositive)
    );
    assert_eq!(
        GeodesicPd::new(i3, indefinite, i6),
        Err(AnalyticError::NotPositive)
    );
    let mut asym = i3;
    asym[(0, 1)] = 0.5;
    assert_eq!(
        GeodesicPd::new(i3, asym, i6),
        Err(AnalyticError::NotPositive)
    );
    let mut nan = i6;
    nan[(2, 2)] = f64::NAN;
    assert_eq!(GeodesicPd::new(i3, i3, nan), Err(AnalyticError::NonFinite));
    // λ_min of a non-diagonal K_ω: eigenvalues of [[2, 1], [1, 2]] ⊕ 5 are 1, 3, 5.
    let k_w = Matrix3::new(2.0, 1.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 5.0);
    assert!((GeodesicPd::new(i3, k_w, i6).unwrap().k_w_min() - 1.0).abs() < 1e-12);
}

#[test]
fn stability_condition_seed_values_and_half_turn() {
    // ψ = 0, ‖ω‖ = π: needs λ_min(K_ω) > π²/π² = 1.
    let c0 = ErrorCoords::from_pose(&Matrix3::identity(), &Vector3::zeros()).unwrap();
    let w = Vector3::new(0.0, PI, 0.0);
    assert!((GeodesicPd::required_k_w_min(&c0, &w).unwrap() - 1.0).abs() < 1e-15);
    let k = |kw: f64| {
        GeodesicPd::diagonal(
            &Vector3::repeat(1.0),
            &Vector3::repeat(kw),
            &Vector6::repeat(2.0),
        )
        .unwrap()
    };
    assert!(k(1.01).satisfies_stability_condition(&c0, &w));
    assert!(!k(0.99).satisfies_stability_condition(&c0, &w));
    // ‖ψ‖ = π/2, ‖ω‖ = 1: needs λ_min > 1/(π² − π²/4) = 4/(3π²).
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), PI / 2.0);
    let c = ErrorCoords::from_pose(r.matrix(), &Vector3::zeros()).unwrap();
    let need = GeodesicPd::required_k_w_min(&c, &Vector3::x()).unwrap();
    assert!((need - 4.0 / (3.0 * PI * PI)).abs() < 1e-12);
    // The half turn: the condition is undefined and never satisfied.
    let half = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0));
    let ch = ErrorCoords::from_pose(&half, &Vector3::zeros()).unwrap();
    assert_eq!(
        GeodesicPd::required_k_w_min(&ch, &Vector3::zeros()),
        Err(AnalyticError::HalfTurn)
    );
    assert!(!k(1e6).satisfies_stability_condition(&ch, &Vector3::zeros()));
    assert_eq!(
        GeodesicPd::required_k_w_min(&c0, &Vector3::new(f64::NAN, 0.0, 0.0)),
        Err(AnalyticError::NonFinite)
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// With K_ω = k·I and a block-diagonal K_d, ½k‖ψ‖² + ½‖ω‖² never grows, so when (4.3)
    /// holds the attitude never reaches the half turn and the loop converges to the origin.
    #[test]
    fn condition_keeps_the_attitude_off_the_half_turn(
        axis in v3(1.0).prop_filter("axis", |a| a.norm() > 0.1),
        angle in 0.5..3.0f64,
        w in v3(6.0),
        p in v3(2.0),
        margin in 1.05..3.0f64,
        kd in 0.5..4.0f64,
    ) {
        let psi = axis.normalize() * angle;
        let r = *Rotation3::new(psi).matrix();
        let c = ErrorCoords::from_pose(&r, &p).unwrap();
        let k = GeodesicPd::required_k_w_min(&c, &w).unwrap().max(0.05) * margin;
        let pd = GeodesicPd::diagonal(&Vector3::repeat(2.0), &Vector3::repeat(k), &Vector6::repeat(kd)).unwrap();
        prop_assert!(pd.satisfies_stability_condition(&c, &w));
        let mut s = ClosedLoopState::new(r, p, Vector6::new(0.0, 0.0, 0.0, w.x, w.y, w.z));
        let rate = (k.sqrt() + kd).max(3.0);
        let h = 0.02 / rate;
        let energy = |s: &ClosedLoopState| {
            let c = ErrorCoords::from_pose(&s.rot, &s.pos).unwrap();
            0.5 * k * c.angle() * c.angle() + 0.5 * s.twist.fixed_rows::<3>(3).norm_squared()
        };
        let e0 = energy(&s);
        let t_end = 40.0 / kd.min(k / kd).min(1.0) ;
        let steps = ((t_end / h) as usize).min(400_000);
        let mut max_angle: f64 = 0.0;
        for _ in 0..steps {
            s = s.step(&pd, h).unwrap();
            let c = ErrorCoords::from_pose(&s.rot, &s.pos).unwrap();
            max_angle = max_angle.max(c.angle());
            prop_assert!(energy(&s) <= e0 * (1.0 + 1e-9));
        }
        prop_assert!(max_angle < PI);
        let c = ErrorCoords::from_pose(&s.rot, &s.pos).unwrap();
        prop_assert!(c.q().norm() < 1e-3 && s.twist.norm() < 1e-3, "q {} V {}", c.q(), s.twist);
    }
}
