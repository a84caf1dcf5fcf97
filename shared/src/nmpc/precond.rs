//! Preconditioner of the condensed NMPC cost: the exact inverse Hessian of the problem
//! linearised at the reference (`ψ⊙ = 0`, `V⊙ = 0`, hover input), applied in O(N) by a
//! Riccati recursion whose gains are computed once per problem.
//!
//! Linearised at the origin, (5.7), (5.8) become the time-invariant system
//! `ψ' = ψ + T·V`, `V' = V + T·(u + C·ψ)` with `C·ψ = [ĉ η; 0]` (`c = R_refᵀ(0, 0, −G)`: the
//! derivative of the gravity term with respect to the attitude), and the cost (5.9) is
//! quadratic. Its condensed Hessian `H` is what makes long horizons ill-conditioned (a chain
//! of integrators); `H⁻¹q` is the solution of an LQ problem with linear input cost `−qᵀu` and
//! zero initial state, computed by one backward and one forward sweep.

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3, Vector6};

use super::problem::Problem;
use crate::lie::hat3;

type Mat12 = SMatrix<f64, 12, 12>;
type Mat6x12 = SMatrix<f64, 6, 12>;
type Mat12x6 = SMatrix<f64, 12, 6>;
type Vec12 = SVector<f64, 12>;

/// Riccati gains of the linearised problem for horizon `N`.
#[derive(Debug, Clone, Copy)]
pub struct LqPreconditioner<const N: usize> {
    /// Feedback gains `K_k` (6×12).
    gain: [Mat6x12; N],
    /// `S_k⁻¹ = (Q_u + BᵀP_{k+1}B)⁻¹`.
    s_inv: [Matrix6<f64>; N],
    /// `AᵀP_{k+1}B` (12×6).
    apb: [Mat12x6; N],
    period: f64,
    c_hat: Matrix3<f64>,
    /// The problem the gains were computed for (`None`: not built or not usable).
    built_for: Option<Problem>,
}

impl<const N: usize> Default for LqPreconditioner<N> {
    fn default() -> Self {
        LqPreconditioner {
            gain: [Mat6x12::zeros(); N],
            s_inv: [Matrix6::zeros(); N],
            apb: [Mat12x6::zeros(); N],
            period: 0.0,
            c_hat: Matrix3::zeros(),
            built_for: None,
        }
    }
}

impl<const N: usize> LqPreconditioner<N> {
    /// Compute the gains for `p` unless they already are; `false` when the Riccati recursion
    /// is not usable (a singular `S_k`, e.g. a zero input weight on some axis).
    pub(crate) fn ensure(&mut self, p: &Problem) -> bool {
        if self.built_for.as_ref() == Some(p) {
            return true;
        }
        self.built_for = None;
        let t = p.period;
        let c_hat = hat3(&p.gravity_ref);
        let mut a = Mat12::identity();
        a.fixed_view_mut::<6, 6>(0, 6)
            .copy_from(&(Matrix6::identity() * t));
        a.fixed_view_mut::<3, 3>(6, 3).copy_from(&(c_hat * t));
        let mut q = Mat12::zeros();
        q.fixed_view_mut::<6, 6>(0, 0).copy_from(&p.q_pose.matrix());
        q.fixed_view_mut::<6, 6>(6, 6)
            .copy_from(&p.q_twist.matrix());
        let r = p.q_input.matrix();
        let mut pm = q;
        for k in (0..N).rev() {
            // B = [0; T I]: P B = T·P[:, 6..12].
            let pb: Mat12x6 = pm.fixed_view::<12, 6>(0, 6) * t;
            let s = r + pb.fixed_view::<6, 6>(6, 0) * t;
            let s = (s + s.transpose()) * 0.5;
            let Some(ch) = s.cholesky() else {
                return false;
            };
            let s_inv = ch.inverse();
            let apb = a.transpose() * pb;
            let gain = -(s_inv * apb.transpose());
            let mut next = a.transpose() * pm * a + apb * gain;
            if k > 0 {
                next += q;
            }
            pm = (next + next.transpose()) * 0.5;
            self.gain[k] = gain;
            self.s_inv[k] = s_inv;
            self.apb[k] = apb;
        }
        let finite = self.gain.iter().all(|g| g.iter().all(|c| c.is_finite()))
            && self.s_inv.iter().all(|g| g.iter().all(|c| c.is_finite()));
        if !finite {
            return false;
        }
        self.period = t;
        self.c_hat = c_hat;
        self.built_for = Some(*p);
        true
    }

    /// `x ← free ⊙ H⁻¹ (free ⊙ x)`; `kappa` is scratch.
    pub(crate) fn apply(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        kappa: &mut [Vector6<f64>; N],
    ) {
        let t = self.period;
        // Backward sweep: linear term p of the cost-to-go.
        let mut p = Vec12::zeros();
        for k in (0..N).rev() {
            let pv = Vector6::new(p[6], p[7], p[8], p[9], p[10], p[11]);
            let gk = free[k].component_mul(&x[k]);
            let kap = self.s_inv[k] * (gk - pv * t);
            kappa[k] = kap;
            // p ← Aᵀp + AᵀPB κ, Aᵀ = [[I, T Cᵀ], [T I, I]], Cᵀp_V = [0; ĉᵀ p_v].
            let pv_lin = Vector3::new(p[6], p[7], p[8]);
            let ct = self.c_hat.transpose() * pv_lin * t;
            let mut np = p;
            for i in 0..6 {
                np[6 + i] += p[i] * t;
            }
            np[3] += ct.x;
            np[4] += ct.y;
            np[5] += ct.z;
            p = np + self.apb[k] * kap;
        }
        // Forward sweep from the zero state.
        let mut s = Vec12::zeros();
        for k in 0..N {
            let u = self.gain[k] * s + kappa[k];
            x[k] = free[k].component_mul(&u);
            // s ← A s + B u.
            let eta = Vector3::new(s[3], s[4], s[5]);
            let ce = self.c_hat * eta * t;
            let mut ns = s;
            for i in 0..6 {
                ns[i] += s[6 + i] * t;
                ns[6 + i] += u[i] * t;
            }
            ns[6] += ce.x;
            ns[7] += ce.y;
            ns[8] += ce.z;
            s = ns;
        }
    }
}
