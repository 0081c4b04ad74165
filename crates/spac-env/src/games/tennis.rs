//! **Tennis**, after Unity ML-Agents' `Tennis` (paper 5.1): two rackets hit a ball over a net.
//!
//! A side view with gravity (`-y`). The ground is `y = 0`, the court `x in [-L, L]` with a thin
//! static net at `x = 0`; side 0 plays the left half, side 1 the right half. There are no walls.
//! Each racket is a thin kinematic box that the game moves itself (rapier derives its velocity
//! for the contacts); the ball is a dynamic disc with CCD (rackets and net are thin), no damping,
//! no friction, restitution `ball_restitution` against everything (Max combine rule).
//! The ground is no collider: the point ends the step the ball touches it (`y <= radius`), and
//! rackets collide with the ball only (their limits are enforced by the game).
//!
//! Actions, in the player's mirrored frame (`+x` towards the net):
//! - `a[0]`: horizontal velocity `move_speed * a[0]`, the racket clamped to its half with a gap
//!   to the net wider than the ball (`net_clearance`), so the ball can never be pinched;
//! - `a[1]`: jump when on the ground and `a[1] > jump_threshold` (as ML-Agents: vertical speed
//!   `jump_speed`, then a ballistic arc under `gravity` integrated by the game, landing at rest);
//! - `a[2]`: target angle `a[2] * max_angle` (counter-clockwise in the player's frame: positive
//!   tilts the net-facing face upwards), approached at most `turn_speed` rad/s.
//!
//! An episode is one point. The ball is dropped from above a random side's half (the *server*,
//! seeded), with a small random horizontal speed. The point ends (terminated) when the ball
//! touches the ground: the side on whose half it lands loses (it failed to return it); or when
//! it goes out (`|x| > L + out_margin` or `y > ceiling`): the last hitter loses, or the server if
//! nobody has hit it; or when a side hits the ball more than `max_hits_per_side` times (1)
//! before it has been in the other half (a double hit: that side loses). Winner `+1`, loser `-1`; a hitter whose hit sends the ball over the net
//! also gets `over_net_reward` (once per hit), as ML-Agents' `+0.1`. Net bounces are counted as
//! `wall_bounces`. Truncated at `max_steps` with no winner.
//!
//! Observation (9, ML-Agents' current vector), mirrored in `x` for side 1 (`x -> -x`,
//! `vx -> -vx`, angle `-> -angle`): own racket position (2) and velocity (2), ball position (2)
//! and velocity (2), racket angle (1). The opponent is not observed. Extra state (side's frame):
//! last hitter, server, pending over-net bonus (each `+1` own side, `-1` opponent, `0` none) and
//! the fraction of time left.
//!
//! Deviations from ML-Agents: 2-D; metres and seconds with real gravity instead of the Unity
//! scene's units; the racket angle range is wider (±1.2 rad against 55°) so that a racket on
//! the ground can return a vertically falling ball over the net; a racket landing from a jump
//! stops dead instead of bouncing; the point's winner is paid `+1` (ML-Agents only punishes
//! the loser), which makes the game zero-sum apart from the over-net shaping; the double-hit
//! rule (ML-Agents has none: there juggling earns nothing, here it was a safe way never to lose a
//! point, and self-play found it, see `docs/diagnosis.md`).

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier2d::prelude::*;

use crate::games::physics::{self, World};
use crate::policy::unit;
use crate::{Events, Game, GameSpec, Policy, Rgba, Scene, Status, StepInfo};

