//! One full update: critic TD(0) against the target critic and target actor, the actor step
//! with the configured credit assignment, and soft target updates (SPEC A3).

use candle_core::{DType, Device, Tensor};
use maca_policy::credit::{advantages, gaussian_log_prob, mean_agent_sum};
use maca_policy::nets::{Actor, Critic, Owned, copy_vars, new_actor, new_critic};
use maca_policy::optim::{Adam, soft_update_fused};
use maca_policy::{NetConfig, weights};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::config::{ActorUpdate, TrainConfig};
use crate::error::LearnerError;
use crate::replay::Batch;

/// What one update measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Losses {
    /// Critic MSE against the TD target.
    pub critic: f32,
    /// Actor loss.
    pub actor: f32,
    /// Mean Q(s, a) over the batch.
    pub q_mean: f32,
}

/// The networks, their targets and optimisers.
pub struct Trainer {
    cfg: TrainConfig,
    net: NetConfig,
    n: usize,
    device: Device,
    actor: Owned<Actor>,
    critic: Owned<Critic>,
    target_actor: Owned<Actor>,
    target_critic: Owned<Critic>,
    opt_actor: Adam,
    opt_critic: Adam,
    rng: StdRng,
    updates: u64,
    last_actor_loss: f32,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("net", &self.net)
            .field("updates", &self.updates)
            .finish()
    }
}

impl Trainer {
    /// Fresh networks for `n` UAVs with `obs_dim` observation values, initialised from
    /// `cfg.seed`; targets start as copies.
    pub fn new(
        cfg: &TrainConfig,
        n: usize,
        obs_dim: usize,
        device: Device,
    ) -> Result<Self, LearnerError> {
        cfg.validate()?;
        let net = NetConfig {
            actor_hidden: cfg.actor_hidden,
            critic_hidden: cfg.critic_hidden,
            ..NetConfig::paper(obs_dim, n)
        };
        let actor = new_actor(&net, &device, cfg.seed.wrapping_add(1))?;
        let critic = new_critic(&net, &device, cfg.seed.wrapping_add(2))?;
        let target_actor = new_actor(&net, &device, 0)?;
        let target_critic = new_critic(&net, &device, 0)?;
        copy_vars(&target_actor.vars, &actor.vars)?;
        copy_vars(&target_critic.vars, &critic.vars)?;
        let opt_actor = Adam::new(actor.vars.all_vars(), cfg.lr_actor);
        let opt_critic = Adam::new(critic.vars.all_vars(), cfg.lr_critic);
        Ok(Self {
            cfg: cfg.clone(),
            net,
            n,
            device,
            actor,
            critic,
            target_actor,
            target_critic,
            opt_actor,
            opt_critic,
            rng: StdRng::seed_from_u64(maca_sim::rng::derive_seed(&[cfg.seed, 17])),
            updates: 0,
            last_actor_loss: 0.0,
        })
    }

    /// Network sizes.
    pub fn net_config(&self) -> NetConfig {
        self.net
    }

    /// Updates done.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Sets the update counter (when resuming).
    pub fn set_updates(&mut self, updates: u64) {
        self.updates = updates;
    }

