//! The training network's layer operations on plain `f32` slices, all channels-last (NHWC): each
//! a forward that returns what its backward needs, and that backward. The network
//! ([`super::arch_net::ArchNet`]) chains them; there is no tensor library and no tape.
//!
//! * Convolution (any [`ConvGeom`]: kernel, stride, zero padding) as im2col with a ones column
//!   for the bias and one matrix product with a `[k·k·c_in, c_out]` weight (rows `(ky, kx, c)`);
//!   its backward is `[dW; db] = colsᵀ·dY` and, only when asked, `dX = col2im(dY·Wᵀ)` (nothing is
//!   spent on the image gradient of the first layer). Stride 1 without padding (TrailNet) keeps
//!   its own copy loops.
//! * Batch norm fused with the activation (and pool) after it: batch statistics in training
//!   (per channel over the `n·oh·ow` rows, biased variance, sums in f64 across blocks), running
//!   statistics in inference; the standard backward.
//! * A fused 2x2/2 max-pool + activation (`act(max(x))`, which equals `max(act(x))` for the
//!   monotone activations used here).
//! * Dense layers, global average pooling, softmax rows.
//!
//! Matrix products go to gemm's f32 kernels (`gemm-f32`) on the calling thread. The tests check every op
//! against a plain definition: forwards against direct loops, backwards as adjoints (the linear
//! ops) and against finite differences (the rest).

use super::TrainError;

type Result<T> = std::result::Result<T, TrainError>;

fn shape_err(msg: impl Into<String>) -> TrainError {
    TrainError::Shape(msg.into())
}

/// An activation (of convolutions, dense layers, fused into the pool).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Act {
    /// tanh.
    Tanh,
    /// max(x, 0).
    Relu,
    /// x if x >= 0 else alpha·x.
    Leaky(f32),
}

impl Act {
    #[inline]
    fn f(self, x: f32) -> f32 {
        match self {
            Act::Tanh => x.tanh(),
            Act::Relu => x.max(0.0),
            Act::Leaky(a) => {
                if x >= 0.0 {
                    x
                } else {
                    a * x
                }
            }
        }
    }

    /// Derivative at `x` (pre-activation).
    #[inline]
    fn df(self, x: f32) -> f32 {
        match self {
            Act::Tanh => {
                let t = x.tanh();
                1.0 - t * t
            }
            Act::Relu => {
                if x > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Act::Leaky(a) => {
                if x >= 0.0 {
                    1.0
                } else {
                    a
                }
            }
        }
    }

    /// `act` of every value of `z`, one loop per activation (so that it vectorises).
    pub fn forward(self, z: &[f32]) -> Vec<f32> {
        act_fwd(z, self)
    }
}

/// Geometry of a convolution: square kernel side, stride, zero padding on every side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ConvGeom {
    /// Kernel side.
    pub k: usize,
    /// Stride (both directions).
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
}

impl ConvGeom {
    /// A geometry.
    pub fn new(k: usize, stride: usize, pad: usize) -> Self {
        Self { k, stride, pad }
    }

    /// A valid (unpadded) stride-1 convolution with kernel side `k` (TrailNet's).
    pub fn valid(k: usize) -> Self {
        Self::new(k, 1, 0)
    }

    /// Output height and width for an `h` x `w` input; `None` when the kernel does not fit the
    /// padded input (or k or the stride is 0).
    pub fn out(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let (hp, wp) = (h + 2 * self.pad, w + 2 * self.pad);
        if self.k == 0 || self.stride == 0 || hp < self.k || wp < self.k || h == 0 || w == 0 {
            return None;
        }
        Some((
            (hp - self.k) / self.stride + 1,
            (wp - self.k) / self.stride + 1,
        ))
    }

    /// Stride 1 and no padding: every patch row is a contiguous run of the image.
    fn is_dense(&self) -> bool {
        self.stride == 1 && self.pad == 0
    }

    /// The kernel columns `[lo, hi)` of a window whose left edge is at padded column `x0` that
    /// fall inside an image `w` wide (the rest read zero padding).
    #[inline]
    fn cols_inside(&self, x0: usize, w: usize) -> (usize, usize) {
        let lo = self.pad.saturating_sub(x0).min(self.k);
        let hi = (w + self.pad).saturating_sub(x0).min(self.k).max(lo);
        (lo, hi)
    }

    fn out_or_err(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        self.out(h, w).ok_or_else(|| {
            shape_err(format!(
                "conv: a {k}x{k} kernel (stride {s}, pad {p}) does not fit {h}x{w}",
                k = self.k,
                s = self.stride,
                p = self.pad
            ))
        })
    }
}

/// Patch matrix of an NHWC image, with a trailing column of ones when `ones` (the bias). The
/// caller has checked that the geometry fits (`ConvGeom::out`).
fn im2col(x: &[f32], [n, h, w, c]: [usize; 4], g: ConvGeom, ones: bool) -> Vec<f32> {
    let (oh, ow) = g.out(h, w).unwrap_or((0, 0));
    let k = g.k;
    let kc = k * c;
    let width = k * kc + usize::from(ones);
    // Filled row by row (no zero-fill first: every element is written once).
    let mut out = Vec::with_capacity(n * oh * ow * width);
    if g.is_dense() {
        for r in 0..n * oh * ow {
            let b = r / (oh * ow);
            let oy = (r / ow) % oh;
            let ox = r % ow;
            for ky in 0..k {
                let src = ((b * h + oy + ky) * w + ox) * c;
                out.extend_from_slice(&x[src..src + kc]);
            }
            if ones {
                out.push(1.0);
            }
        }
        return out;
    }
    let (s, p) = (g.stride, g.pad);
    for b in 0..n {
        for oy in 0..oh {
            for ox in 0..ow {
                let x0 = ox * s;
                // Consecutive kernel columns read consecutive image columns whatever the stride:
                // each kernel row is zeros, one contiguous run of the image, zeros.
                let (lo, hi) = g.cols_inside(x0, w);
                for ky in 0..k {
                    let y = oy * s + ky;
                    if y < p || y >= h + p {
                        out.resize(out.len() + kc, 0.0);
                        continue;
                    }
                    out.resize(out.len() + lo * c, 0.0);
                    if hi > lo {
                        let src = ((b * h + y - p) * w + x0 + lo - p) * c;
                        out.extend_from_slice(&x[src..src + (hi - lo) * c]);
                    }
                    out.resize(out.len() + (k - hi) * c, 0.0);
                }
                if ones {
                    out.push(1.0);
                }
            }
        }
    }
    out
}

