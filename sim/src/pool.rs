//! A pool of environments stepped together, for rollout workers and benchmarks.
//!
//! Observations of every environment sit in one contiguous buffer (`envs x n_uavs x dim`) so a
//! worker can run one batched actor forward over it. An environment whose episode ends is reset
//! at once with the next seed of the pool's sequence (`first_seed`, `first_seed + 1`, ...), its
//! final observation kept in `next_obs` for the replay transition, and its metrics reported.

use crate::env::MacaEnv;
use crate::error::{ScenarioError, SimError};
use crate::metrics::EpisodeMetrics;
use crate::scenario::Scenario;

/// One step of the pool. Borrows the pool's buffers.
#[derive(Debug, Clone, Copy)]
pub struct PoolStep<'a> {
    /// Observations to act on next (`envs x n_uavs x dim`); a finished environment already shows
    /// its new episode's first observation.
    pub obs: &'a [f32],
    /// Observations right after this step (the terminal one for finished episodes).
    pub next_obs: &'a [f32],
    /// Global reward per environment.
    pub rewards: &'a [f32],
    /// Terminated flag per environment (collision or cleared).
    pub terminated: &'a [bool],
    /// Truncated flag per environment (`max_steps`).
    pub truncated: &'a [bool],
    /// Metrics of the episodes that ended with this step.
    pub finished: &'a [EpisodeMetrics],
}

/// Many [`MacaEnv`]s of one scenario.
#[derive(Debug, Clone)]
pub struct EnvPool {
    envs: Vec<MacaEnv>,
    n: usize,
    dim: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    finished: Vec<EpisodeMetrics>,
    next_seed: u64,
    /// The largest |action| the scenario's EAS reading executes (1 but for `authors`).
    action_limit: f32,
}

impl EnvPool {
    /// `n_envs` environments of `scenario`; their first episodes get seeds
    /// `first_seed .. first_seed + n_envs`.
    pub fn new(scenario: Scenario, n_envs: usize, first_seed: u64) -> Result<Self, ScenarioError> {
        if n_envs == 0 {
            return Err(ScenarioError::Invalid {
                field: "envs".to_owned(),
                reason: "a pool needs at least one environment".to_owned(),
            });
        }
        let action_limit = crate::eas::EasParams::from_scenario(&scenario).action_limit();
        let proto = MacaEnv::new(scenario)?;
        let n = proto.n_uavs();
        let dim = proto.layout().dim;
        let mut pool = Self {
            envs: vec![proto; n_envs],
            n,
            dim,
            obs: vec![0.0; n_envs * n * dim],
            next_obs: vec![0.0; n_envs * n * dim],
            rewards: vec![0.0; n_envs],
            terminated: vec![false; n_envs],
            truncated: vec![false; n_envs],
            finished: Vec::new(),
            next_seed: first_seed,
            action_limit,
        };
        let block = n * dim;
        for (k, env) in pool.envs.iter_mut().enumerate() {
            let o = env.reset(pool.next_seed);
            pool.obs[k * block..(k + 1) * block].copy_from_slice(o);
            pool.next_seed = pool.next_seed.wrapping_add(1);
        }
        Ok(pool)
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false: a pool has at least one environment.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// UAVs per environment.
    pub fn n_uavs(&self) -> usize {
        self.n
    }

    /// Observation dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The environments (read-only).
    pub fn envs(&self) -> &[MacaEnv] {
        &self.envs
    }

    /// Current observations, `envs x n_uavs x dim`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Switches every environment between the distance matrices and the grid (benchmarks:
    /// both give the same results; [`MacaEnv::set_proximity`]).
    pub fn set_proximity(&mut self, prox: crate::env::Proximity) {
        for env in &mut self.envs {
            env.set_proximity(prox);
        }
    }

    /// The seed the next episode to start will get.
    pub fn next_seed(&self) -> u64 {
        self.next_seed
    }

    /// Runs EAS over the joint actions of every environment (`envs x n_uavs`), in place.
    pub fn apply_eas(&mut self, actions: &mut [f32], changed: &mut [bool]) -> usize {
        let n = self.n;
        self.envs
            .iter_mut()
            .zip(actions.chunks_mut(n).zip(changed.chunks_mut(n)))
            .map(|(env, (a, c))| env.apply_eas(a, c))
            .sum()
    }

    /// Steps every environment with its joint action (`actions` is `envs x n_uavs`).
    ///
    /// All actions are checked before any environment moves, so an error leaves the pool as
    /// it was.
    pub fn step(&mut self, actions: &[f32]) -> Result<PoolStep<'_>, SimError> {
        crate::eas::check_executed_actions(actions, self.envs.len() * self.n, self.action_limit)?;
        self.finished.clear();
        let block = self.n * self.dim;
        for (k, env) in self.envs.iter_mut().enumerate() {
            let s = env.step(&actions[k * self.n..(k + 1) * self.n])?;
            let range = k * block..(k + 1) * block;
            self.next_obs[range.clone()].copy_from_slice(s.obs);
            self.rewards[k] = s.reward as f32;
            self.terminated[k] = s.terminated;
            self.truncated[k] = s.truncated;
            if s.done() {
                self.finished.push(env.episode_metrics());
                let o = env.reset(self.next_seed);
                self.next_seed = self.next_seed.wrapping_add(1);
                self.obs[range].copy_from_slice(o);
            } else {
                self.obs[range].copy_from_slice(&self.next_obs[k * block..(k + 1) * block]);
            }
        }
        Ok(PoolStep {
            obs: &self.obs,
            next_obs: &self.next_obs,
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            finished: &self.finished,
        })
    }
}
