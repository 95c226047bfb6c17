//! Training configuration: every hyper-parameter (docs/training.md, docs/model.md) with its default, validated.

pub use maca_policy::acting::{ActingConfig, ActorUpdate, ExploreConfig, ExploreKind};
use maca_policy::{Credit, CriticArch};
use serde::{Deserialize, Serialize};

use crate::error::LearnerError;
use crate::limiter::LimiterConfig;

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
    /// Fraction of each critic batch (0 = none, below 1) trained with one random agent removed:
    /// its slot absent (presence flags, observation and action 0) in `s` and `s'`, and its share
    /// of the reward (`maca_sim::layout::reward_share`) taken out of `r`. Those are the inputs
    /// of MACA's null-agent baseline `Q(s (-) o_i, a (-) a_i)`, which otherwise never occur in
    /// replay. The episode's end is kept as it was (a collision of the removed agent still
    /// ends it). Fused backend only; needs `n_step = 1`.
    pub critic_dropout: f64,
    /// Share of each batch (0 = none, the textbook uniform replay; below 1) drawn from the
    /// last `collision_focus_steps` transitions of episodes that ended in a collision
    /// (`crate::replay`, module docs). At 4U2O the failures that decide a run are a few
    /// steps of one episode in six (docs/training.md "Where a policy fails"); uniform replay
    /// shows them rarely.
    pub collision_focus: f64,
    /// Transitions before and including a collision that the focus keeps (1..=100).
    pub collision_focus_steps: usize,
    /// Loss-adjusted prioritised replay (LAP, `crate::priority`): 0 = off (uniform replay and
    /// the squared TD loss, the default); in (0, 1], batches are drawn in proportion to
    /// `max(|TD error|, 1)^lap_alpha` (the larger of the twin critics' latest errors) and the
    /// critics minimise a Huber loss of threshold 1 instead of the squared error. The LAP
    /// paper's value is 0.4. Fused backend only.
    pub lap_alpha: f64,
    /// Mirror half of every batch's rows across the arena's horizontal midline
    /// (`crate::replay`, module docs): a symmetry of scenarios whose swarm and obstacle spawn
    /// are symmetric about it (2U1O, 4U2O; not 3U1O's triangle, refused at start).
    pub mirror: bool,
    /// Threads of the fused backend's updates (1 = the learner's own thread, the default):
    /// the rows of every matrix product are split between them, which changes no bit of the
    /// result, so a run trains the same weights with any number; a training process then
    /// keeps about this many cores busy with updates (BENCHMARKS.md "Update threads"). Fused
    /// backend only.
    pub update_threads: usize,
    /// The implementation of the updates: `auto` (fused where supported), `fused` or
    /// `candle`.
    pub backend: Backend,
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
            critic_dropout: 0.0,
            actor_average: 0,
            collision_focus: 0.0,
            collision_focus_steps: 8,
            lap_alpha: 0.0,
            mirror: false,
            update_threads: 1,
            backend: Backend::Auto,
        }
    }
}

impl TrainConfig {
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

    /// Why `actor_search` is not applied on `backend` (the one the trainer chose), if it is
    /// set and not applied: the search is built into the fused backend's `dpg` update with
    /// the replayed others only; elsewhere the update is the textbook one. A `pg` run with
    /// the default `actor_search` gets no notice: the search belongs to the deterministic
    /// gradient, and the default is `dpg`'s (`maca reproduce` would print it for every cell).
    pub fn actor_search_unused(&self, backend: Backend) -> Option<String> {
        if self.actor_search == 0
            || (self.actor_update == ActorUpdate::Pg
                && self.actor_search == Self::default().actor_search)
        {
            return None;
        }
        let mut why = Vec::new();
        if backend != Backend::Fused {
            why.push(format!("the {} backend", backend.name()));
        }
        if self.actor_update != ActorUpdate::Dpg {
            why.push("actor_update = \"pg\"".to_owned());
        }
        if self.dpg_others != DpgOthers::Replay {
            why.push("dpg_others = \"policy\"".to_owned());
        }
        (!why.is_empty()).then(|| {
            format!(
                "actor_search = {} is not applied with {}: it is built for the fused backend's \
                 dpg update with replayed others (set actor_search = 0 to silence this)",
                self.actor_search,
                why.join(" and ")
            )
        })
    }

