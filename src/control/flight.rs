//! The flight, pure: one state machine that owns the controller, the arbiter, the flight phases,
//! the headless mission, emergency arming, land retries and the height thresholds. It reads no
//! clock and does no I/O: the caller feeds it typed [`Input`]s, each with the time it happened
//! (microseconds since the flight started, on the caller's one clock), and carries out the
//! [`Output`]s it answers with. The same inputs give the same outputs, which is what lets
//! `replay` re-run a flight from its log and a test run a whole flight under paused time.

use std::time::Duration;

use crate::time::Micros;

use serde::{Deserialize, Serialize};

use super::arbiter::LandCause;
use super::commit::{
    gate, CommitConfig, HeadingMemory, MemoryConfig, TurnCommit, WayConfig, WayMemory,
};
use super::vocabulary::{Ending, Note, Operator};
use super::{
    Action, Arbiter, ArbiterConfig, ControlTerms, Controller, ControllerConfig, HoldReason, Inputs,
    Mode, Request,
};
use crate::tello::Rc;

/// Time-of-flight height at or below which the drone sits on the ground, cm.
pub const GROUND_TOF_CM: i32 = 15;
/// Barometric height at or below which it sits on the ground, cm.
pub const GROUND_H_CM: i32 = 5;
/// Height above which a drone taking off is in the air, even without a reply, cm.
pub const AIRBORNE_TOF_CM: i32 = 50;
/// Height above which a takeoff whose reply was lost is taken as done, cm.
pub const TOOK_OFF_TOF_CM: i32 = 30;
/// State lines older than this do not say where the drone is.
pub const FRESH_STATE: Duration = Duration::from_secs(1);
/// How long state lines must agree that the drone is down before we believe them.
pub const DOWN_CONFIRM: Duration = Duration::from_millis(1500);
/// How long they must agree that a drone taking off is up.
pub const UP_CONFIRM: Duration = Duration::from_secs(1);
/// The second `!` must come within this of the first.
pub const EMERGENCY_WINDOW: Duration = Duration::from_millis(1500);
/// While the link is lost, `command` + `streamon` are tried again this often.
pub const RECONNECT_EVERY: Duration = Duration::from_secs(2);
/// `land` is re-sent this many times while the drone still reports being in the air.
pub const MAX_LAND_ATTEMPTS: u32 = 5;
/// A headless mission gives up after this many failed takeoffs.
pub const MAX_TAKEOFF_ATTEMPTS: u32 = 3;
/// Manual stick speed at the start, percent.
pub const MANUAL_SPEED: i8 = 40;

/// A scripted flight for tests and automation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Mission {
    /// Seconds of Auto between takeoff and landing.
    pub auto_for: Duration,
}

/// Everything a [`Flight`] is made of.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlightConfig {
    /// Controller.
    pub controller: ControllerConfig,
    /// Arbiter thresholds.
    pub arbiter: ArbiterConfig,
    /// Fixed `rc` rate outside Auto (and Auto's fallback), Hz.
    pub rc_hz: f64,
    /// Headless scripted mission; `None` = the operator flies.
    pub mission: Option<Mission>,
    /// Turn commitment and confidence gating of the predictions (off: memoryless).
    #[serde(default)]
    pub steering: Steering,
}

/// What happens to a prediction before the controller steers by it
/// ([`crate::control::commit`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Steering {
    /// Keep a confident turn's side through one-frame flips; `None`: memoryless.
    pub commit: Option<CommitConfig>,
    /// Below this confidence, stop and turn toward the likelier side; `None`: never.
    pub gate: Option<f32>,
    /// While unsure, steer toward the way last seen (by the drone's yaw); `None`: never.
    #[serde(default)]
    pub memory: Option<MemoryConfig>,
    /// While the point where the way was last seen lies beyond the picture's edge, turn to
    /// that edge (by the drone's yaw and speed); `None`: never.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub way: Option<WayConfig>,
}

/// How far from straight ahead a gated search turns, degrees.
pub const GATE_SEARCH_DEG: f32 = 30.0;

/// Flight phase as the client knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    /// On the ground.
    Grounded,
    /// `takeoff` sent, no reply yet.
    TakingOff,
    /// In the air.
    Flying,
    /// `land` sent, no reply yet.
    Landing,
}

