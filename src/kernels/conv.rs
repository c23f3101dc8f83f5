//! A direct convolution over an image flattened to one row per channel, with output channels
//! blocked in registers.
//!
//! Input: `c` planes of `lin` values. Output: `o` planes of `lout` values, where output point
//! `p` of channel `oc` is `bias[oc] + sum over ic, t of w[oc][ic][t] * x[ic][p + offsets[t]]`.
//! With `offsets[t] = ky*W + kx` this is a 2-D valid convolution of `[c, H, W]` images whose
//! output rows are `W` apart (the last `kw-1` columns of each row are garbage; the caller drops
//! them), which lets the vector loop run over the whole image at full width.
//!
//! The AVX2 kernel keeps `OB = 4` output channels x 2 vectors of 8 points in 8 accumulators:
//! each input vector loaded is used for 4 channels, each broadcast weight for 16 points
//! (tract's direct kernel keeps 4 channels x 1 vector of points). 4 x 3 vectors, 12
//! accumulators, measured slower: with the inputs and a weight that is all 16 registers, and
//! the compiler spilled an accumulator, which chains each iteration through memory. Every point sums its terms in
//! the same order with a fused multiply-add in each path, so the paths agree bit for bit.

use super::Isa;

/// Output channels per register block.
const OB: usize = 4;
/// Points per register block of the AVX2 kernel (2 vectors of 8).
#[cfg(target_arch = "x86_64")]
const PB: usize = 16;
/// Output channels per block of the channel-vectorised AVX2 kernel (2 vectors of 8).
const CB: usize = 16;
/// Points per block of the channel-vectorised AVX2 kernel.
#[cfg(target_arch = "x86_64")]
const CP: usize = 4;
/// Terms per pass of the channel-vectorised AVX2 kernel over the points: the weights of one
/// pass (16 channels x 128 terms, 8 KB) stay in L1 while every point block of the range runs
/// through them; the accumulators go to memory between passes (which changes no value).
#[cfg(target_arch = "x86_64")]
const TILE: usize = 128;
/// Terms per output (`c * taps`) from which the channel-vectorised kernel is used: below it
/// the scattered stores of its results and its passes over the points cost more than the
/// wrapped columns it saves (conv1, 48 terms and 3 % wrapped: an early form of this kernel took
/// 1.0 ms per pass there against the point kernel's 0.40 ms).
const CHANNEL_KERNEL_MIN_TERMS: usize = 128;

/// A convolution's geometry and its weights packed for the kernels.
#[derive(Debug, Clone)]
pub struct FlatConv {
    c: usize,
    lin: usize,
    o: usize,
    lout: usize,
    offsets: Vec<usize>,
    /// `ic * lin + offsets[t]` for every `(ic, t)`, in the packed weights' order.
    reads: Vec<usize>,
    /// `[o.div_ceil(OB)][c][taps][OB]`, zero for the padding channels.
    packed: Vec<f32>,
    bias: Vec<f32>,
    /// The original `[o][c][taps]` weights (for the scalar path and equality).
    weights: Vec<f32>,
    /// `(stride, valid)` from [`FlatConv::with_rows`]: point `p` is computed only when
    /// `p % stride < valid`; every other point is written as 0 by every path.
    rows: Option<(usize, usize)>,
    /// `[o / CB][c][taps][CB]` for the channel-vectorised AVX2 kernel (empty unless `rows` is
    /// set, `o` is a multiple of `CB` and `c * taps >= CHANNEL_KERNEL_MIN_TERMS`).
    packed_cb: Vec<f32>,
}

/// Why a geometry cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("flat convolution: {0}")]
pub struct GeometryError(String);

