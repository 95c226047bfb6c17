//! The per-UAV critic (`critic_scope = "local"`): one actor and one critic shared by every
//! UAV, the critic of the UAV's own observation and action, trained on the UAV's own reward.
//!
//! The replay keeps joint transitions as every other configuration does. An update turns the
//! sampled joint batch `[b, n, dim]` into rows of single UAVs `[b', 1, dim]`:
//! - a UAV already removed before the step (its observation row all zeros, alive flag 0) gives
//!   no row;
//! - its reward is [`maca_sim::agent_reward`] of its two observation rows and its action (the
//!   terms of Eq. 1 for that UAV, or minus the scenario's collision penalty on the step that
//!   removed it), so no per-UAV reward travels on the wire;
//! - its row is terminal when the step removed it or ended the episode (every obstacle gone,
//!   or every UAV removed); a timeout still bootstraps, as in the joint critic.
//!
//! Those rows train the fused backend built for one agent (the textbook TD3 update with the
//! options it computes: twin critics, target smoothing, delayed actor, action search). The
//! cost of a row does not depend on N, and the actor reads one observation row, so a policy
//! trained at one swarm size runs at any other of the same observation layout.

use maca_policy::PlainActor;
use maca_sim::layout::ALIVE_INDEX;

use super::{Caps, Common, FusedTrainer, Losses, TrainerBackend};
use crate::config::{Backend, TrainConfig};
use crate::error::LearnerError;
use crate::replay::Batch;

/// See the module documentation.
#[derive(Debug)]
pub struct LocalTrainer {
    inner: FusedTrainer,
    /// UAVs per joint transition.
    n: usize,
    dim: usize,
    /// The scenario's per-UAV collision penalty (the reward of the step that removes a UAV).
    penalty: f64,
    /// The per-UAV rows of the last update (reused).
    rows: Batch,
}

impl LocalTrainer {
    /// Fresh shared networks for UAVs with `obs_dim` observation values, in joint transitions
    /// of `n` UAVs (the same initial weights as a fused trainer for one agent).
    pub fn new(cfg: &TrainConfig, n: usize, obs_dim: usize) -> Result<Self, LearnerError> {
        if obs_dim <= ALIVE_INDEX {
            return Err(LearnerError::Config {
                field: "critic_scope".to_owned(),
                reason: format!(
                    "the per-UAV critic reads the ego block's alive flag (value {ALIVE_INDEX}); \
                     these observations have {obs_dim} values"
                ),
            });
        }
        Ok(Self {
            inner: FusedTrainer::new(cfg, 1, obs_dim)?,
            n,
            dim: obs_dim,
            penalty: 0.0,
            rows: Batch::default(),
        })
    }

    /// The per-UAV rows of `batch` into `self.rows`.
    fn split(&mut self, batch: &Batch) -> Result<(), LearnerError> {
        let (n, d, b) = (self.n, self.dim, batch.b);
        if batch.obs.len() != b * n * d
            || batch.next_obs.len() != b * n * d
            || batch.actions.len() != b * n
            || batch.terminated.len() != b
            || batch.discount.len() != b
        {
            return Err(LearnerError::BadBatch(format!(
                "a batch of {b} rows does not hold {n} UAVs x {d} values per row"
            )));
        }
        let r = &mut self.rows;
        for v in [
            &mut r.obs,
            &mut r.next_obs,
            &mut r.actions,
            &mut r.rewards,
            &mut r.terminated,
            &mut r.discount,
        ] {
            v.clear();
        }
        r.slots.clear();
        for k in 0..b {
            for i in 0..n {
                let at = (k * n + i) * d;
                let (o, o2) = (&batch.obs[at..at + d], &batch.next_obs[at..at + d]);
                let a = batch.actions[k * n + i];
                let Some(reward) = maca_sim::agent_reward(o, o2, a, self.penalty) else {
                    continue;
                };
                let removed = o2[ALIVE_INDEX] == 0.0;
                let ended = batch.terminated[k] > 0.5;
                r.obs.extend_from_slice(o);
                r.next_obs.extend_from_slice(o2);
                r.actions.push(a);
                r.rewards.push(reward);
                let terminal = removed || ended;
                r.terminated.push(if terminal { 1.0 } else { 0.0 });
                r.discount
                    .push(if terminal { 0.0 } else { batch.discount[k] });
            }
        }
        r.b = r.rewards.len();
        Ok(())
    }
}

impl TrainerBackend for LocalTrainer {
    fn caps() -> Caps {
        Caps {
            lap: false,
            ..FusedTrainer::caps()
        }
    }

    fn kind(&self) -> Backend {
        Backend::Fused
    }

    fn common(&self) -> &Common {
        self.inner.common()
    }

    fn common_mut(&mut self) -> &mut Common {
        self.inner.common_mut()
    }

    fn set_learning_rates(&mut self, actor: f64, critic: f64) {
        self.inner.set_learning_rates(actor, critic);
    }

    /// One update on the alive UAVs' rows of `batch` (a batch whose every UAV was already
    /// removed trains nothing and counts no update).
    fn update(&mut self, batch: &Batch) -> Result<Losses, LearnerError> {
        self.split(batch)?;
        if self.rows.b == 0 {
            return Ok(Losses::default());
        }
        let rows = std::mem::take(&mut self.rows);
        let out = self.inner.update(&rows);
        self.rows = rows;
        out
    }

    fn actor_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        self.inner.actor_bytes()
    }

    fn plain_actor(&self) -> Result<PlainActor, LearnerError> {
        self.inner.plain_actor()
    }

    fn all_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        self.inner.all_bytes()
    }

    fn load_all_bytes(&mut self, bytes: &[u8]) -> Result<bool, LearnerError> {
        self.inner.load_all_bytes(bytes)
    }

    fn set_collision_penalty(&mut self, penalty: f64) {
        self.penalty = penalty;
    }

    /// The sum over the alive UAVs of each joint observation of `Q(o_i, mu(o_i))`: the
    /// estimate of the global return (the sum of the UAVs' rewards).
    fn q_greedy(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>, LearnerError> {
        let (n, d) = (self.n, self.dim);
        if obs.len() != rows * n * d {
            return Err(LearnerError::BadBatch(format!(
                "{} observation values for {rows} rows of {n} x {d}",
                obs.len()
            )));
        }
        let per_uav = self.inner.q_greedy(obs, rows * n)?;
        Ok(per_uav
            .chunks_exact(n)
            .zip(obs.chunks_exact(n * d))
            .map(|(q, o)| {
                q.iter()
                    .enumerate()
                    .filter(|&(i, _)| o[i * d + ALIVE_INDEX] != 0.0)
                    .map(|(_, q)| q)
                    .sum()
            })
            .collect())
    }
}

#[cfg(test)]
mod tests;
