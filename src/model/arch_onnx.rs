//! Any [`Arch`] as an ONNX file (the generalisation of [`super::onnx::trailnet_model`]), its
//! seeded initial weights, and a plain pure-Rust NCHW forward pass to check the file (and any
//! runtime) against.
//!
//! The graph: input `input` `[1, 3, H, W]` -> per layer: `Conv` (+ activation, + `MaxPool`
//! 2x2/2), `GlobalAveragePool` + `Flatten`, (`Flatten` +) `Gemm` (+ activation), nothing for
//! dropout -> (`Flatten` +) the head's `Gemm` -> `Tanh` (regression) or `Softmax` over axis 1
//! (class3, bins) -> output `output` `[1, outputs]`. Opset [`super::onnx::OPSET`], weights as
//! raw little-endian initializers. Like `onnx.rs`, this file only uses tract's protobuf types.

use prost::Message;
use rand::{Rng, SeedableRng};
use tract_onnx::pb;

use super::arch::{Arch, ArchWeights, Head, Init, Layer, LayerParams, Shape};
use super::onnx::{
    activation_node, attr_int, attr_ints, initializer, model_proto, node, Activation, INPUT_NAME,
    OUTPUT_NAME,
};
use super::ModelError;

/// The parameter shapes of one layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamShape {
    /// Conv weight OIHW `[maps, c_in, k, k]`, bias `[maps]`.
    Conv {
        /// Output maps.
        maps: usize,
        /// Input channels.
        c_in: usize,
        /// Kernel side.
        k: usize,
    },
    /// Dense weight `[units, inputs]`, bias `[units]`.
    Dense {
        /// Output units.
        units: usize,
        /// Inputs (the CHW flatten of the incoming maps, or the incoming vector).
        inputs: usize,
    },
    /// No parameters (global average pool, dropout).
    None,
}

impl ParamShape {
    /// The weight's dimensions (empty for [`ParamShape::None`]).
    pub fn weight_dims(&self) -> Vec<usize> {
        match *self {
            ParamShape::Conv { maps, c_in, k } => vec![maps, c_in, k, k],
            ParamShape::Dense { units, inputs } => vec![units, inputs],
            ParamShape::None => Vec::new(),
        }
    }

    /// Number of weight values.
    pub fn weight_len(&self) -> usize {
        match self {
            ParamShape::None => 0,
            _ => self.weight_dims().iter().product(),
        }
    }

    /// Number of bias values.
    pub fn bias_len(&self) -> usize {
        match *self {
            ParamShape::Conv { maps, .. } => maps,
            ParamShape::Dense { units, .. } => units,
            ParamShape::None => 0,
        }
    }

    /// The fan-in of one output (c_in * k * k, or the inputs).
    pub fn fan_in(&self) -> usize {
        match *self {
            ParamShape::Conv { c_in, k, .. } => c_in * k * k,
            ParamShape::Dense { inputs, .. } => inputs,
            ParamShape::None => 0,
        }
    }
}

/// Every parameter shape of an arch: one per layer, then the head's `(outputs, inputs)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArchParamShapes {
    /// One per `Arch::layers` entry.
    pub layers: Vec<ParamShape>,
    /// The shape flowing into each layer (index 0: the input picture).
    pub inputs: Vec<Shape>,
    /// The head's outputs.
    pub head_outputs: usize,
    /// The head's inputs.
    pub head_inputs: usize,
}

/// The parameter shapes of `arch` (an error when its layers do not fit, see [`Arch::shapes`];
/// or when an activation's alpha is not finite).
pub fn param_shapes(arch: &Arch) -> Result<ArchParamShapes, ModelError> {
    let after = arch.shapes()?;
    let mut prev = Shape::Maps(arch.input.channels(), arch.input.height, arch.input.width);
    let mut layers = Vec::with_capacity(arch.layers.len());
    let mut inputs = Vec::with_capacity(arch.layers.len());
    for (i, (l, s)) in arch.layers.iter().zip(&after).enumerate() {
        let act = match *l {
            Layer::Conv { act, .. } | Layer::Dense { act, .. } => Some(act),
            _ => None,
        };
        if let Some(Activation::Leaky { alpha }) = act {
            if !alpha.is_finite() {
                return Err(ModelError::BadArch(format!(
                    "layer {i}: leaky alpha {alpha} is not finite"
                )));
            }
        }
        inputs.push(prev);
        layers.push(match (*l, prev) {
            (Layer::Conv { k, maps, .. }, Shape::Maps(c_in, _, _)) => {
                ParamShape::Conv { maps, c_in, k }
            }
            (Layer::Conv { .. }, Shape::Flat(_)) => {
                return Err(ModelError::BadArch(format!(
                    "layer {i}: a convolution after a flat layer"
                )))
            }
            (Layer::Dense { units, .. }, p) => ParamShape::Dense {
                units,
                inputs: p.len(),
            },
            (Layer::GlobalAvgPool | Layer::Dropout { .. }, _) => ParamShape::None,
        });
        prev = *s;
    }
    Ok(ArchParamShapes {
        layers,
        inputs,
        head_outputs: arch.head.outputs(),
        head_inputs: prev.len(),
    })
}

