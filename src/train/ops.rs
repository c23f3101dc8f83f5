//! Custom candle ops (through candle's public `CustomOp1`/`CustomOp2` API) that make TrailNet
//! training fast on a CPU, all channels-last (NHWC):
//!
//! * [`Im2Col`]: the k x k patches of an NHWC image (any [`ConvGeom`]: kernel, stride, zero
//!   padding) as rows of a matrix, so that a convolution is one matmul with a `[k·k·c_in, c_out]`
//!   weight (column order `(ky, kx, c)`); its backward is [`Col2Im`]. When the input is not a
//!   variable (conv1 on the image) candle never calls the backward, so the image gradient is
//!   skipped for free. Stride 1 without padding (TrailNet) keeps its own copy loops.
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
            candle_core::Error::Msg(format!(
                "conv: a {k}x{k} kernel (stride {s}, pad {p}) does not fit {h}x{w}",
                k = self.k,
                s = self.stride,
                p = self.pad
            ))
        })
    }
}

/// NHWC image -> `[n·oh·ow, k·k·c]` patch matrix (zero padding, any stride).
#[derive(Debug, Clone, Copy)]
pub struct Im2Col {
    /// The convolution's geometry.
    pub geom: ConvGeom,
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

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, h, w, c) = l.shape().dims4()?;
        let x = f32_slice(s, l)?;
        let g = self.geom;
        let (oh, ow) = g.out_or_err(h, w)?;
        let out = im2col(x, [n, h, w, c], g, false);
        Ok((
            CpuStorage::F32(out),
            Shape::from((n * oh * ow, g.k * g.k * c)),
        ))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (_, h, w, c) = arg.dims4()?;
        let g = grad.contiguous()?.apply_op1_no_bwd(&Col2Im {
            geom: self.geom,
            h,
            w,
            c,
        })?;
        Ok(Some(g))
    }
}

/// The adjoint of [`Im2Col`]: sums patch-matrix gradients back into an NHWC image (what fell on
/// the padding is dropped).
#[derive(Debug, Clone, Copy)]
pub struct Col2Im {
    /// The convolution's geometry.
    pub geom: ConvGeom,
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
        let Col2Im { geom, h, w, c } = *self;
        let (oh, ow) = geom.out_or_err(h, w)?;
        if kkc != geom.k * geom.k * c || m % (oh * ow) != 0 {
            return Err(candle_core::Error::Msg("col2im: bad shape".into()));
        }
        let n = m / (oh * ow);
        let out = col2im(g, kkc, *self);
        Ok((CpuStorage::F32(out), Shape::from((n, h, w, c))))
    }
}

