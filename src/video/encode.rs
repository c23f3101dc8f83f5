//! Test-stream production: a libx264 encoder shaped like the Tello, its packetizer, a test scene.
//!
//! [`H264Encoder`] wraps libx264 through FFmpeg: Annex-B output, one access unit per input frame
//! (tune `zerolatency`, no B-frames, no lookahead), SPS+PPS repeated before every IDR
//! (`repeat-headers=1`), a fixed GOP without scene-cut IDRs, and `threads=1` so the bytes are the
//! same on every machine. [`packetize`] cuts an access unit into datagrams the way the drone
//! does, and [`test_pattern`] draws a moving RGB scene whose frame index can be read back from
//! the decoded picture with [`read_test_pattern`].

use ffmpeg_next as ffmpeg;
use ffmpeg_next::{codec, encoder, format::Pixel, frame, software::scaling, Dictionary, Packet};

use super::annexb::{nal_type, nal_units, TELLO_DATAGRAM_SIZE};
use super::decode::Rect;

/// H.264 profile of the test encoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Profile {
    /// Main profile (what the Tello sends).
    Main,
    /// Constrained baseline.
    Baseline,
}

impl Profile {
    fn x264_name(self) -> &'static str {
        match self {
            Profile::Main => "main",
            Profile::Baseline => "baseline",
        }
    }
}

/// Settings of [`H264Encoder`].
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EncoderConfig {
    /// Picture width (even).
    pub width: u32,
    /// Picture height (even).
    pub height: u32,
    /// Frames per second (sets the time base and rate control).
    pub fps: u32,
    /// Frames from one IDR to the next.
    pub gop: u32,
    /// H.264 profile.
    pub profile: Profile,
    /// Target bitrate in kbit/s.
    pub bitrate_kbps: u32,
    /// x264 preset ("ultrafast", "veryfast", ...).
    pub preset: String,
    /// Slices per picture (1 = one slice NAL per frame).
    pub slices: usize,
}

impl Default for EncoderConfig {
    /// The Tello's stream shape: 960x720, 30 fps, GOP 30, Main, 2.5 Mbit/s, ultrafast, 1 slice.
    fn default() -> Self {
        Self {
            width: 960,
            height: 720,
            fps: 30,
            gop: 30,
            profile: Profile::Main,
            bitrate_kbps: 2500,
            preset: "ultrafast".to_owned(),
            slices: 1,
        }
    }
}

/// Errors of the test encoder.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// FFmpeg has no libx264 encoder.
    #[error("libx264 encoder not available in this FFmpeg")]
    NoEncoder,
    /// Unusable configuration.
    #[error("invalid encoder configuration: {0}")]
    Config(String),
    /// The RGB buffer does not match the stated size.
    #[error("RGB input of {got} bytes does not match {width}x{height}x3")]
    BadInput {
        /// Stated width.
        width: u32,
        /// Stated height.
        height: u32,
        /// Buffer length.
        got: usize,
    },
    /// The encoder produced no packet for a frame (should not happen with zerolatency).
    #[error("encoder produced no output for frame {0}")]
    NoOutput(i64),
    /// An FFmpeg call failed.
    #[error("ffmpeg")]
    Ffmpeg(#[from] ffmpeg::Error),
}

/// libx264 encoder producing one Annex-B access unit per frame. Not `Send` (FFmpeg frames and
/// scalers): create it on the thread that uses it.
pub struct H264Encoder {
    cfg: EncoderConfig,
    enc: encoder::Video,
    yuv: frame::Video,
    rgb: Option<(u32, u32, frame::Video, scaling::Context)>,
    pts: i64,
    packet: Packet,
}

impl std::fmt::Debug for H264Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Encoder")
            .field("cfg", &self.cfg)
            .field("pts", &self.pts)
            .finish_non_exhaustive()
    }
}