fn kind(p: &LayerParams) -> &'static str {
    match p {
        LayerParams::Conv { .. } => "conv",
        LayerParams::Dense { .. } => "dense",
        LayerParams::None => "none",
    }
}

fn check_tensor(what: &str, t: &[f32], dims: &[usize]) -> Result<(), ModelError> {
    let want: usize = dims.iter().product();
    if t.len() != want {
        return Err(ModelError::BadArch(format!(
            "{what} has {} values, shape {dims:?} needs {want}",
            t.len()
        )));
    }
    if let Some(i) = t.iter().position(|v| !v.is_finite()) {
        return Err(ModelError::BadWeights(format!("{what}[{i}] is not finite")));
    }
    Ok(())
}

/// Checks that `w` fits `arch`: one [`LayerParams`] of the right kind per layer, every
/// tensor of the length the arch's shapes give ([`ModelError::BadArch`] naming the layer and
/// the shape otherwise), every value finite ([`ModelError::BadWeights`]). Returns the shapes.
pub fn check_weights(arch: &Arch, w: &ArchWeights) -> Result<ArchParamShapes, ModelError> {
    let shapes = param_shapes(arch)?;
    if w.layers.len() != arch.layers.len() {
        return Err(ModelError::BadArch(format!(
            "{} has {} layers but the weights have {} layer entries",
            arch.name,
            arch.layers.len(),
            w.layers.len()
        )));
    }
    for (i, (s, p)) in shapes.layers.iter().zip(&w.layers).enumerate() {
        match (s, p) {
            (ParamShape::Conv { .. }, LayerParams::Conv { weight, bias })
            | (ParamShape::Dense { .. }, LayerParams::Dense { weight, bias }) => {
                let k = kind(p);
                check_tensor(&format!("layer {i} ({k}) weight"), weight, &s.weight_dims())?;
                check_tensor(&format!("layer {i} ({k}) bias"), bias, &[s.bias_len()])?;
            }
            (ParamShape::None, LayerParams::None) => {}
            _ => {
                return Err(ModelError::BadArch(format!(
                    "layer {i} ({:?}) got {} parameters",
                    arch.layers[i],
                    kind(p)
                )))
            }
        }
    }
    check_tensor(
        "head weight",
        &w.head_weight,
        &[shapes.head_outputs, shapes.head_inputs],
    )?;
    check_tensor("head bias", &w.head_bias, &[shapes.head_outputs])?;
    Ok(shapes)
}

/// Builds the ONNX model of `arch` with weights `w` (see the module doc for the graph).
/// Node and tensor names: `conv{i}`, `act{i}`, `pool{i}`, `gap{i}`, `flatten{i}`, `dense{i}`
/// (i the layer index), `head`; initializers `layers.{i}.weight` / `.bias`, `head.weight` /
/// `.bias`.
pub fn arch_model(arch: &Arch, w: &ArchWeights) -> Result<pb::ModelProto, ModelError> {
    let shapes = check_weights(arch, w)?;
    let mut nodes = Vec::new();
    let mut inits = Vec::new();
    let mut x = INPUT_NAME.to_string();
    let mut maps = true;
    let flatten = |nodes: &mut Vec<pb::NodeProto>, x: &mut String, name: String| {
        nodes.push(node(
            "Flatten",
            &name,
            &[x.as_str()],
            &name,
            vec![attr_int("axis", 1)],
        ));
        *x = name;
    };
    for (i, ((layer, params), s)) in arch
        .layers
        .iter()
        .zip(&w.layers)
        .zip(&shapes.layers)
        .enumerate()
    {
        let (wn, bn) = (format!("layers.{i}.weight"), format!("layers.{i}.bias"));
        if let LayerParams::Conv { weight, bias } | LayerParams::Dense { weight, bias } = params {
            inits.push(initializer(&wn, &s.weight_dims(), weight));
            inits.push(initializer(&bn, &[s.bias_len()], bias));
        }
        match *layer {
            Layer::Conv {
                k,
                stride,
                pad,
                act,
                pool,
                ..
            } => {
                let (k, stride, pad) = (k as i64, stride as i64, pad as i64);
                let c = format!("conv{i}");
                nodes.push(node(
                    "Conv",
                    &c,
                    &[&x, &wn, &bn],
                    &c,
                    vec![
                        attr_ints("kernel_shape", &[k, k]),
                        attr_ints("strides", &[stride, stride]),
                        attr_ints("pads", &[pad, pad, pad, pad]),
                        attr_ints("dilations", &[1, 1]),
                        attr_int("group", 1),
                    ],
                ));
                let a = format!("act{i}");
                nodes.push(activation_node(act, &a, &c, &a));
                x = a;
                if pool {
                    let p = format!("pool{i}");
                    nodes.push(node(
                        "MaxPool",
                        &p,
                        &[&x],
                        &p,
                        vec![
                            attr_ints("kernel_shape", &[2, 2]),
                            attr_ints("strides", &[2, 2]),
                        ],
                    ));
                    x = p;
                }
            }
            Layer::GlobalAvgPool => {
                let g = format!("gap{i}");
                nodes.push(node("GlobalAveragePool", &g, &[&x], &g, vec![]));
                x = g;
                flatten(&mut nodes, &mut x, format!("flatten{i}"));
                maps = false;
            }
            Layer::Dense { act, .. } => {
                if maps {
                    flatten(&mut nodes, &mut x, format!("flatten{i}"));
                    maps = false;
                }
                let d = format!("dense{i}");
                nodes.push(node(
                    "Gemm",
                    &d,
                    &[&x, &wn, &bn],
                    &d,
                    vec![attr_int("transB", 1)],
                ));
                let a = format!("act{i}");
                nodes.push(activation_node(act, &a, &d, &a));
                x = a;
            }
            Layer::Dropout { .. } => {}
        }
    }
    if maps {
        flatten(&mut nodes, &mut x, "flatten".into());
    }
    let (o, n) = (shapes.head_outputs, shapes.head_inputs);
    inits.push(initializer("head.weight", &[o, n], &w.head_weight));
    inits.push(initializer("head.bias", &[o], &w.head_bias));
    nodes.push(node(
        "Gemm",
        "head",
        &[&x, "head.weight", "head.bias"],
        "head",
        vec![attr_int("transB", 1)],
    ));
    nodes.push(match arch.head {
        Head::Regression { .. } => node("Tanh", "head.tanh", &["head"], OUTPUT_NAME, vec![]),
        Head::Class3 { .. } | Head::Bins { .. } => node(
            "Softmax",
            "head.softmax",
            &["head"],
            OUTPUT_NAME,
            vec![attr_int("axis", 1)],
        ),
    });
    let [_, c, h, wd] = arch.input_shape();
    Ok(model_proto(
        arch.name.clone(),
        nodes,
        inits,
        &[1, c as i64, h as i64, wd as i64],
        &[1, o as i64],
    ))
}

