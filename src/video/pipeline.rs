//! The decode worker: a task that turns access units into the latest model-size frame.
//!
//! [`DecodeWorker::spawn`] starts a thread owning an [`H264Decoder`] (FFmpeg's contexts are not
//! `Send`) and a task on the current tokio runtime that feeds it. Access units go in through a
//! bounded channel ([`AuSender::submit`] never blocks: when the queue is full the unit is dropped
//! and counted); the task hands whatever has arrived to the thread as one batch and waits for it
//! on tokio's blocking pool, so decoding never stalls the runtime and, under a paused test clock,
//! time stands still while a picture is decoded (tokio does not auto-advance while a blocking
//! task runs): flights under paused time decode the same pictures at the same virtual times on
//! every run. Each decoded picture is converted once to the model input (default
//! 101x101 RGB of the centre 720x720 square of a 960x720 frame), optionally to a small preview
//! and, on request, to a full-size snapshot, and published in a [`FrameSlot`] where the newest
//! frame replaces any unread one ("latest frame wins"), so a slow consumer never builds up lag.
//! Losses cost frames only until the next IDR: the pure [`IdrGate`] skips every unit after a
//! decode error or a gap in the access-unit index (a unit dropped upstream) until an IDR
//! arrives (with `publish_damaged`, as in flight, concealed pictures are published instead and
//! the reassembler runs lenient: a lost datagram costs one picture, not a GOP).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::sync::mpsc::{self, error::TrySendError};
use tokio::sync::Notify;
use tokio_util::sync::CancellationToken;

use super::annexb::AccessUnit;
use super::decode::{DecodeError, H264Decoder, Image, PixelFormat, Rect, ScaleAlgorithm, Target};

/// Settings of a [`DecodeWorker`].
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PipelineConfig {
    /// Conversion for the model input.
    pub model: Target,
    /// Optional small preview made from every frame.
    pub preview: Option<Target>,
    /// Capacity of the access-unit queue.
    pub queue: usize,
    /// swscale algorithm.
    pub algorithm: ScaleAlgorithm,
    /// Skip the in-loop deblocking filter (see [`H264Decoder::with_options`]).
    #[serde(default)]
    pub fast_decode: bool,
    /// Publish pictures FFmpeg flags as damaged (concealed macroblocks after lost datagrams,
    /// missing references) instead of skipping to the next IDR. Off: only clean pictures (replay,
    /// benchmarks). On (flight): on a lossy Wi-Fi link nearly every GOP loses a datagram, and a
    /// concealed picture beats none; they are counted in `damaged` and flagged per frame.
    #[serde(default)]
    pub publish_damaged: bool,
}

impl PipelineConfig {
    /// Makes the model picture the input `g` describes: its crop of the 960x720 camera frame,
    /// area-resized to its width x height.
    pub fn set_model_input(&mut self, g: &crate::model::arch::InputGeometry) {
        let (x, y, width, height) = g.camera_region(960, 720);
        self.model = Target {
            width: g.width as u32,
            height: g.height as u32,
            format: PixelFormat::Rgb24,
            crop: Some(Rect {
                x,
                y,
                width,
                height,
            }),
        };
    }
}

impl Default for PipelineConfig {
    /// 101x101 RGB of the centre 720x720 square, a 160x120 RGB preview, queue of 8, area scaling.
    fn default() -> Self {
        Self {
            model: Target {
                width: 101,
                height: 101,
                format: PixelFormat::Rgb24,
                crop: Some(Rect::centre_square(960, 720)),
            },
            preview: Some(Target {
                width: 160,
                height: 120,
                format: PixelFormat::Rgb24,
                crop: None,
            }),
            queue: 8,
            algorithm: ScaleAlgorithm::default(),
            fast_decode: false,
            publish_damaged: false,
        }
    }
}

/// One published frame.
#[derive(Debug, Clone)]
pub struct DecodedFrame {
    /// Publication sequence number (1, 2, ...), for [`FrameSlot::newer`].
    pub seq: u64,
    /// The access unit's [`index`](AccessUnit::index).
    pub index: u64,
    /// Whether it was an IDR.
    pub is_idr: bool,
    /// FFmpeg flagged the picture as damaged (only published with `publish_damaged`).
    pub damaged: bool,
    /// The model input.
    pub model: Image,
    /// The preview, if configured.
    pub preview: Option<Image>,
    /// Full-size RGB, if one was requested with [`DecodeWorker::request_snapshot`].
    pub snapshot: Option<Image>,
    /// Arrival of the access unit's last datagram.
    pub last_arrival: Instant,
    /// Decode time.
    pub decode: Duration,
    /// Model conversion time.
    pub convert: Duration,
    /// Preview (and snapshot) conversion time.
    pub preview_convert: Duration,
}

