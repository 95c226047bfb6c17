//! The fused CPU training backend's networks: the actor and the `mlp` critic as flat `f32`
//! buffers with hand-written forward and backward passes, preallocated workspaces, Adam and
//! soft target updates, and safetensors conversion, all without candle tensors on the hot
//! path (candle builds the initial weights and stays the reference the tests compare with).
//!
//! - [`mlp`]: the three-layer perceptron both networks are ([`Mlp3`]), its passes and kernels;
//!   the matrix products go through the `gemm` crate on one thread.
//! - [`adam`]: [`FlatAdam`] and [`soft_update`].
//! - [`io`]: safetensors bytes with the candle networks' names and shapes.
//! - [`encode_joint`], [`action_column`]: the critic's input encoding (all agents present).

pub mod adam;
pub mod io;
mod matmul;
pub mod mlp;

pub use adam::{FlatAdam, soft_update};
pub use mlp::{Activations, Deltas, Mlp3};

/// The `mlp` critic's input for `rows` joint observations `obs [rows, n, d]` and joint actions
/// `act [rows, n]` with every agent present (flags 1), as [`crate::nets::Critic::q`] encodes
/// it: per slot `j` the observation part `[1, o_j]` (`d + 1` values), all slots, then per slot
/// the action part `[1, a_j]`; written to `x [rows, n (d + 1) + 2 n]` (grown when short).
///
/// # Panics
///
/// When `obs` or `act` hold fewer than `rows` rows.
pub fn encode_joint(obs: &[f32], act: &[f32], rows: usize, n: usize, d: usize, x: &mut Vec<f32>) {
    let width = n * (d + 1) + 2 * n;
    mlp::grow(x, rows * width);
    for ((xr, o), a) in x
        .chunks_exact_mut(width)
        .zip(obs.chunks_exact(n * d))
        .zip(act.chunks_exact(n))
        .take(rows)
    {
        let (xo, xa) = xr.split_at_mut(n * (d + 1));
        for (slot, oj) in xo.chunks_exact_mut(d + 1).zip(o.chunks_exact(d)) {
            slot[0] = 1.0;
            slot[1..].copy_from_slice(oj);
        }
        for (slot, aj) in xa.chunks_exact_mut(2).zip(a) {
            slot[0] = 1.0;
            slot[1] = *aj;
        }
    }
}

/// The critic input column that carries agent `j`'s action (its `q_j a_j` value).
pub fn action_column(n: usize, d: usize, j: usize) -> usize {
    n * (d + 1) + 2 * j + 1
}

/// `mu = tanh(u)` in place.
pub fn tanh_in_place(u: &mut [f32]) {
    for u in u {
        *u = u.tanh();
    }
}

