//! tello-yaw: fly a DJI/Ryze Tello with a learned vision yaw controller.
//!
//! Module map (lower modules never import higher ones):
//! - [`model`]: the yaw CNN: ONNX contract + sidecar, frame preprocessing, tract runtime with
//!   load-time rewrites, TrailNet ONNX writer, `model check` / `predict` / `bench`.
//! - [`tello`]: sans-IO Tello SDK protocol: commands, replies, state lines, the session state machine.
pub mod model;
pub mod tello;
