//! # spac-worker: the rollout worker role
//!
//! A worker plays self-play games with the learner's current policies and streams what it saw
//! to the learner as columnar transition batches; finished episodes go to the league as match
//! results. [`run`] is the whole role as a library function: it takes a [`WorkerConfig`] and a
//! shutdown future and returns a [`WorkerReport`]; [`run_with_stats`] also lets the caller
//! watch [`WorkerStats`] while it runs.
//!
//! Start-up: connect to the learner (with backoff), ask its `Status` (the game must match; a
//! PPO-family learner's `segment_steps` sets the batch length), fetch and verify both sides'
//! policies. Then four pieces run until shutdown or the env-step limit:
//! - the **stepping thread** (a dedicated OS thread): a `VecGame` with one batched inference
//!   call per step, cut into batches tagged with run, worker, consecutive sequence numbers
//!   (starting at the wall clock in microseconds, so a restarted worker with the same id
//!   continues above its predecessor's) and the policy versions that played them; new policies are applied only between batches;
//! - the **transport**: the `StreamTransitions` stream, at most `max_unacked` batches in flight
//!   (backpressure reaches the thread), reconnecting and resending unacked batches with their
//!   original sequence numbers;
//! - the **policy task**: `WatchPolicies`, every snapshot verified before the thread sees it;
//! - the **league task** (optional): `ReportResults` of finished episodes, never blocking the
//!   games (a full queue drops its oldest result);
//! - the **rater** (with a league, `rate`): plays the rating games the league's gate claims
//!   for it (challenger against champion, earlier champions and random) on the blocking pool
//!   and reports their returns; none of their steps reach the learner;
//! - the **opponent supply** (with a league): `AssignOpponents` ahead of time, so that each
//!   episode starts with the opponent the run's pool drew (a frozen snapshot, the scripted
//!   player, random actions, or self-play), snapshot weights fetched and verified beforehand.
//!
//! # Layout
//! - [`config`] — [`WorkerConfig`];
//! - [`stats`] — [`WorkerStats`] (live counters) and [`WorkerReport`];
//! - [`error`] — [`WorkerError`];
//! - [`health`] — [`WorkerHealth`]: liveness and readiness on a health port of its own;
//! - `stepper` — the stepping thread: a `spac_model::Collector` (the local loop's stepping path)
//!   played by a `spac_model::Behavior`, each step appended to a transition batch;
//! - `transport` — the transition stream with acks, resends and reconnects;
//! - `policies` — the policy watch;
//! - `results` — the drop-oldest result queue and the league task;
//! - `opponents` — the assignment queue and its supply task;
//! - `rater` — rating games for the league's gate;
//! - `session` — the process's session id and first sequence number (the dedup keys);
//! - `metrics` — [`WorkerStats`] copied into Prometheus at each scrape, episode summaries.

#![forbid(unsafe_code)]

pub mod config;
pub mod error;
pub mod health;
mod metrics;
mod opponents;
mod policies;
mod rater;
mod results;
mod session;
pub mod stats;
mod stepper;
mod transport;

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use spac_core::{PolicySnapshot, Side};
use spac_model::Behavior;
use spac_proto::v1::{self, learner_client::LearnerClient};
use spac_proto::{side_to_wire, snapshot_from_wire};
use spac_rpc::Channel;

pub use config::WorkerConfig;
pub use error::WorkerError;
pub use health::{WORKER_HEALTH, WorkerHealth};
pub use stats::{WorkerReport, WorkerStats};

use results::ResultQueue;
use stepper::{Links, Stepper, StepperParams};
use transport::{BATCH_QUEUE, Transport};

