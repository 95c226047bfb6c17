//! The flags of a training run, shared by `maca train` and the `learner` binary: clap reads
//! them (with their `MACA_*` environment variables) and [`TrainFlags::request`] hands the
//! library its [`RunRequest`].

use std::path::PathBuf;
use std::time::Duration;

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::{Args, ValueEnum};
use maca_learner::run::RunRequest;
use maca_learner::{ActorUpdate, Backend};
use maca_policy::Credit;

/// A switch written `on` or `off`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Toggle {
    /// Enabled.
    On,
    /// Disabled.
    Off,
}

impl Toggle {
    /// Whether it is `on`.
    pub fn is_on(self) -> bool {
        self == Toggle::On
    }
}

/// `--algo`: the credit assignment methods, listed with what each does in `--help`.
pub fn credit_parser() -> impl TypedValueParser<Value = Credit> {
    let help = |c: &str| match c {
        "maca" => "MACA's null-agent counterfactual baseline",
        "coma" => {
            "COMA's sampled baseline (K = 10, around the taken action as in the paper; a \
             training config's credit.centre = \"policy_mean\" centres it on the policy)"
        }
        "shapley" => "Shapley values (exact for N <= 6)",
        _ => "no baseline (control)",
    };
    PossibleValuesParser::new(Credit::NAMES.map(|c| PossibleValue::new(c).help(help(c))))
        .try_map(|s| s.parse::<Credit>())
}

/// `--actor-update`: `pg` or `dpg`.
pub fn actor_update_parser() -> impl TypedValueParser<Value = ActorUpdate> {
    PossibleValuesParser::new([
        PossibleValue::new("pg")
            .help("score function with fresh Gaussian joint actions (paper Eq. 3)"),
        PossibleValue::new("dpg").help("deterministic gradient through the critic (TD3/MADDPG)"),
    ])
    .try_map(|s| s.parse::<ActorUpdate>())
}

/// `--backend`: `auto`, `fused` or `candle`.
pub fn backend_parser() -> impl TypedValueParser<Value = Backend> {
    PossibleValuesParser::new(Backend::NAMES).try_map(|s| s.parse::<Backend>())
}

