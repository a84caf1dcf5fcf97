//! Closed-loop reproductions of Simulations 5A and 5B (section 5.1.5) with the model as plant.

use fahex_core::lie::{rot_x, rot_z};
use fahex_core::nmpc::{
    command, model_step, state_from_pose, ModelStore, NewtonWorkspace, Problem, Settings,
    ShiftFill, SolveStatus, State, Workspace,
};
use fahex_core::{Matrix3, Matrix6, Vector3, Vector6};

struct Run {
    input_cost: f64,
    final_psi: f64,
    steps_to_converge: Option<usize>,
    max_iterations: u32,
    bounded_ok: bool,
    min_tilt_pitch: f64,
    /// Largest excess of the physical acceleration over the approximate bound `2·u⊙_ub`
    /// (section 5.1.4), over all periods and axes.
    max_bound_excess: f64,
    /// Largest projected-gradient norm at which a period's solve reported convergence.
    max_pg: f64,
    /// Most iterations of a warm-started period (all but the first).
    max_iterations_warm: u32,
    /// Iterations and cost evaluations over the run.
    total_iterations: u64,
    total_evaluations: u64,
}

fn closed_loop<const N: usize>(problem: &Problem, x0: State, steps: usize, tol: f64) -> Run {
    closed_loop_with::<N>(problem, x0, steps, tol, None)
}

fn closed_loop_with<const N: usize>(
    problem: &Problem,
    x0: State,
    steps: usize,
    tol: f64,
    // `Some((k, bounded))`: the Newton configuration with each rebuild spread over `k` solves
    // (1: none), also on problems with movable bounds when `bounded`.
    relinearize: Option<(u32, bool)>,
) -> Run {
    let settings = Settings {
        tolerance: tol,
        max_iterations: 500,
        relinearize: relinearize.is_some(),
        relinearize_spread: relinearize.map_or(1, |r| r.0),
        spread_bounded: relinearize.is_some_and(|r| r.1),
        ..Settings::default()
    };
    let newton = || {
        drive(
            &mut NewtonWorkspace::<N, 8>::new(),
            problem,
            x0,
            steps,
            &settings,
        )
    };
    if relinearize.is_some() {
        return newton();
    }
    // The flight configuration: the reference-only workspace, and the Newton workspace with
    // the same settings must take the same steps to the last bit.
    let run = drive(&mut Workspace::<N, 8>::new(), problem, x0, steps, &settings);
    let twin = newton();
    assert_eq!(run.input_cost.to_bits(), twin.input_cost.to_bits());
    assert_eq!(run.final_psi.to_bits(), twin.final_psi.to_bits());
    assert_eq!(run.total_evaluations, twin.total_evaluations);
    run
}

fn drive<const N: usize, S: ModelStore<N>>(
    ws: &mut Workspace<N, 8, S>,
    problem: &Problem,
    x0: State,
    steps: usize,
    settings: &Settings,
) -> Run {
    let mut x = x0;
    let hover = problem.hover_input();
    let mut input_cost = 0.0;
    let mut steps_to_converge = None;
    let mut max_iterations = 0;
    let mut bounded_ok = true;
    let mut min_tilt_pitch = 0.0f64;
    let mut max_bound_excess = 0.0f64;
    let mut max_pg = 0.0f64;
    let mut max_iterations_warm = 0;
    let (mut total_iterations, mut total_evaluations) = (0u64, 0u64);
    for k in 0..steps {
        ws.shift(problem, ShiftFill::RepeatLast);
        let r = ws.solve(problem, &x, settings, None).unwrap();
        assert!(
            matches!(r.status, SolveStatus::Converged),
            "period {k}: {:?} after {} iterations, pg {}",
            r.status,
            r.iterations,
            r.projected_gradient_norm
        );
        max_iterations = max_iterations.max(r.iterations);
        total_iterations += u64::from(r.iterations);
        total_evaluations += u64::from(r.evaluations);
        max_pg = max_pg.max(r.projected_gradient_norm);
        if k > 0 {
            max_iterations_warm = max_iterations_warm.max(r.iterations);
        }
        let u0 = ws.first_input();
        for i in 0..6 {
            bounded_ok &= u0[i] >= problem.lower()[i] && u0[i] <= problem.upper()[i];
        }
        input_cost += (u0 - hover).norm_squared();
        let c = command(&x.twist, problem.period(), &u0).unwrap();
        for i in 0..6 {
            let approx = 2.0 * problem.upper()[i].max(-problem.lower()[i]);
            if approx.is_finite() {
                max_bound_excess = max_bound_excess.max(c.accel[i].abs() - approx);
            }
        }
        x = model_step(problem, &x, &u0).unwrap();
        min_tilt_pitch = min_tilt_pitch.min(x.psi[4]).min(-x.psi[3].abs());
        if steps_to_converge.is_none() && x.psi.norm() < 1e-2 {
            steps_to_converge = Some(k + 1);
        }
    }
    Run {
        input_cost,
        final_psi: x.psi.norm(),
        steps_to_converge,
        max_iterations,
        bounded_ok,
        min_tilt_pitch,
        max_bound_excess,
        max_pg,
        max_iterations_warm,
        total_iterations,
        total_evaluations,
    }
}

