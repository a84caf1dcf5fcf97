//! The load-time checks of a configured trajectory: the limits, the reference box and the
//! rotors' thrust range, sampled together every 10 ms.

use fahex_core::model::Structure;
use fahex_core::trajectory::{Limits, Sample, Waypoint};
use nalgebra::{Matrix6, Vector3, Vector6};

use super::FlightTrajectory;
use crate::config::{ConfigError, FirmwareConfig};

/// Spacing of the samples at which a trajectory is checked against the box and the rotors, s.
const CHECK_STEP_S: f64 = 0.01;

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
/// [`TRAJECTORY_CAPACITY`](super::TRAJECTORY_CAPACITY) waypoints), stay within the limits
/// (or be stretched to, with `reference.trajectory_time_scaling`), stay inside the reference
/// box between its waypoints as well and leave the rotors their margin ([`rotor_envelope`]).
/// Errors name the field and say what breaks, where and when.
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
    let within = (cfg.limits.reference_min_m, cfg.limits.reference_max_m);
    let thrusts = sweep(cfg, &trajectory, Some(within))?;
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
    sweep(cfg, traj, None)
}

/// The rotor thrusts (N) a trajectory sample needs, and the range they must stay in.
struct Rotors {
    s: Structure,
    b_inv: Matrix6<f64>,
    /// Lowest and highest thrust allowed, N (f_min and f_max less the margin).
    lo_n: f64,
    hi_n: f64,
}

impl Rotors {
    fn of(cfg: &FirmwareConfig) -> Result<Self, ConfigError> {
        let s = cfg.structure()?;
        let b_inv = fahex_core::alloc::allocation_matrix(&s)
            .try_inverse()
            .ok_or_else(|| ConfigError::new("structure", "the allocation matrix is singular"))?;
        let margin = cfg.limits.trajectory_thrust_margin * cfg.vehicle.f_max_n;
        let (lo_n, hi_n) = (s.f_min[0] + margin, s.f_max[0] - margin);
        Ok(Self {
            s,
            b_inv,
            lo_n,
            hi_n,
        })
    }

    /// The thrusts (N) of the body wrench `[m Rᵀ(a + (0, 0, G)); 𝓘α + ω × 𝓘ω]` `sm` needs.
    fn thrusts(&self, sm: &Sample) -> Vector6<f64> {
        let s = &self.s;
        let r = sm.pose.rot;
        let force = r.transpose() * (sm.accel_m_s2 + Vector3::new(0.0, 0.0, s.gravity)) * s.mass;
        let w = sm.omega_rad_s;
        let torque = s.inertia * sm.alpha_rad_s2 + w.cross(&(s.inertia * w));
        self.b_inv * Vector6::new(force.x, force.y, force.z, torque.x, torque.y, torque.z)
    }

    /// `env` if it leaves the margin at both ends, else the error naming the rotor and time.
    fn check(&self, env: ThrustEnvelope) -> Result<ThrustEnvelope, ConfigError> {
        let (lo, hi) = (self.lo_n, self.hi_n);
        let beyond = |what: &str, n: f64, rotor: usize, t: f64| {
            ConfigError::new(
                "reference.trajectory",
                format!(
                    "the rotors cannot fly it: rotor {rotor} needs {n:.3} N at t = {t:.2} s, \
                     {what} {lo:.3}..{hi:.3} N (f_min..f_max less \
                     limits.trajectory_thrust_margin of f_max, kept for control)"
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
}

/// Samples `traj` every [`CHECK_STEP_S`] once: each position against the box `within` (world,
/// m; `None`: no box), and the rotor thrusts it needs into their envelope, which
/// [`Rotors::check`] then holds to the margin. A position outside the box is reported first,
/// then a structure the allocation cannot invert, then a rotor beyond its range.
fn sweep(
    cfg: &FirmwareConfig,
    traj: &FlightTrajectory,
    within: Option<([f64; 3], [f64; 3])>,
) -> Result<ThrustEnvelope, ConfigError> {
    let rotors = match (Rotors::of(cfg), within) {
        (Err(e), None) => return Err(e),
        (rotors, _) => rotors,
    };
    let (t0, t1) = (traj.start_s(), traj.end_s());
    let steps = ((t1 - t0) / CHECK_STEP_S).ceil() as usize;
    let mut env = ThrustEnvelope {
        min_n: f64::INFINITY,
        min_rotor: 0,
        min_t_s: t0,
        max_n: f64::NEG_INFINITY,
        max_rotor: 0,
        max_t_s: t0,
    };
    for k in 0..=steps {
        let t = (t0 + k as f64 * CHECK_STEP_S).min(t1);
        let sm = traj.sample(t);
        if let Some((min, max)) = within {
            let p = sm.pose.pos;
            if let Some(i) = (0..3).find(|&i| !(p[i] >= min[i] && p[i] <= max[i])) {
                return Err(ConfigError::new(
                    "reference.trajectory",
                    format!(
                        "leaves the reference box at t = {t:.2} s: {} = {:.3} m, \
                         box {:.3}..{:.3} m",
                        ["x", "y", "z"][i],
                        p[i],
                        min[i],
                        max[i]
                    ),
                ));
            }
        }
        let Ok(r) = &rotors else { continue };
        for (i, fi) in r.thrusts(&sm).iter().enumerate() {
            if *fi < env.min_n {
                (env.min_n, env.min_rotor, env.min_t_s) = (*fi, i + 1, t);
            }
            if *fi > env.max_n {
                (env.max_n, env.max_rotor, env.max_t_s) = (*fi, i + 1, t);
            }
        }
    }
    rotors?.check(env)
}
