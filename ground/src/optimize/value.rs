//! The value of a design (section 5.3): the mean over a task's initial states of the NMPC's
//! converged open-loop optimal cost, with the energy cost of docs/design.md ("Section 5.3"):
//! `J = ½ Σ_{k=1..N} (‖ψ⊙_k‖² + ‖V⊙_k‖² + ‖u⊙_{k−1}‖²_M)`, `M = μ(ΓΓᵀ)⁻¹` with Γ (3.6) at
//! the centre of mass, on the raw Cayley input, inputs unconstrained, each solve cold-started
//! from the hover input `u_term⊙`.
//!
//! The solve is the NMPC's own (`fahex_core::nmpc`: its model, cost, adjoint gradient and
//! LQ-preconditioned L-BFGS) run to a tight tolerance; this module is the thin adapter that
//! (a) builds `M` from the structure, (b) starts every solve from the hover input (the NMPC's
//! own cold start for the raw-input cost is zero, its input reference), and (c) picks the
//! horizon `N`, a const generic there, from the supported list at run time. [`super::ocp`] is
//! an independent solver of the same problems (Gauss–Newton-preconditioned, dense) that the
//! tests compare against, and [`InnerSolver::GaussNewton`] selects it.

use std::sync::atomic::{AtomicBool, Ordering};

use fahex_core::alloc::{hover, AllocError};
use fahex_core::manipulability::gamma;
use fahex_core::model::Structure;
use fahex_core::nmpc::{NewtonWorkspace, Problem, Rollout, Settings, SolveStatus, State};
use fahex_core::{Matrix6, Vector3, Vector6};
use rayon::prelude::*;

use super::ocp::{self, OcpSettings};

/// Horizons `N` the evaluator is compiled for.
pub const SUPPORTED_HORIZONS: [usize; 9] = [1, 5, 10, 15, 20, 25, 30, 40, 50];

/// Settings of the inner optimal-control problems.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValueSettings {
    /// Horizon N (one of [`SUPPORTED_HORIZONS`]).
    pub horizon: usize,
    /// Sampling period T, s.
    pub period_s: f64,
    /// Input-weight scale μ (> 0).
    pub mu: f64,
    /// The optimal-control solver and its settings.
    pub solver: InnerSolver,
    /// With `Some(m)`, the fail-safe constraint: every single rotor loss must leave a
    /// zero-torque thrust of at least `m` times the weight (a static hover with margin), else
    /// the design is rejected.
    pub fail_safe_margin: Option<f64>,
}

impl ValueSettings {
    /// Horizon `n`, period `t`, weight scale `mu`, and the NMPC's solver with a tight
    /// tolerance (`‖∇J‖_∞ ≤ 1e-9`, at most 2000 iterations) so that costs compare across
    /// designs (to about 1e-13 relative).
    pub fn new(horizon: usize, period_s: f64, mu: f64) -> Self {
        ValueSettings {
            horizon,
            period_s,
            mu,
            solver: InnerSolver::Nmpc(Settings {
                tolerance: 1e-9,
                max_iterations: 2000,
                ..Settings::default()
            }),
            fail_safe_margin: None,
        }
    }
}

/// L-BFGS memory of the NMPC solves.
pub const LBFGS_MEMORY: usize = 10;

/// Which solver computes the optimal costs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InnerSolver {
    /// The NMPC's projected L-BFGS with its LQ preconditioner.
    Nmpc(Settings),
    /// The Gauss–Newton-preconditioned L-BFGS of [`super::ocp`].
    GaussNewton(OcpSettings),
}

