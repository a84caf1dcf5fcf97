//! Conversion between MAVLink messages and the flight loop's typed inputs and outputs. This is
//! the only place where NED/FRD appear (docs/design.md, "Conventions"): positions `p_ned = (x, −y, −z)`,
//! body vectors `(x, −y, −z)`, quaternions `(w, x, −y, −z)`, yaw `ψ_ned = −ψ`.

use fahex_core::failsafe::Mode;
use fahex_core::frames::{
    body_to_frd, frd_to_body, ned_to_world, quat_from_ned_frd, quat_to_ned_frd, world_to_ned,
};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, HighresImuUpdatedFlags, MavAutopilot, MavCmd, MavFrame, MavMessage,
    MavModeFlag, MavResult, MavSeverity, MavState, MavType, PositionTargetTypemask,
    ATTITUDE_QUATERNION_DATA, COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, NAMED_VALUE_FLOAT_DATA, SET_ATTITUDE_TARGET_DATA, STATUSTEXT_DATA,
};
use mavlink::MavHeader;
use nalgebra::Vector3;
use num_traits::FromPrimitive;

use crate::flight::{AckResult, GcsMsg, Input, LowLevelMsg, Peer, Severity};
use crate::reference::ReferenceRequest;

/// `x` as the `float` of a MAVLink field: rounded to nearest, and a finite value beyond the
/// range of `f32` saturated to `±f32::MAX` instead of becoming an infinity (a plain `as` cast
/// turns e.g. a cost of 1e40 into `inf`, which ground stations cannot plot or compare).
pub fn wire_f32(x: f64) -> f32 {
    if x.is_finite() {
        x.clamp(-f64::from(f32::MAX), f64::from(f32::MAX)) as f32
    } else {
        x as f32
    }
}

/// Which link a message arrived on (decides how it is read).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkRole {
    Autopilot,
    Mocap,
    Gcs,
}

/// Identities used to address and check messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Codec {
    pub system_id: u8,
    pub component_id: u8,
    pub low_level_component_id: u8,
}

/// What a received message means to the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    Input(Input),
    /// Valid but not for us (other target, heartbeat of a ground station): ignored.
    Ignored,
    /// Not a message this link should carry (counted).
    Unexpected,
}

