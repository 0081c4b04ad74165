//! [`Behavior`]: what a rollout worker runs. Both sides' policy snapshots, batched over
//! environments, with exploration: noise for deterministic policies, sampling for Gaussian ones.

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use spac_core::{PolicyKind, PolicySnapshot, PolicyVersion, Side};
use spac_env::GameSpec;

use crate::error::check_len;
use crate::explore::Exploration;
use crate::inference::FastActor;
use crate::noise::NoiseConfig;
use crate::{ModelError, Result};

/// What a rollout worker runs: both sides' policy snapshots, batched over environments, with
/// exploration (noise for deterministic policies, sampling for Gaussian ones).
#[derive(Debug)]
pub struct Behavior {
    spec: GameSpec,
    actors: [FastActor; 2],
    versions: [PolicyVersion; 2],
    explore: Exploration,
}

impl Behavior {
    /// Behaviour of `spec` with `policies` (side 0, side 1) and `noise` for deterministic ones.
    pub fn new(
        spec: &GameSpec,
        policies: [&PolicySnapshot; 2],
        noise: NoiseConfig,
        seed: u64,
    ) -> Result<Behavior> {
        let a0 = Self::checked(spec, policies[0])?;
        let a1 = Self::checked(spec, policies[1])?;
        if a0.kind() != a1.kind() {
            return Err(ModelError::Policy(
                "both sides' policies must be of the same kind".into(),
            ));
        }
        Ok(Behavior {
            spec: spec.clone(),
            actors: [a0, a1],
            versions: [policies[0].version, policies[1].version],
            explore: Exploration::new(noise, Pcg64Mcg::seed_from_u64(seed)),
        })
    }

    fn checked(spec: &GameSpec, s: &PolicySnapshot) -> Result<FastActor> {
        if s.game != spec.name || s.obs_dim() != spec.obs_dim || s.action_dim() != spec.action_dim {
            return Err(ModelError::Policy(format!(
                "policy for {} ({} -> {}) cannot play {} ({} -> {})",
                s.game,
                s.obs_dim(),
                s.action_dim(),
                spec.name,
                spec.obs_dim,
                spec.action_dim
            )));
        }
        FastActor::from_snapshot(s)
    }

    /// Swaps in a new policy for `side` (same kind and shapes).
    pub fn set_policy(&mut self, side: Side, s: &PolicySnapshot) -> Result<()> {
        let a = Self::checked(&self.spec, s)?;
        let slot = &mut self.actors[side.index()];
        if a.kind() != slot.kind() {
            return Err(ModelError::Policy(format!(
                "side {side} plays a {:?} policy, not {:?}",
                slot.kind(),
                a.kind()
            )));
        }
        *slot = a;
        self.versions[side.index()] = s.version;
        Ok(())
    }

    /// Policy versions acting for side 0 and 1.
    pub fn versions(&self) -> [PolicyVersion; 2] {
        self.versions
    }

    /// Whether the policies are Gaussian (batches then carry log-probabilities and means).
    pub fn is_stochastic(&self) -> bool {
        self.actors[0].kind() == PolicyKind::Gaussian
    }

    /// Actions of every player of `envs` environments (`obs`: `[envs, players, obs_dim]`).
    /// With `explore`, deterministic policies add noise annealed at `step` and Gaussian ones
    /// sample, writing log-probabilities to `log_probs` (`[envs, players]`) and means to
    /// `means`; otherwise the deterministic action (or mean) is played.
    pub fn act(
        &mut self,
        obs: &[f32],
        explore: Option<u64>,
        actions: &mut [f32],
        log_probs: &mut Vec<f32>,
        means: &mut Vec<f32>,
    ) -> Result<()> {
        let (od, ad, k) = (
            self.spec.obs_dim,
            self.spec.action_dim,
            self.spec.players_per_side,
        );
        let rows = obs.len() / od.max(1);
        check_len("observations", obs.len(), rows * od)?;
        check_len("actions", actions.len(), rows * ad)?;
        for (r, (o, a)) in obs
            .chunks_exact(od)
            .zip(actions.chunks_exact_mut(ad))
            .enumerate()
        {
            let side = (r % self.spec.players) / k;
            self.actors[side].act_into(o, a);
        }
        log_probs.clear();
        means.clear();
        let Some(step) = explore else {
            return Ok(());
        };
        if self.is_stochastic() {
            means.extend_from_slice(actions);
            for (r, a) in actions.chunks_exact_mut(ad).enumerate() {
                let side = (r % self.spec.players) / k;
                let ls = self.actors[side].log_std().unwrap_or(&[]);
                let mu = &means[r * ad..(r + 1) * ad];
                log_probs.push(self.explore.sample(mu, ls, a));
            }
        } else {
            self.explore.perturb(step, actions);
        }
        Ok(())
    }

    /// Resets the exploration noise of environment `env` (its episode ended).
    pub fn episode_ended(&mut self, env: usize) {
        let ja = self.spec.joint_action_dim();
        self.explore.episode_ended(env * ja..(env + 1) * ja);
    }
}
