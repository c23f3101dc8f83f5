//! The inference engine: the only file that uses tract.
//!
//! [`YawModel::load`] validates the contract, parses the ONNX bytes that were hashed, fixes the
//! input to 1x3x101x101 f32, declutters, applies the load-time rewrites of [`RuntimeMode::Fast`]
//! (see docs/PERFORMANCE.md, section "Inference"), optimises and builds a single-threaded plan.

use std::path::Path;
use std::time::Instant;

use anyhow::Context as _;
use serde::Serialize;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::{
    AxisOp, EvalContext, EvalOp, StaticName, TypedModelPatch, TypedOp,
};
use tract_onnx::tract_core::ops::binary::TypedBinOp;
use tract_onnx::tract_core::ops::cnn::{Conv, MaxPool, PaddingSpec};
use tract_onnx::tract_core::ops::element_wise::ElementWiseOp;
use tract_onnx::tract_core::ops::nn::DataFormat;

use super::contract::{self, LoadedContract};
use super::{InputTensor, ModelError, INPUT_LEN, INPUT_SHAPE};

/// How much of the load-time optimisation to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RuntimeMode {
    /// Decluttered graph, no codegen: tract's reference kernels. Slow; the yardstick for
    /// output equality.
    Reference,
    /// tract's own `into_optimized`, no rewrites.
    Stock,
    /// The project's rewrites, then `into_optimized`. The flight default.
    #[default]
    Fast,
}

/// Which rewrites [`RuntimeMode::Fast`] applies (all on by default; switches exist to measure
/// each one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Rewrites {
    /// Move each monotone activation (tanh, relu, leaky relu) after its max-pool.
    pub act_after_pool: bool,
    /// Replace 2x2/stride-2 max-pools by [`MaxPool2x2`].
    pub custom_pool: bool,
    /// Build tract's `DirectSpatialConv` for convolutions with at most this many input
    /// channels x kernel taps (0: never). 512 takes conv1 (48) and conv2 (512).
    pub direct_conv_max_k: usize,
    /// Minimum output row width for the forced direct convolution.
    pub direct_conv_min_w: usize,
    /// Run convolutions as one long row over the flattened image (`flat_conv` below): needs the
    /// direct convolution kernel; `direct_conv_max_k` and `direct_conv_min_w` then do not apply.
    pub flat_conv: bool,
    /// With `flat_conv`: cut a convolution followed by a 2x2 pool into row bands when its
    /// output exceeds this many bytes (0: never).
    pub band_bytes: usize,
}

impl Default for Rewrites {
    fn default() -> Self {
        Self {
            act_after_pool: true,
            custom_pool: true,
            direct_conv_max_k: 512,
            direct_conv_min_w: 40,
            flat_conv: true,
            band_bytes: 0,
        }
    }
}

/// One forward pass's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Prediction {
    /// The network output as computed.
    pub y_raw: f32,
    /// `y_raw` clipped to [-1, 1].
    pub y: f32,
    /// The heading the network points at: `90 + 60*y` for the paper's contract.
    pub degrees: f64,
    /// `90 - degrees`: positive means turn clockwise (the way out is right of centre).
    pub yaw_error_deg: f64,
}

/// A loaded, optimised model.
pub struct YawModel {
    plan: Arc<TypedRunnableModel>,
    state: TypedSimpleState,
    contract: LoadedContract,
    mode: RuntimeMode,
    applied: Vec<String>,
}

impl std::fmt::Debug for YawModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("YawModel")
            .field("onnx", &self.contract.onnx_path)
            .field("mode", &self.mode)
            .field("rewrites", &self.applied)
            .finish()
    }
}

fn rt(e: impl std::fmt::Display) -> ModelError {
    ModelError::Runtime(format!("{e:#}"))
}

/// Time spent in one node of the plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeTiming {
    /// Node name.
    pub name: String,
    /// Op name.
    pub op: String,
    /// Median over the profiled runs, microseconds.
    pub median_us: f64,
}

/// Runs any TrailNet-shaped ONNX file (1x3x101x101 input) without a contract and returns its
/// whole output: for analysis exports such as the 3-class head, which `fly` does not accept.
pub fn run_raw(bytes: &[u8], input: &[f32]) -> Result<Vec<f32>, ModelError> {
    let plan = decluttered(bytes)?
        .into_optimized()
        .map_err(rt)?
        .into_runnable()
        .map_err(rt)?;
    let out = plan
        .run(tvec!(input_tensor(input)?.into_tvalue()))
        .map_err(rt)?;
    let t = out
        .first()
        .ok_or_else(|| rt("the model produced no output"))?;
    t.try_as_plain_ram()
        .and_then(|v| v.as_slice::<f32>().map(<[f32]>::to_vec))
        .map_err(rt)
}

