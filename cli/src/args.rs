//! Command-line arguments (clap derive; the doc comments are the `--help` text).

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

/// Train, evaluate and benchmark cooperative collision avoidance for UAV swarms (MACA).
///
/// Scenarios are named <N>u<M>o (N UAVs, M obstacles: the paper's 2u1o, 3u1o, 4u2o, or any
/// other such as 8u4o), or given as a TOML file in which every field is optional (see
/// `docs/scenario.md`). Every episode is reproducible from (scenario, seed).
#[derive(Debug, Parser)]
#[command(name = "maca", version, propagate_version = true)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Debug, Subcommand)]
pub(crate) enum Command {
    /// Run one seeded episode and optionally record every step as a trace JSON.
    ///
    /// Example: maca rollout --scenario 3u1o --seed 7 --policy straight --eas on --trace t.json
    Rollout(RolloutArgs),
    /// Evaluate a policy over seeded episodes and print the Fig. 5 row (safety distances,
    /// failure rate, energy, response time).
    ///
    /// Example: maca eval --policy straight --scenario 3u1o --episodes 100 --eas on
    Eval(EvalArgs),
    /// Draw figures.
    Plot {
        #[command(subcommand)]
        what: PlotCommand,
    },
    /// Measure speed (see BENCHMARKS.md).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

/// A scripted policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum PolicyKind {
    /// Fly the pre-planned path: every action 0.
    Straight,
    /// Uniform random actions in [-1, 1], seeded by the episode.
    Random,
}

/// A switch written `on` or `off`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum Toggle {
    /// Enabled.
    On,
    /// Disabled.
    Off,
}

impl Toggle {
    pub(crate) fn is_on(self) -> bool {
        self == Toggle::On
    }
}

#[derive(Debug, Args)]
pub(crate) struct RolloutArgs {
    /// Scenario name (<N>u<M>o) or path to a TOML scenario file.
    #[arg(long, default_value = "3u1o", env = "MACA_SCENARIO")]
    pub(crate) scenario: String,
    /// Episode seed: (scenario, seed) fixes the obstacles and every random draw.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Policy that flies the swarm.
    #[arg(long, value_enum, default_value_t = PolicyKind::Straight)]
    pub(crate) policy: PolicyKind,
    /// Filter the policy's actions with the emergency avoidance scheme (EAS).
    #[arg(long, value_enum, default_value_t = Toggle::Off)]
    pub(crate) eas: Toggle,
    /// Write the trace JSON (every step: UAVs, obstacles, actions, EAS flags) here.
    #[arg(long)]
    pub(crate) trace: Option<PathBuf>,
    /// Print the episode's metrics as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct EvalArgs {
    /// Scenario name (<N>u<M>o) or path to a TOML scenario file.
    #[arg(long, default_value = "3u1o", env = "MACA_SCENARIO")]
    pub(crate) scenario: String,
    /// Policy to evaluate.
    #[arg(long, value_enum, default_value_t = PolicyKind::Straight)]
    pub(crate) policy: PolicyKind,
    /// Episodes, with seeds first-seed .. first-seed + episodes (the paper uses 100).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub(crate) episodes: u32,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 0)]
    pub(crate) first_seed: u64,
    /// Filter the policy's actions with the emergency avoidance scheme (EAS).
    #[arg(long, value_enum, default_value_t = Toggle::Off)]
    pub(crate) eas: Toggle,
    /// Print the eval JSON (DESIGN.md) on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Subcommand)]
pub(crate) enum PlotCommand {
    /// Fig. 4-style picture of one episode from a trace JSON: UAV paths red, obstacles blue,
    /// planned paths dashed, safeguard circles at the closest approach.
    ///
    /// Example: maca plot trajectory --trace t.json --out t.png
    Trajectory(PlotTrajectoryArgs),
}

#[derive(Debug, Args)]
pub(crate) struct PlotTrajectoryArgs {
    /// Trace JSON written by `maca rollout --trace`.
    #[arg(long)]
    pub(crate) trace: PathBuf,
    /// Output PNG.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Image width and height in pixels.
    #[arg(long, default_value_t = 900, value_parser = clap::value_parser!(u32).range(200..=8000))]
    pub(crate) size: u32,
}

#[derive(Debug, Subcommand)]
pub(crate) enum BenchCommand {
    /// Simulator throughput: swarm-steps/s and agent-steps/s on one thread with observations
    /// built every step, for one environment and for the batched pool.
    ///
    /// Build with --release: cargo run --release -p maca-cli -- bench env --scenario 3u1o
    Env(BenchEnvArgs),
}

#[derive(Debug, Args)]
pub(crate) struct BenchEnvArgs {
    /// Scenario name (<N>u<M>o) or path to a TOML scenario file.
    #[arg(long, default_value = "3u1o")]
    pub(crate) scenario: String,
    /// Environments in the batched pool.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=65_536))]
    pub(crate) envs: u32,
    /// Timed windows per measurement (the median, min and max are over these).
    #[arg(long, default_value_t = 9, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub(crate) repeats: u32,
    /// Seconds per timed window.
    #[arg(long, default_value_t = 0.3)]
    pub(crate) window_s: f64,
    /// Print JSON on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}
