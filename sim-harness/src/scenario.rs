//! Scenario files: the vehicle, its initial state, the operator's reference-pose schedule,
//! disturbances, faults and run settings, read from TOML. Every key has a default (a
//! `[vehicle]` table, when given, is a whole vehicle file); the defaults are the seed's NMPC
//! experiment (Section 5.2): hover at (0, 0, 0.8), the y reference
//! stepped to −1 m at 15 s and to +1 m at 25 s. The `[vehicle]` and `[structure]` tables are
//! the core's vehicle and structure files ([`fahex_core::config`]). Errors are one line naming
//! the file and the key.

use std::path::Path;

use fahex_core::config::{parse_structure, parse_vehicle, InputError, StructureFile, VehicleFile};
use fahex_core::model::Vehicle;
use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::airframe::{class_file, in_table, vehicle_file, Airframe, EXPERIMENTAL_GAMMA};
use crate::lowlevel::LowLevelConfig;
use crate::mocap::MocapConfig;
use crate::operator::OperatorConfig;
use crate::plant::PlantConfig;
use crate::rng::Rng;

/// Scenario keys renamed since the first release (consistent unit suffixes).
pub const RENAMED_KEYS: &[fahex_core::config::RenamedKey] = &[
    ("lowlevel.accel_noise_mps2", "lowlevel.accel_noise_m_s2"),
    ("initial.velocity_mps", "initial.velocity_m_s"),
];

/// Initial state of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitialState {
    /// Position (world z-up), m. At z = 0 with the floor on, the vehicle starts landed.
    pub position_m: [f64; 3],
    /// Attitude as `[roll, pitch, yaw]` (`R = R_z R_y R_x`), rad.
    pub rpy_rad: [f64; 3],
    /// World-frame velocity, m/s.
    pub velocity_m_s: [f64; 3],
    /// Body angular velocity, rad/s.
    pub rate_rad_s: [f64; 3],
}

impl Default for InitialState {
    fn default() -> Self {
        Self {
            position_m: [0.0; 3],
            rpy_rad: [0.0; 3],
            velocity_m_s: [0.0; 3],
            rate_rad_s: [0.0; 3],
        }
    }
}

/// A gust: a force (world frame) rising and falling as `peak · (1 − cos(2π(t − start)/duration))/2`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gust {
    pub start_s: f64,
    pub duration_s: f64,
    pub peak_n: [f64; 3],
}

/// Wind as a force on the vehicle, world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Wind {
    /// Constant force, N.
    pub constant_n: [f64; 3],
    /// Discrete gusts.
    pub gusts: Vec<Gust>,
    /// Standard deviation of a random (first-order Gauss-Markov) force per axis, N.
    pub turbulence_n: f64,
    /// Correlation time of that random force, s.
    pub turbulence_time_s: f64,
}

/// A body-frame wrench applied during `[start_s, end_s)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WrenchPulse {
    pub start_s: f64,
    pub end_s: f64,
    /// `[fx, fy, fz, τx, τy, τz]` in the body frame, N and N·m.
    pub wrench: [f64; 6],
}

/// A rotor losing thrust at a given time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorFailure {
    /// Rotor number, 1 to 6.
    pub rotor: usize,
    pub at_s: f64,
    /// Remaining fraction of thrust (0 = dead).
    #[serde(default)]
    pub efficiency: f64,
    /// The rotor runs away to full thrust instead, whatever it is commanded (`efficiency` is
    /// then ignored).
    #[serde(default)]
    pub stuck_full: bool,
    /// An intermittent rotor: from `at_s` on it gives `efficiency` for the first `off_s` of
    /// every `period_s` and full thrust the rest (0: the loss is permanent), s.
    #[serde(default)]
    pub period_s: f64,
    #[serde(default)]
    pub off_s: f64,
}

/// A payload picked up and (optionally) released in flight: a point mass rigidly attached to
/// the body.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Payload {
    /// When it is attached, s.
    pub attach_s: f64,
    /// When it is released, s (never when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detach_s: Option<f64>,
    /// Its mass, kg.
    pub mass_kg: f64,
    /// Where it sits, body frame from the rotors' reference point, m.
    #[serde(default)]
    pub offset_m: [f64; 3],
}

/// What a link fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Random bytes and truncated MAVLink frames on the low-level (serial) link, between whole
    /// frames, as a noisy or glitching line would deliver them.
    SerialGarbage,
}

