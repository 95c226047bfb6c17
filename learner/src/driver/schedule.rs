//! When the driver stops, evaluates, checkpoints and reports, and which policy it keeps: pure
//! decisions over an injected clock, so every rule is unit-tested without threads or sockets.
//!
//! [`Schedule`] answers "is it time?" for each periodic duty from the [`Clock`]'s reading;
//! [`Record`] follows the validation results (the best policy so far, when the failure target
//! was first met, the worst result after that). The driver's loop asks both and does the I/O.

use std::time::{Duration, Instant};

/// A monotonic reading of elapsed time since some start.
pub trait Clock: Send {
    /// Time since the clock's start.
    fn now(&self) -> Duration;
}

/// Wall-clock time since the clock was made.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock(Instant);

impl MonotonicClock {
    /// A clock that starts now.
    pub fn start() -> Self {
        Self(Instant::now())
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }
}

/// Why a training loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Ctrl-C, SIGTERM, or the caller's stop flag.
    Interrupted,
    /// `--time-limit` elapsed.
    TimeLimit,
    /// `--steps` environment steps reached.
    StepLimit,
    /// Validation failure at or under `--stop-at-failure`.
    TargetReached,
    /// The in-process acting thread stopped (its channel closed).
    ActingStopped,
}

impl StopReason {
    /// The words `maca train` prints.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Interrupted => "interrupted",
            Self::TimeLimit => "time limit",
            Self::StepLimit => "step limit",
            Self::TargetReached => "target failure rate reached",
            Self::ActingStopped => "acting stopped",
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The limits and intervals of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Validation interval, counted from the end of the previous evaluation.
    pub eval_every: Duration,
    /// Checkpoint interval.
    pub checkpoint_every: Duration,
    /// Stop after this much time.
    pub time_limit: Option<Duration>,
    /// Stop after this many environment steps (of the whole run, resumes included).
    pub steps: Option<u64>,
}

impl Limits {
    /// The share of the budget used at `now` with `env_steps` done: the time limit's if one is
    /// set, else the step limit's; `None` without either.
    pub fn progress(&self, now: Duration, env_steps: u64) -> Option<f64> {
        let p = match (self.time_limit, self.steps) {
            (Some(t), _) if !t.is_zero() => now.as_secs_f64() / t.as_secs_f64(),
            (_, Some(n)) if n > 0 => env_steps as f64 / n as f64,
            _ => return None,
        };
        Some(p.clamp(0.0, 1.0))
    }
}

/// The learning-rate factor `lr_anneal_to` asks for at `progress` of the budget: 1 at the
/// start, falling linearly to `to` at the end.
pub(super) fn lr_scale(to: f64, progress: f64) -> f64 {
    1.0 - (1.0 - to) * progress.clamp(0.0, 1.0)
}

/// Interval of the status and progress refresh.
pub const TICK_EVERY: Duration = Duration::from_millis(200);
/// Interval of the updates-per-second window.
pub const RATE_WINDOW: Duration = Duration::from_secs(2);
/// Checkpoint retry interval after a failed write (a full disk), when shorter than the
/// regular one.
pub const RETRY_EVERY: Duration = Duration::from_secs(10);

/// The periodic duties of the loop, each due at a time read off the clock.
#[derive(Debug, Clone)]
pub struct Schedule {
    limits: Limits,
    last_eval: Duration,
    last_checkpoint: Duration,
    last_tick: Duration,
    last_window: Duration,
}

impl Schedule {
    /// A schedule whose intervals all start at `now`.
    pub fn new(limits: Limits, now: Duration) -> Self {
        Self {
            limits,
            last_eval: now,
            last_checkpoint: now,
            last_tick: now,
            last_window: now,
        }
    }

    /// Whether the loop must stop now, and why: the stop flag first, then the time limit,
    /// then the step limit.
    pub fn stop(&self, now: Duration, env_steps: u64, interrupted: bool) -> Option<StopReason> {
        if interrupted {
            Some(StopReason::Interrupted)
        } else if self.limits.time_limit.is_some_and(|t| now >= t) {
            Some(StopReason::TimeLimit)
        } else if self.limits.steps.is_some_and(|s| env_steps >= s) {
            Some(StopReason::StepLimit)
        } else {
            None
        }
    }

    /// Whether a validation is due: `eval_every` after the end of the last one, and only
    /// once there has been an update (before that there is nothing new to evaluate).
    pub fn eval_due(&self, now: Duration, updates: u64) -> bool {
        updates > 0 && now.saturating_sub(self.last_eval) >= self.limits.eval_every
    }

    /// Marks the end of a validation at `now`: the next one is due `eval_every` later, so a
    /// slow evaluation (a debug build, a large swarm) cannot leave no time for training.
    pub fn evaluated(&mut self, now: Duration) {
        self.last_eval = now;
    }

