//! [`Layout`]: an outside environment's agents (sides of any shape) in spac's uniform view.
//!
//! The learners, the wire batches, the replay and the snapshots carry one observation width and
//! one action width per player, and the same number of players on each side (a side's players
//! share its policy). An environment whose sides differ (MPE `simple_push`: the adversary sees
//! 8 values, the agent 19; `simple_adversary`: 1 player against 2) is carried padded, the way
//! PettingZoo's SuperSuit wrappers (`pad_observations`, `pad_action_space`) let agents of
//! different shapes share one network:
//! - every observation is zero-padded to the widest agent's (`obs_dim` of the [`GameSpec`]);
//! - every action is as wide as the widest agent's; an agent receives its own first
//!   `action_dim` values, the rest are ignored;
//! - a side with fewer agents than the other gets *phantom* seats: a zero observation, an
//!   ignored action, and the mean reward of its side's real agents (so its rows agree with its
//!   side's objective); a side's episode return is the mean over its real agents only;
//! - the comprehensive state of side `s` is its own (padded) players' observations, then the
//!   other side's, then the server's `state()` when it sends one.
//!
//! An exported policy takes the agent's own observation width ([`Layout::obs_dims`]): the
//! padding is the exporter's first node.

use spac_core::EnvSpec;
use spac_env::{GameError, GameSpec, MAX_JOINT_ACTION, SIDES};

/// Where each of spac's players is in an outside environment's rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    spec: GameSpec,
    /// Per spac player: the environment's agent index, or `None` for a phantom seat.
    agent_of: Vec<Option<usize>>,
    /// Per agent: observation offset and width in the environment's row.
    obs: Vec<(usize, usize)>,
    /// Per agent: action offset and width in the environment's row.
    act: Vec<(usize, usize)>,
    /// Per side: its real agents.
    real: [Vec<usize>; SIDES],
    /// Length of the server's state (0: none).
    extra: usize,
    /// Whether the sides have the same shapes (agents, observation and action widths).
    same_shapes: bool,
}

impl Layout {
    /// The uniform view of `env`, whose server sends a state of `extra` values (0: none). The
    /// game is named after the environment (`mpe2.simple_push_v3:parallel_env`), not after
    /// where it is served: a run, its league and its snapshots keep their game when the server
    /// moves (a resumed run, a sidecar in every worker pod).
    pub fn new(env: &EnvSpec, extra: usize) -> Result<Layout, GameError> {
        let name = env.name.as_str();
        let bad = |message: String| GameError::Config {
            game: name.to_string(),
            message,
        };
        env.validate().map_err(bad)?;
        let real = [0, 1].map(|s| {
            (0..env.agents.len())
                .filter(|&k| env.agents[k].side == s)
                .collect::<Vec<usize>>()
        });
        let per_side = real[0].len().max(real[1].len());
        let obs_dim = env.agents.iter().map(|a| a.obs_dim).max().unwrap_or(0);
        let action_dim = env.agents.iter().map(|a| a.action_dim).max().unwrap_or(0);
        if 2 * per_side * action_dim > MAX_JOINT_ACTION {
            return Err(bad(format!(
                "{} seats x {action_dim} action values exceed the {MAX_JOINT_ACTION} spac steps at once",
                2 * per_side
            )));
        }
        let mut agent_of = Vec::with_capacity(2 * per_side);
        for side in &real {
            for seat in 0..per_side {
                agent_of.push(side.get(seat).copied());
            }
        }
        let mut at = (0, 0);
        let (mut obs, mut act) = (Vec::new(), Vec::new());
        for a in &env.agents {
            obs.push((at.0, a.obs_dim));
            act.push((at.1, a.action_dim));
            at = (at.0 + a.obs_dim, at.1 + a.action_dim);
        }
        let shape = |k: usize| (env.agents[k].obs_dim, env.agents[k].action_dim);
        let same_shapes = real[0].len() == real[1].len()
            && real[0]
                .iter()
                .zip(&real[1])
                .all(|(&a, &b)| shape(a) == shape(b));
        let spec = GameSpec {
            name: name.to_string(),
            players: 2 * per_side,
            players_per_side: per_side,
            obs_dim,
            action_dim,
            extra_state_dim: extra,
            max_steps: env.max_steps,
            dt: 0.1,
            return_bounds: env.return_bounds,
        };
        spac_env::GameDef::check_spec(&spec)?;
        Ok(Layout {
            spec,
            agent_of,
            obs,
            act,
            real,
            extra,
            same_shapes,
        })
    }

