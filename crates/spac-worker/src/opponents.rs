//! Opponent assignments from the league (opponent pools): the league draws who each episode is
//! played against (`AssignOpponents`); this task keeps a queue of them ready for the stepping
//! thread, with every snapshot opponent's weights already fetched and verified, so an episode
//! never waits on the network when it starts.
//!
//! A league that does not implement `AssignOpponents` (an older one), or a worker without a
//! league, leaves the queue empty: every episode is then self-play, as in the paper. An
//! episode that starts while the queue is empty is played as self-play too and counted
//! ([`WorkerStats::unassigned_episodes`]).

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use spac_core::pool::{Assignment, Opponent};
use spac_core::{PolicySnapshot, Side};
use spac_proto::v1::{self, league_client::LeagueClient};
use spac_rpc::{Backoff, Channel, NetConfig};
use tokio::sync::Notify;
use tonic::Code;

use crate::WorkerStats;

/// An assignment ready to play: a snapshot opponent comes with its verified weights.
#[derive(Debug, Clone)]
pub(crate) struct Ready {
    /// Who plays the frozen seat and which side learns.
    pub(crate) assignment: Assignment,
    /// The snapshot's weights (snapshot opponents only).
    pub(crate) snapshot: Option<Arc<PolicySnapshot>>,
}

/// The queue between the supply task and the stepping thread.
#[derive(Debug)]
pub(crate) struct OpponentQueue {
    items: Mutex<VecDeque<Ready>>,
    /// Woken when the queue runs low.
    low: Notify,
    /// Refill below this many.
    low_mark: usize,
    /// Refill up to this many.
    high_mark: usize,
    /// Set once the league has said it has no pools (UNIMPLEMENTED): nothing will come.
    closed: AtomicBool,
}

impl OpponentQueue {
    /// A queue that keeps between `4 * envs` and `8 * envs + 16` assignments in stock (at most
    /// [`MAX_PER_CALL`]): episodes of equal length end in every environment at once, and the
    /// stock must outlast a refill call to a league busy committing results (tens of ms).
    pub(crate) fn new(envs: usize) -> OpponentQueue {
        let high_mark = (8 * envs + 16).min(MAX_PER_CALL);
        OpponentQueue {
            items: Mutex::new(VecDeque::new()),
            low: Notify::new(),
            low_mark: (4 * envs).clamp(1, high_mark / 2),
            high_mark,
            closed: AtomicBool::new(false),
        }
    }

    /// The next assignment, if one is ready.
    pub(crate) fn pop(&self) -> Option<Ready> {
        let mut q = self.items.lock().unwrap_or_else(|p| p.into_inner());
        let r = q.pop_front();
        if q.len() < self.low_mark {
            self.low.notify_one();
        }
        r
    }

