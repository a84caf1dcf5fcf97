//! The operator at the ground station: on the GCS link the harness sends HEARTBEAT, arms the
//! companion with COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (repeated until acknowledged) and
//! streams the reference pose of the schedule as SET_POSITION_TARGET_LOCAL_NED plus
//! SET_ATTITUDE_TARGET, so the firmware needs no test-only input. With a trajectory
//! (`trajectory_file` or `[[operator.trajectory]]`), from its first waypoint on (times on the
//! clock of the arm command's acceptance) it streams the trajectory's samples instead: pose,
//! velocity, acceleration and body rates. It also listens to what the companion reports
//! (COMMAND_ACK, STATUSTEXT, NAMED_VALUE_FLOAT).

use std::path::{Path, PathBuf};

use fahex_core::config::{check_waypoints, load_trajectory, InputError, WaypointFile};
use fahex_core::frames::{body_to_frd, rot_to_ned_frd, world_to_ned};
use fahex_core::trajectory::{Sample, Trajectory, Waypoint};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavFrame, MavModeFlag, MavResult, MavState,
    MavType, PositionTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavHeader;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::geom::{from_rpy, rpy};
use crate::mavio::{attitude_quaternion, Msg};

/// One entry of the reference-pose schedule (world z-up).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferencePose {
    /// From this time on, s.
    pub at_s: f64,
    /// Reference position, m.
    pub position_m: [f64; 3],
    /// Reference attitude `[roll, pitch, yaw]`, rad.
    #[serde(default)]
    pub rpy_rad: [f64; 3],
}

impl ReferencePose {
    /// Hold `position_m` (m) level with zero yaw from `at_s` (s) on.
    pub fn level(at_s: f64, position_m: [f64; 3]) -> Self {
        Self {
            at_s,
            position_m,
            rpy_rad: [0.0; 3],
        }
    }

    /// The reference attitude (body → world).
    pub fn rotation(&self) -> Matrix3<f64> {
        from_rpy(&Vector3::from(self.rpy_rad))
    }
}

/// Operator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// When to arm the companion, s (none: never).
    pub arm_at_s: Option<f64>,
    /// When to disarm it, s (none: never).
    pub disarm_at_s: Option<f64>,
    /// Resend period of the arm command until acknowledged, s.
    pub command_retry_s: f64,
    /// Rate at which the current reference is repeated, Hz.
    pub reference_hz: f64,
    /// Our system and component ids (a ground station).
    pub system_id: u8,
    pub component_id: u8,
    /// The companion's system and component ids (component 0: any).
    pub target_system: u8,
    pub target_component: u8,
    /// The reference-pose schedule.
    pub reference: Vec<ReferencePose>,
    /// Send nothing at all (no heartbeat, arming or reference): another ground station flies
    /// the vehicle.
    pub silent: bool,
    /// A trajectory file (`[[trajectory]]` tables; relative to the scenario file's folder).
    /// Times are seconds after the companion accepted the arm command.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trajectory_file: Option<PathBuf>,
    /// The trajectory inline, as `[[operator.trajectory]]` tables (not with `trajectory_file`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub trajectory: Vec<WaypointFile>,
    /// Stream the trajectory (true), or only score it: the firmware flies it from its own
    /// configuration (false).
    pub trajectory_stream: bool,
}

/// Capacity of the harness's trajectories, waypoints.
pub const TRAJECTORY_CAPACITY: usize = 1024;

/// The trajectory type of the harness.
pub type HarnessTrajectory = Trajectory<TRAJECTORY_CAPACITY>;

impl OperatorConfig {
    /// Whether a trajectory is configured (file or inline).
    pub fn has_trajectory(&self) -> bool {
        self.trajectory_file.is_some() || !self.trajectory.is_empty()
    }

    /// The configured waypoints, if any, checked as a trajectory file's; errors name `origin`
    /// and the field (`operator.trajectory_file`, `operator.trajectory[3].t_s`).
    pub fn waypoints(&self, origin: &str) -> Result<Option<Vec<Waypoint>>, InputError> {
        let bad = |field: &str, reason: String| Err(InputError::field(origin, field, reason));
        match (&self.trajectory_file, self.trajectory.is_empty()) {
            (Some(_), false) => bad(
                "operator.trajectory_file",
                "give a trajectory file or [[operator.trajectory]] tables, not both".into(),
            ),
            (Some(path), true) => match load_trajectory(path) {
                Ok(w) => Ok(Some(w)),
                Err(e) => bad("operator.trajectory_file", e.to_string()),
            },
            (None, false) => {
                check_waypoints(&self.trajectory, origin, "operator.trajectory")?;
                Ok(Some(
                    self.trajectory
                        .iter()
                        .copied()
                        .map(Waypoint::from)
                        .collect(),
                ))
            }
            (None, true) => Ok(None),
        }
    }

