//! The `maca.v1.Learner` RPCs: Register (every field of the hello checked before a worker is
//! admitted), PushExperience, SubscribePolicy, GetStatus and WatchStatus.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use maca_proto::v1::learner_server::Learner;
use maca_proto::v1::{
    ExperienceChunk, PolicyRequest, PolicyUpdate, PushSummary, StatusRequest, TrainingStatus,
    WatchStatusRequest, WorkerConfig, WorkerHello,
};
use maca_transport::auth;
use maca_transport::shm::ShmNames;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::state::{Refusal, State, WorkerEntry};
use crate::{
    CHUNK_STEPS, MAX_MESSAGE_BYTES, MAX_NAME_BYTES, MAX_OBSERVER_STREAMS, SEED_BLOCK, Transport,
    layout_from_pb, layout_to_pb,
};

/// The `maca.v1.Learner` implementation.
#[derive(Debug, Clone)]
pub struct LearnerService {
    state: Arc<State>,
}

impl LearnerService {
    /// The RPCs over `state`.
    pub fn new(state: Arc<State>) -> Self {
        Self { state }
    }
}

/// Removes a worker when its policy stream ends, however it ends.
struct SubscriptionGuard {
    state: Arc<State>,
    worker: u64,
}

impl Drop for SubscriptionGuard {
    fn drop(&mut self) {
        if self.worker != 0 {
            self.state
                .drop_worker(self.worker, "its policy stream closed");
        }
    }
}

/// One of the [`MAX_OBSERVER_STREAMS`] slots for streams that belong to no worker; freed on
/// drop.
struct ObserverSlot(Arc<AtomicUsize>);

impl ObserverSlot {
    fn take(count: &Arc<AtomicUsize>) -> Result<Self, Status> {
        let prev = count.fetch_add(1, Ordering::SeqCst);
        if prev >= MAX_OBSERVER_STREAMS {
            count.fetch_sub(1, Ordering::SeqCst);
            return Err(Status::resource_exhausted(format!(
                "{MAX_OBSERVER_STREAMS} status or weight streams are open already: close one \
                 (workers register first and are not counted here)"
            )));
        }
        Ok(Self(Arc::clone(count)))
    }
}

impl Drop for ObserverSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

fn strip(u: &PolicyUpdate, weights: bool) -> PolicyUpdate {
    if weights {
        u.clone()
    } else {
        PolicyUpdate {
            actor_safetensors: Vec::new(),
            ..u.clone()
        }
    }
}

#[tonic::async_trait]
impl Learner for LearnerService {
    async fn register(&self, req: Request<WorkerHello>) -> Result<Response<WorkerConfig>, Status> {
        let h = req.into_inner();
        let s = &self.state;
        let transport = check_hello(s, &h)?;
        let ours = s.scenario.layout();
        let registered = s.workers.lock().map(|w| w.len()).unwrap_or(usize::MAX);
        if registered >= s.max_workers {
            return Err(Status::resource_exhausted(format!(
                "this learner already serves {registered} workers, its limit (learner \
                 --max-workers): stop one or restart the learner with a higher limit"
            )));
        }
        let key = auth::random_hex(16).map_err(|e| Status::internal(e.to_string()))?;
        let id = s.next_worker.fetch_add(1, Ordering::SeqCst);
        let first_env_seed = s.next_env_seed.fetch_add(SEED_BLOCK, Ordering::SeqCst);
        let now = Instant::now();
        if let Ok(mut w) = s.workers.lock() {
            w.insert(
                id,
                WorkerEntry {
                    key: key.clone(),
                    host: h.host.clone(),
                    envs: h.envs,
                    transport,
                    registered: now,
                    last_seen: now,
                    policy_version: 0,
                    transitions: 0,
                    chunks_refused: 0,
                    subscribed: false,
                },
            );
        }
        tracing::info!(worker = id, host = %h.host, envs = h.envs, transport = transport.name(), "worker registered");
        let names = ShmNames::for_run(&s.run_id);
        let env_steps = s.policy.borrow().env_steps;
        Ok(Response::new(WorkerConfig {
            worker_id: id,
            run_id: s.run_id.clone(),
            scenario_name: s.scenario.name.clone(),
            scenario_json: s.scenario_json.clone(),
            layout: Some(layout_to_pb(&ours)),
            n_uavs: s.n as u32,
            algo: s.algo.clone(),
            train_config_json: s.train_json.clone(),
            first_env_seed,
            policy_version: s.current_version(),
            env_steps,
            max_message_bytes: MAX_MESSAGE_BYTES as u64,
            chunk_steps: CHUNK_STEPS,
            shm_experience_service: if transport == Transport::Shm {
                names.experience
            } else {
                String::new()
            },
            shm_policy_service: if transport == Transport::Shm {
                names.policy
            } else {
                String::new()
            },
            protocol: maca_proto::PROTOCOL_VERSION,
            shm_max_workers: s.max_workers as u32,
            worker_key: key,
        }))
    }

