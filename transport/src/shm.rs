//! Shared-memory transport between rollout workers and the learner on one host, built on
//! [iceoryx2](https://docs.rs/iceoryx2/0.10) (zero-copy publish-subscribe plus events).
//!
//! A run has four iceoryx2 services, all named after the run id (see [`ShmNames`]):
//!
//! | service | pattern | writers | readers | overflow |
//! | --- | --- | --- | --- | --- |
//! | `maca/<run>/experience` | publish-subscribe of `[u8]` | one [`ExperienceSender`] per worker | one [`ExperienceReceiver`] (the learner) | off: a full learner buffer makes the sender wait, then fail with [`ShmError::Timeout`] |
//! | `maca/<run>/experience/ready` | event | the senders | the receiver | - |
//! | `maca/<run>/policy` | publish-subscribe of `[u8]`, history 1 | one [`PolicyPublisher`] (the learner) | one [`PolicyReceiver`] per worker | on: newer weights replace older ones |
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

/// Errors of the shared-memory transport. Each message says what went wrong and what to do.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// Another learner on this host serves a run with the same id.
    #[error(
        "run '{run_id}' is already served over shared memory on this host ({detail}): give this \
         learner another --out or --run-id, or stop the other one"
    )]
    RunLocked {
        /// The run id.
        run_id: String,
        /// Who holds it, or what failed.
        detail: String,
    },
    /// A service or node name is not accepted by iceoryx2.
    #[error("invalid iceoryx2 name {name:?} ({detail}); use a shorter, non-empty run id")]
    InvalidName {
        /// The rejected name.
        name: String,
        /// What iceoryx2 said.
        detail: String,
    },
    /// The iceoryx2 node (the process's handle on shared memory) could not be created.
    #[error(
        "cannot create an iceoryx2 node ({detail}); check that /dev/shm exists, is writable and \
         has space"
    )]
    Node {
        /// What iceoryx2 said.
        detail: String,
    },
    /// The service exists with settings this process cannot use.
    #[error(
        "another run with incompatible settings holds service {service} ({detail}); make every \
         process of the run use the same max_workers and build, or remove the stale \
         /dev/shm/iox2_* and /tmp/iceoryx2 (with no run active) or pick another run id"
    )]
    Incompatible {
        /// The service name.
        service: String,
        /// What iceoryx2 said.
        detail: String,
    },
    /// The service's files are corrupted or a creator crashed half-way.
    #[error(
        "service {service} is in a broken state ({detail}), probably left by a crashed process; \
         remove /dev/shm/iox2_* and /tmp/iceoryx2 (with no run active) or pick another run id"
    )]
    Corrupted {
        /// The service name.
        service: String,
        /// What iceoryx2 said.
        detail: String,
    },
    /// Not allowed to open the service's shared memory.
    #[error(
        "no permission to open service {service} ({detail}); run all processes of a run as the \
         same user, or remove the /dev/shm/iox2_* and /tmp/iceoryx2 files of another user"
    )]
    Permission {
        /// The service name.
        service: String,
        /// What iceoryx2 said.
        detail: String,
    },
    /// All port or node slots of the service are taken.
    #[error("service {service} has no free {what} slot ({detail}); {hint}")]
    Full {
        /// The service name.
        service: String,
        /// Which kind of slot.
        what: &'static str,
        /// What to do about it.
        hint: &'static str,
        /// What iceoryx2 said.
        detail: String,
    },
    /// Any other failure to open or create a service or port.
    #[error("cannot open {what} of service {service} ({detail})")]
    Open {
        /// The service name.
        service: String,
        /// What was being opened.
        what: &'static str,
        /// What iceoryx2 said.
        detail: String,
    },
    /// The learner's buffer stayed full: the payload was not delivered.
    #[error(
        "the learner's buffer on {service} stayed full for {timeout:?}, the payload was not \
         delivered; the learner is too slow, stuck or dead (a dead one is cleaned up \
         automatically and then sends return Ok(false))"
    )]
    Timeout {
        /// The service name.
        service: String,
        /// How long the sender waited.
        timeout: Duration,
    },
    /// No shared memory for the payload.
    #[error(
        "cannot get {len} bytes of shared memory on {service} ({detail}); /dev/shm may be full"
    )]
    OutOfMemory {
        /// The service name.
        service: String,
        /// The payload length.
        len: usize,
        /// What iceoryx2 said.
        detail: String,
    },
    /// Sending failed for another reason.
    #[error("sending on {service} failed ({detail})")]
    Send {
        /// The service name.
        service: String,
        /// What iceoryx2 said.
        detail: String,
    },
    /// Receiving failed.
    #[error("receiving on {service} failed ({detail}); the publisher's shared memory may be gone")]
    Receive {
        /// The service name.
        service: String,
        /// What iceoryx2 said.
        detail: String,
    },
    /// Waiting for or sending a wake-up event failed.
    #[error("event service {service} failed ({detail})")]
    Event {
        /// The event service name.
        service: String,
        /// What iceoryx2 said.
        detail: String,
    },
    /// Listing the iceoryx2 nodes failed.
    #[error(
        "cannot list iceoryx2 nodes to clean up dead ones ({detail}); check the permissions of \
         /dev/shm and /tmp/iceoryx2"
    )]
    Cleanup {
        /// What iceoryx2 said.
        detail: String,
    },
}

/// Names of a run's services.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmNames {
    /// The experience publish-subscribe service (`maca/<run>/experience`).
    pub experience: String,
    /// The policy-weights publish-subscribe service (`maca/<run>/policy`).
    pub policy: String,
}

impl ShmNames {
    /// The service names of run `run_id`: `maca/<run>/experience` and `maca/<run>/policy`.
    pub fn for_run(run_id: &str) -> Self {
        Self {
            experience: format!("maca/{run_id}/experience"),
            policy: format!("maca/{run_id}/policy"),
        }
    }
}

/// The claim of one learner on a run's shared-memory services, held for the life of the
/// process (an exclusive lock on a file named after the run id; the kernel releases it when the
/// process dies, even by SIGKILL, so a crash never leaves a run locked).
///
/// Without it a second learner whose run id collides with a live one would attach to the same
/// iceoryx2 services: its workers would train on the other run's weights and feed the other
/// run's replay, while it waits for ever.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
    path: std::path::PathBuf,
}

impl RunLock {
    /// Where the lock files live: beside iceoryx2's shared memory when there is a `/dev/shm`
    /// (so containers that share it share the locks), else the temporary directory.
    fn dir() -> std::path::PathBuf {
        let shm = std::path::Path::new("/dev/shm");
        if shm.is_dir() {
            shm.to_path_buf()
        } else {
            std::env::temp_dir()
        }
    }

