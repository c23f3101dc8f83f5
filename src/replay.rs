//! `tello-yaw replay FILE`: a recorded stream through the same decode -> preprocess -> model path
//! as live flight, headless. Decoding runs on worker threads, each the flight's one-thread
//! low-delay decoder taking whole GOPs (every IDR, with SPS+PPS in front, starts one that decodes
//! on its own); they hand model-size frames through a small bounded queue to the inference side,
//! which puts them back in stream order (all cores in use, no frame dropped). With `--realtime`
//! one decoder releases access units at their recorded arrival times (or 30 fps).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::sync_channel;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::model::contract::Normalisation;
use crate::model::history::PictureHistory;
use crate::model::preprocess::stack_to_values;
use crate::model::runtime::YawModel;
use crate::video::annexb::AccessUnit;
use crate::video::decode::{H264Decoder, PixelFormat, Rect, ScaleAlgorithm, Target};

/// Replay settings.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// The recording.
    pub file: PathBuf,
    /// Run the model on every frame.
    pub model: Option<PathBuf>,
    /// Pace at recorded timing.
    pub realtime: bool,
    /// Per-frame rows (JSONL) go here.
    pub rows: Option<PathBuf>,
    /// Skip the deblocking filter and convert with fast bilinear (the flight's `--fast-decode`).
    pub fast_decode: bool,
    /// Conversion to the model input; `None`: area (fast bilinear with `fast_decode`).
    pub scaler: Option<ScaleAlgorithm>,
    /// Decoders working in parallel, one GOP each (every IDR starts an independent GOP); each is
    /// the flight's one-thread low-delay decoder, so per-frame times stay meaningful. 1 with
    /// `realtime`.
    pub decode_threads: usize,
}

/// Replay failures.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read as H.264.
    #[error(transparent)]
    Record(#[from] crate::video::record::RecordError),
    /// The file could not be opened.
    #[error("cannot open {path}")]
    Open {
        /// Path.
        path: PathBuf,
        /// Error.
        source: std::io::Error,
    },
    /// JSON lines that are not a flight log.
    #[error(
        "{0} is JSON lines but not a tello-yaw flight log (its first line is no `{format}` header); \
         replay takes a flight log, an H.264 recording (its timing sidecar is read beside it) or a video file",
        format = crate::flightlog::FORMAT
    )]
    NotVideo(PathBuf),
    /// Nothing decodable in it.
    #[error("{0}: no frame could be decoded: {1}")]
    NothingDecoded(PathBuf, String),
    /// The model failed to load.
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    /// Writing rows failed.
    #[error("writing {path}")]
    Rows {
        /// Path.
        path: PathBuf,
        /// Error.
        source: std::io::Error,
    },
    /// The decoder could not start.
    #[error("decoder: {0}")]
    Decoder(String),
}

/// Percentiles of a duration series, ms.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Timing {
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Mean.
    pub mean_ms: f64,
}

impl Timing {
    /// From microsecond samples.
    pub fn of(us: &mut [u64]) -> Timing {
        if us.is_empty() {
            return Timing::default();
        }
        us.sort_unstable();
        let at = |p: f64| crate::numeric::rank(us.len(), p).map_or(0.0, |i| us[i] as f64 / 1000.0);
        let mean = us.iter().sum::<u64>() as f64 / us.len() as f64 / 1000.0;
        Timing {
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            mean_ms: mean,
        }
    }
}

/// The `--json` summary.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    /// The file.
    pub file: String,
    /// Whether arrival times came from a sidecar (or the container).
    pub timed: bool,
    /// Access units read.
    pub frames_read: u64,
    /// Frames decoded.
    pub frames_decoded: u64,
    /// Access units that failed to decode (counted, not fatal).
    pub decode_errors: u64,
    /// Access units skipped before the first IDR.
    pub skipped_before_idr: u64,
    /// Frame size.
    pub width: u32,
    /// Frame size.
    pub height: u32,
    /// Decode time per frame.
    pub decode: Timing,
    /// YUV -> 101x101 RGB conversion per frame.
    pub convert: Timing,
    /// Decode + conversion of the same frame: the latency from access unit to model input.
    pub to_input: Timing,
    /// Inference per frame (with a model).
    pub inference: Option<Timing>,
    /// Frames with a prediction.
    pub predictions: u64,
    /// Mean heading predicted, degrees.
    pub mean_heading_deg: Option<f64>,
    /// Wall time, s.
    pub wall_s: f64,
    /// Frames per second through the whole pipeline.
    pub fps: f64,
    /// Whether the model is untrained (predictions then mean nothing).
    pub model_trained: Option<bool>,
}

