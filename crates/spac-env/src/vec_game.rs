//! [`VecGame`]: N independent game instances stepped together, with automatic reset,
//! writing into caller-provided flat buffers. This is what rollout workers run.

use crate::error::check_len;
use crate::{EpisodeSummary, Events, Game, GameError, GameSpec, SIDES, derive_seed};

/// Mutable views of the flat buffers one [`VecGame::step`] writes. Row-major layouts:
///
/// | buffer | shape |
/// |---|---|
/// | `obs`, `final_obs` | `[envs, players, obs_dim]` |
/// | `state`, `final_state` | `[envs, SIDES, state_dim]` (row `s` is `S` as side `s` sees it) |
/// | `rewards` | `[envs, players]` |
/// | `terminated`, `truncated`, `events` | `[envs]` |
///
/// After a step, `obs` and `state` describe the *next* observation: for an environment whose
/// episode just ended that is the first observation of its new episode, and the last observation
/// of the ended episode is in `final_obs` / `final_state` (rows of other environments are left
/// as they were). Use `final_state` to bootstrap truncated episodes.
#[derive(Debug)]
pub struct VecStep<'a> {
    /// Observations after the step (post-reset where an episode ended).
    pub obs: &'a mut [f32],
    /// Comprehensive states after the step, one per side.
    pub state: &'a mut [f32],
    /// Rewards of the step.
    pub rewards: &'a mut [f32],
    /// The environment's episode reached a terminal state at this step.
    pub terminated: &'a mut [bool],
    /// The environment's episode hit its step limit at this step.
    pub truncated: &'a mut [bool],
    /// Last observations of episodes that ended at this step.
    pub final_obs: &'a mut [f32],
    /// Last comprehensive states of episodes that ended at this step.
    pub final_state: &'a mut [f32],
    /// Events of the step, per environment.
    pub events: &'a mut [Events],
}

/// Owned flat buffers sized for a [`VecGame`]; [`VecBuffers::view`] lends them to `step`.
#[derive(Debug, Clone, Default)]
pub struct VecBuffers {
    /// See [`VecStep::obs`].
    pub obs: Vec<f32>,
    /// See [`VecStep::state`].
    pub state: Vec<f32>,
    /// See [`VecStep::rewards`].
    pub rewards: Vec<f32>,
    /// See [`VecStep::terminated`].
    pub terminated: Vec<bool>,
    /// See [`VecStep::truncated`].
    pub truncated: Vec<bool>,
    /// See [`VecStep::final_obs`].
    pub final_obs: Vec<f32>,
    /// See [`VecStep::final_state`].
    pub final_state: Vec<f32>,
    /// See [`VecStep::events`].
    pub events: Vec<Events>,
}

impl VecBuffers {
    /// Zeroed buffers for `envs` instances of a game with `spec`.
    pub fn new(spec: &GameSpec, envs: usize) -> Self {
        let obs = envs * spec.players * spec.obs_dim;
        let state = envs * SIDES * spec.state_dim();
        VecBuffers {
            obs: vec![0.0; obs],
            state: vec![0.0; state],
            rewards: vec![0.0; envs * spec.players],
            terminated: vec![false; envs],
            truncated: vec![false; envs],
            final_obs: vec![0.0; obs],
            final_state: vec![0.0; state],
            events: vec![Events::default(); envs],
        }
    }

    /// What followed the last step, for learning: `obs` and `state`, except that rows of
    /// environments whose episode ended take the final observation / state of that episode.
    /// Output layouts as [`VecBuffers::obs`] and [`VecBuffers::state`].
    pub fn next_into(&self, next_obs: &mut [f32], next_state: &mut [f32]) {
        next_obs.copy_from_slice(&self.obs);
        next_state.copy_from_slice(&self.state);
        let envs = self.terminated.len().max(1);
        let (od, sd) = (self.obs.len() / envs, self.state.len() / envs);
        for i in 0..self.terminated.len() {
            if self.terminated[i] || self.truncated[i] {
                next_obs[i * od..(i + 1) * od]
                    .copy_from_slice(&self.final_obs[i * od..(i + 1) * od]);
                next_state[i * sd..(i + 1) * sd]
                    .copy_from_slice(&self.final_state[i * sd..(i + 1) * sd]);
            }
        }
    }

    /// Borrows every buffer for one step.
    pub fn view(&mut self) -> VecStep<'_> {
        VecStep {
            obs: &mut self.obs,
            state: &mut self.state,
            rewards: &mut self.rewards,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            final_obs: &mut self.final_obs,
            final_state: &mut self.final_state,
            events: &mut self.events,
        }
    }
}

