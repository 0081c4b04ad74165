//! `spac probe critic`: does the comprehensive critic's extra input help it predict?

use std::path::PathBuf;

use super::{parse_count, parse_game_name};

/// A count of steps (`40k`, `2M`), or `0` for none.
fn parse_count_or_none(s: &str) -> Result<u64, String> {
    if s.trim() == "0" {
        Ok(0)
    } else {
        parse_count(s)
    }
}

/// What `spac probe` examines.
#[derive(Debug, clap::Subcommand)]
pub enum ProbeCmd {
    /// Fit a critic of every input (local, state, state and actions) on the same data played
    /// by frozen policies of several strengths, and compare their held-out return and TD
    /// errors over seeds (summary, CSV, JSON and a figure).
    Critic(ProbeCriticArgs),
}

/// Arguments of `spac probe critic`.
#[derive(Debug, clap::Args)]
pub struct ProbeCriticArgs {
    /// The game (a built-in or registered game).
    #[arg(long, value_parser = parse_game_name)]
    pub game: String,
    /// Policies of the pool besides the trained snapshots (repeat; a policy file, a run, a
    /// `league://…` snapshot, `scripted` or `random`). Default: random, and scripted where
    /// the game has one.
    #[arg(long = "policy")]
    pub policies: Vec<String>,
    /// Steps of a SPAC run of the game's Fig. 3 recipe whose half-way and final policies join
    /// the pool (`0`: none).
    #[arg(long, value_parser = parse_count_or_none, default_value = "40k")]
    pub train_steps: u64,
    /// Seeds (one dataset and one fit of every input each).
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// Episodes per pairing of the pool's policies, per seed.
    #[arg(long, default_value_t = 20)]
    pub episodes: u32,
    /// Gaussian noise on the frozen policies' actions (random's are left alone).
    #[arg(long, default_value_t = 0.2)]
    pub sigma: f32,
    /// Fitting steps of every critic.
    #[arg(long, default_value_t = 3000)]
    pub fit_steps: usize,
    /// Directory for `summary.md`, `probe.csv`, `probe.json` and `probe.png`/`.svg`
    /// (default: `probes/critic-<game>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Probe nothing: write the summary and figure again from `--out`'s `probe.json`.
    #[arg(long, requires = "out")]
    pub redraw: bool,
}
