//! The learner as a service: `maca.v1.Learner` over gRPC (tonic), optionally the iceoryx2
//! endpoints, both driving one [`Driver`] through a bounded channel.
//!
//! Threads: the caller's thread runs the driver (candle, one core); a tokio runtime serves gRPC
//! (Register, PushExperience, SubscribePolicy, GetStatus, WatchStatus, health, reflection);
//! with shm on, one thread reads experience from iceoryx2 and one publishes weights to it
//! (iceoryx2 has no async API). Every chunk, from either transport, passes the same checks
//! ([`State::accept`]): a known worker, a sane policy version, and [`decode_chunk`]'s sizes,
//! finiteness and action range. A refused chunk is counted (in total and per worker), logged
//! with the worker id, and none of it reaches replay.
//!
//! A worker is connected while it holds its SubscribePolicy stream; when the stream goes (the
//! process died, the network dropped and HTTP/2 keepalive noticed) the worker is dropped from
//! the status at once.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use maca_proto::v1::learner_server::{Learner, LearnerServer};
use maca_proto::v1::{
    self as pb, ExperienceChunk, PolicyRequest, PolicyUpdate, PushSummary, StatusRequest,
    TrainingStatus, WatchStatusRequest, WorkerConfig, WorkerHello,
};
use maca_sim::Scenario;
use prost::Message;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::driver::{Driver, DriverStatus, EpisodeSummary, Experience, FinalReport, Summary};
use crate::error::LearnerError;
use crate::run::Prepared;
use crate::shm::{ExperienceReceiver, PolicyPublisher, ShmNames};
use crate::wire::decode_chunk;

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
    pub limits: crate::guard::ConnectionLimits,
    /// Run token every `maca.v1.Learner` call must carry (`None`: no token).
    pub token: Option<String>,
    /// TLS certificate, key and client CA.
    pub tls: crate::auth::ServerTls,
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
            run_id: crate::run::default_run_id(out),
            shm,
            addr_file: Some(out.join("learner.addr")),
            max_workers: 64,
            limits: crate::guard::ConnectionLimits::default(),
            token: None,
            tls: crate::auth::ServerTls::default(),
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

#[derive(Debug, Clone)]
struct WorkerEntry {
    key: String,
    host: String,
    envs: u32,
    transport: &'static str,
    registered: Instant,
    last_seen: Instant,
    policy_version: u64,
    transitions: u64,
    chunks_refused: u64,
    subscribed: bool,
}

/// Why a chunk was refused (the `reason` label of `maca_chunks_refused_total`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Not tagged with a registered worker id.
    UnknownWorker,
    /// Tagged with a policy version the learner never published.
    PolicyVersion,
    /// Sizes, flags, finiteness or action range wrong.
    Malformed,
    /// A reward or observation outside what the scenario can produce.
    OutOfBounds,
    /// An episode summary that cannot be.
    Summary,
    /// Tagged with another worker's id than the stream's key.
    WrongWorker,
    /// Bytes that are not an ExperienceChunk.
    NotAChunk,
}

impl Refusal {
    /// Every reason, in label order.
    pub const ALL: [Refusal; 7] = [
        Refusal::UnknownWorker,
        Refusal::PolicyVersion,
        Refusal::Malformed,
        Refusal::OutOfBounds,
        Refusal::Summary,
        Refusal::WrongWorker,
        Refusal::NotAChunk,
    ];

    /// The label.
    pub fn label(self) -> &'static str {
        match self {
            Refusal::UnknownWorker => "unknown_worker",
            Refusal::PolicyVersion => "policy_version",
            Refusal::Malformed => "malformed",
            Refusal::OutOfBounds => "out_of_bounds",
            Refusal::Summary => "episode_summary",
            Refusal::WrongWorker => "wrong_worker",
            Refusal::NotAChunk => "not_a_chunk",
        }
    }
}

