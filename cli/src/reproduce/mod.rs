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

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::ValueEnum;
use maca_learner::ActorUpdate;
use maca_policy::Credit;
use maca_sim::Scenario;
use maca_sim::e2coop::{self, E2Coop, E2CoopConfig, Preset};
use maca_sim::metrics::EvalReport;
use maca_sim::rollout::evaluate_with;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::args::{ReproduceArgs, TrainArgs, Transport};

/// A method of the comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Method {
    /// MACA's null-agent counterfactual baseline, trained with --actor-update (default pg).
    Maca,
    /// COMA's sampled counterfactual baseline (K = 10), same update.
    Coma,
    /// Shapley-value credit, same update.
    Shapley,
    /// No baseline (the control), same update.
    None,
    /// Deterministic policy gradient through the critic (MATD3; `maca train`'s default). In
    /// dpg every credit method gives the same actor gradient, so it is one column.
    Dpg,
    /// The E2Coop planner (APF + PSO, full preset); it does not learn.
    E2coop,
}

impl Method {
    /// The name in flags, directories and reports.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Method::Maca => "maca",
            Method::Coma => "coma",
            Method::Shapley => "shapley",
            Method::None => "none",
            Method::Dpg => "dpg",
            Method::E2coop => "e2coop",
        }
    }

    /// Credit and actor update of a learned method (`None` for E2Coop).
    fn training(self, update: ActorUpdate) -> Option<(Credit, ActorUpdate)> {
        match self {
            Method::Maca => Some((Credit::Maca, update)),
            Method::Coma => Some((Credit::COMA, update)),
            Method::Shapley => Some((Credit::SHAPLEY, update)),
            Method::None => Some((Credit::None, update)),
            Method::Dpg => Some((Credit::Maca, ActorUpdate::Dpg)),
            Method::E2coop => None,
        }
    }
}

/// The settings a reproduction is defined by (`OUT/reproduce.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Settings {
    scenarios: Vec<String>,
    methods: Vec<Method>,
    seeds: u32,
    budget_s: f64,
    actor_update: String,
    episodes: u32,
}

/// One finished cell (`cell.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Cell {
    scenario: String,
    method: Method,
    /// Training seed (E2Coop: none).
    seed: Option<u64>,
    /// Wall time of the cell.
    wall_s: f64,
    /// Environment steps trained (0 for E2Coop).
    env_steps: u64,
    /// Updates (0 for E2Coop).
    updates: u64,
    /// Mean training-episode return over the last 10 % of the run's env steps.
    train_return_last10: Option<f64>,
    /// The kept best policy (or E2Coop) without EAS.
    no_eas: EvalReport,
    /// The same with EAS.
    with_eas: Option<EvalReport>,
    /// The last policy without EAS.
    last: Option<EvalReport>,
}

/// The paper's Fig. 5 cell (docs/model.md, The paper's numbers): d_obs, d_v2v, failure %, energy (kJ), response time (s).
#[derive(Debug, Clone, Copy, Serialize)]
struct PaperCell {
    d_obs: f64,
    d_v2v: f64,
    failure_pct: f64,
    energy_kj: f64,
    response_s: f64,
    /// Printed inconsistently in the paper (see the report's notes).
    caution: bool,
}

const fn pc(
    d_obs: f64,
    d_v2v: f64,
    failure_pct: f64,
    energy_kj: f64,
    response_s: f64,
) -> PaperCell {
    PaperCell {
        d_obs,
        d_v2v,
        failure_pct,
        energy_kj,
        response_s,
        caution: false,
    }
}

const fn caution(c: PaperCell) -> PaperCell {
    PaperCell { caution: true, ..c }
}

