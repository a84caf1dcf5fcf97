//! `ground analyze`: allocation matrix, dynamic manipulability, DME, special point, class and
//! hover feasibility of one vehicle and rotor layout (dissertation chapter 3).

use std::fmt::Write as _;
use std::io::Write;

use fahex_core::alloc::{seed_hover_margin, Allocator};
use fahex_core::manipulability::{dme_axes, dmm, gamma, sigmas_numeric, special_point};
use fahex_core::model::{classify, Class, Structure, Vehicle};
use fahex_core::Vector3;
use serde::Serialize;

use crate::config::{structure_from_spec, vehicle_from_spec};
use crate::CliError;

/// Arguments of `ground analyze`.
#[derive(Debug, Clone, clap::Args)]
pub struct AnalyzeArgs {
    /// Vehicle constants: `table-3.2` (Table 3.2), `unit` (r = m = I = 1, κ = 0.01) or a TOML
    /// file.
    #[arg(long, value_name = "table-3.2|unit|FILE", default_value = "table-3.2")]
    pub vehicle: String,
    /// Rotor layout: `sctr:BETA,GAMMA`, `pctr:BETA,GAMMA` (radians), `kaufman`, `okuma` or a
    /// TOML file.
    #[arg(
        long,
        value_name = "sctr:B,G|pctr:B,G|kaufman|okuma|FILE",
        default_value = "sctr:0,0.8148"
    )]
    pub structure: String,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
}

/// One principal axis of the DME.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxisReport {
    /// Semi-axis length (singular value of Γ).
    pub length: f64,
    /// Unit direction `[v̇x, v̇y, v̇z, ω̇x, ω̇y, ω̇z]`.
    pub axis: [f64; 6],
}

/// Decomposed DMMs (Theorem 3.3) in the plane frame at the special point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SigmaReport {
    /// σ_tx, σ_ty, σ_tz, m/s² per N.
    pub translational: [f64; 3],
    /// σ_rx, σ_ry, σ_rz, rad/s² per N.
    pub rotational: [f64; 3],
}

/// One rotor lost ([`fahex_core::failure::rotor_loss`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RotorLossReport {
    /// The lost rotor, 1-6.
    pub rotor: usize,
    /// Largest zero-torque thrust of the remaining rotors within [f_min, f_max], over the
    /// weight (below 1: no static hover).
    pub margin: f64,
    /// The other rotors (1-6) that must be at zero for zero torque.
    pub must_stop: Vec<usize>,
    /// Rank of the torque map of the rotors left running (below 3: a torque direction is
    /// available one way only, or not at all).
    pub torque_rank: usize,
    /// Angle of that largest force from body z, rad: the hover attitude's tilt.
    pub force_tilt_rad: f64,
    /// The thrusts of that force, N.
    pub thrusts: [f64; 6],
}

/// Everything `ground analyze` reports. Field names are the stable JSON keys.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Analysis {
    /// Total DMM |det Γ| (independent of the output point).
    pub w_d: f64,
    /// Translational DMM at the centre of mass.
    pub w_dt: f64,
    /// Rotational DMM (independent of the output point).
    pub w_dr: f64,
    /// z_q of Lemma 3.2 in the plane frame, m (SCTR / PCTR / both only).
    pub z_q: Option<f64>,
    /// The numeric special point of (3.10), body frame, m.
    pub special_point: Option<[f64; 3]>,
    /// How far translation and rotation stay coupled at the special point (0: decoupled).
    pub special_point_residual: Option<f64>,
    /// DME principal axes at the centre of mass, longest first.
    pub dme_axes: Vec<AxisReport>,
    /// `"sctr"`, `"pctr"`, `"both"` or `"other"`.
    pub class: &'static str,
    /// Recovered β, rad.
    pub beta: Option<f64>,
    /// Recovered γ, rad.
    pub gamma: Option<f64>,
    /// Recovered hexagon radius r, m.
    pub arm: Option<f64>,
    /// Whether the inertia is diag(I_h, I_h, I_v) in the plane frame.
    pub inertia_symmetric: Option<bool>,
    /// Decomposed DMMs at the special point, plane frame.
    pub sigmas: Option<SigmaReport>,
    /// Whether B is invertible.
    pub fully_actuated: bool,
    /// σ_min/σ_max of B.
    pub inverse_condition: f64,
    /// Whether the level-hover thrusts lie within the limits.
    pub hover_feasible: bool,
    /// `min_i min(f_i − f_min, f_max − f_i)` at hover, N (negative: infeasible).
    pub hover_margin: Option<f64>,
    /// Level-hover thrusts, N.
    pub hover_thrusts: Option<[f64; 6]>,
    /// `f_max − mG/(3 cos β cos γ)`, N: the seed's constraint (SCTR / PCTR / both only).
    pub seed_hover_margin: Option<f64>,
    /// B, row-major: `[f; τ] = B · (f₁..f₆)`.
    pub allocation: [[f64; 6]; 6],
    /// What the other five rotors can do when one is lost, rotor 1 to 6.
    pub rotor_loss: Vec<RotorLossReport>,
}

