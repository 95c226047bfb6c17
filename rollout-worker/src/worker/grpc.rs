//! The worker's side of the gRPC session: registration with backoff, the policy stream and
//! the experience stream.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use maca_policy::NetConfig;
use maca_proto::v1::{ExperienceChunk, PolicyRequest, WorkerConfig, WorkerHello};
use maca_transport::auth::Client;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use super::{MAX_MESSAGE_BYTES, Session, Shared, WorkerError, WorkerOptions, sleep_unless_stopped};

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

/// The reconnection schedule: capped exponential backoff, a warning every 5 s at most.
pub(super) struct Retry {
    backoff: Duration,
    last_log: Instant,
    pub(super) sessions: u64,
}

impl Retry {
    pub(super) fn new() -> Self {
        Self {
            backoff: Duration::from_millis(100),
            last_log: Instant::now(),
            sessions: 0,
        }
    }
}

/// One registration attempt: the client and its configuration, or `None` after waiting out
/// the backoff (the learner is not reachable yet). A refusal (wrong scenario or layout, wrong
/// run, wrong token) will not get better and is an error.
/// The attempt runs on `rt`; the backoff is slept outside it, on the calling thread.
pub(super) fn register_or_wait(
    rt: &tokio::runtime::Runtime,
    opts: &WorkerOptions,
    expected_layout: Option<maca_proto::v1::ObsLayout>,
    retry: &mut Retry,
    stop: &AtomicBool,
) -> Result<Option<(Client, WorkerConfig)>, WorkerError> {
    match rt.block_on(register(opts, expected_layout)) {
        Ok(x) => {
            retry.backoff = Duration::from_millis(100);
            Ok(Some(x))
        }
        Err(e) => {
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
            if retry.last_log.elapsed() > Duration::from_secs(5) || retry.sessions == 0 {
                tracing::warn!(
                    "learner {} not reachable ({}); retrying in {:?}",
                    opts.learner,
                    e.message(),
                    retry.backoff
                );
                retry.last_log = Instant::now();
            }
            sleep_unless_stopped(retry.backoff, stop);
            retry.backoff = (retry.backoff * 2).min(opts.max_backoff);
            Ok(None)
        }
    }
}

/// The session with the learner: weights in (and, given `chunks`, experience out over gRPC)
/// until the learner is lost or `stop`; says why it ended.
pub(super) async fn session_until_lost(
    client: &Client,
    shared: &Arc<Shared>,
    session: &Session,
    chunks: Option<&mut mpsc::Receiver<ExperienceChunk>>,
    stop: &AtomicBool,
) -> String {
    let id = session.cfg.worker_id;
    let grpc = chunks.is_some();
    let policy = policy_session(client.clone(), Arc::clone(shared), session.net, id, grpc);
    let stopped = async {
        while !stop.load(Ordering::Relaxed) {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        "stopping".to_owned()
    };
    match chunks {
        Some(rx) => tokio::select! {
            w = policy => w,
            w = push_session(client.clone(), rx, shared) => w,
            w = stopped => w,
        },
        None => tokio::select! {
            w = policy => w,
            w = stopped => w,
        },
    }
}
