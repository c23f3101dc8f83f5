//! The UDP link to the drone: a tokio task that owns the command, state and video sockets and
//! drives the sans-IO [`Session`].
//!
//! - The command socket is bound to a fixed local port (default 8889): a real drone keeps replying
//!   to the first endpoint it saw.
//! - Datagrams from any address other than the drone's are ignored and counted, on every port.
//! - State lines are parsed and published as the latest value ([`tokio::sync::watch`]).
//! - Video datagrams are read by a thread of their own ([`video_rx`]: large receive buffer,
//!   kernel drop count) and go, timestamped on arrival at the link task, to a [`VideoSink`] (the
//!   reassembler), called on the link task: it must be cheap (no decoding there).
//! - If the state/video ports bound here are not the SDK defaults, [`Link::enter_sdk`] sends SDK
//!   3.0's `port` command so the drone sends there.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

use crate::time::{now, Clock};

pub mod video_rx;

pub use video_rx::VideoSocketInfo;

use crate::tello::command::{Command, Port, Rc};
use crate::tello::session::{Event, SessionStats, Tag};
use crate::tello::{
    Reply, Session, SessionConfig, State, COMMAND_PORT, DEFAULT_DRONE_IP, STATE_PORT, VIDEO_PORT,
};

/// Receives each video datagram with its arrival time.
pub type VideoSink = Box<dyn FnMut(Instant, &[u8]) + Send>;

/// Addresses and timing of the link. Defaults fit a real drone.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    /// The drone's command address (default 192.168.10.1:8889).
    pub drone: SocketAddr,
    /// Local command socket (default 0.0.0.0:8889, fixed on purpose).
    pub local: SocketAddr,
    /// Local state socket (default 0.0.0.0:8890).
    pub state_bind: SocketAddr,
    /// Local video socket (default 0.0.0.0:11111); `None` binds none.
    pub video_bind: Option<SocketAddr>,
    /// Session timeouts and keepalive.
    pub session: SessionConfig,
    /// How many times `command` is sent before giving up (it is idempotent).
    pub connect_attempts: u32,
    /// Who reads the video socket (default: a thread of its own).
    pub video_reader: VideoReader,
}

/// Who reads the video socket.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum VideoReader {
    /// A thread that does nothing else, with a large receive buffer and the kernel's drop count
    /// (`video_rx`): a burst of datagrams never waits for the runtime. For flights.
    #[default]
    Thread,
    /// A task on the runtime. Under tokio's paused clock (tests) the datagrams are then read at
    /// the virtual instant they arrive: a thread reads them in real time, and the paused clock
    /// may move on first.
    Task,
}

impl Default for LinkConfig {
    fn default() -> Self {
        let any = |p: u16| SocketAddr::from(([0, 0, 0, 0], p));
        LinkConfig {
            drone: SocketAddr::new(
                DEFAULT_DRONE_IP.parse().unwrap_or([192, 168, 10, 1].into()),
                COMMAND_PORT,
            ),
            local: any(COMMAND_PORT),
            state_bind: any(STATE_PORT),
            video_bind: Some(any(VIDEO_PORT)),
            session: SessionConfig::default(),
            connect_attempts: 3,
            video_reader: VideoReader::Thread,
        }
    }
}

impl LinkConfig {
    /// Everything on loopback with ephemeral local ports, talking to `drone` (tests, demo).
    pub fn loopback(drone: SocketAddr) -> LinkConfig {
        let lo = |p: u16| SocketAddr::from(([127, 0, 0, 1], p));
        LinkConfig {
            drone,
            local: lo(0),
            state_bind: lo(0),
            video_bind: Some(lo(0)),
            ..LinkConfig::default()
        }
    }
}

/// Link failures.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// A socket could not be bound or used.
    #[error("{what} {addr}")]
    Io {
        /// Which socket.
        what: &'static str,
        /// Its address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// No reply in time.
    #[error("no reply to `{0}` in time")]
    Timeout(String),
    /// Cancelled by an emergency.
    #[error("`{0}` cancelled")]
    Cancelled(String),
    /// The drone refused.
    #[error("drone answered `{reply}` to `{command}`")]
    Refused {
        /// What was sent.
        command: String,
        /// What came back.
        reply: String,
    },
    /// The command queue is full.
    #[error("command queue full")]
    Busy,
    /// The link task has stopped.
    #[error("link closed")]
    Closed,
}

