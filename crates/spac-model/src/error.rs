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
    /// A batch of experience that does not fit the learner (game widths, column lengths, the
    /// policy columns of a stochastic learner, a PPO rollout's length).
    #[error("invalid batch: {0}")]
    Batch(String),
    /// Non-finite values (NaN or an infinity) where finite ones are required; nothing was
    /// stored or changed.
    #[error("{what} holds NaN or infinity")]
    NonFinite {
        /// What held them.
        what: &'static str,
    },
    /// A side index other than 0 and 1.
    #[error("there is no side {0}; sides are 0 and 1")]
    NoSide(usize),
    /// A policy snapshot that does not fit the game or the other side's policy.
    #[error("policy: {0}")]
    Policy(String),
    /// An algorithm name spac does not know.
    #[error("unknown algorithm `{name}`; valid algorithms: {valid}")]
    UnknownAlgorithm {
        /// The name asked for.
        name: String,
        /// The valid names, comma-separated.
        valid: String,
    },
    /// A call the learner's state does not allow (e.g. `record` without a preceding exploring
    /// `act`, replacing a side with itself, updating from an empty replay buffer).
    #[error("{0}")]
    Usage(String),
    /// A broken internal invariant (a bug): non-CPU or non-f32 tensors on the manual path, a
    /// stopped helper thread.
    #[error("internal error: {0}")]
    Internal(String),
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

/// Checks one step's opponent-pool columns for `envs` environments of `joint_action` action
/// values each: lengths, codes (0, 1 or 2) and finite next actions.
pub(crate) fn check_frozen(
    f: &spac_core::FrozenStep<'_>,
    envs: usize,
    joint_action: usize,
) -> Result<()> {
    check_len("frozen codes", f.frozen.len(), envs)?;
    check_len(
        "frozen next actions",
        f.next_actions.len(),
        envs * joint_action,
    )?;
    if let Some(c) = f
        .frozen
        .iter()
        .find(|&&c| !spac_core::transitions::frozen_code_valid(c))
    {
        return Err(ModelError::Batch(format!(
            "frozen code {c} is not 0, 1 or 2"
        )));
    }
    if f.next_actions.iter().any(|a| !a.is_finite()) {
        return Err(ModelError::NonFinite {
            what: "frozen next actions",
        });
    }
    Ok(())
}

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
