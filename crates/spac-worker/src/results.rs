//! Finished episodes on their way to the league: a bounded drop-oldest queue filled by the
//! stepping thread, and the task that reports them.
//!
//! The league must never slow the games down, so the stepping thread never waits for it: when
//! the queue is full the *oldest* result is dropped (and counted in
//! [`WorkerStats::results_dropped`]), keeping the freshest results, which matter most to the
//! replacement rule. Each result gets a per-worker report id (1, 2, 3, ...); a call that fails
//! with UNAVAILABLE or DEADLINE_EXCEEDED is retried with the same id, so the league records it
//! once.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use spac_env::Events;
use spac_proto::v1::{self, league_client::LeagueClient};
use spac_rpc::Channel;
use spac_rpc::{Backoff, NetConfig};
use tokio::sync::Notify;
use tonic::Code;

use crate::WorkerStats;

/// One finished episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct EpisodeResult {
    /// Each side's return (mean over its players).
    pub(crate) returns: [f32; 2],
    /// Versions each side played with.
    pub(crate) versions: [u64; 2],
    /// Steps.
    pub(crate) length: u32,
    /// Game events of the episode.
    pub(crate) events: Events,
    /// Who it was played against (the league's assignment; self-play without a pool).
    pub(crate) opponent: spac_core::pool::Assignment,
}

/// A bounded queue that drops its oldest entry when full.
#[derive(Debug)]
pub(crate) struct ResultQueue {
    items: Mutex<VecDeque<EpisodeResult>>,
    ready: Notify,
    cap: usize,
    /// Results pushed and not yet reported (or given up on): queued plus the one in flight.
    outstanding: AtomicUsize,
}

impl ResultQueue {
    /// A queue holding at most `cap` results.
    pub(crate) fn new(cap: usize) -> ResultQueue {
        ResultQueue {
            items: Mutex::new(VecDeque::with_capacity(cap)),
            ready: Notify::new(),
            cap,
            outstanding: AtomicUsize::new(0),
        }
    }

    /// Results not reported yet (queued plus the one in flight).
    pub(crate) fn outstanding(&self) -> usize {
        self.outstanding.load(Ordering::Acquire)
    }

    /// Adds `r`, dropping the oldest result if the queue is full. Never blocks on the league.
    pub(crate) fn push(&self, r: EpisodeResult, stats: &WorkerStats) {
        {
            let mut q = self.items.lock().unwrap_or_else(|p| p.into_inner());
            if q.len() >= self.cap {
                q.pop_front();
                WorkerStats::add(&stats.results_dropped, 1);
            } else {
                self.outstanding.fetch_add(1, Ordering::AcqRel);
            }
            q.push_back(r);
        }
        self.ready.notify_one();
    }

    fn pop(&self) -> Option<EpisodeResult> {
        self.items
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .pop_front()
    }

    /// One result taken is finished with (reported or given up on).
    fn done(&self) {
        self.outstanding.fetch_sub(1, Ordering::AcqRel);
    }

    /// The oldest result, waiting for one.
    async fn next(&self) -> EpisodeResult {
        loop {
            if let Some(r) = self.pop() {
                return r;
            }
            // notify_one leaves a permit when nobody waits, so a push between `pop` and here
            // is not lost.
            self.ready.notified().await;
        }
    }
}

/// Retries of a result the league refuses for naming a version it does not know (with the
/// backoff, about 10 s in all): long enough for the learner's announcement to land, short
/// enough that a result that will never be accepted does not hold up the queue.
const UNKNOWN_VERSION_RETRIES: u32 = 8;

/// The message of one result.
fn request(
    run_id: &str,
    worker_id: &str,
    report_id: u64,
    r: &EpisodeResult,
) -> v1::ReportResultRequest {
    v1::ReportResultRequest {
        run_id: run_id.to_string(),
        worker_id: worker_id.to_string(),
        report_id,
        returns: r.returns.iter().map(|&x| f64::from(x)).collect(),
        versions: r.versions.to_vec(),
        length: r.length,
        events: Some(v1::GameEvents {
            hits: r.events.hits.to_vec(),
            misses: r.events.misses.to_vec(),
            scores: r.events.scores.to_vec(),
            wall_bounces: r.events.wall_bounces,
            collisions: r.events.collisions,
        }),
        opponent: (r.opponent.opponent != spac_core::pool::Opponent::Latest)
            .then(|| spac_proto::pool::assignment_to_wire(&r.opponent)),
    }
}

/// The league client in `client`, connecting it first if needed; `None` (logged) when the
/// league at `addr` cannot be reached now (the caller backs off and tries again).
pub(crate) async fn connected<'a>(
    client: &'a mut Option<LeagueClient<Channel>>,
    addr: &str,
    net: &NetConfig,
) -> Option<&'a mut LeagueClient<Channel>> {
    if client.is_none() {
        match spac_rpc::connect(addr, net).await {
            Ok(ch) => {
                *client =
                    Some(LeagueClient::new(ch).max_decoding_message_size(net.max_message_bytes));
            }
            Err(e) => {
                tracing::debug!(%addr, error = %e, "league unreachable; retrying");
                return None;
            }
        }
    }
    client.as_mut()
}

/// Results sent in one `ReportResults` call at most (what has queued up meanwhile).
const MAX_PER_CALL: usize = 256;

/// A result on its way: its report id (kept across retries) and its unknown-version retries.
struct InFlight {
    id: u64,
    msg: v1::ReportResultRequest,
    unknown_version: u32,
}