    /// The actor's weights as safetensors bytes (what workers receive).
    pub fn actor_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        Ok(weights::to_bytes(&[("", &self.actor.vars)])?)
    }

    /// Every network as one safetensors buffer (for checkpoints).
    pub fn all_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        Ok(weights::to_bytes(&[
            ("actor.", &self.actor.vars),
            ("critic.", &self.critic.vars),
            ("target_actor.", &self.target_actor.vars),
            ("target_critic.", &self.target_critic.vars),
        ])?)
    }

    /// Loads every network from a checkpoint buffer; all four are checked (names, shapes,
    /// finiteness) before anything changes.
    pub fn load_all_bytes(&mut self, bytes: &[u8]) -> Result<(), LearnerError> {
        let t = weights::from_bytes(bytes, &self.device)?;
        weights::load_groups(
            &[
                ("actor.", &self.actor.vars),
                ("critic.", &self.critic.vars),
                ("target_actor.", &self.target_actor.vars),
                ("target_critic.", &self.target_critic.vars),
            ],
            &t,
        )?;
        Ok(())
    }

    /// One update on `batch`: critic, actor, targets.
    pub fn update(&mut self, batch: &Batch) -> Result<Losses, LearnerError> {
        let (b, n, d) = (batch.b, self.n, self.net.obs_dim);
        let dev = &self.device;
        let obs = Tensor::from_slice(&batch.obs, (b, n, d), dev)?;
        let next_obs = Tensor::from_slice(&batch.next_obs, (b, n, d), dev)?;
        let act = Tensor::from_slice(&batch.actions, (b, n), dev)?;
        let rew = Tensor::from_slice(&batch.rewards, b, dev)?;
        let term = Tensor::from_slice(&batch.terminated, b, dev)?;
        let ones = Tensor::ones((b, n), DType::F32, dev)?;

        // Critic: y = r + gamma (1 - terminated) Q'(s', mu'(o')).
        let mut next_a = self
            .target_actor
            .net
            .forward(&next_obs.reshape((b * n, d))?)?
            .reshape((b, n))?;
        if self.cfg.target_noise > 0.0 {
            let s = self.cfg.target_noise;
            let noise: Vec<f32> = (0..b * n)
                .map(|_| {
                    (s * maca_sim::rng::standard_normal(&mut self.rng)).clamp(-2.5 * s, 2.5 * s)
                        as f32
                })
                .collect();
            next_a = (next_a + Tensor::from_vec(noise, (b, n), dev)?)?.clamp(-1.0f32, 1.0f32)?;
        }
        let q_next = self.target_critic.net.q(&next_obs, &ones, &next_a, &ones)?;
        let y = (rew + ((1.0 - term)? * q_next)?.affine(self.cfg.gamma, 0.0)?)?.detach();
        let q = self.critic.net.q(&obs, &ones, &act, &ones)?;
        let critic_loss = (q.clone() - y)?.sqr()?.mean_all()?;
        let critic_l: f32 = critic_loss.to_scalar()?;
        if !critic_l.is_finite() {
            return Err(LearnerError::NonFinite {
                what: "critic loss",
                update: self.updates,
            });
        }
        self.opt_critic.backward_step(&critic_loss)?;

        if !(self.updates + 1).is_multiple_of(self.cfg.actor_every) {
            soft_update_fused(&self.target_critic.vars, &self.critic.vars, self.cfg.tau)?;
            self.updates += 1;
            return Ok(Losses {
                critic: critic_l,
                actor: self.last_actor_loss,
                q_mean: q.mean_all()?.to_scalar()?,
            });
        }
        // Actor, through a critic whose weights get no gradient.
        let critic = self.critic.net.detached();
        let mu = self
            .actor
            .net
            .forward(&obs.reshape((b * n, d))?)?
            .reshape((b, n))?;
        let actor_loss = match self.cfg.actor_update {
            ActorUpdate::Dpg => {
                let (adv, _) = advantages(&self.cfg.credit, &critic, &obs, &mu, &mut self.rng)?;
                mean_agent_sum(&adv)?.neg()?
            }
            ActorUpdate::Pg => {
                let sigma = self.cfg.pg_sigma;
                // Drawn from the trainer's seeded generator (candle's CPU one cannot be seeded).
                let noise: Vec<f32> = (0..b * n)
                    .map(|_| maca_sim::rng::standard_normal(&mut self.rng) as f32)
                    .collect();
                let noise = Tensor::from_vec(noise, (b, n), dev)?;
                let sample = (mu.detach() + (noise * sigma)?)?;
                let executed = sample.clamp(-1.0f32, 1.0f32)?;
                let (adv, _) =
                    advantages(&self.cfg.credit, &critic, &obs, &executed, &mut self.rng)?;
                let logp = gaussian_log_prob(&sample, &mu, sigma)?;
                mean_agent_sum(&(logp * adv.detach())?)?.neg()?
            }
        };
        let actor_l: f32 = actor_loss.to_scalar()?;
        self.last_actor_loss = actor_l;
        if !actor_l.is_finite() {
            return Err(LearnerError::NonFinite {
                what: "actor loss",
                update: self.updates,
            });
        }
        self.opt_actor.backward_step(&actor_loss)?;

        soft_update_fused(&self.target_critic.vars, &self.critic.vars, self.cfg.tau)?;
        soft_update_fused(&self.target_actor.vars, &self.actor.vars, self.cfg.tau)?;
        self.updates += 1;
        Ok(Losses {
            critic: critic_l,
            actor: actor_l,
            q_mean: q.mean_all()?.to_scalar()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(b: usize, n: usize, d: usize, terminated: f32, reward: f32) -> Batch {
        Batch {
            b,
            obs: vec![0.1; b * n * d],
            actions: vec![0.0; b * n],
            rewards: vec![reward; b],
            next_obs: vec![0.1; b * n * d],
            terminated: vec![terminated; b],
        }
    }

    #[test]
    fn td_target_masks_terminal_but_not_truncated_transitions() {
        // On a constant state with reward 1 the critic converges to y = 1 + gamma Q' (a fixed
        // point 1 / (1 - gamma) = 2 with gamma 0.5) when the transition bootstraps, and to
        // y = 1 when it is terminal. Truncated transitions are stored as not terminal.
        let cfg = TrainConfig {
            gamma: 0.5,
            tau: 1.0,
            lr_critic: 3e-3,
            lr_actor: 1e-6,
            batch: 8,
            replay_capacity: 8,
            limiter: crate::limiter::LimiterConfig {
                samples_per_insert: 1.0,
                min_size: 8,
                error_buffer: 8.0,
            },
            actor_hidden: 16,
            critic_hidden: 16,
            ..TrainConfig::default()
        };
        for (term, want) in [(1.0, 1.0), (0.0, 2.0)] {
            let mut t = Trainer::new(&cfg, 2, 4, Device::Cpu).unwrap();
            let mut l = Losses::default();
            for _ in 0..1500 {
                l = t.update(&batch(8, 2, 4, term, 1.0)).unwrap();
            }
            assert!(
                (l.q_mean - want).abs() < 0.1,
                "terminated {term}: Q = {}",
                l.q_mean
            );
        }
    }

    #[test]
    fn a_non_finite_loss_stops_with_a_clear_error() {
        let cfg = TrainConfig {
            actor_hidden: 8,
            critic_hidden: 8,
            batch: 4,
            ..TrainConfig::default()
        };
        let mut t = Trainer::new(&cfg, 2, 4, Device::Cpu).unwrap();
        let before = t.all_bytes().unwrap();
        // (Q - y)^2 with y ~ 3e38 overflows f32.
        let err = t.update(&batch(4, 2, 4, 0.0, 3e38)).unwrap_err();
        assert!(
            matches!(
                err,
                LearnerError::NonFinite {
                    what: "critic loss",
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("last good checkpoint"));
        assert_eq!(t.all_bytes().unwrap(), before, "no step was taken");
        assert_eq!(t.updates(), 0);
    }

    #[test]
    fn checkpoint_buffer_round_trip_and_mismatch() {
        let cfg = TrainConfig {
            actor_hidden: 16,
            critic_hidden: 16,
            ..TrainConfig::default()
        };
        let a = Trainer::new(&cfg, 3, 38, Device::Cpu).unwrap();
        let bytes = a.all_bytes().unwrap();
        let mut b = Trainer::new(
            &TrainConfig {
                seed: 9,
                ..cfg.clone()
            },
            3,
            38,
            Device::Cpu,
        )
        .unwrap();
        assert_ne!(b.all_bytes().unwrap(), bytes);
        b.load_all_bytes(&bytes).unwrap();
        assert_eq!(b.all_bytes().unwrap(), bytes);
        let mut other = Trainer::new(&cfg, 4, 38, Device::Cpu).unwrap();
        let before = other.all_bytes().unwrap();
        let err = other.load_all_bytes(&bytes).unwrap_err();
        assert!(err.to_string().contains("another scenario"), "{err}");
        assert_eq!(other.all_bytes().unwrap(), before);
        assert!(other.load_all_bytes(&bytes[..100]).is_err());
    }

    #[test]
    fn every_credit_and_mode_runs_an_update() {
        for credit in ["maca", "coma", "shapley", "none"] {
            for mode in [ActorUpdate::Pg, ActorUpdate::Dpg] {
                let cfg = TrainConfig {
                    credit: maca_policy::Credit::by_name(credit).unwrap(),
                    actor_update: mode,
                    batch: 4,
                    actor_hidden: 8,
                    critic_hidden: 8,
                    ..TrainConfig::default()
                };
                let mut t = Trainer::new(&cfg, 3, 38, Device::Cpu).unwrap();
                let l = t.update(&batch(4, 3, 38, 0.0, 1.0)).unwrap();
                assert!(
                    l.critic.is_finite() && l.actor.is_finite(),
                    "{credit} {mode:?}"
                );
                assert_eq!(t.updates(), 1);
            }
        }
    }
}
