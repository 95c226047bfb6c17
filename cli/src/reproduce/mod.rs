//! `maca reproduce`: the paper's comparison from one command.
//!
//! For every scenario, every learned method is trained once per seed with the same wall-time
//! budget (`maca train` in this process, `--out OUT/SCENARIO/METHOD/seed-S`), and each run's
//! policies are evaluated on the test seeds 0..99 with and without EAS (what `maca train`
//! does at its end). E2Coop, which does not learn, is evaluated once per scenario. The
//! results go to `OUT/report.md` and `OUT/report.json`:
//!
//! - the Fig. 5 table (failure rate, safety distances, energy, response time) with the
//!   paper's number beside each of our cells (docs/model.md, The paper's numbers; the cells the paper prints
//!   inconsistently are flagged);
//! - the Fig. 3 comparison: each method's mean episodic return over the last 10 % of its
//!   training, and the greedy last policy's test return, with bootstrap 95 % confidence
//!   intervals over seeds (and the interquartile mean with 5 or more seeds), and MACA's
//!   percentage over every other method;
//! - one learning-curve figure per scenario (`curves-SCENARIO.png`): validation return and
//!   failure against environment steps, one line per method (mean over seeds) with a shaded
//!   95 % band.
//!
//! Every cell writes `cell.json` when it is done; a rerun with the same settings skips the
//! cells that have one (an interrupted cell starts again). `OUT/reproduce.json` records the
//! settings, and an `--out` holding another reproduction's settings is refused.

pub(crate) mod cells;
mod paper;
pub(crate) mod pool;
mod report;
pub(crate) mod stats;

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use maca_sim::Scenario;
use maca_sim::metrics::EvalReport;
use serde::{Deserialize, Serialize};

use self::report::{report_json, write_report};
use crate::args::ReproduceArgs;
use crate::method::Method;

/// The settings a reproduction is defined by (`OUT/reproduce.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Settings {
    scenarios: Vec<String>,
    methods: Vec<Method>,
    seeds: u32,
    budget_s: f64,
    actor_update: String,
    episodes: u32,
    /// `--set` entries applied to every training cell (absent in reproductions before the
    /// flag, which then read as none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    set: Vec<String>,
}

/// One finished cell (`cell.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Cell {
    pub(crate) scenario: String,
    pub(crate) method: Method,
    /// Training seed (E2Coop: none).
    pub(crate) seed: Option<u64>,
    /// Wall time of the cell.
    pub(crate) wall_s: f64,
    /// Environment steps trained (0 for E2Coop).
    pub(crate) env_steps: u64,
    /// Updates (0 for E2Coop).
    pub(crate) updates: u64,
    /// Mean training-episode return over the last 10 % of the run's env steps.
    pub(crate) train_return_last10: Option<f64>,
    /// The kept best policy (or E2Coop) without EAS.
    pub(crate) no_eas: EvalReport,
    /// The same with EAS.
    pub(crate) with_eas: Option<EvalReport>,
    /// The last policy without EAS.
    pub(crate) last: Option<EvalReport>,
    /// How many cells the reproduction ran at once (`--jobs`) when this one ran: its share of
    /// the machine during its wall-time budget (1 in reports written before the flag).
    #[serde(default = "one")]
    pub(crate) jobs: u32,
}

/// The `jobs` of a cell written before `--jobs` existed.
fn one() -> u32 {
    1
}

