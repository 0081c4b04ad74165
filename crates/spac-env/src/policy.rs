//! Policies that need no learning: the [`Policy`] trait, [`RandomPolicy`], and seeding helpers.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Maps one player's observation to its action. Teammates call the same policy once each.
pub trait Policy: Send {
    /// Writes the action for observation `obs` into `action` (values in [-1, 1]).
    fn act(&mut self, obs: &[f32], action: &mut [f32]);

    /// Short name for logs and reports.
    fn name(&self) -> &str;
}

impl<P: Policy + ?Sized> Policy for Box<P> {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        (**self).act(obs, action)
    }
    fn name(&self) -> &str {
        (**self).name()
    }
}

/// The paper's random policy: an independent uniform action in [-1, 1] at every step.
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: Pcg64Mcg,
}

impl RandomPolicy {
    /// A random policy with its own seeded stream.
    pub fn new(seed: u64) -> Self {
        RandomPolicy {
            rng: Pcg64Mcg::seed_from_u64(seed),
        }
    }
}

impl Policy for RandomPolicy {
    fn act(&mut self, _obs: &[f32], action: &mut [f32]) {
        for a in action {
            *a = self.rng.random_range(-1.0..=1.0);
        }
    }
    fn name(&self) -> &str {
        "random"
    }
}

/// SplitMix64 finaliser: a well-mixed 64-bit hash of `x`.
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A seed for item `index` of stream `stream` under run seed `seed` (environments, episodes,
/// policies), so that independent streams never share seeds.
pub fn derive_seed(seed: u64, stream: u64, index: u64) -> u64 {
    mix64(mix64(seed ^ mix64(stream)) ^ index)
}

/// Clamps `x` to [-1, 1]; scripted policies use it to stay in the action box.
pub(crate) fn unit(x: f32) -> f32 {
    x.clamp(-1.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_policy_is_seeded_and_in_range() {
        let (mut a, mut b, mut c) = (
            RandomPolicy::new(1),
            RandomPolicy::new(1),
            RandomPolicy::new(2),
        );
        let (mut xa, mut xb, mut xc) = ([0.0; 3], [0.0; 3], [0.0; 3]);
        a.act(&[], &mut xa);
        b.act(&[], &mut xb);
        c.act(&[], &mut xc);
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
        assert!(xa.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn derived_seeds_differ_across_streams_and_indices() {
        let s = derive_seed(7, 0, 0);
        assert_ne!(s, derive_seed(7, 0, 1));
        assert_ne!(s, derive_seed(7, 1, 0));
        assert_ne!(s, derive_seed(8, 0, 0));
        assert_eq!(s, derive_seed(7, 0, 0));
    }
}
