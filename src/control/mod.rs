//! Control, pure: [`controller`] turns a predicted heading into an `rc` yaw with constant forward
//! speed; [`arbiter`] decides, at every tick, which `rc` is actually sent (manual override, land and
//! emergency precedence, stale-input and link-loss hover, battery and flight-time landings).

pub mod arbiter;
pub mod controller;

pub use arbiter::{Action, Arbiter, ArbiterConfig, Decision, HoldReason, Inputs, Mode, Request};
pub use controller::{ControlTerms, Controller, ControllerConfig};
