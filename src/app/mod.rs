//! `fly`: the wiring of the flight. Tasks and threads, one cancellation token, and the shutdown
//! order that leaves the drone safe.
//!
//! ```text
//! link task (tokio) --video datagrams--> reassembler --AUs--> decode task --latest frame-->
//!   inference task --latest prediction + notify--> control loop (tokio) --rc--> link task
//! keyboard thread --actions--> control loop;  control loop --status--> TUI task
//! ```
//!
//! Decoding and the network run on tokio's blocking pool, one batch or frame at a time, awaited
//! by their tasks: the runtime never stalls on them, and under tokio's paused clock (the tests)
//! virtual time stands still while they run, so a whole flight with video is a deterministic
//! function of its inputs.
//!
//! The control loop sends `rc` at once for every new prediction in Auto (low latency), and
//! otherwise at the fixed rate `rc_hz`, whatever the mode. Shutdown, on quit, Ctrl-C, mission end,
//! an error or a panic of the control loop, is always: `rc 0 0 0 0`, then `land` if airborne,
//! then `streamoff`, then the link closes, then the terminal is restored.

mod control_loop;
mod shutdown;
mod tui;

use control_loop::ControlLoop;
pub use shutdown::{safe_shutdown, Shutdown};

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

use crate::control::flight::{Flight, FlightConfig, Input, Output};
pub use crate::control::flight::{Mission, Phase};
use crate::control::{Action, ArbiterConfig, ControllerConfig, Ending};
use crate::flightlog::{FlightLog, LogWriter, Record};
use crate::link::{Link, LinkConfig, LinkError, VideoSink};
use crate::model::preprocess::{rgb_to_tensor, stack_to_values};
use crate::model::runtime::YawModel;
use crate::tello::command::Command;
use crate::tello::Rc;
use crate::time::now;
use crate::ui::keymap::Action as Key;
use crate::ui::view::LogLevel;
use crate::video::annexb::{Reassembler, ReassemblerConfig};
use crate::video::pipeline::{DecodeWorker, FrameSlot, PipelineConfig};
use crate::video::record::{RecordWriter, Recorder};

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
    /// Turn commitment and confidence gating (`--commit-turns`, `--gate`).
    pub steering: crate::control::flight::Steering,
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
    /// Headings from elsewhere instead of the network (`sim-eval --stack full` with the
    /// oracle, straight or random policy); the video path runs all the same.
    pub headings: Option<HeadingSource>,
}

/// A heading (degrees, 90 = straight ahead) asked once per decoded frame, in place of the
/// model's prediction.
#[derive(Clone)]
pub struct HeadingSource(pub Arc<dyn Fn() -> f32 + Send + Sync>);

impl std::fmt::Debug for HeadingSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("HeadingSource")
    }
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
    /// Mean confidence of the predictions (softmax heads); `None` for a regression head,
    /// which gives none.
    pub mean_confidence: Option<f64>,
    /// Predictions whose confidence was below 0.5.
    pub low_confidence_frames: u64,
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

impl FlyConfig {
    /// The flight state machine's part.
    pub fn flight(&self) -> FlightConfig {
        FlightConfig {
            controller: self.controller,
            arbiter: self.arbiter,
            rc_hz: self.rc_hz,
            mission: self.mission,
            steering: self.steering,
        }
    }
}

/// A prediction from the inference task, with its frame's timings.
#[derive(Debug, Clone, Copy)]
struct PredSample {
    seq: u64,
    arrival: Instant,
    y: f32,
    degrees: f32,
    confidence: Option<f32>,
    decode_us: u64,
    convert_us: u64,
    infer_us: u64,
}

#[derive(Default)]
struct Shared {
    predicted: AtomicU64,
    /// Sum of the predictions' confidences, in millionths, and how many had one.
    confidence_micros: AtomicU64,
    confident_count: AtomicU64,
    low_confidence: AtomicU64,
    airborne: AtomicBool,
}

/// What the control loop publishes to the UI: the flight's status, and the UI's own state the
/// loop keeps (the help overlay, the log pane with the notes in words).
#[derive(Debug, Clone)]
pub(crate) struct Status {
    pub(crate) flight: crate::control::flight::FlightStatus,
    pub(crate) show_help: bool,
    pub(crate) log: Vec<(crate::ui::view::LogLevel, String)>,
}

