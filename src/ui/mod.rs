//! Terminal UI, as pure code: a plain-data view-model, a renderer and a keymap.
//!
//! - [`view`]: [`View`] and its parts, built by the app from its own state.
//! - [`mod@render`]: [`render::render`] draws a [`View`] into a ratatui frame; a pure function.
//! - [`keymap`]: [`map_key`] turns crossterm key events into [`Action`]s, and those into the
//!   flight's operator requests; [`KEYMAP`] documents the bindings (help line, help overlay,
//!   README).
//! - [`words`]: the words of the flight's typed notes and endings.
//!
//! Nothing in this module does I/O or reads clocks, and it imports only the flight's vocabulary
//! (`control`): the app converts into these types, owns the terminal and timers, and the flight
//! decides what requests mean (e.g. the double-press emergency window).

pub mod keymap;
pub mod render;
pub mod view;
pub mod words;

pub use keymap::{keymap_markdown, map_key, Action, Stick, KEYMAP};
pub use render::render;
pub use view::{
    FlightPhase, LinkView, LogLevel, LogLine, Mode, Picture, Prediction, Telemetry, VideoStats,
    View,
};
