//! Shared-memory transport between rollout workers and the learner on one host, built on
//! [iceoryx2](https://docs.rs/iceoryx2/0.10) (zero-copy publish-subscribe plus events).
//!
//! A run has four iceoryx2 services, all named after the run id (see [`ShmNames`]):
//!
//! | service | pattern | writers | readers | overflow |
//! | --- | --- | --- | --- | --- |
//! | `maca/<run>/experience` | publish-subscribe of `[u8]` | one [`ExperienceSender`] per worker | one [`ExperienceReceiver`] (the learner) | off: a full learner buffer makes the sender wait, then fail with [`ShmError::Timeout`] |
//! | `maca/<run>/experience/ready` | event | the senders | the receiver | - |
//! | `maca/<run>/policy` | publish-subscribe of `[u8]` (raw actor frames, [`crate::raw_actor`]), history 1 | one [`PolicyPublisher`] (the learner) | one [`PolicyReceiver`] per worker | on: newer weights replace older ones |
//! | `maca/<run>/policy/ready` | event | the publisher | the receivers | - |
//!
//! Payloads are opaque byte slices of any size: the publishers start with a modest slice length
//! and let iceoryx2 grow their shared-memory pools in powers of two when a larger payload comes.
//! Every side uses `open_or_create` with the same settings (all derived from `max_workers`), so
//! whichever process starts first creates a service. Processes of one run must pass the same
//! `max_workers`: an existing service refuses to be opened with larger limits than it was created
//! with.
//!
//! # Threads
//!
//! iceoryx2 has no async API, and the ports used here (`ipc::Service`) are neither `Send` nor
//! `Sync`. Each value of this module therefore lives on the thread that opened it: open it on
//! the thread (for example a dedicated `std::thread`, not a tokio task) that will use it. Every
//! blocking call takes a timeout.
//!
//! # Crashed processes
//!
//! A process that dies without running its destructors (SIGKILL, abort, OOM kill) leaves its
//! iceoryx2 node, ports and shared memory behind. [`cleanup_dead_nodes`] removes them; every
//! `open` calls it first (best effort), and [`ExperienceSender::send`] calls it after a timeout.
//! When a learner is killed and restarted under the same run id while workers keep running, the
//! new learner's `open` removes the dead learner's subscriber; a worker blocked on the dead
//! learner's full buffer then returns `Ok(false)` at once and its next send reaches the new
//! learner. Samples that were sitting in the dead learner's buffer are lost with it.
//!
//! # Shutdown
//!
//! Dropping an [`ExperienceSender`] unlinks its shared memory. Payloads the learner has not taken
//! yet survive that only if the learner has already mapped the memory segment they sit in (it
//! maps a segment when it first receives from it; a worker's segment changes when a payload
//! outgrows it). So at shutdown let the learner drain before the workers drop their senders,
//! or accept that the last payloads of a worker may be lost (iceoryx2 then logs "Lost chunk").
//!
//! # Deployment
//!
//! iceoryx2 keeps its shared memory in /dev/shm and its node and service records in
//! /tmp/iceoryx2: processes in different containers must share both. Every worker's experience
//! pool and the learner's policy pool grow to what the backlog needs (see `EXPERIENCE_BUFFER`),
//! so give /dev/shm room (`shm_size`). This module installs no signal handlers (it never calls
//! `Node::wait` or uses a `WaitSet`, the iceoryx2 calls that would).

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, LoanError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

/// The iceoryx2 service flavour: inter-process, single-threaded ports.
type Ipc = ipc::Service;
/// A publish-subscribe service of byte slices.
type BytesService = PubSubFactory<Ipc, [u8], ()>;

/// Extra publisher/subscriber slots beyond `max_workers`: room for the stale ports of crashed
/// workers until they are cleaned up, and for workers that restart.
const WORKER_SLACK: usize = 8;
/// How many experience samples one worker may have queued in the learner's buffer. A worker's
/// pool holds `buffer + borrowed + loaned` = 19 samples, each as large as the largest payload so
/// far plus header, rounded up to a power of two. The pool is sparse (pages are used as the
/// backlog grows), but /dev/shm must be able to hold it all or the worker dies of SIGBUS once
/// the backlog gets there: 76 MiB per worker for chunks just under 4 MiB, where a buffer of 64
/// would need 268 MiB (536 MiB once a chunk passes 4 MiB; docker's default shm_size is 64 MiB).
const EXPERIENCE_BUFFER: usize = 16;
/// Initial payload capacity of an experience sample; larger payloads grow the pool (power of 2).
const EXPERIENCE_INITIAL_MAX_SLICE_LEN: usize = 64 * 1024;
/// Initial payload capacity of a policy sample; sized so ~300 KB of weights fit at once.
const POLICY_INITIAL_MAX_SLICE_LEN: usize = 512 * 1024;
/// How many policy samples a worker may have queued (with safe overflow the newest replace them).
const POLICY_BUFFER: usize = 1;
/// How many samples the learner holds at once (each is handed to the callback, then released).
const EXPERIENCE_MAX_BORROWED: usize = 1;
/// How many samples a worker holds at once: [`PolicyReceiver::latest`] keeps the newest while it
/// looks at the next one.
const POLICY_MAX_BORROWED: usize = 2;
/// How many samples a publisher may have loaned at once (we loan one per send).
const PUBLISHER_MAX_LOANED: usize = 2;
/// First pause of a sender waiting for a learner to attach to its connection (doubling).
const RETRY_PAUSE_MIN: Duration = Duration::from_micros(100);
/// Longest such pause.
const RETRY_PAUSE_MAX: Duration = Duration::from_millis(10);
/// Longest single wait on a listener; bounds the latency should a notification ever be missed.
const WAIT_SLICE: Duration = Duration::from_millis(100);
/// Retries of transient open failures (a service being torn down or created right now, a port
/// slot still held by a process that is dying).
const OPEN_RETRIES: usize = 10;
/// Pause between two such retries.
const OPEN_RETRY_DELAY: Duration = Duration::from_millis(50);

/// What to do when a learner-only slot is taken.
const ANOTHER_LEARNER: &str =
    "another learner with this run id is alive; stop it or pick another run id";
/// What to do when a worker slot is taken.
const TOO_MANY_WORKERS: &str =
    "more workers than max_workers (plus slack) use this run; raise max_workers everywhere";
/// What to do when a service has no node slot left.
const TOO_MANY_NODES: &str =
    "more processes use this run than max_workers allows; raise max_workers everywhere";

/// The end of a wait; `None` when the timeout is too large to represent (wait without end).
#[derive(Debug, Clone, Copy)]
struct Deadline(Option<Instant>);

impl Deadline {
    fn after(timeout: Duration) -> Self {
        Self(Instant::now().checked_add(timeout))
    }

    /// Time left, zero once passed.
    fn left(self) -> Duration {
        self.0.map_or(Duration::MAX, |d| {
            d.saturating_duration_since(Instant::now())
        })
    }
}

mod error;
mod experience;
mod naming;
mod policy;
mod ports;
#[cfg(test)]
mod tests;

use self::error::*;
use self::naming::*;
use self::ports::*;

pub use self::error::ShmError;
pub use self::experience::{ExperienceReceiver, ExperienceSender};
pub use self::naming::{
    RunLock, ShmNames, cleanup_dead_nodes, quiet_iceoryx2_logs, remove_stale_run_locks,
};
pub use self::policy::{PolicyPublisher, PolicyReceiver};
