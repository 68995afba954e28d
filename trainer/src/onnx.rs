//! ONNX export of the actor in its deployment form (opset 17):
//! inputs `vector [B, 10]`, `grids [B, 3·57·57]` (0/1 as float),
//! `hidden [B, 128]`; outputs `mean [B, 3]`, `std [B, 3]`,
//! `hidden_out [B, 128]`; metadata `towline.action_distribution` (how
//! the Gaussian becomes commands) — the same computation as [`Actor::step`], op by
//! op (Conv/Relu for the CNN over the grids as `[B, 3, 57, 57]` images,
//! MatMul/Add/Relu, the GRU from Sigmoid/Tanh/Mul/Add/Sub,
//! LayerNormalization).
//!
//! The protobuf messages are the subset of `onnx.proto` the graph needs,
//! declared here with prost (field numbers as in onnx.proto).

use std::path::Path;

use candle_core::Tensor;
use prost::Message;

use towline_core::observation::{GRID_CHANNELS, GRID_SIZE};
use towline_core::policy::ActionDistribution;

use crate::nets::{Actor, STD_MAX, STD_MIN};

#[derive(Clone, PartialEq, Message)]
struct ModelProto {
    #[prost(int64, tag = "1")]
    ir_version: i64,
    #[prost(string, tag = "2")]
    producer_name: String,
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    opset_import: Vec<OperatorSetIdProto>,
    #[prost(message, repeated, tag = "14")]
    metadata_props: Vec<StringStringEntryProto>,
}

#[derive(Clone, PartialEq, Message)]
struct StringStringEntryProto {
    #[prost(string, tag = "1")]
    key: String,
    #[prost(string, tag = "2")]
    value: String,
}

#[derive(Clone, PartialEq, Message)]
struct OperatorSetIdProto {
    #[prost(string, tag = "1")]
    domain: String,
    #[prost(int64, tag = "2")]
    version: i64,
}

#[derive(Clone, PartialEq, Message)]
struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    name: String,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    output: Vec<ValueInfoProto>,
}

#[derive(Clone, PartialEq, Message)]
struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    output: Vec<String>,
    #[prost(string, tag = "3")]
    name: String,
    #[prost(string, tag = "4")]
    op_type: String,
    #[prost(message, repeated, tag = "5")]
    attribute: Vec<AttributeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct AttributeProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(float, tag = "2")]
    f: f32,
    #[prost(int64, tag = "3")]
    i: i64,
    #[prost(int64, repeated, tag = "8")]
    ints: Vec<i64>,
    #[prost(int32, tag = "20")]
    r#type: i32,
}

#[derive(Clone, PartialEq, Message)]
struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    data_type: i32,
    #[prost(float, repeated, tag = "4")]
    float_data: Vec<f32>,
    #[prost(int64, repeated, tag = "7")]
    int64_data: Vec<i64>,
    #[prost(string, tag = "8")]
    name: String,
}

#[derive(Clone, PartialEq, Message)]
struct ValueInfoProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(message, optional, tag = "2")]
    r#type: Option<TypeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TypeProto {
    #[prost(message, optional, tag = "1")]
    tensor_type: Option<TypeTensor>,
}

#[derive(Clone, PartialEq, Message)]
struct TypeTensor {
    #[prost(int32, tag = "1")]
    elem_type: i32,
    #[prost(message, optional, tag = "2")]
    shape: Option<TensorShapeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    dim: Vec<Dimension>,
}

#[derive(Clone, PartialEq, Message)]
struct Dimension {
    #[prost(int64, optional, tag = "1")]
    dim_value: Option<i64>,
    #[prost(string, optional, tag = "2")]
    dim_param: Option<String>,
}

const FLOAT: i32 = 1;
const INT64: i32 = 7;
const ATTR_FLOAT: i32 = 1;
const ATTR_INT: i32 = 2;
const ATTR_INTS: i32 = 7;

/// Builds the graph node by node with fresh value names.
struct Graph {
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
    next: usize,
}

impl Graph {
    fn fresh(&mut self, hint: &str) -> String {
        self.next += 1;
        format!("{hint}_{}", self.next)
    }

    fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        let out = self.fresh(&op.to_lowercase());
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: out.clone(),
            op_type: op.into(),
            attribute: attrs,
        });
        out
    }

    fn float_init(&mut self, name: &str, t: &Tensor) -> candle_core::Result<String> {
        let dims = t.dims().iter().map(|&d| d as i64).collect();
        let data: Vec<f32> = t.flatten_all()?.to_vec1()?;
        self.inits.push(TensorProto {
            dims,
            data_type: FLOAT,
            float_data: data,
            int64_data: vec![],
            name: name.into(),
        });
        Ok(name.into())
    }

    fn scalar(&mut self, name: &str, v: f32) -> String {
        self.inits.push(TensorProto {
            dims: vec![],
            data_type: FLOAT,
            float_data: vec![v],
            int64_data: vec![],
            name: name.into(),
        });
        name.into()
    }

    fn ints(&mut self, name: &str, v: &[i64]) -> String {
        self.inits.push(TensorProto {
            dims: vec![v.len() as i64],
            data_type: INT64,
            float_data: vec![],
            int64_data: v.to_vec(),
            name: name.into(),
        });
        name.into()
    }

    fn linear(&mut self, x: &str, name: &str, w: &Tensor, b: &Tensor) -> candle_core::Result<String> {
        let wn = self.float_init(&format!("{name}.w"), w)?;
        let bn = self.float_init(&format!("{name}.b"), b)?;
        let m = self.node("MatMul", &[x, &wn], vec![]);
        Ok(self.node("Add", &[&m, &bn], vec![]))
    }
}

fn attr_int(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        i,
        r#type: ATTR_INT,
        ..Default::default()
    }
}
fn attr_float(name: &str, f: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        f,
        r#type: ATTR_FLOAT,
        ..Default::default()
    }
}
fn attr_ints(name: &str, ints: Vec<i64>) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        ints,
        r#type: ATTR_INTS,
        ..Default::default()
    }
}

fn value(name: &str, cols: i64) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TypeTensor {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        Dimension {
                            dim_value: None,
                            dim_param: Some("batch".into()),
                        },
                        Dimension {
                            dim_value: Some(cols),
                            dim_param: None,
                        },
                    ],
                }),
            }),
        }),
    }
}

