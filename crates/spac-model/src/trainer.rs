//! The learning core split for the actor-learner service.
//!
//! In the local loop one object acts and learns. Distributed, rollout workers act with policy
//! snapshots ([`crate::Behavior`]) and send what they saw as [`Transitions`] batches; the learner
//! feeds them to a [`Trainer`] and publishes new snapshots. [`crate::new_trainer`] builds one for
//! any [`crate::Algo`]; each family's impl lives with it (`ddpg::trainer`, `ppo::trainer`).
//!
//! On-policy data (the PPO family): a PPO batch is one complete rollout (exactly
//! [`crate::PpoConfig::rollout`] steps of the worker's environments), carries the sampling policy's
//! log-probabilities and means, and triggers one update of both sides. Because the ratio in the
//! PPO loss uses the recorded log-probabilities, a batch collected by a policy a version or
//! two old is still a valid (slightly off-policy) sample; how much lag is accepted is the
//! learner service's choice.

use std::path::Path;

use spac_core::{PolicySnapshot, PolicyVersion, Side, Transitions};
use spac_env::GameSpec;

use crate::algo::Algo;
use crate::selfplay::{LearnStats, SelfPlayLearner};
use crate::{ModelError, Result};

/// Checks a batch against the game and the learner, in O(1): its widths are `spec`'s, it holds
/// at least one step, every column has the length its shape says, and for an on-policy learner
/// (`rollout: Some(steps)`) it is one complete rollout carrying the actions' log-probabilities
/// and means (a deterministic learner ignores them). Values are not looked at: finiteness is
/// checked where a batch enters the process (decoding it). The learner service calls this at
/// its boundary; [`Trainer::ingest`] calls it too, for batches built by hand.
pub fn check_batch(spec: &GameSpec, b: &Transitions, rollout: Option<usize>) -> Result<()> {
    let s = &b.shape;
    if (s.players, s.obs_dim, s.action_dim, s.extra_dim)
        != (
            spec.players,
            spec.obs_dim,
            spec.action_dim,
            spec.extra_state_dim,
        )
    {
        return Err(ModelError::Batch(format!(
            "batch has {} players with obs {}, action {}, extra {}; {} has {} players with \
             obs {}, action {}, extra {}",
            s.players,
            s.obs_dim,
            s.action_dim,
            s.extra_dim,
            spec.name,
            spec.players,
            spec.obs_dim,
            spec.action_dim,
            spec.extra_state_dim
        )));
    }
    if s.rows() == 0 {
        return Err(ModelError::Batch("a batch needs at least one step".into()));
    }
    if let Some(n) = rollout {
        if s.steps != n {
            return Err(ModelError::Batch(format!(
                "on-policy batches must be one complete rollout of {n} steps, not {}",
                s.steps
            )));
        }
        if !b.is_stochastic() {
            return Err(ModelError::Batch(
                "on-policy batches must carry log_probs and means".into(),
            ));
        }
    }
    b.check_lengths().map_err(|e| ModelError::Batch(e.0))
}

/// What the learner service drives: a two-sided learner fed by worker segments.
pub trait Trainer: Send {
    /// The game.
    fn spec(&self) -> &GameSpec;
    /// The algorithm.
    fn algo(&self) -> Algo;
    /// Steps every batch must hold (`Some(rollout)` for the PPO family), `None` for any.
    fn segment_steps(&self) -> Option<usize>;
    /// Takes a worker's batch and trains when due.
    fn ingest(&mut self, batch: &Transitions) -> Result<Option<LearnStats>>;
    /// Replaces `loser`'s networks with copies of `winner`'s (optimizer state reset).
    fn replace(&mut self, winner: Side, loser: Side) -> Result<()>;
    /// `side`'s current actor as a snapshot labelled `version`.
    fn snapshot(&self, side: Side, version: PolicyVersion) -> Result<PolicySnapshot>;
    /// The moving average of `side`'s actor weights as a snapshot labelled `version`, when the
    /// learner keeps one (`average_actor_env_steps` of DDPG); `None` otherwise.
    fn averaged_snapshot(
        &self,
        side: Side,
        version: PolicyVersion,
    ) -> Result<Option<PolicySnapshot>> {
        let _ = (side, version);
        Ok(None)
    }
    /// Gradient steps applied to `side`.
    fn updates(&self, side: Side) -> u64;
    /// Environment steps ingested.
    fn env_steps(&self) -> u64;
    /// Writes the complete training state into `dir` (which exists and is empty).
    fn save(&self, dir: &Path) -> Result<()>;
    /// Restores a state written by [`Trainer::save`]; nothing changes on error.
    fn load(&mut self, dir: &Path) -> Result<()>;
    /// The same learner driven step by step by the local loop ([`crate::selfplay`]), as
    /// experiments do.
    fn learner(&mut self) -> &mut dyn SelfPlayLearner;
}

#[cfg(test)]
mod tests;
