//! The gate's rows: inserting rating games once by (pair, seed), reading a challenger's record
//! over the gate's own games, and writing a decision (all inside the caller's transaction).

use std::collections::HashMap;

use rusqlite::{OptionalExtension, Transaction, params};
use spac_core::Side;

use super::super::{now_ms, side_of, side_sql};
use crate::LeagueError;
use crate::domain::{GateDecision, RatingGame};
use crate::gate::{self, Decision, Record};

/// A pair's key in `rating_games`: the lower version first (the random player, 0, always).
pub(super) fn ordered(a: u64, b: u64) -> (u64, u64, bool) {
    if a <= b { (a, b, false) } else { (b, a, true) }
}

/// The gauntlet of a challenge: up to `n` earlier champions (newest first, not the incumbent)
/// and the random player (0) when the incumbent is a snapshot.
pub(super) fn gauntlet(champions: &[u64], incumbent: u64, n: u32) -> Vec<u64> {
    let mut g: Vec<u64> = champions
        .iter()
        .copied()
        .filter(|&c| c != incumbent)
        .take(n as usize)
        .collect();
    if incumbent != 0 {
        g.push(0);
    }
    g
}

/// The most games a challenger plays against the incumbent.
pub(super) fn max_incumbent(cfg: &gate::GateConfig) -> u64 {
    u64::from(cfg.max_rounds) * u64::from(cfg.round_games)
}

/// Inserts one rating game; false if that game (pair and seed) was recorded before.
pub(super) fn insert_game(
    tx: &Transaction<'_>,
    run_id: &str,
    g: &RatingGame,
    score_a: f64,
    rater: &str,
    now: i64,
) -> Result<bool, LeagueError> {
    let (lo, hi, flipped) = ordered(g.a, g.b);
    let (score_lo, ret_lo, ret_hi) = if flipped {
        (1.0 - score_a, g.returns[1], g.returns[0])
    } else {
        (score_a, g.returns[0], g.returns[1])
    };
    // Paired games: both played the same side.
    let seat_lo = if flipped && !g.paired {
        g.a_seat.opponent()
    } else {
        g.a_seat
    };
    Ok(tx
        .prepare_cached(
            "INSERT OR IGNORE INTO rating_games (run_id, version_a, version_b, seed, score_a,
               a_seat, return_a, return_b, rater, unix_ms, paired, opponent)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
        )?
        .execute(params![
            run_id,
            lo as i64,
            hi as i64,
            g.seed as i64,
            score_lo,
            side_sql(seat_lo),
            ret_lo,
            ret_hi,
            rater,
            now,
            g.paired,
            g.opponent as i64
        ])?
        == 1)
}

/// Records a seeded game of a tournament (`ReportRatings` with seeds); false if seen before.
pub(in crate::store) fn insert_seeded(
    tx: &Transaction<'_>,
    run_id: &str,
    versions: [u64; 2],
    seed: u64,
    score_a: f64,
    evaluator: &str,
) -> Result<bool, LeagueError> {
    let g = RatingGame {
        a: versions[0],
        b: versions[1],
        seed,
        a_seat: Side::Zero,
        returns: [score_a, 1.0 - score_a],
        paired: false,
        opponent: 0,
    };
    insert_game(tx, run_id, &g, score_a, evaluator, now_ms())
}

/// The recorded games between `challenger` and `opponent`: seed → the challenger's score.
pub(super) fn scores(
    conn: &rusqlite::Connection,
    run_id: &str,
    challenger: u64,
    opponent: u64,
) -> Result<HashMap<u64, f64>, LeagueError> {
    let (lo, hi, flipped) = ordered(challenger, opponent);
    Ok(conn
        .prepare_cached(
            "SELECT seed, score_a FROM rating_games
             WHERE run_id = ?1 AND version_a = ?2 AND version_b = ?3",
        )?
        .query_map(params![run_id, lo as i64, hi as i64], |r| {
            let s: f64 = r.get(1)?;
            Ok((
                r.get::<_, i64>(0)? as u64,
                if flipped { 1.0 - s } else { s },
            ))
        })?
        .collect::<Result<_, _>>()?)
}

