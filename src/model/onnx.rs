//! TrailNet as an ONNX file, written from plain weights with `tract_onnx::pb` (prost), plus a
//! pure-Rust reference forward pass to check any exporter against, the seeded untrained model
//! and its golden input/output pair.
//!
//! This file only uses tract's protobuf types, never its inference engine (see `runtime`).

use std::path::Path;

use prost::Message;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use tract_onnx::pb;

use super::arch::{Arch, ArchWeights, Head, Layer, LayerParams};
use super::contract::{sha256_hex, ModelContract, Provenance};
use super::{ModelError, INPUT_LEN, INPUT_SIDE};

/// Output maps of every convolution.
pub const CONV_MAPS: usize = 32;
/// Kernel side of every convolution.
pub const CONV_K: usize = 4;
/// Hidden units of the dense layer.
pub const HIDDEN: usize = 200;
/// Flattened features after the fourth pool: 32 x 3 x 3.
pub const FLAT: usize = CONV_MAPS * 3 * 3;
/// ONNX opset written.
pub const OPSET: i64 = 13;

/// The hidden layers' activation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Activation {
    /// The paper's baseline.
    Tanh,
    /// ReLU.
    Relu,
    /// Leaky ReLU with the given negative slope (the paper's best: 0.05).
    Leaky {
        /// Negative slope.
        alpha: f32,
    },
}

impl Activation {
    /// Applies the activation to one value.
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Tanh => x.tanh(),
            Activation::Relu => x.max(0.0),
            Activation::Leaky { alpha } => {
                if x >= 0.0 {
                    x
                } else {
                    alpha * x
                }
            }
        }
    }

    /// Short name used in architecture strings.
    pub fn label(self) -> String {
        match self {
            Activation::Tanh => "tanh".into(),
            Activation::Relu => "relu".into(),
            Activation::Leaky { alpha } => format!("leaky{alpha}"),
        }
    }
}

/// TrailNet's parameters as plain vectors in PyTorch layouts: conv weights OIHW
/// (`[32, c_in, 4, 4]`), conv biases `[32]`, dense weights `[out, in]` (the dense-1 input is the
/// NCHW flatten of 32x3x3, i.e. CHW order), dense biases `[out]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrailNetWeights {
    /// Hidden activation (the head is always tanh).
    pub activation: Activation,
    /// Conv weights, OIHW; `conv_weight[0]` is `[32, 3, 4, 4]`, the others `[32, 32, 4, 4]`.
    pub conv_weight: [Vec<f32>; 4],
    /// Conv biases, `[32]` each.
    pub conv_bias: [Vec<f32>; 4],
    /// Dense-1 weight `[200, 288]`.
    pub fc1_weight: Vec<f32>,
    /// Dense-1 bias `[200]`.
    pub fc1_bias: Vec<f32>,
    /// Head weight `[1, 200]`.
    pub fc2_weight: Vec<f32>,
    /// Head bias `[1]`.
    pub fc2_bias: Vec<f32>,
}

/// The input channels of conv layer `i`.
fn conv_in(i: usize) -> usize {
    if i == 0 {
        3
    } else {
        CONV_MAPS
    }
}

impl TrailNetWeights {
    /// Outputs of the head: 1 (regression, tanh) or 3 (the three-class sanity check, softmax
    /// over turn-left / straight / turn-right as the trainer orders them).
    pub fn outputs(&self) -> usize {
        if self.fc2_bias.len() == 3 {
            3
        } else {
            1
        }
    }

    /// Expected lengths of every tensor, in order, with names, for the regression head.
    fn shapes() -> Vec<(String, Vec<usize>)> {
        Self::shapes_for(1)
    }

    /// As [`TrailNetWeights::shapes`] for a head of `outputs` values.
    fn shapes_for(outputs: usize) -> Vec<(String, Vec<usize>)> {
        let mut v = Vec::new();
        for i in 0..4 {
            v.push((
                format!("conv{}.weight", i + 1),
                vec![CONV_MAPS, conv_in(i), CONV_K, CONV_K],
            ));
            v.push((format!("conv{}.bias", i + 1), vec![CONV_MAPS]));
        }
        v.push(("fc1.weight".into(), vec![HIDDEN, FLAT]));
        v.push(("fc1.bias".into(), vec![HIDDEN]));
        v.push(("fc2.weight".into(), vec![outputs, HIDDEN]));
        v.push(("fc2.bias".into(), vec![outputs]));
        v
    }

