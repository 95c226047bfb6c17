//! [`TrainConfig::validate`]: every field's range and the combinations that cannot run.

use maca_policy::Credit;

use super::{ActorUpdate, Backend, CriticScope, DpgOthers, TrainConfig};
use crate::error::LearnerError;

impl TrainConfig {
    /// Checks every field (the first bad one is the error).
    pub fn validate(&self) -> Result<(), LearnerError> {
        self.experimental.validate(self.n_step)?;
        self.validate_rates()?;
        self.validate_sizes()?;
        self.validate_limiter()?;
        self.validate_explore()?;
        self.validate_update()?;
        self.validate_networks()?;
        self.validate_scope()
    }

    /// What the per-UAV critic (`critic_scope = "local"`) computes: the deterministic update
    /// with 1-step returns, on the fused backend (the rewards of each UAV are recomputed
    /// from its observation rows one step apart, so a longer return has no per-UAV reward to
    /// sum, and the `pg` credit methods compare joint actions).
    fn validate_scope(&self) -> Result<(), LearnerError> {
        if self.critic_neighbors > 16 {
            return bad(
                "critic_neighbors",
                format!("must be in 0..=16, got {}", self.critic_neighbors),
            );
        }
        if self.critic_scope != CriticScope::Local {
            return Ok(());
        }
        let refuse = |field: &str, what: String| {
            bad(
                field,
                format!(
                    "critic_scope = \"local\" (the per-UAV critic) {what}; or set \
                     critic_scope = \"joint\""
                ),
            )
        };
        if self.actor_update != ActorUpdate::Dpg {
            return refuse(
                "actor_update",
                "trains the deterministic update only: set actor_update = \"dpg\"".to_owned(),
            );
        }
        if self.n_step != 1 {
            return refuse(
                "n_step",
                format!("needs 1-step returns: set n_step = 1 (got {})", self.n_step),
            );
        }
        if self.experimental.lap_alpha > 0.0 {
            return refuse(
                "experimental.lap_alpha",
                "keeps no per-row TD errors for prioritised replay: set \
                 experimental.lap_alpha = 0"
                    .to_owned(),
            );
        }
        if self.backend == Backend::Candle {
            return refuse(
                "backend",
                "runs on the fused backend: set backend = \"fused\" or \"auto\"".to_owned(),
            );
        }
        Ok(())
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
        self.validate_schedule()
    }

    /// The learning-rate schedule, the averaged actor, the update threads and the action
    /// search.
    fn validate_schedule(&self) -> Result<(), LearnerError> {
        if !(self.lr_anneal_to.is_finite() && self.lr_anneal_to > 0.0 && self.lr_anneal_to <= 1.0) {
            return bad(
                "lr_anneal_to",
                format!(
                    "must be in (0, 1] (1 = constant rates), got {}",
                    self.lr_anneal_to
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
        if !(1..=64).contains(&self.update_threads) {
            return bad(
                "update_threads",
                format!(
                    "must be in 1..=64 (1 = the learner's own thread), got {}",
                    self.update_threads
                ),
            );
        }
        if self.actor_update == ActorUpdate::Dpg
            && self.actor_search > 0
            && self.dpg_others != DpgOthers::Replay
        {
            return bad(
                "actor_search",
                format!(
                    "searches each agent's action with the others' replayed actions kept: it \
                     needs dpg_others = \"replay\"; set actor_search = 0 for dpg_others = \
                     \"policy\" (got actor_search = {})",
                    self.actor_search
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
        // What the chosen backend does not compute is refused here, before a run claims its
        // folder (the trainer checks again for the device it is given).
        self.check(&crate::trainer::caps_for(self))?;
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
pub(super) fn bad(field: &str, reason: String) -> Result<(), LearnerError> {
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
