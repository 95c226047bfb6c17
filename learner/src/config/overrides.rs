//! [`TrainOverrides`]: the one place a training setting is overridden from outside, by a named
//! flag (`--batch 128`) or by `--set train.batch=128` for any key of the training table.
//!
//! `maca train`, the `learner` binary and `maca bench learner` flatten this struct into their
//! flags (with the `clap` feature), and [`crate::run::RunRequest`] carries it; so adding a
//! setting to [`TrainConfig`] (a field, its default, its check in `validate`) makes it
//! reachable everywhere through `--set` at once, and a named flag is one more field here.
//!
//! Order of precedence, lowest first: the defaults, the `--config` file (or the checkpoint on
//! `--resume`), the named flags, then every `--set` in the order given.

use maca_policy::Credit;
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{ActorUpdate, Backend, TrainConfig};
use crate::error::LearnerError;

/// Overrides of a [`TrainConfig`]; `None` (or no `--set`) leaves a setting as it was.
#[derive(Debug, Clone, Default, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct TrainOverrides {
    /// Credit assignment [default: maca; with --resume, the checkpoint's].
    #[cfg_attr(
        feature = "clap",
        arg(long = "algo", value_parser = parsers::credit(), env = "MACA_ALGO")
    )]
    pub credit: Option<Credit>,
    /// Actor update: dpg (deterministic gradient through the critic, TD3/MADDPG) or pg (the
    /// paper's score-function update, where the credit method matters) [default: dpg, chosen
    /// by measurement (BENCHMARKS.md); with --resume, the checkpoint's].
    #[cfg_attr(
        feature = "clap",
        arg(long, value_parser = parsers::actor_update(), env = "MACA_ACTOR_UPDATE")
    )]
    pub actor_update: Option<ActorUpdate>,
    /// Master seed (networks, sampling, environment seeds); recorded in config.toml
    /// [default: the --config file's or the checkpoint's seed, else 0].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_SEED"))]
    pub seed: Option<u64>,
    /// Filter actions with EAS during training [default: off, chosen by measurement; the final
    /// test runs with and without EAS either way].
    #[cfg_attr(
        feature = "clap",
        arg(long, value_name = "on|off", value_parser = parsers::on_off(), env = "MACA_EAS")
    )]
    pub eas: Option<bool>,
    /// Transitions sampled per transition inserted (replay ratio) [default: 8].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_SAMPLES_PER_INSERT"))]
    pub samples_per_insert: Option<f64>,
    /// Transitions per update [default: 64].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_BATCH"))]
    pub batch: Option<usize>,
    /// Actor learning rate (Adam) [default: 1e-4].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_LR_ACTOR"))]
    pub lr_actor: Option<f64>,
    /// Critic learning rate (Adam) [default: 3e-4].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_LR_CRITIC"))]
    pub lr_critic: Option<f64>,
    /// Steps of the return in the critic's TD target (1 = one-step TD; cut at episode ends)
    /// [default: 1].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_N_STEP"))]
    pub n_step: Option<usize>,
    /// Replay capacity in transitions (FIFO; about 1 KB per transition of 3 UAVs) [default:
    /// 1000000].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_REPLAY_CAPACITY"))]
    pub replay_capacity: Option<usize>,
    /// Implementation of the updates: auto (fused where it supports the configuration:
    /// critic_arch mlp, and dpg or pg with maca or none credit; candle otherwise), fused or
    /// candle (the same maths) [default: auto; with --resume, the checkpoint's].
    #[cfg_attr(
        feature = "clap",
        arg(long, value_parser = parsers::backend(), env = "MACA_BACKEND")
    )]
    pub backend: Option<Backend>,
    /// Threads of the fused backend's updates: the rows of every matrix product are split
    /// between them (the same bits as one thread); worth it only with a core to spare per
    /// thread beside the acting side, not with several runs sharing the cores [default: 1].
    #[cfg_attr(
        feature = "clap",
        arg(long, env = "MACA_UPDATE_THREADS",
            value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=64))
    )]
    pub update_threads: Option<usize>,
    /// The dpg actor's action search: 0 = off (the textbook update), else 2..=33 actions
    /// spread over [-1, 1] rated by the critic [default: 5; the fused backend's dpg update].
    #[cfg_attr(feature = "clap", arg(long, env = "MACA_ACTOR_SEARCH"))]
    pub actor_search: Option<usize>,
    /// Any setting by its key, repeatable, applied after the named flags in the order given:
    /// train.KEY=VALUE for the training table (every key of examples/train.toml, nested keys
    /// with dots: train.explore.sigma=0.2, train.experimental.lap_alpha=0.4,
    /// train.credit=coma), scenario.KEY=VALUE for the scenario (new runs only). VALUE is
    /// read as TOML (1e-4, true, "text"); a bare word is a string. An unknown key or a
    /// value of the wrong type is refused by name. MACA_SET takes several, separated by ';'.
    #[cfg_attr(
        feature = "clap",
        arg(
            long = "set",
            value_name = "SECTION.KEY=VALUE",
            env = "MACA_SET",
            value_delimiter = ';'
        )
    )]
    pub set: Vec<String>,
}