/// Parameters of Tennis. Lengths in metres, times in seconds, angles in radians.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TennisConfig {
    /// Steps per episode (one point) before truncation.
    pub max_steps: u32,
    /// Seconds per step.
    pub dt: f32,
    /// Gravity (downwards acceleration) for the ball and jumping rackets.
    pub gravity: f32,
    /// Half length `L` of the court: each half spans `|x| <= L`.
    pub half_length: f32,
    /// Beyond `|x| > L + out_margin` the ball is out.
    pub out_margin: f32,
    /// Above this height the ball is out.
    pub ceiling: f32,
    /// Height of the net at `x = 0`.
    pub net_height: f32,
    /// Half width of the net.
    pub net_half_width: f32,
    /// Racket half extents (thin side, long side); the long side is vertical at angle 0.
    pub racket_half_extents: [f32; 2],
    /// Free space kept between the net and a racket's bounding circle (wider than the ball).
    pub net_clearance: f32,
    /// Horizontal racket speed at `|a[0]| = 1`.
    pub move_speed: f32,
    /// Vertical take-off speed of a jump.
    pub jump_speed: f32,
    /// A grounded racket jumps when `a[1]` exceeds this.
    pub jump_threshold: f32,
    /// Racket angle at `|a[2]| = 1`.
    pub max_angle: f32,
    /// Largest racket angular speed.
    pub turn_speed: f32,
    /// Ball radius.
    pub ball_radius: f32,
    /// Ball restitution (Max combine rule, so it applies against rackets and net).
    pub ball_restitution: f32,
    /// The ball is served from height `serve_height[0]..serve_height[1]`.
    pub serve_height: [f32; 2],
    /// Serve distance from the net (`serve_x[0]..serve_x[1]`, on the server's half).
    pub serve_x: [f32; 2],
    /// Largest horizontal serve speed (uniform in `[-v, v]`).
    pub serve_speed: f32,
    /// Rackets start `racket_start[0]..racket_start[1]` from the net.
    pub racket_start: [f32; 2],
    /// Shaping paid to a hitter whose hit sends the ball over the net (once per hit).
    pub over_net_reward: f32,
    /// Hits a side may make before the ball goes over to the other half; one more loses the
    /// point (a double hit, as in real tennis). 0: no limit (the game before 2026-12-17, where
    /// juggling the ball on one's own half until the time limit was a safe way not to lose).
    pub max_hits_per_side: u32,
    /// Solver iterations per step.
    pub solver_iterations: usize,
}

impl Default for TennisConfig {
    fn default() -> Self {
        TennisConfig {
            max_steps: 400,
            dt: 0.02,
            gravity: 9.81,
            half_length: 2.0,
            out_margin: 0.3,
            ceiling: 4.0,
            net_height: 0.35,
            net_half_width: 0.025,
            racket_half_extents: [0.04, 0.2],
            net_clearance: 0.12,
            move_speed: 3.0,
            jump_speed: 3.5,
            jump_threshold: 0.5,
            max_angle: 1.2,
            turn_speed: 8.0,
            ball_radius: 0.05,
            ball_restitution: 0.9,
            serve_height: [1.2, 1.6],
            serve_x: [0.5, 1.5],
            serve_speed: 0.3,
            racket_start: [0.6, 1.4],
            over_net_reward: 0.1,
            max_hits_per_side: 1,
            solver_iterations: 1,
        }
    }
}

/// Observation: own racket position (2), velocity (2), ball position (2), velocity (2), angle (1).
pub const OBS_DIM: usize = 9;
/// Action: move towards the net, jump, racket angle.
pub const ACTION_DIM: usize = 3;
/// Extra state for side `s`: last hitter, server, pending over-net bonus (`+1` own, `-1`
/// opponent, `0` none), fraction of time left.
pub const EXTRA_DIM: usize = 4;

/// The racket's own kinematic state, in world coordinates (the game integrates it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Racket {
    pos: Vector,
    vel: Vector,
    angle: f32,
}

impl Racket {
    /// The same racket reflected in `x` (the other side's frame).
    fn reflected(self) -> Racket {
        Racket {
            pos: Vector::new(-self.pos.x, self.pos.y),
            vel: Vector::new(-self.vel.x, self.vel.y),
            angle: -self.angle,
        }
    }
}

/// `+1` for side 0, `-1` for side 1: the factor that maps world `x` to the side's frame.
fn sign(side: usize) -> f32 {
    if side == 0 { 1.0 } else { -1.0 }
}

/// A side relative to `side`: `+1` itself, `-1` the opponent, `0` none.
fn relative(who: Option<usize>, side: usize) -> f32 {
    who.map_or(0.0, |w| if w == side { 1.0 } else { -1.0 })
}

