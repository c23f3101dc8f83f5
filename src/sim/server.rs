//! The simulator's UDP shell: one socket on the command port (replies and state lines leave from
//! it, so their source is the drone's address, as on the real drone), a timer that drives
//! [`SimDrone`], and a video stream (a thread encoding, paced by a task on tokio's clock) of H.264 after `streamon`.
//!
//! Usable in-process ([`SimServer::spawn`], for tests) and as `tello-yaw sim`.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};

use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

use crate::time::now;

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

/// tokio's clock (the real one, or the test's paused one), as the client's link uses.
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
        let drone = Arc::new(Mutex::new(SimDrone::new(cfg, now())));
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
        d.step(now());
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
    let foreign_hz = lock(&drone).faults().foreign_hz;
    let mut foreign = if foreign_hz > 0.0 {
        Foreign::bind(sock.local_addr().ok()).await
    } else {
        None
    };
    let foreign_period = std::time::Duration::from_secs_f64(1.0 / foreign_hz.max(1e-3));
    let mut next_foreign = tokio::time::Instant::now() + foreign_period;
    loop {
        // Flush everything due.
        loop {
            let out = lock(&drone).poll_output(now());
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
        let deadline = lock(&drone).next_deadline(now());
        tokio::select! {
            _ = cancel.cancelled() => break,
            r = sock.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    let data = buf.get(..n).unwrap_or_default();
                    tracing::debug!(%from, text = %String::from_utf8_lossy(data), "sim received");
                    lock(&drone).handle(now(), from, data);
                }
                // ICMP errors from a closed client port surface here on some systems: not fatal.
                Err(e) => tracing::debug!(%e, "sim recv error"),
            },
            _ = tokio::time::sleep_until(tokio::time::Instant::from_std(deadline)) => {}
            _ = tokio::time::sleep_until(next_foreign), if foreign.is_some() => {
                next_foreign += foreign_period;
                let (client, ports) = {
                    let d = lock(&drone);
                    (d.client(), d.client_ports())
                };
                if let (Some(f), Some(c)) = (foreign.as_mut(), client) {
                    f.send(c, ports).await;
                }
            }
        }
    }
    if let Some(s) = streamer {
        s.stop();
    }
}

/// Fault `foreign`: a sender at another address that sprays the client's ports with things a
/// client must ignore: fake replies, a state line claiming 1 % battery on the ground, junk H.264,
/// oversized and non-UTF-8 datagrams.
struct Foreign {
    sock: UdpSocket,
    n: u64,
}

impl Foreign {
    async fn bind(sim: Option<SocketAddr>) -> Option<Foreign> {
        use std::net::{IpAddr, Ipv4Addr};
        // On loopback every 127/8 address is ours: use a neighbour of the simulator's.
        let ip = match sim.map(|a| a.ip()) {
            Some(IpAddr::V4(v4)) if v4.is_loopback() || v4.is_unspecified() => {
                if v4.octets() == [127, 0, 0, 2] {
                    IpAddr::V4(Ipv4Addr::new(127, 0, 0, 3))
                } else {
                    IpAddr::V4(Ipv4Addr::new(127, 0, 0, 2))
                }
            }
            Some(ip) => ip,
            None => IpAddr::V4(Ipv4Addr::new(127, 0, 0, 2)),
        };
        match UdpSocket::bind(SocketAddr::new(ip, 0)).await {
            Ok(sock) => Some(Foreign { sock, n: 0 }),
            Err(e) => {
                tracing::warn!(%e, %ip, "fault `foreign`: no socket for the foreign sender");
                None
            }
        }
    }

    async fn send(&mut self, client: SocketAddr, (state_port, video_port): (u16, u16)) {
        self.n += 1;
        let replies: [&[u8]; 4] = [b"ok", b"error", b"100\r\n", &[0xff, 0xfe, 0x00, 0x80]];
        let reply = replies[(self.n % 4) as usize];
        let state = b"pitch:0;roll:0;yaw:0;vgx:0;vgy:0;vgz:0;templ:60;temph:62;tof:10;h:0;bat:1;\
baro:0.00;time:0;agx:0.00;agy:0.00;agz:-1000.00;\r\n";
        let mut video = vec![0u8, 0, 0, 1, 0x65];
        video.extend((0..1455u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8));
        let big = vec![b'A'; if self.n.is_multiple_of(5) { 9000 } else { 10 }];
        let to_state = SocketAddr::new(client.ip(), state_port);
        let to_video = SocketAddr::new(client.ip(), video_port);
        for (data, to) in [
            (reply, client),
            (&state[..], to_state),
            (&video[..], to_video),
            (&big[..], to_state),
        ] {
            if let Err(e) = self.sock.send_to(data, to).await {
                tracing::trace!(%e, "foreign send failed");
            }
        }
    }
}
