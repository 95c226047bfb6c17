//! `maca bench transport`: experience ingest and weight broadcast over gRPC and iceoryx2.
//!
//! Ingest: a sender streams copies of one real chunk (`envs x steps` pool steps of the
//! scenario, random actions, so episodes end inside it) and the receiving side does what the
//! learner does with each before replay: decode the protobuf and [`decode_chunk`] (sizes,
//! finite values, action range, expansion into transitions). gRPC runs a real tonic server on a
//! loopback port 0 with the service's message limits; shm runs an [`ExperienceSender`] and an
//! [`ExperienceReceiver`] on two threads of this process. Broadcast latency: the time from
//! handing an actor's weights (the scenario's paper-sized actor) to the transport until a
//! subscriber holds them decoded, measured with the publisher's wall-clock stamp on the same
//! host: over gRPC a `PolicyUpdate` with safetensors bytes, decoded to the message; over
//! iceoryx2 a raw frame (`maca_transport::raw_actor`) written from the plain actor, checked and
//! read into the subscriber's plain actor (what a worker acts with).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use maca_proto::v1::learner_client::LearnerClient;
use maca_proto::v1::learner_server::{Learner, LearnerServer};
use maca_proto::v1::{
    ExperienceChunk, PolicyRequest, PolicyUpdate, PushSummary, StatusRequest, TrainingStatus,
    WatchStatusRequest, WorkerConfig, WorkerHello,
};
use maca_sim::{EnvPool, Scenario};
use prost::Message;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::error::LearnerError;
use crate::service::MAX_MESSAGE_BYTES;
use crate::shm::{ExperienceReceiver, ExperienceSender, PolicyPublisher, PolicyReceiver, ShmNames};
use crate::wire::{ChunkBuilder, decode_chunk};
use maca_transport::raw_actor;

/// Median, minimum and maximum of repeated measurements (every benchmark's summary; the
/// median of an even count is the mean of the middle two, and of none NaN).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Median of the repeats.
    pub median: f64,
    /// Smallest.
    pub min: f64,
    /// Largest.
    pub max: f64,
}

impl Spread {
    /// The spread of `xs`.
    pub fn of(mut xs: Vec<f64>) -> Self {
        xs.sort_by(f64::total_cmp);
        let n = xs.len();
        let median = match n {
            0 => f64::NAN,
            _ if n % 2 == 1 => xs[n / 2],
            _ => 0.5 * (xs[n / 2 - 1] + xs[n / 2]),
        };
        Self {
            median,
            min: xs.first().copied().unwrap_or(f64::NAN),
            max: xs.last().copied().unwrap_or(f64::NAN),
        }
    }

    /// Every value times `k`.
    pub fn scaled(self, k: f64) -> Self {
        Self {
            median: self.median * k,
            min: self.min * k,
            max: self.max * k,
        }
    }
}

/// Ingest throughput of one transport.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Ingest {
    /// Transitions decoded and validated per second.
    pub transitions_per_s: Spread,
    /// Payload megabytes (1e6) per second, at the median.
    pub mb_per_s: f64,
}

/// Latency percentiles in microseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Samples.
    pub n: usize,
}

