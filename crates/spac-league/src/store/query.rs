//! Read-only questions to the store: replacement events, standings, ratings, snapshots, runs.

use rusqlite::{Connection, OptionalExtension, Row, params};
use spac_core::Side;

use super::{Store, side_of, side_sql, sql_u64};
use crate::LeagueError;
use crate::domain::{
    PolicyQuery, Rating, ReplacementEvent, RunInfo, Standings, StandingsQuery, StoredSnapshot,
};

/// The last column is the version of the snapshot `winner_hash` names (its newest stored
/// version with that hash on the winner's side; 0 without one).
const EVENT_COLUMNS: &str = "run_id, sequence, winner, loser, margin, episodes, winner_version,
    at_episode, winner_hash, unix_ms,
    COALESCE((SELECT MAX(s.version) FROM snapshots s WHERE s.run_id = replacements.run_id
      AND s.side = replacements.winner AND s.hash = replacements.winner_hash), 0)";

fn event_row(r: &Row<'_>) -> rusqlite::Result<ReplacementEvent> {
    Ok(ReplacementEvent {
        run_id: r.get(0)?,
        sequence: r.get::<_, i64>(1)? as u64,
        winner: side_of(r.get(2)?),
        loser: side_of(r.get(3)?),
        margin: r.get(4)?,
        episodes: r.get(5)?,
        winner_version: r.get::<_, i64>(6)? as u64,
        at_episode: r.get::<_, i64>(7)? as u64,
        winner_hash: r.get(8)?,
        unix_ms: r.get(9)?,
        winner_hash_version: r.get::<_, i64>(10)? as u64,
    })
}

/// Replacement `sequence` of a run, if stored.
pub(super) fn event(
    conn: &Connection,
    run_id: &str,
    sequence: i64,
) -> Result<Option<ReplacementEvent>, LeagueError> {
    Ok(conn
        .query_row(
            &format!(
                "SELECT {EVENT_COLUMNS} FROM replacements WHERE run_id = ?1 AND sequence = ?2"
            ),
            params![run_id, sequence],
            event_row,
        )
        .optional()?)
}

/// A page of ratings, best first, by the Elo index. `?2` is unused (the same parameters as
/// [`STORED_RATING_QUERY`]).
const RATING_QUERY: &str = "SELECT r.side, r.version, r.elo, r.games, r.wins, r.draws, r.losses,
      COALESCE(s.hash, '')
    FROM ratings r LEFT JOIN snapshots s
      ON s.run_id = r.run_id AND s.version = r.version AND s.side = r.side
    WHERE r.run_id = ?1 AND ?2 = 0
    ORDER BY r.elo DESC, r.version DESC LIMIT ?3 OFFSET ?4";

/// A page of the ratings of stored snapshots, best first: from the few stored snapshots
/// (`CROSS JOIN` keeps them the outer loop), not a walk down every rating.
const STORED_RATING_QUERY: &str = "SELECT r.side, r.version, r.elo, r.games, r.wins, r.draws,
      r.losses, s.hash
    FROM snapshots s CROSS JOIN ratings r
      ON r.run_id = s.run_id AND r.version = s.version AND r.side = s.side
    WHERE s.run_id = ?1 AND ?2 = 1
    ORDER BY r.elo DESC, r.version DESC LIMIT ?3 OFFSET ?4";

fn rating_query(stored_only: bool) -> &'static str {
    if stored_only {
        STORED_RATING_QUERY
    } else {
        RATING_QUERY
    }
}

/// Ratings in a page at most, and replacements (defaults when a request says 0).
const MAX_PAGE: u32 = 10_000;
/// Ratings in a page when the request does not say.
const DEFAULT_RATINGS: u32 = 50;
/// Replacements in a page when the request does not say.
const DEFAULT_HISTORY: u32 = 20;

