//! `fly`: the wiring of the flight. Tasks and threads, one cancellation token, and the shutdown
//! order that leaves the drone safe.
//!
//! ```text
//! link task (tokio) --video datagrams--> reassembler --AUs--> decode thread --latest frame-->
//!   inference thread --latest prediction + notify--> control loop (tokio) --rc--> link task
//! keyboard thread --actions--> control loop;  control loop --status--> TUI task
//! ```
//!
//! The control loop sends `rc` at once for every new prediction in Auto (low latency), and
//! otherwise at the fixed rate `rc_hz`, whatever the mode. Shutdown, on quit, Ctrl-C, mission end,
//! an error or a panic of the control loop, is always: `rc 0 0 0 0`, then `land` if airborne,
//! then `streamoff`, then the link closes, then the terminal is restored.

mod tui;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;
use tokio::sync::{mpsc, watch, Notify};
use tokio_util::sync::CancellationToken;

use crate::control::{
    Action, Arbiter, ArbiterConfig, Controller, ControllerConfig, Inputs, Mode, Request,
};
use crate::flightlog::{FlightLog, LogWriter, Record};
use crate::link::{Link, LinkConfig, LinkError, VideoSink};
use crate::model::preprocess::resized_to_tensor;
use crate::model::runtime::YawModel;
use crate::tello::command::Command;
use crate::tello::Rc;
use crate::ui::keymap::Action as Key;
use crate::video::annexb::{Reassembler, ReassemblerConfig};
use crate::video::pipeline::{DecodeWorker, FrameSlot, PipelineConfig};
use crate::video::record::{RecordWriter, Recorder};

/// A scripted flight for tests and automation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mission {
    /// Seconds of Auto between takeoff and landing.
    pub auto_for: Duration,
}

/// Everything `fly` needs.
#[derive(Debug, Clone)]
pub struct FlyConfig {
    /// Addresses and session timing.
    pub link: LinkConfig,
    /// ONNX model with its sidecar.
    pub model: PathBuf,
    /// Controller.
    pub controller: ControllerConfig,
    /// Arbiter thresholds.
    pub arbiter: ArbiterConfig,
    /// Fixed `rc` rate, Hz.
    pub rc_hz: f64,
    /// Flight log path (JSONL), if any.
    pub log_path: Option<PathBuf>,
    /// Headless scripted mission; `None` with `tui` = interactive.
    pub mission: Option<Mission>,
    /// Run the terminal UI.
    pub tui: bool,
    /// Skip the deblocking filter, fast-bilinear scaling (lower latency).
    pub fast_decode: bool,
    /// Panic the control loop after this long (tests of the panic path only).
    pub panic_after: Option<Duration>,
}

/// The flight's outcome (`--json`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct FlightSummary {
    /// Frames decoded.
    pub frames_decoded: u64,
    /// Frames with a prediction.
    pub frames_predicted: u64,
    /// Decode errors.
    pub decode_errors: u64,
    /// Fraction of decoded frames with a prediction.
    pub predicted_fraction: f64,
    /// `rc` datagrams sent.
    pub rc_sent: u64,
    /// Mean `rc` rate while in control, Hz.
    pub rc_rate_hz: f64,
    /// Seconds spent in Auto.
    pub auto_seconds: f64,
    /// Last datagram of a frame -> its `rc` sent, p50, ms.
    pub latency_p50_ms: Option<f64>,
    /// Same, p99.
    pub latency_p99_ms: Option<f64>,
    /// Samples behind the latency figures.
    pub latency_samples: usize,
    /// True if the drone was commanded to land and confirmed (or never took off).
    pub landed: bool,
    /// Peak resident memory of the process, MB.
    pub peak_rss_mb: Option<f64>,
    /// The flight log.
    pub log: Option<String>,
    /// The raw video recording.
    pub recording: Option<String>,
    /// Video datagrams left out of the recording because its writer thread fell behind.
    pub recording_drops: u64,
    /// The link's counters.
    pub link: crate::link::LinkSnapshot,
    /// The shutdown steps as carried out.
    pub shutdown: Vec<String>,
    /// Why the flight ended.
    pub ended_by: String,
    /// The error that ended the flight, if one did.
    pub error: Option<String>,
    /// Damaged (concealed) pictures among the decoded frames.
    pub frames_damaged: u64,
    /// The model flown (`built-in:yaw.onnx` for the one compiled into the binary).
    pub model: String,
    /// Its sha256.
    pub model_sha256: String,
    /// Video datagrams the kernel dropped for a full receive buffer on our video socket
    /// (Linux `SO_RXQ_OVFL`; also in `link`).
    pub video_socket_drops: u64,
    /// The video socket's receive buffer as granted.
    pub video_socket: Option<crate::link::VideoSocketInfo>,
    /// System-wide UDP `RcvbufErrors` (`/proc/net/snmp`) when the flight started...
    pub udp_rcvbuf_errors_before: Option<u64>,
    /// ...and when it ended (other programs' sockets count too).
    pub udp_rcvbuf_errors_after: Option<u64>,
}

/// Flight phase as the client knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Phase {
    /// On the ground.
    Grounded,
    /// `takeoff` sent, no reply yet.
    TakingOff,
    /// In the air.
    Flying,
    /// `land` sent, no reply yet.
    Landing,
}

/// The newest prediction.
#[derive(Debug, Clone, Copy)]
struct PredSample {
    seq: u64,
    arrival: Instant,
    y: f32,
    degrees: f32,
}

