//! # spac-proto: the gRPC contract, generated code and conversions only
//!
//! `proto/spac/v1/*.proto` (package `spac.v1`) compiled at build time by protox and
//! tonic-prost-build (no system `protoc`). This crate holds the generated messages, clients and
//! servers, the encoded descriptor set (for gRPC reflection), and conversions between wire
//! messages and spac's plain types. It runs no service.
//!
//! # Layout
//! - [`v1`]: generated code (`v1::learner_client::LearnerClient`, `v1::league_server::LeagueServer`, ...);
//! - [`columns`]: `TransitionBatch` to and from [`spac_core::Transitions`] (`From` / `TryFrom`,
//!   validating): raw little-endian f32 `bytes` columns, the done flags;
//! - [`convert`]: sides, snapshots and match results to and from their messages;
//! - [`pool`]: opponent pools and assignments to and from their messages;
//! - [`env`]: the environment protocol's spec and tensors (`env.proto`) to and from
//!   [`spac_env::EnvSpec`] and flat f32 buffers.

pub mod columns;
pub mod convert;
pub mod env;
pub mod pool;

pub use columns::{DONE_TERMINATED, DONE_TRUNCATED};
pub use convert::{
    match_result_from_wire, side_from_wire, side_to_wire, snapshot_from_wire, snapshot_to_wire,
};

/// Generated messages and services of package `spac.v1`.
#[allow(missing_docs, unreachable_pub, clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("spac.v1");
}

/// The encoded `FileDescriptorSet` of every spac proto, for tonic-reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/spac_descriptor.bin"));

/// Why a message could not be turned into spac's types.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ProtoError {
    /// A column's byte length does not match the shape the message declares.
    #[error("column `{column}` holds {got} bytes, but the declared shape needs {expected}")]
    Length {
        /// Column name.
        column: &'static str,
        /// Bytes the shape needs.
        expected: usize,
        /// Bytes present.
        got: usize,
    },
    /// A column holds NaN or an infinity.
    #[error("column `{column}` holds a non-finite value at index {index}: {value}")]
    NonFinite {
        /// Column name.
        column: &'static str,
        /// Index of the first bad value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The declared shape disagrees with the game, or is absurd.
    #[error("bad shape: {0}")]
    Shape(String),
    /// A field holds a value outside its range.
    #[error("bad field `{field}`: {why}")]
    Field {
        /// Field name.
        field: &'static str,
        /// What was wrong.
        why: String,
    },
    /// A named tensor (an agent's observations, say) is malformed.
    #[error("{what}: {why}")]
    Tensor {
        /// Which tensor (`agent `adversary_0`'s observations`).
        what: String,
        /// What was wrong.
        why: String,
    },
    /// An environment spec failed its checks.
    #[error("bad environment spec: {0}")]
    EnvSpec(String),
    /// A policy snapshot failed its checks.
    #[error("bad policy snapshot: {0}")]
    Snapshot(String),
}
