//! Custom candle ops (through candle's public `CustomOp1`/`CustomOp2` API) that make TrailNet
//! training fast on a CPU, all channels-last (NHWC):
//!
//! * [`Im2Col`]: the 4x4 patches of an NHWC image as rows of a matrix, so that a convolution is one
//!   matmul with a `[k·k·c_in, c_out]` weight (column order `(ky, kx, c)`); its backward is
//!   [`Col2Im`]. When the input is not a variable (conv1 on the image) candle never calls the
//!   backward, so the image gradient is skipped for free.
//! * [`PoolAct`]: a fused 2x2/2 max-pool + activation (`act(max(x))`, which equals
//!   `max(act(x))` for the monotone activations used here); its backward is [`PoolActBwd`].
//!
//! They are checked against candle's stock `conv2d` / `max_pool2d` / activations in the tests.

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, Device, Layout, Result, Shape, Tensor,
};

/// Activation fused into [`PoolAct`] (and used by the dense layer).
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

    /// The activation as candle ops (for the dense layer).
    pub fn apply(self, t: &Tensor) -> Result<Tensor> {
        match self {
            Act::Tanh => t.tanh(),
            Act::Relu => t.relu(),
            Act::Leaky(a) => t.maximum(&(t * f64::from(a))?),
        }
    }
}

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => Err(candle_core::Error::Msg(
            "custom op needs a contiguous input".into(),
        )),
    }
}

/// NHWC image -> `[n·oh·ow, k·k·c]` patch matrix (valid convolution, stride 1).
#[derive(Debug, Clone, Copy)]
pub struct Im2Col {
    /// Kernel side.
    pub k: usize,
}

/// Patch matrix of an NHWC image, with a trailing column of ones when `ones` (the bias).
fn im2col(x: &[f32], [n, h, w, c]: [usize; 4], k: usize, ones: bool) -> Vec<f32> {
    let (oh, ow) = (h + 1 - k, w + 1 - k);
    let kc = k * c;
    let width = k * kc + usize::from(ones);
    // Filled row by row (no zero-fill first: every element is written once).
    let mut out = Vec::with_capacity(n * oh * ow * width);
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
    out
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, h, w, c) = l.shape().dims4()?;
        let x = f32_slice(s, l)?;
        let k = self.k;
        if h < k || w < k {
            return Err(candle_core::Error::Msg(
                "im2col: image smaller than kernel".into(),
            ));
        }
        let (oh, ow) = (h - k + 1, w - k + 1);
        let out = im2col(x, [n, h, w, c], k, false);
        Ok((CpuStorage::F32(out), Shape::from((n * oh * ow, k * k * c))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (_, h, w, c) = arg.dims4()?;
        let g = grad
            .contiguous()?
            .apply_op1_no_bwd(&Col2Im { k: self.k, h, w, c })?;
        Ok(Some(g))
    }
}

/// The adjoint of [`Im2Col`]: sums patch-matrix gradients back into an NHWC image.
#[derive(Debug, Clone, Copy)]
pub struct Col2Im {
    /// Kernel side.
    pub k: usize,
    /// Image height.
    pub h: usize,
    /// Image width.
    pub w: usize,
    /// Channels.
    pub c: usize,
}

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (m, kkc) = l.shape().dims2()?;
        let g = f32_slice(s, l)?;
        let Col2Im { k, h, w, c } = *self;
        let (oh, ow, kc) = (h + 1 - k, w + 1 - k, k * c);
        if kkc != k * kc || m % (oh * ow) != 0 {
            return Err(candle_core::Error::Msg("col2im: bad shape".into()));
        }
        let n = m / (oh * ow);
        let out = col2im(g, kkc, *self);
        Ok((CpuStorage::F32(out), Shape::from((n, h, w, c))))
    }
}

