//! The firmware configuration file (TOML).
//!
//! `[vehicle]` and `[structure]` describe the airframe (Table 3.2 constants and the rotor
//! layout); the other sections are the firmware's own: controller weights, horizon and input
//! limits, estimator tuning, failsafe timeouts and actions, the fallback controller, the
//! reference, MAVLink identities, links and security. Every field has a default, the seed's
//! experiment (Section 5.2): Table 3.2, SCTR γ = 0.4234 rad, N = 20, T = 0.05 s, Q_p = 5I,
//! Q_v = Q_u = I, horizontal Cayley input in [−0.5, 0.5]. Units are in the field names.
//!
//! Errors name the field (`controller.period_s: must be positive`), both for TOML/type
//! errors and for values that fail validation.

use std::fmt;
use std::path::{Path, PathBuf};

use fahex_core::config::{InertiaFile, InputError, StructureFile, VehicleFile, WaypointFile};
use fahex_core::estimator::EstimatorConfig;
use fahex_core::failsafe::{Action, FailsafeConfig};
use fahex_core::model::{Structure, Vehicle};
use fahex_core::observer::ObserverConfig;
use serde::{Deserialize, Serialize};

/// Horizons the firmware is compiled for (the NMPC workspace is sized at compile time).
pub const SUPPORTED_HORIZONS: [usize; 4] = [10, 20, 30, 40];

/// A configuration error naming the offending field (`section.key`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// Dotted path of the field, e.g. `controller.period_s` (empty if unknown).
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
    /// The file, if the configuration came from one.
    pub file: Option<PathBuf>,
}

impl ConfigError {
    pub fn new(field: &str, reason: impl Into<String>) -> Self {
        Self {
            field: field.to_string(),
            reason: reason.into(),
            file: None,
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(p) = &self.file {
            write!(f, "{}: ", p.display())?;
        }
        if self.field.is_empty() {
            write!(f, "{}", self.reason)
        } else {
            write!(f, "field `{}`: {}", self.field, self.reason)
        }
    }
}

impl std::error::Error for ConfigError {}

/// Table 3.2 as a vehicle table (the firmware's default `[vehicle]`).
fn default_vehicle() -> VehicleFile {
    VehicleFile {
        mass_kg: 0.63,
        inertia_kg_m2: InertiaFile::Diagonal([2.5e-3, 2.5e-3, 4.6e-3]),
        arm_m: 0.11,
        kappa_m: 0.016,
        f_max_n: 3.0,
        f_min_n: 0.0,
        gravity_m_s2: 9.8,
    }
}

/// The experimental vehicle of Section 3.4.2 (SCTR, sideward tilt γ = 0.4234 rad): the
/// firmware's default `[structure]`.
fn default_structure() -> StructureFile {
    StructureFile {
        class: Some("sctr".into()),
        beta: Some(0.0),
        gamma: Some(0.4234),
        rotors: None,
    }
}

/// A shared-schema error (`origin` is the section) as a configuration error.
fn input_error(section: &str, e: InputError) -> ConfigError {
    match e.field {
        Some(f) => ConfigError::new(&format!("{section}.{f}"), e.reason),
        None => ConfigError::new(section, e.reason),
    }
}

/// Which law flies the vehicle in nominal mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// The Cayley-map NMPC of chapter 5.
    Nmpc,
    /// The analytic optimal PD law of chapter 4 (also the fallback).
    Analytic,
}

/// How the NMPC solves each period: the core's solver preset, by name in the configuration
/// (`flight`, the default, `newton` or `newton-spread`; `lbfgs` is read as `flight`).
/// `seed-faithful` is the ground's reference method and is not flown.
pub use fahex_core::nmpc::Preset as SolverKind;

/// The nominal controller (Section 5.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    /// Prediction horizon N (one of [`SUPPORTED_HORIZONS`]).
    pub horizon: usize,
    /// Control period T, s.
    pub period_s: f64,
    /// Diagonal of the pose weight Q_p `[ξ; η]`.
    pub q_pose: [f64; 6],
    /// Diagonal of the twist weight Q_v.
    pub q_twist: [f64; 6],
    /// Diagonal of the input weight Q_u.
    pub q_input: [f64; 6],
    /// Lower bounds of the Cayley input u⊙ (`-inf` for none).
    pub input_lower: [f64; 6],
    /// Upper bounds of the Cayley input u⊙ (`inf` for none).
    pub input_upper: [f64; 6],
    /// The NMPC's solver configuration.
    pub solver: SolverKind,
    /// Iteration cap of one solve.
    pub max_iterations: u32,
    /// Projected-gradient tolerance of one solve.
    pub tolerance: f64,
    /// Share of the period a solve may use before it is stopped (deadline), in (0, 1].
    pub deadline_fraction: f64,
    /// Time constant of the low-level controller's rate loop, s (0: ideal). The commanded rate
    /// `ω + u_rot·T` is led so that a first-order rate loop reaches the planned rate at the end
    /// of the period: `ω + u_rot·T/(1 − e^(−T/τ))`.
    pub rate_time_constant_s: f64,
    /// Integral gain of the low level's rate loop, 1/s² (0: a P loop), and the bound of its
    /// integrator, rad: the angular observer replays that integrator
    /// ([`fahex_core::observer::RateObserver`]). The defaults are the SIL stand-in's.
    pub rate_integral_gain_s2: f64,
    pub rate_integral_limit_rad: f64,
}

impl ControllerConfig {
    /// The time over which `u_rot` is integrated into the commanded rate, s.
    pub fn rate_hold_s(&self) -> f64 {
        let tau = self.rate_time_constant_s;
        if tau > 0.0 {
            self.period_s / (1.0 - (-self.period_s / tau).exp())
        } else {
            self.period_s
        }
    }
}

impl Default for ControllerConfig {
    fn default() -> Self {
        let inf = f64::INFINITY;
        Self {
            kind: ControllerKind::Nmpc,
            horizon: 20,
            period_s: 0.05,
            q_pose: [5.0; 6],
            q_twist: [1.0; 6],
            q_input: [1.0; 6],
            input_lower: [-0.5, -0.5, -inf, -inf, -inf, -inf],
            input_upper: [0.5, 0.5, inf, inf, inf, inf],
            solver: SolverKind::Flight,
            max_iterations: 100,
            tolerance: 1e-6,
            deadline_fraction: 0.8,
            rate_time_constant_s: 0.05,
            rate_integral_gain_s2: 40.0,
            rate_integral_limit_rad: 2.0,
        }
    }
}

