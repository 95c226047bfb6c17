//! The learner loop around the sans-IO core, shared by every transport.
//!
//! A [`Driver`] takes [`Experience`] from a bounded channel (filled by `maca train`'s in-process
//! acting thread, the gRPC service or the iceoryx2 reader), ingests it under the rate limiter,
//! trains, publishes actor weights through a callback, evaluates the greedy policy on 100
//! validation seeds every `eval_every`, writes `metrics.csv`, keeps the best validated policy
//! under `best/`, checkpoints every `checkpoint_every`, and publishes a [`DriverStatus`] for
//! `GetStatus`. [`Driver::finish`] writes the final checkpoint and `eval.json`.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use maca_policy::plain::ActorPolicy;
use maca_policy::{NetConfig, PlainActor, weights};
use maca_sim::rollout::{Policy, evaluate};
use maca_sim::{EpisodeMetrics, EvalReport, MacaEnv, Scenario};
use serde::Serialize;

use crate::checkpoint::{self, CheckpointMeta};
use crate::config::TrainConfig;
use crate::core::{CoreCounters, Ingest, LearnerCore, PolicySnapshot};
use crate::error::LearnerError;
use crate::replay::TransitionChunk;
use crate::trainer::{Losses, Trainer};

/// Seeds of the periodic (validation) evaluation: disjoint from the test seeds 0..99 of
/// `eval.json` and `maca eval`, and from the training episodes (which start at 1,000,000), so
/// picking the best policy on them does not select on the test set.
pub const VALIDATION_SEED: u64 = 2_000_000_000;
/// Columns of `metrics.csv`, one row per validation evaluation (docs/training.md says what
/// each means).
pub const METRICS_HEADER: &str = "wall_s,env_steps,episodes,updates,policy_version,train_return,train_failure_rate,eval_failure_rate,eval_return,eval_min_dist_obstacle,critic_loss,actor_loss,q_mean,updates_per_s,inserts_blocked,samples_blocked,eval_mc_return,eval_q_s0,eval_final_lateral_m,eval_saturated,td_abs,critic_grad_norm,actor_grad_norm,batch_saturated,explore_sigma,best";

/// Seed of the first training episode of a fresh run.
pub const FIRST_TRAINING_SEED: u64 = 1_000_000;

/// One finished training episode, as workers report it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    /// Return.
    pub episode_return: f64,
    /// Collision or timeout.
    pub failed: bool,
    /// Steps.
    pub steps: u32,
}

impl From<&EpisodeMetrics> for EpisodeSummary {
    fn from(m: &EpisodeMetrics) -> Self {
        Self {
            episode_return: m.episode_return,
            failed: m.failed(),
            steps: m.length,
        }
    }
}

/// What arrives at the learner: transitions and the episodes they finished.
#[derive(Debug, Clone, Default)]
pub struct Experience {
    /// Validated transitions.
    pub chunk: TransitionChunk,
    /// Episodes that ended within the chunk.
    pub episodes: Vec<EpisodeSummary>,
}

/// The network widths of `cfg` for `sc`.
pub fn net_config(cfg: &TrainConfig, sc: &Scenario) -> NetConfig {
    maca_policy::acting::ActingConfig::from(cfg).net_config(sc)
}

/// A validation evaluation with the diagnostics that say why a policy is where it is.
#[derive(Debug, Clone)]
pub struct Validation {
    /// The Fig. 5 row of the greedy policy (no EAS).
    pub report: EvalReport,
    /// Mean discounted return (the run's gamma, unscaled reward) from the first state.
    pub mc_return: f64,
    /// Mean critic estimate `Q(s0, mu(s0))` of the same first states, in unscaled reward
    /// units: above `mc_return` is over-estimation.
    pub q_s0: f64,
    /// Mean over episodes and UAVs of `|y - y0|` at the episode's end, metres: large means the
    /// policy left its lane (fleeing).
    pub final_lateral_m: f64,
    /// Fraction of greedy actions with |a| > 0.95.
    pub saturated: f64,
}