struct Decoded {
    index: u64,
    /// The model-size RGB picture, `None` when this unit could not be decoded.
    rgb: Option<Vec<u8>>,
    decode_us: u64,
    convert_us: u64,
}

/// The model's prediction for one decoded picture that arrived at `at` (since the recording's
/// start), through `history` (a model that stacks pictures gets the earlier ones); `None` if
/// the picture or the model fails.
fn predict_stacked(
    m: &mut YawModel,
    history: &mut PictureHistory,
    at: Option<Duration>,
    rgb: Vec<u8>,
    norm: Normalisation,
) -> Option<crate::model::Prediction> {
    let at = at.map_or(0, |a| a.as_micros() as u64);
    let stack = history.push(at, rgb)?;
    let x = stack_to_values(&stack, &m.contract().arch.input, norm).ok()?;
    m.predict(&x).ok()
}

/// The GOPs of `units` as index ranges: each starts at an IDR (which carries SPS+PPS and resets
/// every reference), so each decodes on its own. Units before the first IDR belong to none.
fn gops(units: &[AccessUnit<Duration>]) -> Vec<std::ops::Range<usize>> {
    let starts: Vec<usize> = (0..units.len()).filter(|&i| units[i].is_idr).collect();
    starts
        .iter()
        .enumerate()
        .map(|(k, &s)| s..starts.get(k + 1).copied().unwrap_or(units.len()))
        .collect()
}

/// What a file given to `replay` holds, told by its contents (not its name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    /// A flight log (JSON lines opening with a `tello-yaw-flight-log` header): re-run it.
    FlightLog,
    /// JSON lines of some other kind (a recording's timing sidecar, a `sim-eval` report).
    OtherJson,
    /// A raw H.264 Annex B stream (a `--record` recording, a `make-stream` file).
    RawH264,
    /// Anything else: a container for ffmpeg to open (MP4, MKV, ...).
    Container,
}

/// Tells what `path` holds from its first bytes: a JSON object opening a flight log, another
/// JSON line, an Annex B start code, or else a container.
pub fn sniff(path: &Path) -> std::io::Result<FileKind> {
    use std::io::BufRead;
    let mut r = std::io::BufReader::new(std::fs::File::open(path)?);
    let head = r.fill_buf()?;
    let start = head
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(head.len());
    let head = &head[start..];
    // An empty file goes to the recording reader, which names it as empty.
    if head.is_empty() || head.starts_with(&[0, 0, 0, 1]) || head.starts_with(&[0, 0, 1]) {
        return Ok(FileKind::RawH264);
    }
    if !head.starts_with(b"{") {
        return Ok(FileKind::Container);
    }
    let mut line = String::new();
    // A header line is short; a first line past 1 MiB is no flight log.
    std::io::Read::take(&mut r, 1 << 20).read_line(&mut line)?;
    let header = serde_json::from_str::<serde_json::Value>(&line).ok();
    Ok(match header {
        Some(h) if h["type"] == "header" && h["format"] == crate::flightlog::FORMAT => {
            FileKind::FlightLog
        }
        _ => FileKind::OtherJson,
    })
}

/// [`sniff`], a file that cannot be read as [`ReplayError::Open`].
pub fn file_kind(path: &Path) -> Result<FileKind, ReplayError> {
    sniff(path).map_err(|source| ReplayError::Open {
        path: path.to_owned(),
        source,
    })
}

/// Reads the units of a recording: a raw H.264 stream (with its timing sidecar when there is
/// one) or a container.
pub fn read_units(path: &Path) -> Result<(Vec<AccessUnit<Duration>>, bool), ReplayError> {
    match file_kind(path)? {
        FileKind::RawH264 => {
            let r = crate::video::record::read_recording(path)?;
            Ok((r.units, r.timed))
        }
        FileKind::FlightLog | FileKind::OtherJson => Err(ReplayError::NotVideo(path.to_owned())),
        FileKind::Container => Ok((crate::video::record::read_container(path)?, true)),
    }
}

