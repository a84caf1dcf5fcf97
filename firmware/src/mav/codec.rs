//! Conversion between MAVLink messages and the flight loop's typed inputs and outputs. This is
//! the only place where NED/FRD appear (docs/design.md, "Conventions"): positions `p_ned = (x, −y, −z)`,
//! body vectors `(x, −y, −z)`, quaternions `(w, x, −y, −z)`, yaw `ψ_ned = −ψ`.

use fahex_core::failsafe::Mode;
use fahex_core::frames::{
    body_to_frd, frd_to_body, ned_to_world, quat_from_ned_frd, quat_to_ned_frd, world_to_ned,
};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, HighresImuUpdatedFlags, MavAutopilot, MavCmd, MavEstimatorType,
    MavFrame, MavLandedState, MavMessage, MavModeFlag, MavProtocolCapability, MavResult,
    MavSeverity, MavState, MavSysStatusSensor, MavType, MavVtolState, PositionTargetTypemask,
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, AUTOPILOT_VERSION_DATA, COMMAND_ACK_DATA,
    COMMAND_LONG_DATA, EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA, GPS_GLOBAL_ORIGIN_DATA,
    HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA, NAMED_VALUE_FLOAT_DATA,
    ODOMETRY_DATA, SET_ATTITUDE_TARGET_DATA, STATUSTEXT_DATA, SYS_STATUS_DATA,
};
use mavlink::MavHeader;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use num_traits::FromPrimitive;

use super::geodetic::LabOrigin;
use crate::flight::{
    AckResult, Command, CustomMode, GcsMsg, Input, Landed, LowLevelMsg, Peer, Severity,
};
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

/// Identities used to address and check messages, and the lab's place on the globe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Codec {
    pub system_id: u8,
    /// The companion's component on the low-level link.
    pub component_id: u8,
    pub low_level_component_id: u8,
    /// The vehicle's component on the ground-station links.
    pub gcs_component_id: u8,
    pub origin: LabOrigin,
}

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

/// The firmware version as AUTOPILOT_VERSION's `flight_sw_version`: major, minor, patch bytes
/// and 0xFF (a release).
fn sw_version() -> u32 {
    let part = |s: &str| s.parse::<u32>().unwrap_or(0) & 0xFF;
    let v = env!("CARGO_PKG_VERSION");
    let mut it = v.split(['.', '-']);
    let (a, b, c) = (
        part(it.next().unwrap_or("0")),
        part(it.next().unwrap_or("0")),
        part(it.next().unwrap_or("0")),
    );
    (a << 24) | (b << 16) | (c << 8) | 0xFF
}

/// A float parameter given (finite), as f64.
fn given(x: f32) -> Option<f64> {
    x.is_finite().then_some(f64::from(x))
}

/// A float parameter that names a non-negative integer (a message id, a mode).
fn integer(x: f32) -> Option<u32> {
    ((0.0..16_777_216.0).contains(&x) && x.fract() == 0.0).then_some(x as u32)
}

/// A parameter-protocol request (answered by the parameter server, not the flight loop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamRequest {
    List,
    /// By index, or by name when the index is −1.
    Read {
        index: i16,
        name: [u8; 16],
    },
    Set {
        name: [u8; 16],
        value: f32,
    },
}

