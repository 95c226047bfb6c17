//! `maca bench transport`: experience ingest and weight broadcast over gRPC and iceoryx2
//! (moved here from the learner: a benchmark of the transports is the front end's, and the
//! learner core has no sockets).
//!
//! Ingest: a sender streams copies of one real chunk (`envs x steps` pool steps of the
//! scenario, random actions, so episodes end inside it) and the receiving side does what the
//! learner does with each before replay: decode the protobuf and [`decode_chunk`] (sizes,
//! finite values, action range, expansion into transitions). gRPC runs a real tonic server on a
//! loopback port 0 with the service's message limits; shm (`transport_bench/shm.rs`) runs an
//! `ExperienceSender` and an `ExperienceReceiver` on two threads of this process. Broadcast latency: the time from
//! handing an actor's weights (the scenario's paper-sized actor) to the transport until a
//! subscriber holds them decoded, measured with the publisher's wall-clock stamp on the same
//! host: over gRPC a `PolicyUpdate` with safetensors bytes, decoded to the message; over
//! iceoryx2 a raw frame (`maca_transport::raw_actor`) written from the plain actor, checked and
//! read into the subscriber's plain actor (what a worker acts with).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Result, anyhow};
use maca_proto::v1::learner_client::LearnerClient;
use maca_proto::v1::learner_server::{Learner, LearnerServer};
use maca_proto::v1::{
    ExperienceChunk, PolicyRequest, PolicyUpdate, PushSummary, StatusRequest, TrainingStatus,
    WatchStatusRequest, WorkerConfig, WorkerHello,
};
use maca_sim::{EnvPool, Scenario};
use maca_transport::grpc::{MAX_MESSAGE_BYTES, endpoint, incoming, server_builder};
use maca_transport::raw_actor;
use maca_transport::wire::{ChunkBuilder, decode_chunk};
use prost::Message;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::spread::Spread;

mod shm;

/// Ingest throughput of one transport.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Ingest {
    /// Transitions decoded and validated per second.
    pub(crate) transitions_per_s: Spread,
    /// Payload megabytes (1e6) per second, at the median.
    pub(crate) mb_per_s: f64,
}

/// Latency percentiles in microseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Percentiles {
    /// Median.
    pub(crate) p50: f64,
    /// 90th percentile.
    pub(crate) p90: f64,
    /// 99th percentile.
    pub(crate) p99: f64,
    /// Largest.
    pub(crate) max: f64,
    /// Samples.
    pub(crate) n: usize,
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
pub(crate) struct Broadcast {
    /// Over gRPC (SubscribePolicy).
    pub(crate) grpc: Percentiles,
    /// Over iceoryx2.
    pub(crate) shm: Percentiles,
    /// Over gRPC with TLS, when measured.
    pub(crate) grpc_tls: Option<Percentiles>,
}

/// The report `maca bench transport --json` prints.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct TransportReport {
    /// Scenario.
    pub(crate) scenario: String,
    /// Transitions per chunk.
    pub(crate) chunk_transitions: usize,
    /// Bytes per encoded chunk.
    pub(crate) chunk_bytes: usize,
    /// Bytes of one weight update.
    pub(crate) weights_bytes: usize,
    /// gRPC ingest.
    pub(crate) grpc: Ingest,
    /// iceoryx2 ingest.
    pub(crate) shm: Ingest,
    /// gRPC ingest with TLS, when measured (same server, a TLS listener).
    pub(crate) grpc_tls: Option<Ingest>,
    /// Weight broadcast latency.
    pub(crate) broadcast_latency_us: Broadcast,
    /// One thread's work per weight update from bytes to the worker's plain actor, us.
    pub(crate) weights_to_actor_us: ToActor,
}

/// Microseconds of one thread's work per weight update, median over the broadcasts' count:
/// the sender's encoding and the receiver's decoding into a `PlainActor`, without transit.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct ToActor {
    /// gRPC's format: a `PolicyUpdate` with safetensors bytes encoded, decoded, and the
    /// safetensors read into the plain actor.
    pub(crate) protobuf_safetensors: Spread,
    /// The shared-memory frame (`maca_transport::raw_actor`): written from the plain actor,
    /// checked and read into a plain actor.
    pub(crate) raw_frame: Spread,
}

/// [`ToActor`] over `count` updates of the actor `weights` (safetensors).
fn weights_to_actor(weights: &[u8], count: usize) -> Result<ToActor> {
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
pub(crate) struct TransportOptions {
    /// Scenario.
    pub(crate) scenario: Scenario,
    /// Environments per chunk.
    pub(crate) envs: usize,
    /// Pool steps per chunk.
    pub(crate) steps: usize,
    /// Seconds per repeat.
    pub(crate) seconds: f64,
    /// Repeats per transport.
    pub(crate) repeats: usize,
    /// Weight updates timed per transport.
    pub(crate) broadcasts: usize,
    /// Also measure gRPC over TLS with these PEM files.
    pub(crate) tls: Option<BenchTls>,
}

/// PEM files for the TLS measurement.
#[derive(Debug, Clone)]
pub(crate) struct BenchTls {
    /// Server certificate (valid for 127.0.0.1).
    pub(crate) cert: Vec<u8>,
    /// Its key.
    pub(crate) key: Vec<u8>,
    /// The CA that signed it.
    pub(crate) ca: Vec<u8>,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The error of benchmark step `what`.
fn failed<E: std::fmt::Display>(what: &'static str) -> impl Fn(E) -> anyhow::Error {
    move |e| anyhow!("benchmark: {what}: {e}")
}

/// One real chunk of the scenario.
fn sample_chunk(sc: &Scenario, envs: usize, steps: usize) -> Result<ExperienceChunk> {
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
) -> Result<(Vec<f64>, Vec<f64>)> {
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
) -> Result<LearnerClient<tonic::transport::Channel>> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(failed("binding a loopback port"))?;
    let addr = listener
        .local_addr()
        .map_err(failed("binding a loopback port"))?;
    let svc = LearnerServer::new(sink)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let mut server = server_builder();
    let mut ep = endpoint(&format!(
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
            .serve_with_incoming(incoming(listener)),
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
) -> Result<Vec<f64>> {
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
) -> Result<Vec<f64>> {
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

/// Runs both transports.
pub(crate) fn transport(opts: &TransportOptions) -> Result<TransportReport> {
    let chunk = sample_chunk(&opts.scenario, opts.envs, opts.steps)?;
    let chunk_bytes = chunk.encoded_len();
    let cfg = maca_learner::TrainConfig::default();
    let trainer = maca_learner::trainer::Trainer::new(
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
    let (s_rates, s_lat) = shm::measure(opts, &chunk, &weights)?;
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
