//! Flat buffers to and from safetensors, with the names, shapes and dtypes the candle
//! networks use ([`crate::weights`]), so either side reads what the other wrote.

use std::borrow::Cow;
use std::collections::HashMap;

use safetensors::tensor::{Dtype, SafeTensors, TensorView, View};

use super::mlp::Mlp3;
use crate::PolicyError;

/// A tensor to write: a borrowed `f32` slice with its shape, or an `f64` scalar of shape `[1]`
/// (an optimiser's step count).
#[derive(Debug, Clone)]
pub struct StateTensor<'a> {
    data: Data<'a>,
    shape: Vec<usize>,
}

#[derive(Debug, Clone)]
enum Data<'a> {
    F32(&'a [f32]),
    F64(f64),
}

impl<'a> StateTensor<'a> {
    /// `data` with `shape` (whose product must be `data.len()`).
    pub fn f32(data: &'a [f32], shape: Vec<usize>) -> Self {
        Self {
            data: Data::F32(data),
            shape,
        }
    }

    /// One `f64` of shape `[1]`.
    pub fn f64(x: f64) -> Self {
        Self {
            data: Data::F64(x),
            shape: vec![1],
        }
    }
}

impl View for StateTensor<'_> {
    fn dtype(&self) -> Dtype {
        match self.data {
            Data::F32(_) => Dtype::F32,
            Data::F64(_) => Dtype::F64,
        }
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> Cow<'_, [u8]> {
        match self.data {
            Data::F32(x) => Cow::Owned(x.iter().flat_map(|v| v.to_le_bytes()).collect()),
            Data::F64(x) => Cow::Owned(x.to_le_bytes().to_vec()),
        }
    }

    fn data_len(&self) -> usize {
        match self.data {
            Data::F32(x) => 4 * x.len(),
            Data::F64(_) => 8,
        }
    }
}

/// The tensors of the flat buffer `params` (layout `net`) named `prefix + name`.
pub fn net_tensors<'a>(
    prefix: &str,
    net: &'a Mlp3,
    params: &'a [f32],
) -> impl Iterator<Item = (String, StateTensor<'a>)> + 'a {
    let prefix = prefix.to_owned();
    net.tensors().iter().map(move |t| {
        (
            format!("{prefix}{}", t.name),
            StateTensor::f32(&params[t.range.clone()], t.shape.clone()),
        )
    })
}

/// `tensors` as safetensors bytes (the bytes [`crate::weights::to_bytes_with`] writes for the
/// same names, shapes and values).
pub fn serialize(tensors: Vec<(String, StateTensor<'_>)>) -> Result<Vec<u8>, PolicyError> {
    safetensors::serialize(tensors, None)
        .map_err(|e| PolicyError::Weights(format!("serialising safetensors: {e}")))
}

/// `bytes` (a safetensors buffer) with the `extra` tensors added: a checkpoint's networks
/// plus tensors another part of the learner keeps (the averaged actor). A name already in
/// `bytes` is an error, so nothing is silently replaced.
pub fn append(bytes: &[u8], extra: Vec<(String, StateTensor<'_>)>) -> Result<Vec<u8>, PolicyError> {
    enum Entry<'a> {
        Stored(TensorView<'a>),
        New(StateTensor<'a>),
    }
    impl View for Entry<'_> {
        fn dtype(&self) -> Dtype {
            match self {
                Entry::Stored(v) => v.dtype(),
                Entry::New(t) => t.dtype(),
            }
        }
        fn shape(&self) -> &[usize] {
            match self {
                Entry::Stored(v) => v.shape(),
                Entry::New(t) => View::shape(t),
            }
        }
        fn data(&self) -> Cow<'_, [u8]> {
            match self {
                Entry::Stored(v) => Cow::Borrowed(v.data()),
                Entry::New(t) => t.data(),
            }
        }
        fn data_len(&self) -> usize {
            match self {
                Entry::Stored(v) => v.data_len(),
                Entry::New(t) => t.data_len(),
            }
        }
    }
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| PolicyError::Weights(format!("not a valid safetensors buffer: {e}")))?;
    let mut all: Vec<(String, Entry<'_>)> = st
        .tensors()
        .into_iter()
        .map(|(k, v)| (k, Entry::Stored(v)))
        .collect();
    for (k, t) in extra {
        if all.iter().any(|(name, _)| *name == k) {
            return Err(PolicyError::Weights(format!(
                "tensor {k} is already in the buffer"
            )));
        }
        all.push((k, Entry::New(t)));
    }
    all.sort_by(|a, b| a.0.cmp(&b.0));
    safetensors::serialize(all, None)
        .map_err(|e| PolicyError::Weights(format!("serialising safetensors: {e}")))
}

/// A tensor read from safetensors bytes (borrowing them).
#[derive(Debug)]
pub struct TensorIn<'a>(TensorView<'a>);

impl TensorIn<'_> {
    /// Its values copied into `dst` after checking that it is `f32` with `len` finite values
    /// (`key` names it in the error).
    pub fn read_f32_into(&self, key: &str, len: usize, dst: &mut [f32]) -> Result<(), PolicyError> {
        if self.0.dtype() != Dtype::F32 {
            return Err(PolicyError::Weights(format!(
                "tensor {key} is {:?}, expected F32",
                self.0.dtype()
            )));
        }
        let bytes = self.0.data();
        if bytes.len() != 4 * len || dst.len() != len {
            return Err(PolicyError::Weights(format!(
                "{key} has {} values (expected {len})",
                bytes.len() / 4
            )));
        }
        for (d, b) in dst.iter_mut().zip(bytes.chunks_exact(4)) {
            let x = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            if !x.is_finite() {
                return Err(PolicyError::Weights(format!(
                    "tensor {key} has non-finite values"
                )));
            }
            *d = x;
        }
        Ok(())
    }

    /// Its only value, when it has exactly one, of dtype `f64` or `f32`.
    pub fn scalar_f64(&self) -> Option<f64> {
        let b = self.0.data();
        match (self.0.dtype(), b.len()) {
            (Dtype::F64, 8) => Some(f64::from_le_bytes([
                b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7],
            ])),
            (Dtype::F32, 4) => Some(f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
            _ => None,
        }
    }

    /// Its shape.
    pub fn shape(&self) -> &[usize] {
        self.0.shape()
    }
}

