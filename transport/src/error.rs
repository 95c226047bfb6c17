//! Errors of the transports.

use thiserror::Error;

/// Something a transport refused or could not do; the message says what to do.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum TransportError {
    /// A chunk of experience is malformed; nothing of it may reach replay.
    #[error("invalid experience chunk: {0}")]
    InvalidChunk(String),
    /// A raw actor frame over shared memory is malformed (`raw_actor`); the worker keeps the
    /// actor it has.
    #[error("invalid actor frame: {0}")]
    InvalidActor(String),
    /// TLS material, a token or a learner URL is unusable (a file that cannot be read, a PEM
    /// that does not parse, a URL without scheme).
    #[error("{0}")]
    Security(String),
}
