//! `sim-eval`: complete flights in generated worlds, headless and faster than real time, in
//! virtual time and with no sockets: [`SimDrone`] is stepped at `hz` (with the world's collider
//! and a slow sideways drift), and the flight is `fly`'s own: the same
//! [`crate::control::flight::Flight`] state machine (takeoff, Auto, the arbiter's stale-input,
//! link-loss and no-video holds and landings) talking to the drone through the same command
//! session ([`super::stack`]), so `--faults` (lost commands and replies, state blackouts,
//! reboots, video loss and stalls) reach it as over UDP. The front camera's centre square is
//! rendered straight at 101x101 (what the flight pipeline's crop + area resize gives) and the
//! policy's heading reaches the flight `latency_ms` later as a frame and its prediction. Flights
//! start at random points of the world's recovery path, yawed up to ±20° off it, each with its
//! own seed, spread over threads.
//!
//! Policies: `model` (the network, preprocessed as in flight), `oracle` (`90 - bearing` of the
//! visible target, the same target the training labels use, clipped to the label range),
//! `straight` (90), `random` (uniform 30..150 each frame). `collect` keeps the policy's inputs
//! labelled with the oracle's target (DAgger).

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::stack::Stack;
use crate::control::flight::{FlightConfig, Input, Mission};
use crate::control::{ArbiterConfig, ControllerConfig};
use crate::model::arch::InputGeometry;
use crate::model::history::PictureHistory;
use crate::model::preprocess::stack_to_values;
use crate::model::{ModelError, YawModel};
use crate::sim::{FaultSpec, Phase, Pose, SimConfig, SimDrone};
use crate::viewset::{ViewRecord, ViewSet, TARGET_RADIUS_CM, TARGET_RANGE_CM};
use crate::world::{render, wrap_deg, Condition, Family, World, WorldError};

/// Who steers.
#[derive(Debug, Clone, PartialEq)]
pub enum Policy {
    /// The network at this path.
    Model(std::path::PathBuf),
    /// Always 90° (straight on).
    Straight,
    /// The recovery path's true heading.
    Oracle,
    /// Uniform 30..150° every frame.
    Random,
    /// The oracle limited to what the picture shows: its heading while the target lies inside
    /// the picture, straight on while it lies beyond the edge (a ceiling for a policy that
    /// sees one picture and has no cue to the side of a way out of view).
    OracleInView,
    /// The oracle clipped at the picture's edge: its heading inside the picture, the edge on
    /// the target's side beyond it (a policy that always knows the side, never how far).
    OracleEdge,
}

impl Policy {
    /// The policy's name.
    pub fn name(&self) -> &'static str {
        match self {
            Policy::Model(_) => "model",
            Policy::Straight => "straight",
            Policy::Oracle => "oracle",
            Policy::Random => "random",
            Policy::OracleInView => "oracle-in-view",
            Policy::OracleEdge => "oracle-edge",
        }
    }
}

/// One flight's steering, behind the policy `sim-eval` flies: the stepping loop asks it for a
/// heading per camera frame and knows nothing of which policy it is.
pub trait Steer {
    /// Whether it looks at the picture (the renderer runs only then, or when collecting).
    fn needs_picture(&self) -> bool {
        false
    }
    /// The heading for this frame (degrees, 90 = straight on) and its confidence, given the
    /// oracle's heading (`None`: no visible target) and the picture at the model's geometry.
    fn heading(
        &mut self,
        oracle: Option<f32>,
        picture: Option<&[u8]>,
    ) -> Result<(f32, Option<f32>), EvalError>;
}

/// The recovery path's true heading (straight on when no target is visible).
struct OracleSteer;

impl Steer for OracleSteer {
    fn heading(
        &mut self,
        oracle: Option<f32>,
        _: Option<&[u8]>,
    ) -> Result<(f32, Option<f32>), EvalError> {
        Ok((oracle.unwrap_or(90.0), None))
    }
}

/// What [`Policy::OracleInView`] (`clip_side` false) or [`Policy::OracleEdge`] (true) flies
/// for the oracle's heading `oracle` (90 = straight on) with a picture `half_fov_deg` to each
/// side.
pub fn limited_oracle(oracle: f32, half_fov_deg: f32, clip_side: bool) -> f32 {
    let b = 90.0 - oracle;
    if b.abs() <= half_fov_deg {
        oracle
    } else if clip_side {
        90.0 - half_fov_deg.copysign(b)
    } else {
        90.0
    }
}

/// The oracle limited to the picture (see [`limited_oracle`]).
struct LimitedOracleSteer {
    half_fov_deg: f32,
    clip_side: bool,
}

impl Steer for LimitedOracleSteer {
    fn heading(
        &mut self,
        oracle: Option<f32>,
        _: Option<&[u8]>,
    ) -> Result<(f32, Option<f32>), EvalError> {
        let o = oracle.map_or(90.0, |o| {
            limited_oracle(o, self.half_fov_deg, self.clip_side)
        });
        Ok((o, None))
    }
}

/// What a model policy flies while the oracle's target lies beyond the picture's edge
/// (`sim-eval --beyond-edge`, a diagnosis: which of the network's answers cost the flights).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BeyondEdge {
    /// The network, as everywhere (the flight).
    #[default]
    Network,
    /// Straight on: the network only while the target is inside the picture.
    Straight,
    /// The oracle: the network's answers beyond the edge replaced by the truth.
    Oracle,
    /// The oracle where the target (the one beyond the edge now) lay inside the picture taken
    /// [`PAST_VIEW_S`] before, in line of sight; the network elsewhere: the ceiling of what a
    /// network given that earlier picture as well could learn.
    PastView,
}

/// How long before the current picture the earlier one of [`BeyondEdge::PastView`] was taken.
pub const PAST_VIEW_S: f64 = 1.0;

/// `inner` while the oracle's target lies inside the picture (or none is visible), `beyond`
/// while it lies beyond the edge.
struct BeyondEdgeSteer<'a> {
    inner: Box<dyn Steer + 'a>,
    beyond: BeyondEdge,
    half_fov_deg: f32,
}

impl Steer for BeyondEdgeSteer<'_> {
    fn needs_picture(&self) -> bool {
        self.inner.needs_picture()
    }
    fn heading(
        &mut self,
        oracle: Option<f32>,
        picture: Option<&[u8]>,
    ) -> Result<(f32, Option<f32>), EvalError> {
        let answer = self.inner.heading(oracle, picture)?;
        Ok(match oracle {
            Some(o) if (90.0 - o).abs() > self.half_fov_deg => match self.beyond {
                BeyondEdge::Network | BeyondEdge::PastView => answer,
                BeyondEdge::Straight => (90.0, answer.1),
                BeyondEdge::Oracle => (o, answer.1),
            },
            _ => answer,
        })
    }
}

