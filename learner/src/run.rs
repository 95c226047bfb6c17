//! A training run's request and directory, shared by `maca train` and the `learner` service.
//!
//! [`RunRequest`] is what both front ends' flags say; [`prepare`] resolves it into a
//! [`Prepared`] run: the scenario and [`TrainConfig`] (from the flags, a `--config` TOML, or
//! the checkpoint on `--resume`), `runs/NAME/config.toml` written, and a core restored from
//! the newest valid checkpoint when resuming.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

use maca_policy::{Credit, NetConfig};
use maca_sim::Scenario;
use maca_transport::process::lock_exclusive;
use serde::{Deserialize, Serialize};

use crate::checkpoint;
use crate::config::{TrainConfig, TrainOverrides};
use crate::core::LearnerCore;
use crate::driver::{DriverOptions, FIRST_TRAINING_SEED, Resume, net_config};
use crate::error::LearnerError;

/// What a training run is asked to do: the front ends' flags (`maca train`, `learner`), parsed.
///
/// `None` means "not given": the `--config` file's value, the checkpoint's on a resume, else
/// [`TrainConfig::default()`]. [`RunRequest::default()`] is a run with no flags.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRequest {
    /// Scenario name (`<N>u<M>o`) or path to a TOML scenario file.
    pub scenario: Option<String>,
    /// Stop after this much wall time.
    pub time_limit: Option<Duration>,
    /// Stop after this many environment (swarm) steps.
    pub steps: Option<u64>,
    /// Stop once the validation failure rate is at most this (a fraction in [0, 1]).
    pub stop_at_failure: Option<f64>,
    /// Run directory [default: `runs/SCENARIO-ALGO-UNIXTIME`].
    pub out: Option<PathBuf>,
    /// Continue from the newest checkpoint in `out`.
    pub resume: bool,
    /// Continue when `out` holds a checkpoint, start a new run otherwise.
    pub resume_if_any: bool,
    /// Environments stepped together by each acting loop.
    pub envs: u32,
    /// A `--config` TOML file.
    pub config: Option<PathBuf>,
    /// The training settings given by flag or `--set` (applied over `config`).
    pub train: TrainOverrides,
    /// Time between periodic evaluations.
    pub eval_every: Duration,
    /// Time between checkpoints.
    pub checkpoint_every: Duration,
    /// Episodes of the final test.
    pub test_episodes: u32,
    /// Episodes of each periodic validation.
    pub eval_episodes: u32,
}

impl RunRequest {
    /// Environments per acting loop when not given.
    pub const ENVS: u32 = 16;
    /// Time between evaluations when not given.
    pub const EVAL_EVERY: Duration = Duration::from_secs(15);
    /// Time between checkpoints when not given.
    pub const CHECKPOINT_EVERY: Duration = Duration::from_secs(60);
    /// Final test episodes when not given (the paper's tables use 100).
    pub const TEST_EPISODES: u32 = 100;
    /// Validation episodes when not given.
    pub const EVAL_EPISODES: u32 = 100;
}

impl Default for RunRequest {
    fn default() -> Self {
        RunRequest {
            scenario: None,
            time_limit: None,
            steps: None,
            stop_at_failure: None,
            out: None,
            resume: false,
            resume_if_any: false,
            envs: Self::ENVS,
            config: None,
            train: TrainOverrides::default(),
            eval_every: Self::EVAL_EVERY,
            checkpoint_every: Self::CHECKPOINT_EVERY,
            test_episodes: Self::TEST_EPISODES,
            eval_episodes: Self::EVAL_EPISODES,
        }
    }
}

/// What `config.toml` of a run holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The scenario.
    pub scenario: Scenario,
    /// Hyper-parameters and seeds.
    pub train: TrainConfig,
    /// Environments per acting loop.
    pub envs: u32,
}

/// The run id of a run written to `out` when none is given: the folder's name, then a hash of
/// its canonical path, so that `runs/A/same` and `runs/B/same` get different shared-memory
/// services while a resumed run (same folder) keeps its id.
pub fn default_run_id(out: &std::path::Path) -> String {
    let name = out
        .file_name()
        .map_or("run".to_owned(), |n| n.to_string_lossy().into_owned());
    // Short enough for iceoryx2's service names, and only characters it accepts.
    let name: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .take(40)
        .collect();
    let canonical = fs::canonicalize(out).unwrap_or_else(|_| out.to_path_buf());
    let h = checkpoint::fnv64(canonical.as_os_str().as_encoded_bytes());
    format!("{name}-{:08x}", h >> 32)
}

