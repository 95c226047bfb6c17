//! `maca-transport`: how experience and weights travel between rollout workers and the
//! learner, and the process plumbing both binaries share.
//!
//! - [`chunk`]: [`TransitionChunk`], the unit of experience, and the checks it must pass;
//! - [`process`]: logging, signals and exclusive file locks;
//!
//! and behind the default feature `net` (with tokio, tonic, iceoryx2 and `maca-proto`):
//!
//! - `wire`: chunks to and from the `maca.v1` protobuf messages (and iceoryx2 samples);
//! - `shm`: the iceoryx2 shared-memory services (experience in, weights out) and their
//!   naming, locking and clean-up; `raw_actor`: the weights' frame over shared memory;
//! - `grpc`: the gRPC server and client settings, the `grpc::Transport` choice and the
//!   layout's wire form; `auth`: TLS, the run token and per-worker keys.
//!
//! (Plain names, not links: without `net` they do not exist.) The sans-IO learner core
//! (`maca-learner`) takes this crate with `default-features = false`: [`TransitionChunk`],
//! [`TransportError`], [`fnv64`] and [`process`], nothing that opens a socket.
//!
//! Both `maca-learner` and `maca-worker` depend on this crate, so a worker links neither the
//! trainer nor the learner's service. It must never depend on `maca-learner`, `maca-worker`,
//! candle or the policy networks: it moves bytes and checks their shape, and knows nothing of
//! training.

#[cfg(feature = "net")]
pub mod auth;
pub mod chunk;
pub mod error;
#[cfg(feature = "net")]
pub mod grpc;
pub mod process;
#[cfg(feature = "net")]
pub mod raw_actor;
#[cfg(feature = "net")]
pub mod shm;
#[cfg(feature = "net")]
pub mod wire;

pub use crate::chunk::TransitionChunk;
pub use crate::error::TransportError;

/// FNV-1a, 64 bit: enough to catch truncation and corruption of a file we wrote ourselves, and
/// to derive short stable names from run ids.
pub fn fnv64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}
