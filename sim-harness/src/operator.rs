//! The operator at the ground station: on the GCS link the harness sends HEARTBEAT, arms the
//! companion with COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (repeated until acknowledged) and
//! streams the reference pose of the schedule as SET_POSITION_TARGET_LOCAL_NED plus
//! SET_ATTITUDE_TARGET, so the firmware needs no test-only input. It also listens to what the
//! companion reports (COMMAND_ACK, STATUSTEXT, NAMED_VALUE_FLOAT).

use fahex_core::frames::{rot_to_ned_frd, world_to_ned};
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
        }
    }
}

/// What the operator saw or did.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum OperatorEvent {
    ArmSent { arm: bool },
    CommandAck { command: String, result: String },
    ReferenceChanged { index: usize },
    CompanionText { severity: String, text: String },
    CompanionSeen { system_id: u32, component_id: u8 },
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
}

impl Operator {
    pub fn new(config: OperatorConfig) -> Self {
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
        }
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
        if let Some(i) = idx {
            if changed || now_us >= self.next_reference_us {
                let r = self.config.reference[i];
                self.reference_messages(now_us, &r, out);
                let p = (1e6 / self.config.reference_hz.max(0.1)) as u64;
                self.next_reference_us = now_us + p;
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
                    if let ArmState::Pending { .. } = self.arm {
                        if a.result == MavResult::MAV_RESULT_ACCEPTED {
                            self.arm = ArmState::Done;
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
