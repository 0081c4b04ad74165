//! The [`Game`] trait every two-sided game implements, and its [`GameSpec`].

use crate::{Events, GameError, Scene};

/// The number of sides in every game: side 0 and side 1.
pub const SIDES: usize = 2;

/// Largest `players * action_dim` of any game; lets [`Game::step_into`] clip actions on the stack.
pub const MAX_JOINT_ACTION: usize = 64;

/// Sizes and constants of a game, everything a learner needs to build networks and buffers.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GameSpec {
    /// Registry name of the game (`push`, `pong`, `pong-coop`, `tennis`, `soccer`).
    pub name: String,
    /// Players in the game, ordered side-major: side 0's players first.
    pub players: usize,
    /// Players on each side (1, or 2 in soccer). Teammates share their side's policy.
    pub players_per_side: usize,
    /// Length of one player's (partial, mirrored) observation.
    pub obs_dim: usize,
    /// Length of one player's action; every component lies in [-1, 1].
    pub action_dim: usize,
    /// Length of the state beyond the players' observations in the comprehensive state.
    pub extra_state_dim: usize,
    /// Steps after which an episode is truncated.
    pub max_steps: u32,
    /// Simulated seconds per step.
    pub dt: f32,
    /// The lowest and highest episode return one player can get (so also a side's mean over
    /// its players), derived from the game's rules and config: the league refuses reported
    /// results outside (a worker's lie or bug). Shaping is never part of a result.
    pub return_bounds: [f32; 2],
}

impl GameSpec {
    /// Length of the comprehensive state `S`: every player's observation plus the extra state.
    pub fn state_dim(&self) -> usize {
        self.players * self.obs_dim + self.extra_state_dim
    }

    /// Length of the joint action of all players.
    pub fn joint_action_dim(&self) -> usize {
        self.players * self.action_dim
    }

    /// The side player `player` plays for.
    pub fn side_of(&self, player: usize) -> usize {
        player / self.players_per_side
    }

    /// The players of `side`, as a range of player indices.
    pub fn players_of(&self, side: usize) -> std::ops::Range<usize> {
        side * self.players_per_side..(side + 1) * self.players_per_side
    }

    /// Checks an action slice: the right length and finite. Out-of-range values are allowed
    /// (they are clipped to [-1, 1] by [`Game::step_into`]).
    pub fn check_actions(&self, actions: &[f32]) -> Result<(), GameError> {
        if actions.len() != self.joint_action_dim() {
            return Err(GameError::ActionLength {
                game: self.name.clone(),
                expected: self.joint_action_dim(),
                got: actions.len(),
                players: self.players,
                action_dim: self.action_dim,
            });
        }
        if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
            return Err(GameError::NonFiniteAction {
                game: self.name.clone(),
                player: i / self.action_dim,
                index: i % self.action_dim,
                value: actions[i],
            });
        }
        Ok(())
    }
}

/// How an episode stands after a step. `terminated` and `truncated` are kept apart so that
/// learners bootstrap at time limits but not at true ends.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Status {
    /// The episode reached a terminal state (a goal, a point): do not bootstrap.
    pub terminated: bool,
    /// The episode hit its step limit: the state is not terminal, bootstrap from it.
    pub truncated: bool,
}

impl Status {
    /// True when the episode is over for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// What one step produced besides rewards (which go to a caller buffer).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepInfo {
    /// Whether the episode ended, and how.
    pub status: Status,
    /// Events of this step.
    pub events: Events,
}

/// One step's full result, as returned by the allocating convenience [`Game::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Each player's observation after the step, `players * obs_dim` values, player-major.
    pub observations: Vec<f32>,
    /// Each player's reward for the step.
    pub rewards: Vec<f32>,
    /// The episode reached a terminal state.
    pub terminated: bool,
    /// The episode hit its step limit.
    pub truncated: bool,
    /// Events of the step.
    pub events: Events,
}

/// A two-sided multi-player game with continuous actions.
///
/// Players are numbered side-major (see [`GameSpec::players_of`]). Each player's observation is
/// expressed in its own mirrored frame, so the same policy can play either side. Implementors
/// provide [`Game::advance`], [`Game::observe`] and friends; callers use [`Game::step_into`]
/// (allocation-free) or [`Game::step`].
pub trait Game: Send {
    /// Sizes and constants of this game.
    fn spec(&self) -> &GameSpec;

    /// Starts a new episode; the same seed always gives the same initial state.
    fn reset(&mut self, seed: u64);

    /// Advances one step with already validated, clipped actions (`players * action_dim`
    /// values in [-1, 1]); writes each player's reward into `rewards`.
    fn advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> StepInfo;

    /// Writes `player`'s observation (`obs_dim` values) into `out`.
    fn observe(&self, player: usize, out: &mut [f32]);