/// The Tennis game.
pub struct Tennis {
    cfg: TennisConfig,
    spec: GameSpec,
    world: World,
    ball: RigidBodyHandle,
    ball_collider: ColliderHandle,
    net: ColliderHandle,
    bodies: [RigidBodyHandle; 2],
    colliders: [ColliderHandle; 2],
    rackets: [Racket; 2],
    /// Whether the ball touched each racket (and the net) after the previous step.
    touching: [bool; 2],
    /// Hits by each side since the ball was last in the other half.
    hits_on_side: [u32; 2],
    touching_net: bool,
    last_hitter: Option<usize>,
    server: usize,
    /// The side whose latest hit has not yet been paid the over-net bonus.
    bonus_pending: Option<usize>,
    /// Ball `x` after the previous step (to see it cross the net).
    prev_ball_x: f32,
    winner: Option<usize>,
    t: u32,
}

impl Tennis {
    /// A new game (reset with seed 0).
    pub fn new(cfg: TennisConfig) -> Self {
        let spec = GameSpec {
            name: "tennis".into(),
            players: 2,
            players_per_side: 1,
            obs_dim: OBS_DIM,
            action_dim: ACTION_DIM,
            extra_state_dim: EXTRA_DIM,
            max_steps: cfg.max_steps,
            dt: cfg.dt,
            // One point ends the episode (+-1); the over-net bonus is paid at most once a step.
            return_bounds: {
                let t = cfg.max_steps as f32;
                let b = cfg.over_net_reward;
                [-1.0 - t * (-b).max(0.0), 1.0 + t * b.max(0.0)]
            },
        };
        let mut params = physics::fast_params(cfg.dt, cfg.solver_iterations.max(1));
        // CCD for the ball only: it is the one fast body, and the rackets and net are thin.
        params.max_ccd_substeps = 1;
        let mut world = World::new(Vector::new(0.0, -cfg.gravity), params);
        // Bodies are built apart and clear of the net so the sealed template holds no contact.
        let body = RigidBodyBuilder::dynamic()
            .translation(Vector::new(0.0, 2.0))
            .can_sleep(false)
            .ccd_enabled(true)
            .lock_rotations();
        let coll = ColliderBuilder::ball(cfg.ball_radius)
            .restitution(cfg.ball_restitution)
            .restitution_combine_rule(CoefficientCombineRule::Max)
            .friction(0.0);
        let (ball, ball_collider) = world.insert(body, coll);
        let [hx, hy] = cfg.racket_half_extents;
        let mut bodies = [RigidBodyHandle::invalid(); 2];
        let mut colliders = [ColliderHandle::invalid(); 2];
        for i in 0..2 {
            let body = RigidBodyBuilder::kinematic_position_based()
                .translation(Vector::new(-sign(i), cfg.racket_half_extents[1]))
                .can_sleep(false);
            let coll = ColliderBuilder::cuboid(hx, hy)
                .restitution(0.0)
                .friction(0.0);
            (bodies[i], colliders[i]) = world.insert(body, coll);
        }
        let net = world.insert_static(
            ColliderBuilder::cuboid(cfg.net_half_width, cfg.net_height / 2.0)
                .translation(Vector::new(0.0, cfg.net_height / 2.0))
                .restitution(0.0)
                .friction(0.0),
        );
        world.seal();
        let mut game = Tennis {
            cfg,
            spec,
            world,
            ball,
            ball_collider,
            net,
            bodies,
            colliders,
            rackets: [Racket::default(); 2],
            touching: [false; 2],
            hits_on_side: [0; 2],
            touching_net: false,
            last_hitter: None,
            server: 0,
            bonus_pending: None,
            prev_ball_x: 0.0,
            winner: None,
            t: 0,
        };
        game.reset(0);
        game
    }

    /// The game's configuration.
    pub fn config(&self) -> &TennisConfig {
        &self.cfg
    }

    /// Height of a racket's centre when it stands on the ground.
    fn ground_y(&self) -> f32 {
        self.cfg.racket_half_extents[1]
    }

    /// Range of a racket centre's distance from the net.
    fn x_range(&self) -> (f32, f32) {
        let [hx, hy] = self.cfg.racket_half_extents;
        let near = self.cfg.net_half_width + (hx * hx + hy * hy).sqrt() + self.cfg.net_clearance;
        (near, self.cfg.half_length.max(near))
    }

    /// Ball position and velocity (world frame).
    pub fn ball(&self) -> (Vector, Vector) {
        let b = self.world.body(self.ball);
        (b.translation(), b.linvel())
    }

    /// Racket `side`'s position, velocity and angle (world frame).
    pub fn racket(&self, side: usize) -> (Vector, Vector, f32) {
        let r = self.rackets[side];
        (r.pos, r.vel, r.angle)
    }

