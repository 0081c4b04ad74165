//! The whole service in this process: a league, a learner and rollout workers, talking gRPC
//! over loopback TCP exactly as separate processes would (the library `serve` and `run`
//! functions of the role crates, not child processes). `spac bench e2e` times it and
//! `spac experiment --service` trains the figures' runs with it.
//!
//! [`InProcess::start`] serves the league (on a runtime of its own, so that its CPU time is
//! its own, as in its own process) and the learner; [`InProcess::spawn_workers`] starts the
//! workers, which play [`TrainConfig::env_steps`] between them; [`InProcess::join_workers`]
//! waits for them (a worker returns once the learner has acknowledged its last batch) and
//! [`InProcess::stop`] shuts the learner and the league down. The learner's [`Shared`] board
//! (counters, the current policies) is readable all along.

use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use spac_env::GameKind;
use spac_learner::{LearnerReport, Shared};
use spac_worker::{WorkerReport, WorkerStats};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::TrainConfig;

type Task<T> = JoinHandle<anyhow::Result<T>>;

/// A league, a learner and (once spawned) workers serving one run in this process.
pub struct InProcess {
    cfg: TrainConfig,
    game: GameKind,
    league_addr: String,
    learner_addr: String,
    shared: Arc<Shared>,
    stop: watch::Sender<bool>,
    league: Task<()>,
    learner: Task<LearnerReport>,
    workers: Vec<Task<WorkerReport>>,
    stats: Vec<Arc<WorkerStats>>,
}

/// A future that resolves once `stop` says so (or its sender is gone).
fn stopped(stop: &watch::Sender<bool>) -> impl std::future::Future<Output = ()> + Send + 'static {
    let mut rx = stop.subscribe();
    async move {
        let _ = rx.wait_for(|s| *s).await;
    }
}

impl InProcess {
    /// Serves the league (its database at `db`, on `league_rt`) and the learner (on the
    /// calling runtime) for `cfg`'s run. The run-wide fields of `cfg` (run id, game,
    /// algorithm, seed, addresses) are copied into the roles' configs, as `spac train` does;
    /// the learner's checkpoints and evaluation are whatever `cfg.learner` says.
    pub async fn start(
        cfg: &TrainConfig,
        db: &Path,
        league_rt: &tokio::runtime::Handle,
    ) -> anyhow::Result<InProcess> {
        let game: GameKind = cfg
            .game
            .parse()
            .map_err(|e: spac_env::GameError| anyhow::anyhow!("{e}"))?;
        anyhow::ensure!(!cfg.run_id.is_empty(), "the run needs an id");
        anyhow::ensure!(cfg.workers >= 1, "workers must be at least 1");
        anyhow::ensure!(cfg.env_steps >= 1, "env_steps must be at least 1");
        let (stop, _) = watch::channel(false);
        let league_cfg = spac_league::LeagueConfig {
            db: db.to_path_buf(),
            ..cfg.league.clone()
        };
        let (addr_tx, addr_rx) = tokio::sync::oneshot::channel();
        let league_stop = stopped(&stop);
        let league = league_rt.spawn(async move {
            let l = TcpListener::bind("127.0.0.1:0").await?;
            let _ = addr_tx.send(l.local_addr()?);
            spac_league::serve(l, league_cfg, league_stop).await?;
            anyhow::Ok(())
        });
        let league_addr = match addr_rx.await {
            Ok(a) => a.to_string(),
            Err(_) => {
                return Err(match league.await {
                    Ok(Err(e)) => e.context("the league did not start"),
                    _ => anyhow::anyhow!("the league did not start"),
                });
            }
        };

        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let learner_addr = listener.local_addr()?.to_string();
        let lcfg = spac_learner::LearnerConfig {
            run_id: cfg.run_id.clone(),
            game: cfg.game.clone(),
            algo: cfg.algo,
            seed: cfg.seed,
            league: Some(league_addr.clone()),
            ..cfg.learner.clone()
        };
        let (shared_tx, shared_rx) = tokio::sync::oneshot::channel();
        let learner = tokio::spawn({
            let stop = stopped(&stop);
            async move {
                let report = spac_learner::serve_with(listener, lcfg, stop, move |s| {
                    let _ = shared_tx.send(s);
                })
                .await?;
                anyhow::Ok(report)
            }
        });
        let shared = match shared_rx.await {
            Ok(s) => s,
            Err(_) => {
                let _ = stop.send(true);
                let e = match learner.await {
                    Ok(Err(e)) => e,
                    _ => anyhow::anyhow!("the learner stopped before serving"),
                };
                let _ = league.await;
                return Err(e.context("the learner did not start"));
            }
        };
        Ok(InProcess {
            cfg: cfg.clone(),
            game,
            league_addr,
            learner_addr,
            shared,
            stop,
            league,
            learner,
            workers: Vec::new(),
            stats: Vec::new(),
        })
    }

