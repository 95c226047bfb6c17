//! Errors of the service: what went wrong around the learner core (sockets, threads, the gRPC
//! server, shared memory), with the core's own errors passed through.

use thiserror::Error;

/// Something the learner service refused or could not do.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum ServiceError {
    /// The learner core, its driver or the run's preparation failed.
    #[error(transparent)]
    Learner(#[from] maca_learner::LearnerError),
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
    /// The gRPC server could not be set up or failed, or something could not be served.
    #[error("{what}: {reason}")]
    Server {
        /// Which part (TLS, reflection, the gRPC server, the weight broadcast).
        what: &'static str,
        /// What went wrong.
        reason: String,
    },
    /// Something could not be encoded as JSON.
    #[error("encoding {what} as JSON: {source}")]
    Json {
        /// What.
        what: &'static str,
        /// The error.
        source: serde_json::Error,
    },
    /// A file (the bound address) could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The path involved.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// TLS material or a token is unusable, or a frame could not be written.
    #[error(transparent)]
    Transport(#[from] maca_transport::TransportError),
    /// The shared-memory services could not be opened or claimed.
    #[error(transparent)]
    Shm(#[from] maca_transport::shm::ShmError),
}
