//! [`serve`]: binds, starts the gRPC server ([`Grpc`]), the iceoryx2 threads, the metrics
//! endpoint and the reaper of silent workers, runs the driver on the caller's thread, then
//! shuts them down in order. Every background task ends on the same cancellation token, the
//! state's `shutdown`.

use std::future::Future;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::sync::mpsc::sync_channel;
use std::time::Duration;

use maca_learner::LearnerError;
use maca_learner::driver::{Driver, Experience, FinalReport, Summary};
use maca_learner::run::Prepared;
use maca_proto::v1::PolicyUpdate;
use maca_proto::v1::learner_server::LearnerServer;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::{CancellationToken, DropGuard};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::Router;

use crate::error::ServiceError;
use crate::guard::{ConnectionStats, GuardedConn};
use crate::rpc::LearnerService;
use crate::state::{State, Wiring};
use crate::{
    LocalPorts, MAX_MESSAGE_BYTES, ServiceOptions, now_unix_ns, server_builder, shm_loops,
};

/// The gRPC side of a learner: `maca.v1.Learner` behind the run token with its message
/// limits, plus health and reflection, ready to serve.
pub struct Grpc {
    router: Router,
    health: tonic_health::server::HealthReporter,
}

impl std::fmt::Debug for Grpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Grpc").finish_non_exhaustive()
    }
}

impl Grpc {
    /// The services over `state`, with `opts`' token and TLS (a TLS file that cannot be used
    /// is refused here, before anything listens).
    pub fn new(state: &Arc<State>, opts: &ServiceOptions) -> Result<Self, ServiceError> {
        let check = maca_transport::auth::TokenCheck::new(opts.token.as_deref());
        let svc = InterceptedService::new(
            LearnerServer::new(LearnerService::new(Arc::clone(state)))
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES),
            check.clone(),
        );
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(maca_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()
            .map_err(|e| ServiceError::Server {
                what: "reflection service",
                reason: e.to_string(),
            })?;
        let reflection = InterceptedService::new(reflection, check);
        let mut builder = server_builder();
        if let Some(tls) = opts.tls.config()? {
            builder = builder.tls_config(tls).map_err(|e| ServiceError::Server {
                what: "TLS",
                reason: e.to_string(),
            })?;
        }
        let (health, health_svc) = tonic_health::server::health_reporter();
        let router = builder
            .add_service(health_svc)
            .add_service(reflection)
            .add_service(svc);
        Ok(Self { router, health })
    }

    /// Serves the guarded connections of `incoming` until `shutdown` completes (mini-redis's
    /// shape: the caller owns the listener and decides when it ends).
    pub async fn serve(
        self,
        incoming: ReceiverStream<Result<GuardedConn, std::io::Error>>,
        shutdown: impl Future<Output = ()>,
    ) -> Result<(), ServiceError> {
        self.health
            .set_serving::<LearnerServer<LearnerService>>()
            .await;
        self.router
            .serve_with_incoming_shutdown(incoming, shutdown)
            .await
            .map_err(|e| ServiceError::Server {
                what: "gRPC server",
                reason: e.to_string(),
            })
    }
}

fn bind(
    rt: &tokio::runtime::Runtime,
    addr: SocketAddr,
    flag: &str,
    hint: &'static str,
) -> Result<(TcpListener, SocketAddr), ServiceError> {
    let listen = |source| ServiceError::Listen {
        addr: format!("{flag}{addr}"),
        hint,
        source,
    };
    let l = rt.block_on(TcpListener::bind(addr)).map_err(listen)?;
    let bound = l.local_addr().map_err(listen)?;
    Ok((l, bound))
}

fn write_addr(path: &Path, addr: SocketAddr) -> Result<(), ServiceError> {
    std::fs::write(path, format!("{addr}\n")).map_err(|e| ServiceError::Io {
        path: path.display().to_string(),
        source: e,
    })
}

