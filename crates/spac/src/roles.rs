//! `spac league`, `spac learner`, `spac worker`: each role alone, for multi-machine runs and for
//! the process tree `spac train` starts.
//!
//! Every role reads an optional TOML file (the role's config struct, every field optional),
//! applies command-line overrides, logs the resolved config, binds, prints one line
//! `listening on <addr>` on stdout (and writes the address to `--addr-file` if given), and runs
//! until Ctrl-C, SIGTERM or, with `--exit-on-stdin-eof`, until its standard input closes (how
//! `spac train` stops its children, and why they never outlive it).
//!
//! Security flags ([`SecurityArgs`]) override the role's `net.auth` and `net.tls` fields; token
//! values themselves come only from files or the `SPAC_WORKER_TOKEN` / `SPAC_ADMIN_TOKEN`
//! environment variables, never from the command line (visible in `ps`) or the logged config.

use std::future::Future;
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::pin::Pin;

use anyhow::Context;
use serde::de::DeserializeOwned;

/// Environment variables the role subcommands read in place of flags (besides
/// `SPAC_WORKER_TOKEN`/`SPAC_ADMIN_TOKEN` for tokens and `SPAC_LOG`/`SPAC_LOG_FORMAT` for logs).
pub const ROLE_ENV: [&str; 12] = [
    "SPAC_CONFIG",
    "SPAC_ADDR",
    "SPAC_HEALTH_ADDR",
    "SPAC_METRICS_ADDR",
    "SPAC_DB",
    "SPAC_RUN_ID",
    "SPAC_LEARNER",
    "SPAC_LEAGUE",
    "SPAC_CHECKPOINT_DIR",
    "SPAC_SEED",
    "SPAC_WORKER_ID",
    "SPAC_SEED_PER_WORKER",
];

/// The network settings of the client commands (`spac league standings|watch|history|runs|
/// tournament`, `league://` policies): defaults, tokens from `SPAC_WORKER_TOKEN` /
/// `SPAC_ADMIN_TOKEN`, and TLS when `SPAC_TLS_CA` names a CA file (`SPAC_TLS_DOMAIN`: the name
/// the server certificate must carry, default the address's host).
pub fn client_net() -> spac_rpc::NetConfig {
    let mut net = spac_rpc::NetConfig::default();
    net.tls.ca = std::env::var_os("SPAC_TLS_CA")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from);
    net.tls.domain = std::env::var("SPAC_TLS_DOMAIN")
        .ok()
        .filter(|v| !v.is_empty());
    net
}

/// Token and TLS files (every role; each overrides the config's `net.auth` / `net.tls` field).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SecurityArgs {
    /// File holding the worker token (default: the SPAC_WORKER_TOKEN environment variable).
    #[arg(long)]
    pub worker_token_file: Option<PathBuf>,
    /// File holding the admin token (default: the SPAC_ADMIN_TOKEN environment variable).
    #[arg(long)]
    pub admin_token_file: Option<PathBuf>,
    /// Servers: TLS certificate chain (PEM); needs --tls-key.
    #[arg(long)]
    pub tls_cert: Option<PathBuf>,
    /// Servers: TLS private key (PEM).
    #[arg(long)]
    pub tls_key: Option<PathBuf>,
    /// Clients: CA certificate (PEM) servers are verified against; connections then use TLS.
    #[arg(long)]
    pub tls_ca: Option<PathBuf>,
    /// Clients: name the server certificates must carry (default: the host of the address).
    #[arg(long)]
    pub tls_domain: Option<String>,
}

impl SecurityArgs {
    /// Applies the flags given to `net`.
    pub fn apply(&self, net: &mut spac_rpc::NetConfig) {
        let set = |dst: &mut Option<PathBuf>, src: &Option<PathBuf>| {
            if src.is_some() {
                dst.clone_from(src);
            }
        };
        set(&mut net.auth.worker_token_file, &self.worker_token_file);
        set(&mut net.auth.admin_token_file, &self.admin_token_file);
        set(&mut net.tls.cert, &self.tls_cert);
        set(&mut net.tls.key, &self.tls_key);
        set(&mut net.tls.ca, &self.tls_ca);
        if self.tls_domain.is_some() {
            net.tls.domain.clone_from(&self.tls_domain);
        }
    }
}

/// Health and metrics ports (every role; they override the config's `net.health_addr` and
/// `net.metrics_addr`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct OpsArgs {
    /// Also serve gRPC health here, plaintext and without a token (Kubernetes probes; a worker
    /// is `SERVING` while it runs, and its service `spac.worker` while it streams to the learner).
    #[arg(long, env = "SPAC_HEALTH_ADDR")]
    pub health_addr: Option<SocketAddr>,
    /// Write the bound health address to this file.
    #[arg(long)]
    pub health_addr_file: Option<PathBuf>,
    /// Prometheus metrics.
    #[command(flatten)]
    pub metrics: MetricsArgs,
}

