//! The rollout worker: register, act, stream chunks, apply weights, reconnect.
//!
//! One acting thread steps the pool ([`Acting`]) with the newest actor and cuts a chunk every
//! `chunk_steps` pool steps (the actor is swapped only between chunks, so a chunk's policy
//! version is exact). A tokio runtime holds the session with the learner: `Register`, then
//! `SubscribePolicy` (weights over gRPC; over shm only version notices, the stream being the
//! learner's sign that the worker lives) and, for gRPC, one long `PushExperience` stream. With
//! `--transport shm` a thread of its own moves chunks and weights through iceoryx2.
//!
//! When the learner goes away the session ends, the acting thread blocks on its full channel
//! (nothing is acted with nowhere to go), and the worker registers again with capped
//! exponential backoff. The pool is not restarted: episodes continue where they were. Chunks
//! produced with a policy version the new learner does not know (a learner restarted from an
//! older checkpoint) are dropped, and acting waits for the learner's weights.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use maca_policy::NetConfig;
use maca_policy::acting::ActingConfig;
use maca_proto::v1::{ExperienceChunk, PolicyRequest, PolicyUpdate, WorkerConfig, WorkerHello};
use maca_sim::Scenario;
use maca_transport::auth::{Client, ClientTls, Credentials};
use maca_transport::grpc::{Transport, layout_from_pb, layout_to_pb};
use maca_transport::shm::{ExperienceSender, PolicyReceiver, ShmNames};
use maca_transport::wire::ChunkBuilder;
use prost::Message;
use thiserror::Error;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Endpoint;

use crate::acting::{Acted, Acting, ActingSink, LatestActor, act_until_stopped};

/// Largest message the worker sends or accepts.
const MAX_MESSAGE_BYTES: usize = maca_transport::grpc::MAX_MESSAGE_BYTES;

/// Why the worker stopped.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum WorkerError {
    /// A flag is unusable.
    #[error("{0}")]
    Usage(String),
    /// The learner changed what it trains under a running worker.
    #[error("{0}")]
    Incompatible(String),
    /// A thread or the async runtime could not be started.
    #[error("starting {what}: {source}")]
    Start {
        /// What was being started.
        what: &'static str,
        /// The error.
        source: std::io::Error,
    },
    /// A thread of the worker panicked.
    #[error("{0} panicked")]
    Panicked(&'static str),
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] maca_sim::SimError),
    /// The scenario is unusable.
    #[error(transparent)]
    Scenario(#[from] maca_sim::ScenarioError),
}

/// How to run.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// Learner URL, e.g. `http://127.0.0.1:50051`.
    pub learner: String,
    /// Environments stepped together.
    pub envs: u32,
    /// What carries experience and weights.
    pub transport: Transport,
    /// Name shown in the status.
    pub host: String,
    /// Scenario the worker expects (refused by the learner if it trains another).
    pub scenario: Option<String>,
    /// Run the worker expects.
    pub run_id: Option<String>,
    /// Pool steps per chunk (default: the learner's suggestion).
    pub chunk_steps: Option<u32>,
    /// Longest wait between reconnection attempts.
    pub max_backoff: Duration,
    /// Run token and worker key.
    pub credentials: Credentials,
    /// TLS to the learner (`https://` URLs).
    pub tls: ClientTls,
}

/// What the worker did.
#[derive(Debug, Clone, Copy, Default)]
pub struct WorkerReport {
    /// Environment steps taken.
    pub env_steps: u64,
    /// Chunks handed to a transport.
    pub chunks: u64,
    /// Sessions (registrations).
    pub sessions: u64,
}

/// State shared by the acting thread and the transports.
#[derive(Debug, Default)]
struct Shared {
    /// Newest weights.
    actor: LatestActor,
    /// Environment steps of the run, as the learner last said (exploration schedule).
    run_env_steps: AtomicU64,
    /// Current worker id (0: not registered).
    worker_id: AtomicU64,
    /// Newest policy version the current learner has announced (at registration, then with
    /// every update): chunks acted with a newer one come from a learner that is gone.
    known_version: AtomicU64,
    /// Steps taken here.
    env_steps: AtomicU64,
    chunks: AtomicU64,
}

