//! Estimation of the force the model does not know (offset-free flight).
//!
//! A real vehicle is never its model: a payload or a battery swap changes the mass, the rotors'
//! thrust coefficients differ, wind pushes. All of these show up as an acceleration the
//! controller did not ask for. This observer estimates it in the **world frame** (z up), per
//! axis, from the motion-capture position and the commanded specific force:
//!
//! ```text
//!   ṗ = v,   v̇ = a_cmd + d,   ḋ = 0,     a_cmd = R·F_cmd/m − (0, 0, G)
//! ```
//!
//! where `F_cmd/m` is the body force the companion commanded divided by the model's mass, and
//! `d` (m/s²) is the unmodelled acceleration: `m·d` is the external force, with the mass
//! error folded in. The controllers then predict with `v̇ = a_cmd + d̂` (the NMPC through its
//! gravity term, the fallback through its gravity compensation), so their steady state sits on
//! the reference whatever constant force acts.
//!
//! The observer runs at the mocap samples' **capture** times (the samples are late by the mocap
//! latency; the flight loop feeds the commands that were in force then), as a discrete
//! estimator `x̂ = x̄ + K(p_meas − p̄)` with `x̄ = F x̂⁻ + B a_cmd` over the sample interval `h`.
//! Its gain `K` places all three poles of the error dynamics `(I − KC)F` at `z = e^{−ω h}`:
//! the estimation error decays like a third-order system with a triple pole at `−ω`
//! ([`ObserverConfig::bandwidth_rad_s`]), whatever the sampling interval. After a step in the
//! force, `d̂` settles in about `6.3/ω` (to 2 %). While [frozen](ForceObserver::set_frozen)
//! (disarmed), `d̂` is held and the position and velocity track the samples with a double pole
//! at `−ω`. On the ground after arming (below the lift-off height), the floor's reaction is not
//! a disturbance: the estimate is held, except that a vehicle resting on its legs that does not
//! lift although its command says it should is heavier than its model, and the vertical
//! estimate ramps down ([`ObserverConfig::takeoff_ramp_m_s3`]) until it does; and that off its
//! legs (above [`ObserverConfig::resting_height_m`]) the horizontal estimate already follows the
//! samples, since a wind that no friction holds any more blows the climbing vehicle away.
//!
//! An estimate beyond [`ObserverConfig::max_accel_m_s2`] is not a disturbance but a fault (a
//! failed rotor, a collision, a wrong model): the estimate is clamped to that bound and
//! [`ForceObserver::fault`] is raised until the next reset. Non-finite or out-of-order inputs
//! are rejected and counted and leave the state unchanged.
//!
//! The pieces: [`ForceObserver`] (mocap, this page), [`ImuForce`] (the accelerometer's fast
//! part), [`RateObserver`] (the torque the low level does not absorb) and
//! [`RotorEfficiency`] (the rotors' thrust efficiencies that would explain the rest).

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

mod force;
mod imu;
mod rate;
mod rotor;
#[cfg(test)]
mod tests;

pub use force::ForceObserver;
pub use imu::ImuForce;
pub use rate::{RateObserver, IMPACT_RAD_S};
pub use rotor::RotorEfficiency;

/// How far the prediction must be above a resting vehicle before the take-off ramp runs, m
/// (the rotors' lag behind the command at spin-up stays below it).
pub const RAMP_MARGIN_M: f64 = 0.003;

/// Accelerometer samples in a row above [`ObserverConfig::liftoff_accel_m_s2`] that make a
/// lift-off.
pub const LIFTOFF_SAMPLES: u32 = 3;

/// How long after a lift-off seen by the accelerometer the mocap samples may still show the
/// vehicle resting before that is taken for a false alarm and the take-off ramp resumes, s
/// ([`ForceObserver::lift_seen`]).
pub const LIFT_CONFIRM_S: f64 = 0.5;

