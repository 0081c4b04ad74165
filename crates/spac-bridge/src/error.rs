//! [`BridgeError`]: why an outside environment could not be stepped, always with its address.

use spac_proto::ProtoError;

/// Why an outside environment could not be reached or stepped.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// No server answered at the address (after every retry).
    #[error("environment server at {addr}: unreachable after {attempts} attempt(s): {last}")]
    Unreachable {
        /// The server's address.
        addr: String,
        /// Connection attempts made.
        attempts: u32,
        /// The last attempt's error.
        last: String,
    },
    /// The server speaks another protocol version.
    #[error(
        "environment server at {addr} ({server}) speaks environment protocol {theirs}, this spac speaks {ours}"
    )]
    Version {
        /// The server's address.
        addr: String,
        /// Who the server says it is.
        server: String,
        /// Its version.
        theirs: u32,
        /// Ours.
        ours: u32,
    },
    /// The server came back after a restart with another environment.
    #[error(
        "environment server at {addr} came back with another spec ({difference}): refusing to go on with policies made for the old one"
    )]
    SpecChanged {
        /// The server's address.
        addr: String,
        /// The first difference found.
        difference: String,
    },
    /// The server refused a request or failed to step its environment (a gRPC status that is
    /// not a lost connection: a bad request, a broken environment).
    #[error("environment server at {addr}: {code:?}: {message}")]
    Refused {
        /// The server's address.
        addr: String,
        /// The status code.
        code: tonic::Code,
        /// The server's message (names the agent or environment at fault).
        message: String,
    },
    /// The server sent something malformed: a bad spec, a wrong-shaped or non-finite tensor,
    /// inconsistent episode ends.
    #[error("environment server at {addr} sent a bad reply: {source}")]
    Malformed {
        /// The server's address.
        addr: String,
        /// What was wrong.
        #[source]
        source: ProtoError,
    },
    /// A bad request from the caller (wrong action length, NaN actions, too many
    /// environments); nothing was sent.
    #[error("environment at {addr}: {message}")]
    Request {
        /// The server's address.
        addr: String,
        /// What was wrong.
        message: String,
    },
}

impl BridgeError {
    /// Whether the error is the server going away (worth reconnecting), not a refusal.
    pub fn is_lost(&self) -> bool {
        matches!(self, BridgeError::Unreachable { .. })
    }
}

/// Whether a status means the connection or the server went away (retry), rather than a
/// refusal of the request (do not).
pub(crate) fn is_transport(code: tonic::Code) -> bool {
    matches!(
        code,
        tonic::Code::Unavailable
            | tonic::Code::Cancelled
            | tonic::Code::Unknown
            | tonic::Code::DeadlineExceeded
            | tonic::Code::Aborted
    )
}
