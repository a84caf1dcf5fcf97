//! Tracking a moving SE(3) reference: the NMPC's prediction in the error coordinates about a
//! reference that moves from stage to stage, with the reference's own input as feed-forward
//! (docs/trajectory.md, "Tracking in the NMPC").
//!
//! **Reference.** Stage `k` (time `t₀ + kT`) has the reference pose `g_r,k` (world) for
//! `k = 0..=N+1`. The Cayley twist that carries the reference from one stage to the next in one
//! period is, as in (5.7),
//!
//! `V⊙_r,k = Cay⁻¹(g_r,k⁻¹ g_r,k+1)∨ / T`, so that `g_r,k+1 = g_r,k Cay(V̂⊙_r,k T)` exactly. (T1)
//!
//! **Error dynamics.** The state is `x_k = (ψ⊙_k, V⊙_k)` with `ψ⊙_k = Cay⁻¹(g_r,k⁻¹ g_k)∨` the
//! error pose about stage `k`'s reference and `V⊙_k` the vehicle's Cayley body twist, the same
//! state [`state_from_pose`](super::state_from_pose) gives for the error pose at stage 0. With
//! `g_k+1 = g_k Cay(V̂⊙_k T)` (5.7) and (T1), `e_k+1 = Cay(−V̂⊙_r,k T) e_k Cay(V̂⊙_k T)`:
//!
//! `ψ'_k = Cay⁻¹(Cay(−V̂⊙_r,k T) Cay(ψ̂⊙_k))∨`, `ψ⊙_k+1 = Cay⁻¹(Cay(ψ̂'_k) Cay(V̂⊙_k T))∨`, (T2)
//!
//! both Cayley steps of the form (5.5), (5.6) (the first with period 1 and the error as its
//! "twist"), so their vector-Jacobian products are those of
//! [`cay_step_vjp`](crate::lie::step::cay_step_vjp). The twist update is (5.8) with gravity in
//! the vehicle's body frame through the world attitude `R_r,k R(η⊙_k)`:
//!
//! `V⊙_k+1 = V⊙_k + T(u⊙_k + J(V⊙_k)[R(η⊙_k)ᵀ c_k; 0])`, `c_k = R_r,kᵀ((0, 0, −G) + d)`. (T3)
//!
//! **Feed-forward.** Zero error with the reference's twist is an equilibrium of (T2), (T3)
//! exactly when the input is the model inverted along the reference,
//!
//! `u⊙_ff,k = (V⊙_r,k+1 − V⊙_r,k)/T − J(V⊙_r,k)[c_k; 0]`; (T4)
//!
//! then `ψ⊙ = 0` and `V⊙ = V⊙_r` hold at every stage. At rest (`V⊙_r = 0`) it is the hover
//! input `u_term⊙`. It is the Cayley form of the reference's acceleration: on a straight
//! segment with constant attitude its physical value `J⁻¹u⊙_ff` is `R_rᵀ(a − (0, 0, −G) − d)`.
//!
//! **Cost.** `Σ_k ½(‖ψ⊙_k+1‖²_{Q_p} + ‖V⊙_k+1 − V⊙_r,k+1‖²_{Q_v} + ‖u⊙_k − u⊙_ref,k‖²_{Q_u})`
//! with `u⊙_ref,k = u⊙_ff,k` for [`InputCost::HoverOffset`] (which it generalises) and zero for
//! [`InputCost::Raw`] (the energy cost stays an energy cost). A constant reference at rest
//! gives back the regulation problem (5.9) about that pose.
//!
//! **What is supported.** The linear-quadratic model of the error dynamics depends on the stage
//! through `V⊙_r,k` and `c_k`; the workspace's Riccati preconditioner stays the one of the
//! problem linearised at its own reference attitude (a good approximation of the Hessian while
//! the reference's attitude is near it and its rates are moderate), and the relinearised
//! Newton models ([`Settings::relinearize`]) are not built for tracking: such settings are
//! refused with [`NmpcError::TrackingUnsupported`]. Both workspace storages track, the
//! flight one ([`ReferenceOnly`](super::ReferenceOnly)) without allocating.

use nalgebra::{Vector3, Vector6};

