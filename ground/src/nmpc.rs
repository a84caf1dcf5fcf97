//! `ground nmpc`: one open-loop solve of the Cayley-map NMPC from a given state, and the
//! closed-loop reproductions of Simulations 5A and 5B (section 5.1.5) with the model as plant.

use std::io::Write;
use std::time::Instant;

use clap::builder::TypedValueParser;
use clap::{Args, Subcommand, ValueEnum};
use fahex_core::lie::{exp_so3, log_so3, rot_x, rot_z};
pub use fahex_core::nmpc::Preset;
use fahex_core::nmpc::{
    command, model_step, pose_from_psi, state_from_pose, GradientMethod, ModelStore,
    NewtonWorkspace, NmpcError, Problem, ReferenceOnly, SensitivityScratch, Settings, ShiftFill,
    SolveReport, SolveStatus, State, TimeVarying, Workspace,
};
use fahex_core::{Matrix3, Matrix6, Vector3, Vector6};
use serde_json::{json, Value};

use crate::plot::{Figure, LineChart, Panel, Rgb, Series, PALETTE};
use crate::CliError;

/// L-BFGS memory used by the commands and the benchmark.
pub const MEMORY: usize = 8;

/// Arguments of `ground nmpc`.
#[derive(Args, Debug, Clone)]
pub struct NmpcArgs {
    #[command(subcommand)]
    pub command: NmpcCommand,
}

/// The `nmpc` subcommands.
#[derive(Subcommand, Debug, Clone)]
pub enum NmpcCommand {
    /// One open-loop solve from a pose error and physical body twist.
    Solve(SolveArgs),
    /// The seed's Simulations 5A / 5B as closed loops with the model as plant.
    ClosedLoop(ClosedLoopArgs),
}

/// Arguments of `ground nmpc solve`.
#[derive(Args, Debug, Clone)]
pub struct SolveArgs {
    /// Position error p = (X, Y, Z) of the pose g_ref⁻¹g, metres.
    #[arg(
        long,
        value_name = "X,Y,Z",
        default_value = "0,0,0",
        allow_hyphen_values = true
    )]
    pub p: String,
    /// Attitude error as a rotation vector (axis times angle, rad).
    #[arg(
        long,
        value_name = "A,B,C",
        default_value = "0,0,0",
        allow_hyphen_values = true
    )]
    pub rotvec: String,
    /// Physical body twist [v; ω] (m/s, rad/s), converted to the Cayley twist.
    #[arg(
        long,
        value_name = "V1,..,V6",
        default_value = "0,0,0,0,0,0",
        allow_hyphen_values = true
    )]
    pub twist: String,
    /// Horizon N (10, 20 or 40).
    #[arg(long, default_value_t = 20)]
    pub n: usize,
    /// Sampling and control period T, seconds.
    #[arg(long, default_value_t = 0.05)]
    pub t: f64,
    /// Gravitational acceleration G, m/s² (0 for a spacecraft).
    #[arg(long, default_value_t = 9.8)]
    pub g: f64,
    /// Pose weight Q_p: one value (times I) or six diagonal entries.
    #[arg(long, value_name = "W", default_value = "1")]
    pub qp: String,
    /// Twist weight Q_v: one value (times I) or six diagonal entries.
    #[arg(long, value_name = "W", default_value = "1")]
    pub qv: String,
    /// Input weight Q_u: one value (times I) or six diagonal entries.
    #[arg(long, value_name = "W", default_value = "1")]
    pub qu: String,
    /// Upper bounds of the Cayley input (six values; `inf` for none).
    #[arg(long, value_name = "U1,..,U6", allow_hyphen_values = true)]
    pub ub: Option<String>,
    /// Lower bounds of the Cayley input (six values; `-inf` for none). Defaults to −ub.
    #[arg(long, value_name = "U1,..,U6", allow_hyphen_values = true)]
    pub lb: Option<String>,
    /// Projected-gradient tolerance of the solver.
    #[arg(long, default_value_t = 1e-6)]
    pub tol: f64,
    /// Iteration cap of the solver.
    #[arg(long, default_value_t = 1000)]
    pub max_iter: u32,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The closed-loop scenarios.
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    /// Simulation 5A: spacecraft (G = 0), input bounds ±(0.3, 0.3, 0.3, 0.2, 0.2, 0.2),
    /// R₀ = Rx(π/4)Rz(π/6), p₀ = (10, 0, 0).
    #[value(name = "5a")]
    A,
    /// Simulation 5B: G = 9.8, unbounded, R₀ = I, p₀ = (10, 6, 0).
    #[value(name = "5b")]
    B,
    /// Simulation 5B with the rotational input fixed at zero (parallel motion).
    #[value(name = "5b-parallel")]
    BParallel,
}

