//! [`DdpgConfig`]: the hyper-parameters of (SPAC-)DDPG and their checks.

use crate::adam::AdamConfig;
use crate::critic::CriticInput;
use crate::noise::NoiseConfig;
use crate::{ModelError, Result};

use super::LrSchedule;

/// Hyper-parameters of (SPAC-)DDPG. Defaults are the paper's (section 5.2).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdpgConfig {
    /// What each side's critic sees: `local` (DDPG baseline), `state` or `state-and-actions` (SPAC).
    ///
    /// Set from the algorithm ([`crate::Algo::critic_input`]) by [`crate::new_trainer`]; never
    /// written to a config, and a config file that sets it is refused.
    #[serde(
        skip_serializing,
        deserialize_with = "crate::critic::refuse_critic_input"
    )]
    pub critic_input: CriticInput,
    /// Hidden layer sizes of the actor (paper: two layers of 64 relu units).
    pub actor_hidden: Vec<usize>,
    /// Hidden layer sizes of the critic.
    pub critic_hidden: Vec<usize>,
    /// Discount factor γ.
    pub gamma: f64,
    /// Soft-update rate τ of the target networks.
    pub tau: f64,
    /// Actor optimizer.
    pub actor_adam: AdamConfig,
    /// Critic optimizer.
    pub critic_adam: AdamConfig,
    /// Transitions per update (paper: 32).
    pub batch_size: usize,
    /// Replay buffer capacity, in environment steps.
    pub replay_capacity: usize,
    /// Environment steps collected (with exploration) before the first update.
    pub warmup_steps: u64,
    /// Updates of each side per environment step collected (0.25: one update per four steps).
    pub updates_per_step: f64,
    /// Exploration noise added to the actors' actions while collecting.
    pub noise: NoiseConfig,
    /// Learning-rate schedule of both optimizers (default: constant).
    pub lr_schedule: LrSchedule,
    /// Steps of the TD targets (1: the paper's one-step targets). With `n > 1` the critic
    /// regresses `Σ_{k<n} γ^k r_{t+k} + γ^n Q'(S_{t+n}, a'_{t+n})` ([`crate::nstep`]): a
    /// documented deviation, applied to every arm alike, that carries a sparse end-of-point
    /// reward back `n` steps per backup instead of one.
    pub n_step: usize,
    /// Threads one update may use, 1 or 2: with 2, batches of at least [`PARALLEL_ROWS`] rows
    /// compute the actor's step on a second thread while the critic's runs (same results).
    pub update_threads: usize,
    /// Time constant, in environment steps, of an exponential moving average of each actor's
    /// weights kept beside it ([`DdpgSide::average_actor`]; 0: none). Training is unchanged:
    /// the workers act with, and the league stores, the training actor; the average is the
    /// policy `spac train` also evaluates and saves (`policies/averaged-side<k>.safetensors`).
    /// In a zero-sum game the last iterate of gradient play can cycle while the average of the
    /// iterates settles (as averaged generators do in GAN training).
    pub average_actor_env_steps: u64,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        DdpgConfig {
            critic_input: CriticInput::StateAndActions,
            actor_hidden: vec![64, 64],
            critic_hidden: vec![64, 64],
            gamma: 0.99,
            tau: 0.01,
            actor_adam: AdamConfig::default(),
            critic_adam: AdamConfig::default(),
            batch_size: 32,
            replay_capacity: 1_000_000,
            warmup_steps: 1_000,
            updates_per_step: 0.25,
            noise: NoiseConfig::default(),
            lr_schedule: LrSchedule::default(),
            n_step: 1,
            update_threads: 2,
            average_actor_env_steps: 0,
        }
    }
}

impl DdpgConfig {
    /// The weight of the actor in the average after the side's `updates`-th update: the
    /// average's time constant in updates is `average_actor_env_steps × updates_per_step`, and
    /// until that many updates have been made it is the plain mean of all of them (`1/updates`;
    /// no bias towards the initial weights).
    pub fn average_rate(&self, updates: u64) -> f64 {
        let horizon = (self.average_actor_env_steps as f64 * self.updates_per_step).max(1.0);
        (1.0 / horizon).max(1.0 / updates.max(1) as f64)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(ModelError::Config(m));
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad(format!("gamma must be in [0, 1], got {}", self.gamma));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad(format!("tau must be in (0, 1], got {}", self.tau));
        }
        if self.replay_capacity == 0 {
            return bad("replay_capacity must be at least 1".into());
        }
        if !(self.updates_per_step.is_finite() && self.updates_per_step >= 0.0) {
            return bad(format!(
                "updates_per_step must be a finite number >= 0, got {}",
                self.updates_per_step
            ));
        }
        if !(1..=2).contains(&self.update_threads) {
            return bad(format!(
                "update_threads must be 1 or 2, got {}",
                self.update_threads
            ));
        }
        if self.batch_size == 0 {
            return bad("batch_size must be at least 1".into());
        }
        if !(1..=64).contains(&self.n_step) {
            return bad(format!("n_step must be in 1..=64, got {}", self.n_step));
        }
        let f = self.lr_schedule.end_factor;
        if !(f.is_finite() && f >= 0.0) {
            return bad(format!(
                "lr_schedule.end_factor must be a finite number >= 0, got {f}"
            ));
        }
        for (n, a) in [
            ("actor_adam", &self.actor_adam),
            ("critic_adam", &self.critic_adam),
        ] {
            if !(a.lr.is_finite() && a.lr >= 0.0) {
                return bad(format!("{n}.lr must be a finite number >= 0, got {}", a.lr));
            }
        }
        Ok(())
    }
}
