//! The `spac` command line: every subcommand's arguments (clap types) and the parsers of
//! their values. Nothing here runs a command ([`crate::dispatch`] does), so every command
//! module may use these types without a cycle.
//!
//! - [`serve`]: the serving roles' arguments (`spac league|learner|worker`) with their security,
//!   health and metrics flags;
//! - [`train`]: `spac train` and `spac experiment`;
//! - [`league`]: the client subcommands of `spac league`;
//! - [`pk`]: `spac pk`, `spac eval` and `spac render`;
//! - [`exploit`](mod@exploit): `spac exploit`;
//! - [`export`](mod@export): `spac export`;
//! - [`probe`](mod@probe): `spac probe critic`;
//! - [`bench`](mod@bench): the `spac bench` targets.

pub mod bench;
pub mod exploit;
pub mod export;
pub mod league;
pub mod pk;
pub mod probe;
pub mod serve;
pub mod train;

use clap::{Parser, Subcommand};
use spac_env::GameKind;

pub use bench::BenchWhat;
pub use exploit::ExploitArgs;
pub use export::ExportArgs;
pub use league::{LeagueCmd, LeagueQuery, QueryArgs};
pub use pk::{EvalArgs, PkArgs, PkOpts, RenderArgs};
pub use probe::{ProbeCmd, ProbeCriticArgs};
pub use serve::{
    LeagueArgs, LearnerArgs, MetricsArgs, OpsArgs, SecurityArgs, ServeArgs, WorkerArgs,
};
pub use train::{ExperimentArgs, TrainArgs};

/// Self-Play Actor-Critic: train game-playing agents by self-play with a comprehensive critic.
#[derive(Debug, Parser)]
#[command(name = "spac", version, about, long_about = None)]
pub struct Cli {
    /// Log lines as text or as one JSON object per line (level filter: SPAC_LOG, default info).
    #[arg(
        long,
        global = true,
        value_enum,
        env = "SPAC_LOG_FORMAT",
        default_value_t
    )]
    pub log_format: crate::logging::LogFormat,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

impl Command {
    /// Whether the command serves or supervises processes for longer than one answer: a server
    /// role, `train` (league, learner and workers as children), `experiment`, or `bench` (which
    /// serves a league, a learner and workers in-process and scrapes their metrics over HTTP:
    /// with SIGPIPE's default action a write to a socket its peer had closed killed it, about
    /// one `bench e2e` in two). Such commands must not die of a closed pipe or socket.
    pub fn manages_processes(&self) -> bool {
        match self {
            Command::Train(_)
            | Command::Learner(_)
            | Command::Worker(_)
            | Command::Experiment(_)
            | Command::Bench { .. } => true,
            Command::League(l) => l.query.is_none(),
            _ => false,
        }
    }

    /// The role name log lines carry.
    pub fn role(&self) -> &'static str {
        match self {
            Command::Train(_) => "train",
            Command::League(l) if l.query.is_none() => "league",
            Command::League(_) => "league-client",
            Command::Learner(_) => "learner",
            Command::Worker(_) => "worker",
            Command::Pk(_) => "pk",
            Command::Eval(_) => "eval",
            Command::Exploit(_) => "exploit",
            Command::Render(_) => "render",
            Command::Export(_) => "export",
            Command::Plot(_) => "plot",
            Command::Experiment(_) => "experiment",
            Command::Probe { .. } => "probe",
            Command::Games => "games",
            Command::Bench { .. } => "bench",
        }
    }
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train by self-play: league, learner and workers on this machine, with a progress bar and
    /// a run directory (`runs/<run-id>/`).
    Train(TrainArgs),
    /// Serve the league (no subcommand), or query one.
    League(LeagueCmd),
    /// Serve the learner.
    Learner(LearnerArgs),
    /// Run a rollout worker.
    Worker(WorkerArgs),
    /// Head-to-head ("PK") between two policies, each on each side half the time.
    Pk(PkArgs),
    /// Evaluate one policy against random, scripted or another policy.
    Eval(EvalArgs),
    /// Exploitability: train a best response against a policy (one side learning, the other
    /// frozen as the policy) and report its PK margin with a 95% CI and a learning curve.
    Exploit(ExploitArgs),
    /// Play episodes (one by default; built-in players or trained policies) into an animated GIF.
    Render(RenderArgs),
    /// Write a policy's actor as an ONNX model (observation → action; Unity ML-Agents / Sentis
    /// names), to run it without spac.
    Export(ExportArgs),
    /// Draw learning curves of run directories (their metrics.csv) as PNG and SVG.
    Plot(crate::plot_cli::PlotArgs),
    /// Reproduce one of the paper's figures: train every arm for every seed, evaluate at
    /// checkpoints, write CSV, a summary and the figure (resumable).
    Experiment(ExperimentArgs),
    /// Measure what a comprehensive critic's extra input buys in a game (`spac probe critic`).
    Probe {
        /// What to probe.
        #[command(subcommand)]
        what: ProbeCmd,
    },
    /// List the games with their observation, state and action sizes.
    Games,
    /// Print machine-readable throughput figures.
    Bench {
        /// What to measure.
        #[command(subcommand)]
        what: BenchWhat,
    },
}

