//! FFmpeg H.264 decoding on the caller's thread and one-pass conversion to what the model needs.
//!
//! [`H264Decoder`] feeds every access unit as one packet (no parser, so no frame of added
//! delay), with one decoding thread and low-delay flags, and keeps the last decoded YUV picture.
//! [`H264Decoder::convert`] turns that picture into a packed [`Image`] of any size, pixel format
//! and crop ([`Target`]) in a single pass straight from the decoder's YUV, so the model-size
//! input and an occasional full-size preview both come from the same decoded frame: reductions
//! of 4:2:0 pictures to RGB/BGR with [`ScaleAlgorithm::Area`] (the model input) use this crate's
//! exact area filter (`video::area`), everything else one swscale pass (scalers cached per
//! source/target shape). Errors are per access unit and never fatal; they are
//! counted in [`DecodeStats`]. Decode and convert times are measured separately.

use std::time::{Duration, Instant};

use ffmpeg_next as ffmpeg;
use ffmpeg_next::{codec, decoder, format::Pixel, frame, software::scaling, Packet};

use super::area::{AreaPlan, Range};

/// A rectangle in source-frame pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Rect {
    /// Left edge.
    pub x: u32,
    /// Top edge.
    pub y: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

impl Rect {
    /// The largest centred square of a `w`x`h` frame (720x720 at x=120 for 960x720).
    #[must_use]
    pub fn centre_square(w: u32, h: u32) -> Self {
        let side = w.min(h);
        Self {
            x: (w - side) / 2,
            y: (h - side) / 2,
            width: side,
            height: side,
        }
    }
}

/// Packed pixel formats that [`H264Decoder::convert`] can produce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum PixelFormat {
    /// 3 bytes per pixel, R G B.
    Rgb24,
    /// 3 bytes per pixel, B G R.
    Bgr24,
    /// 1 byte per pixel, luma.
    Gray8,
}

impl PixelFormat {
    /// Bytes per pixel.
    #[must_use]
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb24 | PixelFormat::Bgr24 => 3,
            PixelFormat::Gray8 => 1,
        }
    }

    fn ffmpeg(self) -> Pixel {
        match self {
            PixelFormat::Rgb24 => Pixel::RGB24,
            PixelFormat::Bgr24 => Pixel::BGR24,
            PixelFormat::Gray8 => Pixel::GRAY8,
        }
    }
}

/// swscale algorithm used by a decoder's conversions.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
pub enum ScaleAlgorithm {
    /// Fastest (about 60 us for 960x720 → 101x101) but aliases when shrinking a lot.
    FastBilinear,
    /// Bilinear.
    Bilinear,
    /// Area averaging: the right filter for large reductions (default). Reductions of 4:2:0
    /// pictures to RGB/BGR use this crate's exact area filter (`video::area`, about a third of
    /// swscale's time); anything else uses swscale's `SWS_AREA`.
    #[default]
    Area,
    /// swscale's `SWS_AREA` always (for comparison).
    SwsArea,
    /// Nearest neighbour.
    Point,
}

impl ScaleAlgorithm {
    fn flags(self) -> scaling::Flags {
        match self {
            ScaleAlgorithm::FastBilinear => scaling::Flags::FAST_BILINEAR,
            ScaleAlgorithm::Bilinear => scaling::Flags::BILINEAR,
            ScaleAlgorithm::Area | ScaleAlgorithm::SwsArea => scaling::Flags::AREA,
            ScaleAlgorithm::Point => scaling::Flags::POINT,
        }
    }
}

/// What to convert a decoded picture into.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Target {
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
    /// Output pixel format.
    pub format: PixelFormat,
    /// Source region to use (whole frame if `None`). Offsets are rounded down to the chroma grid.
    pub crop: Option<Rect>,
}

impl Target {
    /// Full-size RGB of a `w`x`h` source, no crop.
    #[must_use]
    pub fn full_rgb(w: u32, h: u32) -> Self {
        Self {
            width: w,
            height: h,
            format: PixelFormat::Rgb24,
            crop: None,
        }
    }
}

/// A packed picture (rows of `width * bytes_per_pixel` bytes, no padding).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel format.
    pub format: PixelFormat,
    /// Pixel bytes.
    pub data: Vec<u8>,
}

