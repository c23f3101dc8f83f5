//! tello-yaw: fly a DJI/Ryze Tello with a learned vision yaw controller.
//!
//! Module map (lower modules never import higher ones):
//! - [`tello`]: sans-IO Tello SDK protocol: commands, replies, state lines, the session state machine.
//! - [`ui`]: terminal UI as pure code: view-model, renderer, keymap (no I/O, no other project modules).
pub mod tello;
pub mod ui;