/// Arguments of `ground nmpc closed-loop`.
#[derive(Args, Debug, Clone)]
pub struct ClosedLoopArgs {
    /// Which simulation.
    #[arg(long, value_enum)]
    pub scenario: Scenario,
    /// Control periods to run (default: 20 s for 5A, 30 s for 5B).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Horizon N (10, 20 or 40).
    #[arg(long, default_value_t = 20)]
    pub n: usize,
    /// Period T, seconds (default 0.05 for 5A, 0.1 for 5B).
    #[arg(long)]
    pub t: Option<f64>,
    /// Iteration cap of each period's solve (a solver stopped early, as with a deadline).
    #[arg(long, default_value_t = 2000)]
    pub max_iter: u32,
    /// Solver preset: flight, seed-faithful (the seed's method: forward-sensitivity gradient,
    /// no preconditioner), newton or newton-spread.
    #[arg(long, value_parser = preset_parser(), default_value = "flight")]
    pub solver: Preset,
    /// Timed solves per period from the same warm start; the fastest is kept (as in
    /// `ground bench nmpc`).
    #[arg(long, value_name = "R", default_value_t = 1)]
    pub repeats: usize,
    /// After the run, time its K slowest periods again in a replay (4 × R solves each) and
    /// keep the faster time (as `ground bench nmpc --retime`).
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub retime: usize,
    /// Write the per-period trajectory (pose, Cayley parameters, Cayley and physical inputs,
    /// solve time, iterations, cost evaluations, status, projected gradient, cost) to this CSV
    /// file: the data of Figs. 5.3-5.5.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<std::path::PathBuf>,
    /// Write the figures (pose, Cayley parameters, Cayley inputs, physical accelerations, solve
    /// time; Figs. 5.3-5.7) as PNG files `<scenario>_<kind>.png` into this directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<std::path::PathBuf>,
    /// Print one JSON object: the summary, and under `periods` each period's solve time,
    /// iterations, evaluations, status, projected gradient and cost.
    #[arg(long)]
    pub json: bool,
}

pub(crate) fn nmpc_err(what: &str, e: NmpcError) -> CliError {
    CliError::Invalid(format!("{what}: {e}"))
}

/// Parse a comma-separated list of numbers for option `--name` (`inf`/`-inf` allowed).
fn parse_list(name: &str, s: &str) -> Result<Vec<f64>, CliError> {
    s.split(',')
        .map(|x| {
            let x = x.trim();
            x.parse::<f64>()
                .ok()
                .filter(|v| !v.is_nan())
                .ok_or_else(|| CliError::Invalid(format!("--{name}: '{x}' is not a number")))
        })
        .collect()
}

/// Exactly `K` values; infinities only where `allow_inf` (bounds).
fn parse_k<const K: usize>(name: &str, s: &str, allow_inf: bool) -> Result<[f64; K], CliError> {
    let v = parse_list(name, s)?;
    let arr: [f64; K] = v.as_slice().try_into().map_err(|_| {
        CliError::Invalid(format!(
            "--{name}: expected {K} comma-separated values, got {}",
            v.len()
        ))
    })?;
    if !allow_inf && arr.iter().any(|x| !x.is_finite()) {
        return Err(CliError::Invalid(format!(
            "--{name}: values must be finite"
        )));
    }
    Ok(arr)
}

