//! Match results: a batch of reports is applied in one transaction (per report its result row,
//! both rating rows, the replacement it triggered and the folding of old rows), then the runs'
//! in-memory state is updated and the replacements broadcast. One report is a batch of one.
//!
//! A result against a frozen opponent of the run's pool (`opponent` set) is an episode of the
//! run like any other (numbered, counted, stored with its opponent), but it never enters the
//! replacement rule's window: it updates the learning side's win-rate table instead (its row in
//! `pool_rates` in the same transaction) with the learning side's score: 1 when its return beat
//! the frozen side's, ½ a draw, 0 a loss (the result's `outcome`: a difference within the
//! league's `draw_margin` is a draw; by default only an exact tie). A snapshot opponent's game
//! is rated like a self-play game between the two versions (the snapshot's rating row as a
//! game outside self-play would start it); a scripted or random player's is not rated at all.

use std::collections::HashMap;

use rusqlite::{OptionalExtension, Transaction, params};
use spac_core::Side;
use spac_core::pool::{Assignment, Opponent};

use super::pool::{opponent_sql, save_rate};
use super::ratings::{rating_or_seed, rating_outside_self_play, save_rating};
use super::{Store, now_ms, side_of, side_sql, sql_u64};
use crate::domain::{ReplacementEvent, Report, ReportAck};
use crate::run::{RefusalKind, RunState};
use crate::{LeagueError, Retention, rating};

/// Result outcome codes of `results.outcome`.
const OUTCOME_DRAW: i64 = 2;

/// A report that passed the checks made outside the transaction.
struct Checked {
    rep: Report,
    versions: [i64; 2],
}

/// What a batch's transaction changed in memory, applied once it commits.
#[derive(Default)]
struct Pending {
    /// Working copies of the runs' states.
    states: HashMap<String, RunState>,
    /// New compaction states per run.
    compaction: HashMap<String, (u64, i64)>,
    /// New rating rows per run.
    new_ratings: HashMap<String, u64>,
    /// Replacements to broadcast, in order.
    events: Vec<ReplacementEvent>,
}

impl Store {
    /// Applies reports in order in **one** transaction (group commit: one fsync for all),
    /// each exactly as it would be applied alone: a refused report gets its error and the
    /// others go on. Nothing is acknowledged, and no in-memory state changes,
    /// before the commit; if the transaction fails, the outer error is returned and nothing
    /// was recorded.
    pub(crate) fn report_many(
        &mut self,
        reps: Vec<Report>,
    ) -> Result<Vec<Result<ReportAck, LeagueError>>, LeagueError> {
        // Checks that read only what a report cannot change (bounds, announced versions).
        let checked: Vec<Result<Checked, LeagueError>> =
            reps.into_iter().map(|rep| self.check(rep)).collect();
        let mut pending = Pending::default();
        let mut acks = Vec::with_capacity(checked.len());
        let tx = self.conn.transaction()?;
        for c in checked {
            acks.push(match c {
                Ok(c) => Ok(apply(
                    &tx,
                    c,
                    &self.runs,
                    &self.compaction,
                    (self.elo_k, self.draw_margin, &self.retention),
                    &mut pending,
                )?),
                Err(e) => Err(e),
            });
        }
        tx.commit()?;
        self.compaction.extend(pending.compaction);
        for (run_id, n) in pending.new_ratings {
            *self.rating_rows.entry(run_id).or_default() += n;
        }
        for (run_id, state) in pending.states {
            crate::metrics::run_state(&run_id, &state);
            self.touched(&run_id);
            self.runs.insert(run_id, state);
        }
        for ev in pending.events {
            tracing::info!(run_id = %ev.run_id, sequence = ev.sequence, winner = ev.winner.index(),
                margin = %format_args!("{:.3}", ev.margin), "replacement");
            // No receivers is fine: watchers catch up from the database.
            let _ = self.events.send(ev);
        }
        Ok(acks)
    }

