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
}
