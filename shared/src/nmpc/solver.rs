//! The NMPC solver: a workspace allocated once, a solve that borrows it with the problem, and
//! a report the firmware matches on.

use nalgebra::Vector6;

use super::lbfgs::{LbfgsMemory, Objective, SolveStatus};
use super::model::{Rollout, SensitivityScratch};
use super::precond::{
    BuildProgress, Linearization, LqPreconditioner, ModelSchedule, ModelStore, ReferenceOnly,
};
use super::problem::{Problem, ProblemKey, State};
use super::settings::Settings;
use super::NmpcError;

/// How the warm start fills the last stage after shifting the previous solution by one period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ShiftFill {
    /// Repeat the last input of the previous solution.
    #[default]
    RepeatLast,
    /// Use the problem's input reference (`u_term⊙`, or zero for the raw-input cost).
    Reference,
}

/// Which gradient the solver uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GradientMethod {
    /// The O(N) adjoint sweep.
    #[default]
    Adjoint,
    /// The seed's O(N²) forward-sensitivity recursion (5.16).
    ForwardSensitivity,
}

/// Result of one solve. The inputs are in the workspace ([`Workspace::inputs`]); they are
/// always finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    /// Why the solver stopped.
    pub status: SolveStatus,
    /// Quasi-Newton iterations.
    pub iterations: u32,
    /// Cost evaluations (rollouts) including line-search trials.
    pub evaluations: u32,
    /// Cost (5.9) at the returned inputs.
    pub cost: f64,
    /// `‖u − P(u − ∇J)‖_∞` at the returned inputs.
    pub projected_gradient_norm: f64,
}

/// Everything the solver needs, sized at compile time: horizon `N`, L-BFGS memory `M`, and the
/// storage `S` of the preconditioner's models. The default, [`ReferenceOnly`], holds the Riccati
/// gains of the problem linearised at the reference: the flight configuration (plain L-BFGS
/// with that preconditioner), in about a third of the memory. [`NewtonWorkspace`] adds the
/// models rebuilt along the iterate ([`Settings::relinearize`]) and the second model of the
/// spread builds ([`Settings::relinearize_spread`]).
#[derive(Debug, Clone, Copy)]
pub struct Workspace<const N: usize, const M: usize, S: ModelStore<N> = ReferenceOnly> {
    pub(crate) lbfgs: LbfgsMemory<N, M>,
    pub(crate) rollout: Rollout<N>,
    /// Inputs of the last solve (always finite).
    pub(crate) u: [Vector6<f64>; N],
    /// Whether `u` holds a previous solution to warm-start from.
    pub(crate) warm: bool,
    /// The preconditioner's models: one set of gains, or (Newton) the gains in use and the
    /// one receiving the background build of [`Settings::relinearize_spread`].
    pub(crate) models: S::Models,
    /// The fill of the last [`Self::shift`] (for the background build's look-ahead).
    fill: ShiftFill,
    /// Whether the solve in progress rebuilds the model in use itself (no usable background
    /// model: cold start or new problem).
    model_rebuilt: bool,
    /// The problem the diagonal preconditioner was computed for.
    diag_for: ProblemKey,
}

impl<const N: usize, const M: usize> Workspace<N, M, ReferenceOnly> {
    /// A fresh flight workspace built at compile time, for a `static` on targets whose stack
    /// cannot hold a temporary of the workspace's size: `static mut WS: Workspace<20, 8> =
    /// Workspace::EMPTY;`. It solves exactly as [`Self::new`] does.
    pub const EMPTY: Self = Workspace {
        lbfgs: LbfgsMemory::EMPTY,
        rollout: Rollout::EMPTY,
        u: [Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0); N],
        warm: false,
        models: LqPreconditioner::EMPTY,
        fill: ShiftFill::RepeatLast,
        model_rebuilt: false,
        diag_for: ProblemKey::NONE,
    };
}

/// A workspace that also holds the relinearised (Newton, Gauss–Newton) models and the spread
/// builds: what [`Settings::relinearize`] needs.
pub type NewtonWorkspace<const N: usize, const M: usize> =
    Workspace<N, M, super::precond::TimeVarying<N>>;