impl Percentiles {
    fn of(mut xs: Vec<f64>) -> Self {
        xs.sort_by(f64::total_cmp);
        let at = |q: f64| {
            xs.get(((xs.len() as f64 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(0.0)
        };
        Self {
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            max: at(1.0),
            n: xs.len(),
        }
    }
}

/// Broadcast latency per transport.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Broadcast {
    /// Over gRPC (SubscribePolicy).
    pub grpc: Percentiles,
    /// Over iceoryx2.
    pub shm: Percentiles,
    /// Over gRPC with TLS, when measured.
    pub grpc_tls: Option<Percentiles>,
}

/// The report `maca bench transport --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct TransportReport {
    /// Scenario.
    pub scenario: String,
    /// Transitions per chunk.
    pub chunk_transitions: usize,
    /// Bytes per encoded chunk.
    pub chunk_bytes: usize,
    /// Bytes of one weight update.
    pub weights_bytes: usize,
    /// gRPC ingest.
    pub grpc: Ingest,
    /// iceoryx2 ingest.
    pub shm: Ingest,
    /// gRPC ingest with TLS, when measured (same server, a TLS listener).
    pub grpc_tls: Option<Ingest>,
    /// Weight broadcast latency.
    pub broadcast_latency_us: Broadcast,
    /// One thread's work per weight update from bytes to the worker's plain actor, us.
    pub weights_to_actor_us: ToActor,
}

/// Microseconds of one thread's work per weight update, median over the broadcasts' count:
/// the sender's encoding and the receiver's decoding into a `PlainActor`, without transit.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ToActor {
    /// gRPC's format: a `PolicyUpdate` with safetensors bytes encoded, decoded, and the
    /// safetensors read into the plain actor.
    pub protobuf_safetensors: Spread,
    /// The shared-memory frame (`maca_transport::raw_actor`): written from the plain actor,
    /// checked and read into a plain actor.
    pub raw_frame: Spread,
}

/// [`ToActor`] over `count` updates of the actor `weights` (safetensors).
fn weights_to_actor(weights: &[u8], count: usize) -> Result<ToActor, LearnerError> {
    let actor = maca_policy::weights::plain_actor_from_any(weights)?;
    let (d, h) = (actor.obs_dim(), actor.hidden());
    let mut frame = vec![0u8; raw_actor::frame_len(d, h)];
    let (mut proto, mut raw) = (Vec::with_capacity(count), Vec::with_capacity(count));
    for v in 0..count as u64 {
        let t = Instant::now();
        let u = PolicyUpdate {
            version: v,
            actor_safetensors: weights.to_vec(),
            env_steps: 0,
            published_unix_ns: 0,
        };
        let bytes = u.encode_to_vec();
        let back =
            PolicyUpdate::decode(bytes.as_slice()).map_err(failed("decoding a PolicyUpdate"))?;
        std::hint::black_box(maca_policy::weights::plain_actor_from_any(
            &back.actor_safetensors,
        )?);
        proto.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        let stamp = raw_actor::ActorStamp {
            version: v,
            ..Default::default()
        };
        raw_actor::encode_into(stamp, (d, h), &mut frame, |values| {
            let _ = actor.write_le_f32(values);
        })?;
        let f = raw_actor::decode(&frame)?;
        std::hint::black_box(maca_policy::PlainActor::from_le_f32(
            f.obs_dim, f.hidden, f.values,
        )?);
        raw.push(t.elapsed().as_secs_f64() * 1e6);
    }
    Ok(ToActor {
        protobuf_safetensors: Spread::of(proto),
        raw_frame: Spread::of(raw),
    })
}

/// How to measure.
#[derive(Debug, Clone)]
pub struct TransportOptions {
    /// Scenario.
    pub scenario: Scenario,
    /// Environments per chunk.
    pub envs: usize,
    /// Pool steps per chunk.
    pub steps: usize,
    /// Seconds per repeat.
    pub seconds: f64,
    /// Repeats per transport.
    pub repeats: usize,
    /// Weight updates timed per transport.
    pub broadcasts: usize,
    /// Also measure gRPC over TLS with these PEM files.
    pub tls: Option<BenchTls>,
}

