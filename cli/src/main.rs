//! `maca`: the user's entry point to the MACA swarm trainer.
//!
//! Subcommands (each takes `--json` for machine-readable output on stdout):
//! - `rollout`: one seeded episode, optionally recorded as a trace JSON;
//! - `eval`: the Fig. 5 row of a policy over seeded episodes;
//! - `plot trajectory`: a Fig. 4-style PNG of a trace;
//! - `bench env`: simulator throughput, one thread and the batched pool.
//!
//! `main` only parses arguments, sets up logging and prints errors; the work is in the
//! modules below.

mod args;
mod bench;
mod eval;
mod plot;
mod rollout;

use std::process::ExitCode;

use clap::Parser;

use crate::args::{BenchCommand, Cli, Command, PlotCommand};

fn main() -> ExitCode {
    let cli = Cli::parse();
    set_up_logging();
    let result = match cli.command {
        Command::Rollout(a) => rollout::run(&a),
        Command::Eval(a) => eval::run(&a),
        Command::Plot {
            what: PlotCommand::Trajectory(a),
        } => plot::trajectory(&a),
        Command::Bench {
            what: BenchCommand::Env(a),
        } => bench::env(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// Logs go to stderr, filtered by `RUST_LOG` (default `warn`), so stdout stays clean for
/// `--json`.
fn set_up_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}
