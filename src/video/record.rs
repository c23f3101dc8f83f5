//! Recording and replay of the raw video stream, and reading of ordinary video files.
//!
//! [`Recorder`] appends every received datagram payload verbatim to `NAME.h264` (a raw Annex-B
//! stream that ffplay plays) and writes a sidecar `NAME.h264.jsonl`: a header line
//! `{"format":"tello-yaw-video-timing","version":1}`, then one line per access unit
//! `{"i":..,"offset":..,"len":..,"t_us":..,"idr":..}` giving its byte range in the raw file and
//! the arrival time of its last datagram in microseconds since the recording started. Both files
//! are flushed at every IDR and at least once a second. [`read_recording`] reads a recording
//! back as timed access units; without a sidecar it splits the raw file with the same
//! [`Reassembler`] logic (NAL-based boundaries). [`read_container`] demuxes any file FFmpeg can
//! read (e.g. `.mp4`) into Annex-B access units, converting length-prefixed NALs with FFmpeg's
//! `h264_mp4toannexb` filter (applied by FFmpeg's raw H.264 muxer). Bad input gives a typed
//! [`RecordError`], never a panic.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ffmpeg_next as ffmpeg;

use super::annexb::{AccessUnit, Reassembler, ReassemblerConfig};

/// `format` value of the sidecar header.
pub const SIDECAR_FORMAT: &str = "tello-yaw-video-timing";
/// `version` value of the sidecar header.
pub const SIDECAR_VERSION: u32 = 1;

