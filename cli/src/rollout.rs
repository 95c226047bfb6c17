//! `maca rollout`: one seeded episode, optionally recorded as a trace.

use anyhow::Result;
use maca_sim::e2coop::{self, E2Coop, E2CoopConfig, Preset};
use maca_sim::rollout::{Policy, RandomPolicy, Straight, run_episode};
use maca_sim::{EpisodeMetrics, MacaEnv, Scenario};

use crate::args::{PolicyKind, RolloutArgs};

/// The scripted policy `kind`.
pub(crate) fn scripted(kind: PolicyKind) -> Box<dyn Policy> {
    match kind {
        PolicyKind::Straight => Box::new(Straight),
        PolicyKind::Random => Box::new(RandomPolicy::default()),
        PolicyKind::E2coop => Box::new(E2Coop::new(E2CoopConfig::preset(Preset::Full))),
        PolicyKind::E2coopLight => Box::new(E2Coop::new(E2CoopConfig::preset(Preset::Light))),
    }
}

/// The scenario to fly `kind` in: E2Coop's UAVs also pay for their radio (2 W each).
pub(crate) fn scenario_for(kind: PolicyKind, scenario: Scenario) -> Scenario {
    match kind {
        PolicyKind::E2coop | PolicyKind::E2coopLight => e2coop::with_comm_power(&scenario),
        PolicyKind::Straight | PolicyKind::Random => scenario,
    }
}

pub(crate) fn run(args: &RolloutArgs) -> Result<()> {
    let mut scenario = Scenario::resolve(&args.scenario)?;
    let mut policy: Box<dyn Policy> = match &args.checkpoint {
        Some(dir) => {
            let (trained_on, p) = maca_learner::driver::load_checkpoint_policy(dir)?;
            if trained_on.layout() != scenario.layout() {
                anyhow::bail!(
                    "the checkpoint was trained on '{}' (observation dimension {}); '{}' has {}",
                    trained_on.name,
                    trained_on.layout().dim,
                    scenario.name,
                    scenario.layout().dim
                );
            }
            Box::new(p)
        }
        None => {
            scenario = scenario_for(args.policy, scenario);
            scripted(args.policy)
        }
    };
    let mut env = MacaEnv::new(scenario.clone())?;
    let run = run_episode(&mut env, policy.as_mut(), args.seed, args.eas.is_on(), true)?;
    if let (Some(path), Some(trace)) = (&args.trace, &run.trace) {
        maca_learner::driver::write_json_atomically(path, trace)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&run.metrics)?);
    } else {
        print_summary(&scenario, policy.name(), args.eas.is_on(), &run.metrics);
        if let Some(path) = &args.trace {
            println!("trace written to {}", path.display());
        }
    }
    Ok(())
}

fn print_summary(scenario: &Scenario, policy: &str, eas: bool, m: &EpisodeMetrics) {
    let outcome = m
        .outcome
        .map_or("running".to_owned(), |o| format!("{o:?}").to_lowercase());
    println!(
        "{} seed {} · policy {policy} · EAS {}: {outcome} after {} steps",
        scenario.name,
        m.seed,
        if eas { "on" } else { "off" },
        m.length
    );
    println!("  return               {:.3}", m.episode_return);
    println!(
        "  min dist obstacle    {:.2} m (d_obs = {} m)",
        m.min_dist_obstacle, scenario.safety.d_obs
    );
    if let Some(d) = m.min_dist_uav {
        println!(
            "  min dist UAV         {d:.2} m (d_v2v = {} m)",
            scenario.safety.d_v2v
        );
    }
    println!(
        "  energy per UAV       {:.4} kJ (our model, docs/model.md, Energy model)",
        m.energy_kj
    );
    println!("  EAS interventions    {}", m.eas_interventions);
}