    /// Whether a checkpoint is due, and if so counts the interval from `now`. After a failed
    /// write (`retrying`) it is due every [`RETRY_EVERY`] at most until one succeeds.
    pub fn take_checkpoint(&mut self, now: Duration, retrying: bool) -> bool {
        let every = if retrying {
            self.limits.checkpoint_every.min(RETRY_EVERY)
        } else {
            self.limits.checkpoint_every
        };
        let due = now.saturating_sub(self.last_checkpoint) >= every;
        if due {
            self.last_checkpoint = now;
        }
        due
    }

    /// Whether the status and progress refresh is due (every [`TICK_EVERY`]); counts from
    /// `now` when it is.
    pub fn take_tick(&mut self, now: Duration) -> bool {
        let due = now.saturating_sub(self.last_tick) >= TICK_EVERY;
        if due {
            self.last_tick = now;
        }
        due
    }

    /// The seconds the rate window has covered when it is due (every [`RATE_WINDOW`]), and
    /// restarts it at `now`.
    pub fn take_rate_window(&mut self, now: Duration) -> Option<f64> {
        let dt = now.saturating_sub(self.last_window);
        (dt >= RATE_WINDOW).then(|| {
            self.last_window = now;
            dt.as_secs_f64()
        })
    }
}

/// Whether validation result `(failure, return)` should replace the kept best: a result at or
/// under the failure `target` beats any above it; otherwise the higher return wins. Return
/// already charges a collision (the episode ends and its remaining reward is lost) and also
/// charges leaving the lane, so a policy that is "safe" only because it flees (return -200)
/// does not win, as it did when the best was chosen by failures alone.
pub fn better_policy(new: (f64, f64), best: Option<(f64, f64)>, target: f64) -> bool {
    let Some(best) = best else { return true };
    match (new.0 <= target, best.0 <= target) {
        (true, false) => true,
        (false, true) => false,
        _ => new.1 > best.1,
    }
}

/// What one validation result means for the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Verdict {
    /// It beats the kept best policy: save it under `best/` (then [`Record::kept`]).
    pub better: bool,
    /// It is at or under `--stop-at-failure`: stop.
    pub stop: bool,
}

/// The validation history that matters: the kept best, when the failure target was first met
/// and the worst result after that (a policy that relapses shows there).
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    target: f64,
    stop_at_failure: Option<f64>,
    best: Option<(f64, f64)>,
    first_target_s: Option<f64>,
    worst_after_target: Option<f64>,
}

impl Record {
    /// A record for a run with `--stop-at-failure` `stop_at_failure` (whose value, else 5 %,
    /// is the failure target), continuing from a resumed run's `best`.
    pub fn new(stop_at_failure: Option<f64>, best: Option<(f64, f64)>) -> Self {
        Self {
            target: stop_at_failure.unwrap_or(0.05),
            stop_at_failure,
            best,
            first_target_s: None,
            worst_after_target: None,
        }
    }

    /// The failure target.
    pub fn target(&self) -> f64 {
        self.target
    }

    /// Takes in a validation result `(failure, return)` at run time `wall_s`.
    pub fn observe(&mut self, wall_s: f64, failure: f64, ret: f64) -> Verdict {
        if self.first_target_s.is_some() {
            self.worst_after_target =
                Some(self.worst_after_target.map_or(failure, |w| w.max(failure)));
        } else if failure <= self.target {
            self.first_target_s = Some(wall_s);
            self.worst_after_target = Some(failure);
        }
        Verdict {
            better: better_policy((failure, ret), self.best, self.target),
            stop: self.stop_at_failure.is_some_and(|f| failure <= f),
        }
    }

    /// The result `(failure, return)` was saved as the best policy. Kept apart from
    /// [`Record::observe`] so that a failed save leaves the old best in charge.
    pub fn kept(&mut self, score: (f64, f64)) {
        self.best = Some(score);
    }

    /// The kept best `(failure, return)`.
    pub fn best(&self) -> Option<(f64, f64)> {
        self.best
    }

    /// Run time when validation first met the target.
    pub fn first_target_s(&self) -> Option<f64> {
        self.first_target_s
    }

