//! Training configuration: every hyper-parameter (docs/training.md, docs/model.md) with its default, validated.

pub use maca_policy::acting::{ActingConfig, ActorUpdate, ExploreConfig, ExploreKind};
use maca_policy::{Credit, CriticArch};
use serde::{Deserialize, Serialize};

use crate::error::LearnerError;
use crate::limiter::LimiterConfig;

mod experimental;
mod overrides;
mod validate;

pub use experimental::{Experimental, LEGACY_EXPERIMENTAL_KEYS, lift_legacy_keys};
#[cfg(feature = "clap")]
pub use overrides::parsers;
pub use overrides::{SECTIONS, Setting, TrainOverrides};

/// Where the other agents' actions in the deterministic actor loss come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DpgOthers {
    /// The replayed actions (MADDPG): agent i's term is `Q(s, a_1..mu(o_i)..a_N)`, one critic
    /// row per agent and sample.
    #[default]
    Replay,
    /// The current policy's actions `mu(o_j)`, held constant: the sum over agents of their
    /// terms has the gradient of `Q(s, mu(o))`, one critic row per sample.
    Policy,
}

/// Which implementation computes the updates (the same maths; see `learner/src/trainer`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// `fused` when it supports the configuration (`critic_arch = "mlp"`, and `actor_update =
    /// "dpg"` or `"pg"` with `maca` or `none` credit) and the device is the CPU, `candle`
    /// otherwise.
    #[default]
    Auto,
    /// Flat buffers with hand-written backward passes on one CPU thread.
    Fused,
    /// candle's autograd (every configuration).
    Candle,
}

impl Backend {
    /// The name in configs, flags and reports.
    pub fn name(self) -> &'static str {
        match self {
            Backend::Auto => "auto",
            Backend::Fused => "fused",
            Backend::Candle => "candle",
        }
    }

    /// Every name, as configs and flags write them.
    pub const NAMES: [&'static str; 3] = ["auto", "fused", "candle"];
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Backend::Auto),
            "fused" => Ok(Backend::Fused),
            "candle" => Ok(Backend::Candle),
            _ => Err(format!("unknown backend '{s}': auto, fused or candle")),
        }
    }
}

/// What one critic evaluates (docs/training.md "Critic scope").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CriticScope {
    /// `local` for a scene that removes a UAV on a collision (the `swarm-N` family), `joint`
    /// otherwise; a run records the choice it made.
    #[default]
    Auto,
    /// One critic of the joint observation and action (the paper's; input and cost grow
    /// with N).
    Joint,
    /// One critic shared by every UAV, of its own observation and action, trained on each
    /// UAV's own reward (recomputed from its observation rows): the cost per sample does
    /// not depend on N, and the policy runs at any N of the same observation layout.
    Local,
}

impl CriticScope {
    /// The name in configs and reports.
    pub fn name(self) -> &'static str {
        match self {
            CriticScope::Auto => "auto",
            CriticScope::Joint => "joint",
            CriticScope::Local => "local",
        }
    }

    /// `auto` resolved for a scene that does (`removes_uavs`) or does not remove a UAV on a
    /// collision; `joint` and `local` stay.
    pub fn resolve(self, removes_uavs: bool) -> Self {
        match self {
            CriticScope::Auto if removes_uavs => CriticScope::Local,
            CriticScope::Auto => CriticScope::Joint,
            other => other,
        }
    }
}