    /// The checks of a report made before its transaction (refusals are counted here).
    fn check(&mut self, rep: Report) -> Result<Checked, LeagueError> {
        let state = self.run(&rep.run_id)?;
        let check_versions = state.check_versions;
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
                let kind = if check_versions {
                    RefusalKind::UnknownVersion
                } else {
                    RefusalKind::Malformed
                };
                return Err(self.refuse(&rep.run_id, &rep.worker_id, kind, e));
            }
        };
        if let Some(a) = rep.opponent
            && let Some((kind, err)) = self.bad_opponent(&rep.run_id, a, versions)?
        {
            return Err(self.refuse(&rep.run_id, &rep.worker_id, kind, err));
        }
        // A frozen opponent's version is checked above, not against the announcements.
        let learning: &[Side] = match &rep.opponent {
            None => &Side::BOTH,
            Some(a) => std::slice::from_ref(&a.learning_side),
        };
        if check_versions && let Some(why) = self.unannounced(&rep.run_id, versions, learning)? {
            return Err(self.refuse(
                &rep.run_id,
                &rep.worker_id,
                RefusalKind::UnknownVersion,
                LeagueError::UnknownVersion(why),
            ));
        }
        Ok(Checked { rep, versions })
    }

    /// Why a result's frozen opponent is not one it can have played, if it is not: a snapshot
    /// must be named by the frozen side's entry of `versions` and have been published for
    /// that side (stored then; it may have been pruned since the worker was assigned it); a
    /// scripted or random player's entry is 0.
    fn bad_opponent(
        &self,
        run_id: &str,
        a: Assignment,
        versions: [i64; 2],
    ) -> Result<Option<(RefusalKind, LeagueError)>, LeagueError> {
        let frozen = a.learning_side.opponent();
        let got = versions[frozen.index()];
        let malformed =
            |why: String| Some((RefusalKind::Malformed, LeagueError::InvalidArgument(why)));
        Ok(match a.opponent {
            Opponent::Latest => None,
            Opponent::Snapshot(v) => {
                if u64::try_from(got).ok() != Some(v) {
                    return Ok(malformed(format!(
                        "opponent is snapshot {v} playing {frozen}, but versions[{}] = {got} (the \
                         frozen side's entry names the snapshot it played)",
                        frozen.index()
                    )));
                }
                let side: Option<i64> = self
                    .conn
                    .prepare_cached(&format!(
                        "SELECT side FROM {} WHERE run_id = ?1 AND version = ?2",
                        self.published_table
                    ))?
                    .query_row(params![run_id, got], |r| r.get(0))
                    .optional()?;
                match side {
                    Some(s) if s == side_sql(frozen) => None,
                    Some(s) => Some((
                        RefusalKind::UnknownVersion,
                        LeagueError::UnknownVersion(format!(
                            "opponent snapshot {v} was published for {}, not for the frozen \
                             {frozen}",
                            side_of(s)
                        )),
                    )),
                    None => Some((
                        RefusalKind::UnknownVersion,
                        LeagueError::UnknownVersion(format!(
                            "opponent snapshot {v} was never stored for run `{run_id}` (a frozen \
                             opponent is a snapshot the league assigned)"
                        )),
                    )),
                }
            }
            Opponent::Scripted | Opponent::Random if got != 0 => malformed(format!(
                "opponent is the {} player on {frozen}, but versions[{}] = {got} (a scripted or \
                 random player's version is 0)",
                a.opponent,
                frozen.index()
            )),
            Opponent::Scripted | Opponent::Random => None,
        })
    }
}

