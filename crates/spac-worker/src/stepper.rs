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

use spac_core::{FrozenStep, PolicySnapshot, Side, Transitions};
use spac_model::{Behavior, Collector};
use spac_proto::v1::TransitionBatch;
use tokio::sync::mpsc;

use crate::metrics::EpisodeMetrics;
use crate::opponents::OpponentQueue;
use crate::results::{EpisodeResult, ResultQueue};
use crate::session::{first_sequence, new_session};
use crate::{WorkerError, WorkerStats};

mod seats;

use seats::Seats;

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
        game: spac_env::GameDef,
        behavior: Behavior,
        p: StepperParams,
    ) -> Result<Stepper, WorkerError> {
        let collector = Collector::new(&game, p.envs, p.seed, p.shaping)
            .map_err(|e| WorkerError::Config(e.to_string()))?;
        let spec = collector.spec().clone();
        let seats = Seats::new(game, &spec, p.envs, p.seed);
        let n = p.envs;
        let shape = spac_model::batch_shape(&spec, p.batch_steps, n);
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