/// Reports queued results to the league at `addr`, forever (the caller aborts it, or lets it
/// finish the queue during shutdown), in `ReportResults` calls of up to [`MAX_PER_CALL`]
/// results: whatever has queued while the previous call was answered. A call that fails with
/// UNAVAILABLE or DEADLINE_EXCEEDED is retried whole with the same report ids; a result the
/// league refuses for naming a version it has not heard of yet is retried (with the next
/// call) a few times; any other refusal is logged, counted as dropped and skipped.
pub(crate) async fn report_results(
    addr: String,
    net: NetConfig,
    run_id: String,
    worker_id: String,
    queue: Arc<ResultQueue>,
    stats: Arc<WorkerStats>,
) {
    use v1::report_outcome::Outcome;
    let mut backoff = Backoff::default();
    let mut client: Option<LeagueClient<Channel>> = None;
    // The league deduplicates by (run, worker id, report id): like batch sequences, a process's
    // report ids start at the wall clock in µs, so a worker restarted with the same id (a pod
    // name) never has its new results taken for its predecessor's.
    let mut report_id = crate::session::first_sequence().saturating_sub(1);
    let mut pending: Vec<InFlight> = Vec::new();
    let mut next = |r: &EpisodeResult| {
        report_id += 1;
        InFlight {
            id: report_id,
            msg: request(&run_id, &worker_id, report_id, r),
            unknown_version: 0,
        }
    };
    loop {
        if pending.is_empty() {
            let r = queue.next().await;
            pending.push(next(&r));
        }
        while pending.len() < MAX_PER_CALL {
            match queue.pop() {
                Some(r) => pending.push(next(&r)),
                None => break,
            }
        }
        let Some(c) = connected(&mut client, &addr, &net).await else {
            backoff.wait().await;
            continue;
        };
        let mut req = tonic::Request::new(v1::ReportResultsRequest {
            results: pending.iter().map(|p| p.msg.clone()).collect(),
        });
        req.set_timeout(net.call_timeout());
        let outcomes = match c.report_results(req).await {
            Ok(r) => r.into_inner().outcomes,
            Err(s) if matches!(s.code(), Code::Unavailable | Code::DeadlineExceeded) => {
                tracing::debug!(results = pending.len(), error = %s, "league call failed; retrying");
                backoff.wait().await;
                continue;
            }
            Err(s) => {
                tracing::warn!(results = pending.len(), code = ?s.code(), message = s.message(), "league refused a report call");
                WorkerStats::add(&stats.results_dropped, pending.len() as u64);
                for _ in pending.drain(..) {
                    queue.done();
                }
                continue;
            }
        };
        let mut retry = Vec::new();
        let mut outcomes = outcomes.into_iter();
        for p in pending.drain(..) {
            match outcomes.next().and_then(|o| o.outcome) {
                Some(Outcome::Recorded(_)) => {
                    WorkerStats::add(&stats.results_reported, 1);
                    queue.done();
                }
                // A version the league has not heard of yet: the learner announces each one as
                // it publishes it, and this result may have overtaken that call.
                Some(Outcome::Refused(r))
                    if r.code == Code::FailedPrecondition as i32
                        && p.unknown_version < UNKNOWN_VERSION_RETRIES =>
                {
                    tracing::debug!(
                        report_id = p.id,
                        message = r.message,
                        "version not announced yet; retrying"
                    );
                    retry.push(InFlight {
                        unknown_version: p.unknown_version + 1,
                        ..p
                    });
                }
                Some(Outcome::Refused(r)) => {
                    tracing::warn!(
                        report_id = p.id,
                        code = r.code,
                        message = r.message,
                        "league refused a result"
                    );
                    WorkerStats::add(&stats.results_dropped, 1);
                    queue.done();
                }
                None => {
                    tracing::warn!(
                        report_id = p.id,
                        "the league's answer left a result out; dropped"
                    );
                    WorkerStats::add(&stats.results_dropped, 1);
                    queue.done();
                }
            }
        }
        if retry.is_empty() {
            backoff.reset();
        } else {
            pending = retry;
            backoff.wait().await;
        }
    }
}

/// Waits until every queued result has been reported (or given up on), at most `limit`.
pub(crate) async fn drained(queue: &ResultQueue, limit: Duration) -> bool {
    let wait = async {
        loop {
            if queue.outstanding.load(Ordering::Acquire) == 0 {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    };
    tokio::time::timeout(limit, wait).await.is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(length: u32) -> EpisodeResult {
        EpisodeResult {
            returns: [1.0, -1.0],
            versions: [1, 2],
            length,
            events: Events::default(),
            opponent: spac_core::pool::Assignment::SELF_PLAY,
        }
    }

    #[test]
    fn a_full_queue_drops_its_oldest_result() {
        let stats = WorkerStats::default();
        let q = ResultQueue::new(2);
        for len in 1..=3 {
            q.push(result(len), &stats);
        }
        assert_eq!(stats.report().results_dropped, 1);
        assert_eq!(q.pop().map(|r| r.length), Some(2));
        assert_eq!(q.pop().map(|r| r.length), Some(3));
        assert_eq!(q.pop(), None);
        // Two results are still unfinished (taken, not yet reported).
        assert_eq!(q.outstanding.load(Ordering::Acquire), 2);
    }

    #[test]
    fn requests_carry_ids_returns_and_events() {
        let mut r = result(25);
        r.events.hits = [3, 4];
        r.events.collisions = 2;
        let m = request("run", "w", 7, &r);
        assert_eq!((m.report_id, m.length), (7, 25));
        assert_eq!(
            (m.returns.as_slice(), m.versions.as_slice()),
            (&[1.0, -1.0][..], &[1, 2][..])
        );
        let ev = m.events.unwrap_or_default();
        assert_eq!((ev.hits.as_slice(), ev.collisions), (&[3, 4][..], 2));
    }
}
