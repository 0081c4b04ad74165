//! **Pong**, after roboschool's `RoboschoolPong` (paper 5.1), with the competitive rewards of
//! the paper's Table 1 (`pong`) and the cooperative ones of Table 2 (`pong-coop`).
//!
//! A table `x` in [-1.65, 1.65], `y` in [-1, 1], seen from above. Side walls at `|y| = 1` reflect
//! the ball; there are no walls at the end lines. Player 0 defends the left end line (`x < 0`),
//! player 1 the right one. Each player moves a kinematic paddle with a target velocity
//! `paddle_speed * a`, confined to its own half (paddle centre `|x|` in [0.25, 1.6]) and kept
//! far enough from the side walls that the ball always fits between a paddle's end and a wall
//! (so the ball is never crushed). The paddle's velocity is cut short so that it never leaves
//! that box.
//!
//! Physics (rapier2d): the ball is a dynamic disc with no gravity, no damping, no friction,
//! restitution 1 (combine rule Max) and locked rotation; walls and paddles have restitution 1
//! and no friction. Against walls and resting paddles speed is conserved (the tests check it to
//! 1e-4 over thousands of steps). Continuous collision detection: rapier sweeps a fast ball
//! against the walls, and ball and paddles carry *soft* CCD (predictive contacts as far as they
//! can move in a step) against each other. We do not use rapier's "bullet" CCD: it sweeps the
//! ball against a kinematic paddle standing at its end pose, which stops a ball that has just
//! been hit in front of the paddle chasing it, and lets a paddle driven into a ball jump over
//! it; the tests drive fast paddles into fast balls and see every one come back.
//!
//! A moving paddle adds speed to the ball or takes it away, so after every step we regulate the
//! ball, and document it here because it is our choice, not roboschool's:
//! - its speed is clamped into [`PongConfig::ball_speed`, `PongConfig::max_ball_speed`];
//! - after a paddle bounce its x velocity is at least [`MIN_VX_FRACTION`] of its speed (the
//!   y velocity is shortened to keep the speed), so a ball can never bounce between the side
//!   walls forever. Walls do not change the x velocity, so the bound then holds at all times.
//!
//! Speed: most steps nothing touches the ball. When the boxes swept by the ball and the paddles
//! over the step are apart from each other and from the walls (with a margin), we move every
//! body in a straight line ourselves instead of running rapier's step, which would compute the
//! same motion at several times the cost. A test plays random episodes both ways and checks
//! that they agree.
//!
//! Points: a ball that passes an end line (`|x| > 1.65 + radius`) is a miss of that end's
//! player and is served again from the centre, within 45 degrees of the x axis toward a random
//! side, at `ball_speed`; the episode goes on. Episodes are truncated after `max_steps` (200, the
//! paper's) and never terminate. Rewards per step: on a miss the missing player gets -1 and the
//! other +1 (competitive) or both get -1 (cooperative); in both modes a paddle bounce pays
//! `hit_reward` to the player whose paddle touched the ball (the paper: "both agents get rewards
//! when they catch the ball"; roboschool pays 0.01 |vx|).
//!
//! Bounces are read off the ball's velocity change over a step, since nothing else changes it:
//! a change in `vx` can only come from a paddle (wall normals are along y, friction is zero),
//! and it is credited to the paddle on whose side of the impulse the ball lies (the nearest
//! such paddle); a change in `vy` toward the table near a wall is a wall bounce, any other one a
//! paddle's end. A paddle contact that continues over consecutive steps counts as one bounce.
//!
//! Observation (13) in the player's mirrored frame, where its own end line is at `x = -1.65`
//! (player 1's frame reflects `x` and `vx`): own paddle `x, vx, y, vy`, opponent's paddle
//! `x, vx, y, vy`, ball `x, vx, y, vy`, and the time left `1 - t / max_steps`. These hold the
//! whole physical state, so the comprehensive state needs no extra part (`extra_state_dim` 0);
//! the score so far does not affect future rewards and is left out.
//!
//! Action (2) in the same frame: `a[0] > 0` moves toward the net, `a[1] > 0` toward `+y`.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier2d::prelude::*;

use crate::games::physics::{self, World};
use crate::{Events, Game, GameError, GameSpec, Rgba, Scene, Status, StepInfo};

mod config;
mod scripted;

