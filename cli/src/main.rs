//! `maca`: the user's entry point to the MACA swarm trainer.
//!
//! Subcommands (each takes `--json` for machine-readable output on stdout):
//! - `rollout`: one seeded episode, optionally recorded as a trace JSON;
//! - `eval`: the Fig. 5 row of a policy over seeded episodes;
//! - `baseline e2coop`: the same row for the E2Coop planner;
//! - `oracle`: the same row for a full-information planner, the floor of a scene's failures;
//! - `density`: how crowded a scene is for one UAV flying straight, beside a reference scene;
//! - `plot trajectory`: a Fig. 4-style PNG of a trace, or its animation (`--gif`);
//! - `export`: a trained actor as one safetensors file for PyTorch or numpy;
//! - `reproduce`: the paper's comparison over scenarios, methods and seeds;
//! - `sweep`: a grid of settings times seeds, summarised per grid point;
//! - `train`: in-process, or the learner service with local worker processes;
//! - `status`: a running learner's training status over gRPC;
//! - `certs`: a CA, certificates and a token for a learner with TLS and a token;
//! - `bench env|learner|decision|e2e|transport`: the benchmarks of BENCHMARKS.md.
//!
//! `main` only parses arguments, sets up logging and prints errors; the work is in the
//! modules below.

mod anim;
mod args;
mod baseline;
mod bench;
mod certs;
mod curves;
mod density;
mod distributed;
mod episodes;
mod eval;
mod export;
mod method;
mod oracle;
mod plot;
mod progress;
mod reproduce;
mod rollout;
mod spread;
mod status;
mod style;
mod sweep;
mod table;
mod train;
mod transport_bench;

use std::process::ExitCode;

/// mimalloc instead of glibc malloc: the trainer allocates and frees tensors of 0.25-4 MB
/// every update, which glibc serves with fresh `mmap`s (17 % of an update went to page faults
/// under `perf`); mimalloc keeps and reuses those pages.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use clap::Parser;

use crate::args::{BaselineCommand, BenchCommand, Cli, Command, PlotCommand};

fn main() -> ExitCode {
    limit_tensor_threads();
    let cli = Cli::parse();
    // `maca eval | head` should end quietly, as other Unix tools do, not panic in `println!`.
    // Not for the commands that hold network connections (train may serve the learner,
    // bench transport and status use gRPC): a peer that vanishes would kill the process
    // with SIGPIPE instead of being an error on one socket.
    let networked = matches!(
        cli.command,
        Command::Train(_)
            | Command::Reproduce(_)
            | Command::Sweep(_)
            | Command::Status(_)
            | Command::Bench {
                what: BenchCommand::Transport(_) | BenchCommand::E2e(_)
            }
    );
    if !networked {
        // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
        #[allow(unsafe_code)]
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    set_up_logging();
    let result = match cli.command {
        Command::Rollout(a) => rollout::run(&a),
        Command::Eval(a) => eval::run(&a),
        Command::Baseline {
            what: BaselineCommand::E2coop(a),
        } => baseline::e2coop(&a),
        Command::Oracle(a) => oracle::run(&a),
        Command::Density(a) => density::run(&a),
        Command::Train(a) => train::run(&a),
        Command::Reproduce(a) => reproduce::run(&a),
        Command::Sweep(a) => sweep::run(&a),
        Command::Status(a) => status::run(&a),
        Command::Certs(a) => certs::run(&a),
        Command::Export(a) => export::run(&a),
        Command::Plot {
            what: PlotCommand::Trajectory(a),
        } => plot::trajectory(&a),
        Command::Plot {
            what: PlotCommand::Curves(a),
        } => curves::curves(&a),
        Command::Plot {
            what: PlotCommand::Table(a),
        } => reproduce::plot_table(&a),
        Command::Bench {
            what: BenchCommand::Env(a),
        } => bench::env(&a),
        Command::Bench {
            what: BenchCommand::Learner(a),
        } => bench::learner(&a),
        Command::Bench {
            what: BenchCommand::Decision(a),
        } => bench::decision(&a),
        Command::Bench {
            what: BenchCommand::E2e(a),
        } => train::bench_e2e(&a),
        Command::Bench {
            what: BenchCommand::Transport(a),
        } => bench::transport(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// candle's CPU matmul splits work over `RAYON_NUM_THREADS` threads (default: every core). On
/// small networks that costs far more than it gains (BENCHMARKS.md: a 256-wide critic step ran
/// 38 ms with 2 threads and 5 ms with 1 on 2 cores), and `maca train` already keeps one core
/// busy with the simulator, so each process uses one tensor thread unless the user says
/// otherwise.
fn limit_tensor_threads() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: called first thing in `main`, before any other thread exists, so nothing can
        // read the environment concurrently.
        #[allow(unsafe_code)]
        unsafe {
            std::env::set_var("RAYON_NUM_THREADS", "1");
        }
    }
}

/// Logs go to stderr, filtered by `RUST_LOG` (default `warn`), so stdout stays clean for
/// `--json`; colours only on a terminal.
fn set_up_logging() {
    maca_transport::process::init_logging("warn");
}