/// A state line with its arrival time.
#[derive(Debug, Clone)]
pub struct StateSample {
    /// The parsed line.
    pub state: State,
    /// When it arrived.
    pub at: Instant,
    /// Sequence number (1 = first).
    pub seq: u64,
}

/// Traffic the flight log records.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LinkEvent {
    /// A datagram sent on the command channel.
    Sent {
        /// Its text.
        text: String,
    },
    /// A reply matched to its command.
    Reply {
        /// The command.
        command: String,
        /// The reply.
        reply: String,
        /// Round trip, ms.
        rtt_ms: f64,
    },
    /// A command that got no reply in time.
    Timeout {
        /// The command.
        command: String,
    },
    /// A late or unsolicited datagram.
    Stray {
        /// What it said.
        reply: String,
        /// True if it was a late reply.
        late: bool,
    },
}

/// Counters shared with the UI.
#[derive(Debug, Default)]
pub struct LinkCounters {
    /// Datagrams from addresses that are not the drone's.
    pub foreign: AtomicU64,
    /// State lines parsed.
    pub state_lines: AtomicU64,
    /// State datagrams with nothing readable.
    pub state_bad: AtomicU64,
    /// Video datagrams received.
    pub video_datagrams: AtomicU64,
    /// Video bytes received.
    pub video_bytes: AtomicU64,
    /// Video datagrams the kernel dropped for this socket's full receive buffer
    /// (`SO_RXQ_OVFL`, Linux; as of the last datagram received).
    pub video_socket_drops: AtomicU64,
    /// Video datagrams dropped because the queue to the link task was full.
    pub video_queue_drops: AtomicU64,
    session: Mutex<SessionStats>,
}

/// A copy of the counters.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct LinkSnapshot {
    /// See [`LinkCounters::foreign`].
    pub foreign: u64,
    /// See [`LinkCounters::state_lines`].
    pub state_lines: u64,
    /// See [`LinkCounters::state_bad`].
    pub state_bad: u64,
    /// See [`LinkCounters::video_datagrams`].
    pub video_datagrams: u64,
    /// See [`LinkCounters::video_bytes`].
    pub video_bytes: u64,
    /// See [`LinkCounters::video_socket_drops`].
    pub video_socket_drops: u64,
    /// See [`LinkCounters::video_queue_drops`].
    pub video_queue_drops: u64,
    /// The session's totals.
    pub session: SessionStats,
}

impl LinkCounters {
    /// A consistent-enough copy.
    pub fn snapshot(&self) -> LinkSnapshot {
        LinkSnapshot {
            foreign: self.foreign.load(Ordering::Relaxed),
            state_lines: self.state_lines.load(Ordering::Relaxed),
            state_bad: self.state_bad.load(Ordering::Relaxed),
            video_datagrams: self.video_datagrams.load(Ordering::Relaxed),
            video_bytes: self.video_bytes.load(Ordering::Relaxed),
            video_socket_drops: self.video_socket_drops.load(Ordering::Relaxed),
            video_queue_drops: self.video_queue_drops.load(Ordering::Relaxed),
            session: self.session.lock().map(|s| *s).unwrap_or_default(),
        }
    }
}

enum Request {
    Command(Command, oneshot::Sender<Result<Reply, LinkError>>),
    Rc(Rc),
    Emergency,
    InControl(bool),
}

/// A handle to the running link. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Link {
    req: mpsc::Sender<Request>,
    state: watch::Receiver<Option<StateSample>>,
    events: broadcast::Sender<LinkEvent>,
    counters: Arc<LinkCounters>,
    cancel: CancellationToken,
    state_port: u16,
    video_port: Option<u16>,
    video_socket: Option<VideoSocketInfo>,
    drone: SocketAddr,
}

impl std::fmt::Debug for Request {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Request::Command(c, _) => write!(f, "Command({c})"),
            Request::Rc(r) => write!(f, "Rc({r:?})"),
            Request::Emergency => f.write_str("Emergency"),
            Request::InControl(b) => write!(f, "InControl({b})"),
        }
    }
}

async fn bind(what: &'static str, addr: SocketAddr) -> Result<UdpSocket, LinkError> {
    UdpSocket::bind(addr)
        .await
        .map_err(|source| LinkError::Io { what, addr, source })
}