    /// Takes the run's lock, or says which process holds it.
    pub fn acquire(run_id: &str) -> Result<Self, ShmError> {
        let key = crate::fnv64(run_id.as_bytes());
        let path = Self::dir().join(format!("maca-run-{key:016x}.lock"));
        let file = crate::process::lock_exclusive(&path, run_id).map_err(|detail| {
            ShmError::RunLocked {
                run_id: run_id.to_owned(),
                detail,
            }
        })?;
        Ok(Self { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }
}

/// Removes the run-lock files that no live process holds (left by learners killed with
/// SIGKILL: the kernel drops the lock, the empty file stays); returns how many. A learner that
/// opened one of them just before it went re-opens the path (`process::lock_exclusive`).
pub fn remove_stale_run_locks() -> usize {
    let Ok(entries) = std::fs::read_dir(RunLock::dir()) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with("maca-run-") && name.ends_with(".lock")) {
            continue;
        }
        let path = e.path();
        let Ok(file) = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
        else {
            continue;
        };
        if file.try_lock().is_ok() && std::fs::remove_file(&path).is_ok() {
            removed += 1;
        }
    }
    removed
}

impl Drop for RunLock {
    /// Removes the lock file while still holding the lock, so a stopped learner leaves nothing
    /// in /dev/shm (a learner killed with SIGKILL leaves the empty file; its lock dies with it).
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The event service that wakes the readers of publish-subscribe service `service`.
fn ready_name(service: &str) -> String {
    format!("{service}/ready")
}

/// Limits iceoryx2's own console log to errors (it warns, for instance, that no config file
/// was loaded, which is expected here) unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_iceoryx2_logs() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

/// Removes the resources of dead iceoryx2 nodes on this host and returns how many were removed.
///
/// A process killed without running its destructors (SIGKILL, abort) leaves its node, ports and
/// shared memory behind; its stale ports keep occupying slots of the services and, for a dead
/// learner, keep workers waiting on a buffer that nobody drains. This lists all nodes
/// (`Node::list`) and calls `remove_stale_resources` on every dead one, which detaches its ports
/// from all services and deletes its files. Nodes another process is cleaning up right now are
/// skipped. Nodes that cannot be cleaned (e.g. another user's) are logged and skipped; only
/// failing to list nodes at all is an error.
pub fn cleanup_dead_nodes() -> Result<usize, ShmError> {
    let mut cleaned = 0usize;
    let mut failed = 0usize;
    let mut first_failure = None;
    Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(dead) = state {
            let id = *dead.id();
            let who = dead
                .details()
                .as_ref()
                .map(|d| format!("{} (pid {:?})", d.name().as_str(), d.process_id()))
                .unwrap_or_else(|| "unknown".to_owned());
            match dead.try_remove_stale_resources() {
                Ok(()) => {
                    cleaned += 1;
                    tracing::debug!(node = %id, %who, "removed the resources of a dead iceoryx2 node");
                }
                Err(
                    NodeCleanupFailure::ResourcesAlreadyCleanedUp
                    | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
                ) => {}
                Err(e) => {
                    failed += 1;
                    first_failure.get_or_insert_with(|| format!("{who}: {e:?}"));
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ShmError::Cleanup { detail: format!("{e:?}") })?;
    if cleaned > 0 {
        tracing::warn!(
            cleaned,
            "removed the stale shared-memory resources of {cleaned} dead iceoryx2 node(s) \
             (killed or crashed workers/learner)"
        );
    }
    if let Some(first) = first_failure {
        tracing::warn!(
            failed,
            first = %first,
            "could not remove the resources of {failed} dead iceoryx2 node(s); if they block this \
             run, remove /dev/shm/iox2_* and /tmp/iceoryx2 with no run active"
        );
    }
    Ok(cleaned)
}

/// Runs [`cleanup_dead_nodes`], logging instead of failing.
fn cleanup_best_effort() {
    if let Err(e) = cleanup_dead_nodes() {
        tracing::warn!(error = %e, "cleanup of dead iceoryx2 nodes failed");
    }
}

/// Creates this value's own node (cleaning up dead nodes first, best effort).
fn open_node(role: &str) -> Result<Node<Ipc>, ShmError> {
    cleanup_best_effort();
    let name = NodeName::new(role).map_err(|e| ShmError::InvalidName {
        name: role.to_owned(),
        detail: format!("{e:?}"),
    })?;
    NodeBuilder::new()
        .name(&name)
        .create::<Ipc>()
        .map_err(|e| ShmError::Node {
            detail: format!("{e:?}"),
        })
}

fn service_name(name: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(name).map_err(|e| ShmError::InvalidName {
        name: name.to_owned(),
        detail: format!("{e:?}"),
    })
}

/// Runs `attempt` until it succeeds, fails for good, or `OPEN_RETRIES` retries are used up.
/// `retry` tells whether an error is worth retrying and whether to clean up dead nodes first.
fn with_retries<T, E>(
    mut attempt: impl FnMut() -> Result<T, E>,
    retry: impl Fn(&E) -> Option<bool>,
) -> Result<T, E> {
    let mut retries = 0;
    loop {
        match attempt() {
            Err(e) if retries < OPEN_RETRIES => match retry(&e) {
                Some(cleanup) => {
                    retries += 1;
                    if cleanup {
                        cleanup_best_effort();
                    }
                    std::thread::sleep(OPEN_RETRY_DELAY);
                }
                None => return Err(e),
            },
            result => return result,
        }
    }
}

/// Settings of a byte-slice publish-subscribe service; both sides pass identical ones.
#[derive(Debug, Clone, Copy)]
struct PubSubSettings {
    max_publishers: usize,
    max_subscribers: usize,
    max_nodes: usize,
    buffer: usize,
    borrowed: usize,
    history: usize,
    safe_overflow: bool,
}

impl PubSubSettings {
    fn experience(max_workers: usize) -> Self {
        let publishers = max_workers.max(1) + WORKER_SLACK;
        Self {
            max_publishers: publishers,
            // Exactly one learner; a second live one is refused instead of splitting the data.
            max_subscribers: 1,
            max_nodes: publishers + 2,
            buffer: EXPERIENCE_BUFFER,
            borrowed: EXPERIENCE_MAX_BORROWED,
            history: 0,
            safe_overflow: false,
        }
    }

    fn policy(max_workers: usize) -> Self {
        let subscribers = max_workers.max(1) + WORKER_SLACK;
        Self {
            // Exactly one learner publishes weights.
            max_publishers: 1,
            max_subscribers: subscribers,
            max_nodes: subscribers + 2,
            buffer: POLICY_BUFFER,
            borrowed: POLICY_MAX_BORROWED,
            history: 1,
            safe_overflow: true,
        }
    }
}

/// Settings of an event service; both sides pass identical ones.
#[derive(Debug, Clone, Copy)]
struct EventSettings {
    max_notifiers: usize,
    max_listeners: usize,
    max_nodes: usize,
}

impl EventSettings {
    fn experience(max_workers: usize) -> Self {
        let notifiers = max_workers.max(1) + WORKER_SLACK;
        // Two listeners: the learner, plus a dead one not yet cleaned up (harmless).
        Self {
            max_notifiers: notifiers,
            max_listeners: 2,
            max_nodes: notifiers + 2,
        }
    }

    fn policy(max_workers: usize) -> Self {
        let listeners = max_workers.max(1) + WORKER_SLACK;
        Self {
            max_notifiers: 2,
            max_listeners: listeners,
            max_nodes: listeners + 2,
        }
    }
}

fn open_pubsub(node: &Node<Ipc>, name: &str, s: PubSubSettings) -> Result<BytesService, ShmError> {
    let service = service_name(name)?;
    with_retries(
        || {
            node.service_builder(&service)
                .publish_subscribe::<[u8]>()
                .max_publishers(s.max_publishers)
                .max_subscribers(s.max_subscribers)
                .max_nodes(s.max_nodes)
                .subscriber_max_buffer_size(s.buffer)
                .subscriber_max_borrowed_samples(s.borrowed)
                .history_size(s.history)
                .enable_safe_overflow(s.safe_overflow)
                .open_or_create()
        },
        |e| {
            use PublishSubscribeCreateError as C;
            use PublishSubscribeOpenError as O;
            use PublishSubscribeOpenOrCreateError as E;
            match e {
                E::SystemInFlux
                | E::PublishSubscribeOpenError(O::IsMarkedForDestruction)
                | E::PublishSubscribeCreateError(
                    C::IsBeingCreatedByAnotherInstance | C::AlreadyExists,
                ) => Some(false),
                E::PublishSubscribeOpenError(O::ExceedsMaxNumberOfNodes) => Some(true),
                _ => None,
            }
        },
    )
    .map_err(|e| pubsub_open_error(name, e))
}

fn pubsub_open_error(service: &str, e: PublishSubscribeOpenOrCreateError) -> ShmError {
    use PublishSubscribeCreateError as C;
    use PublishSubscribeOpenError as O;
    use PublishSubscribeOpenOrCreateError as E;
    let service = service.to_owned();
    let detail = format!("{e:?}");
    match e {
        E::PublishSubscribeOpenError(
            O::IncompatibleTypes
            | O::IncompatibleMessagingPattern
            | O::IncompatibleAttributes
            | O::DoesNotSupportRequestedMinBufferSize
            | O::DoesNotSupportRequestedMinHistorySize
            | O::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | O::DoesNotSupportRequestedAmountOfPublishers
            | O::DoesNotSupportRequestedAmountOfSubscribers
            | O::DoesNotSupportRequestedAmountOfNodes
            | O::IncompatibleOverflowBehavior
            | O::VersionMismatch,
        ) => ShmError::Incompatible { service, detail },
        E::PublishSubscribeOpenError(O::ServiceInCorruptedState | O::HangsInCreation)
        | E::PublishSubscribeCreateError(C::ServiceInCorruptedState | C::HangsInCreation) => {
            ShmError::Corrupted { service, detail }
        }
        E::PublishSubscribeOpenError(O::InsufficientPermissions)
        | E::PublishSubscribeCreateError(C::InsufficientPermissions) => {
            ShmError::Permission { service, detail }
        }
        E::PublishSubscribeOpenError(O::ExceedsMaxNumberOfNodes) => ShmError::Full {
            service,
            what: "node",
            hint: TOO_MANY_NODES,
            detail,
        },
        _ => ShmError::Open {
            service,
            what: "the service",
            detail,
        },
    }
}

fn open_event(
    node: &Node<Ipc>,
    name: &str,
    s: EventSettings,
) -> Result<EventFactory<Ipc>, ShmError> {
    let service = service_name(name)?;
    with_retries(
        || {
            node.service_builder(&service)
                .event()
                .max_notifiers(s.max_notifiers)
                .max_listeners(s.max_listeners)
                .max_nodes(s.max_nodes)
                .open_or_create()
        },
        |e| {
            use EventCreateError as C;
            use EventOpenError as O;
            use EventOpenOrCreateError as E;
            match e {
                E::SystemInFlux
                | E::EventOpenError(O::IsMarkedForDestruction)
                | E::EventCreateError(C::IsBeingCreatedByAnotherInstance | C::AlreadyExists) => {
                    Some(false)
                }
                E::EventOpenError(O::ExceedsMaxNumberOfNodes) => Some(true),
                _ => None,
            }
        },
    )
    .map_err(|e| event_open_error(name, e))
}

fn event_open_error(service: &str, e: EventOpenOrCreateError) -> ShmError {
    use EventCreateError as C;
    use EventOpenError as O;
    use EventOpenOrCreateError as E;
    let service = service.to_owned();
    let detail = format!("{e:?}");
    match e {
        E::EventOpenError(
            O::IncompatibleMessagingPattern
            | O::IncompatibleAttributes
            | O::IncompatibleDeadline
            | O::IncompatibleNotifierCreatedEvent
            | O::IncompatibleNotifierDroppedEvent
            | O::IncompatibleNotifierDeadEvent
            | O::DoesNotSupportRequestedAmountOfNotifiers
            | O::DoesNotSupportRequestedAmountOfListeners
            | O::DoesNotSupportRequestedMaxEventId
            | O::DoesNotSupportRequestedAmountOfNodes
            | O::VersionMismatch,
        ) => ShmError::Incompatible { service, detail },
        E::EventOpenError(O::ServiceInCorruptedState | O::HangsInCreation)
        | E::EventCreateError(C::ServiceInCorruptedState) => {
            ShmError::Corrupted { service, detail }
        }
        E::EventOpenError(O::InsufficientPermissions)
        | E::EventCreateError(C::InsufficientPermissions) => {
            ShmError::Permission { service, detail }
        }
        E::EventOpenError(O::ExceedsMaxNumberOfNodes) => ShmError::Full {
            service,
            what: "node",
            hint: TOO_MANY_NODES,
            detail,
        },
        _ => ShmError::Open {
            service,
            what: "the event service",
            detail,
        },
    }
}

/// Creates a publisher of byte slices with the given initial slice length and backpressure.
/// Creates a port with [`with_retries`]: a full port table is retried (after cleaning up dead
/// nodes, which may hold the slot) and then reported as [`ShmError::Full`]; any other failure
/// as [`ShmError::Open`].
fn create_port<T, E: fmt::Debug>(
    name: &str,
    (what, port): (&'static str, &'static str),
    hint: &'static str,
    create: impl FnMut() -> Result<T, E>,
    is_full: impl Fn(&E) -> bool,
) -> Result<T, ShmError> {
    with_retries(create, |e| is_full(e).then_some(true)).map_err(|e| {
        if is_full(&e) {
            ShmError::Full {
                service: name.to_owned(),
                what,
                hint,
                detail: format!("{e:?}"),
            }
        } else {
            ShmError::Open {
                service: name.to_owned(),
                what: port,
                detail: format!("{e:?}"),
            }
        }
    })
}

fn create_publisher(
    service: &BytesService,
    name: &str,
    initial_max_slice_len: usize,
    backpressure: Option<Arc<AtomicU64>>,
    hint: &'static str,
) -> Result<Publisher<Ipc, [u8], ()>, ShmError> {
    create_port(
        name,
        ("publisher", "a publisher"),
        hint,
        || {
            let builder = service
                .publisher_builder()
                .initial_max_slice_len(initial_max_slice_len)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(PUBLISHER_MAX_LOANED)
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered);
            match backpressure.clone() {
                // Wait while the reader's buffer is full, but only until the deadline of the
                // current `send` (nanoseconds in `limit`); then fail instead of dropping.
                Some(limit) => builder
                    .set_backpressure_handler(move |info: &BackpressureInfo| {
                        let waited =
                            u64::try_from(info.elapsed_time.as_nanos()).unwrap_or(u64::MAX);
                        if waited >= limit.load(Ordering::Relaxed) {
                            BackpressureAction::DiscardDataAndFail
                        } else {
                            BackpressureAction::Retry
                        }
                    })
                    .create(),
                None => builder.create(),
            }
        },
        |e| matches!(e, PublisherCreateError::ExceedsMaxSupportedPublishers),
    )
}

fn create_subscriber(
    service: &BytesService,
    name: &str,
    buffer: usize,
    hint: &'static str,
) -> Result<Subscriber<Ipc, [u8], ()>, ShmError> {
    create_port(
        name,
        ("subscriber", "a subscriber"),
        hint,
        || service.subscriber_builder().buffer_size(buffer).create(),
        |e| matches!(e, SubscriberCreateError::ExceedsMaxSupportedSubscribers),
    )
}

fn create_listener(
    events: &EventFactory<Ipc>,
    name: &str,
    hint: &'static str,
) -> Result<Listener<Ipc>, ShmError> {
    create_port(
        name,
        ("listener", "a listener"),
        hint,
        || events.listener_builder().create(),
        |e| matches!(e, ListenerCreateError::ExceedsMaxSupportedListeners),
    )
}

fn create_notifier(
    events: &EventFactory<Ipc>,
    name: &str,
    hint: &'static str,
) -> Result<Notifier<Ipc>, ShmError> {
    create_port(
        name,
        ("notifier", "a notifier"),
        hint,
        || events.notifier_builder().create(),
        |e| matches!(e, NotifierCreateError::ExceedsMaxSupportedNotifiers),
    )
}

/// Wakes the readers; a failed wake-up is only logged (they also poll every `WAIT_SLICE`).
fn notify(notifier: &Notifier<Ipc>, name: &str) {
    if let Err(e) = notifier.notify() {
        tracing::debug!(service = name, error = ?e, "wake-up notification failed");
    }
}

/// Waits for a notification, at most `timeout` and at most `WAIT_SLICE`. Returning says nothing
/// about whether data is there: the caller looks again.
fn wait_event(listener: &Listener<Ipc>, timeout: Duration, name: &str) -> Result<(), ShmError> {
    match listener.timed_wait(|_| {}, timeout.min(WAIT_SLICE)) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(ShmError::Event {
            service: name.to_owned(),
            detail: format!("{e:?}"),
        }),
    }
}

/// Drops notifications that are already pending, so the next wait does not wake for old data.
fn drain_events(listener: &Listener<Ipc>) {
    // Best effort: a failure here only costs a spurious wake-up later.
    let _ = listener.try_wait(|_| {});
}

fn receive_error(name: &str, e: impl fmt::Debug) -> ShmError {
    ShmError::Receive {
        service: name.to_owned(),
        detail: format!("{e:?}"),
    }
}

fn loan_error(name: &str, len: usize, e: LoanError) -> ShmError {
    match e {
        LoanError::OutOfMemory => ShmError::OutOfMemory {
            service: name.to_owned(),
            len,
            detail: format!("{e:?}"),
        },
        _ => ShmError::Send {
            service: name.to_owned(),
            detail: format!("loan: {e:?}"),
        },
    }
}

/// One publish-subscribe service and its `/ready` event, opened (or created) on a node of
/// their own: what every sending and receiving end is built on. Declared after the ports that
/// use it in [`Subscription`] and [`Publication`], so it is dropped after them.
struct Endpoints {
    service: BytesService,
    events: EventFactory<Ipc>,
    _node: Node<Ipc>,
    name: String,
    ready_name: String,
}

impl Endpoints {
    /// Opens node `role`, service `name` and its event `name/ready` with the given settings.
    fn open(
        name: &str,
        role: &str,
        pubsub: PubSubSettings,
        event: EventSettings,
    ) -> Result<Self, ShmError> {
        let ready_name = ready_name(name);
        let node = open_node(role)?;
        let service = open_pubsub(&node, name, pubsub)?;
        let events = open_event(&node, &ready_name, event)?;
        Ok(Self {
            service,
            events,
            _node: node,
            name: name.to_owned(),
            ready_name,
        })
    }
}

/// A subscriber of one publish-subscribe service with the listener of its wake-up event: what
/// both receiving ends are made of. Lives on the thread that opened it (not `Send`).
struct Subscription {
    subscriber: Subscriber<Ipc, [u8], ()>,
    listener: Listener<Ipc>,
    ends: Endpoints,
}

impl Subscription {
    /// Opens (or creates) service `name` and its event with the given settings and subscribes
    /// with a buffer of `buffer` samples; `hint` says what a full port table means.
    fn open(
        name: &str,
        role: &str,
        pubsub: PubSubSettings,
        event: EventSettings,
        buffer: usize,
        hint: &'static str,
    ) -> Result<Self, ShmError> {
        let ends = Endpoints::open(name, role, pubsub, event)?;
        let listener = create_listener(&ends.events, &ends.ready_name, hint)?;
        let subscriber = create_subscriber(&ends.service, name, buffer, hint)?;
        Ok(Self {
            subscriber,
            listener,
            ends,
        })
    }

