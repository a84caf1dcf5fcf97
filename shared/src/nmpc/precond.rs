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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::rot_x;
    use crate::nmpc::model::Rollout;
    use crate::nmpc::problem::State;

    const N: usize = 8;

    /// At the reference (zero state, hover input) the co-states vanish, so the Hessian of the
    /// condensed cost is exactly the linearised one: the preconditioner must invert it.
    #[test]
    fn inverts_the_hessian_at_the_reference() {
        let qp = Matrix6::from_diagonal(&Vector6::new(1.0, 2.0, 0.5, 1.5, 1.0, 3.0));
        let qv = Matrix6::from_diagonal(&Vector6::new(0.5, 1.0, 1.0, 2.0, 0.3, 1.0));
        let mut qu = Matrix6::identity() * 0.7;
        qu[(0, 4)] = 0.2;
        qu[(4, 0)] = 0.2;
        for g in [0.0, 9.8] {
            let p = Problem::new(0.1, g, &qp, &qv, &qu)
                .unwrap()
                .with_reference_attitude(&rot_x(0.3))
                .unwrap();
            let mut pre = LqPreconditioner::<N>::default();
            assert!(pre.ensure(&p));
            let x0 = State::default();
            let u0 = [p.input_reference(); N];
            let grad = |u: &[Vector6<f64>; N]| {
                let mut ro = Rollout::<N>::default();
                ro.run(&p, &x0, u).unwrap();
                let mut gr = [Vector6::zeros(); N];
                assert!(ro.adjoint_gradient(&p, u, &mut gr));
                gr
            };
            let free = [Vector6::repeat(1.0); N];
            let mut kappa = [Vector6::zeros(); N];
            for k in 0..N {
                for i in 0..6 {
                    // Hessian column by central differences of the exact gradient.
                    let h = 1e-5;
                    let mut up = u0;
                    let mut um = u0;
                    up[k][i] += h;
                    um[k][i] -= h;
                    let (gp, gm) = (grad(&up), grad(&um));
                    let mut col = [Vector6::zeros(); N];
                    for j in 0..N {
                        col[j] = (gp[j] - gm[j]) / (2.0 * h);
                    }
                    pre.apply(&free, &mut col, &mut kappa);
                    for (j, cj) in col.iter().enumerate() {
                        for (l, c) in cj.iter().enumerate() {
                            let e = if j == k && l == i { 1.0 } else { 0.0 };
                            assert!(
                                (c - e).abs() < 1e-6,
                                "G {g}: column ({k},{i}) at ({j},{l}): {c}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn singular_input_weight_is_reported() {
        let i = Matrix6::identity();
        let p = Problem::new(0.1, 9.8, &i, &i, &Matrix6::zeros()).unwrap();
        let mut pre = LqPreconditioner::<N>::default();
        // Q_u = 0 still gives S = T²P_VV > 0 here; a zero twist and pose weight as well does not.
        let z = Matrix6::zeros();
        let p0 = Problem::new(0.1, 9.8, &z, &z, &z).unwrap();
        assert!(pre.ensure(&p));
        assert!(!pre.ensure(&p0));
    }
}