/// Sum the rows of a patch-matrix gradient (`row_len` floats per row, the first `k·k·c` used)
/// back into an NHWC image.
fn col2im(g: &[f32], row_len: usize, Col2Im { k, h, w, c }: Col2Im) -> Vec<f32> {
    let (oh, ow, kc) = (h + 1 - k, w + 1 - k, k * c);
    let n = g.len() / row_len / (oh * ow);
    let mut out = vec![0f32; n * h * w * c];
    for (r, row) in g.chunks_exact(row_len).enumerate() {
        let b = r / (oh * ow);
        let oy = (r / ow) % oh;
        let ox = r % ow;
        for ky in 0..k {
            let dst = ((b * h + oy + ky) * w + ox) * c;
            for (o, v) in out[dst..dst + kc]
                .iter_mut()
                .zip(&row[ky * kc..(ky + 1) * kc])
            {
                *o += v;
            }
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

/// `a · b` as a new row-major matrix, by the `gemm` crate (what candle's CPU matmul calls) on
/// this thread, straight into an uninitialised buffer: no zero-fill and no copy of the result.
fn matmul(a: Mat<'_>, b: Mat<'_>) -> Result<Vec<f32>> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if b.rows != k || !a.fits() || !b.fits() {
        return Err(candle_core::Error::Msg("matmul: bad shapes".into()));
    }
    let mut out: Vec<f32> = Vec::with_capacity(m * n);
    let signed =
        |v: usize| isize::try_from(v).map_err(|_| candle_core::Error::Msg("matmul: stride".into()));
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
            gemm::gemm(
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
                gemm::Parallelism::None,
            );
            out.set_len(m * n);
        }
    }
    Ok(out)
}

/// A whole valid convolution as one op: `(x NHWC, w [k·k·c_in, c_out], b [c_out]) -> y NHWC`,
/// computed as im2col (with a ones column for the bias) + one matmul. The backward computes
/// `dW, db = colsᵀ·dY` and, only when `input_grad`, `dX = col2im(dY·Wᵀ)`: nothing is spent on
/// the image gradient of conv1 (candle's own matmul backward would always build it).
#[derive(Debug, Default)]
pub struct ConvOp {
    /// Kernel side.
    pub k: usize,
    /// Compute the input gradient.
    pub input_grad: bool,
    /// The forward pass's patch matrix, kept for the backward pass (taken by it).
    cols: std::sync::Mutex<Option<Vec<f32>>>,
}

impl ConvOp {
    /// A convolution with kernel side `k`.
    pub fn new(k: usize, input_grad: bool) -> Self {
        Self {
            k,
            input_grad,
            cols: std::sync::Mutex::new(None),
        }
    }
}

impl CustomOp3 for ConvOp {
    fn name(&self) -> &'static str {
        "conv-im2col-nhwc"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let ([n, h, w, c], co) = conv_dims(self.k, l1, l2, l3)?;
        let k = self.k;
        let (oh, ow) = (h + 1 - k, w + 1 - k);
        let out = self.forward(
            f32_slice(s1, l1)?,
            [n, h, w, c],
            f32_slice(s2, l2)?,
            f32_slice(s3, l3)?,
        )?;
        Ok((CpuStorage::F32(out), Shape::from((n, oh, ow, co))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (g_store, g_layout) = grad.storage_and_layout();
        let g = cpu_f32(&g_store, g_layout)?;
        self.backward(x, w, g)
    }
}

impl ConvOp {
    /// Forward on raw NHWC data: the `[n·oh·ow, c_out]` output; keeps the patch matrix.
    fn forward(
        &self,
        x: &[f32],
        [n, h, w, c]: [usize; 4],
        wt: &[f32],
        b: &[f32],
    ) -> Result<Vec<f32>> {
        let k = self.k;
        let co = b.len();
        let kkc = k * k * c;
        let m = n * (h + 1 - k) * (w + 1 - k);
        let cols = im2col(x, [n, h, w, c], k, true);
        let mut wa = Vec::with_capacity((kkc + 1) * co);
        wa.extend_from_slice(wt);
        wa.extend_from_slice(b);
        let out = matmul(Mat::rows(&cols, m, kkc + 1), Mat::rows(&wa, kkc + 1, co))?;
        if let Ok(mut slot) = self.cols.lock() {
            *slot = Some(cols);
        }
        Ok(out)
    }

