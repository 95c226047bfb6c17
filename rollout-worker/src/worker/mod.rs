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
use std::time::Duration;

use maca_policy::NetConfig;
use maca_policy::acting::ActingConfig;
use maca_proto::v1::{ExperienceChunk, PolicyUpdate, WorkerConfig};
use maca_sim::Scenario;
use maca_transport::auth::{ClientTls, Credentials};
use maca_transport::grpc::{Transport, layout_from_pb, layout_to_pb};
use thiserror::Error;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tonic::transport::Endpoint;

use crate::acting::LatestActor;

mod grpc;
mod threads;

pub use grpc::SessionEnd;
use grpc::{Retry, register_or_wait, session_until_lost};
use threads::Threads;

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

/// How a running worker is told to stop. [`Stop::stop`] (from a signal handler, or a test)
/// sets the flag the acting thread reads between steps, and cancels the token that the
/// session, a registration attempt and the backoff between attempts wait on: they end at once
/// instead of noticing within a polling interval. Clones share the same stop.
#[derive(Debug, Clone, Default)]
pub struct Stop {
    flag: Arc<AtomicBool>,
    token: CancellationToken,
}

impl Stop {
    /// Not stopped yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Stops the worker; whether it was stopping already (a second Ctrl-C then exits at once:
    /// `maca_transport::process::on_stop_signals`).
    pub fn stop(&self) -> bool {
        let was = self.flag.swap(true, Ordering::SeqCst);
        self.token.cancel();
        was
    }

    /// Whether [`Stop::stop`] was called.
    pub fn is_stopped(&self) -> bool {
        self.token.is_cancelled()
    }

    /// Completes when [`Stop::stop`] is called (at once if it was).
    pub async fn stopped(&self) {
        self.token.cancelled().await;
    }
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
    /// A new registration: weights newer than the learner's are from a learner that is gone;
    /// the run's counters and the worker id are the new learner's.
    fn begin_session(&self, cfg: &WorkerConfig) {
        self.actor.forget_newer_than(cfg.policy_version);
        self.known_version
            .store(cfg.policy_version, Ordering::SeqCst);
        self.run_env_steps.store(cfg.env_steps, Ordering::Relaxed);
        self.worker_id.store(cfg.worker_id, Ordering::SeqCst);
    }

