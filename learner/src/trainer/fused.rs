//! The fused backend of [`super::Trainer`]: the same update as [`super::CandleTrainer`] for
//! `critic_arch = "mlp"` and `actor_update = "dpg"` (either `dpg_others`, one or two critics,
//! target noise, reward scaling, gradient clipping), over flat `f32` buffers with the
//! hand-written passes of [`maca_policy::fused`] and workspaces reused across updates.
//!
//! It starts from the weights the candle trainer builds for the same seed and draws the target
//! noise from the same generator in the same order, so both backends compute the same updates
//! up to float rounding (the tests in this file check that), and their checkpoints carry the
//! same tensor names and shapes.
//!
//! The deterministic actor loss goes through the critic's first layer in factored form: with
//! `z_b = W1 x_b + b1` the first-layer pre-activations at the replayed joint action, the row in
//! which agent i's action is replaced by `mu(o_i)` has pre-activations `z_b + W1[:, a_i]
//! (mu(o_i) - a_i)`, so the `n` rows of a sample cost one matrix product, not `n`, and the
//! gradient to `mu(o_i)` is the first-layer delta dotted with that one weight column.

use candle_core::Device;
use maca_policy::NetConfig;
use maca_policy::fused::adam::StagedAdam;
use maca_policy::fused::io::{self, StateTensor};
use maca_policy::fused::mlp::dot;
use maca_policy::fused::{
    Activations, Deltas, FlatAdam, Mlp3, action_column, encode_joint, soft_update, tanh_backward,
    tanh_in_place,
};
use maca_policy::nets::{new_actor, new_critic};
use rand::SeedableRng;
use rand::rngs::StdRng;

use super::{ADAM_ACTOR, ADAM_CRITIC, Losses, noise};
use crate::config::{DpgOthers, TrainConfig};
use crate::error::LearnerError;
use crate::replay::Batch;

/// The fused CPU backend: parameters, targets and Adam moments as flat buffers.
pub struct FusedTrainer {
    cfg: TrainConfig,
    net: NetConfig,
    n: usize,
    actor_net: Mlp3,
    critic_net: Mlp3,
    actor: Vec<f32>,
    target_actor: Vec<f32>,
    critic: Vec<f32>,
    target_critic: Vec<f32>,
    /// The second critic and its target (`twin_critics`).
    twin: Option<(Vec<f32>, Vec<f32>)>,
    opt_actor: FlatAdam,
    opt_critic: FlatAdam,
    rng: StdRng,
    updates: u64,
    last_actor: (f32, f32, f32, f32),
    ws: Workspace,
}

impl std::fmt::Debug for FusedTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedTrainer")
            .field("net", &self.net)
            .field("updates", &self.updates)
            .finish()
    }
}

/// Buffers of one update, grown to the largest batch seen and reused.
#[derive(Debug, Default)]
struct Workspace {
    /// Critic input at `(obs, actions)`, `[b, critic input]`.
    x: Vec<f32>,
    /// Critic input at `(next_obs, target actions)`.
    x_next: Vec<f32>,
    /// Target actions, then the greedy actions `mu(o)`, `[b n]`.
    act: Vec<f32>,
    noise: Vec<f32>,
    y: Vec<f32>,
    q: Vec<f32>,
    dq: Vec<f32>,
    actor: Activations,
    critic: Activations,
    critic2: Activations,
    deltas: Deltas,
    g_actor: Vec<f32>,
    g_critic: Vec<f32>,
    g_critic2: Vec<f32>,
    /// First-layer pre-activations of the critic at the replayed actions, `[b, hidden]`.
    base: Vec<f32>,
    /// The critic's first-layer weight columns of each agent's action, `[n, hidden]`.
    cols: Vec<f32>,
    dmu: Vec<f32>,
    /// `actor_search`: the critic at the searched actions, and per row the best value and
    /// action found.
    search: Activations,
    best_q: Vec<f32>,
    best_a: Vec<f32>,
}