/// Which way a link fault acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultDirection {
    /// Written into the link toward the companion (its parser sees it).
    ToCompanion,
    /// Fed to the harness's own parser as if received from the companion.
    FromCompanion,
    /// Both.
    #[default]
    Both,
}

/// A fault injected on a link during `[start_s, end_s)` (`[[faults]]` tables).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    pub kind: FaultKind,
    pub start_s: f64,
    pub end_s: f64,
    /// Bursts per second in each direction.
    pub rate_hz: f64,
    #[serde(default)]
    pub direction: FaultDirection,
}

/// A complete scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Simulated time, s.
    pub duration_s: f64,
    /// Pace the simulation with the wall clock (false: as fast as possible).
    pub real_time: bool,
    /// Seed of every random source.
    pub seed: u64,
    /// Rate of the state log, Hz.
    pub log_hz: f64,
    /// Vehicle constants, the core's vehicle-file schema (default: Table 3.2).
    pub vehicle: VehicleFile,
    /// Rotor layout, the core's structure-file schema (default: the experimental vehicle,
    /// SCTR β = 0, γ = 0.4234 rad).
    pub structure: StructureFile,
    pub initial: InitialState,
    pub plant: PlantConfig,
    pub lowlevel: LowLevelConfig,
    pub mocap: MocapConfig,
    pub operator: OperatorConfig,
    pub wind: Wind,
    pub wrenches: Vec<WrenchPulse>,
    pub rotor_failures: Vec<RotorFailure>,
    /// Payloads attached and released in flight (at most one at a time).
    pub payloads: Vec<Payload>,
    /// Link faults (the I/O shell injects them; in-process runs ignore them).
    pub faults: Vec<Fault>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            duration_s: 40.0,
            real_time: true,
            seed: 1,
            log_hz: 100.0,
            vehicle: vehicle_file(&Vehicle::table_3_2()),
            structure: class_file("sctr", 0.0, EXPERIMENTAL_GAMMA),
            initial: InitialState::default(),
            plant: PlantConfig::default(),
            lowlevel: LowLevelConfig::default(),
            mocap: MocapConfig::default(),
            operator: OperatorConfig::default(),
            wind: Wind::default(),
            wrenches: Vec::new(),
            rotor_failures: Vec::new(),
            payloads: Vec::new(),
            faults: Vec::new(),
        }
    }
}

impl Scenario {
    /// Parses TOML text; `origin` names the source in error messages, which are one line and
    /// name the key where one can be named.
    ///
    /// A relative `operator.trajectory_file` is taken from the working directory here; see
    /// [`Scenario::load`].
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, InputError> {
        let s = Self::parse(text, origin)?;
        s.validate(origin)?;
        Ok(s)
    }

    fn parse(text: &str, origin: &str) -> Result<Self, InputError> {
        if let Some((old, new)) = fahex_core::config::renamed_key(text, RENAMED_KEYS) {
            return Err(InputError::field(
                origin,
                old,
                format!("renamed: write `{new}`"),
            ));
        }
        fahex_core::config::from_toml(text, origin)
            .map_err(|e| table_error(text, origin).unwrap_or(e))
    }