/// Result of [`H264Decoder::decode_to`].
#[derive(Debug, Clone)]
pub struct Converted {
    /// The converted picture.
    pub image: Image,
    /// Size of the decoded picture.
    pub source_size: (u32, u32),
    /// Whether the decoded picture was a key frame.
    pub key_frame: bool,
    /// Time spent decoding.
    pub decode: Duration,
    /// Time spent converting.
    pub convert: Duration,
}

/// Decoder counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct DecodeStats {
    /// Access units that produced a clean picture.
    pub decoded: u64,
    /// Access units that failed (decoder error, damaged picture or no picture).
    pub errors: u64,
    /// Conversions done.
    pub converted: u64,
}

/// Errors of [`H264Decoder`]; none of them leaves the decoder unusable.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// FFmpeg has no H.264 decoder, or it failed to open.
    #[error("cannot open the H.264 decoder: {0}")]
    Open(ffmpeg::Error),
    /// The decoder rejected the access unit.
    #[error("decode error: {0}")]
    Decode(ffmpeg::Error),
    /// A picture came out, but FFmpeg flagged it as damaged (missing data, concealed
    /// macroblocks, or missing references).
    #[error("decoded picture is damaged")]
    Damaged,
    /// The access unit produced no picture.
    #[error("no picture decoded from this access unit")]
    NoPicture,
    /// [`H264Decoder::convert`] was called before any picture was decoded.
    #[error("no decoded picture yet")]
    NothingDecoded,
    /// The requested target cannot be produced from this picture.
    #[error("bad conversion target: {0}")]
    BadTarget(String),
    /// swscale failed.
    #[error("conversion failed: {0}")]
    Scale(ffmpeg::Error),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ScalerKey {
    src: (u32, u32, Pixel),
    dst: (u32, u32, Pixel),
    flags: ScaleAlgorithm,
}

/// An H.264 decoder plus converter. Not `Send`: create it on the thread that uses it.
pub struct H264Decoder {
    dec: decoder::Video,
    frame: frame::Video,
    have_frame: bool,
    key_frame: bool,
    converter: Converter,
    stats: DecodeStats,
}

/// One-pass swscale conversion of decoded pictures, with a cache of scalers. Not `Send`: create
/// it on the thread that uses it. [`H264Decoder`] has one; any decoded `frame::Video` can be
/// converted with another.
pub struct Converter {
    /// Scaler cache (linear search: a handful of shapes at most).
    scalers: Vec<(ScalerKey, scaling::Context, frame::Video)>,
    /// Plans of the native area filter (a handful of shapes at most).
    area: Vec<AreaPlan>,
    algorithm: ScaleAlgorithm,
}

impl std::fmt::Debug for Converter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Converter")
            .field("scalers", &self.scalers.len())
            .field("algorithm", &self.algorithm)
            .finish()
    }
}

impl std::fmt::Debug for H264Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Decoder")
            .field("have_frame", &self.have_frame)
            .field("converter", &self.converter)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// Upper bound of cached scalers (a new shape beyond it clears the cache).
const MAX_SCALERS: usize = 16;

impl H264Decoder {
    /// Open a one-thread, low-delay H.264 decoder converting with [`ScaleAlgorithm::Area`].
    pub fn new() -> Result<Self, DecodeError> {
        Self::with_algorithm(ScaleAlgorithm::default())
    }

    /// Open a decoder that converts with `algorithm`.
    pub fn with_algorithm(algorithm: ScaleAlgorithm) -> Result<Self, DecodeError> {
        Self::with_options(algorithm, false)
    }

    /// Open a decoder; `fast` skips H.264's in-loop deblocking filter (`skip_loop_filter=all`).
    /// That takes a share of the decode time off every frame; the picture differs from the
    /// reference decoder by deblocking only (blocking edges, drifting within a GOP until the next
    /// IDR), which a 7x downscale to the network's 101x101 input mostly averages away. Off by
    /// default; `fly --fast-decode` turns it on. See docs/PERFORMANCE.md for what it buys.
    pub fn with_options(algorithm: ScaleAlgorithm, fast: bool) -> Result<Self, DecodeError> {
        Self::with_threads(algorithm, fast, 1)
    }

