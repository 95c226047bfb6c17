//! Counterfactual credit assignment (docs/model.md, Credit assignment): per-agent advantages from a centralized
//! critic.
//!
//! Every method evaluates all of its counterfactuals in **one** batched critic pass: the joint
//! batch is repeated once per counterfactual along the row dimension with the right presence
//! flags, then the results are combined with a small coefficient matrix.
//! - `maca` (Eq. 4): `A_i = Q(s, a) - Q(s (-) o_i, a (-) a_i)`, agent i replaced by the null
//!   agent (`p_i = q_i = 0`, `o_i = 0`, `a_i = 0`): `N` counterfactual rows per sample.
//! - `coma`: `A_i = Q(s, a) - mean_k Q(s, (a_-i, a'_k))`, `a'_k = clip(a_i + eps_k)`,
//!   `eps_k ~ N(0, sigma^2)`, centred on the taken action (held constant): `N K` rows.
//! - `shapley`: `phi_i = sum_C w(C) [v(C + i) - v(C)]`, `v(C) = Q(s, a)` with the agents outside
//!   `C` taking the default action (`q_j = 0`, `a_j = 0`, observation kept). Exact over the
//!   `2^N` coalitions for `N <= exact_max_n`, otherwise Monte Carlo: per agent, `samples`
//!   coalitions of uniform size then uniform members (which is the Shapley weighting).
//! - `none`: `A_i = Q(s, a)` (no baseline), the control.

use candle_core::{D, DType, Result, Tensor};
use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

/// A critic as the credit functions see it: `q(obs [R, N, D], p [R, N], a [R, N], q [R, N])`
/// returns `[R]`.
pub trait QFunction {
    /// Evaluates the critic on `R` joint rows.
    fn q(&self, obs: &Tensor, p: &Tensor, a: &Tensor, q: &Tensor) -> Result<Tensor>;
}

impl QFunction for crate::nets::Critic {
    fn q(&self, obs: &Tensor, p: &Tensor, a: &Tensor, q: &Tensor) -> Result<Tensor> {
        crate::nets::Critic::q(self, obs, p, a, q)
    }
}

impl<F> QFunction for F
where
    F: Fn(&Tensor, &Tensor, &Tensor, &Tensor) -> Result<Tensor>,
{
    fn q(&self, obs: &Tensor, p: &Tensor, a: &Tensor, q: &Tensor) -> Result<Tensor> {
        self(obs, p, a, q)
    }
}

/// Which credit assignment the actor update uses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum Credit {
    /// MACA's null-agent counterfactual (Eq. 4).
    Maca,
    /// COMA's sampled baseline.
    Coma {
        /// Samples per agent (K).
        k: usize,
        /// Standard deviation of the samples around their centre.
        sigma: f64,
        /// Where agent i's samples are centred.
        #[serde(default)]
        centre: ComaCentre,
    },
    /// Shapley values over coalitions.
    Shapley {
        /// Largest swarm computed exactly (2^N coalitions).
        exact_max_n: usize,
        /// Monte Carlo coalitions per agent above it.
        samples: usize,
    },
    /// No baseline.
    None,
}

/// Where COMA draws agent i's counterfactual actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ComaCentre {
    /// Around the action taken, `a'_k ~ N(a_i, sigma^2)`: the MACA paper's continuous form
    /// (the default). In the score-function update its baseline is `Q(s, a)` plus a
    /// second-order term, so the advantage keeps almost none of the critic's slope in `a_i`.
    #[default]
    Taken,
    /// Around the policy's mean action, `a'_k ~ N(mu(o_i), sigma^2)`: the original COMA's
    /// expectation of `Q` under agent i's policy (with `sigma = pg_sigma`, the policy itself).
    PolicyMean,
}

impl Credit {
    /// COMA with its defaults: K = 10 samples of sigma 0.1 around the taken action.
    pub const COMA: Credit = Credit::Coma {
        k: 10,
        sigma: 0.1,
        centre: ComaCentre::Taken,
    };
    /// Shapley values with their defaults: exact up to 6 agents, 16 coalitions per agent above.
    pub const SHAPLEY: Credit = Credit::Shapley {
        exact_max_n: 6,
        samples: 16,
    };

