//! Equirectangular (360°) -> rectilinear planar views: geometry and resampling only.
//!
//! This module is pure: it takes pixels and angles and returns pixels. It imports nothing else of the
//! project, does no I/O and reads no clock.
//!
//! # Conventions
//!
//! * **Equirect pixels.** Pixel `(i, j)` (column, row) of a `W x H` equirect image (`W = 2H`) has its
//!   centre at longitude `lon = ((i + 0.5)/W - 0.5)·2π` and latitude `lat = (0.5 - (j + 0.5)/H)·π`.
//!   Longitude 0 is the centre of the image (the drone's heading after the yaw alignment); longitude
//!   grows to the right of the image, i.e. clockwise seen from above; latitude grows upwards.
//! * **View camera.** Output pixel `(x, y)` of a `w x h` view looks along
//!   `c = (x - (w-1)/2, -(y - (h-1)/2), f)` (x right, y up, z forward), rotated as
//!   `d = R_y(yaw)·R_x(pitch)·R_z(roll)·c`. `+yaw` turns right (clockwise from above), `+pitch` looks
//!   up, `+roll` turns the camera clockwise about its forward axis as seen from behind it (its right
//!   side goes down, so the scene appears rotated counter-clockwise in the view).
//!   Then `lon = atan2(d_x, d_z)`, `lat = atan2(d_y, hypot(d_x, d_z))`,
//!   `u = (lon/2π + 0.5)·W - 0.5`, `v = (0.5 - lat/π)·H - 0.5` (continuous pixel coordinates).
//! * **Focal length.** `f = (w/2)/tan(FOV/2)` ([`FocalConvention::PixelEdges`], default: the outer
//!   *edges* of the edge pixels lie at ±FOV/2). py360convert uses `f = ((w-1)/2)/tan(FOV/2)` (the edge
//!   pixel *centres* at ±FOV/2), about 1 % shorter at `w = 101`;
//!   [`FocalConvention::EdgeCentres`] reproduces it for comparisons. Pixels are square, so the
//!   vertical FOV follows from `h` and `f`.
//! * **Sampling.** Bilinear; columns wrap around modulo `W` (the seam at ±180° is continuous), rows
//!   are clamped at the poles.
//! * **Yaw is a longitude offset.** Because yaw is the outermost rotation, a [`RayTable`]
//!   (precomputed per FOV, size, pitch, roll) serves every yaw: a view costs one gather.
//! * **Anti-aliasing.** A 101 px, 90° view of a 5760 px wide frame takes one sample every ~18 source
//!   pixels and aliases. [`Panorama`] keeps a pyramid of 2x2 area-averaged copies of the frame, built
//!   lazily once per frame, and samples each view from the level where one output pixel at the view
//!   centre spans between 1 and 2 source pixels (see [`Panorama::level_for`]).
//!
//! The paper's "horizontal band" is the set of level views (pitch 0, roll 0) at any yaw; see
//! [`ViewSpec::band_half_height_deg`].

mod image;
mod resample;
pub mod testscene;
mod view;

pub use image::RgbImage;
pub use resample::{area_resize, downscale2};
pub use view::{FocalConvention, Panorama, RayTable, ViewSpec};

/// Largest accepted image or view side in pixels (guards against absurd allocations from user input).
pub const MAX_SIDE: usize = 1 << 16;

/// Errors of the 360° geometry (all caused by bad inputs; nothing here panics on user data).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PanoError {
    /// The image has no pixels.
    #[error("empty image ({width}x{height})")]
    Empty { width: usize, height: usize },
    /// An equirectangular image must be exactly twice as wide as it is high.
    #[error("equirectangular image must be 2:1 (width = 2 x height), got {width}x{height}")]
    NotTwoToOne { width: usize, height: usize },
    /// The RGB buffer does not match the stated size.
    #[error("pixel buffer has {got} bytes, expected {expected} for {width}x{height} RGB")]
    BufferSize {
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },
    /// An image or view side exceeds [`MAX_SIDE`].
    #[error("image or view too large: {width}x{height} (max side {MAX_SIDE})")]
    TooLarge { width: usize, height: usize },
    /// The horizontal field of view must lie in (0°, 180°).
    #[error("horizontal field of view must be in (0, 180) degrees, got {0}")]
    BadFov(f64),
    /// A view needs at least one pixel (two columns with `EdgeCentres`).
    #[error("bad view size {width}x{height}")]
    BadViewSize { width: usize, height: usize },
    /// An angle or parameter is NaN or infinite.
    #[error("{name} must be finite, got {value}")]
    NonFinite { name: &'static str, value: f64 },
}