    /// Assignments in stock.
    pub(crate) fn len(&self) -> usize {
        self.items.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    /// Whether the league said it assigns nothing (no refill will come).
    pub(crate) fn is_closed(&self) -> bool {
        self.closed.load(Ordering::Relaxed)
    }

    fn push_all(&self, items: impl IntoIterator<Item = Ready>) {
        self.items
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .extend(items);
    }
}

/// Most assignments asked for in one call (the league allows 1024).
const MAX_PER_CALL: usize = 256;

/// Snapshot weights kept for reuse (the pool's window of snapshots recurs).
const SNAPSHOT_CACHE: usize = 32;

/// Keeps `queue` stocked from the league at `addr` until aborted.
pub(crate) async fn supply(
    addr: String,
    net: NetConfig,
    run_id: String,
    worker_id: String,
    queue: Arc<OpponentQueue>,
    stats: Arc<WorkerStats>,
) {
    let mut backoff = Backoff::default();
    let mut client: Option<LeagueClient<Channel>> = None;
    let mut cache: HashMap<u64, Arc<PolicySnapshot>> = HashMap::new();
    loop {
        let have = queue.len();
        if have >= queue.low_mark {
            // Woken by the thread when it runs low; the timeout is a safety net.
            let _ =
                tokio::time::timeout(std::time::Duration::from_secs(1), queue.low.notified()).await;
            continue;
        }
        let Some(c) = crate::results::connected(&mut client, &addr, &net).await else {
            backoff.wait().await;
            continue;
        };
        let count = queue.high_mark.saturating_sub(have).max(1);
        let mut req = tonic::Request::new(v1::AssignOpponentsRequest {
            run_id: run_id.clone(),
            worker_id: worker_id.clone(),
            count: count as u32,
        });
        req.set_timeout(net.call_timeout());
        let got = match c.assign_opponents(req).await {
            Ok(r) => r.into_inner().assignments,
            Err(s) if s.code() == Code::Unimplemented => {
                tracing::info!("the league assigns no opponents: every episode is self-play");
                queue.closed.store(true, Ordering::Relaxed);
                return;
            }
            Err(s) => {
                tracing::debug!(code = ?s.code(), message = s.message(), "AssignOpponents failed; retrying");
                if matches!(s.code(), Code::Unavailable) {
                    client = None;
                }
                backoff.wait().await;
                continue;
            }
        };
        backoff = Backoff::default();
        let mut ready = Vec::with_capacity(got.len());
        for m in &got {
            let a = match spac_proto::pool::assignment_from_wire(m) {
                Ok(a) => a,
                Err(e) => {
                    tracing::warn!(error = %e, "the league sent an assignment that cannot be played");
                    WorkerStats::add(&stats.assignments_skipped, 1);
                    continue;
                }
            };
            let snapshot = match a.opponent {
                Opponent::Snapshot(v) => {
                    let frozen = a.learning_side.opponent();
                    match snapshot(c, &net, &run_id, v, Some(frozen), &mut cache).await {
                        Ok(s) => Some(s),
                        Err(why) => {
                            tracing::warn!(version = v, %why, "assigned snapshot not playable; skipped");
                            WorkerStats::add(&stats.assignments_skipped, 1);
                            continue;
                        }
                    }
                }
                _ => None,
            };
            ready.push(Ready {
                assignment: a,
                snapshot,
            });
        }
        if ready.is_empty() && !got.is_empty() {
            backoff.wait().await;
        }
        queue.push_all(ready);
    }
}

/// The verified weights of stored snapshot `version`, which must be the `frozen` side's (any
/// side's for `None`).
pub(crate) async fn snapshot(
    c: &mut LeagueClient<Channel>,
    net: &NetConfig,
    run_id: &str,
    version: u64,
    frozen: Option<Side>,
    cache: &mut HashMap<u64, Arc<PolicySnapshot>>,
) -> Result<Arc<PolicySnapshot>, String> {
    if let Some(s) = cache.get(&version) {
        return Ok(s.clone());
    }
    let mut req = tonic::Request::new(v1::GetPolicyRequest {
        run_id: run_id.to_string(),
        which: Some(v1::get_policy_request::Which::Version(version)),
    });
    req.set_timeout(net.call_timeout());
    let m = c
        .get_policy(req)
        .await
        .map_err(|s| format!("GetPolicy: {}", s.message()))?
        .into_inner();
    let (side, snap) = spac_proto::snapshot_from_wire(&m).map_err(|e| e.to_string())?;
    if let Some(frozen) = frozen
        && side != frozen
    {
        return Err(format!(
            "snapshot v{version} was published for {side}, the frozen seat is {frozen}'s"
        ));
    }
    if cache.len() >= SNAPSHOT_CACHE {
        // The oldest versions are the least likely to be drawn again.
        if let Some(&old) = cache.keys().min() {
            cache.remove(&old);
        }
    }
    let snap = Arc::new(snap);
    cache.insert(version, snap.clone());
    Ok(snap)
}