fn grow(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

/// `mean((q - y)^2)` and `mean(|q - y|)`, accumulated in `f64`.
fn mse(q: &[f32], y: &[f32]) -> (f32, f32) {
    let (mut sq, mut abs) = (0.0f64, 0.0f64);
    for (q, y) in q.iter().zip(y) {
        let e = f64::from(q - y);
        sq += e * e;
        abs += e.abs();
    }
    let b = q.len() as f64;
    ((sq / b) as f32, (abs / b) as f32)
}

/// `dq = 2 (q - y) / b`: the gradient of `mean((q - y)^2)`.
fn mse_grad(q: &[f32], y: &[f32], dq: &mut [f32]) {
    let k = 2.0 / q.len() as f32;
    for ((d, q), y) in dq.iter_mut().zip(q).zip(y) {
        *d = k * (q - y);
    }
}

fn bad_batch(what: String) -> LearnerError {
    LearnerError::BadBatch(what)
}

impl FusedTrainer {
    /// Fresh networks for `n` UAVs with `obs_dim` observation values, initialised exactly as
    /// [`super::CandleTrainer::new`] does for `cfg.seed`; targets start as copies.
    pub fn new(cfg: &TrainConfig, n: usize, obs_dim: usize) -> Result<Self, LearnerError> {
        cfg.validate()?;
        if let Some(what) = cfg.fused_unsupported() {
            return Err(LearnerError::Config {
                field: "backend".to_owned(),
                reason: format!(
                    "the fused backend does not support {what}; use backend = \"candle\""
                ),
            });
        }
        let net = NetConfig {
            actor_hidden: cfg.actor_hidden,
            critic_hidden: cfg.critic_hidden,
            critic_arch: cfg.critic_arch,
            ..NetConfig::paper(obs_dim, n)
        };
        let (actor_net, critic_net) = (Mlp3::actor(&net), Mlp3::critic(&net));
        // The candle trainer's initial weights (seeded per variable), copied.
        let dev = Device::Cpu;
        let actor =
            actor_net.from_varmap(&new_actor(&net, &dev, cfg.seed.wrapping_add(1))?.vars)?;
        let critic =
            critic_net.from_varmap(&new_critic(&net, &dev, cfg.seed.wrapping_add(2))?.vars)?;
        let twin = if cfg.twin_critics {
            let c2 =
                critic_net.from_varmap(&new_critic(&net, &dev, cfg.seed.wrapping_add(3))?.vars)?;
            Some((c2.clone(), c2))
        } else {
            None
        };
        let opt_actor = FlatAdam::new(vec![("actor.".to_owned(), actor_net.clone())], cfg.lr_actor);
        let mut critic_groups = vec![("critic.".to_owned(), critic_net.clone())];
        if twin.is_some() {
            critic_groups.push(("critic2.".to_owned(), critic_net.clone()));
        }
        let opt_critic = FlatAdam::new(critic_groups, cfg.lr_critic);
        Ok(Self {
            cfg: cfg.clone(),
            net,
            n,
            target_actor: actor.clone(),
            target_critic: critic.clone(),
            actor,
            critic,
            twin,
            actor_net,
            critic_net,
            opt_actor,
            opt_critic,
            rng: StdRng::seed_from_u64(maca_sim::rng::derive_seed(&[cfg.seed, 17])),
            updates: 0,
            last_actor: (0.0, 0.0, 0.0, 0.0),
            ws: Workspace::default(),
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

    /// The actor's weights as safetensors bytes (what workers receive; the bytes the candle
    /// trainer writes for the same weights).
    pub fn actor_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        Ok(io::serialize(
            io::net_tensors("", &self.actor_net, &self.actor).collect(),
        )?)
    }

    /// The networks with their checkpoint prefixes.
    fn groups(&self) -> Vec<(&'static str, &Mlp3, &[f32])> {
        let (a, c) = (&self.actor_net, &self.critic_net);
        let mut g = vec![
            ("actor.", a, self.actor.as_slice()),
            ("critic.", c, self.critic.as_slice()),
            ("target_actor.", a, self.target_actor.as_slice()),
            ("target_critic.", c, self.target_critic.as_slice()),
        ];
        if let Some((c2, t2)) = &self.twin {
            g.push(("critic2.", c, c2.as_slice()));
            g.push(("target_critic2.", c, t2.as_slice()));
        }
        g
    }

    /// Every network and both optimisers' moments as one safetensors buffer, with the names
    /// and shapes of [`super::CandleTrainer::all_bytes`].
    pub fn all_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        let mut tensors: Vec<(String, StateTensor<'_>)> = self.opt_actor.state_tensors(ADAM_ACTOR);
        tensors.extend(self.opt_critic.state_tensors(ADAM_CRITIC));
        for (prefix, net, p) in self.groups() {
            tensors.extend(io::net_tensors(prefix, net, p));
        }
        Ok(io::serialize(tensors)?)
    }

    /// Loads every network from a checkpoint buffer (of either backend): names, shapes, dtypes
    /// and finiteness of every network and optimiser state are checked before anything
    /// changes. Optimiser moments are restored when the buffer has them (`Ok(false)` when it
    /// has none for one of the optimisers: that one keeps its moments).
    pub fn load_all_bytes(&mut self, bytes: &[u8]) -> Result<bool, LearnerError> {
        let t = io::parse(bytes)?;
        let staged: Vec<Vec<f32>> = self
            .groups()
            .into_iter()
            .map(|(prefix, net, _)| io::read_net(&t, prefix, net))
            .collect::<Result<_, _>>()?;
        let a: Option<StagedAdam> = self.opt_actor.stage(&t, ADAM_ACTOR)?;
        let c: Option<StagedAdam> = self.opt_critic.stage(&t, ADAM_CRITIC)?;
        let mut staged = staged.into_iter();
        let mut next = |dst: &mut Vec<f32>| {
            if let Some(v) = staged.next() {
                *dst = v;
            }
        };
        next(&mut self.actor);
        next(&mut self.critic);
        next(&mut self.target_actor);
        next(&mut self.target_critic);
        if let Some((c2, t2)) = &mut self.twin {
            next(c2);
            next(t2);
        }
        let restored = a.is_some() && c.is_some();
        if let Some(a) = a {
            self.opt_actor.commit(a);
        }
        if let Some(c) = c {
            self.opt_critic.commit(c);
        }
        Ok(restored)
    }

    /// `Q_1(s, mu(o)) / reward_scale` for joint observations `[rows, n, dim]` (a diagnostic;
    /// allocates its own buffers).
    pub fn q_greedy(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>, LearnerError> {
        let (n, d) = (self.n, self.net.obs_dim);
        if obs.len() != rows * n * d {
            return Err(bad_batch(format!(
                "{} observation values for {rows} rows of {n} x {d}",
                obs.len()
            )));
        }
        let mut acts = Activations::default();
        self.actor_net
            .forward(&self.actor, obs, rows * n, &mut acts);
        let mut mu = acts.out()[..rows * n].to_vec();
        tanh_in_place(&mut mu);
        let mut x = Vec::new();
        encode_joint(obs, &mu, rows, n, d, &mut x);
        self.critic_net.forward(&self.critic, &x, rows, &mut acts);
        let k = (1.0 / self.cfg.reward_scale) as f32;
        Ok(acts.out()[..rows].iter().map(|q| q * k).collect())
    }

    /// The gradient-norm bound of both optimisers (`None`: no clipping).
    fn grad_clip(&self) -> Option<f64> {
        (self.cfg.grad_clip > 0.0).then_some(self.cfg.grad_clip)
    }

    fn check(&self, batch: &Batch) -> Result<(), LearnerError> {
        let (b, n, d) = (batch.b, self.n, self.net.obs_dim);
        if b == 0 {
            return Err(bad_batch("no transitions".to_owned()));
        }
        for (what, len, want) in [
            ("obs", batch.obs.len(), b * n * d),
            ("next_obs", batch.next_obs.len(), b * n * d),
            ("actions", batch.actions.len(), b * n),
            ("rewards", batch.rewards.len(), b),
            ("discount", batch.discount.len(), b),
        ] {
            if len != want {
                return Err(bad_batch(format!(
                    "{what} has {len} values, {b} transitions of {n} UAVs (dimension {d}) need \
                     {want}"
                )));
            }
        }
        Ok(())
    }

    /// One update on `batch`: critic(s), and on every `actor_every`-th update the actor and
    /// the targets.
    pub fn update(&mut self, batch: &Batch) -> Result<Losses, LearnerError> {
        self.check(batch)?;
        let (b, n, d) = (batch.b, self.n, self.net.obs_dim);
        let clip = self.grad_clip();
        let ws = &mut self.ws;
        grow(&mut ws.act, b * n);
        grow(&mut ws.y, b);
        grow(&mut ws.q, b);
        grow(&mut ws.dq, b);

        // Target actions: mu'(o') + clipped noise, clamped to [-1, 1].
        self.actor_net
            .forward(&self.target_actor, &batch.next_obs, b * n, &mut ws.actor);
        let next_a = &mut ws.act[..b * n];
        next_a.copy_from_slice(&ws.actor.out()[..b * n]);
        tanh_in_place(next_a);
        if self.cfg.target_noise > 0.0 {
            grow(&mut ws.noise, b * n);
            let eps = &mut ws.noise[..b * n];
            noise(
                &mut self.rng,
                self.cfg.target_noise,
                self.cfg.target_noise_clip,
                eps,
            );
            for (a, e) in next_a.iter_mut().zip(eps.iter()) {
                *a = (*a + e).clamp(-1.0, 1.0);
            }
        }
        // y = s_r r + w min_k Q'_k(s', a').
        encode_joint(&batch.next_obs, next_a, b, n, d, &mut ws.x_next);
        self.critic_net
            .forward(&self.target_critic, &ws.x_next, b, &mut ws.critic);
        let y = &mut ws.y[..b];
        y.copy_from_slice(&ws.critic.out()[..b]);
        if let Some((_, t2)) = &self.twin {
            self.critic_net.forward(t2, &ws.x_next, b, &mut ws.critic);
            for (y, q2) in y.iter_mut().zip(ws.critic.out()) {
                *y = y.min(*q2);
            }
        }
        let scale = self.cfg.reward_scale as f32;
        for ((y, r), w) in y.iter_mut().zip(&batch.rewards).zip(&batch.discount) {
            let r = if self.cfg.reward_scale == 1.0 {
                *r
            } else {
                r * scale
            };
            *y = r + w * *y;
        }

        // Critics at the replayed (s, a).
        encode_joint(&batch.obs, &batch.actions, b, n, d, &mut ws.x);
        self.critic_net
            .forward(&self.critic, &ws.x, b, &mut ws.critic);
        let q = &ws.critic.out()[..b];
        let (critic_l, td_abs) = mse(q, y);
        let q_mean = (q.iter().map(|q| f64::from(*q)).sum::<f64>() / b as f64) as f32;
        let mut total = critic_l;
        if let Some((c2, _)) = &self.twin {
            self.critic_net.forward(c2, &ws.x, b, &mut ws.critic2);
            total += mse(&ws.critic2.out()[..b], y).0;
        }
        if !(critic_l.is_finite() && total.is_finite()) {
            return Err(LearnerError::NonFinite {
                what: "critic loss",
                update: self.updates,
            });
        }
        let len = self.critic_net.len();
        grow(&mut ws.g_critic, len);
        mse_grad(q, y, &mut ws.dq[..b]);
        self.critic_net.backward(
            &self.critic,
            &ws.x,
            &ws.critic,
            &ws.dq,
            &mut ws.g_critic[..len],
            &mut ws.deltas,
        );
        let critic_grad_norm = if let Some((c2, _)) = &mut self.twin {
            grow(&mut ws.g_critic2, len);
            mse_grad(&ws.critic2.out()[..b], y, &mut ws.dq[..b]);
            self.critic_net.backward(
                c2,
                &ws.x,
                &ws.critic2,
                &ws.dq,
                &mut ws.g_critic2[..len],
                &mut ws.deltas,
            );
            self.opt_critic.step(
                &mut [&mut self.critic, c2],
                &[&ws.g_critic[..len], &ws.g_critic2[..len]],
                clip,
            )
        } else {
            self.opt_critic
                .step(&mut [&mut self.critic], &[&ws.g_critic[..len]], clip)
        } as f32;

        if (self.updates + 1).is_multiple_of(self.cfg.actor_every) {
            self.actor_step(batch)?;
            let tau = self.cfg.tau;
            soft_update(&mut self.target_critic, &self.critic, tau);
            if let Some((c2, t2)) = &mut self.twin {
                soft_update(t2, c2, tau);
            }
            soft_update(&mut self.target_actor, &self.actor, tau);
        }
        self.updates += 1;
        let (actor, actor_grad_norm, saturated, search_share) = self.last_actor;
        Ok(Losses {
            critic: critic_l,
            actor,
            q_mean,
            td_abs,
            critic_grad_norm,
            actor_grad_norm,
            saturated,
            search_share,
        })
    }

    /// The deterministic actor step on the gradient of [`FusedTrainer::actor_gradient`].
    fn actor_step(&mut self, batch: &Batch) -> Result<(), LearnerError> {
        let (actor_l, saturated, share) = self.actor_gradient(batch)?;
        let (len, clip) = (self.actor_net.len(), self.grad_clip());
        let norm =
            self.opt_actor
                .step(&mut [&mut self.actor], &[&self.ws.g_actor[..len]], clip) as f32;
        self.last_actor = (actor_l, norm, saturated, share);
        Ok(())
    }

    /// The deterministic actor loss `-sum_i Q_1(s, a^(i)) / b` (`replay`: the replayed
    /// actions with slot i replaced by `mu(o_i)`) or `-mean Q_1(s, mu(o))` (`policy`), and
    /// its gradient through `mu` only into `ws.g_actor`; returns the loss, the fraction of
    /// saturated greedy actions and the share of rows the action search moved (see
    /// [`secant_search`]). Refreshes `ws.x`, the critic input at the replayed actions.
    fn actor_gradient(&mut self, batch: &Batch) -> Result<(f32, f32, f32), LearnerError> {
        let (b, n, d) = (batch.b, self.n, self.net.obs_dim);
        let ws = &mut self.ws;
        encode_joint(&batch.obs, &batch.actions, b, n, d, &mut ws.x);
        let (cn, an) = (&self.critic_net, &self.actor_net);
        let h = cn.hidden1();

        // mu(o) for every (sample, agent).
        an.forward(&self.actor, &batch.obs, b * n, &mut ws.actor);
        grow(&mut ws.act, b * n);
        let mu = &mut ws.act[..b * n];
        mu.copy_from_slice(&ws.actor.out()[..b * n]);
        tanh_in_place(mu);
        let saturated = mu.iter().filter(|m| m.abs() >= 0.95).count() as f32 / (b * n) as f32;

        // The critic's first layer at the replayed actions, and each agent's action column.
        cn.pre_hidden1(&self.critic, &ws.x, b, &mut ws.base);
        grow(&mut ws.cols, n * h);
        for j in 0..n {
            cn.input_column(
                &self.critic,
                action_column(n, d, j),
                &mut ws.cols[j * h..(j + 1) * h],
            );
        }
        let (base, cols) = (&ws.base[..b * h], &ws.cols[..n * h]);
        let act = &batch.actions;
        let rows = match self.cfg.dpg_others {
            // Row i * b + s: sample s with agent i's action replaced by mu(o_{s,i}).
            DpgOthers::Replay => {
                let h1 = ws.critic.h1_mut(cn, n * b);
                one_slot_replaced(h1, base, cols, act, (n, b, h), |i, s| mu[s * n + i]);
                n * b
            }
            // Row s: every agent's action replaced by mu.
            DpgOthers::Policy => {
                let h1 = ws.critic.h1_mut(cn, b);
                for (s, row) in h1.chunks_exact_mut(h).enumerate() {
                    row.copy_from_slice(&base[s * h..(s + 1) * h]);
                    for i in 0..n {
                        let delta = mu[s * n + i] - act[s * n + i];
                        for (z, w) in row.iter_mut().zip(&cols[i * h..(i + 1) * h]) {
                            *z += w * delta;
                        }
                    }
                    for z in row.iter_mut() {
                        *z = z.max(0.0);
                    }
                }
                b
            }
        };
        cn.forward_from_h1(&self.critic, rows, &mut ws.critic);
        let actor_l = -(ws.critic.out()[..rows]
            .iter()
            .map(|q| f64::from(*q))
            .sum::<f64>()
            / b as f64) as f32;
        if !actor_l.is_finite() {
            return Err(LearnerError::NonFinite {
                what: "actor loss",
                update: self.updates,
            });
        }
        // dL/dQ = -1/b for every row; back to the first layer, then to each mu.
        grow(&mut ws.dq, rows);
        ws.dq[..rows].fill(-1.0 / b as f32);
        cn.backward_to_hidden1(&self.critic, &ws.critic, &ws.dq, &mut ws.deltas);
        let d1 = &ws.deltas.d1()[..rows * h];
        grow(&mut ws.dmu, b * n);
        let dmu = &mut ws.dmu[..b * n];
        match self.cfg.dpg_others {
            DpgOthers::Replay => {
                for (r, g) in d1.chunks_exact(h).enumerate() {
                    let (i, s) = (r / b, r % b);
                    dmu[s * n + i] = dot(g, &cols[i * h..(i + 1) * h]);
                }
            }
            DpgOthers::Policy => {
                for (s, g) in d1.chunks_exact(h).enumerate() {
                    for i in 0..n {
                        dmu[s * n + i] = dot(g, &cols[i * h..(i + 1) * h]);
                    }
                }
            }
        }
        // The search is built on the replayed-others rows (i * b + s); with `policy` others
        // it is not applied (`TrainConfig::actor_search_unused` says so at the start).
        let share = if self.cfg.actor_search > 0 && self.cfg.dpg_others == DpgOthers::Replay {
            let k = self.cfg.actor_search;
            let rows_k = k * n * b;
            let h1 = ws.search.h1_mut(cn, rows_k);
            for (c, rows) in h1.chunks_exact_mut(n * b * h).enumerate() {
                let a = grid_action(c, k);
                one_slot_replaced(rows, base, cols, act, (n, b, h), |_, _| a);
            }
            cn.forward_from_h1(&self.critic, rows_k, &mut ws.search);
            grow(&mut ws.best_q, n * b);
            grow(&mut ws.best_a, n * b);
            let moved = secant_search(
                &ws.critic.out()[..n * b],
                &ws.search.out()[..rows_k],
                k,
                b,
                n,
                mu,
                &mut ws.best_q[..n * b],
                &mut ws.best_a[..n * b],
                dmu,
            );
            moved as f32 / (n * b) as f32
        } else {
            0.0
        };
        tanh_backward(dmu, mu);
        let len = an.len();
        grow(&mut ws.g_actor, len);
        an.backward(
            &self.actor,
            &batch.obs,
            &ws.actor,
            dmu,
            &mut ws.g_actor[..len],
            &mut ws.deltas,
        );
        Ok((actor_l, saturated, share))
    }
}

/// The critic's first hidden layer for `n * b` rows, row `i * b + s` being sample s with
/// agent i's replayed action replaced by `action(i, s)`: the replayed pre-activations `base`
/// (`[b, h]`) plus agent i's action column (`cols`, `[n, h]`) times the change, through ReLU.
/// The action enters the first layer linearly, so no row needs a full first-layer pass.
fn one_slot_replaced(
    h1: &mut [f32],
    base: &[f32],
    cols: &[f32],
    act: &[f32],
    (n, b, h): (usize, usize, usize),
    action: impl Fn(usize, usize) -> f32,
) {
    for (r, row) in h1.chunks_exact_mut(h).enumerate() {
        let (i, s) = (r / b, r % b);
        let delta = action(i, s) - act[s * n + i];
        let col = &cols[i * h..(i + 1) * h];
        for ((z, z0), w) in row.iter_mut().zip(&base[s * h..(s + 1) * h]).zip(col) {
            *z = (z0 + w * delta).max(0.0);
        }
    }
}

/// The `c`-th of `k` actions spread evenly over [-1, 1] (`k >= 2`).
fn grid_action(c: usize, k: usize) -> f32 {
    -1.0 + 2.0 * c as f32 / (k - 1) as f32
}

/// The action search of `actor_search = k`: `q_mu[i * b + s]` is the first critic at sample s
/// with agent i's action `mu[s * n + i]`, `q_grid[(c * n + i) * b + s]` the same with the
/// `c`-th grid action instead. Where a grid action is rated higher than `mu` (and lies more
/// than 1e-3 from it), agent i's action gradient `dmu[s * n + i]` (of the loss `-sum Q / b`)
/// becomes minus the secant slope `(Q(best) - Q(mu)) / (best - mu) / b`: a step of the size a
/// local gradient of that slope would take, towards the better action, where the local
/// derivative may point the other way. Leaves each row's best value and action in `best_q`,
/// `best_a` and returns how many rows moved.
#[allow(clippy::too_many_arguments)]
fn secant_search(
    q_mu: &[f32],
    q_grid: &[f32],
    k: usize,
    b: usize,
    n: usize,
    mu: &[f32],
    best_q: &mut [f32],
    best_a: &mut [f32],
    dmu: &mut [f32],
) -> usize {
    for r in 0..n * b {
        let (i, s) = (r / b, r % b);
        best_q[r] = q_mu[r];
        best_a[r] = mu[s * n + i];
    }
    for c in 0..k {
        let a = grid_action(c, k);
        for r in 0..n * b {
            let q = q_grid[c * n * b + r];
            let (i, s) = (r / b, r % b);
            if q > best_q[r] && (a - mu[s * n + i]).abs() > 1e-3 {
                best_q[r] = q;
                best_a[r] = a;
            }
        }
    }
    let mut moved = 0;
    for r in 0..n * b {
        let (i, s) = (r / b, r % b);
        let m = mu[s * n + i];
        if best_q[r] > q_mu[r] {
            dmu[s * n + i] = -(best_q[r] - q_mu[r]) / (best_a[r] - m) / b as f32;
            moved += 1;
        }
    }
    moved
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Backend;
    use crate::config::ActorUpdate;
    use crate::trainer::{CandleTrainer, Trainer, dpg_loss};
    use candle_core::Tensor;
    use candle_nn::VarMap;
    use maca_policy::nets::{Actor, Critic, Owned};
    use rand::Rng;

    const N: usize = 3;
    const D: usize = 9;

    fn cfg() -> TrainConfig {
        TrainConfig {
            actor_hidden: 32,
            critic_hidden: 24,
            batch: 16,
            // Larger steps than the defaults, so 20 updates move the weights visibly.
            lr_actor: 1e-3,
            lr_critic: 1e-3,
            // candle has no action search: the comparisons are of the textbook update (the
            // search has its own tests below).
            actor_search: 0,
            ..TrainConfig::default()
        }
    }

    fn random_batch(rng: &mut StdRng, b: usize) -> Batch {
        let mut u = |len: usize, lim: f32| -> Vec<f32> {
            (0..len).map(|_| rng.random_range(-lim..lim)).collect()
        };
        let (obs, next_obs, actions, rewards) = (
            u(b * N * D, 1.0),
            u(b * N * D, 1.0),
            u(b * N, 1.0),
            u(b, 2.0),
        );
        let terminated: Vec<f32> = (0..b).map(|k| if k % 5 == 0 { 1.0 } else { 0.0 }).collect();
        let discount = terminated.iter().map(|t| 0.99 * (1.0 - t)).collect();
        Batch {
            b,
            obs,
            actions,
            rewards,
            next_obs,
            terminated,
            discount,
        }
    }

    /// `a` and `b` agree within `rel` of the larger of |b| and a tenth of b's largest value
    /// (or within `abs`).
    fn close(what: &str, a: &[f32], b: &[f32], rel: f32, abs: f32) {
        assert_eq!(a.len(), b.len(), "{what}");
        let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        for (k, (x, y)) in a.iter().zip(b).enumerate() {
            let tol = (rel * y.abs().max(0.1 * scale)).max(abs);
            assert!((x - y).abs() <= tol, "{what}[{k}]: {x} vs {y}");
        }
    }

    /// Every tensor of two checkpoint buffers: the same names and shapes, values within `rel`.
    fn same_tensors(a: &[u8], b: &[u8], rel: f32) {
        let (ta, tb) = (io::parse(a).unwrap(), io::parse(b).unwrap());
        let mut names: Vec<&String> = ta.keys().collect();
        names.sort();
        let mut other: Vec<&String> = tb.keys().collect();
        other.sort();
        assert_eq!(names, other);
        for name in names {
            let (x, y) = (&ta[name], &tb[name]);
            assert_eq!(x.shape(), y.shape(), "{name}");
            if let (Some(p), Some(q)) = (x.scalar_f64(), y.scalar_f64())
                && name.ends_with(".t")
            {
                assert_eq!(p, q, "{name}");
                continue;
            }
            let len = x.shape().iter().product();
            let (mut u, mut v) = (vec![0.0; len], vec![0.0; len]);
            x.read_f32_into(name, len, &mut u).unwrap();
            y.read_f32_into(name, len, &mut v).unwrap();
            close(name, &u, &v, rel, 1e-7);
        }
    }

    fn scale_out(vars: &VarMap, k: f64) {
        let data = vars.data().lock().unwrap();
        for (name, v) in data.iter() {
            if name.starts_with("out.") {
                v.set(&(v.as_tensor() * k).unwrap()).unwrap();
            }
        }
    }

    /// candle's actor gradient of `dpg_loss` and the fused one, on an actor and critic whose
    /// output layers are scaled up (so the gradients are far from 0).
    fn dpg_gradients(others: DpgOthers) -> (Vec<f32>, Vec<f32>, f32, f32) {
        let cfg = TrainConfig {
            dpg_others: others,
            ..cfg()
        };
        let mut fused = FusedTrainer::new(&cfg, N, D).unwrap();
        let net = fused.net;
        let dev = Device::Cpu;
        let actor: Owned<Actor> = new_actor(&net, &dev, 11).unwrap();
        let critic: Owned<Critic> = new_critic(&net, &dev, 12).unwrap();
        scale_out(&actor.vars, 200.0);
        scale_out(&critic.vars, 200.0);
        fused.actor = fused.actor_net.from_varmap(&actor.vars).unwrap();
        fused.critic = fused.critic_net.from_varmap(&critic.vars).unwrap();
        let mut rng = StdRng::seed_from_u64(21);
        let batch = random_batch(&mut rng, 13);
        let b = batch.b;
        let obs = Tensor::from_slice(&batch.obs, (b, N, D), &dev).unwrap();
        let act = Tensor::from_slice(&batch.actions, (b, N), &dev).unwrap();
        let mu = actor
            .net
            .forward(&obs.reshape((b * N, D)).unwrap())
            .unwrap()
            .reshape((b, N))
            .unwrap();
        let loss = dpg_loss(&critic.net.detached(), &obs, &mu, &act, others).unwrap();
        let their_loss: f32 = loss.to_scalar().unwrap();
        let grads = loss.backward().unwrap();
        let data = actor.vars.data().lock().unwrap();
        let mut theirs = vec![0.0; fused.actor_net.len()];
        for t in fused.actor_net.tensors() {
            let g: Vec<f32> = grads
                .get(&data[&t.name])
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            theirs[t.range.clone()].copy_from_slice(&g);
        }
        let (our_loss, _, _) = fused.actor_gradient(&batch).unwrap();
        let ours = fused.ws.g_actor[..fused.actor_net.len()].to_vec();
        (ours, theirs, our_loss, their_loss)
    }

    #[test]
    fn dpg_actor_gradients_match_candle() {
        for others in [DpgOthers::Replay, DpgOthers::Policy] {
            let (ours, theirs, l1, l2) = dpg_gradients(others);
            assert!(
                (l1 - l2).abs() <= 1e-4 * l2.abs().max(1e-2),
                "{others:?}: {l1} vs {l2}"
            );
            assert!(
                theirs.iter().any(|g| g.abs() > 1e-3),
                "{others:?}: a gradient"
            );
            close(&format!("{others:?}"), &ours, &theirs, 1e-4, 1e-5);
        }
    }

    fn twenty_updates(cfg: &TrainConfig) {
        let mut fused = FusedTrainer::new(cfg, N, D).unwrap();
        let mut candle = CandleTrainer::new(cfg, N, D, Device::Cpu).unwrap();
        assert_eq!(
            fused.all_bytes().unwrap(),
            candle.all_bytes().unwrap(),
            "the same initial weights"
        );
        let mut rng = StdRng::seed_from_u64(5);
        for k in 0..20 {
            let batch = random_batch(&mut rng, cfg.batch);
            let (a, b) = (
                fused.update(&batch).unwrap(),
                candle.update(&batch).unwrap(),
            );
            let fields = |l: &Losses| {
                [
                    l.critic,
                    l.actor,
                    l.q_mean,
                    l.td_abs,
                    l.critic_grad_norm,
                    l.actor_grad_norm,
                    l.saturated,
                ]
            };
            close(
                &format!("losses of update {k}"),
                &fields(&a),
                &fields(&b),
                1e-3,
                1e-6,
            );
        }
        same_tensors(
            &fused.all_bytes().unwrap(),
            &candle.all_bytes().unwrap(),
            1e-3,
        );
        assert_eq!(fused.updates(), 20);
    }

    #[test]
    fn twenty_updates_match_candle_with_the_defaults() {
        // Twin critics, target noise, replayed others, actor every second update.
        twenty_updates(&cfg());
    }

    #[test]
    fn twenty_updates_match_candle_single_critic_policy_others_clipped_scaled() {
        twenty_updates(&TrainConfig {
            twin_critics: false,
            dpg_others: DpgOthers::Policy,
            grad_clip: 0.5,
            reward_scale: 0.1,
            actor_every: 1,
            target_noise: 0.0,
            ..cfg()
        });
    }

    #[test]
    fn checkpoints_load_across_backends() {
        let cfg = cfg();
        let mut rng = StdRng::seed_from_u64(6);
        let batches: Vec<Batch> = (0..3).map(|_| random_batch(&mut rng, 16)).collect();
        let obs = batches[0].obs.clone();
        // Fused -> candle.
        let mut fused = FusedTrainer::new(&cfg, N, D).unwrap();
        for b in &batches {
            fused.update(b).unwrap();
        }
        let bytes = fused.all_bytes().unwrap();
        let mut candle = CandleTrainer::new(
            &TrainConfig {
                seed: 3,
                ..cfg.clone()
            },
            N,
            D,
            Device::Cpu,
        )
        .unwrap();
        assert!(candle.load_all_bytes(&bytes).unwrap());
        assert_eq!(candle.all_bytes().unwrap(), bytes);
        assert_eq!(candle.actor_bytes().unwrap(), fused.actor_bytes().unwrap());
        let (qf, qc) = (
            fused.q_greedy(&obs, 16).unwrap(),
            candle.q_greedy(&obs, 16).unwrap(),
        );
        close("q_greedy", &qf, &qc, 1e-4, 1e-6);
        // Candle -> fused.
        for b in &batches {
            candle.update(b).unwrap();
        }
        let bytes = candle.all_bytes().unwrap();
        let mut other = FusedTrainer::new(&cfg, N, D).unwrap();
        assert!(other.load_all_bytes(&bytes).unwrap());
        assert_eq!(other.all_bytes().unwrap(), bytes);
        assert_eq!(other.actor_bytes().unwrap(), candle.actor_bytes().unwrap());
        // The plain actor the workers build gives the same actions.
        let plain = maca_policy::weights::plain_actor_from_bytes(
            &other.net_config(),
            &other.actor_bytes().unwrap(),
        )
        .unwrap();
        let mut scratch = maca_policy::plain::Scratch::default();
        let mut acts = Activations::default();
        other
            .actor_net
            .forward(&other.actor, &obs, 16 * N, &mut acts);
        for (row, u) in obs.chunks(D).zip(acts.out()) {
            assert!((plain.forward(row, &mut scratch) - u.tanh()).abs() < 1e-5);
        }
    }

    #[test]
    fn bad_checkpoints_and_batches_change_nothing() {
        let cfg = cfg();
        let mut t = FusedTrainer::new(&cfg, N, D).unwrap();
        let before = t.all_bytes().unwrap();
        // Another scenario's checkpoint, a truncated one, a single-critic one.
        let other = FusedTrainer::new(&cfg, N + 1, D)
            .unwrap()
            .all_bytes()
            .unwrap();
        let err = t.load_all_bytes(&other).unwrap_err();
        assert!(err.to_string().contains("another scenario"), "{err}");
        assert!(t.load_all_bytes(&before[..100]).is_err());
        let single = TrainConfig {
            twin_critics: false,
            ..cfg.clone()
        };
        let single = FusedTrainer::new(&single, N, D)
            .unwrap()
            .all_bytes()
            .unwrap();
        assert!(t.load_all_bytes(&single).is_err());
        // A checkpoint whose optimiser state is misshapen.
        let mut tensors = candle_core::safetensors::load_buffer(&before, &Device::Cpu).unwrap();
        tensors.insert(
            "adam_critic.m.critic.h1.bias".into(),
            Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap(),
        );
        let buf = maca_policy::weights::to_bytes_with(&[], tensors.into_iter().collect()).unwrap();
        assert!(t.load_all_bytes(&buf).is_err());
        assert_eq!(t.all_bytes().unwrap(), before);
        // Malformed batches and a non-finite loss: errors, no step.
        let mut rng = StdRng::seed_from_u64(1);
        let mut bad = random_batch(&mut rng, 4);
        bad.actions.pop();
        assert!(t.update(&bad).is_err());
        let mut empty = random_batch(&mut rng, 1);
        empty.b = 0;
        assert!(t.update(&empty).is_err());
        let mut huge = random_batch(&mut rng, 4);
        huge.rewards = vec![3e38; 4];
        let err = t.update(&huge).unwrap_err();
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
        assert!(t.q_greedy(&[0.0; 5], 1).is_err());
        assert_eq!(t.all_bytes().unwrap(), before);
        assert_eq!(t.updates(), 0);
    }

    #[test]
    fn the_backend_is_chosen_by_the_config() {
        let pick = |cfg: TrainConfig| Trainer::new(&cfg, N, D, Device::Cpu).map(|t| t.backend());
        assert_eq!(pick(cfg()).unwrap(), Backend::Fused);
        let pg = TrainConfig {
            actor_update: ActorUpdate::Pg,
            ..cfg()
        };
        assert_eq!(pick(pg.clone()).unwrap(), Backend::Candle);
        let paper = TrainConfig {
            critic_arch: maca_policy::CriticArch::Paper,
            ..cfg()
        };
        assert_eq!(pick(paper).unwrap(), Backend::Candle);
        let candle = TrainConfig {
            backend: Backend::Candle,
            ..cfg()
        };
        assert_eq!(pick(candle).unwrap(), Backend::Candle);
        let err = pick(TrainConfig {
            backend: Backend::Fused,
            ..pg
        })
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("backend") && err.contains("pg") && err.contains("candle"),
            "{err}"
        );
        // The config key parses in TOML.
        let c: TrainConfig = toml::from_str("backend = \"candle\"").unwrap();
        assert_eq!(c.backend, Backend::Candle);
    }

    #[test]
    fn td_target_converges_on_a_constant_transition() {
        // The fixed point 1 / (1 - w) of y = 1 + w Q' (the candle trainer's test, fused).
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
        for (w, want) in [(0.0f32, 1.0f32), (0.5, 2.0)] {
            let mut t = FusedTrainer::new(&cfg, 2, 4).unwrap();
            let b = Batch {
                b: 8,
                obs: vec![0.1; 64],
                actions: vec![0.0; 16],
                rewards: vec![1.0; 8],
                next_obs: vec![0.1; 64],
                terminated: vec![if w == 0.0 { 1.0 } else { 0.0 }; 8],
                discount: vec![w; 8],
            };
            let mut l = Losses::default();
            for _ in 0..1500 {
                l = t.update(&b).unwrap();
            }
            assert!((l.q_mean - want).abs() < 0.1, "w {w}: Q = {}", l.q_mean);
        }
    }

    #[test]
    fn secant_search_by_hand() {
        // b = 1, n = 3, grid {-1, 0, 1}; rows i * b + s, grid rows (c * n + i) * b + s.
        let mu = [0.5, -0.2, 0.3];
        let q_mu = [10.0, 5.0, 7.0];
        let q_grid = [
            12.0, 4.0, 6.0, // a = -1
            11.0, 6.0, 6.5, // a = 0
            9.0, 5.5, 6.9, // a = 1
        ];
        let (mut best_q, mut best_a) = ([0.0; 3], [0.0; 3]);
        let mut dmu = [0.25; 3];
        let moved = secant_search(
            &q_mu,
            &q_grid,
            3,
            1,
            3,
            &mu,
            &mut best_q,
            &mut best_a,
            &mut dmu,
        );
        assert_eq!(moved, 2);
        assert_eq!((best_q, best_a), ([12.0, 6.0, 7.0], [-1.0, 0.0, 0.3]));
        // Agent 0: -(12 - 10) / (-1 - 0.5) = 4/3; agent 1: -(6 - 5) / (0 + 0.2) = -5; agent 2
        // keeps its local gradient (no grid action beats mu).
        close("dmu", &dmu, &[4.0 / 3.0, -5.0, 0.25], 1e-6, 1e-6);
        assert_eq!(grid_action(0, 5), -1.0);
        assert_eq!(grid_action(2, 5), 0.0);
        assert_eq!(grid_action(4, 5), 1.0);
    }

    /// The searched values are the first critic's full forward pass at the joint actions with
    /// one slot replaced (not only the first-layer shortcut), and the search changes the
    /// actor's gradient only where a grid action is better.
    #[test]
    fn actor_search_agrees_with_full_critic_passes() {
        let k = 5;
        let cfg = TrainConfig {
            actor_search: k,
            ..cfg()
        };
        let mut t = FusedTrainer::new(&cfg, N, D).unwrap();
        let mut rng = StdRng::seed_from_u64(7);
        let batch = random_batch(&mut rng, 16);
        let b = batch.b;
        // Larger critic outputs, so the values differ visibly across actions.
        let out = t.critic_net.tensors()[4].range.clone();
        for w in &mut t.critic[out] {
            *w *= 30.0;
        }
        let (_, _, share) = t.actor_gradient(&batch).unwrap();
        let mu: Vec<f32> = t.ws.act[..b * N].to_vec();
        let (best_q, best_a) = (t.ws.best_q[..N * b].to_vec(), t.ws.best_a[..N * b].to_vec());
        let q_at = |s: usize, i: usize, a: f32| -> f32 {
            let mut acts = batch.actions[s * N..(s + 1) * N].to_vec();
            acts[i] = a;
            let mut x = Vec::new();
            encode_joint(
                &batch.obs[s * N * D..(s + 1) * N * D],
                &acts,
                1,
                N,
                D,
                &mut x,
            );
            let mut act = Activations::default();
            t.critic_net.forward(&t.critic, &x, 1, &mut act);
            act.out()[0]
        };
        let mut moved = 0;
        for i in 0..N {
            for s in 0..b {
                let m = mu[s * N + i];
                let (mut bq, mut ba) = (q_at(s, i, m), m);
                for c in 0..k {
                    let a = grid_action(c, k);
                    let q = q_at(s, i, a);
                    if q > bq && (a - m).abs() > 1e-3 {
                        (bq, ba) = (q, a);
                    }
                }
                let r = i * b + s;
                assert!((best_q[r] - bq).abs() <= 1e-4 * bq.abs().max(1.0), "{r}");
                assert_eq!(best_a[r], ba, "row {r}");
                moved += usize::from(ba != m);
            }
        }
        assert!(moved > 0 && moved < N * b, "moved {moved} of {}", N * b);
        assert_eq!(share, moved as f32 / (N * b) as f32);
        // Without the search the same trainer's gradient differs (some rows moved).
        let g_search = t.ws.g_actor[..t.actor_net.len()].to_vec();
        t.cfg.actor_search = 0;
        let (_, _, none) = t.actor_gradient(&batch).unwrap();
        assert_eq!(none, 0.0);
        assert_ne!(g_search, t.ws.g_actor[..t.actor_net.len()].to_vec());
    }

    #[test]
    fn actor_search_range_and_where_it_is_not_applied() {
        for k in [1, 34] {
            let c = TrainConfig {
                actor_search: k,
                ..TrainConfig::default()
            };
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("actor_search") && e.contains("2..=33"), "{e}");
        }
        let on = TrainConfig {
            actor_search: 5,
            ..TrainConfig::default()
        };
        assert_eq!(on.actor_search_unused(Backend::Fused), None);
        let say = |c: &TrainConfig, b| c.actor_search_unused(b).unwrap();
        assert!(say(&on, Backend::Candle).contains("the candle backend"));
        let pg = TrainConfig {
            actor_update: ActorUpdate::Pg,
            ..on.clone()
        };
        assert!(say(&pg, Backend::Candle).contains("candle backend and actor_update = \"pg\""));
        let policy = TrainConfig {
            dpg_others: DpgOthers::Policy,
            ..on.clone()
        };
        assert!(say(&policy, Backend::Fused).contains("dpg_others"));
        // Off: never a notice; candle and pg configurations validate with the search set.
        let off = TrainConfig {
            actor_search: 0,
            ..TrainConfig::default()
        };
        assert_eq!(off.actor_search_unused(Backend::Candle), None);
        assert!(pg.validate().is_ok());
        // The trainer built for a candle config does not search.
        let candle = TrainConfig {
            backend: Backend::Candle,
            ..cfg()
        };
        assert!(
            Trainer::new(
                &TrainConfig {
                    actor_search: 5,
                    ..candle
                },
                N,
                D,
                Device::Cpu
            )
            .is_ok()
        );
    }
}
