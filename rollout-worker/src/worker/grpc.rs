//! The worker's side of the gRPC session: registration with backoff, the policy stream and
//! the experience stream.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use maca_policy::NetConfig;
use maca_proto::v1::{ExperienceChunk, PolicyRequest, WorkerConfig, WorkerHello};
use maca_transport::auth::Client;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use super::{
    MAX_MESSAGE_BYTES, Session, Shared, Stop, WorkerError, WorkerOptions, sleep_unless_stopped,
};

/// Why a session with the learner ended (the worker logs it and registers again, unless it
/// is stopping).
#[derive(Debug)]
#[non_exhaustive]
pub enum SessionEnd {
    /// The worker was told to stop.
    Stopping,
    /// The learner refused the policy stream.
    PolicyRefused(tonic::Status),
    /// The learner closed the policy stream.
    PolicyClosed,
    /// The policy stream failed (the learner died, the network dropped).
    PolicyFailed(tonic::Status),
    /// The learner ended the experience stream.
    PushEnded,
    /// The experience stream failed.
    PushFailed(tonic::Status),
    /// The experience stream closed under the worker.
    PushClosed,
    /// The acting thread is gone: no more chunks come.
    ActingStopped,
}

impl std::fmt::Display for SessionEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SessionEnd::Stopping => f.write_str("stopping"),
            SessionEnd::PolicyRefused(e) => write!(f, "policy stream refused: {}", e.message()),
            SessionEnd::PolicyClosed => f.write_str("the learner closed the policy stream"),
            SessionEnd::PolicyFailed(e) => write!(f, "policy stream: {}", e.message()),
            SessionEnd::PushEnded => f.write_str("the learner ended the experience stream"),
            SessionEnd::PushFailed(e) => {
                write!(f, "experience stream: {} ({:?})", e.message(), e.code())
            }
            SessionEnd::PushClosed => f.write_str("experience stream closed"),
            SessionEnd::ActingStopped => f.write_str("acting stopped"),
        }
    }
}

fn hello(opts: &WorkerOptions, layout: Option<maca_proto::v1::ObsLayout>) -> WorkerHello {
    WorkerHello {
        run_id: opts.run_id.clone().unwrap_or_default(),
        host: opts.host.clone(),
        envs: opts.envs,
        // Protocol 3 names the transport in `transport_kind`; the text field stays empty.
        transport: String::new(),
        transport_kind: opts.transport.to_pb().into(),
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
) -> SessionEnd {
    let req = PolicyRequest {
        worker_id,
        after_version: 0,
        weights,
    };
    let mut s = match client.subscribe_policy(req).await {
        Ok(r) => r.into_inner(),
        Err(e) => return SessionEnd::PolicyRefused(e),
    };
    loop {
        match s.message().await {
            Ok(Some(u)) => shared.set_actor(&net, &u),
            Ok(None) => return SessionEnd::PolicyClosed,
            Err(e) => return SessionEnd::PolicyFailed(e),
        }
    }
}

/// Streams chunks from the acting thread until the learner ends the stream.
async fn push_session(
    mut client: Client,
    chunks: &mut mpsc::Receiver<ExperienceChunk>,
    shared: &Shared,
) -> SessionEnd {
    let (tx, rx) = mpsc::channel::<ExperienceChunk>(2);
    let call = client.push_experience(ReceiverStream::new(rx));
    tokio::pin!(call);
    let id = shared.worker_id.load(Ordering::SeqCst);
    loop {
        tokio::select! {
            r = &mut call => {
                return match r {
                    Ok(_) => SessionEnd::PushEnded,
                    Err(e) => SessionEnd::PushFailed(e),
                };
            }
            c = chunks.recv() => {
                let Some(mut c) = c else { return SessionEnd::ActingStopped };
                if c.policy_version > shared.known_version.load(Ordering::SeqCst) {
                    // Acted with weights of a learner that no longer exists.
                    continue;
                }
                c.worker_id = id;
                if tx.send(c).await.is_err() {
                    return SessionEnd::PushClosed;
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
/// the backoff (the learner is not reachable yet), or at once when `stop` ends the attempt or
/// the wait. A refusal (wrong scenario or layout, wrong run, wrong token) will not get better
/// and is an error. The attempt and the wait run on `rt`.
pub(super) fn register_or_wait(
    rt: &tokio::runtime::Runtime,
    opts: &WorkerOptions,
    expected_layout: Option<maca_proto::v1::ObsLayout>,
    retry: &mut Retry,
    stop: &Stop,
) -> Result<Option<(Client, WorkerConfig)>, WorkerError> {
    let attempt = rt.block_on(async {
        tokio::select! {
            r = register(opts, expected_layout) => Some(r),
            () = stop.stopped() => None,
        }
    });
    let Some(attempt) = attempt else {
        return Ok(None);
    };
    match attempt {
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
            sleep_unless_stopped(rt, retry.backoff, stop);
            retry.backoff = (retry.backoff * 2).min(opts.max_backoff);
            Ok(None)
        }
    }
}

/// The session with the learner: weights in (and, given `chunks`, experience out over gRPC)
/// until the learner is lost or `stop` (which ends it at once); says why it ended.
pub(super) async fn session_until_lost(
    client: &Client,
    shared: &Arc<Shared>,
    session: &Session,
    chunks: Option<&mut mpsc::Receiver<ExperienceChunk>>,
    stop: &Stop,
) -> SessionEnd {
    let id = session.cfg.worker_id;
    let grpc = chunks.is_some();
    let policy = policy_session(client.clone(), Arc::clone(shared), session.net, id, grpc);
    let stopped = async {
        stop.stopped().await;
        SessionEnd::Stopping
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
