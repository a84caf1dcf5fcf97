//! The Cayley-map NMPC of the core as a [`Controller`]: error pose relative to the reference,
//! warm start by shifting the previous solution, solve with the deadline, first input `u⊙₀`
//! mapped back to the physical acceleration by the inverse of (5.11), (5.12).
//!
//! A moving reference ([`Motion`]) is tracked: its poses at the horizon's stages set the
//! core's [`Tracking`] reference and the solve is the tracking one (error dynamics about the
//! moving reference, its model-inverse feed-forward; docs/trajectory.md). The problem keeps
//! the reference attitude it had when tracking began (it shapes only the preconditioner).
//! The Newton solvers do not track: with them a moving reference is regulated to pose by pose.

use fahex_core::nmpc::{
    command, state_from_pose, GradientMethod, ModelStore, NmpcError, Problem, ReferenceOnly,
    Settings, ShiftFill, SolveReport, SolveStatus, Solver, TimeVarying, Tracking, Workspace,
};
use nalgebra::{Matrix3, Matrix6, Vector6};

use crate::config::{ControllerConfig, ControllerKind, FirmwareConfig, SolverKind};
use crate::control::{
    error_pose, AnalyticController, ControlError, ControlOutput, ControlState, Controller,
    SolveInfo, SolveOutcome,
};

/// L-BFGS memory of the firmware's solver.
pub const LBFGS_MEMORY: usize = 6;

/// The NMPC with horizon `N`, L-BFGS memory `M` and the workspace's model storage `S`
/// ([`ReferenceOnly`] for the flight solver, [`TimeVarying`] for the Newton ones).
pub struct NmpcController<const N: usize, const M: usize, S: ModelStore<N> = ReferenceOnly> {
    base: Problem,
    problem: Problem,
    r_ref: Matrix3<f64>,
    settings: Settings,
    workspace: Box<Workspace<N, M, S>>,
    tracking: Box<Tracking<N>>,
    /// The last solve was a tracking one (its warm start is not a regulation's).
    tracking_mode: bool,
    warm: bool,
    period_s: f64,
}

fn diag(d: &[f64; 6]) -> Matrix6<f64> {
    Matrix6::from_diagonal(&Vector6::from_row_slice(d))
}

/// The NMPC problem of the controller section: period, weights and input bounds, about the
/// identity reference attitude, with gravity `gravity` (m/s²). `FirmwareConfig::validate`
/// builds it too, so a configuration that validates always builds.
pub fn problem_of(c: &ControllerConfig, gravity: f64) -> Result<Problem, NmpcError> {
    Problem::new(
        c.period_s,
        gravity,
        &diag(&c.q_pose),
        &diag(&c.q_twist),
        &diag(&c.q_input),
    )?
    .with_bounds(
        &Vector6::from_row_slice(&c.input_lower),
        &Vector6::from_row_slice(&c.input_upper),
    )
}

impl<const N: usize, const M: usize, S: ModelStore<N>> NmpcController<N, M, S> {
    /// From the controller section and gravity (m/s²). A Newton solver needs the
    /// [`TimeVarying`] storage; the seed-faithful preset (forward-sensitivity gradient) is not
    /// flown ([`NmpcError::InvalidSettings`]).
    pub fn new(c: &ControllerConfig, gravity: f64) -> Result<Self, NmpcError> {
        if c.solver.relinearizes() && !S::RELINEARIZES {
            return Err(NmpcError::NeedsNewtonWorkspace);
        }
        if c.solver.gradient() != GradientMethod::Adjoint {
            return Err(NmpcError::InvalidSettings);
        }
        let base = problem_of(c, gravity)?;
        let settings = Settings {
            tolerance: c.tolerance,
            max_iterations: c.max_iterations,
            ..c.solver.settings()
        };
        Ok(Self {
            base,
            problem: base,
            r_ref: Matrix3::identity(),
            settings,
            workspace: Box::new(Workspace::new()),
            tracking: Box::new(Tracking::new()),
            tracking_mode: false,
            warm: false,
            period_s: c.period_s,
        })
    }