/// Applies one checked report inside the batch's transaction, against the working state in
/// `pending` (the committed state in `runs` and `compaction` until the batch first touches a
/// run). An SQL error aborts the whole batch.
fn apply(
    tx: &Transaction<'_>,
    Checked { rep, versions }: Checked,
    runs: &HashMap<String, RunState>,
    compaction: &HashMap<String, (u64, i64)>,
    (elo_k, draw_margin, retention): (f64, f64, &Retention),
    pending: &mut Pending,
) -> Result<ReportAck, LeagueError> {
    let state = match pending.states.entry(rep.run_id.clone()) {
        std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
        std::collections::hash_map::Entry::Vacant(e) => {
            let committed = runs
                .get(&rep.run_id)
                .ok_or_else(|| LeagueError::UnknownRun(rep.run_id.clone()))?;
            e.insert(committed.clone())
        }
    };
    let report_id = rep.report_id as i64; // only compared, so the bit pattern is enough
    let earlier: Option<Option<i64>> = tx
        .prepare_cached("SELECT replacement FROM results WHERE run_id = ?1 AND worker_id = ?2 AND report_id = ?3")?
.query_row(params![rep.run_id, rep.worker_id, report_id],
            |r| r.get(0),
        )
        .optional()?;
    if let Some(seq) = earlier {
        crate::metrics::duplicate(&rep.run_id);
        let replacement = match seq {
            Some(s) => super::query::event(tx, &rep.run_id, s)?,
            None => None,
        };
        return Ok(ReportAck {
            duplicate: true,
            episodes: state.episodes,
            replacement,
        });
    }
    let episode = state.episodes + 1;
    let diff = rep.returns[0] - rep.returns[1];
    let (outcome, score0) = if diff > draw_margin {
        (0, 1.0)
    } else if diff < -draw_margin {
        (1, 0.0)
    } else {
        (OUTCOME_DRAW, 0.5)
    };
    // Self-play and snapshot games are rated; a scripted or random player's are not.
    let frozen = rep.opponent.map(|a| a.learning_side.opponent());
    let rated = !matches!(
        rep.opponent,
        Some(Assignment {
            opponent: Opponent::Scripted | Opponent::Random,
            ..
        })
    );
    let mut new_ratings = 0;
    let (mut e0, mut e1) = (0.0, 0.0);
    if rated {
        let row = |side: Side| {
            if frozen == Some(side) {
                rating_outside_self_play(tx, &rep.run_id, side, versions[side.index()])
            } else {
                rating_or_seed(tx, &rep.run_id, side, versions[side.index()])
            }
        };
        let mut r0 = row(Side::Zero)?;
        let mut r1 = row(Side::One)?;
        // Stored rows have played; a row without games is new.
        new_ratings = u64::from(r0.games == 0) + u64::from(r1.games == 0);
        (e0, e1) = rating::update(r0.elo, r1.elo, score0, elo_k);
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
            save_rating(tx, &rep.run_id, r)?;
        }
    }
    let mut event = None;
    let now = now_ms();
    state.outcomes[outcome as usize] += 1;
    if let Some(a) = rep.opponent {
        // The pool's table, never the rule's window: the learning side's score.
        let learning = a.learning_side;
        let score = if outcome == OUTCOME_DRAW {
            0.5
        } else if outcome == side_sql(learning) {
            1.0
        } else {
            0.0
        };
        let decay = state.pool.decay;
        let rec = state.rates[learning.index()].record(a.opponent, score, decay);
        save_rate(tx, &rep.run_id, learning, a.opponent, &rec)?;
    } else if let Some(d) = state.observe(&rep.result, &rep.worker_id, now) {
        let sequence = state.last_sequence + 1;
        let (winner_hash, winner_hash_version): (String, i64) = tx
            .prepare_cached(
                "SELECT hash, version FROM snapshots WHERE run_id = ?1 AND side = ?2
                 ORDER BY version DESC LIMIT 1",
            )?
            .query_row(params![rep.run_id, side_sql(d.winner)], |r| {
                Ok((r.get(0)?, r.get(1)?))
            })
            .optional()?
            .unwrap_or_default();
        let winner_elo = if d.winner == Side::Zero { e0 } else { e1 };
        let ev = ReplacementEvent {
            run_id: rep.run_id.clone(),
            sequence,
            winner: d.winner,
            loser: d.loser,
            margin: f64::from(d.margin),
            episodes: d.episodes as u32,
            winner_version: rep.result.versions[d.winner.index()].0,
            at_episode: episode,
            winner_hash,
            unix_ms: now_ms(),
            winner_hash_version: winner_hash_version as u64,
        };
        tx.prepare_cached(
            "INSERT INTO replacements (run_id, sequence, winner, loser, margin, episodes,
               winner_version, at_episode, winner_hash, winner_elo, unix_ms)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
        )?
        .execute(params![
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
        ])?;
        let seed_col = if d.loser == Side::Zero {
            "seed_elo0"
        } else {
            "seed_elo1"
        };
        tx.prepare_cached(&format!(
            "UPDATE runs SET {seed_col} = ?2 WHERE run_id = ?1"
        ))?
        .execute(params![rep.run_id, winner_elo])?;
        state.last_sequence = sequence;
        event = Some(ev);
    }
    let (opponent_kind, opponent_version) =
        opponent_sql(rep.opponent.map_or(Opponent::Latest, |a| a.opponent));
    let learning_side = rep.opponent.map_or(0, |a| side_sql(a.learning_side));
    tx.prepare_cached(
        "INSERT INTO results (run_id, episode, worker_id, report_id, return0, return1,
           version0, version1, length, outcome, events, replacement, unix_ms, opponent_kind,
           opponent_version, learning_side)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)",
    )?
    .execute(params![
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
        rep.events,
        event.as_ref().map(|e| e.sequence as i64),
        now,
        opponent_kind,
        opponent_version,
        learning_side
    ])?;
    let folded = pending
        .compaction
        .get(&rep.run_id)
        .or_else(|| compaction.get(&rep.run_id))
        .copied()
        .unwrap_or_default();
    let window = u64::from(state.registered_rule.window);
    let compacted = compact(tx, retention, window, &rep.run_id, episode, now, folded)?;
    pending.compaction.insert(rep.run_id.clone(), compacted);
    *pending.new_ratings.entry(rep.run_id.clone()).or_default() += new_ratings;
    state.episodes = episode;
    if let Some(ev) = &event {
        pending.events.push(ev.clone());
    }
    Ok(ReportAck {
        duplicate: false,
        episodes: episode,
        replacement: event,
    })
}

