//! One full update (docs/training.md, with the TD3 machinery of BENCHMARKS.md "Training quality"):
//! the critic(s) by TD(0) against the target critic(s) and target actor, the actor step, and
//! soft target updates.
//!
//! - Critic: `y = s_r r + gamma (1 - terminated) min_k Q'_k(s', clip(mu'(o') + eps))` (with
//!   `n_step > 1`, `r` is the m-step return from replay and `gamma` becomes `gamma^m`) with
//!   `eps ~ N(0, target_noise^2)` clipped to `target_noise_clip` (TD3's target smoothing; the
//!   min over two critics when `twin_critics`).
//! - Actor, every `actor_every` critic steps, then the targets (TD3's delayed update):
//!   - `dpg`: agent i's term moves only through its own action a_i = mu(o_i); the other
//!     agents' actions are the replayed ones (`dpg_others = replay`, MADDPG) or the current
//!     policy's held constant (`policy`). A baseline that does not depend on a_i adds nothing
//!     to that gradient, so in `dpg` the loss is `-sum_i Q(s, a^(i))` for every credit method
//!     (the test `dpg_gradient_is_the_same_for_every_credit` checks this against the explicit
//!     advantages): the counterfactual rows, whose inputs (presence flags 0) never occur in
//!     replay, are not evaluated at all.
//!   - `pg` (paper Eq. 3): `pg_samples` fresh joint actions per replayed state from
//!     `N(mu(o), pg_sigma^2)`, the credit method's advantages at each, optionally centred
//!     per state over the samples (`pg_centre`) and normalised over the batch, loss
//!     `-mean(sum_i log pi(a_i|o_i) stopgrad(A_i))`.

//!
//! Two backends compute it ([`Backend`]): [`FusedTrainer`] (flat buffers, hand-written
//! backward passes, one thread: the default where it applies) and [`CandleTrainer`] (candle's
//! autograd: every configuration, and the reference the fused one is tested against).
//! [`Trainer`] is the one the rest of the learner holds. With `critic_scope = "local"` it is a
//! [`LocalTrainer`]: the fused update for one agent, on every UAV's own rows of the joint
//! batch (one critic shared by the UAVs, of their own observation and action).

mod candle;
mod caps;
#[cfg(test)]
mod digests;
mod fused;
mod local;

pub use candle::{CandleTrainer, dpg_loss};
pub use caps::{Caps, Unsupported};
pub use fused::FusedTrainer;
pub use local::{AgentTerms, LocalTrainer};

use candle_core::Device;
use maca_policy::{NetConfig, PlainActor, weights};
use maca_sim::rng::SeedRng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::config::{Backend, CriticScope, TrainConfig};
use crate::error::LearnerError;
use crate::replay::Batch;

/// What one update measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Losses {
    /// Critic MSE against the TD target (the first critic).
    pub critic: f32,
    /// Actor loss (of the last actor step).
    pub actor: f32,
    /// Mean Q(s, a) over the batch.
    pub q_mean: f32,
    /// Mean |Q(s, a) - y| over the batch (first critic).
    pub td_abs: f32,
    /// Critic gradient norm before clipping.
    pub critic_grad_norm: f32,
    /// Actor gradient norm before clipping (of the last actor step).
    pub actor_grad_norm: f32,
    /// Fraction of the batch's greedy actions with |mu| > 0.95 (of the last actor step).
    pub saturated: f32,
    /// `actor_search`: fraction of the (sample, agent) rows of the last actor step where a
    /// searched action beat `mu(o_i)` under the first critic (0 when the search is off).
    pub search_share: f32,
    /// `pg`: the standard deviation of the advantages of the last actor step, after centring
    /// per state (`pg_centre`) and before the batch normalisation: how noisy the credit
    /// signal is (lower is better at the same learning signal). 0 for `dpg`.
    pub adv_std: f32,
    /// Fraction of the batch's rows that end their episode by a termination (a collision or
    /// a cleared arena): how often replay shows the critic an episode's end (uniform replay:
    /// about one row in an episode's length; more with `lap_alpha` or `collision_focus`).
    pub batch_terminal: f32,
}

