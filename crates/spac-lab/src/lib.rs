//! # spac-lab: experiments, evaluation and figures
//!
//! What the `spac` binary's research commands do, as a library: the paper's experiments
//! (`spac experiment`), head-to-head ("PK") evaluation (`spac pk`, `spac eval`), the figures
//! (`spac experiment`, `spac plot`), the TensorBoard event files of `spac train`, and the
//! presets compiled into the binary with the configuration of a whole local run. It uses the
//! games, models and services as libraries; nothing below it knows it exists, and it knows
//! nothing of the command line.
//!
//! # Layout
//! - [`presets`]: the one table of compiled-in presets (`deploy/configs/paper/*.toml`: each
//!   game's `spac train` run and each paper figure) and their loader;
//! - [`train_config`]: [`TrainConfig`], a whole local run (`spac train`), and the roles'
//!   per-game defaults;
//! - [`train`]: `spac train` itself: the league, learner and workers as child processes, the
//!   progress bar, metrics, periodic and final evaluations, the run directory;
//! - [`experiment`]: one paper figure end to end: [`config`](experiment::config), training
//!   runs, evaluations at checkpoints, `results.csv`, the figure and summary;
//! - [`eval`]: PK series between policies ([`eval::PolicyRef`]: random, scripted, files, run
//!   directories, league snapshots), cooperative pairs, their reports;
//! - [`exploit`]: `spac exploit`, a best response trained against any policy with the game's
//!   preset, and its PK curve;
//! - [`service`]: [`service::InProcess`], league, learner and workers in this process over
//!   loopback gRPC (`spac bench e2e`, `spac experiment --service`);
//! - [`plot`]: figures of means with 95% bands, drawn as PNG and SVG;
//! - [`tournament`]: a round-robin PK among stored policies, rated by the league's own fit;
//! - [`curves`]: `spac plot`'s learning curves of run directories (their `metrics.csv`);
//! - [`tensorboard`]: TensorBoard event files (writer and reader).

#![forbid(unsafe_code)]

pub mod curves;
pub mod eval;
pub mod experiment;
pub mod exploit;
pub mod plot;
pub mod presets;
pub mod probe;
pub mod service;
pub mod tensorboard;
pub mod tournament;
pub mod train;
pub mod train_config;

pub use train_config::TrainConfig;