/// Estimator tuning (sections 3.4.1, 3.4.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorSection {
    /// Rate of the estimator and of the fallback controller, Hz.
    pub rate_hz: f64,
    pub twist_time_constant_s: f64,
    pub mocap_latency_s: f64,
    pub rates_timeout_s: f64,
    pub max_sample_gap_s: f64,
    pub quat_norm_tol: f64,
    pub max_position_m: f64,
    pub max_speed_m_s: f64,
    pub max_rate_rad_s: f64,
    /// Predict over the latency by replaying the gyro rates and commanded forces since the
    /// capture (false: the core's constant-twist extrapolation).
    pub replay_prediction: bool,
}

impl Default for EstimatorSection {
    fn default() -> Self {
        let e = EstimatorConfig::default();
        Self {
            rate_hz: 100.0,
            twist_time_constant_s: e.twist_time_constant_s,
            mocap_latency_s: e.mocap_latency_s,
            rates_timeout_s: e.rates_timeout_s,
            max_sample_gap_s: e.max_sample_gap_s,
            quat_norm_tol: e.quat_norm_tol,
            max_position_m: e.max_position_m,
            max_speed_m_s: e.max_speed_m_s,
            max_rate_rad_s: e.max_rate_rad_s,
            replay_prediction: true,
        }
    }
}

/// Failsafe action names in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionName {
    Fallback,
    Disarm,
}

impl From<ActionName> for Action {
    fn from(a: ActionName) -> Self {
        match a {
            ActionName::Fallback => Action::Fallback,
            ActionName::Disarm => Action::Disarm,
        }
    }
}

/// Failsafe timeouts and actions (docs/design.md, "Safety behaviour").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeSection {
    pub mocap_timeout_s: f64,
    /// Silence of the low-level link (no valid frame) that counts as lost, s.
    pub low_level_timeout_s: f64,
    pub on_mocap_lost: ActionName,
    pub on_invalid_input: ActionName,
    pub on_solver_failure: ActionName,
    /// Longest time in fallback before disarming, s.
    pub fallback_max_s: f64,
    /// Healthy time needed to return from fallback to the nominal controller, s (0: never).
    pub recover_after_s: f64,
    /// Time the low-level may take to report armed after the arm command, s.
    pub arm_confirm_timeout_s: f64,
    /// Tilt (body z from world z) beyond which the vehicle is flipping or has crashed, rad.
    pub max_tilt_rad: f64,
    /// A tilt beyond `max_tilt_rad` for this long stops the motors, s.
    pub tilt_time_s: f64,
    /// What an estimated external force beyond `observer.max_accel_mps2` does.
    pub on_disturbance_fault: ActionName,
}

impl Default for FailsafeSection {
    fn default() -> Self {
        let f = FailsafeConfig::default();
        Self {
            mocap_timeout_s: f.mocap_timeout_s,
            low_level_timeout_s: f.low_level_timeout_s,
            on_mocap_lost: ActionName::Fallback,
            on_invalid_input: ActionName::Fallback,
            on_solver_failure: ActionName::Fallback,
            fallback_max_s: f.fallback_max_s,
            recover_after_s: 0.5,
            arm_confirm_timeout_s: 1.0,
            max_tilt_rad: f.max_tilt_rad,
            tilt_time_s: f.tilt_time_s,
            on_disturbance_fault: ActionName::Fallback,
        }
    }
}

/// The analytic fallback (Theorem 4.1 in the hexarotor form (4.14), `M = μ(ΓΓᵀ)⁻¹`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FallbackConfig {
    /// Ratio μ of the input weight.
    pub mu: f64,
    /// Diagonal of `(ΓΓᵀ)^½` at the special point (docs/design.md gives diag(2.0, 2.0, 2.667,
    /// 60.35, 60.35, 36.77) for the Table 3.2 optimum); none: computed from the structure,
    /// which must then decouple at its special point (SCTR, PCTR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma_sqrt_diag: Option<[f64; 6]>,
    /// Without a pose (mocap lost) the fallback levels the body and descends with this
    /// acceleration below hover, m/s².
    pub descent_accel_mps2: f64,
    /// For this long after the mocap timeout the fallback flies on the last pose dead-reckoned
    /// with the gyro rates and the commanded forces (holding position and altitude through a
    /// short gap) before it descends blind, s (0: descend at once). The dead reckoning needs
    /// `estimator.replay_prediction` and ends anyway when latency + timeout + hold exceed the
    /// predictor's 1 s replay.
    pub mocap_hold_s: f64,
    /// Integral action on the position error, `k_i` in 1/s³ (0: none): the fallback holds
    /// position on a vehicle that differs from its model even without the force estimate.
    pub integral_gain: f64,
    /// Bound of the integral term per world axis, m/s².
    pub integral_limit_mps2: f64,
}

impl Default for FallbackConfig {
    fn default() -> Self {
        Self {
            mu: 1.0,
            gamma_sqrt_diag: None,
            descent_accel_mps2: 1.0,
            mocap_hold_s: 0.3,
            integral_gain: 1.0,
            integral_limit_mps2: 2.0,
        }
    }
}

/// Command limits sent to the low-level controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Largest commanded body rate per axis, rad/s.
    pub max_rate_rad_s: f64,
    /// Reference positions outside this box are rejected, m (world frame, z up).
    pub reference_min_m: [f64; 3],
    pub reference_max_m: [f64; 3],
    /// Largest trajectory velocity per world axis, m/s (a trajectory that needs more is
    /// refused, or stretched with `reference.trajectory_time_scaling`).
    pub max_speed_m_s: f64,
    /// Largest trajectory acceleration per world axis, m/s².
    pub max_accel_m_s2: f64,
    /// Largest trajectory angular acceleration per body axis, rad/s² (its angular velocity is
    /// held to `max_rate_rad_s`).
    pub max_angular_accel_rad_s2: f64,
    /// Share of `f_max` a trajectory must leave free at both ends of every rotor's thrust range
    /// (for the controller to correct errors with).
    pub trajectory_thrust_margin: f64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            max_rate_rad_s: 6.0,
            reference_min_m: [-10.0, -10.0, 0.0],
            reference_max_m: [10.0, 10.0, 5.0],
            max_speed_m_s: 2.0,
            max_accel_m_s2: 2.0,
            max_angular_accel_rad_s2: 20.0,
            trajectory_thrust_margin: 0.05,
        }
    }
}