fn parse_weight(name: &str, s: &str) -> Result<Matrix6<f64>, CliError> {
    let v = parse_list(name, s)?;
    let d = match v.len() {
        1 => Vector6::repeat(v[0]),
        6 => Vector6::from_column_slice(&v),
        n => {
            return Err(CliError::Invalid(format!(
                "--{name}: expected 1 or 6 comma-separated values, got {n}"
            )))
        }
    };
    if d.iter().any(|x| !x.is_finite() || *x < 0.0) {
        return Err(CliError::Invalid(format!(
            "--{name}: weights must be finite and non-negative"
        )));
    }
    Ok(Matrix6::from_diagonal(&d))
}

pub(crate) fn check_horizon(n: usize) -> Result<(), CliError> {
    match n {
        10 | 20 | 40 => Ok(()),
        _ => Err(CliError::Invalid(format!(
            "--n: horizon must be 10, 20 or 40, got {n}"
        ))),
    }
}

pub(crate) fn check_period(t: f64) -> Result<(), CliError> {
    if t > 0.0 && t.is_finite() {
        Ok(())
    } else {
        Err(CliError::Invalid(format!(
            "--t: period must be positive, got {t}"
        )))
    }
}

fn status_name(s: SolveStatus) -> &'static str {
    match s {
        SolveStatus::Converged => "converged",
        SolveStatus::MaxIterations => "max_iterations",
        SolveStatus::Deadline => "deadline",
        SolveStatus::NumericalFailure => "numerical_failure",
    }
}

fn v(x: &[f64]) -> Value {
    // JSON has no infinities: non-finite entries are printed as null.
    Value::Array(
        x.iter()
            .map(|c| if c.is_finite() { json!(c) } else { Value::Null })
            .collect(),
    )
}

/// Run `ground nmpc …`, writing the result to `out`.
pub fn run(args: &NmpcArgs, out: &mut dyn Write) -> Result<(), CliError> {
    match &args.command {
        NmpcCommand::Solve(a) => solve(a, out),
        NmpcCommand::ClosedLoop(a) => closed_loop(a, out),
    }
}

fn solve(a: &SolveArgs, out: &mut dyn Write) -> Result<(), CliError> {
    check_horizon(a.n)?;
    check_period(a.t)?;
    let p = Vector3::from(parse_k::<3>("p", &a.p, false)?);
    let rv = Vector3::from(parse_k::<3>("rotvec", &a.rotvec, false)?);
    let tw = Vector6::from(parse_k::<6>("twist", &a.twist, false)?);
    let (qp, qv, qu) = (
        parse_weight("qp", &a.qp)?,
        parse_weight("qv", &a.qv)?,
        parse_weight("qu", &a.qu)?,
    );
    let mut problem = Problem::new(a.t, a.g, &qp, &qv, &qu).map_err(|e| nmpc_err("problem", e))?;
    let ub = match &a.ub {
        Some(s) => Vector6::from(parse_k::<6>("ub", s, true)?),
        None => Vector6::repeat(f64::INFINITY),
    };
    let lb = match &a.lb {
        Some(s) => Vector6::from(parse_k::<6>("lb", s, true)?),
        None => -ub,
    };
    if a.ub.is_some() || a.lb.is_some() {
        problem = problem
            .with_bounds(&lb, &ub)
            .map_err(|e| nmpc_err("--lb/--ub", e))?;
    }
    let state =
        state_from_pose(&exp_so3(&rv), &p, &tw, a.t).map_err(|e| nmpc_err("initial state", e))?;
    let settings = Settings {
        tolerance: a.tol,
        max_iterations: a.max_iter,
        ..Settings::default()
    };
    let res = match a.n {
        10 => solve_n::<10>(&problem, &state, &settings),
        20 => solve_n::<20>(&problem, &state, &settings),
        _ => solve_n::<40>(&problem, &state, &settings),
    }?;
    let (report, u, predicted, seconds) = res;
    let predicted_json: Vec<Value> = predicted
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let (r, pos) = pose_from_psi(&x.psi);
            let phys = fahex_core::lie::twist::physical_twist(&x.twist, a.t);
            json!({
                "k": k + 1,
                "time_s": (k + 1) as f64 * a.t,
                "psi": v(x.psi.as_slice()),
                "twist_cayley": v(x.twist.as_slice()),
                "position": v(pos.as_slice()),
                "rotvec": v(log_so3(&r).as_slice()),
                "twist": v(phys.as_slice()),
            })
        })
        .collect();
    let u_json: Vec<Value> = u.iter().map(|x| v(x.as_slice())).collect();
    if a.json {
        let obj = json!({
            "cost": report.cost,
            "iterations": report.iterations,
            "evaluations": report.evaluations,
            "status": status_name(report.status),
            "projected_gradient_norm": report.projected_gradient_norm,
            "solve_s": seconds,
            "initial_psi": v(state.psi.as_slice()),
            "initial_twist_cayley": v(state.twist.as_slice()),
            "u": u_json,
            "predicted": predicted_json,
        });
        writeln!(out, "{obj}")?;
    } else {
        writeln!(out, "status: {}", status_name(report.status))?;
        writeln!(out, "cost: {:.10}", report.cost)?;
        writeln!(
            out,
            "iterations: {} ({} cost evaluations)",
            report.iterations, report.evaluations
        )?;
        writeln!(
            out,
            "projected gradient norm: {:.3e}",
            report.projected_gradient_norm
        )?;
        writeln!(out, "solve time: {:.3} ms", seconds * 1e3)?;
        writeln!(out, "u (Cayley inputs, one row per stage):")?;
        for (k, x) in u.iter().enumerate() {
            writeln!(out, "  {k:>2}: {}", row(x.as_slice()))?;
        }
        writeln!(
            out,
            "predicted trajectory (k, position, rotation vector, physical twist):"
        )?;
        for (k, x) in predicted.iter().enumerate() {
            let (r, pos) = pose_from_psi(&x.psi);
            let phys = fahex_core::lie::twist::physical_twist(&x.twist, a.t);
            writeln!(
                out,
                "  {:>2}: p {} | rotvec {} | V {}",
                k + 1,
                row(pos.as_slice()),
                row(log_so3(&r).as_slice()),
                row(phys.as_slice())
            )?;
        }
    }
    Ok(())
}