    /// The next queued sample, if any, without waiting.
    fn next(&self) -> Result<Option<iceoryx2::sample::Sample<Ipc, [u8], ()>>, ShmError> {
        self.subscriber
            .receive()
            .map_err(|e| receive_error(&self.ends.name, e))
    }

    /// Calls `take` until it returns something, waiting on the event between tries, for up to
    /// `timeout`; `Ok(None)` when nothing came.
    fn wait_for<R>(
        &mut self,
        timeout: std::time::Duration,
        mut take: impl FnMut(&mut Self) -> Result<Option<R>, ShmError>,
    ) -> Result<Option<R>, ShmError> {
        let deadline = Deadline::after(timeout);
        loop {
            if let Some(r) = take(self)? {
                drain_events(&self.listener);
                return Ok(Some(r));
            }
            let left = deadline.left();
            if left.is_zero() {
                return Ok(None);
            }
            wait_event(&self.listener, left, &self.ends.ready_name)?;
        }
    }
}

/// The learner's end of the experience service: receives the payloads of all workers.
///
/// Lives on the thread that opened it (not `Send`).
pub struct ExperienceReceiver {
    sub: Subscription,
    /// Most samples one `receive` hands out (what could be queued when it starts).
    max_batch: usize,
}

impl fmt::Debug for ExperienceReceiver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExperienceReceiver")
            .field("service", &self.sub.ends.name)
            .finish_non_exhaustive()
    }
}

