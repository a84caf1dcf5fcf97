//! `ground nmpc`: one open-loop solve of the Cayley-map NMPC from a given state, and the
//! closed-loop reproductions of Simulations 5A and 5B (section 5.1.5) with the model as plant.

use std::io::Write;
use std::time::Instant;

use clap::{Args, Subcommand, ValueEnum};
use fahex_core::lie::{exp_so3, log_so3, rot_x, rot_z};
use fahex_core::nmpc::{
    command, model_step, pose_from_psi, state_from_pose, NmpcError, Problem, Settings, ShiftFill,
    SolveReport, SolveStatus, State, Workspace,
};
use fahex_core::{Matrix3, Matrix6, Vector3, Vector6};
use serde_json::{json, Value};

/// L-BFGS memory used by the commands.
const MEMORY: usize = 8;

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
    /// Write the per-period trajectory (pose, Cayley parameters, Cayley and physical inputs,
    /// solve time) to this CSV file: the data of Figs. 5.3-5.5.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<std::path::PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Why an `nmpc` command failed.
#[derive(Debug, thiserror::Error)]
pub enum NmpcCliError {
    /// A bad option value (exit status 2).
    #[error("{0}")]
    Input(String),
    /// The NMPC rejected the problem or state (exit status 2).
    #[error("{0}")]
    Nmpc(String),
    /// Writing the output failed (exit status 1).
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

impl NmpcCliError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            NmpcCliError::Input(_) | NmpcCliError::Nmpc(_) => 2,
            NmpcCliError::Io(_) => 1,
        }
    }
}

fn nmpc_err(what: &str, e: NmpcError) -> NmpcCliError {
    NmpcCliError::Nmpc(format!("{what}: {e}"))
}

/// Parse a comma-separated list of numbers for option `--name` (`inf`/`-inf` allowed).
fn parse_list(name: &str, s: &str) -> Result<Vec<f64>, NmpcCliError> {
    s.split(',')
        .map(|x| {
            let x = x.trim();
            x.parse::<f64>()
                .ok()
                .filter(|v| !v.is_nan())
                .ok_or_else(|| NmpcCliError::Input(format!("--{name}: '{x}' is not a number")))
        })
        .collect()
}

/// Exactly `K` values; infinities only where `allow_inf` (bounds).
fn parse_k<const K: usize>(name: &str, s: &str, allow_inf: bool) -> Result<[f64; K], NmpcCliError> {
    let v = parse_list(name, s)?;
    let arr: [f64; K] = v.as_slice().try_into().map_err(|_| {
        NmpcCliError::Input(format!(
            "--{name}: expected {K} comma-separated values, got {}",
            v.len()
        ))
    })?;
    if !allow_inf && arr.iter().any(|x| !x.is_finite()) {
        return Err(NmpcCliError::Input(format!(
            "--{name}: values must be finite"
        )));
    }
    Ok(arr)
}

fn parse_weight(name: &str, s: &str) -> Result<Matrix6<f64>, NmpcCliError> {
    let v = parse_list(name, s)?;
    let d = match v.len() {
        1 => Vector6::repeat(v[0]),
        6 => Vector6::from_column_slice(&v),
        n => {
            return Err(NmpcCliError::Input(format!(
                "--{name}: expected 1 or 6 comma-separated values, got {n}"
            )))
        }
    };
    if d.iter().any(|x| !x.is_finite() || *x < 0.0) {
        return Err(NmpcCliError::Input(format!(
            "--{name}: weights must be finite and non-negative"
        )));
    }
    Ok(Matrix6::from_diagonal(&d))
}

fn check_horizon(n: usize) -> Result<(), NmpcCliError> {
    match n {
        10 | 20 | 40 => Ok(()),
        _ => Err(NmpcCliError::Input(format!(
            "--n: horizon must be 10, 20 or 40, got {n}"
        ))),
    }
}

