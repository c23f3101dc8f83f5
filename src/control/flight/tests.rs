use super::*;
use crate::control::{Ending, Note, Operator, Refusal, Stick};

const MS: u64 = 1000;

fn config(mission: Option<Mission>) -> FlightConfig {
    FlightConfig {
        controller: ControllerConfig::default(),
        arbiter: ArbiterConfig::default(),
        rc_hz: 20.0,
        mission,
        steering: Steering::default(),
    }
}

/// A flight and its clock; every step is kept so runs can be compared.
struct Rig {
    f: Flight,
    now: u64,
    tof: Option<i32>,
    bat: Option<i32>,
    steps: Vec<(u64, Input, Vec<Output>)>,
    seq: u64,
}

impl Rig {
    fn new(mission: Option<Mission>) -> Rig {
        Rig {
            f: Flight::new(config(mission)),
            now: 0,
            tof: Some(0),
            bat: Some(80),
            steps: Vec::new(),
            seq: 0,
        }
    }

    fn feed(&mut self, input: Input) -> Vec<Output> {
        let mut out = Vec::new();
        self.f.step(self.now, input.clone(), &mut out);
        self.steps.push((self.now, input, out.clone()));
        out
    }

    fn state(&mut self) -> Vec<Output> {
        self.feed(Input::State {
            at_us: self.now,
            yaw: Some(0),
            tof: self.tof,
            h: self.tof.map(|t| t / 2),
            bat: self.bat,
            vgx: None,
            vgy: None,
        })
    }

    fn key(&mut self, op: Operator) -> Vec<Output> {
        self.feed(Input::Operator { op })
    }

    fn done(&mut self, action: Action, error: Option<&str>) -> Vec<Output> {
        self.feed(Input::Done {
            action,
            error: error.map(str::to_owned),
        })
    }

    /// `ms` of flight in 10 ms steps: state every 100 ms (if `link`), a frame and its prediction
    /// every 30 ms (if `video`), ticks when the flight asks for them.
    fn run(&mut self, ms: u64, link: bool, video: bool, degrees: f32) -> Vec<Output> {
        let mut all = Vec::new();
        let end = self.now + ms * MS;
        while self.now < end && !self.f.ended() {
            self.now += 10 * MS;
            if link && self.now.is_multiple_of(100 * MS) {
                all.extend(self.state());
            }
            if video && self.now.is_multiple_of(30 * MS) {
                self.seq += 1;
                let (seq, arrival_us) = (self.seq, self.now - 5 * MS);
                all.extend(self.feed(Input::Frame { seq, arrival_us }));
                all.extend(self.feed(Input::Prediction {
                    seq,
                    arrival_us,
                    y: degrees / 60.0,
                    degrees,
                    confidence: None,
                }));
            }
            if self.now >= self.f.next_wake_us() {
                all.extend(self.feed(Input::Tick));
            }
        }
        all
    }

    /// On the ground with state, then in `phase` through real inputs.
    fn in_phase(phase: Phase) -> Rig {
        let mut r = Rig::new(None);
        r.run(200, true, true, 0.0);
        if phase == Phase::Grounded {
            return r;
        }
        r.key(Operator::Takeoff);
        if phase == Phase::TakingOff {
            return r;
        }
        r.done(Action::Takeoff, None);
        r.tof = Some(80);
        r.run(200, true, true, 0.0);
        if phase == Phase::Flying {
            return r;
        }
        r.key(Operator::Land);
        assert_eq!(r.f.phase(), Phase::Landing);
        r
    }
}

fn sends(out: &[Output]) -> Vec<Action> {
    out.iter()
        .filter_map(|o| match o {
            Output::Send { action } => Some(*action),
            _ => None,
        })
        .collect()
}

fn notes(out: &[Output]) -> Vec<Note> {
    out.iter()
        .filter_map(|o| match o {
            Output::Note { note } => Some(note.clone()),
            _ => None,
        })
        .collect()
}

fn rcs(out: &[Output]) -> Vec<(Mode, Option<HoldReason>, Rc)> {
    out.iter()
        .filter_map(|o| match o {
            Output::Rc { mode, hold, rc, .. } => Some((*mode, *hold, *rc)),
            _ => None,
        })
        .collect()
}