fn micros(t0: Instant, t: Instant) -> u64 {
    t.saturating_duration_since(t0).as_micros() as u64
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

/// The flight log (and its writer) at `--log`, its header naming the settings `replay` needs
/// to re-run the flight; a disabled log without `--log`.
fn open_flight_log(
    cfg: &FlyConfig,
    model: &YawModel,
) -> anyhow::Result<(FlightLog, Option<LogWriter>)> {
    let Some(p) = &cfg.log_path else {
        return Ok((FlightLog::disabled(), None));
    };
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
            "model_trained": model.contract().contract.trained,
            "controller": cfg.controller,
            "arbiter": cfg.arbiter,
            "rc_hz": cfg.rc_hz,
            // What `replay` needs to re-run the flight state machine.
            "flight": cfg.flight(),
        }),
    };
    let (l, w) = FlightLog::create(p, header)?;
    Ok((l, Some(w)))
}

/// The inference task: the latest frame in, its prediction out to the control loop (or a
/// scripted heading, `--headings`). The network runs on tokio's blocking pool, one frame at a
/// time, so it never stalls the runtime and, under a paused test clock, time stands still while
/// it runs. It keeps no clock of its own beyond the CPU time it measures; the control loop
/// timestamps.
struct InferenceJob {
    slot: Arc<FrameSlot>,
    shared: Arc<Shared>,
    stop: CancellationToken,
    predictor: Predictor,
    out: mpsc::Sender<PredSample>,
}

/// What turns a decoded frame into a heading: the network (or the scripted headings) and how its
/// input is made and its output read.
struct Predictor {
    headings: Option<HeadingSource>,
    model: YawModel,
    heading_map: crate::model::arch::HeadingMap,
    geometry: crate::model::arch::InputGeometry,
    norm: crate::model::contract::Normalisation,
    /// The pictures of the last seconds, by arrival since `epoch` (models that stack several).
    history: crate::model::history::PictureHistory,
    epoch: std::time::Instant,
}

/// A prediction: the network's output, the heading in degrees and the confidence (bins heads).
type Prediction = (f32, f32, Option<f32>);

impl Predictor {
    fn predict(&mut self, f: &crate::video::pipeline::DecodedFrame) -> anyhow::Result<Prediction> {
        let g = self.geometry;
        match &self.headings {
            Some(h) => {
                let degrees = (h.0)();
                let y = self.heading_map.regression_target(f64::from(degrees));
                Ok((y, degrees, None))
            }
            None if g.frames() > 1 => {
                let at = f.last_arrival.saturating_duration_since(self.epoch);
                let stack = self
                    .history
                    .push(at.as_micros() as u64, f.model.data.clone())
                    .ok_or_else(|| anyhow::anyhow!("a model picture of another size"))?;
                let x = stack_to_values(&stack, &g, self.norm)?;
                let p = self.model.predict(&x)?;
                Ok((p.y, p.degrees as f32, p.confidence.map(|c| c as f32)))
            }
            None => {
                let t = rgb_to_tensor(&f.model.data, g.width, g.height, self.norm)?;
                let p = self.model.predict(t.as_slice())?;
                Ok((p.y, p.degrees as f32, p.confidence.map(|c| c as f32)))
            }
        }
    }
}

impl InferenceJob {
    fn spawn(self) -> tokio::task::JoinHandle<()> {
        tokio::spawn(self.run())
    }