/// Sum the rows of a patch-matrix gradient (`row_len` floats per row, the first `k·k·c` used)
/// back into an NHWC image.
fn col2im(g: &[f32], row_len: usize, Col2Im { geom, h, w, c }: Col2Im) -> Vec<f32> {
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

/// A whole convolution (any [`ConvGeom`]) as one op: `(x NHWC, w [k·k·c_in, c_out], b [c_out]) -> y NHWC`,
/// computed as im2col (with a ones column for the bias) + one matmul. The backward computes
/// `dW, db = colsᵀ·dY` and, only when `input_grad`, `dX = col2im(dY·Wᵀ)`: nothing is spent on
/// the image gradient of conv1 (candle's own matmul backward would always build it).
#[derive(Debug, Default)]
pub struct ConvOp {
    /// Kernel, stride, padding.
    pub geom: ConvGeom,
    /// Compute the input gradient.
    pub input_grad: bool,
    /// The forward pass's patch matrix, kept for the backward pass (taken by it).
    cols: std::sync::Mutex<Option<Vec<f32>>>,
}

impl ConvOp {
    /// A valid stride-1 convolution with kernel side `k`.
    pub fn new(k: usize, input_grad: bool) -> Self {
        Self::with_geom(ConvGeom::valid(k), input_grad)
    }

    /// A convolution of any geometry.
    pub fn with_geom(geom: ConvGeom, input_grad: bool) -> Self {
        Self {
            geom,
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
        let ([n, h, w, c], co, [oh, ow]) = conv_dims(self.geom, l1, l2, l3)?;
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
        let g = self.geom;
        let co = b.len();
        let kkc = g.k * g.k * c;
        let (oh, ow) = g.out_or_err(h, w)?;
        let m = n * oh * ow;
        let cols = im2col(x, [n, h, w, c], g, true);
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
        let geom = self.geom;
        let (oh, ow) = geom.out_or_err(h, wd)?;
        let m = n * oh * ow;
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
                im2col(&xv, [n, h, wd, c], geom, true)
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
            let img = col2im(&gc, kkc, Col2Im { geom, h, w: wd, c });
            Some(Tensor::from_vec(img, (n, h, wd, c), &dev)?)
        } else {
            None
        };
        Ok((gx, Some(gw), Some(gb)))
    }
}

/// `(NHWC input dims, output channels, output height and width)` of a convolution's three
/// operands, checked.
fn conv_dims(
    g: ConvGeom,
    x: &Layout,
    w: &Layout,
    b: &Layout,
) -> Result<([usize; 4], usize, [usize; 2])> {
    let (n, h, wd, c) = x.shape().dims4()?;
    let (kkc, co) = w.shape().dims2()?;
    let (oh, ow) = g.out_or_err(h, wd)?;
    if kkc != g.k * g.k * c || b.shape().elem_count() != co {
        return Err(candle_core::Error::Msg("conv: bad shapes".into()));
    }
    Ok(([n, h, wd, c], co, [oh, ow]))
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
        let ([n, h, w, c], co, [oh, ow]) = conv_dims(self.conv.geom, l1, l2, l3)?;
        let act = self
            .act
            .ok_or_else(|| candle_core::Error::Msg("conv-pool: no activation".into()))?;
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
        let act = self
            .act
            .ok_or_else(|| candle_core::Error::Msg("conv-pool: no activation".into()))?;
        let (oh, ow) = self.conv.geom.out_or_err(h, wd)?;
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

/// [`ConvPoolAct`] as a tensor op: `act(maxpool2(conv(x)))`, NHWC, valid stride-1 `k` x `k`.
pub fn conv_pool_act(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    k: usize,
    input_grad: bool,
    act: Act,
) -> Result<Tensor> {
    conv_pool_act_with(x, w, b, ConvGeom::valid(k), input_grad, act)
}

/// [`ConvPoolAct`] as a tensor op for any geometry.
pub fn conv_pool_act_with(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    geom: ConvGeom,
    input_grad: bool,
    act: Act,
) -> Result<Tensor> {
    let op = ConvPoolAct {
        conv: ConvOp::with_geom(geom, input_grad),
        act: Some(act),
        y: std::sync::Mutex::new(None),
    };
    x.contiguous()?.apply_op3(w, b, op)
}

/// Per-channel (mean, variance) of a batch norm.
pub type MeanVar = (Vec<f32>, Vec<f32>);

/// Batch statistics of a [`ConvBnAct`] in training mode, per channel: (mean, biased variance),
/// filled by the forward pass.
pub type BnBatchStats = std::sync::Arc<std::sync::Mutex<Option<MeanVar>>>;

/// What [`ConvBnAct`]'s forward keeps for its backward.
#[derive(Debug)]
struct BnSaved {
    /// The normalised convolution output `(y - mean)·inv`, `[m, c]`.
    xhat: Vec<f32>,
    /// The pre-activation `gamma·xhat + beta`, `[m, c]`.
    z: Vec<f32>,
    /// `1 / sqrt(var + eps)` per channel.
    inv: Vec<f32>,
}

/// Convolution, batch norm, activation and optionally a 2x2/2 max-pool as one op:
/// `(x NHWC, w [k·k·c_in, c_out], p = [bias; gamma; beta] (3·c_out)) -> act(bn(conv(x)))`
/// (then pooled), NHWC. Training mode normalises with the batch statistics (per channel over
/// the `n·oh·ow` rows, biased variance, accumulated in f64), which it publishes through
/// [`Self::batch_stats`]; inference mode with given running statistics. The backward is the
/// standard batch-norm backward fused with the activation (and pool) derivative, then the
/// convolution's. Neither the convolution output nor its gradient becomes a candle tensor.
#[derive(Debug)]
pub struct ConvBnAct {
    conv: ConvOp,
    act: Act,
    pool: bool,
    eps: f32,
    /// `Some((mean, var))`: normalise with these (inference); `None`: batch statistics.
    running: Option<MeanVar>,
    saved: std::sync::Mutex<Option<BnSaved>>,
    stats: BnBatchStats,
}

impl ConvBnAct {
    /// The op; `running` as in the struct (inference statistics, or `None` for training).
    pub fn new(
        geom: ConvGeom,
        input_grad: bool,
        act: Act,
        pool: bool,
        eps: f32,
        running: Option<MeanVar>,
    ) -> Self {
        Self {
            conv: ConvOp::with_geom(geom, input_grad),
            act,
            pool,
            eps,
            running,
            saved: std::sync::Mutex::new(None),
            stats: BnBatchStats::default(),
        }
    }

    /// Where the forward pass leaves its batch statistics (training mode).
    pub fn batch_stats(&self) -> BnBatchStats {
        self.stats.clone()
    }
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

impl CustomOp3 for ConvBnAct {
    fn name(&self) -> &'static str {
        "conv-bn-act-nhwc"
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
        let (n, h, wd, c) = l1.shape().dims4()?;
        let (kkc, co) = l2.shape().dims2()?;
        let g = self.conv.geom;
        let (oh, ow) = g.out_or_err(h, wd)?;
        let p = f32_slice(s3, l3)?;
        if kkc != g.k * g.k * c || p.len() != 3 * co {
            return Err(candle_core::Error::Msg("conv-bn: bad shapes".into()));
        }
        let (bias, rest) = p.split_at(co);
        let (gamma, beta) = rest.split_at(co);
        // The convolution output, normalised in place into xhat.
        let mut xhat =
            self.conv
                .forward(f32_slice(s1, l1)?, [n, h, wd, c], f32_slice(s2, l2)?, bias)?;
        let (mean, var) = match &self.running {
            Some((m, v)) if m.len() == co && v.len() == co => (m.clone(), v.clone()),
            Some(_) => {
                return Err(candle_core::Error::Msg(
                    "conv-bn: running statistics of the wrong size".into(),
                ))
            }
            None => channel_stats(&xhat, co),
        };
        let inv: Vec<f32> = var.iter().map(|v| 1.0 / (v + self.eps).sqrt()).collect();
        let mut z = vec![0f32; xhat.len()];
        for (row, zrow) in xhat.chunks_exact_mut(co).zip(z.chunks_exact_mut(co)) {
            let per = mean.iter().zip(&inv).zip(gamma.iter().zip(beta));
            for ((x, zv), ((mu, i), (g, b))) in row.iter_mut().zip(zrow.iter_mut()).zip(per) {
                let v = (*x - mu) * i;
                *x = v;
                *zv = g * v + b;
            }
        }
        let (out, shape) = if self.pool {
            (
                pool_fwd(&z, [n, oh, ow, co], self.act),
                Shape::from((n, oh / 2, ow / 2, co)),
            )
        } else {
            (act_fwd(&z, self.act), Shape::from((n, oh, ow, co)))
        };
        if self.running.is_none() {
            if let Ok(mut s) = self.stats.lock() {
                *s = Some((mean, var));
            }
        }
        if let Ok(mut slot) = self.saved.lock() {
            *slot = Some(BnSaved { xhat, z, inv });
        }
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        p: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, h, wd, _) = x.dims4()?;
        let co = w.dim(1)?;
        let (oh, ow) = self.conv.geom.out_or_err(h, wd)?;
        let m = n * oh * ow;
        let BnSaved { xhat, z, inv } = self
            .saved
            .lock()
            .ok()
            .and_then(|mut s| s.take())
            .ok_or_else(|| candle_core::Error::Msg("conv-bn backward before forward".into()))?;
        let grad = grad.contiguous()?;
        let (g_store, g_layout) = grad.storage_and_layout();
        let g = cpu_f32(&g_store, g_layout)?;
        let want = if self.pool {
            n * (oh / 2) * (ow / 2) * co
        } else {
            m * co
        };
        if xhat.len() != m * co || g.len() != want {
            return Err(candle_core::Error::Msg(
                "conv-bn backward: bad shapes".into(),
            ));
        }
        let mut dz = if self.pool {
            pool_bwd_act(&z, g, [n, oh, ow, co], self.act)
        } else {
            act_bwd(&z, g, self.act)
        };
        drop(z);
        let pv = p.contiguous()?.to_vec1::<f32>()?;
        let gamma = &pv[co..2 * co];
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
        if self.running.is_none() {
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
        drop(xhat);
        let (gx, gw, gb) = self.conv.backward(x, w, &dz)?;
        let gb = gb
            .ok_or_else(|| candle_core::Error::Msg("conv-bn: no bias gradient".into()))?
            .to_vec1::<f32>()?;
        let mut gp = gb;
        gp.extend(dgamma.iter().map(|v| *v as f32));
        gp.extend(dbeta.iter().map(|v| *v as f32));
        let gp = Tensor::from_vec(gp, 3 * co, &Device::Cpu)?;
        Ok((gx, gw, Some(gp)))
    }
}

/// Convolution + batch norm + activation (+ 2x2/2 max-pool when `pool`) on NHWC `x` as one
/// [`ConvBnAct`] op. `running: None` is training mode: the batch's per-channel (mean, biased
/// variance) are returned too. Gradients flow to `w`, `b`, `gamma`, `beta` (and to `x` when
/// `input_grad`).
#[allow(clippy::too_many_arguments)]
pub fn conv_bn_act(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    geom: ConvGeom,
    input_grad: bool,
    act: Act,
    pool: bool,
    eps: f32,
    running: Option<MeanVar>,
) -> Result<(Tensor, Option<MeanVar>)> {
    let p = Tensor::cat(&[b, gamma, beta], 0)?;
    let op = ConvBnAct::new(geom, input_grad, act, pool, eps, running);
    let stats = op.batch_stats();
    let y = x.contiguous()?.apply_op3(w, &p, op)?;
    let s = stats.lock().ok().and_then(|mut s| s.take());
    Ok((y, s))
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

/// A valid stride-1 `k` x `k` convolution on NHWC `x` with a `[k·k·c_in, c_out]` weight and
/// `[c_out]` bias, returned as the `[n·oh·ow, c_out]` matrix (rows in NHW order) plus
/// `(n, oh, ow)`. `input_grad: false` skips the input gradient (conv1 on the image).
pub fn conv_rows(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    k: usize,
    input_grad: bool,
) -> Result<(Tensor, [usize; 3])> {
    conv_rows_with(x, w, b, ConvGeom::valid(k), input_grad)
}

/// [`conv_rows`] for any geometry (kernel, stride, zero padding).
pub fn conv_rows_with(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    geom: ConvGeom,
    input_grad: bool,
) -> Result<(Tensor, [usize; 3])> {
    let (n, h, wd, _) = x.dims4()?;
    let co = w.dim(1)?;
    let (oh, ow) = geom.out_or_err(h, wd)?;
    let y = x
        .contiguous()?
        .apply_op3(w, b, ConvOp::with_geom(geom, input_grad))?;
    Ok((y.reshape((n * oh * ow, co))?, [n, oh, ow]))
}

/// [`PoolAct`] as a tensor op.
pub fn pool_act(x: &Tensor, act: Act) -> Result<Tensor> {
    x.contiguous()?.apply_op1(PoolAct { act })
}

/// Softmax over dimension `dim`, from candle's differentiable ops: `exp(x - max)` over its sum
/// (the maximum taken out first, so no exponent overflows).
pub fn softmax(x: &Tensor, dim: usize) -> Result<Tensor> {
    let e = x.broadcast_sub(&x.max_keepdim(dim)?)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(dim)?)
}

/// Log-softmax over dimension `dim`: `(x - max) - ln(sum(exp(x - max)))`, differentiable.
pub fn log_softmax(x: &Tensor, dim: usize) -> Result<Tensor> {
    let shifted = x.broadcast_sub(&x.max_keepdim(dim)?)?;
    let log_sum = shifted.exp()?.sum_keepdim(dim)?.log()?;
    shifted.broadcast_sub(&log_sum)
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

    /// `[k·k·c_in, c_out]` (rows `(ky, kx, c)`) from an OIHW weight tensor.
    fn oihw_to_rows(w: &Tensor) -> Tensor {
        let (co, c, k, _) = w.dims4().unwrap();
        w.permute((2, 3, 1, 0))
            .unwrap()
            .reshape((k * k * c, co))
            .unwrap()
    }

    fn grads3(loss: &Tensor, vars: [&Var; 3]) -> [Tensor; 3] {
        let g = loss.backward().unwrap();
        vars.map(|v| g.get(v.as_tensor()).unwrap().clone())
    }

    fn assert_grads_close(a: &[Tensor; 3], b: &[Tensor; 3], what: &str) {
        let e: Vec<f32> = a.iter().zip(b).map(|(x, y)| max_rel(x, y)).collect();
        assert!(e.iter().all(|v| *v < 1e-5), "{what}: dx dw db {e:?}");
    }

    /// Custom conv (alone, with the pool/act op after it, and fused with it) against stock
    /// candle (NCHW conv2d with stride and padding, max as reshape + max, activation): forward
    /// values and the gradients w.r.t. input, weight and bias, for TrailNet's valid 4x4 and
    /// strided / padded / odd-sized geometries (an odd conv output drops its last row/column
    /// in the pool).
    #[test]
    fn custom_ops_match_stock_candle_with_gradients() {
        let dev = Device::Cpu;
        // (h, w, c_in, c_out, geometry). Candle 0.11's conv2d backward takes the output
        // padding of its transposed convolution from the height alone, so the strided cases
        // leave the same remainder `(size + 2·pad - k) % stride` in both directions (the
        // adjoint test below covers unequal remainders).
        let cases = [
            (13, 13, 3, 5, ConvGeom::valid(4)),
            (12, 10, 3, 4, ConvGeom::new(3, 2, 1)),
            (9, 10, 4, 3, ConvGeom::new(5, 1, 2)),
            (11, 9, 2, 6, ConvGeom::new(3, 1, 1)),
            (14, 18, 3, 4, ConvGeom::new(7, 4, 3)),
            (8, 10, 5, 3, ConvGeom::new(1, 2, 0)),
            (10, 13, 3, 2, ConvGeom::new(5, 3, 1)),
            (9, 8, 2, 3, ConvGeom::new(2, 1, 1)),
        ];
        let acts = [Act::Tanh, Act::Relu, Act::Leaky(0.05)];
        for (i, &(h, w, c, co, g)) in cases.iter().enumerate() {
            let act = acts[i % 3];
            let n = 2;
            let what = format!("{g:?} {h}x{w}x{c}->{co} {act:?}");
            let (oh, ow) = g.out(h, w).unwrap();
            let (ph, pw) = (oh / 2, ow / 2);
            let x = Var::from_vec(rnd(&[n, c, h, w], 1), (n, c, h, w), &dev).unwrap();
            let wt = Var::from_vec(rnd(&[co, c, g.k, g.k], 2), (co, c, g.k, g.k), &dev).unwrap();
            let bias = Var::from_vec(rnd(&[co], 3), co, &dev).unwrap();
            let proj_conv =
                Tensor::from_vec(rnd(&[n, co, oh, ow], 4), (n, co, oh, ow), &dev).unwrap();
            let proj = Tensor::from_vec(rnd(&[n, co, ph, pw], 5), (n, co, ph, pw), &dev).unwrap();
            let vars = [&x, &wt, &bias];

            // Stock.
            let y = x
                .as_tensor()
                .conv2d(wt.as_tensor(), g.pad, g.stride, 1, 1)
                .unwrap()
                .broadcast_add(&bias.as_tensor().reshape((1, co, 1, 1)).unwrap())
                .unwrap();
            assert_eq!(y.dims4().unwrap(), (n, co, oh, ow), "{what}");
            let g_conv = grads3(&(&y * &proj_conv).unwrap().sum_all().unwrap(), vars);
            // Max-pool as reshape + max: candle 0.11's `max_pool2d` backward multiplies the
            // gradient by the window's share of maxima (1/4 for a unique max) instead of routing
            // it to the max, so it is 4x too small; the reduction's backward is correct.
            let yp = act
                .apply(&y)
                .unwrap()
                .narrow(2, 0, 2 * ph)
                .unwrap()
                .narrow(3, 0, 2 * pw)
                .unwrap()
                .reshape((n, co, ph, 2, pw, 2))
                .unwrap()
                .max(5)
                .unwrap()
                .max(3)
                .unwrap();
            let g_pool = grads3(&(&yp * &proj).unwrap().sum_all().unwrap(), vars);

            // Custom: weight as [(ky, kx, ci), co], input NHWC.
            let wmat = oihw_to_rows(wt.as_tensor());
            let xn = x
                .as_tensor()
                .permute((0, 2, 3, 1))
                .unwrap()
                .contiguous()
                .unwrap();
            let (rows, [_, oh2, ow2]) =
                conv_rows_with(&xn, &wmat, bias.as_tensor(), g, true).unwrap();
            assert_eq!((oh2, ow2), (oh, ow), "{what}");
            let z = rows
                .reshape((n, oh, ow, co))
                .unwrap()
                .permute((0, 3, 1, 2))
                .unwrap();
            assert!(max_rel(&z, &y) < 1e-5, "{what}: conv forward");
            let g2 = grads3(&(&z * &proj_conv).unwrap().sum_all().unwrap(), vars);
            assert_grads_close(&g2, &g_conv, &format!("{what}: conv"));

            // Then the pool/act op.
            let zp = pool_act(&rows.reshape((n, oh, ow, co)).unwrap(), act)
                .unwrap()
                .permute((0, 3, 1, 2))
                .unwrap();
            assert!(max_rel(&zp, &yp) < 1e-5, "{what}: pool forward");
            let g3 = grads3(&(&zp * &proj).unwrap().sum_all().unwrap(), vars);
            assert_grads_close(&g3, &g_pool, &format!("{what}: conv + pool"));

            // The fused op (convolution + pool + activation in one).
            let z4 = conv_pool_act_with(&xn, &wmat, bias.as_tensor(), g, true, act)
                .unwrap()
                .permute((0, 3, 1, 2))
                .unwrap();
            assert!(max_rel(&z4, &yp) < 1e-5, "{what}: fused forward");
            let g4 = grads3(&(&z4 * &proj).unwrap().sum_all().unwrap(), vars);
            assert_grads_close(&g4, &g_pool, &format!("{what}: fused"));

            // Without the input gradient (conv1 on the image, not a variable): the same weight
            // gradients.
            let g5 = (&conv_pool_act_with(&xn.detach(), &wmat, bias.as_tensor(), g, false, act)
                .unwrap()
                .permute((0, 3, 1, 2))
                .unwrap()
                * &proj)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            assert!(max_rel(g5.get(wt.as_tensor()).unwrap(), &g_pool[1]) < 1e-5);
        }
        // TrailNet's entry points are the valid stride-1 geometry.
        assert_eq!(ConvGeom::valid(4), ConvGeom::new(4, 1, 0));
        assert_eq!(ConvGeom::new(3, 2, 1).out(101, 101), Some((51, 51)));
        assert_eq!(ConvGeom::new(5, 1, 0).out(4, 9), None);
    }

    /// The fused convolution + batch norm + activation (+ pool) against stock candle (NCHW
    /// conv2d, batch norm from tensor ops, activation, max as reshape + max): forward values,
    /// the batch statistics and the gradients w.r.t. input, weight, bias, gamma and beta, in
    /// training mode (batch statistics) and inference mode (given running statistics).
    #[test]
    fn conv_bn_act_matches_stock_candle_with_gradients() {
        let dev = Device::Cpu;
        let eps = 1e-5f32;
        let cases = [
            (13, 13, 3, 5, ConvGeom::valid(4), true),
            (12, 10, 3, 4, ConvGeom::new(3, 2, 1), false),
            (9, 10, 4, 3, ConvGeom::new(5, 1, 2), true),
            (11, 9, 2, 6, ConvGeom::new(3, 1, 1), false),
            (10, 12, 3, 4, ConvGeom::new(3, 2, 1), true),
            (8, 10, 5, 3, ConvGeom::new(1, 2, 0), false),
        ];
        let acts = [Act::Relu, Act::Tanh, Act::Leaky(0.05)];
        for (i, &(h, w, c, co, g, pool)) in cases.iter().enumerate() {
            for train in [true, false] {
                let act = acts[i % 3];
                let n = 3;
                let what = format!("{g:?} {h}x{w}x{c}->{co} {act:?} pool {pool} train {train}");
                let (oh, ow) = g.out(h, w).unwrap();
                let (ph, pw) = if pool { (oh / 2, ow / 2) } else { (oh, ow) };
                let x = Var::from_vec(rnd(&[n, c, h, w], 11), (n, c, h, w), &dev).unwrap();
                let wt =
                    Var::from_vec(rnd(&[co, c, g.k, g.k], 12), (co, c, g.k, g.k), &dev).unwrap();
                let bias = Var::from_vec(rnd(&[co], 13), co, &dev).unwrap();
                let gam: Vec<f32> = rnd(&[co], 14).iter().map(|v| 1.0 + 0.5 * v).collect();
                let gamma = Var::from_vec(gam, co, &dev).unwrap();
                let beta = Var::from_vec(rnd(&[co], 15), co, &dev).unwrap();
                let rm: Vec<f32> = rnd(&[co], 16).iter().map(|v| 0.3 * v).collect();
                let rv: Vec<f32> = rnd(&[co], 17).iter().map(|v| 1.0 + 0.5 * v).collect();
                let proj =
                    Tensor::from_vec(rnd(&[n, co, ph, pw], 18), (n, co, ph, pw), &dev).unwrap();
                let vars = [&x, &wt, &bias, &gamma, &beta];
                let grads = |loss: &Tensor| -> Vec<Tensor> {
                    let gs = loss.backward().unwrap();
                    vars.iter()
                        .map(|v| gs.get(v.as_tensor()).unwrap().clone())
                        .collect()
                };
                let per_ch = |v: &Tensor| v.reshape((1, co, 1, 1)).unwrap();

                // Stock.
                let y = x
                    .as_tensor()
                    .conv2d(wt.as_tensor(), g.pad, g.stride, 1, 1)
                    .unwrap()
                    .broadcast_add(&per_ch(bias.as_tensor()))
                    .unwrap();
                let (mean, var) = if train {
                    let mean = y.mean_keepdim(3).unwrap().mean_keepdim(2).unwrap();
                    let mean = mean.mean_keepdim(0).unwrap();
                    let d = y.broadcast_sub(&mean).unwrap();
                    let var = d.sqr().unwrap().mean_keepdim(3).unwrap();
                    let var = var.mean_keepdim(2).unwrap().mean_keepdim(0).unwrap();
                    (mean, var)
                } else {
                    (
                        Tensor::from_slice(&rm, (1, co, 1, 1), &dev).unwrap(),
                        Tensor::from_slice(&rv, (1, co, 1, 1), &dev).unwrap(),
                    )
                };
                let zs = y
                    .broadcast_sub(&mean)
                    .unwrap()
                    .broadcast_div(&(var.clone() + f64::from(eps)).unwrap().sqrt().unwrap())
                    .unwrap()
                    .broadcast_mul(&per_ch(gamma.as_tensor()))
                    .unwrap()
                    .broadcast_add(&per_ch(beta.as_tensor()))
                    .unwrap();
                let mut ys = act.apply(&zs).unwrap();
                if pool {
                    ys = ys
                        .narrow(2, 0, 2 * ph)
                        .unwrap()
                        .narrow(3, 0, 2 * pw)
                        .unwrap()
                        .reshape((n, co, ph, 2, pw, 2))
                        .unwrap()
                        .max(5)
                        .unwrap()
                        .max(3)
                        .unwrap();
                }
                let g_stock = grads(&(&ys * &proj).unwrap().sum_all().unwrap());

                // Fused.
                let xn = x
                    .as_tensor()
                    .permute((0, 2, 3, 1))
                    .unwrap()
                    .contiguous()
                    .unwrap();
                let running = (!train).then(|| (rm.clone(), rv.clone()));
                let (yf, stats) = conv_bn_act(
                    &xn,
                    &oihw_to_rows(wt.as_tensor()),
                    bias.as_tensor(),
                    gamma.as_tensor(),
                    beta.as_tensor(),
                    g,
                    true,
                    act,
                    pool,
                    eps,
                    running,
                )
                .unwrap();
                let yf = yf.permute((0, 3, 1, 2)).unwrap();
                assert!(max_rel(&yf, &ys) < 1e-5, "{what}: forward");
                assert_eq!(stats.is_some(), train, "{what}");
                if let Some((m, v)) = stats {
                    let m = Tensor::from_vec(m, co, &dev).unwrap();
                    let v = Tensor::from_vec(v, co, &dev).unwrap();
                    assert!(max_rel(&m, &mean) < 1e-5, "{what}: mean");
                    assert!(max_rel(&v, &var) < 1e-5, "{what}: var");
                }
                let g_fused = grads(&(&yf * &proj).unwrap().sum_all().unwrap());
                for (j, (a, b)) in g_fused.iter().zip(&g_stock).enumerate() {
                    if train && j == 2 {
                        // The bias gradient is zero through batch statistics: rounding only.
                        let m = a
                            .abs()
                            .unwrap()
                            .max_all()
                            .unwrap()
                            .to_scalar::<f32>()
                            .unwrap();
                        assert!(m < 1e-4, "{what}: bias grad {m}");
                    } else {
                        let e = max_rel(a, b);
                        assert!(e < 1e-4, "{what}: grad {j}: {e}");
                    }
                }
            }
        }
    }

    /// Timing of the weight-gradient product in both orientations for TrailNet's and the
    /// small net's first layers: `colsᵀ·dY` against `(dYᵀ·cols)ᵀ`.
    #[test]
    #[ignore = "benchmark"]
    fn weight_grad_orientation_bench() {
        for (m, k, n) in [
            (153664, 49, 32),
            (33856, 513, 32),
            (41616, 28, 32),
            (10816, 289, 64),
        ] {
            let cols = rnd(&[m, k], 1);
            let g = rnd(&[m, n], 2);
            let time = |f: &dyn Fn() -> Vec<f32>| {
                let t = std::time::Instant::now();
                for _ in 0..5 {
                    std::hint::black_box(f());
                }
                t.elapsed().as_secs_f64() / 5.0 * 1e3
            };
            let a = time(&|| matmul(Mat::rows(&cols, m, k).t(), Mat::rows(&g, m, n)).unwrap());
            let b = time(&|| matmul(Mat::rows(&g, m, n).t(), Mat::rows(&cols, m, k)).unwrap());
            println!("{m}x{k}x{n}: colsT.dY {a:.2} ms, dYT.cols {b:.2} ms");
        }
    }

    /// The standalone im2col / col2im ops are adjoint: <im2col(x), g> = <x, col2im(g)>.
    #[test]
    fn im2col_and_col2im_are_adjoint() {
        let dev = Device::Cpu;
        for g in [
            ConvGeom::valid(3),
            ConvGeom::new(3, 2, 1),
            ConvGeom::new(4, 3, 2),
        ] {
            let (n, h, w, c) = (2, 7, 9, 3);
            let (oh, ow) = g.out(h, w).unwrap();
            let x = Tensor::from_vec(rnd(&[n, h, w, c], 7), (n, h, w, c), &dev).unwrap();
            let cols = x.apply_op1_no_bwd(&Im2Col { geom: g }).unwrap();
            let m = n * oh * ow;
            assert_eq!(cols.dims2().unwrap(), (m, g.k * g.k * c));
            let gv = Tensor::from_vec(rnd(&[m, g.k * g.k * c], 8), cols.shape(), &dev).unwrap();
            let back = gv.apply_op1_no_bwd(&Col2Im { geom: g, h, w, c }).unwrap();
            let lhs = (&cols * &gv)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            let rhs = (&x * &back)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(
                (lhs - rhs).abs() < 1e-3 * lhs.abs().max(1.0),
                "{g:?}: {lhs} {rhs}"
            );
        }
    }
}
