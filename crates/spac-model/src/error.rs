//! The one error type of the learning core.

/// What can go wrong in the learning core.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A tensor operation failed (shape mismatch inside a network, usually a bug).
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// Input of the wrong size.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// Values expected.
        expected: usize,
        /// Values received.
        got: usize,
    },
    /// A configuration value out of range.
    #[error("invalid config: {0}")]
    Config(String),
    /// A checkpoint or snapshot that cannot be used.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// File (or `<memory>`).
        path: String,
        /// What is wrong with it and what was expected.
        reason: String,
    },
    /// File-system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A game rejected an input.
    #[error(transparent)]
    Game(#[from] spac_env::GameError),
}

/// Result alias of the learning core.
pub type Result<T, E = ModelError> = std::result::Result<T, E>;

pub(crate) fn check_len(what: &'static str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(ModelError::Shape {
            what,
            expected,
            got,
        })
    }
}
