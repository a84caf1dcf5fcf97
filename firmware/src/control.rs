//! Controllers the flight loop can run, and the shaping of their output into the low-level
//! setpoint (docs/design.md, "Interfaces": body rates and body force).
//!
//! A [`Controller`] maps the estimated pose and twist plus the reference pose to the physical
//! control acceleration `u = [u_tr; u_rot]` of (2.5) in the body frame: `V̇ = u + [Rᵀ(0,0,−G); 0]`,
//! so `u` contains the gravity compensation (at hover `u_tr = (0, 0, G)`). The loop turns it
//! into the commanded angular velocity `ω + u_rot·T` and the body force `m(u_tr + ω × v)`
//! (the Coriolis term of (2.4)), see [`shape_setpoint`].

use fahex_core::analytic::OptimalPd;
use fahex_core::lie::Se3;
use nalgebra::{Vector3, Vector6};

pub use crate::reference::Motion;

/// What a controller is given each period.
#[derive(Debug, Clone, Copy)]
pub struct ControlState<'a> {
    /// Estimated world pose of the body (predicted over the mocap latency).
    pub pose: Se3,
    /// Estimated body twist `[v; ω]`, m/s and rad/s.
    pub twist: Vector6<f64>,
    /// Reference world pose now.
    pub reference: Se3,
    /// How the reference moves over the horizon (a controller that cannot use it regulates
    /// to `reference`).
    pub motion: Motion<'a>,
    /// Estimated unmodelled acceleration `d` acting on the vehicle, world frame, m/s²
    /// ([`fahex_core::observer`]): the controllers predict with `V̇ = u + [Rᵀ((0, 0, −G) + d); 0]`.
    pub disturbance: Vector3<f64>,
}

impl ControlState<'_> {
    /// At rest at a still reference, undisturbed: the state a controller must hold.
    pub fn at_rest(reference: Se3) -> Self {
        Self {
            pose: reference,
            twist: Vector6::zeros(),
            reference,
            disturbance: Vector3::zeros(),
            motion: Motion::Still,
        }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveOutcome {
    /// Converged to the tolerance (or a closed-form law).
    Converged,
    /// Stopped at the iteration cap with a finite, feasible input.
    MaxIterations,
    /// Stopped by the deadline with a finite, feasible input.
    Deadline,
}

impl SolveOutcome {
    /// Small code for telemetry and logs (0 converged, 1 iteration cap, 2 deadline).
    pub fn code(self) -> u8 {
        match self {
            SolveOutcome::Converged => 0,
            SolveOutcome::MaxIterations => 1,
            SolveOutcome::Deadline => 2,
        }
    }
}

/// Solver by-products, published and logged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveInfo {
    pub outcome: SolveOutcome,
    pub iterations: u32,
    /// Cost of the returned solution (the value function for the analytic law).
    pub cost: f64,
}

/// A successful control computation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Physical control acceleration `[u_tr; u_rot]` (body frame, m/s², rad/s²), gravity
    /// compensation included.
    pub accel: Vector6<f64>,
    pub info: SolveInfo,
}

/// Why a controller produced no command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlError {
    /// The state or reference is not finite or not a rotation.
    InvalidState,
    /// A geometric map is singular there (a half turn of the error attitude).
    Singular,
    /// The solver failed numerically.
    SolverFailed,
    /// The result was not finite.
    NonFinite,
}

