//! **Soccer 2 vs 2**, after Unity ML-Agents' `SoccerTwos` (paper 5.1).
//!
//! A top-down walled field `x in [-L, L]`, `y in [-W, W]` (defaults `L = 3`, `W = 2`, metres;
//! no gravity) with a goal mouth `|y| < goal_half_width` (0.6) at each end and a shallow walled
//! goal box (0.4 deep) behind it. Players 0 and 1 (side 0, blue) defend the goal at `x = -L` and
//! attack `+L`; players 2 and 3 (side 1, red) the reverse. Players are dynamic discs (radius
//! 0.15, mass 1) with locked physical rotation and a heading we integrate ourselves; they kick
//! by running into the ball, a lighter (0.2) bouncy (restitution 0.8) damped disc (radius 0.1).
//! Walls are 0.5 thick boxes and the ball has soft CCD (predictive contacts), so it cannot
//! tunnel; there is no friction, so a ball on a wall slides along it.
//!
//! Actions (3, body frame, ML-Agents' three branches made continuous): `a[0]` forward (+) /
//! back (-) at up to `run_speed`, `a[1]` strafe left (+, 90 degrees counter-clockwise of the
//! heading) / right at up to `strafe_speed`, `a[2]` turn counter-clockwise (+) at up to
//! `turn_rate`. The body's velocity is steered toward the commanded velocity with at most
//! `max_accel`, so rapier's contacts let players push the ball and each other.
//!
//! Kick-off (reset): side 0 at `kickoff` facing `+x`, side 1 at the rotated spots facing `-x`,
//! the ball at rest at the centre, all with seeded uniform jitter.
//!
//! Rewards follow ML-Agents: when a goal is scored at step `t` (1-based), each player of the
//! scoring side gets `1 - t / max_steps` and each player of the conceding side `-1`; zero
//! otherwise. The episode terminates on a goal (ball centre past the goal line by a ball radius,
//! i.e. fully in) and is truncated (not terminated) at `max_steps`. An own goal counts for the
//! other side. Events: `scores`/`misses` on a goal, `hits[side]` when one of the side's players
//! starts touching the ball, `wall_bounces` when the ball starts touching a wall, `collisions`
//! in steps where players of opposite sides touch.
//!
//! Shaping potential ([`Game::potential`], used only when training asks for it with
//! [`crate::VecGame::with_shaping`]; the game's rewards above never include it): player `p`'s
//! `Φ = x_ball / L - 0.5 |p - ball| / L` with `x_ball` in its side's frame, i.e. how far the ball
//! has moved toward the goal its side attacks (zero-sum between the sides) minus how far the
//! player is from the ball. Two random teams score about one goal in a hundred 500-step
//! episodes, so the goal reward alone is seen too rarely to learn from; see `docs/diagnosis.md`.
//!
//! Mirroring: side 1's frame is the field rotated by 180 degrees (`(x, y) -> (-x, -y)`, heading
//! `+ pi`, velocities negated), a rotation, so body-frame actions (and the turn direction) need
//! no change. Every vector a player observes is in its side's frame: both sides attack `+x`.
//! [`Game::mirror`] swaps players 0 <-> 2 and 1 <-> 3 under that rotation.
//!
//! Deviations from ML-Agents: a compact 20-value observation with limited vision instead of 336
//! ray-cast values (an entity is seen iff its centre is within `view_radius` and within
//! `view_fov_deg / 2` of the heading); continuous instead of discrete branches; discs instead of
//! cubes; a smaller field and 500 steps of 0.05 s instead of 3000 physics frames.
//!
//! Observation (20), all vectors in the side's (mirrored) **field frame**, not the body frame:
//! own position (2), own velocity (2), heading cos/sin (2); ball position relative to self (2),
//! ball velocity (2), ball visible (1); teammate relative position (2), visible (1); each
//! opponent in player-index order: relative position (2), visible (1). Unseen entries are zero.

use std::f32::consts::{PI, TAU};

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier2d::prelude::*;

use crate::games::physics::{self, World};
use crate::policy::unit;
use crate::{Events, Game, GameSpec, Policy, Rgba, Scene, Status, StepInfo};