/// Evaluates the trainer's actor greedily (no EAS) on `episodes` seeded episodes from
/// `first_seed`, with its critic's estimate of each first state.
pub fn validate(
    scenario: &Scenario,
    trainer: &Trainer,
    name: &str,
    first_seed: u64,
    episodes: usize,
    gamma: f64,
) -> Result<Validation, LearnerError> {
    let actor = weights::plain_actor_from_bytes(&trainer.net_config(), &trainer.actor_bytes()?)?;
    let mut policy = ActorPolicy::new(actor, name);
    let mut env = MacaEnv::new(scenario.clone())?;
    let n = env.n_uavs();
    let mut actions = vec![0.0f32; n];
    let (mut first_obs, mut all) = (Vec::new(), Vec::with_capacity(episodes));
    let (mut disc, mut lateral, mut saturated, mut decisions) = (0.0, 0.0, 0u64, 0u64);
    for k in 0..episodes as u64 {
        let seed = first_seed + k;
        first_obs.extend_from_slice(env.reset(seed));
        policy.begin_episode(seed);
        let mut g = 1.0;
        loop {
            policy.act(&env, &mut actions);
            saturated += actions.iter().filter(|a| a.abs() > 0.95).count() as u64;
            decisions += n as u64;
            let step = env.step(&actions)?;
            disc += g * step.reward;
            g *= gamma;
            if step.outcome.is_some() {
                break;
            }
        }
        lateral += env
            .uavs()
            .iter()
            .map(|u| (u.pos.y - u.start.y).abs())
            .sum::<f64>()
            / n.max(1) as f64;
        all.push(env.episode_metrics());
    }
    let count = episodes.max(1) as f64;
    let q = trainer.q_greedy(&first_obs, episodes)?;
    let report = EvalReport::from_episodes(&scenario.name, name, false, n, &all, 0.0, 0);
    Ok(Validation {
        report,
        mc_return: disc / count,
        q_s0: q.iter().map(|&x| f64::from(x)).sum::<f64>() / count,
        final_lateral_m: lateral / count,
        saturated: saturated as f64 / decisions.max(1) as f64,
    })
}

/// Whether validation result `(failure, return)` should replace the kept best: a result at or
/// under the failure `target` beats any above it; otherwise the higher return wins. Return
/// already charges a collision (the episode ends and its remaining reward is lost) and also
/// charges leaving the lane, so a policy that is "safe" only because it flees (return -200)
/// no longer wins, as it did when the best was chosen by failures alone.
pub fn better_policy(new: (f64, f64), best: Option<(f64, f64)>, target: f64) -> bool {
    let Some(best) = best else { return true };
    match (new.0 <= target, best.0 <= target) {
        (true, false) => true,
        (false, true) => false,
        _ => new.1 > best.1,
    }
}

/// Evaluates actor weights greedily on `episodes` seeded episodes from `first_seed`.
pub fn greedy_eval(
    scenario: &Scenario,
    net: &NetConfig,
    actor_bytes: &[u8],
    name: &str,
    eas: bool,
    (first_seed, episodes): (u64, usize),
) -> Result<EvalReport, LearnerError> {
    let actor = weights::plain_actor_from_bytes(net, actor_bytes)?;
    let mut policy = ActorPolicy::new(actor, name);
    Ok(evaluate(scenario, &mut policy, episodes, first_seed, eas)?.0)
}

/// Loads the greedy policy of a checkpoint: `(scenario it was trained on, policy)`.
pub fn load_checkpoint_policy(path: &Path) -> Result<(Scenario, ActorPolicy), LearnerError> {
    let loaded = checkpoint::load_latest(path)?;
    for s in &loaded.skipped {
        tracing::warn!("skipped a damaged checkpoint: {s}");
    }
    let meta = &loaded.meta;
    let net = net_config(&meta.config, &meta.scenario);
    let tensors = weights::from_bytes(&loaded.weights, &candle_core::Device::Cpu)?;
    let actor =
        PlainActor::from_tensors(&net, |name| tensors.get(&format!("actor.{name}")).cloned())
            .map_err(|e| LearnerError::Checkpoint {
                path: loaded.dir.display().to_string(),
                reason: format!("actor weights: {e}"),
            })?;
    Ok((
        meta.scenario.clone(),
        ActorPolicy::new(actor, meta.config.credit.name()),
    ))
}

/// Writes `value` as JSON to a temporary file beside `path`, then renames it into place, so a
/// reader never sees half a file.
pub fn write_json_atomically<T: Serialize>(path: &Path, value: &T) -> Result<(), LearnerError> {
    write_atomically(path, |f| {
        serde_json::to_writer(&mut *f, value).map_err(std::io::Error::other)?;
        f.write_all(b"\n")
    })
}