/// One decoder thread of a replay: it takes whole GOPs from the shared counter, decodes them
/// (paced by the recorded arrival times when `realtime`) and sends every unit on, decoded or not.
struct DecodeJob {
    tx: std::sync::mpsc::SyncSender<Decoded>,
    units: std::sync::Arc<Vec<AccessUnit<Duration>>>,
    gops: std::sync::Arc<Vec<std::ops::Range<usize>>>,
    next_gop: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    geometry: crate::model::arch::InputGeometry,
    realtime: bool,
    scaler: ScaleAlgorithm,
    fast: bool,
}

impl DecodeJob {
    /// Decodes until the GOPs run out or the consumer hangs up: (errors, frame width, height).
    fn run(self) -> Result<(u64, u32, u32), String> {
        let mut dec = H264Decoder::with_options(self.scaler, self.fast)
            .map_err(|e| crate::exit::causes(&e))?;
        let (mut errors, mut w, mut h) = (0u64, 0, 0);
        let t0 = Instant::now();
        loop {
            let g = self
                .next_gop
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let Some(range) = self.gops.get(g) else {
                break;
            };
            for i in range.clone() {
                let au = &self.units[i];
                if self.realtime {
                    let due = t0 + au.last_arrival;
                    let now = Instant::now();
                    if due > now {
                        std::thread::sleep(due - now);
                    }
                }
                let (d, ok) = self.decode(&mut dec, i, &au.data);
                errors += u64::from(!ok);
                if let Some((fw, fh)) = dec.frame_size() {
                    (w, h) = (fw, fh);
                }
                if self.tx.send(d).is_err() {
                    return Ok((errors, w, h));
                }
            }
        }
        Ok((errors, w, h))
    }

    /// One unit decoded and converted to the network's picture (`false`: it failed).
    fn decode(&self, dec: &mut H264Decoder, index: usize, data: &[u8]) -> (Decoded, bool) {
        let mut d = Decoded {
            index: index as u64,
            rgb: None,
            decode_us: 0,
            convert_us: 0,
        };
        let Ok(t) = dec.decode(data) else {
            return (d, false);
        };
        d.decode_us = t.as_micros() as u64;
        let Some((fw, fh)) = dec.frame_size() else {
            return (d, true);
        };
        let (x, y, cw, ch) = self.geometry.camera_region(fw, fh);
        let target = Target {
            width: self.geometry.width as u32,
            height: self.geometry.height as u32,
            format: PixelFormat::Rgb24,
            crop: Some(Rect {
                x,
                y,
                width: cw,
                height: ch,
            }),
        };
        match dec.convert(&target) {
            Ok((img, t)) => {
                d.rgb = Some(img.data);
                d.convert_us = t.as_micros() as u64;
                (d, true)
            }
            Err(_) => (d, false),
        }
    }
}