/// "Latest frame wins" hand-over between the worker and its readers.
#[derive(Debug, Default)]
pub struct FrameSlot {
    inner: Mutex<SlotState>,
    changed: Notify,
}

#[derive(Debug, Default)]
struct SlotState {
    frame: Option<Arc<DecodedFrame>>,
    /// The current frame has been read by `take` or a wait.
    read: bool,
    closed: bool,
}

impl FrameSlot {
    fn lock(&self) -> MutexGuard<'_, SlotState> {
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Publish `frame`; returns true if it replaced a frame nobody had read.
    fn publish(&self, frame: DecodedFrame) -> bool {
        let mut s = self.lock();
        let overwritten = s.frame.is_some() && !s.read;
        s.frame = Some(Arc::new(frame));
        s.read = false;
        drop(s);
        self.changed.notify_waiters();
        overwritten
    }

    fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_waiters();
    }

    /// The newest frame, read or not.
    #[must_use]
    pub fn latest(&self) -> Option<Arc<DecodedFrame>> {
        self.lock().frame.clone()
    }

    /// The newest frame if it has not been taken yet.
    #[must_use]
    pub fn take(&self) -> Option<Arc<DecodedFrame>> {
        let mut s = self.lock();
        if s.read {
            return None;
        }
        s.read = true;
        s.frame.clone()
    }

    /// The first frame with `seq` greater than `after` (0 = any frame), marked read, waiting
    /// for it; `None` once the worker has stopped.
    pub async fn newer(&self, after: u64) -> Option<Arc<DecodedFrame>> {
        loop {
            // Registered before the state is looked at, so a publication in between wakes it.
            let changed = self.changed.notified();
            tokio::pin!(changed);
            changed.as_mut().enable();
            {
                let mut s = self.lock();
                if let Some(f) = &s.frame {
                    if f.seq > after {
                        let f = Arc::clone(f);
                        s.read = true;
                        return Some(f);
                    }
                }
                if s.closed {
                    return None;
                }
            }
            changed.await;
        }
    }

    /// Whether the worker has stopped.
    #[must_use]
    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }
}

/// Decides which access units are worth decoding. Pure: no I/O, no clocks.
///
/// Waits for an IDR at start, after a decode error and after a gap in the access-unit index.
#[derive(Debug, Clone, Default)]
pub struct IdrGate {
    started: bool,
    waiting: bool,
    last_index: Option<u64>,
    tolerate_gaps: bool,
}

impl IdrGate {
    /// A gate waiting for the first IDR.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// A gate that waits only for the first IDR and after decode errors, not after gaps (the
    /// decoder conceals a lost unit; used with `publish_damaged`).
    #[must_use]
    pub fn tolerating_gaps() -> Self {
        IdrGate {
            tolerate_gaps: true,
            ..Self::default()
        }
    }

    /// Whether to decode the unit with this `index`.
    pub fn admit(&mut self, index: u64, is_idr: bool) -> bool {
        let gap = self.last_index.is_some_and(|l| index != l.wrapping_add(1));
        self.last_index = Some(index);
        if is_idr {
            self.started = true;
            self.waiting = false;
            return true;
        }
        if !self.started || (gap && !self.tolerate_gaps) {
            self.waiting = true;
        }
        !self.waiting
    }

    /// The last admitted unit failed to decode: wait for the next IDR.
    pub fn on_error(&mut self) {
        self.waiting = true;
    }

    /// Whether units are being skipped until an IDR.
    #[must_use]
    pub fn is_waiting(&self) -> bool {
        self.waiting || !self.started
    }
}

/// Live counters of a [`DecodeWorker`], as a copyable snapshot.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PipelineStats {
    /// Access units accepted into the queue.
    pub received: u64,
    /// Access units dropped because the queue was full.
    pub dropped_queue_full: u64,
    /// Access units skipped while waiting for an IDR.
    pub skipped_until_idr: u64,
    /// Frames decoded and published.
    pub frames: u64,
    /// Decode errors (including damaged pictures not published).
    pub decode_errors: u64,
    /// Damaged pictures published anyway (`publish_damaged`).
    #[serde(default)]
    pub damaged: u64,
    /// Published frames replaced before anyone read them.
    pub overwritten: u64,
    /// Published frames per second over the last ~30 frames.
    pub fps: f64,
    /// Last frame's decode time in microseconds.
    pub last_decode_us: u64,
    /// Last frame's model conversion time in microseconds.
    pub last_convert_us: u64,
}

