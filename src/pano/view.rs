//! View geometry: [`ViewSpec`] -> [`RayTable`] (per-pixel longitude/latitude), and [`Panorama`], an
//! equirect frame with its lazily built anti-aliasing pyramid that turns a table and a yaw into a view.

use std::f64::consts::PI;
use std::sync::{Arc, Mutex};

use super::{downscale2, PanoError, RgbImage, MAX_SIDE};

/// How the focal length follows from the horizontal FOV and the output width `w`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FocalConvention {
    /// `f = (w/2)/tan(FOV/2)`: the outer edges of the edge pixels lie at ±FOV/2 (the default; the
    /// pinhole model with square pixels and the image plane exactly `w` pixels wide).
    #[default]
    PixelEdges,
    /// `f = ((w-1)/2)/tan(FOV/2)`: the centres of the edge pixels lie at ±FOV/2, as in py360convert
    /// `e2p` (1 % shorter at `w = 101`, 0.17 % at `w = 600`). Use it to compare with py360convert.
    EdgeCentres,
}

/// One planar view: horizontal FOV, output size, attitude (yaw is given per view, not here).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewSpec {
    /// Horizontal field of view in degrees, in (0, 180).
    pub fov_deg: f64,
    /// Output width in pixels.
    pub width: usize,
    /// Output height in pixels.
    pub height: usize,
    /// Pitch in degrees, + = up. 0 for the paper's horizontal band.
    pub pitch_deg: f64,
    /// Roll in degrees, + = camera turned clockwise about its forward axis (seen from behind).
    pub roll_deg: f64,
    pub focal: FocalConvention,
}

impl ViewSpec {
    /// A level (pitch 0, roll 0) square view: the paper's horizontal band.
    pub fn level(fov_deg: f64, size: usize) -> Self {
        Self {
            fov_deg,
            width: size,
            height: size,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            focal: FocalConvention::PixelEdges,
        }
    }

    pub fn validate(&self) -> Result<(), PanoError> {
        for (name, value) in [
            ("fov_deg", self.fov_deg),
            ("pitch_deg", self.pitch_deg),
            ("roll_deg", self.roll_deg),
        ] {
            if !value.is_finite() {
                return Err(PanoError::NonFinite { name, value });
            }
        }
        if !(self.fov_deg > 0.0 && self.fov_deg < 180.0) {
            return Err(PanoError::BadFov(self.fov_deg));
        }
        let min_w = match self.focal {
            FocalConvention::PixelEdges => 1,
            FocalConvention::EdgeCentres => 2,
        };
        if self.width < min_w || self.height == 0 {
            return Err(PanoError::BadViewSize {
                width: self.width,
                height: self.height,
            });
        }
        if self.width > MAX_SIDE || self.height > MAX_SIDE {
            return Err(PanoError::TooLarge {
                width: self.width,
                height: self.height,
            });
        }
        Ok(())
    }

    /// Focal length in output pixels.
    pub fn focal_px(&self) -> f64 {
        let t = (self.fov_deg.to_radians() / 2.0).tan();
        match self.focal {
            FocalConvention::PixelEdges => self.width as f64 / 2.0 / t,
            FocalConvention::EdgeCentres => (self.width as f64 - 1.0) / 2.0 / t,
        }
    }

    /// Vertical FOV in degrees implied by square pixels (equal to `fov_deg` for a square view).
    pub fn vertical_fov_deg(&self) -> f64 {
        let half = match self.focal {
            FocalConvention::PixelEdges => self.height as f64 / 2.0,
            FocalConvention::EdgeCentres => (self.height as f64 - 1.0) / 2.0,
        };
        2.0 * (half / self.focal_px()).atan().to_degrees()
    }

    /// Half-height in degrees of latitude of the band a level view (pitch 0, roll 0) covers: the
    /// largest |lat| it samples, reached at the top and bottom of its centre column
    /// (`atan((h/2)/f)`; 45° for a square 90° view).
    pub fn band_half_height_deg(&self) -> f64 {
        (self.height as f64 / 2.0 / self.focal_px())
            .atan()
            .to_degrees()
    }
}