impl Shared {
    fn set_actor(&self, net: &NetConfig, u: &PolicyUpdate) {
        self.run_env_steps.store(u.env_steps, Ordering::Relaxed);
        self.known_version.fetch_max(u.version, Ordering::SeqCst);
        if u.actor_safetensors.is_empty() {
            return;
        }
        if let Err(e) = self.actor.load(net, &u.actor_safetensors, u.version) {
            tracing::error!(version = u.version, "weights refused: {e}");
        }
    }
}

fn hello(opts: &WorkerOptions, layout: Option<maca_proto::v1::ObsLayout>) -> WorkerHello {
    WorkerHello {
        run_id: opts.run_id.clone().unwrap_or_default(),
        host: opts.host.clone(),
        envs: opts.envs,
        transport: opts.transport.name().to_owned(),
        scenario: opts.scenario.clone().unwrap_or_default(),
        layout,
        protocol: maca_proto::PROTOCOL_VERSION,
    }
}

async fn connect(opts: &WorkerOptions) -> Result<Client, String> {
    // A fresh registration gets a fresh key.
    opts.credentials.set_worker_key("");
    let client = maca_transport::auth::connect(&opts.learner, &opts.tls, opts.credentials.clone())
        .await
        .map_err(|e| e.to_string())?;
    Ok(client
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES))
}

/// What a session learned at registration.
#[derive(Debug, Clone)]
struct Session {
    cfg: WorkerConfig,
    scenario: Scenario,
    train: ActingConfig,
    net: NetConfig,
}

fn parse_config(cfg: WorkerConfig) -> Result<Session, WorkerError> {
    let bad = |m: String| WorkerError::Incompatible(m);
    let scenario: Scenario = serde_json::from_str(&cfg.scenario_json)
        .map_err(|e| bad(format!("the learner's scenario is unreadable here: {e}")))?;
    scenario.validate()?;
    let train: ActingConfig = serde_json::from_str(&cfg.train_config_json).map_err(|e| {
        bad(format!(
            "the learner's training config is unreadable here: {e}"
        ))
    })?;
    let ours = scenario.layout();
    let theirs = cfg.layout.as_ref().map(layout_from_pb);
    if theirs != Some(ours) {
        return Err(bad(format!(
            "observation layout mismatch: this worker builds {ours:?} for '{}', the learner uses {theirs:?}",
            scenario.name
        )));
    }
    let net = train.net_config(&scenario);
    Ok(Session {
        cfg,
        scenario,
        train,
        net,
    })
}

async fn register(
    opts: &WorkerOptions,
    layout: Option<maca_proto::v1::ObsLayout>,
) -> Result<(Client, WorkerConfig), tonic::Status> {
    let mut client = connect(opts).await.map_err(tonic::Status::unavailable)?;
    let mut req = tonic::Request::new(hello(opts, layout));
    req.set_timeout(Duration::from_secs(5));
    let cfg = client.register(req).await?.into_inner();
    opts.credentials.set_worker_key(&cfg.worker_key);
    Ok((client, cfg))
}

/// Holds the policy stream: weights (gRPC) or version notices (shm). Returns why it ended.
async fn policy_session(
    mut client: Client,
    shared: Arc<Shared>,
    net: NetConfig,
    worker_id: u64,
    weights: bool,
) -> String {
    let req = PolicyRequest {
        worker_id,
        after_version: 0,
        weights,
    };
    let mut s = match client.subscribe_policy(req).await {
        Ok(r) => r.into_inner(),
        Err(e) => return format!("policy stream refused: {}", e.message()),
    };
    loop {
        match s.message().await {
            Ok(Some(u)) => shared.set_actor(&net, &u),
            Ok(None) => return "the learner closed the policy stream".to_owned(),
            Err(e) => return format!("policy stream: {}", e.message()),
        }
    }
}

