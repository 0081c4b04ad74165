//! [`PpoLearner`] as a [`SelfPlayLearner`]: acting, recording, replacement and its policies.

use spac_core::{FrozenStep, Side};
use spac_env::{GameSpec, Policy, SIDES};

use super::super::rollout::Pending;
use super::PpoLearner;
use crate::checkpoint::gaussian_snapshot;
use crate::error::check_len;
use crate::inference::FastActor;
use crate::selfplay::{Experience, LearnStats, SelfPlayLearner};
use crate::{ModelError, Result};

impl SelfPlayLearner for PpoLearner {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }

    fn act(&mut self, obs: &[f32], explore: bool, actions: &mut [f32]) -> Result<()> {
        let spec = self.spec.clone();
        let (od, ad, k) = (spec.obs_dim, spec.action_dim, spec.players_per_side);
        let envs = obs.len().checked_div(spec.players * od).unwrap_or(0);
        if envs == 0 {
            return Err(ModelError::Usage(
                "act needs at least one environment".into(),
            ));
        }
        check_len("observations", obs.len(), envs * spec.players * od)?;
        check_len("actions", actions.len(), envs * spec.players * ad)?;
        let mut pending = Pending {
            obs: obs.to_vec(),
            ..Pending::default()
        };
        if explore {
            pending.logp = vec![0.0; envs * spec.players];
            pending.mu = vec![0.0; envs * spec.players * ad];
        }
        // Batch every environment's players of one side through that side's actor.
        let mut side_obs = Vec::with_capacity(envs * k * od);
        for side in 0..SIDES {
            side_obs.clear();
            for e in 0..envs {
                let p0 = e * spec.players + side * k;
                side_obs.extend_from_slice(&obs[p0 * od..(p0 + k) * od]);
            }
            let mu = self.means(side, &side_obs)?;
            let (mut a, mut lp) = (Vec::new(), Vec::new());
            if explore {
                self.sample(side, &mu, &mut a, &mut lp)?;
            }
            let sa = if explore { &a } else { &mu };
            for e in 0..envs {
                let p0 = e * spec.players + side * k;
                let rows = e * k..(e + 1) * k;
                actions[p0 * ad..(p0 + k) * ad]
                    .copy_from_slice(&sa[rows.start * ad..rows.end * ad]);
                if explore {
                    pending.mu[p0 * ad..(p0 + k) * ad]
                        .copy_from_slice(&mu[rows.start * ad..rows.end * ad]);
                    pending.logp[p0..p0 + k].copy_from_slice(&lp[rows]);
                }
            }
        }
        if explore {
            self.pending = Some(pending);
        }
        Ok(())
    }

    fn record(&mut self, exp: &Experience<'_>) -> Result<Option<LearnStats>> {
        self.record_pending(exp, None)
    }

    fn record_frozen(
        &mut self,
        exp: &Experience<'_>,
        frozen: FrozenStep<'_>,
    ) -> Result<Option<LearnStats>> {
        // The frozen side's rows are masked out of its losses: its log-probabilities (of
        // actions it did not play) are never used.
        self.record_pending(exp, Some(frozen))
    }

    fn replace(&mut self, winner: Side, loser: Side) -> Result<()> {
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
        l.log_std.set(&w.log_std.as_tensor().copy()?)?;
        l.actor_opt.reset()?;
        l.critic_opt.reset()?;
        // On-policy: the steps collected so far came (partly) from the replaced policy.
        self.rollout.clear();
        self.pending = None;
        Ok(())
    }

    fn policy(&self, side: usize) -> Result<Box<dyn Policy>> {
        let s = self.side(side)?;
        let snap = gaussian_snapshot(
            &self.spec.name,
            &s.actor,
            &s.log_std,
            spac_core::PolicyVersion(s.updates),
        )?;
        Ok(Box::new(FastActor::from_snapshot(&snap)?))
    }
}
