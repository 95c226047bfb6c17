//! The driver's evaluations: the periodic validation with its diagnostics, greedy test-seed
//! evaluations of actor weights, and loading a checkpoint's policy.

use std::path::Path;

use maca_policy::plain::ActorPolicy;
use maca_policy::{PlainActor, weights};
use maca_sim::rollout::{Policy, evaluate};
use maca_sim::{EvalReport, MacaEnv, Scenario};

use super::net_config;
use crate::average::AVERAGE_PREFIX;
use crate::checkpoint;
use crate::core::LearnerCore;
use crate::error::LearnerError;

/// A validation evaluation with the diagnostics that say why a policy is where it is.
#[derive(Debug, Clone)]
pub struct Validation {
    /// The Fig. 5 row of the greedy policy (no EAS).
    pub report: EvalReport,
    /// Mean discounted return (the run's gamma, unscaled reward) from the first state.
    pub mc_return: f64,
    /// Mean critic estimate `Q(s0, mu(s0))` of the same first states, in unscaled reward
    /// units: above `mc_return` is over-estimation.
    pub q_s0: f64,
    /// Mean over episodes and UAVs of `|y - y0|` at the episode's end, metres: large means the
    /// policy left its lane (fleeing).
    pub final_lateral_m: f64,
    /// Fraction of greedy actions with |a| > 0.95.
    pub saturated: f64,
}

/// Evaluates the core's deployed policy ([`LearnerCore::deployed_actor`]: the training
/// actor, or its average with `actor_average`) greedily (no EAS) on `episodes` seeded episodes
/// from `first_seed`, with the critic's estimate of each first state (under the training
/// actor's actions, the critic's own target policy).
pub fn validate(
    scenario: &Scenario,
    core: &LearnerCore,
    name: &str,
    first_seed: u64,
    episodes: usize,
    gamma: f64,
) -> Result<Validation, LearnerError> {
    let trainer = core.trainer();
    let mut policy = ActorPolicy::new(core.deployed_actor()?, name);
    let mut env = MacaEnv::new(scenario.clone())?;
    let n = env.n_uavs();
    let mut actions = vec![0.0f32; n];
    let (mut first_obs, mut all) = (Vec::new(), Vec::with_capacity(episodes));
    let (mut disc, mut lateral, mut saturated, mut decisions) = (0.0, 0.0, 0u64, 0u64);
    for k in 0..episodes as u64 {
        let seed = first_seed + k;
        first_obs.extend_from_slice(env.reset(seed));
        policy.begin_episode(seed);
        let mut g = 1.0;
        loop {
            policy.act(&env, &mut actions);
            saturated += actions.iter().filter(|a| a.abs() > 0.95).count() as u64;
            decisions += n as u64;
            let step = env.step(&actions)?;
            disc += g * step.reward;
            g *= gamma;
            if step.outcome.is_some() {
                break;
            }
        }
        lateral += env
            .uavs()
            .iter()
            .map(|u| (u.pos.y - u.start.y).abs())
            .sum::<f64>()
            / n.max(1) as f64;
        all.push(env.episode_metrics());
    }
    let count = episodes.max(1) as f64;
    let q = trainer.q_greedy(&first_obs, episodes)?;
    let report = EvalReport::from_episodes(&scenario.name, name, false, n, &all, 0.0, 0);
    Ok(Validation {
        report,
        mc_return: disc / count,
        q_s0: q.iter().map(|&x| f64::from(x)).sum::<f64>() / count,
        final_lateral_m: lateral / count,
        saturated: saturated as f64 / decisions.max(1) as f64,
    })
}

/// Evaluates `actor` greedily on `episodes` seeded episodes from `first_seed`.
pub fn greedy_eval(
    scenario: &Scenario,
    actor: PlainActor,
    name: &str,
    eas: bool,
    (first_seed, episodes): (u64, usize),
) -> Result<EvalReport, LearnerError> {
    let mut policy = ActorPolicy::new(actor, name);
    Ok(evaluate(scenario, &mut policy, episodes, first_seed, eas)?.0)
}

/// Which actor of a checkpoint to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CheckpointActor {
    /// The run's policy: the averaged actor where `actor_average` kept one, else the
    /// training actor.
    #[default]
    Deployed,
    /// The training actor (`actor.*`), also where an average is stored.
    Training,
}

/// Loads the greedy policy of a checkpoint: `(scenario it was trained on, policy)`, the
/// deployed actor ([`CheckpointActor::Deployed`]).
pub fn load_checkpoint_policy(path: &Path) -> Result<(Scenario, ActorPolicy), LearnerError> {
    load_checkpoint_actor(path, CheckpointActor::Deployed)
}

/// [`load_checkpoint_policy`] with the choice of actor.
pub fn load_checkpoint_actor(
    path: &Path,
    which: CheckpointActor,
) -> Result<(Scenario, ActorPolicy), LearnerError> {
    let loaded = checkpoint::load_latest(path)?;
    for s in &loaded.skipped {
        tracing::warn!("skipped a damaged checkpoint: {s}");
    }
    let meta = &loaded.meta;
    let net = net_config(&meta.config, &meta.scenario);
    let tensors = weights::from_bytes(&loaded.weights, &candle_core::Device::Cpu)?;
    // The run's deployed policy: the averaged actor where `actor_average` kept one.
    let averaged = tensors.keys().any(|k| k.starts_with(AVERAGE_PREFIX));
    let prefix = if averaged && which == CheckpointActor::Deployed {
        AVERAGE_PREFIX
    } else {
        "actor."
    };
    let actor = PlainActor::from_tensors(&net, |name| {
        tensors.get(&format!("{prefix}{name}")).cloned()
    })
    .map_err(|e| LearnerError::Checkpoint {
        path: loaded.dir.display().to_string(),
        reason: format!("actor weights ({prefix}*): {e}"),
    })?;
    Ok((
        meta.scenario.clone(),
        ActorPolicy::new(actor, meta.config.credit.name()),
    ))
}