impl<const N: usize, const M: usize, S: ModelStore<N>> Default for Workspace<N, M, S> {
    fn default() -> Self {
        Workspace {
            lbfgs: LbfgsMemory::default(),
            rollout: Rollout::default(),
            u: [Vector6::zeros(); N],
            warm: false,
            models: S::Models::default(),
            fill: ShiftFill::RepeatLast,
            model_rebuilt: false,
            diag_for: ProblemKey::NONE,
        }
    }
}

/// How the gradient of the regulation cost is computed at the last rollout.
pub(crate) trait GradientSweep<const N: usize> {
    /// `grad ← ∂J/∂u` at `u` (the last rollout's inputs); `false` on non-finite values.
    fn gradient(
        &mut self,
        p: &Problem,
        rollout: &Rollout<N>,
        u: &[Vector6<f64>; N],
        grad: &mut [Vector6<f64>; N],
    ) -> bool;
}

/// The O(N) adjoint sweep ([`Rollout::adjoint_gradient`]).
pub(crate) struct Adjoint;

impl<const N: usize> GradientSweep<N> for Adjoint {
    #[inline(always)]
    fn gradient(
        &mut self,
        p: &Problem,
        rollout: &Rollout<N>,
        u: &[Vector6<f64>; N],
        grad: &mut [Vector6<f64>; N],
    ) -> bool {
        rollout.adjoint_gradient(p, u, grad)
    }
}

/// The seed's forward-sensitivity recursion (5.16) in its scratch.
impl<const N: usize> GradientSweep<N> for SensitivityScratch<N> {
    #[inline(always)]
    fn gradient(
        &mut self,
        p: &Problem,
        rollout: &Rollout<N>,
        u: &[Vector6<f64>; N],
        grad: &mut [Vector6<f64>; N],
    ) -> bool {
        SensitivityScratch::gradient(self, p, rollout, u, grad)
    }
}

/// The regulation cost (5.9) from `x0` and its gradient by `G`.
struct Regulation<'a, const N: usize, G: GradientSweep<N>> {
    p: &'a Problem,
    x0: &'a State,
    rollout: &'a mut Rollout<N>,
    gradient: &'a mut G,
}

impl<const N: usize, G: GradientSweep<N>> Objective<N> for Regulation<'_, N, G> {
    fn cost(&mut self, x: &[Vector6<f64>; N]) -> Option<f64> {
        self.rollout.run(self.p, self.x0, x)
    }
    fn gradient(&mut self, x: &[Vector6<f64>; N], g: &mut [Vector6<f64>; N]) -> bool {
        self.gradient.gradient(self.p, self.rollout, x, g)
    }
}

impl<const N: usize, G: GradientSweep<N>> Linearization<N> for Regulation<'_, N, G> {
    fn linearization(&self) -> Option<(&Problem, &Rollout<N>)> {
        Some((self.p, self.rollout))
    }
}

/// How a solve's L-BFGS run goes ([`Workspace::start`]).
pub(crate) struct RunPlan {
    /// Whether the Riccati preconditioner is used.
    pub(crate) use_lq: bool,
    /// The settings of the run (with a background-built model that is current, the run does
    /// not rebuild it).
    pub(crate) settings: Settings,
    /// Whether the run realigns a background-built model when the free set has moved.
    pub(crate) realign: bool,
    /// Whether the run stays on a face first (warm-started solves with the Newton model).
    pub(crate) face_first: bool,
}

impl RunPlan {
    /// The preconditioner of the run: the gains `lq` when used.
    pub(crate) fn model<'a, const N: usize, S: ModelStore<N>>(
        &self,
        lq: &'a mut LqPreconditioner<N, S>,
    ) -> Option<ModelSchedule<'a, N, S>> {
        self.use_lq
            .then(|| ModelSchedule::new(lq, self.settings.relinearize, self.realign))
    }
}

impl<const N: usize, const M: usize, S: ModelStore<N>> Workspace<N, M, S> {
    /// A fresh workspace (no warm start).
    pub fn new() -> Self {
        Self::default()
    }