/// Runs a replay.
pub fn replay(cfg: &ReplayConfig) -> Result<ReplayReport, ReplayError> {
    let (units, timed) = read_units(&cfg.file)?;
    let mut report = ReplayReport {
        file: cfg.file.display().to_string(),
        timed,
        frames_read: units.len() as u64,
        ..ReplayReport::default()
    };
    let mut model = cfg.model.as_deref().map(YawModel::load).transpose()?;
    report.model_trained = model.as_ref().map(|m| m.contract().contract.trained);
    let norm = model
        .as_ref()
        .map(|m| m.contract().contract.input.normalisation);
    // The picture the model takes (the default model's geometry when decoding alone).
    let geometry = model.as_ref().map_or_else(
        || crate::model::arch::InputGeometry::centre_square(101),
        |m| m.contract().arch.input,
    );
    let mut rows = match &cfg.rows {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(
            |source| ReplayError::Rows {
                path: p.clone(),
                source,
            },
        )?)),
        None => None,
    };
    let realtime = cfg.realtime;
    let fast = cfg.fast_decode;
    let scaler = cfg.scaler;
    let threads = cfg.decode_threads.max(1);
    // Paced replay keeps the flight's single low-delay decoder (timings per frame meaningful);
    // otherwise `threads` decoders take whole GOPs from a shared counter and the consumer puts
    // the pictures back in order.
    let workers = if realtime { 1 } else { threads.min(16) };
    let gops = gops(&units);
    let first = gops.first().map_or(units.len(), |g| g.start);
    let skipped = first as u64;
    let (tx, rx) = sync_channel::<Decoded>(8 * workers);
    let units = std::sync::Arc::new(units);
    let gops = std::sync::Arc::new(gops);
    let next_gop = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let start = Instant::now();
    let mut handles = Vec::new();
    for w in 0..workers {
        let job = DecodeJob {
            tx: tx.clone(),
            units: units.clone(),
            gops: gops.clone(),
            next_gop: next_gop.clone(),
            geometry,
            realtime,
            scaler: scaler.unwrap_or(if fast {
                ScaleAlgorithm::FastBilinear
            } else {
                ScaleAlgorithm::default()
            }),
            fast,
        };
        let h = std::thread::Builder::new()
            .name(format!("replay-decode-{w}"))
            .spawn(move || job.run())
            .map_err(|e| ReplayError::Decoder(crate::exit::causes(&e)))?;
        handles.push(h);
    }
    drop(tx);

    let (mut dec_us, mut conv_us, mut inf_us) = (Vec::new(), Vec::new(), Vec::new());
    let mut input_us = Vec::new();
    let mut heading_sum = 0.0;
    let mut history = PictureHistory::new(geometry);
    // Every unit from the first IDR on arrives once (decoded or not), possibly out of order.
    let mut waiting = std::collections::BTreeMap::new();
    let mut next = first as u64;
    let ordered = rx.into_iter().flat_map(|d| {
        waiting.insert(d.index, d);
        let mut ready = Vec::new();
        while let Some(d) = waiting.remove(&next) {
            ready.push(d);
            next += 1;
        }
        ready
    });
    for d in ordered {
        let Some(rgb) = d.rgb else {
            continue;
        };
        let convert_us = d.convert_us;
        report.frames_decoded += 1;
        dec_us.push(d.decode_us);
        conv_us.push(convert_us);
        input_us.push(d.decode_us + convert_us);
        let mut row =
            serde_json::json!({"i": d.index, "decode_us": d.decode_us, "convert_us": convert_us});
        if let (Some(m), Some(norm)) = (model.as_mut(), norm) {
            let t = Instant::now();
            // A model that stacks pictures gets the earlier ones by their recorded arrival.
            let at = units.get(d.index as usize).map(|u| u.last_arrival);
            if let Some(p) = predict_stacked(m, &mut history, at, rgb, norm) {
                inf_us.push(t.elapsed().as_micros() as u64);
                report.predictions += 1;
                heading_sum += p.degrees;
                row["y"] = serde_json::json!(p.y);
                row["degrees"] = serde_json::json!(p.degrees);
                row["confidence"] = serde_json::json!(p.confidence);
            }
        }
        if let (Some(w), Some(p)) = (rows.as_mut(), cfg.rows.as_ref()) {
            writeln!(w, "{row}").map_err(|source| ReplayError::Rows {
                path: p.clone(),
                source,
            })?;
        }
    }
    let (mut errors, mut w, mut h) = (0, 0, 0);
    for handle in handles {
        let (e, fw, fh) = handle
            .join()
            .map_err(|_| ReplayError::Decoder("decoder thread panicked".into()))?
            .map_err(ReplayError::Decoder)?;
        errors += e;
        if fw > 0 {
            (w, h) = (fw, fh);
        }
    }
    if let (Some(mut w), Some(p)) = (rows, cfg.rows.as_ref()) {
        w.flush().map_err(|source| ReplayError::Rows {
            path: p.clone(),
            source,
        })?;
    }
    report.decode_errors = errors;
    report.skipped_before_idr = skipped;
    report.width = w;
    report.height = h;
    if report.frames_decoded == 0 {
        let contents =
            crate::video::annexb::StreamContents::of(units.iter().map(|u| u.data.as_slice()));
        return Err(ReplayError::NothingDecoded(
            cfg.file.clone(),
            contents.why_undecodable(),
        ));
    }
    report.wall_s = start.elapsed().as_secs_f64();
    report.fps = report.frames_decoded as f64 / report.wall_s.max(1e-9);
    report.decode = Timing::of(&mut dec_us);
    report.convert = Timing::of(&mut conv_us);
    report.to_input = Timing::of(&mut input_us);
    if model.is_some() {
        report.inference = Some(Timing::of(&mut inf_us));
        report.mean_heading_deg =
            (report.predictions > 0).then(|| heading_sum / report.predictions as f64);
    }
    Ok(report)
}
