//! # spac-bench: the measurements behind `spac bench`
//!
//! Machine-readable throughput lines (`bench <what> key=value ...`) for the games, the learning
//! core, the whole service and the league, as a library the `spac` binary calls: games and
//! training throughput, update and inference costs (this module); [`e2e`], the local loop
//! against league, learner and workers over loopback gRPC, and one transition stream
//! ([`e2e::transport`]); [`env`], an outside environment bridged against a bare Python loop;
//! [`league`], the league's durable ingest and how its database and Standings grow. Speed and
//! memory targets are checked here, never by timed unit tests.

use std::time::{Duration, Instant};

pub mod e2e;
pub mod env;
pub mod league;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use spac_env::{GameKind, VecBuffers, VecGame};

/// Throughput of one game in a [`VecGame`].
#[derive(Debug, Clone, PartialEq)]
pub struct GameThroughput {
    /// Which game.
    pub game: GameKind,
    /// Instances stepped together.
    pub envs: usize,
    /// Environment steps per second (one step of one instance = one env-step).
    pub env_steps_per_s: f64,
    /// Episodes finished during the measurement.
    pub episodes: u64,
}

impl GameThroughput {
    /// The machine-readable line `bench games game=<name> env_steps_per_s=<N> ...`.
    pub fn line(&self) -> String {
        format!(
            "bench games game={} env_steps_per_s={:.0} envs={} episodes={}",
            self.game, self.env_steps_per_s, self.envs, self.episodes
        )
    }
}

/// Steps a [`VecGame`] of `envs` instances of `game` on the calling thread with uniformly random
/// actions (pre-generated, as the Python peer does) for at least `min_time`, after a short
/// warm-up. The full step is timed: physics, observations, comprehensive states, rewards,
/// auto-reset.
pub fn games(
    game: GameKind,
    envs: usize,
    min_time: Duration,
    seed: u64,
) -> anyhow::Result<GameThroughput> {
    let mut vg = VecGame::new(envs, seed, || game.make());
    let spec = vg.spec().clone();
    let mut buf = VecBuffers::new(&spec, envs);
    let per_step = envs * spec.joint_action_dim();
    const CHUNK: usize = 64;
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let actions: Vec<f32> = (0..CHUNK * per_step)
        .map(|_| rng.random_range(-1.0..=1.0))
        .collect();
    let mut k = 0;
    let mut step = |vg: &mut VecGame, buf: &mut VecBuffers| -> anyhow::Result<u64> {
        let a = &actions[k * per_step..(k + 1) * per_step];
        k = (k + 1) % CHUNK;
        vg.step(a, buf.view())?;
        Ok(vg.finished().len() as u64)
    };
    for _ in 0..200 {
        step(&mut vg, &mut buf)?;
    }
    let (mut steps, mut episodes) = (0u64, 0u64);
    let t0 = Instant::now();
    while t0.elapsed() < min_time {
        for _ in 0..50 {
            episodes += step(&mut vg, &mut buf)?;
        }
        steps += 50 * envs as u64;
    }
    let secs = t0.elapsed().as_secs_f64();
    Ok(GameThroughput {
        game,
        envs,
        env_steps_per_s: steps as f64 / secs,
        episodes,
    })
}

