//! H.264 video for the Tello: from UDP datagrams to model-size RGB frames.
//!
//! Data flow: datagrams → [`annexb::Reassembler`] (pure) → [`annexb::AccessUnit`] →
//! [`pipeline::DecodeWorker`] (a task running [`decode::H264Decoder`] on tokio's blocking pool) → latest
//! [`pipeline::DecodedFrame`] slot read by the controller. [`record`] stores and replays raw
//! streams; [`encode`] makes Tello-shaped test streams with libx264.
//!
//! - [`annexb`]: pure Annex-B reassembly with zero added delay: a short datagram ends a frame,
//!   NAL parsing (AUD/SEI/SPS/PPS or `first_mb_in_slice == 0`) catches frames that are an exact
//!   multiple of 1460 bytes, SPS/PPS put in front of every IDR, nothing emitted before the first
//!   IDR or after detected corruption until the next IDR. Also [`annexb::nal_units`], a start-code
//!   splitter.
//! - [`encode`]: [`encode::H264Encoder`] (libx264 via FFmpeg, deterministic single-threaded,
//!   SPS+PPS before every IDR, no B-frames), [`encode::packetize`] which cuts an access unit into
//!   datagrams exactly like the drone, and [`encode::test_pattern`] / [`encode::read_test_pattern`],
//!   a moving RGB scene that carries its frame index in 16 black/white squares.
//! - [`decode`]: [`decode::H264Decoder`], FFmpeg H.264 on the caller's thread, one access unit in,
//!   one frame out, then one swscale pass from the decoder's YUV straight to the requested size,
//!   pixel format and crop ([`decode::Target`]); scalers are cached; the last YUV frame is kept so
//!   a full-size preview can be made on demand. Decode and convert durations are returned.
//! - [`pipeline`]: [`pipeline::DecodeWorker`], a decode task fed by a bounded channel of access
//!   units, publishing into a "latest frame wins" slot ([`pipeline::FrameSlot`]) the model-size
//!   RGB (default 101x101 of the centre 720x720 square), an optional preview, arrival time and
//!   timings; live counters in [`pipeline::PipelineStats`]. After a decode error it drops
//!   everything until the next IDR itself, so a lost datagram costs frames only until the next IDR.
//! - [`record`]: [`record::Recorder`] writes the received datagram payloads verbatim to
//!   `NAME.h264` plus a timing sidecar `NAME.h264.jsonl`; [`record::read_recording`] reads both
//!   back (or splits the raw file alone by NAL parsing); [`record::read_container`] demuxes any
//!   FFmpeg-readable file (e.g. `.mp4`) into Annex-B access units.

pub mod annexb;
mod area;
pub mod decode;
pub mod encode;
pub mod pipeline;
pub mod record;

use std::sync::OnceLock;

