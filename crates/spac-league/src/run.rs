//! A run's in-memory state and the validated inputs the store applies.

use std::collections::VecDeque;

use spac_core::{MatchResult, ReplacementConfig, ReplacementRule, Side};
use spac_proto::v1;

use crate::LeagueError;

/// A run's in-memory state: what the stored rows imply, kept so a report does not re-read them.
#[derive(Debug, Clone)]
pub(crate) struct RunState {
    /// Game name.
    pub(crate) game: String,
    /// Algorithm name.
    pub(crate) algo: String,
    /// The rule as registered (compared on re-registration).
    pub(crate) rule_wire: v1::ReplacementRule,
    /// The rule with its window.
    rule: ReplacementRule,
    /// Returns of the episodes in the rule's window (mirrors it: cleared on a replacement).
    window: VecDeque<[f32; 2]>,
    /// Episodes recorded.
    pub(crate) episodes: u64,
    /// Sequence number of the last replacement (0: none).
    pub(crate) last_sequence: u64,
}

impl RunState {
    pub(crate) fn new(
        game: String,
        algo: String,
        rule_wire: v1::ReplacementRule,
    ) -> Result<Self, LeagueError> {
        let rule = ReplacementRule::new(rule_config(&rule_wire))
            .map_err(|e| LeagueError::InvalidArgument(format!("replacement rule: {e}")))?;
        Ok(RunState {
            game,
            algo,
            rule_wire,
            rule,
            window: VecDeque::new(),
            episodes: 0,
            last_sequence: 0,
        })
    }

    /// Feeds one result to the rule and the window mirror.
    pub(crate) fn observe(&mut self, result: &MatchResult) -> Option<spac_core::Replacement> {
        let cap = self.rule.config().window;
        if self.window.len() == cap {
            self.window.pop_front();
        }
        self.window.push_back(result.returns);
        let d = self.rule.observe(result);
        if d.is_some() {
            self.window.clear();
        }
        d
    }

    /// Mean return of each side over the current window ([0, 0] when it is empty).
    pub(crate) fn window_means(&self) -> [f64; 2] {
        if self.window.is_empty() {
            return [0.0; 2];
        }
        let n = self.window.len() as f64;
        let sum = self.window.iter().fold([0.0f64; 2], |acc, r| {
            [acc[0] + f64::from(r[0]), acc[1] + f64::from(r[1])]
        });
        [sum[0] / n, sum[1] / n]
    }
}

/// The rule a wire message describes.
pub(crate) fn rule_config(r: &v1::ReplacementRule) -> ReplacementConfig {
    ReplacementConfig {
        window: r.window as usize,
        margin: r.margin as f32,
        enabled: r.enabled,
    }
}

/// One validated episode report.
#[derive(Debug, Clone)]
pub(crate) struct Report {
    /// Run.
    pub(crate) run_id: String,
    /// Reporting worker.
    pub(crate) worker_id: String,
    /// Per-worker id.
    pub(crate) report_id: u64,
    /// Returns as sent (f64).
    pub(crate) returns: [f64; 2],
    /// The result the rule sees.
    pub(crate) result: MatchResult,
    /// Game metrics.
    pub(crate) events: Option<v1::GameEvents>,
}

/// A checked snapshot to store.
#[derive(Debug, Clone)]
pub(crate) struct NewSnapshot {
    /// The message (bytes as received, already validated).
    pub(crate) wire: v1::PolicySnapshot,
    /// Side.
    pub(crate) side: Side,
    /// Game named in the file.
    pub(crate) game: String,
    /// Hash the league computed.
    pub(crate) hash: String,
}

/// One validated `ReportRatings` request: games between two stored versions, outside self-play.
#[derive(Debug, Clone)]
pub(crate) struct RatingsReport {
    /// Run.
    pub(crate) run_id: String,
    /// Who played the games.
    pub(crate) evaluator_id: String,
    /// Per-evaluator id.
    pub(crate) report_id: u64,
    /// Versions A and B (different).
    pub(crate) versions: [u64; 2],
    /// A's score per game, in order: each exactly 0, 0.5 or 1.
    pub(crate) scores_a: Vec<f32>,
}
