//! A three-layer perceptron over one flat parameter buffer: `input -> h1 (ReLU) -> h2 (ReLU)
//! -> 1` (linear; the actor applies tanh on top), with its forward pass, its backward pass to
//! every weight, and the kernels both are made of.
//!
//! The buffer holds, in this order, `l1.weight [h1, input]`, `l1.bias [h1]`, `l2.weight [h2,
//! h1]`, `l2.bias [h2]`, `out.weight [1, h2]`, `out.bias [1]` (candle's layout and the
//! safetensors names of [`crate::nets`], with the first two layers named `l1`/`l2` in the
//! actor and `h1`/`h2` in the critic), so converting from and to candle is a copy.

use std::ops::Range;

use candle_nn::VarMap;

use super::matmul::{Mat, matmul};
use crate::PolicyError;
use crate::nets::NetConfig;

/// One named tensor of a parameter buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// Name in safetensors (without any prefix), e.g. `l1.weight`.
    pub name: String,
    /// Shape (candle's: `[out, in]` for a weight, `[out]` for a bias).
    pub shape: Vec<usize>,
    /// Where its values are in the flat buffer.
    pub range: Range<usize>,
}

/// The layout of a three-layer perceptron's parameters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mlp3 {
    sizes: [usize; 4],
    tensors: Vec<TensorSpec>,
}

/// Offsets of one layer's weight and bias.
#[derive(Debug, Clone, Copy)]
struct Layer {
    w: usize,
    b: usize,
    input: usize,
    output: usize,
}

impl Layer {
    fn weight<'a>(&self, p: &'a [f32]) -> &'a [f32] {
        &p[self.w..self.w + self.input * self.output]
    }
    fn bias<'a>(&self, p: &'a [f32]) -> &'a [f32] {
        &p[self.b..self.b + self.output]
    }
}

impl Mlp3 {
    /// The actor of `cfg`: `obs_dim -> actor_hidden -> actor_hidden -> 1`, layers `l1`, `l2`,
    /// `out`.
    pub fn actor(cfg: &NetConfig) -> Self {
        Self::new(
            [cfg.obs_dim, cfg.actor_hidden, cfg.actor_hidden, 1],
            ["l1", "l2", "out"],
        )
    }

    /// The `mlp` critic of `cfg`: `n_max (obs_dim + 1) + 2 n_max -> critic_hidden ->
    /// critic_hidden -> 1`, layers `h1`, `h2`, `out`.
    pub fn critic(cfg: &NetConfig) -> Self {
        let input = cfg.n_max * (cfg.obs_dim + 1) + 2 * cfg.n_max;
        Self::new(
            [input, cfg.critic_hidden, cfg.critic_hidden, 1],
            ["h1", "h2", "out"],
        )
    }

    fn new(sizes: [usize; 4], names: [&str; 3]) -> Self {
        let mut tensors = Vec::with_capacity(6);
        let mut at = 0;
        for (l, name) in names.iter().enumerate() {
            let (input, output) = (sizes[l], sizes[l + 1]);
            tensors.push(TensorSpec {
                name: format!("{name}.weight"),
                shape: vec![output, input],
                range: at..at + output * input,
            });
            at += output * input;
            tensors.push(TensorSpec {
                name: format!("{name}.bias"),
                shape: vec![output],
                range: at..at + output,
            });
            at += output;
        }
        Self { sizes, tensors }
    }

    /// Input width.
    pub fn input(&self) -> usize {
        self.sizes[0]
    }

    /// Width of the first hidden layer.
    pub fn hidden1(&self) -> usize {
        self.sizes[1]
    }

    /// Width of the second hidden layer.
    pub fn hidden2(&self) -> usize {
        self.sizes[2]
    }

    /// Number of parameters (the length of the flat buffer).
    pub fn len(&self) -> usize {
        self.tensors.last().map_or(0, |t| t.range.end)
    }

    /// Whether the network has no parameters (never, for a built network).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The named tensors, in buffer order.
    pub fn tensors(&self) -> &[TensorSpec] {
        &self.tensors
    }