    /// Reads a scenario file. A relative `operator.trajectory_file` is relative to the
    /// scenario file's folder (the loaded scenario holds it joined to that folder).
    pub fn load(path: &Path) -> Result<Self, InputError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| InputError::whole(&origin, format!("cannot read: {e}")))?;
        let mut s = Self::parse(&text, &origin)?;
        if let Some(dir) = path.parent() {
            s.operator.resolve_paths(dir);
        }
        s.validate(&origin)?;
        Ok(s)
    }

    /// The airframe of the `[vehicle]` and `[structure]` tables.
    pub fn airframe(&self, origin: &str) -> Result<Airframe, InputError> {
        Airframe::from_files(&self.vehicle, &self.structure, origin)
    }

    /// Checks the values a TOML schema cannot; errors name `origin` and the key.
    pub fn validate(&self, origin: &str) -> Result<(), InputError> {
        let bad = |field: String, reason: &str| Err(InputError::field(origin, field, reason));
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return bad("duration_s".into(), "must be positive");
        }
        let dt = self.plant.dt_s;
        if !(dt.is_finite() && dt > 0.0 && dt <= 2e-3) {
            return bad(
                "plant.dt_s".into(),
                "must be in (0, 0.002] (at least 500 Hz; 1 kHz or faster recommended)",
            );
        }
        if ((dt * 1e6) - (dt * 1e6).round()).abs() > 1e-6 {
            return bad(
                "plant.dt_s".into(),
                "must be a whole number of microseconds",
            );
        }
        if !(self.plant.motor_tau_s.is_finite() && self.plant.motor_tau_s >= 0.0) {
            return bad("plant.motor_tau_s".into(), "must be >= 0");
        }
        let ll = &self.lowlevel;
        for (key, hz) in [
            ("lowlevel.control_hz", ll.control_hz),
            ("lowlevel.telemetry_hz", ll.telemetry_hz),
            ("mocap.rate_hz", self.mocap.rate_hz),
        ] {
            if !(hz.is_finite() && hz > 0.0) {
                return bad(key.into(), "must be positive");
            }
        }
        if !(ll.gyro_cutoff_hz.is_finite()
            && ll.gyro_cutoff_hz >= 0.0
            && ll.gyro_cutoff_hz < 0.5 * ll.control_hz)
        {
            return bad(
                "lowlevel.gyro_cutoff_hz".into(),
                "must be 0 (no filter) or positive and below half of lowlevel.control_hz",
            );
        }
        if !(ll.esc_telemetry_hz.is_finite() && ll.esc_telemetry_hz >= 0.0) {
            return bad(
                "lowlevel.esc_telemetry_hz".into(),
                "must be 0 (none) or positive",
            );
        }
        if !(ll.companion_timeout_s.is_finite() && ll.companion_timeout_s > 0.0) {
            return bad("lowlevel.companion_timeout_s".into(), "must be positive");
        }
        for (i, f) in self.rotor_failures.iter().enumerate() {
            if !(1..=6).contains(&f.rotor) {
                return bad(format!("rotor_failures[{i}].rotor"), "must be 1 to 6");
            }
            if !(f.period_s.is_finite() && f.period_s >= 0.0) {
                return bad(
                    format!("rotor_failures[{i}].period_s"),
                    "must be 0 or positive",
                );
            }
            if f.period_s > 0.0 && !(f.off_s > 0.0 && f.off_s < f.period_s) {
                return bad(
                    format!("rotor_failures[{i}].off_s"),
                    "must be inside (0, period_s) for an intermittent rotor",
                );
            }
            if f.period_s > 0.0 && f.stuck_full {
                return bad(
                    format!("rotor_failures[{i}].stuck_full"),
                    "an intermittent rotor loses thrust; it cannot be stuck at full",
                );
            }
        }
        let pl = &self.plant;
        for (key, v) in [
            ("plant.com_offset_m", &pl.com_offset_m[..]),
            ("plant.inertia_error", &pl.inertia_error[..]),
            ("plant.drag_error", &pl.drag_error[..]),
        ] {
            if !v.iter().all(|x| x.is_finite()) {
                return bad(key.into(), "must be finite");
            }
        }
        if pl.com_offset_m.iter().any(|x| x.abs() > 0.5) {
            return bad("plant.com_offset_m".into(), "must be within ±0.5 m");
        }
        if pl.inertia_error.iter().any(|e| *e <= -1.0 || *e > 10.0) {
            return bad("plant.inertia_error".into(), "must be in (-1, 10]");
        }
        if pl.drag_error.iter().any(|e| e.abs() > 2.0) {
            return bad("plant.drag_error".into(), "must be within ±2");
        }
        let mut last_end = f64::NEG_INFINITY;
        for (i, p) in self.payloads.iter().enumerate() {
            if !(p.mass_kg.is_finite() && p.mass_kg > 0.0 && p.mass_kg <= 100.0) {
                return bad(format!("payloads[{i}].mass_kg"), "must be in (0, 100] kg");
            }
            if !(p.attach_s.is_finite() && p.attach_s >= last_end) {
                return bad(
                    format!("payloads[{i}].attach_s"),
                    "must be finite and not before the previous payload's release",
                );
            }
            let end = p.detach_s.unwrap_or(f64::INFINITY);
            if end.is_nan() || end <= p.attach_s {
                return bad(format!("payloads[{i}].detach_s"), "must be after attach_s");
            }
            if !p.offset_m.iter().all(|x| x.is_finite() && x.abs() <= 0.5) {
                return bad(
                    format!("payloads[{i}].offset_m"),
                    "must be finite, within ±0.5 m",
                );
            }
            last_end = end;
        }
        for (i, f) in self.faults.iter().enumerate() {
            if !(f.start_s.is_finite() && f.end_s.is_finite() && f.start_s < f.end_s) {
                return bad(
                    format!("faults[{i}].end_s"),
                    "must be finite and after start_s",
                );
            }
            if !(f.rate_hz.is_finite() && f.rate_hz > 0.0 && f.rate_hz <= 1000.0) {
                return bad(format!("faults[{i}].rate_hz"), "must be in (0, 1000]");
            }
        }
        for (i, r) in self.operator.reference.iter().enumerate() {
            if !r
                .position_m
                .iter()
                .chain(r.rpy_rad.iter())
                .all(|x| x.is_finite())
            {
                return bad(format!("operator.reference[{i}]"), "must be finite");
            }
        }
        self.operator.build_trajectory(origin)?;
        self.airframe(origin).map(|_| ())
    }

    /// The built-in default as TOML (a starting point for custom scenarios).
    pub fn default_toml() -> String {
        toml::to_string_pretty(&Scenario::default()).unwrap_or_default()
    }
}