/// Precomputed ray directions of a [`ViewSpec`] as source-independent fractions: per output pixel
/// `lon/2π` (in [-0.5, 0.5]) and `0.5 - lat/π` (in [0, 1]) at yaw 0. One table serves every yaw and
/// every source resolution (including the pyramid levels).
#[derive(Clone)]
pub struct RayTable {
    spec: ViewSpec,
    uv: Vec<[f32; 2]>,
    /// Integer sampling plans, one per source size the table has been used with (the pyramid
    /// levels of one frame size: a handful). Shared by clones.
    plans: Arc<Mutex<Vec<Arc<GatherPlan>>>>,
}

/// Fractional bits of a plan's source x (16: the yaw shift of one source column is exact).
const X_FRAC: u32 = 16;
/// Fractional bits of the blend weights.
const W_BITS: u32 = 8;

/// A [`RayTable`] resolved against one source size: per output pixel the source x at yaw 0 in
/// 16.16 fixed point, wrapped into `[0, W)`, and the source row with its blend weight, so a view
/// is an integer gather (no float maths, no division) whatever the yaw.
struct GatherPlan {
    width: usize,
    height: usize,
    /// Source x · 2^16 at yaw 0, in `[0, W·2^16)`.
    x: Vec<u32>,
    /// `row0 << 9 | next << 8 | fy`: the upper row, whether the lower one is `row0 + 1` (else
    /// the same row, clamped at the poles) and its weight in 1/256.
    row: Vec<u32>,
}

impl GatherPlan {
    fn new(uv: &[[f32; 2]], width: usize, height: usize) -> Self {
        let (wf, hf) = (width as f64, height as f64);
        let one = f64::from(1u32 << X_FRAC);
        let wfp = width as u64 * (1u64 << X_FRAC);
        let hmax = height as i64 - 1;
        let mut x = Vec::with_capacity(uv.len());
        let mut row = Vec::with_capacity(uv.len());
        for &[u, v] in uv {
            // u = (lon/2π + 0.5)·W - 0.5 at yaw 0, wrapped.
            let xs = (f64::from(u) + 0.5) * wf - 0.5;
            let q = (xs * one).round() as i64;
            x.push(q.rem_euclid(wfp as i64) as u32);
            let y = f64::from(v) * hf - 0.5;
            let yi = y.floor() as i64;
            let packed = if yi < 0 {
                0
            } else if yi >= hmax {
                (hmax as u32) << 9
            } else {
                let fy = ((y - yi as f64) * f64::from(1u32 << W_BITS)).round() as u32;
                if fy >= 1 << W_BITS {
                    ((yi as u32 + 1) << 9) | u32::from(yi + 1 < hmax) << 8
                } else {
                    ((yi as u32) << 9) | 1 << 8 | fy
                }
            };
            row.push(packed);
        }
        Self {
            width,
            height,
            x,
            row,
        }
    }
}

impl std::fmt::Debug for RayTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RayTable")
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

impl RayTable {
    pub fn new(spec: &ViewSpec) -> Result<Self, PanoError> {
        spec.validate()?;
        let (w, h) = (spec.width, spec.height);
        let f = spec.focal_px();
        let (sp, cp) = spec.pitch_deg.to_radians().sin_cos();
        let (sr, cr) = spec.roll_deg.to_radians().sin_cos();
        let (cx0, cy0) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let mut uv = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let cx = x as f64 - cx0;
                let cy = -(y as f64 - cy0);
                // R_z(roll): right side down for + roll.
                let rx = cx * cr + cy * sr;
                let ry = -cx * sr + cy * cr;
                // R_x(pitch): forward tilts up for + pitch.
                let py = ry * cp + f * sp;
                let pz = -ry * sp + f * cp;
                let lon = rx.atan2(pz);
                let lat = py.atan2(rx.hypot(pz));
                uv.push([(lon / (2.0 * PI)) as f32, (0.5 - lat / PI) as f32]);
            }
        }
        Ok(Self {
            spec: *spec,
            uv,
            plans: Arc::default(),
        })
    }

    /// The sampling plan for a `width` x `height` source, built on first use.
    fn plan(&self, width: usize, height: usize) -> Arc<GatherPlan> {
        let mut plans = self.plans.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = plans
            .iter()
            .find(|p| p.width == width && p.height == height)
        {
            return p.clone();
        }
        let p = Arc::new(GatherPlan::new(&self.uv, width, height));
        // Bounded: a table meets a few pyramid levels of one or two frame sizes.
        if plans.len() >= 16 {
            plans.remove(0);
        }
        plans.push(p.clone());
        p
    }

    pub fn spec(&self) -> &ViewSpec {
        &self.spec
    }

    /// (longitude, latitude) in radians of output pixel `(x, y)` at yaw 0.
    pub fn ray(&self, x: usize, y: usize) -> Option<(f64, f64)> {
        if x >= self.spec.width || y >= self.spec.height {
            return None;
        }
        let [u, v] = self.uv[y * self.spec.width + x];
        Some((f64::from(u) * 2.0 * PI, (0.5 - f64::from(v)) * PI))
    }

    /// Source pixels per output pixel at the view centre for a source `src_width` wide:
    /// `W/(2π f)` (an output pixel at the centre spans `1/f` rad, a source pixel `2π/W`).
    pub fn source_px_per_output_px(&self, src_width: usize) -> f64 {
        src_width as f64 / (2.0 * PI * self.spec.focal_px())
    }
}

