//! # spac-learner: the learner role
//!
//! Holds both sides' actors and comprehensive critics (a [`spac_model::Trainer`]), ingests
//! transition batches from any number of rollout workers over gRPC, trains on a dedicated
//! thread, publishes policy versions (`WatchPolicies`), applies the replacements the league
//! announces, and writes checkpoints.
//!
//! Data path: worker → `StreamTransitions` → decode into a [`spac_core::Transitions`] batch and
//! validate (shape, finiteness, rewards, run: the one validation) → bounded queue → training
//! thread (dedup by worker id and sequence number, policy version check) →
//! [`spac_model::Trainer::ingest`] → ack. Every rejection has a status code
//! (INVALID_ARGUMENT, FAILED_PRECONDITION for stale versions, RESOURCE_EXHAUSTED when
//! dropping, NOT_FOUND for another run, INTERNAL when training on a valid batch failed) and a
//! counter in `Status` or in `spac_learner_batches_rejected_total{reason}`.
//!
//! On-policy data (PPO family): a batch must be one complete rollout; it is trained on if its
//! policy versions are at most [`LearnerConfig::max_version_lag`] publications old (PPO's ratio
//! uses the recorded log-probabilities, so that is a valid, slightly off-policy sample) and
//! rejected as stale otherwise. The learner publishes after every PPO update.
//!
//! With bearer tokens configured (`net.auth`, see `spac_rpc::auth`) every learner call accepts
//! the worker or the admin token (the learner has no admin-only method); refusals are counted in
//! `Status.auth_refused`. Its league client sends the admin token (it registers the run and
//! publishes policies).
//!
//! # Layout
//! - [`config`]: the role's configuration, [`LearnerConfig`];
//! - [`service`]: the gRPC handlers; [`shared`]: counters and the current policies;
//! - `work`: what the training thread is asked to do (one bounded queue);
//! - `train`: the training thread (on-policy gathering and evaluation during training in its
//!   submodules); [`checkpoint`]: atomic, verified checkpoint directories
//!   (crash-tested at every stage through the test-only `failpoints` feature);
//! - `league`: registering the run, publishing snapshots, following replacements;
//! - `metrics`: the counters copied into Prometheus at each scrape, the version-lag summary.

pub mod checkpoint;
pub mod config;
mod error;
mod league;
mod metrics;
mod oversized;
pub mod service;
mod sessions;
pub mod shared;
mod train;
mod work;

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use spac_env::GameDef;
use spac_proto::v1::learner_server::LearnerServer;
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};

pub use checkpoint::LearnerState;
pub use config::LearnerConfig;
pub use error::LearnerError;
pub use shared::{Board, Counters, Shared};

use train::TrainLoop;
use work::Work;

/// What a finished learner did.
#[derive(Debug, Clone, Default)]
pub struct LearnerReport {
    /// Environment steps ingested over the run.
    pub env_steps: u64,
    /// Gradient steps (both sides).
    pub updates: u64,
    /// Batches ingested.
    pub batches: u64,
    /// Replacements applied.
    pub replacements: u64,
    /// Name of the checkpoint it resumed from.
    pub resumed_from: Option<String>,
}

