//! The Tello SDK, sans IO: typed commands ([`command`]), replies ([`response`]), the state line
//! ([`state`]) and the command session state machine ([`session`]). Nothing here touches a socket
//! or a clock; time comes in as arguments. The UDP shell is [`crate::link`]; the simulated drone
//! ([`crate::sim`]) uses the same parsers from the other side.

pub mod command;
pub mod response;
pub mod session;
pub mod state;

pub use command::{Command, Rc, Stick};
pub use response::Reply;
pub use session::{Event, Session, SessionConfig};
pub use state::State;

/// The drone's address on its own Wi-Fi (default; never used by tests).
pub const DEFAULT_DRONE_IP: &str = "192.168.10.1";
/// The drone's command port.
pub const COMMAND_PORT: u16 = 8889;
/// Where the drone sends state lines.
pub const STATE_PORT: u16 = 8890;
/// Where the drone sends video.
pub const VIDEO_PORT: u16 = 11111;