/// Sum the rows of a patch-matrix gradient (`row_len` floats per row, the first `k·k·c` used)
/// back into an NHWC image.
fn col2im(g: &[f32], row_len: usize, geom: ConvGeom, [h, w, c]: [usize; 3]) -> Vec<f32> {
    let (oh, ow) = geom.out(h, w).unwrap_or((1, 1));
    let k = geom.k;
    let kc = k * c;
    let n = g.len() / row_len / (oh * ow);
    let mut out = vec![0f32; n * h * w * c];
    let add = |dst: &mut [f32], src: &[f32]| {
        for (o, v) in dst.iter_mut().zip(src) {
            *o += v;
        }
    };
    if geom.is_dense() {
        for (r, row) in g.chunks_exact(row_len).enumerate() {
            let b = r / (oh * ow);
            let oy = (r / ow) % oh;
            let ox = r % ow;
            for ky in 0..k {
                let dst = ((b * h + oy + ky) * w + ox) * c;
                add(&mut out[dst..dst + kc], &row[ky * kc..(ky + 1) * kc]);
            }
        }
        return out;
    }
    let (s, p) = (geom.stride, geom.pad);
    for (r, row) in g.chunks_exact(row_len).enumerate() {
        let b = r / (oh * ow);
        let oy = (r / ow) % oh;
        let x0 = (r % ow) * s;
        let (lo, hi) = geom.cols_inside(x0, w);
        if hi == lo {
            continue;
        }
        for ky in 0..k {
            let y = oy * s + ky;
            if y < p || y >= h + p {
                continue;
            }
            let dst = ((b * h + y - p) * w + x0 + lo - p) * c;
            add(
                &mut out[dst..dst + (hi - lo) * c],
                &row[ky * kc + lo * c..ky * kc + hi * c],
            );
        }
    }
    out
}

/// A dense matrix view: element `(i, j)` at `data[i·rs + j·cs]`.
#[derive(Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// Row-major `rows` x `cols`.
    fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose (a view, no copy).
    fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    fn fits(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len()
    }
}

/// `a · b` as a new row-major matrix, by gemm's f32 kernels on
/// this thread, straight into an uninitialised buffer: no zero-fill and no copy of the result.
fn matmul(a: Mat<'_>, b: Mat<'_>) -> Result<Vec<f32>> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if b.rows != k || !a.fits() || !b.fits() {
        return Err(shape_err("matmul: bad shapes"));
    }
    let mut out: Vec<f32> = Vec::with_capacity(m * n);
    let signed = |v: usize| isize::try_from(v).map_err(|_| shape_err("matmul: stride"));
    let (a_rs, a_cs, b_rs, b_cs, o_rs) = (
        signed(a.rs)?,
        signed(a.cs)?,
        signed(b.rs)?,
        signed(b.cs)?,
        signed(n)?,
    );
    if m > 0 && n > 0 {
        // SAFETY: `a` and `b` address only elements inside their slices (`fits`, checked above,
        // is the largest index used); `out` has capacity for the m x n row-major result, which
        // gemm writes completely without reading it (`read_dst = false`) before `set_len`. The
        // buffers are distinct and live across the call; single-threaded (`Parallelism::None`).
        #[allow(unsafe_code)]
        unsafe {
            gemm_f32::gemm::f32::get_gemm_fn()(
                m,
                n,
                k,
                out.as_mut_ptr(),
                1,
                o_rs,
                false,
                a.data.as_ptr(),
                a_cs,
                a_rs,
                b.data.as_ptr(),
                b_cs,
                b_rs,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm_common::Parallelism::None,
            );
            out.set_len(m * n);
        }
    }
    Ok(out)
}

/// The gradients of a linear layer (convolution or dense): the input's (when asked for), the
/// weight's and the bias's.
pub type LinearGrads = (Option<Vec<f32>>, Vec<f32>, Vec<f32>);

/// What a convolution's forward keeps for its backward: the patch matrix (with its ones column)
/// and the input's dims.
#[derive(Debug)]
pub struct ConvSaved {
    cols: Vec<f32>,
    dims: [usize; 4],
}

impl ConvSaved {
    /// The NHWC dims of the convolution's input.
    pub fn dims(&self) -> [usize; 4] {
        self.dims
    }
}

/// A convolution of the NHWC `x` (`dims`) with the `[k·k·c_in, c_out]` weight `w` and the
/// `[c_out]` bias `b`: the `[n·oh·ow, c_out]` output (rows in NHW order) and what the backward
/// needs.
pub fn conv_fwd(
    x: &[f32],
    dims: [usize; 4],
    w: &[f32],
    b: &[f32],
    geom: ConvGeom,
) -> Result<(Vec<f32>, ConvSaved)> {
    let [n, h, wd, c] = dims;
    let co = b.len();
    let kkc = geom.k * geom.k * c;
    let (oh, ow) = geom.out_or_err(h, wd)?;
    if x.len() != n * h * wd * c || w.len() != kkc * co {
        return Err(shape_err(format!(
            "conv: {} input values for {n}x{h}x{wd}x{c}, {} weights for {kkc}x{co}",
            x.len(),
            w.len()
        )));
    }
    let m = n * oh * ow;
    let cols = im2col(x, dims, geom, true);
    let mut wa = Vec::with_capacity((kkc + 1) * co);
    wa.extend_from_slice(w);
    wa.extend_from_slice(b);
    let y = matmul(Mat::rows(&cols, m, kkc + 1), Mat::rows(&wa, kkc + 1, co))?;
    Ok((y, ConvSaved { cols, dims }))
}

