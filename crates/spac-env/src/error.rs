//! The one error type of the games crate.

/// What can go wrong when driving a game.
///
/// Every message says what was wrong and what the caller should send instead.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GameError {
    /// The action slice does not hold one value per player and action dimension.
    #[error(
        "{game}: expected {expected} action values ({players} players x {action_dim} each), got {got}"
    )]
    ActionLength {
        /// Name of the game.
        game: String,
        /// Number of values the game needs.
        expected: usize,
        /// Number of values received.
        got: usize,
        /// Players in the game.
        players: usize,
        /// Action values per player.
        action_dim: usize,
    },
    /// An action value is NaN or infinite. (Finite out-of-range values are clipped to [-1, 1].)
    #[error(
        "{game}: action value {index} of player {player} is {value}; actions must be finite numbers (values outside [-1, 1] are clipped)"
    )]
    NonFiniteAction {
        /// Name of the game.
        game: String,
        /// Player whose action is bad (within its environment).
        player: usize,
        /// Index within that player's action.
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// A caller-provided output buffer has the wrong length.
    #[error("buffer `{buffer}` has length {got}, expected {expected}")]
    BufferLength {
        /// Which buffer.
        buffer: &'static str,
        /// Length the game needs.
        expected: usize,
        /// Length received.
        got: usize,
    },
    /// A game name that no game answers to.
    #[error("unknown game `{name}`; valid games are: {valid}")]
    UnknownGame {
        /// The name asked for.
        name: String,
        /// Comma-separated valid names.
        valid: String,
    },
    /// An evaluation needs the game's scripted player and the game has none.
    #[error("{game} has no scripted player; evaluate against `random` or a stored policy instead")]
    NoScripted {
        /// Name of the game.
        game: String,
    },
    /// An outside environment failed (its server unreachable, a malformed reply).
    #[error("{game}: {message}")]
    Env {
        /// Name (address) of the environment.
        game: String,
        /// What went wrong, with the cause.
        message: String,
    },
    /// A configuration value out of its allowed range.
    #[error("invalid {game} config: {message}")]
    Config {
        /// Name of the game.
        game: String,
        /// What is wrong and what is allowed.
        message: String,
    },
}

/// `Ok` when a caller's buffer `buffer` holds `expected` values, else [`GameError::BufferLength`]
/// (for [`crate::VecEnv`] implementations, which check the caller's buffers before stepping).
pub fn check_len(buffer: &'static str, got: usize, expected: usize) -> Result<(), GameError> {
    if got == expected {
        Ok(())
    } else {
        Err(GameError::BufferLength {
            buffer,
            expected,
            got,
        })
    }
}

impl GameError {
    /// Adds the environment index to an action error raised inside a [`crate::VecGame`].
    pub(crate) fn in_env(self, env: usize, players: usize) -> Self {
        match self {
            GameError::NonFiniteAction {
                game,
                player,
                index,
                value,
            } => GameError::NonFiniteAction {
                game,
                player: env * players + player,
                index,
                value,
            },
            other => other,
        }
    }
}
