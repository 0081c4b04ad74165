//! [`LearnerConfig`]: everything the learner role reads, with the paper's defaults.

use std::path::PathBuf;

use spac_core::ReplacementConfig;
use spac_model::{Algo, AlgoConfig};
use spac_rpc::NetConfig;

/// Configuration of the learner role.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Run this learner trains; every call must name it.
    pub run_id: String,
    /// Game name (`push`, `pong`, `pong-coop`, `tennis`, `soccer`).
    pub game: String,
    /// Algorithm (`ddpg`, `spac-ddpg`, `spac-ddpg-obs`, `ppo`, `spac-ppo`, `spac-ppo-obs`).
    pub algo: Algo,
    /// Hyper-parameters of both families (the algorithm picks one and sets its critic input).
    pub model: AlgoConfig,
    /// Seed of the networks and of sampling.
    pub seed: u64,
    /// Batches waiting for the training thread; a full queue stops reading the streams, so
    /// HTTP/2 flow control slows the workers down.
    pub queue_batches: usize,
    /// Reject (RESOURCE_EXHAUSTED, counted) instead of waiting when the queue is full.
    pub drop_when_full: bool,
    /// Transition streams open at once, over all connections; one more is refused with
    /// RESOURCE_EXHAUSTED.
    pub max_streams: usize,
    /// A transition stream with no batch for this long is closed (UNAVAILABLE, the worker
    /// reconnects when it has data). A stream counts as a connected worker only from its first
    /// batch, so idle streams never hold up the PPO family's wait for every worker's segment.
    pub stream_idle_ms: u64,
    /// On-policy algorithms: accept batches whose policy versions are at most this many
    /// publications behind the current ones (PPO's ratio uses the recorded log-probabilities,
    /// so a slightly old batch is still a valid sample); older ones are rejected as stale.
    pub max_version_lag: u64,
    /// Publish new policies after this many gradient steps per side (the PPO family publishes
    /// after every update).
    pub publish_every: u64,
    /// Store every this-many-th publication in the league (the first one and those after a
    /// replacement always are): each stored snapshot is a durable write there.
    pub league_publish_every: u64,
    /// Largest absolute reward accepted in a batch (absurd values are rejected).
    pub max_abs_reward: f32,
    /// Where checkpoints go (`None`: no checkpoints).
    pub checkpoint_dir: Option<PathBuf>,
    /// Write a checkpoint after this many gradient steps per side (0: only at shutdown).
    pub checkpoint_every: u64,
    /// Checkpoints kept (older ones are deleted).
    pub keep_checkpoints: usize,
    /// Continue from the latest valid checkpoint in `checkpoint_dir`.
    pub resume: bool,
    /// League address; the learner registers its run there, publishes snapshots and applies
    /// the replacements the league announces.
    pub league: Option<String>,
    /// The replacement rule registered with the league.
    pub replacement: ReplacementConfig,
    /// The opponent pool registered with the league (default: the paper's self-play against
    /// the latest policy). The league assigns each worker episode's opponent from it; rows
    /// played against a frozen opponent train only the learning side.
    pub pool: spac_core::pool::PoolConfig,
    /// Network settings.
    pub net: NetConfig,
    /// Evaluation of the leading side against random and scripted opponents on a thread of
    /// its own (`every_env_steps = 0`: every [`DEFAULT_EVAL_EVERY`] env steps; `episodes` per
    /// opponent; `final_episodes` is not used by the learner). Results go to the log and the
    /// `spac_learner_eval_*` gauges. `spac train` turns it off in its learner and evaluates
    /// itself.
    pub eval: spac_model::EvalConfig,
}

/// Env steps between the learner's evaluations when `eval.every_env_steps` is 0 (the learner
/// has no budget to divide).
pub const DEFAULT_EVAL_EVERY: u64 = 200_000;

impl LearnerConfig {
    /// Checks everything the learner would refuse at start, before it binds or trains: the
    /// game, the replacement rule, the evaluation, the algorithm's hyper-parameters and the
    /// pool. The error names the field (`model.ddpg.batch_size ...`).
    pub fn validate(&self) -> Result<(), String> {
        spac_env::GameDef::check_name(&self.game).map_err(|e| format!("game: {e}"))?;
        self.replacement
            .validate()
            .map_err(|e| format!("replacement: {e}"))?;
        // Its messages name their `eval.` fields.
        self.eval.validate().map_err(|e| match e {
            spac_model::ModelError::Config(m) => m,
            other => other.to_string(),
        })?;
        self.model
            .validate(self.algo)
            .map_err(|(section, m)| format!("model.{section}: {m}"))?;
        self.pool.check().map_err(|e| format!("pool: {e}"))?;
        Ok(())
    }
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            run_id: "default".into(),
            game: "push".into(),
            algo: Algo::SpacDdpg,
            model: AlgoConfig::default(),
            seed: 0,
            queue_batches: 16,
            drop_when_full: false,
            max_streams: 1024,
            stream_idle_ms: 60_000,
            max_version_lag: 1,
            publish_every: 20,
            league_publish_every: 10,
            max_abs_reward: 1.0e6,
            checkpoint_dir: None,
            checkpoint_every: 0,
            keep_checkpoints: 3,
            resume: false,
            league: None,
            replacement: ReplacementConfig::default(),
            pool: spac_core::pool::PoolConfig::default(),
            net: NetConfig::default(),
            eval: spac_model::EvalConfig::default(),
        }
    }
}
