//! `ground nmpc solve`: one open-loop solve from a pose error and physical body twist.

use std::io::Write;
use std::time::Instant;

use fahex_core::lie::{exp_so3, log_so3};
use fahex_core::nmpc::{
    pose_from_psi, state_from_pose, NewtonWorkspace, Problem, Settings, SolveReport, State,
};
use fahex_core::{Vector3, Vector6};
use serde_json::{json, Value};

use super::{
    check_horizon, check_period, nmpc_err, parse_k, parse_weight, status_name, v, SolveArgs, MEMORY,
};
use crate::CliError;

pub(super) fn solve(a: &SolveArgs, out: &mut dyn Write) -> Result<(), CliError> {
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
