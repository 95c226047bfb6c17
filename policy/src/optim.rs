//! A fused Adam optimiser and fused soft target updates.
//!
//! candle-nn's `AdamW` builds about a dozen tensor operations per parameter, each allocating
//! a full-size temporary; on the paper's small networks that element-wise traffic cost more
//! than the matrix products (measured with `perf`: 40 % of an update in `binary_map`,
//! `unary_map`, `Map1` and page faults). Here each parameter is updated in one pass over plain
//! slices: read the parameter and its gradient once, update the moments in place, write the
//! parameter once.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use candle_nn::VarMap;

/// One Adam step's constants: the clipping factor of the gradients, the betas, the
/// bias-corrected step size and eps (shared by [`Adam`] and the fused backend's
/// [`crate::fused::adam::FlatAdam`], which must compute the same update).
#[derive(Debug, Clone, Copy)]
pub(crate) struct AdamStep {
    scale: f32,
    b1: f32,
    b2: f32,
    step: f32,
    eps: f32,
}

impl AdamStep {
    /// The constants of step number `t` (1-based) for gradients of global norm `norm`,
    /// rescaled to at most `max_norm` (`None` or non-positive: no clipping).
    pub(crate) fn new(
        (lr, beta1, beta2, eps): (f64, f64, f64, f64),
        t: u64,
        norm: f64,
        max_norm: Option<f64>,
    ) -> Self {
        let scale = match max_norm {
            Some(m) if m > 0.0 && norm > m => (m / norm) as f32,
            _ => 1.0,
        };
        let t = i32::try_from(t).unwrap_or(i32::MAX);
        Self {
            scale,
            b1: beta1 as f32,
            b2: beta2 as f32,
            step: (lr * (1.0 - beta2.powi(t)).sqrt() / (1.0 - beta1.powi(t))) as f32,
            eps: eps as f32,
        }
    }

    /// Updates the moments `m`, `v` and the parameters `w` in place with the gradients `g`.
    pub(crate) fn apply(&self, w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        for (((w, g), m), v) in w.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g = g * self.scale;
            *m = self.b1 * *m + (1.0 - self.b1) * g;
            *v = self.b2 * *v + (1.0 - self.b2) * g * g;
            *w -= self.step * *m / (v.sqrt() + self.eps);
        }
    }
}