/// An episode that ended during the last [`VecGame::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FinishedEpisode {
    /// Which environment it ran in.
    pub env: usize,
    /// Its index among that environment's episodes (0 for the first).
    pub episode: u64,
    /// Returns, length and events.
    pub summary: EpisodeSummary,
}

/// N independent instances of one game, stepped together with automatic reset.
///
/// Episode `e` of environment `i` starts from `reset(derive_seed(seed, i, e))`, so a run is
/// reproducible from its seed and the actions fed to it.
pub struct VecGame {
    envs: Vec<Box<dyn Game>>,
    spec: GameSpec,
    seed: u64,
    episodes: Vec<u64>,
    returns: Vec<f32>,
    episode_events: Vec<Events>,
    finished: Vec<FinishedEpisode>,
    /// Coefficient of potential-based reward shaping (0: none).
    shaping: f32,
    /// `shaping * Φ` of every player in the current state, `[envs, players]`.
    potentials: Vec<f32>,
}

impl std::fmt::Debug for VecGame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VecGame")
            .field("game", &self.spec.name)
            .field("envs", &self.envs.len())
            .field("seed", &self.seed)
            .finish()
    }
}

impl VecGame {
    /// `envs` instances made by `make`, all reset from `seed`. `envs` must be at least 1.
    pub fn new(envs: usize, seed: u64, mut make: impl FnMut() -> Box<dyn Game>) -> Self {
        assert!(envs > 0, "a VecGame needs at least one environment");
        let mut games: Vec<Box<dyn Game>> = (0..envs).map(|_| make()).collect();
        let spec = games[0].spec().clone();
        for (i, g) in games.iter_mut().enumerate() {
            g.reset(derive_seed(seed, i as u64, 0));
        }
        VecGame {
            envs: games,
            returns: vec![0.0; envs * spec.players],
            spec,
            seed,
            episodes: vec![0; envs],
            episode_events: vec![Events::default(); envs],
            finished: Vec::with_capacity(envs),
            shaping: 0.0,
            potentials: Vec::new(),
        }
    }

    /// Adds potential-based reward shaping (Ng, Harada and Russell, 1999) to the rewards that
    /// [`VecGame::step`] writes: player `p` gets `c (Φ_p(s') - Φ_p(s))` on top of the game's
    /// reward, with `Φ` the game's [`Game::potential`], `c = coef`, and `Φ(s') = 0` when the
    /// episode terminates. Over an episode the shaping sums to `-c Φ_p(s_0)` (plus `c Φ_p(s_T)`
    /// when truncated), so it adds intermediate signal without changing which policies are
    /// optimal (exactly so for γ = 1). Episode summaries ([`VecGame::finished`]), and with them
    /// match results and the league, keep the game's own rewards. `coef` 0 turns it off; a
    /// negative or non-finite `coef` is refused.
    pub fn with_shaping(mut self, coef: f32) -> Result<Self, GameError> {
        if !(coef.is_finite() && coef >= 0.0) {
            return Err(GameError::Config {
                game: self.spec.name.clone(),
                message: format!("shaping must be a finite number >= 0, got {coef}"),
            });
        }
        self.shaping = coef;
        self.potentials = vec![0.0; self.len() * self.spec.players];
        let np = self.spec.players;
        for (g, phis) in self.envs.iter().zip(self.potentials.chunks_exact_mut(np)) {
            scaled_potentials(&**g, coef, phis);
        }
        Ok(self)
    }

    /// The shaping coefficient (0: none).
    pub fn shaping(&self) -> f32 {
        self.shaping
    }

    /// The game's spec.
    pub fn spec(&self) -> &GameSpec {
        &self.spec
    }

    /// Number of instances.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false: a `VecGame` has at least one instance.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The instances, e.g. to render one of them.
    pub fn envs(&self) -> &[Box<dyn Game>] {
        &self.envs
    }

    /// Episodes that ended during the last [`VecGame::step`].
    pub fn finished(&self) -> &[FinishedEpisode] {
        &self.finished
    }

    /// Writes the current observations (`[envs, players, obs_dim]`) and comprehensive states
    /// (`[envs, SIDES, state_dim]`), e.g. before the first step.
    pub fn observe(&self, obs: &mut [f32], state: &mut [f32]) -> Result<(), GameError> {
        let (od, sd) = (self.obs_row(), self.state_row());
        check_len("obs", obs.len(), self.len() * od)?;
        check_len("state", state.len(), self.len() * sd)?;
        for (i, g) in self.envs.iter().enumerate() {
            write_obs(
                &**g,
                &self.spec,
                &mut obs[i * od..(i + 1) * od],
                &mut state[i * sd..(i + 1) * sd],
            );
        }
        Ok(())
    }

