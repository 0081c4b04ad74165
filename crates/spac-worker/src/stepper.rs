//! The stepping thread: a [`Collector`] (the game and its buffers, the same stepping path as the
//! local loop's) played by both sides' current policies with one batched inference call per
//! step, cut into transition batches of `batch_steps` steps.
//!
//! It runs on a dedicated OS thread (inference and physics are CPU-bound and must not stall
//! tokio's workers) and talks to the async side through channels only: finished batches go out
//! over a bounded tokio channel with `blocking_send` (so a slow transport stops the stepping),
//! verified snapshots come in over a std channel that is drained between batches (a batch is
//! played by one version per side), finished episodes go to the [`ResultQueue`].
//!
//! With an opponent pool, each environment's episode has an assignment from the league
//! ([`OpponentQueue`], taken when the episode starts): against a frozen opponent (a stored
//! snapshot playing its deterministic action, the scripted player, or uniform random actions)
//! the frozen side's actions are the opponent's, the batch row is tagged with the frozen side,
//! and the opponent's action at the next observation is recorded for the learner's TD target
//! (Eq. 5/7's `a'` of the frozen side). That next action is also the one played at the next
//! step when the episode goes on, so every opponent is asked once per step and the recorded
//! target action is the action it really took.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;

use std::collections::HashMap;

use spac_core::pool::{Assignment, Opponent};
use spac_core::{BatchShape, FrozenStep, PolicySnapshot, Side, Transitions, frozen_code};
use spac_env::{GameSpec, Policy, RandomPolicy};
use spac_model::inference::FastActor;
use spac_model::{Behavior, Collector};
use spac_proto::v1::TransitionBatch;
use tokio::sync::mpsc;

use crate::metrics::EpisodeMetrics;
use crate::opponents::{OpponentQueue, Ready};
use crate::results::{EpisodeResult, ResultQueue};
use crate::session::{first_sequence, new_session};
use crate::{WorkerError, WorkerStats};

/// A verified snapshot for the stepping thread.
#[derive(Debug)]
pub(crate) struct PolicyUpdate {
    /// Side it is for.
    pub(crate) side: Side,
    /// The weights.
    pub(crate) snap: PolicySnapshot,
    /// Environment steps the learner had ingested when it was taken.
    pub(crate) env_steps: u64,
}

/// The stepping thread's ends of the channels.
pub(crate) struct Links {
    /// Finished batches, encoded.
    pub(crate) batches: mpsc::Sender<TransitionBatch>,
    /// New policies.
    pub(crate) policies: Receiver<PolicyUpdate>,
    /// Finished episodes for the league, if one is configured.
    pub(crate) results: Option<Arc<ResultQueue>>,
    /// Shared counters.
    pub(crate) stats: Arc<WorkerStats>,
    /// Set by the async side to stop stepping.
    pub(crate) stop: Arc<AtomicBool>,
    /// The league's opponent assignments (opponent pools), if a league is configured.
    pub(crate) opponents: Option<Arc<OpponentQueue>>,
}

/// Who plays an environment's frozen seat.
enum Frozen {
    /// A stored snapshot (its actor is in [`Seats::actors`]).
    Snapshot(u64),
    /// The game's scripted player.
    Scripted(Box<dyn Policy>),
    /// Uniform random actions.
    Random(RandomPolicy),
}

/// One environment's current episode: its assignment and the frozen opponent playing it.
struct Seat {
    assignment: Assignment,
    frozen: Option<(Side, Frozen)>,
    /// `next_actions` holds this opponent's action at the current observation (the episode
    /// went on from the step that computed it).
    next_ready: bool,
}

/// Every environment's seat, the snapshot actors they use, and the step's pool columns.
struct Seats {
    seats: Vec<Seat>,
    actors: HashMap<u64, FastActor>,
    /// `[envs]` frozen codes of the step being played.
    codes: Vec<u8>,
    /// `[envs, players, action_dim]`: the frozen players' actions at the next observations.
    next_actions: Vec<f32>,
    /// Random opponents created (their seed stream index).
    randoms: u64,
    seed: u64,
    game: spac_env::GameKind,
    spec: GameSpec,
}