fn row(x: &[f64]) -> String {
    x.iter()
        .map(|c| format!("{c:>10.5}"))
        .collect::<Vec<_>>()
        .join(" ")
}

type SolveResult = (SolveReport, Vec<Vector6<f64>>, Vec<State>, f64);

fn solve_n<const N: usize>(
    problem: &Problem,
    state: &State,
    settings: &Settings,
) -> Result<SolveResult, CliError> {
    let mut ws = Box::new(NewtonWorkspace::<N, MEMORY>::new());
    let t0 = Instant::now();
    let report = ws
        .solve(problem, state, settings, None)
        .map_err(|e| nmpc_err("solve", e))?;
    let seconds = t0.elapsed().as_secs_f64();
    let predicted = (1..=N).filter_map(|k| ws.predicted(k)).collect();
    Ok((report, ws.inputs().to_vec(), predicted, seconds))
}

/// The `--solver` / `--config` option: a [`Preset`] by its name (`lbfgs` is read as `flight`).
pub fn preset_parser() -> impl clap::builder::TypedValueParser<Value = Preset> {
    let names: Vec<clap::builder::PossibleValue> = Preset::ALL
        .iter()
        .map(|p| clap::builder::PossibleValue::new(p.name()))
        .chain([clap::builder::PossibleValue::new("lbfgs").hide(true)])
        .collect();
    clap::builder::PossibleValuesParser::new(names)
        .map(|s: String| s.parse::<Preset>().unwrap_or_default())
}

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

fn solve_with<const N: usize, S: ModelStore<N>>(
    ws: &mut Workspace<N, MEMORY, S>,
    scratch: &mut SensitivityScratch<N>,
    p: &Problem,
    x: &State,
    opts: &LoopOptions,
) -> Result<SolveReport, NmpcError> {
    if opts.forward_sensitivity {
        ws.solve_reference(p, x, &opts.settings, scratch, None)
    } else {
        ws.solve(p, x, &opts.settings, None)
    }
}

