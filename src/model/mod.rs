//! The model runtime: the CNN that turns one 101x101 front view into a yaw command.
//!
//! - [`contract`]: what a model file promises (ONNX + JSON sidecar), and its validation.
//! - [`preprocess`]: camera frame -> 1x3x101x101 NCHW tensor in [-1, 1] (pure).
//! - [`onnx`]: writes a TrailNet ONNX file from plain weights (`tract_onnx::pb`), the seeded
//!   untrained model, its golden pair, and a pure-Rust reference forward pass.
//! - [`arch_onnx`]: the same for any [`arch::Arch`]: its ONNX file, seeded initial weights and
//!   a reference forward pass.
//! - [`runtime`]: loads the ONNX file in tract and runs it (the model API); [`rewrites`]: the
//!   load-time graph rewrites that make it fast; [`ops`]: the custom tract ops they insert. These
//!   three are the only files that use tract's engine.
//! - [`history`]: the pictures of the last seconds, for a model that stacks several (pure).
//! - [`commands`]: what the CLI calls (`model check`, `predict`, `bench`); serialisable reports.
//!
//! Nothing here panics on any input: every failure is a [`ModelError`].

pub mod arch;
pub mod arch_onnx;
pub mod commands;
pub mod contract;
mod error;
pub mod history;
pub mod onnx;
pub mod ops;
pub mod preprocess;
pub mod rewrites;
pub mod runtime;

pub use contract::{LoadedContract, ModelContract};
pub use error::ModelError;
pub use preprocess::{Crop, InputTensor};
pub use runtime::{Prediction, RuntimeMode, YawModel};

/// Side of the square network input, in pixels.
pub const INPUT_SIDE: usize = 101;
/// Number of input channels (RGB).
pub const INPUT_CHANNELS: usize = 3;
/// Number of f32 values in one input tensor (1x3x101x101).
pub const INPUT_LEN: usize = INPUT_CHANNELS * INPUT_SIDE * INPUT_SIDE;
/// The input shape every model of this project takes.
pub const INPUT_SHAPE: [usize; 4] = [1, INPUT_CHANNELS, INPUT_SIDE, INPUT_SIDE];
/// The output shape: one regression value.
pub const OUTPUT_SHAPE: [usize; 2] = [1, 1];
