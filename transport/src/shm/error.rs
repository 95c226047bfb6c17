//! Errors of the shared-memory transport, and the translation of iceoryx2's into them.

use super::*;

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

pub(super) fn pubsub_open_error(service: &str, e: PublishSubscribeOpenOrCreateError) -> ShmError {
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

pub(super) fn event_open_error(service: &str, e: EventOpenOrCreateError) -> ShmError {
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

pub(super) fn receive_error(name: &str, e: impl fmt::Debug) -> ShmError {
    ShmError::Receive {
        service: name.to_owned(),
        detail: format!("{e:?}"),
    }
}

pub(super) fn loan_error(name: &str, len: usize, e: LoanError) -> ShmError {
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
