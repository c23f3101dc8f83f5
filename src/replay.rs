//! `tello-yaw replay FILE`: a recorded stream through the same decode -> preprocess -> model path
//! as live flight, headless. Decoding runs on its own thread and hands model-size frames to the
//! inference side through a small bounded queue (both cores in use, no frame dropped). With
//! `--realtime` access units are released at their recorded arrival times (or 30 fps).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::sync_channel;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::model::preprocess::resized_to_tensor;
use crate::model::runtime::YawModel;
use crate::video::annexb::AccessUnit;
use crate::video::decode::{Converter, H264Decoder, PixelFormat, Rect, ScaleAlgorithm, Target};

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
    /// FFmpeg frame threads (1 = the flight's low-delay decoder; per-frame decode times are only
    /// meaningful then).
    pub decode_threads: usize,
}

/// Replay failures.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read as H.264.
    #[error(transparent)]
    Record(#[from] crate::video::record::RecordError),
    /// Nothing decodable in it.
    #[error(
        "{0}: no frame could be decoded (not an H.264 stream, or truncated before the first IDR)"
    )]
    NothingDecoded(PathBuf),
    /// The model failed to load.
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    /// Writing rows failed.
    #[error("writing {path}: {source}")]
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
        let at = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0;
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
    picture: Picture,
    decode_us: u64,
}

/// What the decode thread hands on: converted pixels (one-thread decoder: the flight's path,
/// per-frame timings meaningful), or the decoded YUV picture for the consumer to convert
/// (frame-threaded decoder: conversion overlaps the next decodes on the other core).
enum Picture {
    Rgb { data: Vec<u8>, convert_us: u64 },
    Yuv(ffmpeg_next::frame::Video),
}

