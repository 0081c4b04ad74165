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
//! - [`Selection::Champions`]: the latest policy with probability `latest_ratio`, otherwise one
//!   of the newest `size` champions the gate ([`crate::gate`]) promoted for the frozen side,
//!   uniformly (self-play while that side has none);
//! - fixed anchors ([`Anchor`]: the scripted player, uniform random actions, or one stored
//!   snapshot) mixed in with total probability `anchor_ratio`, shared equally.
//!
//! [`WinRates`] keeps the decayed win rates (each new game weighs `1`, earlier ones are scaled by
//! `decay`, so `1 / (1 − decay)` games is the memory), with a prior of one drawn game so an
//! unplayed opponent counts as even. [`distribution`] turns a configuration, the stored
//! snapshots and the rates into explicit probabilities; [`assignable`] is what the league
//! actually draws from for one learning side (the pool as a run registered it, its anchors
//! narrowed to the ones that side can meet); [`sample`] draws from them.
//!
//! # Who does what
//! - the learner registers its run's pool (`RegisterRun.pool`, a `spac_core::pool::PoolConfig`
//!   on the wire); the league checks it, stores it with the run and updates it when the run is
//!   registered again;
//! - a worker asks the league for its next episodes' opponents (`AssignOpponents`); for each the
//!   league picks the learning side uniformly at random (a per-run seeded generator), the other
//!   side is frozen, and the opponent is drawn from [`assignable`] over the snapshots stored for
//!   the frozen side and the learning side's [`WinRates`]; the worker plays it and reports the
//!   result naming it (`ReportResult.opponent`);
//! - the league checks the named opponent (a snapshot must have been published for the frozen
//!   side, scripted and random players carry version 0), records the result as an episode of
//!   the run, keeps it out of the replacement rule's window (only self-play decides
//!   replacements), updates the learning side's [`WinRates`] (persisted, so a restart resumes
//!   the same table) and rates snapshot games in the Bradley-Terry fit (scripted and random
//!   games are not rated);
//! - the learner trains only the learning side on rows played against a frozen opponent.
//!
//! The configuration types live in `spac_core::pool`; this module is the league's sampling rule
//! (the store wires it to runs, results and snapshots).

use std::collections::HashMap;

use rand::Rng;

pub use spac_core::pool::{Anchor, Opponent, PoolConfig, Selection, Weighting};

/// The learner's decayed win rate against each opponent.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WinRates {
    /// Per opponent: its decayed record.
    table: HashMap<Opponent, Record>,
}

/// The learner's record against one opponent.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Record {
    /// Decayed points (a win 1, a draw ½).
    pub points: f64,
    /// Decayed games: what `points` is out of.
    pub weight: f64,
    /// Games recorded, undecayed.
    pub games: u64,
}

impl WinRates {
    /// Records a game against `opp`: `score` 1 for a learner win, ½ a draw, 0 a loss; returns
    /// the opponent's record after it.
    pub fn record(&mut self, opp: Opponent, score: f64, decay: f64) -> Record {
        let e = self.table.entry(opp).or_default();
        e.points = e.points * decay + score.clamp(0.0, 1.0);
        e.weight = e.weight * decay + 1.0;
        e.games += 1;
        *e
    }

    /// The learner's win rate against `opp`, with a prior of one drawn game (½ unplayed).
    pub fn rate(&self, opp: Opponent) -> f64 {
        let r = self.table.get(&opp).copied().unwrap_or_default();
        (r.points + 0.5) / (r.weight + 1.0)
    }

    /// The record against `opp`, if it was played.
    pub fn get(&self, opp: Opponent) -> Option<Record> {
        self.table.get(&opp).copied()
    }

    /// Sets the record against `opp` (restoring a stored table).
    pub fn insert(&mut self, opp: Opponent, r: Record) {
        self.table.insert(opp, r);
    }

    /// Every opponent played, with its record (in no particular order).
    pub fn iter(&self) -> impl Iterator<Item = (Opponent, Record)> + '_ {
        self.table.iter().map(|(o, r)| (*o, *r))
    }
}

/// The frozen side as the league sees it when it assigns: the versions of the snapshots stored
/// for it and, of those, the champions the gate promoted (any order).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Frozen<'a> {
    /// Stored snapshots' versions.
    pub stored: &'a [u64],
    /// The gate's champions among them.
    pub champions: &'a [u64],
}

/// What the league draws one learning side's opponents from: the [`distribution`] over
/// `frozen_stored` (the versions of the snapshots stored for the frozen side; a `latest`
/// selection is self-play with the anchors mixed in) with the anchors narrowed to those this side can meet: a
/// `snapshot:<v>` anchor counts only while `v` is stored for the frozen side (an anchor of the
/// other side serves the other learning side, an unstored one nobody); `anchor_ratio` is then
/// shared among the remaining anchors (all gone: none is mixed in). Without champions (see
/// [`assignable_from`]).
pub fn assignable(
    cfg: &PoolConfig,
    frozen_stored: &[u64],
    rates: &WinRates,
) -> Vec<(Opponent, f64)> {
    assignable_from(
        cfg,
        Frozen {
            stored: frozen_stored,
            champions: &[],
        },
        rates,
    )
}