/// Prefixes of the optimisers' state in a checkpoint buffer.
pub(crate) const ADAM_ACTOR: &str = "adam_actor.";
pub(crate) const ADAM_CRITIC: &str = "adam_critic.";

/// `out[k] = clamp(sigma z_k, -clip, clip)` with `z_k` standard normal draws from `rng`, in
/// order (both backends draw the target smoothing noise this way, so they see the same noise).
pub(crate) fn noise(rng: &mut SeedRng, sigma: f64, clip: f64, out: &mut [f32]) {
    for o in out {
        *o = (sigma * maca_sim::rng::standard_normal(rng)).clamp(-clip, clip) as f32;
    }
}

/// The mean and the standard deviation of `adv` (both accumulated in `f64`): the spread of
/// the `pg` advantages both backends report as `Losses::adv_std`, and the fused backend's
/// normalisation.
pub(crate) fn mean_and_std(adv: &[f32]) -> (f64, f32) {
    let len = adv.len().max(1) as f64;
    let mean = adv.iter().map(|a| f64::from(*a)).sum::<f64>() / len;
    let var = adv
        .iter()
        .map(|a| (f64::from(*a) - mean).powi(2))
        .sum::<f64>()
        / len;
    (mean, var.sqrt() as f32)
}

/// What every backend keeps the same way: the configuration, the network sizes, the swarm
/// size, the update count and the generator of the update's noise (target smoothing, `pg`'s
/// samples, `critic_dropout`'s agents), seeded the same way on both so that they draw the
/// same numbers in the same order.
#[derive(Debug, Clone)]
pub struct Common {
    /// The configuration (validated).
    pub cfg: TrainConfig,
    /// Network sizes.
    pub net: NetConfig,
    /// UAVs per transition.
    pub n: usize,
    /// Updates done.
    pub updates: u64,
    /// The update's generator.
    pub rng: SeedRng,
}

impl Common {
    /// The shared state of a fresh trainer for `n` UAVs with `obs_dim` observation values
    /// (the configuration is validated here, once).
    pub fn new(cfg: &TrainConfig, n: usize, obs_dim: usize) -> Result<Self, LearnerError> {
        cfg.validate()?;
        Ok(Self {
            cfg: cfg.clone(),
            net: NetConfig {
                actor_hidden: cfg.actor_hidden,
                critic_hidden: cfg.critic_hidden,
                critic_arch: cfg.critic_arch,
                ..NetConfig::paper(obs_dim, n)
            },
            n,
            updates: 0,
            rng: SeedRng::seed_from_u64(maca_sim::rng::derive_seed(&[cfg.seed, 17])),
        })
    }

    /// Whether the update about to run steps the actor and the targets (every
    /// `actor_every`-th, TD3's delayed update).
    pub fn actor_turn(&self) -> bool {
        (self.updates + 1).is_multiple_of(self.cfg.actor_every)
    }

    /// The gradient-norm bound of both optimisers (`None`: no clipping).
    pub fn grad_clip(&self) -> Option<f64> {
        (self.cfg.grad_clip > 0.0).then_some(self.cfg.grad_clip)
    }
}

