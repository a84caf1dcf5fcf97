//! The flight loop's estimators of offset-free flight (docs/offset-free.md): feeding the force,
//! accelerometer, rate and rotor-efficiency observers, and what their estimates change in the
//! loop (the controllers' external acceleration, the rate feed-forward, the flip check's tilt,
//! the telemetry).

use fahex_core::estimator::Estimate;
use fahex_core::failsafe::Mode;
use fahex_core::failure::{EscFailure, EscFault};
use fahex_core::observer::{ForceObserver, ObserverStatus, RateObserver, LIFTOFF_SAMPLES};
use nalgebra::{Quaternion, UnitQuaternion, Vector3, Vector6};

use super::{FlightLoop, GcsMsg, LowLevelMsg, Outputs, SentRate, Severity, REFRESH_MIN_RAD_S};
use crate::control::{Controller, Setpoint};
use crate::flightlog::{EventKind, EventRecord, Record};

impl<C: Controller> FlightLoop<C> {
    /// The force observer.
    pub fn observer(&self) -> &ForceObserver {
        &self.observer
    }

    /// The rate observer.
    pub fn rate_observer(&self) -> &RateObserver {
        &self.rate_observer
    }

    /// The rotors' estimated thrust efficiencies (1 healthy), rotors 1 to 6.
    pub fn rotor_efficiency(&self) -> [f64; 6] {
        self.rotor_eff.efficiency()
    }

    /// Feeds the rotor-efficiency estimate while airborne with a setpoint in force and fresh
    /// gyro rates: the commanded wrench (the body force sent, the torque the low level's rate
    /// loop asks for) against the unmodelled one (`[m Rᵀ d; 𝓘 d_α]`).
    pub(super) fn estimate_rotor_efficiency(&mut self, now_s: f64, out: &mut Outputs) {
        if self.observer.status() != ObserverStatus::Tracking {
            self.rotor_monitor.pause();
            self.esc_monitor.pause();
            return;
        }
        let (Some(sp_rate), Some(force), Some((t_w, w)), Some(r)) = (
            self.rate_cmd,
            self.predictor.latest_command(),
            self.ll_rates,
            self.attitude_now(),
        ) else {
            return;
        };
        if now_s - t_w > self.p.rates_timeout_s {
            return;
        }
        let j = &self.p.inertia;
        let (integral, ki) = self.rate_observer.integrator();
        let tau_s = self.p.rate_tau_s.max(1e-3);
        let alpha = integral * ki + (sp_rate - w) / tau_s;
        let tau = j * alpha + w.cross(&(j * w));
        let m = self.p.shape.mass;
        let fc = force * m;
        let commanded = Vector6::new(fc.x, fc.y, fc.z, tau.x, tau.y, tau.z);
        self.esc_monitor.command(now_s, &commanded);
        let df = r.transpose() * self.disturbance() * m;
        let dt = j * self.rate_observer.accel();
        let residual = Vector6::new(df.x, df.y, df.z, dt.x, dt.y, dt.z);
        let _ = self.rotor_eff.update(now_s, &commanded, &residual);
        if let Some(f) = self.rotor_monitor.update(now_s, &commanded, &residual) {
            let (severity, what) = if f.failed {
                (Severity::Critical, "failed")
            } else {
                (Severity::Warning, "degraded")
            };
            out.status_fmt(
                severity,
                format_args!(
                    "rotor {} {what}: {:.0} % thrust",
                    f.rotor,
                    f.efficiency * 100.0
                ),
            );
            log_rotor_fault(out, now_s, f.rotor, f.efficiency, f.failed, None);
        }
    }

    /// The ESC telemetry's verdict on a rotor ([`EscMonitor`]): reported to the ground
    /// stations and the flight log like a fault found from the dynamics, and given to the
    /// rotor monitor, which then does not report that rotor again.
    pub(super) fn report_esc_failure(&mut self, now_s: f64, f: EscFailure, out: &mut Outputs) {
        let rotor = f.rotor;
        out.status_fmt(
            Severity::Critical,
            format_args!("rotor {rotor} failed: {}", f.fault),
        );
        let efficiency = f.fault.efficiency();
        self.rotor_monitor.set_failed(rotor, efficiency);
        log_rotor_fault(out, now_s, rotor, efficiency, true, Some(f.fault));
    }

    /// What the rotor monitor thinks of each rotor, 1 to 6.
    pub fn rotor_health(&self) -> [fahex_core::failure::RotorHealth; 6] {
        self.rotor_monitor.health()
    }

    /// The control acceleration `accel` (net, as the controllers plan it) with the angular
    /// feed-forward `f` ([`RateObserver::feedforward_accel`]) taken off, for a setpoint shaped
    /// over `t_hold_s`: the rate loop (time constant `τ`) holds `−f` with a steady rate offset
    /// `−f τ`, so `u_rot` loses `f τ / t_hold` (not `f`, which the shaping would scale by
    /// `t_hold / τ`).
    pub(super) fn compensated(&self, accel: &Vector6<f64>, t_hold_s: f64) -> Vector6<f64> {
        if !self.rate_observer.feedforward() || t_hold_s.is_nan() || t_hold_s <= 0.0 {
            return *accel;
        }
        let scale = if self.p.rate_tau_s > 0.0 {
            self.p.rate_tau_s / t_hold_s
        } else {
            1.0
        };
        let d = self.rate_observer.feedforward_accel() * scale;
        accel - Vector6::new(0.0, 0.0, 0.0, d.x, d.y, d.z)
    }

