//! `maca oracle`: the failure rate a scene allows, from a full-information planner
//! (`maca_sim::oracle`) flown through the same evaluator as `maca eval`, so its row has the
//! same fields (method "oracle").

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use maca_sim::oracle::{Oracle, OracleConfig};

/// Settings of `maca oracle`.
#[derive(Debug, Args)]
pub(crate) struct OracleArgs {
    #[command(flatten)]
    pub(crate) run: crate::episodes::SeededEpisodes,
    /// The most nodes each UAV's beam search keeps per step (wider: slower, finds more).
    #[arg(long, default_value_t = 3000, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub(crate) beam: u32,
    /// How many times a UAV without a collision-free plan is moved to the front of the
    /// priority order before the best plan found is flown.
    #[arg(long, default_value_t = 4)]
    pub(crate) max_reorders: usize,
    /// Print the eval JSON (docs/model.md) on stdout instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn run(args: &OracleArgs) -> Result<()> {
    let scenario = crate::episodes::resolve(&args.run)?;
    let config = OracleConfig {
        beam_width: args.beam as usize,
        max_reorders: args.max_reorders,
        ..OracleConfig::default()
    };
    let mut oracle = Oracle::new(config).context("oracle settings (--beam, --max-reorders)")?;
    let started = Instant::now();
    let (report, all) =
        crate::episodes::evaluate_with_progress(&scenario, &mut oracle, &args.run, false, |p| {
            format!(
                "{:.0} ms/episode",
                1e3 * started.elapsed().as_secs_f64() / p.episodes.len().max(1) as f64
            )
        })?;
    let wall = started.elapsed().as_secs_f64();
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    crate::eval::print_table(&scenario, &report, &all);
    let s = oracle.stats();
    println!(
        "oracle: {} plans ({} made again after the state left a plan), {} UAV searches, {} \
         UAVs predicted to collide (the simulator's verdict is the failure rate above)",
        s.plans, s.replans, s.searched, s.predicted_collisions
    );
    println!(
        "wall time {:.1} ms per episode ({:.1} ms of it planning)",
        1e3 * wall / all.len().max(1) as f64,
        1e3 * s.plan_secs / all.len().max(1) as f64
    );
    Ok(())
}
