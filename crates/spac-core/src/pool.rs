//! Opponent-pool configuration: who the learning side of a self-play run meets in an episode,
//! beyond the paper's rule (always the other side's current policy). The types are shared by
//! the learner (which registers a run's pool), the league (which samples opponents from it, see
//! `spac_league::pool`) and the worker (which plays them).
//!
//! - [`Selection::Latest`]: the paper's self-play, no frozen opponent;
//! - [`Selection::Window`] (Unity ML-Agents' ghost trainer): the latest policy with probability
//!   `latest_ratio`, otherwise one of the newest `size` stored snapshots, uniformly;
//! - [`Selection::Pfsp`] (AlphaStar's prioritized fictitious self-play): the latest policy with
//!   probability `latest_ratio`, otherwise a stored snapshot of the newest `size` drawn in
//!   proportion to `f(p)`, `p` the learner's decayed win rate against it ([`Weighting`]);
//! - [`Selection::Champions`] (AlphaZero's best player, OpenAI Five's past selves): the latest
//!   policy with probability `latest_ratio`, otherwise one of the newest `size` champions the
//!   league's gate promoted for the frozen side, uniformly: the strongest past selves, so a
//!   policy keeps meeting what it once had to beat;
//! - fixed anchors ([`Anchor`]: the scripted player, uniform random actions, or one stored
//!   snapshot) mixed in with total probability `anchor_ratio`, shared equally.

/// How the frozen opponent is chosen.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Selection {
    /// The other side's current policy (the paper).
    Latest,
    /// The newest `size` stored snapshots uniformly, the latest policy with `latest_ratio`.
    Window {
        /// Snapshots in the window.
        size: usize,
        /// Probability of the latest policy instead.
        latest_ratio: f64,
    },
    /// Prioritized fictitious self-play over the newest `size` stored snapshots.
    Pfsp {
        /// The prioritization.
        weighting: Weighting,
        /// Snapshots considered (the newest).
        size: usize,
        /// Probability of the latest policy instead.
        latest_ratio: f64,
    },
    /// The newest `size` champions of the gate (published for the frozen side) uniformly, the
    /// latest policy with `latest_ratio` (and always while the side has no champion).
    Champions {
        /// Champions considered (the newest).
        size: usize,
        /// Probability of the latest policy instead.
        latest_ratio: f64,
    },
}

/// AlphaStar's PFSP weightings of the learner's win rate `p` against an opponent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Weighting {
    /// `(1 − p)²`: the opponents the learner loses to.
    Squared,
    /// `p (1 − p)`: the opponents it is even with.
    Variance,
    /// `1 − p`.
    Linear,
}

impl Weighting {
    /// `f(p)`.
    pub fn weight(self, p: f64) -> f64 {
        let p = p.clamp(0.0, 1.0);
        match self {
            Weighting::Squared => (1.0 - p) * (1.0 - p),
            Weighting::Variance => p * (1.0 - p),
            Weighting::Linear => 1.0 - p,
        }
    }
}

/// A fixed opponent mixed into the pool.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Anchor {
    /// The game's scripted player.
    Scripted,
    /// Uniform random actions.
    Random,
    /// One stored snapshot, by version.
    Snapshot(u64),
}

/// A run's opponent pool.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoolConfig {
    /// How the frozen opponent is chosen.
    pub selection: Selection,
    /// Fixed opponents mixed in.
    pub anchors: Vec<Anchor>,
    /// Their total probability (shared equally).
    pub anchor_ratio: f64,
    /// Decay of the win-rate table per game against the same opponent.
    pub decay: f64,
}

impl Default for PoolConfig {
    fn default() -> Self {
        PoolConfig {
            selection: Selection::Latest,
            anchors: Vec::new(),
            anchor_ratio: 0.0,
            decay: 0.99,
        }
    }
}

impl PoolConfig {
    /// Rejects what cannot be sampled, with the reason.
    pub fn check(&self) -> Result<(), String> {
        let ratio = |name: &str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} must be within 0..=1, got {v}"))
            }
        };
        ratio("anchor_ratio", self.anchor_ratio)?;
        if !(self.decay > 0.0 && self.decay < 1.0) {
            return Err(format!("decay must be within 0..1, got {}", self.decay));
        }
        if self.anchor_ratio > 0.0 && self.anchors.is_empty() {
            return Err("anchor_ratio > 0 needs at least one anchor".into());
        }
        match &self.selection {
            Selection::Latest => Ok(()),
            Selection::Window { size, latest_ratio }
            | Selection::Champions { size, latest_ratio }
            | Selection::Pfsp {
                size, latest_ratio, ..
            } => {
                ratio("latest_ratio", *latest_ratio)?;
                if *size == 0 {
                    return Err("size must be at least 1".into());
                }
                Ok(())
            }
        }
    }
}

