//! Augmentations applied after projection: the paper's affine ones (translation ±10 %, rotation ±15°,
//! scaling ±10 %) and optional photometric ones (brightness, contrast, glare).
//!
//! Note: an image-space translation by 10 % of a 90° view shifts the content by about 9° of apparent
//! heading, which the paper leaves out of the label; keep it in mind as label noise of that size, or
//! set `translate_frac` to 0.

use rand::Rng;

use crate::pano::RgbImage;

/// Geometric augmentation ranges (each sampled uniformly in ±range).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Augment {
    pub enabled: bool,
    /// Translation as a fraction of the image side (0.1 = ±10 %).
    pub translate_frac: f64,
    /// Rotation about the image centre in degrees.
    pub rotate_deg: f64,
    /// Scale change as a fraction (0.1 = ×[0.9, 1.1]).
    pub scale_frac: f64,
}

impl Default for Augment {
    /// The paper's values.
    fn default() -> Self {
        Self {
            enabled: true,
            translate_frac: 0.1,
            rotate_deg: 15.0,
            scale_frac: 0.1,
        }
    }
}

impl Augment {
    pub fn off() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }
}

/// Photometric augmentation (off by default; the paper names glare as a failure mode).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Photometric {
    pub enabled: bool,
    /// Additive brightness change, fraction of full scale (±).
    pub brightness: f64,
    /// Contrast factor change around the image mean (×[1-c, 1+c]).
    pub contrast: f64,
    /// Probability of a glare blob (a bright radial highlight at a random position).
    pub glare_prob: f64,
    /// Peak glare strength, fraction of full scale.
    pub glare_strength: f64,
}

impl Default for Photometric {
    fn default() -> Self {
        Self {
            enabled: false,
            brightness: 0.15,
            contrast: 0.2,
            glare_prob: 0.2,
            glare_strength: 0.8,
        }
    }
}

/// The affine parameters actually applied to a sample.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct AffineParams {
    /// Translation in pixels (+x right, +y down).
    pub tx: f64,
    pub ty: f64,
    /// Rotation in degrees, counter-clockwise on screen.
    pub rot_deg: f64,
    pub scale: f64,
}

impl AffineParams {
    pub fn identity() -> Self {
        Self {
            tx: 0.0,
            ty: 0.0,
            rot_deg: 0.0,
            scale: 1.0,
        }
    }
}

fn sym<R: Rng>(rng: &mut R, r: f64) -> f64 {
    if r > 0.0 && r.is_finite() {
        rng.gen_range(-r..=r)
    } else {
        0.0
    }
}

/// Draws affine parameters for an image of side `size` (identity when disabled).
pub fn sample_affine<R: Rng>(aug: &Augment, size: usize, rng: &mut R) -> AffineParams {
    if !aug.enabled {
        return AffineParams::identity();
    }
    let s = size as f64;
    AffineParams {
        tx: sym(rng, aug.translate_frac) * s,
        ty: sym(rng, aug.translate_frac) * s,
        rot_deg: sym(rng, aug.rotate_deg),
        scale: 1.0 + sym(rng, aug.scale_frac),
    }
}

/// Applies `p` about the image centre (bilinear, edge pixels replicated outside the image).
pub fn apply_affine(img: &RgbImage, p: &AffineParams) -> RgbImage {
    if *p == AffineParams::identity() || img.is_empty() {
        return img.clone();
    }
    let (w, h) = (img.width(), img.height());
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    // Screen rotation counter-clockwise by a: in image coordinates (y down) that is
    // (x, y) -> (x cos a + y sin a, -x sin a + y cos a). Inverse map for sampling.
    let (sa, ca) = p.rot_deg.to_radians().sin_cos();
    let inv_s = 1.0 / if p.scale.abs() > 1e-6 { p.scale } else { 1.0 };
    let src = img.data();
    let mut out = img.clone();
    let o = out.data_mut();
    for y in 0..h {
        for x in 0..w {
            let dx = (x as f64 - cx - p.tx) * inv_s;
            let dy = (y as f64 - cy - p.ty) * inv_s;
            let sx = (dx * ca - dy * sa + cx).clamp(0.0, w as f64 - 1.0);
            let sy = (dx * sa + dy * ca + cy).clamp(0.0, h as f64 - 1.0);
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
            for c in 0..3 {
                let v = |xx: usize, yy: usize| f64::from(src[3 * (yy * w + xx) + c]);
                let top = v(x0, y0) * (1.0 - fx) + v(x1, y0) * fx;
                let bot = v(x0, y1) * (1.0 - fx) + v(x1, y1) * fx;
                o[3 * (y * w + x) + c] =
                    (top * (1.0 - fy) + bot * fy + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// Applies random photometric changes in place (nothing when disabled).
pub fn apply_photometric<R: Rng>(img: &mut RgbImage, ph: &Photometric, rng: &mut R) {
    if !ph.enabled || img.is_empty() {
        return;
    }
    let b = sym(rng, ph.brightness) * 255.0;
    let k = 1.0 + sym(rng, ph.contrast);
    let mean = img.mean_rgb();
    let m = (mean[0] + mean[1] + mean[2]) / 3.0;
    let glare = if ph.glare_prob > 0.0 && rng.gen_bool(ph.glare_prob.clamp(0.0, 1.0)) {
        let (w, h) = (img.width() as f64, img.height() as f64);
        Some((
            rng.gen_range(0.0..w),
            rng.gen_range(0.0..h),
            rng.gen_range(0.1..0.4) * w,
            rng.gen_range(0.3..=1.0) * ph.glare_strength.max(0.0) * 255.0,
        ))
    } else {
        None
    };
    let w = img.width();
    for (i, px) in img.data_mut().chunks_exact_mut(3).enumerate() {
        let add = match glare {
            Some((gx, gy, r, s)) => {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let d2 = ((x - gx).powi(2) + (y - gy).powi(2)) / (r * r);
                s * (-d2).exp()
            }
            None => 0.0,
        };
        for v in px.iter_mut() {
            let nv = (f64::from(*v) - m) * k + m + b + add;
            *v = nv.round().clamp(0.0, 255.0) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn identity_is_exact_and_translation_moves_content() {
        let img = RgbImage::from_fn(21, 21, |x, y| [(x * 10) as u8, (y * 10) as u8, 0]).unwrap();
        assert_eq!(apply_affine(&img, &AffineParams::identity()), img);
        let p = AffineParams {
            tx: 2.0,
            ..AffineParams::identity()
        };
        let t = apply_affine(&img, &p);
        assert_eq!(t.get(12, 5), img.get(10, 5));
    }

    #[test]
    fn ranges_are_respected() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let p = sample_affine(&Augment::default(), 101, &mut rng);
            assert!(p.tx.abs() <= 10.1 && p.ty.abs() <= 10.1);
            assert!(p.rot_deg.abs() <= 15.0 && (p.scale - 1.0).abs() <= 0.1);
        }
    }

    #[test]
    fn photometric_changes_pixels_only_when_enabled() {
        let img = RgbImage::filled(16, 16, [100, 100, 100]).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut a = img.clone();
        apply_photometric(&mut a, &Photometric::default(), &mut rng);
        assert_eq!(a, img);
        let mut b = img.clone();
        let ph = Photometric {
            enabled: true,
            glare_prob: 1.0,
            ..Photometric::default()
        };
        apply_photometric(&mut b, &ph, &mut rng);
        assert_ne!(b, img);
    }
}