/// The rating of (side, version) of a run, if rated.
pub(super) fn rating(
    conn: &Connection,
    run_id: &str,
    side: Side,
    version: i64,
) -> Result<Option<Rating>, LeagueError> {
    Ok(conn
        .query_row(
            "SELECT r.side, r.version, r.elo, r.games, r.wins, r.draws, r.losses,
               COALESCE(s.hash, '')
             FROM ratings r LEFT JOIN snapshots s
               ON s.run_id = r.run_id AND s.version = r.version AND s.side = r.side
             WHERE r.run_id = ?1 AND r.side = ?2 AND r.version = ?3",
            params![run_id, side_sql(side), version],
            rating_row,
        )
        .optional()?)
}

fn rating_row(r: &Row<'_>) -> rusqlite::Result<Rating> {
    Ok(Rating {
        side: side_of(r.get(0)?),
        version: r.get::<_, i64>(1)? as u64,
        elo: r.get(2)?,
        games: r.get::<_, i64>(3)? as u64,
        wins: r.get::<_, i64>(4)? as u64,
        draws: r.get::<_, i64>(5)? as u64,
        losses: r.get::<_, i64>(6)? as u64,
        content_hash: r.get(7)?,
    })
}

impl Store {
    /// Replacements of a run with a sequence above `after`, in order.
    pub(crate) fn events_after(
        &self,
        run_id: &str,
        after: u64,
    ) -> Result<Vec<ReplacementEvent>, LeagueError> {
        self.run(run_id)?;
        let after = sql_u64("after_sequence", after).unwrap_or(i64::MAX);
        let mut stmt = self.conn.prepare_cached(&format!(
            "SELECT {EVENT_COLUMNS} FROM replacements WHERE run_id = ?1 AND sequence > ?2
             ORDER BY sequence"
        ))?;
        let rows = stmt
            .query_map(params![run_id, after], event_row)?
            .collect::<Result<Vec<_>, _>>()?;
        Ok(rows)
    }

    /// A run's standings: totals, the page of ratings `req` asks for, the latest replacements.
    pub(crate) fn standings(&self, req: &StandingsQuery) -> Result<Standings, LeagueError> {
        let run_id = req.run_id.as_str();
        let run = self.run(run_id)?;
        let page = |n: u32, default: u32| i64::from(if n == 0 { default } else { n.min(MAX_PAGE) });
        let (limit, offset) = (
            page(req.max_ratings, DEFAULT_RATINGS),
            i64::from(req.ratings_offset),
        );
        let stored = i64::from(req.stored_only);
        let ratings = self
            .conn
            .prepare_cached(rating_query(req.stored_only))?
            .query_map(params![run_id, stored, limit, offset], rating_row)?
            .collect::<Result<Vec<_>, _>>()?;
        // Counted from the few stored snapshots, or kept in memory: not a scan of every rating.
        let total_ratings: i64 = if req.stored_only {
            self.conn.query_row(
                "SELECT COUNT(*) FROM snapshots s JOIN ratings r ON r.run_id = s.run_id
                   AND r.side = s.side AND r.version = s.version WHERE s.run_id = ?1",
                params![run_id],
                |r| r.get(0),
            )?
        } else {
            self.rating_rows.get(run_id).copied().unwrap_or(0) as i64
        };
        let snapshot_ratings = self.snapshot_ratings(run_id)?;
        // One champion: the gate's last promotion, shown with its fitted rating.
        let fitted_champion = self.champion(run_id)?;
        let champion = match &fitted_champion {
            Some(f) => Some(
                rating(&self.conn, run_id, f.side, f.version as i64)?
                    .map(|r| Rating { elo: f.rating, ..r })
                    .unwrap_or_else(|| Rating {
                        side: f.side,
                        version: f.version,
                        elo: f.rating,
                        games: f.games,
                        wins: f.wins,
                        draws: f.draws,
                        losses: f.losses,
                        content_hash: f.content_hash.clone(),
                    }),
            ),
            None => None,
        };
        let total_replacements: i64 = self.conn.query_row(
            "SELECT COUNT(*) FROM replacements WHERE run_id = ?1",
            params![run_id],
            |r| r.get(0),
        )?;
        let keep = page(req.max_history, DEFAULT_HISTORY);
        let history = self.events_after(run_id, (total_replacements - keep).max(0) as u64)?;
        let shown = offset + ratings.len() as i64;
        let next_ratings_offset = if shown < total_ratings {
            u32::try_from(shown).unwrap_or(0)
        } else {
            0
        };
        let side_wins = [run.outcomes[0], run.outcomes[1]];
        let draws = run.outcomes[2];
        let stored_snapshots: i64 = self.conn.query_row(
            "SELECT COUNT(*) FROM snapshots WHERE run_id = ?1",
            params![run_id],
            |r| r.get(0),
        )?;
        let refused = self.refused.get(run_id);
        let means = run.window_means();
        let lead = means[1] - means[0];
        let leader = spac_core::leader(lead);
        Ok(Standings {
            run_id: run_id.to_string(),
            game: run.game.clone(),
            algo: run.algo.clone(),
            episodes: run.episodes,
            leader,
            leader_margin: lead.abs(),
            champion,
            fitted_champion,
            fixed_sides: run.fixed_sides,
            side_champions: self.side_champions(run_id)?,
            snapshot_ratings,
            gate: self.gate_decisions(run_id)?,
            challenger: self.current_challenger(run_id),
            rating_games: self.rating_game_count(run_id)?,
            ratings,
            history,
            side_wins,
            draws,
            window_means: means,
            total_ratings: total_ratings as u64,
            total_replacements: total_replacements as u64,
            next_ratings_offset,
            refused_reports: refused.map_or(0, |r| r.total),
            refused_by_worker: refused.map(|r| r.top_refused(20)).unwrap_or_default(),
            stored_snapshots: stored_snapshots as u64,
            pool: run.pool.clone(),
            pool_rates: self.pool_rates(run_id)?,
        })
    }