/// Who the learning side plays in an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Opponent {
    /// The other side's current policy (self-play).
    Latest,
    /// A stored snapshot, frozen.
    Snapshot(u64),
    /// The scripted player.
    Scripted,
    /// Uniform random actions.
    Random,
}

impl From<Anchor> for Opponent {
    fn from(a: Anchor) -> Self {
        match a {
            Anchor::Scripted => Opponent::Scripted,
            Anchor::Random => Opponent::Random,
            Anchor::Snapshot(v) => Opponent::Snapshot(v),
        }
    }
}

/// One episode's opponent: who plays the frozen seat, and which side learns from the game.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Assignment {
    /// The opponent ([`Opponent::Latest`]: self-play, both sides learn).
    pub opponent: Opponent,
    /// The side that learns when the opponent is frozen (ignored for self-play).
    pub learning_side: crate::Side,
}

impl Assignment {
    /// The paper's self-play: both sides' current policies, both learn.
    pub const SELF_PLAY: Assignment = Assignment {
        opponent: Opponent::Latest,
        learning_side: crate::Side::Zero,
    };

    /// The side played by the frozen opponent (`None` for self-play).
    pub fn frozen_side(&self) -> Option<crate::Side> {
        (self.opponent != Opponent::Latest).then(|| self.learning_side.opponent())
    }
}

impl std::fmt::Display for Opponent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Opponent::Latest => f.write_str("latest"),
            Opponent::Snapshot(v) => write!(f, "snapshot:{v}"),
            Opponent::Scripted => f.write_str("scripted"),
            Opponent::Random => f.write_str("random"),
        }
    }
}

impl std::str::FromStr for Anchor {
    type Err = String;

    /// `scripted`, `random` or `snapshot:<version>`.
    fn from_str(s: &str) -> Result<Anchor, String> {
        match s {
            "scripted" => Ok(Anchor::Scripted),
            "random" => Ok(Anchor::Random),
            _ => s
                .strip_prefix("snapshot:")
                .and_then(|v| v.parse().ok())
                .map(Anchor::Snapshot)
                .ok_or_else(|| {
                    format!("unknown anchor `{s}`: scripted, random or snapshot:<version>")
                }),
        }
    }
}

impl std::fmt::Display for Anchor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        Opponent::from(*self).fmt(f)
    }
}

/// Snapshots a `window`, `pfsp` or `champions` pool considers when [`PoolConfig::parse_spec`] is not told.
pub const DEFAULT_POOL_SIZE: usize = 8;

/// Probability of self-play in a `window` or `pfsp` pool when not told.
pub const DEFAULT_LATEST_RATIO: f64 = 0.5;

/// Total probability of the anchors of a spec when not told.
pub const DEFAULT_ANCHOR_RATIO: f64 = 0.1;