#[derive(Default)]
struct Shared {
    pred: Mutex<Option<PredSample>>,
    notify: Notify,
    predicted: AtomicU64,
    airborne: AtomicBool,
}

/// What the control loop publishes to the UI.
#[derive(Debug, Clone)]
pub(crate) struct Status {
    pub mode: Mode,
    pub hold: Option<&'static str>,
    pub phase: Phase,
    pub rc: Rc,
    pub forward: i8,
    pub manual_speed: i8,
    pub prediction: Option<(f32, f32, Instant)>,
    pub latency_p50_ms: Option<f32>,
    pub emergency_armed: bool,
    pub show_help: bool,
    pub log: Vec<(crate::ui::view::LogLevel, String)>,
}

fn micros(t0: Instant, t: Instant) -> u64 {
    t.saturating_duration_since(t0).as_micros() as u64
}

fn now() -> Instant {
    tokio::time::Instant::now().into_std()
}

/// Peak resident set size from /proc (Linux), MB.
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// The `p`-quantile of ascending microsecond samples, in milliseconds.
fn percentile(sorted_us: &[u64], p: f64) -> Option<f64> {
    crate::numeric::rank(sorted_us.len(), p).map(|i| sorted_us[i] as f64 / 1000.0)
}

/// Runs a flight. Always ends with the drone commanded safe.
pub async fn fly(cfg: FlyConfig, cancel: CancellationToken) -> anyhow::Result<FlightSummary> {
    let (summary, result) = fly_report(cfg, cancel).await?;
    result.map(|()| summary)
}