    /// Places the ball (for tests and scenario set-up).
    pub fn set_ball(&mut self, pos: Vector, vel: Vector) {
        let b = self.world.body_mut(self.ball);
        b.set_translation(pos, true);
        b.set_linvel(vel, true);
        self.prev_ball_x = pos.x;
    }

    /// Places racket `side` (for tests and scenario set-up); the position is not clamped.
    pub fn set_racket(&mut self, side: usize, pos: Vector, vel: Vector, angle: f32) {
        self.rackets[side] = Racket { pos, vel, angle };
        self.world
            .body_mut(self.bodies[side])
            .set_position(Pose::new(pos, angle), true);
    }

    /// Moves racket `side` by one step of `action` (its own frame) and tells rapier where to.
    fn drive(&mut self, side: usize, action: &[f32]) {
        let c = &self.cfg;
        let (m, dt) = (sign(side), c.dt);
        let (near, far) = self.x_range();
        let ground = self.ground_y();
        let r = &mut self.rackets[side];
        // Horizontal: commanded speed, then clamped to the own half (the velocity is what moved).
        let x_own = (m * r.pos.x + c.move_speed * action[0] * dt).clamp(-far, -near);
        r.vel.x = (m * x_own - r.pos.x) / dt;
        r.pos.x = m * x_own;
        // Vertical: jump from the ground, then a ballistic arc (semi-implicit Euler).
        let grounded = r.pos.y <= ground + 1e-5;
        if grounded && action[1] > c.jump_threshold {
            r.vel.y = c.jump_speed;
        }
        if !grounded || r.vel.y > 0.0 {
            r.vel.y -= c.gravity * dt;
            r.pos.y += r.vel.y * dt;
        }
        if r.pos.y <= ground {
            r.pos.y = ground;
            r.vel.y = 0.0;
        }
        // Rotation towards the target angle at bounded angular speed.
        let target = m * action[2] * c.max_angle;
        let turn = c.turn_speed * dt;
        r.angle += (target - r.angle).clamp(-turn, turn);
        let pose = Pose::new(r.pos, r.angle);
        self.world
            .body_mut(self.bodies[side])
            .set_next_kinematic_position(pose);
    }
}

