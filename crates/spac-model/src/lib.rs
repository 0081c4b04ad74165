//! # spac-model: the learning core of SPAC
//!
//! Self-play actor-critic learners in candle, following Liu et al. (Neurocomputing 2021),
//! equations (4)-(8). Each side of a self-play match has an actor that sees only its own
//! player's observation and a critic whose input is an explicit [`CriticInput`] choice:
//! the player's own observation (the self-play DDPG / PPO baselines), the comprehensive state
//! `S` (SPAC with the opponent's observations) or `S` and every player's action (full SPAC).
//!
//! Games against frozen opponents (an opponent pool's stored snapshots, the scripted or the
//! random player in one side's seat; [`spac_core::Transitions::frozen`]) train only the other,
//! *learning* side, its comprehensive critic seeing the opponent's real observations and
//! actions: the DDPG family draws each side's minibatches from the replay entries it learns from
//! and puts the frozen policy's recorded next actions into the learning side's TD target, the
//! PPO family keeps a frozen side's rows out of its losses and advantage normalisation.
//! Self-play rows train both sides, as without pools.
//!
//! A plain library: no async runtime, no networking. The learner service wraps it. Each
//! algorithm's module is ordered config → networks → update → `Trainer` impl → save/load; the
//! modules form no cycle (the shared pieces — networks, optimizer, replay, exploration,
//! checkpoint layout — know no algorithm).
//!
//! # Layout
//! - [`critic`]: [`CriticInput`] and the pure input-assembly functions;
//! - [`nets`]: seeded MLPs, soft updates and copies, and the graph-free forward/backward path
//!   with its AVX2 kernels; [`adam`]: Adam with saveable moments;
//! - [`replay`]: the replay buffer of the self-play tuple (with the frozen opponents' part and
//!   per-side sampling); [`nstep`]: n-step returns in front of it; [`noise`]: Gaussian / OU
//!   noise; [`explore`]: [`Exploration`], the one exploration path (noise or Gaussian sampling,
//!   one annealing clock) of the learners and of [`Behavior`];
//! - [`ddpg`]: self-play DDPG and SPAC-DDPG: config and update, [`ddpg::learner::DdpgLearner`]
//!   (replay and noise), its `Trainer` impl and [`ddpg::save`];
//! - [`checkpoint`]: policy snapshots of an actor and the generic safetensors layout of a side's
//!   training state (each algorithm's `save` module names its networks and optimizers);
//! - [`inference`]: [`inference::FastActor`], candle-free batch-1 inference of a snapshot;
//! - [`evaluator`]: evaluation during training, PK against random and scripted players on a
//!   thread of its own ([`Evaluator`]);
//! - [`ppo`]: self-play PPO and SPAC-PPO, Gaussian actors and value critics ([`ppo::PpoLearner`]),
//!   its `Trainer` impl and [`ppo::save`];
//! - [`collector`]: [`Collector`], the one stepping path (a game, its buffers, each step as an
//!   [`Experience`]) under the local loop and the rollout worker;
//! - [`selfplay`]: the [`SelfPlayLearner`] trait and the local self-play loop;
//! - [`exploit`]: a best response trained against a frozen policy, and its PK curve (the
//!   exploitability of any policy, `spac exploit`);
//! - [`algo`]: [`Algo`], the six algorithms by name;
//! - [`trainers`]: [`AlgoConfig`] (both families' hyper-parameters) and [`new_trainer`];
//! - [`trainer`]: the learner as the service drives it: [`Trainer`], fed workers'
//!   [`spac_core::Transitions`] batches (checked by [`check_batch`]; each family's impl in
//!   `ddpg::trainer` / `ppo::trainer`);
//! - [`behavior`]: [`Behavior`], what a rollout worker runs (both snapshots, exploration).

pub mod adam;
pub mod algo;
pub mod behavior;
pub mod checkpoint;
pub mod collector;
pub mod critic;
pub mod ddpg;
pub mod error;
pub mod evaluator;
pub mod exploit;
pub mod explore;
pub mod inference;
pub mod nets;
pub mod noise;
pub mod nstep;
pub mod ppo;
pub mod probe;
pub mod replay;
pub mod selfplay;
pub mod trainer;
pub mod trainers;

pub use algo::Algo;
pub use behavior::Behavior;
pub use collector::{Collector, Step, batch_shape};
pub use critic::CriticInput;
pub use ddpg::{Ddpg, DdpgConfig, LrSchedule, UpdateStats};
pub use error::{ModelError, Result};
pub use evaluator::{EvalConfig, EvalRequest, Evaluation, Evaluator};
pub use explore::Exploration;
pub use ppo::{Objective, PpoConfig, PpoLearner};
pub use replay::{ReplayBuffer, Transition};
pub use selfplay::{
    Experience, LearnStats, SelfPlay, SelfPlayConfig, SelfPlayLearner, SelfPlayReport,
};
pub use trainer::{Trainer, check_batch};
pub use trainers::{AlgoConfig, new_trainer};
