//! The project's tract ops: a 2x2/stride-2 max-pool, the flat-row unflatten + pool + activation,
//! and the flat-row convolution on the project's own kernel ([`crate::kernels::conv`]).

use anyhow::Context as _;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::{EvalContext, EvalOp, StaticName, TypedOp};
use tract_onnx::tract_core::ops::element_wise::ElementWiseOp;

use crate::kernels::{conv::FlatConv, pconv::PointConv, Isa};

/// The methods of tract's op traits that are the same for every custom op here.
macro_rules! op_methods {
    (op) => {
        fn as_typed(&self) -> Option<&dyn TypedOp> {
            Some(self)
        }
    };
    (eval) => {
        fn eval_out_of_plan(&self, inputs: TVec<TValue>) -> TractResult<Option<TVec<TValue>>> {
            Ok(Some(EvalOp::eval(
                self,
                &EvalContext::out_of_plan(),
                inputs,
            )?))
        }
    };
    (typed) => {
        fn as_op(&self) -> &dyn Op {
            self
        }

        fn as_op_mut(&mut self) -> &mut dyn Op {
            self
        }
    };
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
pub(crate) fn pool_plane(plane: &[f32], rs: usize, ow: usize, dst: &mut [f32]) {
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
    pub(crate) fn apply(&self, t: &mut Tensor) -> TractResult<()> {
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

    op_methods!(op);
}

impl EvalOp for MaxPool2x2 {
    op_methods!(eval);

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
    op_methods!(typed);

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
    pub(crate) fn out_hw(&self) -> (usize, usize) {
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

    op_methods!(op);
}

impl EvalOp for FlatRows {
    op_methods!(eval);

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs.first().context("FlatRows needs one input")?;
        let shape = input.shape();
        anyhow::ensure!(
            shape.len() == 4 && shape[0] == 1 && shape[2] == 1,
            "FlatRows input {shape:?}"
        );
        let view = input.try_as_plain_ram()?;
        let t = self.apply(view.as_slice::<f32>()?, shape[1], shape[3])?;
        Ok(tvec!(t.into_tvalue()))
    }
}

impl FlatRows {
    /// The op on `c` planes of `l` values.
    pub(crate) fn apply(&self, x: &[f32], c: usize, l: usize) -> TractResult<Tensor> {
        let (rs, w) = (self.row_stride, self.width);
        anyhow::ensure!(
            w <= rs && self.rows > 0 && (self.rows - 1) * rs + w <= l && x.len() == c * l,
            "FlatRows {self:?} does not fit {c} planes of {l}"
        );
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
        Ok(t)
    }
}

impl TypedOp for FlatRows {
    op_methods!(typed);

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

// ---------------------------------------------------------------------------------------------
// Custom op: a flat-row convolution on the project's own kernel.
// ---------------------------------------------------------------------------------------------

/// `[1, C, 1, lin]` -> `[1, O, 1, lout]` through [`FlatConv`] (weights inside the op), or with
/// `rows` that [`FlatRows`] applied on the way: the full-size convolution output then lives in
/// a per-thread buffer reused from pass to pass (a fresh 1.27 MB buffer per pass for conv1 made
/// glibc map and fault its pages in on some runs: 1.57 vs 3.1 ms per pass).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FlatConvOp {
    pub(crate) conv: std::sync::Arc<FlatConv>,
    pub(crate) rows: Option<FlatRows>,
}

impl Op for FlatConvOp {
    fn name(&self) -> StaticName {
        if self.rows.is_some() {
            "FlatConvOwnKernelRows".into()
        } else {
            "FlatConvOwnKernel".into()
        }
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("{:?} path", Isa::selected())])
    }

    op_methods!(op);
}

