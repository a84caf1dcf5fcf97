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
use std::path::PathBuf;

use fahex_core::config::schema::{fraction, infinite, non_negative, positive};
use fahex_core::config::{InertiaFile, InputError, StructureFile, VehicleFile, WaypointFile};
use fahex_core::estimator::EstimatorConfig;
use fahex_core::failsafe::FailsafeConfig;
use fahex_core::model::{Structure, Vehicle};
use fahex_core::observer::ObserverConfig;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

mod load;
pub mod reference;
#[cfg(test)]
mod tests;
mod validate;

pub use load::{fnv1a64, parse_signing_key, read_signing_key, RENAMED_KEYS};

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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    /// Prediction horizon N (one of [`SUPPORTED_HORIZONS`]).
    #[schemars(extend("enum" = [10, 20, 30, 40]))]
    pub horizon: usize,
    /// Control period T, s.
    #[schemars(transform = positive)]
    pub period_s: f64,
    /// Diagonal of the pose weight Q_p `[ξ; η]`.
    #[schemars(transform = non_negative)]
    pub q_pose: [f64; 6],
    /// Diagonal of the twist weight Q_v.
    #[schemars(transform = non_negative)]
    pub q_twist: [f64; 6],
    /// Diagonal of the input weight Q_u.
    #[schemars(transform = positive)]
    pub q_input: [f64; 6],
    /// Lower bounds of the Cayley input u⊙ (`-inf` for none).
    #[schemars(transform = infinite, extend("unit" = ["m/s²", "m/s²", "m/s²", "rad/s²", "rad/s²", "rad/s²"]))]
    pub input_lower: [f64; 6],
    /// Upper bounds of the Cayley input u⊙ (`inf` for none).
    #[schemars(transform = infinite, extend("unit" = ["m/s²", "m/s²", "m/s²", "rad/s²", "rad/s²", "rad/s²"]))]
    pub input_upper: [f64; 6],
    /// The NMPC's solver configuration.
    pub solver: SolverKind,
    /// Iteration cap of one solve.
    #[schemars(range(min = 1))]
    pub max_iterations: u32,
    /// Projected-gradient tolerance of one solve.
    #[schemars(transform = positive)]
    pub tolerance: f64,
    /// Share of the period a solve may use before it is stopped (deadline), in (0, 1].
    #[schemars(transform = fraction)]
    pub deadline_fraction: f64,
    /// Time constant of the low-level controller's rate loop, s (0: ideal). The commanded rate
    /// `ω + u_rot·T` is led so that a first-order rate loop reaches the planned rate at the end
    /// of the period: `ω + u_rot·T/(1 − e^(−T/τ))`.
    #[schemars(transform = non_negative)]
    pub rate_time_constant_s: f64,
    /// Integral gain of the low level's rate loop, 1/s² (0: a P loop): the angular observer
    /// replays that integrator ([`fahex_core::observer::RateObserver`]). The default is the
    /// SIL stand-in's.
    #[schemars(transform = non_negative, extend("unit" = "1/s²"))]
    pub rate_integral_gain_s2: f64,
    /// Bound of the low level's rate integrator, rad (the SIL stand-in's by default).
    #[schemars(transform = non_negative)]
    pub rate_integral_limit_rad: f64,
    /// Between control periods the rate setpoint goes again, with the change of the angular
    /// feed-forward since the period, at most this often, Hz (`fahex` protocol with
    /// `observer.angular_feedforward`; 0: once a period). A torque that comes on mid-period
    /// (the legs leaving the floor, a rotor weakening) then reaches the low level within a
    /// gyro sample instead of at the next period. Each extra setpoint is one more
    /// SET_ATTITUDE_TARGET on the low-level link: 100 Hz needs about 6.5 kB/s.
    #[schemars(transform = non_negative, extend("unit" = "Hz"))]
    pub rate_refresh_hz: f64,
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
            rate_refresh_hz: 100.0,
        }
    }
}

