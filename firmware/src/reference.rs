//! The pose reference: from the configuration, a timed schedule after arming, a trajectory
//! after arming, or a ground station (SET_POSITION_TARGET_LOCAL_NED for position and yaw with
//! velocity and acceleration feed-forward, SET_ATTITUDE_TARGET for the full attitude with body
//! rates). A ground-station reference stops the schedule and the trajectory until the next
//! arming. What the controller sees of a moving reference is a [`Motion`]: the trajectory
//! itself, or a streamed reference extrapolated from its feed-forward (docs/trajectory.md).

use fahex_core::lie::{exp_so3, rot_z, Se3};
use fahex_core::trajectory::{Limits, Trajectory, Waypoint};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::config::{ConfigError, FirmwareConfig};

/// The most waypoints a configured trajectory may have (320 bytes each, held on the heap
/// once, when the flight loop is built).
pub const TRAJECTORY_CAPACITY: usize = 512;

/// The trajectory type the firmware flies.
pub type FlightTrajectory = Trajectory<TRAJECTORY_CAPACITY>;

/// A streamed reference whose newest message is older than this is stopped: the reference
/// holds the last streamed pose at rest, s.
pub const STREAM_TIMEOUT_S: f64 = 0.3;

/// Spacing of the samples at which a trajectory is checked against the reference box, s.
const BOX_CHECK_STEP_S: f64 = 0.01;

/// A configured trajectory, checked and ready to fly.
#[derive(Debug, Clone)]
pub struct Planned {
    pub trajectory: Box<FlightTrajectory>,
    /// The time stretch applied to meet the limits (1: none).
    pub stretch: f64,
    /// The rotor thrusts it needs.
    pub thrusts: ThrustEnvelope,
}

/// The limits a trajectory is checked against (velocity and acceleration per world axis,
/// body rate and angular acceleration per body axis).
pub fn trajectory_limits(cfg: &FirmwareConfig) -> Limits {
    let l = &cfg.limits;
    Limits {
        max_speed_m_s: l.max_speed_m_s,
        max_accel_m_s2: l.max_accel_m_s2,
        max_rate_rad_s: l.max_rate_rad_s,
        max_angular_accel_rad_s2: l.max_angular_accel_rad_s2,
    }
}

/// Builds and checks the configured trajectory (`None` if there is none): it must build
/// (times increasing, attitude steps below the core's bound, at most
/// [`TRAJECTORY_CAPACITY`] waypoints), stay within the limits (or be stretched to, with
/// `reference.trajectory_time_scaling`) and stay inside the reference box between its
/// waypoints as well. Errors name the field and say what breaks, where and when.
pub fn plan(cfg: &FirmwareConfig) -> Result<Option<Planned>, ConfigError> {
    let r = &cfg.reference;
    if r.trajectory.is_empty() {
        return Ok(None);
    }
    let field = "reference.trajectory";
    let wps: Vec<Waypoint> = r.trajectory.iter().copied().map(Waypoint::from).collect();
    let built = FlightTrajectory::new(&wps).map_err(|e| ConfigError::new(field, e.to_string()))?;
    let limits = trajectory_limits(cfg);
    let (trajectory, stretch) = if r.trajectory_time_scaling {
        let (t, k) = built
            .time_scaled(&limits)
            .map_err(|e| ConfigError::new(field, format!("cannot be time-scaled: {e}")))?;
        (Box::new(t), k)
    } else {
        built.check(&limits).map_err(|e| {
            ConfigError::new(
                field,
                format!(
                    "needs more than the limits allow: {e} (stretch it, or set \
                     reference.trajectory_time_scaling = true)"
                ),
            )
        })?;
        (Box::new(built), 1.0)
    };
    let (t0, t1) = (trajectory.start_s(), trajectory.end_s());
    let steps = ((t1 - t0) / BOX_CHECK_STEP_S).ceil() as usize;
    let (min, max) = (cfg.limits.reference_min_m, cfg.limits.reference_max_m);
    for k in 0..=steps {
        let t = (t0 + k as f64 * BOX_CHECK_STEP_S).min(t1);
        let p = trajectory.sample(t).pose.pos;
        if let Some(i) = (0..3).find(|&i| !(p[i] >= min[i] && p[i] <= max[i])) {
            return Err(ConfigError::new(
                field,
                format!(
                    "leaves the reference box at t = {t:.2} s: {} = {:.3} m, box {:.3}..{:.3} m",
                    ["x", "y", "z"][i],
                    p[i],
                    min[i],
                    max[i]
                ),
            ));
        }
    }
    let thrusts = rotor_envelope(cfg, &trajectory)?;
    Ok(Some(Planned {
        trajectory,
        stretch,
        thrusts,
    }))
}

