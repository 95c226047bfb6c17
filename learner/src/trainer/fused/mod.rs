//! The fused backend of [`super::Trainer`]: the same update as [`super::CandleTrainer`] for
//! `critic_arch = "mlp"` and `actor_update = "dpg"` (either `dpg_others`, one or two critics,
//! target noise, reward scaling, gradient clipping) or `"pg"` with `maca` or `none` credit
//! (`pg.rs`), over flat `f32` buffers with the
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
use maca_policy::PlainActor;
use maca_policy::fused::adam::StagedAdam;
use maca_policy::fused::io::{self, StateTensor};
use maca_policy::fused::{Activations, FlatAdam, Mlp3, encode_joint, soft_update, tanh_in_place};
use maca_policy::nets::{new_actor, new_critic};
use maca_sim::layout::{EGO_DIM, reward_share};
use rand::Rng;

use super::{ADAM_ACTOR, ADAM_CRITIC, Caps, Common, Losses, TrainerBackend, noise};
use crate::config::Backend;
use crate::config::TrainConfig;
use crate::error::LearnerError;
use crate::replay::Batch;

mod actor;
mod pg;
mod workspace;

use workspace::{Workspace, grow};
#[cfg(test)]
mod tests;

/// The fused CPU backend: parameters, targets and Adam moments as flat buffers.
pub struct FusedTrainer {
    common: Common,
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
    /// The actor step's fields of [`Losses`] (loss, gradient norm, saturation, search share,
    /// advantage spread) from the last update that had one; the critic's fields unused.
    last_actor: Losses,
    ws: Workspace,
    pg: pg::PgWorkspace,
    /// `update_threads > 1`: the pool every update runs in, whose threads share the rows of
    /// each matrix product (`maca_policy::fused`'s matmul splits on a pool's threads only).
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for FusedTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedTrainer")
            .field("net", &self.common.net)
            .field("updates", &self.common.updates)
            .finish()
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

/// `dq = clamp(q - y, -1, 1) / b`: the gradient of `mean(huber(q - y))` with threshold
/// [`crate::priority::MIN_ERROR`] (`e^2 / 2` below it, `|e| - 1/2` above), LAP's loss.
fn huber_grad(q: &[f32], y: &[f32], dq: &mut [f32]) {
    let k = 1.0 / q.len() as f32;
    let t = crate::priority::MIN_ERROR as f32;
    for ((d, q), y) in dq.iter_mut().zip(q).zip(y) {
        *d = k * (q - y).clamp(-t, t);
    }
}

fn bad_batch(what: String) -> LearnerError {
    LearnerError::BadBatch(what)
}

/// Removes agent `j` from one encoded critic input row of `n` agents of dimension `d`: its
/// presence flags, observation and action become 0 (the null agent of MACA's baseline).
fn remove_slot(row: &mut [f32], n: usize, d: usize, j: usize) {
    row[j * (d + 1)..(j + 1) * (d + 1)].fill(0.0);
    let a = n * (d + 1) + 2 * j;
    row[a..a + 2].fill(0.0);
}

/// [`remove_slot`] for every row of `x` whose entry in `drop` names an agent (`< n`).
fn remove_dropped(x: &mut [f32], drop: &[usize], n: usize, d: usize) {
    let width = n * (d + 1) + 2 * n;
    for (row, &j) in x.chunks_exact_mut(width).zip(drop) {
        if j < n {
            remove_slot(row, n, d, j);
        }
    }
}

impl TrainerBackend for FusedTrainer {
    fn caps() -> Caps {
        Caps {
            backend: Backend::Fused,
            paper_critic: false,
            pg_credits: &["maca", "none"],
            actor_search: true,
            critic_dropout: true,
            lap: true,
            update_threads: true,
        }
    }

    fn kind(&self) -> Backend {
        Backend::Fused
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
    /// the targets; with `update_threads > 1` inside the update pool (the same bits).
    fn update(&mut self, batch: &Batch) -> Result<Losses, LearnerError> {
        match self.pool.clone() {
            Some(pool) => pool.install(|| self.update_here(batch)),
            None => self.update_here(batch),
        }
    }

    /// The actor's weights as safetensors bytes (what workers receive; the bytes the candle
    /// trainer writes for the same weights).
    fn actor_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        Ok(io::serialize(
            io::net_tensors("", &self.actor_net, &self.actor).collect(),
        )?)
    }

    /// The actor as a plain actor, from the flat buffer (whose order, `l1.weight`, `l1.bias`,
    /// `l2.weight`, `l2.bias`, `out.weight`, `out.bias`, is the plain actor's).
    fn plain_actor(&self) -> Result<PlainActor, LearnerError> {
        Ok(PlainActor::from_flat(
            self.common.net.obs_dim,
            self.common.net.actor_hidden,
            &self.actor,
        )?)
    }