/// What a received message means to the loop (an [`Input`] by value: see its note on size).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    Input(Input),
    /// For the parameter server.
    Param(ParamRequest),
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
    /// The identities and the lab origin of a configuration.
    pub fn from_config(cfg: &crate::config::FirmwareConfig) -> Self {
        let g = &cfg.ground_station;
        Self {
            system_id: cfg.mavlink.system_id,
            component_id: cfg.mavlink.component_id,
            low_level_component_id: cfg.mavlink.low_level_component_id,
            gcs_component_id: g.component_id,
            origin: LabOrigin {
                lat_deg: g.origin_lat_deg,
                lon_deg: g.origin_lon_deg,
                alt_m: g.origin_alt_m,
            },
        }
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        target_system == self.system_id
            && (target_component == self.gcs_component_id
                || target_component == self.component_id
                || target_component == 0)
    }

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
                    Decoded::Input(if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM {
                        Self::arm_disarm(peer, c.param1, c.command as u32)
                    } else {
                        self.command(
                            peer,
                            c.command,
                            [c.param1, c.param2, c.param3, c.param4],
                            CommandPosition::Long([c.param5, c.param6, c.param7]),
                        )
                    })
                }
                MavMessage::COMMAND_INT(c) => {
                    if !self.for_us(c.target_system, c.target_component) {
                        return Decoded::Ignored;
                    }
                    Decoded::Input(if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM {
                        Self::arm_disarm(peer, c.param1, c.command as u32)
                    } else {
                        self.command(
                            peer,
                            c.command,
                            [c.param1, c.param2, c.param3, c.param4],
                            CommandPosition::Int {
                                frame: c.frame,
                                x: c.x,
                                y: c.y,
                                z: c.z,
                            },
                        )
                    })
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
                        let a =
                            ned_to_world(&Vector3::new(s.afx.into(), s.afy.into(), s.afz.into()));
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
            },
        }
    }

    /// The vehicle's HEARTBEAT on the ground-station links: a hexarotor's autopilot whose
    /// custom mode is the flight phase.
    fn vehicle_heartbeat(&self, mode: Mode, custom: CustomMode) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        if mode != Mode::Disarmed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let status = match mode {
            Mode::Disarmed => MavState::MAV_STATE_STANDBY,
            Mode::Nominal => MavState::MAV_STATE_ACTIVE,
            Mode::Fallback(_) => MavState::MAV_STATE_CRITICAL,
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: custom as u32,
            mavtype: MavType::MAV_TYPE_HEXAROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        })
    }

    /// The companion's HEARTBEAT on the low-level link (unchanged: an onboard controller).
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

    /// The message for the ground stations. (PROTOCOL_VERSION is deprecated in the dialect,
    /// but ground stations still ask for it.)
    #[allow(deprecated)]
    pub fn encode_gcs(&self, m: &GcsMsg) -> MavMessage {
        match m {
            GcsMsg::Heartbeat { mode, custom_mode } => self.vehicle_heartbeat(*mode, *custom_mode),
            GcsMsg::AttitudeEuler { t_s, q, omega } => {
                let q = quat_to_ned_frd(*q);
                let (roll, pitch, yaw) =
                    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
                        .euler_angles();
                let w = body_to_frd(&v3(*omega));
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: ms(*t_s),
                    roll: wire_f32(roll),
                    pitch: wire_f32(pitch),
                    yaw: wire_f32(yaw),
                    rollspeed: wire_f32(w.x),
                    pitchspeed: wire_f32(w.y),
                    yawspeed: wire_f32(w.z),
                })
            }
            GcsMsg::GlobalPosition { t_s, p, v, yaw } => {
                let g = self.origin.to_global_int(*p);
                let v = world_to_ned(&v3(*v));
                let cm_s = |x: f64| {
                    if x.is_finite() {
                        (x * 100.0).round().clamp(-32767.0, 32767.0) as i16
                    } else {
                        0
                    }
                };
                // Heading: NED yaw (clockwise from north) in centidegrees, 0..35999.
                let hdg = if yaw.is_finite() {
                    ((-yaw.to_degrees()).rem_euclid(360.0) * 100.0).round() as u32 % 36000
                } else {
                    u32::from(u16::MAX)
                };
                let rel = p[2] * 1e3;
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: ms(*t_s),
                    lat: g.lat_e7,
                    lon: g.lon_e7,
                    alt: g.alt_mm,
                    relative_alt: if rel.is_finite() {
                        rel.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
                    } else {
                        0
                    },
                    vx: cm_s(v.x),
                    vy: cm_s(v.y),
                    vz: cm_s(v.z),
                    hdg: hdg as u16,
                })
            }
            GcsMsg::Odometry {
                t_s,
                p,
                q,
                v_body,
                omega,
            } => {
                let pn = world_to_ned(&v3(*p));
                let q = quat_to_ned_frd(*q);
                let v = body_to_frd(&v3(*v_body));
                let w = body_to_frd(&v3(*omega));
                // Covariances unknown: MAVLink's marker is NaN in the first element.
                let mut unknown = [0.0f32; 21];
                unknown[0] = f32::NAN;
                MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: (t_s.max(0.0) * 1e6) as u64,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                    x: wire_f32(pn.x),
                    y: wire_f32(pn.y),
                    z: wire_f32(pn.z),
                    q: [
                        wire_f32(q[0]),
                        wire_f32(q[1]),
                        wire_f32(q[2]),
                        wire_f32(q[3]),
                    ],
                    vx: wire_f32(v.x),
                    vy: wire_f32(v.y),
                    vz: wire_f32(v.z),
                    rollspeed: wire_f32(w.x),
                    pitchspeed: wire_f32(w.y),
                    yawspeed: wire_f32(w.z),
                    pose_covariance: unknown,
                    velocity_covariance: unknown,
                    reset_counter: 0,
                    estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
                    quality: 0,
                })
            }
            GcsMsg::SysStatus { sensors, errors } => {
                let bits = MavSysStatusSensor::from_bits_truncate;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: bits(sensors.present),
                    onboard_control_sensors_enabled: bits(sensors.enabled),
                    onboard_control_sensors_health: bits(sensors.health),
                    load: 0,
                    // Unknown battery: UINT16_MAX, -1, -1.
                    voltage_battery: u16::MAX,
                    current_battery: -1,
                    battery_remaining: -1,
                    drop_rate_comm: 0,
                    errors_comm: (*errors).min(u32::from(u16::MAX)) as u16,
                    ..SYS_STATUS_DATA::default()
                })
            }
            GcsMsg::ExtendedState { landed } => {
                MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state: match landed {
                        Landed::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                        Landed::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                        Landed::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                        Landed::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
                    },
                })
            }
            GcsMsg::Home { t_s } => {
                let g = self.origin.to_global_int([0.0; 3]);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: g.lat_e7,
                    longitude: g.lon_e7,
                    altitude: g.alt_mm,
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    q: [1.0, 0.0, 0.0, 0.0],
                    approach_x: 0.0,
                    approach_y: 0.0,
                    approach_z: 0.0,
                    time_usec: (t_s.max(0.0) * 1e6) as u64,
                })
            }
            GcsMsg::Origin { t_s } => {
                let g = self.origin.to_global_int([0.0; 3]);
                MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                    latitude: g.lat_e7,
                    longitude: g.lon_e7,
                    altitude: g.alt_mm,
                    time_usec: (t_s.max(0.0) * 1e6) as u64,
                })
            }
            GcsMsg::AutopilotVersion => MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                flight_sw_version: sw_version(),
                uid: u64::from(self.system_id),
                ..AUTOPILOT_VERSION_DATA::default()
            }),
            GcsMsg::ProtocolVersion => {
                MavMessage::PROTOCOL_VERSION(mavlink::dialects::common::PROTOCOL_VERSION_DATA {
                    version: 200,
                    min_version: 100,
                    max_version: 200,
                    ..Default::default()
                })
            }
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
                    AckResult::Denied => MavResult::MAV_RESULT_DENIED,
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
            gcs_component_id: 1,
            origin: LabOrigin {
                lat_deg: 47.397742,
                lon_deg: 8.545594,
                alt_m: 488.0,
            },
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
                request:
                    ReferenceRequest::Position {
                        p,
                        yaw,
                        velocity,
                        accel,
                    },
                ..
            }) => {
                assert!((p[0] - 0.5).abs() < 1e-7 && (p[1] + 1.0).abs() < 1e-7);
                assert!((p[2] - 0.8).abs() < 1e-7);
                assert!((yaw.unwrap() + 0.25).abs() < 1e-7);
                // Nothing ignored: zero velocity and acceleration are meant.
                assert_eq!(velocity.map(|v| v.map(f64::abs)), Some([0.0; 3]));
                assert_eq!(accel.map(|a| a.map(f64::abs)), Some([0.0; 3]));
            }
            other => panic!("{other:?}"),
        }
        // Feed-forward in NED becomes world (z up); a force is not an acceleration, and an
        // ignored velocity component drops the velocity.
        let ff = |mask: PositionTargetTypemask| {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                z: -0.8,
                vx: 0.3,
                vy: -0.2,
                vz: 0.1,
                afx: 1.0,
                afy: 0.5,
                afz: -0.25,
                target_system: 1,
                target_component: 191,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                type_mask: mask,
                ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
            })
        };
        let yaw_rate = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        for (mask, want_v, want_a) in [
            (yaw_rate, Some([0.3, 0.2, -0.1]), Some([1.0, -0.5, 0.25])),
            (
                yaw_rate | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_FORCE_SET,
                Some([0.3, 0.2, -0.1]),
                None,
            ),
            (
                yaw_rate | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
                None,
                Some([1.0, -0.5, 0.25]),
            ),
        ] {
            match c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &ff(mask)) {
                Decoded::Input(Input::Reference {
                    request:
                        ReferenceRequest::Position {
                            velocity, accel, ..
                        },
                    ..
                }) => {
                    let close = |a: Option<[f64; 3]>, b: Option<[f64; 3]>| match (a, b) {
                        (Some(a), Some(b)) => (0..3).all(|i| (a[i] - b[i]).abs() < 1e-6),
                        (None, None) => true,
                        _ => false,
                    };
                    assert!(close(velocity, want_v), "{mask:?}: {velocity:?}");
                    assert!(close(accel, want_a), "{mask:?}: {accel:?}");
                }
                other => panic!("{other:?}"),
            }
        }
        // Body rates in FRD become body FLU; ignored rates are no feed-forward.
        let att = |mask: AttitudeTargetTypemask| {
            MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                q: [1.0, 0.0, 0.0, 0.0],
                body_roll_rate: 0.1,
                body_pitch_rate: 0.2,
                body_yaw_rate: 0.3,
                target_system: 1,
                target_component: 191,
                type_mask: mask,
                ..SET_ATTITUDE_TARGET_DATA::default()
            })
        };
        let thrust = AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE;
        for (mask, want) in [
            (thrust, Some([0.1, -0.2, -0.3])),
            (
                thrust | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                None,
            ),
        ] {
            match c.decode(LinkRole::Gcs, 0.0, &gcs_header(), &att(mask)) {
                Decoded::Input(Input::Reference {
                    request: ReferenceRequest::Attitude { q, omega },
                    ..
                }) => {
                    let q0 = quat_from_ned_frd([1.0, 0.0, 0.0, 0.0]);
                    assert!((0..4).all(|i| (q[i] - q0[i]).abs() < 1e-9), "{q:?}");
                    match (omega, want) {
                        (Some(w), Some(e)) => {
                            assert!((0..3).all(|i| (w[i] - e[i]).abs() < 1e-6), "{w:?}")
                        }
                        (None, None) => {}
                        other => panic!("{other:?}"),
                    }
                }
                other => panic!("{other:?}"),
            }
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
