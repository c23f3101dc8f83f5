//! Area-averaging conversion of a decoded 4:2:0 picture straight to a small packed RGB/BGR image.
//!
//! This is the default conversion to the model input (960x720 → centre 720x720 → 101x101): every
//! output pixel is the exact area average of the source rectangle it covers (box filter with
//! fractional weights at the edges, the definition OpenCV's `INTER_AREA` uses for reductions),
//! computed on the Y, U and V planes separately and converted to RGB once per output pixel. Area
//! averaging commutes with the (affine) YUV → RGB matrix, so this equals converting first and
//! averaging after, up to rounding, without ever touching a full-size RGB picture.
//!
//! Cost: one vertical pass over the cropped planes (fixed-point weights summing to 128, 16-bit
//! accumulators, a loop the compiler vectorises) that reduces each plane to the output's row
//! count, then a horizontal pass with a fixed, padded tap count per output (8 or 16: 16-bit
//! multiply-adds into 32 bits, which vectorise), and the colour matrix in `f32` over the
//! 101x101 planes. Figures in `docs/PERFORMANCE.md` (Video).
//!
//! Weights: output `i` of an `n` → `m` reduction covers source interval `[i·n/m, (i+1)·n/m)`; a
//! source sample's weight is its overlap with that interval. Weights are quantised to integers
//! summing exactly to a power of two (cumulative rounding), so a flat picture stays flat.

/// Sum of the quantised vertical weights: `255 * 128` still fits an `i16`.
const WEIGHT_V: u32 = 128;
/// Sum of the quantised horizontal weights.
const WEIGHT_H: u32 = 256;

/// Taps of a 1-D area reduction: output `j` reads `taps` consecutive samples from `start[j]`
/// with weights `weights[j * taps ..][.. taps]` (zero-padded to the common tap count).
#[derive(Debug, Clone, PartialEq, Eq)]
struct Taps {
    start: Vec<usize>,
    taps: usize,
    weights: Vec<u16>,
}

impl Taps {
    /// Area taps reducing `len` luma samples to `out` samples, for a plane whose samples are
    /// `step` luma samples wide (1 for luma, 2 for subsampled chroma); `plane_len` samples exist.
    fn area(len: u32, out: u32, step: u32, plane_len: usize, one: u32) -> Self {
        let (len, out, step) = (u64::from(len), u64::from(out), u64::from(step));
        // Positions in units of 1/out luma samples: output j covers [j*len, (j+1)*len), plane
        // sample k covers [k*step*out, (k+1)*step*out).
        let mut per_output: Vec<(usize, Vec<u16>)> = Vec::with_capacity(out as usize);
        for j in 0..out {
            let (lo, hi) = (j * len, (j + 1) * len);
            let k0 = lo / (step * out);
            let k1 = (hi - 1) / (step * out); // last sample touched
            let overlaps: Vec<u64> = (k0..=k1)
                .map(|k| {
                    let (a, b) = (k * step * out, (k + 1) * step * out);
                    hi.min(b) - lo.max(a)
                })
                .collect();
            let total: u64 = overlaps.iter().sum();
            let mut ws = Vec::with_capacity(overlaps.len());
            let (mut cum, mut prev) = (0u64, 0u64);
            for o in overlaps {
                cum += o;
                let q = (cum * u64::from(one) + total / 2) / total;
                ws.push((q - prev) as u16);
                prev = q;
            }
            per_output.push((k0 as usize, ws));
        }
        let used = per_output.iter().map(|(_, w)| w.len()).max().unwrap_or(1);
        // Pad to a vector-friendly count (the horizontal pass has fixed-size kernels for 8 and
        // 16); the window is shifted left near the end of the plane, so it must fit in it.
        let taps = match used {
            0..=8 => 8,
            9..=16 => 16,
            n => n,
        }
        .min(plane_len.max(used));
        let mut start = Vec::with_capacity(per_output.len());
        let mut weights = vec![0u16; per_output.len() * taps];
        for (j, (k0, ws)) in per_output.into_iter().enumerate() {
            // Keep every read inside the plane: shift the window left if needed, with the
            // leading weights zero.
            let s = k0.min(plane_len.saturating_sub(taps));
            let pad = k0 - s;
            start.push(s);
            for (t, w) in ws.into_iter().enumerate() {
                if let Some(slot) = weights.get_mut(j * taps + pad + t) {
                    *slot = w;
                }
            }
        }
        Self {
            start,
            taps,
            weights,
        }
    }
}

