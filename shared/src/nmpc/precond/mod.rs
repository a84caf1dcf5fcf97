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

use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};

use super::block::{self, Block};
use super::model::{gravity_vjp, stage_costate, Rollout};
use super::problem::{Problem, ProblemKey};
use crate::lie::step::{cay_step_jacobians, cay_step_vjp, cay_step_vjp_hessian};
use crate::lie::{cay_so3_transpose_act, hat3};

type Mat12 = SMatrix<f64, 12, 12>;
type Mat12x6 = SMatrix<f64, 12, 6>;

/// The state Jacobian of one stage, `A = [[F_ψ, F_V], [G_ψ, I + G_V]]`: the Cayley step's
/// Jacobians and the gravity blocks `T·∂u_grav/∂η⊙`, `T·∂u_grav/∂ω⊙` (rows `v`).
#[derive(Debug, Clone, Copy, Default)]
struct StageJacobians {
    fp: Block,
    fv: Block,
    ge: [[f64; 3]; 3],
    gw: [[f64; 3]; 3],
}

/// The backward sweep of a build between two stages: co-state `λ_{k+1} = (lp, lv)`, cost-to-go
/// `P_{k+1}` in `(ψ, V)` blocks, and the weights as blocks.
#[derive(Debug, Clone, Copy)]
struct Sweep {
    lp: Vector6<f64>,
    lv: Vector6<f64>,
    p11: Block,
    p12: Block,
    p22: Block,
    qp: Block,
    qv: Block,
    r: Block,
}

/// Riccati gains of the linearised problem for horizon `N`: those of the problem linearised at
/// the reference ([`Self::ensure`]) and, when the storage `S` holds a [`TimeVarying`] part,
/// those of a model rebuilt along a trajectory (Newton or Gauss–Newton).
#[derive(Debug, Clone, Copy)]
pub struct LqPreconditioner<const N: usize, S: ModelStore<N> = TimeVarying<N>> {
    /// Transposed feedback gains `[K_ψᵀ, K_Vᵀ]` of `K_k = [K_ψ, K_V]` (6×12), so that the
    /// sweeps of [`Self::apply`] run over rows.
    gain_t: [[Block; 2]; N],
    /// `S_k⁻¹ = (Q_u + BᵀP_{k+1}B)⁻¹`.
    s_inv: [Block; N],
    /// `Y_k = BᵀP_{k+1}A_k = [Y_ψ, Y_V]` (6×12 as two 6×6 blocks).
    bpa: [[Block; 2]; N],
    period: f64,
    c_hat: Matrix3<f64>,
    /// The problem the gains were computed for (`None`: not built or not usable).
    built_for: ProblemKey,
    /// Whether the gains are those of [`Self::rebuild_at`] (else of the reference).
    time_varying: bool,
    /// The storage of the rebuilt models (none for [`ReferenceOnly`]).
    tv: S,
}

/// Where a preconditioner keeps what a model rebuilt along a trajectory needs beyond its gains,
/// and what a workspace holds of preconditioners: [`TimeVarying`] (the Newton and Gauss–Newton
/// rebuilds, and the second model of the spread builds) or [`ReferenceOnly`] (the gains of the
/// reference linearisation only, in about a sixth of the memory).
pub trait ModelStore<const N: usize>: Copy + core::fmt::Debug + Default {
    /// Whether models can be rebuilt along the iterate ([`super::Settings::relinearize`]).
    const RELINEARIZES: bool;
    /// The preconditioners a workspace holds with this storage.
    type Models: Copy + core::fmt::Debug + Default;
    /// The time-varying part, when this storage has one.
    fn get(&self) -> Option<&TimeVarying<N>>;
    /// The time-varying part, when this storage has one.
    fn get_mut(&mut self) -> Option<&mut TimeVarying<N>>;
    /// The preconditioner in use.
    fn active_mut(m: &mut Self::Models) -> &mut LqPreconditioner<N, Self>;
    /// The two models of the spread builds, when this storage has them.
    fn spread(m: &Self::Models) -> Option<&NewtonModels<N>>;
    /// The two models of the spread builds, when this storage has them.
    fn spread_mut(m: &mut Self::Models) -> Option<&mut NewtonModels<N>>;
}