/// Always straight on.
struct StraightSteer;

impl Steer for StraightSteer {
    fn heading(
        &mut self,
        _: Option<f32>,
        _: Option<&[u8]>,
    ) -> Result<(f32, Option<f32>), EvalError> {
        Ok((90.0, None))
    }
}

/// Uniform 30..150° every frame, from the flight's own random stream.
struct RandomSteer(ChaCha8Rng);

impl Steer for RandomSteer {
    fn heading(
        &mut self,
        _: Option<f32>,
        _: Option<&[u8]>,
    ) -> Result<(f32, Option<f32>), EvalError> {
        Ok((self.0.gen_range(30.0..150.0), None))
    }
}

/// The network on the rendered picture.
struct ModelSteer<'a> {
    model: &'a mut YawModel,
    norm: crate::model::contract::Normalisation,
    geometry: InputGeometry,
}

impl Steer for ModelSteer<'_> {
    fn needs_picture(&self) -> bool {
        true
    }
    fn heading(
        &mut self,
        _: Option<f32>,
        picture: Option<&[u8]>,
    ) -> Result<(f32, Option<f32>), EvalError> {
        let Some(rgb) = picture else {
            return Ok((90.0, None));
        };
        let x = stack_to_values(rgb, &self.geometry, self.norm)?;
        let p = self.model.predict(&x)?;
        Ok((p.degrees as f32, p.confidence.map(|c| c as f32)))
    }
}

/// The steering of `policy` for one flight (`model`: the worker's loaded network, for
/// [`Policy::Model`]; `rng`: the flight's random stream, for [`Policy::Random`]).
fn steer_for<'a>(
    policy: &Policy,
    model: &'a mut Option<YawModel>,
    rng: ChaCha8Rng,
    half_fov_deg: f32,
    beyond: BeyondEdge,
) -> Box<dyn Steer + 'a> {
    match (policy, model.as_mut()) {
        (Policy::Oracle, _) => Box::new(OracleSteer),
        (p @ (Policy::OracleInView | Policy::OracleEdge), _) => Box::new(LimitedOracleSteer {
            half_fov_deg,
            clip_side: *p == Policy::OracleEdge,
        }),
        (Policy::Random, _) => Box::new(RandomSteer(rng)),
        (Policy::Model(_), Some(m)) => {
            let c = m.contract();
            let (norm, geometry) = (c.contract.input.normalisation, c.arch.input);
            let inner = Box::new(ModelSteer {
                model: m,
                norm,
                geometry,
            });
            if matches!(beyond, BeyondEdge::Network | BeyondEdge::PastView) {
                return inner;
            }
            Box::new(BeyondEdgeSteer {
                inner,
                beyond,
                half_fov_deg,
            })
        }
        (Policy::Straight | Policy::Model(_), _) => Box::new(StraightSteer),
    }
}

/// Settings of [`run`].
#[derive(Debug, Clone)]
pub struct EvalConfig {
    /// Worlds to fly in (seeds `seed`, `seed + 1`, ...).
    pub worlds: usize,
    /// First world seed (also seeds the starts).
    pub seed: u64,
    /// Flights per world.
    pub starts: usize,
    /// The policy.
    pub policy: Policy,
    /// Controller (its `forward` is the speed).
    pub controller: ControllerConfig,
    /// Simulation and camera rate, Hz.
    pub hz: f64,
    /// Camera horizontal FOV, degrees.
    pub hfov_deg: f32,
    /// Turn commitment and confidence gating of the predictions.
    pub steering: crate::control::flight::Steering,
    /// DAgger's β: the share of control steps the network flies (the oracle the others),
    /// 1 = the network alone. Only with a model policy.
    pub network_share: f64,
    /// The pictures' geometry when no model names one (oracle and other policies collecting
    /// views with `--collect`).
    pub geometry: InputGeometry,
    /// Oracle look-ahead along the path, cm.
    pub lookahead_cm: f32,
    /// How far along the route the oracle's visible target may lie, cm (its policies and the
    /// labels of collected views).
    pub target_range_cm: f32,
    /// Drone radius for collisions, cm.
    pub radius_cm: f32,
    /// Keep trajectories (for plots).
    pub keep_trajectories: bool,
    /// World family.
    pub family: Family,
    /// World condition (`None`: the family's default).
    pub condition: Option<Condition>,
    /// Camera latency from the picture to the command, ms (a real Tello's is ~120).
    pub latency_ms: f64,
    /// Sideways drift, cm/s, in a random direction per flight.
    pub drift_cm_s: f32,
    /// Worker threads (flights run in parallel; results do not depend on it).
    pub threads: usize,
    /// Save every `collect_every`-th policy input with the oracle's label (DAgger), when set.
    pub collect: Option<std::path::PathBuf>,
    /// See `collect`.
    pub collect_every: usize,
    /// After a collision, put the drone back on the route (30 cm past the nearest point, facing
    /// along it) and fly on until the exit or the time limit; counts bumps.
    pub continue_after_bump: bool,
    /// Arbiter thresholds (as `fly`'s).
    pub arbiter: ArbiterConfig,
    /// Faults the simulated drone injects (`--faults`, the simulator's grammar).
    pub faults: FaultSpec,
    /// What a model policy flies while the target lies beyond the picture's edge.
    pub beyond_edge: BeyondEdge,
    /// A model policy averages each prediction with the mirrored picture's
    /// ([`YawModel::set_mirror_average`]).
    pub mirror_average: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            worlds: 20,
            seed: 1,
            starts: 1,
            policy: Policy::Oracle,
            controller: ControllerConfig {
                forward: 30,
                ..ControllerConfig::default()
            },
            hz: 30.0,
            hfov_deg: crate::world::TELLO_HFOV_DEG,
            geometry: InputGeometry::centre_square(101),
            network_share: 1.0,
            steering: Default::default(),
            lookahead_cm: 100.0,
            target_range_cm: TARGET_RANGE_CM,
            radius_cm: super::DRONE_RADIUS_CM,
            keep_trajectories: false,
            family: Family::Maze,
            condition: None,
            latency_ms: 120.0,
            drift_cm_s: 3.0,
            threads: 2,
            collect: None,
            collect_every: 10,
            continue_after_bump: false,
            arbiter: ArbiterConfig::default(),
            faults: FaultSpec::default(),
            beyond_edge: BeyondEdge::Network,
            mirror_average: false,
        }
    }
}