    /// The learner's counters and current policies.
    pub fn shared(&self) -> &Arc<Shared> {
        &self.shared
    }

    /// The league's address (`host:port`).
    pub fn league_addr(&self) -> &str {
        &self.league_addr
    }

    /// The learner's address (`host:port`).
    pub fn learner_addr(&self) -> &str {
        &self.learner_addr
    }

    /// Each worker's share of the run's env steps (at least 1 each), as `spac train` splits
    /// them.
    pub fn shares(&self) -> Vec<u64> {
        let (total, n) = (self.cfg.env_steps, self.cfg.workers as u64);
        (0..n)
            .map(|i| (total / n + u64::from(i < total % n)).max(1))
            .collect()
    }

    /// Starts `cfg.workers` workers: worker `i` is `<run>-worker-<i>`, plays its
    /// [`shares`](Self::shares) entry with seed `cfg.seed + 1 + i` and the DDPG
    /// configuration's noise (as under `spac train`), and reports its episodes to the league.
    pub fn spawn_workers(&mut self) {
        for (i, share) in self.shares().into_iter().enumerate() {
            let w = spac_worker::WorkerConfig {
                run_id: self.cfg.run_id.clone(),
                worker_id: format!("{}-worker-{i}", self.cfg.run_id),
                game: self.game.name().into(),
                learner: self.learner_addr.clone(),
                league: Some(self.league_addr.clone()),
                seed: self.cfg.seed.wrapping_add(1 + i as u64),
                env_steps: share,
                noise: self.cfg.learner.model.ddpg.noise.clone(),
                ..self.cfg.worker.clone()
            };
            let stats = Arc::new(WorkerStats::default());
            self.stats.push(stats.clone());
            let stop = stopped(&self.stop);
            self.workers.push(tokio::spawn(async move {
                Ok(spac_worker::run_with_stats(w, stats, stop).await?)
            }));
        }
    }

    /// The spawned workers' live counters, in spawn order.
    pub fn worker_stats(&self) -> &[Arc<WorkerStats>] {
        &self.stats
    }

    /// Whether every spawned worker has returned.
    pub fn workers_finished(&self) -> bool {
        self.workers.iter().all(|w| w.is_finished())
    }

    /// Waits for every spawned worker; the first failure is returned (after all have ended).
    pub async fn join_workers(&mut self) -> anyhow::Result<Vec<WorkerReport>> {
        let (mut reports, mut failed) = (Vec::new(), None);
        for (i, w) in self.workers.drain(..).enumerate() {
            match w.await {
                Ok(Ok(r)) => reports.push(r),
                Ok(Err(e)) => failed = failed.or(Some(e.context(format!("worker {i} failed")))),
                Err(e) => failed = failed.or(Some(anyhow::anyhow!("worker {i} panicked: {e}"))),
            }
        }
        match failed {
            Some(e) => {
                let _ = self.stop.send(true);
                Err(e)
            }
            None => Ok(reports),
        }
    }

    /// Stops everything (workers still playing included) and returns the learner's report.
    pub async fn stop(self) -> anyhow::Result<LearnerReport> {
        let _ = self.stop.send(true);
        for w in self.workers {
            let _ = w.await;
        }
        let learned = self.learner.await;
        let league = self.league.await;
        let report = learned
            .context("the learner panicked")?
            .context("the learner failed")?;
        league
            .context("the league panicked")?
            .context("the league failed")?;
        Ok(report)
    }
}
