//! `rollout-worker`: simulates MACA episodes with exploration and EAS and streams them to a
//! learner. Every flag also reads a `MACA_*` environment variable (for docker compose).
//!
//! Example: rollout-worker --learner http://10.0.0.5:50051 --envs 8 --transport grpc

use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use maca_transport::grpc::Transport;
use maca_worker::worker::{Stop, WorkerOptions, run};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// A MACA rollout worker: registers with the learner, steps --envs environments with the
/// newest actor weights, exploration and EAS, and streams the transitions back. It survives
/// learner restarts: it reconnects by itself, with capped exponential backoff.
#[derive(Debug, Parser)]
#[command(name = "rollout-worker", version)]
struct Args {
    /// The learner's gRPC URL.
    #[arg(long, default_value = "http://127.0.0.1:50051", env = "MACA_LEARNER")]
    learner: String,
    /// Environments stepped together.
    #[arg(long, default_value_t = 8, env = "MACA_ENVS",
          value_parser = clap::value_parser!(u32).range(1..=4096))]
    envs: u32,
    /// grpc, or shm (iceoryx2 shared memory with a learner on this host started with
    /// --transport shm).
    #[arg(long, value_enum, default_value_t = Transport::Grpc, env = "MACA_TRANSPORT")]
    transport: Transport,
    /// Name in the learner's status [default: this host's name].
    #[arg(long, env = "MACA_HOST")]
    host: Option<String>,
    /// Refuse to work unless the learner trains this scenario (and the observation layouts
    /// of both builds agree).
    #[arg(long, env = "MACA_SCENARIO")]
    scenario: Option<String>,
    /// Refuse to work unless the learner serves this run id.
    #[arg(long, env = "MACA_RUN_ID")]
    run_id: Option<String>,
    /// Pool steps per chunk [default: the learner's suggestion].
    #[arg(long, env = "MACA_CHUNK_STEPS",
          value_parser = clap::value_parser!(u32).range(1..=4096))]
    chunk_steps: Option<u32>,
    /// Longest wait between reconnection attempts (e.g. 2s).
    #[arg(long, default_value = "2s", value_parser = humantime::parse_duration,
          env = "MACA_MAX_BACKOFF")]
    max_backoff: Duration,
    #[command(flatten)]
    security: maca_transport::auth::ClientFlags,
}

fn hostname() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "worker".to_owned())
}

fn main() -> Result<()> {
    maca_transport::process::init_logging("info");
    let args = Args::parse();
    // Ctrl-C or SIGTERM stops the worker at once (its session wakes, not polls); a second
    // signal while stopping exits.
    let stop = Stop::new();
    maca_transport::process::on_stop_signals({
        let stop = stop.clone();
        move || stop.stop()
    })?;
    let opts = WorkerOptions {
        learner: args.learner,
        envs: args.envs,
        transport: args.transport,
        host: args.host.unwrap_or_else(hostname),
        scenario: args.scenario,
        run_id: args.run_id,
        chunk_steps: args.chunk_steps,
        max_backoff: args.max_backoff.max(Duration::from_millis(100)),
        credentials: args.security.credentials()?,
        tls: args.security.tls(),
    };
    let r = run(&opts, &stop)?;
    tracing::info!(
        env_steps = r.env_steps,
        chunks = r.chunks,
        sessions = r.sessions,
        "worker stopped"
    );
    Ok(())
}
