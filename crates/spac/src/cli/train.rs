//! `spac train` and `spac experiment`: a whole run on this machine, and one of the paper's
//! figures.

use std::path::PathBuf;

use super::parse_count;

/// Arguments of `spac train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// A preset name (push, pong, pong-coop, tennis, soccer) or a TOML file; default: the
    /// preset of `--game` (push).
    #[arg(long)]
    pub config: Option<String>,
    /// Game (picks its preset when no --config is given).
    #[arg(long)]
    pub game: Option<String>,
    /// An outside environment instead of a built-in game: `grpc://HOST:PORT`, a server of the
    /// environment protocol that is already running, or `'python:ENTRY [serve options]'`, a
    /// PettingZoo environment the run serves itself with the spac-env-server package
    /// (`python -m spac_env_server serve ENTRY [serve options]`, stopped with the run; the
    /// interpreter is $SPAC_PYTHON or python3), e.g. `'python:mpe2.simple_push_v3:parallel_env
    /// --kwargs continuous_actions=true'`. Without --config the run starts from the push preset
    /// (Adversarial-Push is MPE's `simple_push`).
    #[arg(long, conflicts_with = "game", value_parser = parse_env)]
    pub env: Option<String>,
    /// Algorithm: ddpg, spac-ddpg, spac-ddpg-obs, ppo, spac-ppo, spac-ppo-obs.
    #[arg(long)]
    pub algo: Option<spac_model::Algo>,
    /// Worker processes.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Environment steps over all workers (`60000`, `60_000`, `60k`, `2M`).
    #[arg(long, value_parser = parse_count, allow_negative_numbers = true)]
    pub env_steps: Option<u64>,
    /// Run seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run id (default: generated).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Directory of run directories.
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// Continue the run with this id or directory (its config, checkpoints and league
    /// database); `--env-steps` raises its budget.
    #[arg(long)]
    pub resume: Option<String>,
    /// Start over even if the run id exists: the old run directory is moved aside to
    /// `<id>.old-<unix seconds>`, never deleted.
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// No progress bar (periodic log lines instead).
    #[arg(long)]
    pub no_progress: bool,
    /// Opponent pool (beyond the paper; default `latest`, the paper's self-play):
    /// `window[:SIZE[:LATEST_RATIO]]`, `pfsp[:squared|variance|linear[:SIZE[:LATEST_RATIO]]]` or
    /// `champions[:SIZE[:LATEST_RATIO]]` (the gate's champions of the frozen side) (size 8,
    /// latest ratio 0.5 when left out), then anchors `+scripted`, `+random`,
    /// `+snapshot:V` and their total probability `@RATIO` (default 0.1); e.g.
    /// `pfsp+scripted@0.2`. Sets `[learner.pool]` of the config.
    #[arg(long, value_parser = parse_pool, value_name = "SPEC")]
    pub pool: Option<spac_core::pool::PoolConfig>,
}

fn parse_env(s: &str) -> Result<String, String> {
    match s.strip_prefix("python:") {
        Some(rest) if rest.split_whitespace().next().is_some() => Ok(s.to_string()),
        Some(_) => Err(
            "python: needs the environment's factory, e.g. python:mpe2.simple_push_v3:parallel_env"
                .into(),
        ),
        None => crate::cli::parse_game_name(s),
    }
}

fn parse_pool(s: &str) -> Result<spac_core::pool::PoolConfig, String> {
    spac_core::pool::PoolConfig::parse_spec(s)
}

/// `spac experiment` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ExperimentArgs {
    /// A preset (`fig3-push`, `fig3-pong`, `fig3-tennis`, `fig3-soccer`, `fig4-tennis`,
    /// `fig4-soccer`, `fig5-pong`, `fig6-soccer`) or a TOML file.
    pub config: String,
    /// Output directory (default `experiments/<name>`, `experiments/<name>-quick` with
    /// `--quick`). An existing one is resumed.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The preset's small variant: fewer seeds, steps and episodes (seconds to minutes).
    #[arg(long)]
    pub quick: bool,
    /// Parallel training runs and evaluations (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Override the number of seeds.
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Run seeds `S..S+seeds` instead of the preset's tuning seeds (default directory
    /// `experiments/<name>-seed<S>`).
    #[arg(long, value_name = "S", conflicts_with = "evaluation")]
    pub first_seed: Option<u64>,
    /// Run on the preset's declared evaluation seeds (`[evaluation]`, disjoint from the tuning
    /// seeds; default directory `experiments/<name>-eval`).
    #[arg(long)]
    pub evaluation: bool,
    /// Override the environment steps of every training run.
    #[arg(long, value_parser = parse_count, allow_negative_numbers = true)]
    pub env_steps: Option<u64>,
    /// Train every run through the service instead of the local loop: a league, a learner and
    /// workers in this process over loopback gRPC, the run's envs split among the workers
    /// (default directory `experiments/<name>-service`). Not bit-reproducible (the workers
    /// act with whatever policy version has arrived).
    #[arg(long)]
    pub service: bool,
    /// Workers of `--service` (default 1).
    #[arg(long, value_name = "N", requires = "service")]
    pub service_workers: Option<usize>,
    /// Play every arm on this game instead of the preset's: a built-in game or an outside
    /// environment, `grpc://HOST:PORT` (a server already running; default directory
    /// `experiments/<name>-<the environment's name>`).
    #[arg(long, alias = "game", value_name = "GAME|grpc://HOST:PORT")]
    pub env: Option<String>,
    /// No progress bars.
    #[arg(long)]
    pub no_progress: bool,
    /// CONFIG is an experiment's output directory: write its `summary.md` and figure again
    /// from its `experiment.toml` and `results.csv` (training and evaluating nothing; e.g. the
    /// committed `docs/results/*/`, whose runs are not kept).
    #[arg(long, conflicts_with_all = ["out", "quick", "seeds", "first_seed", "evaluation", "env_steps", "service", "env"])]
    pub redraw: bool,
}

impl ExperimentArgs {
    /// What [`spac_lab::experiment::run`] is asked to do.
    pub fn to_options(&self) -> spac_lab::experiment::Options {
        spac_lab::experiment::Options {
            config: self.config.clone(),
            out: self.out.clone(),
            quick: self.quick,
            jobs: self.jobs,
            seeds: self.seeds,
            first_seed: self.first_seed,
            evaluation: self.evaluation,
            env_steps: self.env_steps,
            progress: !self.no_progress,
            service: self.service.then(|| self.service_workers.unwrap_or(1)),
            game: self.env.clone(),
            redraw: self.redraw,
        }
    }
}