    /// Every network and both optimisers' moments as one safetensors buffer, with the names
    /// and shapes of [`super::CandleTrainer::all_bytes`].
    fn all_bytes(&self) -> Result<Vec<u8>, LearnerError> {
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
    fn load_all_bytes(&mut self, bytes: &[u8]) -> Result<bool, LearnerError> {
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
    fn q_greedy(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>, LearnerError> {
        let (n, d) = (self.common.n, self.common.net.obs_dim);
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
        let k = (1.0 / self.common.cfg.reward_scale) as f32;
        Ok(acts.out()[..rows].iter().map(|q| q * k).collect())
    }

    /// `lap_alpha`: each row's TD error of the last update (the larger of the twin critics'
    /// `|q - y|`, before their step), for the replay's priorities; empty when it is off.
    fn td_errors(&self) -> Option<&[f32]> {
        Some(self.ws.td_rows.as_slice()).filter(|e| !e.is_empty())
    }
}

impl FusedTrainer {
    /// Fresh networks for `n` UAVs with `obs_dim` observation values, initialised exactly as
    /// [`super::CandleTrainer::new`] does for `cfg.seed`; targets start as copies.
    pub fn new(cfg: &TrainConfig, n: usize, obs_dim: usize) -> Result<Self, LearnerError> {
        let common = Common::new(cfg, n, obs_dim)?;
        cfg.check(&Self::caps())?;
        let net = common.net;
        if cfg.experimental.critic_dropout > 0.0 && obs_dim < EGO_DIM {
            return Err(LearnerError::Config {
                field: "critic_dropout".to_owned(),
                reason: format!(
                    "needs observations with the ego block ({EGO_DIM} values), these have \
                     {obs_dim}"
                ),
            });
        }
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
        let pool = if cfg.update_threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(cfg.update_threads)
                .thread_name(|i| format!("maca-update-{i}"))
                .build()
                .map_err(|e| LearnerError::Config {
                    field: "update_threads".to_owned(),
                    reason: format!(
                        "could not start {} update threads ({e}); use update_threads = 1",
                        cfg.update_threads
                    ),
                })?;
            Some(std::sync::Arc::new(pool))
        } else {
            None
        };
        Ok(Self {
            common,
            target_actor: actor.clone(),
            target_critic: critic.clone(),
            actor,
            critic,
            twin,
            actor_net,
            critic_net,
            opt_actor,
            opt_critic,
            last_actor: Losses::default(),
            ws: Workspace::default(),
            pg: pg::PgWorkspace::default(),
            pool,
        })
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

    fn check(&self, batch: &Batch) -> Result<(), LearnerError> {
        let (b, n, d) = (batch.b, self.common.n, self.common.net.obs_dim);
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

    /// [`FusedTrainer::update`] on the calling thread (or pool).
    fn update_here(&mut self, batch: &Batch) -> Result<Losses, LearnerError> {
        self.check(batch)?;
        let (b, n) = (batch.b, self.common.n);
        let ws = &mut self.ws;
        grow(&mut ws.act, b * n);
        grow(&mut ws.y, b);
        grow(&mut ws.q, b);
        grow(&mut ws.dq, b);
        self.choose_dropped(b);
        self.td_target(batch);
        let critic = self.critic_step(batch)?;

        if self.common.actor_turn() {
            self.actor_step(batch)?;
            let tau = self.common.cfg.tau;
            soft_update(&mut self.target_critic, &self.critic, tau);
            if let Some((c2, t2)) = &mut self.twin {
                soft_update(t2, c2, tau);
            }
            soft_update(&mut self.target_actor, &self.actor, tau);
        }
        self.common.updates += 1;
        Ok(Losses {
            critic: critic.loss,
            q_mean: critic.q_mean,
            td_abs: critic.td_abs,
            critic_grad_norm: critic.grad_norm,
            ..self.last_actor
        })
    }

    /// `critic_dropout`: the agent each row of this batch trains without into `ws.drop` (`n`
    /// for none): the first `round(critic_dropout b)` rows, each a uniform agent (the batch
    /// is drawn uniformly, so which rows does not matter). Draws nothing when it is off.
    fn choose_dropped(&mut self, b: usize) {
        let n = self.common.n;
        let ws = &mut self.ws;
        ws.drop.clear();
        ws.drop.resize(b, n);
        if self.common.cfg.experimental.critic_dropout > 0.0 {
            let k =
                ((self.common.cfg.experimental.critic_dropout * b as f64).round() as usize).min(b);
            for j in &mut ws.drop[..k] {
                *j = self.common.rng.random_range(0..n);
            }
        }
    }

    /// The TD target into `ws.y`: `y = s_r r + w min_k Q'_k(s', a')` with the target actions
    /// `a' = mu'(o') + clipped noise`, clamped to [-1, 1]. A row that trains without agent j
    /// (`ws.drop`) has j's slot removed from `s'` and j's share of the reward taken out of `r`.
    fn td_target(&mut self, batch: &Batch) {
        let (b, n, d) = (batch.b, self.common.n, self.common.net.obs_dim);
        let ws = &mut self.ws;
        self.actor_net
            .forward(&self.target_actor, &batch.next_obs, b * n, &mut ws.actor);
        let next_a = &mut ws.act[..b * n];
        next_a.copy_from_slice(&ws.actor.out()[..b * n]);
        tanh_in_place(next_a);
        if self.common.cfg.target_noise > 0.0 {
            grow(&mut ws.noise, b * n);
            let eps = &mut ws.noise[..b * n];
            noise(
                &mut self.common.rng,
                self.common.cfg.target_noise,
                self.common.cfg.target_noise_clip,
                eps,
            );
            for (a, e) in next_a.iter_mut().zip(eps.iter()) {
                *a = (*a + e).clamp(-1.0, 1.0);
            }
        }
        encode_joint(&batch.next_obs, next_a, b, n, d, &mut ws.x_next);
        remove_dropped(&mut ws.x_next, &ws.drop[..b], n, d);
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
        let scale = self.common.cfg.reward_scale as f32;
        for ((y, r), w) in y.iter_mut().zip(&batch.rewards).zip(&batch.discount) {
            let r = if self.common.cfg.reward_scale == 1.0 {
                *r
            } else {
                r * scale
            };
            *y = r + w * *y;
        }
        for (s, (&j, y)) in ws.drop[..b].iter().zip(y.iter_mut()).enumerate() {
            // `check` sized next_obs to b n d, and d >= EGO_DIM (`new`).
            let ego = (j < n).then(|| batch.next_obs[(s * n + j) * d..].first_chunk::<EGO_DIM>());
            if let Some(Some(ego)) = ego {
                *y -= scale * reward_share(ego, batch.actions[s * n + j]);
            }
        }
    }

    /// One Adam step of the critic(s) towards `ws.y` at the replayed `(s, a)`.
    fn critic_step(&mut self, batch: &Batch) -> Result<CriticStep, LearnerError> {
        let (b, n, d) = (batch.b, self.common.n, self.common.net.obs_dim);
        let clip = self.common.grad_clip();
        let ws = &mut self.ws;
        let y = &ws.y[..b];
        encode_joint(&batch.obs, &batch.actions, b, n, d, &mut ws.x);
        remove_dropped(&mut ws.x, &ws.drop[..b], n, d);
        self.critic_net
            .forward(&self.critic, &ws.x, b, &mut ws.critic);
        let q = &ws.critic.out()[..b];
        let (loss, td_abs) = mse(q, y);
        let q_mean = (q.iter().map(|q| f64::from(*q)).sum::<f64>() / b as f64) as f32;
        let mut total = loss;
        if let Some((c2, _)) = &self.twin {
            self.critic_net.forward(c2, &ws.x, b, &mut ws.critic2);
            total += mse(&ws.critic2.out()[..b], y).0;
        }
        if !(loss.is_finite() && total.is_finite()) {
            return Err(LearnerError::NonFinite {
                what: "critic loss",
                update: self.common.updates,
            });
        }
        let lap = self.common.cfg.experimental.lap_alpha > 0.0;
        let loss_grad = if lap { huber_grad } else { mse_grad };
        ws.td_rows.clear();
        if lap {
            ws.td_rows
                .extend(q.iter().zip(y).map(|(q, y)| (q - y).abs()));
            if self.twin.is_some() {
                for ((e, q2), y) in ws.td_rows.iter_mut().zip(ws.critic2.out()).zip(y) {
                    *e = e.max((q2 - y).abs());
                }
            }
        }
        let len = self.critic_net.len();
        grow(&mut ws.g_critic, len);
        loss_grad(q, y, &mut ws.dq[..b]);
        self.critic_net.backward(
            &self.critic,
            &ws.x,
            &ws.critic,
            &ws.dq,
            &mut ws.g_critic[..len],
            &mut ws.deltas,
        );
        let grad_norm = if let Some((c2, _)) = &mut self.twin {
            grow(&mut ws.g_critic2, len);
            loss_grad(&ws.critic2.out()[..b], y, &mut ws.dq[..b]);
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
        Ok(CriticStep {
            loss,
            td_abs,
            q_mean,
            grad_norm,
        })
    }
}

/// What one critic step measured.
struct CriticStep {
    /// The first critic's TD loss.
    loss: f32,
    /// Its mean absolute TD error.
    td_abs: f32,
    /// Its mean Q.
    q_mean: f32,
    /// The gradient norm before clipping.
    grad_norm: f32,
}
