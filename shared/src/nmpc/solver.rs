//! The NMPC solver: a workspace allocated once, a solve that borrows it with the problem, and
//! a report the firmware matches on.

use nalgebra::Vector6;

use super::lbfgs::{LbfgsMemory, Objective, Settings, SolveStatus};
use super::model::{Rollout, SensitivityScratch};
use super::precond::LqPreconditioner;
use super::problem::{Problem, State};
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

/// Everything the solver needs, sized at compile time: horizon `N`, L-BFGS memory `M`.
#[derive(Debug, Clone, Copy)]
pub struct Workspace<const N: usize, const M: usize> {
    pub(crate) lbfgs: LbfgsMemory<N, M>,
    pub(crate) rollout: Rollout<N>,
    /// Inputs of the last solve (always finite).
    pub(crate) u: [Vector6<f64>; N],
    /// Whether `u` holds a previous solution to warm-start from.
    pub(crate) warm: bool,
    /// Riccati gains of the problem linearised at the reference (rebuilt when the problem
    /// changes).
    pub(crate) lq: LqPreconditioner<N>,
    /// The problem the diagonal preconditioner was computed for.
    diag_for: Option<Problem>,
}

impl<const N: usize, const M: usize> Default for Workspace<N, M> {
    fn default() -> Self {
        Workspace {
            lbfgs: LbfgsMemory::default(),
            rollout: Rollout::default(),
            u: [Vector6::zeros(); N],
            warm: false,
            lq: LqPreconditioner::default(),
            diag_for: None,
        }
    }
}

struct AdjointObjective<'a, const N: usize> {
    p: &'a Problem,
    x0: &'a State,
    rollout: &'a mut Rollout<N>,
}

impl<const N: usize> Objective<N> for AdjointObjective<'_, N> {
    fn cost(&mut self, x: &[Vector6<f64>; N]) -> Option<f64> {
        self.rollout.run(self.p, self.x0, x)
    }
    fn gradient(&mut self, x: &[Vector6<f64>; N], g: &mut [Vector6<f64>; N]) -> bool {
        self.rollout.adjoint_gradient(self.p, x, g)
    }
    fn relinearize(&mut self, lq: &mut LqPreconditioner<N>, free: &[Vector6<f64>; N]) -> bool {
        relinearize(self.p, self.rollout, lq, free)
    }
}

struct SensitivityObjective<'a, const N: usize> {
    p: &'a Problem,
    x0: &'a State,
    rollout: &'a mut Rollout<N>,
    scratch: &'a mut SensitivityScratch<N>,
}

impl<const N: usize> Objective<N> for SensitivityObjective<'_, N> {
    fn cost(&mut self, x: &[Vector6<f64>; N]) -> Option<f64> {
        self.rollout.run(self.p, self.x0, x)
    }
    fn gradient(&mut self, x: &[Vector6<f64>; N], g: &mut [Vector6<f64>; N]) -> bool {
        self.scratch.gradient(self.p, self.rollout, x, g)
    }
    fn relinearize(&mut self, lq: &mut LqPreconditioner<N>, free: &[Vector6<f64>; N]) -> bool {
        relinearize(self.p, self.rollout, lq, free)
    }
}

/// The Newton model along `rollout`, else Gauss–Newton, else the reference gains.
fn relinearize<const N: usize>(
    p: &Problem,
    rollout: &Rollout<N>,
    lq: &mut LqPreconditioner<N>,
    free: &[Vector6<f64>; N],
) -> bool {
    lq.rebuild_at(p, rollout, free, true) || lq.rebuild_at(p, rollout, free, false) || lq.ensure(p)
}

impl<const N: usize, const M: usize> Workspace<N, M> {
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
        let last = self.u[N - 1];
        for k in 0..N - 1 {
            self.u[k] = self.u[k + 1];
        }
        self.u[N - 1] = match fill {
            ShiftFill::RepeatLast => last,
            ShiftFill::Reference => problem.input_ref,
        };
        self.lbfgs.shift_pairs();
    }

    /// The predicted state `(ψ⊙_k, V⊙_k)` for `k = 1..=N` under the last solve's inputs.
    pub fn predicted(&self, k: usize) -> Option<State> {
        self.rollout.predicted(k)
    }

    fn start(&mut self, problem: &Problem, settings: &Settings) -> bool {
        self.lbfgs.face_first = settings.relinearize && self.warm;
        if !self.warm {
            let r = problem.project(&problem.input_ref);
            self.u = [r; N];
            self.lbfgs.clear_pairs();
        }
        for uk in self.u.iter_mut() {
            *uk = problem.project(uk);
        }
        self.lbfgs.x = self.u;
        if self.diag_for.as_ref() != Some(problem) {
            self.lbfgs.precond = diagonal_preconditioner::<N>(problem);
            self.diag_for = Some(*problem);
        }
        // With relinearisation the gains are rebuilt at the first iteration (falling back to the
        // reference ones there), so the reference gains are not needed up front.
        settings.lq_preconditioner && (settings.relinearize || self.lq.ensure(problem))
    }

    /// Solve the NMPC problem from `state` with the adjoint gradient, starting from the inputs
    /// held in the workspace (call [`Self::shift`] first for the usual warm start). A non-finite
    /// state is an error; otherwise a report, whose inputs are finite whatever happened.
    pub fn solve(
        &mut self,
        problem: &Problem,
        state: &State,
        settings: &Settings,
        deadline: Option<&mut dyn FnMut() -> bool>,
    ) -> Result<SolveReport, NmpcError> {
        if !state.is_finite() {
            return Err(NmpcError::NonFiniteState);
        }
        let use_lq = self.start(problem, settings);
        let lq = if use_lq { Some(&mut self.lq) } else { None };
        let mut deadline = deadline;
        let out = {
            let mut obj = AdjointObjective {
                p: problem,
                x0: state,
                rollout: &mut self.rollout,
            };
            self.lbfgs.run(
                &mut obj,
                &problem.lower,
                &problem.upper,
                settings,
                lq,
                &mut deadline,
            )
        };
        Ok(self.finish(problem, state, out))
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
        if !state.is_finite() {
            return Err(NmpcError::NonFiniteState);
        }
        let use_lq = self.start(problem, settings);
        let lq = if use_lq { Some(&mut self.lq) } else { None };
        let mut deadline = deadline;
        let out = {
            let mut obj = SensitivityObjective {
                p: problem,
                x0: state,
                rollout: &mut self.rollout,
                scratch,
            };
            self.lbfgs.run(
                &mut obj,
                &problem.lower,
                &problem.upper,
                settings,
                lq,
                &mut deadline,
            )
        };
        Ok(self.finish(problem, state, out))
    }

    fn finish(
        &mut self,
        problem: &Problem,
        state: &State,
        out: super::lbfgs::LbfgsOutcome,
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
            match self.rollout.run(problem, state, &self.u) {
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
