//! The one integration-test binary (ripgrep style): every test runs the real `spac` program.

mod cli;
mod util;
