//! The pose reference: from the configuration, a timed schedule after arming, a trajectory
//! after arming, or a ground station (SET_POSITION_TARGET_LOCAL_NED for position and yaw with
//! velocity and acceleration feed-forward, SET_ATTITUDE_TARGET for the full attitude with body
//! rates). A ground-station reference stops the schedule and the trajectory until the next
//! arming. What the controller sees of a moving reference is a [`Motion`]: the trajectory
//! itself, or a streamed reference extrapolated from its feed-forward (docs/trajectory.md).

mod motion;
mod plan;
#[cfg(test)]
mod tests;

pub use motion::{Motion, ALPHA_HORIZON_S};
pub use plan::{plan, rotor_envelope, trajectory_limits, Planned, ThrustEnvelope};

use fahex_core::lie::{rot_z, Se3};
use fahex_core::trajectory::{Limits, Trajectory};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::config::FirmwareConfig;
use motion::Stream;

/// The most waypoints a configured trajectory may have (320 bytes each, held on the heap
/// once, when the flight loop is built).
pub const TRAJECTORY_CAPACITY: usize = 512;

/// The trajectory type the firmware flies.
pub type FlightTrajectory = Trajectory<TRAJECTORY_CAPACITY>;

/// A streamed reference whose newest message is older than this is stopped: the reference
/// holds the last streamed pose at rest, s.
pub const STREAM_TIMEOUT_S: f64 = 0.3;

/// A reference asked for by a ground station (world frame, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferenceRequest {
    /// Position (m) and, if given, yaw about world z (rad; it turns the attitude about world z,
    /// keeping roll and pitch); velocity (m/s) and acceleration (m/s²) feed-forward if given.
    Position {
        p: [f64; 3],
        yaw: Option<f64>,
        velocity: Option<[f64; 3]>,
        accel: Option<[f64; 3]>,
    },
    /// Full attitude `(w, x, y, z)`, body → world, and body rates (rad/s, body frame) if
    /// given; the position stays.
    Attitude {
        q: [f64; 4],
        omega: Option<[f64; 3]>,
    },
}

impl ReferenceRequest {
    /// Whether it carries feed-forward (velocity, acceleration or body rates): part of a
    /// moving reference.
    pub fn moves(&self) -> bool {
        match self {
            ReferenceRequest::Position {
                velocity, accel, ..
            } => velocity.is_some() || accel.is_some(),
            ReferenceRequest::Attitude { omega, .. } => omega.is_some(),
        }
    }
}

/// Why a reference was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReferenceReject {
    /// Ground-station references are disabled in the configuration.
    NotAccepted,
    /// A value was not finite, or the quaternion not unit.
    Invalid,
    /// The position is outside the configured box.
    OutOfBounds,
}

/// How the reference moves over the controller's horizon. Built on the stack once per
/// control period (a few hundred bytes; boxing the large variant would allocate in the loop).
/// Where the configured trajectory is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryState {
    /// None configured.
    None,
    /// Waiting for its first waypoint's time after arming.
    Pending,
    /// Being flown.
    Running,
    /// Flown to its last waypoint; the reference holds that pose.
    Done,
    /// Ended early (a ground-station reference, a landing, the fallback, a disarm).
    Stopped,
}

/// A change [`ReferenceManager::update`] made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReferenceEvent {
    /// A schedule entry was applied.
    ScheduleStep,
    TrajectoryStarted,
    TrajectoryDone,
    /// The trajectory's first waypoint came while in the fallback: it is not flown.
    TrajectorySkipped,
    /// A stream of references stopped; the reference holds the last one.
    StreamStopped,
}

/// The reference state.
#[derive(Debug, Clone)]
pub struct ReferenceManager {
    initial: Se3,
    pose: Se3,
    schedule: Vec<(f64, Se3)>,
    next: usize,
    gcs_override: bool,
    accept_gcs: bool,
    min: Vector3<f64>,
    max: Vector3<f64>,
    /// The bounds a streamed feed-forward is held to, per component (the trajectory limits).
    motion_limits: Limits,
    trajectory: Option<Box<FlightTrajectory>>,
    trajectory_state: TrajectoryState,
    stream: Stream,
    /// Loop time of the last arming, s (the trajectory's clock starts there).
    armed_at_s: f64,
}

fn pose_of(p: &[f64; 3], yaw: f64) -> Se3 {
    Se3::new(rot_z(yaw), Vector3::new(p[0], p[1], p[2]))
}

/// `r` turned about world z so that its yaw (`R_z(yaw) R_y(pitch) R_x(roll)`) is `yaw`.
fn with_yaw(r: &Matrix3<f64>, yaw: f64) -> Matrix3<f64> {
    let now = r[(1, 0)].atan2(r[(0, 0)]);
    rot_z(yaw - now) * r
}

