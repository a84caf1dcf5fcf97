//! The closed loops with the model as plant: each period shifts the previous solution (warm
//! start), solves (timed, repeated from the same warm start), applies `u⊙_0` and steps the
//! model; the slowest periods can be timed again in a replay.

use fahex_core::lie::{rot_x, rot_z};
use fahex_core::nmpc::{
    command, model_step, state_from_pose, GradientMethod, ModelStore, Problem, ReferenceOnly,
    SensitivityScratch, Settings, ShiftFill, SolveReport, SolveStatus, State, TimeVarying,
    Workspace,
};
use fahex_core::{Matrix3, Matrix6, Vector3, Vector6};

use super::{check_horizon, nmpc_err, solve_period, status_name, Preset, Scenario, MEMORY};
use crate::bench::fastest;
use crate::CliError;

/// How a closed loop solves each control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopOptions {
    /// Solver settings.
    pub settings: Settings,
    /// Use the seed's forward-sensitivity gradient (5.16) instead of the adjoint sweep.
    pub forward_sensitivity: bool,
    /// Timed solves per period from the same warm start (at least one); the solve is
    /// deterministic, so the fastest is kept and preemption on a busy machine does not count
    /// as solve time.
    pub repeats: usize,
    /// After the run, this many of its slowest periods (after the first) are timed again, each
    /// from its own warm start in a replay of the run, with four times `repeats` solves; the
    /// faster time is kept. A burst of interference on the host can slow all of a period's
    /// back-to-back repeats, which would put it into the worst case; seconds later it is gone,
    /// while a period that is slow by its own work stays slow. The replay must reproduce each
    /// re-timed period's solve (iterations, status, cost), or the run is an error.
    pub retime: usize,
}

impl LoopOptions {
    /// The closed-loop options of `preset` with `repeats` timed solves per period and an
    /// iteration cap of 2000 (the default stopping rule, projected gradient ≤ 1e-6), so that
    /// every preset solves to the same quality.
    pub fn of(preset: Preset, repeats: usize) -> LoopOptions {
        LoopOptions {
            settings: Settings {
                max_iterations: 2000,
                ..preset.settings()
            },
            forward_sensitivity: preset.gradient() == GradientMethod::ForwardSensitivity,
            repeats,
            retime: 0,
        }
    }
}

impl Default for LoopOptions {
    /// The flight configuration: adjoint gradient, Riccati-preconditioned L-BFGS, default
    /// settings, one timed solve per period.
    fn default() -> Self {
        LoopOptions {
            settings: Settings::default(),
            forward_sensitivity: false,
            repeats: 1,
            retime: 0,
        }
    }
}

/// One control period of a closed loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Period {
    /// The state at the start of the period (before the input is applied).
    pub state: State,
    /// The applied Cayley input `u⊙_0`.
    pub u: Vector6<f64>,
    /// The physical acceleration `u` of that input (m/s², rad/s²).
    pub u_phys: Vector6<f64>,
    /// Solve time (s): the fastest of [`LoopOptions::repeats`] solves.
    pub solve_s: f64,
    /// Solver iterations.
    pub iterations: u32,
    /// Cost evaluations (rollouts).
    pub evaluations: u32,
    /// Why the solver stopped.
    pub status: SolveStatus,
    /// `‖u − P(u − ∇J)‖_∞` at the returned inputs.
    pub projected_gradient_norm: f64,
    /// The cost (5.9) of the returned inputs.
    pub cost: f64,
}

/// A closed-loop run with the model as plant.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopResult {
    /// Every period, in order.
    pub periods: Vec<Period>,
    /// The state after the last period.
    pub final_state: State,
    /// `Σ‖u⊙_0 − u_term⊙‖²` over the run.
    pub input_cost: f64,
    /// Largest excess of `|u|` over the approximate physical bound `2·|u⊙_bound|` on bounded
    /// axes (section 5.1.4); `None` when no axis is bounded.
    pub max_bound_excess: Option<f64>,
    /// Periods whose solve did not report convergence.
    pub not_converged: usize,
    /// Largest projected-gradient norm at which a period's solve reported convergence (a
    /// solve may stop a little above the tolerance when its cost no longer changes to working
    /// precision; far above it means it stalled).
    pub max_converged_pg: f64,
}

