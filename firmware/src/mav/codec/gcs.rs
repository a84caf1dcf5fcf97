//! What the ground stations send: commands, references and parameter requests; and the
//! setpoint messages a ground station streams a trajectory with.

use fahex_core::frames::{
    body_to_frd, frd_to_body, ned_to_world, quat_from_ned_frd, quat_to_ned_frd, world_to_ned,
};
use fahex_core::trajectory::Sample;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavFrame, MavMessage, MavModeFlag, PositionTargetTypemask,
    SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::{UnitQuaternion, Vector3};

use super::{f64x4, Codec, Decoded, ParamRequest};
use crate::flight::{Command, Input, Peer};
use crate::reference::ReferenceRequest;

/// Where a command's position parameters are.
#[derive(Debug, Clone, Copy)]
enum CommandPosition {
    /// COMMAND_LONG: params 5, 6, 7 are latitude, longitude (degrees) and altitude AMSL (m).
    Long([f32; 3]),
    /// COMMAND_INT: x, y in degrees · 1e7 (or local NED metres · 1e4), z in m, in `frame`.
    Int {
        frame: MavFrame,
        x: i32,
        y: i32,
        z: f32,
    },
}

/// A float parameter given (finite), as f64.
fn given(x: f32) -> Option<f64> {
    x.is_finite().then_some(f64::from(x))
}

/// A float parameter that names a non-negative integer (a message id, a mode).
fn integer(x: f32) -> Option<u32> {
    ((0.0..16_777_216.0).contains(&x) && x.fract() == 0.0).then_some(x as u32)
}