/// Reads the units of any supported file.
pub fn read_units(path: &Path) -> Result<(Vec<AccessUnit<Duration>>, bool), ReplayError> {
    let raw = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("h264") || e.eq_ignore_ascii_case("264"));
    if raw {
        let r = crate::video::record::read_recording(path)?;
        Ok((r.units, r.timed))
    } else {
        Ok((crate::video::record::read_container(path)?, true))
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
    let threads = cfg.decode_threads.max(1);
    let (tx, rx) = sync_channel::<Decoded>(4);
    let start = Instant::now();
    let decoder = std::thread::Builder::new()
        .name("replay-decode".into())
        .spawn(move || -> Result<(u64, u64, u32, u32, u64), String> {
            let alg = if fast {
                ScaleAlgorithm::FastBilinear
            } else {
                ScaleAlgorithm::default()
            };
            let mut dec =
                H264Decoder::with_threads(alg, fast, threads).map_err(|e| e.to_string())?;
            let mut target = None;
            let (mut errors, mut skipped, mut seen_idr) = (0u64, 0u64, false);
            let mut pending = std::collections::VecDeque::new();
            let (mut w, mut h) = (0, 0);
            let t0 = Instant::now();
            for (i, au) in units.iter().enumerate() {
                if realtime {
                    let due = t0 + au.last_arrival;
                    let now = Instant::now();
                    if due > now {
                        std::thread::sleep(due - now);
                    }
                }
                if !seen_idr && !au.is_idr {
                    skipped += 1;
                    continue;
                }
                seen_idr = true;
                use crate::video::decode::DecodeError;
                // A frame-threaded decoder returns pictures `threads - 1` units late, in decode
                // order (no B-frames): `pending` maps each picture to its access unit.
                let decode = match dec.decode(&au.data) {
                    Ok(d) => {
                        pending.push_back(i as u64);
                        d
                    }
                    // Still filling up: not an error.
                    Err(DecodeError::NoPicture) if threads > 1 => {
                        pending.push_back(i as u64);
                        continue;
                    }
                    Err(DecodeError::Damaged) if threads > 1 => {
                        pending.push_back(i as u64);
                        pending.pop_front();
                        errors += 1;
                        continue;
                    }
                    Err(_) => {
                        errors += 1;
                        continue;
                    }
                };
                let index = if threads > 1 {
                    pending.pop_front().unwrap_or(i as u64)
                } else {
                    i as u64
                };
                let Some((fw, fh)) = dec.frame_size() else {
                    continue;
                };
                (w, h) = (fw, fh);
                let target = *target.get_or_insert(Target {
                    width: 101,
                    height: 101,
                    format: PixelFormat::Rgb24,
                    crop: Some(Rect::centre_square(fw, fh)),
                });
                let picture = if threads > 1 {
                    match dec.take_frame() {
                        Some(f) => Picture::Yuv(f),
                        None => continue,
                    }
                } else {
                    match dec.convert(&target) {
                        Ok((img, convert)) => Picture::Rgb {
                            data: img.data,
                            convert_us: convert.as_micros() as u64,
                        },
                        Err(_) => {
                            errors += 1;
                            continue;
                        }
                    }
                };
                let d = Decoded {
                    index,
                    picture,
                    decode_us: decode.as_micros() as u64,
                };
                if tx.send(d).is_err() {
                    break;
                }
            }
            if threads > 1 && target.is_some() {
                let mut next = units.len() as u64;
                for f in dec.drain().unwrap_or_default() {
                    let index = pending.pop_front().unwrap_or_else(|| {
                        next += 1;
                        next - 1
                    });
                    let d = Decoded {
                        index,
                        picture: Picture::Yuv(f),
                        decode_us: 0,
                    };
                    if tx.send(d).is_err() {
                        break;
                    }
                }
            }
            Ok((errors, skipped, w, h, 0))
        })
        .map_err(|e| ReplayError::Decoder(e.to_string()))?;

    let (mut dec_us, mut conv_us, mut inf_us) = (Vec::new(), Vec::new(), Vec::new());
    let mut heading_sum = 0.0;
    let mut converter = Converter::new(if fast {
        ScaleAlgorithm::FastBilinear
    } else {
        ScaleAlgorithm::default()
    });
    let mut convert_errors = 0u64;
    for d in rx {
        let (rgb, convert_us) = match d.picture {
            Picture::Rgb { data, convert_us } => (data, convert_us),
            Picture::Yuv(f) => {
                let target = Target {
                    width: 101,
                    height: 101,
                    format: PixelFormat::Rgb24,
                    crop: Some(Rect::centre_square(f.width(), f.height())),
                };
                match converter.convert(&f, &target) {
                    Ok((img, t)) => (img.data, t.as_micros() as u64),
                    Err(_) => {
                        convert_errors += 1;
                        continue;
                    }
                }
            }
        };
        report.frames_decoded += 1;
        dec_us.push(d.decode_us);
        conv_us.push(convert_us);
        let mut row =
            serde_json::json!({"i": d.index, "decode_us": d.decode_us, "convert_us": convert_us});
        if let (Some(m), Some(norm)) = (model.as_mut(), norm) {
            let t = Instant::now();
            if let Ok(p) = resized_to_tensor(&rgb, norm).and_then(|x| m.predict(x.as_slice())) {
                inf_us.push(t.elapsed().as_micros() as u64);
                report.predictions += 1;
                heading_sum += p.degrees;
                row["y"] = serde_json::json!(p.y);
                row["degrees"] = serde_json::json!(p.degrees);
            }
        }
        if let (Some(w), Some(p)) = (rows.as_mut(), cfg.rows.as_ref()) {
            writeln!(w, "{row}").map_err(|source| ReplayError::Rows {
                path: p.clone(),
                source,
            })?;
        }
    }
    let (errors, skipped, w, h, _) = decoder
        .join()
        .map_err(|_| ReplayError::Decoder("decoder thread panicked".into()))?
        .map_err(ReplayError::Decoder)?;
    if let (Some(mut w), Some(p)) = (rows, cfg.rows.as_ref()) {
        w.flush().map_err(|source| ReplayError::Rows {
            path: p.clone(),
            source,
        })?;
    }
    report.decode_errors = errors + convert_errors;
    report.skipped_before_idr = skipped;
    report.width = w;
    report.height = h;
    if report.frames_decoded == 0 {
        return Err(ReplayError::NothingDecoded(cfg.file.clone()));
    }
    report.wall_s = start.elapsed().as_secs_f64();
    report.fps = report.frames_decoded as f64 / report.wall_s.max(1e-9);
    report.decode = Timing::of(&mut dec_us);
    report.convert = Timing::of(&mut conv_us);
    if model.is_some() {
        report.inference = Some(Timing::of(&mut inf_us));
        report.mean_heading_deg =
            (report.predictions > 0).then(|| heading_sum / report.predictions as f64);
    }
    Ok(report)
}
