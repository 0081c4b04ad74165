//! The champions the gate crowned: the run's (or, with fixed sides, each side's) last
//! promotion, with its fitted rating.

use rusqlite::{OptionalExtension, params};
use spac_core::Side;

use super::super::{Store, side_of};
use super::rows::{promoted, snapshot_side};
use crate::LeagueError;
use crate::domain::SnapshotRating;

impl Store {
    /// The champion's version: the gate's last promotion (None before the first). A run
    /// with fixed sides has one per side ([`Store::side_champion_version`]): its last
    /// promotion of either side is what this returns.
    pub(crate) fn champion_version(&self, run_id: &str) -> Result<Option<u64>, LeagueError> {
        Ok(promoted(&self.conn, run_id, None)?.first().copied())
    }

    /// The champion of `side`: with fixed sides, that side's last promotion; otherwise the
    /// run's champion if its snapshot was published for `side`.
    pub(crate) fn side_champion_version(
        &self,
        run_id: &str,
        side: Side,
    ) -> Result<Option<u64>, LeagueError> {
        if self.run(run_id)?.fixed_sides {
            return Ok(promoted(&self.conn, run_id, Some(side))?.first().copied());
        }
        let Some(v) = self.champion_version(run_id)? else {
            return Ok(None);
        };
        Ok((snapshot_side(&self.conn, run_id, v)? == Some(side)).then_some(v))
    }

    /// The champion with its fitted rating (None before the first promotion; None with fixed
    /// sides, whose champions are [`Store::side_champions`]).
    pub(crate) fn champion(&self, run_id: &str) -> Result<Option<SnapshotRating>, LeagueError> {
        if self.run(run_id)?.fixed_sides {
            return Ok(None);
        }
        self.champion_rated(run_id, true)
    }

    /// A fixed-sides run's champion of each side with its fitted rating (empty for a
    /// mirrored run; a side without a champion yet has version 0).
    pub(crate) fn side_champions(&self, run_id: &str) -> Result<Vec<SnapshotRating>, LeagueError> {
        if !self.run(run_id)?.fixed_sides {
            return Ok(Vec::new());
        }
        let mut out = Vec::with_capacity(2);
        for side in [Side::Zero, Side::One] {
            let v = promoted(&self.conn, run_id, Some(side))?.first().copied();
            let rated = match v {
                Some(v) => self.rated(run_id, v, true)?,
                None => None,
            };
            out.push(rated.unwrap_or_else(|| self.unrated(side, 0, String::new())));
        }
        Ok(out)
    }

    /// The champion with its rating from the fit `fresh` (refitted if the run changed since)
    /// or from the latest fit made (a report's acknowledgement: refitting the whole league
    /// after every batch of rating games would cost more than playing them).
    pub(super) fn champion_rated(
        &self,
        run_id: &str,
        fresh: bool,
    ) -> Result<Option<SnapshotRating>, LeagueError> {
        let Some(v) = self.champion_version(run_id)? else {
            return Ok(None);
        };
        self.rated(run_id, v, fresh)
    }

    /// Snapshot `v` with its rating (see [`Store::champion_rated`]; None: not stored).
    fn rated(
        &self,
        run_id: &str,
        v: u64,
        fresh: bool,
    ) -> Result<Option<SnapshotRating>, LeagueError> {
        let cached = if fresh {
            None
        } else {
            self.fit_cache
                .borrow()
                .get(run_id)
                .and_then(|(_, c)| c.snapshots.iter().find(|r| r.version == v).cloned())
        };
        let found = match cached {
            Some(r) => Some(r),
            None => self
                .snapshot_ratings(run_id)?
                .into_iter()
                .find(|r| r.version == v),
        };
        if let Some(r) = found {
            return Ok(Some(r));
        }
        // Promoted, so it has games; only an unusable fit lands here.
        let row: Option<(i64, String)> = self
            .conn
            .query_row(
                "SELECT side, hash FROM snapshots WHERE run_id = ?1 AND version = ?2",
                params![run_id, v as i64],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?;
        Ok(row.map(|(side, hash)| self.unrated(side_of(side), v, hash)))
    }

    /// A snapshot's rating before any game: the prior.
    fn unrated(&self, side: Side, version: u64, content_hash: String) -> SnapshotRating {
        SnapshotRating {
            side,
            version,
            content_hash,
            rating: crate::skill::ORIGIN,
            sd: self.ratings.prior_sd,
            lower: crate::skill::ORIGIN - 1.96 * self.ratings.prior_sd,
            games: 0,
            wins: 0,
            draws: 0,
            losses: 0,
        }
    }
}
