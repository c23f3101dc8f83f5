//! The one integration-test binary. Everything here talks to the simulator on 127.0.0.1 only.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod cli;
mod faults;
mod flight;
mod link_sim;
mod replay;
mod video_loopback;
mod world_sim;
