//! `ground export`: a structure for other tools.
//!
//! `ground export px4 STRUCTURE` writes the rotor geometry as parameters of PX4's control
//! allocator, which builds each rotor's effectiveness column (per unit thrust coefficient) as
//! `thrust = CT·a`, `moment = CT·(p × a) − CT·KM·a` in the FRD body frame, with `p` the rotor
//! position (CA_ROTORn_PX/PY/PZ), `a` the unit thrust axis (CA_ROTORn_AX/AY/AZ) and KM the
//! moment ratio, positive for a propeller turning counter-clockwise seen from above.
//!
//! fahex's rotor wrench is `p × t f + ς κ t f` in its body frame (x forward, y left, z up),
//! so with `p_frd = Rx(π) p` and `a = Rx(π) t` (a proper rotation keeps cross products) the
//! two agree when `KM = −ς κ`: a rotor whose counter torque points along its thrust (ς = +1)
//! turns clockwise and gets a negative KM. CA_ROTORn_CT is set to the rotor's thrust limit
//! f_max (N), i.e. the thrust at full output for PX4's `Thrust = CT·u²` with `u ∈ [0, 1]`.
//!
//! Two formats: `params` (QGroundControl's tab-separated parameter file, one
//! `VEHICLE COMPONENT NAME VALUE TYPE` line per parameter, type 6 = INT32, 9 = REAL32) and
//! `script` (`param set-default NAME VALUE` lines for an airframe file).

use std::io::Write;
use std::path::PathBuf;

use fahex_core::frames::body_to_frd;
use fahex_core::model::Structure;

use crate::config::{structure_from_spec, vehicle_from_spec};
use crate::CliError;

/// Arguments of `ground export`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// What to export to.
    #[command(subcommand)]
    pub target: ExportTarget,
}

/// Export targets.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum ExportTarget {
    /// PX4 control-allocator parameters (CA_ROTOR_COUNT, CA_ROTORn_PX/PY/PZ, AX/AY/AZ in
    /// FRD, KM with the spin sign, CT).
    Px4(Px4Args),
}

/// Output format of `ground export px4`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Px4Format {
    /// QGroundControl parameter file (`.params`).
    Params,
    /// `param set-default` lines for a PX4 airframe script.
    Script,
}

/// Arguments of `ground export px4`.
#[derive(Debug, Clone, clap::Args)]
pub struct Px4Args {
    /// Rotor layout: a structure TOML file (as written by `ground optimize`), or
    /// `sctr:BETA,GAMMA`, `pctr:BETA,GAMMA`, `kaufman`, `okuma`.
    #[arg(value_name = "STRUCTURE")]
    pub structure: String,
    /// Vehicle constants: `table-3.2`, `unit` or a TOML file.
    #[arg(long, value_name = "table-3.2|unit|FILE", default_value = "table-3.2")]
    pub vehicle: String,
    /// Output format.
    #[arg(long, value_enum, default_value = "params")]
    pub format: Px4Format,
    /// MAVLink system id written in the `params` format.
    #[arg(long, default_value_t = 1)]
    pub sysid: u8,
    /// MAVLink component id written in the `params` format.
    #[arg(long, default_value_t = 1)]
    pub compid: u8,
    /// Write to this file instead of standard output.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// A PX4 parameter value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamValue {
    /// MAV_PARAM_TYPE_INT32 (6).
    Int(i32),
    /// MAV_PARAM_TYPE_REAL32 (9).
    Real(f64),
}

impl ParamValue {
    /// MAV_PARAM_TYPE of the value.
    pub fn mav_type(&self) -> u8 {
        match self {
            ParamValue::Int(_) => 6,
            ParamValue::Real(_) => 9,
        }
    }

    fn text(&self) -> String {
        match self {
            ParamValue::Int(i) => i.to_string(),
            // Nine significant digits round-trip an f32; PX4 stores REAL32.
            ParamValue::Real(x) => {
                let v = if x.abs() < 5e-10 { 0.0 } else { *x };
                let s = format!("{v:.9}");
                let s = s.trim_end_matches('0');
                s.strip_suffix('.')
                    .map_or_else(|| s.to_owned(), |t| t.to_owned())
            }
        }
    }
}

/// The control-allocator parameters of a structure, in PX4's order.
pub fn px4_parameters(s: &Structure) -> Vec<(String, ParamValue)> {
    let mut p = vec![
        ("CA_AIRFRAME".to_string(), ParamValue::Int(0)),
        ("CA_ROTOR_COUNT".to_string(), ParamValue::Int(6)),
    ];
    for (i, r) in s.rotors.iter().enumerate() {
        let pos = body_to_frd(&r.pos);
        let axis = body_to_frd(&r.axis());
        let km = -f64::from(r.spin) * s.kappa;
        let vals = [
            ("PX", pos.x),
            ("PY", pos.y),
            ("PZ", pos.z),
            ("AX", axis.x),
            ("AY", axis.y),
            ("AZ", axis.z),
            ("KM", km),
            ("CT", s.f_max[i]),
        ];
        for (k, v) in vals {
            p.push((format!("CA_ROTOR{i}_{k}"), ParamValue::Real(v)));
        }
    }
    p
}

