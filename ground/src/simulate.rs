//! `ground simulate analytic`: the closed loop (4.2) of a hexarotor under the optimal law
//! (4.14) from any initial state (Simulations 4A/4B, Figs. 4.4, 4.5), integrated on SE(3).

use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};
use fahex_core::analytic::{AnalyticError, ClosedLoopState, ErrorCoords, HexarotorLaw};
use fahex_core::lie::exp_so3;
use fahex_core::manipulability::gamma;
use fahex_core::model::Structure;
use fahex_core::{Matrix3, Vector3, Vector6};
use serde::Serialize;

use crate::config::{model_error, structure_from_spec, vehicle_from_spec, InputError};
use crate::plot::{Figure, LineChart, Panel, Series};
use crate::CliError;

/// Arguments of `ground simulate`.
#[derive(Debug, Clone, Args)]
pub struct SimulateArgs {
    /// The controller to simulate.
    #[command(subcommand)]
    pub method: SimulateMethod,
}

/// Simulated controllers.
#[derive(Debug, Clone, Subcommand)]
pub enum SimulateMethod {
    /// The analytic optimal PD law (4.14) with M = μ(ΓΓᵀ)⁻¹ under zero gravity (Section 4.3.3).
    ///
    /// Integrates ġ = gV̂, V̇ = u* − u_ff on SE(3) and prints U(x₀) (`value`) and the integrated
    /// cost (`cost`), which agree for the optimal law; plots q(g), V and the rotor thrusts Γ⁻¹u*.
    /// The state is that of the control frame: body axes with the origin at the special point
    /// p_cq (the centre of mass for PCTR, and for SCTR with β = 0).
    Analytic(AnalyticSimArgs),
}

/// Arguments of `ground simulate analytic`.
#[derive(Debug, Clone, Args)]
pub struct AnalyticSimArgs {
    /// Vehicle constants: `table-3.2`, `unit` or a TOML file.
    #[arg(long, value_name = "table-3.2|unit|FILE", default_value = "table-3.2")]
    pub vehicle: String,
    /// Rotor layout: `sctr:BETA,GAMMA`, `pctr:BETA,GAMMA` (rad), `kaufman`, `okuma` or a TOML
    /// file; must be SCTR or PCTR in its canonical frame.
    #[arg(long, value_name = "sctr:B,G|pctr:B,G|kaufman|okuma|FILE")]
    pub structure: String,
    /// Initial world position p (m).
    #[arg(long = "p", value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub p: String,
    /// Initial attitude as the rotation vector log(R)∨ (rad).
    #[arg(long, value_name = "A,B,C", allow_hyphen_values = true)]
    pub rotvec: String,
    /// Initial body twist [v; ω] (m/s, rad/s).
    #[arg(long, value_name = "V1,..,V6", allow_hyphen_values = true)]
    pub twist: String,
    /// Ratio μ > 0 of M = μ(ΓΓᵀ)⁻¹ (state against input weight).
    #[arg(long, value_name = "MU", allow_hyphen_values = true)]
    pub mu: f64,
    /// Simulated time (s).
    #[arg(
        long,
        value_name = "S",
        default_value_t = 10.0,
        allow_hyphen_values = true
    )]
    pub duration: f64,
    /// Integration step (s) of the fourth-order Lie-group Runge–Kutta scheme.
    #[arg(
        long,
        value_name = "H",
        default_value_t = 1e-3,
        allow_hyphen_values = true
    )]
    pub step: f64,
    /// Directory for the plot `simulate_analytic.png` (created if missing).
    #[arg(long, value_name = "DIR", default_value = ".")]
    pub out: PathBuf,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
}

/// One recorded instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time, s.
    pub t: f64,
    /// q(g) = [Rᵀp; log(R)∨] (m; rad).
    pub q: [f64; 6],
    /// Body twist [v; ω] (m/s; rad/s).
    pub twist: [f64; 6],
    /// Rotor thrusts Γ⁻¹u_c* (N), without gravity compensation.
    pub thrusts: [f64; 6],
}

/// The outcome of a closed-loop run.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// U(x₀) (4.12).
    pub value: f64,
    /// The integrated cost (4.5) over the run.
    pub cost: f64,
    /// U at the end.
    pub final_value: f64,
    /// ‖q‖ at the end.
    pub final_q_norm: f64,
    /// ‖V‖ at the end.
    pub final_twist_norm: f64,
    /// max over time and rotors of |f_i|, N.
    pub max_thrust: f64,
    /// (∫‖Γ⁻¹u_c*‖² dt)^½, N·s^½ (trapezoid on the step grid).
    pub thrust_l2: f64,
    /// Steps taken.
    pub steps: usize,
    /// Recorded samples (at most about 2000).
    pub samples: Vec<Sample>,
}

fn arr(v: &Vector6<f64>) -> [f64; 6] {
    core::array::from_fn(|i| v[i])
}

