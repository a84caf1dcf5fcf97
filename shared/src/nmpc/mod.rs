//! The Cayley-map NMPC of section 5.1: exact discretisation (5.7), (5.8) by the Cayley step,
//! states eliminated (5.13)-(5.15), cost (5.9) (or the section-5.3 energy variant), box
//! bounds on the Cayley input, an O(N) adjoint gradient (the seed's O(N²) forward-sensitivity
//! gradient (5.16) is kept as the reference), and a projected L-BFGS solver (L-BFGS-B class)
//! whose initial inverse Hessian is the exact inverse Hessian of the problem linearised at the
//! reference, applied in O(N) by a Riccati recursion computed once per problem. That
//! preconditioner removes the ill-conditioning of long horizons (a chain of integrators), so a
//! warm-started solve typically takes one or two iterations. With
//! [`Settings::relinearize`] the preconditioner is instead rebuilt at each solve's warm start
//! with the exact (Newton) stage Hessians, reduced to the free inputs: quadratic convergence
//! and a bounded worst case, at the price of one rebuild per solve; with
//! [`Settings::relinearize_spread`] the rebuild is spread over several solves in the background
//! on problems whose free set cannot change (a model lagging the warm start by a few periods;
//! with [`Settings::spread_bounded`] also on bounded ones, realigned with the horizon when the
//! active set changes).
//!
//! [`Workspace::solve_tracking`] follows a moving reference instead ([`Tracking`]: the error
//! dynamics about a reference pose per stage, with the reference's own input as feed-forward;
//! reference preconditioner only, see `tracking.rs` and docs/trajectory.md).
//!
//! Roles (after OpEn): [`Problem`] holds the data, [`Workspace`] is allocated once per horizon
//! `N` and L-BFGS memory `M` (no heap, reused across solves for the warm start), and
//! [`Solver`] borrows both and returns a [`SolveReport`].
//!
//! ```
//! use fahex_core::nmpc::{Problem, Settings, ShiftFill, Solver, State, Workspace};
//! use fahex_core::{Matrix6, Vector6};
//! let i = Matrix6::identity();
//! let problem = Problem::new(0.1, 9.8, &i, &i, &i).unwrap();
//! let mut ws = Workspace::<20, 6>::new();
//! let state = State { psi: Vector6::new(1.0, 0.5, 0.0, 0.0, 0.0, 0.0), twist: Vector6::zeros() };
//! let report = Solver::new(&problem, &mut ws).solve(&state).unwrap();
//! assert!(report.cost.is_finite());
//! let u0 = ws.first_input();
//! ws.shift(&problem, ShiftFill::RepeatLast);
//! # let _ = u0;
//! ```

mod block;
mod convert;
mod lbfgs;
mod model;
mod precond;
mod problem;
mod settings;
mod solver;
mod tracking;

pub use convert::{command, pose_from_psi, state_from_pose, Command};
pub use lbfgs::SolveStatus;
pub use model::{model_step, Rollout, SensitivityScratch};
pub use precond::{ModelStore, NewtonModels, ReferenceOnly, TimeVarying};
pub use problem::{InputCost, Problem, State};
pub use settings::{Preset, Settings, UnknownPreset, SPREAD_SOLVES};
pub use solver::{GradientMethod, NewtonWorkspace, ShiftFill, SolveReport, Workspace};
pub use tracking::Tracking;

use crate::lie::LieError;

/// Errors of the NMPC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmpcError {
    /// The period is not a positive finite number.
    InvalidPeriod,
    /// The gravitational acceleration is not finite.
    InvalidGravity,
    /// The external acceleration is not finite.
    InvalidDisturbance,
    /// A weight is not finite, symmetric and positive semidefinite.
    InvalidWeight,
    /// A bound is NaN, `lower > upper`, or an empty infinite interval.
    InvalidBounds,
    /// The reference (or a given) attitude is not a rotation.
    InvalidReference,
    /// The initial state is not finite.
    NonFiniteState,
    /// An input is not finite.
    NonFiniteInput,
    /// A geometric map failed (half turn, singular step, non-finite result).
    Geometry(LieError),
    /// The settings rebuild the model along the iterate ([`Settings::relinearize`]) but the
    /// workspace holds the reference model only: use a [`NewtonWorkspace`].
    NeedsNewtonWorkspace,
    /// Tracking a moving reference ([`Workspace::solve_tracking`]) was asked for with settings
    /// it does not support: the relinearised models ([`Settings::relinearize`]) are built for
    /// the regulation problem only.
    TrackingUnsupported,
    /// The settings combine flags that mean nothing together ([`Settings::check`]).
    InvalidSettings,
}

