//! `ground bench`: benchmarks. `ground bench nmpc` reproduces the layout of the seed's
//! Table 5.1 (section 5.1.5): for each of its seven settings, the closed loop of Simulation 5A
//! or 5B with the model as plant, timed per control period, once in the flight configuration
//! (adjoint gradient, Riccati-preconditioned projected L-BFGS) and once in the seed-faithful
//! one (forward-sensitivity gradient (5.16), plain projected L-BFGS, no preconditioner) in the
//! same process, with the same stopping rule.
//!
//! The table runner lives here (std, timing) and is shared by the `ground bench nmpc` command
//! and the `nmpc_table` bench target (`cargo bench -p fahex-ground --bench nmpc_table`).

use std::hint::black_box;
use std::io::Write;
use std::time::Instant;

use clap::{Args, Subcommand};
use fahex_core::nmpc::{NewtonWorkspace, Rollout, SensitivityScratch, Workspace};
use fahex_core::Vector6;
use serde_json::{json, Value};

use crate::nmpc::{
    json_num, ms_text, run_closed_loop_n, scenario_duration_s, scenario_problem, LoopOptions,
    LoopResult, Preset, Scenario, SolveTimes, MEMORY,
};
use crate::CliError;

/// Arguments of `ground bench`.
#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// What to benchmark.
    #[command(subcommand)]
    pub command: BenchCommand,
}

/// The benchmarks.
#[derive(Subcommand, Debug, Clone)]
pub enum BenchCommand {
    /// The seed's Table 5.1: per-period NMPC solve time of the closed loops 5A / 5B for seven
    /// horizon settings, flight configuration against the seed-faithful one.
    Nmpc(NmpcBenchArgs),
}

/// Arguments of `ground bench nmpc`.
#[derive(Args, Debug, Clone)]
pub struct NmpcBenchArgs {
    /// Print `{"rows": [...]}` instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Control periods per closed-loop run (at least 2; default: 20 s of 5A, 30 s of 5B at the
    /// setting's period).
    #[arg(long, value_name = "K")]
    pub periods: Option<usize>,
    /// Timed solves per period from the same warm start; the fastest is kept.
    #[arg(long, value_name = "R", default_value_t = 5)]
    pub repeats: usize,
    /// After each run, time its K slowest periods again in a replay (4 × R solves each from
    /// their own warm start) and keep the faster time, so that a burst of interference on the
    /// host does not pass for a worst case (0: off).
    #[arg(long, value_name = "K", default_value_t = RETIME)]
    pub retime: usize,
    /// Time the Newton configuration (preconditioner relinearised at each warm start) in the
    /// flight columns instead of the flight configuration (as `--config newton`).
    #[arg(long, conflicts_with = "config")]
    pub newton: bool,
    /// The preset timed in the flight columns: flight, newton or newton-spread (the other
    /// columns are always the seed-faithful one).
    #[arg(long, value_parser = crate::nmpc::preset_parser(), value_name = "CONFIG", default_value = "flight")]
    pub config: Preset,
}

/// One setting of Table 5.1 with the seed's Raspberry Pi 3B+ times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableSetting {
    /// Simulation 5A or 5B.
    pub scenario: Scenario,
    /// Horizon N.
    pub n: usize,
    /// Period T (s).
    pub t: f64,
    /// The seed's minimum, median and maximum solve time (s).
    pub seed_s: [f64; 3],
}

impl TableSetting {
    const fn new(scenario: Scenario, n: usize, t: f64, seed_s: [f64; 3]) -> Self {
        Self {
            scenario,
            n,
            t,
            seed_s,
        }
    }
}