    /// The workspace (inputs and predictions of the last solve).
    pub fn workspace(&self) -> &Workspace<N, M, S> {
        &self.workspace
    }
}

impl<const N: usize, const M: usize, S: ModelStore<N>> Controller for NmpcController<N, M, S> {
    fn compute(
        &mut self,
        state: &ControlState,
        deadline: &mut dyn FnMut() -> bool,
    ) -> Result<ControlOutput, ControlError> {
        if !(state.pose.is_finite() && state.reference.is_finite()) {
            return Err(ControlError::InvalidState);
        }
        // The estimated external acceleration enters the prediction beside gravity (a
        // constant-time update; the cached linear-quadratic models are keyed without it).
        self.problem
            .set_external_acceleration(&state.disturbance)
            .map_err(|_| ControlError::InvalidState)?;
        let track = state.motion.is_moving() && !self.settings.relinearize;
        if track != self.tracking_mode {
            self.tracking_mode = track;
            self.workspace.reset();
            self.warm = false;
        }
        if !track && state.reference.rot != self.r_ref {
            self.problem = self
                .base
                .with_reference_attitude(&state.reference.rot)
                .and_then(|p| p.with_external_acceleration(&state.disturbance))
                .map_err(|_| ControlError::InvalidState)?;
            self.r_ref = state.reference.rot;
            self.workspace.reset();
            self.warm = false;
        }
        let stage0 = if track {
            let t = self.period_s;
            let motion = state.motion;
            self.tracking
                .set_poses(t, |k| {
                    motion.pose_after(k as f64 * t).unwrap_or(state.reference)
                })
                .map_err(|_| ControlError::InvalidState)?;
            self.tracking.reference_pose(0).unwrap_or(state.reference)
        } else {
            state.reference
        };
        let e = error_pose(&ControlState {
            reference: stage0,
            ..*state
        });
        let x0 =
            state_from_pose(&e.rot, &e.pos, &state.twist, self.period_s).map_err(
                |err| match err {
                    NmpcError::Geometry(_) => ControlError::Singular,
                    _ => ControlError::InvalidState,
                },
            )?;
        if self.warm {
            self.workspace.shift(&self.problem, ShiftFill::RepeatLast);
        }
        let mut solver =
            Solver::new(&self.problem, &mut *self.workspace).with_settings(self.settings);
        let report: Result<SolveReport, NmpcError> = if track {
            solver.solve_tracking_with_deadline(&mut self.tracking, &x0, deadline)
        } else {
            solver.solve_with_deadline(&x0, deadline)
        };
        let report = report.map_err(|_| {
            self.workspace.reset();
            self.warm = false;
            ControlError::InvalidState
        })?;
        self.warm = true;
        let outcome = match report.status {
            SolveStatus::Converged => SolveOutcome::Converged,
            SolveStatus::MaxIterations => SolveOutcome::MaxIterations,
            SolveStatus::Deadline => SolveOutcome::Deadline,
            SolveStatus::NumericalFailure => {
                self.workspace.reset();
                self.warm = false;
                return Err(ControlError::SolverFailed);
            }
        };
        let u0 = self.workspace.first_input();
        let cmd = command(&x0.twist, self.period_s, &u0).map_err(|_| ControlError::NonFinite)?;
        Ok(ControlOutput {
            accel: cmd.accel,
            info: SolveInfo {
                outcome,
                iterations: report.iterations,
                cost: report.cost,
            },
        })
    }

    fn reset(&mut self) {
        self.workspace.reset();
        self.warm = false;
    }

    /// New weights and bounds (the period, the solver and the horizon stay): the problem is
    /// rebuilt about the identity and re-aligned with the reference attitude at the next
    /// solve; nothing is allocated.
    fn retune(&mut self, c: &ControllerConfig) -> Result<(), ControlError> {
        let base = problem_of(c, self.base.gravity()).map_err(|_| ControlError::InvalidState)?;
        self.base = base;
        self.problem = base;
        self.r_ref = Matrix3::identity();
        self.workspace.reset();
        self.warm = false;
        Ok(())
    }

