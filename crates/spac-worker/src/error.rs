//! [`WorkerError`]: why a worker could not start or had to stop.

/// Errors of a rollout worker.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// A config value is unusable.
    #[error("bad worker config: {0}")]
    Config(String),
    /// The learner could not be reached within the configured time.
    #[error(
        "cannot reach the learner at {addr} (is it running? check `learner` in the worker config): {source}"
    )]
    Connect {
        /// The address tried.
        addr: String,
        /// Why.
        source: spac_rpc::RpcError,
    },
    /// A learner call failed with a status that retrying will not fix.
    #[error("learner call {call} failed: {} ({})", .status.message(), .status.code())]
    Learner {
        /// The RPC.
        call: &'static str,
        /// What the learner answered.
        status: Box<tonic::Status>,
    },
    /// The learner trains another game than the worker was configured for.
    #[error(
        "the learner trains `{learner}` but this worker is configured for `{worker}`; set `game = \"{learner}\"`"
    )]
    WrongGame {
        /// The learner's game.
        learner: String,
        /// The worker's game.
        worker: String,
    },
    /// A policy from the learner failed verification or does not fit the game.
    #[error("bad policy from the learner: {0}")]
    BadPolicy(String),
    /// Acting failed (a model error on the stepping thread).
    #[error("acting failed: {0}")]
    Model(#[from] spac_model::ModelError),
    /// Stepping the games failed.
    #[error("stepping failed: {0}")]
    Game(#[from] spac_env::GameError),
    /// The stepping thread could not be started or panicked.
    #[error("stepping thread: {0}")]
    Thread(String),
}

impl WorkerError {
    /// A failed learner call.
    pub(crate) fn learner(call: &'static str, status: tonic::Status) -> WorkerError {
        WorkerError::Learner {
            call,
            status: Box::new(status),
        }
    }
}

/// Whether a failed call is worth retrying after a backoff (the server may be restarting or the
/// connection broke) rather than a refusal that will be repeated.
pub(crate) fn retryable(status: &tonic::Status) -> bool {
    use tonic::Code;
    matches!(
        status.code(),
        Code::Unavailable
            | Code::Unknown
            | Code::Internal
            | Code::Cancelled
            | Code::DeadlineExceeded
            | Code::Aborted
            | Code::ResourceExhausted
    )
}