/// PEM files for the TLS measurement.
#[derive(Debug, Clone)]
pub struct BenchTls {
    /// Server certificate (valid for 127.0.0.1).
    pub cert: Vec<u8>,
    /// Its key.
    pub key: Vec<u8>,
    /// The CA that signed it.
    pub ca: Vec<u8>,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The error of benchmark step `what`.
fn failed<E: std::fmt::Display>(what: &'static str) -> impl Fn(E) -> LearnerError {
    move |e| LearnerError::Bench {
        what,
        reason: e.to_string(),
    }
}

/// One real chunk of the scenario.
fn sample_chunk(sc: &Scenario, envs: usize, steps: usize) -> Result<ExperienceChunk, LearnerError> {
    let mut pool = EnvPool::new(sc.clone(), envs, 1)?;
    let (n, dim) = (pool.n_uavs(), pool.dim());
    let mut b = ChunkBuilder::new(envs, n, dim);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
    let eas = vec![false; envs * n];
    for _ in 0..steps {
        let obs = pool.obs().to_vec();
        let a: Vec<f32> = (0..envs * n)
            .map(|_| rng.random_range(-1.0..=1.0))
            .collect();
        let s = pool.step(&a)?;
        b.push(&obs, &a, &eas, &s);
    }
    Ok(b.take(1, 0))
}

/// A server that does with each chunk what the learner does before replay, and serves
/// weights from a watch channel.
#[derive(Debug)]
struct Sink {
    n: usize,
    dim: usize,
    transitions: Arc<AtomicU64>,
    policy: watch::Receiver<Arc<PolicyUpdate>>,
}

#[tonic::async_trait]
impl Learner for Sink {
    async fn register(&self, _: Request<WorkerHello>) -> Result<Response<WorkerConfig>, Status> {
        Err(Status::unimplemented("benchmark server"))
    }

    async fn push_experience(
        &self,
        req: Request<Streaming<ExperienceChunk>>,
    ) -> Result<Response<PushSummary>, Status> {
        let mut s = req.into_inner();
        while let Some(c) = s.message().await? {
            let t = decode_chunk(&c, self.n, self.dim)
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
            self.transitions
                .fetch_add(t.len() as u64, Ordering::Relaxed);
        }
        Ok(Response::new(PushSummary::default()))
    }

    type SubscribePolicyStream = ReceiverStream<Result<PolicyUpdate, Status>>;