/// The gradients of a convolution from the gradient `g` of its `[n·oh·ow, c_out]` output:
/// `(dX if input_grad, dW, db)`, `dX` NHWC as the input.
pub fn conv_bwd(
    saved: ConvSaved,
    w: &[f32],
    g: &[f32],
    geom: ConvGeom,
    input_grad: bool,
) -> Result<LinearGrads> {
    let ConvSaved { cols, dims } = saved;
    let [n, h, wd, c] = dims;
    let kkc = geom.k * geom.k * c;
    let (oh, ow) = geom.out_or_err(h, wd)?;
    let m = n * oh * ow;
    let co = w.len() / kkc.max(1);
    if g.len() != m * co || cols.len() != m * (kkc + 1) {
        return Err(shape_err("conv backward: bad gradient shape"));
    }
    // [dW; db] = colsᵀ · dY.
    let mut gw = matmul(Mat::rows(&cols, m, kkc + 1).t(), Mat::rows(g, m, co))?;
    drop(cols);
    let gb = gw.split_off(kkc * co);
    let gx = if input_grad {
        // dX = col2im(dY · Wᵀ).
        let gc = matmul(Mat::rows(g, m, co), Mat::rows(w, kkc, co).t())?;
        Some(col2im(&gc, kkc, geom, [h, wd, c]))
    } else {
        None
    };
    Ok((gx, gw, gb))
}

/// Per-channel (mean, variance) of a batch norm.
pub type MeanVar = (Vec<f32>, Vec<f32>);

/// What [`bn_act_fwd`] keeps for its backward.
#[derive(Debug)]
pub struct BnSaved {
    /// The normalised convolution output `(y - mean)·inv`, `[m, c]`.
    xhat: Vec<f32>,
    /// The pre-activation `gamma·xhat + beta`, `[m, c]`.
    z: Vec<f32>,
    /// `1 / sqrt(var + eps)` per channel.
    inv: Vec<f32>,
    /// Normalised with the batch's statistics (training) rather than given ones.
    batch: bool,
}

/// Batch norm, activation and optionally a 2x2/2 max-pool on a convolution's output `y`
/// (`[n·oh·ow, c]`, `dims = [n, oh, ow, c]`): `act(gamma·(y - mean)·inv + beta)`, then pooled.
/// `running: None` normalises with the batch's per-channel (mean, biased variance), which are
/// returned; `Some` with the given (inference) statistics. Returns the NHWC output, what the
/// backward needs, and the batch statistics.
#[allow(clippy::too_many_arguments)]
pub fn bn_act_fwd(
    mut y: Vec<f32>,
    dims: [usize; 4],
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    running: Option<(&[f32], &[f32])>,
    act: Act,
    pool: bool,
) -> Result<(Vec<f32>, BnSaved, Option<MeanVar>)> {
    let [n, oh, ow, co] = dims;
    if y.len() != n * oh * ow * co || gamma.len() != co || beta.len() != co {
        return Err(shape_err("batch norm: bad shapes"));
    }
    let (mean, var) = match running {
        Some((m, v)) if m.len() == co && v.len() == co => (m.to_vec(), v.to_vec()),
        Some(_) => {
            return Err(shape_err(
                "batch norm: running statistics of the wrong size",
            ))
        }
        None => channel_stats(&y, co),
    };
    let inv: Vec<f32> = var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect();
    let mut z = vec![0f32; y.len()];
    for (row, zrow) in y.chunks_exact_mut(co).zip(z.chunks_exact_mut(co)) {
        let per = mean.iter().zip(&inv).zip(gamma.iter().zip(beta));
        for ((x, zv), ((mu, i), (g, b))) in row.iter_mut().zip(zrow.iter_mut()).zip(per) {
            let v = (*x - mu) * i;
            *x = v;
            *zv = g * v + b;
        }
    }
    let out = if pool {
        pool_fwd(&z, dims, act)
    } else {
        act_fwd(&z, act)
    };
    let batch = running.is_none();
    let saved = BnSaved {
        xhat: y,
        z,
        inv,
        batch,
    };
    Ok((out, saved, batch.then_some((mean, var))))
}