/// Checks the flags and resolves every scenario before anything runs.
fn settings(args: &ReproduceArgs) -> Result<(Settings, Vec<Scenario>)> {
    let (seeds, budget) = if args.quick {
        (
            args.seeds.unwrap_or(1),
            args.budget.unwrap_or(Duration::from_secs(60)),
        )
    } else {
        (
            args.seeds.unwrap_or(3),
            args.budget.unwrap_or(Duration::from_secs(300)),
        )
    };
    if budget.is_zero() {
        bail!("--budget must be more than 0 (the training wall time per cell, e.g. 5m)");
    }
    if args.scenarios.is_empty() {
        bail!("--scenarios is empty: name at least one, e.g. --scenarios 3u1o");
    }
    if args.methods.is_empty() {
        bail!("--methods is empty: name at least one, e.g. --methods maca,e2coop");
    }
    let mut scenarios = Vec::new();
    for s in &args.scenarios {
        let sc = Scenario::resolve(s).with_context(|| format!("--scenarios: {s}"))?;
        scenarios.push(sc);
    }
    let methods = args.methods.clone();
    for (k, m) in methods.iter().enumerate() {
        if methods[..k].contains(m) {
            bail!("--methods names {} twice", m.name());
        }
    }
    for (k, s) in args.scenarios.iter().enumerate() {
        if args.scenarios[..k].contains(s) {
            bail!("--scenarios names {s} twice");
        }
    }
    let actor_update = args.actor_update.name();
    Ok((
        Settings {
            scenarios: args.scenarios.clone(),
            methods,
            seeds,
            budget_s: budget.as_secs_f64(),
            actor_update: actor_update.to_owned(),
            episodes: args.episodes,
            set: args.set.clone(),
        },
        scenarios,
    ))
}

/// Writes `OUT/reproduce.json`, or checks that the one there has the same settings.
fn claim_out(out: &Path, s: &Settings) -> Result<()> {
    let path = out.join("reproduce.json");
    if path.exists() {
        let text =
            fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let old: Settings = serde_json::from_str(&text).with_context(|| {
            format!(
                "--out {}: {} is not a reproduction's settings file; choose another --out",
                out.display(),
                path.display()
            )
        })?;
        if &old != s {
            bail!(
                "--out {} holds a reproduction with other settings ({}); rerun with the same \
                 flags to resume it, or choose another --out",
                out.display(),
                serde_json::to_string(&old)?
            );
        }
        return Ok(());
    }
    if out.exists() && fs::read_dir(out)?.next().is_some() {
        bail!(
            "--out {} exists and is not a reproduction (no reproduce.json); choose an empty or \
             new folder",
            out.display()
        );
    }
    fs::create_dir_all(out).with_context(|| format!("creating --out {}", out.display()))?;
    maca_learner::driver::write_json_atomically(&path, s)?;
    Ok(())
}

/// One cell to run: a scenario (its index in the settings), a method and its training seed
/// (E2Coop: none).
#[derive(Debug, Clone, Copy)]
struct Todo {
    scenario: usize,
    method: Method,
    seed: Option<u64>,
}

impl Todo {
    /// The cell's folder: `OUT/SCENARIO/METHOD/seed-S` (E2Coop: `OUT/SCENARIO/e2coop`).
    fn dir(self, out: &Path, name: &str) -> PathBuf {
        match self.seed {
            Some(seed) => out
                .join(name)
                .join(self.method.name())
                .join(format!("seed-{seed}")),
            None => out.join(name).join(self.method.name()),
        }
    }

    /// The cell as the progress bar and the log name it.
    fn label(self, name: &str) -> String {
        match self.seed {
            Some(seed) => format!("{name} {} seed {seed}", self.method.name()),
            None => format!("{name} {}", self.method.name()),
        }
    }
}

/// A reproduction under way: its flags, settings, resolved scenarios and stop flag.
struct Reproduction<'a> {
    args: &'a ReproduceArgs,
    s: Settings,
    scenarios: Vec<Scenario>,
    stop: Arc<AtomicBool>,
}