    /// The defaults (docs/model.md, Credit assignment) for the method called `name` (`maca`, `coma`, `shapley`, `none`).
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "maca" => Some(Credit::Maca),
            "coma" => Some(Credit::COMA),
            "shapley" => Some(Credit::SHAPLEY),
            "none" => Some(Credit::None),
            _ => None,
        }
    }

    /// The method's name.
    pub fn name(&self) -> &'static str {
        match self {
            Credit::Maca => "maca",
            Credit::Coma { .. } => "coma",
            Credit::Shapley { .. } => "shapley",
            Credit::None => "none",
        }
    }

    /// Every method's name, in the order of the command line's list.
    pub const NAMES: [&'static str; 4] = ["maca", "coma", "shapley", "none"];
}

impl std::fmt::Display for Credit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// `maca`, `coma`, `shapley` or `none`, each with its default parameters.
impl std::str::FromStr for Credit {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Credit::by_name(s).ok_or_else(|| {
            format!(
                "unknown credit assignment '{s}': one of {}",
                Credit::NAMES.join(", ")
            )
        })
    }
}

/// Repeats `[B, ...]` `copies` times along a new leading axis and folds it into the rows:
/// `[copies * B, ...]`, copy-major.
pub fn repeat_rows(t: &Tensor, copies: usize) -> Result<Tensor> {
    let mut dims = vec![copies];
    dims.extend_from_slice(t.dims());
    let folded: Vec<usize> = std::iter::once(copies * t.dims()[0])
        .chain(t.dims()[1..].iter().copied())
        .collect();
    t.unsqueeze(0)?
        .broadcast_as(dims)?
        .contiguous()?
        .reshape(folded)
}

/// Per-row masks `[R, N]` broadcast over the batch: `[R * B, N]`, mask-major.
fn masks_over_batch(masks: &Tensor, b: usize) -> Result<Tensor> {
    let (r, n) = masks.dims2()?;
    masks
        .unsqueeze(1)?
        .broadcast_as((r, b, n))?
        .contiguous()?
        .reshape((r * b, n))
}

/// Per-agent advantages `[B, N]` of the joint actions `a [B, N]` in joint observations
/// `obs [B, N, D]`, with `Q(s, a)` `[B]`. Gradients flow through `a` (used by the
/// deterministic actor update); detach `a` for the score-function update. `mean` is the
/// policy's mean action `[B, N]`, where COMA with [`ComaCentre::PolicyMean`] centres its
/// samples (without it, they are centred on `a`).
pub fn advantages<R: Rng + ?Sized>(
    credit: &Credit,
    qf: &dyn QFunction,
    obs: &Tensor,
    a: &Tensor,
    mean: Option<&Tensor>,
    rng: &mut R,
) -> Result<(Tensor, Tensor)> {
    let (b, n, _) = obs.dims3()?;
    let ones = Tensor::ones((b, n), DType::F32, obs.device())?;
    let q_sa = qf.q(obs, &ones, a, &ones)?;
    let adv = match credit {
        Credit::None => q_sa.unsqueeze(1)?.broadcast_as((b, n))?.contiguous()?,
        Credit::Maca => {
            let base = maca_baseline(qf, obs, a)?;
            q_sa.unsqueeze(1)?.broadcast_sub(&base)?
        }
        Credit::Coma { k, sigma, centre } => {
            let noise: Vec<f32> = (0..n * k * b)
                .map(|_| (sigma * maca_sim::rng::standard_normal(rng)) as f32)
                .collect();
            let noise = Tensor::from_vec(noise, (n, *k, b), obs.device())?;
            let at = match (centre, mean) {
                (ComaCentre::PolicyMean, Some(mu)) => mu,
                _ => a,
            };
            let base = coma_baseline(qf, obs, a, at, &noise)?;
            q_sa.unsqueeze(1)?.broadcast_sub(&base)?
        }
        Credit::Shapley {
            exact_max_n,
            samples,
        } => {
            let (masks, coef) = if n <= *exact_max_n {
                shapley_exact_coalitions(n)
            } else {
                shapley_sampled_coalitions(n, *samples, rng)
            };
            shapley_values(qf, obs, a, &masks, &coef)?
        }
    };
    Ok((adv, q_sa))
}