/// The paper's row for `row` ("e2coop", "shapley", "coma", "maca-no-eas", "maca-eas") in
/// `scenario` (2u1o, 3u1o, 4u2o).
fn paper(row: &str, scenario: &str) -> Option<PaperCell> {
    let col = match scenario {
        "2u1o" => 0,
        "3u1o" => 1,
        "4u2o" => 2,
        _ => return None,
    };
    let cells: [PaperCell; 3] = match row {
        "e2coop" => [
            caution(pc(34.52, 39.93, 0.0, 1.2974, 0.3673)),
            pc(24.06, 29.20, 0.0, 1.2950, 0.4666),
            pc(21.07, 24.18, 21.0, 1.4245, 0.6272),
        ],
        "shapley" => [
            pc(47.59, 94.99, 3.0, 2.6661, 0.0065),
            pc(35.33, 55.42, 7.0, 3.0013, 0.0070),
            pc(59.82, 51.94, 7.0, 2.2731, 0.0091),
        ],
        "coma" => [
            pc(59.19, 99.83, 0.0, 2.5680, 0.0068),
            caution(pc(59.19, 99.83, 0.0, 2.5680, 0.0068)),
            pc(25.40, 44.89, 14.0, 3.9619, 0.0063),
        ],
        "maca-no-eas" => [
            caution(pc(54.67, 97.56, 0.0, 1.5658, 0.0071)),
            pc(44.14, 63.16, 2.0, 3.0953, 0.0090),
            pc(69.37, 42.51, 12.0, 2.9142, 0.0093),
        ],
        "maca-eas" => [
            caution(pc(70.25, 97.67, 0.0, 1.6050, 0.0034)),
            caution(pc(44.16, 81.58, 0.0, 2.0437, 0.0032)),
            pc(38.09, 43.46, 2.0, 2.6912, 0.0071),
        ],
        _ => return None,
    };
    Some(cells[col])
}