    /// The inputs `u⊙_0..u⊙_{N−1}` of the last solve (or of [`Self::set_inputs`]).
    pub fn inputs(&self) -> &[Vector6<f64>; N] {
        &self.u
    }

    /// The first input `u⊙_0` of the last solve: the one to apply.
    pub fn first_input(&self) -> Vector6<f64> {
        if N == 0 {
            Vector6::zeros()
        } else {
            self.u[0]
        }
    }

    /// Set the inputs the next solve starts from (non-finite entries are replaced by zero).
    pub fn set_inputs(&mut self, u: &[Vector6<f64>; N]) {
        for (dst, src) in self.u.iter_mut().zip(u.iter()) {
            *dst = src.map(|c| if c.is_finite() { c } else { 0.0 });
        }
        self.warm = true;
        self.lbfgs.clear_pairs();
    }

    /// Forget the previous solution: the next solve starts from the problem's input reference.
    pub fn reset(&mut self) {
        self.warm = false;
        self.lbfgs.clear_pairs();
    }

    /// Shift the previous solution by one period (`u_k ← u_{k+1}`), filling the last stage as
    /// `fill` says. Call between control periods.
    pub fn shift(&mut self, problem: &Problem, fill: ShiftFill) {
        if N == 0 || !self.warm {
            return;
        }
        self.fill = fill;
        let last = self.u[N - 1];
        for k in 0..N - 1 {
            self.u[k] = self.u[k + 1];
        }
        self.u[N - 1] = match fill {
            ShiftFill::RepeatLast => last,
            ShiftFill::Reference => problem.input_ref,
        };
        self.lbfgs.shift_pairs();
        S::active_mut(&mut self.models).advance_offset();
    }

    /// The predicted state `(ψ⊙_k, V⊙_k)` for `k = 1..=N` under the last solve's inputs.
    pub fn predicted(&self, k: usize) -> Option<State> {
        self.rollout.predicted(k)
    }

    /// Background builds of [`Settings::relinearize_spread`] dropped so far because their
    /// look-ahead trajectory could not be simulated or neither the Newton nor the Gauss–Newton
    /// model was usable along it (the model in use is kept).
    pub fn background_failures(&self) -> u32 {
        S::spread(&self.models).map_or(0, |m| m.background_failures)
    }

    /// Prepare a solve: the warm start and the preconditioner, and the plan of the run.
    pub(crate) fn start(&mut self, problem: &Problem, settings: &Settings) -> RunPlan {
        let face_first = settings.relinearize && self.warm;
        let mut run = *settings;
        let mut realign = false;
        if let Some(m) = spread(settings, problem).and(S::spread_mut(&mut self.models)) {
            if self.warm && m.lq[m.active].is_model_of(problem) {
                run.relinearize = false;
                realign = true;
            } else {
                // A cold start or a new problem: this solve rebuilds the model in use, and a
                // build along its solution replaces it at the end of the solve.
                m.background.cancel();
                self.model_rebuilt = true;
            }
        }
        if !self.warm {
            let r = problem.project(&problem.input_ref);
            self.u = [r; N];
            self.lbfgs.clear_pairs();
        }
        for uk in self.u.iter_mut() {
            *uk = problem.project(uk);
        }
        self.lbfgs.x = self.u;
        if !self.diag_for.is(problem) {
            self.lbfgs.precond = diagonal_preconditioner::<N>(problem);
            self.diag_for = ProblemKey::new(*problem);
        }
        // With relinearisation the gains are rebuilt at the first iteration (falling back to the
        // reference ones there), so the reference gains are not needed up front.
        let use_lq = settings.lq_preconditioner
            && (settings.relinearize || S::active_mut(&mut self.models).ensure(problem));
        RunPlan {
            use_lq,
            settings: run,
            realign,
            face_first,
        }
    }