impl FlatConv {
    /// `weights` is `[o][c][offsets.len()]` row-major, `bias` has `o` values. Fails unless every
    /// read stays inside its input plane: `lout - 1 + max(offsets) < lin`.
    pub fn new(
        weights: &[f32],
        bias: &[f32],
        (c, lin): (usize, usize),
        (o, lout): (usize, usize),
        offsets: &[usize],
    ) -> Result<Self, GeometryError> {
        let taps = offsets.len();
        let err = |s: String| Err(GeometryError(s));
        if c == 0 || o == 0 || lout == 0 || taps == 0 {
            return err(format!(
                "empty geometry c={c} o={o} lout={lout} taps={taps}"
            ));
        }
        if weights.len() != o * c * taps || bias.len() != o {
            return err(format!(
                "{} weights and {} biases for o={o} c={c} taps={taps}",
                weights.len(),
                bias.len()
            ));
        }
        let max_off = offsets.iter().copied().max().unwrap_or(0);
        if (lout - 1)
            .checked_add(max_off)
            .is_none_or(|last| last >= lin)
        {
            return err(format!(
                "reads past the plane: lout {lout} + offset {max_off} > lin {lin}"
            ));
        }
        let blocks = o.div_ceil(OB);
        let mut packed = vec![0.0f32; blocks * c * taps * OB];
        for oc in 0..o {
            let (b, j) = (oc / OB, oc % OB);
            for ic in 0..c {
                for t in 0..taps {
                    packed[((b * c + ic) * taps + t) * OB + j] = weights[(oc * c + ic) * taps + t];
                }
            }
        }
        Ok(Self {
            c,
            lin,
            o,
            lout,
            offsets: offsets.to_vec(),
            reads: (0..c)
                .flat_map(|ic| offsets.iter().map(move |&off| ic * lin + off))
                .collect(),
            packed,
            bias: bias.to_vec(),
            weights: weights.to_vec(),
            rows: None,
            packed_cb: Vec::new(),
        })
    }

    /// Only the points `p` with `p % stride < valid` are wanted (for a 2-D image of width
    /// `stride` and a kernel `kw` wide, `valid = stride - kw + 1`: the rest are the columns that
    /// wrap into the next row). Every path then writes 0 at the others, and with a multiple of 16
    /// output channels and at least 128 terms per output the AVX2 path vectorises over channels instead of points, so that it
    /// computes no unwanted point at all (the point-vectorised kernel computes whole vectors of
    /// points, wrapped columns included: 6 % of the model's conv2, 13 % of conv3, 30 % of conv4).
    pub fn with_rows(mut self, stride: usize, valid: usize) -> Result<Self, GeometryError> {
        if valid == 0 || valid > stride {
            return Err(GeometryError(format!(
                "rows of {valid} valid points every {stride}"
            )));
        }
        self.rows = Some((stride, valid));
        let taps = self.offsets.len();
        if self.channel_kernel_applies() {
            let mut packed = vec![0.0f32; self.o * self.c * taps];
            for oc in 0..self.o {
                let (b, j) = (oc / CB, oc % CB);
                for k in 0..self.c * taps {
                    packed[(b * self.c * taps + k) * CB + j] = self.weights[oc * self.c * taps + k];
                }
            }
            self.packed_cb = packed;
        }
        Ok(self)
    }

    /// Whether [`Self::with_rows`] would switch the AVX2 path to the channel-vectorised kernel
    /// (a multiple of 16 output channels, at least `CHANNEL_KERNEL_MIN_TERMS` terms per output);
    /// otherwise rows only add the zeroing of the unwanted points.
    pub fn channel_kernel_applies(&self) -> bool {
        self.o.is_multiple_of(CB) && self.c * self.offsets.len() >= CHANNEL_KERNEL_MIN_TERMS
    }

    /// Whether point `p` is wanted (see [`Self::with_rows`]).
    fn wanted(&self, p: usize) -> bool {
        self.rows.is_none_or(|(stride, valid)| p % stride < valid)
    }

    /// Input length needed: `c * lin`.
    pub fn input_len(&self) -> usize {
        self.c * self.lin
    }

    /// `(o, lout)`.
    pub fn output_shape(&self) -> (usize, usize) {
        (self.o, self.lout)
    }

    /// Runs on the process-wide path ([`Isa::selected`]).
    pub fn run(&self, x: &[f32], y: &mut [f32]) -> Result<(), GeometryError> {
        self.run_with(Isa::selected(), x, y)
    }

    /// Runs on `isa`, or on the best path below it that the CPU has.
    pub fn run_with(&self, isa: Isa, x: &[f32], y: &mut [f32]) -> Result<(), GeometryError> {
        self.run_points(isa, x, y, 0..self.lout)
    }