/// Refusal counts by reason (every refusal of the service is counted here, once), and their
/// log lines: at most one per reason per second, with the
/// number suppressed since, so a client that sends garbage in a loop cannot flood the log.
#[derive(Debug, Default)]
pub struct Refusals {
    counts: [AtomicU64; 7],
    logged: Mutex<[Option<(Instant, u64)>; 7]>,
}

impl Refusals {
    fn note(&self, reason: Refusal, worker: u64, msg: &str) {
        let k = reason as usize;
        let total = self.counts[k].fetch_add(1, Ordering::Relaxed) + 1;
        let Ok(mut logged) = self.logged.lock() else {
            return;
        };
        let due = logged[k].is_none_or(|(t, _)| t.elapsed() >= Duration::from_secs(1));
        if due {
            let suppressed = logged[k].map_or(0, |(_, at)| total - at - 1);
            logged[k] = Some((Instant::now(), total));
            tracing::warn!(
                worker,
                reason = reason.label(),
                suppressed,
                "refused a chunk: {msg}"
            );
        }
    }

    /// Refusals so far, all reasons together.
    pub fn total(&self) -> u64 {
        self.counts.iter().map(|c| c.load(Ordering::Relaxed)).sum()
    }

    /// Refusals so far, by reason.
    pub fn counts(&self) -> [(Refusal, u64); 7] {
        Refusal::ALL.map(|r| (r, self.counts[r as usize].load(Ordering::Relaxed)))
    }
}

/// State shared by the RPC handlers and the shm threads.
#[derive(Debug)]
pub struct State {
    run_id: String,
    scenario: Scenario,
    bounds: maca_sim::ValueBounds,
    scenario_json: String,
    train_json: String,
    algo: String,
    n: usize,
    dim: usize,
    shm: bool,
    max_workers: usize,
    local_transport: &'static str,
    started: Instant,
    driver: Arc<Mutex<DriverStatus>>,
    workers: Mutex<BTreeMap<u64, WorkerEntry>>,
    next_worker: AtomicU64,
    next_env_seed: Arc<AtomicU64>,
    chunks_accepted: AtomicU64,
    workers_lost: AtomicU64,
    refusals: Refusals,
    observers: Arc<std::sync::atomic::AtomicUsize>,
    policy: watch::Receiver<Arc<PolicyUpdate>>,
    shutdown: watch::Receiver<bool>,
    tx: SyncSender<Experience>,
}

impl State {
    /// The worker whose key the request carries (compared in constant time).
    fn worker_of(&self, md: &tonic::metadata::MetadataMap) -> Result<u64, Status> {
        let Some(key) = md.get(crate::auth::WORKER_KEY_HEADER) else {
            return Err(Status::permission_denied(format!(
                "call Register first and send the worker_key it returns as {} metadata",
                crate::auth::WORKER_KEY_HEADER
            )));
        };
        let workers = self
            .workers
            .lock()
            .map_err(|_| Status::internal("worker table poisoned"))?;
        let mut found = None;
        for (id, e) in workers.iter() {
            if crate::auth::ct_eq(e.key.as_bytes(), key.as_bytes()) {
                found = Some(*id);
            }
        }
        found.ok_or_else(|| {
            Status::permission_denied(
                "unknown worker key: the worker was dropped or never registered; register again",
            )
        })
    }

    fn current_version(&self) -> u64 {
        self.policy.borrow().version
    }

