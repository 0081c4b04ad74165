//! Opponent pools: which frozen opponent the learning side meets in an episode, beyond the
//! paper's rule (always the other side's current policy).
//!
//! - [`Selection::Latest`]: the paper's self-play, no frozen opponent;
//! - [`Selection::Window`] (Unity ML-Agents' ghost trainer): the latest policy with probability
//!   `latest_ratio`, otherwise one of the newest `size` stored snapshots, uniformly;
//! - [`Selection::Pfsp`] (AlphaStar's prioritized fictitious self-play): the latest policy with
//!   probability `latest_ratio`, otherwise a stored snapshot of the newest `size` drawn in
//!   proportion to `f(p)`, `p` the learner's decayed win rate against it: [`Weighting::Squared`]
//!   `(1 − p)²` (focus on the opponents it loses to), [`Weighting::Variance`] `p (1 − p)` (on the
//!   even ones), [`Weighting::Linear`] `1 − p`;
//! - fixed anchors ([`Anchor`]: the scripted player, uniform random actions, or one stored
//!   snapshot) mixed in with total probability `anchor_ratio`, shared equally.
//!
//! [`WinRates`] keeps the decayed win rates (each new game weighs `1`, earlier ones are scaled by
//! `decay`, so `1 / (1 − decay)` games is the memory), with a prior of one drawn game so an
//! unplayed opponent counts as even. [`distribution`] turns a configuration, the stored
//! snapshots and the rates into explicit probabilities; [`sample`] draws from them.
//!
//! The configuration types live in `spac_core::pool` (the learner registers a run's pool, the
//! worker plays what the league assigns); this module is the league's sampling rule.

use std::collections::HashMap;

use rand::Rng;

pub use spac_core::pool::{Anchor, Opponent, PoolConfig, Selection, Weighting};

/// The learner's decayed win rate against each opponent.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WinRates {
    /// Per opponent: decayed (points, games).
    table: HashMap<Opponent, (f64, f64)>,
}

impl WinRates {
    /// Records a game against `opp`: `score` 1 for a learner win, ½ a draw, 0 a loss.
    pub fn record(&mut self, opp: Opponent, score: f64, decay: f64) {
        let e = self.table.entry(opp).or_insert((0.0, 0.0));
        *e = (e.0 * decay + score.clamp(0.0, 1.0), e.1 * decay + 1.0);
    }

    /// The learner's win rate against `opp`, with a prior of one drawn game (½ unplayed).
    pub fn rate(&self, opp: Opponent) -> f64 {
        let (points, games) = self.table.get(&opp).copied().unwrap_or((0.0, 0.0));
        (points + 0.5) / (games + 1.0)
    }
}

/// The probability of each opponent under `cfg`, given the stored snapshots' versions (any
/// order) and the win rates; probabilities sum to 1, zero-probability opponents are left out.
pub fn distribution(cfg: &PoolConfig, stored: &[u64], rates: &WinRates) -> Vec<(Opponent, f64)> {
    let mut newest: Vec<u64> = stored.to_vec();
    newest.sort_unstable_by(|a, b| b.cmp(a));
    let anchors = if cfg.anchors.is_empty() {
        0.0
    } else {
        cfg.anchor_ratio
    };
    let mut out: Vec<(Opponent, f64)> = Vec::new();
    let mut add = |o: Opponent, p: f64| {
        if p > 0.0 {
            match out.iter_mut().find(|(x, _)| *x == o) {
                Some(e) => e.1 += p,
                None => out.push((o, p)),
            }
        }
    };
    for a in &cfg.anchors {
        add((*a).into(), anchors / cfg.anchors.len() as f64);
    }
    let rest = 1.0 - anchors;
    let pool = |size: usize| &newest[..newest.len().min(size)];
    match &cfg.selection {
        Selection::Latest => add(Opponent::Latest, rest),
        Selection::Window { size, latest_ratio } => {
            let window = pool(*size);
            if window.is_empty() {
                add(Opponent::Latest, rest);
            } else {
                add(Opponent::Latest, rest * latest_ratio);
                let each = rest * (1.0 - latest_ratio) / window.len() as f64;
                for v in window {
                    add(Opponent::Snapshot(*v), each);
                }
            }
        }
        Selection::Pfsp {
            weighting,
            size,
            latest_ratio,
        } => {
            let window = pool(*size);
            let w: Vec<f64> = window
                .iter()
                .map(|v| weighting.weight(rates.rate(Opponent::Snapshot(*v))))
                .collect();
            let total: f64 = w.iter().sum();
            if window.is_empty() || total <= 0.0 {
                // Nothing to prioritise (no snapshots, or the learner beats every one of them
                // outright under `squared`): play the latest.
                add(Opponent::Latest, rest);
            } else {
                add(Opponent::Latest, rest * latest_ratio);
                for (v, wi) in window.iter().zip(&w) {
                    add(
                        Opponent::Snapshot(*v),
                        rest * (1.0 - latest_ratio) * wi / total,
                    );
                }
            }
        }
    }
    out
}

