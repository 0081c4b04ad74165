//! `spac bench`: machine-readable throughput figures.

use std::time::{Duration, Instant};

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
