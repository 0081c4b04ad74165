//! The update of [`PpoLearner`]: GAE over the rollout with each side's critic, then `epochs`
//! passes of minibatch steps of the KL-penalty (or clipped) actor loss and the value loss.
//! Forward passes and gradients are computed by hand on CPU buffers ([`super::super::grads`]),
//! without a candle graph, and applied with [`crate::adam::Adam::step_values`].
//!
//! Rows a frozen opponent played for the side ([`super::super::rollout::SideRollout::learn`])
//! are in GAE (it runs over every row) but not in the advantage normalisation nor in any
//! minibatch; a rollout of such rows only leaves the side untouched. With every row learning the
//! update is the one without opponent pools, draw for draw.

use rand::seq::SliceRandom;
use spac_env::SIDES;

use super::super::grads::{ActorBatch, ActorLoss, Scratch, actor_gradients, critic_gradients};
use super::super::rollout::SideRollout;
use super::super::{gae, normalise};
use super::PpoLearner;
use crate::Result;
use crate::nets::{all_finite, storage, take_values, to_vec, with_values};
use crate::selfplay::LearnStats;

impl PpoLearner {
    /// Trains both sides on the full rollout, each on the rows it learns from (a side without
    /// any is counted in [`LearnStats::skipped_no_learning_rows`]).
    pub(super) fn update(&mut self) -> Result<LearnStats> {
        let mut stats = LearnStats::default();
        let (mut closs, mut aloss) = (0.0f64, 0.0f64);
        for side in 0..SIDES {
            let Some((n, c, a, skipped)) = self.update_side(side)? else {
                stats.skipped_no_learning_rows += 1;
                continue;
            };
            stats.updates += n;
            stats.skipped_nonfinite += skipped;
            closs += c;
            aloss += a;
        }
        if stats.updates > 0 {
            stats.critic_loss = (closs / stats.updates as f64) as f32;
            stats.actor_loss = (aloss / stats.updates as f64) as f32;
        }
        Ok(stats)
    }

    /// `epochs` passes of minibatch updates of `side`'s actor and critic over its learning
    /// rows; returns the gradient steps taken, the summed critic and actor losses, and the
    /// minibatch steps skipped for a non-finite loss or gradient (nothing applied). `None` when
    /// the rollout has rows but none `side` learns from (nothing computed or applied, no random
    /// draw).
    fn update_side(&mut self, side: usize) -> Result<Option<(u64, f64, f64, u64)>> {
        let PpoLearner {
            spec,
            cfg,
            sides,
            explore,
            rollout,
            buffers,
            ..
        } = self;
        let (od, ad) = (spec.obs_dim, spec.action_dim);
        let vd = cfg.critic_input.v_input_dim(spec);
        let sr = &mut rollout.sides[side];
        let s = &mut sides[side];
        let rows = rollout.envs * spec.players_per_side;
        let n = sr.rewards.len();
        if n == 0 {
            return Ok(Some((0, 0.0, 0.0, 0)));
        }
        // The rows the side learns from (`None`: all of them, the case without frozen rows).
        let learning: Option<Vec<usize>> =
            (!sr.learn.iter().all(|&l| l)).then(|| (0..n).filter(|&i| sr.learn[i]).collect());
        if learning.as_ref().is_some_and(|l| l.is_empty()) {
            return Ok(None);
        }
        let (values, boot) = {
            let cv = s.critic.view();
            let pass = |x: &mut Vec<f32>| -> Result<Vec<f32>> {
                let st = storage(std::mem::take(x));
                let out = cv.forward(&st, n);
                *x = take_values(st);
                Ok(out?.out)
            };
            (pass(&mut sr.x)?, pass(&mut sr.x_boot)?)
        };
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
        let mut idx: Vec<usize> = match learning {
            None => {
                normalise(&mut adv);
                (0..n).collect()
            }
            Some(rows) => {
                // Normalised over the learning rows only (the others are never read).
                let mut a: Vec<f32> = rows.iter().map(|&i| adv[i]).collect();
                normalise(&mut a);
                for (&i, v) in rows.iter().zip(a) {
                    adv[i] = v;
                }
                rows
            }
        };
        let old_log_std = to_vec(s.log_std.as_tensor())?;
        let (mut steps, mut closs, mut aloss, mut skipped) = (0u64, 0.0f64, 0.0f64, 0u64);
        let (mb, scratch) = (&mut buffers.minibatch, &mut buffers.scratch);
        let loss = ActorLoss {
            objective: cfg.objective,
            entropy_coef: cfg.entropy_coef as f32,
            old_log_std: &old_log_std,
        };
        for _ in 0..cfg.epochs {
            idx.shuffle(explore.rng());
            for chunk in idx.chunks(cfg.minibatch) {
                mb.gather(sr, chunk, &adv, &ret, od, ad, vd);
                mb.log_std.clear();
                with_values(s.log_std.as_tensor(), |v| mb.log_std.extend_from_slice(v))?;
                let obs = storage(std::mem::take(&mut mb.obs));
                let actor = actor_gradients(
                    &s.actor,
                    &mb.log_std,
                    loss,
                    ActorBatch {
                        obs: &obs,
                        actions: &mb.actions,
                        mu_old: &mb.mu,
                        logp_old: &mb.logp,
                        adv: &mb.adv,
                    },
                    scratch,
                );
                mb.obs = take_values(obs);
                let x = storage(std::mem::take(&mut mb.x));
                let critic = critic_gradients(&s.critic, &x, &mb.ret, cfg.value_coef as f32);
                mb.x = take_values(x);
                let ((ag, a), (cg, c)) = (actor?, critic?);
                // Checked before the optimizer steps: the weights stay finite.
                if !(c.is_finite() && a.is_finite() && all_finite(&ag) && all_finite(&cg)) {
                    skipped += 1;
                    continue;
                }
                s.actor_opt.step_values(&ag)?;
                s.critic_opt.step_values(&cg)?;
                closs += c as f64;
                aloss += a as f64;
                steps += 1;
                s.updates += 1;
            }
        }
        Ok(Some((steps, closs, aloss, skipped)))
    }
}

/// Buffers of the minibatch steps, kept by the learner from one update to the next.
#[derive(Debug, Default)]
pub(super) struct UpdateBuffers {
    minibatch: Minibatch,
    scratch: Scratch,
}

/// CPU-side columns of one minibatch, and the log-std it is evaluated at.
#[derive(Debug, Default)]
struct Minibatch {
    obs: Vec<f32>,
    actions: Vec<f32>,
    mu: Vec<f32>,
    logp: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    x: Vec<f32>,
    log_std: Vec<f32>,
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
