//! The fused backend's actor step (the score-function one is in `pg.rs`), and its deterministic
//! update: the loss through the critic's first layer in
//! factored form (see the parent module), its gradient into `mu`, and the action search.

use maca_policy::fused::mlp::dot;
use maca_policy::fused::{action_column, encode_joint, tanh_backward, tanh_in_place};

use super::{FusedTrainer, grow};
use crate::config::{ActorUpdate, DpgOthers};
use crate::error::LearnerError;
use crate::replay::Batch;
use crate::trainer::Losses;

impl FusedTrainer {
    /// The deterministic actor step on the gradient of [`FusedTrainer::actor_gradient`].
    pub(super) fn actor_step(&mut self, batch: &Batch) -> Result<(), LearnerError> {
        let (actor_l, saturated, share, adv_std) = match self.common.cfg.actor_update {
            ActorUpdate::Dpg => {
                let (loss, saturated, share) = self.actor_gradient(batch)?;
                (loss, saturated, share, 0.0)
            }
            ActorUpdate::Pg => {
                let (loss, saturated, adv_std) = self.pg_gradient(batch)?;
                (loss, saturated, 0.0, adv_std)
            }
        };
        let (len, clip) = (self.actor_net.len(), self.common.grad_clip());
        let norm =
            self.opt_actor
                .step(&mut [&mut self.actor], &[&self.ws.g_actor[..len]], clip) as f32;
        self.last_actor = Losses {
            actor: actor_l,
            actor_grad_norm: norm,
            saturated,
            search_share: share,
            adv_std,
            ..Losses::default()
        };
        Ok(())
    }

    /// The deterministic actor loss `-sum_i Q_1(s, a^(i)) / b` (`replay`: the replayed
    /// actions with slot i replaced by `mu(o_i)`) or `-mean Q_1(s, mu(o))` (`policy`), and
    /// its gradient through `mu` only into `ws.g_actor`; returns the loss, the fraction of
    /// saturated greedy actions and the share of rows the action search moved (see
    /// [`secant_search`]). Refreshes `ws.x`, the critic input at the replayed actions.
    pub(super) fn actor_gradient(
        &mut self,
        batch: &Batch,
    ) -> Result<(f32, f32, f32), LearnerError> {
        let b = batch.b;
        let saturated = self.greedy_actions(batch);
        let rows = self.replaced_rows(batch);
        let ws = &mut self.ws;
        self.critic_net
            .forward_from_h1(&self.critic, rows, &mut ws.critic);
        let actor_l = -(ws.critic.out()[..rows]
            .iter()
            .map(|q| f64::from(*q))
            .sum::<f64>()
            / b as f64) as f32;
        if !actor_l.is_finite() {
            return Err(LearnerError::NonFinite {
                what: "actor loss",
                update: self.common.updates,
            });
        }
        self.mu_gradient(batch, rows);
        let share = self.search(batch);
        self.actor_backward(batch);
        Ok((actor_l, saturated, share))
    }

    /// The actor's gradient into `ws.g_actor` from the loss's gradient to every greedy action
    /// `mu(o_{s,i})` in `ws.dmu`, taken back through the tanh at `ws.act` and the actor pass
    /// of [`FusedTrainer::greedy_actions`].
    pub(super) fn actor_backward(&mut self, batch: &Batch) {
        let (b, n, ws, an) = (batch.b, self.common.n, &mut self.ws, &self.actor_net);
        let (mu, dmu) = (&ws.act[..b * n], &mut ws.dmu[..b * n]);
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
    }