    fn name(&self) -> &'static str {
        "nmpc"
    }
}

/// The nominal controller the configuration asks for (NMPC with its horizon, or the
/// analytic law). Errors name the offending field.
pub fn build_controller(
    cfg: &FirmwareConfig,
) -> Result<Box<dyn Controller + Send>, crate::config::ConfigError> {
    use crate::config::ConfigError;
    let c = &cfg.controller;
    let g = cfg.vehicle.gravity_m_s2;
    let err =
        |e: NmpcError| ConfigError::new("controller", format!("the NMPC cannot be built: {e}"));
    if c.kind == ControllerKind::Nmpc && c.solver == SolverKind::SeedFaithful {
        return Err(ConfigError::new(
            "controller.solver",
            "seed-faithful is the ground's reference method; fly flight, newton or newton-spread",
        ));
    }
    // The flight solver's workspace holds the reference model only; the Newton solvers' also
    // the relinearised ones.
    macro_rules! nmpc {
        ($n:literal) => {
            if !c.solver.relinearizes() {
                Box::new(NmpcController::<$n, LBFGS_MEMORY>::new(c, g).map_err(err)?)
            } else {
                Box::new(
                    NmpcController::<$n, LBFGS_MEMORY, TimeVarying<$n>>::new(c, g).map_err(err)?,
                )
            }
        };
    }
    Ok(match c.kind {
        ControllerKind::Analytic => Box::new(AnalyticController::from_config(cfg, c.period_s)?),
        ControllerKind::Nmpc => match c.horizon {
            10 => nmpc!(10),
            20 => nmpc!(20),
            30 => nmpc!(30),
            40 => nmpc!(40),
            _ => {
                return Err(ConfigError::new(
                    "controller.horizon",
                    "must be one of 10, 20, 30, 40",
                ))
            }
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Motion;
    use fahex_core::lie::{rot_z, Se3};
    use nalgebra::Vector3;

    #[test]
    fn hover_at_the_reference_and_pull_back_within_bounds() {
        let cfg = FirmwareConfig::default();
        let mut c = NmpcController::<20, LBFGS_MEMORY>::new(&cfg.controller, 9.8).unwrap();
        let reference = Se3::new(rot_z(0.2), Vector3::new(0.0, 0.0, 0.8));
        let st = ControlState::at_rest(reference);
        let out = c.compute(&st, &mut || false).unwrap();
        assert!(
            (out.accel - Vector6::new(0.0, 0.0, 9.8, 0.0, 0.0, 0.0)).norm() < 1e-3,
            "{}",
            out.accel
        );
        // 2 m off along y: the horizontal acceleration saturates at about 1 m/s² (u⊙ ≤ 0.5).
        let st = ControlState {
            pose: Se3::new(Matrix3::identity(), Vector3::new(0.0, 2.0, 0.8)),
            reference: Se3::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 0.8)),
            twist: Vector6::zeros(),
            disturbance: Vector3::zeros(),
            motion: Motion::Still,
        };
        let out = c.compute(&st, &mut || false).unwrap();
        assert!(
            out.accel[1] < -0.9 && out.accel[1] >= -1.0 - 1e-9,
            "{}",
            out.accel
        );
        // A deadline that is already spent still returns a finite, feasible input.
        c.reset();
        let out = c.compute(&st, &mut || true).unwrap();
        assert!(out.accel.iter().all(|x| x.is_finite()));
        assert!(out.accel[1].abs() <= 1.0 + 1e-9);
    }

    /// The three solver configurations fly the same loop: from 2 m off along y and a yaw error,
    /// with the default bounds (the horizontal input saturating; `newton-spread` then rebuilds
    /// at every solve) and without bounds (the rebuild spread), twenty periods with the model as
    /// plant give the same commands to the tolerance, and the relinearised ones never iterate
    /// more than the L-BFGS one in its worst period.
    #[test]
    fn the_solver_configurations_command_the_same_accelerations() {
        for bounded in [true, false] {
            same_accelerations(bounded);
        }
    }

    fn same_accelerations(bounded: bool) {
        let reference = Se3::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 0.8));
        let mut runs = [(SolverKind::Flight, [Vector6::zeros(); 20], 0u32); 3];
        for (i, solver) in [
            SolverKind::Flight,
            SolverKind::Newton,
            SolverKind::NewtonSpread,
        ]
        .into_iter()
        .enumerate()
        {
            let mut cfg = FirmwareConfig::default();
            cfg.controller.solver = solver;
            cfg.controller.max_iterations = 1000;
            if !bounded {
                cfg.controller.input_lower = [f64::NEG_INFINITY; 6];
                cfg.controller.input_upper = [f64::INFINITY; 6];
            }
            let mut c =
                NmpcController::<20, LBFGS_MEMORY, TimeVarying<20>>::new(&cfg.controller, 9.8)
                    .unwrap();
            let period = cfg.controller.period_s;
            let mut pose = Se3::new(rot_z(0.4), Vector3::new(0.0, 2.0, 0.8));
            let mut twist = Vector6::zeros();
            runs[i].0 = solver;
            for k in 0..20 {
                let st = ControlState {
                    pose,
                    twist,
                    reference,
                    disturbance: Vector3::zeros(),
                    motion: Motion::Still,
                };
                let out = c.compute(&st, &mut || false).unwrap();
                assert_eq!(
                    out.info.outcome,
                    SolveOutcome::Converged,
                    "{solver:?} period {k} (bounded: {bounded})"
                );
                runs[i].1[k] = out.accel;
                if k > 0 {
                    runs[i].2 = runs[i].2.max(out.info.iterations);
                }
                // The model as plant: the predicted error pose one period on, back in the world
                // (the reference attitude is the identity).
                let next = c.workspace().predicted(1).unwrap();
                let (rot, pos) = fahex_core::nmpc::pose_from_psi(&next.psi);
                pose = Se3::new(rot, pos + reference.pos);
                twist = fahex_core::lie::twist::physical_twist(&next.twist, period);
            }
        }
        for (solver, accel, iterations) in &runs[1..] {
            for (k, (a, a0)) in accel.iter().zip(&runs[0].1).enumerate() {
                let d = (a - a0).norm();
                assert!(d < 1e-4, "{solver:?} period {k} (bounded: {bounded}): {d}");
            }
            assert!(
                *iterations <= runs[0].2,
                "{solver:?} (bounded: {bounded}): {iterations} > {}",
                runs[0].2
            );
        }
    }

    #[test]
    fn half_turn_error_is_refused_not_nan() {
        let cfg = FirmwareConfig::default();
        let mut c = NmpcController::<10, LBFGS_MEMORY>::new(&cfg.controller, 9.8).unwrap();
        let st = ControlState {
            pose: Se3::new(rot_z(core::f64::consts::PI), Vector3::zeros()),
            reference: Se3::identity(),
            twist: Vector6::zeros(),
            disturbance: Vector3::zeros(),
            motion: Motion::Still,
        };
        assert_eq!(c.compute(&st, &mut || false), Err(ControlError::Singular));
    }

    #[test]
    fn builds_each_supported_horizon() {
        for n in crate::config::SUPPORTED_HORIZONS {
            let mut cfg = FirmwareConfig::default();
            cfg.controller.horizon = n;
            assert_eq!(build_controller(&cfg).unwrap().name(), "nmpc");
        }
        let mut cfg = FirmwareConfig::default();
        cfg.controller.kind = ControllerKind::Analytic;
        assert_eq!(build_controller(&cfg).unwrap().name(), "analytic");
        // The ground's reference preset is refused by the field that names it.
        let mut cfg = FirmwareConfig::default();
        cfg.controller.solver = SolverKind::SeedFaithful;
        let e = build_controller(&cfg).err().unwrap();
        assert_eq!(e.field, "controller.solver", "{e}");
    }
}