/// Writes the file `path` through `fill` into a temporary file beside it, synced, then renamed
/// into place: a reader sees the old file or the whole new one, never a part.
pub fn write_atomically(
    path: &Path,
    fill: impl FnOnce(&mut std::io::BufWriter<fs::File>) -> std::io::Result<()>,
) -> Result<(), LearnerError> {
    let io = |e: std::io::Error| LearnerError::Io {
        path: path.display().to_string(),
        source: e,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(io)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(fs::File::create(&tmp)?);
        fill(&mut f)?;
        f.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = fs::remove_file(&tmp);
        io(e)
    })
}

/// How a run shows its progress on stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// A bar redrawn in place, with the ETA (`maca train` on a terminal); a line per
    /// evaluation instead when stderr is not a terminal.
    Bar,
    /// A line per evaluation: elapsed, ETA, steps, updates, validation failure and return
    /// (`maca train --quiet`, or output into a pipe or a file).
    Lines,
    /// Only `tracing` events (info level): services, and commands that draw their own
    /// progress around embedded runs.
    Log,
}

/// `elapsed / limit, ETA left` for a run that stops at `time_limit` or at `steps` env steps
/// (the ETA of a step budget from the rate since this start: `done` steps of which `at_start`
/// were there before it); only the elapsed time when neither limit is set.
pub fn progress_clock(
    elapsed: Duration,
    time_limit: Option<Duration>,
    steps: Option<u64>,
    (done, at_start): (u64, u64),
) -> String {
    let hms = |s: f64| {
        let s = s.max(0.0).round() as u64;
        if s >= 3600 {
            format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
        } else {
            format!("{}:{:02}", s / 60, s % 60)
        }
    };
    let e = elapsed.as_secs_f64();
    let by_time = time_limit.map(|t| t.as_secs_f64() - e);
    let rate = done.saturating_sub(at_start) as f64 / e.max(1e-9);
    let by_steps = steps
        .filter(|_| rate > 0.0)
        .map(|s| s.saturating_sub(done) as f64 / rate);
    let left = match (by_time, by_steps) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    };
    match (time_limit, left) {
        (Some(t), Some(l)) => format!("{} / {}, ETA {}", hms(e), hms(t.as_secs_f64()), hms(l)),
        (None, Some(l)) => format!("{}, ETA {}", hms(e), hms(l)),
        (None, None) if steps.is_some() => format!("{}, ETA -", hms(e)),
        _ => format!("{} (no limit: Ctrl-C stops)", hms(e)),
    }
}

/// When to stop and how often to evaluate and checkpoint.
#[derive(Debug, Clone)]
pub struct DriverOptions {
    /// Run directory (`metrics.csv`, `checkpoint/`, `best/`, `eval*.json`).
    pub out: PathBuf,
    /// Validation interval (counted from the end of the previous evaluation).
    pub eval_every: Duration,
    /// Checkpoint interval.
    pub checkpoint_every: Duration,
    /// Stop after this much wall time.
    pub time_limit: Option<Duration>,
    /// Stop after this many environment steps (of the whole run).
    pub steps: Option<u64>,
    /// Stop once validation failure is at most this.
    pub stop_at_failure: Option<f64>,
    /// How progress is shown.
    pub progress: Progress,
    /// Stop when the experience channel closes (in-process acting) instead of waiting.
    pub stop_when_disconnected: bool,
    /// The lock on the run folder, held while the driver lives.
    pub run_lock: Option<Arc<fs::File>>,
    /// Episodes of the final test (seeds `0..test_episodes`; 100 as the paper).
    pub test_episodes: usize,
}

/// The latest validation evaluation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct EvalPoint {
    /// Run wall time.
    pub wall_s: f64,
    /// Updates when evaluated.
    pub updates: u64,
    /// Failure rate.
    pub failure_rate: f64,
    /// Mean return.
    pub mean_return: f64,
    /// Episodes.
    pub episodes: u32,
    /// Critic estimate `Q(s0, mu(s0))` (unscaled reward units).
    pub q_s0: f64,
    /// Discounted Monte-Carlo return of the same episodes.
    pub mc_return: f64,
    /// Mean final `|y - y0|`, metres.
    pub final_lateral_m: f64,
}