/// The smallest and largest rotor thrust a trajectory needs (N), with the rotor (1 to 6) and
/// time (s) of each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustEnvelope {
    pub min_n: f64,
    pub min_rotor: usize,
    pub min_t_s: f64,
    pub max_n: f64,
    pub max_rotor: usize,
    pub max_t_s: f64,
}

/// Checks that the rotors can fly `traj` with `limits.trajectory_thrust_margin` of `f_max`
/// left at both ends of every rotor's range: every 10 ms, the wrench the trajectory needs in
/// the body frame, `[m Rᵀ(a + (0, 0, G)); 𝓘α + ω × 𝓘ω]` (2.4), is allocated exactly
/// (`B⁻¹`, (3.12)). The margin is what the controller has left to correct errors; a pose the
/// rotors can hold only at their limits (a tilt near the edge of the vehicle's envelope) is
/// refused with the rotor, its thrust and the time.
pub fn rotor_envelope(
    cfg: &FirmwareConfig,
    traj: &FlightTrajectory,
) -> Result<ThrustEnvelope, ConfigError> {
    let field = "reference.trajectory";
    let s = cfg.structure()?;
    let b_inv = fahex_core::alloc::allocation_matrix(&s)
        .try_inverse()
        .ok_or_else(|| ConfigError::new("structure", "the allocation matrix is singular"))?;
    let margin = cfg.limits.trajectory_thrust_margin * cfg.vehicle.f_max_n;
    let (t0, t1) = (traj.start_s(), traj.end_s());
    let steps = ((t1 - t0) / BOX_CHECK_STEP_S).ceil() as usize;
    let mut env = ThrustEnvelope {
        min_n: f64::INFINITY,
        min_rotor: 0,
        min_t_s: t0,
        max_n: f64::NEG_INFINITY,
        max_rotor: 0,
        max_t_s: t0,
    };
    for k in 0..=steps {
        let t = (t0 + k as f64 * BOX_CHECK_STEP_S).min(t1);
        let sm = traj.sample(t);
        let r = sm.pose.rot;
        let force = r.transpose() * (sm.accel_m_s2 + Vector3::new(0.0, 0.0, s.gravity)) * s.mass;
        let w = sm.omega_rad_s;
        let torque = s.inertia * sm.alpha_rad_s2 + w.cross(&(s.inertia * w));
        let f =
            b_inv * nalgebra::Vector6::new(force.x, force.y, force.z, torque.x, torque.y, torque.z);
        for (i, fi) in f.iter().enumerate() {
            if *fi < env.min_n {
                (env.min_n, env.min_rotor, env.min_t_s) = (*fi, i + 1, t);
            }
            if *fi > env.max_n {
                (env.max_n, env.max_rotor, env.max_t_s) = (*fi, i + 1, t);
            }
        }
    }
    let (lo, hi) = (s.f_min[0] + margin, s.f_max[0] - margin);
    let beyond = |what: &str, n: f64, rotor: usize, t: f64| {
        ConfigError::new(
            field,
            format!(
                "the rotors cannot fly it: rotor {rotor} needs {n:.3} N at t = {t:.2} s, {what} \
                 {lo:.3}..{hi:.3} N (f_min..f_max less limits.trajectory_thrust_margin of \
                 f_max, kept for control)"
            ),
        )
    };
    if env.min_n.is_nan() || env.min_n < lo {
        return Err(beyond("below", env.min_n, env.min_rotor, env.min_t_s));
    }
    if env.max_n.is_nan() || env.max_n > hi {
        return Err(beyond("above", env.max_n, env.max_rotor, env.max_t_s));
    }
    Ok(env)
}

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

