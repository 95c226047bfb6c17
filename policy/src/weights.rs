//! Weights to and from safetensors bytes: the actor broadcast to workers and the checkpoint
//! both use this format, so any safetensors reader can open them.

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;

use crate::error::PolicyError;
use crate::nets::NetConfig;
use crate::plain::PlainActor;

/// Every variable of each `(prefix, vars)` pair, named `prefix + name`, as safetensors bytes.
pub fn to_bytes(groups: &[(&str, &VarMap)]) -> Result<Vec<u8>, PolicyError> {
    to_bytes_with(groups, Vec::new())
}

/// [`to_bytes`] plus `extra` named tensors (optimiser state) in the same buffer.
pub fn to_bytes_with(
    groups: &[(&str, &VarMap)],
    extra: Vec<(String, Tensor)>,
) -> Result<Vec<u8>, PolicyError> {
    let mut tensors: Vec<(String, Tensor)> = extra;
    for (prefix, vars) in groups {
        let data = vars
            .data()
            .lock()
            .map_err(|_| PolicyError::Weights("poisoned lock".into()))?;
        for (name, var) in data.iter() {
            tensors.push((format!("{prefix}{name}"), var.as_tensor().clone()));
        }
    }
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    safetensors::serialize(tensors, None)
        .map_err(|e| PolicyError::Weights(format!("serialising safetensors: {e}")))
}

/// Parses safetensors bytes into tensors on `device`.
pub fn from_bytes(bytes: &[u8], device: &Device) -> Result<HashMap<String, Tensor>, PolicyError> {
    candle_core::safetensors::load_buffer(bytes, device)
        .map_err(|e| PolicyError::Weights(format!("not a valid safetensors buffer: {e}")))
}

/// Sets every variable of `vars` from `tensors[prefix + name]`; names, shapes and finiteness
/// are checked first, so a bad file changes nothing.
pub fn load_into(
    vars: &VarMap,
    tensors: &HashMap<String, Tensor>,
    prefix: &str,
) -> Result<(), PolicyError> {
    load_groups(&[(prefix, vars)], tensors)
}