/// The seven settings of Table 5.1: scenario, N, T (s), the seed's min / median / max (s).
#[rustfmt::skip]
pub const TABLE_5_1: [TableSetting; 7] = [
    TableSetting::new(Scenario::A, 10, 0.1, [0.28e-3, 0.29e-3, 2.05e-3]),
    TableSetting::new(Scenario::A, 20, 0.05, [0.84e-3, 1.04e-3, 11.81e-3]),
    TableSetting::new(Scenario::A, 20, 0.1, [0.16e-3, 1.52e-3, 14.77e-3]),
    TableSetting::new(Scenario::A, 40, 0.1, [1.11e-3, 8.87e-3, 130.63e-3]),
    TableSetting::new(Scenario::B, 20, 0.05, [7.22e-3, 9.35e-3, 16.98e-3]),
    TableSetting::new(Scenario::B, 20, 0.1, [4.79e-3, 13.12e-3, 49.89e-3]),
    TableSetting::new(Scenario::B, 40, 0.1, [17.24e-3, 101.77e-3, 460.26e-3]),
];

/// Per-period statistics of one closed-loop run (times in s; the first period, a cold start,
/// is excluded from min / median / mean / max and reported on its own).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunStats {
    /// Control periods run.
    pub periods: usize,
    /// The solve times.
    pub times: SolveTimes,
    /// Mean solver iterations per period (after the first).
    pub iterations_mean: f64,
    /// Most iterations in one period (after the first).
    pub iterations_max: u32,
    /// Mean cost evaluations per period (after the first).
    pub evaluations_mean: f64,
    /// Iterations of the first period.
    pub first_iterations: u32,
    /// Periods whose solve did not report convergence.
    pub not_converged: usize,
    /// Largest projected-gradient norm of a period that reported convergence.
    pub max_converged_pg: f64,
    /// `Σ‖u⊙_0 − u_term⊙‖²` over the run (the solution-quality check).
    pub input_cost: f64,
}

impl RunStats {
    /// The statistics of a run (at least two periods).
    pub fn of(res: &LoopResult) -> RunStats {
        let rest = &res.periods[1.min(res.periods.len())..];
        let count = rest.len().max(1) as f64;
        RunStats {
            periods: res.periods.len(),
            times: SolveTimes::of(&res.periods),
            iterations_mean: rest.iter().map(|q| f64::from(q.iterations)).sum::<f64>() / count,
            iterations_max: rest.iter().map(|q| q.iterations).max().unwrap_or(0),
            evaluations_mean: rest.iter().map(|q| f64::from(q.evaluations)).sum::<f64>() / count,
            first_iterations: res.periods.first().map_or(0, |q| q.iterations),
            not_converged: res.not_converged,
            max_converged_pg: res.max_converged_pg,
            input_cost: res.input_cost,
        }
    }
}

/// One row of the table: a setting, both configurations and their comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableRow {
    /// The setting.
    pub setting: TableSetting,
    /// The flight configuration.
    pub flight: RunStats,
    /// The seed-faithful configuration.
    pub baseline: RunStats,
}

impl TableRow {
    /// Median solve time of the baseline over that of the flight configuration.
    pub fn ratio(&self) -> f64 {
        match (self.baseline.times.median, self.flight.times.median) {
            (Some(b), Some(f)) if f > 0.0 => b / f,
            _ => f64::NAN,
        }
    }

    /// `|cost − cost_baseline| / cost_baseline` of the closed-loop input costs.
    pub fn input_cost_rel_diff(&self) -> f64 {
        (self.flight.input_cost - self.baseline.input_cost).abs()
            / self.baseline.input_cost.abs().max(f64::MIN_POSITIVE)
    }
}

fn scenario_label(s: Scenario) -> &'static str {
    match s {
        Scenario::A => "5A",
        Scenario::B | Scenario::BParallel => "5B",
    }
}

/// Periods of a setting's run: `periods`, or the scenario's duration at its period.
pub fn setting_periods(setting: &TableSetting, periods: Option<usize>) -> usize {
    periods.unwrap_or((scenario_duration_s(setting.scenario) / setting.t).round() as usize)
}

/// The slowest periods of each run timed again by default ([`LoopOptions::retime`]).
///
/// [`LoopOptions::retime`]: LoopOptions::retime
pub const RETIME: usize = 10;