/// Errors of recording and reading.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// File system error.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is empty.
    #[error("{0}: empty file")]
    Empty(PathBuf),
    /// No H.264 access unit could be found.
    #[error("{0}: not an H.264 stream")]
    NotH264(PathBuf),
    /// H.264 NAL units, but no access unit a decoder can start from (the reason says what is
    /// missing: parameter sets, a keyframe).
    #[error("{0}: {1}")]
    Incomplete(PathBuf, String),
    /// The sidecar is malformed.
    #[error("{path}:{line}: bad timing sidecar: {reason}")]
    BadSidecar {
        /// The sidecar file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The sidecar points past the end of the raw file.
    #[error("{path}: truncated: access unit {index} needs bytes up to {needed}, file has {len}")]
    Truncated {
        /// The raw file.
        path: PathBuf,
        /// Sidecar entry.
        index: u64,
        /// End offset needed.
        needed: u64,
        /// File length.
        len: u64,
    },
    /// FFmpeg failed to open or demux a container.
    #[error("{path}")]
    Ffmpeg {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: ffmpeg::Error,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The sidecar path of a raw recording: `NAME.h264` → `NAME.h264.jsonl`.
#[must_use]
pub fn sidecar_path(raw: &Path) -> PathBuf {
    let mut s = raw.as_os_str().to_owned();
    s.push(".jsonl");
    PathBuf::from(s)
}

/// Position of a datagram in the raw file, carried through the reassembler as its "time".
#[derive(Debug, Clone, Copy)]
struct Pos {
    at: Instant,
    start: u64,
    end: u64,
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Header {
    format: String,
    version: u32,
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Entry {
    i: u64,
    offset: u64,
    len: u64,
    t_us: u64,
    idr: bool,
}

/// Writes a raw recording plus its timing sidecar. Feed it every datagram as received.
#[derive(Debug)]
pub struct Recorder {
    path: PathBuf,
    raw: BufWriter<File>,
    sidecar: BufWriter<File>,
    start: Instant,
    offset: u64,
    reassembler: Reassembler<Pos>,
    out: Vec<AccessUnit<Pos>>,
    units: u64,
    last_flush: Instant,
}

impl Recorder {
    /// Create (truncate) `path` and its sidecar; times are measured from `start`.
    pub fn create(path: impl AsRef<Path>, start: Instant) -> Result<Self, RecordError> {
        let path = path.as_ref().to_owned();
        let raw = File::create(&path).map_err(io_err(&path))?;
        let side_path = sidecar_path(&path);
        let side = File::create(&side_path).map_err(io_err(&side_path))?;
        let mut sidecar = BufWriter::new(side);
        let header = Header {
            format: SIDECAR_FORMAT.to_owned(),
            version: SIDECAR_VERSION,
        };
        let line = serde_json::to_string(&header).map_err(|e| io_err(&side_path)(e.into()))?;
        writeln!(sidecar, "{line}").map_err(io_err(&side_path))?;
        Ok(Self {
            path,
            raw: BufWriter::new(raw),
            sidecar,
            start,
            offset: 0,
            reassembler: Reassembler::new(ReassemblerConfig::default()),
            out: Vec::new(),
            units: 0,
            last_flush: start,
        })
    }

    /// Path of the raw file.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Access units logged in the sidecar so far.
    #[must_use]
    pub fn units(&self) -> u64 {
        self.units
    }

    /// Append one datagram payload received at `now`.
    pub fn push(&mut self, now: Instant, datagram: &[u8]) -> Result<(), RecordError> {
        self.raw.write_all(datagram).map_err(io_err(&self.path))?;
        let pos = Pos {
            at: now,
            start: self.offset,
            end: self.offset + datagram.len() as u64,
        };
        self.offset = pos.end;
        let mut out = std::mem::take(&mut self.out);
        self.reassembler.push(pos, datagram, &mut out);
        let res = self.log_units(&mut out);
        self.out = out;
        res?;
        if now.duration_since(self.last_flush) >= Duration::from_secs(1) {
            self.flush()?;
            self.last_flush = now;
        }
        Ok(())
    }

    fn log_units(&mut self, out: &mut Vec<AccessUnit<Pos>>) -> Result<(), RecordError> {
        let side_path = sidecar_path(&self.path);
        let mut idr = false;
        for au in out.drain(..) {
            let e = Entry {
                i: au.index,
                offset: au.first_arrival.start,
                len: au.last_arrival.end.saturating_sub(au.first_arrival.start),
                t_us: au
                    .last_arrival
                    .at
                    .saturating_duration_since(self.start)
                    .as_micros() as u64,
                idr: au.is_idr,
            };
            idr |= au.is_idr;
            let line = serde_json::to_string(&e).map_err(|e| io_err(&side_path)(e.into()))?;
            writeln!(self.sidecar, "{line}").map_err(io_err(&side_path))?;
            self.units += 1;
        }
        if idr {
            self.flush()?;
        }
        Ok(())
    }

    /// Flush both files to the OS.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.raw.flush().map_err(io_err(&self.path))?;
        let side_path = sidecar_path(&self.path);
        self.sidecar.flush().map_err(io_err(&side_path))
    }

    /// Log the unit in progress (if complete), flush and close.
    pub fn finish(mut self) -> Result<u64, RecordError> {
        let mut out = std::mem::take(&mut self.out);
        self.reassembler.flush(&mut out);
        self.log_units(&mut out)?;
        self.flush()?;
        Ok(self.units)
    }
}

/// A [`Recorder`] on its own thread behind a bounded queue, so that disk writes never run on
/// the task that reads the sockets. [`RecordWriter::sender`] is cheap to clone into the video
/// sink; a datagram that finds the queue full is dropped and counted, never waited for.
pub struct RecordWriter {
    tx: std::sync::mpsc::SyncSender<RecordMsg>,
    drops: std::sync::Arc<std::sync::atomic::AtomicU64>,
    handle: std::thread::JoinHandle<Result<u64, RecordError>>,
    path: PathBuf,
}

enum RecordMsg {
    Datagram(Instant, Vec<u8>),
    Finish,
}

/// The video sink's end of a [`RecordWriter`].
#[derive(Clone)]
pub struct RecordSender {
    tx: std::sync::mpsc::SyncSender<RecordMsg>,
    drops: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl RecordSender {
    /// Queues a copy of `datagram`; counts it as dropped if the queue is full. After the
    /// recording stopped (finished, or a write failed) this does nothing.
    pub fn push(&self, now: Instant, datagram: &[u8]) {
        use std::sync::mpsc::TrySendError;
        match self
            .tx
            .try_send(RecordMsg::Datagram(now, datagram.to_vec()))
        {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.drops
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        }
    }
}

/// What a finished [`RecordWriter`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordOutcome {
    /// The raw stream's path.
    pub path: PathBuf,
    /// Access units logged in the sidecar.
    pub units: u64,
    /// Datagrams dropped because the writer fell `QUEUE` datagrams behind.
    pub drops: u64,
}

impl RecordWriter {
    /// Datagrams the queue holds (~6 MB of Tello video, seconds of a stalled disk).
    pub const QUEUE: usize = 4096;

    /// Starts the writer thread for `recorder`.
    pub fn spawn(recorder: Recorder) -> Result<Self, RecordError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(Self::QUEUE);
        let path = recorder.path().to_owned();
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let mut rec = recorder;
                // On a write error the loop ends, which drops the receiver: later pushes are
                // ignored and `finish` reports the error.
                while let Ok(RecordMsg::Datagram(t, d)) = rx.recv() {
                    rec.push(t, &d)?;
                }
                rec.finish()
            })
            .map_err(io_err(&path))?;
        Ok(Self {
            tx,
            drops: Default::default(),
            handle,
            path,
        })
    }

    /// A sender for the video sink.
    pub fn sender(&self) -> RecordSender {
        RecordSender {
            tx: self.tx.clone(),
            drops: self.drops.clone(),
        }
    }

    /// Writes what is queued, closes the files and reports.
    pub fn finish(self) -> Result<RecordOutcome, RecordError> {
        // Fails only if the thread already stopped on an error, which `join` then returns.
        let _ = self.tx.send(RecordMsg::Finish);
        let units = match self.handle.join() {
            Ok(r) => r?,
            Err(_) => {
                return Err(io_err(&self.path)(std::io::Error::other(
                    "the recorder thread panicked",
                )))
            }
        };
        Ok(RecordOutcome {
            path: self.path,
            units,
            drops: self.drops.load(std::sync::atomic::Ordering::Relaxed),
        })
    }
}

