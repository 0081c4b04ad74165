//! Game events (hits, misses, goals, bounces) counted per step and per episode.

use std::ops::AddAssign;

/// Counters of what happened during a step (or, summed, an episode).
///
/// Indices of the two-element arrays are sides. The counters are the raw
/// material of the paper's metrics: pong's *paddle bounces* are [`Events::hits`]
/// summed over both sides.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Events {
    /// Ball contacts started by each side's players: paddle bounces (pong), racket hits
    /// (tennis), kicks (soccer), agent-to-agent pushes initiated (push: contacts while moving toward the other).
    pub hits: [u32; 2],
    /// Balls each side failed to return: passed its end line (pong), landed on its half or was
    /// hit out by it (tennis).
    pub misses: [u32; 2],
    /// Points or goals won by each side.
    pub scores: [u32; 2],
    /// Ball bounces off walls (pong side walls, soccer walls, tennis net).
    pub wall_bounces: u32,
    /// Steps during which players of opposite sides were in contact (push, soccer).
    pub collisions: u32,
}

impl Events {
    /// Paddle bounces, the paper's pong metric (Fig. 5): ball contacts by both sides.
    pub fn paddle_bounces(&self) -> u32 {
        self.hits[0] + self.hits[1]
    }

    /// The same events seen with the two sides swapped.
    pub fn swapped(&self) -> Self {
        let sw = |a: [u32; 2]| [a[1], a[0]];
        Events {
            hits: sw(self.hits),
            misses: sw(self.misses),
            scores: sw(self.scores),
            wall_bounces: self.wall_bounces,
            collisions: self.collisions,
        }
    }

    /// True when nothing happened.
    pub fn is_empty(&self) -> bool {
        *self == Events::default()
    }
}

impl AddAssign for Events {
    fn add_assign(&mut self, o: Self) {
        for s in 0..2 {
            self.hits[s] += o.hits[s];
            self.misses[s] += o.misses[s];
            self.scores[s] += o.scores[s];
        }
        self.wall_bounces += o.wall_bounces;
        self.collisions += o.collisions;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn add_and_swap() {
        let mut a = Events {
            hits: [1, 2],
            misses: [0, 1],
            scores: [1, 0],
            wall_bounces: 3,
            collisions: 0,
        };
        a += Events {
            hits: [1, 0],
            ..Events::default()
        };
        assert_eq!(a.hits, [2, 2]);
        assert_eq!(a.paddle_bounces(), 4);
        let s = a.swapped();
        assert_eq!(s.misses, [1, 0]);
        assert_eq!(s.scores, [0, 1]);
        assert_eq!(s.swapped(), a);
    }
}
