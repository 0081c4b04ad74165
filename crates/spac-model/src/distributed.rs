//! The learning core split for the actor-learner service.
//!
//! In the local loop one object acts and learns. Distributed, rollout workers act with policy
//! snapshots ([`crate::Behavior`]) and send what they saw as [`Segment`]s; the learner feeds them
//! to a [`Trainer`] and publishes new snapshots. [`new_trainer`] builds one for any
//! [`crate::Algo`].
//!
//! On-policy data (the PPO family): a PPO segment is one complete rollout (exactly
//! [`crate::PpoConfig::rollout`] steps of the worker's environments), carries the sampling policy's
//! log-probabilities and means, and triggers one update of both sides. Because the ratio in the
//! PPO loss uses the recorded log-probabilities, a segment collected by a policy a version or
//! two old is still a valid (slightly off-policy) sample; how much lag is accepted is the
//! learner service's choice.

use std::path::Path;

use spac_core::{PolicySnapshot, PolicyVersion, Side, TensorFile};
use spac_env::{GameSpec, SIDES};

use crate::algo::{Algo, AlgoConfig};
use crate::checkpoint::{
    deterministic_snapshot, gaussian_snapshot, load_ddpg, load_ppo_side, save_ddpg, save_ppo_side,
};
use crate::ddpg::learner::DdpgLearner;
use crate::error::check_len;
use crate::ppo::rollout::Pending;
use crate::selfplay::{Experience, LearnStats, SelfPlayLearner};
use crate::{ModelError, PpoLearner, Result};

/// One worker batch as the learner sees it: `steps` consecutive steps of `envs` environments,
/// step-major; column layouts as in [`Experience`] with a leading `steps` axis.
#[derive(Debug, Clone, Copy)]
pub struct Segment<'a> {
    /// Steps in the segment.
    pub steps: usize,
    /// Environments per step.
    pub envs: usize,
    /// `[steps, envs, players, obs_dim]`.
    pub obs: &'a [f32],
    /// `[steps, envs, 2, extra_state_dim]`.
    pub extra: &'a [f32],
    /// `[steps, envs, players, action_dim]`, as taken (before clipping).
    pub actions: &'a [f32],
    /// `[steps, envs, players]`.
    pub rewards: &'a [f32],
    /// Like `obs`, after the step (final observations where an episode ended).
    pub next_obs: &'a [f32],
    /// Like `extra`, after the step.
    pub next_extra: &'a [f32],
    /// `[steps, envs]`.
    pub terminated: &'a [bool],
    /// `[steps, envs]`.
    pub truncated: &'a [bool],
    /// Stochastic policies: `[steps, envs, players]` log-probabilities of the actions.
    pub log_probs: &'a [f32],
    /// Stochastic policies: `[steps, envs, players, action_dim]` policy means.
    pub means: &'a [f32],
}

impl Segment<'_> {
    /// Checks every column's length against `spec`.
    pub fn check(&self, spec: &GameSpec, stochastic: bool) -> Result<()> {
        let rows = self.steps * self.envs;
        if rows == 0 {
            return Err(ModelError::Config(
                "a segment needs at least one step".into(),
            ));
        }
        let (p, od, ad, ed) = (
            spec.players,
            spec.obs_dim,
            spec.action_dim,
            spec.extra_state_dim,
        );
        check_len("segment observations", self.obs.len(), rows * p * od)?;
        check_len(
            "segment next observations",
            self.next_obs.len(),
            rows * p * od,
        )?;
        check_len("segment extra state", self.extra.len(), rows * SIDES * ed)?;
        check_len(
            "segment next extra",
            self.next_extra.len(),
            rows * SIDES * ed,
        )?;
        check_len("segment actions", self.actions.len(), rows * p * ad)?;
        check_len("segment rewards", self.rewards.len(), rows * p)?;
        check_len("segment terminated", self.terminated.len(), rows)?;
        check_len("segment truncated", self.truncated.len(), rows)?;
        if stochastic {
            check_len("segment log-probabilities", self.log_probs.len(), rows * p)?;
            check_len("segment means", self.means.len(), rows * p * ad)?;
        }
        Ok(())
    }

    /// Step `t` as an [`Experience`] of `envs` environments.
    fn step(&self, spec: &GameSpec, t: usize) -> Experience<'_> {
        let n = self.envs;
        let (o, e, a, r) = (
            n * spec.players * spec.obs_dim,
            n * SIDES * spec.extra_state_dim,
            n * spec.joint_action_dim(),
            n * spec.players,
        );
        Experience {
            obs: &self.obs[t * o..(t + 1) * o],
            extra: &self.extra[t * e..(t + 1) * e],
            actions: &self.actions[t * a..(t + 1) * a],
            rewards: &self.rewards[t * r..(t + 1) * r],
            next_obs: &self.next_obs[t * o..(t + 1) * o],
            next_extra: &self.next_extra[t * e..(t + 1) * e],
            terminated: &self.terminated[t * n..(t + 1) * n],
            truncated: &self.truncated[t * n..(t + 1) * n],
        }
    }
}