/// Snapshot actors kept beyond those in use.
const ACTOR_CACHE: usize = 32;

impl Seats {
    fn new(game: spac_env::GameKind, spec: &GameSpec, envs: usize, seed: u64) -> Seats {
        Seats {
            seats: (0..envs)
                .map(|_| Seat {
                    assignment: Assignment::SELF_PLAY,
                    frozen: None,
                    next_ready: false,
                })
                .collect(),
            actors: HashMap::new(),
            codes: vec![0; envs],
            next_actions: vec![0.0; envs * spec.joint_action_dim()],
            randoms: 0,
            seed,
            game,
            spec: spec.clone(),
        }
    }

    /// Whether some environment is playing a frozen opponent now.
    fn any_frozen(&self) -> bool {
        self.seats.iter().any(|s| s.frozen.is_some())
    }

    /// Starts environment `env`'s next episode with the next assignment (self-play when none
    /// is at hand).
    fn start(&mut self, env: usize, queue: Option<&OpponentQueue>, stats: &WorkerStats) {
        let seat = &mut self.seats[env];
        seat.next_ready = false;
        seat.assignment = Assignment::SELF_PLAY;
        seat.frozen = None;
        let Some(q) = queue else { return };
        let Some(Ready {
            assignment,
            snapshot,
        }) = q.pop()
        else {
            if !q.is_closed() {
                WorkerStats::add(&stats.unassigned_episodes, 1);
            }
            return;
        };
        let Some(side) = assignment.frozen_side() else {
            return;
        };
        let frozen = match assignment.opponent {
            Opponent::Latest => return,
            Opponent::Scripted => Frozen::Scripted(self.game.scripted()),
            Opponent::Random => {
                self.randoms += 1;
                Frozen::Random(RandomPolicy::new(spac_env::derive_seed(
                    self.seed,
                    0x0bb0_5eed,
                    self.randoms,
                )))
            }
            Opponent::Snapshot(v) => {
                if !self.actors.contains_key(&v) {
                    match snapshot.as_deref().map(|s| self.actor(s)) {
                        Some(Ok(a)) => {
                            self.evict();
                            self.actors.insert(v, a);
                        }
                        Some(Err(why)) => {
                            tracing::warn!(version = v, %why, "assigned snapshot cannot play this game; self-play instead");
                            WorkerStats::add(&stats.assignments_skipped, 1);
                            return;
                        }
                        None => {
                            WorkerStats::add(&stats.assignments_skipped, 1);
                            return;
                        }
                    }
                }
                Frozen::Snapshot(v)
            }
        };
        let seat = &mut self.seats[env];
        seat.assignment = assignment;
        seat.frozen = Some((side, frozen));
    }

    /// A snapshot's actor, if it fits the game.
    fn actor(&self, s: &PolicySnapshot) -> Result<FastActor, String> {
        let spec = &self.spec;
        if s.game != spec.name || s.obs_dim() != spec.obs_dim || s.action_dim() != spec.action_dim {
            return Err(format!(
                "policy for {} ({} -> {}) cannot play {}",
                s.game,
                s.obs_dim(),
                s.action_dim(),
                spec.name
            ));
        }
        FastActor::from_snapshot(s).map_err(|e| e.to_string())
    }

    /// Drops cached snapshot actors no seat uses once there are too many.
    fn evict(&mut self) {
        if self.actors.len() < ACTOR_CACHE {
            return;
        }
        let used: Vec<u64> = self
            .seats
            .iter()
            .filter_map(|s| match s.frozen {
                Some((_, Frozen::Snapshot(v))) => Some(v),
                _ => None,
            })
            .collect();
        self.actors.retain(|v, _| used.contains(v));
    }

