//! [`AlgoConfig`], both families' hyper-parameters, and [`new_trainer`], the [`Trainer`] of any
//! [`Algo`].

use spac_env::GameSpec;

use crate::algo::Algo;
use crate::ddpg::learner::DdpgLearner;
use crate::ddpg::trainer::DdpgTrainer;
use crate::ppo::trainer::PpoTrainer;
use crate::trainer::Trainer;
use crate::{DdpgConfig, PpoConfig, PpoLearner, Result};

/// Both families' configurations; the algorithm picks which one is used.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlgoConfig {
    /// DDPG-family hyper-parameters (the critic input is set from the algorithm).
    pub ddpg: DdpgConfig,
    /// PPO-family hyper-parameters (the critic input is set from the algorithm).
    pub ppo: PpoConfig,
}

impl AlgoConfig {
    /// Checks the hyper-parameters `algo` uses (its family's), as [`new_trainer`] would: the
    /// section (`ddpg` or `ppo`) and the message of the first bad value.
    pub fn validate(&self, algo: Algo) -> std::result::Result<(), (&'static str, String)> {
        let (section, r) = if algo.is_ppo() {
            ("ppo", self.ppo.validate())
        } else {
            ("ddpg", self.ddpg.validate())
        };
        r.map_err(|e| match e {
            crate::ModelError::Config(m) => (section, m),
            other => (section, other.to_string()),
        })
    }
}

/// A trainer for `algo` on `spec`, seeded from `seed`.
pub fn new_trainer(
    algo: Algo,
    spec: &GameSpec,
    cfg: &AlgoConfig,
    seed: u64,
) -> Result<Box<dyn Trainer>> {
    if algo.is_ppo() {
        let mut c = cfg.ppo.clone();
        c.critic_input = algo.critic_input();
        Ok(Box::new(PpoTrainer {
            algo,
            inner: PpoLearner::new(spec, c, seed)?,
        }))
    } else {
        let mut c = cfg.ddpg.clone();
        c.critic_input = algo.critic_input();
        Ok(Box::new(DdpgTrainer {
            algo,
            inner: DdpgLearner::new(spec, c, seed)?,
        }))
    }
}