/// MACA's baselines `Q(s (-) o_i, a (-) a_i)` for every agent: `[B, N]`, one critic pass of
/// `N B` rows.
pub fn maca_baseline(qf: &dyn QFunction, obs: &Tensor, a: &Tensor) -> Result<Tensor> {
    let (b, n, _) = obs.dims3()?;
    let dev = obs.device();
    let keep = (Tensor::ones((n, n), DType::F32, dev)? - Tensor::eye(n, DType::F32, dev)?)?;
    let flags = masks_over_batch(&keep, b)?;
    let v = qf.q(&repeat_rows(obs, n)?, &flags, &repeat_rows(a, n)?, &flags)?;
    v.reshape((n, b))?.t()?.contiguous()
}

/// COMA's baselines with the given noise `[N, K, B]`: for agent i the mean over k of
/// `Q(s, (a_-i, clip(c_i + noise[i, k])))`, `[B, N]`, one critic pass of `N K B` rows, with
/// the centres `c` `[B, N]` (the taken actions `a`, or the policy's mean). The centre is held
/// constant (detached), so in the deterministic update the baseline only moves with the other
/// agents' actions.
pub fn coma_baseline(
    qf: &dyn QFunction,
    obs: &Tensor,
    a: &Tensor,
    centre: &Tensor,
    noise: &Tensor,
) -> Result<Tensor> {
    let (b, n, _) = obs.dims3()?;
    let (_, k, _) = noise.dims3()?;
    let dev = obs.device();
    let centre = centre.detach().t()?.unsqueeze(1)?.broadcast_as((n, k, b))?; // [N, K, B]
    let replaced = (centre + noise)?.clamp(-1.0f32, 1.0f32)?.unsqueeze(3)?; // [N, K, B, 1]
    let eye = Tensor::eye(n, DType::F32, dev)?.reshape((n, 1, 1, n))?;
    let keep = (1.0 - &eye)?;
    let a4 = a.unsqueeze(0)?.unsqueeze(0)?.broadcast_as((n, k, b, n))?;
    let a_cf = (a4.broadcast_mul(&keep)? + replaced.broadcast_mul(&eye)?)?
        .contiguous()?
        .reshape((n * k * b, n))?;
    let ones = Tensor::ones((n * k * b, n), DType::F32, dev)?;
    let obs_r = repeat_rows(obs, n * k)?;
    let v = qf.q(&obs_r, &ones, &a_cf, &ones)?.reshape((n, k, b))?;
    v.mean(1)?.t()?.contiguous()
}

fn factorial(k: usize) -> f64 {
    (1..=k).map(|x| x as f64).product()
}

/// Every coalition of `n` agents as action masks `[2^n, n]` and the coefficients `[n, 2^n]`
/// that turn their values into exact Shapley values.
pub fn shapley_exact_coalitions(n: usize) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let count = 1usize << n;
    let masks: Vec<Vec<f32>> = (0..count)
        .map(|s| {
            (0..n)
                .map(|j| if s >> j & 1 == 1 { 1.0 } else { 0.0 })
                .collect()
        })
        .collect();
    let mut coef = vec![vec![0.0f32; count]; n];
    for (i, row) in coef.iter_mut().enumerate() {
        for s in 0..count {
            if s >> i & 1 == 1 {
                continue;
            }
            let size = (s as u64).count_ones() as usize;
            let w = factorial(size) * factorial(n - size - 1) / factorial(n);
            row[s | (1 << i)] += w as f32;
            row[s] -= w as f32;
        }
    }
    (masks, coef)
}