pub use config::{PongConfig, PongReward};
pub use scripted::Scripted;

/// Half the table's length: the end lines are at `x = ±HALF_LENGTH`.
pub const HALF_LENGTH: f32 = 1.65;
/// Half the table's width: the side walls are at `y = ±HALF_WIDTH`.
pub const HALF_WIDTH: f32 = 1.0;
/// Closest a paddle's centre comes to the net (`|x|`).
pub const PADDLE_MIN_X: f32 = 0.25;
/// Farthest a paddle's centre goes from the net (`|x|`).
pub const PADDLE_MAX_X: f32 = 1.6;
/// Where paddles start (`|x|`, at `y = 0`).
pub const PADDLE_HOME_X: f32 = 1.5;
/// Smallest `|vx|` after a paddle bounce, as a fraction of the ball's speed.
pub const MIN_VX_FRACTION: f32 = 0.3;
/// Serves leave the centre within this angle (radians) of the x axis.
pub const SERVE_ANGLE: f32 = std::f32::consts::FRAC_PI_4;
/// Observation: own paddle (4), opponent's paddle (4), ball (4), time left (1).
pub const OBS_DIM: usize = 13;
/// Action: paddle velocity toward the net and along y.
pub const ACTION_DIM: usize = 2;

/// Clearance between a paddle's end and a side wall beyond the ball's diameter.
const WALL_CLEARANCE: f32 = 0.01;
/// Extra distance kept between bodies for a step to count as free flight.
const FREE_FLIGHT_MARGIN: f32 = 0.05;
/// Velocity changes below this (m/s) are solver round-off, not contacts.
const DV_EPS: f32 = 1e-4;

/// `+1` for side 0, `-1` for side 1: the x axis of a side's mirrored frame.
fn facing(side: usize) -> f32 {
    if side == 0 { 1.0 } else { -1.0 }
}

/// The pong game.
pub struct Pong {
    cfg: PongConfig,
    spec: GameSpec,
    world: World,
    ball: RigidBodyHandle,
    paddles: [RigidBodyHandle; 2],
    rng: Pcg64Mcg,
    /// Whether each paddle touched the ball in the last step (a bounce is counted once).
    touching: [bool; 2],
    /// Each side's points this episode (the opponent's misses).
    points: [u32; 2],
    t: u32,
    /// Skip rapier's step when nothing can touch the ball (see [`Pong::in_free_flight`]).
    shortcut: bool,
}

impl Pong {
    /// A new game (reset with seed 0).
    ///
    /// # Panics
    /// If `cfg` fails [`PongConfig::validate`]; [`Pong::try_new`] returns the error instead.
    pub fn new(cfg: PongConfig) -> Self {
        match Pong::try_new(cfg) {
            Ok(game) => game,
            Err(e) => panic!("{e}"),
        }
    }

    /// A new game (reset with seed 0), or why `cfg` is not playable.
    pub fn try_new(cfg: PongConfig) -> Result<Self, GameError> {
        cfg.validate()?;
        let spec = GameSpec {
            name: match cfg.reward {
                PongReward::Competitive => "pong",
                PongReward::Cooperative => "pong-coop",
            }
            .into(),
            players: 2,
            players_per_side: 1,
            obs_dim: OBS_DIM,
            action_dim: ACTION_DIM,
            extra_state_dim: 0,
            max_steps: cfg.max_steps,
            dt: cfg.dt,
            // At most one point (+-1) and one hit reward per step.
            return_bounds: {
                let t = cfg.max_steps as f32;
                let h = cfg.hit_reward;
                [-t * (1.0 + (-h).max(0.0)), t * (1.0 + h.max(0.0))]
            },
        };
        let params = IntegrationParameters {
            max_ccd_substeps: 1,
            ..physics::fast_params(cfg.dt, 1)
        };
        let mut world = World::new(Vector::ZERO, params);
        let elastic = |c: ColliderBuilder| {
            c.restitution(1.0)
                .restitution_combine_rule(CoefficientCombineRule::Max)
                .friction(0.0)
                .friction_combine_rule(CoefficientCombineRule::Min)
        };
        // Walls: thick slabs beyond |y| = 1, longer than the table so that a ball in a corner
        // beyond an end line still bounces.
        let thick = 0.5;
        for sign in [-1.0, 1.0] {
            let wall = elastic(ColliderBuilder::cuboid(HALF_LENGTH + 1.0, thick))
                .translation(Vector::new(0.0, sign * (HALF_WIDTH + thick)));
            world.insert_static(wall);
        }
        // Soft CCD on ball and paddles, not bullet CCD (see the module doc).
        let reach = |speed: f32| 1.5 * speed * cfg.dt;
        let ball_body = RigidBodyBuilder::dynamic()
            .lock_rotations()
            .soft_ccd_prediction(reach(cfg.max_ball_speed))
            .can_sleep(false);
        let (ball, _) = world.insert(ball_body, elastic(ColliderBuilder::ball(cfg.ball_radius)));
        let [hw, hh] = cfg.paddle_half_extents;
        let paddles = [0, 1].map(|_| {
            let body = RigidBodyBuilder::kinematic_velocity_based()
                .soft_ccd_prediction(reach(cfg.paddle_speed * std::f32::consts::SQRT_2))
                .can_sleep(false);
            world
                .insert(body, elastic(ColliderBuilder::cuboid(hw, hh)))
                .0
        });
        world.seal();
        let mut game = Pong {
            cfg,
            spec,
            world,
            ball,
            paddles,
            rng: Pcg64Mcg::seed_from_u64(0),
            touching: [false; 2],
            points: [0; 2],
            t: 0,
            shortcut: true,
        };
        game.reset(0);
        Ok(game)
    }

