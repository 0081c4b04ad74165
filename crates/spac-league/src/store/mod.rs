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
//! Opponent pools (`pool`): a run's pool is stored in its `runs` row (an older file's runs are
//! "latest", the paper's self-play). A result against a frozen opponent is an episode of the run
//! but never enters the replacement window (rebuilt on open from self-play rows only); it
//! updates the learning side's win-rate table, a row of `pool_rates` written in the result's
//! transaction and read back on open (not replayed from `results`, whose old rows compaction
//! folds away), so a restarted league assigns from the same table. Snapshot opponents' games are
//! rated (the snapshot's rating row as a game outside self-play starts it), scripted and random
//! players' are not.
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
//!      max_return REAL NULL, max_length NULL, check_versions,
//!      pool_selection TEXT NULL /* NULL: latest; window, pfsp */, pool_size,
//!      pool_latest_ratio REAL, pool_weighting TEXT, pool_anchors TEXT /* a,b,... */,
//!      pool_anchor_ratio REAL, pool_decay REAL)
//! results(run_id, episode, worker_id, report_id, return0, return1, version0, version1, length,
//!         outcome /* 0, 1: that side won; 2: draw */, events BLOB /* GameEvents */,
//!         replacement /* sequence it triggered, NULL */, unix_ms,
//!         opponent_kind /* OpponentKind: 0 self-play, 1 snapshot, 2 scripted, 3 random */,
//!         opponent_version /* the snapshot's, else 0 */, learning_side,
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
//!               PK(run_id, version0, version1))  /* folded result rows; a scripted or random
//!                                                   player's side as version -2 or -3 */
//! pool_rates(run_id, learning_side, kind, version, points REAL, weight REAL, games,
//!            PK(run_id, learning_side, kind, version))  /* the pools' win-rate tables */
//! rating_games(run_id, version_a, version_b /* 0: the random player */, seed,
//!              score_a REAL, a_seat, return_a REAL, return_b REAL, rater, unix_ms,
//!              PK(run_id, version_a, version_b, seed))  /* games played for rating: the
//!                                      gate's and seeded tournament games, each once */
//! gate_decisions(run_id, sequence, version, side, incumbent /* 0: random */, promoted,
//!                games, points REAL, z REAL, env_steps, unix_ms, PK(run_id, sequence))
//!                /* the champion is the last promoted row */
//! ```
//!
//! The gate (`gate`): the run's champion is the last promoted row of `gate_decisions` (with
//! fixed sides, `runs.fixed_sides`, each side's champion is that side's last promoted row, and
//! `rating_games` rows with `paired` = 1 are two episodes of the same side against `opponent`); a
//! rating game's outcome and the decision it completes are written in one transaction, so a
//! restarted league has the same champion and resumes judging the same challenger (its games
//! so far are in `rating_games`; unreported claims are simply handed out again).
//!
//! # Layout
//! - this file: [`Store`] (the connection and every run's in-memory state), opening the
//!   database and rebuilding each run's state from it, the SQL value helpers;
//! - `schema`: the tables, the columns an older file gains on open (and the stand-ins a
//!   read-only view of one gets);
//! - `runs`: registering runs, announcing versions, counting refused reports;
//! - `results`: one transaction per match result (ratings, the replacement, compaction);
//! - `ratings`: rating rows (seeding, updates) and `ReportRatings`;
//! - `fit`: the stored snapshots' ratings with uncertainty (a [`crate::skill`] fit over every
//!   game, each version's games credited to the stored snapshot it descends from) and the
//!   champion;
//! - `snapshots`: publishing a snapshot and pruning to the [`Retention`] policy;
//! - `gate`: the challenger, the rating games handed out (leases) and reported, and the
//!   gate's decisions (`gate::champions`: the champion, or each side's, with its rating;
//!   `gate::rows`: the SQL of games, records, decisions);
//! - `pool`: the opponent pool's columns, win-rate rows, `AssignOpponents` and the pool's rows
//!   of `Standings`;
//! - `query`: read-only questions (events, standings, ratings, snapshots, runs).
//!
//! Everything here takes and returns the league's own records ([`crate::domain`]); the service
//! converts them to and from wire messages.

mod fit;
mod gate;
mod pool;
mod query;
mod ratings;
mod results;
mod runs;
mod schema;
mod snapshots;

use std::collections::HashMap;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, params};
use spac_core::{MatchResult, Side};
use tokio::sync::broadcast;

use crate::domain::{ReplacementEvent, ReplacementRule, ResultBounds};
use crate::run::{RefusedBook, RunState};
use crate::{LeagueError, RatingModel, Retention};

