//! [`Collector`]: the one stepping path of self-play. A [`VecGame`] with its buffers, stepped
//! by whatever chooses the actions, each step offered as an [`Experience`] (the columns every
//! learner and every worker batch are built from) with the episodes it finished.
//!
//! The local loop ([`crate::SelfPlay`]: the learner acts and records), the rollout worker (a
//! [`crate::Behavior`] acts, the step is appended to a transition batch) and the tests that
//! compare the two all step through it, so the sequence act → step → next observations (the
//! final ones where an episode ended) → each side's extra state exists once.

use spac_env::{FinishedEpisode, GameDef, GameSpec, Progress, SIDES, VecBuffers, VecEnv};

use crate::{ModelError, Result};

pub use spac_core::Experience;
use spac_core::{BatchShape, RowWidths};

/// The shape of `steps` steps of `envs` environments of the game `spec`: its
/// [`BatchShape::row_widths`] are every column's widths (the one definition, for batches, the
/// collector's steps and the replay buffer's entries).
pub fn batch_shape(spec: &GameSpec, steps: usize, envs: usize) -> BatchShape {
    BatchShape {
        steps,
        envs,
        players: spec.players,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        extra_dim: spec.extra_state_dim,
    }
}

/// Values per environment of each of a step's columns.
pub(crate) fn widths(spec: &GameSpec) -> RowWidths {
    batch_shape(spec, 1, 1).row_widths()
}

/// What one [`Collector::step`] produced: the step's columns and the episodes it finished
/// (in environment order; their environments have been reset).
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// The step's experience.
    pub experience: Experience<'a>,
    /// Episodes that ended at this step.
    pub finished: &'a [FinishedEpisode],
}

/// A [`VecEnv`] and every buffer of its stepping loop, allocated once.
pub struct Collector {
    vg: Box<dyn VecEnv>,
    spec: GameSpec,
    buf: VecBuffers,
    obs: Vec<f32>,
    extra: Vec<f32>,
    next_obs: Vec<f32>,
    next_state: Vec<f32>,
    next_extra: Vec<f32>,
    actions: Vec<f32>,
    /// Whether the last step's new observations are still to be moved into `obs`.
    stepped: bool,
    env_steps: u64,
    restarts: u64,
}

impl Collector {
    /// `envs` instances of `game` seeded from `seed`, training rewards shaped by `shaping`
    /// ([`spac_env::VecGame::with_shaping`]; 0: none), observed once.
    pub fn new(
        game: impl Into<GameDef>,
        envs: usize,
        seed: u64,
        shaping: f32,
    ) -> Result<Collector> {
        if envs == 0 {
            return Err(ModelError::Config("envs must be at least 1".into()));
        }
        let vg = game
            .into()
            .vec_env(envs, seed, shaping)
            .map_err(|e| ModelError::Config(e.to_string()))?;
        let spec = vg.spec().clone();
        let w = widths(&spec);
        let mut obs = vec![0.0; envs * w.obs];
        let mut state = vec![0.0; envs * SIDES * spec.state_dim()];
        vg.observe(&mut obs, &mut state)?;
        let extra_len = envs * w.extra;
        let mut c = Collector {
            buf: VecBuffers::new(&spec, envs),
            extra: vec![0.0; extra_len],
            next_obs: vec![0.0; obs.len()],
            next_state: vec![0.0; state.len()],
            next_extra: vec![0.0; extra_len],
            actions: vec![0.0; envs * w.actions],
            obs,
            vg,
            spec,
            stepped: false,
            env_steps: 0,
            restarts: 0,
        };
        extract(&c.spec, &state, &mut c.extra);
        Ok(c)
    }

    /// The game's shapes.
    pub fn spec(&self) -> &GameSpec {
        &self.spec
    }

    /// Environments stepped together.
    pub fn envs(&self) -> usize {
        self.vg.len()
    }

