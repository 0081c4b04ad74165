//! The stored snapshots' ratings with uncertainty, and the champion.
//!
//! Every game the league holds is used, whatever its age: self-play results (the rows kept and
//! the per-version-pair totals older rows were folded into), results against a frozen snapshot
//! of the opponent pool (a game between the learning side's version and the snapshot's) and
//! games rated outside self-play (`ReportRatings`). Games against the scripted or random player
//! are not rated (their rows are left out; folded, their side is a negative version, which no
//! snapshot is). A game names policy versions; a version's games are credited to the stored
//! snapshot it descends from: the newest version of its side published to the league (stored)
//! at or before it. A learner stores every `league_publish_every`-th publication, so a stored
//! snapshot stands for itself and the few unstored versions trained after it. A game counts
//! only when both its versions are credited to a stored snapshot: games of versions whose
//! snapshot has since been pruned (their weights are gone), or that descend from no stored
//! snapshot (published before the side's first stored one), are left out. The
//! [`crate::skill`] fit over those games rates each stored snapshot with a standard deviation.
//! Rating games (`rating_games`: the gate's games and seeded tournament games) name stored
//! snapshots exactly; those against the random player (version 0) enter the fit with random
//! as one more player, which ties every challenger's games to a common anchor (random itself
//! is not listed). The champion is not chosen here but by the gate (`store::gate`).

use std::collections::{BTreeMap, HashMap};

use rusqlite::params;
use spac_core::Side;

use super::{Store, side_of};
use crate::LeagueError;
use crate::domain::{Crosstable, Pairing, SnapshotRating};
use crate::skill::{self, PairGames};

/// The random player's place in [`VersionGames`] (no version is negative but the folded
/// scripted and random pool opponents, -2 and -3, which are not rated).
const RANDOM: i64 = -1;

/// Games between two versions: `(side-tagged version a, version b, games, points of a, wins
/// of a, draws, wins of b)`.
type VersionGames = ((Side, i64), (Side, i64), f64, f64, u64, u64, u64);

impl Store {
    /// Every stored snapshot that has games, rated, best lower bound first.
    pub(crate) fn snapshot_ratings(
        &self,
        run_id: &str,
    ) -> Result<Vec<SnapshotRating>, LeagueError> {
        Ok(self.crosstable(run_id)?.snapshots)
    }

    /// The rated snapshots and the games between each pair of them (the payoff matrix);
    /// refitted only after a write changed the run.
    pub(crate) fn crosstable(&self, run_id: &str) -> Result<Crosstable, LeagueError> {
        self.run(run_id)?;
        let generation = self.generation.get(run_id).copied().unwrap_or(0);
        if let Some((g, c)) = self.fit_cache.borrow().get(run_id)
            && *g == generation
        {
            return Ok(c.clone());
        }
        let fitted = self.fit(run_id)?;
        self.fit_cache
            .borrow_mut()
            .insert(run_id.to_string(), (generation, fitted.clone()));
        Ok(fitted)
    }

    fn fit(&self, run_id: &str) -> Result<Crosstable, LeagueError> {
        let stored: Vec<(Side, i64, String)> = self
            .conn
            .prepare_cached("SELECT side, version, hash FROM snapshots WHERE run_id = ?1")?
            .query_map(params![run_id], |r| {
                Ok((side_of(r.get(0)?), r.get(1)?, r.get(2)?))
            })?
            .collect::<Result<_, _>>()?;
        if stored.is_empty() {
            return Ok(Crosstable::default());
        }
        // Every version ever stored, per side, in order: what a version descends from.
        let mut published: [Vec<i64>; 2] = [Vec::new(), Vec::new()];
        let mut side_of_version = HashMap::new();
        let mut stmt = self.conn.prepare_cached(&format!(
            "SELECT side, version FROM {} WHERE run_id = ?1 ORDER BY version",
            self.published_table
        ))?;
        for row in stmt.query_map(params![run_id], |r| {
            Ok((side_of(r.get(0)?), r.get::<_, i64>(1)?))
        })? {
            let (side, v) = row?;
            published[side.index()].push(v);
            side_of_version.insert(v, side);
        }
        let player: HashMap<i64, usize> =
            stored.iter().enumerate().map(|(i, s)| (s.1, i)).collect();
        // The random player, one more player of the fit (never listed).
        let random = stored.len();
        let credited = |side: Side, v: i64| -> Option<usize> {
            if v == RANDOM {
                return Some(random);
            }
            let list = &published[side.index()];
            let at = list.partition_point(|&p| p <= v);
            let base = *list.get(at.checked_sub(1)?)?;
            player.get(&base).copied()
        };
        // Ordered, so that the fit sums in the same order every time (bit-identical answers).
        let mut pairs: BTreeMap<(usize, usize), PairGames> = BTreeMap::new();
        let mut records = vec![[0u64; 3]; stored.len() + 1];
        for ((sa, va), (sb, vb), games, points, wins_a, draws, wins_b) in
            self.version_games(run_id, &side_of_version)?
        {
            let (Some(a), Some(b)) = (credited(sa, va), credited(sb, vb)) else {
                continue;
            };
            if a == b {
                continue;
            }
            let (key, flip) = if a < b {
                ((a, b), false)
            } else {
                ((b, a), true)
            };
            let e = pairs.entry(key).or_insert(PairGames {
                a: key.0,
                b: key.1,
                games: 0.0,
                score: 0.0,
            });
            e.games += games;
            e.score += if flip { games - points } else { points };
            records[a][0] += wins_a;
            records[a][1] += draws;
            records[a][2] += wins_b;
            records[b][0] += wins_b;
            records[b][1] += draws;
            records[b][2] += wins_a;
        }
        let pairs: Vec<PairGames> = pairs.into_values().collect();
        let fitted = skill::fit(stored.len() + 1, &pairs, self.ratings.prior_sd);
        let pairings = pairs
            .iter()
            .filter(|p| p.b != random && p.a != random)
            .map(|p| Pairing {
                a: stored[p.a].1 as u64,
                b: stored[p.b].1 as u64,
                games: p.games,
                score_a: p.score,
            })
            .collect();
        let mut out: Vec<SnapshotRating> = stored
            .into_iter()
            .zip(fitted)
            .zip(records)
            .filter(|(_, rec)| rec.iter().sum::<u64>() > 0)
            .map(
                |(((side, version, hash), fit), [wins, draws, losses])| SnapshotRating {
                    side,
                    version: version as u64,
                    content_hash: hash,
                    rating: fit.rating,
                    sd: fit.sd,
                    lower: fit.lower(),
                    games: wins + draws + losses,
                    wins,
                    draws,
                    losses,
                },
            )
            .collect();
        out.sort_by(|a, b| b.lower.total_cmp(&a.lower).then(b.version.cmp(&a.version)));
        Ok(Crosstable {
            snapshots: out,
            pairs: pairings,
        })
    }

