//! What the driver takes in, is configured with and reports.

use std::fs;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use maca_sim::{EpisodeMetrics, EvalReport};
use serde::Serialize;

use super::{Limits, StopReason};
use crate::core::CoreCounters;
use crate::replay::TransitionChunk;
use crate::trainer::Losses;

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
    /// Stop when the experience channel closes (in-process acting) instead of waiting.
    pub stop_when_disconnected: bool,
    /// The lock on the run folder, held while the driver lives.
    pub run_lock: Option<Arc<fs::File>>,
    /// Episodes of the final test (seeds `0..test_episodes`; 100 as the paper).
    pub test_episodes: usize,
    /// Episodes of each periodic validation (seeds from `VALIDATION_SEED` on), which picks the
    /// kept best policy: more give a choice less by luck and take longer.
    pub eval_episodes: usize,
}

impl DriverOptions {
    /// The stop limits and intervals, for the [`Schedule`].
    pub fn limits(&self) -> Limits {
        Limits {
            eval_every: self.eval_every,
            checkpoint_every: self.checkpoint_every,
            time_limit: self.time_limit,
            steps: self.steps,
        }
    }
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

/// Where the training loop is, as `GetStatus` reports it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum RunState {
    /// No update yet: replay is filling.
    #[default]
    WaitingForData,
    /// Updates are running.
    Training,
    /// The loop ended: final checkpoint and evaluations.
    Stopping,
}

impl RunState {
    /// The words the status RPC carries.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::WaitingForData => "waiting for data",
            Self::Training => "training",
            Self::Stopping => "stopping",
        }
    }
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
    /// Where the loop is.
    pub state: RunState,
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
    pub reason: StopReason,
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
