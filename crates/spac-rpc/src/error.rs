//! [`RpcError`]: what can go wrong in the shared plumbing.

use std::net::SocketAddr;

/// Errors of the plumbing.
#[derive(Debug, thiserror::Error)]
pub enum RpcError {
    /// The reflection descriptor set could not be loaded (a build problem).
    #[error("reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// A bad address.
    #[error("bad address `{addr}`: {why}")]
    Address {
        /// The address given.
        addr: String,
        /// What was wrong.
        why: String,
    },
    /// A token could not be read or is malformed.
    #[error("auth: {0}")]
    Auth(String),
    /// A TLS file could not be read or is malformed.
    #[error("tls: {0}")]
    Tls(String),
    /// A health or metrics port could not be bound.
    #[error("cannot listen on {addr} ({what}): {source}")]
    Bind {
        /// Which port ("health", "metrics").
        what: &'static str,
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// A bound address could not be written to its file.
    #[error("cannot write {}: {source}", path.display())]
    AddrFile {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The metrics recorder could not be installed.
    #[error("metrics: {0}")]
    Metrics(String),
    /// Serving failed.
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// The connection failed.
    #[error("cannot connect to {addr}: {reason}")]
    Connect {
        /// The address.
        addr: String,
        /// Why, in words: the innermost cause (`Connection refused (os error 111)`, a DNS
        /// failure), not tonic's bare "transport error".
        reason: String,
    },
}
