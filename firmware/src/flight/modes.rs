//! What a change of the failsafe's mode does, and the low-level controller's arming kept in
//! line with the mode.

use fahex_core::failsafe::{Cause, Event, LowLevelAction, Mode, Request};

use super::offboard::{Px4Notice, Px4Request};
use super::{FlightLoop, LowLevelCommand, LowLevelMsg, Outputs, Severity};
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
            EventKind::ArmRefused { cause: ev.cause }
        } else {
            EventKind::ModeChange {
                from: ev.from,
                to: ev.to,
                cause: ev.cause,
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
                self.liftoff_samples = 0;
                self.observer.set_imu_mode(false);
                self.rotor_eff.reset();
                self.rotor_monitor.reset();
                self.esc_monitor.reset();
                self.rate_cmd = None;
                self.sent_rate = None;
                self.observer_last_tc = None;
                self.observer_fault_reported = false;
                self.last_solver_ok = true;
                self.reference.on_arm(now_s);
                self.guidance.on_arm(ground);
                self.armed_at_s = Some(now_s);
                self.ll_arm(now_s, true, out);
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
                self.sent_rate = None;
                self.predictor.clear_commands();
                self.last_solver_ok = true;
                self.ll_arm(now_s, false, out);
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
            Some(LowLevelAction::Resend(arm)) => self.ll_arm(now_s, arm, out),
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

impl<C: Controller> FlightLoop<C> {
    /// Arms (`true`) or disarms the low level: the arm command itself, or with PX4 the
    /// OFFBOARD sequence ([`super::offboard`]).
    fn ll_arm(&mut self, now_s: f64, arm: bool, out: &mut Outputs) {
        match self.offboard.as_mut() {
            None => out.ll(LowLevelMsg::Arm(arm)),
            Some(o) => {
                if let Some(r) = o.arm(now_s, arm) {
                    out.ll(px4_message(r));
                }
            }
        }
    }

    /// The next step of PX4's OFFBOARD sequence, if one is under way.
    pub(super) fn offboard_tick(&mut self, now_s: f64, out: &mut Outputs) {
        if let Some(r) = self.offboard.as_mut().and_then(|o| o.tick(now_s)) {
            out.ll(px4_message(r));
        }
    }

    /// A heartbeat of the low level; with PX4, "armed" means armed in OFFBOARD.
    pub(super) fn on_low_level_heartbeat(
        &mut self,
        now_s: f64,
        armed: bool,
        custom_mode: u32,
        out: &mut Outputs,
    ) {
        let Some(o) = self.offboard.as_mut() else {
            self.failsafe.on_low_level_armed(armed);
            return;
        };
        let notice = o.on_heartbeat(armed, custom_mode);
        self.failsafe.on_low_level_armed(o.armed_for_us());
        if let Some(n) = notice {
            self.report_px4(now_s, n, out);
        }
    }

    /// The low level's COMMAND_ACK (only PX4's sequence waits for them).
    pub(super) fn on_low_level_ack(
        &mut self,
        now_s: f64,
        command: LowLevelCommand,
        accepted: bool,
        result: u8,
        out: &mut Outputs,
    ) {
        let Some(o) = self.offboard.as_mut() else {
            return;
        };
        let notice = match command {
            LowLevelCommand::SetMode => o.on_ack(true, accepted, result),
            LowLevelCommand::ArmDisarm => o.on_ack(false, accepted, result),
            LowLevelCommand::Other => None,
        };
        self.failsafe.on_low_level_armed(o.armed_for_us());
        if let Some(n) = notice {
            self.report_px4(now_s, n, out);
        }
    }

    fn report_px4(&mut self, now_s: f64, n: Px4Notice, out: &mut Outputs) {
        match n {
            Px4Notice::InControl => out.status(Severity::Info, "PX4 armed in OFFBOARD"),
            Px4Notice::LeftOffboard { main_mode } => out.status_fmt(
                Severity::Critical,
                format_args!("PX4 left OFFBOARD (mode {main_mode}): PX4 flies"),
            ),
            Px4Notice::Disarmed => out.status(Severity::Critical, "PX4 disarmed"),
            Px4Notice::ModeRejected { result } => out.status_fmt(
                Severity::Critical,
                format_args!("PX4 refused OFFBOARD (result {result}): arming given up"),
            ),
            Px4Notice::ArmRejected { result } => out.status_fmt(
                Severity::Critical,
                format_args!("PX4 refused to arm (result {result}): arming given up"),
            ),
        }
        if matches!(
            n,
            Px4Notice::ModeRejected { .. } | Px4Notice::ArmRejected { .. }
        ) {
            self.failsafe.request(Request::Disarm);
        }
        let kind = match n {
            Px4Notice::InControl => EventKind::Px4Offboard,
            Px4Notice::LeftOffboard { main_mode } => EventKind::Px4LeftOffboard { main_mode },
            // Logged by the failsafe's report (the low level disarmed itself).
            Px4Notice::Disarmed => return,
            Px4Notice::ModeRejected { result } => EventKind::Px4Refused { arm: false, result },
            Px4Notice::ArmRejected { result } => EventKind::Px4Refused { arm: true, result },
        };
        out.log(Record::Event(EventRecord { t_s: now_s, kind }));
    }
}

fn px4_message(r: Px4Request) -> LowLevelMsg {
    match r {
        Px4Request::Offboard => LowLevelMsg::RequestOffboard,
        Px4Request::Arm(arm) => LowLevelMsg::Arm(arm),
    }
}