/// The core's verdict on the `[vehicle]` and `[structure]` tables of `src`, which names the
/// key (`vehicle.arm_m`, `structure.rotors[1].spin`); `None` when they are fine or absent.
fn table_error(src: &str, origin: &str) -> Option<InputError> {
    let table: toml::Table = src.parse().ok()?;
    let text = |key: &str| Some(toml::to_string(table.get(key)?.as_table()?).ok());
    let vehicle = match text("vehicle") {
        Some(Some(t)) => match parse_vehicle(&t, origin) {
            Ok(v) => v,
            Err(e) => return Some(in_table(e, "vehicle")),
        },
        _ => Vehicle::table_3_2(),
    };
    match text("structure") {
        Some(Some(t)) => parse_structure(&t, &vehicle, origin)
            .err()
            .map(|e| in_table(e, "structure")),
        _ => None,
    }
}

/// Wind, wrench pulses and their random state, evaluated along the simulation.
#[derive(Debug, Clone)]
pub struct Disturbances {
    wind: Wind,
    wrenches: Vec<WrenchPulse>,
    rng: Rng,
    turbulence: Vector3<f64>,
}

impl Disturbances {
    pub fn new(s: &Scenario) -> Self {
        Self {
            wind: s.wind.clone(),
            wrenches: s.wrenches.clone(),
            rng: Rng::new(s.seed.wrapping_add(0xD15)),
            turbulence: Vector3::zeros(),
        }
    }

    /// Advances the random part by `dt` and returns the world force and body wrench at `t`.
    pub fn at(&mut self, t: f64, dt: f64) -> (Vector3<f64>, Vector6<f64>) {
        let w = &self.wind;
        let mut force = Vector3::from(w.constant_n);
        for g in &w.gusts {
            if g.duration_s > 0.0 && t >= g.start_s && t < g.start_s + g.duration_s {
                let phase = 2.0 * core::f64::consts::PI * (t - g.start_s) / g.duration_s;
                force += Vector3::from(g.peak_n) * (0.5 * (1.0 - phase.cos()));
            }
        }
        if w.turbulence_n > 0.0 && w.turbulence_time_s > 0.0 {
            // Exact discretisation of dx = -x/T dt + σ√(2/T) dW.
            let a = (-dt / w.turbulence_time_s).exp();
            let b = w.turbulence_n * (1.0 - a * a).sqrt();
            let n = Vector3::new(self.rng.normal(), self.rng.normal(), self.rng.normal());
            self.turbulence = self.turbulence * a + n * b;
            force += self.turbulence;
        }
        let mut wrench = Vector6::zeros();
        for p in &self.wrenches {
            if t >= p.start_s && t < p.end_s {
                wrench += Vector6::from(p.wrench);
            }
        }
        (force, wrench)
    }
}

