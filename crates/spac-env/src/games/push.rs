//! **Adversarial-Push**, after the multi-agent particle environments' `simple_push` (paper 5.1).
//!
//! Two discs and a landmark on an open plane. Each agent observes only its own velocity and the
//! landmark's position relative to itself (the opponent is not observed) and is paid
//! `R_i = d_j - 2 d_i` every step (`d_i`: distance of agent `i` to the landmark), so it must
//! reach the landmark *and* physically push the opponent away from it.
//!
//! Physics follows the particle environments: force `= sensitivity * action`, velocity update
//! `v <- v (1 - damping) + F / m * dt` applied by us before each physics step, with rapier2d
//! resolving the agents' collisions (rigid contacts, no restitution, no friction) where the
//! particle environments used a soft penalty force.
//!
//! Mirroring: the plane has no sides, so mirroring swaps the two agents' states.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier2d::prelude::*;

use crate::games::physics::{self, World};
use crate::policy::unit;
use crate::{Events, Game, GameSpec, Policy, Rgba, Scene, Status, StepInfo};

/// Parameters of Adversarial-Push. Defaults are the particle environments' values.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PushConfig {
    /// Steps per episode (the particle environments' 25).
    pub max_steps: u32,
    /// Seconds per step.
    pub dt: f32,
    /// Fraction of velocity lost per step.
    pub damping: f32,
    /// Force per unit of action.
    pub sensitivity: f32,
    /// Agent mass.
    pub mass: f32,
    /// Agent disc radius.
    pub agent_radius: f32,
    /// Landmark radius (drawn only; the landmark does not collide).
    pub landmark_radius: f32,
    /// Agents and landmark start uniformly in `[-spawn, spawn]^2`.
    pub spawn: f32,
}

impl Default for PushConfig {
    fn default() -> Self {
        PushConfig {
            max_steps: 25,
            dt: 0.1,
            damping: 0.25,
            sensitivity: 5.0,
            mass: 1.0,
            agent_radius: 0.15,
            landmark_radius: 0.05,
            spawn: 1.0,
        }
    }
}

/// Observation: own velocity (2), landmark relative to self (2).
pub const OBS_DIM: usize = 4;
/// Action: force along x and y.
pub const ACTION_DIM: usize = 2;
/// Extra state for side `s`: own absolute position (2), opponent's (2), landmark's (2).
pub const EXTRA_DIM: usize = 6;

/// The Adversarial-Push game.
pub struct Push {
    cfg: PushConfig,
    spec: GameSpec,
    world: World,
    agents: [RigidBodyHandle; 2],
    colliders: [ColliderHandle; 2],
    landmark: Vector,
    t: u32,
}

/// Bounds of one player's episode return: each step pays `d_other - 2 d_own`, with distances to
/// the landmark at most `D` = the spawn square's diagonal plus what two agents can travel. An
/// agent's velocity per axis stays within `gain / damping` under its own force; a collision can
/// at most hand it the other's speed too, so `2 sqrt(2) gain / damping` bounds its speed.
fn return_bounds(c: &PushConfig) -> [f32; 2] {
    let gain = c.sensitivity / c.mass * c.dt;
    let speed = 2.0 * std::f32::consts::SQRT_2 * gain / c.damping.max(1e-3);
    let travel = c.max_steps as f32 * c.dt * speed;
    let d = 2.0 * std::f32::consts::SQRT_2 * c.spawn + travel;
    let t = c.max_steps as f32;
    [-2.0 * d * t, d * t]
}

impl Push {
    /// A new game (reset with seed 0).
    pub fn new(cfg: PushConfig) -> Self {
        let spec = GameSpec {
            name: "push".into(),
            players: 2,
            players_per_side: 1,
            obs_dim: OBS_DIM,
            action_dim: ACTION_DIM,
            extra_state_dim: EXTRA_DIM,
            max_steps: cfg.max_steps,
            dt: cfg.dt,
            return_bounds: return_bounds(&cfg),
        };
        let mut world = World::new(Vector::ZERO, physics::fast_params(cfg.dt, 1));
        let mut agents = [RigidBodyHandle::invalid(); 2];
        let mut colliders = [ColliderHandle::invalid(); 2];
        for i in 0..2 {
            let body = RigidBodyBuilder::dynamic()
                .lock_rotations()
                .can_sleep(false);
            let coll = ColliderBuilder::ball(cfg.agent_radius)
                .mass(cfg.mass)
                .friction(0.0)
                .restitution(0.0);
            (agents[i], colliders[i]) = world.insert(body, coll);
        }
        world.seal();
        let mut game = Push {
            cfg,
            spec,
            world,
            agents,
            colliders,
            landmark: Vector::ZERO,
            t: 0,
        };
        game.reset(0);
        game
    }

