//! The actor as an ONNX model (`maca export --format onnx`).
//!
//! One graph, opset 13 of the default domain, IR version 8:
//!
//! ```text
//! obs [batch, obs_dim] -> Gemm(l1.weight, l1.bias, transB=1) -> Relu
//!                      -> Gemm(l2.weight, l2.bias, transB=1) -> Relu
//!                      -> Gemm(out.weight, out.bias, transB=1) -> Tanh -> action [batch, 1]
//! ```
//!
//! The weights are initializers in the `[out, in]` order of the safetensors export (hence
//! `transB = 1`: `Gemm` computes `A * B^T + C`), float32 little-endian in `raw_data`. The
//! messages below are the fields of ONNX's `onnx.proto` that we write, with its field numbers
//! (proto2: repeated numbers are written unpacked, as that file declares them).

use std::collections::BTreeMap;

use maca_policy::plain::PlainActor;

/// `ModelProto.ir_version`.
pub(crate) const IR_VERSION: i64 = 8;
/// The default domain's operator set the nodes bind to.
pub(crate) const OPSET: i64 = 13;
/// `TensorProto.DataType.FLOAT`.
pub(crate) const FLOAT: i32 = 1;
/// `AttributeProto.AttributeType.INT`.
const ATTRIBUTE_INT: i32 = 2;

/// `onnx.ModelProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct ModelProto {
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    #[prost(string, tag = "2")]
    pub producer_name: String,
    #[prost(string, tag = "3")]
    pub producer_version: String,
    #[prost(string, tag = "6")]
    pub doc_string: String,
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntryProto>,
}

/// `onnx.OperatorSetIdProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct OperatorSetIdProto {
    #[prost(string, tag = "1")]
    pub domain: String,
    #[prost(int64, tag = "2")]
    pub version: i64,
}

/// `onnx.StringStringEntryProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct StringStringEntryProto {
    #[prost(string, tag = "1")]
    pub key: String,
    #[prost(string, tag = "2")]
    pub value: String,
}

/// `onnx.GraphProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    pub name: String,
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

/// `onnx.NodeProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    #[prost(string, tag = "3")]
    pub name: String,
    #[prost(string, tag = "4")]
    pub op_type: String,
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
}

/// `onnx.AttributeProto`, the integer case.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct AttributeProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(int64, tag = "3")]
    pub i: i64,
    /// `AttributeType`.
    #[prost(int32, tag = "20")]
    pub r#type: i32,
}

/// `onnx.TensorProto`, float data in `raw_data`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct TensorProto {
    #[prost(int64, repeated, packed = "false", tag = "1")]
    pub dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    #[prost(string, tag = "8")]
    pub name: String,
    #[prost(bytes = "vec", tag = "9")]
    pub raw_data: Vec<u8>,
}

/// `onnx.ValueInfoProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct ValueInfoProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

/// `onnx.TypeProto` (tensors only).
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct TypeProto {
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TypeProtoTensor>,
}

/// `onnx.TypeProto.Tensor`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct TypeProtoTensor {
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

/// `onnx.TensorShapeProto`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

/// `onnx.TensorShapeProto.Dimension`: a size or a symbolic name (a oneof, so the set one is
/// written even when 0).
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct Dimension {
    #[prost(int64, optional, tag = "1")]
    pub dim_value: Option<i64>,
    #[prost(string, optional, tag = "2")]
    pub dim_param: Option<String>,
}

/// A float32 tensor value with `values` (row-major) and `dims`.
fn float_tensor(name: &str, dims: &[usize], values: &[u8]) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: FLOAT,
        name: name.to_owned(),
        raw_data: values.to_vec(),
    }
}

/// A float32 graph input or output `[batch, width]`.
fn batch_value(name: &str, width: usize) -> ValueInfoProto {
    let dim = vec![
        Dimension {
            dim_value: None,
            dim_param: Some("batch".to_owned()),
        },
        Dimension {
            dim_value: Some(width as i64),
            dim_param: None,
        },
    ];
    ValueInfoProto {
        name: name.to_owned(),
        r#type: Some(TypeProto {
            tensor_type: Some(TypeProtoTensor {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto { dim }),
            }),
        }),
    }
}

fn node(op: &str, name: &str, input: &[&str], output: &str) -> NodeProto {
    NodeProto {
        input: input.iter().map(|s| (*s).to_owned()).collect(),
        output: vec![output.to_owned()],
        name: name.to_owned(),
        op_type: op.to_owned(),
        attribute: Vec::new(),
    }
}