/// The gradient at `u` of a loss whose gradient at `mu = tanh(u)` is `dmu`: `dmu (1 - mu^2)`,
/// in place.
pub fn tanh_backward(dmu: &mut [f32], mu: &[f32]) {
    for (d, m) in dmu.iter_mut().zip(mu) {
        *d *= 1.0 - m * m;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_derivative_by_hand() {
        let mut mu = [0.0f32, 0.5, -2.0];
        tanh_in_place(&mut mu);
        assert_eq!(mu[0], 0.0);
        assert!((mu[1] - 0.5f32.tanh()).abs() < 1e-7);
        let mut d = [2.0f32, 1.0, 3.0];
        tanh_backward(&mut d, &mu);
        // d/du tanh(u) = 1 - tanh(u)^2 = sech^2(u).
        assert_eq!(d[0], 2.0);
        assert!((d[1] - 1.0 / 0.5f32.cosh().powi(2)).abs() < 1e-6);
        assert!((d[2] - 3.0 / 2.0f32.cosh().powi(2)).abs() < 1e-6);
    }

    #[test]
    fn encoding_by_hand() {
        // 1 row, 2 agents, d = 2.
        let mut x = Vec::new();
        encode_joint(&[1.0, 2.0, 3.0, 4.0], &[0.5, -0.5], 1, 2, 2, &mut x);
        assert_eq!(x, [1.0, 1.0, 2.0, 1.0, 3.0, 4.0, 1.0, 0.5, 1.0, -0.5]);
        assert_eq!(x[action_column(2, 2, 1)], -0.5);
    }

    use crate::nets::{CriticArch, NetConfig, new_actor, new_critic};
    use candle_core::{Device, Tensor, Var};
    use candle_nn::VarMap;
    use rand::{Rng, SeedableRng};

    fn cfg() -> NetConfig {
        NetConfig {
            obs_dim: 7,
            n_max: 3,
            actor_hidden: 24,
            critic_branch: 32,
            critic_hidden: 20,
            critic_arch: CriticArch::Mlp,
        }
    }

    fn uniform(rng: &mut rand::rngs::StdRng, len: usize, lim: f32) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-lim..lim)).collect()
    }

    /// Scales every `out.*` tensor so the (small-initialised) outputs and their gradients are
    /// not trivially near 0.
    fn scale_out(vars: &VarMap, k: f64) {
        let data = vars.data().lock().unwrap();
        for (name, v) in data.iter() {
            if name.starts_with("out.") {
                v.set(&(v.as_tensor() * k).unwrap()).unwrap();
            }
        }
    }

    /// The candle gradient of every variable in `vars`, as (name, values).
    fn candle_grads(vars: &VarMap, loss: &Tensor) -> Vec<(String, Vec<f32>)> {
        let g = loss.backward().unwrap();
        let data = vars.data().lock().unwrap();
        data.iter()
            .map(|(k, v): (&String, &Var)| {
                let t = g.get(v).unwrap();
                (k.clone(), t.flatten_all().unwrap().to_vec1().unwrap())
            })
            .collect()
    }

    fn close(what: &str, ours: &[f32], theirs: &[f32]) {
        assert_eq!(ours.len(), theirs.len(), "{what}");
        let scale = theirs.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(scale > 1e-6, "{what}: nothing to compare");
        for (k, (x, y)) in ours.iter().zip(theirs).enumerate() {
            assert!(
                (x - y).abs() <= 1e-4 * y.abs().max(0.1 * scale) || (x - y).abs() <= 1e-5,
                "{what}[{k}]: {x} vs {y}"
            );
        }
    }

    #[test]
    fn critic_values_and_weight_gradients_match_candle() {
        let cfg = cfg();
        let (n, d, rows) = (cfg.n_max, cfg.obs_dim, 33);
        let c = new_critic(&cfg, &Device::Cpu, 4).unwrap();
        scale_out(&c.vars, 100.0);
        let net = Mlp3::critic(&cfg);
        let p = net.from_varmap(&c.vars).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        let obs = uniform(&mut rng, rows * n * d, 1.0);
        let act = uniform(&mut rng, rows * n, 1.0);
        let w = uniform(&mut rng, rows, 1.0);
        let dev = Device::Cpu;
        let ot = Tensor::from_slice(&obs, (rows, n, d), &dev).unwrap();
        let at = Tensor::from_slice(&act, (rows, n), &dev).unwrap();
        let ones = Tensor::ones((rows, n), candle_core::DType::F32, &dev).unwrap();
        let q = c.net.q(&ot, &ones, &at, &ones).unwrap();
        let qv: Vec<f32> = q.to_vec1().unwrap();
        // Loss sum_r w_r Q_r: the gradient at the outputs is w.
        let loss = (q * Tensor::from_slice(&w, rows, &dev).unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let theirs = candle_grads(&c.vars, &loss);

        let mut x = Vec::new();
        encode_joint(&obs, &act, rows, n, d, &mut x);
        let mut a = Activations::default();
        net.forward(&p, &x, rows, &mut a);
        close("Q", &a.out()[..rows], &qv);
        let mut g = vec![0.0; net.len()];
        net.backward(&p, &x, &a, &w, &mut g, &mut Deltas::default());
        for t in net.tensors() {
            let (_, want) = theirs.iter().find(|(k, _)| *k == t.name).unwrap();
            close(&t.name, &g[t.range.clone()], want);
        }
    }

    #[test]
    fn critic_action_gradients_match_candle() {
        let cfg = cfg();
        let (n, d, rows) = (cfg.n_max, cfg.obs_dim, 17);
        let c = new_critic(&cfg, &Device::Cpu, 5).unwrap();
        scale_out(&c.vars, 100.0);
        let net = Mlp3::critic(&cfg);
        let p = net.from_varmap(&c.vars).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let obs = uniform(&mut rng, rows * n * d, 1.0);
        let act = uniform(&mut rng, rows * n, 1.0);
        let dev = Device::Cpu;
        let ot = Tensor::from_slice(&obs, (rows, n, d), &dev).unwrap();
        let av = Var::from_slice(&act, (rows, n), &dev).unwrap();
        let ones = Tensor::ones((rows, n), candle_core::DType::F32, &dev).unwrap();
        let loss = c
            .net
            .detached()
            .q(&ot, &ones, av.as_tensor(), &ones)
            .unwrap()
            .sum_all()
            .unwrap();
        let want: Vec<f32> = loss
            .backward()
            .unwrap()
            .get(&av)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let mut x = Vec::new();
        encode_joint(&obs, &act, rows, n, d, &mut x);
        let mut a = Activations::default();
        net.forward(&p, &x, rows, &mut a);
        let mut dl = Deltas::default();
        net.backward_to_hidden1(&p, &a, &vec![1.0; rows], &mut dl);
        let h = net.hidden1();
        let mut col = vec![0.0; h];
        let mut ours = vec![0.0; rows * n];
        for j in 0..n {
            net.input_column(&p, action_column(n, d, j), &mut col);
            for r in 0..rows {
                ours[r * n + j] = mlp::dot(&dl.d1()[r * h..(r + 1) * h], &col);
            }
        }
        close("dQ/da", &ours, &want);
    }

    #[test]
    fn actor_values_and_weight_gradients_match_candle() {
        let cfg = cfg();
        let (d, rows) = (cfg.obs_dim, 29);
        let actor = new_actor(&cfg, &Device::Cpu, 6).unwrap();
        scale_out(&actor.vars, 300.0);
        let net = Mlp3::actor(&cfg);
        let p = net.from_varmap(&actor.vars).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(10);
        let obs = uniform(&mut rng, rows * d, 1.0);
        let w = uniform(&mut rng, rows, 1.0);
        let dev = Device::Cpu;
        let mu = actor
            .net
            .forward(&Tensor::from_slice(&obs, (rows, d), &dev).unwrap())
            .unwrap();
        let muv: Vec<f32> = mu.to_vec1().unwrap();
        assert!(muv.iter().any(|m| m.abs() > 0.3), "{muv:?}");
        let loss = (mu * Tensor::from_slice(&w, rows, &dev).unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let theirs = candle_grads(&actor.vars, &loss);
        let mut a = Activations::default();
        net.forward(&p, &obs, rows, &mut a);
        let mut ours_mu = a.out()[..rows].to_vec();
        tanh_in_place(&mut ours_mu);
        close("mu", &ours_mu, &muv);
        let mut du = w.clone();
        tanh_backward(&mut du, &ours_mu);
        let mut g = vec![0.0; net.len()];
        net.backward(&p, &obs, &a, &du, &mut g, &mut Deltas::default());
        for t in net.tensors() {
            let (_, want) = theirs.iter().find(|(k, _)| *k == t.name).unwrap();
            close(&t.name, &g[t.range.clone()], want);
        }
    }
}
