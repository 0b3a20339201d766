//! Writing the paper's networks as ONNX from weight matrices: for the training pipeline's export
//! and for test fixtures. The protobuf types are tract-onnx's own (prost), so what we write is
//! by construction what tract reads; onnxruntime checks it independently in the tests.
//!
//! Layers are PyTorch's `nn.Linear` (weight `[out, in]`, `y = x W^T + b`) as ONNX `Gemm` with
//! `transB = 1`, ELU activations between layers (SPEC 4), opset 13.

use prost::Message;
use rand::Rng;
use tract_onnx::pb;

/// ONNX opset the writer targets.
pub const OPSET: i64 = 13;

/// One `nn.Linear`.
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// Row-major `[outputs, inputs]`.
    pub weight: Vec<f32>,
    /// Bias, `[outputs]`.
    pub bias: Vec<f32>,
}

/// A multilayer perceptron with ELU (alpha 1) after every layer but the last.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    /// The layers, input first.
    pub layers: Vec<Dense>,
}

impl Mlp {
    /// Layer sizes `[in, hidden..., out]`, weights uniform in +-1/sqrt(in) (PyTorch's default range).
    pub fn random(sizes: &[usize], rng: &mut impl Rng) -> Mlp {
        let layers = sizes
            .windows(2)
            .map(|w| {
                let bound = 1.0 / (w[0] as f32).sqrt();
                Dense {
                    inputs: w[0],
                    outputs: w[1],
                    weight: (0..w[0] * w[1]).map(|_| rng.random_range(-bound..bound)).collect(),
                    bias: (0..w[1]).map(|_| rng.random_range(-bound..bound)).collect(),
                }
            })
            .collect();
        Mlp { layers }
    }

    /// Width of the first layer's input (0 without layers).
    pub fn input_size(&self) -> usize {
        self.layers.first().map_or(0, |l| l.inputs)
    }

    /// Width of the last layer's output (0 without layers).
    pub fn output_size(&self) -> usize {
        self.layers.last().map_or(0, |l| l.outputs)
    }

    /// The network's output, computed directly (the reference for the exported graphs).
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut h = x.to_vec();
        for (k, layer) in self.layers.iter().enumerate() {
            let mut y = layer.bias.clone();
            for (o, out) in y.iter_mut().enumerate() {
                let row = &layer.weight[o * layer.inputs..(o + 1) * layer.inputs];
                *out += row.iter().zip(&h).map(|(w, v)| w * v).sum::<f32>();
            }
            if k + 1 < self.layers.len() {
                for v in &mut y {
                    *v = elu(*v);
                }
            }
            h = y;
        }
        h
    }
}

/// The ELU activation with alpha 1: `x` for positive `x`, `exp(x) - 1` otherwise.
pub fn elu(x: f32) -> f32 {
    if x > 0.0 { x } else { x.exp_m1() }
}

fn tensor_type(size: usize) -> pb::TypeProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    let dims = [1, size as i64].map(|d| Dimension { value: Some(Value::DimValue(d)), ..Default::default() });
    pb::TypeProto {
        value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
            elem_type: pb::tensor_proto::DataType::Float as i32,
            shape: Some(pb::TensorShapeProto { dim: dims.to_vec() }),
        })),
        ..Default::default()
    }
}

fn attribute_int(name: &str, value: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: value,
        ..Default::default()
    }
}

fn attribute_float(name: &str, value: f32) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Float as i32,
        f: value,
        ..Default::default()
    }
}

/// Builds one graph out of MLPs and a few tensor ops.
#[derive(Default)]
pub struct GraphBuilder {
    nodes: Vec<pb::NodeProto>,
    initializers: Vec<pb::TensorProto>,
    inputs: Vec<pb::ValueInfoProto>,
    outputs: Vec<pb::ValueInfoProto>,
    counter: usize,
}

impl GraphBuilder {
    /// An empty graph.
    pub fn new() -> GraphBuilder {
        GraphBuilder::default()
    }

    fn fresh(&mut self, stem: &str) -> String {
        self.counter += 1;
        format!("{stem}_{}", self.counter)
    }