/// [`fly`], but a flight that started and then failed still returns its summary (with
/// `error` set) next to the error; the outer error is for a flight that never started.
pub async fn fly_report(
    cfg: FlyConfig,
    cancel: CancellationToken,
) -> anyhow::Result<(FlightSummary, anyhow::Result<()>)> {
    cfg.controller
        .validate()
        .map_err(anyhow::Error::msg)
        .context("controller settings")?;
    if !(1.0..=100.0).contains(&cfg.rc_hz) {
        return Err(anyhow::Error::new(crate::exit::UsageError(format!(
            "--rc-hz must be within 1..=100, got {}",
            cfg.rc_hz
        ))));
    }
    let mut model = YawModel::load(&cfg.model)
        .with_context(|| format!("loading model {}", cfg.model.display()))?;
    let trained = model.contract().contract.trained;
    let model_name = model.contract().onnx_path.display().to_string();
    let model_sha256 = model.contract().sha256.clone();
    let model_warnings = model.contract().warnings.clone();
    for w in &model_warnings {
        tracing::warn!("model: {w}");
    }
    let norm = model.contract().contract.input.normalisation;
    let t0 = now();

    let (log, writer): (FlightLog, Option<LogWriter>) = match &cfg.log_path {
        Some(p) => {
            let header = Record::Header {
                format: crate::flightlog::FORMAT,
                version: crate::flightlog::VERSION,
                started_unix: std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64()),
                config: serde_json::json!({
                    "drone": cfg.link.drone.to_string(),
                    "model": cfg.model.display().to_string(),
                    "model_sha256": model.contract().sha256,
                    "model_trained": trained,
                    "controller": cfg.controller,
                    "arbiter": format!("{:?}", cfg.arbiter),
                    "rc_hz": cfg.rc_hz,
                }),
            };
            let (l, w) = FlightLog::create(p, header)?;
            (l, Some(w))
        }
        None => (FlightLog::disabled(), None),
    };

    // Video: reassembly on the link task, decoding on its own thread.
    let mut pipeline = PipelineConfig {
        fast_decode: cfg.fast_decode,
        publish_damaged: true,
        ..PipelineConfig::default()
    };
    if cfg.fast_decode {
        pipeline.algorithm = crate::video::decode::ScaleAlgorithm::FastBilinear;
    }
    let worker = DecodeWorker::spawn(pipeline).context("starting the decoder")?;
    let slot: Arc<FrameSlot> = worker.slot();
    let sender = worker.sender();
    // Lossy Wi-Fi: drop only damaged units and let the decoder conceal (docs/SAFETY.md).
    let mut reasm = Reassembler::new(ReassemblerConfig {
        lenient: true,
        ..ReassemblerConfig::default()
    });
    let mut aus = Vec::new();
    // The raw stream, exactly as received, next to the flight log.
    let recorder = match &cfg.log_path {
        Some(p) => {
            let path = p.with_extension("h264");
            let r = Recorder::create(&path, t0)
                .with_context(|| format!("creating {}", path.display()))?;
            // Disk writes on their own thread, not on the link task that calls the sink.
            Some(RecordWriter::spawn(r).with_context(|| format!("recording {}", path.display()))?)
        }
        None => None,
    };
    let rec = recorder.as_ref().map(RecordWriter::sender);
    let sink: VideoSink = Box::new(move |t: Instant, d: &[u8]| {
        if let Some(r) = &rec {
            r.push(t, d);
        }
        reasm.push(t, d, &mut aus);
        for au in aus.drain(..) {
            let _ = sender.submit(au);
        }
    });
    let udp_rcvbuf_errors_before = crate::link::video_rx::kernel_udp_rcvbuf_errors();
    let link = Link::start(cfg.link.clone(), Some(sink))
        .await
        .context("opening the UDP link")?;

    // Inference thread: latest frame in, latest prediction out.
    let shared = Arc::new(Shared::default());
    let stop = Arc::new(AtomicBool::new(false));
    let inference = {
        let (slot, shared, stop, log) = (slot.clone(), shared.clone(), stop.clone(), log.clone());
        std::thread::Builder::new()
            .name("inference".into())
            .spawn(move || {
                let mut last = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    let Some(f) = slot.wait_newer(last, Duration::from_millis(100)) else {
                        continue;
                    };
                    last = f.seq;
                    let started = Instant::now();
                    let pred = resized_to_tensor(&f.model.data, norm)
                        .and_then(|t| model.predict(t.as_slice()));
                    let infer = started.elapsed();
                    match pred {
                        Ok(p) => {
                            let s = PredSample {
                                seq: f.seq,
                                arrival: f.last_arrival,
                                y: p.y,
                                degrees: p.degrees as f32,
                            };
                            if let Ok(mut g) = shared.pred.lock() {
                                *g = Some(s);
                            }
                            shared.predicted.fetch_add(1, Ordering::Relaxed);
                            shared.notify.notify_one();
                            log.log(Record::Frame {
                                t_us: micros(t0, Instant::now()),
                                seq: f.seq,
                                arrival_us: micros(t0, f.last_arrival),
                                decode_us: f.decode.as_micros() as u64,
                                convert_us: f.convert.as_micros() as u64,
                                infer_us: infer.as_micros() as u64,
                                y: p.y,
                                degrees: p.degrees as f32,
                            });
                        }
                        Err(e) => tracing::warn!(%e, "inference failed on a frame"),
                    }
                }
            })?
    };

    // Link traffic -> flight log.
    let log_task = {
        let mut ev = link.events();
        let mut st = link.state();
        let log = log.clone();
        let cancel = cancel.clone();
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = cancel.cancelled() => break,
                    e = ev.recv() => match e {
                        Ok(event) => log.log(Record::Link { t_us: micros(t0, now()), event }),
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                        Err(_) => break,
                    },
                    r = st.changed() => {
                        if r.is_err() { break; }
                        let s = st.borrow_and_update().as_ref().map(|s| (s.at, s.state.clone()));
                        if let Some((at, state)) = s {
                            log.log(Record::State { t_us: micros(t0, at), state });
                        }
                    }
                }
            }
        })
    };

    let (status_tx, status_rx) = watch::channel(None::<Status>);
    let (key_tx, key_rx) = mpsc::channel::<Key>(64);
    let ui = if cfg.tui {
        Some(tui::spawn(
            tui::UiInputs {
                link: link.clone(),
                slot: slot.clone(),
                video_stats: worker.stats_handle(),
                status: status_rx,
                model_trained: trained,
            },
            key_tx.clone(),
            cancel.clone(),
        )?)
    } else {
        None
    };

    // SDK mode and video.
    let mut summary = FlightSummary {
        model: model_name,
        model_sha256,
        ..FlightSummary::default()
    };
    let setup = async {
        link.enter_sdk(cfg.link.connect_attempts)
            .await
            .with_context(|| format!("no answer from the drone at {}", cfg.link.drone))?;
        // `streamon` is idempotent: a lost reply is worth another try.
        let mut tries = 0;
        loop {
            tries += 1;
            match link.send(Command::StreamOn).await {
                Ok(_) => break,
                Err(e) if tries < 3 => tracing::warn!(%e, "streamon, trying again"),
                Err(e) => return Err(e).context("streamon"),
            }
        }
        link.set_in_control(true).await;
        anyhow::Ok(())
    };
    let setup_result = tokio::select! {
        r = setup => r,
        _ = cancel.cancelled() => Err(anyhow::anyhow!("cancelled during connection")),
    };

    let mut latencies = Vec::new();
    let result = match setup_result {
        Ok(()) => {
            let mut ctl = ControlLoop::new(
                &cfg,
                link.clone(),
                shared.clone(),
                slot.clone(),
                log.clone(),
                t0,
                status_tx,
            );
            // In the log pane (and the flight log), not only in the diagnostics file.
            for w in &model_warnings {
                ctl.say(crate::ui::view::LogLevel::Warn, format!("model: {w}"));
            }
            let handle =
                tokio::spawn(ctl.run(key_rx, cancel.clone(), cfg.mission, cfg.panic_after));
            match handle.await {
                Ok(out) => {
                    latencies = out.latencies;
                    summary.auto_seconds = out.auto_seconds;
                    summary.rc_rate_hz = out.rc_rate_hz;
                    summary.ended_by = out.ended_by;
                    out.result
                }
                Err(e) if e.is_panic() => {
                    summary.ended_by = "panic in the control loop".into();
                    Err(anyhow::anyhow!("the control loop panicked"))
                }
                Err(e) => Err(anyhow::anyhow!("control loop: {e}")),
            }
        }
        Err(e) => {
            summary.ended_by = "setup failed".into();
            Err(e)
        }
    };

    // The shutdown order. Runs whatever happened above.
    summary.shutdown =
        safe_shutdown(&link, shared.airborne.load(Ordering::Relaxed), &log, t0).await;
    summary.landed = !shared.airborne.load(Ordering::Relaxed)
        || summary
            .shutdown
            .iter()
            .any(|s| s == "land: ok" || s == "land: the drone reports it is on the ground");
    cancel.cancel();
    if let Some(ui) = ui {
        ui.join().await;
    }
    stop.store(true, Ordering::Relaxed);
    let _ = inference.join();
    let _ = log_task.await;
    let vstats = worker.shutdown().unwrap_or_default();
    if let Some(r) = recorder {
        match r.finish() {
            Ok(o) => {
                summary.recording = Some(format!("{} ({} frames)", o.path.display(), o.units));
                summary.recording_drops = o.drops;
            }
            Err(e) => tracing::warn!(%e, "recording could not be completed"),
        }
    }

    latencies.sort_unstable();
    summary.frames_decoded = vstats.frames;
    summary.decode_errors = vstats.decode_errors;
    summary.frames_damaged = vstats.damaged;
    summary.error = result.as_ref().err().map(|e| format!("{e:#}"));
    summary.frames_predicted = shared.predicted.load(Ordering::Relaxed);
    summary.predicted_fraction = if vstats.frames > 0 {
        summary.frames_predicted as f64 / vstats.frames as f64
    } else {
        0.0
    };
    summary.latency_p50_ms = percentile(&latencies, 0.5);
    summary.latency_p99_ms = percentile(&latencies, 0.99);
    summary.latency_samples = latencies.len();
    summary.link = link.counters();
    summary.rc_sent = summary.link.session.rc_sent;
    summary.video_socket_drops = summary.link.video_socket_drops;
    summary.video_socket = link.video_socket();
    summary.udp_rcvbuf_errors_before = udp_rcvbuf_errors_before;
    summary.udp_rcvbuf_errors_after = crate::link::video_rx::kernel_udp_rcvbuf_errors();
    summary.peak_rss_mb = peak_rss_mb();
    summary.log = writer.as_ref().map(|w| w.path().display().to_string());
    log.log(Record::Summary {
        t_us: micros(t0, now()),
        summary: serde_json::to_value(&summary).unwrap_or_default(),
        dropped_records: log.dropped(),
    });
    drop(log);
    if let Some(w) = writer {
        if let Err(e) = w.finish() {
            tracing::warn!(%e, "flight log could not be completed");
        }
    }
    Ok((summary, result))
}