impl EvalOp for FlatConvOp {
    op_methods!(eval);

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs.first().context("FlatConvOp needs one input")?;
        let view = input.try_as_plain_ram()?;
        let x = view.as_slice::<f32>()?;
        let (o, lout) = self.conv.output_shape();
        let t = match &self.rows {
            None => {
                let mut y = vec![0.0f32; o * lout];
                self.conv.run(x, &mut y)?;
                tract_ndarray::Array4::from_shape_vec((1, o, 1, lout), y)?.into_tensor()
            }
            Some(rows) if rows.pool => self.banded_pool(rows, x)?,
            Some(rows) => CONV_SCRATCH.with(|cell| -> TractResult<Tensor> {
                let mut y = cell.borrow_mut();
                y.resize(o * lout, 0.0);
                self.conv.run(x, &mut y[..o * lout])?;
                rows.apply(&y[..o * lout], o, lout)
            })?,
        };
        Ok(tvec!(t.into_tvalue()))
    }
}

/// Output rows per band of a pooled [`FlatConvOp`]: the band's convolution output (o x rows x
/// W floats) stays in L2 until it is pooled (conv1: 32 x 16 x 101 x 4 B = 207 KB). Within noise
/// of one whole-image band (min 1.48 vs 1.50 ms per pass); 8 rows was slower (more masked
/// block tails).
const BAND_ROWS: usize = 16;

impl FlatConvOp {
    /// Convolution + 2x2 pool (+ activation), `BAND_ROWS` output rows at a time.
    fn banded_pool(&self, rows: &FlatRows, x: &[f32]) -> TractResult<Tensor> {
        let (o, lout) = self.conv.output_shape();
        let (rs, w) = (rows.row_stride, rows.width);
        let (oh, ow) = rows.out_hw();
        anyhow::ensure!(
            rows.pool
                && oh > 0
                && ow > 0
                && 2 * ow <= w
                && w <= rs
                && (2 * oh - 1) * rs + 2 * ow <= lout,
            "FlatConvOp rows {rows:?} do not fit {o} planes of {lout}"
        );
        let mut out = vec![0.0f32; o * oh * ow];
        CONV_SCRATCH.with(|cell| -> TractResult<()> {
            let mut band = cell.borrow_mut();
            let mut r0 = 0;
            while r0 < 2 * oh {
                let nr = BAND_ROWS.min(2 * oh - r0);
                // Points of rows r0..r0+nr; the last row of the image is short by the
                // garbage columns, which the pool never reads.
                let start = r0 * rs;
                let end = ((r0 + nr) * rs).min(lout);
                let len = end - start;
                band.resize(o * len, 0.0);
                self.conv
                    .run_points(Isa::selected(), x, &mut band[..o * len], start..end)?;
                for oc in 0..o {
                    let plane = &band[oc * len..][..len];
                    let dst = &mut out[oc * oh * ow..][r0 / 2 * ow..][..nr / 2 * ow];
                    pool_plane(plane, rs, ow, dst);
                }
                r0 += nr;
            }
            Ok(())
        })?;
        let mut t = tract_ndarray::Array4::from_shape_vec((1, o, oh, ow), out)?.into_tensor();
        if let Some(act) = &rows.act {
            act.apply(&mut t)?;
        }
        Ok(t)
    }
}

thread_local! {
    /// The full-size output of a [`FlatConvOp`] with rows, reused by the next pass.
    static CONV_SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl TypedOp for FlatConvOp {
    op_methods!(typed);

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let x = inputs.first().context("FlatConvOp needs one input")?;
        let (o, lout) = self.conv.output_shape();
        Ok(tvec!(match &self.rows {
            None => x.datum_type.fact([1, o, 1, lout]),
            Some(r) => {
                let (oh, ow) = r.out_hw();
                x.datum_type.fact([1, o, oh, ow])
            }
        }))
    }
}

// ---------------------------------------------------------------------------------------------
// Custom op: a strided / zero-padded convolution (+ relu) on the project's point kernel.
// ---------------------------------------------------------------------------------------------

