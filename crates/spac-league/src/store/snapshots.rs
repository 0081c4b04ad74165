//! Snapshots: storing a checked snapshot (its version announced for its side in the same
//! transaction) and pruning the run's stored snapshots to the [`Retention`] policy.

use rusqlite::{OptionalExtension, Transaction, params};

use super::runs::announce_one;
use super::{Store, now_ms, side_of, side_sql, sql_u64};
use crate::domain::{NewSnapshot, Published};
use crate::{LeagueError, Retention};

impl Store {
    /// Stores a checked snapshot.
    pub(crate) fn publish(&mut self, snap: NewSnapshot) -> Result<Published, LeagueError> {
        let run_id = snap.run_id.clone();
        let run = self.run(&run_id)?;
        if run.game != snap.game {
            return Err(LeagueError::InvalidArgument(format!(
                "snapshot plays `{}` but run `{run_id}` plays `{}`",
                snap.game, run.game
            )));
        }
        let version = sql_u64("version", snap.version)?;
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
                return Ok(Published {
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
        // Every champion the gate promoted is kept (the current one and the gauntlet's), and
        // so is the challenger being judged.
        let champion = self.gates_challenger(&run_id).map_or(-1, |c| c as i64);
        let tx = self.conn.transaction()?;
        announce_one(&tx, &run_id, snap.version, snap.side, now_ms())?;
        tx.execute(
            "INSERT OR IGNORE INTO published (run_id, version, side) VALUES (?1, ?2, ?3)",
            params![run_id, version, side_sql(snap.side)],
        )?;
        tx.execute(
            "INSERT INTO snapshots (run_id, version, side, hash, bytes, learner_updates,
               env_steps, unix_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            params![
                run_id,
                version,
                side_sql(snap.side),
                snap.hash,
                snap.bytes,
                snap.learner_updates as i64,
                snap.env_steps as i64,
                now_ms()
            ],
        )?;
        let pruned = prune_snapshots(&tx, &self.retention, &run_id, champion)?;
        tx.commit()?;
        if pruned > 0 {
            crate::metrics::snapshots_pruned(&run_id, pruned);
        }
        crate::metrics::snapshot_published(&run_id);
        self.touched(&run_id);
        // The pool's stored snapshots changed (a new one, perhaps pruned ones).
        self.pool_changed(&run_id);
        Ok(Published {
            content_hash: snap.hash,
            duplicate: false,
        })
    }
}

/// Deletes the run's stored snapshots that [`Retention`] does not keep (nor any champion the
/// gate promoted, nor the `champion` argument: the challenger being judged, -1 for none);
/// returns how many.
fn prune_snapshots(
    tx: &Transaction<'_>,
    ret: &Retention,
    run_id: &str,
    champion: i64,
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
                 WHERE r.run_id = ?1 ORDER BY r.elo DESC, r.version DESC LIMIT ?4)
           UNION SELECT version FROM gate_decisions WHERE run_id = ?1 AND promoted = 1
           UNION SELECT ?5)",
        params![
            run_id,
            i64::from(ret.snapshots_last.max(1)),
            every,
            i64::from(ret.snapshots_top),
            champion
        ],
    )?)
}