    async fn push_experience(
        &self,
        req: Request<Streaming<ExperienceChunk>>,
    ) -> Result<Response<PushSummary>, Status> {
        let bound = self.state.worker_of(req.metadata())?;
        let mut stream = req.into_inner();
        let shutdown = self.state.shutdown.clone();
        let mut summary = PushSummary::default();
        loop {
            let next = tokio::select! {
                m = stream.message() => m,
                () = shutdown.cancelled() => break,
            };
            let c = match next {
                Ok(Some(c)) => c,
                Ok(None) => break,
                Err(e) => {
                    // Bytes that are not an ExperienceChunk are refused and counted too.
                    if e.code() == tonic::Code::Internal || e.code() == tonic::Code::InvalidArgument
                    {
                        self.state
                            .refusals
                            .note(Refusal::NotAChunk, bound, e.message());
                        return Err(Status::invalid_argument(format!(
                            "not an ExperienceChunk: {}",
                            e.message()
                        )));
                    }
                    return Err(e);
                }
            };
            if c.worker_id != bound {
                self.state.refusals.note(
                    Refusal::WrongWorker,
                    bound,
                    &format!("a chunk tagged with worker {}'s id", c.worker_id),
                );
                return Err(Status::permission_denied(format!(
                    "this stream belongs to worker {bound}; a chunk tagged {} is refused",
                    c.worker_id
                )));
            }
            let e = self.state.accept(&c)?;
            summary.chunks_accepted += 1;
            summary.transitions_accepted += e.chunk.len() as u64;
            let state = Arc::clone(&self.state);
            let delivered = tokio::task::block_in_place(move || state.forward_blocking(e));
            if !delivered {
                return Err(Status::unavailable("the learner is shutting down"));
            }
        }
        Ok(Response::new(summary))
    }

    type SubscribePolicyStream = ReceiverStream<Result<PolicyUpdate, Status>>;