/// A pose controller run by the flight loop.
pub trait Controller {
    /// Computes the control acceleration. `deadline()` returns `true` once the time budget of
    /// this period is spent; iterative controllers must then return their best input.
    fn compute(
        &mut self,
        state: &ControlState,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<ControlOutput, ControlError>;

    /// Forgets warm-start data (called on arming and after a fallback).
    fn reset(&mut self) {}

    /// Takes new weights and input bounds from the controller section (a ground station's
    /// parameter set, applied while disarmed) and forgets the warm start. Controllers without
    /// such settings keep what they have.
    fn retune(&mut self, _c: &crate::config::ControllerConfig) -> Result<(), ControlError> {
        Ok(())
    }

    /// A short name for logs.
    fn name(&self) -> &'static str;
}

impl<C: Controller + ?Sized> Controller for Box<C> {
    fn compute(
        &mut self,
        state: &ControlState,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<ControlOutput, ControlError> {
        (**self).compute(state, deadline)
    }
    fn reset(&mut self) {
        (**self).reset()
    }
    fn retune(&mut self, c: &crate::config::ControllerConfig) -> Result<(), ControlError> {
        (**self).retune(c)
    }
    fn name(&self) -> &'static str {
        (**self).name()
    }
}

/// The error pose `g_ref⁻¹ g`.
pub fn error_pose(state: &ControlState) -> Se3 {
    state.reference.inverse().compose(&state.pose)
}

/// Gravity compensation `[Rᵀ(0, 0, G); 0]` for the world attitude `R` (body → world).
pub fn gravity_compensation(pose: &Se3, gravity: f64) -> Vector6<f64> {
    let g = pose.rot.transpose() * Vector3::new(0.0, 0.0, gravity);
    Vector6::new(g.x, g.y, g.z, 0.0, 0.0, 0.0)
}

fn finite6(v: &Vector6<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Integral action on the position error (world frame) for the analytic law: the integral
/// of `e = p − p_ref` adds `−k_i ∫e dt` to the world acceleration, each axis bounded to
/// `±limit`. Anti-windup: an axis stops integrating while its term is at the bound and the
/// error would push it further, and while the last setpoint was clipped
/// ([`AnalyticController::set_saturated`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntegralAction {
    /// `k_i`, 1/s³ (m/s² of acceleration per m·s of accumulated error).
    pub gain: f64,
    /// Bound of the integral term per world axis, m/s².
    pub limit_m_s2: f64,
    /// Time between two [`Controller::compute`] calls, s.
    pub dt_s: f64,
}

/// The analytic optimal PD law of Theorem 4.1 in the hexarotor form (4.14), flying under
/// gravity: the closed-loop acceleration of the law plus the gravity compensation (with the
/// estimated external acceleration taken off) and, when configured, integral action.
#[derive(Debug, Clone, Copy)]
pub struct AnalyticController {
    law: OptimalPd,
    gravity: f64,
    integral: Option<IntegralAction>,
    /// The integral term, world frame, m/s².
    term: Vector3<f64>,
    saturated: bool,
}

impl AnalyticController {
    /// From the diagonal of `ΓΓᵀ` at the special point and the ratio μ (`M = μ(ΓΓᵀ)⁻¹`,
    /// (4.14)), gravity in m/s².
    pub fn new(ggt_diag: &[f64; 6], mu: f64, gravity: f64) -> Option<Self> {
        let ggt = Vector6::from_row_slice(ggt_diag);
        let law = OptimalPd::for_hexarotor(&ggt, mu).ok()?;
        gravity.is_finite().then_some(Self {
            law,
            gravity,
            integral: None,
            term: Vector3::zeros(),
            saturated: false,
        })
    }

    /// With integral action (`None` when a value is not finite and positive).
    pub fn with_integral(mut self, i: IntegralAction) -> Option<Self> {
        let ok = [i.gain, i.limit_m_s2, i.dt_s]
            .iter()
            .all(|x| x.is_finite() && *x > 0.0);
        ok.then(|| {
            self.integral = Some(i);
            self
        })
    }

    /// The fallback law of a configuration (`[fallback]`, structure and gravity), called
    /// every `dt_s` seconds.
    pub fn from_config(
        cfg: &crate::config::FirmwareConfig,
        dt_s: f64,
    ) -> Result<Self, crate::config::ConfigError> {
        let d = cfg.fallback_weight_diag()?;
        let law = Self::new(&d, cfg.fallback.mu, cfg.vehicle.gravity_m_s2).ok_or_else(|| {
            crate::config::ConfigError::new("fallback.mu", "the analytic law cannot be built")
        })?;
        let f = &cfg.fallback;
        if f.integral_gain == 0.0 {
            return Ok(law);
        }
        law.with_integral(IntegralAction {
            gain: f.integral_gain,
            limit_m_s2: f.integral_limit_m_s2,
            dt_s,
        })
        .ok_or_else(|| {
            crate::config::ConfigError::new(
                "fallback.integral_gain",
                "integral action needs a positive gain, limit and period",
            )
        })
    }

