//! [`Trainer`] for the PPO family: a batch is one complete rollout; storing it triggers the
//! update of both sides. Rows where a side was played by a frozen opponent do not train that
//! side ([`crate::ppo::learner`]).

use std::path::Path;

use spac_core::{PolicySnapshot, PolicyVersion, Side, Transitions};
use spac_env::GameSpec;

use crate::Result;
use crate::algo::Algo;
use crate::checkpoint::gaussian_snapshot;
use crate::ppo::learner::PpoLearner;
use crate::ppo::save::{load_ppo, save_ppo};
use crate::selfplay::{LearnStats, SelfPlayLearner};
use crate::trainer::{Trainer, check_batch};

/// A [`PpoLearner`] fed by worker rollouts.
pub(crate) struct PpoTrainer {
    pub(crate) algo: Algo,
    pub(crate) inner: PpoLearner,
}

impl Trainer for PpoTrainer {
    fn spec(&self) -> &GameSpec {
        SelfPlayLearner::spec(&self.inner)
    }

    fn algo(&self) -> Algo {
        self.algo
    }

    fn segment_steps(&self) -> Option<usize> {
        Some(self.inner.config().rollout)
    }

    fn ingest(&mut self, batch: &Transitions) -> Result<Option<LearnStats>> {
        let spec = SelfPlayLearner::spec(&self.inner).clone();
        check_batch(&spec, batch, Some(self.inner.config().rollout))?;
        self.inner.clear_rollout();
        store_rollout(&mut self.inner, batch)
    }

    fn replace(&mut self, winner: Side, loser: Side) -> Result<()> {
        self.inner.replace(winner, loser)
    }

    fn snapshot(&self, side: Side, version: PolicyVersion) -> Result<PolicySnapshot> {
        let s = self.inner.side(side.index())?;
        gaussian_snapshot(
            &SelfPlayLearner::spec(&self.inner).name,
            &s.actor,
            &s.log_std,
            version,
        )
    }

    fn updates(&self, side: Side) -> u64 {
        self.inner.side(side.index()).map_or(0, |s| s.updates)
    }

    fn env_steps(&self) -> u64 {
        self.inner.steps()
    }

    fn save(&self, dir: &Path) -> Result<()> {
        save_ppo(&self.inner, dir)
    }

    fn load(&mut self, dir: &Path) -> Result<()> {
        load_ppo(&mut self.inner, dir)
    }

    fn learner(&mut self) -> &mut dyn SelfPlayLearner {
        &mut self.inner
    }
}

/// Stores every step of `batch` in `ppo`'s rollout (the batch carries what an exploring `act`
/// would have remembered, in the same layout, and the opponent-pool columns of games against
/// frozen opponents); the last stored step's update report is returned.
pub(crate) fn store_rollout(
    ppo: &mut PpoLearner,
    batch: &Transitions,
) -> Result<Option<LearnStats>> {
    let mut last = None;
    for t in 0..batch.shape.steps {
        let (logp, mu) = batch.step_policy(t);
        last = ppo.store(&batch.step(t), logp, mu, batch.step_frozen(t))?;
    }
    Ok(last)
}
