//! A plain-Rust actor forward for one observation: no candle, no allocation per call.
//!
//! This is the per-UAV decision path (the paper's onboard response time): a single
//! observation through candle costs tens of microseconds of dispatch overhead, while this
//! forward is a few microseconds.
//!
//! The hidden layers run as `h += x_j * W[:, j]` over the inputs `j` in order, with the
//! weights also kept transposed (`[in][out]`, contiguous outputs) so that a block of 64 outputs
//! stays in vector registers while the inputs stream past: every output is then a plain
//! sequential sum, which the compiler vectorises across outputs without reordering any
//! addition. A row-by-row dot product needs its own reordering (several partial sums) to
//! vectorise and is bound by the latency of its few accumulators; this form measured about
//! twice as fast (BENCHMARKS.md "Decision latency"). Because each output's sum has one fixed
//! order, the result is the same bit for bit whatever the block width or instruction set: the
//! AVX build chosen at run time (8 lanes) and the portable one (4 lanes of SSE2, or scalar)
//! give identical actions, and no multiply-add is fused (Rust never contracts `a * b + c`).

use candle_core::Tensor;

use crate::error::PolicyError;
use crate::fused::io::StateTensor;
use crate::nets::NetConfig;

/// Actor weights in row-major `[out][in]` order, as candle's `Linear` stores them, plus the
/// hidden layers' transposes the forward reads.
#[derive(Debug, Clone, PartialEq)]
pub struct PlainActor {
    obs_dim: usize,
    hidden: usize,
    w1: Vec<f32>,
    b1: Vec<f32>,
    w2: Vec<f32>,
    b2: Vec<f32>,
    w3: Vec<f32>,
    b3: f32,
    /// `w1` as `[obs_dim][hidden]`.
    w1t: Vec<f32>,
    /// `w2` as `[hidden][hidden]` (input-major).
    w2t: Vec<f32>,
}

/// Scratch buffers for [`PlainActor::forward`].
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    h1: Vec<f32>,
    h2: Vec<f32>,
}

/// The output layer's dot product over eight partial sums (one output: nothing to vectorise
/// across).
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, ra) = a.as_chunks::<8>();
    let (cb, rb) = b.as_chunks::<8>();
    for (x, y) in ca.iter().zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    acc.iter().sum::<f32>() + tail
}

/// `[rows][cols]` row-major to `[cols][rows]`.
fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; w.len()];
    for (r, row) in w.chunks_exact(cols).enumerate().take(rows) {
        for (c, &v) in row.iter().enumerate() {
            t[c * rows + r] = v;
        }
    }
    t
}

/// Outputs kept in registers per pass: 8 AVX registers of 8 lanes (16 of SSE2's 4 would spill,
/// and the sums would not change: see the module doc).
const BLOCK: usize = 64;

/// `out[o] = relu(sum_j x[j] * wt[j][o] + b[o])`, the sum taken over `j` in order, for
/// `wt` of `[x.len()][b.len()]`; `out` is resized to `b.len()`.
#[inline(always)]
fn dense_relu_t_body(wt: &[f32], b: &[f32], x: &[f32], out: &mut Vec<f32>) {
    let n_out = b.len();
    out.clear();
    out.resize(n_out, 0.0);
    let rows = wt.chunks_exact(n_out).take(x.len());
    let full = n_out - n_out % BLOCK;
    for start in (0..full).step_by(BLOCK) {
        let mut acc = [0.0f32; BLOCK];
        for (row, &xj) in rows.clone().zip(x) {
            if let Some(w) = row[start..].first_chunk::<BLOCK>() {
                for (a, &wv) in acc.iter_mut().zip(w) {
                    *a += xj * wv;
                }
            }
        }
        for ((o, a), bias) in out[start..start + BLOCK]
            .iter_mut()
            .zip(acc)
            .zip(&b[start..start + BLOCK])
        {
            *o = (a + bias).max(0.0);
        }
    }
    // The last n_out % BLOCK outputs: the same sums, in the same order, one row slice at a time.
    if full < n_out {
        let tail = &mut out[full..];
        for (row, &xj) in rows.zip(x) {
            for (a, &wv) in tail.iter_mut().zip(&row[full..]) {
                *a += xj * wv;
            }
        }
        for (o, bias) in tail.iter_mut().zip(&b[full..]) {
            *o = (*o + bias).max(0.0);
        }
    }
}

