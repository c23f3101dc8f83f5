//! The flight's vocabulary: what can happen to it ([`Input`]) and what it can ask for
//! ([`Output`]). Both serialise, so the flight log can hold them and `replay` can feed them back.

use serde::{Deserialize, Serialize};

use crate::control::{
    Action, ControlTerms, Ending, HoldReason, Mode, Note, Operator, Refusal, Request,
};
use crate::tello::Rc;

/// What happened. Times are microseconds since the flight started, on the feeder's clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Input {
    /// Time passed (the wake-up the flight asked for with [`super::Flight::next_wake_us`]).
    Tick,
    /// A decoded frame; `arrival_us` is its last datagram's arrival.
    Frame {
        /// Decoder sequence number.
        seq: u64,
        /// Arrival of its last datagram.
        arrival_us: u64,
    },
    /// The network's prediction for a frame.
    Prediction {
        /// The frame's sequence number.
        seq: u64,
        /// Arrival of the frame's last datagram.
        arrival_us: u64,
        /// Normalised output.
        y: f32,
        /// Heading, degrees (positive = to the right).
        degrees: f32,
        /// The probability mass behind the heading (softmax heads); none for regression.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        confidence: Option<f32>,
    },
    /// A state line from the drone.
    State {
        /// When it arrived.
        at_us: u64,
        /// Yaw, degrees (clockwise positive); logs before it have none.
        #[serde(default)]
        yaw: Option<i32>,
        /// Time-of-flight height, cm.
        tof: Option<i32>,
        /// Barometric height, cm.
        h: Option<i32>,
        /// Battery, percent.
        bat: Option<i32>,
        /// Forward and rightward speed, dm/s (the state line's `vgx`, `vgy`; the simulator's
        /// are in the drone's own frame); logs before them have none.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        vgx: Option<i32>,
        /// See `vgx`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        vgy: Option<i32>,
    },
    /// A request from the operator (the UI maps keys to these).
    Operator {
        /// What is asked.
        op: Operator,
    },
    /// A command asked for with [`Output::Send`] finished.
    Done {
        /// Which.
        action: Action,
        /// Its error, if it failed.
        error: Option<String>,
    },
    /// A reconnect asked for with [`Output::Reconnect`] finished.
    Reconnected {
        /// Its error, if it failed.
        error: Option<String>,
    },
}

/// What to do. Carried out in order, at once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Output {
    /// Send this `rc` (the arbiter's decision for this tick).
    Rc {
        /// The four channels.
        rc: Rc,
        /// The arbiter's mode.
        mode: Mode,
        /// Why it hovers.
        hold: Option<HoldReason>,
        /// Controller terms, when this rc comes from the controller.
        terms: Option<ControlTerms>,
        /// The frame this rc answers, if it was sent for a new prediction.
        frame_seq: Option<u64>,
        /// That frame's last datagram -> this decision, µs.
        latency_us: Option<u64>,
        /// A one-off action decided with it.
        action: Option<Action>,
    },
    /// Send the command for this action; answer with [`Input::Done`].
    Send {
        /// Which.
        action: Action,
    },
    /// Send `command` and `streamon` to bring a lost link back; answer with
    /// [`Input::Reconnected`].
    Reconnect,
    /// Something to tell the operator and the flight log.
    Note {
        /// What.
        note: Note,
    },
    /// An operator request and whether it was refused (flight log only).
    Request {
        /// The request.
        request: Request,
        /// Why it was refused.
        refused: Option<Refusal>,
    },
    /// The flight is over: the caller shuts down (hover, land if airborne, stream off).
    End {
        /// How ([`Ending::is_failure`]: a drone or link failure, exit 3).
        ending: Ending,
    },
}