    async fn run(self) {
        let InferenceJob {
            slot,
            shared,
            stop,
            mut predictor,
            out,
        } = self;
        let mut last = 0u64;
        loop {
            let f = tokio::select! {
                biased;
                () = stop.cancelled() => break,
                f = slot.newer(last) => f,
            };
            let Some(f) = f else { break };
            last = f.seq;
            let job = tokio::task::spawn_blocking(move || {
                let started = std::time::Instant::now();
                let pred = predictor.predict(&f);
                (predictor, f, pred, started.elapsed())
            })
            .await;
            let Ok((p, f, pred, infer)) = job else {
                tracing::error!("inference panicked; no more predictions this flight");
                break;
            };
            predictor = p;
            let (y, degrees, confidence) = match pred {
                Ok(p) => p,
                Err(e) => {
                    tracing::warn!(e = %crate::exit::causes(e.as_ref()), "inference failed on a frame");
                    continue;
                }
            };
            shared.count_prediction(confidence);
            // Full only if the control loop is stuck: drop, never block.
            let _ = out.try_send(PredSample {
                seq: f.seq,
                arrival: f.last_arrival,
                y,
                degrees,
                confidence,
                decode_us: f.decode.as_micros() as u64,
                convert_us: f.convert.as_micros() as u64,
                infer_us: infer.as_micros() as u64,
            });
        }
    }
}

