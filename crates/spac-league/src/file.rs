//! A league's database file read without a server: [`LeagueFile`] opens it read-only (a
//! league may be serving it; SQLite's WAL lets a reader see every committed transaction) and
//! answers questions no RPC needs to, such as every recorded result of a run in order.
//!
//! `spac experiment --service` reads the training episodes of each run from here: the league
//! is the service's record of what was played.

use std::path::Path;

use prost::Message;
use rusqlite::{Connection, OpenFlags, params};
use spac_proto::v1;

use crate::LeagueError;

/// One recorded self-play result, as the league stored it.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedResult {
    /// 1, 2, 3, ... in the order the league recorded the run's results.
    pub episode: u64,
    /// The worker that reported it.
    pub worker_id: String,
    /// Each side's episode return, as reported.
    pub returns: [f64; 2],
    /// The policy version each side played with.
    pub versions: [u64; 2],
    /// Steps the episode lasted.
    pub length: u32,
    /// Game metrics, if the report carried them (the stored message).
    pub events: Option<v1::GameEvents>,
    /// When the league recorded it (its clock, Unix milliseconds).
    pub unix_ms: i64,
}

/// A league database opened read-only.
pub struct LeagueFile {
    conn: Connection,
}

impl LeagueFile {
    /// Opens the database at `path` read-only; a missing file is [`LeagueError::NotFound`]
    /// (never created), a file that is not a league's is an error naming it.
    pub fn open(path: &Path) -> Result<LeagueFile, LeagueError> {
        if !path.is_file() {
            return Err(LeagueError::NotFound(format!(
                "no league database at {}",
                path.display()
            )));
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )?;
        let tables: i64 = conn
            .query_row(
                "SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name IN ('runs', 'results')",
                [],
                |r| r.get(0),
            )
            .map_err(|e| {
                LeagueError::Internal(format!("{} is not a league database: {e}", path.display()))
            })?;
        if tables != 2 {
            return Err(LeagueError::Internal(format!(
                "{} is not a league database (no runs and results tables)",
                path.display()
            )));
        }
        Ok(LeagueFile { conn })
    }

    /// Every result row of `run_id` still stored, in recording order (rows folded into totals
    /// by the retention policy are not among them); an unknown run is
    /// [`LeagueError::UnknownRun`]. Events that do not decode are left out of their row
    /// (`events: None`), never an error.
    pub fn results(&self, run_id: &str) -> Result<Vec<RecordedResult>, LeagueError> {
        let known: i64 = self.conn.query_row(
            "SELECT COUNT(*) FROM runs WHERE run_id = ?1",
            params![run_id],
            |r| r.get(0),
        )?;
        if known == 0 {
            return Err(LeagueError::UnknownRun(run_id.to_string()));
        }
        let mut stmt = self.conn.prepare(
            "SELECT episode, worker_id, return0, return1, version0, version1, length, events,
               unix_ms
             FROM results WHERE run_id = ?1 ORDER BY episode",
        )?;
        let rows = stmt.query_map(params![run_id], |r| {
            let events: Option<Vec<u8>> = r.get(7)?;
            Ok(RecordedResult {
                episode: r.get::<_, i64>(0)? as u64,
                worker_id: r.get(1)?,
                returns: [r.get(2)?, r.get(3)?],
                versions: [r.get::<_, i64>(4)? as u64, r.get::<_, i64>(5)? as u64],
                length: r.get(6)?,
                events: events.and_then(|b| v1::GameEvents::decode(b.as_slice()).ok()),
                unix_ms: r.get(8)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_or_foreign_file_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("none.db");
        let e = LeagueFile::open(&missing).err().unwrap();
        assert!(matches!(e, LeagueError::NotFound(_)), "{e}");
        assert!(!missing.exists(), "opening must not create the file");
        let other = dir.path().join("other.db");
        Connection::open(&other)
            .unwrap()
            .execute_batch("CREATE TABLE t (x INTEGER);")
            .unwrap();
        let e = LeagueFile::open(&other).err().unwrap().to_string();
        assert!(e.contains("not a league database"), "{e}");
        std::fs::write(dir.path().join("junk.db"), b"not sqlite at all, not at all").unwrap();
        assert!(LeagueFile::open(&dir.path().join("junk.db")).is_err());
    }
}
