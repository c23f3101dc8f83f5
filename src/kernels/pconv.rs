//! A direct convolution at an explicit list of output points, vectorised over output channels:
//! for strided and zero-padded 2-D convolutions (the small network's 3x3/2 pad-1 layers), which
//! the flat-row kernel of [`super::conv`] cannot express.
//!
//! Input: `c` planes of `lin` values (the image already zero-padded, see
//! [`PointConv::pad_into`]). Output `n` points per channel, `[o][n]`: point `i` of channel `oc`
//! is `act(bias[oc] + sum over (ic, t) of w[oc][ic][t] * x[points[i] + ic*lin + offsets[t]])`,
//! where `act` is the identity or relu (`v > 0 ? v : 0`). With `points[i] = s*oy*Wp + s*ox` and
//! `offsets[t] = ky*Wp + kx` this is a stride-`s` convolution whose output is NCHW directly.
//!
//! Paths: the scalar reference; AVX2 + FMA with blocks of 16 channels (2 vectors) x 6 points (12 accumulators);
//! AVX-512F with blocks of 32 channels (2 vectors) x 8 points (16 accumulators); a layer with
//! few weights (the first) loops over its channel blocks inside each block of points, the
//! others the other way round. Each input value is broadcast once per block for all its
//! channels. Every path sums an output's terms in
//! the same order with one fused multiply-add each, starting from 0, then adds the bias, then
//! applies the activation: the paths agree bit for bit. The vector paths leave out the terms that
//! multiply the zero padding (see `group_points`), which add nothing to a sum that starts at +0.

use super::Isa;

/// Channels per block of the AVX2 kernel.
const CB2: usize = 16;
/// Points per block of the AVX2 kernel.
#[cfg(target_arch = "x86_64")]
const PB2: usize = 6;
/// Channels per block of the AVX-512 kernel.
const CB5: usize = 32;
/// Points per block of the AVX-512 kernel.
const PB5: usize = 8;

/// Why a geometry cannot be built or run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("point convolution: {0}")]
pub struct PointConvError(String);

/// A 2-D convolution's geometry: input `[c, h, w]`, kernel `kh x kw`, stride, zero padding
/// `(top, bottom, left, right)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Conv2dGeometry {
    /// Input channels, height, width.
    pub input: (usize, usize, usize),
    /// Kernel height and width.
    pub kernel: (usize, usize),
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding: top, bottom, left, right.
    pub pad: (usize, usize, usize, usize),
}

impl Conv2dGeometry {
    /// Padded height and width.
    pub fn padded_hw(&self) -> (usize, usize) {
        let (_, h, w) = self.input;
        let (t, b, l, r) = self.pad;
        (h + t + b, w + l + r)
    }

    /// Output height and width (floor), `None` when the kernel does not fit.
    pub fn output_hw(&self) -> Option<(usize, usize)> {
        let (hp, wp) = self.padded_hw();
        let (kh, kw) = self.kernel;
        if self.stride == 0 || kh == 0 || kw == 0 || kh > hp || kw > wp {
            return None;
        }
        Some(((hp - kh) / self.stride + 1, (wp - kw) / self.stride + 1))
    }
}

/// A point convolution with its weights packed for the kernels.
#[derive(Debug, Clone)]
pub struct PointConv {
    geo: Conv2dGeometry,
    c: usize,
    lin: usize,
    o: usize,
    /// `ic * lin + offsets[t]` for every `(ic, t)`, in the weights' order.
    reads: Vec<usize>,
    /// The input offset of each output point.
    points: Vec<usize>,
    /// `[o][c * taps]`.
    weights: Vec<f32>,
    bias: Vec<f32>,
    relu: bool,
    /// The input is padded HWC (`[hp][wp][c]`) instead of CHW planes.
    in_hwc: bool,
    /// The output is `[points][o]` (HWC) instead of `[o][points]`.
    out_hwc: bool,
    /// With `out_hwc`: a zero border (top, bottom, left, right) around the HWC output, left
    /// untouched by the kernel (the next convolution's padding, so it reads this output as is).
    out_pad: (usize, usize, usize, usize),
    /// With `out_hwc`: where point `i`'s channel 0 goes in the output.
    out_points: Vec<usize>,
    /// The AVX2 path's points, grouped by which taps read the zero padding: a permutation of
    /// `0..points.len()` (see [`Self::group_points`]).
    order2: Vec<usize>,
    /// The AVX2 path's blocks, `(first, count, class)` over `order2`: [`avx2_blocks`] within
    /// each class of points.
    blocks2: Vec<(usize, usize, usize)>,
    /// The AVX-512 path's blocks, `(first, count, class)` over `order2`: [`avx512_blocks`]
    /// within each class of points.
    blocks5: Vec<(usize, usize, usize)>,
    /// For each class of points, the `(read, weight offset)` of the taps that read inside the
    /// image for some point of the class, in `reads` order; `None` for the class whose points
    /// read every tap. A skipped tap multiplies a padding zero, which adds nothing to the sum
    /// (`acc + w*0 = acc` for a finite `w`; the sum starts at +0 and never is -0), so skipping
    /// it leaves every output's bits as they were.
    taps2: Vec<Option<Vec<(usize, usize)>>>,
    /// `[o / CB2][k][CB2]` (empty unless `o` is a multiple of `CB2`).
    packed2: Vec<f32>,
    /// `[o / CB5][k][CB5]` (empty unless `o` is a multiple of `CB5`).
    packed5: Vec<f32>,
    /// The vector paths run every channel block of a block of points before the next block of
    /// points (instead of every block of points of a channel block before the next channel
    /// block), so that the points' scattered input reads hit L1 again for each channel block
    /// while the weights stream in order: for layers with few weights ([`POINT_MAJOR_BYTES`]).
    /// Same bits either way.
    point_major: bool,
}

