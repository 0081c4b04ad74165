//! The gRPC face of the learner: decode and validate batches, queue them for the training
//! thread, answer in order; stream policy publications.
//!
//! `StreamTransitions` runs two tasks per stream (as in tonic's streaming examples): a reader
//! that decodes, validates and queues each batch, and a writer that awaits the training
//! thread's verdicts in arrival order and sends the acks. The queue to the training thread is
//! bounded: while it is full the reader stops reading, HTTP/2 flow control fills up, and the
//! workers slow down (or, with `drop_when_full`, the batch is rejected with
//! RESOURCE_EXHAUSTED and counted). Nothing grows without bound.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use spac_core::Transitions;
use spac_proto::v1::learner_server::Learner;
use spac_proto::{side_from_wire, v1};
use tokio::sync::{mpsc, oneshot, watch};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::shared::Shared;
use crate::work::{Ingested, Work};
use crate::{LearnerConfig, LearnerError};

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

/// The learner's gRPC service.
#[derive(Clone)]
pub struct LearnerService {
    shared: Arc<Shared>,
    cfg: Arc<LearnerConfig>,
    work: mpsc::Sender<Work>,
    closing: watch::Receiver<bool>,
}

enum Verdict {
    /// The stream failed (e.g. a message over the size limit): end it with this status.
    Fail(Status),
    Now(v1::BatchAck),
    Later(u64, oneshot::Receiver<Result<Ingested, LearnerError>>),
}

/// Bounds on the magnitude of every float column of a batch, beyond the finiteness the decoder
/// checks: large finite values would reach the optimizer (a PPO ratio `exp(new - old)` of a
/// log-probability of -1e30 is infinite). Generous for every game: observations and extra
/// state are positions, velocities and flags of a few metres; actions are tanh outputs plus
/// exploration noise; policy means are tanh outputs; a Gaussian log-density per action
/// dimension is at most 19 (log std is at least -20) and, for any action a policy draws, far
/// above -1e4.
pub const MAX_ABS_OBSERVATION: f32 = 1e4;
/// See [`MAX_ABS_OBSERVATION`].
pub const MAX_ABS_ACTION: f32 = 100.0;
/// See [`MAX_ABS_OBSERVATION`]; a tanh output, with rounding slack.
pub const MAX_ABS_MEAN: f32 = 1.0 + 1e-3;
/// See [`MAX_ABS_OBSERVATION`]: log-probabilities must lie in `[-1e4, 20 * action_dim]`.
pub const MIN_LOG_PROB: f32 = -1e4;

fn check_magnitudes(t: &Transitions) -> Result<(), LearnerError> {
    let beyond = |name: &str, col: &[f32], lo: f32, hi: f32| -> Result<(), LearnerError> {
        match col.iter().position(|v| !(lo..=hi).contains(v)) {
            None => Ok(()),
            Some(i) => Err(LearnerError::Invalid(format!(
                "{name}[{i}] = {} is outside [{lo}, {hi}]",
                col[i]
            ))),
        }
    };
    let o = MAX_ABS_OBSERVATION;
    beyond("obs", &t.obs, -o, o)?;
    beyond("next_obs", &t.next_obs, -o, o)?;
    beyond("extra", &t.extra, -o, o)?;
    beyond("next_extra", &t.next_extra, -o, o)?;
    beyond("actions", &t.actions, -MAX_ABS_ACTION, MAX_ABS_ACTION)?;
    beyond("means", &t.means, -MAX_ABS_MEAN, MAX_ABS_MEAN)?;
    let max_lp = 20.0 * t.shape.action_dim as f32;
    beyond("log_probs", &t.log_probs, MIN_LOG_PROB, max_lp)
}

impl LearnerService {
    pub(crate) fn new(
        shared: Arc<Shared>,
        cfg: Arc<LearnerConfig>,
        work: mpsc::Sender<Work>,
        closing: watch::Receiver<bool>,
    ) -> LearnerService {
        LearnerService {
            shared,
            cfg,
            work,
            closing,
        }
    }