fn ending(out: &[Output]) -> Option<Ending> {
    out.iter().find_map(|o| match o {
        Output::End { ending } => Some(*ending),
        _ => None,
    })
}

fn refusals(out: &[Output]) -> Vec<Refusal> {
    out.iter()
        .filter_map(|o| match o {
            Output::Request {
                refused: Some(r), ..
            } => Some(*r),
            _ => None,
        })
        .collect()
}

#[test]
fn phase_transitions() {
    use Phase::*;
    let err = Some("no reply");
    // (from, the drone's tof height when the input comes, the input, phase after, commands sent)
    let cases: &[(Phase, i32, Input, Phase, &[Action])] = &[
        (
            Grounded,
            0,
            Input::Operator {
                op: Operator::Takeoff,
            },
            TakingOff,
            &[Action::Takeoff],
        ),
        (
            Grounded,
            0,
            Input::Operator { op: Operator::Land },
            Grounded,
            &[],
        ),
        (
            Grounded,
            0,
            Input::Operator {
                op: Operator::ToggleAuto,
            },
            Grounded,
            &[],
        ),
        (TakingOff, 0, done(Action::Takeoff, None), Flying, &[]),
        (TakingOff, 0, done(Action::Takeoff, err), Grounded, &[]),
        (TakingOff, 80, done(Action::Takeoff, err), Flying, &[]),
        (
            Flying,
            80,
            Input::Operator { op: Operator::Land },
            Landing,
            &[Action::Land],
        ),
        (
            Flying,
            80,
            Input::Operator {
                op: Operator::Takeoff,
            },
            Flying,
            &[],
        ),
        (
            Flying,
            80,
            Input::Operator {
                op: Operator::Emergency,
            },
            Flying,
            &[],
        ),
        (
            Flying,
            80,
            Input::Operator {
                op: Operator::ToggleAuto,
            },
            Flying,
            &[],
        ),
        (
            Flying,
            80,
            Input::Operator {
                op: Operator::Manual(Stick::Up),
            },
            Flying,
            &[],
        ),
        (Landing, 80, done(Action::Land, None), Grounded, &[]),
        (
            Landing,
            80,
            done(Action::Land, err),
            Landing,
            &[Action::Land],
        ),
        (Landing, 0, done(Action::Land, err), Grounded, &[]),
        (
            Landing,
            80,
            Input::Operator {
                op: Operator::ToggleAuto,
            },
            Landing,
            &[],
        ),
        (
            Landing,
            80,
            Input::Operator { op: Operator::Land },
            Landing,
            &[Action::Land],
        ),
    ];
    for (i, (from, tof, input, to, sent)) in cases.iter().enumerate() {
        let mut r = Rig::in_phase(*from);
        r.tof = Some(*tof);
        r.state();
        let out = r.feed(input.clone());
        assert_eq!(r.f.phase(), *to, "case {i}: {from:?} + {input:?}");
        assert_eq!(sends(&out), *sent, "case {i}: {from:?} + {input:?}");
    }
}

fn done(action: Action, error: Option<&str>) -> Input {
    Input::Done {
        action,
        error: error.map(str::to_owned),
    }
}

#[test]
fn takeoff_is_refused_without_state_or_with_a_low_battery() {
    let mut r = Rig::new(None);
    let out = r.key(Operator::Takeoff);
    assert!(sends(&out).is_empty());
    assert_eq!(refusals(&out).len(), 1);
    r.bat = Some(10);
    r.run(200, true, false, 0.0);
    let out = r.key(Operator::Takeoff);
    assert!(sends(&out).is_empty());
    assert_eq!(refusals(&out), [Refusal::BatteryLow(10)], "{out:?}");
    assert_eq!(r.f.phase(), Phase::Grounded);
}

#[test]
fn emergency_needs_a_second_press_within_the_window() {
    let mut r = Rig::in_phase(Phase::Flying);
    let out = r.key(Operator::Emergency);
    assert!(sends(&out).is_empty());
    assert!(r.f.status(r.now).emergency_armed);
    // Too late: the window closed, so this press only arms again.
    r.run(EMERGENCY_WINDOW.as_millis() as u64 + 100, true, true, 0.0);
    assert!(!r.f.status(r.now).emergency_armed);
    assert!(sends(&r.key(Operator::Emergency)).is_empty());
    r.run(500, true, true, 0.0);
    let out = r.key(Operator::Emergency);
    assert_eq!(sends(&out), [Action::Emergency]);
    assert_eq!(r.f.phase(), Phase::Grounded);
    let rc = rcs(&r.run(100, true, true, 0.0));
    assert!(rc.iter().all(|(m, _, _)| *m == Mode::Emergency), "{rc:?}");
}

