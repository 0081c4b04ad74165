//! [`PpoLearner`]: self-play (SPAC-)PPO as a [`SelfPlayLearner`].
//!
//! `act(explore = true)` samples every player's action from its side's Gaussian policy (one
//! batched actor pass per side over all environments) and remembers the samples, means and
//! log-probabilities; `record` stores the step (building each row's value-critic input) and,
//! once every environment has [`PpoConfig::rollout`] steps, updates both sides and clears the
//! rollout. State values are computed at update time in one batched critic pass per side (the
//! critic does not change during a rollout, so they equal values computed while acting).
//!
//! Truncation: where an episode is truncated, and at the rollout's last step, GAE bootstraps
//! from the value of the observation after the step (the final one where the episode ended).
//! For a `StateAndActions` critic that value needs the other players' actions at that
//! observation, which were never played: they are sampled from the current policies, except a
//! frozen opponent's, whose recorded next actions are used. At a termination nothing is
//! bootstrapped.
//!
//! Opponent pools: in a step where a side was played by a frozen opponent
//! ([`spac_core::Transitions::frozen`]), that side's rows are stored (GAE runs over every row)
//! but contribute nothing to its update: not to its policy, value or entropy losses, nor to its
//! advantage normalisation. A side with no learning row in the rollout is not updated at all
//! ([`LearnStats::skipped_no_learning_rows`]).
//!
//! Replacement: the loser gets copies of the winner's actor, log-std and critic, and fresh
//! optimizers. PPO is on-policy, so the rollout in progress (collected partly by the replaced
//! policy) is discarded and collection starts afresh.

use candle_core::{Device, Tensor, Var};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use spac_env::{GameSpec, SIDES, derive_seed};

use super::rollout::{Pending, Rollout};
use super::{PpoConfig, sizes};
use crate::adam::{Adam, AdamConfig};

use crate::critic::{CriticInput, observation_part, others_actions_part};
use crate::error::check_len;
use crate::explore::Exploration;

use crate::nets::{Mlp, matrix, to_vec};
use crate::selfplay::{Experience, LearnStats};
use crate::{ModelError, Result};
use spac_core::FrozenStep;

mod selfplay;
mod update;

/// One side's networks and optimizers.
#[derive(Debug)]
pub struct PpoSide {
    /// Mean network: `tanh(actor(o))` is the policy's mean.
    pub actor: Mlp,
    /// State-independent log standard deviation, shape `(action_dim)`.
    pub log_std: Var,
    /// Value critic `V(x)`, input as [`CriticInput::v_input_dim`].
    pub critic: Mlp,
    /// Optimizer of the actor and the log-std.
    pub actor_opt: Adam,
    /// Optimizer of the critic.
    pub critic_opt: Adam,
    /// Gradient steps applied to this side.
    pub updates: u64,
}

fn new_side(spec: &GameSpec, cfg: &PpoConfig, rng: &mut Pcg64Mcg, dev: &Device) -> Result<PpoSide> {
    let ad = spec.action_dim;
    let actor = Mlp::new(
        &sizes(spec.obs_dim, &cfg.actor_hidden, ad),
        cfg.activation,
        0.01,
        rng,
        dev,
    )?;
    let critic = Mlp::new(
        &sizes(cfg.critic_input.v_input_dim(spec), &cfg.critic_hidden, 1),
        cfg.activation,
        0.01,
        rng,
        dev,
    )?;
    let log_std = Var::from_tensor(&Tensor::from_vec(
        vec![cfg.init_log_std as f32; ad],
        ad,
        dev,
    )?)?;
    let mut actor_vars = actor.vars();
    actor_vars.push(log_std.clone());
    let adam = |lr: f64| AdamConfig {
        lr,
        ..AdamConfig::default()
    };
    Ok(PpoSide {
        actor_opt: Adam::new(actor_vars, adam(cfg.actor_lr))?,
        critic_opt: Adam::new(critic.vars(), adam(cfg.critic_lr))?,
        actor,
        log_std,
        critic,
        updates: 0,
    })
}