#[derive(Debug, Default)]
struct Counters {
    received: AtomicU64,
    dropped_queue_full: AtomicU64,
    skipped_until_idr: AtomicU64,
    frames: AtomicU64,
    decode_errors: AtomicU64,
    damaged: AtomicU64,
    overwritten: AtomicU64,
    fps_milli: AtomicU64,
    last_decode_us: AtomicU64,
    last_convert_us: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> PipelineStats {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        PipelineStats {
            received: l(&self.received),
            dropped_queue_full: l(&self.dropped_queue_full),
            skipped_until_idr: l(&self.skipped_until_idr),
            frames: l(&self.frames),
            decode_errors: l(&self.decode_errors),
            damaged: l(&self.damaged),
            overwritten: l(&self.overwritten),
            fps: l(&self.fps_milli) as f64 / 1000.0,
            last_decode_us: l(&self.last_decode_us),
            last_convert_us: l(&self.last_convert_us),
        }
    }
}

fn bump(a: &AtomicU64) {
    a.fetch_add(1, Ordering::Relaxed);
}

/// Errors of the decode worker.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The thread could not be started.
    #[error("cannot start the decode thread")]
    Spawn(#[source] std::io::Error),
    /// The decoder could not be opened, or the configured targets are unusable.
    #[error("decoder")]
    Decoder(#[from] DecodeError),
    /// The decode thread panicked.
    #[error("decode thread panicked")]
    Panicked,
}

/// Why [`AuSender::submit`] did not queue a unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SubmitError {
    /// Queue full; the unit was dropped (the worker will wait for the next IDR).
    #[error("decode queue full, access unit dropped")]
    Full,
    /// The worker has stopped.
    #[error("decode worker stopped")]
    Stopped,
}

/// Cloneable, non-blocking input of a [`DecodeWorker`] (usable from async code).
#[derive(Debug, Clone)]
pub struct AuSender {
    tx: mpsc::Sender<AccessUnit>,
    counters: Arc<Counters>,
}

impl AuSender {
    /// Queue `au` for decoding without blocking.
    pub fn submit(&self, au: AccessUnit) -> Result<(), SubmitError> {
        match self.tx.try_send(au) {
            Ok(()) => {
                bump(&self.counters.received);
                Ok(())
            }
            Err(TrySendError::Full(_)) => {
                bump(&self.counters.dropped_queue_full);
                Err(SubmitError::Full)
            }
            Err(TrySendError::Closed(_)) => Err(SubmitError::Stopped),
        }
    }
}

/// A running decode task. Dropping it stops the task.
#[derive(Debug)]
pub struct DecodeWorker {
    sender: AuSender,
    slot: Arc<FrameSlot>,
    counters: Arc<Counters>,
    stop: CancellationToken,
    snapshot: Arc<AtomicBool>,
    task: Option<tokio::task::JoinHandle<Result<(), PipelineError>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Reads a [`DecodeWorker`]'s counters; cheap to clone.
#[derive(Clone)]
pub struct StatsHandle(Arc<Counters>);

impl std::fmt::Debug for StatsHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("StatsHandle").field(&self.stats()).finish()
    }
}

impl StatsHandle {
    /// Counter snapshot.
    #[must_use]
    pub fn stats(&self) -> PipelineStats {
        self.0.snapshot()
    }
}

/// The decoding stage on the decoder's thread: the decoder and all it keeps between access
/// units.
struct Stage {
    dec: H264Decoder,
    cfg: PipelineConfig,
    gate: IdrGate,
    seq: u64,
    recent: std::collections::VecDeque<Instant>,
    slot: Arc<FrameSlot>,
    counters: Arc<Counters>,
    snapshot: Arc<AtomicBool>,
}

/// Access units for the decoder's thread, and where it says it is done with them.
struct Batch {
    units: Vec<AccessUnit>,
    done: std::sync::mpsc::SyncSender<()>,
}

