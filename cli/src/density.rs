//! `maca density`: how crowded a scene is for one UAV flying straight
//! ([`maca_sim::density::measure`]), beside a reference scene.

use anyhow::{Context, Result};
use clap::Args;
use maca_sim::Scenario;
use maca_sim::density::{DensityReport, measure};
use serde::Serialize;

/// Settings of `maca density`.
#[derive(Debug, Args)]
pub(crate) struct DensityArgs {
    /// Scenario name (<N>u<M>o, swarm-N) or path to a TOML scenario file.
    #[arg(long, default_value = "swarm-16", env = "MACA_SCENARIO")]
    pub(crate) scenario: String,
    /// The scene to compare with (name or TOML file).
    #[arg(long, default_value = "4u2o")]
    pub(crate) reference: String,
    /// Episodes measured per scene (each UAV of each episode is one sample).
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub(crate) episodes: u64,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 0)]
    pub(crate) first_seed: u64,
    /// Print JSON on stdout (both reports and the ratios) instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
}

/// The scene's numbers over the reference's.
#[derive(Debug, Serialize)]
struct Ratios {
    lane_conflict: f64,
    multi_conflict: f64,
    mean_obstacles_met: f64,
}

/// What `--json` prints.
#[derive(Debug, Serialize)]
struct Output {
    scenario: DensityReport,
    reference: DensityReport,
    ratio: Ratios,
}

/// `a / b`, NaN when `b` is 0 (a reference nothing ever meets).
fn ratio(a: f64, b: f64) -> f64 {
    if b != 0.0 { a / b } else { f64::NAN }
}

pub(crate) fn run(args: &DensityArgs) -> Result<()> {
    let scenario = Scenario::resolve(&args.scenario)?;
    let reference = Scenario::resolve(&args.reference).context("--reference")?;
    let a = measure(&scenario, args.episodes, args.first_seed)?;
    let b = measure(&reference, args.episodes, args.first_seed)?;
    let out = Output {
        ratio: Ratios {
            lane_conflict: ratio(a.lane_conflict, b.lane_conflict),
            multi_conflict: ratio(a.multi_conflict, b.multi_conflict),
            mean_obstacles_met: ratio(a.mean_obstacles_met, b.mean_obstacles_met),
        },
        scenario: a,
        reference: b,
    };
    if args.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print_table(&out);
    }
    Ok(())
}

fn print_table(o: &Output) {
    let (a, b, r) = (&o.scenario, &o.reference, &o.ratio);
    println!(
        "straight flight, collisions ignored · {} episodes (seeds {}..={}) · per UAV",
        a.episodes,
        a.first_seed,
        a.first_seed + (a.episodes - 1)
    );
    let name = |d: &DensityReport| format!("{} ({}U, {}O)", d.scenario, d.n_uavs, d.n_obstacles);
    println!(
        "  {:<22} {:>18} {:>18} {:>8}",
        "",
        name(a),
        name(b),
        "ratio"
    );
    let row = |what: &str, x: f64, y: f64, q: f64| {
        println!("  {what:<22} {x:>18.3} {y:>18.3} {q:>8.2}");
    };
    row(
        "lane conflict",
        a.lane_conflict,
        b.lane_conflict,
        r.lane_conflict,
    );
    row(
        "multi conflict",
        a.multi_conflict,
        b.multi_conflict,
        r.multi_conflict,
    );
    row(
        "obstacles met",
        a.mean_obstacles_met,
        b.mean_obstacles_met,
        r.mean_obstacles_met,
    );
    row(
        "episode steps",
        a.mean_steps,
        b.mean_steps,
        ratio(a.mean_steps, b.mean_steps),
    );
    let feasible = |d: &DensityReport| {
        let uav_ok = d.min_spawn_gap_uav.is_none_or(|g| g > 0.0);
        if d.min_spawn_gap_obstacle > d.sensing_radius && uav_ok {
            "ok"
        } else {
            "an obstacle spawns within sensing range"
        }
    };
    for d in [a, b] {
        println!(
            "  {}: closest obstacle spawn {:.1} m from a UAV (sensing {} m), UAVs {} apart: {}",
            d.scenario,
            d.min_spawn_gap_obstacle,
            d.sensing_radius,
            d.min_spawn_gap_uav
                .map_or("-".to_owned(), |g| format!("{g:.1} m")),
            feasible(d)
        );
    }
}
