//! The arbiter: the only thing that decides which `rc` is sent and when the drone takes off,
//! lands or stops its motors (pure).
//!
//! Precedence, highest first:
//! 1. `emergency` (motors off) and `land` always win and cannot be overridden;
//! 2. safety landings: battery below `land_battery`, flight time above `max_flight`;
//! 3. any manual stick key takes over at once and leaves Auto (Auto resumes only when asked);
//! 4. lost link (no state line for `link_timeout`): hover, with an alarm; still lost after
//!    `land_after_link_loss`: land (the PX4/ArduPilot data-link-loss pattern: hold, then land);
//! 5. Auto: the controller's `rc`, but only from a prediction younger than `stale_prediction`
//!    whose frame is younger than `stale_frame`; otherwise hover (Hold) until fresh ones arrive;
//!    no video for `land_after_no_video` while Auto is engaged: land;
//! 6. otherwise hover.
//!
//! Whatever the mode, the caller sends the returned `rc` at a fixed rate, which also keeps the
//! drone from its own 15 s auto-land.

use std::time::Duration;

use crate::time::Micros;

use serde::{Deserialize, Serialize};

use crate::tello::Rc;

/// Modes shown to the operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// Keyboard sticks (or hover).
    Manual,
    /// The network steers.
    Auto,
    /// Auto is engaged but its inputs are stale, or the link is lost: hovering.
    Hold,
    /// Landing was commanded.
    Landing,
    /// Motors were cut.
    Emergency,
}

/// Why the drone hovers instead of following the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum HoldReason {
    /// No state line for longer than the link timeout.
    LinkLost,
    /// No decoded frame recently.
    NoVideo,
    /// The newest prediction is too old.
    StalePrediction,
}

/// One-off actions the caller must carry out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Action {
    /// Send `takeoff`.
    Takeoff,
    /// Send `land`.
    Land,
    /// Send `emergency`.
    Emergency,
}

/// What the operator asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Request {
    /// Take off.
    Takeoff,
    /// Land.
    Land,
    /// Cut the motors.
    Emergency,
    /// Auto on/off.
    ToggleAuto,
    /// Manual sticks (held until `manual_hold` after the last press).
    Sticks(Rc),
}

/// Arbiter thresholds. Defaults and why: frames come every 33 ms, so 300 ms is ~9 missed frames;
/// state comes at 10 Hz, so 1 s is 10 missed lines; battery thresholds as common clients use.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArbiterConfig {
    /// A prediction older than this is not used.
    pub stale_prediction: Duration,
    /// No decoded frame for this long means no video.
    pub stale_frame: Duration,
    /// No state line for this long means the link is lost.
    pub link_timeout: Duration,
    /// Takeoff is refused below this battery %.
    pub min_takeoff_battery: i32,
    /// Below this battery % in the air, the drone is landed.
    pub land_battery: i32,
    /// Land after this flight time, if set.
    pub max_flight: Option<Duration>,
    /// A stick key acts this long after its last press (terminals report no key releases).
    pub manual_hold: Duration,
    /// In the air with the link lost this long (and no stick key held): land.
    pub land_after_link_loss: Option<Duration>,
    /// Auto engaged in the air with no video this long: land.
    pub land_after_no_video: Option<Duration>,
}

impl Default for ArbiterConfig {
    fn default() -> Self {
        ArbiterConfig {
            stale_prediction: Duration::from_millis(300),
            stale_frame: Duration::from_millis(300),
            link_timeout: Duration::from_millis(1000),
            min_takeoff_battery: 20,
            land_battery: 10,
            max_flight: None,
            manual_hold: Duration::from_millis(500),
            land_after_link_loss: Some(Duration::from_secs(10)),
            land_after_no_video: Some(Duration::from_secs(10)),
        }
    }
}

/// What the arbiter sees at each tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs {
    /// The drone is in the air (from the flight phase the app tracks).
    pub airborne: bool,
    /// Battery % from the newest state line.
    pub battery: Option<i32>,
    /// When the newest state line arrived.
    pub last_state: Option<Micros>,
    /// When the newest decoded frame's last datagram arrived.
    pub last_frame: Option<Micros>,
    /// The controller's `rc` for the newest prediction, and that prediction's frame arrival.
    pub auto_rc: Option<(Rc, Micros)>,
    /// When the drone took off.
    pub airborne_since: Option<Micros>,
}

