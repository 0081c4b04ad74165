//! # spac-env: the SPAC paper's four two-sided games on rapier2d
//!
//! Liu et al., "Self-play reinforcement learning with comprehensive critic in computer games"
//! (Neurocomputing 2021) evaluate self-play on four games; this crate implements them as 2-D
//! physics simulations: **push** (Adversarial-Push, from the multi-agent particle environments),
//! **pong** (roboschool's pong, competitive and cooperative reward schemes), **tennis** (Unity
//! ML-Agents' Tennis, side view with gravity) and **soccer** (ML-Agents' SoccerTwos, 2 vs 2).
//!
//! Every game has two sides, continuous actions in [-1, 1], partial observations in each
//! player's mirrored frame (so one policy can play either side, which is what replacing the loser
//! with a copy of the winner needs), and a *comprehensive state* `S` for the critic: all players'
//! observations plus extra state, laid out from one side's point of view.
//!
//! The crate is a plain library: no async runtime, no networking, no neural networks.
//!
//! ```
//! use spac_env::{GameKind, Game};
//! let mut game = GameKind::Push.make();
//! game.reset(7);
//! let step = game.step(&[1.0, 0.0, -1.0, 0.0]).unwrap();
//! assert_eq!(step.rewards.len(), 2);
//! ```
//!
//! # Layout
//! - [`game`]: the [`Game`] trait, [`GameSpec`], [`Status`] (terminated vs truncated);
//! - [`games`]: the four games, each with its config, physics, rewards and scripted policy;
//! - [`vec_game`]: [`VecGame`], N instances with automatic reset into flat buffers;
//! - [`policy`]: the [`Policy`] trait, [`RandomPolicy`], seed derivation;
//! - [`play`]: whole episodes and head-to-head series with fixed policies;
//! - [`pk`]: the paper's PK statistics (means with 95% intervals, wins, draws, losses, metrics);
//! - [`registry`]: [`GameKind`], the built-in games and their scripted policies;
//! - [`def`]: [`GameDef`], a game by name, open to games registered at run time
//!   ([`def::register`]) and to outside environments named by URL ([`def::register_scheme`]);
//! - [`vec_env`]: the [`VecEnv`] trait, what rollout workers step ([`VecGame`] or an outside
//!   environment's own batched stepping);
//! - [`scene`] and [`render`]: frames as shapes, rasterised to RGBA and animated GIFs;
//! - [`events`]: hits, misses, scores, bounces; [`error`]: [`GameError`].

pub mod def;
pub mod error;
pub mod events;
pub mod game;
pub mod games;
pub mod pk;
pub mod play;
pub mod policy;
pub mod registry;
pub mod render;
pub mod scene;
pub mod vec_env;
pub mod vec_game;

pub use def::{GameDef, GameDefBuilder};
pub use error::GameError;
pub use events::Events;
pub use game::{Game, GameSpec, MAX_JOINT_ACTION, SIDES, Status, Step, StepInfo};
pub use pk::{Paired, PkReport, PkSide, pk_report};
pub use play::{
    EpisodeSummary, Matchup, head_to_head, head_to_head_seated, head_to_head_sides, play_episode,
};
pub use policy::{Policy, RandomPolicy, derive_seed, mix64};
pub use registry::GameKind;
pub use scene::{Rgba, Scene, Shape};
pub use vec_env::{Progress, VecEnv};
pub use vec_game::{FinishedEpisode, VecBuffers, VecGame, VecStep};