impl YawModel {
    /// Loads `path` (+ sidecar) in the flight configuration ([`RuntimeMode::Fast`]).
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        Self::load_with(path, RuntimeMode::Fast, Rewrites::default())
    }

    /// Loads with an explicit mode and rewrite set.
    pub fn load_with(
        path: &Path,
        mode: RuntimeMode,
        rewrites: Rewrites,
    ) -> Result<Self, ModelError> {
        let (bytes, contract) = contract::load(path)?;
        let decluttered = decluttered(&bytes)?;
        let (model, applied) = match mode {
            RuntimeMode::Reference => (decluttered, vec![]),
            RuntimeMode::Stock => (decluttered.into_optimized().map_err(rt)?, vec![]),
            RuntimeMode::Fast => {
                let mut m = decluttered;
                let applied = apply_rewrites(&mut m, rewrites)?;
                (m.into_optimized().map_err(rt)?, applied)
            }
        };
        let options = RunOptions {
            executor: Some(
                tract_onnx::tract_core::tract_linalg::multithread::Executor::SingleThread,
            ),
            ..Default::default()
        };
        let plan = model.into_runnable_with_options(&options).map_err(rt)?;
        let state = TypedSimpleState::new(&plan).map_err(rt)?;
        Ok(Self {
            plan,
            state,
            contract,
            mode,
            applied,
        })
    }

    /// The validated contract (with warnings).
    pub fn contract(&self) -> &LoadedContract {
        &self.contract
    }

    /// The mode it was loaded with.
    pub fn mode(&self) -> RuntimeMode {
        self.mode
    }

    /// The rewrites that matched, one line each.
    pub fn applied_rewrites(&self) -> &[String] {
        &self.applied
    }

    /// The plan's nodes, `name: op`, in evaluation order.
    pub fn plan_summary(&self) -> Vec<String> {
        let m = self.plan.model();
        self.plan
            .order_without_consts()
            .iter()
            .map(|&i| format!("{}: {}", m.nodes[i].name, m.nodes[i].op.name()))
            .collect()
    }

    /// One forward pass on a 1x3x101x101 NCHW tensor.
    pub fn predict(&mut self, input: &[f32]) -> Result<Prediction, ModelError> {
        let t = input_tensor(input)?;
        let out = self.state.run(tvec!(t.into_tvalue())).map_err(rt)?;
        let y_raw = first_f32(&out)?;
        Ok(self.interpret(y_raw))
    }

    /// [`Self::predict`] on an [`InputTensor`].
    pub fn predict_tensor(&mut self, input: &InputTensor) -> Result<Prediction, ModelError> {
        self.predict(input.as_slice())
    }

    /// Maps a raw output through the contract.
    pub fn interpret(&self, y_raw: f32) -> Prediction {
        let o = &self.contract.contract.output;
        let y = y_raw.clamp(-1.0, 1.0);
        let degrees = o.degrees_offset + o.degrees_scale * f64::from(y);
        Prediction {
            y_raw,
            y,
            degrees,
            yaw_error_deg: o.degrees_offset - degrees,
        }
    }

    /// Median time per plan node over `runs` passes on `input` (after one warm-up).
    pub fn profile(&mut self, input: &[f32], runs: usize) -> Result<Vec<NodeTiming>, ModelError> {
        let t = input_tensor(input)?.into_tvalue();
        let n = self.plan.model().nodes.len();
        let mut samples: Vec<Vec<f64>> = vec![Vec::new(); n];
        for r in 0..runs.max(1) + 1 {
            let samples = &mut samples;
            self.state
                .run_plan_with_eval(tvec!(t.clone()), |ctx, state, node, inputs| {
                    let start = Instant::now();
                    let res = tract_onnx::tract_core::plan::eval(ctx, state, node, inputs);
                    if r > 0 {
                        if let Some(s) = samples.get_mut(node.id) {
                            s.push(start.elapsed().as_secs_f64() * 1e6);
                        }
                    }
                    res
                })
                .map_err(rt)?;
        }
        let m = self.plan.model();
        let mut out = Vec::new();
        for &i in self.plan.order_without_consts() {
            let s = &mut samples[i];
            if s.is_empty() {
                continue;
            }
            s.sort_by(f64::total_cmp);
            out.push(NodeTiming {
                name: m.nodes[i].name.clone(),
                op: m.nodes[i].op.name().to_string(),
                median_us: s[s.len() / 2],
            });
        }
        Ok(out)
    }
}

fn input_tensor(input: &[f32]) -> Result<Tensor, ModelError> {
    if input.len() != INPUT_LEN {
        return Err(ModelError::BadInput(format!(
            "input tensor needs {INPUT_LEN} values (1x3x101x101), got {}",
            input.len()
        )));
    }
    if let Some(i) = input.iter().position(|v| !v.is_finite()) {
        return Err(ModelError::BadInput(format!(
            "input value {i} is not finite"
        )));
    }
    Tensor::from_shape::<f32>(&INPUT_SHAPE, input).map_err(rt)
}

fn first_f32(out: &TVec<TValue>) -> Result<f32, ModelError> {
    let t = out
        .first()
        .ok_or_else(|| rt("the model produced no output"))?;
    let v = t
        .try_as_plain_ram()
        .and_then(|v| v.as_slice::<f32>().map(|s| s.first().copied()))
        .map_err(rt)?
        .ok_or_else(|| rt("the model's output is empty"))?;
    if !v.is_finite() {
        return Err(rt(format!("the model's output is not finite ({v})")));
    }
    Ok(v)
}

/// Parses ONNX bytes into a decluttered typed model with the input fixed to 1x3x101x101 f32.
fn decluttered(bytes: &[u8]) -> Result<TypedModel, ModelError> {
    let mut read = bytes;
    tract_onnx::onnx()
        .model_for_read(&mut read)
        .and_then(|m| m.with_input_fact(0, f32::fact(INPUT_SHAPE).into()))
        .and_then(|m| m.into_typed())
        .and_then(|m| m.into_decluttered())
        .map_err(rt)
}

// ---------------------------------------------------------------------------------------------
// Rewrites
// ---------------------------------------------------------------------------------------------

/// Applies the enabled rewrites to a decluttered model; returns a line per rewrite applied.
pub(crate) fn apply_rewrites(
    model: &mut TypedModel,
    rw: Rewrites,
) -> Result<Vec<String>, ModelError> {
    let mut applied = Vec::new();
    if rw.act_after_pool {
        applied.extend(act_after_pool(model)?);
    }
    if rw.custom_pool {
        applied.extend(custom_pool(model)?);
    }
    if rw.flat_conv {
        applied.extend(flat_conv(model, rw.band_bytes)?);
    }
    if rw.direct_conv_max_k > 0 {
        applied.extend(direct_conv(model, rw)?);
    }
    Ok(applied)
}