    /// With [`Settings::relinearize_spread`] `k > 1`: the next `⌈N/k⌉` stages of the background
    /// build (started along the solution just returned when none is in progress), and the
    /// switch to its model when complete.
    fn advance_background(&mut self, problem: &Problem, settings: &Settings, report: &SolveReport) {
        let rebuilt = core::mem::take(&mut self.model_rebuilt);
        let Some(k) = spread(settings, problem) else {
            return;
        };
        let Some(m) = S::spread_mut(&mut self.models) else {
            return;
        };
        if report.status == SolveStatus::NumericalFailure {
            return;
        }
        let idle = 1 - m.active;
        // After a solve that rebuilt the model at its own start (along a cold or stale warm
        // start), the whole build along its solution is done at once and used from the next
        // solve on; otherwise `⌈N/k⌉` stages per solve, in use from the solve after the one
        // that completes it. Either way the model is built for the horizon of the solve that
        // completes it (`ahead` periods on), so that the stage offset counted by `shift` from
        // there is what [`LqPreconditioner::realign`] moves it by.
        let (ahead, stages) = if rebuilt {
            (0, N)
        } else {
            let stages = N.div_ceil(k);
            (N.div_ceil(stages) - 1, stages)
        };
        if m.background.needs_start(problem) {
            // That horizon as the warm start will hold it: the solution shifted by `ahead`
            // stages and filled, from its predicted state there.
            let shift = ahead.min(N);
            let x = if shift < N {
                State {
                    psi: self.rollout.psi[shift],
                    twist: self.rollout.twist[shift],
                }
            } else {
                State {
                    psi: self.rollout.psi_end,
                    twist: self.rollout.twist_end,
                }
            };
            let fill = match self.fill {
                ShiftFill::RepeatLast => self.u[N - 1],
                ShiftFill::Reference => problem.project(&problem.input_ref),
            };
            let u: [Vector6<f64>; N] = core::array::from_fn(|i| {
                if i + shift < N {
                    self.u[i + shift]
                } else {
                    fill
                }
            });
            let (ro, free) = m.background.snapshot_mut();
            if ro.run(problem, &x, &u).is_none() {
                // No trajectory to build along (a singular step ahead): counted, and tried
                // again after the next solve.
                m.background_failures = m.background_failures.saturating_add(1);
                return;
            }
            *free = bound_mask(&u, &problem.lower, &problem.upper);
            m.background.start(&mut m.lq[idle], problem);
        }
        let progress = m.background.advance(&mut m.lq[idle], problem, stages);
        match progress {
            BuildProgress::Done => m.active = idle,
            BuildProgress::Failed => {
                m.background_failures = m.background_failures.saturating_add(1)
            }
            BuildProgress::Building => {}
        }
    }

    /// Solve the NMPC problem from `state` with the adjoint gradient, starting from the inputs
    /// held in the workspace (call [`Self::shift`] first for the usual warm start). A non-finite
    /// state or meaningless settings ([`Settings::check`]) are errors; otherwise a report, whose
    /// inputs are finite whatever happened.
    pub fn solve(
        &mut self,
        problem: &Problem,
        state: &State,
        settings: &Settings,
        deadline: Option<&mut dyn FnMut() -> bool>,
    ) -> Result<SolveReport, NmpcError> {
        self.solve_with(problem, state, settings, &mut Adjoint, deadline)
    }

    /// As [`Self::solve`] with the seed's forward-sensitivity gradient (5.16), using `scratch`
    /// for the per-stage Jacobians: the reference configuration.
    pub fn solve_reference(
        &mut self,
        problem: &Problem,
        state: &State,
        settings: &Settings,
        scratch: &mut SensitivityScratch<N>,
        deadline: Option<&mut dyn FnMut() -> bool>,
    ) -> Result<SolveReport, NmpcError> {
        self.solve_with(problem, state, settings, scratch, deadline)
    }