/// A timed reference step (time from arming).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleEntry {
    /// Time after arming, s.
    pub at_s: f64,
    /// World position, m.
    pub position_m: [f64; 3],
    /// Yaw about world z, rad.
    #[serde(default)]
    pub yaw_rad: f64,
}

/// The pose reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReferenceConfig {
    /// Initial reference position (world, z up), m.
    pub position_m: [f64; 3],
    /// Initial reference yaw, rad.
    pub yaw_rad: f64,
    /// Timed steps after arming (sorted by `at_s`).
    pub schedule: Vec<ScheduleEntry>,
    /// A TOML file with more `[[schedule]]` entries (appended to `schedule`).
    pub schedule_file: Option<PathBuf>,
    /// Whether ground stations may set the reference.
    pub accept_gcs: bool,
    /// Timed waypoints of a six-degree-of-freedom trajectory, `t_s` in seconds after arming
    /// (docs/trajectory.md). Flown once per arming, by the NMPC with feed-forward; a
    /// ground-station reference, a landing or the fallback ends it.
    pub trajectory: Vec<WaypointFile>,
    /// A trajectory file (`[[trajectory]]` tables) instead of inline waypoints.
    pub trajectory_file: Option<PathBuf>,
    /// Stretch a trajectory's time (uniformly, from its first waypoint) until it meets the
    /// limits, instead of refusing it.
    pub trajectory_time_scaling: bool,
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        Self {
            position_m: [0.0, 0.0, 0.8],
            yaw_rad: 0.0,
            schedule: Vec::new(),
            schedule_file: None,
            accept_gcs: true,
            trajectory: Vec::new(),
            trajectory_file: None,
            trajectory_time_scaling: false,
        }
    }
}

/// MAVLink identities and rates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MavlinkConfig {
    /// System id of the vehicle (shared by the companion and the low-level controller).
    pub system_id: u8,
    /// Component id of the companion (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// Component id of the low-level controller (1 = autopilot).
    pub low_level_component_id: u8,
    /// Heartbeat rate on every link, Hz (at least 2).
    pub heartbeat_hz: f64,
    /// Telemetry (attitude, position, solver values) rate to the ground stations, Hz.
    pub telemetry_hz: f64,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 191,
            low_level_component_id: 1,
            heartbeat_hz: 2.0,
            telemetry_hz: 20.0,
        }
    }
}

/// What the firmware presents to ground stations (QGroundControl, MAVSDK, MAVProxy): its
/// identity, the lab's place on the globe, and the take-off and landing manoeuvres
/// (docs/ground-station.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroundStationConfig {
    /// Component id of the vehicle on the ground-station links (1 = MAV_COMP_ID_AUTOPILOT1);
    /// the low-level link keeps `mavlink.component_id`.
    pub component_id: u8,
    /// Geodetic place of the world origin (x north, y west, z up), WGS-84 degrees and metres
    /// above mean sea level: HOME_POSITION, GPS_GLOBAL_ORIGIN and GLOBAL_POSITION_INT.
    pub origin_lat_deg: f64,
    pub origin_lon_deg: f64,
    pub origin_alt_m: f64,
    /// Height (world z) NAV_TAKEOFF climbs to when it names none, m.
    pub takeoff_height_m: f64,
    /// Descent speed of NAV_LAND, m/s.
    pub land_speed_m_s: f64,
    /// Touchdown: within this height above the arming height, m, ...
    pub touchdown_height_m: f64,
    /// ... and slower than `touchdown_speed_m_s` for `touchdown_time_s`, then disarm.
    pub touchdown_speed_m_s: f64,
    pub touchdown_time_s: f64,
    /// Rate of SYS_STATUS and EXTENDED_SYS_STATE, Hz (HOME_POSITION and GPS_GLOBAL_ORIGIN at a
    /// quarter of it); the pose messages go at `mavlink.telemetry_hz`.
    pub status_hz: f64,
}

impl Default for GroundStationConfig {
    fn default() -> Self {
        Self {
            component_id: 1,
            // A placeholder lab (the PX4 simulation's default home): set the real one.
            origin_lat_deg: 47.397742,
            origin_lon_deg: 8.545594,
            origin_alt_m: 488.0,
            takeoff_height_m: 1.0,
            land_speed_m_s: 0.3,
            touchdown_height_m: 0.05,
            touchdown_speed_m_s: 0.1,
            touchdown_time_s: 0.5,
            status_hz: 2.0,
        }
    }
}

/// Endpoints (rust-mavlink connection strings); command-line options override them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinksConfig {
    pub autopilot: String,
    pub mocap: String,
    pub gcs: Vec<String>,
    pub log: Option<PathBuf>,
    /// Where ground stations' parameter sets are kept across restarts
    /// ([`crate::params::ParamStore`]); none: they last until the firmware stops.
    pub param_file: Option<PathBuf>,
}

impl Default for LinksConfig {
    fn default() -> Self {
        Self {
            autopilot: "serial:/dev/ttyACM0:921600".into(),
            mocap: "udpin:0.0.0.0:14551".into(),
            gcs: vec!["udpout:127.0.0.1:14550".into()],
            log: None,
            param_file: None,
        }
    }
}

/// Who may talk to the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SecurityConfig {
    /// Accept mocap datagrams only from this address (`IP` or `IP:PORT`); none: any.
    pub mocap_source: Option<String>,
    /// MAVLink system ids whose commands and references are accepted (default: 255,
    /// QGroundControl and MAVProxy, and 245, MAVSDK); list only your own to restrict.
    pub gcs_system_ids: Vec<u8>,
    /// File holding the 32-byte MAVLink 2 signing key (raw, or 64 hex digits); none: no
    /// signing on the ground-station link.
    pub signing_key_file: Option<PathBuf>,
    /// Link id put in outgoing signatures.
    pub signing_link_id: u8,
}

