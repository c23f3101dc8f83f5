//! The simulator's video: a thread that asks a picture source for each frame's datagrams (already
//! H.264-encoded and cut like the drone's) and sends them at a fixed frame rate, paced in real
//! time, to the client's video port. CPU-heavy encoding stays off the async runtime.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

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

/// A running video thread.
#[derive(Debug)]
pub struct VideoStreamer {
    enabled: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    target: Arc<Mutex<SocketAddr>>,
    counters: Arc<StreamCounters>,
    thread: Option<JoinHandle<()>>,
}

impl VideoStreamer {
    /// Starts the thread, sending from the simulator's IP.
    pub fn start(
        source: VideoSource,
        to: SocketAddr,
        drone: Arc<Mutex<SimDrone>>,
        from: Option<SocketAddr>,
    ) -> std::io::Result<VideoStreamer> {
        let bind = SocketAddr::new(from.map_or_else(|| to.ip(), |f| f.ip()), 0);
        let sock = UdpSocket::bind(bind)?;
        let enabled = Arc::new(AtomicBool::new(true));
        let stop = Arc::new(AtomicBool::new(false));
        let target = Arc::new(Mutex::new(to));
        let counters = Arc::new(StreamCounters::default());
        let (e, s, t, c) = (
            enabled.clone(),
            stop.clone(),
            target.clone(),
            counters.clone(),
        );
        let thread = std::thread::Builder::new()
            .name("sim-video".into())
            .spawn(move || {
                let mut source = match source() {
                    Ok(s) => s,
                    Err(err) => {
                        tracing::error!(%err, "sim video source failed");
                        return;
                    }
                };
                let period = Duration::from_secs_f64(1.0 / source.fps().clamp(1.0, 120.0));
                let (faults, seed) = drone
                    .lock()
                    .map(|d| (d.faults().clone(), d.config().seed))
                    .unwrap_or_default();
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                    faults.seed.unwrap_or(seed) ^ 0x71de_0fa1,
                );
                let mut fc = super::faults::VideoFaultCounts::default();
                let mut next = Instant::now();
                let mut index = 0u64;
                while !s.load(Ordering::Relaxed) {
                    if !e.load(Ordering::Relaxed) {
                        std::thread::sleep(Duration::from_millis(20));
                        next = Instant::now();
                        continue;
                    }
                    let (pose, ft) = drone
                        .lock()
                        .map(|d| (d.pose(), d.fault_time(Instant::now())))
                        .unwrap_or_default();
                    let to = t.lock().map(|a| *a).unwrap_or(to);
                    match source.frame(index, pose) {
                        Ok(datagrams) => {
                            let datagrams = if faults.has_video_faults() {
                                let before = fc;
                                let d = faults.apply_video(&mut rng, ft, datagrams, &mut fc);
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
                                if sock.send_to(d, to).is_ok() {
                                    c.datagrams.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                            c.frames.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(err) => tracing::warn!(%err, "sim video frame failed"),
                    }
                    index += 1;
                    next += period;
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    } else if now - next > period {
                        c.late_frames.fetch_add(1, Ordering::Relaxed);
                        next = now;
                    }
                }
            })?;
        Ok(VideoStreamer {
            enabled,
            stop,
            target,
            counters,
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

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for VideoStreamer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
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
