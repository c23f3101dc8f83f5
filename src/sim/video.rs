//! The simulator's video: a thread that asks a picture source for each frame's datagrams (already
//! H.264-encoded and cut like the drone's) and sends them to the client's video port, at a fixed
//! frame rate paced by a task on tokio's clock (so paused-time tests see the stream in virtual
//! time). CPU-heavy encoding stays off the async runtime.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use rand::SeedableRng;

use super::drone::{Pose, SimDrone};

/// Produces the datagrams of frame `index` seen from `pose`. Built on the video thread (encoders
/// are not `Send`).
pub trait FrameSource {
    /// The frame's datagrams in sending order.
    fn frame(&mut self, index: u64, pose: Pose) -> Result<Vec<Vec<u8>>, String>;
    /// Frames per second to pace at.
    fn fps(&self) -> f64 {
        30.0
    }
}

/// Makes the picture source on the video thread.
pub type VideoSource = Box<dyn FnOnce() -> Result<Box<dyn FrameSource>, String> + Send>;

/// The built-in test scene as a [`VideoSource`].
pub fn test_pattern_source() -> VideoSource {
    Box::new(|| {
        TestPatternSource::new(crate::video::encode::EncoderConfig::default())
            .map(|s| Box::new(s) as Box<dyn FrameSource>)
            .map_err(|e| crate::exit::causes(&e))
    })
}

/// A looped recording as a [`VideoSource`] (the file is read on the video thread).
pub fn file_source(path: std::path::PathBuf) -> VideoSource {
    Box::new(move || LoopSource::open(&path).map(|s| Box::new(s) as Box<dyn FrameSource>))
}

/// Counters of the streaming thread.
#[derive(Debug, Default)]
pub struct StreamCounters {
    /// Frames sent.
    pub frames: AtomicU64,
    /// Datagrams sent.
    pub datagrams: AtomicU64,
    /// Frames that missed their slot (the source was too slow).
    pub late_frames: AtomicU64,
    /// Datagrams not sent because of an injected fault (loss, truncation, stall, reboot).
    pub fault_dropped: AtomicU64,
    /// Datagrams sent with an injected bit flip.
    pub fault_flipped: AtomicU64,
}

/// One frame the pacing task asks the video thread for: its index, the drone's pose and fault
/// time then, and where to send it; the thread answers on `done` when the datagrams are out.
struct FrameRequest {
    index: u64,
    pose: Pose,
    fault_time: Option<Duration>,
    to: SocketAddr,
    done: mpsc::SyncSender<()>,
}

/// A running video stream: a task on tokio's clock paces the frames; a thread owns the picture
/// source (encoders are not `Send`) and sends each frame's datagrams when asked. The task waits
/// for each frame on tokio's blocking pool, so under a paused test clock time stands still while
/// a frame is made and sent (tokio does not auto-advance while a blocking task runs): a flight
/// under paused time sees the same stream at the same virtual times on every run.
#[derive(Debug)]
pub struct VideoStreamer {
    enabled: Arc<AtomicBool>,
    target: Arc<Mutex<SocketAddr>>,
    counters: Arc<StreamCounters>,
    requests: Arc<Mutex<Option<mpsc::Sender<FrameRequest>>>>,
    pacer: Option<tokio::task::JoinHandle<()>>,
    thread: Option<JoinHandle<()>>,
}