/// Serves the learner on `listener` until `shutdown` resolves, then ends open streams, writes
/// a final checkpoint (when a checkpoint directory is configured) and returns.
pub async fn serve(
    listener: TcpListener,
    cfg: LearnerConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<LearnerReport, LearnerError> {
    serve_with(listener, cfg, shutdown, |_| {}).await
}

/// [`serve`], handing the shared state (counters, policies) to `on_start` once training runs.
pub async fn serve_with(
    listener: TcpListener,
    cfg: LearnerConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_start: impl FnOnce(Arc<Shared>),
) -> Result<LearnerReport, LearnerError> {
    if cfg.run_id.is_empty() {
        return Err(LearnerError::Config("run_id must not be empty".into()));
    }
    cfg.validate().map_err(LearnerError::Config)?;
    // Resolving an outside environment's name asks its server (blocking I/O).
    let name = cfg.game.clone();
    let game = tokio::task::spawn_blocking(move || GameDef::resolve(&name))
        .await
        .map_err(|e| LearnerError::Config(format!("cannot resolve the game: {e}")))?
        .map_err(|e| LearnerError::Config(e.to_string()))?;
    if !game.mirrored() && cfg.replacement.enabled {
        tracing::info!(
            game = %game,
            "the sides of this game are not mirror images: no replacement of the loser by a \
             copy of the winner (train against the other side's snapshots with an opponent pool)"
        );
    }
    let spec = game.spec().clone();
    let mut trainer = spac_model::new_trainer(cfg.algo, &spec, &cfg.model, cfg.seed)?;
    let mut state = LearnerState {
        run_id: cfg.run_id.clone(),
        game: spec.name.to_string(),
        algo: cfg.algo.name().to_string(),
        env_steps: 0,
        next_version: 1,
        applied_replacement: 0,
        updates: [0, 0],
    };
    let mut resumed_from = None;
    if cfg.resume {
        let Some(dir) = &cfg.checkpoint_dir else {
            return Err(LearnerError::Config("resume needs a checkpoint_dir".into()));
        };
        match checkpoint::resume(dir, trainer.as_mut())? {
            Some((name, s)) => {
                if s.run_id != cfg.run_id {
                    return Err(LearnerError::Config(format!(
                        "checkpoint {name} belongs to run `{}`, not `{}`",
                        s.run_id, cfg.run_id
                    )));
                }
                tracing::info!(%name, env_steps = s.env_steps, "resumed");
                state = s;
                resumed_from = Some(name);
            }
            None => tracing::warn!(dir = %dir.display(), "no valid checkpoint; starting afresh"),
        }
    }
    let (closing_tx, closing) = watch::channel(false);
    let (work_tx, work_rx) = mpsc::channel::<Work>(cfg.queue_batches.max(1));
    let mut to_league = None;
    let mut initial_client = None;
    let mut announce_task = None;
    let mut league_tasks = Vec::new();
    if let Some(addr) = &cfg.league {
        let (client, latest) = league::register(&cfg, &game, addr, Duration::from_secs(30)).await?;
        // Versions stay unique across restarts: start above anything the league stores.
        state.next_version = state.next_version.max(latest + 1);
        let (tx, rx) = mpsc::channel(64);
        let announce = Arc::new(league::Announcer::default());
        to_league = Some(league::ToLeague {
            snapshots: tx,
            announce: announce.clone(),
        });
        initial_client = Some(client.clone());
        announce_task = Some((client.clone(), announce));
        league_tasks.push(tokio::spawn(league::publish_loop(
            client.clone(),
            cfg.net.clone(),
            rx,
        )));
        league_tasks.push(tokio::spawn(league::watch_loop(
            client,
            cfg.clone(),
            state.applied_replacement,
            work_tx.clone(),
            closing.clone(),
        )));
    }
    let shared = Arc::new(Shared::new(
        cfg.run_id.clone(),
        spec.clone(),
        cfg.algo,
        trainer.segment_steps(),
    ));
    shared
        .counters
        .env_steps
        .store(state.env_steps, std::sync::atomic::Ordering::Relaxed);
    shared.counters.updates.store(
        state.updates[0] + state.updates[1],
        std::sync::atomic::Ordering::Relaxed,
    );
    crate::metrics::describe();
    let _metrics_hook = spac_rpc::metrics::on_scrape({
        let s = shared.clone();
        move || crate::metrics::export(&s)
    });
    if let Some((client, announce)) = announce_task {
        league_tasks.push(tokio::spawn(league::announce_loop(
            client,
            cfg.net.clone(),
            cfg.run_id.clone(),
            announce,
            shared.clone(),
        )));
    }
    let mut train = TrainLoop::new(
        trainer,
        shared.clone(),
        cfg.clone(),
        game.clone(),
        state,
        to_league,
    );
    train.publish(true)?;
    if let Some(client) = &initial_client {
        // The first versions are stored before any worker can play with them, so every
        // result the league records refers to a snapshot it has.
        let board = shared.board();
        league::publish_now(client.clone(), &cfg.net, &board.snapshots).await;
    }
    let rt = tokio::runtime::Handle::current();
    // Fires when the training thread ends for any reason, a panic included: the learner then
    // stops serving instead of accepting batches nobody trains on.
    let (ended_tx, ended_rx) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::Builder::new()
        .name("spac-train".into())
        .spawn(move || {
            let _ended = ended_tx;
            train.run(work_rx, rt)
        })
        .map_err(|e| LearnerError::Config(format!("cannot start the training thread: {e}")))?;

    let cfg = Arc::new(cfg);
    let svc = service::LearnerService::new(shared.clone(), cfg.clone(), work_tx.clone(), closing);
    // The learner has no admin-only method: any valid token may stream, watch and read.
    let access = spac_rpc::Access {
        admin_methods: &[],
        refusals: shared.counters.auth_refused.clone(),
    };
    let mut builder = spac_rpc::secure_server(&cfg.net, access)?;
    let (reporter, router) = spac_rpc::standard_router(&mut builder, "spac.v1.Learner")?;
    spac_rpc::set_status(
        &reporter,
        "spac.v1.Learner",
        spac_rpc::ServingStatus::Serving,
    )
    .await;
    let router = router.add_service(oversized::CountOversized {
        inner: LearnerServer::new(svc)
            .max_decoding_message_size(cfg.net.max_message_bytes)
            .max_encoding_message_size(cfg.net.max_message_bytes),
        shared: shared.clone(),
    });
    on_start(shared.clone());
    let status = reporter.clone();
    let stop = async move {
        tokio::select! {
            _ = shutdown => {}
            _ = ended_rx => tracing::error!("the training thread ended; shutting down"),
        }
        // tonic waits for open streams: end the health watches, then ours.
        spac_rpc::stop_serving(&status, "spac.v1.Learner").await;
        let _ = closing_tx.send(true);
    };
    let served = spac_rpc::serve(router, listener, &cfg.net, &reporter, stop).await;
    for t in league_tasks {
        t.abort();
    }
    let _ = work_tx.send(Work::Stop).await;
    drop(work_tx);
    let joined = tokio::task::spawn_blocking(move || thread.join()).await;
    if !matches!(joined, Ok(Ok(()))) {
        return Err(LearnerError::Config(
            "the training thread panicked (see the log above)".into(),
        ));
    }
    served?;
    let c = &shared.counters;
    use std::sync::atomic::Ordering::Relaxed;
    Ok(LearnerReport {
        env_steps: c.env_steps.load(Relaxed),
        updates: c.updates.load(Relaxed),
        batches: c.accepted.load(Relaxed),
        replacements: c.replacements.load(Relaxed),
        resumed_from,
    })
}