#[cfg(test)]
mod tests {
    /// Every scenario shipped in `scenarios/` loads and validates, and builds a simulation
    /// (the trajectory files beside them, `*-trajectory.toml`, are not scenarios).
    #[test]
    fn the_shipped_scenarios_load() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.ends_with(".toml") && !name.ends_with("-trajectory.toml") {
                let sc = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
                crate::sim::Sim::new(sc).unwrap();
                n += 1;
            }
        }
        assert!(n >= 3, "{n} scenarios");
    }

    use super::*;

    /// Keys renamed for consistent unit suffixes are refused with the new name, and every
    /// new name is a key the scenario schema knows.
    #[test]
    fn renamed_keys_are_refused_naming_the_new_key() {
        for (old, new) in RENAMED_KEYS {
            let (table, key) = old.split_once('.').unwrap();
            let e = Scenario::from_toml(&format!("[{table}]\n{key} = [0.0, 0.0, 0.0]\n"), "x")
                .unwrap_err()
                .to_string();
            assert!(e.contains(old) && e.contains(new), "{e}");
            let (table, key) = new.split_once('.').unwrap();
            let value = if key.contains("velocity") {
                "[0.1, 0.0, 0.0]"
            } else {
                "0.01"
            };
            Scenario::from_toml(&format!("[{table}]\n{key} = {value}\n"), "x")
                .unwrap_or_else(|e| panic!("{new}: {e}"));
        }
    }

    #[test]
    fn default_reproduces_the_seed_experiment() {
        let s = Scenario::default();
        let r = &s.operator.reference;
        assert_eq!(r.len(), 3);
        assert_eq!((r[0].at_s, r[0].position_m), (0.0, [0.0, 0.0, 0.8]));
        assert_eq!((r[1].at_s, r[1].position_m), (15.0, [0.0, -1.0, 0.8]));
        assert_eq!((r[2].at_s, r[2].position_m), (25.0, [0.0, 1.0, 0.8]));
        s.validate("x").unwrap();
    }

    #[test]
    fn default_toml_round_trips_and_partial_files_fill_defaults() {
        let text = Scenario::default_toml();
        assert_eq!(
            Scenario::from_toml(&text, "x").unwrap(),
            Scenario::default()
        );
        let s = Scenario::from_toml(
            "duration_s = 5.0\n[mocap]\nlatency_s = 0.05\n[structure]\nclass = \"pctr\"\nbeta = 0.314\ngamma = 0.0\n",
            "x",
        )
        .unwrap();
        assert_eq!(s.duration_s, 5.0);
        assert_eq!(s.mocap.latency_s, 0.05);
        assert_eq!(s.mocap.rate_hz, 100.0);
    }

    /// The first error of `text`, as (field, message).
    fn error(text: &str) -> (Option<String>, String) {
        let e = Scenario::from_toml(text, "sc.toml").unwrap_err();
        let msg = e.to_string();
        assert!(!msg.contains('\n'), "{msg}");
        assert!(msg.starts_with("sc.toml: "), "{msg}");
        (e.field, msg)
    }

    #[test]
    fn errors_are_one_line_and_name_the_key() {
        const VEHICLE: &str =
            "[vehicle]\nmass_kg = 0.63\ninertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]\n\
                               arm_m = 0.11\nkappa_m = 0.016\nf_max_n = 3.0\n";
        // The vehicle and structure tables are the core's file schema, checked by the core.
        let cases = [
            (
                format!("{VEHICLE}colour = 1\n"),
                "vehicle.colour",
                "unknown field",
            ),
            (
                VEHICLE.replace("arm_m = 0.11\n", ""),
                "vehicle.arm_m",
                "missing",
            ),
            (
                VEHICLE.replace("0.63", "-1"),
                "vehicle.mass_kg",
                "must be positive",
            ),
            (
                "[vehicle]\nmass_kg = 0.7\n".into(),
                "vehicle.inertia_kg_m2",
                "missing",
            ),
            (
                "[structure]\nclass = \"xctr\"\nbeta = 0.0\ngamma = 0.4\n".into(),
                "structure.class",
                "unknown class",
            ),
            (
                "[structure]\nclass = \"sctr\"\nbeta = 0.0\ngamma = 0.0\n".into(),
                "structure",
                "not fully actuated",
            ),
            (
                "[structure]\nclass = \"sctr\"\nbeta = 0.0\n".into(),
                "structure.gamma",
                "missing",
            ),
            ("duration_s = -1.0\n".into(), "duration_s", "positive"),
            ("[plant]\ndt_s = 0.01\n".into(), "plant.dt_s", "(0, 0.002]"),
            (
                "[lowlevel]\ngyro_cutoff_hz = 250.0\n".into(),
                "lowlevel.gyro_cutoff_hz",
                "below half",
            ),
            (
                "[lowlevel]\ncompanion_timeout_s = 0.0\n".into(),
                "lowlevel.companion_timeout_s",
                "positive",
            ),
            (
                "[[rotor_failures]]\nrotor = 2\nat_s = 1.0\nperiod_s = 1.0\noff_s = 1.5\n".into(),
                "rotor_failures[0].off_s",
                "(0, period_s)",
            ),
            (
                "[[rotor_failures]]\nrotor = 7\nat_s = 1.0\n".into(),
                "rotor_failures[0].rotor",
                "1 to 6",
            ),
            (
                "[[faults]]\nkind = \"serial_garbage\"\nstart_s = 2.0\nend_s = 1.0\nrate_hz = 10.0\n"
                    .into(),
                "faults[0].end_s",
                "after start_s",
            ),
            (
                "[[faults]]\nkind = \"serial_garbage\"\nstart_s = 1.0\nend_s = 2.0\nrate_hz = 0.0\n"
                    .into(),
                "faults[0].rate_hz",
                "(0, 1000]",
            ),
            (
                "[plant]\ncom_offset_m = [0.0, 0.7, 0.0]\n".into(),
                "plant.com_offset_m",
                "±0.5 m",
            ),
            (
                "[plant]\ndrag_error = [0.0, 0.0, 3.0, 0.0, 0.0, 0.0]\n".into(),
                "plant.drag_error",
                "±2",
            ),
            (
                "[plant]\ninertia_error = [-1.0, 0.0, 0.0]\n".into(),
                "plant.inertia_error",
                "(-1, 10]",
            ),
            (
                "[[payloads]]\nattach_s = 1.0\nmass_kg = 0.0\n".into(),
                "payloads[0].mass_kg",
                "(0, 100]",
            ),
            (
                "[[payloads]]\nattach_s = 2.0\ndetach_s = 1.0\nmass_kg = 0.1\n".into(),
                "payloads[0].detach_s",
                "after attach_s",
            ),
            (
                "[[payloads]]\nattach_s = 1.0\ndetach_s = 3.0\nmass_kg = 0.1\n\
                 [[payloads]]\nattach_s = 2.0\nmass_kg = 0.1\n"
                    .into(),
                "payloads[1].attach_s",
                "previous payload",
            ),
        ];
        for (text, field, reason) in cases {
            let (f, msg) = error(&text);
            assert_eq!(f.as_deref(), Some(field), "{msg}");
            assert!(msg.contains(reason), "{msg}");
        }
        // Rotor tables: the core names the rotor.
        let v = Vehicle::table_3_2();
        let s = fahex_core::model::Structure::okuma(&v).unwrap();
        let mut text = String::new();
        for (i, r) in s.rotors.iter().enumerate() {
            let (p, a) = (r.pos, r.axis());
            let spin = if i == 4 { 3 } else { r.spin };
            text += &format!(
                "[[structure.rotors]]\npos = [{}, {}, {}]\naxis = [{}, {}, {}]\nspin = {spin}\n",
                p.x, p.y, p.z, a.x, a.y, a.z
            );
        }
        let (f, msg) = error(&text);
        assert_eq!(f.as_deref(), Some("structure.rotors[4].spin"), "{msg}");
        let okuma = Scenario::from_toml(&text.replace("spin = 3", "spin = 1"), "sc.toml").unwrap();
        let af = okuma.airframe("sc.toml").unwrap();
        let d = (af.allocator.matrix() - fahex_core::alloc::allocation_matrix(&s)).norm();
        assert!(d < 1e-12, "{d}");
        // Elsewhere: the key by its path, on its line.
        let (f, msg) = error("seed = 1\ndurationn_s = 5.0\n");
        assert_eq!(f.as_deref(), Some("durationn_s"), "{msg}");
        assert!(
            msg.contains("unknown field") && msg.ends_with("(line 2)"),
            "{msg}"
        );
        let (f, msg) = error("[mocap]\nlatency_s = \"slow\"\n");
        assert_eq!(f.as_deref(), Some("mocap.latency_s"), "{msg}");
        assert!(msg.ends_with("(line 2)"), "{msg}");
        let (f, msg) = error("[[rotor_failures]]\nrotor = 1\nat_s = 1.0\n[[rotor_failures]]\nrotor = \"two\"\nat_s = 2.0\n");
        assert_eq!(f.as_deref(), Some("rotor_failures[1].rotor"), "{msg}");
        // A syntax error: the line and column.
        let (_, msg) = error("duration_s 5\n");
        assert!(msg.starts_with("sc.toml: line 1, column"), "{msg}");
    }

    #[test]
    fn link_faults_parse_with_their_direction_and_round_trip() {
        let s = Scenario::from_toml(
            "[[faults]]\nkind = \"serial_garbage\"\nstart_s = 3.0\nend_s = 7.0\nrate_hz = 50.0\n\
             [[faults]]\nkind = \"serial_garbage\"\nstart_s = 1.0\nend_s = 2.0\nrate_hz = 5.0\n\
             direction = \"to_companion\"\n",
            "x",
        )
        .unwrap();
        assert_eq!(
            s.faults,
            vec![
                Fault {
                    kind: FaultKind::SerialGarbage,
                    start_s: 3.0,
                    end_s: 7.0,
                    rate_hz: 50.0,
                    direction: FaultDirection::Both,
                },
                Fault {
                    kind: FaultKind::SerialGarbage,
                    start_s: 1.0,
                    end_s: 2.0,
                    rate_hz: 5.0,
                    direction: FaultDirection::ToCompanion,
                },
            ]
        );
        let text = toml::to_string_pretty(&s).unwrap();
        assert_eq!(Scenario::from_toml(&text, "x").unwrap(), s);
        let e = Scenario::from_toml(
            "[[faults]]\nkind = \"cosmic_rays\"\nstart_s = 1.0\nend_s = 2.0\nrate_hz = 5.0\n",
            "x",
        )
        .unwrap_err();
        assert!(e.to_string().contains("unknown variant"), "{e}");
    }

    #[test]
    fn gusts_and_pulses_follow_their_schedules() {
        let s = Scenario {
            wind: Wind {
                constant_n: [0.1, 0.0, 0.0],
                gusts: vec![Gust {
                    start_s: 1.0,
                    duration_s: 2.0,
                    peak_n: [0.0, 1.0, 0.0],
                }],
                ..Wind::default()
            },
            wrenches: vec![WrenchPulse {
                start_s: 0.5,
                end_s: 0.6,
                wrench: [0.0, 0.0, 0.0, 0.0, 0.0, 0.01],
            }],
            ..Scenario::default()
        };
        let mut d = Disturbances::new(&s);
        let (f, w) = d.at(2.0, 1e-3);
        assert!((f - Vector3::new(0.1, 1.0, 0.0)).norm() < 1e-12);
        assert_eq!(w, Vector6::zeros());
        let (f, w) = d.at(0.55, 1e-3);
        assert!((f - Vector3::new(0.1, 0.0, 0.0)).norm() < 1e-12);
        assert_eq!(w[5], 0.01);
    }
}