    /// The game's configuration.
    pub fn config(&self) -> &PushConfig {
        &self.cfg
    }

    /// Position of agent `i`.
    pub fn position(&self, i: usize) -> Vector {
        self.world.inner.bodies[self.agents[i]].translation()
    }

    /// Velocity of agent `i`.
    pub fn velocity(&self, i: usize) -> Vector {
        self.world.inner.bodies[self.agents[i]].linvel()
    }

    /// Position of the landmark.
    pub fn landmark(&self) -> Vector {
        self.landmark
    }

    /// Places both agents and the landmark (for tests and scenario set-up).
    pub fn set_state(&mut self, positions: [Vector; 2], velocities: [Vector; 2], landmark: Vector) {
        for i in 0..2 {
            let b = &mut self.world.inner.bodies[self.agents[i]];
            b.set_translation(positions[i], true);
            b.set_linvel(velocities[i], true);
        }
        self.landmark = landmark;
    }

    /// Distance of agent `i` to the landmark.
    pub fn distance(&self, i: usize) -> f32 {
        (self.position(i) - self.landmark).length()
    }
}

impl Game for Push {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let s = self.cfg.spawn;
        let mut pt = || Vector::new(rng.random_range(-s..=s), rng.random_range(-s..=s));
        let (p0, p1, lm) = (pt(), pt(), pt());
        self.world.restore();
        self.set_state([p0, p1], [Vector::ZERO; 2], lm);
        self.t = 0;
    }

    fn advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> StepInfo {
        let c = &self.cfg;
        let keep = 1.0 - c.damping;
        let gain = c.sensitivity / c.mass * c.dt;
        for i in 0..2 {
            let a = Vector::new(actions[2 * i], actions[2 * i + 1]);
            let b = &mut self.world.inner.bodies[self.agents[i]];
            let v = b.linvel() * keep + a * gain;
            b.set_linvel(v, true);
        }
        self.world.step();
        self.t += 1;
        let (d0, d1) = (self.distance(0), self.distance(1));
        rewards[0] = d1 - 2.0 * d0;
        rewards[1] = d0 - 2.0 * d1;
        let mut events = Events::default();
        if self.world.touching(self.colliders[0], self.colliders[1]) {
            events.collisions = 1;
        }
        StepInfo {
            status: Status {
                terminated: false,
                truncated: self.t >= self.cfg.max_steps,
            },
            events,
        }
    }

    fn observe(&self, player: usize, out: &mut [f32]) {
        let v = self.velocity(player);
        let r = self.landmark - self.position(player);
        out.copy_from_slice(&[v.x, v.y, r.x, r.y]);
    }

    fn extra_state(&self, side: usize, out: &mut [f32]) {
        let (p, q, l) = (self.position(side), self.position(1 - side), self.landmark);
        out.copy_from_slice(&[p.x, p.y, q.x, q.y, l.x, l.y]);
    }

    fn mirror(&mut self) {
        let (p, v) = (
            [self.position(1), self.position(0)],
            [self.velocity(1), self.velocity(0)],
        );
        self.set_state(p, v, self.landmark);
    }

    fn elapsed(&self) -> u32 {
        self.t
    }

    fn draw(&self, scene: &mut Scene) {
        scene.bounds = [-2.0, -2.0, 2.0, 2.0];
        scene.line([-2.0, 0.0], [2.0, 0.0], 0.005, Rgba(220, 220, 215, 255));
        scene.line([0.0, -2.0], [0.0, 2.0], 0.005, Rgba(220, 220, 215, 255));
        let l = self.landmark;
        scene.circle([l.x, l.y], self.cfg.landmark_radius.max(0.04), Rgba::BALL);
        for i in 0..2 {
            let p = self.position(i);
            scene.circle([p.x, p.y], self.cfg.agent_radius, Rgba::side(i));
        }
    }
}

/// Scripted push player: a PD controller that drives to the landmark (and so shoves an
/// opponent that is in the way). Uses only its own observation.
#[derive(Debug, Clone, Default)]
pub struct Scripted;