/// A recording read back.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Access units; `first_arrival`/`last_arrival` are times since the recording started (from
    /// the sidecar, or `index / 30 s` when there was none).
    pub units: Vec<AccessUnit<Duration>>,
    /// Whether times came from a sidecar.
    pub timed: bool,
}

/// Nominal frame interval used when a recording has no timing information.
const NOMINAL_FRAME: Duration = Duration::from_nanos(33_333_333);

/// Read `NAME.h264` and, if present, `NAME.h264.jsonl`.
pub fn read_recording(path: impl AsRef<Path>) -> Result<Recording, RecordError> {
    let path = path.as_ref();
    let mut raw = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut raw))
        .map_err(io_err(path))?;
    if raw.is_empty() {
        return Err(RecordError::Empty(path.to_owned()));
    }
    let side = sidecar_path(path);
    let units = match File::open(&side) {
        Ok(f) => Some(read_with_sidecar(path, &raw, &side, f)?),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(io_err(&side)(e)),
    };
    let timed = units.is_some();
    let units = match units {
        Some(u) => u,
        None => split_stream(&raw),
    };
    if units.is_empty() {
        let contents = super::annexb::StreamContents::of([raw.as_slice()]);
        return Err(if contents.nal_units == 0 {
            RecordError::NotH264(path.to_owned())
        } else {
            RecordError::Incomplete(path.to_owned(), contents.why_undecodable())
        });
    }
    Ok(Recording { units, timed })
}

/// Split a raw Annex-B byte stream into access units (times = nominal 30 fps).
#[must_use]
pub fn split_stream(raw: &[u8]) -> Vec<AccessUnit<Duration>> {
    let mut r = Reassembler::<Duration>::new(ReassemblerConfig::byte_stream());
    let mut out = Vec::new();
    r.push(Duration::ZERO, raw, &mut out);
    r.flush(&mut out);
    for au in &mut out {
        let t = NOMINAL_FRAME * u32::try_from(au.index).unwrap_or(u32::MAX);
        au.first_arrival = t;
        au.last_arrival = t;
    }
    out
}