/// Why a design has no value: the optimizer rejects it (treats it as `+∞`).
#[derive(Debug, Clone, PartialEq)]
pub enum Rejection {
    /// The rotors do not span all six wrench directions (B or ΓΓᵀ singular).
    NotFullyActuated,
    /// The level-hover thrusts leave the thrust limits (margin in N, negative).
    HoverInfeasible(f64),
    /// A single rotor loss leaves less zero-torque thrust than the fail-safe constraint asks
    /// for (that rotor, 1-6, and its margin over the weight).
    NotFailSafe {
        /// The rotor whose loss breaks the constraint, 1-6.
        rotor: usize,
        /// Its margin (largest zero-torque thrust of the others over the weight).
        margin: f64,
    },
    /// The structure or the weight is invalid.
    Invalid(String),
    /// An inner solve failed numerically.
    SolveFailed {
        /// 0-based initial state.
        state: usize,
    },
    /// The run was interrupted before the evaluation finished.
    Interrupted,
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejection::NotFullyActuated => f.write_str("not fully actuated"),
            Rejection::HoverInfeasible(m) => {
                write!(f, "hover infeasible (thrust margin {m:.4} N)")
            }
            Rejection::NotFailSafe { rotor, margin } => write!(
                f,
                "not fail-safe: losing rotor {rotor} leaves {margin:.3} x the weight"
            ),
            Rejection::Invalid(s) => write!(f, "invalid design: {s}"),
            Rejection::SolveFailed { state } => {
                write!(f, "optimal-control solve failed for initial state {state}")
            }
            Rejection::Interrupted => f.write_str("interrupted"),
        }
    }
}

/// Outcome of one optimal-control solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOutcome {
    /// Converged optimal cost.
    pub cost: f64,
    /// Solver status.
    pub status: SolveStatus,
    /// Quasi-Newton iterations.
    pub iterations: u32,
    /// Final projected-gradient norm.
    pub projected_gradient_norm: f64,
}

/// The value of one design.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignValue {
    /// Mean optimal cost over the initial states.
    pub mean: f64,
    /// Optimal cost per initial state.
    pub per_state: Vec<f64>,
    /// Inner solves that stopped on the iteration cap instead of the tolerance.
    pub not_converged: usize,
    /// Total quasi-Newton iterations.
    pub iterations: u64,
    /// Largest final projected-gradient norm.
    pub max_projected_gradient: f64,
    /// Hover thrust margin, N.
    pub hover_margin: f64,
    /// Smallest single-rotor-loss margin (zero-torque thrust of the other five over the
    /// weight, [`fahex_core::failure`]).
    pub rotor_loss_margin: f64,
}

/// The smallest single-rotor-loss margin of `s` and its rotor (1-6).
pub fn rotor_loss_margin(s: &Structure) -> Result<(usize, f64), Rejection> {
    let l = fahex_core::failure::rotor_losses(s)
        .ok_or_else(|| Rejection::Invalid("the weight is not positive".into()))?;
    Ok(l.iter()
        .map(|x| (x.rotor + 1, x.margin))
        .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a }))
}

/// The input weight `M = μ(ΓΓᵀ)⁻¹` with Γ at the centre of mass (Cholesky inverse,
/// symmetrised). Rejects structures whose ΓΓᵀ is singular.
pub fn input_weight(s: &Structure, mu: f64) -> Result<Matrix6<f64>, Rejection> {
    if !(mu > 0.0 && mu.is_finite()) {
        return Err(Rejection::Invalid("μ must be positive and finite".into()));
    }
    let g = gamma(s, &Vector3::zeros()).map_err(|e| Rejection::Invalid(e.to_string()))?;
    let ggt = g * g.transpose();
    let ggt = (ggt + ggt.transpose()) * 0.5;
    let inv = ggt.cholesky().ok_or(Rejection::NotFullyActuated)?.inverse();
    let m = (inv + inv.transpose()) * (0.5 * mu);
    if m.iter().all(|x| x.is_finite()) {
        Ok(m)
    } else {
        Err(Rejection::NotFullyActuated)
    }
}

/// The section-5.3 problem of one structure and its input weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignProblem {
    /// The NMPC problem.
    pub problem: Problem,
    /// Its input weight `M`.
    pub weight: Matrix6<f64>,
}