/// `rc 0 0 0 0`, then `land` if airborne, then `streamoff`, then close the link.
pub async fn safe_shutdown(
    link: &Link,
    airborne: bool,
    log: &FlightLog,
    t0: Instant,
) -> Vec<String> {
    let mut steps = Vec::new();
    let note = |s: String, steps: &mut Vec<String>| {
        log.log(Record::Note {
            t_us: micros(t0, now()),
            text: format!("shutdown: {s}"),
        });
        steps.push(s);
    };
    let _ = link.rc(Rc::HOVER);
    note("rc 0 0 0 0".into(), &mut steps);
    if airborne {
        match link.send(Command::Land).await {
            Ok(_) => note("land: ok".into(), &mut steps),
            Err(e) => {
                note(format!("land: {e}"), &mut steps);
                // One more try: `land` on a landed drone is harmless, a flying one must come down.
                match link.send(Command::Land).await {
                    Ok(_) => note("land: ok".into(), &mut steps),
                    Err(e) => {
                        note(format!("land again: {e}"), &mut steps);
                        let down = link.state().borrow().as_ref().is_some_and(|s| {
                            s.at.elapsed() < Duration::from_secs(1)
                                && s.state.tof.is_some_and(|t| t <= 15)
                        });
                        if down {
                            note(
                                "land: the drone reports it is on the ground".into(),
                                &mut steps,
                            );
                        }
                    }
                }
            }
        }
    }
    link.set_in_control(false).await;
    match tokio::time::timeout(Duration::from_secs(3), link.send(Command::StreamOff)).await {
        Ok(Ok(_)) => note("streamoff: ok".into(), &mut steps),
        Ok(Err(e)) => note(format!("streamoff: {e}"), &mut steps),
        Err(_) => note("streamoff: no reply".into(), &mut steps),
    }
    // Let the link task flush, then stop it.
    tokio::time::sleep(Duration::from_millis(20)).await;
    link.close();
    note("link closed".into(), &mut steps);
    steps
}

struct LoopOutput {
    result: anyhow::Result<()>,
    latencies: Vec<u64>,
    auto_seconds: f64,
    rc_rate_hz: f64,
    ended_by: String,
}

struct ControlLoop {
    link: Link,
    shared: Arc<Shared>,
    slot: Arc<FrameSlot>,
    log: FlightLog,
    t0: Instant,
    status: watch::Sender<Option<Status>>,
    controller: Controller,
    arbiter: Arbiter,
    period: Duration,
    phase: Phase,
    airborne_since: Option<Instant>,
    manual_speed: i8,
    emergency_armed: Option<Instant>,
    show_help: bool,
    lines: Vec<(crate::ui::view::LogLevel, String)>,
    land_attempts: u32,
    /// Since when fresh state lines say the drone is on the ground while we think it flies.
    down_since: Option<Instant>,
    up_since: Option<Instant>,
    /// Why the arbiter last landed on its own (battery, link, video, flight time).
    safety_landing: Option<crate::control::arbiter::LandCause>,
    /// A `command` (+ `streamon`) sent to bring a lost link back is under way.
    reconnecting: Arc<AtomicBool>,
    last_reconnect: Option<Instant>,
}

/// Land is re-sent this many times while the drone still reports being in the air.
const MAX_LAND_ATTEMPTS: u32 = 5;

type Done = (Action, Result<(), LinkError>);

