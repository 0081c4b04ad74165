//! Opponent pools in the store: a run's pool as columns of its `runs` row, the pool's win-rate
//! tables (`pool_rates`: one row per learning side and frozen opponent, written in the
//! transaction of each result against a frozen opponent and read back on open, so a restarted
//! league holds the same table), assigning opponents (`AssignOpponents`) and the pool's rows of
//! `Standings`.
//!
//! Assigning reads nothing from the database in the common case: the versions of each side's
//! stored snapshots are cached per run until a publication (which may prune) or a
//! re-registration (which may change the anchors) drops the cache. Each assignment's learning
//! side is drawn uniformly at random, then its opponent from [`pool::assignable`] for that side
//! (the snapshots stored for the other, frozen, side and the learning side's win rates); the
//! generator is per run, seeded from the run id and the episodes the run had recorded when the
//! league first assigned for it (so a restarted league does not repeat its earlier draws).

use rand::{Rng, SeedableRng};
use rusqlite::{Connection, Transaction, params};
use spac_core::Side;
use spac_core::pool::{Anchor, Assignment, Opponent, PoolConfig, Selection, Weighting};

use super::{Store, side_of, side_sql};
use crate::LeagueError;
use crate::domain::PoolRate;
use crate::pool::{self, Record, WinRates};

/// Most assignments one `AssignOpponents` may ask for.
pub(crate) const MAX_ASSIGNMENTS: u32 = 1024;

/// Per run: the generator of its assignments and the cached stored snapshots.
pub(super) struct Assigner {
    rng: rand_pcg::Pcg64Mcg,
    /// Versions of the stored snapshots of each side and its champions; `None` once a change
    /// may have made them stale.
    stored: Option<StoredSides>,
}

/// The versions of each side's stored snapshots and, of those, the gate's champions (by side
/// index).
#[derive(Clone, Default)]
pub(super) struct StoredSides {
    versions: [Vec<u64>; 2],
    champions: [Vec<u64>; 2],
}

impl StoredSides {
    /// What a learning side's opponent is drawn from: the other side's.
    fn frozen_for(&self, learning: Side) -> pool::Frozen<'_> {
        let i = learning.opponent().index();
        pool::Frozen {
            stored: &self.versions[i],
            champions: &self.champions[i],
        }
    }
}

/// `OpponentKind`'s number and the version column of an opponent (as `results` and
/// `pool_rates` store them).
pub(super) fn opponent_sql(o: Opponent) -> (i64, i64) {
    match o {
        Opponent::Latest => (0, 0),
        Opponent::Snapshot(v) => (1, i64::try_from(v).unwrap_or(i64::MAX)),
        Opponent::Scripted => (2, 0),
        Opponent::Random => (3, 0),
    }
}

/// The opponent of stored columns (None for an unknown kind).
pub(super) fn opponent_of(kind: i64, version: i64) -> Option<Opponent> {
    match kind {
        0 => Some(Opponent::Latest),
        1 => Some(Opponent::Snapshot(version as u64)),
        2 => Some(Opponent::Scripted),
        3 => Some(Opponent::Random),
        _ => None,
    }
}

/// The `kind` labels of `spac_league_assignments_total`, by `OpponentKind` number.
const KIND_LABELS: [&str; 4] = ["latest", "snapshot", "scripted", "random"];

/// A pool as the `runs` columns `pool_selection` .. `pool_decay` hold it.
pub(super) struct PoolColumns {
    pub(super) selection: Option<&'static str>,
    pub(super) size: i64,
    pub(super) latest_ratio: f64,
    pub(super) weighting: &'static str,
    pub(super) anchors: String,
    pub(super) anchor_ratio: f64,
    pub(super) decay: f64,
}

impl From<&PoolConfig> for PoolColumns {
    fn from(p: &PoolConfig) -> Self {
        let (selection, size, latest_ratio, weighting) = match &p.selection {
            Selection::Latest => (None, 0, 0.0, ""),
            Selection::Window { size, latest_ratio } => (Some("window"), *size, *latest_ratio, ""),
            Selection::Champions { size, latest_ratio } => {
                (Some("champions"), *size, *latest_ratio, "")
            }
            Selection::Pfsp {
                weighting,
                size,
                latest_ratio,
            } => (
                Some("pfsp"),
                *size,
                *latest_ratio,
                match weighting {
                    Weighting::Squared => "squared",
                    Weighting::Variance => "variance",
                    Weighting::Linear => "linear",
                },
            ),
        };
        PoolColumns {
            selection,
            size: i64::try_from(size).unwrap_or(i64::MAX),
            latest_ratio,
            weighting,
            anchors: p
                .anchors
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(","),
            anchor_ratio: p.anchor_ratio,
            decay: p.decay,
        }
    }
}

