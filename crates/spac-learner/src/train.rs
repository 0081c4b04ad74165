//! The training thread: the only owner of the [`Trainer`]. It takes work from a bounded queue
//! (batches, league replacements), trains, publishes policy versions and
//! writes checkpoints. Candle runs here, never on the async runtime's threads.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use spac_core::Transitions;
use spac_core::{PolicyVersion, Side};
use spac_model::{ModelError, Trainer};
use spac_proto::{snapshot_to_wire, v1};
use tokio::sync::mpsc;

use crate::checkpoint::{self, LearnerState};
use crate::sessions::{Seen, Sessions};
use crate::shared::{Board, Shared};
use crate::work::{Ingested, Work};

mod eval;
mod gather;

use crate::{LearnerConfig, LearnerError};
use eval::eval_every;
use gather::{GATHER_TICK, MAX_GATHER_WAIT, Pending};

/// Publication events remembered for the on-policy lag check.
const LAG_HISTORY: usize = 64;

/// The thread's state.
pub(crate) struct TrainLoop {
    pub(crate) trainer: Box<dyn Trainer>,
    pub(crate) shared: Arc<Shared>,
    pub(crate) cfg: LearnerConfig,
    pub(crate) state: LearnerState,
    /// env steps of the trainer at resume (its own counter restarts at 0).
    pub(crate) steps_offset: u64,
    pub(crate) to_league: Option<crate::league::ToLeague>,
    /// Last ingested sequence per worker session.
    pub(crate) sessions: Sessions,
    pub(crate) published: VecDeque<[u64; 2]>,
    pub(crate) last_publish: u64,
    /// Publications so far (the league gets every `league_publish_every`-th).
    publications: u64,
    pub(crate) last_checkpoint: u64,
    /// On-policy segments waiting to be trained on together, with their replies.
    pending: Vec<Pending>,
    /// When the first of them arrived.
    pending_since: std::time::Instant,
    /// `spac_learner_policy_version_lag` of side 0 and side 1.
    lag_metric: [metrics::Histogram; 2],
    /// The evaluation thread (`None` when `eval.enabled` is off or it could not start).
    evaluator: Option<spac_model::Evaluator>,
    /// Env steps at which the next evaluation is due.
    next_eval: u64,
    /// The side that won the latest replacement (side 0 before any): the one the standalone
    /// learner evaluates (after a replacement both sides hold its weights; the learner sees no
    /// standings, so this is not [`spac_core::leader`]).
    last_winner: Side,
}

impl TrainLoop {
    pub(crate) fn new(
        trainer: Box<dyn Trainer>,
        shared: Arc<Shared>,
        cfg: LearnerConfig,
        game: spac_env::GameDef,
        state: LearnerState,
        to_league: Option<crate::league::ToLeague>,
    ) -> TrainLoop {
        let steps_offset = state.env_steps;
        let updates = trainer.updates(Side::Zero);
        let lag_metric = crate::metrics::lag_histograms(&shared.run_id);
        let evaluator = if cfg.eval.enabled {
            let spawned =
                spac_model::Evaluator::spawn(game, spac_env::derive_seed(cfg.seed, 0xe7a1, 0));
            match spawned {
                Ok(e) => Some(e),
                Err(e) => {
                    tracing::warn!(error = %e, "cannot start the evaluation thread; not evaluating");
                    None
                }
            }
        } else {
            None
        };
        let next_eval = (state.env_steps / eval_every(&cfg) + 1) * eval_every(&cfg);
        TrainLoop {
            evaluator,
            next_eval,
            last_winner: Side::Zero,
            trainer,
            shared,
            cfg,
            state,
            steps_offset,
            to_league,
            sessions: Sessions::default(),
            published: VecDeque::new(),
            last_publish: updates,
            publications: 0,
            last_checkpoint: updates,
            pending: Vec::new(),
            pending_since: std::time::Instant::now(),
            lag_metric,
        }
    }

