//! How a moving reference goes on over the controller's horizon: the configured trajectory,
//! or a streamed reference extrapolated from its feed-forward.

use fahex_core::lie::{exp_so3, Se3};
use nalgebra::Vector3;

use super::{FlightTrajectory, ReferenceManager, TrajectoryState};

#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)]
pub enum Motion<'a> {
    /// Held still.
    Still,
    /// The configured trajectory, now at its time `t_s` (s after arming).
    Trajectory {
        trajectory: &'a FlightTrajectory,
        t_s: f64,
    },
    /// A streamed reference: `pose` now, moving on with constant world acceleration (m/s²)
    /// from the world velocity `velocity` (m/s), and constant body angular acceleration `alpha`
    /// (rad/s²) from the body rates `omega` (rad/s), its position kept in the box.
    Extrapolated {
        pose: Se3,
        velocity: Vector3<f64>,
        accel: Vector3<f64>,
        omega: Vector3<f64>,
        alpha: Vector3<f64>,
        min: Vector3<f64>,
        max: Vector3<f64>,
    },
}

impl Motion<'_> {
    /// Whether the reference moves (the controller tracks it rather than regulating).
    pub fn is_moving(&self) -> bool {
        !matches!(self, Motion::Still)
    }

    /// The reference pose `tau_s` seconds from now (`None` when held still).
    pub fn pose_after(&self, tau_s: f64) -> Option<Se3> {
        match self {
            Motion::Still => None,
            Motion::Trajectory { trajectory, t_s } => Some(trajectory.sample(t_s + tau_s).pose),
            Motion::Extrapolated {
                pose,
                velocity,
                accel,
                omega,
                alpha,
                min,
                max,
            } => Some(extrapolate(
                pose,
                &(*velocity, *accel),
                &(*omega, *alpha),
                tau_s,
                min,
                max,
            )),
        }
    }
}

/// `pose` carried `tau` s on with (velocity, acceleration) in the world frame and (rate,
/// angular acceleration) in the body frame, both constant-acceleration; the attitude turns by
/// `exp((ω τ + α τ²/2)^)` (exact for a rotation about a fixed axis).
fn extrapolate(
    pose: &Se3,
    (velocity, accel): &(Vector3<f64>, Vector3<f64>),
    (omega, alpha): &(Vector3<f64>, Vector3<f64>),
    tau: f64,
    min: &Vector3<f64>,
    max: &Vector3<f64>,
) -> Se3 {
    let p = pose.pos + velocity * tau + accel * (0.5 * tau * tau);
    let p = Vector3::from_fn(|i, _| p[i].clamp(min[i], max[i]));
    // The angular acceleration is a difference of two streamed rates: it is trusted for
    // ALPHA_HORIZON_S, the rate held after that.
    let ta = tau.min(ALPHA_HORIZON_S);
    let turn = omega * tau + alpha * (ta * (tau - 0.5 * ta));
    Se3::new(pose.rot * exp_so3(&turn), p)
}

/// How far ahead a streamed reference's angular acceleration is extrapolated, s.
pub const ALPHA_HORIZON_S: f64 = 0.25;

/// The feed-forward of a streamed reference, with the time each part was received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Stream {
    pub(super) position_at_s: f64,
    pub(super) velocity: Vector3<f64>,
    pub(super) accel: Vector3<f64>,
    pub(super) attitude_at_s: f64,
    pub(super) omega: Vector3<f64>,
    /// Body angular acceleration, rad/s²: the difference of the last two streamed body rates
    /// over their spacing (a stream has no field for it).
    pub(super) alpha: Vector3<f64>,
    /// When the last body rates came, s (none: the next ones give no angular acceleration).
    pub(super) rates_at_s: Option<f64>,
}

impl Stream {
    pub(super) const STILL: Stream = Stream {
        position_at_s: 0.0,
        velocity: Vector3::new(0.0, 0.0, 0.0),
        accel: Vector3::new(0.0, 0.0, 0.0),
        attitude_at_s: 0.0,
        omega: Vector3::new(0.0, 0.0, 0.0),
        alpha: Vector3::new(0.0, 0.0, 0.0),
        rates_at_s: None,
    };

    pub(super) fn moving(&self) -> bool {
        self.velocity != Vector3::zeros()
            || self.accel != Vector3::zeros()
            || self.omega != Vector3::zeros()
            || self.alpha != Vector3::zeros()
    }
}

impl ReferenceManager {
    /// How the reference moves from `now_s` on (s, the loop's clock).
    pub fn motion(&self, now_s: f64) -> Motion<'_> {
        match (&self.trajectory, self.trajectory_state) {
            (Some(t), TrajectoryState::Running) => {
                return Motion::Trajectory {
                    trajectory: t,
                    t_s: self.trajectory_time(now_s),
                }
            }
            _ if !self.stream.moving() => return Motion::Still,
            _ => {}
        }
        let s = &self.stream;
        // The pose was last streamed at its own time; carry it to now, then on.
        let (dp, dr) = (now_s - s.position_at_s, now_s - s.attitude_at_s);
        let pos = self.pose.pos + s.velocity * dp + s.accel * (0.5 * dp * dp);
        let pos = Vector3::from_fn(|i, _| pos[i].clamp(self.min[i], self.max[i]));
        let velocity = s.velocity + s.accel * dp;
        let rot = self.pose.rot * exp_so3(&(s.omega * dr + s.alpha * (0.5 * dr * dr)));
        Motion::Extrapolated {
            pose: Se3::new(rot, pos),
            velocity,
            accel: s.accel,
            omega: s.omega + s.alpha * dr,
            alpha: s.alpha,
            min: self.min,
            max: self.max,
        }
    }

    /// The reference pose at `now_s` (s): [`Self::pose`] carried along a moving reference.
    pub fn pose_at(&self, now_s: f64) -> Se3 {
        self.motion(now_s).pose_after(0.0).unwrap_or(self.pose)
    }
}