impl Default for SecurityConfig {
    fn default() -> Self {
        Self {
            mocap_source: None,
            gcs_system_ids: vec![255, 245],
            signing_key_file: None,
            signing_link_id: 0,
        }
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FirmwareConfig {
    /// Vehicle constants in the shared vehicle-file schema (`fahex_core::config`); when the
    /// table is given, its required keys must all be there. Default: Table 3.2.
    #[serde(default = "default_vehicle")]
    pub vehicle: VehicleFile,
    /// Rotor layout in the shared structure-file schema. Default: SCTR β = 0, γ = 0.4234.
    #[serde(default = "default_structure")]
    pub structure: StructureFile,
    pub controller: ControllerConfig,
    pub estimator: EstimatorSection,
    /// The force observer of offset-free flight ([`fahex_core::observer`]).
    pub observer: ObserverConfig,
    pub failsafe: FailsafeSection,
    pub fallback: FallbackConfig,
    pub limits: LimitsConfig,
    pub reference: ReferenceConfig,
    pub mavlink: MavlinkConfig,
    pub ground_station: GroundStationConfig,
    pub links: LinksConfig,
    pub security: SecurityConfig,
}

impl Default for FirmwareConfig {
    fn default() -> Self {
        Self {
            vehicle: default_vehicle(),
            structure: default_structure(),
            controller: ControllerConfig::default(),
            estimator: EstimatorSection::default(),
            observer: ObserverConfig::default(),
            failsafe: FailsafeSection::default(),
            fallback: FallbackConfig::default(),
            limits: LimitsConfig::default(),
            reference: ReferenceConfig::default(),
            mavlink: MavlinkConfig::default(),
            ground_station: GroundStationConfig::default(),
            links: LinksConfig::default(),
            security: SecurityConfig::default(),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScheduleFile {
    schedule: Vec<ScheduleEntry>,
}

/// 64-bit FNV-1a hash (identifies the configuration in the flight log).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Finds the dotted `table.key` at byte `offset` of a TOML text (for error messages).
fn field_at(text: &str, offset: usize) -> String {
    let upto = &text[..offset.min(text.len())];
    let line_start = upto.rfind('\n').map(|i| i + 1).unwrap_or(0);
    let line_end = text[line_start..]
        .find('\n')
        .map(|i| line_start + i)
        .unwrap_or(text.len());
    let line = text[line_start..line_end].trim();
    let mut table = String::new();
    for l in text[..line_start].lines().rev() {
        let l = l.trim();
        if l.starts_with('[') {
            table = l.trim_matches(|c| c == '[' || c == ']').trim().to_string();
            break;
        }
    }
    if line.starts_with('[') {
        return line
            .trim_matches(|c| c == '[' || c == ']')
            .trim()
            .to_string();
    }
    let key = line.split('=').next().unwrap_or("").trim().to_string();
    match (table.is_empty(), key.is_empty()) {
        (_, true) => table,
        (true, false) => key,
        (false, false) => format!("{table}.{key}"),
    }
}

fn toml_error(text: &str, e: toml::de::Error) -> ConfigError {
    let msg = e.message().trim().to_string();
    // Unknown fields: serde names them in the message; take the name from there.
    let field = match e.span() {
        Some(span) => field_at(text, span.start),
        None => String::new(),
    };
    ConfigError::new(&field, msg)
}

fn check(ok: bool, field: &str, reason: &str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::new(field, reason))
    }
}

fn positive(x: f64, field: &str) -> Result<(), ConfigError> {
    check(
        x > 0.0 && x.is_finite(),
        field,
        "must be positive and finite",
    )
}

fn non_negative(x: f64, field: &str) -> Result<(), ConfigError> {
    check(
        x >= 0.0 && x.is_finite(),
        field,
        "must be non-negative and finite",
    )
}

impl FirmwareConfig {
    /// Parses and validates a configuration text. Relative `schedule_file` paths are taken
    /// relative to `base_dir`.
    pub fn from_toml_str(text: &str, base_dir: Option<&Path>) -> Result<Self, ConfigError> {
        let mut cfg: FirmwareConfig = toml::from_str(text).map_err(|e| toml_error(text, e))?;
        if let Some(f) = cfg.reference.schedule_file.clone() {
            let path = match base_dir {
                Some(b) if f.is_relative() => b.join(&f),
                _ => f,
            };
            let s = std::fs::read_to_string(&path).map_err(|e| {
                ConfigError::new(
                    "reference.schedule_file",
                    format!("cannot read {}: {e}", path.display()),
                )
            })?;
            let sf: ScheduleFile = toml::from_str(&s).map_err(|e| {
                let inner = toml_error(&s, e);
                ConfigError::new(
                    "reference.schedule_file",
                    format!("{}: {} {}", path.display(), inner.field, inner.reason),
                )
            })?;
            cfg.reference.schedule.extend(sf.schedule);
        }
        if let Some(f) = cfg.reference.trajectory_file.clone() {
            let field = "reference.trajectory_file";
            if !cfg.reference.trajectory.is_empty() {
                return Err(ConfigError::new(
                    field,
                    "give the trajectory inline (reference.trajectory) or in a file, not both",
                ));
            }
            let path = match base_dir {
                Some(b) if f.is_relative() => b.join(&f),
                _ => f,
            };
            let wps = fahex_core::config::load_trajectory(&path)
                .map_err(|e| ConfigError::new(field, e.to_string()))?;
            cfg.reference.trajectory = wps.into_iter().map(WaypointFile::from).collect();
            cfg.reference.trajectory_file = None;
        }
        cfg.validate()?;
        crate::reference::plan(&cfg)?;
        Ok(cfg)
    }

    /// Reads, parses and validates a configuration file; errors carry the file name.
    pub fn load(path: &Path) -> Result<(Self, u64), ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            field: String::new(),
            reason: format!("cannot read the configuration: {e}"),
            file: Some(path.to_path_buf()),
        })?;
        let mut cfg = Self::from_toml_str(&text, path.parent()).map_err(|mut e| {
            e.file = Some(path.to_path_buf());
            e
        })?;
        if let (Some(k), Some(base)) = (&cfg.security.signing_key_file, path.parent()) {
            if k.is_relative() {
                cfg.security.signing_key_file = Some(base.join(k));
            }
        }
        Ok((cfg, fnv1a64(text.as_bytes())))
    }