/// The paper's Fig. 3 gains of MACA's average reward over the other methods, per scenario.
fn paper_gain_pct(scenario: &str) -> Option<f64> {
    match scenario {
        "2u1o" => Some(16.61),
        "3u1o" => Some(20.41),
        "4u2o" => Some(19.22),
        _ => None,
    }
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

/// Mean training-episode return over the last 10 % of the run's env steps (the paper's
/// Fig. 3 measure), from `metrics.csv`.
fn train_return_last10(run: &Path) -> Option<f64> {
    let c = crate::curves::Curves::load(run).ok()?;
    let steps = c.col("env_steps");
    let ret = c.col("train_return");
    let last = steps
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    let xs: Vec<f64> = steps
        .iter()
        .zip(ret)
        .filter(|(s, r)| **s >= 0.9 * last && r.is_finite())
        .map(|(_, r)| *r)
        .collect();
    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
}

fn read_eval(path: &Path) -> Option<EvalReport> {
    serde_json::from_str(&fs::read_to_string(path).ok()?).ok()
}

/// Trains one learned cell in this process.
fn train_cell(
    dir: &Path,
    scenario: &str,
    method: Method,
    (algo, update): (Credit, ActorUpdate),
    seed: u64,
    (budget, episodes): (Duration, u32),
    stop: &Arc<AtomicBool>,
) -> Result<Cell> {
    if dir.exists() {
        // An interrupted cell (no cell.json): start it again.
        fs::remove_dir_all(dir)
            .with_context(|| format!("removing the unfinished cell {}", dir.display()))?;
    }
    if let Some(parent) = dir.parent() {
        fs::create_dir_all(parent)?;
    }
    let flags = crate::args::TrainFlags {
        actor_update: Some(update),
        time_limit: Some(budget),
        // At least 5 validation points in a short (--quick) budget.
        eval_every: (budget / 5).clamp(Duration::from_secs(1), Duration::from_secs(15)),
        test_episodes: episodes,
        ..crate::train::quiet_flags(scenario, algo, seed, dir)
    };
    let args = TrainArgs {
        flags: flags.clone(),
        workers: 0,
        transport: Transport::Shm,
        listen: None,
        seeds: Vec::new(),
    };
    let start = Instant::now();
    let r = crate::train::run_one(&args, &flags, stop, false)
        .with_context(|| format!("training {scenario} {} seed {seed}", method.name()))?;
    if r.reason == maca_learner::driver::StopReason::Interrupted {
        bail!("interrupted");
    }
    let no_eas = read_eval(&dir.join("eval.json"))
        .ok_or_else(|| anyhow!("{} has no eval.json", dir.display()))?;
    Ok(Cell {
        scenario: scenario.to_owned(),
        method,
        seed: Some(seed),
        wall_s: start.elapsed().as_secs_f64(),
        env_steps: r.env_steps,
        updates: r.updates,
        train_return_last10: train_return_last10(dir),
        no_eas,
        with_eas: read_eval(&dir.join("eval_eas.json")),
        last: read_eval(&dir.join("eval_last.json")),
    })
}

/// Evaluates E2Coop (full preset, 2 W of radio) without and with EAS.
fn e2coop_cell(scenario: &Scenario, episodes: u32, stop: &Arc<AtomicBool>) -> Result<Cell> {
    let start = Instant::now();
    let sc = e2coop::with_comm_power(scenario);
    let run = |eas: bool| -> Result<EvalReport> {
        let mut planner = E2Coop::new(E2CoopConfig::preset(Preset::Full));
        let mut interrupted = false;
        let (report, _) = evaluate_with(&sc, &mut planner, episodes as usize, 0, eas, &mut |_| {
            interrupted |= stop.load(Ordering::Relaxed);
        })?;
        if interrupted {
            bail!("interrupted");
        }
        Ok(report)
    };
    let no_eas = run(false)?;
    let with_eas = run(true)?;
    Ok(Cell {
        scenario: scenario.name.clone(),
        method: Method::E2coop,
        seed: None,
        wall_s: start.elapsed().as_secs_f64(),
        env_steps: 0,
        updates: 0,
        train_return_last10: None,
        no_eas,
        with_eas: Some(with_eas),
        last: None,
    })
}

pub(crate) fn run(args: &ReproduceArgs) -> Result<()> {
    let (s, scenarios) = settings(args)?;
    claim_out(&args.out, &s)?;
    let stop = maca_learner::process::stop_on_signals()?;
    let update = args.actor_update;
    let budget = Duration::from_secs_f64(s.budget_s);
    // Every cell, in the order they run: all methods of a seed before the next seed, so an
    // interrupted reproduction has comparable cells.
    let mut todo: Vec<(usize, Method, Option<u64>)> = Vec::new();
    for (k, _) in scenarios.iter().enumerate() {
        if s.methods.contains(&Method::E2coop) {
            todo.push((k, Method::E2coop, None));
        }
        for seed in 0..u64::from(s.seeds) {
            for &m in s.methods.iter().filter(|m| **m != Method::E2coop) {
                todo.push((k, m, Some(seed)));
            }
        }
    }
    let bar = indicatif::ProgressBar::new(todo.len() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "reproduce [{elapsed_precise}] {bar:30} {pos}/{len} cells, eta {eta} {msg}",
        )?
        .progress_chars("=> "),
    );
    let mut cells = Vec::new();
    for (k, method, seed) in todo {
        let sc = &scenarios[k];
        let name = &s.scenarios[k];
        let dir = match seed {
            Some(seed) => args
                .out
                .join(name)
                .join(method.name())
                .join(format!("seed-{seed}")),
            None => args.out.join(name).join(method.name()),
        };
        let done = dir.join("cell.json");
        if let Ok(text) = fs::read_to_string(&done) {
            let cell: Cell = serde_json::from_str(&text).with_context(|| {
                format!("{} is damaged: delete it to redo the cell", done.display())
            })?;
            cells.push(cell);
            bar.inc(1);
            continue;
        }
        let label = match seed {
            Some(seed) => format!("{name} {} seed {seed}", method.name()),
            None => format!("{name} {}", method.name()),
        };
        bar.set_message(label.clone());
        bar.suspend(|| eprintln!("cell: {label}"));
        let cell = match method.training(update) {
            Some(training) => train_cell(
                &dir,
                name,
                method,
                training,
                seed.unwrap_or(0),
                (budget, s.episodes),
                &stop,
            ),
            None => {
                fs::create_dir_all(&dir)?;
                e2coop_cell(sc, s.episodes, &stop)
            }
        };
        let cell = match cell {
            Ok(c) => c,
            Err(e) if stop.load(Ordering::Relaxed) => {
                bar.abandon_with_message("interrupted");
                eprintln!(
                    "interrupted in {label} ({e:#}); rerun the same command to resume: the {} \
                     finished cells are kept",
                    cells.len()
                );
                write_report(&args.out, &s, &cells)?;
                return Ok(());
            }
            Err(e) => return Err(e),
        };
        bar.suspend(|| {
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
        });
        maca_learner::driver::write_json_atomically(&done, &cell)?;
        cells.push(cell);
        bar.inc(1);
        // A finished training run raised the flag to stop its own acting thread.
        stop.store(false, Ordering::SeqCst);
    }
    bar.finish_and_clear();
    let md = write_report(&args.out, &s, &cells)?;
    if args.json {
        println!("{}", serde_json::to_string(&report_json(&s, &cells))?);
    } else {
        println!("{md}");
        println!("(written to {})", args.out.join("report.md").display());
    }
    Ok(())
}

