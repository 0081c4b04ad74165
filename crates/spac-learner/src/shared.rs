//! State shared by the gRPC handlers and the training thread: counters, the current policies
//! (a `watch` channel, so every `WatchPolicies` stream sees each publication), losses.

use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};

use spac_env::GameSpec;
use spac_model::Algo;
use spac_proto::v1;
use tokio::sync::watch;

/// Monotonic counters of the learner (exported in `Status`).
#[derive(Debug, Default)]
pub struct Counters {
    /// Environment steps ingested over the run.
    pub env_steps: AtomicU64,
    /// Gradient steps over both sides.
    pub updates: AtomicU64,
    /// Updates skipped because a loss or gradient was not finite (weights untouched).
    pub updates_skipped_nonfinite: AtomicU64,
    /// Side updates skipped because the side had no row to learn from (every sampled or
    /// rolled-out row was played against a frozen copy of it: opponent pools).
    pub updates_skipped_no_learning_rows: AtomicU64,
    /// Transitions ingested that were played against a frozen opponent (opponent pools).
    pub frozen_rows: AtomicU64,
    /// Batches ingested.
    pub accepted: AtomicU64,
    /// Batches seen before (retries), acknowledged without ingesting.
    pub duplicate: AtomicU64,
    /// Batches rejected as malformed.
    pub rejected_invalid: AtomicU64,
    /// Batches rejected for stale or unknown policy versions.
    pub rejected_stale: AtomicU64,
    /// Batches dropped because the queue was full.
    pub rejected_dropped: AtomicU64,
    /// Valid batches the training step failed on (an internal error, reported as INTERNAL).
    pub train_failed: AtomicU64,
    /// Replacements applied.
    pub replacements: AtomicU64,
    /// Work items waiting for the training thread.
    pub queue_depth: AtomicU64,
    /// Transition streams that have sent a batch and are still open.
    pub connected_workers: AtomicU64,
    /// Transition streams open, with or without a batch yet.
    pub open_streams: AtomicU64,
    /// Checkpoints that failed.
    pub checkpoint_failures: AtomicU64,
    /// Calls refused for want of a valid token (shared with the server's auth layer).
    pub auth_refused: Arc<spac_rpc::Refusals>,
}

/// The current policy of each side.
#[derive(Debug, Clone, Default)]
pub struct Board {
    /// Version of side 0 and side 1.
    pub versions: [u64; 2],
    /// Their snapshots as wire messages.
    pub snapshots: [v1::PolicySnapshot; 2],
    /// The moving averages of both actors at this publication, labelled with the same
    /// versions, when the learner keeps them (`average_actor_env_steps`): served by
    /// `GetPolicy { averaged }` for evaluation, never sent to workers or the league.
    pub averaged: Option<[v1::PolicySnapshot; 2]>,
}

/// Everything the handlers and the training thread share.
#[derive(Debug)]
pub struct Shared {
    /// Run trained.
    pub run_id: String,
    /// The game.
    pub spec: GameSpec,
    /// The algorithm.
    pub algo: Algo,
    /// Steps per batch required (`Some` for the PPO family).
    pub segment_steps: Option<usize>,
    /// Counters.
    pub counters: Counters,
    board: watch::Sender<Arc<Board>>,
    losses: Mutex<(f32, f32)>,
    last_checkpoint: Mutex<String>,
    /// The last checkpoint failure since the last success ("" if none).
    checkpoint_error: Mutex<String>,
    evaluation: Mutex<Option<spac_model::Evaluation>>,
}

impl Shared {
    /// Shared state with an empty board.
    pub fn new(run_id: String, spec: GameSpec, algo: Algo, segment_steps: Option<usize>) -> Shared {
        Shared {
            run_id,
            spec,
            algo,
            segment_steps,
            counters: Counters::default(),
            board: watch::Sender::new(Arc::new(Board::default())),
            losses: Mutex::new((0.0, 0.0)),
            last_checkpoint: Mutex::new(String::new()),
            checkpoint_error: Mutex::new(String::new()),
            evaluation: Mutex::new(None),
        }
    }

    /// The current policies.
    pub fn board(&self) -> Arc<Board> {
        self.board.borrow().clone()
    }

    /// Follows publications.
    pub fn subscribe(&self) -> watch::Receiver<Arc<Board>> {
        self.board.subscribe()
    }

    pub(crate) fn set_board(&self, b: Board) {
        self.board.send_replace(Arc::new(b));
    }

    /// Mean critic and actor loss of the last update.
    pub fn losses(&self) -> (f32, f32) {
        self.losses.lock().map(|l| *l).unwrap_or_default()
    }

    pub(crate) fn set_losses(&self, critic: f32, actor: f32) {
        if let Ok(mut l) = self.losses.lock() {
            *l = (critic, actor);
        }
    }

    /// Name of the last checkpoint written.
    pub fn last_checkpoint(&self) -> String {
        self.last_checkpoint
            .lock()
            .map(|l| l.clone())
            .unwrap_or_default()
    }

    /// The learner's latest evaluation of its leading side, if any finished.
    pub fn last_evaluation(&self) -> Option<spac_model::Evaluation> {
        self.evaluation.lock().ok().and_then(|e| e.clone())
    }

    pub(crate) fn set_evaluation(&self, e: spac_model::Evaluation) {
        if let Ok(mut l) = self.evaluation.lock() {
            *l = Some(e);
        }
    }

    pub(crate) fn set_last_checkpoint(&self, name: &str) {
        if let Ok(mut l) = self.last_checkpoint.lock() {
            *l = name.to_string();
        }
        self.set_checkpoint_error("");
    }

    /// Records why the last checkpoint failed ("" after a success).
    pub(crate) fn set_checkpoint_error(&self, e: &str) {
        if let Ok(mut l) = self.checkpoint_error.lock() {
            *l = e.to_string();
        }
    }

    /// The last checkpoint failure since the last success ("" if none).
    pub fn checkpoint_error(&self) -> String {
        self.checkpoint_error
            .lock()
            .map(|l| l.clone())
            .unwrap_or_default()
    }
}