/// Streams chunks from the acting thread until the learner ends the stream.
async fn push_session(
    mut client: Client,
    chunks: &mut mpsc::Receiver<ExperienceChunk>,
    shared: &Shared,
) -> String {
    let (tx, rx) = mpsc::channel::<ExperienceChunk>(2);
    let call = client.push_experience(ReceiverStream::new(rx));
    tokio::pin!(call);
    let id = shared.worker_id.load(Ordering::SeqCst);
    loop {
        tokio::select! {
            r = &mut call => {
                return match r {
                    Ok(_) => "the learner ended the experience stream".to_owned(),
                    Err(e) => format!("experience stream: {} ({:?})", e.message(), e.code()),
                };
            }
            c = chunks.recv() => {
                let Some(mut c) = c else { return "acting stopped".to_owned() };
                if c.policy_version > shared.known_version.load(Ordering::SeqCst) {
                    // Acted with weights of a learner that no longer exists.
                    continue;
                }
                c.worker_id = id;
                if tx.send(c).await.is_err() {
                    return "experience stream closed".to_owned();
                }
            }
        }
    }
}

/// The acting thread.
/// The worker's side of the acting loop: a wire chunk every segment, into the transport's
/// channel.
struct ChunkSink<'a> {
    builder: ChunkBuilder,
    envs: usize,
    shared: &'a Shared,
    out: &'a mpsc::Sender<ExperienceChunk>,
}

impl ActingSink for ChunkSink<'_> {
    type Error = WorkerError;

    fn run_env_steps(&self) -> u64 {
        self.shared.run_env_steps.load(Ordering::Relaxed)
    }

    fn step(&mut self, a: &Acted<'_>, _version: u64) -> Result<(), WorkerError> {
        self.builder.push(a.obs, a.actions, a.eas, &a.step);
        Ok(())
    }

    fn segment_end(
        &mut self,
        version: u64,
        _pool: &maca_sim::EnvPool,
    ) -> Result<bool, WorkerError> {
        let steps = self.builder.steps() * self.envs;
        self.shared
            .env_steps
            .fetch_add(steps as u64, Ordering::Relaxed);
        let chunk = self.builder.take(0, version);
        // Blocks while the transport is stalled (learner busy or away).
        if self.out.blocking_send(chunk).is_err() {
            return Ok(false);
        }
        self.shared.chunks.fetch_add(1, Ordering::Relaxed);
        Ok(true)
    }
}

fn acting_loop(
    mut acting: Acting,
    chunk_steps: usize,
    shared: &Shared,
    out: &mpsc::Sender<ExperienceChunk>,
    stop: &AtomicBool,
) -> Result<(), WorkerError> {
    let (envs, n, dim) = (
        acting.pool().len(),
        acting.pool().n_uavs(),
        acting.pool().dim(),
    );
    let mut sink = ChunkSink {
        builder: ChunkBuilder::new(envs, n, dim),
        envs,
        shared,
        out,
    };
    act_until_stopped(&mut acting, &shared.actor, chunk_steps, stop, &mut sink)
}