/// The backward of [`bn_act_fwd`] from the output gradient `g`: `(dY, dgamma, dbeta)`, `dY`
/// `[n·oh·ow, c]` as the convolution's output.
pub fn bn_act_bwd(
    saved: BnSaved,
    g: &[f32],
    dims: [usize; 4],
    gamma: &[f32],
    act: Act,
    pool: bool,
) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    let [n, oh, ow, co] = dims;
    let m = n * oh * ow;
    let BnSaved {
        xhat,
        z,
        inv,
        batch,
    } = saved;
    let want = if pool {
        n * (oh / 2) * (ow / 2) * co
    } else {
        m * co
    };
    if xhat.len() != m * co || g.len() != want || gamma.len() != co {
        return Err(shape_err("batch norm backward: bad shapes"));
    }
    let mut dz = if pool {
        pool_bwd_act(&z, g, dims, act)
    } else {
        act_bwd(&z, g, act)
    };
    drop(z);
    let dbeta = channel_sums(&dz, co, |v, _| v);
    // Sum of dz·xhat: the pairs interleaved through one pass over both buffers.
    let mut dgamma = vec![0f64; co];
    let mut acc = vec![0f32; co];
    for (db, xb) in dz.chunks(co * SUM_BLOCK).zip(xhat.chunks(co * SUM_BLOCK)) {
        acc.iter_mut().for_each(|a| *a = 0.0);
        for (drow, xrow) in db.chunks_exact(co).zip(xb.chunks_exact(co)) {
            for ((a, d), x) in acc.iter_mut().zip(drow).zip(xrow) {
                *a += d * x;
            }
        }
        for (s, a) in dgamma.iter_mut().zip(&acc) {
            *s += f64::from(*a);
        }
    }
    let scale: Vec<f32> = gamma.iter().zip(&inv).map(|(g, i)| g * i).collect();
    if batch {
        // dy = gamma·inv·(dz - mean(dz) - xhat·mean(dz·xhat)).
        let mb: Vec<f32> = dbeta.iter().map(|v| (v / m as f64) as f32).collect();
        let mg: Vec<f32> = dgamma.iter().map(|v| (v / m as f64) as f32).collect();
        for (drow, xrow) in dz.chunks_exact_mut(co).zip(xhat.chunks_exact(co)) {
            let per = scale.iter().zip(mb.iter().zip(&mg));
            for ((d, x), (sc, (b, g))) in drow.iter_mut().zip(xrow).zip(per) {
                *d = sc * (*d - b - x * g);
            }
        }
    } else {
        for drow in dz.chunks_exact_mut(co) {
            for (d, sc) in drow.iter_mut().zip(&scale) {
                *d *= sc;
            }
        }
    }
    Ok((
        dz,
        dgamma.iter().map(|v| *v as f32).collect(),
        dbeta.iter().map(|v| *v as f32).collect(),
    ))
}

/// Rows per block of the per-channel sums: f32 within a block (vectorised), f64 across blocks.
const SUM_BLOCK: usize = 64;

/// Per-channel sums of `f(row values)` over the rows `[m, c]` of `y`: f32 within blocks of
/// [`SUM_BLOCK`] rows, f64 across them.
#[inline(always)]
fn channel_sums(y: &[f32], c: usize, f: impl Fn(f32, usize) -> f32) -> Vec<f64> {
    let mut sum = vec![0f64; c];
    let mut acc = vec![0f32; c];
    for block in y.chunks(c * SUM_BLOCK) {
        acc.iter_mut().for_each(|a| *a = 0.0);
        for row in block.chunks_exact(c) {
            for (ch, (a, v)) in acc.iter_mut().zip(row).enumerate() {
                *a += f(*v, ch);
            }
        }
        for (s, a) in sum.iter_mut().zip(&acc) {
            *s += f64::from(*a);
        }
    }
    sum
}

/// Per-channel mean and biased variance of the rows `[m, c]` of `y` (two passes).
fn channel_stats(y: &[f32], c: usize) -> (Vec<f32>, Vec<f32>) {
    let m = (y.len() / c.max(1)).max(1) as f64;
    let mean: Vec<f32> = channel_sums(y, c, |v, _| v)
        .iter()
        .map(|s| (s / m) as f32)
        .collect();
    let var = channel_sums(y, c, |v, ch| {
        let d = v - mean[ch];
        d * d
    });
    (mean, var.iter().map(|s| (s / m) as f32).collect())
}

/// `g · act'(z)` elementwise, one loop per activation (so that it vectorises).
fn act_bwd(z: &[f32], g: &[f32], act: Act) -> Vec<f32> {
    match act {
        Act::Relu => z
            .iter()
            .zip(g)
            .map(|(z, g)| if *z > 0.0 { *g } else { 0.0 })
            .collect(),
        Act::Leaky(a) => z
            .iter()
            .zip(g)
            .map(|(z, g)| if *z >= 0.0 { *g } else { a * g })
            .collect(),
        Act::Tanh => z.iter().zip(g).map(|(z, g)| g * Act::Tanh.df(*z)).collect(),
    }
}

/// `act` elementwise, one loop per activation.
fn act_fwd(z: &[f32], act: Act) -> Vec<f32> {
    match act {
        Act::Relu => z.iter().map(|v| v.max(0.0)).collect(),
        Act::Leaky(a) => z
            .iter()
            .map(|v| if *v >= 0.0 { *v } else { a * v })
            .collect(),
        Act::Tanh => z.iter().map(|v| v.tanh()).collect(),
    }
}

/// 2x2/2 max-pool (floor) then `act` on NHWC data.
fn pool_fwd(x: &[f32], [n, h, w, c]: [usize; 4], act: Act) -> Vec<f32> {
    let (ph, pw) = (h / 2, w / 2);
    let mut out = vec![0f32; n * ph * pw * c];
    for b in 0..n {
        for py in 0..ph {
            for px in 0..pw {
                let i00 = ((b * h + 2 * py) * w + 2 * px) * c;
                let rows = [&x[i00..i00 + 2 * c], &x[i00 + w * c..i00 + w * c + 2 * c]];
                let o = ((b * ph + py) * pw + px) * c;
                for (ch, dst) in out[o..o + c].iter_mut().enumerate() {
                    let m = rows[0][ch]
                        .max(rows[0][c + ch])
                        .max(rows[1][ch])
                        .max(rows[1][c + ch]);
                    *dst = act.f(m);
                }
            }
        }
    }
    out
}

/// Gradient w.r.t. the pool's input for [`pool_fwd`]: one loop per activation, so that its
/// derivative is inlined and the loop vectorises.
fn pool_bwd_act(x: &[f32], g: &[f32], dims: [usize; 4], act: Act) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    match act {
        Act::Leaky(al) => pool_bwd(x, g, &mut out, dims, |m| if m >= 0.0 { 1.0 } else { al }),
        Act::Relu => pool_bwd(x, g, &mut out, dims, |m| if m > 0.0 { 1.0 } else { 0.0 }),
        Act::Tanh => pool_bwd(x, g, &mut out, dims, |m| Act::Tanh.df(m)),
    }
    out
}