impl ControlLoop {
    fn new(
        cfg: &FlyConfig,
        link: Link,
        shared: Arc<Shared>,
        slot: Arc<FrameSlot>,
        log: FlightLog,
        t0: Instant,
        status: watch::Sender<Option<Status>>,
    ) -> ControlLoop {
        ControlLoop {
            link,
            shared,
            slot,
            log,
            t0,
            status,
            controller: Controller::new(cfg.controller),
            arbiter: Arbiter::new(cfg.arbiter),
            period: Duration::from_secs_f64(1.0 / cfg.rc_hz),
            phase: Phase::Grounded,
            airborne_since: None,
            manual_speed: 40,
            emergency_armed: None,
            show_help: false,
            lines: Vec::new(),
            land_attempts: 0,
            down_since: None,
            up_since: None,
            safety_landing: None,
            reconnecting: Arc::new(AtomicBool::new(false)),
            last_reconnect: None,
        }
    }

    /// Fresh state (younger than 1 s) saying the drone sits on the ground.
    fn state_says_down(&self, now: Instant) -> bool {
        let st = self.link.state();
        let st = st.borrow();
        st.as_ref().is_some_and(|s| {
            now.saturating_duration_since(s.at) < Duration::from_secs(1)
                && s.state.tof.is_some_and(|t| t <= 15)
                && s.state.h.is_none_or(|h| h <= 5)
        })
    }

    /// The drone says it is down while we think it flies (it landed by itself, crashed,
    /// rebooted, or our `land` reply was lost): after 1.5 s of agreeing state lines, believe it.
    fn check_ground_truth(&mut self, now: Instant) {
        // Taking off and the height sensor says it is up: do not wait for a reply that may be lost.
        if self.phase == Phase::TakingOff {
            let st = self.link.state();
            let high = st.borrow().as_ref().is_some_and(|s| {
                now.saturating_duration_since(s.at) < Duration::from_millis(500)
                    && s.state.tof.is_some_and(|t| t > 50)
            });
            drop(st);
            if high {
                let since = *self.up_since.get_or_insert(now);
                if now.saturating_duration_since(since) >= Duration::from_secs(1) {
                    self.up_since = None;
                    self.say(
                        crate::ui::view::LogLevel::Info,
                        "the drone reports it is in the air".into(),
                    );
                    self.set_phase(Phase::Flying);
                }
            } else {
                self.up_since = None;
            }
            return;
        }
        let up = matches!(self.phase, Phase::Flying | Phase::Landing);
        if !up || !self.state_says_down(now) {
            self.down_since = None;
            return;
        }
        let since = *self.down_since.get_or_insert(now);
        if now.saturating_duration_since(since) >= Duration::from_millis(1500) {
            self.say(
                crate::ui::view::LogLevel::Warn,
                "the drone reports it is on the ground".into(),
            );
            self.down_since = None;
            self.set_phase(Phase::Grounded);
        }
    }

    /// Link lost: every 2 s, send `command` (a rebooted drone left SDK mode) and `streamon`.
    fn try_reconnect(&mut self, now: Instant) {
        if self.reconnecting.load(Ordering::Relaxed)
            || self
                .last_reconnect
                .is_some_and(|t| now.saturating_duration_since(t) < Duration::from_secs(2))
        {
            return;
        }
        self.last_reconnect = Some(now);
        self.reconnecting.store(true, Ordering::Relaxed);
        let (link, flag, log, t0) = (
            self.link.clone(),
            self.reconnecting.clone(),
            self.log.clone(),
            self.t0,
        );
        tokio::spawn(async move {
            // `command` (+ `port`: a rebooted drone forgot it), then `streamon`.
            let r = async {
                link.enter_sdk(1).await?;
                link.send(Command::StreamOn).await
            }
            .await;
            log.log(Record::Note {
                t_us: micros(t0, self::now()),
                text: match r {
                    Ok(_) => "link lost: `command` and `streamon` answered".into(),
                    Err(e) => format!("link lost: reconnect attempt: {e}"),
                },
            });
            flag.store(false, Ordering::Relaxed);
        });
    }

    fn say(&mut self, level: crate::ui::view::LogLevel, text: String) {
        self.log.log(Record::Note {
            t_us: micros(self.t0, now()),
            text: text.clone(),
        });
        self.lines.push((level, text));
        if self.lines.len() > 100 {
            self.lines.remove(0);
        }
    }

    fn set_phase(&mut self, p: Phase) {
        if p != self.phase {
            self.say(
                crate::ui::view::LogLevel::Info,
                format!("phase: {:?} -> {p:?}", self.phase),
            );
        }
        self.phase = p;
        let air = p != Phase::Grounded;
        if air && self.airborne_since.is_none() {
            self.airborne_since = Some(now());
        }
        if !air {
            self.airborne_since = None;
        }
        self.shared.airborne.store(air, Ordering::Relaxed);
    }

    fn inputs(&self, auto_rc: Option<(Rc, Instant)>) -> Inputs {
        let st = self.link.state();
        let st = st.borrow();
        Inputs {
            airborne: self.phase == Phase::Flying,
            battery: st.as_ref().and_then(|s| s.state.bat),
            last_state: st.as_ref().map(|s| s.at),
            last_frame: self.slot.latest().map(|f| f.last_arrival),
            auto_rc,
            airborne_since: self.airborne_since,
        }
    }