fn read_with_sidecar(
    path: &Path,
    raw: &[u8],
    side: &Path,
    f: File,
) -> Result<Vec<AccessUnit<Duration>>, RecordError> {
    let bad = |line: usize, reason: String| RecordError::BadSidecar {
        path: side.to_owned(),
        line,
        reason,
    };
    let mut lines = BufReader::new(f).lines();
    let first = lines
        .next()
        .ok_or_else(|| bad(1, "empty".to_owned()))?
        .map_err(io_err(side))?;
    let header: Header = serde_json::from_str(&first).map_err(|e| bad(1, e.to_string()))?;
    if header.format != SIDECAR_FORMAT || header.version != SIDECAR_VERSION {
        return Err(bad(
            1,
            format!("unsupported {} version {}", header.format, header.version),
        ));
    }
    let mut r = Reassembler::<Duration>::new(ReassemblerConfig::byte_stream());
    let mut out = Vec::new();
    let mut units = Vec::new();
    for (n, line) in lines.enumerate() {
        let line = line.map_err(io_err(side))?;
        if line.trim().is_empty() {
            continue;
        }
        let e: Entry = serde_json::from_str(&line).map_err(|err| bad(n + 2, err.to_string()))?;
        let end = e
            .offset
            .checked_add(e.len)
            .ok_or_else(|| bad(n + 2, "range".to_owned()))?;
        let bytes = usize::try_from(e.offset)
            .ok()
            .zip(usize::try_from(end).ok())
            .and_then(|(a, b)| raw.get(a..b))
            .ok_or(RecordError::Truncated {
                path: path.to_owned(),
                index: e.i,
                needed: end,
                len: raw.len() as u64,
            })?;
        let t = Duration::from_micros(e.t_us);
        r.push(t, bytes, &mut out);
        r.flush(&mut out);
        // One entry is one access unit; keep the recorded index, idr flag and time.
        for mut au in out.drain(..) {
            au.index = e.i;
            au.first_arrival = t;
            au.last_arrival = t;
            units.push(au);
        }
    }
    Ok(units)
}