fn usage(m: impl Into<String>) -> LearnerError {
    LearnerError::Usage(m.into())
}

/// Refuses EAS in training with the `authors` reading: its emergency turns (up to +-90 deg)
/// execute actions outside [-1, 1], which replay, the chunk check and the critic's action
/// input do not hold. The `paper` and `horizon` readings stay inside [-1, 1] and are served.
fn check_eas_reading(cfg: &TrainConfig, scenario: &Scenario) -> Result<(), LearnerError> {
    if cfg.eas_in_training && scenario.eas.reading == maca_sim::scenario::EasReading::Authors {
        return Err(usage(
            "EAS in training (--eas on, eas_in_training) cannot run the `authors` reading \
             (scenario.eas.reading): its +-90 deg emergency turns are actions outside [-1, 1], \
             which replay cannot hold; train with the paper or horizon reading, or without EAS, \
             and evaluate with `maca eval --eas authors`"
                .to_owned(),
        ));
    }
    Ok(())
}

/// Refuses a replay ring that would not fit in the memory this machine has available (it
/// would be killed by the OOM killer hours into the run, once the ring fills).
fn check_replay_memory(cfg: &TrainConfig, n: usize, dim: usize) -> Result<(), LearnerError> {
    let mut need =
        crate::replay::Replay::bytes_per_transition(n, dim) as u64 * cfg.replay_capacity as u64;
    if cfg.experimental.lap_alpha > 0.0 {
        // The priorities' sum tree: two f64 per slot, slots rounded up to a power of two.
        need += 16 * cfg.replay_capacity.next_power_of_two() as u64;
    }
    let Some(avail) = mem_available_bytes() else {
        return Ok(());
    };
    let gib = |b: u64| b as f64 / f64::from(1u32 << 30);
    tracing::debug!(
        "replay ring: {} transitions, {:.2} GiB when full",
        cfg.replay_capacity,
        gib(need)
    );
    if need > avail / 4 * 3 {
        return Err(usage(format!(
            "a replay ring of {} transitions needs {:.1} GiB when full, more than 3/4 of the {:.1} GiB \
             this machine has available: lower --replay-capacity (or replay_capacity in the config)",
            cfg.replay_capacity,
            gib(need),
            gib(avail)
        )));
    }
    Ok(())
}

/// The memory this process may still use: `MemAvailable` from /proc/meminfo, capped by the
/// cgroup's limit (a container's `memory.max`; /proc/meminfo shows the host's), where known.
fn mem_available_bytes() -> Option<u64> {
    let host = fs::read_to_string("/proc/meminfo").ok().and_then(|text| {
        let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
        let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
        kib.checked_mul(1024)
    });
    let cgroup = fs::read_to_string("/sys/fs/cgroup/memory.max")
        .ok()
        .and_then(|t| t.trim().parse::<u64>().ok());
    match (host, cgroup) {
        (Some(h), Some(c)) => Some(h.min(c)),
        (h, c) => h.or(c),
    }
}

/// A `--config` file: the training table alone (examples/train.toml), or a run's
/// `config.toml` (`[train]`, `[scenario]`, `envs`), which also gives the scenario.
pub fn read_config_file(path: &Path) -> Result<(TrainConfig, Option<Scenario>), LearnerError> {
    let text = fs::read_to_string(path).map_err(|e| LearnerError::Io {
        path: path.display().to_string(),
        source: e,
    })?;
    let malformed = |e: toml::de::Error| {
        usage(format!(
            "{}: malformed training config: {e}\n(the fields are those of examples/train.toml, \
             or a run's config.toml as maca train writes it)",
            path.display()
        ))
    };
    let table: toml::Table = toml::from_str(&text).map_err(malformed)?;
    let train = table
        .get("train")
        .and_then(toml::Value::as_table)
        .unwrap_or(&table);
    if crate::config::LEGACY_EXPERIMENTAL_KEYS
        .iter()
        .any(|k| train.contains_key(*k))
    {
        return read_legacy_config(path, table);
    }
    if table.contains_key("train") {
        let run: RunConfig = toml::from_str(&text).map_err(malformed)?;
        run.scenario
            .validate()
            .map_err(|e| usage(format!("{}: [scenario]: {e}", path.display())))?;
        Ok((run.train, Some(run.scenario)))
    } else {
        Ok((toml::from_str(&text).map_err(malformed)?, None))
    }
}