/// The feed-forward of a streamed reference, with the time each part was received.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Stream {
    position_at_s: f64,
    velocity: Vector3<f64>,
    accel: Vector3<f64>,
    attitude_at_s: f64,
    omega: Vector3<f64>,
    /// Body angular acceleration, rad/s²: the difference of the last two streamed body rates
    /// over their spacing (a stream has no field for it).
    alpha: Vector3<f64>,
    /// When the last body rates came, s (none: the next ones give no angular acceleration).
    rates_at_s: Option<f64>,
}

impl Stream {
    const STILL: Stream = Stream {
        position_at_s: 0.0,
        velocity: Vector3::new(0.0, 0.0, 0.0),
        accel: Vector3::new(0.0, 0.0, 0.0),
        attitude_at_s: 0.0,
        omega: Vector3::new(0.0, 0.0, 0.0),
        alpha: Vector3::new(0.0, 0.0, 0.0),
        rates_at_s: None,
    };

    fn moving(&self) -> bool {
        self.velocity != Vector3::zeros()
            || self.accel != Vector3::zeros()
            || self.omega != Vector3::zeros()
            || self.alpha != Vector3::zeros()
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ScheduleEntry;
    use fahex_core::config::WaypointFile;
    use fahex_core::lie::log_so3;
    use fahex_core::trajectory::rot_of_rpy;

    fn cfg() -> FirmwareConfig {
        let mut c = FirmwareConfig::default();
        c.reference.schedule = vec![
            ScheduleEntry {
                at_s: 15.0,
                position_m: [0.0, -1.0, 0.8],
                yaw_rad: 0.0,
            },
            ScheduleEntry {
                at_s: 25.0,
                position_m: [0.0, 1.0, 0.8],
                yaw_rad: 0.5,
            },
        ];
        c
    }

    fn pos(p: [f64; 3]) -> ReferenceRequest {
        ReferenceRequest::Position {
            p,
            yaw: None,
            velocity: None,
            accel: None,
        }
    }

    fn wp(t_s: f64, position_m: [f64; 3], rpy_rad: [f64; 3]) -> WaypointFile {
        WaypointFile {
            t_s,
            position_m,
            rpy_rad,
        }
    }

    fn rot_err(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        log_so3(&(a.transpose() * b)).norm()
    }

    #[test]
    fn schedule_steps_after_arming_and_gcs_overrides() {
        let mut r = ReferenceManager::new(&cfg());
        assert_eq!(r.update(0.0, None, true), None);
        assert_eq!(r.update(14.9, Some(14.9), true), None);
        assert_eq!(r.pose().pos, Vector3::new(0.0, 0.0, 0.8));
        assert_eq!(
            r.update(15.0, Some(15.0), true),
            Some(ReferenceEvent::ScheduleStep)
        );
        assert_eq!(r.pose().pos.y, -1.0);
        assert_eq!(
            r.update(30.0, Some(30.0), true),
            Some(ReferenceEvent::ScheduleStep)
        );
        assert_eq!(r.pose().rot, rot_z(0.5));
        r.on_arm(40.0);
        assert_eq!(r.pose().pos.y, 0.0);
        r.request(41.0, &pos([1.0, 2.0, 1.0])).unwrap();
        assert_eq!(
            r.update(60.0, Some(20.0), true),
            None,
            "a ground-station reference stops the schedule"
        );
        assert_eq!(r.pose().pos, Vector3::new(1.0, 2.0, 1.0));
        let q = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        r.request(
            61.0,
            &ReferenceRequest::Attitude {
                q: [q.w, q.i, q.j, q.k],
                omega: None,
            },
        )
        .unwrap();
        assert!((r.pose().rot - q.to_rotation_matrix().into_inner()).norm() < 1e-12);
        assert_eq!(r.pose().pos, Vector3::new(1.0, 2.0, 1.0));
        assert!(!r.motion(61.0).is_moving());
    }

    #[test]
    fn yaw_alone_keeps_roll_and_pitch() {
        let mut r = ReferenceManager::new(&cfg());
        r.on_arm(0.0);
        let q = UnitQuaternion::from_euler_angles(0.1, 0.2, -0.3);
        r.request(
            1.0,
            &ReferenceRequest::Attitude {
                q: [q.w, q.i, q.j, q.k],
                omega: None,
            },
        )
        .unwrap();
        r.request(
            1.0,
            &ReferenceRequest::Position {
                p: [0.0, 0.0, 1.0],
                yaw: Some(0.5),
                velocity: None,
                accel: None,
            },
        )
        .unwrap();
        let want = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.5);
        assert!(rot_err(&r.pose().rot, &want.to_rotation_matrix().into_inner()) < 1e-12);
    }

