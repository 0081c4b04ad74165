//! A league's database file read without a server: [`LeagueFile`] opens it read-only (a
//! league may be serving it; SQLite's WAL lets a reader see every committed transaction) and
//! answers questions no RPC needs to, such as every recorded result of a run in order.
//!
//! `spac experiment --service` reads the training episodes of each run from here: the league
//! is the service's record of what was played.

use std::path::Path;

use spac_proto::v1;

use crate::domain::StandingsQuery;
use crate::store::Store;
use crate::{LeagueError, RatingModel};

/// One recorded result, as the league stored it: a self-play episode, or one played against a
/// frozen opponent of the run's opponent pool (`opponent`).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedResult {
    /// 1, 2, 3, ... in the order the league recorded the run's results.
    pub episode: u64,
    /// The worker that reported it.
    pub worker_id: String,
    /// The worker's id for the report (what deduplicates retries).
    pub report_id: u64,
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
    /// The frozen opponent it was played against, and the side that learned (None: self-play
    /// between both sides' current policies).
    pub opponent: Option<spac_core::pool::Assignment>,
}

/// A league database opened read-only: the answers a league serving it would give (the same
/// code, the same messages), and what no RPC needs.
pub struct LeagueFile {
    store: Store,
}

impl LeagueFile {
    /// Opens the database at `path` read-only with the default [`RatingModel`]; a missing
    /// file is [`LeagueError::NotFound`] (never created), a file that is not a league's is an
    /// error naming it.
    pub fn open(path: &Path) -> Result<LeagueFile, LeagueError> {
        LeagueFile::open_with(path, RatingModel::default())
    }

    /// [`open`](Self::open) with the rating model the league was configured with.
    pub fn open_with(path: &Path, ratings: RatingModel) -> Result<LeagueFile, LeagueError> {
        // A run directory (`runs/<id>`) names its own `league.db`.
        let in_run = path.join("league.db");
        let path = if path.is_dir() && in_run.is_file() {
            in_run.as_path()
        } else {
            path
        };
        if !path.is_file() {
            return Err(LeagueError::NotFound(format!(
                "no league database at {}",
                path.display()
            )));
        }
        Ok(LeagueFile {
            store: Store::open_read_only(path, ratings)?,
        })
    }

    /// Every run, by id.
    pub fn runs(&self) -> Vec<v1::RunInfo> {
        self.store.list_runs().into_iter().map(Into::into).collect()
    }

    /// What `Standings` answers for `req`.
    pub fn standings(
        &self,
        req: &v1::StandingsRequest,
    ) -> Result<v1::StandingsResponse, LeagueError> {
        let q = StandingsQuery::from(req.clone());
        Ok(self.store.standings(&q)?.into())
    }

    /// What `Crosstable` answers for `run_id`.
    pub fn crosstable(&self, run_id: &str) -> Result<v1::CrosstableResponse, LeagueError> {
        Ok(crate::convert::crosstable(
            run_id,
            self.store.crosstable(run_id)?,
        ))
    }

    /// What `GetPolicy` answers for `req`: a stored snapshot (by version, a side's latest, or
    /// the champion).
    pub fn policy(&self, req: &v1::GetPolicyRequest) -> Result<v1::PolicySnapshot, LeagueError> {
        self.store.run(&req.run_id)?;
        let which = crate::convert::policy_query(req.which.as_ref())?;
        Ok(self.store.policy(&req.run_id, which)?.into())
    }

    /// Every replacement of `run_id`, in order.
    pub fn history(&self, run_id: &str) -> Result<Vec<v1::ReplacementEvent>, LeagueError> {
        Ok(self
            .store
            .events_after(run_id, 0)?
            .into_iter()
            .map(Into::into)
            .collect())
    }

    /// Every result row of `run_id` still stored, in recording order (rows folded into totals
    /// by the retention policy are not among them); an unknown run is
    /// [`LeagueError::UnknownRun`]. Events that do not decode are left out of their row
    /// (`events: None`), never an error.
    pub fn results(&self, run_id: &str) -> Result<Vec<RecordedResult>, LeagueError> {
        self.store.recorded_results(run_id)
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
        rusqlite::Connection::open(&other)
            .unwrap()
            .execute_batch("CREATE TABLE t (x INTEGER);")
            .unwrap();
        let e = LeagueFile::open(&other).err().unwrap().to_string();
        assert!(e.contains("not a league database"), "{e}");
        std::fs::write(dir.path().join("junk.db"), b"not sqlite at all, not at all").unwrap();
        assert!(LeagueFile::open(&dir.path().join("junk.db")).is_err());
    }
}