/// Flags of a training run (`maca train`, `learner`).
#[derive(Debug, Clone, Args)]
pub struct TrainFlags {
    /// Scenario name (<N>u<M>o) or path to a TOML scenario file [default: 3u1o; with
    /// --resume, the checkpoint's].
    #[arg(long, env = "MACA_SCENARIO")]
    pub scenario: Option<String>,
    /// Credit assignment [default: maca; with --resume, the checkpoint's].
    #[arg(long, value_parser = credit_parser(), env = "MACA_ALGO")]
    pub algo: Option<Credit>,
    /// Actor update: dpg (deterministic gradient through the critic, TD3/MADDPG) or pg (the
    /// paper's score-function update, where the credit method matters) [default: dpg, chosen
    /// by measurement (BENCHMARKS.md); with --resume, the checkpoint's].
    #[arg(long, value_parser = actor_update_parser(), env = "MACA_ACTOR_UPDATE")]
    pub actor_update: Option<ActorUpdate>,
    /// Stop after this much wall time (e.g. 90s, 5m, 1h). Without --time-limit, --steps or
    /// --stop-at-failure, training runs until Ctrl-C (which still writes the final checkpoint
    /// and test).
    #[arg(long, value_parser = humantime::parse_duration, env = "MACA_TIME_LIMIT")]
    pub time_limit: Option<Duration>,
    /// Stop after this many environment (swarm) steps.
    #[arg(long, env = "MACA_STEPS")]
    pub steps: Option<u64>,
    /// Stop as soon as the periodic validation's failure rate (the share of its episodes
    /// that end in a collision) is at most this, e.g. 0.05. Also the "target failure rate" of
    /// the report [default target: 0.05; no early stop].
    #[arg(long, env = "MACA_STOP_AT_FAILURE")]
    pub stop_at_failure: Option<f64>,
    /// Run directory [default: runs/SCENARIO-ALGO-UNIXTIME].
    #[arg(long, env = "MACA_OUT")]
    pub out: Option<PathBuf>,
    /// Continue from the newest checkpoint in --out (scenario, algorithm and hyper-parameters
    /// come from it).
    #[arg(long, requires = "out", env = "MACA_RESUME")]
    pub resume: bool,
    /// Continue when --out holds a checkpoint, start a new run when it holds none: what a
    /// service restarted by its supervisor (compose, Swarm, Kubernetes) wants.
    #[arg(
        long,
        requires = "out",
        conflicts_with = "resume",
        env = "MACA_RESUME_IF_ANY"
    )]
    pub resume_if_any: bool,
    /// Master seed (networks, sampling, environment seeds); recorded in config.toml
    /// [default: the --config file's or the checkpoint's seed, else 0].
    #[arg(long, env = "MACA_SEED")]
    pub seed: Option<u64>,
    /// Environments stepped together by each acting loop (in-process, or per local worker).
    #[arg(long, default_value_t = RunRequest::ENVS, env = "MACA_ENVS",
          value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub envs: u32,
    /// Filter actions with EAS during training [default: off, chosen by measurement; the final
    /// test runs with and without EAS either way].
    #[arg(long, value_enum, env = "MACA_EAS")]
    pub eas: Option<Toggle>,
    /// TOML file with training hyper-parameters: the fields of examples/train.toml, or a run's
    /// own runs/NAME/config.toml (its scenario too, unless --scenario is given). Flags override
    /// the file.
    #[arg(long, env = "MACA_CONFIG")]
    pub config: Option<PathBuf>,
    /// Transitions sampled per transition inserted (replay ratio) [default: 8].
    #[arg(long, env = "MACA_SAMPLES_PER_INSERT")]
    pub samples_per_insert: Option<f64>,
    /// Transitions per update [default: 64].
    #[arg(long, env = "MACA_BATCH")]
    pub batch: Option<usize>,
    /// Actor learning rate (Adam) [default: 1e-4].
    #[arg(long, env = "MACA_LR_ACTOR")]
    pub lr_actor: Option<f64>,
    /// Critic learning rate (Adam) [default: 3e-4].
    #[arg(long, env = "MACA_LR_CRITIC")]
    pub lr_critic: Option<f64>,
    /// Steps of the return in the critic's TD target (1 = one-step TD; cut at episode ends)
    /// [default: 1].
    #[arg(long, env = "MACA_N_STEP")]
    pub n_step: Option<usize>,
    /// Replay capacity in transitions (FIFO; about 1 KB per transition of 3 UAVs) [default:
    /// 1000000].
    #[arg(long, env = "MACA_REPLAY_CAPACITY")]
    pub replay_capacity: Option<usize>,
    /// Implementation of the updates: auto (fused where it supports the configuration:
    /// critic_arch mlp, and dpg or pg with maca or none credit; candle otherwise), fused or
    /// candle (the same
    /// maths) [default: auto; with --resume, the checkpoint's].
    #[arg(long, value_parser = backend_parser(), env = "MACA_BACKEND")]
    pub backend: Option<Backend>,
    /// Threads of the fused backend's updates: the rows of every matrix product are split
    /// between them (the same bits as one thread); worth it only with a core to spare per
    /// thread beside the acting side, not with several runs sharing the cores [default: 1].
    #[arg(long, env = "MACA_UPDATE_THREADS",
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=64))]
    pub update_threads: Option<usize>,
    /// Seconds between periodic evaluations (--eval-episodes seeded episodes, greedy, no EAS).
    #[arg(long, default_value = "15s", value_parser = humantime::parse_duration,
          env = "MACA_EVAL_EVERY")]
    pub eval_every: Duration,
    /// Seconds between checkpoints.
    #[arg(long, default_value = "60s", value_parser = humantime::parse_duration,
          env = "MACA_CHECKPOINT_EVERY")]
    pub checkpoint_every: Duration,
    /// Episodes of the final test of the best and the last policy (seeds 0..N-1, never
    /// trained or validated on; the paper's tables use 100).
    #[arg(long, default_value_t = RunRequest::TEST_EPISODES, env = "MACA_TEST_EPISODES",
          value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub test_episodes: u32,
    /// Episodes of each periodic validation (seeds 2000000000.., never trained or tested on),
    /// which picks the kept best policy: more make that choice less a matter of luck (100
    /// episodes carry ~3.5 points of binomial noise at 15 % failures) and take longer.
    #[arg(long, default_value_t = RunRequest::EVAL_EPISODES, env = "MACA_EVAL_EPISODES",
          value_parser = clap::value_parser!(u32).range(10..=10_000))]
    pub eval_episodes: u32,
    /// No progress bar: one line per evaluation instead (elapsed, ETA, steps, updates,
    /// validation failure and return), as when stderr is not a terminal.
    #[arg(long, env = "MACA_QUIET")]
    pub quiet: bool,
    /// Print the final eval JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

impl TrainFlags {
    /// What the flags ask the library for (everything but the front end's own `quiet`, `json`).
    pub fn request(&self) -> RunRequest {
        RunRequest {
            scenario: self.scenario.clone(),
            credit: self.algo,
            actor_update: self.actor_update,
            time_limit: self.time_limit,
            steps: self.steps,
            stop_at_failure: self.stop_at_failure,
            out: self.out.clone(),
            resume: self.resume,
            resume_if_any: self.resume_if_any,
            seed: self.seed,
            envs: self.envs,
            eas: self.eas.map(Toggle::is_on),
            config: self.config.clone(),
            samples_per_insert: self.samples_per_insert,
            batch: self.batch,
            lr_actor: self.lr_actor,
            lr_critic: self.lr_critic,
            n_step: self.n_step,
            replay_capacity: self.replay_capacity,
            backend: self.backend,
            update_threads: self.update_threads,
            eval_every: self.eval_every,
            checkpoint_every: self.checkpoint_every,
            test_episodes: self.test_episodes,
            eval_episodes: self.eval_episodes,
        }
    }

