//! The simulator's video: a thread that asks a picture source for each frame's datagrams (already
//! H.264-encoded and cut like the drone's) and sends them at a fixed frame rate, paced in real
//! time, to the client's video port. CPU-heavy encoding stays off the async runtime.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::drone::{Pose, SimDrone};

/// Produces the datagrams of frame `index` seen from `pose`.
pub trait FrameSource: Send {
    /// The frame's datagrams in sending order.
    fn frame(&mut self, index: u64, pose: Pose) -> Result<Vec<Vec<u8>>, String>;
    /// Frames per second to pace at.
    fn fps(&self) -> f64 {
        30.0
    }
}

/// A boxed picture source.
pub type VideoSource = Box<dyn FrameSource>;

/// Counters of the streaming thread.
#[derive(Debug, Default)]
pub struct StreamCounters {
    /// Frames sent.
    pub frames: AtomicU64,
    /// Datagrams sent.
    pub datagrams: AtomicU64,
    /// Frames that missed their slot (the source was too slow).
    pub late_frames: AtomicU64,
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
        mut source: VideoSource,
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
                let period = Duration::from_secs_f64(1.0 / source.fps().clamp(1.0, 120.0));
                let mut next = Instant::now();
                let mut index = 0u64;
                while !s.load(Ordering::Relaxed) {
                    if !e.load(Ordering::Relaxed) {
                        std::thread::sleep(Duration::from_millis(20));
                        next = Instant::now();
                        continue;
                    }
                    let pose = drone.lock().map(|d| d.pose()).unwrap_or_default();
                    let to = t.lock().map(|a| *a).unwrap_or(to);
                    match source.frame(index, pose) {
                        Ok(datagrams) => {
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