impl DecodeWorker {
    /// Start the decoder's thread and its task (on the current tokio runtime); returns once the
    /// decoder is open (or failed to open).
    ///
    /// # Panics
    /// Outside a tokio runtime.
    pub fn spawn(cfg: PipelineConfig) -> Result<Self, PipelineError> {
        let (tx, rx) = mpsc::channel::<AccessUnit>(cfg.queue.max(1));
        let counters = Arc::new(Counters::default());
        let slot = Arc::new(FrameSlot::default());
        let stop = CancellationToken::new();
        let snapshot = Arc::new(AtomicBool::new(false));
        let (jobs, batches) = std::sync::mpsc::channel::<Batch>();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), DecodeError>>();
        let (sl, co, sn) = (
            Arc::clone(&slot),
            Arc::clone(&counters),
            Arc::clone(&snapshot),
        );
        let thread = std::thread::Builder::new()
            .name("video-decode".to_owned())
            .spawn(move || {
                let dec = match H264Decoder::with_options(cfg.algorithm, cfg.fast_decode) {
                    Ok(d) => {
                        let _ = ready_tx.send(Ok(()));
                        d
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let gate = if cfg.publish_damaged {
                    IdrGate::tolerating_gaps()
                } else {
                    IdrGate::new()
                };
                let mut stage = Stage {
                    dec,
                    cfg,
                    gate,
                    seq: 0,
                    recent: std::collections::VecDeque::new(),
                    slot: sl,
                    counters: co,
                    snapshot: sn,
                };
                while let Ok(batch) = batches.recv() {
                    for au in batch.units {
                        stage.decode(au);
                    }
                    let _ = batch.done.send(());
                }
            })
            .map_err(PipelineError::Spawn)?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(PipelineError::Decoder(e));
            }
            Err(_) => {
                let _ = thread.join();
                return Err(PipelineError::Panicked);
            }
        }
        let task = tokio::spawn(run(jobs, rx, stop.clone(), Arc::clone(&slot)));
        Ok(Self {
            sender: AuSender {
                tx,
                counters: Arc::clone(&counters),
            },
            slot,
            counters,
            stop,
            snapshot,
            task: Some(task),
            thread: Some(thread),
        })
    }

    /// A cloneable input handle.
    #[must_use]
    pub fn sender(&self) -> AuSender {
        self.sender.clone()
    }

    /// Queue `au` without blocking (same as `self.sender().submit(au)`).
    pub fn submit(&self, au: AccessUnit) -> Result<(), SubmitError> {
        self.sender.submit(au)
    }

    /// The output slot.
    #[must_use]
    pub fn slot(&self) -> Arc<FrameSlot> {
        Arc::clone(&self.slot)
    }

    /// Counter snapshot.
    #[must_use]
    pub fn stats(&self) -> PipelineStats {
        self.counters.snapshot()
    }

    /// A handle that reads the counters from elsewhere (the TUI).
    #[must_use]
    pub fn stats_handle(&self) -> StatsHandle {
        StatsHandle(Arc::clone(&self.counters))
    }

    /// Ask for a full-size RGB copy of the next decoded frame ([`DecodedFrame::snapshot`]).
    pub fn request_snapshot(&self) {
        self.snapshot.store(true, Ordering::Relaxed);
    }

    /// Stop the task and the thread, wait for both and return the final counters.
    pub async fn shutdown(mut self) -> Result<PipelineStats, PipelineError> {
        self.stop.cancel();
        let ended = match self.task.take() {
            Some(t) => t.await.map_err(|_| PipelineError::Panicked).and_then(|r| r),
            None => Ok(()),
        };
        // The task has ended and dropped the thread's channel: the thread is done or ending.
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                return Err(PipelineError::Panicked);
            }
        }
        ended.map(|()| self.counters.snapshot())
    }
}

impl Drop for DecodeWorker {
    fn drop(&mut self) {
        self.stop.cancel();
    }
}

/// The task: waits for access units and hands all that have arrived to the decoder's thread,
/// waiting for it on the blocking pool; closes the slot when it ends.
async fn run(
    jobs: std::sync::mpsc::Sender<Batch>,
    mut rx: mpsc::Receiver<AccessUnit>,
    stop: CancellationToken,
    slot: Arc<FrameSlot>,
) -> Result<(), PipelineError> {
    let result = loop {
        let au = tokio::select! {
            biased;
            () = stop.cancelled() => break Ok(()),
            au = rx.recv() => match au {
                Some(au) => au,
                None => break Ok(()),
            },
        };
        let mut units = vec![au];
        while let Ok(au) = rx.try_recv() {
            units.push(au);
        }
        let (done, finished) = std::sync::mpsc::sync_channel(1);
        if jobs.send(Batch { units, done }).is_err() {
            break Err(PipelineError::Panicked);
        }
        match tokio::task::spawn_blocking(move || finished.recv()).await {
            Ok(Ok(())) => {}
            _ => break Err(PipelineError::Panicked),
        }
    };
    drop(jobs);
    slot.close();
    result
}