/// One `--set` entry, parsed: `section.path.to.key = value`.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting {
    /// The table it applies to: `train` or `scenario`.
    pub section: String,
    /// The keys below the section.
    pub path: Vec<String>,
    /// The value, as TOML read it (a bare word is a string).
    pub value: toml::Value,
    /// The entry as written, for errors.
    pub raw: String,
}

/// The sections `--set` knows.
pub const SECTIONS: [&str; 2] = ["train", "scenario"];

impl Setting {
    /// Parses `section.key[.key...]=value`.
    pub fn parse(raw: &str) -> Result<Self, LearnerError> {
        let usage = |why: String| LearnerError::Usage(format!("--set {raw}: {why}"));
        let (key, value) = raw
            .split_once('=')
            .ok_or_else(|| usage("expected SECTION.KEY=VALUE, e.g. train.batch=128".to_owned()))?;
        let mut parts: Vec<String> = key.trim().split('.').map(str::to_owned).collect();
        if parts.len() < 2 || parts.iter().any(String::is_empty) {
            return Err(usage(format!(
                "'{}' is not SECTION.KEY (the sections are {})",
                key.trim(),
                SECTIONS.join(" and ")
            )));
        }
        let section = parts.remove(0);
        if !SECTIONS.contains(&section.as_str()) {
            return Err(usage(format!(
                "unknown section '{section}': the sections are {}",
                SECTIONS.join(" and ")
            )));
        }
        let value = value.trim();
        let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_owned()));
        Ok(Self {
            section,
            path: parts,
            value,
            raw: raw.to_owned(),
        })
    }

    /// Applies this setting to `target`, the value of its section: the key must exist there,
    /// and the result must read back as a `T` (else an error naming the key; `target` is
    /// unchanged).
    pub fn apply_to<T: Serialize + DeserializeOwned>(
        &self,
        target: &mut T,
    ) -> Result<(), LearnerError> {
        let usage = |why: String| LearnerError::Usage(format!("--set {}: {why}", self.raw));
        let mut tree = serde_json::to_value(&*target).map_err(|e| usage(e.to_string()))?;
        let new = self.json_value()?;
        let mut at = &mut tree;
        let mut walked = self.section.clone();
        // A last key the serialised value leaves out (a field written only when it differs
        // from its default, e.g. `scenario.sensing.ego_position`) is added, and the typed
        // read decides: every settings struct denies unknown fields, so a typo still fails,
        // with the keys the table does hold.
        let mut added: Option<(String, Vec<String>)> = None;
        for (depth, key) in self.path.iter().enumerate() {
            let table = at.as_object_mut().ok_or_else(|| {
                usage(format!(
                    "{walked} is a value, not a table: it has no key '{key}'"
                ))
            })?;
            let known: Vec<String> = table.keys().cloned().collect();
            if !table.contains_key(key) {
                if depth + 1 < self.path.len() {
                    return Err(usage(format!(
                        "unknown key '{key}' in {walked}; its keys are: {}",
                        known.join(", ")
                    )));
                }
                added = Some((walked.clone(), known));
                table.insert(key.clone(), serde_json::Value::Null);
            }
            at = table
                .get_mut(key)
                .ok_or_else(|| usage(format!("no key '{key}' in {walked}")))?;
            walked = format!("{walked}.{key}");
        }
        *at = new;
        *target = serde_json::from_value(tree).map_err(|e| match &added {
            Some((table, known)) => usage(format!(
                "unknown key '{}' in {table}; its keys are: {} ({e})",
                self.path.last().map_or("", String::as_str),
                known.join(", ")
            )),
            None => usage(format!("{e} (the key is {walked})")),
        })?;
        Ok(())
    }

    /// The value as JSON; `train.credit` also takes a method's name (`coma` gets its
    /// defaults), as `--algo` does.
    fn json_value(&self) -> Result<serde_json::Value, LearnerError> {
        let usage = |why: String| LearnerError::Usage(format!("--set {}: {why}", self.raw));
        if self.section == "train"
            && self.path == ["credit"]
            && let toml::Value::String(name) = &self.value
        {
            let credit: Credit = name.parse().map_err(|e: String| usage(e))?;
            return serde_json::to_value(credit).map_err(|e| usage(e.to_string()));
        }
        serde_json::to_value(&self.value).map_err(|e| usage(e.to_string()))
    }
}