/// Settings of the [`ForceObserver`]. Field names carry their units.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "config",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema),
    serde(deny_unknown_fields, default)
)]
pub struct ObserverConfig {
    /// Whether the estimate is used (false: it stays zero, as without an observer).
    pub enabled: bool,
    /// `ω`: the estimation error's triple pole, rad/s. The bandwidth of `d̂`.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub bandwidth_rad_s: f64,
    /// Largest credible `|d̂|`, m/s²; beyond it the estimate is a fault.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub max_accel_m_s2: f64,
    /// Gap between samples beyond which the position restarts from the sample, s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub max_gap_s: f64,
    /// Below this height above the ground altitude (the altitude at arming) the vehicle is
    /// on the ground and the estimate is held, m.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::non_negative))]
    pub liftoff_height_m: f64,
    /// Below this height above the ground altitude the vehicle rests on its legs, m: there,
    /// while it does not rise although commanded to, the vertical estimate ramps down (a
    /// heavier vehicle than the model lifts), and the angular estimate is held.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::non_negative))]
    pub resting_height_m: f64,
    /// The rate of that ramp, m/s³. The vehicle is seen to lift only a mocap latency and the
    /// rotors' spin-up after it does, so the ramp overshoots by about its rate times that
    /// (0.2 s): a slower ramp lifts a heavier vehicle more gently.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub takeoff_ramp_m_s3: f64,
    /// The lift-off seen by the accelerometer, m/s²: while the vehicle rests after arming, a
    /// world-vertical specific force this far above G, in [`LIFTOFF_SAMPLES`] accelerometer
    /// samples in a row, means the floor no longer carries it and stops the take-off ramp
    /// ([`ForceObserver::lift_seen`]). Above the accelerometer's noise with the rotors spinning.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub liftoff_accel_m_s2: f64,
    /// Whether the accelerometer ([`ImuForce`]) carries the fast part of the estimate when the
    /// low level streams it.
    pub imu_enabled: bool,
    /// Time constant of the accelerometer term's low-pass, s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub imu_time_constant_s: f64,
    /// With the accelerometer term in use, the mocap estimate only tracks what it misses (its
    /// bias): `ω` is then this, rad/s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub imu_bias_bandwidth_rad_s: f64,
    /// Whether the angular estimate ([`RateObserver`]) is taken off the rate commands (it is
    /// estimated, reported and logged either way).
    pub angular_feedforward: bool,
    /// The angular estimate's double pole ([`RateObserver`]), rad/s.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub angular_bandwidth_rad_s: f64,
    /// Largest credible unmodelled angular acceleration, rad/s² (clamped beyond). The default
    /// 200 covers one rotor of the default vehicle lost at full thrust (3 N on a 0.11 m arm over
    /// 0.0025 kg·m²: 132 rad/s²), so that a dead rotor's signature reaches the rotor monitor
    /// ([`crate::failure::RotorMonitor`]) whole.
    #[cfg_attr(feature = "config", schemars(transform = crate::config::schema::positive))]
    pub max_angular_accel_rad_s2: f64,
    /// Whether the controllers take the translational velocity from this observer (the
    /// model-based estimate at the capture time, [`ForceObserver::velocity`]) while it is
    /// airborne and tracking, instead of the estimator's differenced and low-passed mocap poses.
    /// Differencing 2 mm of position noise at 100 Hz gives about 0.1 m/s of velocity noise,
    /// which the latency prediction turns into about 15 mm of position noise; the observer's
    /// velocity is filtered at its bandwidth and carries the accelerometer's or the command's
    /// information instead.
    pub velocity_estimate: bool,
}

impl Default for ObserverConfig {
    /// `ω` = 4 rad/s (settles in about 1.6 s), faults beyond G/2, restart after 0.5 s,
    /// on the ground below 5 cm.
    fn default() -> Self {
        Self {
            enabled: true,
            bandwidth_rad_s: 4.0,
            max_accel_m_s2: 4.9,
            max_gap_s: 0.5,
            liftoff_height_m: 0.05,
            resting_height_m: 0.01,
            takeoff_ramp_m_s3: 1.5,
            liftoff_accel_m_s2: 0.2,
            imu_enabled: true,
            imu_time_constant_s: 0.05,
            imu_bias_bandwidth_rad_s: 4.0,
            angular_feedforward: true,
            angular_bandwidth_rad_s: 30.0,
            max_angular_accel_rad_s2: 200.0,
            velocity_estimate: true,
        }
    }
}

impl ObserverConfig {
    /// The first field out of its range (finite and positive; the lift-off height may be 0),
    /// by name.
    pub fn invalid_field(&self) -> Option<&'static str> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(self.bandwidth_rad_s) {
            Some("bandwidth_rad_s")
        } else if !positive(self.max_accel_m_s2) {
            Some("max_accel_m_s2")
        } else if !positive(self.max_gap_s) {
            Some("max_gap_s")
        } else if !(self.liftoff_height_m.is_finite() && self.liftoff_height_m >= 0.0) {
            Some("liftoff_height_m")
        } else if !(self.resting_height_m.is_finite()
            && self.resting_height_m >= 0.0
            && self.resting_height_m <= self.liftoff_height_m)
        {
            Some("resting_height_m")
        } else if !positive(self.takeoff_ramp_m_s3) {
            Some("takeoff_ramp_m_s3")
        } else if !positive(self.liftoff_accel_m_s2) {
            Some("liftoff_accel_m_s2")
        } else if !positive(self.imu_time_constant_s) {
            Some("imu_time_constant_s")
        } else if !positive(self.imu_bias_bandwidth_rad_s) {
            Some("imu_bias_bandwidth_rad_s")
        } else if !positive(self.angular_bandwidth_rad_s) {
            Some("angular_bandwidth_rad_s")
        } else if !positive(self.max_angular_accel_rad_s2) {
            Some("max_angular_accel_rad_s2")
        } else {
            None
        }
    }
}

