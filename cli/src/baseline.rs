//! `maca baseline e2coop`: the Fig. 5 row of the E2Coop planner over seeded episodes.
//!
//! The planner runs in the scenario with 2 W of communication power added to every UAV's
//! energy (E2Coop shares detections and plans by radio; the learned policies do not). The
//! response time is the whole planner per control step (plus EAS when it is on): the episodes
//! run through the same evaluator as `maca eval` (with a progress bar), and the row is printed
//! by the same code.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use maca_sim::Scenario;
use maca_sim::e2coop::{self, E2Coop, E2CoopConfig, Preset};
use maca_sim::rollout::{Policy, evaluate_with};

use crate::args::{BaselineE2coopArgs, E2coopPreset};

pub(crate) fn e2coop(args: &BaselineE2coopArgs) -> Result<()> {
    let scenario = Scenario::resolve(&args.scenario)
        .with_context(|| format!("--scenario {}", args.scenario))?;
    let scenario = e2coop::with_comm_power(&scenario);
    let preset = match args.preset {
        E2coopPreset::Full => Preset::Full,
        E2coopPreset::Light => Preset::Light,
    };
    let config = E2CoopConfig::preset(preset);
    config
        .validate()
        .with_context(|| format!("--preset {preset}"))?;
    let mut planner = E2Coop::new(config);
    let progress = ProgressBar::new(u64::from(args.episodes)).with_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} episodes, eta {eta} {msg}",
        )?
        .progress_chars("=> "),
    );
    progress.set_prefix(format!("{} {}", planner.name(), scenario.name));
    let (report, all) = evaluate_with(
        &scenario,
        &mut planner,
        args.episodes as usize,
        args.first_seed,
        args.eas.is_on(),
        &mut |p| {
            let failed = p.episodes.iter().filter(|m| m.failed()).count();
            progress.set_message(format!(
                "{failed} failed, {:.1} ms/step",
                1e3 * p.decide_secs / p.decide_steps.max(1) as f64
            ));
            progress.inc(1);
        },
    )?;
    progress.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        crate::eval::print_table(&scenario, &report, &all);
        println!(
            "(E2Coop's energy includes {} W of communication per UAV)",
            e2coop::COMM_POWER_W
        );
    }
    Ok(())
}