    fn start_action(&mut self, a: Action, done: &mpsc::Sender<Done>) {
        let link = self.link.clone();
        let done = done.clone();
        match a {
            Action::Takeoff => self.set_phase(Phase::TakingOff),
            Action::Land => {
                if self.phase == Phase::Grounded {
                    return;
                }
                if self.phase != Phase::Landing {
                    self.land_attempts = 0;
                }
                self.land_attempts += 1;
                self.set_phase(Phase::Landing)
            }
            Action::Emergency => {
                self.set_phase(Phase::Grounded);
                self.say(
                    crate::ui::view::LogLevel::Error,
                    "EMERGENCY: motors cut".into(),
                );
            }
        }
        tokio::spawn(async move {
            let r = match a {
                Action::Takeoff => link.send(Command::Takeoff).await.map(|_| ()),
                Action::Land => link.send(Command::Land).await.map(|_| ()),
                Action::Emergency => link.emergency().await,
            };
            let _ = done.send((a, r)).await;
        });
    }

    /// Handles a finished action; returns true when `land` must be sent again.
    fn finish_action(&mut self, (a, r): Done) -> bool {
        match (a, r) {
            (Action::Takeoff, Ok(())) => self.set_phase(Phase::Flying),
            (Action::Takeoff, Err(e)) => {
                self.say(
                    crate::ui::view::LogLevel::Error,
                    format!("takeoff failed: {e}"),
                );
                // A lost reply does not mean the drone stayed down: trust the height sensor.
                let up = self
                    .link
                    .state()
                    .borrow()
                    .as_ref()
                    .and_then(|s| s.state.tof)
                    .is_some_and(|t| t > 30);
                self.set_phase(if up { Phase::Flying } else { Phase::Grounded });
            }
            (Action::Land, Ok(())) => self.set_phase(Phase::Grounded),
            (Action::Land, Err(e)) => {
                self.say(crate::ui::view::LogLevel::Error, format!("land: {e}"));
                let down = self
                    .link
                    .state()
                    .borrow()
                    .as_ref()
                    .and_then(|s| s.state.tof)
                    .is_some_and(|t| t <= 15);
                if down {
                    self.set_phase(Phase::Grounded);
                } else if self.phase == Phase::Landing && self.land_attempts < MAX_LAND_ATTEMPTS {
                    return true;
                }
            }
            (Action::Emergency, _) => {}
        }
        false
    }

    /// A key from the UI -> an arbiter request (or a UI-only change).
    fn key(
        &mut self,
        k: Key,
        now: Instant,
        auto_rc: Option<(Rc, Instant)>,
        done: &mpsc::Sender<Done>,
    ) -> bool {
        let req = match k {
            Key::Quit => return false,
            Key::Help => {
                self.show_help = !self.show_help;
                return true;
            }
            Key::SpeedUp | Key::SpeedDown => {
                let step = if k == Key::SpeedUp { 10 } else { -10 };
                if self.arbiter.auto_engaged() {
                    let f =
                        (i16::from(self.controller.config().forward) + step).clamp(0, 100) as i8;
                    self.controller.set_forward(f);
                } else {
                    self.manual_speed = (i16::from(self.manual_speed) + step).clamp(10, 100) as i8;
                }
                return true;
            }
            Key::ToggleRecording => {
                self.say(
                    crate::ui::view::LogLevel::Warn,
                    "recording is started with --record DIR".into(),
                );
                return true;
            }
            Key::Emergency => {
                let armed = self.emergency_armed.is_some_and(|t| {
                    now.saturating_duration_since(t) < Duration::from_millis(1500)
                });
                if !armed {
                    self.emergency_armed = Some(now);
                    self.say(
                        crate::ui::view::LogLevel::Warn,
                        "press ! again to cut the motors".into(),
                    );
                    return true;
                }
                self.emergency_armed = None;
                Request::Emergency
            }
            Key::Takeoff => Request::Takeoff,
            Key::Land => Request::Land,
            Key::ToggleAuto => Request::ToggleAuto,
            Key::Manual(s) => {
                let v = s.rc(self.manual_speed.unsigned_abs());
                Request::Sticks(Rc::saturating(
                    v[0].into(),
                    v[1].into(),
                    v[2].into(),
                    v[3].into(),
                ))
            }
        };
        let inp = self.inputs(auto_rc);
        let was_auto = self.arbiter.auto_engaged();
        let r = self.arbiter.request(now, req, &inp);
        if was_auto
            && matches!(req, Request::Sticks(_))
            && r.is_ok()
            && !self.arbiter.auto_engaged()
        {
            self.say(
                crate::ui::view::LogLevel::Warn,
                "override: a stick key took control from the network".into(),
            );
        }
        self.log.log(Record::Key {
            t_us: micros(self.t0, now),
            action: format!("{req:?}"),
            refused: r.as_ref().err().map(|e| e.to_string()),
        });
        match r {
            Ok(Some(a)) => self.start_action(a, done),
            Ok(None) => {}
            Err(e) => self.say(
                crate::ui::view::LogLevel::Warn,
                format!("{req:?} refused: {e}"),
            ),
        }
        true
    }

