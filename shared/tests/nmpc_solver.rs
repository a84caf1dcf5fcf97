//! The NMPC solver: status, bounds, robustness, agreement with the reference configuration,
//! warm start and the firmware conversions.

use fahex_core::lie::twist::{cayley_accel_matrix_inv, physical_twist};
use fahex_core::lie::{rot_x, rot_y, rot_z};
use fahex_core::nmpc::{
    command, model_step, pose_from_psi, state_from_pose, NewtonWorkspace, NmpcError, Problem,
    SensitivityScratch, Settings, ShiftFill, SolveStatus, Solver, State, Workspace,
};
use fahex_core::{Matrix3, Matrix6, Vector3, Vector6};
use proptest::prelude::*;

fn v6(r: f64) -> impl Strategy<Value = Vector6<f64>> {
    proptest::array::uniform6(-r..r).prop_map(|a| Vector6::from_column_slice(&a))
}

fn unit() -> Matrix6<f64> {
    Matrix6::identity()
}

fn state(p: [f64; 3]) -> State {
    State {
        psi: Vector6::new(p[0] / 2.0, p[1] / 2.0, p[2] / 2.0, 0.0, 0.0, 0.0),
        twist: Vector6::zeros(),
    }
}

/// The problem of the random tests: T = 0.1 s, unit weights, with or without gravity and the
/// input box (the vertical axis bounded to [0, 8], the others to ±0.5 and ±0.3).
fn random_problem(gravity: bool, bounded: bool) -> Problem {
    let g = if gravity { 9.8 } else { 0.0 };
    let p = Problem::new(0.1, g, &unit(), &unit(), &unit()).unwrap();
    if bounded {
        let ub = Vector6::new(0.5, 0.5, 8.0, 0.3, 0.3, 0.3);
        let lb = Vector6::new(-0.5, -0.5, 0.0, -0.3, -0.3, -0.3);
        p.with_bounds(&lb, &ub).unwrap()
    } else {
        p
    }
}

/// `‖u − P(u − ∇J)‖_∞` recomputed from the reference gradient at the returned inputs.
fn kkt_residual<const N: usize>(p: &Problem, x0: &State, u: &[Vector6<f64>; N]) -> f64 {
    let mut ro = fahex_core::nmpc::Rollout::<N>::default();
    ro.run(p, x0, u).unwrap();
    let mut g = [Vector6::zeros(); N];
    let mut sc = SensitivityScratch::<N>::default();
    assert!(sc.gradient(p, &ro, u, &mut g));
    let mut m = 0.0f64;
    for k in 0..N {
        for i in 0..6 {
            let step = (u[k][i] - g[k][i]).clamp(p.lower()[i], p.upper()[i]);
            m = m.max((u[k][i] - step).abs());
        }
    }
    m
}

#[test]
fn non_finite_state_is_an_error_not_a_solve() {
    let p = Problem::new(0.1, 9.8, &unit(), &unit(), &unit()).unwrap();
    let mut ws = Workspace::<10, 4>::new();
    let mut x = state([1.0, 0.0, 0.0]);
    x.twist[4] = f64::NAN;
    assert_eq!(
        Solver::new(&p, &mut ws).solve(&x),
        Err(NmpcError::NonFiniteState)
    );
    x.twist[4] = f64::INFINITY;
    assert_eq!(
        Solver::new(&p, &mut ws).solve(&x),
        Err(NmpcError::NonFiniteState)
    );
}

#[test]
fn invalid_problem_data_is_rejected() {
    let i = unit();
    assert_eq!(
        Problem::new(0.0, 9.8, &i, &i, &i),
        Err(NmpcError::InvalidPeriod)
    );
    assert_eq!(
        Problem::new(f64::NAN, 9.8, &i, &i, &i),
        Err(NmpcError::InvalidPeriod)
    );
    assert_eq!(
        Problem::new(0.1, f64::NAN, &i, &i, &i),
        Err(NmpcError::InvalidGravity)
    );
    let mut asym = i;
    asym[(0, 1)] = 0.5;
    assert_eq!(
        Problem::new(0.1, 9.8, &asym, &i, &i),
        Err(NmpcError::InvalidWeight)
    );
    assert_eq!(
        Problem::new(0.1, 9.8, &i, &-i, &i),
        Err(NmpcError::InvalidWeight)
    );
    let p = Problem::new(0.1, 9.8, &i, &i, &i).unwrap();
    let one = Vector6::repeat(1.0);
    assert_eq!(p.with_bounds(&one, &-one), Err(NmpcError::InvalidBounds));
    assert_eq!(
        p.with_bounds(&(one * f64::NAN), &one),
        Err(NmpcError::InvalidBounds)
    );
    assert_eq!(
        p.with_reference_attitude(&(Matrix3::identity() * 2.0)),
        Err(NmpcError::InvalidReference)
    );
}