    /// Checks every value; the error names the first bad field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let structure = self.structure()?;
        match fahex_core::alloc::hover(&structure) {
            Ok(h) if h.feasible() => {}
            _ => {
                return Err(ConfigError::new(
                    "vehicle.f_max_n",
                    "the structure cannot hover within the rotor thrust limits",
                ))
            }
        }
        if self.fallback.gamma_sqrt_diag.is_none() {
            self.fallback_weight_diag()?;
        }

        let c = &self.controller;
        check(
            SUPPORTED_HORIZONS.contains(&c.horizon),
            "controller.horizon",
            "must be one of 10, 20, 30, 40",
        )?;
        positive(c.period_s, "controller.period_s")?;
        for (name, w) in [
            ("controller.q_pose", &c.q_pose),
            ("controller.q_twist", &c.q_twist),
            ("controller.q_input", &c.q_input),
        ] {
            check(
                w.iter().all(|x| x.is_finite() && *x >= 0.0),
                name,
                "weights must be finite and non-negative",
            )?;
        }
        check(
            c.q_input.iter().all(|x| *x > 0.0),
            "controller.q_input",
            "input weights must be positive",
        )?;
        for i in 0..6 {
            check(
                !c.input_lower[i].is_nan(),
                "controller.input_lower",
                "must not be NaN",
            )?;
            check(
                !c.input_upper[i].is_nan(),
                "controller.input_upper",
                "must not be NaN",
            )?;
            check(
                c.input_lower[i] <= c.input_upper[i],
                "controller.input_lower",
                "must not exceed input_upper",
            )?;
        }
        check(
            c.input_lower[2] < self.vehicle.gravity_m_s2 / 2.0
                && c.input_upper[2] > self.vehicle.gravity_m_s2 / 2.0,
            "controller.input_upper",
            "the vertical bounds must contain the hover input G/2",
        )?;
        if let Err(e) = crate::nmpc::problem_of(c, self.vehicle.gravity_m_s2) {
            return Err(ConfigError::new(
                "controller",
                format!("the NMPC problem cannot be built: {e}"),
            ));
        }
        check(
            c.max_iterations > 0,
            "controller.max_iterations",
            "must be positive",
        )?;
        positive(c.tolerance, "controller.tolerance")?;
        non_negative(c.rate_time_constant_s, "controller.rate_time_constant_s")?;
        non_negative(c.rate_integral_gain_s2, "controller.rate_integral_gain_s2")?;
        non_negative(
            c.rate_integral_limit_rad,
            "controller.rate_integral_limit_rad",
        )?;
        check(
            c.deadline_fraction > 0.0 && c.deadline_fraction <= 1.0,
            "controller.deadline_fraction",
            "must be in (0, 1]",
        )?;

        let e = &self.estimator;
        positive(e.rate_hz, "estimator.rate_hz")?;
        check(
            e.rate_hz * c.period_s >= 1.0 - 1e-9,
            "estimator.rate_hz",
            "must be at least the control rate",
        )?;
        non_negative(e.twist_time_constant_s, "estimator.twist_time_constant_s")?;
        non_negative(e.mocap_latency_s, "estimator.mocap_latency_s")?;
        positive(e.rates_timeout_s, "estimator.rates_timeout_s")?;
        positive(e.max_sample_gap_s, "estimator.max_sample_gap_s")?;
        positive(e.quat_norm_tol, "estimator.quat_norm_tol")?;
        positive(e.max_position_m, "estimator.max_position_m")?;
        positive(e.max_speed_m_s, "estimator.max_speed_m_s")?;
        positive(e.max_rate_rad_s, "estimator.max_rate_rad_s")?;

        let f = &self.failsafe;
        positive(f.mocap_timeout_s, "failsafe.mocap_timeout_s")?;
        positive(f.low_level_timeout_s, "failsafe.low_level_timeout_s")?;
        positive(f.fallback_max_s, "failsafe.fallback_max_s")?;
        non_negative(f.recover_after_s, "failsafe.recover_after_s")?;
        positive(f.arm_confirm_timeout_s, "failsafe.arm_confirm_timeout_s")?;
        check(
            f.max_tilt_rad > 0.0 && f.max_tilt_rad <= std::f64::consts::PI,
            "failsafe.max_tilt_rad",
            "must be in (0, π]",
        )?;
        non_negative(f.tilt_time_s, "failsafe.tilt_time_s")?;
        if let Some(field) = self.observer.invalid_field() {
            return Err(ConfigError::new(
                &format!("observer.{field}"),
                "must be finite and positive (liftoff_height_m may be 0)",
            ));
        }
        non_negative(self.fallback.integral_gain, "fallback.integral_gain")?;
        positive(
            self.fallback.integral_limit_mps2,
            "fallback.integral_limit_mps2",
        )?;

        positive(self.fallback.mu, "fallback.mu")?;
        check(
            self.fallback.descent_accel_mps2 >= 0.0
                && self.fallback.descent_accel_mps2 < self.vehicle.gravity_m_s2,
            "fallback.descent_accel_mps2",
            "must be in [0, gravity)",
        )?;
        check(
            (0.0..=1.0).contains(&self.fallback.mocap_hold_s),
            "fallback.mocap_hold_s",
            "must be in [0, 1] s",
        )?;
        if let Some(d) = &self.fallback.gamma_sqrt_diag {
            check(
                d.iter().all(|x| *x > 0.0 && x.is_finite()),
                "fallback.gamma_sqrt_diag",
                "must be positive and finite",
            )?;
        }

        let l = &self.limits;
        positive(l.max_rate_rad_s, "limits.max_rate_rad_s")?;
        for i in 0..3 {
            check(
                l.reference_min_m[i].is_finite()
                    && l.reference_max_m[i].is_finite()
                    && l.reference_min_m[i] <= l.reference_max_m[i],
                "limits.reference_min_m",
                "must be finite and not exceed reference_max_m",
            )?;
        }

