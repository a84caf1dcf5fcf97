//! Inputs: the messages that arrived since the previous step (mocap, the low-level
//! controller, ground stations) and parameter sets.

use fahex_core::estimator::Rejected;
use fahex_core::failsafe::{Mode, Request};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::{AckResult, FlightLoop, GcsMsg, Input, Outputs, Severity, CMD_ARM_DISARM};
use crate::control::Controller;
use crate::flightlog::{EventKind, EventRecord, Record, TrajectoryStop};
use crate::reference::TrajectoryState;

impl<C: Controller> FlightLoop<C> {
    /// Handles one input; returns whether it was invalid.
    pub(super) fn ingest(
        &mut self,
        now_s: f64,
        inp: &Input,
        arm_requested: &mut bool,
        out: &mut Outputs,
    ) -> bool {
        // Non-finite and non-unit samples make the inputs invalid (docs/design.md); out-of-order
        // and absurd ones are dropped and counted, and a stream of them ends in the timeout.
        let bad = |r: Result<(), Rejected>| {
            matches!(r, Err(Rejected::NonFinite | Rejected::NonUnitQuaternion))
        };
        match *inp {
            Input::Mocap {
                t_s,
                capture_s,
                q,
                p,
            } => {
                let t = self.mocap_clock.local_time(t_s, capture_s);
                let r = self.estimator.on_mocap(t, q, p);
                if r.is_ok() {
                    self.observe(t - self.p.latency_s, q, p);
                    self.forward_pose(t - self.p.latency_s, q, p, out);
                }
                bad(r)
            }
            Input::LowLevelAttitude { t_s, q, omega } => {
                self.ll_seen(t_s);
                let qq = Quaternion::new(q[0], q[1], q[2], q[3]);
                if q.iter().all(|x| x.is_finite()) && (qq.norm() - 1.0).abs() < 1e-2 {
                    self.ll_attitude = Some((t_s, UnitQuaternion::from_quaternion(qq)));
                }
                let w = Vector3::from(omega);
                if w.iter().all(|x| x.is_finite()) {
                    self.ll_rates = Some((t_s, w));
                    self.predictor.on_rates(t_s, w);
                    // Resting on the floor, the legs hold the attitude: no torque to estimate.
                    // The rule (observer.resting_height_m) is tighter than the force
                    // observer's lift-off height, since a torque tips the vehicle in its first
                    // centimetres off the floor.
                    let resting = self.on_legs().unwrap_or(true);
                    self.rate_observer
                        .set_frozen(resting || self.failsafe.mode() == Mode::Disarmed);
                    // Within the lift-off height the legs can still catch the floor.
                    let near = self.near_floor().unwrap_or(true);
                    self.rate_observer.set_near_floor(near);
                    let _ = self.rate_observer.update(t_s, &w, self.rate_cmd.as_ref());
                    self.refresh_feedforward(now_s, out);
                }
                bad(self.estimator.on_rates(t_s, omega))
            }
            Input::LowLevelEscStatus { t_s, first, rpm } => {
                self.ll_seen(t_s);
                if let Some(f) = self.esc_monitor.status(t_s, first, rpm) {
                    self.report_esc_failure(now_s, f, out);
                }
                false
            }
            Input::LowLevelEscInfo {
                t_s,
                first,
                count,
                online,
                failure_flags,
            } => {
                self.ll_seen(t_s);
                // Judged only while armed: ESCs are often offline with the motors stopped.
                if self.failsafe.mode() != Mode::Disarmed {
                    if let Some(f) = self.esc_monitor.info(first, count, online, failure_flags) {
                        self.report_esc_failure(now_s, f, out);
                    }
                }
                false
            }
            Input::LowLevelImu {
                t_s,
                specific_force,
            } => {
                self.ll_seen(t_s);
                let f = Vector3::from(specific_force);
                // 20 G is beyond any flight: a broken sample, dropped like a non-finite one.
                if !(f.iter().all(|x| x.is_finite()) && f.norm() < 20.0 * self.p.gravity) {
                    return true;
                }
                self.predictor.on_measured(t_s, f);
                self.watch_liftoff(t_s, &f);
                if let Some(cmd) = self.predictor.latest_command() {
                    let _ = self.imu_force.update(t_s, &f, &cmd);
                }
                false
            }
            Input::LowLevelHeartbeat {
                t_s,
                armed,
                custom_mode,
            } => {
                self.ll_seen(t_s);
                self.on_low_level_heartbeat(now_s, armed, custom_mode, out);
                false
            }
            Input::LowLevelAck {
                t_s,
                command,
                accepted,
                result,
            } => {
                self.ll_seen(t_s);
                self.on_low_level_ack(now_s, command, accepted, result, out);
                false
            }
            Input::LowLevelAlive { t_s } => {
                self.ll_seen(t_s);
                false
            }
            Input::Reference { .. } if self.guidance.landing() => {
                // A landing is left by DO_REPOSITION or DO_SET_MODE, not by a stream of
                // setpoints that were meant for the flight before it.
                self.counters.references_rejected += 1;
                false
            }
            Input::Reference { request, .. } => {
                let before = self.reference.pose();
                let was = self.reference.trajectory_state();
                let result = self.reference.request(now_s, &request);
                if was == TrajectoryState::Running
                    && self.reference.trajectory_state() == TrajectoryState::Stopped
                {
                    self.report_trajectory_stop(now_s, TrajectoryStop::GroundStation, out);
                }
                match result {
                    // A moving stream changes the pose with every message: it is not logged
                    // message by message.
                    Ok(()) if self.reference.pose() != before && !request.moves() => {
                        let p = self.reference.pose().pos;
                        out.log(Record::Event(EventRecord {
                            t_s: now_s,
                            kind: EventKind::ReferenceSet {
                                position_m: [p.x, p.y, p.z],
                            },
                        }));
                    }
                    Ok(()) => {}
                    Err(_) => {
                        self.counters.references_rejected += 1;
                        out.status(Severity::Warning, "reference rejected");
                        out.log(Record::Event(EventRecord {
                            t_s: now_s,
                            kind: EventKind::ReferenceRejected,
                        }));
                    }
                }
                false
            }
            Input::ArmDisarm { from, arm } => {
                self.failsafe
                    .request(if arm { Request::Arm } else { Request::Disarm });
                if arm {
                    *arm_requested = true;
                }
                if let Some((old, old_arm)) = self.pending_ack.replace((from, arm)) {
                    // Superseded in the same step.
                    out.gcs(GcsMsg::Ack {
                        to: old,
                        command: CMD_ARM_DISARM,
                        result: if old_arm == arm {
                            AckResult::Accepted
                        } else {
                            AckResult::TemporarilyRejected
                        },
                    });
                }
                false
            }
            Input::UnsupportedCommand { from, command } => {
                out.gcs(GcsMsg::Ack {
                    to: from,
                    command,
                    result: AckResult::Unsupported,
                });
                false
            }
            Input::Tune { index, tunables } => {
                self.tune(index, &tunables, out);
                false
            }
            Input::Command {
                from,
                command,
                request,
            } => {
                let result = self.command(now_s, &request, out);
                out.gcs(GcsMsg::Ack {
                    to: from,
                    command,
                    result,
                });
                false
            }
        }
    }

