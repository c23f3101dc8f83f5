//! The command session: one command in flight, per-command timeouts, late-reply draining,
//! reply-less `rc` and `emergency`, and a keepalive against the drone's 15 s auto-land.
//!
//! Sans-IO: the caller feeds datagrams ([`Session::handle_datagram`]) and the clock
//! ([`Session::handle_timeout`]), and takes bytes to send ([`Session::poll_transmit`]) and events
//! ([`Session::poll_event`]). Replies carry no id, so the rules that keep replies matched are:
//! - at most one command awaits a reply; others wait in a bounded FIFO queue;
//! - `rc` is never replied to and never occupies the slot; `emergency` jumps the queue, cancels it,
//!   and is never waited for (EDU drones often do not answer it);
//! - after a timeout the session waits a drain window before the next command, and anything that
//!   arrives then (or while idle after a timeout) is a *late* reply, counted and never matched to the
//!   next command; `unknown command: X` naming another command is treated the same way;
//! - motion commands are never retried (a lost reply does not mean a lost command);
//! - `forced stop` is always unsolicited.

use std::collections::VecDeque;
use std::time::Duration;

use crate::time::Micros;

use super::command::{Command, Rc, ReplyKind};
use super::response::Reply;

/// How long to wait for each kind of command's reply.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeoutTable {
    /// `command`, reads and sets.
    pub default: Duration,
    /// `takeoff` and `land` (reply when done; djitellopy allows 20 s).
    pub takeoff_land: Duration,
    /// Straight moves, rotations and flips (reply when done).
    pub moves: Duration,
    /// `go`, `curve`, `jump`.
    pub paths: Duration,
    /// `streamon` / `streamoff`.
    pub stream: Duration,
}

impl Default for TimeoutTable {
    fn default() -> Self {
        TimeoutTable {
            default: Duration::from_secs(3),
            takeoff_land: Duration::from_secs(20),
            moves: Duration::from_secs(20),
            paths: Duration::from_secs(40),
            stream: Duration::from_secs(5),
        }
    }
}

impl TimeoutTable {
    /// The reply timeout of one command.
    pub fn for_command(&self, c: &Command) -> Duration {
        use crate::tello::command::Command::*;
        match c {
            Takeoff | Land | ThrowFly => self.takeoff_land,
            Go(..) | GoPad(..) | Curve(..) | CurvePad(..) | Jump(..) => self.paths,
            c if c.is_motion() => self.moves,
            StreamOn | StreamOff => self.stream,
            _ => self.default,
        }
    }
}

/// Session settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionConfig {
    /// Reply timeouts.
    pub timeouts: TimeoutTable,
    /// After a timeout, how long to treat every arriving reply as late before sending anything new.
    pub drain_after_timeout: Duration,
    /// While in control, re-send the last `rc` when nothing was sent for this long (the drone lands
    /// by itself after 15 s without a command).
    pub keepalive_after: Duration,
    /// Commands waiting behind the one in flight.
    pub max_queue: usize,
    /// While in control, a non-zero `rc` not renewed by the caller for this long is replaced by a
    /// hover `rc 0 0 0 0` (a stalled control loop never leaves stale sticks on the drone, whose
    /// `rc` values persist).
    pub rc_watchdog: Duration,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig {
            timeouts: TimeoutTable::default(),
            drain_after_timeout: Duration::from_millis(500),
            keepalive_after: Duration::from_secs(5),
            max_queue: 16,
            rc_watchdog: Duration::from_millis(500),
        }
    }
}

/// Identifies a submitted command in [`Event`]s.
pub type Tag = u64;