/// One control period's solve, out of line so that instruction counters can find it:
/// `scripts/callgrind-nmpc.sh` has callgrind collect inside `fahex_ground::nmpc::solve_period`
/// and dump after each call, one count per period.
#[inline(never)]
pub fn solve_period<const N: usize, S: ModelStore<N>>(
    ws: &mut Workspace<N, MEMORY, S>,
    scratch: &mut SensitivityScratch<N>,
    p: &Problem,
    x: &State,
    opts: &LoopOptions,
) -> Result<SolveReport, NmpcError> {
    solve_with(ws, scratch, p, x, opts)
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
    let mut solve_s = f64::INFINITY;
    let mut report = None;
    for r in 0..repeats.max(1) {
        if r > 0 {
            *ws = *start;
        }
        let t0 = Instant::now();
        let rep = solve_period(ws, scratch, p, x, opts).map_err(|e| nmpc_err("solve", e))?;
        solve_s = solve_s.min(t0.elapsed().as_secs_f64());
        report = Some(rep);
    }
    let Some(r) = report else {
        unreachable!("at least one solve per period")
    };
    Ok((r, solve_s))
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

/// Minimum, median, mean and maximum of the per-period solve times after the first, and the
/// first period's time (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveTimes {
    /// The first period (cold start).
    pub first: f64,
    /// Over the periods after the first (`None` for a one-period run).
    pub min: Option<f64>,
    /// Median (upper median for an even count).
    pub median: Option<f64>,
    /// Mean.
    pub mean: Option<f64>,
    /// Maximum.
    pub max: Option<f64>,
    /// The period (index) of the maximum.
    pub max_period: Option<usize>,
}

impl SolveTimes {
    /// The statistics of a run.
    pub fn of(periods: &[Period]) -> SolveTimes {
        let first = periods.first().map_or(f64::NAN, |q| q.solve_s);
        let rest: Vec<(usize, f64)> = periods
            .iter()
            .enumerate()
            .skip(1)
            .map(|(k, q)| (k, q.solve_s))
            .collect();
        if rest.is_empty() {
            return SolveTimes {
                first,
                min: None,
                median: None,
                mean: None,
                max: None,
                max_period: None,
            };
        }
        let mut sorted: Vec<f64> = rest.iter().map(|r| r.1).collect();
        sorted.sort_by(f64::total_cmp);
        let (max_period, max) =
            rest.iter()
                .copied()
                .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
        SolveTimes {
            first,
            min: Some(sorted[0]),
            median: Some(sorted[sorted.len() / 2]),
            mean: Some(sorted.iter().sum::<f64>() / sorted.len() as f64),
            max: Some(max),
            max_period: Some(max_period),
        }
    }
}

/// A solve time (s) as milliseconds with four decimals; `-` when there is none (or it is not
/// finite).
pub fn ms_text(s: Option<f64>) -> String {
    s.filter(|s| s.is_finite())
        .map_or("-".to_string(), |s| format!("{:.4}", s * 1e3))
}

/// A number of the JSON outputs: `null` when there is none (or it is not finite).
pub fn json_num(x: Option<f64>) -> Value {
    x.filter(|x| x.is_finite())
        .map_or(Value::Null, |x| json!(x))
}

fn scenario_name(s: Scenario) -> &'static str {
    match s {
        Scenario::A => "5a",
        Scenario::B => "5b",
        Scenario::BParallel => "5b-parallel",
    }
}

