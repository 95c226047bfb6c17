//! Acting: the newest actor, exploration (docs/training.md) and EAS (docs/model.md, Emergency avoidance) over a pool of
//! environments. Shared by the rollout worker and `maca train --workers 0`.
//!
//! Every UAV's action comes from the plain-Rust actor (one forward per UAV over the pool's
//! contiguous observations; for the paper's 38-256-256-1 actor this beats a batched candle
//! forward, BENCHMARKS.md "Decision latency"), then exploration: uniform random actions for
//! the first `explore.warmup_steps` environment steps of the run, then a Gaussian policy for
//! `pg`, and for `dpg` Gaussian noise on every action (`explore.kind = gaussian`, TD3) or
//! epsilon-noise (`epsilon`, the paper's). EAS, when on, replaces the actions it must; the pool
//! steps and auto-resets finished episodes.

use maca_policy::PlainActor;
use maca_policy::acting::{ActingConfig, ActorUpdate, ExploreKind};
use maca_policy::plain::Scratch;
use maca_sim::{EnvPool, PoolStep, Scenario, ScenarioError, SimError};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// One acted pool step: what the pool acted on and what it returned.
#[derive(Debug, Clone, Copy)]
pub struct Acted<'a> {
    /// Observations acted on (`envs x n x dim`).
    pub obs: &'a [f32],
    /// Executed actions (after exploration and EAS).
    pub actions: &'a [f32],
    /// Where EAS replaced the policy's action.
    pub eas: &'a [bool],
    /// The pool's step.
    pub step: PoolStep<'a>,
}

/// A pool of environments and the buffers to act on it.
#[derive(Debug)]
pub struct Acting {
    pool: EnvPool,
    cfg: ActingConfig,
    rng: SmallRng,
    scratch: Scratch,
    obs: Vec<f32>,
    actions: Vec<f32>,
    changed: Vec<bool>,
    /// Each UAV slot's current exploration noise (`explore.correlation` > 0). It is not reset
    /// when the pool starts a new episode in the slot: it fades in ~1 / (1 - rho) steps, and
    /// the first steps of an episode are far from any obstacle.
    noise: Vec<f64>,
}

impl Acting {
    /// `envs` environments of `scenario`, episodes seeded from `first_seed` on.
    pub fn new(
        scenario: Scenario,
        cfg: ActingConfig,
        envs: usize,
        first_seed: u64,
    ) -> Result<Self, ScenarioError> {
        let pool = EnvPool::new(scenario, envs, first_seed)?;
        let rows = envs * pool.n_uavs();
        Ok(Self {
            rng: SmallRng::seed_from_u64(maca_sim::rng::derive_seed(&[cfg.seed, 31, first_seed])),
            pool,
            cfg,
            scratch: Scratch::default(),
            obs: Vec::new(),
            actions: vec![0.0; rows],
            changed: vec![false; rows],
            noise: vec![0.0; rows],
        })
    }

    /// The pool.
    pub fn pool(&self) -> &EnvPool {
        &self.pool
    }

    /// One pool step with `actor` at `env_steps` of the run (exploration schedule).
    pub fn step(&mut self, actor: &PlainActor, env_steps: u64) -> Result<Acted<'_>, SimError> {
        let cfg = &self.cfg;
        let dim = self.pool.dim();
        let eps = cfg.explore.epsilon(env_steps);
        let warmup = env_steps < cfg.explore.warmup_steps;
        let rho = cfg.explore.correlation;
        for ((a, o), n) in self
            .actions
            .iter_mut()
            .zip(self.pool.obs().chunks_exact(dim))
            .zip(self.noise.iter_mut())
        {
            if warmup {
                *a = self.rng.random_range(-1.0f32..=1.0);
                continue;
            }
            let mu = actor.forward(o, &mut self.scratch);
            let noisy = match cfg.actor_update {
                ActorUpdate::Pg => {
                    mu + (cfg.pg_sigma * maca_sim::rng::standard_normal(&mut self.rng)) as f32
                }
                ActorUpdate::Dpg if rho > 0.0 && cfg.explore.kind == ExploreKind::Gaussian => {
                    *n = cfg
                        .explore
                        .next_noise(*n, maca_sim::rng::standard_normal(&mut self.rng));
                    mu + *n as f32
                }
                ActorUpdate::Dpg if self.rng.random::<f64>() < eps => {
                    mu + (cfg.explore.sigma * maca_sim::rng::standard_normal(&mut self.rng)) as f32
                }
                ActorUpdate::Dpg => mu,
            };
            *a = noisy.clamp(-1.0, 1.0);
        }
        if cfg.eas_in_training {
            self.pool.apply_eas(&mut self.actions, &mut self.changed);
        } else {
            self.changed.fill(false);
        }
        self.obs.clear();
        self.obs.extend_from_slice(self.pool.obs());
        let step = self.pool.step(&self.actions)?;
        Ok(Acted {
            obs: &self.obs,
            actions: &self.actions,
            eas: &self.changed,
            step,
        })
    }
}