impl ExperienceReceiver {
    /// Opens (or creates) the experience service of a run for up to `max_workers` workers and
    /// subscribes to it. Only one receiver can be subscribed at a time: a second live learner
    /// with the same run id gets [`ShmError::Full`]; a dead one is cleaned up first.
    pub fn open(names: &ShmNames, max_workers: usize) -> Result<Self, ShmError> {
        let settings = PubSubSettings::experience(max_workers);
        let sub = Subscription::open(
            &names.experience,
            "maca-experience-rx",
            settings,
            EventSettings::experience(max_workers),
            EXPERIENCE_BUFFER,
            ANOTHER_LEARNER,
        )?;
        Ok(Self {
            sub,
            max_batch: EXPERIENCE_BUFFER * settings.max_publishers,
        })
    }

    /// Waits up to `timeout` for at least one sample, then hands every available payload to `f`;
    /// returns how many.
    ///
    /// Returns `Ok(0)` when nothing came within `timeout`. Hands out at most as many payloads as
    /// can be queued at once (16 per worker), so a steady inflow cannot keep it from returning.
    pub fn receive(
        &mut self,
        timeout: std::time::Duration,
        mut f: impl FnMut(&[u8]),
    ) -> Result<usize, ShmError> {
        let max_batch = self.max_batch;
        let n = self.sub.wait_for(timeout, |sub| {
            let mut n = 0;
            while n < max_batch {
                match sub.next()? {
                    Some(sample) => {
                        f(sample.payload());
                        n += 1;
                    }
                    None => break,
                }
            }
            Ok((n > 0).then_some(n))
        })?;
        Ok(n.unwrap_or(0))
    }
}