/// Initialise FFmpeg once per process (idempotent, thread-safe) and quieten its logging, since
/// decode errors are counted and reported by this module instead.
pub(crate) fn ffmpeg_init() -> Result<(), ffmpeg_next::Error> {
    static INIT: OnceLock<Result<(), ffmpeg_next::Error>> = OnceLock::new();
    *INIT.get_or_init(|| {
        ffmpeg_next::init()?;
        ffmpeg_next::util::log::set_level(ffmpeg_next::util::log::Level::Fatal);
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    //! End-to-end: libx264 → packetize at 1460 → reassemble → decode → pixel check.

    use super::annexb::{AccessUnit, Reassembler, ReassemblerConfig};
    use super::decode::{H264Decoder, PixelFormat, Rect, Target};
    use super::encode::{packetize, read_test_pattern, test_pattern, EncoderConfig, H264Encoder};
    use std::time::{Duration, Instant};

    fn encode(n: u64, cfg: &EncoderConfig) -> Vec<Vec<u8>> {
        let mut enc = H264Encoder::new(cfg.clone()).unwrap();
        (0..n)
            .map(|i| {
                let rgb = test_pattern(i, cfg.width, cfg.height);
                enc.encode_rgb(&rgb, cfg.width, cfg.height).unwrap()
            })
            .collect()
    }

    fn reassemble(aus: &[Vec<u8>], mtu: usize) -> Vec<(usize, AccessUnit)> {
        let mut r = Reassembler::new(ReassemblerConfig {
            datagram_size: Some(mtu),
            ..Default::default()
        });
        let mut out = Vec::new();
        let mut got = Vec::new();
        for (i, au) in aus.iter().enumerate() {
            for d in packetize(au, mtu) {
                r.push(Instant::now(), d, &mut out);
            }
            // Zero delay: the frame is out as soon as its last datagram was pushed.
            got.extend(out.drain(..).map(|a| (i, a)));
        }
        r.flush(&mut out);
        got.extend(out.drain(..).map(|a| (aus.len(), a)));
        got
    }

    fn end_to_end(cfg: &EncoderConfig, n: u64) -> (Duration, Duration) {
        let aus = encode(n, cfg);
        let got = reassemble(&aus, 1460);
        assert_eq!(got.len(), aus.len());
        let mut dec = H264Decoder::new().unwrap();
        let (w, h) = (cfg.width, cfg.height);
        let crop = Rect::centre_square(w, h);
        let model = Target {
            width: 101,
            height: 101,
            format: PixelFormat::Rgb24,
            crop: Some(crop),
        };
        let (mut dt, mut ct) = (Vec::new(), Vec::new());
        for (k, (emitted_at, au)) in got.iter().enumerate() {
            assert_eq!(*emitted_at, k, "zero delay");
            assert_eq!(au.data, aus[k], "bit-identical");
            assert_eq!(au.is_idr, (k as u32).is_multiple_of(cfg.gop));
            let c = dec.decode_to(&au.data, &Target::full_rgb(w, h)).unwrap();
            assert_eq!(
                read_test_pattern(&c.image.data, w, h, w, h, None),
                Some(k as u16),
                "frame {k}"
            );
            dt.push(c.decode);
            let (img, conv) = dec.convert(&model).unwrap();
            ct.push(conv);
            assert_eq!(
                read_test_pattern(&img.data, 101, 101, w, h, Some(crop)),
                Some(k as u16),
                "model-size frame {k}"
            );
        }
        dt.sort();
        ct.sort();
        (dt[dt.len() / 2], ct[ct.len() / 2])
    }

    #[test]
    fn ninety_frames_end_to_end() {
        let cfg = EncoderConfig {
            width: 640,
            height: 480,
            ..Default::default()
        };
        end_to_end(&cfg, 90);
    }

    #[test]
    fn multi_slice_end_to_end() {
        let cfg = EncoderConfig {
            width: 320,
            height: 240,
            slices: 4,
            gop: 15,
            ..Default::default()
        };
        end_to_end(&cfg, 40);
    }

    #[test]
    fn drone_shaped_stream() {
        // Main profile with CABAC (veryfast), 960x720, ~2.5 Mbit/s, GOP 30, repeated headers.
        let cfg = EncoderConfig {
            preset: "veryfast".to_owned(),
            ..Default::default()
        };
        let aus = encode(61, &cfg);
        assert_eq!(&aus[30][..5], &[0, 0, 0, 1, 0x67]);
        assert_eq!(aus[0][5], 77, "profile_idc Main");
        let (d, c) = end_to_end(&cfg, 61);
        eprintln!("960x720 decode median {d:?}, convert to 101x101 median {c:?}");
    }

    /// Timing figures: `cargo test --lib video::tests::measure -- --ignored --nocapture`.
    #[test]
    #[ignore = "measurement, prints figures"]
    fn measure_decode_and_convert() {
        use super::decode::ScaleAlgorithm;
        let cfg = EncoderConfig {
            preset: "veryfast".to_owned(),
            ..Default::default()
        };
        let aus = encode(60, &cfg);
        let crop = Some(Rect::centre_square(960, 720));
        let model = Target {
            width: 101,
            height: 101,
            format: PixelFormat::Rgb24,
            crop,
        };
        let median = |mut v: Vec<Duration>| {
            v.sort();
            v[v.len() / 2]
        };
        for alg in [
            ScaleAlgorithm::FastBilinear,
            ScaleAlgorithm::Bilinear,
            ScaleAlgorithm::Area,
        ] {
            let mut dec = H264Decoder::with_algorithm(alg).unwrap();
            let (mut d, mut m, mut p, mut f) = (vec![], vec![], vec![], vec![]);
            for au in &aus {
                d.push(dec.decode(au).unwrap());
                m.push(dec.convert(&model).unwrap().1);
                p.push(dec.convert(&Target::full_rgb(160, 120)).unwrap().1);
                f.push(dec.convert(&Target::full_rgb(960, 720)).unwrap().1);
            }
            eprintln!(
                "{alg:?}: decode {:?}, 101x101 crop {:?}, 160x120 preview {:?}, 960x720 RGB {:?}",
                median(d),
                median(m),
                median(p),
                median(f)
            );
        }
    }

    #[test]
    fn lost_datagrams_cost_frames_only_until_next_idr() {
        let cfg = EncoderConfig {
            width: 320,
            height: 240,
            gop: 10,
            bitrate_kbps: 1500,
            ..Default::default()
        };
        let aus = encode(30, &cfg);
        // Drop the 2nd datagram of frame 3 (middle of the frame).
        let mut r = Reassembler::new(ReassemblerConfig::default());
        let mut out = Vec::new();
        let mut got = Vec::new();
        for (i, au) in aus.iter().enumerate() {
            for (k, d) in packetize(au, 1460).enumerate() {
                if !(i == 3 && k == 1) {
                    r.push(Instant::now(), d, &mut out);
                }
            }
            got.append(&mut out);
        }
        let mut dec = H264Decoder::new().unwrap();
        let mut waiting = false;
        let mut shown = Vec::new();
        for au in &got {
            if waiting && !au.is_idr {
                continue;
            }
            waiting = false;
            match dec.decode_to(&au.data, &Target::full_rgb(320, 240)) {
                Ok(c) => shown.push(read_test_pattern(&c.image.data, 320, 240, 320, 240, None)),
                Err(e) => {
                    eprintln!("frame {}: {e}", au.index);
                    waiting = true;
                }
            }
        }
        eprintln!("shown {shown:?}");
        assert!(dec.stats().errors >= 1, "loss detected by the decoder");
        let expect: Vec<Option<u16>> = (0..3).chain(10..30).map(Some).collect();
        assert_eq!(shown, expect);
    }
}