#[test]
fn deadline_stops_the_solve_with_finite_inputs() {
    let p = Problem::new(0.1, 9.8, &unit(), &unit(), &unit()).unwrap();
    let mut ws = Workspace::<20, 6>::new();
    let mut calls = 0;
    let mut deadline = || {
        calls += 1;
        calls > 3
    };
    let r = Solver::new(&p, &mut ws)
        .solve_with_deadline(&state([10.0, 6.0, 0.0]), &mut deadline)
        .unwrap();
    assert_eq!(r.status, SolveStatus::Deadline);
    assert_eq!(r.iterations, 3);
    assert!(ws.inputs().iter().all(|u| u.iter().all(|c| c.is_finite())));
    assert!(r.cost.is_finite());
}

#[test]
fn iteration_cap_is_reported() {
    let p = Problem::new(0.1, 9.8, &unit(), &unit(), &unit()).unwrap();
    let mut ws = Workspace::<20, 6>::new();
    let s = Settings {
        max_iterations: 2,
        tolerance: 1e-12,
        ..Settings::default()
    };
    let r = Solver::new(&p, &mut ws)
        .with_settings(s)
        .solve(&state([10.0, 6.0, 0.0]))
        .unwrap();
    assert_eq!(r.status, SolveStatus::MaxIterations);
    assert_eq!(r.iterations, 2);
}