    /// The uniform spec spac trains on.
    pub fn spec(&self) -> &GameSpec {
        &self.spec
    }

    /// Whether both sides have the same agents' shapes (a policy can play either side).
    pub fn same_shapes(&self) -> bool {
        self.same_shapes
    }

    /// Whether spac player `p` is a phantom seat (no agent of the environment).
    pub fn is_phantom(&self, p: usize) -> bool {
        self.agent_of[p].is_none()
    }

    /// Each side's real observation width of its first seat (what an exported policy of that
    /// side takes).
    pub fn obs_dims(&self) -> [usize; SIDES] {
        [0, 1].map(|s| self.obs[self.real[s][0]].1)
    }

    /// Each side's real action width of its first seat (what an exported policy of that side
    /// gives).
    pub fn action_dims(&self) -> [usize; SIDES] {
        [0, 1].map(|s| self.act[self.real[s][0]].1)
    }

    /// One environment's observations (the environment's row) as spac's players' padded ones
    /// (`[players, obs_dim]`).
    pub fn obs_into(&self, row: &[f32], out: &mut [f32]) {
        let d = self.spec.obs_dim;
        for (p, chunk) in out.chunks_exact_mut(d).enumerate() {
            chunk.fill(0.0);
            if let Some(k) = self.agent_of[p] {
                let (at, w) = self.obs[k];
                chunk[..w].copy_from_slice(&row[at..at + w]);
            }
        }
    }

    /// Both sides' comprehensive states (`[SIDES, state_dim]`) from spac's padded observations
    /// of one environment and the server's state row (empty without one).
    pub fn state_into(&self, padded_obs: &[f32], server_state: &[f32], out: &mut [f32]) {
        let block = self.spec.players_per_side * self.spec.obs_dim;
        let sd = self.spec.state_dim();
        for s in 0..SIDES {
            let row = &mut out[s * sd..(s + 1) * sd];
            let (own, other) = (s * block, (1 - s) * block);
            row[..block].copy_from_slice(&padded_obs[own..own + block]);
            row[block..2 * block].copy_from_slice(&padded_obs[other..other + block]);
            if self.extra > 0 {
                row[2 * block..].copy_from_slice(&server_state[..self.extra]);
            }
        }
    }

    /// spac's players' actions of one environment (`[players, action_dim]`) as the
    /// environment's row (each agent its own first values).
    pub fn actions_into(&self, padded: &[f32], row: &mut [f32]) {
        let d = self.spec.action_dim;
        for (p, k) in self.agent_of.iter().enumerate() {
            if let Some(k) = *k {
                let (at, w) = self.act[k];
                row[at..at + w].copy_from_slice(&padded[p * d..p * d + w]);
            }
        }
    }

    /// One environment's rewards per agent as spac's players' (phantoms: their side's mean).
    pub fn rewards_into(&self, agents: &[f32], out: &mut [f32]) {
        let means = self.side_means(agents);
        for (p, k) in self.agent_of.iter().enumerate() {
            out[p] = match k {
                Some(k) => agents[*k],
                None => means[p / self.spec.players_per_side],
            };
        }
    }