impl core::fmt::Display for NmpcError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            NmpcError::InvalidPeriod => f.write_str("period must be positive and finite"),
            NmpcError::InvalidGravity => f.write_str("gravity must be finite"),
            NmpcError::InvalidDisturbance => f.write_str("external acceleration must be finite"),
            NmpcError::InvalidWeight => {
                f.write_str("weight must be finite, symmetric and positive semidefinite")
            }
            NmpcError::InvalidBounds => f.write_str("bounds must satisfy lower <= upper"),
            NmpcError::InvalidReference => f.write_str("attitude is not a rotation matrix"),
            NmpcError::NonFiniteState => f.write_str("state is not finite"),
            NmpcError::NonFiniteInput => f.write_str("input is not finite"),
            NmpcError::Geometry(e) => write!(f, "geometry: {e}"),
            NmpcError::NeedsNewtonWorkspace => {
                f.write_str("relinearised settings need a Newton workspace")
            }
            NmpcError::TrackingUnsupported => {
                f.write_str("tracking supports the reference preconditioner only")
            }
            NmpcError::InvalidSettings => {
                f.write_str("the solver settings combine meaningless flags")
            }
        }
    }
}

/// Borrows the problem and a workspace and solves (OpEn's optimizer role).
pub struct Solver<'a, const N: usize, const M: usize, S: ModelStore<N> = ReferenceOnly> {
    problem: &'a Problem,
    workspace: &'a mut Workspace<N, M, S>,
    settings: Settings,
}

impl<'a, const N: usize, const M: usize, S: ModelStore<N>> Solver<'a, N, M, S> {
    /// A solver with default [`Settings`].
    pub fn new(problem: &'a Problem, workspace: &'a mut Workspace<N, M, S>) -> Self {
        Solver {
            problem,
            workspace,
            settings: Settings::default(),
        }
    }

    /// Replace the settings.
    pub fn with_settings(mut self, settings: Settings) -> Self {
        self.settings = settings;
        self
    }

    /// The settings of `preset` ([`Preset::settings`]; its gradient is chosen by calling
    /// [`Self::solve`] or [`Self::solve_reference`]).
    pub fn with_preset(self, preset: Preset) -> Self {
        self.with_settings(preset.settings())
    }

    /// Solve from `state` (see [`Workspace::solve`]).
    pub fn solve(&mut self, state: &State) -> Result<SolveReport, NmpcError> {
        self.workspace
            .solve(self.problem, state, &self.settings, None)
    }

    /// Solve from `state`, calling `deadline` once per iteration; it returns `true` to stop
    /// (status [`SolveStatus::Deadline`]).
    pub fn solve_with_deadline(
        &mut self,
        state: &State,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<SolveReport, NmpcError> {
        self.workspace
            .solve(self.problem, state, &self.settings, Some(deadline))
    }

    /// As [`Self::solve`] with the seed's forward-sensitivity gradient in `scratch` (see
    /// [`Workspace::solve_reference`]).
    pub fn solve_reference(
        &mut self,
        state: &State,
        scratch: &mut SensitivityScratch<N>,
    ) -> Result<SolveReport, NmpcError> {
        self.workspace
            .solve_reference(self.problem, state, &self.settings, scratch, None)
    }

    /// Track the reference held in `tracking` from the error state `state` (see
    /// [`Workspace::solve_tracking`]).
    pub fn solve_tracking(
        &mut self,
        tracking: &mut Tracking<N>,
        state: &State,
    ) -> Result<SolveReport, NmpcError> {
        self.workspace
            .solve_tracking(self.problem, tracking, state, &self.settings, None)
    }

    /// As [`Self::solve_tracking`], calling `deadline` once per iteration.
    pub fn solve_tracking_with_deadline(
        &mut self,
        tracking: &mut Tracking<N>,
        state: &State,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<SolveReport, NmpcError> {
        self.workspace.solve_tracking(
            self.problem,
            tracking,
            state,
            &self.settings,
            Some(deadline),
        )
    }
}
