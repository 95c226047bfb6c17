//! Running one cell of the reproduction: a learned method trained in this process for one
//! seed, or E2Coop evaluated once.

use std::fs;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use maca_learner::ActorUpdate;
use maca_policy::Credit;
use maca_sim::Scenario;
use maca_sim::e2coop::{self, E2Coop, E2CoopConfig, Preset};
use maca_sim::metrics::EvalReport;
use maca_sim::rollout::evaluate_with;

use super::Cell;
use crate::args::{TrainArgs, Transport};
use crate::method::Method;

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

/// The eval JSON at `path`, if there is a readable one.
fn read_eval(path: &Path) -> Option<EvalReport> {
    serde_json::from_str(&fs::read_to_string(path).ok()?).ok()
}

/// A training cell: what `maca reproduce` and `maca sweep` run, one `maca train` in this
/// process with a wall-time budget and `maca train`'s defaults but for what is named here.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TrainCell<'a> {
    /// The run's folder (removed first when it holds an unfinished run).
    pub(crate) dir: &'a Path,
    /// Scenario name or file.
    pub(crate) scenario: &'a str,
    /// The method it trains (its name labels errors and the cell record).
    pub(crate) method: Method,
    /// Credit and actor update (named flags: every `--set` comes after them).
    pub(crate) training: (Credit, ActorUpdate),
    /// Training seed.
    pub(crate) seed: u64,
    /// Training wall time.
    pub(crate) budget: Duration,
    /// Also stop after this many environment steps (`None`: the wall time alone).
    pub(crate) steps: Option<u64>,
    /// Test episodes of the final evaluations (seeds 0..episodes-1).
    pub(crate) episodes: u32,
    /// `--set` entries applied after the named flags, in order (recorded in `config.toml`).
    pub(crate) set: &'a [String],
}

impl TrainCell<'_> {
    /// The flags of `maca train` the cell runs with.
    fn flags(&self) -> crate::args::TrainFlags {
        let base = crate::train::quiet_flags(self.scenario, self.training.0, self.seed, self.dir);
        crate::args::TrainFlags {
            train: maca_learner::config::TrainOverrides {
                actor_update: Some(self.training.1),
                set: self.set.to_vec(),
                ..base.train.clone()
            },
            time_limit: Some(self.budget),
            steps: self.steps,
            // At least 5 validation points in a short (--quick) budget.
            eval_every: (self.budget / 5).clamp(Duration::from_secs(1), Duration::from_secs(15)),
            test_episodes: self.episodes,
            ..base
        }
    }

    /// Checks, before anything runs, that the cell's settings build: every `--set` key known
    /// and of the right type, the scenario's too (the same checks as `maca train`'s).
    pub(crate) fn check(&self) -> Result<()> {
        let req = self.flags().request();
        maca_learner::run::build_config(&req, None)?;
        if req.train.sets_section("scenario")? {
            let mut sc = Scenario::resolve(self.scenario)?;
            req.train.apply_scenario(&mut sc)?;
            sc.validate()
                .map_err(|e| anyhow!("--set scenario.*: {e}"))?;
        }
        Ok(())
    }

    /// Trains the cell in this process.
    pub(crate) fn run(&self, stop: &Arc<AtomicBool>) -> Result<Cell> {
        let dir = self.dir;
        if dir.exists() {
            // An interrupted cell (no cell.json): start it again.
            fs::remove_dir_all(dir)
                .with_context(|| format!("removing the unfinished cell {}", dir.display()))?;
        }
        if let Some(parent) = dir.parent() {
            fs::create_dir_all(parent)?;
        }
        let flags = self.flags();
        let args = TrainArgs {
            flags: flags.clone(),
            workers: 0,
            transport: Transport::Shm,
            listen: None,
            seeds: Vec::new(),
        };
        let (scenario, method, seed) = (self.scenario, self.method.name(), self.seed);
        let start = Instant::now();
        let r = crate::train::run_one(&args, &flags, stop, false)
            .with_context(|| format!("training {scenario} {method} seed {seed}"))?;
        if r.reason == maca_learner::driver::StopReason::Interrupted {
            bail!("interrupted");
        }
        let no_eas = read_eval(&dir.join("eval.json"))
            .ok_or_else(|| anyhow!("{} has no eval.json", dir.display()))?;
        Ok(Cell {
            scenario: scenario.to_owned(),
            method: self.method,
            seed: Some(seed),
            wall_s: start.elapsed().as_secs_f64(),
            env_steps: r.env_steps,
            updates: r.updates,
            train_return_last10: train_return_last10(dir),
            no_eas,
            with_eas: read_eval(&dir.join("eval_eas.json")),
            last: read_eval(&dir.join("eval_last.json")),
            jobs: 1,
        })
    }
}

/// Evaluates E2Coop (full preset, 2 W of radio) without and with EAS.
pub(super) fn e2coop_cell(
    scenario: &Scenario,
    episodes: u32,
    stop: &Arc<AtomicBool>,
) -> Result<Cell> {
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
        jobs: 1,
    })
}