impl Game for Tennis {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let c = &self.cfg;
        let server = rng.random_range(0..2usize);
        let m = sign(server);
        let bx = -m * rng.random_range(c.serve_x[0]..=c.serve_x[1]);
        let by = rng.random_range(c.serve_height[0]..=c.serve_height[1]);
        let bvx = rng.random_range(-c.serve_speed..=c.serve_speed);
        let starts = [
            -rng.random_range(c.racket_start[0]..=c.racket_start[1]),
            rng.random_range(c.racket_start[0]..=c.racket_start[1]),
        ];
        self.world.restore();
        let y = self.ground_y();
        for (side, x) in starts.into_iter().enumerate() {
            self.set_racket(side, Vector::new(x, y), Vector::ZERO, 0.0);
        }
        self.set_ball(Vector::new(bx, by), Vector::new(bvx, 0.0));
        self.server = server;
        self.touching = [false; 2];
        self.hits_on_side = [0; 2];
        self.touching_net = false;
        self.last_hitter = None;
        self.bonus_pending = None;
        self.winner = None;
        self.t = 0;
    }

    fn advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> StepInfo {
        for side in 0..2 {
            self.drive(side, &actions[ACTION_DIM * side..ACTION_DIM * (side + 1)]);
        }
        self.world.step();
        self.t += 1;
        rewards.fill(0.0);
        let mut events = Events::default();
        let (p, _) = self.ball();
        // A hit is the start of a ball-racket contact; a side's count restarts whenever the
        // ball is in the other half.
        let mut double_hit = None;
        for side in 0..2 {
            if sign(side) * p.x > 0.0 {
                self.hits_on_side[side] = 0;
            }
            let now = self
                .world
                .touching(self.ball_collider, self.colliders[side]);
            if now && !self.touching[side] {
                events.hits[side] += 1;
                self.last_hitter = Some(side);
                self.bonus_pending = Some(side);
                self.hits_on_side[side] += 1;
                let max = self.cfg.max_hits_per_side;
                if max > 0 && self.hits_on_side[side] > max {
                    double_hit = Some(side);
                }
            }
            self.touching[side] = now;
        }
        let net = self.world.touching(self.ball_collider, self.net);
        if net && !self.touching_net {
            events.wall_bounces += 1;
        }
        self.touching_net = net;
        // Over-net bonus: the ball crossed x = 0 away from the pending hitter's half.
        if let Some(k) = self.bonus_pending {
            let m = sign(k);
            if m * self.prev_ball_x < 0.0 && m * p.x >= 0.0 {
                rewards[k] += self.cfg.over_net_reward;
                self.bonus_pending = None;
            }
        }
        self.prev_ball_x = p.x;
        let c = &self.cfg;
        let loser = if double_hit.is_some() {
            double_hit
        } else if p.x.abs() > c.half_length + c.out_margin || p.y > c.ceiling || !p.is_finite() {
            Some(self.last_hitter.unwrap_or(self.server))
        } else if p.y <= c.ball_radius {
            Some(if p.x < 0.0 { 0 } else { 1 })
        } else {
            None
        };
        if let Some(l) = loser {
            let w = 1 - l;
            rewards[l] -= 1.0;
            rewards[w] += 1.0;
            events.misses[l] += 1;
            events.scores[w] += 1;
            self.winner = Some(w);
        }
        StepInfo {
            status: Status {
                terminated: loser.is_some(),
                truncated: loser.is_none() && self.t >= self.cfg.max_steps,
            },
            events,
        }
    }

    fn observe(&self, player: usize, out: &mut [f32]) {
        let m = sign(player);
        let r = self.rackets[player];
        let (p, v) = self.ball();
        out.copy_from_slice(&[
            m * r.pos.x,
            r.pos.y,
            m * r.vel.x,
            r.vel.y,
            m * p.x,
            p.y,
            m * v.x,
            v.y,
            m * r.angle,
        ]);
    }

    fn extra_state(&self, side: usize, out: &mut [f32]) {
        let left = 1.0 - self.t as f32 / self.cfg.max_steps.max(1) as f32;
        out.copy_from_slice(&[
            relative(self.last_hitter, side),
            relative(Some(self.server), side),
            relative(self.bonus_pending, side),
            left,
        ]);
    }

    fn mirror(&mut self) {
        let [r0, r1] = self.rackets;
        for (side, r) in [r1.reflected(), r0.reflected()].into_iter().enumerate() {
            self.set_racket(side, r.pos, r.vel, r.angle);
        }
        let (p, v) = self.ball();
        let prev = -self.prev_ball_x;
        self.set_ball(Vector::new(-p.x, p.y), Vector::new(-v.x, v.y));
        self.prev_ball_x = prev;
        let swap = |s: Option<usize>| s.map(|k| 1 - k);
        self.touching.swap(0, 1);
        self.hits_on_side.swap(0, 1);
        self.last_hitter = swap(self.last_hitter);
        self.bonus_pending = swap(self.bonus_pending);
        self.winner = swap(self.winner);
        self.server = 1 - self.server;
    }

    fn elapsed(&self) -> u32 {
        self.t
    }

    fn draw(&self, scene: &mut Scene) {
        let c = &self.cfg;
        let w = c.half_length + c.out_margin + 0.2;
        scene.bounds = [-w, -0.3, w, 2.5];
        scene.rect([0.0, -0.15], [w, 0.15], 0.0, Rgba(200, 190, 160, 255));
        scene.line(
            [-c.half_length, 0.0],
            [c.half_length, 0.0],
            0.02,
            Rgba(250, 250, 250, 255),
        );
        scene.rect(
            [0.0, c.net_height / 2.0],
            [c.net_half_width, c.net_height / 2.0],
            0.0,
            Rgba::WALL,
        );
        for side in 0..2 {
            let r = self.rackets[side];
            scene.rect(
                [r.pos.x, r.pos.y],
                c.racket_half_extents,
                r.angle,
                Rgba::side(side),
            );
        }
        let (p, _) = self.ball();
        scene.circle([p.x, p.y], c.ball_radius, Rgba::BALL);
        if let Some(w) = self.winner {
            scene.score[w] = 1;
        }
    }
}

/// Seconds before impact the scripted racket starts its swing towards the net.
const SWING: f32 = 0.12;
/// Ball speed the scripted swing tops slower balls up towards.
const RALLY_SPEED: f32 = 4.5;
/// Direction (from horizontal, towards the net) the scripted player returns the ball in.
const RETURN_ANGLE: f32 = 0.87;

