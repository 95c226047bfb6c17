//! Command-line arguments (clap derive; the doc comments are the `--help` text).

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
pub(crate) use maca_cli::eas_flags::EasFlags;
pub(crate) use maca_cli::flags::TrainFlags;
use maca_cli::flags::{actor_update_parser, credit_parser};
use maca_learner::ActorUpdate;
use maca_policy::Credit;
pub(crate) use maca_transport::grpc::Transport;

/// Train, evaluate and benchmark cooperative collision avoidance for UAV swarms (MACA).
///
/// Scenarios are named <N>u<M>o (N UAVs, M obstacles: the paper's 2u1o, 3u1o, 4u2o, or any
/// other such as 8u4o), swarm-N (the family for any N >= 2 where a collision removes that UAV,
/// docs/scaling.md), or given as a TOML file in which every field is optional (see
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
    /// Evaluate a conventional baseline planner over seeded episodes and print the same
    /// Fig. 5 row as `maca eval`.
    Baseline {
        #[command(subcommand)]
        what: BaselineCommand,
    },
    /// The oracle: what failure rate a scene allows, from a full-information centralised
    /// planner flown in the simulator; prints the same row as `maca eval` (method "oracle").
    ///
    /// The oracle knows what no policy is shown: every obstacle's whole future (they fly
    /// straight at constant speed), every UAV's exact state and when the episode will end.
    /// It plans the whole episode at once by prioritized planning: the UAVs whose straight
    /// flight would collide plan first (earliest collision first), each by a beam search over
    /// its whole action sequence (actions -1, -0.5, 0, 0.5, 1) that avoids the obstacles and
    /// the UAVs planned before it with a 0.5 m margin and then maximises the reward terms of
    /// Eq. 1; the others fly straight unless something planned before them is in the way. A
    /// UAV that finds no collision-free plan is moved to the front of the order and all are
    /// planned again (--max-reorders times at most). The plan is then flown step by step in
    /// the simulator, which alone judges collisions.
    ///
    /// Its failure rate is a floor of what is achievable, not a guarantee of optimality:
    /// prioritized planning is incomplete and the actions are discretised, so a scene it fails
    /// may still have a safe plan; a scene it fails more than 2 % of the time is to be
    /// redesigned, not trained on.
    ///
    /// Example: maca oracle --scenario 4u2o --episodes 200 --first-seed 1000000 --json
    Oracle(crate::oracle::OracleArgs),
    /// How crowded a scene is for one UAV: with every UAV flying its lane straight and
    /// collisions ignored, the probability that a UAV's path meets some obstacle's path
    /// within d_obs at the same time (lane conflict), that it meets two or more distinct
    /// obstacles so (multi conflict: the "walls"), and the mean number of obstacles met;
    /// beside the same numbers for a reference scene (default 4u2o) and their ratios.
    ///
    /// The swarm-N family is tuned to be within 20 % of 4u2o on both conflict rates at
    /// swarm-8, swarm-16 and swarm-64; larger swarms meet walls more often (docs/scenario.md).
    /// The report also checks feasibility: the closest an obstacle spawns to a UAV (it should
    /// exceed the sensing radius) and the closest two UAVs spawn (it should exceed d_v2v).
    /// Seeds first-seed .. first-seed + episodes, as `maca eval`.
    ///
    /// Example: maca density --scenario swarm-16 --episodes 2000
    ///
    /// Example: maca density --scenario swarm-64 --reference 3u1o --json
    Density(crate::density::DensityArgs),
    /// Train a swarm policy: in this process (--workers 0), or as a learner service with N
    /// local rollout-worker processes (--workers N, over shm or gRPC).
    ///
    /// Leaves runs/NAME/ with config.toml, checkpoint/, metrics.csv (learning curve) and
    /// eval.json (100 seeded episodes without EAS; eval_eas.json with EAS).
    ///
    /// Example: maca train --scenario 3u1o --algo maca --time-limit 5m --out runs/3u1o-maca
    ///
    /// Example: maca train --scenario 3u1o --workers 2 --transport shm --listen 127.0.0.1:50051
    /// --out runs/d
    Train(Box<TrainArgs>),
    /// Reproduce the paper's comparison: train every learned method once per seed with the
    /// same budget in every scenario, evaluate each (and E2Coop) on the test seeds with and
    /// without EAS, and write OUT/report.md + report.json (the Fig. 5 table with the paper's
    /// numbers beside ours, the Fig. 3 returns with bootstrap 95 % intervals and MACA's gain
    /// over each method) and OUT/curves-SCENARIO.png. A rerun with the same flags resumes:
    /// finished cells are kept.
    ///
    /// Example: maca reproduce --quick --scenarios 2u1o --out runs/repro-quick
    ///
    /// Example (the full run, about 4 h here): maca reproduce --out runs/repro
    Reproduce(ReproduceArgs),
    /// Train every point of a grid of settings once per seed (the cells of `maca reproduce`:
    /// resumable, --jobs at once) and summarise each point over its seeds: the interquartile
    /// mean of the test failure rate and return of the best and the last policy, with
    /// bootstrap 95 % intervals (OUT/summary.md, summary.json, summary.png).
    ///
    /// Each --grid KEY=V1,V2,... is a setting of `--set` with a list of values; the cells are
    /// every combination of the grids' values, times --seeds. Unknown keys and values of the
    /// wrong type are refused by name before anything runs. Rerunning the same command skips
    /// the finished cells (a killed sweep resumes where it stopped).
    ///
    /// Example (2 x 2 points x 3 seeds = 12 cells of 20 s): maca sweep --grid
    /// 'train.lr_actor=1e-4,3e-4' --grid 'train.batch=32,64' --seeds 0,1,2 --scenario 3u1o
    /// --time-limit 20s --jobs 2 --out sweeps/lr-batch
    Sweep(crate::sweep::SweepArgs),
    /// Show a running learner's training status (over gRPC): progress, losses, rate limiter,
    /// connected workers and their lag.
    ///
    /// Example: maca status --learner http://127.0.0.1:50051 --follow
    Status(crate::status::StatusArgs),
    /// Write what a secured learner needs: a CA, the learner's certificate and key, a client
    /// certificate and key (mutual TLS), and a random run token. Files: ca.pem, learner.pem,
    /// learner.key, client.pem, client.key, token (keys and token readable by the owner only).
    ///
    /// Example: maca certs --out secrets --name learner.example.org; then learner --tls-cert
    /// secrets/learner.pem --tls-key secrets/learner.key --token-file secrets/token, and
    /// rollout-worker --learner https://learner.example.org:50051 --tls-ca secrets/ca.pem
    /// --token-file secrets/token
    Certs(crate::certs::CertsArgs),
    /// Write a trained actor as one standalone safetensors file, for PyTorch, numpy or any
    /// other safetensors reader: l1/l2/out weights and biases in nn.Linear's [out, in] order
    /// (obs -> hidden ReLU -> hidden ReLU -> 1, tanh), with the scenario and the layout in
    /// its metadata. python/examples/torch_actor.py loads it in 20 lines. With --format onnx,
    /// an ONNX model instead (opset 13: Gemm, Relu, Tanh; input obs [batch, obs_dim] float32,
    /// output action [batch, 1]) for onnxruntime or any other ONNX runtime.
    ///
    /// Example: maca export --checkpoint runs/first/best --out actor.safetensors
    ///
    /// Example: maca export --checkpoint runs/first/best --format onnx --out actor.onnx
    Export(crate::export::ExportArgs),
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
    /// The E2Coop planner (APF + PSO, the paper's conventional baseline), full preset; its
    /// energy includes 2 W of communication.
    E2coop,
    /// The E2Coop planner with the light preset (population 10, 5 iterations).
    E2coopLight,
}