/// Every training hyper-parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Credit assignment (`maca`, `coma`, `shapley`, `none`).
    pub credit: Credit,
    /// Actor update mode.
    pub actor_update: ActorUpdate,
    /// Discount.
    pub gamma: f64,
    /// Soft target update rate per update.
    pub tau: f64,
    /// Critic learning rate (Adam).
    pub lr_critic: f64,
    /// Actor learning rate (Adam).
    pub lr_actor: f64,
    /// Transitions per update.
    pub batch: usize,
    /// Replay capacity in transitions (at most 50 million; memory is about 1 KB per
    /// transition of 3 UAVs).
    pub replay_capacity: usize,
    /// Steps of the return in the TD target: `sum_{k<n} g^k r_{t+k} + g^n Q'(s_{t+n})`, cut at
    /// the end of an episode (1 = TD(0), the paper's and TD3's target).
    pub n_step: usize,
    /// Rate limiter.
    pub limiter: LimiterConfig,
    /// Standard deviation of the Gaussian policy (`pg`).
    pub pg_sigma: f64,
    /// Exploration on the acting side.
    pub explore: ExploreConfig,
    /// Whether EAS filters the actions during training.
    pub eas_in_training: bool,
    /// Master seed: network initialisation, sampling, environment seeds.
    pub seed: u64,
    /// Publish new actor weights every this many updates.
    pub publish_every: u64,
    /// Update the actor (and the targets) every this many critic updates (TD3's delayed
    /// policy update; 1 = every update, as in the paper's code).
    pub actor_every: u64,
    /// Standard deviation of the noise added to the target actor's actions in the TD target
    /// (TD3's target policy smoothing, clipped at 2.5 sigma; 0 = off, as in the paper).
    pub target_noise: f64,
    /// Width of the actor's hidden layers.
    pub actor_hidden: usize,
    /// Width of the critic's hidden layers.
    pub critic_hidden: usize,
    /// The critic's first layer: `mlp` (textbook MATD3) or `paper` (the paper's 32-unit branches).
    pub critic_arch: CriticArch,
    /// Two critics, the TD target from the smaller of their targets (TD3's clipped double Q).
    pub twin_critics: bool,
    /// Bound of the target smoothing noise.
    pub target_noise_clip: f64,
    /// Other agents' actions in the `dpg` actor loss.
    pub dpg_others: DpgOthers,
    /// Global gradient-norm bound of both optimisers (0 = no clipping).
    pub grad_clip: f64,
    /// Rewards are multiplied by this before the TD target (1 = unscaled).
    pub reward_scale: f64,
    /// `pg`: joint actions sampled per replayed state.
    pub pg_samples: usize,
    /// `pg`: normalise the advantages of a batch to zero mean and unit variance.
    pub pg_normalize: bool,
    /// `pg`: subtract from each agent's advantage its mean over the `pg_samples` joint actions
    /// drawn at the same state (a per-state baseline, before `pg_normalize`; needs
    /// `pg_samples >= 2`). Without it the advantages keep the state's level (for `none`, all
    /// of `Q(s, a)`), which the batch normalisation cannot remove.
    pub pg_centre: bool,
    /// `dpg`: the actor also looks at this many actions spread evenly over [-1, 1] for each
    /// agent (the others' replayed actions kept); where the first critic rates one higher
    /// than `mu(o_i)`, agent i's action gradient is the secant slope towards it instead of
    /// the local derivative (0 = off, the textbook update; otherwise 2..=33; applied in the
    /// fused backend's `dpg` update only, a notice says so elsewhere). A deterministic policy gradient only climbs the critic's local slope, so a
    /// policy that turns the wrong way around an obstacle pair stays there (docs/training.md
    /// "Where a policy fails").
    pub actor_search: usize,
    /// Both learning rates fall linearly over the run's budget (`--time-limit`, else
    /// `--steps`) to this fraction of their value at its end (1 = constant, the textbook
    /// schedule; a run without a limit keeps them constant; a resumed run's budget starts
    /// again). Meant to settle the last policy of a fixed budget.
    pub lr_anneal_to: f64,
    /// The policy the run validates, keeps under `best/` and reports as its last: the training
    /// actor itself (0), or an exponential moving average of its weights over about this many
    /// updates (16..=100,000,000; blended in every [`crate::core::AVERAGE_EVERY`] updates,
    /// a plain mean until that many blends). The workers keep acting with the training actor;
    /// checkpoints hold both (`actor.*` and `actor_avg.*`), and every reader of a checkpoint's
    /// policy (`maca eval`, `export`, `rollout`) takes the average. Meant to remove the
    /// update-to-update swing of the last policy.
    pub actor_average: u64,
    /// Settings that were measured and not adopted (docs/training.md "Experimental
    /// settings"): off by default, kept usable for ablations, out of the defaults' way
    /// (`[experimental]` in TOML, `--set train.experimental.KEY=VALUE`).
    pub experimental: Experimental,
    /// Threads of the fused backend's updates (1 = the learner's own thread, the default):
    /// the rows of every matrix product are split between them, which changes no bit of the
    /// result, so a run trains the same weights with any number; a training process then
    /// keeps about this many cores busy with updates (BENCHMARKS.md "Update threads"). Fused
    /// backend only.
    pub update_threads: usize,
    /// The implementation of the updates: `auto` (fused where supported), `fused` or
    /// `candle`.
    pub backend: Backend,
    /// What one critic evaluates: `joint` (the paper's), `local` (per UAV, shared; `dpg`
    /// with 1-step returns on the fused backend) or `auto` (`local` for scenes that remove
    /// a UAV on a collision).
    pub critic_scope: CriticScope,
    /// `critic_scope = "local"`: the nearest alive UAVs within sensing range whose
    /// observation and action each UAV's critic also reads (0 = its own only; at most 16).
    pub critic_neighbors: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            credit: Credit::Maca,
            actor_update: ActorUpdate::Dpg,
            gamma: 0.99,
            tau: 0.005,
            // TD3's 3e-4 for the critic; the actor at 1e-4 (BENCHMARKS.md, "Training
            // quality"): over 3 seeds of 5 minutes it met every goal (test failures 2 %, last
            // policies 0-4 %, never above 10 % after first reaching 5 %), where 3e-4 reached the
            // target sooner but fell back (to 45 % once) and left one seed at 8 %.
            lr_critic: 3e-4,
            lr_actor: 1e-4,
            batch: 64,
            // BENCHMARKS.md, "Replay size and n-step returns": with 100k transitions (two
            // minutes of a 3U1O run) the critic forgot collisions once the policy stopped
            // having them, and the validation curve relapsed to 19-21 % after first reaching
            // 5 %; with 1M (nothing evicted in 10 minutes) the worst after it was 4-8 % over
            // three seeds, at the same speed to the target and a higher return.
            replay_capacity: 1_000_000,
            // 3-step returns reached the target sooner (130-200k env steps) but relapsed
            // (to 29 % once) and, with the large ring, settled on lower returns (+118-125):
            // the exploration noise inside the window makes the targets pessimistic.
            n_step: 1,
            limiter: LimiterConfig::default(),
            pg_sigma: 0.1,
            explore: ExploreConfig::default(),
            // BENCHMARKS.md, "Training quality": EAS filtering the executed actions during
            // training was the old default; the textbook set-up trains without it.
            eas_in_training: false,
            seed: 0,
            publish_every: 10,
            actor_every: 2,
            target_noise: 0.2,
            actor_hidden: 256,
            critic_hidden: 256,
            critic_arch: CriticArch::Mlp,
            twin_critics: true,
            target_noise_clip: 0.5,
            dpg_others: DpgOthers::Replay,
            grad_clip: 0.0,
            reward_scale: 1.0,
            pg_samples: 4,
            pg_normalize: true,
            // Measured (BENCHMARKS.md "pg: centring the advantages per state"): 3U1O in
            // 5 minutes, best policy 41 % without, 0-2 % with (with the fused pg update).
            pg_centre: true,
            // BENCHMARKS.md, "4U2O: searching the action": with 5 actions searched the 4U2O
            // best policies failed in a median 12.5 % over six seeds (19 % without, five
            // seeds), learning the escape from two overlapping obstacles that a local gradient
            // misses on 4 of 6 seeds (1 of 5 without); 3U1O and 2U1O met their goals as before.
            actor_search: 5,
            lr_anneal_to: 1.0,
            actor_average: 0,
            experimental: Experimental::default(),
            update_threads: 1,
            backend: Backend::Auto,
            critic_scope: CriticScope::Auto,
            critic_neighbors: 0,
        }
    }
}