/// Scripted tennis player, from its own observation only. It predicts when and where the ball
/// meets the middle of its net-facing face (ballistic formulas, default config), tilts that face
/// to the bisector of the reversed incoming direction and a 50° return towards the net, and
/// stands there, swinging into slow balls. When the ball would be out of running reach on the
/// ground, it jumps if that meets the ball earlier within reach.
#[derive(Debug, Clone, Default)]
pub struct Scripted {
    /// The constants the script assumes (the default configuration).
    cfg: TennisConfig,
}

impl Scripted {
    /// `(time, racket x, angle)` at which the face centre meets the ball, with the racket at
    /// height `ry` moving vertically at `vy` (ballistic when `flying`, else staying put).
    fn intercept(&self, obs: &[f32], ry: f32, vy: f32, flying: bool) -> Option<(f32, f32, f32)> {
        let g = self.cfg.gravity;
        let reach = self.cfg.racket_half_extents[0] + self.cfg.ball_radius;
        let (bx, by, bvx, bvy) = (obs[4], obs[5], obs[6], obs[7]);
        // The hitting height depends on the angle and the angle on the incoming velocity.
        let (mut theta, mut t) = (obs[8], 0.0);
        for _ in 0..3 {
            let dy = by - ry - reach * theta.sin();
            t = if flying {
                // Ball and racket fall alike: their height difference changes linearly.
                let closing = vy - bvy;
                if closing <= 1e-3 {
                    return None;
                }
                dy / closing
            } else {
                // A ball already below the hitting height is met where it is (t = 0).
                let disc = bvy * bvy + 2.0 * g * dy;
                if disc < 0.0 {
                    0.0
                } else {
                    (bvy + disc.sqrt()) / g
                }
            }
            .max(0.0);
            let (vx, vy) = (bvx, bvy - g * t);
            let speed = (vx * vx + vy * vy).sqrt().max(1e-3);
            let (dx, dy) = (RETURN_ANGLE.cos(), RETURN_ANGLE.sin());
            let max = self.cfg.max_angle;
            theta = (dy - vy / speed).atan2(dx - vx / speed).clamp(-max, max);
        }
        Some((t, bx + bvx * t - reach * theta.cos(), theta))
    }
}

impl Policy for Scripted {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        let c = &self.cfg;
        let (rx, ry, rvy) = (obs[0], obs[1], obs[3]);
        let (bx, bvx, bvy) = (obs[4], obs[6], obs[7]);
        let ground = c.racket_half_extents[1];
        let (mut target_x, mut angle, mut jump) = (-1.0, 0.6, false);
        if bx < 0.0 || bvx < 0.0 {
            let flying = ry > ground + 1e-3;
            let plan = if flying {
                self.intercept(obs, ry, rvy, true)
                    .or_else(|| self.intercept(obs, ground, 0.0, false))
            } else {
                let walk = self.intercept(obs, ry, 0.0, false);
                let reachable =
                    |(t, x, _): (f32, f32, f32)| (x - rx).abs() <= c.move_speed * t + 0.05;
                let airtime = 2.0 * c.jump_speed / c.gravity;
                match walk {
                    Some(w) if reachable(w) => Some(w),
                    _ => match self.intercept(obs, ry, c.jump_speed, true) {
                        Some(j) if j.0 < airtime && reachable(j) && bvy < 0.0 => {
                            jump = true;
                            Some(j)
                        }
                        _ => walk,
                    },
                }
            };
            if let Some((t, x, theta)) = plan {
                // Wait a little behind the hitting spot and swing into a slow ball during the
                // last `SWING` seconds: that puts back the energy the restitution takes out.
                let (vx, vy) = (bvx, bvy - c.gravity * t);
                let swing = (RALLY_SPEED - (vx * vx + vy * vy).sqrt()).clamp(0.0, 2.0);
                target_x = x - swing * t.min(SWING);
                angle = theta;
            }
        }
        action[0] = unit(12.0 * (target_x - rx));
        action[1] = if jump { 1.0 } else { -1.0 };
        action[2] = unit(angle / c.max_angle);
    }
    fn name(&self) -> &str {
        "scripted-tennis"
    }
}

#[cfg(test)]
mod tests;
