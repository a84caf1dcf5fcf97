//! Timed-waypoint trajectories on SE(3): the reference the NMPC and the firmware sample over
//! their horizon.
//!
//! A [`Trajectory`] holds up to `K` [`Waypoint`]s (fixed capacity, no heap): a time (s), a
//! position (m, world frame: z up, x north, y west) and an attitude as roll, pitch, yaw (rad,
//! body → world, `R = R_z(yaw) R_y(pitch) R_x(roll)`, see [`rot_of_rpy`]; body frame x
//! forward, y left, z along the thrust of an untilted rotor). It passes through every waypoint
//! exactly and is at rest at both ends; before the first waypoint it holds the first at rest,
//! after the last the last.
//!
//! - **Position** is the quintic spline of least integrated squared jerk through the waypoint
//!   positions with zero velocity and acceleration at both ends (C⁴, see `spline.rs`).
//! - **Attitude** is, on each segment, `R(t) = R_i exp(r(t)^)` with `r` a quintic in the
//!   tangent space at `R_i` running from `0` to `φ_i = log(R_iᵀ R_{i+1})` (the shorter way;
//!   consecutive attitudes may differ by at most [`MAX_ATTITUDE_STEP_RAD`]). The ends of each
//!   quintic are matched through the right Jacobian of exp to a body angular velocity and
//!   acceleration chosen per waypoint, so `ω` and `α` are continuous: the attitude is C². The
//!   per-waypoint rates are those of the same least-jerk spline run on the accumulated steps
//!   `φ_0 + … + φ_{i−1}` (exact for rotations about a fixed axis), zero at both ends, with the
//!   steps corrected once for the non-commuting rotations of a tumbling body.
//! - A [`Sample`] gives the pose, the velocity (m/s) and acceleration (m/s²) in the world
//!   frame, and the angular velocity `ω` (rad/s) and acceleration `α` (rad/s²) in the body
//!   frame: `Ṙ = R ω̂`, `α = ω̇`.
//! - [`Trajectory::check`] compares the peaks against [`Limits`], per component, and
//!   [`Trajectory::time_scaled`] stretches time uniformly by the least factor that meets them.

mod attitude;
mod limits;
mod spline;
#[cfg(test)]
mod tests;

use core::fmt;

use nalgebra::{Matrix2, Matrix3, Vector3};

use crate::lie::{exp_so3, log_so3, Se3};

pub use attitude::rot_of_rpy;
pub use limits::{Axis, LimitError, LimitViolation, Limits, Quantity};

/// The largest rotation (rad) between the attitudes of consecutive waypoints. The attitude
/// turns the shorter way between them, which is ambiguous at a half turn; larger turns need
/// intermediate waypoints.
pub const MAX_ATTITUDE_STEP_RAD: f64 = 3.0;

/// One timed pose the trajectory passes through.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Time (s), on any clock shared with the sampler.
    pub t_s: f64,
    /// Position of the body origin, world frame (m).
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw (rad): body → world `R_z(yaw) R_y(pitch) R_x(roll)`.
    pub rpy_rad: [f64; 3],
}

impl Waypoint {
    /// A waypoint at the world origin, level, at time zero.
    pub const ORIGIN: Waypoint = Waypoint::new(0.0, [0.0; 3], [0.0; 3]);

    /// A waypoint at `t_s` (s), `position_m` (m, world) and `rpy_rad` (rad).
    pub const fn new(t_s: f64, position_m: [f64; 3], rpy_rad: [f64; 3]) -> Self {
        Self {
            t_s,
            position_m,
            rpy_rad,
        }
    }
}

/// Why waypoints were refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryError {
    /// Fewer than two waypoints.
    TooFew { given: usize },
    /// More waypoints than the capacity `K`.
    TooMany { given: usize, capacity: usize },
    /// The time of waypoint `index` is not finite.
    NonFiniteTime { index: usize },
    /// The time of waypoint `index` is not after that of waypoint `index − 1`.
    NonIncreasingTime { index: usize },
    /// A position or angle of waypoint `index` is not finite.
    NonFiniteValue { index: usize },
    /// The attitudes of waypoints `index` and `index + 1` differ by more than
    /// [`MAX_ATTITUDE_STEP_RAD`].
    AttitudeStepTooLarge { index: usize },
    /// The spline system could not be solved in floating point (waypoint times so unevenly or
    /// closely spaced that it overflows).
    Unsolvable,
}

impl fmt::Display for TrajectoryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            TrajectoryError::TooFew { given } => {
                write!(f, "{given} waypoints given, at least 2 needed")
            }
            TrajectoryError::TooMany { given, capacity } => {
                write!(f, "{given} waypoints given, room for {capacity}")
            }
            TrajectoryError::NonFiniteTime { index } => {
                write!(f, "waypoint {index}: time not finite")
            }
            TrajectoryError::NonIncreasingTime { index } => {
                write!(f, "waypoint {index}: time not after the previous waypoint's")
            }
            TrajectoryError::NonFiniteValue { index } => {
                write!(f, "waypoint {index}: position or angle not finite")
            }
            TrajectoryError::AttitudeStepTooLarge { index } => write!(
                f,
                "waypoints {index} and {}: attitudes differ by more than {MAX_ATTITUDE_STEP_RAD} rad",
                index + 1
            ),
            TrajectoryError::Unsolvable => {
                f.write_str("spline system not solvable (waypoint spacing too extreme)")
            }
        }
    }
}