    /// Writes the extra part of the comprehensive state (`extra_state_dim` values), expressed in
    /// the frame of `side`, into `out`.
    fn extra_state(&self, side: usize, out: &mut [f32]);

    /// Swaps the sides: the world is reflected so that each side-0 player stands where the
    /// matching side-1 player stood (in that player's mirrored frame) and vice versa.
    fn mirror(&mut self);

    /// Steps taken in the current episode.
    fn elapsed(&self) -> u32;

    /// [`Game::reset`] for games that can fail to start an episode (an outside environment
    /// whose server is gone). Default: `reset`, which cannot fail.
    fn try_reset(&mut self, seed: u64) -> Result<(), GameError> {
        self.reset(seed);
        Ok(())
    }

    /// [`Game::advance`] for games that can fail to step. Default: `advance`, which cannot
    /// fail. [`Game::step_into`] steps through it.
    fn try_advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> Result<StepInfo, GameError> {
        Ok(self.advance(actions, rewards))
    }

    /// Appends the drawable shapes of the current frame to `scene`.
    fn draw(&self, scene: &mut Scene);

    /// `player`'s shaping potential `Φ` in the current state, for training-time
    /// potential-based reward shaping ([`crate::VecGame::with_shaping`]); never part of the
    /// game's own rewards. Default 0: the game has no shaping.
    fn potential(&self, _player: usize) -> f32 {
        0.0
    }

    /// Validates `actions` (length, finiteness), clips them to [-1, 1] and advances one step.
    ///
    /// On error nothing is changed.
    fn step_into(&mut self, actions: &[f32], rewards: &mut [f32]) -> Result<StepInfo, GameError> {
        let spec = self.spec();
        spec.check_actions(actions)?;
        if rewards.len() != spec.players {
            return Err(GameError::BufferLength {
                buffer: "rewards",
                expected: spec.players,
                got: rewards.len(),
            });
        }
        let mut clipped = [0.0f32; MAX_JOINT_ACTION];
        let clipped = &mut clipped[..actions.len()];
        for (c, a) in clipped.iter_mut().zip(actions) {
            *c = a.clamp(-1.0, 1.0);
        }
        self.try_advance(clipped, rewards)
    }

    /// Writes every player's observation, player-major (`players * obs_dim` values).
    fn observe_all(&self, out: &mut [f32]) {
        let d = self.spec().obs_dim;
        for (p, chunk) in out.chunks_exact_mut(d).enumerate() {
            self.observe(p, chunk);
        }
    }

    /// Writes the comprehensive state `S` as seen by `side` (`state_dim` values): the
    /// observations of `side`'s players, then those of the other side's players, then the
    /// extra state in `side`'s frame. A critic copied from one side to the other therefore
    /// sees its inputs in the same layout.
    fn state(&self, side: usize, out: &mut [f32]) {
        let spec = self.spec();
        let (d, k) = (spec.obs_dim, spec.players_per_side);
        let extra_at = spec.players * d;
        let mut slot = 0;
        for s in [side, 1 - side] {
            for p in s * k..(s + 1) * k {
                self.observe(p, &mut out[slot * d..(slot + 1) * d]);
                slot += 1;
            }
        }
        self.extra_state(side, &mut out[extra_at..extra_at + spec.extra_state_dim]);
    }

    /// Allocating convenience around [`Game::step_into`].
    fn step(&mut self, actions: &[f32]) -> Result<Step, GameError> {
        let spec = self.spec();
        let mut rewards = vec![0.0; spec.players];
        let mut observations = vec![0.0; spec.players * spec.obs_dim];
        let info = self.step_into(actions, &mut rewards)?;
        self.observe_all(&mut observations);
        Ok(Step {
            observations,
            rewards,
            terminated: info.status.terminated,
            truncated: info.status.truncated,
            events: info.events,
        })
    }
}

impl<G: Game + ?Sized> Game for Box<G> {
    fn spec(&self) -> &GameSpec {
        (**self).spec()
    }
    fn reset(&mut self, seed: u64) {
        (**self).reset(seed)
    }
    fn advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> StepInfo {
        (**self).advance(actions, rewards)
    }
    fn observe(&self, player: usize, out: &mut [f32]) {
        (**self).observe(player, out)
    }
    fn extra_state(&self, side: usize, out: &mut [f32]) {
        (**self).extra_state(side, out)
    }
    fn mirror(&mut self) {
        (**self).mirror()
    }
    fn elapsed(&self) -> u32 {
        (**self).elapsed()
    }
    fn try_reset(&mut self, seed: u64) -> Result<(), GameError> {
        (**self).try_reset(seed)
    }
    fn try_advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> Result<StepInfo, GameError> {
        (**self).try_advance(actions, rewards)
    }
    fn draw(&self, scene: &mut Scene) {
        (**self).draw(scene)
    }
    fn potential(&self, player: usize) -> f32 {
        (**self).potential(player)
    }
}
