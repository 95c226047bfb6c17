//! The candle backend of [`super::Trainer`]: the reference implementation, through candle's
//! autograd, of every configuration.

use candle_core::{DType, Device, Tensor};
use maca_policy::credit::{advantages, gaussian_log_prob, mean_agent_sum, repeat_rows};
use maca_policy::nets::{Actor, Critic, Owned, copy_vars, new_actor, new_critic};
use maca_policy::optim::{Adam, soft_update_fused};
use maca_policy::weights;

use crate::config::{ActorUpdate, DpgOthers, TrainConfig};
use crate::error::LearnerError;
use crate::replay::Batch;

use super::{ADAM_ACTOR, ADAM_CRITIC, Caps, Common, Losses, TrainerBackend, mean_and_std, noise};
use crate::config::Backend;
use maca_policy::Credit;

/// The candle backend: the networks, their targets and optimisers as candle variables, the
/// update through candle's autograd. Supports every configuration.
pub struct CandleTrainer {
    common: Common,
    device: Device,
    actor: Owned<Actor>,
    critic: Owned<Critic>,
    critic2: Option<Owned<Critic>>,
    target_actor: Owned<Actor>,
    target_critic: Owned<Critic>,
    target_critic2: Option<Owned<Critic>>,
    opt_actor: Adam,
    opt_critic: Adam,
    /// The actor step's fields of [`Losses`] from the last update that had one.
    last_actor: Losses,
}

impl std::fmt::Debug for CandleTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CandleTrainer")
            .field("net", &self.common.net)
            .field("updates", &self.common.updates)
            .finish()
    }
}

fn mse(q: &Tensor, y: &Tensor) -> candle_core::Result<Tensor> {
    (q - y)?.sqr()?.mean_all()
}