/// Run one configuration of one setting: `repeats` timed solves per period, the `retime`
/// slowest periods timed again after the run.
pub fn run_config(
    setting: &TableSetting,
    config: Preset,
    periods: Option<usize>,
    repeats: usize,
    retime: usize,
) -> Result<RunStats, CliError> {
    let steps = setting_periods(setting, periods);
    if steps < 2 {
        return Err(CliError::Invalid(
            "--periods: at least 2 (the first period is reported apart)".into(),
        ));
    }
    let (p, x0) = scenario_problem(setting.scenario, setting.t)?;
    let opts = LoopOptions {
        retime,
        ..LoopOptions::of(config, repeats)
    };
    let res = run_closed_loop_n(setting.n, &p, x0, steps, &opts)?;
    Ok(RunStats::of(&res))
}

/// Run every setting of Table 5.1, both configurations (`flight`, normally
/// [`Preset::Flight`], against the seed-faithful one), writing one progress line per run to
/// `progress`.
pub fn run_table(
    periods: Option<usize>,
    repeats: usize,
    retime: usize,
    flight: Preset,
    progress: &mut dyn Write,
) -> Result<Vec<TableRow>, CliError> {
    let flight_config = flight;
    let mut rows = Vec::with_capacity(TABLE_5_1.len());
    for setting in &TABLE_5_1 {
        let name = format!(
            "{} N={} T={:.0}ms",
            scenario_label(setting.scenario),
            setting.n,
            setting.t * 1e3
        );
        let started = Instant::now();
        let flight = run_config(setting, flight_config, periods, repeats, retime)?;
        writeln!(
            progress,
            "{name}: flight configuration, {} periods, {:.1} s",
            flight.periods,
            started.elapsed().as_secs_f64()
        )?;
        let started = Instant::now();
        let baseline = run_config(setting, Preset::SeedFaithful, periods, repeats, retime)?;
        writeln!(
            progress,
            "{name}: seed-faithful configuration, {:.1} s",
            started.elapsed().as_secs_f64()
        )?;
        rows.push(TableRow {
            setting: *setting,
            flight,
            baseline,
        });
    }
    Ok(rows)
}

/// `(N, size_of::<Workspace<N, 8>>(), size_of::<NewtonWorkspace<N, 8>>())` for the horizons
/// of the table (bytes): the flight solver's workspace and the Newton solvers'.
pub fn workspace_sizes() -> [(usize, usize, usize); 3] {
    use core::mem::size_of;
    [
        (
            10,
            size_of::<Workspace<10, MEMORY>>(),
            size_of::<NewtonWorkspace<10, MEMORY>>(),
        ),
        (
            20,
            size_of::<Workspace<20, MEMORY>>(),
            size_of::<NewtonWorkspace<20, MEMORY>>(),
        ),
        (
            40,
            size_of::<Workspace<40, MEMORY>>(),
            size_of::<NewtonWorkspace<40, MEMORY>>(),
        ),
    ]
}

/// The rows as JSON objects (`scenario`, `n`, `t`, `min_s`, `median_s`, `max_s`,
/// `iterations`, `baseline_median_s`, `ratio`, and the details).
pub fn rows_json(rows: &[TableRow]) -> Value {
    let rows: Vec<Value> = rows
        .iter()
        .map(|r| {
            let (f, b) = (&r.flight, &r.baseline);
            json!({
                "scenario": scenario_label(r.setting.scenario),
                "n": r.setting.n,
                "t": r.setting.t,
                "periods": f.periods,
                "min_s": json_num(f.times.min),
                "median_s": json_num(f.times.median),
                "mean_s": json_num(f.times.mean),
                "max_s": json_num(f.times.max),
                "max_period": f.times.max_period,
                "first_s": json_num(Some(f.times.first)),
                "iterations": f.iterations_mean,
                "iterations_max": f.iterations_max,
                "evaluations": f.evaluations_mean,
                "first_iterations": f.first_iterations,
                "not_converged": f.not_converged,
                "max_converged_pg": f.max_converged_pg,
                "input_cost": f.input_cost,
                "baseline_min_s": json_num(b.times.min),
                "baseline_median_s": json_num(b.times.median),
                "baseline_max_s": json_num(b.times.max),
                "baseline_first_s": json_num(Some(b.times.first)),
                "baseline_iterations": b.iterations_mean,
                "baseline_not_converged": b.not_converged,
                "baseline_max_converged_pg": b.max_converged_pg,
                "baseline_input_cost": b.input_cost,
                "ratio": json_num(Some(r.ratio())),
                "input_cost_rel_diff": json_num(Some(r.input_cost_rel_diff())),
                "seed_min_s": r.setting.seed_s[0],
                "seed_median_s": r.setting.seed_s[1],
                "seed_max_s": r.setting.seed_s[2],
            })
        })
        .collect();
    let sizes: serde_json::Map<String, Value> = workspace_sizes()
        .iter()
        .map(|(n, bytes, _)| (format!("n{n}"), json!(bytes)))
        .collect();
    let newton: serde_json::Map<String, Value> = workspace_sizes()
        .iter()
        .map(|(n, _, bytes)| (format!("n{n}"), json!(bytes)))
        .collect();
    json!({ "rows": rows, "workspace_bytes": sizes, "newton_workspace_bytes": newton })
}

