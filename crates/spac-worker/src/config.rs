//! [`WorkerConfig`]: everything a rollout worker needs to know, serde-deserializable with a
//! default for every field.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use spac_model::noise::NoiseConfig;
use spac_rpc::NetConfig;

use crate::WorkerError;

/// Settings of one rollout worker.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorkerConfig {
    /// Run the worker plays for (must match the learner's).
    pub run_id: String,
    /// Stable id of this worker; empty: generated as `host-pid-unixms` at start. The learner
    /// deduplicates batches by (worker id, sequence); every process numbers its batches from
    /// the wall clock in microseconds at its start, so a worker restarted with the same id
    /// continues above its predecessor's numbers and none of its batches is taken for a retry.
    pub worker_id: String,
    /// Game to play (must be the learner's): a built-in game's name, a game registered by the
    /// program, or an outside environment's address (`grpc://HOST:PORT`).
    pub game: String,
    /// Learner address, `host:port` or `http://host:port`.
    pub learner: String,
    /// League address for match results; `None`: results are not reported.
    pub league: Option<String>,
    /// Game instances stepped together (one batched inference call per step).
    pub envs: usize,
    /// Steps per transition batch; PPO-family learners set it (their `segment_steps`).
    pub batch_steps: usize,
    /// Seed of the environments and of the exploration noise.
    pub seed: u64,
    /// Mix the worker id into `seed` ([`WorkerConfig::resolved_seed`]), so that the replicas
    /// of one deployment, which share a config, play different games. Off by default: a single
    /// worker's run then depends on `seed` alone.
    pub seed_per_worker: bool,
    /// Environment steps (summed over instances) after which the worker stops; 0: run until
    /// shutdown. Batches are never cut short, so the last batch may go past the limit.
    pub env_steps: u64,
    /// Exploration noise of deterministic (DDPG-family) policies.
    pub noise: NoiseConfig,
    /// Coefficient of potential-based reward shaping added to the rewards sent to the learner
    /// (`spac_env::VecGame::with_shaping`; 0: none, the default). Match results sent to the
    /// league keep the game's own rewards.
    pub shaping: f32,
    /// Batches sent but not yet acknowledged before the worker stops stepping (backpressure).
    pub max_unacked: usize,
    /// How long to keep retrying to reach the learner (at start and after each failure), ms.
    pub give_up_ms: u64,
    /// On-policy learners: how long to wait after each segment for a newer policy before
    /// playing the next segment with the current one anyway, ms.
    pub on_policy_wait_ms: u64,
    /// How long shutdown waits for in-flight batches and results to be acknowledged, ms.
    pub flush_ms: u64,
    /// Finished-episode results held for the league; when full the oldest is dropped.
    pub max_queued_results: usize,
    /// Play the rating games the league's gate asks for (with a league): on by default, as
    /// the champion is chosen from them. Several workers share the games (each is leased).
    pub rate: bool,
    /// Network settings (message sizes, windows, keepalive, deadlines).
    pub net: NetConfig,
}

impl Default for WorkerConfig {
    fn default() -> Self {
        WorkerConfig {
            run_id: "default".into(),
            worker_id: String::new(),
            game: "push".into(),
            learner: "127.0.0.1:50051".into(),
            league: None,
            envs: 8,
            batch_steps: 16,
            seed: 0,
            seed_per_worker: false,
            env_steps: 0,
            noise: NoiseConfig::default(),
            shaping: 0.0,
            max_unacked: 8,
            give_up_ms: 30_000,
            on_policy_wait_ms: 5_000,
            flush_ms: 2_000,
            max_queued_results: 1024,
            rate: true,
            net: NetConfig::default(),
        }
    }
}

