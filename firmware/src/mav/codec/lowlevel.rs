//! The motion capture's and the low-level controller's messages, and what goes to the
//! low-level controller.

use fahex_core::failsafe::Mode;
use fahex_core::frames::{
    body_to_frd, frd_to_body, ned_to_world, quat_from_ned_frd, quat_to_ned_frd,
};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, HighresImuUpdatedFlags, MavAutopilot, MavCmd, MavMessage, MavModeFlag,
    MavResult, MavState, MavType, COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
};
use nalgebra::Vector3;

use super::{f64x4, ms, odometry_message, wire_f32, Codec, Decoded, OdometryQuality};
use crate::flight::{offboard::PX4_MAIN_MODE_OFFBOARD, Input, LowLevelCommand, LowLevelMsg};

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
            custom_mode: d.custom_mode,
        }),
        MavMessage::COMMAND_ACK(d) => Decoded::Input(Input::LowLevelAck {
            t_s,
            command: match d.command {
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => LowLevelCommand::ArmDisarm,
                MavCmd::MAV_CMD_DO_SET_MODE => LowLevelCommand::SetMode,
                _ => LowLevelCommand::Other,
            },
            accepted: d.result == MavResult::MAV_RESULT_ACCEPTED,
            result: d.result as u8,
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
        MavMessage::ESC_STATUS(d) => Decoded::Input(Input::LowLevelEscStatus {
            t_s,
            first: d.index,
            rpm: d.rpm,
        }),
        MavMessage::ESC_INFO(d) => Decoded::Input(Input::LowLevelEscInfo {
            t_s,
            first: d.index,
            count: d.count,
            online: d.info,
            failure_flags: d.failure_flags,
        }),
        _ => Decoded::Input(Input::LowLevelAlive { t_s }),
    }
}

/// MAV_CMD_COMPONENT_ARM_DISARM's param2 that makes PX4 disarm even in flight.
pub const PX4_FORCE_DISARM: f32 = 21196.0;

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

    /// The message for the low-level controller; `f_max` (N) normalises the force of the
    /// default protocol (by 6 f_max), [`Codec::px4_thrust_scale_n`] that of PX4's.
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
            LowLevelMsg::Attitude(a) => {
                let scale = Vector3::from(self.px4_thrust_scale_n);
                let thrust = body_to_frd(&a.setpoint.force.component_div(&scale));
                let q = quat_to_ned_frd(a.q);
                MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                    time_boot_ms: ms(t_s),
                    q: q.map(wire_f32),
                    body_roll_rate: 0.0,
                    body_pitch_rate: 0.0,
                    // PX4 reads it as the yaw-rate feed-forward about NED's down axis.
                    body_yaw_rate: wire_f32(-a.yaw_rate),
                    thrust: 0.0,
                    target_system: self.system_id,
                    target_component: self.low_level_component_id,
                    type_mask:
                        AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
                            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
                    thrust_body: [wire_f32(thrust.x), wire_f32(thrust.y), wire_f32(thrust.z)],
                })
            }
            LowLevelMsg::RequestOffboard => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                // Base mode: custom mode enabled; custom main mode OFFBOARD.
                param1: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                param2: f32::from(PX4_MAIN_MODE_OFFBOARD),
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                target_system: self.system_id,
                target_component: self.low_level_component_id,
                ..COMMAND_LONG_DATA::default()
            }),
            LowLevelMsg::Odometry {
                t_s,
                q,
                p,
                v_body,
                omega,
            } => self.odometry(*t_s, *q, *p, *v_body, *omega),
            // The firmware's disarm is final (its failsafe rules, a crash, or the operator's
            // disarm accepted by its rules), so it carries PX4's force code: PX4 refuses a plain
            // disarm in the air ("Disarming denied: not landed"). The default stand-in ignores
            // param2.
            LowLevelMsg::Arm(arm) => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: if *arm { 1.0 } else { 0.0 },
                param2: if *arm { 0.0 } else { PX4_FORCE_DISARM },
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                target_system: self.system_id,
                target_component: self.low_level_component_id,
                ..COMMAND_LONG_DATA::default()
            }),
        }
    }
}

impl Codec {
    /// ODOMETRY for PX4's estimator: pose in the lab's NED frame (lab x taken as north), body
    /// velocity and rates in FRD, the configured pose variances on the covariance diagonal.
    fn odometry(
        &self,
        t_s: f64,
        q: [f64; 4],
        p: [f64; 3],
        v_body: [f64; 3],
        omega: [f64; 3],
    ) -> MavMessage {
        // Upper-right triangles of 6×6 matrices, row-major: the diagonal is at 0, 6, 11, 15,
        // 18, 20.
        const DIAGONAL: [usize; 6] = [0, 6, 11, 15, 18, 20];
        let var_p = wire_f32(self.odometry_std[0].powi(2));
        let var_a = wire_f32(self.odometry_std[1].powi(2));
        let mut pose_covariance = [0.0; 21];
        let mut velocity_covariance = [0.0; 21];
        for (k, i) in DIAGONAL.into_iter().enumerate() {
            pose_covariance[i] = if k < 3 { var_p } else { var_a };
            // The velocity is the loop's estimate, not a measurement: one unit of variance
            // marks it as weak (PX4 fuses it only with EKF2_EV_CTRL bit 2 set).
            velocity_covariance[i] = 1.0;
        }
        let quality = OdometryQuality {
            pose_covariance,
            velocity_covariance,
            quality: 100,
        };
        odometry_message(t_s, p, q, v_body, omega, quality)
    }
}