    /// Output points `range` only: `y` is `[o][range.len()]`. Lets a caller keep a band of
    /// rows in cache and consume it before computing the next.
    pub fn run_points(
        &self,
        isa: Isa,
        x: &[f32],
        y: &mut [f32],
        range: std::ops::Range<usize>,
    ) -> Result<(), GeometryError> {
        let len = range.len();
        if x.len() != self.input_len()
            || y.len() != self.o * len
            || range.end > self.lout
            || len == 0
        {
            return Err(GeometryError(format!(
                "input {} (want {}), points {range:?} of {} into an output of {} (want {})",
                x.len(),
                self.input_len(),
                self.lout,
                y.len(),
                self.o * len
            )));
        }
        match isa.min(Isa::detected()) {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 | Isa::Avx512 if !self.packed_cb.is_empty() => {
                // SAFETY: as below; `packed_cb` is non-empty only when `o` is a multiple of CB
                // (see `avx2_channels` for the reads and writes it makes).
                unsafe { self.avx2_channels(x, y, range.start, range.end) };
            }
            Isa::Avx2 | Isa::Avx512 => {
                // SAFETY: the CPU has AVX2 and FMA (`Isa::detected`), the only requirement of
                // the `target_feature` function; the lengths and the range were checked above
                // and the geometry in `new` (see `avx2` for the reads and writes it makes).
                unsafe { self.avx2(x, y, range.start, range.end) };
                self.zero_unwanted(y, range.start, range.end);
            }
            _ => self.scalar(x, y, range.start, range.end),
        }
        Ok(())
    }

    /// Writes 0 at the points of `start..end` that [`Self::with_rows`] does not want.
    fn zero_unwanted(&self, y: &mut [f32], start: usize, end: usize) {
        let Some((stride, valid)) = self.rows else {
            return;
        };
        let len = end - start;
        for plane in y.chunks_exact_mut(len) {
            // The unwanted run of each row: columns valid..stride.
            let mut row = start - start % stride;
            while row < end {
                let (a, b) = ((row + valid).max(start), (row + stride).min(end));
                if a < b {
                    plane[a - start..b - start].fill(0.0);
                }
                row += stride;
            }
        }
    }

    /// The reference: one fused multiply-add per term, in the kernels' order.
    fn scalar(&self, x: &[f32], y: &mut [f32], start: usize, end: usize) {
        let taps = self.offsets.len();
        let len = end - start;
        for oc in 0..self.o {
            let w = &self.weights[oc * self.c * taps..][..self.c * taps];
            for (i, out) in y[oc * len..][..len].iter_mut().enumerate() {
                let p = start + i;
                if !self.wanted(p) {
                    *out = 0.0;
                    continue;
                }
                let mut acc = 0.0f32;
                for ic in 0..self.c {
                    let plane = &x[ic * self.lin..][..self.lin];
                    for (t, &off) in self.offsets.iter().enumerate() {
                        acc = w[ic * taps + t].mul_add(plane[p + off], acc);
                    }
                }
                *out = acc + self.bias[oc];
            }
        }
    }

