//! Conversion between MAVLink messages and the flight loop's typed inputs and outputs. This is
//! the only place where NED/FRD appear (docs/design.md, "Conventions"): positions `p_ned = (x, −y, −z)`,
//! body vectors `(x, −y, −z)`, quaternions `(w, x, −y, −z)`, yaw `ψ_ned = −ψ`.
//!
//! Ground-station input (commands, references, parameters) is read in `gcs`, the motion
//! capture's and the low-level controller's in `lowlevel` (with what goes to it), and the
//! telemetry for the ground stations is written in `telemetry`.

use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use nalgebra::Vector3;

use super::geodetic::LabOrigin;
use crate::flight::{Input, Peer};

mod gcs;
mod lowlevel;
mod telemetry;
#[cfg(test)]
mod tests;

pub use gcs::setpoint_messages;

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
    /// Standard deviations of the ODOMETRY forwarded to PX4: position (m), attitude (rad).
    pub odometry_std: [f64; 2],
    /// The body force that PX4's normalised `thrust_body` of 1 stands for on each body axis
    /// (x, y, z), N ([`px4_thrust_scale_n`]).
    pub px4_thrust_scale_n: [f64; 3],
}

/// The force, N, that a normalised `thrust_body` component of 1 produces on each body axis
/// (x, y, z) through PX4's pseudo-inverse control allocation for structure `s` (rotor CT =
/// f_max, as `ground export px4` writes it). PX4 divides each thrust column of the
/// pseudo-inverse of its effectiveness matrix by the mean magnitude of its non-zero entries
/// (`ControlAllocationPseudoInverse::updateControlAllocationMatrixScale`, PX4 main), so one
/// unit on axis j is `1 / mean_i |B⁺[i, j] / f_max_i|` with B our allocation matrix (rotor
/// outputs u_i = f_i / f_max_i). An axis no rotor serves takes the z scale, as in PX4. An
/// untilted hexarotor gives 6 f_max on z. `None` when the decomposition fails.
pub fn px4_thrust_scale_n(s: &fahex_core::model::Structure) -> Option<[f64; 3]> {
    let inv = fahex_core::alloc::allocation_matrix(s)
        .pseudo_inverse(1e-9)
        .ok()?;
    let axis = |j: usize| {
        let (mut sum, mut n) = (0.0, 0u32);
        for i in 0..6 {
            let m = (inv[(i, j)] / s.f_max[i]).abs();
            if m > f64::from(f32::EPSILON) {
                sum += m;
                n += 1;
            }
        }
        (n > 0).then(|| f64::from(n) / sum)
    };
    let z = axis(2)?;
    let scale = [axis(0).unwrap_or(z), axis(1).unwrap_or(z), z];
    scale.iter().all(|x| x.is_finite()).then_some(scale)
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

/// The covariances and quality of an ODOMETRY message (upper-right triangles of 6×6 matrices,
/// row-major, as MAVLink defines them).
struct OdometryQuality {
    pose_covariance: [f32; 21],
    velocity_covariance: [f32; 21],
    quality: i8,
}

/// An ODOMETRY message of the vehicle at `t_s`: the world pose (`p`, m; `q` body → world,
/// `[w, x, y, z]`) in the lab's NED frame (lab x taken as north), the body velocity and rates
/// in FRD, from a vision estimator.
fn odometry_message(
    t_s: f64,
    p: [f64; 3],
    q: [f64; 4],
    v_body: [f64; 3],
    omega: [f64; 3],
    quality: OdometryQuality,
) -> MavMessage {
    use fahex_core::frames::{body_to_frd, quat_to_ned_frd, world_to_ned};
    use mavlink::dialects::common::{MavEstimatorType, MavFrame, ODOMETRY_DATA};
    let pn = world_to_ned(&v3(p));
    let v = body_to_frd(&v3(v_body));
    let w = body_to_frd(&v3(omega));
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: if t_s.is_finite() && t_s > 0.0 {
            (t_s * 1e6) as u64
        } else {
            0
        },
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        x: wire_f32(pn.x),
        y: wire_f32(pn.y),
        z: wire_f32(pn.z),
        q: quat_to_ned_frd(q).map(wire_f32),
        vx: wire_f32(v.x),
        vy: wire_f32(v.y),
        vz: wire_f32(v.z),
        rollspeed: wire_f32(w.x),
        pitchspeed: wire_f32(w.y),
        yawspeed: wire_f32(w.z),
        pose_covariance: quality.pose_covariance,
        velocity_covariance: quality.velocity_covariance,
        reset_counter: 0,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
        quality: quality.quality,
    })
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
            odometry_std: [cfg.px4.position_std_m, cfg.px4.attitude_std_rad],
            px4_thrust_scale_n: if cfg.px4.thrust_scale_n > 0.0 {
                [cfg.px4.thrust_scale_n; 3]
            } else {
                cfg.structure()
                    .ok()
                    .and_then(|s| px4_thrust_scale_n(&s))
                    .unwrap_or([6.0 * cfg.vehicle.f_max_n; 3])
            },
        }
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        target_system == self.system_id
            && (target_component == self.gcs_component_id
                || target_component == self.component_id
                || target_component == 0)
    }

    /// Reads a message received at `t_s` on a link with the given role.
    pub fn decode(&self, role: LinkRole, t_s: f64, h: &MavHeader, m: &MavMessage) -> Decoded {
        match role {
            LinkRole::Mocap => lowlevel::decode_mocap(t_s, m),
            LinkRole::Autopilot => lowlevel::decode_autopilot(t_s, m),
            LinkRole::Gcs => self.decode_gcs(
                Peer {
                    system_id: u8::try_from(h.system_id).unwrap_or(u8::MAX),
                    component_id: h.component_id,
                },
                m,
            ),
        }
    }
}