/// Errors of [`run`].
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A world could not be generated.
    #[error(transparent)]
    World(#[from] WorldError),
    /// The model failed to load or run.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Unusable settings.
    #[error("{0}")]
    Bad(String),
    /// The collected views could not be written.
    #[error(transparent)]
    Record(#[from] super::record::RecordError),
}

/// How a flight ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Reached an exit without touching a wall.
    Exit,
    /// Hit a wall.
    Collision,
    /// Still inside at the time limit.
    Timeout,
    /// The arbiter landed it (battery, flight time).
    Landed,
}

/// One flight.
#[derive(Debug, Clone, Serialize)]
pub struct FlightRow {
    /// World seed.
    pub world: u64,
    /// Start: arc length along the world's path, cm.
    pub start_s_cm: f32,
    /// Recovery path length from the start, cm.
    pub path_cm: f32,
    /// How it ended.
    pub outcome: Outcome,
    /// Where a collision happened: `doorway`, `pillar`, `bend`, `junction`, `dead-end` or
    /// `wall` (a straight stretch).
    pub crash_place: Option<&'static str>,
    /// Virtual seconds of flight (after takeoff).
    pub seconds: f64,
    /// Distance flown, cm.
    pub distance_cm: f64,
    /// Mean |policy heading - oracle heading| over the flight's frames, degrees.
    pub heading_mae_deg: f64,
    /// Mean |drone yaw - recovery path direction| over the flight, degrees.
    pub yaw_vs_path_mae_deg: f64,
    /// Mean confidence of the policy's predictions (`None`: the policy gives none).
    pub mean_confidence: Option<f64>,
    /// Share of those predictions at or above turn commitment's default threshold (0.6).
    pub confident_share: Option<f64>,
    /// Predictions turn commitment overruled (`--commit-turns`).
    pub overruled: u64,
    /// Predictions the confidence gate held the forward speed for (`--gate`).
    pub gated: u64,
    /// Predictions the heading memory steered instead of (`--heading-memory`).
    #[serde(default)]
    pub recalled: u64,
    /// Collisions (more than one only with `continue_after_bump`).
    pub bumps: usize,
    /// Distance flown before the first collision (all of it without one), cm.
    pub collision_free_cm: f64,
    /// Where each collision happened, cm (for plots).
    #[serde(skip)]
    pub bump_points: Vec<[f32; 2]>,
    /// Trajectory (x, y) cm, every 5th step, when kept.
    #[serde(skip)]
    pub trajectory: Vec<[f32; 2]>,
}

/// The whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Policy name.
    pub policy: String,
    /// World family.
    pub family: String,
    /// World condition (`default`: the family's own).
    pub condition: String,
    /// Worlds flown.
    pub worlds: usize,
    /// Flights.
    pub flights: usize,
    /// Fraction that reached the exit without a collision.
    pub success_rate: f64,
    /// 95 % Wilson interval of `success_rate`.
    pub success_ci95: [f64; 2],
    /// Flights that touched a wall.
    pub collisions: usize,
    /// First collisions by place (see [`FlightRow::crash_place`]).
    pub crash_places: std::collections::BTreeMap<String, usize>,
    /// Flights that timed out.
    pub timeouts: usize,
    /// Mean distance flown by the failed flights, cm.
    pub mean_distance_before_failure_cm: Option<f64>,
    /// Mean distance flown before the first collision over all flights (the successful ones
    /// count their whole distance), cm.
    pub mean_collision_free_distance_cm: f64,
    /// With `continue_after_bump`: distance flown per collision over all flights, cm (total
    /// distance / collisions; `None` without collisions).
    pub distance_between_collisions_cm: Option<f64>,
    /// Mean over flights of the heading MAE, degrees.
    pub heading_mae_deg: f64,
    /// Mean over flights of the yaw-vs-path MAE, degrees.
    pub yaw_vs_path_mae_deg: f64,
    /// Camera latency simulated, ms.
    pub latency_ms: f64,
    /// Drift simulated, cm/s.
    pub drift_cm_s: f32,
    /// Views written by `--collect`.
    pub collected: usize,
    /// Virtual seconds flown.
    pub virtual_seconds: f64,
    /// What the model policy flew while the target lay beyond the picture's edge.
    pub beyond_edge: BeyondEdge,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
    /// Virtual / wall-clock time.
    pub speedup: f64,
    /// Per flight.
    pub rows: Vec<FlightRow>,
}

/// The 95 % Wilson score interval of `k` successes in `n` trials.
pub fn wilson95(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (n, p, z) = (n as f64, k as f64 / n as f64, 1.96f64);
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    let lo = if k == 0 { 0.0 } else { (c - h).max(0.0) };
    let hi = if k as f64 >= n { 1.0 } else { (c + h).min(1.0) };
    [lo, hi]
}

/// The oracle's heading at (x, y, yaw): `90 - bearing` of the visible target (the same target
/// the training labels use), clipped to the label range `90 ± scale`.
pub fn oracle_heading(
    w: &World,
    x: f32,
    y: f32,
    yaw: f32,
    scale_deg: f32,
    range_cm: f32,
) -> Option<f32> {
    let b = w.target_bearing(x, y, yaw, range_cm, TARGET_RADIUS_CM)?;
    Some((90.0 - b).clamp(90.0 - scale_deg, 90.0 + scale_deg))
}

