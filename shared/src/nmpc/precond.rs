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
use super::model::{gravity_vjp, gravity_vjp_omega, stage_costate, Rollout};
use super::problem::{Problem, ProblemKey};
use crate::lie::step::{cay_step_jacobians, cay_step_vjp, cay_step_vjp_hessian, StepHessian};
use crate::lie::twist::TwistMap;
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

/// A Newton model built over several solves ([`super::Settings::relinearize_spread`]): the
/// trajectory of the solve that started it, and the backward sweep between stages. The gains
/// are written into a preconditioner that is not in use until the build completes.
#[derive(Debug, Clone, Copy)]
pub struct BackgroundBuild<const N: usize> {
    ro: Rollout<N>,
    free: [Vector6<f64>; N],
    problem: Option<Problem>,
    sweep: Sweep,
    /// Stages still to build (`next − 1` is the next one); 0: idle.
    next: usize,
    /// Newton model (else Gauss–Newton, after the Newton build failed on this trajectory).
    newton: bool,
}

impl<const N: usize> Default for BackgroundBuild<N> {
    fn default() -> Self {
        BackgroundBuild {
            ro: Rollout::default(),
            free: [Vector6::zeros(); N],
            problem: None,
            sweep: Sweep {
                lp: Vector6::zeros(),
                lv: Vector6::zeros(),
                p11: block::ZERO,
                p12: block::ZERO,
                p22: block::ZERO,
                qp: block::ZERO,
                qv: block::ZERO,
                r: block::ZERO,
            },
            next: 0,
            newton: true,
        }
    }
}

/// What one [`BackgroundBuild::advance`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BuildProgress {
    /// Stages remain.
    Building,
    /// The target holds a complete model of the problem.
    Done,
    /// Neither the Newton nor the Gauss–Newton model is usable along the trajectory: the build
    /// is dropped and the next call starts from a new one.
    Failed,
}

impl<const N: usize> BackgroundBuild<N> {
    /// Forget the build in progress.
    pub(crate) fn cancel(&mut self) {
        self.next = 0;
    }

    /// Whether a new build must start before [`Self::advance`]: none is in progress, or it is
    /// of another problem.
    pub(crate) fn needs_start(&self, p: &Problem) -> bool {
        self.next == 0 || self.problem.as_ref() != Some(p)
    }

    /// The trajectory and free mask (0: at a bound, removed from the model) of the next build,
    /// to be filled before [`Self::start`].
    pub(crate) fn snapshot_mut(&mut self) -> (&mut Rollout<N>, &mut [Vector6<f64>; N]) {
        (&mut self.ro, &mut self.free)
    }

    /// Start a build of the model of `p` along the snapshot, into `target` (which is unusable
    /// until the build is done).
    pub(crate) fn start(&mut self, target: &mut LqPreconditioner<N>, p: &Problem) {
        self.problem = Some(*p);
        self.newton = true;
        self.sweep = target.begin_build(p, &self.ro);
        self.next = N;
    }