/// The pool stored in a `runs` row's columns (`selection` NULL: "latest"). What does not
/// read back (only a hand-edited file could hold it) is the paper's self-play, with a warning.
pub(super) fn pool_of_columns(
    run_id: &str,
    selection: Option<String>,
    size: i64,
    latest_ratio: f64,
    weighting: &str,
    anchors: &str,
    (anchor_ratio, decay): (f64, f64),
) -> PoolConfig {
    let size = usize::try_from(size).unwrap_or(0);
    let selection = match selection.as_deref() {
        None | Some("latest") => Some(Selection::Latest),
        Some("window") => Some(Selection::Window { size, latest_ratio }),
        Some("champions") => Some(Selection::Champions { size, latest_ratio }),
        Some("pfsp") => match weighting {
            "squared" => Some(Weighting::Squared),
            "variance" => Some(Weighting::Variance),
            "linear" => Some(Weighting::Linear),
            _ => None,
        }
        .map(|weighting| Selection::Pfsp {
            weighting,
            size,
            latest_ratio,
        }),
        Some(_) => None,
    };
    let anchors: Result<Vec<Anchor>, String> = anchors
        .split(',')
        .filter(|a| !a.is_empty())
        .map(str::parse)
        .collect();
    let cfg = match (selection, anchors) {
        (Some(selection), Ok(anchors)) => PoolConfig {
            selection,
            anchors,
            anchor_ratio,
            decay,
        },
        _ => PoolConfig::default(),
    };
    match cfg.check() {
        Ok(()) => cfg,
        Err(e) => {
            tracing::warn!(%run_id, error = %e, "stored opponent pool does not read back; using the paper's self-play");
            PoolConfig::default()
        }
    }
}

/// Writes the learning side's record against `opp` (in a result's transaction).
pub(super) fn save_rate(
    tx: &Transaction<'_>,
    run_id: &str,
    learning: Side,
    opp: Opponent,
    r: &Record,
) -> Result<(), LeagueError> {
    let (kind, version) = opponent_sql(opp);
    tx.prepare_cached(
        "INSERT INTO pool_rates (run_id, learning_side, kind, version, points, weight, games)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)
         ON CONFLICT (run_id, learning_side, kind, version) DO UPDATE SET
           points = excluded.points, weight = excluded.weight, games = excluded.games",
    )?
    .execute(params![
        run_id,
        side_sql(learning),
        kind,
        version,
        r.points,
        r.weight,
        i64::try_from(r.games).unwrap_or(i64::MAX)
    ])?;
    Ok(())
}

/// The stored win-rate tables of a run, by learning side.
pub(super) fn load_rates(conn: &Connection, run_id: &str) -> Result<[WinRates; 2], LeagueError> {
    let mut rates: [WinRates; 2] = Default::default();
    let mut stmt = conn.prepare(
        "SELECT learning_side, kind, version, points, weight, games FROM pool_rates
         WHERE run_id = ?1",
    )?;
    let rows = stmt.query_map(params![run_id], |r| {
        Ok((
            side_of(r.get(0)?),
            r.get::<_, i64>(1)?,
            r.get::<_, i64>(2)?,
            Record {
                points: r.get(3)?,
                weight: r.get(4)?,
                games: r.get::<_, i64>(5)?.max(0) as u64,
            },
        ))
    })?;
    for row in rows {
        let (side, kind, version, rec) = row?;
        if let Some(o) = opponent_of(kind, version).filter(|o| *o != Opponent::Latest) {
            rates[side.index()].insert(o, rec);
        }
    }
    Ok(rates)
}

/// The versions of each side's stored snapshots, and the gate's champions among them.
fn stored_by_side(conn: &Connection, run_id: &str) -> Result<StoredSides, LeagueError> {
    let mut out = StoredSides::default();
    let mut stmt = conn.prepare_cached(
        "SELECT s.side, s.version, EXISTS (SELECT 1 FROM gate_decisions g
           WHERE g.run_id = s.run_id AND g.version = s.version AND g.promoted = 1)
         FROM snapshots s WHERE s.run_id = ?1",
    )?;
    for row in stmt.query_map(params![run_id], |r| {
        Ok((
            side_of(r.get(0)?),
            r.get::<_, i64>(1)?,
            r.get::<_, bool>(2)?,
        ))
    })? {
        let (side, v, champion) = row?;
        out.versions[side.index()].push(v as u64);
        if champion {
            out.champions[side.index()].push(v as u64);
        }
    }
    Ok(out)
}

impl Store {
    /// Drops what assigning cached for `run_id` (its stored snapshots, its champions or its
    /// pool changed).
    pub(super) fn pool_changed(&mut self, run_id: &str) {
        if let Some(a) = self.assigners.get_mut(run_id) {
            a.stored = None;
        }
    }

