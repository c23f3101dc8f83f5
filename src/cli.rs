//! Command-line interface (clap derive): raw flags only. Turning them into validated settings
//! happens in the subcommand runners, which return typed errors for bad values.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// Fly a DJI/Ryze Tello with a learned vision yaw controller.
///
/// Safety: a real flight needs a clear space and a person ready to press `l` (land) or `!!`
/// (emergency). Tests and the demo only ever talk to the simulator on 127.0.0.1.
#[derive(Debug, Parser)]
#[command(name = "tello-yaw", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    /// Log filter for diagnostics (e.g. `info`, `tello_yaw=debug`); also RUST_LOG.
    #[arg(long, global = true, default_value = "info")]
    pub log: String,
    /// The subcommand.
    #[command(subcommand)]
    pub command: Cmd,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Cmd {
    /// Run the simulated Tello on UDP (for tests, demos and other SDK clients).
    Sim(SimArgs),
    /// Connect to a drone (or the simulator), enter SDK mode, print battery, SDK version and a
    /// state line, and exit. Sends no motion command.
    Info(InfoArgs),
}

/// Where the drone is and which local ports to use.
#[derive(Debug, Clone, Args)]
pub struct DroneArgs {
    /// The drone's command address. Use `127.0.0.1:PORT` for the simulator.
    #[arg(long, default_value = "192.168.10.1:8889")]
    pub drone: SocketAddr,
    /// Local command socket. A real drone keeps replying to the first endpoint it saw, so this
    /// is a fixed port by default.
    #[arg(long, default_value = "0.0.0.0:8889")]
    pub local: SocketAddr,
    /// Local state socket (the drone sends to port 8890; another port is requested with `port`).
    #[arg(long, default_value = "0.0.0.0:8890")]
    pub state_bind: SocketAddr,
    /// Local video socket (the drone sends to port 11111; another port is requested with `port`).
    #[arg(long, default_value = "0.0.0.0:11111")]
    pub video_bind: SocketAddr,
}

/// `tello-yaw sim`.
#[derive(Debug, Clone, Args)]
pub struct SimArgs {
    /// Command address to listen on (loopback by default).
    #[arg(long, default_value = "127.0.0.1:8889")]
    pub bind: SocketAddr,
    /// Send the EDU (mission pad) state format and answer `sdk?` with 30.
    #[arg(long)]
    pub edu: bool,
    /// Battery at start, %.
    #[arg(long, default_value_t = 87.0)]
    pub battery: f32,
    /// Seconds from `takeoff` to its `ok`.
    #[arg(long, default_value_t = 4.0)]
    pub takeoff_secs: f32,
    /// Seconds from `land` to its `ok`.
    #[arg(long, default_value_t = 3.0)]
    pub land_secs: f32,
    /// Probability that `emergency` is answered.
    #[arg(long, default_value_t = 0.5)]
    pub emergency_reply: f64,
    /// Seed for the simulator's random choices.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `tello-yaw info`.
#[derive(Debug, Clone, Args)]
pub struct InfoArgs {
    /// Drone addresses.
    #[command(flatten)]
    pub drone: DroneArgs,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Used by subcommands that take a path to a model.
#[derive(Debug, Clone, Args)]
pub struct ModelArg {
    /// ONNX model (with a JSON sidecar of the same stem).
    #[arg(long, default_value = "models/yaw.onnx")]
    pub model: PathBuf,
}