    #[test]
    fn bad_requests_are_refused_and_change_nothing() {
        let mut r = ReferenceManager::new(&cfg());
        let before = r.pose();
        let nan3 = Some([0.0, f64::NAN, 0.0]);
        for (req, why) in [
            (pos([f64::NAN, 0.0, 1.0]), ReferenceReject::Invalid),
            (
                ReferenceRequest::Position {
                    p: [0.0, 0.0, 100.0],
                    yaw: Some(0.0),
                    velocity: None,
                    accel: None,
                },
                ReferenceReject::OutOfBounds,
            ),
            (
                ReferenceRequest::Position {
                    p: [0.0, 0.0, 1.0],
                    yaw: None,
                    velocity: nan3,
                    accel: None,
                },
                ReferenceReject::Invalid,
            ),
            (
                ReferenceRequest::Position {
                    p: [0.0, 0.0, 1.0],
                    yaw: None,
                    velocity: None,
                    accel: Some([f64::INFINITY, 0.0, 0.0]),
                },
                ReferenceReject::Invalid,
            ),
            (
                ReferenceRequest::Attitude {
                    q: [0.5, 0.0, 0.0, 0.0],
                    omega: None,
                },
                ReferenceReject::Invalid,
            ),
            (
                ReferenceRequest::Attitude {
                    q: [1.0, 0.0, 0.0, 0.0],
                    omega: nan3,
                },
                ReferenceReject::Invalid,
            ),
        ] {
            assert_eq!(r.request(0.0, &req), Err(why));
        }
        assert_eq!(r.pose(), before);
        assert!(!r.motion(0.0).is_moving());
        let mut c = cfg();
        c.reference.accept_gcs = false;
        let mut r = ReferenceManager::new(&c);
        assert_eq!(
            r.request(0.0, &pos([0.0, 0.0, 1.0])),
            Err(ReferenceReject::NotAccepted)
        );
    }

    fn traj_cfg() -> FirmwareConfig {
        let mut c = cfg();
        c.reference.trajectory = vec![
            wp(2.0, [0.0, 0.0, 0.8], [0.0; 3]),
            wp(4.0, [0.5, 0.2, 1.0], [0.0, 0.1, 0.3]),
            wp(6.0, [1.0, 0.0, 0.8], [0.0; 3]),
        ];
        c
    }