    /// Between control periods: the period's rate setpoint again, its rates shifted by the
    /// feed-forward's change since then, `−Δf τ` (the offset [`Self::compensated`] gives a
    /// rate loop of time constant `τ` for `f`), each rate held to the shaping's bound. At most
    /// every `controller.rate_refresh_hz`, only for a change of at least
    /// [`REFRESH_MIN_RAD_S`], and only on the `fahex` protocol (PX4 flies attitude targets).
    pub(super) fn refresh_feedforward(&mut self, now_s: f64, out: &mut Outputs) {
        if self.p.px4.is_some() || !self.rate_observer.feedforward() || self.p.rate_tau_s <= 0.0 {
            return;
        }
        let Some(sent) = self.sent_rate else {
            return;
        };
        if now_s - sent.sent_s < self.p.rate_refresh_s {
            return;
        }
        let shift = (self.rate_observer.feedforward_accel() - sent.feedforward) * self.p.rate_tau_s;
        let current = self.rate_cmd.unwrap_or(sent.setpoint.rate);
        let max = self.p.shape.max_rate;
        let rate = (sent.setpoint.rate - shift).map(|x| x.clamp(-max, max));
        if !rate.iter().all(|x| x.is_finite()) || (rate - current).norm() < REFRESH_MIN_RAD_S {
            return;
        }
        let sp = Setpoint {
            rate,
            ..sent.setpoint
        };
        self.counters.setpoints_sent = self.counters.setpoints_sent.saturating_add(1);
        self.rate_cmd = Some(rate);
        self.sent_rate = Some(SentRate {
            sent_s: now_s,
            ..sent
        });
        out.ll(LowLevelMsg::Setpoint(sp));
    }

    /// The external acceleration the controllers are given now (world, m/s²): the observer's
    /// estimate plus, while airborne with a fresh accelerometer, the accelerometer's term
    /// ([`ImuForce`]), bounded by `observer.max_accel_m_s2`; zero after the observer's fault.
    pub fn disturbance(&self) -> Vector3<f64> {
        if self.observer.fault() {
            return Vector3::zeros();
        }
        let mut d = self.observer.accel();
        if self.imu_mode {
            if let Some(r) = self.attitude_now() {
                d += r * self.imu_force.value();
            }
        }
        let lim = self.observer.config().max_accel_m_s2;
        let n = d.norm();
        if n > lim {
            d * (lim / n)
        } else {
            d
        }
    }

    /// The body velocity (m/s, body frame of `rot`) the controllers use in place of the
    /// differenced one: the force observer's, while it tracks an airborne vehicle and
    /// `observer.velocity_estimate` is on ([`fahex_core::observer::ObserverConfig`]).
    pub(super) fn observed_velocity(&self, rot: &nalgebra::Matrix3<f64>) -> Option<Vector3<f64>> {
        let on = self.observer.config().velocity_estimate
            && self.observer.status() == ObserverStatus::Tracking;
        let v = rot.transpose() * self.observer.velocity();
        (on && v.iter().all(|x| x.is_finite())).then_some(v)
    }

    /// The attitude now: the low level's while fresh, else the last estimate's.
    pub(super) fn attitude_now(&self) -> Option<nalgebra::Matrix3<f64>> {
        match (self.ll_attitude, self.last_estimate) {
            (Some((_, q)), _) => Some(q.to_rotation_matrix().into_inner()),
            (None, Some(e)) => Some(e.pose.rot),
            _ => None,
        }
    }

    /// Switches the accelerometer term on while airborne with a fresh accelerometer, and off
    /// otherwise, moving its value into or out of the mocap observer's estimate so that the
    /// sum does not jump.
    pub(super) fn update_imu_mode(&mut self, now_s: f64) {
        let fresh = self
            .imu_force
            .last_time()
            .is_some_and(|t| now_s - t <= self.p.rates_timeout_s);
        let want = self.use_imu && fresh && self.observer.status() == ObserverStatus::Tracking;
        if want == self.imu_mode {
            return;
        }
        if let Some(r) = self.attitude_now() {
            let part = r * self.imu_force.value();
            self.observer.shift(&if want { -part } else { part });
        }
        self.observer.set_imu_mode(want);
        self.imu_mode = want;
    }

    /// Whether the last estimate's altitude has the vehicle resting on its legs
    /// ([`ForceObserver::resting`]); `None` before any estimate.
    pub(super) fn on_legs(&self) -> Option<bool> {
        self.last_estimate
            .map(|e| self.observer.resting(e.pose.pos.z))
    }

    /// Whether the last estimate's altitude is within `observer.liftoff_height_m` of the floor
    /// ([`ForceObserver::near_floor`]); `None` before any estimate.
    pub(super) fn near_floor(&self) -> Option<bool> {
        self.last_estimate
            .map(|e| self.observer.near_floor(e.pose.pos.z))
    }

