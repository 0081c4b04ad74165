//! [`Trainer`] for the DDPG family: worker batches go to the replay buffer (one n-step stream
//! per environment, flushed at the segment's end), then the learner trains at its replay ratio.
//! Rows played against a frozen opponent keep their frozen side and the frozen players' next
//! actions in the replay buffer ([`crate::replay::Frozen`]): only the other side learns from them.

use std::path::Path;

use spac_core::{PolicySnapshot, PolicyVersion, Side, Transitions};
use spac_env::GameSpec;

use crate::Result;
use crate::algo::Algo;
use crate::checkpoint::deterministic_snapshot;
use crate::ddpg::learner::DdpgLearner;
use crate::ddpg::save::{load_ddpg, save_ddpg};
use crate::selfplay::{LearnStats, SelfPlayLearner};
use crate::trainer::{Trainer, check_batch};

/// A [`DdpgLearner`] fed by worker batches.
pub(crate) struct DdpgTrainer {
    pub(crate) algo: Algo,
    pub(crate) inner: DdpgLearner,
}

impl Trainer for DdpgTrainer {
    fn spec(&self) -> &GameSpec {
        self.inner.spec()
    }

    fn algo(&self) -> Algo {
        self.algo
    }

    fn segment_steps(&self) -> Option<usize> {
        None
    }

    fn ingest(&mut self, batch: &Transitions) -> Result<Option<LearnStats>> {
        check_batch(self.inner.spec(), batch, None)?;
        // Off-policy: the batch's steps go to the replay buffer, each environment one n-step
        // stream; the streams end with the batch (the next batch may come from another worker),
        // so what waits for its n-step return is flushed with a shorter horizon.
        for t in 0..batch.shape.steps {
            if let Err(err) = self.inner.store(&batch.step(t), batch.step_frozen(t), 0) {
                // Keep what was good; nothing of this batch may wait into the next one.
                self.inner.flush()?;
                return Err(err);
            }
        }
        self.inner.flush()?;
        self.inner.train(batch.shape.rows())
    }

    fn replace(&mut self, winner: Side, loser: Side) -> Result<()> {
        self.inner.replace(winner, loser)
    }

    fn snapshot(&self, side: Side, version: PolicyVersion) -> Result<PolicySnapshot> {
        let d = self.inner.ddpg();
        deterministic_snapshot(&d.spec().name, &d.side(side.index()).actor, version)
    }

    fn averaged_snapshot(
        &self,
        side: Side,
        version: PolicyVersion,
    ) -> Result<Option<PolicySnapshot>> {
        let d = self.inner.ddpg();
        d.side(side.index())
            .average_actor
            .as_ref()
            .map(|avg| deterministic_snapshot(&d.spec().name, avg, version))
            .transpose()
    }

    fn updates(&self, side: Side) -> u64 {
        self.inner.ddpg().side(side.index()).updates
    }

    fn env_steps(&self) -> u64 {
        self.inner.steps()
    }

    fn save(&self, dir: &Path) -> Result<()> {
        save_ddpg(self.inner.ddpg(), dir)
    }

    fn load(&mut self, dir: &Path) -> Result<()> {
        load_ddpg(self.inner.ddpg_mut(), dir)
    }

    fn learner(&mut self) -> &mut dyn SelfPlayLearner {
        &mut self.inner
    }
}