    /// Whether the setpoint shaped from the last output was clipped (stops the integration).
    pub fn set_saturated(&mut self, saturated: bool) {
        self.saturated = saturated;
    }

    /// The integral term, world frame, m/s².
    pub fn integral_term(&self) -> Vector3<f64> {
        self.term
    }

    fn integrate(&mut self, e_world: &Vector3<f64>) {
        let Some(i) = self.integral else {
            return;
        };
        if self.saturated || !e_world.iter().all(|x| x.is_finite()) {
            return;
        }
        for k in 0..3 {
            let next = self.term[k] - i.gain * e_world[k] * i.dt_s;
            // Conditional integration: never past the bound.
            self.term[k] = next.clamp(-i.limit_m_s2, i.limit_m_s2);
        }
    }
}

impl Controller for AnalyticController {
    fn compute(
        &mut self,
        state: &ControlState,
        _deadline: &mut dyn FnMut() -> bool,
    ) -> Result<ControlOutput, ControlError> {
        if !(state.pose.is_finite()
            && state.reference.is_finite()
            && finite6(&state.twist)
            && state.disturbance.iter().all(|x| x.is_finite()))
        {
            return Err(ControlError::InvalidState);
        }
        let e = error_pose(state);
        let out = self
            .law
            .evaluate(&e.rot, &e.pos, &state.twist)
            .map_err(|_| ControlError::InvalidState)?;
        self.integrate(&(state.pose.pos - state.reference.pos));
        let world = self.term - state.disturbance;
        let extra = state.pose.rot.transpose() * world;
        let accel = out.accel
            + gravity_compensation(&state.pose, self.gravity)
            + Vector6::new(extra.x, extra.y, extra.z, 0.0, 0.0, 0.0);
        if !finite6(&accel) {
            return Err(ControlError::NonFinite);
        }
        Ok(ControlOutput {
            accel,
            info: SolveInfo {
                outcome: SolveOutcome::Converged,
                iterations: 0,
                cost: out.value,
            },
        })
    }

    fn reset(&mut self) {
        self.term = Vector3::zeros();
        self.saturated = false;
    }

    fn name(&self) -> &'static str {
        "analytic"
    }
}

/// The low-level setpoint: commanded body rate and body force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Commanded body angular velocity, rad/s (body frame, z up).
    pub rate: Vector3<f64>,
    /// Commanded body force, N (body frame).
    pub force: Vector3<f64>,
    /// Whether a rate or force component was clipped to its limit.
    pub saturated: bool,
}

impl Setpoint {
    /// `thrust_body`: force / (6·f_max), each component in [−1, 1].
    pub fn thrust_normalized(&self, f_max: f64) -> Vector3<f64> {
        self.force / (6.0 * f_max)
    }
}

/// Limits applied when shaping a setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeLimits {
    /// Vehicle mass, kg.
    pub mass: f64,
    /// Thrust of one rotor at full throttle, N.
    pub f_max: f64,
    /// Largest body rate per axis, rad/s.
    pub max_rate: f64,
}

