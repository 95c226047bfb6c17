//! Adam and soft target updates over flat parameter buffers: the maths of
//! [`crate::optim::Adam`] and [`crate::optim::soft_update_fused`] (same bias correction, same
//! global-norm clipping, same `f32`/`f64` split), without candle tensors.

use std::collections::HashMap;

use super::io::{StateTensor, TensorIn};
use super::mlp::Mlp3;
use crate::PolicyError;
use crate::optim::AdamCore;
pub use crate::optim::global_norm;

/// One parameter buffer under Adam: its layout, its name prefix and its moments.
#[derive(Debug, Clone)]
struct Group {
    prefix: String,
    net: Mlp3,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// Adam ([`AdamCore`]: no weight decay, betas 0.9 and 0.999, eps 1e-8) over one or more flat
/// parameter buffers that share one step count and one gradient norm.
#[derive(Debug, Clone)]
pub struct FlatAdam {
    groups: Vec<Group>,
    core: AdamCore,
}

impl FlatAdam {
    /// Adam over buffers of the layouts in `groups`; `prefix + tensor name` names each
    /// tensor's moments in [`FlatAdam::state_tensors`] (`actor.`, `critic.`, `critic2.`: the
    /// names [`crate::optim::Adam`] is given by the candle trainer).
    pub fn new(groups: Vec<(String, Mlp3)>, lr: f64) -> Self {
        Self {
            groups: groups
                .into_iter()
                .map(|(prefix, net)| Group {
                    m: vec![0.0; net.len()],
                    v: vec![0.0; net.len()],
                    prefix,
                    net,
                })
                .collect(),
            core: AdamCore::new(lr),
        }
    }

    /// The learning rate.
    pub fn lr(&self) -> f64 {
        self.core.lr()
    }

    /// Sets the learning rate.
    pub fn set_lr(&mut self, lr: f64) {
        self.core.set_lr(lr);
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.core.steps()
    }

    /// One step: `params[k] -= step m / (sqrt(v) + eps)` with the gradients `grads[k]`
    /// rescaled to a global norm of at most `max_norm` (`None` or non-positive: no
    /// clipping). Returns the norm before clipping.
    ///
    /// # Panics
    ///
    /// When the buffers are not those of the groups (count or lengths).
    pub fn step(
        &mut self,
        params: &mut [&mut [f32]],
        grads: &[&[f32]],
        max_norm: Option<f64>,
    ) -> f64 {
        assert!(
            params.len() == self.groups.len() && grads.len() == self.groups.len(),
            "one parameter and one gradient buffer per group"
        );
        let norm = global_norm(grads.iter().copied());
        let k = self.core.begin_step(norm, max_norm);
        for ((group, w), g) in self.groups.iter_mut().zip(params.iter_mut()).zip(grads) {
            assert!(
                w.len() == group.m.len() && g.len() == group.m.len(),
                "buffer of another layout"
            );
            k.apply(w, g, &mut group.m, &mut group.v);
        }
        norm
    }

    /// The moments as `{prefix}m.{group prefix}{name}` and `{prefix}v.{...}` (flat, as
    /// [`crate::optim::Adam::state_tensors`] writes them) and the step count as `{prefix}t`
    /// (an `f64` of shape `[1]`).
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, StateTensor<'_>)> {
        let mut out = Vec::new();
        for g in &self.groups {
            for t in g.net.tensors() {
                let len = t.range.len();
                out.push((
                    format!("{prefix}m.{}{}", g.prefix, t.name),
                    StateTensor::f32(&g.m[t.range.clone()], vec![len]),
                ));
                out.push((
                    format!("{prefix}v.{}{}", g.prefix, t.name),
                    StateTensor::f32(&g.v[t.range.clone()], vec![len]),
                ));
            }
        }
        out.push((
            format!("{prefix}t"),
            StateTensor::f64(self.core.steps() as f64),
        ));
        out
    }

