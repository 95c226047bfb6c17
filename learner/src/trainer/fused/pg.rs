//! The fused backend's score-function actor step (`actor_update = "pg"`, paper Eq. 3) for the
//! credit methods whose advantages are a few critic rows per sample: `none` (`Q(s, a)`) and
//! `maca` (`Q(s, a) - Q(s (-) o_i, a (-) a_i)`). COMA and Shapley stay on candle.
//!
//! Every critic row of the update is the replayed first layer plus a change: the sampled joint
//! action `a^k` differs from the replayed one only in the action columns, and removing agent i
//! (presence flags, observation and action 0) subtracts that slot's share of the first layer.
//! So the `k b` sampled rows and the `n k b` null-agent rows cost one first-layer pass of `b`
//! rows per agent slot plus a few vector additions, and then the two dense layers above.

use maca_policy::Credit;
use maca_policy::fused::Activations;

use super::{FusedTrainer, grow, noise, remove_slot};
use crate::error::LearnerError;
use crate::replay::Batch;
use crate::trainer::mean_and_std;

/// Buffers of the `pg` step, grown to the largest batch seen and reused.
#[derive(Debug, Default)]
pub(super) struct PgWorkspace {
    /// Standard normal draws, `[k, b, n]` (copy-major, as the candle trainer draws them).
    eps: Vec<f32>,
    /// The executed (clipped) sampled actions, `[k, b, n]`.
    exec: Vec<f32>,
    /// First-layer pre-activations of the sampled rows, `[k b, h]`.
    z: Vec<f32>,
    /// Each slot's share of the replayed first layer, `[n, b, h]`: `base - base without i`.
    share: Vec<f32>,
    /// The encoded input with one slot removed.
    x_absent: Vec<f32>,
    absent: Vec<f32>,
    /// The sampled rows, then the null-agent rows (`k b + i k b + kk b + s`).
    acts: Activations,
    /// Advantages, `[k b, n]`.
    adv: Vec<f32>,
}

impl FusedTrainer {
    /// The `pg` actor loss `-mean_{k,s} sum_i log pi(a^k_i | o_i) A^k_i` at `pg_samples` joint
    /// actions `a^k = mu(o) + pg_sigma eps` per replayed state (the advantages at the clipped
    /// actions, detached, centred per state with `pg_centre`, normalised over the batch with
    /// `pg_normalize`) and its gradient into `ws.g_actor`; returns the loss, the fraction of
    /// saturated greedy actions and the advantages' standard deviation before normalisation.
    pub(super) fn pg_gradient(&mut self, batch: &Batch) -> Result<(f32, f32, f32), LearnerError> {
        let maca = match self.common.cfg.credit {
            Credit::Maca => true,
            Credit::None => false,
            // Refused by `TrainConfig::check` against the fused backend's `Caps`.
            _ => {
                return Err(LearnerError::Config {
                    field: "credit".to_owned(),
                    reason: "the fused pg update computes the maca and none credits only".into(),
                });
            }
        };
        // mu(o) into ws.act, the replayed first layer into ws.base, the action columns.
        let saturated = self.greedy_actions(batch);
        self.sample_actions(batch);
        self.sampled_pre_activations(batch);
        if maca {
            self.slot_shares(batch);
        }
        self.advantages(batch, maca);
        let adv_std = self.shape_advantages(batch.b);
        let loss = self.pg_loss_and_dmu(batch)?;
        self.actor_backward(batch);
        Ok((loss, saturated, adv_std))
    }

    /// `pg_samples` joint actions per state: standard normal draws into `pg.eps`, the
    /// executed (clipped) `mu(o) + pg_sigma eps` into `pg.exec`.
    fn sample_actions(&mut self, batch: &Batch) {
        let (b, n) = (batch.b, self.common.n);
        let (kb, sigma) = (self.common.cfg.pg_samples * b, self.common.cfg.pg_sigma);
        let pg = &mut self.pg;
        grow(&mut pg.eps, kb * n);
        noise(
            &mut self.common.rng,
            1.0,
            f64::INFINITY,
            &mut pg.eps[..kb * n],
        );
        let mu = &self.ws.act[..b * n];
        grow(&mut pg.exec, kb * n);
        for (r, (e, x)) in pg.eps[..kb * n]
            .chunks_exact(n)
            .zip(pg.exec.chunks_exact_mut(n))
            .enumerate()
        {
            let s = r % b;
            for i in 0..n {
                x[i] = (mu[s * n + i] + (sigma * f64::from(e[i])) as f32).clamp(-1.0, 1.0);
            }
        }
    }

    /// The sampled rows' first-layer pre-activations into `pg.z`: the replayed ones plus the
    /// action columns times the change of each action.
    fn sampled_pre_activations(&mut self, batch: &Batch) {
        let (b, n) = (batch.b, self.common.n);
        let kb = self.common.cfg.pg_samples * b;
        let h = self.critic_net.hidden1();
        let (pg, ws, act) = (&mut self.pg, &self.ws, &batch.actions);
        let (base, cols) = (&ws.base[..b * h], &ws.cols[..n * h]);
        grow(&mut pg.z, kb * h);
        for (r, z) in pg.z.chunks_exact_mut(h).take(kb).enumerate() {
            let s = r % b;
            z.copy_from_slice(&base[s * h..(s + 1) * h]);
            for i in 0..n {
                let delta = pg.exec[r * n + i] - act[s * n + i];
                for (z, w) in z.iter_mut().zip(&cols[i * h..(i + 1) * h]) {
                    *z += w * delta;
                }
            }
        }
    }