    /// The configured trajectory, if any, built (errors as [`Self::waypoints`]).
    pub fn build_trajectory(
        &self,
        origin: &str,
    ) -> Result<Option<Box<HarnessTrajectory>>, InputError> {
        let Some(wps) = self.waypoints(origin)? else {
            return Ok(None);
        };
        let field = if self.trajectory_file.is_some() {
            "operator.trajectory_file"
        } else {
            "operator.trajectory"
        };
        if let Some(i) = wps
            .iter()
            .position(|w| !w.position_m.iter().all(|x| x.is_finite() && x.abs() <= 1e4))
        {
            return Err(InputError::field(
                origin,
                field,
                format!("waypoint {i}: position must be finite, within ±10 km"),
            ));
        }
        HarnessTrajectory::new(&wps)
            .map(|t| Some(Box::new(t)))
            .map_err(|e| InputError::field(origin, field, e.to_string()))
    }

    /// Resolves a relative `trajectory_file` against `dir` (the scenario file's folder).
    pub fn resolve_paths(&mut self, dir: &Path) {
        if let Some(p) = &self.trajectory_file {
            if p.is_relative() {
                self.trajectory_file = Some(dir.join(p));
            }
        }
    }
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            arm_at_s: Some(2.0),
            disarm_at_s: None,
            command_retry_s: 1.0,
            reference_hz: 5.0,
            system_id: 255,
            component_id: 190,
            target_system: 1,
            target_component: 0,
            reference: vec![
                ReferencePose::level(0.0, [0.0, 0.0, 0.8]),
                ReferencePose::level(15.0, [0.0, -1.0, 0.8]),
                ReferencePose::level(25.0, [0.0, 1.0, 0.8]),
            ],
            silent: false,
            trajectory_file: None,
            trajectory: Vec::new(),
            trajectory_stream: true,
        }
    }
}

/// What the operator saw or did.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum OperatorEvent {
    ArmSent {
        arm: bool,
    },
    CommandAck {
        command: String,
        result: String,
    },
    ReferenceChanged {
        index: usize,
    },
    CompanionText {
        severity: String,
        text: String,
    },
    CompanionSeen {
        system_id: u32,
        component_id: u8,
    },
    /// The operator began streaming the trajectory (its first waypoint's time was reached).
    TrajectoryStarted {
        waypoints: usize,
    },
    /// The trajectory's last waypoint time was reached (its last pose is held from here on).
    TrajectoryEnded,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum ArmState {
    Idle,
    Pending { arm: bool, next_us: u64 },
    Done,
}

/// A fixed-size MAVLink text field as a string: NUL padding removed, empty if not UTF-8.
fn text_of<E>(field: Result<&str, E>) -> String {
    field.unwrap_or("").trim_end_matches('\0').to_string()
}

/// The ground-station operator.
#[derive(Debug, Clone)]
pub struct Operator {
    pub config: OperatorConfig,
    arm: ArmState,
    disarm_done: bool,
    next_heartbeat_us: u64,
    next_reference_us: u64,
    current_ref: Option<usize>,
    companion_seen: bool,
    events: Vec<(u64, OperatorEvent)>,
    /// Latest NAMED_VALUE_FLOAT values from the companion, by name.
    pub named_values: Vec<(String, f32)>,
    trajectory: Option<Box<HarnessTrajectory>>,
    /// When the companion first accepted the arm command, µs.
    arm_ack_us: Option<u64>,
    /// Streaming the trajectory: not yet, started, ended.
    traj_started: bool,
    traj_ended: bool,
}

impl Operator {
    /// The operator of `config`; its trajectory, if any, is built from it (an invalid one,
    /// which [`crate::scenario::Scenario::validate`] refuses, is left out).
    pub fn new(config: OperatorConfig) -> Self {
        let traj = config.build_trajectory("operator").ok().flatten();
        Self::with_trajectory(config, traj)
    }