/// One plane's reduction: vertical then horizontal taps, and where the crop starts.
#[derive(Debug, Clone, PartialEq, Eq)]
struct PlanePlan {
    x0: usize,
    y0: usize,
    width: usize,
    rows: Taps,
    cols: Taps,
}

impl PlanePlan {
    /// Reduce the plane region (`x0`, `y0`, `width` x rows) into `out` (row-major, `ow` x `oh`),
    /// each value the area average times 256 (8 fractional bits). `acc` is scratch.
    #[inline(always)]
    fn run(&self, plane: &[u8], stride: usize, acc: &mut Vec<u16>, out: &mut [u16]) -> bool {
        let ow = self.cols.start.len();
        let taps = self.cols.taps;
        acc.clear();
        acc.resize(self.width + 16, 0);
        let mut rows: Vec<(&[u8], u16)> = Vec::with_capacity(self.rows.taps);
        for (i, out_row) in out.chunks_exact_mut(ow).enumerate() {
            let row_acc = &mut acc[..self.width];
            let ws = &self.rows.weights[i * self.rows.taps..][..self.rows.taps];
            rows.clear();
            for (t, &w) in ws.iter().enumerate() {
                if w == 0 {
                    continue;
                }
                let y = self.y0 + self.rows.start[i] + t;
                let Some(row) = plane.get(y * stride + self.x0..y * stride + self.x0 + self.width)
                else {
                    return false;
                };
                rows.push((row, w));
            }
            // Blocks of 32 columns accumulate over all the rows in registers and are stored
            // once. At most 255 * 128 in total: no overflow, and it stays below i16::MAX.
            const B: usize = 32;
            let full = self.width / B * B;
            for (xb, dst) in row_acc[..full].chunks_exact_mut(B).enumerate() {
                let mut local = [0u16; B];
                for &(row, w) in &rows {
                    let src: &[u8; B] = match row[xb * B..].first_chunk() {
                        Some(c) => c,
                        None => return false,
                    };
                    for k in 0..B {
                        local[k] += u16::from(src[k]) * w;
                    }
                }
                dst.copy_from_slice(&local);
            }
            row_acc[full..].iter_mut().for_each(|a| *a = 0);
            for &(row, w) in &rows {
                for (a, &p) in row_acc[full..].iter_mut().zip(&row[full..]) {
                    *a += u16::from(p) * w;
                }
            }
            let weights = self.cols.weights.chunks_exact(taps);
            let ok = match taps {
                8 => horizontal::<8>(acc, &self.cols.start, weights, out_row),
                16 => horizontal::<16>(acc, &self.cols.start, weights, out_row),
                _ => horizontal_any(acc, &self.cols.start, weights, out_row),
            };
            if !ok {
                return false;
            }
        }
        true
    }
}

/// Σ acc·w over a fixed window: 16-bit products summed in 32 bits (vectorises to multiply-add
/// pairs). Values carry 7 + 8 fractional bits; the result keeps 8.
#[inline(always)]
fn horizontal<const N: usize>(
    acc: &[u16],
    starts: &[usize],
    weights: std::slice::ChunksExact<'_, u16>,
    out: &mut [u16],
) -> bool {
    for ((o, &s), w) in out.iter_mut().zip(starts).zip(weights) {
        let (Some(a), Ok(w)) = (
            acc.get(s..s + N)
                .and_then(|a| <&[u16; N]>::try_from(a).ok()),
            <&[u16; N]>::try_from(w),
        ) else {
            return false;
        };
        let mut sum = 0i32;
        for t in 0..N {
            sum += i32::from(a[t] as i16) * i32::from(w[t] as i16);
        }
        *o = ((sum + 64) >> 7) as u16;
    }
    true
}

/// [`horizontal`] for any tap count.
fn horizontal_any(
    acc: &[u16],
    starts: &[usize],
    weights: std::slice::ChunksExact<'_, u16>,
    out: &mut [u16],
) -> bool {
    for ((o, &s), w) in out.iter_mut().zip(starts).zip(weights) {
        let Some(a) = acc.get(s..s + w.len()) else {
            return false;
        };
        let sum: u32 = a
            .iter()
            .zip(w)
            .map(|(&a, &w)| u32::from(a) * u32::from(w))
            .sum();
        *o = ((sum + 64) >> 7) as u16;
    }
    true
}