    /// The game's configuration.
    pub fn config(&self) -> &PongConfig {
        &self.cfg
    }

    /// Centre of side `s`'s paddle, world frame.
    pub fn paddle(&self, s: usize) -> Vector {
        self.world.body(self.paddles[s]).translation()
    }

    /// Velocity of side `s`'s paddle, world frame.
    pub fn paddle_velocity(&self, s: usize) -> Vector {
        self.world.body(self.paddles[s]).linvel()
    }

    /// Centre of the ball, world frame.
    pub fn ball(&self) -> Vector {
        self.world.body(self.ball).translation()
    }

    /// Velocity of the ball, world frame.
    pub fn ball_velocity(&self) -> Vector {
        self.world.body(self.ball).linvel()
    }

    /// Points of each side in this episode (misses of the other side).
    pub fn points(&self) -> [u32; 2] {
        self.points
    }

    /// Places the paddles and the ball, world frame (for tests and scenario set-up). Paddle
    /// positions are not checked against their boxes; the next step's velocity limit brings a
    /// paddle outside its box straight back.
    pub fn set_state(
        &mut self,
        paddles: [Vector; 2],
        paddle_velocities: [Vector; 2],
        ball: Vector,
        ball_velocity: Vector,
    ) {
        for s in 0..2 {
            let b = self.world.body_mut(self.paddles[s]);
            b.set_translation(paddles[s], true);
            b.set_linvel(paddle_velocities[s], true);
        }
        let b = self.world.body_mut(self.ball);
        b.set_translation(ball, true);
        b.set_linvel(ball_velocity, true);
        self.touching = [false; 2];
    }

    /// Puts the ball in the centre, moving at `ball_speed` within [`SERVE_ANGLE`] of the x axis
    /// toward a random side.
    fn serve(&mut self) {
        let angle = self.rng.random_range(-SERVE_ANGLE..=SERVE_ANGLE);
        let toward = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let v = Vector::new(toward * angle.cos(), angle.sin()) * self.cfg.ball_speed;
        let b = self.world.body_mut(self.ball);
        b.set_translation(Vector::ZERO, true);
        b.set_linvel(v, true);
    }

    /// Sets side `s`'s paddle velocity from its action, cut so the paddle stays in its box.
    fn drive_paddle(&mut self, s: usize, action: &[f32]) {
        let (dt, speed, max_y) = (self.cfg.dt, self.cfg.paddle_speed, self.cfg.paddle_max_y());
        let f = facing(s);
        let (near, far) = (-f * PADDLE_MIN_X, -f * PADDLE_MAX_X);
        let (lo, hi) = (near.min(far), near.max(far));
        let b = self.world.body_mut(self.paddles[s]);
        let p = b.translation();
        let v = Vector::new(f * speed * action[0], speed * action[1]);
        let vx = v.x.clamp((lo - p.x) / dt, (hi - p.x) / dt);
        let vy = v.y.clamp((-max_y - p.y) / dt, (max_y - p.y) / dt);
        b.set_linvel(Vector::new(vx, vy), true);
    }

