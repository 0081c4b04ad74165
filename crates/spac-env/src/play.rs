//! Playing whole episodes with fixed policies: the building block of evaluation.

use crate::{Events, Game, GameError, Policy, SIDES, derive_seed};

/// The outcome of one episode, per side.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct EpisodeSummary {
    /// Each side's episode return: the mean over the side's players of their summed rewards.
    pub returns: [f32; 2],
    /// Steps played.
    pub length: u32,
    /// Events summed over the episode.
    pub events: Events,
    /// The episode ended in a terminal state (rather than at the step limit).
    pub terminated: bool,
}

/// Plays one episode from `reset(seed)`, `policies[s]` controlling every player of side `s`.
/// `on_step` sees the game after the reset and after every step (for rendering).
pub fn play_episode(
    game: &mut dyn Game,
    policies: [&mut dyn Policy; SIDES],
    seed: u64,
    mut on_step: impl FnMut(&dyn Game),
) -> Result<EpisodeSummary, GameError> {
    let spec = game.spec().clone();
    game.try_reset(seed)?;
    on_step(game);
    let mut obs = vec![0.0; spec.obs_dim];
    let mut actions = vec![0.0; spec.joint_action_dim()];
    let mut rewards = vec![0.0; spec.players];
    let mut player_returns = vec![0.0f32; spec.players];
    let mut summary = EpisodeSummary::default();
    loop {
        for p in 0..spec.players {
            game.observe(p, &mut obs);
            let a = &mut actions[p * spec.action_dim..(p + 1) * spec.action_dim];
            policies[spec.side_of(p)].act(&obs, a);
        }
        let info = game.step_into(&actions, &mut rewards)?;
        for (ret, r) in player_returns.iter_mut().zip(&rewards) {
            *ret += r;
        }
        summary.events += info.events;
        summary.length += 1;
        on_step(game);
        if info.status.done() {
            summary.terminated = info.status.terminated;
            break;
        }
    }
    for s in 0..SIDES {
        let ps = spec.players_of(s);
        summary.returns[s] = player_returns[ps.clone()].iter().sum::<f32>() / ps.len() as f32;
    }
    Ok(summary)
}

/// Per-policy results of a head-to-head series (see [`head_to_head`]).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Matchup {
    /// Episode returns of policy A, one per episode.
    pub a_returns: Vec<f32>,
    /// Episode returns of policy B, one per episode.
    pub b_returns: Vec<f32>,
    /// Events of each episode, expressed as side 0 = A, side 1 = B.
    pub events: Vec<Events>,
}

impl Matchup {
    /// Mean episode return of A.
    pub fn mean_a(&self) -> f32 {
        mean(&self.a_returns)
    }
    /// Mean episode return of B.
    pub fn mean_b(&self) -> f32 {
        mean(&self.b_returns)
    }
}

fn mean(x: &[f32]) -> f32 {
    if x.is_empty() {
        0.0
    } else {
        x.iter().sum::<f32>() / x.len() as f32
    }
}

/// Plays `episodes` episodes of A against B; A plays side 0 in even episodes and side 1 in odd
/// ones, so neither policy profits from a side advantage.
pub fn head_to_head(
    game: &mut dyn Game,
    a: &mut dyn Policy,
    b: &mut dyn Policy,
    episodes: usize,
    seed: u64,
) -> Result<Matchup, GameError> {
    head_to_head_seated(game, a, b, episodes, seed, None)
}

/// [`head_to_head`] for sides that are not mirror images, where each of A and B has a policy per
/// side (`a[s]` plays side `s`): A plays side 0 in even episodes (against `b[1]`) and side 1
/// in odd ones (against `b[0]`), from the same episode seeds as [`head_to_head`].
pub fn head_to_head_sides(
    game: &mut dyn Game,
    a: [&mut dyn Policy; 2],
    b: [&mut dyn Policy; 2],
    episodes: usize,
    seed: u64,
) -> Result<Matchup, GameError> {
    matchup(game, a, b, episodes, seed, None)
}

/// [`head_to_head`] with A's side fixed when `a_side` is given (B plays the other in every
/// episode): for a game whose sides are not mirror images, where a policy can only play the
/// side it learned. `None`: sides alternate, exactly as [`head_to_head`].
pub fn head_to_head_seated(
    game: &mut dyn Game,
    a: &mut dyn Policy,
    b: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    a_side: Option<usize>,
) -> Result<Matchup, GameError> {
    matchup(game, [a], [b], episodes, seed, a_side)
}

/// The episodes of a match: episode `e` from its own seed, A on side `a_side` (alternating
/// when `None`), each player's policy for that side (`a[side]`, or its only one).
fn matchup<const N: usize>(
    game: &mut dyn Game,
    a: [&mut dyn Policy; N],
    b: [&mut dyn Policy; N],
    episodes: usize,
    seed: u64,
    a_side: Option<usize>,
) -> Result<Matchup, GameError> {
    let mut m = Matchup::default();
    for e in 0..episodes {
        let ep_seed = derive_seed(seed, 0x5eed, e as u64);
        let a_side = a_side.map_or(e % 2, |s| s.min(1));
        let (pa, pb) = (a_side.min(N - 1), (1 - a_side).min(N - 1));
        let s = if a_side == 0 {
            play_episode(game, [&mut *a[pa], &mut *b[pb]], ep_seed, |_| {})?
        } else {
            play_episode(game, [&mut *b[pb], &mut *a[pa]], ep_seed, |_| {})?
        };
        m.a_returns.push(s.returns[a_side]);
        m.b_returns.push(s.returns[1 - a_side]);
        m.events.push(if a_side == 0 {
            s.events
        } else {
            s.events.swapped()
        });
    }
    Ok(m)
}
