//! `sim-eval`'s in-process flight stack: the same [`Flight`] state machine and command
//! [`Session`] as `fly`, wired to a [`SimDrone`] in virtual time with no sockets. Commands and
//! `rc` go through the session as datagrams, replies and state lines come back through it and the
//! drone's fault injection, so lost commands, late replies, state blackouts and reboots reach the
//! flight exactly as over UDP. Frames and predictions come from the caller (`sim-eval` renders
//! and runs the policy).

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::Instant;

use crate::time::{Clock, Micros};

use crate::control::flight::{Flight, FlightConfig, Input, Output};
use crate::control::{Action, Ending, Note};
use crate::sim::drone::Output as DroneOutput;
use crate::sim::SimDrone;
use crate::tello::command::Command;
use crate::tello::session::{Event, Session, SessionConfig, Tag};
use crate::tello::State;

/// What a command in the session was sent for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pending {
    /// `command` at the start, attempt n.
    Sdk(u32),
    /// The flight's action.
    Action(Action),
    /// `command` to bring a lost link back.
    Reconnect,
}

/// One flight's stack.
#[derive(Debug)]
pub struct Stack {
    flight: Flight,
    session: Session,
    /// The flight's and the session's time line; its epoch is the stack's start.
    clock: Clock,
    pending: HashMap<Tag, Pending>,
    out: Vec<Output>,
    ending: Option<Ending>,
    notes: Vec<Note>,
}

/// `command` at the start is tried this often before the flight gives up (as `fly`'s default
/// `connect_attempts`).
const SDK_ATTEMPTS: u32 = 3;

/// The client's address as the drone sees it.
const CLIENT: SocketAddr = SocketAddr::new(
    std::net::IpAddr::V4(std::net::Ipv4Addr::new(127, 0, 0, 1)),
    8889,
);

impl Stack {
    /// A stack on the ground at `t0`; it enters SDK mode at the first [`Stack::flush`].
    pub fn new(cfg: FlightConfig, t0: Instant) -> Stack {
        let mut session = Session::new(SessionConfig::default());
        session.set_in_control(true);
        let mut pending = HashMap::new();
        if let Ok(tag) = session.submit(Micros::ZERO, Command::Command) {
            pending.insert(tag, Pending::Sdk(1));
        }
        Stack {
            flight: Flight::new(cfg),
            session,
            clock: Clock::at(t0),
            pending,
            out: Vec::new(),
            ending: None,
            notes: Vec::new(),
        }
    }

    /// The flight state machine.
    pub fn flight(&self) -> &Flight {
        &self.flight
    }

    /// How the flight ended, once it did.
    pub fn ending(&self) -> Option<Ending> {
        self.ending
    }

    /// The flight's notes so far.
    pub fn notes(&self) -> &[Note] {
        &self.notes
    }

    fn us(&self, t: Instant) -> u64 {
        self.at(t).as_micros()
    }

    fn at(&self, t: Instant) -> Micros {
        self.clock.micros(t)
    }

    /// Feeds one input at `t` and carries out the flight's answer (and the answers to
    /// commands that finish at once: `emergency`, a full queue).
    pub fn feed(&mut self, t: Instant, input: Input) {
        let now = self.us(t);
        let mut inputs = std::collections::VecDeque::from([input]);
        while let Some(input) = inputs.pop_front() {
            let mut out = std::mem::take(&mut self.out);
            out.clear();
            self.flight.step(now, input, &mut out);
            for o in &out {
                match o {
                    Output::Rc { rc, .. } => self.session.rc(self.at(t), *rc),
                    // Sent ahead of everything, never answered (as `Link::emergency`).
                    Output::Send {
                        action: Action::Emergency,
                    } => {
                        self.session.emergency(self.at(t));
                        inputs.push_back(Input::Done {
                            action: Action::Emergency,
                            error: None,
                        });
                    }
                    Output::Send { action } => {
                        let c = if *action == Action::Takeoff {
                            Command::Takeoff
                        } else {
                            Command::Land
                        };
                        match self.session.submit(self.at(t), c) {
                            Ok(tag) => {
                                self.pending.insert(tag, Pending::Action(*action));
                            }
                            Err(e) => inputs.push_back(Input::Done {
                                action: *action,
                                error: Some(e.to_string()),
                            }),
                        }
                    }
                    Output::Reconnect => match self.session.submit(self.at(t), Command::Command) {
                        Ok(tag) => {
                            self.pending.insert(tag, Pending::Reconnect);
                        }
                        Err(e) => inputs.push_back(Input::Reconnected {
                            error: Some(e.to_string()),
                        }),
                    },
                    Output::End { ending } => self.ending = Some(*ending),
                    Output::Note { note } => self.notes.push(note.clone()),
                    Output::Request { .. } => {}
                }
            }
            self.out = out;
        }
    }