/// Is this node a monotone non-decreasing elementwise activation of its input 0? Then
/// `maxpool(act(x)) == act(maxpool(x))` exactly.
fn is_monotone_activation(model: &TypedModel, node: &TypedNode) -> bool {
    if let Some(ew) = node.op_as::<ElementWiseOp>() {
        let name = ew.0.name();
        if name == "Tanh" || name == "Sigmoid" || name == "Relu" {
            return true;
        }
        if name == "LeakyRelu" {
            // Monotone for alpha >= 0; tract's LeakyRelu shows its alpha in Debug only.
            let dbg = format!("{:?}", ew.0);
            return !dbg.contains("alpha: -");
        }
        return false;
    }
    if let Some(bin) = node.op_as::<TypedBinOp>() {
        // relu: max(x, c) with a constant scalar-like c.
        if bin.0.name() != "Max" || node.inputs.len() != 2 {
            return false;
        }
        let Ok(c) = model.outlet_fact(node.inputs[1]) else {
            return false;
        };
        return c.konst.as_ref().is_some_and(|k| k.len() == 1);
    }
    false
}

fn act_after_pool(model: &mut TypedModel) -> Result<Vec<String>, ModelError> {
    let mut applied = Vec::new();
    let pools: Vec<usize> = model
        .nodes
        .iter()
        .filter(|n| n.op_is::<MaxPool>())
        .map(|n| n.id)
        .collect();
    for pool_id in pools {
        let pool = &model.nodes[pool_id];
        let Some(mp) = pool.op_as::<MaxPool>() else {
            continue;
        };
        if mp.with_index_outputs.is_some() || pool.inputs.len() != 1 {
            continue;
        }
        let act = &model.nodes[pool.inputs[0].node];
        let single_use = act.outputs.len() == 1
            && act.outputs[0].successors.len() == 1
            && !model
                .output_outlets()
                .map_err(rt)?
                .contains(&pool.inputs[0]);
        if !single_use || !is_monotone_activation(model, act) {
            continue;
        }
        let mut patch = TypedModelPatch::new("act-after-pool");
        let x = patch.tap_model(model, act.inputs[0]).map_err(rt)?;
        let pooled = patch
            .wire_node(&pool.name, pool.op.clone(), &[x])
            .map_err(rt)?[0];
        let mut act_inputs = tvec!(pooled);
        for i in &act.inputs[1..] {
            act_inputs.push(patch.tap_model(model, *i).map_err(rt)?);
        }
        let out = patch
            .wire_node(
                format!("{}.after_pool", act.name),
                act.op.clone(),
                &act_inputs,
            )
            .map_err(rt)?[0];
        patch
            .shunt_outside(model, pool_id.into(), out)
            .map_err(rt)?;
        applied.push(format!("act-after-pool: {} after {}", act.name, pool.name));
        patch.apply(model).map_err(rt)?;
    }
    Ok(applied)
}

fn custom_pool(model: &mut TypedModel) -> Result<Vec<String>, ModelError> {
    let mut applied = Vec::new();
    let pools: Vec<usize> = model
        .nodes
        .iter()
        .filter(|n| n.op_is::<MaxPool>())
        .map(|n| n.id)
        .collect();
    for pool_id in pools {
        let node = &model.nodes[pool_id];
        let Some(mp) = node.op_as::<MaxPool>() else {
            continue;
        };
        let spec = &mp.pool_spec;
        let fact = model.outlet_fact(node.inputs[0]).map_err(rt)?;
        let stride_ok = spec
            .strides
            .as_ref()
            .is_some_and(|s| s.iter().all(|&s| s == 2));
        let dil_ok = spec
            .dilations
            .as_ref()
            .is_none_or(|d| d.iter().all(|&d| d == 1));
        let pad_ok = matches!(spec.padding, PaddingSpec::Valid)
            || matches!(&spec.padding, PaddingSpec::Explicit(b, a) if b.iter().chain(a.iter()).all(|&p| p == 0));
        let eligible = mp.with_index_outputs.is_none()
            && spec.data_format == DataFormat::NCHW
            && spec.kernel_shape.as_slice() == [2, 2]
            && stride_ok
            && dil_ok
            && pad_ok
            && fact.datum_type == f32::datum_type()
            && fact.rank() == 4
            && fact
                .shape
                .as_concrete()
                .is_some_and(|s| s[2] >= 2 && s[3] >= 2);
        if !eligible {
            continue;
        }
        let mut patch = TypedModelPatch::new("maxpool-2x2");
        let x = patch.tap_model(model, node.inputs[0]).map_err(rt)?;
        let out = patch.wire_node(&node.name, MaxPool2x2, &[x]).map_err(rt)?[0];
        patch
            .shunt_outside(model, pool_id.into(), out)
            .map_err(rt)?;
        applied.push(format!("maxpool-2x2: {}", node.name));
        patch.apply(model).map_err(rt)?;
    }
    Ok(applied)
}

/// The conv kernel is `[O, C, kh, kw]` (OIHW) and the conv is plain: stride 1, dilation 1, no
/// padding, group 1, f32, NCHW, batch 1, concrete shape, O a multiple of 4.
fn plain_conv_geometry(model: &TypedModel, node: &TypedNode) -> Option<[usize; 6]> {
    let conv = node.op_as::<Conv>()?;
    let x_fact = model.outlet_fact(node.inputs[0]).ok()?;
    let s = x_fact.shape.as_concrete()?;
    let spec = &conv.pool_spec;
    let k = &spec.kernel_shape;
    let ones = |v: &Option<TVec<usize>>| v.as_ref().is_none_or(|v| v.iter().all(|&x| x == 1));
    let unpadded = matches!(spec.padding, PaddingSpec::Valid)
        || matches!(&spec.padding, PaddingSpec::Explicit(b, a) if b.iter().chain(a.iter()).all(|&p| p == 0));
    let kernel_oihw = model
        .outlet_fact(node.inputs[1])
        .ok()?
        .shape
        .as_concrete()
        .is_some_and(|ks| ks == [conv.output_channels(), conv.input_channels(), k[0], k[1]]);
    let ok = conv.q_params.is_none()
        && x_fact.datum_type == f32::datum_type()
        && spec.data_format == DataFormat::NCHW
        && conv.group == 1
        && k.len() == 2
        && s.len() == 4
        && s[0] == 1
        && node.inputs.len() == 3
        && ones(&spec.strides)
        && ones(&spec.dilations)
        && unpadded
        && kernel_oihw
        && conv.kernel_fmt == tract_onnx::tract_core::ops::cnn::KernelFormat::OIHW
        && conv.output_channels() % 4 == 0
        && s[2] >= k[0]
        && s[3] >= k[1]
        && k[0] * k[1] >= 2;
    ok.then(|| [s[1], s[2], s[3], conv.output_channels(), k[0], k[1]])
}