    /// Every game of the run between two versions, grouped by version pair.
    fn version_games(
        &self,
        run_id: &str,
        side_of_version: &HashMap<i64, Side>,
    ) -> Result<Vec<VersionGames>, LeagueError> {
        let mut out = Vec::new();
        let self_play = |r: &rusqlite::Row<'_>| -> rusqlite::Result<VersionGames> {
            let (v0, v1): (i64, i64) = (r.get(0)?, r.get(1)?);
            let (w0, w1, d) = (
                r.get::<_, i64>(2)? as u64,
                r.get::<_, i64>(3)? as u64,
                r.get::<_, i64>(4)? as u64,
            );
            let games = (w0 + w1 + d) as f64;
            Ok((
                (Side::Zero, v0),
                (Side::One, v1),
                games,
                w0 as f64 + 0.5 * d as f64,
                w0,
                d,
                w1,
            ))
        };
        for sql in [
            "SELECT version0, version1, SUM(outcome = 0), SUM(outcome = 1), SUM(outcome = 2)
             FROM results WHERE run_id = ?1 AND opponent_kind < 2 GROUP BY version0, version1",
            "SELECT version0, version1, wins0, wins1, draws FROM result_totals WHERE run_id = ?1",
        ] {
            let mut stmt = self.conn.prepare_cached(sql)?;
            for row in stmt.query_map(params![run_id], self_play)? {
                out.push(row?);
            }
        }
        // Games played for rating (the gate's, seeded tournaments'), each recorded once.
        let mut stmt = self.conn.prepare_cached(
            "SELECT version_a, version_b, COUNT(*), SUM(score_a), SUM(score_a > 0.75),
                    SUM(score_a >= 0.25 AND score_a <= 0.75), SUM(score_a < 0.25)
             FROM rating_games WHERE run_id = ?1 GROUP BY version_a, version_b",
        )?;
        for row in stmt.query_map(params![run_id], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, f64>(3)?,
                [
                    r.get::<_, i64>(4)?,
                    r.get::<_, i64>(5)?,
                    r.get::<_, i64>(6)?,
                ],
            ))
        })? {
            let (va, vb, games, points, [w, d, l]) = row?;
            // Version 0 in a rating game is the random player.
            let player = |v: i64| {
                if v == 0 {
                    Some((Side::Zero, RANDOM))
                } else {
                    side_of_version.get(&v).map(|&s| (s, v))
                }
            };
            let (Some(a), Some(b)) = (player(va), player(vb)) else {
                continue;
            };
            out.push((a, b, games as f64, points, w as u64, d as u64, l as u64));
        }
        // Games outside self-play: fractional points, so wins and draws are whole games only
        // when the points say so (a game of 1 point is a win, ½ a draw).
        let mut stmt = self.conn.prepare_cached(
            "SELECT version_a, version_b, SUM(games), SUM(score_a) FROM rating_reports
             WHERE run_id = ?1 GROUP BY version_a, version_b",
        )?;
        for row in stmt.query_map(params![run_id], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, f64>(3)?,
            ))
        })? {
            let (va, vb, games, points) = row?;
            let (Some(&sa), Some(&sb)) = (side_of_version.get(&va), side_of_version.get(&vb))
            else {
                continue;
            };
            let games_f = games.max(0) as f64;
            let points = points.clamp(0.0, games_f);
            // Split the games into wins, draws and losses consistent with the points: as many
            // decisive games as the points allow, the half-point remainder a draw.
            let wins_a = points.floor() as u64;
            let draws = u64::from(points - points.floor() >= 0.25);
            let wins_b = (games.max(0) as u64).saturating_sub(wins_a + draws);
            out.push(((sa, va), (sb, vb), games_f, points, wins_a, draws, wins_b));
        }
        Ok(out)
    }
}