/// The backward of a 2x2/2 max-pool + activation with derivative `df` (at the pre-activation
/// maximum): the gradient goes to the first maximum of each window in the order top-left,
/// top-right, bottom-left, bottom-right; the rest of `out` (zeroed by the caller) stays zero.
#[inline(always)]
fn pool_bwd(
    x: &[f32],
    g: &[f32],
    out: &mut [f32],
    [n, h, w, c]: [usize; 4],
    df: impl Fn(f32) -> f32,
) {
    let (ph, pw) = (h / 2, w / 2);
    for b in 0..n {
        for py in 0..ph {
            let row0 = (b * h + 2 * py) * w * c;
            let row1 = row0 + w * c;
            // The window's two rows of the output, disjoint.
            let (lo, hi) = out.split_at_mut(row1);
            let (o0, o1) = (&mut lo[row0..row0 + 2 * pw * c], &mut hi[..2 * pw * c]);
            let (x0, x1) = (&x[row0..row0 + 2 * pw * c], &x[row1..row1 + 2 * pw * c]);
            let gy = &g[(b * ph + py) * pw * c..(b * ph + py + 1) * pw * c];
            for px in 0..pw {
                let (a, bb) = x0[2 * px * c..][..2 * c].split_at(c);
                let (cc, d) = x1[2 * px * c..][..2 * c].split_at(c);
                let gv = &gy[px * c..][..c];
                let (oa, ob) = o0[2 * px * c..][..2 * c].split_at_mut(c);
                let (oc, od) = o1[2 * px * c..][..2 * c].split_at_mut(c);
                // Selects and 0/1 masks only (no NaN-aware max, no branches): vectorises.
                for ch in 0..c {
                    let (va, vb, vc, vd) = (a[ch], bb[ch], cc[ch], d[ch]);
                    let mab = if vb > va { vb } else { va };
                    let mcd = if vd > vc { vd } else { vc };
                    let m = if mcd > mab { mcd } else { mab };
                    let gm = gv[ch] * df(m);
                    let sa = u8::from(va == m);
                    let sb = u8::from(vb == m) & (1 - sa);
                    let sc = u8::from(vc == m) & (1 - sa) & (1 - sb);
                    let sd = (1 - sa) & (1 - sb) & (1 - sc);
                    oa[ch] = gm * f32::from(sa);
                    ob[ch] = gm * f32::from(sb);
                    oc[ch] = gm * f32::from(sc);
                    od[ch] = gm * f32::from(sd);
                }
            }
        }
    }
}

/// The gradient w.r.t. the input of a 2x2/2 max-pool + `act` (`x` NHWC with `dims`, `g` the
/// pooled output's gradient): the gradient goes to the first maximum of each window.
pub fn pool_act_bwd(x: &[f32], g: &[f32], dims: [usize; 4], act: Act) -> Result<Vec<f32>> {
    let [n, h, w, c] = dims;
    if x.len() != n * h * w * c || g.len() != n * (h / 2) * (w / 2) * c {
        return Err(shape_err("pool backward: bad shapes"));
    }
    Ok(pool_bwd_act(x, g, dims, act))
}

/// 2x2/2 max-pool (floor) then `act` of the NHWC `x` (`dims`).
pub fn pool_act_fwd(x: &[f32], dims: [usize; 4], act: Act) -> Result<Vec<f32>> {
    let [n, h, w, c] = dims;
    if x.len() != n * h * w * c {
        return Err(shape_err("pool: bad shape"));
    }
    Ok(pool_fwd(x, dims, act))
}

/// `act'(z)·g` for the pre-activation `z`.
pub fn act_grad(z: &[f32], g: &[f32], act: Act) -> Result<Vec<f32>> {
    if z.len() != g.len() {
        return Err(shape_err("activation backward: bad shapes"));
    }
    Ok(act_bwd(z, g, act))
}

/// A dense layer `x·W + b` on `n` rows of `x` (`[n, inputs]`), `W` `[inputs, units]`.
pub fn dense_fwd(x: &[f32], n: usize, w: &[f32], b: &[f32]) -> Result<Vec<f32>> {
    let units = b.len();
    let inputs = x.len() / n.max(1);
    if x.len() != n * inputs || w.len() != inputs * units {
        return Err(shape_err(format!(
            "dense: {} inputs per row, {} weights for {units} units",
            inputs,
            w.len()
        )));
    }
    let mut z = matmul(Mat::rows(x, n, inputs), Mat::rows(w, inputs, units))?;
    for row in z.chunks_exact_mut(units.max(1)) {
        for (v, bb) in row.iter_mut().zip(b) {
            *v += bb;
        }
    }
    Ok(z)
}

/// The gradients of [`dense_fwd`] from the output gradient `dz` (`[n, units]`): `(dX if
/// input_grad, dW, db)`.
pub fn dense_bwd(
    x: &[f32],
    n: usize,
    w: &[f32],
    dz: &[f32],
    input_grad: bool,
) -> Result<LinearGrads> {
    let units = dz.len() / n.max(1);
    let inputs = x.len() / n.max(1);
    if dz.len() != n * units || w.len() != inputs * units {
        return Err(shape_err("dense backward: bad shapes"));
    }
    let gw = matmul(Mat::rows(x, n, inputs).t(), Mat::rows(dz, n, units))?;
    let mut gb = vec![0f32; units];
    for row in dz.chunks_exact(units.max(1)) {
        for (s, v) in gb.iter_mut().zip(row) {
            *s += v;
        }
    }
    let gx = if input_grad {
        Some(matmul(
            Mat::rows(dz, n, units),
            Mat::rows(w, inputs, units).t(),
        )?)
    } else {
        None
    };
    Ok((gx, gw, gb))
}