/// Demux the first H.264 video stream of any FFmpeg-readable file (e.g. `.mp4`, `.mkv`, raw
/// `.h264`) into Annex-B access units with SPS/PPS in front of every IDR; times come from the
/// packet timestamps (relative to the first packet).
pub fn read_container(path: impl AsRef<Path>) -> Result<Vec<AccessUnit<Duration>>, RecordError> {
    let path = path.as_ref();
    let ff = |source| RecordError::Ffmpeg {
        path: path.to_owned(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(io_err(path))?;
    if meta.len() == 0 {
        return Err(RecordError::Empty(path.to_owned()));
    }
    super::ffmpeg_init().map_err(ff)?;
    let mut ictx = ffmpeg::format::input(&path).map_err(ff)?;
    let (index, time_base) = {
        let stream = ictx
            .streams()
            .best(ffmpeg::media::Type::Video)
            .ok_or_else(|| RecordError::NotH264(path.to_owned()))?;
        if stream.parameters().id() != ffmpeg::codec::Id::H264 {
            return Err(RecordError::NotH264(path.to_owned()));
        }
        (stream.index(), stream.time_base())
    };
    // FFmpeg's raw H.264 muxer inserts h264_mp4toannexb by itself when packets are
    // length-prefixed: remux into a temporary raw file and split that.
    let tmp = TempFile::new("annexb")?;
    let mut times = Vec::new();
    {
        let mut octx = ffmpeg::format::output_as(&tmp.0, "h264").map_err(ff)?;
        {
            let istream = ictx
                .stream(index)
                .ok_or_else(|| RecordError::NotH264(path.to_owned()))?;
            let mut ost = octx
                .add_stream(ffmpeg::encoder::find(ffmpeg::codec::Id::None))
                .map_err(ff)?;
            ost.set_parameters(istream.parameters());
            ost.set_time_base(time_base);
        }
        octx.write_header().map_err(ff)?;
        let out_tb = octx.stream(0).map_or(time_base, |s| s.time_base());
        for (stream, mut packet) in ictx.packets() {
            if stream.index() != index {
                continue;
            }
            let ts = packet.pts().or(packet.dts()).unwrap_or(0);
            times.push(ts);
            packet.rescale_ts(time_base, out_tb);
            packet.set_position(-1);
            packet.set_stream(0);
            packet.write(&mut octx).map_err(ff)?;
        }
        octx.write_trailer().map_err(ff)?;
    }
    let mut raw = Vec::new();
    File::open(&tmp.0)
        .and_then(|mut f| f.read_to_end(&mut raw))
        .map_err(io_err(&tmp.0))?;
    let mut units = split_stream(&raw);
    if units.is_empty() {
        return Err(RecordError::NotH264(path.to_owned()));
    }
    let t0 = times.iter().copied().min().unwrap_or(0);
    let tb = f64::from(time_base);
    // Packets come in decode order; without B-frames that is the order of the units.
    let offset = times.len().saturating_sub(units.len());
    for (k, au) in units.iter_mut().enumerate() {
        if let Some(ts) = times.get(k + offset) {
            let secs = ((ts - t0) as f64 * tb).max(0.0);
            let t = Duration::from_secs_f64(secs);
            au.first_arrival = t;
            au.last_arrival = t;
        }
    }
    Ok(units)
}

/// A temporary file removed on drop.
struct TempFile(PathBuf);

impl TempFile {
    fn new(tag: &str) -> Result<Self, RecordError> {
        use std::sync::atomic::{AtomicU64, Ordering};
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let p =
            std::env::temp_dir().join(format!("tello-yaw-{tag}-{}-{n}.h264", std::process::id()));
        File::create(&p).map_err(io_err(&p))?;
        Ok(Self(p))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::video::decode::{H264Decoder, Target};
    use crate::video::encode::{
        packetize, read_test_pattern, test_pattern, EncoderConfig, H264Encoder,
    };

    fn encoded(n: u64) -> (EncoderConfig, Vec<Vec<u8>>, H264Encoder) {
        let cfg = EncoderConfig {
            width: 320,
            height: 240,
            gop: 10,
            ..Default::default()
        };
        let mut enc = H264Encoder::new(cfg.clone()).unwrap();
        let aus = (0..n)
            .map(|i| {
                enc.encode_rgb(&test_pattern(i, 320, 240), 320, 240)
                    .unwrap()
            })
            .collect();
        (cfg, aus, enc)
    }

    fn dir() -> PathBuf {
        let d = std::env::temp_dir().join(format!("tello-yaw-record-test-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn record(name: &str, aus: &[Vec<u8>]) -> PathBuf {
        let path = dir().join(name);
        let start = Instant::now();
        let mut rec = Recorder::create(&path, start).unwrap();
        for (i, au) in aus.iter().enumerate() {
            for d in packetize(au, 1460) {
                rec.push(start + Duration::from_millis(33 * i as u64 + 5), d)
                    .unwrap();
            }
        }
        assert_eq!(rec.finish().unwrap(), aus.len() as u64);
        path
    }

    #[test]
    fn recording_round_trip_with_sidecar() {
        let (_, aus, _) = encoded(25);
        let path = record("a.h264", &aus);
        let raw = std::fs::read(&path).unwrap();
        assert_eq!(raw, aus.concat(), "payload stored exactly as received");
        let side = std::fs::read_to_string(sidecar_path(&path)).unwrap();
        assert!(side.starts_with("{\"format\":\"tello-yaw-video-timing\",\"version\":1}\n"));
        let rec = read_recording(&path).unwrap();
        assert!(rec.timed);
        assert_eq!(rec.units.len(), 25);
        for (i, u) in rec.units.iter().enumerate() {
            assert_eq!(u.data, aus[i]);
            assert_eq!(u.index, i as u64);
            assert_eq!(u.is_idr, i % 10 == 0);
            assert_eq!(u.last_arrival, Duration::from_millis(33 * i as u64 + 5));
        }
        // Without the sidecar: same units, nominal times.
        std::fs::remove_file(sidecar_path(&path)).unwrap();
        let rec = read_recording(&path).unwrap();
        assert!(!rec.timed);
        let data: Vec<Vec<u8>> = rec.units.into_iter().map(|u| u.data).collect();
        assert_eq!(data, aus);
    }

    #[test]
    fn writer_thread_records_the_same_bytes_and_sidecar() {
        let (_, aus, _) = encoded(12);
        let direct = record("direct.h264", &aus);
        let path = dir().join("threaded.h264");
        let start = Instant::now();
        let w = RecordWriter::spawn(Recorder::create(&path, start).unwrap()).unwrap();
        let tx = w.sender();
        for (i, au) in aus.iter().enumerate() {
            for d in packetize(au, 1460) {
                tx.push(start + Duration::from_millis(33 * i as u64 + 5), d);
            }
        }
        let out = w.finish().unwrap();
        assert_eq!((out.units, out.drops), (12, 0));
        assert_eq!(
            std::fs::read(&path).unwrap(),
            std::fs::read(&direct).unwrap()
        );
        assert_eq!(
            std::fs::read(sidecar_path(&path)).unwrap(),
            std::fs::read(sidecar_path(&direct)).unwrap()
        );
        // After the end, pushes are ignored, not errors or drops.
        tx.push(start, &aus[0]);
    }

    #[test]
    fn bad_files_are_typed_errors() {
        let d = dir();
        let empty = d.join("empty.h264");
        std::fs::write(&empty, b"").unwrap();
        assert!(matches!(read_recording(&empty), Err(RecordError::Empty(_))));
        assert!(matches!(read_container(&empty), Err(RecordError::Empty(_))));
        let junk = d.join("junk.h264");
        std::fs::write(
            &junk,
            b"this is not a video at all, just some text\n".repeat(50),
        )
        .unwrap();
        assert!(matches!(
            read_recording(&junk),
            Err(RecordError::NotH264(_))
        ));
        assert!(read_container(&junk).is_err());
        assert!(matches!(
            read_recording(d.join("missing.h264")),
            Err(RecordError::Io { .. })
        ));
        // Truncated raw file with intact sidecar.
        let (_, aus, _) = encoded(12);
        let path = record("t.h264", &aus);
        let raw = std::fs::read(&path).unwrap();
        std::fs::write(&path, &raw[..raw.len() / 2]).unwrap();
        assert!(matches!(
            read_recording(&path),
            Err(RecordError::Truncated { .. })
        ));
        // Truncated raw file without sidecar: the complete units come out.
        std::fs::remove_file(sidecar_path(&path)).unwrap();
        let rec = read_recording(&path).unwrap();
        assert!(!rec.units.is_empty() && rec.units.len() < 12);
        // Broken sidecar header / line.
        let path = record("s.h264", &aus);
        std::fs::write(
            sidecar_path(&path),
            "{\"format\":\"other\",\"version\":1}\n",
        )
        .unwrap();
        assert!(matches!(
            read_recording(&path),
            Err(RecordError::BadSidecar { line: 1, .. })
        ));
        std::fs::write(
            sidecar_path(&path),
            "{\"format\":\"tello-yaw-video-timing\",\"version\":1}\n{\"i\":0,\n",
        )
        .unwrap();
        assert!(matches!(
            read_recording(&path),
            Err(RecordError::BadSidecar { line: 2, .. })
        ));
    }

    #[test]
    fn reads_mp4_into_annexb_units() {
        let (_, aus, enc) = encoded(15);
        let mp4 = dir().join("clip.mp4");
        {
            let mut octx = ffmpeg::format::output_as(&mp4, "mp4").unwrap();
            {
                let mut ost = octx
                    .add_stream(ffmpeg::encoder::find(ffmpeg::codec::Id::None))
                    .unwrap();
                ost.set_parameters(enc.parameters());
                ost.set_time_base((1, 30));
            }
            octx.write_header().unwrap();
            let tb = octx.stream(0).unwrap().time_base();
            for (i, au) in aus.iter().enumerate() {
                let mut p = ffmpeg::Packet::copy(au);
                p.set_pts(Some(i as i64));
                p.set_dts(Some(i as i64));
                if i % 10 == 0 {
                    p.set_flags(ffmpeg::codec::packet::Flags::KEY);
                }
                p.rescale_ts((1, 30), tb);
                p.set_stream(0);
                p.write_interleaved(&mut octx).unwrap();
            }
            octx.write_trailer().unwrap();
        }
        let units = read_container(&mp4).unwrap();
        assert_eq!(units.len(), 15);
        let mut dec = H264Decoder::new().unwrap();
        for (i, u) in units.iter().enumerate() {
            assert_eq!(u.is_idr, i % 10 == 0);
            assert!(u.data.starts_with(&[0, 0, 0, 1]) || u.data.starts_with(&[0, 0, 1]));
            let c = dec.decode_to(&u.data, &Target::full_rgb(320, 240)).unwrap();
            assert_eq!(
                read_test_pattern(&c.image.data, 320, 240, 320, 240, None),
                Some(i as u16)
            );
            let expect = Duration::from_secs_f64(i as f64 / 30.0);
            assert!(
                u.last_arrival.abs_diff(expect) < Duration::from_millis(2),
                "{i}"
            );
        }
    }
}