        let r = &self.reference;
        check(
            self.position_allowed(&r.position_m),
            "reference.position_m",
            "must be finite and inside limits.reference_min_m..reference_max_m",
        )?;
        check(r.yaw_rad.is_finite(), "reference.yaw_rad", "must be finite")?;
        let mut prev = f64::NEG_INFINITY;
        for s in &r.schedule {
            check(
                s.at_s.is_finite() && s.at_s >= prev,
                "reference.schedule.at_s",
                "must be finite and non-decreasing",
            )?;
            check(
                self.position_allowed(&s.position_m),
                "reference.schedule.position_m",
                "must be finite and inside the reference limits",
            )?;
            check(
                s.yaw_rad.is_finite(),
                "reference.schedule.yaw_rad",
                "must be finite",
            )?;
            prev = s.at_s;
        }

        positive(l.max_speed_m_s, "limits.max_speed_m_s")?;
        positive(l.max_accel_m_s2, "limits.max_accel_m_s2")?;
        positive(
            l.max_angular_accel_rad_s2,
            "limits.max_angular_accel_rad_s2",
        )?;
        if !r.trajectory.is_empty() {
            fahex_core::config::check_waypoints(&r.trajectory, "", "reference.trajectory")
                .map_err(|e| {
                    ConfigError::new(
                        e.field.as_deref().unwrap_or("reference.trajectory"),
                        e.reason,
                    )
                })?;
            check(
                r.trajectory[0].t_s >= 0.0,
                "reference.trajectory[0].t_s",
                "must not be before arming (t_s >= 0)",
            )?;
            for (i, w) in r.trajectory.iter().enumerate() {
                check(
                    self.position_allowed(&w.position_m),
                    &format!("reference.trajectory[{i}].position_m"),
                    "must be inside limits.reference_min_m..reference_max_m",
                )?;
            }
        }

        let m = &self.mavlink;
        check(m.system_id > 0, "mavlink.system_id", "must be 1..255")?;
        check(
            m.component_id != m.low_level_component_id,
            "mavlink.component_id",
            "must differ from low_level_component_id",
        )?;
        check(
            m.heartbeat_hz >= 2.0 && m.heartbeat_hz.is_finite(),
            "mavlink.heartbeat_hz",
            "must be at least 2 Hz",
        )?;
        positive(m.telemetry_hz, "mavlink.telemetry_hz")?;

        let g = &self.ground_station;
        check(
            g.component_id > 0,
            "ground_station.component_id",
            "must be 1..255",
        )?;
        check(
            g.origin_lat_deg.is_finite() && g.origin_lat_deg.abs() <= 89.0,
            "ground_station.origin_lat_deg",
            "must be a latitude within ±89 degrees",
        )?;
        check(
            g.origin_lon_deg.is_finite() && g.origin_lon_deg.abs() <= 180.0,
            "ground_station.origin_lon_deg",
            "must be a longitude within ±180 degrees",
        )?;
        check(
            g.origin_alt_m.is_finite() && g.origin_alt_m.abs() < 1e5,
            "ground_station.origin_alt_m",
            "must be finite and within ±100 km",
        )?;
        check(
            g.takeoff_height_m.is_finite()
                && g.takeoff_height_m > self.limits.reference_min_m[2]
                && g.takeoff_height_m <= self.limits.reference_max_m[2],
            "ground_station.takeoff_height_m",
            "must be inside the reference limits' z range",
        )?;
        positive(g.land_speed_m_s, "ground_station.land_speed_m_s")?;
        positive(g.touchdown_height_m, "ground_station.touchdown_height_m")?;
        positive(g.touchdown_speed_m_s, "ground_station.touchdown_speed_m_s")?;
        non_negative(g.touchdown_time_s, "ground_station.touchdown_time_s")?;
        positive(g.status_hz, "ground_station.status_hz")?;

        for (name, s) in [
            ("links.autopilot", &self.links.autopilot),
            ("links.mocap", &self.links.mocap),
        ] {
            crate::mav::endpoint::Endpoint::parse(s)
                .map_err(|e| ConfigError::new(name, e.to_string()))?;
        }
        for s in &self.links.gcs {
            crate::mav::endpoint::Endpoint::parse(s)
                .map_err(|e| ConfigError::new("links.gcs", e.to_string()))?;
        }
        if let Some(src) = &self.security.mocap_source {
            crate::mav::endpoint::SourceFilter::parse(src)
                .map_err(|e| ConfigError::new("security.mocap_source", e))?;
        }
        check(
            !self.security.gcs_system_ids.is_empty(),
            "security.gcs_system_ids",
            "must list at least one ground-station system id",
        )?;
        check(
            !self.security.gcs_system_ids.contains(&m.system_id),
            "security.gcs_system_ids",
            "must not contain the vehicle's own system id",
        )?;
        Ok(())
    }

    /// The diagonal of `ΓΓᵀ` at the special point, for the fallback weight `M = μ(ΓΓᵀ)⁻¹`
    /// (from `fallback.gamma_sqrt_diag` when given, else from the structure).
    pub fn fallback_weight_diag(&self) -> Result<[f64; 6], ConfigError> {
        if let Some(d) = self.fallback.gamma_sqrt_diag {
            return Ok(d.map(|x| x * x));
        }
        let s = self.structure()?;
        let bad = |why: &str| ConfigError::new("fallback.gamma_sqrt_diag", why.to_string());
        let p = fahex_core::manipulability::special_point(&s)
            .map_err(|_| bad("the structure has no special point; give gamma_sqrt_diag"))?;
        let g = fahex_core::manipulability::gamma(&s, &p.point)
            .map_err(|_| bad("the structure's Γ cannot be computed; give gamma_sqrt_diag"))?;
        let ggt = g * g.transpose();
        let d = ggt.diagonal();
        for i in 0..6 {
            for j in 0..6 {
                if i != j && ggt[(i, j)].abs() > 1e-6 * (d[i] * d[j]).sqrt() {
                    return Err(bad(
                        "ΓΓᵀ of this structure is not diagonal; give gamma_sqrt_diag",
                    ));
                }
            }
        }
        if !d.iter().all(|x| *x > 0.0 && x.is_finite()) {
            return Err(bad("ΓΓᵀ is singular; give gamma_sqrt_diag"));
        }
        Ok([d[0], d[1], d[2], d[3], d[4], d[5]])
    }

    /// The core's vehicle; errors name the `[vehicle]` key.
    pub fn vehicle(&self) -> Result<Vehicle, ConfigError> {
        self.vehicle
            .to_vehicle("vehicle")
            .map_err(|e| input_error("vehicle", e))
    }

    /// The core's structure; errors name the `[structure]` (or `[vehicle]`) key.
    pub fn structure(&self) -> Result<Structure, ConfigError> {
        let v = self.vehicle()?;
        self.structure
            .to_structure(&v, "structure")
            .map_err(|e| input_error("structure", e))
    }

    fn position_allowed(&self, p: &[f64; 3]) -> bool {
        let l = &self.limits;
        (0..3).all(|i| {
            p[i].is_finite() && p[i] >= l.reference_min_m[i] && p[i] <= l.reference_max_m[i]
        })
    }

    /// The estimator settings of the core.
    pub fn estimator_config(&self) -> EstimatorConfig {
        let e = &self.estimator;
        EstimatorConfig {
            twist_time_constant_s: e.twist_time_constant_s,
            mocap_latency_s: e.mocap_latency_s,
            mocap_timeout_s: self.failsafe.mocap_timeout_s,
            rates_timeout_s: e.rates_timeout_s,
            max_sample_gap_s: e.max_sample_gap_s,
            quat_norm_tol: e.quat_norm_tol,
            max_position_m: e.max_position_m,
            max_speed_m_s: e.max_speed_m_s,
            max_rate_rad_s: e.max_rate_rad_s,
        }
    }

    /// The failsafe settings of the core (the recovery time converted to estimator periods).
    pub fn failsafe_config(&self) -> FailsafeConfig {
        let f = &self.failsafe;
        FailsafeConfig {
            mocap_timeout_s: f.mocap_timeout_s,
            low_level_timeout_s: f.low_level_timeout_s,
            on_mocap_lost: f.on_mocap_lost.into(),
            on_invalid_input: f.on_invalid_input.into(),
            on_solver_failure: f.on_solver_failure.into(),
            fallback_max_s: f.fallback_max_s,
            recover_after_periods: (f.recover_after_s * self.estimator.rate_hz).ceil() as u32,
            max_tilt_rad: f.max_tilt_rad,
            tilt_time_s: f.tilt_time_s,
            on_disturbance_fault: f.on_disturbance_fault.into(),
        }
    }
}