/// What happened to commands and replies.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The reply to a command.
    Reply {
        /// Which submission.
        tag: Tag,
        /// The command.
        command: Command,
        /// The reply.
        reply: Reply,
        /// Time from send to reply.
        rtt: Duration,
    },
    /// No reply within the command's timeout (it may still have been executed).
    Timeout {
        /// Which submission.
        tag: Tag,
        /// The command.
        command: Command,
    },
    /// Dropped before a reply: `emergency` cancelled the queue, or the command never needed one.
    Cancelled {
        /// Which submission.
        tag: Tag,
        /// The command.
        command: Command,
    },
    /// Sent, and no reply is expected (`emergency`, `reboot` submitted through the queue).
    Sent {
        /// Which submission.
        tag: Tag,
        /// The command.
        command: Command,
    },
    /// A reply that belongs to an earlier, timed-out command.
    Late(Reply),
    /// A datagram nobody asked for (`forced stop`, stray text).
    Unsolicited(Reply),
}

/// Why a submission was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SessionError {
    /// The queue is full.
    #[error("command queue full ({0} waiting)")]
    QueueFull(usize),
}

/// Running totals, for the TUI and the flight log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SessionStats {
    /// Commands sent that expect a reply.
    pub commands_sent: u64,
    /// `rc` datagrams sent (keepalives included).
    pub rc_sent: u64,
    /// Replies matched to their command.
    pub replies: u64,
    /// Commands that timed out.
    pub timeouts: u64,
    /// Late replies drained.
    pub late_replies: u64,
    /// Unsolicited datagrams.
    pub unsolicited: u64,
    /// Keepalive `rc` sent.
    pub keepalives: u64,
    /// `emergency` sent.
    pub emergencies: u64,
    /// Hovers sent by the `rc` watchdog because the caller stopped renewing a non-zero `rc`.
    pub watchdog_hovers: u64,
}

#[derive(Debug)]
struct InFlight {
    tag: Tag,
    command: Command,
    sent_at: Micros,
    deadline: Micros,
}

/// The session state machine. See the module docs for the rules.
#[derive(Debug)]
pub struct Session {
    cfg: SessionConfig,
    queue: VecDeque<(Tag, Command)>,
    in_flight: Option<InFlight>,
    drain_until: Option<Micros>,
    expect_late: u32,
    last_tx: Option<Micros>,
    last_rc: Rc,
    last_rc_at: Option<Micros>,
    in_control: bool,
    outbox: VecDeque<Vec<u8>>,
    events: VecDeque<Event>,
    next_tag: Tag,
    stats: SessionStats,
}

impl Session {
    /// A new, idle session.
    pub fn new(cfg: SessionConfig) -> Session {
        Session {
            cfg,
            queue: VecDeque::new(),
            in_flight: None,
            drain_until: None,
            expect_late: 0,
            last_tx: None,
            last_rc: Rc::HOVER,
            last_rc_at: None,
            in_control: false,
            outbox: VecDeque::new(),
            events: VecDeque::new(),
            next_tag: 1,
            stats: SessionStats::default(),
        }
    }

    /// Queues a command. `rc` goes straight out (no reply); `emergency` goes straight out ahead of
    /// everything and cancels what waits.
    pub fn submit(&mut self, now: Micros, command: Command) -> Result<Tag, SessionError> {
        let tag = self.next_tag;
        match command {
            Command::Rc(rc) => {
                self.next_tag += 1;
                self.rc(now, rc);
                self.events.push_back(Event::Sent { tag, command });
                return Ok(tag);
            }
            Command::Emergency => {
                self.next_tag += 1;
                self.emergency(now);
                self.events.push_back(Event::Sent { tag, command });
                return Ok(tag);
            }
            _ => {}
        }
        if self.queue.len() >= self.cfg.max_queue {
            return Err(SessionError::QueueFull(self.queue.len()));
        }
        self.next_tag += 1;
        self.queue.push_back((tag, command));
        Ok(tag)
    }

    /// Sends `rc` now (never replied to; values persist on the drone until the next `rc`).
    pub fn rc(&mut self, now: Micros, rc: Rc) {
        self.last_rc_at = Some(now);
        self.send_rc(now, rc);
    }

