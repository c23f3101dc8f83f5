//! Camera frame -> network input. Pure functions, no I/O.
//!
//! Geometry: a [`Crop`] picks a square region of the frame, in source pixels, that may extend
//! past the frame's edges (it is then padded with mid-grey, 0.0 after normalisation); the region
//! is area-resampled (box filter with fractional coverage) to 101x101, then normalised and laid
//! out NCHW, RGB.

use serde::{Deserialize, Serialize};

use super::contract::Normalisation;
use super::{ModelError, INPUT_CHANNELS, INPUT_SIDE};

/// Raw pixel value of the padding outside the frame: mid-grey, 0.0 once normalised to [-1, 1].
pub const PAD_VALUE: f32 = 127.5;

/// How a frame is cut to the square the network sees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Crop {
    /// The largest centred square (720x720 of a 960x720 frame). Simple, uses only real pixels,
    /// but on a 70° Tello camera the square spans ~55° where the network was trained on 90°:
    /// everything looks ~1.8x larger and off-centre openings look ~1.8x further off-centre, so
    /// the yaw commands come out larger (and saturate earlier) than the geometry warrants.
    #[default]
    CentreSquare,
    /// The square that a `view_fov_deg` view centred on the optical axis would cover, given the
    /// camera's horizontal FOV (pinhole model). Angles then map to the same pixels as in
    /// training. A camera narrower than the view (Tello ~70° < 90°) cannot fill it: the frame
    /// becomes a centred ~71x53 patch of the 101x101 input with mid-grey around it.
    MatchFov {
        /// The camera's horizontal FOV in degrees.
        camera_hfov_deg: f64,
        /// The training views' horizontal FOV in degrees (the contract's `view_fov_deg`).
        view_fov_deg: f64,
    },
}

/// A square region of the source frame in pixel coordinates (edges, not centres). It may lie
/// partly outside the frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CropRect {
    /// Left edge.
    pub x: f64,
    /// Top edge.
    pub y: f64,
    /// Side length.
    pub side: f64,
}

impl Crop {
    /// The FOV-matching crop for a camera of `camera_hfov_deg` and 90° training views.
    pub fn match_fov(camera_hfov_deg: f64) -> Self {
        Self::MatchFov {
            camera_hfov_deg,
            view_fov_deg: super::contract::PAPER_VIEW_FOV_DEG,
        }
    }

    /// The region of a `width` x `height` frame this crop takes.
    pub fn rect(&self, width: usize, height: usize) -> Result<CropRect, ModelError> {
        if width == 0 || height == 0 {
            return Err(ModelError::BadInput(format!(
                "empty frame {width}x{height}"
            )));
        }
        let (w, h) = (width as f64, height as f64);
        match *self {
            Crop::CentreSquare => {
                let side = w.min(h);
                Ok(CropRect {
                    x: (w - side) / 2.0,
                    y: (h - side) / 2.0,
                    side,
                })
            }
            Crop::MatchFov {
                camera_hfov_deg: cam,
                view_fov_deg: view,
            } => {
                let ok = |a: f64| a.is_finite() && a > 0.0 && a < 180.0;
                if !ok(cam) || !ok(view) {
                    return Err(ModelError::BadInput(format!(
                        "FOVs must lie in (0, 180) degrees, got camera {cam}, view {view}"
                    )));
                }
                // Pinhole: focal length in pixels from the camera's horizontal FOV; the view's
                // half-width at that focal length.
                let f = (w / 2.0) / (cam.to_radians() / 2.0).tan();
                let side = 2.0 * f * (view.to_radians() / 2.0).tan();
                Ok(CropRect {
                    x: (w - side) / 2.0,
                    y: (h - side) / 2.0,
                    side,
                })
            }
        }
    }
}

/// A 1x3xHxW NCHW f32 tensor, ready for the network (101x101 unless made for another
/// input geometry).
#[derive(Debug, Clone, PartialEq)]
pub struct InputTensor {
    data: Vec<f32>,
    width: usize,
    height: usize,
}

