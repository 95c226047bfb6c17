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
use maca_learner::run::{TrainFlags, prepare};
use maca_learner::service::{ServiceOptions, Transport, serve};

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
    /// --addr-file).
    #[arg(long, default_value = "0.0.0.0:50051", env = "MACA_LISTEN")]
    listen: SocketAddr,
    /// shm also serves experience and weights over iceoryx2 shared memory to workers on this
    /// host (gRPC is always served, for status and remote workers).
    #[arg(long, value_enum, default_value_t = Transport::Grpc, env = "MACA_TRANSPORT")]
    transport: Transport,
    /// Run id: names the shared-memory services; workers naming another run are refused
    /// [default: the name of --out].
    #[arg(long, env = "MACA_RUN_ID")]
    run_id: Option<String>,
    /// Write the bound address here once listening.
    #[arg(long, env = "MACA_ADDR_FILE")]
    addr_file: Option<PathBuf>,
    /// Most workers at once.
    #[arg(long, default_value_t = 64, env = "MACA_MAX_WORKERS",
          value_parser = clap::value_parser!(u32).range(1..=1024))]
    max_workers: u32,
}

fn main() -> Result<()> {
    // candle's matmul threads: one per process (DESIGN.md pitfalls, BENCHMARKS.md).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        set_env("RAYON_NUM_THREADS", "1");
    }
    maca_learner::process::init_logging("info");
    let args = Args::parse();
    let mut flags = args.flags.clone();
    // A service has no terminal to draw a bar on.
    flags.quiet = true;
    let prepared = prepare(&flags)?;
    let run_id = args.run_id.clone().unwrap_or_else(|| {
        prepared
            .opts
            .out
            .file_name()
            .map_or("run".to_owned(), |n| n.to_string_lossy().into_owned())
    });
    let stop = maca_learner::process::stop_on_signals()?;
    let opts = ServiceOptions {
        listen: args.listen,
        run_id,
        shm: args.transport == Transport::Shm,
        addr_file: args.addr_file.clone(),
        max_workers: args.max_workers as usize,
    };
    let out = prepared.opts.out.clone();
    let (driver, summary, report) = serve(prepared, &opts, &stop, |addr| {
        eprintln!("learner listening on {addr}");
        Ok(())
    })?;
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