    /// Each side's mean over its real agents of per-agent values (rewards, episode returns).
    pub fn side_means(&self, agents: &[f32]) -> [f32; SIDES] {
        [0, 1].map(|s| {
            let r = &self.real[s];
            r.iter().map(|&k| agents[k]).sum::<f32>() / r.len() as f32
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spac_core::{AgentSpec, Bounds};

    fn agent(name: &str, side: usize, seat: usize, obs: usize, act: usize) -> AgentSpec {
        AgentSpec {
            name: name.into(),
            side,
            seat,
            obs_dim: obs,
            obs_bounds: Bounds::default(),
            action_dim: act,
            action_bounds: Bounds {
                low: vec![0.0; act],
                high: vec![1.0; act],
            },
        }
    }

    fn env(agents: Vec<AgentSpec>) -> EnvSpec {
        EnvSpec {
            name: "test".into(),
            agents,
            state_dim: 0,
            max_steps: 25,
            return_bounds: [-100.0, 100.0],
            mirrored: false,
            events: Vec::new(),
        }
    }

    #[test]
    fn one_against_two_of_different_widths_pads_and_maps_back() {
        // simple_adversary's shape: an adversary (8 obs) against two agents (10 obs), 5 actions
        // each; a server state of 3 values.
        let e = env(vec![
            agent("adv", 0, 0, 8, 5),
            agent("a0", 1, 0, 10, 5),
            agent("a1", 1, 1, 10, 2),
        ]);
        let l = Layout::new(&e, 3).unwrap();
        let s = l.spec();
        assert_eq!(
            (s.players, s.players_per_side, s.obs_dim, s.action_dim),
            (4, 2, 10, 5)
        );
        assert_eq!(s.state_dim(), 4 * 10 + 3);
        assert_eq!(s.name, "test");
        assert!(l.is_phantom(1) && !l.is_phantom(0) && !l.is_phantom(2));
        assert!(!l.same_shapes());
        assert_eq!((l.obs_dims(), l.action_dims()), ([8, 10], [5, 5]));
        let row: Vec<f32> = (0..28).map(|i| i as f32 + 1.0).collect();
        let mut obs = vec![9.0; 40];
        l.obs_into(&row, &mut obs);
        assert_eq!(&obs[..8], &row[..8]);
        assert!(obs[8..20].iter().all(|v| *v == 0.0), "padding and phantom");
        assert_eq!(&obs[20..30], &row[8..18]);
        assert_eq!(&obs[30..40], &row[18..28]);
        let mut state = vec![0.0; 2 * s.state_dim()];
        l.state_into(&obs, &[7.0, 8.0, 9.0], &mut state);
        let sd = s.state_dim();
        assert_eq!(&state[..20], &obs[..20]);
        assert_eq!(&state[20..40], &obs[20..40]);
        assert_eq!(
            &state[sd..sd + 20],
            &obs[20..40],
            "side 1 sees itself first"
        );
        assert_eq!(&state[sd - 3..sd], &[7.0, 8.0, 9.0]);
        let padded: Vec<f32> = (0..20).map(|i| i as f32).collect();
        let mut act = vec![0.0; 12];
        l.actions_into(&padded, &mut act);
        assert_eq!(&act[..5], &padded[..5]);
        assert_eq!(&act[5..10], &padded[10..15]);
        assert_eq!(
            &act[10..12],
            &padded[15..17],
            "a narrower agent takes its first values"
        );
        let mut rewards = vec![0.0; 4];
        l.rewards_into(&[1.0, 2.0, 4.0], &mut rewards);
        assert_eq!(rewards, vec![1.0, 1.0, 2.0, 4.0]);
        assert_eq!(l.side_means(&[1.0, 2.0, 4.0]), [1.0, 3.0]);
    }

    #[test]
    fn mirrored_shapes_are_recognised_and_too_wide_actions_refused() {
        let l = Layout::new(
            &env(vec![agent("a", 0, 0, 4, 2), agent("b", 1, 0, 4, 2)]),
            0,
        )
        .unwrap();
        assert!(l.same_shapes());
        assert_eq!(l.spec().state_dim(), 8);
        let wide = env(vec![agent("a", 0, 0, 4, 40), agent("b", 1, 0, 4, 40)]);
        let e = Layout::new(&wide, 0).unwrap_err().to_string();
        assert!(e.contains("exceed"), "{e}");
    }
}
