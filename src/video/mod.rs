//! H.264 video for the Tello: from UDP datagrams to model-size RGB frames.
//!
//! Data flow: datagrams → [`annexb::Reassembler`] (pure) → [`annexb::AccessUnit`] →
//! [`pipeline::DecodeWorker`] (thread running [`decode::H264Decoder`]) → latest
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
//! - [`pipeline`]: [`pipeline::DecodeWorker`], a decode thread fed by a bounded channel of access
//!   units, publishing into a "latest frame wins" slot ([`pipeline::FrameSlot`]) the model-size
//!   RGB (default 101x101 of the centre 720x720 square), an optional preview, arrival time and
//!   timings; live counters in [`pipeline::PipelineStats`]. After a decode error it drops
//!   everything until the next IDR itself, so a lost datagram costs frames only until the next IDR.
//! - [`record`]: [`record::Recorder`] writes the received datagram payloads verbatim to
//!   `NAME.h264` plus a timing sidecar `NAME.h264.jsonl`; [`record::read_recording`] reads both
//!   back (or splits the raw file alone by NAL parsing); [`record::read_container`] demuxes any
//!   FFmpeg-readable file (e.g. `.mp4`) into Annex-B access units.

pub mod annexb;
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
