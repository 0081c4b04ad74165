//! Self-play DDPG and SPAC-DDPG: one deterministic actor and one critic per side, target
//! networks with soft updates, and a TD target that queries the target actors of *both* sides
//! (paper Eq. 5 and 7). DDPG and SPAC differ only in [`DdpgConfig::critic_input`]:
//! `Local` is the self-play DDPG baseline, `State` SPAC with the opponent's observations (Eq. 4-5),
//! `StateAndActions` full SPAC (Eq. 6-7).
//!
//! Teammates (soccer) share their side's actor and critic: every player of the side contributes
//! one row per sampled transition.

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use spac_env::GameSpec;

use crate::adam::{Adam, AdamConfig};
use crate::critic::{CriticInput, observation_part, others, others_actions_part};
use crate::nets::{Activation, Mlp, matrix, to_vec};
use crate::noise::NoiseConfig;
use crate::replay::ReplayBuffer;
use crate::{ModelError, Result};

/// Hyper-parameters of (SPAC-)DDPG. Defaults are the paper's (section 5.2).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdpgConfig {
    /// What each side's critic sees: `local` (DDPG baseline), `state` or `state-and-actions` (SPAC).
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
        }
    }
}

impl DdpgConfig {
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
        if self.batch_size == 0 {
            return bad("batch_size must be at least 1".into());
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

/// One side's networks and optimizers.
#[derive(Debug)]
pub struct DdpgSide {
    /// μ(o): observation -> action (tanh).
    pub actor: Mlp,
    /// Q(x, a_own, a_others).
    pub critic: Mlp,
    /// Delayed copy of the actor.
    pub target_actor: Mlp,
    /// Delayed copy of the critic.
    pub target_critic: Mlp,
    /// Optimizer of the actor.
    pub actor_opt: Adam,
    /// Optimizer of the critic.
    pub critic_opt: Adam,
    /// Updates applied to this side.
    pub updates: u64,
}

/// Losses of one update of one side.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    /// Mean squared TD error before the critic step.
    pub critic_loss: f32,
    /// `-mean Q(x, μ(o))` before the actor step.
    pub actor_loss: f32,
    /// Mean Q of the sampled actions.
    pub q_mean: f32,
}

/// The TD targets `y = r + γ (1 - terminated) Q'(S', a')` (Eq. 5 / 7), elementwise.
pub fn td_targets(
    rewards: &[f32],
    not_done: &[f32],
    q_next: &[f32],
    gamma: f32,
    out: &mut Vec<f32>,
) {
    out.clear();
    out.extend(
        rewards
            .iter()
            .zip(not_done)
            .zip(q_next)
            .map(|((r, nd), q)| r + gamma * nd * q),
    );
}

/// CPU-side columns of one sampled batch for one side.
#[derive(Debug, Default)]
struct Batch {
    x: Vec<f32>,
    x_next: Vec<f32>,
    own_obs: Vec<f32>,
    own_act: Vec<f32>,
    others_act: Vec<f32>,
    rewards: Vec<f32>,
    not_done: Vec<f32>,
    next_obs: [Vec<f32>; 2],
}

/// Self-play (SPAC-)DDPG for both sides of a game.
#[derive(Debug)]
pub struct Ddpg {
    spec: GameSpec,
    cfg: DdpgConfig,
    sides: [DdpgSide; 2],
    device: Device,
    rng: Pcg64Mcg,
    idx: Vec<usize>,
    batch: Batch,
}

fn new_side(
    spec: &GameSpec,
    cfg: &DdpgConfig,
    rng: &mut Pcg64Mcg,
    dev: &Device,
) -> Result<DdpgSide> {
    let mut a_sizes = vec![spec.obs_dim];
    a_sizes.extend(&cfg.actor_hidden);
    a_sizes.push(spec.action_dim);
    let mut c_sizes = vec![cfg.critic_input.q_input_dim(spec)];
    c_sizes.extend(&cfg.critic_hidden);
    c_sizes.push(1);
    let actor = Mlp::new(&a_sizes, Activation::Relu, 3e-3, rng, dev)?;
    let critic = Mlp::new(&c_sizes, Activation::Relu, 3e-3, rng, dev)?;
    Ok(DdpgSide {
        target_actor: actor.deep_clone()?,
        target_critic: critic.deep_clone()?,
        actor_opt: Adam::new(actor.vars(), cfg.actor_adam)?,
        critic_opt: Adam::new(critic.vars(), cfg.critic_adam)?,
        actor,
        critic,
        updates: 0,
    })
}

impl Ddpg {
    /// Both sides, initialised from `seed`.
    pub fn new(spec: &GameSpec, cfg: DdpgConfig, seed: u64) -> Result<Ddpg> {
        cfg.validate()?;
        let device = Device::Cpu;
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let sides = [
            new_side(spec, &cfg, &mut rng, &device)?,
            new_side(spec, &cfg, &mut rng, &device)?,
        ];
        Ok(Ddpg {
            spec: spec.clone(),
            cfg,
            sides,
            device,
            rng,
            idx: Vec::new(),
            batch: Batch::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DdpgConfig {
        &self.cfg
    }

    /// The game spec the networks were built for.
    pub fn spec(&self) -> &GameSpec {
        &self.spec
    }

    /// One side's networks.
    pub fn side(&self, side: usize) -> &DdpgSide {
        &self.sides[side]
    }

    /// Deterministic actions `μ_side(o)` for a batch of observations (`rows * obs_dim` values)
    /// into `out` (`rows * action_dim`).
    pub fn act(&self, side: usize, obs: &[f32], out: &mut [f32]) -> Result<()> {
        let rows = obs.len() / self.spec.obs_dim;
        crate::error::check_len("observations", obs.len(), rows * self.spec.obs_dim)?;
        crate::error::check_len("actions", out.len(), rows * self.spec.action_dim)?;
        let a = self.sides[side]
            .actor
            .forward(&matrix(obs, self.spec.obs_dim, &self.device)?)?
            .tanh()?;
        out.copy_from_slice(&to_vec(&a)?);
        Ok(())
    }

    /// Fills `self.batch` for `side` from `self.idx`.
    fn gather(&mut self, side: usize, replay: &ReplayBuffer) {
        let (spec, input, b) = (&self.spec, self.cfg.critic_input, &mut self.batch);
        let (xd, od, ad, oad) = (
            input.observation_dim(spec),
            spec.obs_dim,
            spec.action_dim,
            input.others_action_dim(spec),
        );
        let rows = self.idx.len() * spec.players_per_side;
        for v in [&mut b.x, &mut b.x_next] {
            v.clear();
            v.resize(rows * xd, 0.0);
        }
        b.own_obs.clear();
        b.own_act.clear();
        b.others_act.clear();
        b.others_act.resize(rows * oad, 0.0);
        b.rewards.clear();
        b.not_done.clear();
        for v in b.next_obs.iter_mut() {
            v.clear();
        }
        let e = spec.extra_state_dim;
        let mut r = 0;
        for &i in &self.idx {
            let t = replay.get(i);
            for q in 0..2 {
                for p in spec.players_of(q) {
                    b.next_obs[q].extend_from_slice(&t.next_obs[p * od..(p + 1) * od]);
                }
            }
            for p in spec.players_of(side) {
                let extra = &t.extra[side * e..(side + 1) * e];
                let next_extra = &t.next_extra[side * e..(side + 1) * e];
                observation_part(input, spec, p, t.obs, extra, &mut b.x[r * xd..(r + 1) * xd]);
                observation_part(
                    input,
                    spec,
                    p,
                    t.next_obs,
                    next_extra,
                    &mut b.x_next[r * xd..(r + 1) * xd],
                );
                others_actions_part(
                    input,
                    spec,
                    p,
                    t.actions,
                    &mut b.others_act[r * oad..(r + 1) * oad],
                );
                b.own_obs.extend_from_slice(&t.obs[p * od..(p + 1) * od]);
                b.own_act
                    .extend_from_slice(&t.actions[p * ad..(p + 1) * ad]);
                b.rewards.push(t.rewards[p]);
                b.not_done.push(if t.terminated { 0.0 } else { 1.0 });
                r += 1;
            }
        }
    }

    /// The target actions of every player for the batch: own `(rows, A)` and others'
    /// `(rows, others)` laid out like the critic input.
    fn target_actions(&self, side: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        let spec = &self.spec;
        let (ad, k) = (spec.action_dim, spec.players_per_side);
        let mut next: [Vec<f32>; 2] = [Vec::new(), Vec::new()];
        for (q, out) in next.iter_mut().enumerate() {
            let o = matrix(&self.batch.next_obs[q], spec.obs_dim, &self.device)?;
            *out = to_vec(&self.sides[q].target_actor.forward(&o)?.tanh()?)?;
        }
        let b = self.idx.len();
        let oad = self.cfg.critic_input.others_action_dim(spec);
        let (mut own, mut oth) = (
            Vec::with_capacity(b * k * ad),
            Vec::with_capacity(b * k * oad),
        );
        // Row of (transition t, player p) in next[side(p)] is t * k + (p - first player of that side).
        let at = |t: usize, p: usize| {
            let q = spec.side_of(p);
            let row = t * k + (p - q * k);
            &next[q][row * ad..(row + 1) * ad]
        };
        for t in 0..b {
            for p in spec.players_of(side) {
                own.extend_from_slice(at(t, p));
                if oad > 0 {
                    for q in others(spec, p) {
                        oth.extend_from_slice(at(t, q));
                    }
                }
            }
        }
        Ok((own, oth))
    }

    fn critic_in(&self, x: &Tensor, own: &Tensor, oth: &[f32]) -> Result<Tensor> {
        let oad = self.cfg.critic_input.others_action_dim(&self.spec);
        if oad == 0 {
            return Ok(Tensor::cat(&[x, own], 1)?);
        }
        let o = matrix(oth, oad, &self.device)?;
        Ok(Tensor::cat(&[x, own, &o], 1)?)
    }

    /// One update of `side`: a critic TD step, an actor step through the critic, soft updates
    /// of both targets. Needs at least one stored transition.
    pub fn update(&mut self, side: usize, replay: &ReplayBuffer) -> Result<UpdateStats> {
        if replay.is_empty() {
            return Err(ModelError::Config(
                "cannot update from an empty replay buffer".into(),
            ));
        }
        let mut idx = std::mem::take(&mut self.idx);
        replay.sample_into(&mut self.rng, self.cfg.batch_size, &mut idx);
        self.idx = idx;
        self.gather(side, replay);
        let spec = &self.spec;
        let dev = &self.device;
        let xd = self.cfg.critic_input.observation_dim(spec);
        let (own_next, oth_next) = self.target_actions(side)?;
        let b = &self.batch;
        let rows = b.rewards.len();

        // Critic: minimise (Q(x, a) - y)^2 with y from the target networks (no gradient).
        let x_next = matrix(&b.x_next, xd, dev)?;
        let a_next = matrix(&own_next, spec.action_dim, dev)?;
        let q_next = to_vec(
            &self.sides[side]
                .target_critic
                .forward(&self.critic_in(&x_next, &a_next, &oth_next)?)?,
        )?;
        let mut y = Vec::with_capacity(rows);
        td_targets(
            &b.rewards,
            &b.not_done,
            &q_next,
            self.cfg.gamma as f32,
            &mut y,
        );
        let y = Tensor::from_vec(y, (rows, 1), dev)?;
        let x = matrix(&b.x, xd, dev)?;
        let a = matrix(&b.own_act, spec.action_dim, dev)?;
        let s = &self.sides[side];
        let q = s.critic.forward(&self.critic_in(&x, &a, &b.others_act)?)?;
        let critic_loss = (&q - &y)?.sqr()?.mean_all()?;
        let grads = critic_loss.backward()?;
        let q_mean = q.mean_all()?.to_scalar::<f32>()?;
        let critic_loss_v = critic_loss.to_scalar::<f32>()?;

        // Actor: maximise Q(x, μ(o), a_others) (Eq. 4 / 6); other players' actions from replay.
        let o = matrix(&b.own_obs, spec.obs_dim, dev)?;
        let mu = s.actor.forward(&o)?.tanh()?;
        let actor_loss = s
            .critic
            .forward(&self.critic_in(&x, &mu, &b.others_act)?)?
            .mean_all()?
            .neg()?;
        let actor_grads = actor_loss.backward()?;
        let actor_loss_v = actor_loss.to_scalar::<f32>()?;

        let tau = self.cfg.tau;
        let s = &mut self.sides[side];
        s.critic_opt.step(&grads)?;
        s.actor_opt.step(&actor_grads)?;
        s.target_critic.soft_update_from(&s.critic, tau)?;
        s.target_actor.soft_update_from(&s.actor, tau)?;
        s.updates += 1;
        if !(critic_loss_v.is_finite() && actor_loss_v.is_finite()) {
            return Err(ModelError::Config(format!(
                "side {side}: losses became non-finite (critic {critic_loss_v}, actor {actor_loss_v}); lower the learning rates"
            )));
        }
        Ok(UpdateStats {
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            q_mean,
        })
    }

    /// Self-play replacement: `loser` becomes a copy of `winner` (actor, critic, both targets);
    /// the loser's optimizer state is reset.
    pub fn replace(&mut self, winner: usize, loser: usize) -> Result<()> {
        if winner == loser || winner > 1 || loser > 1 {
            return Err(ModelError::Config(format!(
                "cannot replace side {loser} with side {winner}"
            )));
        }
        let [s0, s1] = &mut self.sides;
        let (w, l) = if winner == 0 { (&*s0, s1) } else { (&*s1, s0) };
        l.actor.copy_from(&w.actor)?;
        l.critic.copy_from(&w.critic)?;
        l.target_actor.copy_from(&w.target_actor)?;
        l.target_critic.copy_from(&w.target_critic)?;
        l.actor_opt.reset()?;
        l.critic_opt.reset()?;
        Ok(())
    }

    /// Mutable access to a side (checkpoint loading).
    pub fn side_mut(&mut self, side: usize) -> &mut DdpgSide {
        &mut self.sides[side]
    }
}

pub mod learner;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Transition;
    use spac_env::GameKind;

    #[test]
    fn td_target_by_hand() {
        let mut y = Vec::new();
        // y = r + 0.9 * nd * q: 1 + 0.9 * 2 = 2.8; -1 + 0 = -1 (terminated); 0.5 + 0.9 * -1 = -0.4.
        td_targets(
            &[1.0, -1.0, 0.5],
            &[1.0, 0.0, 1.0],
            &[2.0, 7.0, -1.0],
            0.9,
            &mut y,
        );
        let want = [2.8, -1.0, -0.4];
        for k in 0..3 {
            assert!((y[k] - want[k]).abs() < 1e-6, "{y:?}");
        }
    }

    fn filled_replay(spec: &GameSpec, n: usize) -> ReplayBuffer {
        let mut rb = ReplayBuffer::new(spec, n).unwrap();
        for k in 0..n {
            let f = |len: usize, s: f32| {
                (0..len)
                    .map(|i| ((k * 7 + i) % 11) as f32 * s - 0.5)
                    .collect::<Vec<f32>>()
            };
            let (obs, next) = (
                f(spec.players * spec.obs_dim, 0.1),
                f(spec.players * spec.obs_dim, 0.09),
            );
            let extra = f(2 * spec.extra_state_dim, 0.05);
            let acts = f(spec.players * spec.action_dim, 0.1);
            let rew = f(spec.players, 0.2);
            rb.push(&Transition {
                obs: &obs,
                extra: &extra,
                actions: &acts,
                rewards: &rew,
                next_obs: &next,
                next_extra: &extra,
                terminated: k % 5 == 0,
            })
            .unwrap();
        }
        rb
    }

    #[test]
    fn updates_run_for_every_critic_input_and_game_layout() {
        for game in [GameKind::Push, GameKind::Soccer] {
            let spec = game.spec();
            let rb = filled_replay(&spec, 64);
            for input in CriticInput::ALL {
                let cfg = DdpgConfig {
                    critic_input: input,
                    batch_size: 8,
                    ..DdpgConfig::default()
                };
                let mut d = Ddpg::new(&spec, cfg, 1).unwrap();
                assert_eq!(d.side(0).critic.input_dim(), input.q_input_dim(&spec));
                for side in 0..2 {
                    let s = d.update(side, &rb).unwrap();
                    assert!(s.critic_loss.is_finite() && s.actor_loss.is_finite());
                }
            }
        }
    }

    #[test]
    fn critic_fits_the_td_target_and_replacement_copies_the_winner() {
        let spec = GameKind::Push.spec();
        let rb = filled_replay(&spec, 64);
        let cfg = DdpgConfig {
            batch_size: 64,
            critic_adam: AdamConfig {
                lr: 1e-3,
                ..AdamConfig::default()
            },
            ..DdpgConfig::default()
        };
        let mut d = Ddpg::new(&spec, cfg, 2).unwrap();
        let first = d.update(0, &rb).unwrap().critic_loss;
        let mut last = first;
        for _ in 0..300 {
            last = d.update(0, &rb).unwrap().critic_loss;
        }
        assert!(
            last < 0.5 * first,
            "critic loss did not fall: {first} -> {last}"
        );
        let obs = vec![0.3; 4 * spec.obs_dim];
        let (mut a0, mut a1) = (vec![0.0; 8], vec![0.0; 8]);
        d.act(0, &obs, &mut a0).unwrap();
        d.act(1, &obs, &mut a1).unwrap();
        assert_ne!(a0, a1);
        d.replace(0, 1).unwrap();
        d.act(1, &obs, &mut a1).unwrap();
        assert_eq!(
            a0, a1,
            "the loser must act exactly like the winner after a replacement"
        );
        assert_eq!(d.side(1).actor_opt.steps(), 0);
        assert!(d.replace(1, 1).is_err());
        assert!(d.act(0, &obs[1..], &mut a0).is_err());
    }
}