    async fn subscribe_policy(
        &self,
        _: Request<PolicyRequest>,
    ) -> Result<Response<Self::SubscribePolicyStream>, Status> {
        let (tx, rx) = mpsc::channel(4);
        let mut p = self.policy.clone();
        tokio::spawn(async move {
            while p.changed().await.is_ok() {
                let u = (**p.borrow_and_update()).clone();
                if tx.send(Ok(u)).await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn get_status(
        &self,
        _: Request<StatusRequest>,
    ) -> Result<Response<TrainingStatus>, Status> {
        Err(Status::unimplemented("benchmark server"))
    }

    type WatchStatusStream = ReceiverStream<Result<TrainingStatus, Status>>;

    async fn watch_status(
        &self,
        _: Request<WatchStatusRequest>,
    ) -> Result<Response<Self::WatchStatusStream>, Status> {
        Err(Status::unimplemented("benchmark server"))
    }
}

fn grpc(
    opts: &TransportOptions,
    chunk: &ExperienceChunk,
    weights: &[u8],
    tls: Option<&BenchTls>,
) -> Result<(Vec<f64>, Vec<f64>), LearnerError> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(failed("the async runtime"))?;
    let transitions = Arc::new(AtomicU64::new(0));
    let (ptx, prx) = watch::channel(Arc::new(PolicyUpdate::default()));
    let layout = opts.scenario.layout();
    let sink = Sink {
        n: opts.scenario.n_uavs,
        dim: layout.dim,
        transitions: Arc::clone(&transitions),
        policy: prx,
    };
    rt.block_on(async {
        let mut client = grpc_client_of(sink, tls).await?;
        let rates = grpc_push_rates(&mut client, opts, chunk, &transitions).await?;
        let lat = grpc_broadcast_latencies(&mut client, &ptx, opts.broadcasts, weights).await?;
        Ok((rates, lat))
    })
}

/// Serves `sink` on a loopback port (TLS with `tls`) and connects a client to it.
async fn grpc_client_of(
    sink: Sink,
    tls: Option<&BenchTls>,
) -> Result<LearnerClient<tonic::transport::Channel>, LearnerError> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(failed("binding a loopback port"))?;
    let addr = listener
        .local_addr()
        .map_err(failed("binding a loopback port"))?;
    let svc = LearnerServer::new(sink)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let mut server = crate::service::server_builder();
    let mut ep = crate::service::endpoint(&format!(
        "{}://{addr}",
        if tls.is_some() { "https" } else { "http" }
    ))
    .map_err(failed("the client endpoint"))?;
    if let Some(t) = tls {
        let id = tonic::transport::Identity::from_pem(&t.cert, &t.key);
        server = server
            .tls_config(tonic::transport::ServerTlsConfig::new().identity(id))
            .map_err(failed("the server's TLS"))?;
        ep = ep
            .tls_config(
                tonic::transport::ClientTlsConfig::new()
                    .ca_certificate(tonic::transport::Certificate::from_pem(&t.ca)),
            )
            .map_err(failed("the client's TLS"))?;
    }
    tokio::spawn(
        server
            .add_service(svc)
            .serve_with_incoming(crate::service::incoming(listener)),
    );
    let ch = ep.connect().await.map_err(failed("connecting"))?;
    Ok(LearnerClient::new(ch)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES))
}

/// Transitions per second through one `PushExperience` stream of `chunk`s, per repeat.
async fn grpc_push_rates(
    client: &mut LearnerClient<tonic::transport::Channel>,
    opts: &TransportOptions,
    chunk: &ExperienceChunk,
    transitions: &AtomicU64,
) -> Result<Vec<f64>, LearnerError> {
    let per = chunk.steps as usize * chunk.envs as usize;
    let mut rates = Vec::new();
    for _ in 0..opts.repeats {
        let (tx, rx) = mpsc::channel::<ExperienceChunk>(4);
        let c2 = chunk.clone();
        let secs = opts.seconds;
        let feeder = tokio::spawn(async move {
            let t = Instant::now();
            while t.elapsed().as_secs_f64() < secs {
                if tx.send(c2.clone()).await.is_err() {
                    break;
                }
            }
        });
        let before = transitions.load(Ordering::SeqCst);
        let t = Instant::now();
        client
            .push_experience(ReceiverStream::new(rx))
            .await
            .map_err(failed("the experience stream"))?;
        let dt = t.elapsed().as_secs_f64();
        let _ = feeder.await;
        let got = transitions.load(Ordering::SeqCst) - before;
        debug_assert_eq!(got % per as u64, 0);
        rates.push(got as f64 / dt);
    }
    Ok(rates)
}

/// Broadcast latency (us): one subscriber, `count` updates of `weights`, one at a time.
async fn grpc_broadcast_latencies(
    client: &mut LearnerClient<tonic::transport::Channel>,
    ptx: &watch::Sender<Arc<PolicyUpdate>>,
    count: usize,
    weights: &[u8],
) -> Result<Vec<f64>, LearnerError> {
    let mut sub = client
        .subscribe_policy(PolicyRequest::default())
        .await
        .map_err(failed("subscribing to the policy"))?
        .into_inner();
    let mut lat = Vec::new();
    for v in 1..=count as u64 {
        ptx.send_replace(Arc::new(PolicyUpdate {
            version: v,
            actor_safetensors: weights.to_vec(),
            env_steps: 0,
            published_unix_ns: now_ns(),
        }));
        if let Some(u) = sub.message().await.map_err(failed("the policy stream"))? {
            lat.push(now_ns().saturating_sub(u.published_unix_ns) as f64 / 1e3);
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    Ok(lat)
}

fn shm(
    opts: &TransportOptions,
    chunk: &ExperienceChunk,
    weights: &[u8],
) -> Result<(Vec<f64>, Vec<f64>), LearnerError> {
    let names = ShmNames::for_run(&format!("bench-{}", std::process::id()));
    crate::shm::quiet_iceoryx2_logs();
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
) -> Result<f64, LearnerError> {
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
    let mut tx = ExperienceSender::open(names, 4).map_err(LearnerError::Shm)?;
    let t = Instant::now();
    let mut sent = 0u64;
    while t.elapsed().as_secs_f64() < opts.seconds {
        if tx
            .send(&bytes, Duration::from_secs(2))
            .map_err(LearnerError::Shm)?
        {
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
        .map_err(|_| LearnerError::Panicked("the shm reader"))?
        .map_err(failed("the shm reader"))?;
    Ok(received.load(Ordering::SeqCst) as f64 / dt)
}

/// Broadcast latency (us) over iceoryx2: `count` updates of `weights` published here, received
/// on another thread.
fn shm_broadcast_latencies(
    names: &ShmNames,
    count: usize,
    weights: &[u8],
) -> Result<Vec<f64>, LearnerError> {
    let mut publisher = PolicyPublisher::open(names, 4).map_err(LearnerError::Shm)?;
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
    publisher.update_connections().map_err(LearnerError::Shm)?;
    std::thread::sleep(Duration::from_millis(50));
    for v in 1..=count as u64 {
        let stamp = raw_actor::ActorStamp {
            version: v,
            env_steps: 0,
            published_unix_ns: now_ns(),
        };
        crate::service::publish_actor(&mut publisher, stamp, &actor)?;
        std::thread::sleep(Duration::from_millis(2));
    }
    receiver
        .join()
        .map_err(|_| LearnerError::Panicked("the shm receiver"))?
        .map_err(failed("the shm receiver"))?;
    Ok(lat_rx.try_iter().collect())
}

/// Runs both transports.
pub fn transport(opts: &TransportOptions) -> Result<TransportReport, LearnerError> {
    let chunk = sample_chunk(&opts.scenario, opts.envs, opts.steps)?;
    let chunk_bytes = chunk.encoded_len();
    let cfg = crate::config::TrainConfig::default();
    let trainer = crate::trainer::Trainer::new(
        &cfg,
        opts.scenario.n_uavs,
        opts.scenario.layout().dim,
        candle_core::Device::Cpu,
    )?;
    let weights = trainer.actor_bytes()?;
    let per = chunk.steps as usize * chunk.envs as usize;
    let ingest = |rates: Vec<f64>| {
        let m = Spread::of(rates);
        Ingest {
            transitions_per_s: m,
            mb_per_s: m.median / per as f64 * chunk_bytes as f64 / 1e6,
        }
    };
    let (g_rates, g_lat) = grpc(opts, &chunk, &weights, None)?;
    let tls = match &opts.tls {
        Some(t) => Some(grpc(opts, &chunk, &weights, Some(t))?),
        None => None,
    };
    let (s_rates, s_lat) = shm(opts, &chunk, &weights)?;
    let to_actor = weights_to_actor(&weights, opts.broadcasts.max(1))?;
    Ok(TransportReport {
        scenario: opts.scenario.name.clone(),
        chunk_transitions: per,
        chunk_bytes,
        weights_bytes: weights.len(),
        grpc: ingest(g_rates),
        shm: ingest(s_rates),
        grpc_tls: tls.as_ref().map(|(r, _)| ingest(r.clone())),
        broadcast_latency_us: Broadcast {
            grpc: Percentiles::of(g_lat),
            shm: Percentiles::of(s_lat),
            grpc_tls: tls.map(|(_, l)| Percentiles::of(l)),
        },
        weights_to_actor_us: to_actor,
    })
}

#[cfg(test)]
mod tests {
    use super::Spread;

    /// The median of odd and even counts, and of none.
    #[test]
    fn spread_by_hand() {
        let s = Spread::of(vec![3.0, 1.0, 2.0]);
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
        assert_eq!(Spread::of(vec![4.0, 1.0, 2.0, 3.0]).median, 2.5);
        assert!(Spread::of(Vec::new()).median.is_nan());
        assert_eq!(Spread::of(vec![1.0, 2.0]).scaled(2.0).max, 4.0);
    }
}