/// What kind of place a collision at (x, y) happened in.
pub fn crash_place(w: &World, x: f32, y: f32) -> &'static str {
    use crate::world::{Cell, Grid};
    let (ci, cj) = Grid::cell_of(x, y);
    let door = (w.appearance.walls.len().saturating_sub(1)) as u8;
    // Door material near the crash (the maze reuses that style for ordinary walls).
    let doorway = w.family != Family::Maze
        && (cj - 3..=cj + 3)
            .any(|j| (ci - 3..=ci + 3).any(|i| w.grid.get(i, j) == Some(Cell::Wall(door))));
    if doorway {
        return "doorway";
    }
    // A pillar or box: a small wall blob with free cells all around it.
    let blob = (cj - 2..=cj + 2).any(|j| {
        (ci - 2..=ci + 2).any(|i| {
            w.grid.get(i, j).is_some_and(Cell::is_wall)
                && [(-2i64, 0i64), (2, 0), (0, -2), (0, 2)]
                    .iter()
                    .all(|(di, dj)| w.grid.get(i + di, j + dj).is_some_and(|c| !c.is_wall()))
        })
    });
    if blob {
        return "pillar";
    }
    let Some(p) = w.path_from(x, y) else {
        return "dead-end";
    };
    // Turning of the route within 1.5 m ahead.
    let h0 = p.heading_at(0.0);
    let h1 = p.heading_at(150.0f32.min(p.length()));
    if wrap_deg(h1 - h0).abs() > 25.0 {
        return "bend";
    }
    // Open directions around: more than two ways = a junction.
    let ways = (0..16)
        .filter(|k| {
            let a = (*k as f32 * 22.5).to_radians();
            let q = [x + 150.0 * a.sin(), y + 150.0 * a.cos()];
            !w.sweep_collides([x, y], q, 5.0)
        })
        .count();
    if ways >= 9 && w.family == Family::Maze {
        return "junction";
    }
    "wall"
}

/// One flight's start.
#[derive(Debug, Clone, Copy)]
struct Start {
    world: usize,
    s0: f32,
    dyaw: f32,
    drift_dir: f32,
    seed: u64,
}

/// A drone at `pose` in `world`, at `t`.
fn place_drone(
    world: &Arc<World>,
    cfg: &EvalConfig,
    sim: &SimConfig,
    t: Instant,
    pose: Pose,
) -> SimDrone {
    let mut drone = SimDrone::new(sim.clone(), t);
    drone.set_pose(pose);
    drone.set_collider(Some(super::world_collider(world.clone(), cfg.radius_cm)));
    drone
}

/// The running figures of one flight.
#[derive(Default)]
struct Tally {
    /// Distance flown, cm.
    dist: f64,
    /// Sums of the heading error against the oracle and of the yaw error against the route,
    /// over `n` steps with a visible target.
    herr: f64,
    yerr: f64,
    n: usize,
    /// Confidence sum, predictions, those >= 0.6.
    conf_sum: f64,
    conf_n: usize,
    conf_hi: usize,
    /// Steering counts of the stacks replaced after a bump.
    overruled: u64,
    gated: u64,
    recalled: u64,
    /// Control steps under the policy (collection takes every `collect_every`-th).
    policy_steps: usize,
    bump_points: Vec<[f32; 2]>,
    first_bump_cm: Option<f64>,
    trajectory: Vec<[f32; 2]>,
}

/// A flight's fixed settings, from its start and the evaluation's configuration.
struct Setup {
    sim: SimConfig,
    start: Pose,
    path_cm: f32,
    /// Time limit in Auto: 2.5x the path at the commanded speed, plus 20 s.
    limit: Duration,
    /// Half the heading range the network's output spans, degrees.
    scale: f32,
    geometry: crate::model::arch::InputGeometry,
    flight: FlightConfig,
}

impl Setup {
    fn new(
        world: &World,
        cfg: &EvalConfig,
        model: Option<&YawModel>,
        st: Start,
        sim_seed: u64,
    ) -> Self {
        let s0 = st.s0;
        let p = world.path.point_at(s0);
        let yaw = wrap_deg(world.path.heading_at(s0) + st.dyaw);
        let path_cm = world.path.length() - s0;
        let drift = st.drift_dir.to_radians();
        let sim = SimConfig {
            takeoff_time: Duration::from_millis(500),
            seed: sim_seed,
            drift_cm_s: [cfg.drift_cm_s * drift.sin(), cfg.drift_cm_s * drift.cos()],
            faults: cfg.faults.clone(),
            ..SimConfig::default()
        };
        let speed = f64::from(cfg.controller.forward.max(5));
        let limit = Duration::from_secs_f64(2.5 * f64::from(path_cm) / speed + 20.0);
        let (scale, geometry) = match model {
            Some(m) => {
                let c = m.contract();
                let (lo, hi) = c.arch.heading_map().heading_range();
                (((hi - lo) / 2.0) as f32, c.arch.input)
            }
            None => (60.0, cfg.geometry),
        };
        // The flight's own mission: take off, Auto until well past the limit (the world ends it).
        let flight = FlightConfig {
            controller: ControllerConfig {
                heading_range_deg: scale,
                ..cfg.controller
            },
            arbiter: cfg.arbiter,
            rc_hz: cfg.hz,
            mission: Some(Mission {
                auto_for: limit + Duration::from_secs(60),
            }),
            steering: cfg.steering,
        };
        Self {
            sim,
            start: Pose {
                x: p[0],
                y: p[1],
                z: 0.0,
                yaw,
            },
            path_cm,
            limit,
            scale,
            geometry,
            flight,
        }
    }
}