    /// Checks a chunk from `transport` and turns it into experience for the driver. A refusal
    /// is counted and logged, and nothing of the chunk is kept.
    pub fn accept(&self, c: &ExperienceChunk) -> Result<Experience, Status> {
        let refuse_for = |reason: Refusal, msg: String| {
            if let Ok(mut w) = self.workers.lock()
                && let Some(e) = w.get_mut(&c.worker_id)
            {
                e.chunks_refused += 1;
            }
            self.refusals.note(reason, c.worker_id, &msg);
            Status::invalid_argument(msg)
        };
        let refuse_summary = |msg: String| refuse_for(Refusal::Summary, msg);
        let known = self
            .workers
            .lock()
            .map(|w| w.contains_key(&c.worker_id))
            .unwrap_or(false);
        if !known {
            return Err(refuse_for(
                Refusal::UnknownWorker,
                format!(
                    "unknown worker {}: call Register first and tag chunks with the worker_id it returns",
                    c.worker_id
                ),
            ));
        }
        let current = self.current_version();
        if c.policy_version > current {
            return Err(refuse_for(
                Refusal::PolicyVersion,
                format!(
                    "policy version {} is newer than the learner's {current}",
                    c.policy_version
                ),
            ));
        }
        let chunk = decode_chunk(c, self.n, self.dim)
            .map_err(|e| refuse_for(Refusal::Malformed, e.to_string()))?;
        chunk
            .check_values(&self.bounds)
            .map_err(|e| refuse_for(Refusal::OutOfBounds, e.to_string()))?;
        let ends = chunk
            .terminated
            .iter()
            .zip(&chunk.truncated)
            .filter(|(t, u)| **t || **u)
            .count();
        if c.episodes.len() > ends {
            return Err(refuse_summary(format!(
                "{} episode summaries for {ends} episode ends",
                c.episodes.len()
            )));
        }
        for (k, e) in c.episodes.iter().enumerate() {
            if let Err(m) = self
                .bounds
                .check_episode(f64::from(e.episode_return), e.steps)
            {
                return Err(refuse_summary(format!("episodes[{k}]: {m}")));
            }
        }
        if let Ok(mut w) = self.workers.lock()
            && let Some(e) = w.get_mut(&c.worker_id)
        {
            e.last_seen = Instant::now();
            e.policy_version = c.policy_version;
            e.transitions += chunk.len() as u64;
        }
        self.chunks_accepted.fetch_add(1, Ordering::Relaxed);
        Ok(Experience {
            chunk,
            episodes: c
                .episodes
                .iter()
                .map(|e| EpisodeSummary {
                    episode_return: f64::from(e.episode_return),
                    failed: e.failed,
                    steps: e.steps,
                })
                .collect(),
        })
    }

    /// Hands accepted experience to the driver, waiting while its channel is full (the rate
    /// limiter's backpressure reaches the workers this way). `false` when the driver is gone.
    fn forward_blocking(&self, e: Experience) -> bool {
        self.tx.send(e).is_ok()
    }

    fn drop_worker(&self, id: u64, why: &str) {
        let removed = self.workers.lock().ok().and_then(|mut w| w.remove(&id));
        if let Some(w) = removed {
            self.workers_lost.fetch_add(1, Ordering::Relaxed);
            tracing::info!(worker = id, host = %w.host, "worker left: {why}");
        }
    }

