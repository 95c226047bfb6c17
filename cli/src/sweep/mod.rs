//! `maca sweep`: every point of a grid of training settings, once per seed, on the cell
//! runner of `maca reproduce`, then a summary per point over its seeds.
//!
//! Each `--grid SECTION.KEY=V1,V2,...` is a `--set` with several values; the points are the
//! Cartesian product of the grids, and each point is trained once per `--seeds` seed into
//! `OUT/NN_POINT/seed-S` (an ordinary run folder whose `config.toml` records the point's
//! settings). Every cell writes `cell.json` when it is done, and a rerun of the same command
//! skips those (`OUT/sweep.json` holds the settings; other settings in the same `--out` are
//! refused). At the end, `OUT/summary.md` (printed), `summary.json` and `summary.png`
//! (`summary`).

mod grid;
mod summary;

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use maca_learner::ActorUpdate;
use maca_policy::Credit;
use serde::{Deserialize, Serialize};

use self::grid::{Axis, Point};
use crate::method::Method;
use crate::reproduce::Cell;
use crate::reproduce::cells::TrainCell;

/// The flags of `maca sweep`.
#[derive(Debug, Args)]
pub(crate) struct SweepArgs {
    /// A setting and its values, repeatable: SECTION.KEY=V1,V2,... with the keys of `maca train
    /// --set` (train.lr_actor=1e-4,3e-4; train.explore.sigma=0.1,0.2; scenario.KEY=...). Each
    /// value is read as TOML; commas inside [ ] or quotes do not split. The points are every
    /// combination of the grids' values.
    #[arg(long = "grid", value_name = "SECTION.KEY=V1,V2,...", required = true)]
    pub(crate) grids: Vec<String>,
    /// Training seeds, comma-separated: each point is trained once per seed.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub(crate) seeds: Vec<u64>,
    /// Scenario of every cell (<N>u<M>o, swarm-N or a TOML file).
    #[arg(long, default_value = "3u1o")]
    pub(crate) scenario: String,
    /// Training wall time per cell (e.g. 20s, 5m).
    #[arg(long, value_parser = humantime::parse_duration, default_value = "5m")]
    pub(crate) time_limit: Duration,
    /// Also stop each cell after this many environment steps (whichever comes first).
    #[arg(long)]
    pub(crate) budget_steps: Option<u64>,
    /// A setting for every cell, repeatable, as `maca train --set` (applied before the
    /// point's values; a key may not be both --set and --grid).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub(crate) set: Vec<String>,
    /// Test episodes of each cell's final evaluations (seeds 0..N-1).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub(crate) episodes: u32,
    /// Cells run at once (a cell keeps about one core busy). The budget is wall time, so cells
    /// sharing the machine get fewer updates each: compare points of one sweep, not sweeps run
    /// with another --jobs. Changing --jobs on a resume is allowed.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub(crate) jobs: u32,
    /// Folder of the sweep (created; rerunning the same command resumes it).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Print the summary as JSON on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

/// What a sweep is defined by (`OUT/sweep.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Settings {
    scenario: String,
    axes: Vec<Axis>,
    seeds: Vec<u64>,
    set: Vec<String>,
    time_limit_s: f64,
    budget_steps: Option<u64>,
    episodes: u32,
}

/// Every cell of a sweep trains `maca train`'s default method (MACA's critic with the
/// deterministic gradient); a grid or `--set` of `train.credit` or `train.actor_update`
/// changes it, as every `--set` comes after these.
const TRAINING: (Credit, ActorUpdate) = (Credit::Maca, ActorUpdate::Dpg);

/// Most cells in one sweep.
const MAX_CELLS: usize = 10_000;

/// One cell: a point (its index) and a seed.
#[derive(Debug, Clone, Copy)]
struct Todo {
    point: usize,
    seed: u64,
}

/// A sweep under way.
struct Sweep<'a> {
    args: &'a SweepArgs,
    s: Settings,
    points: Vec<Point>,
    stop: Arc<AtomicBool>,
}