/// Parameters of Soccer. Lengths in metres, times in seconds, angles in radians unless stated.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SoccerConfig {
    /// Steps per episode before truncation (500 steps of 0.05 s: 25 s of play).
    pub max_steps: u32,
    /// Seconds per step.
    pub dt: f32,
    /// Rapier solver iterations per step.
    pub solver_iterations: usize,
    /// Half the field's length `L`: goal lines at `x = +-L`.
    pub half_length: f32,
    /// Half the field's width `W`: side walls at `y = +-W`.
    pub half_width: f32,
    /// Half the goal mouth's width.
    pub goal_half_width: f32,
    /// Depth of the goal box behind each goal line.
    pub goal_depth: f32,
    /// Player disc radius.
    pub player_radius: f32,
    /// Player mass (kg).
    pub player_mass: f32,
    /// Top forward/backward speed (m/s) at `|a[0]| = 1`.
    pub run_speed: f32,
    /// Top strafing speed (m/s) at `|a[1]| = 1`.
    pub strafe_speed: f32,
    /// Top turn rate (rad/s) at `|a[2]| = 1`.
    pub turn_rate: f32,
    /// Largest change of a player's velocity per second (m/s^2) while steering.
    pub max_accel: f32,
    /// Ball disc radius.
    pub ball_radius: f32,
    /// Ball mass (kg), lighter than a player.
    pub ball_mass: f32,
    /// Ball restitution against players and walls.
    pub ball_restitution: f32,
    /// Ball linear damping (1/s): rolling resistance.
    pub ball_damping: f32,
    /// Players see entities (centres) at most this far away.
    pub view_radius: f32,
    /// Full width of the view cone around the heading, in degrees.
    pub view_fov_deg: f32,
    /// Kick-off spots of side 0's two players; side 1's are these rotated by 180 degrees.
    pub kickoff: [[f32; 2]; 2],
    /// Uniform jitter (+-) of each kick-off coordinate and of the ball's start coordinates.
    pub jitter: f32,
    /// Uniform jitter (+-) of the kick-off headings.
    pub heading_jitter: f32,
}

impl Default for SoccerConfig {
    fn default() -> Self {
        SoccerConfig {
            max_steps: 500,
            dt: 0.05,
            solver_iterations: 1,
            half_length: FIELD_L,
            half_width: FIELD_W,
            goal_half_width: 0.6,
            goal_depth: 0.4,
            player_radius: 0.15,
            player_mass: 1.0,
            run_speed: RUN,
            strafe_speed: STRAFE,
            turn_rate: 4.0,
            max_accel: 20.0,
            ball_radius: 0.1,
            ball_mass: 0.2,
            ball_restitution: 0.8,
            ball_damping: 0.6,
            view_radius: 4.0,
            view_fov_deg: 150.0,
            kickoff: [[-1.2, 0.6], [-1.2, -0.6]],
            jitter: 0.1,
            heading_jitter: 0.2,
        }
    }
}

// Default field size and speeds: the scripted policy assumes them.
const FIELD_L: f32 = 3.0;
const FIELD_W: f32 = 2.0;
const RUN: f32 = 2.0;
const STRAFE: f32 = 1.5;
/// Wall thickness: thick enough that the fastest ball cannot cross one in a step.
const WALL: f32 = 0.5;

/// Weight of the distance to the ball in [`Game::potential`].
const SHAPING_REACH_WEIGHT: f32 = 0.5;

/// Observation length (see the module docs).
pub const OBS_DIM: usize = 20;
/// Action: forward, strafe, turn.
pub const ACTION_DIM: usize = 3;
/// Extra state: ball position and velocity (4), then each player (own side first, index
/// order) position, velocity, heading cos/sin (6 each), all in the side's frame.
pub const EXTRA_DIM: usize = 28;

/// The Soccer game.
pub struct Soccer {
    cfg: SoccerConfig,
    spec: GameSpec,
    world: World,
    players: [RigidBodyHandle; 4],
    player_colliders: [ColliderHandle; 4],
    ball: RigidBodyHandle,
    ball_collider: ColliderHandle,
    heading: [f32; 4],
    /// Which players touched the ball after the previous step (to count kicks once).
    touching_ball: [bool; 4],
    /// Whether the ball touched a wall after the previous step.
    ball_on_wall: bool,
    cos_half_fov: f32,
    score: [u32; 2],
    t: u32,
}

/// `1` in side 0's frame, `-1` in side 1's (the 180-degree rotation).
fn sign(side: usize) -> f32 {
    if side == 0 { 1.0 } else { -1.0 }
}