    /// AVX2 + FMA: blocks of 4 channels x 16 points; the last block of the range is masked.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA; `x.len() == c*lin`, `y.len() == o*(end-start)`,
    /// `start < end <= lout` and `lout - 1 + max(offsets) < lin` (checked by `new` and
    /// `run_points`). Then every lane loaded is `x[ic*lin + p + off]` with `p < end` (lanes at
    /// `p >= end` are masked off and not accessed), inside plane `ic`; every lane stored is
    /// `y[oc*(end-start) + p - start]` with `oc < o`, `start <= p < end`. Pointers to masked-off
    /// lanes are formed with `wrapping_add` and never dereferenced.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn avx2(&self, x: &[f32], y: &mut [f32], start: usize, end: usize) {
        for b in 0..self.o.div_ceil(OB) {
            let mut p0 = start;
            while p0 + PB <= end {
                // SAFETY: as above, a full block (all 16 points < end).
                unsafe { self.avx2_block::<true>(x, y, b, p0, (start, end)) };
                p0 += PB;
            }
            if p0 < end {
                // SAFETY: as above, the last block, masked.
                unsafe { self.avx2_block::<false>(x, y, b, p0, (start, end)) };
            }
        }
    }

    /// One block: channels `4b..4b+4`, points `p0..p0+16` (`FULL`) or `p0..end` (masked).
    ///
    /// # Safety
    /// As [`Self::avx2`], with `b < o.div_ceil(4)`, `start <= p0 < end`, and `p0 + 16 <= end`
    /// if `FULL`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn avx2_block<const FULL: bool>(
        &self,
        x: &[f32],
        y: &mut [f32],
        b: usize,
        p0: usize,
        (start, end): (usize, usize),
    ) {
        use std::arch::x86_64::*;
        let taps = self.offsets.len();
        let (c, len) = (self.c, end - start);
        let n = (end - p0).min(PB);
        let idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let m0 = _mm256_cmpgt_epi32(_mm256_set1_epi32(n.min(8) as i32), idx);
        let m1 = _mm256_cmpgt_epi32(_mm256_set1_epi32(n.saturating_sub(8) as i32), idx);
        let (mut a00, mut a01) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let (mut a10, mut a11) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let (mut a20, mut a21) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let (mut a30, mut a31) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let xb = x.as_ptr().wrapping_add(p0);
        let mut wp = self.packed.as_ptr().wrapping_add(b * c * taps * OB);
        // One flat loop over (ic, t): the accumulators stay in registers across it.
        for &read in &self.reads {
            let s = xb.wrapping_add(read);
            // SAFETY: lanes at points < end are inside plane ic (see `avx2`); with FULL
            // all 16 are, otherwise the others are masked off and not accessed.
            let (v0, v1) = unsafe {
                if FULL {
                    (_mm256_loadu_ps(s), _mm256_loadu_ps(s.add(8)))
                } else {
                    (
                        _mm256_maskload_ps(s, m0),
                        _mm256_maskload_ps(s.wrapping_add(8), m1),
                    )
                }
            };
            // SAFETY (each broadcast): `packed` holds c*taps*OB weights for block b, and
            // `wp` walks them in order. One weight register at a time: 8 accumulators, 2
            // inputs and 1 weight, 11 of the 16 registers.
            let w = unsafe { _mm256_broadcast_ss(&*wp) };
            a00 = _mm256_fmadd_ps(w, v0, a00);
            a01 = _mm256_fmadd_ps(w, v1, a01);
            let w = unsafe { _mm256_broadcast_ss(&*wp.add(1)) };
            a10 = _mm256_fmadd_ps(w, v0, a10);
            a11 = _mm256_fmadd_ps(w, v1, a11);
            let w = unsafe { _mm256_broadcast_ss(&*wp.add(2)) };
            a20 = _mm256_fmadd_ps(w, v0, a20);
            a21 = _mm256_fmadd_ps(w, v1, a21);
            let w = unsafe { _mm256_broadcast_ss(&*wp.add(3)) };
            a30 = _mm256_fmadd_ps(w, v0, a30);
            a31 = _mm256_fmadd_ps(w, v1, a31);
            wp = wp.wrapping_add(OB);
        }
        let rows = [[a00, a01], [a10, a11], [a20, a21], [a30, a31]];
        let masks = [m0, m1];
        let yp = y.as_mut_ptr();
        for (j, acc) in rows.iter().enumerate() {
            let oc = b * OB + j;
            if oc >= self.o {
                break;
            }
            let bv = _mm256_set1_ps(self.bias[oc]);
            let d = yp.wrapping_add(oc * len + (p0 - start));
            for (k, &av) in acc.iter().enumerate() {
                let r = _mm256_add_ps(av, bv);
                // SAFETY: points p0 + 8k + lane < end are inside plane oc of `y`; with FULL all
                // are, otherwise the others are masked off and not accessed.
                unsafe {
                    if FULL {
                        _mm256_storeu_ps(d.add(8 * k), r);
                    } else {
                        _mm256_maskstore_ps(d.wrapping_add(8 * k), masks[k], r);
                    }
                }
            }
        }
    }

    /// AVX2 + FMA over channels: blocks of 16 output channels (2 vectors) x 4 wanted points,
    /// each input value broadcast once for 16 channels, the terms in passes of `TILE`; the
    /// points the last block lacks repeat its last point and are not stored. Unwanted points are
    /// written as 0.
    ///
    /// # Safety
    /// As [`Self::avx2`], and `o` a multiple of CB with `packed_cb` holding `o * c * taps`
    /// weights (`with_rows`). Every value loaded is `x[ic*lin + p + off]` for a point
    /// `start <= p < end`, inside plane `ic`; every value stored is `y[oc*(end-start) + p -
    /// start]` with `oc < o` and `start <= p < end`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn avx2_channels(&self, x: &[f32], y: &mut [f32], start: usize, end: usize) {
        use std::arch::x86_64::*;
        self.zero_unwanted(y, start, end);
        let (stride, valid) = self.rows.unwrap_or((usize::MAX, usize::MAX));
        let mut pts = Vec::with_capacity(end - start + CP);
        let mut col = start % stride;
        for p in start..end {
            if col < valid {
                pts.push(p);
            }
            col += 1;
            if col == stride {
                col = 0;
            }
        }
        let Some(&last) = pts.last() else {
            return;
        };
        let n = pts.len();
        pts.resize(n.div_ceil(CP) * CP, last);
        let k = self.reads.len();
        let len = end - start;
        // 2*CP accumulators (8 floats each) per point block, between passes.
        let mut acc = vec![0.0f32; pts.len() / CP * 2 * CP * 8];
        let xp = x.as_ptr();
        for b in 0..self.o / CB {
            let mut t0 = 0;
            while t0 < k {
                let t1 = (t0 + TILE).min(k);
                let reads = &self.reads[t0..t1];
                for (group, saved) in pts.chunks_exact(CP).zip(acc.chunks_exact_mut(2 * CP * 8)) {
                    let (x0, x1, x2, x3) = (
                        xp.wrapping_add(group[0]),
                        xp.wrapping_add(group[1]),
                        xp.wrapping_add(group[2]),
                        xp.wrapping_add(group[3]),
                    );
                    let sp = saved.as_mut_ptr();
                    // SAFETY: `saved` holds 2*CP*8 floats: 8 vectors.
                    let mut a: [__m256; 2 * CP] = if t0 == 0 {
                        [_mm256_setzero_ps(); 2 * CP]
                    } else {
                        std::array::from_fn(|i| unsafe { _mm256_loadu_ps(sp.add(8 * i)) })
                    };
                    let mut wp = self.packed_cb.as_ptr().wrapping_add((b * k + t0) * CB);
                    for &read in reads {
                        // SAFETY: `packed_cb` holds k*CB weights for block b, walked in
                        // order from term t0; the inputs are `x[p + read]` for points p < end,
                        // inside plane ic. 8 accumulators, 2 weights, 1 input: 11 registers.
                        unsafe {
                            let w0 = _mm256_loadu_ps(wp);
                            let w1 = _mm256_loadu_ps(wp.add(8));
                            let v = _mm256_broadcast_ss(&*x0.wrapping_add(read));
                            a[0] = _mm256_fmadd_ps(w0, v, a[0]);
                            a[1] = _mm256_fmadd_ps(w1, v, a[1]);
                            let v = _mm256_broadcast_ss(&*x1.wrapping_add(read));
                            a[2] = _mm256_fmadd_ps(w0, v, a[2]);
                            a[3] = _mm256_fmadd_ps(w1, v, a[3]);
                            let v = _mm256_broadcast_ss(&*x2.wrapping_add(read));
                            a[4] = _mm256_fmadd_ps(w0, v, a[4]);
                            a[5] = _mm256_fmadd_ps(w1, v, a[5]);
                            let v = _mm256_broadcast_ss(&*x3.wrapping_add(read));
                            a[6] = _mm256_fmadd_ps(w0, v, a[6]);
                            a[7] = _mm256_fmadd_ps(w1, v, a[7]);
                        }
                        wp = wp.wrapping_add(CB);
                    }
                    for (i, v) in a.iter().enumerate() {
                        // SAFETY: `saved` holds 8 vectors.
                        unsafe { _mm256_storeu_ps(sp.add(8 * i), *v) };
                    }
                }
                t0 = t1;
            }
            // Bias and the scattered stores of the wanted points.
            for (group, saved) in pts.chunks_exact(CP).zip(acc.chunks_exact(2 * CP * 8)) {
                for (i, &p) in group.iter().enumerate() {
                    if i > 0 && p == group[i - 1] {
                        break;
                    }
                    for j in 0..CB {
                        y[(b * CB + j) * len + p - start] =
                            saved[16 * i + j] + self.bias[b * CB + j];
                    }
                }
            }
        }
    }
}