    #[test]
    fn trajectory_flies_after_arming_and_holds_its_end() {
        let c = traj_cfg();
        let planned = plan(&c).unwrap().unwrap();
        assert_eq!(planned.stretch, 1.0);
        let truth = planned.trajectory.clone();
        let mut r = ReferenceManager::with_trajectory(&c, Some(planned));
        assert_eq!(r.trajectory_state(), TrajectoryState::Pending);
        r.on_arm(10.0);
        assert_eq!(r.update(11.0, Some(1.0), true), None);
        assert!(!r.motion(11.0).is_moving());
        assert_eq!(
            r.update(12.0, Some(2.0), true),
            Some(ReferenceEvent::TrajectoryStarted)
        );
        assert_eq!(r.update(13.0, Some(3.0), true), None);
        // The horizon is the trajectory on the arming clock.
        let m = r.motion(13.0);
        for tau in [0.0, 0.35, 1.0] {
            let got = m.pose_after(tau).unwrap();
            let want = truth.sample(3.0 + tau).pose;
            assert!((got.pos - want.pos).norm() < 1e-12 && rot_err(&got.rot, &want.rot) < 1e-12);
        }
        assert!((r.pose_at(13.0).pos - truth.sample(3.0).pose.pos).norm() < 1e-12);
        assert!((r.pose().pos - truth.sample(3.0).pose.pos).norm() < 1e-12);
        assert_eq!(
            r.update(16.0, Some(6.0), true),
            Some(ReferenceEvent::TrajectoryDone)
        );
        assert!(!r.motion(16.5).is_moving());
        assert_eq!(r.pose().pos, Vector3::new(1.0, 0.0, 0.8));
        // The schedule still runs after it.
        assert_eq!(
            r.update(25.0, Some(15.0), true),
            Some(ReferenceEvent::ScheduleStep)
        );

        // Not started in the fallback; a ground station ends it where it is.
        r.on_arm(100.0);
        assert_eq!(
            r.update(102.5, Some(2.5), false),
            Some(ReferenceEvent::TrajectorySkipped)
        );
        assert_eq!(r.trajectory_state(), TrajectoryState::Stopped);
        assert_eq!(r.update(104.0, Some(4.0), true), None);
        r.on_arm(200.0);
        r.update(203.0, Some(3.0), true);
        assert_eq!(r.trajectory_state(), TrajectoryState::Running);
        r.request(
            203.5,
            &ReferenceRequest::Position {
                p: [0.2, 0.0, 1.0],
                yaw: None,
                velocity: None,
                accel: None,
            },
        )
        .unwrap();
        assert_eq!(r.trajectory_state(), TrajectoryState::Stopped);
        assert!(rot_err(&r.pose().rot, &truth.sample(3.5).pose.rot) < 1e-12);
        assert_eq!(r.pose().pos, Vector3::new(0.2, 0.0, 1.0));
        // The fallback's stop holds the pose the trajectory had reached.
        r.on_arm(300.0);
        r.update(303.0, Some(3.0), true);
        assert!(r.stop_trajectory(303.2));
        assert!((r.pose().pos - truth.sample(3.2).pose.pos).norm() < 1e-12);
        assert!(!r.stop_trajectory(303.3));
    }

    #[test]
    fn plan_refuses_what_breaks_the_limits_or_the_box_and_stretches_on_request() {
        // One metre in 1.4 s from rest to rest: a peak acceleration of 10/√3 / 1.4² ≈ 2.95 m/s²
        // against the default 2 m/s².
        let mut c = cfg();
        c.reference.trajectory = vec![
            wp(1.0, [0.0, 0.0, 1.0], [0.0; 3]),
            wp(2.4, [1.0, 0.0, 1.0], [0.0; 3]),
        ];
        let e = plan(&c).unwrap_err();
        assert_eq!(e.field, "reference.trajectory");
        assert!(
            e.reason.contains("acceleration x") && e.reason.contains("limit 2 m/s²"),
            "{e}"
        );
        assert!(e.reason.contains("trajectory_time_scaling"), "{e}");
        c.reference.trajectory_time_scaling = true;
        let p = plan(&c).unwrap().unwrap();
        let peak = 10.0 / 3f64.sqrt() / (1.4 * 1.4);
        assert!(
            (p.stretch - (peak / 2.0).sqrt()).abs() < 1e-3,
            "{}",
            p.stretch
        );
        assert!(p.trajectory.check(&trajectory_limits(&c)).is_ok());
        assert_eq!(p.trajectory.start_s(), 1.0);

        // Inside the box at every waypoint, out of it in between (the spline overshoots).
        let mut c = cfg();
        c.limits.reference_min_m = [-1.0, -1.0, 0.0];
        c.limits.reference_max_m = [1.0, 1.0, 2.0];
        c.reference.trajectory = vec![
            wp(0.0, [0.0, 0.0, 1.0], [0.0; 3]),
            wp(3.0, [1.0, 0.0, 1.0], [0.0; 3]),
            wp(6.0, [1.0, 1.0, 1.0], [0.0; 3]),
        ];
        c.validate().unwrap();
        let e = plan(&c).unwrap_err();
        assert!(e.reason.contains("leaves the reference box"), "{e}");

        // Too many waypoints for the firmware's capacity.
        let mut c = cfg();
        c.reference.trajectory = (0..=TRAJECTORY_CAPACITY)
            .map(|i| wp(i as f64, [0.0, 0.0, 1.0], [0.0; 3]))
            .collect();
        let e = plan(&c).unwrap_err();
        assert!(e.reason.contains("room for 512"), "{e}");
    }