/// The section-5.3 problem of a structure: unit pose and twist weights, `M = μ(ΓΓᵀ)⁻¹` on the
/// raw Cayley input, no bounds, gravity from the structure.
pub fn problem(s: &Structure, settings: &ValueSettings) -> Result<DesignProblem, Rejection> {
    let m = input_weight(s, settings.mu)?;
    let i = Matrix6::identity();
    let problem = Problem::energy(settings.period_s, s.gravity, &i, &i, &m)
        .map_err(|e| Rejection::Invalid(e.to_string()))?;
    Ok(DesignProblem { problem, weight: m })
}

/// Hover feasibility: the level-hover thrusts lie within the limits (returns the margin, N).
pub fn hover_margin(s: &Structure) -> Result<f64, Rejection> {
    match hover(s) {
        Ok(h) if h.feasible() => Ok(h.margin),
        Ok(h) => Err(Rejection::HoverInfeasible(h.margin)),
        Err(AllocError::NotFullyActuated { .. }) => Err(Rejection::NotFullyActuated),
        Err(e) => Err(Rejection::Invalid(e.to_string())),
    }
}

/// One cold solve: inputs start at `u_term⊙`; returns the outcome and, when `trajectory` is
/// given, fills it with the predicted states `k = 0..=N` (the initial state first).
fn solve_cold<const N: usize>(
    problem: &DesignProblem,
    state: &State,
    solver: &InnerSolver,
    trajectory: Option<&mut Trajectory>,
) -> Option<SolveOutcome> {
    let hover = problem.problem.hover_input();
    let (outcome, u, rollout) = match solver {
        InnerSolver::Nmpc(settings) => {
            let mut ws = Box::new(NewtonWorkspace::<N, LBFGS_MEMORY>::new());
            ws.set_inputs(&[hover; N]);
            let r = ws.solve(&problem.problem, state, settings, None).ok()?;
            let u = *ws.inputs();
            let outcome = SolveOutcome {
                cost: r.cost,
                status: r.status,
                iterations: r.iterations,
                projected_gradient_norm: r.projected_gradient_norm,
            };
            if trajectory.is_none() {
                return Some(outcome);
            }
            let mut rollout = Box::new(Rollout::<N>::default());
            rollout.run(&problem.problem, state, &u)?;
            (outcome, u, rollout)
        }
        InnerSolver::GaussNewton(settings) => {
            let mut rollout = Box::new(Rollout::<N>::default());
            let mut u = [hover; N];
            let r = ocp::solve(
                &problem.problem,
                &problem.weight,
                state,
                &mut u,
                &mut rollout,
                settings,
            );
            let outcome = SolveOutcome {
                cost: r.cost,
                status: r.status,
                iterations: r.iterations,
                projected_gradient_norm: r.gradient_norm,
            };
            (outcome, u, rollout)
        }
    };
    if let Some(out) = trajectory {
        out.clear();
        out.push((*state, u.first().copied().unwrap_or_else(Vector6::zeros)));
        for k in 1..=N {
            let x = rollout.predicted(k)?;
            out.push((x, u.get(k).copied().unwrap_or_else(Vector6::zeros)));
        }
    }
    Some(outcome)
}

macro_rules! with_horizon {
    ($n:expr, $f:ident::<N>($($arg:expr),*)) => {
        match $n {
            1 => $f::<1>($($arg),*),
            5 => $f::<5>($($arg),*),
            10 => $f::<10>($($arg),*),
            15 => $f::<15>($($arg),*),
            20 => $f::<20>($($arg),*),
            25 => $f::<25>($($arg),*),
            30 => $f::<30>($($arg),*),
            40 => $f::<40>($($arg),*),
            50 => $f::<50>($($arg),*),
            _ => None,
        }
    };
}

