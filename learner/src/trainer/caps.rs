//! What each backend computes ([`Caps`]), and the one check of a configuration against it
//! ([`TrainConfig::check`]): a setting a backend does not compute is refused by name before
//! anything is built, never run as something else.

use maca_policy::CriticArch;

use crate::config::{ActorUpdate, Backend, TrainConfig};
use crate::error::LearnerError;

/// What one backend computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caps {
    /// The backend.
    pub backend: Backend,
    /// `critic_arch = "paper"` (the paper's 32-unit branches).
    pub paper_critic: bool,
    /// The credit methods of the `pg` update, by name (`dpg` takes every one: its gradient
    /// does not depend on the baseline).
    pub pg_credits: &'static [&'static str],
    /// `actor_search` in the `dpg` update.
    pub actor_search: bool,
    /// `experimental.critic_dropout`.
    pub critic_dropout: bool,
    /// `experimental.lap_alpha` (prioritised replay needs each row's TD error).
    pub lap: bool,
    /// `update_threads > 1`.
    pub update_threads: bool,
}

/// A setting a backend does not compute.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unsupported {
    /// The config key.
    pub field: &'static str,
    /// The setting, as a config writes it.
    pub setting: String,
    /// The value that every backend computes.
    pub off: &'static str,
}

impl TrainConfig {
    /// Every setting of this configuration that a backend with `caps` does not compute.
    pub fn unsupported(&self, caps: &Caps) -> Vec<Unsupported> {
        let mut out = Vec::new();
        let mut push = |field, setting: String, off| {
            out.push(Unsupported {
                field,
                setting,
                off,
            })
        };
        if self.critic_arch == CriticArch::Paper && !caps.paper_critic {
            push(
                "critic_arch",
                "critic_arch = \"paper\"".to_owned(),
                "\"mlp\"",
            );
        }
        if self.actor_update == ActorUpdate::Pg && !caps.pg_credits.contains(&self.credit.name()) {
            push(
                "credit",
                format!("actor_update = \"pg\" with {} credit", self.credit.name()),
                "\"maca\" or \"none\"",
            );
        }
        if self.actor_update == ActorUpdate::Dpg && self.actor_search > 0 && !caps.actor_search {
            push(
                "actor_search",
                format!("actor_search = {}", self.actor_search),
                "0",
            );
        }
        if self.experimental.critic_dropout > 0.0 && !caps.critic_dropout {
            push(
                "experimental.critic_dropout",
                format!(
                    "experimental.critic_dropout = {}",
                    self.experimental.critic_dropout
                ),
                "0",
            );
        }
        if self.experimental.lap_alpha > 0.0 && !caps.lap {
            push(
                "experimental.lap_alpha",
                format!("experimental.lap_alpha = {}", self.experimental.lap_alpha),
                "0",
            );
        }
        if self.update_threads > 1 && !caps.update_threads {
            push(
                "update_threads",
                format!("update_threads = {}", self.update_threads),
                "1",
            );
        }
        out
    }

    /// Refuses what a backend with `caps` does not compute: the first such setting is the
    /// error, naming it, the backend, and what to set instead.
    pub fn check(&self, caps: &Caps) -> Result<(), LearnerError> {
        let Some(u) = self.unsupported(caps).into_iter().next() else {
            return Ok(());
        };
        let chosen = if self.backend == Backend::Auto {
            " (backend = \"auto\" chose it for the rest of this configuration)"
        } else {
            ""
        };
        Err(LearnerError::Config {
            field: u.field.to_owned(),
            reason: format!(
                "the {} backend{chosen} does not compute {}; set {} = {} (e.g. --set \
                 train.{}={}), or pick a backend that does (backend = \"fused\" or \"candle\")",
                caps.backend.name(),
                u.setting,
                u.field,
                u.off,
                u.field,
                u.off.trim_matches('"').split(' ').next().unwrap_or(u.off),
            ),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use maca_policy::Credit;

    /// Whether `credit` is one of `names`.
    fn takes(names: &[&str], credit: Credit) -> bool {
        names.contains(&credit.name())
    }
    use crate::trainer::{CandleTrainer, FusedTrainer, TrainerBackend};

    #[test]
    fn each_backend_refuses_by_name_what_it_does_not_compute() {
        let fused = FusedTrainer::caps();
        let candle = CandleTrainer::caps();
        assert!(takes(candle.pg_credits, Credit::COMA) && !takes(fused.pg_credits, Credit::COMA));
        // The defaults run on the fused backend; on candle only the action search differs.
        let d = TrainConfig::default();
        assert!(d.unsupported(&fused).is_empty());
        let on_candle = d.unsupported(&candle);
        assert_eq!(on_candle.len(), 1);
        assert_eq!(on_candle[0].field, "actor_search");
        let e = d.check(&candle).unwrap_err().to_string();
        assert!(
            e.contains("actor_search") && e.contains("candle") && e.contains("= 0"),
            "{e}"
        );
        // pg with COMA is candle's only.
        let coma = TrainConfig {
            actor_update: ActorUpdate::Pg,
            credit: Credit::COMA,
            ..TrainConfig::default()
        };
        assert!(coma.check(&candle).is_ok());
        let e = coma.check(&fused).unwrap_err().to_string();
        assert!(e.contains("coma") && e.contains("fused"), "{e}");
        // The search belongs to dpg: a pg config with the default search is not refused.
        assert!(
            TrainConfig {
                actor_update: ActorUpdate::Pg,
                ..d.clone()
            }
            .check(&candle)
            .is_ok()
        );
        let threads = TrainConfig {
            update_threads: 2,
            actor_search: 0,
            ..d
        };
        let e = threads.check(&candle).unwrap_err().to_string();
        assert!(e.contains("update_threads") && e.contains("= 1"), "{e}");
    }
}
