//! The self-play replacement rule of the paper (section 5): "if one agent beats another by a
//! certain score, its opponent is replaced with the winner".
//!
//! The rule keeps the last `window` episode margins (side 0's return minus side 1's). Once the
//! window is full and the mean margin is at least `margin` in favour of one side, the other side
//! is replaced with a copy of it and the window starts afresh (results of the old pairing say
//! nothing about the new one).

use std::collections::VecDeque;

use crate::{MatchResult, Side};

/// Parameters of the replacement rule.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplacementConfig {
    /// Number of most recent episodes the decision looks at.
    pub window: usize,
    /// Mean return margin (winner minus loser) over the window that triggers a replacement.
    pub margin: f32,
    /// Turn replacement off entirely (both sides always train independently).
    pub enabled: bool,
    /// The league's guard against one lying worker: a replacement needs results from at least
    /// this many distinct workers in its window (or from all that reported in the last minute,
    /// when fewer are active). In-process self-play has a single source and ignores it.
    pub min_workers: usize,
}

impl Default for ReplacementConfig {
    fn default() -> Self {
        ReplacementConfig {
            window: 100,
            margin: 1.0,
            enabled: true,
            min_workers: 2,
        }
    }
}

/// Errors in a replacement configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplacementError {
    /// The window must hold at least one episode.
    #[error("replacement window must be at least 1 episode, got {0}")]
    Window(usize),
    /// The margin must be a finite, positive number.
    #[error("replacement margin must be a finite number > 0, got {0}")]
    Margin(f32),
}

impl ReplacementConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<(), ReplacementError> {
        if self.window == 0 {
            return Err(ReplacementError::Window(self.window));
        }
        if !(self.margin.is_finite() && self.margin > 0.0) {
            return Err(ReplacementError::Margin(self.margin));
        }
        Ok(())
    }
}

/// A decision to replace `loser` with a copy of `winner`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Replacement {
    /// The side that is copied.
    pub winner: Side,
    /// The side that is overwritten.
    pub loser: Side,
    /// Mean margin (winner minus loser) over the window that triggered the decision.
    pub margin: f32,
    /// Episodes in the window.
    pub episodes: usize,
}

/// The pure decision: given the margins of a full window (side 0 minus side 1), who, if anyone,
/// replaces whom.
pub fn decide(margins: &[f32], cfg: &ReplacementConfig) -> Option<Replacement> {
    if !cfg.enabled || margins.len() < cfg.window || margins.is_empty() {
        return None;
    }
    let recent = &margins[margins.len() - cfg.window..];
    let mean = recent.iter().map(|&m| m as f64).sum::<f64>() / recent.len() as f64;
    let mean = mean as f32;
    let (winner, margin) = if mean >= cfg.margin {
        (Side::Zero, mean)
    } else if -mean >= cfg.margin {
        (Side::One, -mean)
    } else {
        return None;
    };
    Some(Replacement {
        winner,
        loser: winner.opponent(),
        margin,
        episodes: recent.len(),
    })
}

/// The side ahead, from `lead`: side 1's return minus side 0's, summed or averaged over a
/// window of recent episodes. Side 1 only when strictly ahead; side 0 on a tie, with no
/// episodes (`lead` 0) or with a non-finite `lead`. The one definition of "the leading side":
/// the league's standings, the side `spac train` evaluates and the experiments' checkpoints all
/// use it (the replacement rule, [`decide`], is the stricter question of a margin).
pub fn leader(lead: f64) -> Side {
    if lead.is_finite() && lead > 0.0 {
        Side::One
    } else {
        Side::Zero
    }
}

/// The rule with its window: feed it results, it says when to replace.
#[derive(Debug, Clone)]
pub struct ReplacementRule {
    cfg: ReplacementConfig,
    margins: VecDeque<f32>,
    replacements: u64,
}