/// The arbiter's verdict for one tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Decision {
    /// The `rc` to send.
    pub rc: Rc,
    /// The mode now.
    pub mode: Mode,
    /// Why it hovers, if it does while Auto is engaged (or the link is lost).
    pub hold: Option<HoldReason>,
    /// A one-off action to carry out now.
    pub action: Option<Action>,
    /// Why that action (a safety landing's cause).
    pub cause: Option<LandCause>,
}

/// Why the arbiter lands on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LandCause {
    /// Battery below `land_battery`.
    BatteryLow,
    /// Airborne for `max_flight`.
    MaxFlightTime,
    /// No state from the drone for `land_after_link_loss`: the link is gone.
    LinkLost,
    /// No video for `land_after_no_video` while in Auto.
    NoVideo,
}

/// Why a request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
pub enum Refusal {
    /// Battery too low.
    #[error("battery {0} % is below the takeoff minimum")]
    BatteryLow(i32),
    /// No battery reading yet (no state line).
    #[error("no state from the drone yet")]
    NoState,
    /// Already in the air.
    #[error("already airborne")]
    Airborne,
    /// Not in the air.
    #[error("not airborne")]
    Grounded,
    /// Landing or emergency in progress.
    #[error("landing or emergency in progress")]
    Locked,
}

/// The arbiter's state.
#[derive(Debug, Clone)]
pub struct Arbiter {
    cfg: ArbiterConfig,
    auto: bool,
    landing: bool,
    emergency: bool,
    sticks: Option<(Rc, Micros)>,
    link_lost_since: Option<Micros>,
    no_video_since: Option<Micros>,
}

impl Arbiter {
    /// Manual, on the ground.
    pub fn new(cfg: ArbiterConfig) -> Arbiter {
        Arbiter {
            cfg,
            auto: false,
            landing: false,
            emergency: false,
            sticks: None,
            link_lost_since: None,
            no_video_since: None,
        }
    }

    fn land_now(&mut self, d: &mut Decision, cause: LandCause) {
        self.landing = true;
        self.auto = false;
        self.sticks = None;
        d.mode = Mode::Landing;
        d.action = Some(Action::Land);
        d.cause = Some(cause);
    }

    /// Settings.
    pub fn config(&self) -> &ArbiterConfig {
        &self.cfg
    }

    /// True while Auto is engaged (even if holding).
    pub fn auto_engaged(&self) -> bool {
        self.auto
    }

    /// An operator request. Returns the action to carry out at once, if any.
    pub fn request(
        &mut self,
        now: Micros,
        req: Request,
        inp: &Inputs,
    ) -> Result<Option<Action>, Refusal> {
        match req {
            Request::Emergency => {
                self.emergency = true;
                self.auto = false;
                self.sticks = None;
                Ok(Some(Action::Emergency))
            }
            Request::Land => {
                self.auto = false;
                self.sticks = None;
                if self.emergency {
                    return Err(Refusal::Locked);
                }
                self.landing = true;
                Ok(Some(Action::Land))
            }
            Request::Takeoff => {
                if inp.airborne {
                    return Err(Refusal::Airborne);
                }
                let bat = inp.battery.ok_or(Refusal::NoState)?;
                if bat < self.cfg.min_takeoff_battery {
                    return Err(Refusal::BatteryLow(bat));
                }
                self.emergency = false;
                self.landing = false;
                Ok(Some(Action::Takeoff))
            }
            Request::ToggleAuto => {
                if self.landing || self.emergency {
                    return Err(Refusal::Locked);
                }
                if !self.auto && !inp.airborne {
                    return Err(Refusal::Grounded);
                }
                self.auto = !self.auto;
                self.sticks = None;
                Ok(None)
            }
            Request::Sticks(rc) => {
                if self.landing || self.emergency {
                    return Err(Refusal::Locked);
                }
                self.auto = false;
                self.sticks = Some((rc, now));
                Ok(None)
            }
        }
    }