/// A config written before `[experimental]`: its keys are lifted into that table first
/// (through JSON, whose numbers hold every TOML number; the errors then name no line).
fn read_legacy_config(
    path: &Path,
    table: toml::Table,
) -> Result<(TrainConfig, Option<Scenario>), LearnerError> {
    let bad = |e: String| {
        usage(format!(
            "{}: malformed training config: {e}\n(the fields are those of examples/train.toml, \
             or a run's config.toml as maca train writes it)",
            path.display()
        ))
    };
    let mut value = serde_json::to_value(&table).map_err(|e| bad(e.to_string()))?;
    let run = value.get("train").is_some();
    let train = if run {
        value.get_mut("train")
    } else {
        Some(&mut value)
    };
    if let Some(t) = train.and_then(serde_json::Value::as_object_mut) {
        crate::config::lift_legacy_keys(t).map_err(|e| bad(e.to_string()))?;
    }
    if run {
        let run: RunConfig = serde_json::from_value(value).map_err(|e| bad(e.to_string()))?;
        run.scenario
            .validate()
            .map_err(|e| usage(format!("{}: [scenario]: {e}", path.display())))?;
        Ok((run.train, Some(run.scenario)))
    } else {
        Ok((
            serde_json::from_value(value).map_err(|e| bad(e.to_string()))?,
            None,
        ))
    }
}

/// The training configuration: `base` (a checkpoint's or the `--config` file's) or the
/// defaults, with the flags applied on top.
pub fn build_config(
    flags: &RunRequest,
    base: Option<TrainConfig>,
) -> Result<TrainConfig, LearnerError> {
    // TrainConfig's defaults are the measured ones (BENCHMARKS.md, "Training defaults").
    let mut cfg = base.unwrap_or_default();
    flags.train.apply(&mut cfg)?;
    Ok(cfg)
}

/// A run ready to start.
pub struct Prepared {
    /// The core, restored on `--resume`.
    pub core: LearnerCore,
    /// The scenario.
    pub scenario: Scenario,
    /// Hyper-parameters.
    pub cfg: TrainConfig,
    /// Network widths.
    pub net: NetConfig,
    /// Driver options from the flags.
    pub opts: DriverOptions,
    /// Counters to continue from.
    pub resume: Resume,
    /// Seed of the next training episode.
    pub first_seed: u64,
    /// Where the driver reports progress: the log, unless the front end sets its own.
    pub progress: Box<dyn crate::driver::ProgressSink>,
    /// What the user should be told before the run starts (a resume, a skipped damaged
    /// checkpoint): the front end prints or logs them.
    pub notices: Vec<String>,
}

impl std::fmt::Debug for Prepared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Prepared")
            .field("scenario", &self.scenario.name)
            .field("out", &self.opts.out)
            .field("first_seed", &self.first_seed)
            .finish_non_exhaustive()
    }
}

