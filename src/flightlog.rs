//! The flight log: one versioned JSONL file per flight with everything that crossed the program's
//! boundary (state lines, frames and their timings, predictions, controller terms, arbiter
//! decisions, commands sent, replies, keys), enough to re-run the controller offline.
//!
//! Writing never blocks the control loop: records go through a bounded channel to a writer thread;
//! when it is full the record is dropped and counted (the count is in the closing summary). The
//! writer flushes every 100 ms, so a crash loses at most that much, and every line is a complete
//! JSON object.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use serde::Serialize;

/// Format name in the header line.
pub const FORMAT: &str = "tello-yaw-flight-log";
/// Format version; bump on incompatible changes.
pub const VERSION: u32 = 1;

/// One line of the log. `t_us` is microseconds since the flight started (monotonic clock).
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Record {
    /// First line.
    Header {
        /// [`FORMAT`].
        format: &'static str,
        /// [`VERSION`].
        version: u32,
        /// Wall-clock start, seconds since the Unix epoch.
        started_unix: f64,
        /// Free-form settings (model, controller, arbiter, addresses).
        config: serde_json::Value,
    },
    /// A state line.
    State {
        /// Time.
        t_us: u64,
        /// The parsed line.
        state: crate::tello::State,
    },
    /// A decoded frame and, if it got one, its prediction.
    Frame {
        /// Time the prediction was ready.
        t_us: u64,
        /// Frame sequence number of the decoder.
        seq: u64,
        /// Arrival of the frame's last datagram.
        arrival_us: u64,
        /// Decode time, µs.
        decode_us: u64,
        /// Conversion time, µs.
        convert_us: u64,
        /// Inference time, µs.
        infer_us: u64,
        /// Normalised output, clipped.
        y: f32,
        /// Heading, degrees.
        degrees: f32,
    },
    /// One control tick.
    Control {
        /// Time the rc was handed to the link.
        t_us: u64,
        /// The mode.
        mode: crate::control::Mode,
        /// Why it hovers.
        hold: Option<crate::control::HoldReason>,
        /// The rc sent.
        rc: crate::tello::Rc,
        /// Controller terms, when the controller ran for this tick.
        terms: Option<crate::control::ControlTerms>,
        /// The frame this rc answers, if it was sent for a new prediction.
        frame_seq: Option<u64>,
        /// Last datagram of that frame -> this rc, µs.
        latency_us: Option<u64>,
        /// A one-off action.
        action: Option<crate::control::Action>,
    },
    /// Command traffic.
    Link {
        /// Time.
        t_us: u64,
        /// What happened.
        event: crate::link::LinkEvent,
    },
    /// A key press or operator request.
    Key {
        /// Time.
        t_us: u64,
        /// What.
        action: String,
        /// Refused, and why.
        refused: Option<String>,
    },
    /// A note (phase change, alarm, shutdown step).
    Note {
        /// Time.
        t_us: u64,
        /// Text.
        text: String,
    },
    /// Last line.
    Summary {
        /// Time.
        t_us: u64,
        /// The summary object.
        summary: serde_json::Value,
        /// Records dropped because the writer was behind.
        dropped_records: u64,
    },
}

/// Writer errors.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// Could not create the file.
    #[error("cannot create flight log {path}: {source}")]
    Create {
        /// Path.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
}

/// The handle the flight uses to log. Cheap to clone.
#[derive(Debug, Clone)]
pub struct FlightLog {
    tx: Option<SyncSender<Record>>,
    dropped: Arc<AtomicU64>,
}

/// Owns the writer thread.
#[derive(Debug)]
pub struct LogWriter {
    thread: Option<JoinHandle<std::io::Result<u64>>>,
    path: PathBuf,
}