impl InputTensor {
    /// Wraps a buffer of exactly [`INPUT_LEN`](super::INPUT_LEN) values (NCHW, RGB, normalised, 101x101).
    pub fn from_vec(data: Vec<f32>) -> Result<Self, ModelError> {
        Self::from_vec_sized(data, INPUT_SIDE, INPUT_SIDE)
    }

    /// Wraps a buffer of `3 * width * height` values (NCHW, RGB, normalised).
    pub fn from_vec_sized(data: Vec<f32>, width: usize, height: usize) -> Result<Self, ModelError> {
        let want = INPUT_CHANNELS * width * height;
        if data.len() != want || want == 0 {
            return Err(ModelError::BadInput(format!(
                "input tensor needs {want} values (1x3x{height}x{width}), got {}",
                data.len()
            )));
        }
        Ok(Self {
            data,
            width,
            height,
        })
    }

    /// The values, NCHW.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// Width and height.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The value at channel `c`, row `y`, column `x`.
    pub fn at(&self, c: usize, y: usize, x: usize) -> Option<f32> {
        if c >= INPUT_CHANNELS || y >= self.height || x >= self.width {
            return None;
        }
        self.data
            .get((c * self.height + y) * self.width + x)
            .copied()
    }

    /// Gives the buffer back.
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }
}

fn check_rgb(rgb: &[u8], width: usize, height: usize) -> Result<(), ModelError> {
    let want = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(3))
        .ok_or_else(|| ModelError::BadInput(format!("frame {width}x{height} is too large")))?;
    if width == 0 || height == 0 || rgb.len() != want {
        return Err(ModelError::BadInput(format!(
            "RGB frame {width}x{height} needs {want} bytes, got {}",
            rgb.len()
        )));
    }
    Ok(())
}

/// Takes a buffer that is already 101x101 RGB24 (the video decoder's swscale output) to the
/// tensor: no resampling, only normalisation and the HWC -> CHW transpose.
pub fn resized_to_tensor(rgb: &[u8], norm: Normalisation) -> Result<InputTensor, ModelError> {
    rgb_to_tensor(rgb, INPUT_SIDE, INPUT_SIDE, norm)
}

/// [`resized_to_tensor`] for a `width` x `height` picture that already has the model's size.
pub fn rgb_to_tensor(
    rgb: &[u8],
    width: usize,
    height: usize,
    norm: Normalisation,
) -> Result<InputTensor, ModelError> {
    check_rgb(rgb, width, height)?;
    let plane = width * height;
    let mut data = vec![0.0f32; INPUT_CHANNELS * plane];
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        for (c, &v) in px.iter().enumerate() {
            data[c * plane + i] = norm.apply(f32::from(v));
        }
    }
    InputTensor::from_vec_sized(data, width, height)
}

/// A picture of geometry `g` as the network's input values: `g.frames()` RGB24 pictures of
/// `width` x `height` stacked as rows (the current one on top, as view sets and rendered
/// inputs hold them) -> NCHW with 3 channels per picture, the current picture's first.
pub fn stack_to_values(
    rgb: &[u8],
    g: &super::arch::InputGeometry,
    norm: Normalisation,
) -> Result<Vec<f32>, ModelError> {
    let plane = g.width * g.height;
    if plane == 0 || rgb.len() != g.rgb_len() {
        return Err(ModelError::BadInput(format!(
            "an input of {} needs {} RGB bytes, got {}",
            g.describe(),
            g.rgb_len(),
            rgb.len()
        )));
    }
    let mut data = vec![0.0f32; g.input_len()];
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        let (f, j) = (i / plane, i % plane);
        for (c, &v) in px.iter().enumerate() {
            data[(f * 3 + c) * plane + j] = norm.apply(f32::from(v));
        }
    }
    Ok(data)
}

/// For each output index along one axis: the source indices it covers and their weights
/// (fractions of the output pixel's box, summing to 1). An index of `None` lies outside the
/// frame and samples the padding.
fn box_weights(
    start: f64,
    side: f64,
    src_len: usize,
    out_len: usize,
) -> Vec<Vec<(Option<usize>, f32)>> {
    let scale = side / out_len as f64;
    (0..out_len)
        .map(|o| {
            let a = start + o as f64 * scale;
            let b = a + scale;
            let mut taps = Vec::new();
            let mut i = a.floor();
            while i < b {
                let lo = a.max(i);
                let hi = b.min(i + 1.0);
                let w = ((hi - lo) / scale) as f32;
                if w > 0.0 {
                    let idx = if i >= 0.0 && (i as usize) < src_len {
                        Some(i as usize)
                    } else {
                        None
                    };
                    taps.push((idx, w));
                }
                i += 1.0;
            }
            taps
        })
        .collect()
}

