//! Self-play DDPG and SPAC-DDPG: one deterministic actor and one critic per side, target
//! networks with soft updates, and a TD target that queries the target actors of *both* sides
//! (paper Eq. 5 and 7). DDPG and SPAC differ only in [`DdpgConfig::critic_input`]:
//! `Local` is the self-play DDPG baseline, `State` SPAC with the opponent's observations (Eq. 4-5),
//! `StateAndActions` full SPAC (Eq. 6-7).
//!
//! Teammates (soccer) share their side's actor and critic: every player of the side contributes
//! one row per sampled transition.
//!
//! Opponent pools: a replay entry played against a frozen opponent ([`crate::replay::Frozen`])
//! trains only the other side, the *learning side*: a side's minibatches are drawn from the
//! entries it learns from ([`ReplayBuffer::sample_side_into`]), and in the learning side's TD
//! target `Q'_i(S', μ'_i(o'_i), a'_j)` the frozen side's next actions `a'_j` are the frozen
//! policy's recorded ones instead of side `j`'s target actor's (a `StateAndActions` critic is
//! the only one that sees them). The current-state critic input has the actions taken, the
//! frozen side's included.

use candle_core::Device;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use spac_core::Side;
use spac_env::GameSpec;

use crate::adam::Adam;
use crate::nets::{self, Activation, Mlp};
use crate::replay::ReplayBuffer;
use crate::{ModelError, Result};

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
    /// The exponential moving average of the actor's weights
    /// ([`DdpgConfig::average_actor_env_steps`]; `None` when off).
    pub average_actor: Option<Mlp>,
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
    /// A loss or a gradient was not finite: nothing was applied (weights, optimizer state and
    /// targets untouched).
    pub skipped: bool,
    /// The side had no entry to learn from (every stored entry was played against a frozen
    /// copy of it): nothing was computed or applied, the losses are 0.
    pub no_data: bool,
}

/// The stats of an update that had no entry to learn from.
fn no_data() -> UpdateStats {
    UpdateStats {
        no_data: true,
        ..UpdateStats::default()
    }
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
    /// Per sampled transition its frozen code, when the critic sees the other players' actions
    /// and the replay buffer holds frozen entries (empty otherwise).
    frozen: Vec<u8>,
    /// With `frozen`: per sampled transition the frozen players' next actions
    /// (`players * action_dim`).
    frozen_next: Vec<f32>,
}

