//! [`GameKind`]: the games by name, with their default configs and scripted policies.

use std::fmt;
use std::str::FromStr;

use crate::games::pong::{Pong, PongConfig, PongReward};
use crate::games::push::{Push, PushConfig};
use crate::games::soccer::{Soccer, SoccerConfig};
use crate::games::tennis::{Tennis, TennisConfig};
use crate::games::{pong, push, soccer, tennis};
use crate::{Game, GameError, GameSpec, Policy};

/// One of the paper's games, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GameKind {
    /// Adversarial-Push (`push`).
    Push,
    /// Pong with the competitive rewards of the paper's Table 1 (`pong`).
    Pong,
    /// Pong with the cooperative rewards of the paper's Table 2 (`pong-coop`).
    PongCoop,
    /// Tennis (`tennis`).
    Tennis,
    /// 2 vs 2 soccer (`soccer`).
    Soccer,
}

impl GameKind {
    /// Every game, in the paper's order.
    pub const ALL: [GameKind; 5] = [
        GameKind::Push,
        GameKind::Pong,
        GameKind::PongCoop,
        GameKind::Tennis,
        GameKind::Soccer,
    ];

    /// The registry name (`push`, `pong`, `pong-coop`, `tennis`, `soccer`).
    pub fn name(self) -> &'static str {
        match self {
            GameKind::Push => "push",
            GameKind::Pong => "pong",
            GameKind::PongCoop => "pong-coop",
            GameKind::Tennis => "tennis",
            GameKind::Soccer => "soccer",
        }
    }

    /// Every registry name, comma-separated (for error messages and help).
    pub fn names() -> String {
        GameKind::ALL.map(GameKind::name).join(", ")
    }

    /// A new instance with the default config.
    pub fn make(self) -> Box<dyn Game> {
        match self {
            GameKind::Push => Box::new(Push::new(PushConfig::default())),
            GameKind::Pong => Box::new(Pong::new(PongConfig::default())),
            GameKind::PongCoop => Box::new(Pong::new(PongConfig {
                reward: PongReward::Cooperative,
                ..PongConfig::default()
            })),
            GameKind::Tennis => Box::new(Tennis::new(TennisConfig::default())),
            GameKind::Soccer => Box::new(Soccer::new(SoccerConfig::default())),
        }
    }

    /// The game's spec with the default config.
    pub fn spec(self) -> GameSpec {
        self.make().spec().clone()
    }

    /// The game's scripted policy.
    pub fn scripted(self) -> Box<dyn Policy> {
        match self {
            GameKind::Push => Box::new(push::Scripted),
            GameKind::Pong | GameKind::PongCoop => Box::new(pong::Scripted),
            GameKind::Tennis => Box::new(tennis::Scripted::default()),
            GameKind::Soccer => Box::new(soccer::Scripted),
        }
    }
}

impl fmt::Display for GameKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for GameKind {
    type Err = GameError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        GameKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| GameError::UnknownGame {
                name: s.to_string(),
                valid: GameKind::names(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Always the same action: full throttle in one direction (the extremes random play misses).
    struct Constant(f32);

    impl Policy for Constant {
        fn act(&mut self, _obs: &[f32], action: &mut [f32]) {
            action.fill(self.0);
        }
        fn name(&self) -> &str {
            "constant"
        }
    }

    #[test]
    fn played_returns_stay_within_the_stated_bounds() {
        for k in GameKind::ALL {
            let mut game = k.make();
            let spec = game.spec().clone();
            let [lo, hi] = spec.return_bounds;
            assert!(
                lo < 0.0 && hi > 0.0 && lo.is_finite() && hi.is_finite(),
                "{k}: {lo} {hi}"
            );
            let mut widest = [f32::INFINITY, f32::NEG_INFINITY];
            for ep in 0..24u64 {
                let pick = |i: u64| -> Box<dyn Policy> {
                    match i % 4 {
                        0 => Box::new(crate::RandomPolicy::new(ep * 7 + i)),
                        1 => k.scripted(),
                        2 => Box::new(Constant(1.0)),
                        _ => Box::new(Constant(-1.0)),
                    }
                };
                let (mut a, mut b) = (pick(ep), pick(ep / 4 + 1));
                let s = crate::play_episode(game.as_mut(), [&mut a, &mut b], ep, |_| {}).unwrap();
                assert!(s.length <= spec.max_steps, "{k}: {} steps", s.length);
                for r in s.returns {
                    assert!(
                        (lo..=hi).contains(&r),
                        "{k}: return {r} outside [{lo}, {hi}]"
                    );
                    widest = [widest[0].min(r), widest[1].max(r)];
                }
            }
            // Bounds a lie cannot hide in: within 1000x of what play reaches.
            let span = (widest[1] - widest[0]).max(1.0);
            assert!(
                hi - lo <= 1000.0 * span,
                "{k}: [{lo}, {hi}] for play within {widest:?}"
            );
        }
    }

    #[test]
    fn names_round_trip_and_unknown_lists_valid() {
        for k in GameKind::ALL {
            assert_eq!(k.name().parse::<GameKind>().unwrap(), k);
            assert_eq!(k.make().spec().name, k.name());
        }
        let err = "chess".parse::<GameKind>().unwrap_err().to_string();
        assert!(
            err.contains("chess") && err.contains("push, pong, pong-coop, tennis, soccer"),
            "{err}"
        );
    }

    #[test]
    fn specs_are_consistent() {
        for k in GameKind::ALL {
            let s = k.spec();
            assert_eq!(s.players, 2 * s.players_per_side, "{k}");
            assert!(s.joint_action_dim() <= crate::MAX_JOINT_ACTION, "{k}");
            assert_eq!(s.state_dim(), s.players * s.obs_dim + s.extra_state_dim);
            assert!(s.max_steps > 0 && s.dt > 0.0);
        }
        assert_eq!(GameKind::Soccer.spec().players, 4);
    }
}