/// The problem and initial state of a scenario at period `t` (s): unit weights; 5A without
/// gravity and with the seed's input bounds; 5B with G = 9.8 m/s², unbounded (or with
/// `u_rot⊙` fixed at zero for the parallel-motion run).
pub fn scenario_problem(s: Scenario, t: f64) -> Result<(Problem, State), CliError> {
    let i = Matrix6::identity();
    let (g, r0, p0) = match s {
        Scenario::A => (
            0.0,
            rot_x(core::f64::consts::FRAC_PI_4) * rot_z(core::f64::consts::FRAC_PI_6),
            Vector3::new(10.0, 0.0, 0.0),
        ),
        Scenario::B | Scenario::BParallel => {
            (9.8, Matrix3::identity(), Vector3::new(10.0, 6.0, 0.0))
        }
    };
    let mut p = Problem::new(t, g, &i, &i, &i).map_err(|e| nmpc_err("problem", e))?;
    match s {
        Scenario::A => {
            let ub = Vector6::new(0.3, 0.3, 0.3, 0.2, 0.2, 0.2);
            p = p
                .with_bounds(&-ub, &ub)
                .map_err(|e| nmpc_err("bounds", e))?;
        }
        Scenario::BParallel => {
            let inf = f64::INFINITY;
            let lb = Vector6::new(-inf, -inf, -inf, 0.0, 0.0, 0.0);
            let ub = Vector6::new(inf, inf, inf, 0.0, 0.0, 0.0);
            p = p.with_bounds(&lb, &ub).map_err(|e| nmpc_err("bounds", e))?;
        }
        Scenario::B => {}
    }
    let x0 = state_from_pose(&r0, &p0, &Vector6::zeros(), t)
        .map_err(|e| nmpc_err("initial state", e))?;
    Ok((p, x0))
}

/// The scenario's simulated duration (s): 20 s for 5A, 30 s for 5B.
pub fn scenario_duration_s(s: Scenario) -> f64 {
    if s == Scenario::A {
        20.0
    } else {
        30.0
    }
}

/// One period of a closed loop: shift the previous solution (warm start) and solve from `x`
/// `repeats` times from that warm start (restored from `start` between solves), keeping the
/// fastest time (s). The workspace holds the solution afterwards.
fn timed_period<const N: usize, S: ModelStore<N>>(
    ws: &mut Workspace<N, MEMORY, S>,
    start: &mut Workspace<N, MEMORY, S>,
    scratch: &mut SensitivityScratch<N>,
    p: &Problem,
    x: &State,
    opts: &LoopOptions,
    repeats: usize,
) -> Result<(SolveReport, f64), CliError> {
    ws.shift(p, ShiftFill::RepeatLast);
    if repeats > 1 {
        *start = *ws;
    }
    fastest(
        repeats,
        &mut (ws, scratch),
        |(ws, _)| **ws = *start,
        |(ws, scratch)| solve_period(ws, scratch, p, x, opts).map_err(|e| nmpc_err("solve", e)),
    )
}

/// [`LoopOptions::retime`]: replay the run from `x0` (every period solved again, once, and the
/// model stepped with its input) and time its slowest periods after the first again, keeping
/// the faster of the two times.
fn retime_slowest<const N: usize, S: ModelStore<N>>(
    periods: &mut [Period],
    ws: &mut Workspace<N, MEMORY, S>,
    start: &mut Workspace<N, MEMORY, S>,
    scratch: &mut SensitivityScratch<N>,
    p: &Problem,
    x0: State,
    opts: &LoopOptions,
) -> Result<(), CliError> {
    let mut order: Vec<usize> = (1..periods.len()).collect();
    order.sort_by(|a, b| periods[*b].solve_s.total_cmp(&periods[*a].solve_s));
    order.truncate(opts.retime);
    let Some(&last) = order.iter().max() else {
        return Ok(());
    };
    let repeats = opts.repeats.max(1) * 4;
    *ws = Workspace::new();
    let mut x = x0;
    for (k, q) in periods.iter_mut().enumerate().take(last + 1) {
        let again = order.contains(&k);
        let (r, solve_s) = timed_period(
            ws,
            start,
            scratch,
            p,
            &x,
            opts,
            if again { repeats } else { 1 },
        )?;
        if (r.iterations, r.status, r.cost.to_bits()) != (q.iterations, q.status, q.cost.to_bits())
        {
            return Err(CliError::Invalid(format!(
                "the replay of period {k} solved differently ({} iterations, {}; the run: {}, {})",
                r.iterations,
                status_name(r.status),
                q.iterations,
                status_name(q.status)
            )));
        }
        if again {
            q.solve_s = q.solve_s.min(solve_s);
        }
        x = model_step(p, &x, &ws.first_input()).map_err(|e| nmpc_err("plant step", e))?;
    }
    Ok(())
}

