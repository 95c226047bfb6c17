//! Errors of the learner core.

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
    /// A socket could not be bound (or its address read).
    #[error("cannot listen on {addr}: {source}{hint}")]
    Listen {
        /// The address, or the flag and address.
        addr: String,
        /// What to do, after the cause (may be empty).
        hint: &'static str,
        /// The error.
        source: std::io::Error,
    },
    /// A thread or the async runtime could not be started.
    #[error("starting {what}: {source}")]
    Start {
        /// What was being started.
        what: &'static str,
        /// The error.
        source: std::io::Error,
    },
    /// A thread of the learner panicked (its work is lost; the last checkpoint is intact).
    #[error("{0} panicked")]
    Panicked(&'static str),
    /// A lock was poisoned: a thread panicked while holding it.
    #[error("{0} poisoned: a thread panicked while holding it")]
    Poisoned(&'static str),
    /// The gRPC server could not be set up.
    #[error("{what}: {reason}")]
    Server {
        /// Which part (TLS, reflection).
        what: &'static str,
        /// What went wrong.
        reason: String,
    },
    /// A step of a benchmark failed (its server, client or shared-memory endpoints).
    #[error("benchmark: {what}: {reason}")]
    Bench {
        /// Which step.
        what: &'static str,
        /// What went wrong.
        reason: String,
    },
    /// A replay batch does not fit the networks (a bug: replay checks every transition).
    #[error("malformed batch: {0}")]
    BadBatch(String),
    /// Something could not be encoded as JSON.
    #[error("encoding {what} as JSON: {source}")]
    Json {
        /// What.
        what: &'static str,
        /// The error.
        source: serde_json::Error,
    },
    /// A transport (shared memory, gRPC settings, TLS files, process signals) failed.
    #[error(transparent)]
    Transport(maca_transport::TransportError),
    /// The shared-memory services could not be opened or claimed.
    #[error(transparent)]
    Shm(#[from] maca_transport::shm::ShmError),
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