    async fn subscribe_policy(
        &self,
        req: Request<PolicyRequest>,
    ) -> Result<Response<Self::SubscribePolicyStream>, Status> {
        let keyed = if req.metadata().contains_key(auth::WORKER_KEY_HEADER) {
            Some(self.state.worker_of(req.metadata())?)
        } else {
            None
        };
        let r = req.into_inner();
        let state = Arc::clone(&self.state);
        if r.worker_id != 0 && keyed != Some(r.worker_id) {
            return Err(Status::permission_denied(format!(
                "the weight stream of worker {} needs its key ({}, from Register)",
                r.worker_id,
                auth::WORKER_KEY_HEADER
            )));
        }
        if r.worker_id != 0 {
            let mut w = state
                .workers
                .lock()
                .map_err(|_| Status::internal("worker table poisoned"))?;
            match w.get_mut(&r.worker_id) {
                Some(e) if !e.subscribed => e.subscribed = true,
                Some(_) => {
                    return Err(Status::already_exists(format!(
                        "worker {} already holds a policy stream",
                        r.worker_id
                    )));
                }
                None => {
                    return Err(Status::not_found(format!(
                        "unknown worker {}: register first",
                        r.worker_id
                    )));
                }
            }
        }
        let observer = if r.worker_id == 0 {
            Some(ObserverSlot::take(&state.observers)?)
        } else {
            None
        };
        // One update in flight: a slow reader gets the newest weights when it catches up, and
        // never a queue of stale ones.
        let (tx, rx) = mpsc::channel(1);
        let mut policy = state.policy.clone();
        let shutdown = state.shutdown.clone();
        tokio::spawn(async move {
            let _observer = observer;
            let guard = SubscriptionGuard {
                state: Arc::clone(&state),
                worker: r.worker_id,
            };
            let mut after = r.after_version;
            let first = policy.borrow_and_update().clone();
            if first.version > after || after == 0 {
                after = first.version;
                if tx.send(Ok(strip(&first, r.weights))).await.is_err() {
                    return;
                }
            }
            loop {
                tokio::select! {
                    changed = policy.changed() => {
                        if changed.is_err() { break; }
                        let u = policy.borrow_and_update().clone();
                        if u.version <= after { continue; }
                        after = u.version;
                        if tx.send(Ok(strip(&u, r.weights))).await.is_err() { break; }
                    }
                    () = tx.closed() => break,
                    () = shutdown.cancelled() => break,
                }
            }
            drop(guard);
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn get_status(
        &self,
        _req: Request<StatusRequest>,
    ) -> Result<Response<TrainingStatus>, Status> {
        Ok(Response::new(self.state.status()))
    }

    type WatchStatusStream = ReceiverStream<Result<TrainingStatus, Status>>;

    async fn watch_status(
        &self,
        req: Request<WatchStatusRequest>,
    ) -> Result<Response<Self::WatchStatusStream>, Status> {
        let ms = match req.into_inner().interval_ms {
            0 => 1000,
            m => m.clamp(50, 60_000),
        };
        let observer = ObserverSlot::take(&self.state.observers)?;
        let (tx, rx) = mpsc::channel(1);
        let state = Arc::clone(&self.state);
        tokio::spawn(async move {
            let _observer = observer;
            let mut tick = tokio::time::interval(Duration::from_millis(u64::from(ms)));
            let shutdown = state.shutdown.clone();
            loop {
                tokio::select! {
                    _ = tick.tick() => {
                        if tx.send(Ok(state.status())).await.is_err() { break; }
                    }
                    () = tx.closed() => break,
                    () = shutdown.cancelled() => break,
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}

/// Checks every field of a worker's hello against what `s` serves; the transport it asked for.
fn check_hello(s: &State, h: &WorkerHello) -> Result<Transport, Status> {
    for (field, value) in [
        ("host", &h.host),
        ("run_id", &h.run_id),
        ("scenario", &h.scenario),
        ("transport", &h.transport),
    ] {
        if value.len() > MAX_NAME_BYTES {
            return Err(Status::invalid_argument(format!(
                "{field} is {} bytes long; at most {MAX_NAME_BYTES} are accepted",
                value.len()
            )));
        }
    }
    if h.protocol != maca_proto::PROTOCOL_VERSION {
        return Err(Status::failed_precondition(format!(
            "protocol {} is not spoken here (the learner speaks {}): use matching builds",
            h.protocol,
            maca_proto::PROTOCOL_VERSION
        )));
    }
    if !h.run_id.is_empty() && h.run_id != s.run_id {
        return Err(Status::failed_precondition(format!(
            "this learner serves run '{}', not '{}'",
            s.run_id, h.run_id
        )));
    }
    if !h.scenario.is_empty() && h.scenario != s.scenario.name {
        return Err(Status::failed_precondition(format!(
            "this run trains scenario '{}', not '{}': start the worker without --scenario or with --scenario {}",
            s.scenario.name, h.scenario, s.scenario.name
        )));
    }
    let ours = s.scenario.layout();
    if let Some(l) = &h.layout {
        let theirs = layout_from_pb(l);
        if theirs != ours {
            return Err(Status::failed_precondition(format!(
                "observation layout mismatch: the run uses {ours:?}, the worker builds {theirs:?} (different simulator versions?)"
            )));
        }
    }
    if !(1..=4096).contains(&h.envs) {
        return Err(Status::invalid_argument(format!(
            "envs must be in 1..=4096, got {}",
            h.envs
        )));
    }
    let transport = hello_transport(h)?;
    if transport == Transport::Shm && !s.shm {
        return Err(Status::failed_precondition(
            "this learner does not serve shared memory: start it with --transport shm, or run the worker with --transport grpc",
        ));
    }
    Ok(transport)
}

/// The transport a hello asks for: `transport_kind`, or when that is unset the text field
/// `transport` of clients built from an older `.proto` (empty: gRPC).
fn hello_transport(h: &WorkerHello) -> Result<Transport, Status> {
    if let Some(t) = Transport::from_pb(h.transport_kind) {
        return Ok(t);
    }
    if h.transport_kind != i32::from(maca_proto::v1::Transport::Unspecified) {
        return Err(Status::invalid_argument(format!(
            "unknown transport_kind {} (TRANSPORT_GRPC or TRANSPORT_SHM)",
            h.transport_kind
        )));
    }
    match h.transport.as_str() {
        "" => Ok(Transport::Grpc),
        name => Transport::by_name(name).ok_or_else(|| {
            Status::invalid_argument(format!("unknown transport '{name}' (grpc or shm)"))
        }),
    }
}
