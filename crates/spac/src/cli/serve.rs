//! The serving roles' arguments: what every role takes ([`ServeArgs`]: config, address,
//! health and metrics ports, tokens and TLS) and each role's overrides of its config file.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;

use super::{parse_count, parse_game_name};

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

/// Overrides of `spac learner`.
#[derive(Debug, Clone, clap::Args)]
pub struct LearnerArgs {
    /// Common serving arguments.
    #[command(flatten)]
    pub serve: ServeArgs,
    /// Run id.
    #[arg(long, env = "SPAC_RUN_ID")]
    pub run_id: Option<String>,
    /// Game: a built-in game's name or an outside environment's address
    /// (`grpc://HOST:PORT`).
    #[arg(long, visible_alias = "env", value_parser = parse_game_name)]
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
    /// Game: a built-in game's name or an outside environment's address
    /// (`grpc://HOST:PORT`).
    #[arg(long, visible_alias = "env", value_parser = parse_game_name)]
    pub game: Option<String>,
    /// Environments stepped together.
    #[arg(long)]
    pub envs: Option<usize>,
    /// Environment steps to play (0: until stopped).
    #[arg(long, value_parser = parse_count, allow_negative_numbers = true)]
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
