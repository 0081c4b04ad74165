//! What a critic sees: the explicit [`CriticInput`] choice that separates the self-play
//! baselines from SPAC, and the pure functions that assemble those inputs.
//!
//! For player `p` of side `s`, the *player-centred comprehensive state* is
//! `S_p = [o_p, o_teammates..., o_opponents..., extra_s]`: every observation with the player's own
//! first, then side `s`'s extra state. (For one-player sides this is exactly the game's
//! `Game::state(s)`.) Actions are ordered the same way: own, teammates', opponents'.

use spac_env::GameSpec;

/// Which information a side's critic receives (the paper's sections 3, 4.1 and 4.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CriticInput {
    /// The baseline: `Q_i(o_i, a_i)` / `V_i(o_i)`, the player's own observation only (self-play
    /// DDPG and PPO without a comprehensive critic).
    Local,
    /// SPAC with the opponent's observations (4.1, Eq. 4-5): `Q_i(S, a_i)` / `V_i(S)`.
    State,
    /// SPAC with observations and actions (4.2, Eq. 6-8): `Q_i(S, a_1, a_2)`; for value critics
    /// `V_i(S, a_-i)`, conditioned on every other player's action. In soccer the "opponent's
    /// actions" are all three other players' actions.
    StateAndActions,
}

/// `deserialize_with` of the config fields `critic_input`: a configuration file cannot choose
/// the critic, the algorithm's name does (`ddpg` local, `spac-ddpg` state and actions, ...), so
/// a file that tries is refused rather than silently overruled.
pub(crate) fn refuse_critic_input<'de, D: serde::Deserializer<'de>>(
    _: D,
) -> std::result::Result<CriticInput, D::Error> {
    Err(serde::de::Error::custom(
        "`critic_input` is set by the algorithm, not by a config file (ddpg and ppo: local; \
         spac-ddpg and spac-ppo: state-and-actions; spac-ddpg-obs and spac-ppo-obs: state): \
         remove the line and choose the algorithm (--algo)",
    ))
}

impl CriticInput {
    /// Every variant.
    pub const ALL: [CriticInput; 3] = [
        CriticInput::Local,
        CriticInput::State,
        CriticInput::StateAndActions,
    ];

    /// Length of the observation part (`o_i` or `S_i`).
    pub fn observation_dim(self, spec: &GameSpec) -> usize {
        match self {
            CriticInput::Local => spec.obs_dim,
            CriticInput::State | CriticInput::StateAndActions => spec.state_dim(),
        }
    }

    /// Length of the other players' actions part (0 unless `StateAndActions`).
    pub fn others_action_dim(self, spec: &GameSpec) -> usize {
        match self {
            CriticInput::StateAndActions => (spec.players - 1) * spec.action_dim,
            _ => 0,
        }
    }

    /// Input size of an action-value critic `Q(x, a_own, a_others)`.
    pub fn q_input_dim(self, spec: &GameSpec) -> usize {
        self.observation_dim(spec) + spec.action_dim + self.others_action_dim(spec)
    }

    /// Input size of a state-value critic `V(x, a_others)`.
    pub fn v_input_dim(self, spec: &GameSpec) -> usize {
        self.observation_dim(spec) + self.others_action_dim(spec)
    }
}

/// The players other than `player`, teammates first, each group in index order.
pub fn others(spec: &GameSpec, player: usize) -> impl Iterator<Item = usize> + '_ {
    let side = spec.side_of(player);
    let mates = spec.players_of(side).filter(move |&q| q != player);
    mates.chain(spec.players_of(1 - side))
}

/// Writes the observation part of player `player`'s critic input into `out`
/// (`input.observation_dim(spec)` values): `o_p` for `Local`, `S_p` otherwise.
/// `obs` holds every player's observation (`players * obs_dim`), `extra` the extra state of the
/// player's side (`extra_state_dim`).
pub fn observation_part(
    input: CriticInput,
    spec: &GameSpec,
    player: usize,
    obs: &[f32],
    extra: &[f32],
    out: &mut [f32],
) {
    let d = spec.obs_dim;
    out[..d].copy_from_slice(&obs[player * d..(player + 1) * d]);
    if input == CriticInput::Local {
        return;
    }
    for (slot, q) in others(spec, player).enumerate() {
        out[(slot + 1) * d..(slot + 2) * d].copy_from_slice(&obs[q * d..(q + 1) * d]);
    }
    out[spec.players * d..].copy_from_slice(extra);
}

