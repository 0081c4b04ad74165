//! [`RemoteEnvs`]: N environments served by another process, stepped in lockstep from a
//! plain (non-async) thread, with their results in flat env-major buffers.

use std::time::Duration;

use spac_core::EnvSpec;
use spac_proto::env::tensor;
use spac_proto::v1;
use spac_proto::v1::env_request;
use spac_proto::v1::environment_client::EnvironmentClient;
use tokio::sync::mpsc;
use tonic::transport::{Channel, Endpoint};

use crate::error::BridgeError;

mod reply;
mod session;

/// How hard to try to reach a server, and how long to wait for it.
#[derive(Debug, Clone)]
pub struct Options {
    /// Who connects, for the server's log.
    pub client: String,
    /// Attempts to (re)connect before giving up (at least 1).
    pub attempts: u32,
    /// Wait before the second attempt; doubled after each failure.
    pub first_backoff: Duration,
    /// Longest wait between attempts.
    pub max_backoff: Duration,
    /// Longest wait for one reply (a step of every environment) before the server counts as
    /// lost.
    pub reply_timeout: Duration,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            client: format!("spac {}", env!("CARGO_PKG_VERSION")),
            attempts: 6,
            first_backoff: Duration::from_millis(200),
            max_backoff: Duration::from_secs(5),
            reply_timeout: Duration::from_secs(60),
        }
    }
}

/// An episode that ended at the last step.
#[derive(Debug, Clone, PartialEq)]
pub struct RemoteEpisode {
    /// Its environment.
    pub env: usize,
    /// Each agent's return over the episode, in spec order.
    pub returns: Vec<f32>,
    /// Its length in steps.
    pub length: u32,
    /// It terminated (rather than being truncated).
    pub terminated: bool,
}

/// What a [`RemoteEnvs::step`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stepped {
    /// Every environment stepped; the buffers hold the step's result.
    Step,
    /// The server was lost and a new session opened after `attempts` attempts: every episode in
    /// progress is gone (nothing of the failed step is in the buffers), `obs` and `state` hold
    /// the new episodes' first observations.
    Restarted {
        /// Reconnection attempts it took.
        attempts: u32,
    },
}

/// N outside environments in one session of an environment server.
///
/// Buffers are env-major: row `i` of `obs` is every agent's observation of environment `i`,
/// agents in spec order (`[envs, Σ obs_dim]`); actions likewise (`[envs, Σ action_dim]`);
/// `rewards` is `[envs, agents]`. After an episode ends the environment is reset at once: its
/// `obs` row is the new episode's first observation and the ended one's last is in `final_obs`
/// (rows of other environments are left as they were), as with `spac_env::VecGame`.
pub struct RemoteEnvs {
    addr: String,
    opts: Options,
    rt: tokio::runtime::Runtime,
    client: EnvironmentClient<Channel>,
    spec: EnvSpec,
    server: String,
    has_state: bool,
    /// The server restarts a session's environments on new seeds (`reset` capability).
    can_reset: bool,
    envs: usize,
    seed: u64,
    sessions: u64,
    link: Option<Link>,
    obs_at: Vec<usize>,
    act_at: Vec<usize>,
    obs_row: usize,
    act_row: usize,
    scratch: Vec<f32>,
    obs: Vec<f32>,
    state: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    final_obs: Vec<f32>,
    final_state: Vec<f32>,
    /// Where a reply is decoded and checked before any of it reaches the buffers above.
    staged: Staged,
    finished: Vec<RemoteEpisode>,
    reconnects: u64,
}

impl std::fmt::Debug for RemoteEnvs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteEnvs")
            .field("addr", &self.addr)
            .field("env", &self.spec.name)
            .field("envs", &self.envs)
            .finish()
    }
}

/// A reply's decoded columns, kept apart until every check of the reply has passed (a malformed
/// reply must leave the last good step in place).
#[derive(Default)]
struct Staged {
    obs: Vec<f32>,
    state: Vec<f32>,
    rewards: Vec<f32>,
    final_obs: Vec<f32>,
    final_state: Vec<f32>,
}

struct Link {
    tx: mpsc::Sender<v1::EnvRequest>,
    rx: tonic::Streaming<v1::EnvReply>,
}

