//! `spac bench` targets and their options.

use std::path::PathBuf;

use clap::Subcommand;
use spac_env::GameKind;

use super::parse_game;

/// `spac bench` targets.
#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// Env-steps per second of a VecGame on one core, for each game.
    Games {
        /// Games to measure (default: all).
        #[arg(long = "game", value_parser = parse_game)]
        games: Vec<GameKind>,
        /// Instances in the VecGame.
        #[arg(long, default_value_t = 64)]
        envs: usize,
        /// Seconds to measure each game.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// One side's (SPAC-)DDPG update and actor inference on the PyTorch peer's shapes.
    Model {
        /// Batch sizes to time.
        #[arg(long = "batch", default_values_t = [32usize, 256, 1024])]
        batches: Vec<usize>,
        /// Timed updates per batch size (after a tenth as many warm-up updates).
        #[arg(long, default_value_t = 500)]
        updates: usize,
    },
    /// The local training loop on one core at each game's committed `spac train` preset:
    /// env-steps/s and updates/s, one line per game.
    Train {
        /// Games to measure (default: all).
        #[arg(long = "game", value_parser = parse_game)]
        games: Vec<GameKind>,
        /// Seconds of timed training per game (after the warm-up).
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// The push preset trained by the local loop and by league + learner + workers over
    /// loopback gRPC: env-steps/s, updates/s, and how long the learner waited for data.
    E2e {
        /// Environment steps over all workers.
        #[arg(long, default_value_t = 60_000)]
        env_steps: u64,
        /// Rollout workers of the gRPC run.
        #[arg(long, default_value_t = 2)]
        workers: usize,
        /// Environments per worker (the local loop steps workers x envs).
        #[arg(long, default_value_t = 8)]
        envs: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// gRPC run: serve Prometheus metrics and scrape them every this many ms (0: no
        /// metrics), to measure what observability costs.
        #[arg(long, default_value_t = 0)]
        scrape_ms: u64,
    },
    /// Durable results per second and acknowledgement latency of the league (group commit),
    /// and its database bytes and Standings latency as a strict run's results, versions and
    /// snapshots accumulate (a league served in-process, simulated workers over loopback gRPC).
    League {
        /// Results reported in all.
        #[arg(long, default_value_t = 400_000)]
        episodes: u64,
        /// Simulated workers (distinct worker ids), one call in flight each.
        #[arg(long, default_value_t = 8)]
        clients: usize,
        /// Results per ReportResults call (0: one ReportResult call per result).
        #[arg(long, default_value_t = 256)]
        batch: usize,
        /// Episodes per announced version pair (10: 1M episodes rate 200k versions).
        #[arg(long, default_value_t = 10)]
        versions_every: u64,
        /// Episodes per published snapshot (a real push actor).
        #[arg(long, default_value_t = 1_000)]
        snapshot_every: u64,
        /// Episodes between printed lines.
        #[arg(long, default_value_t = 100_000)]
        report_every: u64,
        /// Directory of the database (default: a fresh temporary directory; the database's
        /// size does not depend on the file system, its speed does).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// Transitions per second through one StreamTransitions stream to a decode-and-ack server.
    Transport {
        /// Transitions per batch (one line each).
        #[arg(long = "batch-transitions", default_values_t = [128usize, 1024])]
        batch_transitions: Vec<usize>,
        /// Seconds to measure each batch size.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Unacknowledged batches in flight (a worker's max_unacked).
        #[arg(long, default_value_t = 8)]
        window: usize,
    },
    /// An outside environment over the environment protocol: env-steps/s through
    /// `spac_bridge` (a `spac-env-server` started here) next to the same environments stepped in
    /// a bare Python loop in the same run, and the worker's own CPU per step.
    Env(EnvBench),
}

pub use spac_bench::env::EnvBench;
