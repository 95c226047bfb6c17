//! `maca-learner-service`: the learner as a service: `maca.v1.Learner` over gRPC (tonic),
//! optionally the iceoryx2 endpoints, both driving one
//! [`Driver`](maca_learner::driver::Driver) of the sans-IO learner core (`maca-learner`)
//! through a bounded channel.
//!
//! Threads: the caller's thread runs the driver (candle, one core); a tokio runtime serves gRPC
//! (Register, PushExperience, SubscribePolicy, GetStatus, WatchStatus, health, reflection);
//! with shm on, one thread reads experience from iceoryx2 and one publishes weights to it
//! (iceoryx2 has no async API). Every chunk, from either transport, passes the same checks
//! ([`State::accept`]): a known worker, a sane policy version, and
//! [`decode_chunk`](maca_transport::wire::decode_chunk)'s sizes, finiteness and action range. A refused chunk is counted (in total and per worker), logged
//! with the worker id, and none of it reaches replay.
//!
//! A worker is connected while it holds its SubscribePolicy stream; when the stream goes (the
//! process died, the network dropped and HTTP/2 keepalive noticed) the worker is dropped from
//! the status at once.
//!
//! Files: `state.rs` (the worker table, refusal counts and the chunk check), `rpc.rs` (the
//! RPCs), `shm_loops.rs` (the iceoryx2 threads), `run.rs` ([`Grpc`] and [`serve`]),
//! [`guard`] (the listener's connection cap and handshake deadline), [`prom`] (the Prometheus
//! endpoint), [`error`] ([`ServiceError`]).
//!
//! Depends on the learner core, `maca-transport` with its `net` feature, `maca-proto`, tokio
//! and tonic; the core depends on none of them, so this is where the learner's I/O lives.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::sync::mpsc::SyncSender;
use std::time::{SystemTime, UNIX_EPOCH};

use maca_learner::driver::Experience;
use maca_proto::v1::PolicyUpdate;
use tokio::sync::watch;

pub mod error;
pub mod guard;
pub mod prom;
mod rpc;
mod run;
mod shm_loops;
mod state;
#[cfg(test)]
mod tests;

pub use self::error::ServiceError;
pub use self::rpc::LearnerService;
pub use self::run::{Grpc, serve};
pub use self::shm_loops::publish_actor;
pub use self::state::{Refusal, Refusals, State, Wiring};

/// Episode seeds each registered worker gets (its pool numbers episodes from the block start).
pub const SEED_BLOCK: u64 = 10_000_000;
/// Pool steps per chunk suggested to workers.
pub const CHUNK_STEPS: u32 = 4;
/// Longest host name, run id, scenario or transport name a Register call may carry.
pub const MAX_NAME_BYTES: usize = 255;
/// Streams open at once that belong to no registered worker (SubscribePolicy with worker id
/// 0, WatchStatus): status tools and dashboards.
pub const MAX_OBSERVER_STREAMS: usize = 16;
pub use maca_transport::grpc::{
    CONNECTION_WINDOW, MAX_MESSAGE_BYTES, MAX_STREAMS_PER_CONNECTION, STREAM_WINDOW, Transport,
    endpoint, incoming, layout_from_pb, layout_to_pb, server_builder,
};

/// How to serve.
#[derive(Debug, Clone)]
pub struct ServiceOptions {
    /// gRPC address (port 0 picks a free one).
    pub listen: SocketAddr,
    /// Run id (names the iceoryx2 services); workers naming another one are refused.
    pub run_id: String,
    /// Also serve experience and weights over iceoryx2.
    pub shm: bool,
    /// Where to write the bound address (for scripts), if anywhere.
    pub addr_file: Option<PathBuf>,
    /// Most workers registered at once (also the iceoryx2 publisher slots).
    pub max_workers: usize,
    /// Connection cap and handshake deadline of the gRPC listener.
    pub limits: guard::ConnectionLimits,
    /// Run token every `maca.v1.Learner` call must carry (`None`: no token).
    pub token: Option<String>,
    /// TLS certificate, key and client CA.
    pub tls: maca_transport::auth::ServerTls,
    /// Where to serve Prometheus metrics (`GET /metrics`), if anywhere.
    pub metrics_listen: Option<SocketAddr>,
    /// Where to write the bound metrics address.
    pub metrics_addr_file: Option<PathBuf>,
}

impl ServiceOptions {
    /// A learner `maca train` serves on this host for run folder `out`: its default run id,
    /// the bound address written to `out/learner.addr`, 64 workers, default connection limits,
    /// no token, TLS or metrics endpoint.
    pub fn local(listen: SocketAddr, out: &std::path::Path, shm: bool) -> Self {
        Self {
            listen,
            run_id: maca_learner::run::default_run_id(out),
            shm,
            addr_file: Some(out.join("learner.addr")),
            max_workers: 64,
            limits: guard::ConnectionLimits::default(),
            token: None,
            tls: maca_transport::auth::ServerTls::default(),
            metrics_listen: None,
            metrics_addr_file: None,
        }
    }
}

fn now_unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// What `serve` hands its caller with the bound address, for an acting loop in the learner's
/// own process (`maca train --workers 0 --listen`): the experience channel the transports feed,
/// the newest published weights, and the episode-seed counter workers draw blocks from.
#[derive(Debug, Clone)]
pub struct LocalPorts {
    /// Experience into the driver (the channel gRPC and shared memory also feed).
    pub experience: SyncSender<Experience>,
    /// The newest published policy (the weights workers receive).
    pub policy: watch::Receiver<Arc<PolicyUpdate>>,
    /// Draw a block of [`SEED_BLOCK`] episode seeds from here, as a registered worker does.
    pub seeds: Arc<AtomicU64>,
}
