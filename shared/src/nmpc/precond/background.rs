//! The Newton model built over several solves in the background
//! ([`super::super::Settings::relinearize_spread`]).

use nalgebra::Vector6;

use super::super::model::Rollout;
use super::super::problem::Problem;
use super::{block, LqPreconditioner, Sweep};

/// A Newton model built over several solves ([`super::super::Settings::relinearize_spread`]): the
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
