//! The worker's threads: acting (a wire chunk per segment) and, with `--transport shm`, the
//! iceoryx2 mover of chunks and weights.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use maca_policy::NetConfig;
use maca_proto::v1::ExperienceChunk;
use maca_transport::grpc::Transport;
use maca_transport::shm::{ExperienceSender, PolicyReceiver, ShmNames};
use maca_transport::wire::ChunkBuilder;
use prost::Message;
use tokio::sync::mpsc;

use super::{Session, Shared, Stop, WorkerError, WorkerOptions};
use crate::acting::{Acted, Acting, ActingSink, act_until_stopped};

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
    stop: &Stop,
) -> Result<(), String> {
    maca_transport::shm::quiet_iceoryx2_logs();
    let mut tx = ExperienceSender::open(names, max_workers).map_err(|e| e.to_string())?;
    let mut policy = PolicyReceiver::open(names, max_workers).map_err(|e| e.to_string())?;
    let mut held: Option<ExperienceChunk> = None;
    // Weights are read where they lie in shared memory, straight into the plain actor.
    let read = |frame: &[u8]| shared.set_raw_actor(net, frame);
    // Refusals are logged when they change, not for every update (one every ~50 ms).
    let last_refusal = std::cell::RefCell::new(None::<String>);
    let apply = |r: Result<(), String>| {
        let mut last = last_refusal.borrow_mut();
        match r {
            Err(e) if last.as_deref() != Some(e.as_str()) => {
                tracing::warn!("weights over shared memory refused: {e}");
                *last = Some(e);
            }
            Err(_) => {}
            Ok(()) => *last = None,
        }
    };
    // iceoryx2 has no async API: this thread checks `stop` between its waits (2-200 ms).
    while !stop.is_stopped() {
        if let Some(r) = policy.latest_with(read).map_err(|e| e.to_string())? {
            apply(r);
        }
        if held.is_none() {
            held = match chunks.try_recv() {
                Ok(c) => Some(c),
                Err(mpsc::error::TryRecvError::Empty) => {
                    // Nothing to send: wait a moment for weights instead.
                    if let Some(r) = policy
                        .wait_with(Duration::from_millis(2), read)
                        .map_err(|e| e.to_string())?
                    {
                        apply(r);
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
    stop: &Stop,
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
    // The acting thread reads the flag between steps (`act_until_stopped`); it blocks only on
    // its full chunk channel, which closes when the worker stops.
    let (shared, stop) = (Arc::clone(shared), Arc::clone(&stop.flag));
    std::thread::Builder::new()
        .name("acting".into())
        .spawn(move || acting_loop(acting, chunk_steps, &shared, &out, &stop))
        .map_err(|source| WorkerError::Start {
            what: "the acting thread",
            source,
        })
}

/// The worker's threads, started with the first session and kept across reconnections.
pub(super) struct Threads {
    /// Taken by the acting thread when it starts.
    pub(super) chunk_tx: Option<mpsc::Sender<ExperienceChunk>>,
    /// Read by the gRPC push stream, or taken by the shm thread.
    pub(super) chunk_rx: Option<mpsc::Receiver<ExperienceChunk>>,
    pub(super) acting: Option<std::thread::JoinHandle<Result<(), WorkerError>>>,
    pub(super) shm: Option<std::thread::JoinHandle<Result<(), String>>>,
}

impl Threads {
    /// Starts the acting thread, and with `--transport shm` the shm thread, if not running.
    pub(super) fn start(
        &mut self,
        session: &Session,
        opts: &WorkerOptions,
        shared: &Arc<Shared>,
        stop: &Stop,
    ) -> Result<(), WorkerError> {
        if self.acting.is_none()
            && let Some(tx) = self.chunk_tx.take()
        {
            self.acting = Some(spawn_acting(session, opts, shared, tx, stop)?);
        }
        if opts.transport == Transport::Grpc || self.shm.is_some() {
            return Ok(());
        }
        let names = ShmNames {
            experience: session.cfg.shm_experience_service.clone(),
            policy: session.cfg.shm_policy_service.clone(),
        };
        if let Some(mut rx) = self.chunk_rx.take() {
            let (shared, stop, net) = (Arc::clone(shared), stop.clone(), session.net);
            let max = session.cfg.shm_max_workers.max(1) as usize;
            self.shm = Some(
                std::thread::Builder::new()
                    .name("shm".into())
                    .spawn(move || shm_loop(&names, max, &net, &shared, &mut rx, &stop))
                    .map_err(|source| WorkerError::Start {
                        what: "the shm thread",
                        source,
                    })?,
            );
        }
        Ok(())
    }

    /// Waits for both threads; the acting thread's error is the worker's.
    pub(super) fn join(mut self) -> Result<(), WorkerError> {
        drop(self.chunk_rx.take());
        if let Some(t) = self.acting.take() {
            match t.join() {
                Ok(r) => r?,
                Err(_) => return Err(WorkerError::Panicked("the acting thread")),
            }
        }
        if let Some(t) = self.shm.take() {
            match t.join() {
                Ok(Err(e)) => tracing::error!("shared memory: {e}"),
                Ok(Ok(())) => {}
                Err(_) => tracing::error!("the shm thread panicked"),
            }
        }
        Ok(())
    }
}