#[cfg(test)]
mod shipped {
    use super::*;

    /// The figure-eight trajectory file is its header's formula, waypoint by waypoint, and the
    /// scenario finds it beside itself.
    #[test]
    fn the_figure8_trajectory_is_its_formula() {
        use std::f64::consts::PI;
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
        let wps =
            fahex_core::config::load_trajectory(&dir.join("figure8-trajectory.toml")).unwrap();
        assert_eq!(wps.len(), 241);
        // The phase: its rate a quintic smoothstep from 0 to 1 over the first 2 s and back
        // over the last 2 s of the 24 s.
        let ramp = |x: f64| 2.0 * (x.powi(6) - 3.0 * x.powi(5) + 2.5 * x.powi(4));
        let phase = |tau: f64| {
            if tau <= 2.0 {
                ramp(tau / 2.0)
            } else if tau >= 22.0 {
                22.0 - ramp((24.0 - tau) / 2.0)
            } else {
                tau - ramp(1.0)
            }
        };
        for (k, w) in wps.iter().enumerate() {
            let tau = k as f64 * 0.1;
            let phi = phase(tau);
            let want = [
                8.0 + tau,
                0.5 * (2.0 * PI * phi / 10.0).sin(),
                0.15 * (4.0 * PI * phi / 10.0).sin(),
                0.8,
                0.0,
                0.2 * (2.0 * PI * phi / 4.0).sin(),
                0.0,
            ];
            let got = [
                w.t_s,
                w.position_m[0],
                w.position_m[1],
                w.position_m[2],
                w.rpy_rad[0],
                w.rpy_rad[1],
                w.rpy_rad[2],
            ];
            for (g, e) in got.iter().zip(want) {
                assert!((g - e).abs() < 1e-9, "waypoint {k}: {got:?} vs {want:?}");
            }
        }
        let sc = Scenario::load(&dir.join("figure8.toml")).unwrap();
        assert_eq!(sc.duration_s, 36.0);
        assert_eq!(sc.operator.reference_hz, 20.0);
        assert!(sc.operator.trajectory_stream);
        assert_eq!(
            sc.operator.trajectory_file.as_deref(),
            Some(dir.join("figure8-trajectory.toml").as_path())
        );
        let tr = sc.operator.build_trajectory("x").unwrap().unwrap();
        assert_eq!((tr.start_s(), tr.end_s(), tr.len()), (8.0, 32.0, 241));
    }