use super::lbfgs::{LbfgsOutcome, Objective};
use super::model::{gravity_vjp_omega, Rollout};
use super::precond::{Linearization, ModelStore};
use super::problem::{rot_t_act, rot_t_act_vjp, InputCost, Problem, State};
use super::settings::Settings;
use super::solver::{SolveReport, Workspace};
use super::NmpcError;
use crate::lie::sixvec::{angular as tail, finite as finite6, linear as head, linear_only as lin6};
use crate::lie::step::{cay_step, cay_step_vjp};
use crate::lie::twist::TwistMap;
use crate::lie::{cay, cay_inv, LieError, Se3};
use crate::trajectory::Trajectory;

#[cfg(test)]
#[path = "tracking_tests.rs"]
mod tests;

/// A reference pose is usable when finite and its attitude a rotation (to 1e-6, as
/// [`state_from_pose`](super::state_from_pose) asks of a measured one).
fn check_pose(g: &Se3) -> Result<(), NmpcError> {
    let r = &g.rot;
    if !g.is_finite()
        || (r.transpose() * r - nalgebra::Matrix3::identity()).amax() > 1e-6
        || r.determinant() < 0.0
    {
        return Err(NmpcError::InvalidReference);
    }
    Ok(())
}

/// The reference over one horizon and what a tracking solve derives from it (fixed size, no
/// heap): poses and Cayley twists (T1) per stage, and, prepared at each solve for the problem's
/// period, gravity and external acceleration, the body gravity `c_k` of (T3), the feed-forward
/// (T4) and the per-stage scratch of the rollout.
#[derive(Debug, Clone, Copy)]
pub struct Tracking<const N: usize> {
    set: bool,
    period: f64,
    /// `g_r,k`, `k = 0..N−1`, world frame (m).
    pose: [Se3; N],
    /// `g_r,N`.
    pose_end: Se3,
    /// `V⊙_r,k`, `k = 0..N−1` (m/s, 1/s; body frame of the reference).
    twist: [Vector6<f64>; N],
    /// `V⊙_r,N`.
    twist_end: Vector6<f64>,
    /// `−V⊙_r,k T`: the Cayley parameter of `g_r,k+1⁻¹ g_r,k`.
    back: [Vector6<f64>; N],
    /// `c_k = R_r,kᵀ((0, 0, −G) + d)` (m/s²).
    grav: [Vector3<f64>; N],
    /// `u⊙_ff,k` (T4).
    ff: [Vector6<f64>; N],
    /// The input the cost measures from at stage `k`.
    input_ref: [Vector6<f64>; N],
    /// `ψ'_k` of (T2) of the last rollout.
    mid: [Vector6<f64>; N],
}

impl<const N: usize> Default for Tracking<N> {
    fn default() -> Self {
        let z = Vector6::zeros();
        Tracking {
            set: false,
            period: 0.0,
            pose: [Se3::identity(); N],
            pose_end: Se3::identity(),
            twist: [z; N],
            twist_end: z,
            back: [z; N],
            grav: [Vector3::zeros(); N],
            ff: [z; N],
            input_ref: [z; N],
            mid: [z; N],
        }
    }
}

impl<const N: usize> Tracking<N> {
    /// No reference yet, built at compile time (for a `static` beside
    /// [`Workspace::EMPTY`]); the same as [`Self::new`].
    pub const EMPTY: Self = {
        const Z6: Vector6<f64> = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        const Z3: Vector3<f64> = Vector3::new(0.0, 0.0, 0.0);
        const I: Se3 = Se3 {
            rot: nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
            pos: Z3,
        };
        Tracking {
            set: false,
            period: 0.0,
            pose: [I; N],
            pose_end: I,
            twist: [Z6; N],
            twist_end: Z6,
            back: [Z6; N],
            grav: [Z3; N],
            ff: [Z6; N],
            input_ref: [Z6; N],
            mid: [Z6; N],
        }
    };

    /// No reference yet: a tracking solve refuses it ([`NmpcError::InvalidReference`]).
    pub fn new() -> Self {
        Self::default()
    }