fn closed_loop(a: &ClosedLoopArgs, out: &mut dyn Write) -> Result<(), CliError> {
    check_horizon(a.n)?;
    let t =
        a.t.unwrap_or(if a.scenario == Scenario::A { 0.05 } else { 0.1 });
    check_period(t)?;
    let steps = a
        .steps
        .unwrap_or((scenario_duration_s(a.scenario) / t).round() as usize);
    if steps == 0 {
        return Err(CliError::Invalid("--steps: must be at least 1".into()));
    }
    let (p, x0) = scenario_problem(a.scenario, t)?;
    if a.max_iter == 0 {
        return Err(CliError::Invalid("--max-iter: must be at least 1".into()));
    }
    if a.repeats == 0 {
        return Err(CliError::Invalid("--repeats: must be at least 1".into()));
    }
    let mut opts = LoopOptions::of(a.solver, a.repeats);
    opts.settings.max_iterations = a.max_iter;
    opts.retime = a.retime;
    let res = run_closed_loop_n(a.n, &p, x0, steps, &opts)?;
    let times = SolveTimes::of(&res.periods);
    let solve_s = json!({
        "first": json_num(Some(times.first)),
        "min": json_num(times.min),
        "median": json_num(times.median),
        "mean": json_num(times.mean),
        "max": json_num(times.max),
        "max_period": times.max_period,
    });
    let iterations_mean = res
        .periods
        .iter()
        .map(|q| f64::from(q.iterations))
        .sum::<f64>()
        / res.periods.len() as f64;
    let converged_step = res.periods.iter().position(|q| q.state.psi.norm() < 1e-2);
    let final_psi_norm = res.final_state.psi.norm();
    let scenario = scenario_name(a.scenario);
    if let Some(path) = &a.csv {
        write_csv(path, &res, t)
            .map_err(|e| CliError::Invalid(format!("--csv {}: {e}", path.display())))?;
    }
    let plots = match &a.out {
        Some(dir) => write_plots(dir, scenario, a.n, &p, &res)?,
        None => Vec::new(),
    };
    if a.json {
        let plots_json: serde_json::Map<String, Value> = plots
            .iter()
            .map(|(k, path)| (k.to_string(), json!(path.display().to_string())))
            .collect();
        let obj = json!({
            "scenario": scenario,
            "n": a.n,
            "t": t,
            "steps": steps,
            "final_psi_norm": final_psi_norm,
            "input_cost": res.input_cost,
            "max_bound_excess": res.max_bound_excess,
            "converged_step": converged_step,
            "not_converged": res.not_converged,
            "max_converged_pg": res.max_converged_pg,
            "solve_s": solve_s,
            "iterations_mean": iterations_mean,
            "repeats": a.repeats,
            "retime": a.retime,
            "periods": periods_json(&res),
            "plots": plots_json,
        });
        writeln!(out, "{obj}")?;
    } else {
        writeln!(
            out,
            "scenario: {scenario} (N = {}, T = {t} s, {steps} periods)",
            a.n
        )?;
        writeln!(out, "final_psi_norm: {final_psi_norm:.6e}")?;
        writeln!(out, "input_cost: {:.6}", res.input_cost)?;
        match res.max_bound_excess {
            Some(e) => writeln!(out, "max_bound_excess: {e:.6}")?,
            None => writeln!(out, "max_bound_excess: none (unbounded)")?,
        }
        match converged_step {
            Some(k) => writeln!(out, "|psi| < 1e-2 from period: {k} ({:.2} s)", k as f64 * t)?,
            None => writeln!(out, "|psi| < 1e-2: not reached")?,
        }
        writeln!(out, "not converged periods: {}", res.not_converged)?;
        writeln!(
            out,
            "max_converged_pg: {:.3e} (largest projected gradient of a converged period)",
            res.max_converged_pg
        )?;
        writeln!(
            out,
            "solve_ms: first {} | min {} median {} mean {} max {}{}",
            ms_text(Some(times.first)),
            ms_text(times.min),
            ms_text(times.median),
            ms_text(times.mean),
            ms_text(times.max),
            times
                .max_period
                .map_or(String::new(), |k| format!(" (period {k})"))
        )?;
        writeln!(out, "iterations_mean: {iterations_mean:.3}")?;
        for (k, path) in &plots {
            writeln!(out, "plot {k}: {}", path.display())?;
        }
    }
    Ok(())
}