/// Mean of `xs`.
fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len().max(1) as f64
}

/// Interquartile mean: the mean of the middle half (for 5 or more values).
fn iqm(xs: &[f64]) -> Option<f64> {
    if xs.len() < 5 {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let q = v.len() / 4;
    Some(mean(&v[q..v.len() - q]))
}

/// A statistic with its bootstrap 95 % confidence interval.
#[derive(Debug, Clone, Copy, Serialize)]
struct Ci {
    value: f64,
    lo: f64,
    hi: f64,
}

impl Ci {
    /// No data: every field NaN (printed as a dash).
    const NONE: Ci = Ci {
        value: f64::NAN,
        lo: f64::NAN,
        hi: f64::NAN,
    };

    /// `value` with the 2.5 and 97.5 percentiles of its bootstrap replicates.
    fn from_replicates(value: f64, mut replicates: Vec<f64>) -> Ci {
        replicates.sort_by(f64::total_cmp);
        Ci {
            value,
            lo: percentile(&replicates, 0.025),
            hi: percentile(&replicates, 0.975),
        }
    }

    fn text(&self, unit: &str) -> String {
        if self.lo.is_finite() && self.hi.is_finite() {
            format!(
                "{:+.1}{unit} [{:+.1}, {:+.1}]",
                self.value, self.lo, self.hi
            )
        } else {
            "-".to_owned()
        }
    }
}

/// Resamples of the bootstrap.
const BOOTSTRAP: usize = 10_000;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

fn resample_mean(xs: &[f64], rng: &mut StdRng) -> f64 {
    (0..xs.len())
        .map(|_| xs[rng.random_range(0..xs.len())])
        .sum::<f64>()
        / xs.len() as f64
}

/// The mean of `xs` with a percentile-bootstrap 95 % interval (seeded: the report is
/// reproducible).
fn bootstrap_mean(xs: &[f64], seed: u64) -> Ci {
    if xs.is_empty() {
        return Ci::NONE;
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let m = (0..BOOTSTRAP)
        .map(|_| resample_mean(xs, &mut rng))
        .collect();
    Ci::from_replicates(mean(xs), m)
}

/// `100 (mean(a) - mean(b)) / |mean(b)|` with a bootstrap 95 % interval (seeds resampled
/// independently in each group).
fn bootstrap_gain_pct(a: &[f64], b: &[f64], seed: u64) -> Ci {
    let gain = |ma: f64, mb: f64| 100.0 * (ma - mb) / mb.abs().max(1e-9);
    if a.is_empty() || b.is_empty() {
        return Ci::NONE;
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let g = (0..BOOTSTRAP)
        .map(|_| gain(resample_mean(a, &mut rng), resample_mean(b, &mut rng)))
        .collect();
    Ci::from_replicates(gain(mean(a), mean(b)), g)
}

/// The cells of one scenario and method.
fn select<'a>(cells: &'a [Cell], scenario: &str, m: Method) -> Vec<&'a Cell> {
    cells
        .iter()
        .filter(|c| c.scenario == scenario && c.method == m)
        .collect()
}

/// Median, min and max of `xs` as "m [lo, hi]" (just "m" for one value).
fn spread(xs: &[f64], digits: usize) -> String {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return "-".to_owned();
    }
    v.sort_by(f64::total_cmp);
    let med = if v.len() % 2 == 1 {
        v[v.len() / 2]
    } else {
        0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
    };
    if v.len() == 1 {
        format!("{med:.digits$}")
    } else {
        format!(
            "{med:.digits$} [{:.digits$}, {:.digits$}]",
            v[0],
            v[v.len() - 1]
        )
    }
}