/// Packed weights up to this size run point-major (see `PointConv::point_major`). Measured on
/// the small network's layers (docs/PERFORMANCE.md): conv0 (3.4 KB) gains 2-4 %, conv1-conv5
/// (74 KB and more) gain nothing either way.
const POINT_MAJOR_BYTES: usize = 16 * 1024;

/// How the AVX-512 path splits the `n` points of a class into blocks of at most `PB5` (8): as
/// few blocks as that allows, as even as possible, so that no block computes points it throws
/// away and a class of 4 or more points keeps at least 8 accumulators in flight per block.
fn avx512_blocks(n: usize) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let k = n.div_ceil(PB5);
    (0..k).map(|i| n / k + usize::from(i < n % k)).collect()
}

/// The kernel rows and columns (`ky0..ky1`, `kx0..kx1`) a class of points reads.
type TapRange = ((usize, usize), (usize, usize));

/// How the AVX2 path splits `n` points into blocks: as many of `PB2` (6) as fit, the rest in
/// blocks of 4 or 5 (a remainder of 1-3 takes one or two sixes with it), so that no block
/// computes points it throws away and every block keeps at least 8 accumulators in flight
/// (the FMA ports' latency times their count), but where `n` is below 4, or 7 (4 + 3).
fn avx2_blocks(n: usize) -> Vec<usize> {
    if n < 4 {
        return if n == 0 { Vec::new() } else { vec![n] };
    }
    let (sixes, rest) = (n / PB2, n % PB2);
    let (sixes, tail): (usize, &[usize]) = match rest {
        0 => (sixes, &[]),
        4 => (sixes, &[4]),
        5 => (sixes, &[5]),
        1 if sixes >= 2 => (sixes - 2, &[5, 4, 4]),
        1 => (0, &[4, 3]),
        2 => (sixes - 1, &[4, 4]),
        _ => (sixes - 1, &[5, 4]),
    };
    let mut v = vec![PB2; sixes];
    v.extend_from_slice(tail);
    v
}

fn pack(weights: &[f32], o: usize, k: usize, cb: usize) -> Vec<f32> {
    if !o.is_multiple_of(cb) {
        return Vec::new();
    }
    let mut packed = vec![0.0f32; o * k];
    for oc in 0..o {
        let (b, j) = (oc / cb, oc % cb);
        for t in 0..k {
            packed[(b * k + t) * cb + j] = weights[oc * k + t];
        }
    }
    packed
}

impl PointConv {
    /// `weights` is OIHW `[o][c][kh][kw]`, `bias` has `o` values; `relu` fuses the activation.
    pub fn conv2d(
        weights: &[f32],
        bias: &[f32],
        o: usize,
        geo: Conv2dGeometry,
        relu: bool,
    ) -> Result<Self, PointConvError> {
        let err = |s: String| Err(PointConvError(s));
        let (c, _, _) = geo.input;
        let (kh, kw) = geo.kernel;
        let Some((oh, ow)) = geo.output_hw() else {
            return err(format!("kernel does not fit: {geo:?}"));
        };
        if c == 0 || o == 0 || oh == 0 || ow == 0 {
            return err(format!("empty geometry {geo:?}, o={o}"));
        }
        let k = c * kh * kw;
        if weights.len() != o * k || bias.len() != o {
            return err(format!(
                "{} weights and {} biases for o={o}, {geo:?}",
                weights.len(),
                bias.len()
            ));
        }
        let (hp, wp) = geo.padded_hw();
        let mut conv = Self {
            geo,
            c,
            lin: hp * wp,
            o,
            reads: Vec::new(),
            points: Vec::new(),
            weights: weights.to_vec(),
            bias: bias.to_vec(),
            relu,
            in_hwc: false,
            out_hwc: false,
            out_pad: (0, 0, 0, 0),
            out_points: Vec::new(),
            order2: Vec::new(),
            blocks2: Vec::new(),
            blocks5: Vec::new(),
            taps2: Vec::new(),
            packed2: pack(weights, o, k, CB2),
            packed5: pack(weights, o, k, CB5),
            point_major: o * k * std::mem::size_of::<f32>() <= POINT_MAJOR_BYTES,
        };
        conv.tables()?;
        Ok(conv)
    }

    /// The same convolution with the input and/or the output in HWC order (`[h][w][c]`, one
    /// point's channels contiguous): a chain of these passes HWC tensors from one to the next,
    /// which lets the vector paths store a point's channels as whole vectors. The terms are
    /// summed in the same order whatever the layout, so every layout gives the same bits.
    pub fn with_layout(mut self, in_hwc: bool, out_hwc: bool) -> Result<Self, PointConvError> {
        self.in_hwc = in_hwc;
        self.out_hwc = out_hwc;
        if !out_hwc {
            self.out_pad = (0, 0, 0, 0);
        }
        self.tables()?;
        Ok(self)
    }

    /// With an HWC output: writes it inside a border `pad` (top, bottom, left, right) of an
    /// `[oh + t + b][ow + l + r][o]` buffer, whose border the kernel leaves as it is (the caller
    /// zeroes it): the zero-padded input of a next convolution with that padding.
    pub fn with_output_padding(
        mut self,
        pad: (usize, usize, usize, usize),
    ) -> Result<Self, PointConvError> {
        if !self.out_hwc {
            return Err(PointConvError("output padding needs the HWC output".into()));
        }
        self.out_pad = pad;
        self.tables()?;
        Ok(self)
    }

    /// With `skip` false, the vector paths read every tap, the padding's zeros too (as it did
    /// before it skipped them; for measuring what the skipping saves). Same bits either way.
    pub fn skipping_padding(mut self, skip: bool) -> Self {
        if !skip {
            self.taps2.iter_mut().for_each(|t| *t = None);
        }
        self
    }

    /// With `on`, the vector paths loop over the channel blocks inside each block of points
    /// (the default for layers with few weights); off, over the blocks of points inside each
    /// channel block. Same bits either way (for measuring the loop order).
    pub fn point_major(mut self, on: bool) -> Self {
        self.point_major = on;
        self
    }