/// One cold optimal-control solve from `state` (`None` for an unsupported horizon or a
/// rejected state).
pub fn solve(
    problem: &DesignProblem,
    state: &State,
    settings: &ValueSettings,
) -> Option<SolveOutcome> {
    with_horizon!(
        settings.horizon,
        solve_cold::<N>(problem, state, &settings.solver, None)
    )
}

/// An open-loop trajectory: `(state_k, u⊙_k)` for `k = 0..=N`.
pub type Trajectory = Vec<(State, Vector6<f64>)>;

/// One cold solve returning the open-loop optimal trajectory: `(state_k, u⊙_k)` for
/// `k = 0..=N` (the last input is zero: the horizon ends there).
pub fn optimal_trajectory(
    problem: &DesignProblem,
    state: &State,
    settings: &ValueSettings,
) -> Option<(SolveOutcome, Trajectory)> {
    let mut traj = Vec::new();
    let out = with_horizon!(
        settings.horizon,
        solve_cold::<N>(problem, state, &settings.solver, Some(&mut traj))
    )?;
    Some((out, traj))
}

/// Evaluates designs against one task's initial states.
#[derive(Debug, Clone)]
pub struct Evaluator {
    settings: ValueSettings,
    states: Vec<State>,
}

impl Evaluator {
    /// An evaluator for NMPC `states` (see [`crate::task::Task::nmpc_states`]). `None` when
    /// the horizon is not supported or there are no states.
    pub fn new(settings: ValueSettings, states: Vec<State>) -> Option<Self> {
        (SUPPORTED_HORIZONS.contains(&settings.horizon) && !states.is_empty())
            .then_some(Evaluator { settings, states })
    }

    /// The settings.
    pub fn settings(&self) -> &ValueSettings {
        &self.settings
    }

    /// The initial states.
    pub fn states(&self) -> &[State] {
        &self.states
    }