/// Analyses a structure (`vehicle` supplies f_max and G for the seed's hover constraint).
pub fn analyze(vehicle: &Vehicle, s: &Structure) -> Analysis {
    let b = fahex_core::alloc::allocation_matrix(s);
    let allocation = core::array::from_fn(|i| core::array::from_fn(|j| b[(i, j)]));
    let (w, axes) = match gamma(s, &Vector3::zeros()) {
        Ok(g) => (
            dmm(&g),
            dme_axes(&g).map(|a| a.to_vec()).unwrap_or_default(),
        ),
        Err(_) => (None, Vec::new()),
    };
    let dme_axes = axes
        .iter()
        .map(|a| AxisReport {
            length: a.length,
            axis: core::array::from_fn(|i| a.axis[i]),
        })
        .collect();
    let sp = special_point(s).ok();
    let c = classify(s);
    let fit = c.fit;
    let z_q = match (fit, sp) {
        (Some(f), Some(p)) => Some((f.plane_rot.transpose() * p.point).z),
        _ => None,
    };
    let sigmas = fit.and_then(|f| {
        let canon = s.rotated(&f.plane_rot.transpose());
        sigmas_numeric(&canon).ok().map(|x| SigmaReport {
            translational: [x.tx, x.ty, x.tz],
            rotational: [x.rx, x.ry, x.rz],
        })
    });
    let alloc = Allocator::new(s);
    let (inverse_condition, hover) = match &alloc {
        Ok(a) => (a.inverse_condition(), Some(a.hover())),
        Err(fahex_core::alloc::AllocError::NotFullyActuated { inverse_condition }) => {
            (*inverse_condition, None)
        }
        Err(_) => (0.0, None),
    };
    let seed = fit.and_then(|f| {
        let v = Vehicle {
            mass: s.mass,
            gravity: s.gravity,
            ..*vehicle
        };
        seed_hover_margin(&v, f.beta, f.gamma)
    });
    Analysis {
        w_d: w.map_or(0.0, |w| w.w_d),
        w_dt: w.map_or(0.0, |w| w.w_dt),
        w_dr: w.map_or(0.0, |w| w.w_dr),
        z_q,
        special_point: sp.map(|p| [p.point.x, p.point.y, p.point.z]),
        special_point_residual: sp.map(|p| p.residual),
        dme_axes,
        class: c.class.name(),
        beta: fit.map(|f| f.beta),
        gamma: fit.map(|f| f.gamma),
        arm: fit.map(|f| f.arm),
        inertia_symmetric: fit.map(|f| f.inertia_symmetric),
        sigmas,
        fully_actuated: alloc.is_ok(),
        inverse_condition,
        hover_feasible: hover.is_some_and(|h| h.feasible()),
        hover_margin: hover.map(|h| h.margin),
        hover_thrusts: hover.map(|h| h.thrusts),
        seed_hover_margin: seed,
        allocation,
        rotor_loss: rotor_loss_reports(s),
    }
}

