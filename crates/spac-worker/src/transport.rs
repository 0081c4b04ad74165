//! The transport: sends the stepping thread's batches over the learner's `StreamTransitions`
//! stream and matches the in-order acknowledgements.
//!
//! Every batch stays in `pending` until its ack arrives. At most `max_unacked` are in flight:
//! while that many wait, no new batch is taken from the thread, whose `blocking_send` then
//! blocks, so a slow learner slows the games. When the stream fails (a learner restart), it is
//! re-opened with backoff and every pending batch is sent again with its original sequence
//! number; the learner acknowledges a batch it had already ingested as a duplicate instead of
//! ingesting it twice.

use std::collections::VecDeque;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use spac_proto::v1::{BatchAck, TransitionBatch, learner_client::LearnerClient};
use spac_rpc::Backoff;
use spac_rpc::Channel;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_stream::wrappers::ReceiverStream;

use crate::error::retryable;
use crate::{WorkerError, WorkerStats};

/// Batches the stepping thread may have finished while the transport is busy.
pub(crate) const BATCH_QUEUE: usize = 2;

/// How a stream session ended.
enum Ended {
    /// Everything is acknowledged, or the flush deadline passed.
    Done,
    /// The stream broke; try again.
    Retry {
        /// Why.
        status: tonic::Status,
        /// Whether any ack arrived on it.
        progressed: bool,
    },
}

/// The transport's state across reconnects.
pub(crate) struct Transport {
    /// The learner.
    pub(crate) client: LearnerClient<Channel>,
    /// Batches from the stepping thread.
    pub(crate) batches: mpsc::Receiver<TransitionBatch>,
    /// Set to stop the stepping thread (on shutdown).
    pub(crate) stop: Arc<AtomicBool>,
    /// Shared counters.
    pub(crate) stats: Arc<WorkerStats>,
    /// Batches in flight before the thread is held back.
    pub(crate) max_unacked: usize,
    /// How long the learner may stay unreachable.
    pub(crate) give_up: Duration,
    /// How long shutdown waits for acks.
    pub(crate) flush: Duration,
    /// Deadline for opening a stream.
    pub(crate) open_timeout: Duration,
    /// Sent, not yet acknowledged, oldest first.
    pending: VecDeque<TransitionBatch>,
    /// The thread will send no more batches.
    input_done: bool,
    /// Set once shutdown began: when to stop waiting for acks.
    flush_deadline: Option<Instant>,
}

impl Transport {
    /// A transport with nothing in flight.
    pub(crate) fn new(
        client: LearnerClient<Channel>,
        batches: mpsc::Receiver<TransitionBatch>,
        stop: Arc<AtomicBool>,
        stats: Arc<WorkerStats>,
        cfg: &crate::WorkerConfig,
    ) -> Transport {
        Transport {
            client,
            batches,
            stop,
            stats,
            max_unacked: cfg.max_unacked,
            give_up: cfg.give_up(),
            flush: cfg.flush(),
            open_timeout: cfg.net.call_timeout(),
            pending: VecDeque::new(),
            input_done: false,
            flush_deadline: None,
        }
    }

    /// Runs until the thread's batches are all acknowledged, or shutdown's flush deadline has
    /// passed; fails if the learner stays unreachable for `give_up` or refuses the stream.
    pub(crate) async fn run<F: Future<Output = ()>>(
        mut self,
        shutdown: F,
    ) -> Result<(), WorkerError> {
        let mut shutdown = std::pin::pin!(shutdown);
        let mut backoff = Backoff::default();
        let mut down_since: Option<Instant> = None;
        loop {
            let status = match self.session(&mut shutdown).await? {
                Ended::Done => {
                    self.finish();
                    return Ok(());
                }
                Ended::Retry { status, progressed } => {
                    if progressed {
                        down_since = None;
                        backoff.reset();
                    }
                    status
                }
            };
            let since = *down_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= self.give_up {
                return Err(WorkerError::learner("StreamTransitions", status));
            }
            tracing::warn!(
                code = ?status.code(),
                message = status.message(),
                unacked = self.pending.len(),
                "transition stream failed; reconnecting"
            );
            let deadline = self.flush_deadline;
            tokio::select! {
                () = backoff.wait() => {}
                () = shutdown.as_mut(), if deadline.is_none() => self.begin_flush(None),
                () = sleep_until(deadline), if deadline.is_some() => {
                    self.finish();
                    return Ok(());
                }
            }
            if self.flush_deadline.is_some_and(|d| Instant::now() >= d) {
                self.finish();
                return Ok(());
            }
            WorkerStats::add(&self.stats.reconnects, 1);
        }
    }