impl OpsArgs {
    /// Applies the health and metrics flags to `net`.
    pub fn apply(&self, net: &mut spac_rpc::NetConfig) {
        if self.health_addr.is_some() {
            net.health_addr = self.health_addr;
        }
        if self.health_addr_file.is_some() {
            net.health_addr_file.clone_from(&self.health_addr_file);
        }
        self.metrics.apply(net);
    }
}

/// Prometheus metrics flags.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct MetricsArgs {
    /// Serve Prometheus metrics over HTTP here (`GET /metrics`; port 0: any free port).
    #[arg(long, env = "SPAC_METRICS_ADDR")]
    pub metrics_addr: Option<SocketAddr>,
    /// Write the bound metrics address to this file.
    #[arg(long)]
    pub metrics_addr_file: Option<PathBuf>,
}

impl MetricsArgs {
    /// Applies the flag to `net`.
    pub fn apply(&self, net: &mut spac_rpc::NetConfig) {
        if self.metrics_addr.is_some() {
            net.metrics_addr = self.metrics_addr;
        }
    }

    /// Starts the metrics endpoint of `role` if `net.metrics_addr` is set (on the current
    /// runtime) and writes its address to `--metrics-addr-file`.
    pub async fn start(&self, net: &spac_rpc::NetConfig, role: &str) -> anyhow::Result<()> {
        let Some(addr) = net.metrics_addr else {
            return Ok(());
        };
        let bound = spac_rpc::metrics::start(addr, role).await?;
        if let Some(f) = &self.metrics_addr_file {
            spac_rpc::write_addr_file(f, bound)
                .with_context(|| format!("cannot write {}", f.display()))?;
        }
        Ok(())
    }
}

/// Arguments every serving role takes.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// TOML configuration file (every field optional; see the README).
    #[arg(long, env = "SPAC_CONFIG")]
    pub config: Option<PathBuf>,
    /// Address to listen on (port 0: any free port, printed on stdout).
    #[arg(long, env = "SPAC_ADDR")]
    pub addr: Option<SocketAddr>,
    /// Write the bound address to this file.
    #[arg(long)]
    pub addr_file: Option<PathBuf>,
    /// Shut down gracefully when standard input closes.
    #[arg(long, hide = true)]
    pub exit_on_stdin_eof: bool,
    /// Health and metrics ports.
    #[command(flatten)]
    pub ops: OpsArgs,
    /// Tokens and TLS.
    #[command(flatten)]
    pub security: SecurityArgs,
}

impl ServeArgs {
    /// Applies the health and metrics addresses and the security flags to `net`.
    pub fn apply(&self, net: &mut spac_rpc::NetConfig) {
        self.ops.apply(net);
        self.security.apply(net);
    }
}

/// Reads a TOML config, or the default when there is no file.
pub fn load_config<T: DeserializeOwned + Default>(path: Option<&Path>) -> anyhow::Result<T> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config file {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("bad config file {}", path.display()))
}

/// Without a config file a role starts from its game's `spac train` preset (the same
/// hyper-parameters `spac train --game G` uses: one source of per-game defaults), with the
/// preset's game and algorithm filled in; `push` when no game is named.
fn preset_of(game: Option<&str>) -> anyhow::Result<crate::train::TrainConfig> {
    let game = game.unwrap_or("push");
    let mut p = crate::train::TrainConfig::for_game(game)?;
    p.learner.game = p.game.clone();
    p.learner.algo = p.algo;
    p.worker.game = p
        .game
        .parse()
        .map_err(|e: spac_env::GameError| anyhow::anyhow!("{e}"))?;
    Ok(p)
}

/// A multi-threaded runtime with `threads` workers (CPU-heavy work has its own threads).
pub fn runtime(threads: usize) -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads.max(1))
        .enable_all()
        .build()
        .context("cannot start the async runtime")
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

/// Logs a resolved config: one line at INFO, the full TOML at DEBUG (`SPAC_LOG=debug`); under
/// `spac train` every role's file is also saved in the run directory.
pub fn log_config<T: serde::Serialize>(role: &str, cfg: &T) {
    tracing::info!(role, "config resolved (SPAC_LOG=debug prints it in full)");
    match toml::to_string(cfg) {
        Ok(t) => tracing::debug!(role, "resolved config:\n{t}"),
        Err(e) => tracing::warn!(role, error = %e, "cannot print the config"),
    }
}

/// Overrides of `spac league`.
#[derive(Debug, Clone, clap::Args)]
pub struct LeagueArgs {
    /// Common serving arguments.
    #[command(flatten)]
    pub serve: ServeArgs,
    /// SQLite database file.
    #[arg(long, env = "SPAC_DB")]
    pub db: Option<PathBuf>,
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
        let l = bind(addr, &a.serve).await?;
        spac_league::serve(l, cfg, shutdown_signal(a.serve.exit_on_stdin_eof)).await?;
        Ok(())
    })
}