/// Any-size RGB24 frame (row-major, `width * height * 3` bytes) -> network input: crop, area
/// resize to 101x101, normalise, NCHW.
pub fn frame_to_tensor(
    rgb: &[u8],
    width: usize,
    height: usize,
    crop: Crop,
    norm: Normalisation,
) -> Result<InputTensor, ModelError> {
    check_rgb(rgb, width, height)?;
    let rect = crop.rect(width, height)?;
    if !(rect.side.is_finite() && rect.side > 0.0 && rect.side < 1e7) {
        return Err(ModelError::BadInput(format!(
            "crop side {} is not usable",
            rect.side
        )));
    }
    let region = [rect.x, rect.y, rect.side, rect.side];
    area_to_tensor(rgb, width, height, region, (INPUT_SIDE, INPUT_SIDE), norm)
}

/// Any-size RGB24 frame -> the input of a model of geometry `g`: the region its crop names
/// (the whole frame, or the centre square), area-resized to its width x height, normalised.
/// A picture of exactly the model's size is used as it is.
pub fn frame_to_input(
    rgb: &[u8],
    width: usize,
    height: usize,
    g: &super::arch::InputGeometry,
    norm: Normalisation,
) -> Result<InputTensor, ModelError> {
    check_rgb(rgb, width, height)?;
    if (width, height) == (g.width, g.height) {
        return rgb_to_tensor(rgb, width, height, norm);
    }
    let (x, y, w, h) = g.camera_region(width as u32, height as u32);
    let region = [f64::from(x), f64::from(y), f64::from(w), f64::from(h)];
    area_to_tensor(rgb, width, height, region, (g.width, g.height), norm)
}

