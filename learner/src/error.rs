//! Errors of the learner core (the service's are `maca_learner_service::ServiceError`).

use thiserror::Error;

/// Something the learner refused or could not do.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum LearnerError {
    /// A chunk of experience is malformed; nothing of it reached replay.
    #[error("invalid experience chunk: {0}")]
    InvalidChunk(String),
    /// A flag or run directory is unusable; the message says what to do.
    #[error("{0}")]
    Usage(String),
    /// A lock was poisoned: a thread panicked while holding it.
    #[error("{0} poisoned: a thread panicked while holding it")]
    Poisoned(&'static str),
    /// A replay batch does not fit the networks (a bug: replay checks every transition).
    #[error("malformed batch: {0}")]
    BadBatch(String),
    /// Another error of `maca-transport` (its chunk checks give `InvalidChunk`, which becomes
    /// [`LearnerError::InvalidChunk`]; the service's transport errors are its own).
    #[error(transparent)]
    Transport(maca_transport::TransportError),
    /// A configuration value is unusable.
    #[error("invalid training config `{field}`: {reason}")]
    Config {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A loss or weight became NaN or infinite; training must stop (the last checkpoint is
    /// intact).
    #[error(
        "{what} is not finite at update {update}: training stopped; the last good checkpoint \
         is kept (lower the learning rates or check the rewards)"
    )]
    NonFinite {
        /// Which quantity.
        what: &'static str,
        /// Update index.
        update: u64,
    },
    /// A checkpoint could not be written or read.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The path involved.
        path: String,
        /// What went wrong and what to do.
        reason: String,
    },
    /// The networks failed.
    #[error(transparent)]
    Policy(#[from] maca_policy::PolicyError),
    /// A file of the run directory could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// The path involved.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// The simulator refused (evaluation episodes).
    #[error(transparent)]
    Sim(#[from] maca_sim::SimError),
    /// The scenario is unusable.
    #[error(transparent)]
    Scenario(#[from] maca_sim::ScenarioError),
    /// candle failed.
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
}

impl From<maca_transport::TransportError> for LearnerError {
    fn from(e: maca_transport::TransportError) -> Self {
        match e {
            maca_transport::TransportError::InvalidChunk(m) => LearnerError::InvalidChunk(m),
            other => LearnerError::Transport(other),
        }
    }
}