    /// Overwrites the frozen players' actions of every frozen environment (`obs`, `actions`:
    /// `[envs, players, ...]`) and sets the step's codes.
    fn act(&mut self, obs: &[f32], actions: &mut [f32]) {
        let (od, ad, players) = (self.spec.obs_dim, self.spec.action_dim, self.spec.players);
        for (e, seat) in self.seats.iter_mut().enumerate() {
            self.codes[e] = frozen_code(seat.frozen.as_ref().map(|f| f.0));
            let Some((side, frozen)) = &mut seat.frozen else {
                continue;
            };
            for p in self.spec.players_of(side.index()) {
                let r = e * players + p;
                let out = &mut actions[r * ad..(r + 1) * ad];
                if seat.next_ready {
                    out.copy_from_slice(&self.next_actions[r * ad..(r + 1) * ad]);
                } else {
                    play(frozen, &mut self.actors, &obs[r * od..(r + 1) * od], out);
                }
            }
        }
    }

    /// The frozen players' actions at the step's next observations (`next_obs`), zeros
    /// elsewhere; an environment that goes on will play them at the next step.
    fn after_step(&mut self, next_obs: &[f32], ended: impl Fn(usize) -> bool) {
        let (od, ad, players) = (self.spec.obs_dim, self.spec.action_dim, self.spec.players);
        self.next_actions.fill(0.0);
        for (e, seat) in self.seats.iter_mut().enumerate() {
            let Some((side, frozen)) = &mut seat.frozen else {
                continue;
            };
            for p in self.spec.players_of(side.index()) {
                let r = e * players + p;
                play(
                    frozen,
                    &mut self.actors,
                    &next_obs[r * od..(r + 1) * od],
                    &mut self.next_actions[r * ad..(r + 1) * ad],
                );
            }
            seat.next_ready = !ended(e);
        }
    }

    /// The versions to report for `env`'s finished episode: the frozen side's is the
    /// snapshot's (0 for scripted and random players).
    fn versions(&self, env: usize, mut versions: [u64; 2]) -> [u64; 2] {
        if let Some((side, f)) = &self.seats[env].frozen {
            versions[side.index()] = match f {
                Frozen::Snapshot(v) => *v,
                _ => 0,
            };
        }
        versions
    }
}

/// One frozen player's action for observation `obs`.
fn play(f: &mut Frozen, actors: &mut HashMap<u64, FastActor>, obs: &[f32], out: &mut [f32]) {
    match f {
        Frozen::Snapshot(v) => match actors.get_mut(v) {
            Some(a) => a.act_into(obs, out),
            None => out.fill(0.0),
        },
        Frozen::Scripted(p) => p.act(obs, out),
        Frozen::Random(p) => p.act(obs, out),
    }
}

/// The game, the behaviour and every buffer of the stepping loop (allocated once).
pub(crate) struct Stepper {
    /// The game and its stepping buffers: the same path as the local loop's.
    collector: Collector,
    behavior: Behavior,
    log_probs: Vec<f32>,
    means: Vec<f32>,
    /// The batch being filled; its columns keep their capacity from batch to batch.
    batch: Transitions,
    /// Steps per batch.
    batch_steps: usize,
    /// Environment steps after which to stop (0: never).
    limit: u64,
    /// Environment steps played in complete batches.
    played: u64,
    /// Learner env steps of the newest applied snapshot (noise annealing).
    anneal_base: u64,
    /// Own env steps since `anneal_base` was set.
    anneal_own: u64,
    /// See [`StepperParams::on_policy_wait`].
    on_policy_wait: Option<std::time::Duration>,
    /// Returns and lengths of finished episodes (Prometheus).
    episode_metrics: EpisodeMetrics,
    /// Each environment's opponent (opponent pools).
    seats: Seats,
}