/// Integrates the closed loop of `law` from `(rot, pos, twist)` for `duration` s with step
/// `step` s.
pub fn simulate(
    law: &HexarotorLaw,
    rot: Matrix3<f64>,
    pos: Vector3<f64>,
    twist: Vector6<f64>,
    duration: f64,
    step: f64,
) -> Result<Run, AnalyticError> {
    let steps = (duration / step).ceil().max(1.0) as usize;
    let h = duration / steps as f64;
    let stride = steps.div_ceil(2000).max(1);
    let mut s = ClosedLoopState::new(rot, pos, twist);
    let eval = |s: &ClosedLoopState| law.law().evaluate(&s.rot, &s.pos, &s.twist);
    let first = eval(&s)?;
    let sample = |s: &ClosedLoopState, f: &Vector6<f64>| -> Result<Sample, AnalyticError> {
        let c = ErrorCoords::from_pose(&s.rot, &s.pos)?;
        Ok(Sample {
            t: s.time,
            q: arr(&c.q()),
            twist: arr(&s.twist),
            thrusts: arr(f),
        })
    };
    let mut f = law.thrusts(&first.u_c);
    let mut samples = vec![sample(&s, &f)?];
    let mut max_thrust = f.amax();
    let mut l2 = 0.0;
    let mut last = first;
    for k in 1..=steps {
        let prev = f.norm_squared();
        s = s.step(law.law(), h)?;
        last = eval(&s)?;
        f = law.thrusts(&last.u_c);
        max_thrust = max_thrust.max(f.amax());
        l2 += 0.5 * h * (prev + f.norm_squared());
        if k % stride == 0 || k == steps {
            samples.push(sample(&s, &f)?);
        }
    }
    let c = ErrorCoords::from_pose(&s.rot, &s.pos)?;
    Ok(Run {
        value: first.value,
        cost: s.cost,
        final_value: last.value,
        final_q_norm: c.q().norm(),
        final_twist_norm: s.twist.norm(),
        max_thrust,
        thrust_l2: l2.sqrt(),
        steps,
        samples,
    })
}

/// What `ground simulate analytic` reports. Field names are the stable JSON keys.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnalyticSimReport {
    /// The `--structure` argument.
    pub structure: String,
    /// μ.
    pub mu: f64,
    /// w_d of the structure.
    pub w_d: f64,
    /// z of the special point p_cq (origin of the control frame), m.
    pub z_q: f64,
    /// U(x₀) (4.12): the optimal cost from the initial state.
    pub value: f64,
    /// The integrated cost (4.5) of the simulated run.
    pub cost: f64,
    /// (cost − value)/value.
    pub relative_gap: f64,
    /// U at the end of the run.
    pub final_value: f64,
    /// ‖q‖ at the end.
    pub final_q_norm: f64,
    /// ‖V‖ at the end.
    pub final_twist_norm: f64,
    /// max |f_i| over the run, N.
    pub max_thrust: f64,
    /// (∫‖Γ⁻¹u‖² dt)^½, N·s^½.
    pub thrust_l2: f64,
    /// Simulated time, s.
    pub duration: f64,
    /// Integration step, s.
    pub step: f64,
    /// Steps taken.
    pub steps: usize,
    /// The plot written.
    pub plot: String,
}

/// Parses `N` comma-separated finite numbers given to option `origin`.
pub fn parse_vector<const N: usize>(origin: &str, s: &str) -> Result<[f64; N], InputError> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad = || {
        InputError::whole(
            origin,
            format!("`{s}`: expected {N} comma-separated numbers"),
        )
    };
    if parts.len() != N {
        return Err(bad());
    }
    let mut out = [0.0f64; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p.parse().map_err(|_| bad())?;
        if !o.is_finite() {
            return Err(InputError::whole(
                origin,
                format!("`{s}`: values must be finite"),
            ));
        }
    }
    Ok(out)
}

fn law_error(e: AnalyticError) -> InputError {
    match e {
        AnalyticError::Structure(m) => model_error("--structure", &m),
        AnalyticError::NotPositive | AnalyticError::NonFinite => {
            InputError::whole("--mu", "must be a positive finite number")
        }
        AnalyticError::NotDiagonal => InputError::whole(
            "--structure",
            "Gamma Gamma^T is not diagonal at the special point: not an SCTR/PCTR structure in its canonical frame",
        ),
        other => InputError::whole("--structure", other.to_string()),
    }
}