/// NCHW `[1, C, H, W]` -> `[1, O, OH, OW]` through [`PointConv`] (weights, bias, padding and
/// stride inside the op, relu fused when `relu` was set on it): the input is copied once into a
/// per-thread zero-bordered buffer, the output is NCHW directly. With the kernel's HWC layouts
/// ([`PointConv::with_layout`]) the input is `[1, H, W, C]` and/or the output `[1, OH, OW, O]`,
/// the output with the next op's zero border around it ([`PointConv::with_output_padding`]),
/// which that op then reads as is: only between two of these ops, set by the `point-conv-hwc`
/// rewrite.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointConvOp {
    pub(crate) conv: std::sync::Arc<PointConv>,
    /// The input is already the kernel's zero-padded input (the previous [`PointConvOp`]
    /// wrote it with its output padding): no copy.
    pub(crate) input_padded: bool,
}

impl Op for PointConvOp {
    fn name(&self) -> StaticName {
        "PointConvOwnKernel".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "{:?} path, {:?}",
            Isa::selected(),
            self.conv.geometry()
        )])
    }

    op_methods!(op);
}

thread_local! {
    /// The zero-padded input of a [`PointConvOp`], reused by the next pass.
    static PAD_SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl EvalOp for PointConvOp {
    op_methods!(eval);

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs.first().context("PointConvOp needs one input")?;
        let view = input.try_as_plain_ram()?;
        let x = view.as_slice::<f32>()?;
        let (o, _) = self.conv.output_shape();
        let (oh, ow) = self
            .conv
            .output_hw_padded()
            .context("PointConvOp geometry")?;
        let shape = match self.conv.layout().1 {
            false => [1, o, oh, ow],
            true => [1, oh, ow, o],
        };
        // The kernel writes straight into the tensor rather than into a Vec that tract would
        // copy; the output border (the next convolution's padding) is zeroed first, and the
        // kernel writes every other value, so nothing of the tensor is left unwritten.
        #[allow(unsafe_code)]
        // SAFETY: f32 has no invalid values, and every value is written below (the border by
        // `zero_output_border`, the rest by `run_with`, which fails before writing anything
        // when the lengths do not match) before the tensor is read.
        let mut t = unsafe { Tensor::uninitialized::<f32>(&shape)? };
        {
            let mut ram = t.try_as_plain_ram_mut()?;
            let y = ram.as_slice_mut::<f32>()?;
            self.conv.zero_output_border(y);
            if self.input_padded {
                self.conv.run_with(Isa::selected(), x, y)?;
            } else {
                PAD_SCRATCH.with(|cell| -> TractResult<()> {
                    let mut padded = cell.borrow_mut();
                    self.conv.pad_into(x, &mut padded)?;
                    self.conv.run_with(Isa::selected(), &padded, y)?;
                    Ok(())
                })?;
            }
        }
        Ok(tvec!(t.into_tvalue()))
    }
}

impl TypedOp for PointConvOp {
    op_methods!(typed);

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let x = inputs.first().context("PointConvOp needs one input")?;
        let (o, _) = self.conv.output_shape();
        let (oh, ow) = self
            .conv
            .output_hw_padded()
            .context("PointConvOp geometry")?;
        Ok(tvec!(match self.conv.layout().1 {
            false => x.datum_type.fact([1, o, oh, ow]),
            true => x.datum_type.fact([1, oh, ow, o]),
        }))
    }
}

// ---------------------------------------------------------------------------------------------
// Custom op: the network's dense tail (global average pool, dense layers, activations, softmax).
// ---------------------------------------------------------------------------------------------

/// One step of a [`DenseTailOp`], on the flat vector the step before left.
#[derive(Debug, Clone, PartialEq)]
pub enum TailStep {
    /// The mean of each of `channels` planes of `plane` values (global average pooling).
    MeanPool { channels: usize, plane: usize },
    /// `y = W x`, `W` row-major `[outputs, inputs]`.
    Linear {
        weights: Vec<f32>,
        inputs: usize,
        outputs: usize,
    },
    /// `x + b`, one value per element (or one for all).
    Bias(Vec<f32>),
    /// A monotone activation, with the numerics of the node it replaces.
    Act(PoolAct),
    /// Softmax over the whole vector.
    Softmax,
}