    /// Environment steps played (summed over environments).
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Times the environments were lost and started again ([`Progress::Restarted`]): the
    /// episodes in progress then were dropped, with no transition of the failed step.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// One step of every environment: `act` writes the actions (`[envs, players,
    /// action_dim]`) for the observations (`[envs, players, obs_dim]`); the game steps; the
    /// result is borrowed until the next call. When the environments are lost and started
    /// again ([`Progress::Restarted`]), the new episodes' first observations are acted on
    /// afresh (`act` is called again): a step returned is always a whole one.
    pub fn step(
        &mut self,
        mut act: impl FnMut(&[f32], &mut [f32]) -> Result<()>,
    ) -> Result<Step<'_>> {
        if self.stepped {
            // Where an episode ended, the buffers already hold the next episode's start.
            self.obs.copy_from_slice(&self.buf.obs);
            extract(&self.spec, &self.buf.state, &mut self.extra);
            self.stepped = false;
        }
        loop {
            act(&self.obs, &mut self.actions)?;
            match self.vg.step(&self.actions, self.buf.view())? {
                Progress::Stepped => break,
                Progress::Restarted => {
                    self.restarts += 1;
                    self.vg.observe(&mut self.obs, &mut self.next_state)?;
                    extract(&self.spec, &self.next_state, &mut self.extra);
                }
            }
        }
        // next_obs / next_extra: the final observation where an episode ended.
        self.buf.next_into(&mut self.next_obs, &mut self.next_state);
        extract(&self.spec, &self.next_state, &mut self.next_extra);
        self.stepped = true;
        self.env_steps += self.vg.len() as u64;
        Ok(Step {
            experience: Experience {
                obs: &self.obs,
                extra: &self.extra,
                actions: &self.actions,
                rewards: &self.buf.rewards,
                next_obs: &self.next_obs,
                next_extra: &self.next_extra,
                terminated: &self.buf.terminated,
                truncated: &self.buf.truncated,
            },
            finished: self.vg.finished(),
        })
    }
}

/// Each side's extra state columns (the tail of its state row).
fn extract(spec: &GameSpec, state: &[f32], out: &mut [f32]) {
    let (sd, e) = (spec.state_dim(), spec.extra_state_dim);
    if e == 0 {
        return;
    }
    for (row, o) in state.chunks_exact(sd).zip(out.chunks_exact_mut(e)) {
        o.copy_from_slice(&row[sd - e..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spac_env::GameKind;

    #[test]
    fn steps_carry_the_final_observation_and_the_next_episode_starts_from_the_reset() {
        // Push episodes last 25 steps: the 25th step ends both environments' first episode.
        let mut c = Collector::new(GameKind::Push, 2, 7, 0.0).unwrap();
        let spec = c.spec().clone();
        let (od, e) = (spec.players * spec.obs_dim, SIDES * spec.extra_state_dim);
        let mut prev_next = Vec::new();
        for t in 0..26 {
            let s = c.step(|_, a| {
                a.fill(0.5);
                Ok(())
            });
            let s = s.unwrap();
            let x = s.experience;
            assert_eq!((x.obs.len(), x.extra.len()), (2 * od, 2 * e));
            if t > 0 && t != 25 {
                // Within an episode, a step starts where the previous one ended.
                assert_eq!(x.obs, &prev_next[..], "step {t}");
            }
            if t == 24 {
                assert_eq!(s.finished.len(), 2);
                assert!(x.truncated.iter().chain(x.terminated).any(|d| *d));
            } else {
                assert!(s.finished.is_empty(), "step {t}");
            }
            if t == 25 {
                // The step after an episode's end starts from the reset, not its final state.
                assert_ne!(x.obs, &prev_next[..]);
            }
            prev_next = x.next_obs.to_vec();
        }
        assert_eq!(c.env_steps(), 52);
        assert!(Collector::new(GameKind::Push, 0, 7, 0.0).is_err());
    }
}