    /// A raw actor frame from shared memory (`maca_transport::raw_actor`), read where it lies;
    /// a frame that is damaged or of another network's sizes is refused and the actor kept.
    fn set_raw_actor(&self, net: &NetConfig, frame: &[u8]) -> Result<(), String> {
        let f = maca_transport::raw_actor::decode(frame).map_err(|e| e.to_string())?;
        if (f.obs_dim, f.hidden) != (net.obs_dim, net.actor_hidden) {
            return Err(format!(
                "an actor of {} inputs and width {} where this run's is {} and {}",
                f.obs_dim, f.hidden, net.obs_dim, net.actor_hidden
            ));
        }
        let actor = maca_policy::PlainActor::from_le_f32(f.obs_dim, f.hidden, f.values)
            .map_err(|e| e.to_string())?;
        self.run_env_steps
            .store(f.stamp.env_steps, Ordering::Relaxed);
        self.known_version
            .fetch_max(f.stamp.version, Ordering::SeqCst);
        self.actor.set(f.stamp.version, actor);
        Ok(())
    }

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

/// Runs the worker until `stop`.
pub fn run(opts: &WorkerOptions, stop: &Stop) -> Result<WorkerReport, WorkerError> {
    let expected_layout = check_options(opts)?;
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
    let mut threads = Threads {
        chunk_tx: Some(chunk_tx),
        chunk_rx: Some(chunk_rx),
        acting: None,
        shm: None,
    };
    let mut first: Option<Session> = None;
    let mut report = WorkerReport::default();
    let mut retry = Retry::new();
    while !stop.is_stopped() {
        let Some((client, cfg)) = register_or_wait(&rt, opts, expected_layout, &mut retry, stop)?
        else {
            continue;
        };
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
        retry.sessions = report.sessions;
        let id = session.cfg.worker_id;
        tracing::info!(
            worker = id,
            scenario = %session.scenario.name,
            version = session.cfg.policy_version,
            "registered with {}",
            opts.learner
        );
        shared.begin_session(&session.cfg);
        threads.start(&session, opts, &shared, stop)?;
        let why = rt.block_on(session_until_lost(
            &client,
            &shared,
            &session,
            threads
                .chunk_rx
                .as_mut()
                .filter(|_| opts.transport == Transport::Grpc),
            stop,
        ));
        shared.worker_id.store(0, Ordering::SeqCst);
        if stop.is_stopped() {
            break;
        }
        tracing::warn!(worker = id, "lost the learner: {why}; reconnecting");
        if threads.acting.as_ref().is_some_and(|t| t.is_finished()) {
            break;
        }
    }
    stop.stop();
    threads.join()?;
    report.env_steps = shared.env_steps.load(Ordering::Relaxed);
    report.chunks = shared.chunks.load(Ordering::Relaxed);
    Ok(report)
}

/// Refuses unusable options; the observation layout of `--scenario`, if given.
fn check_options(opts: &WorkerOptions) -> Result<Option<maca_proto::v1::ObsLayout>, WorkerError> {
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
    Ok(match &opts.scenario {
        Some(s) => Some(layout_to_pb(&Scenario::resolve(s)?.layout())),
        None => None,
    })
}

/// Waits `d` on `rt`, or until `stop` (woken by it, not polling it).
fn sleep_unless_stopped(rt: &tokio::runtime::Runtime, d: Duration, stop: &Stop) {
    rt.block_on(async {
        tokio::select! {
            () = tokio::time::sleep(d) => {}
            () = stop.stopped() => {}
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use maca_policy::weights;
    use maca_transport::raw_actor::{self, ActorStamp};

    /// A raw frame of `net`'s actor (seeded weights) at `version`.
    fn frame(net: &NetConfig, version: u64) -> (Vec<u8>, maca_policy::PlainActor) {
        let a = maca_policy::nets::new_actor(net, &candle_core::Device::Cpu, 3).unwrap();
        let bytes = weights::to_bytes(&[("", &a.vars)]).unwrap();
        let actor = weights::plain_actor_from_bytes(net, &bytes).unwrap();
        let (d, h) = (net.obs_dim, net.actor_hidden);
        let mut out = vec![0u8; raw_actor::frame_len(d, h)];
        let stamp = ActorStamp {
            version,
            env_steps: 5000,
            published_unix_ns: 1,
        };
        raw_actor::encode_into(stamp, (d, h), &mut out, |v| actor.write_le_f32(v).unwrap())
            .unwrap();
        (out, actor)
    }

    /// A stop wakes the backoff at once instead of after its interval, and says whether it
    /// was stopping already (a second signal then exits).
    #[test]
    fn a_stop_wakes_the_wait_at_once() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let stop = Stop::new();
        let s2 = stop.clone();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            s2.stop()
        });
        let started = std::time::Instant::now();
        sleep_unless_stopped(&rt, Duration::from_secs(30), &stop);
        assert!(started.elapsed() < Duration::from_secs(10));
        assert!(!t.join().unwrap(), "the first stop");
        assert!(stop.is_stopped() && stop.flag.load(Ordering::SeqCst));
        assert!(stop.stop(), "the second stop");
        // Stopped already: no wait at all.
        let started = std::time::Instant::now();
        sleep_unless_stopped(&rt, Duration::from_secs(30), &stop);
        assert!(started.elapsed() < Duration::from_secs(10));
    }

    /// Why a session ended reads as it did when it was a string.
    #[test]
    fn session_ends_read_as_before() {
        let cases = [
            (SessionEnd::Stopping, "stopping"),
            (
                SessionEnd::PolicyRefused(tonic::Status::not_found("unknown worker 3")),
                "policy stream refused: unknown worker 3",
            ),
            (
                SessionEnd::PolicyClosed,
                "the learner closed the policy stream",
            ),
            (
                SessionEnd::PolicyFailed(tonic::Status::unavailable("gone")),
                "policy stream: gone",
            ),
            (
                SessionEnd::PushEnded,
                "the learner ended the experience stream",
            ),
            (
                SessionEnd::PushFailed(tonic::Status::invalid_argument("bad")),
                "experience stream: bad (InvalidArgument)",
            ),
            (SessionEnd::PushClosed, "experience stream closed"),
            (SessionEnd::ActingStopped, "acting stopped"),
        ];
        for (end, says) in cases {
            assert_eq!(end.to_string(), says);
        }
    }

    #[test]
    fn a_raw_frame_becomes_the_actor_and_a_bad_one_changes_nothing() {
        let net = NetConfig {
            actor_hidden: 8,
            ..NetConfig::paper(38, 3)
        };
        let shared = Shared::default();
        let (good, actor) = frame(&net, 7);
        shared.set_raw_actor(&net, &good).unwrap();
        let (version, got) = shared.actor.current().unwrap();
        assert_eq!((version, &*got), (7, &actor));
        assert_eq!(shared.known_version.load(Ordering::SeqCst), 7);
        assert_eq!(shared.run_env_steps.load(Ordering::SeqCst), 5000);
        // Another network's frame, a damaged one: refused, the actor of version 7 kept.
        let other = NetConfig {
            actor_hidden: 9,
            ..net
        };
        let e = shared.set_raw_actor(&net, &frame(&other, 8).0).unwrap_err();
        assert!(e.contains("width 9"), "{e}");
        let mut torn = frame(&net, 9).0;
        let at = torn.len() - 3;
        torn[at] ^= 0xff;
        assert!(
            shared
                .set_raw_actor(&net, &torn)
                .unwrap_err()
                .contains("checksum")
        );
        assert_eq!(shared.actor.current().unwrap().0, 7);
        assert_eq!(shared.known_version.load(Ordering::SeqCst), 7);
    }
}