impl WorkerConfig {
    /// Checks the values that have no sensible meaning at zero.
    pub fn validate(&self) -> Result<(), WorkerError> {
        let positive = [
            ("envs", self.envs),
            ("batch_steps", self.batch_steps),
            ("max_unacked", self.max_unacked),
            ("max_queued_results", self.max_queued_results),
        ];
        for (field, v) in positive {
            if v == 0 {
                return Err(WorkerError::Config(format!("`{field}` must be at least 1")));
            }
        }
        if self.run_id.is_empty() {
            return Err(WorkerError::Config("`run_id` must not be empty".into()));
        }
        if !(self.shaping.is_finite() && self.shaping >= 0.0) {
            return Err(WorkerError::Config(format!(
                "`shaping` must be a finite number >= 0, got {}",
                self.shaping
            )));
        }
        Ok(())
    }

    /// How long to keep retrying the learner.
    pub fn give_up(&self) -> Duration {
        Duration::from_millis(self.give_up_ms)
    }

    /// How long shutdown waits for acknowledgements.
    pub fn flush(&self) -> Duration {
        Duration::from_millis(self.flush_ms)
    }

    /// The configured worker id, or a fresh `host-pid-unixms[-n]` one.
    pub fn resolved_worker_id(&self) -> String {
        if !self.worker_id.is_empty() {
            return self.worker_id.clone();
        }
        generated_worker_id()
    }
}

impl WorkerConfig {
    /// The seed this worker plays with: `seed`, or with `seed_per_worker` a mix of `seed` and
    /// `worker_id` (FNV-1a of the id, then SplitMix64), stable for a given id.
    pub fn resolved_seed(&self, worker_id: &str) -> u64 {
        if !self.seed_per_worker {
            return self.seed;
        }
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in worker_id.bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
        let mut z = (self.seed ^ h).wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
}

/// `host-pid-unixms`, with `-n` appended for the n-th further worker of this process.
fn generated_worker_id() -> String {
    static STARTED: AtomicU64 = AtomicU64::new(0);
    let host = std::env::var("HOSTNAME")
        .ok()
        .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "worker".into());
    let ms = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    let id = format!("{host}-{}-{ms}", std::process::id());
    match STARTED.fetch_add(1, Ordering::Relaxed) {
        0 => id,
        n => format!("{id}-{n}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fill_missing_fields_and_unknown_ones_are_refused() {
        let c: WorkerConfig = toml::from_str("").unwrap();
        assert_eq!(c, WorkerConfig::default());
        assert!(c.validate().is_ok());
        let c: WorkerConfig = toml::from_str("game = \"pong\"\nenvs = 2\n").unwrap();
        assert_eq!((c.game.as_str(), c.envs), ("pong", 2));
        assert!(toml::from_str::<WorkerConfig>("env = 2").is_err());
        let bad = WorkerConfig {
            envs: 0,
            ..WorkerConfig::default()
        };
        assert!(bad.validate().is_err());
        for shaping in [-0.5, f32::NAN, f32::INFINITY] {
            let bad = WorkerConfig {
                shaping,
                ..WorkerConfig::default()
            };
            let err = bad.validate().unwrap_err().to_string();
            assert!(err.contains("shaping"), "{err}");
        }
        let c: WorkerConfig = toml::from_str("shaping = 0.5").unwrap();
        assert!(c.validate().is_ok() && c.shaping == 0.5);
    }

    #[test]
    fn seed_per_worker_gives_each_id_its_own_stable_seed() {
        let plain = WorkerConfig {
            seed: 7,
            ..WorkerConfig::default()
        };
        assert_eq!(plain.resolved_seed("a"), 7);
        assert_eq!(plain.resolved_seed("b"), 7);
        let mixed = WorkerConfig {
            seed_per_worker: true,
            ..plain.clone()
        };
        let (a, b) = (
            mixed.resolved_seed("spac-worker-0"),
            mixed.resolved_seed("spac-worker-1"),
        );
        assert_ne!(a, b);
        assert_ne!(a, 7);
        assert_eq!(a, mixed.resolved_seed("spac-worker-0"));
        let other_base = WorkerConfig { seed: 8, ..mixed };
        assert_ne!(other_base.resolved_seed("spac-worker-0"), a);
    }

    #[test]
    fn generated_worker_ids_differ() {
        let a = WorkerConfig::default().resolved_worker_id();
        let b = WorkerConfig::default().resolved_worker_id();
        assert_ne!(a, b);
    }
}
