//! [`Exploration`]: the one implementation of exploration, used by the local learners
//! ([`crate::ddpg::learner::DdpgLearner`], [`crate::PpoLearner`]) and by the rollout worker's
//! [`crate::Behavior`].
//!
//! Deterministic policies (the DDPG family) get Gaussian or Ornstein-Uhlenbeck noise whose
//! scale anneals with the environment step the caller passes ([`crate::NoiseConfig::sigma`]):
//! one clock, the learner's environment steps — the local loop passes its own count, a worker
//! the learner's count at its newest snapshot plus the steps it played since. Gaussian policies
//! (the PPO family) sample `a = μ + exp(log_std) · ε` and report the sample's log-probability.
//! Each owner keeps its own random stream, seeded as before, so a seed's results do not change.

use rand::Rng;
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;

use crate::noise::{Noise, NoiseConfig};

/// `ln(2π)`.
pub(crate) const LN_2PI: f32 = 1.837_877_1;

/// Exploration noise and sampling with its own random stream.
#[derive(Debug, Clone)]
pub struct Exploration {
    rng: Pcg64Mcg,
    noise_cfg: NoiseConfig,
    /// Noise state per action component, sized at the first [`Exploration::perturb`].
    noise: Option<Noise>,
}

impl Exploration {
    /// Exploration drawing from `rng`, with `noise` for deterministic actions.
    pub fn new(noise: NoiseConfig, rng: Pcg64Mcg) -> Exploration {
        Exploration {
            rng,
            noise_cfg: noise,
            noise: None,
        }
    }

    /// Adds noise annealed at environment step `step` to deterministic `actions` (every
    /// component of every player of every environment, the same length at every call) and
    /// clips them to [-1, 1].
    pub fn perturb(&mut self, step: u64, actions: &mut [f32]) {
        let n = actions.len();
        let cfg = &self.noise_cfg;
        self.noise
            .get_or_insert_with(|| Noise::new(cfg.clone(), n))
            .apply(&mut self.rng, step, actions);
    }

    /// Samples one row `out = mu + exp(log_std) · ε`, `ε ~ N(0, I)`, and returns its
    /// log-probability under `N(mu, diag(exp(log_std))²)`.
    pub fn sample(&mut self, mu: &[f32], log_std: &[f32], out: &mut [f32]) -> f32 {
        for ((x, m), l) in out.iter_mut().zip(mu).zip(log_std) {
            let eps: f32 = self.rng.sample(StandardNormal);
            *x = m + l.exp() * eps;
        }
        gaussian_log_prob(out, mu, log_std)
    }

    /// The random stream itself, for a learner that draws more than exploration from it (PPO
    /// shuffles its minibatches from the same stream, as it always has: the results of a seed
    /// stay the same).
    pub(crate) fn rng(&mut self) -> &mut Pcg64Mcg {
        &mut self.rng
    }

    /// Resets the noise of action components `range` (an episode there ended).
    pub fn episode_ended(&mut self, range: std::ops::Range<usize>) {
        if let Some(n) = &mut self.noise {
            n.reset(range);
        }
    }
}

/// Log-density of `a` under the diagonal Gaussian `N(mu, exp(log_std)²)`:
/// `Σ_d [-(a_d - μ_d)² / (2σ_d²) - log σ_d - ln(2π) / 2]`. The slices have one value per action
/// dimension (extra values of the longer ones are ignored).
pub fn gaussian_log_prob(a: &[f32], mu: &[f32], log_std: &[f32]) -> f32 {
    a.iter()
        .zip(mu)
        .zip(log_std)
        .map(|((a, m), ls)| {
            let z = (a - m) / ls.exp();
            -0.5 * z * z - ls - 0.5 * LN_2PI
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn samples_follow_the_gaussian_and_noise_is_clipped_and_reset() {
        let mut e = Exploration::new(NoiseConfig::default(), Pcg64Mcg::seed_from_u64(3));
        let (mu, ls) = ([0.2f32, -0.4], [-1.0f32, 0.5]);
        let mut out = [0.0; 2];
        let n = 20_000;
        let (mut mean, mut sq) = ([0.0f64; 2], [0.0f64; 2]);
        for _ in 0..n {
            let lp = e.sample(&mu, &ls, &mut out);
            assert!((lp - gaussian_log_prob(&out, &mu, &ls)).abs() < 1e-6);
            for d in 0..2 {
                mean[d] += f64::from(out[d]) / f64::from(n);
                sq[d] += f64::from(out[d] - mu[d]).powi(2) / f64::from(n);
            }
        }
        for d in 0..2 {
            let sd = f64::from(ls[d].exp());
            assert!((mean[d] - f64::from(mu[d])).abs() < 4.0 * sd / f64::from(n).sqrt());
            assert!(
                (sq[d].sqrt() / sd - 1.0).abs() < 0.03,
                "{d}: {}",
                sq[d].sqrt()
            );
        }
        let mut a = [0.99f32; 6];
        e.perturb(0, &mut a);
        assert!(a.iter().all(|x| (-1.0..=1.0).contains(x)));
        assert!(a.iter().any(|&x| x != 0.99));
        e.episode_ended(0..3);
    }
}