/// No storage for rebuilt models: the preconditioner holds the reference gains only.
#[derive(Debug, Clone, Copy, Default)]
pub struct ReferenceOnly;

impl<const N: usize> ModelStore<N> for ReferenceOnly {
    const RELINEARIZES: bool = false;
    type Models = LqPreconditioner<N, ReferenceOnly>;
    #[inline(always)]
    fn get(&self) -> Option<&TimeVarying<N>> {
        None
    }
    #[inline(always)]
    fn get_mut(&mut self) -> Option<&mut TimeVarying<N>> {
        None
    }
    #[inline(always)]
    fn active_mut(m: &mut Self::Models) -> &mut LqPreconditioner<N, Self> {
        m
    }
    #[inline(always)]
    fn spread(_: &Self::Models) -> Option<&NewtonModels<N>> {
        None
    }
    #[inline(always)]
    fn spread_mut(_: &mut Self::Models) -> Option<&mut NewtonModels<N>> {
        None
    }
}

impl<const N: usize> ModelStore<N> for TimeVarying<N> {
    const RELINEARIZES: bool = true;
    type Models = NewtonModels<N>;
    #[inline(always)]
    fn get(&self) -> Option<&TimeVarying<N>> {
        Some(self)
    }
    #[inline(always)]
    fn get_mut(&mut self) -> Option<&mut TimeVarying<N>> {
        Some(self)
    }
    #[inline(always)]
    fn active_mut(m: &mut Self::Models) -> &mut LqPreconditioner<N, Self> {
        &mut m.lq[m.active]
    }
    #[inline(always)]
    fn spread(m: &Self::Models) -> Option<&NewtonModels<N>> {
        Some(m)
    }
    #[inline(always)]
    fn spread_mut(m: &mut Self::Models) -> Option<&mut NewtonModels<N>> {
        Some(m)
    }
}

/// The preconditioners of a Newton workspace: `lq[active]` is in use, of the problem linearised
/// at the reference (rebuilt when the problem changes) or of a Newton model; the other one
/// receives the background build of [`super::Settings::relinearize_spread`].
#[derive(Debug, Clone, Copy, Default)]
pub struct NewtonModels<const N: usize> {
    pub(crate) lq: [LqPreconditioner<N>; 2],
    pub(crate) active: usize,
    pub(crate) background: BackgroundBuild<N>,
    /// Background builds dropped (see `Workspace::background_failures`).
    pub(crate) background_failures: u32,
}

