//! The one integration-test binary (ripgrep style): every test runs the real `spac` program.
#![allow(clippy::unwrap_used)]

mod auth;
mod averaged;
mod champion;
mod cli;
mod custom_game;
mod deploy;
mod e2e;
mod env_server;
mod env_train;
mod eval;
mod experiment;
mod export;
mod faults;
mod interrupt;
mod observe;
mod outside;
mod outside_py;
mod plot;
mod pool;
mod runs;
mod trust;
mod util;