/// Bilinear gather of one view from one equirect image (columns wrap, rows clamp), in integers
/// from the table's plan for this source size: positions in 1/65536 px, weights in 1/256.
fn gather(src: &RgbImage, table: &RayTable, yaw_deg: f64, out: &mut [u8]) {
    let (sw, sh) = (src.width(), src.height());
    if sw == 0 || sh == 0 {
        return;
    }
    let plan = table.plan(sw, sh);
    let s = src.data();
    let stride = 3 * sw;
    let wfp = sw as u64 * (1u64 << X_FRAC);
    // The yaw shift in source px · 2^16, reduced to [0, W·2^16) (exact for whole columns).
    let shift = ((yaw_deg / 360.0).rem_euclid(1.0) * wfp as f64).round() as u64 % wfp.max(1);
    let last = sw - 1;
    const ONE: u32 = 1 << W_BITS;
    const HALF: u32 = 1 << (2 * W_BITS - 1);
    for ((&x0, &r), o) in plan.x.iter().zip(&plan.row).zip(out.chunks_exact_mut(3)) {
        let mut x = u64::from(x0) + shift;
        if x >= wfp {
            x -= wfp;
        }
        let xi = (x >> X_FRAC) as usize;
        let fx = (x >> (X_FRAC - W_BITS)) as u32 & (ONE - 1);
        let a = 3 * xi;
        let b = if xi == last { 0 } else { a + 3 };
        let r0 = (r >> 9) as usize * stride;
        let r1 = r0 + ((r >> 8) & 1) as usize * stride;
        let fy = r & (ONE - 1);
        let (Some(p00), Some(p01), Some(p10), Some(p11)) = (
            s.get(r0 + a..r0 + a + 3),
            s.get(r0 + b..r0 + b + 3),
            s.get(r1 + a..r1 + a + 3),
            s.get(r1 + b..r1 + b + 3),
        ) else {
            continue;
        };
        let (gx, gy) = (ONE - fx, ONE - fy);
        for ch in 0..3 {
            let top = u32::from(p00[ch]) * gx + u32::from(p01[ch]) * fx;
            let bot = u32::from(p10[ch]) * gx + u32::from(p11[ch]) * fx;
            o[ch] = ((top * gy + bot * fy + HALF) >> (2 * W_BITS)) as u8;
        }
    }
}

/// An equirect frame plus its anti-aliasing pyramid (level `k` is `W/2^k` wide, each level the 2x2
/// area average of the previous one). Levels are built on first use and kept for the frame's
/// lifetime, so all views of one frame share them.
#[derive(Debug, Clone)]
pub struct Panorama {
    levels: Vec<RgbImage>,
}