    /// The `(channel block, block of points)` pairs of `nb` channel blocks and `np` blocks of
    /// points, in the order the vector paths run them ([`Self::point_major`]).
    fn block_order(&self, nb: usize, np: usize) -> impl Iterator<Item = (usize, usize)> {
        let point_major = self.point_major;
        (0..nb * np).map(move |j| {
            if point_major {
                (j % nb, j / nb)
            } else {
                (j / np, j % np)
            }
        })
    }

    /// Whether the vector paths run point-major ([`Self::point_major`]).
    pub fn is_point_major(&self) -> bool {
        self.point_major
    }

    /// The output's `(height, width)` including the output padding.
    pub fn output_hw_padded(&self) -> Option<(usize, usize)> {
        let (oh, ow) = self.geo.output_hw()?;
        let (t, b, l, r) = self.out_pad;
        Some((oh + t + b, ow + l + r))
    }

    /// Zeroes the border that [`Self::with_output_padding`] leaves around an HWC output `y`
    /// ([`Self::output_len`] values): with it, a pass writes every value of `y`.
    pub fn zero_output_border(&self, y: &mut [f32]) {
        let (Some((oh, ow)), Some((_, w))) = (self.geo.output_hw(), self.output_hw_padded()) else {
            return;
        };
        let (t, _, l, _) = self.out_pad;
        let (row, o) = (w * self.o, self.o);
        for (r, line) in y.chunks_mut(row).enumerate() {
            if r < t || r >= t + oh {
                line.fill(0.0);
            } else {
                line[..l * o].fill(0.0);
                line[(l + ow) * o..].fill(0.0);
            }
        }
    }

    /// Output length: `o * points`, plus the output padding's border.
    pub fn output_len(&self) -> usize {
        self.output_hw_padded().map_or(0, |(h, w)| h * w * self.o)
    }

    /// Whether the input / the output is HWC ([`Self::with_layout`]).
    pub fn layout(&self) -> (bool, bool) {
        (self.in_hwc, self.out_hwc)
    }

    /// `reads` and `points` for the geometry and the input layout; fails unless every read
    /// stays inside the padded input.
    fn tables(&mut self) -> Result<(), PointConvError> {
        let (c, lin, s) = (self.c, self.lin, self.geo.stride);
        let (kh, kw) = self.geo.kernel;
        let (_, wp) = self.geo.padded_hw();
        let Some((oh, ow)) = self.geo.output_hw() else {
            return Err(PointConvError(format!(
                "kernel does not fit: {:?}",
                self.geo
            )));
        };
        // Element (ic, y, x) of the padded input.
        let at = |ic: usize, y: usize, x: usize| match self.in_hwc {
            false => ic * lin + y * wp + x,
            true => (y * wp + x) * c + ic,
        };
        self.points = (0..oh)
            .flat_map(|oy| (0..ow).map(move |ox| at(0, s * oy, s * ox)))
            .collect();
        self.reads = (0..c)
            .flat_map(|ic| (0..kh).flat_map(move |ky| (0..kw).map(move |kx| at(ic, ky, kx))))
            .collect();
        self.group_points(oh, ow);
        let (t, _, l, _) = self.out_pad;
        let owp = ow + l + self.out_pad.3;
        let o = self.o;
        self.out_points = (0..oh)
            .flat_map(|oy| (0..ow).map(move |ox| ((oy + t) * owp + ox + l) * o))
            .collect();
        let last = self.points.iter().max().copied().unwrap_or(0)
            + self.reads.iter().max().copied().unwrap_or(0);
        if last >= self.input_len() {
            return Err(PointConvError(format!(
                "reads past the input: {last} >= {}",
                self.input_len()
            )));
        }
        Ok(())
    }

    /// The AVX2 path's classes of points and their blocks. A point's class is the range of
    /// kernel rows that read inside the image, where that is not all of them (a border row of
    /// the output), else the range of kernel columns (a border column); classes of fewer than
    /// 4 points join the class that reads every tap, so that blocks stay long enough to keep
    /// the FMA ports busy.
    fn group_points(&mut self, oh: usize, ow: usize) {
        let (_, h, w) = self.geo.input;
        let (kh, kw) = self.geo.kernel;
        let (t, _, l, _) = self.geo.pad;
        let s = self.geo.stride;
        // The kernel offsets along one axis whose padded coordinate lies in `lo..lo + len`.
        let inside = |o: usize, k: usize, lo: usize, len: usize| {
            let a = (0..k).find(|d| (lo..lo + len).contains(&(s * o + d)));
            let b = (0..k).rev().find(|d| (lo..lo + len).contains(&(s * o + d)));
            match (a, b) {
                (Some(a), Some(b)) => (a, b + 1),
                _ => (0, 0),
            }
        };
        let full = ((0, kh), (0, kw));
        let key = |oy: usize, ox: usize| {
            let rows = inside(oy, kh, t, h);
            if rows == full.0 {
                (full.0, inside(ox, kw, l, w))
            } else {
                (rows, full.1)
            }
        };
        let mut classes: Vec<(TapRange, Vec<usize>)> = vec![(full, Vec::new())];
        for oy in 0..oh {
            for ox in 0..ow {
                let k = key(oy, ox);
                match classes.iter_mut().find(|(c, _)| *c == k) {
                    Some((_, v)) => v.push(oy * ow + ox),
                    None => classes.push((k, vec![oy * ow + ox])),
                }
            }
        }
        let small: Vec<usize> = classes
            .iter()
            .skip(1)
            .filter(|(_, v)| v.len() < 4)
            .flat_map(|(_, v)| v.iter().copied())
            .collect();
        classes[0].1.extend(small);
        classes[0].1.sort_unstable();
        classes.retain(|(c, v)| *c == full || v.len() >= 4);
        let taps = kh * kw;
        self.order2.clear();
        self.blocks2.clear();
        self.blocks5.clear();
        self.taps2.clear();
        for (ci, (((ky0, ky1), (kx0, kx1)), pts)) in classes.into_iter().enumerate() {
            self.taps2.push((((ky0, ky1), (kx0, kx1)) != full).then(|| {
                (0..self.reads.len())
                    .filter(|&r| {
                        let (ky, kx) = ((r % taps) / kw, r % kw);
                        (ky0..ky1).contains(&ky) && (kx0..kx1).contains(&kx)
                    })
                    .map(|r| (self.reads[r], r * CB2))
                    .collect()
            }));
            let mut first = self.order2.len();
            for count in avx2_blocks(pts.len()) {
                self.blocks2.push((first, count, ci));
                first += count;
            }
            let mut first = self.order2.len();
            for count in avx512_blocks(pts.len()) {
                self.blocks5.push((first, count, ci));
                first += count;
            }
            self.order2.extend(pts);
        }
    }