/// Rewrites each plain convolution as tract's `DirectSpatialConv` over the image flattened to
/// one row: output point `p = y*W + x` of a `[C, H, W]` input reads `p + ky*W + kx`, so the
/// whole output is one run of `(H-kh+1)*W - (kw-1)` points (the `kw-1` last columns of each
/// row are garbage, never read later) instead of `H-kh+1` runs of `W-kw+1`. The kernel's
/// vector loop then runs at full width instead of spending a third of conv2 in its masked
/// tail. A [`FlatRows`] op (fused into the next 2x2 max-pool when there is one) drops the
/// garbage columns.
///
/// Safety of the reads: every tap offset plus the run length stays inside its channel plane
/// (checked below); the direct conv's kernel loads nothing past `offsets[t] + len - 1`.
/// Suggested `band_bytes` (off by default: measured slower, see docs/PERFORMANCE.md). Output
/// bytes above which a flat convolution followed by a 2x2 pool is cut into row bands, so
/// each band's output is pooled while still in L2 (conv1: 1.27 MB in one piece).
pub const BAND_BYTES: usize = 256 * 1024;

/// tract's `DirectSpatialConv` for a `[1, c, 1, lin]` flattened image whose rows are `w` apart,
/// producing `[1, o, 1, lout]`, tap `(ky, kx)` at offset `ky*w + kx`.
fn flat_direct_conv(
    c: usize,
    lin: usize,
    o: usize,
    lout: usize,
    (kh, kw): (usize, usize),
    w: usize,
) -> Result<Option<tract_onnx::tract_core::ops::cnn::conv::DirectSpatialConv>, ModelError> {
    use tract_onnx::tract_core::ops::cnn::conv::DirectSpatialConv;
    use tract_onnx::tract_core::ops::cnn::PatchSpec;
    // Largest offset read: (lout - 1) + (kh-1)*w + (kw-1) must stay inside the plane.
    if lout == 0 || kw > w || (lout - 1) + (kh - 1) * w + (kw - 1) >= lin {
        return Ok(None);
    }
    let fmt = DataFormat::NCHW;
    let in_flat = [1, c, 1, lin];
    let mut geo = PatchSpec::for_full_shape(fmt, &in_flat)
        .map_err(rt)?
        .with_kernel_shape(tvec!(1, kw))
        .into_patch();
    let Some(mut zone) = geo.valid_zone_id.and_then(|z| geo.zones.get(z).cloned()) else {
        return Ok(None);
    };
    zone.valid = true;
    zone.input_zone_offset = 0;
    zone.output_zone_offset = 0;
    zone.output_ranges = vec![0..1, 0..lout].into_boxed_slice();
    zone.output_shape = vec![1, lout].into_boxed_slice();
    zone.values_offsets = (0..kh)
        .flat_map(|ky| (0..kw).map(move |kx| (ky * kw + kx, (ky * w + kx) as isize)))
        .collect::<Vec<_>>()
        .into_boxed_slice();
    geo.spec.kernel_shape = tvec!(kh, kw);
    geo.output_shape = tvec!(1, lout);
    geo.zones = vec![zone];
    geo.valid_zone_id = Some(0);
    let input_shape = fmt.shape(TVec::from(in_flat.to_vec())).map_err(rt)?;
    let output_shape = fmt.shape(tvec!(1, o, 1, lout)).map_err(rt)?;
    Ok(Some(DirectSpatialConv::new(geo, input_shape, output_shape)))
}

/// The monotone activation right after `node` (its only successor), as a fusable [`PoolAct`].
fn following_act(model: &TypedModel, node: &TypedNode) -> Option<(usize, PoolAct)> {
    let [succ] = node.outputs.first()?.successors.as_slice() else {
        return None;
    };
    let next = &model.nodes[succ.node];
    if succ.slot != 0 || !is_monotone_activation(model, next) {
        return None;
    }
    if let Some(ew) = next.op_as::<ElementWiseOp>() {
        return Some((next.id, PoolAct::ElementWise(ew.clone())));
    }
    let c = model
        .outlet_fact(next.inputs[1])
        .ok()?
        .konst
        .as_ref()?
        .cast_to_scalar::<f32>()
        .ok()?;
    c.is_finite()
        .then(|| (next.id, PoolAct::MaxConst(c.to_bits())))
}