/// The parameters as text in `format`.
pub fn px4_text(s: &Structure, format: Px4Format, sysid: u8, compid: u8, origin: &str) -> String {
    let params = px4_parameters(s);
    let mut t = String::new();
    match format {
        Px4Format::Params => {
            t += &format!("# Onboard parameters for Vehicle {sysid}\n");
            t += "#\n";
            t += &format!("# fahex hexarotor geometry from {origin} (control allocator, FRD)\n");
            t += "#\n";
            t += "# Vehicle-Id Component-Id Name Value Type\n";
            for (name, v) in &params {
                t += &format!(
                    "{sysid}\t{compid}\t{name}\t{}\t{}\n",
                    v.text(),
                    v.mav_type()
                );
            }
        }
        Px4Format::Script => {
            t += &format!("# fahex hexarotor geometry from {origin} (control allocator, FRD)\n");
            for (name, v) in &params {
                t += &format!("param set-default {name} {}\n", v.text());
            }
        }
    }
    t
}

/// `ground export`.
pub fn run(args: &ExportArgs, out: &mut dyn Write) -> Result<(), CliError> {
    match &args.target {
        ExportTarget::Px4(a) => {
            let vehicle = vehicle_from_spec(&a.vehicle)?;
            let s = structure_from_spec(&a.structure, &vehicle)?;
            let text = px4_text(&s, a.format, a.sysid, a.compid, &a.structure);
            match &a.out {
                Some(path) => std::fs::write(path, text)?,
                None => out.write_all(text.as_bytes())?,
            }
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fahex_core::alloc::allocation_matrix;
    use fahex_core::model::Vehicle;
    use fahex_core::{Matrix6, Vector3};

    /// The values of a `.params` text by name.
    fn parse(text: &str) -> std::collections::HashMap<String, (f64, u8)> {
        text.lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| {
                let f: Vec<&str> = l.split('\t').collect();
                assert_eq!(f.len(), 5, "{l}");
                assert_eq!((f[0], f[1]), ("1", "1"));
                (
                    f[2].to_owned(),
                    (f[3].parse().unwrap(), f[4].parse().unwrap()),
                )
            })
            .collect()
    }

    #[test]
    fn px4_effectiveness_of_the_export_is_our_allocation_matrix_in_frd() {
        let v = Vehicle::table_3_2();
        for s in [
            Structure::sctr(&v, 0.2, -0.45).unwrap(),
            Structure::pctr(&v, 0.45, 0.14).unwrap(),
            Structure::okuma(&v).unwrap(),
            Structure::gtr(
                &v,
                [0.1, -0.2, 0.3, 0.0, 0.5, -0.1],
                [0.2, 0.1, -0.3, 0.4, 0.0, 0.1],
            )
            .unwrap(),
        ] {
            let text = px4_text(&s, Px4Format::Params, 1, 1, "test");
            let p = parse(&text);
            assert_eq!(p["CA_ROTOR_COUNT"], (6.0, 6));
            // PX4's column per unit CT: [moment; thrust] = [p × a − KM a; a] (FRD).
            let mut px4 = Matrix6::zeros();
            for i in 0..6 {
                let g = |k: &str| {
                    let (x, t) = p[&format!("CA_ROTOR{i}_{k}")];
                    assert_eq!(t, 9);
                    x
                };
                let pos = Vector3::new(g("PX"), g("PY"), g("PZ"));
                let a = Vector3::new(g("AX"), g("AY"), g("AZ"));
                assert!((a.norm() - 1.0).abs() < 1e-8);
                assert_eq!(g("CT"), 3.0);
                let m = pos.cross(&a) - a * g("KM");
                px4.fixed_view_mut::<3, 1>(0, i).copy_from(&m);
                px4.fixed_view_mut::<3, 1>(3, i).copy_from(&a);
            }
            // Ours: [f; τ] = B f in the z-up body frame; FRD flips y and z of both parts.
            let b = allocation_matrix(&s);
            let flip = |x: f64, row: usize| if row % 3 == 0 { x } else { -x };
            for i in 0..6 {
                for r in 0..3 {
                    let force = flip(b[(r, i)], r);
                    let torque = flip(b[(3 + r, i)], r);
                    assert!(
                        (px4[(3 + r, i)] - force).abs() < 1e-8,
                        "force {r} rotor {i}"
                    );
                    assert!((px4[(r, i)] - torque).abs() < 1e-8, "torque {r} rotor {i}");
                }
            }
        }
    }

    #[test]
    fn untilted_rotor_points_up_and_spin_sets_the_sign_of_km() {
        let v = Vehicle::table_3_2();
        let s = Structure::sctr(&v, 0.0, 0.0).unwrap();
        let p = parse(&px4_text(&s, Px4Format::Params, 1, 1, "t"));
        // Rotor 0 sits on +x (forward), thrust up = −z in FRD, ς = +1 → clockwise → KM < 0.
        assert_eq!(p["CA_ROTOR0_PX"].0, 0.11);
        assert_eq!(p["CA_ROTOR0_AZ"].0, -1.0);
        assert_eq!(p["CA_ROTOR0_KM"].0, -0.016);
        assert_eq!(p["CA_ROTOR1_KM"].0, 0.016);
        // Rotor 1 at θ = 60°: y left in fahex is y right negative in FRD.
        assert!(p["CA_ROTOR1_PY"].0 < 0.0);
    }

    #[test]
    fn script_format_lists_the_same_parameters() {
        let v = Vehicle::table_3_2();
        let s = Structure::pctr(&v, 0.18, 0.056).unwrap();
        let script = px4_text(&s, Px4Format::Script, 1, 1, "t");
        let lines: Vec<&str> = script.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(lines.len(), 2 + 6 * 8);
        assert!(lines.iter().all(|l| l.starts_with("param set-default CA_")));
        assert!(lines.contains(&"param set-default CA_ROTOR_COUNT 6"));
    }
}
