//! The closed loop (4.2) under the optimal law (4.11), integrated on SE(3): the accumulated cost
//! (4.5) equals the value U(x₀) (4.12), U decreases along the trajectory, the library's
//! Runge–Kutta–Munthe-Kaas integrator agrees with a fine Lie–Euler integration through an
//! independent matrix exponential, and Simulations 4A/4B of Section 4.3.3 reproduce.

use std::f64::consts::PI;

use fahex_core::analytic::{
    AnalyticError, ClosedLoopLaw, ClosedLoopState, CubeRootWeight, OptimalPd,
};
use nalgebra::{Matrix3, Rotation3, Vector3, Vector6};
use proptest::prelude::*;

mod analytic_common;
use analytic_common::{flow, ggt_at_zq, v3, w_d, Class};

struct Run {
    value0: f64,
    cost: f64,
    final_value: f64,
    monotone: bool,
    max_angle: f64,
}

/// Integrates until `t_end` with step `h`, tracking U and its monotonic decrease (down to the
/// rounding floor 1e-12·U₀).
fn run(law: &OptimalPd, x0: ClosedLoopState, h: f64, t_end: f64) -> Run {
    let value = |s: &ClosedLoopState| law.evaluate(&s.rot, &s.pos, &s.twist).unwrap().value;
    let value0 = value(&x0);
    let mut s = x0;
    let mut last = value0;
    let mut monotone = true;
    let mut max_angle: f64 = 0.0;
    let steps = (t_end / h).round() as usize;
    for _ in 0..steps {
        s = s.step(law, h).unwrap();
        let u = value(&s);
        if u > 1e-12 * value0 && u >= last {
            monotone = false;
        }
        last = u;
        max_angle = max_angle.max(law.evaluate(&s.rot, &s.pos, &s.twist).unwrap().angle);
    }
    Run {
        value0,
        cost: s.cost,
        final_value: last,
        monotone,
        max_angle,
    }
}

fn sim4_initial() -> ClosedLoopState {
    let r = Rotation3::from_axis_angle(&Vector3::x_axis(), PI / 8.0)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), PI / 10.0);
    ClosedLoopState::new(
        *r.matrix(),
        Vector3::new(1.0, 2.0, -0.5),
        Vector6::new(2.0, 0.0, 0.5, 0.0, 0.0, 0.0),
    )
}

fn hexarotor_law(class: Class, beta: f64, gamma: f64) -> OptimalPd {
    OptimalPd::from_gamma_gamma_t(&ggt_at_zq(class, beta, gamma), 0.1).unwrap()
}

/// Simulation 4 of structure (class, β, γ) from the standard start: W_D within `w_d_tol` of
/// `w_d_expected`, U(x₀) within 0.005 of `value0`, J = U(x₀) to 1e-6, U decreasing and below
/// `final_below` after `t_end`.
fn simulation_4(
    (class, beta, gamma): (Class, f64, f64),
    (w_d_expected, w_d_tol): (f64, f64),
    t_end: f64,
    value0: f64,
    final_below: f64,
) -> Run {
    let law = hexarotor_law(class, beta, gamma);
    assert!((w_d(class, beta, gamma) - w_d_expected).abs() < w_d_tol);
    let r = run(&law, sim4_initial(), 1e-3, t_end);
    assert!((r.value0 - value0).abs() < 0.005, "U(x0) = {}", r.value0);
    assert!(
        (r.cost / r.value0 - 1.0).abs() < 1e-6,
        "J = {} vs U = {}",
        r.cost,
        r.value0
    );
    assert!(r.monotone);
    assert!(r.final_value < final_below);
    r
}

#[test]
fn simulation_4a_optimal_structure() {
    let r = simulation_4(
        (Class::Sctr, 0.0, 0.8148),
        (1.43e6, 0.005e6),
        12.0,
        5.75,
        1e-12,
    );
    assert!(
        (r.cost / r.value0 - 1.0).abs() < 0.005,
        "J = {} vs U = {}",
        r.cost,
        r.value0
    );
}

#[test]
fn simulation_4b_pctr_structure() {
    simulation_4(
        (Class::Pctr, PI / 10.0, 0.0),
        (1.14e5, 0.005e5),
        15.0,
        6.99,
        1e-10,
    );
}

#[test]
fn runge_kutta_agrees_with_fine_lie_euler() {
    // Lie–Euler g ← g·exp(V̂h) (matrix exponential by series), V ← V + hV̇, with h = 2e-6:
    // first order, so it matches the fourth-order scheme to O(h).
    let law = hexarotor_law(Class::Sctr, 0.0, 0.8148);
    let x0 = sim4_initial();
    let t = 0.2;
    let mut rk = x0;
    for _ in 0..200 {
        rk = rk.step(&law, t / 200.0).unwrap();
    }
    let h = 2e-6;
    let (mut r, mut p, mut v, mut cost) = (x0.rot, x0.pos, x0.twist, 0.0);
    for _ in 0..((t / h).round() as usize) {
        let (acc, l) = law.closed_loop(&r, &p, &v).unwrap();
        (r, p) = flow(&r, &p, &v, h);
        v += acc * h;
        cost += l * h;
    }
    assert!((rk.rot - r).norm() < 1e-4, "{}", (rk.rot - r).norm());
    assert!((rk.pos - p).norm() < 1e-4, "{}", (rk.pos - p).norm());
    assert!(
        (rk.twist - v).norm() < 1e-3 * (1.0 + v.norm()),
        "{}",
        (rk.twist - v).norm()
    );
    assert!((rk.cost - cost).abs() < 1e-4 * cost);
    // The pose stays on SE(3).
    assert!((rk.rot.transpose() * rk.rot - Matrix3::identity()).norm() < 1e-12);
}

#[test]
fn step_rejects_bad_step_sizes() {
    let law = hexarotor_law(Class::Sctr, 0.0, 0.8148);
    let s = sim4_initial();
    assert_eq!(s.step(&law, 0.0), Err(AnalyticError::NotPositive));
    assert_eq!(s.step(&law, -1e-3), Err(AnalyticError::NotPositive));
    assert_eq!(s.step(&law, f64::NAN), Err(AnalyticError::NonFinite));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    #[test]
    fn integrated_cost_equals_value_for_random_weights(
        e in proptest::array::uniform6(-3.0..0.0f64),
        psi in v3(0.6),
        p in v3(2.0),
        v in v3(1.0),
        w in v3(0.5),
    ) {
        let m = Vector6::from_iterator(e.iter().map(|x| 10f64.powf(*x)));
        let law = OptimalPd::new(CubeRootWeight::new(&m).unwrap());
        let x0 = ClosedLoopState::new(
            *Rotation3::new(psi).matrix(),
            p,
            Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z),
        );
        // Slowest decay rate of U is √3·min M^{-1/3} ≥ √3: 30 s leaves e^{-50}.
        let r = run(&law, x0, 2e-3, 30.0);
        prop_assert!(r.max_angle < PI - 0.1, "trajectory reached the half turn");
        prop_assert!((r.cost / r.value0 - 1.0).abs() < 0.005, "J = {} vs U = {}", r.cost, r.value0);
        prop_assert!((r.cost / r.value0 - 1.0).abs() < 1e-5, "J = {} vs U = {}", r.cost, r.value0);
        prop_assert!(r.monotone);
    }
}