    fn check_run(&self, run_id: &str) -> Result<(), LearnerError> {
        if run_id != self.shared.run_id {
            return Err(LearnerError::UnknownRun {
                trains: self.shared.run_id.clone(),
                asked: run_id.to_string(),
            });
        }
        Ok(())
    }

    /// Decodes and checks a batch against the game and the algorithm.
    fn validate(&self, m: &v1::TransitionBatch) -> Result<Transitions, LearnerError> {
        self.check_run(&m.run_id)?;
        if m.worker_id.is_empty() || m.worker_id.len() > 256 {
            return Err(LearnerError::Invalid(
                "worker_id must be 1 to 256 bytes".into(),
            ));
        }
        if !crate::sessions::SESSION_BYTES.contains(&m.session.len()) {
            return Err(LearnerError::Invalid(format!(
                "session must be {} to {} bytes (a random id the worker picks when it starts, \
                 e.g. 32 hex digits), not {}",
                crate::sessions::SESSION_BYTES.start(),
                crate::sessions::SESSION_BYTES.end(),
                m.session.len()
            )));
        }
        let t = Transitions::try_from(m)?;
        spac_model::check_batch(&self.shared.spec, &t, self.shared.segment_steps).map_err(|e| {
            match e {
                spac_model::ModelError::Batch(m) => LearnerError::Invalid(m),
                e => LearnerError::Invalid(e.to_string()),
            }
        })?;
        let limit = self.cfg.max_abs_reward;
        if let Some(r) = t.rewards.iter().find(|r| r.abs() > limit) {
            return Err(LearnerError::Invalid(format!(
                "reward {r} is beyond the limit of {limit}"
            )));
        }
        check_magnitudes(&t)?;
        Ok(t)
    }

    fn count_rejection(&self, e: &LearnerError) {
        let c = &self.shared.counters;
        match e {
            LearnerError::Overloaded => c.rejected_dropped.fetch_add(1, Relaxed),
            // Counted by the training thread.
            LearnerError::Stale(_) | LearnerError::Training(_) => 0,
            _ => c.rejected_invalid.fetch_add(1, Relaxed),
        };
    }

    /// Validates and queues one batch.
    async fn submit(&self, m: v1::TransitionBatch) -> Verdict {
        let seq = m.sequence;
        let batch = match self.validate(&m) {
            Ok(t) => t,
            Err(e) => {
                self.count_rejection(&e);
                return Verdict::Now(self.reject(seq, &e));
            }
        };
        let (tx, rx) = oneshot::channel();
        let work = Work::Batch {
            batch: Box::new(batch),
            reply: tx,
        };
        self.shared.counters.queue_depth.fetch_add(1, Relaxed);
        let sent = if self.cfg.drop_when_full {
            self.work.try_send(work).map_err(|e| match e {
                mpsc::error::TrySendError::Full(_) => LearnerError::Overloaded,
                mpsc::error::TrySendError::Closed(_) => LearnerError::ShuttingDown,
            })
        } else {
            self.work
                .send(work)
                .await
                .map_err(|_| LearnerError::ShuttingDown)
        };
        match sent {
            Ok(()) => Verdict::Later(seq, rx),
            Err(e) => {
                self.shared.counters.queue_depth.fetch_sub(1, Relaxed);
                self.count_rejection(&e);
                Verdict::Now(self.reject(seq, &e))
            }
        }
    }

    fn versions(&self) -> Vec<u64> {
        self.shared.board().versions.to_vec()
    }

    fn reject(&self, sequence: u64, e: &LearnerError) -> v1::BatchAck {
        v1::BatchAck {
            sequence,
            accepted: false,
            code: e.code() as i32,
            message: e.to_string(),
            duplicate: false,
            policy_versions: self.versions(),
        }
    }