/// The ONNX bytes of [`arch_model`].
pub fn arch_onnx_bytes(arch: &Arch, w: &ArchWeights) -> Result<Vec<u8>, ModelError> {
    Ok(arch_model(arch, w)?.encode_to_vec())
}

/// The bound `b` of the He (Kaiming) uniform init `U(-b, b)` of a layer with `fan_in` inputs
/// followed by `act` (`None`: the head's linear layer).
fn he_bound(fan_in: usize, act: Option<Activation>) -> f32 {
    let gain = match act {
        Some(Activation::Relu) => 2f32.sqrt(),
        Some(Activation::Leaky { alpha }) => (2.0 / (1.0 + alpha * alpha)).sqrt(),
        Some(Activation::Tanh) => 5.0 / 3.0,
        None => 1.0,
    };
    gain * (3.0 / fan_in.max(1) as f32).sqrt()
}

/// Seeded initial weights of `arch` by its [`Init`], from one `ChaCha8Rng` stream
/// (`seed_from_u64(seed)`), drawn layer by layer (weight, then bias when drawn), then the head;
/// deterministic for a seed.
///
/// - [`Init::He`]: Kaiming uniform over the fan-in, `U(-b, b)` with
///   `b = gain * sqrt(3 / fan_in)` and PyTorch's gains: ReLU `sqrt(2)` (so `b = sqrt(6 /
///   fan_in)`), leaky ReLU `sqrt(2 / (1 + alpha^2))`, tanh `5/3` (Kaiming with the tanh gain,
///   not Xavier: the fan-in alone, like the other activations), and gain 1 for the head's
///   linear layer (its tanh or softmax reads the logits). Zero biases (not drawn).
/// - [`Init::Giusti`]: `U(-0.05, 0.05)` for every weight and bias. For a paper TrailNet with
///   the regression head this is exactly [`super::onnx::TrailNetWeights::seeded_uniform`]`(act,
///   seed, 0.05)`.
///
/// Batch norm is at its initial identity (scale 1, shift 0, mean 0, var 1), so folding it
/// changes nothing (up to its epsilon, ignored here).
pub fn seeded_weights(arch: &Arch, seed: u64) -> Result<ArchWeights, ModelError> {
    let shapes = param_shapes(arch)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut draw =
        |n: usize, b: f32| -> Vec<f32> { (0..n).map(|_| rng.gen_range(-b..=b)).collect() };
    let mut pair = |s: &ParamShape, act: Option<Activation>| -> (Vec<f32>, Vec<f32>) {
        match arch.init {
            Init::He => (
                draw(s.weight_len(), he_bound(s.fan_in(), act)),
                vec![0.0; s.bias_len()],
            ),
            Init::Giusti => {
                let w = draw(s.weight_len(), 0.05);
                (w, draw(s.bias_len(), 0.05))
            }
        }
    };
    let mut layers = Vec::with_capacity(arch.layers.len());
    for (l, s) in arch.layers.iter().zip(&shapes.layers) {
        layers.push(match (*l, s) {
            (Layer::Conv { act, .. }, ParamShape::Conv { .. }) => {
                let (weight, bias) = pair(s, Some(act));
                LayerParams::Conv { weight, bias }
            }
            (Layer::Dense { act, .. }, ParamShape::Dense { .. }) => {
                let (weight, bias) = pair(s, Some(act));
                LayerParams::Dense { weight, bias }
            }
            _ => LayerParams::None,
        });
    }
    let head = ParamShape::Dense {
        units: shapes.head_outputs,
        inputs: shapes.head_inputs,
    };
    let (head_weight, head_bias) = pair(&head, None);
    Ok(ArchWeights {
        layers,
        head_weight,
        head_bias,
    })
}