#[test]
fn simulation_5a_converges_within_bounds() {
    let t = 0.05;
    let (p, x0) = sim_5a_problem(t);
    let run = closed_loop::<20>(&p, x0, 400, 1e-8);
    eprintln!(
        "5A: converged after {:?} periods, final |psi| {:.3e}, max iterations {}, max excess of |u| over 2|u_ub| {:.4}",
        run.steps_to_converge, run.final_psi, run.max_iterations, run.max_bound_excess
    );
    assert!(run.max_bound_excess.is_finite() && run.max_bound_excess < 0.1);
    assert!(run.bounded_ok);
    assert!(run.steps_to_converge.is_some_and(|k| k as f64 * t <= 20.0));
    assert!(run.final_psi < 1e-2);
}

fn sim_5a_problem(t: f64) -> (Problem, State) {
    let i = Matrix6::identity();
    let ub = Vector6::new(0.3, 0.3, 0.3, 0.2, 0.2, 0.2);
    let p = Problem::new(t, 0.0, &i, &i, &i)
        .unwrap()
        .with_bounds(&-ub, &ub)
        .unwrap();
    let r0: Matrix3<f64> =
        rot_x(core::f64::consts::FRAC_PI_4) * rot_z(core::f64::consts::FRAC_PI_6);
    let x0 = state_from_pose(&r0, &Vector3::new(10.0, 0.0, 0.0), &Vector6::zeros(), t).unwrap();
    (p, x0)
}

/// The initial state of Simulation 5B (R₀ = I, p₀ = (10, 6, 0), at rest) for period `t`.
fn sim_5b_start(t: f64) -> State {
    state_from_pose(
        &Matrix3::identity(),
        &Vector3::new(10.0, 6.0, 0.0),
        &Vector6::zeros(),
        t,
    )
    .unwrap()
}

/// The Newton relinearisation changes the path to each period's optimum, not the optimum:
/// the closed loops match the default solver's, with fewer iterations in the worst period.
#[test]
fn newton_relinearisation_reaches_the_same_closed_loops_in_fewer_iterations() {
    let i = Matrix6::identity();
    let p5b = Problem::new(0.05, 9.8, &i, &i, &i).unwrap();
    let x5b = sim_5b_start(0.05);
    let (p5a, x5a) = sim_5a_problem(0.1);
    for (name, p, x0, steps) in [("5A", &p5a, x5a, 200), ("5B", &p5b, x5b, 300)] {
        let plain = closed_loop_with::<20>(p, x0, steps, 1e-8, None);
        let newton = closed_loop_with::<20>(p, x0, steps, 1e-8, Some((1, false)));
        // The model built in the background over four solves, lagging the warm start (on 5A
        // also realigned when the active set changes).
        let spread = closed_loop_with::<20>(p, x0, steps, 1e-8, Some((4, true)));
        eprintln!(
            "{name}: input cost {:.10} / {:.10} / {:.10}, max iterations {} / {} / {} (warm {})",
            plain.input_cost,
            newton.input_cost,
            spread.input_cost,
            plain.max_iterations,
            newton.max_iterations,
            spread.max_iterations,
            spread.max_iterations_warm
        );
        for run in [&newton, &spread] {
            let rel = (plain.input_cost - run.input_cost).abs() / plain.input_cost;
            assert!(rel < 1e-6, "{name}: relative difference {rel}");
            assert!((plain.final_psi - run.final_psi).abs() < 1e-6);
            assert!(run.max_iterations < plain.max_iterations, "{name}");
            assert!(run.bounded_ok);
        }
    }
}

fn sim_5b(parallel: bool, steps: usize) -> Run {
    let i = Matrix6::identity();
    let t = 0.1;
    let mut p = Problem::new(t, 9.8, &i, &i, &i).unwrap();
    if parallel {
        let inf = f64::INFINITY;
        let lb = Vector6::new(-inf, -inf, -inf, 0.0, 0.0, 0.0);
        let ub = Vector6::new(inf, inf, inf, 0.0, 0.0, 0.0);
        p = p.with_bounds(&lb, &ub).unwrap();
    }
    let x0 = sim_5b_start(t);
    closed_loop::<20>(&p, x0, steps, 1e-8)
}