    /// Checks a state written by [`FlatAdam::state_tensors`] (or the candle Adam) in
    /// `tensors`: `Ok(None)` when there is none under `prefix`, an error when it is incomplete,
    /// misshapen or not finite; otherwise the staged state for [`FlatAdam::commit`].
    pub fn stage(
        &self,
        tensors: &HashMap<String, TensorIn<'_>>,
        prefix: &str,
    ) -> Result<Option<StagedAdam>, PolicyError> {
        let Some(t) = tensors.get(&format!("{prefix}t")) else {
            return Ok(None);
        };
        let t = match t.scalar_f64() {
            Some(t) if t.is_finite() && t >= 0.0 => t as u64,
            _ => {
                return Err(PolicyError::Weights(format!(
                    "{prefix}t is not a step count"
                )));
            }
        };
        let mut moments = Vec::with_capacity(self.groups.len());
        for g in &self.groups {
            let (mut m, mut v) = (vec![0.0; g.m.len()], vec![0.0; g.v.len()]);
            for spec in g.net.tensors() {
                for (which, dst) in [("m", &mut m), ("v", &mut v)] {
                    let key = format!("{prefix}{which}.{}{}", g.prefix, spec.name);
                    let x = tensors
                        .get(&key)
                        .ok_or_else(|| PolicyError::Weights(format!("missing {key}")))?;
                    x.read_f32_into(&key, spec.range.len(), &mut dst[spec.range.clone()])?;
                }
            }
            moments.push((m, v));
        }
        Ok(Some(StagedAdam { t, moments }))
    }

    /// Installs a state checked by [`FlatAdam::stage`] on this optimiser.
    pub fn commit(&mut self, staged: StagedAdam) {
        for (g, (m, v)) in self.groups.iter_mut().zip(staged.moments) {
            g.m = m;
            g.v = v;
        }
        self.core.set_steps(staged.t);
    }
}

/// An optimiser state read and checked, not yet installed.
#[derive(Debug)]
pub struct StagedAdam {
    t: u64,
    moments: Vec<(Vec<f32>, Vec<f32>)>,
}

/// Soft target update `dst <- tau src + (1 - tau) dst`.
///
/// # Panics
///
/// When the buffers differ in length.
pub fn soft_update(dst: &mut [f32], src: &[f32], tau: f64) {
    assert_eq!(dst.len(), src.len(), "soft update of different layouts");
    let (a, b) = (tau as f32, (1.0 - tau) as f32);
    for (d, s) in dst.iter_mut().zip(src) {
        *d = a * s + b * *d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::NetConfig;
    use crate::optim::Adam;
    use candle_core::{Device, Tensor, Var};

    #[test]
    fn matches_the_candle_adam_with_clipping() {
        let cfg = NetConfig {
            obs_dim: 2,
            n_max: 1,
            actor_hidden: 3,
            critic_branch: 1,
            critic_hidden: 3,
            critic_arch: crate::CriticArch::Mlp,
        };
        let net = Mlp3::actor(&cfg);
        let init: Vec<f32> = (0..net.len()).map(|k| (k as f32 * 0.37).sin()).collect();
        let var = Var::from_slice(&init, init.len(), &Device::Cpu).unwrap();
        let mut theirs = Adam::new(vec![var.clone()], 0.01);
        let mut ours = FlatAdam::new(vec![("actor.".into(), net.clone())], 0.01);
        let mut w = init.clone();
        for step in 0..20 {
            // Loss sum_k c_k w_k^2 with growing c: the clipped norm differs every step.
            let c: Vec<f32> = (0..init.len())
                .map(|k| 1.0 + (k + step) as f32 * 0.1)
                .collect();
            let ct = Tensor::from_slice(&c, c.len(), &Device::Cpu).unwrap();
            let loss = (var.as_tensor().sqr().unwrap() * ct)
                .unwrap()
                .sum_all()
                .unwrap();
            let n1 = theirs.backward_step_clipped(&loss, Some(0.5)).unwrap();
            let g: Vec<f32> = w.iter().zip(&c).map(|(w, c)| 2.0 * c * w).collect();
            let n2 = ours.step(&mut [&mut w], &[&g], Some(0.5));
            assert!((n1 - n2).abs() <= 1e-5 * n1, "{n1} vs {n2}");
        }
        let theirs: Vec<f32> = var.as_tensor().to_vec1().unwrap();
        for (x, y) in w.iter().zip(&theirs) {
            assert!((x - y).abs() < 1e-6, "{x} vs {y}");
        }
        assert_eq!(ours.steps(), 20);
    }

    #[test]
    fn soft_update_blends() {
        let mut d = [1.0f32, 2.0];
        soft_update(&mut d, &[3.0, 6.0], 0.25);
        assert_eq!(d, [1.5, 3.0]);
    }
}
