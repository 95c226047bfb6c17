//! gRPC settings both sides use: message and flow-control limits, the server builder and the
//! client endpoint with keepalive and TCP_NODELAY, the transport choice, and the wire form of
//! the observation layout.

use std::time::Duration;

use maca_proto::v1 as pb;
use maca_sim::ObsLayout;

/// Largest gRPC message either side sends or accepts (a chunk of 64 steps x 64 envs of 8 UAVs
/// is ~15 MiB; weights are ~0.3 MiB).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// Clients' HTTP/2 flow-control windows. h2's default of 64 KiB per stream makes a 0.3 MiB
/// weight update wait for several window updates; this lets one travel in one go
/// (BENCHMARKS.md, "Transport").
pub const STREAM_WINDOW: u32 = 4 << 20;
/// Connection-level window.
pub const CONNECTION_WINDOW: u32 = 8 << 20;

/// The gRPC server with the service's settings: HTTP/2 keepalive (off by default in tonic) so a
/// vanished peer is noticed, TCP_NODELAY, and an adaptive (BDP-sized) receive window. A fixed
/// 4 MiB window let ~200 small chunks per worker wait in flight while the rate limiter held
/// inserts back: workers lagged 180 policy versions (~25 s); adaptive, 12-21 versions, with the
/// same bulk ingest (BENCHMARKS.md, "Transport").
pub fn server_builder() -> tonic::transport::Server {
    tonic::transport::Server::builder()
        .tcp_nodelay(true)
        .http2_adaptive_window(Some(true))
        .http2_keepalive_interval(Some(Duration::from_secs(2)))
        .http2_keepalive_timeout(Some(Duration::from_secs(5)))
        // A worker uses two long streams (experience, weights) and a few unary calls.
        .max_concurrent_streams(Some(MAX_STREAMS_PER_CONNECTION))
        // Headers are small here; h2's default allows 16 MiB per request.
        .http2_max_header_list_size(Some(64 << 10))
}

/// HTTP/2 streams one connection may hold open at once.
pub const MAX_STREAMS_PER_CONNECTION: u32 = 32;

/// Accepted connections with TCP_NODELAY set: tonic applies its own `tcp_nodelay` only to
/// listeners it binds itself, and Nagle's algorithm with delayed ACKs stalled one weight update
/// in ten by 40 ms (BENCHMARKS.md, "Transport").
pub fn incoming(listener: tokio::net::TcpListener) -> tonic::transport::server::TcpIncoming {
    tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true))
}

/// A client endpoint with the same settings, and a 3 s connect timeout.
pub fn endpoint(url: &str) -> Result<tonic::transport::Endpoint, tonic::transport::Error> {
    Ok(tonic::transport::Endpoint::from_shared(url.to_owned())?
        .connect_timeout(Duration::from_secs(3))
        .tcp_nodelay(true)
        .initial_stream_window_size(STREAM_WINDOW)
        .initial_connection_window_size(CONNECTION_WINDOW)
        .http2_keep_alive_interval(Duration::from_secs(2))
        .keep_alive_timeout(Duration::from_secs(5))
        .keep_alive_while_idle(true))
}

/// What carries experience and weights between learner and workers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Transport {
    /// iceoryx2 shared memory (same host).
    Shm,
    /// gRPC streams.
    Grpc,
}

impl Transport {
    /// The name in logs and in the status' text fields.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Shm => "shm",
            Transport::Grpc => "grpc",
        }
    }

    /// The transport by its name (`"grpc"`, `"shm"`).
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "grpc" => Some(Transport::Grpc),
            "shm" => Some(Transport::Shm),
            _ => None,
        }
    }

    /// Wire form (`maca.v1.Transport`).
    pub fn to_pb(self) -> pb::Transport {
        match self {
            Transport::Shm => pb::Transport::Shm,
            Transport::Grpc => pb::Transport::Grpc,
        }
    }

    /// The transport of a wire value; `None` for `TRANSPORT_UNSPECIFIED` and for numbers this
    /// build does not know.
    pub fn from_pb(value: i32) -> Option<Self> {
        match pb::Transport::try_from(value) {
            Ok(pb::Transport::Grpc) => Some(Transport::Grpc),
            Ok(pb::Transport::Shm) => Some(Transport::Shm),
            Ok(pb::Transport::Unspecified) | Err(_) => None,
        }
    }
}

/// Wire form of a layout.
pub fn layout_to_pb(l: &ObsLayout) -> pb::ObsLayout {
    pb::ObsLayout {
        version: l.version,
        ego: l.ego as u32,
        k_neighbors: l.k_neighbors as u32,
        k_obstacles: l.k_obstacles as u32,
        slot: l.slot as u32,
        dim: l.dim as u32,
    }
}

/// A layout from its wire form.
pub fn layout_from_pb(l: &pb::ObsLayout) -> ObsLayout {
    ObsLayout {
        version: l.version,
        ego: l.ego as usize,
        k_neighbors: l.k_neighbors as usize,
        k_obstacles: l.k_obstacles as usize,
        slot: l.slot as usize,
        dim: l.dim as usize,
    }
}