    /// The flags of `req`, with a progress bar off or on and no JSON.
    pub fn from_request(req: RunRequest, quiet: bool) -> Self {
        TrainFlags {
            scenario: req.scenario,
            algo: req.credit,
            actor_update: req.actor_update,
            time_limit: req.time_limit,
            steps: req.steps,
            stop_at_failure: req.stop_at_failure,
            out: req.out,
            resume: req.resume,
            resume_if_any: req.resume_if_any,
            seed: req.seed,
            envs: req.envs,
            eas: req.eas.map(|on| if on { Toggle::On } else { Toggle::Off }),
            config: req.config,
            samples_per_insert: req.samples_per_insert,
            batch: req.batch,
            lr_actor: req.lr_actor,
            lr_critic: req.lr_critic,
            n_step: req.n_step,
            replay_capacity: req.replay_capacity,
            backend: req.backend,
            update_threads: req.update_threads,
            eval_every: req.eval_every,
            checkpoint_every: req.checkpoint_every,
            test_episodes: req.test_episodes,
            eval_episodes: req.eval_episodes,
            quiet,
            json: false,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::TrainFlags;
    use clap::{CommandFactory, Parser};
    use maca_learner::run::RunRequest;
    use maca_learner::{ActorUpdate, TrainConfig};
    use maca_policy::Credit;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        flags: TrainFlags,
    }

    /// No flags ask for the library's default run.
    #[test]
    fn no_flags_are_the_default_request() {
        let w = Wrap::try_parse_from(["x"]).unwrap();
        assert_eq!(w.flags.request(), RunRequest::default());
        let back = TrainFlags::from_request(RunRequest::default(), false);
        assert_eq!(back.request(), RunRequest::default());
    }

    /// The enums parse from their names and refuse others with the list.
    #[test]
    fn enum_flags_take_the_libraries_names() {
        let w = Wrap::try_parse_from([
            "x",
            "--algo",
            "coma",
            "--actor-update",
            "pg",
            "--backend",
            "candle",
            "--eas",
            "on",
        ])
        .unwrap();
        let r = w.flags.request();
        assert_eq!(r.credit, Credit::by_name("coma"));
        assert_eq!(r.actor_update, Some(ActorUpdate::Pg));
        assert_eq!(r.backend, Some(maca_learner::Backend::Candle));
        assert_eq!(r.eas, Some(true));
        let err = Wrap::try_parse_from(["x", "--algo", "comma"])
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("maca") && err.contains("shapley"), "{err}");
        let w = Wrap::try_parse_from(["x", "--eval-episodes", "400"]).unwrap();
        assert_eq!(w.flags.request().eval_episodes, 400);
        assert!(Wrap::try_parse_from(["x", "--eval-episodes", "5"]).is_err());
    }

    /// --update-threads takes 1..=64 and reaches the request and back unchanged.
    #[test]
    fn update_threads_are_ranged_and_round_trip() {
        let w = Wrap::try_parse_from(["x", "--update-threads", "2"]).unwrap();
        let r = w.flags.request();
        assert_eq!(r.update_threads, Some(2));
        let back = TrainFlags::from_request(r.clone(), false);
        assert_eq!(back.request(), r);
        for bad in ["0", "65"] {
            let err = Wrap::try_parse_from(["x", "--update-threads", bad])
                .err()
                .unwrap()
                .to_string();
            assert!(
                err.contains("--update-threads") && err.contains("1..=64"),
                "{err}"
            );
        }
    }

    /// The defaults that `--help` names by hand are `TrainConfig::default()`'s.
    #[test]
    fn the_defaults_named_in_help_are_the_real_ones() {
        let d = TrainConfig::default();
        let cmd = Wrap::command();
        let help = |id: &str| {
            cmd.get_arguments()
                .find(|a| a.get_id() == id)
                .and_then(|a| a.get_help())
                .map(|h| h.to_string().replace('\n', " "))
                .unwrap_or_default()
        };
        let want = [
            ("batch", format!("[default: {}]", d.batch)),
            ("lr_actor", format!("[default: {:e}]", d.lr_actor)),
            ("lr_critic", format!("[default: {:e}]", d.lr_critic)),
            (
                "samples_per_insert",
                format!("[default: {}]", d.limiter.samples_per_insert),
            ),
            ("n_step", format!("[default: {}]", d.n_step)),
            ("update_threads", format!("[default: {}]", d.update_threads)),
            (
                "replay_capacity",
                format!("[default: {}]", d.replay_capacity),
            ),
            (
                "eas",
                format!("[default: {}", if d.eas_in_training { "on" } else { "off" }),
            ),
            ("actor_update", format!("[default: {}", d.actor_update)),
        ];
        for (id, text) in want {
            let h = help(id);
            assert!(h.contains(&text), "--{id}: help '{h}' lacks '{text}'");
        }
    }
}