/// Runs a rollout worker until `shutdown` resolves or `cfg.env_steps` are played, then waits
/// (at most `cfg.flush_ms`) for in-flight batches and results to be acknowledged.
pub async fn run(
    cfg: WorkerConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<WorkerReport, WorkerError> {
    run_with_stats(cfg, Arc::new(WorkerStats::default()), shutdown).await
}

/// [`run`], counting into `stats` (which the caller may read while it runs).
pub async fn run_with_stats(
    cfg: WorkerConfig,
    stats: Arc<WorkerStats>,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<WorkerReport, WorkerError> {
    cfg.validate()?;
    // Resolving an outside environment's name asks its server (blocking I/O).
    let name = cfg.game.clone();
    let game = tokio::task::spawn_blocking(move || spac_env::GameDef::resolve(&name))
        .await
        .map_err(|e| WorkerError::Thread(format!("cannot resolve the game: {e}")))?
        .map_err(|e| WorkerError::Config(e.to_string()))?;
    let worker_id = cfg.resolved_worker_id();
    let seed = cfg.resolved_seed(&worker_id);
    tracing::info!(%worker_id, run_id = %cfg.run_id, game = %cfg.game, learner = %cfg.learner,
        envs = cfg.envs, seed, env_steps = cfg.env_steps, "rollout worker starting");
    tracing::debug!(config = ?cfg, "worker config");
    metrics::describe();
    let _metrics_hook = spac_rpc::metrics::on_scrape({
        let (stats, run_id) = (stats.clone(), cfg.run_id.clone());
        move || metrics::export(&stats, &run_id)
    });
    let mut shutdown = std::pin::pin!(shutdown);
    let started = tokio::select! {
        s = start(&cfg, &game) => s?,
        () = shutdown.as_mut() => {
            tracing::info!("shutdown before the worker had started");
            let mut report = stats.report();
            report.worker_id = worker_id;
            return Ok(report);
        }
    };
    let Started {
        client,
        status,
        batch_steps,
        behavior,
        snaps,
        learner_steps,
    } = started;
    for (v, s) in stats.versions.iter().zip(&snaps) {
        v.store(s.version.0, Ordering::Relaxed);
    }
    let highest = snaps[0].version.0.max(snaps[1].version.0);
    tracing::info!(
        %worker_id,
        algo = %status.algo,
        batch_steps,
        versions = ?[snaps[0].version.0, snaps[1].version.0],
        "connected to the learner"
    );

    let (batch_tx, batch_rx) = tokio::sync::mpsc::channel(BATCH_QUEUE);
    let (policy_tx, policy_rx) = std::sync::mpsc::channel();
    let queue = cfg
        .league
        .as_ref()
        .map(|_| Arc::new(ResultQueue::new(cfg.max_queued_results)));
    let stop = Arc::new(AtomicBool::new(false));
    // Opponent assignments (opponent pools): stocked before the first episodes start.
    let opponents = cfg
        .league
        .as_ref()
        .map(|_| Arc::new(opponents::OpponentQueue::new(cfg.envs)));
    let supply = match (&cfg.league, &opponents) {
        (Some(addr), Some(q)) => {
            let task = tokio::spawn(opponents::supply(
                addr.clone(),
                cfg.net.clone(),
                cfg.run_id.clone(),
                worker_id.clone(),
                q.clone(),
                stats.clone(),
            ));
            let first = async {
                while q.len() < cfg.envs && !q.is_closed() {
                    tokio::time::sleep(std::time::Duration::from_millis(5)).await;
                }
            };
            let wait = cfg
                .net
                .call_timeout()
                .min(std::time::Duration::from_secs(2));
            if tokio::time::timeout(wait, first).await.is_err() {
                tracing::warn!(
                    "no opponent assignments from the league yet; the first episodes are self-play"
                );
            }
            Some(task)
        }
        _ => None,
    };
    let params = StepperParams {
        run_id: cfg.run_id.clone(),
        worker_id: worker_id.clone(),
        envs: cfg.envs,
        batch_steps,
        seed,
        limit: cfg.env_steps,
        shaping: cfg.shaping,
        anneal_base: learner_steps,
        on_policy_wait: (status.segment_steps > 0)
            .then(|| std::time::Duration::from_millis(cfg.on_policy_wait_ms)),
    };
    // An outside environment's sessions open with blocking I/O: not on the runtime's threads.
    let g = game.clone();
    let stepper = tokio::task::spawn_blocking(move || Stepper::new(g, behavior, params))
        .await
        .map_err(|e| WorkerError::Thread(format!("cannot start: {e}")))??;
    let thread = stepper
        .spawn(Links {
            batches: batch_tx,
            policies: policy_rx,
            results: queue.clone(),
            stats: stats.clone(),
            stop: stop.clone(),
            opponents,
        })
        .map_err(|e| WorkerError::Thread(format!("cannot start: {e}")))?;

    let watch = tokio::spawn(policies::watch(
        client.clone(),
        cfg.run_id.clone(),
        highest,
        policy_tx,
        stats.clone(),
    ));
    let league = match (&cfg.league, &queue) {
        (Some(addr), Some(q)) => Some(tokio::spawn(results::report_results(
            addr.clone(),
            cfg.net.clone(),
            cfg.run_id.clone(),
            worker_id.clone(),
            q.clone(),
            stats.clone(),
        ))),
        _ => None,
    };

    // Rating games for the league's gate, beside the training loop (with sides that are not
    // mirror images, the league hands out paired games: each snapshot on its own side).
    let rater = match &cfg.league {
        Some(addr) if cfg.rate => Some(tokio::spawn(rater::rate(
            addr.clone(),
            cfg.net.clone(),
            cfg.run_id.clone(),
            worker_id.clone(),
            game.clone(),
            stats.clone(),
        ))),
        _ => None,
    };
    let transport = Transport::new(client, batch_rx, stop.clone(), stats.clone(), &cfg);
    let sent = transport.run(shutdown.as_mut()).await;
    // The transport (and with it the batch receiver) is gone: a blocked thread wakes up.
    stop.store(true, Ordering::Relaxed);
    watch.abort();
    if let Some(t) = supply {
        t.abort();
    }
    if let Some(t) = rater {
        t.abort();
    }
    if let (Some(task), Some(q)) = (league, &queue) {
        if !results::drained(q, cfg.flush()).await {
            // Counted as dropped: the league never got them.
            let left = q.outstanding();
            stats::WorkerStats::add(&stats.results_dropped, left as u64);
            tracing::warn!(
                results = left,
                flush_ms = cfg.flush_ms,
                "stopping with unreported results (the league did not take them within flush_ms)"
            );
        }
        task.abort();
    }
    let stepped = tokio::task::spawn_blocking(move || thread.join())
        .await
        .map_err(|e| WorkerError::Thread(e.to_string()))?
        .map_err(|_| WorkerError::Thread("the stepping thread panicked".into()))?;
    sent?;
    stepped?;
    let mut report = stats.report();
    report.worker_id = worker_id;
    report.batch_steps = batch_steps;
    tracing::info!(
        env_steps = report.env_steps,
        episodes = report.episodes,
        batches_acked = report.batches_acked,
        batches_rejected = report.batches_rejected,
        policy_updates = report.policy_updates,
        results_reported = report.results_reported,
        results_dropped = report.results_dropped,
        frozen_episodes = report.frozen_episodes,
        unassigned_episodes = report.unassigned_episodes,
        rating_games = report.rating_games,
        reconnects = report.reconnects,
        "rollout worker stopped"
    );
    tracing::debug!(report = ?report, "worker report");
    Ok(report)
}

/// What start-up learned from the learner.
struct Started {
    client: LearnerClient<Channel>,
    status: v1::LearnerStatus,
    batch_steps: usize,
    behavior: Behavior,
    snaps: [PolicySnapshot; 2],
    learner_steps: u64,
}

/// Connects to the learner, checks its status and builds the behaviour from its policies.
async fn start(cfg: &WorkerConfig, game: &spac_env::GameDef) -> Result<Started, WorkerError> {
    let channel = spac_rpc::connect_with_backoff(&cfg.learner, &cfg.net, cfg.give_up())
        .await
        .map_err(|source| WorkerError::Connect {
            addr: cfg.learner.clone(),
            source,
        })?;
    let mut client = LearnerClient::new(channel)
        .max_decoding_message_size(cfg.net.max_message_bytes)
        .max_encoding_message_size(cfg.net.max_message_bytes);

    let status = client
        .status(with_deadline(
            v1::LearnerStatusRequest {
                run_id: cfg.run_id.clone(),
            },
            cfg,
        ))
        .await
        .map_err(|s| WorkerError::learner("Status", s))?
        .into_inner();
    if status.game != game.name() {
        return Err(WorkerError::WrongGame {
            learner: status.game,
            worker: game.name().into(),
        });
    }
    let batch_steps = match status.segment_steps {
        0 => cfg.batch_steps,
        n => n as usize,
    };

    let (snaps, learner_steps) = initial_policies(&mut client, cfg).await?;
    let spec = game.spec().clone();
    let behavior = Behavior::new(
        &spec,
        [&snaps[0], &snaps[1]],
        cfg.noise.clone(),
        spac_env::derive_seed(cfg.seed, u64::MAX, 0),
    )
    .map_err(|e| WorkerError::BadPolicy(e.to_string()))?;
    if behavior.is_stochastic() != status.stochastic {
        return Err(WorkerError::BadPolicy(format!(
            "the learner's status says stochastic = {} but its policies are {}",
            status.stochastic,
            if behavior.is_stochastic() {
                "Gaussian"
            } else {
                "deterministic"
            }
        )));
    }
    Ok(Started {
        client,
        status,
        batch_steps,
        behavior,
        snaps,
        learner_steps,
    })
}

/// A unary request with the configured deadline.
fn with_deadline<T>(msg: T, cfg: &WorkerConfig) -> tonic::Request<T> {
    let mut req = tonic::Request::new(msg);
    req.set_timeout(cfg.net.call_timeout());
    req
}

/// Both sides' current policies, verified, and the learner env steps of the newer one.
async fn initial_policies(
    client: &mut LearnerClient<Channel>,
    cfg: &WorkerConfig,
) -> Result<([PolicySnapshot; 2], u64), WorkerError> {
    let mut out = Vec::with_capacity(2);
    let mut env_steps = 0;
    for side in Side::BOTH {
        let m = client
            .get_policy(with_deadline(
                v1::LearnerPolicyRequest {
                    run_id: cfg.run_id.clone(),
                    side: side_to_wire(side) as i32,
                    ..Default::default()
                },
                cfg,
            ))
            .await
            .map_err(|s| WorkerError::learner("GetPolicy", s))?
            .into_inner();
        let (got, snap) =
            snapshot_from_wire(&m).map_err(|e| WorkerError::BadPolicy(format!("{side}: {e}")))?;
        if got != side {
            return Err(WorkerError::BadPolicy(format!(
                "asked for {side}'s policy, got {got}'s"
            )));
        }
        env_steps = env_steps.max(m.env_steps);
        out.push(snap);
    }
    let [s0, s1]: [PolicySnapshot; 2] = out
        .try_into()
        .map_err(|_| WorkerError::BadPolicy("expected two policies".into()))?;
    Ok(([s0, s1], env_steps))
}
