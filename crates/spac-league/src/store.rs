//! The league's durable state: one SQLite file in WAL mode with `synchronous=FULL`, so a commit
//! has reached the disk before the league acknowledges it.
//!
//! Each result report is applied in one transaction (result row, both rating rows, the replacement row
//! if it triggered one); the in-memory state of its run (replacement window, counters) is
//! updated only after that commit, and the replacement is broadcast only after it too. On open,
//! each run's window is rebuilt from its stored results after its last replacement, so a
//! restarted league decides exactly as the old one would have.
//!
//! A report is checked first: its versions must have been announced for their sides (when the
//! run checks versions) and its returns and length must lie within the run's bounds; a refusal
//! is counted in memory per worker. Every publication prunes the run's snapshots to the
//! [`Retention`] policy in its transaction; a report that takes the run past the kept result
//! rows plus a batch folds the oldest (old enough) rows into `result_totals` in its transaction.
//!
//! Ratings: a version's rating row is created by its first result. A new version of a side
//! starts at the rating of that side's highest rated version (the ghost trainer carries the
//! current policy's rating over), or [`INITIAL_ELO`]; the first new version of a side after that
//! side lost a replacement starts at the winner's rating instead (the replacement stores it in
//! `runs.seed_elo<side>` and the first new version consumes it).
//!
//! Rated games outside self-play (`ReportRatings`, e.g. `spac league tournament`) are applied
//! game by game with the same K in one transaction with their idempotence row in
//! `rating_reports`; they change only the two rating rows, never `results`, the replacement
//! window, episode counts or replacements. Each version is rated as the side its snapshot was
//! published for. A version without a rating row starts as a self-play result would start it,
//! except that it consumes a pending replacement seed only when it is newer than every rated
//! version of its side (an old snapshot is not the loser's copy of the winner).
//!
//! # Schema
//! ```sql
//! runs(run_id TEXT PK, game, algo, rule_window, rule_margin REAL, rule_enabled, created,
//!      seed_elo0 REAL NULL, seed_elo1 REAL NULL, min_workers, min_return REAL NULL,
//!      max_return REAL NULL, max_length NULL, check_versions)
//! results(run_id, episode, worker_id, report_id, return0, return1, version0, version1, length,
//!         outcome /* 0, 1: that side won; 2: draw */, events BLOB /* GameEvents */,
//!         replacement /* sequence it triggered, NULL */, unix_ms,
//!         PK(run_id, episode), UNIQUE(run_id, worker_id, report_id))
//! replacements(run_id, sequence, winner, loser, margin, episodes, winner_version, at_episode,
//!              winner_hash, winner_elo, unix_ms, PK(run_id, sequence))
//! snapshots(run_id, version, side, hash, bytes BLOB, learner_updates, env_steps, unix_ms,
//!           PK(run_id, version))
//! ratings(run_id, side, version, elo, games, wins, draws, losses, PK(run_id, side, version))
//! rating_reports(run_id, evaluator_id, report_id, version_a, version_b, games,
//!                score_a REAL /* A's total score */, unix_ms,
//!                PK(run_id, evaluator_id, report_id))
//! versions(run_id, version, side, unix_ms, PK(run_id, version))  /* announced or published */
//! result_totals(run_id, version0, version1, episodes, wins0, wins1, draws, sum_return0,
//!               sum_return1, sum_length, first_episode, last_episode,
//!               PK(run_id, version0, version1))  /* folded result rows */
//! ```

use std::collections::HashMap;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message;
use rusqlite::{Connection, OptionalExtension, Transaction, params};
use spac_core::{MatchResult, Side};
use spac_proto::v1;
use tokio::sync::broadcast;

use crate::rating::{self, INITIAL_ELO};
use crate::run::{NewSnapshot, RatingsReport, RefusalKind, RefusedBook, Report, RunState};
use crate::schema::{RUNS_ADDED, SCHEMA};
use crate::{LeagueError, Retention};

/// Most versions one `AnnounceVersions` may carry.
pub(crate) const MAX_ANNOUNCED: usize = 4096;

/// Result outcome codes of `results.outcome`.
const OUTCOME_DRAW: i64 = 2;

/// The database connection plus every run's in-memory state.
pub(crate) struct Store {
    pub(crate) conn: Connection,
    pub(crate) runs: HashMap<String, RunState>,
    /// Refused reports per run (this process's life).
    pub(crate) refused: HashMap<String, RefusedBook>,
    /// Rating rows per run (so `Standings` need not count them).
    pub(crate) rating_rows: HashMap<String, u64>,
    /// Per run: episodes folded into `result_totals` so far, and when compaction may next be
    /// tried (unix ms) after one that found too few old rows.
    compaction: HashMap<String, (u64, i64)>,
    elo_k: f64,
    draw_margin: f64,
    pub(crate) retention: Retention,
    events: broadcast::Sender<v1::ReplacementEvent>,
}

