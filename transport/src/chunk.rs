//! The unit of experience: a chunk of transitions from one worker, as every transport carries
//! it and replay takes it, with the checks a chunk must pass before any of it is used.

use serde::{Deserialize, Serialize};

use crate::error::TransportError;

/// A chunk of transitions from one worker. All arrays are row-major and `t` transitions long.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransitionChunk {
    /// Worker that produced it.
    pub worker_id: u64,
    /// Policy version that acted.
    pub policy_version: u64,
    /// UAVs per transition.
    pub n: usize,
    /// Observation dimension.
    pub dim: usize,
    /// `[t, n, dim]`.
    pub obs: Vec<f32>,
    /// `[t, n]`, executed actions in [-1, 1].
    pub actions: Vec<f32>,
    /// `[t, n]`, whether EAS replaced the policy's action.
    pub eas: Vec<bool>,
    /// `[t]`.
    pub rewards: Vec<f32>,
    /// `[t, n, dim]`.
    pub next_obs: Vec<f32>,
    /// `[t]`: collision or cleared (no bootstrap).
    pub terminated: Vec<bool>,
    /// `[t]`: cut at `max_steps` (bootstraps).
    pub truncated: Vec<bool>,
    /// Environments the chunk interleaves: row `r` belongs to environment `r % envs` of its
    /// worker, and the rows of one environment follow each other in time (a pool step is one
    /// row per environment). 0 = unknown: no row is linked to another (n-step returns fall
    /// back to one step for this chunk).
    #[serde(default)]
    pub envs: usize,
}

impl TransitionChunk {
    /// The transitions of one [`maca_sim::EnvPool`] step: `obs` and `actions` are what the
    /// pool acted on (`envs x n x dim`, `envs x n`), `step` what it returned.
    pub fn from_pool_step(
        worker_id: u64,
        policy_version: u64,
        obs: Vec<f32>,
        actions: Vec<f32>,
        eas: Vec<bool>,
        step: &maca_sim::PoolStep<'_>,
    ) -> Self {
        let envs = step.rewards.len().max(1);
        let n = actions.len() / envs;
        Self {
            worker_id,
            policy_version,
            n,
            dim: if n == 0 { 0 } else { obs.len() / (envs * n) },
            obs,
            actions,
            eas,
            rewards: step.rewards.to_vec(),
            next_obs: step.next_obs.to_vec(),
            terminated: step.terminated.to_vec(),
            truncated: step.truncated.to_vec(),
            envs: step.rewards.len(),
        }
    }

    /// Transitions in the chunk.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the chunk is empty.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Checks sizes against the expected `(n, dim)`, finiteness and the action range. A chunk
    /// that fails is refused whole.
    pub fn validate(&self, n: usize, dim: usize) -> Result<(), TransportError> {
        let bad = |m: String| Err(TransportError::InvalidChunk(m));
        if self.n != n || self.dim != dim {
            return bad(format!(
                "layout {}x{} does not match the run's {n} UAVs x {dim} observation values",
                self.n, self.dim
            ));
        }
        let t = self.rewards.len();
        if t == 0 {
            return bad("empty chunk".to_owned());
        }
        let sizes = [
            ("obs", self.obs.len(), t * n * dim),
            ("next_obs", self.next_obs.len(), t * n * dim),
            ("actions", self.actions.len(), t * n),
            ("eas", self.eas.len(), t * n),
            ("terminated", self.terminated.len(), t),
            ("truncated", self.truncated.len(), t),
        ];
        for (name, got, want) in sizes {
            if got != want {
                return bad(format!(
                    "{name} has {got} values, expected {want} for {t} transitions"
                ));
            }
        }
        if self.envs > 0 && !t.is_multiple_of(self.envs) {
            return bad(format!(
                "{t} transitions are not a whole number of steps of {} environments",
                self.envs
            ));
        }
        for (name, v) in [
            ("obs", &self.obs),
            ("next_obs", &self.next_obs),
            ("rewards", &self.rewards),
        ] {
            if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                return bad(format!("{name}[{k}] is not finite"));
            }
        }
        if let Some(k) = self
            .actions
            .iter()
            .position(|a| !(a.is_finite() && a.abs() <= 1.0))
        {
            return bad(format!(
                "actions[{k}] = {} is not in [-1, 1]",
                self.actions[k]
            ));
        }
        Ok(())
    }

    /// Checks every reward and observation against the ranges the run's scenario can produce
    /// (a finite but absurd reward such as 1e19 overflows the critic's loss; 1e6 silently
    /// poisons it). Call after [`TransitionChunk::validate`].
    pub fn check_values(&self, bounds: &maca_sim::ValueBounds) -> Result<(), TransportError> {
        let out = |name: &str, e: maca_sim::OutOfBounds| {
            Err(TransportError::InvalidChunk(format!(
                "{name}[{}] = {} is outside what the scenario can produce ({})",
                e.index, e.value, e.bound
            )))
        };
        for (k, &r) in self.rewards.iter().enumerate() {
            if let Err(e) = bounds.check_reward(k, f64::from(r)) {
                return out("rewards", e);
            }
        }
        if let Err(e) = bounds.check_obs(&self.obs) {
            return out("obs", e);
        }
        if let Err(e) = bounds.check_obs(&self.next_obs) {
            return out("next_obs", e);
        }
        Ok(())
    }
}
