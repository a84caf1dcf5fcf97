//! `ground design analytic`: the DMM-maximising tilt angles of Section 4.3.2 for the SCTR and
//! PCTR families under the hover constraint `mG/(3 cos β cos γ) ≤ f_max`.

use std::fmt::Write as _;
use std::io::Write;

use clap::{Args, Subcommand, ValueEnum};
use fahex_core::analytic::{
    optimize_dmm, AnalyticError, DesignOptions, StructureOptimum, TiltFamily,
};
use fahex_core::model::Vehicle;
use serde::Serialize;

use crate::config::{model_error, vehicle_from_spec, InputError};
use crate::CliError;

/// Arguments of `ground design`.
#[derive(Debug, Clone, Args)]
pub struct DesignArgs {
    /// The design method.
    #[command(subcommand)]
    pub method: DesignMethod,
}

/// Design methods.
#[derive(Debug, Clone, Subcommand)]
pub enum DesignMethod {
    /// Maximise the DMM w_d over the tilt angles (β, γ) subject to the hover constraint
    /// mG/(3 cos β cos γ) ≤ f_max (analytic joint optimisation, Section 4.3.2).
    Analytic(AnalyticDesignArgs),
}

/// Which families `ground design analytic` searches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FamilyChoice {
    /// Symmetric-coplanar-tilted-rotor structures.
    Sctr,
    /// Parallel-coplanar-tilted-rotor structures.
    Pctr,
    /// Both; the better one is the optimum.
    Both,
}

/// Arguments of `ground design analytic`.
#[derive(Debug, Clone, Args)]
pub struct AnalyticDesignArgs {
    /// Vehicle constants: `table-3.2` (Table 3.2), `unit` (r = m = I = 1, κ = 0.01) or a TOML
    /// file.
    #[arg(long, value_name = "table-3.2|unit|FILE", default_value = "table-3.2")]
    pub vehicle: String,
    /// Structure family to search.
    #[arg(long, value_enum, default_value = "both")]
    pub family: FamilyChoice,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
}

/// The optimum of one family.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FamilyOptimum {
    /// `"sctr"` or `"pctr"`; in [`AnalyticDesign`] also `"both"` when the optimum has β = 0
    /// (|β| < 1e-6 rad), which belongs to both.
    pub class: &'static str,
    /// β, rad.
    pub beta: f64,
    /// γ, rad.
    pub gamma: f64,
    /// w_d = √det(ΓΓᵀ).
    pub w_d: f64,
    /// Whether the hover constraint is active at the optimum.
    pub on_boundary: bool,
    /// z of the special point p_cq, m.
    pub z_q: f64,
    /// ΓΓᵀ at the special point, row-major (off-diagonal rounding noise written as 0).
    pub gamma_gamma_t: [[f64; 6]; 6],
}

/// What `ground design analytic` reports. Field names are the stable JSON keys.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnalyticDesign {
    /// The optimum of the winning family (its fields are top-level JSON keys).
    #[serde(flatten)]
    pub optimum: FamilyOptimum,
    /// √diag(ΓΓᵀ): the decomposed DMMs σ_tx, σ_ty, σ_tz, σ_rx, σ_ry, σ_rz.
    pub sigmas: [f64; 6],
    /// The bound c = mG/(3 f_max) of cos β cos γ ≥ c.
    pub hover_cos_min: f64,
    /// Each family searched.
    pub families: Vec<FamilyOptimum>,
}

fn family_optimum(o: &StructureOptimum) -> FamilyOptimum {
    FamilyOptimum {
        class: o.family.name(),
        beta: o.beta,
        gamma: o.gamma,
        w_d: o.w_d,
        on_boundary: o.on_boundary,
        z_q: o.special_point.z,
        gamma_gamma_t: clean_gram(&o.gamma_gamma_t),
    }
}

/// `ΓΓᵀ` row-major with off-diagonal rounding noise (below 1e-12 of `√(aᵢᵢaⱼⱼ)`) set to 0.
fn clean_gram(m: &fahex_core::Matrix6<f64>) -> [[f64; 6]; 6] {
    core::array::from_fn(|i| {
        core::array::from_fn(|j| {
            let x = m[(i, j)];
            if i != j && x.abs() <= 1e-12 * (m[(i, i)] * m[(j, j)]).abs().sqrt() {
                0.0
            } else {
                x
            }
        })
    })
}