#[test]
fn simulation_5b_tilting_beats_parallel_motion() {
    let steps = 300;
    let parallel = sim_5b(true, steps);
    let tilting = sim_5b(false, steps);
    eprintln!(
        "5B over {steps} periods: parallel {:.4} (final |psi| {:.2e}), tilting {:.4} (final |psi| {:.2e}, min tilt {:.3})",
        parallel.input_cost, parallel.final_psi, tilting.input_cost, tilting.final_psi, tilting.min_tilt_pitch
    );
    assert!(
        (parallel.input_cost - 74.81).abs() < 0.005,
        "{}",
        parallel.input_cost
    );
    assert!(tilting.input_cost < parallel.input_cost);
    assert!(parallel.final_psi < 1e-3 && tilting.final_psi < 1e-3);
}

/// The bounded 5A loop at N = 40, where inputs change between active and free within a solve:
/// in the Newton configuration an input removed from the rebuilt Riccati model must still get
/// a direction when it leaves its bound, so that every period reaches the tolerance (a zero
/// direction on it once stalled solves at a projected gradient of 5e-2), the closed loop
/// matches the default solver's, and the warm-started periods take few iterations.
#[test]
fn newton_relinearisation_converges_when_inputs_leave_their_bounds() {
    let (p, x0) = sim_5a_problem(0.1);
    let tol = 1e-6;
    let plain = closed_loop_with::<40>(&p, x0, 60, tol, None);
    let newton = closed_loop_with::<40>(&p, x0, 60, tol, Some((1, false)));
    eprintln!(
        "5A N=40: input cost {:.10} / {:.10}, max pg {:.2e} / {:.2e}, max iterations {} / {} (warm {} / {})",
        plain.input_cost,
        newton.input_cost,
        plain.max_pg,
        newton.max_pg,
        plain.max_iterations,
        newton.max_iterations,
        plain.max_iterations_warm,
        newton.max_iterations_warm
    );
    // A solve may stop a little above the tolerance when its cost no longer changes to
    // working precision; a stalled one stops orders of magnitude above it.
    assert!(plain.max_pg <= 10.0 * tol, "default: {}", plain.max_pg);
    assert!(newton.max_pg <= 10.0 * tol, "Newton: {}", newton.max_pg);
    let rel = (plain.input_cost - newton.input_cost).abs() / plain.input_cost;
    assert!(rel < 1e-6, "relative difference {rel}");
    assert!(newton.bounded_ok);
    // With the rebuild spread over four solves the lagging model (realigned with the horizon
    // when the active set changes) still brings every period to the tolerance and the same
    // closed loop, with more iterations than the Newton configuration in this transient and
    // fewer than the default solver.
    let spread = closed_loop_with::<40>(&p, x0, 60, tol, Some((4, true)));
    eprintln!(
        "spread: input cost {:.10}, max pg {:.2e}, max iterations warm {}",
        spread.input_cost, spread.max_pg, spread.max_iterations_warm
    );
    assert!(spread.max_pg <= 10.0 * tol, "spread: {}", spread.max_pg);
    let rel = (plain.input_cost - spread.input_cost).abs() / plain.input_cost;
    assert!(rel < 1e-6, "spread: relative difference {rel}");
    assert!(spread.bounded_ok);
    assert!(
        spread.max_iterations_warm < plain.max_iterations_warm,
        "spread warm iterations {}",
        spread.max_iterations_warm
    );
    // Warm-started Newton solves hold released inputs at their bounds until the free ones are
    // nearly optimal: a few iterations instead of the default solver's tens (40 against 6).
    assert!(
        newton.max_iterations_warm <= 10
            && 3 * newton.max_iterations_warm < plain.max_iterations_warm,
        "warm iterations {} / {}",
        plain.max_iterations_warm,
        newton.max_iterations_warm
    );
}