fn check_period(t: f64) -> Result<(), NmpcCliError> {
    if t > 0.0 && t.is_finite() {
        Ok(())
    } else {
        Err(NmpcCliError::Input(format!(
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
pub fn run(args: &NmpcArgs, out: &mut dyn Write) -> Result<(), NmpcCliError> {
    match &args.command {
        NmpcCommand::Solve(a) => solve(a, out),
        NmpcCommand::ClosedLoop(a) => closed_loop(a, out),
    }
}

fn solve(a: &SolveArgs, out: &mut dyn Write) -> Result<(), NmpcCliError> {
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
) -> Result<SolveResult, NmpcCliError> {
    let mut ws = Box::new(Workspace::<N, MEMORY>::new());
    let t0 = Instant::now();
    let report = ws
        .solve(problem, state, settings, None)
        .map_err(|e| nmpc_err("solve", e))?;
    let seconds = t0.elapsed().as_secs_f64();
    let predicted = (1..=N).filter_map(|k| ws.predicted(k)).collect();
    Ok((report, ws.inputs().to_vec(), predicted, seconds))
}

/// One period of the closed loop, for the CSV.
struct Period {
    state: State,
    u: Vector6<f64>,
    u_phys: Vector6<f64>,
    solve_s: f64,
    iterations: u32,
}

struct LoopResult {
    periods: Vec<Period>,
    final_state: State,
    input_cost: f64,
    max_bound_excess: Option<f64>,
    not_converged: usize,
}

fn scenario_problem(s: Scenario, t: f64) -> Result<(Problem, State), NmpcCliError> {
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

fn run_loop<const N: usize>(
    p: &Problem,
    x0: State,
    steps: usize,
) -> Result<LoopResult, NmpcCliError> {
    let mut ws = Box::new(Workspace::<N, MEMORY>::new());
    let settings = Settings::default();
    let hover = p.hover_input();
    let mut x = x0;
    let mut periods = Vec::with_capacity(steps);
    let mut input_cost = 0.0;
    let mut max_bound_excess: Option<f64> = None;
    let mut not_converged = 0;
    for _ in 0..steps {
        ws.shift(p, ShiftFill::RepeatLast);
        let t0 = Instant::now();
        let r = ws
            .solve(p, &x, &settings, None)
            .map_err(|e| nmpc_err("solve", e))?;
        let solve_s = t0.elapsed().as_secs_f64();
        if r.status != SolveStatus::Converged {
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
        });
        x = model_step(p, &x, &u).map_err(|e| nmpc_err("plant step", e))?;
    }
    Ok(LoopResult {
        periods,
        final_state: x,
        input_cost,
        max_bound_excess,
        not_converged,
    })
}

fn closed_loop(a: &ClosedLoopArgs, out: &mut dyn Write) -> Result<(), NmpcCliError> {
    check_horizon(a.n)?;
    let t =
        a.t.unwrap_or(if a.scenario == Scenario::A { 0.05 } else { 0.1 });
    check_period(t)?;
    let duration = if a.scenario == Scenario::A {
        20.0
    } else {
        30.0
    };
    let steps = a.steps.unwrap_or((duration / t).round() as usize);
    if steps == 0 {
        return Err(NmpcCliError::Input("--steps: must be at least 1".into()));
    }
    let (p, x0) = scenario_problem(a.scenario, t)?;
    let res = match a.n {
        10 => run_loop::<10>(&p, x0, steps),
        20 => run_loop::<20>(&p, x0, steps),
        _ => run_loop::<40>(&p, x0, steps),
    }?;
    let first = res.periods[0].solve_s;
    let mut rest: Vec<f64> = res.periods[1..].iter().map(|q| q.solve_s).collect();
    rest.sort_by(|x, y| x.total_cmp(y));
    let stat = |f: &dyn Fn(&[f64]) -> f64| {
        if rest.is_empty() {
            Value::Null
        } else {
            json!(f(&rest))
        }
    };
    let solve_s = json!({
        "first": first,
        "min": stat(&|r| r[0]),
        "median": stat(&|r| r[r.len() / 2]),
        "mean": stat(&|r| r.iter().sum::<f64>() / r.len() as f64),
        "max": stat(&|r| r[r.len() - 1]),
    });
    let iterations_mean = res
        .periods
        .iter()
        .map(|q| f64::from(q.iterations))
        .sum::<f64>()
        / res.periods.len() as f64;
    let converged_step = res.periods.iter().position(|q| q.state.psi.norm() < 1e-2);
    let final_psi_norm = res.final_state.psi.norm();
    let scenario = match a.scenario {
        Scenario::A => "5a",
        Scenario::B => "5b",
        Scenario::BParallel => "5b-parallel",
    };
    if let Some(path) = &a.csv {
        write_csv(path, &res, t)
            .map_err(|e| NmpcCliError::Input(format!("--csv {}: {e}", path.display())))?;
    }
    if a.json {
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
            "solve_s": solve_s,
            "iterations_mean": iterations_mean,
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
        let ms = |x: &Value| {
            x.as_f64()
                .map_or("-".to_string(), |s| format!("{:.4}", s * 1e3))
        };
        writeln!(
            out,
            "solve_ms: first {} | min {} median {} mean {} max {}",
            ms(&solve_s["first"]),
            ms(&solve_s["min"]),
            ms(&solve_s["median"]),
            ms(&solve_s["mean"]),
            ms(&solve_s["max"])
        )?;
        writeln!(out, "iterations_mean: {iterations_mean:.3}")?;
    }
    Ok(())
}

fn write_csv(path: &std::path::Path, res: &LoopResult, t: f64) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "k,time_s,px,py,pz,rx,ry,rz,xi1,xi2,xi3,eta1,eta2,eta3,uc1,uc2,uc3,uc4,uc5,uc6,u1,u2,u3,u4,u5,u6,solve_s,iterations"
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
        writeln!(f, "{}", cells.join(","))?;
    }
    f.flush()
}
