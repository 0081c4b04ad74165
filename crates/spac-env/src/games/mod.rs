//! The four games of the paper, one module each, plus the rapier glue they share.
//!
//! Each game module exports its config (`serde`, `Default`), the game type (implementing
//! [`crate::Game`]) and a `Scripted` policy that plays from observations only.

pub mod pong;
pub mod push;
pub mod soccer;
pub mod tennis;

pub(crate) mod physics;

#[cfg(test)]
pub(crate) mod testing;
