//! # spac: the command-line front end
//!
//! The `spac` binary is glue: it parses arguments and calls the library crates. This library
//! half holds the subcommands so that they can be tested without spawning the binary.
//!
//! # Layout
//! - [`cli`]: argument definitions and dispatch;
//! - [`render`]: `spac render`, an episode as an animated GIF;
//! - [`bench`]: `spac bench`, machine-readable throughput lines.

pub mod bench;
pub mod cli;
pub mod render;
