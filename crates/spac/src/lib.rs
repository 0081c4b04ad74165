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
//! - [`train`]: `spac train`, the whole system on one machine with a run directory;
//! - [`league_cli`]: `spac league standings|watch|history|runs|tournament`;
//! - [`render`]: `spac render`, an episode as an animated GIF;
//! - [`export`]: `spac export`, a policy's actor as an ONNX model;
//! - [`plot_cli`]: `spac plot`, learning curves of run directories;
//! - [`probe_cli`]: `spac probe critic`, what a comprehensive critic predicts better;
//! - [`bench`](mod@bench): `spac bench`, machine-readable throughput lines;
//! - [`bench_e2e`]: `spac bench e2e|transport`, local loop vs loopback gRPC, and one stream;
//! - [`bench_env`]: `spac bench env`, an outside environment bridged vs a bare Python loop;
//! - [`bench_league`]: `spac bench league`, the league's database and Standings latency;
//! - [`logging`]: text or JSON log lines carrying role, run and worker.
//!
//! `spac pk`, `spac eval` and `spac experiment` call [`spac_lab::eval`] and
//! [`spac_lab::experiment`]; the run configuration and presets are [`spac_lab::TrainConfig`]
//! and [`spac_lab::presets`].

pub mod bench;
pub mod bench_e2e;
pub mod bench_env;
pub mod bench_league;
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