fn ms(t_s: f64) -> u32 {
    if t_s.is_finite() && t_s > 0.0 {
        (t_s * 1e3) as u64 as u32
    } else {
        0
    }
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn f64x4(q: [f32; 4]) -> [f64; 4] {
    [q[0].into(), q[1].into(), q[2].into(), q[3].into()]
}

impl Codec {
    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        target_system == self.system_id
            && (target_component == self.component_id || target_component == 0)
    }

    /// Reads a message received at `t_s` on a link with the given role.
    pub fn decode(&self, role: LinkRole, t_s: f64, h: &MavHeader, m: &MavMessage) -> Decoded {
        let peer = Peer {
            system_id: u8::try_from(h.system_id).unwrap_or(u8::MAX),
            component_id: h.component_id,
        };
        match role {
            LinkRole::Mocap => match m {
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
            },
            LinkRole::Autopilot => match m {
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
                        let a =
                            frd_to_body(&Vector3::new(d.xacc.into(), d.yacc.into(), d.zacc.into()));
                        Decoded::Input(Input::LowLevelImu {
                            t_s,
                            specific_force: [a.x, a.y, a.z],
                        })
                    } else {
                        Decoded::Input(Input::LowLevelAlive { t_s })
                    }
                }
                _ => Decoded::Input(Input::LowLevelAlive { t_s }),
            },
            LinkRole::Gcs => match m {
                MavMessage::COMMAND_LONG(c) => {
                    if !self.for_us(c.target_system, c.target_component) {
                        return Decoded::Ignored;
                    }
                    if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM {
                        if c.param1 == 1.0 {
                            Decoded::Input(Input::ArmDisarm {
                                from: peer,
                                arm: true,
                            })
                        } else if c.param1 == 0.0 {
                            Decoded::Input(Input::ArmDisarm {
                                from: peer,
                                arm: false,
                            })
                        } else {
                            Decoded::Input(Input::UnsupportedCommand {
                                from: peer,
                                command: c.command as u32,
                            })
                        }
                    } else {
                        Decoded::Input(Input::UnsupportedCommand {
                            from: peer,
                            command: c.command as u32,
                        })
                    }
                }
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
                    if !self.for_us(s.target_system, s.target_component) {
                        return Decoded::Ignored;
                    }
                    let pos_ignored = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE;
                    if s.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED
                        || s.type_mask.intersects(pos_ignored)
                    {
                        return Decoded::Unexpected;
                    }
                    let p = ned_to_world(&Vector3::new(s.x.into(), s.y.into(), s.z.into()));
                    let yaw = (!s
                        .type_mask
                        .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE))
                    .then_some(-f64::from(s.yaw));
                    Decoded::Input(Input::Reference {
                        from: peer,
                        request: ReferenceRequest::Position {
                            p: [p.x, p.y, p.z],
                            yaw,
                        },
                    })
                }
                MavMessage::SET_ATTITUDE_TARGET(s) => {
                    if !self.for_us(s.target_system, s.target_component) {
                        return Decoded::Ignored;
                    }
                    if s.type_mask
                        .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
                    {
                        return Decoded::Unexpected;
                    }
                    Decoded::Input(Input::Reference {
                        from: peer,
                        request: ReferenceRequest::Attitude {
                            q: quat_from_ned_frd(f64x4(s.q)),
                        },
                    })
                }
                MavMessage::HEARTBEAT(_) => Decoded::Ignored,
                _ => Decoded::Ignored,
            },
        }
    }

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

    /// The message for the ground stations.
    pub fn encode_gcs(&self, m: &GcsMsg) -> MavMessage {
        match m {
            GcsMsg::Heartbeat { mode } => self.heartbeat(*mode),
            GcsMsg::Attitude { t_s, q, omega } => {
                let q = quat_to_ned_frd(*q);
                let w = body_to_frd(&v3(*omega));
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: ms(*t_s),
                    q1: wire_f32(q[0]),
                    q2: wire_f32(q[1]),
                    q3: wire_f32(q[2]),
                    q4: wire_f32(q[3]),
                    rollspeed: wire_f32(w.x),
                    pitchspeed: wire_f32(w.y),
                    yawspeed: wire_f32(w.z),
                    repr_offset_q: [0.0; 4],
                })
            }
            GcsMsg::Position { t_s, p, v } => {
                let p = world_to_ned(&v3(*p));
                let v = world_to_ned(&v3(*v));
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: ms(*t_s),
                    x: wire_f32(p.x),
                    y: wire_f32(p.y),
                    z: wire_f32(p.z),
                    vx: wire_f32(v.x),
                    vy: wire_f32(v.y),
                    vz: wire_f32(v.z),
                })
            }
            GcsMsg::Named { t_s, name, value } => {
                MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                    time_boot_ms: ms(*t_s),
                    value: *value,
                    name: (*name).into(),
                })
            }
            GcsMsg::Status { severity, text } => MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: match severity {
                    Severity::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
                    Severity::Warning => MavSeverity::MAV_SEVERITY_WARNING,
                    Severity::Info => MavSeverity::MAV_SEVERITY_INFO,
                },
                text: text.as_str().into(),
                ..STATUSTEXT_DATA::default()
            }),
            GcsMsg::Ack {
                to,
                command,
                result,
            } => MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::from_u32(*command).unwrap_or_default(),
                result: match result {
                    AckResult::Accepted => MavResult::MAV_RESULT_ACCEPTED,
                    AckResult::TemporarilyRejected => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    AckResult::Unsupported => MavResult::MAV_RESULT_UNSUPPORTED,
                },
                target_system: to.system_id,
                target_component: to.component_id,
                ..COMMAND_ACK_DATA::default()
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Setpoint;
    use mavlink::dialects::common::{ATT_POS_MOCAP_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA};

    fn codec() -> Codec {
        Codec {
            system_id: 1,
            component_id: 191,
            low_level_component_id: 1,
        }
    }

    fn gcs_header() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        }
    }

    /// Values beyond the range of `f32` reach the wire as `±f32::MAX`, not as infinities;
    /// values inside it are the nearest `f32`, as with a cast.
    #[test]
    fn wire_floats_saturate_instead_of_overflowing() {
        assert_eq!(wire_f32(1e40), f32::MAX);
        assert_eq!(wire_f32(-1e300), -f32::MAX);
        assert_eq!(wire_f32(f64::from(f32::MAX)), f32::MAX);
        for x in [0.0, -0.0, 1.0 / 3.0, -2.5e-39, 3.4e38, 123_456.789] {
            assert_eq!(wire_f32(x).to_bits(), (x as f32).to_bits(), "{x}");
        }
        let m = codec().encode_gcs(&GcsMsg::Position {
            t_s: 1.0,
            p: [1e300, 2.0, -1e39],
            v: [0.0, -1e50, 0.0],
        });
        let MavMessage::LOCAL_POSITION_NED(d) = m else {
            panic!("{m:?}")
        };
        // NED: (x, −y, −z).
        assert_eq!((d.x, d.y, d.z), (f32::MAX, -2.0, f32::MAX));
        assert_eq!((d.vx, d.vy, d.vz), (0.0, f32::MAX, 0.0));
    }

    #[test]
    fn mocap_is_converted_from_ned() {
        // Body yawed by +0.3 rad about world z-up at (1, 2, 3): in NED, yaw −0.3 at (1, −2, −3).
        let (s, c) = (0.15f32.sin(), 0.15f32.cos());
        let m = MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
            q: [c, 0.0, 0.0, -s],
            x: 1.0,
            y: -2.0,
            z: -3.0,
            ..ATT_POS_MOCAP_DATA::default()
        });
        match codec().decode(LinkRole::Mocap, 0.5, &gcs_header(), &m) {
            Decoded::Input(Input::Mocap { t_s, q, p, .. }) => {
                assert_eq!(t_s, 0.5);
                assert_eq!(p, [1.0, 2.0, 3.0]);
                assert!((q[3] - f64::from(s)).abs() < 1e-7 && (q[0] - f64::from(c)).abs() < 1e-7);
            }
            other => panic!("{other:?}"),
        }
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert_eq!(
            codec().decode(LinkRole::Mocap, 0.5, &gcs_header(), &hb),
            Decoded::Ignored
        );
        let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA::default());
        assert_eq!(
            codec().decode(LinkRole::Mocap, 0.5, &gcs_header(), &cmd),
            Decoded::Unexpected
        );
    }

    #[test]
    fn setpoint_follows_the_interface_table() {
        let sp = Setpoint {
            rate: Vector3::new(0.1, 0.2, 0.3),
            force: Vector3::new(1.8, -3.6, 9.0),
            saturated: false,
        };
        match codec().encode_low_level(&LowLevelMsg::Setpoint(sp), 3.0, 1.0) {
            MavMessage::SET_ATTITUDE_TARGET(s) => {
                assert_eq!(
                    [s.body_roll_rate, s.body_pitch_rate, s.body_yaw_rate],
                    [0.1, -0.2, -0.3]
                );
                let want = [0.1f32, 0.2, -0.5];
                for (got, want) in s.thrust_body.iter().zip(want) {
                    assert!((got - want).abs() < 1e-6);
                }
                assert_eq!((s.target_system, s.target_component), (1, 1));
                assert!(s
                    .type_mask
                    .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE));
                assert!(s
                    .type_mask
                    .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET));
                assert_eq!(s.time_boot_ms, 1000);
            }
            other => panic!("{other:?}"),
        }
        match codec().encode_low_level(&LowLevelMsg::Heartbeat { active: false }, 3.0, 0.0) {
            MavMessage::HEARTBEAT(h) => assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn gcs_commands_and_references() {
        let c = codec();
        let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 191,
            ..COMMAND_LONG_DATA::default()
        });
        assert_eq!(
            c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &arm),
            Decoded::Input(Input::ArmDisarm {
                from: Peer {
                    system_id: 255,
                    component_id: 190
                },
                arm: true
            })
        );
        // Addressed to another vehicle: ignored.
        let other = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 2,
            ..COMMAND_LONG_DATA::default()
        });
        assert_eq!(
            c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &other),
            Decoded::Ignored
        );
        let sp = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: 0.5,
            y: 1.0,
            z: -0.8,
            yaw: 0.25,
            target_system: 1,
            target_component: 191,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: PositionTargetTypemask::empty(),
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
        });
        match c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &sp) {
            Decoded::Input(Input::Reference {
                request: ReferenceRequest::Position { p, yaw },
                ..
            }) => {
                assert!((p[0] - 0.5).abs() < 1e-7 && (p[1] + 1.0).abs() < 1e-7);
                assert!((p[2] - 0.8).abs() < 1e-7);
                assert!((yaw.unwrap() + 0.25).abs() < 1e-7);
            }
            other => panic!("{other:?}"),
        }
        let ack = c.encode_gcs(&GcsMsg::Ack {
            to: Peer {
                system_id: 255,
                component_id: 190,
            },
            command: crate::flight::CMD_ARM_DISARM,
            result: AckResult::Accepted,
        });
        match ack {
            MavMessage::COMMAND_ACK(a) => {
                assert_eq!(a.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
                assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED);
                assert_eq!((a.target_system, a.target_component), (255, 190));
            }
            other => panic!("{other:?}"),
        }
    }
}