    fn layer(&self, l: usize) -> Layer {
        Layer {
            w: self.tensors[2 * l].range.start,
            b: self.tensors[2 * l + 1].range.start,
            input: self.sizes[l],
            output: self.sizes[l + 1],
        }
    }

    /// Column `col` of the first layer's weight (`W1[:, col]`, one value per unit of the
    /// first hidden layer) copied into `out`.
    ///
    /// # Panics
    ///
    /// When `col` is not an input index or `p` not a buffer of this layout.
    pub fn input_column(&self, p: &[f32], col: usize, out: &mut [f32]) {
        assert!(col < self.input(), "input column {col} out of range");
        let w = self.layer(0).weight(p);
        for (o, row) in out.iter_mut().zip(w.chunks_exact(self.input())) {
            *o = row[col];
        }
    }

    /// The parameters of a candle network with these tensors (names without prefix) copied
    /// into a flat buffer; every tensor must be present with this layout's shape.
    pub fn from_varmap(&self, vars: &VarMap) -> Result<Vec<f32>, PolicyError> {
        let data = vars
            .data()
            .lock()
            .map_err(|_| PolicyError::Weights("poisoned lock".into()))?;
        let mut out = vec![0.0; self.len()];
        for t in &self.tensors {
            let var = data
                .get(&t.name)
                .ok_or_else(|| PolicyError::Weights(format!("missing tensor {}", t.name)))?;
            if var.dims() != t.shape.as_slice() {
                return Err(PolicyError::Weights(format!(
                    "tensor {} has shape {:?}, expected {:?}",
                    t.name,
                    var.dims(),
                    t.shape
                )));
            }
            let v: Vec<f32> = var.as_tensor().flatten_all()?.to_vec1()?;
            out[t.range.clone()].copy_from_slice(&v);
        }
        Ok(out)
    }

    /// Forward pass of `rows` inputs `x [rows, input]`: fills `a.h1`, `a.h2` (post-ReLU) and
    /// `a.out` (the linear output).
    ///
    /// # Panics
    ///
    /// When `p` or `x` are shorter than the layout and `rows` need.
    pub fn forward(&self, p: &[f32], x: &[f32], rows: usize, a: &mut Activations) {
        a.ensure(self, rows);
        let l1 = self.layer(0);
        dense(p, l1, x, rows, &mut a.h1, false);
        bias_relu(&mut a.h1[..rows * l1.output], l1.bias(p));
        self.forward_from_h1(p, rows, a);
    }

    /// The first layer's pre-activations `x W1^T + b1` of `rows` inputs into `out [rows,
    /// hidden1]` (grown when short).
    pub fn pre_hidden1(&self, p: &[f32], x: &[f32], rows: usize, out: &mut Vec<f32>) {
        let l1 = self.layer(0);
        grow(out, rows * l1.output);
        dense(p, l1, x, rows, out, false);
        add_bias(&mut out[..rows * l1.output], l1.bias(p));
    }

    /// The rest of the forward pass when `a.h1` already holds the first hidden layer's
    /// (post-ReLU) values of `rows` rows (see [`Activations::h1_mut`]).
    pub fn forward_from_h1(&self, p: &[f32], rows: usize, a: &mut Activations) {
        a.ensure(self, rows);
        let (l2, l3) = (self.layer(1), self.layer(2));
        dense(p, l2, &a.h1, rows, &mut a.h2, false);
        bias_relu(&mut a.h2[..rows * l2.output], l2.bias(p));
        let (w3, b3) = (l3.weight(p), l3.bias(p)[0]);
        for (o, h) in a.out[..rows].iter_mut().zip(a.h2.chunks_exact(l2.output)) {
            *o = dot(h, w3) + b3;
        }
    }