    async fn run(
        mut self,
        mut keys: mpsc::Receiver<Key>,
        cancel: CancellationToken,
        mission: Option<Mission>,
        panic_after: Option<Duration>,
    ) -> LoopOutput {
        let (done_tx, mut done_rx) = mpsc::channel::<Done>(8);
        let mut next_tick = now();
        let mut last_pred = 0u64;
        let mut auto_rc: Option<(Rc, Instant)> = None;
        let mut terms = None;
        let mut latencies = Vec::new();
        let mut auto_time = Duration::ZERO;
        let mut last_iter = now();
        let started = now();
        let ended_by;
        let mut result = Ok(());
        let mut mission_step = 0u8;
        let mut takeoff_attempts = 0u32;
        let mut auto_since: Option<Instant> = None;
        let mut link_alarm = false;
        let mut shown_mode = (Mode::Manual, None);
        loop {
            let wake = tokio::time::Instant::from_std(next_tick);
            tokio::select! {
                biased;
                _ = cancel.cancelled() => { ended_by = "cancelled".into(); break; }
                Some(d) = done_rx.recv() => if self.finish_action(d) {
                    let n = self.land_attempts + 1;
                    self.say(
                        crate::ui::view::LogLevel::Warn,
                        format!("land again (attempt {n}): the drone still reports flying"),
                    );
                    self.start_action(Action::Land, &done_tx);
                },
                k = keys.recv() => if let Some(k) = k {
                    if !self.key(k, now(), auto_rc, &done_tx) { ended_by = "quit".into(); break; }
                    next_tick = now();
                },
                _ = self.shared.notify.notified() => {}
                _ = tokio::time::sleep_until(wake) => {}
            }
            let t = now();
            if let Some(p) = panic_after {
                if t.saturating_duration_since(started) >= p {
                    panic!("injected panic (test of the shutdown path)");
                }
            }
            // A new prediction feeds the controller (only while Auto is engaged).
            let pred = self.shared.pred.lock().ok().and_then(|g| *g);
            let mut frame_for_rc = None;
            if let Some(p) = pred {
                if p.seq != last_pred {
                    last_pred = p.seq;
                    if self.arbiter.auto_engaged() {
                        let (rc, tm) = self.controller.update(p.degrees, p.arrival);
                        auto_rc = Some((rc, p.arrival));
                        terms = Some(tm);
                        frame_for_rc = Some(p);
                    }
                }
            }
            if !self.arbiter.auto_engaged() {
                self.controller.reset();
                auto_rc = None;
                terms = None;
            }
            let due = t >= next_tick || frame_for_rc.is_some();
            if !due {
                continue;
            }
            let inp = self.inputs(auto_rc);
            let d = self.arbiter.tick(t, &inp);
            if let Some((level, text)) = mode_note(shown_mode, (d.mode, d.hold)) {
                self.say(level, text);
            }
            shown_mode = (d.mode, d.hold);
            let sent_at = now();
            if let Err(e) = self.link.rc(d.rc) {
                tracing::warn!(%e, "rc not sent");
            }
            let latency = match (d.mode, frame_for_rc) {
                (Mode::Auto, Some(p)) => {
                    let l = micros(p.arrival, sent_at);
                    latencies.push(l);
                    Some(l)
                }
                _ => None,
            };
            if d.mode == Mode::Auto {
                auto_time += t.saturating_duration_since(last_iter).min(self.period * 2);
            }
            last_iter = t;
            self.log.log(Record::Control {
                t_us: micros(self.t0, sent_at),
                mode: d.mode,
                hold: d.hold,
                rc: d.rc,
                terms: if d.mode == Mode::Auto { terms } else { None },
                frame_seq: frame_for_rc.map(|p| p.seq),
                latency_us: latency,
                action: d.action,
            });
            if let Some(a) = d.action {
                if a == Action::Land {
                    self.safety_landing = d.cause;
                }
                self.say(
                    crate::ui::view::LogLevel::Warn,
                    format!("{a:?}: {}", d.why.unwrap_or("")),
                );
                self.start_action(a, &done_tx);
            }
            // In Auto with frames flowing, predictions pace the rc; the tick is the fallback.
            next_tick = sent_at
                + if d.mode == Mode::Auto {
                    self.period.mul_f64(1.5)
                } else {
                    self.period
                };

            // Link alarm (edge-triggered into the log pane).
            let seq = self.link.state().borrow().as_ref().map_or(0, |s| s.seq);
            let lost = d.hold == Some(crate::control::HoldReason::LinkLost);
            if lost && !link_alarm && seq > 0 {
                self.say(
                    crate::ui::view::LogLevel::Error,
                    "LINK LOST: hovering".into(),
                );
            }
            if !lost && link_alarm {
                self.say(crate::ui::view::LogLevel::Info, "link back".into());
            }
            link_alarm = lost && seq > 0;
            if lost && seq > 0 {
                self.try_reconnect(t);
            }
            self.check_ground_truth(t);

            // Headless mission.
            if let Some(m) = mission {
                match mission_step {
                    0 if inp.battery.is_some() && self.phase == Phase::Grounded => {
                        match self.arbiter.request(t, Request::Takeoff, &inp) {
                            Ok(Some(a)) => {
                                self.start_action(a, &done_tx);
                                mission_step = 1;
                            }
                            Ok(None) => {}
                            Err(e) => {
                                result = Err(anyhow::Error::new(crate::exit::DroneError(format!(
                                    "takeoff refused: {e}"
                                ))));
                                ended_by = "takeoff refused".into();
                                break;
                            }
                        }
                    }
                    1 if self.phase == Phase::Flying => {
                        let inp = self.inputs(auto_rc);
                        if self.arbiter.request(t, Request::ToggleAuto, &inp).is_ok() {
                            auto_since = Some(t);
                            mission_step = 2;
                            next_tick = t;
                        }
                    }
                    1 if self.phase == Phase::Grounded => {
                        takeoff_attempts += 1;
                        if takeoff_attempts >= 3 {
                            result = Err(anyhow::Error::new(crate::exit::DroneError(
                                "takeoff failed 3 times".into(),
                            )));
                            ended_by = "takeoff failed".into();
                            break;
                        }
                        self.say(
                            crate::ui::view::LogLevel::Warn,
                            "takeoff failed: trying again".into(),
                        );
                        mission_step = 0;
                    }
                    2 | 3 if self.phase == Phase::Grounded && self.safety_landing.is_some() => {
                        let cause = self.safety_landing.map_or("", |c| c.text());
                        ended_by = format!("safety landing: {cause}");
                        // Down safely, but the link is gone: a link failure for the caller
                        // (exit 3). Battery, flight time and video landings are successes.
                        if self.safety_landing == Some(crate::control::arbiter::LandCause::LinkLost)
                        {
                            result = Err(anyhow::Error::new(crate::exit::DroneError(format!(
                                "safety landing: {cause}"
                            ))));
                        }
                        break;
                    }
                    2 if self.phase == Phase::Grounded => {
                        result = Err(anyhow::Error::new(crate::exit::DroneError(
                            "the drone came down during the mission".into(),
                        )));
                        ended_by = "drone down during the mission".into();
                        break;
                    }
                    2 if auto_since
                        .is_some_and(|s| t.saturating_duration_since(s) >= m.auto_for) =>
                    {
                        let inp = self.inputs(auto_rc);
                        if let Ok(Some(a)) = self.arbiter.request(t, Request::Land, &inp) {
                            self.start_action(a, &done_tx);
                        }
                        mission_step = 3;
                    }
                    3 if self.phase == Phase::Grounded => {
                        ended_by = "mission complete".into();
                        break;
                    }
                    _ => {}
                }
            }
            let recent = &latencies[latencies.len().saturating_sub(60)..];
            self.publish(&d, recent);
        }
        let elapsed = now()
            .saturating_duration_since(started)
            .as_secs_f64()
            .max(1e-3);
        let rc = self.link.counters().session.rc_sent;
        LoopOutput {
            result,
            latencies,
            auto_seconds: auto_time.as_secs_f64(),
            rc_rate_hz: rc as f64 / elapsed,
            ended_by,
        }
    }

