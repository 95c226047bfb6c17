//! `maca baseline e2coop`: the Fig. 5 row of the E2Coop planner over seeded episodes.
//!
//! The planner runs in the scenario with 2 W of communication power added to every UAV's
//! energy (E2Coop shares detections and plans by radio; the learned policies do not). The
//! response time is the whole planner per control step (plus EAS when it is on), timed by the
//! episode runner exactly as `maca eval` times a learned policy, and the row is printed by the
//! same code.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use maca_sim::e2coop::{self, E2Coop, E2CoopConfig, Preset};
use maca_sim::rollout::{Policy, run_episode};
use maca_sim::{EvalReport, MacaEnv, Scenario};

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
    let mut env = MacaEnv::new(scenario.clone())?;
    let episodes = u64::from(args.episodes);
    let progress = ProgressBar::new(episodes).with_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} episodes, eta {eta} {msg}",
        )?
        .progress_chars("=> "),
    );
    progress.set_prefix(format!("{} {}", planner.name(), scenario.name));
    let mut all = Vec::with_capacity(args.episodes as usize);
    let (mut secs, mut steps) = (0.0, 0u64);
    for k in 0..episodes {
        let seed = args
            .first_seed
            .checked_add(k)
            .context("--first-seed: the last episode's seed would overflow u64")?;
        let run = run_episode(&mut env, &mut planner, seed, args.eas.is_on(), false)
            .with_context(|| format!("episode with seed {seed}"))?;
        secs += run.decide_secs;
        steps += run.decide_steps;
        all.push(run.metrics);
        let failed = all.iter().filter(|m| m.failed()).count();
        progress.set_message(format!(
            "{failed} failed, {:.1} ms/step",
            1e3 * secs / steps.max(1) as f64
        ));
        progress.inc(1);
    }
    progress.finish_and_clear();
    let report = EvalReport::from_episodes(
        &scenario.name,
        planner.name(),
        args.eas.is_on(),
        scenario.n_uavs,
        &all,
        secs,
        steps,
    );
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