    /// Build up to `stages` more stages of the started build into `target`.
    pub(crate) fn advance(
        &mut self,
        target: &mut LqPreconditioner<N>,
        p: &Problem,
        stages: usize,
    ) -> BuildProgress {
        if self.needs_start(p) {
            return BuildProgress::Failed;
        }
        for _ in 0..stages.max(1) {
            let Some(k) = self.next.checked_sub(1) else {
                break;
            };
            if target.build_stage(
                p,
                &self.ro,
                &self.free,
                self.newton,
                true,
                k,
                &mut self.sweep,
            ) {
                self.next = k;
            } else if self.newton {
                // The Gauss–Newton model of the same trajectory, from the end of the horizon.
                self.newton = false;
                self.sweep = target.begin_build(p, &self.ro);
                self.next = N;
            } else {
                self.next = 0;
                return BuildProgress::Failed;
            }
        }
        if self.next > 0 {
            return BuildProgress::Building;
        }
        target.end_build(p);
        target.tv.hess_kept = true;
        BuildProgress::Done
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

    /// Prepare [`Self::apply`] for the free mask `free` after a [`Self::rebuild_at`]: inputs
    /// free at the build and active now are removed from the model exactly, by the
    /// Schur-complement update of active-set methods, `H_F'⁻¹ = [H_F⁻¹ − C M⁻¹ Cᵀ]_F'` with
    /// `C = H_F⁻¹E` (one application per such input) and `M = EᵀH_F⁻¹E`. More than
    /// [`SCHUR_MAX`] of them (or a numerically indefinite `M`): they are only masked out.
    /// `kappa` is scratch.
    // Triangular index ranges read as the factorisation they implement.
    #[allow(clippy::needless_range_loop)]
    pub(crate) fn prepare(&mut self, free: &[Vector6<f64>; N], kappa: &mut [Vector6<f64>; N]) {
        if !self.time_varying {
            return;
        }
        let Some(tv) = self.tv.get_mut() else {
            return;
        };
        // The inputs to remove, in stage order.
        let mut idx = [(0usize, 0usize); SCHUR_MAX];
        let mut len = 0;
        for (k, (removed, now)) in tv.released.iter().zip(free.iter()).enumerate() {
            for i in 0..6 {
                if removed[i] == 0.0 && now[i] == 0.0 {
                    if len == SCHUR_MAX {
                        tv.schur_len = 0;
                        return;
                    }
                    idx[len] = (k, i);
                    len += 1;
                }
            }
        }
        let current = tv.schur_slots[..tv.schur_len]
            .iter()
            .map(|&s| tv.col_idx[s]);
        if current.eq(idx[..len].iter().copied()) {
            return;
        }
        tv.schur_len = 0;
        // A column per input, computed once per build; a cached column no longer needed makes
        // room when the cache is full.
        let mut slots = [0usize; SCHUR_MAX];
        for (a, j) in idx[..len].iter().enumerate() {
            let Some(tv) = self.tv.get() else {
                return;
            };
            let slot = match tv.col_idx[..tv.col_n].iter().position(|c| c == j) {
                Some(s) => s,
                None => {
                    let s = if tv.col_n < SCHUR_MAX {
                        tv.col_n
                    } else {
                        let Some(s) =
                            (0..SCHUR_MAX).find(|s| !idx[..len].contains(&tv.col_idx[*s]))
                        else {
                            return;
                        };
                        s
                    };
                    let mut col = [Vector6::zeros(); N];
                    col[j.0][j.1] = 1.0;
                    let built = tv
                        .released
                        .map(|r| r.map(|v| if v == 0.0 { 1.0 } else { 0.0 }));
                    self.apply_model(&built, &mut col, kappa, &mut [0.0; SCHUR_MAX]);
                    let Some(tv) = self.tv.get_mut() else {
                        return;
                    };
                    if s == tv.col_n {
                        tv.col_n += 1;
                    }
                    tv.cols[s] = col;
                    tv.col_idx[s] = *j;
                    s
                }
            };
            slots[a] = slot;
        }
        let Some(tv) = self.tv.get_mut() else {
            return;
        };
        // M and its Cholesky factor.
        let mut l = [[0.0f64; SCHUR_MAX]; SCHUR_MAX];
        for a in 0..len {
            for b in 0..=a {
                let (kb, ib) = idx[b];
                let mut v = tv.cols[slots[a]][kb][ib];
                for c in 0..b {
                    v -= l[a][c] * l[b][c];
                }
                if a == b {
                    if v.is_nan() || v <= 0.0 {
                        return;
                    }
                    l[a][a] = libm::sqrt(v);
                } else {
                    l[a][b] = v / l[b][b];
                }
            }
        }
        tv.schur_slots = slots;
        tv.schur_chol = l;
        tv.schur_len = len;
    }

    /// `x ← free ⊙ H⁻¹ (free ⊙ x)`; `kappa` is scratch. After a [`Self::rebuild_at`], `H` is
    /// the model reduced to `free` as far as [`Self::prepare`] was called for it.
    // Triangular index ranges read as the substitutions they implement.
    #[allow(clippy::needless_range_loop)]
    pub(crate) fn apply(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        kappa: &mut [Vector6<f64>; N],
    ) {
        if let Some(tv) = self.tv.get().filter(|_| self.time_varying) {
            let len = tv.schur_len;
            let mut w = [0.0f64; SCHUR_MAX];
            self.apply_model(free, x, kappa, &mut w);
            if len == 0 {
                return;
            }
            // v = M⁻¹w (w: the model's output at the removed inputs), x −= C v on `free`.
            let l = &tv.schur_chol;
            let mut v = [0.0f64; SCHUR_MAX];
            for a in 0..len {
                let mut s = w[a];
                for c in 0..a {
                    s -= l[a][c] * v[c];
                }
                v[a] = s / l[a][a];
            }
            for a in (0..len).rev() {
                let mut s = v[a];
                for c in a + 1..len {
                    s -= l[c][a] * v[c];
                }
                v[a] = s / l[a][a];
            }
            for (va, &slot) in v[..len].iter().zip(tv.schur_slots.iter()) {
                let col = &tv.cols[slot];
                for k in 0..N {
                    x[k] -= free[k].component_mul(&col[k]) * *va;
                }
            }
            return;
        }
        self.apply_reference(free, x, kappa);
    }

    /// The time-varying model of [`Self::rebuild_at`]: `x ← free ⊙ H_F⁻¹ (free ⊙ x)` plus the
    /// diagonal scaling of released inputs; `w` receives the unmasked output at the inputs of
    /// the Schur correction.
    // Index loops read as the block formulas they implement.
    #[allow(clippy::needless_range_loop)]
    fn apply_model(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        kappa: &mut [Vector6<f64>; N],
        w: &mut [f64; SCHUR_MAX],
    ) {
        let Some(tv) = self.tv.get() else {
            return;
        };
        let t = self.period;
        // Backward sweep: p ← Aᵀp + Yᵀκ.
        let (mut pp, mut pv) = ([0.0f64; 6], [0.0f64; 6]);
        for k in (0..N).rev() {
            let st = &tv.stage[k];
            let mut r = [0.0f64; 6];
            for i in 0..6 {
                r[i] = free[k][i] * x[k][i] - pv[i] * t;
            }
            // S⁻¹ is symmetric: S⁻¹r = (S⁻¹)ᵀr, summed over rows.
            let mut kap = [0.0f64; 6];
            block::tr_mat_vec_add(&mut kap, &self.s_inv[k], &r);
            // Inputs removed at the build and free now: their own diagonal scaling.
            for i in 0..6 {
                kappa[k][i] = kap[i] + tv.released[k][i] * free[k][i] * x[k][i];
            }
            let [y1, y2] = &self.bpa[k];
            let mut npp = [0.0f64; 6];
            block::tr_mat_vec_add(&mut npp, &st.fp, &pp);
            block::tr_mat_vec_add(&mut npp, y1, &kap);
            let mut npv = pv;
            block::tr_mat_vec_add(&mut npv, &st.fv, &pp);
            block::tr_mat_vec_add(&mut npv, y2, &kap);
            if tv.gravity {
                for l in 0..3 {
                    for i in 0..3 {
                        npp[3 + i] += st.ge[l][i] * pv[l];
                        npv[3 + i] += st.gw[l][i] * pv[l];
                    }
                }
            }
            (pp, pv) = (npp, npv);
        }
        // Forward sweep from the zero state: s ← A s + B u.
        let (mut sp, mut sv) = ([0.0f64; 6], [0.0f64; 6]);
        for k in 0..N {
            let st = &tv.stage[k];
            let [g1, g2] = &self.gain_t[k];
            let mut u: [f64; 6] = kappa[k].into();
            block::tr_mat_vec_add(&mut u, g1, &sp);
            block::tr_mat_vec_add(&mut u, g2, &sv);
            for (wa, &slot) in w.iter_mut().zip(tv.schur_slots[..tv.schur_len].iter()) {
                let (ka, ia) = tv.col_idx[slot];
                if ka == k {
                    *wa = u[ia];
                }
            }
            for i in 0..6 {
                x[k][i] = free[k][i] * u[i];
                if tv.released[k][i] != 0.0 {
                    // Not part of the Riccati model: no effect on the states.
                    u[i] = 0.0;
                }
            }
            let fs = block::mat_vec(&st.fp, &sp);
            let fw = block::mat_vec(&st.fv, &sv);
            if tv.gravity {
                // The gravity rows act on v (rows 0..3 of V) through η and ω of this stage.
                let (eta, om) = ([sp[3], sp[4], sp[5]], [sv[3], sv[4], sv[5]]);
                for i in 0..3 {
                    let (ge, gw) = (&st.ge[i], &st.gw[i]);
                    sv[i] += ge[0] * eta[0]
                        + ge[1] * eta[1]
                        + ge[2] * eta[2]
                        + gw[0] * om[0]
                        + gw[1] * om[1]
                        + gw[2] * om[2];
                }
            }
            for i in 0..6 {
                sp[i] = fs[i] + fw[i];
                sv[i] += u[i] * t;
            }
        }
    }

    /// The reference model of [`Self::ensure`]: `x ← free ⊙ H⁻¹ (free ⊙ x)`.
    fn apply_reference(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        kappa: &mut [Vector6<f64>; N],
    ) {
        let t = self.period;
        let c = &self.c_hat;
        // Backward sweep: linear term p = [p_ψ; p_V] of the cost-to-go.
        let (mut pp, mut pv) = ([0.0f64; 6], [0.0f64; 6]);
        for k in (0..N).rev() {
            let (fk, xk): ([f64; 6], [f64; 6]) = (free[k].into(), x[k].into());
            let mut r = [0.0f64; 6];
            for i in 0..6 {
                r[i] = fk[i] * xk[i] - pv[i] * t;
            }
            let mut kap = [0.0f64; 6];
            block::tr_mat_vec_add(&mut kap, &self.s_inv[k], &r);
            kappa[k] = Vector6::from(kap);
            // p ← Aᵀp + Yᵀκ with Aᵀ = [[I, T Cᵀ], [T I, I]], Cᵀp_V = [0; ĉᵀ p_v].
            let mut npp = pp;
            let mut npv = pv;
            block::tr_mat_vec_add(&mut npp, &self.bpa[k][0], &kap);
            block::tr_mat_vec_add(&mut npv, &self.bpa[k][1], &kap);
            for i in 0..6 {
                npv[i] += pp[i] * t;
            }
            for j in 0..3 {
                // (ĉᵀ p_v)_j = Σ_i ĉ_ij p_v,i
                let mut acc = 0.0;
                for i in 0..3 {
                    acc += c[(i, j)] * pv[i];
                }
                npp[3 + j] += acc * t;
            }
            (pp, pv) = (npp, npv);
        }
        // Forward sweep from the zero state.
        let (mut sp, mut sv) = ([0.0f64; 6], [0.0f64; 6]);
        for k in 0..N {
            let mut u: [f64; 6] = kappa[k].into();
            block::tr_mat_vec_add(&mut u, &self.gain_t[k][0], &sp);
            block::tr_mat_vec_add(&mut u, &self.gain_t[k][1], &sv);
            x[k] = free[k].component_mul(&Vector6::from(u));
            // s ← A s + B u.
            let mut ce = [0.0f64; 3];
            for (i, cei) in ce.iter_mut().enumerate() {
                for j in 0..3 {
                    *cei += c[(i, j)] * sp[3 + j];
                }
            }
            for i in 0..6 {
                sp[i] += sv[i] * t;
                sv[i] += u[i] * t;
            }
            for i in 0..3 {
                sv[i] += ce[i] * t;
            }
        }
    }
}

/// The gravity term's vector-Jacobian product `(g_η, g_ω)` of [`gravity_vjp`].
type GravityProducts = (Vector3<f64>, Vector3<f64>);

/// `∂/∂x_k [(∂x_{k+1}/∂x_k)ᵀλ_{k+1}]`: the second-order term of the dynamics at stage `k`
/// with co-state `λ_{k+1} = (lp, lv)`, a symmetric 12×12 matrix over `x = (ξ, η, v, ω)` as its
/// `(ψψ, ψV, VV)` blocks.
///
/// The Cayley step's part is exact (`step`, from [`cay_step_vjp_hessian`] with `lp`). The
/// gravity term `T·A(ω⊙)·r(η⊙)` (`r = R(η⊙)ᵀc`, `A` the linear block of the twist map) depends
/// on `(η, ω)` only; `grav` holds its vector-Jacobian product `(g_η, g_ω)` at the stage and
/// `∂r/∂η⊙`. Since `g_ω` is linear in `r`, the mixed block `∂g_ω/∂η⊙` is exact; the `ηη` and
/// `ωω` blocks come from forward differences (relative step `√ε`) of `g_η` (attitude only) and of
/// `g_ω` (a twist map at each shifted `ω⊙`). This matrix is a Hessian model for the
/// preconditioner; the gradient stays exact.
fn lagrangian_hessian<const N: usize>(
    p: &Problem,
    ro: &Rollout<N>,
    k: usize,
    step: &StepHessian,
    lv: &Vector6<f64>,
    grav: Option<(&GravityProducts, &Matrix3<f64>)>,
) -> Option<(Block, Block, Block)> {
    let t = p.period;
    let (hpp, hpv, hvv) = step;
    let mut out = (
        block::from_matrix(hpp),
        block::from_matrix(hpv),
        block::from_matrix(hvv),
    );
    if let Some(((b0e, b0w), dr)) = grav {
        let psi = &ro.psi[k];
        let map = &ro.maps[k];
        let lvv = Vector3::new(lv[0], lv[1], lv[2]) * t;
        let eta = Vector3::new(psi[3], psi[4], psi[5]);
        // g_η = (∂r/∂η)ᵀ A·lvv: A·lvv does not depend on η.
        let a_l = map.linear_apply(&lvv);
        let (mut hee, mut hwe, mut hww) = ([[0.0f64; 3]; 3], [[0.0f64; 3]; 3], [[0.0f64; 3]; 3]);
        for c in 0..3 {
            let step = 1.5e-8 * (1.0 + libm::fabs(eta[c]));
            let mut e = eta;
            e[c] += step;
            let ge = super::problem::rot_t_act_vjp(&e, &p.gravity_ref, &a_l);
            // ∂g_ω/∂η_c = W⁻¹ G(η, ∂r/∂η_c)ᵀ lvv, exactly (g_ω is linear in r).
            let gw = gravity_vjp_omega(map, &dr.column(c).into(), &lvv);
            let mut tw = ro.twist[k];
            let step_w = 1.5e-8 * (1.0 + libm::fabs(tw[3 + c]));
            tw[3 + c] += step_w;
            let map_w = TwistMap::from_cayley(&tw, t).ok()?;
            let gww = gravity_vjp_omega(&map_w, &ro.grav_body[k], &lvv);
            for r in 0..3 {
                hee[r][c] = (ge[r] - b0e[r]) / step;
                hwe[r][c] = gw[r];
                hww[r][c] = (gww[r] - b0w[r]) / step_w;
            }
        }
        // (η, ω) sit at rows/columns 3..6 of the ψ and V blocks; the differenced blocks are
        // symmetrised.
        for r in 0..3 {
            for c in 0..3 {
                out.0[3 + r][3 + c] += 0.5 * (hee[r][c] + hee[c][r]);
                out.1[3 + r][3 + c] += hwe[c][r];
                out.2[3 + r][3 + c] += 0.5 * (hww[r][c] + hww[c][r]);
            }
        }
    }
    // Non-finite entries reach the gains of the next stage, which are checked.
    Some(out)
}

/// A 3×3 matrix as rows.
#[inline(always)]
fn mat3(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::rot_x;
    use crate::nmpc::model::Rollout;
    use crate::nmpc::problem::State;

    const N: usize = 8;

    /// Gradient of the condensed cost at `u` (exact adjoint).
    fn gradient(p: &Problem, x0: &State, u: &[Vector6<f64>; N]) -> [Vector6<f64>; N] {
        let mut ro = Rollout::<N>::default();
        ro.run(p, x0, u).unwrap();
        let mut gr = [Vector6::zeros(); N];
        assert!(ro.adjoint_gradient(p, u, &mut gr));
        gr
    }

    /// Column `(k, i)` of the Hessian at `u` by central differences of the exact gradient.
    fn hessian_column(
        p: &Problem,
        x0: &State,
        u: &[Vector6<f64>; N],
        k: usize,
        i: usize,
    ) -> [Vector6<f64>; N] {
        let h = 1e-5;
        let (mut up, mut um) = (*u, *u);
        up[k][i] += h;
        um[k][i] -= h;
        let (gp, gm) = (gradient(p, x0, &up), gradient(p, x0, &um));
        let mut col = [Vector6::zeros(); N];
        for j in 0..N {
            col[j] = (gp[j] - gm[j]) / (2.0 * h);
        }
        col
    }

    /// Largest deviation of `col` from the unit vector `e_(k, i)`.
    fn unit_error(col: &[Vector6<f64>; N], k: usize, i: usize) -> f64 {
        let mut worst = 0.0f64;
        for (j, cj) in col.iter().enumerate() {
            for (l, c) in cj.iter().enumerate() {
                let e = if j == k && l == i { 1.0 } else { 0.0 };
                worst = worst.max((c - e).abs());
            }
        }
        worst
    }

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
            let free = [Vector6::repeat(1.0); N];
            let mut kappa = [Vector6::zeros(); N];
            for k in 0..N {
                for i in 0..6 {
                    let mut col = hessian_column(&p, &x0, &u0, k, i);
                    pre.apply(&free, &mut col, &mut kappa);
                    let err = unit_error(&col, k, i);
                    assert!(err < 1e-6, "G {g}: column ({k},{i}): {err}");
                }
            }
        }
    }

    /// Away from the reference, along a rollout of arbitrary inputs, the Newton rebuild must
    /// invert the exact Hessian of the condensed cost (central differences of the exact
    /// gradient), reduced to the free inputs when some are held at a bound.
    #[test]
    fn newton_rebuild_inverts_the_hessian_along_a_trajectory() {
        let qp = Matrix6::from_diagonal(&Vector6::new(1.0, 2.0, 0.5, 1.5, 1.0, 3.0));
        let qv = Matrix6::from_diagonal(&Vector6::new(0.5, 1.0, 1.0, 2.0, 0.3, 1.0));
        let mut qu = Matrix6::identity() * 0.7;
        qu[(1, 5)] = 0.1;
        qu[(5, 1)] = 0.1;
        let x0 = far_state();
        for (g, masked) in [(0.0, false), (9.8, false), (9.8, true)] {
            let p = Problem::new(0.1, g, &qp, &qv, &qu)
                .unwrap()
                .with_reference_attitude(&rot_x(0.3))
                .unwrap();
            let u0 = far_inputs(&p);
            let mut free = [Vector6::repeat(1.0); N];
            if masked {
                free[2][1] = 0.0;
                free[5][4] = 0.0;
                free[N - 1][0] = 0.0;
            }
            let mut ro = Rollout::<N>::default();
            ro.run(&p, &x0, &u0).unwrap();
            let mut pre = LqPreconditioner::<N>::default();
            assert!(pre.rebuild_at(&p, &ro, &free, true), "G {g}");
            let mut kappa = [Vector6::zeros(); N];
            for k in 0..N {
                for i in (0..6).filter(|&i| free[k][i] == 1.0) {
                    let mut col = hessian_column(&p, &x0, &u0, k, i);
                    pre.apply(&free, &mut col, &mut kappa);
                    let err = unit_error(&col, k, i);
                    assert!(
                        err < 1e-5,
                        "G {g}, masked {masked}: column ({k},{i}): {err}"
                    );
                }
            }
            // Gauss–Newton drops the second-order terms: far from the reference it is not
            // the inverse (the test above would fail for it).
            assert!(pre.rebuild_at(&p, &ro, &free, false));
            let mut col = hessian_column(&p, &x0, &u0, 1, 3);
            pre.apply(&free, &mut col, &mut kappa);
            let err = unit_error(&col, 1, 3);
            assert!(err > 1e-3, "G {g}: Gauss–Newton error {err}");
        }
    }

    /// A problem with gravity and a trajectory far from the reference, for the build tests.
    fn gravity_trajectory() -> (Problem, Rollout<N>) {
        let qp = Matrix6::from_diagonal(&Vector6::new(1.0, 2.0, 0.5, 1.5, 1.0, 3.0));
        let qv = Matrix6::from_diagonal(&Vector6::new(0.5, 1.0, 1.0, 2.0, 0.3, 1.0));
        let qu = Matrix6::identity() * 0.7;
        let p = Problem::new(0.1, 9.8, &qp, &qv, &qu)
            .unwrap()
            .with_reference_attitude(&rot_x(0.3))
            .unwrap();
        let mut ro = Rollout::<N>::default();
        ro.run(&p, &far_state(), &far_inputs(&p)).unwrap();
        (p, ro)
    }

    /// A state far from the reference, in position, attitude and twist.
    fn far_state() -> State {
        State {
            psi: Vector6::new(2.0, -1.0, 0.5, 0.3, -0.2, 0.25),
            twist: Vector6::new(0.5, 0.8, -0.3, 0.2, -0.4, 0.3),
        }
    }

    /// Inputs varying along the horizon around the input reference of `p`.
    fn far_inputs(p: &Problem) -> [Vector6<f64>; N] {
        let mut u0 = [p.input_reference(); N];
        for (k, uk) in u0.iter_mut().enumerate() {
            let s = k as f64;
            *uk += Vector6::new(0.3 * s.sin(), -0.2, 0.1 * s, 0.2 * s.cos(), 0.1, -0.15);
        }
        u0
    }

    /// A build spread over calls of [`BackgroundBuild::advance`] (any number of stages per call)
    /// is the model [`LqPreconditioner::rebuild_at`] computes in one go, to the last bit; it is
    /// unusable until its last stage, and starting over for another problem discards it.
    #[test]
    fn background_build_equals_the_rebuild() {
        let (p, ro) = gravity_trajectory();
        let (qp, qv, qu) = (p.q_pose.matrix(), p.q_twist.matrix(), p.q_input.matrix());
        let mut free = [Vector6::repeat(1.0); N];
        free[2][1] = 0.0;
        free[N - 1][0] = 0.0;
        let mut sync = LqPreconditioner::<N>::default();
        assert!(sync.rebuild_at(&p, &ro, &free, true));
        for stages in [1, 3, N] {
            let mut bg = BackgroundBuild::<N>::default();
            let mut pre = LqPreconditioner::<N>::default();
            assert!(bg.needs_start(&p));
            let (r, f) = bg.snapshot_mut();
            *r = ro;
            *f = free;
            bg.start(&mut pre, &p);
            let mut calls = 0;
            loop {
                assert!(!pre.is_model_of(&p), "usable before its last stage");
                calls += 1;
                match bg.advance(&mut pre, &p, stages) {
                    BuildProgress::Building => {}
                    BuildProgress::Done => break,
                    BuildProgress::Failed => panic!("build failed"),
                }
            }
            assert_eq!(calls, N.div_ceil(stages));
            // Done: the model is usable and the next call starts a new build.
            assert!(pre.is_model_of(&p));
            assert!(bg.needs_start(&p));
            for k in 0..N {
                assert_eq!(pre.gain_t[k], sync.gain_t[k], "stages {stages}, gains {k}");
                assert_eq!(pre.s_inv[k], sync.s_inv[k]);
                assert_eq!(pre.bpa[k], sync.bpa[k]);
                assert_eq!(pre.tv.released[k], sync.tv.released[k]);
            }
        }
        // Another problem (a different period) while a build is in progress: the build must
        // start over rather than mix two problems.
        let mut bg = BackgroundBuild::<N>::default();
        let mut pre = LqPreconditioner::<N>::default();
        let (r, f) = bg.snapshot_mut();
        *r = ro;
        *f = free;
        bg.start(&mut pre, &p);
        assert_eq!(bg.advance(&mut pre, &p, 2), BuildProgress::Building);
        let p2 = Problem::new(0.05, 9.8, &qp, &qv, &qu).unwrap();
        assert!(bg.needs_start(&p2));
        assert_eq!(bg.advance(&mut pre, &p2, N), BuildProgress::Failed);
        assert!(!pre.is_model_of(&p) && !pre.is_model_of(&p2));
    }

    /// [`LqPreconditioner::realign`] runs the build's Riccati recursion again: for the build's
    /// own mask it gives the build's gains to the last bit, for another mask those of a
    /// rebuild with that mask, and after the horizon moved on it moves the stage
    /// linearisations along (the last one standing in beyond the model).
    #[test]
    fn realign_reruns_the_riccati_recursion_of_the_build() {
        let (p, ro) = gravity_trajectory();
        let all = [Vector6::repeat(1.0); N];
        let mut masked = all;
        masked[1][2] = 0.0;
        masked[4][5] = 0.0;
        let same = |a: &LqPreconditioner<N>, b: &LqPreconditioner<N>| {
            (0..N).all(|k| {
                a.gain_t[k] == b.gain_t[k]
                    && a.s_inv[k] == b.s_inv[k]
                    && a.bpa[k] == b.bpa[k]
                    && a.tv.released[k] == b.tv.released[k]
            })
        };
        let background = |free: &[Vector6<f64>; N]| {
            let mut bg = BackgroundBuild::<N>::default();
            let mut pre = LqPreconditioner::<N>::default();
            let (r, f) = bg.snapshot_mut();
            *r = ro;
            *f = *free;
            bg.start(&mut pre, &p);
            assert_eq!(bg.advance(&mut pre, &p, N), BuildProgress::Done);
            pre
        };
        let built = background(&all);
        let with_mask = background(&masked);
        assert!(!same(&built, &with_mask));
        // A rebuild keeps no stage Hessians: realigning leaves its gains as they are.
        let mut sync = LqPreconditioner::<N>::default();
        assert!(sync.rebuild_at(&p, &ro, &all, true));
        assert!(same(&sync, &built));
        assert!(sync.realign(&masked) && same(&sync, &built));

        let mut pre = built;
        assert!(!pre.mask_differs(&all) && pre.mask_differs(&masked));
        assert!(pre.realign(&all));
        assert!(same(&pre, &built));
        assert!(pre.realign(&masked));
        assert!(same(&pre, &with_mask) && pre.is_model_of(&p));
        assert!(!pre.mask_differs(&masked));

        // Two periods on: stage k of the horizon is stage k + 2 of the build.
        let mut pre = built;
        pre.advance_offset();
        pre.advance_offset();
        assert!(pre.realign(&all));
        for k in 0..N {
            let b = (k + 2).min(N - 1);
            assert_eq!(pre.tv.stage[k].fp, built.tv.stage[b].fp, "stage {k}");
            assert_eq!(pre.tv.stage[k].gw, built.tv.stage[b].gw, "stage {k}");
            assert_eq!(pre.tv.hess[k], built.tv.hess[b], "stage {k}");
        }
        assert!(pre.is_model_of(&p) && pre.tv.offset == 0);
        // The reference gains are not a relinearised model: nothing to realign.
        let mut reference = LqPreconditioner::<N>::default();
        assert!(reference.ensure(&p));
        assert!(!reference.realign(&all));
    }

    /// Inputs free at the rebuild that turn active later: after [`LqPreconditioner::prepare`]
    /// the model is the exact inverse of the Hessian reduced to the smaller free set (the
    /// Schur-complement update), where masking alone is not; the cached columns serve any
    /// later subset, and more removals than [`SCHUR_MAX`] fall back to masking.
    #[test]
    fn prepare_reduces_the_rebuilt_model_to_a_smaller_free_set() {
        let (p, ro) = gravity_trajectory();
        let (x0, u0) = (far_state(), far_inputs(&p));
        let mut built = [Vector6::repeat(1.0); N];
        built[2][1] = 0.0;
        let mut pre = LqPreconditioner::<N>::default();
        assert!(pre.rebuild_at(&p, &ro, &built, true));
        let mut kappa = [Vector6::zeros(); N];
        let worst = |pre: &LqPreconditioner<N>, free: &[Vector6<f64>; N]| {
            let mut kappa = [Vector6::zeros(); N];
            let mut worst = 0.0f64;
            for k in 0..N {
                for i in (0..6).filter(|&i| free[k][i] == 1.0) {
                    let mut col = hessian_column(&p, &x0, &u0, k, i);
                    pre.apply(free, &mut col, &mut kappa);
                    worst = worst.max(unit_error(&col, k, i));
                }
            }
            worst
        };
        let mut smaller = built;
        for (k, i) in [(1, 3), (4, 0), (6, 5), (N - 1, 2)] {
            smaller[k][i] = 0.0;
        }
        // Masking alone is not the reduced inverse.
        let masked = worst(&pre, &smaller);
        assert!(masked > 1e-3, "masked: {masked}");
        pre.prepare(&smaller, &mut kappa);
        let err = worst(&pre, &smaller);
        assert!(err < 1e-5, "after prepare: {err}");
        // A subset of the cached columns, then a set that needs new ones (and evicts).
        let mut fewer = built;
        fewer[4][0] = 0.0;
        pre.prepare(&fewer, &mut kappa);
        assert!(worst(&pre, &fewer) < 1e-5);
        let mut other = smaller;
        for (k, i) in [(0, 0), (3, 4), (5, 1), (7, 0), (2, 3)] {
            other[k][i] = 0.0;
        }
        // Eight removals, five of them new: one cached column, (1, 3), is evicted.
        other[1][3] = 1.0;
        pre.prepare(&other, &mut kappa);
        assert!(worst(&pre, &other) < 1e-5);
        // Beyond SCHUR_MAX removals: masking, finite.
        let mut many = built;
        for m in many.iter_mut() {
            m[0] = 0.0;
            m[4] = 0.0;
        }
        pre.prepare(&many, &mut kappa);
        let mut x = [Vector6::repeat(1.0); N];
        pre.apply(&many, &mut x, &mut kappa);
        assert!(x.iter().all(|v| v.iter().all(|c| c.is_finite())));
        // Back to the build's own free set: no correction.
        pre.prepare(&built, &mut kappa);
        assert!(worst(&pre, &built) < 1e-5);
    }

    /// Inputs removed at the rebuild (active then) that are free when the gains are applied
    /// get a positive diagonal scaling of their own: not a zero direction, and no effect on
    /// the other inputs, so the applied operator stays symmetric positive definite.
    #[test]
    fn inputs_released_after_the_rebuild_get_their_own_scaling() {
        let i6 = Matrix6::identity();
        let p = Problem::new(0.1, 9.8, &i6, &i6, &(i6 * 0.7)).unwrap();
        let x0 = State {
            psi: Vector6::new(1.0, -0.5, 0.2, 0.2, -0.1, 0.3),
            twist: Vector6::new(0.3, -0.2, 0.1, 0.1, 0.2, -0.2),
        };
        let u0 = [p.input_reference() + Vector6::repeat(0.05); N];
        let mut ro = Rollout::<N>::default();
        ro.run(&p, &x0, &u0).unwrap();
        let mut built = [Vector6::repeat(1.0); N];
        built[2][1] = 0.0;
        built[5][4] = 0.0;
        let mut pre = LqPreconditioner::<N>::default();
        assert!(pre.rebuild_at(&p, &ro, &built, true));
        let all = [Vector6::repeat(1.0); N];
        assert!(pre.excludes_free(&all));
        assert!(!pre.excludes_free(&built));
        let mut kappa = [Vector6::zeros(); N];
        let mut x = [Vector6::zeros(); N];
        for (k, xk) in x.iter_mut().enumerate() {
            *xk = Vector6::new(0.3, -1.0, 0.5 * k as f64, 0.2, 1.0, -0.4);
        }
        // On the inputs of the build, the same as the reduced inverse.
        let (mut with_all, mut with_built) = (x, x);
        pre.apply(&all, &mut with_all, &mut kappa);
        pre.apply(&built, &mut with_built, &mut kappa);
        for k in 0..N {
            for i in 0..6 {
                if built[k][i] == 1.0 {
                    assert!(
                        (with_all[k][i] - with_built[k][i]).abs() < 1e-12,
                        "({k},{i})"
                    );
                }
            }
        }
        // A released input maps onto itself only, with a positive factor.
        for (k, i) in [(2, 1), (5, 4)] {
            let mut e = [Vector6::zeros(); N];
            e[k][i] = 1.0;
            pre.apply(&all, &mut e, &mut kappa);
            assert!(e[k][i] > 0.0 && e[k][i].is_finite());
            e[k][i] = 0.0;
            let off: f64 = e.iter().map(|v| v.amax()).fold(0.0, f64::max);
            assert_eq!(off, 0.0, "({k},{i}) couples to other inputs");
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