    /// A stored snapshot: by version, the latest of a side, or the champion's.
    pub(crate) fn policy(
        &self,
        run_id: &str,
        which: PolicyQuery,
    ) -> Result<StoredSnapshot, LeagueError> {
        self.run(run_id)?;
        let (clause, arg, what) = match which {
            PolicyQuery::Version(v) => (
                "version = ?2",
                sql_u64("version", v)?,
                format!("version {v}"),
            ),
            PolicyQuery::LatestOf(side) => (
                "side = ?2 ORDER BY version DESC LIMIT 1",
                side_sql(side),
                format!("{side}"),
            ),
            PolicyQuery::Champion if self.run(run_id)?.fixed_sides => {
                return Err(LeagueError::InvalidArgument(format!(
                    "run `{run_id}` has fixed sides (they are not mirror images): it has a \
                     champion per side; ask for the champion of side 0 or 1 (`champion0`, \
                     `champion1`)"
                )));
            }
            PolicyQuery::ChampionOf(side) => {
                let Some(version) = self.side_champion_version(run_id, side)? else {
                    return Err(LeagueError::NotFound(format!(
                        "run `{run_id}` has no champion of {side} yet: no snapshot of that side \
                         has passed the gate (beaten its incumbent over its rating games)"
                    )));
                };
                (
                    "version = ?2",
                    version as i64,
                    format!("the champion of {side}"),
                )
            }
            PolicyQuery::Champion => {
                let Some(version) = self.champion_version(run_id)? else {
                    return Err(LeagueError::NotFound(format!(
                        "run `{run_id}` has no champion yet: no snapshot has passed the gate \
                         (beaten the random player over its rating games); rating games are \
                         played by the run's workers"
                    )));
                };
                ("version = ?2", version as i64, "the champion".to_string())
            }
        };
        let found = self
            .conn
            .query_row(
                &format!(
                    "SELECT side, version, hash, bytes, learner_updates, env_steps FROM snapshots
                     WHERE run_id = ?1 AND {clause}"
                ),
                params![run_id, arg],
                |r| {
                    Ok(StoredSnapshot {
                        run_id: run_id.to_string(),
                        side: side_of(r.get(0)?),
                        version: r.get::<_, i64>(1)? as u64,
                        content_hash: r.get(2)?,
                        bytes: r.get(3)?,
                        learner_updates: r.get::<_, i64>(4)? as u64,
                        env_steps: r.get::<_, i64>(5)? as u64,
                    })
                },
            )
            .optional()?;
        match found {
            Some(snap) => Ok(snap),
            None => {
                let hint = match which {
                    PolicyQuery::Version(_) => self.stored_versions_hint(run_id, arg),
                    _ => String::new(),
                };
                Err(LeagueError::NotFound(format!(
                    "run `{run_id}` has no snapshot for {what}{hint}"
                )))
            }
        }
    }