/// One publisher of a service and the notifier of its `/ready` event, with the node and factories
/// that keep them alive: what [`ExperienceSender`] and [`PolicyPublisher`] share.
struct Publication {
    publisher: Publisher<Ipc, [u8], ()>,
    notifier: Notifier<Ipc>,
    ends: Endpoints,
}

impl Publication {
    /// Opens (or creates) service `name` and its event with the given settings and creates the
    /// publisher (first slice length `initial_len`, `wait_limit` for a blocking backpressure
    /// handler) and the notifier; `hint` says what a full port table means.
    fn open(
        name: &str,
        role: &str,
        pubsub: PubSubSettings,
        event: EventSettings,
        initial_len: usize,
        wait_limit: Option<Arc<AtomicU64>>,
        hint: &'static str,
    ) -> Result<Self, ShmError> {
        let ends = Endpoints::open(name, role, pubsub, event)?;
        let notifier = create_notifier(&ends.events, &ends.ready_name, hint)?;
        let publisher = create_publisher(&ends.service, name, initial_len, wait_limit, hint)?;
        Ok(Self {
            publisher,
            notifier,
            ends,
        })
    }

    /// Wakes the readers.
    fn notify(&self) {
        notify(&self.notifier, &self.ends.ready_name);
    }

    /// Subscribers of the service now.
    fn subscribers(&self) -> usize {
        self.ends.service.dynamic_config().number_of_subscribers()
    }

    fn send_error(&self, e: impl fmt::Debug) -> ShmError {
        ShmError::Send {
            service: self.ends.name.clone(),
            detail: format!("{e:?}"),
        }
    }
}

/// A worker's end of the experience service: sends payloads to the learner.
///
/// Lives on the thread that opened it (not `Send`).
pub struct ExperienceSender {
    publ: Publication,
    /// Deadline of the current send in nanoseconds, read by the backpressure handler.
    wait_limit: Arc<AtomicU64>,
}

impl fmt::Debug for ExperienceSender {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExperienceSender")
            .field("service", &self.publ.ends.name)
            .finish_non_exhaustive()
    }
}

impl ExperienceSender {
    /// Opens (or creates) the experience service of a run for up to `max_workers` workers and
    /// creates this worker's publisher.
    pub fn open(names: &ShmNames, max_workers: usize) -> Result<Self, ShmError> {
        let wait_limit = Arc::new(AtomicU64::new(0));
        let publ = Publication::open(
            &names.experience,
            "maca-experience-tx",
            PubSubSettings::experience(max_workers),
            EventSettings::experience(max_workers),
            EXPERIENCE_INITIAL_MAX_SLICE_LEN,
            Some(Arc::clone(&wait_limit)),
            TOO_MANY_WORKERS,
        )?;
        Ok(Self { publ, wait_limit })
    }

    /// Sends one payload. Ok(true): delivered to the learner; Ok(false): no learner subscribed
    /// right now (payload not delivered — caller decides); Err(ShmError::Timeout..) if the
    /// learner's buffer stayed full for `timeout`.
    ///
    /// "Delivered" means queued in the learner's buffer (16 payloads per worker). Nothing is
    /// dropped silently: while that buffer is full this waits (up to `timeout`), and after a
    /// timeout the payload is reported as not delivered. A timeout also triggers
    /// [`cleanup_dead_nodes`], so that a dead learner stops blocking: later sends then return
    /// `Ok(false)` at once, until a new learner subscribes.
    ///
    /// `Ok(false)` also comes when the learner went away while this send was waiting. A learner
    /// attaches to a new worker in its first [`receive`](ExperienceReceiver::receive) after the
    /// worker opened; until then a full buffer is waited on the same way.
    pub fn send(&mut self, payload: &[u8], timeout: std::time::Duration) -> Result<bool, ShmError> {
        let deadline = Deadline::after(timeout);
        let mut pause = RETRY_PAUSE_MIN;
        loop {
            let left = deadline.left();
            let limit = u64::try_from(left.as_nanos()).unwrap_or(u64::MAX);
            self.wait_limit.store(limit, Ordering::Relaxed);
            let sample = self
                .publ
                .publisher
                .loan_slice_uninit(payload.len())
                .map_err(|e| loan_error(&self.publ.ends.name, payload.len(), e))?;
            match sample.write_from_slice(payload).send() {
                Ok(0) => {
                    if self.publ.subscribers() == 0 {
                        return Ok(false);
                    }
                    // A learner is subscribed but has not attached its end of this connection
                    // yet, and the buffer is full: iceoryx2 refuses to wait for such a reader,
                    // so wait here (waking the learner) as for a full buffer, then send again.
                    self.publ.notify();
                    if left.is_zero() {
                        return Err(self.timed_out(timeout));
                    }
                    std::thread::sleep(pause.min(left));
                    pause = (pause * 2).min(RETRY_PAUSE_MAX);
                }
                Ok(_) => {
                    self.publ.notify();
                    return Ok(true);
                }
                Err(SendError::UnableToDeliver) => return Err(self.timed_out(timeout)),
                Err(e) => return Err(self.publ.send_error(e)),
            }
        }
    }