/// Reads a MAVLink 2 signing key: exactly 32 raw bytes, or 64 hexadecimal digits (with
/// optional surrounding whitespace).
pub fn read_signing_key(path: &Path) -> Result<[u8; 32], ConfigError> {
    let field = "security.signing_key_file";
    let bytes = std::fs::read(path)
        .map_err(|e| ConfigError::new(field, format!("cannot read {}: {e}", path.display())))?;
    parse_signing_key(&bytes)
        .map_err(|r| ConfigError::new(field, format!("{}: {r}", path.display())))
}

/// Parses a signing key from file contents (see [`read_signing_key`]).
pub fn parse_signing_key(bytes: &[u8]) -> Result<[u8; 32], &'static str> {
    let mut key = [0u8; 32];
    if bytes.len() == 32 {
        key.copy_from_slice(bytes);
        return Ok(key);
    }
    let text = std::str::from_utf8(bytes)
        .map_err(|_| "key must be 32 raw bytes or 64 hex digits")?
        .trim();
    if text.len() != 64 {
        return Err("key must be 32 raw bytes or 64 hex digits");
    }
    for (i, k) in key.iter_mut().enumerate() {
        *k = u8::from_str_radix(&text[2 * i..2 * i + 2], 16)
            .map_err(|_| "key must be 32 raw bytes or 64 hex digits")?;
    }
    Ok(key)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> ConfigError {
        FirmwareConfig::from_toml_str(text, None).unwrap_err()
    }

    #[test]
    fn empty_file_is_the_seed_experiment() {
        let c = FirmwareConfig::from_toml_str("", None).unwrap();
        assert_eq!(c.controller.horizon, 20);
        assert_eq!(c.controller.period_s, 0.05);
        assert_eq!(c.controller.q_pose, [5.0; 6]);
        assert_eq!(c.controller.input_upper[0], 0.5);
        assert_eq!(c.vehicle.mass_kg, 0.63);
        // The fallback weight from the SCTR structure is diagonal and positive.
        let d = c.fallback_weight_diag().unwrap();
        assert!(d.iter().all(|x| *x > 0.0));
        assert_eq!(c.reference.position_m, [0.0, 0.0, 0.8]);
    }

    #[test]
    fn a_full_file_round_trips() {
        let c = FirmwareConfig::default();
        let text = toml::to_string(&c).unwrap();
        let back = FirmwareConfig::from_toml_str(&text, None).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn type_errors_name_the_field() {
        let e = err("[vehicle]\nmass_kg = \"heavy\"\n");
        assert_eq!(e.field, "vehicle.mass_kg", "{e}");
        let e = err("[controller]\nq_pose = [1.0, 2.0]\n");
        assert_eq!(e.field, "controller.q_pose", "{e}");
        let e = err("[failsafe]\non_mocap_lost = \"panic\"\n");
        assert_eq!(e.field, "failsafe.on_mocap_lost", "{e}");
        let e = err("[controller]\nsolver = \"newton_spread\"\n");
        assert_eq!(e.field, "controller.solver", "{e}");
    }

    #[test]
    fn the_shipped_file_states_the_offset_free_defaults() {
        // deploy/vehicle.toml writes the observer, tilt, disturbance and integral-action keys
        // out in full; they must be the defaults, so the file documents what runs.
        let text = include_str!("../deploy/vehicle.toml");
        let cfg = FirmwareConfig::from_toml_str(text, None).unwrap();
        let d = FirmwareConfig::default();
        assert_eq!(cfg.observer, d.observer);
        assert_eq!(cfg.failsafe.max_tilt_rad, d.failsafe.max_tilt_rad);
        assert_eq!(cfg.failsafe.tilt_time_s, d.failsafe.tilt_time_s);
        assert_eq!(
            cfg.failsafe.on_disturbance_fault,
            d.failsafe.on_disturbance_fault
        );
        assert_eq!(cfg.fallback.integral_gain, d.fallback.integral_gain);
        assert_eq!(
            cfg.fallback.integral_limit_mps2,
            d.fallback.integral_limit_mps2
        );
        assert_eq!(
            cfg.controller.rate_integral_gain_s2,
            d.controller.rate_integral_gain_s2
        );
        assert_eq!(
            cfg.controller.rate_integral_limit_rad,
            d.controller.rate_integral_limit_rad
        );
        // A bad observer value is refused by its field name.
        let bad = "[observer]\nbandwidth_rad_s = -1.0\n";
        let e = FirmwareConfig::from_toml_str(bad, None).unwrap_err();
        assert!(e.to_string().contains("observer.bandwidth_rad_s"), "{e}");
        let bad = "[observer]\nbandwith_rad_s = 1.0\n";
        let e = FirmwareConfig::from_toml_str(bad, None).unwrap_err();
        assert!(e.to_string().contains("bandwith_rad_s"), "{e}");
    }

    #[test]
    fn solver_names_parse() {
        for (name, kind) in [
            ("flight", SolverKind::Flight),
            ("newton", SolverKind::Newton),
            ("newton-spread", SolverKind::NewtonSpread),
        ] {
            let text = format!("[controller]\nsolver = \"{name}\"\n");
            let c = FirmwareConfig::from_toml_str(&text, None).unwrap();
            assert_eq!(c.controller.solver, kind, "{name}");
            // And back to the same name.
            assert!(toml::to_string(&c)
                .unwrap()
                .contains(&format!("solver = \"{name}\"")));
        }
        // The former name of the flight preset still reads, and is written back as `flight`.
        let c = FirmwareConfig::from_toml_str("[controller]\nsolver = \"lbfgs\"\n", None).unwrap();
        assert_eq!(c.controller.solver, SolverKind::Flight);
        assert!(toml::to_string(&c).unwrap().contains("solver = \"flight\""));
    }

    #[test]
    fn unknown_fields_are_named() {
        let e = err("[controller]\nhorizn = 20\n");
        assert!(e.to_string().contains("horizn"), "{e}");
        assert!(e.field.starts_with("controller"), "{e}");
    }

    /// A complete `[vehicle]` table with one key replaced.
    fn veh(line: &str) -> String {
        let key = line.split('=').next().unwrap().trim();
        let mut t = String::from("[vehicle]\n");
        for l in [
            "mass_kg = 0.63",
            "inertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]",
            "arm_m = 0.11",
            "kappa_m = 0.016",
            "f_max_n = 3.0",
        ] {
            t.push_str(if l.starts_with(key) { line } else { l });
            t.push('\n');
        }
        t
    }

    #[test]
    fn invalid_values_name_the_field() {
        for (text, field) in [
            ("[controller]\nperiod_s = 0.0\n", "controller.period_s"),
            ("[controller]\nhorizon = 17\n", "controller.horizon"),
            ("[controller]\nq_input = [1,1,0,1,1,1]\n", "controller.q_input"),
            (&veh("mass_kg = -1.0"), "vehicle.mass_kg"),
            (&veh("f_max_n = 0.5"), "vehicle.f_max_n"),
            (&veh("inertia_kg_m2 = [1.0, -1.0, 1.0]"), "vehicle.inertia_kg_m2"),
            ("[vehicle]\nmass_kg = 1.0\n", "vehicle"),
            ("[structure]\nclass = \"gtr\"\nbeta = 0.0\ngamma = 0.1\n", "structure.class"),
            ("[structure]\nclass = \"pctr\"\nbeta = 0.3\n", "structure.gamma"),
            ("[failsafe]\nmocap_timeout_s = nan\n", "failsafe.mocap_timeout_s"),
            ("[fallback]\nmocap_hold_s = -0.1\n", "fallback.mocap_hold_s"),
            ("[fallback]\nmocap_hold_s = 2.0\n", "fallback.mocap_hold_s"),
            ("[reference]\nposition_m = [0, 0, 50]\n", "reference.position_m"),
            ("[mavlink]\nheartbeat_hz = 1.0\n", "mavlink.heartbeat_hz"),
            ("[links]\nmocap = \"carrier-pigeon:1\"\n", "links.mocap"),
            ("[security]\nmocap_source = \"not an address\"\n", "security.mocap_source"),
            ("[security]\ngcs_system_ids = []\n", "security.gcs_system_ids"),
            (
                "[[reference.schedule]]\nat_s = 5.0\nposition_m = [0,1,1]\n[[reference.schedule]]\nat_s = 1.0\nposition_m = [0,1,1]\n",
                "reference.schedule.at_s",
            ),
        ] {
            let e = err(text);
            assert_eq!(e.field, field, "{text}: {e}");
            assert!(e.to_string().contains(field));
        }
    }

    #[test]
    fn load_reports_the_file() {
        let dir = std::env::temp_dir().join(format!("fahex-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.toml");
        std::fs::write(&p, "[controller]\nperiod_s = -1\n").unwrap();
        let e = FirmwareConfig::load(&p).unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("bad.toml") && s.contains("controller.period_s"),
            "{s}"
        );
        let sched = dir.join("steps.toml");
        std::fs::write(
            &sched,
            "[[schedule]]\nat_s = 15.0\nposition_m = [0.0, -1.0, 0.8]\n",
        )
        .unwrap();
        let p = dir.join("good.toml");
        std::fs::write(&p, "[reference]\nschedule_file = \"steps.toml\"\n").unwrap();
        let (c, h) = FirmwareConfig::load(&p).unwrap();
        assert_eq!(c.reference.schedule.len(), 1);
        assert_eq!(c.reference.schedule[0].position_m[1], -1.0);
        assert_ne!(h, fnv1a64(b""));
    }

    #[test]
    fn signing_keys_parse_raw_and_hex() {
        let raw: Vec<u8> = (0..32).collect();
        assert_eq!(parse_signing_key(&raw).unwrap().to_vec(), raw);
        let hex: String = raw.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(
            parse_signing_key(format!("{hex}\n").as_bytes())
                .unwrap()
                .to_vec(),
            raw
        );
        assert!(parse_signing_key(b"short").is_err());
        assert!(parse_signing_key(&[b'z'; 64]).is_err());
    }
}
