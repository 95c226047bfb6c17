//! Running episodes with a policy: scripted baselines, the episode runner and the evaluator.
//!
//! A [`Policy`] maps the environment's current observations to a joint action; the runner
//! optionally filters it with EAS, times the decision (policy plus EAS: the paper's response
//! time), records a [`Trace`] when asked, and returns the episode's metrics. [`evaluate`] runs
//! seeds `first_seed .. first_seed + episodes` and aggregates them into the Fig. 5 row.

use std::time::Instant;

use crate::rng::FastRng;
use rand::{Rng, SeedableRng};

use crate::env::{MacaEnv, Outcome};
use crate::error::SimError;
use crate::metrics::{EpisodeMetrics, EvalReport};
use crate::rng::{derive_seed, purpose};
use crate::scenario::Scenario;
use crate::trace::{Trace, TraceStep};

/// Something that picks the joint action of a swarm.
pub trait Policy {
    /// Name used in reports.
    fn name(&self) -> &str;
    /// Called after each reset, with the episode's seed.
    fn begin_episode(&mut self, _seed: u64) {}
    /// Writes one action in [-1, 1] per UAV into `actions`, from `env.observations()` (or any
    /// other state the policy is allowed to see).
    fn act(&mut self, env: &MacaEnv, actions: &mut [f32]);
    /// The path each UAV plans to fly from here, as points `[x, y]` (empty where it plans
    /// none), recorded in traces and drawn by `maca plot trajectory`. Most policies plan
    /// nothing: the default is no paths at all.
    fn planned_arcs(&self) -> Vec<Vec<[f64; 2]>> {
        Vec::new()
    }
}

/// Flies the pre-planned path: every action 0.
#[derive(Debug, Clone, Copy, Default)]
pub struct Straight;

impl Policy for Straight {
    fn name(&self) -> &str {
        "straight"
    }
    fn act(&mut self, _env: &MacaEnv, actions: &mut [f32]) {
        actions.fill(0.0);
    }
}

/// Uniform random actions in [-1, 1], seeded from the episode seed.
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: FastRng,
}

impl Default for RandomPolicy {
    fn default() -> Self {
        Self {
            rng: FastRng::seed_from_u64(0),
        }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }
    fn begin_episode(&mut self, seed: u64) {
        self.rng = FastRng::seed_from_u64(derive_seed(&[seed, purpose::RANDOM_POLICY]));
    }
    fn act(&mut self, _env: &MacaEnv, actions: &mut [f32]) {
        for a in actions {
            *a = self.rng.random_range(-1.0f32..=1.0);
        }
    }
}

/// One finished episode.
#[derive(Debug, Clone)]
pub struct EpisodeRun {
    /// Its metrics.
    pub metrics: EpisodeMetrics,
    /// Seconds spent in the policy and EAS.
    pub decide_secs: f64,
    /// Control steps decided.
    pub decide_steps: u64,
    /// The trace, when one was asked for.
    pub trace: Option<Trace>,
}

/// Runs the episode `seed` to its end.
pub fn run_episode(
    env: &mut MacaEnv,
    policy: &mut dyn Policy,
    seed: u64,
    use_eas: bool,
    record: bool,
) -> Result<EpisodeRun, SimError> {
    let n = env.n_uavs();
    env.reset(seed);
    policy.begin_episode(seed);
    let mut actions = vec![0.0f32; n];
    let mut proposed = vec![0.0f32; n];
    let mut changed = vec![false; n];
    let mut steps = Vec::new();
    if record {
        steps.push(TraceStep::capture(
            env, 0.0, false, &actions, &proposed, &changed,
        ));
    }
    let mut decide_secs = 0.0;
    let mut decide_steps = 0u64;
    let outcome = loop {
        let started = Instant::now();
        policy.act(env, &mut proposed);
        actions.copy_from_slice(&proposed);
        if use_eas {
            env.apply_eas(&mut actions, &mut changed);
        }
        decide_secs += started.elapsed().as_secs_f64();
        decide_steps += 1;
        let step = env.step(&actions)?;
        let (reward, collided, outcome) = (step.reward, !step.collisions.is_empty(), step.outcome);
        if record {
            let mut step = TraceStep::capture(env, reward, collided, &actions, &proposed, &changed);
            step.planned_arcs = policy.planned_arcs();
            steps.push(step);
        }
        if let Some(o) = outcome {
            break o;
        }
    };
    let trace = record.then(|| Trace {
        scenario: env.scenario().clone(),
        seed,
        dt: env.scenario().dt,
        outcome,
        steps,
    });
    Ok(EpisodeRun {
        metrics: env.episode_metrics(),
        decide_secs,
        decide_steps,
        trace,
    })
}

/// Evaluates `policy` on seeds `first_seed .. first_seed + episodes`.
pub fn evaluate(
    scenario: &Scenario,
    policy: &mut dyn Policy,
    episodes: usize,
    first_seed: u64,
    use_eas: bool,
) -> Result<(EvalReport, Vec<EpisodeMetrics>), SimError> {
    evaluate_with(scenario, policy, episodes, first_seed, use_eas, &mut |_| {})
}

/// Where an evaluation stands after an episode: for progress reports.
#[derive(Debug, Clone, Copy)]
pub struct EvalProgress<'a> {
    /// The episodes run so far.
    pub episodes: &'a [EpisodeMetrics],
    /// Seconds spent deciding (policy and EAS) so far.
    pub decide_secs: f64,
    /// Control steps decided so far.
    pub decide_steps: u64,
}

/// [`evaluate`], calling `on_episode` after every episode.
pub fn evaluate_with(
    scenario: &Scenario,
    policy: &mut dyn Policy,
    episodes: usize,
    first_seed: u64,
    use_eas: bool,
    on_episode: &mut dyn FnMut(&EvalProgress<'_>),
) -> Result<(EvalReport, Vec<EpisodeMetrics>), SimError> {
    let count = episodes as u64;
    if first_seed.checked_add(count.saturating_sub(1)).is_none() {
        return Err(SimError::SeedRange {
            first_seed,
            episodes: count,
        });
    }
    let mut env = MacaEnv::new(scenario.clone())?;
    let mut all = Vec::with_capacity(episodes);
    let (mut secs, mut steps) = (0.0, 0u64);
    for k in 0..count {
        let run = run_episode(&mut env, policy, first_seed + k, use_eas, false)?;
        secs += run.decide_secs;
        steps += run.decide_steps;
        all.push(run.metrics);
        on_episode(&EvalProgress {
            episodes: &all,
            decide_secs: secs,
            decide_steps: steps,
        });
    }
    let mut report = EvalReport::from_episodes(
        &scenario.name,
        policy.name(),
        use_eas,
        scenario.n_uavs,
        &all,
        secs,
        steps,
    );
    report.eas_reading = use_eas.then_some(scenario.eas.reading);
    Ok((report, all))
}

/// Counts outcomes, for summaries.
pub fn outcome_counts(episodes: &[EpisodeMetrics]) -> [(Outcome, usize); 3] {
    let count = |o| episodes.iter().filter(|e| e.outcome == Some(o)).count();
    [
        (Outcome::Collision, count(Outcome::Collision)),
        (Outcome::Cleared, count(Outcome::Cleared)),
        (Outcome::Timeout, count(Outcome::Timeout)),
    ]
}