/// Parses safetensors bytes (borrowing them).
pub fn parse(bytes: &[u8]) -> Result<HashMap<String, TensorIn<'_>>, PolicyError> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| PolicyError::Weights(format!("not a valid safetensors buffer: {e}")))?;
    Ok(st
        .tensors()
        .into_iter()
        .map(|(k, v)| (k, TensorIn(v)))
        .collect())
}

/// The parameters of layout `net` read from `tensors[prefix + name]`, every name, shape and
/// value checked (nothing is written anywhere: the caller installs the result).
pub fn read_net(
    tensors: &HashMap<String, TensorIn<'_>>,
    prefix: &str,
    net: &Mlp3,
) -> Result<Vec<f32>, PolicyError> {
    let mut out = vec![0.0; net.len()];
    for t in net.tensors() {
        let key = format!("{prefix}{}", t.name);
        let x = tensors
            .get(&key)
            .ok_or_else(|| PolicyError::Weights(format!("missing tensor {key}")))?;
        if x.shape() != t.shape.as_slice() {
            return Err(PolicyError::Weights(format!(
                "tensor {key} has shape {:?}, the network expects {:?} (another scenario or \
                 layout?)",
                x.shape(),
                t.shape
            )));
        }
        x.read_f32_into(&key, t.range.len(), &mut out[t.range.clone()])?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::{NetConfig, new_actor};
    use candle_core::Device;

    #[test]
    fn bytes_equal_the_candle_writer_and_read_back() {
        let mut cfg = NetConfig::paper(5, 2);
        cfg.actor_hidden = 4;
        let a = new_actor(&cfg, &Device::Cpu, 3).unwrap();
        let net = Mlp3::actor(&cfg);
        let flat = net.from_varmap(&a.vars).unwrap();
        let ours = serialize(net_tensors("actor.", &net, &flat).collect()).unwrap();
        let theirs = crate::weights::to_bytes(&[("actor.", &a.vars)]).unwrap();
        assert_eq!(ours, theirs);
        let parsed = parse(&ours).unwrap();
        assert_eq!(read_net(&parsed, "actor.", &net).unwrap(), flat);
        // Another shape, a missing prefix, garbage: errors.
        let mut wide = cfg;
        wide.actor_hidden = 5;
        let err = read_net(&parsed, "actor.", &Mlp3::actor(&wide)).unwrap_err();
        assert!(err.to_string().contains("another scenario"), "{err}");
        assert!(read_net(&parsed, "critic.", &net).is_err());
        assert!(parse(b"garbage").is_err());
        assert!(parse(&ours[..ours.len() / 2]).is_err());
    }

    #[test]
    fn append_adds_tensors_and_keeps_the_stored_ones() {
        let a = [1.0f32, 2.0, 3.0];
        let base = serialize(vec![
            ("x.w".to_owned(), StateTensor::f32(&a, vec![3])),
            ("step".to_owned(), StateTensor::f64(7.0)),
        ])
        .unwrap();
        let b = [-4.0f32, 5.0];
        let more = append(
            &base,
            vec![("y.w".into(), StateTensor::f32(&b, vec![1, 2]))],
        )
        .unwrap();
        let t = parse(&more).unwrap();
        let mut got = [0.0f32; 3];
        t["x.w"].read_f32_into("x.w", 3, &mut got).unwrap();
        assert_eq!(got, a);
        assert_eq!(t["step"].scalar_f64(), Some(7.0));
        let mut got = [0.0f32; 2];
        t["y.w"].read_f32_into("y.w", 2, &mut got).unwrap();
        assert_eq!((got, t["y.w"].shape()), (b, &[1usize, 2][..]));
        // Nothing added: the same bytes (names sorted as the writers sort them).
        assert_eq!(append(&base, Vec::new()).unwrap(), base);
        let dup = append(&base, vec![("x.w".into(), StateTensor::f32(&b, vec![2]))]);
        assert!(dup.unwrap_err().to_string().contains("already"));
        assert!(append(b"garbage", Vec::new()).is_err());
    }
}