/// The mean over height and width of the NHWC `x` (`dims`): `[n, c]`.
pub fn global_avg_pool(x: &[f32], dims: [usize; 4]) -> Result<Vec<f32>> {
    let [n, h, w, c] = dims;
    if x.len() != n * h * w * c || h * w == 0 {
        return Err(shape_err("global average pool: bad shape"));
    }
    let mut out = vec![0f32; n * c];
    for (b, o) in out.chunks_exact_mut(c.max(1)).enumerate() {
        for px in x[b * h * w * c..(b + 1) * h * w * c].chunks_exact(c) {
            for (s, v) in o.iter_mut().zip(px) {
                *s += v;
            }
        }
        let k = 1.0 / (h * w) as f32;
        o.iter_mut().for_each(|v| *v *= k);
    }
    Ok(out)
}

/// The backward of [`global_avg_pool`]: every pixel gets its channel's `g / (h·w)`.
pub fn global_avg_pool_bwd(g: &[f32], dims: [usize; 4]) -> Result<Vec<f32>> {
    let [n, h, w, c] = dims;
    if g.len() != n * c {
        return Err(shape_err("global average pool backward: bad shape"));
    }
    let k = 1.0 / (h * w).max(1) as f32;
    let mut out = Vec::with_capacity(n * h * w * c);
    for gb in g.chunks_exact(c.max(1)) {
        for _ in 0..h * w {
            out.extend(gb.iter().map(|v| v * k));
        }
    }
    Ok(out)
}

/// Softmax of each row of `cols` values: `exp(x - max)` over its sum (the maximum taken out
/// first, so no exponent overflows).
pub fn softmax_rows(x: &[f32], cols: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks(cols.max(1)) {
        let m = row.iter().fold(f32::NEG_INFINITY, |a, b| a.max(*b));
        let start = out.len();
        out.extend(row.iter().map(|v| (v - m).exp()));
        let s: f32 = out[start..].iter().sum();
        out[start..].iter_mut().for_each(|v| *v /= s);
    }
    out
}