/// A Fig. 5 row of ours: (label, paper row, method, which report).
type RowSpec = (
    &'static str,
    Option<&'static str>,
    Method,
    fn(&Cell) -> Option<&EvalReport>,
);

/// A Fig. 5 table: title, our value, the paper's value, digits.
type TableSpec = (
    &'static str,
    fn(&EvalReport) -> f64,
    fn(&PaperCell) -> f64,
    usize,
);

fn row_specs(update: &str) -> Vec<RowSpec> {
    let _ = update;
    vec![
        ("E2Coop", Some("e2coop"), Method::E2coop, |c| {
            Some(&c.no_eas)
        }),
        ("Shapley", Some("shapley"), Method::Shapley, |c| {
            Some(&c.no_eas)
        }),
        ("COMA", Some("coma"), Method::Coma, |c| Some(&c.no_eas)),
        ("none (no baseline)", None, Method::None, |c| {
            Some(&c.no_eas)
        }),
        ("MACA (no EAS)", Some("maca-no-eas"), Method::Maca, |c| {
            Some(&c.no_eas)
        }),
        ("MACA (EAS)", Some("maca-eas"), Method::Maca, |c| {
            c.with_eas.as_ref()
        }),
        ("dpg (no EAS)", None, Method::Dpg, |c| Some(&c.no_eas)),
        ("dpg (EAS)", None, Method::Dpg, |c| c.with_eas.as_ref()),
    ]
}

fn write_report(out: &Path, s: &Settings, cells: &[Cell]) -> Result<String> {
    let md = report_md(s, cells)?;
    fs::write(out.join("report.md"), &md)?;
    maca_learner::driver::write_json_atomically(&out.join("report.json"), &report_json(s, cells))?;
    for name in &s.scenarios {
        let groups: Vec<(String, Vec<PathBuf>)> = s
            .methods
            .iter()
            .filter(|m| **m != Method::E2coop)
            .map(|m| {
                let runs = select(cells, name, *m)
                    .iter()
                    .filter_map(|c| c.seed)
                    .map(|seed| out.join(name).join(m.name()).join(format!("seed-{seed}")))
                    .collect();
                (m.name().to_owned(), runs)
            })
            .filter(|(_, runs): &(String, Vec<PathBuf>)| !runs.is_empty())
            .collect();
        if !groups.is_empty() {
            let png = out.join(format!("curves-{name}.png"));
            crate::curves::draw_bands(&groups, name, &png)
                .with_context(|| format!("drawing {}", png.display()))?;
        }
    }
    Ok(md)
}

