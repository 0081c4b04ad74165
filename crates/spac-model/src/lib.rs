//! # spac-model: the learning core of SPAC
//!
//! Self-play actor-critic learners in candle, following Liu et al. (Neurocomputing 2021),
//! equations (4)-(8). Each side of a self-play match has an actor that sees only its own
//! player's observation and a critic whose input is an explicit [`CriticInput`] choice:
//! the player's own observation (the self-play DDPG / PPO baselines), the comprehensive state
//! `S` (SPAC with the opponent's observations) or `S` and every player's action (full SPAC).
//!
//! A plain library: no async runtime, no networking. The learner service wraps it.
//!
//! # Layout
//! - [`critic`]: [`CriticInput`] and the pure input-assembly functions;
//! - [`nets`]: seeded MLPs, soft updates and copies; [`adam`]: Adam with saveable moments;
//! - [`replay`]: the replay buffer of the self-play tuple; [`noise`]: Gaussian / OU exploration;
//! - [`ddpg`]: self-play DDPG and SPAC-DDPG ([`ddpg::learner::DdpgLearner`] adds replay and noise);
//! - [`checkpoint`]: policy snapshots and complete training states in safetensors;
//! - [`inference`]: [`inference::FastActor`], candle-free batch-1 inference of a snapshot;
//! - [`evaluator`]: evaluation during training, PK against random and scripted players on a
//!   thread of its own ([`Evaluator`]);
//! - [`ppo`]: self-play PPO and SPAC-PPO, Gaussian actors and value critics ([`ppo::PpoLearner`]);
//! - [`collector`]: [`Collector`], the one stepping path (a game, its buffers, each step as an
//!   [`Experience`]) under the local loop and the rollout worker;
//! - [`selfplay`]: the [`SelfPlayLearner`] trait and the local self-play loop;
//! - [`algo`]: [`Algo`], the six algorithms by name, and [`AlgoConfig`];
//! - [`distributed`]: the same split for the service: [`Trainer`] (fed worker [`Segment`]s) and
//!   [`new_trainer`];
//! - [`behavior`]: [`Behavior`], what a rollout worker runs (both snapshots, exploration).

pub mod adam;
pub mod algo;
pub mod behavior;
pub mod checkpoint;
pub mod collector;
pub mod critic;
pub mod ddpg;
pub mod distributed;
pub mod error;
pub mod evaluator;
pub mod inference;
mod matmul;
pub mod nets;
pub mod noise;
pub mod nstep;
pub mod ppo;
pub mod replay;
pub mod selfplay;

pub use algo::{Algo, AlgoConfig};
pub use behavior::Behavior;
pub use collector::{Collector, Step};
pub use critic::CriticInput;
pub use ddpg::{Ddpg, DdpgConfig, LrSchedule, UpdateStats};
pub use distributed::{Segment, Trainer, new_trainer};
pub use error::{ModelError, Result};
pub use evaluator::{EvalConfig, EvalRequest, Evaluation, Evaluator};
pub use ppo::{Objective, PpoConfig, PpoLearner};
pub use replay::{ReplayBuffer, Transition};
pub use selfplay::{
    Experience, LearnStats, SelfPlay, SelfPlayConfig, SelfPlayLearner, SelfPlayReport,
};