/// What the driver reports for the status RPCs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriverStatus {
    /// Core counters.
    pub counters: CoreCounters,
    /// Transitions in replay.
    pub replay_len: u64,
    /// Losses of the last update.
    pub losses: Losses,
    /// Updates per second (last ~2 s).
    pub updates_per_s: f64,
    /// Transitions ingested per second (last ~2 s).
    pub transitions_per_s: f64,
    /// Environment steps of the run (transitions received, over resumes).
    pub env_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Mean return of the last 200 training episodes.
    pub recent_return: f64,
    /// Failure rate of the last 200 training episodes.
    pub recent_failure_rate: f64,
    /// Episodes those two are over.
    pub recent_episodes: u32,
    /// Latest validation evaluation.
    pub latest_eval: Option<EvalPoint>,
    /// "waiting for data", "training" or "stopping".
    pub state: &'static str,
    /// Run wall time, seconds (over resumes).
    pub wall_s: f64,
    /// What the learner cannot do right now while training goes on (empty when all is well).
    pub warning: String,
}

/// Why the loop ended and when the target was first met.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Seconds this session ran.
    pub elapsed_s: f64,
    /// Why it stopped.
    pub reason: &'static str,
    /// Run wall time when validation first met the target (default 5 %).
    pub first_target_s: Option<f64>,
    /// Highest validation failure rate after the first evaluation at or under the target (the
    /// stability of the curve: a policy that relapses shows here); `None` before the target.
    pub worst_after_target: Option<f64>,
}

/// Test-seed evaluations written at the end of a run.
#[derive(Debug, Clone)]
pub struct FinalReport {
    /// Best validated policy, no EAS (`eval.json`).
    pub best_no_eas: EvalReport,
    /// Best validated policy, with EAS (`eval_eas.json`).
    pub best_with_eas: EvalReport,
    /// Last policy, no EAS (`eval_last.json`).
    pub last: EvalReport,
}

/// Publishes new weights to wherever actors are.
pub type PublishFn = Box<dyn FnMut(&PolicySnapshot, u64) + Send>;

/// The learner loop.
pub struct Driver {
    core: LearnerCore,
    scenario: Scenario,
    net: NetConfig,
    opts: DriverOptions,
    status: Arc<Mutex<DriverStatus>>,
    /// Seed the next episode (or the next worker's block of episodes) starts from.
    next_env_seed: Arc<AtomicU64>,
    publish: PublishFn,
    env_steps: u64,
    episodes: u64,
    wall0: f64,
    resume_best: Option<(f64, f64)>,
}

impl std::fmt::Debug for Driver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Driver")
            .field("scenario", &self.scenario.name)
            .field("env_steps", &self.env_steps)
            .field("out", &self.opts.out)
            .finish_non_exhaustive()
    }
}

/// Where a driver resumes from.
#[derive(Debug, Clone, Copy, Default)]
pub struct Resume {
    /// Environment steps so far.
    pub env_steps: u64,
    /// Episodes so far.
    pub episodes: u64,
    /// Wall time so far.
    pub wall_s: f64,
    /// Validation score `(failure, return)` of the run's `best/` policy, if it has one.
    pub best: Option<(f64, f64)>,
}

impl Driver {
    /// A driver of `core` for `scenario`.
    pub fn new(
        core: LearnerCore,
        scenario: Scenario,
        opts: DriverOptions,
        resume: Resume,
        next_env_seed: Arc<AtomicU64>,
        publish: PublishFn,
    ) -> Self {
        let net = net_config(core.config(), &scenario);
        let counters = core.counters();
        Self {
            core,
            scenario,
            net,
            opts,
            status: Arc::new(Mutex::new(DriverStatus {
                // A resumed run shows its restored counters from the start.
                counters,
                state: "waiting for data",
                env_steps: resume.env_steps,
                episodes: resume.episodes,
                wall_s: resume.wall_s,
                ..DriverStatus::default()
            })),
            next_env_seed,
            publish,
            env_steps: resume.env_steps,
            episodes: resume.episodes,
            wall0: resume.wall_s,
            resume_best: resume.best,
        }
    }

    /// The status the loop keeps up to date.
    pub fn status(&self) -> Arc<Mutex<DriverStatus>> {
        Arc::clone(&self.status)
    }

    /// The core.
    pub fn core(&self) -> &LearnerCore {
        &self.core
    }

    /// The network widths.
    pub fn net(&self) -> &NetConfig {
        &self.net
    }

    /// Environment steps so far.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Writes a checkpoint of the current state under `root`.
    pub fn save_checkpoint(&self, root: &Path, wall_s: f64) -> Result<PathBuf, LearnerError> {
        self.save_checkpoint_scored(root, wall_s, None)
    }