fn report_md(s: &Settings, cells: &[Cell]) -> Result<String> {
    let mut md = String::new();
    let total: f64 = cells.iter().map(|c| c.wall_s).sum();
    writeln!(
        md,
        "# Reproduction of the MACA paper's comparison\n\nScenarios {}; methods {}; {} seed(s) per \
         learned method; {:.0} s of training per cell (actor update `{}` for maca/coma/shapley/none, \
         `dpg` for the dpg column); {} test episodes (seeds 0..{}) per evaluation; {} cells, {:.1} h \
         of wall time.\n",
        s.scenarios.join(", "),
        s.methods
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(", "),
        s.seeds,
        s.budget_s,
        s.actor_update,
        s.episodes,
        s.episodes.saturating_sub(1),
        cells.len(),
        total / 3600.0
    )?;
    md.push_str(
        "Learned methods: the kept best policy of each run (chosen on validation seeds), median \
         [min, max] over seeds. Paper values (docs/model.md, The paper's numbers) in parentheses; `?` marks cells the paper \
         prints inconsistently. Energy is our model (docs/model.md, Energy model), not the paper's; E2Coop's includes \
         2 W of radio per UAV.\n\n",
    );
    let specs = row_specs(&s.actor_update);
    let tables: [TableSpec; 5] = [
        (
            "Failure rate %",
            |r| 100.0 * r.failure_rate,
            |p| p.failure_pct,
            0,
        ),
        (
            "Mean min. UAV-obstacle distance d_obs (m)",
            |r| r.min_dist_obstacle.mean,
            |p| p.d_obs,
            1,
        ),
        (
            "Mean min. UAV-UAV distance d_v2v (m)",
            |r| r.min_dist_uav.map_or(f64::NAN, |d| d.mean),
            |p| p.d_v2v,
            1,
        ),
        (
            "Energy per UAV per episode (kJ, our model)",
            |r| r.energy_kj.mean,
            |p| p.energy_kj,
            3,
        ),
        (
            "Response time per control step, whole swarm (ms)",
            |r| 1e3 * r.response_time_s.per_step,
            |p| 1e3 * p.response_s,
            2,
        ),
    ];
    for (title, ours, theirs, digits) in tables {
        writeln!(md, "## {title}\n")?;
        writeln!(md, "| method | {} |", s.scenarios.join(" | "))?;
        writeln!(md, "|---|{}", "---|".repeat(s.scenarios.len()))?;
        for (label, prow, method, pick) in &specs {
            if !s.methods.contains(method) {
                continue;
            }
            let mut line = format!("| {label} |");
            for name in &s.scenarios {
                let xs: Vec<f64> = select(cells, name, *method)
                    .iter()
                    .filter_map(|c| pick(c))
                    .map(ours)
                    .collect();
                let p = prow.and_then(|r| paper(r, name));
                let pt = p.map_or(String::new(), |p| {
                    let q = if p.caution { "?" } else { "" };
                    format!(" ({:.digits$}{q})", theirs(&p))
                });
                write!(line, " {}{pt} |", spread(&xs, digits))?;
            }
            md.push_str(&line);
            md.push('\n');
        }
        md.push('\n');
    }

    // Fig. 3: returns with confidence intervals, and MACA's gain over each other method.
    let learned: Vec<Method> = s
        .methods
        .iter()
        .copied()
        .filter(|m| *m != Method::E2coop)
        .collect();
    md.push_str(
        "## Fig. 3: returns, and MACA's gain over the other methods\n\nMean over seeds with a \
         percentile-bootstrap 95 % interval (10,000 resamples; with 3 seeds the interval is \
         crude). *Training return*: mean episodic return of the training episodes over the last \
         10 % of each run (as the paper's Fig. 3, with exploration noise). *Test return*: the last policy, \
         greedy, on the test seeds without EAS.\n\n",
    );
    for (what, get) in [
        (
            "training return, last 10 %",
            (|c: &Cell| c.train_return_last10) as fn(&Cell) -> Option<f64>,
        ),
        ("test return of the last policy", |c: &Cell| {
            c.last.as_ref().map(|r| r.mean_return)
        }),
    ] {
        writeln!(md, "### {what}\n")?;
        let iqm_col = s.seeds >= 5;
        writeln!(
            md,
            "| scenario | method | mean [95 % CI] |{} MACA's gain over it % [95 % CI] | paper's gain % |",
            if iqm_col { " IQM |" } else { "" }
        )?;
        writeln!(
            md,
            "|---|---|---|{}---|---|",
            if iqm_col { "---|" } else { "" }
        )?;
        for (k, name) in s.scenarios.iter().enumerate() {
            let vals = |m: Method| -> Vec<f64> {
                select(cells, name, m)
                    .iter()
                    .filter_map(|c| get(c))
                    .filter(|x| x.is_finite())
                    .collect()
            };
            let maca = vals(Method::Maca);
            for (j, &m) in learned.iter().enumerate() {
                let xs = vals(m);
                let ci = bootstrap_mean(&xs, (k * 16 + j) as u64);
                let gain = if m == Method::Maca || maca.is_empty() {
                    "-".to_owned()
                } else {
                    bootstrap_gain_pct(&maca, &xs, (k * 16 + j + 100) as u64).text("")
                };
                let paper_gain = match m {
                    Method::Coma | Method::Shapley => paper_gain_pct(name)
                        .map_or("-".to_owned(), |g| {
                            format!("+{g:.2} (over the better of the two)")
                        }),
                    _ => "-".to_owned(),
                };
                let iqm_cell = if iqm_col {
                    format!(
                        " {} |",
                        iqm(&xs).map_or("-".to_owned(), |v| format!("{v:+.1}"))
                    )
                } else {
                    String::new()
                };
                writeln!(
                    md,
                    "| {name} | {} | {} |{iqm_cell} {gain} | {paper_gain} |",
                    m.name(),
                    ci.text("")
                )?;
            }
        }
        md.push('\n');
    }

    md.push_str("## Cells\n\n| scenario | method | seed | env steps | updates | wall (s) | best: failure % / return | best + EAS: failure % | last: failure % / return |\n|---|---|---|---|---|---|---|---|---|\n");
    for c in cells {
        let last = c.last.as_ref().map_or("-".to_owned(), |r| {
            format!("{:.0} / {:+.1}", 100.0 * r.failure_rate, r.mean_return)
        });
        let eas = c
            .with_eas
            .as_ref()
            .map_or("-".to_owned(), |r| format!("{:.0}", 100.0 * r.failure_rate));
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {:.0} | {:.0} / {:+.1} | {eas} | {last} |",
            c.scenario,
            c.method.name(),
            c.seed.map_or("-".to_owned(), |s| s.to_string()),
            c.env_steps,
            c.updates,
            c.wall_s,
            100.0 * c.no_eas.failure_rate,
            c.no_eas.mean_return,
        )?;
    }
    md.push_str(
        "\nNotes on the paper's cells (docs/model.md, The paper's numbers): COMA 3U1O repeats COMA 2U1O (its d_v2v exceeds \
         the largest possible spacing of 3 UAVs); two 2U1O failure rates are blank in one copy of \
         the table; MACA's response time is printed lower with EAS than without.\n",
    );
    Ok(md)
}

