//! The gate's storage and schedule ([`crate::gate`] has the rule): which rating games a rater
//! is handed, recording their outcomes once each, and the decision they complete, in the same
//! transaction.
//!
//! Nothing here is kept only in memory except the leases (which game is reserved for which
//! rater until when): the challenger is recomputed from the tables (the newest stored snapshot
//! above every decided version), its record from `rating_games`, so a restarted league resumes
//! the same challenge. A report of a game the league did not hand out in this process (a lease
//! lost to a restart, or a forged game) is refused: the rater drops it and the game is handed
//! out again, so nothing acknowledged is lost and nothing is counted twice.

use std::collections::HashMap;

use rusqlite::{OptionalExtension, params};
use spac_core::Side;

use super::{Store, now_ms, side_of};
use crate::LeagueError;
use crate::domain::{GateDecision, RatingClaim, RatingGame, RatingGamesAck};
use crate::gate;

mod champions;
mod rows;

pub(super) use rows::insert_seeded;
pub(super) use rows::promoted;
use rows::{
    gauntlet, insert_game, judge, max_incumbent, ordered, record_of, scores, snapshot_side,
};

/// Most games a claim hands out, and a report carries.
pub(crate) const MAX_CLAIM: u32 = 1024;
/// Most games in one report.
pub(crate) const MAX_REPORT: usize = 4096;
/// How long a rater waits before asking again when there is nothing to play (ms).
const IDLE_RETRY_MS: u32 = 500;
/// Decisions listed in `Standings`.
const DECISIONS_SHOWN: i64 = 20;

/// A run's judging in memory: the challenger (None: pick one on the next claim) and the
/// games leased to raters, by (lower version, higher version, seed) → (deadline (unix ms),
/// the paired game's opponent: 0 for a head-to-head game).
#[derive(Debug, Default)]
pub(crate) struct Judging {
    challenger: Option<u64>,
    leases: HashMap<(u64, u64, u64), (i64, u64)>,
    /// The last challengers decided (newest last): a game of theirs reported after the
    /// decision is late (another rater finished first), not forged.
    decided: Vec<u64>,
}

/// Decided challengers remembered to tell late games from forged ones.
const DECIDED_KEPT: usize = 8;

/// One opponent of a challenge: its version, the game indices wanted now, and the games
/// recorded (seed → the challenger's score).
type Wanted = (u64, std::ops::Range<u64>, HashMap<u64, f64>);

impl Store {
    /// The gate's latest decisions, oldest first.
    pub(crate) fn gate_decisions(&self, run_id: &str) -> Result<Vec<GateDecision>, LeagueError> {
        let mut out: Vec<GateDecision> = self
            .conn
            .prepare_cached(
                "SELECT sequence, version, side, incumbent, promoted, games, points, z,
                        env_steps, unix_ms
                 FROM gate_decisions WHERE run_id = ?1 ORDER BY sequence DESC LIMIT ?2",
            )?
            .query_map(params![run_id, DECISIONS_SHOWN], |r| {
                Ok(GateDecision {
                    sequence: r.get::<_, i64>(0)? as u64,
                    version: r.get::<_, i64>(1)? as u64,
                    side: side_of(r.get(2)?),
                    incumbent: r.get::<_, i64>(3)? as u64,
                    promoted: r.get(4)?,
                    games: r.get::<_, i64>(5)? as u64,
                    points: r.get(6)?,
                    z: r.get(7)?,
                    env_steps: r.get::<_, i64>(8)? as u64,
                    unix_ms: r.get(9)?,
                })
            })?
            .collect::<Result<_, _>>()?;
        out.reverse();
        Ok(out)
    }

    /// The challenger being judged (0: none), as `Standings` shows it.
    pub(crate) fn current_challenger(&self, run_id: &str) -> u64 {
        self.gates_challenger(run_id).unwrap_or(0)
    }

    /// The challenger being judged, if one was picked.
    pub(crate) fn gates_challenger(&self, run_id: &str) -> Option<u64> {
        self.gates.get(run_id).and_then(|j| j.challenger)
    }

    /// Rating games recorded for the run.
    pub(crate) fn rating_game_count(&self, run_id: &str) -> Result<u64, LeagueError> {
        Ok(self
            .conn
            .prepare_cached("SELECT COUNT(*) FROM rating_games WHERE run_id = ?1")?
            .query_row(params![run_id], |r| r.get::<_, i64>(0))? as u64)
    }

