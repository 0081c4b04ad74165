//! `spac bench e2e`: the push preset's training run two ways, with the same DDPG configuration
//! and update-to-data ratio: the learning core's local loop ([`spac_model::selfplay::run`], no
//! gRPC), and a league, a learner and N rollout workers in this process talking over loopback
//! TCP ([`spac_lab::service::InProcess`], the same in-process service `spac experiment
//! --service` trains with).
//!
//! The local figure times the whole loop (acting, stepping, replay, updates on one thread). The
//! gRPC figure is timed from the first batch the learner ingests to the learner having ingested
//! every env step the workers play, from the learner's `Shared` counters polled every
//! millisecond. Checkpoints are off in both (the local loop has none).
//!
//! How much the training thread waited for data is read from the kernel's per-thread
//! scheduler statistics (`/proc/self/task/<tid>/schedstat`: time on a CPU, time runnable but
//! waiting for one): what is neither was spent blocked, and the training thread blocks only in
//! its queue's `blocking_recv` (batch 32 leaves the DDPG helper thread unused). The queue depth
//! is also sampled every millisecond (`queue_empty_pct`); an empty queue while a batch is being
//! trained on is not idleness, so that figure is an upper bound.
//!
//! [`transport`] is `spac bench transport`: one `StreamTransitions` stream to a server that only
//! decodes and acknowledges.

mod sampler;
mod threads;
pub mod transport;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Context;
use spac_env::GameKind;
use spac_model::ddpg::learner::DdpgLearner;
use spac_model::{DdpgConfig, SelfPlayConfig};

use sampler::{GROUPS, LEAGUE, sample};
use spac_lab::TrainConfig;
use spac_lab::service::InProcess;
use threads::{SchedStat, cpu_since, cpu_us_per, split};

/// What `spac bench e2e` runs.
#[derive(Debug, Clone, PartialEq)]
pub struct E2eParams {
    /// Environment steps over all workers (the local loop plays exactly this many).
    pub env_steps: u64,
    /// Rollout workers of the gRPC run.
    pub workers: usize,
    /// Environments per worker (the local loop steps `workers * envs` together).
    pub envs: usize,
    /// Seed of the networks and environments.
    pub seed: u64,
    /// gRPC run: serve `/metrics` and scrape it every this many ms (0: no metrics).
    pub scrape_ms: u64,
}

/// One `bench e2e mode=...` line.
#[derive(Debug, Clone, PartialEq)]
pub struct E2eFigures {
    /// `local` or `grpc`.
    pub mode: &'static str,
    /// Env steps counted in the timed window.
    pub env_steps: u64,
    /// Gradient steps (both sides) in the timed window.
    pub updates: u64,
    /// Length of the timed window, seconds.
    pub secs: f64,
    /// Share of the window the training thread was blocked (waiting for data), percent;
    /// `None` when the kernel's scheduler statistics are unavailable.
    pub learner_idle_pct: Option<f64>,
    /// Share of the window the training thread was runnable but had no CPU, percent.
    pub learner_runqueue_pct: Option<f64>,
    /// gRPC only: share of 1 ms samples that found the training queue empty, percent.
    pub queue_empty_pct: Option<f64>,
    /// CPU microseconds of the training thread per gradient step (the local loop's thread
    /// also acts and steps the games).
    pub learner_cpu_us_per_update: Option<f64>,
    /// gRPC only: CPU of other thread groups, percent of one core: `steppers` (the workers'
    /// stepping threads), `runtime` (the learner's and workers' async runtime: gRPC, policy
    /// watch, result reports), `league` (the league's runtime: SQLite, snapshots).
    pub others_cpu_pct: Vec<(&'static str, f64)>,
}

impl E2eFigures {
    /// Env steps per second.
    pub fn env_steps_per_s(&self) -> f64 {
        self.env_steps as f64 / self.secs.max(1e-9)
    }

    /// Gradient steps per second.
    pub fn updates_per_s(&self) -> f64 {
        self.updates as f64 / self.secs.max(1e-9)
    }