    /// Runs until [`Work::Stop`] or until every sender is gone.
    pub(crate) fn run(mut self, mut rx: mpsc::Receiver<Work>, rt: tokio::runtime::Handle) {
        // Timers need the runtime's context; the thread is not one of its workers.
        let _context = rt.enter();
        loop {
            let work = if self.pending.is_empty() {
                rx.blocking_recv()
            } else {
                // Segments are waiting for other workers' ones: train anyway once the workers
                // that were counted are gone or the wait is over.
                match rt.block_on(tokio::time::timeout(GATHER_TICK, rx.recv())) {
                    Ok(w) => w,
                    Err(_) => {
                        let workers =
                            self.shared.counters.connected_workers.load(Relaxed).max(1) as usize;
                        if self.pending.len() >= workers
                            || self.pending_since.elapsed() >= MAX_GATHER_WAIT
                        {
                            self.train_pending();
                        }
                        continue;
                    }
                }
            };
            let Some(work) = work else { break };
            match work {
                Work::Batch { batch, reply } => {
                    self.shared.counters.queue_depth.fetch_sub(1, Relaxed);
                    if self.trainer.segment_steps().is_some() {
                        self.gather(batch, reply);
                        continue;
                    }
                    let r = self.ingest(&batch);
                    if let Err(e) = &r {
                        tracing::debug!(error = %e, worker = %batch.worker_id, "batch rejected");
                    }
                    let _ = reply.send(r);
                }
                Work::Replace(ev) => {
                    if let Err(e) = self.replace(&ev) {
                        tracing::error!(error = %e, "cannot apply replacement {}", ev.sequence);
                    }
                }
                Work::Stop => break,
            }
        }
        self.train_pending();
        if self.cfg.checkpoint_dir.is_some() {
            match self.checkpoint() {
                Ok(name) => tracing::info!(%name, "final checkpoint written"),
                Err(e) => tracing::error!(error = %e, "final checkpoint failed"),
            }
        }
    }

    fn env_steps(&self) -> u64 {
        self.steps_offset + self.trainer.env_steps()
    }

    /// Versions are run-global and increase by one per snapshot; both sides are published
    /// together.
    /// With `to_league`, or on every `league_publish_every`-th publication, the snapshots are
    /// also stored in the league.
    /// Returns the versions published.
    pub(crate) fn publish(&mut self, to_league: bool) -> Result<[u64; 2], LearnerError> {
        self.publications += 1;
        let to_league = to_league
            || self
                .publications
                .is_multiple_of(self.cfg.league_publish_every.max(1));
        let env_steps = self.env_steps();
        let mut snaps = Vec::with_capacity(2);
        let mut versions = [0u64; 2];
        for (i, side) in Side::BOTH.into_iter().enumerate() {
            let v = self.state.next_version;
            self.state.next_version += 1;
            let snap = self.trainer.snapshot(side, PolicyVersion(v))?;
            let wire = snapshot_to_wire(
                &self.cfg.run_id,
                side,
                &snap,
                self.trainer.updates(side),
                env_steps,
            )?;
            versions[i] = v;
            snaps.push(wire);
        }
        if let Some(tx) = self.to_league.as_ref().filter(|_| to_league) {
            for s in &snaps {
                if tx.snapshots.try_send(s.clone()).is_err() {
                    tracing::warn!(
                        version = s.version,
                        "league publication queue full; skipped"
                    );
                }
            }
        }
        self.published.push_back(versions);
        while self.published.len() > LAG_HISTORY {
            self.published.pop_front();
        }
        let [s0, s1]: [v1::PolicySnapshot; 2] = snaps
            .try_into()
            .map_err(|_| LearnerError::Config("two sides".into()))?;
        let mut averaged = Vec::with_capacity(2);
        for (side, v) in Side::BOTH.into_iter().zip(versions) {
            if let Some(snap) = self.trainer.averaged_snapshot(side, PolicyVersion(v))? {
                averaged.push(snapshot_to_wire(
                    &self.cfg.run_id,
                    side,
                    &snap,
                    self.trainer.updates(side),
                    env_steps,
                )?);
            }
        }
        let board = Board {
            versions,
            snapshots: [s0, s1],
            averaged: averaged.try_into().ok(),
        };
        match &self.to_league {
            // Workers get it once the league knows its versions (the first one: at once, it is
            // stored in the league before the learner serves).
            Some(l) if self.publications > 1 => l.announce.push_board(board),
            Some(l) => {
                l.announce.push(versions);
                self.shared.set_board(board);
            }
            None => self.shared.set_board(board),
        }
        self.last_publish = self.trainer.updates(Side::Zero);
        Ok(versions)
    }