    /// Backward from the output gradient `g` (`[n·oh·ow, c_out]`): `(dX if wanted, dW, db)`.
    fn backward(
        &self,
        x: &Tensor,
        w: &Tensor,
        g: &[f32],
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, h, wd, c) = x.dims4()?;
        let (kkc, co) = w.dims2()?;
        let k = self.k;
        let m = n * (h + 1 - k) * (wd + 1 - k);
        if g.len() != m * co {
            return Err(candle_core::Error::Msg(
                "conv backward: bad grad shape".into(),
            ));
        }
        let cached = self.cols.lock().ok().and_then(|mut c| c.take());
        let cols = match cached {
            Some(c) if c.len() == m * (kkc + 1) => c,
            _ => {
                let xv = x.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
                im2col(&xv, [n, h, wd, c], k, true)
            }
        };
        let dev = Device::Cpu;
        // [dW; db] = colsᵀ · dY.
        let gwa = matmul(Mat::rows(&cols, m, kkc + 1).t(), Mat::rows(g, m, co))?;
        drop(cols);
        let gwa = Tensor::from_vec(gwa, (kkc + 1, co), &dev)?;
        let gw = gwa.narrow(0, 0, kkc)?;
        let gb = gwa.narrow(0, kkc, 1)?.reshape(co)?;
        let gx = if self.input_grad {
            // dX = col2im(dY · Wᵀ).
            let wv = w.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
            let gc = matmul(Mat::rows(g, m, co), Mat::rows(&wv, kkc, co).t())?;
            let img = col2im(&gc, kkc, Col2Im { k, h, w: wd, c });
            Some(Tensor::from_vec(img, (n, h, wd, c), &dev)?)
        } else {
            None
        };
        Ok((gx, Some(gw), Some(gb)))
    }
}

/// `(NHWC input dims, output channels)` of a convolution's three operands, checked.
fn conv_dims(k: usize, x: &Layout, w: &Layout, b: &Layout) -> Result<([usize; 4], usize)> {
    let (n, h, wd, c) = x.shape().dims4()?;
    let (kkc, co) = w.shape().dims2()?;
    if kkc != k * k * c || b.shape().elem_count() != co || h < k || wd < k {
        return Err(candle_core::Error::Msg("conv: bad shapes".into()));
    }
    Ok(([n, h, wd, c], co))
}

/// The f32 data of a CPU tensor's storage (contiguous layouts only).
fn cpu_f32<'a>(s: &'a candle_core::Storage, l: &Layout) -> Result<&'a [f32]> {
    match s {
        candle_core::Storage::Cpu(s) => f32_slice(s, l),
        _ => Err(candle_core::Error::Msg(
            "custom op: CPU tensors only".into(),
        )),
    }
}

/// Convolution, 2x2/2 max-pool and activation as one op: `(x, w, b) -> act(maxpool(conv(x)))`,
/// NHWC. Same arithmetic as [`ConvOp`] then [`PoolAct`], but the full-size convolution output
/// and its gradient never become candle tensors (no graph node, no zero-filled gradient
/// accumulator of the biggest activation). Not used with batch norm, which sits in between.
#[derive(Debug, Default)]
pub struct ConvPoolAct {
    conv: ConvOp,
    act: Option<Act>,
    /// The convolution output, kept for the backward pass.
    y: std::sync::Mutex<Option<Vec<f32>>>,
}

impl CustomOp3 for ConvPoolAct {
    fn name(&self) -> &'static str {
        "conv-maxpool2-act-nhwc"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let ([n, h, w, c], co) = conv_dims(self.conv.k, l1, l2, l3)?;
        let k = self.conv.k;
        let act = self
            .act
            .ok_or_else(|| candle_core::Error::Msg("conv-pool: no activation".into()))?;
        let (oh, ow) = (h + 1 - k, w + 1 - k);
        let y = self.conv.forward(
            f32_slice(s1, l1)?,
            [n, h, w, c],
            f32_slice(s2, l2)?,
            f32_slice(s3, l3)?,
        )?;
        let out = pool_fwd(&y, [n, oh, ow, co], act);
        if let Ok(mut slot) = self.y.lock() {
            *slot = Some(y);
        }
        Ok((CpuStorage::F32(out), Shape::from((n, oh / 2, ow / 2, co))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, h, wd, _) = x.dims4()?;
        let co = w.dim(1)?;
        let k = self.conv.k;
        let act = self
            .act
            .ok_or_else(|| candle_core::Error::Msg("conv-pool: no activation".into()))?;
        let (oh, ow) = (h + 1 - k, wd + 1 - k);
        let y = self
            .y
            .lock()
            .ok()
            .and_then(|mut y| y.take())
            .ok_or_else(|| candle_core::Error::Msg("conv-pool backward before forward".into()))?;
        let grad = grad.contiguous()?;
        let (g_store, g_layout) = grad.storage_and_layout();
        let g = cpu_f32(&g_store, g_layout)?;
        if y.len() != n * oh * ow * co || g.len() != n * (oh / 2) * (ow / 2) * co {
            return Err(candle_core::Error::Msg(
                "conv-pool backward: bad shapes".into(),
            ));
        }
        let gy = pool_bwd_act(&y, g, [n, oh, ow, co], act);
        drop(y);
        self.conv.backward(x, w, &gy)
    }
}