    /// As [`H264Decoder::with_options`], with `threads` > 1 using FFmpeg frame threading: more
    /// throughput, but `threads - 1` frames of delay (a picture comes out that many access units
    /// later; [`H264Decoder::decode`] then returns [`DecodeError::NoPicture`] while it fills up)
    /// and [`H264Decoder::flush`] to get the last ones. For offline replay, never for flight.
    pub fn with_threads(
        algorithm: ScaleAlgorithm,
        fast: bool,
        threads: usize,
    ) -> Result<Self, DecodeError> {
        super::ffmpeg_init().map_err(DecodeError::Open)?;
        let codec = decoder::find(codec::Id::H264)
            .ok_or(DecodeError::Open(ffmpeg::Error::DecoderNotFound))?;
        let mut ctx = codec::context::Context::new_with_codec(codec);
        if threads > 1 {
            ctx.set_threading(codec::threading::Config {
                kind: codec::threading::Type::Frame,
                count: threads.min(16),
                ..Default::default()
            });
        } else {
            ctx.set_threading(codec::threading::Config {
                kind: codec::threading::Type::None,
                count: 1,
                ..Default::default()
            });
            ctx.set_flags(codec::Flags::LOW_DELAY);
        }
        let mut opening = ctx.decoder();
        if fast {
            opening.skip_loop_filter(codec::discard::Discard::All);
        }
        let dec = opening.video().map_err(DecodeError::Open)?;
        Ok(Self {
            dec,
            frame: frame::Video::empty(),
            have_frame: false,
            key_frame: false,
            converter: Converter::new(algorithm),
            stats: DecodeStats::default(),
        })
    }

    /// Counters so far.
    #[must_use]
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Size of the last decoded picture, if any.
    #[must_use]
    pub fn frame_size(&self) -> Option<(u32, u32)> {
        self.have_frame
            .then(|| (self.frame.width(), self.frame.height()))
    }

    /// The last decoded YUV picture (for callers that want the raw planes).
    #[must_use]
    pub fn last_frame(&self) -> Option<&frame::Video> {
        self.have_frame.then_some(&self.frame)
    }

    /// Decode one complete access unit; on success the picture becomes the one
    /// [`convert`](Self::convert) works on. Returns the decode time.
    pub fn decode(&mut self, au: &[u8]) -> Result<Duration, DecodeError> {
        let t0 = Instant::now();
        let res = self.decode_inner(au);
        match res {
            Ok(()) => {
                self.stats.decoded += 1;
                Ok(t0.elapsed())
            }
            Err(e) => {
                self.stats.errors += 1;
                Err(e)
            }
        }
    }

    fn decode_inner(&mut self, au: &[u8]) -> Result<(), DecodeError> {
        if au.is_empty() {
            // An empty packet would put the decoder into draining (end of stream) mode.
            return Err(DecodeError::NoPicture);
        }
        let packet = Packet::copy(au);
        self.dec.send_packet(&packet).map_err(DecodeError::Decode)?;
        let mut got = false;
        let mut damaged = false;
        // With one thread and no B-frames exactly one picture comes out; drain in any case.
        let mut scratch = frame::Video::empty();
        while self.dec.receive_frame(&mut scratch).is_ok() {
            damaged = scratch.has_decode_errors() || scratch.is_corrupt();
            std::mem::swap(&mut self.frame, &mut scratch);
            got = true;
        }
        if !got {
            return Err(DecodeError::NoPicture);
        }
        self.have_frame = true;
        self.key_frame = self.frame.is_key();
        if damaged {
            return Err(DecodeError::Damaged);
        }
        Ok(())
    }

    /// End of stream: drains the pictures still inside a frame-threaded decoder, converting each
    /// to `target` and handing it to `each`. Returns how many came out.
    pub fn flush(
        &mut self,
        target: &Target,
        each: &mut dyn FnMut(Image, Duration),
    ) -> Result<usize, DecodeError> {
        self.dec.send_eof().map_err(DecodeError::Decode)?;
        let mut n = 0;
        let mut scratch = frame::Video::empty();
        while self.dec.receive_frame(&mut scratch).is_ok() {
            std::mem::swap(&mut self.frame, &mut scratch);
            self.have_frame = true;
            let (img, d) = self.convert(target)?;
            each(img, d);
            n += 1;
        }
        Ok(n)
    }

    /// Decode `au` and convert the picture to `target`.
    pub fn decode_to(&mut self, au: &[u8], target: &Target) -> Result<Converted, DecodeError> {
        let decode = self.decode(au)?;
        let (image, convert) = self.convert(target)?;
        Ok(Converted {
            image,
            source_size: (self.frame.width(), self.frame.height()),
            key_frame: self.key_frame,
            decode,
            convert,
        })
    }

