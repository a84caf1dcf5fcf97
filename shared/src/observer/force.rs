//! The mocap force observer.

use nalgebra::Vector3;

use super::{
    gains, ObserverConfig, ObserverCounters, ObserverReject, ObserverStatus, LIFT_CONFIRM_S,
    RAMP_MARGIN_M,
};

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
    /// Whether the accelerometer term carries the fast part ([`Self::set_imu_mode`]).
    imu_mode: bool,
    /// Altitude of the ground (at arming), m; `None`: no ground rule.
    ground_z: Option<f64>,
    fault: bool,
    /// When the accelerometer saw the resting vehicle lift (local time, s): the take-off ramp
    /// stops for samples captured from then on ([`Self::lift_seen`]).
    lift_t: Option<f64>,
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
            imu_mode: false,
            last_t: None,
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            d: Vector3::zeros(),
            frozen: true,
            fault: false,
            lift_t: None,
            counters: ObserverCounters::default(),
        }
    }

    pub fn config(&self) -> &ObserverConfig {
        &self.cfg
    }

    /// New gains and limits from the next sample on, keeping the estimate, the accelerometer
    /// mode and the counters. An invalid configuration is refused with the name of its first
    /// bad field, and nothing changes.
    pub fn set_config(&mut self, cfg: ObserverConfig) -> Result<(), &'static str> {
        if let Some(field) = cfg.invalid_field() {
            return Err(field);
        }
        self.cfg = cfg;
        self.set_imu_mode(self.imu_mode);
        Ok(())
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
        self.lift_t = None;
    }

    /// The accelerometer saw the vehicle leave the floor at `t_s` (local time, s: the clock
    /// of the samples' capture times): its specific force rose above what the floor's support
    /// gives. The take-off ramp then stops for the samples captured from `t_s` on, instead of
    /// running until the mocap altitude shows the climb (about a third of a second more at
    /// the default ramp). The first report counts; if the samples still show the vehicle
    /// resting [`LIFT_CONFIRM_S`] after it, it was no lift-off and the ramp resumes. Non-finite
    /// times are ignored.
    pub fn lift_seen(&mut self, t_s: f64) {
        if t_s.is_finite() && self.lift_t.is_none() {
            self.lift_t = Some(t_s);
        }
    }

    /// When the accelerometer's lift-off was reported since the last reset (local time, s),
    /// unless it lapsed.
    pub fn lift_time(&self) -> Option<f64> {
        self.lift_t
    }

    /// Whether a lift-off seen by the accelerometer stops the ramp at a sample captured at
    /// `t_s`.
    fn lifted(&self, t_s: f64) -> bool {
        self.lift_t.is_some_and(|t| t_s >= t)
    }

    /// Uses `ω` = `imu_bias_bandwidth_rad_s` (with the accelerometer term) or
    /// `bandwidth_rad_s` (without).
    pub fn set_imu_mode(&mut self, on: bool) {
        self.imu_mode = on;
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

    /// Whether altitude `z` (m) is near the floor: below `liftoff_height_m` above the ground
    /// altitude, or no ground altitude known. The legs can catch the floor there.
    pub fn near_floor(&self, z: f64) -> bool {
        self.ground_z
            .is_none_or(|g| z - g < self.cfg.liftoff_height_m)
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

    /// `d̂`: the unmodelled acceleration, world frame, m/s², never beyond `max_accel_m_s2`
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

    /// Whether an estimate beyond `max_accel_m_s2` was seen since the last reset (never when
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
            if resting && self.lift_t.is_some_and(|t| t_s - t > LIFT_CONFIRM_S) {
                self.lift_t = None;
            }
            let dz = if r.z < -RAMP_MARGIN_M && resting && !self.lifted(t_s) {
                self.d.z - self.cfg.takeoff_ramp_m_s3 * h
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
        if n > self.cfg.max_accel_m_s2 {
            self.fault |= self.cfg.enabled;
            self.counters.beyond_limit = self.counters.beyond_limit.saturating_add(1);
            self.d = d * (self.cfg.max_accel_m_s2 / n);
        } else {
            self.d = d;
        }
        Ok(())
    }
}
