//! Shared helpers of the harness's integration tests: a minimal companion that speaks the
//! low-level link.

#![allow(dead_code)]

use fahex_sim::core::frames::body_to_frd;
use fahex_sim::mavio::Msg;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavModeFlag, MavState, MavType,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
};
use mavlink::MavHeader;
use nalgebra::Vector3;

/// The companion's header (same system as the vehicle, onboard-computer component).
pub fn companion() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    }
}

pub fn heartbeat() -> Msg {
    Msg::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

pub fn arm(on: bool) -> Msg {
    Msg::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: if on { 1.0 } else { 0.0 },
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        ..COMMAND_LONG_DATA::default()
    })
}

/// SET_ATTITUDE_TARGET for body force `force` (N, body z-up) and body rate `rate` (rad/s).
pub fn setpoint(force: Vector3<f64>, rate: Vector3<f64>, f_max: f64) -> Msg {
    let f = body_to_frd(&force) / (6.0 * f_max);
    let w = body_to_frd(&rate);
    Msg::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: 0,
        q: [1.0, 0.0, 0.0, 0.0],
        body_roll_rate: w.x as f32,
        body_pitch_rate: w.y as f32,
        body_yaw_rate: w.z as f32,
        thrust: 0.0,
        target_system: 1,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
        thrust_body: [f.x as f32, f.y as f32, f.z as f32],
    })
}
