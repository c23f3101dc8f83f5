//! Control, pure: [`controller`] turns a predicted heading into an `rc` yaw with constant forward
//! speed; [`arbiter`] decides, at every tick, which `rc` is actually sent (manual override, land and
//! emergency precedence, stale-input and link-loss hover, battery and flight-time landings);
//! [`flight`] is the whole flight as one state machine around both (phases, mission, emergency
//! arming, land retries), fed typed inputs on one clock by `app`, `sim-eval` and `replay`;
//! [`vocabulary`] is what the operator asks ([`Operator`]), what the flight tells ([`Note`]) and
//! how it ends ([`Ending`]), typed: the words are the UI's.

pub mod arbiter;
pub mod commit;
pub mod controller;
pub mod flight;
pub mod vocabulary;

pub use arbiter::{Action, Arbiter, ArbiterConfig, Decision, HoldReason, Inputs, Mode, Request};
pub use arbiter::{LandCause, Refusal};
pub use controller::{ControlTerms, Controller, ControllerConfig};
pub use vocabulary::{Ending, Note, Operator, Stick};