/// A cached plan for one (crop size, output size) of 4:2:0 pictures.
#[derive(Debug, Clone)]
pub(crate) struct AreaPlan {
    key: (u32, u32, u32, u32, u32, u32, u32, u32),
    luma: PlanePlan,
    chroma: PlanePlan,
    width: usize,
    height: usize,
    acc: Vec<u16>,
    y: Vec<u16>,
    u: Vec<u16>,
    v: Vec<u16>,
}

/// Colour matrix of the source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Range {
    /// BT.601 limited range (Y 16..235), what swscale assumes for `YUV420P`.
    Limited,
    /// BT.601 full range (JPEG), `YUVJ420P`.
    Full,
}

impl AreaPlan {
    /// A plan for the crop `(x, y, w, h)` (x, y even) of a 4:2:0 picture of `fw`x`fh` reduced to
    /// `ow`x`oh`; `None` unless every plane shrinks (use swscale for anything else).
    pub(crate) fn new(
        (fw, fh): (u32, u32),
        (x, y, w, h): (u32, u32, u32, u32),
        (ow, oh): (u32, u32),
    ) -> Option<Self> {
        let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
        if ow == 0 || oh == 0 || cw < ow || ch < oh || x % 2 != 0 || y % 2 != 0 {
            return None;
        }
        if x + w > fw || y + h > fh {
            return None;
        }
        let luma = PlanePlan {
            x0: x as usize,
            y0: y as usize,
            width: w as usize,
            rows: Taps::area(h, oh, 1, h as usize, WEIGHT_V),
            cols: Taps::area(w, ow, 1, w as usize, WEIGHT_H),
        };
        let chroma = PlanePlan {
            x0: (x / 2) as usize,
            y0: (y / 2) as usize,
            width: cw as usize,
            rows: Taps::area(h, oh, 2, ch as usize, WEIGHT_V),
            cols: Taps::area(w, ow, 2, cw as usize, WEIGHT_H),
        };
        let n = ow as usize * oh as usize;
        // Planes padded to whole chunks of the colour loop.
        let n = n.div_ceil(64) * 64;
        Some(Self {
            key: (fw, fh, x, y, w, h, ow, oh),
            luma,
            chroma,
            width: ow as usize,
            height: oh as usize,
            acc: Vec::new(),
            y: vec![0; n],
            u: vec![0; n],
            v: vec![0; n],
        })
    }

    /// Whether this plan was made for these arguments of [`AreaPlan::new`].
    pub(crate) fn matches(
        &self,
        (fw, fh): (u32, u32),
        (x, y, w, h): (u32, u32, u32, u32),
        (ow, oh): (u32, u32),
    ) -> bool {
        self.key == (fw, fh, x, y, w, h, ow, oh)
    }