    /// What the drone sent by `t` (replies, state lines) into the session and the flight, and
    /// the session's timeouts.
    pub fn receive(&mut self, drone: &mut SimDrone, t: Instant) {
        while let Some(o) = drone.poll_output(t) {
            match o {
                DroneOutput::Reply { text, .. } => {
                    self.session.handle_datagram(self.at(t), text.as_bytes())
                }
                DroneOutput::State { line, .. } => {
                    if let Some(s) = State::parse(line.as_bytes()) {
                        let at_us = self.us(t);
                        self.feed(
                            t,
                            Input::State {
                                at_us,
                                yaw: s.yaw,
                                tof: s.tof,
                                h: s.h,
                                bat: s.bat,
                                vgx: s.vgx,
                                vgy: s.vgy,
                            },
                        );
                    }
                }
                DroneOutput::VideoOn { .. } | DroneOutput::VideoOff => {}
            }
        }
        if self.session.poll_timeout().is_some_and(|d| d <= self.at(t)) {
            self.session.handle_timeout(self.at(t));
        }
        while let Some(ev) = self.session.poll_event() {
            let (tag, error) = match ev {
                Event::Reply { tag, reply, .. } => {
                    (tag, (!reply.is_ok()).then(|| format!("{reply:?}")))
                }
                Event::Timeout { tag, .. } => (tag, Some("no reply".to_string())),
                Event::Cancelled { tag, .. } => (tag, Some("cancelled".to_string())),
                Event::Sent { .. } | Event::Late(_) | Event::Unsolicited(_) => continue,
            };
            match self.pending.remove(&tag) {
                Some(Pending::Action(action)) => self.feed(t, Input::Done { action, error }),
                Some(Pending::Reconnect) => self.feed(t, Input::Reconnected { error }),
                Some(Pending::Sdk(n)) => match error {
                    None => {}
                    Some(_) if n < SDK_ATTEMPTS => {
                        if let Ok(tag) = self.session.submit(self.at(t), Command::Command) {
                            self.pending.insert(tag, Pending::Sdk(n + 1));
                        }
                    }
                    Some(_) => self.ending = Some(Ending::NoAnswer { attempts: n }),
                },
                None => {}
            }
        }
    }

    /// A tick, if the flight asked for one by `t`.
    pub fn tick(&mut self, t: Instant) {
        if self.us(t) >= self.flight.next_wake_us() {
            self.feed(t, Input::Tick);
        }
    }