    /// [`Driver::save_checkpoint`] with the validation score of the current weights.
    pub fn save_checkpoint_scored(
        &self,
        root: &Path,
        wall_s: f64,
        validation: Option<checkpoint::ValidationScore>,
    ) -> Result<PathBuf, LearnerError> {
        let meta = CheckpointMeta {
            format: checkpoint::FORMAT,
            scenario: self.scenario.clone(),
            layout: self.scenario.layout(),
            config: self.core.config().clone(),
            counters: self.core.counters(),
            env_steps: self.env_steps,
            episodes: self.episodes,
            next_env_seed: self.next_env_seed.load(Ordering::SeqCst),
            wall_s,
            model_bytes: 0,
            model_fnv64: 0,
            validation,
        };
        checkpoint::save(root, &meta, &self.core.trainer().all_bytes()?)
    }

    fn publish_now(&mut self, snap: &PolicySnapshot) {
        (self.publish)(snap, self.env_steps);
    }

    /// Runs until a stop condition or `stop`; experience comes from `rx`.
    pub fn run(
        &mut self,
        rx: &Receiver<Experience>,
        stop: &AtomicBool,
    ) -> Result<Summary, LearnerError> {
        let start = Instant::now();
        let out = self.opts.out.clone();
        let io = |p: &Path| {
            let p = p.display().to_string();
            move |e: std::io::Error| LearnerError::Io { path: p, source: e }
        };
        let metrics_path = out.join("metrics.csv");
        let fresh = !metrics_path.exists();
        let mut metrics = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&metrics_path)
            .map_err(io(&metrics_path))?;
        if fresh {
            writeln!(metrics, "{}", METRICS_HEADER).map_err(io(&metrics_path))?;
        }
        let progress = match self.opts.progress {
            Progress::Bar if !std::io::IsTerminal::is_terminal(&std::io::stderr()) => {
                Progress::Lines
            }
            p => p,
        };
        // The bar counts seconds towards a time limit, else env steps towards a step limit.
        let steps_at_start = self.env_steps;
        let bar = if progress == Progress::Bar {
            let length = match (self.opts.time_limit, self.opts.steps) {
                (Some(t), _) => Some(t.as_secs()),
                (None, s) => s,
            };
            let (b, template) = match length {
                Some(n) => (
                    indicatif::ProgressBar::new(n.max(1)),
                    "{elapsed_precise} [{bar:30}] ETA {eta_precise} {msg}",
                ),
                None => (
                    indicatif::ProgressBar::new_spinner(),
                    "{elapsed_precise} {spinner} (no limit: Ctrl-C stops) {msg}",
                ),
            };
            b.set_style(
                indicatif::ProgressStyle::with_template(template)
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        } else {
            indicatif::ProgressBar::hidden()
        };
        // The workers start from the current weights.
        let snap = self.core.snapshot()?;
        self.publish_now(&snap);

        let mut recent: Vec<EpisodeSummary> = Vec::new();
        let mut pending: Option<Experience> = None;
        let (mut last_eval, mut last_ck, mut last_tick) =
            (Instant::now(), Instant::now(), Instant::now());
        let mut window = (Instant::now(), self.core.counters());
        let (mut updates_per_s, mut transitions_per_s) = (0.0, 0.0);
        let mut first_target_s = None;
        let mut worst_after_target: Option<f64> = None;
        let mut latest_eval: Option<EvalPoint> = None;
        // A resumed run keeps its best policy unless a better one comes.
        let mut best_so_far: Option<(f64, f64)> = self.resume_best;
        // Write failures (a full disk) pause checkpoints and metrics; training goes on.
        let mut write_trouble: Option<String> = None;
        let mut waited_sample = 0.0;
        let reason = loop {
            if stop.load(Ordering::Relaxed) {
                break "interrupted";
            }
            if self.opts.time_limit.is_some_and(|t| start.elapsed() >= t) {
                break "time limit";
            }
            if self.opts.steps.is_some_and(|s| self.env_steps >= s) {
                break "step limit";
            }
            // Ingest what arrived; train while the limiter allows.
            if pending.is_none() {
                match rx.try_recv() {
                    Ok(c) => pending = Some(c),
                    Err(TryRecvError::Empty) => {}
                    Err(TryRecvError::Disconnected) if self.opts.stop_when_disconnected => {
                        break "acting stopped";
                    }
                    Err(TryRecvError::Disconnected) => {}
                }
            }
            if let Some(e) = pending.take() {
                match self.core.ingest(&e.chunk) {
                    Ok(Ingest::Accepted) => {
                        self.env_steps += e.chunk.len() as u64;
                        self.episodes += e.episodes.len() as u64;
                        recent.extend_from_slice(&e.episodes);
                    }
                    Ok(Ingest::Backpressure) => pending = Some(e),
                    // The transports validate before sending; a chunk refused here is counted
                    // by the core and dropped whole.
                    Err(LearnerError::InvalidChunk(m)) => {
                        tracing::warn!(worker = e.chunk.worker_id, "refused a chunk: {m}");
                    }
                    Err(other) => return Err(other),
                }
            }
            let mut trained = false;
            if let Some((_, snap)) = self.core.train_step()? {
                trained = true;
                if let Some(s) = snap {
                    self.publish_now(&s);
                }
            }
            if !trained && pending.is_none() {
                let t = Instant::now();
                match rx.recv_timeout(Duration::from_millis(20)) {
                    Ok(c) => pending = Some(c),
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) if self.opts.stop_when_disconnected => {
                        break "acting stopped";
                    }
                    Err(RecvTimeoutError::Disconnected) => {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                }
                waited_sample += t.elapsed().as_secs_f64();
            }
            if waited_sample > 0.1 {
                self.core.add_wait(0.0, waited_sample);
                waited_sample = 0.0;
            }
            if recent.len() > 200 {
                let cut = recent.len() - 200;
                recent.drain(..cut);
            }
            if window.0.elapsed() >= Duration::from_secs(2) {
                let c = self.core.counters();
                let dt = window.0.elapsed().as_secs_f64();
                updates_per_s = (c.updates - window.1.updates) as f64 / dt;
                transitions_per_s = (c.transitions - window.1.transitions) as f64 / dt;
                window = (Instant::now(), c);
            }
            let wall = self.wall0 + start.elapsed().as_secs_f64();
            // Evaluate only once there is something to evaluate.
            if last_eval.elapsed() >= self.opts.eval_every && self.core.counters().updates > 0 {
                let cfg = self.core.config().clone();
                let v = validate(
                    &self.scenario,
                    self.core.trainer(),
                    cfg.credit.name(),
                    VALIDATION_SEED,
                    100,
                    cfg.gamma,
                )?;
                let r = &v.report;
                // Keep the best policy so far as a full checkpoint under best/: by return, and
                // any policy at or under the failure target (default 5 %) before any above it.
                let target = self.opts.stop_at_failure.unwrap_or(0.05);
                let better = better_policy((r.failure_rate, r.mean_return), best_so_far, target);
                if better {
                    let score = checkpoint::ValidationScore {
                        failure_rate: r.failure_rate,
                        mean_return: r.mean_return,
                    };
                    match self.save_checkpoint_scored(&out.join("best"), wall, Some(score)) {
                        Ok(_) => best_so_far = Some((r.failure_rate, r.mean_return)),
                        Err(e) => note_trouble(&mut write_trouble, "best policy not saved", &e),
                    }
                }
                let c = self.core.counters();
                let l = self.core.last_losses();
                let (train_ret, train_fail) = return_and_failure_rate(&recent);
                let explore_sigma = cfg.explore_std(self.env_steps);
                let written = writeln!(
                    metrics,
                    "{wall:.2},{},{},{},{},{train_ret:.4},{train_fail:.4},{:.4},{:.4},{:.3},{:.5},{:.5},{:.4},{updates_per_s:.1},{},{},{:.4},{:.4},{:.3},{:.4},{:.5},{:.4},{:.4},{:.4},{explore_sigma:.4},{}",
                    self.env_steps,
                    self.episodes,
                    c.updates,
                    c.policy_version,
                    r.failure_rate,
                    r.mean_return,
                    r.min_dist_obstacle.mean,
                    l.critic,
                    l.actor,
                    l.q_mean,
                    c.limiter.inserts_blocked,
                    c.limiter.samples_blocked,
                    v.mc_return,
                    v.q_s0,
                    v.final_lateral_m,
                    v.saturated,
                    l.td_abs,
                    l.critic_grad_norm,
                    l.actor_grad_norm,
                    l.saturated,
                    u8::from(better),
                )
                .and_then(|()| metrics.flush());
                if let Err(e) = written {
                    note_trouble(&mut write_trouble, "metrics.csv not written", &e);
                }
                if progress == Progress::Lines {
                    let best = best_so_far.map_or("-".to_owned(), |(f, r)| {
                        format!("{:.0} % / {r:+.1}", 100.0 * f)
                    });
                    eprintln!(
                        "[{}] env steps {}, updates {} ({updates_per_s:.0}/s); validation: \
                         failure {:.0} %, return {:+.1}; best {best}",
                        progress_clock(
                            start.elapsed(),
                            self.opts.time_limit,
                            self.opts.steps,
                            (self.env_steps, steps_at_start)
                        ),
                        self.env_steps,
                        c.updates,
                        100.0 * r.failure_rate,
                        r.mean_return,
                    );
                } else if progress == Progress::Log {
                    tracing::info!(
                        wall,
                        updates = c.updates,
                        env_steps = self.env_steps,
                        eval_failure = r.failure_rate,
                        eval_return = r.mean_return,
                        "eval"
                    );
                }
                if first_target_s.is_some() {
                    worst_after_target =
                        Some(worst_after_target.map_or(r.failure_rate, |w| w.max(r.failure_rate)));
                } else if r.failure_rate <= target {
                    first_target_s = Some(wall);
                    worst_after_target = Some(r.failure_rate);
                }
                let hit = self
                    .opts
                    .stop_at_failure
                    .is_some_and(|f| r.failure_rate <= f);
                latest_eval = Some(EvalPoint {
                    wall_s: wall,
                    updates: c.updates,
                    failure_rate: r.failure_rate,
                    mean_return: r.mean_return,
                    episodes: r.episodes as u32,
                    q_s0: v.q_s0,
                    mc_return: v.mc_return,
                    final_lateral_m: v.final_lateral_m,
                });
                // The interval counts from the end of an evaluation, so a slow one (a debug
                // build, a large swarm) cannot leave no time for training.
                last_eval = Instant::now();
                if hit {
                    break "target failure rate reached";
                }
            }
            // After a failed write, retry every 10 s at most until one succeeds.
            let ck_due = if write_trouble.is_some() {
                self.opts.checkpoint_every.min(Duration::from_secs(10))
            } else {
                self.opts.checkpoint_every
            };
            if last_ck.elapsed() >= ck_due {
                last_ck = Instant::now();
                match self.save_checkpoint(&out.join("checkpoint"), wall) {
                    Ok(_) => {
                        if let Some(w) = write_trouble.take() {
                            tracing::info!("checkpoints written again (after: {w})");
                        }
                    }
                    Err(e) => note_trouble(&mut write_trouble, "checkpoints paused", &e),
                }
            }
            if last_tick.elapsed() >= Duration::from_millis(200) {
                last_tick = Instant::now();
                let c = self.core.counters();
                let (ret, fail) = return_and_failure_rate(&recent);
                if let Ok(mut s) = self.status.lock() {
                    *s = DriverStatus {
                        counters: c,
                        replay_len: self.core.replay_len() as u64,
                        losses: self.core.last_losses(),
                        updates_per_s,
                        transitions_per_s,
                        env_steps: self.env_steps,
                        episodes: self.episodes,
                        recent_return: ret,
                        recent_failure_rate: fail,
                        recent_episodes: recent.len() as u32,
                        latest_eval,
                        state: if c.updates > 0 {
                            "training"
                        } else {
                            "waiting for data"
                        },
                        wall_s: wall,
                        warning: write_trouble.clone().unwrap_or_default(),
                    };
                }
                let ev = latest_eval.as_ref().map_or("-".to_owned(), |r| {
                    format!("{:.0}%", 100.0 * r.failure_rate)
                });
                bar.set_position(match (self.opts.time_limit, self.opts.steps) {
                    (None, Some(_)) => self.env_steps,
                    _ => start.elapsed().as_secs(),
                });
                bar.set_message(format!(
                    "steps {} upd {} ({updates_per_s:.0}/s) return {ret:.1} fail {:.0}% eval fail {ev}",
                    self.env_steps,
                    c.updates,
                    100.0 * fail
                ));
            }
        };
        bar.finish_and_clear();
        if let Ok(mut s) = self.status.lock() {
            s.state = "stopping";
        }
        Ok(Summary {
            elapsed_s: start.elapsed().as_secs_f64(),
            reason,
            first_target_s,
            worst_after_target,
        })
    }