/// Overrides of `spac learner`.
#[derive(Debug, Clone, clap::Args)]
pub struct LearnerArgs {
    /// Common serving arguments.
    #[command(flatten)]
    pub serve: ServeArgs,
    /// Run id.
    #[arg(long, env = "SPAC_RUN_ID")]
    pub run_id: Option<String>,
    /// Game.
    #[arg(long)]
    pub game: Option<String>,
    /// Algorithm (ddpg, spac-ddpg, spac-ddpg-obs, ppo, spac-ppo, spac-ppo-obs).
    #[arg(long)]
    pub algo: Option<spac_model::Algo>,
    /// League address.
    #[arg(long, env = "SPAC_LEAGUE")]
    pub league: Option<String>,
    /// Checkpoint directory.
    #[arg(long, env = "SPAC_CHECKPOINT_DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue from the latest valid checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Seed.
    #[arg(long, env = "SPAC_SEED")]
    pub seed: Option<u64>,
}

/// Runs the learner until shut down.
pub fn learner(a: LearnerArgs) -> anyhow::Result<()> {
    let mut cfg: spac_learner::LearnerConfig = match a.serve.config.as_deref() {
        Some(path) => load_config(Some(path))?,
        None => preset_of(a.game.as_deref())?.learner,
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

/// Overrides of `spac worker`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorkerArgs {
    /// TOML configuration file.
    #[arg(long, env = "SPAC_CONFIG")]
    pub config: Option<PathBuf>,
    /// Learner address.
    #[arg(long, env = "SPAC_LEARNER")]
    pub learner: Option<String>,
    /// League address.
    #[arg(long, env = "SPAC_LEAGUE")]
    pub league: Option<String>,
    /// Run id.
    #[arg(long, env = "SPAC_RUN_ID")]
    pub run_id: Option<String>,
    /// Game.
    #[arg(long, value_parser = crate::cli::parse_game)]
    pub game: Option<spac_env::GameKind>,
    /// Environments stepped together.
    #[arg(long)]
    pub envs: Option<usize>,
    /// Environment steps to play (0: until stopped).
    #[arg(long, value_parser = crate::cli::parse_count, allow_negative_numbers = true)]
    pub env_steps: Option<u64>,
    /// Seed.
    #[arg(long, env = "SPAC_SEED")]
    pub seed: Option<u64>,
    /// Mix the worker id into the seed (replicas sharing a config then play different games).
    #[arg(long, env = "SPAC_SEED_PER_WORKER")]
    pub seed_per_worker: bool,
    /// Worker id (default: generated, unique per process; on Kubernetes, the pod name).
    #[arg(long, env = "SPAC_WORKER_ID")]
    pub worker_id: Option<String>,
    /// Shut down gracefully when standard input closes.
    #[arg(long, hide = true)]
    pub exit_on_stdin_eof: bool,
    /// Health and metrics ports.
    #[command(flatten)]
    pub ops: OpsArgs,
    /// Tokens and TLS (a worker sends the worker token; it needs no admin token).
    #[command(flatten)]
    pub security: SecurityArgs,
}

/// The worker's readiness, as a health service name: `SERVING` while a transition stream to
/// the learner is open, `NOT_SERVING` otherwise. The server-wide `""` is its liveness:
/// `SERVING` while the process runs.
pub const WORKER_HEALTH: &str = "spac.worker";

/// Keeps [`WORKER_HEALTH`] in step with the worker's connection (checked every 200 ms).
async fn follow_connection(
    reporter: spac_rpc::HealthReporter,
    stats: std::sync::Arc<spac_worker::WorkerStats>,
) {
    let mut last = None;
    loop {
        let now = stats.is_connected();
        if last != Some(now) {
            let status = if now {
                spac_rpc::ServingStatus::Serving
            } else {
                spac_rpc::ServingStatus::NotServing
            };
            reporter.set_service_status(WORKER_HEALTH, status).await;
            last = Some(now);
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    }
}

/// Runs a rollout worker until its budget is played or it is shut down.
pub fn worker(a: WorkerArgs) -> anyhow::Result<()> {
    let mut cfg: spac_worker::WorkerConfig = match a.config.as_deref() {
        Some(path) => load_config(Some(path))?,
        None => preset_of(a.game.map(spac_env::GameKind::name))?.worker,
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
                let reporter = spac_rpc::health_reporter();
                // "" (liveness): the process runs. WORKER_HEALTH (readiness): a transition
                // stream to the learner is open.
                reporter
                    .set_service_status("", spac_rpc::ServingStatus::Serving)
                    .await;
                reporter
                    .set_service_status(WORKER_HEALTH, spac_rpc::ServingStatus::NotServing)
                    .await;
                let server = spac_rpc::HealthServer::start(addr, &cfg.net, &reporter).await?;
                let follow = tokio::spawn(follow_connection(reporter.clone(), stats.clone()));
                Some((reporter, server, follow))
            }
            None => None,
        };
        let r = spac_worker::run_with_stats(cfg, stats, shutdown_signal(a.exit_on_stdin_eof)).await;
        if let Some((reporter, server, follow)) = health {
            follow.abort();
            spac_rpc::stop_serving(&reporter, WORKER_HEALTH).await;
            server.stop().await;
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