#[test]
fn land_is_sent_again_while_the_drone_reports_flying_then_given_up() {
    let mut r = Rig::in_phase(Phase::Landing);
    let mut sent = 1;
    for _ in 0..10 {
        let out = r.done(Action::Land, Some("no reply"));
        sent += sends(&out).len();
    }
    assert_eq!(sent as u32, MAX_LAND_ATTEMPTS);
    assert_eq!(r.f.phase(), Phase::Landing);
    // The state lines then say it came down: believed after DOWN_CONFIRM.
    r.tof = Some(0);
    r.run(DOWN_CONFIRM.as_millis() as u64 - 200, true, true, 0.0);
    assert_eq!(r.f.phase(), Phase::Landing);
    let out = r.run(400, true, true, 0.0);
    assert_eq!(r.f.phase(), Phase::Grounded);
    assert!(notes(&out).contains(&Note::ReportsGrounded));
}

#[test]
fn height_sensor_overrules_a_lost_takeoff_reply() {
    let mut r = Rig::in_phase(Phase::TakingOff);
    r.tof = Some(80);
    r.run(UP_CONFIRM.as_millis() as u64 - 200, true, true, 0.0);
    assert_eq!(r.f.phase(), Phase::TakingOff);
    let out = r.run(400, true, true, 0.0);
    assert_eq!(r.f.phase(), Phase::Flying);
    assert!(notes(&out).contains(&Note::ReportsAirborne));
    // A drone flying that keeps saying it is down (it landed by itself) is believed too.
    r.tof = Some(0);
    r.run(DOWN_CONFIRM.as_millis() as u64 + 200, true, true, 0.0);
    assert_eq!(r.f.phase(), Phase::Grounded);
}

#[test]
fn auto_answers_each_prediction_at_once_with_the_yaw_it_asks_for() {
    let mut r = Rig::in_phase(Phase::Flying);
    r.key(Operator::ToggleAuto);
    let out = r.run(600, true, true, 30.0);
    let answered: Vec<_> = out
        .iter()
        .filter_map(|o| match o {
            Output::Rc {
                rc,
                mode: Mode::Auto,
                frame_seq: Some(s),
                latency_us: Some(l),
                terms: Some(_),
                ..
            } => Some((*s, *l, *rc)),
            _ => None,
        })
        .collect();
    // One rc per prediction (every 30 ms), 5 ms after its frame's last datagram.
    assert!(answered.len() >= 18, "{answered:?}");
    assert!(answered.iter().all(|(_, l, _)| *l == 5 * MS));
    let last = answered.last().unwrap().2.values();
    assert!(last[3] > 0, "30° to the right yaws right: {last:?}");
    assert_eq!(last[1], 20, "constant forward speed");
    assert!(!r.f.latencies_us().is_empty());
    assert!(r.f.auto_time() >= Duration::from_millis(500));
    assert_eq!(r.f.status(r.now).mode, Mode::Auto);
}

#[test]
fn auto_holds_on_stale_inputs_and_resumes() {
    let mut r = Rig::in_phase(Phase::Flying);
    r.key(Operator::ToggleAuto);
    r.run(300, true, true, 0.0);
    // Frames stop: hold (hover) for no video, told once.
    let out = r.run(600, true, false, 0.0);
    let holds: Vec<_> = rcs(&out)
        .into_iter()
        .filter(|(m, ..)| *m == Mode::Hold)
        .collect();
    assert!(!holds.is_empty());
    assert!(holds
        .iter()
        .all(|(_, h, rc)| *h == Some(HoldReason::NoVideo) && *rc == Rc::HOVER));
    let told = notes(&out)
        .iter()
        .filter(|n| matches!(n, Note::Hold { .. }))
        .count();
    assert_eq!(told, 1, "{out:?}");
    let out = r.run(300, true, true, 0.0);
    assert!(notes(&out).contains(&Note::AutoResumed));
    assert_eq!(r.f.status(r.now).mode, Mode::Auto);
}