/// Draws one opponent from a [`distribution`].
pub fn sample(dist: &[(Opponent, f64)], rng: &mut impl Rng) -> Opponent {
    let total: f64 = dist.iter().map(|d| d.1).sum();
    let mut u = rng.random::<f64>() * total;
    for (o, p) in dist {
        if u < *p {
            return *o;
        }
        u -= p;
    }
    dist.last().map_or(Opponent::Latest, |d| d.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn prob(d: &[(Opponent, f64)], o: Opponent) -> f64 {
        d.iter().find(|x| x.0 == o).map_or(0.0, |x| x.1)
    }

    #[test]
    fn the_papers_rule_is_the_default_and_always_plays_the_latest() {
        let d = distribution(&PoolConfig::default(), &[3, 5, 7], &WinRates::default());
        assert_eq!(d, [(Opponent::Latest, 1.0)]);
        PoolConfig::default().check().unwrap();
    }

    /// Hand values: a window of the 2 newest of 3 snapshots with latest_ratio 0.5 and 20% of
    /// anchors (scripted and random, 10% each): latest 0.4, v7 and v5 0.2 each, v3 nothing.
    #[test]
    fn a_window_and_anchors_share_out_the_probability_by_hand() {
        let cfg = PoolConfig {
            selection: Selection::Window {
                size: 2,
                latest_ratio: 0.5,
            },
            anchors: vec![Anchor::Scripted, Anchor::Random],
            anchor_ratio: 0.2,
            ..Default::default()
        };
        cfg.check().unwrap();
        let d = distribution(&cfg, &[5, 3, 7], &WinRates::default());
        for (o, want) in [
            (Opponent::Latest, 0.4),
            (Opponent::Snapshot(7), 0.2),
            (Opponent::Snapshot(5), 0.2),
            (Opponent::Snapshot(3), 0.0),
            (Opponent::Scripted, 0.1),
            (Opponent::Random, 0.1),
        ] {
            assert!((prob(&d, o) - want).abs() < 1e-12, "{o:?}: {d:?}");
        }
        assert!((d.iter().map(|x| x.1).sum::<f64>() - 1.0).abs() < 1e-12);
    }

    /// PFSP by hand: win rates 0.9 against v1 and 0.3 against v2 (decayed tables built by
    /// hand), no latest: squared weights 0.01 and 0.49, variance 0.09 and 0.21, linear 0.1
    /// and 0.7, each normalised.
    #[test]
    fn pfsp_weights_the_win_rates_as_alphastar_does() {
        // Fractional scores at a long memory bring the rates to 0.9 and 0.3 (the prior's
        // weight decays away).
        let mut rates = WinRates::default();
        for _ in 0..2000 {
            rates.record(Opponent::Snapshot(1), 0.9, 0.999);
            rates.record(Opponent::Snapshot(2), 0.3, 0.999);
        }
        let (p1, p2) = (
            rates.rate(Opponent::Snapshot(1)),
            rates.rate(Opponent::Snapshot(2)),
        );
        assert!(
            (p1 - 0.9).abs() < 1e-3 && (p2 - 0.3).abs() < 1e-3,
            "{p1} {p2}"
        );
        for (w, f1, f2) in [
            (Weighting::Squared, (1.0 - p1).powi(2), (1.0 - p2).powi(2)),
            (Weighting::Variance, p1 * (1.0 - p1), p2 * (1.0 - p2)),
            (Weighting::Linear, 1.0 - p1, 1.0 - p2),
        ] {
            let cfg = PoolConfig {
                selection: Selection::Pfsp {
                    weighting: w,
                    size: 10,
                    latest_ratio: 0.0,
                },
                ..Default::default()
            };
            let d = distribution(&cfg, &[1, 2], &rates);
            assert!((prob(&d, Opponent::Snapshot(1)) - f1 / (f1 + f2)).abs() < 1e-12);
            assert!((prob(&d, Opponent::Snapshot(2)) - f2 / (f1 + f2)).abs() < 1e-12);
        }
        // Squared puts ~0.4% on the beaten v1 and the rest on v2.
        let sq = Weighting::Squared;
        assert!(sq.weight(0.9) / (sq.weight(0.9) + sq.weight(0.3)) < 0.03);
        // An unplayed opponent counts as even.
        assert_eq!(WinRates::default().rate(Opponent::Snapshot(9)), 0.5);
    }

    /// 200,000 draws land on each opponent as often as the distribution says: Pearson's
    /// chi-square over 5 cells (4 degrees of freedom) stays below 18.47 (p = 0.001).
    #[test]
    fn sampled_frequencies_match_the_configured_weights() {
        let mut rates = WinRates::default();
        for _ in 0..50 {
            rates.record(Opponent::Snapshot(2), 1.0, 0.99);
            rates.record(Opponent::Snapshot(3), 0.0, 0.99);
        }
        let cfg = PoolConfig {
            selection: Selection::Pfsp {
                weighting: Weighting::Variance,
                size: 3,
                latest_ratio: 0.25,
            },
            anchors: vec![Anchor::Scripted],
            anchor_ratio: 0.1,
            ..Default::default()
        };
        let d = distribution(&cfg, &[1, 2, 3, 0], &rates);
        assert_eq!(d.len(), 5, "{d:?}");
        let n = 200_000;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let mut counts: HashMap<Opponent, f64> = HashMap::new();
        for _ in 0..n {
            *counts.entry(sample(&d, &mut rng)).or_default() += 1.0;
        }
        let chi2: f64 = d
            .iter()
            .map(|(o, p)| {
                let e = p * n as f64;
                let c = counts.get(o).copied().unwrap_or(0.0);
                (c - e) * (c - e) / e
            })
            .sum();
        assert!(chi2 < 18.47, "chi2 {chi2}: {d:?} vs {counts:?}");
        assert!(
            !counts.contains_key(&Opponent::Snapshot(0)),
            "outside the window"
        );
    }

    #[test]
    fn bad_pools_are_refused() {
        let bad = [
            PoolConfig {
                anchor_ratio: 0.5,
                ..Default::default()
            },
            PoolConfig {
                decay: 1.0,
                ..Default::default()
            },
            PoolConfig {
                selection: Selection::Window {
                    size: 0,
                    latest_ratio: 0.5,
                },
                ..Default::default()
            },
            PoolConfig {
                selection: Selection::Pfsp {
                    weighting: Weighting::Linear,
                    size: 4,
                    latest_ratio: 1.5,
                },
                ..Default::default()
            },
        ];
        for b in bad {
            assert!(b.check().is_err(), "{b:?}");
        }
        let toml_cfg: PoolConfig = toml::from_str(
            "anchors = [\"scripted\"]\nanchor_ratio = 0.1\n[selection]\nkind = \"pfsp\"\nweighting = \"squared\"\nsize = 8\nlatest_ratio = 0.5\n",
        )
        .unwrap();
        toml_cfg.check().unwrap();
        assert!(matches!(
            toml_cfg.selection,
            Selection::Pfsp {
                weighting: Weighting::Squared,
                size: 8,
                ..
            }
        ));
    }
}
