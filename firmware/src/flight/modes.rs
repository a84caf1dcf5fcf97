//! What a change of the failsafe's mode does, and the low-level controller's arming kept in
//! line with the mode.

use fahex_core::failsafe::{Cause, Event, Mode, Request};

use super::{FlightLoop, LowLevelMsg, Outputs, Severity, ARM_RESEND_S};
use crate::control::Controller;
use crate::flightlog::{EventKind, EventRecord, Record, TrajectoryStop};

impl<C: Controller> FlightLoop<C> {
    pub(super) fn on_event(&mut self, now_s: f64, ev: &Event, out: &mut Outputs) {
        let severity = match (ev.refused, ev.to) {
            (true, _) => Severity::Warning,
            (false, Mode::Nominal) => Severity::Info,
            (false, Mode::Disarmed) if ev.cause == Some(Cause::Commanded) => Severity::Info,
            _ => Severity::Critical,
        };
        out.status(severity, ev.text());
        let kind = if ev.refused {
            EventKind::ArmRefused {
                cause: ev.cause.map(Into::into),
            }
        } else {
            EventKind::ModeChange {
                from: ev.from.into(),
                to: ev.to.into(),
                cause: ev.cause.map(Into::into),
            }
        };
        out.log(Record::Event(EventRecord { t_s: now_s, kind }));
        if ev.refused {
            return;
        }
        match (ev.from, ev.to) {
            (Mode::Disarmed, Mode::Nominal) => {
                self.controller.reset();
                self.fallback.reset();
                let ground = self.last_estimate.map(|e| e.pose.pos.z);
                self.observer.reset(ground);
                self.rate_observer.reset();
                self.imu_force.reset();
                self.imu_mode = false;
                self.observer.set_imu_mode(false);
                self.rotor_eff.reset();
                self.rotor_monitor.reset();
                self.rate_cmd = None;
                self.observer_last_tc = None;
                self.observer_fault_reported = false;
                self.last_solver_ok = true;
                self.reference.on_arm(now_s);
                self.guidance.on_arm(ground);
                self.armed_at_s = Some(now_s);
                self.ll_confirmed = self.ll_armed == Some(true);
                self.arm_cmd_s = now_s;
                out.ll(LowLevelMsg::Arm(true));
            }
            (Mode::Fallback(_), Mode::Nominal) => {
                self.controller.reset();
            }
            (Mode::Nominal, Mode::Fallback(_)) => {
                self.fallback.reset();
                if self.reference.stop_trajectory(now_s) {
                    self.report_trajectory_stop(now_s, TrajectoryStop::Fallback, out);
                }
            }
            (_, Mode::Disarmed) => {
                self.armed_at_s = None;
                self.rate_cmd = None;
                self.predictor.clear_commands();
                self.last_solver_ok = true;
                self.disarm_cmd_s = now_s;
                out.ll(LowLevelMsg::Arm(false));
            }
            _ => {}
        }
    }

    /// Keeps the low-level controller's arming state in line with the mode.
    pub(super) fn manage_low_level(&mut self, now_s: f64, mode: Mode, out: &mut Outputs) {
        if mode == Mode::Disarmed {
            if self.ll_armed == Some(true) && now_s - self.disarm_cmd_s >= ARM_RESEND_S {
                self.disarm_cmd_s = now_s;
                out.ll(LowLevelMsg::Arm(false));
            }
            return;
        }
        match self.ll_armed {
            Some(true) => self.ll_confirmed = true,
            _ if self.ll_confirmed => {
                // The low-level stopped the rotors by itself (its own failsafe).
                self.failsafe.request(Request::Disarm);
                out.status(Severity::Critical, "low-level disarmed itself: disarming");
                out.log(Record::Event(EventRecord {
                    t_s: now_s,
                    kind: EventKind::LowLevelDisarmed,
                }));
                self.ll_confirmed = false;
            }
            _ => {
                let since = now_s - self.armed_at_s.unwrap_or(now_s);
                if since > self.p.arm_confirm_s {
                    self.failsafe.request(Request::Disarm);
                    out.status(Severity::Critical, "low-level did not arm: disarming");
                    out.log(Record::Event(EventRecord {
                        t_s: now_s,
                        kind: EventKind::LowLevelNotArmed,
                    }));
                    self.armed_at_s = Some(f64::INFINITY);
                } else if now_s - self.arm_cmd_s >= ARM_RESEND_S {
                    self.arm_cmd_s = now_s;
                    out.ll(LowLevelMsg::Arm(true));
                }
            }
        }
    }
}
