//! The learner loop around the sans-IO core, shared by every transport.
//!
//! A [`Driver`] takes [`Experience`] from a bounded channel (filled by `maca train`'s in-process
//! acting thread, the gRPC service or the iceoryx2 reader), ingests it under the rate limiter,
//! trains, publishes actor weights through a callback, evaluates the greedy policy on 100
//! validation seeds every `eval_every`, writes `metrics.csv`, keeps the best validated policy
//! under `best/`, checkpoints every `checkpoint_every`, and publishes a [`DriverStatus`] for
//! `GetStatus`. [`Driver::finish`] writes the final checkpoint and `eval.json`. `tb/` holds the
//! same numbers as TensorBoard event files (the `tb` module).

mod files;
mod metrics;
mod progress;
mod schedule;
mod tb;
mod types;
mod validate;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use maca_policy::NetConfig;
use maca_policy::plain::ActorPolicy;
use maca_sim::rollout::evaluate;
use maca_sim::{EvalReport, Scenario};
use serde::Serialize;

pub use self::files::{write_atomically, write_json_atomically};
pub use self::metrics::METRICS_HEADER;
use self::metrics::{MetricsCsv, MetricsRow};
pub use self::progress::{EvalProgress, LogProgress, ProgressSink, TickProgress};
pub use self::schedule::{
    Clock, Limits, MonotonicClock, RATE_WINDOW, RETRY_EVERY, Record, Schedule, StopReason,
    TICK_EVERY, Verdict, better_policy,
};
pub use self::types::{
    DriverOptions, DriverStatus, EpisodeSummary, EvalPoint, Experience, FinalReport, Resume,
    RunState, Summary,
};
pub use self::validate::{
    CheckpointActor, Validation, greedy_eval, load_checkpoint_actor, load_checkpoint_policy,
    validate,
};
use crate::checkpoint::{self, CheckpointMeta};
use crate::config::TrainConfig;
use crate::core::{CoreCounters, Ingest, LearnerCore, PolicySnapshot};
use crate::error::LearnerError;

/// Seeds of the periodic (validation) evaluation: disjoint from the test seeds 0..99 of
/// `eval.json` and `maca eval`, and from the training episodes (which start at 1,000,000), so
/// picking the best policy on them does not select on the test set.
pub const VALIDATION_SEED: u64 = 2_000_000_000;
/// Seed of the first training episode of a fresh run.
pub const FIRST_TRAINING_SEED: u64 = 1_000_000;

