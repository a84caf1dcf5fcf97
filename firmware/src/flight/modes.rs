//! What a change of the failsafe's mode does, and the low-level controller's arming kept in
//! line with the mode.

use fahex_core::failsafe::{Cause, Event, LowLevelAction, Mode};

use super::{FlightLoop, LowLevelMsg, Outputs, Severity};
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
                out.ll(LowLevelMsg::Arm(false));
            }
            _ => {}
        }
    }

    /// Carries out what the failsafe asks to keep the low-level controller's arming in line
    /// with the mode (resent arm and disarm commands), and reports a low level that disarmed
    /// by itself or did not arm (the failsafe disarms at its next update).
    pub(super) fn manage_low_level(&mut self, now_s: f64, out: &mut Outputs) {
        match self.failsafe.low_level(now_s) {
            None => {}
            Some(LowLevelAction::Resend(arm)) => out.ll(LowLevelMsg::Arm(arm)),
            Some(LowLevelAction::DisarmedItself) => {
                out.status(Severity::Critical, "low-level disarmed itself: disarming");
                out.log(Record::Event(EventRecord {
                    t_s: now_s,
                    kind: EventKind::LowLevelDisarmed,
                }));
            }
            Some(LowLevelAction::NotArmed) => {
                out.status(Severity::Critical, "low-level did not arm: disarming");
                out.log(Record::Event(EventRecord {
                    t_s: now_s,
                    kind: EventKind::LowLevelNotArmed,
                }));
                // The reference's clock stops until the disarm.
                self.armed_at_s = Some(f64::INFINITY);
            }
        }
    }
}
