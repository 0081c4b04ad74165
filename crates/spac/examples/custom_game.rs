//! A game of one's own, trained by spac: `duel`, two runners on a line racing to a target.
//!
//! A program that registers its games and then calls `spac::entry::main()` *is* spac with
//! those games: every command knows them, and `spac train`'s league, learner and workers (child
//! processes of the same executable) register them too before they parse their arguments.
//!
//! ```sh
//! cargo run --release --example custom_game -- train --game duel --env-steps 20000
//! cargo run --release --example custom_game -- pk runs/<id> random
//! ```
//!
//! The game: each side has one runner on [-1, 1]; a target is drawn at every reset. A runner's
//! action moves it by up to 0.1 a step; each step, a runner earns how much closer to the target
//! it is than the other one (zero-sum). Observations are the runner's own offset to the target
//! and the other runner's, so they mean the same to both sides (mirrored: the winner may be
//! copied into the loser); the comprehensive state adds the target itself.

use spac_env::{Events, Game, GameDef, GameError, GameSpec, Policy, Rgba, Scene, Status, StepInfo};

const STEPS: u32 = 20;

/// The duel's state.
struct Duel {
    spec: GameSpec,
    x: [f32; 2],
    target: f32,
    t: u32,
}

impl Duel {
    fn new() -> Duel {
        Duel {
            spec: spec(),
            x: [0.0; 2],
            target: 0.0,
            t: 0,
        }
    }
}

fn spec() -> GameSpec {
    GameSpec {
        name: "duel".into(),
        players: 2,
        players_per_side: 1,
        obs_dim: 2,
        action_dim: 1,
        extra_state_dim: 1,
        max_steps: STEPS,
        dt: 0.05,
        // At most 2 a step (both ends of the line) for 20 steps.
        return_bounds: [-40.0, 40.0],
    }
}

/// A small, seedable generator (SplitMix64): the same seed, the same episode.
fn uniform(seed: u64, k: u64) -> f32 {
    let x = spac_env::mix64(seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    (x >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
}

impl Game for Duel {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        self.x = [uniform(seed, 1), uniform(seed, 2)];
        self.target = uniform(seed, 3);
        self.t = 0;
    }

    fn advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> StepInfo {
        for (x, a) in self.x.iter_mut().zip(actions) {
            *x = (*x + 0.1 * a).clamp(-1.0, 1.0);
        }
        let d = self.x.map(|x| (x - self.target).abs());
        rewards[0] = d[1] - d[0];
        rewards[1] = d[0] - d[1];
        self.t += 1;
        StepInfo {
            status: Status {
                terminated: false,
                truncated: self.t >= STEPS,
            },
            events: Events::default(),
        }
    }

    fn observe(&self, player: usize, out: &mut [f32]) {
        out[0] = self.x[player] - self.target;
        out[1] = self.x[1 - player] - self.target;
    }

    fn extra_state(&self, _side: usize, out: &mut [f32]) {
        out[0] = self.target;
    }

    fn mirror(&mut self) {
        self.x.swap(0, 1);
    }

    fn elapsed(&self) -> u32 {
        self.t
    }

    fn draw(&self, scene: &mut Scene) {
        scene.line([-1.0, 0.0], [1.0, 0.0], 0.01, Rgba::side(0));
        scene.circle([self.target, 0.0], 0.05, Rgba::side(1));
        for (s, x) in self.x.iter().enumerate() {
            scene.circle([*x, 0.1 * (s as f32 * 2.0 - 1.0)], 0.04, Rgba::side(s));
        }
    }
}

/// Runs straight at the target.
struct Chaser;

impl Policy for Chaser {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        action[0] = (-obs[0] * 10.0).clamp(-1.0, 1.0);
    }

    fn name(&self) -> &str {
        "chaser"
    }
}

fn register() -> Result<(), GameError> {
    let duel = GameDef::builder(spec(), || Box::new(Duel::new()))?
        .scripted(|| Box::new(Chaser))
        .build();
    spac_env::def::register(duel)
}

fn main() -> std::process::ExitCode {
    if let Err(e) = register() {
        eprintln!("error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    spac::entry::main()
}