/// Monte Carlo coalitions: for each agent `samples` coalitions of the others (size uniform in
/// `0..n`, members uniform), each with and without the agent, as masks `[2 n samples, n]` and
/// coefficients `[n, 2 n samples]`.
pub fn shapley_sampled_coalitions<R: Rng + ?Sized>(
    n: usize,
    samples: usize,
    rng: &mut R,
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let rows = 2 * n * samples;
    let mut masks = Vec::with_capacity(rows);
    let mut coef = vec![vec![0.0f32; rows]; n];
    let w = 1.0 / samples.max(1) as f32;
    for (i, row) in coef.iter_mut().enumerate() {
        let mut others: Vec<usize> = (0..n).filter(|&j| j != i).collect();
        for _ in 0..samples {
            let size = rng.random_range(0..n);
            others.shuffle(rng);
            let mut without = vec![0.0f32; n];
            for &j in &others[..size] {
                without[j] = 1.0;
            }
            let mut with = without.clone();
            with[i] = 1.0;
            row[masks.len()] += w;
            masks.push(with);
            row[masks.len()] -= w;
            masks.push(without);
        }
    }
    (masks, coef)
}

/// Shapley values `[B, N]` from coalition masks `[R, N]` and coefficients `[N, R]`: one critic
/// pass over `R B` rows with observations kept and the actions outside each coalition set to
/// the default (`q_j = 0`, `a_j = 0`).
pub fn shapley_values(
    qf: &dyn QFunction,
    obs: &Tensor,
    a: &Tensor,
    masks: &[Vec<f32>],
    coef: &[Vec<f32>],
) -> Result<Tensor> {
    let (b, n, _) = obs.dims3()?;
    let r = masks.len();
    let dev = obs.device();
    let m = Tensor::from_vec(masks.concat(), (r, n), dev)?;
    let qflags = masks_over_batch(&m, b)?;
    let ones = Tensor::ones((r * b, n), DType::F32, dev)?;
    let v = qf
        .q(&repeat_rows(obs, r)?, &ones, &repeat_rows(a, r)?, &qflags)?
        .reshape((r, b))?;
    let c = Tensor::from_vec(coef.concat(), (n, r), dev)?;
    c.matmul(&v)?.t()?.contiguous()
}

/// Log-density of `N(mean, sigma^2)` at `x`, elementwise.
pub fn gaussian_log_prob(x: &Tensor, mean: &Tensor, sigma: f64) -> Result<Tensor> {
    let z = ((x - mean)? / sigma)?;
    let c = sigma.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln();
    (z.sqr()? * -0.5)? - c
}

