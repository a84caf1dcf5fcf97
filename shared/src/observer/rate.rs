//! The angular estimate from the gyro rates.

use nalgebra::{Matrix2, Vector3};

use super::{gains2, ObserverConfig, ObserverCounters, ObserverReject};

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
    /// Whether the previous sample was off the prediction by more than [`IMPACT_RAD_S`].
    large: bool,
    /// Whether the vehicle is near the floor, where its legs can catch it.
    near_floor: bool,
    counters: ObserverCounters,
}

/// Near the floor ([`RateObserver::set_near_floor`]), a gyro sample off the model's prediction
/// by more than this (rad/s) is an impact, not a torque: a leg that catches the floor while the
/// vehicle pivots off it stops the rotation within one gyro interval, which the torque of an
/// offset centre of mass or a weak rotor does not (a 27 rad/s² step moves a 200 Hz sample by
/// 0.14 rad/s). Only the first of a run is refused: from the second in a row on, it is what
/// the vehicle now does, so a larger torque step (a rotor stuck at full thrust) is estimated
/// one sample late.
pub const IMPACT_RAD_S: f64 = 0.5;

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
            large: false,
            near_floor: false,
            counters: ObserverCounters::default(),
        }
    }

    /// New gains and limits from the next sample on, keeping the estimate and the counters.
    /// An invalid configuration is refused with the name of its first bad field, and nothing
    /// changes.
    pub fn set_config(&mut self, cfg: ObserverConfig) -> Result<(), &'static str> {
        if let Some(field) = cfg.invalid_field() {
            return Err(field);
        }
        self.cfg = cfg;
        Ok(())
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
        self.large = false;
    }

    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// Whether the vehicle is near the floor: only there is a sample beyond [`IMPACT_RAD_S`]
    /// taken for an impact (off by default). Higher up, a large miss is the model's (rotors at
    /// their limits in a hard manoeuvre), and refusing it would only slow the estimate.
    pub fn set_near_floor(&mut self, near: bool) {
        self.near_floor = near;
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
        let large = self.near_floor && r.norm() > IMPACT_RAD_S;
        let impact = large && !self.large;
        self.large = large;
        if impact {
            // Restart the rate from the gyro; the torque estimate is kept.
            self.counters.impacts = self.counters.impacts.saturating_add(1);
            self.w = *omega;
            return Ok(());
        }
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
