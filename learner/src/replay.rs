//! Experience: the transition chunks workers send, and the FIFO replay ring they land in.
//!
//! A transition is one swarm step of one environment: joint observation `[N, D]`, joint action
//! `[N]` (as executed, after EAS), global reward, next joint observation and the terminated
//! flag (a truncated episode still bootstraps, so truncation is not stored as terminal).

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::LearnerError;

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
    pub fn validate(&self, n: usize, dim: usize) -> Result<(), LearnerError> {
        let bad = |m: String| Err(LearnerError::InvalidChunk(m));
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
    pub fn check_values(&self, bounds: &maca_sim::ValueBounds) -> Result<(), LearnerError> {
        let out = |name: &str, e: maca_sim::OutOfBounds| {
            Err(LearnerError::InvalidChunk(format!(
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

/// A sampled batch, row-major, `b` transitions.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Transitions.
    pub b: usize,
    /// `[b, n, dim]`.
    pub obs: Vec<f32>,
    /// `[b, n]`.
    pub actions: Vec<f32>,
    /// `[b]`.
    pub rewards: Vec<f32>,
    /// `[b, n, dim]`.
    pub next_obs: Vec<f32>,
    /// `[b]`, 1.0 where terminated.
    pub terminated: Vec<f32>,
}

/// FIFO ring of transitions with uniform sampling.
#[derive(Debug, Clone)]
pub struct Replay {
    cap: usize,
    n: usize,
    dim: usize,
    len: usize,
    head: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
}

impl Replay {
    /// An empty ring of `capacity` transitions of `n` UAVs with `dim` observation values.
    pub fn new(capacity: usize, n: usize, dim: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            cap: capacity,
            n,
            dim,
            len: 0,
            head: 0,
            obs: vec![0.0; capacity * n * dim],
            actions: vec![0.0; capacity * n],
            rewards: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * n * dim],
            terminated: vec![0.0; capacity],
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Appends a validated chunk, overwriting the oldest transitions when full.
    pub fn insert(&mut self, c: &TransitionChunk) {
        let (nd, n) = (self.n * self.dim, self.n);
        for k in 0..c.len() {
            let h = self.head;
            self.obs[h * nd..(h + 1) * nd].copy_from_slice(&c.obs[k * nd..(k + 1) * nd]);
            self.next_obs[h * nd..(h + 1) * nd].copy_from_slice(&c.next_obs[k * nd..(k + 1) * nd]);
            self.actions[h * n..(h + 1) * n].copy_from_slice(&c.actions[k * n..(k + 1) * n]);
            self.rewards[h] = c.rewards[k];
            self.terminated[h] = if c.terminated[k] { 1.0 } else { 0.0 };
            self.head = (h + 1) % self.cap;
            self.len = (self.len + 1).min(self.cap);
        }
    }

    /// Samples `b` transitions uniformly with replacement into `out`.
    pub fn sample_into<R: Rng + ?Sized>(&self, b: usize, rng: &mut R, out: &mut Batch) {
        let (nd, n) = (self.n * self.dim, self.n);
        out.b = b;
        out.obs.clear();
        out.next_obs.clear();
        out.actions.clear();
        out.rewards.clear();
        out.terminated.clear();
        if self.len == 0 {
            out.b = 0;
            return;
        }
        for _ in 0..b {
            let i = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[i * nd..(i + 1) * nd]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * nd..(i + 1) * nd]);
            out.actions
                .extend_from_slice(&self.actions[i * n..(i + 1) * n]);
            out.rewards.push(self.rewards[i]);
            out.terminated.push(self.terminated[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn chunk(t: usize, n: usize, dim: usize, base: f32) -> TransitionChunk {
        TransitionChunk {
            worker_id: 1,
            policy_version: 0,
            n,
            dim,
            obs: (0..t * n * dim).map(|k| base + k as f32 * 1e-3).collect(),
            actions: vec![0.5; t * n],
            eas: vec![false; t * n],
            rewards: (0..t).map(|k| base + k as f32).collect(),
            next_obs: vec![0.25; t * n * dim],
            terminated: (0..t).map(|k| k % 2 == 0).collect(),
            truncated: vec![false; t],
        }
    }

    #[test]
    fn validation_refuses_bad_chunks() {
        let good = chunk(4, 3, 38, 0.0);
        assert!(good.validate(3, 38).is_ok());
        assert!(good.validate(2, 38).is_err());
        let mut c = good.clone();
        c.obs.pop();
        assert!(
            matches!(c.validate(3, 38), Err(LearnerError::InvalidChunk(m)) if m.contains("obs"))
        );
        let mut c = good.clone();
        c.next_obs[5] = f32::NAN;
        assert!(c.validate(3, 38).is_err());
        let mut c = good.clone();
        c.actions[0] = 1.5;
        assert!(c.validate(3, 38).is_err());
        let mut c = good;
        c.rewards[1] = f32::INFINITY;
        assert!(c.validate(3, 38).is_err());
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut r = Replay::new(5, 1, 2);
        r.insert(&chunk(3, 1, 2, 0.0));
        assert_eq!(r.len(), 3);
        r.insert(&chunk(4, 1, 2, 100.0));
        assert_eq!(r.len(), 5);
        // Rewards now: slots 0,1 hold 102,103 (overwritten), 2 holds 2, 3,4 hold 100,101.
        assert_eq!(r.rewards, vec![102.0, 103.0, 2.0, 100.0, 101.0]);
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let mut b = Batch::default();
        r.sample_into(64, &mut rng, &mut b);
        assert_eq!(b.obs.len(), 64 * 2);
        assert!(
            b.rewards
                .iter()
                .all(|x| [102.0, 103.0, 2.0, 100.0, 101.0].contains(x))
        );
    }

    use rand::SeedableRng;
}