    /// The final checkpoint and the test-seed evaluations (seeds 0..99): the best validated
    /// policy (`best/`, what `eval.json` reports, with and without EAS) and the last one.
    pub fn finish(&self, summary: &Summary) -> Result<FinalReport, LearnerError> {
        let out = &self.opts.out;
        let wall = self.wall0 + summary.elapsed_s;
        self.save_checkpoint(&out.join("checkpoint"), wall)?;
        let name = self.core.config().credit.name();
        let last_actor = self.core.trainer().actor_bytes()?;
        let episodes = self.opts.test_episodes.max(1);
        let last = greedy_eval(
            &self.scenario,
            &self.net,
            &last_actor,
            name,
            false,
            (0, episodes),
        )?;
        write_json_atomically(&out.join("eval_last.json"), &last)?;
        let mut best = match load_checkpoint_policy(&out.join("best")) {
            Ok((_, p)) => p,
            Err(_) => ActorPolicy::new(
                weights::plain_actor_from_bytes(&self.net, &last_actor)?,
                name,
            ),
        };
        let best_no_eas = evaluate(&self.scenario, &mut best, episodes, 0, false)?.0;
        let best_with_eas = evaluate(&self.scenario, &mut best, episodes, 0, true)?.0;
        // eval.json is the eval JSON of the best policy, with the last policy's beside it: a
        // run is judged by both.
        #[derive(Serialize)]
        struct BestAndLast<'a> {
            #[serde(flatten)]
            best: &'a EvalReport,
            last: &'a EvalReport,
        }
        write_json_atomically(
            &out.join("eval.json"),
            &BestAndLast {
                best: &best_no_eas,
                last: &last,
            },
        )?;
        write_json_atomically(&out.join("eval_eas.json"), &best_with_eas)?;
        Ok(FinalReport {
            best_no_eas,
            best_with_eas,
            last,
        })
    }
}

