//! [`LrSchedule`]: DDPG's optional linear learning-rate decay.

/// A linear learning-rate decay over environment steps: the configured rates times a factor
/// going from 1 to `end_factor` over `steps` (then staying there). A standard stabiliser of
/// DDPG's late training (deviation from the paper, which states one constant rate).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LrSchedule {
    /// Factor reached at the end of the decay (1: constant rates).
    pub end_factor: f64,
    /// Environment steps over which the factor decays (0: constant rates).
    pub steps: u64,
}

impl Default for LrSchedule {
    fn default() -> Self {
        LrSchedule {
            end_factor: 1.0,
            steps: 0,
        }
    }
}

impl LrSchedule {
    /// The factor after `step` environment steps.
    pub fn factor(&self, step: u64) -> f64 {
        if self.steps == 0 {
            return 1.0;
        }
        let f = (step as f64 / self.steps as f64).min(1.0);
        1.0 + (self.end_factor - 1.0) * f
    }

    /// Whether the rates change at all.
    pub fn is_constant(&self) -> bool {
        self.steps == 0 || self.end_factor == 1.0
    }
}