pub(crate) fn flat_conv(
    model: &mut TypedModel,
    band_bytes: usize,
) -> Result<Vec<String>, ModelError> {
    use tract_onnx::tract_core::ops::array::{Slice, TypedConcat};
    use tract_onnx::tract_core::ops::cnn::wire_reshape_bias_for_bin;
    let mut applied = Vec::new();
    if tract_onnx::tract_core::tract_linalg::routines::conv_w4_f32().is_none() {
        return Ok(applied);
    }
    let convs: Vec<usize> = model
        .nodes
        .iter()
        .filter(|n| n.op_is::<Conv>())
        .map(|n| n.id)
        .collect();
    for id in convs {
        let node = &model.nodes[id];
        let Some([c, h, w, o, kh, kw]) = plain_conv_geometry(model, node) else {
            continue;
        };
        let Some(conv) = node.op_as::<Conv>() else {
            continue;
        };
        let (oh, ow) = (h - kh + 1, w - kw + 1);
        let lin = h * w;
        let lout = oh * w - (kw - 1);
        let Some(whole) = flat_direct_conv(c, lin, o, lout, (kh, kw), w)? else {
            continue;
        };

        // Banding: only when a 2x2 pool follows and the output would not stay in L2.
        let pool_next = match node.outputs[0].successors.as_slice() {
            [s] if model.nodes[s.node].op_is::<MaxPool2x2>() => Some(s.node),
            _ => None,
        };
        let band_rows = {
            let per_row = o * w * 4;
            let rows = (band_bytes / per_row.max(1)) & !1; // even
            rows.clamp(2, oh.max(2))
        };
        let banded =
            band_bytes > 0 && pool_next.is_some() && o * lout * 4 > band_bytes && band_rows < oh;

        let mut patch = TypedModelPatch::new("flat-conv");
        let inputs = patch.taps(model, &node.inputs).map_err(rt)?;
        let x = patch
            .wire_node(
                format!("{}.flatten_rows", node.name),
                AxisOp::Reshape(
                    2,
                    tvec!(h.to_dim(), w.to_dim()),
                    tvec!(1.to_dim(), lin.to_dim()),
                ),
                &[inputs[0]],
            )
            .map_err(rt)?[0];
        let kernel = conv
            .wire_kernel_as_g_o_ihw(&mut patch, &node.name, inputs[1])
            .map_err(rt)?;
        let bias =
            wire_reshape_bias_for_bin(&mut patch, &node.name, inputs[2], 4, 1, o).map_err(rt)?[0];
        if let (true, Some(pool_id)) = (banded, pool_next) {
            // Each band: input rows [r0, r0 + rows + kh - 1) -> conv -> pool (+ act).
            let act = following_act(model, &model.nodes[pool_id]);
            let mut outs = TVec::new();
            let mut r0 = 0;
            while r0 < oh {
                let rows = band_rows.min(oh - r0);
                let (a, b) = (r0 * w, (r0 + rows + kh - 1) * w);
                let blin = b - a;
                let blout = rows * w - (kw - 1);
                let Some(op) = flat_direct_conv(c, blin, o, blout, (kh, kw), w)? else {
                    return Err(rt(format!("band geometry of {} does not fit", node.name)));
                };
                let xb = patch
                    .wire_node(
                        format!("{}.band{r0}.slice", node.name),
                        Slice::new(3, a, b),
                        &[x],
                    )
                    .map_err(rt)?[0];
                let yb = patch
                    .wire_node(
                        format!("{}.band{r0}", node.name),
                        op,
                        &[xb, kernel[0], bias],
                    )
                    .map_err(rt)?[0];
                let fr = FlatRows {
                    rows,
                    row_stride: w,
                    width: ow,
                    pool: true,
                    act: act.as_ref().map(|(_, a)| a.clone()),
                };
                outs.push(
                    patch
                        .wire_node(format!("{}.band{r0}.pool", node.name), fr, &[yb])
                        .map_err(rt)?[0],
                );
                r0 += rows;
            }
            let n_bands = outs.len();
            let out = patch
                .wire_node(format!("{}.bands", node.name), TypedConcat::new(2), &outs)
                .map_err(rt)?[0];
            let replaced = act.as_ref().map_or(pool_id, |(a, _)| *a);
            patch
                .shunt_outside(model, replaced.into(), out)
                .map_err(rt)?;
            applied.push(format!(
                "flat-conv-banded: {} ({c}x{h}x{w} -> {o}x{oh}x{ow}) + {}{} in {n_bands} bands of \
                 {band_rows} rows",
                node.name,
                model.nodes[pool_id].name,
                act.as_ref().map_or(String::new(), |(a, _)| format!(
                    " + {}",
                    model.nodes[*a].name
                )),
            ));
        } else {
            let y = patch
                .wire_node(format!("{}.flat", node.name), whole, &[x, kernel[0], bias])
                .map_err(rt)?[0];
            let unflat = FlatRows {
                rows: oh,
                row_stride: w,
                width: ow,
                pool: false,
                act: None,
            };
            let out = patch.wire_node(&node.name, unflat, &[y]).map_err(rt)?[0];
            patch.shunt_outside(model, id.into(), out).map_err(rt)?;
            applied.push(format!(
                "flat-conv: {} ({c}x{h}x{w} -> {o}x{oh}x{ow}, one run of {lout} points)",
                node.name
            ));
        }
        patch.apply(model).map_err(rt)?;
    }
    // Fuse FlatRows + MaxPool2x2 into one strided pool.
    let flats: Vec<usize> = model
        .nodes
        .iter()
        .filter(|n| n.op_is::<FlatRows>())
        .map(|n| n.id)
        .collect();
    for id in flats {
        let node = &model.nodes[id];
        let Some(fr) = node.op_as::<FlatRows>().cloned() else {
            continue;
        };
        let [succ] = node.outputs[0].successors.as_slice() else {
            continue;
        };
        let next = &model.nodes[succ.node];
        if !next.op_is::<MaxPool2x2>()
            || model
                .output_outlets()
                .map_err(rt)?
                .contains(&OutletId::new(id, 0))
        {
            continue;
        }
        let mut patch = TypedModelPatch::new("flat-rows-pool");
        let x = patch.tap_model(model, node.inputs[0]).map_err(rt)?;
        let out = patch
            .wire_node(&next.name, FlatRows { pool: true, ..fr }, &[x])
            .map_err(rt)?[0];
        patch
            .shunt_outside(model, next.id.into(), out)
            .map_err(rt)?;
        applied.push(format!("flat-rows-pool: {} + {}", node.name, next.name));
        patch.apply(model).map_err(rt)?;
    }
    // Fuse the monotone activation that follows a FlatRows pool.
    let pools: Vec<usize> = model
        .nodes
        .iter()
        .filter(|n| {
            n.op_as::<FlatRows>()
                .is_some_and(|f| f.pool && f.act.is_none())
        })
        .map(|n| n.id)
        .collect();
    for id in pools {
        let node = &model.nodes[id];
        let Some(fr) = node.op_as::<FlatRows>().cloned() else {
            continue;
        };
        let Some((act_id, act)) = following_act(model, node) else {
            continue;
        };
        let next = &model.nodes[act_id];
        let mut patch = TypedModelPatch::new("flat-rows-pool-act");
        let x = patch.tap_model(model, node.inputs[0]).map_err(rt)?;
        let op = FlatRows {
            act: Some(act),
            ..fr
        };
        let out = patch.wire_node(&next.name, op, &[x]).map_err(rt)?[0];
        patch
            .shunt_outside(model, next.id.into(), out)
            .map_err(rt)?;
        applied.push(format!("flat-rows-pool-act: {} + {}", node.name, next.name));
        patch.apply(model).map_err(rt)?;
    }
    Ok(applied)
}