/// [`ConvPoolAct`] as a tensor op: `act(maxpool2(conv(x)))`, NHWC.
pub fn conv_pool_act(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    k: usize,
    input_grad: bool,
    act: Act,
) -> Result<Tensor> {
    let op = ConvPoolAct {
        conv: ConvOp::new(k, input_grad),
        act: Some(act),
        y: std::sync::Mutex::new(None),
    };
    x.contiguous()?.apply_op3(w, b, op)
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

/// Fused 2x2/2 max-pool (floor: an odd last row/column is dropped) + activation on NHWC.
#[derive(Debug, Clone, Copy)]
pub struct PoolAct {
    /// The activation applied after the max.
    pub act: Act,
}

impl CustomOp1 for PoolAct {
    fn name(&self) -> &'static str {
        "maxpool2-act-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, h, w, c) = l.shape().dims4()?;
        let x = f32_slice(s, l)?;
        let (ph, pw) = (h / 2, w / 2);
        let out = pool_fwd(x, [n, h, w, c], self.act);
        Ok((CpuStorage::F32(out), Shape::from((n, ph, pw, c))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let g = arg.apply_op2_no_bwd(&grad.contiguous()?, &PoolActBwd { act: self.act })?;
        Ok(Some(g))
    }
}

/// Backward of [`PoolAct`]: `(x, grad_out) -> grad_x` (the gradient goes to the first max of each
/// window, times the activation's derivative there).
#[derive(Debug, Clone, Copy)]
pub struct PoolActBwd {
    /// The fused activation.
    pub act: Act,
}

impl CustomOp2 for PoolActBwd {
    fn name(&self) -> &'static str {
        "maxpool2-act-nhwc-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, h, w, c) = l1.shape().dims4()?;
        let x = f32_slice(s1, l1)?;
        let g = f32_slice(s2, l2)?;
        let (ph, pw) = (h / 2, w / 2);
        if g.len() != n * ph * pw * c {
            return Err(candle_core::Error::Msg(
                "pool backward: bad grad shape".into(),
            ));
        }
        let out = pool_bwd_act(x, g, [n, h, w, c], self.act);
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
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

/// A valid 4x4 convolution on NHWC `x` with a `[k·k·c_in, c_out]` weight and `[c_out]` bias,
/// returned as the `[n·oh·ow, c_out]` matrix (rows in NHW order) plus `(n, oh, ow)`.
/// `input_grad: false` skips the input gradient (conv1 on the image).
pub fn conv_rows(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    k: usize,
    input_grad: bool,
) -> Result<(Tensor, [usize; 3])> {
    let (n, h, wd, _) = x.dims4()?;
    let co = w.dim(1)?;
    let y = x
        .contiguous()?
        .apply_op3(w, b, ConvOp::new(k, input_grad))?;
    let (oh, ow) = (h + 1 - k, wd + 1 - k);
    Ok((y.reshape((n * oh * ow, co))?, [n, oh, ow]))
}

/// [`PoolAct`] as a tensor op.
pub fn pool_act(x: &Tensor, act: Act) -> Result<Tensor> {
    x.contiguous()?.apply_op1(PoolAct { act })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn rnd(shape: &[usize], seed: u64) -> Vec<f32> {
        use rand::{Rng, SeedableRng};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..shape.iter().product::<usize>())
            .map(|_| r.gen_range(-1.0f32..1.0))
            .collect()
    }

    fn max_rel(a: &Tensor, b: &Tensor) -> f32 {
        let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
        a.iter()
            .zip(&b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
            / scale
    }

    /// Custom conv + fused pool/act against stock candle (NCHW conv2d, max_pool2d, activation):
    /// forward values and the gradients w.r.t. input, weight and bias.
    #[test]
    fn custom_ops_match_stock_candle_with_gradients() {
        let dev = Device::Cpu;
        for act in [Act::Tanh, Act::Relu, Act::Leaky(0.05)] {
            let (n, c, h, w, co, k) = (2, 3, 13, 13, 5, 4); // even conv outputs (10x10)
            let x = Var::from_vec(rnd(&[n, c, h, w], 1), (n, c, h, w), &dev).unwrap();
            let w_oihw = rnd(&[co, c, k, k], 2);
            let wt = Var::from_vec(w_oihw.clone(), (co, c, k, k), &dev).unwrap();
            let bias = Var::from_vec(rnd(&[co], 3), co, &dev).unwrap();
            let proj = Tensor::from_vec(rnd(&[n, co, 5, 5], 4), (n, co, 5, 5), &dev).unwrap();

            // Stock.
            let y = x
                .as_tensor()
                .conv2d(wt.as_tensor(), 0, 1, 1, 1)
                .unwrap()
                .broadcast_add(&bias.as_tensor().reshape((1, co, 1, 1)).unwrap())
                .unwrap();
            // Max-pool as reshape + max: candle 0.11's `max_pool2d` backward multiplies the
            // gradient by the window's share of maxima (1/4 for a unique max) instead of routing
            // it to the max, so it is 4x too small; the reduction's backward is correct.
            let y = act
                .apply(&y)
                .unwrap()
                .reshape((n, co, 5, 2, 5, 2))
                .unwrap()
                .max(5)
                .unwrap()
                .max(3)
                .unwrap();
            let loss = (&y * &proj).unwrap().sum_all().unwrap();
            let g = loss.backward().unwrap();
            let (gx, gw, gb) = (
                g.get(x.as_tensor()).unwrap().clone(),
                g.get(wt.as_tensor()).unwrap().clone(),
                g.get(bias.as_tensor()).unwrap().clone(),
            );

            // Custom: weight as [(ky, kx, ci), co].
            let wmat = wt
                .as_tensor()
                .permute((2, 3, 1, 0))
                .unwrap()
                .reshape((k * k * c, co))
                .unwrap();
            let xn = x
                .as_tensor()
                .permute((0, 2, 3, 1))
                .unwrap()
                .contiguous()
                .unwrap();
            let (rows, [_, oh, ow]) = conv_rows(&xn, &wmat, bias.as_tensor(), k, true).unwrap();
            let z = pool_act(&rows.reshape((n, oh, ow, co)).unwrap(), act).unwrap();
            let z = z.permute((0, 3, 1, 2)).unwrap();
            assert!(max_rel(&z, &y) < 1e-5, "{act:?} forward");
            let loss2 = (&z * &proj).unwrap().sum_all().unwrap();
            let g2 = loss2.backward().unwrap();
            let ex = max_rel(g2.get(x.as_tensor()).unwrap(), &gx);
            let ew = max_rel(g2.get(wt.as_tensor()).unwrap(), &gw);
            let eb = max_rel(g2.get(bias.as_tensor()).unwrap(), &gb);
            assert!(
                ex < 1e-5 && ew < 1e-5 && eb < 1e-5,
                "{act:?}: {ex} {ew} {eb}"
            );

            // The fused op (convolution + pool + activation in one).
            let z3 = conv_pool_act(&xn, &wmat, bias.as_tensor(), k, true, act)
                .unwrap()
                .permute((0, 3, 1, 2))
                .unwrap();
            assert!(max_rel(&z3, &y) < 1e-5, "{act:?} fused forward");
            let g3 = (&z3 * &proj)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let ex = max_rel(g3.get(x.as_tensor()).unwrap(), &gx);
            let ew = max_rel(g3.get(wt.as_tensor()).unwrap(), &gw);
            let eb = max_rel(g3.get(bias.as_tensor()).unwrap(), &gb);
            assert!(
                ex < 1e-5 && ew < 1e-5 && eb < 1e-5,
                "{act:?} fused: {ex} {ew} {eb}"
            );
        }
    }
}
