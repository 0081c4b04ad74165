//! [`WorkerStats`]: live counters a caller can read while the worker runs, and
//! [`WorkerReport`], their totals when it returns.

use std::sync::atomic::{AtomicU64, Ordering};

/// Counters of a running worker (share it with `Arc`, read with [`WorkerStats::report`]).
#[derive(Debug, Default)]
pub struct WorkerStats {
    /// Environment steps (summed over instances) in batches handed to the transport.
    pub env_steps: AtomicU64,
    /// Episodes finished.
    pub episodes: AtomicU64,
    /// Batches sent (each counted once, however often it was resent).
    pub batches_sent: AtomicU64,
    /// Batches the learner accepted (duplicates included).
    pub batches_acked: AtomicU64,
    /// Batches the learner rejected.
    pub batches_rejected: AtomicU64,
    /// Accepted batches the learner had ingested before (resends after a reconnect).
    pub duplicates: AtomicU64,
    /// New policy versions applied (each side counted separately).
    pub policy_updates: AtomicU64,
    /// Policy snapshots refused (failed verification or did not fit the game).
    pub policies_rejected: AtomicU64,
    /// Transition streams re-opened after a failure.
    pub reconnects: AtomicU64,
    /// Results the league recorded (duplicates included).
    pub results_reported: AtomicU64,
    /// Results dropped: the queue was full, or the league refused them.
    pub results_dropped: AtomicU64,
    /// Episodes played against a frozen opponent the league assigned (opponent pools).
    pub frozen_episodes: AtomicU64,
    /// Episodes started with no assignment at hand (the league was slow or unreachable):
    /// played as self-play.
    pub unassigned_episodes: AtomicU64,
    /// Assignments the worker could not play (a snapshot it could not fetch or verify).
    pub assignments_skipped: AtomicU64,
    /// Rating games played for the league's gate and recorded by it.
    pub rating_games: AtomicU64,
    /// Rating games the league refused or did not take (handed out again later).
    pub rating_games_refused: AtomicU64,
    /// Policy version each side is acting with.
    pub versions: [AtomicU64; 2],
    /// 1 while a transition stream to the learner is open, else 0.
    pub connected: AtomicU64,
}

impl WorkerStats {
    /// Whether a transition stream to the learner is open now.
    pub fn is_connected(&self) -> bool {
        self.connected.load(Ordering::Relaxed) == 1
    }

    /// Adds `n` to `counter`.
    pub(crate) fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    /// The counters' current values.
    pub fn report(&self) -> WorkerReport {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        WorkerReport {
            worker_id: String::new(),
            batch_steps: 0,
            env_steps: get(&self.env_steps),
            episodes: get(&self.episodes),
            batches_sent: get(&self.batches_sent),
            batches_acked: get(&self.batches_acked),
            batches_rejected: get(&self.batches_rejected),
            duplicates: get(&self.duplicates),
            policy_updates: get(&self.policy_updates),
            policies_rejected: get(&self.policies_rejected),
            reconnects: get(&self.reconnects),
            results_reported: get(&self.results_reported),
            results_dropped: get(&self.results_dropped),
            frozen_episodes: get(&self.frozen_episodes),
            unassigned_episodes: get(&self.unassigned_episodes),
            assignments_skipped: get(&self.assignments_skipped),
            rating_games: get(&self.rating_games),
            rating_games_refused: get(&self.rating_games_refused),
            versions: [get(&self.versions[0]), get(&self.versions[1])],
        }
    }
}

/// What a worker did, returned when it stops.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WorkerReport {
    /// The worker's id (generated when the config left it empty).
    pub worker_id: String,
    /// Steps per batch it used (the learner's `segment_steps` when set).
    pub batch_steps: usize,
    /// See [`WorkerStats::env_steps`].
    pub env_steps: u64,
    /// See [`WorkerStats::episodes`].
    pub episodes: u64,
    /// See [`WorkerStats::batches_sent`].
    pub batches_sent: u64,
    /// See [`WorkerStats::batches_acked`].
    pub batches_acked: u64,
    /// See [`WorkerStats::batches_rejected`].
    pub batches_rejected: u64,
    /// See [`WorkerStats::duplicates`].
    pub duplicates: u64,
    /// See [`WorkerStats::policy_updates`].
    pub policy_updates: u64,
    /// See [`WorkerStats::policies_rejected`].
    pub policies_rejected: u64,
    /// See [`WorkerStats::reconnects`].
    pub reconnects: u64,
    /// See [`WorkerStats::results_reported`].
    pub results_reported: u64,
    /// See [`WorkerStats::results_dropped`].
    pub results_dropped: u64,
    /// See [`WorkerStats::frozen_episodes`].
    pub frozen_episodes: u64,
    /// See [`WorkerStats::unassigned_episodes`].
    pub unassigned_episodes: u64,
    /// See [`WorkerStats::assignments_skipped`].
    pub assignments_skipped: u64,
    /// See [`WorkerStats::rating_games`].
    pub rating_games: u64,
    /// See [`WorkerStats::rating_games_refused`].
    pub rating_games_refused: u64,
    /// Policy versions of side 0 and 1 at the end.
    pub versions: [u64; 2],
}