impl Shared {
    /// One more prediction, with its confidence if the head gives one.
    fn count_prediction(&self, confidence: Option<f32>) {
        self.predicted.fetch_add(1, Ordering::Relaxed);
        if let Some(c) = confidence {
            let micros = (f64::from(c.clamp(0.0, 1.0)) * 1e6) as u64;
            self.confidence_micros.fetch_add(micros, Ordering::Relaxed);
            self.confident_count.fetch_add(1, Ordering::Relaxed);
            if c < 0.5 {
                self.low_confidence.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// Link traffic and drone state into the flight log, until `cancel` or the link ends.
fn spawn_link_log(
    link: &Link,
    log: FlightLog,
    cancel: CancellationToken,
    t0: Instant,
) -> tokio::task::JoinHandle<()> {
    let mut ev = link.events();
    let mut st = link.state();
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
}

/// SDK mode and the video stream (`streamon` is idempotent: a lost reply is worth another
/// try), then the link takes control.
async fn connect(link: &Link, cfg: &FlyConfig) -> anyhow::Result<()> {
    link.enter_sdk(cfg.link.connect_attempts)
        .await
        .with_context(|| format!("no answer from the drone at {}", cfg.link.drone))?;
    let mut tries = 0;
    loop {
        tries += 1;
        match link.send(Command::StreamOn).await {
            Ok(_) => break,
            Err(e) if tries < 3 => {
                tracing::warn!(e = %crate::exit::causes(&e), "streamon, trying again")
            }
            Err(e) => return Err(e).context("streamon"),
        }
    }
    link.set_in_control(true).await;
    Ok(())
}

/// The flight's figures from the video, inference and link counters, after the shutdown.
fn fill_figures(
    summary: &mut FlightSummary,
    result: &anyhow::Result<()>,
    shared: &Shared,
    vstats: crate::video::pipeline::PipelineStats,
    mut latencies: Vec<u64>,
    link: &Link,
) {
    latencies.sort_unstable();
    summary.frames_decoded = vstats.frames;
    summary.decode_errors = vstats.decode_errors;
    summary.frames_damaged = vstats.damaged;
    summary.error = result.as_ref().err().map(|e| format!("{e:#}"));
    summary.frames_predicted = shared.predicted.load(Ordering::Relaxed);
    let confident = shared.confident_count.load(Ordering::Relaxed);
    summary.mean_confidence = (confident > 0)
        .then(|| shared.confidence_micros.load(Ordering::Relaxed) as f64 / 1e6 / confident as f64);
    summary.low_confidence_frames = shared.low_confidence.load(Ordering::Relaxed);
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
    summary.udp_rcvbuf_errors_after = crate::link::video_rx::kernel_udp_rcvbuf_errors();
    summary.peak_rss_mb = peak_rss_mb();
}

/// The link's video sink: the raw stream recorded exactly as received next to the flight log
/// (on a thread of its own, not on the link task that calls the sink), then reassembled into
/// access units for the decoder. Lossy Wi-Fi: only damaged units are dropped and the decoder
/// conceals (docs/SAFETY.md).
fn video_sink(
    cfg: &FlyConfig,
    worker: &DecodeWorker,
    t0: Instant,
) -> anyhow::Result<(VideoSink, Option<RecordWriter>)> {
    let sender = worker.sender();
    let mut reasm = Reassembler::new(ReassemblerConfig {
        lenient: true,
        ..ReassemblerConfig::default()
    });
    let mut aus = Vec::new();
    let recorder = match &cfg.log_path {
        Some(p) => {
            let path = p.with_extension("h264");
            let r = Recorder::create(&path, t0)
                .with_context(|| format!("creating {}", path.display()))?;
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
    Ok((sink, recorder))
}

/// Closes the raw recording and names it in the summary.
fn finish_recording(r: RecordWriter, summary: &mut FlightSummary) {
    match r.finish() {
        Ok(o) => {
            summary.recording = Some(format!("{} ({} frames)", o.path.display(), o.units));
            summary.recording_drops = o.drops;
        }
        Err(e) => {
            tracing::warn!(e = %crate::exit::causes(&e), "recording could not be completed")
        }
    }
}

/// Checks the flight's settings and loads its model, with the model's warnings (none when the
/// headings come from elsewhere); the controller's heading range becomes what the model's head
/// can express.
fn load_for_flight(cfg: &mut FlyConfig) -> anyhow::Result<(YawModel, Vec<String>)> {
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
    let model = YawModel::load(&cfg.model)
        .with_context(|| format!("loading model {}", cfg.model.display()))?;
    let model_warnings = match cfg.headings {
        None => model.contract().warnings.clone(),
        Some(_) => Vec::new(),
    };
    for w in &model_warnings {
        tracing::warn!("model: {w}");
    }
    let (lo, hi) = model.heading_map().heading_range();
    cfg.controller.heading_range_deg = ((hi - lo) / 2.0) as f32;
    // The way memory's point lies where the model's labels put the target, its edge at the
    // model's (as in `sim-eval`).
    if let Some(w) = cfg.steering.way.as_mut() {
        let c = model.contract();
        let range = c
            .contract
            .label_target_range_cm
            .unwrap_or(crate::viewset::LEGACY_TARGET_RANGE_CM);
        *w = w.for_view(range, c.arch.input.view_fov_deg);
    }
    Ok((model, model_warnings))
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
    fly_report_with_keys(cfg, cancel, None).await
}

/// [`fly_report`] with the operator's keys from `keys` (scripted flights, tests) instead of
/// the terminal's.
pub async fn fly_report_with_keys(
    mut cfg: FlyConfig,
    cancel: CancellationToken,
    keys: Option<mpsc::Receiver<Key>>,
) -> anyhow::Result<(FlightSummary, anyhow::Result<()>)> {
    let (model, model_warnings) = load_for_flight(&mut cfg)?;
    let trained = model.contract().contract.trained;
    let model_name = model.contract().onnx_path.display().to_string();
    let model_sha256 = model.contract().sha256.clone();
    let norm = model.contract().contract.input.normalisation;
    let geometry = model.contract().arch.input;
    let heading_map = model.heading_map();
    let t0 = now();

    let (log, writer) = open_flight_log(&cfg, &model)?;

    // Video: reassembly on the link task, decoding in a task of its own (on the blocking pool).
    let mut pipeline = PipelineConfig {
        fast_decode: cfg.fast_decode,
        publish_damaged: true,
        ..PipelineConfig::default()
    };
    pipeline.set_model_input(&geometry);
    if cfg.fast_decode {
        pipeline.algorithm = crate::video::decode::ScaleAlgorithm::FastBilinear;
    }
    let worker = DecodeWorker::spawn(pipeline).context("starting the decoder")?;
    let slot: Arc<FrameSlot> = worker.slot();
    let (sink, recorder) = video_sink(&cfg, &worker, t0)?;
    let udp_rcvbuf_errors_before = crate::link::video_rx::kernel_udp_rcvbuf_errors();
    let link = Link::start(cfg.link.clone(), Some(sink))
        .await
        .context("opening the UDP link")?;

    // Inference: latest frame in, its prediction out to the control loop.
    let shared = Arc::new(Shared::default());
    let stop = CancellationToken::new();
    let (pred_tx, pred_rx) = mpsc::channel::<PredSample>(8);
    let inference = InferenceJob {
        slot: slot.clone(),
        shared: shared.clone(),
        stop: stop.clone(),
        predictor: Predictor {
            headings: cfg.headings.clone(),
            model,
            heading_map,
            geometry,
            norm,
            history: crate::model::history::PictureHistory::new(geometry),
            epoch: std::time::Instant::now(),
        },
        out: pred_tx,
    }
    .spawn();

    // Link traffic -> flight log.
    let log_task = spawn_link_log(&link, log.clone(), cancel.clone(), t0);

    let (status_tx, status_rx) = watch::channel(None::<Status>);
    let (key_tx, key_rx) = mpsc::channel::<Key>(64);
    let key_rx = keys.unwrap_or(key_rx);
    let ui = if cfg.tui {
        Some(tui::spawn(
            tui::UiInputs {
                link: link.clone(),
                slot: slot.clone(),
                video_stats: worker.stats_handle(),
                status: status_rx,
                model_trained: trained,
                t0,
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
    let setup = connect(&link, &cfg);
    let setup_result = tokio::select! {
        r = setup => r,
        _ = cancel.cancelled() => Err(anyhow::anyhow!("cancelled during connection")),
    };

    let mut latencies = Vec::new();
    let result = match setup_result {
        Ok(()) => {
            let (mut ctl, channels) = ControlLoop::new(
                &cfg,
                link.clone(),
                shared.clone(),
                slot.clone(),
                log.clone(),
                t0,
                status_tx,
                key_rx,
                pred_rx,
            );
            // In the log pane (and the flight log), not only in the diagnostics file.
            for w in &model_warnings {
                ctl.say(crate::ui::view::LogLevel::Warn, format!("model: {w}"));
            }
            let handle = tokio::spawn(ctl.run(channels, cancel.clone(), cfg.panic_after));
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
    let down = safe_shutdown(&link, shared.airborne.load(Ordering::Relaxed), &log, t0).await;
    summary.shutdown = down.steps;
    summary.landed = down.landed;
    cancel.cancel();
    if let Some(ui) = ui {
        ui.join().await;
    }
    stop.cancel();
    let _ = inference.await;
    let _ = log_task.await;
    let vstats = worker.shutdown().await.unwrap_or_default();
    if let Some(r) = recorder {
        finish_recording(r, &mut summary);
    }
    fill_figures(&mut summary, &result, &shared, vstats, latencies, &link);
    summary.udp_rcvbuf_errors_before = udp_rcvbuf_errors_before;
    summary.log = writer.as_ref().map(|w| w.path().display().to_string());
    log.log(Record::Summary {
        t_us: micros(t0, now()),
        summary: serde_json::to_value(&summary).unwrap_or_default(),
        dropped_records: log.dropped(),
    });
    drop(log);
    if let Some(w) = writer {
        if let Err(e) = w.finish() {
            tracing::warn!(e = %crate::exit::causes(&e), "flight log could not be completed");
        }
    }
    Ok((summary, result))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::commit::WayConfig;

    #[test]
    fn a_flight_sets_its_way_memory_from_the_model() {
        let mut cfg = FlyConfig {
            // Nothing is sent: only the settings are checked and the model loaded.
            link: crate::link::LinkConfig::loopback(([127, 0, 0, 1], 9).into()),
            model: PathBuf::from("models/yaw.onnx"),
            controller: ControllerConfig::default(),
            arbiter: ArbiterConfig::default(),
            rc_hz: 30.0,
            steering: crate::control::flight::Steering {
                way: Some(WayConfig {
                    range_cm: 1.0,
                    edge_deg: 1.0,
                    ..WayConfig::default()
                }),
                ..Default::default()
            },
            log_path: None,
            mission: None,
            tui: false,
            fast_decode: false,
            panic_after: None,
            headings: None,
        };
        let (model, _) = load_for_flight(&mut cfg).unwrap();
        let c = model.contract();
        let w = cfg.steering.way.unwrap();
        assert_eq!(Some(w.range_cm), c.contract.label_target_range_cm);
        assert_eq!(f64::from(w.edge_deg), c.arch.input.view_fov_deg / 2.0);
        // The rest of the memory's settings are the flag's.
        assert_eq!(w.max_age_us, WayConfig::default().max_age_us);
    }
}