/// Run `steps` control periods from `x0` with the model as plant: each period shifts the
/// previous solution (warm start), solves, applies `u⊙_0` and steps the model (5.7), (5.8).
pub fn run_closed_loop<const N: usize>(
    p: &Problem,
    x0: State,
    steps: usize,
    opts: &LoopOptions,
) -> Result<LoopResult, CliError> {
    // The flight configuration runs on the workspace the firmware flies (reference model
    // only); the relinearising ones need the Newton storage.
    if opts.settings.relinearize && opts.settings.lq_preconditioner {
        run_loop::<N, TimeVarying<N>>(p, x0, steps, opts)
    } else {
        run_loop::<N, ReferenceOnly>(p, x0, steps, opts)
    }
}

fn run_loop<const N: usize, S: ModelStore<N>>(
    p: &Problem,
    x0: State,
    steps: usize,
    opts: &LoopOptions,
) -> Result<LoopResult, CliError> {
    let mut ws = Box::new(Workspace::<N, MEMORY, S>::new());
    // The warm start of each period, restored before every repeated solve.
    let mut start = Box::new(Workspace::<N, MEMORY, S>::new());
    let mut scratch = Box::new(SensitivityScratch::<N>::default());
    let repeats = opts.repeats.max(1);
    let hover = p.hover_input();
    let mut x = x0;
    let mut periods = Vec::with_capacity(steps);
    let mut input_cost = 0.0;
    let mut max_bound_excess: Option<f64> = None;
    let mut not_converged = 0;
    let mut max_converged_pg = 0.0f64;
    for _ in 0..steps {
        let (r, solve_s) = timed_period(&mut ws, &mut start, &mut scratch, p, &x, opts, repeats)?;
        if r.status == SolveStatus::Converged {
            max_converged_pg = max_converged_pg.max(r.projected_gradient_norm);
        } else {
            not_converged += 1;
        }
        let u = ws.first_input();
        input_cost += (u - hover).norm_squared();
        let c = command(&x.twist, p.period(), &u).map_err(|e| nmpc_err("command", e))?;
        for i in 0..6 {
            // The approximate physical bound 2·u⊙ of section 5.1.4, on bounded axes.
            let bound = 2.0 * p.upper()[i].max(-p.lower()[i]);
            if bound.is_finite() {
                let e = c.accel[i].abs() - bound;
                max_bound_excess = Some(max_bound_excess.map_or(e, |m: f64| m.max(e)));
            }
        }
        periods.push(Period {
            state: x,
            u,
            u_phys: c.accel,
            solve_s,
            iterations: r.iterations,
            evaluations: r.evaluations,
            status: r.status,
            projected_gradient_norm: r.projected_gradient_norm,
            cost: r.cost,
        });
        x = model_step(p, &x, &u).map_err(|e| nmpc_err("plant step", e))?;
    }
    if opts.retime > 0 {
        retime_slowest(&mut periods, &mut ws, &mut start, &mut scratch, p, x0, opts)?;
    }
    Ok(LoopResult {
        periods,
        final_state: x,
        input_cost,
        max_bound_excess,
        not_converged,
        max_converged_pg,
    })
}

/// [`run_closed_loop`] for a horizon chosen at run time (10, 20 or 40).
pub fn run_closed_loop_n(
    n: usize,
    p: &Problem,
    x0: State,
    steps: usize,
    opts: &LoopOptions,
) -> Result<LoopResult, CliError> {
    check_horizon(n)?;
    match n {
        10 => run_closed_loop::<10>(p, x0, steps, opts),
        20 => run_closed_loop::<20>(p, x0, steps, opts),
        _ => run_closed_loop::<40>(p, x0, steps, opts),
    }
}