    fn tensors(&self) -> Vec<&Vec<f32>> {
        let mut v = Vec::new();
        for i in 0..4 {
            v.push(&self.conv_weight[i]);
            v.push(&self.conv_bias[i]);
        }
        v.extend([
            &self.fc1_weight,
            &self.fc1_bias,
            &self.fc2_weight,
            &self.fc2_bias,
        ]);
        v
    }

    /// Total parameter count (108,817 for TrailNet).
    pub fn param_count() -> usize {
        Self::shapes()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }

    /// Uniform init U(-range, range) from a seeded ChaCha8 stream (Giusti: range 0.05), tensors
    /// drawn in the order conv1.weight, conv1.bias, ..., fc2.bias.
    pub fn seeded_uniform(activation: Activation, seed: u64, range: f32) -> Self {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut draw =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.gen_range(-range..=range)).collect() };
        let size = |i: usize| CONV_MAPS * conv_in(i) * CONV_K * CONV_K;
        let mut conv_weight: [Vec<f32>; 4] = Default::default();
        let mut conv_bias: [Vec<f32>; 4] = Default::default();
        for i in 0..4 {
            conv_weight[i] = draw(size(i));
            conv_bias[i] = draw(CONV_MAPS);
        }
        let fc1_weight = draw(HIDDEN * FLAT);
        let fc1_bias = draw(HIDDEN);
        let fc2_weight = draw(HIDDEN);
        let fc2_bias = draw(1);
        Self {
            activation,
            conv_weight,
            conv_bias,
            fc1_weight,
            fc1_bias,
            fc2_weight,
            fc2_bias,
        }
    }

    /// Checks every tensor's length and that all values are finite.
    pub fn validate(&self) -> Result<(), ModelError> {
        if let Activation::Leaky { alpha } = self.activation {
            if !alpha.is_finite() {
                return Err(ModelError::BadWeights(format!(
                    "leaky alpha {alpha} is not finite"
                )));
            }
        }
        for ((name, shape), t) in Self::shapes_for(self.outputs()).iter().zip(self.tensors()) {
            let want: usize = shape.iter().product();
            if t.len() != want {
                return Err(ModelError::BadWeights(format!(
                    "{name} has {} values, shape {shape:?} needs {want}",
                    t.len()
                )));
            }
            if let Some(i) = t.iter().position(|v| !v.is_finite()) {
                return Err(ModelError::BadWeights(format!("{name}[{i}] is not finite")));
            }
        }
        Ok(())
    }

    /// The network's output for one NCHW input (pre-tanh value and tanh), computed naively in
    /// f64-free plain Rust: the reference any exporter or runtime is checked against.
    pub fn forward_reference(&self, input: &[f32]) -> Result<f32, ModelError> {
        self.validate()?;
        if self.outputs() != 1 {
            return Err(ModelError::BadWeights(
                "the reference forward pass is for the regression head".into(),
            ));
        }
        if input.len() != INPUT_LEN {
            return Err(ModelError::BadInput(format!(
                "need {INPUT_LEN} values, got {}",
                input.len()
            )));
        }
        let act = self.activation;
        let mut x = input.to_vec();
        let (mut c, mut side) = (3usize, INPUT_SIDE);
        for i in 0..4 {
            let o = side - CONV_K + 1;
            let w = &self.conv_weight[i];
            let mut y = vec![0.0f32; CONV_MAPS * o * o];
            for m in 0..CONV_MAPS {
                for oy in 0..o {
                    for ox in 0..o {
                        let mut s = self.conv_bias[i][m];
                        for ci in 0..c {
                            for ky in 0..CONV_K {
                                for kx in 0..CONV_K {
                                    s += w[((m * c + ci) * CONV_K + ky) * CONV_K + kx]
                                        * x[(ci * side + oy + ky) * side + ox + kx];
                                }
                            }
                        }
                        y[(m * o + oy) * o + ox] = act.apply(s);
                    }
                }
            }
            let p = o / 2;
            let mut z = vec![0.0f32; CONV_MAPS * p * p];
            for m in 0..CONV_MAPS {
                for py in 0..p {
                    for px in 0..p {
                        let at = |dy: usize, dx: usize| y[(m * o + 2 * py + dy) * o + 2 * px + dx];
                        z[(m * p + py) * p + px] =
                            at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
                    }
                }
            }
            x = z;
            c = CONV_MAPS;
            side = p;
        }
        let h: Vec<f32> = (0..HIDDEN)
            .map(|j| {
                let row = &self.fc1_weight[j * FLAT..(j + 1) * FLAT];
                act.apply(
                    row.iter()
                        .zip(&x)
                        .fold(self.fc1_bias[j], |s, (a, b)| s + a * b),
                )
            })
            .collect();
        let out = self
            .fc2_weight
            .iter()
            .zip(&h)
            .fold(self.fc2_bias[0], |s, (a, b)| s + a * b);
        Ok(out.tanh())
    }
}