/// Six-component time series as two panels (components 1-3 and 4-6), with optional constant
/// bound lines.
fn six_panels(
    times: &[f64],
    values: &[Vector6<f64>],
    titles: [&str; 2],
    labels: [&str; 6],
    y_labels: [&str; 2],
    bounds: Option<(&Vector6<f64>, &Vector6<f64>)>,
) -> [Panel; 2] {
    let grey = Rgb(170, 170, 170);
    let mut charts = [0, 1].map(|half| {
        let mut c = LineChart::new(titles[half])
            .x_label("t [s]")
            .y_label(y_labels[half]);
        for (i, color) in PALETTE.iter().take(3).enumerate() {
            let j = 3 * half + i;
            let y: Vec<f64> = values.iter().map(|v| v[j]).collect();
            c = c.series(Series::from_xy(labels[j], times, &y).color(*color));
        }
        c
    });
    if let (Some((lo, hi)), Some(&t0), Some(&t1)) = (bounds, times.first(), times.last()) {
        for (half, chart) in charts.iter_mut().enumerate() {
            // One line per distinct finite bound value of the panel's axes.
            let mut levels: Vec<f64> = Vec::new();
            for i in 3 * half..3 * half + 3 {
                for b in [lo[i], hi[i]] {
                    if b.is_finite() && !levels.iter().any(|l| (l - b).abs() < 1e-12) {
                        levels.push(b);
                    }
                }
            }
            // Drawn first, so that inputs riding on a bound stay visible on top.
            for (m, b) in levels.into_iter().enumerate() {
                let label = if m == 0 { "bound" } else { "" };
                chart
                    .series
                    .insert(m, Series::new(label, vec![(t0, b), (t1, b)]).color(grey));
            }
        }
    }
    charts.map(Panel::Lines)
}

fn save(fig: Figure, dir: &std::path::Path, name: &str) -> Result<std::path::PathBuf, CliError> {
    let path = dir.join(name);
    fig.save_png(&path)
        .map_err(|e| CliError::Invalid(format!("--out: {e}")))?;
    Ok(path)
}

/// The figures of a closed-loop run (Figs. 5.3-5.5, and the solve time of Figs. 5.6-5.7) as
/// PNG files in `dir`, named `<scenario>_<kind>.png`; returns `(kind, path)` pairs.
fn write_plots(
    dir: &std::path::Path,
    scenario: &str,
    n: usize,
    p: &Problem,
    res: &LoopResult,
) -> Result<Vec<(&'static str, std::path::PathBuf)>, CliError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::Invalid(format!("--out {}: {e}", dir.display())))?;
    let t = p.period();
    let heading = format!(
        "Simulation {} (N = {n}, T = {t} s)",
        scenario.to_uppercase()
    );
    // States at the period starts and after the last period.
    let mut states: Vec<State> = res.periods.iter().map(|q| q.state).collect();
    states.push(res.final_state);
    let state_times: Vec<f64> = (0..states.len()).map(|k| k as f64 * t).collect();
    let input_times: Vec<f64> = (0..res.periods.len()).map(|k| k as f64 * t).collect();
    let pose: Vec<Vector6<f64>> = states
        .iter()
        .map(|x| {
            let (r, pos) = pose_from_psi(&x.psi);
            let rv = log_so3(&r);
            Vector6::new(pos.x, pos.y, pos.z, rv.x, rv.y, rv.z)
        })
        .collect();
    let psi: Vec<Vector6<f64>> = states.iter().map(|x| x.psi).collect();
    let uc: Vec<Vector6<f64>> = res.periods.iter().map(|q| q.u).collect();
    let ua: Vec<Vector6<f64>> = res.periods.iter().map(|q| q.u_phys).collect();
    let (lo, hi) = (p.lower(), p.upper());
    let approx = |b: &Vector6<f64>| b.map(|x| 2.0 * x);
    let (alo, ahi) = (approx(&lo), approx(&hi));
    let figure = |title: String, panels: [Panel; 2]| {
        let [a, b] = panels;
        Figure::new(1000, 760).title(title).panel(a).panel(b)
    };
    let mut out = Vec::new();
    out.push((
        "pose",
        save(
            figure(
                format!("{heading}: pose g = (R, p)"),
                six_panels(
                    &state_times,
                    &pose,
                    ["position p", "attitude R as a rotation vector"],
                    ["x", "y", "z", "r1", "r2", "r3"],
                    ["p [m]", "log(R) [rad]"],
                    None,
                ),
            ),
            dir,
            &format!("{scenario}_pose.png"),
        )?,
    ));
    out.push((
        "cayley",
        save(
            figure(
                format!("{heading}: Cayley parameters ψ⊙ = Cay⁻¹(g)"),
                six_panels(
                    &state_times,
                    &psi,
                    ["translational part ξ⊙", "rotational part η⊙"],
                    ["ξ1", "ξ2", "ξ3", "η1", "η2", "η3"],
                    ["ξ⊙", "η⊙"],
                    None,
                ),
            ),
            dir,
            &format!("{scenario}_cayley.png"),
        )?,
    ));
    out.push((
        "input",
        save(
            figure(
                format!("{heading}: applied Cayley input u⊙₀"),
                six_panels(
                    &input_times,
                    &uc,
                    ["translational u⊙_tr", "rotational u⊙_rot"],
                    ["u1", "u2", "u3", "u4", "u5", "u6"],
                    ["u⊙_tr [m/s²]", "u⊙_rot [rad/s²]"],
                    Some((&lo, &hi)),
                ),
            ),
            dir,
            &format!("{scenario}_input.png"),
        )?,
    ));
    out.push((
        "accel",
        save(
            figure(
                format!("{heading}: physical acceleration u (bounds ≈ 2·u⊙ bounds)"),
                six_panels(
                    &input_times,
                    &ua,
                    ["translational u_tr", "rotational u_rot"],
                    ["u1", "u2", "u3", "u4", "u5", "u6"],
                    ["u_tr [m/s²]", "u_rot [rad/s²]"],
                    Some((&alo, &ahi)),
                ),
            ),
            dir,
            &format!("{scenario}_accel.png"),
        )?,
    ));
    let ms: Vec<f64> = res.periods.iter().map(|q| q.solve_s * 1e3).collect();
    let its: Vec<f64> = res
        .periods
        .iter()
        .map(|q| f64::from(q.iterations))
        .collect();
    let timing = Figure::new(1000, 620)
        .title(format!("{heading}: solver effort per control period"))
        .panel(Panel::Lines(
            LineChart::new("solve time")
                .x_label("t [s]")
                .y_label("ms")
                .series(Series::from_xy("solve", &input_times, &ms).color(PALETTE[0])),
        ))
        .panel(Panel::Lines(
            LineChart::new("iterations")
                .x_label("t [s]")
                .y_label("iterations")
                .series(Series::from_xy("iterations", &input_times, &its).color(PALETTE[1])),
        ));
    out.push((
        "solve_time",
        save(timing, dir, &format!("{scenario}_solve_time.png"))?,
    ));
    Ok(out)
}