/// Without [`Settings::spread_bounded`] the rebuild is spread only where no input has a movable
/// bound: on the bounded 5A loop the spread settings run the Newton configuration's loop to the
/// last bit, while on the unbounded 5B loop and on 5B with the roll input fixed at zero (bounds
/// that cannot move) they run the background build, as with `spread_bounded`.
#[test]
fn the_rebuild_is_spread_only_where_the_free_set_cannot_change() {
    let same = |a: &Run, b: &Run| {
        a.input_cost.to_bits() == b.input_cost.to_bits()
            && a.final_psi.to_bits() == b.final_psi.to_bits()
            && a.total_iterations == b.total_iterations
            && a.total_evaluations == b.total_evaluations
    };
    // The Newton loop, the spread one and the spread one with `spread_bounded`.
    let runs = |p: &Problem, x0: State, steps: usize| {
        [(1, false), (3, false), (3, true)]
            .map(|config| closed_loop_with::<20>(p, x0, steps, 1e-8, Some(config)))
    };
    let (p5a, x5a) = sim_5a_problem(0.05);
    assert!(p5a.has_movable_bounds());
    let [newton, spread, spread_bounded] = runs(&p5a, x5a, 120);
    assert!(
        same(&newton, &spread),
        "5A: the spread settings left the Newton loop"
    );
    assert!(
        !same(&newton, &spread_bounded),
        "5A: spread_bounded did not spread"
    );

    let i = Matrix6::identity();
    let inf = f64::INFINITY;
    let p5b = Problem::new(0.1, 9.8, &i, &i, &i).unwrap();
    let fixed = p5b
        .with_bounds(
            &Vector6::new(-inf, -inf, -inf, 0.0, -inf, -inf),
            &Vector6::new(inf, inf, inf, 0.0, inf, inf),
        )
        .unwrap();
    let x5b = sim_5b_start(0.1);
    for (name, p) in [("5B", &p5b), ("5B, roll fixed", &fixed)] {
        assert!(!p.has_movable_bounds(), "{name}");
        let [newton, spread, spread_bounded] = runs(p, x5b, 100);
        assert!(
            same(&spread, &spread_bounded),
            "{name}: the policy changed an unbounded loop"
        );
        assert!(
            !same(&newton, &spread),
            "{name}: the rebuild was not spread"
        );
        let rel = (newton.input_cost - spread.input_cost).abs() / newton.input_cost;
        assert!(rel < 1e-6, "{name}: relative difference {rel}");
    }
}

/// A constant world-frame force the controller does not model leaves a steady offset; the same
/// force given to the prediction ([`Problem::with_external_acceleration`]) removes it: the
/// closed loop with the disturbed model as plant comes to rest on the reference, with the hover
/// input that holds the vehicle against gravity and the force together. Also with the Newton
/// configuration, whose cached models are built without the disturbance.
#[test]
fn a_modelled_external_force_makes_the_steady_state_offset_free() {
    let t = 0.05;
    let g = 9.8;
    let q = Matrix6::from_diagonal(&Vector6::new(1.0, 1.0, 1.0, 1.0, 1.0, 1.0));
    let nominal = Problem::new(t, g, &q, &q, &(Matrix6::identity() * 0.1)).unwrap();
    // A 0.3 N breeze along x and 10 % of the weight pulling down, on a 0.69 kg vehicle.
    let d = Vector3::new(0.3 / 0.69, 0.0, -0.98);
    let plant = nominal.with_external_acceleration(&d).unwrap();
    assert!(nominal
        .with_external_acceleration(&Vector3::new(f64::NAN, 0.0, 0.0))
        .is_err());
    let run = |controller: &Problem, relinearize: bool| {
        let mut ws = NewtonWorkspace::<20, 8>::new();
        let settings = Settings {
            tolerance: 1e-9,
            max_iterations: 500,
            relinearize,
            ..Settings::default()
        };
        let mut x = state_from_pose(
            &Matrix3::identity(),
            &Vector3::new(0.5, -0.3, 0.2),
            &Vector6::zeros(),
            t,
        )
        .unwrap();
        let mut u0 = Vector6::zeros();
        for _ in 0..600 {
            ws.shift(controller, ShiftFill::RepeatLast);
            let r = ws.solve(controller, &x, &settings, None).unwrap();
            assert_eq!(r.status, SolveStatus::Converged);
            u0 = ws.first_input();
            x = model_step(&plant, &x, &u0).unwrap();
        }
        (x, u0)
    };
    let (x_blind, _) = run(&nominal, false);
    let offset = x_blind.psi.fixed_rows::<3>(0).norm();
    assert!(
        offset > 0.1,
        "an unmodelled force must leave an offset: {offset}"
    );
    for relinearize in [false, true] {
        let (x, u0) = run(&plant, relinearize);
        assert!(
            x.psi.norm() < 1e-6,
            "offset {} (Newton: {relinearize})",
            x.psi.norm()
        );
        assert!(x.twist.norm() < 1e-6);
        // The input holds gravity and the force: ½((0, 0, G) − d) at the reference attitude.
        let want = (Vector3::new(0.0, 0.0, g) - d) * 0.5;
        assert!((u0.fixed_rows::<3>(0) - want).norm() < 1e-6, "{u0}");
        assert!(
            (plant.hover_input() - Vector6::new(want.x, want.y, want.z, 0.0, 0.0, 0.0)).norm()
                < 1e-12
        );
    }
}
