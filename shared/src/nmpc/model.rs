//! The condensed NMPC objective: rollout of (5.7), (5.8) with the states eliminated
//! (5.13)-(5.15), the cost (5.9), its exact gradient by an adjoint sweep in O(N), and the
//! forward-sensitivity gradient (5.16) in O(N²) kept as the reference.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::problem::{rot_t_act_vjp, Problem, State};
use super::NmpcError;
use crate::lie::cay_so3_transpose_act;
use crate::lie::sixvec::{angular as tail, linear as head};
use crate::lie::step::{cay_step, cay_step_jacobians, cay_step_vjp};
use crate::lie::twist::TwistMap;

/// One step of the model (5.7), (5.8): the state after holding the Cayley input `u` for one
/// period, gravity included. This is also the plant of the closed-loop reproductions.
pub fn model_step(problem: &Problem, state: &State, u: &Vector6<f64>) -> Result<State, NmpcError> {
    if !state.is_finite() {
        return Err(NmpcError::NonFiniteState);
    }
    if !u.iter().all(|c| c.is_finite()) {
        return Err(NmpcError::NonFiniteInput);
    }
    let t = problem.period;
    let mut acc = *u;
    if problem.has_gravity_term() {
        let map = TwistMap::from_cayley(&state.twist, t).map_err(NmpcError::Geometry)?;
        acc += problem.gravity_term(&state.psi, &map).1;
    }
    let psi = cay_step(&state.psi, &state.twist, t).map_err(NmpcError::Geometry)?;
    let next = State {
        psi,
        twist: state.twist + acc * t,
    };
    if next.is_finite() {
        Ok(next)
    } else {
        Err(NmpcError::Geometry(crate::lie::LieError::NonFinite))
    }
}

/// One stage of the adjoint sweep: `(∂x_{k+1}/∂x_k)ᵀ λ_{k+1}` split as `(ψ, V)` parts, with
/// `λ_{k+1} = (lp, lv)`, at the stage state `(psi, tw)` with its twist map `map` and body
/// gravity `grav_body` (both used only when `G ≠ 0`). `None` on a singular step.
#[inline(always)]
pub(crate) fn stage_vjp(
    p: &Problem,
    psi: &Vector6<f64>,
    tw: &Vector6<f64>,
    map: &TwistMap,
    grav_body: &Vector3<f64>,
    lp: &Vector6<f64>,
    lv: &Vector6<f64>,
) -> Option<(Vector6<f64>, Vector6<f64>)> {
    let (_, gp, gv) = cay_step_vjp(psi, tw, p.period, lp).ok()?;
    let grav = (p.has_gravity_term()).then(|| gravity_vjp(p, psi, map, grav_body, lv));
    Some(stage_costate(&gp, &gv, lv, grav.as_ref()))
}

/// `(∂x_{k+1}/∂x_k)ᵀ λ_{k+1}` from the Cayley step's vector-Jacobian product `(gp, gv)`, the
/// co-state `lv` of `V⊙_{k+1}` (the identity part of the twist update) and the gravity term's
/// product ([`gravity_vjp`], `None` when `G = 0`).
#[inline(always)]
pub(crate) fn stage_costate(
    gp: &Vector6<f64>,
    gv: &Vector6<f64>,
    lv: &Vector6<f64>,
    grav: Option<&(Vector3<f64>, Vector3<f64>)>,
) -> (Vector6<f64>, Vector6<f64>) {
    let mut nlp = *gp;
    let mut nlv = lv + gv;
    if let Some((ge, gw)) = grav {
        nlp[3] += ge.x;
        nlp[4] += ge.y;
        nlp[5] += ge.z;
        nlv[3] += gw.x;
        nlv[4] += gw.y;
        nlv[5] += gw.z;
    }
    (nlp, nlv)
}

/// The gravity term's part of [`stage_vjp`]: `(∂(T·u_grav)/∂η⊙)ᵀlv` and `(∂(T·u_grav)/∂ω⊙)ᵀlv`
/// (the term depends on the attitude and the angular twist only).
#[inline(always)]
pub(crate) fn gravity_vjp(
    p: &Problem,
    psi: &Vector6<f64>,
    map: &TwistMap,
    grav_body: &Vector3<f64>,
    lv: &Vector6<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let lvv = head(lv) * p.period;
    let eta = tail(psi);
    // ∂u_grav/∂η⊙ = A · ∂(R(η)ᵀc)/∂η  (A symmetric).
    let ge = rot_t_act_vjp(&eta, &p.gravity_ref, &map.linear_apply(&lvv));
    (ge, gravity_vjp_omega(map, grav_body, &lvv))
}

