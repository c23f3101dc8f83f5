//! The video socket's own reader: a thread that only receives datagrams and forwards them to
//! the link task, which timestamps them on the flight's clock (or, for tests under tokio's paused
//! clock, a task doing the same: [`spawn_task`]).
//!
//! A frame leaves the drone as a burst of ~1.4 kB datagrams (an IDR is 30-60 of them). With the
//! default receive buffer (212 kB) and a reader that shares a runtime with everything else, a
//! burst that arrives while the reader is busy overflows the buffer and every lost datagram
//! costs a concealed picture. So the socket asks for a large buffer (and says what the kernel
//! granted), this thread does nothing but drain it into an in-process queue, and on Linux the
//! kernel's own drop count for the socket (`SO_RXQ_OVFL`) rides along with every datagram.

use std::io;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use serde::Serialize;
use tokio::sync::mpsc;

use super::LinkCounters;

/// The receive buffer asked for: ~2 s of the drone's video at its peak rate.
pub const RCVBUF_REQUEST: usize = 8 << 20;
/// Datagrams the queue to the link task holds (~6 MB of video).
pub const QUEUE_DATAGRAMS: usize = 4096;
/// How often the reader looks whether the link is gone while nothing arrives.
const POLL: Duration = Duration::from_millis(100);

/// One datagram as received.
#[derive(Debug)]
pub struct VideoDatagram {
    /// Its bytes.
    pub data: Vec<u8>,
    /// Its sender.
    pub from: SocketAddr,
}

/// What the video socket got from the kernel.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct VideoSocketInfo {
    /// Receive buffer asked for, bytes.
    pub rcvbuf_requested: usize,
    /// Receive buffer as the kernel reports it (Linux reports twice the payload it accounts).
    pub rcvbuf_granted: usize,
    /// True if `SO_RCVBUFFORCE` (CAP_NET_ADMIN) lifted the `net.core.rmem_max` cap.
    pub rcvbuf_forced: bool,
    /// True if the kernel counts this socket's drops for us (`SO_RXQ_OVFL`, Linux).
    pub drop_counter: bool,
}

impl VideoSocketInfo {
    /// A warning when the kernel capped the buffer well below the request.
    pub fn warning(&self) -> Option<String> {
        (self.rcvbuf_granted < self.rcvbuf_requested / 2).then(|| {
            format!(
                "video receive buffer is {} kB (asked for {} kB): bursts may be lost; raise the \
                 cap with `sudo sysctl -w net.core.rmem_max={}`",
                self.rcvbuf_granted / 1024,
                self.rcvbuf_requested / 1024,
                self.rcvbuf_requested
            )
        })
    }
}

/// Binds the video socket with a large receive buffer, blocking with a read timeout.
pub fn bind(addr: SocketAddr) -> io::Result<(std::net::UdpSocket, VideoSocketInfo)> {
    use socket2::{Domain, Protocol, Socket, Type};
    let s = Socket::new(Domain::for_address(addr), Type::DGRAM, Some(Protocol::UDP))?;
    let mut info = VideoSocketInfo {
        rcvbuf_requested: RCVBUF_REQUEST,
        ..VideoSocketInfo::default()
    };
    // Capped by net.core.rmem_max; an error here only means a smaller buffer.
    let _ = s.set_recv_buffer_size(RCVBUF_REQUEST);
    info.rcvbuf_granted = s.recv_buffer_size().unwrap_or(0);
    #[cfg(target_os = "linux")]
    {
        use nix::sys::socket::{setsockopt, sockopt};
        if info.rcvbuf_granted < RCVBUF_REQUEST
            && setsockopt(&s, sockopt::RcvBufForce, &RCVBUF_REQUEST).is_ok()
        {
            info.rcvbuf_forced = true;
            info.rcvbuf_granted = s.recv_buffer_size().unwrap_or(info.rcvbuf_granted);
        }
        info.drop_counter = setsockopt(&s, sockopt::RxqOvfl, &1).is_ok();
    }
    s.bind(&addr.into())?;
    s.set_read_timeout(Some(POLL))?;
    Ok((s.into(), info))
}

