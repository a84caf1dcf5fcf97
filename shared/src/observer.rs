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
//! estimate ramps down ([`ObserverConfig::takeoff_ramp_mps3`]) until it does; and that off its
//! legs (above [`ObserverConfig::resting_height_m`]) the horizontal estimate already follows the
//! samples, since a wind that no friction holds any more blows the climbing vehicle away.
//!
//! An estimate beyond [`ObserverConfig::max_accel_mps2`] is not a disturbance but a fault (a
//! failed rotor, a collision, a wrong model): the estimate is clamped to that bound and
//! [`ForceObserver::fault`] is raised until the next reset. Non-finite or out-of-order inputs
//! are rejected and counted and leave the state unchanged.

use nalgebra::{Matrix2, Matrix3, Matrix6, Vector2, Vector3, Vector6};

use crate::alloc::Allocator;

/// How far the prediction must be above a resting vehicle before the take-off ramp runs, m
/// (the rotors' lag behind the command at spin-up stays below it).
pub const RAMP_MARGIN_M: f64 = 0.003;

/// Settings of the [`ForceObserver`]. Field names carry their units.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "config",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields, default)
)]
pub struct ObserverConfig {
    /// Whether the estimate is used (false: it stays zero, as without an observer).
    pub enabled: bool,
    /// `ω`: the estimation error's triple pole, rad/s. The bandwidth of `d̂`.
    pub bandwidth_rad_s: f64,
    /// Largest credible `|d̂|`, m/s²; beyond it the estimate is a fault.
    pub max_accel_mps2: f64,
    /// Gap between samples beyond which the position restarts from the sample, s.
    pub max_gap_s: f64,
    /// Below this height above the ground altitude (the altitude at arming) the vehicle is
    /// on the ground and the estimate is held, m.
    pub liftoff_height_m: f64,
    /// Below this height above the ground altitude the vehicle rests on its legs, m: there,
    /// while it does not rise although commanded to, the vertical estimate ramps down (a
    /// heavier vehicle than the model lifts), and the angular estimate is held.
    pub resting_height_m: f64,
    /// The rate of that ramp, m/s³.
    pub takeoff_ramp_mps3: f64,
    /// Whether the accelerometer ([`ImuForce`]) carries the fast part of the estimate when the
    /// low level streams it.
    pub imu_enabled: bool,
    /// Time constant of the accelerometer term's low-pass, s.
    pub imu_time_constant_s: f64,
    /// With the accelerometer term in use, the mocap estimate only tracks what it misses (its
    /// bias): `ω` is then this, rad/s.
    pub imu_bias_bandwidth_rad_s: f64,
    /// Whether the angular estimate ([`RateObserver`]) is taken off the rate commands (it is
    /// estimated, reported and logged either way).
    pub angular_feedforward: bool,
    /// The angular estimate's double pole ([`RateObserver`]), rad/s.
    pub angular_bandwidth_rad_s: f64,
    /// Largest credible unmodelled angular acceleration, rad/s² (clamped beyond).
    pub max_angular_accel_rad_s2: f64,
}