    fn send_rc(&mut self, now: Micros, rc: Rc) {
        self.last_rc = rc;
        self.outbox.push_back(Command::Rc(rc).encode().into_bytes());
        self.stats.rc_sent += 1;
        self.last_tx = Some(now);
    }

    /// Sends `emergency` ahead of everything, cancels the queue and abandons the command in flight.
    pub fn emergency(&mut self, now: Micros) {
        self.outbox
            .push_front(Command::Emergency.encode().into_bytes());
        self.stats.emergencies += 1;
        self.last_tx = Some(now);
        self.last_rc = Rc::HOVER;
        if let Some(f) = self.in_flight.take() {
            self.expect_late = (self.expect_late + 1).min(4);
            self.events.push_back(Event::Cancelled {
                tag: f.tag,
                command: f.command,
            });
        }
        for (tag, command) in self.queue.drain(..) {
            self.events.push_back(Event::Cancelled { tag, command });
        }
    }

    /// While in control the session keeps the drone from auto-landing by re-sending the last `rc`.
    pub fn set_in_control(&mut self, on: bool) {
        self.in_control = on;
    }

    /// The last `rc` sent.
    pub fn last_rc(&self) -> Rc {
        self.last_rc
    }

    /// True when a command awaits its reply.
    pub fn busy(&self) -> bool {
        self.in_flight.is_some()
    }

    /// Commands waiting.
    pub fn queued(&self) -> usize {
        self.queue.len()
    }

    /// Running totals.
    pub fn stats(&self) -> SessionStats {
        self.stats
    }

    /// A datagram from the drone's command port.
    pub fn handle_datagram(&mut self, now: Micros, bytes: &[u8]) {
        let reply = Reply::parse(bytes);
        if reply == Reply::ForcedStop {
            self.stats.unsolicited += 1;
            self.events.push_back(Event::Unsolicited(reply));
            return;
        }
        let draining = self.drain_until.is_some_and(|t| now < t);
        if draining {
            self.late(reply);
            return;
        }
        if let Some(f) = &self.in_flight {
            if let Reply::UnknownCommand(what) = &reply {
                let w = what.split_ascii_whitespace().next().unwrap_or("");
                if w != f.command.word() && what != &f.command.encode() {
                    self.late(reply);
                    return;
                }
            }
            if let Some(f) = self.in_flight.take() {
                self.stats.replies += 1;
                self.events.push_back(Event::Reply {
                    tag: f.tag,
                    command: f.command,
                    reply,
                    rtt: now.saturating_duration_since(f.sent_at),
                });
            }
            return;
        }
        if self.expect_late > 0 {
            self.late(reply);
        } else {
            self.stats.unsolicited += 1;
            self.events.push_back(Event::Unsolicited(reply));
        }
    }

    fn late(&mut self, reply: Reply) {
        self.expect_late = self.expect_late.saturating_sub(1);
        self.stats.late_replies += 1;
        self.events.push_back(Event::Late(reply));
    }

    /// Advances timers: reply timeouts, the drain window, the keepalive.
    pub fn handle_timeout(&mut self, now: Micros) {
        if let Some(f) = &self.in_flight {
            if now >= f.deadline {
                if let Some(f) = self.in_flight.take() {
                    self.stats.timeouts += 1;
                    self.expect_late = (self.expect_late + 1).min(4);
                    self.drain_until = Some(now + self.cfg.drain_after_timeout);
                    self.events.push_back(Event::Timeout {
                        tag: f.tag,
                        command: f.command,
                    });
                }
            }
        }
        if self.drain_until.is_some_and(|t| now >= t) {
            self.drain_until = None;
        }
        if let Some(at) = self.watchdog_deadline() {
            if now >= at {
                self.stats.watchdog_hovers += 1;
                self.send_rc(now, Rc::HOVER);
            }
        }
        if self.in_control
            && self.in_flight.is_none()
            && self.queue.is_empty()
            && self.outbox.is_empty()
        {
            let due = self
                .last_tx
                .is_none_or(|t| now.saturating_duration_since(t) >= self.cfg.keepalive_after);
            if due {
                self.stats.keepalives += 1;
                let rc = self.last_rc;
                self.send_rc(now, rc);
            }
        }
    }

