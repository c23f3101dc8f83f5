//! Command-line interface (clap derive): raw flags only. Turning them into validated settings
//! happens in the subcommand runners, which return typed errors for bad values.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// The commit this binary was built from (`git rev-parse`, or `unknown` outside a checkout).
pub const BUILD_COMMIT: &str = env!("TELLO_YAW_COMMIT");

/// `--version`: crate version, build commit and the sha256 of the built-in model.
pub fn version_line() -> &'static str {
    static LINE: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    LINE.get_or_init(|| {
        format!(
            "{} (commit {BUILD_COMMIT}, built-in model sha256 {})",
            env!("CARGO_PKG_VERSION"),
            crate::model::contract::sha256_hex(crate::model::contract::BUILT_IN_ONNX)
        )
    })
}

/// Fly a DJI/Ryze Tello with a learned vision yaw controller.
///
/// Safety: a real flight needs a clear space and a person ready to press `l` (land) or `!!`
/// (emergency). Tests and the demo only ever talk to the simulator on 127.0.0.1.
#[derive(Debug, Parser)]
#[command(name = "tello-yaw", version = version_line(), about, long_about = None, propagate_version = true)]
pub struct Cli {
    /// Log filter for diagnostics (e.g. `info`, `tello_yaw=debug`); also RUST_LOG.
    #[arg(long, global = true, default_value = "info")]
    pub log: String,
    /// Diagnostics file while the terminal UI runs (default ./tello-yaw.log).
    #[arg(long, global = true)]
    pub log_file: Option<PathBuf>,
    /// Settings file for `fly` and `demo` (default ./tello-yaw.toml, then
    /// tello-yaw/tello-yaw.toml in the user's config directory). Keys are the long option
    /// names: gain, deadband, max-yaw, speed, rc-hz, drone, model, record. The command line
    /// and TELLO_YAW_* variables override it.
    #[arg(long, global = true, value_name = "PATH")]
    pub config: Option<PathBuf>,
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
    /// Fly: camera -> CNN -> yaw with constant forward speed, with a terminal UI (or headless
    /// with a scripted mission).
    Fly(FlyArgs),
    /// The simulated drone and `fly` in one command: the whole loop, no drone needed.
    Demo(DemoArgs),
    /// Extract planar views (PNG + labels.csv) from equirectangular 360° images or videos, at
    /// explicit yaws or sampled as the training generator does.
    Views(ViewsArgs),
    /// Benchmark: planar views per second from a 5760x2880 equirect frame, one core.
    BenchViews(BenchViewsArgs),
    /// Write a test H.264 stream shaped like the drone's (960x720 Main, GOP 30, SPS+PPS before
    /// every IDR) from the moving test scene, for `sim --video`, `replay` and benchmarks.
    MakeStream(MakeStreamArgs),
    /// Run a recorded stream (.h264 with or without timing sidecar, or .mp4 etc.) through the
    /// flight's decode -> preprocess -> model path, headless; or, given a flight log (.jsonl),
    /// re-run the controller on its predictions and check it makes the same decisions.
    Replay(ReplayArgs),
    /// Model files: validate and print the contract.
    #[command(subcommand)]
    Model(ModelCmd),
    /// Run the model on image files (any size; preprocessed as in flight).
    Predict(PredictArgs),
    /// The paper's inference benchmark (Table III protocol: 1001 passes, first is warm-up).
    Bench(BenchArgs),
    /// Procedural worlds: recordings for the dataset, renders, benchmarks.
    #[command(subcommand)]
    World(WorldCmd),
    /// Complete flights in generated worlds, headless, faster than real time.
    SimEval(SimEvalArgs),
    /// Train a network (a preset, an Arch file or a paper variant) on view sets or a 360° dataset
    /// and export it as ONNX + sidecar
    /// (needs the `train` feature, on by default).
    Train(TrainArgs),
    /// Evaluate models on a dataset's test split (paper metrics, confusion matrix, scatter plot,
    /// Table II for several models).
    Eval(EvalArgs),
    /// Draw plots from files other commands wrote: training curves of a run, success rates of
    /// sim-eval reports.
    #[command(subcommand)]
    Plot(PlotCmd),
    /// Print a shell completion script: `tello-yaw completions bash > ~/.local/share/bash-completion/completions/tello-yaw`.
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
    /// Print the man page (roff): `tello-yaw manpage > tello-yaw.1; man ./tello-yaw.1`.
    Manpage,
    /// Print the effective flight settings (`fly` with no flags) and where each came from:
    /// default, settings file, or TELLO_YAW_* environment variable.
    Config {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// `tello-yaw plot ...`.
#[derive(Debug, Subcommand)]
pub enum PlotCmd {
    /// Training and validation loss by epoch, from a run directory of `train` (its
    /// `summary.json`, or `checkpoint.json` while it runs) or one of those files.
    Curves {
        /// The run directory or its summary.json / checkpoint.json.
        run: PathBuf,
        /// The PNG to write (default: RUN/curves.png).
        #[arg(long, short)]
        out: Option<PathBuf>,
    },
    /// Success rate with its 95 % interval per report, from `sim-eval --json` outputs (one bar
    /// per file, labelled family (condition), policy).
    Success {
        /// sim-eval JSON reports.
        #[arg(required = true)]
        reports: Vec<PathBuf>,
        /// The PNG to write.
        #[arg(long, short)]
        out: PathBuf,
        /// The plot's title.
        #[arg(long, default_value = "sim-eval: success per family")]
        title: String,
    },
}

/// `tello-yaw world ...`.
#[derive(Debug, Subcommand)]
pub enum WorldCmd {
    /// Equirect PNG frames along a world's recovery path (drone and manual sources) + manifest.json.
    Record {
        /// World seed.
        #[arg(long)]
        seed: u64,
        /// World family: tunnel, rooms, hall, maze (the original generator) or mixed.
        #[arg(long, default_value = "maze")]
        family: crate::world::Family,
        /// World condition: nominal, dark, glare, soot, texture-poor, fog or mixed (default: the
        /// family's own; nominal for tunnel, rooms and hall).
        #[arg(long)]
        condition: Option<crate::world::Condition>,
        /// `paper`: equirect frames + manifest.json for the 360° pipeline (the paper's view
        /// geometry); `flight`: a view set of 101x101 pictures at the flight camera's geometry
        /// (poses across the corridor and yawed off the route, visible-target labels) in
        /// `OUT/views-FAMILY-SEED/`, for `train` and `eval`. Default: `paper` for the maze,
        /// `flight` for the other families.
        #[arg(long)]
        geometry: Option<String>,
        /// `--geometry flight`: the architecture (preset name or Arch JSON file) whose input
        /// geometry the pictures are made at (`tello-yaw model presets`); default: the default
        /// model's.
        #[arg(long)]
        arch: Option<String>,
        /// `--geometry flight`: poses per 25 cm station along the route.
        #[arg(long, default_value_t = 2)]
        per_station: usize,
        /// `--geometry flight`: largest yaw away from the route, degrees (0-180; half the poses
        /// get a yaw uniform in ±DEG, the other half ±15°). Beyond ±90° the pictures show
        /// recoveries from facing a wall or the way back.
        #[arg(long, value_name = "DEG", default_value_t = 45.0)]
        max_yaw_off: f32,
        /// `--geometry flight`: how far along the route the labels' visible target may lie
        /// (25-1000 cm). A near target stays inside the picture through turns.
        #[arg(long, value_name = "CM", default_value_t = crate::viewset::TARGET_RANGE_CM)]
        target_range: f32,
        /// `--geometry flight` with an architecture that stacks pictures: how the drone is taken
        /// to have reached each pose (`free`: forward at 15-35 cm/s, turning at a random rate;
        /// `route`: half of them as `free`, half following the route, facing along it, at the
        /// pose's offset across it).
        #[arg(long, value_enum, default_value_t = crate::viewset::Earlier::Free)]
        earlier: crate::viewset::Earlier,
        /// Dataset directory (manifest.json is created or updated).
        #[arg(long)]
        out: PathBuf,
        /// Frames of the drone recording (the manual one gets half).
        #[arg(long, default_value_t = 60)]
        frames: usize,
        /// Equirect width (height = width / 2).
        #[arg(long, default_value_t = 1024)]
        width: usize,
        /// Split (train/val/test); default derived from the seed.
        #[arg(long)]
        split: Option<String>,
        /// Write a map of the world with its recovery path to this PNG.
        #[arg(long, value_name = "PNG")]
        preview: Option<PathBuf>,
        /// Centre each frame on the direction to the path point this many cm ahead (what a
        /// pure-pursuit controller follows) instead of the path's own heading (default).
        #[arg(long, value_name = "CM")]
        lookahead: Option<f32>,
        /// Largest sideways offset of the drone recording from the path, cm (uniform in ±CM,
        /// shrunk to keep 30 cm from walls; the manual recording gets at least ±15). Large
        /// offsets with `--lookahead` teach recovery towards the path.
        #[arg(long, value_name = "CM", default_value_t = 8.0)]
        lateral: f32,
    },
    /// One picture of a world: `equirect`, `front` (960x720 camera) or `map`, at the start or at
    /// `--at` cm along the recovery path.
    Render {
        /// World seed.
        #[arg(long)]
        seed: u64,
        /// World family: tunnel, rooms, hall, maze (the original generator) or mixed.
        #[arg(long, default_value = "maze")]
        family: crate::world::Family,
        /// World condition: nominal, dark, glare, soot, texture-poor, fog or mixed (default: the
        /// family's own; nominal for tunnel, rooms and hall).
        #[arg(long)]
        condition: Option<crate::world::Condition>,
        /// What to render: the 360° view, the front camera, or the floor plan.
        #[arg(long, value_enum, default_value_t = RenderKind::Equirect)]
        kind: RenderKind,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Arc length along the recovery path, cm.
        #[arg(long, default_value_t = 0.0)]
        at: f32,
        /// Width (equirect: height = width / 2; front: height = 3/4 width).
        #[arg(long)]
        width: Option<usize>,
    },
    /// Render and encode throughput on one core.
    Bench {
        /// World seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Frames per measurement.
        #[arg(long, default_value_t = 120)]
        frames: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// `tello-yaw sim-eval`.
#[derive(Debug, Clone, Args)]
pub struct SimEvalArgs {
    /// Number of worlds (seeds S, S+1, ...).
    #[arg(long, default_value_t = 20)]
    pub worlds: usize,
    /// First world seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Flights per world (random starts on the recovery path).
    #[arg(long, default_value_t = 1)]
    pub starts: usize,
    /// Who steers: the network, straight ahead, the oracle (the visible target), or random.
    #[arg(long, value_enum, default_value_t = PolicyKind::Oracle)]
    pub policy: PolicyKind,
    /// Constant forward stick (cm/s in the simulator), 1..=100.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(i8).range(1..=100))]
    pub speed: i8,
    /// The model (policy `model`).
    #[command(flatten)]
    pub model: ModelArg,
    /// Camera horizontal FOV, degrees.
    #[arg(long, default_value_t = 70.0)]
    pub hfov: f32,
    /// Controller gain, rc units per degree of heading error (as `fly --gain`).
    #[arg(long, default_value_t = 1.0)]
    pub gain: f32,
    /// Slow down in turns (as `fly --slow-turns`).
    #[arg(long, value_name = "DEG")]
    pub slow_turns: Option<f32>,
    /// Print JSON (with per-flight rows).
    #[arg(long)]
    pub json: bool,
    /// Write a top-down trajectory plot per world into DIR.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// World family: tunnel, rooms, hall, maze (the original generator) or mixed.
    #[arg(long, default_value = "maze")]
    pub family: crate::world::Family,
    /// World condition: nominal, dark, glare, soot, texture-poor, fog or mixed (default: the
    /// family's own; nominal for tunnel, rooms and hall).
    #[arg(long)]
    pub condition: Option<crate::world::Condition>,
    /// Camera latency from the picture to the command, ms (a real Tello: ~120).
    #[arg(long, value_name = "MS", default_value_t = 120.0)]
    pub latency: f64,
    /// Sideways drift, cm/s, in a random direction per flight (a real Tello: a few cm/s).
    #[arg(long, value_name = "CM_PER_S", default_value_t = 3.0)]
    pub drift: f32,
    /// Flights in parallel (results do not depend on it).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// After a collision, put the drone back on the route and fly on (reports the distance
    /// between collisions; success still needs a flight without one).
    #[arg(long)]
    pub continue_after_bump: bool,
    /// Write the policy's inputs, labelled with the oracle's target, as a view set into DIR
    /// (DAgger: `train --data` reads it beside the recordings).
    #[arg(long, value_name = "DIR")]
    pub collect: Option<PathBuf>,
    /// Keep a confident turn's side through one-frame flips (see `fly --commit-turns`).
    #[arg(long)]
    pub commit_turns: bool,
    /// While unsure, steer toward the way last seen (see `fly --heading-memory`).
    #[arg(long)]
    pub heading_memory: bool,
    /// Turn to the edge where the way was last seen once it lies beyond it (see `fly
    /// --way-memory`).
    #[arg(long)]
    pub way_memory: bool,
    /// Confidence gate (see `fly --gate`).
    #[arg(long, value_name = "P")]
    pub gate: Option<f32>,
    /// A diagnosis with `--policy model`: what flies while the oracle's target lies beyond
    /// the picture's edge (`network`: the flight as it is; `straight`: straight on, the network
    /// only inside the picture; `oracle`: the truth there instead of the network's answer).
    #[arg(long, value_enum, value_name = "WHO", default_value_t = BeyondEdgeKind::Network)]
    pub beyond_edge: BeyondEdgeKind,
    /// With `--policy model`: run the network on each picture and on it mirrored left to right,
    /// and steer by the average of the two (twice the inference; docs/EXPERIMENTS.md E34).
    #[arg(long)]
    pub mirror_average: bool,
    /// DAgger's β with `--policy model`: the share of control steps the network flies, the
    /// oracle the others (every picture is labelled by the oracle either way).
    #[arg(long, value_name = "BETA", default_value_t = 1.0)]
    pub network_share: f64,
    /// How far along the route the oracle's visible target may lie, cm (25-1000): what the
    /// oracle policies steer by and what `--collect` labels with. Default: with a model, the
    /// range its training labels used (its sidecar's `label_target_range_cm`; 150 for
    /// sidecars without it), else the default of `world record --target-range`.
    #[arg(long, value_name = "CM")]
    pub target_range: Option<f32>,
    /// The flight stack: `in-process` (the flight state machine and command session against the
    /// simulated drone in virtual time, fast) or `full` (the simulator over UDP with H.264 video of
    /// the world, decoded and cropped as in flight, in real time: what a real flight sees; one
    /// flight per world, from the world's start).
    #[arg(long, value_enum, default_value_t = StackKind::InProcess)]
    pub stack: StackKind,
    /// Faults the simulated drone injects, as `sim --faults` (docs/SAFETY.md): lost commands,
    /// replies and state lines, blackouts, reboots; `video_loss` drops whole frames here.
    #[arg(long, value_name = "SPEC", default_value = "")]
    pub faults: String,
}

/// `tello-yaw train`.
#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    /// Dataset directory with manifest.json (docs/DATASET.md), or view sets (`world record
    /// --geometry flight`, `sim-eval --collect`); repeat for several view-set directories.
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// The paper's variant: tanh, relu, relu-dropout0.2/0.3/0.5, relu-bn, leaky0.01/0.05/0.1;
    /// append -class3 for the 3-class head. Not with --arch. With neither: the default model's
    /// architecture on view sets, leaky0.05 on a 360° dataset.
    #[arg(long, conflicts_with = "arch")]
    pub variant: Option<String>,
    /// The network: a preset name (`tello-yaw model presets`) or an Arch JSON file. Not with
    /// --variant.
    #[arg(long)]
    pub arch: Option<String>,
    /// Recipe: paper (SGD 5e-3 x0.95, batch 3, 100 epochs) or fast (Adam 1e-3, batch 16, early stop).
    #[arg(long, default_value = "fast")]
    pub recipe: String,
    /// First seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of runs with seeds seed, seed+1, ... (each in OUT/seed-N).
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Override the recipe's epochs.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Override the recipe's batch size.
    #[arg(long)]
    pub batch: Option<usize>,
    /// Override the recipe's learning rate.
    #[arg(long)]
    pub lr: Option<f32>,
    /// Learning-rate schedule: the recipe's factor per epoch, or half a cosine to 0 over the
    /// call's epochs, step by step.
    #[arg(long, value_enum, default_value_t = LrSchedule::Exponential)]
    pub schedule: LrSchedule,
    /// Weigh the loss of each picture whose target lies beyond the picture's edge (|bearing|
    /// above half the view's FOV) this many times (class3 and bins heads; docs/EXPERIMENTS.md
    /// E33).
    #[arg(long, value_name = "W", default_value_t = 1.0)]
    pub beyond_edge_weight: f32,
    /// Output directory.
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// Continue from OUT/checkpoint.json.
    #[arg(long)]
    pub resume: bool,
    /// Micro-batch threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Views per frame (front, and as many back views for drone sources).
    #[arg(long)]
    pub views_per_frame: Option<usize>,
    /// Keep every N-th video frame.
    #[arg(long)]
    pub frame_step: Option<u64>,
    /// Back-view label mapping: rotate, mirror or paper.
    #[arg(long, default_value = "rotate")]
    pub back_mapping: String,
    /// β of the 3-class split, degrees.
    #[arg(long, default_value_t = 15.0)]
    pub beta: f64,
    /// Horizontal FOV of the training views, degrees (the paper's 90; 55.3 is what the
    /// Tello's centre square spans in flight). Written to the sidecar's `view_fov_deg`.
    #[arg(long)]
    pub fov: Option<f64>,
}

/// `tello-yaw eval`.
#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// Models (ONNX with sidecar); several give a Table II.
    #[arg(long = "model", required = true)]
    pub models: Vec<PathBuf>,
    /// Dataset directory with manifest.json.
    #[arg(long)]
    pub data: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Write scatter plots (PNG) here.
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// β of the 3-class split, degrees.
    #[arg(long, default_value_t = 15.0)]
    pub beta: f64,
    /// Views per test frame.
    #[arg(long)]
    pub views_per_frame: Option<usize>,
    /// Also evaluate manual test sources (the paper's test set is drone-only).
    #[arg(long)]
    pub include_manual: bool,
    /// Run the network on each picture and on it mirrored left to right, and score the average
    /// of the two (as `sim-eval --mirror-average`).
    #[arg(long)]
    pub mirror_average: bool,
}

/// `tello-yaw model ...`.
#[derive(Debug, Subcommand)]
pub enum ModelCmd {
    /// Validate a model (ONNX + sidecar) and print its contract and where it came from.
    Check {
        /// The ONNX file (`built-in` for the model compiled into the binary). Default: the
        /// model `fly` would use (see `--model`).
        path: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// List the network presets (`train --arch NAME`): input geometry, layers, head.
    Presets {
        /// Print JSON (each preset's whole `Arch` description).
        #[arg(long)]
        json: bool,
    },
}

/// `tello-yaw predict`.
#[derive(Debug, Clone, Args)]
pub struct PredictArgs {
    /// Images (PNG or JPEG).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// The model.
    #[command(flatten)]
    pub model: ModelArg,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `tello-yaw views`.
#[derive(Debug, Clone, Args)]
pub struct ViewsArgs {
    /// Equirectangular (2:1) JPEG/PNG images or videos.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output directory (PNG files + labels.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// A yaw in degrees from the image centre, + = right (the paper's θ = 90 + yaw). Repeatable.
    #[arg(long = "yaw", allow_hyphen_values = true)]
    pub yaws: Vec<f64>,
    /// Also sample this many views per frame as the generator does (θ ~ U[30°, 150°]).
    #[arg(long)]
    pub sample: Option<usize>,
    /// With --sample: as many back views θ ~ U[210°, 330°] relabelled with --back-mapping.
    #[arg(long)]
    pub back: bool,
    /// Back-view relabelling: rotate (t = θ - 180°), mirror (t = 360° - θ, view flipped), paper.
    #[arg(long, default_value = "rotate")]
    pub back_mapping: String,
    /// Pitch, degrees, + = up.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub pitch: f64,
    /// Horizontal field of view, degrees.
    #[arg(long, default_value_t = 90.0)]
    pub fov: f64,
    /// Square output size, px.
    #[arg(long, default_value_t = 600)]
    pub size: usize,
    /// Area-resize each view to this size afterwards (e.g. 101).
    #[arg(long)]
    pub resize: Option<usize>,
    /// Keep every N-th video frame.
    #[arg(long, default_value_t = 10)]
    pub frame_step: u64,
    /// Stop after this many frames per input.
    #[arg(long)]
    pub max_frames: Option<u64>,
    /// Seed for --sample.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print a JSON summary.
    #[arg(long)]
    pub json: bool,
}

/// `tello-yaw bench-views` (prints a JSON report).
#[derive(Debug, Clone, Args)]
pub struct BenchViewsArgs {}

/// `tello-yaw make-stream`.
#[derive(Debug, Clone, Args)]
pub struct MakeStreamArgs {
    /// Output `.h264` file.
    pub out: PathBuf,
    /// Frames.
    #[arg(long, default_value_t = 300)]
    pub frames: u64,
    /// x264 preset (`veryfast` gives CABAC like the drone's encoder; `ultrafast` is what the
    /// simulator uses live).
    #[arg(long, default_value = "veryfast")]
    pub preset: String,
    /// Bitrate, kbit/s (a real Tello: about 2500).
    #[arg(long, default_value_t = 2500)]
    pub bitrate: u32,
    /// Print nothing.
    #[arg(long)]
    pub quiet: bool,
}

/// `tello-yaw replay`.
#[derive(Debug, Clone, Args)]
pub struct ReplayArgs {
    /// A recording (raw H.264 with its `.jsonl` timing sidecar beside it, or a video file), or a
    /// flight log to re-run; told apart by their contents, not their names.
    pub file: PathBuf,
    /// The model.
    #[command(flatten)]
    pub model: ModelArg,
    /// Decode only, no model.
    #[arg(long)]
    pub no_model: bool,
    /// Pace at the recorded timing (sidecar), or 30 fps without one.
    #[arg(long)]
    pub realtime: bool,
    /// Write one JSON row per frame to this file.
    #[arg(long, value_name = "FILE")]
    pub rows: Option<PathBuf>,
    /// Skip H.264's deblocking filter and scale with fast bilinear (lower latency, slightly
    /// different pictures; as `fly --fast-decode`).
    #[arg(long)]
    pub fast_decode: bool,
    /// Conversion to the model input (default: `area`, or `fast-bilinear` with
    /// `--fast-decode`); `sws-area` is swscale's area filter, for comparison.
    #[arg(long, value_enum)]
    pub scaler: Option<crate::video::decode::ScaleAlgorithm>,
    /// Decoders in parallel, one GOP each (every IDR starts an independent GOP), each the
    /// flight's one-thread low-delay decoder; default: one per core (up to 4). `--realtime`
    /// always uses one.
    #[arg(long)]
    pub decode_threads: Option<usize>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `tello-yaw bench`.
#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// The model.
    #[command(flatten)]
    pub model: ModelArg,
    /// Forward passes (the first is a warm-up).
    #[arg(long, default_value_t = 1001)]
    pub runs: usize,
    /// Stream for the end-to-end figure (default: 90 generated drone-shaped frames).
    #[arg(long)]
    pub stream: Option<PathBuf>,
    /// Measure training instead: samples/s of full steps (forward, MSE, backward, Adam) on
    /// synthetic input, the figure `scripts/bench-train-pytorch.py` prints for PyTorch.
    #[arg(long)]
    pub train: bool,
    /// With --train: cores the step may use (micro-batch threads, each matrix product on its
    /// own thread). Default: all cores.
    #[arg(long, requires = "train", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub threads: Option<u16>,
    /// With --train: samples per step.
    #[arg(long, requires = "train", default_value_t = 16, value_parser = clap::value_parser!(u16).range(1..=4096))]
    pub batch: u16,
    /// With --train: timed steps (after two warm-up steps).
    #[arg(long, requires = "train", default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..))]
    pub steps: u32,
    /// With --train: the paper's variant (default leaky0.05). Not with --arch.
    #[arg(long, requires = "train", conflicts_with = "arch")]
    pub variant: Option<String>,
    /// With --train: the network, a preset name or an Arch JSON file.
    #[arg(long, requires = "train")]
    pub arch: Option<String>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Flight settings shared by `fly` and `demo`.
#[derive(Debug, Clone, Args)]
pub struct FlightArgs {
    /// The model.
    #[command(flatten)]
    pub model: ModelArg,
    /// Keep a confident turn's side through one-frame flips until the heading error comes
    /// back near zero or the confidence drops (binned heads).
    #[arg(long)]
    pub commit_turns: bool,
    /// Remember the world direction of the way on (by the drone's yaw) from confident
    /// predictions that see it in the picture, and steer toward it while the network is
    /// unsure (confidence below 0.6, binned heads; forgotten after 5 s).
    #[arg(long)]
    pub heading_memory: bool,
    /// Remember the point where the way on was last seen inside the picture (by the drone's
    /// yaw and the speeds of its state line), and while it lies beyond the picture's edge turn
    /// to that edge, whatever the network says.
    #[arg(long)]
    pub way_memory: bool,
    /// Below this confidence (0..1; binned heads), stop forward motion and turn toward the
    /// likelier side until it returns.
    #[arg(long, value_name = "P")]
    pub gate: Option<f32>,
    /// Constant forward stick in Auto (0..=100).
    #[arg(long, env = "TELLO_YAW_SPEED", default_value_t = 20)]
    pub speed: i8,
    /// Slow down in turns: the forward speed falls linearly with the heading error, to 0 (a
    /// turn in place) at DEG degrees (default: constant forward speed).
    #[arg(long, value_name = "DEG")]
    pub slow_turns: Option<f32>,
    /// Proportional gain, rc units per degree of heading error.
    #[arg(long, env = "TELLO_YAW_GAIN", default_value_t = 1.0)]
    pub gain: f32,
    /// Heading errors below this many degrees count as 0.
    #[arg(long, env = "TELLO_YAW_DEADBAND", default_value_t = 3.0)]
    pub deadband: f32,
    /// Largest |rc yaw|.
    #[arg(long, env = "TELLO_YAW_MAX_YAW", default_value_t = 60)]
    pub max_yaw: i8,
    /// Skip H.264's deblocking filter and scale with fast bilinear: lower latency, pictures that
    /// differ slightly from the reference decoder's (see docs/PERFORMANCE.md).
    #[arg(long)]
    pub fast_decode: bool,
    /// Fixed rc rate, Hz (in Auto every new prediction is also sent at once).
    #[arg(long, env = "TELLO_YAW_RC_HZ", default_value_t = 30.0)]
    pub rc_hz: f64,
    /// Land after this many seconds in the air.
    #[arg(long)]
    pub max_flight: Option<f64>,
    /// Write the flight log (JSONL) to `DIR/flight-TIME.jsonl` (and the raw video as `.h264`).
    #[arg(long, value_name = "DIR", env = "TELLO_YAW_RECORD")]
    pub record: Option<PathBuf>,
    /// No terminal UI: connect, take off, Auto for SECS, land, print a JSON summary.
    #[arg(long)]
    pub headless: bool,
    /// Seconds of Auto in the headless mission.
    #[arg(long, value_name = "SECS", default_value_t = 10.0)]
    pub auto_for: f64,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `tello-yaw fly`.
#[derive(Debug, Clone, Args)]
pub struct FlyArgs {
    /// Drone addresses.
    #[command(flatten)]
    pub drone: DroneArgs,
    /// Flight settings.
    #[command(flatten)]
    pub flight: FlightArgs,
}

/// `tello-yaw demo`.
#[derive(Debug, Clone, Args)]
pub struct DemoArgs {
    /// Flight settings.
    #[command(flatten)]
    pub flight: FlightArgs,
    /// Video for the simulated camera: `world` (the world's rendered front camera), `test`
    /// (moving test scene) or a recording to loop.
    #[arg(long, default_value = "world")]
    pub video: String,
    /// Seed of the built-in world the simulated drone flies in (walls stop it).
    #[arg(long, default_value_t = 1)]
    pub world: u64,
    /// World family: tunnel, rooms, hall, maze (the original generator) or mixed.
    #[arg(long, default_value = "maze")]
    pub family: crate::world::Family,
    /// World condition: nominal, dark, glare, soot, texture-poor, fog or mixed (default: the
    /// family's own; nominal for tunnel, rooms and hall).
    #[arg(long)]
    pub condition: Option<crate::world::Condition>,
    /// Faults the built-in simulator injects (as `sim --faults`, docs/SAFETY.md).
    #[arg(long, value_name = "SPEC", default_value = "")]
    pub faults: String,
}

/// Where the drone is and which local ports to use.
#[derive(Debug, Clone, Args)]
pub struct DroneArgs {
    /// The drone's command address. Use `127.0.0.1:PORT` for the simulator.
    #[arg(long, env = "TELLO_YAW_DRONE", default_value = "192.168.10.1:8889")]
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
    /// Battery drain in flight, % per second (0.12: about 12 minutes; 0 for long soaks).
    #[arg(long, default_value_t = 0.12)]
    pub drain: f32,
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
    /// Video after `streamon`: `test` (moving test scene), `none`, or a recording to loop
    /// (`.h264` with or without timing sidecar, or any file FFmpeg reads).
    #[arg(long, default_value = "test")]
    pub video: String,
    /// Fly in the procedural world of this seed: start pose, walls, rendered front camera as video.
    #[arg(long, value_name = "SEED")]
    pub world: Option<u64>,
    /// World family: tunnel, rooms, hall, maze (the original generator) or mixed.
    #[arg(long, default_value = "maze")]
    pub family: crate::world::Family,
    /// World condition: nominal, dark, glare, soot, texture-poor, fog or mixed (default: the
    /// family's own; nominal for tunnel, rooms and hall).
    #[arg(long)]
    pub condition: Option<crate::world::Condition>,
    /// Faults to inject, e.g. `loss=20%,state-blackout=10s+3s,video-stall=20s+2s` (times from
    /// the first `takeoff`; every key in docs/SAFETY.md).
    #[arg(long, value_name = "SPEC", default_value = "")]
    pub faults: String,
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
    /// ONNX model (with a JSON sidecar of the same stem), or `built-in`. Default:
    /// $TELLO_YAW_MODEL, else ./models/yaw.onnx, else the model built into this binary.
    #[arg(long, env = "TELLO_YAW_MODEL")]
    pub model: Option<PathBuf>,
}

/// `world render --kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RenderKind {
    /// Equirectangular 360° view.
    Equirect,
    /// The front camera (the Tello's 70° horizontal FOV).
    Front,
    /// The floor plan with the recovery path.
    Map,
}

/// `train --schedule`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LrSchedule {
    /// The recipe's factor per epoch (fast: x0.97, paper: x0.95).
    Exponential,
    /// Half a cosine from the learning rate to 0 over the epochs of this call; a call that
    /// continues a run to more epochs (a DAgger round) starts a new cycle.
    Cosine,
}

/// `sim-eval --policy`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyKind {
    /// The network (`--model`).
    Model,
    /// Heading 90 (straight ahead) on every frame.
    Straight,
    /// The visible target, as the training labels.
    Oracle,
    /// Uniform 30..150 on every frame.
    Random,
    /// The oracle while the target lies inside the picture (the default model's field of
    /// view), straight on beyond its edge: what one picture shows, without memory.
    OracleInView,
    /// The oracle inside the picture, the picture's edge on the target's side beyond it.
    OracleEdge,
}

/// `sim-eval --beyond-edge`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BeyondEdgeKind {
    /// The network, as in flight.
    Network,
    /// Straight on.
    Straight,
    /// The oracle's heading.
    Oracle,
    /// The oracle's heading where the picture taken a second before showed the target (what
    /// a network given that picture too could know), the network's otherwise.
    PastView,
}

/// `sim-eval --stack`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StackKind {
    /// The flight state machine and command session against the simulated drone, virtual time.
    InProcess,
    /// UDP, H.264 and the whole `fly` path against the simulator, real time.
    Full,
}