    /// The operator of `config` flying `trajectory` (already built from it).
    pub fn with_trajectory(
        config: OperatorConfig,
        trajectory: Option<Box<HarnessTrajectory>>,
    ) -> Self {
        Self {
            config,
            arm: ArmState::Idle,
            disarm_done: false,
            next_heartbeat_us: 0,
            next_reference_us: 0,
            current_ref: None,
            companion_seen: false,
            events: Vec::new(),
            named_values: Vec::new(),
            trajectory,
            arm_ack_us: None,
            traj_started: false,
            traj_ended: false,
        }
    }

    /// The trajectory (streamed or only scored), if the scenario has one.
    pub fn trajectory(&self) -> Option<&HarnessTrajectory> {
        self.trajectory.as_deref()
    }

    /// When the companion first accepted the arm command (the trajectory clock's zero), µs.
    pub fn arm_ack_us(&self) -> Option<u64> {
        self.arm_ack_us
    }

    /// Time on the trajectory clock (s since the arm acknowledgement) at `now_us`, once the
    /// arm command was accepted.
    pub fn trajectory_time(&self, now_us: u64) -> Option<f64> {
        let ack = self.arm_ack_us?;
        Some((now_us as f64 - ack as f64) * 1e-6)
    }

    /// The trajectory sample in force at `now_us`: armed (after the acknowledgement) and from
    /// the first waypoint's time on; `None` before (the schedule applies) or without one.
    pub fn trajectory_sample(&self, now_us: u64) -> Option<Sample> {
        let traj = self.trajectory.as_deref()?;
        let t = self.trajectory_time(now_us)?;
        (t >= traj.start_s()).then(|| traj.sample(t))
    }

    /// The reference in force at `now_us` as (position m, roll-pitch-yaw rad), world z-up:
    /// the trajectory's sample once it runs, else the schedule's entry.
    pub fn reference_pose_at(&self, now_us: u64) -> Option<([f64; 3], [f64; 3])> {
        if let Some(s) = self.trajectory_sample(now_us) {
            let p = s.pose.pos;
            let e = rpy(&s.pose.rot);
            return Some(([p.x, p.y, p.z], [e.x, e.y, e.z]));
        }
        self.reference_at(now_us as f64 * 1e-6)
            .map(|r| (r.position_m, r.rpy_rad))
    }

    pub fn take_events(&mut self) -> Vec<(u64, OperatorEvent)> {
        std::mem::take(&mut self.events)
    }

    /// Index of the schedule entry in force at `t` (s).
    pub fn reference_index(&self, t: f64) -> Option<usize> {
        self.config
            .reference
            .iter()
            .enumerate()
            .filter(|(_, r)| r.at_s <= t)
            .max_by(|a, b| a.1.at_s.total_cmp(&b.1.at_s))
            .map(|(i, _)| i)
    }

    /// The reference pose in force at `t` (s).
    pub fn reference_at(&self, t: f64) -> Option<ReferencePose> {
        self.reference_index(t).map(|i| self.config.reference[i])
    }