impl Panorama {
    /// Validates that `img` is a non-empty 2:1 equirect image.
    pub fn new(img: RgbImage) -> Result<Self, PanoError> {
        let (w, h) = (img.width(), img.height());
        if img.is_empty() {
            return Err(PanoError::Empty {
                width: w,
                height: h,
            });
        }
        if w != 2 * h {
            return Err(PanoError::NotTwoToOne {
                width: w,
                height: h,
            });
        }
        Ok(Self { levels: vec![img] })
    }

    /// The full-resolution frame.
    pub fn source(&self) -> &RgbImage {
        &self.levels[0]
    }

    pub fn into_source(mut self) -> RgbImage {
        self.levels.swap_remove(0)
    }

    pub fn width(&self) -> usize {
        self.levels[0].width()
    }

    pub fn height(&self) -> usize {
        self.levels[0].height()
    }

    /// Number of pyramid levels built so far (1 = only the source).
    pub fn levels_built(&self) -> usize {
        self.levels.len()
    }

    /// The pyramid level a view should sample: the largest `k` with `W/(2^k·2π f) >= 1`, i.e. one output
    /// pixel at the view centre covers between 1 and 2 source pixels of level `k` (bilinear sampling
    /// is then close to an area filter); 0 when the view is denser than the source.
    pub fn level_for(&self, table: &RayTable) -> usize {
        let r = table.source_px_per_output_px(self.width());
        if r <= 1.0 {
            0
        } else {
            r.log2().floor() as usize
        }
    }

    /// Builds levels up to `level` (as far as the size allows: halving stops at an odd height or a
    /// height below 2) and returns the deepest level available `<= level`.
    pub fn ensure_level(&mut self, level: usize) -> usize {
        while self.levels.len() <= level {
            let Some(last) = self.levels.last() else {
                break;
            };
            if last.height() < 2 || last.height() % 2 != 0 {
                break;
            }
            let next = downscale2(last);
            self.levels.push(next);
        }
        level.min(self.levels.len() - 1)
    }

    /// The anti-aliased view at `yaw_deg` (+ = right of the image centre).
    pub fn view(&mut self, table: &RayTable, yaw_deg: f64) -> RgbImage {
        let level = self.ensure_level(self.level_for(table));
        self.view_at_level(table, yaw_deg, level)
    }

    /// The view sampled from pyramid level `level` (clamped to the levels built; 0 = the source,
    /// no anti-aliasing).
    pub fn view_at_level(&self, table: &RayTable, yaw_deg: f64, level: usize) -> RgbImage {
        let spec = table.spec();
        let mut out = vec![0u8; 3 * spec.width * spec.height];
        let src = &self.levels[level.min(self.levels.len() - 1)];
        let yaw = if yaw_deg.is_finite() { yaw_deg } else { 0.0 };
        gather(src, table, yaw, &mut out);
        // The table was validated, so the size is consistent.
        RgbImage::from_raw(spec.width, spec.height, out).unwrap_or_default()
    }

    /// The view straight from the full-resolution source (aliases when the view is sparse).
    pub fn view_unfiltered(&self, table: &RayTable, yaw_deg: f64) -> RgbImage {
        self.view_at_level(table, yaw_deg, 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn random_image(w: usize, h: usize, seed: u64) -> RgbImage {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        RgbImage::from_fn(w, h, |_, _| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let b = s.to_le_bytes();
            [b[5], b[6], b[7]]
        })
        .unwrap()
    }

    fn max_abs_diff(a: &RgbImage, b: &RgbImage) -> i32 {
        a.data()
            .iter()
            .zip(b.data())
            .map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs())
            .max()
            .unwrap()
    }

    #[test]
    fn centre_ray_is_heading() {
        for focal in [FocalConvention::PixelEdges, FocalConvention::EdgeCentres] {
            let spec = ViewSpec {
                focal,
                ..ViewSpec::level(90.0, 101)
            };
            let t = RayTable::new(&spec).unwrap();
            let (lon, lat) = t.ray(50, 50).unwrap();
            assert!(lon.abs() < 1e-6 && lat.abs() < 1e-6);
            // Right of centre = + longitude, above centre = + latitude.
            assert!(t.ray(100, 50).unwrap().0 > 0.0);
            assert!(t.ray(50, 0).unwrap().1 > 0.0);
        }
    }

