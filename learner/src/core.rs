//! The sans-IO learner core: `ingest(chunk)`, `train_step()`, `snapshot()`.
//!
//! It owns replay, the rate limiter and the trainer, and knows nothing of threads, sockets or
//! shared memory: the in-process driver of `maca train`, the gRPC service and the iceoryx2
//! endpoint all drive this same value, so it is tested deterministically without any of them.

use candle_core::Device;
use maca_policy::fused::io;
use maca_policy::{NetConfig, PlainActor, weights};
use maca_sim::rng::SeedRng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::average::{AVERAGE_EVERY, AVERAGE_PREFIX, ActorAverage};
use crate::config::TrainConfig;
use crate::error::LearnerError;
use crate::limiter::{LimiterState, RateLimiter};
use crate::replay::{Batch, Replay, TransitionChunk};
use crate::trainer::{Losses, Trainer};

/// What happened to an ingested chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ingest {
    /// Stored in replay.
    Accepted,
    /// Valid, but the rate limiter holds it back: train first, then offer it again.
    Backpressure,
}

/// The newest actor weights.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySnapshot {
    /// Policy version (increments at each publish).
    pub version: u64,
    /// Actor weights as safetensors bytes.
    pub actor: Vec<u8>,
}

/// Counters of the core, persisted in checkpoints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CoreCounters {
    /// Updates done.
    pub updates: u64,
    /// Policy version.
    pub policy_version: u64,
    /// Transitions accepted into replay.
    pub transitions: u64,
    /// Chunks refused as invalid.
    pub chunks_refused: u64,
    /// Updates skipped because their loss was not finite (the batch is dropped, the weights
    /// are untouched).
    #[serde(default)]
    pub updates_skipped: u64,
    /// Rate-limiter counters.
    pub limiter: LimiterState,
}

/// The learner core.
#[derive(Debug)]
pub struct LearnerCore {
    cfg: TrainConfig,
    n: usize,
    dim: usize,
    replay: Replay,
    limiter: RateLimiter,
    trainer: Trainer,
    rng: SeedRng,
    batch: Batch,
    counters: CoreCounters,
    last_losses: Losses,
    bounds: Option<maca_sim::ValueBounds>,
    nonfinite_in_a_row: u32,
    /// `actor_average`: the policy the run deploys, when it is not the training actor.
    average: Option<ActorAverage>,
}

/// Updates in a row whose loss may be non-finite before the core gives up: one bad batch is
/// skipped, a critic that stays non-finite on every batch is broken and stops the run.
pub const MAX_NONFINITE_IN_A_ROW: u32 = 100;

impl LearnerCore {
    /// A fresh core for `n` UAVs with `dim` observation values.
    pub fn new(cfg: TrainConfig, n: usize, dim: usize) -> Result<Self, LearnerError> {
        let trainer = Trainer::new(&cfg, n, dim, Device::Cpu)?;
        let mut replay =
            Replay::new(cfg.replay_capacity, n, dim).with_n_step(cfg.n_step, cfg.gamma);
        replay.set_priority(cfg.experimental.lap_alpha);
        Ok(Self {
            replay,
            limiter: RateLimiter::new(cfg.limiter),
            rng: SeedRng::seed_from_u64(maca_sim::rng::derive_seed(&[cfg.seed, 23])),
            trainer,
            n,
            dim,
            batch: Batch::default(),
            counters: CoreCounters::default(),
            last_losses: Losses::default(),
            bounds: None,
            nonfinite_in_a_row: 0,
            average: (cfg.actor_average > 0).then(|| ActorAverage::new(cfg.actor_average)),
            cfg,
        })
    }

    /// What the per-UAV critic (`critic_scope = "local"`) needs of `scenario`: the reward of
    /// the step a collision removes a UAV, and the geometry to find each UAV's neighbours. The
    /// joint critic reads the replayed global reward instead.
    pub fn set_agent_terms(&mut self, scenario: &maca_sim::Scenario) {
        self.trainer
            .set_agent_terms(crate::trainer::AgentTerms::of(scenario));
    }

    /// Turns on the configuration's `collision_focus` (if it is above 0) for observations of
    /// `layout`: the replay recognises a collision by the obstacle slots' presence flags.
    pub fn set_observation_layout(&mut self, layout: &maca_sim::ObsLayout) {
        let flags = (0..layout.k_obstacles)
            .map(|k| layout.obstacle_offset(k))
            .collect();
        self.replay.set_collision_focus(
            self.cfg.experimental.collision_focus,
            self.cfg.experimental.collision_focus_steps,
            flags,
        );
    }