/// What the stepper needs from the config and the learner.
pub(crate) struct StepperParams {
    /// Run id for the batch tags.
    pub(crate) run_id: String,
    /// See [`crate::WorkerConfig::worker_id`] (resolved).
    pub(crate) worker_id: String,
    /// Environments.
    pub(crate) envs: usize,
    /// Steps per batch.
    pub(crate) batch_steps: usize,
    /// Environment seed.
    pub(crate) seed: u64,
    /// Env-step limit (0: none).
    pub(crate) limit: u64,
    /// Reward shaping coefficient (validated by the config).
    pub(crate) shaping: f32,
    /// Learner env steps of the initial snapshots.
    pub(crate) anneal_base: u64,
    /// On-policy learners: after each batch, wait up to this long for a newer policy before
    /// playing the next one (a batch from an old policy would be rejected as stale).
    pub(crate) on_policy_wait: Option<std::time::Duration>,
}

impl Stepper {
    /// A stepper playing `game` with `behavior`.
    pub(crate) fn new(
        game: spac_env::GameKind,
        behavior: Behavior,
        p: StepperParams,
    ) -> Result<Stepper, WorkerError> {
        let collector = Collector::new(game, p.envs, p.seed, p.shaping)
            .map_err(|e| WorkerError::Config(e.to_string()))?;
        let spec = collector.spec().clone();
        let seats = Seats::new(game, &spec, p.envs, p.seed);
        let n = p.envs;
        let shape = BatchShape {
            steps: p.batch_steps,
            envs: n,
            players: spec.players,
            obs_dim: spec.obs_dim,
            action_dim: spec.action_dim,
            extra_dim: spec.extra_state_dim,
        };
        let episode_metrics = EpisodeMetrics::new(&p.run_id);
        let batch = Transitions {
            run_id: p.run_id,
            worker_id: p.worker_id,
            session: new_session(),
            ..Transitions::with_capacity(shape, p.batch_steps, behavior.is_stochastic())
        };
        Ok(Stepper {
            collector,
            log_probs: Vec::with_capacity(n * spec.players),
            means: Vec::with_capacity(n * spec.joint_action_dim()),
            behavior,
            batch,
            batch_steps: p.batch_steps,
            limit: p.limit,
            played: 0,
            anneal_base: p.anneal_base,
            anneal_own: 0,
            on_policy_wait: p.on_policy_wait,
            episode_metrics,
            seats,
        })
    }

    /// Starts the loop on its own OS thread.
    pub(crate) fn spawn(
        self,
        links: Links,
    ) -> std::io::Result<std::thread::JoinHandle<Result<(), WorkerError>>> {
        std::thread::Builder::new()
            .name("spac-worker-step".into())
            .spawn(move || self.run(links))
    }

    /// Plays batches until stopped, the env-step limit is reached, or the transport is gone.
    fn run(mut self, links: Links) -> Result<(), WorkerError> {
        let mut sequence = first_sequence().saturating_sub(1);
        let steps = self.batch_steps;
        let per_batch = (steps * self.batch.shape.envs) as u64;
        for env in 0..self.batch.shape.envs {
            self.seats
                .start(env, links.opponents.as_deref(), &links.stats);
        }
        loop {
            if self.limit > 0 && self.played >= self.limit {
                return Ok(());
            }
            self.apply_policies(&links);
            self.clear_batch();
            for _ in 0..steps {
                // A partial batch is dropped: on-policy learners need complete segments.
                if links.stop.load(Ordering::Relaxed) {
                    return Ok(());
                }
                self.step(&links)?;
            }
            sequence += 1;
            self.batch.sequence = sequence;
            let msg = TransitionBatch::from(&self.batch);
            if links.batches.blocking_send(msg).is_err() {
                return Ok(());
            }
            self.played += per_batch;
            WorkerStats::add(&links.stats.env_steps, per_batch);
            if let Some(wait) = self.on_policy_wait {
                self.await_newer_policy(&links, wait);
            }
        }
    }