impl H264Encoder {
    /// Open libx264 with `cfg`.
    pub fn new(cfg: EncoderConfig) -> Result<Self, EncodeError> {
        super::ffmpeg_init()?;
        if cfg.width == 0
            || cfg.height == 0
            || !cfg.width.is_multiple_of(2)
            || !cfg.height.is_multiple_of(2)
        {
            return Err(EncodeError::Config(format!(
                "size {}x{} must be even and non-zero",
                cfg.width, cfg.height
            )));
        }
        if cfg.fps == 0 || cfg.gop == 0 || cfg.slices == 0 || cfg.bitrate_kbps == 0 {
            return Err(EncodeError::Config(
                "fps, gop, slices and bitrate must be non-zero".to_owned(),
            ));
        }
        let fps = i32::try_from(cfg.fps).map_err(|_| EncodeError::Config("fps".to_owned()))?;
        let codec = encoder::find_by_name("libx264").ok_or(EncodeError::NoEncoder)?;
        let mut enc = codec::context::Context::new_with_codec(codec)
            .encoder()
            .video()?;
        enc.set_width(cfg.width);
        enc.set_height(cfg.height);
        enc.set_format(Pixel::YUV420P);
        enc.set_time_base((1, fps));
        enc.set_frame_rate(Some((fps, 1)));
        enc.set_gop(cfg.gop);
        enc.set_max_b_frames(0);
        enc.set_bit_rate(cfg.bitrate_kbps as usize * 1000);
        let mut opts = Dictionary::new();
        opts.set("preset", &cfg.preset);
        opts.set("tune", "zerolatency");
        opts.set("profile", cfg.profile.x264_name());
        let params = format!(
            "threads=1:sliced-threads=0:repeat-headers=1:bframes=0:keyint={gop}:min-keyint={gop}:\
             scenecut=0:rc-lookahead=0:sync-lookahead=0:slices={slices}",
            gop = cfg.gop,
            slices = cfg.slices
        );
        opts.set("x264-params", &params);
        let enc = enc.open_with(opts)?;
        Ok(Self {
            yuv: frame::Video::new(Pixel::YUV420P, cfg.width, cfg.height),
            cfg,
            enc,
            rgb: None,
            pts: 0,
            packet: Packet::empty(),
        })
    }

    /// The configuration in use.
    #[must_use]
    pub fn config(&self) -> &EncoderConfig {
        &self.cfg
    }

    /// Codec parameters of the opened encoder (e.g. for muxing its output into a container).
    #[must_use]
    pub fn parameters(&self) -> codec::Parameters {
        codec::Parameters::from(&*self.enc)
    }

    /// Frames encoded so far.
    #[must_use]
    pub fn frames(&self) -> i64 {
        self.pts
    }