impl TrainOverrides {
    /// Every `--set` entry, parsed (the first malformed one is the error).
    pub fn settings(&self) -> Result<Vec<Setting>, LearnerError> {
        self.set.iter().map(|s| Setting::parse(s)).collect()
    }

    /// Whether any `--set` entry is of `section`.
    pub fn sets_section(&self, section: &str) -> Result<bool, LearnerError> {
        Ok(self.settings()?.iter().any(|s| s.section == section))
    }

    /// Applies the named overrides, then the `train.` entries of `--set`, to `cfg`, then
    /// checks the result. On an error `cfg` may hold a part of the overrides: callers build
    /// from a copy.
    pub fn apply(&self, cfg: &mut TrainConfig) -> Result<(), LearnerError> {
        let settings = self.settings()?;
        macro_rules! set {
            ($($field:ident => $($dst:ident).+),* $(,)?) => {
                $(if let Some(v) = self.$field { cfg.$($dst).+ = v; })*
            };
        }
        set!(
            credit => credit,
            actor_update => actor_update,
            seed => seed,
            eas => eas_in_training,
            samples_per_insert => limiter.samples_per_insert,
            batch => batch,
            lr_actor => lr_actor,
            lr_critic => lr_critic,
            n_step => n_step,
            replay_capacity => replay_capacity,
            backend => backend,
            update_threads => update_threads,
            actor_search => actor_search,
        );
        for s in settings.iter().filter(|s| s.section == "train") {
            s.apply_to(cfg)?;
        }
        cfg.validate()
    }

    /// Applies the `scenario.` entries of `--set` to `scenario` (`T` is the scenario type;
    /// the caller validates the result).
    pub fn apply_scenario<T: Serialize + DeserializeOwned>(
        &self,
        scenario: &mut T,
    ) -> Result<(), LearnerError> {
        for s in self.settings()?.iter().filter(|s| s.section == "scenario") {
            s.apply_to(scenario)?;
        }
        Ok(())
    }
}

/// The value parsers of the flags above, for the front ends' other commands too.
#[cfg(feature = "clap")]
pub mod parsers {
    use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
    use maca_policy::Credit;

    use super::{ActorUpdate, Backend};

    /// `--algo`: the credit assignment methods, listed with what each does in `--help`.
    pub fn credit() -> impl TypedValueParser<Value = Credit> {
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
    pub fn actor_update() -> impl TypedValueParser<Value = ActorUpdate> {
        PossibleValuesParser::new([
            PossibleValue::new("pg")
                .help("score function with fresh Gaussian joint actions (paper Eq. 3)"),
            PossibleValue::new("dpg")
                .help("deterministic gradient through the critic (TD3/MADDPG)"),
        ])
        .try_map(|s| s.parse::<ActorUpdate>())
    }

    /// `--backend`: `auto`, `fused` or `candle`.
    pub fn backend() -> impl TypedValueParser<Value = Backend> {
        PossibleValuesParser::new(Backend::NAMES).try_map(|s| s.parse::<Backend>())
    }

    /// A switch written `on` or `off`.
    pub fn on_off() -> impl TypedValueParser<Value = bool> {
        PossibleValuesParser::new(["on", "off"]).map(|s| s == "on")
    }
}
