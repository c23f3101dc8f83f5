//! Load-time graph rewrites of the decluttered model (docs/PERFORMANCE.md, "Inference"):
//! activation after pool, the custom 2x2 pool, forced direct and flat-row convolutions, the own
//! convolution kernel, and the fusions of pools and activations into them.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::{AxisOp, TypedModelPatch};
use tract_onnx::tract_core::ops::binary::TypedBinOp;
use tract_onnx::tract_core::ops::cnn::{Conv, MaxPool, PaddingSpec};
use tract_onnx::tract_core::ops::einsum::EinSum;
use tract_onnx::tract_core::ops::element_wise::ElementWiseOp;
use tract_onnx::tract_core::ops::nn::DataFormat;
use tract_onnx::tract_core::ops::nn::{Reduce, Reducer, Softmax, SoftmaxKind};

use super::ModelError;
use crate::kernels::pconv::{Conv2dGeometry, PointConv};
use crate::kernels::{conv::FlatConv, Isa};

use super::ops::{DenseTailOp, FlatConvOp, FlatRows, MaxPool2x2, PointConvOp, PoolAct, TailStep};
use super::runtime::{rt, Rewrites};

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
        applied.extend(flat_conv(model, rw.band_bytes, rw.own_conv_kernel)?);
    }
    if rw.point_conv {
        applied.extend(point_conv(model)?);
    }
    if rw.direct_conv_max_k > 0 {
        applied.extend(direct_conv(model, rw)?);
    }
    if rw.dense_tail {
        applied.extend(dense_tail(model)?);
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

/// Replaces node `id` and its only successor by one op (what `fused` makes of that successor),
/// fed from `id`'s first input; nothing when `id` has another successor or is a model output,
/// or `fused` declines. Returns the line for `applied_rewrites`.
fn fuse_with_successor<O: TypedOp>(
    model: &mut TypedModel,
    id: usize,
    what: &str,
    fused: impl FnOnce(&TypedNode) -> Option<O>,
) -> Result<Option<String>, ModelError> {
    let node = &model.nodes[id];
    let [succ] = node.outputs[0].successors.as_slice() else {
        return Ok(None);
    };
    let next = &model.nodes[succ.node];
    if model
        .output_outlets()
        .map_err(rt)?
        .contains(&OutletId::new(id, 0))
    {
        return Ok(None);
    }
    let Some(op) = fused(next) else {
        return Ok(None);
    };
    let mut patch = TypedModelPatch::new(what);
    let x = patch.tap_model(model, node.inputs[0]).map_err(rt)?;
    let out = patch.wire_node(&next.name, op, &[x]).map_err(rt)?[0];
    patch
        .shunt_outside(model, next.id.into(), out)
        .map_err(rt)?;
    let line = format!("{what}: {} + {}", node.name, next.name);
    patch.apply(model).map_err(rt)?;
    Ok(Some(line))
}

/// The ids of the nodes whose op is an `O`, in graph order.
fn ids_of<O: Op>(model: &TypedModel) -> Vec<usize> {
    model
        .nodes
        .iter()
        .filter(|n| n.op_is::<O>())
        .map(|n| n.id)
        .collect()
}

fn act_after_pool(model: &mut TypedModel) -> Result<Vec<String>, ModelError> {
    let mut applied = Vec::new();
    let pools: Vec<usize> = ids_of::<MaxPool>(model);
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
    let pools: Vec<usize> = ids_of::<MaxPool>(model);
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
    own_kernel: bool,
) -> Result<Vec<String>, ModelError> {
    let mut applied = Vec::new();
    if tract_onnx::tract_core::tract_linalg::routines::conv_w4_f32().is_none() {
        return Ok(applied);
    }
    for id in ids_of::<Conv>(model) {
        applied.extend(flat_conv_node(model, id, band_bytes, own_kernel)?);
    }
    applied.extend(fuse_flat_rows(model)?);
    Ok(applied)
}

/// Rewrites one plain convolution as a flat-rows convolution (banded with its 2x2 pool when
/// the output would not stay in L2), or leaves it (`None`) when its geometry does not fit.
fn flat_conv_node(
    model: &mut TypedModel,
    id: usize,
    band_bytes: usize,
    own_kernel: bool,
) -> Result<Option<String>, ModelError> {
    use tract_onnx::tract_core::ops::array::{Slice, TypedConcat};
    use tract_onnx::tract_core::ops::cnn::wire_reshape_bias_for_bin;
    let node = &model.nodes[id];
    let Some([c, h, w, o, kh, kw]) = plain_conv_geometry(model, node) else {
        return Ok(None);
    };
    let Some(conv) = node.op_as::<Conv>() else {
        return Ok(None);
    };
    let (oh, ow) = (h - kh + 1, w - kw + 1);
    let lin = h * w;
    let lout = oh * w - (kw - 1);
    let Some(whole) = flat_direct_conv(c, lin, o, lout, (kh, kw), w)? else {
        return Ok(None);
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
    let note;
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
        note = format!(
            "flat-conv-banded: {} ({c}x{h}x{w} -> {o}x{oh}x{ow}) + {}{} in {n_bands} bands of \
             {band_rows} rows",
            node.name,
            model.nodes[pool_id].name,
            act.as_ref().map_or(String::new(), |(a, _)| format!(
                " + {}",
                model.nodes[*a].name
            )),
        );
    } else {
        let own = own_kernel
            .then(|| own_flat_conv(model, node, (c, lin), (o, lout), (kh, kw), w))
            .flatten();
        let used_own = own.is_some();
        let y = match own {
            Some(op) => patch.wire_node(format!("{}.flat", node.name), op, &[x]),
            None => patch.wire_node(format!("{}.flat", node.name), whole, &[x, kernel[0], bias]),
        }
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
        note = format!(
            "flat-conv: {} ({c}x{h}x{w} -> {o}x{oh}x{ow}, one run of {lout} points, {})",
            node.name,
            if used_own {
                format!("own {} kernel", Isa::selected().name())
            } else {
                "tract's direct kernel".to_string()
            }
        );
    }
    patch.apply(model).map_err(rt)?;
    Ok(Some(note))
}

/// Fuses FlatRows with the 2x2 pool and the monotone activation that follow it, and each
/// own-kernel convolution with its FlatRows.
fn fuse_flat_rows(model: &mut TypedModel) -> Result<Vec<String>, ModelError> {
    let mut applied = Vec::new();
    // Fuse FlatRows + MaxPool2x2 into one strided pool.
    for id in ids_of::<FlatRows>(model) {
        let Some(fr) = model.nodes[id].op_as::<FlatRows>().cloned() else {
            continue;
        };
        let pool = |next: &TypedNode| {
            next.op_is::<MaxPool2x2>()
                .then_some(FlatRows { pool: true, ..fr })
        };
        applied.extend(fuse_with_successor(model, id, "flat-rows-pool", pool)?);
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
    // Fuse each own-kernel convolution with the FlatRows op that is its only successor.
    for id in ids_of::<FlatConvOp>(model) {
        let own = model.nodes[id].op_as::<FlatConvOp>();
        let Some(op) = own.filter(|o| o.rows.is_none()).cloned() else {
            continue;
        };
        let rows = |next: &TypedNode| {
            let rows = next.op_as::<FlatRows>().cloned()?;
            Some(FlatConvOp {
                rows: Some(rows),
                ..op
            })
        };
        applied.extend(fuse_with_successor(model, id, "flat-conv-rows", rows)?);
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
    let convs: Vec<usize> = ids_of::<Conv>(model);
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

/// The own-kernel form of a flat convolution, when its weights and bias are constants and the
/// CPU has a vector path (with only the scalar path, tract's kernel is faster).
fn own_flat_conv(
    model: &TypedModel,
    node: &TypedNode,
    (c, lin): (usize, usize),
    (o, lout): (usize, usize),
    (kh, kw): (usize, usize),
    w: usize,
) -> Option<FlatConvOp> {
    if Isa::selected() == Isa::Scalar {
        return None;
    }
    let konst = |i: usize| model.outlet_fact(*node.inputs.get(i)?).ok()?.konst.clone();
    let (kernel, bias) = (konst(1)?, konst(2)?);
    let (kernel, bias) = (kernel.as_plain_ram()?, bias.as_plain_ram()?);
    let weights = kernel.as_slice::<f32>().ok()?;
    let bias = bias.as_slice::<f32>().ok()?;
    let bias = match bias.len() {
        1 => vec![bias[0]; o],
        n if n == o => bias.to_vec(),
        _ => return None,
    };
    let offsets: Vec<usize> = (0..kh)
        .flat_map(|ky| (0..kw).map(move |kx| ky * w + kx))
        .collect();
    // Rows (the wrapped columns skipped) where the channel-vectorised kernel then runs.
    let conv = FlatConv::new(weights, &bias, (c, lin), (o, lout), &offsets)
        .and_then(|conv| match conv.channel_kernel_applies() {
            true => conv.with_rows(w, (w + 1).saturating_sub(kw)),
            false => Ok(conv),
        })
        .ok()?;
    Some(FlatConvOp {
        conv: std::sync::Arc::new(conv),
        rows: None,
    })
}

/// The geometry of a strided or zero-padded convolution for [`PointConv`]: f32, NCHW, batch 1,
/// concrete shape, group 1, dilation 1, the same stride on both axes, OIHW constant kernel and
/// constant bias, output channels a multiple of 16. `None` for the plain (stride 1, unpadded)
/// ones, which `flat_conv` takes.
fn point_conv_geometry(model: &TypedModel, node: &TypedNode) -> Option<(Conv2dGeometry, usize)> {
    let conv = node.op_as::<Conv>()?;
    let x_fact = model.outlet_fact(node.inputs[0]).ok()?;
    let s = x_fact.shape.as_concrete()?;
    let spec = &conv.pool_spec;
    let k = &spec.kernel_shape;
    let o = conv.output_channels();
    let ok = conv.q_params.is_none()
        && x_fact.datum_type == f32::datum_type()
        && spec.data_format == DataFormat::NCHW
        && conv.group == 1
        && conv.kernel_fmt == tract_onnx::tract_core::ops::cnn::KernelFormat::OIHW
        && k.len() == 2
        && s.len() == 4
        && s[0] == 1
        && node.inputs.len() == 3
        && spec.dilations().iter().all(|&d| d == 1)
        && spec.stride(0) == spec.stride(1)
        && o.is_multiple_of(16);
    if !ok {
        return None;
    }
    let kernel_oihw = model
        .outlet_fact(node.inputs[1])
        .ok()?
        .shape
        .as_concrete()
        .is_some_and(|ks| ks == [o, conv.input_channels(), k[0], k[1]]);
    let pads = spec.computed_padding(&[s[2], s[3]]);
    if !kernel_oihw || pads.len() != 2 || conv.input_channels() != s[1] {
        return None;
    }
    let geo = Conv2dGeometry {
        input: (s[1], s[2], s[3]),
        kernel: (k[0], k[1]),
        stride: spec.stride(0),
        pad: (
            pads[0].pad_before,
            pads[0].pad_after,
            pads[1].pad_before,
            pads[1].pad_after,
        ),
    };
    let plain = geo.stride == 1 && geo.pad == (0, 0, 0, 0);
    let same_output = geo.output_hw() == Some((pads[0].convoluted, pads[1].convoluted));
    (!plain && same_output).then_some((geo, o))
}

/// Is the activation after a convolution exactly a relu (`max(x, 0)` or tract's `Relu`)?
fn is_relu(act: &PoolAct) -> bool {
    match act {
        PoolAct::MaxConst(bits) => f32::from_bits(*bits) == 0.0,
        PoolAct::ElementWise(ew) => ew.0.name() == "Relu",
    }
}

/// Replaces strided or zero-padded convolutions (the small network's 3x3/2 pad-1 layers) by
/// [`PointConvOp`] on the project's point kernel, fusing the relu that follows. Only where the
/// CPU has a vector path for the shape (with the scalar path tract is faster).
pub(crate) fn point_conv(model: &mut TypedModel) -> Result<Vec<String>, ModelError> {
    let mut applied = Vec::new();
    let isa = Isa::selected();
    if isa == Isa::Scalar {
        return Ok(applied);
    }
    for id in ids_of::<Conv>(model) {
        let node = &model.nodes[id];
        let Some((geo, o)) = point_conv_geometry(model, node) else {
            continue;
        };
        let konst = |i: usize| model.outlet_fact(*node.inputs.get(i)?).ok()?.konst.clone();
        let (Some(kernel), Some(bias)) = (konst(1), konst(2)) else {
            continue;
        };
        let (Some(kernel), Some(bias)) = (kernel.as_plain_ram(), bias.as_plain_ram()) else {
            continue;
        };
        let (Ok(weights), Ok(bias)) = (kernel.as_slice::<f32>(), bias.as_slice::<f32>()) else {
            continue;
        };
        let bias = match bias.len() {
            1 => vec![bias[0]; o],
            n if n == o => bias.to_vec(),
            _ => continue,
        };
        let relu = following_act(model, node).filter(|(_, a)| is_relu(a));
        let Ok(conv) = PointConv::conv2d(weights, &bias, o, geo, relu.is_some()) else {
            continue;
        };
        if !conv.vectorised_on(isa) {
            continue;
        }
        let replaced = relu.as_ref().map_or(id, |(a, _)| *a);
        let name = model.nodes[replaced].name.clone();
        let line = format!(
            "point-conv: {}{} ({:?} -> {o}, stride {}, pad {:?}, own {} kernel)",
            node.name,
            relu.as_ref().map_or(String::new(), |(a, _)| format!(
                " + {}",
                model.nodes[*a].name
            )),
            geo.input,
            geo.stride,
            geo.pad,
            isa.name()
        );
        let mut patch = TypedModelPatch::new("point-conv");
        let x = patch.tap_model(model, node.inputs[0]).map_err(rt)?;
        let op = PointConvOp {
            conv: std::sync::Arc::new(conv),
            input_padded: false,
        };
        let out = patch.wire_node(name, op, &[x]).map_err(rt)?[0];
        patch
            .shunt_outside(model, replaced.into(), out)
            .map_err(rt)?;
        patch.apply(model).map_err(rt)?;
        applied.push(line);
    }
    applied.extend(point_conv_hwc(model)?);
    Ok(applied)
}

/// Between two [`PointConvOp`]s (the first's only successor is the second), the tensor goes in
/// HWC order: the first stores each point's channels as whole vectors, inside the zero border
/// of the second's padding, and the second reads that buffer as its padded input (no copy); the
/// values are the same bits (the kernel sums in the same order in every layout).
fn point_conv_hwc(model: &mut TypedModel) -> Result<Vec<String>, ModelError> {
    let mut applied = Vec::new();
    let outputs = model.output_outlets().map_err(rt)?.to_vec();
    for id in ids_of::<PointConvOp>(model) {
        let node = &model.nodes[id];
        let [succ] = node.outputs[0].successors.as_slice() else {
            continue;
        };
        let next_id = succ.node;
        let (Some(a), Some(b)) = (
            node.op_as::<PointConvOp>(),
            model.nodes[next_id].op_as::<PointConvOp>(),
        ) else {
            continue;
        };
        if succ.slot != 0 || outputs.contains(&OutletId::new(id, 0)) {
            continue;
        }
        // The first writes HWC inside the second's zero border; the second reads it as is.
        let next_pad = b.conv.geometry().pad;
        let first = (*a.conv)
            .clone()
            .with_layout(a.conv.layout().0, true)
            .and_then(|c| c.with_output_padding(next_pad))
            .map(|conv| PointConvOp {
                conv: std::sync::Arc::new(conv),
                input_padded: a.input_padded,
            });
        let second = (*b.conv)
            .clone()
            .with_layout(true, b.conv.layout().1)
            .map(|conv| PointConvOp {
                conv: std::sync::Arc::new(conv),
                input_padded: true,
            });
        let (Ok(a), Ok(b)) = (first, second) else {
            continue;
        };
        if a.conv.output_len() != b.conv.input_len() {
            continue;
        }
        let line = format!(
            "point-conv-hwc: {} -> {}",
            node.name, model.nodes[next_id].name
        );
        for (nid, op) in [(id, a), (next_id, b)] {
            let input = model
                .outlet_fact(model.nodes[nid].inputs[0])
                .map_err(rt)?
                .clone();
            let fact = op.output_facts(&[&input]).map_err(rt)?.remove(0);
            model.nodes[nid].op = Box::new(op);
            model.nodes[nid].outputs[0].fact = fact;
        }
        applied.push(line);
    }
    Ok(applied)
}

// ---------------------------------------------------------------------------------------------
// The dense tail
// ---------------------------------------------------------------------------------------------

/// The one input of `node` that is not a constant, with its slot.
fn single_variable_input(model: &TypedModel, node: &TypedNode) -> Option<(usize, OutletId)> {
    let mut var = None;
    for (slot, &i) in node.inputs.iter().enumerate() {
        if model.outlet_fact(i).ok()?.konst.is_none() {
            if var.is_some() {
                return None;
            }
            var = Some((slot, i));
        }
    }
    var
}

/// The concrete shape of an outlet.
fn concrete_shape(model: &TypedModel, outlet: OutletId) -> Option<Vec<usize>> {
    Some(
        model
            .outlet_fact(outlet)
            .ok()?
            .shape
            .as_concrete()?
            .to_vec(),
    )
}

/// The f32 values of the constant at `outlet`, all finite.
fn finite_const(model: &TypedModel, outlet: OutletId) -> Option<Vec<f32>> {
    let k = model.outlet_fact(outlet).ok()?.konst.clone()?;
    let view = k.as_plain_ram()?;
    let v = view.as_slice::<f32>().ok()?.to_vec();
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// The matrix `[outputs, inputs]` (row-major over the variable input's and the output's
/// row-major orders) of an einsum of the variable input with the constant `w`: every product
/// the einsum sums, placed where it lands.
fn einsum_matrix(
    op: &EinSum,
    var_slot: usize,
    x: &[usize],
    w_shape: &[usize],
    w: &[f32],
    out: &[usize],
) -> Option<Vec<f32>> {
    if op.q_params.is_some() || op.operating_dt != f32::datum_type() || var_slot > 1 {
        return None;
    }
    let w_slot = 1 - var_slot;
    let strides = |s: &[usize]| -> Vec<usize> {
        let mut st = vec![1; s.len()];
        for i in (0..s.len().saturating_sub(1)).rev() {
            st[i] = st[i + 1] * s[i + 1];
        }
        st
    };
    let (sx, sw, so) = (strides(x), strides(w_shape), strides(out));
    // Per axis: its size and its stride in x, w and the output (0 where it is absent).
    let mut axes = Vec::new();
    for a in op.axes.iter_all_axes() {
        let at = |positions: Option<&TVec<usize>>| -> Option<Option<usize>> {
            match positions?.as_slice() {
                [] => Some(None),
                [p] => Some(Some(*p)),
                _ => None,
            }
        };
        let (px, pw, po) = (
            at(a.inputs.get(var_slot))?,
            at(a.inputs.get(w_slot))?,
            at(a.outputs.first())?,
        );
        let sizes: Vec<usize> = [(px, x), (pw, w_shape), (po, out)]
            .iter()
            .filter_map(|(p, s)| p.map(|p| s.get(p).copied()))
            .collect::<Option<_>>()?;
        let size = *sizes.first()?;
        if sizes.iter().any(|&s| s != size) {
            return None;
        }
        let stride = |p: Option<usize>, st: &[usize]| p.map_or(0, |p| st[p]);
        axes.push((size, stride(px, &sx), stride(pw, &sw), stride(po, &so)));
    }
    let (n_in, n_out) = (x.iter().product::<usize>(), out.iter().product::<usize>());
    if w.len() != w_shape.iter().product::<usize>() || n_in * n_out > 1 << 24 {
        return None;
    }
    let total: usize = axes.iter().map(|a| a.0).product();
    let mut m = vec![0.0f32; n_in * n_out];
    let mut idx = vec![0usize; axes.len()];
    for _ in 0..total {
        let (mut xi, mut wi, mut oi) = (0, 0, 0);
        for (&i, &(_, a, b, c)) in idx.iter().zip(&axes) {
            xi += i * a;
            wi += i * b;
            oi += i * c;
        }
        m[oi * n_in + xi] += w[wi];
        for (i, a) in idx.iter_mut().zip(&axes).rev() {
            *i += 1;
            if *i < a.0 {
                break;
            }
            *i = 0;
        }
    }
    Some(m)
}

/// One node of the tail as a [`TailStep`] (`None` for a reshape, which changes nothing of the
/// flat vector), or `Err` when the node is not one the tail op covers.
fn tail_step(model: &TypedModel, node: &TypedNode, first: bool) -> Result<Option<TailStep>, ()> {
    let (slot, var) = single_variable_input(model, node).ok_or(())?;
    let x = concrete_shape(model, var).ok_or(())?;
    let out = concrete_shape(model, OutletId::new(node.id, 0)).ok_or(())?;
    let konst = |s: usize| finite_const(model, node.inputs[s]);
    if let Some(op) = node.op_as::<AxisOp>() {
        return match op {
            AxisOp::Move(..) => Err(()),
            _ => Ok(None),
        };
    }
    if let Some(r) = node.op_as::<Reduce>() {
        return match (first, &r.reducer, x.as_slice(), r.axes.as_slice()) {
            (true, Reducer::Mean, &[1, c, h, w], &[2, 3]) => Ok(Some(TailStep::MeanPool {
                channels: c,
                plane: h * w,
            })),
            _ => Err(()),
        };
    }
    if let Some(op) = node.op_as::<EinSum>() {
        let w_slot = 1 - slot.min(1);
        if node.inputs.len() != 2 {
            return Err(());
        }
        let w_shape = concrete_shape(model, node.inputs[w_slot]).ok_or(())?;
        let w = konst(w_slot).ok_or(())?;
        let weights = einsum_matrix(op, slot, &x, &w_shape, &w, &out).ok_or(())?;
        return Ok(Some(TailStep::Linear {
            weights,
            inputs: x.iter().product(),
            outputs: out.iter().product(),
        }));
    }
    if let Some(op) = node.op_as::<TypedBinOp>() {
        if node.inputs.len() != 2 || x != out {
            return Err(());
        }
        let b = konst(1 - slot.min(1)).ok_or(())?;
        return match op.0.name() {
            "Add" => Ok(Some(TailStep::Bias(b))),
            "Max" if b.len() == 1 => Ok(Some(TailStep::Act(PoolAct::MaxConst(b[0].to_bits())))),
            _ => Err(()),
        };
    }
    if let Some(ew) = node.op_as::<ElementWiseOp>() {
        return if is_monotone_activation(model, node) && x == out {
            Ok(Some(TailStep::Act(PoolAct::ElementWise(ew.clone()))))
        } else {
            Err(())
        };
    }
    if let Some(sm) = node.op_as::<Softmax>() {
        let rest: usize = (0..x.len())
            .filter(|a| !sm.axes.contains(a))
            .map(|a| x[a])
            .product();
        return if rest == 1 && sm.kind == SoftmaxKind::Softmax && sm.quant_output_dt.is_none() {
            Ok(Some(TailStep::Softmax))
        } else {
            Err(())
        };
    }
    Err(())
}

/// Replaces the longest run of dense-tail nodes ending at the graph's output (global average
/// pool, reshapes, dense layers with bias and activation, a final tanh or softmax) by one
/// [`DenseTailOp`], when it holds at least one dense layer and gives the same outputs as the
/// nodes it replaces on a test input.
pub(crate) fn dense_tail(model: &mut TypedModel) -> Result<Vec<String>, ModelError> {
    let outputs = model.output_outlets().map_err(rt)?.to_vec();
    let [out] = outputs.as_slice() else {
        return Ok(vec![]);
    };
    // Walk back from the output while the nodes are of the tail's kinds and feed only the tail
    // (a pool only as the tail's first step).
    let (mut chain, mut steps) = (Vec::new(), Vec::new());
    let mut id = out.node;
    let input = loop {
        let node = &model.nodes[id];
        let Some((_, var)) = single_variable_input(model, node) else {
            return Ok(vec![]);
        };
        let sole_use = id == out.node || node.outputs[0].successors.len() == 1;
        let is_pool = node.op_is::<Reduce>();
        let step = match tail_step(model, node, is_pool) {
            Ok(step) if sole_use => step,
            _ => break OutletId::new(id, 0),
        };
        chain.push(id);
        steps.extend(step);
        if is_pool {
            break var;
        }
        id = var.node;
    };
    chain.reverse();
    steps.reverse();
    let softmax_last = steps
        .iter()
        .position(|s| *s == TailStep::Softmax)
        .is_none_or(|p| p + 1 == steps.len());
    if !steps.iter().any(|s| matches!(s, TailStep::Linear { .. })) || !softmax_last {
        return Ok(vec![]);
    }
    let (Some(x_shape), Some(output_shape)) =
        (concrete_shape(model, input), concrete_shape(model, *out))
    else {
        return Ok(vec![]);
    };
    let op = DenseTailOp {
        steps,
        input_len: x_shape.iter().product(),
        output_shape,
    };
    if !tail_matches(model, &chain, &x_shape, &op) {
        return Ok(vec![]);
    }
    let line = format!(
        "dense-tail: {} .. {} ({} nodes)",
        model.nodes[chain[0]].name,
        model.nodes[out.node].name,
        chain.len()
    );
    let name = model.nodes[out.node].name.clone();
    let mut patch = TypedModelPatch::new("dense-tail");
    let x = patch.tap_model(model, input).map_err(rt)?;
    let new = patch.wire_node(name, op, &[x]).map_err(rt)?[0];
    patch.shunt_outside(model, *out, new).map_err(rt)?;
    patch.apply(model).map_err(rt)?;
    Ok(vec![line])
}

/// Do the nodes of `chain`, evaluated one by one by tract, and `op` agree on a test input?
fn tail_matches(model: &TypedModel, chain: &[usize], x_shape: &[usize], op: &DenseTailOp) -> bool {
    let n: usize = x_shape.iter().product();
    // A fixed pseudo-random input in [-1, 1].
    let mut s = 0x9e37_79b9_u32;
    let x: Vec<f32> = (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32) * 2.0 - 1.0
        })
        .collect();
    let Ok(mut v) = Tensor::from_shape(x_shape, &x).map(IntoTValue::into_tvalue) else {
        return false;
    };
    for &id in chain {
        let node = &model.nodes[id];
        let Some((slot, _)) = single_variable_input(model, node) else {
            return false;
        };
        let mut inputs = TVec::new();
        for (i, &o) in node.inputs.iter().enumerate() {
            if i == slot {
                inputs.push(v.clone());
            } else {
                match model.outlet_fact(o).ok().and_then(|f| f.konst.clone()) {
                    Some(k) => inputs.push(k.into_tvalue()),
                    None => return false,
                }
            }
        }
        match node.op.eval_out_of_plan(inputs) {
            Ok(Some(mut out)) if !out.is_empty() => v = out.remove(0),
            _ => return false,
        }
    }
    let (Ok(want), Ok(got)) = (
        v.try_as_plain_ram()
            .and_then(|r| r.as_slice::<f32>().map(<[f32]>::to_vec)),
        op.run(&x),
    ) else {
        return false;
    };
    want.len() == got.len()
        && want
            .iter()
            .zip(&got)
            .all(|(a, b)| (a - b).abs() <= 1e-4 * (1.0 + a.abs()))
}
