//! Area (box) resampling: the pyramid's 2x2 average and a general fractional area resize.

use super::{PanoError, RgbImage};

/// Halves both sides by averaging 2x2 blocks (rounded). An odd last column or row is dropped.
pub fn downscale2(src: &RgbImage) -> RgbImage {
    let (w, h) = (src.width() / 2, src.height() / 2);
    let sw = src.width();
    let s = src.data();
    let mut out = vec![0u8; 3 * w * h];
    for y in 0..h {
        let r0 = &s[3 * (2 * y) * sw..3 * (2 * y + 1) * sw];
        let r1 = &s[3 * (2 * y + 1) * sw..3 * (2 * y + 2) * sw];
        let dst = &mut out[3 * y * w..3 * (y + 1) * w];
        // Exact chunks: no index arithmetic or bounds checks in the loop.
        for ((a, b), d) in r0
            .chunks_exact(6)
            .zip(r1.chunks_exact(6))
            .zip(dst.chunks_exact_mut(3))
        {
            for c in 0..3 {
                let sum =
                    u16::from(a[c]) + u16::from(a[c + 3]) + u16::from(b[c]) + u16::from(b[c + 3]);
                d[c] = ((sum + 2) >> 2) as u8;
            }
        }
    }
    // Sizes come from a valid image and only shrink, so this cannot fail.
    RgbImage::from_raw(w, h, out).unwrap_or_default()
}

/// For each destination index, the source indices it covers and their weights (summing to 1).
fn box_weights(n_src: usize, n_dst: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = n_src as f64 / n_dst as f64;
    (0..n_dst)
        .map(|i| {
            let x0 = i as f64 * scale;
            let x1 = ((i + 1) as f64 * scale).min(n_src as f64);
            let mut v = Vec::new();
            let mut s = x0.floor() as usize;
            while (s as f64) < x1 && s < n_src {
                let overlap = (x1.min(s as f64 + 1.0) - x0.max(s as f64)).max(0.0);
                if overlap > 0.0 {
                    v.push((s, (overlap / (x1 - x0)) as f32));
                }
                s += 1;
            }
            if v.is_empty() {
                v.push(((x0 as usize).min(n_src - 1), 1.0));
            }
            v
        })
        .collect()
}

/// Resizes with an area (box) filter: each output pixel is the exact area-weighted mean of the source
/// pixels it covers. Meant for downscaling (e.g. the paper's 600x600 -> 101x101); upscaling degrades to
/// nearest-neighbour.
pub fn area_resize(src: &RgbImage, width: usize, height: usize) -> Result<RgbImage, PanoError> {
    if src.is_empty() {
        return Err(PanoError::Empty {
            width: src.width(),
            height: src.height(),
        });
    }
    if width == 0 || height == 0 {
        return Err(PanoError::BadViewSize { width, height });
    }
    let mut out = RgbImage::new(width, height)?;
    if width == src.width() && height == src.height() {
        return Ok(src.clone());
    }
    let wx = box_weights(src.width(), width);
    let wy = box_weights(src.height(), height);
    let sw = src.width();
    let s = src.data();
    // Horizontal pass into f32 rows, then vertical.
    let mut tmp = vec![0f32; 3 * width * src.height()];
    for y in 0..src.height() {
        let row = &s[3 * y * sw..3 * (y + 1) * sw];
        let dst = &mut tmp[3 * y * width..3 * (y + 1) * width];
        for (x, ws) in wx.iter().enumerate() {
            let mut acc = [0f32; 3];
            for &(sx, wgt) in ws {
                for c in 0..3 {
                    acc[c] += wgt * f32::from(row[3 * sx + c]);
                }
            }
            dst[3 * x..3 * x + 3].copy_from_slice(&acc);
        }
    }
    let o = out.data_mut();
    for (y, ws) in wy.iter().enumerate() {
        for x in 0..width {
            let mut acc = [0f32; 3];
            for &(sy, wgt) in ws {
                let t = &tmp[3 * (sy * width + x)..3 * (sy * width + x) + 3];
                for c in 0..3 {
                    acc[c] += wgt * t[c];
                }
            }
            for c in 0..3 {
                o[3 * (y * width + x) + c] = (acc[c] + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_resize_preserves_mean_of_checkerboard() {
        let img = RgbImage::from_fn(
            600,
            600,
            |x, y| if (x + y) % 2 == 0 { [255; 3] } else { [0; 3] },
        )
        .unwrap();
        let small = area_resize(&img, 101, 101).unwrap();
        for px in small.data() {
            assert!((i32::from(*px) - 128).abs() <= 3, "{px}");
        }
    }

    #[test]
    fn downscale2_averages_blocks() {
        let img = RgbImage::from_fn(4, 2, |x, _| [(x * 10) as u8, 0, 255]).unwrap();
        let d = downscale2(&img);
        assert_eq!((d.width(), d.height()), (2, 1));
        assert_eq!(d.get(0, 0), Some([5, 0, 255]));
        assert_eq!(d.get(1, 0), Some([25, 0, 255]));
    }

    #[test]
    fn area_resize_rejects_empty() {
        let img = RgbImage::new(0, 0).unwrap();
        assert!(area_resize(&img, 10, 10).is_err());
        let img = RgbImage::new(4, 4).unwrap();
        assert!(area_resize(&img, 0, 10).is_err());
    }
}