    /// The machine-readable line `bench e2e mode=<m> env_steps_per_s=<N> updates_per_s=<N> ...`.
    pub fn line(&self) -> String {
        let pct = |v: Option<f64>| v.map_or_else(|| "na".to_string(), |x| format!("{x:.1}"));
        let mut s = format!(
            "bench e2e mode={} env_steps_per_s={:.0} updates_per_s={:.0} env_steps={} updates={} secs={:.3} learner_idle_pct={} learner_runqueue_pct={} learner_cpu_us_per_update={}",
            self.mode,
            self.env_steps_per_s(),
            self.updates_per_s(),
            self.env_steps,
            self.updates,
            self.secs,
            pct(self.learner_idle_pct),
            pct(self.learner_runqueue_pct),
            pct(self.learner_cpu_us_per_update),
        );
        if self.mode == "grpc" {
            s.push_str(&format!(" queue_empty_pct={}", pct(self.queue_empty_pct)));
        }
        for (name, v) in &self.others_cpu_pct {
            s.push_str(&format!(" {name}_cpu_pct={v:.1}"));
        }
        s
    }
}

/// The `bench e2e summary ...` line: gRPC over local.
pub fn summary_line(local: &E2eFigures, grpc: &E2eFigures) -> String {
    format!(
        "bench e2e summary ratio_env_steps={:.3} ratio_updates={:.3}",
        grpc.env_steps_per_s() / local.env_steps_per_s().max(1e-9),
        grpc.updates_per_s() / local.updates_per_s().max(1e-9),
    )
}

/// Runs both modes and prints their lines and the summary.
pub fn e2e_command(p: &E2eParams) -> anyhow::Result<()> {
    anyhow::ensure!(p.workers >= 1, "--workers must be at least 1");
    anyhow::ensure!(p.envs >= 1, "--envs must be at least 1");
    anyhow::ensure!(p.env_steps >= 1, "--env-steps must be at least 1");
    let l = local(p)?;
    println!("{}", l.line());
    let g = grpc(p)?;
    println!("{}", g.line());
    println!("{}", summary_line(&l, &g));
    Ok(())
}

/// The push preset (`deploy/configs/paper/push.toml`), checked to be a DDPG-family run.
fn preset() -> anyhow::Result<(TrainConfig, GameKind, DdpgConfig)> {
    let cfg = TrainConfig::load("push")?;
    anyhow::ensure!(
        !cfg.algo.is_ppo(),
        "the push preset must be a DDPG-family run"
    );
    let game: GameKind = cfg
        .game
        .parse()
        .map_err(|e: spac_env::GameError| anyhow::anyhow!("{e}"))?;
    let mut ddpg = cfg.learner.model.ddpg.clone();
    ddpg.critic_input = cfg.algo.critic_input();
    Ok((cfg, game, ddpg))
}

/// The local loop: `workers * envs` environments on the calling thread, timed end to end.
pub fn local(p: &E2eParams) -> anyhow::Result<E2eFigures> {
    let (cfg, game, ddpg) = preset()?;
    let mut learner = DdpgLearner::new(&game.spec(), ddpg, p.seed)?;
    let sp = SelfPlayConfig {
        envs: p.workers * p.envs,
        env_steps: p.env_steps,
        replacement: cfg.learner.replacement.clone(),
        seed: p.seed,
        shaping: cfg.worker.shaping,
    };
    let me = SchedStat::of_this_thread();
    let t0 = Instant::now();
    let report = spac_model::selfplay::run(game, &mut learner, &sp, |_| {})?;
    let secs = t0.elapsed().as_secs_f64();
    let after = SchedStat::of_this_thread();
    let (idle, runq) = split(me, after, secs);
    Ok(E2eFigures {
        mode: "local",
        env_steps: report.env_steps,
        updates: report.updates,
        secs,
        learner_idle_pct: idle,
        learner_runqueue_pct: runq,
        queue_empty_pct: None,
        learner_cpu_us_per_update: cpu_us_per(me, after, report.updates),
        others_cpu_pct: Vec::new(),
    })
}

/// The gRPC run: league, learner and `workers` workers in this process over loopback TCP.
pub fn grpc(p: &E2eParams) -> anyhow::Result<E2eFigures> {
    let (cfg, _, ddpg) = preset()?;
    let dir = std::env::temp_dir().join(format!(
        "spac-bench-e2e-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0)
    ));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let league_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name(LEAGUE)
        .enable_all()
        .build()
        .context("cannot start the league's runtime")?;
    let rt = spac_rpc::runtime(2).context("cannot start the async runtime")?;
    let scraper = match p.scrape_ms {
        0 => None,
        ms => {
            let addr = rt.block_on(spac_rpc::metrics::start(
                std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
                "bench",
            ))?;
            Some(Scraper::start(addr, std::time::Duration::from_millis(ms)))
        }
    };
    let out = rt.block_on(grpc_run(p, cfg, ddpg, &dir, league_rt.handle()));
    if let Some(s) = scraper {
        println!("{}", s.finish());
    }
    drop(league_rt);
    let _ = std::fs::remove_dir_all(&dir);
    out
}

/// A thread scraping `/metrics` at a fixed interval, as Prometheus would (only faster).
struct Scraper {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<(Vec<f64>, usize)>,
}

impl Scraper {
    fn start(addr: std::net::SocketAddr, every: std::time::Duration) -> Scraper {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            use std::io::{Read, Write};
            let (mut ms, mut bytes) = (Vec::new(), 0);
            while !flag.load(Ordering::Relaxed) {
                let t0 = Instant::now();
                let mut body = Vec::new();
                let got = std::net::TcpStream::connect(addr).and_then(|mut s| {
                    s.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\nconnection: close\r\n\r\n")?;
                    s.read_to_end(&mut body)
                });
                if got.is_ok() {
                    ms.push(t0.elapsed().as_secs_f64() * 1e3);
                    bytes = body.len();
                }
                std::thread::sleep(every.saturating_sub(t0.elapsed()));
            }
            (ms, bytes)
        });
        Scraper { stop, thread }
    }

    /// The `bench e2e metrics ...` line.
    fn finish(self) -> String {
        self.stop.store(true, Ordering::Relaxed);
        let (mut ms, bytes) = self.thread.join().unwrap_or_default();
        ms.sort_by(f64::total_cmp);
        let q = |f: f64| {
            ms.get(((ms.len() as f64 - 1.0) * f).round() as usize)
                .copied()
        };
        let fmt = |v: Option<f64>| v.map_or_else(|| "na".into(), |x| format!("{x:.2}"));
        format!(
            "bench e2e metrics scrapes={} scrape_ms_p50={} scrape_ms_p99={} bytes={bytes}",
            ms.len(),
            fmt(q(0.5)),
            fmt(q(0.99))
        )
    }
}