/// An angle wrapped to `[-pi, pi]`.
fn wrap(a: f32) -> f32 {
    if a.is_finite() {
        (a + PI).rem_euclid(TAU) - PI
    } else {
        0.0
    }
}

fn dir(angle: f32) -> Vector {
    Vector::new(angle.cos(), angle.sin())
}

/// The walls as boxes `[x0, x1, y0, y1]`: the two side walls, then per end the blocks beside
/// the goal mouth (which also form the goal box's sides) and the goal's back wall.
fn wall_boxes(c: &SoccerConfig) -> [[f32; 4]; 8] {
    let (l, w, g, d) = (c.half_length, c.half_width, c.goal_half_width, c.goal_depth);
    let back = l + d + WALL;
    [
        [-back, back, w, w + WALL],
        [-back, back, -w - WALL, -w],
        [l, back, g, w],
        [l, back, -w, -g],
        [l + d, back, -g, g],
        [-back, -l, g, w],
        [-back, -l, -w, -g],
        [-back, -l - d, -g, g],
    ]
}

impl Soccer {
    /// A new game (reset with seed 0).
    pub fn new(cfg: SoccerConfig) -> Self {
        let spec = GameSpec {
            name: "soccer".into(),
            players: 4,
            players_per_side: 2,
            obs_dim: OBS_DIM,
            action_dim: ACTION_DIM,
            extra_state_dim: EXTRA_DIM,
            max_steps: cfg.max_steps,
            dt: cfg.dt,
            // One goal ends the episode: the scorers get at most 1, the conceders -1.
            return_bounds: [-1.0, 1.0],
        };
        let mut world = World::new(
            Vector::ZERO,
            physics::fast_params(cfg.dt, cfg.solver_iterations.max(1)),
        );
        for [x0, x1, y0, y1] in wall_boxes(&cfg) {
            let c = ColliderBuilder::cuboid((x1 - x0) / 2.0, (y1 - y0) / 2.0)
                .translation(Vector::new((x0 + x1) / 2.0, (y0 + y1) / 2.0))
                .friction(0.0)
                .restitution(0.0);
            world.insert_static(c);
        }
        let mut players = [RigidBodyHandle::invalid(); 4];
        let mut player_colliders = [ColliderHandle::invalid(); 4];
        for p in 0..4 {
            let k = cfg.kickoff[p % 2];
            let at = Vector::new(k[0], k[1]) * sign(p / 2);
            let body = RigidBodyBuilder::dynamic()
                .translation(at)
                .lock_rotations()
                .can_sleep(false);
            let coll = ColliderBuilder::ball(cfg.player_radius)
                .mass(cfg.player_mass)
                .friction(0.0)
                .restitution(0.0);
            (players[p], player_colliders[p]) = world.insert(body, coll);
        }
        // Soft CCD (predictive contacts over the step's motion) keeps the fast ball from
        // passing through players; walls are thick enough on their own.
        let body = RigidBodyBuilder::dynamic()
            .lock_rotations()
            .can_sleep(false)
            .linear_damping(cfg.ball_damping)
            .soft_ccd_prediction(0.3);
        let coll = ColliderBuilder::ball(cfg.ball_radius)
            .mass(cfg.ball_mass)
            .friction(0.0)
            .restitution(cfg.ball_restitution)
            .restitution_combine_rule(CoefficientCombineRule::Max);
        let (ball, ball_collider) = world.insert(body, coll);
        world.seal();
        let cos_half_fov = (cfg.view_fov_deg.to_radians() / 2.0).cos();
        let mut game = Soccer {
            cfg,
            spec,
            world,
            players,
            player_colliders,
            ball,
            ball_collider,
            heading: [0.0; 4],
            touching_ball: [false; 4],
            ball_on_wall: false,
            cos_half_fov,
            score: [0; 2],
            t: 0,
        };
        game.reset(0);
        game
    }

    /// The game's configuration.
    pub fn config(&self) -> &SoccerConfig {
        &self.cfg
    }

    /// Position of player `p` (field frame).
    pub fn player_position(&self, p: usize) -> Vector {
        self.world.body(self.players[p]).translation()
    }

    /// Velocity of player `p` (field frame).
    pub fn player_velocity(&self, p: usize) -> Vector {
        self.world.body(self.players[p]).linvel()
    }

    /// Heading of player `p` in radians (field frame, 0 = facing `+x`).
    pub fn heading(&self, p: usize) -> f32 {
        self.heading[p]
    }

