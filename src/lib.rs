//! tello-yaw: fly a DJI/Ryze Tello with a learned vision yaw controller.
//!
//! Module map (data flows socket -> reassembly -> decode -> preprocess -> model -> controller ->
//! arbiter -> socket; lower modules never import higher ones):
//! - [`tello`]: sans-IO Tello SDK protocol: commands, replies, state lines, the session state machine.
//! - [`cli`], [`commands`]: the command line and the subcommand runners (the only users of `anyhow`).
//! - [`link`]: the tokio UDP shell around [`tello::Session`]: command, state and video sockets.
//! - [`control`]: pure controller (prediction -> rc yaw) and arbiter (who commands the drone).
//! - [`flightlog`]: the versioned JSONL flight log, written off the control loop.
//! - [`app`]: `fly` wiring: tasks, threads, the control loop, the TUI shell, the shutdown order.
//! - [`replay`]: recorded streams through the flight's decode -> preprocess -> model path.
//! - [`sim`]: the simulated Tello (pure drone model + UDP server + video stream).
//! - [`pano`]: equirect (360°) -> planar views: geometry, anti-aliased resampling, test scenes (pure, imports
//!   nothing of the project).
//! - [`dataset`]: 360° dataset manifest, image/video frame sources, the streaming view/label generator
//!   with augmentation, the `views` extractor and the view benchmark (imports only [`pano`]).
//! - [`ui`]: terminal UI as pure code: view-model, renderer, keymap (no I/O, no other project modules).
//! - [`video`]: H.264 video: datagram reassembly, libx264 test encoder, FFmpeg decoder and scaler, decode worker, recording.
//! - [`closedloop`]: worlds meet the drone: world video source, `sim-eval` flights, recordings and plots
//!   (the one module importing both control and sim).
//! - [`world`]: procedural worlds (pure): floor plans, textures, recovery paths, equirect and front-camera renderers.
//! - [`model`]: the yaw CNN: ONNX contract + sidecar, frame preprocessing, tract runtime with
//!   load-time rewrites, TrailNet ONNX writer, `model check` / `predict` / `bench`.
//! - [`train`] (feature `train`): the trainer (own layers and backward over `gemm`): variants, ops, recipes, checkpoints,
//!   ONNX export with sidecar, synthetic dataset writer (imports [`dataset`], [`model`], [`eval`]).
//! - [`eval`]: test-split metrics of exported models (paper Table II, confusion matrix, scatter
//!   PNG, per-scenario breakdown) through the flight runtime (imports [`dataset`], [`model`]).
pub mod app;
pub mod cli;
pub mod closedloop;
pub mod commands;
pub mod control;
pub mod dataset;
pub mod eval;
pub mod exit;
pub mod flightlog;
pub mod kernels;
pub mod link;
pub mod model;
pub mod numeric;
pub mod pano;
pub mod plot;
pub mod replay;
pub mod settings;
pub mod sim;
pub mod tello;
pub mod time;
#[cfg(feature = "train")]
pub mod train;
pub mod ui;
pub mod video;
pub mod viewset;
pub mod world;
