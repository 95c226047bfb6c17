//! Opening iceoryx2 nodes, services and ports with retries, events, and the two shapes shared
//! by both directions: a [`Subscription`] (subscriber + listener) and a [`Publication`]
//! (publisher + notifier).

use super::*;

/// Creates this value's own node (cleaning up dead nodes first, best effort).
pub(super) fn open_node(role: &str) -> Result<Node<Ipc>, ShmError> {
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

pub(super) fn service_name(name: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(name).map_err(|e| ShmError::InvalidName {
        name: name.to_owned(),
        detail: format!("{e:?}"),
    })
}

/// Runs `attempt` until it succeeds, fails for good, or `OPEN_RETRIES` retries are used up.
/// `retry` tells whether an error is worth retrying and whether to clean up dead nodes first.
pub(super) fn with_retries<T, E>(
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
pub(super) struct PubSubSettings {
    pub(super) max_publishers: usize,
    pub(super) max_subscribers: usize,
    pub(super) max_nodes: usize,
    pub(super) buffer: usize,
    pub(super) borrowed: usize,
    pub(super) history: usize,
    pub(super) safe_overflow: bool,
}

impl PubSubSettings {
    pub(super) fn experience(max_workers: usize) -> Self {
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

    pub(super) fn policy(max_workers: usize) -> Self {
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
pub(super) struct EventSettings {
    pub(super) max_notifiers: usize,
    pub(super) max_listeners: usize,
    pub(super) max_nodes: usize,
}

impl EventSettings {
    pub(super) fn experience(max_workers: usize) -> Self {
        let notifiers = max_workers.max(1) + WORKER_SLACK;
        // Two listeners: the learner, plus a dead one not yet cleaned up (harmless).
        Self {
            max_notifiers: notifiers,
            max_listeners: 2,
            max_nodes: notifiers + 2,
        }
    }

    pub(super) fn policy(max_workers: usize) -> Self {
        let listeners = max_workers.max(1) + WORKER_SLACK;
        Self {
            max_notifiers: 2,
            max_listeners: listeners,
            max_nodes: listeners + 2,
        }
    }
}

pub(super) fn open_pubsub(
    node: &Node<Ipc>,
    name: &str,
    s: PubSubSettings,
) -> Result<BytesService, ShmError> {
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

pub(super) fn open_event(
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

/// Creates a publisher of byte slices with the given initial slice length and backpressure.
/// Creates a port with [`with_retries`]: a full port table is retried (after cleaning up dead
/// nodes, which may hold the slot) and then reported as [`ShmError::Full`]; any other failure
/// as [`ShmError::Open`].
pub(super) fn create_port<T, E: fmt::Debug>(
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

pub(super) fn create_publisher(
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

pub(super) fn create_subscriber(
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

pub(super) fn create_listener(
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

pub(super) fn create_notifier(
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
pub(super) fn notify(notifier: &Notifier<Ipc>, name: &str) {
    if let Err(e) = notifier.notify() {
        tracing::debug!(service = name, error = ?e, "wake-up notification failed");
    }
}

/// Waits for a notification, at most `timeout` and at most `WAIT_SLICE`. Returning says nothing
/// about whether data is there: the caller looks again.
pub(super) fn wait_event(
    listener: &Listener<Ipc>,
    timeout: Duration,
    name: &str,
) -> Result<(), ShmError> {
    match listener.timed_wait(|_| {}, timeout.min(WAIT_SLICE)) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(ShmError::Event {
            service: name.to_owned(),
            detail: format!("{e:?}"),
        }),
    }
}

/// Drops notifications that are already pending, so the next wait does not wake for old data.
pub(super) fn drain_events(listener: &Listener<Ipc>) {
    // Best effort: a failure here only costs a spurious wake-up later.
    let _ = listener.try_wait(|_| {});
}

/// One publish-subscribe service and its `/ready` event, opened (or created) on a node of
/// their own: what every sending and receiving end is built on. Declared after the ports that
/// use it in [`Subscription`] and [`Publication`], so it is dropped after them.
pub(super) struct Endpoints {
    pub(super) service: BytesService,
    pub(super) events: EventFactory<Ipc>,
    pub(super) _node: Node<Ipc>,
    pub(super) name: String,
    pub(super) ready_name: String,
}

impl Endpoints {
    /// Opens node `role`, service `name` and its event `name/ready` with the given settings.
    pub(super) fn open(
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
pub(super) struct Subscription {
    pub(super) subscriber: Subscriber<Ipc, [u8], ()>,
    pub(super) listener: Listener<Ipc>,
    pub(super) ends: Endpoints,
}

impl Subscription {
    /// Opens (or creates) service `name` and its event with the given settings and subscribes
    /// with a buffer of `buffer` samples; `hint` says what a full port table means.
    pub(super) fn open(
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
    pub(super) fn next(&self) -> Result<Option<iceoryx2::sample::Sample<Ipc, [u8], ()>>, ShmError> {
        self.subscriber
            .receive()
            .map_err(|e| receive_error(&self.ends.name, e))
    }

    /// Calls `take` until it returns something, waiting on the event between tries, for up to
    /// `timeout`; `Ok(None)` when nothing came.
    pub(super) fn wait_for<R>(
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

/// One publisher of a service and the notifier of its `/ready` event, with the node and factories
/// that keep them alive: what [`ExperienceSender`] and [`PolicyPublisher`] share.
pub(super) struct Publication {
    pub(super) publisher: Publisher<Ipc, [u8], ()>,
    pub(super) notifier: Notifier<Ipc>,
    pub(super) ends: Endpoints,
}

impl Publication {
    /// Opens (or creates) service `name` and its event with the given settings and creates the
    /// publisher (first slice length `initial_len`, `wait_limit` for a blocking backpressure
    /// handler) and the notifier; `hint` says what a full port table means.
    pub(super) fn open(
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
    pub(super) fn notify(&self) {
        notify(&self.notifier, &self.ends.ready_name);
    }

    /// Subscribers of the service now.
    pub(super) fn subscribers(&self) -> usize {
        self.ends.service.dynamic_config().number_of_subscribers()
    }

    pub(super) fn send_error(&self, e: impl fmt::Debug) -> ShmError {
        ShmError::Send {
            service: self.ends.name.clone(),
            detail: format!("{e:?}"),
        }
    }
}