    #[test]
    fn the_rotors_must_leave_a_margin_along_the_trajectory() {
        // At rest and level: every rotor carries mG / (6 cos γ) (sideward tilt γ = 0.4234).
        let mut c = cfg();
        c.reference.trajectory = vec![
            wp(1.0, [0.0, 0.0, 1.0], [0.0; 3]),
            wp(3.0, [0.0, 0.0, 1.0], [0.0; 3]),
        ];
        let env = plan(&c).unwrap().unwrap().thrusts;
        let hover = 0.63 * 9.8 / (6.0 * 0.4234f64.cos());
        assert!(
            (env.min_n - hover).abs() < 1e-9 && (env.max_n - hover).abs() < 1e-9,
            "{env:?}"
        );
        // Pitched 0.2 rad at rest: two rotors near the bottom of their range, still inside.
        let pitched = |p: f64| {
            vec![
                wp(1.0, [0.0, 0.0, 1.0], [0.0, p, 0.0]),
                wp(3.0, [0.0, 0.0, 1.0], [0.0, p, 0.0]),
            ]
        };
        c.reference.trajectory = pitched(0.2);
        let env = plan(&c).unwrap().unwrap().thrusts;
        assert!(env.min_n > 0.15 && env.min_n < 0.3, "{env:?}");
        // Pitched 0.25 rad the lightest rotors would need 0.02 N, less than the margin's 0.15 N.
        c.reference.trajectory = pitched(0.25);
        let e = plan(&c).unwrap_err();
        assert!(
            e.reason.contains("the rotors cannot fly it: rotor")
                && e.reason.contains("below 0.150..2.850 N"),
            "{e}"
        );
        // Without a margin it is flyable.
        c.limits.trajectory_thrust_margin = 0.0;
        assert!(plan(&c).is_ok());
    }

