//! # spac: the command-line front end
//!
//! The `spac` binary is glue: it parses arguments and calls the library crates (the research
//! commands' work lives in `spac-lab`, the services in their own crates). This library half
//! holds the subcommands so that they can be tested without spawning the binary.
//!
//! # Layout
//! - [`cli`]: argument definitions (clap types) and value parsers, used by every command;
//! - [`entry`]: the program's `main` as a function, for programs that register games of
//!   their own first (`examples/custom_game.rs`);
//! - [`dispatch`]: runs a parsed command (nothing else imports it);
//! - [`roles`]: `spac league|learner|worker`, each role alone;
//! - [`train`]: `spac train`'s flags resolved into a run config (the run itself is
//!   [`spac_lab::train`]);
//! - [`league_cli`]: `spac league standings|watch|history|runs|tournament`;
//! - [`render`]: `spac render`, an episode as an animated GIF;
//! - [`export`]: `spac export`, a policy's actor as an ONNX model;
//! - [`plot_cli`]: `spac plot`'s arguments (the curves are [`spac_lab::curves`]);
//! - [`probe_cli`]: `spac probe critic`, what a comprehensive critic predicts better;
//! - [`logging`]: text or JSON log lines carrying role, run and worker.
//!
//! `spac bench` calls [`spac_bench`]; `spac pk`, `spac eval` and `spac experiment` call [`spac_lab::eval`] and
//! [`spac_lab::experiment`]; the run configuration and presets are [`spac_lab::TrainConfig`]
//! and [`spac_lab::presets`].

pub mod cli;
pub mod dispatch;
pub mod entry;
pub mod export;
pub mod league_cli;
pub mod logging;
pub mod plot_cli;
pub mod probe_cli;
pub mod render;
pub mod roles;
pub mod train;