/// The table as text: the seed's layout (min / median / max in ms) for both configurations,
/// the seed's numbers, the ratio of the medians and the input-cost agreement.
pub fn write_table(rows: &[TableRow], out: &mut dyn Write) -> std::io::Result<()> {
    for (n, bytes, newton) in workspace_sizes() {
        writeln!(
            out,
            "size_of::<Workspace<{n}, {MEMORY}>>() = {bytes} bytes (NewtonWorkspace: {newton})"
        )?;
    }
    writeln!(
        out,
        "Solve time per control period [ms] over the closed loop (fastest of the repeated solves; the slowest periods timed again after the run), first period excluded (its time in parentheses); iterations per period (mean / max)."
    )?;
    writeln!(
        out,
        "{:<16} | {:>7} {:>7} {:>7} {:>9} {:>5} {:>4} | {:>7} {:>7} {:>7} {:>6} | {:>6} {:>6} {:>7} | {:>6} | {:>9}",
        "setting", "min", "median", "max", "(first)", "iter", "max", "min", "median", "max", "iter",
        "seed", "median", "max", "ratio", "cost diff"
    )?;
    writeln!(
        out,
        "{:<16} | {:^47} | {:^36} | {:^22} | {:>6} | {:>9}",
        "",
        "flight (adjoint + Riccati L-BFGS)",
        "seed-faithful (fwd sens.)",
        "seed RPi 3B+ min",
        "",
        ""
    )?;
    for r in rows {
        let (f, b) = (&r.flight, &r.baseline);
        writeln!(
            out,
            "{:<16} | {:>7} {:>7} {:>7} {:>9} {:>5.2} {:>4} | {:>7} {:>7} {:>7} {:>6.2} | {:>6.2} {:>6.2} {:>7.2} | {:>5.1}x | {:>9.1e}",
            format!(
                "{} N={} T={:.0}ms",
                scenario_label(r.setting.scenario),
                r.setting.n,
                r.setting.t * 1e3
            ),
            ms_text(f.times.min),
            ms_text(f.times.median),
            ms_text(f.times.max),
            format!("({})", ms_text(Some(f.times.first))),
            f.iterations_mean,
            f.iterations_max,
            ms_text(b.times.min),
            ms_text(b.times.median),
            ms_text(b.times.max),
            b.iterations_mean,
            r.setting.seed_s[0] * 1e3,
            r.setting.seed_s[1] * 1e3,
            r.setting.seed_s[2] * 1e3,
            r.ratio(),
            r.input_cost_rel_diff(),
        )?;
    }
    let unconverged: usize = rows
        .iter()
        .map(|r| r.flight.not_converged + r.baseline.not_converged)
        .sum();
    let max_pg = rows
        .iter()
        .map(|r| r.flight.max_converged_pg.max(r.baseline.max_converged_pg))
        .fold(0.0f64, f64::max);
    writeln!(
        out,
        "ratio: seed-faithful median / flight median; cost diff: relative difference of the closed-loop input costs Σ‖u⊙_0 − u_term⊙‖²; unconverged solves: {unconverged}; largest projected gradient of a converged solve: {max_pg:.1e}"
    )?;
    Ok(())
}

