//! Ground-station commands (take-off, land, reposition, set-mode, message requests) and
//! the reports of what the reference did.

use fahex_core::failsafe::Mode;

use super::{AckResult, Command, CustomMode, FlightLoop, Outputs, Severity};
use crate::control::Controller;
use crate::flightlog::{EventKind, EventRecord, Record, TrajectoryStop};
use crate::reference::{ReferenceEvent, ReferenceReject, ReferenceRequest, TrajectoryState};

impl<C: Controller> FlightLoop<C> {
    /// Carries out a ground-station command; a refusal says why in a STATUSTEXT.
    pub(super) fn command(
        &mut self,
        now_s: f64,
        request: &Command,
        out: &mut Outputs,
    ) -> AckResult {
        let armed = self.failsafe.mode() != Mode::Disarmed;
        let refuse = |out: &mut Outputs, result: AckResult, why: &str| {
            out.status(Severity::Warning, why);
            result
        };
        match *request {
            Command::Takeoff { height_m } => {
                if !armed {
                    return refuse(
                        out,
                        AckResult::TemporarilyRejected,
                        "takeoff refused: not armed",
                    );
                }
                if !self.reference.accepts_gcs() {
                    return refuse(
                        out,
                        AckResult::Denied,
                        "takeoff refused: references from ground stations are off",
                    );
                }
                let z = height_m.unwrap_or(self.guidance.takeoff_height_m());
                let mut p = self.reference.pose_at(now_s).pos;
                p.z = z;
                if !self.reference.allows([p.x, p.y, p.z]) {
                    out.status_fmt(
                        Severity::Warning,
                        format_args!("takeoff refused: {z:.2} m outside limits"),
                    );
                    return AckResult::Denied;
                }
                self.set_height(now_s, z, out);
                self.guidance.takeoff();
                out.status_fmt(Severity::Info, format_args!("takeoff to {z:.2} m"));
                AckResult::Accepted
            }
            Command::Land => {
                if !armed {
                    return refuse(
                        out,
                        AckResult::TemporarilyRejected,
                        "land refused: not armed",
                    );
                }
                self.guidance
                    .land(now_s, self.reference.pose_at(now_s).pos.z);
                out.status(Severity::Info, "landing");
                AckResult::Accepted
            }
            Command::Reposition { p, yaw } => {
                if !armed {
                    return refuse(
                        out,
                        AckResult::TemporarilyRejected,
                        "reposition refused: not armed",
                    );
                }
                let now = self.reference.pose_at(now_s).pos;
                let target = [
                    p[0].unwrap_or(now.x),
                    p[1].unwrap_or(now.y),
                    p[2].unwrap_or(now.z),
                ];
                let was = self.reference.trajectory_state();
                let result = self.reference.request(
                    now_s,
                    &ReferenceRequest::Position {
                        p: target,
                        yaw,
                        velocity: None,
                        accel: None,
                    },
                );
                if was == TrajectoryState::Running
                    && self.reference.trajectory_state() == TrajectoryState::Stopped
                {
                    self.report_trajectory_stop(now_s, TrajectoryStop::GroundStation, out);
                }
                match result {
                    Ok(()) => {
                        self.guidance.position();
                        out.log(Record::Event(EventRecord {
                            t_s: now_s,
                            kind: EventKind::ReferenceSet { position_m: target },
                        }));
                        AckResult::Accepted
                    }
                    Err(ReferenceReject::OutOfBounds) => refuse(
                        out,
                        AckResult::Denied,
                        "reposition refused: outside the reference limits",
                    ),
                    Err(ReferenceReject::NotAccepted) => refuse(
                        out,
                        AckResult::Denied,
                        "reposition refused: references from ground stations are off",
                    ),
                    Err(ReferenceReject::Invalid) => refuse(
                        out,
                        AckResult::Denied,
                        "reposition refused: invalid position",
                    ),
                }
            }
            Command::SetMode { custom_mode } => match custom_mode {
                m if m == CustomMode::Position as u32 => {
                    if self.guidance.landing() {
                        // Hold where the descent has come to.
                        out.status(Severity::Info, "landing stopped: holding");
                    }
                    if armed {
                        self.guidance.position();
                    }
                    AckResult::Accepted
                }
                m if m == CustomMode::Land as u32 => self.command(now_s, &Command::Land, out),
                m if m == CustomMode::Takeoff as u32 => {
                    self.command(now_s, &Command::Takeoff { height_m: None }, out)
                }
                _ => refuse(
                    out,
                    AckResult::Denied,
                    "mode refused: only position, takeoff and land",
                ),
            },
            Command::RequestMessage { id } => match self.streams.request(id) {
                Ok(()) => AckResult::Accepted,
                Err(_) => AckResult::Denied,
            },
            Command::SetMessageInterval { id, interval_us } => {
                match self.streams.set_interval(id, interval_us) {
                    Ok(()) => AckResult::Accepted,
                    Err(_) => AckResult::Denied,
                }
            }
            Command::Malformed => AckResult::Denied,
        }
    }

    /// Moves the reference to height `z` (m) for a take-off or landing, ending a trajectory.
    pub(super) fn set_height(&mut self, now_s: f64, z: f64, out: &mut Outputs) {
        let was = self.reference.trajectory_state();
        self.reference.set_height(now_s, z);
        if was == TrajectoryState::Running
            && self.reference.trajectory_state() == TrajectoryState::Stopped
        {
            self.report_trajectory_stop(now_s, TrajectoryStop::TakeoffOrLanding, out);
        }
    }

    /// Reports a trajectory that ended early.
    pub(super) fn report_trajectory_stop(
        &mut self,
        now_s: f64,
        reason: TrajectoryStop,
        out: &mut Outputs,
    ) {
        out.status_fmt(
            Severity::Warning,
            format_args!("trajectory stopped by {}", reason.text()),
        );
        out.log(Record::Event(EventRecord {
            t_s: now_s,
            kind: EventKind::TrajectoryStopped { reason },
        }));
    }

    /// Reports what the reference's update changed.
    pub(super) fn report_reference(&mut self, now_s: f64, ev: ReferenceEvent, out: &mut Outputs) {
        let kind = match ev {
            ReferenceEvent::ScheduleStep => {
                let p = self.reference.pose().pos;
                EventKind::ReferenceSet {
                    position_m: [p.x, p.y, p.z],
                }
            }
            ReferenceEvent::TrajectoryStarted => {
                let (n, d) = self
                    .reference
                    .trajectory()
                    .map_or((0, 0.0), |t| (t.len() as u32, t.duration_s()));
                out.status_fmt(
                    Severity::Info,
                    format_args!("trajectory started: {n} waypoints, {d:.1} s"),
                );
                EventKind::TrajectoryStarted {
                    waypoints: n,
                    duration_s: d,
                }
            }
            ReferenceEvent::TrajectoryDone => {
                out.status(Severity::Info, "trajectory done");
                EventKind::TrajectoryDone
            }
            ReferenceEvent::TrajectorySkipped => {
                out.status(
                    Severity::Warning,
                    "trajectory not started: the fallback is flying",
                );
                EventKind::TrajectoryStopped {
                    reason: TrajectoryStop::NotStarted,
                }
            }
            ReferenceEvent::StreamStopped => {
                out.status(Severity::Warning, "reference stream stopped: holding");
                EventKind::ReferenceStreamStopped
            }
        };
        out.log(Record::Event(EventRecord { t_s: now_s, kind }));
    }
}