/// [`dense_relu_t_body`] compiled for 8-lane AVX (plain multiplies and adds: the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn dense_relu_t_avx(wt: &[f32], b: &[f32], x: &[f32], out: &mut Vec<f32>) {
    dense_relu_t_body(wt, b, x, out)
}

/// [`dense_relu_t_body`] for the build's baseline instruction set.
fn dense_relu_t_portable(wt: &[f32], b: &[f32], x: &[f32], out: &mut Vec<f32>) {
    dense_relu_t_body(wt, b, x, out)
}

/// One hidden layer with the widest instruction set this CPU has.
fn dense_relu_t(wt: &[f32], b: &[f32], x: &[f32], out: &mut Vec<f32>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        #[allow(unsafe_code)]
        // SAFETY: the only requirement of a `target_feature` function is that the CPU has
        // the feature, checked just above; the function itself is safe code.
        unsafe {
            dense_relu_t_avx(wt, b, x, out)
        };
        return;
    }
    dense_relu_t_portable(wt, b, x, out)
}

impl PlainActor {
    /// Extracts the weights of a candle actor from its tensors, by the names in
    /// [`crate::nets::ACTOR_TENSORS`].
    pub fn from_tensors(
        cfg: &NetConfig,
        get: impl Fn(&str) -> Option<Tensor>,
    ) -> Result<Self, PolicyError> {
        let fetch = |name: &str, len: usize| -> Result<Vec<f32>, PolicyError> {
            let t =
                get(name).ok_or_else(|| PolicyError::Weights(format!("missing tensor {name}")))?;
            let v: Vec<f32> = t.flatten_all()?.to_vec1()?;
            if v.len() != len {
                return Err(PolicyError::Weights(format!(
                    "tensor {name} has {} values, expected {len}",
                    v.len()
                )));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(PolicyError::Weights(format!(
                    "tensor {name} has non-finite values"
                )));
            }
            Ok(v)
        };
        let (d, h) = (cfg.obs_dim, cfg.actor_hidden);
        Ok(Self {
            obs_dim: d,
            hidden: h,
            w1: fetch("l1.weight", h * d)?,
            b1: fetch("l1.bias", h)?,
            w2: fetch("l2.weight", h * h)?,
            b2: fetch("l2.bias", h)?,
            w3: fetch("out.weight", h)?,
            b3: fetch("out.bias", 1)?[0],
            w1t: Vec::new(),
            w2t: Vec::new(),
        }
        .with_transposes())
    }