/// Area resize of `region` (`[x, y, w, h]`, may extend past the frame: padded mid-grey) of a
/// `width` x `height` RGB24 frame to `out_w` x `out_h`, normalised, NCHW.
fn area_to_tensor(
    rgb: &[u8],
    width: usize,
    height: usize,
    region: [f64; 4],
    (out_w, out_h): (usize, usize),
    norm: Normalisation,
) -> Result<InputTensor, ModelError> {
    let [rx, ry, rw, rh] = region;
    let xs = box_weights(rx, rw, width, out_w);
    let ys = box_weights(ry, rh, height, out_h);
    // The source rows the crop touches, horizontally resampled first: [row][x][c].
    let row_lo = ys.iter().flatten().filter_map(|t| t.0).min().unwrap_or(0);
    let row_hi = ys
        .iter()
        .flatten()
        .filter_map(|t| t.0)
        .max()
        .map_or(0, |r| r + 1);
    let mut rows = vec![0.0f32; (row_hi.saturating_sub(row_lo)) * out_w * 3];
    for r in row_lo..row_hi {
        let src = &rgb[r * width * 3..(r + 1) * width * 3];
        let dst = &mut rows[(r - row_lo) * out_w * 3..(r - row_lo + 1) * out_w * 3];
        for (ox, taps) in xs.iter().enumerate() {
            let mut acc = [0.0f32; 3];
            for &(ix, w) in taps {
                match ix {
                    Some(ix) => {
                        for (c, a) in acc.iter_mut().enumerate() {
                            *a += w * f32::from(src[ix * 3 + c]);
                        }
                    }
                    None => acc.iter_mut().for_each(|a| *a += w * PAD_VALUE),
                }
            }
            dst[ox * 3..ox * 3 + 3].copy_from_slice(&acc);
        }
    }
    let plane = out_w * out_h;
    let mut data = vec![0.0f32; INPUT_CHANNELS * plane];
    for (oy, taps) in ys.iter().enumerate() {
        for ox in 0..out_w {
            let mut acc = [0.0f32; 3];
            for &(iy, w) in taps {
                match iy {
                    Some(iy) => {
                        let base = ((iy - row_lo) * out_w + ox) * 3;
                        for (c, a) in acc.iter_mut().enumerate() {
                            *a += w * rows[base + c];
                        }
                    }
                    None => acc.iter_mut().for_each(|a| *a += w * PAD_VALUE),
                }
            }
            for (c, a) in acc.iter().enumerate() {
                data[c * plane + oy * out_w + ox] = norm.apply(*a);
            }
        }
    }
    InputTensor::from_vec_sized(data, out_w, out_h)
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: Normalisation = Normalisation::PAPER;

    fn solid(w: usize, h: usize, px: [u8; 3]) -> Vec<u8> {
        px.iter().copied().cycle().take(w * h * 3).collect()
    }

    #[test]
    fn normalisation_maps_0_255_to_minus1_1() {
        assert_eq!(N.apply(0.0), -1.0);
        assert_eq!(N.apply(255.0), 1.0);
        assert!((N.apply(127.5)).abs() < 1e-7);
    }

    #[test]
    fn rgb_order_and_nchw_planes() {
        // Pure red frame of any size: plane 0 is +1, planes 1 and 2 are -1.
        let t = frame_to_tensor(
            &solid(960, 720, [255, 0, 0]),
            960,
            720,
            Crop::CentreSquare,
            N,
        )
        .unwrap();
        let s = t.as_slice();
        let plane = 101 * 101;
        assert!(s[..plane].iter().all(|&v| (v - 1.0).abs() < 1e-5));
        assert!(s[plane..].iter().all(|&v| (v + 1.0).abs() < 1e-5));
    }

    #[test]
    fn a_stack_gives_three_channels_per_picture_the_current_first() {
        let g = crate::model::arch::InputGeometry {
            frames: 2,
            frame_gap_s: 1.0,
            ..crate::model::arch::InputGeometry::full_frame(4, 3)
        };
        // The current picture pure red on top, the earlier one pure blue below.
        let rgb = [solid(4, 3, [255, 0, 0]), solid(4, 3, [0, 0, 255])].concat();
        let v = stack_to_values(&rgb, &g, N).unwrap();
        let plane = 12;
        let want = [1.0, -1.0, -1.0, -1.0, -1.0, 1.0];
        for (c, w) in want.iter().enumerate() {
            assert!(
                v[c * plane..(c + 1) * plane]
                    .iter()
                    .all(|x| (x - w).abs() < 1e-5),
                "{c}"
            );
        }
        // One picture alone is the same as the one-picture conversion; a short buffer an error.
        let one = crate::model::arch::InputGeometry { frames: 1, ..g };
        let t = rgb_to_tensor(&rgb[..36], 4, 3, N).unwrap();
        assert_eq!(stack_to_values(&rgb[..36], &one, N).unwrap(), t.as_slice());
        assert!(stack_to_values(&rgb[..36], &g, N).is_err());
    }

    #[test]
    fn identity_size_is_an_exact_transpose() {
        // A 101x101 frame: every pixel encodes its position; the tensor must hold it at
        // [c][y][x] with c = 0 red, 1 green, 2 blue.
        let mut img = vec![0u8; 101 * 101 * 3];
        for y in 0..101 {
            for x in 0..101 {
                let i = (y * 101 + x) * 3;
                img[i] = x as u8;
                img[i + 1] = y as u8;
                img[i + 2] = 200;
            }
        }
        let a = frame_to_tensor(&img, 101, 101, Crop::CentreSquare, N).unwrap();
        let b = resized_to_tensor(&img, N).unwrap();
        assert_eq!(a, b);
        for (y, x) in [(0, 0), (0, 100), (100, 0), (37, 64)] {
            assert_eq!(a.at(0, y, x), Some(N.apply(x as f32)));
            assert_eq!(a.at(1, y, x), Some(N.apply(y as f32)));
            assert_eq!(a.at(2, y, x), Some(N.apply(200.0)));
            // NCHW index by hand.
            assert_eq!(a.as_slice()[101 * 101 + y * 101 + x], N.apply(y as f32));
        }
    }

    #[test]
    fn centre_square_of_960x720_drops_the_side_bands() {
        let (w, h) = (960, 720);
        let mut img = solid(w, h, [0, 0, 255]);
        for y in 0..h {
            for x in (0..120).chain(840..960) {
                img[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&[255, 0, 0]);
            }
        }
        let rect = Crop::CentreSquare.rect(w, h).unwrap();
        assert_eq!(
            rect,
            CropRect {
                x: 120.0,
                y: 0.0,
                side: 720.0
            }
        );
        let t = frame_to_tensor(&img, w, h, Crop::CentreSquare, N).unwrap();
        let plane = 101 * 101;
        assert!(
            t.as_slice()[..plane]
                .iter()
                .all(|&v| (v + 1.0).abs() < 1e-5),
            "red leaked in"
        );
        assert!(t.as_slice()[2 * plane..]
            .iter()
            .all(|&v| (v - 1.0).abs() < 1e-5));
    }

    #[test]
    fn area_resize_averages() {
        // 202x202 checkerboard of 0/255 single pixels -> every output pixel averages 2x2 -> 127.5.
        let mut img = vec![0u8; 202 * 202 * 3];
        for y in 0..202 {
            for x in 0..202 {
                if (x + y) % 2 == 0 {
                    img[(y * 202 + x) * 3..(y * 202 + x) * 3 + 3].copy_from_slice(&[255; 3]);
                }
            }
        }
        let t = frame_to_tensor(&img, 202, 202, Crop::CentreSquare, N).unwrap();
        assert!(t.as_slice().iter().all(|v| v.abs() < 1e-5));
    }

    #[test]
    fn match_fov_pads_a_narrow_camera() {
        let crop = Crop::match_fov(70.0);
        let r = crop.rect(960, 720).unwrap();
        // f = 480 / tan 35° = 685.5; side = 2 f tan 45° = 1371.
        assert!((r.side - 1371.1).abs() < 0.5, "{r:?}");
        let t = frame_to_tensor(&solid(960, 720, [255, 255, 255]), 960, 720, crop, N).unwrap();
        // Corner is padding (0.0), centre is the white frame (1.0).
        assert!(t.at(0, 0, 0).unwrap().abs() < 1e-6);
        assert!((t.at(0, 50, 50).unwrap() - 1.0).abs() < 1e-5);
        // The frame covers 960/1371*101 ≈ 70.7 columns.
        let white_cols = (0..101)
            .filter(|&x| t.at(1, 50, x).unwrap() > 0.999)
            .count();
        assert!((69..=71).contains(&white_cols), "{white_cols}");
        // A 90° camera matches a 90° view: plain centre square.
        let r = Crop::match_fov(90.0).rect(960, 720).unwrap();
        assert!((r.side - 960.0).abs() < 1e-6);
    }

    #[test]
    fn bad_buffers_are_errors_not_panics() {
        assert!(frame_to_tensor(&[0; 10], 960, 720, Crop::CentreSquare, N).is_err());
        assert!(frame_to_tensor(&[], 0, 0, Crop::CentreSquare, N).is_err());
        assert!(frame_to_tensor(&[0; 3], usize::MAX, 2, Crop::CentreSquare, N).is_err());
        assert!(resized_to_tensor(&[0; 100], N).is_err());
        let bad = Crop::MatchFov {
            camera_hfov_deg: f64::NAN,
            view_fov_deg: 90.0,
        };
        assert!(frame_to_tensor(&[0; 12], 2, 2, bad, N).is_err());
        assert!(InputTensor::from_vec(vec![0.0; 5]).is_err());
    }

    proptest::proptest! {
        #[test]
        fn any_frame_gives_values_in_range(w in 1usize..300, h in 1usize..300, seed in 0u8..255,
                                           fov in 20.0f64..170.0) {
            let img: Vec<u8> = (0..w * h * 3).map(|i| (i as u8).wrapping_mul(seed)).collect();
            for crop in [Crop::CentreSquare, Crop::match_fov(fov)] {
                let t = frame_to_tensor(&img, w, h, crop, N).unwrap();
                proptest::prop_assert!(t.as_slice().iter().all(|v| (-1.0001..=1.0001).contains(v)));
            }
        }
    }
}