#[test]
fn bounds_and_fixed_axes_hold_at_a_kkt_point() {
    let inf = f64::INFINITY;
    let lb = Vector6::new(-0.3, -0.3, -inf, 0.0, -0.2, -0.2);
    let ub = Vector6::new(0.3, 0.3, inf, 0.0, 0.2, 0.2);
    let p = Problem::new(0.05, 9.8, &unit(), &unit(), &unit())
        .unwrap()
        .with_bounds(&lb, &ub)
        .unwrap();
    let mut ws = Workspace::<20, 8>::new();
    let x0 = state_from_pose(
        &(rot_x(0.6) * rot_y(-0.3)),
        &Vector3::new(5.0, -3.0, 2.0),
        &Vector6::zeros(),
        0.05,
    )
    .unwrap();
    let s = Settings {
        tolerance: 1e-9,
        max_iterations: 1000,
        ..Settings::default()
    };
    let r = Solver::new(&p, &mut ws)
        .with_settings(s)
        .solve(&x0)
        .unwrap();
    assert_eq!(r.status, SolveStatus::Converged);
    let mut some_active = false;
    for u in ws.inputs() {
        for i in 0..6 {
            assert!(u[i] >= lb[i] && u[i] <= ub[i]);
            some_active |= u[i] == lb[i] || u[i] == ub[i];
        }
        assert_eq!(u[3], 0.0);
    }
    assert!(some_active, "the test should exercise active bounds");
    assert!(kkt_residual(&p, &x0, ws.inputs()) < 1e-6);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// The adjoint-gradient solver and the reference configuration (forward-sensitivity
    /// gradient) converge to the same cost, and the result is a KKT point.
    #[test]
    fn converged_cost_matches_the_reference(p0 in v6(4.0), ang in proptest::array::uniform3(-1.0..1.0f64),
                                            tw in v6(0.5), gravity in proptest::bool::ANY,
                                            bounded in proptest::bool::ANY) {
        let p = random_problem(gravity, bounded);
        let r0 = rot_z(ang[0]) * rot_y(ang[1]) * rot_x(ang[2]);
        let x0 = state_from_pose(&r0, &Vector3::new(p0[0], p0[1], p0[2]), &tw, 0.1).unwrap();
        let s = Settings { tolerance: 1e-9, max_iterations: 2000, ..Settings::default() };
        let mut ws = Workspace::<10, 8>::new();
        let a = ws.solve(&p, &x0, &s, None).unwrap();
        let mut wr = Workspace::<10, 8>::new();
        let mut sc = SensitivityScratch::<10>::default();
        let b = wr.solve_reference(&p, &x0, &s, &mut sc, None).unwrap();
        prop_assert_eq!(a.status, SolveStatus::Converged);
        prop_assert_eq!(b.status, SolveStatus::Converged);
        prop_assert!((a.cost - b.cost).abs() <= 1e-6 * b.cost.abs(), "{} vs {}", a.cost, b.cost);
        prop_assert!(kkt_residual(&p, &x0, ws.inputs()) < 1e-5);
    }

    /// Whatever the (finite) initial state, a solve returns finite inputs and cost, in each
    /// configuration (0: flight, 1: Newton, 2: spread Newton) and in the warm-started solves
    /// after it.
    #[test]
    fn extreme_states_give_finite_inputs(psi in v6(50.0), tw in v6(50.0), gravity in proptest::bool::ANY,
                                         config in 0u32..3) {
        let g = if gravity { 9.8 } else { 0.0 };
        let p = Problem::new(0.1, g, &unit(), &unit(), &unit()).unwrap();
        let mut ws = NewtonWorkspace::<10, 4>::new();
        // The flight workspace (reference model only), solving the flight configuration.
        let mut wf = Workspace::<10, 4>::new();
        let s = Settings {
            max_iterations: 30,
            relinearize: config > 0,
            relinearize_spread: if config == 2 { 4 } else { 1 },
            ..Settings::default()
        };
        for period in 0..3 {
            if period > 0 {
                ws.shift(&p, ShiftFill::RepeatLast);
            }
            let r = ws.solve(&p, &State { psi, twist: tw }, &s, None).unwrap();
            prop_assert!(ws.inputs().iter().all(|u| u.iter().all(|c| c.is_finite())));
            if config == 0 {
                if period > 0 {
                    wf.shift(&p, ShiftFill::RepeatLast);
                }
                let rf = wf.solve(&p, &State { psi, twist: tw }, &s, None).unwrap();
                prop_assert_eq!(rf, r);
                prop_assert_eq!(wf.inputs(), ws.inputs());
            } else {
                prop_assert_eq!(
                    wf.solve(&p, &State { psi, twist: tw }, &s, None),
                    Err(NmpcError::NeedsNewtonWorkspace)
                );
            }
            if r.status != SolveStatus::NumericalFailure {
                prop_assert!(r.cost.is_finite());
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    /// The relinearised configurations (Newton, rebuilt at every solve or spread over four
    /// solves in the background, on bounded problems too) over a run of warm-started periods whose state jumps now and
    /// then (a new, far initial state with the background model of the old one in progress):
    /// every period returns finite inputs inside the bounds, and every converged one is a KKT
    /// point of its own problem, recomputed with the reference gradient.
    #[test]
    fn relinearised_runs_end_at_kkt_points(p0 in v6(4.0), jump in v6(4.0),
                                           ang in proptest::array::uniform3(-1.0..1.0f64),
                                           tw in v6(0.5), gravity in proptest::bool::ANY,
                                           bounded in proptest::bool::ANY,
                                           spread in proptest::bool::ANY) {
        let p = random_problem(gravity, bounded);
        let s = Settings {
            tolerance: 1e-8,
            max_iterations: 500,
            relinearize: true,
            relinearize_spread: if spread { 4 } else { 1 },
            spread_bounded: spread,
            ..Settings::default()
        };
        let r0 = rot_z(ang[0]) * rot_y(ang[1]) * rot_x(ang[2]);
        let mut x = state_from_pose(&r0, &Vector3::new(p0[0], p0[1], p0[2]), &tw, 0.1).unwrap();
        let mut ws = NewtonWorkspace::<10, 8>::new();
        let mut converged = 0;
        for period in 0..12 {
            if period > 0 {
                ws.shift(&p, ShiftFill::RepeatLast);
            }
            let r = ws.solve(&p, &x, &s, None).unwrap();
            prop_assert!(r.status != SolveStatus::NumericalFailure, "period {}", period);
            for u in ws.inputs() {
                for i in 0..6 {
                    prop_assert!(u[i].is_finite());
                    prop_assert!(u[i] >= p.lower()[i] && u[i] <= p.upper()[i]);
                }
            }
            prop_assert!(r.cost.is_finite());
            if r.status == SolveStatus::Converged {
                converged += 1;
                let kkt = kkt_residual(&p, &x, ws.inputs());
                prop_assert!(kkt < 1e-5, "period {}: {}", period, kkt);
            }
            x = if period == 5 {
                state_from_pose(&r0, &Vector3::new(jump[0], jump[1], jump[2]), &tw, 0.1).unwrap()
            } else {
                model_step(&p, &x, &ws.first_input()).unwrap()
            };
        }
        prop_assert!(converged >= 10, "{}", converged);
        prop_assert_eq!(ws.background_failures(), 0);
    }
}

#[test]
fn horizons_10_20_40_solve() {
    let p = Problem::new(0.1, 9.8, &unit(), &unit(), &unit()).unwrap();
    let x0 = state([10.0, 6.0, 0.0]);
    let s = Settings {
        max_iterations: 1000,
        ..Settings::default()
    };
    let mut w10 = Workspace::<10, 8>::new();
    let mut w20 = Workspace::<20, 8>::new();
    let mut w40 = Workspace::<40, 8>::new();
    assert_eq!(
        w10.solve(&p, &x0, &s, None).unwrap().status,
        SolveStatus::Converged
    );
    assert_eq!(
        w20.solve(&p, &x0, &s, None).unwrap().status,
        SolveStatus::Converged
    );
    assert_eq!(
        w40.solve(&p, &x0, &s, None).unwrap().status,
        SolveStatus::Converged
    );
    // The predicted trajectory is the model rolled out under the inputs.
    let mut x = x0;
    for k in 0..40 {
        x = model_step(&p, &x, &w40.inputs()[k]).unwrap();
        let pred = w40.predicted(k + 1).unwrap();
        assert!((pred.psi - x.psi).norm() < 1e-12 && (pred.twist - x.twist).norm() < 1e-12);
    }
}

#[test]
fn warm_start_shifts_the_previous_solution() {
    let p = Problem::new(0.1, 9.8, &unit(), &unit(), &unit()).unwrap();
    let mut ws = Workspace::<10, 4>::new();
    ws.solve(&p, &state([3.0, 0.0, 1.0]), &Settings::default(), None)
        .unwrap();
    let before = *ws.inputs();
    ws.shift(&p, ShiftFill::RepeatLast);
    for k in 0..9 {
        assert_eq!(ws.inputs()[k], before[k + 1]);
    }
    assert_eq!(ws.inputs()[9], before[9]);
    ws.set_inputs(&before);
    ws.shift(&p, ShiftFill::Reference);
    assert_eq!(ws.inputs()[9], p.hover_input());
    assert_eq!(p.hover_input(), Vector6::new(0.0, 0.0, 4.9, 0.0, 0.0, 0.0));
}

#[test]
fn energy_cost_lift_up_hovers_and_rises() {
    // Section 5.3 variant: raw input weight; from 10 m below the reference the optimal first
    // input pushes up harder than hover and stays in the vertical plane.
    let m = Matrix6::from_diagonal(&Vector6::new(1.0, 1.0, 0.5, 0.01, 0.01, 0.02));
    let p = Problem::energy(1.0, 9.8, &unit(), &unit(), &m).unwrap();
    let mut ws = Workspace::<10, 8>::new();
    let s = Settings {
        tolerance: 1e-9,
        max_iterations: 1000,
        ..Settings::default()
    };
    let r = ws.solve(&p, &state([0.0, 0.0, -10.0]), &s, None).unwrap();
    assert_eq!(r.status, SolveStatus::Converged);
    let u0 = ws.first_input();
    assert!(u0[2] > p.hover_input()[2], "{u0}");
    assert!(u0[0].abs() < 1e-9 && u0[1].abs() < 1e-9 && u0.fixed_rows::<3>(3).norm() < 1e-9);
    assert_eq!(p.input_reference(), Vector6::zeros());
}

#[test]
fn reference_attitude_moves_the_hover_input() {
    let r_ref = rot_x(0.4);
    let p = Problem::new(0.1, 9.8, &unit(), &unit(), &unit())
        .unwrap()
        .with_reference_attitude(&r_ref)
        .unwrap();
    let h = p.hover_input();
    let expect = r_ref.transpose() * Vector3::new(0.0, 0.0, 4.9);
    assert!((h.fixed_rows::<3>(0) - expect).norm() < 1e-12);
    // At the reference pose at rest, the hover input is an equilibrium of the model.
    let x = model_step(&p, &State::default(), &h).unwrap();
    assert!(x.psi.norm() < 1e-12 && x.twist.norm() < 1e-12);
}

proptest! {
    #[test]
    fn command_inverts_the_cayley_acceleration(tw in v6(2.0), uc in v6(3.0), t in 0.02..0.2f64) {
        let c = command(&tw, t, &uc).unwrap();
        let v = physical_twist(&tw, t);
        prop_assert!((c.twist - v).norm() < 1e-12 * (1.0 + v.norm()));
        let u = cayley_accel_matrix_inv(&v, t).unwrap() * uc;
        prop_assert!((c.accel - u).norm() < 1e-9 * (1.0 + u.norm()));
        let w = Vector3::new(v[3], v[4], v[5]) + Vector3::new(u[3], u[4], u[5]) * t;
        prop_assert!((c.angular_velocity - w).norm() < 1e-9 * (1.0 + w.norm()));
    }

    #[test]
    fn pose_state_round_trip(ang in proptest::array::uniform3(-1.5..1.5f64), p in v6(10.0)) {
        let r = rot_z(ang[0]) * rot_y(ang[1]) * rot_x(ang[2]);
        let pos = Vector3::new(p[0], p[1], p[2]);
        let x = state_from_pose(&r, &pos, &Vector6::zeros(), 0.1).unwrap();
        let (r2, p2) = pose_from_psi(&x.psi);
        prop_assert!((r2 - r).norm() < 1e-10 && (p2 - pos).norm() < 1e-9);
    }
}

#[test]
fn half_turn_pose_is_rejected() {
    let r = rot_x(core::f64::consts::PI);
    assert!(state_from_pose(&r, &Vector3::zeros(), &Vector6::zeros(), 0.1).is_err());
}

/// An input can move onto or off a bound on an axis with a finite bound that is not fixed:
/// one-sided bounds count, unbounded and fixed axes do not.
#[test]
fn movable_bounds_are_finite_bounds_of_free_axes() {
    let inf = f64::INFINITY;
    let p = Problem::new(0.1, 9.8, &unit(), &unit(), &unit()).unwrap();
    assert!(!p.has_movable_bounds());
    let with = |lo: [f64; 6], hi: [f64; 6]| {
        p.with_bounds(&Vector6::from(lo), &Vector6::from(hi))
            .unwrap()
            .has_movable_bounds()
    };
    let (lo, hi) = ([-inf; 6], [inf; 6]);
    // Fixed axes only.
    assert!(!with(
        [0.0, 1.0, -inf, -inf, -inf, -inf],
        [0.0, 1.0, inf, inf, inf, inf]
    ));
    for i in 0..6 {
        let mut l = lo;
        l[i] = -0.3;
        assert!(with(l, hi), "lower bound on axis {i}");
        let mut h = hi;
        h[i] = 0.3;
        assert!(with(lo, h), "upper bound on axis {i}");
        // A fixed axis beside the bounded one changes nothing.
        let mut f = (l, hi);
        f.0[(i + 1) % 6] = 0.0;
        f.1[(i + 1) % 6] = 0.0;
        assert!(
            with(f.0, f.1),
            "lower bound on axis {i} beside a fixed axis"
        );
    }
}

/// The flight configuration's workspace fits a flight controller's RAM budget (64 KiB for
/// `N = 20`, L-BFGS memory 8); the Newton storage is what the larger type adds.
#[test]
fn flight_workspace_fits_its_memory_budget() {
    let flight = core::mem::size_of::<Workspace<20, 8>>();
    let newton = core::mem::size_of::<NewtonWorkspace<20, 8>>();
    eprintln!(
        "Workspace<N, 8> / NewtonWorkspace<N, 8>: N = 10: {} / {}, N = 20: {flight} / {newton}, \
         N = 40: {} / {} bytes",
        core::mem::size_of::<Workspace<10, 8>>(),
        core::mem::size_of::<NewtonWorkspace<10, 8>>(),
        core::mem::size_of::<Workspace<40, 8>>(),
        core::mem::size_of::<NewtonWorkspace<40, 8>>()
    );
    assert!(flight <= 64 * 1024, "{flight} bytes");
    assert!(newton > 2 * flight);
}

/// The workspace built at compile time ([`Workspace::EMPTY`], for a static on a
/// microcontroller) solves exactly as a fresh one: the same inputs, to the bit, over a closed
/// loop with warm starts.
#[test]
fn the_compile_time_workspace_solves_as_a_fresh_one() {
    static mut STATIC_WS: Workspace<20, 8> = Workspace::EMPTY;
    let i = Matrix6::identity();
    let p = Problem::new(0.05, 9.8, &i, &i, &i).unwrap();
    let s = Settings {
        max_iterations: 2000,
        ..Settings::default()
    };
    let mut fresh = Box::new(Workspace::<20, 8>::new());
    // SAFETY: the only reference to the static, in this test only.
    let built = unsafe { &mut *core::ptr::addr_of_mut!(STATIC_WS) };
    let mut x = state_from_pose(
        &rot_x(0.3),
        &Vector3::new(10.0, 6.0, 0.0),
        &Vector6::zeros(),
        0.05,
    )
    .unwrap();
    for _ in 0..40 {
        fresh.shift(&p, ShiftFill::RepeatLast);
        built.shift(&p, ShiftFill::RepeatLast);
        let a = fresh.solve(&p, &x, &s, None).unwrap();
        let b = built.solve(&p, &x, &s, None).unwrap();
        assert_eq!(a, b);
        assert_eq!(fresh.inputs(), built.inputs());
        x = model_step(&p, &x, &fresh.first_input()).unwrap();
    }
}