/// The solver's record of every period, for scripts that look at single periods (the worst
/// one, the transient): index, solve time (s), iterations, cost evaluations, status, the
/// projected-gradient norm at the returned inputs and their cost.
fn periods_json(res: &LoopResult) -> Value {
    Value::Array(
        res.periods
            .iter()
            .enumerate()
            .map(|(k, q)| {
                json!({
                    "k": k,
                    "solve_s": json_num(Some(q.solve_s)),
                    "iterations": q.iterations,
                    "evaluations": q.evaluations,
                    "status": status_name(q.status),
                    "projected_gradient": json_num(Some(q.projected_gradient_norm)),
                    "cost": json_num(Some(q.cost)),
                })
            })
            .collect(),
    )
}

fn write_csv(path: &std::path::Path, res: &LoopResult, t: f64) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "k,time_s,px,py,pz,rx,ry,rz,xi1,xi2,xi3,eta1,eta2,eta3,uc1,uc2,uc3,uc4,uc5,uc6,u1,u2,u3,u4,u5,u6,solve_s,iterations,evaluations,status,projected_gradient,cost"
    )?;
    for (k, q) in res.periods.iter().enumerate() {
        let (r, pos) = pose_from_psi(&q.state.psi);
        let rv = log_so3(&r);
        let mut cells = vec![k.to_string(), format!("{}", k as f64 * t)];
        for x in pos
            .iter()
            .chain(rv.iter())
            .chain(q.state.psi.iter())
            .chain(q.u.iter())
            .chain(q.u_phys.iter())
        {
            cells.push(format!("{x}"));
        }
        cells.push(format!("{}", q.solve_s));
        cells.push(q.iterations.to_string());
        cells.push(q.evaluations.to_string());
        cells.push(status_name(q.status).to_string());
        cells.push(format!("{}", q.projected_gradient_norm));
        cells.push(format!("{}", q.cost));
        writeln!(f, "{}", cells.join(","))?;
    }
    f.flush()
}
