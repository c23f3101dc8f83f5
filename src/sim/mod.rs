//! A simulated Tello: [`drone`] is the pure model (replies, quirks, kinematics, battery),
//! [`server`] the UDP shell that makes it reachable like a real drone, and [`video`] the thread
//! that streams H.264 after `streamon`. Tests use it in-process; `tello-yaw sim` runs it alone.

pub mod drone;
pub mod faults;
pub mod server;
pub mod video;

pub use drone::{Collider, FaultCounts, Phase, Pose, SimConfig, SimDrone, SimSnapshot};
pub use faults::FaultSpec;
pub use server::SimServer;