/// [`load_into`] for several `(prefix, vars)` groups at once: every group is checked before
/// any variable changes, so a file that fits one network but not the next changes nothing.
pub fn load_groups(
    groups: &[(&str, &VarMap)],
    tensors: &HashMap<String, Tensor>,
) -> Result<(), PolicyError> {
    let locked = groups
        .iter()
        .map(|(prefix, vars)| {
            vars.data()
                .lock()
                .map(|data| (*prefix, data))
                .map_err(|_| PolicyError::Weights("poisoned lock".into()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut staged = Vec::new();
    for (prefix, data) in &locked {
        for (name, var) in data.iter() {
            let key = format!("{prefix}{name}");
            let t = tensors
                .get(&key)
                .ok_or_else(|| PolicyError::Weights(format!("missing tensor {key}")))?;
            if t.dims() != var.dims() {
                return Err(PolicyError::Weights(format!(
                    "tensor {key} has shape {:?}, the network expects {:?} (another scenario or \
                     layout?)",
                    t.dims(),
                    var.dims()
                )));
            }
            let sum: f32 = t.abs()?.sum_all()?.to_scalar()?;
            if !sum.is_finite() {
                return Err(PolicyError::Weights(format!(
                    "tensor {key} has non-finite values"
                )));
            }
            staged.push((var, t));
        }
    }
    for (var, t) in staged {
        var.set(t)?;
    }
    Ok(())
}

/// A plain-Rust actor from the actor's safetensors bytes (as broadcast to workers).
pub fn plain_actor_from_bytes(cfg: &NetConfig, bytes: &[u8]) -> Result<PlainActor, PolicyError> {
    let tensors = from_bytes(bytes, &Device::Cpu)?;
    PlainActor::from_tensors(cfg, |name| tensors.get(name).cloned())
}

/// [`plain_actor_from_bytes`] with the sizes read from the tensors themselves (`l1.weight` is
/// `[hidden, obs_dim]`): for a side that holds weights but not the network's configuration.
pub fn plain_actor_from_any(bytes: &[u8]) -> Result<PlainActor, PolicyError> {
    let tensors = from_bytes(bytes, &Device::Cpu)?;
    let l1 = tensors
        .get("l1.weight")
        .ok_or_else(|| PolicyError::Weights("missing tensor l1.weight".into()))?;
    let (hidden, obs_dim) = l1.dims2()?;
    let cfg = NetConfig {
        actor_hidden: hidden,
        ..NetConfig::paper(obs_dim, 1)
    };
    PlainActor::from_tensors(&cfg, |name| tensors.get(name).cloned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::{new_actor, new_critic};
    use crate::plain::Scratch;
    use rand::{Rng, SeedableRng};

    #[test]
    fn safetensors_round_trip_is_exact() {
        let cfg = NetConfig::paper(38, 3);
        let a = new_actor(&cfg, &Device::Cpu, 1).unwrap();
        let c = new_critic(&cfg, &Device::Cpu, 2).unwrap();
        let bytes = to_bytes(&[("actor.", &a.vars), ("critic.", &c.vars)]).unwrap();
        let b = new_actor(&cfg, &Device::Cpu, 99).unwrap();
        let d = new_critic(&cfg, &Device::Cpu, 98).unwrap();
        let tensors = from_bytes(&bytes, &Device::Cpu).unwrap();
        load_into(&b.vars, &tensors, "actor.").unwrap();
        load_into(&d.vars, &tensors, "critic.").unwrap();
        assert_eq!(
            to_bytes(&[("actor.", &b.vars), ("critic.", &d.vars)]).unwrap(),
            bytes
        );
    }

    #[test]
    fn wrong_shapes_and_garbage_are_refused() {
        let a = new_actor(&NetConfig::paper(38, 3), &Device::Cpu, 1).unwrap();
        let bytes = to_bytes(&[("", &a.vars)]).unwrap();
        let other = new_actor(&NetConfig::paper(56, 3), &Device::Cpu, 1).unwrap();
        let before = to_bytes(&[("", &other.vars)]).unwrap();
        let err = load_into(&other.vars, &from_bytes(&bytes, &Device::Cpu).unwrap(), "");
        assert!(matches!(err, Err(PolicyError::Weights(m)) if m.contains("shape")));
        assert_eq!(
            to_bytes(&[("", &other.vars)]).unwrap(),
            before,
            "nothing was changed"
        );
        assert!(from_bytes(&bytes[..bytes.len() / 2], &Device::Cpu).is_err());
        assert!(from_bytes(b"garbage", &Device::Cpu).is_err());
    }

    #[test]
    fn the_sizes_are_read_from_the_tensors() {
        let cfg = NetConfig {
            actor_hidden: 24,
            ..NetConfig::paper(56, 4)
        };
        let a = new_actor(&cfg, &Device::Cpu, 5).unwrap();
        let bytes = to_bytes(&[("", &a.vars)]).unwrap();
        let any = plain_actor_from_any(&bytes).unwrap();
        assert_eq!((any.obs_dim(), any.hidden()), (56, 24));
        assert_eq!(any, plain_actor_from_bytes(&cfg, &bytes).unwrap());
        assert!(plain_actor_from_any(b"garbage").is_err());
        let critic = new_critic(&cfg, &Device::Cpu, 2).unwrap();
        let e = plain_actor_from_any(&to_bytes(&[("", &critic.vars)]).unwrap()).unwrap_err();
        assert!(e.to_string().contains("l1.weight"), "{e}");
    }

    #[test]
    fn plain_forward_equals_candle() {
        let cfg = NetConfig::paper(38, 3);
        let a = new_actor(&cfg, &Device::Cpu, 5).unwrap();
        // Scale the (small-initialised) output layer so the outputs span tanh's range and the
        // comparison is not trivially near 0.
        {
            let data = a.vars.data().lock().unwrap();
            let w = &data["out.weight"];
            w.set(&(w.as_tensor() * 300.0).unwrap()).unwrap();
        }
        let plain = plain_actor_from_bytes(&cfg, &to_bytes(&[("", &a.vars)]).unwrap()).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let obs: Vec<f32> = (0..64 * 38)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let t = Tensor::from_vec(obs.clone(), (64, 38), &Device::Cpu).unwrap();
        let want: Vec<f32> = a.net.forward(&t).unwrap().to_vec1().unwrap();
        assert!(want.iter().any(|w| w.abs() > 0.3), "{want:?}");
        let mut scratch = Scratch::default();
        for (row, w) in obs.chunks(38).zip(want) {
            let got = plain.forward(row, &mut scratch);
            assert!((got - w).abs() < 1e-5, "{got} vs {w}");
        }
    }

    #[test]
    fn the_exported_actor_has_torch_shapes_and_reloads_exactly() {
        let cfg = NetConfig::paper(38, 3);
        let a = new_actor(&cfg, &Device::Cpu, 7).unwrap();
        let plain = plain_actor_from_bytes(&cfg, &to_bytes(&[("", &a.vars)]).unwrap()).unwrap();
        let meta = HashMap::from([("obs_dim".to_owned(), "38".to_owned())]);
        let bytes = plain.to_safetensors(meta).unwrap();
        let parsed = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let h = cfg.actor_hidden;
        for (name, shape) in [
            ("l1.weight", vec![h, 38]),
            ("l1.bias", vec![h]),
            ("l2.weight", vec![h, h]),
            ("l2.bias", vec![h]),
            ("out.weight", vec![1, h]),
            ("out.bias", vec![1]),
        ] {
            assert_eq!(parsed.tensor(name).unwrap().shape(), &shape[..], "{name}");
        }
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(
            header.metadata().as_ref().unwrap()["obs_dim"],
            "38",
            "the metadata travels"
        );
        // The same names as the candle actor: the weights load back into an identical actor.
        let again = plain_actor_from_bytes(&cfg, &bytes).unwrap();
        assert_eq!(again, plain);
    }
}