impl Sweep<'_> {
    /// The folder of point `k`.
    fn point_dir(&self, k: usize) -> PathBuf {
        self.args.out.join(self.points[k].dir_name(k))
    }

    /// Every cell, all points of a seed before the next seed (a sweep stopped early has
    /// comparable points).
    fn plan(&self) -> Vec<Todo> {
        let n = self.points.len();
        let seeds = &self.s.seeds;
        seeds
            .iter()
            .flat_map(|&seed| (0..n).map(move |point| Todo { point, seed }))
            .collect()
    }

    /// The `--set` list of point `k`: the sweep's `--set`, then the point's values.
    fn sets(&self, k: usize) -> Vec<String> {
        let mut set = self.s.set.clone();
        set.extend(self.points[k].sets());
        set
    }

    /// The cell `todo` into `dir` with the `--set` list `set`.
    fn cell<'a>(&'a self, todo: Todo, dir: &'a Path, set: &'a [String]) -> TrainCell<'a> {
        TrainCell {
            dir,
            scenario: &self.s.scenario,
            method: Method::Dpg,
            training: TRAINING,
            seed: todo.seed,
            budget: Duration::from_secs_f64(self.s.time_limit_s),
            steps: self.s.budget_steps,
            episodes: self.s.episodes,
            set,
        }
    }

    /// Refuses, before anything runs, a point whose settings do not build (an unknown key, a
    /// value of the wrong type, a setting out of range), naming the point and the key.
    fn check_points(&self) -> Result<()> {
        let dir = self.args.out.join("check");
        for k in 0..self.points.len() {
            let set = self.sets(k);
            self.cell(Todo { point: k, seed: 0 }, &dir, &set)
                .check()
                .with_context(|| format!("--grid, at the point {}", self.points[k].label()))?;
        }
        Ok(())
    }

    /// Runs one cell and writes its `cell.json`; `None` when the stop flag ended it.
    fn run_logged(&self, todo: Todo, bar: &indicatif::ProgressBar) -> Result<Option<Cell>> {
        let dir = self
            .point_dir(todo.point)
            .join(format!("seed-{}", todo.seed));
        let label = format!("{} seed {}", self.points[todo.point].label(), todo.seed);
        bar.set_message(label.clone());
        bar.suspend(|| eprintln!("cell: {label}"));
        let set = self.sets(todo.point);
        let mut cell = match self.cell(todo, &dir, &set).run(&self.stop) {
            Err(_) if self.stop.load(Ordering::SeqCst) => return Ok(None),
            r => r.with_context(|| format!("cell {label}"))?,
        };
        cell.jobs = self.args.jobs;
        bar.suspend(|| {
            eprintln!("{label}:");
            crate::reproduce::print_done(&cell);
        });
        maca_learner::driver::write_json_atomically(&dir.join("cell.json"), &cell)?;
        bar.inc(1);
        Ok(Some(cell))
    }
}

/// Checks the flags and multiplies the grid out.
fn settings(args: &SweepArgs) -> Result<(Settings, Vec<Point>)> {
    if args.time_limit.is_zero() {
        bail!("--time-limit must be more than 0 (the training wall time per cell, e.g. 20s)");
    }
    if args.budget_steps == Some(0) {
        bail!("--budget-steps must be more than 0");
    }
    if args.seeds.is_empty() {
        bail!("--seeds is empty: name at least one, e.g. --seeds 0,1,2");
    }
    for (k, s) in args.seeds.iter().enumerate() {
        if args.seeds[..k].contains(s) {
            bail!("--seeds names {s} twice");
        }
    }
    maca_sim::Scenario::resolve(&args.scenario)
        .with_context(|| format!("--scenario {}", args.scenario))?;
    let axes = grid::parse_axes(&args.grids, &args.set)?;
    let points = grid::points(&axes);
    let cells = points.len().saturating_mul(args.seeds.len());
    if cells > MAX_CELLS {
        bail!(
            "the sweep has {cells} cells (points x seeds), more than {MAX_CELLS}: make it smaller"
        );
    }
    let s = Settings {
        scenario: args.scenario.clone(),
        axes,
        seeds: args.seeds.clone(),
        set: args.set.clone(),
        time_limit_s: args.time_limit.as_secs_f64(),
        budget_steps: args.budget_steps,
        episodes: args.episodes,
    };
    Ok((s, points))
}

/// Writes `OUT/sweep.json`, or checks that the one there has the same settings.
fn claim_out(out: &Path, s: &Settings) -> Result<()> {
    let path = out.join("sweep.json");
    if path.exists() {
        let text =
            fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let old: Settings = serde_json::from_str(&text).with_context(|| {
            format!(
                "--out {}: {} is not a sweep's settings file",
                out.display(),
                path.display()
            )
        })?;
        if &old != s {
            bail!(
                "--out {} holds a sweep with other settings ({}); rerun with the same flags to \
                 resume it, or choose another --out",
                out.display(),
                serde_json::to_string(&old)?
            );
        }
        return Ok(());
    }
    if out.exists() && fs::read_dir(out)?.next().is_some() {
        bail!(
            "--out {} exists and is not a sweep (no sweep.json); choose an empty or new folder",
            out.display()
        );
    }
    fs::create_dir_all(out).with_context(|| format!("creating --out {}", out.display()))?;
    maca_learner::driver::write_json_atomically(&path, s)?;
    Ok(())
}

/// The bar over every cell of the sweep.
fn progress_bar(cells: usize) -> Result<indicatif::ProgressBar> {
    Ok(indicatif::ProgressBar::new(cells as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "sweep [{elapsed_precise}] {bar:30} {pos}/{len} cells, eta {eta} {msg}",
        )?
        .progress_chars("=> "),
    ))
}

