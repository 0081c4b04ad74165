//! Self-play DDPG and SPAC-DDPG: one deterministic actor and one critic per side, target
//! networks with soft updates, and a TD target that queries the target actors of *both* sides
//! (paper Eq. 5 and 7). DDPG and SPAC differ only in [`DdpgConfig::critic_input`]:
//! `Local` is the self-play DDPG baseline, `State` SPAC with the opponent's observations (Eq. 4-5),
//! `StateAndActions` full SPAC (Eq. 6-7).
//!
//! Teammates (soccer) share their side's actor and critic: every player of the side contributes
//! one row per sampled transition.

use candle_core::Device;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use spac_env::GameSpec;

use crate::adam::{Adam, AdamConfig};
use crate::critic::{CriticInput, observation_part, others, others_actions_part};
use crate::nets::{Activation, Mlp, axpy, dot, matrix, storage, take_values, to_vec, values};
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

/// Gradients of a network's parameters, in [`Mlp::vars`] order.
type Grads = Vec<Vec<f32>>;

/// CPU-side columns of one sampled batch for one side (buffers reused between updates).
#[derive(Debug, Default)]
struct Batch {
    /// Critic inputs `[x, a_own, a_others]` of the sampled transitions, `(rows, q_input_dim)`.
    xin: Vec<f32>,
    /// Critic inputs at the next state; the action columns hold the target actors' actions.
    xin_next: Vec<f32>,
    own_obs: Vec<f32>,
    rewards: Vec<f32>,
    not_done: Vec<f32>,
    next_obs: [Vec<f32>; 2],
    y: Vec<f32>,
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