    /// Position of the ball (field frame).
    pub fn ball_position(&self) -> Vector {
        self.world.body(self.ball).translation()
    }

    /// Velocity of the ball (field frame).
    pub fn ball_velocity(&self) -> Vector {
        self.world.body(self.ball).linvel()
    }

    /// Places player `p` (for tests and scenario set-up).
    pub fn set_player(&mut self, p: usize, pos: Vector, vel: Vector, heading: f32) {
        let b = self.world.body_mut(self.players[p]);
        b.set_translation(pos, true);
        b.set_linvel(vel, true);
        self.heading[p] = wrap(heading);
    }

    /// Places the ball (for tests and scenario set-up).
    pub fn set_ball(&mut self, pos: Vector, vel: Vector) {
        let b = self.world.body_mut(self.ball);
        b.set_translation(pos, true);
        b.set_linvel(vel, true);
    }

    /// Writes relative position `rel` (field frame) seen by a player heading along `h` into
    /// `out[..3]` in side frame `s`, with its visibility flag; returns whether it is visible.
    fn sight(&self, h: Vector, rel: Vector, s: f32, out: &mut [f32]) -> bool {
        let dist = rel.length();
        let seen = dist <= self.cfg.view_radius && h.dot(rel) >= self.cos_half_fov * dist;
        let r = if seen { rel * s } else { Vector::ZERO };
        out[..3].copy_from_slice(&[r.x, r.y, seen as u8 as f32]);
        seen
    }
}