/// Starts the reader thread. It ends when the receiving side of `tx` is dropped.
pub fn spawn(
    sock: std::net::UdpSocket,
    info: VideoSocketInfo,
    tx: mpsc::Sender<VideoDatagram>,
    counters: Arc<LinkCounters>,
) -> io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("video-rx".into())
        .spawn(move || {
            let mut rx = Receiver::new(sock, info.drop_counter);
            let mut buf = vec![0u8; 65536];
            while !tx.is_closed() {
                match rx.recv(&mut buf) {
                    Ok((n, from, drops)) => {
                        if let Some(d) = drops {
                            counters.video_socket_drops.fetch_max(d, Ordering::Relaxed);
                        }
                        if !forward(&tx, &counters, buf.get(..n).unwrap_or_default(), from) {
                            break;
                        }
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            io::ErrorKind::WouldBlock
                                | io::ErrorKind::TimedOut
                                | io::ErrorKind::Interrupted
                        ) => {}
                    Err(e) => {
                        tracing::debug!(%e, "video socket");
                        std::thread::sleep(Duration::from_millis(10));
                    }
                }
            }
        })
}

/// Starts a reader task on the current runtime instead ([`super::VideoReader::Task`]): the same
/// queue to the link task, no kernel drop count. It ends when the receiving side of `tx` is
/// dropped.
pub fn spawn_task(
    sock: std::net::UdpSocket,
    tx: mpsc::Sender<VideoDatagram>,
    counters: Arc<LinkCounters>,
) -> io::Result<tokio::task::JoinHandle<()>> {
    sock.set_nonblocking(true)?;
    let sock = tokio::net::UdpSocket::from_std(sock)?;
    Ok(tokio::spawn(async move {
        let mut buf = vec![0u8; 65536];
        loop {
            let got = tokio::select! {
                () = tx.closed() => break,
                r = sock.recv_from(&mut buf) => r,
            };
            match got {
                Ok((n, from)) => {
                    if !forward(&tx, &counters, buf.get(..n).unwrap_or_default(), from) {
                        break;
                    }
                }
                Err(e) => {
                    tracing::debug!(%e, "video socket");
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
            }
        }
    }))
}

/// Hands one datagram to the link task without waiting (a full queue drops it, counted);
/// false once the link task is gone.
fn forward(
    tx: &mpsc::Sender<VideoDatagram>,
    counters: &LinkCounters,
    data: &[u8],
    from: SocketAddr,
) -> bool {
    let dg = VideoDatagram {
        data: data.to_vec(),
        from,
    };
    match tx.try_send(dg) {
        Ok(()) => true,
        Err(mpsc::error::TrySendError::Full(_)) => {
            counters.video_queue_drops.fetch_add(1, Ordering::Relaxed);
            true
        }
        Err(mpsc::error::TrySendError::Closed(_)) => false,
    }
}

/// `recv_from`, with the kernel's drop count where the platform gives it.
struct Receiver {
    sock: std::net::UdpSocket,
    #[cfg_attr(not(target_os = "linux"), allow(dead_code))]
    with_drops: bool,
    #[cfg(target_os = "linux")]
    cmsg: Vec<u8>,
}

impl Receiver {
    fn new(sock: std::net::UdpSocket, with_drops: bool) -> Self {
        Receiver {
            sock,
            with_drops,
            #[cfg(target_os = "linux")]
            cmsg: nix::cmsg_space!(u32),
        }
    }

    #[cfg(target_os = "linux")]
    fn recv(&mut self, buf: &mut [u8]) -> io::Result<(usize, SocketAddr, Option<u64>)> {
        use nix::sys::socket::{recvmsg, ControlMessageOwned, MsgFlags, SockaddrStorage};
        use std::os::fd::AsRawFd;
        if !self.with_drops {
            let (n, from) = self.sock.recv_from(buf)?;
            return Ok((n, from, None));
        }
        let mut iov = [io::IoSliceMut::new(buf)];
        let msg = recvmsg::<SockaddrStorage>(
            self.sock.as_raw_fd(),
            &mut iov,
            Some(&mut self.cmsg),
            MsgFlags::empty(),
        )
        .map_err(io::Error::from)?;
        let from = msg
            .address
            .as_ref()
            .and_then(|a| {
                a.as_sockaddr_in()
                    .map(|v4| SocketAddr::V4((*v4).into()))
                    .or_else(|| a.as_sockaddr_in6().map(|v6| SocketAddr::V6((*v6).into())))
            })
            .ok_or_else(|| io::Error::other("datagram without a sender address"))?;
        let drops = msg.cmsgs().ok().and_then(|mut it| {
            it.find_map(|c| match c {
                ControlMessageOwned::RxqOvfl(d) => Some(u64::from(d)),
                _ => None,
            })
        });
        Ok((msg.bytes, from, drops))
    }

    #[cfg(not(target_os = "linux"))]
    fn recv(&mut self, buf: &mut [u8]) -> io::Result<(usize, SocketAddr, Option<u64>)> {
        let (n, from) = self.sock.recv_from(buf)?;
        Ok((n, from, None))
    }
}

/// The system-wide count of UDP datagrams dropped for a full receive buffer
/// (`RcvbufErrors` in `/proc/net/snmp`), where there is one.
pub fn kernel_udp_rcvbuf_errors() -> Option<u64> {
    parse_snmp_rcvbuf_errors(&std::fs::read_to_string("/proc/net/snmp").ok()?)
}

/// `RcvbufErrors` from the text of `/proc/net/snmp` (a `Udp:` header line, then its values).
pub fn parse_snmp_rcvbuf_errors(text: &str) -> Option<u64> {
    let mut udp = text.lines().filter(|l| l.starts_with("Udp:"));
    let header = udp.next()?;
    let values = udp.next()?;
    let i = header
        .split_whitespace()
        .position(|k| k == "RcvbufErrors")?;
    values.split_whitespace().nth(i)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snmp_counter_is_read_from_the_udp_table() {
        let text = "Ip: Forwarding DefaultTTL\nIp: 1 64\n\
                    Udp: InDatagrams NoPorts InErrors OutDatagrams RcvbufErrors SndbufErrors\n\
                    Udp: 100 2 7 90 5 0\n\
                    UdpLite: InDatagrams NoPorts InErrors OutDatagrams RcvbufErrors\n\
                    UdpLite: 0 0 0 0 9\n";
        assert_eq!(parse_snmp_rcvbuf_errors(text), Some(5));
        assert_eq!(parse_snmp_rcvbuf_errors("Udp: RcvbufErrors\n"), None);
        assert_eq!(parse_snmp_rcvbuf_errors(""), None);
        assert_eq!(
            parse_snmp_rcvbuf_errors("Udp: RcvbufErrors\nUdp: x\n"),
            None
        );
    }

    #[test]
    fn kernel_grants_a_large_buffer_and_counts_drops() {
        let (sock, info) = bind("127.0.0.1:0".parse().unwrap()).unwrap();
        // Whatever rmem_max allows, more than the 212 kB default where the cap is not lower.
        assert!(info.rcvbuf_granted > 0);
        #[cfg(target_os = "linux")]
        assert!(info.drop_counter);
        // Overflow it on purpose: nobody reads while 64 MB arrive.
        let addr = sock.local_addr().unwrap();
        let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let chunk = vec![0u8; 1400];
        let need = info.rcvbuf_granted * 4 / 1400 + 1000;
        for _ in 0..need {
            let _ = tx.send_to(&chunk, addr);
        }
        let mut r = Receiver::new(sock, info.drop_counter);
        let mut buf = vec![0u8; 2048];
        // Each datagram carries the count as of its arrival: drain what fitted, then one more.
        let mut kept = 0usize;
        while r.recv(&mut buf).is_ok() {
            kept += 1;
        }
        assert!(kept > 0 && kept < need, "kept {kept} of {need}");
        tx.send_to(&chunk, addr).unwrap();
        let (n, from, drops) = r.recv(&mut buf).unwrap();
        assert_eq!(n, 1400);
        assert_eq!(from, tx.local_addr().unwrap());
        #[cfg(target_os = "linux")]
        {
            let d = drops.unwrap_or(0);
            assert!(
                d > 0 && d <= (need - kept) as u64,
                "the kernel counted the overflow: {d}"
            );
        }
        let _ = drops;
    }
}