impl Reproduction<'_> {
    /// Every cell, in the order they run: all methods of a seed before the next seed, so an
    /// interrupted reproduction has comparable cells.
    fn plan(&self) -> Vec<Todo> {
        let s = &self.s;
        let mut todo = Vec::new();
        for (k, _) in self.scenarios.iter().enumerate() {
            if s.methods.contains(&Method::E2coop) {
                todo.push(Todo {
                    scenario: k,
                    method: Method::E2coop,
                    seed: None,
                });
            }
            for seed in 0..u64::from(s.seeds) {
                for &m in s.methods.iter().filter(|m| **m != Method::E2coop) {
                    todo.push(Todo {
                        scenario: k,
                        method: m,
                        seed: Some(seed),
                    });
                }
            }
        }
        todo
    }

    /// The training cell of `todo` into `dir` (`None` for E2Coop).
    fn train_cell<'a>(&'a self, todo: Todo, dir: &'a Path) -> Option<cells::TrainCell<'a>> {
        let s = &self.s;
        Some(cells::TrainCell {
            dir,
            scenario: &s.scenarios[todo.scenario],
            method: todo.method,
            training: todo.method.training(self.args.actor_update)?,
            seed: todo.seed.unwrap_or(0),
            budget: Duration::from_secs_f64(s.budget_s),
            steps: None,
            episodes: s.episodes,
            set: &s.set,
        })
    }

    /// Runs one cell into `dir`: trains a learned method, or evaluates E2Coop.
    fn run_cell(&self, todo: Todo, dir: &Path) -> Result<Cell> {
        let mut cell = match self.train_cell(todo, dir) {
            Some(train) => train.run(&self.stop)?,
            None => {
                fs::create_dir_all(dir)?;
                let sc = &self.scenarios[todo.scenario];
                cells::e2coop_cell(sc, self.s.episodes, &self.stop)?
            }
        };
        cell.jobs = self.args.jobs;
        Ok(cell)
    }

    /// Refuses, before anything runs, a `--set` that the method decides (credit, actor
    /// update, seed) or that does not build for some scenario and method (an unknown key, a
    /// value of the wrong type), naming it.
    fn check_sets(&self) -> Result<()> {
        for raw in &self.s.set {
            let setting = maca_learner::config::Setting::parse(raw)?;
            let key = format!("{}.{}", setting.section, setting.path.join("."));
            if ["train.credit", "train.actor_update", "train.seed"].contains(&key.as_str()) {
                bail!(
                    "--set {raw}: {key} is what --methods, --actor-update and --seeds decide \
                     for each cell; it cannot be set for all of them"
                );
            }
        }
        let dir = self.args.out.join("check");
        for todo in self.plan() {
            if let Some(train) = self.train_cell(todo, &dir) {
                train.check().with_context(|| {
                    format!(
                        "--set, for {}",
                        todo.label(&self.s.scenarios[todo.scenario])
                    )
                })?;
            }
        }
        Ok(())
    }

    /// Runs one cell and writes its `cell.json` when it finishes. `None`: the stop flag
    /// (Ctrl-C, or another cell's failure) ended it before it finished (a rerun starts it
    /// again).
    fn run_logged(&self, todo: Todo, bar: &indicatif::ProgressBar) -> Result<Option<Cell>> {
        let name = &self.s.scenarios[todo.scenario];
        let dir = todo.dir(&self.args.out, name);
        let label = todo.label(name);
        bar.set_message(label.clone());
        bar.suspend(|| eprintln!("cell: {label}"));
        let cell = match self.run_cell(todo, &dir) {
            Err(_) if self.stop.load(Ordering::SeqCst) => return Ok(None),
            r => r.with_context(|| format!("cell {label}"))?,
        };
        bar.suspend(|| {
            eprintln!("{label}:");
            print_done(&cell);
        });
        maca_learner::driver::write_json_atomically(&dir.join("cell.json"), &cell)?;
        bar.inc(1);
        Ok(Some(cell))
    }

    /// Runs the cells `pending` (indices into `plan`) `--jobs` at a time, in plan order, into
    /// `slots`. Stops taking new cells at Ctrl-C or at the first failure; the cells running
    /// then are stopped and left undone (a rerun starts them again). Returns the first
    /// failure.
    fn run_pending(
        &self,
        plan: &[Todo],
        pending: &[usize],
        bar: &indicatif::ProgressBar,
        slots: &mut [Option<Cell>],
    ) -> Result<()> {
        let (done, error) = pool::run_parallel(self.args.jobs, pending, &self.stop, |k| {
            self.run_logged(plan[k], bar)
        });
        for (k, cell) in done {
            slots[k] = Some(cell);
        }
        error.map_or(Ok(()), Err)
    }
}

/// The bar over every cell of the reproduction.
fn progress_bar(cells: usize) -> Result<indicatif::ProgressBar> {
    Ok(indicatif::ProgressBar::new(cells as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "reproduce [{elapsed_precise}] {bar:30} {pos}/{len} cells, eta {eta} {msg}",
        )?
        .progress_chars("=> "),
    ))
}

