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
//! Unless `--geometry-only` is given, the parameters a PX4 needs to fly under the fahex
//! companion follow the geometry (docs/px4.md): the pseudo-inverse allocation (CA_METHOD = 0,
//! as PX4's omnicopter airframes), no roll/pitch failure detection (FD_FAIL_R/P = 0: the
//! vehicle tilts on purpose), external vision as the only position, height and yaw source
//! (EKF2_EV_CTRL = 11, EKF2_HGT_REF = 3, EKF2_EV_DELAY), the offboard-loss timeout
//! (COM_OF_LOSS_T) and the onboard MAVLink instance on a serial port (MAV_n_CONFIG,
//! MAV_n_MODE = Onboard, SER_*_BAUD).
//!
//! Three formats: `params` (QGroundControl's tab-separated parameter file, one
//! `VEHICLE COMPONENT NAME VALUE TYPE` line per parameter, type 6 = INT32, 9 = REAL32),
//! `script` (`param set-default NAME VALUE` lines) and `airframe` (a complete PX4 airframe
//! file for `ROMFS/px4fmu_common/init.d/airframes/`, the lines of `script` after PX4's
//! multicopter defaults).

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
    /// A PX4 airframe file (header, multicopter defaults, then the parameters).
    Airframe,
}

/// A PX4 serial port for the companion's MAVLink link, as MAV_n_CONFIG names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Px4Serial {
    Telem1,
    Telem2,
    Telem3,
}

impl Px4Serial {
    /// The MAV_n_CONFIG value and the baud-rate parameter of the port.
    fn config(self) -> (i32, &'static str) {
        match self {
            Px4Serial::Telem1 => (101, "SER_TEL1_BAUD"),
            Px4Serial::Telem2 => (102, "SER_TEL2_BAUD"),
            Px4Serial::Telem3 => (103, "SER_TEL3_BAUD"),
        }
    }
}

/// What PX4 needs to fly under the fahex companion, besides the geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Deployment {
    /// Mocap-to-PX4 delay for EKF2_EV_DELAY, ms (capture to arrival: the mocap latency plus
    /// the companion's forwarding).
    pub ev_delay_ms: f64,
    /// Time without setpoints before PX4 leaves OFFBOARD (COM_OF_LOSS_T), s.
    pub offboard_loss_s: f64,
    /// The MAVLink instance of the companion link (MAV_0_*, MAV_1_* or MAV_2_*).
    pub mav_instance: u8,
    /// Its serial port and baud rate.
    pub serial: Px4Serial,
    pub baud: i32,
    /// PX4's attitude gains MC_ROLL_P, MC_PITCH_P, MC_YAW_P, 1/s: the firmware's
    /// `px4.attitude_gain_per_s`, which it inverts to turn its body rates into attitudes.
    pub attitude_gain_per_s: [f64; 3],
}

impl Default for Px4Deployment {
    fn default() -> Self {
        Self {
            ev_delay_ms: 10.0,
            offboard_loss_s: 0.5,
            mav_instance: 1,
            serial: Px4Serial::Telem2,
            baud: 921_600,
            attitude_gain_per_s: ATTITUDE_GAIN_PER_S,
        }
    }
}

/// The attitude gains fahex sets in PX4 (and its firmware assumes by default), 1/s: with the
/// default vehicle's rate loop at PX4's default rate gains (about 47 rad/s of roll bandwidth
/// for its 2.5e-3 kg·m²), an attitude loop of 12 /s lets PX4 follow the NMPC's body rates; at
/// PX4's defaults (6.5, 6.5, 2.8) the steps of the seed experiment settle up to twice as slowly.
pub const ATTITUDE_GAIN_PER_S: [f64; 3] = [12.0, 12.0, 4.0];