    async fn resolve(&self, v: Verdict) -> v1::BatchAck {
        match v {
            Verdict::Fail(s) => v1::BatchAck {
                sequence: 0,
                accepted: false,
                code: s.code() as i32,
                message: s.message().to_string(),
                duplicate: false,
                policy_versions: self.versions(),
            },
            Verdict::Now(a) => a,
            Verdict::Later(seq, rx) => match rx.await {
                Ok(Ok(ing)) => v1::BatchAck {
                    sequence: seq,
                    accepted: true,
                    code: 0,
                    message: String::new(),
                    duplicate: ing == Ingested::Duplicate,
                    policy_versions: self.versions(),
                },
                Ok(Err(e)) => self.reject(seq, &e),
                Err(_) => self.reject(seq, &LearnerError::ShuttingDown),
            },
        }
    }
}

#[tonic::async_trait]
impl Learner for LearnerService {
    type StreamTransitionsStream = BoxStream<v1::BatchAck>;
    type WatchPoliciesStream = BoxStream<v1::PolicySnapshot>;

    async fn stream_transitions(
        &self,
        req: Request<Streaming<v1::TransitionBatch>>,
    ) -> Result<Response<Self::StreamTransitionsStream>, Status> {
        let c = &self.shared.counters;
        if c.open_streams.fetch_add(1, Relaxed) >= self.cfg.max_streams as u64 {
            c.open_streams.fetch_sub(1, Relaxed);
            return Err(Status::resource_exhausted(format!(
                "the learner has {} transition streams open, its limit (max_streams)",
                self.cfg.max_streams
            )));
        }
        let mut inbound = req.into_inner();
        let depth = self.cfg.queue_batches.max(1) * 2;
        let (verdict_tx, mut verdict_rx) = mpsc::channel::<Verdict>(depth);
        let (ack_tx, ack_rx) = mpsc::channel::<Result<v1::BatchAck, Status>>(depth);
        let reader = self.clone();
        let mut closing = self.closing.clone();
        let idle = std::time::Duration::from_millis(self.cfg.stream_idle_ms.max(1));
        tokio::spawn(async move {
            let counters = &reader.shared.counters;
            // A connected worker from its first batch on, not from the open.
            let mut counted = false;
            loop {
                let msg = tokio::select! {
                    m = tokio::time::timeout(idle, inbound.message()) => m,
                    _ = closing.wait_for(|c| *c) => break,
                };
                let Ok(msg) = msg else {
                    tracing::debug!("transition stream idle; closed");
                    let why = Status::unavailable(format!(
                        "no batch for {} ms: the stream is closed (reconnect when there is data)",
                        idle.as_millis()
                    ));
                    let _ = verdict_tx.send(Verdict::Fail(why)).await;
                    break;
                };
                match msg {
                    Ok(Some(m)) => {
                        if !counted {
                            counted = true;
                            counters.connected_workers.fetch_add(1, Relaxed);
                        }
                        let v = reader.submit(m).await;
                        if verdict_tx.send(v).await.is_err() {
                            break;
                        }
                    }
                    Ok(None) => break,
                    Err(status) => {
                        tracing::debug!(%status, "transition stream ended with an error");
                        // A message over the decoding limit: counted, and the client is told
                        // why (otherwise it sees a clean end and resends the same batch).
                        if status.code() == tonic::Code::OutOfRange {
                            reader
                                .shared
                                .counters
                                .rejected_invalid
                                .fetch_add(1, Relaxed);
                            tracing::warn!(%status, "batch over the message size limit refused");
                            let _ = verdict_tx.send(Verdict::Fail(status)).await;
                        }
                        break;
                    }
                }
            }
            if counted {
                counters.connected_workers.fetch_sub(1, Relaxed);
            }
            counters.open_streams.fetch_sub(1, Relaxed);
        });
        let writer = self.clone();
        let mut closing = self.closing.clone();
        tokio::spawn(async move {
            while let Some(v) = verdict_rx.recv().await {
                if let Verdict::Fail(status) = v {
                    let _ = ack_tx.send(Err(status)).await;
                    break;
                }
                let ack = tokio::select! {
                    a = writer.resolve(v) => a,
                    // Ending the stream lets the server shut down; unacked batches are resent.
                    _ = closing.wait_for(|c| *c) => break,
                };
                if ack_tx.send(Ok(ack)).await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(ack_rx))))
    }