    /// Convert the last decoded picture to `target` in one swscale pass; returns the image and
    /// the time taken.
    pub fn convert(&mut self, target: &Target) -> Result<(Image, Duration), DecodeError> {
        if !self.have_frame {
            return Err(DecodeError::NothingDecoded);
        }
        let r = self.converter.convert(&self.frame, target)?;
        self.stats.converted += 1;
        Ok(r)
    }
}

impl Converter {
    /// A converter scaling with `algorithm`.
    pub fn new(algorithm: ScaleAlgorithm) -> Self {
        Self {
            scalers: Vec::new(),
            area: Vec::new(),
            algorithm,
        }
    }

    /// Convert `src` (a decoded planar YUV picture) to `target` in one swscale pass; returns the
    /// image and the time taken.
    pub fn convert(
        &mut self,
        src: &frame::Video,
        target: &Target,
    ) -> Result<(Image, Duration), DecodeError> {
        if src.width() == 0 || src.height() == 0 {
            return Err(DecodeError::NothingDecoded);
        }
        let t0 = Instant::now();
        let (fw, fh, fmt) = (src.width(), src.height(), src.format());
        if target.width == 0 || target.height == 0 || target.width > 8192 || target.height > 8192 {
            return Err(DecodeError::BadTarget(format!(
                "output size {}x{}",
                target.width, target.height
            )));
        }
        let (sx, sy) = chroma_shift(fmt).ok_or_else(|| {
            DecodeError::BadTarget(format!("unsupported decoded pixel format {fmt:?}"))
        })?;
        let crop = match target.crop {
            None => None,
            Some(r) => {
                // Align the offset to the chroma grid.
                let x = r.x >> sx << sx;
                let y = r.y >> sy << sy;
                let fits = r.width > 0
                    && r.height > 0
                    && x.checked_add(r.width).is_some_and(|e| e <= fw)
                    && y.checked_add(r.height).is_some_and(|e| e <= fh);
                if !fits {
                    return Err(DecodeError::BadTarget(format!(
                        "crop {r:?} outside the {fw}x{fh} picture"
                    )));
                }
                Some(Rect { x, y, ..r })
            }
        };
        let whole = Rect {
            x: 0,
            y: 0,
            width: fw,
            height: fh,
        };
        let data = match self.native_area(src, crop.unwrap_or(whole), target) {
            Some(data) => data,
            None => self.swscale(src, crop, (sx, sy), target)?,
        };
        Ok((
            Image {
                width: target.width,
                height: target.height,
                format: target.format,
                data,
            },
            t0.elapsed(),
        ))
    }

    /// One swscale pass of `src` (cropped to `crop`, already on the chroma grid) to `target`.
    fn swscale(
        &mut self,
        src: &frame::Video,
        crop: Option<Rect>,
        (sx, sy): (u32, u32),
        target: &Target,
    ) -> Result<Vec<u8>, DecodeError> {
        let fmt = src.format();
        let (cw, ch) = crop.map_or((src.width(), src.height()), |r| (r.width, r.height));
        let dst_fmt = target.format.ffmpeg();
        let key = ScalerKey {
            src: (cw, ch, fmt),
            dst: (target.width, target.height, dst_fmt),
            flags: self.algorithm,
        };
        let slot = match self.scalers.iter().position(|(k, _, _)| *k == key) {
            Some(i) => i,
            None => {
                if self.scalers.len() >= MAX_SCALERS {
                    self.scalers.clear();
                }
                let ctx = scaling::Context::get(
                    fmt,
                    cw,
                    ch,
                    dst_fmt,
                    target.width,
                    target.height,
                    self.algorithm.flags(),
                )
                .map_err(DecodeError::Scale)?;
                let out = frame::Video::new(dst_fmt, target.width, target.height);
                self.scalers.push((key, ctx, out));
                self.scalers.len() - 1
            }
        };
        let Some((_, ctx, out)) = self.scalers.get_mut(slot) else {
            return Err(DecodeError::BadTarget("scaler cache".to_owned()));
        };
        match crop {
            None => ctx.run(src, out).map_err(DecodeError::Scale)?,
            Some(r) => scale_region(ctx, src, r, (sx, sy), out)?,
        }
        let row = target.width as usize * target.format.bytes_per_pixel();
        let stride = out.stride(0);
        let plane = out.data(0);
        let mut data = Vec::with_capacity(row * target.height as usize);
        for y in 0..target.height as usize {
            let line = plane
                .get(y * stride..y * stride + row)
                .ok_or_else(|| DecodeError::BadTarget("output plane too small".to_owned()))?;
            data.extend_from_slice(line);
        }
        Ok(data)
    }

