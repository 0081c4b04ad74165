//! Ratings: a version's rating row (created by its first game, seeded as the `store` module
//! says), its Elo updates, and `ReportRatings` (rated games outside self-play). A report's
//! seeded games go to `rating_games`, once per (pair, seed): the fit reads them there, and
//! `rating_reports` then counts only the unseeded ones (`games`, `score_a`).

use rusqlite::{OptionalExtension, Transaction, params};
use spac_core::Side;

use super::runs::announced_side;
use super::{Store, now_ms, side_of, side_sql, sql_u64};
use crate::LeagueError;
use crate::domain::{Rating, RatingsAck, RatingsReport};
use crate::rating::{self, INITIAL_ELO};

/// A stored rating row (a [`Rating`] without its snapshot's hash), as the writes update it.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RatingRow {
    pub(super) side: Side,
    pub(super) version: u64,
    pub(super) elo: f64,
    pub(super) games: u64,
    pub(super) wins: u64,
    pub(super) draws: u64,
    pub(super) losses: u64,
}

impl Store {
    /// Applies one `ReportRatings` in one transaction: both rating rows and its idempotence
    /// row. Touches neither results nor the run's in-memory state (no episode, no replacement).
    pub(crate) fn report_ratings(&mut self, rep: RatingsReport) -> Result<RatingsAck, LeagueError> {
        self.run(&rep.run_id)?;
        let run_id = rep.run_id.as_str();
        let versions = [
            sql_u64("version_a", rep.versions[0])?,
            sql_u64("version_b", rep.versions[1])?,
        ];
        let report_id = rep.report_id as i64; // only compared, so the bit pattern is enough
        let tx = self.conn.transaction()?;
        let earlier: Option<(i64, i64)> = tx
            .prepare_cached(
                "SELECT version_a, version_b FROM rating_reports
                 WHERE run_id = ?1 AND evaluator_id = ?2 AND report_id = ?3",
            )?
            .query_row(params![run_id, rep.evaluator_id, report_id], |r| {
                Ok((r.get(0)?, r.get(1)?))
            })
            .optional()?;
        if let Some((a, b)) = earlier {
            return Ok(RatingsAck {
                duplicate: true,
                a: rated(&tx, run_id, known_side(&tx, run_id, a)?, a)?,
                b: rated(&tx, run_id, known_side(&tx, run_id, b)?, b)?,
                seen_before: 0,
            });
        }
        let sides = [
            snapshot_side(&tx, run_id, versions[0])?,
            snapshot_side(&tx, run_id, versions[1])?,
        ];
        let mut a = rating_outside_self_play(&tx, run_id, sides[0], versions[0])?;
        let mut b = rating_outside_self_play(&tx, run_id, sides[1], versions[1])?;
        let new_ratings = u64::from(a.games == 0) + u64::from(b.games == 0);
        let mut total = 0.0;
        let mut counted = 0i64;
        let mut seen_before = 0u32;
        for (i, &score) in rep.scores_a.iter().enumerate() {
            let score = f64::from(score);
            // A seeded game is recorded in `rating_games` (the fit reads it there) once.
            if let Some(&seed) = rep.seeds.get(i) {
                let pair = [versions[0] as u64, versions[1] as u64];
                if !super::gate::insert_seeded(&tx, run_id, pair, seed, score, &rep.evaluator_id)? {
                    seen_before += 1;
                    continue;
                }
            } else {
                total += score;
                counted += 1;
            }
            (a.elo, b.elo) = rating::update(a.elo, b.elo, score, self.elo_k);
            a.games += 1;
            b.games += 1;
            if score > 0.75 {
                a.wins += 1;
                b.losses += 1;
            } else if score < 0.25 {
                a.losses += 1;
                b.wins += 1;
            } else {
                a.draws += 1;
                b.draws += 1;
            }
        }
        save_rating(&tx, run_id, &a)?;
        save_rating(&tx, run_id, &b)?;
        tx.prepare_cached(
            "INSERT INTO rating_reports (run_id, evaluator_id, report_id, version_a, version_b,
               games, score_a, unix_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        )?
        .execute(params![
            run_id,
            rep.evaluator_id,
            report_id,
            versions[0],
            versions[1],
            counted,
            total,
            now_ms()
        ])?;
        let reply = RatingsAck {
            duplicate: false,
            a: rated(&tx, run_id, sides[0], versions[0])?,
            b: rated(&tx, run_id, sides[1], versions[1])?,
            seen_before,
        };
        tx.commit()?;
        *self.rating_rows.entry(run_id.to_string()).or_default() += new_ratings;
        self.touched(run_id);
        tracing::debug!(%run_id, evaluator = %rep.evaluator_id, games = rep.scores_a.len(),
            a = versions[0], b = versions[1], "ratings reported");
        Ok(reply)
    }
}

/// The stored rating row of (side, version), if any.
fn stored_rating(
    tx: &Transaction<'_>,
    run_id: &str,
    side: Side,
    version: i64,
) -> Result<Option<RatingRow>, LeagueError> {
    Ok(tx
        .prepare_cached(
            "SELECT elo, games, wins, draws, losses FROM ratings
             WHERE run_id = ?1 AND side = ?2 AND version = ?3",
        )?
        .query_row(params![run_id, side_sql(side), version], |r| {
            Ok(RatingRow {
                side,
                version: version as u64,
                elo: r.get(0)?,
                games: r.get::<_, i64>(1)? as u64,
                wins: r.get::<_, i64>(2)? as u64,
                draws: r.get::<_, i64>(3)? as u64,
                losses: r.get::<_, i64>(4)? as u64,
            })
        })
        .optional()?)
}