/// Prometheus metrics at `maddr`, refreshed every second from the status.
fn spawn_metrics(
    rt: &tokio::runtime::Runtime,
    opts: &ServiceOptions,
    maddr: SocketAddr,
    state: &Arc<State>,
    conn_stats: &Arc<ConnectionStats>,
) -> Result<(), ServiceError> {
    let (l, bound) = bind(rt, maddr, "--metrics-listen ", "")?;
    if let Some(path) = &opts.metrics_addr_file {
        write_addr(path, bound)?;
    }
    let exporter = Arc::new(crate::prom::Exporter::new());
    rt.spawn(crate::prom::serve(
        l,
        Arc::clone(&exporter),
        state.shutdown.clone(),
    ));
    let (s, conn_stats) = (Arc::clone(state), Arc::clone(conn_stats));
    every_second(rt, state, move || {
        exporter.update(&s.status(), &s.refusals.counts(), Some(&conn_stats));
    });
    tracing::info!(addr = %bound, "Prometheus metrics at http://{bound}/metrics");
    Ok(())
}

/// Runs `f` once a second on `rt` until `state`'s shutdown.
fn every_second(rt: &tokio::runtime::Runtime, state: &State, mut f: impl FnMut() + Send + 'static) {
    let stop = state.shutdown.clone();
    rt.spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                _ = tick.tick() => f(),
                () = stop.cancelled() => break,
            }
        }
    });
}

/// Workers that registered but never opened their policy stream are dropped after 10 s.
fn spawn_reaper(rt: &tokio::runtime::Runtime, state: &Arc<State>) {
    let s = Arc::clone(state);
    every_second(rt, state, move || {
        for id in s.silent_workers(Duration::from_secs(10)) {
            s.drop_worker(id, "it never opened its policy stream");
        }
    });
}