/// One flight in `world` from `st`; collected views go to `collect`.
fn fly_one(
    world: &Arc<World>,
    cfg: &EvalConfig,
    model: &mut Option<YawModel>,
    st: Start,
    collect: &mut Option<ViewSet>,
) -> Result<FlightRow, EvalError> {
    let mut rng = ChaCha8Rng::seed_from_u64(st.seed);
    let setup = Setup::new(world, cfg, model.as_ref(), st, rng.gen());
    let (limit, scale) = (setup.limit, setup.scale);
    let t0 = Instant::now();
    let mut drone = place_drone(world, cfg, &setup.sim, t0, setup.start);
    let dt = Duration::from_secs_f64(1.0 / cfg.hz);
    let latency = Duration::from_secs_f64(cfg.latency_ms.max(0.0) / 1000.0);
    let half_fov = (setup.geometry.view_fov_deg / 2.0) as f32;
    let mut steer = steer_for(&cfg.policy, model, rng, half_fov, cfg.beyond_edge);
    let mut stack = Stack::new(setup.flight, t0);
    stack.flush(&mut drone, t0);
    let mut t = t0;
    let mut airborne_since = None;
    let mut auto_since: Option<Instant> = None;
    let mut tally = Tally::default();
    let mut last = [setup.start.x, setup.start.y];
    let mut step = 0u64;
    // Frames on their way from the camera to the flight: (arrival, seq, heading, confidence).
    let mut pipe: VecDeque<(Instant, u64, f32, Option<f32>)> = VecDeque::new();
    let mut seq = 0u64;
    let mut video_rng = ChaCha8Rng::seed_from_u64(st.seed ^ 0x51DE0);
    let mut mix_rng = ChaCha8Rng::seed_from_u64(st.seed ^ 0xDA66E5);
    // Poses of the last PAST_VIEW_S (with --beyond-edge past-view).
    let mut poses: VecDeque<(Instant, Pose)> = VecDeque::new();
    let mut history = PictureHistory::new(setup.geometry);
    let outcome = loop {
        t += dt;
        step += 1;
        drone.step(t);
        stack.receive(&mut drone, t);
        let snap = drone.snapshot();
        let pose = snap.pose;
        if cfg.beyond_edge == BeyondEdge::PastView {
            poses.push_back((t, pose));
        }
        tally.dist += f64::from(((pose.x - last[0]).powi(2) + (pose.y - last[1]).powi(2)).sqrt());
        last = [pose.x, pose.y];
        if cfg.keep_trajectories && step.is_multiple_of(5) {
            tally.trajectory.push(last);
        }
        if snap.collisions > 0 {
            tally.bump_points.push(last);
            tally.first_bump_cm.get_or_insert(tally.dist);
            let out_of_time = auto_since.is_some_and(|a| t.saturating_duration_since(a) > limit);
            if !cfg.continue_after_bump || out_of_time {
                break Outcome::Collision;
            }
            // Put back on the route, a little past the nearest point, and start again.
            let (s, _) = world.path.nearest(last[0], last[1]);
            let s = (s + 30.0).min(world.path.length());
            let q = world.path.point_at(s);
            let pose = Pose {
                x: q[0],
                y: q[1],
                z: 0.0,
                yaw: world.path.heading_at(s),
            };
            drone = place_drone(world, cfg, &setup.sim, t, pose);
            let st = stack.flight().status(0);
            tally.overruled += st.overruled;
            tally.gated += st.gated;
            tally.recalled += st.recalled;
            stack = Stack::new(setup.flight, t);
            stack.flush(&mut drone, t);
            pipe.clear();
            history.clear();
            airborne_since = None;
            last = q;
            continue;
        }
        if world.is_out(pose.x, pose.y) {
            break Outcome::Exit;
        }
        let flying = snap.phase == Phase::Flying;
        if flying && airborne_since.is_none() {
            airborne_since = Some(t);
        }
        let auto = stack.flight().auto_engaged();
        if auto {
            auto_since.get_or_insert(t);
        }
        if auto_since.is_some_and(|a| t.saturating_duration_since(a) > limit) {
            break Outcome::Timeout;
        }
        if !flying && (airborne_since.is_some() || stack.ending().is_some()) {
            break Outcome::Landed;
        }
        // The camera: a frame each step unless the video faults take it.
        let ft = drone.fault_time(t);
        let lost = cfg.faults.video_loss > 0.0 && video_rng.gen_bool(cfg.faults.video_loss);
        if !cfg.faults.video_stalled(ft) && !lost {
            seq += 1;
            let (heading, confidence) = if auto && flying {
                let before = t.checked_sub(Duration::from_secs_f64(PAST_VIEW_S));
                let due = |at: Instant| before.is_some_and(|b| at <= b);
                while poses.len() > 1 && due(poses[1].0) {
                    poses.pop_front();
                }
                let past = poses.front().filter(|(at, _)| due(*at)).map(|p| p.1);
                let mut frame = Frame {
                    world,
                    cfg,
                    setup: &setup,
                    tally: &mut tally,
                    past,
                    history: &mut history,
                    now_us: t.saturating_duration_since(t0).as_micros() as u64,
                };
                frame.steer(pose, steer.as_mut(), collect, &mut mix_rng)?
            } else {
                (90.0, None)
            };
            pipe.push_back((t + latency, seq, heading, confidence));
        }
        deliver(&mut pipe, &mut stack, (t0, t), scale);
        stack.tick(t);
        stack.flush(&mut drone, t);
        if t.saturating_duration_since(t0) > limit + Duration::from_secs(30) {
            break Outcome::Timeout;
        }
    };
    tally.trajectory.push(last);
    let status = stack.flight().status(0);
    tally.overruled += status.overruled;
    tally.gated += status.gated;
    tally.recalled += status.recalled;
    let secs = airborne_since.map_or(0.0, |a| t.saturating_duration_since(a).as_secs_f64());
    Ok(tally.row(world, (st.s0, setup.path_cm), outcome, secs))
}

/// One camera frame while the flight is in Auto.
struct Frame<'a> {
    world: &'a World,
    cfg: &'a EvalConfig,
    setup: &'a Setup,
    tally: &'a mut Tally,
    /// The pose [`PAST_VIEW_S`] before this frame's (for [`BeyondEdge::PastView`]).
    past: Option<Pose>,
    /// The pictures of the last seconds (a model that stacks several) and this one's time.
    history: &'a mut PictureHistory,
    now_us: u64,
}

impl Frame<'_> {
    /// The heading and confidence flown for this frame (under DAgger the oracle's instead with
    /// probability 1 - β), the picture collected and the heading errors tallied.
    fn steer(
        &mut self,
        pose: Pose,
        steer: &mut dyn Steer,
        collect: &mut Option<ViewSet>,
        mix_rng: &mut ChaCha8Rng,
    ) -> Result<(f32, Option<f32>), EvalError> {
        let (world, cfg, tally) = (self.world, self.cfg, &mut *self.tally);
        let oracle = oracle_heading(
            world,
            pose.x,
            pose.y,
            pose.yaw,
            self.setup.scale,
            cfg.target_range_cm,
        );
        let needs_picture = steer.needs_picture() || collect.is_some();
        let rgb = needs_picture
            .then(|| render::input_view(world, &super::camera(pose), &self.setup.geometry, 2))
            .and_then(|one| self.history.push(self.now_us, one));
        let (mut heading, mut confidence) = steer.heading(oracle, rgb.as_deref())?;
        if cfg.beyond_edge == BeyondEdge::PastView {
            if let (Some(o), Some(past)) = (oracle, self.past) {
                let half = (self.setup.geometry.view_fov_deg / 2.0) as f32;
                if (90.0 - o).abs() > half && seen_before(world, cfg, pose, past, half) {
                    heading = o;
                    tally.recalled += 1;
                }
            }
        }
        if let Some(c) = confidence {
            tally.conf_sum += f64::from(c);
            tally.conf_n += 1;
            tally.conf_hi += usize::from(c >= 0.6);
        }
        // DAgger's mixture: the network flies this step with probability β (its share), the
        // oracle otherwise; the heading error is the network's either way.
        let measured = heading;
        if cfg.network_share < 1.0 && !mix_rng.gen_bool(cfg.network_share.clamp(0.0, 1.0)) {
            if let Some(o) = oracle {
                heading = o;
                confidence = None;
            }
        }
        if let (Some(set), Some(rgb), Some(o)) = (collect.as_mut(), rgb.as_ref(), oracle) {
            if tally.policy_steps.is_multiple_of(cfg.collect_every.max(1)) {
                set.push(
                    ViewRecord {
                        world: world.seed,
                        x: pose.x,
                        y: pose.y,
                        yaw: pose.yaw,
                        bearing_deg: 90.0 - o,
                    },
                    rgb,
                )?;
            }
        }
        tally.policy_steps += 1;
        if let Some(o) = oracle {
            tally.herr += f64::from((measured - o).abs());
            if let Some(b) = world.oracle_bearing(pose.x, pose.y, cfg.lookahead_cm) {
                tally.yerr += f64::from(wrap_deg(pose.yaw - b).abs());
            }
            tally.n += 1;
        }
        Ok((heading, confidence))
    }
}