/// The actor as an ONNX model (bytes).
pub fn actor_model(actor: &Actor) -> candle_core::Result<Vec<u8>> {
    let mut g = Graph {
        nodes: vec![],
        inits: vec![],
        next: 0,
    };
    let p = actor.export_parts();
    // Vector MLP.
    let v = g.linear("vector", "mlp1", p.mlp1.0, p.mlp1.1)?;
    let v = g.node("Relu", &[&v], vec![]);
    let v = g.linear(&v, "mlp2", p.mlp2.0, p.mlp2.1)?;
    let v = g.node("Relu", &[&v], vec![]);
    // CNN as ONNX convolutions over the grids as NCHW images: each layer's
    // weight `[channels·k·k, filters]` (rows channel, kernel row, kernel
    // column) is the transposed `[filters, channels, k, k]` of `Conv`, and
    // the last layer's 1×1 output flattens to the features.
    let image = g.ints(
        "grids.image_shape",
        &[-1, GRID_CHANNELS as i64, GRID_SIZE as i64, GRID_SIZE as i64],
    );
    let mut x = g.node("Reshape", &["grids", &image], vec![]);
    for (k, c) in p.convs.iter().enumerate() {
        let (side, channels) = (c.geometry.kernel, c.geometry.channels);
        let w = c.w.t()?.contiguous()?.reshape((c.filters, channels, side, side))?;
        let wn = g.float_init(&format!("conv{k}.w"), &w)?;
        let bn = g.float_init(&format!("conv{k}.b"), &c.b.flatten_all()?)?;
        let y = g.node(
            "Conv",
            &[&x, &wn, &bn],
            vec![
                attr_ints("kernel_shape", vec![side as i64; 2]),
                attr_ints("strides", vec![c.geometry.stride as i64; 2]),
            ],
        );
        x = g.node("Relu", &[&y], vec![]);
    }
    let features: usize = p.convs.last().map_or(0, |c| c.filters * c.geometry.positions());
    let flat = g.ints("cnn.flat_shape", &[-1, features as i64]);
    let x = g.node("Reshape", &[&x, &flat], vec![]);
    let feats = g.node("Concat", &[&v, &x], vec![attr_int("axis", 1)]);
    // GRU, gate order r, z, n.
    let h = 128i64;
    let gi = g.linear(&feats, "gru.i", p.gru.0, p.gru.2)?;
    let gh = g.linear("hidden", "gru.h", p.gru.1, p.gru.3)?;
    let split = g.ints("gru.split", &[h, h, h]);
    let (gi_r, gi_z, gi_n) = split3(&mut g, &gi, &split);
    let (gh_r, gh_z, gh_n) = split3(&mut g, &gh, &split);
    let r = g.node("Add", &[&gi_r, &gh_r], vec![]);
    let r = g.node("Sigmoid", &[&r], vec![]);
    let z = g.node("Add", &[&gi_z, &gh_z], vec![]);
    let z = g.node("Sigmoid", &[&z], vec![]);
    let rn = g.node("Mul", &[&r, &gh_n], vec![]);
    let n = g.node("Add", &[&gi_n, &rn], vec![]);
    let n = g.node("Tanh", &[&n], vec![]);
    let d = g.node("Sub", &["hidden", n.as_str()], vec![]);
    let zd = g.node("Mul", &[&z, &d], vec![]);
    let h_next = g.node("Add", &[&n, &zd], vec![]);
    let hidden_out = g.node("Identity", &[&h_next], vec![]);
    rename_last(&mut g, &hidden_out, "hidden_out");
    let gs = g.float_init("norm.g", p.norm.0)?;
    let gb = g.float_init("norm.b", p.norm.1)?;
    let f = g.node(
        "LayerNormalization",
        &[&h_next, &gs, &gb],
        vec![attr_int("axis", -1), attr_float("epsilon", 1e-5)],
    );
    // Heads.
    let head = |g: &mut Graph, name: &str, parts: &[(&Tensor, &Tensor); 3]| -> candle_core::Result<String> {
        let a = g.linear(&f, &format!("{name}.l1"), parts[0].0, parts[0].1)?;
        let a = g.node("Relu", &[&a], vec![]);
        let a = g.linear(&a, &format!("{name}.l2"), parts[1].0, parts[1].1)?;
        let a = g.node("Relu", &[&a], vec![]);
        g.linear(&a, &format!("{name}.out"), parts[2].0, parts[2].1)
    };
    let mean = head(&mut g, "mean", &p.mean)?;
    let mean = g.node("Identity", &[&mean], vec![]);
    rename_last(&mut g, &mean, "mean");
    let raw = head(&mut g, "std", &p.std)?;
    let unit = g.node("Sigmoid", &[&raw], vec![]);
    let span = g.scalar("std_span", (STD_MAX - STD_MIN) as f32);
    let lo = g.scalar("std_min", STD_MIN as f32);
    let scaled = g.node("Mul", &[&unit, &span], vec![]);
    let std = g.node("Add", &[&scaled, &lo], vec![]);
    rename_last(&mut g, &std, "std");
    let model = ModelProto {
        ir_version: 8,
        producer_name: "towline".into(),
        graph: Some(GraphProto {
            node: g.nodes,
            name: "towline_actor".into(),
            initializer: g.inits,
            input: vec![value("vector", 10), value("grids", 3 * 57 * 57), value("hidden", h)],
            output: vec![value("mean", 3), value("std", 3), value("hidden_out", h)],
        }),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: 17,
        }],
        metadata_props: vec![StringStringEntryProto {
            key: ActionDistribution::METADATA_KEY.into(),
            value: actor.distribution.name().into(),
        }],
    };
    Ok(model.encode_to_vec())
}

fn split3(g: &mut Graph, x: &str, split: &str) -> (String, String, String) {
    let names = [g.fresh("split"), g.fresh("split"), g.fresh("split")];
    g.nodes.push(NodeProto {
        input: vec![x.into(), split.into()],
        output: names.to_vec(),
        name: names[0].clone(),
        op_type: "Split".into(),
        attribute: vec![attr_int("axis", 1)],
    });
    let [a, b, c] = names;
    (a, b, c)
}

/// Gives the output of the last node the graph-output name `name`.
fn rename_last(g: &mut Graph, old: &str, name: &str) {
    if let Some(n) = g.nodes.iter_mut().rev().find(|n| n.output.iter().any(|o| o == old)) {
        for o in &mut n.output {
            if o == old {
                *o = name.into();
            }
        }
    }
}

/// Writes the actor's ONNX model to `path` atomically.
pub fn export_actor(actor: &Actor, path: &Path) -> Result<(), String> {
    let bytes = actor_model(actor).map_err(|e| e.to_string())?;
    let tmp = path.with_extension("onnx.tmp");
    std::fs::write(&tmp, bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
}