/// Self-play (SPAC-)PPO for both sides of a game, with its rollout buffer.
#[derive(Debug)]
pub struct PpoLearner {
    spec: GameSpec,
    cfg: PpoConfig,
    sides: [PpoSide; 2],
    device: Device,
    explore: Exploration,
    pending: Option<Pending>,
    rollout: Rollout,
    /// Minibatch buffers reused by every update.
    buffers: update::UpdateBuffers,
    steps: u64,
}

impl PpoLearner {
    /// A learner for `spec`, networks and sampling seeded from `seed`.
    pub fn new(spec: &GameSpec, cfg: PpoConfig, seed: u64) -> Result<PpoLearner> {
        cfg.validate()?;
        if spec.players_per_side == 0 || spec.players != SIDES * spec.players_per_side {
            return Err(ModelError::Config(format!(
                "{}: {} players cannot form two sides of {}",
                spec.name, spec.players, spec.players_per_side
            )));
        }
        let device = Device::Cpu;
        let mut init = Pcg64Mcg::seed_from_u64(derive_seed(seed, 0x990, 0));
        let sides = [
            new_side(spec, &cfg, &mut init, &device)?,
            new_side(spec, &cfg, &mut init, &device)?,
        ];
        Ok(PpoLearner {
            spec: spec.clone(),
            cfg,
            sides,
            device,
            explore: Exploration::new(
                crate::noise::NoiseConfig::default(),
                Pcg64Mcg::seed_from_u64(derive_seed(seed, 0x990, 1)),
            ),
            pending: None,
            rollout: Rollout::default(),
            buffers: update::UpdateBuffers::default(),
            steps: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }

    /// One side's networks (`side` 0 or 1).
    pub fn side(&self, side: usize) -> Result<&PpoSide> {
        self.sides.get(side).ok_or_else(|| bad_side(side))
    }

    /// One side's networks and optimizers, mutably (checkpoint loading).
    pub fn side_mut(&mut self, side: usize) -> Result<&mut PpoSide> {
        self.sides.get_mut(side).ok_or_else(|| bad_side(side))
    }

    /// Environment steps recorded (summed over environments).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Steps per environment in the rollout being collected.
    pub fn rollout_len(&self) -> usize {
        self.rollout.steps
    }

    /// The rollout being collected (tests).
    #[cfg(test)]
    pub(crate) fn rollout(&self) -> &Rollout {
        &self.rollout
    }

    #[cfg(test)]
    pub(crate) fn pending(&self) -> Option<&Pending> {
        self.pending.as_ref()
    }

    /// Forgets the rollout in progress (and any pending exploring `act`).
    pub fn clear_rollout(&mut self) {
        self.rollout.clear();
        self.pending = None;
    }

    /// Policy means `tanh(actor(o))` of `side` for `obs` (`rows * obs_dim`), `rows * action_dim`.
    fn means(&self, side: usize, obs: &[f32]) -> Result<Vec<f32>> {
        let o = matrix(obs, self.spec.obs_dim, &self.device)?;
        to_vec(&self.sides[side].actor.forward(&o)?.tanh()?)
    }

    /// Samples `N(mu, σ²)` row by row into `actions`; log-probabilities into `logp`.
    fn sample(
        &mut self,
        side: usize,
        mu: &[f32],
        actions: &mut Vec<f32>,
        logp: &mut Vec<f32>,
    ) -> Result<()> {
        let log_std = to_vec(self.sides[side].log_std.as_tensor())?;
        let ad = self.spec.action_dim;
        actions.clear();
        logp.clear();
        actions.resize(mu.len(), 0.0);
        for (m, a) in mu.chunks_exact(ad).zip(actions.chunks_exact_mut(ad)) {
            logp.push(self.explore.sample(m, &log_std, a));
        }
        Ok(())
    }

    /// Joint actions (`[envs, players, action_dim]`, clipped to [-1, 1]) sampled from the current
    /// policies at `obs`, for the environments in `need` (zeros elsewhere).
    fn sample_joint(&mut self, obs: &[f32], need: &[bool]) -> Result<Vec<f32>> {
        let spec = self.spec.clone();
        let (od, ad, k) = (spec.obs_dim, spec.action_dim, spec.players_per_side);
        let mut joint = vec![0.0; need.len() * spec.joint_action_dim()];
        let envs: Vec<usize> = (0..need.len()).filter(|&e| need[e]).collect();
        let (mut acts, mut logp) = (Vec::new(), Vec::new());
        for side in 0..SIDES {
            let mut rows = Vec::with_capacity(envs.len() * k * od);
            for &e in &envs {
                let p0 = e * spec.players + side * k;
                rows.extend_from_slice(&obs[p0 * od..(p0 + k) * od]);
            }
            let mu = self.means(side, &rows)?;
            self.sample(side, &mu, &mut acts, &mut logp)?;
            for (j, &e) in envs.iter().enumerate() {
                let p0 = e * spec.players + side * k;
                for (dst, src) in joint[p0 * ad..(p0 + k) * ad]
                    .iter_mut()
                    .zip(&acts[j * k * ad..(j + 1) * k * ad])
                {
                    *dst = src.clamp(-1.0, 1.0);
                }
            }
        }
        Ok(joint)
    }

    /// Stores `exp` with the log-probabilities and means of the exploring `act` before it.
    fn record_pending(
        &mut self,
        exp: &Experience<'_>,
        frozen: Option<FrozenStep<'_>>,
    ) -> Result<Option<LearnStats>> {
        let Some(p) = self.pending.take() else {
            return Err(ModelError::Usage(
                "record needs a preceding exploring act".into(),
            ));
        };
        if exp.obs != p.obs.as_slice() {
            return Err(ModelError::Usage(
                "record's observations are not those of the last exploring act".into(),
            ));
        }
        self.store(exp, &p.logp, &p.mu, frozen)
    }

    /// Stores one step sampled with log-probabilities `logp` (`[envs, players]`) and policy
    /// means `mu` (`[envs, players, action_dim]`) — from `act`, or a worker's batch — and
    /// updates both sides when the rollout is complete. `frozen` holds the step's
    /// opponent-pool columns (`None`: every environment is self-play): a frozen side's rows are
    /// marked as not learning, and its recorded next actions enter the other side's bootstrap
    /// critic inputs.
    pub(crate) fn store(
        &mut self,
        exp: &Experience<'_>,
        logp: &[f32],
        mu: &[f32],
        frozen: Option<FrozenStep<'_>>,
    ) -> Result<Option<LearnStats>> {
        let spec = self.spec.clone();
        let input = self.cfg.critic_input;
        let envs = exp.terminated.len();
        let w = crate::collector::widths(&spec);
        // `ed`: one side's extra state (`w.extra` is both sides').
        let (od, ed, ja) = (w.obs, spec.extra_state_dim, w.actions);
        check_len("experience observations", exp.obs.len(), envs * od)?;
        check_len(
            "experience next observations",
            exp.next_obs.len(),
            envs * od,
        )?;
        check_len("experience extra state", exp.extra.len(), envs * w.extra)?;
        check_len(
            "experience next extra state",
            exp.next_extra.len(),
            envs * w.extra,
        )?;
        check_len("experience actions", exp.actions.len(), envs * ja)?;
        check_len("experience rewards", exp.rewards.len(), envs * spec.players)?;
        check_len("experience terminated", exp.terminated.len(), envs)?;
        check_len("experience truncated", exp.truncated.len(), envs)?;
        check_len("log-probabilities", logp.len(), envs * spec.players)?;
        check_len("policy means", mu.len(), envs * ja)?;
        if let Some(f) = &frozen {
            crate::error::check_frozen(f, envs, ja)?;
        }
        // Per environment, the side a frozen opponent played.
        let frozen_side = |e: usize| frozen.and_then(|f| spac_core::frozen_side(f.frozen[e]));
        if self.rollout.steps == 0 {
            self.rollout.envs = envs;
        } else if self.rollout.envs != envs {
            return Err(ModelError::Shape {
                what: "environments in the rollout",
                expected: self.rollout.envs,
                got: envs,
            });
        }
        let last = self.rollout.steps + 1 >= self.cfg.rollout;
        let need: Vec<bool> = (0..envs)
            .map(|e| !exp.terminated[e] && (exp.truncated[e] || last))
            .collect();
        let mut joint_next = if input == CriticInput::StateAndActions && need.contains(&true) {
            self.sample_joint(exp.next_obs, &need)?
        } else {
            vec![0.0; envs * ja]
        };
        if input == CriticInput::StateAndActions
            && let Some(f) = &frozen
        {
            // A frozen opponent's next actions are known: the other side's critic gets them.
            let ad = spec.action_dim;
            for e in (0..envs).filter(|&e| need[e]) {
                if let Some(side) = frozen_side(e) {
                    let ps = spec.players_of(side.index());
                    let span = (e * spec.players + ps.start) * ad..(e * spec.players + ps.end) * ad;
                    for (dst, src) in joint_next[span.clone()]
                        .iter_mut()
                        .zip(&f.next_actions[span])
                    {
                        *dst = src.clamp(-1.0, 1.0);
                    }
                }
            }
        }
        let joint: Vec<f32> = exp.actions.iter().map(|a| a.clamp(-1.0, 1.0)).collect();
        let vd = input.v_input_dim(&spec);
        for side in 0..SIDES {
            let sr = &mut self.rollout.sides[side];
            let (pod, ad) = (spec.obs_dim, spec.action_dim);
            // The side's rows, (environment, player of the side), in the order it trains on.
            for e in 0..envs {
                for player in spec.players_of(side) {
                    let g = e * spec.players + player;
                    sr.obs.extend_from_slice(&exp.obs[g * pod..(g + 1) * pod]);
                    sr.actions
                        .extend_from_slice(&exp.actions[g * ad..(g + 1) * ad]);
                    sr.mu.extend_from_slice(&mu[g * ad..(g + 1) * ad]);
                    sr.logp.push(logp[g]);
                }
            }
            for e in 0..envs {
                let (o, no) = (
                    &exp.obs[e * od..(e + 1) * od],
                    &exp.next_obs[e * od..(e + 1) * od],
                );
                let x_side = (e * SIDES + side) * ed..(e * SIDES + side + 1) * ed;
                let (ex, nex) = (&exp.extra[x_side.clone()], &exp.next_extra[x_side]);
                let (j, nj) = (
                    &joint[e * ja..(e + 1) * ja],
                    &joint_next[e * ja..(e + 1) * ja],
                );
                for player in spec.players_of(side) {
                    let at = sr.x.len();
                    sr.x.resize(at + vd, 0.0);
                    critic_row(input, &spec, player, o, ex, j, &mut sr.x[at..]);
                    sr.x_boot.resize(at + vd, 0.0);
                    if need[e] {
                        critic_row(input, &spec, player, no, nex, nj, &mut sr.x_boot[at..]);
                    }
                    sr.rewards.push(exp.rewards[e * spec.players + player]);
                    sr.terminated.push(exp.terminated[e]);
                    sr.truncated.push(exp.truncated[e]);
                    sr.learn
                        .push(frozen_side(e).is_none_or(|s| s.index() != side));
                }
            }
        }
        self.rollout.steps += 1;
        self.steps += envs as u64;
        if !last {
            return Ok(None);
        }
        let stats = self.update();
        self.rollout.clear();
        stats.map(Some)
    }
}

fn bad_side(side: usize) -> ModelError {
    ModelError::NoSide(side)
}

/// Writes row `(player, side)`'s value-critic input: observation part from `obs`/`extra`
/// (the side's extra state), other players' actions from `joint` (already clipped).
fn critic_row(
    input: CriticInput,
    spec: &GameSpec,
    player: usize,
    obs: &[f32],
    extra: &[f32],
    joint: &[f32],
    out: &mut [f32],
) {
    let xd = input.observation_dim(spec);
    let (x, a) = out.split_at_mut(xd);
    observation_part(input, spec, player, obs, extra, x);
    others_actions_part(input, spec, player, joint, a);
}