/// Whether the visible target of a drone at `now` lay inside the picture (`half_fov` to each
/// side) of the camera at `past`, in its line of sight.
fn seen_before(world: &World, cfg: &EvalConfig, now: Pose, past: Pose, half_fov: f32) -> bool {
    let Some(t) = world.visible_target(now.x, now.y, cfg.target_range_cm, TARGET_RADIUS_CM) else {
        return false;
    };
    let b = wrap_deg(crate::world::bearing([past.x, past.y], t) - past.yaw);
    b.abs() <= half_fov && !world.sweep_collides([past.x, past.y], t, 1.0)
}

/// Feeds the flight every frame and prediction whose arrival time (`t0`-based) has come by `t`.
fn deliver(
    pipe: &mut VecDeque<(Instant, u64, f32, Option<f32>)>,
    stack: &mut Stack,
    (t0, t): (Instant, Instant),
    scale: f32,
) {
    while let Some(&(at, seq, heading, confidence)) = pipe.front() {
        if at > t {
            break;
        }
        pipe.pop_front();
        let arrival_us = at.saturating_duration_since(t0).as_micros() as u64;
        stack.feed(t, Input::Frame { seq, arrival_us });
        stack.feed(
            t,
            Input::Prediction {
                seq,
                arrival_us,
                y: (heading - 90.0) / scale,
                degrees: heading,
                confidence,
            },
        );
    }
}

impl Tally {
    /// The flight's row: from `s0_cm` along a route of `path_cm` cm to `outcome`, airborne for
    /// `seconds`.
    fn row(
        self,
        world: &World,
        (s0_cm, path_cm): (f32, f32),
        outcome: Outcome,
        seconds: f64,
    ) -> FlightRow {
        let share = |k: f64| (self.conf_n > 0).then(|| k / self.conf_n as f64);
        let per_step = |sum: f64| if self.n > 0 { sum / self.n as f64 } else { 0.0 };
        FlightRow {
            world: world.seed,
            start_s_cm: s0_cm,
            path_cm,
            outcome,
            crash_place: self
                .bump_points
                .first()
                .map(|b| crash_place(world, b[0], b[1])),
            mean_confidence: share(self.conf_sum),
            confident_share: share(self.conf_hi as f64),
            overruled: self.overruled,
            gated: self.gated,
            recalled: self.recalled,
            bumps: self.bump_points.len(),
            collision_free_cm: self.first_bump_cm.unwrap_or(self.dist),
            bump_points: self.bump_points,
            seconds,
            distance_cm: self.dist,
            heading_mae_deg: per_step(self.herr),
            yaw_vs_path_mae_deg: per_step(self.yerr),
            trajectory: self.trajectory,
        }
    }
}

type WorkerOut = (Vec<(usize, FlightRow)>, Option<ViewSet>);

/// Flies `cfg.starts` flights in each of `cfg.worlds` worlds, on `cfg.threads` threads.
pub fn run(cfg: &EvalConfig) -> Result<EvalReport, EvalError> {
    run_with_progress(cfg, &|_, _| {})
}

/// [`run`], calling `progress(flights done, flights in all)` after each flight (from the worker
/// threads).
pub fn run_with_progress(
    cfg: &EvalConfig,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<EvalReport, EvalError> {
    if cfg.worlds == 0 || cfg.worlds > 10_000 || cfg.starts == 0 {
        return Err(EvalError::Bad(
            "worlds must be 1..=10000 and starts >= 1".into(),
        ));
    }
    if !(cfg.hz.is_finite() && (5.0..=240.0).contains(&cfg.hz)) {
        return Err(EvalError::Bad("hz must be within 5..=240".into()));
    }
    if !(cfg.latency_ms.is_finite() && (0.0..=2000.0).contains(&cfg.latency_ms)) {
        return Err(EvalError::Bad("latency must be 0..=2000 ms".into()));
    }
    if !(cfg.drift_cm_s.is_finite() && (0.0..=100.0).contains(&cfg.drift_cm_s)) {
        return Err(EvalError::Bad("drift must be 0..=100 cm/s".into()));
    }
    cfg.controller.validate().map_err(EvalError::Bad)?;
    let wall = Instant::now();
    if let Policy::Model(p) = &cfg.policy {
        // Fail early, once, on a bad model.
        YawModel::load(p)?;
    }
    let mut worlds = Vec::new();
    let mut starts = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xE7A1);
    for k in 0..cfg.worlds {
        let world = Arc::new(World::generate_in(
            cfg.family,
            cfg.condition,
            cfg.seed + k as u64,
        )?);
        for _ in 0..cfg.starts {
            let len = world.path.length();
            starts.push(Start {
                world: k,
                s0: rng.gen_range(0.0..(0.6 * len).max(1.0)),
                dyaw: rng.gen_range(-20.0..20.0),
                drift_dir: rng.gen_range(0.0..360.0),
                seed: rng.gen(),
            });
        }
        worlds.push(world);
    }
    let threads = cfg.threads.clamp(1, 16).min(starts.len());
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let work = || -> Result<WorkerOut, EvalError> {
        let mut model = match &cfg.policy {
            Policy::Model(p) => {
                let mut m = YawModel::load(p)?;
                m.set_mirror_average(cfg.mirror_average);
                Some(m)
            }
            _ => None,
        };
        let geometry = model
            .as_ref()
            .map_or(cfg.geometry, |m| m.contract().arch.input);
        let mut collect = cfg.collect.as_ref().map(|_| {
            ViewSet::new(
                geometry,
                "train",
                "collect",
                cfg.family.name(),
                cfg.condition.map_or("default", |c| c.name()),
            )
        });
        if let Some(set) = collect.as_mut() {
            set.meta.target_range_cm = cfg.target_range_cm;
        }
        let mut out = Vec::new();
        loop {
            let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let Some(st) = starts.get(i) else { break };
            let w = &worlds[st.world];
            out.push((i, fly_one(w, cfg, &mut model, *st, &mut collect)?));
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(d, starts.len());
        }
        Ok((out, collect))
    };
    let results: Vec<Result<WorkerOut, EvalError>> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..threads).map(|_| sc.spawn(work)).collect();
        hs.into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(EvalError::Bad("a flight worker panicked".into())))
            })
            .collect()
    });
    let mut indexed = Vec::new();
    let mut collected: Option<ViewSet> = None;
    for r in results {
        let (rows, set) = r?;
        indexed.extend(rows);
        if let Some(set) = set {
            match collected.as_mut() {
                None => collected = Some(set),
                Some(c) => {
                    for k in 0..set.len() {
                        if let (Some(rec), Some(px)) = (set.meta.records.get(k), set.picture(k)) {
                            c.push(*rec, px)?;
                        }
                    }
                }
            }
        }
    }
    indexed.sort_by_key(|(i, _)| *i);
    let rows: Vec<FlightRow> = indexed.into_iter().map(|(_, r)| r).collect();
    let n_collected = collected.as_ref().map_or(0, ViewSet::len);
    if let (Some(dir), Some(set)) = (&cfg.collect, &collected) {
        set.save(dir)?;
    }
    Ok(summarise(
        cfg,
        rows,
        n_collected,
        wall.elapsed().as_secs_f64(),
    ))
}

