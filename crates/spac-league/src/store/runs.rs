//! Runs and their versions: registering a run (or again, with updated settings), announcing
//! the versions a learner hands out, and counting refused reports.

use rusqlite::{Connection, OptionalExtension, Transaction, params};
use spac_core::Side;

use super::pool::PoolColumns;
use super::{Store, now_ms, side_of, side_sql, sql_u64};
use crate::LeagueError;
use crate::domain::{NewRun, Registered, ReplacementRule};
use crate::run::{RefusalKind, RunState};

/// Most versions one `AnnounceVersions` may carry.
const MAX_ANNOUNCED: usize = 4096;

impl Store {
    /// Registers a run, or registers it again with updated settings (result bounds, version
    /// checks, `min_workers`, the opponent pool); the game and the rule must match an existing
    /// run's.
    pub(crate) fn register(&mut self, m: &NewRun) -> Result<Registered, LeagueError> {
        let (run_id, game) = (m.run_id.as_str(), m.game.as_str());
        let rule = m.rule;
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
        let check_versions = m.check_versions;
        let (min_return, max_return, max_length) = match &bounds {
            Some(b) => (
                Some(b.min_return),
                Some(b.max_return),
                Some(i64::from(b.max_length)),
            ),
            None => (None, None, None),
        };
        let compared = ReplacementRule {
            min_workers: 0,
            ..rule
        };
        let created = if let Some(s) = self.runs.get(run_id) {
            if s.game != game || s.registered_rule != compared {
                return Err(LeagueError::RunMismatch(format!(
                    "run `{run_id}` exists with game `{}` and rule {:?}; this registration asks \
                     for game `{game}` and rule {compared:?} (use a new run id for a new setup)",
                    s.game, s.registered_rule
                )));
            }
            false
        } else {
            true
        };
        // One transaction: a new run's row and the fields every registration sets.
        let tx = self.conn.transaction()?;
        if created {
            tx.prepare_cached(
                "INSERT INTO runs (run_id, game, algo, rule_window, rule_margin, rule_enabled,
                   created) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            )?
            .execute(params![
                run_id,
                game,
                m.algo,
                rule.window,
                rule.margin,
                rule.enabled,
                now_ms()
            ])?;
        }
        tx.prepare_cached(
            "UPDATE runs SET min_workers = ?2, min_return = ?3, max_return = ?4, max_length = ?5,
               check_versions = ?6, fixed_sides = ?7 WHERE run_id = ?1",
        )?
        .execute(params![
            run_id,
            rule.min_workers,
            min_return,
            max_return,
            max_length,
            check_versions,
            m.fixed_sides
        ])?;
        let p = PoolColumns::from(&m.pool);
        tx.prepare_cached(
            "UPDATE runs SET pool_selection = ?2, pool_size = ?3, pool_latest_ratio = ?4,
               pool_weighting = ?5, pool_anchors = ?6, pool_anchor_ratio = ?7, pool_decay = ?8
             WHERE run_id = ?1",
        )?
        .execute(params![
            run_id,
            p.selection,
            p.size,
            p.latest_ratio,
            p.weighting,
            p.anchors,
            p.anchor_ratio,
            p.decay
        ])?;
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
        if s.fixed_sides != m.fixed_sides {
            tracing::info!(%run_id, fixed_sides = m.fixed_sides,
                "sides registered as {}", if m.fixed_sides { "fixed (one champion per side)" } else { "mirrored" });
            // A challenge begun under the other rule is judged again under this one.
            self.gates.remove(run_id);
        }
        s.fixed_sides = m.fixed_sides;
        if s.pool != m.pool {
            tracing::info!(%run_id, pool = ?m.pool, "opponent pool registered");
        }
        s.pool = m.pool.clone();
        let last_sequence = s.last_sequence;
        self.pool_changed(run_id);
        Ok(Registered {
            created,
            last_sequence,
        })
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

    /// Why `versions` (side 0's, side 1's) are not a pairing the run announced, if they are
    /// not; only the sides in `sides` are checked (a frozen opponent's is not).
    pub(super) fn unannounced(
        &self,
        run_id: &str,
        versions: [i64; 2],
        sides: &[Side],
    ) -> Result<Option<String>, LeagueError> {
        for (i, &v) in versions.iter().enumerate() {
            if !sides.iter().any(|s| s.index() == i) {
                continue;
            }
            match announced_side(&self.conn, run_id, v)? {
                Some(s) if s == i as i64 => {}
                Some(s) => {
                    return Ok(Some(format!(
                        "versions[{i}] = {v} was announced for {}, not side {i}",
                        side_of(s)
                    )));
                }
                None => {
                    let newest: Option<i64> = self
                        .conn
                        .prepare_cached(
                            "SELECT MAX(version) FROM versions WHERE run_id = ?1 AND side = ?2",
                        )?
                        .query_row(params![run_id, i as i64], |r| r.get(0))?;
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
}

/// The side `version` was announced (or published) for, if it was.
pub(super) fn announced_side(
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
pub(super) fn announce_one(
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
            tx.prepare_cached(
                "INSERT INTO versions (run_id, version, side, unix_ms) VALUES (?1, ?2, ?3, ?4)",
            )?
            .execute(params![run_id, v, side_sql(side), now])?;
            Ok(true)
        }
    }
}