    #[test]
    fn inline_trajectories_parse_and_bad_ones_name_the_field() {
        let wp = "[[operator.trajectory]]\nt_s = 1.0\nposition_m = [0.0, 0.0, 0.8]\n\
                  [[operator.trajectory]]\nt_s = 3.0\nposition_m = [1.0, 0.0, 0.8]\n\
                  rpy_rad = [0.0, 0.1, 0.0]\n";
        let s = Scenario::from_toml(wp, "sc.toml").unwrap();
        assert_eq!(s.operator.trajectory.len(), 2);
        assert!(s.operator.trajectory_stream);
        let tr = s.operator.build_trajectory("x").unwrap().unwrap();
        assert_eq!(tr.sample(3.0).pose.pos, Vector3::new(1.0, 0.0, 0.8));
        // Round trip through TOML.
        let text = toml::to_string_pretty(&s).unwrap();
        assert_eq!(Scenario::from_toml(&text, "x").unwrap(), s);
        let field = |text: &str| {
            let e = Scenario::from_toml(text, "sc.toml").unwrap_err();
            assert!(!e.to_string().contains('\n'), "{e}");
            (e.field.unwrap_or_default(), e.reason)
        };
        let (f, r) = field(&format!("[operator]\ntrajectory_file = \"t.toml\"\n{wp}"));
        assert_eq!(f, "operator.trajectory_file");
        assert!(r.contains("not both"), "{r}");
        let (f, r) = field(&wp.replace("t_s = 3.0", "t_s = 0.5"));
        assert_eq!(
            (f.as_str(), r.contains("after the previous")),
            ("operator.trajectory[1].t_s", true),
            "{r}"
        );
        let (f, _) = field(&wp.replace("[1.0, 0.0, 0.8]", "[1.0, nan, 0.8]"));
        assert_eq!(f, "operator.trajectory[1].position_m");
        let (f, r) = field(&wp.replace("[0.0, 0.1, 0.0]", "[0.0, 0.0, 3.1]"));
        assert_eq!(f, "operator.trajectory");
        assert!(r.contains("attitudes differ"), "{r}");
        let (f, r) = field(&wp.replace("[1.0, 0.0, 0.8]", "[1.0, 0.0, 1e6]"));
        assert_eq!(f, "operator.trajectory");
        assert!(r.contains("waypoint 1"), "{r}");
        let (f, r) = field("[operator]\ntrajectory_file = \"/nonexistent/t.toml\"\n");
        assert_eq!(f, "operator.trajectory_file");
        assert!(r.contains("cannot read"), "{r}");
    }

    #[test]
    fn shipped_scenarios_parse_and_the_seed_file_is_the_default() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
        let seed = Scenario::load(&dir.join("seed_experiment.toml")).unwrap();
        assert_eq!(seed, Scenario::default());
        let d = Scenario::load(&dir.join("disturbed.toml")).unwrap();
        assert_eq!(d.rotor_failures[0].rotor, 2);
        assert_eq!(d.mocap.dropouts.len(), 1);
        assert_eq!(d.wind.gusts.len(), 1);
    }
}