    /// Publications between the one that produced `version` for `side` and now.
    fn lag(&self, side: usize, version: u64) -> Option<u64> {
        let n = self.published.len();
        self.published
            .iter()
            .rposition(|v| v[side] == version)
            .map(|i| (n - 1 - i) as u64)
    }

    fn check_versions(&self, b: &Transitions) -> Result<(), LearnerError> {
        let current = self.shared.board().versions;
        for (side, (&v, &now)) in b.policy_versions.iter().zip(&current).enumerate() {
            if v > now {
                return Err(LearnerError::Stale(format!(
                    "side {side} acted with version {v}, newer than this learner's {now}"
                )));
            }
            if self.trainer.segment_steps().is_some() {
                match self.lag(side, v) {
                    Some(lag) if lag <= self.cfg.max_version_lag => {}
                    Some(lag) => {
                        return Err(LearnerError::Stale(format!(
                            "side {side} acted with version {v}, {lag} publications old \
                             (on-policy limit {})",
                            self.cfg.max_version_lag
                        )));
                    }
                    None => {
                        return Err(LearnerError::Stale(format!(
                            "side {side} acted with version {v}, which this learner did not publish recently"
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// Whether `b` is new, a retry (counted) or too far ahead of its session (counted as
    /// invalid).
    fn seen(&self, b: &Transitions) -> Result<Ingested, LearnerError> {
        match self.sessions.check(&b.session, b.sequence) {
            Seen::New => Ok(Ingested::New),
            Seen::Duplicate => {
                self.shared.counters.duplicate.fetch_add(1, Relaxed);
                Ok(Ingested::Duplicate)
            }
            Seen::TooFarAhead { last } => {
                self.shared.counters.rejected_invalid.fetch_add(1, Relaxed);
                Err(LearnerError::Invalid(format!(
                    "sequence {} jumps {} ahead of this session's last batch {last} (at most {})",
                    b.sequence,
                    b.sequence - last,
                    crate::sessions::MAX_AHEAD
                )))
            }
        }
    }

    fn ingest(&mut self, b: &Transitions) -> Result<Ingested, LearnerError> {
        if self.seen(b)? == Ingested::Duplicate {
            return Ok(Ingested::Duplicate);
        }
        if let Err(e) = self.check_versions(b) {
            self.shared.counters.rejected_stale.fetch_add(1, Relaxed);
            return Err(e);
        }
        for (side, &v) in b.policy_versions.iter().enumerate() {
            if let Some(lag) = self.lag(side, v) {
                self.lag_metric[side].record(lag as f64);
            }
        }
        let stats = match self.trainer.ingest(b) {
            Ok(s) => s,
            Err(e @ (ModelError::Batch(_) | ModelError::Shape { .. })) => {
                // The batch does not fit the learner: the sender's fault.
                self.shared.counters.rejected_invalid.fetch_add(1, Relaxed);
                return Err(LearnerError::Invalid(e.to_string()));
            }
            Err(e) => {
                // The learner failed on a valid batch: an internal error, not the worker's.
                self.shared.counters.train_failed.fetch_add(1, Relaxed);
                tracing::error!(error = %e, sequence = b.sequence, "training on a batch failed");
                return Err(LearnerError::Training(e.to_string()));
            }
        };
        self.sessions.record(&b.session, b.sequence);
        let c = &self.shared.counters;
        c.accepted.fetch_add(1, Relaxed);
        c.env_steps.store(self.env_steps(), Relaxed);
        if b.has_frozen() {
            let frozen = b
                .frozen
                .iter()
                .filter(|&&f| f != spac_core::FROZEN_NONE)
                .count();
            c.frozen_rows.fetch_add(frozen as u64, Relaxed);
        }
        if let Some(s) = stats {
            c.updates.fetch_add(s.updates, Relaxed);
            c.updates_skipped_no_learning_rows
                .fetch_add(s.skipped_no_learning_rows, Relaxed);
            if s.skipped_nonfinite > 0 {
                c.updates_skipped_nonfinite
                    .fetch_add(s.skipped_nonfinite, Relaxed);
                tracing::warn!(
                    skipped = s.skipped_nonfinite,
                    sequence = b.sequence,
                    "updates skipped: a loss or gradient was not finite (weights untouched)"
                );
            }
            if s.updates > 0 && s.critic_loss.is_finite() && s.actor_loss.is_finite() {
                self.shared.set_losses(s.critic_loss, s.actor_loss);
            }
            let u = self.trainer.updates(Side::Zero);
            let on_policy = self.trainer.segment_steps().is_some();
            if on_policy || u >= self.last_publish + self.cfg.publish_every.max(1) {
                self.publish(false)?;
            }
            if self.cfg.checkpoint_every > 0
                && u >= self.last_checkpoint + self.cfg.checkpoint_every
            {
                match self.checkpoint() {
                    Ok(name) => tracing::info!(%name, "checkpoint written"),
                    Err(e) => {
                        // Tried again after another `checkpoint_every` updates, not on every
                        // update (a full disk or non-finite weights do not heal at once).
                        self.last_checkpoint = u;
                        self.shared
                            .counters
                            .checkpoint_failures
                            .fetch_add(1, Relaxed);
                        self.shared.set_checkpoint_error(&e.to_string());
                        tracing::error!(error = %e, "checkpoint failed; next attempt in checkpoint_every updates");
                    }
                }
            }
        }
        self.evaluate();
        Ok(Ingested::New)
    }

    fn replace(&mut self, ev: &v1::ReplacementEvent) -> Result<(), LearnerError> {
        if ev.sequence <= self.state.applied_replacement {
            return Ok(());
        }
        let winner = spac_proto::side_from_wire(ev.winner)?;
        let loser = spac_proto::side_from_wire(ev.loser)?;
        if winner == loser {
            return Err(LearnerError::Invalid("a side cannot replace itself".into()));
        }
        self.trainer.replace(winner, loser)?;
        self.last_winner = winner;
        self.state.applied_replacement = ev.sequence;
        tracing::info!(
            sequence = ev.sequence,
            winner = winner.index(),
            loser = loser.index(),
            margin = ev.margin,
            "replacement applied"
        );
        let versions = self.publish(true)?;
        // Counted once both sides' new versions are visible, so a client that sees the count
        // also sees the winner's weights on both sides. The board waits for the league to know
        // the versions (at most the announce loop's 200 ms): so does the count, on this rare
        // path only.
        let t0 = std::time::Instant::now();
        while self.shared.board().versions != versions
            && t0.elapsed() < std::time::Duration::from_millis(500)
        {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        self.shared.counters.replacements.fetch_add(1, Relaxed);
        Ok(())
    }

    fn checkpoint(&mut self) -> Result<String, LearnerError> {
        let Some(root) = self.cfg.checkpoint_dir.clone() else {
            return Err(LearnerError::Config("no checkpoint_dir configured".into()));
        };
        self.state.env_steps = self.env_steps();
        self.state.updates = [
            self.trainer.updates(Side::Zero),
            self.trainer.updates(Side::One),
        ];
        let name = checkpoint::save(
            &root,
            self.trainer.as_ref(),
            &self.state,
            self.cfg.keep_checkpoints,
        )?;
        self.last_checkpoint = self.trainer.updates(Side::Zero);
        self.shared.set_last_checkpoint(&name);
        Ok(name)
    }
}
