//! The flags of a training run, shared by `maca train` and the `learner` binary: clap reads
//! them (with their `MACA_*` environment variables) and [`TrainFlags::request`] hands the
//! library its [`RunRequest`].

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, ValueEnum};
use maca_learner::config::TrainOverrides;
use maca_learner::run::RunRequest;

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

pub use maca_learner::config::parsers::{
    actor_update as actor_update_parser, backend as backend_parser, credit as credit_parser,
};

/// Flags of a training run (`maca train`, `learner`).
#[derive(Debug, Clone, Args)]
pub struct TrainFlags {
    /// Scenario name (<N>u<M>o or swarm-N) or path to a TOML scenario file [default: 3u1o; with
    /// --resume, the checkpoint's].
    #[arg(long, env = "MACA_SCENARIO")]
    pub scenario: Option<String>,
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
    /// Environments stepped together by each acting loop (in-process, or per local worker).
    #[arg(long, default_value_t = RunRequest::ENVS, env = "MACA_ENVS",
          value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub envs: u32,
    /// The training settings (named flags and --set).
    #[command(flatten)]
    pub train: TrainOverrides,
    /// TOML file with training hyper-parameters: the fields of examples/train.toml, or a run's
    /// own runs/NAME/config.toml (its scenario too, unless --scenario is given). Flags override
    /// the file.
    #[arg(long, env = "MACA_CONFIG")]
    pub config: Option<PathBuf>,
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
            time_limit: self.time_limit,
            steps: self.steps,
            stop_at_failure: self.stop_at_failure,
            out: self.out.clone(),
            resume: self.resume,
            resume_if_any: self.resume_if_any,
            envs: self.envs,
            config: self.config.clone(),
            train: self.train.clone(),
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
            time_limit: req.time_limit,
            steps: req.steps,
            stop_at_failure: req.stop_at_failure,
            out: req.out,
            resume: req.resume,
            resume_if_any: req.resume_if_any,
            envs: req.envs,
            config: req.config,
            train: req.train,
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
        assert_eq!(r.train.credit, Credit::by_name("coma"));
        assert_eq!(r.train.actor_update, Some(ActorUpdate::Pg));
        assert_eq!(r.train.backend, Some(maca_learner::Backend::Candle));
        assert_eq!(r.train.eas, Some(true));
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
        assert_eq!(r.train.update_threads, Some(2));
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

    /// --set is repeatable, reaches the request unchanged and round-trips through it.
    #[test]
    fn set_is_repeatable_and_round_trips() {
        let w = Wrap::try_parse_from([
            "x",
            "--set",
            "train.batch=128",
            "--set",
            "train.explore.sigma=0.2",
            "--batch",
            "32",
        ])
        .unwrap();
        let r = w.flags.request();
        assert_eq!(r.train.set, ["train.batch=128", "train.explore.sigma=0.2"]);
        assert_eq!(r.train.batch, Some(32));
        assert_eq!(TrainFlags::from_request(r.clone(), false).request(), r);
        let cfg = maca_learner::run::build_config(&r, None).unwrap();
        assert_eq!((cfg.batch, cfg.explore.sigma), (128, 0.2));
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