/// An analytic-design failure as an input error on `--vehicle`.
fn design_error(e: AnalyticError) -> InputError {
    match e {
        AnalyticError::Structure(m) => model_error("--vehicle", &m),
        AnalyticError::Infeasible => InputError::whole(
            "--vehicle",
            "cannot hover at any tilt: mG/(3 f_max) must be below 1",
        ),
        other => InputError::whole("--vehicle", other.to_string()),
    }
}

/// Runs the design for `vehicle` over the chosen families.
pub fn design(vehicle: &Vehicle, family: FamilyChoice) -> Result<AnalyticDesign, InputError> {
    let families: &[TiltFamily] = match family {
        FamilyChoice::Sctr => &[TiltFamily::Sctr],
        FamilyChoice::Pctr => &[TiltFamily::Pctr],
        FamilyChoice::Both => &[TiltFamily::Sctr, TiltFamily::Pctr],
    };
    let opts = DesignOptions::default();
    let mut found = Vec::new();
    for f in families {
        found.push(optimize_dmm(vehicle, *f, &opts).map_err(design_error)?);
    }
    let best = found
        .iter()
        .max_by(|a, b| a.w_d.total_cmp(&b.w_d))
        .copied()
        .ok_or_else(|| InputError::whole("--family", "no family to search"))?;
    let mut optimum = family_optimum(&best);
    if best.beta.abs() < 1e-6 {
        optimum.class = "both";
    }
    Ok(AnalyticDesign {
        optimum,
        sigmas: core::array::from_fn(|i| best.gamma_gamma_t[(i, i)].max(0.0).sqrt()),
        hover_cos_min: vehicle.mass * vehicle.gravity / (3.0 * vehicle.f_max),
        families: found.iter().map(family_optimum).collect(),
    })
}

/// Human-readable report.
pub fn report(vehicle_spec: &str, d: &AnalyticDesign) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "analytic design for vehicle {vehicle_spec}");
    let _ = writeln!(
        o,
        "maximise w_d = sqrt(det(Gamma Gamma^T)) subject to cos(beta) cos(gamma) >= mG/(3 f_max) = {:.6}",
        d.hover_cos_min
    );
    let _ = writeln!(o);
    for f in &d.families {
        let _ = writeln!(
            o,
            "  {}: beta = {:.6} rad, gamma = {:.6} rad, w_d = {:.6e}{}",
            f.class,
            tidy(f.beta),
            f.gamma,
            f.w_d,
            if f.on_boundary {
                " (hover constraint active)"
            } else {
                ""
            }
        );
    }
    let _ = writeln!(o);
    let _ = writeln!(
        o,
        "optimum: class {}, beta = {:.6} rad, gamma = {:.6} rad, w_d = {:.6e}, z_q = {:.6} m",
        d.optimum.class,
        tidy(d.optimum.beta),
        d.optimum.gamma,
        d.optimum.w_d,
        tidy(d.optimum.z_q)
    );
    let s = d.sigmas;
    let _ = writeln!(
        o,
        "(Gamma Gamma^T)^(1/2) = diag({:.4}, {:.4}, {:.4}, {:.4}, {:.4}, {:.4})",
        s[0], s[1], s[2], s[3], s[4], s[5]
    );
    let _ = writeln!(o, "Gamma Gamma^T at the special point:");
    for row in &d.optimum.gamma_gamma_t {
        let cells: Vec<String> = row.iter().map(|x| format!("{:>12.5}", tidy(*x))).collect();
        let _ = writeln!(o, "  {}", cells.join(" "));
    }
    o
}

/// Rounds values below 5e-7 in magnitude (under the printed precision) to zero for display.
fn tidy(x: f64) -> f64 {
    if x.abs() < 5e-7 {
        0.0
    } else {
        x
    }
}

/// Runs `ground design`.
pub fn run(args: &DesignArgs, out: &mut dyn Write) -> Result<(), CliError> {
    match &args.method {
        DesignMethod::Analytic(a) => {
            let vehicle = vehicle_from_spec(&a.vehicle)?;
            let d = design(&vehicle, a.family)?;
            if a.json {
                serde_json::to_writer(&mut *out, &d).map_err(std::io::Error::from)?;
                writeln!(out)?;
            } else {
                out.write_all(report(&a.vehicle, &d).as_bytes())?;
            }
            Ok(())
        }
    }
}