/// Mean return and failure rate of the recent training episodes (0 when there are none).
/// Records a write failure: logged once per kind of trouble, then shown in the status until a
/// checkpoint is written again.
fn note_trouble(slot: &mut Option<String>, what: &str, e: &dyn std::fmt::Display) {
    let msg = format!("{what}: {e} (training goes on; free disk space and it resumes)");
    if slot.as_deref() != Some(msg.as_str()) {
        tracing::warn!("{msg}");
    }
    *slot = Some(msg);
}

fn return_and_failure_rate(episodes: &[EpisodeSummary]) -> (f64, f64) {
    let count = episodes.len().max(1) as f64;
    let ret = episodes.iter().map(|e| e.episode_return).sum::<f64>() / count;
    let fail = episodes.iter().filter(|e| e.failed).count() as f64 / count;
    (ret, fail)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_progress_clock_counts_down_the_nearer_limit() {
        let s = Duration::from_secs;
        // 75 s of a 5-minute budget.
        assert_eq!(
            progress_clock(s(75), Some(s(300)), None, (0, 0)),
            "1:15 / 5:00, ETA 3:45"
        );
        // 100k of 300k steps in 50 s (resumed at 0): 200k more at 2k/s.
        assert_eq!(
            progress_clock(s(50), None, Some(300_000), (100_000, 0)),
            "0:50, ETA 1:40"
        );
        // Resumed at 100k: 50k in 50 s is 1k/s, 150k left.
        assert_eq!(
            progress_clock(s(50), None, Some(300_000), (150_000, 100_000)),
            "0:50, ETA 2:30"
        );
        // Both limits: the step budget ends first.
        assert_eq!(
            progress_clock(s(50), Some(s(3600)), Some(300_000), (100_000, 0)),
            "0:50 / 1:00:00, ETA 1:40"
        );
        assert_eq!(
            progress_clock(s(3725), None, None, (5, 0)),
            "1:02:05 (no limit: Ctrl-C stops)"
        );
        // No steps yet: no rate, no ETA from the step budget.
        assert_eq!(progress_clock(s(5), None, Some(10), (0, 0)), "0:05, ETA -");
    }

    #[test]
    fn the_best_policy_is_chosen_by_return_under_the_failure_target() {
        let t = 0.05;
        assert!(better_policy((0.5, 10.0), None, t));
        // Under the target: the higher return, even with more failures.
        assert!(better_policy((0.04, 130.0), Some((0.0, 120.0)), t));
        assert!(!better_policy((0.0, -200.0), Some((0.03, 120.0)), t));
        // Under the target beats above it, whatever the returns.
        assert!(better_policy((0.05, 20.0), Some((0.06, 140.0)), t));
        assert!(!better_policy((0.06, 140.0), Some((0.05, 20.0)), t));
        // Above it: the return decides (a fleeing 8 % policy does not beat a dodging 12 % one).
        assert!(!better_policy((0.08, -100.0), Some((0.12, 110.0)), t));
        assert!(better_policy((0.30, 113.0), Some((0.11, 86.0)), t));
    }
}