    /// Mirrors half of every batch (the configuration's `mirror`, as [`mirror_of`] resolved
    /// it for the run's scenario; `None` = off); an error naming the field when the layout or
    /// permutation does not fit this learner's observations.
    pub fn set_mirror(
        &mut self,
        mirror: Option<(maca_sim::ObsLayout, Vec<usize>)>,
    ) -> Result<(), LearnerError> {
        let on = mirror.is_some();
        self.replay.set_mirror(mirror);
        if on && !self.replay.mirrors() {
            return Err(LearnerError::Config {
                field: "mirror".to_owned(),
                reason: format!(
                    "the scenario's observations are not this learner's ({} UAVs of {} values)",
                    self.n, self.dim
                ),
            });
        }
        Ok(())
    }

    /// Refuses, from now on, chunks with a reward or an observation outside `bounds` (those
    /// of the run's scenario, [`maca_sim::Scenario::value_bounds`]).
    pub fn set_value_bounds(&mut self, bounds: maca_sim::ValueBounds) {
        self.bounds = Some(bounds);
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// Counters.
    pub fn counters(&self) -> CoreCounters {
        CoreCounters {
            limiter: self.limiter.state(),
            updates: self.trainer.updates(),
            ..self.counters
        }
    }

    /// Transitions in replay.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// Losses of the last update.
    pub fn last_losses(&self) -> Losses {
        self.last_losses
    }

    /// Sets both learning rates to `scale` times the configured ones (`lr_anneal_to`).
    pub fn set_lr_scale(&mut self, scale: f64) {
        self.trainer.set_lr_scale(scale);
    }

    /// The trainer (weights, checkpoints).
    pub fn trainer(&self) -> &Trainer {
        &self.trainer
    }

    /// Validates `chunk` and stores it, unless the rate limiter says to wait. An invalid chunk
    /// is counted and refused whole.
    pub fn ingest(&mut self, chunk: &TransitionChunk) -> Result<Ingest, LearnerError> {
        let checked = chunk
            .validate(self.n, self.dim)
            .and_then(|()| match &self.bounds {
                Some(b) => chunk.check_values(b),
                None => Ok(()),
            });
        if let Err(e) = checked {
            self.counters.chunks_refused += 1;
            return Err(e.into());
        }
        if !self.limiter.try_insert(chunk.len() as u64) {
            return Ok(Ingest::Backpressure);
        }
        self.replay.insert(chunk);
        self.counters.transitions += chunk.len() as u64;
        Ok(Ingest::Accepted)
    }

    /// One update if the limiter allows it; `Ok(None)` means "not yet" (replay too small or
    /// the ratio would be exceeded). Returns a new snapshot when the publish period is reached.
    pub fn train_step(&mut self) -> Result<Option<(Losses, Option<PolicySnapshot>)>, LearnerError> {
        if !self.limiter.try_sample(self.cfg.batch as u64) {
            return Ok(None);
        }
        self.replay
            .sample_into(self.cfg.batch, &mut self.rng, &mut self.batch);
        let losses = match self.trainer.update(&self.batch) {
            Ok(l) => {
                self.nonfinite_in_a_row = 0;
                l
            }
            // The check runs before the optimiser step, so the weights are untouched: drop
            // the batch and go on, unless every batch fails (then the nets are broken).
            Err(LearnerError::NonFinite { what, update })
                if self.nonfinite_in_a_row + 1 < MAX_NONFINITE_IN_A_ROW =>
            {
                self.nonfinite_in_a_row += 1;
                self.counters.updates_skipped += 1;
                tracing::warn!(
                    update,
                    skipped = self.counters.updates_skipped,
                    "the {what} of a batch is not finite: batch dropped, weights untouched"
                );
                return Ok(None);
            }
            Err(e) => return Err(e),
        };
        let b = self.batch.b.max(1) as f32;
        let losses = Losses {
            batch_terminal: self.batch.terminated.iter().sum::<f32>() / b,
            ..losses
        };
        self.last_losses = losses;
        if let Some(errors) = self.trainer.td_errors() {
            self.replay.update_priorities(&self.batch.slots, errors);
        }
        if self.average.is_some() && self.trainer.updates().is_multiple_of(AVERAGE_EVERY) {
            let current = self.trainer.plain_actor()?;
            if let Some(avg) = &mut self.average {
                avg.absorb(&current)?;
            }
        }
        let snapshot = if self
            .trainer
            .updates()
            .is_multiple_of(self.cfg.publish_every)
        {
            Some(self.publish()?)
        } else {
            None
        };
        Ok(Some((losses, snapshot)))
    }

    /// Publishes the current actor as a new policy version.
    pub fn publish(&mut self) -> Result<PolicySnapshot, LearnerError> {
        self.counters.policy_version += 1;
        self.snapshot()
    }

    /// The current actor at the current version.
    pub fn snapshot(&self) -> Result<PolicySnapshot, LearnerError> {
        Ok(PolicySnapshot {
            version: self.counters.policy_version,
            actor: self.trainer.actor_bytes()?,
        })
    }

    /// The averaged actor of `actor_average`, once it has taken in an update.
    fn averaged(&self) -> Option<&PlainActor> {
        self.average.as_ref().and_then(ActorAverage::actor)
    }

    /// The policy the run validates, keeps and reports: the averaged actor of
    /// `actor_average` once it has taken in an update, else the training actor.
    pub fn deployed_actor(&self) -> Result<PlainActor, LearnerError> {
        match self.averaged() {
            Some(avg) => Ok(avg.clone()),
            None => self.trainer.plain_actor(),
        }
    }

    /// Whether the deployed policy is an average (`actor_average` on and started).
    pub fn deploys_average(&self) -> bool {
        self.averaged().is_some()
    }

    /// What a checkpoint holds: every network and optimiser ([`Trainer::all_bytes`]) and the
    /// averaged actor under `actor_avg.` when there is one.
    pub fn checkpoint_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        let all = self.trainer.all_bytes()?;
        match self.averaged() {
            Some(avg) => Ok(io::append(&all, avg.named_tensors(AVERAGE_PREFIX))?),
            None => Ok(all),
        }
    }