impl Game for Soccer {
    fn spec(&self) -> &GameSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let (j, hj) = (self.cfg.jitter.abs(), self.cfg.heading_jitter.abs());
        self.world.restore();
        for p in 0..4 {
            let k = self.cfg.kickoff[p % 2];
            let (dx, dy, dh) = (
                rng.random_range(-j..=j),
                rng.random_range(-j..=j),
                rng.random_range(-hj..=hj),
            );
            let s = sign(p / 2);
            let h = if p < 2 { 0.0 } else { PI };
            self.set_player(
                p,
                Vector::new(k[0] * s + dx, k[1] * s + dy),
                Vector::ZERO,
                h + dh,
            );
        }
        let b = Vector::new(rng.random_range(-j..=j), rng.random_range(-j..=j));
        self.set_ball(b, Vector::ZERO);
        self.touching_ball = [false; 4];
        self.ball_on_wall = false;
        self.score = [0; 2];
        self.t = 0;
    }

    fn advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> StepInfo {
        let c = &self.cfg;
        let max_dv = c.max_accel * c.dt;
        for p in 0..4 {
            let a = &actions[3 * p..3 * p + 3];
            self.heading[p] = wrap(self.heading[p] + a[2] * c.turn_rate * c.dt);
            let f = dir(self.heading[p]);
            let want = f * (a[0] * c.run_speed) + f.perp() * (a[1] * c.strafe_speed);
            let b = &mut self.world.inner.bodies[self.players[p]];
            let v = b.linvel();
            b.set_linvel(v + (want - v).clamp_length_max(max_dv), true);
        }
        self.world.step();
        self.t += 1;

        let mut events = Events::default();
        let (mut touch, mut wall) = ([false; 4], false);
        for pair in self
            .world
            .inner
            .narrow_phase
            .contact_pairs_with(self.ball_collider)
        {
            if !pair.has_any_active_contact() {
                continue;
            }
            let other = if pair.collider1 == self.ball_collider {
                pair.collider2
            } else {
                pair.collider1
            };
            match self.player_colliders.iter().position(|&h| h == other) {
                Some(p) => touch[p] = true,
                None => wall = true,
            }
        }
        for (p, (&now, &before)) in touch.iter().zip(&self.touching_ball).enumerate() {
            if now && !before {
                events.hits[p / 2] += 1;
            }
        }
        if wall && !self.ball_on_wall {
            events.wall_bounces = 1;
        }
        (self.touching_ball, self.ball_on_wall) = (touch, wall);
        let pc = &self.player_colliders;
        if (0..2).any(|i| (2..4).any(|j| self.world.touching(pc[i], pc[j]))) {
            events.collisions = 1;
        }

        let b = self.ball_position();
        let line = self.cfg.half_length + self.cfg.ball_radius;
        let in_mouth = b.y.abs() < self.cfg.goal_half_width;
        let scorer = if in_mouth && b.x > line {
            Some(0)
        } else if in_mouth && b.x < -line {
            Some(1)
        } else {
            None
        };
        rewards.fill(0.0);
        if let Some(s) = scorer {
            events.scores[s] = 1;
            events.misses[1 - s] = 1;
            self.score[s] += 1;
            let win = 1.0 - self.t as f32 / self.cfg.max_steps as f32;
            for (p, r) in rewards.iter_mut().enumerate() {
                *r = if p / 2 == s { win } else { -1.0 };
            }
        }
        let terminated = scorer.is_some();
        StepInfo {
            status: Status {
                terminated,
                truncated: !terminated && self.t >= self.cfg.max_steps,
            },
            events,
        }
    }

    fn observe(&self, player: usize, out: &mut [f32]) {
        let side = player / 2;
        let s = sign(side);
        let (pos, vel, h) = (
            self.player_position(player),
            self.player_velocity(player),
            dir(self.heading[player]),
        );
        let (mp, mv, mh) = (pos * s, vel * s, h * s);
        out[..6].copy_from_slice(&[mp.x, mp.y, mv.x, mv.y, mh.x, mh.y]);
        // Ball: relative position, then velocity, then the flag (the layout of the module docs).
        let mut ball = [0.0; 3];
        let seen = self.sight(h, self.ball_position() - pos, s, &mut ball);
        let bv = if seen {
            self.ball_velocity() * s
        } else {
            Vector::ZERO
        };
        out[6..11].copy_from_slice(&[ball[0], ball[1], bv.x, bv.y, ball[2]]);
        let mate = player ^ 1;
        self.sight(h, self.player_position(mate) - pos, s, &mut out[11..14]);
        for (k, q) in (2 * (1 - side)..2 * (1 - side) + 2).enumerate() {
            self.sight(
                h,
                self.player_position(q) - pos,
                s,
                &mut out[14 + 3 * k..17 + 3 * k],
            );
        }
    }

    fn extra_state(&self, side: usize, out: &mut [f32]) {
        let s = sign(side);
        let (b, v) = (self.ball_position() * s, self.ball_velocity() * s);
        out[..4].copy_from_slice(&[b.x, b.y, v.x, v.y]);
        for (k, p) in [2 * side, 2 * side + 1, 2 * (1 - side), 2 * (1 - side) + 1]
            .into_iter()
            .enumerate()
        {
            let (x, v, h) = (
                self.player_position(p) * s,
                self.player_velocity(p) * s,
                dir(self.heading[p]) * s,
            );
            out[4 + 6 * k..10 + 6 * k].copy_from_slice(&[x.x, x.y, v.x, v.y, h.x, h.y]);
        }
    }

    fn mirror(&mut self) {
        let pos: [Vector; 4] = std::array::from_fn(|p| self.player_position(p));
        let vel: [Vector; 4] = std::array::from_fn(|p| self.player_velocity(p));
        let head = self.heading;
        for p in 0..4 {
            let q = (p + 2) % 4;
            self.set_player(p, -pos[q], -vel[q], head[q] + PI);
        }
        self.set_ball(-self.ball_position(), -self.ball_velocity());
        let t = self.touching_ball;
        self.touching_ball = [t[2], t[3], t[0], t[1]];
        self.score = [self.score[1], self.score[0]];
    }

    fn elapsed(&self) -> u32 {
        self.t
    }

    /// `x_ball / L - 0.5 |player - ball| / L`, the ball's x in `player`'s side frame: the
    /// ball's progress toward the goal that side attacks (shared by teammates, opposite for the
    /// opponents) minus the player's distance to the ball. See the module docs.
    fn potential(&self, player: usize) -> f32 {
        let l = self.cfg.half_length;
        let ball = self.ball_position();
        let progress = sign(player / 2) * ball.x / l;
        let reach = (self.player_position(player) - ball).length() / l;
        progress - SHAPING_REACH_WEIGHT * reach
    }

    fn draw(&self, scene: &mut Scene) {
        let c = &self.cfg;
        let (l, w, g, d) = (c.half_length, c.half_width, c.goal_half_width, c.goal_depth);
        let back = l + d + WALL;
        scene.bounds = [-back, -w - WALL, back, w + WALL];
        scene.score = self.score;
        let line = Rgba(200, 200, 195, 255);
        scene.line([0.0, -w], [0.0, w], 0.02, line);
        for s in [1.0f32, -1.0] {
            // Goal box, tinted with the colour of the side defending it.
            let side = if s < 0.0 { 0 } else { 1 };
            let Rgba(r, gg, b, _) = Rgba::side(side);
            scene.rect(
                [s * (l + d / 2.0), 0.0],
                [d / 2.0, g],
                0.0,
                Rgba(r, gg, b, 70),
            );
            scene.line([s * l, -g], [s * l, g], 0.02, Rgba::side(side));
        }
        for [x0, x1, y0, y1] in wall_boxes(c) {
            scene.rect(
                [(x0 + x1) / 2.0, (y0 + y1) / 2.0],
                [(x1 - x0) / 2.0, (y1 - y0) / 2.0],
                0.0,
                Rgba::WALL,
            );
        }
        for p in 0..4 {
            let (x, h) = (self.player_position(p), dir(self.heading[p]));
            let tip = x + h * (c.player_radius * 1.6);
            scene.circle([x.x, x.y], c.player_radius, Rgba::side(p / 2));
            scene.line([x.x, x.y], [tip.x, tip.y], 0.03, Rgba(30, 30, 30, 255));
        }
        let b = self.ball_position();
        scene.circle([b.x, b.y], c.ball_radius, Rgba::BALL);
    }
}