    /// The native area filter's result, if it applies to this conversion (4:2:0 source, RGB or
    /// BGR output, every plane reduced) and the planes are as large as the frame says.
    fn native_area(&mut self, src: &frame::Video, r: Rect, target: &Target) -> Option<Vec<u8>> {
        if self.algorithm != ScaleAlgorithm::Area {
            return None;
        }
        let range = match src.format() {
            Pixel::YUV420P => Range::Limited,
            Pixel::YUVJ420P => Range::Full,
            _ => return None,
        };
        let bgr = match target.format {
            PixelFormat::Rgb24 => false,
            PixelFormat::Bgr24 => true,
            PixelFormat::Gray8 => return None,
        };
        let frame_size = (src.width(), src.height());
        let region = (r.x, r.y, r.width, r.height);
        let out_size = (target.width, target.height);
        let slot = match self
            .area
            .iter()
            .position(|p| p.matches(frame_size, region, out_size))
        {
            Some(i) => i,
            None => {
                let plan = AreaPlan::new(frame_size, region, out_size)?;
                if self.area.len() >= MAX_SCALERS {
                    self.area.clear();
                }
                self.area.push(plan);
                self.area.len() - 1
            }
        };
        let planes = [
            (src.data(0), src.stride(0)),
            (src.data(1), src.stride(1)),
            (src.data(2), src.stride(2)),
        ];
        let mut out = Vec::new();
        let plan = self.area.get_mut(slot)?;
        plan.convert(planes, range, bgr, &mut out).then_some(out)
    }
}

/// log2 chroma subsampling (x, y) of the planar 8-bit YUV formats an H.264 decoder produces.
fn chroma_shift(fmt: Pixel) -> Option<(u32, u32)> {
    match fmt {
        Pixel::YUV420P | Pixel::YUVJ420P => Some((1, 1)),
        Pixel::YUV422P | Pixel::YUVJ422P => Some((1, 0)),
        Pixel::YUV444P | Pixel::YUVJ444P => Some((0, 0)),
        Pixel::GRAY8 => Some((0, 0)),
        _ => None,
    }
}

