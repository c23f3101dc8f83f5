//! tello-yaw: fly a DJI/Ryze Tello with a learned vision yaw controller.
//!
//! Module map (data flows socket -> reassembly -> decode -> preprocess -> model -> controller ->
//! arbiter -> socket; lower modules never import higher ones):
//! - [`tello`]: sans-IO Tello SDK protocol: commands, replies, state lines, the session state machine.
//! - [`cli`], [`commands`]: the command line and the subcommand runners (the only users of `anyhow`).
//! - [`link`]: the tokio UDP shell around [`tello::Session`]: command, state and video sockets.
//! - [`sim`]: the simulated Tello (pure drone model + UDP server + video thread).
//! - [`pano`]: equirect (360°) -> planar views: geometry, anti-aliased resampling, test scenes (pure, imports
//!   nothing of the project).
//! - [`dataset`]: 360° dataset manifest, image/video frame sources, the streaming view/label generator
//!   with augmentation, the `views` extractor and the view benchmark (imports only [`pano`]).
//! - [`ui`]: terminal UI as pure code: view-model, renderer, keymap (no I/O, no other project modules).
pub mod cli;
pub mod commands;
pub mod dataset;
pub mod link;
pub mod pano;
pub mod sim;
pub mod tello;
pub mod ui;