/// What the learner service drives: a two-sided learner fed by worker segments.
pub trait Trainer: Send {
    /// The game.
    fn spec(&self) -> &GameSpec;
    /// The algorithm.
    fn algo(&self) -> Algo;
    /// Steps every segment must hold (`Some(rollout)` for the PPO family), `None` for any.
    fn segment_steps(&self) -> Option<usize>;
    /// Takes a segment and trains when due.
    fn ingest(&mut self, seg: &Segment<'_>) -> Result<Option<LearnStats>>;
    /// Replaces `loser`'s networks with copies of `winner`'s (optimizer state reset).
    fn replace(&mut self, winner: Side, loser: Side) -> Result<()>;
    /// `side`'s current actor as a snapshot labelled `version`.
    fn snapshot(&self, side: usize, version: PolicyVersion) -> Result<PolicySnapshot>;
    /// Gradient steps applied to `side`.
    fn updates(&self, side: usize) -> u64;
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

/// A trainer for `algo` on `spec`, seeded from `seed`.
pub fn new_trainer(
    algo: Algo,
    spec: &GameSpec,
    cfg: &AlgoConfig,
    seed: u64,
) -> Result<Box<dyn Trainer>> {
    if algo.is_ppo() {
        let mut c = cfg.ppo.clone();
        c.critic_input = algo.critic_input();
        Ok(Box::new(PpoTrainer {
            algo,
            inner: PpoLearner::new(spec, c, seed)?,
        }))
    } else {
        let mut c = cfg.ddpg.clone();
        c.critic_input = algo.critic_input();
        Ok(Box::new(DdpgTrainer {
            algo,
            inner: DdpgLearner::new(spec, c, seed)?,
        }))
    }
}

struct DdpgTrainer {
    algo: Algo,
    inner: DdpgLearner,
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

    fn ingest(&mut self, seg: &Segment<'_>) -> Result<Option<LearnStats>> {
        seg.check(self.inner.spec(), false)?;
        // Off-policy: the segment's steps go to the replay buffer, each environment one n-step
        // stream; the streams end with the segment (the next segment may come from another
        // worker), so what waits for its n-step return is flushed with a shorter horizon.
        let spec = self.inner.spec();
        let (od, ed, ad, np) = Experience::widths(spec);
        let e = seg.envs;
        for s in 0..seg.steps {
            let rows = s * e..(s + 1) * e;
            let exp = Experience {
                obs: &seg.obs[rows.start * od..rows.end * od],
                extra: &seg.extra[rows.start * ed..rows.end * ed],
                actions: &seg.actions[rows.start * ad..rows.end * ad],
                rewards: &seg.rewards[rows.start * np..rows.end * np],
                next_obs: &seg.next_obs[rows.start * od..rows.end * od],
                next_extra: &seg.next_extra[rows.start * ed..rows.end * ed],
                terminated: &seg.terminated[rows.clone()],
                truncated: &seg.truncated[rows],
            };
            if let Err(err) = self.inner.store(&exp, 0) {
                // Keep what was good; nothing of this segment may wait into the next one.
                self.inner.flush()?;
                return Err(err);
            }
        }
        self.inner.flush()?;
        self.inner.train(seg.steps * e)
    }

    fn replace(&mut self, winner: Side, loser: Side) -> Result<()> {
        self.inner.replace(winner, loser)
    }

    fn snapshot(&self, side: usize, version: PolicyVersion) -> Result<PolicySnapshot> {
        let d = self.inner.ddpg();
        deterministic_snapshot(d.spec().name, &d.side(side).actor, version)
    }

    fn updates(&self, side: usize) -> u64 {
        self.inner.ddpg().side(side).updates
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

struct PpoTrainer {
    algo: Algo,
    inner: PpoLearner,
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

    fn ingest(&mut self, seg: &Segment<'_>) -> Result<Option<LearnStats>> {
        let spec = SelfPlayLearner::spec(&self.inner).clone();
        seg.check(&spec, true)?;
        let rollout = self.inner.config().rollout;
        if seg.steps != rollout {
            return Err(ModelError::Config(format!(
                "a PPO segment must be one complete rollout of {rollout} steps, not {}",
                seg.steps
            )));
        }
        self.inner.clear_rollout();
        store_segment(&mut self.inner, &spec, seg)
    }

    fn replace(&mut self, winner: Side, loser: Side) -> Result<()> {
        self.inner.replace(winner, loser)
    }

    fn snapshot(&self, side: usize, version: PolicyVersion) -> Result<PolicySnapshot> {
        let s = self.inner.side(side)?;
        gaussian_snapshot(
            SelfPlayLearner::spec(&self.inner).name,
            &s.actor,
            &s.log_std,
            version,
        )
    }

    fn updates(&self, side: usize) -> u64 {
        self.inner.side(side).map(|s| s.updates).unwrap_or(0)
    }

    fn env_steps(&self) -> u64 {
        self.inner.steps()
    }

    fn save(&self, dir: &Path) -> Result<()> {
        for side in 0..SIDES {
            save_ppo_side(&self.inner, side)?.save(&dir.join(format!("side{side}.safetensors")))?;
        }
        Ok(())
    }

    fn load(&mut self, dir: &Path) -> Result<()> {
        let files = (0..SIDES)
            .map(|side| {
                let p = dir.join(format!("side{side}.safetensors"));
                Ok((TensorFile::load(&p)?, p.display().to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        for (side, (f, p)) in files.iter().enumerate() {
            load_ppo_side(&mut self.inner, side, f, p)?;
        }
        Ok(())
    }

    fn learner(&mut self) -> &mut dyn SelfPlayLearner {
        &mut self.inner
    }
}

/// Stores every step of `seg` in `ppo`'s rollout, rebuilding what an exploring `act` would have
/// remembered from the segment's columns; the last stored step's update report is returned.
fn store_segment(
    ppo: &mut PpoLearner,
    spec: &GameSpec,
    seg: &Segment<'_>,
) -> Result<Option<LearnStats>> {
    let (od, ad, k, n) = (
        spec.obs_dim,
        spec.action_dim,
        spec.players_per_side,
        seg.envs,
    );
    let mut last = None;
    for t in 0..seg.steps {
        let exp = seg.step(spec, t);
        let mut p = Pending {
            envs: n,
            ..Pending::default()
        };
        let base = t * n * spec.players;
        for side in 0..SIDES {
            for e in 0..n {
                let p0 = e * spec.players + side * k;
                let g = base + p0;
                p.side_obs[side].extend_from_slice(&exp.obs[p0 * od..(p0 + k) * od]);
                p.actions[side].extend_from_slice(&exp.actions[p0 * ad..(p0 + k) * ad]);
                p.mu[side].extend_from_slice(&seg.means[g * ad..(g + k) * ad]);
                p.logp[side].extend_from_slice(&seg.log_probs[g..g + k]);
            }
        }
        last = ppo.store(&p, &exp)?;
    }
    Ok(last)
}

#[cfg(test)]
mod tests;
