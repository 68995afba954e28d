//! What can stop a training run.

use crate::env::EnvError;

/// A training failure.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
    /// A bad configuration.
    #[error("config: {0}")]
    Config(String),
    /// Checkpoint trouble.
    #[error("checkpoint {path}: {problem}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What went wrong.
        problem: String,
    },
}