    /// The payload was not delivered within `timeout`: clean up a dead learner, if that is why.
    fn timed_out(&self, timeout: Duration) -> ShmError {
        cleanup_best_effort();
        ShmError::Timeout {
            service: self.publ.ends.name.clone(),
            timeout,
        }
    }
}

/// The learner's end of the policy service: publishes the newest policy weights to all workers.
///
/// Lives on the thread that opened it (not `Send`).
pub struct PolicyPublisher {
    publ: Publication,
    /// Number of subscribers seen by the last `update_connections`.
    subscribers: usize,
}

impl fmt::Debug for PolicyPublisher {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyPublisher")
            .field("service", &self.publ.ends.name)
            .finish_non_exhaustive()
    }
}

impl PolicyPublisher {
    /// Opens (or creates) the policy service of a run for up to `max_workers` workers and
    /// creates the learner's publisher. Only one publisher can exist at a time: a second live
    /// learner with the same run id gets [`ShmError::Full`]; a dead one is cleaned up first.
    pub fn open(names: &ShmNames, max_workers: usize) -> Result<Self, ShmError> {
        let publ = Publication::open(
            &names.policy,
            "maca-policy-tx",
            PubSubSettings::policy(max_workers),
            EventSettings::policy(max_workers),
            POLICY_INITIAL_MAX_SLICE_LEN,
            None,
            ANOTHER_LEARNER,
        )?;
        let subscribers = publ.subscribers();
        Ok(Self { publ, subscribers })
    }

    /// Publishes `payload` as the newest weights: every subscribed worker gets it (replacing
    /// weights it has not read yet), and workers that subscribe later get it from the history.
    pub fn publish(&mut self, payload: &[u8]) -> Result<(), ShmError> {
        self.publish_with(payload.len(), |buf| buf.copy_from_slice(payload))
    }

    /// Like [`publish`](Self::publish), but `write` fills the `len` bytes of the sample in
    /// shared memory itself (an encoder writes straight into it: one copy fewer).
    pub fn publish_with(
        &mut self,
        len: usize,
        write: impl FnOnce(&mut [u8]),
    ) -> Result<(), ShmError> {
        let mut sample = self
            .publ
            .publisher
            .loan_slice(len)
            .map_err(|e| loan_error(&self.publ.ends.name, len, e))?;
        write(sample.payload_mut());
        sample.send().map_err(|e| self.publ.send_error(e))?;
        self.subscribers = self.publ.subscribers();
        self.publ.notify();
        Ok(())
    }

    /// Connects workers that subscribed since the last call or publish and hands them the
    /// newest weights from the history (waking them).
    ///
    /// iceoryx2 delivers history only from the publisher's side, when it updates its
    /// connections: without this call a late-joining worker gets weights at the next
    /// [`publish`](Self::publish). Call it regularly from the learner's loop; it is cheap when
    /// nothing changed.
    pub fn update_connections(&mut self) -> Result<(), ShmError> {
        self.publ
            .publisher
            .update_connections()
            .map_err(|e| self.publ.send_error(e))?;
        let now = self.publ.subscribers();
        if now > self.subscribers {
            self.publ.notify();
        }
        self.subscribers = now;
        Ok(())
    }
}

/// A worker's end of the policy service: receives the newest policy weights.
///
/// Lives on the thread that opened it (not `Send`).
pub struct PolicyReceiver {
    sub: Subscription,
}

impl fmt::Debug for PolicyReceiver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyReceiver")
            .field("service", &self.sub.ends.name)
            .finish_non_exhaustive()
    }
}

impl PolicyReceiver {
    /// Opens (or creates) the policy service of a run for up to `max_workers` workers and
    /// subscribes to it, asking for the newest published weights (history 1).
    pub fn open(names: &ShmNames, max_workers: usize) -> Result<Self, ShmError> {
        let sub = Subscription::open(
            &names.policy,
            "maca-policy-rx",
            PubSubSettings::policy(max_workers),
            EventSettings::policy(max_workers),
            POLICY_BUFFER,
            TOO_MANY_WORKERS,
        )?;
        Ok(Self { sub })
    }

    /// The newest payload published since the last call (older ones are skipped), without waiting.
    pub fn latest(&mut self) -> Result<Option<Vec<u8>>, ShmError> {
        self.latest_with(<[u8]>::to_vec)
    }