    /// The geometry.
    pub fn geometry(&self) -> Conv2dGeometry {
        self.geo
    }

    /// Padded input length: `c * lin`.
    pub fn input_len(&self) -> usize {
        self.c * self.lin
    }

    /// `(o, points)`.
    pub fn output_shape(&self) -> (usize, usize) {
        (self.o, self.points.len())
    }

    /// Whether a vector path exists for this shape on `isa` (a multiple of 16 output channels
    /// for AVX2, of 32 for AVX-512; with 16 but not 32 the AVX-512 path runs the AVX2 kernel).
    pub fn vectorised_on(&self, isa: Isa) -> bool {
        match isa.min(Isa::detected()) {
            Isa::Scalar => false,
            Isa::Avx2 | Isa::Avx512 => !self.packed2.is_empty() || !self.packed5.is_empty(),
        }
    }

    /// Copies the unpadded `[c, h, w]` image `x` into `padded` (resized to
    /// [`Self::input_len`]) with the zero border of the geometry.
    pub fn pad_into(&self, x: &[f32], padded: &mut Vec<f32>) -> Result<(), PointConvError> {
        let (c, h, w) = self.geo.input;
        if x.len() != c * h * w {
            return Err(PointConvError(format!(
                "input of {} values for {c}x{h}x{w}",
                x.len()
            )));
        }
        let (t, _, l, r) = self.geo.pad;
        let (hp, wp) = self.geo.padded_hw();
        padded.clear();
        padded.reserve(self.input_len());
        if self.in_hwc {
            padded.resize(t * wp * c, 0.0);
            for row in x.chunks_exact(w * c) {
                padded.resize(padded.len() + l * c, 0.0);
                padded.extend_from_slice(row);
                padded.resize(padded.len() + r * c, 0.0);
            }
            padded.resize(self.input_len(), 0.0);
            return Ok(());
        }
        for plane in x.chunks_exact(h * w) {
            padded.resize(padded.len() + t * wp, 0.0);
            for row in plane.chunks_exact(w) {
                padded.resize(padded.len() + l, 0.0);
                padded.extend_from_slice(row);
                padded.resize(padded.len() + r, 0.0);
            }
            padded.resize(padded.len() + (hp - h - t) * wp, 0.0);
        }
        debug_assert_eq!(padded.len(), self.input_len());
        Ok(())
    }

    /// Runs on `isa`, or on the best path below it that the CPU has. `x` is the padded input
    /// ([`Self::pad_into`]), `y` is `[o][points]` (or `[points][o]`, see [`Self::with_layout`]).
    pub fn run_with(&self, isa: Isa, x: &[f32], y: &mut [f32]) -> Result<(), PointConvError> {
        let n = self.points.len();
        if x.len() != self.input_len() || y.len() != self.output_len() || n == 0 {
            return Err(PointConvError(format!(
                "input {} (want {}), output {} (want {})",
                x.len(),
                self.input_len(),
                y.len(),
                self.output_len()
            )));
        }
        match isa.min(Isa::detected()) {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 if !self.packed5.is_empty() => {
                // SAFETY: the CPU has AVX-512F (`Isa::detected`); the lengths were checked
                // above and every read in `conv2d` (see `avx512` for the accesses).
                unsafe { self.avx512(x, y) }
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 | Isa::Avx512 if !self.packed2.is_empty() => {
                // SAFETY: the CPU has AVX2 and FMA (`Isa::detected`; AVX-512 implies both
                // there); lengths and reads checked as above (see `avx2`).
                unsafe { self.avx2(x, y) }
            }
            _ => self.scalar(x, y),
        }
        Ok(())
    }

    /// `bias + acc`, then the activation: the same expression in every path.
    #[inline(always)]
    fn finish(&self, acc: f32, oc: usize) -> f32 {
        let v = acc + self.bias[oc];
        // `v > 0 ? v : 0`, as `maxps(v, 0)` computes it (NaN and -0 give 0).
        if !self.relu || v > 0.0 {
            v
        } else {
            0.0
        }
    }

    /// The reference: one fused multiply-add per term, in the kernels' order.
    fn scalar(&self, x: &[f32], y: &mut [f32]) {
        let k = self.reads.len();
        let n = self.points.len();
        for oc in 0..self.o {
            let w = &self.weights[oc * k..][..k];
            for (i, &p) in self.points.iter().enumerate() {
                let mut acc = 0.0f32;
                for (&wt, &read) in w.iter().zip(&self.reads) {
                    acc = wt.mul_add(x[p + read], acc);
                }
                y[self.out_index(oc, i, n)] = self.finish(acc, oc);
            }
        }
    }

    /// Where output `(oc, point i)` goes.
    #[inline(always)]
    fn out_index(&self, oc: usize, i: usize, n: usize) -> usize {
        if self.out_hwc {
            self.out_points[i] + oc
        } else {
            oc * n + i
        }
    }

    /// Stores a block of `cb` channels for the points `points` (indices into `points`):
    /// `acc[i*cb + j]` is point `points[i]`, channel `b*cb + j`.
    #[inline(always)]
    fn store(&self, y: &mut [f32], acc: &[f32], cb: usize, b: usize, points: &[usize]) {
        let n = self.points.len();
        for (i, &p) in points.iter().enumerate() {
            for j in 0..cb {
                let oc = b * cb + j;
                y[self.out_index(oc, p, n)] = self.finish(acc[i * cb + j], oc);
            }
        }
    }

    /// AVX2 + FMA: 16 channels x up to 6 points per block (12 of the 16 ymm registers
    /// accumulate), the points split by [`avx2_blocks`].
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA; `x.len() == c*lin`, `y.len() == o*points` and
    /// `packed2` non-empty (checked by `run_with`). Every value loaded is `x[p + read]` for a
    /// point `p` of `points` and a `read` of `reads`, below `c*lin` (checked by `conv2d`);
    /// every weight loaded is inside `packed2` (`o/CB2` blocks of `k*CB2`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn avx2(&self, x: &[f32], y: &mut [f32]) {
        let k = self.reads.len();
        for (b, p) in self.block_order(self.o / CB2, self.blocks2.len()) {
            let (first, count, class) = self.blocks2[p];
            let wb = self.packed2.as_ptr().wrapping_add(b * k * CB2);
            let blk = (b, first, class);
            // SAFETY: the function's contract; `first + count <= n` (`group_points`).
            unsafe {
                match count {
                    6 => self.avx2_block::<6>(x, y, wb, blk),
                    5 => self.avx2_block::<5>(x, y, wb, blk),
                    4 => self.avx2_block::<4>(x, y, wb, blk),
                    3 => self.avx2_block::<3>(x, y, wb, blk),
                    2 => self.avx2_block::<2>(x, y, wb, blk),
                    _ => self.avx2_block::<1>(x, y, wb, blk),
                }
            }
        }
        debug_assert_eq!(k, self.c * self.geo.kernel.0 * self.geo.kernel.1);
    }