/// Spreads one 64-bit seed over environments and sessions (SplitMix64).
fn seed_of(seed: u64, session: u64, env: u64) -> u64 {
    let mut z = seed
        .wrapping_add(session.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(env.wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) >> 1
}

fn offsets(dims: impl Iterator<Item = usize>) -> (Vec<usize>, usize) {
    let mut at = Vec::new();
    let mut total = 0;
    for d in dims {
        at.push(total);
        total += d;
    }
    (at, total)
}

impl RemoteEnvs {
    /// Connects to the server at `addr` (`HOST:PORT`, or `grpc://HOST:PORT`), checks its
    /// protocol version and spec, and opens `envs` environments seeded from `seed`.
    pub fn connect(
        addr: &str,
        envs: usize,
        seed: u64,
        opts: Options,
    ) -> Result<RemoteEnvs, BridgeError> {
        let addr = addr
            .strip_prefix("grpc://")
            .unwrap_or(addr)
            .trim_end_matches('/')
            .to_string();
        let request = |message: String| BridgeError::Request {
            addr: addr.clone(),
            message,
        };
        if envs == 0 {
            return Err(request("envs must be at least 1".into()));
        }
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| request(format!("cannot start an I/O runtime: {e}")))?;
        let endpoint = Endpoint::from_shared(format!("http://{addr}"))
            .map_err(|e| request(format!("bad address: {e}")))?
            .connect_timeout(Duration::from_secs(5));
        // The channel spawns its connection task on the runtime it is made in; that task runs
        // while this thread blocks on a request.
        let channel = {
            let _in_runtime = rt.enter();
            endpoint.connect_lazy()
        };
        let client = EnvironmentClient::new(channel)
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20);
        let mut me = RemoteEnvs {
            opts,
            rt,
            client,
            spec: EnvSpec {
                name: String::new(),
                agents: Vec::new(),
                state_dim: 0,
                max_steps: 0,
                return_bounds: [0.0, 0.0],
                mirrored: false,
                events: Vec::new(),
            },
            server: String::new(),
            has_state: false,
            can_reset: false,
            envs,
            seed,
            sessions: 0,
            link: None,
            obs_at: Vec::new(),
            act_at: Vec::new(),
            obs_row: 0,
            act_row: 0,
            scratch: Vec::new(),
            obs: Vec::new(),
            state: Vec::new(),
            rewards: Vec::new(),
            terminated: vec![false; envs],
            truncated: vec![false; envs],
            final_obs: Vec::new(),
            final_state: Vec::new(),
            staged: Staged::default(),
            finished: Vec::with_capacity(envs),
            reconnects: 0,
            addr,
        };
        me.retrying(|me| me.handshake(true))?;
        me.size_buffers()?;
        me.retrying(|me| me.open())?;
        Ok(me)
    }

    /// The environments' spec, as the server stated it.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The server's address (`HOST:PORT`).
    pub fn addr(&self) -> &str {
        &self.addr
    }

    /// Who the server says it is.
    pub fn server(&self) -> &str {
        &self.server
    }

    /// Environments stepped together.
    pub fn envs(&self) -> usize {
        self.envs
    }

    /// Whether the server sends a comprehensive state of its own (`state` capability).
    pub fn has_state(&self) -> bool {
        self.has_state
    }

    /// Values per environment of [`RemoteEnvs::obs`] (every agent's observation).
    pub fn obs_row(&self) -> usize {
        self.obs_row
    }

    /// Values per environment of the actions (every agent's action).
    pub fn action_row(&self) -> usize {
        self.act_row
    }

    /// Current observations, `[envs, Σ obs_dim]`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Current comprehensive states, `[envs, state_dim]` (empty without the `state` capability).
    pub fn state(&self) -> &[f32] {
        &self.state
    }

    /// The last step's rewards, `[envs, agents]`.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// Per environment: the last step ended its episode in a terminal state.
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    /// Per environment: the last step hit its episode's step limit.
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// Last observations of the episodes that ended at the last step (their rows only).
    pub fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }

    /// Last states of the episodes that ended at the last step (their rows only).
    pub fn final_state(&self) -> &[f32] {
        &self.final_state
    }

    /// Episodes that ended at the last step, by environment.
    pub fn finished(&self) -> &[RemoteEpisode] {
        &self.finished
    }

    /// Sessions reopened after the server was lost.
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// Ends the session and opens a new one seeded from `seed` (environment `i`'s first episode
    /// from the same seed as [`RemoteEnvs::connect`] with `seed` gives it): a fresh start for
    /// episodes that must be reproducible from their own seed (evaluations, rating games).
    pub fn reopen(&mut self, seed: u64) -> Result<(), BridgeError> {
        // The same environments on new seeds where the server can (no rebuilding them); a
        // session lost meanwhile is opened again below.
        if self.can_reset && self.link.is_some() {
            self.seed = seed;
            self.sessions = 0;
            match self.reset() {
                Ok(()) => {
                    self.finished.clear();
                    self.terminated.fill(false);
                    self.truncated.fill(false);
                    return Ok(());
                }
                Err(BridgeError::Unreachable { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        self.link = None;
        self.seed = seed;
        self.sessions = 0;
        self.finished.clear();
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.retrying(|me| me.open())?;
        Ok(())
    }

    fn size_buffers(&mut self) -> Result<(), BridgeError> {
        let (obs_at, obs_row) = offsets(self.spec.agents.iter().map(|a| a.obs_dim));
        let (act_at, act_row) = offsets(self.spec.agents.iter().map(|a| a.action_dim));
        let n = self.envs;
        let widest = self
            .spec
            .agents
            .iter()
            .map(|a| a.obs_dim.max(a.action_dim))
            .max();
        let agents = self.spec.agents.len();
        (self.obs_at, self.obs_row, self.act_at, self.act_row) = (obs_at, obs_row, act_at, act_row);
        self.scratch = vec![0.0; n * widest.unwrap_or(0).max(agents)];
        self.obs = vec![0.0; n * obs_row];
        self.final_obs = vec![0.0; n * obs_row];
        let sd = if self.has_state {
            self.spec.state_dim
        } else {
            0
        };
        self.state = vec![0.0; n * sd];
        self.final_state = vec![0.0; n * sd];
        self.rewards = vec![0.0; n * agents];
        self.staged = Staged {
            obs: self.obs.clone(),
            state: self.state.clone(),
            rewards: self.rewards.clone(),
            final_obs: self.final_obs.clone(),
            final_state: self.final_state.clone(),
        };
        Ok(())
    }

    /// Steps every environment with `actions` (`[envs, Σ action_dim]`, clipped to [-1, 1]
    /// before sending; NaN refused before anything is sent). When the server is lost, a new
    /// session is opened with backoff ([`Stepped::Restarted`]); when it stays lost, comes back
    /// with another spec or refuses the step, the error says so and the buffers keep the last
    /// good step.
    pub fn step(&mut self, actions: &[f32]) -> Result<Stepped, BridgeError> {
        let n = self.envs;
        if actions.len() != n * self.act_row {
            return Err(BridgeError::Request {
                addr: self.addr.clone(),
                message: format!(
                    "{} action values for {n} environments of {} each",
                    actions.len(),
                    self.act_row
                ),
            });
        }
        if let Some(i) = actions.iter().position(|v| !v.is_finite()) {
            let (env, col) = (i / self.act_row, i % self.act_row);
            let k = self.act_at.iter().rposition(|&at| at <= col).unwrap_or(0);
            return Err(BridgeError::Request {
                addr: self.addr.clone(),
                message: format!(
                    "environment {env}, agent `{}`: non-finite action {} at index {}",
                    self.spec.agents[k].name,
                    actions[i],
                    col - self.act_at[k]
                ),
            });
        }
        let mut per_agent = Vec::with_capacity(self.spec.agents.len());
        for (k, a) in self.spec.agents.iter().enumerate() {
            let d = a.action_dim;
            let buf = &mut self.scratch[..n * d];
            for i in 0..n {
                let at = i * self.act_row + self.act_at[k];
                for (b, v) in buf[i * d..(i + 1) * d].iter_mut().zip(&actions[at..at + d]) {
                    *b = v.clamp(-1.0, 1.0);
                }
            }
            per_agent.push(tensor(&[n, d], buf));
        }
        let req = v1::EnvRequest {
            kind: Some(env_request::Kind::Step(v1::Step { actions: per_agent })),
        };
        match self.exchange(req) {
            Ok(()) => Ok(Stepped::Step),
            Err(BridgeError::Unreachable { last, .. }) => {
                tracing::warn!(addr = %self.addr, error = %last, "environment server lost mid-episode; reconnecting (episodes in progress are dropped)");
                self.link = None;
                let attempts = self.retrying(|me| {
                    me.handshake(false)?;
                    me.open()
                })?;
                self.reconnects += 1;
                self.finished.clear();
                self.terminated.fill(false);
                self.truncated.fill(false);
                Ok(Stepped::Restarted { attempts })
            }
            Err(e) => Err(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_differ_across_environments_and_sessions() {
        let a: Vec<u64> = (0..4).map(|i| seed_of(7, 0, i)).collect();
        let b: Vec<u64> = (0..4).map(|i| seed_of(7, 1, i)).collect();
        let mut all = a.clone();
        all.extend(&b);
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), 8);
        assert!(all.iter().all(|s| *s < 1 << 63));
        assert_eq!(a, (0..4).map(|i| seed_of(7, 0, i)).collect::<Vec<_>>());
    }

    #[test]
    fn offsets_follow_agent_order() {
        assert_eq!(offsets([8, 19].into_iter()), (vec![0, 8], 27));
    }
}