    async fn push_transitions(
        &self,
        req: Request<v1::TransitionBatch>,
    ) -> Result<Response<v1::BatchAck>, Status> {
        let v = self.submit(req.into_inner()).await;
        let ack = self.resolve(v).await;
        if ack.accepted {
            Ok(Response::new(ack))
        } else {
            Err(Status::new(tonic::Code::from(ack.code), ack.message))
        }
    }

    async fn watch_policies(
        &self,
        req: Request<v1::WatchPoliciesRequest>,
    ) -> Result<Response<Self::WatchPoliciesStream>, Status> {
        let r = req.into_inner();
        self.check_run(&r.run_id)?;
        let mut after = r.after_version;
        let mut board = self.shared.subscribe();
        let mut closing = self.closing.clone();
        let (tx, rx) = mpsc::channel(4);
        tokio::spawn(async move {
            loop {
                let b = board.borrow_and_update().clone();
                let mut newest = after;
                for s in &b.snapshots {
                    if s.version > after {
                        newest = newest.max(s.version);
                        if tx.send(Ok(s.clone())).await.is_err() {
                            return;
                        }
                    }
                }
                after = newest;
                tokio::select! {
                    changed = board.changed() => if changed.is_err() { return },
                    _ = closing.wait_for(|c| *c) => return,
                    _ = tx.closed() => return,
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn get_policy(
        &self,
        req: Request<v1::LearnerPolicyRequest>,
    ) -> Result<Response<v1::PolicySnapshot>, Status> {
        let r = req.into_inner();
        self.check_run(&r.run_id)?;
        let side = side_from_wire(r.side).map_err(LearnerError::from)?;
        let board = self.shared.board();
        if !r.averaged {
            return Ok(Response::new(board.snapshots[side.index()].clone()));
        }
        match &board.averaged {
            Some(avg) => Ok(Response::new(avg[side.index()].clone())),
            None => Err(Status::failed_precondition(
                "this learner keeps no averaged policy: set average_actor_env_steps under \
                 [learner.model.ddpg] (DDPG family only)",
            )),
        }
    }

    async fn status(
        &self,
        req: Request<v1::LearnerStatusRequest>,
    ) -> Result<Response<v1::LearnerStatus>, Status> {
        self.check_run(&req.into_inner().run_id)?;
        let c = &self.shared.counters;
        let (critic_loss, actor_loss) = self.shared.losses();
        Ok(Response::new(v1::LearnerStatus {
            run_id: self.shared.run_id.clone(),
            game: self.shared.spec.name.to_string(),
            algo: self.shared.algo.name().to_string(),
            env_steps: c.env_steps.load(Relaxed),
            updates: c.updates.load(Relaxed),
            updates_skipped_nonfinite: c.updates_skipped_nonfinite.load(Relaxed),
            policy_versions: self.versions(),
            batches_accepted: c.accepted.load(Relaxed),
            batches_duplicate: c.duplicate.load(Relaxed),
            rejected_invalid: c.rejected_invalid.load(Relaxed),
            rejected_stale: c.rejected_stale.load(Relaxed),
            rejected_dropped: c.rejected_dropped.load(Relaxed),
            replacements: c.replacements.load(Relaxed),
            queue_depth: c.queue_depth.load(Relaxed) as u32,
            connected_workers: c.connected_workers.load(Relaxed) as u32,
            critic_loss,
            actor_loss,
            last_checkpoint: self.shared.last_checkpoint(),
            checkpoint_failures: c.checkpoint_failures.load(Relaxed),
            checkpoint_error: self.shared.checkpoint_error(),
            segment_steps: self.shared.segment_steps.unwrap_or(0) as u32,
            max_version_lag: self.cfg.max_version_lag,
            stochastic: self.shared.algo.is_ppo(),
            auth_refused: c.auth_refused.total(),
        }))
    }
}
