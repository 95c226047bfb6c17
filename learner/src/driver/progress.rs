//! Where the driver reports progress: a [`ProgressSink`] chosen by the front end. The library
//! only logs ([`LogProgress`]); `maca train` draws its bar or prints its lines (cli/src/progress.rs).

use std::time::Duration;

/// What a validation evaluation showed, for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalProgress {
    /// Time this session has run.
    pub elapsed: Duration,
    /// Run wall time, seconds (over resumes).
    pub wall_s: f64,
    /// The session's time limit.
    pub time_limit: Option<Duration>,
    /// The run's step limit.
    pub steps: Option<u64>,
    /// Environment steps of the run.
    pub env_steps: u64,
    /// Environment steps the session started from (a resumed run's).
    pub steps_at_start: u64,
    /// Updates so far.
    pub updates: u64,
    /// Updates per second over the last window.
    pub updates_per_s: f64,
    /// Validation failure rate.
    pub failure_rate: f64,
    /// Validation mean return.
    pub mean_return: f64,
    /// The kept best `(failure, return)`.
    pub best: Option<(f64, f64)>,
}

/// The running counters, a few times a second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickProgress {
    /// Time this session has run.
    pub elapsed: Duration,
    /// Environment steps of the run.
    pub env_steps: u64,
    /// Updates so far.
    pub updates: u64,
    /// Updates per second over the last window.
    pub updates_per_s: f64,
    /// Mean return of the recent training episodes.
    pub recent_return: f64,
    /// Failure rate of the recent training episodes.
    pub recent_failure_rate: f64,
    /// The latest validation failure rate.
    pub eval_failure_rate: Option<f64>,
}

/// Receives the driver's progress. Every method has a default that does nothing.
pub trait ProgressSink: Send {
    /// After each validation evaluation.
    fn evaluated(&mut self, _p: &EvalProgress) {}
    /// About every 200 ms.
    fn tick(&mut self, _p: &TickProgress) {}
    /// When the training loop ends, before the final evaluations.
    fn finished(&mut self) {}
}

/// Progress as `tracing` events (info level): what services and embedded runs use.
#[derive(Debug, Clone, Copy, Default)]
pub struct LogProgress;

impl ProgressSink for LogProgress {
    fn evaluated(&mut self, p: &EvalProgress) {
        tracing::info!(
            wall = p.wall_s,
            updates = p.updates,
            env_steps = p.env_steps,
            eval_failure = p.failure_rate,
            eval_return = p.mean_return,
            "eval"
        );
    }
}