impl Codec {
    /// World x, y and z (m) of a command's position, each `None` where not given. (The `_INT`
    /// frames are deprecated synonyms that senders still use.)
    #[allow(deprecated)]
    fn command_position(&self, at: CommandPosition) -> Option<[Option<f64>; 3]> {
        match at {
            CommandPosition::Long([lat, lon, alt]) => {
                let xy = match (given(lat), given(lon)) {
                    (Some(la), Some(lo)) => {
                        let w = self.origin.to_world_xy(la, lo);
                        [Some(w[0]), Some(w[1])]
                    }
                    _ => [None, None],
                };
                Some([xy[0], xy[1], given(alt).map(|a| self.origin.to_world_z(a))])
            }
            CommandPosition::Int { frame, x, y, z } => {
                let keep = |v: i32| v == i32::MAX;
                match frame {
                    MavFrame::MAV_FRAME_GLOBAL
                    | MavFrame::MAV_FRAME_GLOBAL_INT
                    | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                    | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
                        let xy = if keep(x) || keep(y) {
                            [None, None]
                        } else {
                            let w = self
                                .origin
                                .to_world_xy(f64::from(x) * 1e-7, f64::from(y) * 1e-7);
                            [Some(w[0]), Some(w[1])]
                        };
                        let relative = matches!(
                            frame,
                            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                                | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                        );
                        // Relative altitudes are above home, the world origin.
                        let zw = given(z).map(|a| {
                            if relative {
                                a
                            } else {
                                self.origin.to_world_z(a)
                            }
                        });
                        Some([xy[0], xy[1], zw])
                    }
                    MavFrame::MAV_FRAME_LOCAL_NED => {
                        // x, y: metres · 1e4 (MAV_FRAME_LOCAL_NED in COMMAND_INT).
                        let n = (!keep(x)).then_some(f64::from(x) * 1e-4);
                        let e = (!keep(y)).then_some(f64::from(y) * 1e-4);
                        Some([n, e.map(|e| -e), given(z).map(|d| -d)])
                    }
                    _ => None,
                }
            }
        }
    }

    /// A ground-station command other than arm/disarm. (The superseded requests are what
    /// older ground stations send.)
    #[allow(deprecated)]
    fn command(&self, from: Peer, cmd: MavCmd, p: [f32; 4], at: CommandPosition) -> Input {
        let command = cmd as u32;
        let request = match cmd {
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                // COMMAND_LONG's param7 is the height above home (the world origin), as
                // MAVSDK and ArduPilot send it; NaN and 0 (a common default of senders) ask
                // for the configured height. COMMAND_INT's z is in its frame.
                let z = match at {
                    CommandPosition::Long([_, _, a]) => Some(given(a).filter(|h| *h != 0.0)),
                    CommandPosition::Int { z, .. } if z == 0.0 || z.is_nan() => Some(None),
                    CommandPosition::Int { .. } => self.command_position(at).map(|p| p[2]),
                };
                match z {
                    Some(height_m) => Command::Takeoff { height_m },
                    None => Command::Malformed,
                }
            }
            MavCmd::MAV_CMD_NAV_LAND => Command::Land,
            MavCmd::MAV_CMD_DO_REPOSITION => match self.command_position(at) {
                Some(pos) => Command::Reposition {
                    p: pos,
                    // Yaw heading, rad in NED (clockwise from north).
                    yaw: given(p[3]).map(|y| -y),
                },
                None => Command::Malformed,
            },
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let custom = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits();
                match (integer(p[0]), integer(p[1])) {
                    (Some(base), Some(m)) if base & u32::from(custom) != 0 => {
                        Command::SetMode { custom_mode: m }
                    }
                    _ => Command::Malformed,
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match integer(p[0]) {
                Some(id) => Command::RequestMessage { id },
                None => Command::Malformed,
            },
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => Command::RequestMessage { id: 148 },
            MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION => Command::RequestMessage { id: 300 },
            MavCmd::MAV_CMD_GET_HOME_POSITION => Command::RequestMessage { id: 242 },
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => match (integer(p[0]), given(p[1])) {
                (Some(id), Some(us)) => Command::SetMessageInterval {
                    id,
                    interval_us: us,
                },
                _ => Command::Malformed,
            },
            _ => return Input::UnsupportedCommand { from, command },
        };
        Input::Command {
            from,
            command,
            request,
        }
    }

    fn arm_disarm(from: Peer, param1: f32, command: u32) -> Input {
        if param1 == 1.0 {
            Input::ArmDisarm { from, arm: true }
        } else if param1 == 0.0 {
            Input::ArmDisarm { from, arm: false }
        } else {
            Input::UnsupportedCommand { from, command }
        }
    }

    /// A COMMAND_LONG or COMMAND_INT: arm/disarm or another command, when it is for us.
    fn decode_command(
        &self,
        from: Peer,
        target: (u8, u8),
        cmd: MavCmd,
        p: [f32; 4],
        at: CommandPosition,
    ) -> Decoded {
        if !self.for_us(target.0, target.1) {
            return Decoded::Ignored;
        }
        Decoded::Input(if cmd == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM {
            Self::arm_disarm(from, p[0], cmd as u32)
        } else {
            self.command(from, cmd, p, at)
        })
    }

    /// A message on a ground-station link from `peer`.
    pub(super) fn decode_gcs(&self, peer: Peer, m: &MavMessage) -> Decoded {
        match m {
            MavMessage::COMMAND_LONG(c) => self.decode_command(
                peer,
                (c.target_system, c.target_component),
                c.command,
                [c.param1, c.param2, c.param3, c.param4],
                CommandPosition::Long([c.param5, c.param6, c.param7]),
            ),
            MavMessage::COMMAND_INT(c) => self.decode_command(
                peer,
                (c.target_system, c.target_component),
                c.command,
                [c.param1, c.param2, c.param3, c.param4],
                CommandPosition::Int {
                    frame: c.frame,
                    x: c.x,
                    y: c.y,
                    z: c.z,
                },
            ),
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
                let m = s.type_mask;
                let yaw = (!m
                    .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE))
                .then_some(-f64::from(s.yaw));
                // Velocity and acceleration feed-forward when all three components are
                // meant; an acceleration that is a force (FORCE_SET) is not one.
                let vel_ignored = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE;
                let acc_ignored = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_FORCE_SET;
                let velocity = (!m.intersects(vel_ignored)).then(|| {
                    let v = ned_to_world(&Vector3::new(s.vx.into(), s.vy.into(), s.vz.into()));
                    [v.x, v.y, v.z]
                });
                let accel = (!m.intersects(acc_ignored)).then(|| {
                    let a = ned_to_world(&Vector3::new(s.afx.into(), s.afy.into(), s.afz.into()));
                    [a.x, a.y, a.z]
                });
                Decoded::Input(Input::Reference {
                    from: peer,
                    request: ReferenceRequest::Position {
                        p: [p.x, p.y, p.z],
                        yaw,
                        velocity,
                        accel,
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
                // Body rates (FRD) as feed-forward when all three are meant.
                let rates_ignored =
                    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE;
                let omega = (!s.type_mask.intersects(rates_ignored)).then(|| {
                    let w = frd_to_body(&Vector3::new(
                        s.body_roll_rate.into(),
                        s.body_pitch_rate.into(),
                        s.body_yaw_rate.into(),
                    ));
                    [w.x, w.y, w.z]
                });
                Decoded::Input(Input::Reference {
                    from: peer,
                    request: ReferenceRequest::Attitude {
                        q: quat_from_ned_frd(f64x4(s.q)),
                        omega,
                    },
                })
            }
            MavMessage::PARAM_REQUEST_LIST(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    return Decoded::Ignored;
                }
                Decoded::Param(ParamRequest::List)
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    return Decoded::Ignored;
                }
                Decoded::Param(ParamRequest::Read {
                    index: r.param_index,
                    name: *r.param_id,
                })
            }
            MavMessage::PARAM_SET(r) => {
                if !self.for_us(r.target_system, r.target_component) {
                    return Decoded::Ignored;
                }
                Decoded::Param(ParamRequest::Set {
                    name: *r.param_id,
                    value: r.param_value,
                })
            }
            MavMessage::HEARTBEAT(_) => Decoded::Ignored,
            _ => Decoded::Ignored,
        }
    }
}

