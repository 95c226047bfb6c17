//! The seeded episodes a planner is evaluated on (`maca baseline e2coop`, `maca oracle`): the
//! flags they share and the evaluation with a progress bar.

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use maca_sim::rollout::{EvalProgress, Policy, evaluate_with};
use maca_sim::{EpisodeMetrics, EvalReport, Scenario};

/// The scene and the seeded episodes a planner is evaluated on (`maca baseline e2coop`,
/// `maca oracle`).
#[derive(Debug, Args)]
pub(crate) struct SeededEpisodes {
    /// Scenario name (<N>u<M>o or swarm-N) or path to a TOML scenario file.
    #[arg(long, default_value = "3u1o", env = "MACA_SCENARIO")]
    pub(crate) scenario: String,
    /// Episodes, with seeds first-seed .. first-seed + episodes (the paper uses 100).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub(crate) episodes: u32,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 0)]
    pub(crate) first_seed: u64,
}

/// The scene of `run`, resolved (an error names `--scenario`).
pub(crate) fn resolve(run: &SeededEpisodes) -> Result<Scenario> {
    Scenario::resolve(&run.scenario).with_context(|| format!("--scenario {}", run.scenario))
}

/// `policy` over `run`'s seeded episodes on `scenario` with a progress bar (failed episodes
/// and `rate`'s word on the pace so far); the report and every episode's metrics.
pub(crate) fn evaluate_with_progress(
    scenario: &Scenario,
    policy: &mut dyn Policy,
    run: &SeededEpisodes,
    eas: bool,
    rate: impl Fn(&EvalProgress<'_>) -> String,
) -> Result<(EvalReport, Vec<EpisodeMetrics>)> {
    let progress = ProgressBar::new(u64::from(run.episodes)).with_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} episodes, eta {eta} {msg}",
        )?
        .progress_chars("=> "),
    );
    progress.set_prefix(format!("{} {}", policy.name(), scenario.name));
    let out = evaluate_with(
        scenario,
        policy,
        run.episodes as usize,
        run.first_seed,
        eas,
        &mut |p| {
            let failed = p.episodes.iter().filter(|m| m.failed()).count();
            progress.set_message(format!("{failed} failed, {}", rate(p)));
            progress.inc(1);
        },
    )?;
    progress.finish_and_clear();
    Ok(out)
}