/// Adam's hyper-parameters (no weight decay, betas 0.9 and 0.999, eps 1e-8) and its step
/// count: the one implementation of the update rule. The candle optimiser ([`Adam`], moments
/// per variable) and the fused backend's ([`crate::fused::adam::FlatAdam`], moments per flat
/// buffer) differ only in where the moments live.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamCore {
    t: u64,
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl AdamCore {
    /// Step 0 with learning rate `lr`.
    pub fn new(lr: f64) -> Self {
        Self {
            t: 0,
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// Sets the step count (a restored optimiser state).
    pub fn set_steps(&mut self, t: u64) {
        self.t = t;
    }

    /// The learning rate.
    pub fn lr(&self) -> f64 {
        self.lr
    }

    /// Sets the learning rate (a schedule).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Counts one step and returns its constants for gradients of global norm `norm`,
    /// rescaled to at most `max_norm` (`None` or non-positive: no clipping).
    pub(crate) fn begin_step(&mut self, norm: f64, max_norm: Option<f64>) -> AdamStep {
        self.t += 1;
        AdamStep::new(
            (self.lr, self.beta1, self.beta2, self.eps),
            self.t,
            norm,
            max_norm,
        )
    }
}

/// The L2 norm of all of `grads` together, accumulated in `f64` (both optimisers' clipping
/// norm).
pub fn global_norm<'a>(grads: impl IntoIterator<Item = &'a [f32]>) -> f64 {
    grads
        .into_iter()
        .map(|g| g.iter().map(|x| f64::from(*x) * f64::from(*x)).sum::<f64>())
        .sum::<f64>()
        .sqrt()
}

/// Adam (no weight decay) over candle variables, moments kept as plain vectors.
#[derive(Debug)]
pub struct Adam {
    vars: Vec<Var>,
    names: Vec<String>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    core: AdamCore,
}

impl Adam {
    /// Adam over `vars` with the usual betas (0.9, 0.999) and eps 1e-8.
    pub fn new(vars: Vec<Var>, lr: f64) -> Self {
        let named = vars
            .into_iter()
            .enumerate()
            .map(|(i, v)| (i.to_string(), v))
            .collect();
        Self::named(named, lr)
    }

    /// Adam over named variables; the names key the moments in [`Adam::state_tensors`], so a
    /// saved state finds its variables again whatever order they come in.
    pub fn named(named: Vec<(String, Var)>, lr: f64) -> Self {
        let (names, vars): (Vec<String>, Vec<Var>) = named.into_iter().unzip();
        let m = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        let v = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        Self {
            vars,
            names,
            m,
            v,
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

    /// The moments and the step count as tensors named `{prefix}m.{name}`, `{prefix}v.{name}`
    /// and `{prefix}t` (an f64 scalar), for checkpoints.
    pub fn state_tensors(&self, prefix: &str) -> Result<Vec<(String, Tensor)>> {
        let dev = candle_core::Device::Cpu;
        let mut out = Vec::with_capacity(2 * self.vars.len() + 1);
        for ((name, m), v) in self.names.iter().zip(&self.m).zip(&self.v) {
            out.push((
                format!("{prefix}m.{name}"),
                Tensor::from_slice(m, m.len(), &dev)?,
            ));
            out.push((
                format!("{prefix}v.{name}"),
                Tensor::from_slice(v, v.len(), &dev)?,
            ));
        }
        out.push((
            format!("{prefix}t"),
            Tensor::from_slice(&[self.core.steps() as f64], 1, &dev)?,
        ));
        Ok(out)
    }

    /// Restores what [`Adam::state_tensors`] wrote. `Ok(false)` when `tensors` hold no state
    /// under `prefix` (moments stay as they are); an incomplete, misshapen or non-finite state
    /// is an error and changes nothing.
    pub fn load_state(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
        prefix: &str,
    ) -> Result<bool> {
        let Some(t) = tensors.get(&format!("{prefix}t")) else {
            return Ok(false);
        };
        let t: Vec<f64> = t
            .flatten_all()?
            .to_dtype(candle_core::DType::F64)?
            .to_vec1()?;
        let t = match t.as_slice() {
            [t] if t.is_finite() && *t >= 0.0 => *t as u64,
            _ => {
                return Err(candle_core::Error::Msg(format!(
                    "{prefix}t is not a step count"
                )));
            }
        };
        let mut staged = Vec::with_capacity(self.vars.len());
        for (name, m) in self.names.iter().zip(&self.m) {
            let mut pair = Vec::with_capacity(2);
            for which in ["m", "v"] {
                let key = format!("{prefix}{which}.{name}");
                let x: Vec<f32> = tensors
                    .get(&key)
                    .ok_or_else(|| candle_core::Error::Msg(format!("missing {key}")))?
                    .flatten_all()?
                    .to_vec1()?;
                if x.len() != m.len() || x.iter().any(|x| !x.is_finite()) {
                    return Err(candle_core::Error::Msg(format!(
                        "{key} has {} values (expected {}) or non-finite ones",
                        x.len(),
                        m.len()
                    )));
                }
                pair.push(x);
            }
            staged.push(pair);
        }
        for ((m, v), mut pair) in self.m.iter_mut().zip(self.v.iter_mut()).zip(staged) {
            *v = pair.pop().unwrap_or_default();
            *m = pair.pop().unwrap_or_default();
        }
        self.core.set_steps(t);
        Ok(true)
    }

    /// Backpropagates `loss` and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }

    /// Backpropagates `loss` and takes one step with the gradient rescaled to a global L2
    /// norm of at most `max_norm` (`None` or a non-positive value: no clipping). Returns the
    /// norm before clipping, a training diagnostic.
    pub fn backward_step_clipped(&mut self, loss: &Tensor, max_norm: Option<f64>) -> Result<f64> {
        let grads = loss.backward()?;
        self.step_clipped(&grads, max_norm)
    }

    /// One step with `grads`.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_clipped(grads, None).map(|_| ())
    }

    /// One step with `grads`, clipped to a global norm of `max_norm`; returns the norm before
    /// clipping.
    pub fn step_clipped(&mut self, grads: &GradStore, max_norm: Option<f64>) -> Result<f64> {
        let mut flat: Vec<Option<Vec<f32>>> = Vec::with_capacity(self.vars.len());
        for var in &self.vars {
            flat.push(match grads.get(var) {
                Some(g) => Some(g.flatten_all()?.to_vec1()?),
                None => None,
            });
        }
        let norm = global_norm(flat.iter().flatten().map(Vec::as_slice));
        let k = self.core.begin_step(norm, max_norm);
        for (((var, m), v), g) in self.vars.iter().zip(&mut self.m).zip(&mut self.v).zip(flat) {
            let Some(g) = g else { continue };
            let mut w: Vec<f32> = var.as_tensor().flatten_all()?.to_vec1()?;
            k.apply(&mut w, &g, m, v);
            var.set(&Tensor::from_vec(w, var.shape(), var.device())?)?;
        }
        Ok(norm)
    }
}

/// Soft target update `dst <- tau src + (1 - tau) dst`, one pass per variable.
pub fn soft_update_fused(dst: &VarMap, src: &VarMap, tau: f64) -> Result<()> {
    let src = src
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
    let dst = dst
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
    let (a, b) = (tau as f32, (1.0 - tau) as f32);
    for (name, var) in dst.iter() {
        let s = src
            .get(name)
            .ok_or_else(|| candle_core::Error::Msg(format!("missing variable {name}")))?;
        let sv: Vec<f32> = s.as_tensor().flatten_all()?.to_vec1()?;
        let mut dv: Vec<f32> = var.as_tensor().flatten_all()?.to_vec1()?;
        for (d, s) in dv.iter_mut().zip(&sv) {
            *d = a * s + b * *d;
        }
        var.set(&Tensor::from_vec(dv, var.shape(), var.device())?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restored_adam_continues_exactly() {
        let dev = candle_core::Device::Cpu;
        let mk = |x: &[f32]| Var::from_slice(x, 3, &dev).unwrap();
        let (a, b) = (mk(&[1.0, -2.0, 0.5]), mk(&[0.3, 0.1, -0.7]));
        let loss = |a: &Var, b: &Var| {
            (a.as_tensor().sqr().unwrap() + b.as_tensor().exp().unwrap())
                .unwrap()
                .sum_all()
                .unwrap()
        };
        let mut one = Adam::named(vec![("a".into(), a.clone()), ("b".into(), b.clone())], 0.05);
        for _ in 0..5 {
            one.backward_step(&loss(&a, &b)).unwrap();
        }
        let saved: std::collections::HashMap<String, Tensor> =
            one.state_tensors("opt.").unwrap().into_iter().collect();
        // Same values, variables in the other order, fresh moments: then restored.
        let (a2, b2) = (
            mk(&a.to_vec1::<f32>().unwrap()),
            mk(&b.to_vec1::<f32>().unwrap()),
        );
        let mut two = Adam::named(
            vec![("b".into(), b2.clone()), ("a".into(), a2.clone())],
            0.05,
        );
        assert!(two.load_state(&saved, "opt.").unwrap());
        assert_eq!(two.steps(), 5);
        for _ in 0..3 {
            one.backward_step(&loss(&a, &b)).unwrap();
            two.backward_step(&loss(&a2, &b2)).unwrap();
        }
        assert_eq!(a.to_vec1::<f32>().unwrap(), a2.to_vec1::<f32>().unwrap());
        assert_eq!(b.to_vec1::<f32>().unwrap(), b2.to_vec1::<f32>().unwrap());
        // Absent state: false; a state for other shapes: an error, nothing changed.
        assert!(
            !two.load_state(&std::collections::HashMap::new(), "opt.")
                .unwrap()
        );
        let mut short = saved.clone();
        short.insert(
            "opt.m.a".into(),
            Tensor::zeros(2, candle_core::DType::F32, &dev).unwrap(),
        );
        assert!(two.load_state(&short, "opt.").is_err());
        assert_eq!(two.steps(), 8);
    }
    use candle_core::{DType, Device};
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    #[test]
    fn matches_candle_adam_without_weight_decay() {
        let dev = Device::Cpu;
        let init = Tensor::new(&[0.5f32, -1.0, 2.0, 0.1], &dev).unwrap();
        let a = Var::from_tensor(&init).unwrap();
        let b = Var::from_tensor(&init).unwrap();
        let mut ours = Adam::new(vec![a.clone()], 0.01);
        let mut theirs = AdamW::new(
            vec![b.clone()],
            ParamsAdamW {
                lr: 0.01,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .unwrap();
        for _ in 0..50 {
            let la = (a.as_tensor().sqr().unwrap() * 3.0)
                .unwrap()
                .sum_all()
                .unwrap();
            ours.backward_step(&la).unwrap();
            let lb = (b.as_tensor().sqr().unwrap() * 3.0)
                .unwrap()
                .sum_all()
                .unwrap();
            theirs.backward_step(&lb).unwrap();
        }
        let x: Vec<f32> = a.as_tensor().to_vec1().unwrap();
        let y: Vec<f32> = b.as_tensor().to_vec1().unwrap();
        for (x, y) in x.iter().zip(&y) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
        let _ = DType::F32;
    }

    #[test]
    fn clipping_reports_the_norm_and_bounds_the_first_step() {
        // Loss 3 x0 + 4 x1: gradient (3, 4), norm 5. Adam's first step moves each weight by
        // lr * sign(g) whatever the scale, so clipping shows in the moments: after clipping to
        // norm 1 the first moment is 0.1 * (0.6, 0.8).
        let dev = Device::Cpu;
        let a = Var::from_tensor(&Tensor::new(&[0.0f32, 0.0], &dev).unwrap()).unwrap();
        let mut opt = Adam::new(vec![a.clone()], 0.1);
        let w = Tensor::new(&[3.0f32, 4.0], &dev).unwrap();
        let loss = (a.as_tensor() * &w).unwrap().sum_all().unwrap();
        let norm = opt.backward_step_clipped(&loss, Some(1.0)).unwrap();
        assert!((norm - 5.0).abs() < 1e-6, "{norm}");
        assert!((opt.m[0][0] - 0.06).abs() < 1e-6 && (opt.m[0][1] - 0.08).abs() < 1e-6);
        let x: Vec<f32> = a.as_tensor().to_vec1().unwrap();
        assert!(
            (x[0] + 0.1).abs() < 1e-5 && (x[1] + 0.1).abs() < 1e-5,
            "{x:?}"
        );
    }
}