impl FlightLog {
    /// A log that writes nothing.
    pub fn disabled() -> FlightLog {
        FlightLog {
            tx: None,
            dropped: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Creates `path` and starts the writer thread.
    pub fn create(path: &Path, header: Record) -> Result<(FlightLog, LogWriter), LogError> {
        if let Some(dir) = path.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        let file = File::create(path).map_err(|source| LogError::Create {
            path: path.to_owned(),
            source,
        })?;
        let (tx, rx) = sync_channel::<Record>(8192);
        let thread = std::thread::Builder::new()
            .name("flight-log".into())
            .spawn(move || -> std::io::Result<u64> {
                let mut w = BufWriter::new(file);
                let mut n = 0u64;
                let write = |w: &mut BufWriter<File>, r: &Record| -> std::io::Result<()> {
                    serde_json::to_writer(&mut *w, r).map_err(std::io::Error::other)?;
                    w.write_all(b"\n")
                };
                write(&mut w, &header)?;
                loop {
                    match rx.recv_timeout(Duration::from_millis(100)) {
                        Ok(r) => {
                            write(&mut w, &r)?;
                            n += 1;
                        }
                        Err(RecvTimeoutError::Timeout) => w.flush()?,
                        Err(RecvTimeoutError::Disconnected) => break,
                    }
                }
                w.flush()?;
                Ok(n)
            })
            .map_err(|source| LogError::Create {
                path: path.to_owned(),
                source,
            })?;
        Ok((
            FlightLog {
                tx: Some(tx),
                dropped: Arc::new(AtomicU64::new(0)),
            },
            LogWriter {
                thread: Some(thread),
                path: path.to_owned(),
            },
        ))
    }

    /// Logs a record; drops and counts it if the writer is behind. Never blocks.
    pub fn log(&self, r: Record) {
        if let Some(tx) = &self.tx {
            match tx.try_send(r) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl LogWriter {
    /// Where it writes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Waits for the writer to drain and close the file (all `FlightLog` clones must be dropped).
    pub fn finish(mut self) -> std::io::Result<u64> {
        match self.thread.take() {
            Some(t) => t
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("flight log writer panicked"))),
            None => Ok(0),
        }
    }
}

/// Reads a flight log back: one JSON value per line; a torn last line (crash) is skipped.
pub fn read(path: &Path) -> std::io::Result<Vec<serde_json::Value>> {
    let text = std::fs::read_to_string(path)?;
    Ok(text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}

/// The outcome of re-running the controller on a flight log.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Rerun {
    /// Auto decisions that answered a new frame.
    pub decisions: usize,
    /// Those whose re-computed `rc` equals the logged one.
    pub identical: usize,
    /// The first mismatch: (frame seq, logged rc, re-run rc).
    pub first_mismatch: Option<(u64, [i8; 4], [i8; 4])>,
}

/// Errors reading a log for a re-run.
#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    /// Unreadable file.
    #[error("cannot read {path}: {source}")]
    Io {
        /// Path.
        path: PathBuf,
        /// Error.
        source: std::io::Error,
    },
    /// Not a flight log of a known version.
    #[error("{0}: not a tello-yaw flight log (version {VERSION})")]
    NotALog(PathBuf),
}

/// Re-runs the controller on the logged predictions, in order, with the logged settings and the
/// logged frame times, and compares each Auto decision with the logged `rc`.
pub fn rerun_controller(path: &Path) -> Result<Rerun, RerunError> {
    use crate::control::{Controller, ControllerConfig};
    let lines = read(path).map_err(|source| RerunError::Io {
        path: path.to_owned(),
        source,
    })?;
    let header = lines
        .first()
        .filter(|h| h["type"] == "header" && h["format"] == FORMAT && h["version"] == VERSION);
    let header = header.ok_or_else(|| RerunError::NotALog(path.to_owned()))?;
    let cfg: ControllerConfig = serde_json::from_value(header["config"]["controller"].clone())
        .map_err(|_| RerunError::NotALog(path.to_owned()))?;
    let mut frames = std::collections::HashMap::new();
    for l in &lines {
        if l["type"] == "frame" {
            if let (Some(seq), Some(deg), Some(arr)) = (
                l["seq"].as_u64(),
                l["degrees"].as_f64(),
                l["arrival_us"].as_u64(),
            ) {
                frames.insert(seq, (deg as f32, arr));
            }
        }
    }
    let base = std::time::Instant::now();
    let mut ctl = Controller::new(cfg);
    let mut out = Rerun::default();
    for l in lines.iter().filter(|l| l["type"] == "control") {
        let (auto, hold) = (l["mode"] == "Auto", l["mode"] == "Hold");
        if !auto && !hold {
            // The flight's controller resets whenever Auto is not engaged (Hold keeps it engaged).
            ctl.reset();
            continue;
        }
        let Some(seq) = l["frame_seq"].as_u64() else {
            continue;
        };
        let Some(&(deg, arr)) = frames.get(&seq) else {
            continue;
        };
        let (rc, _) = ctl.update(deg, base + Duration::from_micros(arr));
        if !auto {
            continue;
        }
        let Ok(logged) = serde_json::from_value::<crate::tello::Rc>(l["rc"].clone()) else {
            continue;
        };
        out.decisions += 1;
        if rc == logged {
            out.identical += 1;
        } else if out.first_mismatch.is_none() {
            out.first_mismatch = Some((seq, logged.values(), rc.values()));
        }
    }
    Ok(out)
}
