//! What the RPC handlers and the shm threads share: the worker table, the refusal counts, and
//! [`State::accept`], the one check every chunk passes whichever transport carried it.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use maca_learner::TrainConfig;
use maca_learner::driver::{DriverStatus, EpisodeSummary, Experience, RunState};
use maca_proto::v1::{self as pb, ExperienceChunk, PolicyUpdate, TrainingStatus};
use maca_sim::Scenario;
use maca_transport::auth;
use maca_transport::wire::decode_chunk;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tonic::Status;

use crate::error::ServiceError;
use crate::{ServiceOptions, Transport};

#[derive(Debug, Clone)]
pub(super) struct WorkerEntry {
    pub(super) key: String,
    pub(super) host: String,
    pub(super) envs: u32,
    pub(super) transport: Transport,
    pub(super) registered: Instant,
    pub(super) last_seen: Instant,
    pub(super) policy_version: u64,
    pub(super) transitions: u64,
    pub(super) chunks_refused: u64,
    pub(super) subscribed: bool,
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
    pub(super) fn note(&self, reason: Refusal, worker: u64, msg: &str) {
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
    pub(super) run_id: String,
    pub(super) scenario: Scenario,
    pub(super) bounds: maca_sim::ValueBounds,
    pub(super) scenario_json: String,
    pub(super) train_json: String,
    pub(super) algo: String,
    pub(super) n: usize,
    pub(super) dim: usize,
    pub(super) shm: bool,
    pub(super) max_workers: usize,
    pub(super) local_transport: Transport,
    pub(super) started: Instant,
    pub(super) driver: Arc<Mutex<DriverStatus>>,
    pub(super) workers: Mutex<BTreeMap<u64, WorkerEntry>>,
    pub(super) next_worker: AtomicU64,
    pub(super) next_env_seed: Arc<AtomicU64>,
    pub(super) chunks_accepted: AtomicU64,
    pub(super) workers_lost: AtomicU64,
    pub(super) refusals: Refusals,
    pub(super) observers: Arc<AtomicUsize>,
    pub(super) policy: watch::Receiver<Arc<PolicyUpdate>>,
    pub(super) shutdown: CancellationToken,
    pub(super) tx: SyncSender<Experience>,
}

/// The channels and counters a [`State`] shares with the driver and the server.
#[derive(Debug)]
pub struct Wiring {
    /// The driver's status, refreshed by the driver.
    pub driver: Arc<Mutex<DriverStatus>>,
    /// Where workers draw their blocks of episode seeds.
    pub next_env_seed: Arc<AtomicU64>,
    /// The newest published weights.
    pub policy: watch::Receiver<Arc<PolicyUpdate>>,
    /// Cancelled when the service shuts down: every stream, the server and the background
    /// tasks end on it.
    pub shutdown: CancellationToken,
    /// Experience into the driver.
    pub tx: SyncSender<Experience>,
}

impl WorkerEntry {
    /// This worker's line of the status, at `now`, with the learner at policy `version`.
    fn status(&self, id: u64, now: Instant, version: u64) -> pb::WorkerStatus {
        pb::WorkerStatus {
            worker_id: id,
            host: self.host.clone(),
            envs: self.envs,
            transport: self.transport.name().to_owned(),
            transport_kind: self.transport.to_pb().into(),
            connected_s: now.duration_since(self.registered).as_secs_f64(),
            last_seen_ms: now.duration_since(self.last_seen).as_secs_f64() * 1e3,
            policy_version: self.policy_version,
            lag: version.saturating_sub(self.policy_version),
            transitions: self.transitions,
            chunks_refused: self.chunks_refused,
        }
    }
}

impl State {
    /// The state of a service for `scenario` trained with `cfg`, served as `opts` says.
    pub fn new(
        opts: &ServiceOptions,
        scenario: Scenario,
        cfg: &TrainConfig,
        wiring: Wiring,
    ) -> Result<Self, ServiceError> {
        let json = |what: &'static str, r: serde_json::Result<String>| {
            r.map_err(|source| ServiceError::Json { what, source })
        };
        Ok(Self {
            run_id: opts.run_id.clone(),
            scenario_json: json("the scenario", serde_json::to_string(&scenario))?,
            train_json: json("the training config", serde_json::to_string(cfg))?,
            algo: cfg.credit.name().to_owned(),
            n: scenario.n_uavs,
            dim: scenario.layout().dim,
            bounds: scenario.value_bounds(),
            scenario,
            shm: opts.shm,
            max_workers: opts.max_workers,
            local_transport: if opts.shm {
                Transport::Shm
            } else {
                Transport::Grpc
            },
            started: Instant::now(),
            driver: wiring.driver,
            workers: Mutex::new(BTreeMap::new()),
            next_worker: AtomicU64::new(1),
            next_env_seed: wiring.next_env_seed,
            chunks_accepted: AtomicU64::new(0),
            workers_lost: AtomicU64::new(0),
            refusals: Refusals::default(),
            observers: Arc::new(AtomicUsize::new(0)),
            policy: wiring.policy,
            shutdown: wiring.shutdown,
            tx: wiring.tx,
        })
    }

