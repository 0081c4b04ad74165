//! Exploration noise for deterministic policies (paper section 3): Gaussian or
//! Ornstein-Uhlenbeck, with the scale annealed linearly during training.

use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

/// Which noise process.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseKind {
    /// Independent `N(0, σ²)` per action component and step.
    Gaussian,
    /// Temporally correlated `dx = θ (0 - x) dt + σ sqrt(dt) N(0, 1)` per component.
    OrnsteinUhlenbeck {
        /// Mean-reversion rate θ.
        theta: f32,
        /// Time step of the process.
        dt: f32,
    },
}

/// Noise parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// The process.
    pub kind: NoiseKind,
    /// Scale σ at the start of training.
    pub sigma_start: f32,
    /// Scale σ after annealing.
    pub sigma_end: f32,
    /// Environment steps over which σ goes linearly from start to end.
    pub anneal_steps: u64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            kind: NoiseKind::Gaussian,
            sigma_start: 0.3,
            sigma_end: 0.05,
            anneal_steps: 100_000,
        }
    }
}

impl NoiseConfig {
    /// σ after `step` environment steps.
    pub fn sigma(&self, step: u64) -> f32 {
        if self.anneal_steps == 0 {
            return self.sigma_end;
        }
        let f = (step as f64 / self.anneal_steps as f64).min(1.0) as f32;
        self.sigma_start + (self.sigma_end - self.sigma_start) * f
    }
}

/// Noise state for `n` action components (e.g. every player of every environment).
#[derive(Debug, Clone)]
pub struct Noise {
    cfg: NoiseConfig,
    state: Vec<f32>,
}

impl Noise {
    /// Noise for `n` components, starting at zero.
    pub fn new(cfg: NoiseConfig, n: usize) -> Noise {
        Noise {
            cfg,
            state: vec![0.0; n],
        }
    }

    /// Resets the process of components `range` (at an episode start).
    pub fn reset(&mut self, range: std::ops::Range<usize>) {
        self.state[range].fill(0.0);
    }

    /// Adds noise for environment step `step` to `actions` and clips them to [-1, 1].
    pub fn apply(&mut self, rng: &mut Pcg64Mcg, step: u64, actions: &mut [f32]) {
        let sigma = self.cfg.sigma(step);
        for (a, x) in actions.iter_mut().zip(self.state.iter_mut()) {
            let z: f32 = StandardNormal.sample(rng);
            let n = match self.cfg.kind {
                NoiseKind::Gaussian => sigma * z,
                NoiseKind::OrnsteinUhlenbeck { theta, dt } => {
                    *x += -theta * *x * dt + sigma * dt.sqrt() * z;
                    *x
                }
            };
            *a = (*a + n).clamp(-1.0, 1.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn sigma_anneals_linearly() {
        let c = NoiseConfig {
            sigma_start: 0.4,
            sigma_end: 0.1,
            anneal_steps: 100,
            ..NoiseConfig::default()
        };
        assert!((c.sigma(0) - 0.4).abs() < 1e-6);
        assert!((c.sigma(50) - 0.25).abs() < 1e-6);
        assert!((c.sigma(100) - 0.1).abs() < 1e-6);
        assert!((c.sigma(10_000) - 0.1).abs() < 1e-6);
    }

    #[test]
    fn gaussian_has_the_right_scale_and_ou_is_correlated() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let c = NoiseConfig {
            sigma_start: 0.2,
            sigma_end: 0.2,
            ..NoiseConfig::default()
        };
        let mut g = Noise::new(c.clone(), 20_000);
        let mut a = vec![0.0; 20_000];
        g.apply(&mut rng, 0, &mut a);
        let var = a.iter().map(|x| x * x).sum::<f32>() / a.len() as f32;
        assert!((var.sqrt() - 0.2).abs() < 0.01, "{}", var.sqrt());
        let ou = NoiseConfig {
            kind: NoiseKind::OrnsteinUhlenbeck {
                theta: 0.15,
                dt: 0.1,
            },
            ..c
        };
        let mut o = Noise::new(ou, 1);
        let xs: Vec<f32> = (0..2000)
            .map(|_| {
                let mut a = [0.0];
                o.apply(&mut rng, 0, &mut a);
                a[0]
            })
            .collect();
        let lag1 =
            xs.windows(2).map(|w| w[0] * w[1]).sum::<f32>() / xs.iter().map(|x| x * x).sum::<f32>();
        assert!(
            lag1 > 0.9,
            "OU noise should be strongly autocorrelated, got {lag1}"
        );
    }
}