    fn publish(&self, d: &crate::control::Decision, recent_latencies_us: &[u64]) {
        let mut recent = recent_latencies_us.to_vec();
        recent.sort_unstable();
        let pred = self
            .shared
            .pred
            .lock()
            .ok()
            .and_then(|g| *g)
            .map(|p| (p.y, p.degrees, p.arrival));
        let armed = self
            .emergency_armed
            .is_some_and(|t| now().saturating_duration_since(t) < Duration::from_millis(1500));
        let s = Status {
            mode: d.mode,
            hold: d.hold.map(|h| h.text()),
            phase: self.phase,
            rc: d.rc,
            forward: self.controller.config().forward,
            manual_speed: self.manual_speed,
            prediction: pred,
            latency_p50_ms: percentile(&recent, 0.5).map(|v| v as f32),
            emergency_armed: armed,
            show_help: self.show_help,
            log: self.lines.clone(),
        };
        let _ = self.status.send(Some(s));
    }
}

/// The log pane's line for a change of the arbiter's mode or hold reason, if it is one.
fn mode_note(
    before: (Mode, Option<crate::control::HoldReason>),
    after: (Mode, Option<crate::control::HoldReason>),
) -> Option<(crate::ui::view::LogLevel, String)> {
    use crate::ui::view::LogLevel;
    if before == after {
        return None;
    }
    Some(match after {
        (Mode::Auto, _) if before.0 == Mode::Hold => (LogLevel::Info, "Auto resumed".into()),
        (Mode::Auto, _) => (LogLevel::Info, "Auto on: the network steers yaw".into()),
        (Mode::Hold, Some(why)) => (LogLevel::Warn, format!("hold: {}, hovering", why.text())),
        (Mode::Hold, None) => (LogLevel::Warn, "hold: hovering".into()),
        (Mode::Manual, _) if matches!(before.0, Mode::Auto | Mode::Hold) => {
            (LogLevel::Info, "Auto off: manual control".into())
        }
        // Manual with a lost link, or back from it: the link alarm says so.
        (Mode::Manual, _) => return None,
        (Mode::Landing, _) => (LogLevel::Info, "landing".into()),
        (Mode::Emergency, _) => (LogLevel::Error, "EMERGENCY: motors cut".into()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::HoldReason;

    #[test]
    fn mode_changes_are_told_once() {
        let manual = (Mode::Manual, None);
        let auto = (Mode::Auto, None);
        let hold = (Mode::Hold, Some(HoldReason::NoVideo));
        let text = |b, a| mode_note(b, a).map(|(_, t)| t);
        assert_eq!(text(manual, manual), None);
        assert_eq!(text(auto, auto), None);
        assert_eq!(
            text(manual, auto).as_deref(),
            Some("Auto on: the network steers yaw")
        );
        assert_eq!(
            text(auto, hold).as_deref(),
            Some("hold: no video, hovering")
        );
        assert_eq!(
            text(hold, (Mode::Hold, Some(HoldReason::LinkLost))).as_deref(),
            Some("hold: link lost, hovering")
        );
        assert_eq!(text(hold, auto).as_deref(), Some("Auto resumed"));
        assert_eq!(
            text(auto, manual).as_deref(),
            Some("Auto off: manual control")
        );
        assert_eq!(
            text(manual, (Mode::Manual, Some(HoldReason::LinkLost))),
            None
        );
        assert_eq!(
            text(auto, (Mode::Landing, None)).as_deref(),
            Some("landing")
        );
        assert!(text(auto, (Mode::Emergency, None)).is_some_and(|t| t.contains("EMERGENCY")));
    }
}