/// Scale the region `r` (offsets already on the chroma grid, inside the picture) of `src` into
/// `out` with `ctx`, which was created for an `r.width`x`r.height` source of `src`'s format.
#[allow(unsafe_code)]
fn scale_region(
    ctx: &mut scaling::Context,
    src: &frame::Video,
    r: Rect,
    (sx, sy): (u32, u32),
    out: &mut frame::Video,
) -> Result<(), DecodeError> {
    let bad = |what: &str| DecodeError::BadTarget(format!("crop {r:?}: {what}"));
    if ctx.input().width != r.width
        || ctx.input().height != r.height
        || ctx.input().format != src.format()
    {
        return Err(bad("scaler shape mismatch"));
    }
    let (ow, oh) = (ctx.output().width, ctx.output().height);
    if out.format() != ctx.output().format || out.width() != ow || out.height() != oh {
        return Err(bad("output frame mismatch"));
    }
    let planes = if src.format() == Pixel::GRAY8 { 1 } else { 3 };
    let mut src_ptrs: [*const u8; 4] = [std::ptr::null(); 4];
    let mut src_strides = [0i32; 4];
    for p in 0..planes {
        let (shx, shy) = if p == 0 { (0, 0) } else { (sx, sy) };
        let stride = src.stride(p);
        let (x, y) = ((r.x >> shx) as usize, (r.y >> shy) as usize);
        let (w, h) = (
            r.width.div_ceil(1 << shx) as usize,
            r.height.div_ceil(1 << shy) as usize,
        );
        let data = src.data(p);
        // Bounds check in safe code: the last row of the region must end inside the plane.
        let first = y * stride + x;
        let end = (y + h - 1) * stride + x + w;
        if w > stride || end > data.len() {
            return Err(bad("outside the plane"));
        }
        let tail = data.get(first..).ok_or_else(|| bad("outside the plane"))?;
        src_ptrs[p] = tail.as_ptr();
        src_strides[p] = i32::try_from(stride).map_err(|_| bad("stride"))?;
    }
    let dst_planes = out.planes().min(4);
    let mut dst_ptrs: [*mut u8; 4] = [std::ptr::null_mut(); 4];
    let mut dst_strides = [0i32; 4];
    for p in 0..dst_planes {
        dst_strides[p] = i32::try_from(out.stride(p)).map_err(|_| bad("stride"))?;
        dst_ptrs[p] = out.data_mut(p).as_mut_ptr();
    }
    let h = i32::try_from(r.height).map_err(|_| bad("height"))?;
    // SAFETY: ffmpeg-next has no safe way to scale part of a frame. Every source pointer points
    // into its plane's buffer at the region's first pixel, and it was checked above that the
    // region's rows (`h` rows of `w` bytes, `stride` apart) end inside that buffer; the planes
    // count matches the source format. The scaler was created for exactly this region size and
    // format (checked above), and the destination pointers and strides come from a frame that
    // was allocated for the scaler's output format and size (checked above). `src` and `out`
    // are distinct borrows, so the buffers do not overlap and stay alive during the call.
    let ret = unsafe {
        ffmpeg::ffi::sws_scale(
            ctx.as_mut_ptr(),
            src_ptrs.as_ptr(),
            src_strides.as_ptr(),
            0,
            h,
            dst_ptrs.as_ptr(),
            dst_strides.as_ptr(),
        )
    };
    if ret <= 0 {
        return Err(DecodeError::Scale(ffmpeg::Error::from(ret)));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::video::encode::{read_test_pattern, test_pattern, EncoderConfig, H264Encoder};

    fn stream(n: u64, w: u32, h: u32) -> Vec<Vec<u8>> {
        let mut enc = H264Encoder::new(EncoderConfig {
            width: w,
            height: h,
            gop: 10,
            ..Default::default()
        })
        .unwrap();
        (0..n)
            .map(|i| enc.encode_rgb(&test_pattern(i, w, h), w, h).unwrap())
            .collect()
    }

    #[test]
    fn native_area_agrees_with_averaging_the_full_rgb_picture() {
        // The model input (centre square -> 101x101) from the native area filter, against an
        // exact area average of swscale's full-size RGB picture, and against swscale's AREA.
        let aus = stream(3, 960, 720);
        let mut dec = H264Decoder::new().unwrap();
        let mut sws = Converter::new(ScaleAlgorithm::SwsArea);
        let crop = Rect::centre_square(960, 720);
        let target = Target {
            width: 101,
            height: 101,
            format: PixelFormat::Rgb24,
            crop: Some(crop),
        };
        for au in &aus {
            dec.decode(au).unwrap();
            let (native, _) = dec.convert(&target).unwrap();
            let (full, _) = dec.convert(&Target::full_rgb(960, 720)).unwrap();
            let frame = dec.last_frame().unwrap();
            let (swsimg, _) = sws.convert(frame, &target).unwrap();
            let bgr = dec
                .convert(&Target {
                    format: PixelFormat::Bgr24,
                    ..target
                })
                .unwrap()
                .0;
            let s = 720.0 / 101.0;
            let (mut diff_ref, mut diff_sws, mut worst) = (0.0f64, 0.0f64, 0.0f64);
            for i in 0..101 {
                for j in 0..101 {
                    for c in 0..3 {
                        let (ya, yb, xa, xb) = (
                            i as f64 * s,
                            (i + 1) as f64 * s,
                            j as f64 * s,
                            (j + 1) as f64 * s,
                        );
                        let (mut sum, mut area) = (0.0, 0.0);
                        for y in ya.floor() as usize..(yb.ceil() as usize).min(720) {
                            let oy = yb.min(y as f64 + 1.0) - ya.max(y as f64);
                            for x in xa.floor() as usize..(xb.ceil() as usize).min(720) {
                                let ox = xb.min(x as f64 + 1.0) - xa.max(x as f64);
                                let p = full.data[(y * 960 + x + 120) * 3 + c];
                                sum += f64::from(p) * ox * oy;
                                area += ox * oy;
                            }
                        }
                        let want = sum / area;
                        let k = (i * 101 + j) * 3 + c;
                        let d = (f64::from(native.data[k]) - want).abs();
                        diff_ref += d;
                        worst = worst.max(d);
                        diff_sws += f64::from(native.data[k].abs_diff(swsimg.data[k]));
                        assert_eq!(bgr.data[(i * 101 + j) * 3 + 2 - c], native.data[k]);
                    }
                }
            }
            let n = 101.0 * 101.0 * 3.0;
            // swscale's full-size RGB path rounds a little differently (+0.3-0.45 on average):
            // within 1.5 of the exact average of that picture, and the same as swscale's AREA.
            assert!(
                diff_ref / n < 1.5,
                "mean diff to the exact average {}",
                diff_ref / n
            );
            assert!(worst < 12.0, "worst diff to the exact average {worst}");
            assert!(
                diff_sws / n < 0.25,
                "mean diff to swscale AREA {}",
                diff_sws / n
            );
        }
    }

    #[test]
    fn decodes_and_converts_full_cropped_and_small() {
        let aus = stream(12, 320, 240);
        let mut dec = H264Decoder::new().unwrap();
        assert!(matches!(
            dec.convert(&Target::full_rgb(8, 8)),
            Err(DecodeError::NothingDecoded)
        ));
        let crop = Rect::centre_square(320, 240);
        assert_eq!(
            crop,
            Rect {
                x: 40,
                y: 0,
                width: 240,
                height: 240
            }
        );
        for (i, au) in aus.iter().enumerate() {
            let full = dec.decode_to(au, &Target::full_rgb(320, 240)).unwrap();
            assert_eq!(full.source_size, (320, 240));
            assert_eq!(full.key_frame, i % 10 == 0);
            assert_eq!(
                read_test_pattern(&full.image.data, 320, 240, 320, 240, None),
                Some(i as u16)
            );
            let target = Target {
                width: 160,
                height: 160,
                format: PixelFormat::Rgb24,
                crop: Some(crop),
            };
            let (img, _) = dec.convert(&target).unwrap();
            assert_eq!(img.data.len(), 160 * 160 * 3);
            assert_eq!(
                read_test_pattern(&img.data, 160, 160, 320, 240, Some(crop)),
                Some(i as u16)
            );
            let (g, _) = dec
                .convert(&Target {
                    width: 33,
                    height: 21,
                    format: PixelFormat::Gray8,
                    crop: None,
                })
                .unwrap();
            assert_eq!(g.data.len(), 33 * 21);
        }
        assert_eq!(dec.stats().decoded, 12);
        assert_eq!(dec.stats().errors, 0);
    }

    #[test]
    fn bad_targets_are_errors() {
        let aus = stream(1, 64, 48);
        let mut dec = H264Decoder::new().unwrap();
        dec.decode(&aus[0]).unwrap();
        let bad = |crop| Target {
            width: 10,
            height: 10,
            format: PixelFormat::Rgb24,
            crop: Some(crop),
        };
        assert!(dec
            .convert(&bad(Rect {
                x: 60,
                y: 0,
                width: 10,
                height: 10
            }))
            .is_err());
        assert!(dec
            .convert(&bad(Rect {
                x: 0,
                y: 0,
                width: 0,
                height: 10
            }))
            .is_err());
        assert!(dec
            .convert(&bad(Rect {
                x: u32::MAX,
                y: 0,
                width: 10,
                height: 10
            }))
            .is_err());
        assert!(dec.convert(&Target::full_rgb(0, 5)).is_err());
        // Odd offsets are aligned, not rejected.
        assert!(dec
            .convert(&bad(Rect {
                x: 3,
                y: 5,
                width: 11,
                height: 9
            }))
            .is_ok());
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let mut dec = H264Decoder::new().unwrap();
        for junk in [
            &[][..],
            &[0, 0, 1],
            &[0, 0, 0, 1, 0x65, 0x88, 1, 2, 3],
            &[0xff; 100],
        ] {
            assert!(dec.decode(junk).is_err());
        }
        // P frames before any IDR are errors too; the decoder still works afterwards.
        let aus = stream(3, 64, 48);
        assert!(dec.decode(&aus[1]).is_err());
        assert!(dec.decode(&aus[0]).is_ok());
        assert!(dec.decode(&aus[1]).is_ok());
        assert!(dec.stats().errors >= 5);
    }
}
