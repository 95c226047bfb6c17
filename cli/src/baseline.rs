//! `maca baseline e2coop`: the Fig. 5 row of the E2Coop planner over seeded episodes.
//!
//! The planner runs in the scenario with 2 W of communication power added to every UAV's
//! energy (E2Coop shares detections and plans by radio; the learned policies do not). The
//! response time is the whole planner per control step (plus EAS when it is on): the episodes
//! run through the same evaluator as `maca eval` (with a progress bar), and the row is printed
//! by the same code.

use anyhow::{Context, Result};
use maca_sim::e2coop::{self, E2Coop, E2CoopConfig, Preset};

use crate::args::{BaselineE2coopArgs, E2coopPreset};
use crate::episodes::{evaluate_with_progress, resolve};

pub(crate) fn e2coop(args: &BaselineE2coopArgs) -> Result<()> {
    let scenario = resolve(&args.run)?;
    let scenario = args.eas.apply(&e2coop::with_comm_power(&scenario))?;
    let preset = match args.preset {
        E2coopPreset::Full => Preset::Full,
        E2coopPreset::Light => Preset::Light,
    };
    let config = E2CoopConfig::preset(preset);
    config
        .validate()
        .with_context(|| format!("--preset {preset}"))?;
    let mut planner = E2Coop::new(config);
    let (report, all) =
        evaluate_with_progress(&scenario, &mut planner, &args.run, args.eas.is_on(), |p| {
            format!(
                "{:.1} ms/step",
                1e3 * p.decide_secs / p.decide_steps.max(1) as f64
            )
        })?;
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