    /// What the session has to send by `t`, to the drone.
    pub fn flush(&mut self, drone: &mut SimDrone, t: Instant) {
        while let Some(bytes) = self.session.poll_transmit(self.at(t)) {
            drone.handle(t, CLIENT, &bytes);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::flight::Phase as FlightPhase;
    use crate::control::{ArbiterConfig, ControllerConfig, HoldReason, Mode};
    use crate::control::{Operator, Stick};
    use crate::sim::{FaultSpec, Phase, SimConfig};
    use std::time::Duration;

    /// A whole flight in virtual time against the simulated drone, through the command session:
    /// takeoff, Auto, a stick override, Auto again, a state blackout (link lost: hover, then
    /// back), land. Deterministic and a few milliseconds long.
    #[test]
    fn a_whole_flight_in_virtual_time() {
        let faults = FaultSpec::parse("state-blackout=3s+2s").unwrap();
        let sim = SimConfig {
            takeoff_time: Duration::from_millis(500),
            land_time: Duration::from_millis(500),
            faults,
            ..SimConfig::default()
        };
        let t0 = Instant::now();
        let mut drone = SimDrone::new(sim, t0);
        let cfg = FlightConfig {
            controller: ControllerConfig::default(),
            arbiter: ArbiterConfig::default(),
            rc_hz: 20.0,
            mission: None,
            steering: Default::default(),
        };
        let mut stack = Stack::new(cfg, t0);
        stack.flush(&mut drone, t0);
        let keys = [
            (500, Operator::Takeoff),
            (1_500, Operator::ToggleAuto),
            (2_000, Operator::Manual(Stick::YawLeft)),
            (2_600, Operator::ToggleAuto),
            (7_000, Operator::Land),
        ];
        let mut seen = Vec::new();
        let mut yaw_rc = Vec::new();
        for k in 1..=9_000u64 / 10 {
            let ms = k * 10;
            let t = t0 + Duration::from_millis(ms);
            drone.step(t);
            stack.receive(&mut drone, t);
            for (at, op) in keys {
                if at == ms {
                    stack.feed(t, Input::Operator { op });
                }
            }
            if ms.is_multiple_of(30) {
                // The network sees the way out 30° to the right.
                let arrival_us = (ms - 5) * 1000;
                stack.feed(t, Input::Frame { seq: k, arrival_us });
                stack.feed(
                    t,
                    Input::Prediction {
                        seq: k,
                        arrival_us,
                        y: -0.5,
                        degrees: 60.0,
                        confidence: None,
                    },
                );
            }
            stack.tick(t);
            stack.flush(&mut drone, t);
            let s = stack.flight().status(ms * 1000);
            seen.push((ms, s.mode, s.hold, stack.flight().phase()));
            yaw_rc.push((ms, drone.snapshot().rc[3]));
        }
        let at = |ms: u64| seen[(ms / 10 - 1) as usize];
        let rc_at = |ms: u64| yaw_rc[(ms / 10 - 1) as usize].1;
        assert_eq!(
            at(1_400).3,
            FlightPhase::Flying,
            "took off: {:?}",
            at(1_400)
        );
        assert_eq!(at(1_900).1, Mode::Auto);
        assert!(rc_at(1_900) > 0, "a way out on the right yaws right");
        assert_eq!(at(2_200).1, Mode::Manual, "the stick took over");
        assert!(rc_at(2_200) < 0, "yaw left as the stick says");
        assert_eq!(at(2_900).1, Mode::Auto);
        // Takeoff at ~0.5 s starts the fault clock: state lines stop from ~3.5 s to ~5.5 s.
        let lost: Vec<_> = seen
            .iter()
            .filter(|s| s.2 == Some(HoldReason::LinkLost))
            .collect();
        assert!(!lost.is_empty());
        assert!(
            lost.iter().all(|s| (4_000..=5_800).contains(&s.0)),
            "{lost:?}"
        );
        assert!(lost.iter().all(|s| s.1 == Mode::Hold));
        assert!(
            lost.iter().all(|s| rc_at(s.0) == 0),
            "hover while the link is lost"
        );
        assert_eq!(
            at(6_500).1,
            Mode::Auto,
            "Auto resumes when the link is back"
        );
        assert_eq!(drone.snapshot().phase, Phase::Ground);
        assert_eq!(stack.flight().phase(), FlightPhase::Grounded);
        let notes = stack.notes();
        for want in [
            Note::Override,
            Note::LinkLost,
            Note::LinkBack,
            Note::AutoResumed,
        ] {
            assert!(notes.contains(&want), "{want:?}: {notes:?}");
        }
    }
}
