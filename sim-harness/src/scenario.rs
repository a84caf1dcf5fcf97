//! Scenario files: the vehicle, its initial state, the operator's reference-pose schedule,
//! disturbances, faults and run settings, read from TOML. Every field has a default; the
//! defaults are the seed's NMPC experiment (Section 5.2): hover at (0, 0, 0.8), the y reference
//! stepped to −1 m at 15 s and to +1 m at 25 s.

use std::path::Path;

use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::airframe::{StructureSpec, VehicleSpec};
use crate::lowlevel::LowLevelConfig;
use crate::mocap::MocapConfig;
use crate::operator::OperatorConfig;
use crate::plant::PlantConfig;
use crate::rng::Rng;

/// Initial state of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitialState {
    /// Position (world z-up), m. At z = 0 with the floor on, the vehicle starts landed.
    pub position_m: [f64; 3],
    /// Attitude as `[roll, pitch, yaw]` (`R = R_z R_y R_x`), rad.
    pub rpy_rad: [f64; 3],
    /// World-frame velocity, m/s.
    pub velocity_mps: [f64; 3],
    /// Body angular velocity, rad/s.
    pub rate_rad_s: [f64; 3],
}

impl Default for InitialState {
    fn default() -> Self {
        Self {
            position_m: [0.0; 3],
            rpy_rad: [0.0; 3],
            velocity_mps: [0.0; 3],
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
    pub vehicle: VehicleSpec,
    pub structure: StructureSpec,
    pub initial: InitialState,
    pub plant: PlantConfig,
    pub lowlevel: LowLevelConfig,
    pub mocap: MocapConfig,
    pub operator: OperatorConfig,
    pub wind: Wind,
    pub wrenches: Vec<WrenchPulse>,
    pub rotor_failures: Vec<RotorFailure>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            duration_s: 40.0,
            real_time: true,
            seed: 1,
            log_hz: 100.0,
            vehicle: VehicleSpec::default(),
            structure: StructureSpec::default(),
            initial: InitialState::default(),
            plant: PlantConfig::default(),
            lowlevel: LowLevelConfig::default(),
            mocap: MocapConfig::default(),
            operator: OperatorConfig::default(),
            wind: Wind::default(),
            wrenches: Vec::new(),
            rotor_failures: Vec::new(),
        }
    }
}

/// Errors reading a scenario.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("scenario {path}: {message}")]
    Parse { path: String, message: String },
    #[error("scenario: {0}")]
    Invalid(String),
}

impl Scenario {
    /// Parses TOML text; `origin` names the source in error messages.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        s.validate()?;
        Ok(s)
    }

    /// Reads a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Checks the values a TOML schema cannot.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |m: &str| Err(ScenarioError::Invalid(m.to_string()));
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return bad("duration_s must be positive");
        }
        let dt = self.plant.dt_s;
        if !(dt.is_finite() && dt > 0.0 && dt <= 2e-3) {
            return bad(
                "plant.dt_s must be in (0, 0.002] (at least 500 Hz; 1 kHz or faster recommended)",
            );
        }
        if ((dt * 1e6) - (dt * 1e6).round()).abs() > 1e-6 {
            return bad("plant.dt_s must be a whole number of microseconds");
        }
        if !(self.plant.motor_tau_s.is_finite() && self.plant.motor_tau_s >= 0.0) {
            return bad("plant.motor_tau_s must be >= 0");
        }
        if self.lowlevel.control_hz <= 0.0 || self.lowlevel.telemetry_hz <= 0.0 {
            return bad("lowlevel.control_hz and lowlevel.telemetry_hz must be positive");
        }
        if self.mocap.rate_hz <= 0.0 {
            return bad("mocap.rate_hz must be positive");
        }
        for f in &self.rotor_failures {
            if !(1..=6).contains(&f.rotor) {
                return bad("rotor_failures.rotor must be 1 to 6");
            }
        }
        for r in &self.operator.reference {
            if !r
                .position_m
                .iter()
                .chain(r.rpy_rad.iter())
                .all(|x| x.is_finite())
            {
                return bad("operator.reference entries must be finite");
            }
        }
        crate::airframe::Airframe::new(&self.vehicle, &self.structure)
            .map(|_| ())
            .map_err(|e| ScenarioError::Invalid(format!("vehicle/structure: {e}")))
    }

    /// The built-in default as TOML (a starting point for custom scenarios).
    pub fn default_toml() -> String {
        toml::to_string_pretty(&Scenario::default()).unwrap_or_default()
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
    use super::*;

    #[test]
    fn default_reproduces_the_seed_experiment() {
        let s = Scenario::default();
        let r = &s.operator.reference;
        assert_eq!(r.len(), 3);
        assert_eq!((r[0].at_s, r[0].position_m), (0.0, [0.0, 0.0, 0.8]));
        assert_eq!((r[1].at_s, r[1].position_m), (15.0, [0.0, -1.0, 0.8]));
        assert_eq!((r[2].at_s, r[2].position_m), (25.0, [0.0, 1.0, 0.8]));
        s.validate().unwrap();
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
        assert!(Scenario::from_toml("durationn_s = 5.0", "x").is_err());
        assert!(Scenario::from_toml("[[rotor_failures]]\nrotor = 7\nat_s = 1.0", "x").is_err());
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