    /// Watches the accelerometer for the lift-off while the vehicle rests after arming: a
    /// world-vertical specific force `observer.liftoff_accel_m_s2` above G in
    /// [`LIFTOFF_SAMPLES`] samples in a row means the floor no longer carries the vehicle,
    /// and the force observer's take-off ramp stops from then on
    /// ([`ForceObserver::lift_seen`]), a mocap latency and the first centimetre of climb
    /// before the mocap altitude would show it.
    pub(super) fn watch_liftoff(&mut self, t_s: f64, specific_force: &Vector3<f64>) {
        let resting = self.failsafe.mode() != Mode::Disarmed && self.on_legs() == Some(true);
        let up = self
            .attitude_now()
            .map(|r| (r * specific_force).z - self.p.gravity);
        let lim = self.observer.config().liftoff_accel_m_s2;
        if resting && up.is_some_and(|a| a > lim) {
            self.liftoff_samples = self.liftoff_samples.saturating_add(1);
            if self.liftoff_samples >= LIFTOFF_SAMPLES {
                self.observer.lift_seen(t_s);
            }
        } else {
            self.liftoff_samples = 0;
        }
    }

    /// Feeds the force observer one accepted mocap sample, captured at `t_c` (local time),
    /// with the mean commanded world acceleration since the previous one. Disarmed, the
    /// estimate is held; the observer's own lift-off rule holds it on the ground after arming.
    pub(super) fn observe(&mut self, t_c: f64, q: [f64; 4], p: [f64; 3]) {
        self.observer
            .set_frozen(self.failsafe.mode() == Mode::Disarmed);
        let rot = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
            .to_rotation_matrix()
            .into_inner();
        // In accelerometer mode the input is the measured acceleration (the observer then
        // estimates what the accelerometer misses, e.g. its bias), else the commanded one.
        let measured = self
            .observer_last_tc
            .filter(|_| self.imu_mode)
            .and_then(|t0| {
                self.predictor
                    .mean_measured(t0, t_c, self.p.rates_timeout_s)
            });
        let f = measured
            .or_else(|| {
                self.observer_last_tc
                    .and_then(|t0| self.predictor.mean_command(t0, t_c))
            })
            .unwrap_or_else(Vector3::zeros);
        let a_cmd = rot * f - Vector3::new(0.0, 0.0, self.p.gravity);
        if self.observer.update(t_c, &Vector3::from(p), &a_cmd).is_ok() {
            self.observer_last_tc = Some(t_c);
        }
    }

    /// Tilt of the body (angle between body z and world z), rad: from the low-level's attitude
    /// while it is fresh (it has no mocap latency), else from the estimate; `None` when
    /// neither is known.
    pub(super) fn tilt(&self, now_s: f64, estimate: Option<&Estimate>) -> Option<f64> {
        let rot = match (self.ll_attitude, estimate) {
            (Some((t, q)), _) if now_s - t <= self.p.rates_timeout_s => {
                q.to_rotation_matrix().into_inner()
            }
            (_, Some(e)) => e.pose.rot,
            _ => return None,
        };
        Some(rot[(2, 2)].clamp(-1.0, 1.0).acos())
    }

    /// The observers' estimates as NAMED_VALUE_FLOAT: `ext_f_n`, `ext_f_e`, `ext_f_d`, the
    /// external force in N (the model's mass times the estimate, NED like the rest of the
    /// link); `ext_t_x`, `ext_t_y`, `ext_t_z`, the torque the low level does not absorb in
    /// N·m (the model's inertia times the angular estimate, FRD); and `mass_est`, the mass in
    /// kg that would explain the vertical force at hover.
    pub(super) fn publish_observer(&self, now_s: f64, out: &mut Outputs) {
        let d = self.disturbance();
        let m = self.p.shape.mass;
        let g = self.p.gravity;
        let mass = fahex_core::observer::equivalent_mass(m, g, d.z).unwrap_or(f64::NAN);
        let tau = self.p.inertia * self.rate_observer.accel();
        for (name, value) in [
            ("ext_f_n", m * d.x),
            ("ext_f_e", -m * d.y),
            ("ext_f_d", -m * d.z),
            ("ext_t_x", tau.x),
            ("ext_t_y", -tau.y),
            ("ext_t_z", -tau.z),
            ("mass_est", mass),
        ] {
            if value.is_finite() {
                out.gcs(GcsMsg::Named {
                    t_s: now_s,
                    name,
                    value: crate::mav::codec::wire_f32(value),
                });
            }
        }
    }
}

/// A rotor's new state in the flight log (rotor 1 to 6), with the ESC's report when its
/// telemetry found it.
fn log_rotor_fault(
    out: &mut Outputs,
    t_s: f64,
    rotor: usize,
    efficiency: f64,
    failed: bool,
    esc: Option<EscFault>,
) {
    out.log(Record::Event(EventRecord {
        t_s,
        kind: EventKind::RotorFault {
            rotor: rotor as u8,
            efficiency,
            failed,
            esc,
        },
    }));
}