impl Policy for Scripted {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        let (vx, vy, rx, ry) = (obs[0], obs[1], obs[2], obs[3]);
        action[0] = unit(3.0 * rx - 0.6 * vx);
        action[1] = unit(3.0 * ry - 0.6 * vy);
    }
    fn name(&self) -> &str {
        "scripted-push"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::games::testing;

    fn game() -> Push {
        Push::new(PushConfig::default())
    }

    #[test]
    fn rewards_are_d2_minus_twice_d1_every_step() {
        let mut g = game();
        // Agents far apart so that they do not touch; zero actions: only damping acts.
        g.set_state(
            [Vector::new(1.0, 0.0), Vector::new(-1.0, 1.0)],
            [Vector::new(0.4, 0.0), Vector::ZERO],
            Vector::new(0.0, 0.0),
        );
        let step = g.step(&[0.0; 4]).unwrap();
        // v0 = 0.4 * 0.75 = 0.3, x0 = 1.0 + 0.3 * 0.1 = 1.03; agent 1 at rest.
        let d0 = 1.03f32;
        let d1 = 2.0f32.sqrt();
        assert!((g.position(0).x - 1.03).abs() < 1e-5, "{:?}", g.position(0));
        assert!(
            (step.rewards[0] - (d1 - 2.0 * d0)).abs() < 1e-4,
            "{:?}",
            step.rewards
        );
        assert!(
            (step.rewards[1] - (d0 - 2.0 * d1)).abs() < 1e-4,
            "{:?}",
            step.rewards
        );
        // A second step with a full push on agent 1 along +x: v1 = 5 * 0.1 = 0.5, x1 = -0.95.
        let step = g.step(&[0.0, 0.0, 1.0, 0.0]).unwrap();
        let x0 = 1.03 + 0.3 * 0.75 * 0.1;
        let d1 = (0.95f32 * 0.95 + 1.0).sqrt();
        assert!(
            (step.rewards[0] - (d1 - 2.0 * x0)).abs() < 1e-4,
            "{:?}",
            step.rewards
        );
        assert!(
            (step.rewards[1] - (x0 - 2.0 * d1)).abs() < 1e-4,
            "{:?}",
            step.rewards
        );
    }

    #[test]
    fn episode_is_truncated_after_25_steps() {
        testing::assert_time_limit(&mut game(), 25);
    }

    #[test]
    fn a_pushing_agent_moves_the_other() {
        let mut g = game();
        g.set_state(
            [Vector::new(-0.5, 0.0), Vector::new(0.0, 0.0)],
            [Vector::ZERO; 2],
            Vector::new(0.0, 1.5),
        );
        let mut touched = false;
        for _ in 0..15 {
            let s = g.step(&[1.0, 0.0, 0.0, 0.0]).unwrap();
            touched |= s.events.collisions > 0;
        }
        assert!(touched, "the agents never touched");
        assert!(
            g.position(1).x > 0.3,
            "the pushed agent did not move: {:?}",
            g.position(1)
        );
        assert!(
            g.position(0).x < g.position(1).x - 0.29,
            "the agents overlap: {:?} {:?}",
            g.position(0),
            g.position(1)
        );
    }

    #[test]
    fn deterministic_and_seed_dependent() {
        testing::assert_deterministic(&mut || Box::new(game()));
    }

    #[test]
    fn mirroring_swaps_observations() {
        let mut g = game();
        g.reset(3);
        g.step(&[0.3, -0.2, 0.9, 0.1]).unwrap();
        testing::assert_mirror_swaps(&mut g);
        // Push has no sides: observations are egocentric, so shifting the whole world changes
        // nothing an agent sees.
        let (p, v, l) = (
            [g.position(0), g.position(1)],
            [g.velocity(0), g.velocity(1)],
            g.landmark(),
        );
        let (mut o0, mut o1) = ([0.0; 4], [0.0; 4]);
        g.observe(0, &mut o0);
        g.observe(1, &mut o1);
        let shift = Vector::new(0.7, -0.3);
        g.set_state([p[0] + shift, p[1] + shift], v, l + shift);
        let (mut m0, mut m1) = ([0.0; 4], [0.0; 4]);
        g.observe(0, &mut m0);
        g.observe(1, &mut m1);
        for k in 0..4 {
            assert!((m0[k] - o0[k]).abs() < 1e-5 && (m1[k] - o1[k]).abs() < 1e-5);
        }
    }

    #[test]
    fn bad_actions_are_rejected_or_clipped() {
        testing::assert_bad_actions(&mut game());
    }

    #[test]
    fn scripted_beats_random() {
        testing::assert_scripted_beats_random(&mut game(), &mut Scripted, 40, 2.0);
    }
}
