//! `spac league`, `spac learner`, `spac worker`: each role alone, for multi-machine runs and for
//! the process tree `spac train` starts.
//!
//! Every role reads an optional TOML file (the role's config struct, every field optional),
//! applies command-line overrides, logs the resolved config, binds, prints one line
//! `listening on <addr>` on stdout (and writes the address to `--addr-file` if given), and runs
//! until Ctrl-C, SIGTERM or, with `--exit-on-stdin-eof`, until its standard input closes (how
//! `spac train` stops its children, and why they never outlive it).
//!
//! Security flags ([`SecurityArgs`](crate::cli::SecurityArgs)) override the role's `net.auth` and `net.tls` fields; token
//! values themselves come only from files or the `SPAC_WORKER_TOKEN` / `SPAC_ADMIN_TOKEN`
//! environment variables, never from the command line (visible in `ps`) or the logged config.

use std::future::Future;
use std::io::Write;
use std::net::SocketAddr;
use std::path::Path;
use std::pin::Pin;

use anyhow::Context;
use serde::de::DeserializeOwned;
use spac_lab::TrainConfig;

use crate::cli::{LeagueArgs, LearnerArgs, ServeArgs, WorkerArgs};

pub use spac_lab::train::{ROLE_ENV, log_config};

/// Reads a TOML config, or the default when there is no file.
pub fn load_config<T: DeserializeOwned + Default>(path: Option<&Path>) -> anyhow::Result<T> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config file {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("bad config file {}", path.display()))
}

/// A multi-threaded runtime with `threads` workers (CPU-heavy work has its own threads).
pub fn runtime(threads: usize) -> anyhow::Result<tokio::runtime::Runtime> {
    spac_rpc::runtime(threads).context("cannot start the async runtime")
}

/// Resolves on Ctrl-C, SIGTERM, or (if asked) end of standard input.
pub fn shutdown_signal(stdin_eof: bool) -> Pin<Box<dyn Future<Output = ()> + Send>> {
    Box::pin(async move {
        let stdin = async {
            if stdin_eof {
                // A detached thread, not `spawn_blocking`: the runtime would wait for it at exit.
                let (tx, rx) = tokio::sync::oneshot::channel::<()>();
                std::thread::spawn(move || {
                    let mut buf = [0u8; 256];
                    let mut stdin = std::io::stdin();
                    while matches!(std::io::Read::read(&mut stdin, &mut buf), Ok(n) if n > 0) {}
                    let _ = tx.send(());
                });
                let _ = rx.await;
            } else {
                std::future::pending::<()>().await;
            }
        };
        #[cfg(unix)]
        let term = async {
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(mut s) => {
                    s.recv().await;
                }
                Err(_) => std::future::pending::<()>().await,
            }
        };
        #[cfg(not(unix))]
        let term = std::future::pending::<()>();
        tokio::select! {
            _ = tokio::signal::ctrl_c() => tracing::info!("interrupted; shutting down"),
            _ = term => tracing::info!("terminated; shutting down"),
            _ = stdin => tracing::info!("standard input closed; shutting down"),
        }
    })
}

/// Binds `addr` and announces the bound address.
pub async fn bind(addr: SocketAddr, args: &ServeArgs) -> anyhow::Result<tokio::net::TcpListener> {
    let l = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("cannot listen on {addr}"))?;
    let bound = l.local_addr()?;
    if let Some(f) = &args.addr_file {
        spac_core::tensor_file::write_atomic(f, bound.to_string().as_bytes())
            .with_context(|| format!("cannot write {}", f.display()))?;
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "listening on {bound}")?;
    out.flush()?;
    Ok(l)
}

/// Runs the league until shut down.
pub fn league(a: LeagueArgs) -> anyhow::Result<()> {
    let mut cfg: spac_league::LeagueConfig = load_config(a.serve.config.as_deref())?;
    if let Some(db) = a.db {
        cfg.db = db;
    }
    a.serve.apply(&mut cfg.net);
    log_config("league", &cfg);
    let addr = a
        .serve
        .addr
        .unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 50050)));
    runtime(2)?.block_on(async move {
        a.serve.ops.metrics.start(&cfg.net, "league").await?;
        // The database first: a bad one is refused before an address is announced.
        let svc = spac_league::open(&cfg).await?;
        let l = bind(addr, &a.serve).await?;
        spac_league::serve_opened(l, cfg, svc, shutdown_signal(a.serve.exit_on_stdin_eof)).await?;
        Ok(())
    })
}

