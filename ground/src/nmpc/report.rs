//! `ground nmpc closed-loop`: the run's summary as text or JSON, its periods as JSON and CSV.

use std::io::Write;

use fahex_core::lie::log_so3;
use fahex_core::nmpc::pose_from_psi;
use serde_json::{json, Value};

use super::plots::write_plots;
use super::{
    check_horizon, check_period, run_closed_loop_n, scenario_duration_s, scenario_problem,
    status_name, ClosedLoopArgs, LoopOptions, LoopResult, Period, Scenario,
};
use crate::CliError;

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

pub(super) fn closed_loop(a: &ClosedLoopArgs, out: &mut dyn Write) -> Result<(), CliError> {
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