/// Why an observer input was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObserverReject {
    /// A value was NaN or infinite.
    NonFinite,
    /// The time stamp did not increase.
    OutOfOrder,
}

/// What the observer is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObserverStatus {
    /// No sample since the last reset.
    Idle,
    /// Tracking position and velocity with the estimate held (on the ground).
    Frozen,
    /// Estimating.
    Tracking,
}

/// Error-dynamics gains for one sample interval `h`: the three-state gain (estimating) or the
/// two-state one (frozen), both with every pole at `λ = e^{−ωh}`.
///
/// Ackermann's formula for the current estimator: `K = φ(F)·[CF; CF²; CF³]⁻¹·e₃` with
/// `φ(z) = (z − λ)³` (and its two-state analogue).
pub fn gains(h: f64, omega: f64) -> Option<(Vector3<f64>, Vector2<f64>)> {
    let lambda = libm::exp(-omega * h);
    let f = Matrix3::new(1.0, h, 0.5 * h * h, 0.0, 1.0, h, 0.0, 0.0, 1.0);
    let c = |m: &Matrix3<f64>| m.row(0).into_owned();
    let f2 = f * f;
    let f3 = f2 * f;
    let obs = Matrix3::from_rows(&[c(&f), c(&f2), c(&f3)]);
    let li = Matrix3::identity() * lambda;
    let phi = (f - li) * (f - li) * (f - li);
    let k3 = phi * obs.try_inverse()? * Vector3::new(0.0, 0.0, 1.0);
    let g = Matrix2::new(1.0, h, 0.0, 1.0);
    let obs2 = Matrix2::new(1.0, h, 1.0, 2.0 * h);
    let l2 = Matrix2::identity() * lambda;
    let k2 = (g - l2) * (g - l2) * obs2.try_inverse()? * Vector2::new(0.0, 1.0);
    (k3.iter().chain(k2.iter()).all(|x| x.is_finite())).then_some((k3, k2))
}

/// Counters of rejected inputs and restarts, for telemetry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ObserverCounters {
    pub non_finite: u32,
    pub out_of_order: u32,
    /// Samples after a gap longer than `max_gap_s`.
    pub restarts: u32,
    /// Samples whose unclamped estimate exceeded `max_accel_m_s2`.
    pub beyond_limit: u32,
    /// Gyro samples taken for an impact and kept out of the angular estimate
    /// ([`RateObserver::update`]).
    pub impacts: u32,
}

impl ObserverCounters {
    /// Samples refused: non-finite, out of order, or taken for an impact.
    pub fn rejected(&self) -> u32 {
        self.non_finite
            .saturating_add(self.out_of_order)
            .saturating_add(self.impacts)
    }
}

/// Gains `K` of a two-state current estimator for `F` with measurement `C = [1, 0]`, both poles
/// of `(I − KC)F` at `λ` (Ackermann: `K = (F − λI)²·[CF; CF²]⁻¹·e₂`).
pub(crate) fn gains2(f: &Matrix2<f64>, lambda: f64) -> Option<Vector2<f64>> {
    let cf = f.row(0).into_owned();
    let cf2 = (f * f).row(0).into_owned();
    let obs = Matrix2::from_rows(&[cf, cf2]);
    let l = f - Matrix2::identity() * lambda;
    let k = l * l * obs.try_inverse()? * Vector2::new(0.0, 1.0);
    k.iter().all(|x| x.is_finite()).then_some(k)
}

/// The mass that would explain a vertical estimate `d_z` (m/s²) at the commanded vertical
/// specific force `a_z` (m/s², `(R·F_cmd/m)_z`, about G at hover), for a model of mass
/// `mass_kg`: the thrust `m·a_z` accelerates the true mass by `a_z + d_z`. `None` when that is
/// not positive and finite.
pub fn equivalent_mass(mass_kg: f64, a_z: f64, d_z: f64) -> Option<f64> {
    let m = mass_kg * a_z / (a_z + d_z);
    (m.is_finite() && m > 0.0).then_some(m)
}
