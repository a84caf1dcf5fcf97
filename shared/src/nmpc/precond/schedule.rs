//! The preconditioner over one L-BFGS run: the model in use, rebuilt at the iterate (the
//! Newton model) at the first iteration and once more when an input it removed is free again,
//! or, for a model built in the background, realigned once with the horizon when the free set
//! has moved; the Schur-complement update for inputs turned active before every direction.

use nalgebra::Vector6;

use super::{LqPreconditioner, ModelStore};
use crate::nmpc::lbfgs::Preconditioner;
use crate::nmpc::model::Rollout;
use crate::nmpc::problem::Problem;

/// An objective whose last costed point the model can be rebuilt at.
pub(crate) trait Linearization<const N: usize> {
    /// The problem and the rollout at the last costed point; `None` when the objective has no
    /// model to rebuild (the reference gains only).
    fn linearization(&self) -> Option<(&Problem, &Rollout<N>)>;
}

/// One run's use of the Riccati gains `lq`.
pub(crate) struct ModelSchedule<'a, const N: usize, S: ModelStore<N>> {
    lq: &'a mut LqPreconditioner<N, S>,
    /// Rebuild the model at the iterate ([`crate::nmpc::Settings::relinearize`]).
    relinearize: bool,
    /// Realign a model this run does not rebuild when the free set no longer matches it.
    realign: bool,
    /// Rebuilds in this run.
    rebuilds: u32,
    /// Whether the model was realigned in this run.
    realigned: bool,
}

impl<'a, const N: usize, S: ModelStore<N>> ModelSchedule<'a, N, S> {
    /// The gains `lq` for a run that rebuilds them (`relinearize`) or realigns them (`realign`).
    pub(crate) fn new(
        lq: &'a mut LqPreconditioner<N, S>,
        relinearize: bool,
        realign: bool,
    ) -> Self {
        ModelSchedule {
            lq,
            relinearize,
            realign,
            rebuilds: 0,
            realigned: false,
        }
    }
}

/// The Newton model along `rollout`, else Gauss–Newton, else the reference gains.
fn relinearize<const N: usize, S: ModelStore<N>>(
    p: &Problem,
    rollout: &Rollout<N>,
    lq: &mut LqPreconditioner<N, S>,
    free: &[Vector6<f64>; N],
) -> bool {
    lq.rebuild_at(p, rollout, free, true) || lq.rebuild_at(p, rollout, free, false) || lq.ensure(p)
}

impl<const N: usize, S: ModelStore<N>, O: Linearization<N>> Preconditioner<N, O>
    for ModelSchedule<'_, N, S>
{
    fn update(
        &mut self,
        obj: &mut O,
        free: &[Vector6<f64>; N],
        iteration: u32,
        scratch: &mut [Vector6<f64>; N],
    ) -> bool {
        // The Newton model is built at the first iteration, and once more when an input it
        // removed (active then) has become free, which its gains only scale diagonally.
        let rebuild = self.relinearize
            && (iteration == 0 || (self.rebuilds < 2 && self.lq.excludes_free(free)));
        if rebuild {
            self.rebuilds += 1;
            let Some((p, rollout)) = obj.linearization() else {
                return false;
            };
            if !relinearize(p, rollout, self.lq, free) {
                return false;
            }
        }
        if self.realign && !self.realigned && self.lq.mask_differs(free) {
            self.realigned = true;
            if !self.lq.realign(free) {
                return false;
            }
        }
        // A relinearised model follows the free set.
        self.lq.prepare(free, scratch);
        true
    }

    #[inline(always)]
    fn apply(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        scratch: &mut [Vector6<f64>; N],
    ) {
        self.lq.apply(free, x, scratch);
    }
}
