//! # spac-core: plain types shared by the learner and the league
//!
//! The self-play coordinator (the league) decides *when* a side is replaced; the learner decides
//! *how* (copying networks). Both need the same vocabulary and the same rule, and the league must
//! not depend on a tensor library, so the vocabulary lives here, free of candle, tokio and tonic.
//!
//! # Layout
//! - [`Side`], [`PolicyVersion`], [`MatchResult`]: who played, with which weights, and the outcome;
//! - [`replacement`]: the paper's rule "if one agent beats another by a certain score, its opponent
//!   is replaced with the winner", over a window of episode results;
//! - [`tensor_file`]: named f32 tensors in safetensors with strict, hostile-input-safe loading
//!   and atomic writes; [`snapshot`]: [`PolicySnapshot`], an actor's weights with a content hash;
//! - [`transitions`]: [`Transitions`], the columnar batch of experience (the wire layout, with
//!   the rows played against frozen opponents tagged), and [`Experience`], one step of it
//!   borrowed;
//! - [`pool`]: opponent-pool configuration ([`pool::PoolConfig`]) and one episode's opponent
//!   ([`pool::Assignment`]), shared by the learner that registers a pool, the league that
//!   samples it and the worker that plays it;
//! - [`env_spec`]: [`EnvSpec`], an outside environment's agents (sides of any shape) as its
//!   server states them over the environment protocol (`proto/spac/v1/env.proto`).

pub mod env_spec;
pub mod pool;
pub mod replacement;
pub mod snapshot;
pub mod tensor_file;
pub mod transitions;

pub use env_spec::{AgentSpec, Bounds, EnvSpec};
pub use replacement::{Replacement, ReplacementConfig, ReplacementRule, leader};
pub use snapshot::{POLICY_FORMAT, PolicyKind, PolicySnapshot};
pub use tensor_file::{TensorFile, TensorFileError};
pub use transitions::{
    BatchShape, Experience, FROZEN_NONE, FrozenStep, MAX_BATCH_TRANSITIONS, RowWidths, ShapeError,
    Transitions, frozen_code, frozen_side,
};

use std::fmt;

/// One of the two sides of a self-play match.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub enum Side {
    /// Side 0 (blue).
    Zero,
    /// Side 1 (red).
    One,
}

impl Side {
    /// Both sides, in order.
    pub const BOTH: [Side; 2] = [Side::Zero, Side::One];

    /// The side's index, 0 or 1.
    pub fn index(self) -> usize {
        match self {
            Side::Zero => 0,
            Side::One => 1,
        }
    }

    /// The side with index `i` (0 or 1), or `None`.
    pub fn from_index(i: usize) -> Option<Side> {
        match i {
            0 => Some(Side::Zero),
            1 => Some(Side::One),
            _ => None,
        }
    }

    /// The other side.
    pub fn opponent(self) -> Side {
        match self {
            Side::Zero => Side::One,
            Side::One => Side::Zero,
        }
    }
}

impl fmt::Display for Side {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "side {}", self.index())
    }
}

/// A monotonic version number of a side's policy weights; bumped on every publish.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    serde::Serialize,
    serde::Deserialize,
)]
pub struct PolicyVersion(pub u64);

impl PolicyVersion {
    /// The next version.
    pub fn next(self) -> PolicyVersion {
        PolicyVersion(self.0 + 1)
    }
}

impl fmt::Display for PolicyVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "v{}", self.0)
    }
}

/// The outcome of one finished episode between the two sides.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MatchResult {
    /// Each side's episode return (mean over the side's players).
    pub returns: [f32; 2],
    /// The policy version each side played with.
    pub versions: [PolicyVersion; 2],
    /// Steps the episode lasted.
    pub length: u32,
}

impl MatchResult {
    /// Side 0's return minus side 1's: positive when side 0 did better.
    pub fn margin(&self) -> f32 {
        self.returns[0] - self.returns[1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sides() {
        assert_eq!(Side::Zero.opponent(), Side::One);
        assert_eq!(Side::from_index(1), Some(Side::One));
        assert_eq!(Side::from_index(2), None);
        assert_eq!(Side::One.index(), 1);
        assert_eq!(PolicyVersion(3).next(), PolicyVersion(4));
    }
}