/// The headless mission's progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    /// Waiting for state to take off.
    TakeOff,
    /// Takeoff sent, waiting to fly.
    Rising,
    /// Auto engaged since this time (µs).
    Auto(u64),
    /// Land sent at the end of Auto.
    Down,
}

/// The last state line.
#[derive(Debug, Clone, Copy)]
struct StateLine {
    at_us: u64,
    yaw: Option<i32>,
    tof: Option<i32>,
    h: Option<i32>,
    bat: Option<i32>,
    vgx: Option<i32>,
    vgy: Option<i32>,
}

/// What the UI shows of the flight.
#[derive(Debug, Clone)]
pub struct FlightStatus {
    /// The arbiter's mode.
    pub mode: Mode,
    /// Why it hovers.
    pub hold: Option<HoldReason>,
    /// The phase.
    pub phase: Phase,
    /// The last rc decided.
    pub rc: Rc,
    /// Auto's forward speed.
    pub forward: i8,
    /// Manual stick speed.
    pub manual_speed: i8,
    /// The newest prediction: (y, degrees, its frame's arrival µs, confidence).
    pub prediction: Option<(f32, f32, u64, Option<f32>)>,
    /// Frame -> rc latency over the last 60 decisions, p50, ms.
    pub latency_p50_ms: Option<f32>,
    /// The first `!` was pressed and a second cuts the motors.
    pub emergency_armed: bool,
    /// Predictions the confidence gate held the forward speed for.
    pub gated: u64,
    /// Predictions turn commitment overruled.
    pub overruled: u64,
    /// Predictions the heading memory steered instead of.
    pub recalled: u64,
}

/// The flight state machine.
#[derive(Debug, Clone)]
pub struct Flight {
    cfg: FlightConfig,
    controller: Controller,
    arbiter: Arbiter,
    commit: TurnCommit,
    memory: HeadingMemory,
    way: WayMemory,
    gated: u64,
    period_us: u64,
    phase: Phase,
    airborne_since: Option<u64>,
    manual_speed: i8,
    emergency_armed: Option<u64>,
    land_attempts: u32,
    takeoff_attempts: u32,
    down_since: Option<u64>,
    up_since: Option<u64>,
    safety_landing: Option<LandCause>,
    reconnecting: bool,
    last_reconnect: Option<u64>,
    state: Option<StateLine>,
    last_frame: Option<u64>,
    prediction: Option<(f32, f32, u64, Option<f32>)>,
    auto_rc: Option<(Rc, u64)>,
    terms: Option<ControlTerms>,
    last_rc: Rc,
    last_mode: Mode,
    shown_mode: (Mode, Option<HoldReason>),
    link_alarm: bool,
    next_tick: u64,
    last_decision: Option<u64>,
    auto_us: u64,
    latencies: Vec<u64>,
    step: Step,
    ended: bool,
}

impl Flight {
    /// A flight on the ground at time 0.
    pub fn new(cfg: FlightConfig) -> Flight {
        let period_us = (1e6 / cfg.rc_hz.clamp(0.1, 1000.0)) as u64;
        Flight {
            cfg,
            controller: Controller::new(cfg.controller),
            arbiter: Arbiter::new(cfg.arbiter),
            commit: TurnCommit::new(cfg.steering.commit),
            memory: HeadingMemory::new(cfg.steering.memory),
            way: WayMemory::new(cfg.steering.way),
            gated: 0,
            period_us,
            phase: Phase::Grounded,
            airborne_since: None,
            manual_speed: MANUAL_SPEED,
            emergency_armed: None,
            land_attempts: 0,
            takeoff_attempts: 0,
            down_since: None,
            up_since: None,
            safety_landing: None,
            reconnecting: false,
            last_reconnect: None,
            state: None,
            last_frame: None,
            prediction: None,
            auto_rc: None,
            terms: None,
            last_rc: Rc::HOVER,
            last_mode: Mode::Manual,
            shown_mode: (Mode::Manual, None),
            link_alarm: false,
            next_tick: 0,
            last_decision: None,
            auto_us: 0,
            latencies: Vec::new(),
            step: Step::TakeOff,
            ended: false,
        }
    }

