//! On-policy gathering: PPO-family rollouts wait until every connected worker has sent one,
//! then are trained on together (one update of one policy version).

use std::sync::atomic::Ordering::Relaxed;

use spac_core::Transitions;
use tokio::sync::oneshot;

use super::TrainLoop;
use crate::LearnerError;
use crate::work::Ingested;

/// How often waiting on-policy segments are reconsidered.
pub(super) const GATHER_TICK: std::time::Duration = std::time::Duration::from_millis(20);

/// Longest wait for other workers' segments before training on those that arrived.
pub(super) const MAX_GATHER_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

pub(super) type Pending = (
    Box<Transitions>,
    oneshot::Sender<Result<Ingested, LearnerError>>,
);

impl TrainLoop {
    /// On-policy: holds fresh segments until every connected worker has sent one (or one
    /// sends a second), then trains on all of them in one update, so that every worker's
    /// rollout comes from the same policy version and none goes stale while others train.
    pub(super) fn gather(
        &mut self,
        batch: Box<Transitions>,
        reply: oneshot::Sender<Result<Ingested, LearnerError>>,
    ) {
        match self.seen(&batch) {
            Ok(Ingested::New) => {}
            Ok(i) => {
                let _ = reply.send(Ok(i));
                return;
            }
            Err(e) => {
                let _ = reply.send(Err(e));
                return;
            }
        }
        if let Err(e) = self.check_versions(&batch) {
            self.shared.counters.rejected_stale.fetch_add(1, Relaxed);
            let _ = reply.send(Err(e));
            return;
        }
        let again = self.pending.iter().any(|(b, _)| b.session == batch.session);
        if again {
            self.train_pending();
        }
        if self.pending.is_empty() {
            self.pending_since = std::time::Instant::now();
        }
        self.pending.push((batch, reply));
        let workers = self.shared.counters.connected_workers.load(Relaxed).max(1) as usize;
        if self.pending.len() >= workers {
            self.train_pending();
        }
    }

    pub(super) fn train_pending(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let pending = std::mem::take(&mut self.pending);
        let parts: Vec<&Transitions> = pending.iter().map(|(b, _)| b.as_ref()).collect();
        // Equal-length rollouts of one game (checked when they arrived) always line up.
        let r = match Transitions::concat_envs(&parts) {
            Some(merged) => self.ingest(&merged),
            None => Err(LearnerError::Invalid(
                "on-policy batches of different lengths cannot be trained on together".into(),
            )),
        };
        if r.is_ok() {
            // Every merged batch counts; `ingest` counted one.
            let c = &self.shared.counters;
            c.accepted.fetch_add(pending.len() as u64 - 1, Relaxed);
            for (b, _) in &pending {
                self.sessions.record(&b.session, b.sequence);
            }
        }
        for (_, reply) in pending {
            let mine = match &r {
                Ok(i) => Ok(*i),
                Err(LearnerError::Stale(m)) => Err(LearnerError::Stale(m.clone())),
                Err(LearnerError::Training(m)) => Err(LearnerError::Training(m.clone())),
                Err(e) => Err(LearnerError::Invalid(e.to_string())),
            };
            let _ = reply.send(mine);
        }
    }
}