    /// Like [`latest`](Self::latest), but hands the payload to `read` where it lies in shared
    /// memory (a decoder reads it in place: one copy fewer).
    pub fn latest_with<R>(&mut self, read: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, ShmError> {
        Self::newest(&self.sub, read)
    }

    fn newest<R>(sub: &Subscription, read: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, ShmError> {
        let mut newest = None;
        while let Some(sample) = sub.next()? {
            newest = Some(sample);
        }
        Ok(newest.map(|sample| read(sample.payload())))
    }

    /// Like `latest`, but waits up to `timeout` for one.
    pub fn wait(&mut self, timeout: std::time::Duration) -> Result<Option<Vec<u8>>, ShmError> {
        self.wait_with(timeout, <[u8]>::to_vec)
    }

    /// Like [`latest_with`](Self::latest_with), but waits up to `timeout` for one.
    pub fn wait_with<R>(
        &mut self,
        timeout: std::time::Duration,
        read: impl FnOnce(&[u8]) -> R,
    ) -> Result<Option<R>, ShmError> {
        let mut read = Some(read);
        self.sub.wait_for(timeout, |sub| {
            let mut got = None;
            let newest = Self::newest(sub, |b| {
                if let Some(f) = read.take() {
                    got = Some(f(b));
                }
            })?;
            Ok(newest.and(got))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    use std::sync::atomic::AtomicUsize;
    use std::sync::{Barrier, mpsc};

    const WORKERS: usize = 4;

    /// A run id no other test (or test process) uses.
    fn unique_names(tag: &str) -> ShmNames {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        ShmNames::for_run(&format!("test-{tag}-{}-{n}-{nanos}", std::process::id()))
    }

    #[test]
    fn a_run_id_is_locked_once_per_host() {
        let id = format!("lock-test-{}", std::process::id());
        let first = RunLock::acquire(&id).unwrap();
        let again = RunLock::acquire(&id).unwrap_err();
        assert!(again.to_string().contains("already served"), "{again}");
        assert!(RunLock::acquire(&format!("{id}-other")).is_ok());
        let path = first.path().to_path_buf();
        drop(first);
        assert!(!path.exists(), "a stopped learner leaves no lock file");
        let third = RunLock::acquire(&id).unwrap();
        // A lock file nobody holds (a learner killed with SIGKILL) is removed; a held one stays.
        let stale = RunLock::dir().join(format!("maca-run-stale-{}.lock", std::process::id()));
        std::fs::write(&stale, b"1 gone\n").unwrap();
        assert!(remove_stale_run_locks() >= 1);
        assert!(!stale.exists());
        assert!(third.path().exists());
        drop(third);
    }

    /// Payload `seq` of sender `sender`: a header, then words derived from both and the offset.
    fn payload(sender: u8, seq: u32, len: usize) -> Vec<u8> {
        let mut v = vec![0u8; len.max(5)];
        v[0] = sender;
        v[1..5].copy_from_slice(&seq.to_le_bytes());
        let key = (u64::from(sender) << 32 | u64::from(seq)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        for (i, word) in v[5..].chunks_mut(8).enumerate() {
            let x = key ^ (i as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            word.copy_from_slice(&x.to_le_bytes()[..word.len()]);
        }
        v
    }

    fn header(p: &[u8]) -> (u8, u32) {
        (p[0], u32::from_le_bytes([p[1], p[2], p[3], p[4]]))
    }

    #[test]
    fn names_for_run() {
        let names = ShmNames::for_run("r1");
        assert_eq!(names.experience, "maca/r1/experience");
        assert_eq!(names.policy, "maca/r1/policy");
        assert_eq!(ready_name(&names.policy), "maca/r1/policy/ready");
    }

    #[test]
    fn experience_two_senders_arrive_intact_and_in_order() {
        const PER_SENDER: u32 = 200;
        // Includes sizes above the initial max slice length, which grow the pools.
        const SIZES: [usize; 7] = [5, 100, 4096, 65_536, 70_000, 300_000, 1_500_000];
        let names = unique_names("exp");
        let barrier = Arc::new(Barrier::new(3));
        // Dropping a sender unlinks its shared memory: senders wait for the receiver to finish.
        let done = Arc::new(Barrier::new(3));

        let receiver = {
            let (names, barrier, done) = (names.clone(), Arc::clone(&barrier), Arc::clone(&done));
            std::thread::spawn(move || {
                let mut rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
                barrier.wait();
                let mut next = [0u32; 2];
                let mut total = 0usize;
                let deadline = Instant::now() + Duration::from_secs(20);
                while total < 2 * PER_SENDER as usize {
                    assert!(Instant::now() < deadline, "only {total} payloads arrived");
                    total += rx
                        .receive(Duration::from_millis(200), |p| {
                            let (sender, seq) = header(p);
                            assert_eq!(seq, next[sender as usize], "sender {sender} out of order");
                            let len = SIZES[seq as usize % SIZES.len()];
                            assert_eq!(p, payload(sender, seq, len).as_slice());
                            next[sender as usize] += 1;
                        })
                        .unwrap();
                }
                assert_eq!(rx.receive(Duration::from_millis(50), |_| {}).unwrap(), 0);
                done.wait();
                next
            })
        };
        let senders: Vec<_> = (0..2u8)
            .map(|sender| {
                let (names, barrier, done) =
                    (names.clone(), Arc::clone(&barrier), Arc::clone(&done));
                std::thread::spawn(move || {
                    barrier.wait();
                    let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
                    for seq in 0..PER_SENDER {
                        let p = payload(sender, seq, SIZES[seq as usize % SIZES.len()]);
                        assert!(
                            tx.send(&p, Duration::from_secs(10)).unwrap(),
                            "not delivered"
                        );
                    }
                    done.wait();
                })
            })
            .collect();
        for s in senders {
            s.join().unwrap();
        }
        assert_eq!(receiver.join().unwrap(), [PER_SENDER; 2]);
    }

    #[test]
    fn policy_late_joiner_gets_newest_then_updates() {
        let names = unique_names("pol");
        let mut publisher = PolicyPublisher::open(&names, WORKERS).unwrap();
        for v in 1..=5u8 {
            publisher.publish(&vec![v; 300_000]).unwrap();
        }
        let mut rx = PolicyReceiver::open(&names, WORKERS).unwrap();
        // History is handed over by the publisher when it updates its connections.
        publisher.update_connections().unwrap();
        assert_eq!(
            rx.wait(Duration::from_secs(2)).unwrap(),
            Some(vec![5; 300_000])
        );
        assert_eq!(rx.latest().unwrap(), None);

        publisher.publish(&[6; 10]).unwrap();
        assert_eq!(rx.wait(Duration::from_secs(2)).unwrap(), Some(vec![6; 10]));

        // Older unread weights are skipped; larger payloads than the initial slice work too.
        publisher.publish(&[7; 10]).unwrap();
        publisher.publish(&vec![8; 700_000]).unwrap();
        assert_eq!(rx.latest().unwrap(), Some(vec![8; 700_000]));
        assert_eq!(rx.wait(Duration::from_millis(50)).unwrap(), None);
    }

    #[test]
    fn policy_wait_wakes_on_publish_from_another_thread() {
        let names = unique_names("polwake");
        let (ready_tx, ready_rx) = mpsc::channel();
        let worker = {
            let names = names.clone();
            std::thread::spawn(move || {
                let mut rx = PolicyReceiver::open(&names, WORKERS).unwrap();
                ready_tx.send(()).unwrap();
                let start = Instant::now();
                let got = rx.wait(Duration::from_secs(5)).unwrap();
                (got, start.elapsed())
            })
        };
        ready_rx.recv().unwrap();
        let mut publisher = PolicyPublisher::open(&names, WORKERS).unwrap();
        std::thread::sleep(Duration::from_millis(20));
        publisher.publish(b"weights").unwrap();
        let (got, waited) = worker.join().unwrap();
        assert_eq!(got.as_deref(), Some(&b"weights"[..]));
        assert!(
            waited < Duration::from_secs(2),
            "woke only after {waited:?}"
        );
    }

    #[test]
    fn send_without_receiver_is_not_delivered() {
        let names = unique_names("norx");
        let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
        let start = Instant::now();
        assert!(!tx.send(b"lost?", Duration::from_secs(5)).unwrap());
        assert!(start.elapsed() < Duration::from_secs(1));
        // Once a learner subscribes, sends are delivered.
        let mut rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
        assert!(tx.send(b"hello", Duration::from_secs(5)).unwrap());
        let mut got = Vec::new();
        assert_eq!(
            rx.receive(Duration::from_secs(2), |p| got.push(p.to_vec()))
                .unwrap(),
            1
        );
        assert_eq!(got, vec![b"hello".to_vec()]);
    }

    #[test]
    fn send_times_out_when_learner_buffer_stays_full() {
        let names = unique_names("full");
        let mut rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
        let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
        // The learner reads once (which attaches it to the worker's connection), then stops.
        assert!(
            tx.send(&payload(0, 0, 100), Duration::from_secs(1))
                .unwrap()
        );
        assert_eq!(rx.receive(Duration::from_secs(1), |_| {}).unwrap(), 1);
        for seq in 1..=EXPERIENCE_BUFFER as u32 {
            assert!(
                tx.send(&payload(0, seq, 100), Duration::from_secs(1))
                    .unwrap()
            );
        }
        let start = Instant::now();
        let err = tx
            .send(&payload(0, 999, 100), Duration::from_millis(200))
            .unwrap_err();
        let waited = start.elapsed();
        assert!(matches!(err, ShmError::Timeout { .. }), "{err}");
        assert!(
            waited >= Duration::from_millis(200),
            "gave up after {waited:?}"
        );
        assert!(
            waited < Duration::from_secs(2),
            "gave up only after {waited:?}"
        );
        // The timed-out payload was not delivered; the queued ones are intact.
        let mut seqs = Vec::new();
        rx.receive(Duration::from_secs(1), |p| seqs.push(header(p).1))
            .unwrap();
        assert_eq!(seqs, (1..=EXPERIENCE_BUFFER as u32).collect::<Vec<_>>());
        // With room again, sending works.
        assert!(
            tx.send(&payload(0, 1000, 100), Duration::from_secs(1))
                .unwrap()
        );
        let mut seqs = Vec::new();
        rx.receive(Duration::from_secs(1), |p| seqs.push(header(p).1))
            .unwrap();
        assert_eq!(seqs, vec![1000]);
    }

    #[test]
    fn send_times_out_when_learner_never_reads() {
        let names = unique_names("neverread");
        let _rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
        let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
        // The learner never attaches to this worker; its buffer still takes 16 payloads.
        for seq in 0..EXPERIENCE_BUFFER as u32 {
            assert!(
                tx.send(&payload(0, seq, 100), Duration::from_secs(1))
                    .unwrap()
            );
        }
        let start = Instant::now();
        let err = tx
            .send(&payload(0, 99, 100), Duration::from_millis(100))
            .unwrap_err();
        let waited = start.elapsed();
        assert!(matches!(err, ShmError::Timeout { .. }), "{err}");
        assert!(
            waited >= Duration::from_millis(100),
            "gave up after {waited:?}"
        );
        assert!(
            waited < Duration::from_secs(2),
            "gave up only after {waited:?}"
        );
    }

    #[test]
    fn second_learner_is_refused() {
        let names = unique_names("twolearners");
        let _rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
        let err = ExperienceReceiver::open(&names, WORKERS).unwrap_err();
        assert!(
            matches!(
                err,
                ShmError::Full {
                    what: "subscriber",
                    ..
                }
            ),
            "{err}"
        );
        let _publisher = PolicyPublisher::open(&names, WORKERS).unwrap();
        let err = PolicyPublisher::open(&names, WORKERS).unwrap_err();
        assert!(
            matches!(
                err,
                ShmError::Full {
                    what: "publisher",
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn larger_max_workers_than_the_service_is_incompatible() {
        let names = unique_names("compat");
        let _rx = ExperienceReceiver::open(&names, 2).unwrap();
        let err = ExperienceSender::open(&names, 64).unwrap_err();
        assert!(matches!(err, ShmError::Incompatible { .. }), "{err}");
    }

    /// Env var that makes [`child_learner`] run (in a child process of the kill test).
    const CHILD_RUN_ENV: &str = "MACA_SHM_TEST_CHILD_RUN";

    /// Not a test of its own: the learner process that `killed_learner_...` spawns and kills.
    /// It reads one payload (which attaches it to the worker's connection), then stops reading.
    #[test]
    #[ignore = "run only as a child process of killed_learner_is_replaced_without_blocking_workers"]
    fn child_learner() {
        let Ok(run) = std::env::var(CHILD_RUN_ENV) else {
            return;
        };
        let mut rx = ExperienceReceiver::open(&ShmNames::for_run(&run), WORKERS).unwrap();
        println!("CHILD-READY");
        let got = rx.receive(Duration::from_secs(10), |_| {}).unwrap();
        println!("CHILD-GOT-{got}");
        // Bounded, in case the parent died without killing us.
        std::thread::sleep(Duration::from_secs(10));
    }

    #[test]
    fn killed_learner_is_replaced_without_blocking_workers() {
        let run = format!("test-kill-{}", std::process::id());
        let names = ShmNames::for_run(&run);
        let test_path = module_path!().split_once("::").map_or("", |(_, rest)| rest);
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                &format!("{test_path}::child_learner"),
                "--exact",
                "--ignored",
                "--nocapture",
            ])
            .env(CHILD_RUN_ENV, &run)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let mut wait_for = |what: &str| {
            assert!(
                lines.any(|l| l.unwrap().contains(what)),
                "child learner did not print {what}"
            );
        };
        wait_for("CHILD-READY");

        // The worker's first payload reaches the child learner; then the child stops reading,
        // the worker fills its buffer and blocks on it.
        let (go_tx, go_rx) = mpsc::channel::<()>();
        let (step_tx, step_rx) = mpsc::channel::<()>();
        let (result_tx, result_rx) = mpsc::channel();
        let worker = {
            let names = names.clone();
            std::thread::spawn(move || {
                let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
                assert!(
                    tx.send(&payload(1, 0, 1000), Duration::from_secs(1))
                        .unwrap()
                );
                go_rx.recv().unwrap();
                for seq in 1..=EXPERIENCE_BUFFER as u32 {
                    assert!(
                        tx.send(&payload(1, seq, 1000), Duration::from_secs(1))
                            .unwrap()
                    );
                }
                step_tx.send(()).unwrap();
                go_rx.recv().unwrap();
                let start = Instant::now();
                let blocked = tx.send(&payload(1, 100, 1000), Duration::from_secs(5));
                let waited = start.elapsed();
                go_rx.recv().unwrap();
                let after = tx.send(&payload(1, 101, 1000), Duration::from_secs(5));
                result_tx
                    .send((blocked.unwrap(), waited, after.unwrap()))
                    .unwrap();
                // Dropping the sender unlinks its shared memory: keep it until the learner read.
                go_rx.recv().unwrap();
            })
        };
        wait_for("CHILD-GOT-1");
        go_tx.send(()).unwrap();
        step_rx.recv().unwrap();
        child.kill().unwrap();
        child.wait().unwrap();
        go_tx.send(()).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        // The restarted learner cleans up the dead one, which releases the blocked worker.
        let mut rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
        go_tx.send(()).unwrap();
        let (blocked, waited, after) = result_rx.recv().unwrap();
        assert!(
            waited < Duration::from_secs(4),
            "worker stayed blocked for {waited:?}"
        );
        assert!(after, "the new learner did not get the next payload");
        let mut seqs = Vec::new();
        rx.receive(Duration::from_secs(2), |p| seqs.push(header(p).1))
            .unwrap();
        go_tx.send(()).unwrap();
        worker.join().unwrap();
        // The blocked payload either counts as not delivered, or (when the new learner
        // subscribed before the worker looked again) went to the new learner: never both.
        let expected = if blocked { vec![100, 101] } else { vec![101] };
        assert_eq!(seqs, expected);
    }

    #[test]
    fn cleanup_dead_nodes_runs() {
        // Nothing of ours is dead here; it must just succeed.
        cleanup_dead_nodes().unwrap();
    }
}