/// Sums `[B, N]` over agents and averages over the batch.
pub fn mean_agent_sum(t: &Tensor) -> Result<Tensor> {
    t.sum(D::Minus1)?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use rand::SeedableRng;

    fn obs_and_actions() -> (Tensor, Tensor) {
        // B = 2, N = 3, D = 2.
        let obs = Tensor::new(
            &[
                [[1.0f32, 2.0], [0.5, -1.0], [3.0, 0.0]],
                [[-2.0, 1.0], [1.0, 1.0], [0.0, 4.0]],
            ],
            &Device::Cpu,
        )
        .unwrap();
        let a = Tensor::new(&[[0.5f32, -0.25, 1.0], [-1.0, 0.0, 0.75]], &Device::Cpu).unwrap();
        (obs, a)
    }

    /// Q = sum_j p_j q_j (o_j0 a_j + 2 o_j1): a sum of per-agent terms.
    fn additive(obs: &Tensor, p: &Tensor, a: &Tensor, q: &Tensor) -> Result<Tensor> {
        let o0 = obs.narrow(2, 0, 1)?.squeeze(2)?;
        let o1 = obs.narrow(2, 1, 1)?.squeeze(2)?;
        let term = ((o0 * a)? + (o1 * 2.0)?)?;
        (term * p)?.mul(q)?.sum(1)
    }

    #[test]
    fn maca_advantage_of_an_additive_critic_is_the_agents_term() {
        // Lemma 1: with Q = sum_j f(o_j, a_j), A_i = f(o_i, a_i).
        let (obs, a) = obs_and_actions();
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let (adv, q_sa) = advantages(&Credit::Maca, &additive, &obs, &a, None, &mut rng).unwrap();
        let adv: Vec<Vec<f32>> = adv.to_vec2().unwrap();
        // Terms by hand: sample 0: 1*0.5+4 = 4.5, 0.5*-0.25-2 = -2.125, 3*1+0 = 3.
        // sample 1: -2*-1+2 = 4, 1*0+2 = 2, 0*0.75+8 = 8.
        let want = [[4.5f32, -2.125, 3.0], [4.0, 2.0, 8.0]];
        for (g, w) in adv.iter().zip(want) {
            for (x, y) in g.iter().zip(w) {
                assert!((x - y).abs() < 1e-6, "{adv:?}");
            }
        }
        let q: Vec<f32> = q_sa.to_vec1().unwrap();
        assert!(
            (q[0] - 5.375).abs() < 1e-6 && (q[1] - 14.0).abs() < 1e-6,
            "{q:?}"
        );
    }

    /// COMA's baselines with agent i's samples around `centre` (`[2, 3]`, as the actions of
    /// [`obs_and_actions`]) against the mean by hand, on Q = sum_j a_j^2 (nonlinear in the
    /// replaced action): agent i's samples are `centre_i + noise`, the others keep their taken
    /// actions.
    fn coma_baseline_is_the_sample_mean_around(centre: &Tensor) {
        let (obs, a) = obs_and_actions();
        let sq = |_o: &Tensor, _p: &Tensor, a: &Tensor, _q: &Tensor| a.sqr()?.sum(1);
        let noise_v: Vec<f32> = (0..3 * 4 * 2).map(|k| (k as f32 - 11.0) * 0.05).collect();
        let noise = Tensor::from_vec(noise_v.clone(), (3, 4, 2), &Device::Cpu).unwrap();
        let base: Vec<Vec<f32>> = coma_baseline(&sq, &obs, &a, centre, &noise)
            .unwrap()
            .to_vec2()
            .unwrap();
        let (av, cv): (Vec<Vec<f32>>, Vec<Vec<f32>>) =
            (a.to_vec2().unwrap(), centre.to_vec2().unwrap());
        for b in 0..2 {
            let total: f32 = av[b].iter().map(|x| x * x).sum();
            for i in 0..3 {
                let mean = (0..4)
                    .map(|k| {
                        let r = (cv[b][i] + noise_v[(i * 4 + k) * 2 + b]).clamp(-1.0, 1.0);
                        total - av[b][i] * av[b][i] + r * r
                    })
                    .sum::<f32>()
                    / 4.0;
                assert!(
                    (base[b][i] - mean).abs() < 1e-5,
                    "b {b} i {i}: {} vs {mean}",
                    base[b][i]
                );
            }
        }
    }

    #[test]
    fn coma_baseline_is_the_sample_mean() {
        let (_, a) = obs_and_actions();
        coma_baseline_is_the_sample_mean_around(&a);
    }

    #[test]
    fn coma_centred_on_the_policy_mean_samples_around_it() {
        // Centred on mu; through `advantages`, the policy-mean centre is used only when the
        // method asks for it.
        let (obs, a) = obs_and_actions();
        let mu = (a.clone() * 0.5).unwrap();
        coma_baseline_is_the_sample_mean_around(&mu);
        let sq = |_o: &Tensor, _p: &Tensor, a: &Tensor, _q: &Tensor| a.sqr()?.sum(1);
        let av: Vec<Vec<f32>> = a.to_vec2().unwrap();
        // Sigma tiny: the taken-action baseline is Q(s, a) (advantage ~0), the policy-mean
        // one is Q with a_i replaced by mu_i (advantage a_i^2 - mu_i^2 = 0.75 a_i^2).
        let adv = |centre| {
            let credit = Credit::Coma {
                k: 4,
                sigma: 1e-6,
                centre,
            };
            let mut rng = rand::rngs::StdRng::seed_from_u64(3);
            let (adv, _) = advantages(&credit, &sq, &obs, &a, Some(&mu), &mut rng).unwrap();
            adv.to_vec2::<f32>().unwrap()
        };
        let (taken, policy) = (adv(ComaCentre::Taken), adv(ComaCentre::PolicyMean));
        for b in 0..2 {
            for i in 0..3 {
                assert!(taken[b][i].abs() < 1e-4, "{taken:?}");
                let want = 0.75 * av[b][i] * av[b][i];
                assert!((policy[b][i] - want).abs() < 1e-4, "{policy:?}");
            }
        }
    }

    #[test]
    fn coma_centre_parses_and_defaults_to_the_taken_action() {
        // A credit written before the field existed (checkpoints, configs) still reads.
        let old: Credit = serde_json::from_str(r#"{"method":"coma","k":10,"sigma":0.1}"#).unwrap();
        assert_eq!(old, Credit::COMA);
        let new: Credit =
            serde_json::from_str(r#"{"method":"coma","k":10,"sigma":0.1,"centre":"policy_mean"}"#)
                .unwrap();
        assert!(matches!(
            new,
            Credit::Coma {
                centre: ComaCentre::PolicyMean,
                ..
            }
        ));
        assert!(
            serde_json::from_str::<Credit>(
                r#"{"method":"coma","k":10,"sigma":0.1,"centre":"mean"}"#
            )
            .is_err()
        );
    }

    /// v(S) by table, read from the action flags q (obs ignored).
    fn game(_o: &Tensor, _p: &Tensor, _a: &Tensor, q: &Tensor) -> Result<Tensor> {
        let table = [0.0f32, 1.0, 2.0, 4.0, 3.0, 5.0, 6.0, 10.0];
        let rows: Vec<Vec<f32>> = q.to_vec2()?;
        let v: Vec<f32> = rows
            .iter()
            .map(|r| {
                let s = r
                    .iter()
                    .enumerate()
                    .map(|(j, &f)| usize::from(f > 0.5) << j)
                    .sum::<usize>();
                table[s]
            })
            .collect();
        Tensor::new(v, q.device())
    }

    #[test]
    fn exact_shapley_matches_hand_computed_values() {
        // v({})=0, v({0})=1, v({1})=2, v({0,1})=4, v({2})=3, v({0,2})=5, v({1,2})=6, v(N)=10.
        // phi_0 = 1/3*1 + 1/6*2 + 1/6*2 + 1/3*4 = 7/3; phi_1 = 1/3*2 + 1/6*3 + 1/6*3 + 1/3*5
        // = 10/3; phi_2 = 1/3*3 + 1/6*4 + 1/6*4 + 1/3*6 = 13/3. They sum to v(N) - v({}).
        let (obs, a) = obs_and_actions();
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let credit = Credit::Shapley {
            exact_max_n: 6,
            samples: 16,
        };
        let (phi, _) = advantages(&credit, &game, &obs, &a, None, &mut rng).unwrap();
        let phi: Vec<Vec<f32>> = phi.to_vec2().unwrap();
        for row in &phi {
            for (x, y) in row.iter().zip([7.0f32 / 3.0, 10.0 / 3.0, 13.0 / 3.0]) {
                assert!((x - y).abs() < 1e-5, "{phi:?}");
            }
        }
    }

    #[test]
    fn sampled_shapley_converges_to_the_exact_values() {
        let (obs, a) = obs_and_actions();
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let (masks, coef) = shapley_sampled_coalitions(3, 4000, &mut rng);
        let phi: Vec<Vec<f32>> = shapley_values(&game, &obs, &a, &masks, &coef)
            .unwrap()
            .to_vec2()
            .unwrap();
        for (x, y) in phi[0].iter().zip([7.0f32 / 3.0, 10.0 / 3.0, 13.0 / 3.0]) {
            assert!((x - y).abs() < 0.1, "{phi:?}");
        }
    }

    #[test]
    fn gaussian_log_prob_matches_the_formula() {
        let x = Tensor::new(&[0.3f32], &Device::Cpu).unwrap();
        let m = Tensor::new(&[0.1f32], &Device::Cpu).unwrap();
        let lp: Vec<f32> = gaussian_log_prob(&x, &m, 0.1).unwrap().to_vec1().unwrap();
        // -0.5 * 2^2 - ln 0.1 - 0.5 ln(2 pi) = -2 + 2.302585 - 0.918939 = -0.616354.
        assert!((lp[0] + 0.616_354).abs() < 1e-5, "{lp:?}");
    }
}
