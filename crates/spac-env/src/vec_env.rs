//! [`VecEnv`]: N environments stepped together, whatever steps them — a [`crate::VecGame`] of
//! instances in this process, or an outside environment that steps all of its instances in one
//! message. Rollout workers and the local loop step through it.

use crate::{FinishedEpisode, GameError, GameSpec, VecGame, VecStep};

/// What a [`VecEnv::step`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Every environment stepped; the output buffers hold the step.
    Stepped,
    /// The environments were lost and started again (an outside environment's server went
    /// away and came back): every episode in progress is gone, nothing of the step was played,
    /// and [`VecEnv::observe`] gives the new episodes' first observations.
    Restarted,
}

/// N environments of one game stepped together with automatic reset, writing into flat
/// buffers laid out as [`VecStep`] describes.
pub trait VecEnv: Send {
    /// The game's spec (every environment's).
    fn spec(&self) -> &GameSpec;

    /// Number of environments.
    fn len(&self) -> usize;

    /// Always false: there is at least one environment.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Writes the current observations and comprehensive states (before the first step, and
    /// after a [`Progress::Restarted`]).
    fn observe(&self, obs: &mut [f32], state: &mut [f32]) -> Result<(), GameError>;

    /// Steps every environment with `actions` (`[envs, players, action_dim]`, clipped to
    /// [-1, 1]). On error nothing the caller can see has changed.
    fn step(&mut self, actions: &[f32], out: VecStep<'_>) -> Result<Progress, GameError>;

    /// Episodes that ended during the last step.
    fn finished(&self) -> &[FinishedEpisode];
}

impl VecEnv for VecGame {
    fn spec(&self) -> &GameSpec {
        VecGame::spec(self)
    }

    fn len(&self) -> usize {
        VecGame::len(self)
    }

    fn observe(&self, obs: &mut [f32], state: &mut [f32]) -> Result<(), GameError> {
        VecGame::observe(self, obs, state)
    }

    fn step(&mut self, actions: &[f32], out: VecStep<'_>) -> Result<Progress, GameError> {
        VecGame::step(self, actions, out).map(|()| Progress::Stepped)
    }

    fn finished(&self) -> &[FinishedEpisode] {
        VecGame::finished(self)
    }
}