#[test]
fn a_stick_key_takes_over_from_the_network() {
    let mut r = Rig::in_phase(Phase::Flying);
    r.key(Operator::ToggleAuto);
    r.run(200, true, true, 20.0);
    let out = r.key(Operator::Manual(Stick::Left));
    assert!(notes(&out).contains(&Note::Override));
    let rc = rcs(&out);
    assert_eq!(rc.last().map(|x| x.0), Some(Mode::Manual));
    assert_eq!(rc.last().unwrap().2.values(), [-MANUAL_SPEED, 0, 0, 0]);
    // Predictions keep coming but no longer steer.
    let rc = rcs(&r.run(300, true, true, 20.0));
    assert!(rc.iter().all(|(m, ..)| *m == Mode::Manual), "{rc:?}");
}

#[test]
fn speed_keys_change_forward_in_auto_and_stick_speed_otherwise() {
    let mut r = Rig::in_phase(Phase::Flying);
    r.key(Operator::SpeedUp);
    assert_eq!(r.f.status(r.now).manual_speed, MANUAL_SPEED + 10);
    r.key(Operator::ToggleAuto);
    r.key(Operator::SpeedDown);
    let s = r.f.status(r.now);
    assert_eq!((s.forward, s.manual_speed), (10, MANUAL_SPEED + 10));
}

#[test]
fn a_lost_link_hovers_asks_to_reconnect_and_lands_after_its_limit() {
    let mut r = Rig::new(Some(Mission {
        auto_for: Duration::from_secs(60),
    }));
    let out = r.run(200, true, true, 0.0);
    assert_eq!(sends(&out), [Action::Takeoff]);
    r.done(Action::Takeoff, None);
    r.tof = Some(80);
    r.run(500, true, true, 0.0);
    assert_eq!(r.f.status(r.now).mode, Mode::Auto);
    // No state lines (the link is gone), video keeps coming.
    let out = r.run(4_000, false, true, 0.0);
    let alarms = notes(&out).iter().filter(|n| **n == Note::LinkLost).count();
    assert_eq!(alarms, 1);
    // Reconnect is asked once and not again until the first attempt answers.
    let asks = out.iter().filter(|o| **o == Output::Reconnect).count();
    assert_eq!(asks, 1);
    r.feed(Input::Reconnected {
        error: Some("no reply".into()),
    });
    let out = r.run(2_100, false, true, 0.0);
    assert_eq!(out.iter().filter(|o| **o == Output::Reconnect).count(), 1);
    assert!(rcs(&out)
        .iter()
        .all(|(_, h, rc)| *h == Some(HoldReason::LinkLost) && *rc == Rc::HOVER));
    // The arbiter lands after 10 s without the link; the mission ends as a link failure.
    let out = r.run(6_000, false, true, 0.0);
    assert_eq!(sends(&out), [Action::Land]);
    r.done(Action::Land, None);
    let out = r.run(100, false, true, 0.0);
    let end = ending(&out).expect("the mission ends");
    assert_eq!(
        end,
        Ending::SafetyLanding {
            cause: LandCause::LinkLost
        }
    );
    assert!(end.is_failure());
    assert!(r.f.ended());
}

#[test]
fn link_back_is_told() {
    let mut r = Rig::in_phase(Phase::Flying);
    r.run(1_500, false, true, 0.0);
    let out = r.run(300, true, true, 0.0);
    assert!(notes(&out).contains(&Note::LinkBack), "{out:?}");
}

#[test]
fn the_mission_takes_off_flies_auto_and_lands() {
    let mut r = Rig::new(Some(Mission {
        auto_for: Duration::from_secs(2),
    }));
    let out = r.run(300, true, true, 10.0);
    assert_eq!(sends(&out), [Action::Takeoff]);
    r.done(Action::Takeoff, None);
    r.tof = Some(80);
    let out = r.run(1_000, true, true, 10.0);
    assert!(notes(&out).contains(&Note::AutoOn));
    let out = r.run(1_200, true, true, 10.0);
    assert_eq!(sends(&out), [Action::Land]);
    assert!(ending(&out).is_none());
    r.done(Action::Land, None);
    let out = r.run(100, true, true, 10.0);
    assert_eq!(ending(&out), Some(Ending::MissionComplete));
    // Nothing more once ended.
    assert!(r.feed(Input::Tick).is_empty());
}

