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

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use maca_policy::acting::{ActingConfig, ActorUpdate, ExploreKind};
use maca_policy::plain::Scratch;
use maca_policy::{NetConfig, PlainActor, PolicyError, weights};
use maca_sim::rng::FastRng;
use maca_sim::{EnvPool, PoolStep, Scenario, ScenarioError, SimError};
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
    rng: FastRng,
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
            rng: FastRng::seed_from_u64(maca_sim::rng::derive_seed(&[cfg.seed, 31, first_seed])),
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

/// The newest actor and its policy version, written by whoever receives weights (a transport,
/// the in-process driver) and read by the acting loop.
#[derive(Debug, Default)]
pub struct LatestActor {
    slot: Mutex<Option<(u64, Arc<PlainActor>)>>,
}

impl LatestActor {
    /// No actor yet: [`act_until_stopped`] waits for the first.
    pub fn empty() -> Self {
        Self::default()
    }

    /// The newest actor and its version, if one has arrived.
    pub fn current(&self) -> Option<(u64, Arc<PlainActor>)> {
        self.slot.lock().ok().and_then(|g| g.clone())
    }

    /// Replaces the actor.
    pub fn set(&self, version: u64, actor: PlainActor) {
        if let Ok(mut g) = self.slot.lock() {
            *g = Some((version, Arc::new(actor)));
        }
    }

    /// Replaces the actor with the safetensors `bytes` of policy `version`; on an error the
    /// actor stays as it was.
    pub fn load(&self, net: &NetConfig, bytes: &[u8], version: u64) -> Result<(), PolicyError> {
        let actor = weights::plain_actor_from_bytes(net, bytes)?;
        self.set(version, actor);
        Ok(())
    }

    /// Forgets an actor newer than `version` (it came from a learner that is gone).
    pub fn forget_newer_than(&self, version: u64) {
        if let Ok(mut g) = self.slot.lock()
            && g.as_ref().is_some_and(|(v, _)| *v > version)
        {
            *g = None;
        }
    }
}

/// Where [`act_until_stopped`] sends what it acts: a worker cuts wire chunks for a transport,
/// `maca train --workers 0` hands transitions to its driver.
pub trait ActingSink {
    /// What stops the loop besides its flag.
    type Error: From<SimError>;
    /// Environment steps of the run so far (the exploration schedule).
    fn run_env_steps(&self) -> u64;
    /// One acted pool step of policy `version`.
    fn step(&mut self, acted: &Acted<'_>, version: u64) -> Result<(), Self::Error>;
    /// The end of a segment (after `segment_steps` steps with one actor); `Ok(false)` ends the
    /// loop (nobody takes what it acts any more).
    fn segment_end(&mut self, version: u64, pool: &EnvPool) -> Result<bool, Self::Error>;
}

/// The acting loop of the worker and of `maca train --workers 0`: until `stop`, take the
/// newest actor, act `segment_steps` pool steps with it (so a segment's policy version is
/// exact), close the segment. Waits while no actor has arrived.
pub fn act_until_stopped<S: ActingSink>(
    acting: &mut Acting,
    actors: &LatestActor,
    segment_steps: usize,
    stop: &AtomicBool,
    sink: &mut S,
) -> Result<(), S::Error> {
    while !stop.load(Ordering::Relaxed) {
        let Some((version, actor)) = actors.current() else {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        };
        for _ in 0..segment_steps.max(1) {
            let steps = sink.run_env_steps();
            let acted = acting.step(&actor, steps)?;
            sink.step(&acted, version)?;
        }
        if !sink.segment_end(version, &acting.pool)? {
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    /// Counts what the loop hands it and stops after `segments` segments.
    struct Count {
        steps: u64,
        segments: usize,
        versions: Vec<u64>,
        envs: u64,
        stop_after: usize,
    }

    impl Count {
        /// A sink for a pool of `envs` that ends the loop after `stop_after` segments.
        fn new(envs: u64, stop_after: usize) -> Self {
            Self {
                steps: 0,
                segments: 0,
                versions: Vec::new(),
                envs,
                stop_after,
            }
        }
    }

    impl ActingSink for Count {
        type Error = SimError;
        fn run_env_steps(&self) -> u64 {
            self.steps
        }
        fn step(&mut self, acted: &Acted<'_>, version: u64) -> Result<(), SimError> {
            assert!(acted.actions.iter().all(|a| (-1.0..=1.0).contains(a)));
            self.steps += self.envs;
            self.versions.push(version);
            Ok(())
        }
        fn segment_end(&mut self, _version: u64, _pool: &EnvPool) -> Result<bool, SimError> {
            self.segments += 1;
            Ok(self.segments < self.stop_after)
        }
    }

    fn acting(envs: usize) -> (Acting, NetConfig) {
        let scenario = Scenario::named("3u1o").unwrap();
        let cfg = ActingConfig {
            seed: 0,
            actor_update: ActorUpdate::Dpg,
            explore: maca_policy::acting::ExploreConfig {
                warmup_steps: 0,
                ..Default::default()
            },
            pg_sigma: 0.1,
            eas_in_training: false,
            actor_hidden: 16,
            critic_hidden: 16,
            critic_arch: Default::default(),
        };
        let net = cfg.net_config(&scenario);
        (Acting::new(scenario, cfg, envs, 0).unwrap(), net)
    }

    fn random_actor(net: &NetConfig) -> PlainActor {
        let a = maca_policy::nets::new_actor(net, &candle_core::Device::Cpu, 1).unwrap();
        let bytes = weights::to_bytes(&[("", &a.vars)]).unwrap();
        weights::plain_actor_from_bytes(net, &bytes).unwrap()
    }

    /// Segments of the requested length with one version each, ended by the sink.
    #[test]
    fn the_loop_acts_whole_segments_and_ends_when_the_sink_says() {
        let (mut acting, net) = acting(4);
        let actors = LatestActor::empty();
        actors.set(7, random_actor(&net));
        let mut sink = Count::new(4, 3);
        act_until_stopped(&mut acting, &actors, 5, &AtomicBool::new(false), &mut sink).unwrap();
        assert_eq!(sink.segments, 3);
        assert_eq!(sink.versions, vec![7; 15]);
        assert_eq!(sink.steps, 60);
    }

    /// A raised flag ends the loop before it acts, and an actor from a newer learner is
    /// forgotten while an older one stays.
    #[test]
    fn a_stopped_loop_does_not_act_and_newer_actors_are_forgotten() {
        let (mut acting, net) = acting(2);
        let actors = LatestActor::empty();
        actors.set(3, random_actor(&net));
        let mut sink = Count::new(2, 1);
        act_until_stopped(&mut acting, &actors, 5, &AtomicBool::new(true), &mut sink).unwrap();
        assert_eq!(sink.steps, 0);
        actors.forget_newer_than(3);
        assert_eq!(actors.current().map(|(v, _)| v), Some(3));
        actors.forget_newer_than(2);
        assert!(actors.current().is_none());
        assert!(actors.load(&net, b"not safetensors", 4).is_err());
        assert!(actors.current().is_none());
    }
}