/// Folds the run's oldest result rows into `result_totals` once more than
/// `max(result_rows, window)` plus a batch are stored and the folded ones are old enough. A
/// game against a scripted or random player is folded with that player's side as version -2
/// or -3 (`-OpponentKind`), which no stored snapshot is: it stays counted, and unrated.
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
    let young: Option<i64> = tx
        .prepare_cached(
            "SELECT MIN(episode) FROM results WHERE run_id = ?1 AND episode > ?2 AND episode <= ?3
           AND unix_ms > ?4",
        )?
        .query_row(
            params![run_id, folded as i64, (episode - keep) as i64, cutoff],
            |r| r.get(0),
        )?;
    let upto = young.map_or(episode - keep, |y| (y as u64).saturating_sub(1));
    if upto < folded + batch {
        // Too few rows old enough: try again in a while rather than on every report.
        return Ok((folded, now + 10_000));
    }
    let range = params![run_id, folded as i64, upto as i64];
    tx.prepare_cached(
        "INSERT INTO result_totals (run_id, version0, version1, episodes, wins0, wins1, draws,
           sum_return0, sum_return1, sum_length, first_episode, last_episode)
         SELECT run_id, v0, v1, COUNT(*), SUM(outcome = 0), SUM(outcome = 1),
           SUM(outcome = 2), SUM(return0), SUM(return1), SUM(length), MIN(episode), MAX(episode)
         FROM (SELECT run_id, outcome, return0, return1, length, episode,
                 CASE WHEN opponent_kind >= 2 AND learning_side = 1 THEN -opponent_kind
                      ELSE version0 END AS v0,
                 CASE WHEN opponent_kind >= 2 AND learning_side = 0 THEN -opponent_kind
                      ELSE version1 END AS v1
               FROM results WHERE run_id = ?1 AND episode > ?2 AND episode <= ?3)
         WHERE true
         GROUP BY v0, v1
         ON CONFLICT (run_id, version0, version1) DO UPDATE SET
           episodes = episodes + excluded.episodes, wins0 = wins0 + excluded.wins0,
           wins1 = wins1 + excluded.wins1, draws = draws + excluded.draws,
           sum_return0 = sum_return0 + excluded.sum_return0,
           sum_return1 = sum_return1 + excluded.sum_return1,
           sum_length = sum_length + excluded.sum_length,
           first_episode = MIN(first_episode, excluded.first_episode),
           last_episode = MAX(last_episode, excluded.last_episode)",
    )?
    .execute(range)?;
    let n = tx
        .prepare_cached("DELETE FROM results WHERE run_id = ?1 AND episode > ?2 AND episode <= ?3")?
        .execute(range)?;
    crate::metrics::results_compacted(run_id, n);
    tracing::debug!(%run_id, rows = n, through = upto, "result rows folded into totals");
    Ok((upto, 0))
}