/// Why `critic_neighbors = k` cannot run on `scenario`, if it cannot: the neighbourhood critic
/// finds a UAV's neighbours from the ego block's `x / W`, `y / H`, so a scene without them, or
/// whose arena depends on the size each episode draws, cannot serve it (`None` for `k = 0`).
fn neighbour_search_refusal(scenario: &maca_sim::Scenario, k: usize) -> Option<String> {
    if k == 0 {
        return None;
    }
    match scenario.swarm_sizes {
        Some([lo, hi]) => Some(format!(
            "critic_neighbors = {k} needs one arena, and the scene {} draws a size in \
             {lo}..={hi} per episode (each with its own arena); set critic_neighbors = 0 or \
             train on one size (swarm-{hi})",
            scenario.name
        )),
        None if !scenario.sensing.ego_position => Some(format!(
            "critic_neighbors = {k} finds each UAV's neighbours from the ego block's position, \
             which sensing.ego_position = false leaves out; set critic_neighbors = 0 or \
             sensing.ego_position = true"
        )),
        None => None,
    }
}

impl TrainConfig {
    /// Decides what `auto` leaves to the scene (`critic_scope`: `local` where a collision
    /// removes a UAV, `joint` otherwise) and checks the result; refuses the neighbourhood
    /// critic where the ego block holds no positions of one arena (a size range, or
    /// `sensing.ego_position = false`).
    pub fn resolve_for(&mut self, scenario: &maca_sim::Scenario) -> Result<(), LearnerError> {
        let removes = scenario.on_collision == maca_sim::scenario::OnCollision::RemoveUav;
        if let Some(reason) = neighbour_search_refusal(scenario, self.critic_neighbors) {
            return Err(LearnerError::Config {
                field: "critic_neighbors".to_owned(),
                reason,
            });
        }
        let scope = self.critic_scope.resolve(removes);
        if scope != self.critic_scope {
            self.critic_scope = scope;
            self.validate()?;
        }
        Ok(())
    }

    /// Standard deviation of the acting side's exploration noise after `env_steps` environment
    /// steps (a diagnostic of what `rollout-worker`'s acting does): uniform actions during the
    /// warm-up, the Gaussian policy's sigma in `pg`, and in `dpg` the noise sigma scaled by the
    /// square root of the probability of adding it.
    pub fn explore_std(&self, env_steps: u64) -> f64 {
        if env_steps < self.explore.warmup_steps {
            // Uniform on [-1, 1].
            return 1.0 / 3f64.sqrt();
        }
        match self.actor_update {
            ActorUpdate::Pg => self.pg_sigma,
            ActorUpdate::Dpg => self.explore.sigma * self.explore.epsilon(env_steps).sqrt(),
        }
    }
}

impl From<&TrainConfig> for ActingConfig {
    /// What the acting side needs of `cfg` (the fields a worker reads from the registration's
    /// config JSON).
    fn from(cfg: &TrainConfig) -> Self {
        Self {
            seed: cfg.seed,
            actor_update: cfg.actor_update,
            explore: cfg.explore,
            pg_sigma: cfg.pg_sigma,
            eas_in_training: cfg.eas_in_training,
            actor_hidden: cfg.actor_hidden,
            critic_hidden: cfg.critic_hidden,
            critic_arch: cfg.critic_arch,
        }
    }
}

#[cfg(test)]
mod tests;
