//! A scripted pong player for tests and evaluation.

use super::{HALF_LENGTH, HALF_WIDTH, PongConfig};
use crate::Policy;
use crate::policy::unit;

/// Scripted pong player: holds its paddle a little in front of its end line and moves it to
/// where the ball will cross that line, folding the ball's path at the side walls. When the ball
/// moves away it drifts back to the middle. Uses only its own observation and the default
/// config's speeds.
#[derive(Debug, Clone, Default)]
pub struct Scripted;

impl Scripted {
    /// Distance of the paddle's station in front of its end line.
    const STATION: f32 = 0.2;
}

impl Policy for Scripted {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        let d = PongConfig::default();
        let (px, py) = (obs[0], obs[2]);
        let (bx, bvx, by, bvy) = (obs[8], obs[9], obs[10], obs[11]);
        let station = -HALF_LENGTH + Self::STATION;
        let target_y = if bvx < 0.0 {
            let reach = (bx - station).max(0.0) / -bvx;
            fold(by + bvy * reach, HALF_WIDTH - d.ball_radius)
        } else {
            0.0
        };
        // Reach the target within one step where the speed allows it.
        let gain = 1.0 / (d.paddle_speed * d.dt);
        action[0] = unit(gain * (station - px));
        action[1] = unit(gain * (target_y - py));
    }
    fn name(&self) -> &str {
        "scripted-pong"
    }
}

/// Where a point moving freely along y ends up between mirrors at `±half`.
pub(super) fn fold(y: f32, half: f32) -> f32 {
    let period = 4.0 * half;
    let u = (y + half).rem_euclid(period);
    if u <= 2.0 * half {
        u - half
    } else {
        3.0 * half - u
    }
}