/// The angular part of [`gravity_vjp`], `(∂(T·u_grav)/∂ω⊙)ᵀlv = W⁻¹ (T·G(η, r))ᵀ lvv` with
/// `lvv = T·lv_v` and `r` the body-frame gravity: linear in `r`.
#[inline(always)]
pub(crate) fn gravity_vjp_omega(
    map: &TwistMap,
    grav_body: &Vector3<f64>,
    lvv: &Vector3<f64>,
) -> Vector3<f64> {
    map.angular_inv_apply(&map.linear_accel_dir_vjp(grav_body, lvv))
}

/// Cached rollout of one input sequence: the stage states `(ψ⊙_k, V⊙_k)` for `k = 0..N−1`, the
/// final state, and per-stage gravity data for the adjoint sweep.
#[derive(Debug, Clone, Copy)]
pub struct Rollout<const N: usize> {
    pub(crate) psi: [Vector6<f64>; N],
    pub(crate) twist: [Vector6<f64>; N],
    pub(crate) psi_end: Vector6<f64>,
    pub(crate) twist_end: Vector6<f64>,
    /// `R(η⊙_k)ᵀ R_refᵀ (0, 0, −G)` per stage.
    pub(crate) grav_body: [Vector3<f64>; N],
    /// Twist maps at `V⊙_k` (only filled when `G ≠ 0`).
    pub(crate) maps: [TwistMap; N],
}

impl<const N: usize> Default for Rollout<N> {
    fn default() -> Self {
        Rollout {
            psi: [Vector6::zeros(); N],
            twist: [Vector6::zeros(); N],
            psi_end: Vector6::zeros(),
            twist_end: Vector6::zeros(),
            grav_body: [Vector3::zeros(); N],
            maps: [TwistMap::default(); N],
        }
    }
}

impl<const N: usize> Rollout<N> {
    /// A rollout with nothing simulated yet, built at compile time (its twist maps are
    /// placeholders until [`Self::run`]).
    pub(crate) const EMPTY: Self = {
        const Z6: Vector6<f64> = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        const Z3: Vector3<f64> = Vector3::new(0.0, 0.0, 0.0);
        Rollout {
            psi: [Z6; N],
            twist: [Z6; N],
            psi_end: Z6,
            twist_end: Z6,
            grav_body: [Z3; N],
            maps: [TwistMap::PLACEHOLDER; N],
        }
    };

    /// Simulate from `x0` under `u` and return the cost (5.9); `None` when a step is singular
    /// or anything becomes non-finite (the caller treats that as an infinite cost).
    pub fn run(&mut self, p: &Problem, x0: &State, u: &[Vector6<f64>; N]) -> Option<f64> {
        let t = p.period;
        let gravity = p.has_gravity_term();
        let mut psi = x0.psi;
        let mut tw = x0.twist;
        let mut cost = 0.0;
        for (k, uk) in u.iter().enumerate() {
            self.psi[k] = psi;
            self.twist[k] = tw;
            let mut acc = *uk;
            if gravity {
                self.maps[k] = TwistMap::from_cayley(&tw, t).ok()?;
                let (r, ug) = p.gravity_term(&psi, &self.maps[k]);
                acc += ug;
                self.grav_body[k] = r;
            }
            let psi1 = cay_step(&psi, &tw, t).ok()?;
            let tw1 = tw + acc * t;
            let du = uk - p.input_ref;
            cost += 0.5 * (p.q_pose.quad(&psi1) + p.q_twist.quad(&tw1) + p.q_input.quad(&du));
            psi = psi1;
            tw = tw1;
        }
        self.psi_end = psi;
        self.twist_end = tw;
        if cost.is_finite() {
            Some(cost)
        } else {
            None
        }
    }

    /// The predicted states `(ψ⊙_k, V⊙_k)` for `k = 1..N` of the last [`Self::run`].
    pub fn predicted(&self, k: usize) -> Option<State> {
        if k == 0 || k > N {
            return None;
        }
        if k == N {
            Some(State {
                psi: self.psi_end,
                twist: self.twist_end,
            })
        } else {
            Some(State {
                psi: self.psi[k],
                twist: self.twist[k],
            })
        }
    }