    /// The same actor with `w1t` and `w2t` built from the row-major `w1` and `w2` (every
    /// constructor ends here).
    fn with_transposes(mut self) -> Self {
        self.w1t = transpose(&self.w1, self.hidden, self.obs_dim);
        self.w2t = transpose(&self.w2, self.hidden, self.hidden);
        self
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Mean action `tanh(...)` for one observation of length `obs_dim`.
    pub fn forward(&self, obs: &[f32], scratch: &mut Scratch) -> f32 {
        debug_assert_eq!(obs.len(), self.obs_dim);
        dense_relu_t(&self.w1t, &self.b1, obs, &mut scratch.h1);
        dense_relu_t(&self.w2t, &self.b2, &scratch.h1, &mut scratch.h2);
        (dot(&self.w3, &scratch.h2) + self.b3).tanh()
    }

    /// Width of the hidden layers.
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// The actor's tensors named `prefix + name`: `l1.weight [hidden, obs_dim]`, `l1.bias`,
    /// `l2.weight [hidden, hidden]`, `l2.bias`, `out.weight [1, hidden]`, `out.bias [1]` (f32,
    /// the `[out, in]` order of PyTorch's `nn.Linear`, so a state dict loads as is).
    pub fn named_tensors(&self, prefix: &str) -> Vec<(String, StateTensor<'_>)> {
        let (d, h) = (self.obs_dim, self.hidden);
        let name = |n: &str| format!("{prefix}{n}");
        vec![
            (name("l1.weight"), StateTensor::f32(&self.w1, vec![h, d])),
            (name("l1.bias"), StateTensor::f32(&self.b1, vec![h])),
            (name("l2.weight"), StateTensor::f32(&self.w2, vec![h, h])),
            (name("l2.bias"), StateTensor::f32(&self.b2, vec![h])),
            (name("out.weight"), StateTensor::f32(&self.w3, vec![1, h])),
            (
                name("out.bias"),
                StateTensor::f32(std::slice::from_ref(&self.b3), vec![1]),
            ),
        ]
    }

    /// The actor alone as safetensors bytes ([`PlainActor::named_tensors`] without a prefix),
    /// with `metadata` in the header.
    pub fn to_safetensors(
        &self,
        metadata: std::collections::HashMap<String, String>,
    ) -> Result<Vec<u8>, PolicyError> {
        safetensors::serialize(self.named_tensors(""), Some(metadata))
            .map_err(|e| PolicyError::Weights(format!("serialising safetensors: {e}")))
    }

    /// Every weight in the order `l1.weight`, `l1.bias`, `l2.weight`, `l2.bias`,
    /// `out.weight`, `out.bias` (the raw actor frame's, `maca_transport::raw_actor`).
    fn parts(&self) -> [&[f32]; 6] {
        [
            &self.w1,
            &self.b1,
            &self.w2,
            &self.b2,
            &self.w3,
            std::slice::from_ref(&self.b3),
        ]
    }

    /// Values in [`PlainActor::write_le_f32`]'s output.
    pub fn value_count(&self) -> usize {
        self.parts().iter().map(|p| p.len()).sum()
    }

    /// Writes every weight as little-endian `f32` in the order of [`PlainActor::from_le_f32`]
    /// into `out`, which must hold exactly `4 * value_count()` bytes.
    pub fn write_le_f32(&self, out: &mut [u8]) -> Result<(), PolicyError> {
        if out.len() != 4 * self.value_count() {
            return Err(PolicyError::Weights(format!(
                "{} bytes for {} actor values",
                out.len(),
                self.value_count()
            )));
        }
        let mut rest = out;
        for part in self.parts() {
            let (here, after) = rest.split_at_mut(4 * part.len());
            for (dst, v) in here.chunks_exact_mut(4).zip(part) {
                dst.copy_from_slice(&v.to_le_bytes());
            }
            rest = after;
        }
        Ok(())
    }

    /// An actor with `obs_dim` inputs and width `hidden` from little-endian `f32` values in
    /// the order `l1.weight [hidden, obs_dim]`, `l1.bias`, `l2.weight [hidden, hidden]`,
    /// `l2.bias`, `out.weight`, `out.bias`; refuses a wrong length or a non-finite value.
    pub fn from_le_f32(obs_dim: usize, hidden: usize, bytes: &[u8]) -> Result<Self, PolicyError> {
        let mut rest = bytes;
        Self::from_parts(obs_dim, hidden, bytes.len() / 4, bytes.len() % 4, |n| {
            let (here, after) = rest.split_at(4 * n);
            rest = after;
            here.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        })
    }

    /// [`PlainActor::from_le_f32`] from the values themselves (a trainer's flat actor buffer,
    /// which holds them in this order).
    pub fn from_flat(obs_dim: usize, hidden: usize, values: &[f32]) -> Result<Self, PolicyError> {
        let mut rest = values;
        Self::from_parts(obs_dim, hidden, values.len(), 0, |n| {
            let (here, after) = rest.split_at(n);
            rest = after;
            here.to_vec()
        })
    }

    /// The actor from `len` values (plus `stray` bytes that make no value), each part read by
    /// `take(count)` in order, after the length is checked; refuses non-finite values.
    fn from_parts(
        obs_dim: usize,
        hidden: usize,
        len: usize,
        stray: usize,
        mut take: impl FnMut(usize) -> Vec<f32>,
    ) -> Result<Self, PolicyError> {
        let (d, h) = (obs_dim, hidden);
        let sizes = [h * d, h, h * h, h, h, 1];
        let total: usize = sizes.iter().sum();
        if len != total || stray != 0 {
            let stray = if stray == 0 {
                String::new()
            } else {
                format!(" and {stray} stray bytes")
            };
            return Err(PolicyError::Weights(format!(
                "an actor of {d} inputs and width {h} has {total} values, got {len}{stray}"
            )));
        }
        let mut part = |n: usize| -> Result<Vec<f32>, PolicyError> {
            let v = take(n);
            // Without early exit, so that the check vectorises: an exponent of all ones is
            // an infinity or a NaN.
            let bad = v.iter().fold(0u32, |acc, x| {
                acc | u32::from(x.to_bits() & 0x7f80_0000 == 0x7f80_0000)
            });
            if bad == 0 {
                Ok(v)
            } else {
                Err(PolicyError::Weights("actor values are not finite".into()))
            }
        };
        Ok(Self {
            obs_dim: d,
            hidden: h,
            w1: part(sizes[0])?,
            b1: part(sizes[1])?,
            w2: part(sizes[2])?,
            b2: part(sizes[3])?,
            w3: part(sizes[4])?,
            b3: part(1)?[0],
            w1t: Vec::new(),
            w2t: Vec::new(),
        }
        .with_transposes())
    }

    /// Moves every weight a fraction `alpha` of the way towards `other`'s:
    /// `w <- (1 - alpha) w + alpha w_other` (an exponential moving average of weights when
    /// called repeatedly; `alpha = 1` copies). Refuses an actor of other sizes, or an `alpha`
    /// outside [0, 1].
    pub fn blend_towards(&mut self, other: &PlainActor, alpha: f32) -> Result<(), PolicyError> {
        if (self.obs_dim, self.hidden) != (other.obs_dim, other.hidden) {
            return Err(PolicyError::Weights(format!(
                "cannot average an actor of {} inputs and width {} with one of {} and {}",
                self.obs_dim, self.hidden, other.obs_dim, other.hidden
            )));
        }
        if !(0.0..=1.0).contains(&alpha) {
            return Err(PolicyError::Weights(format!(
                "averaging weight {alpha} is not in [0, 1]"
            )));
        }
        let mix = |dst: &mut [f32], src: &[f32]| {
            for (d, s) in dst.iter_mut().zip(src) {
                *d += alpha * (s - *d);
            }
        };
        mix(&mut self.w1, &other.w1);
        mix(&mut self.b1, &other.b1);
        mix(&mut self.w2, &other.w2);
        mix(&mut self.b2, &other.b2);
        mix(&mut self.w3, &other.w3);
        mix(std::slice::from_mut(&mut self.b3), &[other.b3]);
        // The same element-wise blend on the transposes gives exactly the transposes of the
        // blended weights.
        mix(&mut self.w1t, &other.w1t);
        mix(&mut self.w2t, &other.w2t);
        Ok(())
    }
}

/// The greedy policy of a plain actor: each UAV acts on its own observation (decentralised
/// execution, no communication).
#[derive(Debug, Clone)]
pub struct ActorPolicy {
    actor: PlainActor,
    scratch: Scratch,
    name: String,
}

impl ActorPolicy {
    /// Wraps `actor`; `name` is the method shown in reports (`maca`, `coma`, ...).
    pub fn new(actor: PlainActor, name: &str) -> Self {
        Self {
            actor,
            scratch: Scratch::default(),
            name: name.to_owned(),
        }
    }

    /// The actor.
    pub fn actor(&self) -> &PlainActor {
        &self.actor
    }
}

impl maca_sim::rollout::Policy for ActorPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn act(&mut self, env: &maca_sim::MacaEnv, actions: &mut [f32]) {
        let d = self.actor.obs_dim;
        for (a, o) in actions.iter_mut().zip(env.observations().chunks_exact(d)) {
            *a = self.actor.forward(o, &mut self.scratch);
        }
    }
}

#[cfg(test)]
mod tests;