    /// `mu(o)` for every (sample, agent) into `ws.act`, the critic's first layer at the
    /// replayed actions into `ws.base` and each agent's action column into `ws.cols`; returns
    /// the fraction of saturated actions (|mu| >= 0.95).
    pub(super) fn greedy_actions(&mut self, batch: &Batch) -> f32 {
        let (b, n, d) = (batch.b, self.common.n, self.common.net.obs_dim);
        let ws = &mut self.ws;
        encode_joint(&batch.obs, &batch.actions, b, n, d, &mut ws.x);
        let (cn, an) = (&self.critic_net, &self.actor_net);
        let h = cn.hidden1();
        an.forward(&self.actor, &batch.obs, b * n, &mut ws.actor);
        grow(&mut ws.act, b * n);
        let mu = &mut ws.act[..b * n];
        mu.copy_from_slice(&ws.actor.out()[..b * n]);
        tanh_in_place(mu);
        let saturated = mu.iter().filter(|m| m.abs() >= 0.95).count() as f32 / (b * n) as f32;
        cn.pre_hidden1(&self.critic, &ws.x, b, &mut ws.base);
        grow(&mut ws.cols, n * h);
        for j in 0..n {
            cn.input_column(
                &self.critic,
                action_column(n, d, j),
                &mut ws.cols[j * h..(j + 1) * h],
            );
        }
        saturated
    }

    /// The critic's first hidden layer of the loss's rows, after ReLU; returns how many.
    fn replaced_rows(&mut self, batch: &Batch) -> usize {
        let (b, n) = (batch.b, self.common.n);
        let (ws, cn) = (&mut self.ws, &self.critic_net);
        let h = cn.hidden1();
        let (base, cols, mu) = (&ws.base[..b * h], &ws.cols[..n * h], &ws.act[..b * n]);
        let act = &batch.actions;
        match self.common.cfg.dpg_others {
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
        }
    }

    /// The loss's gradient to each `mu(o_{s,i})` into `ws.dmu`: dL/dQ = -1/b for every row,
    /// back to the first layer, dotted with agent i's action column.
    fn mu_gradient(&mut self, batch: &Batch, rows: usize) {
        let (b, n) = (batch.b, self.common.n);
        let (ws, cn) = (&mut self.ws, &self.critic_net);
        let h = cn.hidden1();
        grow(&mut ws.dq, rows);
        ws.dq[..rows].fill(-1.0 / b as f32);
        cn.backward_to_hidden1(&self.critic, &ws.critic, &ws.dq, &mut ws.deltas);
        let d1 = &ws.deltas.d1()[..rows * h];
        let cols = &ws.cols[..n * h];
        grow(&mut ws.dmu, b * n);
        let dmu = &mut ws.dmu[..b * n];
        match self.common.cfg.dpg_others {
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
    }

    /// `actor_search`: rates the grid actions and replaces `ws.dmu` where one beats `mu`
    /// ([`secant_search`]); returns the share of rows moved (0 when off). The search is built
    /// on the replayed-others rows (i * b + s); with `policy` others it is not applied
    /// (`TrainConfig::validate` refuses that combination).
    fn search(&mut self, batch: &Batch) -> f32 {
        if self.common.cfg.actor_search == 0 || self.common.cfg.dpg_others != DpgOthers::Replay {
            return 0.0;
        }
        let (b, n, k) = (batch.b, self.common.n, self.common.cfg.actor_search);
        let (ws, cn) = (&mut self.ws, &self.critic_net);
        let h = cn.hidden1();
        let (base, cols) = (&ws.base[..b * h], &ws.cols[..n * h]);
        let rows_k = k * n * b;
        let h1 = ws.search.h1_mut(cn, rows_k);
        for (c, rows) in h1.chunks_exact_mut(n * b * h).enumerate() {
            let a = grid_action(c, k);
            one_slot_replaced(rows, base, cols, &batch.actions, (n, b, h), |_, _| a);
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
            &ws.act[..b * n],
            &mut ws.best_q[..n * b],
            &mut ws.best_a[..n * b],
            &mut ws.dmu[..b * n],
        );
        moved as f32 / (n * b) as f32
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
pub(super) fn grid_action(c: usize, k: usize) -> f32 {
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
pub(super) fn secant_search(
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