/// The trajectory at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time of the sample (s).
    pub t_s: f64,
    /// Pose: attitude body → world and position (m, world).
    pub pose: Se3,
    /// Velocity of the body origin, world frame (m/s).
    pub velocity_m_s: Vector3<f64>,
    /// Acceleration of the body origin, world frame (m/s²).
    pub accel_m_s2: Vector3<f64>,
    /// Angular velocity, body frame (rad/s): `Ṙ = R ω̂`.
    pub omega_rad_s: Vector3<f64>,
    /// Angular acceleration `ω̇`, body frame (rad/s²).
    pub alpha_rad_s2: Vector3<f64>,
}

impl Sample {
    /// At rest at `pose`.
    fn at_rest(t_s: f64, pose: Se3) -> Self {
        Self {
            t_s,
            pose,
            velocity_m_s: Vector3::zeros(),
            accel_m_s2: Vector3::zeros(),
            omega_rad_s: Vector3::zeros(),
            alpha_rad_s2: Vector3::zeros(),
        }
    }
}

/// A trajectory through at most `K` timed waypoints (see the module documentation).
///
/// All storage is inline, 320 bytes per unit of capacity `K`; building one also takes about
/// `40·K` bytes of stack for the spline solve besides the value itself.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory<const K: usize> {
    n: usize,
    wps: [Waypoint; K],
    /// Knot positions (m), velocities (m/s), accelerations (m/s²), world frame.
    p: [Vector3<f64>; K],
    v: [Vector3<f64>; K],
    a: [Vector3<f64>; K],
    /// Knot attitudes and body rates (rad/s) and angular accelerations (rad/s²).
    rot: [Matrix3<f64>; K],
    omega: [Vector3<f64>; K],
    alpha: [Vector3<f64>; K],
    /// Per segment `i`: the step `φ_i` (rad) and the tangent-space rates `ṙ`, `r̈` at its end.
    phi: [Vector3<f64>; K],
    rd_end: [Vector3<f64>; K],
    rdd_end: [Vector3<f64>; K],
}

impl<const K: usize> Trajectory<K> {
    /// The trajectory through `waypoints` (in time order).
    ///
    /// Errors: fewer than 2 or more than `K` waypoints; a time not finite or not after the
    /// previous one; a position or angle not finite; consecutive attitudes more than
    /// [`MAX_ATTITUDE_STEP_RAD`] apart; a spline system that overflows.
    pub fn new(waypoints: &[Waypoint]) -> Result<Self, TrajectoryError> {
        let n = waypoints.len();
        if n < 2 {
            return Err(TrajectoryError::TooFew { given: n });
        }
        if n > K {
            return Err(TrajectoryError::TooMany {
                given: n,
                capacity: K,
            });
        }
        for (i, w) in waypoints.iter().enumerate() {
            if !w.t_s.is_finite() {
                return Err(TrajectoryError::NonFiniteTime { index: i });
            }
            // Also refuses equal times and a span that overflows to infinity.
            if i > 0 && (w.t_s <= waypoints[i - 1].t_s || !(w.t_s - waypoints[0].t_s).is_finite()) {
                return Err(TrajectoryError::NonIncreasingTime { index: i });
            }
            if !w
                .position_m
                .iter()
                .chain(w.rpy_rad.iter())
                .all(|x| x.is_finite())
            {
                return Err(TrajectoryError::NonFiniteValue { index: i });
            }
        }
        let z = Vector3::zeros();
        let mut tr = Self {
            n,
            wps: [Waypoint::ORIGIN; K],
            p: [z; K],
            v: [z; K],
            a: [z; K],
            rot: [Matrix3::identity(); K],
            omega: [z; K],
            alpha: [z; K],
            phi: [z; K],
            rd_end: [z; K],
            rdd_end: [z; K],
        };
        let mut t = [0.0; K];
        for (i, w) in waypoints.iter().enumerate() {
            tr.wps[i] = *w;
            t[i] = w.t_s;
            tr.p[i] = Vector3::from(w.position_m);
            tr.rot[i] = rot_of_rpy(&w.rpy_rad);
        }
        // Attitude steps, accumulated into `rd_end` (used as scratch until the end rates).
        for i in 0..n - 1 {
            let phi = log_so3(&(tr.rot[i].transpose() * tr.rot[i + 1]));
            let turn = phi.norm();
            if turn.is_nan() || turn > MAX_ATTITUDE_STEP_RAD {
                return Err(TrajectoryError::AttitudeStepTooLarge { index: i });
            }
            tr.phi[i] = phi;
            tr.rd_end[i + 1] = tr.rd_end[i] + phi;
        }
        let mut scratch = [Matrix2::zeros(); K];
        if !spline::solve_knots(&t[..n], &tr.p[..n], &mut tr.v, &mut tr.a, &mut scratch) {
            return Err(TrajectoryError::Unsolvable);
        }
        for pass in 0..2 {
            if pass == 1 {
                // The steps of a curve with body rate ω carry, beyond ∫ω dt, the commutator
                // term `(h²/12) ω_i × ω_{i+1}` (second term of the Magnus expansion, rates
                // linear over the segment); removing it with the first pass's rates makes the
                // accumulated steps follow ∫ω dt to third order.
                for i in 0..n - 1 {
                    let h = t[i + 1] - t[i];
                    let corr = tr.omega[i].cross(&tr.omega[i + 1]) * (h * h / 12.0);
                    tr.rd_end[i + 1] = tr.rd_end[i] + tr.phi[i] - corr;
                }
            }
            if !spline::solve_knots(
                &t[..n],
                &tr.rd_end[..n],
                &mut tr.omega,
                &mut tr.alpha,
                &mut scratch,
            ) {
                return Err(TrajectoryError::Unsolvable);
            }
        }
        for i in 0..n - 1 {
            let (rd, rdd) = attitude::tangent_rates(&tr.phi[i], &tr.omega[i + 1], &tr.alpha[i + 1]);
            tr.rd_end[i] = rd;
            tr.rdd_end[i] = rdd;
        }
        tr.rd_end[n - 1] = z;
        let finite = |x: &[Vector3<f64>]| x.iter().all(|v| v.iter().all(|c| c.is_finite()));
        if !finite(&tr.rd_end[..n]) || !finite(&tr.rdd_end[..n]) {
            return Err(TrajectoryError::Unsolvable);
        }
        Ok(tr)
    }