fn direct_conv(model: &mut TypedModel, rw: Rewrites) -> Result<Vec<String>, ModelError> {
    use tract_onnx::tract_core::ops::cnn::conv::DirectSpatialConv;
    use tract_onnx::tract_core::ops::cnn::wire_reshape_bias_for_bin;
    let mut applied = Vec::new();
    if tract_onnx::tract_core::tract_linalg::routines::conv_w4_f32().is_none() {
        return Ok(applied);
    }
    let convs: Vec<usize> = model
        .nodes
        .iter()
        .filter(|n| n.op_is::<Conv>())
        .map(|n| n.id)
        .collect();
    for id in convs {
        let node = &model.nodes[id];
        let Some(conv) = node.op_as::<Conv>() else {
            continue;
        };
        let x_fact = model.outlet_fact(node.inputs[0]).map_err(rt)?.clone();
        let Some(x_shape) = x_fact.shape.as_concrete().map(|s| s.to_vec()) else {
            continue;
        };
        let kvol: usize = conv.pool_spec.kernel_shape.iter().product();
        let k = conv.input_channels() * kvol;
        let Ok(out_shape) = conv.pool_spec.output_shape(&x_shape) else {
            continue;
        };
        let out_w = out_shape.hw_dims().last().copied().unwrap_or(0);
        let eligible = conv.q_params.is_none()
            && x_fact.datum_type == f32::datum_type()
            && conv.pool_spec.data_format == DataFormat::NCHW
            && conv.group == 1
            && conv.pool_spec.rank() == 2
            && node.inputs.len() == 3
            && kvol >= 2
            && k <= rw.direct_conv_max_k
            && conv.pool_spec.stride(1) <= 2
            && conv.output_channels() % 4 == 0
            && out_w >= rw.direct_conv_min_w;
        if !eligible {
            continue;
        }
        let mut patch = TypedModelPatch::new("direct-spatial-conv");
        let inputs = patch.taps(model, &node.inputs).map_err(rt)?;
        let geo = conv
            .pool_spec
            .compute_geo(&x_fact.shape)
            .and_then(|g| g.to_concrete(&x_shape).map(|c| c.into_owned()))
            .map_err(rt)?;
        let kernel = conv
            .wire_kernel_as_g_o_ihw(&mut patch, &node.name, inputs[1])
            .map_err(rt)?;
        let c_axis = conv
            .pool_spec
            .data_format
            .shape(&x_shape)
            .map_err(rt)?
            .c_axis();
        let bias = wire_reshape_bias_for_bin(
            &mut patch,
            &node.name,
            inputs[2],
            x_fact.rank(),
            c_axis,
            conv.output_channels(),
        )
        .map_err(rt)?[0];
        let op = DirectSpatialConv::new(geo.patch, geo.input_shape, geo.output_shape);
        let out = patch
            .wire_node(&node.name, op, &[inputs[0], kernel[0], bias])
            .map_err(rt)?[0];
        patch.shunt_outside(model, id.into(), out).map_err(rt)?;
        applied.push(format!(
            "direct-spatial-conv: {} (K = {k}, out W = {out_w})",
            node.name
        ));
        patch.apply(model).map_err(rt)?;
    }
    Ok(applied)
}

/// `a > b ? a : b`: one `maxps`, unlike `f32::max` (NaN rules). Inputs are finite here.
#[inline(always)]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// 2x2/stride-2 max-pool of one plane whose rows lie `rs` apart, into `dst` (`oh` rows of `ow`).
/// Written with plain indices, pairs first within each row: measured 24 µs on conv1's output
/// against 35-45 µs for a vertical-max-then-pairs loop (the vectoriser handles this form).
fn pool_plane(plane: &[f32], rs: usize, ow: usize, dst: &mut [f32]) {
    for (oy, drow) in dst.chunks_exact_mut(ow).enumerate() {
        let r0 = &plane[2 * oy * rs..][..2 * ow];
        let r1 = &plane[(2 * oy + 1) * rs..][..2 * ow];
        for j in 0..ow {
            let a = fmax(r0[2 * j], r0[2 * j + 1]);
            let b = fmax(r1[2 * j], r1[2 * j + 1]);
            drow[j] = fmax(a, b);
        }
    }
}

/// A monotone activation fused into a pool: tract's own element-wise op (same numerics as the
/// node it replaces), or `max(x, c)` (relu as decluttered by tract).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoolAct {
    /// An element-wise tract op (tanh, leaky relu, sigmoid...).
    ElementWise(ElementWiseOp),
    /// `max(x, c)`, `c` stored as its bits (ops must be `Eq`).
    MaxConst(u32),
}