    /// Its settings.
    pub fn config(&self) -> &FlightConfig {
        &self.cfg
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// True unless the drone is known to be on the ground.
    pub fn airborne(&self) -> bool {
        self.phase != Phase::Grounded
    }

    /// True while Auto is engaged (even if holding).
    pub fn auto_engaged(&self) -> bool {
        self.arbiter.auto_engaged()
    }

    /// True once an [`Output::End`] was given.
    pub fn ended(&self) -> bool {
        self.ended
    }

    /// When the flight wants an [`Input::Tick`] at the latest, µs.
    pub fn next_wake_us(&self) -> u64 {
        self.next_tick
    }

    /// Frame -> rc latencies of every Auto decision that answered a prediction, µs.
    pub fn latencies_us(&self) -> &[u64] {
        &self.latencies
    }

    /// Time spent in Auto.
    pub fn auto_time(&self) -> Duration {
        Duration::from_micros(self.auto_us)
    }

    fn note(note: Note, out: &mut Vec<Output>) {
        out.push(Output::Note { note });
    }

    /// What the UI shows at `now_us`.
    pub fn status(&self, now_us: u64) -> FlightStatus {
        let n = self.latencies.len();
        let mut recent = self.latencies[n.saturating_sub(60)..].to_vec();
        recent.sort_unstable();
        FlightStatus {
            mode: self.shown_mode.0,
            hold: self.shown_mode.1,
            phase: self.phase,
            rc: self.last_rc,
            forward: self.controller.config().forward,
            manual_speed: self.manual_speed,
            prediction: self.prediction,
            latency_p50_ms: crate::numeric::rank(recent.len(), 0.5)
                .map(|i| recent[i] as f32 / 1000.0),
            emergency_armed: self.armed(now_us),
            gated: self.gated,
            overruled: self.commit.overruled(),
            recalled: self.memory.recalled() + self.way.recalled(),
        }
    }

    /// The rc for a prediction: the heading memory, turn commitment, the confidence gate,
    /// then the controller.
    fn steer(&mut self, degrees: f32, confidence: Option<f32>, arrival: u64) -> (Rc, ControlTerms) {
        let yaw = self.state.and_then(|s| s.yaw).map(|y| y as f32);
        let h = self.memory.update(degrees, confidence, yaw, arrival);
        let speed = self
            .state
            .and_then(|s| Some((s.vgx? as f32 * 10.0, s.vgy.unwrap_or(0) as f32 * 10.0)));
        let h = self.way.update(h, confidence, yaw, speed, arrival);
        let h = self.commit.update(h, confidence);
        let g = gate(h, confidence, self.cfg.steering.gate, GATE_SEARCH_DEG);
        let (mut rc, tm) = self.controller.update(g.heading_deg, Micros(arrival));
        if g.hold_forward {
            self.gated += 1;
            rc.b = crate::tello::Stick::saturating(0);
        }
        (rc, tm)
    }

    fn armed(&self, now: u64) -> bool {
        self.emergency_armed
            .is_some_and(|t| now.saturating_sub(t) < EMERGENCY_WINDOW.as_micros() as u64)
    }

    fn inputs(&self) -> Inputs {
        Inputs {
            airborne: self.phase == Phase::Flying,
            battery: self.state.and_then(|s| s.bat),
            last_state: self.state.map(|s| Micros(s.at_us)),
            last_frame: self.last_frame.map(Micros),
            auto_rc: self.auto_rc.map(|(rc, t)| (rc, Micros(t))),
            airborne_since: self.airborne_since.map(Micros),
        }
    }

    fn set_phase(&mut self, now: u64, p: Phase, out: &mut Vec<Output>) {
        if p != self.phase {
            let from = self.phase;
            Self::note(Note::Phase { from, to: p }, out);
        }
        self.phase = p;
        if p == Phase::Grounded {
            self.airborne_since = None;
        } else if self.airborne_since.is_none() {
            self.airborne_since = Some(now);
        }
    }

    fn fresh_state(&self, now: u64, within: Duration) -> Option<StateLine> {
        self.state
            .filter(|s| now.saturating_sub(s.at_us) < within.as_micros() as u64)
    }

    /// Fresh state saying the drone sits on the ground.
    fn state_says_down(&self, now: u64) -> bool {
        self.fresh_state(now, FRESH_STATE).is_some_and(|s| {
            s.tof.is_some_and(|t| t <= GROUND_TOF_CM) && s.h.is_none_or(|h| h <= GROUND_H_CM)
        })
    }

    fn end(&mut self, ending: Ending, out: &mut Vec<Output>) {
        self.ended = true;
        out.push(Output::End { ending });
    }

    fn start_action(&mut self, now: u64, a: Action, out: &mut Vec<Output>) {
        match a {
            Action::Takeoff => self.set_phase(now, Phase::TakingOff, out),
            Action::Land => {
                if self.phase == Phase::Grounded {
                    return;
                }
                if self.phase != Phase::Landing {
                    self.land_attempts = 0;
                }
                self.land_attempts += 1;
                self.set_phase(now, Phase::Landing, out);
            }
            Action::Emergency => {
                self.set_phase(now, Phase::Grounded, out);
                Self::note(Note::MotorsCut, out);
            }
        }
        out.push(Output::Send { action: a });
    }

    fn finish_action(&mut self, now: u64, a: Action, error: Option<String>, out: &mut Vec<Output>) {
        let tof = self.state.and_then(|s| s.tof);
        match (a, error) {
            (Action::Takeoff, None) => self.set_phase(now, Phase::Flying, out),
            (Action::Takeoff, Some(e)) => {
                Self::note(Note::TakeoffFailed { error: e }, out);
                // A lost reply does not mean the drone stayed down: trust the height sensor.
                let up = tof.is_some_and(|t| t > TOOK_OFF_TOF_CM);
                let p = if up { Phase::Flying } else { Phase::Grounded };
                self.set_phase(now, p, out);
            }
            (Action::Land, None) => self.set_phase(now, Phase::Grounded, out),
            (Action::Land, Some(e)) => {
                Self::note(Note::LandFailed { error: e }, out);
                if tof.is_some_and(|t| t <= GROUND_TOF_CM) {
                    self.set_phase(now, Phase::Grounded, out);
                } else if self.phase == Phase::Landing && self.land_attempts < MAX_LAND_ATTEMPTS {
                    let attempt = self.land_attempts + 1;
                    Self::note(Note::LandAgain { attempt }, out);
                    self.start_action(now, Action::Land, out);
                }
            }
            (Action::Emergency, _) => {}
        }
    }

    /// An operator request -> an arbiter request, or a speed change. False for quit.
    fn operator(&mut self, now: u64, op: Operator, out: &mut Vec<Output>) -> bool {
        let req = match op {
            Operator::Quit => return false,
            Operator::SpeedUp | Operator::SpeedDown => {
                let step = if op == Operator::SpeedUp { 10 } else { -10 };
                if self.arbiter.auto_engaged() {
                    let f =
                        (i16::from(self.controller.config().forward) + step).clamp(0, 100) as i8;
                    self.controller.set_forward(f);
                } else {
                    self.manual_speed = (i16::from(self.manual_speed) + step).clamp(10, 100) as i8;
                }
                return true;
            }
            Operator::Emergency if !self.armed(now) => {
                self.emergency_armed = Some(now);
                Self::note(Note::EmergencyArmed, out);
                return true;
            }
            Operator::Emergency => {
                self.emergency_armed = None;
                Request::Emergency
            }
            Operator::Takeoff => Request::Takeoff,
            Operator::Land => Request::Land,
            Operator::ToggleAuto => Request::ToggleAuto,
            Operator::Manual(s) => Request::Sticks(s.to_rc(self.manual_speed.unsigned_abs())),
        };
        let inp = self.inputs();
        let was_auto = self.arbiter.auto_engaged();
        let r = self.arbiter.request(Micros(now), req, &inp);
        if was_auto
            && matches!(req, Request::Sticks(_))
            && r.is_ok()
            && !self.arbiter.auto_engaged()
        {
            Self::note(Note::Override, out);
        }
        out.push(Output::Request {
            request: req,
            refused: r.as_ref().err().copied(),
        });
        match r {
            Ok(Some(a)) => self.start_action(now, a, out),
            Ok(None) => self.seed_auto(),
            Err(why) => Self::note(Note::Refused { request: req, why }, out),
        }
        true
    }

    /// Auto just engaged: steer at once from the newest prediction rather than hovering for
    /// a "stale prediction" until the next frame's (the arbiter still checks its age).
    fn seed_auto(&mut self) {
        if !self.arbiter.auto_engaged() || self.auto_rc.is_some() {
            return;
        }
        if let Some((_, degrees, arrival, confidence)) = self.prediction {
            let (rc, tm) = self.steer(degrees, confidence, arrival);
            self.auto_rc = Some((rc, arrival));
            self.terms = Some(tm);
        }
    }

    /// The drone says it is down while we think it flies (it landed by itself, crashed, rebooted,
    /// or our `land` reply was lost), or up while we wait for the takeoff reply: after agreeing
    /// state lines for a while, believe it.
    fn check_ground_truth(&mut self, now: u64, out: &mut Vec<Output>) {
        if self.phase == Phase::TakingOff {
            let high = self
                .fresh_state(now, FRESH_STATE / 2)
                .is_some_and(|s| s.tof.is_some_and(|t| t > AIRBORNE_TOF_CM));
            if !high {
                self.up_since = None;
                return;
            }
            let since = *self.up_since.get_or_insert(now);
            if now - since >= UP_CONFIRM.as_micros() as u64 {
                self.up_since = None;
                Self::note(Note::ReportsAirborne, out);
                self.set_phase(now, Phase::Flying, out);
            }
            return;
        }
        let up = matches!(self.phase, Phase::Flying | Phase::Landing);
        if !up || !self.state_says_down(now) {
            self.down_since = None;
            return;
        }
        let since = *self.down_since.get_or_insert(now);
        if now - since >= DOWN_CONFIRM.as_micros() as u64 {
            Self::note(Note::ReportsGrounded, out);
            self.down_since = None;
            self.set_phase(now, Phase::Grounded, out);
        }
    }

    /// The headless mission: take off, Auto for its time, land; end on the ground.
    fn mission(&mut self, now: u64, m: Mission, out: &mut Vec<Output>) {
        let grounded = self.phase == Phase::Grounded;
        match self.step {
            Step::TakeOff if self.state.is_some_and(|s| s.bat.is_some()) && grounded => {
                let inp = self.inputs();
                match self.arbiter.request(Micros(now), Request::Takeoff, &inp) {
                    Ok(Some(a)) => {
                        self.start_action(now, a, out);
                        self.step = Step::Rising;
                    }
                    Ok(None) => {}
                    Err(why) => self.end(Ending::TakeoffRefused { why }, out),
                }
            }
            Step::Rising if self.phase == Phase::Flying => {
                let inp = self.inputs();
                if self
                    .arbiter
                    .request(Micros(now), Request::ToggleAuto, &inp)
                    .is_ok()
                {
                    self.step = Step::Auto(now);
                    self.seed_auto();
                    self.next_tick = now;
                }
            }
            Step::Rising if grounded => {
                self.takeoff_attempts += 1;
                if self.takeoff_attempts >= MAX_TAKEOFF_ATTEMPTS {
                    let attempts = self.takeoff_attempts;
                    self.end(Ending::TakeoffFailed { attempts }, out);
                    return;
                }
                Self::note(Note::TakeoffRetry, out);
                self.step = Step::TakeOff;
            }
            Step::Auto(_) | Step::Down if grounded && self.safety_landing.is_some() => {
                if let Some(cause) = self.safety_landing {
                    self.end(Ending::SafetyLanding { cause }, out);
                }
            }
            Step::Auto(_) if grounded => self.end(Ending::DroneDown, out),
            Step::Auto(since) if now.saturating_sub(since) >= m.auto_for.as_micros() as u64 => {
                let inp = self.inputs();
                if let Ok(Some(a)) = self.arbiter.request(Micros(now), Request::Land, &inp) {
                    self.start_action(now, a, out);
                }
                self.step = Step::Down;
            }
            Step::Down if grounded => self.end(Ending::MissionComplete, out),
            _ => {}
        }
    }

    /// Feeds one input that happened at `now_us` and appends what to do to `out`.
    pub fn step(&mut self, now_us: u64, input: Input, out: &mut Vec<Output>) {
        if self.ended {
            return;
        }
        let now = now_us;
        let mut answered = None;
        match input {
            Input::Tick => {}
            Input::Frame { arrival_us, .. } => {
                self.last_frame = Some(self.last_frame.map_or(arrival_us, |t| t.max(arrival_us)));
            }
            Input::Prediction {
                seq,
                arrival_us,
                y,
                degrees,
                confidence,
            } => {
                self.last_frame = Some(self.last_frame.map_or(arrival_us, |t| t.max(arrival_us)));
                self.prediction = Some((y, degrees, arrival_us, confidence));
                if self.arbiter.auto_engaged() {
                    let (rc, tm) = self.steer(degrees, confidence, arrival_us);
                    self.auto_rc = Some((rc, arrival_us));
                    self.terms = Some(tm);
                    answered = Some((seq, arrival_us));
                }
            }
            Input::State {
                at_us,
                yaw,
                tof,
                h,
                bat,
                vgx,
                vgy,
            } => {
                self.state = Some(StateLine {
                    at_us,
                    yaw,
                    tof,
                    h,
                    bat,
                    vgx,
                    vgy,
                });
            }
            Input::Operator { op } => {
                if !self.operator(now, op, out) {
                    self.end(Ending::Quit, out);
                    return;
                }
                self.next_tick = now;
            }
            Input::Done { action, error } => self.finish_action(now, action, error, out),
            Input::Reconnected { error } => {
                self.reconnecting = false;
                Self::note(Note::Reconnected { error }, out);
            }
        }
        if !self.arbiter.auto_engaged() {
            self.controller.reset();
            self.auto_rc = None;
            self.terms = None;
        }
        if now < self.next_tick && answered.is_none() {
            return;
        }
        self.decide(now, answered, out);
    }

    /// One control decision: the rc, the actions, the alarms and the mission.
    fn decide(&mut self, now: u64, answered: Option<(u64, u64)>, out: &mut Vec<Output>) {
        let inp = self.inputs();
        let d = self.arbiter.tick(Micros(now), &inp);
        if let Some(note) = mode_note(self.shown_mode, (d.mode, d.hold)) {
            Self::note(note, out);
        }
        self.shown_mode = (d.mode, d.hold);
        let auto = d.mode == Mode::Auto;
        let latency_us = match (auto, answered) {
            (true, Some((_, arrival))) => {
                let l = now.saturating_sub(arrival);
                self.latencies.push(l);
                Some(l)
            }
            _ => None,
        };
        if auto {
            let since = self.last_decision.unwrap_or(now);
            self.auto_us += now.saturating_sub(since).min(self.period_us * 2);
        }
        self.last_decision = Some(now);
        self.last_rc = d.rc;
        self.last_mode = d.mode;
        out.push(Output::Rc {
            rc: d.rc,
            mode: d.mode,
            hold: d.hold,
            terms: if auto { self.terms } else { None },
            frame_seq: answered.map(|(s, _)| s),
            latency_us,
            action: d.action,
        });
        if let Some(a) = d.action {
            if a == Action::Land {
                self.safety_landing = d.cause;
            }
            let cause = d.cause;
            Self::note(Note::SafetyAction { action: a, cause }, out);
            self.start_action(now, a, out);
        }
        // In Auto with frames flowing, predictions pace the rc; the tick is the fallback.
        self.next_tick = now
            + if auto {
                self.period_us * 3 / 2
            } else {
                self.period_us
            };

        // Link alarm, edge-triggered, only once the drone was heard at all.
        let heard = self.state.is_some();
        let lost = d.hold == Some(HoldReason::LinkLost) && heard;
        if lost && !self.link_alarm {
            Self::note(Note::LinkLost, out);
        }
        if !lost && self.link_alarm {
            Self::note(Note::LinkBack, out);
        }
        self.link_alarm = lost;
        let due = self
            .last_reconnect
            .is_none_or(|t| now.saturating_sub(t) >= RECONNECT_EVERY.as_micros() as u64);
        if lost && !self.reconnecting && due {
            self.last_reconnect = Some(now);
            self.reconnecting = true;
            out.push(Output::Reconnect);
        }
        self.check_ground_truth(now, out);
        if let Some(m) = self.cfg.mission {
            self.mission(now, m, out);
        }
    }
}

/// The note for a change of the arbiter's mode or hold reason, if it is one.
pub fn mode_note(
    before: (Mode, Option<HoldReason>),
    after: (Mode, Option<HoldReason>),
) -> Option<Note> {
    if before == after {
        return None;
    }
    Some(match after {
        (Mode::Auto, _) if before.0 == Mode::Hold => Note::AutoResumed,
        (Mode::Auto, _) => Note::AutoOn,
        (Mode::Hold, why) => Note::Hold { why },
        (Mode::Manual, _) if matches!(before.0, Mode::Auto | Mode::Hold) => Note::AutoOff,
        // Manual with a lost link, or back from it: the link alarm says so.
        (Mode::Manual, _) => return None,
        (Mode::Landing, _) => Note::Landing,
        (Mode::Emergency, _) => Note::Emergency,
    })
}

mod io;
#[cfg(test)]
mod tests;

pub use io::{Input, Output};