    /// Steps every instance with `actions` (`[envs, players, action_dim]`), resetting the ones
    /// whose episode ends. All actions are validated before any instance moves: on error nothing
    /// has changed.
    pub fn step(&mut self, actions: &[f32], out: VecStep<'_>) -> Result<(), GameError> {
        let n = self.len();
        let spec = &self.spec;
        let (od, sd, ad, np) = (
            self.obs_row(),
            self.state_row(),
            spec.joint_action_dim(),
            spec.players,
        );
        check_len("actions", actions.len(), n * ad)?;
        check_len("obs", out.obs.len(), n * od)?;
        check_len("final_obs", out.final_obs.len(), n * od)?;
        check_len("state", out.state.len(), n * sd)?;
        check_len("final_state", out.final_state.len(), n * sd)?;
        check_len("rewards", out.rewards.len(), n * np)?;
        check_len("terminated", out.terminated.len(), n)?;
        check_len("truncated", out.truncated.len(), n)?;
        check_len("events", out.events.len(), n)?;
        for (i, a) in actions.chunks_exact(ad).enumerate() {
            spec.check_actions(a).map_err(|e| e.in_env(i, np))?;
        }
        self.finished.clear();
        for (i, g) in self.envs.iter_mut().enumerate() {
            let rewards = &mut out.rewards[i * np..(i + 1) * np];
            let info = g.step_into(&actions[i * ad..(i + 1) * ad], rewards)?;
            for (ret, r) in self.returns[i * np..(i + 1) * np]
                .iter_mut()
                .zip(rewards.iter())
            {
                *ret += r;
            }
            if self.shaping > 0.0 {
                let phis = &mut self.potentials[i * np..(i + 1) * np];
                for (p, (r, phi)) in rewards.iter_mut().zip(phis.iter_mut()).enumerate() {
                    let next = if info.status.terminated {
                        0.0
                    } else {
                        self.shaping * g.potential(p)
                    };
                    *r += next - *phi;
                    *phi = next;
                }
            }
            self.episode_events[i] += info.events;
            out.events[i] = info.events;
            out.terminated[i] = info.status.terminated;
            out.truncated[i] = info.status.truncated;
            let (obs, state) = (
                &mut out.obs[i * od..(i + 1) * od],
                &mut out.state[i * sd..(i + 1) * sd],
            );
            if info.status.done() {
                write_obs(
                    &**g,
                    spec,
                    &mut out.final_obs[i * od..(i + 1) * od],
                    &mut out.final_state[i * sd..(i + 1) * sd],
                );
                let mut summary = EpisodeSummary {
                    length: g.elapsed(),
                    events: std::mem::take(&mut self.episode_events[i]),
                    terminated: info.status.terminated,
                    ..EpisodeSummary::default()
                };
                let rets = &mut self.returns[i * np..(i + 1) * np];
                for s in 0..SIDES {
                    let ps = spec.players_of(s);
                    summary.returns[s] = rets[ps.clone()].iter().sum::<f32>() / ps.len() as f32;
                }
                rets.fill(0.0);
                self.finished.push(FinishedEpisode {
                    env: i,
                    episode: self.episodes[i],
                    summary,
                });
                self.episodes[i] += 1;
                g.try_reset(derive_seed(self.seed, i as u64, self.episodes[i]))?;
                if self.shaping > 0.0 {
                    scaled_potentials(
                        &**g,
                        self.shaping,
                        &mut self.potentials[i * np..(i + 1) * np],
                    );
                }
            }
            write_obs(&**g, spec, obs, state);
        }
        Ok(())
    }

    fn obs_row(&self) -> usize {
        self.spec.players * self.spec.obs_dim
    }

    fn state_row(&self) -> usize {
        SIDES * self.spec.state_dim()
    }
}

/// `coef * Φ_p` of every player `p` of `g` into `out`.
fn scaled_potentials(g: &dyn Game, coef: f32, out: &mut [f32]) {
    for (p, phi) in out.iter_mut().enumerate() {
        *phi = coef * g.potential(p);
    }
}

/// Writes observations, then assembles each side's comprehensive state from them (the same
/// layout as [`Game::state`], without observing every player three times).
fn write_obs(g: &dyn Game, spec: &GameSpec, obs: &mut [f32], state: &mut [f32]) {
    g.observe_all(obs);
    let (sd, d, k) = (spec.state_dim(), spec.obs_dim, spec.players_per_side);
    let side_block = k * d;
    for s in 0..SIDES {
        let row = &mut state[s * sd..(s + 1) * sd];
        let (own, other) = (s * side_block, (1 - s) * side_block);
        row[..side_block].copy_from_slice(&obs[own..own + side_block]);
        row[side_block..2 * side_block].copy_from_slice(&obs[other..other + side_block]);
        g.extra_state(s, &mut row[2 * side_block..]);
    }
}

#[cfg(test)]
mod tests;