    /// The worker whose key the request carries (compared in constant time).
    pub(super) fn worker_of(&self, md: &tonic::metadata::MetadataMap) -> Result<u64, Status> {
        let Some(key) = md.get(auth::WORKER_KEY_HEADER) else {
            return Err(Status::permission_denied(format!(
                "call Register first and send the worker_key it returns as {} metadata",
                auth::WORKER_KEY_HEADER
            )));
        };
        let workers = self
            .workers
            .lock()
            .map_err(|_| Status::internal("worker table poisoned"))?;
        let mut found = None;
        for (id, e) in workers.iter() {
            if auth::ct_eq(e.key.as_bytes(), key.as_bytes()) {
                found = Some(*id);
            }
        }
        found.ok_or_else(|| {
            Status::permission_denied(
                "unknown worker key: the worker was dropped or never registered; register again",
            )
        })
    }

    pub(super) fn current_version(&self) -> u64 {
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
        self.check_summaries(c, &chunk).map_err(refuse_summary)?;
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

    /// The chunk's episode summaries: at most one per episode end in it, each within what the
    /// scenario can produce.
    fn check_summaries(
        &self,
        c: &ExperienceChunk,
        chunk: &maca_learner::TransitionChunk,
    ) -> Result<(), String> {
        let ends = chunk
            .terminated
            .iter()
            .zip(&chunk.truncated)
            .filter(|(t, u)| **t || **u)
            .count();
        if c.episodes.len() > ends {
            return Err(format!(
                "{} episode summaries for {ends} episode ends",
                c.episodes.len()
            ));
        }
        for (k, e) in c.episodes.iter().enumerate() {
            self.bounds
                .check_episode(f64::from(e.episode_return), e.steps)
                .map_err(|m| format!("episodes[{k}]: {m}"))?;
        }
        Ok(())
    }

    /// Hands accepted experience to the driver, waiting while its channel is full (the rate
    /// limiter's backpressure reaches the workers this way). `false` when the driver is gone.
    pub(super) fn forward_blocking(&self, e: Experience) -> bool {
        self.tx.send(e).is_ok()
    }

    /// Workers registered longer than `grace` ago that never opened their policy stream.
    pub(super) fn silent_workers(&self, grace: Duration) -> Vec<u64> {
        self.workers
            .lock()
            .map(|w| {
                w.iter()
                    .filter(|(_, e)| !e.subscribed && e.registered.elapsed() > grace)
                    .map(|(id, _)| *id)
                    .collect()
            })
            .unwrap_or_default()
    }

    pub(super) fn drop_worker(&self, id: u64, why: &str) {
        let removed = self.workers.lock().ok().and_then(|mut w| w.remove(&id));
        if let Some(w) = removed {
            self.workers_lost.fetch_add(1, Ordering::Relaxed);
            tracing::info!(worker = id, host = %w.host, "worker left: {why}");
        }
    }

    /// The status message (enums and, for older readers, the same as text).
    pub fn status(&self) -> TrainingStatus {
        let d = self.driver.lock().map(|d| d.clone()).unwrap_or_default();
        let version = self.current_version();
        let now = Instant::now();
        let workers = self
            .workers
            .lock()
            .map(|w| {
                w.iter()
                    .map(|(id, e)| e.status(*id, now, version))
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
            transport: self.local_transport.name().to_owned(),
            transport_kind: self.local_transport.to_pb().into(),
            state: d.state.as_str().to_owned(),
            training_state: training_state(d.state).into(),
            workers_lost: self.workers_lost.load(Ordering::Relaxed),
            chunks_accepted: self.chunks_accepted.load(Ordering::Relaxed),
            warning: d.warning.clone(),
            updates_skipped: c.updates_skipped,
        }
    }
}

/// Wire form of the driver's state.
fn training_state(s: RunState) -> pb::TrainingState {
    match s {
        RunState::WaitingForData => pb::TrainingState::WaitingForData,
        RunState::Training => pb::TrainingState::Training,
        RunState::Stopping => pb::TrainingState::Stopping,
    }
}