impl Link {
    /// Binds the sockets and starts the link task. Sends nothing yet: call [`Link::enter_sdk`].
    pub async fn start(cfg: LinkConfig, video: Option<VideoSink>) -> Result<Link, LinkError> {
        let cmd = bind("command socket", cfg.local).await?;
        let st = bind("state socket", cfg.state_bind).await?;
        let counters = Arc::new(LinkCounters::default());
        let (vid, video_port, video_socket) = match cfg.video_bind {
            Some(addr) => {
                let io = |source| LinkError::Io {
                    what: "video socket",
                    addr,
                    source,
                };
                let (sock, info) = video_rx::bind(addr).map_err(io)?;
                let port = sock.local_addr().map_err(io)?.port();
                if let Some(w) = info.warning() {
                    tracing::warn!("{w}");
                }
                let (tx, rx) = mpsc::channel(video_rx::QUEUE_DATAGRAMS);
                match cfg.video_reader {
                    VideoReader::Thread => {
                        video_rx::spawn(sock, info, tx, counters.clone()).map_err(io)?;
                    }
                    VideoReader::Task => {
                        video_rx::spawn_task(sock, tx, counters.clone()).map_err(io)?;
                    }
                }
                (Some(rx), Some(port), Some(info))
            }
            None => (None, None, None),
        };
        let state_port = st.local_addr().map(|a| a.port()).unwrap_or(STATE_PORT);
        let (req_tx, req_rx) = mpsc::channel(256);
        let (state_tx, state_rx) = watch::channel(None);
        let (ev_tx, _) = broadcast::channel(1024);
        let cancel = CancellationToken::new();
        let task = LinkTask {
            drone: cfg.drone,
            session: Session::new(cfg.session.clone()),
            clock: Clock::start(),
            cmd,
            st,
            vid,
            video,
            state_tx,
            events: ev_tx.clone(),
            counters: counters.clone(),
            pending: HashMap::new(),
            state_seq: 0,
        };
        tokio::spawn(task.run(req_rx, cancel.clone()));
        Ok(Link {
            req: req_tx,
            state: state_rx,
            events: ev_tx,
            counters,
            cancel,
            state_port,
            video_port,
            video_socket,
            drone: cfg.drone,
        })
    }

    /// `command` (retried: it is idempotent), then `port` if the local state/video ports are not
    /// the defaults.
    pub async fn enter_sdk(&self, attempts: u32) -> Result<(), LinkError> {
        let mut last = LinkError::Closed;
        for _ in 0..attempts.max(1) {
            match self.send(Command::Command).await {
                Ok(_) => {
                    last = LinkError::Closed;
                    break;
                }
                Err(e @ LinkError::Timeout(_)) => last = e,
                Err(e) => return Err(e),
            }
        }
        if !matches!(last, LinkError::Closed) {
            return Err(last);
        }
        let vp = self.video_port.unwrap_or(VIDEO_PORT);
        if self.state_port != STATE_PORT || vp != VIDEO_PORT {
            let (Ok(s), Ok(v)) = (Port::new(self.state_port.into()), Port::new(vp.into())) else {
                return Err(LinkError::Refused {
                    command: "port".into(),
                    reply: "local port below 1025".into(),
                });
            };
            // Idempotent like `command`: a lost reply is worth another try.
            let mut tries = 0;
            loop {
                tries += 1;
                match self.send(Command::Port(s, v)).await {
                    Ok(_) => break,
                    Err(LinkError::Timeout(_)) if tries < attempts.max(1) => {}
                    Err(e) => return Err(e),
                }
            }
        }
        Ok(())
    }

    /// Sends a command and waits for its reply. `error`/`unknown command` replies are returned as
    /// [`LinkError::Refused`].
    pub async fn send(&self, command: Command) -> Result<Reply, LinkError> {
        let text = command.encode();
        let reply = self.send_raw(command).await?;
        match reply {
            Reply::Error(_) | Reply::UnknownCommand(_) | Reply::OutOfRange | Reply::Binary(_) => {
                Err(LinkError::Refused {
                    command: text,
                    reply: reply.to_string(),
                })
            }
            r => Ok(r),
        }
    }