    /// The regulation solve, its gradient by `gradient`.
    fn solve_with<G: GradientSweep<N>>(
        &mut self,
        problem: &Problem,
        state: &State,
        settings: &Settings,
        gradient: &mut G,
        deadline: Option<&mut dyn FnMut() -> bool>,
    ) -> Result<SolveReport, NmpcError> {
        if !state.is_finite() {
            return Err(NmpcError::NonFiniteState);
        }
        settings.check()?;
        if settings.relinearize && settings.lq_preconditioner && !S::RELINEARIZES {
            return Err(NmpcError::NeedsNewtonWorkspace);
        }
        let plan = self.start(problem, settings);
        let mut model = plan.model(S::active_mut(&mut self.models));
        let mut deadline = deadline;
        let out = {
            let mut obj = Regulation {
                p: problem,
                x0: state,
                rollout: &mut self.rollout,
                gradient,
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
        let report = self.finish(problem, state, out);
        self.advance_background(problem, settings, &report);
        Ok(report)
    }

    fn finish(
        &mut self,
        problem: &Problem,
        state: &State,
        out: super::lbfgs::LbfgsOutcome,
    ) -> SolveReport {
        self.finish_with(out, |rollout, u| rollout.run(problem, state, u))
    }

    /// The end of every solve: the L-BFGS iterate is taken when it is finite (else the
    /// projected warm start stays in `self.u` and the status is a numerical failure), and the
    /// rollout is left at the returned inputs by `rerun` (the regulation or the tracking
    /// rollout) unless the last evaluation was already there.
    pub(crate) fn finish_with(
        &mut self,
        out: super::lbfgs::LbfgsOutcome,
        rerun: impl FnOnce(&mut Rollout<N>, &[Vector6<f64>; N]) -> Option<f64>,
    ) -> SolveReport {
        let finite = self.lbfgs.x.iter().all(|v| v.iter().all(|c| c.is_finite()));
        let mut status = out.status;
        let mut cost = out.cost;
        let accepted = finite && cost.is_finite();
        if accepted {
            self.u = self.lbfgs.x;
        } else {
            // Keep the (projected) warm start already in `self.u`.
            status = SolveStatus::NumericalFailure;
        }
        self.warm = true;
        // Leave the rollout consistent with the returned inputs.
        if !(accepted && out.cache_at_x) {
            match rerun(&mut self.rollout, &self.u) {
                Some(c) => cost = c,
                None => {
                    status = SolveStatus::NumericalFailure;
                    cost = f64::INFINITY;
                }
            }
        }
        SolveReport {
            status,
            iterations: out.iterations,
            evaluations: out.evaluations,
            cost,
            projected_gradient_norm: out.pg_norm,
        }
    }
}

/// The number of solves a rebuild of `problem`'s model is spread over, when more than one.
fn spread(settings: &Settings, problem: &Problem) -> Option<usize> {
    (settings.relinearize
        && settings.lq_preconditioner
        && settings.relinearize_spread > 1
        && (settings.spread_bounded || !problem.has_movable_bounds()))
    .then_some(settings.relinearize_spread as usize)
}

/// 1 for the inputs strictly inside their box, 0 for those at a bound (or fixed).
fn bound_mask<const N: usize>(
    u: &[Vector6<f64>; N],
    lo: &Vector6<f64>,
    hi: &Vector6<f64>,
) -> [Vector6<f64>; N] {
    u.map(|uk| {
        Vector6::from_fn(|i, _| {
            if uk[i] > lo[i] && uk[i] < hi[i] {
                1.0
            } else {
                0.0
            }
        })
    })
}

/// Inverse of the Hessian diagonal of the cost for the small-angle linear model
/// (`V⊙_n = V⊙_0 + TΣu_j`, `ψ⊙_n = ψ⊙_0 + TΣV⊙_j`): for stage `k` with `L = N − k` remaining
/// stages, `Q_u + L·T²·Q_v + T⁴·Q_p·(L−1)L(2L−1)/6` per axis (diagonals of the weights).
fn diagonal_preconditioner<const N: usize>(p: &Problem) -> [Vector6<f64>; N] {
    let t2 = p.period * p.period;
    let qu = p.q_input.diagonal();
    let qv = p.q_twist.diagonal();
    let qp = p.q_pose.diagonal();
    let mut d = [Vector6::repeat(1.0); N];
    for (k, dk) in d.iter_mut().enumerate() {
        let l = (N - k) as f64;
        let h = qu + qv * (l * t2) + qp * (t2 * t2 * (l - 1.0) * l * (2.0 * l - 1.0) / 6.0);
        *dk = h.map(|x| if x > 1e-12 { 1.0 / x } else { 1.0 });
    }
    d
}