/// One implementation of the update: the networks, their targets and optimisers, and the
/// maths of one update. What it can compute is its [`Caps`]; a configuration it cannot is
/// refused once, by [`TrainConfig::check`], before it is built.
pub trait TrainerBackend: Send + std::fmt::Debug {
    /// What this backend computes.
    fn caps() -> Caps
    where
        Self: Sized;
    /// Which backend this is.
    fn kind(&self) -> Backend;
    /// The shared state.
    fn common(&self) -> &Common;
    /// The shared state, to change.
    fn common_mut(&mut self) -> &mut Common;
    /// Sets the optimisers' learning rates.
    fn set_learning_rates(&mut self, actor: f64, critic: f64);
    /// One update on `batch`: critic(s), and on every `actor_every`-th update the actor and
    /// the targets; counts the update in [`Common::updates`].
    fn update(&mut self, batch: &Batch) -> Result<Losses, LearnerError>;
    /// The actor's weights as safetensors bytes (what workers receive).
    fn actor_bytes(&self) -> Result<Vec<u8>, LearnerError>;
    /// The actor's current weights as a plain actor (by default through
    /// [`TrainerBackend::actor_bytes`]).
    fn plain_actor(&self) -> Result<PlainActor, LearnerError> {
        Ok(weights::plain_actor_from_bytes(
            &self.common().net,
            &self.actor_bytes()?,
        )?)
    }
    /// Every network and both optimisers' moments as one safetensors buffer (the same names
    /// and shapes on every backend).
    fn all_bytes(&self) -> Result<Vec<u8>, LearnerError>;
    /// Loads every network from a checkpoint buffer (written by any backend); checked before
    /// anything changes. `Ok(false)` when it holds no optimiser state.
    fn load_all_bytes(&mut self, bytes: &[u8]) -> Result<bool, LearnerError>;
    /// `Q_1(s, mu(o)) / reward_scale` for joint observations `[rows, n, dim]`.
    fn q_greedy(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>, LearnerError>;
    /// `lap_alpha`: each row's TD error of the last update, for the replay's priorities
    /// (`None` when prioritised replay is off).
    fn td_errors(&self) -> Option<&[f32]> {
        None
    }
    /// Updates done.
    fn updates(&self) -> u64 {
        self.common().updates
    }
    /// Network sizes.
    fn net_config(&self) -> NetConfig {
        self.common().net
    }
    /// Sets both learning rates to `scale` times the configured ones (`lr_anneal_to`).
    fn set_lr_scale(&mut self, scale: f64) {
        let cfg = &self.common().cfg;
        let (a, c) = (cfg.lr_actor * scale, cfg.lr_critic * scale);
        self.set_learning_rates(a, c);
    }
    /// What the per-UAV critic needs of the scene (the joint critics read the replayed
    /// global reward and ignore it).
    fn set_agent_terms(&mut self, _terms: AgentTerms) {}
}

/// The capabilities of the backend [`Trainer::new`] takes for `cfg` on the CPU.
pub fn caps_for(cfg: &TrainConfig) -> Caps {
    let fused = FusedTrainer::caps();
    if cfg.critic_scope == CriticScope::Local {
        return LocalTrainer::caps();
    }
    match cfg.backend {
        Backend::Fused => fused,
        Backend::Auto if cfg.unsupported(&fused).is_empty() => fused,
        Backend::Auto | Backend::Candle => CandleTrainer::caps(),
    }
}

/// The trainer the rest of the learner holds: the backend `TrainConfig::backend` chose.
#[derive(Debug)]
pub struct Trainer(Box<dyn TrainerBackend>);

impl Trainer {
    /// Fresh networks for `n` UAVs with `obs_dim` observation values, initialised from
    /// `cfg.seed` (the same weights on both backends); targets start as copies. `backend =
    /// auto` takes the fused backend when it computes all of `cfg` and `device` is the CPU,
    /// candle otherwise; a backend that cannot compute `cfg` is refused by setting.
    pub fn new(
        cfg: &TrainConfig,
        n: usize,
        obs_dim: usize,
        device: Device,
    ) -> Result<Self, LearnerError> {
        cfg.validate()?;
        let cpu = matches!(device, Device::Cpu);
        if cfg.critic_scope == CriticScope::Local {
            if !cpu {
                return Err(LearnerError::Config {
                    field: "critic_scope".to_owned(),
                    reason: "the per-UAV critic runs on the fused CPU backend; use the CPU \
                             or critic_scope = \"joint\""
                        .to_owned(),
                });
            }
            return Ok(Self(Box::new(LocalTrainer::new(cfg, n, obs_dim)?)));
        }
        let fused = cpu && cfg.unsupported(&FusedTrainer::caps()).is_empty();
        let backend = match cfg.backend {
            Backend::Auto if fused => Backend::Fused,
            Backend::Auto => Backend::Candle,
            b => b,
        };
        match backend {
            Backend::Fused if !cpu => Err(LearnerError::Config {
                field: "backend".to_owned(),
                reason: "the fused backend runs on the CPU only; use backend = \"candle\" for \
                         another device"
                    .to_owned(),
            }),
            // Each backend's constructor checks `cfg` against its own `Caps`.
            Backend::Fused => Ok(Self(Box::new(FusedTrainer::new(cfg, n, obs_dim)?))),
            _ => Ok(Self(Box::new(CandleTrainer::new(cfg, n, obs_dim, device)?))),
        }
    }