/// [`assignable`] with the frozen side's champions, which a `champions` selection draws from.
pub fn assignable_from(
    cfg: &PoolConfig,
    frozen: Frozen<'_>,
    rates: &WinRates,
) -> Vec<(Opponent, f64)> {
    let anchors: Vec<Anchor> = cfg
        .anchors
        .iter()
        .copied()
        .filter(|a| match a {
            Anchor::Snapshot(v) => frozen.stored.contains(v),
            Anchor::Scripted | Anchor::Random => true,
        })
        .collect();
    if anchors.len() == cfg.anchors.len() {
        return distribution_from(cfg, frozen, rates);
    }
    let narrowed = PoolConfig {
        anchor_ratio: if anchors.is_empty() {
            0.0
        } else {
            cfg.anchor_ratio
        },
        anchors,
        ..cfg.clone()
    };
    distribution_from(&narrowed, frozen, rates)
}

/// The probability of each opponent under `cfg`, given the stored snapshots' versions (any
/// order) and the win rates; probabilities sum to 1, zero-probability opponents are left out.
/// Without champions (a `champions` selection is then self-play; see [`distribution_from`]).
pub fn distribution(cfg: &PoolConfig, stored: &[u64], rates: &WinRates) -> Vec<(Opponent, f64)> {
    distribution_from(
        cfg,
        Frozen {
            stored,
            champions: &[],
        },
        rates,
    )
}

/// [`distribution`] with the frozen side's champions.
pub fn distribution_from(
    cfg: &PoolConfig,
    frozen: Frozen<'_>,
    rates: &WinRates,
) -> Vec<(Opponent, f64)> {
    let newest_first = |v: &[u64]| {
        let mut v = v.to_vec();
        v.sort_unstable_by(|a, b| b.cmp(a));
        v
    };
    let newest = newest_first(frozen.stored);
    let champions = newest_first(frozen.champions);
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
        Selection::Window { size, latest_ratio } | Selection::Champions { size, latest_ratio } => {
            let window = if matches!(cfg.selection, Selection::Champions { .. }) {
                &champions[..champions.len().min(*size)]
            } else {
                pool(*size)
            };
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

    /// What the league draws from: a `latest` selection is self-play with its anchors mixed in; a
    /// snapshot anchor counts only while stored for the frozen side, its share going to the
    /// remaining anchors (or, with none left, to the selection).
    #[test]
    fn assignable_narrows_the_anchors_to_the_frozen_sides_snapshots() {
        let rates = WinRates::default();
        let latest = PoolConfig {
            anchors: vec![Anchor::Scripted],
            anchor_ratio: 0.5,
            ..Default::default()
        };
        assert_eq!(
            assignable(&latest, &[1, 2], &rates),
            [(Opponent::Scripted, 0.5), (Opponent::Latest, 0.5)]
        );
        let plain = PoolConfig::default();
        assert_eq!(
            assignable(&plain, &[1, 2], &rates),
            [(Opponent::Latest, 1.0)]
        );
        let cfg = PoolConfig {
            selection: Selection::Window {
                size: 1,
                latest_ratio: 0.5,
            },
            anchors: vec![Anchor::Random, Anchor::Snapshot(3)],
            anchor_ratio: 0.2,
            ..Default::default()
        };
        // v3 stored for the frozen side: both anchors, 0.1 each (v3 also outside the window).
        let d = assignable(&cfg, &[3, 5], &rates);
        assert_eq!(d, distribution(&cfg, &[3, 5], &rates));
        assert!(
            (prob(&d, Opponent::Snapshot(3)) - 0.1).abs() < 1e-12,
            "{d:?}"
        );
        // Not stored for it: random takes the whole 0.2.
        let d = assignable(&cfg, &[4, 6], &rates);
        assert_eq!(prob(&d, Opponent::Snapshot(3)), 0.0);
        assert!((prob(&d, Opponent::Random) - 0.2).abs() < 1e-12, "{d:?}");
        assert!(
            (prob(&d, Opponent::Snapshot(6)) - 0.4).abs() < 1e-12,
            "{d:?}"
        );
        // No anchor left: the selection has it all.
        let only = PoolConfig {
            anchors: vec![Anchor::Snapshot(3)],
            ..cfg
        };
        let d = assignable(&only, &[6], &rates);
        assert!((prob(&d, Opponent::Latest) - 0.5).abs() < 1e-12, "{d:?}");
        assert!(
            (prob(&d, Opponent::Snapshot(6)) - 0.5).abs() < 1e-12,
            "{d:?}"
        );
        // The record of a game, and the undecayed count.
        let mut r = WinRates::default();
        r.record(Opponent::Random, 1.0, 0.5);
        let rec = r.record(Opponent::Random, 0.0, 0.5);
        assert_eq!((rec.points, rec.weight, rec.games), (0.5, 1.5, 2));
        assert_eq!(r.rate(Opponent::Random), 1.0 / 2.5);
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