/// The analytic fallback (Theorem 4.1 in the hexarotor form (4.14), `M = μ(ΓΓᵀ)⁻¹`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct FallbackConfig {
    /// Ratio μ of the input weight.
    #[schemars(transform = positive)]
    pub mu: f64,
    /// Diagonal of `(ΓΓᵀ)^½` at the special point (docs/design.md gives diag(2.0, 2.0, 2.667,
    /// 60.35, 60.35, 36.77) for the Table 3.2 optimum); none: computed from the structure,
    /// which must then decouple at its special point (SCTR, PCTR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(transform = positive)]
    pub gamma_sqrt_diag: Option<[f64; 6]>,
    /// Without a pose (mocap lost) the fallback levels the body and descends with this
    /// acceleration below hover, m/s².
    #[schemars(transform = non_negative)]
    pub descent_accel_m_s2: f64,
    /// For this long after the mocap timeout the fallback flies on the last pose dead-reckoned
    /// with the gyro rates and the commanded forces (holding position and altitude through a
    /// short gap) before it descends blind, s (0: descend at once). The dead reckoning needs
    /// `estimator.replay_prediction` and ends anyway when latency + timeout + hold exceed the
    /// predictor's 1 s replay.
    #[schemars(range(min = 0, max = 1))]
    pub mocap_hold_s: f64,
    /// Integral action on the position error, `k_i` in 1/s³ (0: none): the fallback holds
    /// position on a vehicle that differs from its model even without the force estimate.
    #[schemars(transform = non_negative, extend("unit" = "1/s³"))]
    pub integral_gain: f64,
    /// Bound of the integral term per world axis, m/s².
    #[schemars(transform = positive)]
    pub integral_limit_m_s2: f64,
}

impl Default for FallbackConfig {
    fn default() -> Self {
        Self {
            mu: 1.0,
            gamma_sqrt_diag: None,
            descent_accel_m_s2: 1.0,
            mocap_hold_s: 0.3,
            integral_gain: 1.0,
            integral_limit_m_s2: 2.0,
        }
    }
}

/// Command limits sent to the low-level controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Largest commanded body rate per axis, rad/s.
    #[schemars(transform = positive)]
    pub max_rate_rad_s: f64,
    /// Lower corner of the box reference positions must stay in, m (world frame, z up); a
    /// reference outside it is rejected.
    pub reference_min_m: [f64; 3],
    /// Upper corner of that box, m.
    pub reference_max_m: [f64; 3],
    /// Largest trajectory velocity per world axis, m/s (a trajectory that needs more is
    /// refused, or stretched with `reference.trajectory_time_scaling`).
    #[schemars(transform = positive)]
    pub max_speed_m_s: f64,
    /// Largest trajectory acceleration per world axis, m/s².
    #[schemars(transform = positive)]
    pub max_accel_m_s2: f64,
    /// Largest trajectory angular acceleration per body axis, rad/s² (its angular velocity is
    /// held to `max_rate_rad_s`).
    #[schemars(transform = positive)]
    pub max_angular_accel_rad_s2: f64,
    /// Share of `f_max` a trajectory must leave free at both ends of every rotor's thrust range
    /// (for the controller to correct errors with).
    #[schemars(range(min = 0, max = 0.5))]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MavlinkConfig {
    /// System id of the vehicle (shared by the companion and the low-level controller).
    #[schemars(range(min = 1))]
    pub system_id: u8,
    /// Component id of the companion (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// Component id of the low-level controller (1 = autopilot).
    pub low_level_component_id: u8,
    /// Heartbeat rate on every link, Hz (at least 2).
    #[schemars(range(min = 2))]
    pub heartbeat_hz: f64,
    /// Telemetry (attitude, position, solver values) rate to the ground stations, Hz.
    #[schemars(transform = positive)]
    pub telemetry_hz: f64,
    /// What the low-level controller understands (docs/px4.md): `"fahex"` (the default) for
    /// body-rate setpoints to a rate loop that arms on command, `"px4"` for an upstream PX4
    /// flown in OFFBOARD mode (attitude + 3-D thrust setpoints, mocap forwarded as ODOMETRY).
    pub low_level_protocol: LowLevelProtocol,
}