    /// Exact gradient `∂J/∂u⊙` of the last [`Self::run`] (same `p`, `u`) by a reverse sweep in
    /// O(N): with the co-states `λ_k = ∂J/∂(ψ⊙_k, V⊙_k)`,
    /// `∂J/∂u_k = Q_u(u_k − u_ref) + T λ^V_{k+1}` and `λ_k = ∇ℓ_k + (∂x_{k+1}/∂x_k)ᵀ λ_{k+1}`.
    /// Returns `false` if a non-finite value appeared.
    pub fn adjoint_gradient(
        &self,
        p: &Problem,
        u: &[Vector6<f64>; N],
        grad: &mut [Vector6<f64>; N],
    ) -> bool {
        let t = p.period;
        let mut lp = p.q_pose.apply(&self.psi_end);
        let mut lv = p.q_twist.apply(&self.twist_end);
        for k in (0..N).rev() {
            grad[k] = p.q_input.apply(&(u[k] - p.input_ref)) + lv * t;
            let Some((nlp0, nlv0)) = stage_vjp(
                p,
                &self.psi[k],
                &self.twist[k],
                &self.maps[k],
                &self.grav_body[k],
                &lp,
                &lv,
            ) else {
                return false;
            };
            let mut nlp = nlp0;
            let mut nlv = nlv0;
            if k > 0 {
                nlp += p.q_pose.apply(&self.psi[k]);
                nlv += p.q_twist.apply(&self.twist[k]);
            }
            lp = nlp;
            lv = nlv;
        }
        grad.iter().all(|g| g.iter().all(|c| c.is_finite()))
    }
}

/// Per-stage Jacobians for the forward-sensitivity gradient (5.16): `∂f/∂ψ`, `∂f/∂V`,
/// `∂u_grav/∂ψ`, `∂u_grav/∂V` at each stage of a rollout.
#[derive(Debug, Clone, Copy)]
pub struct SensitivityScratch<const N: usize> {
    f_psi: [Matrix6<f64>; N],
    f_tw: [Matrix6<f64>; N],
    g_eta: [Matrix3<f64>; N],
    g_w: [Matrix3<f64>; N],
}

impl<const N: usize> Default for SensitivityScratch<N> {
    fn default() -> Self {
        SensitivityScratch {
            f_psi: [Matrix6::zeros(); N],
            f_tw: [Matrix6::zeros(); N],
            g_eta: [Matrix3::zeros(); N],
            g_w: [Matrix3::zeros(); N],
        }
    }
}

impl<const N: usize> SensitivityScratch<N> {
    /// The gradient of the last `rollout.run(p, x0, u)` by the forward-sensitivity recursion
    /// (5.16) of the seed: O(N²) products of 6×6 matrices. Reference for the adjoint sweep.
    pub fn gradient(
        &mut self,
        p: &Problem,
        rollout: &Rollout<N>,
        u: &[Vector6<f64>; N],
        grad: &mut [Vector6<f64>; N],
    ) -> bool {
        let t = p.period;
        let gravity = p.has_gravity_term();
        for k in 0..N {
            let Ok((_, fp, fv)) = cay_step_jacobians(&rollout.psi[k], &rollout.twist[k], t) else {
                return false;
            };
            self.f_psi[k] = fp;
            self.f_tw[k] = fv;
            if gravity {
                let map = &rollout.maps[k];
                let eta = tail(&rollout.psi[k]);
                let (r, dr) = cay_so3_transpose_act(&eta, &p.gravity_ref);
                self.g_eta[k] = map.linear_matrix() * dr;
                self.g_w[k] = map.linear_accel_dir_matrix(&r) * map.angular_inv_matrix();
            }
        }
        // Weighted states ∇ℓ at k = 1..N.
        let lp = |k: usize| -> Vector6<f64> {
            if k == N {
                p.q_pose.apply(&rollout.psi_end)
            } else {
                p.q_pose.apply(&rollout.psi[k])
            }
        };
        let lv = |k: usize| -> Vector6<f64> {
            if k == N {
                p.q_twist.apply(&rollout.twist_end)
            } else {
                p.q_twist.apply(&rollout.twist[k])
            }
        };
        for m in 0..N {
            // Sensitivities of (ψ_{m+1}, V_{m+1}) to u_m.
            let mut s_psi = Matrix6::<f64>::zeros();
            let mut s_tw = Matrix6::<f64>::identity() * t;
            let mut g = p.q_input.apply(&(u[m] - p.input_ref)) + s_tw.transpose() * lv(m + 1);
            for n in (m + 1)..N {
                let new_psi = self.f_psi[n] * s_psi + self.f_tw[n] * s_tw;
                let mut new_tw = s_tw;
                if gravity {
                    // ∂u_grav/∂ψ and ∂u_grav/∂V have one non-zero 3×3 block (rows 0..3,
                    // columns 3..6).
                    let mut gp = Matrix6::<f64>::zeros();
                    gp.fixed_view_mut::<3, 3>(0, 3).copy_from(&self.g_eta[n]);
                    let mut gv = Matrix6::<f64>::zeros();
                    gv.fixed_view_mut::<3, 3>(0, 3).copy_from(&self.g_w[n]);
                    new_tw += (gp * s_psi + gv * s_tw) * t;
                }
                s_psi = new_psi;
                s_tw = new_tw;
                g += s_psi.transpose() * lp(n + 1) + s_tw.transpose() * lv(n + 1);
            }
            grad[m] = g;
        }
        grad.iter().all(|g| g.iter().all(|c| c.is_finite()))
    }
}