/// The challenger's record over the gate's own games against `opponent` (indices below
/// `limit`: only seeds the gate issues count, never a tournament's games of the same pair).
pub(super) fn record_of(
    run_id: &str,
    challenger: u64,
    opponent: u64,
    limit: u64,
    recorded: &HashMap<u64, f64>,
) -> Record {
    let mut rec = Record::default();
    let mut found = 0usize;
    let mut i = 0u64;
    // Every recorded gate game has an index below what was handed out; stop once all the
    // pair's rows are accounted for (or past any index the gate can have issued).
    while found < recorded.len() && i < limit {
        if let Some(&s) = recorded.get(&gate::game_seed(run_id, challenger, opponent, i)) {
            rec.add(s);
            found += 1;
        }
        i += 1;
    }
    rec
}

/// Every promoted version of the run (of `side` only, if given), newest first.
pub(in crate::store) fn promoted(
    conn: &rusqlite::Connection,
    run_id: &str,
    side: Option<Side>,
) -> Result<Vec<u64>, LeagueError> {
    Ok(conn
        .prepare_cached(
            "SELECT version FROM gate_decisions WHERE run_id = ?1 AND promoted = 1
               AND (?2 IS NULL OR side = ?2)
             ORDER BY sequence DESC",
        )?
        .query_map(params![run_id, side.map(side_sql)], |r| r.get::<_, i64>(0))?
        .map(|v| v.map(|v| v as u64))
        .collect::<Result<_, _>>()?)
}

/// The side a stored snapshot was published for (None: not stored).
pub(in crate::store) fn snapshot_side(
    conn: &rusqlite::Connection,
    run_id: &str,
    version: u64,
) -> Result<Option<Side>, LeagueError> {
    Ok(conn
        .prepare_cached("SELECT side FROM snapshots WHERE run_id = ?1 AND version = ?2")?
        .query_row(params![run_id, version as i64], |r| r.get::<_, i64>(0))
        .optional()?
        .map(side_of))
}

/// Applies the gate to `challenger` after new games; the decision written, if one was taken.
/// With `side` (a run with fixed sides: the challenger's), the incumbent and the gauntlet are
/// that side's champions.
pub(super) fn judge(
    tx: &Transaction<'_>,
    run_id: &str,
    challenger: u64,
    side: Option<Side>,
    cfg: &gate::GateConfig,
) -> Result<Option<GateDecision>, LeagueError> {
    let champions = promoted(tx, run_id, side)?;
    let incumbent = champions.first().copied().unwrap_or(0);
    let mut gauntlet_records = Vec::new();
    for g in gauntlet(&champions, incumbent, cfg.gauntlet) {
        let s = scores(tx, run_id, challenger, g)?;
        gauntlet_records.push(record_of(
            run_id,
            challenger,
            g,
            u64::from(cfg.gauntlet_games),
            &s,
        ));
    }
    let s = scores(tx, run_id, challenger, incumbent)?;
    let rec = record_of(run_id, challenger, incumbent, max_incumbent(cfg), &s);
    let promoted = match gate::decide(&rec, &gauntlet_records, cfg) {
        Decision::Continue => return Ok(None),
        Decision::Promote => true,
        Decision::Reject => false,
    };
    let snap: Option<(i64, i64, String)> = tx
        .prepare_cached(
            "SELECT side, env_steps, hash FROM snapshots WHERE run_id = ?1 AND version = ?2",
        )?
        .query_row(params![run_id, challenger as i64], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?))
        })
        .optional()?;
    let (side, env_steps, hash) = snap.map_or((Side::Zero, 0, String::new()), |(s, e, h)| {
        (side_of(s), e as u64, h)
    });
    let sequence: i64 = tx
        .prepare_cached(
            "SELECT COALESCE(MAX(sequence), 0) + 1 FROM gate_decisions WHERE run_id = ?1",
        )?
        .query_row(params![run_id], |r| r.get(0))?;
    let d = GateDecision {
        version: challenger,
        side,
        incumbent,
        promoted,
        games: rec.games(),
        points: rec.points(),
        z: rec.z(),
        sequence: sequence as u64,
        unix_ms: now_ms(),
        env_steps,
    };
    tx.prepare_cached(
        "INSERT INTO gate_decisions (run_id, sequence, version, side, incumbent, promoted,
           games, points, z, env_steps, unix_ms, hash)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
    )?
    .execute(params![
        run_id,
        sequence,
        challenger as i64,
        side_sql(side),
        incumbent as i64,
        promoted,
        d.games as i64,
        d.points,
        d.z,
        env_steps as i64,
        d.unix_ms,
        hash
    ])?;
    Ok(Some(d))
}