fn write_plot(path: &Path, title: &str, run: &Run) -> Result<(), CliError> {
    let t: Vec<f64> = run.samples.iter().map(|s| s.t).collect();
    let col = |f: &dyn Fn(&Sample) -> f64| run.samples.iter().map(f).collect::<Vec<f64>>();
    let q_names = ["(R^T p)x", "(R^T p)y", "(R^T p)z", "ψx", "ψy", "ψz"];
    let v_names = ["vx", "vy", "vz", "ωx", "ωy", "ωz"];
    let mut q = LineChart::new("pose error q(g)")
        .x_label("t [s]")
        .y_label("[m], [rad]");
    let mut v = LineChart::new("body twist V")
        .x_label("t [s]")
        .y_label("[m/s], [rad/s]");
    let mut f = LineChart::new(format!(
        "rotor thrusts Γ⁻¹u (no gravity compensation), ‖Γ⁻¹u‖_L2 = {:.3} N·s^½",
        run.thrust_l2
    ))
    .x_label("t [s]")
    .y_label("[N]");
    for i in 0..6 {
        q = q.series(Series::from_xy(q_names[i], &t, &col(&|s| s.q[i])));
        v = v.series(Series::from_xy(v_names[i], &t, &col(&|s| s.twist[i])));
        f = f.series(Series::from_xy(
            format!("f{}", i + 1),
            &t,
            &col(&|s| s.thrusts[i]),
        ));
    }
    Figure::new(1000, 1050)
        .title(title)
        .panel(Panel::Lines(q))
        .panel(Panel::Lines(v))
        .panel(Panel::Lines(f))
        .save_png(path)
        .map_err(|e| CliError::Io(std::io::Error::other(e.to_string())))
}

fn w_d_of(s: &Structure) -> f64 {
    gamma(s, &Vector3::zeros())
        .map(|g| g.lu().determinant().abs())
        .unwrap_or(f64::NAN)
}

/// Runs `ground simulate analytic`.
pub fn run_analytic(a: &AnalyticSimArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let vehicle = vehicle_from_spec(&a.vehicle)?;
    let structure = structure_from_spec(&a.structure, &vehicle)?;
    let p = parse_vector::<3>("--p", &a.p)?;
    let rv = parse_vector::<3>("--rotvec", &a.rotvec)?;
    let tw = parse_vector::<6>("--twist", &a.twist)?;
    if !(a.mu.is_finite() && a.mu > 0.0) {
        return Err(InputError::whole("--mu", "must be a positive finite number").into());
    }
    if !(a.duration.is_finite() && a.duration > 0.0) {
        return Err(InputError::whole("--duration", "must be a positive finite number").into());
    }
    if !(a.step.is_finite() && a.step > 0.0) {
        return Err(InputError::whole("--step", "must be a positive finite number").into());
    }
    if a.duration / a.step > 1e7 {
        return Err(InputError::whole("--step", "more than 1e7 steps: use a larger step").into());
    }
    let law = HexarotorLaw::new(&structure, a.mu).map_err(law_error)?;
    let rot = exp_so3(&Vector3::from(rv));
    let run = simulate(
        &law,
        rot,
        Vector3::from(p),
        Vector6::from(tw),
        a.duration,
        a.step,
    )
    .map_err(|e| {
        InputError::whole(
            "--twist",
            format!("the closed loop left the valid state space: {e}"),
        )
    })?;
    std::fs::create_dir_all(&a.out)?;
    let plot = a.out.join("simulate_analytic.png");
    let title = format!(
        "{} · μ = {} · U(x₀) = {:.4}, J = {:.4}",
        a.structure, a.mu, run.value, run.cost
    );
    write_plot(&plot, &title, &run)?;
    let rep = AnalyticSimReport {
        structure: a.structure.clone(),
        mu: a.mu,
        w_d: w_d_of(&structure),
        z_q: law.special_point().z,
        value: run.value,
        cost: run.cost,
        relative_gap: (run.cost - run.value) / run.value,
        final_value: run.final_value,
        final_q_norm: run.final_q_norm,
        final_twist_norm: run.final_twist_norm,
        max_thrust: run.max_thrust,
        thrust_l2: run.thrust_l2,
        duration: a.duration,
        step: a.duration / run.steps as f64,
        steps: run.steps,
        plot: plot.display().to_string(),
    };
    if a.json {
        serde_json::to_writer(&mut *out, &rep).map_err(std::io::Error::from)?;
        writeln!(out)?;
    } else {
        out.write_all(report(&rep).as_bytes())?;
    }
    Ok(())
}

/// Human-readable report.
pub fn report(r: &AnalyticSimReport) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "analytic optimal control, structure {} (w_d = {:.4e}, z_q = {:.4} m), mu = {}",
        r.structure, r.w_d, r.z_q, r.mu
    );
    let _ = writeln!(o, "value U(x0)      = {:.6}", r.value);
    let _ = writeln!(
        o,
        "integrated cost  = {:.6} over {} s ({} steps of {:.3e} s), relative gap {:.2e}",
        r.cost, r.duration, r.steps, r.step, r.relative_gap
    );
    let _ = writeln!(
        o,
        "final: U = {:.3e}, |q| = {:.3e}, |V| = {:.3e}",
        r.final_value, r.final_q_norm, r.final_twist_norm
    );
    let _ = writeln!(
        o,
        "thrusts (no gravity compensation): max |f_i| = {:.4} N, L2 norm = {:.4} N s^0.5",
        r.max_thrust, r.thrust_l2
    );
    let _ = writeln!(o, "plot: {}", r.plot);
    o
}

/// Runs `ground simulate`.
pub fn run(args: &SimulateArgs, out: &mut dyn Write) -> Result<(), CliError> {
    match &args.method {
        SimulateMethod::Analytic(a) => run_analytic(a, out),
    }
}
