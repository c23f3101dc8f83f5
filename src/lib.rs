//! tello-yaw: fly a DJI/Ryze Tello with a learned vision yaw controller.
//!
//! Module map (lower modules never import higher ones):
//! - [`tello`]: sans-IO Tello SDK protocol: commands, replies, state lines, the session state machine.
pub mod tello;