/// The report of a set of flights (in-process or, from `sim-eval --stack full`, over UDP).
pub fn summarise(
    cfg: &EvalConfig,
    rows: Vec<FlightRow>,
    n_collected: usize,
    wall_s: f64,
) -> EvalReport {
    let flights = rows.len();
    let success = |r: &FlightRow| r.outcome == Outcome::Exit && r.bumps == 0;
    let ok = rows.iter().filter(|r| success(r)).count();
    let failed: Vec<&FlightRow> = rows.iter().filter(|r| !success(r)).collect();
    let virt: f64 = rows.iter().map(|r| r.seconds).sum();
    let mean =
        |f: &dyn Fn(&FlightRow) -> f64| rows.iter().map(f).sum::<f64>() / flights.max(1) as f64;
    let mut places = std::collections::BTreeMap::new();
    for r in &rows {
        if let Some(p) = r.crash_place {
            *places.entry(p.to_owned()).or_insert(0) += 1;
        }
    }
    EvalReport {
        policy: cfg.policy.name().to_owned(),
        family: cfg.family.name().to_owned(),
        condition: cfg
            .condition
            .map_or("default".to_owned(), |c| c.name().to_owned()),
        worlds: cfg.worlds,
        flights,
        success_rate: ok as f64 / flights.max(1) as f64,
        success_ci95: wilson95(ok, flights),
        collisions: rows.iter().filter(|r| r.bumps > 0).count(),
        crash_places: places,
        timeouts: rows
            .iter()
            .filter(|r| r.outcome == Outcome::Timeout)
            .count(),
        mean_distance_before_failure_cm: (!failed.is_empty())
            .then(|| failed.iter().map(|r| r.distance_cm).sum::<f64>() / failed.len() as f64),
        mean_collision_free_distance_cm: mean(&|r| r.collision_free_cm),
        distance_between_collisions_cm: {
            let bumps: usize = rows.iter().map(|r| r.bumps).sum();
            (bumps > 0).then(|| rows.iter().map(|r| r.distance_cm).sum::<f64>() / bumps as f64)
        },
        heading_mae_deg: mean(&|r| r.heading_mae_deg),
        yaw_vs_path_mae_deg: mean(&|r| r.yaw_vs_path_mae_deg),
        latency_ms: cfg.latency_ms,
        drift_cm_s: cfg.drift_cm_s,
        collected: n_collected,
        virtual_seconds: virt,
        beyond_edge: cfg.beyond_edge,
        wall_seconds: wall_s,
        speedup: virt / wall_s.max(1e-9),
        rows,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn past_view_asks_whether_the_earlier_camera_saw_the_target() {
        // A 1.5 m corridor running north: the target lies ahead, along the centre line.
        let mut rows = vec!["###E###"; 1];
        rows.extend(std::iter::repeat_n("#.....#", 40));
        rows.push("#######");
        let w = World::from_grid(crate::world::Grid::from_ascii(&rows), vec![], false).unwrap();
        let cfg = EvalConfig::default();
        let x = 3.5 * 25.0;
        let pose = |y: f32, yaw: f32| Pose { x, y, z: 80.0, yaw };
        // Now facing east (the target 90° to the left, beyond the edge).
        let now = pose(300.0, 90.0);
        // A second before, 30 cm back and facing north: the target was in that picture.
        assert!(seen_before(&w, &cfg, now, pose(270.0, 0.0), 35.0));
        // Facing east then too, or facing back: it was not.
        assert!(!seen_before(&w, &cfg, now, pose(270.0, 90.0), 35.0));
        assert!(!seen_before(&w, &cfg, now, pose(270.0, 180.0), 35.0));
    }

    /// Answers 70° (20° right of straight on) with confidence 0.9, whatever it is shown.
    struct Fixed;

    impl Steer for Fixed {
        fn needs_picture(&self) -> bool {
            true
        }
        fn heading(
            &mut self,
            _: Option<f32>,
            _: Option<&[u8]>,
        ) -> Result<(f32, Option<f32>), EvalError> {
            Ok((70.0, Some(0.9)))
        }
    }

    #[test]
    fn beyond_the_edge_the_diagnosis_replaces_only_the_answers_out_of_view() {
        let s = |beyond| BeyondEdgeSteer {
            inner: Box::new(Fixed),
            beyond,
            half_fov_deg: 35.0,
        };
        let h = |beyond, oracle| s(beyond).heading(oracle, None).unwrap();
        // Inside the picture (the oracle 30° left) or no target: the network's answer.
        for b in [
            BeyondEdge::Network,
            BeyondEdge::Straight,
            BeyondEdge::Oracle,
        ] {
            assert_eq!(h(b, Some(120.0)), (70.0, Some(0.9)));
            assert_eq!(h(b, None), (70.0, Some(0.9)));
        }
        // Beyond the edge (the oracle 50° left): the network, straight on, or the oracle.
        assert_eq!(h(BeyondEdge::Network, Some(140.0)), (70.0, Some(0.9)));
        assert_eq!(h(BeyondEdge::Straight, Some(140.0)), (90.0, Some(0.9)));
        assert_eq!(h(BeyondEdge::Oracle, Some(140.0)), (140.0, Some(0.9)));
        assert!(s(BeyondEdge::Straight).needs_picture());
    }

    #[test]
    fn oracle_exits_and_straight_does_not() {
        let mut cfg = EvalConfig {
            worlds: 4,
            seed: 11,
            ..EvalConfig::default()
        };
        let r = run(&cfg).unwrap();
        assert!(r.success_rate >= 0.75, "oracle: {:?}", r.rows);
        assert!(r.speedup > 1.0);
        cfg.policy = Policy::Straight;
        let s = run(&cfg).unwrap();
        assert!(
            s.success_rate < r.success_rate,
            "straight {}",
            s.success_rate
        );
        assert!(s.collisions > 0);
    }

    #[test]
    fn limited_oracles_keep_what_the_picture_shows() {
        // Inside the picture (bearing within ±35°) both follow the oracle.
        assert_eq!(limited_oracle(70.0, 35.0, false), 70.0);
        assert_eq!(limited_oracle(125.0, 35.0, true), 125.0);
        // Beyond its edge: straight on, or the edge on the target's side.
        assert_eq!(limited_oracle(40.0, 35.0, false), 90.0);
        assert_eq!(limited_oracle(40.0, 35.0, true), 55.0);
        assert_eq!(limited_oracle(150.0, 35.0, true), 125.0);
    }

    #[test]
    fn wilson_interval_matches_the_formula() {
        let [lo, hi] = wilson95(90, 100);
        assert!(
            (lo - 0.8256).abs() < 1e-3 && (hi - 0.9448).abs() < 1e-3,
            "{lo} {hi}"
        );
        let [lo, hi] = wilson95(2, 20);
        assert!(
            (lo - 0.0279).abs() < 1e-3 && (100.0 * hi - 30.10).abs() < 0.1,
            "{lo} {hi}"
        );
        assert_eq!(wilson95(0, 0), [0.0, 1.0]);
        let [lo, hi] = wilson95(100, 100);
        assert!(lo > 0.96 && hi == 1.0);
    }

    #[test]
    fn results_do_not_depend_on_threads_and_latency_is_felt() {
        let mut cfg = EvalConfig {
            worlds: 3,
            seed: 21,
            family: Family::Tunnel,
            policy: Policy::Oracle,
            threads: 1,
            ..EvalConfig::default()
        };
        let a = run(&cfg).unwrap();
        cfg.threads = 2;
        let b = run(&cfg).unwrap();
        for (x, y) in a.rows.iter().zip(&b.rows) {
            assert_eq!(x.distance_cm, y.distance_cm);
            assert_eq!(x.outcome, y.outcome);
        }
        assert_eq!(a.success_rate, 1.0, "{:?}", a.rows);
        assert!(a.success_ci95[0] < 1.0 && a.success_ci95[1] == 1.0);
        // Without latency and drift the same flights go differently.
        cfg.latency_ms = 0.0;
        cfg.drift_cm_s = 0.0;
        let c = run(&cfg).unwrap();
        assert!(a
            .rows
            .iter()
            .zip(&c.rows)
            .any(|(x, y)| x.distance_cm != y.distance_cm));
    }

    #[test]
    fn straight_flight_crashes_in_tunnels_at_named_places() {
        let cfg = EvalConfig {
            worlds: 4,
            seed: 31,
            family: Family::Tunnel,
            policy: Policy::Straight,
            ..EvalConfig::default()
        };
        let r = run(&cfg).unwrap();
        assert_eq!(r.success_rate, 0.0);
        assert_eq!(r.crash_places.values().sum::<usize>(), r.collisions);
        assert!(r
            .rows
            .iter()
            .all(|x| x.crash_place.is_some() == (x.outcome == Outcome::Collision)));
    }

    #[test]
    fn continue_after_bump_counts_collisions_along_the_way() {
        let cfg = EvalConfig {
            worlds: 2,
            seed: 41,
            family: Family::Tunnel,
            policy: Policy::Straight,
            continue_after_bump: true,
            ..EvalConfig::default()
        };
        let r = run(&cfg).unwrap();
        assert_eq!(r.success_rate, 0.0);
        assert!(r.rows.iter().any(|x| x.bumps > 1), "{:?}", r.rows);
        let d = r.distance_between_collisions_cm.unwrap();
        assert!(d > 50.0 && d < 2000.0, "{d}");
        for x in &r.rows {
            assert!(x.collision_free_cm <= x.distance_cm);
        }
    }

    #[test]
    fn faults_reach_the_flight_and_it_still_lands_or_exits() {
        // 20 % of commands, replies, state lines and frames lost: the flight holds, retries and
        // reconnects through the same state machine and session as `fly`.
        let cfg = EvalConfig {
            worlds: 3,
            seed: 11,
            faults: FaultSpec::parse("loss=0.2").unwrap(),
            ..EvalConfig::default()
        };
        let r = run(&cfg).unwrap();
        assert_eq!(r.flights, 3);
        assert!(r.rows.iter().all(|f| f.seconds > 0.0), "{:?}", r.rows);
        // A drone that never answers never takes off: the flight ends on the ground.
        let dead = EvalConfig {
            worlds: 1,
            faults: FaultSpec::parse("cmd-loss=1").unwrap(),
            ..cfg
        };
        let r = run(&dead).unwrap();
        assert_eq!(r.success_rate, 0.0);
        assert_eq!(r.rows[0].distance_cm, 0.0);
    }

    #[test]
    fn flights_are_deterministic() {
        let cfg = EvalConfig {
            worlds: 1,
            seed: 3,
            policy: Policy::Random,
            ..EvalConfig::default()
        };
        let a = run(&cfg).unwrap();
        let b = run(&cfg).unwrap();
        assert_eq!(a.rows[0].distance_cm, b.rows[0].distance_cm);
        assert_eq!(a.rows[0].outcome, b.rows[0].outcome);
    }
}