    /// `; it stores N snapshots, versions A..B, nearest to V: v.., v..` (empty without any).
    fn stored_versions_hint(&self, run_id: &str, near: i64) -> String {
        let range: Option<(i64, i64, i64)> = self
            .conn
            .query_row(
                "SELECT COUNT(*), MIN(version), MAX(version) FROM snapshots WHERE run_id = ?1",
                params![run_id],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .ok();
        let Some((n, lo, hi)) = range.filter(|r| r.0 > 0) else {
            return "; it stores no snapshots yet".to_string();
        };
        let nearest: Vec<String> = self
            .conn
            .prepare(
                "SELECT version FROM snapshots WHERE run_id = ?1
                 ORDER BY ABS(version - ?2), version LIMIT 4",
            )
            .and_then(|mut st| {
                st.query_map(params![run_id, near], |r| r.get::<_, i64>(0))?
                    .collect::<Result<Vec<_>, _>>()
            })
            .map(|v| v.into_iter().map(|v| format!("v{v}")).collect())
            .unwrap_or_default();
        format!(
            "; it stores {n} snapshots (not every published version), versions {lo}..{hi}, the \
             nearest: {}",
            nearest.join(", ")
        )
    }

    /// Every result row of a run still stored, in recording order.
    pub(crate) fn recorded_results(
        &self,
        run_id: &str,
    ) -> Result<Vec<crate::RecordedResult>, LeagueError> {
        use prost::Message;
        self.run(run_id)?;
        let mut stmt = self.conn.prepare(
            "SELECT episode, worker_id, return0, return1, version0, version1, length, events,
               unix_ms, report_id, opponent_kind, opponent_version, learning_side
             FROM results WHERE run_id = ?1 ORDER BY episode",
        )?;
        let rows = stmt.query_map(params![run_id], |r| {
            let events: Option<Vec<u8>> = r.get(7)?;
            let learning_side = side_of(r.get(12)?);
            Ok(crate::RecordedResult {
                episode: r.get::<_, i64>(0)? as u64,
                worker_id: r.get(1)?,
                returns: [r.get(2)?, r.get(3)?],
                versions: [r.get::<_, i64>(4)? as u64, r.get::<_, i64>(5)? as u64],
                length: r.get(6)?,
                events: events.and_then(|b| spac_proto::v1::GameEvents::decode(b.as_slice()).ok()),
                unix_ms: r.get(8)?,
                report_id: r.get::<_, i64>(9)? as u64,
                opponent: super::pool::opponent_of(r.get(10)?, r.get(11)?)
                    .filter(|o| *o != spac_core::pool::Opponent::Latest)
                    .map(|opponent| spac_core::pool::Assignment {
                        opponent,
                        learning_side,
                    }),
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Every run, by id.
    pub(crate) fn list_runs(&self) -> Vec<RunInfo> {
        let mut runs: Vec<_> = self
            .runs
            .iter()
            .map(|(id, s)| RunInfo {
                run_id: id.clone(),
                game: s.game.clone(),
                algo: s.algo.clone(),
                episodes: s.episodes,
                replacements: s.last_sequence,
                pool: s.pool.clone(),
            })
            .collect();
        runs.sort_by(|a, b| a.run_id.cmp(&b.run_id));
        runs
    }
}