    /// Sends a command and returns whatever reply came.
    pub async fn send_raw(&self, command: Command) -> Result<Reply, LinkError> {
        let (tx, rx) = oneshot::channel();
        self.req
            .send(Request::Command(command, tx))
            .await
            .map_err(|_| LinkError::Closed)?;
        rx.await.map_err(|_| LinkError::Closed)?
    }

    /// Sends `rc` now (no reply). Never blocks.
    pub fn rc(&self, rc: Rc) -> Result<(), LinkError> {
        self.req.try_send(Request::Rc(rc)).map_err(|e| match e {
            mpsc::error::TrySendError::Full(_) => LinkError::Busy,
            mpsc::error::TrySendError::Closed(_) => LinkError::Closed,
        })
    }

    /// Sends `emergency` ahead of everything (no reply awaited).
    pub async fn emergency(&self) -> Result<(), LinkError> {
        self.req
            .send(Request::Emergency)
            .await
            .map_err(|_| LinkError::Closed)
    }

    /// While in control, the link keeps the drone from its 15 s auto-land.
    pub async fn set_in_control(&self, on: bool) {
        let _ = self.req.send(Request::InControl(on)).await;
    }

    /// The newest state line.
    pub fn state(&self) -> watch::Receiver<Option<StateSample>> {
        self.state.clone()
    }

    /// Command traffic, for the flight log.
    pub fn events(&self) -> broadcast::Receiver<LinkEvent> {
        self.events.subscribe()
    }

    /// Counters.
    pub fn counters(&self) -> LinkSnapshot {
        self.counters.snapshot()
    }

    /// Local state port.
    pub fn state_port(&self) -> u16 {
        self.state_port
    }

    /// Local video port, if bound.
    pub fn video_port(&self) -> Option<u16> {
        self.video_port
    }

    /// What the video socket got from the kernel (buffer size, drop counter), if bound.
    pub fn video_socket(&self) -> Option<VideoSocketInfo> {
        self.video_socket
    }

    /// The drone's address.
    pub fn drone(&self) -> SocketAddr {
        self.drone
    }

    /// Stops the link task (after flushing what it was sending).
    pub fn close(&self) {
        self.cancel.cancel();
    }
}

struct LinkTask {
    drone: SocketAddr,
    session: Session,
    /// The session's time line (its epoch: the link's start).
    clock: Clock,
    cmd: UdpSocket,
    st: UdpSocket,
    vid: Option<mpsc::Receiver<video_rx::VideoDatagram>>,
    video: Option<VideoSink>,
    state_tx: watch::Sender<Option<StateSample>>,
    events: broadcast::Sender<LinkEvent>,
    counters: Arc<LinkCounters>,
    pending: HashMap<Tag, oneshot::Sender<Result<Reply, LinkError>>>,
    state_seq: u64,
}

async fn recv_video(
    rx: &mut Option<mpsc::Receiver<video_rx::VideoDatagram>>,
) -> Option<video_rx::VideoDatagram> {
    match rx {
        Some(r) => r.recv().await,
        None => std::future::pending().await,
    }
}

impl LinkTask {
    async fn run(mut self, mut req: mpsc::Receiver<Request>, cancel: CancellationToken) {
        let mut cbuf = vec![0u8; 4096];
        let mut sbuf = vec![0u8; 4096];
        loop {
            self.flush().await;
            let wake = self
                .session
                .poll_timeout()
                .map_or_else(|| now() + Duration::from_secs(1), |m| self.clock.instant(m));
            tokio::select! {
                biased;
                _ = cancel.cancelled() => break,
                r = req.recv() => match r {
                    Some(r) => self.request(r),
                    None => break,
                },
                r = self.cmd.recv_from(&mut cbuf) => if let Ok((n, from)) = r {
                    if from == self.drone {
                        self.session.handle_datagram(self.clock.now(), cbuf.get(..n).unwrap_or_default());
                    } else {
                        self.foreign(from, "command");
                    }
                },
                r = self.st.recv_from(&mut sbuf) => if let Ok((n, from)) = r {
                    if from.ip() == self.drone.ip() {
                        self.state(cbuf_slice(&sbuf, n));
                    } else {
                        self.foreign(from, "state");
                    }
                },
                d = recv_video(&mut self.vid) => match d {
                    Some(d) if d.from.ip() == self.drone.ip() => {
                        self.counters.video_datagrams.fetch_add(1, Ordering::Relaxed);
                        self.counters.video_bytes.fetch_add(d.data.len() as u64, Ordering::Relaxed);
                        if let Some(sink) = self.video.as_mut() {
                            sink(now(), &d.data);
                        }
                    }
                    Some(d) => self.foreign(d.from, "video"),
                    // The reader thread ended (it cannot outlive its queue otherwise).
                    None => self.vid = None,
                },
                _ = tokio::time::sleep_until(tokio::time::Instant::from_std(wake)) => {
                    self.session.handle_timeout(self.clock.now());
                }
            }
        }
        // Flush what is queued (a final rc 0 0 0 0 or land must leave).
        self.session.handle_timeout(self.clock.now());
        self.flush().await;
        for (_, tx) in self.pending.drain() {
            let _ = tx.send(Err(LinkError::Closed));
        }
    }