/// Resolves the request into a run: refuses an existing run without `--resume`, and on
/// `--resume` takes scenario and hyper-parameters from the newest valid checkpoint.
pub fn prepare(flags: &RunRequest) -> Result<Prepared, LearnerError> {
    if let Some(f) = flags.stop_at_failure
        && !(0.0..=1.0).contains(&f)
    {
        return Err(usage(format!(
            "--stop-at-failure must be a fraction in [0, 1], got {f}"
        )));
    }
    let scenario_arg = flags
        .scenario
        .as_deref()
        .map(Scenario::resolve)
        .transpose()?;
    let out = flags
        .out
        .clone()
        .unwrap_or_else(|| default_out(scenario_arg.as_ref(), flags.train.credit));
    let resume_flag =
        flags.resume || (flags.resume_if_any && out.join("checkpoint").join("LATEST").is_file());
    // What the front end should tell the user (the library prints nothing).
    let mut notices = Vec::new();
    let resumed = if resume_flag {
        Some(load_resume(&out, scenario_arg.as_ref(), &mut notices)?)
    } else {
        if out.join("checkpoint").join("LATEST").exists() {
            return Err(usage(format!(
                "{} already holds a run: pass --resume to continue it, or another --out",
                out.display()
            )));
        }
        None
    };
    let (scenario, cfg) = resolve_config(flags, resumed.as_ref(), scenario_arg)?;
    let (n, dim) = (scenario.n_uavs, scenario.layout().dim);
    check_replay_memory(&cfg, n, dim)?;
    check_eas_reading(&cfg, &scenario)?;
    // Resolved (or refused) before the run directory is claimed, so nothing is left behind.
    let mirror = crate::core::mirror_of(&cfg, &scenario)?;
    let net = net_config(&cfg, &scenario);
    let run_cfg = RunConfig {
        scenario,
        train: cfg,
        envs: flags.envs,
    };
    let lock = claim_run_dir(&out, &run_cfg)?;
    let RunConfig {
        scenario,
        train: cfg,
        ..
    } = run_cfg;

    let mut core = LearnerCore::new(cfg.clone(), n, dim)?;
    core.set_value_bounds(scenario.value_bounds());
    core.set_observation_layout(&scenario.layout());
    core.set_agent_terms(&scenario);
    core.set_mirror(mirror)?;
    let (resume, first_seed) = match &resumed {
        Some(l) => restore(&mut core, l, &out, &mut notices)?,
        None => (Resume::default(), FIRST_TRAINING_SEED),
    };
    let opts = driver_options(flags, out, lock);
    Ok(Prepared {
        core,
        scenario,
        cfg,
        net,
        opts,
        resume,
        first_seed,
        progress: Box::new(crate::driver::LogProgress),
        notices,
    })
}

/// The driver's options from the request, for a run in `out` held by `lock`.
fn driver_options(flags: &RunRequest, out: PathBuf, lock: fs::File) -> DriverOptions {
    DriverOptions {
        out,
        eval_every: flags.eval_every,
        checkpoint_every: flags.checkpoint_every,
        time_limit: flags.time_limit,
        steps: flags.steps,
        stop_at_failure: flags.stop_at_failure,
        stop_when_disconnected: false,
        run_lock: Some(std::sync::Arc::new(lock)),
        test_episodes: flags.test_episodes as usize,
        eval_episodes: flags.eval_episodes as usize,
    }
}

/// The scenario and configuration of the run: a resumed run takes everything from its
/// checkpoint; a new one from `--config` if given (its scenario too, unless `--scenario`
/// names one), else the defaults; the flags apply on top.
fn resolve_config(
    flags: &RunRequest,
    resumed: Option<&checkpoint::Loaded>,
    scenario_arg: Option<Scenario>,
) -> Result<(Scenario, TrainConfig), LearnerError> {
    let (base, file_scenario) = match (resumed, &flags.config) {
        (Some(l), _) => (Some(l.meta.config.clone()), None),
        (None, Some(path)) => {
            let (cfg, scenario) = read_config_file(path)?;
            (Some(cfg), scenario)
        }
        (None, None) => (None, None),
    };
    let scenario = match (resumed, scenario_arg) {
        (Some(l), _) => l.meta.scenario.clone(),
        (None, Some(s)) => s,
        (None, None) => file_scenario.map_or_else(|| Scenario::named("3u1o"), Ok)?,
    };
    let scenario = with_scenario_sets(flags, resumed.is_some(), scenario)?;
    let mut cfg = build_config(flags, base)?;
    // `auto` is decided here, where the scene is known, and recorded as decided.
    cfg.resolve_for(&scenario)?;
    Ok((scenario, cfg))
}

/// `scenario` with the `--set scenario.KEY=VALUE` entries applied and checked; refused on a
/// resumed run, whose scenario is the checkpoint's.
fn with_scenario_sets(
    flags: &RunRequest,
    resumed: bool,
    mut scenario: Scenario,
) -> Result<Scenario, LearnerError> {
    if !flags.train.sets_section("scenario")? {
        return Ok(scenario);
    }
    if resumed {
        return Err(usage(
            "--set scenario.*: a resumed run keeps the scenario its checkpoint was trained on; \
             start a new run (another --out) to change it"
                .to_owned(),
        ));
    }
    flags.train.apply_scenario(&mut scenario)?;
    scenario
        .validate()
        .map_err(|e| usage(format!("--set scenario.*: {e}")))?;
    Ok(scenario)
}

