//! The iceoryx2 half of `maca bench transport`: an [`ExperienceSender`] and an
//! [`ExperienceReceiver`] on two threads of this process, and the weight broadcast from a
//! [`PolicyPublisher`] to a [`PolicyReceiver`] on another thread.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use maca_proto::v1::ExperienceChunk;
use maca_transport::raw_actor;
use maca_transport::shm::{
    ExperienceReceiver, ExperienceSender, PolicyPublisher, PolicyReceiver, ShmNames,
};
use maca_transport::wire::decode_chunk;
use prost::Message;

use super::{TransportOptions, failed, now_ns};

/// Ingest rates and broadcast latencies over iceoryx2, on two threads of this process.
pub(super) fn measure(
    opts: &TransportOptions,
    chunk: &ExperienceChunk,
    weights: &[u8],
) -> Result<(Vec<f64>, Vec<f64>)> {
    let names = ShmNames::for_run(&format!("bench-{}", std::process::id()));
    maca_transport::shm::quiet_iceoryx2_logs();
    let mut rates = Vec::new();
    for _ in 0..opts.repeats {
        rates.push(shm_push_rate(&names, opts, chunk)?);
    }
    let lat = shm_broadcast_latencies(&names, opts.broadcasts, weights)?;
    Ok((rates, lat))
}

/// Transitions per second of `chunk`s sent over iceoryx2 for `opts.seconds` to a reader
/// thread that decodes and checks each.
fn shm_push_rate(
    names: &ShmNames,
    opts: &TransportOptions,
    chunk: &ExperienceChunk,
) -> Result<f64> {
    let bytes = chunk.encode_to_vec();
    let (n, dim) = (opts.scenario.n_uavs, opts.scenario.layout().dim);
    let done = Arc::new(AtomicBool::new(false));
    let received = Arc::new(AtomicU64::new(0));
    let (d2, r2, names2) = (Arc::clone(&done), Arc::clone(&received), names.clone());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let reader = std::thread::spawn(move || -> Result<(), String> {
        let mut rx = ExperienceReceiver::open(&names2, 4).map_err(|e| e.to_string())?;
        let _ = ready_tx.send(());
        let mut bad = None;
        while !d2.load(Ordering::SeqCst) {
            rx.receive(
                Duration::from_millis(20),
                |b| match ExperienceChunk::decode(b)
                    .map_err(|e| e.to_string())
                    .and_then(|c| decode_chunk(&c, n, dim).map_err(|e| e.to_string()))
                {
                    Ok(t) => {
                        r2.fetch_add(t.len() as u64, Ordering::Relaxed);
                    }
                    Err(e) => bad = Some(e),
                },
            )
            .map_err(|e| e.to_string())?;
        }
        bad.map_or(Ok(()), Err)
    });
    let _ = ready_rx.recv_timeout(Duration::from_secs(5));
    let mut tx = ExperienceSender::open(names, 4)?;
    let t = Instant::now();
    let mut sent = 0u64;
    while t.elapsed().as_secs_f64() < opts.seconds {
        if tx.send(&bytes, Duration::from_secs(2))? {
            sent += 1;
        }
    }
    let per = u64::from(chunk.steps) * u64::from(chunk.envs);
    // Let the reader drain what is queued.
    let end = Instant::now() + Duration::from_secs(5);
    while received.load(Ordering::SeqCst) < sent * per && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(1));
    }
    let dt = t.elapsed().as_secs_f64();
    done.store(true, Ordering::SeqCst);
    reader
        .join()
        .map_err(|_| anyhow!("the shm reader panicked"))?
        .map_err(failed("the shm reader"))?;
    Ok(received.load(Ordering::SeqCst) as f64 / dt)
}

/// Broadcast latency (us) over iceoryx2: `count` updates of `weights` published here, received
/// on another thread.
fn shm_broadcast_latencies(names: &ShmNames, count: usize, weights: &[u8]) -> Result<Vec<f64>> {
    let mut publisher = PolicyPublisher::open(names, 4)?;
    let (lat_tx, lat_rx) = std::sync::mpsc::channel::<f64>();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let names2 = names.clone();
    // What the learner's shm thread holds (the plain actor) and what the worker does with a
    // frame: check it and read it straight into its plain actor, where it lies.
    let actor = maca_policy::weights::plain_actor_from_any(weights)?;
    let receiver = std::thread::spawn(move || -> Result<(), String> {
        let mut rx = PolicyReceiver::open(&names2, 4).map_err(|e| e.to_string())?;
        let _ = ready_tx.send(());
        let mut got = 0;
        let end = Instant::now() + Duration::from_secs(60);
        let read = |b: &[u8]| -> Result<(u64, u64), String> {
            let f = raw_actor::decode(b).map_err(|e| e.to_string())?;
            maca_policy::PlainActor::from_le_f32(f.obs_dim, f.hidden, f.values)
                .map_err(|e| e.to_string())?;
            Ok((f.stamp.version, f.stamp.published_unix_ns))
        };
        while got < count && Instant::now() < end {
            if let Some(r) = rx
                .wait_with(Duration::from_millis(100), read)
                .map_err(|e| e.to_string())?
            {
                let (version, published) = r?;
                if version == 0 {
                    continue;
                }
                let _ = lat_tx.send(now_ns().saturating_sub(published) as f64 / 1e3);
                got += 1;
            }
        }
        Ok(())
    });
    let _ = ready_rx.recv_timeout(Duration::from_secs(5));
    publisher.update_connections()?;
    std::thread::sleep(Duration::from_millis(50));
    for v in 1..=count as u64 {
        let stamp = raw_actor::ActorStamp {
            version: v,
            env_steps: 0,
            published_unix_ns: now_ns(),
        };
        maca_learner_service::publish_actor(&mut publisher, stamp, &actor)?;
        std::thread::sleep(Duration::from_millis(2));
    }
    receiver
        .join()
        .map_err(|_| anyhow!("the shm receiver panicked"))?
        .map_err(failed("the shm receiver"))?;
    Ok(lat_rx.try_iter().collect())
}