/// `v` with each component held to `±limit`: a streamed feed-forward is bounded as a
/// configured trajectory is (a rate or acceleration beyond them would only be clipped by the
/// controller's bounds later, after carrying the extrapolated reference far off).
fn bounded(v: Vector3<f64>, limit: f64) -> Vector3<f64> {
    v.map(|x| x.clamp(-limit, limit))
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl ReferenceManager {
    /// The reference of `cfg`, without a trajectory ([`Self::with_trajectory`] adds one).
    pub fn new(cfg: &FirmwareConfig) -> Self {
        let r = &cfg.reference;
        let initial = pose_of(&r.position_m, r.yaw_rad);
        Self {
            initial,
            pose: initial,
            schedule: r
                .schedule
                .iter()
                .map(|s| (s.at_s, pose_of(&s.position_m, s.yaw_rad)))
                .collect(),
            next: 0,
            gcs_override: false,
            accept_gcs: r.accept_gcs,
            min: Vector3::from(cfg.limits.reference_min_m),
            max: Vector3::from(cfg.limits.reference_max_m),
            motion_limits: trajectory_limits(cfg),
            trajectory: None,
            trajectory_state: TrajectoryState::None,
            stream: Stream::STILL,
            armed_at_s: 0.0,
        }
    }

    /// The reference of `cfg` with its trajectory ([`plan`]).
    pub fn with_trajectory(cfg: &FirmwareConfig, planned: Option<Planned>) -> Self {
        let mut r = Self::new(cfg);
        if let Some(p) = planned {
            r.trajectory = Some(p.trajectory);
            r.trajectory_state = TrajectoryState::Pending;
        }
        r
    }

    /// The current reference pose.
    pub fn pose(&self) -> Se3 {
        self.pose
    }

    /// The trajectory's state.
    pub fn trajectory_state(&self) -> TrajectoryState {
        self.trajectory_state
    }

    /// The configured trajectory, if any.
    pub fn trajectory(&self) -> Option<&FlightTrajectory> {
        self.trajectory.as_deref()
    }

    /// The trajectory's clock: seconds after arming. Set at [`Self::on_arm`].
    fn trajectory_time(&self, now_s: f64) -> f64 {
        now_s - self.armed_at_s
    }

    /// Restarts from the configured reference, schedule and trajectory (on arming at
    /// `now_s`).
    pub fn on_arm(&mut self, now_s: f64) {
        self.pose = self.initial;
        self.next = 0;
        self.gcs_override = false;
        self.stream = Stream::STILL;
        self.armed_at_s = now_s;
        if self.trajectory.is_some() {
            self.trajectory_state = TrajectoryState::Pending;
        }
    }

    /// Ends a running or pending trajectory (the reference holds where it is).
    pub fn stop_trajectory(&mut self, now_s: f64) -> bool {
        match self.trajectory_state {
            TrajectoryState::Running | TrajectoryState::Pending => {
                self.pose = self.pose_at(now_s);
                self.trajectory_state = TrajectoryState::Stopped;
                true
            }
            _ => false,
        }
    }

    /// Advances the schedule and the trajectory `since_arm_s` after arming (`None`:
    /// disarmed) at `now_s` (s); `nominal`: the nominal controller flies (a trajectory starts
    /// only then). Returns what changed.
    pub fn update(
        &mut self,
        now_s: f64,
        since_arm_s: Option<f64>,
        nominal: bool,
    ) -> Option<ReferenceEvent> {
        let t = since_arm_s?;
        if self.stream.moving()
            && now_s - self.stream.position_at_s.max(self.stream.attitude_at_s) > STREAM_TIMEOUT_S
        {
            // The last streamed pose, at rest (not where the extrapolation had got to).
            self.stream = Stream::STILL;
            return Some(ReferenceEvent::StreamStopped);
        }
        if self.gcs_override {
            return None;
        }
        if let Some(traj) = &self.trajectory {
            match self.trajectory_state {
                TrajectoryState::Pending if t >= traj.start_s() => {
                    if !nominal {
                        self.trajectory_state = TrajectoryState::Stopped;
                        return Some(ReferenceEvent::TrajectorySkipped);
                    }
                    self.trajectory_state = TrajectoryState::Running;
                    self.pose = traj.sample(t).pose;
                    return Some(ReferenceEvent::TrajectoryStarted);
                }
                TrajectoryState::Running => {
                    self.pose = traj.sample(t).pose;
                    if t >= traj.end_s() {
                        self.trajectory_state = TrajectoryState::Done;
                        return Some(ReferenceEvent::TrajectoryDone);
                    }
                    return None;
                }
                _ => {}
            }
        }
        let mut changed = false;
        while self.next < self.schedule.len() && self.schedule[self.next].0 <= t {
            self.pose = self.schedule[self.next].1;
            self.next += 1;
            changed = true;
        }
        changed.then_some(ReferenceEvent::ScheduleStep)
    }

    /// New limits (a parameter set): the reference box (world, m) and the bounds of a
    /// streamed feed-forward, for the next requests.
    pub fn set_limits(&mut self, l: &crate::config::LimitsConfig) {
        self.min = Vector3::from(l.reference_min_m);
        self.max = Vector3::from(l.reference_max_m);
        self.motion_limits = Limits {
            max_speed_m_s: l.max_speed_m_s,
            max_accel_m_s2: l.max_accel_m_s2,
            max_rate_rad_s: l.max_rate_rad_s,
            max_angular_accel_rad_s2: l.max_angular_accel_rad_s2,
        };
    }

    /// Whether ground stations may set the reference.
    pub fn accepts_gcs(&self) -> bool {
        self.accept_gcs
    }

    /// Whether a position (world, m) is inside the reference box.
    pub fn allows(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i].is_finite() && p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    /// Takes over from the schedule and the trajectory: the pose held now (`now_s`, s), at
    /// rest.
    fn take_over(&mut self, now_s: f64) {
        if self.trajectory_state == TrajectoryState::Running {
            self.pose = self.pose_at(now_s);
        }
        if matches!(
            self.trajectory_state,
            TrajectoryState::Running | TrajectoryState::Pending
        ) {
            self.trajectory_state = TrajectoryState::Stopped;
        }
        self.gcs_override = true;
    }

    /// Moves the reference to height `z` (world, m) at `now_s` (s), keeping x, y and the
    /// attitude, for take-off and landing (which choose their heights themselves; landing goes
    /// below the box's floor to press the legs down). A non-finite height is ignored. Stops the
    /// schedule, the trajectory and a stream.
    pub fn set_height(&mut self, now_s: f64, z: f64) {
        if z.is_finite() {
            self.take_over(now_s);
            let here = self.pose_at(now_s);
            self.stream = Stream::STILL;
            self.pose = Se3::new(here.rot, Vector3::new(here.pos.x, here.pos.y, z));
        }
    }

    /// A ground station's request at `now_s` (s).
    pub fn request(&mut self, now_s: f64, req: &ReferenceRequest) -> Result<(), ReferenceReject> {
        if !self.accept_gcs {
            return Err(ReferenceReject::NotAccepted);
        }
        match *req {
            ReferenceRequest::Position {
                p,
                yaw,
                velocity,
                accel,
            } => {
                let v = Vector3::from(p);
                if !finite3(&p)
                    || yaw.is_some_and(|y| !y.is_finite())
                    || velocity.is_some_and(|v| !finite3(&v))
                    || accel.is_some_and(|a| !finite3(&a))
                {
                    return Err(ReferenceReject::Invalid);
                }
                if (0..3).any(|i| v[i] < self.min[i] || v[i] > self.max[i]) {
                    return Err(ReferenceReject::OutOfBounds);
                }
                self.take_over(now_s);
                let here = self.pose_at(now_s);
                let turning =
                    self.stream.omega != Vector3::zeros() || self.stream.alpha != Vector3::zeros();
                if turning {
                    // The attitude stays on its own clock (its rates and their change carry it
                    // on); a yaw turns it about world z, which adds to its yaw exactly.
                    let rot = match yaw {
                        Some(y) => {
                            rot_z(y - here.rot[(1, 0)].atan2(here.rot[(0, 0)])) * self.pose.rot
                        }
                        None => self.pose.rot,
                    };
                    self.pose = Se3::new(rot, v);
                } else {
                    let rot = yaw.map(|y| with_yaw(&here.rot, y)).unwrap_or(here.rot);
                    self.pose = Se3::new(rot, v);
                    self.stream.attitude_at_s = now_s;
                }
                let ml = self.motion_limits;
                self.stream.position_at_s = now_s;
                self.stream.velocity = bounded(
                    velocity.map(Vector3::from).unwrap_or_default(),
                    ml.max_speed_m_s,
                );
                self.stream.accel = bounded(
                    accel.map(Vector3::from).unwrap_or_default(),
                    ml.max_accel_m_s2,
                );
            }
            ReferenceRequest::Attitude { q, omega } => {
                let qq = Quaternion::new(q[0], q[1], q[2], q[3]);
                if !q.iter().all(|x| x.is_finite())
                    || (qq.norm() - 1.0).abs() > 1e-2
                    || omega.is_some_and(|w| !finite3(&w))
                {
                    return Err(ReferenceReject::Invalid);
                }
                let rot = UnitQuaternion::from_quaternion(qq)
                    .to_rotation_matrix()
                    .into_inner();
                self.take_over(now_s);
                let here = self.pose_at(now_s);
                self.pose = Se3::new(rot, here.pos);
                // The position was carried to now: so is its velocity.
                self.stream.velocity += self.stream.accel * (now_s - self.stream.position_at_s);
                self.stream.position_at_s = now_s;
                self.stream.attitude_at_s = now_s;
                let ml = self.motion_limits;
                let new = omega.map(|w| bounded(Vector3::from(w), ml.max_rate_rad_s));
                self.stream.alpha = match (new, self.stream.rates_at_s) {
                    // Two body rates in a row, close enough to be one manoeuvre.
                    (Some(w), Some(t)) if now_s - t > 1e-3 && now_s - t <= STREAM_TIMEOUT_S => {
                        bounded(
                            (w - self.stream.omega) / (now_s - t),
                            ml.max_angular_accel_rad_s2,
                        )
                    }
                    _ => Vector3::zeros(),
                };
                self.stream.rates_at_s = new.map(|_| now_s);
                self.stream.omega = new.unwrap_or_default();
            }
        }
        Ok(())
    }
}