    fn foreign(&self, from: SocketAddr, port: &str) {
        self.counters.foreign.fetch_add(1, Ordering::Relaxed);
        tracing::debug!(%from, port, "ignored datagram from a foreign address");
    }

    fn state(&mut self, data: &[u8]) {
        match State::parse(data) {
            Some(state) => {
                self.state_seq += 1;
                self.counters.state_lines.fetch_add(1, Ordering::Relaxed);
                let _ = self.state_tx.send(Some(StateSample {
                    state,
                    at: now(),
                    seq: self.state_seq,
                }));
            }
            None => {
                self.counters.state_bad.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn request(&mut self, r: Request) {
        let t = self.clock.now();
        match r {
            Request::Command(c, tx) => match self.session.submit(t, c) {
                Ok(tag) => {
                    self.pending.insert(tag, tx);
                }
                Err(_) => {
                    let _ = tx.send(Err(LinkError::Busy));
                }
            },
            Request::Rc(rc) => self.session.rc(t, rc),
            Request::Emergency => self.session.emergency(t),
            Request::InControl(on) => self.session.set_in_control(on),
        }
    }

    async fn flush(&mut self) {
        let t = self.clock.now();
        while let Some(bytes) = self.session.poll_transmit(t) {
            if let Err(e) = self.cmd.send_to(&bytes, self.drone).await {
                tracing::warn!(%e, "command send failed");
            }
            let text = String::from_utf8_lossy(&bytes).into_owned();
            tracing::trace!(%text, "sent");
            let _ = self.events.send(LinkEvent::Sent { text });
        }
        while let Some(ev) = self.session.poll_event() {
            match ev {
                Event::Reply {
                    tag,
                    command,
                    reply,
                    rtt,
                } => {
                    let _ = self.events.send(LinkEvent::Reply {
                        command: command.encode(),
                        reply: reply.to_string(),
                        rtt_ms: rtt.as_secs_f64() * 1e3,
                    });
                    if let Some(tx) = self.pending.remove(&tag) {
                        let _ = tx.send(Ok(reply));
                    }
                }
                Event::Timeout { tag, command } => {
                    tracing::warn!(command = %command, "no reply in time");
                    let _ = self.events.send(LinkEvent::Timeout {
                        command: command.encode(),
                    });
                    if let Some(tx) = self.pending.remove(&tag) {
                        let _ = tx.send(Err(LinkError::Timeout(command.encode())));
                    }
                }
                Event::Cancelled { tag, command } => {
                    if let Some(tx) = self.pending.remove(&tag) {
                        let _ = tx.send(Err(LinkError::Cancelled(command.encode())));
                    }
                }
                Event::Sent { tag, .. } => {
                    if let Some(tx) = self.pending.remove(&tag) {
                        let _ = tx.send(Ok(Reply::Ok(None)));
                    }
                }
                Event::Late(r) => {
                    tracing::debug!(reply = %r, "late reply drained");
                    let _ = self.events.send(LinkEvent::Stray {
                        reply: r.to_string(),
                        late: true,
                    });
                }
                Event::Unsolicited(r) => {
                    tracing::debug!(reply = %r, "unsolicited datagram");
                    let _ = self.events.send(LinkEvent::Stray {
                        reply: r.to_string(),
                        late: false,
                    });
                }
            }
        }
        if let Ok(mut s) = self.counters.session.lock() {
            *s = self.session.stats();
        }
    }
}

fn cbuf_slice(buf: &[u8], n: usize) -> &[u8] {
    buf.get(..n).unwrap_or_default()
}