/// Median, 10th and 90th percentile of microsecond timings.
fn percentiles(mut us: Vec<f64>) -> (f64, f64, f64) {
    us.sort_by(f64::total_cmp);
    let at = |q: f64| us[((us.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.1), at(0.9))
}

/// The shapes of the PyTorch peer (`maddpg_update_torch.py`): 2 players, observation 16 and
/// action 2 each, no extra state, so the full-SPAC critic sees 2x16 + 2x2 = 36 inputs.
pub fn peer_spec() -> spac_env::GameSpec {
    spac_env::GameSpec {
        name: "bench-maddpg".into(),
        players: 2,
        players_per_side: 1,
        obs_dim: 16,
        action_dim: 2,
        extra_state_dim: 0,
        max_steps: 25,
        dt: 0.1,
        return_bounds: [-1e3, 1e3],
    }
}

/// One line of `spac bench model`.
#[derive(Debug, Clone, PartialEq)]
pub struct UpdateTiming {
    /// Transitions per update.
    pub batch: usize,
    /// Median microseconds of one side's update.
    pub one_side_us: f64,
    /// Median microseconds of updating both sides, each from its own minibatch.
    pub two_sides_us: f64,
    /// Median µs of [`spac_model::Ddpg::update_pair`]: both sides from one minibatch (what
    /// training runs while no replay entry was played against a frozen opponent).
    pub pair_us: f64,
    /// Median µs of `update_pair` on the same entries with a third of them played by a frozen
    /// side 1 and a third by a frozen side 0 (an opponent pool's games): each side then samples
    /// its own minibatch from the entries it learns from.
    pub pair_frozen_us: f64,
    /// 10th / 90th percentile of one side's update.
    pub p10_p90: (f64, f64),
}

/// Times SPAC-DDPG updates (critic TD step + actor step through the critic + soft updates,
/// replay sampling and batch assembly included) on the PyTorch peer's shapes.
pub fn model_updates(batch: usize, updates: usize, warmup: usize) -> anyhow::Result<UpdateTiming> {
    use spac_model::{Ddpg, DdpgConfig, ReplayBuffer, Transition};
    let spec = peer_spec();
    let mut rng = Pcg64Mcg::seed_from_u64(0);
    let mut replay = ReplayBuffer::new(&spec, 8192)?;
    let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..=1.0)).collect() };
    for _ in 0..8192 {
        let (o, a, r, n) = (v(32), v(4), v(2), v(32));
        replay.push(&Transition {
            obs: &o,
            extra: &[],
            actions: &a,
            rewards: &r,
            next_obs: &n,
            next_extra: &[],
            terminated: false,
        })?;
    }
    // The same entries, a third of them against a frozen side 1, a third against a frozen side 0.
    let mut pooled = ReplayBuffer::new(&spec, 8192)?;
    let next = v(4);
    for i in 0..8192 {
        let frozen = [
            None,
            Some(spac_core::Side::Zero),
            Some(spac_core::Side::One),
        ][i % 3]
            .map(|side| spac_model::replay::Frozen {
                side,
                next_actions: &next,
            });
        pooled.push_entry(&replay.get(i), 1, frozen)?;
    }
    let cfg = DdpgConfig {
        batch_size: batch,
        ..DdpgConfig::default()
    };
    let mut d = Ddpg::new(&spec, cfg, 0)?;
    for _ in 0..warmup {
        d.update(0, &replay)?;
    }
    let mut one = Vec::with_capacity(updates);
    for _ in 0..updates {
        let t = Instant::now();
        d.update(0, &replay)?;
        one.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let mut two = Vec::with_capacity(updates / 2);
    for _ in 0..updates / 2 {
        let t = Instant::now();
        d.update(0, &replay)?;
        d.update(1, &replay)?;
        two.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let mut pair = Vec::with_capacity(updates / 2);
    for _ in 0..updates / 2 {
        let t = Instant::now();
        d.update_pair(&replay)?;
        pair.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let mut pair_frozen = Vec::with_capacity(updates / 2);
    for _ in 0..updates / 2 {
        let t = Instant::now();
        d.update_pair(&pooled)?;
        pair_frozen.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let (m, p10, p90) = percentiles(one);
    Ok(UpdateTiming {
        batch,
        one_side_us: m,
        two_sides_us: percentiles(two).0,
        pair_us: percentiles(pair).0,
        pair_frozen_us: percentiles(pair_frozen).0,
        p10_p90: (p10, p90),
    })
}

/// Median microseconds of one batch-1 actor forward through candle (`Ddpg::act`) and through
/// the candle-free [`spac_model::inference::FastActor`] that workers use. Calls are timed in
/// groups of 100 so the clock's own cost does not count.
pub fn actor_b1(n: usize) -> anyhow::Result<(f64, f64)> {
    use spac_model::{Ddpg, DdpgConfig};
    const GROUP: usize = 100;
    let spec = peer_spec();
    let d = Ddpg::new(&spec, DdpgConfig::default(), 0)?;
    let obs: Vec<f32> = (0..16).map(|i| i as f32 * 0.05 - 0.4).collect();
    let mut out = [0.0f32; 2];
    let groups = (n / GROUP).max(2);
    let mut candle = Vec::with_capacity(groups);
    for k in 0..groups + groups / 10 {
        let t = Instant::now();
        for _ in 0..GROUP {
            d.act(0, &obs, &mut out)?;
        }
        if k >= groups / 10 {
            candle.push(t.elapsed().as_secs_f64() * 1e6 / GROUP as f64);
        }
    }
    let snap = spac_model::checkpoint::deterministic_snapshot(
        "bench",
        &d.side(0).actor,
        spac_core::PolicyVersion(0),
    )?;
    let mut fast = spac_model::inference::FastActor::from_snapshot(&snap)?;
    let mut plain = Vec::with_capacity(groups);
    for k in 0..groups + groups / 10 {
        let t = Instant::now();
        for _ in 0..GROUP {
            fast.act_into(std::hint::black_box(&obs), &mut out);
        }
        if k >= groups / 10 {
            plain.push(t.elapsed().as_secs_f64() * 1e6 / GROUP as f64);
        }
    }
    Ok((percentiles(candle).0, percentiles(plain).0))
}

/// Times SPAC-PPO's update on the peer's shapes: a rollout of `rollout` steps x 8 environments
/// is collected with synthetic observations, then the update (GAE, one epoch of minibatches for
/// both sides) is timed. Returns microseconds per minibatch step of one side.
pub fn ppo_update(minibatch: usize, rollout: usize, repeats: usize) -> anyhow::Result<f64> {
    use spac_model::selfplay::{Experience, SelfPlayLearner};
    use spac_model::{PpoConfig, PpoLearner};
    let spec = peer_spec();
    let envs = 8;
    let cfg = PpoConfig {
        rollout,
        minibatch,
        epochs: 1,
        ..PpoConfig::default()
    };
    let mut ppo = PpoLearner::new(&spec, cfg, 0)?;
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let n_obs = envs * spec.players * spec.obs_dim;
    let mut actions = vec![0.0; envs * spec.joint_action_dim()];
    let (term, trunc) = (vec![false; envs], vec![false; envs]);
    let mut times = Vec::new();
    let mut obs: Vec<f32> = (0..n_obs).map(|_| rng.random_range(-1.0..=1.0)).collect();
    while times.len() < repeats {
        ppo.act(&obs, true, &mut actions)?;
        let next: Vec<f32> = (0..n_obs).map(|_| rng.random_range(-1.0..=1.0)).collect();
        let rewards: Vec<f32> = (0..envs * spec.players)
            .map(|_| rng.random_range(-1.0..=1.0))
            .collect();
        let exp = Experience {
            obs: &obs,
            extra: &[],
            actions: &actions,
            rewards: &rewards,
            next_obs: &next,
            next_extra: &[],
            terminated: &term,
            truncated: &trunc,
        };
        let t = Instant::now();
        let stats = ppo.record(&exp)?;
        let us = t.elapsed().as_secs_f64() * 1e6;
        if let Some(s) = stats
            && s.updates > 0
        {
            times.push(us / s.updates as f64);
        }
        obs = next;
    }
    Ok(percentiles(times).0)
}

/// One line of `spac bench train`.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainThroughput {
    /// Which game.
    pub game: GameKind,
    /// The preset's algorithm.
    pub algo: spac_model::Algo,
    /// Environment steps per second of the whole loop (acting, stepping, storing, training).
    pub env_steps_per_s: f64,
    /// Gradient steps (both sides) per second.
    pub updates_per_s: f64,
    /// Environment steps measured.
    pub env_steps: u64,
}

impl TrainThroughput {
    /// `bench train game=<g> algo=<a> env_steps_per_s=<N> updates_per_s=<N>`.
    pub fn line(&self) -> String {
        format!(
            "bench train game={} algo={} env_steps_per_s={:.0} updates_per_s={:.0} env_steps={}",
            self.game, self.algo, self.env_steps_per_s, self.updates_per_s, self.env_steps
        )
    }
}

/// The local self-play training loop of `game` at its committed `spac train` preset (algorithm,
/// model, update ratio, batch, environments, replacement rule), on the calling thread with one
/// update thread. The warm-up (the steps before the first update, then as many again) is not
/// timed; then at least `min_time` of training is.
pub fn train(game: GameKind, min_time: Duration, seed: u64) -> anyhow::Result<TrainThroughput> {
    use spac_model::{SelfPlay, SelfPlayConfig};
    let cfg = spac_lab::TrainConfig::for_game(game.name())?;
    let spec = game.spec();
    let mut model = cfg.learner.model.clone();
    model.ddpg.update_threads = 1;
    let mut trainer = spac_model::new_trainer(cfg.algo, &spec, &model, seed)?;
    let sp_cfg = SelfPlayConfig {
        envs: cfg.worker.envs,
        env_steps: u64::MAX,
        replacement: cfg.learner.replacement.clone(),
        seed,
        shaping: cfg.worker.shaping,
    };
    let mut sp = SelfPlay::new(game, &spec, &sp_cfg)?;
    let stage = (512 * sp_cfg.envs as u64).max(4096);
    let warmup = if cfg.algo.is_ppo() {
        4 * (model.ppo.rollout * sp_cfg.envs) as u64
    } else {
        2 * model.ddpg.warmup_steps.max(1000)
    };
    sp.advance(trainer.learner(), warmup, |_| {})?;
    let (steps0, updates0) = (sp.env_steps(), sp.report().updates);
    let t0 = Instant::now();
    while t0.elapsed() < min_time {
        let target = sp.env_steps() + stage;
        sp.advance(trainer.learner(), target, |_| {})?;
    }
    let secs = t0.elapsed().as_secs_f64();
    let (steps, updates) = (sp.env_steps() - steps0, sp.report().updates - updates0);
    Ok(TrainThroughput {
        game,
        algo: cfg.algo,
        env_steps_per_s: steps as f64 / secs,
        updates_per_s: updates as f64 / secs,
        env_steps: steps,
    })
}
