//! `maca train --seeds`: one run per seed into `OUT/seed-S`, then a summary over the seeds
//! (`OUT/summary.md` and `OUT/summary.json`).

use std::fs;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Result, anyhow};
use maca_learner::driver::StopReason;

use super::{SeedResult, run_one};
use crate::args::TrainArgs;

/// Median, minimum and maximum.
fn median_range(xs: &[f64]) -> (f64, f64, f64) {
    let s = crate::bench::Spread::of(xs.iter().copied().filter(|x| x.is_finite()).collect());
    (s.median, s.min, s.max)
}

/// `--seeds`: one run per seed into `out/seed-S`, then a summary table.
pub(super) fn run_seeds(args: &TrainArgs, stop: &Arc<AtomicBool>) -> Result<()> {
    let base = args
        .flags
        .out
        .clone()
        .ok_or_else(|| anyhow!("--seeds needs --out (the runs go to OUT/seed-S)"))?;
    let results = run_each_seed(args, &base, stop)?;
    let md = summary_md(&results);
    fs::write(base.join("summary.md"), &md)?;
    maca_learner::driver::write_json_atomically(&base.join("summary.json"), &results)?;
    if args.flags.json {
        println!("{}", serde_json::to_string(&results)?);
    } else {
        println!(
            "\nsummary over seeds ({}):\n{md}",
            base.join("summary.md").display()
        );
    }
    Ok(())
}

/// Trains every seed in turn into `base/seed-S`; an interrupted run ends the series.
fn run_each_seed(args: &TrainArgs, base: &Path, stop: &Arc<AtomicBool>) -> Result<Vec<SeedResult>> {
    let mut results = Vec::new();
    for &seed in &args.seeds {
        let mut flags = args.flags.clone();
        flags.train.seed = Some(seed);
        flags.out = Some(base.join(format!("seed-{seed}")));
        let r = run_one(args, &flags, stop, true)?;
        // A Ctrl-C during the final test lets that seed finish and ends the series too.
        let interrupted = r.reason == StopReason::Interrupted || stop.load(Ordering::SeqCst);
        results.push(r);
        if interrupted {
            eprintln!("interrupted: the summary covers the seeds run so far");
            break;
        }
    }
    Ok(results)
}

/// The summary table: a row per seed, then the median [min, max] over them.
fn summary_md(results: &[SeedResult]) -> String {
    let mut md = String::from(
        "| seed | best: failure % | best: return | best + EAS: failure % | last: failure % | last: return | first at target (s) | worst validation after it % | updates | env steps |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        md.push_str(&seed_row(r));
    }
    md.push_str(&median_row(results));
    md
}

/// One seed's row of the summary table.
fn seed_row(r: &SeedResult) -> String {
    format!(
        "| {} | {:.0} | {:+.1} | {:.0} | {:.0} | {:+.1} | {} | {} | {} | {} |\n",
        r.seed,
        100.0 * r.best_failure_rate,
        r.best_return,
        100.0 * r.best_eas_failure_rate,
        100.0 * r.last_failure_rate,
        r.last_return,
        r.first_target_s
            .map_or("-".to_owned(), |t| format!("{t:.0}")),
        r.worst_after_target
            .map_or("-".to_owned(), |w| format!("{:.0}", 100.0 * w)),
        r.updates,
        r.env_steps
    )
}

/// A median [min, max] cell, in percent when `pct` (a dash without data).
fn range_cell((m, lo, hi): (f64, f64, f64), pct: bool) -> String {
    let k = if pct { 100.0 } else { 1.0 };
    if m.is_finite() {
        format!("{:.1} [{:.1}, {:.1}]", k * m, k * lo, k * hi)
    } else {
        "-".to_owned()
    }
}

/// The table's last row: the median [min, max] over the seeds of every column, and how many
/// seeds reached the target.
fn median_row(results: &[SeedResult]) -> String {
    let col = |f: fn(&SeedResult) -> f64| median_range(&results.iter().map(f).collect::<Vec<_>>());
    let first: Vec<f64> = results
        .iter()
        .map(|r| r.first_target_s.unwrap_or(f64::INFINITY))
        .collect();
    let reached = results
        .iter()
        .filter(|r| r.first_target_s.is_some())
        .count();
    format!(
        "| median [min, max] | {} | {} | {} | {} | {} | {} of {} reached; {} | {} | | |\n",
        range_cell(col(|r| r.best_failure_rate), true),
        range_cell(col(|r| r.best_return), false),
        range_cell(col(|r| r.best_eas_failure_rate), true),
        range_cell(col(|r| r.last_failure_rate), true),
        range_cell(col(|r| r.last_return), false),
        reached,
        results.len(),
        range_cell(median_range(&first), false),
        range_cell(col(|r| r.worst_after_target.unwrap_or(f64::NAN)), true),
    )
}
