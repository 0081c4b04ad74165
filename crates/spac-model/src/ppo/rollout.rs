//! The on-policy rollout: what PPO keeps of each step until the next update.
//!
//! Per side, rows are `(environment, player of the side)` pairs, `R = envs * players_per_side`
//! of them per step, stored step-major (`[T, R, ...]`), the layout [`super::gae`] expects.
//! Rows of a step where the side was played by a frozen opponent (an opponent pool's game) are
//! stored like the others, so GAE runs over every row, and marked in [`SideRollout::learn`]: they
//! take no part in the side's losses nor in its advantage normalisation.

/// One side's columns of the rollout.
#[derive(Debug, Default, Clone)]
pub(crate) struct SideRollout {
    /// Actor inputs `o_p`, `[T, R, obs_dim]`.
    pub(crate) obs: Vec<f32>,
    /// Sampled (unclipped) actions, `[T, R, action_dim]`.
    pub(crate) actions: Vec<f32>,
    /// Means of the sampling policy, `[T, R, action_dim]`.
    pub(crate) mu: Vec<f32>,
    /// Log-probabilities of the samples under the sampling policy, `[T, R]`.
    pub(crate) logp: Vec<f32>,
    /// Value-critic inputs at the step's observation, `[T, R, v_input_dim]`.
    pub(crate) x: Vec<f32>,
    /// Value-critic inputs at the observation after the step where GAE needs it (truncation,
    /// last step of the rollout), zeros elsewhere; `[T, R, v_input_dim]`.
    pub(crate) x_boot: Vec<f32>,
    /// Rewards, `[T, R]`.
    pub(crate) rewards: Vec<f32>,
    /// Episode terminated at the step, `[T, R]`.
    pub(crate) terminated: Vec<bool>,
    /// Episode truncated at the step, `[T, R]`.
    pub(crate) truncated: Vec<bool>,
    /// The side learns from the row (false where a frozen opponent played it), `[T, R]`.
    pub(crate) learn: Vec<bool>,
}

impl SideRollout {
    fn clear(&mut self) {
        self.obs.clear();
        self.actions.clear();
        self.mu.clear();
        self.logp.clear();
        self.x.clear();
        self.x_boot.clear();
        self.rewards.clear();
        self.terminated.clear();
        self.truncated.clear();
        self.learn.clear();
    }
}

/// Both sides' rollouts and their length.
#[derive(Debug, Default, Clone)]
pub(crate) struct Rollout {
    /// Side 0 and side 1.
    pub(crate) sides: [SideRollout; 2],
    /// Environments per step (fixed from the first stored step until the buffer is cleared).
    pub(crate) envs: usize,
    /// Steps stored.
    pub(crate) steps: usize,
}

impl Rollout {
    /// Forgets every stored step.
    pub(crate) fn clear(&mut self) {
        for s in &mut self.sides {
            s.clear();
        }
        self.envs = 0;
        self.steps = 0;
    }
}

/// What an exploring `act` sampled, waiting for the matching `record`: in the layout of the
/// experience it will be recorded with (player-major per environment), as a worker's batch
/// carries it.
#[derive(Debug, Default, Clone)]
pub(crate) struct Pending {
    /// The observations acted on, `[envs, players, obs_dim]`.
    pub(crate) obs: Vec<f32>,
    /// Log-probabilities of the samples, `[envs, players]`.
    pub(crate) logp: Vec<f32>,
    /// Policy means, `[envs, players, action_dim]`.
    pub(crate) mu: Vec<f32>,
}