#[test]
fn the_mission_gives_up_after_failed_takeoffs() {
    let mut r = Rig::new(Some(Mission {
        auto_for: Duration::from_secs(2),
    }));
    let mut all = r.run(200, true, true, 0.0);
    for _ in 0..2 * MAX_TAKEOFF_ATTEMPTS {
        all.extend(r.done(Action::Takeoff, Some("no reply")));
        all.extend(r.run(200, true, true, 0.0));
        if r.f.ended() {
            break;
        }
    }
    assert_eq!(sends(&all).len() as u32, MAX_TAKEOFF_ATTEMPTS);
    let end = ending(&all).expect("ended");
    assert_eq!(
        end,
        Ending::TakeoffFailed {
            attempts: MAX_TAKEOFF_ATTEMPTS
        }
    );
    assert!(end.is_failure());
}

#[test]
fn the_mission_stops_when_takeoff_is_refused() {
    let mut r = Rig::new(Some(Mission {
        auto_for: Duration::from_secs(2),
    }));
    r.bat = Some(5);
    let out = r.run(300, true, true, 0.0);
    let end = ending(&out).expect("ended");
    assert_eq!(
        end,
        Ending::TakeoffRefused {
            why: Refusal::BatteryLow(5)
        }
    );
    assert!(end.is_failure());
    assert!(sends(&out).is_empty());
}

#[test]
fn quit_ends_the_flight() {
    let mut r = Rig::in_phase(Phase::Flying);
    let out = r.key(Operator::Quit);
    assert_eq!(ending(&out), Some(Ending::Quit));
    // The caller lands: the flight still knows it is airborne.
    assert!(r.f.airborne());
}

#[test]
fn the_same_inputs_give_the_same_outputs_after_a_trip_through_json() {
    let mut r = Rig::new(Some(Mission {
        auto_for: Duration::from_secs(3),
    }));
    r.run(300, true, true, 12.0);
    r.done(Action::Takeoff, None);
    r.tof = Some(80);
    r.run(1_000, true, true, -25.0);
    r.run(700, true, false, 0.0);
    r.key(Operator::Manual(Stick::YawLeft));
    r.run(500, true, true, 40.0);
    r.key(Operator::ToggleAuto);
    r.run(2_500, true, true, 5.0);
    r.done(Action::Land, None);
    r.run(200, true, true, 0.0);
    assert!(r.f.ended());
    // Re-run on a fresh machine, from the serialised inputs.
    let mut again = Flight::new(config(r.f.config().mission));
    let mut decisions = 0;
    for (t, input, logged) in &r.steps {
        let text = serde_json::to_string(input).unwrap();
        let input: Input = serde_json::from_str(&text).unwrap();
        let mut out = Vec::new();
        again.step(*t, input, &mut out);
        let logged: Vec<Output> =
            serde_json::from_str(&serde_json::to_string(logged).unwrap()).unwrap();
        assert_eq!(out, logged, "at {t} µs");
        decisions += out.len();
    }
    assert!(decisions > 100);
}

#[test]
fn mode_changes_are_told_once() {
    let manual = (Mode::Manual, None);
    let auto = (Mode::Auto, None);
    let hold = (Mode::Hold, Some(HoldReason::NoVideo));
    assert_eq!(mode_note(manual, manual), None);
    assert_eq!(mode_note(auto, auto), None);
    assert_eq!(mode_note(manual, auto), Some(Note::AutoOn));
    assert_eq!(
        mode_note(auto, hold),
        Some(Note::Hold {
            why: Some(HoldReason::NoVideo)
        })
    );
    assert_eq!(
        mode_note(hold, (Mode::Hold, Some(HoldReason::LinkLost))),
        Some(Note::Hold {
            why: Some(HoldReason::LinkLost)
        })
    );
    assert_eq!(mode_note(hold, auto), Some(Note::AutoResumed));
    assert_eq!(mode_note(auto, manual), Some(Note::AutoOff));
    assert_eq!(
        mode_note(manual, (Mode::Manual, Some(HoldReason::LinkLost))),
        None
    );
    assert_eq!(mode_note(auto, (Mode::Landing, None)), Some(Note::Landing));
    assert_eq!(
        mode_note(auto, (Mode::Emergency, None)),
        Some(Note::Emergency)
    );
}