    /// The status message.
    pub fn status(&self) -> TrainingStatus {
        let d = self.driver.lock().map(|d| d.clone()).unwrap_or_default();
        let version = self.current_version();
        let now = Instant::now();
        let workers = self
            .workers
            .lock()
            .map(|w| {
                w.iter()
                    .map(|(id, e)| pb::WorkerStatus {
                        worker_id: *id,
                        host: e.host.clone(),
                        envs: e.envs,
                        transport: e.transport.to_owned(),
                        connected_s: now.duration_since(e.registered).as_secs_f64(),
                        last_seen_ms: now.duration_since(e.last_seen).as_secs_f64() * 1e3,
                        policy_version: e.policy_version,
                        lag: version.saturating_sub(e.policy_version),
                        transitions: e.transitions,
                        chunks_refused: e.chunks_refused,
                    })
                    .collect()
            })
            .unwrap_or_default();
        let c = d.counters;
        TrainingStatus {
            run_id: self.run_id.clone(),
            scenario: self.scenario.name.clone(),
            algo: self.algo.clone(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            env_steps: d.env_steps,
            episodes: d.episodes,
            transitions_ingested: c.transitions,
            chunks_refused: self.refusals.total() + c.chunks_refused,
            replay_size: d.replay_len,
            updates: c.updates,
            updates_per_s: d.updates_per_s,
            transitions_per_s: d.transitions_per_s,
            policy_version: version,
            workers,
            recent_return: d.recent_return,
            recent_failure_rate: d.recent_failure_rate,
            recent_episodes: d.recent_episodes,
            latest_eval: d.latest_eval.map(|e| pb::EvalSummary {
                wall_s: e.wall_s,
                updates: e.updates,
                failure_rate: e.failure_rate,
                mean_return: e.mean_return,
                episodes: e.episodes,
                q_s0: e.q_s0,
                mc_return: e.mc_return,
                final_lateral_m: e.final_lateral_m,
            }),
            losses: Some(pb::Losses {
                critic: f64::from(d.losses.critic),
                actor: f64::from(d.losses.actor),
                q_mean: f64::from(d.losses.q_mean),
                td_abs: f64::from(d.losses.td_abs),
                critic_grad_norm: f64::from(d.losses.critic_grad_norm),
                actor_grad_norm: f64::from(d.losses.actor_grad_norm),
                saturated: f64::from(d.losses.saturated),
            }),
            limiter: Some(pb::LimiterStatus {
                inserts: c.limiter.inserts,
                samples: c.limiter.samples,
                inserts_blocked: c.limiter.inserts_blocked,
                samples_blocked: c.limiter.samples_blocked,
                insert_wait_s: c.limiter.insert_wait_s,
                sample_wait_s: c.limiter.sample_wait_s,
            }),
            transport: self.local_transport.to_owned(),
            state: d.state.as_str().to_owned(),
            workers_lost: self.workers_lost.load(Ordering::Relaxed),
            chunks_accepted: self.chunks_accepted.load(Ordering::Relaxed),
            warning: d.warning.clone(),
            updates_skipped: c.updates_skipped,
        }
    }
}

/// The `maca.v1.Learner` implementation.
#[derive(Debug, Clone)]
pub struct LearnerService {
    state: Arc<State>,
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
struct ObserverSlot(Arc<std::sync::atomic::AtomicUsize>);

impl ObserverSlot {
    fn take(count: &Arc<std::sync::atomic::AtomicUsize>) -> Result<Self, Status> {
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
        let transport = match h.transport.as_str() {
            "" | "grpc" => "grpc",
            "shm" if s.shm => "shm",
            "shm" => {
                return Err(Status::failed_precondition(
                    "this learner does not serve shared memory: start it with --transport shm, or run the worker with --transport grpc",
                ));
            }
            other => {
                return Err(Status::invalid_argument(format!(
                    "unknown transport '{other}' (grpc or shm)"
                )));
            }
        };
        let registered = s.workers.lock().map(|w| w.len()).unwrap_or(usize::MAX);
        if registered >= s.max_workers {
            return Err(Status::resource_exhausted(format!(
                "this learner already serves {registered} workers, its limit (learner \
                 --max-workers): stop one or restart the learner with a higher limit"
            )));
        }
        let key = crate::auth::random_hex(16).map_err(|e| Status::internal(e.to_string()))?;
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
        tracing::info!(worker = id, host = %h.host, envs = h.envs, transport, "worker registered");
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
            shm_experience_service: if transport == "shm" {
                names.experience
            } else {
                String::new()
            },
            shm_policy_service: if transport == "shm" {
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
        let mut shutdown = self.state.shutdown.clone();
        let mut summary = PushSummary::default();
        loop {
            let next = tokio::select! {
                m = stream.message() => m,
                _ = shutdown.changed() => break,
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
        let keyed = if req.metadata().contains_key(crate::auth::WORKER_KEY_HEADER) {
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
                crate::auth::WORKER_KEY_HEADER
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
        let mut shutdown = state.shutdown.clone();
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
                    _ = shutdown.changed() => break,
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
            let mut shutdown = state.shutdown.clone();
            loop {
                tokio::select! {
                    _ = tick.tick() => {
                        if tx.send(Ok(state.status())).await.is_err() { break; }
                    }
                    () = tx.closed() => break,
                    _ = shutdown.changed() => break,
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}

/// The shm reader: experience from iceoryx2 into the driver's channel.
fn shm_experience_loop(state: &State, names: &ShmNames, max_workers: usize, stop: &AtomicBool) {
    let mut rx = match ExperienceReceiver::open(names, max_workers) {
        Ok(r) => r,
        Err(e) => {
            tracing::error!("shared-memory experience service: {e}");
            return;
        }
    };
    let mut batch = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let got = rx.receive(
            Duration::from_millis(50),
            |bytes| match ExperienceChunk::decode(bytes) {
                Ok(c) => {
                    if let Ok(e) = state.accept(&c) {
                        batch.push(e);
                    }
                }
                Err(e) => {
                    state.refusals.note(
                        Refusal::NotAChunk,
                        0,
                        &format!("a shared-memory sample: {e}"),
                    );
                }
            },
        );
        if let Err(e) = got {
            tracing::error!("shared-memory experience service: {e}");
            std::thread::sleep(Duration::from_millis(200));
        }
        for e in batch.drain(..) {
            if !state.forward_blocking(e) {
                return;
            }
        }
    }
}

/// The shm weight publisher: each new policy version into iceoryx2 (history 1).
fn shm_policy_loop(
    state: &State,
    names: &ShmNames,
    max_workers: usize,
    stop: &AtomicBool,
    rt: &tokio::runtime::Handle,
) {
    let mut publisher = match PolicyPublisher::open(names, max_workers) {
        Ok(p) => p,
        Err(e) => {
            tracing::error!("shared-memory policy service: {e}");
            return;
        }
    };
    let mut policy = state.policy.clone();
    let mut last = u64::MAX;
    while !stop.load(Ordering::Relaxed) {
        let u = policy.borrow_and_update().clone();
        if u.version != last {
            last = u.version;
            let fresh = PolicyUpdate {
                published_unix_ns: now_unix_ns(),
                ..(*u).clone()
            };
            // Encoded straight into the shared-memory sample.
            let written = publisher.publish_with(fresh.encoded_len(), |mut buf| {
                let _ = fresh.encode(&mut buf);
            });
            if let Err(e) = written {
                tracing::error!("publishing weights over shared memory: {e}");
            }
        }
        // A late subscriber gets the newest weights (history 1) when the publisher updates
        // its connections.
        if let Err(e) = publisher.update_connections() {
            tracing::warn!("shared-memory policy service: {e}");
        }
        let _ = rt.block_on(async {
            tokio::time::timeout(Duration::from_millis(20), policy.changed()).await
        });
    }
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

/// Serves `prepared` until the driver stops (a limit, `stop`, Ctrl-C/SIGTERM in the caller),
/// then writes the final checkpoint and evaluation and shuts the server down. `on_listening`
/// gets the bound address once the server accepts connections (and [`LocalPorts`] for acting in
/// this process); `on_trained` runs when the
/// training loop has ended, before the final test (`maca train --workers` stops its workers).
pub fn serve(
    prepared: Prepared,
    opts: &ServiceOptions,
    stop: &Arc<AtomicBool>,
    on_listening: impl FnOnce(SocketAddr, LocalPorts) -> Result<(), LearnerError>,
    on_trained: impl FnOnce(),
) -> Result<(Driver, Summary, FinalReport), LearnerError> {
    let Prepared {
        core,
        scenario,
        cfg,
        opts: dopts,
        resume,
        first_seed,
        progress,
        ..
    } = prepared;
    // Claim the run's shared-memory services before anything else, so a learner whose run id
    // collides with a live one stops here instead of mixing the two runs' data.
    let _run_lock = if opts.shm {
        Some(
            crate::shm::RunLock::acquire(&opts.run_id)
                .map_err(|e| LearnerError::Usage(e.to_string()))?,
        )
    } else {
        None
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("grpc")
        .enable_all()
        .build()
        .map_err(|e| LearnerError::Usage(format!("starting the async runtime: {e}")))?;
    let snap = core.snapshot()?;
    let (policy_tx, policy_rx) = watch::channel(Arc::new(PolicyUpdate {
        version: snap.version,
        actor_safetensors: snap.actor,
        env_steps: resume.env_steps,
        published_unix_ns: now_unix_ns(),
    }));
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let next_env_seed = Arc::new(AtomicU64::new(first_seed));
    let publish = Box::new(move |s: &crate::core::PolicySnapshot, env_steps: u64| {
        policy_tx.send_replace(Arc::new(PolicyUpdate {
            version: s.version,
            actor_safetensors: s.actor.clone(),
            env_steps,
            published_unix_ns: now_unix_ns(),
        }));
    });
    let mut driver = Driver::new(
        core,
        scenario.clone(),
        dopts,
        resume,
        Arc::clone(&next_env_seed),
        publish,
    )
    .with_progress(progress);
    // Small: experience waits in the workers (and their sockets), not here.
    let (tx, rx) = sync_channel::<Experience>(4);
    let state = Arc::new(State {
        run_id: opts.run_id.clone(),
        scenario_json: serde_json::to_string(&scenario)
            .map_err(|e| LearnerError::Usage(format!("scenario: {e}")))?,
        train_json: serde_json::to_string(&cfg)
            .map_err(|e| LearnerError::Usage(format!("config: {e}")))?,
        algo: cfg.credit.name().to_owned(),
        n: scenario.n_uavs,
        dim: scenario.layout().dim,
        bounds: scenario.value_bounds(),
        scenario,
        shm: opts.shm,
        max_workers: opts.max_workers,
        local_transport: if opts.shm { "shm" } else { "grpc" },
        started: Instant::now(),
        driver: driver.status(),
        workers: Mutex::new(BTreeMap::new()),
        next_worker: AtomicU64::new(1),
        next_env_seed,
        chunks_accepted: AtomicU64::new(0),
        workers_lost: AtomicU64::new(0),
        refusals: Refusals::default(),
        observers: Arc::new(std::sync::atomic::AtomicUsize::new(0)),
        policy: policy_rx,
        shutdown: shutdown_rx,
        tx,
    });

    let listener = rt
        .block_on(tokio::net::TcpListener::bind(opts.listen))
        .map_err(|e| {
            LearnerError::Usage(format!(
                "cannot listen on {}: {e} (is another learner running? pick another --listen port)",
                opts.listen
            ))
        })?;
    let addr = listener
        .local_addr()
        .map_err(|e| LearnerError::Usage(format!("listening socket: {e}")))?;
    let tls = opts.tls.config()?;
    let check = crate::auth::TokenCheck::new(opts.token.as_deref());
    let (incoming, conn_stats) = {
        let _rt = rt.enter();
        crate::guard::guarded_incoming(listener, opts.limits)
    };
    let server = {
        let svc = tonic::service::interceptor::InterceptedService::new(
            LearnerServer::new(LearnerService {
                state: Arc::clone(&state),
            })
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        );
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(maca_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()
            .map_err(|e| LearnerError::Usage(format!("reflection service: {e}")))?;
        let reflection = tonic::service::interceptor::InterceptedService::new(reflection, check);
        let mut builder = server_builder();
        if let Some(tls) = tls {
            builder = builder
                .tls_config(tls)
                .map_err(|e| LearnerError::Usage(format!("TLS: {e}")))?;
        }
        let (health_reporter, health) = tonic_health::server::health_reporter();
        let mut shutdown = state.shutdown.clone();
        rt.spawn(async move {
            health_reporter
                .set_serving::<LearnerServer<LearnerService>>()
                .await;
            let r = builder
                .add_service(health)
                .add_service(reflection)
                .add_service(svc)
                .serve_with_incoming_shutdown(incoming, async move {
                    let _ = shutdown.changed().await;
                })
                .await;
            if let Err(e) = r {
                tracing::error!("gRPC server: {e}");
            }
        })
    };
    if let Some(path) = &opts.addr_file {
        std::fs::write(path, format!("{addr}\n")).map_err(|e| LearnerError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
    }
    tracing::info!(%addr, run = %opts.run_id, shm = opts.shm, "learner listening");
    if let Some(maddr) = opts.metrics_listen {
        let l = rt
            .block_on(tokio::net::TcpListener::bind(maddr))
            .map_err(|e| {
                LearnerError::Usage(format!("cannot listen on --metrics-listen {maddr}: {e}"))
            })?;
        let bound = l
            .local_addr()
            .map_err(|e| LearnerError::Usage(format!("metrics socket: {e}")))?;
        if let Some(path) = &opts.metrics_addr_file {
            std::fs::write(path, format!("{bound}\n")).map_err(|e| LearnerError::Io {
                path: path.display().to_string(),
                source: e,
            })?;
        }
        let exporter = Arc::new(crate::prom::Exporter::new());
        rt.spawn(crate::prom::serve(l, Arc::clone(&exporter)));
        let state = Arc::clone(&state);
        let conn_stats = Arc::clone(&conn_stats);
        rt.spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            loop {
                tick.tick().await;
                exporter.update(&state.status(), &state.refusals.counts(), Some(&conn_stats));
            }
        });
        tracing::info!(addr = %bound, "Prometheus metrics at http://{bound}/metrics");
    }

    // Workers that registered but never opened their policy stream are dropped after 10 s.
    {
        let state = Arc::clone(&state);
        rt.spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            loop {
                tick.tick().await;
                let stale: Vec<u64> = state
                    .workers
                    .lock()
                    .map(|w| {
                        w.iter()
                            .filter(|(_, e)| {
                                !e.subscribed && e.registered.elapsed() > Duration::from_secs(10)
                            })
                            .map(|(id, _)| *id)
                            .collect()
                    })
                    .unwrap_or_default();
                for id in stale {
                    state.drop_worker(id, "it never opened its policy stream");
                }
            }
        });
    }
    let shm_stop = Arc::new(AtomicBool::new(false));
    let mut shm_threads = Vec::new();
    if opts.shm {
        let names = ShmNames::for_run(&opts.run_id);
        crate::shm::quiet_iceoryx2_logs();
        match crate::shm::cleanup_dead_nodes() {
            Ok(0) => {}
            Ok(k) => tracing::warn!("removed the shared-memory resources of {k} dead processes"),
            Err(e) => tracing::warn!("could not clean up dead shared-memory nodes: {e}"),
        }
        let stale = crate::shm::remove_stale_run_locks();
        if stale > 0 {
            tracing::info!("removed {stale} run-lock files of stopped learners");
        }
        for which in ["experience", "policy"] {
            let (state, names, stop, max, handle) = (
                Arc::clone(&state),
                names.clone(),
                Arc::clone(&shm_stop),
                opts.max_workers,
                rt.handle().clone(),
            );
            let t = std::thread::Builder::new()
                .name(format!("shm-{which}"))
                .spawn(move || {
                    if which == "experience" {
                        shm_experience_loop(&state, &names, max, &stop);
                    } else {
                        shm_policy_loop(&state, &names, max, &stop, &handle);
                    }
                })
                .map_err(|e| LearnerError::Usage(format!("starting the shm thread: {e}")))?;
            shm_threads.push(t);
        }
    }
    // The driver's channel closes only when every sender is gone; the state holds one.
    let ports = LocalPorts {
        experience: state.tx.clone(),
        policy: state.policy.clone(),
        seeds: Arc::clone(&state.next_env_seed),
    };
    let finished = on_listening(addr, ports)
        .and_then(|()| {
            let trained = driver.run(&rx, stop);
            // Before the final test and the shutdown: local workers stop now, quietly,
            // instead of finding their learner gone.
            on_trained();
            trained
        })
        .and_then(|summary| {
            let report = driver.finish(&summary)?;
            Ok((summary, report))
        });
    shm_stop.store(true, Ordering::SeqCst);
    let _ = shutdown_tx.send(true);
    drop(rx);
    for t in shm_threads {
        let _ = t.join();
    }
    let _ = rt.block_on(async { tokio::time::timeout(Duration::from_secs(3), server).await });
    rt.shutdown_timeout(Duration::from_secs(1));
    let (summary, report) = finished?;
    Ok((driver, summary, report))
}