    /// Hands `rater` up to `max` rating games of the run's current challenge (see the module
    /// doc of [`crate::gate`]), each leased to it.
    pub(crate) fn claim_rating_games(
        &mut self,
        run_id: &str,
        max: u32,
    ) -> Result<RatingClaim, LeagueError> {
        self.run(run_id)?;
        if max == 0 || max > MAX_CLAIM {
            return Err(LeagueError::InvalidArgument(format!(
                "max_games must be 1 to {MAX_CLAIM}, got {max}"
            )));
        }
        let cfg = self.gate.clone();
        let idle = RatingClaim {
            games: Vec::new(),
            lease_ms: cfg.lease_ms,
            retry_after_ms: IDLE_RETRY_MS,
        };
        let Some(challenger) = self.challenger(run_id)? else {
            return Ok(idle);
        };
        // Fixed sides: the challenger's side, and the other side's champion (random before
        // one) as the common opponent of every other paired game (random in the rest).
        let fixed = match self.run(run_id)?.fixed_sides {
            true => {
                let side = snapshot_side(&self.conn, run_id, challenger)?.unwrap_or(Side::Zero);
                let other = promoted(&self.conn, run_id, Some(side.opponent()))?;
                Some((side, other.first().copied().unwrap_or(0)))
            }
            false => None,
        };
        let wanted = self.wanted(run_id, challenger, fixed.map(|f| f.0))?;
        let now = now_ms();
        let judging = self.gates.entry(run_id.to_string()).or_default();
        judging.leases.retain(|_, (deadline, _)| *deadline > now);
        let mut games = Vec::new();
        'pairs: for (opponent, indices, recorded) in wanted {
            for i in indices {
                if games.len() >= max as usize {
                    break 'pairs;
                }
                let seed = gate::game_seed(run_id, challenger, opponent, i);
                let (lo, hi, _) = ordered(challenger, opponent);
                if recorded.contains_key(&seed) || judging.leases.contains_key(&(lo, hi, seed)) {
                    continue;
                }
                let (a_seat, common) = match fixed {
                    Some((side, other)) => (side, if i % 2 == 0 { other } else { 0 }),
                    None if i % 2 == 0 => (Side::Zero, 0),
                    None => (Side::One, 0),
                };
                judging
                    .leases
                    .insert((lo, hi, seed), (now + i64::from(cfg.lease_ms), common));
                games.push(RatingGame {
                    a: challenger,
                    b: opponent,
                    seed,
                    a_seat,
                    returns: [0.0; 2],
                    paired: fixed.is_some(),
                    opponent: common,
                });
            }
        }
        if games.is_empty() {
            return Ok(idle);
        }
        Ok(RatingClaim {
            games,
            lease_ms: cfg.lease_ms,
            retry_after_ms: 0,
        })
    }

    /// Records reported rating games (each once, by its pair and seed) and applies the gate to
    /// the current challenge, in one transaction.
    pub(crate) fn report_rating_games(
        &mut self,
        run_id: &str,
        rater: &str,
        games: &[RatingGame],
    ) -> Result<RatingGamesAck, LeagueError> {
        let run = self.run(run_id)?;
        if games.len() > MAX_REPORT {
            return Err(LeagueError::InvalidArgument(format!(
                "a report carries at most {MAX_REPORT} games, got {}",
                games.len()
            )));
        }
        let mut accepted = Vec::with_capacity(games.len());
        let (mut refused, mut late) = (0u32, 0u32);
        let fixed = run.fixed_sides;
        let judging = self.gates.get(run_id);
        for g in games {
            let (lo, hi, _) = ordered(g.a, g.b);
            // As handed out: paired (with its opponent) exactly when the sides are fixed.
            let leased = judging.is_some_and(|j| {
                j.leases.get(&(lo, hi, g.seed)).is_some_and(|&(_, common)| {
                    g.paired == fixed && (!fixed || g.opponent == common)
                })
            });
            let possible = g.returns.iter().all(|r| r.is_finite())
                && run.out_of_bounds(g.returns, 0).is_none();
            if leased && possible {
                accepted.push(*g);
                continue;
            }
            refused += 1;
            if possible && judging.is_some_and(|j| j.decided.contains(&g.a)) {
                late += 1;
            }
        }
        if refused > late {
            tracing::warn!(%run_id, rater, refused = refused - late,
                "rating games refused (not handed out, or impossible returns)");
        }
        if late > 0 {
            tracing::debug!(%run_id, rater, late,
                "rating games refused: their challenge was already decided");
        }
        if refused > 0 {
            crate::metrics::rating_games_refused(run_id, refused);
        }
        let draw_margin = self.draw_margin;
        let tx = self.conn.transaction()?;
        let mut recorded = 0u32;
        let mut duplicates = 0u32;
        let now = now_ms();
        for g in &accepted {
            let diff = g.returns[0] - g.returns[1];
            let score = if diff > draw_margin {
                1.0
            } else if diff < -draw_margin {
                0.0
            } else {
                0.5
            };
            if insert_game(&tx, run_id, g, score, rater, now)? {
                recorded += 1;
            } else {
                duplicates += 1;
            }
        }
        let challenger = self.gates.get(run_id).and_then(|j| j.challenger);
        let decision = match challenger {
            Some(c) if recorded > 0 => {
                let side = match fixed {
                    true => snapshot_side(&tx, run_id, c)?,
                    false => None,
                };
                judge(&tx, run_id, c, side, &self.gate)?
            }
            _ => None,
        };
        tx.commit()?;
        if let Some(j) = self.gates.get_mut(run_id) {
            for g in &accepted {
                let (lo, hi, _) = ordered(g.a, g.b);
                j.leases.remove(&(lo, hi, g.seed));
            }
            if let Some(d) = &decision {
                j.challenger = None;
                j.leases.clear();
                j.decided.push(d.version);
                if j.decided.len() > DECIDED_KEPT {
                    j.decided.remove(0);
                }
            }
        }
        if recorded > 0 {
            crate::metrics::rating_games(run_id, recorded);
            self.touched(run_id);
        }
        if decision.as_ref().is_some_and(|d| d.promoted) {
            // A `champions` pool draws from the promoted snapshots.
            self.pool_changed(run_id);
        }
        if let Some(d) = &decision {
            tracing::info!(%run_id, version = d.version, incumbent = d.incumbent,
                promoted = d.promoted, games = d.games, points = d.points, z = d.z,
                "gate decided");
            crate::metrics::gate_decision(run_id, d.promoted);
        }
        Ok(RatingGamesAck {
            recorded,
            duplicates,
            refused,
            champion: match fixed {
                true => None,
                false => self.champion_rated(run_id, false)?,
            },
        })
    }

    /// The challenger being judged, picking the newest stored snapshot above every decided
    /// version when there is none (a challenger whose snapshot was pruned is dropped). A
    /// snapshot with the weights of one already judged (the same content hash: a learner that
    /// does not move, or the copy of a winner placed on the loser's side) is not judged again:
    /// testing the same policy over and over would promote it by chance sooner or later.
    fn challenger(&mut self, run_id: &str) -> Result<Option<u64>, LeagueError> {
        if let Some(c) = self.gates.get(run_id).and_then(|j| j.challenger) {
            let stored: bool = self
                .conn
                .prepare_cached(
                    "SELECT EXISTS(SELECT 1 FROM snapshots WHERE run_id = ?1 AND version = ?2)",
                )?
                .query_row(params![run_id, c as i64], |r| r.get(0))?;
            if stored {
                return Ok(Some(c));
            }
        }
        // Fixed sides: each side's newest above that side's decided versions, the sides
        // taking turns (the one decided longer ago first; the other when it has none).
        let sides: Vec<Option<i64>> = if self.run(run_id)?.fixed_sides {
            let last = |side: i64| -> Result<i64, LeagueError> {
                Ok(self
                    .conn
                    .prepare_cached(
                        "SELECT COALESCE(MAX(sequence), 0) FROM gate_decisions
                         WHERE run_id = ?1 AND side = ?2",
                    )?
                    .query_row(params![run_id, side], |r| r.get(0))?)
            };
            if last(1)? < last(0)? {
                vec![Some(1), Some(0)]
            } else {
                vec![Some(0), Some(1)]
            }
        } else {
            vec![None]
        };
        let mut next: Option<i64> = None;
        for side in sides {
            next = self
                .conn
                .prepare_cached(
                    "SELECT s.version FROM snapshots s WHERE s.run_id = ?1 AND s.version > 0
                       AND (?2 IS NULL OR s.side = ?2)
                       AND s.version > COALESCE((SELECT MAX(version) FROM gate_decisions
                         WHERE run_id = ?1 AND (?2 IS NULL OR side = ?2)), 0)
                       AND s.hash NOT IN (SELECT hash FROM gate_decisions WHERE run_id = ?1)
                     ORDER BY s.version DESC LIMIT 1",
                )?
                .query_row(params![run_id, side], |r| r.get(0))
                .optional()?;
            if next.is_some() {
                break;
            }
        }
        let judging = self.gates.entry(run_id.to_string()).or_default();
        judging.challenger = next.map(|v| v as u64);
        judging.leases.clear();
        Ok(judging.challenger)
    }

    /// For each opponent of `challenger`: the game indices wanted now and the games recorded
    /// (seed → challenger's score). With `side` (fixed sides), the opponents are that side's
    /// champions.
    fn wanted(
        &self,
        run_id: &str,
        challenger: u64,
        side: Option<Side>,
    ) -> Result<Vec<Wanted>, LeagueError> {
        let cfg = &self.gate;
        let champions = promoted(&self.conn, run_id, side)?;
        let incumbent = champions.first().copied().unwrap_or(0);
        let gauntlet = gauntlet(&champions, incumbent, cfg.gauntlet);
        let mut out = Vec::new();
        let mut gauntlet_done = true;
        for &g in &gauntlet {
            let recorded = scores(&self.conn, run_id, challenger, g)?;
            let want = u64::from(cfg.gauntlet_games);
            let rec = record_of(run_id, challenger, g, want, &recorded);
            gauntlet_done &= rec.games() >= want;
            out.push((g, 0..want, recorded));
        }
        let recorded = scores(&self.conn, run_id, challenger, incumbent)?;
        let played =
            record_of(run_id, challenger, incumbent, max_incumbent(cfg), &recorded).games();
        let round = u64::from(cfg.round_games);
        // A complete round waits for the gauntlet (the decision is taken at its end).
        let want = if played > 0 && played.is_multiple_of(round) && !gauntlet_done {
            played
        } else {
            gate::incumbent_games_wanted(played, cfg)
        };
        out.insert(0, (incumbent, 0..want, recorded));
        Ok(out)
    }
}