impl VideoStreamer {
    /// Starts the thread and the pacing task (on the current tokio runtime), sending from the
    /// simulator's IP.
    pub fn start(
        source: VideoSource,
        to: SocketAddr,
        drone: Arc<Mutex<SimDrone>>,
        from: Option<SocketAddr>,
    ) -> std::io::Result<VideoStreamer> {
        let bind = SocketAddr::new(from.map_or_else(|| to.ip(), |f| f.ip()), 0);
        let sock = UdpSocket::bind(bind)?;
        let enabled = Arc::new(AtomicBool::new(true));
        let target = Arc::new(Mutex::new(to));
        let counters = Arc::new(StreamCounters::default());
        let (faults, seed) = drone
            .lock()
            .map(|d| (d.faults().clone(), d.config().seed))
            .unwrap_or_default();
        let (req_tx, req_rx) = mpsc::channel::<FrameRequest>();
        let (fps_tx, fps_rx) = mpsc::channel::<Option<f64>>();
        let c = counters.clone();
        let thread = std::thread::Builder::new()
            .name("sim-video".into())
            .spawn(move || {
                let mut source = match source() {
                    Ok(s) => s,
                    Err(err) => {
                        tracing::error!(%err, "sim video source failed");
                        let _ = fps_tx.send(None);
                        return;
                    }
                };
                let _ = fps_tx.send(Some(source.fps()));
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                    faults.seed.unwrap_or(seed) ^ 0x71de_0fa1,
                );
                let mut fc = super::faults::VideoFaultCounts::default();
                while let Ok(req) = req_rx.recv() {
                    match source.frame(req.index, req.pose) {
                        Ok(datagrams) => {
                            let datagrams = if faults.has_video_faults() {
                                let before = fc;
                                let d = faults.apply_video(
                                    &mut rng,
                                    req.fault_time,
                                    datagrams,
                                    &mut fc,
                                );
                                c.fault_dropped.fetch_add(
                                    (fc.lost + fc.truncated + fc.stalled)
                                        - (before.lost + before.truncated + before.stalled),
                                    Ordering::Relaxed,
                                );
                                c.fault_flipped
                                    .fetch_add(fc.flipped - before.flipped, Ordering::Relaxed);
                                d
                            } else {
                                datagrams
                            };
                            for d in &datagrams {
                                if sock.send_to(d, req.to).is_ok() {
                                    c.datagrams.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                            c.frames.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(err) => tracing::warn!(%err, "sim video frame failed"),
                    }
                    let _ = req.done.send(());
                }
            })?;
        let requests = Arc::new(Mutex::new(Some(req_tx)));
        let pacer = tokio::spawn(pace(
            fps_rx,
            requests.clone(),
            drone,
            enabled.clone(),
            target.clone(),
            counters.clone(),
        ));
        Ok(VideoStreamer {
            enabled,
            target,
            counters,
            requests,
            pacer: Some(pacer),
            thread: Some(thread),
        })
    }

    /// Sends to a new address (after `port`).
    pub fn retarget(&self, to: SocketAddr) {
        if let Ok(mut t) = self.target.lock() {
            *t = to;
        }
    }

    /// Pauses or resumes (streamoff / streamon).
    pub fn set_enabled(&self, on: bool) {
        self.enabled.store(on, Ordering::Relaxed);
    }

    /// The thread's counters.
    pub fn counters(&self) -> Arc<StreamCounters> {
        self.counters.clone()
    }

    /// Stops the stream: no frame is asked for after this, the thread ends after the frame it
    /// is making, and is waited for.
    pub fn stop(mut self) {
        self.end();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    fn end(&mut self) {
        if let Some(p) = self.pacer.take() {
            p.abort();
        }
        if let Ok(mut r) = self.requests.lock() {
            r.take();
        }
    }
}

impl Drop for VideoStreamer {
    fn drop(&mut self) {
        self.end();
    }
}

/// The pacing task: one frame request per period of the source's frame rate on tokio's clock,
/// each awaited on the blocking pool (see [`VideoStreamer`]).
async fn pace(
    fps: mpsc::Receiver<Option<f64>>,
    requests: Arc<Mutex<Option<mpsc::Sender<FrameRequest>>>>,
    drone: Arc<Mutex<SimDrone>>,
    enabled: Arc<AtomicBool>,
    target: Arc<Mutex<SocketAddr>>,
    counters: Arc<StreamCounters>,
) {
    let Ok(Ok(Some(fps))) = tokio::task::spawn_blocking(move || fps.recv()).await else {
        return;
    };
    let period = Duration::from_secs_f64(1.0 / fps.clamp(1.0, 120.0));
    let mut ticks = tokio::time::interval(period);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut index = 0u64;
    loop {
        let due = ticks.tick().await;
        if !enabled.load(Ordering::Relaxed) {
            continue;
        }
        let now = crate::time::now();
        let (pose, fault_time) = drone
            .lock()
            .map(|d| (d.pose(), d.fault_time(now)))
            .unwrap_or_default();
        let Ok(to) = target.lock().map(|a| *a) else {
            return;
        };
        let (done, finished) = mpsc::sync_channel(1);
        let req = FrameRequest {
            index,
            pose,
            fault_time,
            to,
            done,
        };
        let sent = requests
            .lock()
            .ok()
            .and_then(|r| r.as_ref().map(|tx| tx.send(req).is_ok()));
        if sent != Some(true) {
            return;
        }
        if tokio::task::spawn_blocking(move || finished.recv())
            .await
            .is_err()
        {
            return;
        }
        // The datagrams are in the client's socket now. A yield lets the runtime look at its
        // sockets without moving a paused clock, so the client reads them at this instant
        // whether or not it woke while the frame was being sent (without it, a paused clock
        // could first jump to the next timer: the frame would arrive a tick late, sometimes).
        tokio::task::yield_now().await;
        index += 1;
        if tokio::time::Instant::now() > due + period {
            counters.late_frames.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The built-in moving test scene (frame index in 16 squares), encoded like the drone's stream.
pub struct TestPatternSource {
    enc: crate::video::encode::H264Encoder,
    w: u32,
    h: u32,
    fps: f64,
}

impl TestPatternSource {
    /// A 960x720, 30 fps, GOP 30 Main-profile stream (the drone's shape).
    pub fn new(
        cfg: crate::video::encode::EncoderConfig,
    ) -> Result<TestPatternSource, crate::video::encode::EncodeError> {
        let (w, h, fps) = (cfg.width, cfg.height, f64::from(cfg.fps.max(1)));
        Ok(TestPatternSource {
            enc: crate::video::encode::H264Encoder::new(cfg)?,
            w,
            h,
            fps,
        })
    }
}

impl FrameSource for TestPatternSource {
    fn frame(&mut self, index: u64, _pose: Pose) -> Result<Vec<Vec<u8>>, String> {
        let rgb = crate::video::encode::test_pattern(index, self.w, self.h);
        let au = self
            .enc
            .encode_rgb(&rgb, self.w, self.h)
            .map_err(|e| crate::exit::causes(&e))?;
        Ok(crate::video::encode::packetize_tello(&au)
            .map(<[u8]>::to_vec)
            .collect())
    }
    fn fps(&self) -> f64 {
        self.fps
    }
}

/// A recorded stream (`.h264` with or without timing sidecar, or any container FFmpeg reads),
/// looped from its first IDR, sent as the drone would cut it.
pub struct LoopSource {
    units: Vec<Vec<u8>>,
    next: usize,
}

impl LoopSource {
    /// Reads the file; errors name the problem (empty, not H.264, no IDR...).
    pub fn open(path: &std::path::Path) -> Result<LoopSource, String> {
        let is_raw = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("h264") || e.eq_ignore_ascii_case("264"));
        let units = if is_raw {
            crate::video::record::read_recording(path)
                .map(|r| r.units)
                .map_err(|e| crate::exit::causes(&e))?
        } else {
            crate::video::record::read_container(path).map_err(|e| crate::exit::causes(&e))?
        };
        let first_idr = units
            .iter()
            .position(|u| u.is_idr)
            .ok_or_else(|| format!("{}: no IDR frame", path.display()))?;
        let units: Vec<Vec<u8>> = units.into_iter().skip(first_idr).map(|u| u.data).collect();
        Ok(LoopSource { units, next: 0 })
    }
}

impl FrameSource for LoopSource {
    fn frame(&mut self, _index: u64, _pose: Pose) -> Result<Vec<Vec<u8>>, String> {
        let au = self.units.get(self.next).ok_or("empty recording")?;
        self.next = (self.next + 1) % self.units.len().max(1);
        Ok(crate::video::encode::packetize_tello(au)
            .map(<[u8]>::to_vec)
            .collect())
    }
}