    /// Reports time the driver waited on the limiter.
    pub fn add_wait(&mut self, insert_s: f64, sample_s: f64) {
        self.limiter.add_wait(insert_s, sample_s);
    }

    /// Restores networks and counters from a checkpoint (replay starts empty and refills up to
    /// the limiter's `min_size`, counted from the restored insert count).
    pub fn restore(&mut self, bytes: &[u8], counters: CoreCounters) -> Result<(), LearnerError> {
        // The averaged actor is read first, so a damaged one changes nothing.
        let average = match self.average {
            Some(_) => stored_average(bytes, &self.trainer.net_config())?,
            None => None,
        };
        if !self.trainer.load_all_bytes(bytes)? {
            tracing::info!("the checkpoint holds no optimiser state: Adam starts afresh");
        }
        self.trainer.set_updates(counters.updates);
        if let (Some(avg), Some(stored)) = (&mut self.average, average) {
            avg.restore(stored);
        }
        let mut lim = counters.limiter;
        // Replay is not checkpointed: make the limiter wait for min_size fresh transitions.
        lim.samples = ((lim.inserts as f64) * self.cfg.limiter.samples_per_insert) as u64;
        lim.inserts = lim.inserts.max(self.cfg.limiter.min_size);
        self.limiter = RateLimiter::with_state(self.cfg.limiter, lim);
        self.counters = counters;
        Ok(())
    }
}

/// The averaged actor (`actor_avg.*`) of checkpoint bytes: `None` when it holds none (written
/// before `actor_average` was on: the average starts afresh), an error when it is damaged.
pub fn stored_average(bytes: &[u8], net: &NetConfig) -> Result<Option<PlainActor>, LearnerError> {
    let tensors = weights::from_bytes(bytes, &Device::Cpu)?;
    if !tensors.keys().any(|k| k.starts_with(AVERAGE_PREFIX)) {
        return Ok(None);
    }
    let actor = PlainActor::from_tensors(net, |name| {
        tensors.get(&format!("{AVERAGE_PREFIX}{name}")).cloned()
    })?;
    Ok(Some(actor))
}