impl TrailNetWeights {
    /// The same network as [`ArchWeights`] for [`Arch::trailnet`] without dropout: four
    /// [`LayerParams::Conv`], one [`LayerParams::Dense`], then the head. For an arch with a
    /// dropout layer, insert a [`LayerParams::None`] at its index (5).
    pub fn to_arch_weights(&self) -> ArchWeights {
        let mut layers: Vec<LayerParams> = (0..4)
            .map(|i| LayerParams::Conv {
                weight: self.conv_weight[i].clone(),
                bias: self.conv_bias[i].clone(),
            })
            .collect();
        layers.push(LayerParams::Dense {
            weight: self.fc1_weight.clone(),
            bias: self.fc1_bias.clone(),
        });
        ArchWeights {
            layers,
            head_weight: self.fc2_weight.clone(),
            head_bias: self.fc2_bias.clone(),
        }
    }

    /// The TrailNet weights of `w` for `arch`, when `arch` is TrailNet as [`trailnet_model`]
    /// writes it: 101x101 input, four 4x4/32 stride-1 unpadded convolutions with a 2x2 pool
    /// (batch norm allowed: it is folded), dense 200, optional dropout, all with one
    /// activation, and a head of 1 (tanh) or 3 (softmax) outputs. Anything else is
    /// [`ModelError::BadArch`].
    pub fn from_arch(arch: &Arch, w: &ArchWeights) -> Result<Self, ModelError> {
        super::arch_onnx::check_weights(arch, w)?;
        let not = |why: &str| {
            Err(ModelError::BadArch(format!(
                "{} is not TrailNet as trailnet_model writes it: {why}",
                arch.name
            )))
        };
        if arch.input.width != INPUT_SIDE || arch.input.height != INPUT_SIDE {
            return not("the input is not 101x101");
        }
        let act = match arch.layers.first() {
            Some(Layer::Conv { act, .. }) => *act,
            _ => return not("the first layer is not a convolution"),
        };
        let conv_ok = |l: &Layer| match *l {
            Layer::Conv {
                k,
                maps,
                stride,
                pad,
                pool,
                act: a,
                ..
            } => k == CONV_K && maps == CONV_MAPS && stride == 1 && pad == 0 && pool && a == act,
            _ => false,
        };
        let body_ok = arch.layers.len() >= 5
            && arch.layers.len() <= 6
            && arch.layers[..4].iter().all(conv_ok)
            && matches!(arch.layers[4], Layer::Dense { units: HIDDEN, act: a } if a == act)
            && arch.layers[5..]
                .iter()
                .all(|l| matches!(l, Layer::Dropout { .. }));
        if !body_ok {
            return not("the layers differ");
        }
        let outputs = arch.head.outputs();
        let softmax = !matches!(arch.head, Head::Regression { .. });
        if !((outputs == 1 && !softmax) || (outputs == 3 && softmax)) {
            return not("the head is neither 1 output through tanh nor 3 through softmax");
        }
        let mut conv_weight: [Vec<f32>; 4] = Default::default();
        let mut conv_bias: [Vec<f32>; 4] = Default::default();
        let (mut fc1_weight, mut fc1_bias) = (Vec::new(), Vec::new());
        for (i, p) in w.layers.iter().enumerate().take(5) {
            match (i, p) {
                (0..=3, LayerParams::Conv { weight, bias }) => {
                    conv_weight[i] = weight.clone();
                    conv_bias[i] = bias.clone();
                }
                (4, LayerParams::Dense { weight, bias }) => {
                    fc1_weight = weight.clone();
                    fc1_bias = bias.clone();
                }
                _ => return not("the parameters do not follow the layers"),
            }
        }
        let t = Self {
            activation: act,
            conv_weight,
            conv_bias,
            fc1_weight,
            fc1_bias,
            fc2_weight: w.head_weight.clone(),
            fc2_bias: w.head_bias.clone(),
        };
        t.validate()?;
        Ok(t)
    }
}