/// The two messages that stream one trajectory sample to system and component `to` (world
/// frame, z up; body x forward, z up): SET_POSITION_TARGET_LOCAL_NED with position, velocity,
/// acceleration and yaw in NED (yaw rate ignored), and SET_ATTITUDE_TARGET with the attitude
/// (NED → FRD) and the body rates in FRD (thrust ignored). Without `feed_forward` the
/// velocity, acceleration and body rates are marked ignored. `time_ms` is the sender's clock.
pub fn setpoint_messages(
    s: &Sample,
    to: Peer,
    time_ms: u32,
    feed_forward: bool,
) -> [MavMessage; 2] {
    let p = world_to_ned(&s.pose.pos);
    let v = world_to_ned(&s.velocity_m_s);
    let a = world_to_ned(&s.accel_m_s2);
    let r = &s.pose.rot;
    // Yaw about z up (R = R_z(yaw) R_y(pitch) R_x(roll)) is minus the yaw about NED's z down.
    let yaw = -r[(1, 0)].atan2(r[(0, 0)]);
    let q = UnitQuaternion::from_matrix(r);
    let q = quat_to_ned_frd([q.w, q.i, q.j, q.k]);
    let w = body_to_frd(&s.omega_rad_s);
    let (position_ff, rates_ff) = if feed_forward {
        (
            PositionTargetTypemask::empty(),
            AttitudeTargetTypemask::empty(),
        )
    } else {
        (
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        )
    };
    [
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: time_ms,
            target_system: to.system_id,
            target_component: to.component_id,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
                | position_ff,
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            vx: v.x as f32,
            vy: v.y as f32,
            vz: v.z as f32,
            afx: a.x as f32,
            afy: a.y as f32,
            afz: a.z as f32,
            yaw: yaw as f32,
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
        }),
        MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: time_ms,
            target_system: to.system_id,
            target_component: to.component_id,
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE | rates_ff,
            q: q.map(|c| c as f32),
            body_roll_rate: w.x as f32,
            body_pitch_rate: w.y as f32,
            body_yaw_rate: w.z as f32,
            ..SET_ATTITUDE_TARGET_DATA::default()
        }),
    ]
}