    /// One control tick: the `rc` to send now and the mode.
    pub fn tick(&mut self, now: Micros, inp: &Inputs) -> Decision {
        let age = |t: Option<Micros>| t.map(|t| now.saturating_duration_since(t));
        let mut d = Decision {
            rc: Rc::HOVER,
            mode: Mode::Manual,
            hold: None,
            action: None,
            cause: None,
        };
        if self.emergency {
            // Motors are off; only a new takeoff clears the emergency.
            d.mode = Mode::Emergency;
            return d;
        }
        if self.landing {
            if inp.airborne {
                d.mode = Mode::Landing;
                return d;
            }
            self.landing = false;
        }
        if inp.airborne {
            let battery_low = inp.battery.is_some_and(|b| b < self.cfg.land_battery);
            let too_long = match (self.cfg.max_flight, inp.airborne_since) {
                (Some(max), Some(since)) => now.saturating_duration_since(since) >= max,
                _ => false,
            };
            if battery_low || too_long {
                self.land_now(
                    &mut d,
                    if battery_low {
                        LandCause::BatteryLow
                    } else {
                        LandCause::MaxFlightTime
                    },
                );
                return d;
            }
        }
        let link_lost = age(inp.last_state).is_none_or(|a| a > self.cfg.link_timeout);
        if link_lost {
            // Lost since the newest state line's deadline (or now, if there never was one).
            let since = inp
                .last_state
                .map_or(now, |t| t + self.cfg.link_timeout)
                .min(now);
            self.link_lost_since.get_or_insert(since);
        } else {
            self.link_lost_since = None;
        }
        let video_ok = age(inp.last_frame).is_some_and(|a| a <= self.cfg.stale_frame);
        if video_ok || !self.auto || !inp.airborne {
            self.no_video_since = None;
        } else {
            let since = inp
                .last_frame
                .map_or(now, |t| t + self.cfg.stale_frame)
                .min(now);
            self.no_video_since.get_or_insert(since);
        }
        if let Some((rc, at)) = self.sticks {
            if now.saturating_duration_since(at) <= self.cfg.manual_hold {
                d.rc = rc;
                d.mode = Mode::Manual;
                d.hold = link_lost.then_some(HoldReason::LinkLost);
                return d;
            }
            self.sticks = None;
        }
        if link_lost {
            let too_long = match (self.cfg.land_after_link_loss, self.link_lost_since) {
                (Some(max), Some(since)) => now.saturating_duration_since(since) >= max,
                _ => false,
            };
            if inp.airborne && too_long {
                self.land_now(&mut d, LandCause::LinkLost);
                d.hold = Some(HoldReason::LinkLost);
                return d;
            }
            d.mode = if self.auto { Mode::Hold } else { Mode::Manual };
            d.hold = Some(HoldReason::LinkLost);
            return d;
        }
        if !self.auto {
            return d;
        }
        if !inp.airborne {
            self.auto = false;
            return d;
        }
        if !video_ok {
            let too_long = match (self.cfg.land_after_no_video, self.no_video_since) {
                (Some(max), Some(since)) => now.saturating_duration_since(since) >= max,
                _ => false,
            };
            if too_long {
                self.land_now(&mut d, LandCause::NoVideo);
                return d;
            }
            d.mode = Mode::Hold;
            d.hold = Some(HoldReason::NoVideo);
            return d;
        }
        match inp.auto_rc {
            Some((rc, at)) if now.saturating_duration_since(at) <= self.cfg.stale_prediction => {
                d.mode = Mode::Auto;
                d.rc = rc;
            }
            _ => {
                d.mode = Mode::Hold;
                d.hold = Some(HoldReason::StalePrediction);
            }
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn flying(now: Micros) -> Inputs {
        Inputs {
            airborne: true,
            battery: Some(80),
            last_state: Some(now),
            last_frame: Some(now),
            auto_rc: Some((Rc::saturating(0, 20, 0, 30), now)),
            airborne_since: Some(now),
        }
    }

    #[test]
    fn auto_follows_fresh_predictions_and_holds_on_stale() {
        let t0 = Micros::ZERO;
        let mut a = Arbiter::new(ArbiterConfig::default());
        let inp = flying(t0);
        a.request(t0, Request::ToggleAuto, &inp).unwrap();
        let d = a.tick(t0, &inp);
        assert_eq!((d.mode, d.rc.d.get(), d.rc.b.get()), (Mode::Auto, 30, 20));
        let later = t0 + Duration::from_millis(400);
        let mut stale = inp;
        stale.last_frame = Some(later);
        stale.last_state = Some(later);
        let d = a.tick(later, &stale);
        assert_eq!(
            (d.mode, d.rc, d.hold),
            (Mode::Hold, Rc::HOVER, Some(HoldReason::StalePrediction))
        );
        // Fresh prediction again: Auto resumes by itself.
        stale.auto_rc = Some((Rc::saturating(0, 20, 0, -10), later));
        assert_eq!(a.tick(later, &stale).mode, Mode::Auto);
    }

    #[test]
    fn no_video_and_link_loss_hover() {
        let t0 = Micros::ZERO;
        let mut a = Arbiter::new(ArbiterConfig::default());
        let mut inp = flying(t0);
        a.request(t0, Request::ToggleAuto, &inp).unwrap();
        let t1 = t0 + Duration::from_secs(2);
        inp.last_state = Some(t1);
        inp.auto_rc = Some((Rc::saturating(0, 20, 0, 30), t1));
        let d = a.tick(t1, &inp);
        assert_eq!((d.rc, d.hold), (Rc::HOVER, Some(HoldReason::NoVideo)));
        inp.last_frame = Some(t1);
        inp.last_state = Some(t0);
        let d = a.tick(t1, &inp);
        assert_eq!(
            (d.rc, d.hold, d.mode),
            (Rc::HOVER, Some(HoldReason::LinkLost), Mode::Hold)
        );
    }

    #[test]
    fn manual_key_overrides_auto_at_once_and_auto_does_not_resume_by_itself() {
        let t0 = Micros::ZERO;
        let mut a = Arbiter::new(ArbiterConfig::default());
        let inp = flying(t0);
        a.request(t0, Request::ToggleAuto, &inp).unwrap();
        let left = Rc::saturating(0, 0, 0, -50);
        a.request(t0, Request::Sticks(left), &inp).unwrap();
        let d = a.tick(t0, &inp);
        assert_eq!((d.mode, d.rc), (Mode::Manual, left));
        let t1 = t0 + Duration::from_secs(1);
        let mut inp1 = flying(t1);
        inp1.auto_rc = Some((Rc::saturating(0, 20, 0, 30), t1));
        let d = a.tick(t1, &inp1);
        assert_eq!(
            (d.mode, d.rc),
            (Mode::Manual, Rc::HOVER),
            "sticks released -> hover, not Auto"
        );
    }

    #[test]
    fn land_and_emergency_win() {
        let t0 = Micros::ZERO;
        let mut a = Arbiter::new(ArbiterConfig::default());
        let inp = flying(t0);
        a.request(t0, Request::ToggleAuto, &inp).unwrap();
        assert_eq!(a.request(t0, Request::Land, &inp), Ok(Some(Action::Land)));
        assert_eq!(
            a.request(t0, Request::Sticks(Rc::saturating(0, 50, 0, 0)), &inp),
            Err(Refusal::Locked)
        );
        assert_eq!(
            a.request(t0, Request::ToggleAuto, &inp),
            Err(Refusal::Locked)
        );
        let d = a.tick(t0, &inp);
        assert_eq!((d.mode, d.rc), (Mode::Landing, Rc::HOVER));
        assert_eq!(
            a.request(t0, Request::Emergency, &inp),
            Ok(Some(Action::Emergency))
        );
        assert_eq!(a.tick(t0, &inp).mode, Mode::Emergency);
    }

    #[test]
    fn battery_rules() {
        let t0 = Micros::ZERO;
        let mut a = Arbiter::new(ArbiterConfig::default());
        let mut ground = flying(t0);
        ground.airborne = false;
        ground.battery = Some(15);
        assert_eq!(
            a.request(t0, Request::Takeoff, &ground),
            Err(Refusal::BatteryLow(15))
        );
        ground.battery = None;
        assert_eq!(
            a.request(t0, Request::Takeoff, &ground),
            Err(Refusal::NoState)
        );
        let mut low = flying(t0);
        low.battery = Some(9);
        let d = a.tick(t0, &low);
        assert_eq!((d.action, d.mode), (Some(Action::Land), Mode::Landing));
        assert_eq!(d.cause, Some(LandCause::BatteryLow));
        assert_eq!(d.cause, Some(LandCause::BatteryLow));
    }

    #[test]
    fn long_link_loss_and_long_video_loss_land() {
        let t0 = Micros::ZERO;
        let mut a = Arbiter::new(ArbiterConfig::default());
        let mut inp = flying(t0);
        a.request(t0, Request::ToggleAuto, &inp).unwrap();
        // A 3 s state blackout: hover, no landing, Auto resumes after.
        for ms in (0..3000).step_by(100) {
            let d = a.tick(t0 + Duration::from_millis(1100 + ms), &inp);
            assert_eq!(d.hold, Some(HoldReason::LinkLost));
            assert_eq!(d.rc, Rc::HOVER);
            assert_eq!(d.action, None);
        }
        let t1 = t0 + Duration::from_millis(4200);
        inp.last_state = Some(t1);
        inp.last_frame = Some(t1);
        inp.auto_rc = Some((Rc::saturating(0, 20, 0, 15), t1));
        assert_eq!(a.tick(t1, &inp).mode, Mode::Auto);
        // The link stays away: hover, then land 10 s after it was declared lost.
        let lost_at = t1 + Duration::from_secs(1);
        let d = a.tick(lost_at + Duration::from_millis(9_900), &inp);
        assert_eq!((d.mode, d.action), (Mode::Hold, None));
        let d = a.tick(lost_at + Duration::from_millis(10_050), &inp);
        assert_eq!((d.mode, d.action), (Mode::Landing, Some(Action::Land)));
        assert_eq!(d.cause, Some(LandCause::LinkLost));
        assert_eq!(d.rc, Rc::HOVER);

        // Video lost in Auto with the link fine: hold, then land.
        let mut a = Arbiter::new(ArbiterConfig::default());
        let mut inp = flying(t0);
        a.request(t0, Request::ToggleAuto, &inp).unwrap();
        let mut t = t0;
        while t < t0 + Duration::from_secs(11) {
            t += Duration::from_millis(100);
            inp.last_state = Some(t);
            let d = a.tick(t, &inp);
            if d.action.is_some() {
                assert_eq!(d.cause, Some(LandCause::NoVideo));
                break;
            }
            if t > t0 + Duration::from_millis(300) {
                assert_eq!((d.rc, d.hold), (Rc::HOVER, Some(HoldReason::NoVideo)));
            }
        }
        let waited = t.saturating_duration_since(t0);
        assert!(
            (Duration::from_millis(10_200)..Duration::from_millis(10_500)).contains(&waited),
            "{waited:?}"
        );
    }

    #[test]
    fn max_flight_time_lands() {
        let t0 = Micros::ZERO;
        let mut a = Arbiter::new(ArbiterConfig {
            max_flight: Some(Duration::from_secs(60)),
            ..ArbiterConfig::default()
        });
        let mut inp = flying(t0);
        let t1 = t0 + Duration::from_secs(61);
        inp.last_state = Some(t1);
        let d = a.tick(t1, &inp);
        assert_eq!(d.action, Some(Action::Land));
        assert_eq!(d.cause, Some(LandCause::MaxFlightTime));
    }

    fn rc_strategy() -> impl Strategy<Value = Rc> {
        (-100i32..=100, -100i32..=100, -100i32..=100, -100i32..=100)
            .prop_map(|(a, b, c, d)| Rc::saturating(a, b, c, d))
    }

    proptest! {
        /// Whatever happens, a prediction older than the threshold never steers the drone.
        #[test]
        fn stale_input_always_hovers(pred_age_ms in 301u64..5000, frame_age_ms in 0u64..5000,
                                     rc in rc_strategy(), bat in 11i32..100) {
            let t0 = Micros::ZERO;
            let now = t0 + Duration::from_secs(10);
            let mut a = Arbiter::new(ArbiterConfig::default());
            let mut inp = flying(now);
            inp.battery = Some(bat);
            a.request(now, Request::ToggleAuto, &inp).unwrap();
            inp.auto_rc = Some((rc, now - Duration::from_millis(pred_age_ms)));
            inp.last_frame = Some(now - Duration::from_millis(frame_age_ms));
            let d = a.tick(now, &inp);
            prop_assert_eq!(d.rc, Rc::HOVER);
            prop_assert_eq!(d.mode, Mode::Hold);
        }

        /// A manual key always wins over Auto, whatever the prediction.
        #[test]
        fn override_always_wins(keys in rc_strategy(), auto in rc_strategy(), ms in 0u64..500) {
            let t0 = Micros::ZERO;
            let mut a = Arbiter::new(ArbiterConfig::default());
            let mut inp = flying(t0);
            a.request(t0, Request::ToggleAuto, &inp).unwrap();
            a.request(t0, Request::Sticks(keys), &inp).unwrap();
            let now = t0 + Duration::from_millis(ms);
            inp.auto_rc = Some((auto, now));
            inp.last_state = Some(now);
            inp.last_frame = Some(now);
            let d = a.tick(now, &inp);
            prop_assert_eq!(d.rc, keys);
            prop_assert_eq!(d.mode, Mode::Manual);
        }
    }
}