    /// The opponents of a worker's next `count` episodes (see the module doc).
    pub(crate) fn assign(
        &mut self,
        run_id: &str,
        count: u32,
    ) -> Result<Vec<Assignment>, LeagueError> {
        let state = self.run(run_id)?;
        if count == 0 || count > MAX_ASSIGNMENTS {
            return Err(LeagueError::InvalidArgument(format!(
                "count must be 1 to {MAX_ASSIGNMENTS}, got {count}"
            )));
        }
        let n = count as usize;
        if state.pool.selection == Selection::Latest && state.pool.anchors.is_empty() {
            crate::metrics::assigned(run_id, KIND_LABELS[0], n as u64);
            return Ok(vec![Assignment::SELF_PLAY; n]);
        }
        let episodes = state.episodes;
        if !self.assigners.contains_key(run_id) {
            let seed =
                crate::run::worker_hash(run_id) ^ episodes.wrapping_mul(0x9e37_79b9_7f4a_7c15);
            self.assigners.insert(
                run_id.to_string(),
                Assigner {
                    rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed),
                    stored: None,
                },
            );
        }
        if self
            .assigners
            .get(run_id)
            .is_some_and(|a| a.stored.is_none())
        {
            let stored = stored_by_side(&self.conn, run_id)?;
            warn_unstored_anchors(run_id, &self.runs[run_id].pool, &stored.versions);
            if let Some(a) = self.assigners.get_mut(run_id) {
                a.stored = Some(stored);
            }
        }
        let (Some(state), Some(a)) = (self.runs.get(run_id), self.assigners.get_mut(run_id)) else {
            return Err(LeagueError::Internal("an assigned run vanished".into()));
        };
        let empty = StoredSides::default();
        let stored = a.stored.as_ref().unwrap_or(&empty);
        let dists = Side::BOTH.map(|learning| {
            pool::assignable_from(
                &state.pool,
                stored.frozen_for(learning),
                &state.rates[learning.index()],
            )
        });
        let mut out = Vec::with_capacity(n);
        let mut kinds = [0u64; 4];
        for _ in 0..n {
            let learning = if a.rng.random::<bool>() {
                Side::One
            } else {
                Side::Zero
            };
            let opponent = pool::sample(&dists[learning.index()], &mut a.rng);
            kinds[opponent_sql(opponent).0 as usize] += 1;
            out.push(if opponent == Opponent::Latest {
                Assignment::SELF_PLAY
            } else {
                Assignment {
                    opponent,
                    learning_side: learning,
                }
            });
        }
        for (kind, k) in KIND_LABELS.into_iter().zip(kinds) {
            if k > 0 {
                crate::metrics::assigned(run_id, kind, k);
            }
        }
        Ok(out)
    }

    /// The pool's rows of a run's standings: per learning side, every frozen opponent it may
    /// be assigned now or has a record against (snapshots: while stored), with its win rate
    /// and probability; by side, then snapshots (newest first), scripted, random.
    pub(super) fn pool_rates(&self, run_id: &str) -> Result<Vec<PoolRate>, LeagueError> {
        let state = self.run(run_id)?;
        let stored = match self.assigners.get(run_id).and_then(|a| a.stored.clone()) {
            Some(s) => s,
            None => stored_by_side(&self.conn, run_id)?,
        };
        let mut out = Vec::new();
        for learning in Side::BOTH {
            let rates = &state.rates[learning.index()];
            let frozen = stored.frozen_for(learning);
            let frozen_stored = frozen.stored;
            let dist = pool::assignable_from(&state.pool, frozen, rates);
            // Records against pruned snapshots are kept (a late result may still name one)
            // but not shown: the rows stay as few as the stored snapshots.
            let mut opponents: Vec<Opponent> = rates
                .iter()
                .map(|(o, _)| o)
                .filter(|o| match o {
                    Opponent::Snapshot(v) => frozen_stored.contains(v),
                    _ => true,
                })
                .collect();
            for (o, _) in &dist {
                if *o != Opponent::Latest && !opponents.contains(o) {
                    opponents.push(*o);
                }
            }
            opponents.sort_by_key(|o| {
                let (kind, version) = opponent_sql(*o);
                (kind, std::cmp::Reverse(version))
            });
            for o in opponents {
                let rec = rates.get(o).unwrap_or_default();
                out.push(PoolRate {
                    learning_side: learning,
                    opponent: o,
                    win_rate: rates.rate(o),
                    games: rec.games,
                    weight: rec.weight,
                    probability: dist.iter().find(|d| d.0 == o).map_or(0.0, |d| d.1),
                });
            }
        }
        Ok(out)
    }
}

/// Warns of `snapshot:<v>` anchors stored for neither side (never assigned until they are).
fn warn_unstored_anchors(run_id: &str, cfg: &PoolConfig, stored: &[Vec<u64>; 2]) {
    for a in &cfg.anchors {
        if let Anchor::Snapshot(v) = a
            && !stored.iter().any(|s| s.contains(v))
        {
            tracing::warn!(%run_id, anchor = %a, "opponent pool anchor names a snapshot the league does not store; it is not assigned");
        }
    }
}