    /// Set the reference from the poses `pose(k)` (world frame, m) of stages `k = 0..=N+1`
    /// (time `t₀ + kT`, `T = period_s` s): the stage twists (T1). On an error (a non-rotation or
    /// non-finite pose: [`NmpcError::InvalidReference`]; a period that is not positive and
    /// finite: [`NmpcError::InvalidPeriod`]; a step of a half turn or more:
    /// [`NmpcError::Geometry`]) no reference is left set.
    pub fn set_poses(
        &mut self,
        period_s: f64,
        mut pose: impl FnMut(usize) -> Se3,
    ) -> Result<(), NmpcError> {
        self.set = false;
        if !(period_s > 0.0 && period_s.is_finite()) {
            return Err(NmpcError::InvalidPeriod);
        }
        let mut prev = pose(0);
        check_pose(&prev)?;
        for k in 0..=N {
            let next = pose(k + 1);
            check_pose(&next)?;
            let step = cay_inv(&prev.inverse().compose(&next)).map_err(NmpcError::Geometry)?;
            let vr = step / period_s;
            if !finite6(&vr) {
                return Err(NmpcError::Geometry(LieError::NonFinite));
            }
            if k < N {
                self.pose[k] = prev;
                self.twist[k] = vr;
                self.back[k] = -step;
            } else {
                self.pose_end = prev;
                self.twist_end = vr;
            }
            prev = next;
        }
        self.period = period_s;
        self.set = true;
        Ok(())
    }

    /// Set the reference from `trajectory` sampled at `t0_s + k·period_s` (s), `k = 0..=N+1`
    /// (the times of [`Trajectory::sample_horizon`]). Errors as [`Self::set_poses`]; a
    /// non-finite `t0_s` is [`NmpcError::InvalidReference`].
    pub fn set_trajectory<const K: usize>(
        &mut self,
        trajectory: &Trajectory<K>,
        t0_s: f64,
        period_s: f64,
    ) -> Result<(), NmpcError> {
        if !t0_s.is_finite() {
            self.set = false;
            return Err(NmpcError::InvalidReference);
        }
        self.set_poses(period_s, |k| {
            trajectory.sample(t0_s + k as f64 * period_s).pose
        })
    }

    /// Whether a reference is set.
    pub fn is_set(&self) -> bool {
        self.set
    }

    /// The reference pose `g_r,k` of stage `k = 0..=N` (world frame).
    pub fn reference_pose(&self, k: usize) -> Option<Se3> {
        match k {
            _ if !self.set => None,
            k if k < N => Some(self.pose[k]),
            k if k == N => Some(self.pose_end),
            _ => None,
        }
    }

    /// The reference's Cayley twist `V⊙_r,k` (T1) of stage `k = 0..=N`.
    pub fn reference_twist(&self, k: usize) -> Option<Vector6<f64>> {
        match k {
            _ if !self.set => None,
            k if k < N => Some(self.twist[k]),
            k if k == N => Some(self.twist_end),
            _ => None,
        }
    }

    /// The feed-forward `u⊙_ff,k` (T4) of stage `k < N` as of the last tracking solve.
    pub fn feed_forward(&self, k: usize) -> Option<Vector6<f64>> {
        (self.set && k < N).then(|| self.ff[k])
    }

    /// The world pose `g_r,k Cay(ψ̂⊙)` of the error state `state` at stage `k = 0..=N` (e.g. a
    /// prediction of [`Workspace::predicted`] after a tracking solve).
    pub fn world_pose(&self, k: usize, state: &State) -> Option<Se3> {
        self.reference_pose(k).map(|g| g.compose(&cay(&state.psi)))
    }

    /// The stage data for `p`: `c_k`, (T4) and the cost's input reference.
    fn prepare(&mut self, p: &Problem) -> Result<(), NmpcError> {
        if !self.set {
            return Err(NmpcError::InvalidReference);
        }
        if self.period != p.period {
            return Err(NmpcError::InvalidPeriod);
        }
        let g_world = Vector3::new(0.0, 0.0, -p.gravity) + p.ext_accel;
        for k in 0..N {
            let c = self.pose[k].rot.transpose() * g_world;
            let map =
                TwistMap::from_cayley(&self.twist[k], p.period).map_err(NmpcError::Geometry)?;
            let next = if k + 1 < N {
                self.twist[k + 1]
            } else {
                self.twist_end
            };
            let ff = (next - self.twist[k]) / p.period - lin6(&map.linear_apply(&c));
            if !(finite6(&ff) && c.iter().all(|x| x.is_finite())) {
                return Err(NmpcError::Geometry(LieError::NonFinite));
            }
            self.grav[k] = c;
            self.ff[k] = ff;
            self.input_ref[k] = match p.input_cost {
                InputCost::HoverOffset => ff,
                InputCost::Raw => Vector6::zeros(),
            };
        }
        Ok(())
    }