impl Default for ObserverConfig {
    /// `ω` = 4 rad/s (settles in about 1.6 s), faults beyond G/2, restart after 0.5 s,
    /// on the ground below 5 cm.
    fn default() -> Self {
        Self {
            enabled: true,
            bandwidth_rad_s: 4.0,
            max_accel_mps2: 4.9,
            max_gap_s: 0.5,
            liftoff_height_m: 0.05,
            resting_height_m: 0.01,
            takeoff_ramp_mps3: 2.0,
            imu_enabled: true,
            imu_time_constant_s: 0.05,
            imu_bias_bandwidth_rad_s: 2.0,
            angular_feedforward: true,
            angular_bandwidth_rad_s: 30.0,
            max_angular_accel_rad_s2: 60.0,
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
        } else if !positive(self.max_accel_mps2) {
            Some("max_accel_mps2")
        } else if !positive(self.max_gap_s) {
            Some("max_gap_s")
        } else if !(self.liftoff_height_m.is_finite() && self.liftoff_height_m >= 0.0) {
            Some("liftoff_height_m")
        } else if !(self.resting_height_m.is_finite()
            && self.resting_height_m >= 0.0
            && self.resting_height_m <= self.liftoff_height_m)
        {
            Some("resting_height_m")
        } else if !positive(self.takeoff_ramp_mps3) {
            Some("takeoff_ramp_mps3")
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
    /// Samples whose unclamped estimate exceeded `max_accel_mps2`.
    pub beyond_limit: u32,
}

/// The world-frame force observer. Plain data, no heap.
#[derive(Debug, Clone)]
pub struct ForceObserver {
    cfg: ObserverConfig,
    last_t: Option<f64>,
    p: Vector3<f64>,
    v: Vector3<f64>,
    d: Vector3<f64>,
    frozen: bool,
    /// `ω` in use, rad/s.
    omega: f64,
    /// Altitude of the ground (at arming), m; `None`: no ground rule.
    ground_z: Option<f64>,
    fault: bool,
    counters: ObserverCounters,
}

impl ForceObserver {
    /// An idle observer. An invalid configuration ([`ObserverConfig::invalid_field`]) is
    /// replaced by the default.
    pub fn new(cfg: ObserverConfig) -> Self {
        Self {
            cfg: if cfg.invalid_field().is_none() {
                cfg
            } else {
                ObserverConfig::default()
            },
            ground_z: None,
            omega: if cfg.invalid_field().is_none() {
                cfg.bandwidth_rad_s
            } else {
                ObserverConfig::default().bandwidth_rad_s
            },
            last_t: None,
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            d: Vector3::zeros(),
            frozen: true,
            fault: false,
            counters: ObserverCounters::default(),
        }
    }

    pub fn config(&self) -> &ObserverConfig {
        &self.cfg
    }

    /// Forgets everything (at arming): no sample, `d̂ = 0`, no fault, frozen; with
    /// `ground_z` (the altitude at arming, m) the estimate is also held whenever a sample is
    /// less than `liftoff_height_m` above it.
    pub fn reset(&mut self, ground_z: Option<f64>) {
        self.ground_z = ground_z.filter(|z| z.is_finite());
        self.last_t = None;
        self.p = Vector3::zeros();
        self.v = Vector3::zeros();
        self.d = Vector3::zeros();
        self.frozen = true;
        self.fault = false;
    }

    /// Uses `ω` = `imu_bias_bandwidth_rad_s` (with the accelerometer term) or
    /// `bandwidth_rad_s` (without).
    pub fn set_imu_mode(&mut self, on: bool) {
        self.omega = if on {
            self.cfg.imu_bias_bandwidth_rad_s
        } else {
            self.cfg.bandwidth_rad_s
        };
    }

    /// Holds `d̂` (disarmed, on the ground) or lets it follow the samples (still held below
    /// the lift-off height).
    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// Whether a sample at altitude `z` (m) is on the ground.
    fn on_ground(&self, z: f64) -> bool {
        self.ground_z
            .is_some_and(|g| z - g < self.cfg.liftoff_height_m)
    }

    /// Whether altitude `z` (m) is resting on the legs (below `resting_height_m` above the
    /// ground altitude; true when no ground altitude is known).
    pub fn resting(&self, z: f64) -> bool {
        self.ground_z
            .is_none_or(|g| z - g < self.cfg.resting_height_m)
    }

    pub fn status(&self) -> ObserverStatus {
        let held = self.frozen || self.on_ground(self.p.z);
        match (self.last_t, held) {
            (None, _) => ObserverStatus::Idle,
            (Some(_), true) => ObserverStatus::Frozen,
            (Some(_), false) => ObserverStatus::Tracking,
        }
    }

    /// `d̂`: the unmodelled acceleration, world frame, m/s², never beyond `max_accel_mps2`
    /// (zero when the observer is disabled).
    pub fn accel(&self) -> Vector3<f64> {
        if self.cfg.enabled {
            self.d
        } else {
            Vector3::zeros()
        }
    }

    /// The observer's filtered world velocity at the last sample's capture time, m/s.
    pub fn velocity(&self) -> Vector3<f64> {
        self.v
    }

    /// Adds `delta` (world, m/s²) to the estimate, e.g. when part of it moves to another
    /// source ([`ImuForce`]) so that the sum stays continuous. Non-finite deltas are ignored.
    pub fn shift(&mut self, delta: &Vector3<f64>) {
        if delta.iter().all(|x| x.is_finite()) {
            self.d += delta;
        }
    }

    /// Whether an estimate beyond `max_accel_mps2` was seen since the last reset (never when
    /// disabled).
    pub fn fault(&self) -> bool {
        self.fault
    }

    pub fn counters(&self) -> ObserverCounters {
        self.counters
    }

    /// One mocap position `p_m` (world, m) captured at `t_s`, with `a_cmd` the mean commanded
    /// world acceleration `R·F_cmd/m − (0, 0, G)` (m/s²) since the previous sample.
    pub fn update(
        &mut self,
        t_s: f64,
        p_m: &Vector3<f64>,
        a_cmd: &Vector3<f64>,
    ) -> Result<(), ObserverReject> {
        let finite = t_s.is_finite() && p_m.iter().chain(a_cmd.iter()).all(|x| x.is_finite());
        if !finite {
            self.counters.non_finite = self.counters.non_finite.saturating_add(1);
            return Err(ObserverReject::NonFinite);
        }
        let Some(t0) = self.last_t else {
            self.last_t = Some(t_s);
            self.p = *p_m;
            self.v = Vector3::zeros();
            return Ok(());
        };
        let h = t_s - t0;
        if h.is_nan() || h <= 0.0 {
            self.counters.out_of_order = self.counters.out_of_order.saturating_add(1);
            return Err(ObserverReject::OutOfOrder);
        }
        self.last_t = Some(t_s);
        if h > self.cfg.max_gap_s {
            // Too long to bridge: restart the position, keep the velocity and the estimate.
            self.counters.restarts = self.counters.restarts.saturating_add(1);
            self.p = *p_m;
            return Ok(());
        }
        let Some((k3, k2)) = gains(h, self.omega) else {
            self.p = *p_m;
            return Ok(());
        };
        // Prediction over h with the command and the estimate held.
        let acc = a_cmd + self.d;
        let p_bar = self.p + self.v * h + acc * (0.5 * h * h);
        let v_bar = self.v + acc * h;
        let r = p_m - p_bar;
        let (p, v, d) = if self.frozen {
            (p_bar + r * k2[0], v_bar + r * k2[1], self.d)
        } else if self.on_ground(p_m.z) {
            // The floor can only push up: a vehicle that does not rise although the command
            // says it should (the prediction is above the sample) is heavier than its model,
            // and the vertical estimate ramps down until it lifts; one resting on the floor at
            // less than hover thrust is not pushed up, nor sideways by friction (held).
            let resting = self.resting(p_m.z);
            let dz = if r.z < -RAMP_MARGIN_M && resting {
                self.d.z - self.cfg.takeoff_ramp_mps3 * h
            } else {
                self.d.z
            };
            // Off its legs (above the resting height), nothing holds it sideways any more:
            // the horizontal estimate follows the samples; the vertical waits for lift-off
            // (ground effect and the floor's cushion are no disturbance to learn).
            let d = if resting {
                Vector3::new(self.d.x, self.d.y, dz)
            } else {
                let t = self.d + r * k3[2];
                Vector3::new(t.x, t.y, dz)
            };
            (p_bar + r * k3[0], v_bar + r * k3[1], d)
        } else {
            (p_bar + r * k3[0], v_bar + r * k3[1], self.d + r * k3[2])
        };
        if !(p
            .iter()
            .chain(v.iter())
            .chain(d.iter())
            .all(|x| x.is_finite()))
        {
            self.counters.non_finite = self.counters.non_finite.saturating_add(1);
            return Err(ObserverReject::NonFinite);
        }
        self.p = p;
        self.v = v;
        let n = d.norm();
        if n > self.cfg.max_accel_mps2 {
            self.fault |= self.cfg.enabled;
            self.counters.beyond_limit = self.counters.beyond_limit.saturating_add(1);
            self.d = d * (self.cfg.max_accel_mps2 / n);
        } else {
            self.d = d;
        }
        Ok(())
    }
}

/// The fast part of the force estimate, from the low level's accelerometer.
///
/// The accelerometer measures the specific force of the real vehicle, `f = (F + F_ext)/m_true`
/// (body, m/s²), without the motion capture's latency; the commanded specific force is
/// `F_cmd/m`. Their difference, rotated to the world frame, is the unmodelled acceleration
/// itself: `d = R(f − F_cmd/m)`. It is low-passed here (time constant
/// [`ObserverConfig::imu_time_constant_s`], which also smooths the rotors' lag behind each
/// new command), in the body frame. An accelerometer bias would pass into it unchecked, so the
/// flight loop lets the [`ForceObserver`] estimate what remains from the mocap positions, with
/// the measured acceleration as its input.
#[derive(Debug, Clone)]
pub struct ImuForce {
    tau_s: f64,
    last_t: Option<f64>,
    value: Vector3<f64>,
}

impl ImuForce {
    pub fn new(cfg: &ObserverConfig) -> Self {
        Self {
            tau_s: if cfg.imu_time_constant_s > 0.0 && cfg.imu_time_constant_s.is_finite() {
                cfg.imu_time_constant_s
            } else {
                0.05
            },
            last_t: None,
            value: Vector3::zeros(),
        }
    }

    /// Forgets the filter state.
    pub fn reset(&mut self) {
        self.last_t = None;
        self.value = Vector3::zeros();
    }

    /// The filtered `f − F_cmd/m`, body frame, m/s².
    pub fn value(&self) -> Vector3<f64> {
        self.value
    }

    /// Time of the last sample taken, s.
    pub fn last_time(&self) -> Option<f64> {
        self.last_t
    }

    /// An accelerometer sample `measured` (body specific force, m/s²) at `t_s` with the
    /// commanded specific force `commanded` in force then.
    pub fn update(
        &mut self,
        t_s: f64,
        measured: &Vector3<f64>,
        commanded: &Vector3<f64>,
    ) -> Result<(), ObserverReject> {
        let x = measured - commanded;
        if !t_s.is_finite() || !x.iter().all(|c| c.is_finite()) {
            return Err(ObserverReject::NonFinite);
        }
        match self.last_t {
            None => self.value = x,
            Some(t0) if t_s <= t0 => return Err(ObserverReject::OutOfOrder),
            Some(t0) => {
                let a = 1.0 - libm::exp(-(t_s - t0) / self.tau_s);
                self.value += (x - self.value) * a;
            }
        }
        self.last_t = Some(t_s);
        Ok(())
    }
}

/// Gains `K` of a two-state current estimator for `F` with measurement `C = [1, 0]`, both poles
/// of `(I − KC)F` at `λ` (Ackermann: `K = (F − λI)²·[CF; CF²]⁻¹·e₂`).
fn gains2(f: &Matrix2<f64>, lambda: f64) -> Option<Vector2<f64>> {
    let cf = f.row(0).into_owned();
    let cf2 = (f * f).row(0).into_owned();
    let obs = Matrix2::from_rows(&[cf, cf2]);
    let l = f - Matrix2::identity() * lambda;
    let k = l * l * obs.try_inverse()? * Vector2::new(0.0, 1.0);
    k.iter().all(|x| x.is_finite()).then_some(k)
}

/// The unmodelled angular acceleration, body frame (rad/s²), from the low-level's gyro rates.
///
/// The firmware commands body rates; the low-level's rate loop is modelled as a PI loop,
/// `ω̇ = (ω_cmd − ω)/τ + k_i I + d_α`, `İ = ω_cmd − ω` per axis (`τ` the controller's
/// `rate_time_constant_s`, `k_i` and the bound of `I` its `rate_integral_gain_s2` and
/// `rate_integral_limit_rad`), with the integrator `I` replayed here from the commands and the
/// gyro. A torque (a centre of mass off the rotors' centre, a counter-torque error) is then
/// `d_α` times the inertia, seen as soon as the rates lag their commands; the firmware takes
/// it off the command, so the low level's integrator has nothing left to wind up and the
/// vehicle does not drift by `d_α/k_i` in attitude as a rate loop alone lets it. Over a gyro
/// interval `h` the model is `ω⁺ = aω + (1 − a)(ω_cmd + τ(d_α + k_i I))`, `a = e^{−h/τ}` (exact
/// for `I` held); the estimator's two poles sit at `e^{−ω_α h}`
/// ([`ObserverConfig::angular_bandwidth_rad_s`]). Without a command (disarmed) or
/// [frozen](Self::set_frozen) (on the ground), `d_α` is held and `ω` follows the gyro.
/// Estimates are clamped to [`ObserverConfig::max_angular_accel_rad_s2`].
#[derive(Debug, Clone)]
pub struct RateObserver {
    cfg: ObserverConfig,
    tau_s: f64,
    ki: f64,
    i_limit: f64,
    last_t: Option<f64>,
    w: Vector3<f64>,
    /// The last gyro sample.
    w_meas: Vector3<f64>,
    /// The replayed low-level integrator, rad.
    integral: Vector3<f64>,
    d: Vector3<f64>,
    frozen: bool,
    counters: ObserverCounters,
}

impl RateObserver {
    /// With the low level's rate time constant `tau_s` (s, positive; 0.05 when not), its
    /// integral gain `ki` (1/s², 0: a P loop) and integrator bound `i_limit_rad`.
    pub fn new(cfg: ObserverConfig, tau_s: f64, ki: f64, i_limit_rad: f64) -> Self {
        Self {
            cfg: if cfg.invalid_field().is_none() {
                cfg
            } else {
                ObserverConfig::default()
            },
            tau_s: if tau_s.is_finite() && tau_s > 0.0 {
                tau_s
            } else {
                0.05
            },
            ki: if ki.is_finite() && ki > 0.0 { ki } else { 0.0 },
            i_limit: if i_limit_rad.is_finite() && i_limit_rad > 0.0 {
                i_limit_rad
            } else {
                0.0
            },
            last_t: None,
            w: Vector3::zeros(),
            w_meas: Vector3::zeros(),
            integral: Vector3::zeros(),
            d: Vector3::zeros(),
            frozen: true,
            counters: ObserverCounters::default(),
        }
    }

    /// Forgets everything (at arming, when the low level's integrator starts from zero too);
    /// frozen until released.
    pub fn reset(&mut self) {
        self.last_t = None;
        self.w = Vector3::zeros();
        self.w_meas = Vector3::zeros();
        self.integral = Vector3::zeros();
        self.d = Vector3::zeros();
        self.frozen = true;
    }

    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// `d̂_α`, body frame, rad/s².
    pub fn accel(&self) -> Vector3<f64> {
        self.d
    }

    /// What the rate commands must carry for the vehicle to turn as a plain `ω̇ = u_rot` model
    /// says (the NMPC's): the torque `d̂_α` and what the low level's integrator holds,
    /// `k_i I` (rad/s², body frame). In a steady hover the integrator absorbs the torque by
    /// itself and this tends to zero.
    pub fn feedforward_accel(&self) -> Vector3<f64> {
        let f = self.d + self.integral * self.ki;
        let lim = self.cfg.max_angular_accel_rad_s2;
        let n = f.norm();
        if n > lim {
            f * (lim / n)
        } else {
            f
        }
    }

    /// The replayed low-level integrator `I` (rad) and its gain `k_i` (1/s²).
    pub fn integrator(&self) -> (Vector3<f64>, f64) {
        (self.integral, self.ki)
    }

    /// Whether [`Self::feedforward_accel`] is to be taken off the rate commands
    /// ([`ObserverConfig::angular_feedforward`]).
    pub fn feedforward(&self) -> bool {
        self.cfg.angular_feedforward
    }

    pub fn counters(&self) -> ObserverCounters {
        self.counters
    }

    /// A gyro sample `omega` (body, rad/s) at `t_s`, with the rate command `omega_cmd` that was
    /// in force since the previous sample (`None`: none).
    pub fn update(
        &mut self,
        t_s: f64,
        omega: &Vector3<f64>,
        omega_cmd: Option<&Vector3<f64>>,
    ) -> Result<(), ObserverReject> {
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        if !t_s.is_finite() || !finite(omega) || !omega_cmd.is_none_or(finite) {
            self.counters.non_finite = self.counters.non_finite.saturating_add(1);
            return Err(ObserverReject::NonFinite);
        }
        let Some(t0) = self.last_t else {
            self.last_t = Some(t_s);
            self.w = *omega;
            self.w_meas = *omega;
            return Ok(());
        };
        let h = t_s - t0;
        if h.is_nan() || h <= 0.0 {
            self.counters.out_of_order = self.counters.out_of_order.saturating_add(1);
            return Err(ObserverReject::OutOfOrder);
        }
        self.last_t = Some(t_s);
        let w_prev = core::mem::replace(&mut self.w_meas, *omega);
        let i0 = self.integral;
        if let Some(cmd) = omega_cmd {
            // The low level integrates its rate error whenever it flies a setpoint.
            let lim = self.i_limit;
            self.integral = (i0 + (cmd - (w_prev + omega) * 0.5) * h).map(|x| x.clamp(-lim, lim));
        }
        let (Some(cmd), false) = (omega_cmd, self.frozen || h > self.cfg.max_gap_s) else {
            self.w = *omega;
            return Ok(());
        };
        let a = libm::exp(-h / self.tau_s);
        let f = Matrix2::new(a, (1.0 - a) * self.tau_s, 0.0, 1.0);
        let lambda = libm::exp(-self.cfg.angular_bandwidth_rad_s * h);
        let Some(k) = gains2(&f, lambda) else {
            self.w = *omega;
            return Ok(());
        };
        let w_bar = self.w * a + (cmd + (self.d + i0 * self.ki) * self.tau_s) * (1.0 - a);
        let r = omega - w_bar;
        let w = w_bar + r * k[0];
        let d = self.d + r * k[1];
        if !(finite(&w) && finite(&d)) {
            self.counters.non_finite = self.counters.non_finite.saturating_add(1);
            return Err(ObserverReject::NonFinite);
        }
        self.w = w;
        let n = d.norm();
        let lim = self.cfg.max_angular_accel_rad_s2;
        self.d = if n > lim {
            self.counters.beyond_limit = self.counters.beyond_limit.saturating_add(1);
            d * (lim / n)
        } else {
            d
        };
        Ok(())
    }
}

/// Per-rotor thrust efficiency: the fraction of its commanded thrust each rotor would have to
/// give for the estimated unmodelled wrench to come from the rotors alone.
///
/// With the commanded body wrench `w` (the force sent to the low level and the torque its rate
/// loop asks for) the rotors are commanded `f = B⁻¹w`; rotors at efficiencies `η` produce
/// `B diag(f) η`, so the unmodelled wrench `Δw` (body, `[m Rᵀ d; 𝓘 d_α]`) gives
/// `η_i = 1 + (B⁻¹Δw)_i / f_i`, low-passed over `time_constant_s`. A weak rotor shows as its
/// own efficiency; a mass error shows on all six alike, and wind or a centre-of-mass offset are
/// read as the efficiencies that would explain them, so the figure is a diagnosis, not a
/// measurement. Rotors commanded below `min_thrust_n` keep their last value. Each estimate is
/// kept within `[0, 2]`.
#[derive(Debug, Clone)]
pub struct RotorEfficiency {
    b_inv: Matrix6<f64>,
    tau_s: f64,
    min_thrust_n: f64,
    last_t: Option<f64>,
    eta: [f64; 6],
}

impl RotorEfficiency {
    /// For the vehicle of `alloc`, low-passed over `time_constant_s` (s, positive; 0.5 when
    /// not), ignoring rotors commanded below `min_thrust_n` (N).
    pub fn new(alloc: &Allocator, time_constant_s: f64, min_thrust_n: f64) -> Self {
        Self {
            b_inv: *alloc.inverse(),
            tau_s: if time_constant_s.is_finite() && time_constant_s > 0.0 {
                time_constant_s
            } else {
                0.5
            },
            min_thrust_n: min_thrust_n.max(0.0),
            last_t: None,
            eta: [1.0; 6],
        }
    }

    /// Back to all rotors healthy.
    pub fn reset(&mut self) {
        self.last_t = None;
        self.eta = [1.0; 6];
    }

    /// The estimated efficiencies (1 healthy, 0 no thrust), rotors 1 to 6.
    pub fn efficiency(&self) -> [f64; 6] {
        self.eta
    }

    /// One estimate at `t_s` from the commanded wrench `commanded` and the unmodelled wrench
    /// `residual` (both body frame `[f; τ]`, N and N·m).
    pub fn update(
        &mut self,
        t_s: f64,
        commanded: &Vector6<f64>,
        residual: &Vector6<f64>,
    ) -> Result<(), ObserverReject> {
        let finite = |v: &Vector6<f64>| v.iter().all(|x| x.is_finite());
        if !t_s.is_finite() || !finite(commanded) || !finite(residual) {
            return Err(ObserverReject::NonFinite);
        }
        let a = match self.last_t {
            Some(t0) if t_s <= t0 => return Err(ObserverReject::OutOfOrder),
            Some(t0) => 1.0 - libm::exp(-(t_s - t0) / self.tau_s),
            None => 1.0,
        };
        self.last_t = Some(t_s);
        let f = self.b_inv * commanded;
        let df = self.b_inv * residual;
        for i in 0..6 {
            if f[i] >= self.min_thrust_n && f[i] > 0.0 {
                let raw = (1.0 + df[i] / f[i]).clamp(0.0, 2.0);
                self.eta[i] += (raw - self.eta[i]) * a;
            }
        }
        Ok(())
    }
}

/// The mass that would explain a vertical estimate `d_z` (m/s²) at the commanded vertical
/// specific force `a_z` (m/s², `(R·F_cmd/m)_z`, about G at hover), for a model of mass
/// `mass_kg`: the thrust `m·a_z` accelerates the true mass by `a_z + d_z`. `None` when that is
/// not positive and finite.
pub fn equivalent_mass(mass_kg: f64, a_z: f64, d_z: f64) -> Option<f64> {
    let m = mass_kg * a_z / (a_z + d_z);
    (m.is_finite() && m > 0.0).then_some(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const G: f64 = 9.8;

    /// Characteristic polynomial coefficients of a 3×3 matrix: z³ + c2 z² + c1 z + c0.
    fn charpoly(m: &Matrix3<f64>) -> (f64, f64, f64) {
        let tr = m.trace();
        let minors = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)] + m[(0, 0)] * m[(2, 2)]
            - m[(0, 2)] * m[(2, 0)]
            + m[(1, 1)] * m[(2, 2)]
            - m[(1, 2)] * m[(2, 1)];
        (-tr, minors, -m.determinant())
    }

    proptest! {
        /// The gains place every pole of the error dynamics at e^{−ωh}: the characteristic
        /// polynomial of (I − KC)F is (z − λ)³ (and (z − λ)² for the frozen two-state one).
        #[test]
        fn gains_place_the_poles(h in 1e-3..0.3f64, omega in 0.5..20.0f64) {
            let (k3, k2) = gains(h, omega).unwrap();
            let f = Matrix3::new(1.0, h, 0.5 * h * h, 0.0, 1.0, h, 0.0, 0.0, 1.0);
            let mut ikc = Matrix3::<f64>::identity();
            for i in 0..3 {
                ikc[(i, 0)] -= k3[i];
            }
            let (c2, c1, c0) = charpoly(&(ikc * f));
            let l = (-omega * h).exp();
            prop_assert!((c2 + 3.0 * l).abs() < 1e-9);
            prop_assert!((c1 - 3.0 * l * l).abs() < 1e-9);
            prop_assert!((c0 + l * l * l).abs() < 1e-9);
            let e2 = (Matrix2::identity() - Matrix2::new(k2[0], 0.0, k2[1], 0.0))
                * Matrix2::new(1.0, h, 0.0, 1.0);
            prop_assert!((e2.trace() - 2.0 * l).abs() < 1e-9);
            prop_assert!((e2.determinant() - l * l).abs() < 1e-9);
        }

        /// A constant force on a vehicle that follows the commanded acceleration otherwise is
        /// estimated exactly (to the integration error of the test), from any start.
        #[test]
        fn converges_on_a_constant_force(
            d in proptest::array::uniform3(-2.0..2.0f64),
            p0 in proptest::array::uniform3(-1.0..1.0f64),
            omega in 2.0..8.0f64,
        ) {
            let d = Vector3::from(d);
            let mut obs = ForceObserver::new(ObserverConfig {
                bandwidth_rad_s: omega,
                ..ObserverConfig::default()
            });
            obs.set_frozen(false);
            let h = 0.01;
            // The true motion under a command that leaves the force unopposed: p = p0 + d t²/2.
            let a_cmd = Vector3::new(0.0, 0.0, 0.0);
            for k in 0..(4000.0 / omega) as usize {
                let t = k as f64 * h;
                let p = Vector3::from(p0) + d * (0.5 * t * t);
                obs.update(t, &p, &a_cmd).unwrap();
            }
            prop_assert!((obs.accel() - d).norm() < 1e-6, "{} vs {}", obs.accel(), d);
            prop_assert!(!obs.fault());
        }

        /// Garbage in (NaN, inf, time going backwards, absurd magnitudes) never makes the
        /// estimate non-finite or larger than its bound.
        #[test]
        fn bounded_under_any_input(
            inputs in proptest::collection::vec(
                (prop_oneof![Just(f64::NAN), Just(f64::INFINITY), -1e9..1e9f64, 0.0..0.02f64],
                 proptest::array::uniform3(prop_oneof![Just(f64::NAN), -1e12..1e12f64, -1.0..1.0f64]),
                 proptest::array::uniform3(prop_oneof![Just(f64::NEG_INFINITY), -1e6..1e6f64])),
                1..60),
        ) {
            let cfg = ObserverConfig::default();
            let mut obs = ForceObserver::new(cfg);
            obs.set_frozen(false);
            let mut t = 0.0;
            for (dt, p, a) in inputs {
                t += dt;
                let _ = obs.update(t, &Vector3::from(p), &Vector3::from(a));
                let d = obs.accel();
                prop_assert!(d.iter().all(|x| x.is_finite()));
                prop_assert!(d.norm() <= cfg.max_accel_mps2 * (1.0 + 1e-12));
            }
        }
    }

    #[test]
    fn no_drift_with_a_perfect_model() {
        // The vehicle does exactly what is commanded: a manoeuvre whose acceleration changes
        // at every sample (held in between, as the observer assumes), integrated exactly. The
        // estimate stays zero to rounding.
        let mut obs = ForceObserver::new(ObserverConfig::default());
        obs.set_frozen(false);
        let h = 0.01;
        let mut p = Vector3::new(0.0, 0.0, 0.8);
        let mut v = Vector3::zeros();
        obs.update(0.0, &p, &Vector3::zeros()).unwrap();
        for k in 1..3000 {
            let t = k as f64 * h;
            let a = Vector3::new(
                (0.7 * t).sin(),
                0.3 * (2.1 * t).cos(),
                -0.2 * (1.3 * t).sin(),
            );
            p += v * h + a * (0.5 * h * h);
            v += a * h;
            obs.update(t, &p, &a).unwrap();
        }
        assert!(obs.accel().norm() < 1e-9, "{}", obs.accel());
        assert!((obs.velocity() - v).norm() < 1e-9);
    }

    #[test]
    fn frozen_holds_the_estimate_and_reset_forgets_it() {
        let mut obs = ForceObserver::new(ObserverConfig::default());
        assert_eq!(obs.status(), ObserverStatus::Idle);
        let h = 0.01;
        let d = Vector3::new(0.0, 0.0, -0.9);
        obs.set_frozen(false);
        for k in 0..400 {
            let t = k as f64 * h;
            obs.update(t, &(d * (0.5 * t * t)), &Vector3::zeros())
                .unwrap();
        }
        assert_eq!(obs.status(), ObserverStatus::Tracking);
        let held = obs.accel();
        assert!((held - d).norm() < 1e-3);
        // On the ground the floor holds the vehicle: the samples stop moving, the estimate
        // is held.
        obs.set_frozen(true);
        let p_floor = d * (0.5 * 4.0 * 4.0);
        for k in 400..600 {
            obs.update(k as f64 * h, &p_floor, &Vector3::new(0.0, 0.0, -G))
                .unwrap();
        }
        assert_eq!(obs.status(), ObserverStatus::Frozen);
        assert_eq!(obs.accel(), held);
        obs.reset(None);
        assert_eq!(obs.accel(), Vector3::zeros());
        assert_eq!(obs.status(), ObserverStatus::Idle);
    }

    #[test]
    fn held_below_the_liftoff_height_and_silent_when_disabled() {
        let cfg = ObserverConfig::default();
        let mut obs = ForceObserver::new(cfg);
        obs.reset(Some(0.0));
        obs.set_frozen(false);
        let h = 0.01;
        // Resting on the floor with the rotors spinning up: the floor's reaction is not a force
        // to estimate.
        for k in 0..100 {
            obs.update(
                k as f64 * h,
                &Vector3::zeros(),
                &Vector3::new(0.0, 0.0, -3.0),
            )
            .unwrap();
        }
        assert_eq!(obs.status(), ObserverStatus::Frozen);
        assert_eq!(obs.accel(), Vector3::zeros());
        // Airborne: estimating.
        let d = Vector3::new(0.2, 0.0, 0.0);
        for k in 400..900 {
            let t = (k - 400) as f64 * h;
            let p = Vector3::new(0.0, 0.0, 0.5) + d * (0.5 * t * t);
            obs.update(k as f64 * h, &p, &Vector3::zeros()).unwrap();
        }
        assert_eq!(obs.status(), ObserverStatus::Tracking);
        assert!((obs.accel() - d).norm() < 1e-3);
        let mut off = ForceObserver::new(ObserverConfig {
            enabled: false,
            ..cfg
        });
        off.set_frozen(false);
        for k in 0..300 {
            let t = k as f64 * h;
            off.update(
                t,
                &(Vector3::new(0.0, 0.0, -8.0) * (0.5 * t * t)),
                &Vector3::zeros(),
            )
            .unwrap();
        }
        assert_eq!(off.accel(), Vector3::zeros());
        assert!(!off.fault());
        assert_eq!(
            ObserverConfig {
                max_gap_s: 0.0,
                ..cfg
            }
            .invalid_field(),
            Some("max_gap_s")
        );
        assert_eq!(cfg.invalid_field(), None);
    }

    #[test]
    fn a_force_beyond_the_limit_is_a_fault_and_clamped() {
        let cfg = ObserverConfig::default();
        let mut obs = ForceObserver::new(cfg);
        obs.set_frozen(false);
        let h = 0.01;
        // A rotor failure-like loss: the vehicle falls at 0.8 G without the command.
        let d = Vector3::new(0.0, 0.0, -0.8 * G);
        for k in 0..300 {
            let t = k as f64 * h;
            obs.update(t, &(d * (0.5 * t * t)), &Vector3::zeros())
                .unwrap();
        }
        assert!(obs.fault());
        assert!((obs.accel().norm() - cfg.max_accel_mps2).abs() < 1e-9);
        assert!(obs.counters().beyond_limit > 0);
    }

    #[test]
    fn bad_samples_are_rejected_counted_and_ignored() {
        let mut obs = ForceObserver::new(ObserverConfig::default());
        obs.set_frozen(false);
        obs.update(0.0, &Vector3::zeros(), &Vector3::zeros())
            .unwrap();
        obs.update(0.01, &Vector3::new(0.0, 0.0, 1e-4), &Vector3::zeros())
            .unwrap();
        let before = (obs.accel(), obs.velocity());
        assert_eq!(
            obs.update(0.02, &Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::zeros()),
            Err(ObserverReject::NonFinite)
        );
        assert_eq!(
            obs.update(
                0.02,
                &Vector3::zeros(),
                &Vector3::new(0.0, f64::INFINITY, 0.0)
            ),
            Err(ObserverReject::NonFinite)
        );
        assert_eq!(
            obs.update(0.01, &Vector3::zeros(), &Vector3::zeros()),
            Err(ObserverReject::OutOfOrder)
        );
        assert_eq!((obs.accel(), obs.velocity()), before);
        let c = obs.counters();
        assert_eq!((c.non_finite, c.out_of_order), (2, 1));
        // A long gap restarts the position, without a jump in the estimate.
        obs.update(5.0, &Vector3::new(3.0, 0.0, 0.0), &Vector3::zeros())
            .unwrap();
        assert_eq!(obs.counters().restarts, 1);
        assert_eq!(obs.accel(), before.0);
    }

    #[test]
    fn equivalent_mass_of_a_payload() {
        // 0.63 kg model carrying 0.06 kg: hover thrust 0.63 G accelerates 0.69 kg by
        // 0.63/0.69 G, i.e. d_z = G (0.63/0.69 − 1).
        let d_z = G * (0.63 / 0.69 - 1.0);
        let m = equivalent_mass(0.63, G, d_z).unwrap();
        assert!((m - 0.69).abs() < 1e-12);
        assert_eq!(equivalent_mass(0.63, G, -G), None);
    }

    /// A first-order rate loop with an unabsorbed angular acceleration, simulated exactly
    /// between gyro samples: the estimate converges to it; with a perfect model it stays zero.
    #[test]
    fn the_rate_observer_finds_an_unabsorbed_torque() {
        let tau = 0.05;
        for d_true in [Vector3::new(7.0, -3.0, 0.5), Vector3::zeros()] {
            let mut obs = RateObserver::new(ObserverConfig::default(), tau, 0.0, 0.0);
            obs.set_frozen(false);
            let h = 0.005;
            let mut w = Vector3::new(0.1, 0.0, -0.2);
            let mut held = Vector3::zeros();
            for k in 0..800 {
                let t = k as f64 * h;
                // The command in force since the last sample, then a new one (the NMPC's).
                obs.update(t, &w, Some(&held)).unwrap();
                held = Vector3::new((2.0 * t).sin(), 0.3 * (t).cos(), 0.0);
                let a = (-h / tau).exp();
                w = w * a + (held + d_true * tau) * (1.0 - a);
            }
            assert!(
                (obs.accel() - d_true).norm() < 1e-6,
                "{} vs {d_true}",
                obs.accel()
            );
        }
        // Garbage is refused and counted, and the bound holds.
        let mut obs = RateObserver::new(ObserverConfig::default(), tau, 0.0, 0.0);
        obs.set_frozen(false);
        assert_eq!(
            obs.update(0.0, &Vector3::new(f64::NAN, 0.0, 0.0), None),
            Err(ObserverReject::NonFinite)
        );
        obs.update(0.0, &Vector3::zeros(), None).unwrap();
        for k in 1..200 {
            let w = Vector3::new(1e3 * k as f64, 0.0, 0.0);
            let _ = obs.update(k as f64 * 0.005, &w, Some(&Vector3::zeros()));
            assert!(
                obs.accel().norm() <= ObserverConfig::default().max_angular_accel_rad_s2 + 1e-9
            );
        }
        assert!(obs.counters().beyond_limit > 0);
    }

    #[test]
    fn the_imu_term_is_the_filtered_difference_of_measured_and_commanded() {
        let cfg = ObserverConfig::default();
        let mut f = ImuForce::new(&cfg);
        let cmd = Vector3::new(0.0, 0.0, G);
        // A payload: the same thrust accelerates 0.69 kg instead of 0.63.
        let meas = cmd * (0.63 / 0.69);
        f.update(0.0, &cmd, &cmd).unwrap();
        for k in 1..=10 {
            f.update(k as f64 * 0.005, &meas, &cmd).unwrap();
        }
        // First order: after 0.05 s = one time constant, 1 − e⁻¹ of the step.
        let want = (meas - cmd) * (1.0 - (-1.0f64).exp());
        assert!((f.value() - want).norm() < 1e-12, "{} vs {want}", f.value());
        assert_eq!(f.update(0.01, &meas, &cmd), Err(ObserverReject::OutOfOrder));
        assert_eq!(
            f.update(1.0, &Vector3::new(f64::NAN, 0.0, 0.0), &cmd),
            Err(ObserverReject::NonFinite)
        );
        assert!((f.value() - want).norm() < 1e-12);
        let mut o = ForceObserver::new(cfg);
        o.shift(&Vector3::new(0.1, 0.0, 0.0));
        o.shift(&Vector3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(o.accel(), Vector3::new(0.1, 0.0, 0.0));
    }

    /// A PI rate loop (the low level's integrator included, as the stand-in runs it) with a
    /// torque: the observer that replays the integrator finds the torque itself, not the part
    /// the integrator has not absorbed yet, and without a torque the integrator's own work
    /// during a manoeuvre is no disturbance.
    #[test]
    fn the_rate_observer_replays_the_low_level_integrator() {
        let (tau, ki, lim) = (0.05, 40.0, 2.0);
        for d_true in [Vector3::new(27.0, -5.0, 3.0), Vector3::zeros()] {
            let mut obs = RateObserver::new(ObserverConfig::default(), tau, ki, lim);
            obs.set_frozen(false);
            let h = 0.005;
            let sub = 20;
            let dt = h / sub as f64;
            let mut w = Vector3::zeros();
            let mut integral = Vector3::zeros();
            let mut held = Vector3::zeros();
            let mut worst = 0.0f64;
            for k in 0..1200 {
                let t = k as f64 * h;
                obs.update(t, &w, Some(&held)).unwrap();
                if k > 400 {
                    worst = worst.max((obs.accel() - d_true).norm());
                }
                held = Vector3::new((2.0 * t).sin(), 0.5 * (3.0 * t).cos(), 0.2);
                // The plant and the low level's PI loop, finely integrated.
                for _ in 0..sub {
                    let e = held - w;
                    integral = (integral + e * dt).map(|x| x.clamp(-lim, lim));
                    w += (e / tau + integral * ki + d_true) * dt;
                }
            }
            // The replayed integrator differs from the plant's by its coarser steps only.
            assert!(worst < 0.05 * (1.0 + d_true.norm()), "{worst} for {d_true}");
        }
    }

    /// A rotor at 70 % on the Table 3.2 vehicle: the wrench it leaves missing at hover gives its
    /// efficiency back, the others stay at 1; a mass error shows on all six alike.
    #[test]
    fn a_weak_rotor_shows_as_its_efficiency() {
        use crate::model::{Structure, Vehicle};
        let v = Vehicle::table_3_2();
        let s = Structure::sctr(&v, 0.0, 0.4234).unwrap();
        let alloc = Allocator::new(&s).unwrap();
        let hover = Vector6::new(0.0, 0.0, v.mass * v.gravity, 0.0, 0.0, 0.0);
        let f = alloc.unconstrained(&hover).unwrap();
        let mut eta_true = [1.0; 6];
        eta_true[2] = 0.7;
        let produced: [f64; 6] = core::array::from_fn(|i| f[i] * eta_true[i]);
        let residual = alloc.wrench(&produced) - hover;
        let mut e = RotorEfficiency::new(&alloc, 0.5, 0.05);
        for k in 0..500 {
            e.update(k as f64 * 0.01, &hover, &residual).unwrap();
        }
        for (i, (got, want)) in e.efficiency().iter().zip(eta_true).enumerate() {
            assert!(
                (got - want).abs() < 1e-6,
                "rotor {}: {got} vs {want}",
                i + 1
            );
        }
        // 10 % more mass than the model: the same thrust falls short by the weight's tenth.
        e.reset();
        let short = Vector6::new(0.0, 0.0, -0.1 * v.mass * v.gravity, 0.0, 0.0, 0.0);
        for k in 0..500 {
            e.update(k as f64 * 0.01, &hover, &short).unwrap();
        }
        assert!(
            e.efficiency().iter().all(|x| (x - 0.9).abs() < 1e-6),
            "{:?}",
            e.efficiency()
        );
        assert_eq!(
            e.update(1.0, &hover, &Vector6::repeat(f64::NAN)),
            Err(ObserverReject::NonFinite)
        );
    }
}
