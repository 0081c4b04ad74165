//! [`Algo`]: the six algorithms spac trains, by the names users type (the paper's SPAC in two
//! critic variants and the self-play baseline, each in the DDPG and the PPO family). Their
//! hyper-parameters and the trainer of each are in [`crate::trainers`].

use std::str::FromStr;

use crate::{CriticInput, ModelError, Result};

/// The algorithms spac trains, by the names users type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Algo {
    /// Self-play DDPG: each critic sees its own player's observation and action.
    #[serde(rename = "ddpg")]
    Ddpg,
    /// SPAC-DDPG: critics see both sides' observations and actions (paper 4.2).
    #[serde(rename = "spac-ddpg")]
    SpacDdpg,
    /// SPAC-DDPG with the opponent's observations only (paper 4.1).
    #[serde(rename = "spac-ddpg-obs")]
    SpacDdpgObs,
    /// Self-play PPO: value critics of the player's own observation.
    #[serde(rename = "ppo")]
    Ppo,
    /// SPAC-PPO: critics of both sides' observations and actions (paper 4.2, Eq. 8).
    #[serde(rename = "spac-ppo")]
    SpacPpo,
    /// SPAC-PPO with the opponent's observations only (paper 4.1, Eq. 5).
    #[serde(rename = "spac-ppo-obs")]
    SpacPpoObs,
}

impl Algo {
    /// Every algorithm.
    pub const ALL: [Algo; 6] = [
        Algo::Ddpg,
        Algo::SpacDdpg,
        Algo::SpacDdpgObs,
        Algo::Ppo,
        Algo::SpacPpo,
        Algo::SpacPpoObs,
    ];

    /// The name users type.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Ddpg => "ddpg",
            Algo::SpacDdpg => "spac-ddpg",
            Algo::SpacDdpgObs => "spac-ddpg-obs",
            Algo::Ppo => "ppo",
            Algo::SpacPpo => "spac-ppo",
            Algo::SpacPpoObs => "spac-ppo-obs",
        }
    }

    /// The critic input the algorithm uses.
    pub fn critic_input(self) -> CriticInput {
        match self {
            Algo::Ddpg | Algo::Ppo => CriticInput::Local,
            Algo::SpacDdpgObs | Algo::SpacPpoObs => CriticInput::State,
            Algo::SpacDdpg | Algo::SpacPpo => CriticInput::StateAndActions,
        }
    }

    /// Whether it is of the PPO (stochastic, on-policy) family.
    pub fn is_ppo(self) -> bool {
        matches!(self, Algo::Ppo | Algo::SpacPpo | Algo::SpacPpoObs)
    }
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Algo {
    type Err = ModelError;

    fn from_str(s: &str) -> Result<Algo> {
        Algo::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Algo::ALL.iter().map(|a| a.name()).collect();
                ModelError::UnknownAlgorithm {
                    name: s.to_string(),
                    valid: names.join(", "),
                }
            })
    }
}