/// Parses the name of any game a run can play (`--game push`, `--env grpc://HOST:PORT`): a
/// built-in game, a game the program registered, or an outside environment's URL. Nothing is
/// connected to.
pub fn parse_game_name(s: &str) -> Result<String, String> {
    spac_env::GameDef::check_name(s)
        .map(|()| s.to_string())
        .map_err(|e| e.to_string())
}

/// Parses a built-in game's name (`--game push`).
pub fn parse_game(s: &str) -> Result<GameKind, String> {
    s.parse::<GameKind>().map_err(|e| e.to_string())
}

/// Parses a count of steps or episodes as people and presets write it: `60000`, `60_000`,
/// `60k`, `2M`, `1G` (decimal). A negative or zero count, or anything else, gets a message
/// saying what is accepted.
pub fn parse_count(s: &str) -> Result<u64, String> {
    let t = s.trim().replace('_', "");
    let what = || format!("`{s}` is not a count of steps: write e.g. 60000, 60_000, 60k or 2M");
    if t.starts_with('-') {
        return Err(format!(
            "`{s}` is negative: a count of steps must be at least 1"
        ));
    }
    let (digits, scale) = match t.char_indices().last() {
        Some((i, 'k' | 'K')) => (&t[..i], 1_000),
        Some((i, 'm' | 'M')) => (&t[..i], 1_000_000),
        Some((i, 'g' | 'G')) => (&t[..i], 1_000_000_000),
        _ => (t.as_str(), 1),
    };
    let n = if let Ok(n) = digits.parse::<u64>() {
        n.checked_mul(scale).ok_or_else(what)?
    } else {
        // `1.5M`
        let x: f64 = digits.parse().map_err(|_| what())?;
        let v = x * scale as f64;
        if !(v.is_finite() && v >= 0.0 && v <= u64::MAX as f64 && v.fract() == 0.0) {
            return Err(what());
        }
        v as u64
    };
    if n == 0 {
        return Err(format!(
            "`{s}` is zero: a count of steps must be at least 1"
        ));
    }
    Ok(n)
}

#[cfg(test)]
mod count_tests {
    use super::parse_count;

    #[test]
    fn counts_are_read_as_presets_write_them() {
        for (s, n) in [
            ("60000", 60_000),
            ("60_000", 60_000),
            ("60k", 60_000),
            ("2M", 2_000_000),
            ("1.5M", 1_500_000),
            ("1G", 1_000_000_000),
        ] {
            assert_eq!(parse_count(s), Ok(n), "{s}");
        }
        assert!(parse_count("-5").unwrap_err().contains("negative"));
        assert!(parse_count("0").unwrap_err().contains("zero"));
        for bad in ["ten", "1.5", "5x", "", "99999999999999999999k"] {
            assert!(parse_count(bad).unwrap_err().contains("60_000"), "{bad}");
        }
    }
}
