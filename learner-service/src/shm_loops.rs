//! The iceoryx2 side of the service: one thread reads experience into the driver's channel,
//! one publishes each new policy version (iceoryx2 has no async API). Both end on the state's
//! shutdown token: the publisher is woken by it, the reader sees it between its 50 ms waits on
//! iceoryx2 (which no token can wake).

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use maca_policy::{PlainActor, weights};
use maca_proto::v1::ExperienceChunk;
use maca_transport::raw_actor::{self, ActorStamp};
use maca_transport::shm::{ExperienceReceiver, PolicyPublisher, ShmNames};
use prost::Message;
use tokio_util::sync::CancellationToken;

use crate::error::ServiceError;
use crate::now_unix_ns;
use crate::state::{Refusal, State};

/// Cleans up what dead processes left in shared memory, then starts the reader and the
/// publisher of run `run_id`; both stop when the state's shutdown token is cancelled.
pub(super) fn spawn(
    state: &Arc<State>,
    run_id: &str,
    max_workers: usize,
    rt: &tokio::runtime::Handle,
) -> Result<Vec<JoinHandle<()>>, ServiceError> {
    let names = ShmNames::for_run(run_id);
    maca_transport::shm::quiet_iceoryx2_logs();
    match maca_transport::shm::cleanup_dead_nodes() {
        Ok(0) => {}
        Ok(k) => tracing::warn!("removed the shared-memory resources of {k} dead processes"),
        Err(e) => tracing::warn!("could not clean up dead shared-memory nodes: {e}"),
    }
    let stale = maca_transport::shm::remove_stale_run_locks();
    if stale > 0 {
        tracing::info!("removed {stale} run-lock files of stopped learners");
    }
    let mut threads = Vec::new();
    for experience in [true, false] {
        let (state, names, stop, handle) = (
            Arc::clone(state),
            names.clone(),
            state.shutdown.clone(),
            rt.clone(),
        );
        let t = std::thread::Builder::new()
            .name(
                if experience {
                    "shm-experience"
                } else {
                    "shm-policy"
                }
                .to_owned(),
            )
            .spawn(move || {
                if experience {
                    experience_loop(&state, &names, max_workers, &stop);
                } else {
                    policy_loop(&state, &names, max_workers, &stop, &handle);
                }
            })
            .map_err(|source| ServiceError::Start {
                what: "the shm thread",
                source,
            })?;
        threads.push(t);
    }
    Ok(threads)
}

/// The shm reader: experience from iceoryx2 into the driver's channel.
fn experience_loop(state: &State, names: &ShmNames, max_workers: usize, stop: &CancellationToken) {
    let mut rx = match ExperienceReceiver::open(names, max_workers) {
        Ok(r) => r,
        Err(e) => {
            tracing::error!("shared-memory experience service: {e}");
            return;
        }
    };
    let mut batch = Vec::new();
    while !stop.is_cancelled() {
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
fn policy_loop(
    state: &State,
    names: &ShmNames,
    max_workers: usize,
    stop: &CancellationToken,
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
    while !stop.is_cancelled() {
        let u = policy.borrow_and_update().clone();
        if u.version != last && !u.actor_safetensors.is_empty() {
            last = u.version;
            match weights::plain_actor_from_any(&u.actor_safetensors) {
                Ok(actor) => {
                    let stamp = ActorStamp {
                        version: u.version,
                        env_steps: u.env_steps,
                        published_unix_ns: now_unix_ns(),
                    };
                    if let Err(e) = publish_actor(&mut publisher, stamp, &actor) {
                        tracing::error!("publishing weights over shared memory: {e}");
                    }
                }
                Err(e) => tracing::error!(version = u.version, "weights not published: {e}"),
            }
        }
        // A late subscriber gets the newest weights (history 1) when the publisher updates
        // its connections.
        if let Err(e) = publisher.update_connections() {
            tracing::warn!("shared-memory policy service: {e}");
        }
        // Woken by a new version or the shutdown; at the latest after 20 ms, for the
        // connection update above.
        rt.block_on(async {
            tokio::select! {
                _ = tokio::time::timeout(Duration::from_millis(20), policy.changed()) => {}
                () = stop.cancelled() => {}
            }
        });
    }
}

/// Publishes `actor` as a raw frame (`maca_transport::raw_actor`), written straight into the
/// shared-memory sample.
pub fn publish_actor(
    publisher: &mut PolicyPublisher,
    stamp: ActorStamp,
    actor: &PlainActor,
) -> Result<(), ServiceError> {
    let dims = (actor.obs_dim(), actor.hidden());
    let max = raw_actor::MAX_DIM as usize;
    if dims.0 == 0 || dims.1 == 0 || dims.0 > max || dims.1 > max {
        // Never sent: a frame the workers would refuse.
        return Err(ServiceError::Server {
            what: "the shared-memory weight broadcast",
            reason: format!(
                "an actor of {} x {} does not fit a raw frame",
                dims.0, dims.1
            ),
        });
    }
    let mut framed = Ok(());
    publisher.publish_with(raw_actor::frame_len(dims.0, dims.1), |buf| {
        framed = raw_actor::encode_into(stamp, dims, buf, |values| {
            // The frame's value count is the actor's, so the sizes agree.
            let _ = actor.write_le_f32(values);
        });
    })?;
    Ok(framed?)
}