/// Runs the learner until shut down.
pub fn learner(a: LearnerArgs) -> anyhow::Result<()> {
    let mut cfg: spac_learner::LearnerConfig = match a.serve.config.as_deref() {
        Some(path) => load_config(Some(path))?,
        None => TrainConfig::role_defaults(a.game.as_deref())?.learner,
    };
    if let Some(v) = a.run_id {
        cfg.run_id = v;
    }
    if let Some(v) = a.game {
        cfg.game = v;
    }
    if let Some(v) = a.algo {
        cfg.algo = v;
    }
    if a.league.is_some() {
        cfg.league = a.league;
    }
    if a.checkpoint_dir.is_some() {
        cfg.checkpoint_dir = a.checkpoint_dir;
    }
    cfg.resume |= a.resume;
    if let Some(v) = a.seed {
        cfg.seed = v;
    }
    a.serve.apply(&mut cfg.net);
    crate::logging::set_context("", &cfg.run_id, "");
    if cfg.checkpoint_dir.is_none() && cfg.checkpoint_every > 0 {
        // The game preset checkpoints (spac train gives it a run directory); a learner started
        // with flags alone has nowhere to write them, and would fail every checkpoint_every.
        tracing::info!(
            "no --checkpoint-dir: checkpoints are off (pass --checkpoint-dir DIR to write them)"
        );
        cfg.checkpoint_every = 0;
    }
    log_config("learner", &cfg);
    // Refused before an address is announced (the learner checks again when it starts).
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("invalid learner config: {e}"))?;
    let addr = a
        .serve
        .addr
        .unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 50051)));
    runtime(2)?.block_on(async move {
        a.serve.ops.metrics.start(&cfg.net, "learner").await?;
        let l = bind(addr, &a.serve).await?;
        let r = spac_learner::serve(l, cfg, shutdown_signal(a.serve.exit_on_stdin_eof)).await?;
        tracing::info!(
            env_steps = r.env_steps,
            updates = r.updates,
            batches = r.batches,
            replacements = r.replacements,
            "learner stopped"
        );
        Ok(())
    })
}

/// Runs a rollout worker until its budget is played or it is shut down.
pub fn worker(a: WorkerArgs) -> anyhow::Result<()> {
    let mut cfg: spac_worker::WorkerConfig = match a.config.as_deref() {
        Some(path) => load_config(Some(path))?,
        None => TrainConfig::role_defaults(a.game.as_deref())?.worker,
    };
    if let Some(v) = a.learner {
        cfg.learner = v;
    }
    if a.league.is_some() {
        cfg.league = a.league;
    }
    if let Some(v) = a.run_id {
        cfg.run_id = v;
    }
    if let Some(v) = a.game {
        cfg.game = v;
    }
    if let Some(v) = a.envs {
        cfg.envs = v;
    }
    if let Some(v) = a.env_steps {
        cfg.env_steps = v;
    }
    if let Some(v) = a.seed {
        cfg.seed = v;
    }
    if let Some(v) = a.worker_id {
        cfg.worker_id = v;
    }
    cfg.seed_per_worker |= a.seed_per_worker;
    a.ops.apply(&mut cfg.net);
    a.security.apply(&mut cfg.net);
    // Resolved here, so that every log line (and the learner) sees the same id.
    cfg.worker_id = cfg.resolved_worker_id();
    crate::logging::set_context("", &cfg.run_id, &cfg.worker_id);
    log_config("worker", &cfg);
    runtime(1)?.block_on(async move {
        a.ops.metrics.start(&cfg.net, "worker").await?;
        let stats = std::sync::Arc::new(spac_worker::WorkerStats::default());
        let health = match cfg.net.health_addr {
            Some(addr) => {
                Some(spac_worker::WorkerHealth::start(addr, &cfg.net, stats.clone()).await?)
            }
            None => None,
        };
        let r = spac_worker::run_with_stats(cfg, stats, shutdown_signal(a.exit_on_stdin_eof)).await;
        if let Some(health) = health {
            health.stop().await;
        }
        let r = r?;
        tracing::info!(
            worker = %r.worker_id,
            env_steps = r.env_steps,
            episodes = r.episodes,
            batches = r.batches_acked,
            "worker stopped"
        );
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A learner config file cannot pick the critic against the algorithm's name: the file is
    /// refused, naming the field and the reason.
    #[test]
    fn a_learner_config_that_sets_the_critic_input_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("learner.toml");
        std::fs::write(
            &path,
            "algo = \"ddpg\"\n[model.ddpg]\ncritic_input = \"state-and-actions\"\n",
        )
        .unwrap();
        let err = load_config::<spac_learner::LearnerConfig>(Some(&path)).unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains("critic_input") && msg.contains("set by the algorithm"),
            "{msg}"
        );
        std::fs::write(&path, "algo = \"ddpg\"\n[model.ddpg]\nbatch_size = 64\n").unwrap();
        let cfg = load_config::<spac_learner::LearnerConfig>(Some(&path)).unwrap();
        assert_eq!(cfg.model.ddpg.batch_size, 64);
    }
}