/// What `cfg.experimental.mirror` needs of `scenario`: `None` when it is off, else the observation layout
/// and the UAV permutation of the reflection; an error naming the field when the scenario is
/// not symmetric under it.
pub fn mirror_of(
    cfg: &TrainConfig,
    scenario: &maca_sim::Scenario,
) -> Result<Option<(maca_sim::ObsLayout, Vec<usize>)>, LearnerError> {
    if !cfg.experimental.mirror {
        return Ok(None);
    }
    let perm = scenario
        .mirror_permutation()
        .ok_or_else(|| LearnerError::Config {
            field: "mirror".to_owned(),
            reason: format!(
                "needs a scenario that the reflection y -> arena_height - y maps onto itself \
                 (swarm and obstacle spawn symmetric about the midline, as 2u1o and 4u2o); {} \
                 is not (3u1o's triangle points one way); set mirror = false",
                scenario.name
            ),
        })?;
    Ok(Some((scenario.layout(), perm)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limiter::LimiterConfig;
    use maca_sim::{EnvPool, Scenario};

    /// Small networks, batches of 32 at 4 samples per insert from 256 stored transitions.
    fn small_config() -> TrainConfig {
        TrainConfig {
            batch: 32,
            replay_capacity: 4096,
            limiter: LimiterConfig {
                samples_per_insert: 4.0,
                min_size: 256,
                error_buffer: 512.0,
            },
            actor_hidden: 32,
            critic_hidden: 32,
            ..TrainConfig::default()
        }
    }

    /// The in-process harness: the core plus simulated workers (env pools) over channels.
    #[test]
    fn harness_core_with_simulated_workers_over_channels() {
        let sc = Scenario::named("3u1o").unwrap();
        let (n, dim) = (sc.n_uavs, sc.layout().dim);
        let cfg = TrainConfig {
            publish_every: 5,
            ..small_config()
        };
        let mut core = LearnerCore::new(cfg, n, dim).unwrap();
        let (tx, rx) = std::sync::mpsc::sync_channel::<TransitionChunk>(4);
        let workers: Vec<_> = (0..2u64)
            .map(|w| {
                let tx = tx.clone();
                let sc = sc.clone();
                std::thread::spawn(move || {
                    let mut pool = EnvPool::new(sc, 4, w * 1000).unwrap();
                    for _ in 0..100 {
                        let obs = pool.obs().to_vec();
                        let actions = vec![0.1f32; 4 * n];
                        let s = pool.step(&actions).unwrap();
                        let eas = vec![false; actions.len()];
                        let chunk = TransitionChunk::from_pool_step(w, 0, obs, actions, eas, &s);
                        if tx.send(chunk).is_err() {
                            return;
                        }
                    }
                })
            })
            .collect();
        drop(tx);
        let mut pending: Option<TransitionChunk> = None;
        let mut published = 0;
        loop {
            if pending.is_none() {
                match rx.recv() {
                    Ok(c) => pending = Some(c),
                    Err(_) => break,
                }
            }
            if let Some(c) = pending.take()
                && core.ingest(&c).unwrap() == Ingest::Backpressure
            {
                pending = Some(c);
            }
            while let Some((l, snap)) = core.train_step().unwrap() {
                assert!(l.critic.is_finite());
                published += usize::from(snap.is_some());
            }
        }
        for w in workers {
            w.join().unwrap();
        }
        let c = core.counters();
        assert_eq!(c.transitions, 2 * 100 * 4, "every transition was ingested");
        // Samples per insert is held: updates * batch ~ 4 * (inserts - min_size) + slack.
        let sampled = c.updates * 32;
        assert!(sampled as f64 <= 4.0 * 800.0 + 512.0, "{c:?}");
        assert!(c.updates > 50, "{c:?}");
        assert_eq!(published as u64, c.updates / 5);
        assert_eq!(c.policy_version, c.updates / 5);
        // Without updates the workers are held back once they are error_buffer ahead.
        let mut pool = EnvPool::new(sc.clone(), 4, 99).unwrap();
        let mut accepted = 0;
        let blocked = loop {
            let obs = pool.obs().to_vec();
            let actions = vec![0.0f32; 4 * n];
            let s = pool.step(&actions).unwrap();
            let eas = vec![false; actions.len()];
            let chunk = TransitionChunk::from_pool_step(0, 0, obs, actions, eas, &s);
            match core.ingest(&chunk).unwrap() {
                Ingest::Accepted => accepted += 1,
                Ingest::Backpressure => break accepted,
            }
            assert!(accepted < 1000, "never blocked");
        };
        // From the lower bound of diff (the learner sampled all it could) to the upper one is
        // 2 error_buffer / spi = 256 transitions = 64 chunks of 4.
        assert!(blocked <= 64, "{blocked}");
        assert!(core.counters().limiter.inserts_blocked > 0);
        // A malformed chunk is refused and counted, and nothing reaches replay.
        let before = core.replay_len();
        let bad = TransitionChunk {
            n,
            dim,
            rewards: vec![f32::NAN],
            ..Default::default()
        };
        assert!(core.ingest(&bad).is_err());
        assert_eq!(core.counters().chunks_refused, 1);
        assert_eq!(core.replay_len(), before);
    }

    /// `lap_alpha`: every trained row's slot gets the priority of its TD error, through the
    /// core, before anything else is inserted.
    #[test]
    fn lap_priorities_follow_the_trained_rows() {
        let sc = Scenario::named("3u1o").unwrap();
        let (n, dim) = (sc.n_uavs, sc.layout().dim);
        let cfg = TrainConfig {
            experimental: crate::config::Experimental {
                lap_alpha: 0.5,
                ..crate::config::Experimental::default()
            },
            ..small_config()
        };
        let mut core = LearnerCore::new(cfg, n, dim).unwrap();
        let mut pool = EnvPool::new(sc, 4, 7).unwrap();
        let mut checked = 0;
        for _ in 0..200 {
            let obs = pool.obs().to_vec();
            let actions = vec![0.3f32; 4 * n];
            let s = pool.step(&actions).unwrap();
            let eas = vec![false; actions.len()];
            let chunk = TransitionChunk::from_pool_step(0, 0, obs, actions, eas, &s);
            if core.ingest(&chunk).unwrap() == Ingest::Backpressure {
                continue;
            }
            while core.train_step().unwrap().is_some() {
                let errors = core.trainer.td_errors().unwrap().to_vec();
                let slots = &core.batch.slots;
                let p = core.replay.priorities().unwrap();
                assert_eq!((errors.len(), slots.len()), (32, 32));
                for (k, (&slot, &e)) in slots.iter().zip(&errors).enumerate() {
                    // A slot drawn twice keeps its last row's error.
                    if slots[k + 1..].contains(&slot) {
                        continue;
                    }
                    assert_eq!(p.get(slot), p.priority(e), "slot {slot}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000, "{checked}");
        let p = core.replay.priorities().unwrap();
        assert!(p.max() > 1.0, "no error above the floor: {}", p.max());
    }

    #[test]
    fn mirror_is_refused_for_an_asymmetric_scenario_and_kept_for_a_symmetric_one() {
        let cfg = TrainConfig {
            experimental: crate::config::Experimental {
                mirror: true,
                ..crate::config::Experimental::default()
            },
            ..small_config()
        };
        for (name, ok) in [("3u1o", false), ("4u2o", true), ("2u1o", true)] {
            let sc = Scenario::named(name).unwrap();
            let mut core = LearnerCore::new(cfg.clone(), sc.n_uavs, sc.layout().dim).unwrap();
            match mirror_of(&cfg, &sc).and_then(|m| core.set_mirror(m)) {
                Ok(()) => assert!(ok && core.replay.mirrors(), "{name}"),
                Err(e) => {
                    let e = e.to_string();
                    assert!(!ok && e.contains("mirror") && e.contains(name), "{e}");
                }
            }
        }
        // Off: nothing to check, whatever the scenario.
        let sc = Scenario::named("3u1o").unwrap();
        let mut core = LearnerCore::new(
            TrainConfig {
                experimental: crate::config::Experimental {
                    mirror: false,
                    ..crate::config::Experimental::default()
                },
                ..cfg
            },
            sc.n_uavs,
            sc.layout().dim,
        )
        .unwrap();
        let off = mirror_of(core.config(), &sc).unwrap();
        assert!(off.is_none() && core.set_mirror(off).is_ok() && !core.replay.mirrors());
        // A permutation of the wrong length is refused by name.
        let e = core
            .set_mirror(Some((sc.layout(), vec![0, 1])))
            .unwrap_err()
            .to_string();
        assert!(e.contains("mirror") && !core.replay.mirrors(), "{e}");
    }
}