    /// Highest validation failure from the first result at or under the target on.
    pub fn worst_after_target(&self) -> Option<f64> {
        self.worst_after_target
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: fn(u64) -> Duration = Duration::from_secs;

    fn limits() -> Limits {
        Limits {
            eval_every: S(15),
            checkpoint_every: S(60),
            time_limit: Some(S(300)),
            steps: Some(1000),
        }
    }

    #[test]
    fn progress_follows_the_time_limit_else_the_steps() {
        let l = limits();
        assert_eq!(l.progress(S(75), 999), Some(0.25));
        assert_eq!(l.progress(S(900), 0), Some(1.0));
        let steps_only = Limits {
            time_limit: None,
            ..limits()
        };
        assert_eq!(steps_only.progress(S(75), 250), Some(0.25));
        let none = Limits {
            time_limit: None,
            steps: None,
            ..limits()
        };
        assert_eq!(none.progress(S(75), 250), None);
        assert_eq!(super::lr_scale(0.1, 0.0), 1.0);
        assert!((super::lr_scale(0.1, 0.5) - 0.55).abs() < 1e-12);
        assert!((super::lr_scale(0.1, 2.0) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn the_stop_flag_wins_then_the_time_then_the_steps() {
        let s = Schedule::new(limits(), S(0));
        assert_eq!(s.stop(S(10), 10, false), None);
        assert_eq!(s.stop(S(10), 10, true), Some(StopReason::Interrupted));
        assert_eq!(s.stop(S(300), 5000, true), Some(StopReason::Interrupted));
        assert_eq!(s.stop(S(300), 5000, false), Some(StopReason::TimeLimit));
        assert_eq!(s.stop(S(299), 1000, false), Some(StopReason::StepLimit));
        assert_eq!(s.stop(S(299), 999, false), None);
        let unlimited = Schedule::new(
            Limits {
                time_limit: None,
                steps: None,
                ..limits()
            },
            S(0),
        );
        assert_eq!(unlimited.stop(S(1_000_000), u64::MAX, false), None);
    }

    #[test]
    fn evaluations_wait_for_an_update_and_count_from_the_end_of_the_last() {
        let mut s = Schedule::new(limits(), S(0));
        assert!(!s.eval_due(S(14), 5));
        assert!(!s.eval_due(S(20), 0), "nothing trained yet");
        assert!(s.eval_due(S(15), 1));
        // The evaluation took 40 s: the next is due 15 s after its end, not at 30 s.
        s.evaluated(S(55));
        assert!(!s.eval_due(S(60), 100));
        assert!(s.eval_due(S(70), 100));
        // A clock that reads earlier than the last mark (cannot happen with Instant) is
        // simply not due.
        assert!(!s.eval_due(S(1), 100));
    }

    #[test]
    fn checkpoints_are_due_every_interval_and_retried_sooner_after_a_failure() {
        let mut s = Schedule::new(limits(), S(0));
        assert!(!s.take_checkpoint(S(59), false));
        assert!(s.take_checkpoint(S(60), false));
        assert!(
            !s.take_checkpoint(S(61), false),
            "counted from the last one"
        );
        assert!(!s.take_checkpoint(S(69), true));
        assert!(
            s.take_checkpoint(S(70), true),
            "retried 10 s after a failed write"
        );
        assert!(s.take_checkpoint(S(130), false));
    }

    #[test]
    fn ticks_and_rate_windows_have_fixed_periods() {
        let ms = Duration::from_millis;
        let mut s = Schedule::new(limits(), S(0));
        assert!(!s.take_tick(ms(199)));
        assert!(s.take_tick(ms(200)));
        assert!(!s.take_tick(ms(399)));
        assert!(s.take_tick(ms(450)));
        assert_eq!(s.take_rate_window(ms(1999)), None);
        assert_eq!(s.take_rate_window(ms(2500)), Some(2.5));
        assert_eq!(s.take_rate_window(ms(4000)), None);
        assert_eq!(s.take_rate_window(ms(4500)), Some(2.0));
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

    #[test]
    fn the_record_follows_the_target_and_the_relapses_after_it() {
        let mut r = Record::new(None, None);
        assert_eq!(r.target(), 0.05);
        let v = r.observe(15.0, 0.40, 90.0);
        assert!(v.better && !v.stop);
        r.kept((0.40, 90.0));
        assert_eq!((r.first_target_s(), r.worst_after_target()), (None, None));
        // A worse return above the target is not kept.
        assert!(!r.observe(30.0, 0.30, 80.0).better);
        // First at the target: 45 s, and the worst after it starts there.
        assert!(r.observe(45.0, 0.04, 120.0).better);
        r.kept((0.04, 120.0));
        assert_eq!(r.first_target_s(), Some(45.0));
        assert_eq!(r.worst_after_target(), Some(0.04));
        // A relapse to 19 % is remembered; a later good result does not erase it.
        assert!(!r.observe(60.0, 0.19, 130.0).better);
        r.observe(75.0, 0.01, 125.0);
        assert_eq!(r.first_target_s(), Some(45.0));
        assert_eq!(r.worst_after_target(), Some(0.19));
        assert_eq!(
            r.best(),
            Some((0.04, 120.0)),
            "only kept() changes the best"
        );
    }

    #[test]
    fn a_failed_save_leaves_the_old_best_and_stop_at_failure_stops() {
        // A resumed run keeps its best until a better one is saved.
        let mut r = Record::new(Some(0.10), Some((0.08, 100.0)));
        assert_eq!(r.target(), 0.10);
        let v = r.observe(10.0, 0.09, 110.0);
        assert_eq!(
            v,
            Verdict {
                better: true,
                stop: true
            }
        );
        // The save failed: kept() not called, the old best stays.
        assert_eq!(r.best(), Some((0.08, 100.0)));
        assert!(!r.observe(20.0, 0.11, 200.0).stop);
        assert!(r.observe(30.0, 0.10, 90.0).stop, "at the limit stops");
    }
}