    /// The next datagram to send, if any. Starts the next queued command when the slot is free.
    pub fn poll_transmit(&mut self, now: Micros) -> Option<Vec<u8>> {
        if let Some(b) = self.outbox.pop_front() {
            return Some(b);
        }
        let draining = self.drain_until.is_some_and(|t| now < t);
        if self.in_flight.is_some() || draining {
            return None;
        }
        let (tag, command) = self.queue.pop_front()?;
        let bytes = command.encode().into_bytes();
        self.last_tx = Some(now);
        if command.reply_kind() == ReplyKind::Expected {
            self.stats.commands_sent += 1;
            let deadline = now + self.cfg.timeouts.for_command(&command);
            self.in_flight = Some(InFlight {
                tag,
                command,
                sent_at: now,
                deadline,
            });
        } else {
            self.events.push_back(Event::Sent { tag, command });
        }
        Some(bytes)
    }

    /// The next event, if any.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// When [`Session::handle_timeout`] must be called next.
    pub fn poll_timeout(&self) -> Option<Micros> {
        let mut t: Option<Micros> = None;
        let mut min = |x: Micros| t = Some(t.map_or(x, |t| t.min(x)));
        if let Some(f) = &self.in_flight {
            min(f.deadline);
        }
        if let Some(d) = self.drain_until {
            min(d);
        }
        if let (true, Some(l)) = (self.in_control, self.last_tx) {
            min(l + self.cfg.keepalive_after);
        }
        if let Some(w) = self.watchdog_deadline() {
            min(w);
        }
        t
    }

