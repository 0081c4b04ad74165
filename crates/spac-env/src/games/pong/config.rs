//! Pong's configuration: the reward table and the table's, ball's and paddles' parameters.

use super::{HALF_LENGTH, HALF_WIDTH, PADDLE_MAX_X, PADDLE_MIN_X, WALL_CLEARANCE};
use crate::GameError;

/// Which of the paper's two reward tables pong pays.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PongReward {
    /// Table 1: the missing player -1, the other +1 (`pong`).
    #[default]
    Competitive,
    /// Table 2: both players -1 whenever either misses (`pong-coop`).
    Cooperative,
}

/// Parameters of pong. Defaults follow roboschool and the paper where they say something.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PongConfig {
    /// Competitive (Table 1) or cooperative (Table 2) rewards.
    pub reward: PongReward,
    /// Steps per episode (the paper's 200 frames).
    pub max_steps: u32,
    /// Seconds per step.
    pub dt: f32,
    /// Paddle speed for an action of 1 along an axis.
    pub paddle_speed: f32,
    /// Serve speed, and the slowest the ball may go.
    pub ball_speed: f32,
    /// The fastest the ball may go after a moving paddle hit it.
    pub max_ball_speed: f32,
    /// Reward to the player whose paddle bounces the ball.
    pub hit_reward: f32,
    /// Ball radius.
    pub ball_radius: f32,
    /// Paddle half extents along x (thickness) and y (length).
    pub paddle_half_extents: [f32; 2],
}

impl Default for PongConfig {
    fn default() -> Self {
        PongConfig {
            reward: PongReward::Competitive,
            max_steps: 200,
            dt: 0.05,
            paddle_speed: 3.0,
            ball_speed: 2.0,
            max_ball_speed: 4.0,
            hit_reward: 0.1,
            ball_radius: 0.04,
            paddle_half_extents: [0.03, 0.18],
        }
    }
}

impl PongConfig {
    /// Checks that the values describe a playable table.
    pub fn validate(&self) -> Result<(), GameError> {
        let bad = |message: String| {
            Err(GameError::Config {
                game: "pong".into(),
                message,
            })
        };
        let [hw, hh] = self.paddle_half_extents;
        let positive = [
            ("max_steps", self.max_steps as f32),
            ("dt", self.dt),
            ("paddle_speed", self.paddle_speed),
            ("ball_speed", self.ball_speed),
            ("ball_radius", self.ball_radius),
            ("paddle_half_extents[0]", hw),
            ("paddle_half_extents[1]", hh),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return bad(format!("{name} must be a positive number, got {v}"));
        }
        if !(self.max_ball_speed >= self.ball_speed && self.max_ball_speed.is_finite()) {
            return bad(format!(
                "max_ball_speed ({}) must be at least ball_speed ({})",
                self.max_ball_speed, self.ball_speed
            ));
        }
        if !self.hit_reward.is_finite() {
            return bad(format!(
                "hit_reward must be finite, got {}",
                self.hit_reward
            ));
        }
        if self.paddle_max_y() < 0.0 {
            return bad(format!(
                "paddles too long for the table: half length {hh} + ball diameter {} must stay below {}",
                2.0 * self.ball_radius,
                HALF_WIDTH - WALL_CLEARANCE
            ));
        }
        if hw + self.ball_radius >= PADDLE_MIN_X || PADDLE_MAX_X + hw > HALF_LENGTH {
            return bad(format!(
                "paddle half thickness {hw} and ball radius {} do not fit",
                self.ball_radius
            ));
        }
        Ok(())
    }

    /// Largest `|y|` of a paddle's centre: the ball always fits between its end and a wall.
    pub(super) fn paddle_max_y(&self) -> f32 {
        HALF_WIDTH - self.paddle_half_extents[1] - 2.0 * self.ball_radius - WALL_CLEARANCE
    }
}