    /// Sets both learning rates to `scale` times the configured ones (`lr_anneal_to`).
    pub fn set_lr_scale(&mut self, scale: f64) {
        self.0.set_lr_scale(scale);
    }

    /// What the per-UAV critic needs of the scene (ignored by the joint critics).
    pub fn set_agent_terms(&mut self, terms: AgentTerms) {
        self.0.set_agent_terms(terms);
    }

    /// The backend in use (`fused` or `candle`).
    pub fn backend(&self) -> Backend {
        self.0.kind()
    }

    /// Network sizes.
    pub fn net_config(&self) -> NetConfig {
        self.0.common().net
    }

    /// Updates done.
    pub fn updates(&self) -> u64 {
        self.0.common().updates
    }

    /// Sets the update counter (when resuming).
    pub fn set_updates(&mut self, updates: u64) {
        self.0.common_mut().updates = updates;
    }

    /// The actor's weights as safetensors bytes (what workers receive).
    pub fn actor_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        self.0.actor_bytes()
    }

    /// The actor's current weights as a plain actor.
    pub fn plain_actor(&self) -> Result<PlainActor, LearnerError> {
        self.0.plain_actor()
    }

    /// Every network and both optimisers' moments as one safetensors buffer (the same names
    /// and shapes on both backends).
    pub fn all_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        self.0.all_bytes()
    }

    /// Loads every network from a checkpoint buffer (written by either backend); checked
    /// before anything changes. `Ok(false)` when it holds no optimiser state.
    pub fn load_all_bytes(&mut self, bytes: &[u8]) -> Result<bool, LearnerError> {
        self.0.load_all_bytes(bytes)
    }

    /// `Q_1(s, mu(o)) / reward_scale` for joint observations `[rows, n, dim]`.
    pub fn q_greedy(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>, LearnerError> {
        self.0.q_greedy(obs, rows)
    }

    /// One update on `batch`: critic(s), and on every `actor_every`-th update the actor and
    /// the targets.
    pub fn update(&mut self, batch: &Batch) -> Result<Losses, LearnerError> {
        self.0.update(batch)
    }

    /// `lap_alpha`: each row's TD error of the last update, for the replay's priorities
    /// (`None` when prioritised replay is off).
    pub fn td_errors(&self) -> Option<&[f32]> {
        self.0.td_errors()
    }
}

/// A batch of uniform random transitions of `n` UAVs with `d` observation values (the
/// backends' comparison tests and the pinned digests): every `terminal_every`-th row
/// terminated, discount 0.99 elsewhere.
#[cfg(test)]
pub(crate) fn random_batch(
    rng: &mut impl rand::Rng,
    b: usize,
    (n, d): (usize, usize),
    terminal_every: usize,
) -> Batch {
    let mut u = |len: usize, lim: f32| -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-lim..lim)).collect()
    };
    let (obs, next_obs, actions, rewards) = (
        u(b * n * d, 1.0),
        u(b * n * d, 1.0),
        u(b * n, 1.0),
        u(b, 2.0),
    );
    let terminated: Vec<f32> = (0..b)
        .map(|k| if k % terminal_every == 0 { 1.0 } else { 0.0 })
        .collect();
    let discount = terminated.iter().map(|t| 0.99 * (1.0 - t)).collect();
    Batch {
        b,
        obs,
        actions,
        rewards,
        next_obs,
        terminated,
        discount,
        slots: Vec::new(),
    }
}

/// The small fast-learning configuration of both backends' TD-target tests: batches of 8 of
/// one transition, gamma 0.5, the target network copied at every update, the actor all but
/// frozen.
#[cfg(test)]
pub(crate) fn constant_transition_config() -> TrainConfig {
    TrainConfig {
        gamma: 0.5,
        tau: 1.0,
        lr_critic: 3e-3,
        lr_actor: 1e-6,
        batch: 8,
        replay_capacity: 8,
        limiter: crate::limiter::LimiterConfig {
            samples_per_insert: 1.0,
            min_size: 8,
            error_buffer: 8.0,
        },
        actor_hidden: 16,
        critic_hidden: 16,
        // The same configuration on both backends (candle has no action search).
        actor_search: 0,
        ..TrainConfig::default()
    }
}