    /// Applies a validated parameter set; one that may not change in flight is refused while
    /// armed (the parameter server checked before, this closes the race with an arming).
    pub(super) fn tune(&mut self, index: usize, t: &crate::params::Tunables, out: &mut Outputs) {
        let Some(p) = crate::params::PARAMS.get(index) else {
            return;
        };
        if p.disarmed_only && self.failsafe.mode() != Mode::Disarmed {
            out.status_fmt(
                Severity::Warning,
                format_args!("{}: refused while armed", p.name),
            );
            return;
        }
        self.guidance.set_config(&t.ground_station);
        self.reference.set_limits(&t.limits);
        self.p.shape.max_rate = t.limits.max_rate_rad_s;
        self.failsafe.set_config(t.failsafe);
        self.p.mocap_timeout_s = t.failsafe.mocap_timeout_s;
        self.p.low_level_timeout_s = t.failsafe.low_level_timeout_s;
        let mut e = *self.estimator.config();
        e.mocap_timeout_s = t.failsafe.mocap_timeout_s;
        self.estimator.set_config(e);
        // The observers' and the controller's own state is kept unless their section changed.
        if p.field.starts_with("observer.") {
            let applied = self
                .observer
                .set_config(t.observer)
                .and_then(|()| self.rate_observer.set_config(t.observer));
            self.imu_force.set_config(&t.observer);
            if let Err(field) = applied {
                out.status_fmt(
                    Severity::Warning,
                    format_args!("{}: not applied (observer.{field})", p.name),
                );
            }
        }
        if p.field.starts_with("controller.") && self.controller.retune(&t.controller).is_err() {
            out.status_fmt(
                Severity::Warning,
                format_args!("{}: not applied (the NMPC refused it)", p.name),
            );
        }
    }

    /// With PX4 as the low level, forwards an accepted mocap pose captured at `tc` (s) to
    /// its estimator, at `px4.odometry_hz`.
    fn forward_pose(&mut self, tc: f64, q: [f64; 4], p: [f64; 3], out: &mut Outputs) {
        let Some(px4) = self.p.px4 else { return };
        // Half a mocap period of slack keeps 100 Hz poses at an even 50 Hz.
        let period = 1.0 / px4.odometry_hz - 0.5 * self.p.step_s;
        if !(tc - self.last_odometry_s >= period || tc < self.last_odometry_s) {
            return;
        }
        self.last_odometry_s = tc;
        let (v_body, omega) = match &self.last_estimate {
            Some(e) => (
                [e.twist[0], e.twist[1], e.twist[2]],
                [e.twist[3], e.twist[4], e.twist[5]],
            ),
            None => ([0.0; 3], [0.0; 3]),
        };
        out.ll(super::LowLevelMsg::Odometry {
            t_s: tc,
            q,
            p,
            v_body,
            omega,
        });
    }

    pub(super) fn ll_seen(&mut self, t_s: f64) {
        if t_s.is_finite() {
            self.ll_last_s = Some(self.ll_last_s.map_or(t_s, |l| l.max(t_s)));
        }
    }
}