/// The database connection plus every run's in-memory state.
pub(crate) struct Store {
    conn: Connection,
    runs: HashMap<String, RunState>,
    /// Refused reports per run (this process's life).
    refused: HashMap<String, RefusedBook>,
    /// Rating rows per run (so `Standings` need not count them).
    rating_rows: HashMap<String, u64>,
    /// Per run: episodes folded into `result_totals` so far, and when compaction may next be
    /// tried (unix ms) after one that found too few old rows.
    compaction: HashMap<String, (u64, i64)>,
    elo_k: f64,
    draw_margin: f64,
    retention: Retention,
    ratings: RatingModel,
    /// Per run: a counter of committed writes that change its ratings (results, snapshots,
    /// rated games), and the fitted ratings as of a value of it (a fit costs a scan of the
    /// run's results; `Standings` is polled).
    generation: HashMap<String, u64>,
    fit_cache: std::cell::RefCell<HashMap<String, (u64, crate::domain::Crosstable)>>,
    /// The table of every version ever stored: `published`, or `snapshots` in a read-only
    /// view of a file from before `published` existed.
    published_table: &'static str,
    /// Every committed replacement, for live subscribers.
    events: broadcast::Sender<ReplacementEvent>,
    /// Per run: the assignment generator and the cached stored snapshots (`pool`).
    assigners: HashMap<String, pool::Assigner>,
    /// The gate's settings.
    gate: crate::GateConfig,
    /// Per run: the challenger being judged and the games leased to raters (`gate`).
    gates: HashMap<String, gate::Judging>,
}

fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// A u64 that SQLite must order (versions): refused above `i64::MAX`.
fn sql_u64(field: &str, v: u64) -> Result<i64, LeagueError> {
    i64::try_from(v)
        .map_err(|_| LeagueError::InvalidArgument(format!("{field} {v} is above 2^63 - 1")))
}

/// A side as stored (its index).
fn side_sql(side: Side) -> i64 {
    side.index() as i64
}

/// A stored side.
fn side_of(v: i64) -> Side {
    if v == 1 { Side::One } else { Side::Zero }
}