    /// The design value of `s`: hover feasibility first (infeasible designs are rejected), then
    /// one cold solve per initial state, in parallel. `stop` aborts early (the result is then
    /// [`Rejection::Interrupted`]).
    pub fn evaluate(&self, s: &Structure, stop: &AtomicBool) -> Result<DesignValue, Rejection> {
        let margin = hover_margin(s)?;
        let (rotor, loss) = rotor_loss_margin(s)?;
        if let Some(min) = self.settings.fail_safe_margin {
            if loss.is_nan() || loss < min {
                return Err(Rejection::NotFailSafe {
                    rotor,
                    margin: loss,
                });
            }
        }
        let p = problem(s, &self.settings)?;
        let outcomes: Vec<Option<SolveOutcome>> = self
            .states
            .par_iter()
            .map(|x| {
                if stop.load(Ordering::Relaxed) {
                    None
                } else {
                    solve(&p, x, &self.settings)
                }
            })
            .collect();
        if stop.load(Ordering::Relaxed) {
            return Err(Rejection::Interrupted);
        }
        let mut per_state = Vec::with_capacity(outcomes.len());
        let mut not_converged = 0;
        let mut iterations = 0u64;
        let mut max_pg = 0.0f64;
        for (i, o) in outcomes.iter().enumerate() {
            let o = o.ok_or(Rejection::SolveFailed { state: i })?;
            if o.status == SolveStatus::NumericalFailure || !o.cost.is_finite() {
                return Err(Rejection::SolveFailed { state: i });
            }
            if o.status != SolveStatus::Converged {
                not_converged += 1;
            }
            iterations += u64::from(o.iterations);
            max_pg = max_pg.max(o.projected_gradient_norm);
            per_state.push(o.cost);
        }
        let mean = per_state.iter().sum::<f64>() / per_state.len() as f64;
        Ok(DesignValue {
            mean,
            per_state,
            not_converged,
            iterations,
            max_projected_gradient: max_pg,
            hover_margin: margin,
            rotor_loss_margin: loss,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fahex_core::model::Vehicle;
    use fahex_core::nmpc::model_step;

    #[test]
    fn weight_inverts_gamma_gamma_t() {
        let v = Vehicle::table_3_2();
        let s = Structure::sctr(&v, 0.2, 0.4).unwrap();
        let g = gamma(&s, &Vector3::zeros()).unwrap();
        let m = input_weight(&s, 2.0).unwrap();
        assert!((m * g * g.transpose() - Matrix6::identity() * 2.0).amax() < 1e-9);
        // μ‖Γ⁻¹u‖² = uᵀMu: the cost is μ times the squared thrust norm.
        let u = Vector6::new(0.3, -0.2, 4.9, 1.0, -2.0, 0.5);
        let f = g.lu().solve(&u).unwrap();
        assert!(((m * u).dot(&u) - 2.0 * f.norm_squared()).abs() < 1e-9 * f.norm_squared());
    }

    #[test]
    fn untilted_rotors_are_rejected() {
        let v = Vehicle::table_3_2();
        let s = Structure::sctr(&v, 0.0, 0.0).unwrap();
        assert_eq!(hover_margin(&s), Err(Rejection::NotFullyActuated));
        let steep = Structure::pctr(&v, 1.3, 0.0).unwrap();
        assert!(matches!(
            hover_margin(&steep),
            Err(Rejection::HoverInfeasible(m)) if m < 0.0
        ));
    }

    #[test]
    fn raw_input_cost_makes_the_vehicle_sag_below_its_reference() {
        // At rest at the origin the hover input is an equilibrium of the model, but with the
        // raw-input cost it is not optimal: giving up some thrust saves more input cost than
        // the small drop costs in state, so the optimum ends below the origin and is cheaper
        // than hovering (N·½‖u_term⊙‖²_M).
        let v = Vehicle::table_3_2();
        let s = Structure::pctr(&v, 0.2, 0.1).unwrap();
        let set = ValueSettings::new(10, 1.0, 1.0);
        let p = problem(&s, &set).unwrap();
        let x0 = State::default();
        let h = p.problem.hover_input();
        let x1 = model_step(&p.problem, &x0, &h).unwrap();
        assert!(x1.psi.norm() < 1e-12 && x1.twist.norm() < 1e-12);
        let hover_cost = 10.0 * 0.5 * (p.weight * h).dot(&h);
        let (o, traj) = optimal_trajectory(&p, &x0, &set).unwrap();
        assert_eq!(o.status, SolveStatus::Converged);
        assert!(o.cost < hover_cost, "{} {}", o.cost, hover_cost);
        assert!(traj[10].0.psi[2] < -1e-3);
        assert!(traj
            .iter()
            .all(|(x, _)| x.psi[0].abs() < 1e-9 && x.psi[3].abs() < 1e-9));
    }

    #[test]
    fn trajectory_starts_at_the_state_and_its_cost_is_the_solve_cost() {
        let v = Vehicle::table_3_2();
        let s = Structure::sctr(&v, 0.05, 0.3).unwrap();
        let set = ValueSettings::new(5, 1.0, 1.0);
        let p = problem(&s, &set).unwrap();
        let x0 = crate::task::Task::transport().states[30]
            .nmpc_state(1.0)
            .unwrap();
        let (o, traj) = optimal_trajectory(&p, &x0, &set).unwrap();
        assert_eq!(traj.len(), 6);
        assert_eq!(traj[0].0, x0);
        // Re-simulate the inputs with the model and re-add the cost (5.9).
        let m = input_weight(&s, 1.0).unwrap();
        let mut x = x0;
        let mut j = 0.0;
        for k in 0..5 {
            let u = traj[k].1;
            x = model_step(&p.problem, &x, &u).unwrap();
            assert!((x.psi - traj[k + 1].0.psi).norm() < 1e-9);
            j += 0.5 * (x.psi.norm_squared() + x.twist.norm_squared() + (m * u).dot(&u));
        }
        assert!((j - o.cost).abs() < 1e-9 * j);
    }
}