    /// Convert: `planes` are (data, stride) of Y, U, V; writes packed 3-byte pixels (R G B, or
    /// B G R if `bgr`) to `out`. Returns `false` if a plane is too small for the plan. Uses AVX2
    /// when the CPU has it (twice the vector width of the x86-64 baseline).
    pub(crate) fn convert(
        &mut self,
        planes: [(&[u8], usize); 3],
        range: Range,
        bgr: bool,
        out: &mut Vec<u8>,
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of a
            // `target_feature(enable = "avx2")` function; its body is the same safe code.
            #[allow(unsafe_code)]
            return unsafe { self.convert_avx2(planes, range, bgr, out) };
        }
        self.convert_impl(planes, range, bgr, out)
    }

    /// [`AreaPlan::convert_impl`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn convert_avx2(
        &mut self,
        planes: [(&[u8], usize); 3],
        range: Range,
        bgr: bool,
        out: &mut Vec<u8>,
    ) -> bool {
        self.convert_impl(planes, range, bgr, out)
    }

    #[inline(always)]
    fn convert_impl(
        &mut self,
        planes: [(&[u8], usize); 3],
        range: Range,
        bgr: bool,
        out: &mut Vec<u8>,
    ) -> bool {
        let [(yp, ys), (up, us), (vp, vs)] = planes;
        let n = self.width * self.height;
        if !self.luma.run(yp, ys, &mut self.acc, &mut self.y[..n])
            || !self.chroma.run(up, us, &mut self.acc, &mut self.u[..n])
            || !self.chroma.run(vp, vs, &mut self.acc, &mut self.v[..n])
        {
            return false;
        }
        // BT.601; planes carry 8 fractional bits.
        let (ky, off, kr, kgu, kgv, kb) = match range {
            Range::Limited => (
                1.164_383f32,
                16.0f32,
                1.596_027f32,
                0.391_762f32,
                0.812_968f32,
                2.017_232f32,
            ),
            Range::Full => (1.0, 0.0, 1.402, 0.344_136, 0.714_136, 1.772),
        };
        out.clear();
        out.resize(n * 3, 0);
        let (ri, bi) = if bgr { (2, 0) } else { (0, 2) };
        let scale = 1.0 / 256.0;
        // In chunks so the arithmetic vectorises and the interleave stays in L1.
        let mut rgb = [[0u8; 64]; 3];
        for (k, ((y, u), v)) in self
            .y
            .chunks_exact(64)
            .zip(self.u.chunks_exact(64))
            .zip(self.v.chunks_exact(64))
            .enumerate()
        {
            let m = (n - k * 64).min(64);
            let [r, g, b] = &mut rgb;
            for t in 0..64 {
                let yy = (f32::from(y[t]) * scale - off) * ky;
                let uu = f32::from(u[t]) * scale - 128.0;
                let vv = f32::from(v[t]) * scale - 128.0;
                r[t] = to_u8(yy + kr * vv);
                g[t] = to_u8(yy - kgu * uu - kgv * vv);
                b[t] = to_u8(yy + kb * uu);
            }
            for (t, px) in out[k * 192..k * 192 + 3 * m]
                .chunks_exact_mut(3)
                .enumerate()
            {
                px[ri] = rgb[0][t];
                px[1] = rgb[1][t];
                px[bi] = rgb[2][t];
            }
        }
        true
    }
}