    /// Backward pass from `dout [rows]` (the loss gradient at the outputs of the last
    /// [`Mlp3::forward`] of `rows` inputs `x`, whose activations `a` holds): every parameter's gradient
    /// into `grads` (overwritten, same layout as `p`), and the first layer's
    /// pre-activation gradient into `d.d1 [rows, hidden1]`.
    pub fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        a: &Activations,
        dout: &[f32],
        grads: &mut [f32],
        d: &mut Deltas,
    ) {
        assert_eq!(grads.len(), self.len(), "gradient buffer of another layout");
        let rows = a.rows;
        d.ensure(self, rows);
        let (l1, l2, l3) = (self.layer(0), self.layer(1), self.layer(2));
        let h2 = &a.h2[..rows * l2.output];
        let h1 = &a.h1[..rows * l1.output];
        let dout = &dout[..rows];
        // Output layer: dW3 = dout^T h2, db3 = sum dout.
        {
            let gw3 = &mut grads[l3.w..l3.w + l2.output];
            gw3.fill(0.0);
            for (g, h) in dout.iter().zip(h2.chunks_exact(l2.output)) {
                axpy(gw3, *g, h);
            }
            grads[l3.b] = dout.iter().sum();
        }
        head_delta(dout, l3.weight(p), h2, &mut d.d2[..rows * l2.output]);
        let d2 = &d.d2[..rows * l2.output];
        weight_grads(grads, l2, d2, h1, rows);
        // d1 = (d2 W2) masked by the first layer's ReLU.
        matmul(
            &mut d.d1,
            Mat::new(d2, rows, l2.output),
            Mat::new(l2.weight(p), l2.output, l2.input),
            false,
        );
        relu_mask(&mut d.d1[..rows * l1.output], h1);
        weight_grads(grads, l1, &d.d1[..rows * l1.output], x, rows);
    }

    /// Backward pass from `dout [rows]` to the first layer's pre-activation gradient `d.d1`
    /// only (no weight gradients: the actor update's pass through the critic).
    pub fn backward_to_hidden1(&self, p: &[f32], a: &Activations, dout: &[f32], d: &mut Deltas) {
        let rows = a.rows;
        d.ensure(self, rows);
        let (l1, l2, l3) = (self.layer(0), self.layer(1), self.layer(2));
        let h2 = &a.h2[..rows * l2.output];
        head_delta(
            &dout[..rows],
            l3.weight(p),
            h2,
            &mut d.d2[..rows * l2.output],
        );
        matmul(
            &mut d.d1,
            Mat::new(&d.d2[..rows * l2.output], rows, l2.output),
            Mat::new(l2.weight(p), l2.output, l2.input),
            false,
        );
        relu_mask(&mut d.d1[..rows * l1.output], &a.h1[..rows * l1.output]);
    }
}

/// Activations of a forward pass; reused across passes (grown, never shrunk).
#[derive(Debug, Clone, Default)]
pub struct Activations {
    /// Rows of the last pass.
    rows: usize,
    h1: Vec<f32>,
    h2: Vec<f32>,
    out: Vec<f32>,
}

impl Activations {
    fn ensure(&mut self, net: &Mlp3, rows: usize) {
        self.rows = rows;
        grow(&mut self.h1, rows * net.hidden1());
        grow(&mut self.h2, rows * net.hidden2());
        grow(&mut self.out, rows);
    }

    /// The first hidden layer's values of `rows` rows, to be filled before
    /// [`Mlp3::forward_from_h1`].
    pub fn h1_mut(&mut self, net: &Mlp3, rows: usize) -> &mut [f32] {
        self.ensure(net, rows);
        &mut self.h1[..rows * net.hidden1()]
    }

    /// The first hidden layer's (post-ReLU) values of the last pass.
    pub fn h1(&self) -> &[f32] {
        &self.h1
    }

    /// The outputs of the last pass (the first `rows` values are the current ones).
    pub fn out(&self) -> &[f32] {
        &self.out
    }
}

/// Pre-activation gradients of a backward pass; reused across passes.
#[derive(Debug, Clone, Default)]
pub struct Deltas {
    d1: Vec<f32>,
    d2: Vec<f32>,
}