    /// One AVX2 block `(b, first, class)`: channels `b*16..b*16+16` at the points
    /// `order2[first..first+P]` (`P <= PB2`), over the taps of their class.
    ///
    /// # Safety
    /// As [`Self::avx2`]; `first + P <= points.len()`, `class < taps2.len()` and `wb` is block
    /// `b` of `packed2`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn avx2_block<const P: usize>(
        &self,
        x: &[f32],
        y: &mut [f32],
        wb: *const f32,
        (b, first, class): (usize, usize, usize),
    ) {
        use std::arch::x86_64::*;
        let xp = x.as_ptr();
        let idx: [usize; P] = std::array::from_fn(|i| self.order2[first + i]);
        let pts: [*const f32; P] = std::array::from_fn(|i| xp.wrapping_add(self.points[idx[i]]));
        let mut lo = [_mm256_setzero_ps(); P];
        let mut hi = [_mm256_setzero_ps(); P];
        // One tap: 16 weights at `wp` times the value at `read` from each point (a macro, not
        // a closure, so that the accumulators stay in registers).
        macro_rules! tap {
            ($wp:expr, $read:expr) => {
                // SAFETY: see the function's contract.
                unsafe {
                    let (wp, read) = ($wp, $read);
                    let w0 = _mm256_loadu_ps(wp);
                    let w1 = _mm256_loadu_ps(wp.add(8));
                    for (i, p) in pts.iter().enumerate() {
                        let v = _mm256_broadcast_ss(&*p.wrapping_add(read));
                        lo[i] = _mm256_fmadd_ps(w0, v, lo[i]);
                        hi[i] = _mm256_fmadd_ps(w1, v, hi[i]);
                    }
                }
            };
        }
        match self.taps2.get(class).and_then(Option::as_ref) {
            None => {
                let mut wp = wb;
                for &read in &self.reads {
                    tap!(wp, read);
                    wp = wp.wrapping_add(CB2);
                }
            }
            Some(list) => {
                for &(read, w) in list {
                    tap!(wb.wrapping_add(w), read);
                }
            }
        }
        if self.out_hwc {
            let zero = _mm256_setzero_ps();
            let bp = self.bias.as_ptr().wrapping_add(b * CB2);
            for i in 0..P {
                // SAFETY: bias holds o = (o/CB2)*CB2 values; point first + i < n, so its
                // channels b*CB2..b*CB2+16 lie inside `y` ([n][o]).
                unsafe {
                    let d = y.as_mut_ptr().add(self.out_points[idx[i]] + b * CB2);
                    for (h, acc) in [lo[i], hi[i]].into_iter().enumerate() {
                        let mut v = _mm256_add_ps(acc, _mm256_loadu_ps(bp.add(8 * h)));
                        if self.relu {
                            v = _mm256_max_ps(v, zero);
                        }
                        _mm256_storeu_ps(d.add(8 * h), v);
                    }
                }
            }
        } else {
            let mut saved = [0.0f32; CB2 * PB2];
            let sp = saved.as_mut_ptr();
            for i in 0..P {
                // SAFETY: `saved` holds PB2 >= P points of 16.
                unsafe {
                    _mm256_storeu_ps(sp.add(16 * i), lo[i]);
                    _mm256_storeu_ps(sp.add(16 * i + 8), hi[i]);
                }
            }
            self.store(y, &saved, CB2, b, &idx);
        }
    }

    /// AVX-512F: 32 channels x up to 8 points per block (16 accumulators), the points of each
    /// class of [`Self::group_points`] split by [`avx512_blocks`], over that class's taps (the
    /// padding's are left out, as in the AVX2 path).
    ///
    /// # Safety
    /// As [`Self::avx2`], with AVX-512F and `packed5` (`o/CB5` blocks of `k*CB5`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn avx512(&self, x: &[f32], y: &mut [f32]) {
        let k = self.reads.len();
        for (b, p) in self.block_order(self.o / CB5, self.blocks5.len()) {
            let (first, count, class) = self.blocks5[p];
            let wb = self.packed5.as_ptr().wrapping_add(b * k * CB5);
            let blk = (b, first, class);
            // SAFETY: the function's contract; `first + count <= n` (`group_points`).
            unsafe {
                match count {
                    8 => self.avx512_block::<8>(x, y, wb, blk),
                    7 => self.avx512_block::<7>(x, y, wb, blk),
                    6 => self.avx512_block::<6>(x, y, wb, blk),
                    5 => self.avx512_block::<5>(x, y, wb, blk),
                    4 => self.avx512_block::<4>(x, y, wb, blk),
                    3 => self.avx512_block::<3>(x, y, wb, blk),
                    2 => self.avx512_block::<2>(x, y, wb, blk),
                    _ => self.avx512_block::<1>(x, y, wb, blk),
                }
            }
        }
    }

    /// One AVX-512 block `(b, first, class)`: channels `b*32..b*32+32` at the points
    /// `order2[first..first+P]` (`P <= PB5`), over the taps of their class.
    ///
    /// # Safety
    /// As [`Self::avx512`]; `first + P <= points.len()`, `class < taps2.len()` and `wb` is
    /// block `b` of `packed5`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn avx512_block<const P: usize>(
        &self,
        x: &[f32],
        y: &mut [f32],
        wb: *const f32,
        (b, first, class): (usize, usize, usize),
    ) {
        use std::arch::x86_64::*;
        let xp = x.as_ptr();
        let idx: [usize; P] = std::array::from_fn(|i| self.order2[first + i]);
        let pts: [*const f32; P] = std::array::from_fn(|i| xp.wrapping_add(self.points[idx[i]]));
        let mut lo = [_mm512_setzero_ps(); P];
        let mut hi = [_mm512_setzero_ps(); P];
        macro_rules! tap {
            ($wp:expr, $read:expr) => {
                // SAFETY: see the function's contract.
                unsafe {
                    let (wp, read) = ($wp, $read);
                    let w0 = _mm512_loadu_ps(wp);
                    let w1 = _mm512_loadu_ps(wp.add(16));
                    for (i, p) in pts.iter().enumerate() {
                        let v = _mm512_set1_ps(*p.wrapping_add(read));
                        lo[i] = _mm512_fmadd_ps(w0, v, lo[i]);
                        hi[i] = _mm512_fmadd_ps(w1, v, hi[i]);
                    }
                }
            };
        }
        match self.taps2.get(class).and_then(Option::as_ref) {
            None => {
                let mut wp = wb;
                for &read in &self.reads {
                    tap!(wp, read);
                    wp = wp.wrapping_add(CB5);
                }
            }
            Some(list) => {
                // `taps2` holds the AVX2 path's weight offsets, tap r at r*CB2.
                for &(read, w) in list {
                    tap!(wb.wrapping_add(w / CB2 * CB5), read);
                }
            }
        }
        if self.out_hwc {
            let zero = _mm512_setzero_ps();
            let bp = self.bias.as_ptr().wrapping_add(b * CB5);
            for i in 0..P {
                // SAFETY: as in `avx2_block`, with blocks of CB5.
                unsafe {
                    let d = y.as_mut_ptr().add(self.out_points[idx[i]] + b * CB5);
                    for (h, acc) in [lo[i], hi[i]].into_iter().enumerate() {
                        let mut v = _mm512_add_ps(acc, _mm512_loadu_ps(bp.add(16 * h)));
                        if self.relu {
                            v = _mm512_max_ps(v, zero);
                        }
                        _mm512_storeu_ps(d.add(16 * h), v);
                    }
                }
            }
        } else {
            let mut saved = [0.0f32; CB5 * PB5];
            let sp = saved.as_mut_ptr();
            for i in 0..P {
                // SAFETY: `saved` holds PB5 >= P points of 32.
                unsafe {
                    _mm512_storeu_ps(sp.add(32 * i), lo[i]);
                    _mm512_storeu_ps(sp.add(32 * i + 16), hi[i]);
                }
            }
            self.store(y, &saved, CB5, b, &idx);
        }
    }
}