/// Self-play (SPAC-)DDPG for both sides of a game.
#[derive(Debug)]
pub struct Ddpg {
    spec: GameSpec,
    cfg: DdpgConfig,
    sides: [DdpgSide; 2],
    rng: Pcg64Mcg,
    idx: Vec<usize>,
    batch: Batch,
    helper: helper::Helper,
    /// `γ^k` for `k < n_step`: an `h`-step transition's `not_done` factor is `γ^(h-1)`.
    gamma_pow: Vec<f32>,
    /// Both sides' target actions (tanh applied) at the next observations of the sampled
    /// transitions `idx`, when already computed for them ([`Ddpg::update_pair`]).
    next_actions: Option<[Vec<f32>; 2]>,
    /// Per side, per player of the side: the copies that assemble its critic input row.
    row_runs: [Vec<Vec<crate::critic::Run>>; 2],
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
        average_actor: if cfg.average_actor_env_steps > 0 {
            Some(actor.deep_clone()?)
        } else {
            None
        },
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
        let gamma_pow = (0..cfg.n_step)
            .map(|k| (cfg.gamma as f32).powi(k as i32))
            .collect();
        let row_runs = [0, 1].map(|side| {
            spec.players_of(side)
                .map(|p| crate::critic::q_row_runs(cfg.critic_input, spec, p))
                .collect()
        });
        Ok(Ddpg {
            gamma_pow,
            spec: spec.clone(),
            cfg,
            sides,
            rng,
            idx: Vec::new(),
            batch: Batch::default(),
            helper: helper::Helper::default(),
            next_actions: None,
            row_runs,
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
        // The manual forward pass of the update path (no tensor graph, no per-op overhead).
        let x = nets::storage(obs.to_vec());
        let a = self.sides[side].actor.view().forward(&x, rows)?;
        for (o, a) in out.iter_mut().zip(&a.out) {
            *o = nets::tanh(*a);
        }
        Ok(())
    }

    /// One update of `side`: a critic TD step, an actor step through the critic, soft updates
    /// of both targets, on a minibatch of the entries `side` learns from. Needs at least one
    /// stored transition; when none is one `side` learns from (every entry was played against a
    /// frozen copy of it) nothing is done and [`UpdateStats::no_data`] says so.
    ///
    /// Forward and backward passes are computed by hand on CPU buffers (candle's gemm for the
    /// matrix products, no autograd graph): the target networks and the TD target need no
    /// gradient, and the actor step back-propagates through the critic to the action only.
    /// The actor step uses the critic's weights from before this update's critic step.
    pub fn update(&mut self, side: usize, replay: &ReplayBuffer) -> Result<UpdateStats> {
        self.sample_for(side, replay)?;
        if self.idx.is_empty() {
            return Ok(no_data());
        }
        self.step(side, replay)
    }

    /// One update of each side.
    ///
    /// While the replay buffer holds only self-play entries, both sides train on one shared
    /// minibatch and both sides' target actions are computed once, from the target actors
    /// before either side's step (a documented deviation from two independent samples: the
    /// same batch size and update ratio, half the target-actor passes and replay reads).
    ///
    /// Once it holds entries played against a frozen opponent, the sides' eligible entries
    /// differ (a side never learns from a game its frozen copy played), so each side draws its
    /// own minibatch, uniformly from the entries it learns from (exact per-side index sets, no
    /// rejection sampling: [`ReplayBuffer::sample_side_into`]), and computes its own target
    /// actions: side 0's update, then side 1's, exactly two [`Ddpg::update`]s. A side with no
    /// entry to learn from is skipped ([`UpdateStats::no_data`]).
    pub fn update_pair(&mut self, replay: &ReplayBuffer) -> Result<[UpdateStats; 2]> {
        if replay.has_frozen() {
            let first = self.update(0, replay)?;
            let second = self.update(1, replay)?;
            return Ok([first, second]);
        }
        self.sample(replay)?;
        let first = self.step(0, replay)?;
        let second = self.step(1, replay)?;
        Ok([first, second])
    }

    /// Samples the minibatch of the next [`Ddpg::step`]s from every stored entry.
    fn sample(&mut self, replay: &ReplayBuffer) -> Result<()> {
        if replay.is_empty() {
            return Err(ModelError::Usage(
                "cannot update from an empty replay buffer".into(),
            ));
        }
        let mut idx = std::mem::take(&mut self.idx);
        replay.sample_into(&mut self.rng, self.cfg.batch_size, &mut idx);
        self.idx = idx;
        self.next_actions = None;
        Ok(())
    }

    /// Samples the minibatch of `side`'s next [`Ddpg::step`] from the entries it learns from
    /// (empty when there is none): [`Ddpg::sample`]'s draws while no entry was played against a
    /// frozen `side`.
    fn sample_for(&mut self, side: usize, replay: &ReplayBuffer) -> Result<()> {
        if replay.is_empty() {
            return Err(ModelError::Usage(
                "cannot update from an empty replay buffer".into(),
            ));
        }
        let s = Side::from_index(side).ok_or(ModelError::NoSide(side))?;
        let mut idx = std::mem::take(&mut self.idx);
        replay.sample_side_into(&mut self.rng, self.cfg.batch_size, s, &mut idx);
        self.idx = idx;
        self.next_actions = None;
        Ok(())
    }

    /// One update of `side` on the sampled minibatch.
    fn step(&mut self, side: usize, replay: &ReplayBuffer) -> Result<UpdateStats> {
        let (critic_grads, actor_grads, mut stats) = self.gradients(side, replay)?;
        // Checked before any optimizer step: one bad batch must not make the weights
        // non-finite (they could then never be checkpointed or recovered).
        if !(stats.critic_loss.is_finite()
            && stats.actor_loss.is_finite()
            && nets::all_finite(&critic_grads)
            && nets::all_finite(&actor_grads))
        {
            stats.skipped = true;
            return Ok(stats);
        }
        let tau = self.cfg.tau;
        let s = &mut self.sides[side];
        // Each optimizer step also moves its target network (one pass over the parameters).
        s.critic_opt
            .step_values_and_track(&critic_grads, &s.critic, &s.target_critic, tau)?;
        s.actor_opt
            .step_values_and_track(&actor_grads, &s.actor, &s.target_actor, tau)?;
        s.updates += 1;
        if let Some(avg) = &s.average_actor {
            avg.soft_update_from(&s.actor, self.cfg.average_rate(s.updates))?;
        }
        Ok(stats)
    }

    /// Self-play replacement: `loser` becomes a copy of `winner` (actor, critic, both targets);
    /// the loser's optimizer state is reset.
    pub fn replace(&mut self, winner: Side, loser: Side) -> Result<()> {
        if winner == loser {
            return Err(ModelError::Usage(format!(
                "cannot replace {loser} with itself"
            )));
        }
        let [s0, s1] = &mut self.sides;
        let (w, l) = if winner == Side::Zero {
            (&*s0, s1)
        } else {
            (&*s1, s0)
        };
        l.actor.copy_from(&w.actor)?;
        l.critic.copy_from(&w.critic)?;
        l.target_actor.copy_from(&w.target_actor)?;
        l.target_critic.copy_from(&w.target_critic)?;
        if let (Some(la), Some(wa)) = (&l.average_actor, &w.average_actor) {
            la.copy_from(wa)?;
        }
        l.actor_opt.reset()?;
        l.critic_opt.reset()?;
        Ok(())
    }

    /// Mutable access to a side (checkpoint loading).
    pub fn side_mut(&mut self, side: usize) -> &mut DdpgSide {
        &mut self.sides[side]
    }
}

mod config;
mod grads;
mod helper;
pub mod learner;
mod lr_schedule;
pub mod save;
pub(crate) mod trainer;

pub use config::DdpgConfig;
pub use grads::PARALLEL_ROWS;
pub use lr_schedule::LrSchedule;

#[cfg(test)]
mod tests;