/// A baseline planner.
#[derive(Debug, Subcommand)]
pub(crate) enum BaselineCommand {
    /// E2Coop: an artificial potential field around the obstacles and the swarm, the contour
    /// through each UAV, and a particle swarm optimisation of its next circular arc (see
    /// docs/e2coop.md). Its energy includes 2 W of communication per UAV.
    ///
    /// Example: maca baseline e2coop --scenario 3u1o --episodes 10 --preset light
    E2coop(BaselineE2coopArgs),
}

/// Settings of the E2Coop planner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum E2coopPreset {
    /// The paper's PSO: population 200, 100 iterations, obstacle guard d_obs.
    Full,
    /// Population 10, 5 iterations, guard d_obs + 10 m (much faster, much weaker).
    Light,
}

#[derive(Debug, Args)]
pub(crate) struct BaselineE2coopArgs {
    #[command(flatten)]
    pub(crate) run: crate::episodes::SeededEpisodes,
    /// Planner settings.
    #[arg(long, value_enum, default_value_t = E2coopPreset::Full)]
    pub(crate) preset: E2coopPreset,
    #[command(flatten)]
    pub(crate) eas: EasFlags,
    /// Print the eval JSON on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct RolloutArgs {
    /// Scenario name (<N>u<M>o or swarm-N) or path to a TOML scenario file [default: 3u1o, or the
    /// checkpoint's]. A checkpoint can fly any scenario with the same observation layout.
    #[arg(long, env = "MACA_SCENARIO")]
    pub(crate) scenario: Option<String>,
    /// Episode seed: (scenario, seed) fixes the obstacles and every random draw.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Scripted policy that flies the swarm.
    #[arg(long, value_enum, default_value_t = PolicyKind::Straight)]
    pub(crate) policy: PolicyKind,
    /// Fly a trained policy instead: a run directory, its checkpoint/ or best/, or a step-*.
    #[arg(long)]
    pub(crate) checkpoint: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) eas: EasFlags,
    /// Write the trace JSON (every step: UAVs, obstacles, actions, EAS flags) here.
    #[arg(long)]
    pub(crate) trace: Option<PathBuf>,
    /// Print the episode's metrics as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct TrainArgs {
    #[command(flatten)]
    pub(crate) flags: TrainFlags,
    /// Local rollout-worker processes to start. 0 acts in this process (one acting thread,
    /// no network: the fastest on a single small machine); N >= 1 serves the learner over gRPC
    /// (--listen) and starts N `rollout-worker` processes, and remote workers may join.
    #[arg(long, default_value_t = 0, env = "MACA_WORKERS",
          value_parser = clap::value_parser!(u32).range(0..=256))]
    pub(crate) workers: u32,
    /// What carries experience and weights between the learner and the local workers: shm
    /// (iceoryx2 shared memory, same host) or grpc. Status is always over gRPC.
    #[arg(long, value_enum, default_value_t = Transport::Shm, env = "MACA_TRANSPORT")]
    pub(crate) transport: Transport,
    /// Address the learner's gRPC service (workers, `maca status`) listens on (port 0 picks a
    /// free port; it is printed and written to runs/NAME/learner.addr). With --workers 0 the
    /// run serves only when this is given [default: 127.0.0.1:0 with --workers >= 1; no
    /// server with --workers 0].
    #[arg(long, env = "MACA_LISTEN")]
    pub(crate) listen: Option<std::net::SocketAddr>,
    /// Train once per seed, one run after another, into --out/seed-S, then write
    /// --out/summary.md and summary.json: best and last policy per seed (failure and return on
    /// the test seeds 0..99), median and range over seeds (e.g. --seeds 0,1,2).
    #[arg(
        long,
        value_delimiter = ',',
        requires = "out",
        conflicts_with = "resume",
        env = "MACA_SEEDS"
    )]
    pub(crate) seeds: Vec<u64>,
}