    /// One stream: resend what is pending, then send new batches and match acks.
    async fn session<F: Future<Output = ()>>(
        &mut self,
        shutdown: &mut Pin<&mut F>,
    ) -> Result<Ended, WorkerError> {
        if self.input_done && self.pending.is_empty() {
            return Ok(Ended::Done);
        }
        // Room for every pending batch plus those drained at shutdown: sends never wait.
        let (tx, rx) = mpsc::channel(self.max_unacked + BATCH_QUEUE + 1);
        for b in &self.pending {
            let _ = tx.try_send(b.clone());
        }
        let open = self.client.stream_transitions(ReceiverStream::new(rx));
        let mut acks = match tokio::time::timeout(self.open_timeout, open).await {
            Err(_) => {
                return Ok(Ended::Retry {
                    status: tonic::Status::deadline_exceeded("opening the stream timed out"),
                    progressed: false,
                });
            }
            Ok(Err(s)) if retryable(&s) => {
                return Ok(Ended::Retry {
                    status: s,
                    progressed: false,
                });
            }
            Ok(Err(s)) => return Err(WorkerError::learner("StreamTransitions", s)),
            Ok(Ok(r)) => r.into_inner(),
        };
        let _open = StreamOpen::new(&self.stats);
        let mut progressed = false;
        loop {
            if self.input_done && self.pending.is_empty() {
                return Ok(Ended::Done);
            }
            let room = !self.input_done && self.pending.len() < self.max_unacked;
            let deadline = self.flush_deadline;
            tokio::select! {
                ack = acks.message() => match ack {
                    Ok(Some(a)) => {
                        progressed = true;
                        self.on_ack(&a);
                    }
                    Ok(None) => {
                        return Ok(Ended::Retry {
                            status: tonic::Status::unavailable("the learner closed the stream"),
                            progressed,
                        });
                    }
                    Err(s) if retryable(&s) => return Ok(Ended::Retry { status: s, progressed }),
                    Err(s) => return Err(WorkerError::learner("StreamTransitions", s)),
                },
                b = self.batches.recv(), if room => match b {
                    Some(b) => {
                        WorkerStats::add(&self.stats.batches_sent, 1);
                        self.pending.push_back(b.clone());
                        // A closed stream shows up as an error on the ack side.
                        let _ = tx.try_send(b);
                    }
                    None => self.input_done = true,
                },
                () = shutdown.as_mut(), if deadline.is_none() => self.begin_flush(Some(&tx)),
                () = sleep_until(deadline), if deadline.is_some() => return Ok(Ended::Done),
            }
        }
    }

    /// Stops the thread and takes the batches it had already finished; acks are awaited until
    /// the flush deadline.
    fn begin_flush(&mut self, tx: Option<&mpsc::Sender<TransitionBatch>>) {
        self.stop.store(true, Ordering::Relaxed);
        self.flush_deadline = Some(Instant::now() + self.flush);
        self.batches.close();
        while let Ok(b) = self.batches.try_recv() {
            WorkerStats::add(&self.stats.batches_sent, 1);
            if let Some(tx) = tx {
                let _ = tx.try_send(b.clone());
            }
            self.pending.push_back(b);
        }
        self.input_done = true;
    }

    /// Counts an ack and forgets its batch.
    fn on_ack(&mut self, a: &BatchAck) {
        match self.pending.iter().position(|b| b.sequence == a.sequence) {
            Some(i) => {
                if i != 0 {
                    tracing::warn!(sequence = a.sequence, "ack out of order");
                }
                self.pending.remove(i);
            }
            None => {
                tracing::warn!(
                    sequence = a.sequence,
                    "ack for a batch not in flight; ignored"
                );
                return;
            }
        }
        let s = &self.stats;
        if a.accepted {
            if s.batches_acked.load(Ordering::Relaxed) == 0 {
                tracing::info!(
                    sequence = a.sequence,
                    duplicate = a.duplicate,
                    versions = ?a.policy_versions,
                    "first batch accepted by the learner"
                );
            }
            WorkerStats::add(&s.batches_acked, 1);
            if a.duplicate {
                WorkerStats::add(&s.duplicates, 1);
            }
        } else {
            WorkerStats::add(&s.batches_rejected, 1);
            tracing::warn!(
                sequence = a.sequence,
                code = a.code,
                message = %a.message,
                "learner rejected a batch"
            );
        }
    }

    fn finish(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if !self.pending.is_empty() {
            tracing::warn!(
                unacked = self.pending.len(),
                "stopping with unacknowledged batches"
            );
        }
    }
}

/// Sleeps until `deadline` (forever when `None`).
/// `WorkerStats::connected` is 1 while this lives.
struct StreamOpen(Arc<WorkerStats>);

impl StreamOpen {
    fn new(stats: &Arc<WorkerStats>) -> StreamOpen {
        stats.connected.store(1, Ordering::Relaxed);
        StreamOpen(stats.clone())
    }
}

impl Drop for StreamOpen {
    fn drop(&mut self) {
        self.0.connected.store(0, Ordering::Relaxed);
    }
}

async fn sleep_until(deadline: Option<Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}