pub(crate) fn attr_ints(name: &str, v: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

pub(crate) fn attr_int(name: &str, v: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

pub(crate) fn attr_float(name: &str, v: f32) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Float as i32,
        f: v,
        ..Default::default()
    }
}

pub(crate) fn node(
    op: &str,
    name: &str,
    inputs: &[&str],
    output: &str,
    attribute: Vec<pb::AttributeProto>,
) -> pb::NodeProto {
    pb::NodeProto {
        op_type: op.into(),
        name: name.into(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        attribute,
        ..Default::default()
    }
}

#[cfg(test)]
pub(crate) fn tests_value_info(name: &str, shape: &[i64]) -> pb::ValueInfoProto {
    value_info(name, shape)
}

pub(crate) fn value_info(name: &str, shape: &[i64]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{dimension::Value, Dimension};
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(pb::TensorShapeProto {
                    dim: shape
                        .iter()
                        .map(|&d| Dimension {
                            value: Some(Value::DimValue(d)),
                            ..Default::default()
                        })
                        .collect(),
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

pub(crate) fn initializer(name: &str, shape: &[usize], data: &[f32]) -> pb::TensorProto {
    pb::TensorProto {
        name: name.into(),
        dims: shape.iter().map(|&d| d as i64).collect(),
        data_type: pb::tensor_proto::DataType::Float as i32,
        raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

/// The node of one hidden activation: `Tanh`, `Relu` or `LeakyRelu` (with its alpha).
pub(crate) fn activation_node(
    act: Activation,
    name: &str,
    input: &str,
    output: &str,
) -> pb::NodeProto {
    match act {
        Activation::Tanh => node("Tanh", name, &[input], output, vec![]),
        Activation::Relu => node("Relu", name, &[input], output, vec![]),
        Activation::Leaky { alpha } => node(
            "LeakyRelu",
            name,
            &[input],
            output,
            vec![attr_float("alpha", alpha)],
        ),
    }
}

/// A whole model around one graph: IR 8, default-domain opset [`OPSET`], one f32 input
/// [`INPUT_NAME`] and one f32 output [`OUTPUT_NAME`] of the given shapes.
pub(crate) fn model_proto(
    graph_name: String,
    nodes: Vec<pb::NodeProto>,
    initializers: Vec<pb::TensorProto>,
    input_shape: &[i64],
    output_shape: &[i64],
) -> pb::ModelProto {
    pb::ModelProto {
        ir_version: 8,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "tello-yaw".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        graph: Some(pb::GraphProto {
            name: graph_name,
            node: nodes,
            initializer: initializers,
            input: vec![value_info(INPUT_NAME, input_shape)],
            output: vec![value_info(OUTPUT_NAME, output_shape)],
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// The name of the graph's input and output.
pub const INPUT_NAME: &str = "input";
/// See [`INPUT_NAME`].
pub const OUTPUT_NAME: &str = "output";

/// Builds the ONNX model: input 1x3x101x101 -> 4 x [Conv 4x4/32 -> act -> MaxPool 2x2/2] ->
/// Flatten -> Gemm 288->200 -> act -> Gemm 200->1 -> Tanh -> output 1x1. Opset 13, weights as
/// raw little-endian initializers, no external data.
pub fn trailnet_model(w: &TrailNetWeights) -> Result<pb::ModelProto, ModelError> {
    w.validate()?;
    let mut nodes = Vec::new();
    let act_node = |nodes: &mut Vec<pb::NodeProto>, name: &str, input: &str, output: &str| {
        nodes.push(activation_node(w.activation, name, input, output));
    };
    let mut x = INPUT_NAME.to_string();
    for i in 1..=4 {
        let (wn, bn) = (format!("conv{i}.weight"), format!("conv{i}.bias"));
        let (c, a, p) = (format!("conv{i}"), format!("act{i}"), format!("pool{i}"));
        nodes.push(node(
            "Conv",
            &c,
            &[&x, &wn, &bn],
            &c,
            vec![
                attr_ints("kernel_shape", &[4, 4]),
                attr_ints("strides", &[1, 1]),
                attr_ints("pads", &[0, 0, 0, 0]),
                attr_ints("dilations", &[1, 1]),
                attr_int("group", 1),
            ],
        ));
        act_node(&mut nodes, &a, &c, &a);
        nodes.push(node(
            "MaxPool",
            &p,
            &[&a],
            &p,
            vec![
                attr_ints("kernel_shape", &[2, 2]),
                attr_ints("strides", &[2, 2]),
            ],
        ));
        x = p;
    }
    nodes.push(node(
        "Flatten",
        "flatten",
        &[&x],
        "flatten",
        vec![attr_int("axis", 1)],
    ));
    nodes.push(node(
        "Gemm",
        "fc1",
        &["flatten", "fc1.weight", "fc1.bias"],
        "fc1",
        vec![attr_int("transB", 1)],
    ));
    act_node(&mut nodes, "act5", "fc1", "act5");
    nodes.push(node(
        "Gemm",
        "fc2",
        &["act5", "fc2.weight", "fc2.bias"],
        "fc2",
        vec![attr_int("transB", 1)],
    ));
    let outputs = w.outputs();
    if outputs == 3 {
        nodes.push(node(
            "Softmax",
            "head",
            &["fc2"],
            OUTPUT_NAME,
            vec![attr_int("axis", 1)],
        ));
    } else {
        nodes.push(node("Tanh", "head", &["fc2"], OUTPUT_NAME, vec![]));
    }
    let initializers = TrailNetWeights::shapes_for(outputs)
        .iter()
        .zip(w.tensors())
        .map(|((name, shape), data)| initializer(name, shape, data))
        .collect();
    Ok(model_proto(
        format!("trailnet-{}", w.activation.label()),
        nodes,
        initializers,
        &[1, 3, 101, 101],
        &[1, outputs as i64],
    ))
}

/// The ONNX bytes of [`trailnet_model`].
pub fn trailnet_onnx_bytes(w: &TrailNetWeights) -> Result<Vec<u8>, ModelError> {
    Ok(trailnet_model(w)?.encode_to_vec())
}

/// What an ONNX file declares, as far as the contract cares.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraphSummary {
    /// Name of the first real input (not an initializer).
    pub input_name: String,
    /// Its shape (-1 for a symbolic or missing dimension).
    pub input_shape: Vec<i64>,
    /// Name of the first output.
    pub output_name: String,
    /// Its shape.
    pub output_shape: Vec<i64>,
    /// Number of nodes.
    pub nodes: usize,
    /// Default-domain opset.
    pub opset: Option<i64>,
    /// Number of f32 parameters in initializers.
    pub parameters: usize,
}

fn vi_shape(v: &pb::ValueInfoProto) -> Vec<i64> {
    use pb::tensor_shape_proto::dimension::Value;
    match &v.r#type {
        Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(t)),
            ..
        }) => t
            .shape
            .as_ref()
            .map(|s| {
                s.dim
                    .iter()
                    .map(|d| match d.value {
                        Some(Value::DimValue(v)) => v,
                        _ => -1,
                    })
                    .collect()
            })
            .unwrap_or_default(),
        _ => Vec::new(),
    }
}

/// Decodes an ONNX file far enough to check it is one and to read its declared shapes.
pub fn inspect(bytes: &[u8]) -> Result<GraphSummary, String> {
    let model =
        pb::ModelProto::decode(bytes).map_err(|e| format!("protobuf decode failed: {e}"))?;
    if model.ir_version <= 0 {
        return Err("no ir_version (not an ONNX ModelProto)".into());
    }
    let graph = model.graph.as_ref().ok_or("no graph in the model")?;
    if graph.node.is_empty() {
        return Err("the graph has no nodes".into());
    }
    if graph
        .initializer
        .iter()
        .any(|t| !t.external_data.is_empty() || t.data_location == Some(1))
    {
        return Err("weights stored as external data are not supported: export without it".into());
    }
    let inits: std::collections::HashSet<&str> =
        graph.initializer.iter().map(|t| t.name.as_str()).collect();
    let inputs: Vec<&pb::ValueInfoProto> = graph
        .input
        .iter()
        .filter(|v| !inits.contains(v.name.as_str()))
        .collect();
    let [input] = inputs.as_slice() else {
        return Err(format!(
            "expected exactly one graph input, found {}",
            inputs.len()
        ));
    };
    let [output] = graph.output.as_slice() else {
        return Err(format!(
            "expected exactly one graph output, found {}",
            graph.output.len()
        ));
    };
    let parameters = graph
        .initializer
        .iter()
        .filter(|t| t.data_type == pb::tensor_proto::DataType::Float as i32)
        .map(|t| t.dims.iter().product::<i64>().max(0) as usize)
        .sum();
    Ok(GraphSummary {
        input_name: input.name.clone(),
        input_shape: vi_shape(input),
        output_name: output.name.clone(),
        output_shape: vi_shape(output),
        nodes: graph.node.len(),
        opset: model
            .opset_import
            .iter()
            .find(|o| o.domain.is_empty() || o.domain == "ai.onnx")
            .map(|o| o.version),
        parameters,
    })
}

/// Seed of the shipped untrained model.
pub const UNTRAINED_SEED: u64 = 20_160_101;
/// Init range of the shipped untrained model (Giusti's U(-0.05, 0.05)).
pub const UNTRAINED_RANGE: f32 = 0.05;
/// Seed of the golden input pattern.
pub const GOLDEN_INPUT_SEED: u64 = 7;

/// The untrained model's weights (tanh, seeded uniform).
pub fn untrained_weights() -> TrailNetWeights {
    TrailNetWeights::seeded_uniform(Activation::Tanh, UNTRAINED_SEED, UNTRAINED_RANGE)
}

/// The golden input: a seeded pattern in [-1, 1] (a smooth gradient plus seeded noise).
pub fn golden_input() -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(GOLDEN_INPUT_SEED);
    let mut v = Vec::with_capacity(INPUT_LEN);
    for c in 0..3 {
        for y in 0..INPUT_SIDE {
            for x in 0..INPUT_SIDE {
                let base = ((x as f32 * 0.07 + c as f32).sin() + (y as f32 * 0.05).cos()) * 0.4;
                let noise: f32 = rng.gen_range(-0.2..=0.2);
                v.push((base + noise).clamp(-1.0, 1.0));
            }
        }
    }
    v
}

/// A stored input and the output every runtime must reproduce (within 1e-5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoldenPair {
    /// How the input was made.
    pub input_description: String,
    /// 1x3x101x101 NCHW.
    pub input: Vec<f32>,
    /// The network output (after the head's tanh).
    pub output: f32,
    /// sha256 of the ONNX file it belongs to.
    pub model_sha256: String,
}

/// Everything `write_untrained` produces, in memory.
#[derive(Debug, Clone)]
pub struct UntrainedArtifacts {
    /// The ONNX bytes.
    pub onnx: Vec<u8>,
    /// The sidecar.
    pub contract: ModelContract,
    /// The golden pair.
    pub golden: GoldenPair,
}

/// Builds the untrained model, its sidecar and its golden pair (output from the reference
/// forward pass), deterministically.
pub fn untrained_artifacts() -> Result<UntrainedArtifacts, ModelError> {
    let w = untrained_weights();
    let onnx = trailnet_onnx_bytes(&w)?;
    let sha = sha256_hex(&onnx);
    let mut contract = ModelContract::paper_defaults(sha.clone());
    contract.trained = false;
    contract.architecture = Some(format!("trailnet-{}", w.activation.label()));
    contract.provenance = Provenance {
        data: Some("none".into()),
        recipe: Some(format!(
            "no training: seeded uniform init U(-{UNTRAINED_RANGE}, {UNTRAINED_RANGE}) (ChaCha8)"
        )),
        seed: Some(UNTRAINED_SEED),
        commit: None,
        created: Some("generated by tello_yaw::model::onnx::write_untrained".into()),
    };
    contract.warning = Some(
        "UNTRAINED: random weights for testing the pipeline only; the yaw output is meaningless"
            .into(),
    );
    let input = golden_input();
    let output = w.forward_reference(&input)?;
    let golden = GoldenPair {
        input_description: format!(
            "golden_input(): 0.4*(sin(0.07x + c) + cos(0.05y)) + U(-0.2, 0.2) ChaCha8 seed \
             {GOLDEN_INPUT_SEED}, clamped to [-1, 1]"
        ),
        input,
        output,
        model_sha256: sha,
    };
    Ok(UntrainedArtifacts {
        onnx,
        contract,
        golden,
    })
}

/// Writes `<dir>/yaw-untrained.onnx`, `.json` (sidecar) and `.golden.json`.
/// Regenerate the shipped files with `cargo test --release --lib model -- --ignored regenerate`.
pub fn write_untrained(dir: &Path) -> Result<UntrainedArtifacts, ModelError> {
    let a = untrained_artifacts()?;
    std::fs::create_dir_all(dir).map_err(|e| ModelError::io(dir, e))?;
    let onnx_path = dir.join("yaw-untrained.onnx");
    std::fs::write(&onnx_path, &a.onnx).map_err(|e| ModelError::io(&onnx_path, e))?;
    a.contract.write(&dir.join("yaw-untrained.json"))?;
    let golden_path = dir.join("yaw-untrained.golden.json");
    let text = serde_json::to_string(&a.golden).map_err(|e| ModelError::SidecarJson {
        path: golden_path.clone(),
        source: e,
    })?;
    std::fs::write(&golden_path, text + "\n").map_err(|e| ModelError::io(&golden_path, e))?;
    Ok(a)
}

/// Writes any weights as `<path>` plus its sidecar; for exporters (the trainer).
pub fn write_model(
    path: &Path,
    w: &TrailNetWeights,
    mut contract: ModelContract,
) -> Result<(), ModelError> {
    let bytes = trailnet_onnx_bytes(w)?;
    contract.sha256 = sha256_hex(&bytes);
    std::fs::write(path, &bytes).map_err(|e| ModelError::io(path, e))?;
    contract.write(&super::contract::sidecar_path(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn param_count_is_trailnets() {
        assert_eq!(TrailNetWeights::param_count(), 108_817);
        let w = untrained_weights();
        assert!(w.validate().is_ok());
        let bytes = trailnet_onnx_bytes(&w).unwrap();
        let s = inspect(&bytes).unwrap();
        assert_eq!(s.parameters, 108_817);
        assert_eq!(s.input_shape, vec![1, 3, 101, 101]);
        assert_eq!(s.output_shape, vec![1, 1]);
    }

    #[test]
    fn bad_weights_are_rejected() {
        let mut w = untrained_weights();
        w.fc1_bias.pop();
        assert!(matches!(
            trailnet_onnx_bytes(&w),
            Err(ModelError::BadWeights(_))
        ));
        let mut w = untrained_weights();
        w.conv_weight[2][5] = f32::NAN;
        assert!(w.validate().is_err());
    }

    #[test]
    fn inspect_rejects_garbage() {
        assert!(inspect(b"definitely not a protobuf \xff\xff\xff").is_err());
        assert!(inspect(&[]).is_err());
    }

    #[test]
    fn shipped_untrained_model_matches_regeneration() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        let a = untrained_artifacts().unwrap();
        let onnx = std::fs::read(dir.join("yaw-untrained.onnx")).unwrap();
        assert!(
            onnx == a.onnx,
            "models/yaw-untrained.onnx is stale: run the regenerate test"
        );
        let side: ModelContract =
            serde_json::from_str(&std::fs::read_to_string(dir.join("yaw-untrained.json")).unwrap())
                .unwrap();
        assert_eq!(side, a.contract);
        let golden: GoldenPair = serde_json::from_str(
            &std::fs::read_to_string(dir.join("yaw-untrained.golden.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(golden.model_sha256, a.golden.model_sha256);
        assert_eq!(golden.input, a.golden.input);
        assert!((golden.output - a.golden.output).abs() <= 1e-6);
    }

    /// `cargo test --release --lib model -- --ignored regenerate` rewrites models/.
    #[test]
    #[ignore]
    fn regenerate_untrained_model() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        write_untrained(&dir).unwrap();
    }
}