    #[test]
    fn a_stream_is_extrapolated_from_its_feed_forward_and_held_when_it_stops() {
        let mut r = ReferenceManager::new(&cfg());
        r.on_arm(0.0);
        let (v, a, w) = ([0.4, -0.2, 0.1], [0.0, 0.5, 0.0], [0.0, 0.3, -0.2]);
        let r0 = rot_of_rpy(&[0.0, 0.1, 0.2]);
        let q = UnitQuaternion::from_matrix(&r0);
        r.request(
            1.0,
            &ReferenceRequest::Position {
                p: [0.0, 0.0, 1.0],
                yaw: None,
                velocity: Some(v),
                accel: Some(a),
            },
        )
        .unwrap();
        r.request(
            1.0,
            &ReferenceRequest::Attitude {
                q: [q.w, q.i, q.j, q.k],
                omega: Some(w),
            },
        )
        .unwrap();
        let m = r.motion(1.1);
        assert!(m.is_moving());
        for tau in [0.0, 0.2, 0.5] {
            let t = 0.1 + tau;
            let got = m.pose_after(tau).unwrap();
            let want_p = Vector3::new(0.0, 0.0, 1.0)
                + Vector3::from(v) * t
                + Vector3::from(a) * (0.5 * t * t);
            let want_r = r0 * exp_so3(&(Vector3::from(w) * t));
            assert!((got.pos - want_p).norm() < 1e-12, "{tau}");
            assert!(rot_err(&got.rot, &want_r) < 1e-12, "{tau}");
        }
        // Feed-forward beyond the limits is held to them (2 m/s, 2 m/s², 6 rad/s, 20 rad/s²).
        let mut b = ReferenceManager::new(&cfg());
        b.on_arm(0.0);
        b.request(
            1.0,
            &ReferenceRequest::Position {
                p: [0.0, 0.0, 1.0],
                yaw: None,
                velocity: Some([5.0, -0.5, 0.0]),
                accel: Some([0.0, -9.0, 1.0]),
            },
        )
        .unwrap();
        for (t, w) in [(1.0, [0.0, 0.0, 0.0]), (1.05, [0.0, 50.0, 3.0])] {
            b.request(
                t,
                &ReferenceRequest::Attitude {
                    q: [1.0, 0.0, 0.0, 0.0],
                    omega: Some(w),
                },
            )
            .unwrap();
        }
        match b.motion(1.05) {
            Motion::Extrapolated {
                velocity,
                accel,
                omega,
                alpha,
                ..
            } => {
                // (2, −0.5, 0) carried 0.05 s on by the bounded acceleration.
                assert!(
                    (velocity - Vector3::new(2.0, -0.6, 0.05)).norm() < 1e-12,
                    "{velocity}"
                );
                assert!(
                    (accel - Vector3::new(0.0, -2.0, 1.0)).norm() < 1e-12,
                    "{accel}"
                );
                assert_eq!(omega, Vector3::new(0.0, 6.0, 3.0));
                assert_eq!(alpha, Vector3::new(0.0, 20.0, 20.0));
            }
            other => panic!("{other:?}"),
        }
        // The extrapolation stays in the box.
        let far = m.pose_after(1000.0).unwrap().pos;
        assert!(r.allows([far.x, far.y, far.z]), "{far}");
        // A second body rate 0.05 s later (about the same axis, where the turn has a closed
        // form): the difference is the angular acceleration, and the attitude is carried on
        // with it.
        let w2 = [0.0, 0.45, -0.3];
        r.request(
            1.05,
            &ReferenceRequest::Attitude {
                q: [q.w, q.i, q.j, q.k],
                omega: Some(w2),
            },
        )
        .unwrap();
        let alpha = (Vector3::from(w2) - Vector3::from(w)) / 0.05;
        let m2 = r.motion(1.15);
        let got = m2.pose_after(0.2).unwrap();
        let t = 0.3;
        let want = r0 * exp_so3(&(Vector3::from(w2) * t + alpha * (0.5 * t * t)));
        assert!(
            rot_err(&got.rot, &want) < 1e-12,
            "{}",
            rot_err(&got.rot, &want)
        );
        // A yaw in a position target turns the streamed attitude about world z and keeps it
        // moving.
        r.request(
            1.15,
            &ReferenceRequest::Position {
                p: [0.0, 0.0, 1.0],
                yaw: Some(0.7),
                velocity: Some(v),
                accel: Some(a),
            },
        )
        .unwrap();
        let here = r.pose_at(1.15).rot;
        assert!((here[(1, 0)].atan2(here[(0, 0)]) - 0.7).abs() < 1e-12);
        assert!(r.motion(1.15).is_moving());
        // A fresh message keeps the stream going.
        assert_eq!(r.update(1.2, Some(1.2), true), None);
        // Silence beyond the timeout: the last streamed pose, at rest.
        let last = r.pose();
        assert_eq!(
            r.update(1.15 + STREAM_TIMEOUT_S + 0.01, Some(1.46), true),
            Some(ReferenceEvent::StreamStopped)
        );
        assert!(!r.motion(1.5).is_moving());
        assert_eq!(r.pose(), last);
        assert_eq!(r.pose().pos, Vector3::new(0.0, 0.0, 1.0));
        // A take-off or landing height stops a stream as well.
        r.request(
            2.0,
            &ReferenceRequest::Position {
                p: [0.0, 0.0, 1.0],
                yaw: None,
                velocity: Some(v),
                accel: None,
            },
        )
        .unwrap();
        r.set_height(2.5, 0.5);
        assert!(!r.motion(2.6).is_moving());
        assert!((r.pose().pos - Vector3::new(0.2, -0.1, 0.5)).norm() < 1e-12);
    }
}