/// `runs/SCENARIO-ALGO-UNIXTIME` for a run given no `--out`.
fn default_out(scenario: Option<&Scenario>, credit: Option<Credit>) -> PathBuf {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let name = scenario.map_or("3u1o", |s| s.name.as_str());
    let algo = credit.map_or("maca", |c| c.name());
    PathBuf::from("runs").join(format!("{name}-{algo}-{stamp}"))
}

/// The newest valid checkpoint under `out` for `--resume`, refused when `--scenario` names
/// another swarm than it was trained on.
fn load_resume(
    out: &Path,
    scenario_arg: Option<&Scenario>,
    notices: &mut Vec<String>,
) -> Result<checkpoint::Loaded, LearnerError> {
    let l = checkpoint::load_latest(out).map_err(|e| {
        usage(format!(
            "--resume: no usable checkpoint under {}: {e}",
            out.display()
        ))
    })?;
    for s in &l.skipped {
        notices.push(format!("warning: skipped a damaged checkpoint: {s}"));
    }
    if let Some(scenario_arg) = scenario_arg
        && (l.meta.layout != scenario_arg.layout() || l.meta.scenario.n_uavs != scenario_arg.n_uavs)
    {
        return Err(usage(format!(
            "--resume: the checkpoint in {} was trained on '{}' ({} UAVs, observation dim {}), \
             not '{}' ({} UAVs, dim {})",
            l.dir.display(),
            l.meta.scenario.name,
            l.meta.scenario.n_uavs,
            l.meta.layout.dim,
            scenario_arg.name,
            scenario_arg.n_uavs,
            scenario_arg.layout().dim
        )));
    }
    Ok(l)
}

/// Creates `out`, takes its lock (one learner per run folder: a second one, say `--resume`
/// twice, would interleave checkpoints and metrics), removes what interrupted saves left and
/// writes `config.toml`.
fn claim_run_dir(out: &Path, run_cfg: &RunConfig) -> Result<fs::File, LearnerError> {
    let io = |p: &Path| {
        let p = p.display().to_string();
        move |e: std::io::Error| LearnerError::Io { path: p, source: e }
    };
    fs::create_dir_all(out).map_err(io(out))?;
    let lock = lock_exclusive(&out.join(".lock"), "learner").map_err(|e| {
        usage(format!(
            "{} is in use by another learner ({e}): wait for it to stop, or pick another --out",
            out.display()
        ))
    })?;
    // Nobody else writes here now.
    for dir in ["checkpoint", "best"] {
        let n = checkpoint::remove_stale_tmp(&out.join(dir));
        if n > 0 {
            tracing::info!("removed {n} unfinished checkpoint folder(s) under {dir}/");
        }
    }
    let text = toml::to_string(run_cfg).map_err(|e| usage(format!("config.toml: {e}")))?;
    let cfg_path = out.join("config.toml");
    fs::write(&cfg_path, text).map_err(io(&cfg_path))?;
    Ok(lock)
}

/// Restores `core` from the checkpoint `l`: the counters to continue from and the seed of the
/// next training episode.
fn restore(
    core: &mut LearnerCore,
    l: &checkpoint::Loaded,
    out: &Path,
    notices: &mut Vec<String>,
) -> Result<(Resume, u64), LearnerError> {
    core.restore(&l.weights, l.meta.counters)?;
    // best/ keeps the score it was validated with, so the first evaluation after a restart
    // replaces it only when it is better.
    let best = checkpoint::load_latest(&out.join("best"))
        .ok()
        .and_then(|b| b.meta.validation)
        .map(|v| (v.failure_rate, v.mean_return));
    let resume = Resume {
        env_steps: l.meta.env_steps,
        episodes: l.meta.episodes,
        wall_s: l.meta.wall_s,
        best,
    };
    notices.push(format!(
        "resumed from {} (update {}, {} env steps)",
        l.dir.display(),
        l.meta.counters.updates,
        l.meta.env_steps
    ));
    Ok((resume, l.meta.next_env_seed))
}

#[cfg(test)]
mod tests;