/// A zero-padded, strided convolution of a `[c, h, w]` image by OIHW `weight`, plus `bias`.
fn conv2d(
    x: &[f32],
    (c, h, w): (usize, usize, usize),
    (weight, bias): (&[f32], &[f32]),
    (maps, k, stride, pad): (usize, usize, usize, usize),
) -> (Vec<f32>, usize, usize) {
    let oh = (h + 2 * pad - k) / stride + 1;
    let ow = (w + 2 * pad - k) / stride + 1;
    let mut y = vec![0.0f32; maps * oh * ow];
    for m in 0..maps {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut s = bias[m];
                for ci in 0..c {
                    for ky in 0..k {
                        // Input row oy*stride + ky - pad, skipped when in the zero padding.
                        let Some(iy) = (oy * stride + ky).checked_sub(pad).filter(|&v| v < h)
                        else {
                            continue;
                        };
                        for kx in 0..k {
                            let Some(ix) = (ox * stride + kx).checked_sub(pad).filter(|&v| v < w)
                            else {
                                continue;
                            };
                            s += weight[((m * c + ci) * k + ky) * k + kx]
                                * x[(ci * h + iy) * w + ix];
                        }
                    }
                }
                y[(m * oh + oy) * ow + ox] = s;
            }
        }
    }
    (y, oh, ow)
}

/// 2x2 max-pool with stride 2 of `[c, h, w]` (a last odd row or column dropped).
fn maxpool2(x: &[f32], (c, h, w): (usize, usize, usize)) -> (Vec<f32>, usize, usize) {
    let (ph, pw) = (h / 2, w / 2);
    let mut y = vec![0.0f32; c * ph * pw];
    for m in 0..c {
        for py in 0..ph {
            for px in 0..pw {
                let at = |dy: usize, dx: usize| x[(m * h + 2 * py + dy) * w + 2 * px + dx];
                y[(m * ph + py) * pw + px] = at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
            }
        }
    }
    (y, ph, pw)
}

/// `weight [out, in] * x + bias`.
fn dense(x: &[f32], weight: &[f32], bias: &[f32]) -> Vec<f32> {
    let n = x.len();
    bias.iter()
        .enumerate()
        .map(|(j, &b)| {
            weight[j * n..(j + 1) * n]
                .iter()
                .zip(x)
                .fold(b, |s, (a, v)| s + a * v)
        })
        .collect()
}

/// The network's output for one NCHW input of `arch.input_shape()` (`3 * H * W` values), the
/// head's tanh or softmax applied, computed naively layer by layer in plain Rust: the reference
/// the ONNX file of [`arch_model`] (through any runtime) is checked against.
pub fn forward_reference(
    arch: &Arch,
    w: &ArchWeights,
    input: &[f32],
) -> Result<Vec<f32>, ModelError> {
    check_weights(arch, w)?;
    let want = arch.input.input_len();
    if input.len() != want {
        return Err(ModelError::BadInput(format!(
            "{} needs {want} input values (1x{}x{}x{}), got {}",
            arch.name,
            arch.input.channels(),
            arch.input.height,
            arch.input.width,
            input.len()
        )));
    }
    if let Some(i) = input.iter().position(|v| !v.is_finite()) {
        return Err(ModelError::BadInput(format!(
            "input value {i} is not finite"
        )));
    }
    let mut x = input.to_vec();
    let mut s = Shape::Maps(arch.input.channels(), arch.input.height, arch.input.width);
    for (layer, params) in arch.layers.iter().zip(&w.layers) {
        match (*layer, params, s) {
            (
                Layer::Conv {
                    k,
                    maps,
                    stride,
                    pad,
                    act,
                    pool,
                    ..
                },
                LayerParams::Conv { weight, bias },
                Shape::Maps(c, h, wd),
            ) => {
                let (mut y, mut oh, mut ow) =
                    conv2d(&x, (c, h, wd), (weight, bias), (maps, k, stride, pad));
                y.iter_mut().for_each(|v| *v = act.apply(*v));
                if pool {
                    (y, oh, ow) = maxpool2(&y, (maps, oh, ow));
                }
                x = y;
                s = Shape::Maps(maps, oh, ow);
            }
            (Layer::GlobalAvgPool, LayerParams::None, Shape::Maps(c, h, wd)) => {
                let n = (h * wd) as f32;
                x = x
                    .chunks(h * wd)
                    .map(|p| p.iter().sum::<f32>() / n)
                    .collect();
                s = Shape::Flat(c);
            }
            (Layer::Dense { units, act }, LayerParams::Dense { weight, bias }, _) => {
                x = dense(&x, weight, bias)
                    .into_iter()
                    .map(|v| act.apply(v))
                    .collect();
                s = Shape::Flat(units);
            }
            (Layer::Dropout { .. }, LayerParams::None, _) => {}
            (l, p, s) => {
                // check_weights has ruled this out; an error all the same, never a panic.
                return Err(ModelError::BadArch(format!(
                    "layer {l:?} with {} parameters on {s:?}",
                    kind(p)
                )));
            }
        }
    }
    let logits = dense(&x, &w.head_weight, &w.head_bias);
    Ok(match arch.head {
        Head::Regression { .. } => logits.iter().map(|v| v.tanh()).collect(),
        Head::Class3 { .. } | Head::Bins { .. } => {
            let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let e: Vec<f32> = logits.iter().map(|v| (v - m).exp()).collect();
            let total: f32 = e.iter().sum();
            e.iter().map(|v| v / total).collect()
        }
    })
}

