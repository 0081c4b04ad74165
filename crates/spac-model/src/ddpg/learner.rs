//! [`DdpgLearner`]: (SPAC-)DDPG with its replay buffer and exploration noise, as a
//! [`SelfPlayLearner`].

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use spac_env::{GameSpec, Policy, SIDES, derive_seed};

use crate::Result;
use crate::checkpoint::deterministic_snapshot;
use crate::ddpg::{Ddpg, DdpgConfig};
use crate::explore::Exploration;
use crate::inference::FastActor;
use crate::nstep::NStep;
use crate::replay::{Frozen, ReplayBuffer, Transition};
use crate::selfplay::{Experience, LearnStats, SelfPlayLearner};
use spac_core::{FrozenStep, PolicyVersion, Side, frozen_side};

/// Self-play (SPAC-)DDPG with replay and exploration.
#[derive(Debug)]
pub struct DdpgLearner {
    ddpg: Ddpg,
    replay: ReplayBuffer,
    nstep: NStep,
    explore: Exploration,
    steps: u64,
    update_credit: f64,
    side_obs: [Vec<f32>; 2],
    side_act: [Vec<f32>; 2],
}

impl DdpgLearner {
    /// A learner for `spec`, networks and noise seeded from `seed`.
    pub fn new(spec: &GameSpec, cfg: DdpgConfig, seed: u64) -> Result<DdpgLearner> {
        let replay = ReplayBuffer::new(spec, cfg.replay_capacity)?;
        let nstep = NStep::new(cfg.n_step, cfg.gamma, &replay);
        let explore = Exploration::new(
            cfg.noise.clone(),
            Pcg64Mcg::seed_from_u64(derive_seed(seed, 0xdd9, 1)),
        );
        Ok(DdpgLearner {
            explore,
            nstep,
            ddpg: Ddpg::new(spec, cfg, derive_seed(seed, 0xdd9, 0))?,
            replay,
            steps: 0,
            update_credit: 0.0,
            side_obs: [Vec::new(), Vec::new()],
            side_act: [Vec::new(), Vec::new()],
        })
    }

    /// The algorithm (networks, optimizers).
    pub fn ddpg(&self) -> &Ddpg {
        &self.ddpg
    }

    /// Mutable access to the algorithm (checkpoint loading).
    pub fn ddpg_mut(&mut self) -> &mut Ddpg {
        &mut self.ddpg
    }

    /// The replay buffer.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// Environment steps recorded.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Stores one step of `exp.terminated.len()` environments, environment `i` being n-step
    /// stream `first_stream + i`, and resets the exploration noise where an episode ended.
    /// `frozen` holds the step's opponent-pool columns (`None`: every environment is
    /// self-play); an environment whose side was played by a frozen opponent is stored with
    /// that side and the frozen players' next actions ([`Frozen`]).
    pub(crate) fn store(
        &mut self,
        exp: &Experience<'_>,
        frozen: Option<FrozenStep<'_>>,
        first_stream: usize,
    ) -> Result<()> {
        let spec = self.ddpg.spec();
        let envs = exp.terminated.len();
        let w = crate::collector::widths(spec);
        let (od, ed, ad, np) = (w.obs, w.extra, w.actions, w.rewards);
        if let Some(f) = &frozen {
            crate::error::check_frozen(f, envs, ad)?;
        }
        for i in 0..envs {
            let ended = exp.terminated[i] || exp.truncated[i];
            let t = Transition {
                obs: &exp.obs[i * od..(i + 1) * od],
                extra: &exp.extra[i * ed..(i + 1) * ed],
                actions: &exp.actions[i * ad..(i + 1) * ad],
                rewards: &exp.rewards[i * np..(i + 1) * np],
                next_obs: &exp.next_obs[i * od..(i + 1) * od],
                next_extra: &exp.next_extra[i * ed..(i + 1) * ed],
                terminated: exp.terminated[i],
            };
            let f = frozen.and_then(|f| {
                Some(Frozen {
                    side: frozen_side(f.frozen[i])?,
                    next_actions: &f.next_actions[i * ad..(i + 1) * ad],
                })
            });
            self.nstep
                .push_frozen(first_stream + i, &t, f, ended, &mut self.replay)?;
            if ended {
                self.explore.episode_ended(i * ad..(i + 1) * ad);
            }
        }
        Ok(())
    }