    /// What of this configuration the fused backend does not support (`None`: it supports
    /// all of it).
    pub fn fused_unsupported(&self) -> Option<String> {
        let mut what = Vec::new();
        if self.actor_update == ActorUpdate::Pg
            && !matches!(self.credit, Credit::Maca | Credit::None)
        {
            what.push("actor_update = \"pg\" with coma or shapley credit");
        }
        if self.critic_arch != CriticArch::Mlp {
            what.push("critic_arch = \"paper\"");
        }
        (!what.is_empty()).then(|| what.join(" and "))
    }

    /// Checks every field (the first bad one is the error).
    pub fn validate(&self) -> Result<(), LearnerError> {
        self.validate_rates()?;
        self.validate_sizes()?;
        self.validate_limiter()?;
        self.validate_explore()?;
        self.validate_update()?;
        self.validate_networks()
    }

    /// Discount, target rate, learning rates and the `pg` policy's width.
    fn validate_rates(&self) -> Result<(), LearnerError> {
        unit("gamma", self.gamma, false)?;
        unit("tau", self.tau, true)?;
        for (f, v) in [
            ("lr_critic", self.lr_critic),
            ("lr_actor", self.lr_actor),
            ("pg_sigma", self.pg_sigma),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return bad(f, format!("must be in (0, 1), got {v}"));
            }
        }
        Ok(())
    }

    /// Batch, replay capacity and the return's steps.
    fn validate_sizes(&self) -> Result<(), LearnerError> {
        if self.batch == 0 || self.batch > 65_536 {
            return bad("batch", format!("must be in 1..=65536, got {}", self.batch));
        }
        if self.replay_capacity < self.batch || self.replay_capacity > crate::replay::MAX_CAPACITY {
            return bad(
                "replay_capacity",
                format!(
                    "must be between the batch ({}) and {}, got {}",
                    self.batch,
                    crate::replay::MAX_CAPACITY,
                    self.replay_capacity
                ),
            );
        }
        if !(1..=20).contains(&self.n_step) {
            return bad("n_step", format!("must be in 1..=20, got {}", self.n_step));
        }
        Ok(())
    }

    /// The rate limiter, which must not let the learner and the workers wait on each other.
    fn validate_limiter(&self) -> Result<(), LearnerError> {
        let l = &self.limiter;
        if !(l.samples_per_insert.is_finite() && l.samples_per_insert > 0.0) {
            return bad(
                "limiter.samples_per_insert",
                format!("must be > 0, got {}", l.samples_per_insert),
            );
        }
        if !(l.error_buffer.is_finite()
            && l.error_buffer >= self.batch as f64
            && l.deadlock_free(self.batch as u64))
        {
            return bad(
                "limiter.error_buffer",
                format!(
                    "must be at least the batch ({}) and at least (samples_per_insert + batch) / 2 \
                     ({}), or the learner and the workers could wait on each other for ever; got {}",
                    self.batch,
                    (l.samples_per_insert + self.batch as f64) / 2.0,
                    l.error_buffer
                ),
            );
        }
        if l.min_size < self.batch as u64 || l.min_size as usize > self.replay_capacity {
            return bad(
                "limiter.min_size",
                format!(
                    "must be between the batch and the replay capacity, got {}",
                    l.min_size
                ),
            );
        }
        Ok(())
    }

    /// The acting side's exploration.
    fn validate_explore(&self) -> Result<(), LearnerError> {
        unit("explore.eps_start", self.explore.eps_start, false)?;
        unit("explore.eps_end", self.explore.eps_end, false)?;
        if !(self.explore.sigma.is_finite() && self.explore.sigma >= 0.0) {
            return bad(
                "explore.sigma",
                format!("must be >= 0, got {}", self.explore.sigma),
            );
        }
        let rho = self.explore.correlation;
        if !(rho.is_finite() && (0.0..1.0).contains(&rho)) {
            return bad(
                "explore.correlation",
                format!("must be in [0, 1) (0 = fresh noise every step), got {rho}"),
            );
        }
        Ok(())
    }

    /// The update's schedule, target smoothing, clipping, scaling and the actor's search.
    fn validate_update(&self) -> Result<(), LearnerError> {
        if self.actor_every == 0 {
            return bad("actor_every", "must be at least 1".to_owned());
        }
        if !(self.target_noise_clip.is_finite() && (0.0..=2.0).contains(&self.target_noise_clip)) {
            return bad(
                "target_noise_clip",
                format!("must be in [0, 2], got {}", self.target_noise_clip),
            );
        }
        if !(self.grad_clip.is_finite() && self.grad_clip >= 0.0) {
            return bad(
                "grad_clip",
                format!("must be >= 0 (0 = off), got {}", self.grad_clip),
            );
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0 && self.reward_scale <= 1e3) {
            return bad(
                "reward_scale",
                format!("must be in (0, 1000], got {}", self.reward_scale),
            );
        }
        if self.pg_samples == 0 || self.pg_samples > 64 {
            return bad(
                "pg_samples",
                format!("must be in 1..=64, got {}", self.pg_samples),
            );
        }
        if self.pg_centre && self.pg_samples < 2 {
            return bad(
                "pg_centre",
                format!(
                    "needs pg_samples >= 2 (one sample per state has nothing to centre on), got \
                     pg_samples = {}",
                    self.pg_samples
                ),
            );
        }
        if !(self.target_noise.is_finite() && (0.0..=1.0).contains(&self.target_noise)) {
            return bad(
                "target_noise",
                format!("must be in [0, 1], got {}", self.target_noise),
            );
        }
        if !(self.lr_anneal_to.is_finite() && self.lr_anneal_to > 0.0 && self.lr_anneal_to <= 1.0) {
            return bad(
                "lr_anneal_to",
                format!(
                    "must be in (0, 1] (1 = constant rates), got {}",
                    self.lr_anneal_to
                ),
            );
        }
        if !(self.critic_dropout.is_finite() && (0.0..1.0).contains(&self.critic_dropout)) {
            return bad(
                "critic_dropout",
                format!(
                    "must be in [0, 1) (the fraction of a batch with one agent removed), got {}",
                    self.critic_dropout
                ),
            );
        }
        if self.critic_dropout > 0.0 && self.n_step != 1 {
            return bad(
                "critic_dropout",
                format!(
                    "needs n_step = 1 (an agent's share is taken out of one step's reward), got \
                     n_step = {}",
                    self.n_step
                ),
            );
        }
        if self.actor_average != 0 && !(16..=100_000_000).contains(&self.actor_average) {
            return bad(
                "actor_average",
                format!(
                    "must be 0 (off) or in 16..=100000000 (updates the average spans), got {}",
                    self.actor_average
                ),
            );
        }
        if !(self.collision_focus.is_finite() && (0.0..1.0).contains(&self.collision_focus)) {
            return bad(
                "collision_focus",
                format!(
                    "must be in [0, 1) (the share of a batch drawn from the transitions before \
                     collisions), got {}",
                    self.collision_focus
                ),
            );
        }
        if !(1..=100).contains(&self.collision_focus_steps) {
            return bad(
                "collision_focus_steps",
                format!("must be in 1..=100, got {}", self.collision_focus_steps),
            );
        }
        if !(self.lap_alpha.is_finite() && (0.0..=1.0).contains(&self.lap_alpha)) {
            return bad(
                "lap_alpha",
                format!(
                    "must be in [0, 1] (0 = uniform replay; the LAP paper uses 0.4), got {}",
                    self.lap_alpha
                ),
            );
        }
        if !(1..=64).contains(&self.update_threads) {
            return bad(
                "update_threads",
                format!(
                    "must be in 1..=64 (1 = the learner's own thread), got {}",
                    self.update_threads
                ),
            );
        }
        if self.actor_search == 1 || self.actor_search > 33 {
            return bad(
                "actor_search",
                format!(
                    "must be 0 (off) or in 2..=33 (actions spread over [-1, 1]), got {}",
                    self.actor_search
                ),
            );
        }
        Ok(())
    }

    /// The backend, the publishing rate, the widths and the credit method's parameters.
    fn validate_networks(&self) -> Result<(), LearnerError> {
        if self.backend == Backend::Fused
            && let Some(what) = self.fused_unsupported()
        {
            return bad(
                "backend",
                format!(
                    "the fused backend does not support {what}; use backend = \"candle\" (or \
                     \"auto\")"
                ),
            );
        }
        if self.publish_every == 0 {
            return bad("publish_every", "must be at least 1".to_owned());
        }
        if self.actor_hidden == 0 || self.critic_hidden == 0 {
            return bad(
                "actor_hidden/critic_hidden",
                "must be at least 1".to_owned(),
            );
        }
        match self.credit {
            Credit::Coma { k, sigma, .. } if k == 0 || !(sigma.is_finite() && sigma > 0.0) => {
                bad("credit", "coma needs k >= 1 and sigma > 0".to_owned())
            }
            Credit::Shapley { samples: 0, .. } => {
                bad("credit", "shapley needs samples >= 1".to_owned())
            }
            _ => Ok(()),
        }
    }
}