impl Px4Deployment {
    /// The parameters, in a fixed order.
    pub fn parameters(&self) -> Vec<(String, ParamValue)> {
        let (config, baud_param) = self.serial.config();
        let n = self.mav_instance;
        vec![
            ("CA_METHOD".into(), ParamValue::Int(0)),
            ("FD_FAIL_R".into(), ParamValue::Int(0)),
            ("FD_FAIL_P".into(), ParamValue::Int(0)),
            // Bits: horizontal position, vertical position, yaw (no vision velocity).
            ("EKF2_EV_CTRL".into(), ParamValue::Int(11)),
            ("EKF2_HGT_REF".into(), ParamValue::Int(3)),
            ("EKF2_EV_DELAY".into(), ParamValue::Real(self.ev_delay_ms)),
            (
                "COM_OF_LOSS_T".into(),
                ParamValue::Real(self.offboard_loss_s),
            ),
            (
                "MC_ROLL_P".into(),
                ParamValue::Real(self.attitude_gain_per_s[0]),
            ),
            (
                "MC_PITCH_P".into(),
                ParamValue::Real(self.attitude_gain_per_s[1]),
            ),
            (
                "MC_YAW_P".into(),
                ParamValue::Real(self.attitude_gain_per_s[2]),
            ),
            (format!("MAV_{n}_CONFIG"), ParamValue::Int(config)),
            // 2 = Onboard: the attitude, IMU and heartbeat streams the companion reads.
            (format!("MAV_{n}_MODE"), ParamValue::Int(2)),
            (baud_param.into(), ParamValue::Int(self.baud)),
        ]
    }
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
    /// Only the control allocator's geometry, not the parameters for flight under the
    /// companion (allocation method, failure detector, EKF2 vision fusion, offboard link).
    #[arg(long)]
    pub geometry_only: bool,
    /// EKF2_EV_DELAY: mocap capture to its arrival at PX4, ms.
    #[arg(long, value_name = "MS", default_value_t = 10.0)]
    pub ev_delay_ms: f64,
    /// COM_OF_LOSS_T: time without setpoints before PX4 leaves OFFBOARD, s.
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    pub offboard_loss_s: f64,
    /// The MAVLink instance of the companion link (MAV_N_CONFIG, MAV_N_MODE).
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u8).range(0..=2))]
    pub mav_instance: u8,
    /// The serial port of the companion link.
    #[arg(long, value_enum, default_value = "telem2")]
    pub serial: Px4Serial,
    /// Its baud rate.
    #[arg(long, default_value_t = 921_600)]
    pub baud: i32,
    /// MC_ROLL_P, MC_PITCH_P, MC_YAW_P (1/s), as the firmware's `px4.attitude_gain_per_s`.
    #[arg(long, value_name = "ROLL,PITCH,YAW", value_delimiter = ',', num_args = 3,
          default_values_t = ATTITUDE_GAIN_PER_S)]
    pub attitude_gain: Vec<f64>,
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

/// The first lines of a PX4 airframe file: its metadata and the multicopter defaults.
const AIRFRAME_HEADER: &str = "#!/bin/sh
#
# @name fahex fully actuated hexarotor
#
# @type Hexarotor
# @class Copter
#
# @maintainer fahex
#

. ${R}etc/init.d/rc.mc_defaults

";