impl PartialEq for FlatConv {
    fn eq(&self, other: &Self) -> bool {
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        (self.c, self.lin, self.o, self.lout) == (other.c, other.lin, other.o, other.lout)
            && self.offsets == other.offsets
            && bits(&self.weights) == bits(&other.weights)
            && bits(&self.bias) == bits(&other.bias)
            && self.rows == other.rows
    }
}

impl Eq for FlatConv {}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(rng: &mut rand::rngs::StdRng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
    }

    /// Random input, weights and bias of a `k` x `k` valid convolution of `c` planes of `h` x `wd`
    /// into `o`, and its flat form.
    fn case(
        rng: &mut rand::rngs::StdRng,
        (c, h, wd, o, k): (usize, usize, usize, usize, usize),
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, FlatConv) {
        let x = random(rng, c * h * wd);
        let w = random(rng, o * c * k * k);
        let b = random(rng, o);
        let offsets: Vec<usize> = (0..k)
            .flat_map(|ky| (0..k).map(move |kx| ky * wd + kx))
            .collect();
        let lout = (h - k + 1) * wd - (k - 1);
        let conv = FlatConv::new(&w, &b, (c, h * wd), (o, lout), &offsets).unwrap();
        (x, w, b, conv)
    }

    /// A 2-D valid convolution computed the plain way, for the geometry test.
    #[allow(clippy::too_many_arguments)]
    fn conv2d(
        x: &[f32],
        w: &[f32],
        b: &[f32],
        c: usize,
        h: usize,
        wd: usize,
        o: usize,
        k: usize,
    ) -> Vec<f32> {
        let (oh, ow) = (h - k + 1, wd - k + 1);
        let mut y = vec![0.0; o * oh * ow];
        for oc in 0..o {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut acc = 0.0f64;
                    for ic in 0..c {
                        for ky in 0..k {
                            for kx in 0..k {
                                acc += f64::from(w[((oc * c + ic) * k + ky) * k + kx])
                                    * f64::from(x[(ic * h + oy + ky) * wd + ox + kx]);
                            }
                        }
                    }
                    y[(oc * oh + oy) * ow + ox] = acc as f32 + b[oc];
                }
            }
        }
        y
    }

    #[test]
    fn every_path_matches_the_scalar_reference_on_random_shapes() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        // The model's layers plus shapes whose blocks do not divide evenly: channels not a
        // multiple of 4, point runs that end 1..23 points into a block, 1x1 and 1-tap kernels.
        let mut shapes = vec![
            (3, 101, 101, 32, 4),
            (32, 49, 49, 32, 4),
            (32, 23, 23, 32, 4),
            (32, 10, 10, 32, 4),
        ];
        for _ in 0..40 {
            shapes.push((
                rng.gen_range(1..9),
                rng.gen_range(4..30),
                rng.gen_range(4..30),
                rng.gen_range(1..11),
                rng.gen_range(1..4),
            ));
        }
        for (c, h, wd, o, k) in shapes {
            let (x, w, b, conv) = case(&mut rng, (c, h, wd, o, k));
            let lout = conv.lout;
            let mut reference = vec![f32::NAN; o * lout];
            conv.run_with(Isa::Scalar, &x, &mut reference).unwrap();
            // The flat form is the 2-D convolution on the valid columns.
            let plain = conv2d(&x, &w, &b, c, h, wd, o, k);
            let (oh, ow) = (h - k + 1, wd - k + 1);
            for oc in 0..o {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let (a, e) = (
                            reference[oc * lout + oy * wd + ox],
                            plain[(oc * oh + oy) * ow + ox],
                        );
                        assert!((a - e).abs() <= 1e-4 * (1.0 + e.abs()), "{a} vs {e}");
                    }
                }
            }
            for isa in [Isa::Avx2, Isa::detected()] {
                // Poisoned output: every value must be written.
                let mut y = vec![f32::NAN; o * lout];
                conv.run_with(isa, &x, &mut y).unwrap();
                for (i, (a, e)) in y.iter().zip(&reference).enumerate() {
                    assert_eq!(
                        a.to_bits(),
                        e.to_bits(),
                        "{isa:?} c={c} h={h} w={wd} o={o} k={k} at {i}: {a} vs {e}"
                    );
                }
            }
        }
    }

    /// With rows: the wanted points equal the plain path's, the others are 0, and the channel
    /// kernel (o a multiple of 16) and the point kernel (other o) agree with the scalar
    /// reference bit for bit, on the whole output and on bands of it.
    #[test]
    fn wanted_rows_match_the_reference_on_every_path() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let mut shapes = vec![
            (3, 101, 101, 32, 4),
            (32, 49, 49, 32, 4),
            (32, 23, 23, 32, 4),
            (32, 10, 10, 32, 4),
        ];
        for _ in 0..30 {
            shapes.push((
                [3, 8, 16, 33][rng.gen_range(0..4)],
                rng.gen_range(4..30),
                rng.gen_range(4..30),
                [16, 32, 48, 8, 12][rng.gen_range(0..5)],
                rng.gen_range(1..5),
            ));
        }
        for (c, h, wd, o, k) in shapes {
            let (x, _, _, full) = case(&mut rng, (c, h, wd, o, k));
            let lout = full.lout;
            let mut all = vec![f32::NAN; o * lout];
            full.run_with(Isa::Scalar, &x, &mut all).unwrap();
            let conv = full.clone().with_rows(wd, wd - k + 1).unwrap();
            assert_eq!(
                conv.packed_cb.is_empty(),
                o % CB != 0 || c * k * k < CHANNEL_KERNEL_MIN_TERMS
            );
            let mut reference = vec![f32::NAN; o * lout];
            conv.run_with(Isa::Scalar, &x, &mut reference).unwrap();
            for (i, (&r, &a)) in reference.iter().zip(&all).enumerate() {
                let want = if (i % lout) % wd < wd - k + 1 { a } else { 0.0 };
                assert_eq!(
                    r.to_bits(),
                    want.to_bits(),
                    "c={c} h={h} w={wd} o={o} k={k} at {i}"
                );
            }
            let bands = [
                0..lout,
                0..lout.min(wd * 2 + 3),
                lout / 3..lout,
                lout - 1..lout,
            ];
            for isa in [Isa::Avx2, Isa::detected()] {
                for band in bands.clone() {
                    let len = band.len();
                    let mut y = vec![f32::NAN; o * len];
                    conv.run_points(isa, &x, &mut y, band.clone()).unwrap();
                    for oc in 0..o {
                        for i in 0..len {
                            let (a, e) = (y[oc * len + i], reference[oc * lout + band.start + i]);
                            assert_eq!(
                                a.to_bits(),
                                e.to_bits(),
                                "{isa:?} c={c} h={h} w={wd} o={o} k={k} band {band:?} at {oc},{i}: {a} vs {e}"
                            );
                        }
                    }
                }
            }
        }
        let w = vec![0.0; 2 * 4];
        let conv = FlatConv::new(&w, &[0.0; 2], (1, 10), (2, 5), &[0, 1, 4, 5]).unwrap();
        assert!(conv.clone().with_rows(4, 0).is_err());
        assert!(conv.with_rows(4, 5).is_err());
    }

    #[test]
    fn bad_geometry_and_lengths_are_errors() {
        let w = vec![0.0; 2 * 4];
        let b = vec![0.0; 2];
        // lout - 1 + 5 = 10 >= lin 10: would read past the plane.
        assert!(FlatConv::new(&w, &b, (1, 10), (2, 6), &[0, 1, 4, 5]).is_err());
        assert!(FlatConv::new(&w, &b, (1, 10), (3, 5), &[0, 1, 4, 5]).is_err());
        assert!(FlatConv::new(&w, &b, (1, 10), (2, 0), &[0, 1, 4, 5]).is_err());
        let conv = FlatConv::new(&w, &b, (1, 10), (2, 5), &[0, 1, 4, 5]).unwrap();
        let mut y = vec![0.0; 10];
        assert!(conv.run(&[0.0; 9], &mut y).is_err());
        assert!(conv.run(&[0.0; 10], &mut y[..9]).is_err());
        assert!(conv.run(&[0.0; 10], &mut y).is_ok());
    }
}
