//! tello-yaw: fly a DJI/Ryze Tello with a learned vision yaw controller.
//!
//! Module map (lower modules never import higher ones):
//! - [`tello`]: sans-IO Tello SDK protocol: commands, replies, state lines, the session state machine.
//! - [`video`]: H.264 video: datagram reassembly, libx264 test encoder, FFmpeg decoder and scaler, decode worker, recording.
pub mod tello;
pub mod video;
