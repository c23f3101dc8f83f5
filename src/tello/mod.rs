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

/// Horizontal field of view of the Tello's 960x720 camera, the one camera constant of the
/// project (world renderer, view sets, crops, contracts, UI). DJI says "82.6°" without saying
/// which; read as the diagonal of the 4:3 picture it gives 2·atan(0.8·tan(41.3°)) = 70.0°
/// horizontal (vertical 55.3°).
pub const CAMERA_HFOV_DEG: f64 = 70.0;
/// The camera's frame aspect, height / width (960x720).
pub const CAMERA_ASPECT: f64 = 0.75;

/// The drone's address on its own Wi-Fi (default; never used by tests).
pub const DEFAULT_DRONE_IP: &str = "192.168.10.1";
/// The drone's command port.
pub const COMMAND_PORT: u16 = 8889;
/// Where the drone sends state lines.
pub const STATE_PORT: u16 = 8890;
/// Where the drone sends video.
pub const VIDEO_PORT: u16 = 11111;