/// The rating row of (side, version), or a fresh one seeded as the module doc says.
pub(super) fn rating_or_seed(
    tx: &Transaction<'_>,
    run_id: &str,
    side: Side,
    version: i64,
) -> Result<RatingRow, LeagueError> {
    match stored_rating(tx, run_id, side, version)? {
        Some(row) => Ok(row),
        None => Ok(fresh_rating(
            side,
            version,
            start_elo(tx, run_id, side, true)?,
        )),
    }
}

/// The rating row of (side, version) for games outside self-play: a fresh one consumes a
/// pending replacement seed only if it is newer than every rated version of its side.
pub(super) fn rating_outside_self_play(
    tx: &Transaction<'_>,
    run_id: &str,
    side: Side,
    version: i64,
) -> Result<RatingRow, LeagueError> {
    if let Some(row) = stored_rating(tx, run_id, side, version)? {
        return Ok(row);
    }
    let newest: Option<i64> = tx
        .prepare_cached("SELECT MAX(version) FROM ratings WHERE run_id = ?1 AND side = ?2")?
        .query_row(params![run_id, side_sql(side)], |r| r.get(0))?;
    let may_seed = newest.is_none_or(|n| version > n);
    Ok(fresh_rating(
        side,
        version,
        start_elo(tx, run_id, side, may_seed)?,
    ))
}

fn fresh_rating(side: Side, version: i64, elo: f64) -> RatingRow {
    RatingRow {
        side,
        version: version as u64,
        elo,
        games: 0,
        wins: 0,
        draws: 0,
        losses: 0,
    }
}

/// Where a new version of `side` starts: the pending replacement seed (consumed) if `may_seed`
/// and there is one, else the rating of the side's highest rated version, else [`INITIAL_ELO`].
fn start_elo(
    tx: &Transaction<'_>,
    run_id: &str,
    side: Side,
    may_seed: bool,
) -> Result<f64, LeagueError> {
    let seed_col = if side == Side::Zero {
        "seed_elo0"
    } else {
        "seed_elo1"
    };
    if may_seed {
        let seed: Option<f64> = tx
            .prepare_cached(&format!("SELECT {seed_col} FROM runs WHERE run_id = ?1"))?
            .query_row(params![run_id], |r| r.get(0))?;
        if let Some(e) = seed {
            tx.prepare_cached(&format!(
                "UPDATE runs SET {seed_col} = NULL WHERE run_id = ?1"
            ))?
            .execute(params![run_id])?;
            return Ok(e);
        }
    }
    Ok(tx
        .prepare_cached(
            "SELECT elo FROM ratings WHERE run_id = ?1 AND side = ?2
             ORDER BY version DESC LIMIT 1",
        )?
        .query_row(params![run_id, side_sql(side)], |r| r.get(0))
        .optional()?
        .unwrap_or(INITIAL_ELO))
}

/// The side a version was announced (or its snapshot published) for: a rated version's
/// snapshot may have been pruned since.
fn known_side(tx: &Transaction<'_>, run_id: &str, version: i64) -> Result<Side, LeagueError> {
    match announced_side(tx, run_id, version)? {
        Some(s) => Ok(side_of(s)),
        None => snapshot_side(tx, run_id, version),
    }
}

/// The side a stored snapshot of the run was published for; NotFound without one.
fn snapshot_side(tx: &Transaction<'_>, run_id: &str, version: i64) -> Result<Side, LeagueError> {
    let side: Option<i64> = tx
        .prepare_cached("SELECT side FROM snapshots WHERE run_id = ?1 AND version = ?2")?
        .query_row(params![run_id, version], |r| r.get(0))
        .optional()?;
    side.map(side_of).ok_or_else(|| {
        LeagueError::NotFound(format!(
            "run `{run_id}` has no stored snapshot of version {version} (only stored snapshots \
             can be rated)"
        ))
    })
}

/// The stored rating of (side, version), with its snapshot's hash.
fn rated(
    tx: &Transaction<'_>,
    run_id: &str,
    side: Side,
    version: i64,
) -> Result<Rating, LeagueError> {
    super::query::rating(tx, run_id, side, version)?.ok_or_else(|| {
        LeagueError::Internal(format!(
            "run `{run_id}`: version {version} has a rating report but no rating"
        ))
    })
}

/// Writes a rating row (new or updated).
pub(super) fn save_rating(
    tx: &Transaction<'_>,
    run_id: &str,
    r: &RatingRow,
) -> Result<(), LeagueError> {
    tx.prepare_cached(
        "INSERT INTO ratings (run_id, side, version, elo, games, wins, draws, losses)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)
         ON CONFLICT (run_id, side, version) DO UPDATE SET
           elo = excluded.elo, games = excluded.games, wins = excluded.wins,
           draws = excluded.draws, losses = excluded.losses",
    )?
    .execute(params![
        run_id,
        side_sql(r.side),
        r.version as i64,
        r.elo,
        r.games as i64,
        r.wins as i64,
        r.draws as i64,
        r.losses as i64
    ])?;
    Ok(())
}
