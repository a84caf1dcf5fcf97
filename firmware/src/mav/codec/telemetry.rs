//! The vehicle's messages to the ground stations.

use fahex_core::failsafe::Mode;
use fahex_core::frames::{body_to_frd, quat_to_ned_frd, world_to_ned};
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavLandedState, MavMessage, MavModeFlag, MavProtocolCapability,
    MavResult, MavSeverity, MavState, MavSysStatusSensor, MavType, MavVtolState, ATTITUDE_DATA,
    ATTITUDE_QUATERNION_DATA, AUTOPILOT_VERSION_DATA, COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA,
    GLOBAL_POSITION_INT_DATA, GPS_GLOBAL_ORIGIN_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA,
    LOCAL_POSITION_NED_DATA, NAMED_VALUE_FLOAT_DATA, STATUSTEXT_DATA, SYS_STATUS_DATA,
};
use nalgebra::{Quaternion, UnitQuaternion};
use num_traits::FromPrimitive;

use super::{ms, odometry_message, v3, wire_f32, Codec, OdometryQuality};
use crate::flight::{AckResult, CustomMode, GcsMsg, Landed, Severity};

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

impl Codec {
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
                // Covariances unknown: MAVLink's marker is NaN in the first element.
                let mut unknown = [0.0f32; 21];
                unknown[0] = f32::NAN;
                let quality = OdometryQuality {
                    pose_covariance: unknown,
                    velocity_covariance: unknown,
                    quality: 0,
                };
                odometry_message(*t_s, *p, *q, *v_body, *omega, quality)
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