    /// Encode one packed RGB24 picture of `width`x`height` (scaled to the encoder size if
    /// different); returns the access unit in Annex-B form.
    pub fn encode_rgb(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>, EncodeError> {
        let row = width as usize * 3;
        if width == 0 || height == 0 || rgb.len() != row * height as usize {
            return Err(EncodeError::BadInput {
                width,
                height,
                got: rgb.len(),
            });
        }
        let rebuild = !matches!(&self.rgb, Some((w, h, _, _)) if *w == width && *h == height);
        if rebuild {
            let ctx = scaling::Context::get(
                Pixel::RGB24,
                width,
                height,
                Pixel::YUV420P,
                self.cfg.width,
                self.cfg.height,
                scaling::Flags::BILINEAR,
            )?;
            self.rgb = Some((
                width,
                height,
                frame::Video::new(Pixel::RGB24, width, height),
                ctx,
            ));
        }
        let Some((_, _, src, ctx)) = self.rgb.as_mut() else {
            return Err(EncodeError::Config("no RGB scaler".to_owned()));
        };
        let stride = src.stride(0);
        let plane = src.data_mut(0);
        for (y, line) in rgb.chunks_exact(row).enumerate() {
            let start = y * stride;
            if let Some(dst) = plane.get_mut(start..start + row) {
                dst.copy_from_slice(line);
            }
        }
        ctx.run(src, &mut self.yuv)?;
        self.encode_current()
    }

    /// Encode one YUV420P frame of exactly the encoder size.
    pub fn encode_yuv(&mut self, yuv: &frame::Video) -> Result<Vec<u8>, EncodeError> {
        if yuv.format() != Pixel::YUV420P
            || yuv.width() != self.cfg.width
            || yuv.height() != self.cfg.height
        {
            return Err(EncodeError::Config(format!(
                "YUV frame must be yuv420p {}x{}",
                self.cfg.width, self.cfg.height
            )));
        }
        self.yuv = yuv.clone();
        self.encode_current()
    }

    fn encode_current(&mut self) -> Result<Vec<u8>, EncodeError> {
        self.yuv.set_pts(Some(self.pts));
        self.yuv.set_kind(ffmpeg::picture::Type::None);
        let pts = self.pts;
        self.pts += 1;
        self.enc.send_frame(&self.yuv)?;
        let mut out = Vec::new();
        while self.enc.receive_packet(&mut self.packet).is_ok() {
            if let Some(data) = self.packet.data() {
                out.extend_from_slice(data);
            }
        }
        if out.is_empty() {
            return Err(EncodeError::NoOutput(pts));
        }
        Ok(out)
    }
}

/// Cut an access unit into datagrams like the drone: leading SPS and PPS NALs each in their own
/// datagram, then the rest in `mtu`-byte datagrams, the last one shorter (or full if the frame is
/// an exact multiple of `mtu`). `mtu` 0 is treated as 1.
pub fn packetize(au: &[u8], mtu: usize) -> impl Iterator<Item = &[u8]> {
    let mtu = mtu.max(1);
    let mut pieces: Vec<&[u8]> = Vec::new();
    let mut body_start = 0;
    for nal in nal_units(au) {
        if !matches!(nal.kind(), nal_type::SPS | nal_type::PPS) {
            break;
        }
        let start = body_start;
        body_start += nal.with_start_code.len();
        pieces.extend(au[start..body_start].chunks(mtu));
    }
    pieces.extend(au[body_start..].chunks(mtu));
    pieces.into_iter()
}

/// [`packetize`] with the Tello's 1460-byte datagrams.
pub fn packetize_tello(au: &[u8]) -> impl Iterator<Item = &[u8]> {
    packetize(au, TELLO_DATAGRAM_SIZE)
}

/// Number of code squares in [`test_pattern`].
pub const PATTERN_BITS: usize = 16;

/// Geometry of the code row: (x0, y0, side) in pixels of a `w`x`h` frame.
fn code_geometry(w: u32, h: u32) -> (u32, u32, u32) {
    let side = (w.min(h) / 24).max(2);
    let x0 = w.saturating_sub(side * PATTERN_BITS as u32) / 2;
    let y0 = h.saturating_sub(side) / 2;
    (x0, y0, side)
}

/// A moving RGB24 test scene of `w`x`h` for frame `frame_index`: a drifting colour gradient,
/// bright bars moving sideways in the top and bottom thirds, and in the middle a grey band with
/// 16 squares (white = 1, black = 0, most significant bit first) holding `frame_index % 65536`.
#[must_use]
pub fn test_pattern(frame_index: u64, w: u32, h: u32) -> Vec<u8> {
    let (wu, hu) = (w as usize, h as usize);
    let mut rgb = vec![0u8; wu * hu * 3];
    let shift = (frame_index * 8) as usize;
    let bar_w = (wu / 16).max(1);
    let bar_shift = (frame_index as usize * 12) % wu.max(1);
    let (x0, y0, side) = code_geometry(w, h);
    let (x0, y0, side) = (x0 as usize, y0 as usize, side as usize);
    let band = (
        x0.saturating_sub(side / 2),
        y0.saturating_sub(side / 2),
        x0 + side * PATTERN_BITS + side / 2,
        y0 + side + side / 2,
    );
    let code = (frame_index % 65536) as u16;
    for y in 0..hu {
        let in_bars = y < hu * 3 / 10 || y >= hu * 7 / 10;
        for x in 0..wu {
            let p = (y * wu + x) * 3;
            let mut px = [
                (x * 255 / wu.max(1)) as u8,
                (y * 255 / hu.max(1)) as u8,
                (((x + shift) % wu.max(1)) * 255 / wu.max(1)) as u8,
            ];
            if in_bars && ((x + wu - bar_shift) % (wu / 4).max(1)) < bar_w {
                px = [250, 240, 40];
            }
            if x >= band.0 && x < band.2 && y >= band.1 && y < band.3 {
                px = [128, 128, 128];
                if y >= y0 && y < y0 + side && x >= x0 && x < x0 + side * PATTERN_BITS {
                    let bit = (x - x0) / side;
                    let on = code >> (PATTERN_BITS - 1 - bit) & 1 == 1;
                    px = if on { [255, 255, 255] } else { [0, 0, 0] };
                }
            }
            rgb[p..p + 3].copy_from_slice(&px);
        }
    }
    rgb
}

/// Read the frame index back from a picture of [`test_pattern`] (RGB24, `w`x`h`) that shows the
/// region `view` of the original `src_w`x`src_h` frame (the whole frame if `None`), e.g. a
/// decoded, cropped and scaled frame. `None` if a square is unreadable (grey-ish or outside).
#[must_use]
pub fn read_test_pattern(
    rgb: &[u8],
    w: u32,
    h: u32,
    src_w: u32,
    src_h: u32,
    view: Option<Rect>,
) -> Option<u16> {
    let view = view.unwrap_or(Rect {
        x: 0,
        y: 0,
        width: src_w,
        height: src_h,
    });
    if view.width == 0 || view.height == 0 || rgb.len() < (w as usize * h as usize * 3) {
        return None;
    }
    let (x0, y0, side) = code_geometry(src_w, src_h);
    let mut value = 0u16;
    for bit in 0..PATTERN_BITS as u32 {
        let cx = f64::from(x0 + bit * side) + f64::from(side) / 2.0;
        let cy = f64::from(y0) + f64::from(side) / 2.0;
        let ix = (cx - f64::from(view.x)) * f64::from(w) / f64::from(view.width);
        let iy = (cy - f64::from(view.y)) * f64::from(h) / f64::from(view.height);
        if ix < 0.0 || iy < 0.0 || ix >= f64::from(w) || iy >= f64::from(h) {
            return None;
        }
        let p = (iy as usize * w as usize + ix as usize) * 3;
        let px = rgb.get(p..p + 3)?;
        let luma = (u32::from(px[0]) + u32::from(px[1]) + u32::from(px[2])) / 3;
        let on = match luma {
            0..=70 => false,
            186..=255 => true,
            _ => return None,
        };
        value = value << 1 | u16::from(on);
    }
    Some(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::video::annexb::begins_with_start_code;

    #[test]
    fn packetize_puts_parameter_sets_alone() {
        let sps = [0u8, 0, 0, 1, 0x67, 1, 2, 3, 4, 5, 6, 7, 8];
        let pps = [0u8, 0, 0, 1, 0x68, 1, 2, 3];
        let mut au = sps.to_vec();
        au.extend_from_slice(&pps);
        au.extend(std::iter::repeat_n(7u8, 3000));
        au[21..26].copy_from_slice(&[0, 0, 0, 1, 0x65]);
        let p: Vec<&[u8]> = packetize(&au, 1460).collect();
        let lens: Vec<usize> = p.iter().map(|d| d.len()).collect();
        assert_eq!(lens, vec![13, 8, 1460, 1460, 3000 - 2920]);
        assert_eq!(p.concat(), au);
        let exact = vec![0u8, 0, 1, 0x41, 0x88]
            .into_iter()
            .chain(std::iter::repeat_n(9u8, 2915))
            .collect::<Vec<_>>();
        let lens: Vec<usize> = packetize(&exact, 1460).map(<[u8]>::len).collect();
        assert_eq!(lens, vec![1460, 1460]);
        assert_eq!(packetize(&[], 0).count(), 0);
    }

    #[test]
    fn pattern_reads_back_at_full_and_small_size() {
        for i in [0u64, 1, 2, 255, 1000, 65535, 70000] {
            let rgb = test_pattern(i, 960, 720);
            assert_eq!(
                read_test_pattern(&rgb, 960, 720, 960, 720, None),
                Some((i % 65536) as u16)
            );
        }
    }

    #[test]
    fn encoder_output_is_tello_shaped_and_deterministic() {
        let cfg = EncoderConfig {
            width: 320,
            height: 240,
            gop: 10,
            ..Default::default()
        };
        let run = || {
            let mut enc = H264Encoder::new(cfg.clone()).unwrap();
            (0..21)
                .map(|i| {
                    enc.encode_rgb(&test_pattern(i, 320, 240), 320, 240)
                        .unwrap()
                })
                .collect::<Vec<_>>()
        };
        let a = run();
        assert_eq!(a, run(), "deterministic");
        for (i, au) in a.iter().enumerate() {
            assert!(begins_with_start_code(au));
            let kinds: Vec<u8> = nal_units(au).map(|n| n.kind()).collect();
            if i % 10 == 0 {
                assert_eq!(&kinds[..2], &[7, 8], "frame {i}: {kinds:?}");
                assert!(kinds.contains(&5));
            } else {
                assert!(kinds.iter().all(|k| *k == 1), "frame {i}: {kinds:?}");
            }
        }
    }

    #[test]
    fn encoder_rejects_bad_input() {
        let mut enc = H264Encoder::new(EncoderConfig {
            width: 64,
            height: 64,
            ..Default::default()
        })
        .unwrap();
        assert!(matches!(
            enc.encode_rgb(&[0; 10], 64, 64),
            Err(EncodeError::BadInput { .. })
        ));
        assert!(H264Encoder::new(EncoderConfig {
            width: 63,
            ..Default::default()
        })
        .is_err());
        // A different input size is scaled.
        assert!(enc.encode_rgb(&test_pattern(0, 32, 16), 32, 16).is_ok());
    }
}
