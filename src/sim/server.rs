//! The simulator's UDP shell: one socket on the command port (replies and state lines leave from
//! it, so their source is the drone's address, as on the real drone), a timer that drives
//! [`SimDrone`], and a video thread that streams H.264 after `streamon`.
//!
//! Usable in-process ([`SimServer::spawn`], for tests) and as `tello-yaw sim`.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

use super::drone::{Output, SimConfig, SimDrone, SimSnapshot};
use super::video::{VideoSource, VideoStreamer};

/// A running simulated drone.
#[derive(Debug)]
pub struct SimServer {
    addr: SocketAddr,
    drone: Arc<Mutex<SimDrone>>,
    cancel: CancellationToken,
    task: tokio::task::JoinHandle<()>,
}

fn lock(d: &Mutex<SimDrone>) -> MutexGuard<'_, SimDrone> {
    // A panic while holding the lock cannot leave the drone half-updated in a way that matters
    // to a simulator; keep serving.
    d.lock().unwrap_or_else(|p| p.into_inner())
}

impl SimServer {
    /// Binds `bind` (use port 0 in tests) and starts serving. `video` makes the pictures sent after
    /// `streamon`; `None` streams nothing.
    pub async fn spawn(
        bind: SocketAddr,
        cfg: SimConfig,
        video: Option<VideoSource>,
    ) -> std::io::Result<SimServer> {
        let sock = UdpSocket::bind(bind).await?;
        let addr = sock.local_addr()?;
        let drone = Arc::new(Mutex::new(SimDrone::new(cfg, Instant::now())));
        let cancel = CancellationToken::new();
        let task = tokio::spawn(serve(sock, drone.clone(), cancel.clone(), video));
        tracing::info!(%addr, "simulated Tello listening");
        Ok(SimServer {
            addr,
            drone,
            cancel,
            task,
        })
    }

    /// The command address clients send to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The drone's state now.
    pub fn snapshot(&self) -> SimSnapshot {
        let mut d = lock(&self.drone);
        d.step(Instant::now());
        d.snapshot()
    }

    /// Runs `f` on the simulated drone (tests, fault injection).
    pub fn with_drone<R>(&self, f: impl FnOnce(&mut SimDrone) -> R) -> R {
        f(&mut lock(&self.drone))
    }

    /// The simulator's own event log.
    pub fn log(&self) -> Vec<super::drone::SimLog> {
        lock(&self.drone).log().to_vec()
    }

    /// Stops serving and waits for the task.
    pub async fn shutdown(self) {
        self.cancel.cancel();
        let _ = self.task.await;
    }

    /// Serves until `cancel` fires (for `tello-yaw sim`).
    pub async fn run_until(self, cancel: CancellationToken) {
        cancel.cancelled().await;
        self.shutdown().await;
    }
}

async fn serve(
    sock: UdpSocket,
    drone: Arc<Mutex<SimDrone>>,
    cancel: CancellationToken,
    video: Option<VideoSource>,
) {
    let mut buf = vec![0u8; 2048];
    let mut streamer: Option<VideoStreamer> = None;
    let mut video = video;
    loop {
        // Flush everything due.
        loop {
            let out = lock(&drone).poll_output(Instant::now());
            let Some(out) = out else { break };
            match out {
                Output::Reply { to, text } => {
                    tracing::debug!(%to, %text, "sim reply");
                    if let Err(e) = sock.send_to(text.as_bytes(), to).await {
                        tracing::debug!(%e, "sim reply send failed");
                    }
                }
                Output::State { to, line } => {
                    if let Err(e) = sock.send_to(line.as_bytes(), to).await {
                        tracing::trace!(%e, "sim state send failed");
                    }
                }
                Output::VideoOn { to } => {
                    if let Some(s) = &streamer {
                        s.retarget(to);
                    } else if let Some(src) = video.take() {
                        match VideoStreamer::start(src, to, drone.clone(), sock.local_addr().ok()) {
                            Ok(s) => streamer = Some(s),
                            Err(e) => tracing::warn!(%e, "sim video could not start"),
                        }
                    }
                    if let Some(s) = &streamer {
                        s.set_enabled(true);
                    }
                }
                Output::VideoOff => {
                    if let Some(s) = &streamer {
                        s.set_enabled(false);
                    }
                }
            }
        }
        let deadline = lock(&drone).next_deadline(Instant::now());
        tokio::select! {
            _ = cancel.cancelled() => break,
            r = sock.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    let data = buf.get(..n).unwrap_or_default();
                    tracing::debug!(%from, text = %String::from_utf8_lossy(data), "sim received");
                    lock(&drone).handle(Instant::now(), from, data);
                }
                // ICMP errors from a closed client port surface here on some systems: not fatal.
                Err(e) => tracing::debug!(%e, "sim recv error"),
            },
            _ = tokio::time::sleep_until(tokio::time::Instant::from_std(deadline)) => {}
        }
    }
    if let Some(s) = streamer {
        s.stop();
    }
}