    /// The waypoints, in time order.
    pub fn waypoints(&self) -> &[Waypoint] {
        &self.wps[..self.n]
    }

    /// The number of waypoints (at least 2).
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false: a trajectory has at least two waypoints.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Time of the first waypoint (s).
    pub fn start_s(&self) -> f64 {
        self.wps[0].t_s
    }

    /// Time of the last waypoint (s).
    pub fn end_s(&self) -> f64 {
        self.wps[self.n - 1].t_s
    }

    /// Duration from the first to the last waypoint (s).
    pub fn duration_s(&self) -> f64 {
        self.end_s() - self.start_s()
    }

    /// Duration of segment `i` (s), from waypoint `i` to `i + 1`.
    fn seg_len(&self, i: usize) -> f64 {
        self.wps[i + 1].t_s - self.wps[i].t_s
    }

    /// The trajectory `tau` (s) into segment `i` (`0 ≤ tau ≤` its duration).
    fn eval(&self, i: usize, tau: f64) -> Sample {
        let h = self.seg_len(i);
        let [p, v, a] = spline::hermite5(
            h,
            &self.p[i],
            &self.v[i],
            &self.a[i],
            &self.p[i + 1],
            &self.v[i + 1],
            &self.a[i + 1],
            tau,
        );
        let [r, rd, rdd] = spline::hermite5(
            h,
            &Vector3::zeros(),
            &self.omega[i],
            &self.alpha[i],
            &self.phi[i],
            &self.rd_end[i],
            &self.rdd_end[i],
            tau,
        );
        let (omega, alpha) = attitude::body_rates(&r, &rd, &rdd);
        Sample {
            t_s: self.wps[i].t_s + tau,
            pose: Se3::new(self.rot[i] * exp_so3(&r), p),
            velocity_m_s: v,
            accel_m_s2: a,
            omega_rad_s: omega,
            alpha_rad_s2: alpha,
        }
    }

    /// The trajectory at time `t_s` (s). Before the first waypoint (and for a NaN time) the
    /// first waypoint at rest, from the last waypoint on the last at rest.
    pub fn sample(&self, t_s: f64) -> Sample {
        let first = &self.wps[0];
        if t_s.is_nan() || t_s <= first.t_s {
            return Sample::at_rest(t_s, Se3::new(self.rot[0], self.p[0]));
        }
        let last = self.n - 1;
        if t_s >= self.wps[last].t_s {
            return Sample::at_rest(t_s, Se3::new(self.rot[last], self.p[last]));
        }
        // The segment i with t_i ≤ t < t_{i+1}; 1 ≤ count ≤ n − 1 here.
        let count = self.wps[..self.n].partition_point(|w| w.t_s <= t_s);
        let i = count - 1;
        let mut s = self.eval(i, t_s - self.wps[i].t_s);
        s.t_s = t_s;
        s
    }

    /// Fills `out` with the samples at `t0_s + k·dt_s`, `k = 0, 1, …` (s): one per horizon
    /// stage.
    pub fn sample_horizon(&self, t0_s: f64, dt_s: f64, out: &mut [Sample]) {
        for (k, s) in out.iter_mut().enumerate() {
            *s = self.sample(t0_s + k as f64 * dt_s);
        }
    }
}