/// The variables of `vars` named `prefix + name`, sorted by name (a `VarMap` iterates in hash
/// order, which differs between processes).
fn named_vars(
    prefix: &str,
    vars: &candle_nn::VarMap,
) -> Result<Vec<(String, candle_core::Var)>, LearnerError> {
    let data = vars
        .data()
        .lock()
        .map_err(|_| LearnerError::Poisoned("the variable map"))?;
    let mut v: Vec<(String, candle_core::Var)> = data
        .iter()
        .map(|(k, var)| (format!("{prefix}{k}"), var.clone()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(v)
}

impl TrainerBackend for CandleTrainer {
    fn caps() -> Caps {
        Caps {
            backend: Backend::Candle,
            paper_critic: true,
            pg_credits: &Credit::NAMES,
            actor_search: false,
            critic_dropout: false,
            lap: false,
            update_threads: false,
        }
    }

    fn kind(&self) -> Backend {
        Backend::Candle
    }

    fn common(&self) -> &Common {
        &self.common
    }

    fn common_mut(&mut self) -> &mut Common {
        &mut self.common
    }

    fn set_learning_rates(&mut self, actor: f64, critic: f64) {
        self.opt_actor.set_lr(actor);
        self.opt_critic.set_lr(critic);
    }

    /// One update on `batch`: critic(s), and on every `actor_every`-th update the actor and
    /// the targets.
    fn update(&mut self, batch: &Batch) -> Result<Losses, LearnerError> {
        let (b, n, d) = (batch.b, self.common.n, self.common.net.obs_dim);
        let dev = self.device.clone();
        let obs = Tensor::from_slice(&batch.obs, (b, n, d), &dev)?;
        let next_obs = Tensor::from_slice(&batch.next_obs, (b, n, d), &dev)?;
        let act = Tensor::from_slice(&batch.actions, (b, n), &dev)?;
        let rew = Tensor::from_slice(&batch.rewards, b, &dev)?;
        let rew = if self.common.cfg.reward_scale == 1.0 {
            rew
        } else {
            rew.affine(self.common.cfg.reward_scale, 0.0)?
        };
        // The bootstrap weight replay computed: gamma^m (1 - terminated) of an m-step return.
        let bootstrap = Tensor::from_slice(&batch.discount, b, &dev)?;
        let ones = Tensor::ones((b, n), DType::F32, &dev)?;

        // Critic: y = r + gamma^m (1 - terminated) min_k Q'_k(s', mu'(o') + clipped noise).
        let mut next_a = self
            .target_actor
            .net
            .forward(&next_obs.reshape((b * n, d))?)?
            .reshape((b, n))?;
        if self.common.cfg.target_noise > 0.0 {
            let noise = self.noise(
                b * n,
                self.common.cfg.target_noise,
                self.common.cfg.target_noise_clip,
            );
            next_a = (next_a + Tensor::from_vec(noise, (b, n), &dev)?)?.clamp(-1.0f32, 1.0f32)?;
        }
        let mut q_next = self.target_critic.net.q(&next_obs, &ones, &next_a, &ones)?;
        if let Some(t2) = &self.target_critic2 {
            q_next = q_next.minimum(&t2.net.q(&next_obs, &ones, &next_a, &ones)?)?;
        }
        let y = (rew + (bootstrap * q_next)?)?.detach();
        let q = self.critic.net.q(&obs, &ones, &act, &ones)?;
        let loss1 = mse(&q, &y)?;
        let critic_l: f32 = loss1.to_scalar()?;
        let mut critic_loss = loss1;
        if let Some(c2) = &self.critic2 {
            critic_loss = (critic_loss + mse(&c2.net.q(&obs, &ones, &act, &ones)?, &y)?)?;
        }
        let total: f32 = critic_loss.to_scalar()?;
        if !(critic_l.is_finite() && total.is_finite()) {
            return Err(LearnerError::NonFinite {
                what: "critic loss",
                update: self.common.updates,
            });
        }
        let td_abs: f32 = (&q - &y)?.abs()?.mean_all()?.to_scalar()?;
        let q_mean: f32 = q.mean_all()?.to_scalar()?;
        let critic_grad_norm =
            self.opt_critic
                .backward_step_clipped(&critic_loss, self.common.grad_clip())? as f32;

        if self.common.actor_turn() {
            self.actor_step(&obs, &act)?;
            self.soft_update_targets()?;
        }
        self.common.updates += 1;
        // batch_terminal is filled in by the core, which holds the batch.
        Ok(Losses {
            critic: critic_l,
            q_mean,
            td_abs,
            critic_grad_norm,
            ..self.last_actor
        })
    }

    /// The actor's weights as safetensors bytes (what workers receive).
    fn actor_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        Ok(weights::to_bytes(&[("", &self.actor.vars)])?)
    }

    /// Every network and both optimisers' moments as one safetensors buffer (for
    /// checkpoints: a resumed run continues Adam where it stopped instead of restarting its
    /// moments and bias correction).
    fn all_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        let mut extra = self.opt_actor.state_tensors(ADAM_ACTOR)?;
        extra.extend(self.opt_critic.state_tensors(ADAM_CRITIC)?);
        Ok(weights::to_bytes_with(&self.groups(), extra)?)
    }

    /// Loads every network from a checkpoint buffer; all of them are checked (names, shapes,
    /// finiteness) before anything changes. Optimiser moments are restored when the buffer
    /// has them (`Ok(false)` when it has none: they start from zero).
    fn load_all_bytes(&mut self, bytes: &[u8]) -> Result<bool, LearnerError> {
        let t = weights::from_bytes(bytes, &self.device)?;
        weights::load_groups(&self.groups(), &t)?;
        let a = self.opt_actor.load_state(&t, ADAM_ACTOR)?;
        let c = self.opt_critic.load_state(&t, ADAM_CRITIC)?;
        Ok(a && c)
    }

    /// `Q_1(s, mu(o)) / reward_scale` for joint observations `[rows, n, dim]` (a diagnostic:
    /// the critic's estimate of the greedy policy's value in reward units, compared with the
    /// Monte-Carlo return).
    fn q_greedy(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>, LearnerError> {
        let (n, d) = (self.common.n, self.common.net.obs_dim);
        let o = Tensor::from_slice(obs, (rows, n, d), &self.device)?;
        let mu = self
            .actor
            .net
            .forward(&o.reshape((rows * n, d))?)?
            .reshape((rows, n))?;
        let ones = Tensor::ones((rows, n), DType::F32, &self.device)?;
        // In reward units: the critic learns the scaled reward.
        let q = self.critic.net.q(&o, &ones, &mu, &ones)?;
        let q = q.detach().affine(1.0 / self.common.cfg.reward_scale, 0.0)?;
        Ok(q.to_vec1()?)
    }
}

impl CandleTrainer {
    /// Fresh networks for `n` UAVs with `obs_dim` observation values, initialised from
    /// `cfg.seed`; targets start as copies.
    pub fn new(
        cfg: &TrainConfig,
        n: usize,
        obs_dim: usize,
        device: Device,
    ) -> Result<Self, LearnerError> {
        let common = Common::new(cfg, n, obs_dim)?;
        cfg.check(&Self::caps())?;
        let net = common.net;
        let actor = new_actor(&net, &device, cfg.seed.wrapping_add(1))?;
        let critic = new_critic(&net, &device, cfg.seed.wrapping_add(2))?;
        let target_actor = new_actor(&net, &device, 0)?;
        let target_critic = new_critic(&net, &device, 0)?;
        copy_vars(&target_actor.vars, &actor.vars)?;
        copy_vars(&target_critic.vars, &critic.vars)?;
        let (critic2, target_critic2) = if cfg.twin_critics {
            let c2 = new_critic(&net, &device, cfg.seed.wrapping_add(3))?;
            let t2 = new_critic(&net, &device, 0)?;
            copy_vars(&t2.vars, &c2.vars)?;
            (Some(c2), Some(t2))
        } else {
            (None, None)
        };
        let opt_actor = Adam::named(named_vars("actor.", &actor.vars)?, cfg.lr_actor);
        let mut critic_vars = named_vars("critic.", &critic.vars)?;
        if let Some(c2) = &critic2 {
            critic_vars.extend(named_vars("critic2.", &c2.vars)?);
        }
        let opt_critic = Adam::named(critic_vars, cfg.lr_critic);
        Ok(Self {
            common,
            device,
            actor,
            critic,
            critic2,
            target_actor,
            target_critic,
            target_critic2,
            opt_actor,
            opt_critic,
            last_actor: Losses::default(),
        })
    }

    fn groups(&self) -> Vec<(&'static str, &candle_nn::VarMap)> {
        let mut g = vec![
            ("actor.", &self.actor.vars),
            ("critic.", &self.critic.vars),
            ("target_actor.", &self.target_actor.vars),
            ("target_critic.", &self.target_critic.vars),
        ];
        if let (Some(c2), Some(t2)) = (&self.critic2, &self.target_critic2) {
            g.push(("critic2.", &c2.vars));
            g.push(("target_critic2.", &t2.vars));
        }
        g
    }

    fn noise(&mut self, len: usize, sigma: f64, clip: f64) -> Vec<f32> {
        let mut out = vec![0.0; len];
        noise(&mut self.common.rng, sigma, clip, &mut out);
        out
    }

    /// The actor loss of `cfg.actor_update` (before the step), and the greedy actions.
    /// Also returns the advantages' spread (`Losses::adv_std`; 0 for `dpg`).
    fn actor_loss(
        &mut self,
        obs: &Tensor,
        act: &Tensor,
    ) -> Result<(Tensor, Tensor, f32), LearnerError> {
        let (b, n, d) = obs.dims3()?;
        let dev = self.device.clone();
        // Through a critic whose weights get no gradient.
        let critic = self.critic.net.detached();
        let mu = self
            .actor
            .net
            .forward(&obs.reshape((b * n, d))?)?
            .reshape((b, n))?;
        let mut adv_std = 0.0;
        let loss = match self.common.cfg.actor_update {
            ActorUpdate::Dpg => dpg_loss(&critic, obs, &mu, act, self.common.cfg.dpg_others)?,
            ActorUpdate::Pg => {
                let (k, sigma) = (self.common.cfg.pg_samples, self.common.cfg.pg_sigma);
                let (obs_k, mu_k) = if k == 1 {
                    (obs.clone(), mu.clone())
                } else {
                    (repeat_rows(obs, k)?, repeat_rows(&mu, k)?)
                };
                // Drawn from the trainer's seeded generator (candle's CPU one cannot be seeded).
                let noise = self.noise(k * b * n, 1.0, f64::INFINITY);
                let noise = Tensor::from_vec(noise, (k * b, n), &dev)?;
                let sample = (mu_k.detach() + (noise * sigma)?)?;
                let executed = sample.clamp(-1.0f32, 1.0f32)?;
                // The policy's mean, where COMA with centre = "policy_mean" draws its samples.
                let mean = mu_k.detach();
                let (adv, _) = advantages(
                    &self.common.cfg.credit,
                    &critic,
                    &obs_k,
                    &executed,
                    Some(&mean),
                    &mut self.common.rng,
                )?;
                let mut adv = adv.detach();
                if self.common.cfg.pg_centre && k > 1 {
                    // Rows are copy-major (repeat_rows): [k, b, n].
                    let per_state = adv.reshape((k, b, n))?;
                    let mean = per_state.mean_keepdim(0)?;
                    adv = per_state.broadcast_sub(&mean)?.reshape((k * b, n))?;
                }
                adv_std = mean_and_std(&adv.flatten_all()?.to_vec1::<f32>()?).1;
                if self.common.cfg.pg_normalize {
                    let mean = adv.mean_all()?;
                    let centred = adv.broadcast_sub(&mean)?;
                    let std = centred.sqr()?.mean_all()?.sqrt()?;
                    adv = centred.broadcast_div(&(std + 1e-6)?)?;
                }
                let logp = gaussian_log_prob(&sample, &mu_k, sigma)?;
                mean_agent_sum(&(logp * adv)?)?.neg()?
            }
        };
        Ok((loss, mu, adv_std))
    }

    /// `target <- tau net + (1 - tau) target` for the critics and the actor.
    fn soft_update_targets(&self) -> Result<(), LearnerError> {
        let tau = self.common.cfg.tau;
        soft_update_fused(&self.target_critic.vars, &self.critic.vars, tau)?;
        if let (Some(t2), Some(c2)) = (&self.target_critic2, &self.critic2) {
            soft_update_fused(&t2.vars, &c2.vars, tau)?;
        }
        soft_update_fused(&self.target_actor.vars, &self.actor.vars, tau)?;
        Ok(())
    }

    fn actor_step(&mut self, obs: &Tensor, act: &Tensor) -> Result<(), LearnerError> {
        let (loss, mu, adv_std) = self.actor_loss(obs, act)?;
        let actor_l: f32 = loss.to_scalar()?;
        if !actor_l.is_finite() {
            return Err(LearnerError::NonFinite {
                what: "actor loss",
                update: self.common.updates,
            });
        }
        let saturated: f32 = mu
            .detach()
            .abs()?
            .ge(0.95f32)?
            .to_dtype(DType::F32)?
            .mean_all()?
            .to_scalar()?;
        let norm = self
            .opt_actor
            .backward_step_clipped(&loss, self.common.grad_clip())? as f32;
        self.last_actor = Losses {
            actor: actor_l,
            actor_grad_norm: norm,
            saturated,
            adv_std,
            ..Losses::default()
        };
        Ok(())
    }
}

/// The deterministic actor loss: `-mean_b sum_i Q(s, a^(i))`, where `a^(i)` carries
/// `mu(o_i)` (with gradient) in slot i and, elsewhere, the replayed actions (`replay`) or the
/// current policy's, detached (`policy`, whose sum over i has the gradient of `Q(s, mu(o))`
/// and is computed that way, in one row per sample).
pub fn dpg_loss(
    critic: &Critic,
    obs: &Tensor,
    mu: &Tensor,
    act: &Tensor,
    others: DpgOthers,
) -> Result<Tensor, LearnerError> {
    let (b, n, _) = obs.dims3()?;
    let dev = obs.device();
    match others {
        DpgOthers::Policy => {
            let ones = Tensor::ones((b, n), DType::F32, dev)?;
            Ok(critic.q(obs, &ones, mu, &ones)?.mean_all()?.neg()?)
        }
        DpgOthers::Replay => {
            // Row (i, b): the replayed joint action of sample b with slot i replaced by
            // mu(o_i). The mask keeps the gradient to mu only in slot i.
            let eye = Tensor::eye(n, DType::F32, dev)?
                .unsqueeze(1)?
                .broadcast_as((n, b, n))?
                .contiguous()?
                .reshape((n * b, n))?;
            let keep = (1.0 - &eye)?;
            let a = ((repeat_rows(act, n)? * keep)? + (repeat_rows(mu, n)? * &eye)?)?;
            let ones = Tensor::ones((n * b, n), DType::F32, dev)?;
            let q = critic.q(&repeat_rows(obs, n)?, &ones, &a, &ones)?;
            // Sum over agents, mean over the batch.
            Ok((q.sum_all()? / b as f64)?.neg()?)
        }
    }
}

#[cfg(test)]
mod tests;