    /// Fills `self.batch` for `side` from `self.idx` (the next-state action columns are left
    /// for [`Ddpg::target_actions`]).
    fn gather(&mut self, side: usize, replay: &ReplayBuffer) {
        let (spec, input, b) = (&self.spec, self.cfg.critic_input, &mut self.batch);
        let (xd, od, ad) = (input.observation_dim(spec), spec.obs_dim, spec.action_dim);
        let qd = input.q_input_dim(spec);
        let rows = self.idx.len() * spec.players_per_side;
        for v in [&mut b.xin, &mut b.xin_next] {
            v.clear();
            v.resize(rows * qd, 0.0);
        }
        b.own_obs.clear();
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
                let row = &mut b.xin[r * qd..(r + 1) * qd];
                observation_part(input, spec, p, t.obs, extra, &mut row[..xd]);
                row[xd..xd + ad].copy_from_slice(&t.actions[p * ad..(p + 1) * ad]);
                others_actions_part(input, spec, p, t.actions, &mut row[xd + ad..]);
                observation_part(
                    input,
                    spec,
                    p,
                    t.next_obs,
                    next_extra,
                    &mut b.xin_next[r * qd..r * qd + xd],
                );
                b.own_obs.extend_from_slice(&t.obs[p * od..(p + 1) * od]);
                b.rewards.push(t.rewards[p]);
                b.not_done.push(if t.terminated { 0.0 } else { 1.0 });
                r += 1;
            }
        }
    }

    /// Writes the target actions of every player (own, then the others laid out like the
    /// critic input) into the action columns of `self.batch.xin_next`. No gradient.
    fn target_actions(&mut self, side: usize) -> Result<()> {
        let spec = &self.spec;
        let (ad, k, od) = (spec.action_dim, spec.players_per_side, spec.obs_dim);
        let input = self.cfg.critic_input;
        let (xd, oad, qd) = (
            input.observation_dim(spec),
            input.others_action_dim(spec),
            input.q_input_dim(spec),
        );
        let b = &mut self.batch;
        let mut next: [Vec<f32>; 2] = [Vec::new(), Vec::new()];
        for (q, out) in next.iter_mut().enumerate() {
            let obs = storage(std::mem::take(&mut b.next_obs[q]));
            let n = values(&obs).len() / od;
            let mut a = self.sides[q].target_actor.view().forward(&obs, n)?.out;
            b.next_obs[q] = take_values(obs);
            a.iter_mut().for_each(|v| *v = v.tanh());
            *out = a;
        }
        // Row of (transition t, player p) in next[side(p)] is t * k + (p - first player of that side).
        let at = |t: usize, p: usize| {
            let q = spec.side_of(p);
            let row = t * k + (p - q * k);
            &next[q][row * ad..(row + 1) * ad]
        };
        let mut r = 0;
        for t in 0..self.idx.len() {
            for p in spec.players_of(side) {
                let row = &mut b.xin_next[r * qd..(r + 1) * qd];
                row[xd..xd + ad].copy_from_slice(at(t, p));
                if oad > 0 {
                    for (slot, q) in others(spec, p).enumerate() {
                        let o = xd + ad + slot * ad;
                        row[o..o + ad].copy_from_slice(at(t, q));
                    }
                }
                r += 1;
            }
        }
        Ok(())
    }

    /// One update of `side`: a critic TD step, an actor step through the critic, soft updates
    /// of both targets. Needs at least one stored transition.
    ///
    /// Forward and backward passes are computed by hand on CPU buffers (candle's gemm for the
    /// matrix products, no autograd graph): the target networks and the TD target need no
    /// gradient, and the actor step back-propagates through the critic to the action only.
    /// The actor step uses the critic's weights from before this update's critic step.
    pub fn update(&mut self, side: usize, replay: &ReplayBuffer) -> Result<UpdateStats> {
        let (critic_grads, actor_grads, stats) = self.gradients(side, replay)?;
        let tau = self.cfg.tau;
        let s = &mut self.sides[side];
        s.critic_opt.step_values(&critic_grads)?;
        s.actor_opt.step_values(&actor_grads)?;
        s.target_critic.soft_update_from(&s.critic, tau)?;
        s.target_actor.soft_update_from(&s.actor, tau)?;
        s.updates += 1;
        let UpdateStats {
            critic_loss,
            actor_loss,
            ..
        } = stats;
        if !(critic_loss.is_finite() && actor_loss.is_finite()) {
            return Err(ModelError::Config(format!(
                "side {side}: losses became non-finite (critic {critic_loss}, actor {actor_loss}); lower the learning rates"
            )));
        }
        Ok(stats)
    }

    /// Samples a batch and computes the critic's and the actor's loss gradients (in
    /// [`Mlp::vars`] order) of one update of `side`, without applying them.
    fn gradients(
        &mut self,
        side: usize,
        replay: &ReplayBuffer,
    ) -> Result<(Grads, Grads, UpdateStats)> {
        if replay.is_empty() {
            return Err(ModelError::Config(
                "cannot update from an empty replay buffer".into(),
            ));
        }
        let mut idx = std::mem::take(&mut self.idx);
        replay.sample_into(&mut self.rng, self.cfg.batch_size, &mut idx);
        self.idx = idx;
        self.gather(side, replay);
        self.target_actions(side)?;
        let spec = &self.spec;
        let input = self.cfg.critic_input;
        let (xd, ad, qd) = (
            input.observation_dim(spec),
            spec.action_dim,
            input.q_input_dim(spec),
        );
        let b = &mut self.batch;
        let rows = b.rewards.len();
        let inv = 1.0 / rows as f32;
        let s = &self.sides[side];

        // TD target y = r + γ (1 - done) Q'(S', a') from the target critic (no gradient).
        let xin_next = storage(std::mem::take(&mut b.xin_next));
        let q_next = s.target_critic.view().forward(&xin_next, rows)?.out;
        b.xin_next = take_values(xin_next);
        td_targets(
            &b.rewards,
            &b.not_done,
            &q_next,
            self.cfg.gamma as f32,
            &mut b.y,
        );

        let cv = s.critic.view();
        let av = s.actor.view();
        let xin = storage(std::mem::take(&mut b.xin));
        let obs = storage(std::mem::take(&mut b.own_obs));
        let hid = cv.sizes[1];

        // Actor forward μ(o), and the critic's first pre-activation for both the replayed
        // actions (critic step) and μ(o) (actor step): they differ only in the own-action rows
        // of W1, z1(μ) = z1(a) + (μ - a) W1[own action rows].
        let at = av.forward(&obs, rows)?;
        let mu: Vec<f32> = at.out.iter().map(|v| v.tanh()).collect();
        let z1c = cv.linear(0, &xin, rows)?;
        let w1 = cv.weights(0)?;
        let w_own = &w1[xd * hid..(xd + ad) * hid];
        let mut z1a = z1c.clone();
        let xv = values(&xin);
        for (r, z) in z1a.chunks_exact_mut(hid).enumerate() {
            for (c, w) in w_own.chunks_exact(hid).enumerate() {
                axpy(mu[r * ad + c] - xv[r * qd + xd + c], w, z);
            }
        }

        // Critic: minimise mean (Q(x, a) - y)^2.
        let ct = cv.finish(rows, z1c)?;
        let (mut loss, mut qsum) = (0.0f64, 0.0f64);
        let dq: Vec<f32> = ct
            .out
            .iter()
            .zip(&b.y)
            .map(|(q, y)| {
                let e = q - y;
                loss += f64::from(e * e);
                qsum += f64::from(*q);
                2.0 * e * inv
            })
            .collect();
        let critic_loss_v = (loss / rows as f64) as f32;
        let q_mean = (qsum / rows as f64) as f32;
        let (critic_grads, _) = cv.backward(Some(&xin), &ct, dq, rows)?;

        // Actor: maximise Q(x, μ(o), a_others) (Eq. 4 / 6), other players' actions from
        // replay; the gradient flows through the critic to the action only.
        let qt = cv.finish(rows, z1a)?;
        let actor_loss_v =
            -(qt.out.iter().map(|&q| f64::from(q)).sum::<f64>() / rows as f64) as f32;
        let (_, dz1) = cv.backward(None, &qt, vec![-inv; rows], rows)?;
        let mut dout = vec![0.0f32; rows * ad];
        for r in 0..rows {
            let dz = &dz1[r * hid..(r + 1) * hid];
            for c in 0..ad {
                let dmu = dot(dz, &w_own[c * hid..(c + 1) * hid]);
                let m = mu[r * ad + c];
                dout[r * ad + c] = dmu * (1.0 - m * m);
            }
        }
        let (actor_grads, _) = av.backward(Some(&obs), &at, dout, rows)?;
        drop((cv, av));
        b.xin = take_values(xin);
        b.own_obs = take_values(obs);

        Ok((
            critic_grads,
            actor_grads,
            UpdateStats {
                critic_loss: critic_loss_v,
                actor_loss: actor_loss_v,
                q_mean,
            },
        ))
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

    /// Largest absolute difference, relative to the reference's largest magnitude.
    fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
        assert_eq!(got.len(), want.len());
        let scale = want.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
        got.iter()
            .zip(want)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
            / scale
    }

    #[test]
    fn manual_gradients_match_candle_autograd() {
        // The hand-written forward/backward must give exactly the gradients of the paper's
        // losses as candle's autograd computes them on the same batch.
        use candle_core::Tensor;
        for game in [GameKind::Push, GameKind::Soccer] {
            let spec = game.spec();
            let rb = filled_replay(&spec, 64);
            for input in CriticInput::ALL {
                let cfg = DdpgConfig {
                    critic_input: input,
                    batch_size: 16,
                    actor_adam: AdamConfig {
                        lr: 1e-2,
                        ..AdamConfig::default()
                    },
                    critic_adam: AdamConfig {
                        lr: 1e-2,
                        ..AdamConfig::default()
                    },
                    ..DdpgConfig::default()
                };
                let mut d = Ddpg::new(&spec, cfg, 3).unwrap();
                // Move away from the initialisation (tiny output layers) first.
                for _ in 0..5 {
                    d.update(0, &rb).unwrap();
                    d.update(1, &rb).unwrap();
                }
                for side in 0..2 {
                    let (cg, ag, stats) = d.gradients(side, &rb).unwrap();
                    let (s, b, dev) = (&d.sides[side], &d.batch, &Device::Cpu);
                    let (xd, ad, qd) = (
                        input.observation_dim(&spec),
                        spec.action_dim,
                        input.q_input_dim(&spec),
                    );
                    let rows = b.rewards.len();
                    let xn = matrix(&b.xin_next, qd, dev).unwrap();
                    let qn = to_vec(&s.target_critic.forward(&xn).unwrap()).unwrap();
                    let mut y = Vec::new();
                    td_targets(&b.rewards, &b.not_done, &qn, 0.99, &mut y);
                    let y = Tensor::from_vec(y, (rows, 1), dev).unwrap();
                    let xin = matrix(&b.xin, qd, dev).unwrap();
                    let q = s.critic.forward(&xin).unwrap();
                    let lc = (&q - &y).unwrap().sqr().unwrap().mean_all().unwrap();
                    let lcv = lc.to_scalar::<f32>().unwrap();
                    assert!((lcv - stats.critic_loss).abs() <= 1e-4 * lcv.abs().max(1e-3));
                    let g = lc.backward().unwrap();
                    for (k, v) in s.critic.vars().iter().enumerate() {
                        let want = to_vec(g.get(v).unwrap()).unwrap();
                        let e = rel_diff(&cg[k], &want);
                        assert!(e < 1e-3, "{game:?} {input:?} critic param {k}: {e}");
                    }
                    let o = matrix(&b.own_obs, spec.obs_dim, dev).unwrap();
                    let mu = s.actor.forward(&o).unwrap().tanh().unwrap();
                    let mut parts = vec![xin.narrow(1, 0, xd).unwrap(), mu];
                    if qd > xd + ad {
                        parts.push(xin.narrow(1, xd + ad, qd - xd - ad).unwrap());
                    }
                    let la = s
                        .critic
                        .forward(&Tensor::cat(&parts, 1).unwrap())
                        .unwrap()
                        .mean_all()
                        .unwrap()
                        .neg()
                        .unwrap();
                    let lav = la.to_scalar::<f32>().unwrap();
                    assert!((lav - stats.actor_loss).abs() <= 1e-4 * lav.abs().max(1e-3));
                    let g = la.backward().unwrap();
                    for (k, v) in s.actor.vars().iter().enumerate() {
                        let want = to_vec(g.get(v).unwrap()).unwrap();
                        let e = rel_diff(&ag[k], &want);
                        assert!(e < 1e-3, "{game:?} {input:?} actor param {k}: {e}");
                    }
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