/// Scripted soccer player, from its own observation only (default field and speeds assumed).
///
/// Without the ball in view it turns in place to find it. With the ball in view it turns to
/// face it and, if its teammate is visible and clearly closer to the ball, defends a spot
/// between the ball and its own goal; otherwise it runs to a point behind the ball on the line
/// from the opponent goal through the ball (around the ball if it is on the wrong side) and,
/// once lined up, drives through the ball toward the goal.
#[derive(Debug, Clone, Default)]
pub struct Scripted;

impl Policy for Scripted {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        let me = Vector::new(obs[0], obs[1]);
        let head = Vector::new(obs[4], obs[5]);
        if obs[10] < 0.5 {
            // Search: turn in place, drifting toward the centre spot when far from it (the
            // ball may be out of view range rather than behind).
            let want = (-me * 2.0).clamp_length_max(RUN * 0.5);
            action.copy_from_slice(&[
                unit(want.dot(head) / RUN),
                unit(want.dot(head.perp()) / STRAFE),
                1.0,
            ]);
            return;
        }
        let rel = Vector::new(obs[6], obs[7]);
        let ball = me + rel;
        let mate_closer =
            obs[13] > 0.5 && (Vector::new(obs[11], obs[12]) - rel).length() + 0.3 < rel.length();
        let target = if mate_closer && rel.length() > 0.6 {
            let own = Vector::new(-FIELD_L, 0.0);
            own + (ball - own).normalize_or_zero() * 0.8_f32.min((ball - own).length())
        } else {
            // Toward the goal; along a side wall the ball is pinned (no friction), so from
            // inside the pitch it can only be pushed along the wall.
            let u = if ball.y.abs() > FIELD_W - 0.3 && ball.x < FIELD_L - 0.6 {
                Vector::X
            } else {
                (Vector::new(FIELD_L, 0.0) - ball).normalize_or(Vector::X)
            };
            let d = me - ball;
            let (along, side) = (d.dot(u), d.dot(u.perp()));
            if along < -0.1 && side.abs() < 0.2 {
                ball + u * 0.6 // lined up: drive through the ball
            } else if along > -0.2 && side.abs() < 0.4 {
                // On the goal side of the ball: go around it rather than push it back.
                let s = if side >= 0.0 { 1.0 } else { -1.0 };
                ball + u.perp() * (0.45 * s) - u * 0.2
            } else {
                ball - u * 0.35
            }
        };
        // Stay on the pitch: a point behind a ball at the wall would lie outside it.
        let lim = Vector::new(FIELD_L - 0.15, FIELD_W - 0.15);
        let target = target.clamp(-lim, lim);
        let want = ((target - me) * 5.0).clamp_length_max(RUN);
        let turn = head.perp_dot(rel).atan2(head.dot(rel));
        action[0] = unit(want.dot(head) / RUN);
        action[1] = unit(want.dot(head.perp()) / STRAFE);
        action[2] = unit(3.0 * turn);
    }

    fn name(&self) -> &str {
        "scripted-soccer"
    }
}

#[cfg(test)]
mod tests;