fn report_json(s: &Settings, cells: &[Cell]) -> serde_json::Value {
    serde_json::json!({ "settings": s, "cells": cells })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_is_the_mean_of_the_middle_half() {
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0]), None);
        // 8 values: drop 2 at each end -> mean of 3, 4, 5, 6.
        let v = [8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0];
        assert_eq!(iqm(&v), Some(4.5));
    }

    #[test]
    fn bootstrap_interval_brackets_the_mean_and_collapses_for_constant_data() {
        let c = bootstrap_mean(&[2.0, 2.0, 2.0], 0);
        assert_eq!((c.value, c.lo, c.hi), (2.0, 2.0, 2.0));
        let c = bootstrap_mean(&[0.0, 10.0, 20.0], 0);
        assert_eq!(c.value, 10.0);
        // Resampled means of 3 values lie in [0, 20]; the 95 % interval is inside and
        // around 10.
        assert!(
            c.lo >= 0.0 && c.lo < 10.0 && c.hi > 10.0 && c.hi <= 20.0,
            "{c:?}"
        );
        // Reproducible.
        let d = bootstrap_mean(&[0.0, 10.0, 20.0], 0);
        assert_eq!((c.lo, c.hi), (d.lo, d.hi));
    }

    #[test]
    fn gain_is_relative_to_the_other_methods_magnitude() {
        // MACA 120 vs 100: +20 %; vs -50: (120 + 50) / 50 = +340 %.
        assert!((bootstrap_gain_pct(&[120.0], &[100.0], 0).value - 20.0).abs() < 1e-9);
        assert!((bootstrap_gain_pct(&[120.0], &[-50.0], 0).value - 340.0).abs() < 1e-9);
    }

    #[test]
    fn the_papers_cells_are_where_spec_b9_puts_them() {
        let p = paper("maca-no-eas", "4u2o").unwrap();
        assert_eq!((p.failure_pct, p.response_s), (12.0, 0.0093));
        assert!(paper("coma", "3u1o").unwrap().caution);
        assert!(!paper("coma", "4u2o").unwrap().caution);
        assert!(paper("maca-eas", "5u2o").is_none());
    }
}