    fn arm_command(&self, arm: bool) -> Msg {
        Msg::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: if arm { 1.0 } else { 0.0 },
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: self.config.target_system,
            target_component: self.config.target_component,
            ..COMMAND_LONG_DATA::default()
        })
    }

    fn reference_messages(&self, now_us: u64, r: &ReferencePose, out: &mut Vec<Msg>) {
        let p = world_to_ned(&Vector3::from(r.position_m));
        let rot = r.rotation();
        let yaw_ned = rpy(&rot_to_ned_frd(&rot)).z;
        let ms = (now_us / 1000) as u32;
        out.push(Msg::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: ms,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                yaw: yaw_ned as f32,
                type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                target_system: self.config.target_system,
                target_component: self.config.target_component,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
            },
        ));
        out.push(Msg::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: ms,
            q: attitude_quaternion(&rot),
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE,
            target_system: self.config.target_system,
            target_component: self.config.target_component,
            ..SET_ATTITUDE_TARGET_DATA::default()
        }));
    }

    /// The setpoints of trajectory sample `s`: position, velocity and acceleration (NED) with
    /// the yaw, and the attitude (FRD → NED) with the body rates (FRD).
    pub fn trajectory_messages(&self, now_us: u64, s: &Sample, out: &mut Vec<Msg>) {
        let p = world_to_ned(&s.pose.pos);
        let v = world_to_ned(&s.velocity_m_s);
        let a = world_to_ned(&s.accel_m_s2);
        let w = body_to_frd(&s.omega_rad_s);
        let yaw_ned = rpy(&rot_to_ned_frd(&s.pose.rot)).z;
        let ms = (now_us / 1000) as u32;
        out.push(Msg::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: ms,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
                afx: a.x as f32,
                afy: a.y as f32,
                afz: a.z as f32,
                yaw: yaw_ned as f32,
                yaw_rate: 0.0,
                type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                target_system: self.config.target_system,
                target_component: self.config.target_component,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            },
        ));
        out.push(Msg::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: ms,
            q: attitude_quaternion(&s.pose.rot),
            body_roll_rate: w.x as f32,
            body_pitch_rate: w.y as f32,
            body_yaw_rate: w.z as f32,
            thrust: 0.0,
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE,
            target_system: self.config.target_system,
            target_component: self.config.target_component,
            ..SET_ATTITUDE_TARGET_DATA::default()
        }));
    }

    /// Whether the trajectory is being streamed at `now_us` (armed, acknowledged, not
    /// disarming, from its first waypoint on).
    fn streaming(&self, now_us: u64) -> Option<Sample> {
        if !self.config.trajectory_stream || self.disarm_done || self.arm != ArmState::Done {
            return None;
        }
        self.trajectory_sample(now_us)
    }

    /// Appends what the operator sends at `now_us`.
    pub fn step(&mut self, now_us: u64, out: &mut Vec<Msg>) {
        if self.config.silent {
            return;
        }
        let t = now_us as f64 * 1e-6;
        if now_us >= self.next_heartbeat_us {
            self.next_heartbeat_us = now_us + 1_000_000;
            out.push(Msg::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_GCS,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        let idx = self.reference_index(t);
        let changed = idx != self.current_ref;
        let period_us = (1e6 / self.config.reference_hz.max(0.1)) as u64;
        if let Some(sample) = self.streaming(now_us) {
            let n = self.trajectory.as_deref().map_or(0, |tr| tr.len());
            let end = self.trajectory.as_deref().map_or(0.0, |tr| tr.end_s());
            if !self.traj_started {
                self.traj_started = true;
                self.next_reference_us = now_us;
                self.events
                    .push((now_us, OperatorEvent::TrajectoryStarted { waypoints: n }));
            }
            if !self.traj_ended && sample.t_s >= end {
                self.traj_ended = true;
                self.events.push((now_us, OperatorEvent::TrajectoryEnded));
            }
            if now_us >= self.next_reference_us {
                self.trajectory_messages(now_us, &sample, out);
                self.next_reference_us = now_us + period_us;
            }
        } else if let Some(i) = idx {
            if changed || now_us >= self.next_reference_us {
                let r = self.config.reference[i];
                self.reference_messages(now_us, &r, out);
                self.next_reference_us = now_us + period_us;
            }
            if changed {
                self.events
                    .push((now_us, OperatorEvent::ReferenceChanged { index: i }));
            }
        }
        self.current_ref = idx;
        if let (ArmState::Idle, Some(at)) = (self.arm, self.config.arm_at_s) {
            if t >= at {
                self.arm = ArmState::Pending {
                    arm: true,
                    next_us: now_us,
                };
            }
        }
        if let (false, Some(at)) = (self.disarm_done, self.config.disarm_at_s) {
            if t >= at {
                self.disarm_done = true;
                self.arm = ArmState::Pending {
                    arm: false,
                    next_us: now_us,
                };
            }
        }
        if let ArmState::Pending { arm, next_us } = self.arm {
            if now_us >= next_us {
                out.push(self.arm_command(arm));
                self.events.push((now_us, OperatorEvent::ArmSent { arm }));
                let retry = (self.config.command_retry_s.max(0.05) * 1e6) as u64;
                self.arm = ArmState::Pending {
                    arm,
                    next_us: now_us + retry,
                };
            }
        }
    }

    /// Handles one message from the companion.
    pub fn handle(&mut self, now_us: u64, header: &MavHeader, msg: &Msg) {
        if header.system_id == u32::from(self.config.system_id)
            && header.component_id == self.config.component_id
        {
            return;
        }
        if !self.companion_seen {
            self.companion_seen = true;
            self.events.push((
                now_us,
                OperatorEvent::CompanionSeen {
                    system_id: header.system_id,
                    component_id: header.component_id,
                },
            ));
        }
        match msg {
            Msg::COMMAND_ACK(a) => {
                if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM {
                    if let ArmState::Pending { arm, .. } = self.arm {
                        if a.result == MavResult::MAV_RESULT_ACCEPTED {
                            self.arm = ArmState::Done;
                            if arm && self.arm_ack_us.is_none() {
                                self.arm_ack_us = Some(now_us);
                            }
                        }
                    }
                }
                self.events.push((
                    now_us,
                    OperatorEvent::CommandAck {
                        command: format!("{:?}", a.command),
                        result: format!("{:?}", a.result),
                    },
                ));
            }
            Msg::STATUSTEXT(s) => {
                self.events.push((
                    now_us,
                    OperatorEvent::CompanionText {
                        severity: format!("{:?}", s.severity),
                        text: text_of(s.text.to_str()),
                    },
                ));
            }
            Msg::NAMED_VALUE_FLOAT(v) => {
                let name = text_of(v.name.to_str());
                match self.named_values.iter_mut().find(|(n, _)| *n == name) {
                    Some(e) => e.1 = v.value,
                    None => self.named_values.push((name, v.value)),
                }
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fahex_core::lie::log_so3;
    use mavlink::dialects::common::COMMAND_ACK_DATA;

    const ACK_US: u64 = 600_000;

    /// An operator with a 2 s pitching, moving trajectory from 1 s to 3 s on the ack clock,
    /// armed and acknowledged at `ACK_US`.
    fn armed_operator(stream: bool) -> Operator {
        let config = OperatorConfig {
            arm_at_s: Some(0.5),
            reference_hz: 20.0,
            reference: vec![ReferencePose::level(0.0, [0.0, 0.0, 0.8])],
            trajectory: vec![
                WaypointFile {
                    t_s: 1.0,
                    position_m: [0.0, 0.0, 0.8],
                    rpy_rad: [0.0; 3],
                },
                WaypointFile {
                    t_s: 3.0,
                    position_m: [1.0, 0.5, 1.0],
                    rpy_rad: [0.0, 0.4, 0.0],
                },
            ],
            trajectory_stream: stream,
            ..OperatorConfig::default()
        };
        let mut op = Operator::new(config);
        assert!(op.trajectory().is_some());
        let mut out = Vec::new();
        op.step(500_000, &mut out);
        assert!(out.iter().any(|m| matches!(m, Msg::COMMAND_LONG(_))));
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let ack = Msg::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_ACCEPTED,
            ..COMMAND_ACK_DATA::default()
        });
        op.handle(ACK_US, &header, &ack);
        assert_eq!(op.arm_ack_us(), Some(ACK_US));
        op
    }

    fn setpoints(out: &[Msg]) -> (SET_POSITION_TARGET_LOCAL_NED_DATA, SET_ATTITUDE_TARGET_DATA) {
        let p = out.iter().find_map(|m| match m {
            Msg::SET_POSITION_TARGET_LOCAL_NED(p) => Some(p.clone()),
            _ => None,
        });
        let a = out.iter().find_map(|m| match m {
            Msg::SET_ATTITUDE_TARGET(a) => Some(a.clone()),
            _ => None,
        });
        (p.unwrap(), a.unwrap())
    }

    fn close(a: f32, b: f64, tol: f64) -> bool {
        (f64::from(a) - b).abs() < tol
    }

    #[test]
    fn the_trajectory_is_streamed_from_its_first_waypoint_on_the_ack_clock() {
        let mut op = armed_operator(true);
        let mut out = Vec::new();
        // Before the first waypoint (ack + 1 s): the schedule's hover, position only.
        op.step(ACK_US + 900_000, &mut out);
        let (p, _) = setpoints(&out);
        assert!(p
            .type_mask
            .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE));
        assert!(close(p.z, -0.8, 1e-6));
        // Half way along: the sample at 2 s on the ack clock, with its derivatives.
        out.clear();
        let now = ACK_US + 2_000_000;
        op.step(now, &mut out);
        let (p, a) = setpoints(&out);
        assert_eq!(
            p.type_mask,
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        );
        assert_eq!(p.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(
            a.type_mask,
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
        );
        assert_eq!(a.thrust_body, [0.0; 3]);
        let tr = op.trajectory().unwrap().clone();
        let s = tr.sample(2.0);
        // NED by hand: (x, −y, −z); velocity and acceleration by central differences.
        let h = 1e-4;
        let pos = |t: f64| tr.sample(t).pose.pos;
        let v = (pos(2.0 + h) - pos(2.0 - h)) / (2.0 * h);
        let acc = (pos(2.0 + h) - 2.0 * pos(2.0) + pos(2.0 - h)) / (h * h);
        assert!(close(p.x, s.pose.pos.x, 1e-6) && close(p.y, -s.pose.pos.y, 1e-6));
        assert!(close(p.z, -s.pose.pos.z, 1e-6));
        assert!(v.norm() > 0.3, "moving: {v}");
        assert!(close(p.vx, v.x, 1e-5) && close(p.vy, -v.y, 1e-5) && close(p.vz, -v.z, 1e-5));
        assert!(
            close(p.afx, acc.x, 1e-3) && close(p.afy, -acc.y, 1e-3) && close(p.afz, -acc.z, 1e-3)
        );
        assert!(close(p.yaw, 0.0, 1e-6));
        // Body rates: ω from the attitude's difference, then FRD (x, −y, −z) by hand.
        let rot = |t: f64| tr.sample(t).pose.rot;
        let w = log_so3(&(rot(2.0 - h).transpose() * rot(2.0 + h))) / (2.0 * h);
        assert!(w.y > 0.2, "pitching: {w}");
        assert!(close(a.body_roll_rate, w.x, 1e-5));
        assert!(close(a.body_pitch_rate, -w.y, 1e-5));
        assert!(close(a.body_yaw_rate, -w.z, 1e-5));
        // The attitude: a pitch θ about world y (west, z-up; nose down for θ > 0) is −θ about
        // NED y (east): the quaternion (cos θ/2, 0, −sin θ/2, 0).
        let pitch = crate::geom::rpy(&s.pose.rot).y;
        assert!(pitch > 0.1, "{pitch}");
        let q = a.q;
        assert!(close(q[0], (pitch / 2.0).cos(), 1e-6) && close(q[2], -(pitch / 2.0).sin(), 1e-6));
        // At the reference rate: nothing 10 ms later, the next sample 50 ms later.
        out.clear();
        op.step(now + 10_000, &mut out);
        assert!(out
            .iter()
            .all(|m| !matches!(m, Msg::SET_POSITION_TARGET_LOCAL_NED(_))));
        op.step(now + 50_000, &mut out);
        let (p, _) = setpoints(&out);
        assert!(close(p.x, tr.sample(2.05).pose.pos.x, 1e-6));
        // After the last waypoint: its pose at rest.
        out.clear();
        op.step(ACK_US + 3_500_000, &mut out);
        let (p, a) = setpoints(&out);
        assert!(close(p.x, 1.0, 1e-6) && close(p.y, -0.5, 1e-6) && close(p.z, -1.0, 1e-6));
        assert_eq!(
            (p.vx, p.vy, p.vz, p.afx, p.afy, p.afz),
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        );
        assert_eq!(
            (a.body_roll_rate, a.body_pitch_rate, a.body_yaw_rate),
            (0.0, 0.0, 0.0)
        );
        let ev: Vec<OperatorEvent> = op.take_events().into_iter().map(|e| e.1).collect();
        let started = ev
            .iter()
            .position(|e| *e == OperatorEvent::TrajectoryStarted { waypoints: 2 })
            .unwrap();
        let ended = ev
            .iter()
            .position(|e| *e == OperatorEvent::TrajectoryEnded)
            .unwrap();
        assert!(started < ended);
        // The logged reference is the trajectory's.
        let (rp, _) = op.reference_pose_at(ACK_US + 2_000_000).unwrap();
        assert_eq!(rp, [s.pose.pos.x, s.pose.pos.y, s.pose.pos.z]);
    }

    #[test]
    fn a_trajectory_the_firmware_flies_is_not_streamed_but_is_the_reference() {
        let mut op = armed_operator(false);
        let mut out = Vec::new();
        op.step(ACK_US + 2_000_000, &mut out);
        let (p, _) = setpoints(&out);
        assert!(close(p.x, 0.0, 1e-9) && close(p.z, -0.8, 1e-6));
        assert!(p
            .type_mask
            .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE));
        let (rp, _) = op.reference_pose_at(ACK_US + 2_000_000).unwrap();
        let s = op.trajectory().unwrap().sample(2.0);
        assert_eq!(rp, [s.pose.pos.x, s.pose.pos.y, s.pose.pos.z]);
        assert!(op
            .take_events()
            .iter()
            .all(|e| !matches!(e.1, OperatorEvent::TrajectoryStarted { .. })));
    }
}