/// Log-softmax of each row: `(x - max) - ln(sum(exp(x - max)))`.
pub fn log_softmax_rows(x: &[f32], cols: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks(cols.max(1)) {
        let m = row.iter().fold(f32::NEG_INFINITY, |a, b| a.max(*b));
        let s: f32 = row.iter().map(|v| (v - m).exp()).sum();
        let ls = s.ln();
        out.extend(row.iter().map(|v| (v - m) - ls));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rnd(n: usize, seed: u64) -> Vec<f32> {
        use rand::{Rng, SeedableRng};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| r.gen_range(-1.0f32..1.0)).collect()
    }

    fn dot(a: &[f32], b: &[f32]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| f64::from(*x) * f64::from(*y))
            .sum()
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * a.abs().max(b.abs()).max(1.0)
    }

    /// The definition: a zero-padded, strided convolution of NHWC `x` with `[k·k·c, co]` rows
    /// `(ky, kx, c)`, in f64.
    fn direct_conv(
        x: &[f32],
        [n, h, w, c]: [usize; 4],
        wt: &[f32],
        b: &[f32],
        g: ConvGeom,
    ) -> Vec<f32> {
        let co = b.len();
        let (oh, ow) = g.out(h, w).unwrap();
        let mut y = vec![0f32; n * oh * ow * co];
        for bi in 0..n {
            for oy in 0..oh {
                for ox in 0..ow {
                    for o in 0..co {
                        let mut s = f64::from(b[o]);
                        for ky in 0..g.k {
                            for kx in 0..g.k {
                                let iy = (oy * g.stride + ky) as isize - g.pad as isize;
                                let ix = (ox * g.stride + kx) as isize - g.pad as isize;
                                if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                    continue;
                                }
                                for ci in 0..c {
                                    let xv = x[((bi * h + iy as usize) * w + ix as usize) * c + ci];
                                    let wv = wt[((ky * g.k + kx) * c + ci) * co + o];
                                    s += f64::from(xv) * f64::from(wv);
                                }
                            }
                        }
                        y[((bi * oh + oy) * ow + ox) * co + o] = s as f32;
                    }
                }
            }
        }
        y
    }

    const CASES: [(usize, usize, usize, usize, ConvGeom); 8] = [
        (
            13,
            13,
            3,
            5,
            ConvGeom {
                k: 4,
                stride: 1,
                pad: 0,
            },
        ),
        (
            12,
            10,
            3,
            4,
            ConvGeom {
                k: 3,
                stride: 2,
                pad: 1,
            },
        ),
        (
            9,
            10,
            4,
            3,
            ConvGeom {
                k: 5,
                stride: 1,
                pad: 2,
            },
        ),
        (
            11,
            9,
            2,
            6,
            ConvGeom {
                k: 3,
                stride: 1,
                pad: 1,
            },
        ),
        (
            14,
            18,
            3,
            4,
            ConvGeom {
                k: 7,
                stride: 4,
                pad: 3,
            },
        ),
        (
            8,
            10,
            5,
            3,
            ConvGeom {
                k: 1,
                stride: 2,
                pad: 0,
            },
        ),
        (
            10,
            13,
            3,
            2,
            ConvGeom {
                k: 5,
                stride: 3,
                pad: 1,
            },
        ),
        (
            9,
            8,
            2,
            3,
            ConvGeom {
                k: 2,
                stride: 1,
                pad: 1,
            },
        ),
    ];

    /// The convolution against its definition, and its backward as the adjoint of the
    /// forward in the weight, the bias and the input (the convolution is linear in each):
    /// `<r, conv(x, d, 0)> = <dW(r), d>`, `<r, conv(dx, w, 0)> = <dX(r), dx>`, `db` = the
    /// column sums of `r`.
    #[test]
    fn the_convolution_matches_its_definition_and_its_backward_is_the_adjoint() {
        for (i, &(h, w, c, co, g)) in CASES.iter().enumerate() {
            let n = 2;
            let dims = [n, h, w, c];
            let (oh, ow) = g.out(h, w).unwrap();
            let s = 10 * i as u64;
            let x = rnd(n * h * w * c, s);
            let wt = rnd(g.k * g.k * c * co, s + 1);
            let b = rnd(co, s + 2);
            let (y, saved) = conv_fwd(&x, dims, &wt, &b, g).unwrap();
            let want = direct_conv(&x, dims, &wt, &b, g);
            let err = y
                .iter()
                .zip(&want)
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(err < 1e-4, "{g:?}: forward off by {err}");
            let r = rnd(n * oh * ow * co, s + 3);
            let (gx, gw, gb) = conv_bwd(saved, &wt, &r, g, true).unwrap();
            let (gx, zero) = (gx.unwrap(), vec![0f32; co]);
            let d = rnd(wt.len(), s + 4);
            let lhs = dot(&r, &direct_conv(&x, dims, &d, &zero, g));
            assert!(
                close(lhs, dot(&gw, &d), 1e-4),
                "{g:?}: dW {lhs} {}",
                dot(&gw, &d)
            );
            let dx = rnd(x.len(), s + 5);
            let lhs = dot(&r, &direct_conv(&dx, dims, &wt, &zero, g));
            assert!(
                close(lhs, dot(&gx, &dx), 1e-4),
                "{g:?}: dX {lhs} {}",
                dot(&gx, &dx)
            );
            for o in 0..co {
                let sum: f64 = r.chunks_exact(co).map(|row| f64::from(row[o])).sum();
                assert!(close(sum, f64::from(gb[o]), 1e-4), "{g:?}: db");
            }
            // Without the input gradient (the first layer) the rest is the same.
            let (_, saved) = conv_fwd(&x, dims, &wt, &b, g).unwrap();
            let (none, gw2, gb2) = conv_bwd(saved, &wt, &r, g, false).unwrap();
            assert!(none.is_none());
            assert_eq!((gw2, gb2), (gw, gb));
        }
        assert!(conv_fwd(
            &[0.0; 10],
            [1, 2, 5, 1],
            &[0.0; 9],
            &[0.0],
            ConvGeom::valid(3)
        )
        .is_err());
        assert!(conv_fwd(
            &[0.0; 9],
            [1, 3, 3, 1],
            &[0.0; 8],
            &[0.0],
            ConvGeom::valid(3)
        )
        .is_err());
    }

    #[test]
    fn im2col_and_col2im_are_adjoint() {
        for g in [
            ConvGeom::valid(3),
            ConvGeom::new(3, 2, 1),
            ConvGeom::new(4, 3, 2),
        ] {
            let (n, h, w, c) = (2, 7, 9, 3);
            let (oh, ow) = g.out(h, w).unwrap();
            let x = rnd(n * h * w * c, 7);
            let cols = im2col(&x, [n, h, w, c], g, false);
            let m = n * oh * ow;
            assert_eq!(cols.len(), m * g.k * g.k * c);
            let gv = rnd(cols.len(), 8);
            let back = col2im(&gv, g.k * g.k * c, g, [h, w, c]);
            let (lhs, rhs) = (dot(&cols, &gv), dot(&x, &back));
            assert!(close(lhs, rhs, 1e-5), "{g:?}: {lhs} {rhs}");
        }
    }

    /// The pool against a direct 2x2 max (an odd last row and column dropped), its backward
    /// routing each gradient to the window's first maximum times the activation's slope there.
    #[test]
    fn the_pool_takes_the_window_maximum_and_routes_the_gradient_to_it() {
        let (n, h, w, c) = (2, 5, 7, 3);
        let dims = [n, h, w, c];
        let mut x = rnd(n * h * w * c, 1);
        // A tie: the first of two equal maxima gets the gradient.
        x[0] = 2.0;
        x[c] = 2.0;
        for act in [Act::Tanh, Act::Relu, Act::Leaky(0.1)] {
            let y = pool_act_fwd(&x, dims, act).unwrap();
            let (ph, pw) = (h / 2, w / 2);
            let g = rnd(n * ph * pw * c, 2);
            let gx = pool_act_bwd(&x, &g, dims, act).unwrap();
            let mut want = vec![0f32; x.len()];
            for b in 0..n {
                for py in 0..ph {
                    for px in 0..pw {
                        for ch in 0..c {
                            let at = |dy: usize, dx: usize| {
                                ((b * h + 2 * py + dy) * w + 2 * px + dx) * c + ch
                            };
                            let idx = [at(0, 0), at(0, 1), at(1, 0), at(1, 1)];
                            let m = idx.iter().map(|&i| x[i]).fold(f32::MIN, f32::max);
                            let o = ((b * ph + py) * pw + px) * c + ch;
                            assert_eq!(y[o], act.f(m));
                            let first = idx.iter().find(|&&i| x[i] == m).copied().unwrap();
                            want[first] = g[o] * act.df(m);
                        }
                    }
                }
            }
            assert_eq!(gx, want, "{act:?}");
            assert_eq!(gx[c], 0.0);
        }
        assert!(pool_act_bwd(&x, &[0.0; 3], dims, Act::Relu).is_err());
    }

    /// `<r, out>` of batch norm + activation (+ pool) as a function of one input.
    fn bn_probe(
        y: &[f32],
        dims: [usize; 4],
        gamma: &[f32],
        beta: &[f32],
        act: Act,
        pool: bool,
        r: &[f32],
    ) -> f64 {
        let (out, _, _) = bn_act_fwd(y.to_vec(), dims, gamma, beta, 1e-5, None, act, pool).unwrap();
        dot(&out, r)
    }

    /// Batch norm's backward (batch statistics, with and without the pool) against central
    /// differences of the forward in the input, gamma and beta; inference mode uses the given
    /// statistics and returns none.
    #[test]
    fn batch_norm_gradients_match_finite_differences() {
        let dims = [2, 4, 6, 3];
        let m = 2 * 4 * 6;
        for (act, pool) in [
            (Act::Tanh, false),
            (Act::Leaky(0.1), true),
            (Act::Tanh, true),
        ] {
            let y = rnd(m * 3, 1);
            let gamma: Vec<f32> = rnd(3, 2).iter().map(|v| 1.0 + 0.5 * v).collect();
            let beta = rnd(3, 3);
            let outs = if pool { 2 * 2 * 3 * 3 } else { m * 3 };
            let r = rnd(outs, 4);
            let (_, saved, stats) =
                bn_act_fwd(y.clone(), dims, &gamma, &beta, 1e-5, None, act, pool).unwrap();
            assert!(stats.is_some());
            let (dy, dg, db) = bn_act_bwd(saved, &r, dims, &gamma, act, pool).unwrap();
            let eps = 1e-2f32;
            let fd = |f: &dyn Fn(f32) -> f64| (f(eps) - f(-eps)) / (2.0 * f64::from(eps));
            for i in [0, 5, 17, 40, 77, 100, 143] {
                let num = fd(&|e| {
                    let mut v = y.clone();
                    v[i] += e;
                    bn_probe(&v, dims, &gamma, &beta, act, pool, &r)
                });
                assert!(
                    close(num, f64::from(dy[i]), 2e-2),
                    "{act:?} {pool}: dy[{i}] {num} {}",
                    dy[i]
                );
            }
            for ch in 0..3 {
                let num = fd(&|e| {
                    let mut g = gamma.clone();
                    g[ch] += e;
                    bn_probe(&y, dims, &g, &beta, act, pool, &r)
                });
                assert!(
                    close(num, f64::from(dg[ch]), 2e-2),
                    "dgamma {num} {}",
                    dg[ch]
                );
                let num = fd(&|e| {
                    let mut b = beta.clone();
                    b[ch] += e;
                    bn_probe(&y, dims, &gamma, &b, act, pool, &r)
                });
                assert!(
                    close(num, f64::from(db[ch]), 2e-2),
                    "dbeta {num} {}",
                    db[ch]
                );
            }
        }
        let (mean, var) = (vec![0.5; 3], vec![2.0; 3]);
        let y = rnd(6, 5);
        let (out, _, stats) = bn_act_fwd(
            y.clone(),
            [1, 1, 2, 3],
            &[1.0; 3],
            &[0.0; 3],
            0.0,
            Some((&mean, &var)),
            Act::Leaky(1.0),
            false,
        )
        .unwrap();
        assert!(stats.is_none());
        for (o, v) in out.iter().zip(&y) {
            assert!((o - (v - 0.5) / 2f32.sqrt()).abs() < 1e-6);
        }
    }

    /// The dense layer and the global average pool: forwards by hand, backwards as adjoints.
    #[test]
    fn dense_and_global_pool_backwards_are_adjoints() {
        let (n, inputs, units) = (3, 5, 4);
        let x = rnd(n * inputs, 1);
        let w = rnd(inputs * units, 2);
        let b = rnd(units, 3);
        let z = dense_fwd(&x, n, &w, &b).unwrap();
        for r in 0..n {
            for j in 0..units {
                let s: f32 = b[j]
                    + (0..inputs)
                        .map(|i| x[r * inputs + i] * w[i * units + j])
                        .sum::<f32>();
                assert!((z[r * units + j] - s).abs() < 1e-5);
            }
        }
        let g = rnd(n * units, 4);
        let (gx, gw, gb) = dense_bwd(&x, n, &w, &g, true).unwrap();
        let zero = vec![0f32; units];
        let d = rnd(w.len(), 5);
        assert!(close(
            dot(&g, &dense_fwd(&x, n, &d, &zero).unwrap()),
            dot(&gw, &d),
            1e-5
        ));
        let dx = rnd(x.len(), 6);
        assert!(close(
            dot(&g, &dense_fwd(&dx, n, &w, &zero).unwrap()),
            dot(gx.as_deref().unwrap(), &dx),
            1e-5
        ));
        let sums: Vec<f32> = (0..units)
            .map(|j| (0..n).map(|r| g[r * units + j]).sum())
            .collect();
        assert_eq!(gb.len(), units);
        assert!(gb.iter().zip(&sums).all(|(a, b)| (a - b).abs() < 1e-6));
        assert!(dense_fwd(&x, n, &w[1..], &b).is_err());

        let dims = [2, 3, 4, 5];
        let x = rnd(2 * 3 * 4 * 5, 7);
        let p = global_avg_pool(&x, dims).unwrap();
        let mean: f32 = (0..12).map(|i| x[i * 5 + 2]).sum::<f32>() / 12.0;
        assert!((p[2] - mean).abs() < 1e-6);
        let g = rnd(10, 8);
        let back = global_avg_pool_bwd(&g, dims).unwrap();
        assert!(close(dot(&g, &p), dot(&back, &x), 1e-5));
    }

    #[test]
    fn softmax_rows_are_distributions_and_log_softmax_their_logs() {
        let x = vec![1.0, 2.0, 3.0, 1000.0, 0.0, -1000.0];
        let p = softmax_rows(&x, 3);
        let l = log_softmax_rows(&x, 3);
        for row in p.chunks(3) {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
        assert!(p
            .iter()
            .zip(&l)
            .all(|(p, l)| (p.ln() - l).abs() < 1e-5 || *p == 0.0));
        assert!(l.iter().all(|v| v.is_finite()));
        assert!((p[2] - 0.665_240_9).abs() < 1e-6);
    }
}
