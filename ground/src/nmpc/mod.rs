//! `ground nmpc`: one open-loop solve of the Cayley-map NMPC from a given state, and the
//! closed-loop reproductions of Simulations 5A and 5B (section 5.1.5) with the model as plant.
//! The command line here; the open-loop solve, the closed loops, their report and figures in
//! the submodules.

use std::io::Write;

use clap::builder::TypedValueParser;
use clap::{Args, Subcommand, ValueEnum};
pub use fahex_core::nmpc::Preset;
use fahex_core::nmpc::{
    ModelStore, NmpcError, Problem, SensitivityScratch, SolveReport, SolveStatus, State, Workspace,
};
use fahex_core::{Matrix6, Vector6};
use serde_json::{json, Value};

use crate::CliError;

mod closed_loop;
mod open_loop;
mod plots;
mod report;

pub use closed_loop::{
    run_closed_loop, run_closed_loop_n, scenario_duration_s, scenario_problem, LoopOptions,
    LoopResult, Period,
};
pub use report::{json_num, ms_text, SolveTimes};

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
pub(crate) fn parse_list(name: &str, s: &str) -> Result<Vec<f64>, CliError> {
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
pub(crate) fn parse_k<const K: usize>(
    name: &str,
    s: &str,
    allow_inf: bool,
) -> Result<[f64; K], CliError> {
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

pub(crate) fn parse_weight(name: &str, s: &str) -> Result<Matrix6<f64>, CliError> {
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

pub(crate) fn status_name(s: SolveStatus) -> &'static str {
    match s {
        SolveStatus::Converged => "converged",
        SolveStatus::MaxIterations => "max_iterations",
        SolveStatus::Deadline => "deadline",
        SolveStatus::NumericalFailure => "numerical_failure",
    }
}

pub(crate) fn v(x: &[f64]) -> Value {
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
        NmpcCommand::Solve(a) => open_loop::solve(a, out),
        NmpcCommand::ClosedLoop(a) => report::closed_loop(a, out),
    }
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
    if opts.forward_sensitivity {
        ws.solve_reference(p, x, &opts.settings, scratch, None)
    } else {
        ws.solve(p, x, &opts.settings, None)
    }
}