    /// Moves every transition still waiting for its n-step return into the replay buffer (the
    /// streams are cut there: their next steps will not follow).
    pub(crate) fn flush(&mut self) -> Result<()> {
        self.nstep.flush_all(&mut self.replay)
    }

    /// Counts `envs` new environment steps and runs the updates they are due.
    pub(crate) fn train(&mut self, envs: usize) -> Result<Option<LearnStats>> {
        self.steps += envs as u64;
        let cfg = self.ddpg.config();
        if self.steps < cfg.warmup_steps || self.replay.is_empty() {
            return Ok(None);
        }
        self.update_credit += cfg.updates_per_step * envs as f64;
        if !cfg.lr_schedule.is_constant() {
            let f = cfg.lr_schedule.factor(self.steps);
            let (a, c) = (cfg.actor_adam.lr * f, cfg.critic_adam.lr * f);
            for side in 0..SIDES {
                let s = self.ddpg.side_mut(side);
                s.actor_opt.set_lr(a);
                s.critic_opt.set_lr(c);
            }
        }
        let mut stats = LearnStats::default();
        while self.update_credit >= 1.0 {
            self.update_credit -= 1.0;
            for s in self.ddpg.update_pair(&self.replay)? {
                if s.no_data {
                    stats.skipped_no_learning_rows += 1;
                    continue;
                }
                if s.skipped {
                    stats.skipped_nonfinite += 1;
                    continue;
                }
                stats.updates += 1;
                stats.critic_loss += s.critic_loss;
                stats.actor_loss += s.actor_loss;
                stats.q_mean += s.q_mean;
            }
        }
        if stats.updates == 0 && stats.skipped_nonfinite == 0 && stats.skipped_no_learning_rows == 0
        {
            return Ok(None);
        }
        if stats.updates > 0 {
            stats.critic_loss /= stats.updates as f32;
            stats.actor_loss /= stats.updates as f32;
            stats.q_mean /= stats.updates as f32;
        }
        Ok(Some(stats))
    }
}

impl SelfPlayLearner for DdpgLearner {
    fn spec(&self) -> &GameSpec {
        self.ddpg.spec()
    }

    fn act(&mut self, obs: &[f32], explore: bool, actions: &mut [f32]) -> Result<()> {
        let spec = self.ddpg.spec().clone();
        let (od, ad, k) = (spec.obs_dim, spec.action_dim, spec.players_per_side);
        let envs = obs.len() / (spec.players * od);
        crate::error::check_len("observations", obs.len(), envs * spec.players * od)?;
        crate::error::check_len("actions", actions.len(), envs * spec.players * ad)?;
        // Batch every environment's players of one side through that side's actor.
        for side in 0..SIDES {
            let (so, sa) = (&mut self.side_obs[side], &mut self.side_act[side]);
            so.clear();
            for e in 0..envs {
                let p0 = e * spec.players + side * k;
                so.extend_from_slice(&obs[p0 * od..(p0 + k) * od]);
            }
            sa.resize(envs * k * ad, 0.0);
            self.ddpg.act(side, so, sa)?;
            for e in 0..envs {
                let p0 = e * spec.players + side * k;
                actions[p0 * ad..(p0 + k) * ad].copy_from_slice(&sa[e * k * ad..(e + 1) * k * ad]);
            }
        }
        if explore {
            self.explore.perturb(self.steps, actions);
        }
        Ok(())
    }

    fn record(&mut self, exp: &Experience<'_>) -> Result<Option<LearnStats>> {
        self.store(exp, None, 0)?;
        self.train(exp.terminated.len())
    }

    fn record_frozen(
        &mut self,
        exp: &Experience<'_>,
        frozen: FrozenStep<'_>,
    ) -> Result<Option<LearnStats>> {
        self.store(exp, Some(frozen), 0)?;
        self.train(exp.terminated.len())
    }

    fn replace(&mut self, winner: Side, loser: Side) -> Result<()> {
        self.ddpg.replace(winner, loser)
    }

    fn policy(&self, side: usize) -> Result<Box<dyn Policy>> {
        let s = self.ddpg.side(side);
        let snap =
            deterministic_snapshot(&self.ddpg.spec().name, &s.actor, PolicyVersion(s.updates))?;
        Ok(Box::new(FastActor::from_snapshot(&snap)?))
    }
}