/// Serves `prepared` until the driver stops (a limit, `stop`, Ctrl-C/SIGTERM in the caller),
/// then writes the final checkpoint and evaluation and shuts the server down. `on_listening`
/// gets the bound address once the server accepts connections (and [`LocalPorts`] for acting in
/// this process); `on_trained` runs when the training loop has ended, before the final test
/// (`maca train --workers` stops its workers).
pub fn serve(
    prepared: Prepared,
    opts: &ServiceOptions,
    stop: &Arc<AtomicBool>,
    on_listening: impl FnOnce(SocketAddr, LocalPorts) -> Result<(), LearnerError>,
    on_trained: impl FnOnce(),
) -> Result<(Driver, Summary, FinalReport), ServiceError> {
    // Claim the run's shared-memory services before anything else, so a learner whose run id
    // collides with a live one stops here instead of mixing the two runs' data.
    let _run_lock = if opts.shm {
        Some(maca_transport::shm::RunLock::acquire(&opts.run_id)?)
    } else {
        None
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("grpc")
        .enable_all()
        .build()
        .map_err(|source| ServiceError::Start {
            what: "the async runtime",
            source,
        })?;
    let Wired {
        mut driver,
        state,
        rx,
        shutdown,
    } = wire(prepared, opts)?;
    let (addr, server) = start_server(&rt, &state, opts)?;
    let shm_threads = if opts.shm {
        shm_loops::spawn(&state, &opts.run_id, opts.max_workers, rt.handle())?
    } else {
        Vec::new()
    };
    // The driver's channel closes only when every sender is gone; the state holds one.
    let ports = LocalPorts {
        experience: state.tx.clone(),
        policy: state.policy.clone(),
        seeds: Arc::clone(&state.next_env_seed),
    };
    let finished = on_listening(addr, ports)
        .and_then(|()| {
            let trained = driver.run(&rx, stop);
            // Before the final test and the shutdown: local workers stop now, quietly,
            // instead of finding their learner gone.
            on_trained();
            trained
        })
        .and_then(|summary| {
            let report = driver.finish(&summary)?;
            Ok((summary, report))
        });
    // Cancels the state's shutdown token: the server, every stream, the background tasks and
    // the shm threads end.
    drop(shutdown);
    drop(rx);
    for t in shm_threads {
        let _ = t.join();
    }
    let _ = rt.block_on(async { tokio::time::timeout(Duration::from_secs(3), server).await });
    rt.shutdown_timeout(Duration::from_secs(1));
    let (summary, report) = finished?;
    Ok((driver, summary, report))
}

/// The driver and the state the RPCs share, wired together.
struct Wired {
    driver: Driver,
    state: Arc<State>,
    /// What the RPCs and the shm reader accepted, for the driver.
    rx: std::sync::mpsc::Receiver<Experience>,
    /// Cancels the state's shutdown token when dropped (also on an early return), which stops
    /// the server, every stream and the background tasks.
    shutdown: DropGuard,
}

/// Builds the driver and the service state around `prepared`: weights the driver publishes go
/// into the `watch` channel the policy subscribers read, and accepted experience into a small
/// channel to the driver.
fn wire(prepared: Prepared, opts: &ServiceOptions) -> Result<Wired, ServiceError> {
    let Prepared {
        core,
        scenario,
        cfg,
        opts: dopts,
        resume,
        first_seed,
        progress,
        ..
    } = prepared;
    let snap = core.snapshot()?;
    let (policy_tx, policy_rx) = watch::channel(Arc::new(PolicyUpdate {
        version: snap.version,
        actor_safetensors: snap.actor,
        env_steps: resume.env_steps,
        published_unix_ns: now_unix_ns(),
    }));
    let shutdown = CancellationToken::new();
    let next_env_seed = Arc::new(AtomicU64::new(first_seed));
    let publish = Box::new(move |s: &maca_learner::PolicySnapshot, env_steps: u64| {
        policy_tx.send_replace(Arc::new(PolicyUpdate {
            version: s.version,
            actor_safetensors: s.actor.clone(),
            env_steps,
            published_unix_ns: now_unix_ns(),
        }));
    });
    let driver = Driver::new(
        core,
        scenario.clone(),
        dopts,
        resume,
        Arc::clone(&next_env_seed),
        publish,
    )
    .with_progress(progress);
    // Small: experience waits in the workers (and their sockets), not here.
    let (tx, rx) = sync_channel::<Experience>(4);
    let state = Arc::new(State::new(
        opts,
        scenario,
        &cfg,
        Wiring {
            driver: driver.status(),
            next_env_seed,
            policy: policy_rx,
            shutdown: shutdown.clone(),
            tx,
        },
    )?);
    Ok(Wired {
        driver,
        state,
        rx,
        shutdown: shutdown.drop_guard(),
    })
}

/// Binds `--listen` and serves the RPCs until the state's shutdown; writes `--addr-file` and
/// starts the metrics endpoint and the reaper of silent workers.
fn start_server(
    rt: &tokio::runtime::Runtime,
    state: &Arc<State>,
    opts: &ServiceOptions,
) -> Result<(SocketAddr, tokio::task::JoinHandle<()>), ServiceError> {
    let (listener, addr) = bind(
        rt,
        opts.listen,
        "",
        " (is another learner running? pick another --listen port)",
    )?;
    let grpc = Grpc::new(state, opts)?;
    let (incoming, conn_stats) = {
        let _rt = rt.enter();
        crate::guard::guarded_incoming(listener, opts.limits)
    };
    let shutdown = state.shutdown.clone().cancelled_owned();
    let server = rt.spawn(async move {
        if let Err(e) = grpc.serve(incoming, shutdown).await {
            tracing::error!("{e}");
        }
    });
    if let Some(path) = &opts.addr_file {
        write_addr(path, addr)?;
    }
    tracing::info!(%addr, run = %opts.run_id, shm = opts.shm, "learner listening");
    if let Some(maddr) = opts.metrics_listen {
        spawn_metrics(rt, opts, maddr, state, &conn_stats)?;
    }
    spawn_reaper(rt, state);
    Ok((addr, server))
}
