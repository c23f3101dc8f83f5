//! A minimal owned RGB8 image (row-major, 3 bytes per pixel, no padding).

use super::{PanoError, MAX_SIDE};

/// Owned 8-bit RGB image, row-major, `data.len() == 3·width·height`.
#[derive(Clone, PartialEq, Eq, Default)]
pub struct RgbImage {
    w: usize,
    h: usize,
    data: Vec<u8>,
}

impl std::fmt::Debug for RgbImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RgbImage({}x{})", self.w, self.h)
    }
}

fn byte_len(w: usize, h: usize) -> Result<usize, PanoError> {
    if w > MAX_SIDE || h > MAX_SIDE {
        return Err(PanoError::TooLarge {
            width: w,
            height: h,
        });
    }
    w.checked_mul(h)
        .and_then(|n| n.checked_mul(3))
        .ok_or(PanoError::TooLarge {
            width: w,
            height: h,
        })
}

impl RgbImage {
    /// A black image. Sides may be zero (an empty image), but not above [`MAX_SIDE`].
    pub fn new(width: usize, height: usize) -> Result<Self, PanoError> {
        let n = byte_len(width, height)?;
        Ok(Self {
            w: width,
            h: height,
            data: vec![0; n],
        })
    }

    /// An image filled with one colour.
    pub fn filled(width: usize, height: usize, rgb: [u8; 3]) -> Result<Self, PanoError> {
        let mut img = Self::new(width, height)?;
        for px in img.data.chunks_exact_mut(3) {
            px.copy_from_slice(&rgb);
        }
        Ok(img)
    }

    /// Wraps a row-major RGB buffer; its length must be `3·width·height`.
    pub fn from_raw(width: usize, height: usize, data: Vec<u8>) -> Result<Self, PanoError> {
        let expected = byte_len(width, height)?;
        if data.len() != expected {
            return Err(PanoError::BufferSize {
                width,
                height,
                expected,
                got: data.len(),
            });
        }
        Ok(Self {
            w: width,
            h: height,
            data,
        })
    }

    /// Builds an image from a per-pixel function `f(x, y)`.
    pub fn from_fn(
        width: usize,
        height: usize,
        mut f: impl FnMut(usize, usize) -> [u8; 3],
    ) -> Result<Self, PanoError> {
        let mut img = Self::new(width, height)?;
        for y in 0..height {
            for x in 0..width {
                let o = 3 * (y * width + x);
                img.data[o..o + 3].copy_from_slice(&f(x, y));
            }
        }
        Ok(img)
    }

    pub fn width(&self) -> usize {
        self.w
    }

    pub fn height(&self) -> usize {
        self.h
    }

    /// True when the image has no pixels.
    pub fn is_empty(&self) -> bool {
        self.w == 0 || self.h == 0
    }

    /// Row-major RGB bytes.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    pub fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    pub fn into_raw(self) -> Vec<u8> {
        self.data
    }

    /// Pixel at `(x, y)`, or `None` outside the image.
    pub fn get(&self, x: usize, y: usize) -> Option<[u8; 3]> {
        if x >= self.w || y >= self.h {
            return None;
        }
        let o = 3 * (y * self.w + x);
        Some([self.data[o], self.data[o + 1], self.data[o + 2]])
    }

    /// Sets pixel `(x, y)`; ignored outside the image.
    pub fn put(&mut self, x: usize, y: usize, rgb: [u8; 3]) {
        if x < self.w && y < self.h {
            let o = 3 * (y * self.w + x);
            self.data[o..o + 3].copy_from_slice(&rgb);
        }
    }

    /// Mirror left <-> right in place.
    pub fn flip_horizontal(&mut self) {
        let w = self.w;
        if w == 0 {
            return;
        }
        for row in self.data.chunks_exact_mut(3 * w) {
            for x in 0..w / 2 {
                let (a, b) = (3 * x, 3 * (w - 1 - x));
                for c in 0..3 {
                    row.swap(a + c, b + c);
                }
            }
        }
    }

    /// Mirror top <-> bottom, returning a new image.
    pub fn flipped_vertical(&self) -> Self {
        let stride = 3 * self.w;
        let mut data = Vec::with_capacity(self.data.len());
        if stride > 0 {
            for row in self.data.chunks_exact(stride).rev() {
                data.extend_from_slice(row);
            }
        }
        Self {
            w: self.w,
            h: self.h,
            data,
        }
    }

    /// Rolls columns left by `k` (column `x` of the result is column `(x + k) mod W` of `self`).
    pub fn rolled_left(&self, k: usize) -> Self {
        let mut out = self.clone();
        if self.w == 0 {
            return out;
        }
        let stride = 3 * self.w;
        let shift = 3 * (k % self.w);
        for (dst, src) in out
            .data
            .chunks_exact_mut(stride)
            .zip(self.data.chunks_exact(stride))
        {
            dst[..stride - shift].copy_from_slice(&src[shift..]);
            dst[stride - shift..].copy_from_slice(&src[..shift]);
        }
        out
    }

    /// Mean of each channel (0 for an empty image).
    pub fn mean_rgb(&self) -> [f64; 3] {
        let mut s = [0f64; 3];
        for px in self.data.chunks_exact(3) {
            for c in 0..3 {
                s[c] += f64::from(px[c]);
            }
        }
        let n = (self.w * self.h).max(1) as f64;
        [s[0] / n, s[1] / n, s[2] / n]
    }
}