/// Writes the other players' actions (teammates first) into `out`
/// (`input.others_action_dim(spec)` values; nothing unless `StateAndActions`).
pub fn others_actions_part(
    input: CriticInput,
    spec: &GameSpec,
    player: usize,
    actions: &[f32],
    out: &mut [f32],
) {
    if input != CriticInput::StateAndActions {
        return;
    }
    let a = spec.action_dim;
    for (slot, q) in others(spec, player).enumerate() {
        out[slot * a..(slot + 1) * a].copy_from_slice(&actions[q * a..(q + 1) * a]);
    }
}

/// Which stored column a [`Run`] copies from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Every player's observation (`players * obs_dim`).
    Obs,
    /// Both sides' extra state (`2 * extra_state_dim`).
    Extra,
    /// Every player's action (`players * action_dim`).
    Actions,
}

/// One contiguous copy of an action-value critic's input row: `len` values from
/// `source[src..]` to `row[dst..]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    /// The column copied from.
    pub source: Source,
    /// First value in the source.
    pub src: usize,
    /// First value in the row.
    pub dst: usize,
    /// Values copied.
    pub len: usize,
}

/// The row `[S_p (or o_p), a_p, a_others]` of player `player`'s action-value critic as the
/// fewest contiguous copies from the stored columns: the layout of [`observation_part`] and
/// [`others_actions_part`], with neighbouring values merged into one copy (player 0 of soccer
/// copies its state in one run where the value-by-value layout takes five). A batch assembly
/// loop runs these instead of one copy per player block.
pub fn q_row_runs(input: CriticInput, spec: &GameSpec, player: usize) -> Vec<Run> {
    let (d, a) = (spec.obs_dim, spec.action_dim);
    let side = spec.side_of(player);
    let mut blocks = vec![(Source::Obs, player * d, d)];
    if input != CriticInput::Local {
        blocks.extend(others(spec, player).map(|q| (Source::Obs, q * d, d)));
        let e = spec.extra_state_dim;
        blocks.push((Source::Extra, side * e, e));
    }
    blocks.push((Source::Actions, player * a, a));
    if input == CriticInput::StateAndActions {
        blocks.extend(others(spec, player).map(|q| (Source::Actions, q * a, a)));
    }
    let mut runs: Vec<Run> = Vec::new();
    let mut dst = 0;
    for (source, src, len) in blocks {
        match runs.last_mut() {
            Some(r) if r.source == source && r.src + r.len == src => r.len += len,
            _ if len > 0 => runs.push(Run {
                source,
                src,
                dst,
                len,
            }),
            _ => {}
        }
        dst += len;
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::*;
    use spac_env::GameKind;

    #[test]
    fn local_sees_only_its_own_observation() {
        let spec = GameKind::Push.spec(); // obs 4, extra 6, actions 2
        let obs: Vec<f32> = (0..8).map(|x| x as f32).collect();
        let extra = [100.0; 6];
        let mut out = vec![-1.0; CriticInput::Local.observation_dim(&spec)];
        observation_part(CriticInput::Local, &spec, 1, &obs, &extra, &mut out);
        assert_eq!(out, [4.0, 5.0, 6.0, 7.0]);
        assert_eq!(CriticInput::Local.q_input_dim(&spec), 4 + 2);
        let mut none: [f32; 0] = [];
        others_actions_part(CriticInput::Local, &spec, 1, &[1.0; 4], &mut none);
    }

    #[test]
    fn state_and_actions_receives_both_observations_and_both_actions() {
        let spec = GameKind::Push.spec();
        let obs: Vec<f32> = (0..8).map(|x| x as f32).collect();
        let extra: Vec<f32> = (0..6).map(|x| 10.0 + x as f32).collect();
        let i = CriticInput::StateAndActions;
        assert_eq!(i.q_input_dim(&spec), 14 + 2 + 2);
        let mut s = vec![0.0; i.observation_dim(&spec)];
        observation_part(i, &spec, 1, &obs, &extra, &mut s);
        // Player 1 first, then player 0, then side 1's extra state.
        assert_eq!(
            s,
            [
                4.0, 5.0, 6.0, 7.0, 0.0, 1.0, 2.0, 3.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0
            ]
        );
        let actions = [0.1, 0.2, 0.3, 0.4];
        let mut a = vec![0.0; i.others_action_dim(&spec)];
        others_actions_part(i, &spec, 1, &actions, &mut a);
        assert_eq!(a, [0.1, 0.2], "player 1's critic gets player 0's action");
        let mut s_state = vec![0.0; CriticInput::State.observation_dim(&spec)];
        observation_part(CriticInput::State, &spec, 1, &obs, &extra, &mut s_state);
        assert_eq!(s_state, s);
        assert_eq!(CriticInput::State.q_input_dim(&spec), 14 + 2);
    }

    #[test]
    fn row_runs_lay_out_exactly_the_critic_input_and_merge_neighbours() {
        for kind in [GameKind::Push, GameKind::Soccer, GameKind::Tennis] {
            let spec = kind.spec();
            let obs: Vec<f32> = (0..spec.players * spec.obs_dim).map(|x| x as f32).collect();
            let extra: Vec<f32> = (0..2 * spec.extra_state_dim)
                .map(|x| 1000.0 + x as f32)
                .collect();
            let acts: Vec<f32> = (0..spec.players * spec.action_dim)
                .map(|x| -1.0 - x as f32)
                .collect();
            for input in CriticInput::ALL {
                for p in 0..spec.players {
                    let (xd, ad) = (input.observation_dim(&spec), spec.action_dim);
                    let e = spec.extra_state_dim;
                    let side_extra = &extra[spec.side_of(p) * e..(spec.side_of(p) + 1) * e];
                    let mut want = vec![f32::NAN; input.q_input_dim(&spec)];
                    observation_part(input, &spec, p, &obs, side_extra, &mut want[..xd]);
                    want[xd..xd + ad].copy_from_slice(&acts[p * ad..(p + 1) * ad]);
                    others_actions_part(input, &spec, p, &acts, &mut want[xd + ad..]);
                    let mut got = vec![f32::NAN; want.len()];
                    let runs = q_row_runs(input, &spec, p);
                    for r in &runs {
                        let src = match r.source {
                            Source::Obs => &obs,
                            Source::Extra => &extra,
                            Source::Actions => &acts,
                        };
                        got[r.dst..r.dst + r.len].copy_from_slice(&src[r.src..r.src + r.len]);
                    }
                    assert_eq!(got, want, "{kind:?} {input:?} player {p}");
                    let merged = runs
                        .windows(2)
                        .all(|w| !(w[0].source == w[1].source && w[0].src + w[0].len == w[1].src));
                    assert!(merged, "{runs:?}");
                }
            }
        }
        // Soccer player 0 sees the stored order: state, extra, actions in three copies.
        let soccer = GameKind::Soccer.spec();
        assert_eq!(
            q_row_runs(CriticInput::StateAndActions, &soccer, 0).len(),
            3
        );
    }

    #[test]
    fn soccer_orders_teammate_then_opponents() {
        let spec = GameKind::Soccer.spec(); // 4 players, obs 20, action 3
        assert_eq!(others(&spec, 1).collect::<Vec<_>>(), [0, 2, 3]);
        assert_eq!(others(&spec, 2).collect::<Vec<_>>(), [3, 0, 1]);
        let actions: Vec<f32> = (0..12).map(|x| x as f32).collect();
        let mut a = vec![0.0; 9];
        others_actions_part(CriticInput::StateAndActions, &spec, 2, &actions, &mut a);
        assert_eq!(a, [9.0, 10.0, 11.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        let obs: Vec<f32> = (0..80).map(|x| (x / 20) as f32).collect();
        let extra = vec![7.0; spec.extra_state_dim];
        let mut s = vec![0.0; spec.state_dim()];
        observation_part(CriticInput::State, &spec, 3, &obs, &extra, &mut s);
        let firsts: Vec<f32> = (0..4).map(|k| s[k * 20]).collect();
        assert_eq!(firsts, [3.0, 2.0, 0.0, 1.0]);
        assert!(s[80..].iter().all(|&x| x == 7.0));
    }
}