    /// True when nothing can touch the ball during the next step: the boxes swept by the ball
    /// and by each paddle, grown by [`FREE_FLIGHT_MARGIN`], are apart, and so are the ball's box
    /// and the walls. Nothing then acts on any body, and a step is plain straight motion.
    fn in_free_flight(&self) -> bool {
        let dt = self.cfg.dt;
        let swept = |p: Vector, v: Vector, half: Vector| {
            let q = p + v * dt;
            (p.min(q) - half, p.max(q) + half)
        };
        let r = self.cfg.ball_radius + FREE_FLIGHT_MARGIN;
        let (lo, hi) = swept(self.ball(), self.ball_velocity(), Vector::splat(r));
        if hi.y >= HALF_WIDTH || lo.y <= -HALF_WIDTH {
            return false;
        }
        let half = Vector::from(self.cfg.paddle_half_extents);
        (0..2).all(|s| {
            let (plo, phi) = swept(self.paddle(s), self.paddle_velocity(s), half);
            plo.x > hi.x || phi.x < lo.x || plo.y > hi.y || phi.y < lo.y
        })
    }

    /// One step of straight motion for every body, what rapier does when nothing touches.
    fn fly(&mut self) {
        let dt = self.cfg.dt;
        for h in [self.ball, self.paddles[0], self.paddles[1]] {
            let b = self.world.body_mut(h);
            let p = b.translation() + b.linvel() * dt;
            b.set_translation(p, true);
        }
    }

    /// Which paddle, if any, and whether a wall changed the ball's velocity from `before` to
    /// `after` in the last step (the ball is now at `ball`).
    fn attribute(&self, ball: Vector, before: Vector, after: Vector) -> (Option<usize>, bool) {
        let dv = after - before;
        let r = self.cfg.ball_radius;
        // A wall turns the ball's y velocity from toward it to away from it, near it.
        let reach = before.length().max(after.length()) * self.cfg.dt + 2.0 * r;
        let wall = dv.y.abs() > DV_EPS
            && before.y * ball.y > 0.0
            && after.y * ball.y <= 0.0
            && ball.y.abs() >= HALF_WIDTH - r - reach;
        let paddle = if dv.x.abs() > DV_EPS {
            // Only paddles push along x; the impulse points from the paddle to the ball.
            let dx = |s: usize| ball.x - self.paddle(s).x;
            let pushed_by = (0..2)
                .filter(|&s| dx(s) * dv.x > 0.0)
                .min_by(|&a, &b| dx(a).abs().total_cmp(&dx(b).abs()));
            Some(pushed_by.unwrap_or(if ball.x < 0.0 { 0 } else { 1 }))
        } else if dv.y.abs() > DV_EPS && !wall {
            // A paddle's end: the paddle nearest to the ball.
            let half = Vector::from(self.cfg.paddle_half_extents);
            let gap = |s: usize| {
                ((ball - self.paddle(s)).abs() - half)
                    .max(Vector::ZERO)
                    .length()
            };
            Some(if gap(0) <= gap(1) { 0 } else { 1 })
        } else {
            None
        };
        (paddle, wall)
    }

    /// Applies the speed bounds (and, after a paddle bounce by `hitter`, the minimum `|vx|`).
    fn regulate_ball(&mut self, mut v: Vector, hitter: Option<usize>) {
        let speed = v.length();
        if let Some(s) = hitter {
            let min_vx = MIN_VX_FRACTION * speed;
            if v.x.abs() < min_vx {
                let away = if v.x != 0.0 {
                    v.x.signum()
                } else {
                    (self.ball().x - self.paddle(s).x).signum()
                };
                let vy = (speed * speed - min_vx * min_vx).sqrt();
                v = Vector::new(away * min_vx, if v.y < 0.0 { -vy } else { vy });
            }
        }
        let clamped = speed.clamp(self.cfg.ball_speed, self.cfg.max_ball_speed);
        if clamped != speed {
            // A ball at rest (only a set-up can stop it) is sent along +x.
            v = if speed > 0.0 {
                v * (clamped / speed)
            } else {
                Vector::new(clamped, 0.0)
            };
        }
        if v != self.ball_velocity() {
            self.world.body_mut(self.ball).set_linvel(v, true);
        }
    }
}