#[derive(Debug, Args)]
pub(crate) struct ReproduceArgs {
    /// Scenarios, comma-separated (names <N>u<M>o or TOML files).
    #[arg(long, value_delimiter = ',', default_value = "2u1o,3u1o,4u2o")]
    pub(crate) scenarios: Vec<String>,
    /// Methods, comma-separated: maca, coma, shapley, none (trained with --actor-update), dpg
    /// (MACA trained with the deterministic gradient, `maca train`'s default) and e2coop (the
    /// planner, evaluated only).
    #[arg(
        long,
        value_delimiter = ',',
        value_enum,
        default_value = "maca,coma,shapley,none,dpg,e2coop"
    )]
    pub(crate) methods: Vec<crate::method::Method>,
    /// Training seeds per learned method (0, 1, ...) [default: 3; 1 with --quick].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub(crate) seeds: Option<u32>,
    /// Training wall time per cell, e.g. 5m [default: 5m; 60s with --quick].
    #[arg(long, value_parser = humantime::parse_duration)]
    pub(crate) budget: Option<std::time::Duration>,
    /// Actor update of maca, coma, shapley and none: pg (the paper's score-function update,
    /// where credit assignment matters) or dpg.
    #[arg(long, value_parser = actor_update_parser(), default_value = "pg")]
    pub(crate) actor_update: ActorUpdate,
    /// Test episodes per evaluation (seeds 0..episodes-1; the paper uses 100).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub(crate) episodes: u32,
    /// A smoke test: one seed and 60 s per cell unless --seeds / --budget say otherwise.
    #[arg(long)]
    pub(crate) quick: bool,
    /// Cells run at once. A training cell keeps about one core busy (its acting thread and its
    /// learner), so on a machine with C cores --jobs C finishes ~C times sooner. The budget is
    /// wall time: cells that share the machine get fewer updates each, so compare cells run
    /// with the same --jobs on the same machine (each cell records its updates and how many ran
    /// beside it). Changing --jobs on a resume is allowed.
    #[arg(long, default_value_t = 1, env = "MACA_JOBS", value_parser = clap::value_parser!(u32).range(1..=64))]
    pub(crate) jobs: u32,
    /// A training setting for every learned cell, repeatable: SECTION.KEY=VALUE as in `maca
    /// train --set` (train.lr_critic=1e-3, train.explore.sigma=0.2, scenario.KEY=VALUE),
    /// applied after the method's credit and actor update and recorded in each cell's
    /// config.toml. An unknown key or a value of the wrong type is refused by name before
    /// anything runs; so are train.credit, train.actor_update and train.seed (--methods,
    /// --actor-update and --seeds decide them).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub(crate) set: Vec<String>,
    /// Folder of the reproduction (created; a rerun with the same flags resumes it).
    #[arg(long, default_value = "runs/repro")]
    pub(crate) out: PathBuf,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct EvalArgs {
    /// Checkpoint to evaluate: a run directory (runs/NAME), its checkpoint/ or one step-*.
    #[arg(long, conflicts_with = "policy")]
    pub(crate) checkpoint: Option<PathBuf>,
    /// Scenario name (<N>u<M>o or swarm-N) or TOML file [default: 3u1o, or the checkpoint's]. A
    /// checkpoint can be evaluated on any scenario with the same observation layout.
    #[arg(long)]
    pub(crate) scenario: Option<String>,
    /// Scripted policy to evaluate [default: straight] (instead of --checkpoint).
    #[arg(long, value_enum)]
    pub(crate) policy: Option<PolicyKind>,
    /// Episodes, with seeds first-seed .. first-seed + episodes (the paper uses 100).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub(crate) episodes: u32,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 0)]
    pub(crate) first_seed: u64,
    #[command(flatten)]
    pub(crate) eas: EasFlags,
    /// With a checkpoint of a run with `actor_average`: evaluate the training actor
    /// (`actor.*`) instead of the averaged one the run deploys (docs/training.md "Averaging
    /// the actor"); elsewhere the same actor either way.
    #[arg(long, requires = "checkpoint")]
    pub(crate) training_actor: bool,
    /// Print the eval JSON (docs/model.md) on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Subcommand)]
pub(crate) enum PlotCommand {
    /// Fig. 4-style picture of one episode from a trace JSON: one colour per UAV, obstacles
    /// grey, planned lanes dashed, safeguard circles at the closest approach, and for an
    /// E2Coop trace (`maca rollout --policy e2coop --trace`) the planner's arcs in thin dashes.
    /// With --gif, an animated GIF too: one frame per step (UAVs as triangles along their
    /// heading, their pre-planned positions as rings, obstacles inside their collision radius,
    /// trails so far, rings where EAS replaced an action).
    ///
    /// Example: maca plot trajectory --trace t.json --out t.png --gif t.gif
    Trajectory(PlotTrajectoryArgs),
    /// Training diagnostics of one or more runs (e.g. one per seed), one panel per signal
    /// against env steps: validation failure and return, Q(s0) against the Monte-Carlo return,
    /// TD error, saturated actions, gradient norms, final lateral offset, exploration noise.
    ///
    /// Example: maca plot curves --run runs/3u1o/seed-0 --run runs/3u1o/seed-1 --out curves.png
    Curves(PlotCurvesArgs),
    /// The Fig. 5 tables of a `maca reproduce` folder as one PNG: the cells of its report.md
    /// (median [min, max] over seeds, the paper's value in parentheses). `maca reproduce`
    /// draws it too, as OUT/fig5.png.
    ///
    /// Example: maca plot table --repro runs/repro --out fig5.png
    Table(PlotTableArgs),
}

#[derive(Debug, Args)]
pub(crate) struct PlotTableArgs {
    /// A `maca reproduce --out` folder (or its report.json).
    #[arg(long)]
    pub(crate) repro: PathBuf,
    /// PNG to write [default: REPRO/fig5.png].
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub(crate) struct PlotCurvesArgs {
    /// A `maca train` run directory (holds metrics.csv); repeat for several runs.
    #[arg(long, required = true)]
    pub(crate) run: Vec<PathBuf>,
    /// PNG to write.
    #[arg(long, default_value = "curves.png")]
    pub(crate) out: PathBuf,
}

#[derive(Debug, Args)]
pub(crate) struct PlotTrajectoryArgs {
    /// Trace JSON written by `maca rollout --trace`.
    #[arg(long)]
    pub(crate) trace: PathBuf,
    /// Output PNG (the whole episode in one picture).
    #[arg(long, required_unless_present = "gif")]
    pub(crate) out: Option<PathBuf>,
    /// Output animated GIF: one frame per step of the episode, spawn first.
    #[arg(long)]
    pub(crate) gif: Option<PathBuf>,
    /// Image width and height in pixels: default 900 for the PNG, 480 for the GIF (at most
    /// 2000 for a GIF).
    #[arg(long, value_parser = clap::value_parser!(u32).range(200..=8000))]
    pub(crate) size: Option<u32>,
    /// GIF frames per second (each frame is one step; at the default 10 a 100-step episode
    /// plays in 10 s, the last frame held 2 s longer).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub(crate) fps: u32,
}

#[derive(Debug, Subcommand)]
pub(crate) enum BenchCommand {
    /// Simulator throughput: swarm-steps/s and agent-steps/s on one thread with observations
    /// built every step, for one environment and for the batched pool.
    ///
    /// Build with --release: cargo run --release -p maca-cli -- bench env --scenario 3u1o
    Env(BenchEnvArgs),
    /// Time of one full learner update (critic + actor + targets) with the paper's networks.
    ///
    /// Example: maca bench learner --scenario 3u1o --batch 64 --json
    Learner(BenchLearnerArgs),
    /// Decision latency on the plain-Rust path: actor forward + EAS, per UAV and per swarm step.
    ///
    /// Example: maca bench decision --scenario 3u1o --json
    Decision(BenchDecisionArgs),
    /// End to end: train with `maca train`'s defaults until the periodic evaluation (100
    /// seeded episodes, no EAS) first reaches the target failure rate; prints the wall time and
    /// the learning curve.
    ///
    /// Example: maca bench e2e --scenario 3u1o --json
    E2e(BenchE2eArgs),
    /// Transport: experience ingest (decode + validate, transitions/s, MB/s) and weight
    /// broadcast latency (p50/p99), over gRPC on loopback and over iceoryx2 shared memory.
    ///
    /// Build with --release: cargo run --release -p maca-cli -- bench transport --json
    Transport(BenchTransportArgs),
}

#[derive(Debug, Args)]
pub(crate) struct BenchTransportArgs {
    /// Scenario name (<N>u<M>o or swarm-N) or path to a TOML scenario file.
    #[arg(long, default_value = "3u1o")]
    pub(crate) scenario: String,
    /// Environments per chunk.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub(crate) envs: u32,
    /// Pool steps per chunk.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub(crate) steps: u32,
    /// Seconds per repeat.
    #[arg(long, default_value_t = 2.0)]
    pub(crate) seconds: f64,
    /// Repeats per transport (the median is reported).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub(crate) repeats: u32,
    /// Weight updates timed per transport.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub(crate) broadcasts: u32,
    /// Also measure gRPC over TLS (a throw-away CA and certificate made in memory).
    #[arg(long)]
    pub(crate) tls: bool,
    /// Print JSON on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct BenchE2eArgs {
    /// Scenario name (<N>u<M>o or swarm-N) or path to a TOML scenario file.
    #[arg(long, default_value = "3u1o")]
    pub(crate) scenario: String,
    /// Credit assignment.
    #[arg(long, value_parser = credit_parser(), default_value = "maca")]
    pub(crate) algo: Credit,
    /// Target failure rate.
    #[arg(long, default_value_t = 0.05)]
    pub(crate) target: f64,
    /// Give up after this long.
    #[arg(long, default_value = "10m", value_parser = humantime::parse_duration)]
    pub(crate) time_limit: std::time::Duration,
    /// Master seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Seconds between evaluations.
    #[arg(long, default_value = "10s", value_parser = humantime::parse_duration)]
    pub(crate) eval_every: std::time::Duration,
    /// Keep the run here (default: a temporary directory).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Print JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct BenchLearnerArgs {
    /// Scenario name (<N>u<M>o or swarm-N) or path to a TOML scenario file.
    #[arg(long, default_value = "3u1o")]
    pub(crate) scenario: String,
    /// The training settings timed: the flags and --set of `maca train` (--batch defaults to
    /// 256 here).
    #[command(flatten)]
    pub(crate) train: maca_learner::config::TrainOverrides,
    /// Timed updates (after 5 warm-up ones).
    #[arg(long, default_value_t = 60, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub(crate) updates: u32,
    /// Print JSON on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct BenchDecisionArgs {
    /// Scenario name (<N>u<M>o or swarm-N) or path to a TOML scenario file.
    #[arg(long, default_value = "3u1o")]
    pub(crate) scenario: String,
    /// Checkpoint directory (a run directory or its checkpoint); default: a freshly
    /// initialised actor, which costs the same.
    #[arg(long)]
    pub(crate) checkpoint: Option<PathBuf>,
    /// Episodes to time (seeds 0..episodes).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub(crate) episodes: u32,
    /// Print JSON on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct BenchEnvArgs {
    /// Scenario name (<N>u<M>o or swarm-N) or path to a TOML scenario file.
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
    /// How each step finds what is near each UAV: the simulator's choice (auto: distance
    /// matrices below 40 UAVs, a spatial grid from 40 on), or one of them forced, to compare
    /// their cost (both give the same episodes).
    #[arg(long, value_enum, default_value_t = ProximityArg::Auto)]
    pub(crate) proximity: ProximityArg,
    /// Print JSON on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

/// `--proximity` of `maca bench env`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ProximityArg {
    /// The simulator's default for the scenario's size.
    Auto,
    /// n x n and n x m distance matrices.
    Matrix,
    /// A uniform spatial grid (O(N) per step).
    Grid,
}
