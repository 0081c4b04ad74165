//! [`LearnerError`] and its one mapping to gRPC statuses.

use spac_proto::ProtoError;

/// What can go wrong in the learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The configuration is unusable.
    #[error("configuration: {0}")]
    Config(String),
    /// A request is malformed (wrong shape, non-finite values, absurd rewards).
    #[error("invalid batch: {0}")]
    Invalid(String),
    /// A wire message failed to decode.
    #[error("invalid message: {0}")]
    Proto(#[from] ProtoError),
    /// The request names a run this learner does not train.
    #[error("this learner trains run `{trains}`, not `{asked}`")]
    UnknownRun {
        /// The learner's run.
        trains: String,
        /// The run asked for.
        asked: String,
    },
    /// Data from policies too old (on-policy) or unknown to this learner.
    #[error("stale or unknown policy version: {0}")]
    Stale(String),
    /// The ingest queue is full and the learner drops instead of waiting.
    #[error("the learner is overloaded: ingest queue full")]
    Overloaded,
    /// The training thread is gone (shutting down).
    #[error("the learner is shutting down")]
    ShuttingDown,
    /// Training on a valid batch failed (the learner's fault, not the sender's).
    #[error("training failed: {0}")]
    Training(String),
    /// The learning core failed.
    #[error("model: {0}")]
    Model(#[from] spac_model::ModelError),
    /// Checkpoint files.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// Networking.
    #[error(transparent)]
    Rpc(#[from] spac_rpc::RpcError),
    /// Serving failed.
    #[error("server: {0}")]
    Transport(#[from] tonic::transport::Error),
}

impl LearnerError {
    /// The gRPC status code this error is reported with.
    pub fn code(&self) -> tonic::Code {
        use tonic::Code;
        match self {
            LearnerError::Invalid(_) | LearnerError::Proto(_) => Code::InvalidArgument,
            LearnerError::UnknownRun { .. } => Code::NotFound,
            LearnerError::Stale(_) => Code::FailedPrecondition,
            LearnerError::Overloaded => Code::ResourceExhausted,
            LearnerError::ShuttingDown => Code::Unavailable,
            LearnerError::Config(_)
            | LearnerError::Training(_)
            | LearnerError::Model(_)
            | LearnerError::Checkpoint(_)
            | LearnerError::Rpc(_)
            | LearnerError::Transport(_) => Code::Internal,
        }
    }
}

impl From<LearnerError> for tonic::Status {
    fn from(e: LearnerError) -> tonic::Status {
        tonic::Status::new(e.code(), e.to_string())
    }
}
