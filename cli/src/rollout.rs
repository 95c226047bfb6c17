//! `maca rollout`: one seeded episode, optionally recorded as a trace.

use std::path::Path;

use anyhow::Result;
use maca_sim::e2coop::{self, E2Coop, E2CoopConfig, Preset};
use maca_sim::rollout::{Policy, RandomPolicy, Straight, run_episode};
use maca_sim::{EpisodeMetrics, MacaEnv, Scenario};

use maca_learner::driver::CheckpointActor;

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

/// The scenario to fly and the policy that flies it: the checkpoint's actor (on `scenario`, by
/// default the one it was trained on, refused when its observation layout differs) or the
/// scripted policy `kind` (on `scenario`, by default 3u1o).
pub(crate) fn scenario_and_policy(
    scenario: Option<&str>,
    checkpoint: Option<&Path>,
    kind: PolicyKind,
) -> Result<(Scenario, Box<dyn Policy>)> {
    scenario_and_actor(scenario, checkpoint, kind, CheckpointActor::Deployed)
}

/// [`scenario_and_policy`] with the choice of a checkpoint's actor.
pub(crate) fn scenario_and_actor(
    scenario: Option<&str>,
    checkpoint: Option<&Path>,
    kind: PolicyKind,
    which: CheckpointActor,
) -> Result<(Scenario, Box<dyn Policy>)> {
    match checkpoint {
        Some(dir) => {
            let (trained_on, policy) = maca_learner::driver::load_checkpoint_actor(dir, which)?;
            let scenario = match scenario {
                Some(s) => Scenario::resolve(s)?,
                None => trained_on.clone(),
            };
            if scenario.layout() != trained_on.layout() {
                anyhow::bail!(
                    "the checkpoint was trained on '{}' with observation layout {:?}; \
                     '{}' has {:?}, which its actor cannot read",
                    trained_on.name,
                    trained_on.layout(),
                    scenario.name,
                    scenario.layout()
                );
            }
            Ok((scenario, Box::new(policy)))
        }
        None => {
            let scenario = Scenario::resolve(scenario.unwrap_or("3u1o"))?;
            Ok((scenario_for(kind, scenario), scripted(kind)))
        }
    }
}

pub(crate) fn run(args: &RolloutArgs) -> Result<()> {
    let (scenario, mut policy) = scenario_and_policy(
        args.scenario.as_deref(),
        args.checkpoint.as_deref(),
        args.policy,
    )?;
    let scenario = args.eas.apply(&scenario)?;
    let mut env = MacaEnv::new(scenario.clone())?;
    let run = run_episode(&mut env, policy.as_mut(), args.seed, args.eas.is_on(), true)?;
    if let (Some(path), Some(trace)) = (&args.trace, &run.trace) {
        maca_learner::driver::write_json_atomically(path, trace)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&run.metrics)?);
    } else {
        let eas = maca_cli::eas_flags::describe(args.eas.reading(&scenario), &scenario);
        print_summary(&scenario, policy.name(), &eas, &run.metrics);
        if let Some(path) = &args.trace {
            println!("trace written to {}", path.display());
        }
    }
    Ok(())
}

fn print_summary(scenario: &Scenario, policy: &str, eas: &str, m: &EpisodeMetrics) {
    let outcome = m
        .outcome
        .map_or("running".to_owned(), |o| format!("{o:?}").to_lowercase());
    println!(
        "{} seed {} · policy {policy} · EAS {}: {outcome} after {} steps",
        scenario.name, m.seed, eas, m.length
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