    /// The reference twist the cost compares stage `k + 1` with.
    #[inline]
    fn twist_after(&self, k: usize) -> Vector6<f64> {
        if k + 1 < N {
            self.twist[k + 1]
        } else {
            self.twist_end
        }
    }

    /// Simulate (T2), (T3) from `x0` under `u` into `ro` (error states, twist maps and body
    /// gravity per stage) and return the tracking cost; `None` on a singular step or a
    /// non-finite value (an infinite cost for the solver).
    fn run(
        &mut self,
        ro: &mut Rollout<N>,
        p: &Problem,
        x0: &State,
        u: &[Vector6<f64>; N],
    ) -> Option<f64> {
        let t = p.period;
        let mut psi = x0.psi;
        let mut tw = x0.twist;
        let mut cost = 0.0;
        for (k, uk) in u.iter().enumerate() {
            ro.psi[k] = psi;
            ro.twist[k] = tw;
            let mut acc = *uk;
            let c = self.grav[k];
            if c != Vector3::zeros() {
                ro.maps[k] = TwistMap::from_cayley(&tw, t).ok()?;
                let r = rot_t_act(&tail(&psi), &c);
                acc += lin6(&ro.maps[k].linear_apply(&r));
                ro.grav_body[k] = r;
            }
            let mid = if self.back[k] == Vector6::zeros() {
                psi
            } else {
                cay_step(&self.back[k], &psi, 1.0).ok()?
            };
            self.mid[k] = mid;
            let psi1 = cay_step(&mid, &tw, t).ok()?;
            let tw1 = tw + acc * t;
            let dv = tw1 - self.twist_after(k);
            let du = uk - self.input_ref[k];
            cost += 0.5 * (p.q_pose.quad(&psi1) + p.q_twist.quad(&dv) + p.q_input.quad(&du));
            psi = psi1;
            tw = tw1;
        }
        ro.psi_end = psi;
        ro.twist_end = tw;
        cost.is_finite().then_some(cost)
    }

    /// Exact gradient of the last [`Self::run`] (same `p`, `u`) by the adjoint sweep: with
    /// `λ_k = ∂J/∂(ψ⊙_k, V⊙_k)`, `∂J/∂u⊙_k = Q_u(u⊙_k − u⊙_ref,k) + T λ^V_k+1` and
    /// `λ_k = ∇ℓ_k + (∂x_k+1/∂x_k)ᵀ λ_k+1`, the products through (T2) chained from the two
    /// Cayley steps and those of the gravity term of (T3) as in the regulation sweep.
    fn gradient(
        &self,
        ro: &Rollout<N>,
        p: &Problem,
        u: &[Vector6<f64>; N],
        grad: &mut [Vector6<f64>; N],
    ) -> bool {
        let t = p.period;
        let mut lp = p.q_pose.apply(&ro.psi_end);
        let mut lv = p.q_twist.apply(&(ro.twist_end - self.twist_end));
        for k in (0..N).rev() {
            grad[k] = p.q_input.apply(&(u[k] - self.input_ref[k])) + lv * t;
            // Second step of (T2): ψ'_k and V⊙_k.
            let Ok((_, g_mid, g_tw)) = cay_step_vjp(&self.mid[k], &ro.twist[k], t, &lp) else {
                return false;
            };
            // First step of (T2): the error enters as the step's "twist" over period 1.
            let mut nlp = if self.back[k] == Vector6::zeros() {
                g_mid
            } else {
                match cay_step_vjp(&self.back[k], &ro.psi[k], 1.0, &g_mid) {
                    Ok((_, _, g)) => g,
                    Err(_) => return false,
                }
            };
            let mut nlv = lv + g_tw;
            let c = self.grav[k];
            if c != Vector3::zeros() {
                // (T3): ∂(T·u_grav)/∂η⊙ = T·A·∂(R(η)ᵀc_k)/∂η (A symmetric), and the angular
                // part through the twist map, linear in the body gravity.
                let map = &ro.maps[k];
                let lvv = head(&lv) * t;
                let ge = rot_t_act_vjp(&tail(&ro.psi[k]), &c, &map.linear_apply(&lvv));
                let gw = gravity_vjp_omega(map, &ro.grav_body[k], &lvv);
                nlp[3] += ge.x;
                nlp[4] += ge.y;
                nlp[5] += ge.z;
                nlv[3] += gw.x;
                nlv[4] += gw.y;
                nlv[5] += gw.z;
            }
            if k > 0 {
                nlp += p.q_pose.apply(&ro.psi[k]);
                nlv += p.q_twist.apply(&(ro.twist[k] - self.twist[k]));
            }
            lp = nlp;
            lv = nlv;
        }
        grad.iter().all(finite6)
    }
}

