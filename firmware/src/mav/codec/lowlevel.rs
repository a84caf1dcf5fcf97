//! The motion capture's and the low-level controller's messages, and what goes to the
//! low-level controller.

use fahex_core::failsafe::Mode;
use fahex_core::frames::{body_to_frd, frd_to_body, ned_to_world, quat_from_ned_frd};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, HighresImuUpdatedFlags, MavAutopilot, MavCmd, MavMessage, MavModeFlag,
    MavState, MavType, COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
};
use nalgebra::Vector3;

use super::{f64x4, ms, wire_f32, Codec, Decoded};
use crate::flight::{Input, LowLevelMsg};

/// A message on the motion-capture link.
pub(super) fn decode_mocap(t_s: f64, m: &MavMessage) -> Decoded {
    match m {
        MavMessage::ATT_POS_MOCAP(d) => {
            let p = ned_to_world(&Vector3::new(d.x.into(), d.y.into(), d.z.into()));
            Decoded::Input(Input::Mocap {
                t_s,
                capture_s: (d.time_usec > 0).then_some(d.time_usec as f64 * 1e-6),
                q: quat_from_ned_frd(f64x4(d.q)),
                p: [p.x, p.y, p.z],
            })
        }
        MavMessage::HEARTBEAT(_) => Decoded::Ignored,
        _ => Decoded::Unexpected,
    }
}

/// A message on the low-level link.
pub(super) fn decode_autopilot(t_s: f64, m: &MavMessage) -> Decoded {
    match m {
        MavMessage::HEARTBEAT(d) => Decoded::Input(Input::LowLevelHeartbeat {
            t_s,
            armed: d
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
        }),
        MavMessage::ATTITUDE_QUATERNION(d) => {
            let w = frd_to_body(&Vector3::new(
                d.rollspeed.into(),
                d.pitchspeed.into(),
                d.yawspeed.into(),
            ));
            Decoded::Input(Input::LowLevelAttitude {
                t_s,
                q: quat_from_ned_frd(f64x4([d.q1, d.q2, d.q3, d.q4])),
                omega: [w.x, w.y, w.z],
            })
        }
        MavMessage::HIGHRES_IMU(d) => {
            let acc = HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XACC
                | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YACC
                | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZACC;
            if d.fields_updated.contains(acc) {
                let a = frd_to_body(&Vector3::new(d.xacc.into(), d.yacc.into(), d.zacc.into()));
                Decoded::Input(Input::LowLevelImu {
                    t_s,
                    specific_force: [a.x, a.y, a.z],
                })
            } else {
                Decoded::Input(Input::LowLevelAlive { t_s })
            }
        }
        _ => Decoded::Input(Input::LowLevelAlive { t_s }),
    }
}

impl Codec {
    fn heartbeat(&self, mode: Mode) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if mode != Mode::Disarmed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let (custom, status) = match mode {
            Mode::Disarmed => (0, MavState::MAV_STATE_STANDBY),
            Mode::Nominal => (1, MavState::MAV_STATE_ACTIVE),
            Mode::Fallback(_) => (2, MavState::MAV_STATE_CRITICAL),
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: custom,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        })
    }

    /// The message for the low-level controller; `f_max` (N) normalises the force.
    pub fn encode_low_level(&self, m: &LowLevelMsg, f_max: f64, t_s: f64) -> MavMessage {
        match m {
            LowLevelMsg::Heartbeat { active } => self.heartbeat(if *active {
                Mode::Nominal
            } else {
                Mode::Disarmed
            }),
            LowLevelMsg::Setpoint(sp) => {
                let rate = body_to_frd(&sp.rate);
                let thrust = body_to_frd(&sp.thrust_normalized(f_max));
                MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                    time_boot_ms: ms(t_s),
                    q: [1.0, 0.0, 0.0, 0.0],
                    body_roll_rate: wire_f32(rate.x),
                    body_pitch_rate: wire_f32(rate.y),
                    body_yaw_rate: wire_f32(rate.z),
                    thrust: 0.0,
                    target_system: self.system_id,
                    target_component: self.low_level_component_id,
                    type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
                        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
                    thrust_body: [wire_f32(thrust.x), wire_f32(thrust.y), wire_f32(thrust.z)],
                })
            }
            LowLevelMsg::Arm(arm) => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: if *arm { 1.0 } else { 0.0 },
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                target_system: self.system_id,
                target_component: self.low_level_component_id,
                ..COMMAND_LONG_DATA::default()
            }),
        }
    }
}
