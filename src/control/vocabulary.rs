//! What the operator asks of a flight ([`Operator`]), what the flight tells ([`Note`]) and how it
//! ends ([`Ending`]): typed, with their parameters and no words. The UI maps keys to operator
//! requests and writes the words (`ui::words`); the flight log stores these values.

use serde::{Deserialize, Serialize};

use super::arbiter::{LandCause, Refusal};
use super::{Action, HoldReason, Request};
use crate::tello::Rc;

/// A manual stick direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Stick {
    /// All sticks to zero.
    Hover,
    /// Pitch forward (rc b > 0).
    Forward,
    /// Pitch back (rc b < 0).
    Back,
    /// Roll left (rc a < 0).
    Left,
    /// Roll right (rc a > 0).
    Right,
    /// Climb (rc c > 0).
    Up,
    /// Descend (rc c < 0).
    Down,
    /// Yaw counter-clockwise (rc d < 0).
    YawLeft,
    /// Yaw clockwise (rc d > 0).
    YawRight,
}

impl Stick {
    /// The rc `[a, b, c, d]` for this stick alone at `speed` percent (clamped to 100).
    pub fn rc(self, speed: u8) -> [i8; 4] {
        let s = i8::try_from(speed.min(100)).unwrap_or(100);
        match self {
            Stick::Hover => [0, 0, 0, 0],
            Stick::Forward => [0, s, 0, 0],
            Stick::Back => [0, -s, 0, 0],
            Stick::Left => [-s, 0, 0, 0],
            Stick::Right => [s, 0, 0, 0],
            Stick::Up => [0, 0, s, 0],
            Stick::Down => [0, 0, -s, 0],
            Stick::YawLeft => [0, 0, 0, -s],
            Stick::YawRight => [0, 0, 0, s],
        }
    }

    /// This stick alone at `speed` percent, as an `rc`.
    pub fn to_rc(self, speed: u8) -> Rc {
        let v = self.rc(speed);
        Rc::saturating(v[0].into(), v[1].into(), v[2].into(), v[3].into())
    }
}

/// What the operator asks of the flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Operator {
    /// Take off.
    Takeoff,
    /// Land.
    Land,
    /// The emergency key: the first press arms, a second within
    /// [`super::flight::EMERGENCY_WINDOW`] cuts the motors.
    Emergency,
    /// Switch between Manual and Auto.
    ToggleAuto,
    /// A manual stick (also leaves Auto).
    Manual(Stick),
    /// Faster: the manual speed, or Auto's forward speed while in Auto.
    SpeedUp,
    /// Slower.
    SpeedDown,
    /// End the flight (the caller lands first when airborne).
    Quit,
}

/// Something the flight tells the operator and the flight log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "note", rename_all = "snake_case")]
pub enum Note {
    /// The flight phase changed.
    Phase {
        /// Before.
        from: super::flight::Phase,
        /// After.
        to: super::flight::Phase,
    },
    /// `emergency` is being sent: the motors stop.
    MotorsCut,
    /// `takeoff` failed.
    TakeoffFailed {
        /// The command's error.
        error: String,
    },
    /// `land` failed.
    LandFailed {
        /// The command's error.
        error: String,
    },
    /// `land` is sent again: the drone still reports flying.
    LandAgain {
        /// This attempt's number.
        attempt: u32,
    },
    /// The emergency key was pressed once: a second press cuts the motors.
    EmergencyArmed,
    /// A stick key took control from the network.
    Override,
    /// An operator request was refused.
    Refused {
        /// The request.
        request: Request,
        /// Why.
        why: Refusal,
    },
    /// The drone's height says it is in the air (a takeoff whose reply is missing).
    ReportsAirborne,
    /// The drone's height says it is on the ground while the flight thought it flew.
    ReportsGrounded,
    /// The headless mission's takeoff failed and is tried again.
    TakeoffRetry,
    /// A reconnect attempt finished.
    Reconnected {
        /// Its error, if it failed.
        error: Option<String>,
    },
    /// The arbiter started an action of its own (a safety landing).
    SafetyAction {
        /// The action.
        action: Action,
        /// Why.
        cause: Option<LandCause>,
    },
    /// No state from the drone: hovering.
    LinkLost,
    /// State from the drone again.
    LinkBack,
    /// Auto engaged: the network steers yaw.
    AutoOn,
    /// Auto resumed after a hold.
    AutoResumed,
    /// Auto holds (hovers), and why.
    Hold {
        /// Why, when the arbiter says.
        why: Option<HoldReason>,
    },
    /// Auto off: the operator flies.
    AutoOff,
    /// The arbiter's mode is Landing.
    Landing,
    /// The arbiter's mode is Emergency.
    Emergency,
}

/// How a flight ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "ending", rename_all = "snake_case")]
pub enum Ending {
    /// The operator quit.
    Quit,
    /// The headless mission flew its time and landed.
    MissionComplete,
    /// The headless mission's takeoff was refused.
    TakeoffRefused {
        /// Why.
        why: Refusal,
    },
    /// The headless mission's takeoff failed this many times.
    TakeoffFailed {
        /// Attempts.
        attempts: u32,
    },
    /// The drone came down during the mission on its own.
    DroneDown,
    /// The arbiter landed the drone.
    SafetyLanding {
        /// Why.
        cause: LandCause,
    },
    /// The drone never answered `command` (the closed-loop stack's setup).
    NoAnswer {
        /// `command` sent this many times.
        attempts: u32,
    },
}

impl Ending {
    /// A drone or link failure (the caller exits 3), rather than an ending as planned: a
    /// refused or failed takeoff, a drone that came down by itself, a landing for a lost link
    /// (battery, flight time and video landings are successes).
    pub fn is_failure(self) -> bool {
        match self {
            Ending::Quit | Ending::MissionComplete => false,
            Ending::TakeoffRefused { .. }
            | Ending::TakeoffFailed { .. }
            | Ending::DroneDown
            | Ending::NoAnswer { .. } => true,
            Ending::SafetyLanding { cause } => cause == LandCause::LinkLost,
        }
    }
}
