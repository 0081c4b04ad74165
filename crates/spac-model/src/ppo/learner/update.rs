//! The update of [`PpoLearner`]: GAE over the rollout with each side's critic, then `epochs`
//! passes of minibatch steps of the KL-penalty (or clipped) actor loss and the value loss.

use candle_core::Tensor;
use rand::seq::SliceRandom;
use spac_env::SIDES;

use super::super::rollout::SideRollout;
use super::super::{entropy_t, gae, kl_t, log_prob_t, normalise, surrogate_loss};
use super::PpoLearner;
use crate::nets::{matrix, to_vec};
use crate::selfplay::LearnStats;
use crate::{ModelError, Result};

impl PpoLearner {
    /// Trains both sides on the full rollout.
    pub(super) fn update(&mut self) -> Result<LearnStats> {
        let mut stats = LearnStats::default();
        let (mut closs, mut aloss) = (0.0f64, 0.0f64);
        for side in 0..SIDES {
            let (n, c, a) = self.update_side(side)?;
            stats.updates += n;
            closs += c;
            aloss += a;
        }
        if stats.updates > 0 {
            stats.critic_loss = (closs / stats.updates as f64) as f32;
            stats.actor_loss = (aloss / stats.updates as f64) as f32;
        }
        Ok(stats)
    }

    /// `epochs` passes of minibatch updates of `side`'s actor and critic; returns the gradient
    /// steps taken and the summed critic and actor losses.
    fn update_side(&mut self, side: usize) -> Result<(u64, f64, f64)> {
        let PpoLearner {
            spec,
            cfg,
            sides,
            device: dev,
            rng,
            rollout,
            ..
        } = self;
        let (od, ad) = (spec.obs_dim, spec.action_dim);
        let vd = cfg.critic_input.v_input_dim(spec);
        let sr = &rollout.sides[side];
        let s = &mut sides[side];
        let rows = rollout.envs * spec.players_per_side;
        let n = sr.rewards.len();
        if n == 0 {
            return Ok((0, 0.0, 0.0));
        }
        let values = to_vec(&s.critic.forward(&matrix(&sr.x, vd, dev)?)?)?;
        let boot = to_vec(&s.critic.forward(&matrix(&sr.x_boot, vd, dev)?)?)?;
        let (mut adv, mut ret) = (Vec::new(), Vec::new());
        let (gamma, lambda) = (cfg.gamma as f32, cfg.gae_lambda as f32);
        gae(
            &sr.rewards,
            &values,
            &boot,
            &sr.terminated,
            &sr.truncated,
            rows,
            gamma,
            lambda,
            &mut adv,
            &mut ret,
        )?;
        normalise(&mut adv);
        let old_log_std = s.log_std.as_tensor().copy()?;
        let mut idx: Vec<usize> = (0..n).collect();
        let (mut steps, mut closs, mut aloss) = (0u64, 0.0f64, 0.0f64);
        let mut mb = Minibatch::default();
        for _ in 0..cfg.epochs {
            idx.shuffle(rng);
            for chunk in idx.chunks(cfg.minibatch) {
                mb.gather(sr, chunk, &adv, &ret, od, ad, vd);
                let m = chunk.len();
                let o = matrix(&mb.obs, od, dev)?;
                let a = matrix(&mb.actions, ad, dev)?;
                let mu_old = matrix(&mb.mu, ad, dev)?;
                let logp_old = Tensor::from_slice(&mb.logp, m, dev)?;
                let adv_t = Tensor::from_slice(&mb.adv, m, dev)?;
                let ls = s.log_std.as_tensor();
                let mu = s.actor.forward(&o)?.tanh()?;
                let logp = log_prob_t(&a, &mu, ls)?;
                let kl = kl_t(&mu_old, &old_log_std, &mu, ls)?;
                let surrogate = surrogate_loss(cfg.objective, &logp, &logp_old, &adv_t, &kl)?;
                let actor_loss = (surrogate - (entropy_t(ls)? * cfg.entropy_coef)?)?;
                // Adam detaches the gradients from the backward graph (see `Adam::step`).
                s.actor_opt.step(&actor_loss.backward()?)?;

                let x = matrix(&mb.x, vd, dev)?;
                let target = Tensor::from_slice(&mb.ret, (m, 1), dev)?;
                let v = s.critic.forward(&x)?;
                let critic_loss = ((v - target)?.sqr()?.mean_all()? * cfg.value_coef)?;
                s.critic_opt.step(&critic_loss.backward()?)?;

                let (c, a) = (
                    critic_loss.to_scalar::<f32>()?,
                    actor_loss.to_scalar::<f32>()?,
                );
                if !(c.is_finite() && a.is_finite()) {
                    return Err(ModelError::Config(format!(
                        "side {side}: losses became non-finite (critic {c}, actor {a}); lower the learning rates"
                    )));
                }
                closs += c as f64;
                aloss += a as f64;
                steps += 1;
                s.updates += 1;
            }
        }
        Ok((steps, closs, aloss))
    }
}

/// CPU-side columns of one minibatch.
#[derive(Debug, Default)]
struct Minibatch {
    obs: Vec<f32>,
    actions: Vec<f32>,
    mu: Vec<f32>,
    logp: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    x: Vec<f32>,
}

impl Minibatch {
    #[allow(clippy::too_many_arguments)]
    fn gather(
        &mut self,
        sr: &SideRollout,
        idx: &[usize],
        adv: &[f32],
        ret: &[f32],
        od: usize,
        ad: usize,
        vd: usize,
    ) {
        for v in [
            &mut self.obs,
            &mut self.actions,
            &mut self.mu,
            &mut self.logp,
            &mut self.adv,
            &mut self.ret,
            &mut self.x,
        ] {
            v.clear();
        }
        for &i in idx {
            self.obs.extend_from_slice(&sr.obs[i * od..(i + 1) * od]);
            self.actions
                .extend_from_slice(&sr.actions[i * ad..(i + 1) * ad]);
            self.mu.extend_from_slice(&sr.mu[i * ad..(i + 1) * ad]);
            self.x.extend_from_slice(&sr.x[i * vd..(i + 1) * vd]);
            self.logp.push(sr.logp[i]);
            self.adv.push(adv[i]);
            self.ret.push(ret[i]);
        }
    }
}