/// Runs every cell not done yet; returns the cells done (in plan order) and whether all are.
fn run_cells(w: &Sweep<'_>) -> Result<(Vec<(Todo, Cell)>, bool)> {
    let plan = w.plan();
    let bar = progress_bar(plan.len())?;
    let mut slots: Vec<Option<Cell>> = vec![None; plan.len()];
    let mut pending = Vec::new();
    for (k, todo) in plan.iter().enumerate() {
        let done = w
            .point_dir(todo.point)
            .join(format!("seed-{}", todo.seed))
            .join("cell.json");
        match crate::reproduce::finished_cell(&done)? {
            Some(cell) => {
                slots[k] = Some(cell);
                bar.inc(1);
            }
            None => pending.push(k),
        }
    }
    if !pending.is_empty() && pending.len() < plan.len() {
        bar.suspend(|| {
            eprintln!(
                "resuming: {} of {} cells are done, {} to run",
                plan.len() - pending.len(),
                plan.len(),
                pending.len()
            );
        });
    }
    let (done, error) = crate::reproduce::pool::run_parallel(w.args.jobs, &pending, &w.stop, |k| {
        w.run_logged(plan[k], &bar)
    });
    for (k, cell) in done {
        slots[k] = Some(cell);
    }
    let cells: Vec<(Todo, Cell)> = plan
        .iter()
        .zip(slots)
        .filter_map(|(t, c)| Some((*t, c?)))
        .collect();
    let complete = cells.len() == plan.len();
    if let Some(e) = error {
        bar.abandon_with_message("failed");
        summary::write(w, &cells)?;
        return Err(e);
    }
    if complete {
        bar.finish_and_clear();
    } else {
        bar.abandon_with_message("interrupted");
    }
    Ok((cells, complete))
}

/// `maca sweep`: checks every point, runs every cell not done yet, then writes and prints
/// the summary.
pub(crate) fn run(args: &SweepArgs) -> Result<()> {
    let (s, points) = settings(args)?;
    let stop = maca_transport::process::stop_on_signals()?;
    let w = Sweep {
        args,
        s,
        points,
        stop,
    };
    w.check_points()?;
    claim_out(&args.out, &w.s)?;
    let (cells, complete) = run_cells(&w)?;
    let (md, json) = summary::write(&w, &cells)?;
    if !complete {
        eprintln!(
            "interrupted: {} of {} cells are done and kept; rerun the same command to resume",
            cells.len(),
            w.plan().len()
        );
    }
    if args.json {
        println!("{}", serde_json::to_string(&json)?);
    } else {
        println!("{md}");
        println!("(written to {})", args.out.join("summary.md").display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        args: SweepArgs,
    }

    /// The check of every point before anything runs, for `grid` (and `--set`).
    fn check(extra: &[&str]) -> Result<()> {
        let mut argv = vec!["x", "--out", "/nonexistent/sweep"];
        argv.extend_from_slice(extra);
        let w = Wrap::try_parse_from(argv)?;
        let (s, points) = settings(&w.args)?;
        let sweep = Sweep {
            args: &w.args,
            s,
            points,
            stop: Arc::new(AtomicBool::new(false)),
        };
        assert_eq!(sweep.plan().len(), sweep.points.len() * sweep.s.seeds.len());
        sweep.check_points()
    }

    /// Known keys with values of their type pass; an unknown key, a value of the wrong type
    /// and a scenario key that does not exist are refused naming the key.
    #[test]
    fn points_are_checked_by_name_before_anything_runs() {
        check(&[
            "--grid",
            "train.lr_actor=1e-4,3e-4",
            "--grid",
            "train.batch=32,64",
        ])
        .unwrap();
        check(&[
            "--grid",
            "train.explore.sigma=0.1,0.2",
            "--set",
            "train.n_step=3",
        ])
        .unwrap();
        let e = format!(
            "{:#}",
            check(&["--grid", "train.lr_actr=1e-4,3e-4"]).unwrap_err()
        );
        assert!(
            e.contains("unknown key 'lr_actr'") && e.contains("lr_actor"),
            "{e}"
        );
        let e = format!(
            "{:#}",
            check(&["--grid", "train.batch=32,big"]).unwrap_err()
        );
        assert!(e.contains("train.batch") && e.contains("batch=big"), "{e}");
        let e = format!(
            "{:#}",
            check(&["--grid", "scenario.n_wings=1,2"]).unwrap_err()
        );
        assert!(e.contains("unknown key 'n_wings'"), "{e}");
        let e = format!(
            "{:#}",
            check(&["--grid", "train.batch=32", "--seeds", "1,1"]).unwrap_err()
        );
        assert!(e.contains("--seeds names 1 twice"), "{e}");
    }
}