impl PartialEq for PointConv {
    fn eq(&self, other: &Self) -> bool {
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        (self.geo, self.o, self.relu) == (other.geo, other.o, other.relu)
            && (self.in_hwc, self.out_hwc) == (other.in_hwc, other.out_hwc)
            && self.out_pad == other.out_pad
            && bits(&self.weights) == bits(&other.weights)
            && bits(&self.bias) == bits(&other.bias)
    }
}

impl Eq for PointConv {}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(rng: &mut rand::rngs::StdRng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
    }

    /// The convolution the plain way (f64), for the geometry.
    fn plain(x: &[f32], w: &[f32], b: &[f32], o: usize, g: Conv2dGeometry, relu: bool) -> Vec<f32> {
        let (c, h, wd) = g.input;
        let (kh, kw) = g.kernel;
        let (t, _, l, _) = g.pad;
        let (oh, ow) = g.output_hw().unwrap();
        let mut y = vec![0.0; o * oh * ow];
        for oc in 0..o {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut acc = 0.0f64;
                    for ic in 0..c {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let iy = (g.stride * oy + ky) as isize - t as isize;
                                let ix = (g.stride * ox + kx) as isize - l as isize;
                                if iy < 0 || ix < 0 || iy >= h as isize || ix >= wd as isize {
                                    continue;
                                }
                                acc += f64::from(w[((oc * c + ic) * kh + ky) * kw + kx])
                                    * f64::from(x[(ic * h + iy as usize) * wd + ix as usize]);
                            }
                        }
                    }
                    let v = acc as f32 + b[oc];
                    y[(oc * oh + oy) * ow + ox] = if relu { v.max(0.0) } else { v };
                }
            }
        }
        y
    }

    #[test]
    fn avx2_blocks_cover_every_point_once_without_short_blocks() {
        for n in 0..3000 {
            let b = avx2_blocks(n);
            assert_eq!(b.iter().sum::<usize>(), n, "{n}: {b:?}");
            assert!(b.iter().all(|&c| (1..=PB2).contains(&c)), "{n}: {b:?}");
            if n >= 4 && n != 7 {
                assert!(b.iter().all(|&c| c >= 4), "{n}: {b:?}");
            }
        }
        assert_eq!(avx2_blocks(49), [6, 6, 6, 6, 6, 6, 5, 4, 4]);
        assert_eq!(avx2_blocks(16), [6, 6, 4]);
    }

    #[test]
    fn avx512_blocks_cover_every_point_once_evenly() {
        for n in 0..3000 {
            let b = avx512_blocks(n);
            assert_eq!(b.iter().sum::<usize>(), n, "{n}: {b:?}");
            assert_eq!(b.len(), n.div_ceil(PB5), "{n}: {b:?}");
            let (lo, hi) = (b.iter().min(), b.iter().max());
            assert!(
                hi.is_none_or(|h| *h <= PB5 && h - lo.unwrap() <= 1),
                "{n}: {b:?}"
            );
            if n >= 4 {
                assert!(b.iter().all(|&c| c >= 4), "{n}: {b:?}");
            }
        }
        assert_eq!(avx512_blocks(49), [7, 7, 7, 7, 7, 7, 7]);
        assert_eq!(avx512_blocks(17), [6, 6, 5]);
    }

    #[test]
    fn the_vector_path_skips_the_taps_that_read_only_padding() {
        let g = |input, stride| Conv2dGeometry {
            input,
            kernel: (3, 3),
            stride,
            pad: (1, 1, 1, 1),
        };
        // (geometry, output points, point-taps per input channel the AVX2 blocks compute).
        for (geo, n, want) in [
            // 4x4 at stride 1: the top and bottom rows skip a kernel row (4 x 6 each); the two
            // border columns' 2 + 2 points are too few for a class and read all 9.
            (g((128, 4, 4), 1), 16, 4 * 6 + 4 * 6 + 8 * 9),
            // 7x7 -> 4x4 at stride 2: the same.
            (g((128, 7, 7), 2), 16, 4 * 6 + 4 * 6 + 8 * 9),
            // 26x26 -> 13x13: only the top row and the left column read padding.
            (g((64, 26, 26), 2), 169, 13 * 6 + 12 * 6 + 144 * 9),
            // 13x13 -> 7x7: every border, the columns without the corners.
            (
                g((64, 13, 13), 2),
                49,
                7 * 6 + 7 * 6 + 5 * 6 + 5 * 6 + 25 * 9,
            ),
        ] {
            let (c, _, _) = geo.input;
            let conv =
                PointConv::conv2d(&vec![0.5; 16 * c * 9], &[0.0; 16], 16, geo, false).unwrap();
            let mut seen = conv.order2.clone();
            seen.sort_unstable();
            assert_eq!(seen, (0..n).collect::<Vec<_>>(), "{geo:?}");
            let taps: usize = conv
                .blocks2
                .iter()
                .map(|&(_, count, class)| {
                    count * conv.taps2[class].as_ref().map_or(c * 9, Vec::len)
                })
                .sum();
            assert_eq!(taps, want * c, "{geo:?}");
            assert!(
                conv.blocks2.iter().all(|&(_, count, _)| count >= 3),
                "{geo:?}"
            );
            // The AVX-512 blocks: the same points and taps, in blocks of at most 8.
            let taps5: usize = conv
                .blocks5
                .iter()
                .map(|&(_, count, class)| {
                    count * conv.taps2[class].as_ref().map_or(c * 9, Vec::len)
                })
                .sum();
            assert_eq!(taps5, want * c, "{geo:?}");
            let points5: usize = conv.blocks5.iter().map(|b| b.1).sum();
            assert_eq!(points5, n, "{geo:?}");
        }
    }

    #[test]
    fn every_path_matches_the_scalar_reference_and_the_plain_convolution() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(23);
        let g = |input, kernel, stride, pad| Conv2dGeometry {
            input,
            kernel: (kernel, kernel),
            stride,
            pad,
        };
        // The small network's layers, then random shapes (channels 16/32/48/64 and others,
        // point counts that leave partial blocks, asymmetric padding).
        let mut cases = vec![
            (32, g((3, 101, 101), 3, 2, (1, 1, 1, 1))),
            (64, g((32, 51, 51), 3, 2, (1, 1, 1, 1))),
            (64, g((64, 26, 26), 3, 2, (1, 1, 1, 1))),
            (128, g((64, 13, 13), 3, 2, (1, 1, 1, 1))),
            (128, g((128, 7, 7), 3, 2, (1, 1, 1, 1))),
            (128, g((128, 4, 4), 3, 1, (1, 1, 1, 1))),
        ];
        for _ in 0..30 {
            let k = rng.gen_range(1..4);
            cases.push((
                [16, 32, 48, 64, 128, 8, 5][rng.gen_range(0..7)],
                g(
                    (
                        rng.gen_range(1..9),
                        rng.gen_range(3..20),
                        rng.gen_range(3..20),
                    ),
                    k,
                    rng.gen_range(1..4),
                    (
                        rng.gen_range(0..2),
                        rng.gen_range(0..2),
                        rng.gen_range(0..2),
                        rng.gen_range(0..2),
                    ),
                ),
            ));
        }
        for (i, (o, geo)) in cases.into_iter().enumerate() {
            let (c, h, wd) = geo.input;
            let (kh, kw) = geo.kernel;
            let x = random(&mut rng, c * h * wd);
            let w = random(&mut rng, o * c * kh * kw);
            let b = random(&mut rng, o);
            let relu = i % 2 == 0;
            let conv = PointConv::conv2d(&w, &b, o, geo, relu).unwrap();
            let mut padded = Vec::new();
            conv.pad_into(&x, &mut padded).unwrap();
            let n = conv.output_shape().1;
            let mut reference = vec![f32::NAN; o * n];
            conv.run_with(Isa::Scalar, &padded, &mut reference).unwrap();
            let want = plain(&x, &w, &b, o, geo, relu);
            for (a, e) in reference.iter().zip(&want) {
                assert!(
                    (a - e).abs() <= 1e-4 * (1.0 + e.abs()),
                    "{geo:?}: {a} vs {e}"
                );
            }
            // The input in HWC order, and the reference output in HWC order.
            let x_hwc: Vec<f32> = (0..h * wd)
                .flat_map(|p| (0..c).map(move |ic| (ic, p)))
                .map(|(ic, p)| x[ic * h * wd + p])
                .collect();
            let r = &reference;
            let ref_hwc: Vec<f32> = (0..n)
                .flat_map(|p| (0..o).map(move |oc| r[oc * n + p]))
                .collect();
            for (in_hwc, out_hwc) in [(false, false), (false, true), (true, true), (true, false)] {
                // Both loop orders of the vector paths, alternately by layout.
                let flip = in_hwc != out_hwc;
                let conv = conv.clone().with_layout(in_hwc, out_hwc).unwrap();
                let conv = conv.clone().point_major(conv.is_point_major() != flip);
                assert_eq!(conv.layout(), (in_hwc, out_hwc));
                let input = if in_hwc { &x_hwc } else { &x };
                conv.pad_into(input, &mut padded).unwrap();
                let want = if out_hwc { &ref_hwc } else { &reference };
                for isa in [Isa::Scalar, Isa::Avx2, Isa::Avx512, Isa::detected()] {
                    let mut y = vec![f32::NAN; o * n];
                    conv.run_with(isa, &padded, &mut y).unwrap();
                    for (j, (a, e)) in y.iter().zip(want).enumerate() {
                        assert_eq!(
                            a.to_bits(),
                            e.to_bits(),
                            "{isa:?} o={o} {geo:?} layout {in_hwc}/{out_hwc} at {j}: {a} vs {e}"
                        );
                    }
                }
            }
        }
    }

    /// With output padding, the HWC output sits inside the border, the border is left alone,
    /// and a next convolution reading that buffer as its padded input gives what it gives on
    /// its own padding of the unpadded output.
    #[test]
    fn output_padding_is_the_next_convolutions_padded_input() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(29);
        let geo = |input, stride| Conv2dGeometry {
            input,
            kernel: (3, 3),
            stride,
            pad: (1, 1, 1, 1),
        };
        for (c, h, o1, o2, s) in [(3, 21, 32, 64, 2), (16, 9, 16, 32, 2), (8, 7, 32, 16, 1)] {
            let g1 = geo((c, h, h), s);
            let (oh, ow) = g1.output_hw().unwrap();
            let g2 = geo((o1, oh, ow), 2);
            let (x, w1, b1) = (
                random(&mut rng, c * h * h),
                random(&mut rng, o1 * c * 9),
                random(&mut rng, o1),
            );
            let (w2, b2) = (random(&mut rng, o2 * o1 * 9), random(&mut rng, o2));
            let second = PointConv::conv2d(&w2, &b2, o2, g2, true)
                .unwrap()
                .with_layout(true, false)
                .unwrap();
            let plain = PointConv::conv2d(&w1, &b1, o1, g1, true)
                .unwrap()
                .with_layout(false, true)
                .unwrap();
            let padded_out = plain.clone().with_output_padding(g2.pad).unwrap();
            assert!(plain
                .clone()
                .with_layout(false, false)
                .unwrap()
                .with_output_padding(g2.pad)
                .is_err());
            assert_eq!(padded_out.output_len(), second.input_len());
            let mut xp = Vec::new();
            plain.pad_into(&x, &mut xp).unwrap();
            for isa in [Isa::Scalar, Isa::Avx2, Isa::Avx512, Isa::detected()] {
                let mut y1 = vec![0.0; plain.output_len()];
                plain.run_with(isa, &xp, &mut y1).unwrap();
                let mut want_in = Vec::new();
                second.pad_into(&y1, &mut want_in).unwrap();
                // Starting from garbage: the border zeroed, the kernel writes the rest.
                let mut y1p = vec![f32::NAN; padded_out.output_len()];
                padded_out.zero_output_border(&mut y1p);
                padded_out.run_with(isa, &xp, &mut y1p).unwrap();
                assert_eq!(
                    y1p.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    want_in.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    "{isa:?} c={c} h={h}"
                );
                let (mut a, mut e) = (
                    vec![0.0; second.output_len()],
                    vec![1.0; second.output_len()],
                );
                second.run_with(isa, &y1p, &mut a).unwrap();
                second.run_with(Isa::Scalar, &want_in, &mut e).unwrap();
                assert_eq!(a, e, "{isa:?}");
            }
        }
    }

    #[test]
    fn bad_geometry_and_lengths_are_errors() {
        let geo = Conv2dGeometry {
            input: (1, 4, 4),
            kernel: (3, 3),
            stride: 2,
            pad: (1, 1, 1, 1),
        };
        assert!(PointConv::conv2d(&[0.0; 9], &[0.0], 2, geo, false).is_err());
        let too_big = Conv2dGeometry {
            kernel: (7, 7),
            ..geo
        };
        assert!(PointConv::conv2d(&[0.0; 49], &[0.0], 1, too_big, false).is_err());
        let conv = PointConv::conv2d(&[0.0; 9], &[0.0], 1, geo, true).unwrap();
        let mut padded = Vec::new();
        assert!(conv.pad_into(&[0.0; 15], &mut padded).is_err());
        conv.pad_into(&[0.0; 16], &mut padded).unwrap();
        assert_eq!(padded.len(), 36);
        let mut y = vec![0.0; 4];
        assert!(conv.run_with(Isa::Scalar, &padded[..35], &mut y).is_err());
        assert!(conv.run_with(Isa::Scalar, &padded, &mut y[..3]).is_err());
        assert!(conv.run_with(Isa::Scalar, &padded, &mut y).is_ok());
    }
}