/// The error for a bad `field`.
fn bad(field: &str, reason: String) -> Result<(), LearnerError> {
    Err(LearnerError::Config {
        field: field.to_owned(),
        reason,
    })
}

/// Checks that `v` is in [0, 1] (`(0, 1]` with `lo_open`).
fn unit(field: &str, v: f64, lo_open: bool) -> Result<(), LearnerError> {
    let ok = v.is_finite() && v <= 1.0 && if lo_open { v > 0.0 } else { v >= 0.0 };
    if ok {
        Ok(())
    } else {
        bad(
            field,
            format!(
                "must be in {}0, 1], got {v}",
                if lo_open { "(" } else { "[" }
            ),
        )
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
mod tests {
    use super::*;

    /// A worker reads its part of the config from the JSON the learner sends at registration
    /// (`WorkerConfig.train_config_json`): both readings must agree, field for field.
    #[test]
    fn the_acting_side_reads_its_part_of_the_config_json() {
        let cfg = TrainConfig {
            seed: 9,
            actor_update: ActorUpdate::Pg,
            explore: ExploreConfig {
                kind: ExploreKind::Epsilon,
                warmup_steps: 123,
                sigma: 0.25,
                correlation: 0.5,
                ..ExploreConfig::default()
            },
            pg_sigma: 0.3,
            eas_in_training: true,
            actor_hidden: 32,
            critic_hidden: 48,
            critic_arch: CriticArch::Paper,
            ..TrainConfig::default()
        };
        let json = serde_json::to_string(&cfg).unwrap_or_default();
        let acting: Result<ActingConfig, _> = serde_json::from_str(&json);
        assert_eq!(acting.ok(), Some(ActingConfig::from(&cfg)));
    }

    #[test]
    fn the_collision_focus_must_be_a_share_and_its_steps_bounded() {
        for bad in [-0.1, 1.0, f64::INFINITY, f64::NAN] {
            let cfg = TrainConfig {
                collision_focus: bad,
                ..TrainConfig::default()
            };
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains("collision_focus") && e.contains("[0, 1)"), "{e}");
        }
        for bad in [0, 101] {
            let cfg = TrainConfig {
                collision_focus: 0.25,
                collision_focus_steps: bad,
                ..TrainConfig::default()
            };
            let e = cfg.validate().unwrap_err().to_string();
            assert!(
                e.contains("collision_focus_steps") && e.contains("1..=100"),
                "{e}"
            );
        }
        let cfg = TrainConfig {
            collision_focus: 0.25,
            collision_focus_steps: 100,
            ..TrainConfig::default()
        };
        assert!(cfg.validate().is_ok());
    }

    #[test]
    fn the_lap_exponent_must_be_in_the_unit_interval() {
        for bad in [-0.1, 1.5, f64::INFINITY, f64::NAN] {
            let cfg = TrainConfig {
                lap_alpha: bad,
                ..TrainConfig::default()
            };
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains("lap_alpha") && e.contains("[0, 1]"), "{e}");
        }
        for good in [0.0, 0.4, 1.0] {
            let cfg = TrainConfig {
                lap_alpha: good,
                ..TrainConfig::default()
            };
            assert!(cfg.validate().is_ok(), "{good}");
        }
    }

    #[test]
    fn the_noise_correlation_must_be_in_the_unit_interval() {
        for bad in [-0.1, 1.0, 1.5, f64::NAN] {
            let mut cfg = TrainConfig::default();
            cfg.explore.correlation = bad;
            let e = cfg.validate().unwrap_err().to_string();
            assert!(
                e.contains("explore.correlation") && e.contains("[0, 1)"),
                "{e}"
            );
        }
        let mut cfg = TrainConfig::default();
        cfg.explore.correlation = 0.9;
        assert!(cfg.validate().is_ok());
    }

    #[test]
    fn pg_centre_needs_two_samples_per_state() {
        let cfg = |pg_samples, pg_centre| TrainConfig {
            actor_update: ActorUpdate::Pg,
            pg_samples,
            pg_centre,
            ..TrainConfig::default()
        };
        let e = cfg(1, true).validate().unwrap_err().to_string();
        assert!(
            e.contains("pg_centre") && e.contains("pg_samples >= 2"),
            "{e}"
        );
        assert!(cfg(1, false).validate().is_ok());
        assert!(cfg(2, true).validate().is_ok());
        for bad in [0, 65] {
            let e = cfg(bad, false).validate().unwrap_err().to_string();
            assert!(e.contains("pg_samples") && e.contains("1..=64"), "{e}");
        }
        // The key parses in TOML; unknown keys are refused.
        let c: TrainConfig = toml::from_str("pg_centre = true").unwrap();
        assert!(c.pg_centre);
        assert!(toml::from_str::<TrainConfig>("pg_center = true").is_err());
    }
}