impl Game for Pong {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        self.rng = Pcg64Mcg::seed_from_u64(seed);
        self.world.restore();
        let home = [-PADDLE_HOME_X, PADDLE_HOME_X].map(|x| Vector::new(x, 0.0));
        self.set_state(home, [Vector::ZERO; 2], Vector::ZERO, Vector::ZERO);
        self.serve();
        self.points = [0; 2];
        self.t = 0;
    }

    fn advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> StepInfo {
        for s in 0..2 {
            self.drive_paddle(s, &actions[s * ACTION_DIM..(s + 1) * ACTION_DIM]);
        }
        let before = self.ball_velocity();
        if self.shortcut && self.in_free_flight() {
            self.fly();
        } else {
            self.world.step();
        }
        self.t += 1;
        let (ball, after) = (self.ball(), self.ball_velocity());

        let mut events = Events::default();
        rewards.fill(0.0);
        let (hitter, wall) = self.attribute(ball, before, after);
        events.wall_bounces = wall as u32;
        let touching = [hitter == Some(0), hitter == Some(1)];
        for s in 0..2 {
            if touching[s] && !self.touching[s] {
                events.hits[s] = 1;
                rewards[s] += self.cfg.hit_reward;
            }
        }
        self.touching = touching;
        self.regulate_ball(after, hitter);

        let out = HALF_LENGTH + self.cfg.ball_radius;
        let missed = if ball.x < -out {
            Some(0)
        } else if ball.x > out {
            Some(1)
        } else {
            None
        };
        if let Some(s) = missed {
            let o = 1 - s;
            events.misses[s] = 1;
            events.scores[o] = 1;
            self.points[o] += 1;
            match self.cfg.reward {
                PongReward::Competitive => {
                    rewards[s] -= 1.0;
                    rewards[o] += 1.0;
                }
                PongReward::Cooperative => {
                    rewards[0] -= 1.0;
                    rewards[1] -= 1.0;
                }
            }
            self.touching = [false; 2];
            self.serve();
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
        let f = facing(player);
        let mut put = |i: usize, p: Vector, v: Vector| {
            out[i..i + 4].copy_from_slice(&[f * p.x, f * v.x, p.y, v.y]);
        };
        put(0, self.paddle(player), self.paddle_velocity(player));
        put(4, self.paddle(1 - player), self.paddle_velocity(1 - player));
        put(8, self.ball(), self.ball_velocity());
        out[12] = 1.0 - self.t as f32 / self.cfg.max_steps as f32;
    }

    fn extra_state(&self, _side: usize, _out: &mut [f32]) {}

    fn mirror(&mut self) {
        let flip = |v: Vector| Vector::new(-v.x, v.y);
        let paddles = [flip(self.paddle(1)), flip(self.paddle(0))];
        let velocities = [flip(self.paddle_velocity(1)), flip(self.paddle_velocity(0))];
        let touching = [self.touching[1], self.touching[0]];
        self.set_state(
            paddles,
            velocities,
            flip(self.ball()),
            flip(self.ball_velocity()),
        );
        self.touching = touching;
        self.points = [self.points[1], self.points[0]];
    }

    fn elapsed(&self) -> u32 {
        self.t
    }

    fn draw(&self, scene: &mut Scene) {
        let (l, w) = (HALF_LENGTH, HALF_WIDTH);
        scene.bounds = [-l - 0.2, -w - 0.2, l + 0.2, w + 0.2];
        let faint = Rgba(200, 200, 195, 255);
        scene.line([0.0, -w], [0.0, w], 0.01, faint);
        for x in [-l, l] {
            scene.line([x, -w], [x, w], 0.01, faint);
        }
        for y in [-w - 0.02, w + 0.02] {
            scene.line([-l, y], [l, y], 0.04, Rgba::WALL);
        }
        let [hw, hh] = self.cfg.paddle_half_extents;
        for s in 0..2 {
            let p = self.paddle(s);
            scene.rect([p.x, p.y], [hw, hh], 0.0, Rgba::side(s));
        }
        let b = self.ball();
        scene.circle([b.x, b.y], self.cfg.ball_radius, Rgba::BALL);
        scene.score = self.points;
    }
}

#[cfg(test)]
mod tests;
