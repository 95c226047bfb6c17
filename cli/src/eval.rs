//! `maca eval`: the Fig. 5 row of a policy over seeded episodes.

use anyhow::Result;
use maca_learner::driver::CheckpointActor;
use maca_sim::rollout::{evaluate, outcome_counts};
use maca_sim::{EpisodeMetrics, EvalReport, Scenario};

use crate::args::EvalArgs;

pub(crate) fn run(args: &EvalArgs) -> Result<()> {
    let which = if args.training_actor {
        CheckpointActor::Training
    } else {
        CheckpointActor::Deployed
    };
    let (scenario, mut policy) = crate::rollout::scenario_and_actor(
        args.scenario.as_deref(),
        args.checkpoint.as_deref(),
        args.policy.unwrap_or(crate::args::PolicyKind::Straight),
        which,
    )?;
    let scenario = args.eas.apply(&scenario)?;
    let (report, episodes) = evaluate(
        &scenario,
        policy.as_mut(),
        args.episodes as usize,
        args.first_seed,
        args.eas.is_on(),
    )?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_table(&scenario, &report, &episodes);
    }
    Ok(())
}

/// Prints the Fig. 5 row `r` of `episodes` on `scenario` as a table.
pub(crate) fn print_table(scenario: &Scenario, r: &EvalReport, episodes: &[EpisodeMetrics]) {
    let last = r.first_seed + r.episodes as u64 - 1;
    println!(
        "{} · {} · EAS {} · {} episodes (seeds {}..={last})",
        r.scenario,
        r.method,
        maca_cli::eas_flags::describe(r.eas.then(|| r.eas_reading.unwrap_or_default()), scenario),
        r.episodes,
        r.first_seed
    );
    let pm = |m: &maca_sim::MeanStd| format!("{:.2} ± {:.2}", m.mean, m.std);
    println!(
        "  failure rate (episodes) {:.1} %   (the headline: episodes that ended in a collision)",
        100.0 * r.failure_rate
    );
    print_authors_metrics(r, episodes);
    println!(
        "  min dist obstacle       {} m   (d_obs = {} m)",
        pm(&r.min_dist_obstacle),
        scenario.safety.d_obs
    );
    match &r.min_dist_uav {
        Some(m) => println!(
            "  min dist UAV            {} m   (d_v2v = {} m)",
            pm(m),
            scenario.safety.d_v2v
        ),
        None => println!("  min dist UAV            n/a (one UAV)"),
    }
    println!(
        "  energy per UAV          {:.4} ± {:.4} kJ (our model, docs/model.md, Energy model)",
        r.energy_kj.mean, r.energy_kj.std
    );
    println!(
        "  response time           {:.3} us per step, {:.3} us per UAV",
        r.response_time_s.per_step * 1e6,
        r.response_time_s.per_uav * 1e6
    );
    println!(
        "  mean return             {:.3}   ({:.3} per UAV)",
        r.mean_return,
        r.mean_return / scenario.n_uavs.max(1) as f64
    );
    println!("  mean length             {:.1} steps", r.mean_length);
    println!(
        "  EAS interventions       {:.2} per episode",
        r.mean_eas_interventions
    );
    let counts = outcome_counts(episodes)
        .iter()
        .map(|(o, c)| format!("{} {c}", format!("{o:?}").to_lowercase()))
        .collect::<Vec<_>>()
        .join(", ");
    println!("  outcomes                {counts}");
    let uav = r.min_dist_uav.as_ref().map_or("n/a".to_owned(), pm);
    println!(
        "Fig. 5 row: d_obs {} ; d_v2v {uav} | {:.0}% | {:.4} kJ | {:.6} s",
        pm(&r.min_dist_obstacle),
        100.0 * r.failure_rate,
        r.energy_kj.mean,
        r.response_time_s.per_step
    );
}

/// The authors' per-step failure rate and the per-UAV safety, labelled so that neither reads as
/// the per-episode failure rate (docs/model.md, Metrics).
fn print_authors_metrics(r: &EvalReport, episodes: &[EpisodeMetrics]) {
    let failures = episodes.iter().filter(|e| e.failed()).count();
    match (r.authors_failure_rate, r.authors_near_obstacle_steps) {
        (Some(rate), Some(near)) => println!(
            "  authors' per-step rate  {:.1} %   ({failures} collided episodes / ({near} near-obstacle steps + 1); their formula, NOT per episode, not comparable with the failure rate)",
            100.0 * rate
        ),
        _ => println!("  authors' per-step rate  n/a"),
    }
    match r.per_uav_safety {
        Some(safe) => println!(
            "  UAVs safe               {:.1} %   (UAVs in no collision, of all the episodes' UAVs)",
            100.0 * safe
        ),
        None => println!("  UAVs safe               n/a"),
    }
}