struct TrackingObjective<'a, const N: usize> {
    p: &'a Problem,
    x0: &'a State,
    tracking: &'a mut Tracking<N>,
    rollout: &'a mut Rollout<N>,
}

impl<const N: usize> Objective<N> for TrackingObjective<'_, N> {
    fn cost(&mut self, x: &[Vector6<f64>; N]) -> Option<f64> {
        self.tracking.run(self.rollout, self.p, self.x0, x)
    }
    fn gradient(&mut self, x: &[Vector6<f64>; N], g: &mut [Vector6<f64>; N]) -> bool {
        self.tracking.gradient(self.rollout, self.p, x, g)
    }
}

/// The tracking problem keeps the reference gains: no model to rebuild.
impl<const N: usize> Linearization<N> for TrackingObjective<'_, N> {
    fn linearization(&self) -> Option<(&Problem, &Rollout<N>)> {
        None
    }
}

impl<const N: usize, const M: usize, S: ModelStore<N>> Workspace<N, M, S> {
    /// Solve the tracking problem (module documentation) from the error state `state` (the
    /// pose relative to `tracking`'s stage-0 reference and the vehicle's Cayley twist), with
    /// the weights, bounds, gravity and external acceleration of `problem` (its reference
    /// attitude only shapes the preconditioner). Warm start as for [`Self::solve`] (shift
    /// with [`ShiftFill::RepeatLast`](super::ShiftFill::RepeatLast)); a cold start begins at
    /// the projected feed-forward. Afterwards [`Self::predicted`] gives the error states about
    /// the stage references ([`Tracking::world_pose`] for world poses).
    ///
    /// Errors: a non-finite state; [`Settings::relinearize`] (not supported for tracking); no
    /// reference set or one set for another period; a reference whose feed-forward is not
    /// finite. Otherwise a report, whose inputs are finite whatever happened.
    pub fn solve_tracking(
        &mut self,
        problem: &Problem,
        tracking: &mut Tracking<N>,
        state: &State,
        settings: &Settings,
        deadline: Option<&mut dyn FnMut() -> bool>,
    ) -> Result<SolveReport, NmpcError> {
        if !state.is_finite() {
            return Err(NmpcError::NonFiniteState);
        }
        if settings.relinearize {
            return Err(NmpcError::TrackingUnsupported);
        }
        settings.check()?;
        tracking.prepare(problem)?;
        let cold = !self.warm;
        let plan = self.start(problem, settings);
        if cold {
            for (uk, ff) in self.u.iter_mut().zip(tracking.ff.iter()) {
                *uk = problem.project(ff);
            }
            self.lbfgs.x = self.u;
        }
        let mut model = plan.model(S::active_mut(&mut self.models));
        let mut deadline = deadline;
        let out = {
            let mut obj = TrackingObjective {
                p: problem,
                x0: state,
                tracking: &mut *tracking,
                rollout: &mut self.rollout,
            };
            self.lbfgs.run(
                &mut obj,
                &problem.lower,
                &problem.upper,
                &plan.settings.lbfgs(plan.face_first),
                model.as_mut(),
                &mut deadline,
            )
        };
        Ok(self.finish_tracking(problem, tracking, state, out))
    }

    /// As the regulation solve's end, the rollout re-run being the tracking one.
    fn finish_tracking(
        &mut self,
        problem: &Problem,
        tracking: &mut Tracking<N>,
        state: &State,
        out: LbfgsOutcome,
    ) -> SolveReport {
        self.finish_with(out, |rollout, u| tracking.run(rollout, problem, state, u))
    }
}