    /// `maca`: each slot's share of the replayed first layer into `pg.share` (the replayed
    /// pre-activations minus those with the slot removed).
    fn slot_shares(&mut self, batch: &Batch) {
        let (b, n, d) = (batch.b, self.common.n, self.common.net.obs_dim);
        let (h, width) = (self.critic_net.hidden1(), self.critic_net.input());
        let (pg, ws) = (&mut self.pg, &self.ws);
        let base = &ws.base[..b * h];
        grow(&mut pg.share, n * b * h);
        for i in 0..n {
            grow(&mut pg.x_absent, b * width);
            pg.x_absent[..b * width].copy_from_slice(&ws.x[..b * width]);
            for row in pg.x_absent.chunks_exact_mut(width).take(b) {
                remove_slot(row, n, d, i);
            }
            self.critic_net
                .pre_hidden1(&self.critic, &pg.x_absent, b, &mut pg.absent);
            let share = &mut pg.share[i * b * h..(i + 1) * b * h];
            for ((o, full), without) in share.iter_mut().zip(base).zip(&pg.absent[..b * h]) {
                *o = full - without;
            }
        }
    }

    /// The critic at the sampled rows (and, for `maca`, at each of them without each agent)
    /// and the advantages `[k b, n]` into `pg.adv`.
    fn advantages(&mut self, batch: &Batch, maca: bool) {
        let (b, n) = (batch.b, self.common.n);
        let kb = self.common.cfg.pg_samples * b;
        let h = self.critic_net.hidden1();
        let rows = if maca { kb + n * kb } else { kb };
        let (pg, ws, act) = (&mut self.pg, &self.ws, &batch.actions);
        let cols = &ws.cols[..n * h];
        let h1 = pg.acts.h1_mut(&self.critic_net, rows);
        for (row, z) in h1.chunks_exact_mut(h).zip(pg.z.chunks_exact(h)).take(kb) {
            for (o, z) in row.iter_mut().zip(z) {
                *o = z.max(0.0);
            }
        }
        if maca {
            // Row kb + i kb + r: sampled row r without agent i (its replayed share out, and
            // its sampled action's change, which the share does not hold, out too).
            for (q, row) in h1[kb * h..].chunks_exact_mut(h).enumerate() {
                let (i, r) = (q / kb, q % kb);
                let s = r % b;
                let delta = pg.exec[r * n + i] - act[s * n + i];
                let z = &pg.z[r * h..(r + 1) * h];
                let share = &pg.share[(i * b + s) * h..(i * b + s + 1) * h];
                let col = &cols[i * h..(i + 1) * h];
                for (((o, z), c), w) in row.iter_mut().zip(z).zip(share).zip(col) {
                    *o = (z - c - w * delta).max(0.0);
                }
            }
        }
        self.critic_net
            .forward_from_h1(&self.critic, rows, &mut pg.acts);
        let q = &pg.acts.out()[..rows];
        grow(&mut pg.adv, kb * n);
        for (r, a) in pg.adv[..kb * n].chunks_exact_mut(n).enumerate() {
            for (i, a) in a.iter_mut().enumerate() {
                *a = if maca {
                    q[r] - q[kb + i * kb + r]
                } else {
                    q[r]
                };
            }
        }
    }

    /// Centres the advantages per state (`pg_centre`), measures their spread and normalises
    /// them over the batch (`pg_normalize`); returns the spread before the normalisation.
    fn shape_advantages(&mut self, b: usize) -> f32 {
        let (n, k) = (self.common.n, self.common.cfg.pg_samples);
        let adv = &mut self.pg.adv[..k * b * n];
        if self.common.cfg.pg_centre && k > 1 {
            for s in 0..b {
                for i in 0..n {
                    let mean = (0..k)
                        .map(|c| f64::from(adv[(c * b + s) * n + i]))
                        .sum::<f64>()
                        / k as f64;
                    for c in 0..k {
                        adv[(c * b + s) * n + i] -= mean as f32;
                    }
                }
            }
        }
        let (mean, adv_std) = mean_and_std(adv);
        if self.common.cfg.pg_normalize {
            let std = adv_std + 1e-6;
            for a in adv.iter_mut() {
                *a = (*a - mean as f32) / std;
            }
        }
        adv_std
    }

    /// The loss `-mean sum_i log pi(a_i | o_i) A_i` and its gradient to `mu` into `ws.dmu`.
    fn pg_loss_and_dmu(&mut self, batch: &Batch) -> Result<f32, LearnerError> {
        let (b, n) = (batch.b, self.common.n);
        let (kb, sigma) = (self.common.cfg.pg_samples * b, self.common.cfg.pg_sigma);
        let (pg, ws) = (&self.pg, &mut self.ws);
        let adv = &pg.adv[..kb * n];
        // log N(x; mu, sigma^2) with z = (x - mu) / sigma = eps; d/dmu = eps / sigma.
        let c = sigma.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln();
        let mut loss = 0.0f64;
        for (a, e) in adv.iter().zip(&pg.eps[..kb * n]) {
            loss -= (-0.5 * f64::from(*e).powi(2) - c) * f64::from(*a);
        }
        let loss = (loss / kb as f64) as f32;
        if !loss.is_finite() {
            return Err(LearnerError::NonFinite {
                what: "actor loss",
                update: self.common.updates,
            });
        }
        grow(&mut ws.dmu, b * n);
        let dmu = &mut ws.dmu[..b * n];
        dmu.fill(0.0);
        let scale = -1.0 / (kb as f64 * sigma);
        for (r, (a, e)) in adv
            .chunks_exact(n)
            .zip(pg.eps[..kb * n].chunks_exact(n))
            .enumerate()
        {
            let s = r % b;
            for i in 0..n {
                dmu[s * n + i] += (scale * f64::from(a[i]) * f64::from(e[i])) as f32;
            }
        }
        Ok(loss)
    }
}