    fn node(&mut self, op: &str, inputs: &[&str], attributes: Vec<pb::AttributeProto>) -> String {
        let output = self.fresh(&op.to_lowercase());
        self.nodes.push(pb::NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            name: output.clone(),
            op_type: op.into(),
            attribute: attributes,
            ..Default::default()
        });
        output
    }

    fn float_initializer(&mut self, stem: &str, dims: Vec<i64>, data: Vec<f32>) -> String {
        let name = self.fresh(stem);
        self.initializers.push(pb::TensorProto {
            name: name.clone(),
            dims,
            data_type: pb::tensor_proto::DataType::Float as i32,
            float_data: data,
            ..Default::default()
        });
        name
    }

    fn int_initializer(&mut self, stem: &str, data: Vec<i64>) -> String {
        let name = self.fresh(stem);
        self.initializers.push(pb::TensorProto {
            name: name.clone(),
            dims: vec![data.len() as i64],
            data_type: pb::tensor_proto::DataType::Int64 as i32,
            int64_data: data,
            ..Default::default()
        });
        name
    }

    /// A `[1, size]` float input.
    pub fn input(&mut self, name: &str, size: usize) -> String {
        self.inputs.push(pb::ValueInfoProto {
            name: name.into(),
            r#type: Some(tensor_type(size)),
            ..Default::default()
        });
        name.to_string()
    }

    /// Marks `value` as the graph output `name` (`[1, size]`).
    pub fn output(&mut self, value: &str, name: &str, size: usize) {
        self.nodes.push(pb::NodeProto {
            input: vec![value.into()],
            output: vec![name.into()],
            name: format!("{name}_identity"),
            op_type: "Identity".into(),
            ..Default::default()
        });
        self.outputs.push(pb::ValueInfoProto {
            name: name.into(),
            r#type: Some(tensor_type(size)),
            ..Default::default()
        });
    }

    /// Appends `mlp` as `Gemm` nodes (with `Elu` between layers) on the value `input`; returns the
    /// output value's name.
    pub fn mlp(&mut self, input: &str, mlp: &Mlp) -> String {
        let mut h = input.to_string();
        for (k, layer) in mlp.layers.iter().enumerate() {
            let w =
                self.float_initializer("weight", vec![layer.outputs as i64, layer.inputs as i64], layer.weight.clone());
            let b = self.float_initializer("bias", vec![layer.outputs as i64], layer.bias.clone());
            h = self.node("Gemm", &[&h, &w, &b], vec![attribute_int("transB", 1)]);
            if k + 1 < mlp.layers.len() {
                h = self.node("Elu", &[&h], vec![attribute_float("alpha", 1.0)]);
            }
        }
        h
    }

    /// Columns `start..end` of a `[1, n]` value.
    pub fn slice(&mut self, input: &str, start: usize, end: usize) -> String {
        let starts = self.int_initializer("starts", vec![start as i64]);
        let ends = self.int_initializer("ends", vec![end as i64]);
        let axes = self.int_initializer("axes", vec![1]);
        self.node("Slice", &[input, &starts, &ends, &axes], vec![])
    }

    /// Concatenates `[1, n]` values along the columns; returns the result's name.
    pub fn concat(&mut self, inputs: &[&str]) -> String {
        self.node("Concat", inputs, vec![attribute_int("axis", 1)])
    }

    /// `x / max(|x|_2, eps)` along the columns (PyTorch's `F.normalize`).
    pub fn l2_normalize(&mut self, input: &str) -> String {
        let norm = self.node("ReduceL2", &[input], vec![attribute_int("keepdims", 1), axes_attribute(&[1])]);
        let eps = self.float_initializer("eps", vec![], vec![1e-12]);
        let floor = self.node("Max", &[&norm, &eps], vec![]);
        self.node("Div", &[input, &floor], vec![])
    }

    /// The serialized model.
    pub fn finish(self, doc: &str) -> Vec<u8> {
        let model = pb::ModelProto {
            ir_version: 8,
            producer_name: "fame".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            doc_string: doc.into(),
            opset_import: vec![pb::OperatorSetIdProto { domain: String::new(), version: OPSET }],
            graph: Some(pb::GraphProto {
                name: "fame".into(),
                node: self.nodes,
                initializer: self.initializers,
                input: self.inputs,
                output: self.outputs,
                ..Default::default()
            }),
            ..Default::default()
        };
        model.encode_to_vec()
    }
}

fn axes_attribute(axes: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: "axes".into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: axes.to_vec(),
        ..Default::default()
    }
}

/// A single MLP as a graph `input_name [1, in] -> output_name [1, out]`.
pub fn mlp_graph(mlp: &Mlp, input_name: &str, output_name: &str, doc: &str) -> Vec<u8> {
    let mut g = GraphBuilder::new();
    let x = g.input(input_name, mlp.input_size());
    let y = g.mlp(&x, mlp);
    g.output(&y, output_name, mlp.output_size());
    g.finish(doc)
}

/// Where the newest step sits in a flattened history.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HistoryOrder {
    /// The newest step first, the oldest last.
    NewestFirst,
    /// The oldest step first, the newest last (legged_gym's order).
    NewestLast,
}

/// The HIM actor as one graph (SPEC 4): `obs` is the flattened history of `history` steps of
/// `step_size` numbers; the estimator maps all of it to `him` = [base velocity (3), latent],
/// the latent L2-normalised as HIMLoco does; the policy head maps [newest step, him] to
/// `actions`. Outputs: `actions` and `him`.
pub fn him_actor_graph(
    estimator: &Mlp,
    head: &Mlp,
    step_size: usize,
    history: usize,
    order: HistoryOrder,
    doc: &str,
) -> Vec<u8> {
    let mut g = GraphBuilder::new();
    let obs = g.input("obs", step_size * history);
    let raw = g.mlp(&obs, estimator);
    let him_size = estimator.output_size();
    let velocity = g.slice(&raw, 0, 3);
    let latent = g.slice(&raw, 3, him_size);
    let latent = g.l2_normalize(&latent);
    let him = g.concat(&[&velocity, &latent]);
    let newest = match order {
        HistoryOrder::NewestFirst => g.slice(&obs, 0, step_size),
        HistoryOrder::NewestLast => g.slice(&obs, step_size * (history - 1), step_size * history),
    };
    let head_input = g.concat(&[&newest, &him]);
    let actions = g.mlp(&head_input, head);
    g.output(&actions, "actions", head.output_size());
    g.output(&him, "him", him_size);
    g.finish(doc)
}

/// The HIM actor computed directly (the reference for [`him_actor_graph`]): (actions, him).
pub fn him_actor_forward(
    estimator: &Mlp,
    head: &Mlp,
    step_size: usize,
    history: usize,
    order: HistoryOrder,
    obs: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let mut him = estimator.forward(obs);
    let norm = him[3..].iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    for v in &mut him[3..] {
        *v /= norm;
    }
    let newest = match order {
        HistoryOrder::NewestFirst => &obs[..step_size],
        HistoryOrder::NewestLast => &obs[step_size * (history - 1)..],
    };
    let input: Vec<f32> = newest.iter().chain(&him).copied().collect();
    (head.forward(&input), him)
}