    #[test]
    fn focal_conventions_edge_angles() {
        let a = ViewSpec::level(90.0, 101);
        let b = ViewSpec {
            focal: FocalConvention::EdgeCentres,
            ..a
        };
        // EdgeCentres: edge pixel centre at exactly 45°.
        let tb = RayTable::new(&b).unwrap();
        assert!((tb.ray(100, 50).unwrap().0.to_degrees() - 45.0).abs() < 1e-4);
        // PixelEdges: edge pixel centre half a pixel inside.
        let ta = RayTable::new(&a).unwrap();
        let e = ta.ray(100, 50).unwrap().0.to_degrees();
        assert!(e < 45.0 && e > 44.0, "{e}");
        assert!((a.focal_px() / b.focal_px() - 1.01).abs() < 1e-9);
    }

    #[test]
    fn pitch_and_yaw_move_the_centre_ray() {
        let spec = ViewSpec {
            pitch_deg: 20.0,
            ..ViewSpec::level(60.0, 11)
        };
        let t = RayTable::new(&spec).unwrap();
        let (lon, lat) = t.ray(5, 5).unwrap();
        assert!(lon.abs() < 1e-6 && (lat.to_degrees() - 20.0).abs() < 1e-4);
    }

    #[test]
    fn yaw_zero_samples_the_image_centre() {
        // A uniquely coloured 2x2 block at the centre of the equirect.
        let (w, h) = (64, 32);
        let mut img = RgbImage::filled(w, h, [10, 20, 30]).unwrap();
        for (x, y) in [(31, 15), (32, 15), (31, 16), (32, 16)] {
            img.put(x, y, [200, 100, 50]);
        }
        let p = Panorama::new(img).unwrap();
        let t = RayTable::new(&ViewSpec::level(5.0, 3)).unwrap();
        let v = p.view_unfiltered(&t, 0.0);
        assert_eq!(v.get(1, 1), Some([200, 100, 50]));
    }

    #[test]
    fn rejects_bad_inputs() {
        assert_eq!(
            Panorama::new(RgbImage::new(100, 60).unwrap()).unwrap_err(),
            PanoError::NotTwoToOne {
                width: 100,
                height: 60
            }
        );
        assert!(matches!(
            Panorama::new(RgbImage::new(0, 0).unwrap()),
            Err(PanoError::Empty { .. })
        ));
        assert!(RayTable::new(&ViewSpec::level(180.0, 10)).is_err());
        assert!(RayTable::new(&ViewSpec::level(f64::NAN, 10)).is_err());
        assert!(RayTable::new(&ViewSpec::level(90.0, 0)).is_err());
        assert!(RayTable::new(&ViewSpec {
            pitch_deg: f64::INFINITY,
            ..ViewSpec::level(90.0, 4)
        })
        .is_err());
        assert!(RgbImage::from_raw(2, 2, vec![0; 5]).is_err());
    }

    #[test]
    fn level_selection_targets_one_to_two_source_px() {
        let p = Panorama::new(RgbImage::new(5760, 2880).unwrap()).unwrap();
        let t101 = RayTable::new(&ViewSpec::level(90.0, 101)).unwrap();
        let t600 = RayTable::new(&ViewSpec::level(90.0, 600)).unwrap();
        assert_eq!(p.level_for(&t101), 4); // 18.2 source px per output px -> /16
        assert_eq!(p.level_for(&t600), 1); // 3.06 -> /2
        let r = t101.source_px_per_output_px(5760) / 16.0;
        assert!((1.0..2.0).contains(&r));
    }

