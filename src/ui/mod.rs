//! Terminal UI, as pure code: a plain-data view-model, a renderer and a keymap.
//!
//! - [`view`]: [`View`] and its parts, built by the app from its own state.
//! - [`mod@render`]: [`render::render`] draws a [`View`] into a ratatui frame; a pure function.
//! - [`keymap`]: [`map_key`] turns crossterm key events into [`Action`]s; [`KEYMAP`]
//!   documents the bindings (help line, help overlay, README).
//!
//! Nothing in this module does I/O, reads clocks or imports other project
//! modules: the app converts into these types, owns the terminal and timers,
//! and decides what actions mean (e.g. the double-press emergency window and
//! the manual stick hold time).

pub mod keymap;
pub mod render;
pub mod view;

pub use keymap::{keymap_markdown, map_key, Action, Stick, KEYMAP};
pub use render::render;
pub use view::{
    FlightPhase, LinkView, LogLevel, LogLine, Mode, Picture, Prediction, Telemetry, VideoStats,
    View,
};