impl ReplacementRule {
    /// A rule with an empty window.
    pub fn new(cfg: ReplacementConfig) -> Result<Self, ReplacementError> {
        cfg.validate()?;
        Ok(ReplacementRule {
            margins: VecDeque::with_capacity(cfg.window),
            cfg,
            replacements: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ReplacementConfig {
        &self.cfg
    }

    /// Replacements decided so far.
    pub fn replacements(&self) -> u64 {
        self.replacements
    }

    /// Episodes currently in the window.
    pub fn window_len(&self) -> usize {
        self.margins.len()
    }

    /// Records one episode; returns a replacement when the window now calls for one (and then
    /// empties the window). Non-finite returns are ignored, so they can never trigger anything.
    pub fn observe(&mut self, result: &MatchResult) -> Option<Replacement> {
        let m = result.margin();
        if !m.is_finite() {
            return None;
        }
        if self.margins.len() == self.cfg.window {
            self.margins.pop_front();
        }
        self.margins.push_back(m);
        let d = decide(self.margins.make_contiguous(), &self.cfg)?;
        self.margins.clear();
        self.replacements += 1;
        Some(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PolicyVersion;

    fn result(r0: f32, r1: f32) -> MatchResult {
        MatchResult {
            returns: [r0, r1],
            versions: [PolicyVersion(0); 2],
            length: 10,
        }
    }

    fn cfg(window: usize, margin: f32) -> ReplacementConfig {
        ReplacementConfig {
            window,
            margin,
            enabled: true,
            min_workers: 1,
        }
    }

    #[test]
    fn the_leader_is_side_one_only_when_strictly_ahead() {
        assert_eq!(leader(0.5), Side::One);
        assert_eq!(leader(1e-300), Side::One);
        assert_eq!(leader(0.0), Side::Zero, "a tie");
        assert_eq!(leader(-0.5), Side::Zero);
        assert_eq!(leader(f64::NAN), Side::Zero);
        assert_eq!(leader(f64::INFINITY), Side::Zero, "not finite");
    }

    #[test]
    fn decide_needs_a_full_window_and_the_margin() {
        let c = cfg(3, 1.0);
        assert_eq!(decide(&[5.0, 5.0], &c), None, "window not full");
        // mean of (1.0, 0.5, 1.5) = 1.0 >= 1.0: side 0 wins.
        let d = decide(&[1.0, 0.5, 1.5], &c).unwrap();
        assert_eq!((d.winner, d.loser, d.episodes), (Side::Zero, Side::One, 3));
        assert!((d.margin - 1.0).abs() < 1e-6);
        // mean of (-2, -1, 0) = -1: side 1 wins by exactly the margin.
        let d = decide(&[-2.0, -1.0, 0.0], &c).unwrap();
        assert_eq!((d.winner, d.loser), (Side::One, Side::Zero));
        // mean 0.9 < 1.0: nothing.
        assert_eq!(decide(&[0.9, 0.9, 0.9], &c), None);
        // only the last `window` margins count: (9, then 0, 0, 0) -> mean 0.
        assert_eq!(decide(&[9.0, 0.0, 0.0, 0.0], &c), None);
        assert_eq!(
            decide(
                &[1.0; 3],
                &ReplacementConfig {
                    enabled: false,
                    ..c
                }
            ),
            None
        );
    }

    #[test]
    fn rule_slides_its_window_and_restarts_after_a_replacement() {
        let mut r = ReplacementRule::new(cfg(4, 2.0)).unwrap();
        // Margins 0, 0, 0, 0 (mean 0), then 8 pushes the window to (0, 0, 0, 8): mean 2 -> replace.
        for _ in 0..4 {
            assert_eq!(r.observe(&result(1.0, 1.0)), None);
        }
        let d = r.observe(&result(4.0, -4.0)).unwrap();
        assert_eq!(d.winner, Side::Zero);
        assert_eq!(r.window_len(), 0, "the window restarts");
        assert_eq!(r.replacements(), 1);
        // A fresh window: three strong results for side 1 are not enough until the fourth.
        for _ in 0..3 {
            assert_eq!(r.observe(&result(-3.0, 3.0)), None);
        }
        assert_eq!(
            r.observe(&result(-3.0, 3.0)).map(|d| d.loser),
            Some(Side::Zero)
        );
    }

    #[test]
    fn non_finite_results_are_ignored() {
        let mut r = ReplacementRule::new(cfg(1, 0.5)).unwrap();
        assert_eq!(r.observe(&result(f32::NAN, 0.0)), None);
        assert_eq!(r.observe(&result(f32::INFINITY, 0.0)), None);
        assert_eq!(r.window_len(), 0);
    }

    #[test]
    fn bad_configs_are_rejected() {
        assert_eq!(
            ReplacementRule::new(cfg(0, 1.0)).unwrap_err(),
            ReplacementError::Window(0)
        );
        assert!(matches!(
            ReplacementRule::new(cfg(3, f32::NAN)),
            Err(ReplacementError::Margin(_))
        ));
        assert!(matches!(
            ReplacementRule::new(cfg(3, 0.0)),
            Err(ReplacementError::Margin(_))
        ));
    }
}