    #[test]
    fn pyramid_stops_at_odd_height() {
        let mut p = Panorama::new(RgbImage::new(12, 6).unwrap()).unwrap();
        assert_eq!(p.ensure_level(10), 1); // 12x6 -> 6x3, then 3 is odd
        assert_eq!(p.levels_built(), 2);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// Yaw by k·360/W degrees equals rolling the source left by k columns.
        #[test]
        fn yaw_step_is_a_column_roll(seed in any::<u64>(), k in 0usize..64, fov in 20.0f64..120.0,
                                     pitch in -40.0f64..40.0) {
            let img = random_image(64, 32, seed);
            let spec = ViewSpec { pitch_deg: pitch, ..ViewSpec::level(fov, 9) };
            let t = RayTable::new(&spec).unwrap();
            let a = Panorama::new(img.clone()).unwrap().view_unfiltered(&t, k as f64 * 360.0 / 64.0);
            let b = Panorama::new(img.rolled_left(k)).unwrap().view_unfiltered(&t, 0.0);
            prop_assert!(max_abs_diff(&a, &b) <= 1);
        }

        /// Flipping the equirect vertically is the same as negating the pitch (and flipping the view).
        #[test]
        fn pitch_symmetry(seed in any::<u64>(), yaw in -180.0f64..180.0, pitch in -60.0f64..60.0) {
            let img = random_image(64, 32, seed);
            let up = RayTable::new(&ViewSpec { pitch_deg: pitch, ..ViewSpec::level(70.0, 9) }).unwrap();
            let down = RayTable::new(&ViewSpec { pitch_deg: -pitch, ..ViewSpec::level(70.0, 9) }).unwrap();
            let a = Panorama::new(img.clone()).unwrap().view_unfiltered(&up, yaw);
            let b = Panorama::new(img.flipped_vertical()).unwrap().view_unfiltered(&down, yaw).flipped_vertical();
            prop_assert!(max_abs_diff(&a, &b) <= 1);
        }

        /// Views never panic, whatever the (finite or not) yaw.
        #[test]
        fn any_yaw_is_fine(yaw in proptest::num::f64::ANY) {
            let p = Panorama::new(random_image(16, 8, 1)).unwrap();
            let t = RayTable::new(&ViewSpec::level(90.0, 5)).unwrap();
            let v = p.view_unfiltered(&t, yaw);
            prop_assert_eq!(v.width(), 5);
        }
    }

    #[test]
    fn continuity_across_the_seam() {
        // A smooth image that is periodic in longitude: a view looking at the seam (yaw 180) has no
        // jump between adjacent columns.
        let (w, h) = (360, 180);
        let img = RgbImage::from_fn(w, h, |x, y| {
            let lon = (x as f64 + 0.5) / w as f64 * 2.0 * PI;
            let v = 128.0 + 100.0 * lon.cos() + 20.0 * (y as f64 / h as f64);
            [v as u8, (255.0 - v) as u8, 60]
        })
        .unwrap();
        let p = Panorama::new(img).unwrap();
        let t = RayTable::new(&ViewSpec::level(90.0, 101)).unwrap();
        let v = p.view_unfiltered(&t, 180.0);
        let mut worst = 0;
        for y in 0..101 {
            for x in 0..100 {
                let a = v.get(x, y).unwrap()[0] as i32;
                let b = v.get(x + 1, y).unwrap()[0] as i32;
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst <= 2, "jump of {worst} grey levels");
    }

    #[test]
    fn prefilter_removes_aliasing_of_fine_stripes() {
        // Vertical stripes 1 px wide (period 2 px) at 5760x2880, as fine as the source allows: the
        // true local mean is 127.5 everywhere. Sampled straight from the source a 101 px, 90° view
        // takes one sample every ~18 source px and shows a spurious high-contrast pattern.
        let img = crate::pano::testscene::stripes(2880, 2, [255; 3], [0; 3]).unwrap();
        let mut p = Panorama::new(img).unwrap();
        let t = RayTable::new(&ViewSpec::level(90.0, 101)).unwrap();
        let std_of = |v: &RgbImage| {
            let n = v.data().len() as f64;
            let m = v.data().iter().map(|&x| f64::from(x)).sum::<f64>() / n;
            (v.data()
                .iter()
                .map(|&x| (f64::from(x) - m).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        };
        let raw = p.view_unfiltered(&t, 0.0);
        let aa = p.view(&t, 0.0);
        let (s_raw, s_aa) = (std_of(&raw), std_of(&aa));
        let mean_aa = aa.mean_rgb()[0];
        assert!(
            s_raw > 40.0,
            "expected aliasing without prefilter, std {s_raw}"
        );
        assert!(s_aa < 3.0, "prefiltered view should be flat, std {s_aa}");
        assert!((mean_aa - 127.5).abs() < 2.0, "mean {mean_aa}");
    }
}
