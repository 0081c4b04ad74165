//! [`FastActor`]: candle-free inference of a policy snapshot, for rollout workers and evaluation.
//!
//! Workers run an actor forward pass every environment step, mostly at small batch sizes where a
//! tensor library's per-op overhead dominates (candle: ~10-20 µs at batch 1 for a 16-64-64-2
//! network). These loops over plain `f32` slices do the same arithmetic with no allocation.

use spac_core::{PolicyKind, PolicySnapshot};

use spac_env::Policy;

use crate::nets::tanh;
use crate::{ModelError, Result};

/// A snapshot's actor as plain `f32` arrays.
#[derive(Debug, Clone)]
pub struct FastActor {
    kind: PolicyKind,
    relu: bool,
    sizes: Vec<usize>,
    layers: Vec<(Vec<f32>, Vec<f32>)>,
    a: Vec<f32>,
    b: Vec<f32>,
    log_std: Option<Vec<f32>>,
    name: String,
}

impl FastActor {
    /// Builds the actor of `s` (already verified when it was loaded).
    pub fn from_snapshot(s: &PolicySnapshot) -> Result<FastActor> {
        s.validate("<snapshot>").map_err(ModelError::from)?;
        let width = s.sizes.iter().copied().max().unwrap_or(0);
        Ok(FastActor {
            kind: s.kind,
            relu: s.activation == "relu",
            sizes: s.sizes.clone(),
            layers: s.layers.clone(),
            a: vec![0.0; width],
            b: vec![0.0; width],
            log_std: s.log_std.clone(),
            name: format!("{}@{}", s.game, s.version),
        })
    }

    /// Deterministic or Gaussian (for Gaussian policies the action computed is the mean).
    pub fn kind(&self) -> PolicyKind {
        self.kind
    }

    /// The Gaussian policy's log standard deviation per action dimension (`None` for
    /// deterministic policies).
    pub fn log_std(&self) -> Option<&[f32]> {
        self.log_std.as_deref()
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Action size.
    pub fn action_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// The deterministic action for one observation: `tanh(mlp(o))`, which is the action of a
    /// deterministic policy and the mean of a Gaussian one. Inputs of the wrong
    /// length give a zero action (callers validate shapes at their boundary).
    pub fn act_into(&mut self, obs: &[f32], action: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if crate::nets::avx2() {
            // SAFETY: the CPU has AVX2 and FMA (checked by `avx2`). A measured hot path (STYLE:
            // no unsafe code otherwise).
            #[allow(unsafe_code)]
            return unsafe { self.act_avx2(obs, action) };
        }
        self.act_body(obs, action)
    }

    /// [`FastActor::act_into`] compiled for AVX2 (no fused multiply-adds: the same results).
    /// Left to the portable build alone, LLVM kept or dropped the vectorization of the inner
    /// loop depending on what else the crate contained (1.6 against 4 µs per action).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn act_avx2(&mut self, obs: &[f32], action: &mut [f32]) {
        self.act_body(obs, action)
    }

    #[inline(always)]
    fn act_body(&mut self, obs: &[f32], action: &mut [f32]) {
        if obs.len() != self.obs_dim() || action.len() != self.action_dim() {
            action.fill(0.0);
            return;
        }
        let ad = self.action_dim();
        let (a, b) = (&mut self.a, &mut self.b);
        a[..obs.len()].copy_from_slice(obs);
        let last = self.layers.len() - 1;
        for (k, ((w, bias), io)) in self.layers.iter().zip(self.sizes.windows(2)).enumerate() {
            let (i, o) = (io[0], io[1]);
            let out = &mut b[..o];
            out.copy_from_slice(bias);
            for (x, row) in a[..i].iter().zip(w.chunks_exact(o)) {
                crate::nets::axpy(*x, row, out);
            }
            if k < last {
                for y in out.iter_mut() {
                    *y = if self.relu { y.max(0.0) } else { tanh(*y) };
                }
            }
            std::mem::swap(a, b);
        }
        // Both kinds squash with tanh: the deterministic action, or the Gaussian policy's mean.
        for (dst, y) in action.iter_mut().zip(&a[..ad]) {
            *dst = tanh(*y);
        }
    }
}

impl Policy for FastActor {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        self.act_into(obs, action)
    }

    fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::deterministic_snapshot;
    use crate::nets::{Activation, Mlp, matrix, to_vec};
    use candle_core::Device;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn matches_the_candle_network() {
        for act in [Activation::Relu, Activation::Tanh] {
            let net = Mlp::new(
                &[5, 7, 6, 3],
                act,
                0.5,
                &mut Pcg64Mcg::seed_from_u64(4),
                &Device::Cpu,
            )
            .unwrap();
            let snap = deterministic_snapshot("t", &net, spac_core::PolicyVersion(1)).unwrap();
            let mut fast = FastActor::from_snapshot(&snap).unwrap();
            let obs = [0.3, -0.7, 1.2, 0.0, -0.1];
            let want = to_vec(
                &net.forward(&matrix(&obs, 5, &Device::Cpu).unwrap())
                    .unwrap()
                    .tanh()
                    .unwrap(),
            )
            .unwrap();
            let mut got = [0.0; 3];
            fast.act_into(&obs, &mut got);
            for k in 0..3 {
                assert!(
                    (got[k] - want[k]).abs() < 1e-5,
                    "{act:?}: {got:?} vs {want:?}"
                );
            }
            let mut bad = [9.0; 3];
            fast.act_into(&obs[1..], &mut bad);
            assert_eq!(bad, [0.0; 3]);
        }
    }

    #[test]
    fn a_ppo_snapshot_acts_like_the_ppo_policy() {
        use crate::selfplay::SelfPlayLearner;
        use crate::{PpoConfig, PpoLearner};
        use spac_env::Policy;
        let spec = spac_env::GameKind::Pong.spec();
        let ppo = PpoLearner::new(&spec, PpoConfig::default(), 5).unwrap();
        let side = ppo.side(1).unwrap();
        let snap = crate::checkpoint::gaussian_snapshot(
            "pong",
            &side.actor,
            &side.log_std,
            spac_core::PolicyVersion(3),
        )
        .unwrap();
        let snap = PolicySnapshot::from_bytes(&snap.to_bytes().unwrap()).unwrap();
        assert_eq!(snap.log_std.as_ref().map(Vec::len), Some(2));
        let mut fast = FastActor::from_snapshot(&snap).unwrap();
        assert_eq!(fast.kind(), PolicyKind::Gaussian);
        // Reference: the candle mean network, tanh(actor(o)).
        let obs: Vec<f32> = (0..13).map(|i| (i as f32 * 0.37).sin()).collect();
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        fast.act_into(&obs, &mut a);
        let x = matrix(&obs, 13, &Device::Cpu).unwrap();
        b.copy_from_slice(&to_vec(&side.actor.forward(&x).unwrap().tanh().unwrap()).unwrap());
        // The learner's evaluation policy is this same snapshot actor.
        let (mut c, mut p) = ([0.0; 2], ppo.policy(1).unwrap());
        p.act(&obs, &mut c);
        assert_eq!(a, c);
        for k in 0..2 {
            assert!((a[k] - b[k]).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }
}