/// The cell a previous run finished (its `cell.json`), if there is one.
pub(crate) fn finished_cell(done: &Path) -> Result<Option<Cell>> {
    let Ok(text) = fs::read_to_string(done) else {
        return Ok(None);
    };
    let cell: Cell = serde_json::from_str(&text)
        .with_context(|| format!("{} is damaged: delete it to redo the cell", done.display()))?;
    Ok(Some(cell))
}

/// The line logged when a cell is done: its wall time, best and last policy.
pub(crate) fn print_done(cell: &Cell) {
    let last = cell.last.as_ref().map_or(String::new(), |r| {
        format!(
            ", last {:.0} % / {:+.1}",
            100.0 * r.failure_rate,
            r.mean_return
        )
    });
    eprintln!(
        "  done in {:.0} s: best {:.0} % / {:+.1}{last}",
        cell.wall_s,
        100.0 * cell.no_eas.failure_rate,
        cell.no_eas.mean_return
    );
}

/// `maca reproduce`: runs every cell not done yet, then writes and prints the report.
/// `maca plot table`: `fig5.png` from a reproduction's report.json.
pub(crate) fn plot_table(args: &crate::args::PlotTableArgs) -> Result<()> {
    let path = if args.repro.is_dir() {
        args.repro.join("report.json")
    } else {
        args.repro.clone()
    };
    #[derive(Deserialize)]
    struct ReportJson {
        settings: Settings,
        cells: Vec<Cell>,
    }
    let text = fs::read_to_string(&path).with_context(|| {
        format!(
            "--repro: cannot read {} (a maca reproduce --out folder holds report.json)",
            path.display()
        )
    })?;
    let r: ReportJson = serde_json::from_str(&text)
        .with_context(|| format!("--repro: {} is not a maca reproduce report", path.display()))?;
    let out = args.out.clone().unwrap_or_else(|| {
        path.parent()
            .unwrap_or_else(|| Path::new("."))
            .join("fig5.png")
    });
    crate::table::draw(
        &report::fig5_grids(&r.settings, &r.cells),
        &report::fig5_caption(&r.settings),
        &out,
    )?;
    println!("{}", out.display());
    Ok(())
}

pub(crate) fn run(args: &ReproduceArgs) -> Result<()> {
    let (s, scenarios) = settings(args)?;
    let stop = maca_transport::process::stop_on_signals()?;
    let r = Reproduction {
        args,
        s,
        scenarios,
        stop,
    };
    r.check_sets()?;
    claim_out(&args.out, &r.s)?;
    let plan = r.plan();
    let bar = progress_bar(plan.len())?;
    let mut slots: Vec<Option<Cell>> = vec![None; plan.len()];
    let mut pending = Vec::new();
    for (k, todo) in plan.iter().enumerate() {
        let done = todo
            .dir(&args.out, &r.s.scenarios[todo.scenario])
            .join("cell.json");
        match finished_cell(&done)? {
            Some(cell) => {
                slots[k] = Some(cell);
                bar.inc(1);
            }
            None => pending.push(k),
        }
    }
    let outcome = r.run_pending(&plan, &pending, &bar, &mut slots);
    let cells: Vec<Cell> = slots.into_iter().flatten().collect();
    if let Err(e) = outcome {
        bar.abandon_with_message("failed");
        write_report(&args.out, &r.s, &cells)?;
        return Err(e);
    }
    if cells.len() < plan.len() {
        bar.abandon_with_message("interrupted");
        eprintln!(
            "interrupted: {} of {} cells are done and kept; rerun the same command to resume",
            cells.len(),
            plan.len()
        );
        write_report(&args.out, &r.s, &cells)?;
        return Ok(());
    }
    bar.finish_and_clear();
    let md = write_report(&args.out, &r.s, &cells)?;
    if args.json {
        println!("{}", serde_json::to_string(&report_json(&r.s, &cells))?);
    } else {
        println!("{md}");
        println!("(written to {})", args.out.join("report.md").display());
    }
    Ok(())
}
