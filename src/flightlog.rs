//! The flight log: one versioned JSONL file per flight with everything that crossed the program's
//! boundary (state lines, frames and their timings, predictions, controller terms, arbiter
//! decisions, commands sent, replies, keys), and every input into the flight state machine with
//! the decisions it gave (`step` records), enough to re-run the flight offline (`replay`).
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
pub const VERSION: u32 = 3;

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
        /// The probability mass behind the heading (softmax heads); none for regression.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        confidence: Option<f32>,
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
    /// One input into the flight state machine and every decision it gave for it (since version
    /// 2; version 3: typed notes, endings and operator requests).
    Step {
        /// Time of the input.
        t_us: u64,
        /// The input.
        input: crate::control::flight::Input,
        /// The decisions.
        outputs: Vec<crate::control::flight::Output>,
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
    #[error("cannot create flight log {path}")]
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

/// The outcome of re-running the flight state machine on a flight log.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Rerun {
    /// The flight's decisions in the log: every rc, command, reconnect, request, note and
    /// ending the state machine gave.
    pub decisions: usize,
    /// Those the re-run gives again, identical and in the same place.
    pub identical: usize,
    /// Of the decisions, the rc sent.
    pub rc: usize,
    /// Of the decisions, the commands sent (takeoff, land, emergency).
    pub commands: usize,
    /// Inputs fed.
    pub inputs: usize,
    /// Records the flight lost because the log writer fell behind (a re-run may then differ).
    pub dropped_records: u64,
    /// The first difference.
    pub first_mismatch: Option<Mismatch>,
    /// Predictions fed, and the mean confidence of those that had one (binned heads; `None`
    /// for a regression head's flight, which gives none).
    pub predictions: usize,
    /// See `predictions`.
    pub mean_confidence: Option<f64>,
}

/// Where a re-run first differs from the flight.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mismatch {
    /// Time of the input, µs.
    pub t_us: u64,
    /// The input.
    pub input: String,
    /// What the flight decided (JSON).
    pub logged: String,
    /// What the re-run decides (JSON).
    pub rerun: String,
}

/// Errors reading a log for a re-run.
#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    /// Unreadable file.
    #[error("cannot read {path}")]
    Io {
        /// The log.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not a flight log.
    #[error("{0}: not a tello-yaw flight log")]
    NotALog(PathBuf),
    /// A flight log of another version.
    #[error(
        "{path}: flight log version {found}; this tello-yaw re-runs version {VERSION} \
         (version 1 logs hold no flight inputs, version 2 logs hold notes and endings as text \
         and keys instead of operator requests: record the flight again)"
    )]
    Version {
        /// The log.
        path: PathBuf,
        /// Its version.
        found: u64,
    },
    /// A damaged line.
    #[error("{path} line {line}: {why}")]
    Bad {
        /// The log.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Why.
        why: String,
    },
}

/// One `step` line as read back.
#[derive(serde::Deserialize)]
struct StepLine {
    t_us: u64,
    input: crate::control::flight::Input,
    outputs: Vec<crate::control::flight::Output>,
}

/// Re-runs the flight state machine on the inputs a flight log recorded and compares every
/// decision with the flight's.
pub fn rerun(path: &Path) -> Result<Rerun, RerunError> {
    use crate::control::flight::{Flight, FlightConfig, Input, Output};
    let text = std::fs::read_to_string(path).map_err(|source| RerunError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut lines = text.lines().enumerate();
    let header: serde_json::Value = lines
        .next()
        .and_then(|(_, l)| serde_json::from_str(l).ok())
        .filter(|h: &serde_json::Value| h["type"] == "header" && h["format"] == FORMAT)
        .ok_or_else(|| RerunError::NotALog(path.to_owned()))?;
    let found = header["version"].as_u64().unwrap_or(0);
    if found != u64::from(VERSION) {
        return Err(RerunError::Version {
            path: path.to_owned(),
            found,
        });
    }
    let cfg: FlightConfig =
        serde_json::from_value(header["config"]["flight"].clone()).map_err(|e| {
            RerunError::Bad {
                path: path.to_owned(),
                line: 1,
                why: format!("flight settings: {e}"),
            }
        })?;
    let mut flight = Flight::new(cfg);
    let mut r = Rerun::default();
    let mut conf = (0.0f64, 0usize);
    let mut out = Vec::new();
    let total = text.lines().count();
    for (i, l) in lines {
        let v: serde_json::Value = match serde_json::from_str(l) {
            Ok(v) => v,
            // A flight cut short (power, crash) leaves a partial last line.
            Err(_) if i + 1 == total => break,
            Err(e) => {
                return Err(RerunError::Bad {
                    path: path.to_owned(),
                    line: i + 1,
                    why: e.to_string(),
                })
            }
        };
        match v["type"].as_str() {
            Some("step") => {}
            Some("summary") => {
                r.dropped_records = v["dropped_records"].as_u64().unwrap_or(0);
                continue;
            }
            _ => continue,
        }
        let step: StepLine = serde_json::from_value(v).map_err(|e| RerunError::Bad {
            path: path.to_owned(),
            line: i + 1,
            why: e.to_string(),
        })?;
        out.clear();
        if let Input::Prediction { confidence, .. } = &step.input {
            r.predictions += 1;
            if let Some(c) = confidence {
                conf.0 += f64::from(*c);
                conf.1 += 1;
            }
        }
        flight.step(step.t_us, step.input.clone(), &mut out);
        r.inputs += 1;
        r.decisions += step.outputs.len();
        for o in &step.outputs {
            match o {
                Output::Rc { .. } => r.rc += 1,
                Output::Send { .. } => r.commands += 1,
                _ => {}
            }
        }
        let same = step
            .outputs
            .iter()
            .zip(&out)
            .take_while(|(a, b)| a == b)
            .count();
        r.identical += same;
        if (same < step.outputs.len() || out.len() != step.outputs.len())
            && r.first_mismatch.is_none()
        {
            let json = |o: &[Output]| serde_json::to_string(o).unwrap_or_default();
            r.first_mismatch = Some(Mismatch {
                t_us: step.t_us,
                input: serde_json::to_string(&step.input).unwrap_or_default(),
                logged: json(&step.outputs),
                rerun: json(&out),
            });
        }
    }
    r.mean_confidence = (conf.1 > 0).then(|| conf.0 / conf.1 as f64);
    Ok(r)
}