impl Store {
    /// Copies every page of the write-ahead log into the database file and truncates the log.
    pub(crate) fn checkpoint(&mut self) -> Result<(), LeagueError> {
        let (busy, _, _): (i64, i64, i64) =
            self.conn
                .query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |r| {
                    Ok((r.get(0)?, r.get(1)?, r.get(2)?))
                })?;
        if busy != 0 {
            return Err(LeagueError::Internal(
                "the checkpoint was blocked by another reader of the database".into(),
            ));
        }
        Ok(())
    }

    /// Opens (or creates) the database at `path` and rebuilds every run's state.
    pub(crate) fn open(
        path: &Path,
        elo_k: f64,
        draw_margin: f64,
        retention: Retention,
        ratings: RatingModel,
        events: broadcast::Sender<ReplacementEvent>,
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
        // Every statement of the write path stays prepared (the default cache holds 16).
        conn.set_prepared_statement_cache_capacity(64);
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        conn.execute_batch(schema::SCHEMA)?;
        schema::migrate(&conn)?;
        let mut store = Store::new(
            conn,
            (elo_k, draw_margin),
            retention,
            ratings,
            "published",
            events,
        );
        store.rebuild()?;
        Ok(store)
    }

    /// A store over `conn` with no run state yet (see [`Store::rebuild`]).
    fn new(
        conn: Connection,
        (elo_k, draw_margin): (f64, f64),
        retention: Retention,
        ratings: RatingModel,
        published_table: &'static str,
        events: broadcast::Sender<ReplacementEvent>,
    ) -> Store {
        Store {
            conn,
            runs: HashMap::new(),
            refused: HashMap::new(),
            rating_rows: HashMap::new(),
            compaction: HashMap::new(),
            elo_k,
            draw_margin,
            retention,
            ratings,
            generation: HashMap::new(),
            fit_cache: Default::default(),
            published_table,
            events,
            assigners: HashMap::new(),
            gate: crate::GateConfig::default(),
            gates: HashMap::new(),
        }
    }

    /// Sets the gate's settings (checked by the caller).
    pub(crate) fn set_gate(&mut self, gate: crate::GateConfig) {
        self.gate = gate;
    }

    /// Opens the database at `path` read-only (it may be served meanwhile: WAL readers see
    /// every committed transaction) and rebuilds every run's state, without writing anything.
    pub(crate) fn open_read_only(path: &Path, ratings: RatingModel) -> Result<Store, LeagueError> {
        let conn = Connection::open_with_flags(
            path,
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )?;
        let tables: Vec<String> = conn
            .prepare("SELECT name FROM sqlite_master WHERE type = 'table'")
            .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
            .map_err(|e| {
                LeagueError::Internal(format!("{} is not a league database: {e}", path.display()))
            })?;
        let has = |t: &str| tables.iter().any(|n| n == t);
        if !["runs", "results", "snapshots", "ratings", "replacements"]
            .iter()
            .all(|t| has(t))
        {
            return Err(LeagueError::Internal(format!(
                "{} is not a league database (it lacks the league's tables)",
                path.display()
            )));
        }
        // An older file lacks the pool's columns and table: temporary stand-ins (self-play).
        for (table, shim) in schema::READ_ONLY_SHIMS {
            let missing = match *table {
                "runs" => !schema::columns(&conn, "runs")?
                    .iter()
                    .any(|c| c == "pool_selection"),
                "results" => !schema::columns(&conn, "results")?
                    .iter()
                    .any(|c| c == "opponent_kind"),
                t => !has(t),
            };
            if missing {
                conn.execute_batch(shim)?;
            }
        }
        let (events, _) = broadcast::channel(1);
        let published = if has("published") {
            "published"
        } else {
            "snapshots"
        };
        let mut store = Store::new(
            conn,
            (16.0, 0.0),
            Retention::default(),
            ratings,
            published,
            events,
        );
        store.rebuild()?;
        Ok(store)
    }

    fn rebuild(&mut self) -> Result<(), LeagueError> {
        // A file opened read-only keeps its columns: one from before fixed sides is mirrored.
        let fixed = if schema::columns(&self.conn, "runs")?
            .iter()
            .any(|c| c == "fixed_sides")
        {
            "fixed_sides"
        } else {
            "0"
        };
        let mut stmt = self.conn.prepare(&format!(
            "SELECT run_id, game, algo, rule_window, rule_margin, rule_enabled, min_workers,
                    min_return, max_return, max_length, check_versions, pool_selection, pool_size,
                    pool_latest_ratio, pool_weighting, pool_anchors, pool_anchor_ratio, pool_decay,
                    {fixed}
             FROM runs"
        ))?;
        let rows = stmt
            .query_map([], |r| {
                let bounds = match (
                    r.get::<_, Option<f64>>(7)?,
                    r.get::<_, Option<f64>>(8)?,
                    r.get::<_, Option<i64>>(9)?,
                ) {
                    (Some(min_return), Some(max_return), len) => Some(ResultBounds {
                        min_return,
                        max_return,
                        max_length: len.unwrap_or(0) as u32,
                    }),
                    _ => None,
                };
                let run_id = r.get::<_, String>(0)?;
                let pool = pool::pool_of_columns(
                    &run_id,
                    r.get(11)?,
                    r.get(12)?,
                    r.get(13)?,
                    &r.get::<_, String>(14)?,
                    &r.get::<_, String>(15)?,
                    (r.get(16)?, r.get(17)?),
                );
                Ok((
                    run_id,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                    ReplacementRule {
                        window: r.get(3)?,
                        margin: r.get(4)?,
                        enabled: r.get(5)?,
                        min_workers: r.get(6)?,
                    },
                    bounds,
                    r.get::<_, bool>(10)?,
                    pool,
                    r.get::<_, bool>(18)?,
                ))
            })?
            .collect::<Result<Vec<_>, _>>()?;
        drop(stmt);
        for (run_id, game, algo, rule, bounds, check_versions, pool, fixed_sides) in rows {
            let mut state = RunState::new(game, algo, rule)?;
            state.fixed_sides = fixed_sides;
            state.bounds = bounds;
            state.check_versions = check_versions;
            state.pool = pool;
            state.rates = pool::load_rates(&self.conn, &run_id)?;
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
            // Only self-play results enter the rule's window.
            let mut stmt = self.conn.prepare(
                "SELECT return0, return1, version0, version1, length, worker_id, unix_ms
                 FROM results WHERE run_id = ?1 AND episode > ?2 AND opponent_kind = 0
                 ORDER BY episode DESC LIMIT ?3",
            )?;
            let mut recent = stmt
                .query_map(
                    params![run_id, last_at, state.registered_rule.window],
                    |r| {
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
                    },
                )?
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

    /// Records a committed write that changes `run_id`'s ratings.
    pub(crate) fn touched(&mut self, run_id: &str) {
        *self.generation.entry(run_id.to_string()).or_default() += 1;
    }

    /// The state of a known run.
    pub(crate) fn run(&self, run_id: &str) -> Result<&RunState, LeagueError> {
        self.runs
            .get(run_id)
            .ok_or_else(|| LeagueError::UnknownRun(run_id.to_string()))
    }
}