/// Writes the ONNX file of `arch` with weights `w` at `path`, and its sidecar `contract` with
/// the file's sha256 filled in; for exporters (the trainer).
pub fn write_arch_model(
    path: &std::path::Path,
    arch: &Arch,
    w: &ArchWeights,
    mut contract: super::contract::ModelContract,
) -> Result<(), ModelError> {
    let bytes = arch_onnx_bytes(arch, w)?;
    contract.sha256 = super::contract::sha256_hex(&bytes);
    std::fs::write(path, &bytes).map_err(|e| ModelError::io(path, e))?;
    contract.write(&super::contract::sidecar_path(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::arch::{InputGeometry, BINS25};
    use crate::model::onnx::{self, trailnet_onnx_bytes, TrailNetWeights};
    use crate::model::runtime::{run_raw, run_raw_with, Rewrites, RuntimeMode};

    /// A seeded picture in [-1, 1]: a plane wave of seeded frequency and phase per channel plus
    /// seeded noise, so that different seeds differ globally (global average pooling would
    /// average independent noise away).
    fn random_input(arch: &Arch, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let (h, w) = (arch.input.height, arch.input.width);
        let mut v = Vec::with_capacity(arch.input.input_len());
        for _ in 0..arch.input.channels() {
            let fx: f32 = rng.gen_range(-0.2..0.2);
            let fy: f32 = rng.gen_range(-0.2..0.2);
            let phase: f32 = rng.gen_range(0.0..6.3);
            let level: f32 = rng.gen_range(-0.4..0.4);
            for y in 0..h {
                for x in 0..w {
                    let wave = 0.5 * (fx * x as f32 + fy * y as f32 + phase).sin();
                    let noise: f32 = rng.gen_range(-0.3..0.3);
                    v.push((level + wave + noise).clamp(-1.0, 1.0));
                }
            }
        }
        v
    }

    /// Max |a - b| / (1e-2 + |b|): relative for outputs of order 1, absolute (x100) for the
    /// small probabilities of a softmax.
    fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / (1e-2 + y.abs()))
            .fold(0.0, f32::max)
    }

    fn with_head(arch: &Arch, head: Head) -> Arch {
        Arch {
            name: format!("{}-{}", arch.name, head.label()),
            head,
            ..arch.clone()
        }
    }

    /// Every parameter times `k` (Giusti's U(-0.05, 0.05) leaves a tanh TrailNet's output
    /// nearly constant: widened so that every layer matters).
    fn scale(w: &mut ArchWeights, k: f32) {
        for p in &mut w.layers {
            if let LayerParams::Conv { weight, bias } | LayerParams::Dense { weight, bias } = p {
                weight
                    .iter_mut()
                    .chain(bias.iter_mut())
                    .for_each(|v| *v *= k);
            }
        }
        w.head_weight
            .iter_mut()
            .chain(w.head_bias.iter_mut())
            .for_each(|v| *v *= k);
    }

    /// Non-zero biases (He init leaves them at 0), so the bias path is checked too.
    fn jitter_biases(w: &mut ArchWeights, seed: u64) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for p in &mut w.layers {
            if let LayerParams::Conv { bias, .. } | LayerParams::Dense { bias, .. } = p {
                bias.iter_mut().for_each(|b| *b = rng.gen_range(-0.1..=0.1));
            }
        }
        w.head_bias
            .iter_mut()
            .for_each(|b| *b = rng.gen_range(-0.3..=0.3));
    }

    const HEADS: [Head; 3] = [
        Head::Regression { range_deg: 60.0 },
        Head::Class3 { beta_deg: 15.0 },
        BINS25,
    ];

    /// A hand-made non-square arch touching every kind of layer: a 5x5 stride-2 padded conv
    /// with pool, a padded 3x3, an unpadded stride-2 conv with pool, dense from maps, dropout.
    fn hand_made(head: Head) -> Arch {
        let conv = |k, maps, stride, pad, batch_norm, act, pool| Layer::Conv {
            k,
            maps,
            stride,
            pad,
            batch_norm,
            act,
            pool,
        };
        let leaky = Activation::Leaky { alpha: 0.1 };
        let a = Arch {
            name: "hand-128x96".into(),
            input: InputGeometry::full_frame(128, 96),
            layers: vec![
                conv(5, 16, 2, 2, true, leaky, true),
                conv(3, 24, 1, 1, false, Activation::Tanh, false),
                conv(3, 32, 2, 0, true, Activation::Relu, true),
                Layer::Dense {
                    units: 48,
                    act: leaky,
                },
                Layer::Dropout { p: 0.3 },
            ],
            head,
            init: Init::He,
        };
        with_head(&a, head)
    }

    /// Every arch under test: each preset with its own head, the hand-made 128x96 arch and
    /// the small net at 128x96 with each head, and the small 101x101 preset with the others.
    fn archs_under_test() -> Vec<Arch> {
        let mut v: Vec<Arch> = Arch::preset_names()
            .iter()
            .map(|n| Arch::preset(n).unwrap())
            .collect();
        let small_wide = Arch::small("small-128x96", InputGeometry::full_frame(128, 96));
        for head in HEADS {
            v.push(hand_made(head));
            v.push(with_head(&small_wide, head));
        }
        let small = Arch::preset("small-bins-full-frame").unwrap();
        v.push(with_head(&small, HEADS[0]));
        v.push(with_head(&small, HEADS[1]));
        v
    }

    /// Runs ONNX bytes on one input, returning the whole output.
    type Runner<'a> = &'a dyn Fn(&[u8], &[f32]) -> Vec<f32>;

    fn check_against_reference(arch: &Arch, w: &ArchWeights, run: Runner<'_>) {
        let bytes = arch_onnx_bytes(arch, w).unwrap();
        let g = onnx::inspect(&bytes).unwrap();
        let [_, c, h, wd] = arch.input_shape();
        assert_eq!(
            g.input_shape,
            vec![1, c as i64, h as i64, wd as i64],
            "{}",
            arch.name
        );
        assert_eq!(g.output_shape, vec![1, arch.head.outputs() as i64]);
        assert_eq!(g.opset, Some(13));
        let mut outs = Vec::new();
        for seed in 0..2 {
            let x = random_input(arch, seed);
            let want = forward_reference(arch, w, &x).unwrap();
            let got = run(&bytes, &x);
            let d = max_rel_diff(&got, &want);
            assert!(
                d <= 1e-4,
                "{}: diff {d}\n tract {got:?}\n rust {want:?}",
                arch.name
            );
            if !matches!(arch.head, Head::Regression { .. }) {
                assert!((want.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            }
            outs.push(want);
        }
        // The comparison means something only if the output depends on the input.
        let spread = max_rel_diff(&outs[0], &outs[1]);
        assert!(
            spread > 1e-3,
            "{}: outputs do not depend on input: {outs:?}",
            arch.name
        );
    }

    #[test]
    fn every_arch_through_tract_matches_the_reference() {
        for (i, arch) in archs_under_test().iter().enumerate() {
            let mut w = seeded_weights(arch, 40 + i as u64).unwrap();
            match arch.init {
                Init::He => jitter_biases(&mut w, i as u64),
                // x3 for tanh; the ReLUs grow through the layers, x1.5 keeps the tanh head
                // out of saturation.
                Init::Giusti => match arch.layers[0] {
                    Layer::Conv {
                        act: Activation::Tanh,
                        ..
                    } => scale(&mut w, 3.0),
                    _ => scale(&mut w, 1.5),
                },
            }
            // The initializers hold every parameter but batch norm's (folded away).
            let bn: usize = arch
                .layers
                .iter()
                .map(|l| match *l {
                    Layer::Conv {
                        maps,
                        batch_norm: true,
                        ..
                    } => 2 * maps,
                    _ => 0,
                })
                .sum();
            let bytes = arch_onnx_bytes(arch, &w).unwrap();
            assert_eq!(
                onnx::inspect(&bytes).unwrap().parameters + bn,
                arch.param_count().unwrap(),
                "{}",
                arch.name
            );
            check_against_reference(arch, &w, &|b: &[u8], x: &[f32]| run_raw(b, x).unwrap());
        }
    }

    #[test]
    fn fast_rewrites_keep_non_trailnet_outputs() {
        // YawModel's contract only takes [1, 3, 101, 101] -> [1, 1] today, so the bins models
        // go through run_raw_with: the plan YawModel::load_with builds, without a contract.
        let archs = [
            Arch::preset("small-bins-full-frame").unwrap(),
            Arch::preset("trailnet-bins-full-frame").unwrap(),
            hand_made(BINS25),
            hand_made(HEADS[0]),
        ];
        let all_off = Rewrites {
            act_after_pool: false,
            custom_pool: false,
            direct_conv_max_k: 0,
            direct_conv_min_w: 40,
            flat_conv: false,
            band_bytes: 0,
            own_conv_kernel: false,
            point_conv: false,
            dense_tail: false,
        };
        let sets = [
            Rewrites::default(),
            Rewrites {
                band_bytes: crate::model::rewrites::BAND_BYTES / 4,
                ..Rewrites::default()
            },
            Rewrites {
                flat_conv: false,
                ..Rewrites::default()
            },
            Rewrites {
                direct_conv_max_k: 512,
                direct_conv_min_w: 1,
                ..all_off
            },
            Rewrites {
                point_conv: true,
                ..all_off
            },
            Rewrites {
                dense_tail: true,
                ..all_off
            },
        ];
        for (i, arch) in archs.iter().enumerate() {
            let mut w = seeded_weights(arch, 7 + i as u64).unwrap();
            jitter_biases(&mut w, 70 + i as u64);
            for rw in sets {
                check_against_reference(arch, &w, &|b: &[u8], x: &[f32]| {
                    run_raw_with(b, x, RuntimeMode::Fast, rw).unwrap().output
                });
            }
            let bytes = arch_onnx_bytes(arch, &w).unwrap();
            let x = random_input(arch, 3);
            let r = run_raw_with(&bytes, &x, RuntimeMode::Fast, Rewrites::default()).unwrap();
            eprintln!("{}: {}", arch.name, r.applied.join("; "));
            // Every head the project writes runs as one tail op, from the pool or the
            // flattened map to the output.
            assert!(
                r.applied.iter().any(|a| a.starts_with("dense-tail")),
                "{}: {:?}",
                arch.name,
                r.applied
            );
        }
        // What matches on the small net: only the direct convolution (the flat one needs
        // stride 1 and no padding; there is no pool).
        let small = &archs[0];
        let w = seeded_weights(small, 1).unwrap();
        let bytes = arch_onnx_bytes(small, &w).unwrap();
        let r = run_raw_with(
            &bytes,
            &random_input(small, 0),
            RuntimeMode::Fast,
            Rewrites::default(),
        )
        .unwrap();
        assert!(
            !r.applied.iter().any(|a| a.starts_with("flat-conv")),
            "{:?}",
            r.applied
        );
    }

    #[test]
    fn seeded_weights_are_deterministic_and_follow_the_init() {
        let small = Arch::preset("small-bins-full-frame").unwrap();
        let a = seeded_weights(&small, 3).unwrap();
        assert_eq!(a, seeded_weights(&small, 3).unwrap());
        assert_ne!(a, seeded_weights(&small, 4).unwrap());
        check_weights(&small, &a).unwrap();
        // He: zero biases, weights within sqrt(6 / fan_in) for ReLU and filling it.
        let LayerParams::Conv { weight, bias } = &a.layers[1] else {
            panic!("layer 1 is a conv");
        };
        assert!(bias.iter().all(|&b| b == 0.0));
        let b = (6.0f32 / (32.0 * 9.0)).sqrt();
        let max = weight.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(max <= b && max > 0.95 * b, "{max} vs {b}");
        // Giusti on a paper variant: the TrailNet writer's own seeded init, draw for draw.
        for v in ["trailnet-tanh", "trailnet-leaky0.05"] {
            let arch = Arch::preset(v).unwrap();
            let act = arch.trailnet_activation().unwrap();
            let w = seeded_weights(&arch, 11).unwrap();
            let t = TrailNetWeights::seeded_uniform(act, 11, 0.05);
            assert_eq!(w, t.to_arch_weights(), "{v}");
        }
    }

    #[test]
    fn trailnet_presets_write_the_same_network_as_trailnet_model() {
        for (i, v) in [
            "trailnet-tanh",
            "trailnet-leaky0.05",
            "trailnet-relu-dropout0.3",
            "trailnet-relu-bn",
            "tanh-class3",
        ]
        .iter()
        .enumerate()
        {
            let arch = Arch::preset(v).unwrap();
            let act = match arch.layers[0] {
                Layer::Conv { act, .. } => act,
                _ => unreachable!(),
            };
            let mut t = TrailNetWeights::seeded_uniform(act, 90 + i as u64, 0.15);
            if arch.head.outputs() == 3 {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
                t.fc2_weight = (0..600).map(|_| rng.gen_range(-0.15..=0.15)).collect();
                t.fc2_bias = vec![0.1, -0.05, 0.02];
            }
            let mut w = t.to_arch_weights();
            if arch.layers.len() == 6 {
                w.layers.push(LayerParams::None);
            }
            // And back: the same TrailNet weights.
            assert_eq!(TrailNetWeights::from_arch(&arch, &w).unwrap(), t, "{v}");
            let ours = arch_onnx_bytes(&arch, &w).unwrap();
            let theirs = trailnet_onnx_bytes(&t).unwrap();
            for seed in 0..2 {
                let x = random_input(&arch, seed);
                let a = run_raw(&ours, &x).unwrap();
                let b = run_raw(&theirs, &x).unwrap();
                assert_eq!(a.len(), b.len());
                let d = max_rel_diff(&a, &b);
                assert!(d <= 1e-6, "{v}: {a:?} vs {b:?}");
                let r = forward_reference(&arch, &w, &x).unwrap();
                assert!(max_rel_diff(&r, &b) <= 1e-4, "{v}: {r:?} vs {b:?}");
                if arch.head.outputs() == 1 {
                    let old = t.forward_reference(&x).unwrap();
                    assert!((old - r[0]).abs() <= 1e-5, "{v}: {old} vs {r:?}");
                }
            }
        }
        // Not TrailNet: an error, not a panic.
        let small = Arch::preset("small-bins-full-frame").unwrap();
        let w = seeded_weights(&small, 0).unwrap();
        assert!(matches!(
            TrailNetWeights::from_arch(&small, &w),
            Err(ModelError::BadArch(_))
        ));
    }

    #[test]
    fn wrong_weights_are_errors_not_panics() {
        let arch = hand_made(BINS25);
        let good = seeded_weights(&arch, 1).unwrap();
        arch_model(&arch, &good).unwrap();
        let x = random_input(&arch, 0);
        forward_reference(&arch, &good, &x).unwrap();

        let bad_arch = |w: &ArchWeights, what: &str| {
            let e = arch_model(&arch, w).unwrap_err();
            assert!(matches!(e, ModelError::BadArch(_)), "{what}: {e}");
            let e2 = forward_reference(&arch, w, &x).unwrap_err();
            assert!(matches!(e2, ModelError::BadArch(_)), "{what}: {e2}");
            e.to_string()
        };
        let mut w = good.clone();
        if let LayerParams::Conv { weight, .. } = &mut w.layers[2] {
            weight.pop();
        }
        let e = bad_arch(&w, "short conv weight");
        assert!(e.contains("layer 2") && e.contains("[32, 24, 3, 3]"), "{e}");
        let mut w = good.clone();
        if let LayerParams::Dense { bias, .. } = &mut w.layers[3] {
            bias.push(0.0);
        }
        bad_arch(&w, "long dense bias");
        let mut w = good.clone();
        w.head_weight.truncate(10);
        assert!(bad_arch(&w, "head").contains("head weight"));
        let mut w = good.clone();
        w.head_bias.clear();
        bad_arch(&w, "head bias");
        let mut w = good.clone();
        w.layers.pop();
        bad_arch(&w, "missing layer");
        let mut w = good.clone();
        w.layers.swap(0, 4);
        bad_arch(&w, "kinds swapped");
        // A weight that fits another head: 25 outputs written for a regression arch.
        let reg = hand_made(HEADS[0]);
        assert!(matches!(
            arch_model(&reg, &good),
            Err(ModelError::BadArch(_))
        ));

        let mut w = good.clone();
        w.head_bias[3] = f32::NAN;
        assert!(matches!(
            arch_model(&arch, &w),
            Err(ModelError::BadWeights(_))
        ));
        assert!(matches!(
            forward_reference(&arch, &good, &x[1..]),
            Err(ModelError::BadInput(_))
        ));
        let mut tiny = arch.clone();
        tiny.input.width = 8;
        assert!(matches!(
            seeded_weights(&tiny, 0),
            Err(ModelError::BadArch(_))
        ));
        assert!(matches!(
            arch_model(&tiny, &good),
            Err(ModelError::BadArch(_))
        ));
        let mut nan_alpha = arch.clone();
        nan_alpha.layers[3] = Layer::Dense {
            units: 48,
            act: Activation::Leaky { alpha: f32::NAN },
        };
        assert!(matches!(
            arch_model(&nan_alpha, &good),
            Err(ModelError::BadArch(_))
        ));
    }

    /// The small network's strided, padded convolutions on the point kernel (with the relu
    /// fused): every one of the six is rewritten where the CPU has a vector path, and the
    /// output equals the unoptimised graph's (RuntimeMode::Reference) within 1e-5.
    #[test]
    fn point_conv_rewrite_of_the_small_network_keeps_the_reference_output() {
        use crate::model::runtime::{run_raw_with, Rewrites, RuntimeMode};
        let arch = Arch::preset("small-bins-full-frame").unwrap();
        let mut w = seeded_weights(&arch, 41).unwrap();
        jitter_biases(&mut w, 42);
        let bytes = arch_onnx_bytes(&arch, &w).unwrap();
        let vector = crate::kernels::Isa::selected() != crate::kernels::Isa::Scalar;
        let mut spread = Vec::new();
        for seed in 0..3 {
            let x = random_input(&arch, 100 + seed);
            let want = run_raw_with(&bytes, &x, RuntimeMode::Reference, Rewrites::default())
                .unwrap()
                .output;
            let fast = run_raw_with(&bytes, &x, RuntimeMode::Fast, Rewrites::default()).unwrap();
            let applied = fast.applied.join("\n");
            assert_eq!(
                applied.matches("point-conv: ").count(),
                if vector { 6 } else { 0 },
                "{applied}"
            );
            if vector {
                assert_eq!(applied.matches(" + act").count(), 6, "{applied}");
            }
            assert_eq!(fast.output.len(), want.len());
            for (a, e) in fast.output.iter().zip(&want) {
                assert!(
                    (a - e).abs() <= 1e-5,
                    "fast {a} vs reference {e}\n{applied}"
                );
            }
            spread.push(want);
        }
        assert!(
            max_rel_diff(&spread[0], &spread[1]) > 1e-4,
            "output ignores the input"
        );
    }
}
