//! `learner`: the MACA learner service on a machine of its own.
//!
//! Serves `maca.v1.Learner` over gRPC (and, with `--transport shm`, the iceoryx2 services for
//! workers on the same host), trains until a limit, SIGTERM or Ctrl-C, then writes the final
//! checkpoint and `eval.json` into `--out`. Every flag also reads a `MACA_*` environment
//! variable (for docker compose).
//!
//! Example: learner --listen 0.0.0.0:50051 --scenario 3u1o --algo maca --out runs/a

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Result;
use clap::Parser;
use maca_cli::flags::TrainFlags;
use maca_learner::run::prepare;
use maca_learner_service::{ServiceOptions, serve};
use maca_transport::grpc::Transport;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The MACA learner service: replay, rate limiter, trainer, gRPC status; workers connect with
/// `rollout-worker --learner http://HOST:PORT`.
#[derive(Debug, Parser)]
#[command(name = "learner", version)]
struct Args {
    #[command(flatten)]
    flags: TrainFlags,
    /// gRPC address to listen on (port 0 picks a free port; it is logged and written to
    /// --addr-file). Loopback by default: pass 0.0.0.0:50051 to take workers from other
    /// machines.
    #[arg(long, default_value = "127.0.0.1:50051", env = "MACA_LISTEN")]
    listen: SocketAddr,
    /// shm also serves experience and weights over iceoryx2 shared memory to workers on this
    /// host (gRPC is always served, for status and remote workers).
    #[arg(long, value_enum, default_value_t = Transport::Grpc, env = "MACA_TRANSPORT")]
    transport: Transport,
    /// Run id: names the shared-memory services (one learner per id and host); workers naming
    /// another run are refused [default: the name of --out and a hash of its full path].
    #[arg(long, env = "MACA_RUN_ID")]
    run_id: Option<String>,
    /// Write the bound address here once listening.
    #[arg(long, env = "MACA_ADDR_FILE")]
    addr_file: Option<PathBuf>,
    /// Most workers at once.
    #[arg(long, default_value_t = 64, env = "MACA_MAX_WORKERS",
          value_parser = clap::value_parser!(u32).range(1..=1024))]
    max_workers: u32,
    /// Most gRPC connections open at once; further ones are closed at once (each worker holds
    /// one, each `maca status` one while it runs).
    #[arg(long, default_value_t = 512, env = "MACA_MAX_CONNECTIONS",
          value_parser = clap::value_parser!(u32).range(1..=65_536))]
    max_connections: u32,
    /// Time a new connection has to start speaking (HTTP/2 preface or TLS hello) before it is
    /// closed, e.g. 10s.
    #[arg(long, default_value = "10s", env = "MACA_HANDSHAKE_TIMEOUT",
          value_parser = humantime::parse_duration)]
    handshake_timeout: std::time::Duration,
    /// File holding the run's token: every client (workers, `maca status`) must then send it
    /// (their --token-file). `maca certs --out DIR` writes one.
    #[arg(long, env = "MACA_TOKEN_FILE")]
    token_file: Option<PathBuf>,
    /// TLS certificate (PEM) of this learner; serves https:// with --tls-key.
    #[arg(long, env = "MACA_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// TLS private key (PEM) for --tls-cert.
    #[arg(long, env = "MACA_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Require client certificates signed by this CA (PEM): mutual TLS.
    #[arg(long, env = "MACA_TLS_CLIENT_CA", requires = "tls_cert")]
    tls_client_ca: Option<PathBuf>,
    /// Serve Prometheus metrics at http://ADDR/metrics (e.g. 127.0.0.1:9464; port 0 picks one,
    /// written to --metrics-addr-file). Off unless given.
    #[arg(long, env = "MACA_METRICS_LISTEN")]
    metrics_listen: Option<SocketAddr>,
    /// Write the bound metrics address here.
    #[arg(long, env = "MACA_METRICS_ADDR_FILE", requires = "metrics_listen")]
    metrics_addr_file: Option<PathBuf>,
}

fn main() -> Result<()> {
    // candle's matmul threads: one per process (docs/architecture.md, BENCHMARKS.md).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        set_env("RAYON_NUM_THREADS", "1");
    }
    maca_transport::process::init_logging("info");
    let args = Args::parse();
    // Each evaluation is an info event in the service's log (prepare's default sink): a
    // service has no terminal to draw a bar on, so --quiet changes nothing here.
    let prepared = prepare(&args.flags.request())?;
    for n in &prepared.notices {
        tracing::info!("{n}");
    }
    let run_id = args
        .run_id
        .clone()
        .unwrap_or_else(|| maca_learner::run::default_run_id(&prepared.opts.out));
    let stop = maca_transport::process::stop_on_signals()?;
    let opts = ServiceOptions {
        listen: args.listen,
        run_id,
        shm: args.transport == Transport::Shm,
        addr_file: args.addr_file.clone(),
        max_workers: args.max_workers as usize,
        limits: maca_learner_service::guard::ConnectionLimits {
            max_connections: args.max_connections as usize,
            handshake: args.handshake_timeout,
        },
        token: args
            .token_file
            .as_deref()
            .map(maca_transport::auth::read_token_file)
            .transpose()?,
        tls: maca_transport::auth::ServerTls {
            cert: args.tls_cert.clone(),
            key: args.tls_key.clone(),
            client_ca: args.tls_client_ca.clone(),
        },
        metrics_listen: args.metrics_listen,
        metrics_addr_file: args.metrics_addr_file.clone(),
    };
    let out = prepared.opts.out.clone();
    let (driver, summary, report) = serve(
        prepared,
        &opts,
        &stop,
        |addr, _local| {
            eprintln!("learner listening on {addr}");
            Ok(())
        },
        || {},
    )?;
    let r = &report.best_no_eas;
    if args.flags.json {
        println!("{}", serde_json::to_string(r)?);
    } else {
        println!(
            "{}: {} updates, {} env steps ({}); test failure {:.1} % (best validated policy, no EAS)",
            out.display(),
            driver.core().counters().updates,
            driver.env_steps(),
            summary.reason,
            100.0 * r.failure_rate
        );
    }
    Ok(())
}

#[allow(unsafe_code)]
fn set_env(k: &str, v: &str) {
    // SAFETY: called first thing in main, before any other thread exists.
    unsafe { std::env::set_var(k, v) };
}