/// Shapes a control acceleration into a setpoint held for `t_cmd` s:
/// `ω_cmd = ω + u_rot·t_cmd`, `F = m(u_tr + ω × v)`, each component clipped to
/// `±max_rate` and `±6 f_max`. `None` when the result is not finite (never sent).
pub fn shape_setpoint(
    accel: &Vector6<f64>,
    twist: &Vector6<f64>,
    t_cmd: f64,
    lim: &ShapeLimits,
) -> Option<Setpoint> {
    let v = twist.fixed_rows::<3>(0).into_owned();
    let w = twist.fixed_rows::<3>(3).into_owned();
    let u_tr = accel.fixed_rows::<3>(0).into_owned();
    let u_rot = accel.fixed_rows::<3>(3).into_owned();
    let rate = w + u_rot * t_cmd;
    let force = (u_tr + w.cross(&v)) * lim.mass;
    if !(rate.iter().chain(force.iter()).all(|x| x.is_finite())) {
        return None;
    }
    let fmax = 6.0 * lim.f_max;
    let mut saturated = false;
    let mut clip = |x: f64, m: f64| {
        if x.abs() > m {
            saturated = true;
            x.clamp(-m, m)
        } else {
            x
        }
    };
    let rate = rate.map(|x| clip(x, lim.max_rate));
    let force = force.map(|x| clip(x, fmax));
    Some(Setpoint {
        rate,
        force,
        saturated,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use fahex_core::lie::{exp_so3, rot_z};

    fn lim() -> ShapeLimits {
        ShapeLimits {
            mass: 0.63,
            f_max: 3.0,
            max_rate: 6.0,
        }
    }

    #[test]
    fn hover_shapes_to_the_weight() {
        let a = Vector6::new(0.0, 0.0, 9.8, 0.0, 0.0, 0.0);
        let s = shape_setpoint(&a, &Vector6::zeros(), 0.05, &lim()).unwrap();
        assert!((s.force.z - 0.63 * 9.8).abs() < 1e-12);
        assert_eq!(s.rate, Vector3::zeros());
        assert!(!s.saturated);
        assert!((s.thrust_normalized(3.0).z - 0.63 * 9.8 / 18.0).abs() < 1e-12);
    }

    #[test]
    fn coriolis_and_rate_terms() {
        // v = (1,0,0), ω = (0,0,1): ω × v = (0,1,0).
        let twist = Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        let a = Vector6::new(0.0, 0.0, 0.0, 2.0, 0.0, 0.0);
        let s = shape_setpoint(&a, &twist, 0.05, &lim()).unwrap();
        assert!((s.force - Vector3::new(0.0, 0.63, 0.0)).norm() < 1e-12);
        assert!((s.rate - Vector3::new(0.1, 0.0, 1.0)).norm() < 1e-12);
    }

    #[test]
    fn non_finite_is_never_shaped_and_limits_clip() {
        let a = Vector6::new(f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0);
        assert!(shape_setpoint(&a, &Vector6::zeros(), 0.05, &lim()).is_none());
        let a = Vector6::new(0.0, 0.0, 1e3, 1e4, 0.0, 0.0);
        let s = shape_setpoint(&a, &Vector6::zeros(), 0.05, &lim()).unwrap();
        assert!(s.saturated);
        assert_eq!(s.rate.x, 6.0);
        assert_eq!(s.force.z, 18.0);
    }

    #[test]
    fn analytic_controller_hovers_at_the_reference_and_pulls_back() {
        let mut c =
            AnalyticController::new(&[4.0, 4.0, 7.113, 3642.1, 3642.1, 1352.0], 1.0, 9.8).unwrap();
        let reference = Se3::new(rot_z(0.3), Vector3::new(1.0, -2.0, 0.8));
        let st = ControlState::at_rest(reference);
        let out = c.compute(&st, &mut || false).unwrap();
        assert!((out.accel - Vector6::new(0.0, 0.0, 9.8, 0.0, 0.0, 0.0)).norm() < 1e-9);
        // Displaced along world +x with the reference yawed: the push is along world −x.
        let st = ControlState {
            pose: Se3::new(rot_z(0.3), Vector3::new(1.5, -2.0, 0.8)),
            ..st
        };
        let out = c.compute(&st, &mut || false).unwrap();
        let world = st.pose.rot * out.accel.fixed_rows::<3>(0).into_owned();
        assert!(world.x < -0.1 && (world.z - 9.8).abs() < 1e-9, "{world}");
        // Tilted: gravity compensation is expressed in the body frame.
        let r = exp_so3(&Vector3::new(0.2, 0.0, 0.0));
        let st = ControlState {
            pose: Se3::new(r, reference.pos),
            reference: Se3::new(r, reference.pos),
            twist: Vector6::zeros(),
            disturbance: Vector3::zeros(),
            motion: Motion::Still,
        };
        let out = c.compute(&st, &mut || false).unwrap();
        let g = r.transpose() * Vector3::new(0.0, 0.0, 9.8);
        assert!((out.accel.fixed_rows::<3>(0) - g).norm() < 1e-9);
        let bad = ControlState {
            twist: Vector6::repeat(f64::NAN),
            ..st
        };
        assert_eq!(
            c.compute(&bad, &mut || false),
            Err(ControlError::InvalidState)
        );
    }

    /// The estimated external acceleration is taken off the command (at the reference the
    /// vehicle then hovers against gravity and the force together), and the integral term
    /// removes what the estimate misses: against the model as plant with a constant force it
    /// does not know, the analytic law with integral action comes to rest on the reference,
    /// without it it keeps an offset.
    #[test]
    fn disturbance_feed_forward_and_integral_action() {
        let mut c =
            AnalyticController::new(&[4.0, 4.0, 7.113, 3642.1, 3642.1, 1352.0], 1.0, 9.8).unwrap();
        let reference = Se3::new(rot_z(0.3), Vector3::new(0.0, 0.0, 0.8));
        let d = Vector3::new(0.4, -0.2, -0.9);
        let st = ControlState {
            pose: reference,
            twist: Vector6::zeros(),
            reference,
            disturbance: d,
            motion: Motion::Still,
        };
        let out = c.compute(&st, &mut || false).unwrap();
        let world = reference.rot * out.accel.fixed_rows::<3>(0).into_owned();
        assert!(
            (world - (Vector3::new(0.0, 0.0, 9.8) - d)).norm() < 1e-9,
            "{world}"
        );

        // Closed loop on the translational dynamics p̈ = R u_tr − (0, 0, G) + d at 100 Hz.
        let fly = |mut c: AnalyticController| {
            let dt = 0.01;
            let mut p = reference.pos;
            let mut v = Vector3::zeros();
            for _ in 0..3000 {
                let vb = reference.rot.transpose() * v;
                let st = ControlState {
                    pose: Se3::new(reference.rot, p),
                    twist: Vector6::new(vb.x, vb.y, vb.z, 0.0, 0.0, 0.0),
                    reference,
                    disturbance: Vector3::zeros(),
                    motion: Motion::Still,
                };
                let u = c.compute(&st, &mut || false).unwrap().accel;
                let a = reference.rot * u.fixed_rows::<3>(0).into_owned()
                    - Vector3::new(0.0, 0.0, 9.8)
                    + d;
                p += v * dt + a * (0.5 * dt * dt);
                v += a * dt;
            }
            (p - reference.pos, c.integral_term())
        };
        let (offset, _) = fly(c);
        assert!(offset.norm() > 0.05, "{offset}");
        let with_i = c
            .with_integral(IntegralAction {
                gain: 4.0,
                limit_m_s2: 2.0,
                dt_s: 0.01,
            })
            .unwrap();
        let (offset, term) = fly(with_i);
        assert!(offset.norm() < 1e-3, "{offset}");
        // The integral term settles on the force it replaces.
        assert!((term + d).norm() < 1e-2, "{term}");
        // Bounded: a force beyond the limit saturates the term at the limit.
        let weak = c
            .with_integral(IntegralAction {
                gain: 4.0,
                limit_m_s2: 0.3,
                dt_s: 0.01,
            })
            .unwrap();
        let (_, term) = fly(weak);
        assert!(term.iter().all(|x| x.abs() <= 0.3 + 1e-12));
        assert!(
            (term.x + 0.3).abs() < 1e-12 && (term.z - 0.3).abs() < 1e-12,
            "{term}"
        );
        assert!(c
            .with_integral(IntegralAction {
                gain: f64::NAN,
                limit_m_s2: 1.0,
                dt_s: 0.01
            })
            .is_none());
    }
}