pub(crate) fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// A u64 that SQLite must order (versions): refused above `i64::MAX`.
pub(crate) fn sql_u64(field: &str, v: u64) -> Result<i64, LeagueError> {
    i64::try_from(v)
        .map_err(|_| LeagueError::InvalidArgument(format!("{field} {v} is above 2^63 - 1")))
}

pub(crate) fn side_sql(side: Side) -> i64 {
    side.index() as i64
}

pub(crate) fn side_of(v: i64) -> Side {
    if v == 1 { Side::One } else { Side::Zero }
}

/// A stored rating row.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RatingRow {
    side: Side,
    version: u64,
    elo: f64,
    games: u64,
    wins: u64,
    draws: u64,
    losses: u64,
}

impl Store {
    /// Opens (or creates) the database at `path` and rebuilds every run's state.
    pub(crate) fn open(
        path: &Path,
        elo_k: f64,
        draw_margin: f64,
        retention: Retention,
        events: broadcast::Sender<v1::ReplacementEvent>,
    ) -> Result<Store, LeagueError> {
        let conn = Connection::open(path)?;
        let mode: String =
            conn.pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(LeagueError::Internal(format!(
                "{} does not support WAL (journal mode is {mode})",
                path.display()
            )));
        }
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        conn.execute_batch(SCHEMA)?;
        migrate(&conn)?;
        let mut store = Store {
            conn,
            runs: HashMap::new(),
            refused: HashMap::new(),
            rating_rows: HashMap::new(),
            compaction: HashMap::new(),
            elo_k,
            draw_margin,
            retention,
            events,
        };
        store.rebuild()?;
        Ok(store)
    }

    fn rebuild(&mut self) -> Result<(), LeagueError> {
        let mut stmt = self.conn.prepare(
            "SELECT run_id, game, algo, rule_window, rule_margin, rule_enabled, min_workers,
                    min_return, max_return, max_length, check_versions FROM runs",
        )?;
        let rows = stmt
            .query_map([], |r| {
                let bounds = match (
                    r.get::<_, Option<f64>>(7)?,
                    r.get::<_, Option<f64>>(8)?,
                    r.get::<_, Option<i64>>(9)?,
                ) {
                    (Some(min_return), Some(max_return), len) => Some(v1::ResultBounds {
                        min_return,
                        max_return,
                        max_length: len.unwrap_or(0) as u32,
                    }),
                    _ => None,
                };
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                    v1::ReplacementRule {
                        window: r.get(3)?,
                        margin: r.get(4)?,
                        enabled: r.get(5)?,
                        min_workers: r.get(6)?,
                    },
                    bounds,
                    r.get::<_, bool>(10)?,
                ))
            })?
            .collect::<Result<Vec<_>, _>>()?;
        drop(stmt);
        for (run_id, game, algo, rule, bounds, check_versions) in rows {
            let mut state = RunState::new(game, algo, rule)?;
            state.bounds = bounds;
            state.check_versions = check_versions;
            let (episodes, last_sequence, last_at, folded): (i64, i64, i64, i64) =
                self.conn.query_row(
                    "SELECT MAX(COALESCE((SELECT MAX(episode) FROM results WHERE run_id = ?1), 0),
                                COALESCE((SELECT MAX(last_episode) FROM result_totals
                                          WHERE run_id = ?1), 0)),
                        COALESCE((SELECT MAX(sequence) FROM replacements WHERE run_id = ?1), 0),
                        COALESCE((SELECT at_episode FROM replacements WHERE run_id = ?1
                                  ORDER BY sequence DESC LIMIT 1), 0),
                        COALESCE((SELECT MAX(last_episode) FROM result_totals
                                  WHERE run_id = ?1), 0)",
                    params![run_id],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
                )?;
            state.episodes = episodes as u64;
            state.last_sequence = last_sequence as u64;
            state.outcomes = self.conn.query_row(
                "SELECT COALESCE(SUM(outcome = 0), 0) + COALESCE((SELECT SUM(wins0)
                          FROM result_totals WHERE run_id = ?1), 0),
                        COALESCE(SUM(outcome = 1), 0) + COALESCE((SELECT SUM(wins1)
                          FROM result_totals WHERE run_id = ?1), 0),
                        COALESCE(SUM(outcome = 2), 0) + COALESCE((SELECT SUM(draws)
                          FROM result_totals WHERE run_id = ?1), 0)
                 FROM results WHERE run_id = ?1",
                params![run_id],
                |r| {
                    Ok([
                        r.get::<_, i64>(0)? as u64,
                        r.get::<_, i64>(1)? as u64,
                        r.get::<_, i64>(2)? as u64,
                    ])
                },
            )?;
            let mut stmt = self.conn.prepare(
                "SELECT return0, return1, version0, version1, length, worker_id, unix_ms
                 FROM results WHERE run_id = ?1 AND episode > ?2 ORDER BY episode DESC LIMIT ?3",
            )?;
            let mut recent = stmt
                .query_map(params![run_id, last_at, state.rule_wire.window], |r| {
                    Ok((
                        MatchResult {
                            returns: [r.get::<_, f64>(0)? as f32, r.get::<_, f64>(1)? as f32],
                            versions: [
                                spac_core::PolicyVersion(r.get::<_, i64>(2)? as u64),
                                spac_core::PolicyVersion(r.get::<_, i64>(3)? as u64),
                            ],
                            length: r.get(4)?,
                        },
                        r.get::<_, String>(5)?,
                        r.get::<_, i64>(6)?,
                    ))
                })?
                .collect::<Result<Vec<_>, _>>()?;
            recent.reverse();
            for (res, worker, at) in &recent {
                if state.observe(res, worker, *at).is_some() {
                    // Cannot happen: the old league would have replaced at that result.
                    tracing::warn!(%run_id, "rebuilt window calls for a replacement; ignored");
                }
            }
            tracing::info!(%run_id, episodes, last_sequence, window = recent.len(), "run restored");
            crate::metrics::run_state(&run_id, &state);
            self.compaction.insert(run_id.clone(), (folded as u64, 0));
            let rated: i64 = self.conn.query_row(
                "SELECT COUNT(*) FROM ratings WHERE run_id = ?1",
                params![run_id],
                |r| r.get(0),
            )?;
            self.rating_rows.insert(run_id.clone(), rated as u64);
            self.runs.insert(run_id, state);
        }
        Ok(())
    }

    /// The state of a known run.
    pub(crate) fn run(&self, run_id: &str) -> Result<&RunState, LeagueError> {
        self.runs
            .get(run_id)
            .ok_or_else(|| LeagueError::UnknownRun(run_id.to_string()))
    }

    /// Creates a run, or checks an existing one; returns (created, last sequence).
    /// A run's rule's `min_workers`, its result bounds and whether it checks versions are
    /// set by every registration (an admin's call); the game and the rest of the rule must
    /// match an existing run's.
    pub(crate) fn register(
        &mut self,
        m: &v1::RegisterRunRequest,
    ) -> Result<(bool, u64), LeagueError> {
        let (run_id, game) = (m.run_id.as_str(), m.game.as_str());
        let rule = m.rule.unwrap_or_default();
        if let Some(b) = &m.bounds
            && !(b.min_return.is_finite()
                && b.max_return.is_finite()
                && b.min_return <= b.max_return)
        {
            return Err(LeagueError::InvalidArgument(format!(
                "result bounds [{}, {}] must be finite with min <= max",
                b.min_return, b.max_return
            )));
        }
        let bounds = m.bounds;
        let check_versions = !m.accept_unannounced_versions;
        let (min_return, max_return, max_length) = match &bounds {
            Some(b) => (
                Some(b.min_return),
                Some(b.max_return),
                Some(i64::from(b.max_length)),
            ),
            None => (None, None, None),
        };
        let compared = v1::ReplacementRule {
            min_workers: 0,
            ..rule
        };
        let created = if let Some(s) = self.runs.get(run_id) {
            if s.game != game || s.rule_wire != compared {
                return Err(LeagueError::RunMismatch(format!(
                    "run `{run_id}` exists with game `{}` and rule {:?}; this registration asks \
                     for game `{game}` and rule {compared:?} (use a new run id for a new setup)",
                    s.game, s.rule_wire
                )));
            }
            false
        } else {
            true
        };
        // One transaction: a new run's row and the fields every registration sets.
        let tx = self.conn.transaction()?;
        if created {
            tx.execute(
                "INSERT INTO runs (run_id, game, algo, rule_window, rule_margin, rule_enabled,
                   created) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![
                    run_id,
                    game,
                    m.algo,
                    rule.window,
                    rule.margin,
                    rule.enabled,
                    now_ms()
                ],
            )?;
        }
        tx.execute(
            "UPDATE runs SET min_workers = ?2, min_return = ?3, max_return = ?4, max_length = ?5,
               check_versions = ?6 WHERE run_id = ?1",
            params![
                run_id,
                rule.min_workers,
                min_return,
                max_return,
                max_length,
                check_versions
            ],
        )?;
        tx.commit()?;
        if created {
            let state = RunState::new(game.to_string(), m.algo.clone(), rule)?;
            crate::metrics::run_state(run_id, &state);
            self.runs.insert(run_id.to_string(), state);
            self.compaction.insert(run_id.to_string(), (0, 0));
        }
        let s = self
            .runs
            .get_mut(run_id)
            .ok_or_else(|| LeagueError::Internal("registered run vanished".into()))?;
        s.min_workers = rule.min_workers;
        s.bounds = bounds;
        s.check_versions = check_versions;
        Ok((created, s.last_sequence))
    }

    /// Counts a refused report and returns its error.
    pub(crate) fn refuse(
        &mut self,
        run_id: &str,
        worker_id: &str,
        kind: RefusalKind,
        err: LeagueError,
    ) -> LeagueError {
        if self.runs.contains_key(run_id) {
            let why = err.to_string();
            self.refused
                .entry(run_id.to_string())
                .or_default()
                .refuse(worker_id, kind, &why);
            crate::metrics::refused(run_id, kind);
            tracing::debug!(%run_id, %worker_id, reason = kind.label(), %why, "report refused");
        }
        err
    }

    /// Registers versions a learner hands out; returns how many were new.
    pub(crate) fn announce(
        &mut self,
        run_id: &str,
        versions: &[(u64, Side)],
    ) -> Result<u32, LeagueError> {
        self.run(run_id)?;
        if versions.len() > MAX_ANNOUNCED {
            return Err(LeagueError::InvalidArgument(format!(
                "{} versions in one AnnounceVersions; at most {MAX_ANNOUNCED}",
                versions.len()
            )));
        }
        let tx = self.conn.transaction()?;
        let mut added = 0;
        let now = now_ms();
        for &(v, side) in versions {
            if announce_one(&tx, run_id, v, side, now)? {
                added += 1;
            }
        }
        tx.commit()?;
        Ok(added)
    }

    /// Why `versions` (side 0's, side 1's) are not a pairing the run announced, if they are not.
    fn unannounced(&self, run_id: &str, versions: [i64; 2]) -> Result<Option<String>, LeagueError> {
        for (i, &v) in versions.iter().enumerate() {
            match announced_side(&self.conn, run_id, v)? {
                Some(s) if s == i as i64 => {}
                Some(s) => {
                    return Ok(Some(format!(
                        "versions[{i}] = {v} was announced for {}, not side {i}",
                        side_of(s)
                    )));
                }
                None => {
                    let newest: Option<i64> = self.conn.query_row(
                        "SELECT MAX(version) FROM versions WHERE run_id = ?1 AND side = ?2",
                        params![run_id, i as i64],
                        |r| r.get(0),
                    )?;
                    let newest = newest.map_or("none yet".to_string(), |n| n.to_string());
                    return Ok(Some(format!(
                        "versions[{i}] = {v} was never announced for run `{run_id}` (a result \
                         may name only versions its learner handed out; the newest of side {i} \
                         is {newest})"
                    )));
                }
            }
        }
        Ok(None)
    }

    /// Applies one report in one transaction; broadcasts the replacement it triggered.
    pub(crate) fn report(&mut self, rep: Report) -> Result<v1::ReportResultResponse, LeagueError> {
        let mut state = self.run(&rep.run_id)?.clone();
        if let Some(why) = state.out_of_bounds(rep.returns, rep.result.length) {
            return Err(self.refuse(
                &rep.run_id,
                &rep.worker_id,
                RefusalKind::OutOfBounds,
                LeagueError::InvalidArgument(why),
            ));
        }
        let versions = match (
            sql_u64("versions[0]", rep.result.versions[0].0),
            sql_u64("versions[1]", rep.result.versions[1].0),
        ) {
            (Ok(a), Ok(b)) => [a, b],
            (Err(e), _) | (_, Err(e)) => {
                let kind = if state.check_versions {
                    RefusalKind::UnknownVersion
                } else {
                    RefusalKind::Malformed
                };
                return Err(self.refuse(&rep.run_id, &rep.worker_id, kind, e));
            }
        };
        if state.check_versions
            && let Some(why) = self.unannounced(&rep.run_id, versions)?
        {
            return Err(self.refuse(
                &rep.run_id,
                &rep.worker_id,
                RefusalKind::UnknownVersion,
                LeagueError::UnknownVersion(why),
            ));
        }
        let report_id = rep.report_id as i64; // only compared, so the bit pattern is enough
        let tx = self.conn.transaction()?;
        let earlier: Option<Option<i64>> = tx
            .query_row(
                "SELECT replacement FROM results WHERE run_id = ?1 AND worker_id = ?2 AND report_id = ?3",
                params![rep.run_id, rep.worker_id, report_id],
                |r| r.get(0),
            )
            .optional()?;
        if let Some(seq) = earlier {
            crate::metrics::duplicate(&rep.run_id);
            let replacement = match seq {
                Some(s) => crate::query::event(&tx, &rep.run_id, s)?,
                None => None,
            };
            return Ok(v1::ReportResultResponse {
                duplicate: true,
                episodes: state.episodes,
                replacement,
            });
        }
        let episode = state.episodes + 1;
        let diff = rep.returns[0] - rep.returns[1];
        let (outcome, score0) = if diff > self.draw_margin {
            (0, 1.0)
        } else if diff < -self.draw_margin {
            (1, 0.0)
        } else {
            (OUTCOME_DRAW, 0.5)
        };
        let mut r0 = rating_or_seed(&tx, &rep.run_id, Side::Zero, versions[0])?;
        let mut r1 = rating_or_seed(&tx, &rep.run_id, Side::One, versions[1])?;
        // Stored rows have played; a row without games is new.
        let new_ratings = u64::from(r0.games == 0) + u64::from(r1.games == 0);
        let (e0, e1) = rating::update(r0.elo, r1.elo, score0, self.elo_k);
        r0.elo = e0;
        r1.elo = e1;
        for (r, won) in [(&mut r0, outcome == 0), (&mut r1, outcome == 1)] {
            r.games += 1;
            if outcome == OUTCOME_DRAW {
                r.draws += 1;
            } else if won {
                r.wins += 1;
            } else {
                r.losses += 1;
            }
            save_rating(&tx, &rep.run_id, r)?;
        }
        let mut event = None;
        let now = now_ms();
        state.outcomes[outcome as usize] += 1;
        if let Some(d) = state.observe(&rep.result, &rep.worker_id, now) {
            let sequence = state.last_sequence + 1;
            let (winner_hash, winner_hash_version): (String, i64) = tx
                .query_row(
                    "SELECT hash, version FROM snapshots WHERE run_id = ?1 AND side = ?2
                     ORDER BY version DESC LIMIT 1",
                    params![rep.run_id, side_sql(d.winner)],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .optional()?
                .unwrap_or_default();
            let winner_elo = if d.winner == Side::Zero { e0 } else { e1 };
            let ev = v1::ReplacementEvent {
                run_id: rep.run_id.clone(),
                sequence,
                winner: spac_proto::side_to_wire(d.winner) as i32,
                loser: spac_proto::side_to_wire(d.loser) as i32,
                margin: f64::from(d.margin),
                episodes: d.episodes as u32,
                winner_version: rep.result.versions[d.winner.index()].0,
                at_episode: episode,
                winner_hash,
                unix_ms: now_ms(),
                winner_hash_version: winner_hash_version as u64,
            };
            tx.execute(
                "INSERT INTO replacements (run_id, sequence, winner, loser, margin, episodes,
                   winner_version, at_episode, winner_hash, winner_elo, unix_ms)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
                params![
                    ev.run_id,
                    sequence as i64,
                    side_sql(d.winner),
                    side_sql(d.loser),
                    ev.margin,
                    ev.episodes,
                    versions[d.winner.index()],
                    episode as i64,
                    ev.winner_hash,
                    winner_elo,
                    ev.unix_ms
                ],
            )?;
            let seed_col = if d.loser == Side::Zero {
                "seed_elo0"
            } else {
                "seed_elo1"
            };
            tx.execute(
                &format!("UPDATE runs SET {seed_col} = ?2 WHERE run_id = ?1"),
                params![rep.run_id, winner_elo],
            )?;
            state.last_sequence = sequence;
            event = Some(ev);
        }
        tx.execute(
            "INSERT INTO results (run_id, episode, worker_id, report_id, return0, return1,
               version0, version1, length, outcome, events, replacement, unix_ms)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
            params![
                rep.run_id,
                episode as i64,
                rep.worker_id,
                report_id,
                rep.returns[0],
                rep.returns[1],
                versions[0],
                versions[1],
                rep.result.length,
                outcome,
                rep.events.as_ref().map(|e| e.encode_to_vec()),
                event.as_ref().map(|e| e.sequence as i64),
                now
            ],
        )?;
        let folded = self
            .compaction
            .get(&rep.run_id)
            .copied()
            .unwrap_or_default();
        let window = u64::from(state.rule_wire.window);
        let compacted = compact(
            &tx,
            &self.retention,
            window,
            &rep.run_id,
            episode,
            now,
            folded,
        )?;
        tx.commit()?;
        self.compaction.insert(rep.run_id.clone(), compacted);
        *self.rating_rows.entry(rep.run_id.clone()).or_default() += new_ratings;
        state.episodes = episode;
        let run_id = rep.run_id;
        crate::metrics::run_state(&run_id, &state);
        self.runs.insert(run_id, state);
        if let Some(ev) = &event {
            tracing::info!(run_id = %ev.run_id, sequence = ev.sequence, winner = ev.winner,
                margin = ev.margin, "replacement");
            // No receivers is fine: watchers catch up from the database.
            let _ = self.events.send(ev.clone());
        }
        Ok(v1::ReportResultResponse {
            duplicate: false,
            episodes: episode,
            replacement: event,
        })
    }

    /// Applies one `ReportRatings` in one transaction: both rating rows and its idempotence
    /// row. Touches neither results nor the run's in-memory state (no episode, no replacement).
    pub(crate) fn report_ratings(
        &mut self,
        rep: RatingsReport,
    ) -> Result<v1::ReportRatingsResponse, LeagueError> {
        self.run(&rep.run_id)?;
        let run_id = rep.run_id.as_str();
        let versions = [
            sql_u64("version_a", rep.versions[0])?,
            sql_u64("version_b", rep.versions[1])?,
        ];
        let report_id = rep.report_id as i64; // only compared, so the bit pattern is enough
        let tx = self.conn.transaction()?;
        let earlier: Option<(i64, i64)> = tx
            .query_row(
                "SELECT version_a, version_b FROM rating_reports
                 WHERE run_id = ?1 AND evaluator_id = ?2 AND report_id = ?3",
                params![run_id, rep.evaluator_id, report_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?;
        if let Some((a, b)) = earlier {
            return Ok(v1::ReportRatingsResponse {
                duplicate: true,
                a: Some(rated(&tx, run_id, known_side(&tx, run_id, a)?, a)?),
                b: Some(rated(&tx, run_id, known_side(&tx, run_id, b)?, b)?),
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
        for &score in &rep.scores_a {
            let score = f64::from(score);
            total += score;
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
        tx.execute(
            "INSERT INTO rating_reports (run_id, evaluator_id, report_id, version_a, version_b,
               games, score_a, unix_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            params![
                run_id,
                rep.evaluator_id,
                report_id,
                versions[0],
                versions[1],
                rep.scores_a.len() as i64,
                total,
                now_ms()
            ],
        )?;
        let reply = v1::ReportRatingsResponse {
            duplicate: false,
            a: Some(rated(&tx, run_id, sides[0], versions[0])?),
            b: Some(rated(&tx, run_id, sides[1], versions[1])?),
        };
        tx.commit()?;
        *self.rating_rows.entry(run_id.to_string()).or_default() += new_ratings;
        tracing::debug!(%run_id, evaluator = %rep.evaluator_id, games = rep.scores_a.len(),
            a = versions[0], b = versions[1], "ratings reported");
        Ok(reply)
    }

    /// Stores a checked snapshot.
    pub(crate) fn publish(
        &mut self,
        snap: NewSnapshot,
    ) -> Result<v1::PublishPolicyResponse, LeagueError> {
        let run_id = snap.wire.run_id.clone();
        let run = self.run(&run_id)?;
        if run.game != snap.game {
            return Err(LeagueError::InvalidArgument(format!(
                "snapshot plays `{}` but run `{run_id}` plays `{}`",
                snap.game, run.game
            )));
        }
        let version = sql_u64("version", snap.wire.version)?;
        let existing: Option<(i64, String)> = self
            .conn
            .query_row(
                "SELECT side, hash FROM snapshots WHERE run_id = ?1 AND version = ?2",
                params![run_id, version],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?;
        if let Some((side, hash)) = existing {
            if side_of(side) == snap.side && hash == snap.hash {
                return Ok(v1::PublishPolicyResponse {
                    content_hash: hash,
                    duplicate: true,
                });
            }
            return Err(LeagueError::SnapshotConflict(format!(
                "run `{run_id}` already holds version {version} ({} , hash {hash}); this one is \
                 {} with hash {} (versions are never reused: publish a new version)",
                side_of(side),
                snap.side,
                snap.hash
            )));
        }
        let tx = self.conn.transaction()?;
        announce_one(&tx, &run_id, snap.wire.version, snap.side, now_ms())?;
        tx.execute(
            "INSERT INTO snapshots (run_id, version, side, hash, bytes, learner_updates,
               env_steps, unix_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            params![
                run_id,
                version,
                side_sql(snap.side),
                snap.hash,
                snap.wire.safetensors.as_ref(),
                snap.wire.learner_updates as i64,
                snap.wire.env_steps as i64,
                now_ms()
            ],
        )?;
        let pruned = prune_snapshots(&tx, &self.retention, &run_id)?;
        tx.commit()?;
        if pruned > 0 {
            crate::metrics::snapshots_pruned(&run_id, pruned);
        }
        crate::metrics::snapshot_published(&run_id);
        Ok(v1::PublishPolicyResponse {
            content_hash: snap.hash,
            duplicate: false,
        })
    }
}

/// Adds the columns an older database's `runs` lacks.
fn migrate(conn: &Connection) -> Result<(), LeagueError> {
    let have: Vec<String> = conn
        .prepare("SELECT name FROM pragma_table_info('runs')")?
        .query_map([], |r| r.get(0))?
        .collect::<Result<_, _>>()?;
    for (col, decl) in RUNS_ADDED {
        if !have.iter().any(|h| h == col) {
            conn.execute_batch(&format!("ALTER TABLE runs ADD COLUMN {col} {decl}"))?;
            tracing::info!(column = col, "league database: added a column to runs");
        }
    }
    Ok(())
}

/// The side `version` was announced (or published) for, if it was.
fn announced_side(
    conn: &Connection,
    run_id: &str,
    version: i64,
) -> Result<Option<i64>, LeagueError> {
    Ok(conn
        .prepare_cached("SELECT side FROM versions WHERE run_id = ?1 AND version = ?2")?
        .query_row(params![run_id, version], |r| r.get(0))
        .optional()?)
}

/// Registers `version` for `side`; false if it was already, an error if for the other side.
fn announce_one(
    tx: &Transaction<'_>,
    run_id: &str,
    version: u64,
    side: Side,
    now: i64,
) -> Result<bool, LeagueError> {
    let v = sql_u64("version", version)?;
    match announced_side(tx, run_id, v)? {
        Some(s) if s == side_sql(side) => Ok(false),
        Some(s) => Err(LeagueError::SnapshotConflict(format!(
            "run `{run_id}`: version {version} was announced for {}, not {side} (versions are \
             run-global: each belongs to one side)",
            side_of(s)
        ))),
        None => {
            tx.execute(
                "INSERT INTO versions (run_id, version, side, unix_ms) VALUES (?1, ?2, ?3, ?4)",
                params![run_id, v, side_sql(side), now],
            )?;
            Ok(true)
        }
    }
}

/// Deletes the run's stored snapshots that [`Retention`] does not keep; returns how many.
fn prune_snapshots(
    tx: &Transaction<'_>,
    ret: &Retention,
    run_id: &str,
) -> Result<usize, LeagueError> {
    let every = i64::try_from(ret.snapshots_every).unwrap_or(i64::MAX);
    Ok(tx.execute(
        "DELETE FROM snapshots WHERE run_id = ?1 AND version NOT IN (
           SELECT version FROM (SELECT version FROM snapshots WHERE run_id = ?1 AND side = 0
                                ORDER BY version DESC LIMIT ?2)
           UNION SELECT version FROM (SELECT version FROM snapshots WHERE run_id = ?1
                                      AND side = 1 ORDER BY version DESC LIMIT ?2)
           UNION SELECT MIN(version) FROM snapshots WHERE run_id = ?1 AND ?3 > 0
                 GROUP BY side, version / MAX(?3, 1)
           UNION SELECT s.version FROM snapshots s JOIN replacements p
                 ON p.run_id = s.run_id AND p.winner = s.side AND p.winner_hash = s.hash
                 WHERE s.run_id = ?1
           UNION SELECT version FROM (SELECT s.version FROM ratings r JOIN snapshots s
                 ON s.run_id = r.run_id AND s.version = r.version AND s.side = r.side
                 WHERE r.run_id = ?1 ORDER BY r.elo DESC, r.version DESC LIMIT ?4))",
        params![
            run_id,
            i64::from(ret.snapshots_last.max(1)),
            every,
            i64::from(ret.snapshots_top)
        ],
    )?)
}

/// Folds the run's oldest result rows into `result_totals` once more than
/// `max(result_rows, window)` plus a batch are stored and the folded ones are old enough.
/// `state` is (episodes folded so far, unix ms before which not to try again); returns the new
/// one. Folds a contiguous range of episodes, so `results` always holds the newest ones.
fn compact(
    tx: &Transaction<'_>,
    ret: &Retention,
    window: u64,
    run_id: &str,
    episode: u64,
    now: i64,
    state: (u64, i64),
) -> Result<(u64, i64), LeagueError> {
    let (folded, next_try) = state;
    let keep = ret.result_rows.max(window).max(1);
    let batch = (keep / 10).max(100);
    if episode <= folded + keep + batch || now < next_try {
        return Ok(state);
    }
    let cutoff = now.saturating_sub(
        i64::try_from(ret.result_min_age_s.saturating_mul(1000)).unwrap_or(i64::MAX),
    );
    let young: Option<i64> = tx.query_row(
        "SELECT MIN(episode) FROM results WHERE run_id = ?1 AND episode > ?2 AND episode <= ?3
           AND unix_ms > ?4",
        params![run_id, folded as i64, (episode - keep) as i64, cutoff],
        |r| r.get(0),
    )?;
    let upto = young.map_or(episode - keep, |y| (y as u64).saturating_sub(1));
    if upto < folded + batch {
        // Too few rows old enough: try again in a while rather than on every report.
        return Ok((folded, now + 10_000));
    }
    let range = params![run_id, folded as i64, upto as i64];
    tx.execute(
        "INSERT INTO result_totals (run_id, version0, version1, episodes, wins0, wins1, draws,
           sum_return0, sum_return1, sum_length, first_episode, last_episode)
         SELECT run_id, version0, version1, COUNT(*), SUM(outcome = 0), SUM(outcome = 1),
           SUM(outcome = 2), SUM(return0), SUM(return1), SUM(length), MIN(episode), MAX(episode)
         FROM results WHERE run_id = ?1 AND episode > ?2 AND episode <= ?3
         GROUP BY version0, version1
         ON CONFLICT (run_id, version0, version1) DO UPDATE SET
           episodes = episodes + excluded.episodes, wins0 = wins0 + excluded.wins0,
           wins1 = wins1 + excluded.wins1, draws = draws + excluded.draws,
           sum_return0 = sum_return0 + excluded.sum_return0,
           sum_return1 = sum_return1 + excluded.sum_return1,
           sum_length = sum_length + excluded.sum_length,
           first_episode = MIN(first_episode, excluded.first_episode),
           last_episode = MAX(last_episode, excluded.last_episode)",
        range,
    )?;
    let n = tx.execute(
        "DELETE FROM results WHERE run_id = ?1 AND episode > ?2 AND episode <= ?3",
        range,
    )?;
    crate::metrics::results_compacted(run_id, n);
    tracing::debug!(%run_id, rows = n, through = upto, "result rows folded into totals");
    Ok((upto, 0))
}

/// The stored rating row of (side, version), if any.
fn stored_rating(
    tx: &Transaction<'_>,
    run_id: &str,
    side: Side,
    version: i64,
) -> Result<Option<RatingRow>, LeagueError> {
    Ok(tx
        .query_row(
            "SELECT elo, games, wins, draws, losses FROM ratings
             WHERE run_id = ?1 AND side = ?2 AND version = ?3",
            params![run_id, side_sql(side), version],
            |r| {
                Ok(RatingRow {
                    side,
                    version: version as u64,
                    elo: r.get(0)?,
                    games: r.get::<_, i64>(1)? as u64,
                    wins: r.get::<_, i64>(2)? as u64,
                    draws: r.get::<_, i64>(3)? as u64,
                    losses: r.get::<_, i64>(4)? as u64,
                })
            },
        )
        .optional()?)
}

/// The rating row of (side, version), or a fresh one seeded as the module doc says.
fn rating_or_seed(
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
fn rating_outside_self_play(
    tx: &Transaction<'_>,
    run_id: &str,
    side: Side,
    version: i64,
) -> Result<RatingRow, LeagueError> {
    if let Some(row) = stored_rating(tx, run_id, side, version)? {
        return Ok(row);
    }
    let newest: Option<i64> = tx.query_row(
        "SELECT MAX(version) FROM ratings WHERE run_id = ?1 AND side = ?2",
        params![run_id, side_sql(side)],
        |r| r.get(0),
    )?;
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
        let seed: Option<f64> = tx.query_row(
            &format!("SELECT {seed_col} FROM runs WHERE run_id = ?1"),
            params![run_id],
            |r| r.get(0),
        )?;
        if let Some(e) = seed {
            tx.execute(
                &format!("UPDATE runs SET {seed_col} = NULL WHERE run_id = ?1"),
                params![run_id],
            )?;
            return Ok(e);
        }
    }
    Ok(tx
        .query_row(
            "SELECT elo FROM ratings WHERE run_id = ?1 AND side = ?2
             ORDER BY version DESC LIMIT 1",
            params![run_id, side_sql(side)],
            |r| r.get(0),
        )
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
        .query_row(
            "SELECT side FROM snapshots WHERE run_id = ?1 AND version = ?2",
            params![run_id, version],
            |r| r.get(0),
        )
        .optional()?;
    side.map(side_of).ok_or_else(|| {
        LeagueError::NotFound(format!(
            "run `{run_id}` has no stored snapshot of version {version} (only stored snapshots \
             can be rated)"
        ))
    })
}

/// The stored rating of (side, version) as its message (with its snapshot's hash).
fn rated(
    tx: &Transaction<'_>,
    run_id: &str,
    side: Side,
    version: i64,
) -> Result<v1::Rating, LeagueError> {
    crate::query::rating(tx, run_id, side, version)?.ok_or_else(|| {
        LeagueError::Internal(format!(
            "run `{run_id}`: version {version} has a rating report but no rating"
        ))
    })
}

fn save_rating(tx: &Transaction<'_>, run_id: &str, r: &RatingRow) -> Result<(), LeagueError> {
    tx.execute(
        "INSERT INTO ratings (run_id, side, version, elo, games, wins, draws, losses)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)
         ON CONFLICT (run_id, side, version) DO UPDATE SET
           elo = excluded.elo, games = excluded.games, wins = excluded.wins,
           draws = excluded.draws, losses = excluded.losses",
        params![
            run_id,
            side_sql(r.side),
            r.version as i64,
            r.elo,
            r.games as i64,
            r.wins as i64,
            r.draws as i64,
            r.losses as i64
        ],
    )?;
    Ok(())
}
