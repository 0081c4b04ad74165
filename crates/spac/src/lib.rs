//! # spac: the command-line front end
//!
//! The `spac` binary is glue: it parses arguments and calls the library crates. This library
//! half holds the subcommands so that they can be tested without spawning the binary.
//!
//! # Layout
//! - [`cli`]: argument definitions and dispatch;
//! - [`render`]: `spac render`, an episode as an animated GIF;
//! - [`eval`]: `spac pk` and `spac eval`, head-to-head series with confidence intervals;
//! - [`bench`](mod@bench): `spac bench`, machine-readable throughput lines;
//! - [`bench_e2e`]: `spac bench e2e|transport`, local loop vs loopback gRPC, and one stream;
//! - [`roles`]: `spac league|learner|worker`, each role alone;
//! - [`train`]: `spac train`, the whole system on one machine with a run directory;
//! - [`league_cli`]: `spac league standings|watch|history|runs`;
//! - [`logging`]: text or JSON log lines carrying role, run and worker;
//! - [`plot`]: figures of means with 95% bands, drawn as PNG and SVG;
//! - [`plot_cli`]: `spac plot`, learning curves of run directories;
//! - [`tensorboard`]: TensorBoard event files;
//! - [`experiment`]: `spac experiment`, the paper's figures (training, evaluation, CSV, plots).

pub mod bench;
pub mod bench_e2e;
pub mod bench_league;
pub mod cli;
pub mod eval;
pub mod experiment;
pub mod league_cli;
pub mod logging;
pub mod plot;
pub mod plot_cli;
pub mod render;
pub mod roles;
pub mod tensorboard;
pub mod train;