impl Deltas {
    fn ensure(&mut self, net: &Mlp3, rows: usize) {
        grow(&mut self.d1, rows * net.hidden1());
        grow(&mut self.d2, rows * net.hidden2());
    }

    /// The loss gradient at the first layer's pre-activations, `[rows, hidden1]`.
    pub fn d1(&self) -> &[f32] {
        &self.d1
    }
}

/// Grows `v` to at least `len` values (no allocation once it is large enough).
pub(crate) fn grow(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

/// `out [rows, l.output] (+)= x [rows, l.input] W^T` (no bias).
fn dense(p: &[f32], l: Layer, x: &[f32], rows: usize, out: &mut [f32], accumulate: bool) {
    matmul(
        out,
        Mat::new(x, rows, l.input),
        Mat::new(l.weight(p), l.output, l.input).t(),
        accumulate,
    );
}

/// `grads[W] = dz^T x`, `grads[b] = sum over rows of dz` for the layer `l` whose
/// pre-activation gradient is `dz [rows, l.output]` and input `x [rows, l.input]`.
fn weight_grads(grads: &mut [f32], l: Layer, dz: &[f32], x: &[f32], rows: usize) {
    matmul(
        &mut grads[l.w..l.w + l.output * l.input],
        Mat::new(dz, rows, l.output).t(),
        Mat::new(x, rows, l.input),
        false,
    );
    let gb = &mut grads[l.b..l.b + l.output];
    gb.fill(0.0);
    for row in dz.chunks_exact(l.output) {
        axpy(gb, 1.0, row);
    }
}

/// Adds `b` to every row of `z`.
pub(crate) fn add_bias(z: &mut [f32], b: &[f32]) {
    for row in z.chunks_exact_mut(b.len()) {
        for (z, b) in row.iter_mut().zip(b) {
            *z += b;
        }
    }
}

/// `z <- max(z + b, 0)` for every row of `z`.
pub(crate) fn bias_relu(z: &mut [f32], b: &[f32]) {
    for row in z.chunks_exact_mut(b.len()) {
        for (z, b) in row.iter_mut().zip(b) {
            *z = (*z + b).max(0.0);
        }
    }
}

/// `d <- d * [h > 0]`: the ReLU's derivative, from its output `h` (0 where the unit is off;
/// candle counts a pre-activation of exactly 0 as on, which has probability 0 here).
pub(crate) fn relu_mask(d: &mut [f32], h: &[f32]) {
    for (d, h) in d.iter_mut().zip(h) {
        if *h <= 0.0 {
            *d = 0.0;
        }
    }
}

/// The gradient at the last hidden layer's pre-activations from the output gradient:
/// `d2[r, j] = dout[r] w3[j] [h2[r, j] > 0]`.
fn head_delta(dout: &[f32], w3: &[f32], h2: &[f32], d2: &mut [f32]) {
    for ((d, h), g) in d2
        .chunks_exact_mut(w3.len())
        .zip(h2.chunks_exact(w3.len()))
        .zip(dout)
    {
        for ((d, h), w) in d.iter_mut().zip(h).zip(w3) {
            *d = if *h > 0.0 { g * w } else { 0.0 };
        }
    }
}

/// `y += a x`.
pub(crate) fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// Dot product, eight partial sums (so it vectorises).
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for ((s, x), y) in acc.iter_mut().zip(x).zip(y) {
            *s += x * y;
        }
    }
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2-input, 3-unit first layer, 2-unit second layer with hand-set weights.
    fn tiny() -> (Mlp3, Vec<f32>) {
        let net = Mlp3::new([2, 3, 2, 1], ["l1", "l2", "out"]);
        #[rustfmt::skip]
        let p = vec![
            // l1.weight [3, 2], l1.bias [3]
            1.0, 2.0,   -1.0, 0.5,   0.0, -3.0,
            0.5, -1.0, 0.25,
            // l2.weight [2, 3], l2.bias [2]
            1.0, 1.0, 1.0,   -1.0, 2.0, 0.0,
            0.0, 1.0,
            // out.weight [1, 2], out.bias [1]
            2.0, -1.0,
            0.5,
        ];
        assert_eq!(p.len(), net.len());
        (net, p)
    }

    #[test]
    fn a_dense_layer_with_relu_by_hand() {
        let (net, p) = tiny();
        let x = [1.0f32, 1.0, -2.0, 1.0];
        let mut a = Activations::default();
        net.forward(&p, &x, 2, &mut a);
        // Row 0: z1 = (1 + 2 + 0.5, -1 + 0.5 - 1, -3 + 0.25) = (3.5, -1.5, -2.75) -> relu
        // (3.5, 0, 0). Row 1: (-2 + 2 + 0.5, 2 + 0.5 - 1, 0 - 3 + 0.25) -> (0.5, 1.5, 0).
        assert_eq!(&a.h1[..6], &[3.5, 0.0, 0.0, 0.5, 1.5, 0.0]);
        // z2 row 0 = (3.5, -3.5 + 1) -> (3.5, 0); row 1 = (2.0, -0.5 + 3 + 1) -> (2, 3.5).
        assert_eq!(&a.h2[..4], &[3.5, 0.0, 2.0, 3.5]);
        // out = 2 h2_0 - h2_1 + 0.5.
        assert_eq!(&a.out[..2], &[7.5, 1.0]);
        let mut pre = Vec::new();
        net.pre_hidden1(&p, &x, 2, &mut pre);
        assert_eq!(&pre[..3], &[3.5, -1.5, -2.75]);
    }

    #[test]
    fn backward_by_hand_and_by_finite_differences() {
        let (net, p) = tiny();
        let x = [1.0f32, 1.0, -2.0, 1.0];
        let mut a = Activations::default();
        net.forward(&p, &x, 2, &mut a);
        let mut g = vec![0.0; net.len()];
        let mut d = Deltas::default();
        // Loss = out_0 + 2 out_1.
        net.backward(&p, &x, &a, &[1.0, 2.0], &mut g, &mut d);
        // out.weight grad = h2_0 + 2 h2_1 = (3.5 + 4, 0 + 7); out.bias = 3.
        assert_eq!(&g[net.tensors[4].range.clone()], &[7.5, 7.0]);
        assert_eq!(g[net.tensors[5].range.start], 3.0);
        // d2: row 0 (2, 0 [masked]), row 1 (4, -2).
        assert_eq!(&d.d2[..4], &[2.0, 0.0, 4.0, -2.0]);
        // Finite differences for every parameter (the loss is piecewise linear, and no unit
        // sits at a kink for this step).
        let loss = |p: &[f32]| {
            let mut a = Activations::default();
            net.forward(p, &x, 2, &mut a);
            f64::from(a.out[0]) + 2.0 * f64::from(a.out[1])
        };
        for k in 0..p.len() {
            let mut q = p.clone();
            q[k] += 1e-2;
            let up = loss(&q);
            q[k] -= 2e-2;
            let fd = (up - loss(&q)) / 2e-2;
            assert!(
                (fd - f64::from(g[k])).abs() < 1e-3,
                "param {k}: {fd} vs {}",
                g[k]
            );
        }
        // The pass to the first layer only gives the same d1.
        let mut d_only = Deltas::default();
        net.backward_to_hidden1(&p, &a, &[1.0, 2.0], &mut d_only);
        assert_eq!(&d_only.d1[..6], &d.d1[..6]);
    }

    #[test]
    fn relu_mask_and_dot() {
        let mut d = [1.0f32, 2.0, 3.0, 4.0];
        relu_mask(&mut d, &[0.5, 0.0, -1.0, 2.0]);
        assert_eq!(d, [1.0, 0.0, 0.0, 4.0]);
        let a: Vec<f32> = (0..19).map(|x| x as f32).collect();
        assert_eq!(dot(&a, &a), (0..19).map(|x| (x * x) as f32).sum::<f32>());
    }
}