/// Time per call (µs) of the rollout with cost, the adjoint gradient and the
/// forward-sensitivity gradient for horizon `N` on the Simulation 5B problem (T = 0.1 s): the
/// fastest of seven batches.
pub fn gradient_micro_bench<const N: usize>() -> Result<[f64; 3], CliError> {
    let (p, x0) = scenario_problem(Scenario::B, 0.1)?;
    let mut u = [p.hover_input(); N];
    for (k, uk) in u.iter_mut().enumerate() {
        uk[0] += 0.01 * k as f64;
        uk[4] += 0.02;
    }
    let mut ro = Box::new(Rollout::<N>::default());
    let mut sc = Box::new(SensitivityScratch::<N>::default());
    let mut g = [Vector6::zeros(); N];
    let reps = 20_000 / N;
    let time = |f: &mut dyn FnMut()| -> f64 {
        let batch = fastest(
            7,
            f,
            |_| {},
            |f| {
                for _ in 0..reps {
                    f();
                }
                Ok::<(), core::convert::Infallible>(())
            },
        );
        match batch {
            Ok(((), s)) => s * 1e6 / reps as f64,
            Err(never) => match never {},
        }
    };
    let cost_us = time(&mut || {
        black_box(ro.run(&p, black_box(&x0), black_box(&u)));
    });
    if ro.run(&p, &x0, &u).is_none() {
        return Err(CliError::Invalid("micro-benchmark rollout failed".into()));
    }
    let adjoint_us = time(&mut || {
        black_box(ro.adjoint_gradient(&p, black_box(&u), &mut g));
    });
    let forward_us = time(&mut || {
        black_box(sc.gradient(&p, &ro, black_box(&u), &mut g));
    });
    Ok([cost_us, adjoint_us, forward_us])
}

/// The fastest of `repeats` (at least one) timed calls of `timed` on `state`, in seconds, with
/// the last call's value; `prepare` runs untimed before every call after the first (to restore
/// a warm start, say). The per-period timing of the closed loops and the micro-benchmark.
pub fn fastest<S: ?Sized, T, E>(
    repeats: usize,
    state: &mut S,
    mut prepare: impl FnMut(&mut S),
    mut timed: impl FnMut(&mut S) -> Result<T, E>,
) -> Result<(T, f64), E> {
    let t0 = Instant::now();
    let mut value = timed(state)?;
    let mut best = t0.elapsed().as_secs_f64();
    for _ in 1..repeats {
        prepare(state);
        let t0 = Instant::now();
        value = timed(state)?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok((value, best))
}

/// Run `ground bench …`, writing the result to `out` and progress to stderr.
pub fn run(args: &BenchArgs, out: &mut dyn Write) -> Result<(), CliError> {
    match &args.command {
        BenchCommand::Nmpc(a) => nmpc(a, out),
    }
}

fn nmpc(a: &NmpcBenchArgs, out: &mut dyn Write) -> Result<(), CliError> {
    if a.repeats == 0 {
        return Err(CliError::Invalid("--repeats: at least 1".into()));
    }
    let flight = if a.newton { Preset::Newton } else { a.config };
    let rows = run_table(
        a.periods,
        a.repeats,
        a.retime,
        flight,
        &mut std::io::stderr(),
    )?;
    if a.json {
        let mut v = rows_json(&rows);
        v["repeats"] = json!(a.repeats);
        v["retime"] = json!(a.retime);
        writeln!(out, "{v}")?;
    } else {
        match flight {
            Preset::Newton => writeln!(
                out,
                "flight columns: the Newton configuration (preconditioner relinearised at each warm start)"
            )?,
            Preset::NewtonSpread => writeln!(
                out,
                "flight columns: the Newton configuration with each rebuild spread over {} solves \
                 where no input has a movable bound (5B), rebuilt at each solve where one has (5A)",
                fahex_core::nmpc::SPREAD_SOLVES
            )?,
            Preset::Flight | Preset::SeedFaithful => {}
        }
        write_table(&rows, out)?;
    }
    Ok(())
}
