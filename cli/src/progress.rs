//! How `maca train` shows a run's progress: a bar redrawn in place on a terminal, else a line
//! per validation (into a pipe or a file, or with `--quiet`). The learner library only calls
//! a [`ProgressSink`]; drawing is the front end's.

use std::io::IsTerminal;
use std::time::Duration;

use maca_learner::driver::{EvalProgress, ProgressSink, TickProgress};

/// The sink for a run with these limits: the bar on a terminal unless `quiet`, else lines.
pub(crate) fn for_run(
    quiet: bool,
    time_limit: Option<Duration>,
    steps: Option<u64>,
) -> Box<dyn ProgressSink> {
    if quiet || !std::io::stderr().is_terminal() {
        Box::new(Lines)
    } else {
        Box::new(Bar::new(time_limit, steps))
    }
}

/// A line per validation on stderr: elapsed, ETA, steps, updates, validation and best.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lines;

impl ProgressSink for Lines {
    fn evaluated(&mut self, p: &EvalProgress) {
        let best = p.best.map_or("-".to_owned(), |(f, r)| {
            format!("{:.0} % / {r:+.1}", 100.0 * f)
        });
        eprintln!(
            "[{}] env steps {}, updates {} ({:.0}/s); validation: failure {:.0} %, return {:+.1}; best {best}",
            progress_clock(
                p.elapsed,
                p.time_limit,
                p.steps,
                (p.env_steps, p.steps_at_start)
            ),
            p.env_steps,
            p.updates,
            p.updates_per_s,
            100.0 * p.failure_rate,
            p.mean_return,
        );
    }
}

/// An indicatif bar: seconds towards a time limit, else env steps towards a step limit, else
/// a spinner.
pub(crate) struct Bar {
    bar: indicatif::ProgressBar,
    by_steps: bool,
}

impl Bar {
    fn new(time_limit: Option<Duration>, steps: Option<u64>) -> Self {
        let length = match (time_limit, steps) {
            (Some(t), _) => Some(t.as_secs()),
            (None, s) => s,
        };
        let (bar, template) = match length {
            Some(n) => (
                indicatif::ProgressBar::new(n.max(1)),
                "{elapsed_precise} [{bar:30}] ETA {eta_precise} {msg}",
            ),
            None => (
                indicatif::ProgressBar::new_spinner(),
                "{elapsed_precise} {spinner} (no limit: Ctrl-C stops) {msg}",
            ),
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(template)
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Self {
            bar,
            by_steps: time_limit.is_none() && steps.is_some(),
        }
    }
}

impl ProgressSink for Bar {
    fn tick(&mut self, p: &TickProgress) {
        self.bar.set_position(if self.by_steps {
            p.env_steps
        } else {
            p.elapsed.as_secs()
        });
        let ev = p
            .eval_failure_rate
            .map_or("-".to_owned(), |f| format!("{:.0}%", 100.0 * f));
        self.bar.set_message(format!(
            "steps {} upd {} ({:.0}/s) return {:.1} fail {:.0}% eval fail {ev}",
            p.env_steps,
            p.updates,
            p.updates_per_s,
            p.recent_return,
            100.0 * p.recent_failure_rate
        ));
    }

    fn finished(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// `elapsed / limit, ETA left` for a run that stops at `time_limit` or at `steps` env steps
/// (the ETA of a step budget from the rate since this start: `done` steps of which `at_start`
/// were there before it); only the elapsed time when neither limit is set.
pub(crate) fn progress_clock(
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
}