/// The low-level controller's protocol ([`MavlinkConfig::low_level_protocol`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum LowLevelProtocol {
    /// SET_ATTITUDE_TARGET as body rates + `thrust_body`, arming by COMPONENT_ARM_DISARM.
    #[default]
    Fahex,
    /// PX4's OFFBOARD protocol.
    Px4,
}

/// Settings of the PX4 protocol (used when `mavlink.low_level_protocol = "px4"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Px4Config {
    /// PX4's attitude gains `MC_ROLL_P`, `MC_PITCH_P`, `MC_YAW_P`, 1/s (body x, y, z): the
    /// attitude setpoint leads the estimate by `ω_cmd / gain` per axis, so that PX4's
    /// attitude loop asks its rate loop for the commanded body rate.
    #[schemars(transform = positive)]
    pub attitude_gain_per_s: [f64; 3],
    /// Rate of the mocap poses forwarded to PX4 as ODOMETRY, Hz (PX4 fuses 30 to 50 Hz well).
    #[schemars(range(min = 30))]
    pub odometry_hz: f64,
    /// Standard deviation of the forwarded position, m (ODOMETRY's pose covariance).
    #[schemars(transform = positive)]
    pub position_std_m: f64,
    /// Standard deviation of the forwarded attitude, rad.
    #[schemars(transform = positive)]
    pub attitude_std_rad: f64,
    /// Setpoints stream at least this long before OFFBOARD is requested, s (PX4 wants 1 s).
    #[schemars(range(min = 1))]
    pub proof_of_life_s: f64,
    /// A request PX4 has not carried out (mode switch, arming) is sent again after this, s.
    #[schemars(transform = positive)]
    pub resend_s: f64,
    /// The body force a normalised `thrust_body` of 1 stands for on every axis, N; 0: PX4's
    /// pseudo-inverse allocation's for the configured structure, per axis (docs/px4.md).
    #[schemars(transform = non_negative)]
    pub thrust_scale_n: f64,
}

impl Default for Px4Config {
    fn default() -> Self {
        Self {
            attitude_gain_per_s: [12.0, 12.0, 4.0],
            odometry_hz: 50.0,
            position_std_m: 0.005,
            attitude_std_rad: 0.01,
            proof_of_life_s: 1.0,
            resend_s: 0.25,
            thrust_scale_n: 0.0,
        }
    }
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 191,
            low_level_component_id: 1,
            heartbeat_hz: 2.0,
            telemetry_hz: 20.0,
            low_level_protocol: LowLevelProtocol::Fahex,
        }
    }
}