    fn watchdog_deadline(&self) -> Option<Micros> {
        match (self.in_control, self.last_rc_at) {
            (true, Some(at)) if self.last_rc != Rc::HOVER => Some(at + self.cfg.rc_watchdog),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tello::command::{Distance, Query};

    fn text(b: Vec<u8>) -> String {
        String::from_utf8(b).unwrap()
    }

    fn events(s: &mut Session) -> Vec<Event> {
        std::iter::from_fn(|| s.poll_event()).collect()
    }

    #[test]
    fn one_command_in_flight_and_matching() {
        let t0 = Micros::ZERO;
        let mut s = Session::new(SessionConfig::default());
        let a = s.submit(t0, Command::Command).unwrap();
        let b = s.submit(t0, Command::Query(Query::Battery)).unwrap();
        assert_eq!(text(s.poll_transmit(t0).unwrap()), "command");
        assert_eq!(
            s.poll_transmit(t0),
            None,
            "second command waits for the first reply"
        );
        s.handle_datagram(t0 + Duration::from_millis(20), b"ok");
        assert_eq!(text(s.poll_transmit(t0).unwrap()), "battery?");
        s.handle_datagram(t0 + Duration::from_millis(50), b"87\r\n");
        let ev = events(&mut s);
        assert!(matches!(&ev[0], Event::Reply { tag, reply: Reply::Ok(None), .. } if *tag == a));
        assert!(
            matches!(&ev[1], Event::Reply { tag, reply, .. } if *tag == b && reply.int() == Some(87))
        );
    }

    #[test]
    fn rc_needs_no_reply_and_does_not_block() {
        let t0 = Micros::ZERO;
        let mut s = Session::new(SessionConfig::default());
        s.submit(t0, Command::Takeoff).unwrap();
        assert_eq!(text(s.poll_transmit(t0).unwrap()), "takeoff");
        s.rc(t0, Rc::saturating(0, 20, 0, 30));
        assert_eq!(
            text(s.poll_transmit(t0).unwrap()),
            "rc 0 20 0 30",
            "rc passes a command in flight"
        );
        assert!(s.busy());
        assert_eq!(s.stats().rc_sent, 1);
    }

    #[test]
    fn timeout_then_late_reply_is_drained_not_matched() {
        let t0 = Micros::ZERO;
        let cfg = SessionConfig::default();
        let mut s = Session::new(cfg.clone());
        s.submit(t0, Command::Query(Query::Battery)).unwrap();
        s.submit(t0, Command::Query(Query::Speed)).unwrap();
        s.poll_transmit(t0).unwrap();
        assert_eq!(s.poll_timeout(), Some(t0 + cfg.timeouts.default));
        let t1 = t0 + cfg.timeouts.default;
        s.handle_timeout(t1);
        assert!(matches!(events(&mut s)[..], [Event::Timeout { .. }]));
        assert_eq!(
            s.poll_transmit(t1),
            None,
            "nothing new during the drain window"
        );
        // The late answer to battery? arrives: it must not be taken as the answer to speed?.
        s.handle_datagram(t1 + Duration::from_millis(100), b"87");
        assert!(matches!(&events(&mut s)[..], [Event::Late(Reply::Value(v))] if v == "87"));
        let t2 = t1 + cfg.drain_after_timeout;
        s.handle_timeout(t2);
        assert_eq!(text(s.poll_transmit(t2).unwrap()), "speed?");
        s.handle_datagram(t2, b"100.0");
        assert!(
            matches!(&events(&mut s)[..], [Event::Reply { reply: Reply::Value(v), .. }] if v == "100.0")
        );
        assert_eq!(s.stats().late_replies, 1);
        assert_eq!(s.stats().timeouts, 1);
    }

    #[test]
    fn late_reply_while_idle_is_counted() {
        let t0 = Micros::ZERO;
        let mut s = Session::new(SessionConfig::default());
        s.submit(t0, Command::Query(Query::Battery)).unwrap();
        s.poll_transmit(t0).unwrap();
        let t1 = t0 + Duration::from_secs(10);
        s.handle_timeout(t1);
        s.handle_datagram(t1 + Duration::from_secs(2), b"87");
        let ev = events(&mut s);
        assert!(matches!(ev.last(), Some(Event::Late(_))));
        // With nothing expected, a stray datagram is unsolicited.
        s.handle_datagram(t1 + Duration::from_secs(3), b"ok");
        assert!(matches!(events(&mut s)[..], [Event::Unsolicited(_)]));
    }

    #[test]
    fn unknown_command_echo_of_another_command_is_desync() {
        let t0 = Micros::ZERO;
        let mut s = Session::new(SessionConfig::default());
        s.submit(t0, Command::Query(Query::Sdk)).unwrap();
        s.poll_transmit(t0).unwrap();
        s.handle_datagram(t0, b"unknown command: sn?");
        assert!(matches!(events(&mut s)[..], [Event::Late(_)]));
        assert!(s.busy());
        s.handle_datagram(t0, b"unknown command: sdk?");
        assert!(matches!(
            &events(&mut s)[..],
            [Event::Reply {
                reply: Reply::UnknownCommand(_),
                ..
            }]
        ));
    }

    #[test]
    fn motion_commands_are_not_retried() {
        let t0 = Micros::ZERO;
        let mut s = Session::new(SessionConfig::default());
        s.submit(t0, Command::Forward(Distance::new(100).unwrap()))
            .unwrap();
        s.poll_transmit(t0).unwrap();
        let t1 = t0 + Duration::from_secs(60);
        s.handle_timeout(t1);
        s.handle_timeout(t1 + Duration::from_secs(1));
        assert_eq!(s.poll_transmit(t1 + Duration::from_secs(1)), None);
        assert_eq!(s.stats().commands_sent, 1);
    }

    #[test]
    fn emergency_jumps_queue_and_is_not_awaited() {
        let t0 = Micros::ZERO;
        let mut s = Session::new(SessionConfig::default());
        s.submit(t0, Command::Takeoff).unwrap();
        s.poll_transmit(t0).unwrap();
        s.submit(t0, Command::Query(Query::Battery)).unwrap();
        s.rc(t0, Rc::saturating(0, 50, 0, 0));
        s.emergency(t0);
        assert_eq!(
            text(s.poll_transmit(t0).unwrap()),
            "emergency",
            "emergency first"
        );
        assert_eq!(text(s.poll_transmit(t0).unwrap()), "rc 0 50 0 0");
        assert_eq!(s.poll_transmit(t0), None);
        assert!(!s.busy(), "nothing waits for an emergency reply");
        let cancelled = events(&mut s)
            .iter()
            .filter(|e| matches!(e, Event::Cancelled { .. }))
            .count();
        assert_eq!(cancelled, 2);
        assert_eq!(s.last_rc(), Rc::HOVER);
    }

    #[test]
    fn stalled_caller_gets_a_hover_then_keepalives() {
        let t0 = Micros::ZERO;
        let cfg = SessionConfig::default();
        let mut s = Session::new(cfg.clone());
        s.set_in_control(true);
        s.rc(t0, Rc::saturating(0, 0, 0, 10));
        s.poll_transmit(t0).unwrap();
        let mut t = t0;
        let mut sent = vec![];
        // Simulate 60 s of silence, stepping the clock as a driver would.
        while t < t0 + Duration::from_secs(60) {
            let next = s.poll_timeout().unwrap();
            assert!(next >= t, "deadline not in the past");
            t = next;
            s.handle_timeout(t);
            while let Some(b) = s.poll_transmit(t) {
                sent.push((t, text(b)));
            }
        }
        // The caller went silent: the watchdog zeroes the sticks once, then keepalives hover.
        assert_eq!(
            sent.first().map(|(t, c)| (*t, c.as_str())),
            Some((t0 + cfg.rc_watchdog, "rc 0 0 0 0"))
        );
        assert!(sent.iter().all(|(_, c)| c == "rc 0 0 0 0"));
        assert_eq!(s.stats().watchdog_hovers, 1);
        let mut prev = t0;
        for (at, _) in &sent {
            assert!(
                at.saturating_duration_since(prev) < Duration::from_secs(15),
                "never 15 s without a command"
            );
            prev = *at;
        }
        assert!(sent.len() >= 60 / 5 - 1);
        // Out of control: no keepalive.
        s.set_in_control(false);
        s.handle_timeout(t + Duration::from_secs(30));
        assert_eq!(s.poll_transmit(t + Duration::from_secs(30)), None);
    }

    #[test]
    fn queue_is_bounded() {
        let t0 = Micros::ZERO;
        let mut s = Session::new(SessionConfig {
            max_queue: 2,
            ..SessionConfig::default()
        });
        s.submit(t0, Command::Command).unwrap();
        s.submit(t0, Command::Command).unwrap();
        assert_eq!(
            s.submit(t0, Command::Command),
            Err(SessionError::QueueFull(2))
        );
        s.rc(t0, Rc::HOVER);
    }

    #[test]
    fn forced_stop_is_unsolicited() {
        let t0 = Micros::ZERO;
        let mut s = Session::new(SessionConfig::default());
        s.submit(t0, Command::Stop).unwrap();
        s.poll_transmit(t0).unwrap();
        s.handle_datagram(t0, b"forced stop");
        assert!(s.busy());
        s.handle_datagram(t0, b"ok");
        let ev = events(&mut s);
        assert!(matches!(ev[0], Event::Unsolicited(Reply::ForcedStop)));
        assert!(matches!(
            ev[1],
            Event::Reply {
                reply: Reply::Ok(_),
                ..
            }
        ));
    }
}