// The rewrite takes only finite weights, so `==` is reflexive (tract's ops must be `Eq`).
impl Eq for TailStep {}

/// The part of the graph after its last convolution stage, run as one op: global average
/// pooling, dense layers with their bias and activation, the head's tanh or softmax. The
/// project's heads are a few thousand multiply-adds; as tract nodes they were five plan steps
/// (reduce, pack, matmul, add, softmax) of tract-core's generic code.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DenseTailOp {
    pub(crate) steps: Vec<TailStep>,
    /// Number of values the op reads.
    pub(crate) input_len: usize,
    /// The shape of the output it replaces.
    pub(crate) output_shape: Vec<usize>,
}

/// `a . b` in eight lanes (the sum order is fixed, so every run gives the same bits).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ac, ar) = a.split_at(a.len() / 8 * 8);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(8).zip(bc.chunks_exact(8)) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

impl DenseTailOp {
    /// Runs the steps on `x` (the input's values in row-major order).
    pub(crate) fn run(&self, x: &[f32]) -> TractResult<Vec<f32>> {
        anyhow::ensure!(
            x.len() == self.input_len,
            "DenseTailOp: {} input values, want {}",
            x.len(),
            self.input_len
        );
        let mut v = x.to_vec();
        for step in &self.steps {
            v = match step {
                TailStep::MeanPool { channels, plane } => {
                    anyhow::ensure!(
                        v.len() == channels * plane,
                        "DenseTailOp: pool of {}",
                        v.len()
                    );
                    let n = *plane as f32;
                    v.chunks_exact(*plane)
                        .map(|p| p.iter().sum::<f32>() / n)
                        .collect()
                }
                TailStep::Linear {
                    weights,
                    inputs,
                    outputs,
                } => {
                    anyhow::ensure!(v.len() == *inputs, "DenseTailOp: dense of {}", v.len());
                    weights
                        .chunks_exact(*inputs)
                        .take(*outputs)
                        .map(|row| dot(row, &v))
                        .collect()
                }
                TailStep::Bias(b) => {
                    match b.len() {
                        1 => v.iter_mut().for_each(|x| *x += b[0]),
                        n if n == v.len() => v.iter_mut().zip(b).for_each(|(x, b)| *x += b),
                        n => anyhow::bail!("DenseTailOp: bias of {n} for {}", v.len()),
                    }
                    v
                }
                TailStep::Act(act) => {
                    let mut t = Tensor::from_shape(&[v.len()], &v)?;
                    act.apply(&mut t)?;
                    let view = t.try_as_plain_ram()?;
                    view.as_slice::<f32>()?.to_vec()
                }
                TailStep::Softmax => {
                    let m = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    v.iter_mut().for_each(|x| *x = (*x - m).exp());
                    let s: f32 = v.iter().sum();
                    v.iter_mut().for_each(|x| *x /= s);
                    v
                }
            };
        }
        anyhow::ensure!(
            v.len() == self.output_shape.iter().product::<usize>(),
            "DenseTailOp: {} outputs for shape {:?}",
            v.len(),
            self.output_shape
        );
        Ok(v)
    }
}

impl Op for DenseTailOp {
    fn name(&self) -> StaticName {
        "DenseTail".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("{} steps", self.steps.len())])
    }

    op_methods!(op);
}

impl EvalOp for DenseTailOp {
    op_methods!(eval);

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs.first().context("DenseTailOp needs one input")?;
        let view = input.try_as_plain_ram()?;
        let y = self.run(view.as_slice::<f32>()?)?;
        Ok(tvec!(
            Tensor::from_shape(&self.output_shape, &y)?.into_tvalue()
        ))
    }
}

impl TypedOp for DenseTailOp {
    op_methods!(typed);

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let x = inputs.first().context("DenseTailOp needs one input")?;
        Ok(tvec!(x.datum_type.fact(self.output_shape.clone())))
    }
}