/// `Gemm(x, w, b)` with `transB = 1`: `x * w^T + b`.
fn dense(name: &str, x: &str, layer: &str, output: &str) -> NodeProto {
    let (w, b) = (format!("{layer}.weight"), format!("{layer}.bias"));
    let mut n = node("Gemm", name, &[x, &w, &b], output);
    n.attribute.push(AttributeProto {
        name: "transB".to_owned(),
        i: 1,
        r#type: ATTRIBUTE_INT,
    });
    n
}

/// The ONNX model of `actor`, with `metadata` as the model's `metadata_props` (sorted by key).
pub(crate) fn actor_model(actor: &PlainActor, metadata: &BTreeMap<String, String>) -> ModelProto {
    let (d, h) = (actor.obs_dim(), actor.hidden());
    let mut bytes = vec![0u8; actor.value_count() * 4];
    // The buffer has the length write_le_f32 asks for, so this cannot fail; an error would
    // leave zeros, which the shapes below would still describe.
    let _ = actor.write_le_f32(&mut bytes);
    // write_le_f32's order: l1.weight [h, d], l1.bias [h], l2.weight [h, h], l2.bias [h],
    // out.weight [1, h], out.bias [1].
    let parts: [(&str, Vec<usize>); 6] = [
        ("l1.weight", vec![h, d]),
        ("l1.bias", vec![h]),
        ("l2.weight", vec![h, h]),
        ("l2.bias", vec![h]),
        ("out.weight", vec![1, h]),
        ("out.bias", vec![1]),
    ];
    let mut at = 0;
    let initializer = parts
        .iter()
        .map(|(name, dims)| {
            let n = dims.iter().product::<usize>() * 4;
            let t = float_tensor(name, dims, &bytes[at..at + n]);
            at += n;
            t
        })
        .collect();
    let graph = GraphProto {
        node: vec![
            dense("l1", "obs", "l1", "l1_out"),
            node("Relu", "relu1", &["l1_out"], "h1"),
            dense("l2", "h1", "l2", "l2_out"),
            node("Relu", "relu2", &["l2_out"], "h2"),
            dense("out", "h2", "out", "out_pre"),
            node("Tanh", "tanh", &["out_pre"], "action"),
        ],
        name: "maca_actor".to_owned(),
        initializer,
        input: vec![batch_value("obs", d)],
        output: vec![batch_value("action", 1)],
    };
    ModelProto {
        ir_version: IR_VERSION,
        producer_name: "maca".to_owned(),
        producer_version: env!("CARGO_PKG_VERSION").to_owned(),
        doc_string: format!(
            "MACA actor: obs [batch, {d}] -> Gemm {h} -> Relu -> Gemm {h} -> Relu -> Gemm 1 -> \
             Tanh -> action [batch, 1]; each UAV acts on its own observation"
        ),
        graph: Some(graph),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        metadata_props: metadata
            .iter()
            .map(|(k, v)| StringStringEntryProto {
                key: k.clone(),
                value: v.clone(),
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use prost::Message;

    use super::*;

    /// obs_dim 2, hidden 2, every weight a different number.
    fn tiny() -> PlainActor {
        let values = [
            1.0, 2.0, 3.0, 4.0, // l1.weight [2, 2]
            0.5, -0.5, // l1.bias
            5.0, 6.0, 7.0, 8.0, // l2.weight
            0.25, -0.25, // l2.bias
            9.0, 10.0, // out.weight [1, 2]
            -1.0, // out.bias
        ];
        PlainActor::from_flat(2, 2, &values).unwrap()
    }

    fn floats(t: &TensorProto) -> Vec<f32> {
        t.raw_data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }

    #[test]
    fn the_model_holds_the_graph_and_every_weight() {
        let meta = BTreeMap::from([("obs_dim".to_owned(), "2".to_owned())]);
        let bytes = actor_model(&tiny(), &meta).encode_to_vec();
        let m = ModelProto::decode(bytes.as_slice()).unwrap();
        assert_eq!((m.ir_version, m.producer_name.as_str()), (8, "maca"));
        assert_eq!(
            m.opset_import,
            vec![OperatorSetIdProto {
                domain: String::new(),
                version: 13
            }]
        );
        assert_eq!(m.metadata_props[0].key, "obs_dim");
        let g = m.graph.unwrap();
        let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(ops, ["Gemm", "Relu", "Gemm", "Relu", "Gemm", "Tanh"]);
        // Each node reads what the one before wrote; the first reads obs, the last writes action.
        assert_eq!(g.node[0].input, ["obs", "l1.weight", "l1.bias"]);
        for w in g.node.windows(2) {
            assert_eq!(w[1].input[0], w[0].output[0]);
        }
        assert_eq!(g.node[5].output, ["action"]);
        assert!(
            g.node
                .iter()
                .filter(|n| n.op_type == "Gemm")
                .all(|n| n.attribute
                    == vec![AttributeProto {
                        name: "transB".to_owned(),
                        i: 1,
                        r#type: 2
                    }])
        );
        let init: Vec<(&str, &[i64], Vec<f32>)> = g
            .initializer
            .iter()
            .map(|t| (t.name.as_str(), t.dims.as_slice(), floats(t)))
            .collect();
        assert_eq!(
            init,
            vec![
                ("l1.weight", &[2i64, 2][..], vec![1.0, 2.0, 3.0, 4.0]),
                ("l1.bias", &[2][..], vec![0.5, -0.5]),
                ("l2.weight", &[2, 2][..], vec![5.0, 6.0, 7.0, 8.0]),
                ("l2.bias", &[2][..], vec![0.25, -0.25]),
                ("out.weight", &[1, 2][..], vec![9.0, 10.0]),
                ("out.bias", &[1][..], vec![-1.0]),
            ]
        );
        assert!(g.initializer.iter().all(|t| t.data_type == FLOAT));
        let obs = g.input[0].r#type.as_ref().unwrap().tensor_type.as_ref();
        let dims = &obs.unwrap().shape.as_ref().unwrap().dim;
        assert_eq!(dims[0].dim_param.as_deref(), Some("batch"));
        assert_eq!(dims[1].dim_value, Some(2));
        assert_eq!(g.output[0].name, "action");
    }

    /// Runs the decoded graph on one observation, node by node (Gemm with transB, Relu, Tanh).
    fn interpret(g: &GraphProto, obs: &[f32]) -> Vec<f32> {
        let mut values: BTreeMap<String, (Vec<usize>, Vec<f32>)> = g
            .initializer
            .iter()
            .map(|t| {
                let dims = t.dims.iter().map(|&d| d as usize).collect();
                (t.name.clone(), (dims, floats(t)))
            })
            .collect();
        values.insert("obs".to_owned(), (vec![1, obs.len()], obs.to_vec()));
        for n in &g.node {
            let x = values[&n.input[0]].1.clone();
            let y: Vec<f32> = match n.op_type.as_str() {
                "Gemm" => {
                    let (wd, w) = &values[&n.input[1]];
                    let b = &values[&n.input[2]].1;
                    (0..wd[0])
                        .map(|o| (0..wd[1]).map(|i| x[i] * w[o * wd[1] + i]).sum::<f32>() + b[o])
                        .collect()
                }
                "Relu" => x.iter().map(|v| v.max(0.0)).collect(),
                "Tanh" => x.iter().map(|v| v.tanh()).collect(),
                other => panic!("unexpected op {other}"),
            };
            values.insert(n.output[0].clone(), (vec![1, y.len()], y));
        }
        values["action"].1.clone()
    }

    #[test]
    fn the_graph_computes_the_actor() {
        let actor = tiny();
        let g = actor_model(&actor, &BTreeMap::new()).graph.unwrap();
        // By hand, obs [1, -1]: l1 = [1 - 2 + 0.5, 3 - 4 - 0.5] = [-0.5, -1.5], ReLU [0, 0];
        // l2 = the bias [0.25, -0.25], ReLU [0.25, 0]; out = 9 * 0.25 - 1 = 1.25.
        let got = interpret(&g, &[1.0, -1.0]);
        assert_eq!(got, vec![1.25f32.tanh()]);
        assert!((got[0] - 0.848_283_6).abs() < 1e-6);
        let mut scratch = maca_policy::plain::Scratch::default();
        assert_eq!(got[0], actor.forward(&[1.0, -1.0], &mut scratch));
        // obs [0.1, 0.2] passes every unit: the same as the actor's own forward.
        let want = actor.forward(&[0.1, 0.2], &mut scratch);
        assert!((interpret(&g, &[0.1, 0.2])[0] - want).abs() < 1e-6);
    }

    #[test]
    fn dims_are_written_unpacked_as_proto2_declares() {
        // dims [3, 1]: two fields 1 of wire type 0 (0x08), not one length-delimited run.
        let t = float_tensor("w", &[3, 1], &[]);
        let bytes = t.encode_to_vec();
        assert_eq!(&bytes[..4], &[0x08, 3, 0x08, 1]);
        // A dimension of 0 is still written (a oneof member).
        let d = Dimension {
            dim_value: Some(0),
            dim_param: None,
        };
        assert_eq!(d.encode_to_vec(), vec![0x08, 0]);
    }
}