    /// Blocks until a policy newer than the one that played the last batch arrives (the learner
    /// publishes after every on-policy update), the worker is stopped, or `wait` passes.
    fn await_newer_policy(&mut self, links: &Links, wait: std::time::Duration) {
        let played = self.behavior.versions();
        let deadline = std::time::Instant::now() + wait;
        // The learner publishes both sides together: wait for both, or the next segment would
        // be played by one fresh and one stale policy.
        let fresh = |b: &Behavior| b.versions().iter().zip(&played).all(|(now, was)| now > was);
        while !fresh(&self.behavior) && !links.stop.load(Ordering::Relaxed) {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                tracing::debug!("no newer policy arrived; playing on with the current one");
                return;
            }
            match links
                .policies
                .recv_timeout(left.min(std::time::Duration::from_millis(50)))
            {
                Ok(u) => {
                    self.apply_one(links, u);
                    self.apply_policies(links);
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return,
            }
        }
    }

    /// Applies every snapshot that arrived since the last batch (newer versions only).
    fn apply_policies(&mut self, links: &Links) {
        while let Ok(u) = links.policies.try_recv() {
            self.apply_one(links, u);
        }
    }

    /// Applies one snapshot if it is newer than the side's current one.
    fn apply_one(&mut self, links: &Links, u: PolicyUpdate) {
        let side = u.side.index();
        if u.snap.version <= self.behavior.versions()[side] {
            return;
        }
        match self.behavior.set_policy(u.side, &u.snap) {
            Ok(()) => {
                WorkerStats::add(&links.stats.policy_updates, 1);
                links.stats.versions[side].store(u.snap.version.0, Ordering::Relaxed);
                if u.env_steps > self.anneal_base {
                    self.anneal_base = u.env_steps;
                    self.anneal_own = 0;
                }
                tracing::debug!(side, version = u.snap.version.0, "acting with a new policy");
            }
            Err(e) => {
                WorkerStats::add(&links.stats.policies_rejected, 1);
                tracing::warn!(side, version = u.snap.version.0, error = %e, "policy refused");
            }
        }
    }

    fn clear_batch(&mut self) {
        let v = self.behavior.versions();
        self.batch.policy_versions = [v[0].0, v[1].0];
        self.batch.clear();
    }

    /// One step of every environment, appended to the batch (the same columns as the local
    /// loop of `spac_model::selfplay::run`).
    fn step(&mut self, links: &Links) -> Result<(), WorkerError> {
        let explore = self.anneal_base + self.anneal_own;
        let (behavior, log_probs, means, seats) = (
            &mut self.behavior,
            &mut self.log_probs,
            &mut self.means,
            &mut self.seats,
        );
        let pool = seats.any_frozen();
        let step = self.collector.step(|obs, actions| {
            behavior.act(obs, Some(explore), actions, log_probs, means)?;
            if pool {
                seats.act(obs, actions);
            }
            Ok(())
        })?;
        let policy = behavior
            .is_stochastic()
            .then_some((&log_probs[..], &means[..]));
        let b = &mut self.batch;
        if pool {
            let x = &step.experience;
            seats.after_step(x.next_obs, |e| x.terminated[e] || x.truncated[e]);
            let f = FrozenStep {
                frozen: &seats.codes,
                next_actions: &seats.next_actions,
            };
            b.push_frozen(x, policy, f);
        } else {
            b.push(&step.experience, policy);
        }
        let versions = b.policy_versions;
        for f in step.finished {
            self.behavior.episode_ended(f.env);
            WorkerStats::add(&links.stats.episodes, 1);
            let opponent = self.seats.seats[f.env].assignment;
            if opponent.frozen_side().is_some() {
                WorkerStats::add(&links.stats.frozen_episodes, 1);
            }
            let versions = self.seats.versions(f.env, versions);
            self.seats
                .start(f.env, links.opponents.as_deref(), &links.stats);
            self.episode_metrics
                .record(f.summary.returns, f.summary.length);
            if let Some(q) = &links.results {
                q.push(
                    EpisodeResult {
                        returns: f.summary.returns,
                        versions,
                        length: f.summary.length,
                        events: f.summary.events,
                        opponent,
                    },
                    &links.stats,
                );
            }
        }
        self.anneal_own += self.batch.shape.envs as u64;
        Ok(())
    }
}