impl Stage {
    /// Decodes one access unit and publishes its picture (or counts why not).
    fn decode(&mut self, au: AccessUnit) {
        let counters = Arc::clone(&self.counters);
        let c = &*counters;
        if !self.gate.admit(au.index, au.is_idr) {
            bump(&c.skipped_until_idr);
            return;
        }
        let mut damaged = false;
        let decode = match self.dec.decode(&au.data) {
            Ok(d) => d,
            Err(DecodeError::Damaged) if self.cfg.publish_damaged => {
                bump(&c.damaged);
                damaged = true;
                Duration::ZERO
            }
            Err(e) => {
                tracing::debug!(index = au.index, error = %e, "video decode error; waiting for IDR");
                bump(&c.decode_errors);
                self.gate.on_error();
                return;
            }
        };
        let (model, convert) = match self.dec.convert(&self.cfg.model) {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!(error = %e, "model conversion failed");
                bump(&c.decode_errors);
                return;
            }
        };
        let t_prev = Instant::now();
        let preview = self
            .cfg
            .preview
            .as_ref()
            .and_then(|t| self.dec.convert(t).ok().map(|(img, _)| img));
        let snapshot = if self.snapshot.swap(false, Ordering::Relaxed) {
            self.dec
                .frame_size()
                .and_then(|(w, h)| self.dec.convert(&Target::full_rgb(w, h)).ok())
                .map(|(img, _)| img)
        } else {
            None
        };
        let now = Instant::now();
        self.seq += 1;
        let frame = DecodedFrame {
            seq: self.seq,
            index: au.index,
            is_idr: au.is_idr,
            damaged,
            model,
            preview,
            snapshot,
            last_arrival: au.last_arrival,
            decode,
            convert,
            preview_convert: now - t_prev,
        };
        self.count_rate(now);
        c.last_decode_us
            .store(decode.as_micros() as u64, Ordering::Relaxed);
        c.last_convert_us
            .store(convert.as_micros() as u64, Ordering::Relaxed);
        bump(&c.frames);
        if self.slot.publish(frame) {
            bump(&c.overwritten);
        }
    }

    /// Frames per second over the last ~30 publications (wall clock: a statistic).
    fn count_rate(&mut self, now: Instant) {
        self.recent.push_back(now);
        if self.recent.len() > 30 {
            self.recent.pop_front();
        }
        if let (Some(first), true) = (self.recent.front(), self.recent.len() > 1) {
            let span = now.duration_since(*first).as_secs_f64();
            if span > 0.0 {
                let fps = (self.recent.len() - 1) as f64 / span;
                self.counters
                    .fps_milli
                    .store((fps * 1000.0) as u64, Ordering::Relaxed);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::video::annexb::{Reassembler, ReassemblerConfig};
    use crate::video::encode::{
        packetize, read_test_pattern, test_pattern, EncoderConfig, H264Encoder,
    };

    #[test]
    fn gate_waits_for_idr_after_start_error_and_gap() {
        let mut g = IdrGate::new();
        assert!(!g.admit(0, false));
        assert!(g.admit(1, true));
        assert!(g.admit(2, false));
        g.on_error();
        assert!(!g.admit(3, false));
        assert!(g.admit(4, true));
        assert!(g.admit(5, false));
        assert!(!g.admit(7, false), "gap");
        assert!(!g.admit(8, false));
        assert!(g.is_waiting());
        assert!(g.admit(9, true));
        assert!(!g.is_waiting());
    }

    fn units(n: u64, cfg: &EncoderConfig) -> Vec<AccessUnit> {
        let mut enc = H264Encoder::new(cfg.clone()).unwrap();
        let mut r = Reassembler::new(ReassemblerConfig::default());
        let mut out = Vec::new();
        for i in 0..n {
            let au = enc
                .encode_rgb(
                    &test_pattern(i, cfg.width, cfg.height),
                    cfg.width,
                    cfg.height,
                )
                .unwrap();
            for d in packetize(&au, 1460) {
                r.push(Instant::now(), d, &mut out);
            }
        }
        out
    }

    fn small() -> (EncoderConfig, PipelineConfig) {
        let enc = EncoderConfig {
            width: 320,
            height: 240,
            gop: 10,
            ..Default::default()
        };
        let mut p = PipelineConfig::default();
        p.model.crop = Some(Rect::centre_square(320, 240));
        p.queue = 64;
        (enc, p)
    }

    /// The next frame after `last`, within 5 s.
    async fn next_frame(slot: &FrameSlot, last: u64) -> Arc<DecodedFrame> {
        tokio::time::timeout(Duration::from_secs(5), slot.newer(last))
            .await
            .expect("a frame within 5 s")
            .expect("the worker runs")
    }

    #[tokio::test]
    async fn worker_publishes_every_frame_in_order() {
        let (ecfg, pcfg) = small();
        let aus = units(25, &ecfg);
        let w = DecodeWorker::spawn(pcfg.clone()).unwrap();
        let slot = w.slot();
        let mut last = 0;
        for au in aus {
            let idx = au.index;
            if idx == 5 {
                w.request_snapshot();
            }
            w.submit(au).unwrap();
            let f = next_frame(&slot, last).await;
            last = f.seq;
            assert_eq!(f.index, idx);
            assert_eq!((f.model.width, f.model.height), (101, 101));
            let crop = pcfg.model.crop;
            assert_eq!(
                read_test_pattern(&f.model.data, 101, 101, 320, 240, crop),
                Some(idx as u16)
            );
            let p = f.preview.as_ref().unwrap();
            assert_eq!(p.data.len(), 160 * 120 * 3);
            if idx == 5 {
                let snap = f.snapshot.as_ref().unwrap();
                assert_eq!(
                    read_test_pattern(&snap.data, 320, 240, 320, 240, None),
                    Some(5)
                );
            } else {
                assert!(f.snapshot.is_none());
            }
        }
        let stats = w.stats();
        assert_eq!(stats.frames, 25);
        assert_eq!(stats.decode_errors, 0);
        assert!(stats.fps > 0.0);
        let s = w.shutdown().await.unwrap();
        assert_eq!(s.received, 25);
        assert!(slot.is_closed());
    }

    #[tokio::test]
    async fn latest_frame_wins() {
        let (ecfg, pcfg) = small();
        let aus = units(20, &ecfg);
        let w = DecodeWorker::spawn(pcfg).unwrap();
        let slot = w.slot();
        for au in aus {
            w.submit(au).unwrap();
        }
        // Nobody reads while the worker runs: every frame but the last is overwritten unread.
        let t0 = Instant::now();
        while w.stats().frames < 20 && t0.elapsed() < Duration::from_secs(10) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let f = slot.take().unwrap();
        assert_eq!(f.index, 19);
        assert!(slot.take().is_none(), "taken once");
        assert_eq!(slot.latest().unwrap().seq, f.seq);
        assert_eq!(w.stats().overwritten, 19);
        let s = w.shutdown().await.unwrap();
        assert_eq!(s.frames, 20);
    }

    #[tokio::test]
    async fn damaged_unit_skips_until_next_idr() {
        let (ecfg, pcfg) = small();
        let mut aus = units(30, &ecfg);
        // Damage frame 4: cut out a chunk in the middle.
        let d = &mut aus[4].data;
        let mid = d.len() / 2;
        d.drain(mid..mid + d.len() / 4);
        // Lose frame 14 upstream (index gap).
        aus.remove(14);
        let w = DecodeWorker::spawn(pcfg).unwrap();
        let slot = w.slot();
        let mut seen = Vec::new();
        let mut last = 0;
        for au in aus {
            let decodable = !(4..10).contains(&au.index) && !(15..20).contains(&au.index);
            w.submit(au).unwrap();
            if decodable {
                let f = next_frame(&slot, last).await;
                last = f.seq;
                seen.push(f.index);
            }
        }
        let s = w.shutdown().await.unwrap();
        let expect: Vec<u64> = (0..4).chain(10..14).chain(20..30).collect();
        assert_eq!(seen, expect);
        assert_eq!(s.decode_errors, 1);
        assert_eq!(s.skipped_until_idr, 5 + 5);
        assert_eq!(s.frames, expect.len() as u64);
    }

    #[tokio::test]
    async fn full_queue_drops_and_counts() {
        let (ecfg, mut pcfg) = small();
        pcfg.queue = 1;
        let aus = units(10, &ecfg);
        let w = DecodeWorker::spawn(pcfg).unwrap();
        let mut full = 0;
        for au in aus {
            if w.submit(au) == Err(SubmitError::Full) {
                full += 1;
            }
        }
        let s = w.shutdown().await.unwrap();
        assert_eq!(s.dropped_queue_full, full);
        assert_eq!(s.received + s.dropped_queue_full, 10);
    }
}