/// What the firmware presents to ground stations (QGroundControl, MAVSDK, MAVProxy): its
/// identity, the lab's place on the globe, and the take-off and landing manoeuvres
/// (docs/ground-station.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct GroundStationConfig {
    /// Component id of the vehicle on the ground-station links (1 = MAV_COMP_ID_AUTOPILOT1);
    /// the low-level link keeps `mavlink.component_id`.
    #[schemars(range(min = 1))]
    pub component_id: u8,
    /// Latitude of the world origin (x north, y west, z up), WGS-84 degrees: HOME_POSITION,
    /// GPS_GLOBAL_ORIGIN and GLOBAL_POSITION_INT place the lab with it.
    #[schemars(range(min = -89, max = 89))]
    pub origin_lat_deg: f64,
    /// Longitude of the world origin, WGS-84 degrees.
    #[schemars(range(min = -180, max = 180))]
    pub origin_lon_deg: f64,
    /// Altitude of the world origin above mean sea level, m.
    #[schemars(range(min = -1e5, max = 1e5))]
    pub origin_alt_m: f64,
    /// Height (world z) NAV_TAKEOFF climbs to when it names none, m.
    pub takeoff_height_m: f64,
    /// Descent speed of NAV_LAND, m/s.
    #[schemars(transform = positive)]
    pub land_speed_m_s: f64,
    /// Touchdown: within this height above the arming height, m, ...
    #[schemars(transform = positive)]
    pub touchdown_height_m: f64,
    /// ... and slower than this, m/s, ...
    #[schemars(transform = positive)]
    pub touchdown_speed_m_s: f64,
    /// ... for this long, s: then the vehicle has landed and disarms.
    #[schemars(transform = non_negative)]
    pub touchdown_time_s: f64,
    /// Rate of SYS_STATUS and EXTENDED_SYS_STATE, Hz (HOME_POSITION and GPS_GLOBAL_ORIGIN at a
    /// quarter of it); the pose messages go at `mavlink.telemetry_hz`.
    #[schemars(transform = positive)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LinksConfig {
    /// The low-level controller's link (`serial:/dev/ttyACM0:921600`, `udpout:HOST:PORT`, …;
    /// `--autopilot`).
    pub autopilot: String,
    /// Where motion-capture poses arrive (`udpin:0.0.0.0:14551`; `--mocap`).
    pub mocap: String,
    /// Ground-station links, one endpoint each (`--gcs`, repeatable).
    pub gcs: Vec<String>,
    /// The flight log's file (docs/firmware.md); none: no log (`--log`).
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
    /// The mocap and gyro estimator ([`fahex_core::estimator`]).
    pub estimator: EstimatorConfig,
    /// The force observer of offset-free flight ([`fahex_core::observer`]).
    pub observer: ObserverConfig,
    /// Failsafe timeouts and actions ([`fahex_core::failsafe`], docs/design.md, "Safety
    /// behaviour").
    pub failsafe: FailsafeConfig,
    pub fallback: FallbackConfig,
    pub limits: LimitsConfig,
    pub reference: ReferenceConfig,
    pub mavlink: MavlinkConfig,
    /// The PX4 protocol's settings.
    pub px4: Px4Config,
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
            estimator: EstimatorConfig::default(),
            observer: ObserverConfig::default(),
            failsafe: FailsafeConfig::default(),
            fallback: FallbackConfig::default(),
            limits: LimitsConfig::default(),
            reference: ReferenceConfig::default(),
            mavlink: MavlinkConfig::default(),
            px4: Px4Config::default(),
            ground_station: GroundStationConfig::default(),
            links: LinksConfig::default(),
            security: SecurityConfig::default(),
        }
    }
}

/// The declaration of every setting: the JSON Schema of [`FirmwareConfig`] (types, doc
/// comments, ranges, units and the defaults of this file), built once. Validation checks each
/// value against it, the parameter table takes units from it, and `fahex-firmware
/// --print-config-schema` / `--print-config-reference` print it (docs/configuration.md).
pub fn schema() -> &'static serde_json::Value {
    static SCHEMA: std::sync::OnceLock<serde_json::Value> = std::sync::OnceLock::new();
    SCHEMA.get_or_init(|| {
        let defaults = toml::Value::try_from(FirmwareConfig::default())
            .unwrap_or_else(|_| toml::Value::Table(toml::map::Map::new()));
        fahex_core::config::schema::declared::<FirmwareConfig>(&defaults)
    })
}

impl FirmwareConfig {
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

    /// The estimator settings of the core.
    pub fn estimator_config(&self) -> EstimatorConfig {
        EstimatorConfig {
            mocap_timeout_s: self.failsafe.mocap_timeout_s,
            ..self.estimator
        }
    }

    /// The time the low level may take to confirm an arming, s: with PX4 at least the proof of
    /// life plus 2 s, since PX4 arms only after OFFBOARD and reports both in 1 Hz heartbeats.
    pub fn arm_confirm_timeout_s(&self) -> f64 {
        match self.mavlink.low_level_protocol {
            LowLevelProtocol::Fahex => self.failsafe.arm_confirm_timeout_s,
            LowLevelProtocol::Px4 => self
                .failsafe
                .arm_confirm_timeout_s
                .max(self.px4.proof_of_life_s + 2.0),
        }
    }

    /// The failsafe settings in force: the file's, with the arm confirmation time at least
    /// PX4's proof of life + 2 s with the PX4 protocol.
    pub fn failsafe_config(&self) -> FailsafeConfig {
        FailsafeConfig {
            arm_confirm_timeout_s: self.arm_confirm_timeout_s(),
            ..self.failsafe
        }
    }
}