/// What a model rebuilt along a trajectory keeps beside its gains: the stage Jacobians and
/// Hessians, the mask it was built for, and the Schur-complement columns of the active-set
/// updates.
#[derive(Debug, Clone, Copy)]
pub struct TimeVarying<const N: usize> {
    /// Stage Jacobians of the linearisation along the last [`LqPreconditioner::rebuild_at`].
    stage: [StageJacobians; N],
    /// The stage Hessians `(ψψ, ψV, VV)` of that build (zero for Gauss–Newton; stage 0 unused),
    /// for [`LqPreconditioner::realign`].
    hess: [[Block; 3]; N],
    /// Whether `hess` belongs to the gains (a [`BackgroundBuild`] keeps it,
    /// [`LqPreconditioner::rebuild_at`] does not).
    hess_kept: bool,
    /// Per stage and input: `1/S_k,ii > 0` for the inputs removed from the Riccati steps of the
    /// last rebuild (active at its mask), zero for the others (so also the build's free mask).
    /// An input that is free when the gains are applied but was removed when they were built
    /// gets this diagonal scaling, decoupled from the rest, so that its direction is not zero.
    released: [Vector6<f64>; N],
    /// Columns `H_F⁻¹e_j` (`H_F`: the model reduced to the build's free set `F`) computed for
    /// inputs `j = (stage, axis)` that turned active after the build, kept until the next
    /// build: `cols[s]` belongs to `col_idx[s]`, `s < col_n`.
    col_idx: [(usize, usize); SCHUR_MAX],
    col_n: usize,
    cols: [[Vector6<f64>; N]; SCHUR_MAX],
    /// The columns of the inputs removed from the current free set
    /// ([`LqPreconditioner::prepare`]) and the Cholesky factor (lower) of `M`, the inverse
    /// model restricted to them.
    schur_slots: [usize; SCHUR_MAX],
    schur_len: usize,
    schur_chol: [[f64; SCHUR_MAX]; SCHUR_MAX],
    /// Whether the rebuilt stage Jacobians have gravity blocks (`G ≠ 0`).
    gravity: bool,
    /// Periods the horizon has moved on since the stage linearisations were aligned with it
    /// ([`LqPreconditioner::advance_offset`], [`LqPreconditioner::realign`]).
    offset: usize,
}

impl<const N: usize> Default for TimeVarying<N> {
    fn default() -> Self {
        TimeVarying {
            stage: [StageJacobians::default(); N],
            hess: [[block::ZERO; 3]; N],
            hess_kept: false,
            released: [Vector6::zeros(); N],
            col_idx: [(0, 0); SCHUR_MAX],
            col_n: 0,
            cols: [[Vector6::zeros(); N]; SCHUR_MAX],
            schur_slots: [0; SCHUR_MAX],
            schur_len: 0,
            schur_chol: [[0.0; SCHUR_MAX]; SCHUR_MAX],
            gravity: false,
            offset: 0,
        }
    }
}

/// Most inputs that may turn active after a rebuild and still be removed exactly (by a
/// Schur-complement correction); beyond that they are only masked out.
pub(crate) const SCHUR_MAX: usize = 8;

impl<const N: usize> LqPreconditioner<N, ReferenceOnly> {
    /// No gains yet, built at compile time (as [`Default`]).
    pub(crate) const EMPTY: Self = LqPreconditioner {
        gain_t: [[block::ZERO; 2]; N],
        s_inv: [block::ZERO; N],
        bpa: [[block::ZERO; 2]; N],
        period: 0.0,
        c_hat: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        built_for: ProblemKey::NONE,
        time_varying: false,
        tv: ReferenceOnly,
    };
}

impl<const N: usize, S: ModelStore<N>> Default for LqPreconditioner<N, S> {
    fn default() -> Self {
        LqPreconditioner {
            gain_t: [[block::ZERO; 2]; N],
            s_inv: [block::ZERO; N],
            bpa: [[block::ZERO; 2]; N],
            period: 0.0,
            c_hat: Matrix3::zeros(),
            built_for: ProblemKey::NONE,
            time_varying: false,
            tv: S::default(),
        }
    }
}

