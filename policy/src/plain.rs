//! A plain-Rust actor forward for one observation: no candle, no allocation per call.
//!
//! This is the per-UAV decision path (the paper's onboard response time): a single
//! observation through candle costs tens of microseconds of dispatch overhead, while this
//! forward is a few microseconds. The dot products run over eight independent accumulators so
//! the compiler vectorises them.

use candle_core::Tensor;

use crate::error::PolicyError;
use crate::fused::io::StateTensor;
use crate::nets::NetConfig;

/// Actor weights in row-major `[out][in]` order, as candle's `Linear` stores them.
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
}

/// Scratch buffers for [`PlainActor::forward`].
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    h1: Vec<f32>,
    h2: Vec<f32>,
}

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

fn dense_relu(w: &[f32], b: &[f32], x: &[f32], out: &mut Vec<f32>) {
    out.clear();
    let n_in = x.len();
    out.extend(
        b.iter()
            .zip(w.chunks_exact(n_in))
            .map(|(bias, row)| (dot(row, x) + bias).max(0.0)),
    );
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
        })
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Mean action `tanh(...)` for one observation of length `obs_dim`.
    pub fn forward(&self, obs: &[f32], scratch: &mut Scratch) -> f32 {
        debug_assert_eq!(obs.len(), self.obs_dim);
        dense_relu(&self.w1, &self.b1, obs, &mut scratch.h1);
        dense_relu(&self.w2, &self.b2, &scratch.h1, &mut scratch.h2);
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
        })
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
mod tests {
    use super::*;

    fn filled(obs_dim: usize, hidden: usize, x: f32) -> PlainActor {
        PlainActor {
            obs_dim,
            hidden,
            w1: vec![x; hidden * obs_dim],
            b1: vec![x; hidden],
            w2: vec![x; hidden * hidden],
            b2: vec![x; hidden],
            w3: vec![x; hidden],
            b3: x,
        }
    }

    #[test]
    fn blending_moves_every_weight_by_the_fraction() {
        let mut avg = filled(3, 2, 1.0);
        avg.blend_towards(&filled(3, 2, 3.0), 0.25).unwrap();
        // 1 + 0.25 (3 - 1) = 1.5, in every tensor including the scalar output bias.
        assert_eq!(avg, filled(3, 2, 1.5));
        avg.blend_towards(&filled(3, 2, -2.0), 1.0).unwrap();
        assert_eq!(avg, filled(3, 2, -2.0), "alpha = 1 copies");
        avg.blend_towards(&filled(3, 2, 7.0), 0.0).unwrap();
        assert_eq!(avg, filled(3, 2, -2.0), "alpha = 0 keeps");
    }

    #[test]
    fn blending_refuses_other_sizes_and_weights_outside_0_1() {
        let mut avg = filled(3, 2, 1.0);
        let e = avg.blend_towards(&filled(4, 2, 1.0), 0.5).unwrap_err();
        assert!(e.to_string().contains("4 and 2"), "{e}");
        assert!(avg.blend_towards(&filled(3, 2, 1.0), 1.5).is_err());
        assert!(avg.blend_towards(&filled(3, 2, 1.0), f32::NAN).is_err());
        assert_eq!(avg, filled(3, 2, 1.0), "a refused blend changes nothing");
    }

    #[test]
    fn raw_values_round_trip_and_bad_ones_are_refused() {
        let mut a = filled(3, 2, 0.25);
        a.w2[3] = -9.5;
        a.b3 = 4.0;
        assert_eq!(a.value_count(), 17);
        let mut bytes = vec![0u8; 68];
        a.write_le_f32(&mut bytes).unwrap();
        // The order: w1 (6), b1 (2), w2 (4: the 4th at value 11), b2, w3, b3 last.
        assert_eq!(&bytes[44..48], &(-9.5f32).to_le_bytes());
        assert_eq!(&bytes[64..68], &4.0f32.to_le_bytes());
        assert_eq!(PlainActor::from_le_f32(3, 2, &bytes).unwrap(), a);
        assert!(
            PlainActor::from_le_f32(2, 3, &bytes).is_err(),
            "other sizes"
        );
        assert!(
            PlainActor::from_le_f32(3, 2, &bytes[..64]).is_err(),
            "short"
        );
        assert!(a.write_le_f32(&mut [0u8; 64]).is_err());
        assert!(
            PlainActor::from_le_f32(3, 2, &bytes[..67]).is_err(),
            "a stray byte"
        );
        let flat: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        assert_eq!(PlainActor::from_flat(3, 2, &flat).unwrap(), a);
        assert!(PlainActor::from_flat(3, 2, &flat[..16]).is_err(), "short");
        bytes[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(PlainActor::from_le_f32(3, 2, &bytes).is_err(), "NaN");
        let mut inf = flat;
        inf[16] = f32::INFINITY;
        assert!(PlainActor::from_flat(3, 2, &inf).is_err(), "infinite");
    }

    #[test]
    fn named_tensors_round_trip_through_safetensors() {
        let mut a = filled(3, 2, 0.0);
        for (k, w) in a.w1.iter_mut().enumerate() {
            *w = k as f32 * 0.5 - 1.0;
        }
        a.b3 = -0.75;
        let bytes = a.to_safetensors(Default::default()).unwrap();
        let cfg = NetConfig {
            actor_hidden: 2,
            ..NetConfig::paper(3, 1)
        };
        assert_eq!(
            crate::weights::plain_actor_from_bytes(&cfg, &bytes).unwrap(),
            a
        );
        let names: Vec<String> = a.named_tensors("avg.").into_iter().map(|t| t.0).collect();
        assert_eq!(names[0], "avg.l1.weight");
        assert_eq!(names[5], "avg.out.bias");
    }
}