/// The network widths of `cfg` for `sc`.
pub fn net_config(cfg: &TrainConfig, sc: &Scenario) -> NetConfig {
    maca_policy::acting::ActingConfig::from(cfg).net_config(sc)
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
    clock: Box<dyn Clock>,
    progress: Box<dyn ProgressSink>,
    /// `tb/`'s event file, opened by [`Driver::run`].
    tb: Option<tb::EventFile>,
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
                state: RunState::WaitingForData,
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
            clock: Box::new(MonotonicClock::start()),
            progress: Box::new(LogProgress),
            tb: None,
        }
    }

    /// Reports progress to `sink` instead of the log.
    #[must_use]
    pub fn with_progress(mut self, sink: Box<dyn ProgressSink>) -> Self {
        self.progress = sink;
        self
    }

    /// Reads time from `clock` instead of the system's monotonic clock.
    #[must_use]
    pub fn with_clock(mut self, clock: Box<dyn Clock>) -> Self {
        self.clock = clock;
        self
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
        checkpoint::save(root, &meta, &self.core.checkpoint_bytes()?)
    }

    fn publish_now(&mut self, snap: &PolicySnapshot) {
        (self.publish)(snap, self.env_steps);
    }

    /// Time since `t0` on the driver's clock.
    fn since(&self, t0: Duration) -> Duration {
        self.clock.now().saturating_sub(t0)
    }

    /// Runs until a stop condition or `stop`; experience comes from `rx`.
    pub fn run(
        &mut self,
        rx: &Receiver<Experience>,
        stop: &AtomicBool,
    ) -> Result<Summary, LearnerError> {
        let t0 = self.clock.now();
        let mut s = Session {
            metrics: MetricsCsv::open(&self.opts.out.join("metrics.csv"))?,
            schedule: Schedule::new(self.opts.limits(), Duration::ZERO),
            record: Record::new(self.opts.stop_at_failure, self.resume_best),
            steps_at_start: self.env_steps,
            window: self.core.counters(),
            recent: Vec::new(),
            pending: None,
            updates_per_s: 0.0,
            transitions_per_s: 0.0,
            latest_eval: None,
            write_trouble: None,
            waited_sample: 0.0,
        };
        self.open_tensorboard();
        // The workers start from the current weights.
        let snap = self.core.snapshot()?;
        self.publish_now(&snap);
        let reason = loop {
            let now = self.since(t0);
            if let Some(r) = s
                .schedule
                .stop(now, self.env_steps, stop.load(Ordering::Relaxed))
            {
                break r;
            }
            if let Some(r) = self.ingest_and_train(rx, &mut s)? {
                break r;
            }
            let now = self.since(t0);
            if let Some(dt) = s.schedule.take_rate_window(now) {
                let c = self.core.counters();
                s.updates_per_s = (c.updates - s.window.updates) as f64 / dt;
                s.transitions_per_s = (c.transitions - s.window.transitions) as f64 / dt;
                s.window = c;
            }
            if s.schedule.eval_due(now, self.core.counters().updates) {
                let verdict = self.evaluate_now(&mut s, now)?;
                // The interval counts from the end of an evaluation.
                s.schedule.evaluated(self.since(t0));
                if verdict.stop {
                    break StopReason::TargetReached;
                }
            }
            if s.schedule.take_checkpoint(now, s.write_trouble.is_some()) {
                self.checkpoint_now(&mut s, now);
            }
            if s.schedule.take_tick(now) {
                self.anneal(now);
                self.refresh_status(&s, now);
            }
        };
        self.progress.finished();
        if let Ok(mut st) = self.status.lock() {
            st.state = RunState::Stopping;
        }
        Ok(Summary {
            elapsed_s: self.since(t0).as_secs_f64(),
            reason,
            first_target_s: s.record.first_target_s(),
            worst_after_target: s.record.worst_after_target(),
        })
    }

    /// `lr_anneal_to`: the learning rates for the share of the budget used at `now`.
    fn anneal(&mut self, now: Duration) {
        let to = self.core.config().lr_anneal_to;
        if to < 1.0
            && let Some(p) = self.opts.limits().progress(now, self.env_steps)
        {
            self.core.set_lr_scale(schedule::lr_scale(to, p));
        }
    }

    /// Takes what arrived (at most one chunk) into replay and trains one update while the
    /// limiter allows; waits up to 20 ms for data when there was nothing to do.
    fn ingest_and_train(
        &mut self,
        rx: &Receiver<Experience>,
        s: &mut Session,
    ) -> Result<Option<StopReason>, LearnerError> {
        let until_stopped = self.opts.stop_when_disconnected;
        if s.pending.is_none() {
            match rx.try_recv() {
                Ok(c) => s.pending = Some(c),
                Err(TryRecvError::Empty) => {}
                Err(TryRecvError::Disconnected) if until_stopped => {
                    return Ok(Some(StopReason::ActingStopped));
                }
                Err(TryRecvError::Disconnected) => {}
            }
        }
        if let Some(e) = s.pending.take() {
            match self.core.ingest(&e.chunk) {
                Ok(Ingest::Accepted) => {
                    self.env_steps += e.chunk.len() as u64;
                    self.episodes += e.episodes.len() as u64;
                    s.recent.extend_from_slice(&e.episodes);
                    if s.recent.len() > RECENT_EPISODES {
                        let cut = s.recent.len() - RECENT_EPISODES;
                        s.recent.drain(..cut);
                    }
                }
                Ok(Ingest::Backpressure) => s.pending = Some(e),
                // The transports validate before sending; a chunk refused here is counted by
                // the core and dropped whole.
                Err(LearnerError::InvalidChunk(m)) => {
                    tracing::warn!(worker = e.chunk.worker_id, "refused a chunk: {m}");
                }
                Err(other) => return Err(other),
            }
        }
        let mut trained = false;
        if let Some((_, snap)) = self.core.train_step()? {
            trained = true;
            if let Some(snap) = snap {
                self.publish_now(&snap);
            }
        }
        if !trained && s.pending.is_none() {
            let t = std::time::Instant::now();
            match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(c) => s.pending = Some(c),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) if until_stopped => {
                    return Ok(Some(StopReason::ActingStopped));
                }
                Err(RecvTimeoutError::Disconnected) => {
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
            s.waited_sample += t.elapsed().as_secs_f64();
        }
        if s.waited_sample > 0.1 {
            self.core.add_wait(0.0, s.waited_sample);
            s.waited_sample = 0.0;
        }
        Ok(None)
    }

    /// The periodic validation: 100 greedy episodes, the best policy kept under `best/`, a
    /// row of `metrics.csv`, the progress sink told.
    fn evaluate_now(&mut self, s: &mut Session, now: Duration) -> Result<Verdict, LearnerError> {
        let wall = self.wall0 + now.as_secs_f64();
        let cfg = self.core.config().clone();
        let v = validate(
            &self.scenario,
            &self.core,
            cfg.credit.name(),
            VALIDATION_SEED,
            self.opts.eval_episodes.max(1),
            cfg.gamma,
        )?;
        let r = &v.report;
        let verdict = s.record.observe(wall, r.failure_rate, r.mean_return);
        // Keep the best policy so far as a full checkpoint under best/ (schedule::Record).
        if verdict.better {
            let score = checkpoint::ValidationScore {
                failure_rate: r.failure_rate,
                mean_return: r.mean_return,
            };
            match self.save_checkpoint_scored(&self.opts.out.join("best"), wall, Some(score)) {
                Ok(_) => s.record.kept((r.failure_rate, r.mean_return)),
                Err(e) => note_trouble(&mut s.write_trouble, "best policy not saved", &e),
            }
        }
        let c = self.core.counters();
        let (train_return, train_failure_rate) = return_and_failure_rate(&s.recent);
        let row = MetricsRow {
            wall_s: wall,
            env_steps: self.env_steps,
            episodes: self.episodes,
            counters: &c,
            train_return,
            train_failure_rate,
            validation: &v,
            losses: &self.core.last_losses(),
            updates_per_s: s.updates_per_s,
            explore_sigma: cfg.explore_std(self.env_steps),
            best: verdict.better,
        };
        let line = row.line();
        if let Err(e) = s.metrics.write(&line) {
            note_trouble(&mut s.write_trouble, "metrics.csv not written", &e);
        }
        if let Some(tb) = &self.tb {
            tb.scalars(self.env_steps, metrics::columns(&line));
        }
        self.progress.evaluated(&EvalProgress {
            elapsed: now,
            wall_s: wall,
            time_limit: self.opts.time_limit,
            steps: self.opts.steps,
            env_steps: self.env_steps,
            steps_at_start: s.steps_at_start,
            updates: c.updates,
            updates_per_s: s.updates_per_s,
            failure_rate: r.failure_rate,
            mean_return: r.mean_return,
            best: s.record.best(),
        });
        s.latest_eval = Some(EvalPoint {
            wall_s: wall,
            updates: c.updates,
            failure_rate: r.failure_rate,
            mean_return: r.mean_return,
            episodes: r.episodes as u32,
            q_s0: v.q_s0,
            mc_return: v.mc_return,
            final_lateral_m: v.final_lateral_m,
        });
        Ok(verdict)
    }

    /// The periodic checkpoint; a failed write (a full disk) pauses checkpoints and shows in
    /// the status while training goes on.
    fn checkpoint_now(&mut self, s: &mut Session, now: Duration) {
        let wall = self.wall0 + now.as_secs_f64();
        match self.save_checkpoint(&self.opts.out.join("checkpoint"), wall) {
            Ok(_) => {
                if let Some(w) = s.write_trouble.take() {
                    tracing::info!("checkpoints written again (after: {w})");
                }
            }
            Err(e) => note_trouble(&mut s.write_trouble, "checkpoints paused", &e),
        }
    }

    /// Updates the status the RPCs read and tells the progress sink.
    fn refresh_status(&mut self, s: &Session, now: Duration) {
        let c = self.core.counters();
        let (ret, fail) = return_and_failure_rate(&s.recent);
        if let Ok(mut st) = self.status.lock() {
            *st = DriverStatus {
                counters: c,
                replay_len: self.core.replay_len() as u64,
                losses: self.core.last_losses(),
                updates_per_s: s.updates_per_s,
                transitions_per_s: s.transitions_per_s,
                env_steps: self.env_steps,
                episodes: self.episodes,
                recent_return: ret,
                recent_failure_rate: fail,
                recent_episodes: s.recent.len() as u32,
                latest_eval: s.latest_eval,
                state: if c.updates > 0 {
                    RunState::Training
                } else {
                    RunState::WaitingForData
                },
                wall_s: self.wall0 + now.as_secs_f64(),
                warning: s.write_trouble.clone().unwrap_or_default(),
            };
        }
        self.progress.tick(&TickProgress {
            elapsed: now,
            env_steps: self.env_steps,
            updates: c.updates,
            updates_per_s: s.updates_per_s,
            recent_return: ret,
            recent_failure_rate: fail,
            eval_failure_rate: s.latest_eval.map(|e| e.failure_rate),
        });
    }

    /// The final checkpoint and the test-seed evaluations (seeds 0..99): the best validated
    /// policy (`best/`, what `eval.json` reports, with and without EAS) and the last one.
    pub fn finish(&self, summary: &Summary) -> Result<FinalReport, LearnerError> {
        let out = &self.opts.out;
        let wall = self.wall0 + summary.elapsed_s;
        self.save_checkpoint(&out.join("checkpoint"), wall)?;
        let name = self.core.config().credit.name();
        let last_actor = self.core.deployed_actor()?;
        let episodes = self.opts.test_episodes.max(1);
        let last = greedy_eval(
            &self.scenario,
            last_actor.clone(),
            name,
            false,
            (0, episodes),
        )?;
        write_json_atomically(&out.join("eval_last.json"), &last)?;
        if self.core.deploys_average() {
            // What averaging bought: the training actor's own last weights beside it.
            let raw = self.core.trainer().plain_actor()?;
            let raw_last = greedy_eval(&self.scenario, raw, name, false, (0, episodes))?;
            write_json_atomically(&out.join("eval_last_training_actor.json"), &raw_last)?;
        }
        let mut best = match load_checkpoint_policy(&out.join("best")) {
            Ok((_, p)) => p,
            Err(_) => ActorPolicy::new(last_actor, name),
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
        let report = FinalReport {
            best_no_eas,
            best_with_eas,
            last,
        };
        if let Some(tb) = &self.tb {
            tb.scalars(self.env_steps, tb::final_scalars(&report));
        }
        Ok(report)
    }

    /// Opens `tb/`'s event file (once per driver) and logs the run's `config.toml` as text.
    fn open_tensorboard(&mut self) {
        if self.tb.is_some() {
            return;
        }
        let tb = tb::EventFile::create(&self.opts.out.join("tb"));
        tracing::debug!("TensorBoard events: {}", tb.path().display());
        if let Ok(config) = std::fs::read_to_string(self.opts.out.join("config.toml")) {
            tb.text(self.env_steps, "config", &tb::code_block(&config));
        }
        self.tb = Some(tb);
    }
}