impl PoolConfig {
    /// A pool from a command-line spec: `latest`, `window[:SIZE[:LATEST_RATIO]]`,
    /// `pfsp[:WEIGHTING[:SIZE[:LATEST_RATIO]]]` or `champions[:SIZE[:LATEST_RATIO]]`, then anchors `+scripted`, `+random`,
    /// `+snapshot:V`, and their total probability `@RATIO` (default
    /// [`DEFAULT_ANCHOR_RATIO`]). Example: `pfsp:squared:8:0.5+scripted+random@0.2`.
    pub fn parse_spec(spec: &str) -> Result<PoolConfig, String> {
        let (body, ratio) = match spec.split_once('@') {
            Some((b, r)) => (
                b,
                Some(
                    r.parse::<f64>()
                        .map_err(|_| format!("`@{r}`: the anchors' ratio must be a number"))?,
                ),
            ),
            None => (spec, None),
        };
        let mut parts = body.split('+');
        let head = parts.next().unwrap_or_default();
        let anchors = parts
            .map(str::parse::<Anchor>)
            .collect::<Result<Vec<_>, _>>()?;
        let mut f = head.split(':');
        let kind = f.next().unwrap_or_default();
        let fields: Vec<&str> = f.collect();
        let size = |s: Option<&&str>| -> Result<usize, String> {
            s.map_or(Ok(DEFAULT_POOL_SIZE), |v| {
                v.parse()
                    .map_err(|_| format!("`{v}`: the pool size must be a whole number"))
            })
        };
        let latest = |s: Option<&&str>| -> Result<f64, String> {
            s.map_or(Ok(DEFAULT_LATEST_RATIO), |v| {
                v.parse()
                    .map_err(|_| format!("`{v}`: the latest ratio must be a number"))
            })
        };
        let too_many = |n: usize| {
            if fields.len() > n {
                Err(format!("`{head}`: too many fields for {kind}"))
            } else {
                Ok(())
            }
        };
        let selection = match kind {
            "latest" => {
                too_many(0)?;
                Selection::Latest
            }
            "window" => {
                too_many(2)?;
                Selection::Window {
                    size: size(fields.first())?,
                    latest_ratio: latest(fields.get(1))?,
                }
            }
            "champions" => {
                too_many(2)?;
                Selection::Champions {
                    size: size(fields.first())?,
                    latest_ratio: latest(fields.get(1))?,
                }
            }
            "pfsp" => {
                too_many(3)?;
                let weighting = match fields.first().copied() {
                    None | Some("squared") => Weighting::Squared,
                    Some("variance") => Weighting::Variance,
                    Some("linear") => Weighting::Linear,
                    Some(w) => {
                        return Err(format!(
                            "`{w}`: the weighting is squared, variance or linear"
                        ));
                    }
                };
                Selection::Pfsp {
                    weighting,
                    size: size(fields.get(1))?,
                    latest_ratio: latest(fields.get(2))?,
                }
            }
            k => {
                return Err(format!(
                    "`{k}`: a pool is latest, window, pfsp or champions"
                ));
            }
        };
        let anchor_ratio = match (anchors.is_empty(), ratio) {
            (true, Some(_)) => return Err("`@RATIO` needs anchors (`+scripted`...)".into()),
            (true, None) => 0.0,
            (false, r) => r.unwrap_or(DEFAULT_ANCHOR_RATIO),
        };
        let p = PoolConfig {
            selection,
            anchors,
            anchor_ratio,
            ..PoolConfig::default()
        };
        p.check()?;
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_read_back_what_they_print_and_unknown_ones_are_named() {
        for a in [Anchor::Scripted, Anchor::Random, Anchor::Snapshot(42)] {
            assert_eq!(a.to_string().parse::<Anchor>(), Ok(a));
        }
        assert!(
            "snapshot:x"
                .parse::<Anchor>()
                .unwrap_err()
                .contains("snapshot:x")
        );
        assert!("bot".parse::<Anchor>().is_err());
        let a = Assignment {
            opponent: Opponent::Scripted,
            learning_side: crate::Side::One,
        };
        assert_eq!(a.frozen_side(), Some(crate::Side::Zero));
        assert_eq!(Assignment::SELF_PLAY.frozen_side(), None);
    }

    #[test]
    fn pool_specs_parse_with_defaults_and_bad_ones_say_why() {
        assert_eq!(
            PoolConfig::parse_spec("latest").unwrap(),
            PoolConfig::default()
        );
        let p = PoolConfig::parse_spec("pfsp").unwrap();
        assert_eq!(
            p.selection,
            Selection::Pfsp {
                weighting: Weighting::Squared,
                size: DEFAULT_POOL_SIZE,
                latest_ratio: DEFAULT_LATEST_RATIO
            }
        );
        let p = PoolConfig::parse_spec("pfsp:variance:4:0.25+scripted+snapshot:9@0.2").unwrap();
        assert_eq!(
            p.selection,
            Selection::Pfsp {
                weighting: Weighting::Variance,
                size: 4,
                latest_ratio: 0.25
            }
        );
        assert_eq!(p.anchors, [Anchor::Scripted, Anchor::Snapshot(9)]);
        assert_eq!(p.anchor_ratio, 0.2);
        let p = PoolConfig::parse_spec("window:3+random").unwrap();
        assert_eq!(
            p.selection,
            Selection::Window {
                size: 3,
                latest_ratio: DEFAULT_LATEST_RATIO
            }
        );
        assert_eq!(p.anchor_ratio, DEFAULT_ANCHOR_RATIO);
        let p = PoolConfig::parse_spec("champions:16:0.25+random@0.05").unwrap();
        assert_eq!(
            p.selection,
            Selection::Champions {
                size: 16,
                latest_ratio: 0.25
            }
        );
        assert_eq!(
            (p.anchors.as_slice(), p.anchor_ratio),
            (&[Anchor::Random][..], 0.05)
        );
        assert_eq!(
            PoolConfig::parse_spec("champions").unwrap().selection,
            Selection::Champions {
                size: DEFAULT_POOL_SIZE,
                latest_ratio: DEFAULT_LATEST_RATIO
            }
        );
        for (bad, says) in [
            ("league", "latest, window, pfsp or champions"),
            ("champions:0", "size must be at least 1"),
            ("champions:4:0.5:1", "too many"),
            ("pfsp:cubic", "squared, variance or linear"),
            ("window:x", "whole number"),
            ("window:0", "size must be at least 1"),
            ("pfsp:squared:8:2", "latest_ratio"),
            ("latest@0.2", "needs anchors"),
            ("latest+bot", "unknown anchor"),
            ("window:1:0.5:9", "too many"),
        ] {
            let e = PoolConfig::parse_spec(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
