//! Group commit of match results: every `ReportResult` and `ReportResults` call hands its
//! reports to one writer thread, which takes everything queued at that moment (up to
//! [`MAX_GROUP`] reports), applies it in **one** SQLite transaction (`synchronous=FULL`: one
//! fsync for the whole group) and only then answers each caller. Under load, the calls that
//! arrive while a commit is on disk form the next group, so the fsync cost is shared instead of
//! paid per result; a lone report still commits at once (no timer, no added latency).
//!
//! A report is acknowledged only after the transaction holding it committed; if a commit
//! fails, every caller of that group gets the error and nothing of the group was recorded
//! (the workers retry with the same report ids, which the league deduplicates).

use std::sync::{Arc, Mutex};

use tokio::sync::{mpsc, oneshot, watch};

use crate::LeagueError;
use crate::domain::{Report, ReportAck};
use crate::store::Store;

/// Most reports one transaction applies (more queued wait for the next one).
pub(crate) const MAX_GROUP: usize = 8192;
/// Calls waiting for the writer before a caller waits to queue (backpressure).
const QUEUE: usize = 1024;

/// Per report: its acknowledgement or why it was refused.
pub(crate) type Acks = Vec<Result<ReportAck, LeagueError>>;

struct Job {
    reports: Vec<Report>,
    reply: oneshot::Sender<Result<Acks, LeagueError>>,
}

/// The writer thread's queue.
#[derive(Clone)]
pub(crate) struct Ingest {
    tx: mpsc::Sender<Job>,
}

impl Ingest {
    /// Starts the writer thread over `store`; it ends when every [`Ingest`] clone is gone.
    /// `writable` follows whether commits succeed (health turns NOT_SERVING while the disk
    /// refuses writes).
    pub(crate) fn start(
        store: Arc<Mutex<Store>>,
        writable: watch::Sender<bool>,
    ) -> Result<Ingest, LeagueError> {
        let (tx, rx) = mpsc::channel(QUEUE);
        std::thread::Builder::new()
            .name("league-ingest".into())
            .spawn(move || writer(store, rx, writable))
            .map_err(|e| LeagueError::Internal(format!("cannot start the ingest thread: {e}")))?;
        Ok(Ingest { tx })
    }

    /// Applies `reports` in the next group commit; resolves after it committed.
    pub(crate) async fn submit(&self, reports: Vec<Report>) -> Result<Acks, LeagueError> {
        if reports.is_empty() {
            return Ok(Vec::new());
        }
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(Job { reports, reply })
            .await
            .map_err(|_| LeagueError::Internal("the ingest thread has stopped".into()))?;
        rx.await
            .map_err(|_| LeagueError::Internal("the ingest thread dropped a report".into()))?
    }
}

/// Health follows writes: a write that failed for want of disk (or an I/O error) turns
/// `writable` false (health NOT_SERVING), the next one that succeeds turns it back.
pub(crate) fn note_write(writable: &watch::Sender<bool>, outcome: Result<(), &LeagueError>) {
    match outcome {
        Err(LeagueError::Store(e)) if crate::storage_failure(e) => {
            if writable.send_if_modified(|ok| std::mem::replace(ok, false)) {
                tracing::error!(error = %e, "the league cannot write its database (disk full or an I/O error): NOT_SERVING until a write succeeds");
            }
        }
        Ok(()) => {
            if writable.send_if_modified(|ok| !std::mem::replace(ok, true)) {
                tracing::warn!("the league writes its database again: SERVING");
            }
        }
        Err(_) => {}
    }
}

fn writer(store: Arc<Mutex<Store>>, mut rx: mpsc::Receiver<Job>, writable: watch::Sender<bool>) {
    while let Some(first) = rx.blocking_recv() {
        let mut jobs = vec![first];
        let mut n = jobs[0].reports.len();
        while n < MAX_GROUP {
            match rx.try_recv() {
                Ok(j) => {
                    n += j.reports.len();
                    jobs.push(j);
                }
                Err(_) => break,
            }
        }
        let sizes: Vec<usize> = jobs.iter().map(|j| j.reports.len()).collect();
        let all: Vec<Report> = jobs
            .iter_mut()
            .flat_map(|j| std::mem::take(&mut j.reports))
            .collect();
        let out = match store.lock() {
            Ok(mut s) => s.report_many(all),
            Err(_) => Err(LeagueError::Internal(
                "store lock poisoned by a panic".into(),
            )),
        };
        crate::metrics::group_commit(n);
        note_write(&writable, out.as_ref().map(|_| ()));
        match out {
            Ok(acks) => {
                let mut acks = acks.into_iter();
                for (job, size) in jobs.into_iter().zip(sizes) {
                    let _ = job.reply.send(Ok(acks.by_ref().take(size).collect()));
                }
            }
            Err(e) => {
                let storage = matches!(&e, LeagueError::Store(x) if crate::storage_failure(x));
                let msg = e.to_string();
                for job in jobs {
                    let err = if storage {
                        LeagueError::Unavailable(format!(
                            "{msg} (the league cannot write: disk full or an I/O error; retry later)"
                        ))
                    } else {
                        LeagueError::Internal(msg.clone())
                    };
                    let _ = job.reply.send(Err(err));
                }
            }
        }
    }
}