async fn grpc_run(
    p: &E2eParams,
    cfg: TrainConfig,
    ddpg: DdpgConfig,
    dir: &std::path::Path,
    league_rt: &tokio::runtime::Handle,
) -> anyhow::Result<E2eFigures> {
    let mut run = TrainConfig {
        run_id: "bench-e2e".into(),
        seed: p.seed,
        workers: p.workers,
        env_steps: p.env_steps,
        ..cfg
    };
    run.learner.model.ddpg = ddpg;
    run.learner.checkpoint_dir = None;
    run.learner.checkpoint_every = 0;
    run.learner.resume = false;
    run.worker.envs = p.envs;
    let mut svc = InProcess::start(&run, &dir.join("league.db"), league_rt).await?;
    let rows = (p.envs * run.worker.batch_steps.max(1)) as u64;
    // Batches are never cut short: each worker plays whole batches up to its share.
    let expected: u64 = svc.shares().iter().map(|s| s.div_ceil(rows) * rows).sum();
    let shared = svc.shared().clone();
    let abort = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (shared, abort) = (shared.clone(), abort.clone());
        std::thread::Builder::new()
            .name("bench-sampler".into())
            .spawn(move || sample(&shared, expected, &abort))?
    };
    svc.spawn_workers();
    let played = svc.join_workers().await;
    abort.store(true, Ordering::Relaxed);
    let sampled = tokio::task::spawn_blocking(move || sampler.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the sampler panicked"))?;
    let stopped = svc.stop().await;
    played?;
    stopped?;
    let (Some(first), Some(last)) = (sampled.first, sampled.last) else {
        anyhow::bail!(
            "the learner ingested {} of {expected} env steps",
            shared.counters.env_steps.load(Ordering::Relaxed)
        );
    };
    let secs = last.0.duration_since(first.0).as_secs_f64();
    let (idle, runq) = split(sampled.sched.0, sampled.sched.1, secs);
    let others_cpu_pct = GROUPS
        .iter()
        .zip(&sampled.others)
        .map(|((name, _), (a, b))| (*name, cpu_since(a, b) / secs.max(1e-9) * 100.0))
        .collect();
    Ok(E2eFigures {
        mode: "grpc",
        env_steps: last.1 - first.1,
        updates: last.2 - first.2,
        secs,
        learner_idle_pct: idle,
        learner_runqueue_pct: runq,
        queue_empty_pct: Some(sampled.empty as f64 * 100.0 / sampled.samples.max(1) as f64),
        learner_cpu_us_per_update: cpu_us_per(sampled.sched.0, sampled.sched.1, last.2 - first.2),
        others_cpu_pct,
    })
}