impl PoolAct {
    fn apply(&self, t: &mut Tensor) -> TractResult<()> {
        match self {
            PoolAct::ElementWise(op) => op.0.eval_in_place(t, None),
            PoolAct::MaxConst(bits) => {
                let c = f32::from_bits(*bits);
                let mut v = t.try_as_plain_ram_mut()?;
                for x in v.as_slice_mut::<f32>()? {
                    *x = fmax(*x, c);
                }
                Ok(())
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Custom op: 2x2 / stride 2 max-pool, NCHW f32, no padding (floor).
// ---------------------------------------------------------------------------------------------

/// 2x2, stride-2, unpadded NCHW f32 max-pool. Bit-identical to tract's `MaxPool` for finite
/// inputs, ~18x faster on 32x98x98 (tract's fast path vectorises stride 1 only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MaxPool2x2;

impl Op for MaxPool2x2 {
    fn name(&self) -> StaticName {
        "MaxPool2x2".into()
    }

    fn as_typed(&self) -> Option<&dyn TypedOp> {
        Some(self)
    }
}

impl EvalOp for MaxPool2x2 {
    fn eval_out_of_plan(&self, inputs: TVec<TValue>) -> TractResult<Option<TVec<TValue>>> {
        Ok(Some(EvalOp::eval(
            self,
            &EvalContext::out_of_plan(),
            inputs,
        )?))
    }

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs.first().context("MaxPool2x2 needs one input")?;
        let shape = input.shape();
        anyhow::ensure!(shape.len() == 4, "MaxPool2x2 needs NCHW, got {shape:?}");
        let (n, c, h, w) = (shape[0], shape[1], shape[2], shape[3]);
        let (oh, ow) = (h / 2, w / 2);
        anyhow::ensure!(
            oh > 0 && ow > 0,
            "MaxPool2x2 needs at least 2x2, got {shape:?}"
        );
        let view = input.try_as_plain_ram()?;
        let x = view.as_slice::<f32>()?;
        let mut out = vec![0.0f32; n * c * oh * ow];
        for (plane, dst) in x.chunks_exact(h * w).zip(out.chunks_exact_mut(oh * ow)) {
            pool_plane(plane, w, ow, dst);
        }
        let t = tract_ndarray::Array4::from_shape_vec((n, c, oh, ow), out)?;
        Ok(tvec!(t.into_tensor().into_tvalue()))
    }
}

impl TypedOp for MaxPool2x2 {
    fn as_op(&self) -> &dyn Op {
        self
    }

    fn as_op_mut(&mut self) -> &mut dyn Op {
        self
    }

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let x = inputs.first().context("MaxPool2x2 needs one input")?;
        let s = x
            .shape
            .as_concrete()
            .context("MaxPool2x2 needs a concrete shape")?;
        anyhow::ensure!(s.len() == 4, "MaxPool2x2 needs NCHW");
        Ok(tvec!(x.datum_type.fact([s[0], s[1], s[2] / 2, s[3] / 2])))
    }
}

// ---------------------------------------------------------------------------------------------
// Custom op: rows of a flattened conv output back to NCHW, optionally 2x2/2 max-pooled.
// ---------------------------------------------------------------------------------------------

/// Input `[1, C, 1, L]`: per channel, `rows` rows of `row_stride` values (the last row may be
/// short by `row_stride - width`), of which the first `width` are valid. Output NCHW
/// `[1, C, rows, width]`, or with `pool` its 2x2/stride-2 max-pool `[1, C, rows/2, width/2]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FlatRows {
    /// Valid rows.
    pub rows: usize,
    /// Distance between two rows in the input.
    pub row_stride: usize,
    /// Valid values per row.
    pub width: usize,
    /// Whether to max-pool 2x2/2 on the way.
    pub pool: bool,
    /// A monotone activation applied to the output.
    pub act: Option<PoolAct>,
}

impl FlatRows {
    fn out_hw(&self) -> (usize, usize) {
        if self.pool {
            (self.rows / 2, self.width / 2)
        } else {
            (self.rows, self.width)
        }
    }
}

impl Op for FlatRows {
    fn name(&self) -> StaticName {
        if self.pool {
            if self.act.is_some() {
                "FlatRowsMaxPool2x2Act".into()
            } else {
                "FlatRowsMaxPool2x2".into()
            }
        } else {
            "FlatRows".into()
        }
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("{self:?}")])
    }

    fn as_typed(&self) -> Option<&dyn TypedOp> {
        Some(self)
    }
}

impl EvalOp for FlatRows {
    fn eval_out_of_plan(&self, inputs: TVec<TValue>) -> TractResult<Option<TVec<TValue>>> {
        Ok(Some(EvalOp::eval(
            self,
            &EvalContext::out_of_plan(),
            inputs,
        )?))
    }

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs.first().context("FlatRows needs one input")?;
        let shape = input.shape();
        anyhow::ensure!(
            shape.len() == 4 && shape[0] == 1 && shape[2] == 1,
            "FlatRows input {shape:?}"
        );
        let (c, l) = (shape[1], shape[3]);
        let (rs, w) = (self.row_stride, self.width);
        anyhow::ensure!(
            w <= rs && self.rows > 0 && (self.rows - 1) * rs + w <= l,
            "FlatRows {self:?} does not fit rows of {l}"
        );
        let view = input.try_as_plain_ram()?;
        let x = view.as_slice::<f32>()?;
        let (oh, ow) = self.out_hw();
        anyhow::ensure!(l > 0 && oh > 0 && ow > 0, "FlatRows {self:?}: empty output");
        let mut out = vec![0.0f32; c * oh * ow];
        for (plane, dst) in x.chunks_exact(l).zip(out.chunks_exact_mut(oh * ow)) {
            if self.pool {
                pool_plane(plane, rs, ow, dst);
            } else {
                for (oy, drow) in dst.chunks_exact_mut(ow).enumerate() {
                    drow.copy_from_slice(&plane[oy * rs..][..ow]);
                }
            }
        }
        let mut t = tract_ndarray::Array4::from_shape_vec((1, c, oh, ow), out)?.into_tensor();
        if let Some(act) = &self.act {
            act.apply(&mut t)?;
        }
        let t = t;
        Ok(tvec!(t.into_tvalue()))
    }
}

impl TypedOp for FlatRows {
    fn as_op(&self) -> &dyn Op {
        self
    }

    fn as_op_mut(&mut self) -> &mut dyn Op {
        self
    }

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let x = inputs.first().context("FlatRows needs one input")?;
        let s = x
            .shape
            .as_concrete()
            .context("FlatRows needs a concrete shape")?;
        anyhow::ensure!(s.len() == 4, "FlatRows needs [1, C, 1, L]");
        let (oh, ow) = self.out_hw();
        Ok(tvec!(x.datum_type.fact([s[0], s[1], oh, ow])))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::model::onnx::{self, Activation, GoldenPair, TrailNetWeights};
    use rand::{Rng, SeedableRng};
    use std::path::PathBuf;

    /// A fresh scratch directory under the system temp dir, removed when dropped.
    pub(crate) struct Scratch(PathBuf);