/// Training episodes the recent return and failure rate are over.
const RECENT_EPISODES: usize = 200;

/// The loop's state during one [`Driver::run`].
struct Session {
    metrics: MetricsCsv,
    schedule: Schedule,
    record: Record,
    steps_at_start: u64,
    /// Counters at the start of the rate window.
    window: CoreCounters,
    recent: Vec<EpisodeSummary>,
    /// A chunk the limiter has not yet let in.
    pending: Option<Experience>,
    updates_per_s: f64,
    transitions_per_s: f64,
    latest_eval: Option<EvalPoint>,
    /// Write failures (a full disk) pause checkpoints and metrics; training goes on.
    write_trouble: Option<String>,
    waited_sample: f64,
}

/// Records a write failure: logged once per kind of trouble, then shown in the status until a
/// checkpoint is written again.
fn note_trouble(slot: &mut Option<String>, what: &str, e: &dyn std::fmt::Display) {
    let msg = format!("{what}: {e} (training goes on; free disk space and it resumes)");
    if slot.as_deref() != Some(msg.as_str()) {
        tracing::warn!("{msg}");
    }
    *slot = Some(msg);
}

/// Mean return and failure rate of the recent training episodes (0 when there are none).
fn return_and_failure_rate(episodes: &[EpisodeSummary]) -> (f64, f64) {
    let count = episodes.len().max(1) as f64;
    let ret = episodes.iter().map(|e| e.episode_return).sum::<f64>() / count;
    let fail = episodes.iter().filter(|e| e.failed).count() as f64 / count;
    (ret, fail)
}

#[cfg(test)]
mod tests;