/// The shm thread: chunks out through iceoryx2, weights in.
fn shm_loop(
    names: &ShmNames,
    max_workers: usize,
    net: &NetConfig,
    shared: &Shared,
    chunks: &mut mpsc::Receiver<ExperienceChunk>,
    stop: &AtomicBool,
) -> Result<(), String> {
    maca_transport::shm::quiet_iceoryx2_logs();
    let mut tx = ExperienceSender::open(names, max_workers).map_err(|e| e.to_string())?;
    let mut policy = PolicyReceiver::open(names, max_workers).map_err(|e| e.to_string())?;
    let mut held: Option<ExperienceChunk> = None;
    // Weights are decoded where they lie in shared memory.
    let apply = |u: Result<PolicyUpdate, prost::DecodeError>| match u {
        Ok(u) => shared.set_actor(net, &u),
        Err(e) => tracing::warn!("weights over shared memory unreadable: {e}"),
    };
    while !stop.load(Ordering::Relaxed) {
        if let Some(u) = policy
            .latest_with(|b| PolicyUpdate::decode(b))
            .map_err(|e| e.to_string())?
        {
            apply(u);
        }
        if held.is_none() {
            held = match chunks.try_recv() {
                Ok(c) => Some(c),
                Err(mpsc::error::TryRecvError::Empty) => {
                    // Nothing to send: wait a moment for weights instead.
                    if let Some(u) = policy
                        .wait_with(Duration::from_millis(2), |b| PolicyUpdate::decode(b))
                        .map_err(|e| e.to_string())?
                    {
                        apply(u);
                    }
                    None
                }
                Err(mpsc::error::TryRecvError::Disconnected) => break,
            };
        }
        let id = shared.worker_id.load(Ordering::SeqCst);
        let Some(mut c) = held.take() else { continue };
        if id == 0 {
            // Not registered (learner away): keep the chunk and wait.
            held = Some(c);
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        if c.policy_version > shared.known_version.load(Ordering::SeqCst) {
            continue;
        }
        c.worker_id = id;
        let bytes = c.encode_to_vec();
        match tx.send(&bytes, Duration::from_millis(200)) {
            Ok(true) => {}
            Ok(false) => {
                held = Some(c);
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::debug!("shared memory: {e}; retrying");
                held = Some(c);
            }
        }
    }
    Ok(())
}

fn spawn_acting(
    session: &Session,
    opts: &WorkerOptions,
    shared: &Arc<Shared>,
    out: mpsc::Sender<ExperienceChunk>,
    stop: &Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<Result<(), WorkerError>>, WorkerError> {
    let acting = Acting::new(
        session.scenario.clone(),
        session.train,
        opts.envs as usize,
        session.cfg.first_env_seed,
    )?;
    let chunk_steps = opts
        .chunk_steps
        .unwrap_or(session.cfg.chunk_steps)
        .clamp(1, 4096) as usize;
    let (shared, stop) = (Arc::clone(shared), Arc::clone(stop));
    std::thread::Builder::new()
        .name("acting".into())
        .spawn(move || acting_loop(acting, chunk_steps, &shared, &out, &stop))
        .map_err(|source| WorkerError::Start {
            what: "the acting thread",
            source,
        })
}

/// Runs the worker until `stop`.
pub fn run(opts: &WorkerOptions, stop: &Arc<AtomicBool>) -> Result<WorkerReport, WorkerError> {
    if !(1..=4096).contains(&opts.envs) {
        return Err(WorkerError::Usage(format!(
            "--envs must be in 1..=4096, got {}",
            opts.envs
        )));
    }
    if let Err(e) = Endpoint::from_shared(opts.learner.clone()) {
        return Err(WorkerError::Usage(format!(
            "--learner '{}' is not a URL ({e}): give it as http://HOST:PORT",
            opts.learner
        )));
    }
    let expected_layout = match &opts.scenario {
        Some(s) => Some(layout_to_pb(&Scenario::resolve(s)?.layout())),
        None => None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|source| WorkerError::Start {
            what: "the async runtime",
            source,
        })?;
    let shared = Arc::new(Shared::default());
    let (chunk_tx, chunk_rx) = mpsc::channel::<ExperienceChunk>(4);
    let mut chunk_tx = Some(chunk_tx);
    let mut chunk_rx = Some(chunk_rx);
    let mut acting_thread = None;
    let mut shm_thread: Option<std::thread::JoinHandle<Result<(), String>>> = None;
    let mut first: Option<Session> = None;
    let mut report = WorkerReport::default();
    let mut backoff = Duration::from_millis(100);
    let mut last_log = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let attempt = rt.block_on(register(opts, expected_layout));
        let (client, cfg) = match attempt {
            Ok(x) => x,
            Err(e) => {
                // A refusal (wrong scenario or layout, wrong run, wrong token) will not get
                // better.
                if matches!(
                    e.code(),
                    tonic::Code::FailedPrecondition
                        | tonic::Code::InvalidArgument
                        | tonic::Code::Unauthenticated
                ) {
                    return Err(WorkerError::Incompatible(format!(
                        "the learner refused this worker: {}",
                        e.message()
                    )));
                }
                if last_log.elapsed() > Duration::from_secs(5) || report.sessions == 0 {
                    tracing::warn!(
                        "learner {} not reachable ({}); retrying in {:?}",
                        opts.learner,
                        e.message(),
                        backoff
                    );
                    last_log = Instant::now();
                }
                sleep_unless_stopped(backoff, stop);
                backoff = (backoff * 2).min(opts.max_backoff);
                continue;
            }
        };
        backoff = Duration::from_millis(100);
        let session = parse_config(cfg)?;
        if let Some(f) = &first
            && (f.cfg.scenario_json != session.cfg.scenario_json
                || f.cfg.train_config_json != session.cfg.train_config_json)
        {
            return Err(WorkerError::Incompatible(
                "the learner now trains another scenario or configuration: restart the worker"
                    .to_owned(),
            ));
        }
        if first.is_none() {
            first = Some(session.clone());
        }
        report.sessions += 1;
        let id = session.cfg.worker_id;
        tracing::info!(
            worker = id,
            scenario = %session.scenario.name,
            version = session.cfg.policy_version,
            "registered with {}",
            opts.learner
        );
        // Weights newer than the learner's are from a learner that is gone.
        shared.actor.forget_newer_than(session.cfg.policy_version);
        shared
            .known_version
            .store(session.cfg.policy_version, Ordering::SeqCst);
        shared
            .run_env_steps
            .store(session.cfg.env_steps, Ordering::Relaxed);
        shared.worker_id.store(id, Ordering::SeqCst);
        if acting_thread.is_none()
            && let Some(tx) = chunk_tx.take()
        {
            acting_thread = Some(spawn_acting(&session, opts, &shared, tx, stop)?);
        }
        let grpc = opts.transport == Transport::Grpc;
        if !grpc && shm_thread.is_none() {
            let names = ShmNames {
                experience: session.cfg.shm_experience_service.clone(),
                policy: session.cfg.shm_policy_service.clone(),
            };
            if let Some(mut rx) = chunk_rx.take() {
                let (shared, stop, net) = (Arc::clone(&shared), Arc::clone(stop), session.net);
                let max = session.cfg.shm_max_workers.max(1) as usize;
                shm_thread = Some(
                    std::thread::Builder::new()
                        .name("shm".into())
                        .spawn(move || shm_loop(&names, max, &net, &shared, &mut rx, &stop))
                        .map_err(|source| WorkerError::Start {
                            what: "the shm thread",
                            source,
                        })?,
                );
            }
        }
        let why = rt.block_on(async {
            let policy = policy_session(client.clone(), Arc::clone(&shared), session.net, id, grpc);
            let stopped = async {
                while !stop.load(Ordering::Relaxed) {
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                "stopping".to_owned()
            };
            match chunk_rx.as_mut().filter(|_| grpc) {
                Some(rx) => tokio::select! {
                    w = policy => w,
                    w = push_session(client.clone(), rx, &shared) => w,
                    w = stopped => w,
                },
                None => tokio::select! {
                    w = policy => w,
                    w = stopped => w,
                },
            }
        });
        shared.worker_id.store(0, Ordering::SeqCst);
        if stop.load(Ordering::Relaxed) {
            break;
        }
        tracing::warn!(worker = id, "lost the learner: {why}; reconnecting");
        if let Some(t) = &acting_thread
            && t.is_finished()
        {
            break;
        }
    }
    stop.store(true, Ordering::SeqCst);
    drop(chunk_rx);
    if let Some(t) = acting_thread {
        match t.join() {
            Ok(r) => r?,
            Err(_) => return Err(WorkerError::Panicked("the acting thread")),
        }
    }
    if let Some(t) = shm_thread {
        match t.join() {
            Ok(Err(e)) => tracing::error!("shared memory: {e}"),
            Ok(Ok(())) => {}
            Err(_) => tracing::error!("the shm thread panicked"),
        }
    }
    report.env_steps = shared.env_steps.load(Ordering::Relaxed);
    report.chunks = shared.chunks.load(Ordering::Relaxed);
    Ok(report)
}

fn sleep_unless_stopped(d: Duration, stop: &AtomicBool) {
    let end = Instant::now() + d;
    while Instant::now() < end && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20).min(d));
    }
}
