//! Settings that were measured and not adopted: each one off by default, kept so that an
//! ablation can be rerun, and out of the defaults' way in `[experimental]` (docs/training.md
//! "Experimental settings" has what each did). Before this table existed they were top-level
//! keys of the training table; a config or checkpoint written then is read with
//! [`lift_legacy_keys`].

use serde::{Deserialize, Serialize};

use super::validate::bad;
use crate::error::LearnerError;

/// The settings of `[experimental]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Experimental {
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
}

impl Default for Experimental {
    fn default() -> Self {
        Self {
            critic_dropout: 0.0,
            collision_focus: 0.0,
            collision_focus_steps: 8,
            lap_alpha: 0.0,
            mirror: false,
        }
    }
}

/// The keys that were top-level keys of the training table before `[experimental]`.
pub const LEGACY_EXPERIMENTAL_KEYS: [&str; 5] = [
    "critic_dropout",
    "collision_focus",
    "collision_focus_steps",
    "lap_alpha",
    "mirror",
];

impl Experimental {
    /// Checks every field; `n_step` is the run's return length.
    pub(super) fn validate(&self, n_step: usize) -> Result<(), LearnerError> {
        if !(self.critic_dropout.is_finite() && (0.0..1.0).contains(&self.critic_dropout)) {
            return bad(
                "experimental.critic_dropout",
                format!(
                    "must be in [0, 1) (the fraction of a batch with one agent removed), got {}",
                    self.critic_dropout
                ),
            );
        }
        if self.critic_dropout > 0.0 && n_step != 1 {
            return bad(
                "experimental.critic_dropout",
                format!(
                    "needs n_step = 1 (an agent's share is taken out of one step's reward), got \
                     n_step = {n_step}"
                ),
            );
        }
        if !(self.collision_focus.is_finite() && (0.0..1.0).contains(&self.collision_focus)) {
            return bad(
                "experimental.collision_focus",
                format!(
                    "must be in [0, 1) (the share of a batch drawn from the transitions before \
                     collisions), got {}",
                    self.collision_focus
                ),
            );
        }
        if !(1..=100).contains(&self.collision_focus_steps) {
            return bad(
                "experimental.collision_focus_steps",
                format!("must be in 1..=100, got {}", self.collision_focus_steps),
            );
        }
        if !(self.lap_alpha.is_finite() && (0.0..=1.0).contains(&self.lap_alpha)) {
            return bad(
                "experimental.lap_alpha",
                format!(
                    "must be in [0, 1] (0 = uniform replay; the LAP paper uses 0.4), got {}",
                    self.lap_alpha
                ),
            );
        }
        Ok(())
    }
}

/// Moves the legacy top-level keys of a training table (a config file's, or a checkpoint's
/// JSON) into its `experimental` table, so what an older version wrote still reads. A key
/// given both ways is an error naming it.
pub fn lift_legacy_keys(
    table: &mut serde_json::Map<String, serde_json::Value>,
) -> Result<(), LearnerError> {
    for key in LEGACY_EXPERIMENTAL_KEYS {
        let Some(v) = table.remove(key) else { continue };
        let exp = table
            .entry("experimental")
            .or_insert_with(|| serde_json::Value::Object(serde_json::Map::new()));
        let Some(exp) = exp.as_object_mut() else {
            return bad("experimental", "must be a table".to_owned());
        };
        if exp.contains_key(key) {
            return bad(
                key,
                format!("is given twice: as `{key}` and as `experimental.{key}`; keep the second"),
            );
        }
        exp.insert(key.to_owned(), v);
    }
    Ok(())
}