/// [`RotorLossReport`]s of every rotor (none for a structure without a positive weight).
pub fn rotor_loss_reports(s: &Structure) -> Vec<RotorLossReport> {
    fahex_core::failure::rotor_losses(s)
        .map(|l| {
            l.iter()
                .map(|x| RotorLossReport {
                    rotor: x.rotor + 1,
                    margin: x.margin,
                    must_stop: (0..6).filter(|j| x.must_stop[*j]).map(|j| j + 1).collect(),
                    torque_rank: x.torque_rank,
                    force_tilt_rad: x.force_tilt(),
                    thrusts: x.thrusts,
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Rounds values that are zero up to rounding (|x| < 1e-12) to 0 for display, so the report
/// shows no "-0.0000".
fn tidy(x: f64) -> f64 {
    if x.abs() < 1e-12 {
        0.0
    } else {
        x
    }
}

/// The human-readable report.
pub fn report(vehicle_spec: &str, structure_spec: &str, a: &Analysis) -> String {
    let mut o = String::new();
    let opt =
        |x: Option<f64>, unit: &str| x.map_or("-".to_owned(), |x| format!("{:.6} {unit}", tidy(x)));
    let _ = writeln!(o, "vehicle    {vehicle_spec}");
    let _ = writeln!(o, "structure  {structure_spec}");
    let _ = writeln!(o);
    let _ = writeln!(
        o,
        "allocation matrix B  ([f; tau] = B f; rows fx fy fz tx ty tz)"
    );
    for (row, name) in a
        .allocation
        .iter()
        .zip(["fx", "fy", "fz", "tx", "ty", "tz"])
    {
        let cells: Vec<String> = row.iter().map(|x| format!("{:>10.6}", tidy(*x))).collect();
        let _ = writeln!(o, "  {name} {}", cells.join(" "));
    }
    let _ = writeln!(
        o,
        "  fully actuated: {} (sigma_min/sigma_max of B = {:.4e})",
        if a.fully_actuated { "yes" } else { "no" },
        a.inverse_condition
    );
    let _ = writeln!(o);
    let _ = writeln!(o, "dynamic manipulability (at the centre of mass)");
    let _ = writeln!(o, "  w_d  = {:.6e}  (total)", a.w_d);
    let _ = writeln!(o, "  w_dt = {:.6e}  (translational)", a.w_dt);
    let _ = writeln!(o, "  w_dr = {:.6e}  (rotational)", a.w_dr);
    let _ = writeln!(o);
    let _ = writeln!(
        o,
        "DME principal axes  (length; direction [vx vy vz wx wy wz])"
    );
    for ax in &a.dme_axes {
        let cells: Vec<String> = ax
            .axis
            .iter()
            .map(|x| format!("{:>7.4}", tidy(*x)))
            .collect();
        let _ = writeln!(o, "  {:>12.5} ; {}", ax.length, cells.join(" "));
    }
    let _ = writeln!(o);
    match (a.special_point, a.special_point_residual) {
        (Some(p), Some(r)) => {
            let _ = writeln!(
                o,
                "special point p_cq = [{:.6}, {:.6}, {:.6}] m (body), coupling residual {:.2e}",
                tidy(p[0]),
                tidy(p[1]),
                tidy(p[2]),
                r
            );
        }
        _ => {
            let _ = writeln!(
                o,
                "special point p_cq: undefined (rotation not fully actuated)"
            );
        }
    }
    let _ = writeln!(o, "  z_q = {}", opt(a.z_q, "m (plane frame)"));
    let _ = writeln!(o);
    let _ = writeln!(o, "class {}", a.class);
    if a.class != Class::Other.name() {
        let _ = writeln!(o, "  beta  = {}", opt(a.beta, "rad"));
        let _ = writeln!(o, "  gamma = {}", opt(a.gamma, "rad"));
        let _ = writeln!(o, "  r     = {}", opt(a.arm, "m"));
        if let Some(sym) = a.inertia_symmetric {
            let _ = writeln!(
                o,
                "  inertia diag(I_h, I_h, I_v) in the plane frame: {}",
                if sym { "yes" } else { "no" }
            );
        }
        if let Some(s) = &a.sigmas {
            let _ = writeln!(
                o,
                "  sigma_t = [{:.5}, {:.5}, {:.5}]  sigma_r = [{:.5}, {:.5}, {:.5}]",
                s.translational[0],
                s.translational[1],
                s.translational[2],
                s.rotational[0],
                s.rotational[1],
                s.rotational[2]
            );
        }
    }
    let _ = writeln!(o);
    match (a.hover_margin, a.hover_thrusts) {
        (Some(m), Some(f)) => {
            let cells: Vec<String> = f.iter().map(|x| format!("{x:.4}")).collect();
            let _ = writeln!(
                o,
                "hover (level): {}, margin {m:.4} N, thrusts [{}] N",
                if a.hover_feasible {
                    "feasible"
                } else {
                    "infeasible"
                },
                cells.join(", ")
            );
        }
        _ => {
            let _ = writeln!(o, "hover (level): infeasible (not fully actuated)");
        }
    }
    if !a.rotor_loss.is_empty() {
        let _ = writeln!(
            o,
            "one rotor lost: largest zero-torque thrust of the others / weight, rotors that must \
             stop, torque rank of those left running, tilt of that force"
        );
        for l in &a.rotor_loss {
            let stop: Vec<String> = l.must_stop.iter().map(|j| j.to_string()).collect();
            let stop = if stop.is_empty() {
                "none".to_owned()
            } else {
                stop.join(", ")
            };
            let _ =
                writeln!(
                o,
                "  rotor {}: margin {:.3} ({}), must stop: {stop}, torque rank {}, tilt {:.1} deg",
                l.rotor,
                l.margin,
                if l.margin >= 1.0 { "can hover" } else { "cannot hover" },
                l.torque_rank,
                l.force_tilt_rad.to_degrees()
            );
        }
    }
    if let Some(m) = a.seed_hover_margin {
        let _ = writeln!(
            o,
            "seed constraint mG/(3 cos beta cos gamma) <= f_max: {} (margin {m:.4} N)",
            if m >= 0.0 { "met" } else { "violated" }
        );
    }
    o
}

/// Runs `ground analyze`, writing to `out`.
pub fn run(args: &AnalyzeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let vehicle = vehicle_from_spec(&args.vehicle)?;
    let structure = structure_from_spec(&args.structure, &vehicle)?;
    let a = analyze(&vehicle, &structure);
    if args.json {
        serde_json::to_writer(&mut *out, &a).map_err(std::io::Error::from)?;
        writeln!(out)?;
    } else {
        out.write_all(report(&args.vehicle, &args.structure, &a).as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The figures of one rotor lost on the default vehicle, the γ = 0.8148 SCTR, Okuma's PCTR
    /// and the section-5.3 PCTR optimum, through the CLI's own report.
    #[test]
    fn rotor_loss_is_reported_for_each_rotor() {
        let v = Vehicle::table_3_2();
        for (s, margin) in [
            (Structure::sctr(&v, 0.0, 0.4234).unwrap(), 1.816),
            (Structure::sctr(&v, 0.0, 0.8148).unwrap(), 1.509),
            (Structure::okuma(&v).unwrap(), 1.374),
            (Structure::pctr(&v, 0.1813, 0.0560).unwrap(), 1.918),
        ] {
            let a = analyze(&v, &s);
            assert_eq!(a.rotor_loss.len(), 6);
            for (i, l) in a.rotor_loss.iter().enumerate() {
                assert_eq!(l.rotor, i + 1);
                assert!((l.margin - margin).abs() < 1e-3, "{l:?}");
                assert_eq!(l.must_stop, vec![(i + 3) % 6 + 1]);
                assert_eq!(l.torque_rank, 2);
            }
            let text = report("table-3.2", "x", &a);
            assert!(text.contains(&format!(
                "rotor 3: margin {margin:.3} (can hover), must stop: 6, torque rank 2"
            )));
        }
    }

    #[test]
    fn okuma_analysis() {
        let v = Vehicle::unit();
        let a = analyze(&v, &Structure::okuma(&v).unwrap());
        assert_eq!(a.class, "pctr");
        assert!((a.w_d - 2.8284).abs() < 5e-5);
        assert!(a.z_q.unwrap().abs() < 1e-12);
        let s = a.sigmas.unwrap();
        assert!((s.translational[0] - s.translational[2]).abs() < 1e-9);
        assert!(a.hover_feasible);
    }

    #[test]
    fn parallel_hexarotor_is_reported_not_fully_actuated() {
        let v = Vehicle::table_3_2();
        let a = analyze(&v, &Structure::sctr(&v, 0.0, 0.0).unwrap());
        assert!(!a.fully_actuated && !a.hover_feasible);
        assert!(a.hover_margin.is_none());
        assert!(a.w_d < 1e-6);
        assert_eq!(a.class, "both");
        let text = report("table-3.2", "sctr:0,0", &a);
        assert!(text.contains("fully actuated: no"));
    }

    #[test]
    fn sctr_z_q_matches_lemma_3_2() {
        let v = Vehicle::table_3_2();
        let a = analyze(&v, &Structure::sctr(&v, 0.3, 0.5).unwrap());
        let z = fahex_core::manipulability::z_q_sctr(&v, 0.3, 0.5).unwrap();
        assert!((a.z_q.unwrap() - z).abs() < 1e-12);
        let s = a.sigmas.unwrap();
        let c = fahex_core::manipulability::sigmas_sctr(&v, 0.3, 0.5).unwrap();
        assert!((s.translational[0] - c.tx).abs() < 1e-9);
        assert!((s.rotational[2] - c.rz).abs() < 1e-9);
    }
}