    impl std::ops::Deref for Scratch {
        type Target = Path;
        fn deref(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    pub(crate) fn scratch(name: &str) -> Scratch {
        let d = std::env::temp_dir().join(format!("tello-yaw-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }

    pub(crate) fn shipped() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/yaw-untrained.onnx")
    }

    fn random_input(seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..INPUT_LEN)
            .map(|_| rng.gen_range(-1.0f32..=1.0))
            .collect()
    }

    #[test]
    fn golden_pair_reproduces_in_every_mode() {
        let golden: GoldenPair = serde_json::from_str(
            &std::fs::read_to_string(shipped().with_extension("golden.json")).unwrap(),
        )
        .unwrap();
        for mode in [
            RuntimeMode::Reference,
            RuntimeMode::Stock,
            RuntimeMode::Fast,
        ] {
            let mut m = YawModel::load_with(&shipped(), mode, Rewrites::default()).unwrap();
            assert_eq!(m.contract().sha256, golden.model_sha256);
            let p = m.predict(&golden.input).unwrap();
            assert!(
                (p.y_raw - golden.output).abs() <= 1e-5,
                "{mode:?}: {} vs {}",
                p.y_raw,
                golden.output
            );
        }
    }

    #[test]
    fn rewrites_preserve_outputs_for_every_activation() {
        let dir = scratch("rewrites");
        for (i, act) in [
            Activation::Tanh,
            Activation::Relu,
            Activation::Leaky { alpha: 0.05 },
        ]
        .into_iter()
        .enumerate()
        {
            // A wider init than the shipped model's so every layer's activation matters.
            let w = TrailNetWeights::seeded_uniform(act, 100 + i as u64, 0.15);
            let path = dir.join(format!("m{i}.onnx"));
            let mut c = crate::model::ModelContract::paper_defaults("");
            c.trained = true;
            onnx::write_model(&path, &w, c).unwrap();
            let mut reference =
                YawModel::load_with(&path, RuntimeMode::Reference, Rewrites::default()).unwrap();
            let mut fast = YawModel::load(&path).unwrap();
            let applied = fast.applied_rewrites().join("\n");
            assert_eq!(
                applied.matches("act-after-pool").count(),
                4,
                "{act:?}\n{applied}"
            );
            assert_eq!(applied.matches("maxpool-2x2").count(), 4, "{applied}");
            assert_eq!(applied.matches("flat-conv").count(), 4, "{applied}");
            let pools_done = applied.matches("flat-rows-pool-act:").count()
                + applied.matches("flat-conv-banded").count();
            assert_eq!(pools_done, 4, "{applied}");
            let mut spread = Vec::new();
            for seed in 0..4 {
                let x = random_input(seed);
                let a = reference.predict(&x).unwrap().y_raw;
                let b = fast.predict(&x).unwrap().y_raw;
                let r = w.forward_reference(&x).unwrap();
                assert!(
                    (a - b).abs() <= 1e-5,
                    "{act:?} seed {seed}: reference {a} fast {b}"
                );
                assert!(
                    (a - r).abs() <= 1e-5,
                    "{act:?} seed {seed}: tract {a} rust {r}"
                );
                spread.push(a);
            }
            // The test means something only if outputs differ between inputs.
            let lo = spread.iter().cloned().fold(f32::MAX, f32::min);
            let hi = spread.iter().cloned().fold(f32::MIN, f32::max);
            assert!(
                hi - lo > 1e-4,
                "{act:?}: outputs do not depend on input: {spread:?}"
            );
        }
    }

    #[test]
    fn each_rewrite_alone_preserves_outputs() {
        let dir = scratch("rewrites-alone");
        let w = TrailNetWeights::seeded_uniform(Activation::Leaky { alpha: 0.05 }, 5, 0.15);
        let path = dir.join("m.onnx");
        onnx::write_model(&path, &w, crate::model::ModelContract::paper_defaults("")).unwrap();
        let off = Rewrites {
            act_after_pool: false,
            custom_pool: false,
            direct_conv_max_k: 0,
            direct_conv_min_w: 40,
            flat_conv: false,
            band_bytes: 0,
        };
        let x = random_input(9);
        let want = w.forward_reference(&x).unwrap();
        for rw in [
            Rewrites {
                act_after_pool: true,
                ..off
            },
            Rewrites {
                custom_pool: true,
                ..off
            },
            Rewrites {
                direct_conv_max_k: 512,
                ..off
            },
            Rewrites {
                flat_conv: true,
                ..off
            },
            Rewrites {
                flat_conv: true,
                custom_pool: true,
                ..off
            },
            Rewrites {
                flat_conv: true,
                custom_pool: true,
                band_bytes: 64 * 1024,
                ..off
            },
            Rewrites {
                flat_conv: true,
                custom_pool: true,
                act_after_pool: true,
                band_bytes: 64 * 1024,
                ..off
            },
        ] {
            let mut m = YawModel::load_with(&path, RuntimeMode::Fast, rw).unwrap();
            let got = m.predict(&x).unwrap().y_raw;
            assert!((got - want).abs() <= 1e-5, "{rw:?}: {got} vs {want}");
        }
    }

    #[test]
    fn predict_rejects_bad_tensors() {
        let mut m = YawModel::load(&shipped()).unwrap();
        assert!(matches!(
            m.predict(&[0.0; 10]),
            Err(ModelError::BadInput(_))
        ));
        let mut x = vec![0.0; INPUT_LEN];
        x[17] = f32::NAN;
        assert!(matches!(m.predict(&x), Err(ModelError::BadInput(_))));
    }

    #[test]
    fn prediction_follows_the_contract() {
        let m = YawModel::load(&shipped()).unwrap();
        let p = m.interpret(-0.5);
        assert_eq!((p.degrees, p.yaw_error_deg), (60.0, 30.0)); // way out right: turn clockwise
        let p = m.interpret(1.7);
        assert_eq!((p.y, p.degrees, p.yaw_error_deg), (1.0, 150.0, -60.0));
    }
}