/// Round and clamp to 0..=255 without a saturating float-to-int conversion (so the loop
/// vectorises): adding 2^23 to a value in [0, 255] leaves round-to-nearest(value) in the low
/// mantissa bits.
#[inline(always)]
#[allow(clippy::manual_clamp)] // max/min compile to vector max/min; no NaN reaches here
fn to_u8(x: f32) -> u8 {
    (x.max(0.0).min(255.0) + 8_388_608.0).to_bits() as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact area average in f64 of a plane region, for reference.
    fn reference(
        plane: &[u8],
        stride: usize,
        (x0, y0, w, h): (usize, usize, usize, usize),
        step: usize,
        (ow, oh): (usize, usize),
    ) -> Vec<f64> {
        // Luma-unit region [x0*step.., w luma units wide]; plane sample k covers [k*step, (k+1)*step).
        let mut out = vec![0.0; ow * oh];
        let sx = w as f64 / ow as f64;
        let sy = h as f64 / oh as f64;
        for i in 0..oh {
            for j in 0..ow {
                let (xa, xb) = (j as f64 * sx, (j + 1) as f64 * sx);
                let (ya, yb) = (i as f64 * sy, (i + 1) as f64 * sy);
                let (mut s, mut a) = (0.0, 0.0);
                for ky in 0..h.div_ceil(step) {
                    let oy =
                        (yb.min(((ky + 1) * step) as f64) - ya.max((ky * step) as f64)).max(0.0);
                    if oy == 0.0 {
                        continue;
                    }
                    for kx in 0..w.div_ceil(step) {
                        let ox = (xb.min(((kx + 1) * step) as f64) - xa.max((kx * step) as f64))
                            .max(0.0);
                        let p = f64::from(plane[(y0 + ky) * stride + x0 + kx]);
                        s += p * ox * oy;
                        a += ox * oy;
                    }
                }
                out[i * ow + j] = s / a;
            }
        }
        out
    }

    fn noise(n: usize, seed: u64) -> Vec<u8> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                (s >> 56) as u8
            })
            .collect()
    }

    #[test]
    fn weights_sum_to_one_and_cover_the_interval() {
        for (len, out, step, plane) in [
            (720, 101, 1, 720),
            (720, 101, 2, 360),
            (13, 5, 1, 13),
            (9, 4, 2, 5),
        ] {
            let t = Taps::area(len, out, step, plane, WEIGHT_H);
            assert_eq!(t.start.len(), out as usize);
            for j in 0..out as usize {
                let w = &t.weights[j * t.taps..(j + 1) * t.taps];
                assert_eq!(w.iter().map(|&w| u32::from(w)).sum::<u32>(), WEIGHT_H);
                assert!(
                    t.start[j] + t.taps <= plane,
                    "{len}->{out}: tap window inside the plane"
                );
            }
        }
    }

    #[test]
    fn planes_match_an_exact_area_average() {
        // A 960x720 picture with a stride wider than the row, cropped to its centre square.
        let (fw, fh, stride, cstride) = (960usize, 720usize, 1024usize, 512usize);
        let y = noise(stride * fh, 1);
        let u = noise(cstride * fh / 2, 2);
        let v = noise(cstride * fh / 2, 3);
        let mut plan = AreaPlan::new((960, 720), (120, 0, 720, 720), (101, 101)).unwrap();
        let mut out = Vec::new();
        assert!(plan.convert(
            [(&y, stride), (&u, cstride), (&v, cstride)],
            Range::Full,
            false,
            &mut out
        ));
        let ry = reference(&y, stride, (120, 0, 720, 720), 1, (101, 101));
        let ru = reference(&u, cstride, (60, 0, 720, 720), 2, (101, 101));
        for (k, (&got, want)) in plan.y.iter().zip(&ry).enumerate() {
            let got = f64::from(got) / 256.0;
            assert!((got - want).abs() < 1.5, "luma {k}: {got} vs {want}");
        }
        for (k, (&got, want)) in plan.u.iter().zip(&ru).enumerate() {
            let got = f64::from(got) / 256.0;
            assert!((got - want).abs() < 1.5, "chroma {k}: {got} vs {want}");
        }
        assert_eq!(out.len(), 101 * 101 * 3);
        let _ = (fw, fh);
    }

    #[test]
    fn flat_colours_convert_like_bt601() {
        // Limited-range grey 126 and pure red of BT.601 (Y 81, U 90, V 240).
        for (yuv, range, rgb) in [
            ([126u8, 128, 128], Range::Limited, [128u8, 128, 128]),
            ([81, 90, 240], Range::Limited, [255, 0, 0]),
            ([128, 128, 128], Range::Full, [128, 128, 128]),
        ] {
            let y = vec![yuv[0]; 64 * 48];
            let u = vec![yuv[1]; 32 * 24];
            let v = vec![yuv[2]; 32 * 24];
            let mut plan = AreaPlan::new((64, 48), (8, 0, 48, 48), (10, 10)).unwrap();
            let mut out = Vec::new();
            assert!(plan.convert([(&y, 64), (&u, 32), (&v, 32)], range, false, &mut out));
            for px in out.chunks_exact(3) {
                for (c, (&got, &want)) in px.iter().zip(&rgb).enumerate() {
                    assert!(
                        got.abs_diff(want) <= 1,
                        "{yuv:?} channel {c}: {got} vs {want}"
                    );
                }
            }
            let mut bgr = Vec::new();
            assert!(plan.convert([(&y, 64), (&u, 32), (&v, 32)], range, true, &mut bgr));
            assert_eq!(bgr[0], out[2]);
        }
    }

    #[test]
    fn refuses_enlargement_and_short_planes() {
        assert!(AreaPlan::new((960, 720), (0, 0, 960, 720), (960, 720)).is_none());
        assert!(AreaPlan::new((960, 720), (121, 0, 720, 720), (101, 101)).is_none());
        assert!(AreaPlan::new((960, 720), (300, 0, 720, 720), (101, 101)).is_none());
        let mut plan = AreaPlan::new((960, 720), (120, 0, 720, 720), (101, 101)).unwrap();
        let short = vec![0u8; 100];
        let mut out = Vec::new();
        assert!(!plan.convert(
            [(&short, 960), (&short, 480), (&short, 480)],
            Range::Limited,
            false,
            &mut out
        ));
    }
}