/// The parameters (the geometry, then `deployment`'s) as text in `format`.
pub fn px4_text(
    s: &Structure,
    deployment: Option<&Px4Deployment>,
    format: Px4Format,
    sysid: u8,
    compid: u8,
    origin: &str,
) -> String {
    let mut params = px4_parameters(s);
    if let Some(d) = deployment {
        params.extend(d.parameters());
    }
    let mut t = String::new();
    let scale = fahex_firmware::mav::codec::px4_thrust_scale_n(s).map_or_else(
        || "unknown".to_string(),
        |x| {
            format!(
                "{:.3} / {:.3} / {:.3} N on body x / y / z",
                x[0], x[1], x[2]
            )
        },
    );
    let scale_line = format!(
        "# PX4's allocation with these rotors: thrust_body 1 = {scale} (the firmware's PX4 protocol)\n"
    );
    match format {
        Px4Format::Params => {
            t += &format!("# Onboard parameters for Vehicle {sysid}\n");
            t += "#\n";
            t += &format!("# fahex hexarotor geometry from {origin} (control allocator, FRD)\n");
            t += &scale_line;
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
        Px4Format::Script | Px4Format::Airframe => {
            if format == Px4Format::Airframe {
                t += AIRFRAME_HEADER;
            }
            t += &format!("# fahex hexarotor geometry from {origin} (control allocator, FRD)\n");
            t += &scale_line;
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
            if !(a.ev_delay_ms.is_finite() && (0.0..=300.0).contains(&a.ev_delay_ms)) {
                return Err(CliError::Invalid(format!(
                    "--ev-delay-ms {} is outside [0, 300] (EKF2_EV_DELAY's range)",
                    a.ev_delay_ms
                )));
            }
            if !(a.offboard_loss_s.is_finite() && (0.0..=60.0).contains(&a.offboard_loss_s)) {
                return Err(CliError::Invalid(format!(
                    "--offboard-loss-s {} is outside [0, 60] (COM_OF_LOSS_T's range)",
                    a.offboard_loss_s
                )));
            }
            let gain = match a.attitude_gain[..] {
                [r, p, y] if [r, p, y].iter().all(|k| k.is_finite() && *k > 0.0) => [r, p, y],
                _ => {
                    return Err(CliError::Invalid(format!(
                        "--attitude-gain {:?}: three positive gains (roll, pitch, yaw) expected",
                        a.attitude_gain
                    )))
                }
            };
            let deployment = Px4Deployment {
                ev_delay_ms: a.ev_delay_ms,
                offboard_loss_s: a.offboard_loss_s,
                mav_instance: a.mav_instance,
                serial: a.serial,
                baud: a.baud,
                attitude_gain_per_s: gain,
            };
            let d = (!a.geometry_only).then_some(&deployment);
            let text = px4_text(&s, d, a.format, a.sysid, a.compid, &a.structure);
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
            let text = px4_text(&s, None, Px4Format::Params, 1, 1, "test");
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
        let p = parse(&px4_text(&s, None, Px4Format::Params, 1, 1, "t"));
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
        let script = px4_text(&s, None, Px4Format::Script, 1, 1, "t");
        let lines: Vec<&str> = script.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(lines.len(), 2 + 6 * 8);
        assert!(lines.iter().all(|l| l.starts_with("param set-default CA_")));
        assert!(lines.contains(&"param set-default CA_ROTOR_COUNT 6"));
    }

    /// The flight parameters follow the geometry, with PX4's types, in the `params` file and
    /// in the airframe, which loads the multicopter defaults first.
    #[test]
    fn deployment_parameters_follow_the_geometry() {
        let v = Vehicle::table_3_2();
        let s = Structure::sctr(&v, 0.2, -0.45).unwrap();
        let d = Px4Deployment {
            ev_delay_ms: 12.5,
            mav_instance: 2,
            serial: Px4Serial::Telem1,
            ..Px4Deployment::default()
        };
        let p = parse(&px4_text(&s, Some(&d), Px4Format::Params, 1, 1, "t"));
        assert_eq!(p.len(), 2 + 6 * 8 + 13);
        for (name, want) in [
            ("CA_METHOD", (0.0, 6)),
            ("FD_FAIL_R", (0.0, 6)),
            ("FD_FAIL_P", (0.0, 6)),
            ("EKF2_EV_CTRL", (11.0, 6)),
            ("EKF2_HGT_REF", (3.0, 6)),
            ("EKF2_EV_DELAY", (12.5, 9)),
            ("MC_ROLL_P", (12.0, 9)),
            ("MC_YAW_P", (4.0, 9)),
            ("COM_OF_LOSS_T", (0.5, 9)),
            ("MAV_2_CONFIG", (101.0, 6)),
            ("MAV_2_MODE", (2.0, 6)),
            ("SER_TEL1_BAUD", (921600.0, 6)),
        ] {
            assert_eq!(p[name], want, "{name}");
        }
        let airframe = px4_text(&s, Some(&d), Px4Format::Airframe, 1, 1, "t");
        let lines: Vec<&str> = airframe.lines().collect();
        assert_eq!(lines[0], "#!/bin/sh");
        assert!(lines.contains(&"# @type Hexarotor"));
        let defaults = lines
            .iter()
            .position(|l| *l == ". ${R}etc/init.d/rc.mc_defaults")
            .unwrap();
        let first = lines
            .iter()
            .position(|l| l.starts_with("param set-default"))
            .unwrap();
        assert!(defaults < first);
        let sets: Vec<&str> = lines[first..]
            .iter()
            .copied()
            .filter(|l| !l.starts_with('#'))
            .collect();
        assert_eq!(sets.len(), p.len());
        assert!(sets.contains(&"param set-default EKF2_EV_DELAY 12.5"));
        // The thrust scale the firmware sends with, for the structure.
        let scale = fahex_firmware::mav::codec::px4_thrust_scale_n(&s).unwrap();
        assert!(
            airframe.contains(&format!(
                "thrust_body 1 = {:.3} / {:.3} / {:.3} N on body x / y / z",
                scale[0], scale[1], scale[2]
            )),
            "{airframe}"
        );
    }
}