impl<const N: usize, S: ModelStore<N>> LqPreconditioner<N, S> {
    /// Compute the gains for `p` unless they already are; `false` when the Riccati recursion
    /// is not usable (a singular `S_k`, e.g. a zero input weight on some axis).
    pub(crate) fn ensure(&mut self, p: &Problem) -> bool {
        let key = p.model_key();
        let p = &key;
        if self.built_for.is(p) && !self.time_varying {
            return true;
        }
        self.time_varying = false;
        if let Some(tv) = self.tv.get_mut() {
            tv.schur_len = 0;
        }
        self.built_for = ProblemKey::NONE;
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
            let (g1, g2) = (gain.fixed_view::<6, 6>(0, 0), gain.fixed_view::<6, 6>(0, 6));
            let (y1, y2) = (apb.fixed_view::<6, 6>(0, 0), apb.fixed_view::<6, 6>(6, 0));
            self.gain_t[k] = [
                block::from_matrix(&g1.transpose()),
                block::from_matrix(&g2.transpose()),
            ];
            self.s_inv[k] = block::from_matrix(&s_inv);
            self.bpa[k] = [
                block::from_matrix(&y1.transpose()),
                block::from_matrix(&y2.transpose()),
            ];
            let [g1, g2] = &self.gain_t[k];
            if !block::sum_is_finite(&[g1, g2, &self.s_inv[k]]) {
                return false;
            }
        }
        self.period = t;
        self.c_hat = c_hat;
        self.built_for = ProblemKey::new(*p);
        true
    }

    /// Rebuild the gains for the problem linearised along the rollout `ro` (the current
    /// iterate), with the inputs masked out by `free` (0: at an active bound) removed from the
    /// stage Riccati steps, so that [`Self::apply`] is the inverse of the Hessian reduced to the
    /// free inputs. With `newton` the stage Hessians include the second-order terms
    /// `λ_{k+1}ᵀ∇²f_k` of the dynamics (the exact Hessian of the condensed cost), else the
    /// Gauss–Newton model. `false` when a stage `S_k` is not positive definite or a value is
    /// not finite; the gains must then be rebuilt ([`Self::ensure`]) before use.
    pub(crate) fn rebuild_at(
        &mut self,
        p: &Problem,
        ro: &Rollout<N>,
        free: &[Vector6<f64>; N],
        newton: bool,
    ) -> bool {
        if self.tv.get().is_none() {
            return false;
        }
        let mut sweep = self.begin_build(p, ro);
        for k in (0..N).rev() {
            if !self.build_stage(p, ro, free, newton, false, k, &mut sweep) {
                return false;
            }
        }
        self.end_build(p);
        true
    }

    /// Start a build along `ro` ([`Self::rebuild_at`] stage by stage): the gains become unusable
    /// until [`Self::end_build`]; returns the sweep's state at the end of the horizon.
    fn begin_build(&mut self, p: &Problem, ro: &Rollout<N>) -> Sweep {
        if let Some(tv) = self.tv.get_mut() {
            tv.hess_kept = false;
        }
        let mut sweep = self.begin_riccati(p);
        sweep.lp = p.q_pose.apply(&ro.psi_end);
        sweep.lv = p.q_twist.apply(&ro.twist_end);
        sweep
    }

    /// Start a Riccati recursion of `p`: the gains become unusable until [`Self::end_build`];
    /// returns `P_N` (the co-state is left zero).
    fn begin_riccati(&mut self, p: &Problem) -> Sweep {
        self.built_for = ProblemKey::NONE;
        self.time_varying = false;
        if let Some(tv) = self.tv.get_mut() {
            tv.schur_len = 0;
            tv.col_n = 0;
        }
        let qp = block::from_matrix(&p.q_pose.matrix());
        let qv = block::from_matrix(&p.q_twist.matrix());
        Sweep {
            lp: Vector6::zeros(),
            lv: Vector6::zeros(),
            p11: qp,
            p12: block::ZERO,
            p22: qv,
            qp,
            qv,
            r: block::from_matrix(&p.q_input.matrix()),
        }
    }

    /// Mark a build whose stages `N−1..0` all succeeded as the model of `p`.
    fn end_build(&mut self, p: &Problem) {
        let Some(tv) = self.tv.get_mut() else {
            return;
        };
        tv.offset = 0;
        tv.gravity = p.has_gravity_term();
        self.period = p.period;
        self.time_varying = true;
        self.built_for = ProblemKey::new(p.model_key());
    }

    /// Stage `k` of a build (called for `k = N−1` down to `0`): its Jacobians, Riccati gains
    /// and, for `k > 0`, the step of `sweep` to `P_k` and `λ_k`; with `keep_hess` the stage
    /// Hessian is kept for [`Self::realign`]. `false` as [`Self::rebuild_at`].
    #[inline(always)]
    // The stages' data and the sweep, as the build's steps need them.
    #[allow(clippy::too_many_arguments)]
    fn build_stage(
        &mut self,
        p: &Problem,
        ro: &Rollout<N>,
        free: &[Vector6<f64>; N],
        newton: bool,
        keep_hess: bool,
        k: usize,
        sweep: &mut Sweep,
    ) -> bool {
        let t = p.period;
        let gravity = p.has_gravity_term();
        let Ok((_, fp, fv)) = cay_step_jacobians(&ro.psi[k], &ro.twist[k], t) else {
            return false;
        };
        // ∂(R(η⊙_k)ᵀc)/∂η⊙, for the gravity term's Hessian.
        let mut dr_k = Matrix3::zeros();
        let mut st = StageJacobians {
            fp: block::from_matrix(&fp),
            fv: block::from_matrix(&fv),
            ..StageJacobians::default()
        };
        if gravity {
            let map = &ro.maps[k];
            let eta = Vector3::new(ro.psi[k][3], ro.psi[k][4], ro.psi[k][5]);
            let (r, dr) = cay_so3_transpose_act(&eta, &p.gravity_ref);
            st.ge = mat3(&(map.linear_matrix() * dr * t));
            dr_k = dr;
            st.gw = mat3(&(map.linear_accel_dir_matrix(&r) * map.angular_inv_matrix() * t));
        }
        let Some(tv) = self.tv.get_mut() else {
            return false;
        };
        tv.stage[k] = st;
        let Some([mut n11, mut n12, mut n22]) = self.riccati_stage(k, &free[k], sweep, t) else {
            return false;
        };
        if k == 0 {
            return true;
        }
        // The co-state step, and with `newton` the stage Hessian, from one set-up of the
        // Cayley step.
        let (psi, tw) = (&ro.psi[k], &ro.twist[k]);
        let (lp, lv) = (&sweep.lp, &sweep.lv);
        let grav = gravity.then(|| gravity_vjp(p, psi, &ro.maps[k], &ro.grav_body[k], lv));
        let (gp, gv) = if newton {
            let Ok(((_, sp, sv), hess)) = cay_step_vjp_hessian(psi, tw, t, lp) else {
                return false;
            };
            let gh = grav.as_ref().map(|g| (g, &dr_k));
            let Some(h) = lagrangian_hessian(p, ro, k, &hess, lv, gh) else {
                return false;
            };
            n11 = block::add(&n11, &h.0);
            n12 = block::add(&n12, &h.1);
            n22 = block::add(&n22, &h.2);
            if keep_hess {
                if let Some(tv) = self.tv.get_mut() {
                    tv.hess[k] = [h.0, h.1, h.2];
                }
            }
            stage_costate(&sp, &sv, lv, grav.as_ref())
        } else {
            let Ok((_, sp, sv)) = cay_step_vjp(psi, tw, t, lp) else {
                return false;
            };
            if keep_hess {
                if let Some(tv) = self.tv.get_mut() {
                    tv.hess[k] = [block::ZERO; 3];
                }
            }
            stage_costate(&sp, &sv, lv, grav.as_ref())
        };
        block::mirror_upper(&mut n11);
        block::mirror_upper(&mut n22);
        sweep.p11 = n11;
        sweep.p12 = n12;
        sweep.p22 = n22;
        sweep.lp = gp + p.q_pose.apply(psi);
        sweep.lv = gv + p.q_twist.apply(tw);
        true
    }

    /// The Riccati step of stage `k` from `P_{k+1}` in `sweep`, with the stage's Jacobians in
    /// `self.stage[k]` and the inputs that `free_k` marks 0 removed: stores the gains and returns
    /// `Q + AᵀPA + YᵀK` (`P_k` without the stage Hessian; its diagonal blocks on and above the
    /// diagonal only). `None` when `S_k` is not positive definite or a value is not finite.
    #[inline(always)]
    fn riccati_stage(
        &mut self,
        k: usize,
        free_k: &Vector6<f64>,
        sweep: &Sweep,
        t: f64,
    ) -> Option<[Block; 3]> {
        let tv = self.tv.get_mut()?;
        let st = &tv.stage[k];
        let (fp, fv, ge, gw) = (&st.fp, &st.fv, &st.ge, &st.gw);
        let Sweep {
            p11,
            p12,
            p22,
            qp,
            qv,
            r,
            ..
        } = sweep;
        let t2 = t * t;
        let p21 = block::transpose(p12);
        // M = P A, A = [[F_ψ, F_V], [G_ψ, I + G_V]] (G_ψ, G_V: the gravity blocks).
        let mut m11 = block::ZERO;
        block::mul_add_f(&mut m11, p11, fp);
        block::mul_g_add(&mut m11, p12, ge);
        let mut m12 = *p12;
        block::mul_add_f(&mut m12, p11, fv);
        block::mul_g_add(&mut m12, p12, gw);
        let mut m21 = block::ZERO;
        block::mul_add_f(&mut m21, &p21, fp);
        block::mul_g_add(&mut m21, p22, ge);
        let mut m22 = *p22;
        block::mul_add_f(&mut m22, &p21, fv);
        block::mul_g_add(&mut m22, p22, gw);
        // S = Q_u + BᵀPB with B = [0; T I], reduced to the free inputs.
        let s_full = block::symmetric(&block::add(r, &block::scale(p22, t2)));
        let free_k: [f64; 6] = (*free_k).into();
        let s_inv = block::reduced_spd_inverse(&s_full, &free_k)?;
        for i in 0..6 {
            tv.released[k][i] = if free_k[i] == 0.0 {
                // Positive for every removed input: also the record of the build's mask.
                let sii = s_full[i][i];
                if !(sii > 0.0 && sii.is_finite()) {
                    return None;
                }
                1.0 / sii
            } else {
                0.0
            };
        }
        // Y = BᵀPA = T [M21, M22]; gains K = −S⁻¹Y, formed transposed: Kᵀ = −YᵀS⁻¹
        // (S⁻¹ is symmetric).
        let y1 = block::scale(&m21, t);
        let y2 = block::scale(&m22, t);
        let minus_s_inv = block::scale(&s_inv, -1.0);
        let mut g1 = block::ZERO;
        block::tr_mul_add(&mut g1, &y1, &minus_s_inv);
        let mut g2 = block::ZERO;
        block::tr_mul_add(&mut g2, &y2, &minus_s_inv);
        // A non-finite Jacobian, co-state or cost-to-go reaches the gains.
        if !block::sum_is_finite(&[&g1, &g2, &s_inv]) {
            return None;
        }
        self.gain_t[k] = [g1, g2];
        self.s_inv[k] = s_inv;
        self.bpa[k] = [y1, y2];
        if k == 0 {
            return Some([block::ZERO; 3]);
        }
        // P_k = Q + H_k + AᵀPA + YᵀK (YᵀK = KᵀY); the diagonal blocks are symmetric: their
        // products are formed on and above the diagonal, the rest mirrored.
        let mut n11 = *qp;
        block::f_tr_mul_add_upper(&mut n11, fp, &m11);
        block::g_tr_mul_add_upper(&mut n11, ge, &m21);
        block::mul_add_upper(&mut n11, &g1, &y1);
        let mut n12 = block::ZERO;
        block::f_tr_mul_add(&mut n12, fp, &m12);
        block::g_tr_mul_add(&mut n12, ge, &m22);
        block::mul_add(&mut n12, &g1, &y2);
        let mut n22 = block::add(qv, &m22);
        block::f_tr_mul_add_upper(&mut n22, fv, &m12);
        block::g_tr_mul_add_upper(&mut n22, gw, &m22);
        block::mul_add_upper(&mut n22, &g2, &y2);
        Some([n11, n12, n22])
    }

    /// The horizon moved on by one period (the warm start was shifted by a stage): counted
    /// until [`Self::realign`] moves the model's stages along.
    pub(crate) fn advance_offset(&mut self) {
        if let Some(tv) = self.tv.get_mut().filter(|_| self.time_varying) {
            tv.offset = (tv.offset + 1).min(N);
        }
    }

    /// Move the stage linearisations of the model in use on by the periods counted since it was
    /// built or last realigned (the last stage's stands in for those beyond the model), and
    /// recompute the gains over them with the inputs that `free` marks 0 removed: the Riccati
    /// recursion only, without relinearising. Gains that are not a [`BackgroundBuild`]'s (no
    /// stage Hessians kept) are left as they are. Returns whether the gains are usable: `false`
    /// when the recursion failed, or there is no relinearised model.
    pub(crate) fn realign(&mut self, free: &[Vector6<f64>; N]) -> bool {
        let Some(p) = self.built_for.get().filter(|_| self.time_varying) else {
            return false;
        };
        let Some(tv) = self.tv.get_mut() else {
            return false;
        };
        if !tv.hess_kept {
            return true;
        }
        let o = core::mem::take(&mut tv.offset);
        if o > 0 && N > 0 {
            for k in 0..N {
                let b = (k + o).min(N - 1);
                tv.stage[k] = tv.stage[b];
                tv.hess[k] = tv.hess[b];
            }
        }
        let mut sweep = self.begin_riccati(&p);
        for k in (0..N).rev() {
            let Some([mut n11, n12, mut n22]) = self.riccati_stage(k, &free[k], &sweep, p.period)
            else {
                return false;
            };
            if k == 0 {
                break;
            }
            let Some(tv) = self.tv.get() else {
                return false;
            };
            let h = &tv.hess[k];
            n11 = block::add(&n11, &h[0]);
            n22 = block::add(&n22, &h[2]);
            block::mirror_upper(&mut n11);
            block::mirror_upper(&mut n22);
            sweep.p11 = n11;
            sweep.p12 = block::add(&n12, &h[1]);
            sweep.p22 = n22;
        }
        self.end_build(&p);
        true
    }

    /// Whether the gains are a Newton (or Gauss–Newton) model of `p`, built along some
    /// trajectory ([`Self::rebuild_at`] or a [`BackgroundBuild`]).
    pub(crate) fn is_model_of(&self, p: &Problem) -> bool {
        self.time_varying && self.built_for.is(&p.model_key())
    }

    /// Whether `free` (0: at a bound) differs from the free mask the model in use was built
    /// or realigned for.
    pub(crate) fn mask_differs(&self, free: &[Vector6<f64>; N]) -> bool {
        self.time_varying
            && self.tv.get().is_some_and(|tv| {
                tv.released
                    .iter()
                    .zip(free.iter())
                    .any(|(r, f)| (0..6).any(|i| (r[i] != 0.0) != (f[i] == 0.0)))
            })
    }

    /// Whether the gains are a rebuild that removed an input which `free` marks free (it then
    /// gets only a diagonal scaling in [`Self::apply`]).
    pub(crate) fn excludes_free(&self, free: &[Vector6<f64>; N]) -> bool {
        self.time_varying
            && self.tv.get().is_some_and(|tv| {
                tv.released
                    .iter()
                    .zip(free.iter())
                    .any(|(r, f)| (0..6).any(|i| r[i] != 0.0 && f[i] != 0.0))
            })
    }
}

mod apply;
mod background;
mod hessian;
mod schedule;
#[cfg(test)]
mod tests;

pub use background::BackgroundBuild;
pub(crate) use background::BuildProgress;
use hessian::{lagrangian_hessian, mat3};
pub(crate) use schedule::{Linearization, ModelSchedule};
