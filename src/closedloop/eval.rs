//! `sim-eval`: complete flights in generated worlds, headless and faster than real time. A pure
//! in-process loop, no UDP: [`SimDrone`] is stepped at `hz` in virtual time (with the world's
//! collider), the front camera's centre square is rendered straight at 101x101 (what the flight
//! pipeline's crop + area resize gives), the policy gives a heading, and the same [`Controller`]
//! and [`Arbiter`] as `fly` turn it into the `rc` sent to the drone. Flights start at random
//! points of the world's recovery path, yawed up to ±20° off it.
//!
//! Policies: `model` (the network, preprocessed as in flight), `oracle` (the true heading of the
//! recovery path 1 m ahead, relative to the drone, clipped to 30..150), `straight` (90), `random`
//! (uniform 30..150 each frame).

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::control::{
    Action, Arbiter, ArbiterConfig, Controller, ControllerConfig, Inputs, Request,
};
use crate::model::preprocess::resized_to_tensor;
use crate::model::{ModelError, YawModel};
use crate::sim::{Phase, SimConfig, SimDrone};
use crate::world::{render, wrap_deg, World, WorldError};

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
}

impl Policy {
    /// The policy's name.
    pub fn name(&self) -> &'static str {
        match self {
            Policy::Model(_) => "model",
            Policy::Straight => "straight",
            Policy::Oracle => "oracle",
            Policy::Random => "random",
        }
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
    /// Oracle look-ahead along the path, cm.
    pub lookahead_cm: f32,
    /// Drone radius for collisions, cm.
    pub radius_cm: f32,
    /// Keep trajectories (for plots).
    pub keep_trajectories: bool,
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
            lookahead_cm: 100.0,
            radius_cm: super::DRONE_RADIUS_CM,
            keep_trajectories: false,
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
    /// Virtual seconds of flight (after takeoff).
    pub seconds: f64,
    /// Distance flown, cm.
    pub distance_cm: f64,
    /// Mean |policy heading - oracle heading| over the flight's frames, degrees.
    pub heading_mae_deg: f64,
    /// Mean |drone yaw - recovery path direction| over the flight, degrees.
    pub yaw_vs_path_mae_deg: f64,
    /// Trajectory (x, y) cm, every 5th step, when kept.
    #[serde(skip)]
    pub trajectory: Vec<[f32; 2]>,
}

/// The whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Policy name.
    pub policy: String,
    /// Worlds flown.
    pub worlds: usize,
    /// Flights.
    pub flights: usize,
    /// Fraction that reached an exit.
    pub success_rate: f64,
    /// Flights that ended on a wall.
    pub collisions: usize,
    /// Flights that timed out.
    pub timeouts: usize,
    /// Mean distance flown by the failed flights, cm.
    pub mean_distance_before_failure_cm: Option<f64>,
    /// Mean over flights of the heading MAE, degrees.
    pub heading_mae_deg: f64,
    /// Mean over flights of the yaw-vs-path MAE, degrees.
    pub yaw_vs_path_mae_deg: f64,
    /// Virtual seconds flown.
    pub virtual_seconds: f64,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
    /// Virtual / wall-clock time.
    pub speedup: f64,
    /// Per flight.
    pub rows: Vec<FlightRow>,
}

/// The oracle's heading label at (x, y, yaw): 90 - (path bearing - yaw), clipped to 30..150.
pub fn oracle_heading(w: &World, x: f32, y: f32, yaw: f32, lookahead: f32) -> Option<f32> {
    let b = w.oracle_bearing(x, y, lookahead)?;
    Some((90.0 - wrap_deg(b - yaw)).clamp(30.0, 150.0))
}

fn send(d: &mut SimDrone, now: Instant, text: &str) {
    let from = SocketAddr::from(([127, 0, 0, 1], 8889));
    d.handle(now, from, text.as_bytes());
}

/// One flight in `world` from arc length `s0` with yaw offset `dyaw`.
fn fly_one(
    world: &Arc<World>,
    cfg: &EvalConfig,
    model: &mut Option<YawModel>,
    rng: &mut ChaCha8Rng,
    s0: f32,
    dyaw: f32,
) -> Result<FlightRow, EvalError> {
    let p = world.path.point_at(s0);
    let yaw = wrap_deg(world.path.heading_at(s0) + dyaw);
    let path_cm = world.path.length() - s0;
    let t0 = Instant::now();
    let sim_cfg = SimConfig {
        takeoff_time: Duration::from_millis(500),
        seed: rng.gen(),
        ..SimConfig::default()
    };
    let mut drone = SimDrone::new(sim_cfg, t0);
    drone.set_pose(crate::sim::Pose {
        x: p[0],
        y: p[1],
        z: 0.0,
        yaw,
    });
    drone.set_collider(Some(super::world_collider(world.clone(), cfg.radius_cm)));
    let mut controller = Controller::new(cfg.controller);
    let mut arbiter = Arbiter::new(ArbiterConfig::default());
    let dt = Duration::from_secs_f64(1.0 / cfg.hz);
    // Time limit: 2.5x the path at the commanded speed, plus 20 s.
    let speed = f64::from(cfg.controller.forward.max(5));
    let limit = Duration::from_secs_f64(2.5 * f64::from(path_cm) / speed + 20.0);
    send(&mut drone, t0, "command");
    let mut t = t0;
    let mut airborne_since = None;
    let mut auto_since: Option<Instant> = None;
    let mut auto_rc = None;
    let (mut dist, mut herr, mut yerr, mut n) = (0.0f64, 0.0f64, 0.0f64, 0usize);
    let mut traj = Vec::new();
    let mut last = [p[0], p[1]];
    let mut step = 0u64;
    let norm = model
        .as_ref()
        .map(|m| m.contract().contract.input.normalisation);
    let outcome = loop {
        t += dt;
        step += 1;
        drone.step(t);
        while drone.poll_output(t).is_some() {}
        let snap = drone.snapshot();
        let pose = snap.pose;
        dist += f64::from(((pose.x - last[0]).powi(2) + (pose.y - last[1]).powi(2)).sqrt());
        last = [pose.x, pose.y];
        if cfg.keep_trajectories && step % 5 == 0 {
            traj.push(last);
        }
        if snap.collisions > 0 {
            break Outcome::Collision;
        }
        if world.is_out(pose.x, pose.y) {
            break Outcome::Exit;
        }
        let flying = snap.phase == Phase::Flying;
        if flying && airborne_since.is_none() {
            airborne_since = Some(t);
        }
        let inputs = |auto_rc| Inputs {
            airborne: flying,
            battery: Some(snap.battery as i32),
            last_state: Some(t),
            last_frame: Some(t),
            auto_rc,
            airborne_since,
        };
        if airborne_since.is_none() && snap.phase == Phase::Ground && step == 1 {
            if let Ok(Some(Action::Takeoff)) = arbiter.request(t, Request::Takeoff, &inputs(None)) {
                send(&mut drone, t, "takeoff");
            }
        }
        if flying
            && !arbiter.auto_engaged()
            && auto_since.is_none()
            && arbiter
                .request(t, Request::ToggleAuto, &inputs(None))
                .is_ok()
        {
            auto_since = Some(t);
        }
        if let Some(a) = auto_since {
            if t.saturating_duration_since(a) > limit {
                break Outcome::Timeout;
            }
        }
        if !flying && airborne_since.is_some() {
            break Outcome::Landed;
        }
        if arbiter.auto_engaged() && flying {
            let oracle = oracle_heading(world, pose.x, pose.y, pose.yaw, cfg.lookahead_cm);
            let heading = match &cfg.policy {
                Policy::Oracle => oracle.unwrap_or(90.0),
                Policy::Straight => 90.0,
                Policy::Random => rng.gen_range(30.0..150.0),
                Policy::Model(_) => {
                    let rgb = render::model_view(
                        world,
                        &super::camera(pose),
                        cfg.hfov_deg,
                        crate::model::INPUT_SIDE,
                        2,
                    );
                    match (model.as_mut(), norm) {
                        (Some(m), Some(norm)) => {
                            let x = resized_to_tensor(&rgb, norm)?;
                            m.predict(x.as_slice())?.degrees as f32
                        }
                        _ => 90.0,
                    }
                }
            };
            if let Some(o) = oracle {
                herr += f64::from((heading - o).abs());
                if let Some(b) = world.oracle_bearing(pose.x, pose.y, cfg.lookahead_cm) {
                    yerr += f64::from(wrap_deg(pose.yaw - b).abs());
                }
                n += 1;
            }
            let (rc, _) = controller.update(heading, t);
            auto_rc = Some((rc, t));
        }
        let d = arbiter.tick(t, &inputs(auto_rc));
        if let Some(Action::Land) = d.action {
            send(&mut drone, t, "land");
        }
        let [a, b, c, yawv] = d.rc.values();
        send(&mut drone, t, &format!("rc {a} {b} {c} {yawv}"));
        if t.saturating_duration_since(t0) > limit + Duration::from_secs(30) {
            break Outcome::Timeout;
        }
    };
    traj.push(last);
    let secs = airborne_since.map_or(0.0, |a| t.saturating_duration_since(a).as_secs_f64());
    Ok(FlightRow {
        world: world.seed,
        start_s_cm: s0,
        path_cm,
        outcome,
        seconds: secs,
        distance_cm: dist,
        heading_mae_deg: if n > 0 { herr / n as f64 } else { 0.0 },
        yaw_vs_path_mae_deg: if n > 0 { yerr / n as f64 } else { 0.0 },
        trajectory: traj,
    })
}

/// Flies `cfg.starts` flights in each of `cfg.worlds` worlds.
pub fn run(cfg: &EvalConfig) -> Result<EvalReport, EvalError> {
    if cfg.worlds == 0 || cfg.worlds > 10_000 || cfg.starts == 0 {
        return Err(EvalError::Bad(
            "worlds must be 1..=10000 and starts >= 1".into(),
        ));
    }
    if !(cfg.hz.is_finite() && (5.0..=240.0).contains(&cfg.hz)) {
        return Err(EvalError::Bad("hz must be within 5..=240".into()));
    }
    cfg.controller.validate().map_err(EvalError::Bad)?;
    let wall = Instant::now();
    let mut model = match &cfg.policy {
        Policy::Model(p) => Some(YawModel::load(p)?),
        _ => None,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xE7A1);
    let mut rows = Vec::new();
    for k in 0..cfg.worlds {
        let world = Arc::new(World::generate(cfg.seed + k as u64)?);
        for _ in 0..cfg.starts {
            let len = world.path.length();
            let s0 = rng.gen_range(0.0..(0.6 * len).max(1.0));
            let dyaw = rng.gen_range(-20.0..20.0);
            rows.push(fly_one(&world, cfg, &mut model, &mut rng, s0, dyaw)?);
        }
    }
    let flights = rows.len();
    let ok = rows.iter().filter(|r| r.outcome == Outcome::Exit).count();
    let failed: Vec<&FlightRow> = rows.iter().filter(|r| r.outcome != Outcome::Exit).collect();
    let virt: f64 = rows.iter().map(|r| r.seconds).sum();
    let wall_s = wall.elapsed().as_secs_f64();
    let mean =
        |f: &dyn Fn(&FlightRow) -> f64| rows.iter().map(f).sum::<f64>() / flights.max(1) as f64;
    Ok(EvalReport {
        policy: cfg.policy.name().to_owned(),
        worlds: cfg.worlds,
        flights,
        success_rate: ok as f64 / flights.max(1) as f64,
        collisions: rows
            .iter()
            .filter(|r| r.outcome == Outcome::Collision)
            .count(),
        timeouts: rows
            .iter()
            .filter(|r| r.outcome == Outcome::Timeout)
            .count(),
        mean_distance_before_failure_cm: (!failed.is_empty())
            .then(|| failed.iter().map(|r| r.distance_cm).sum::<f64>() / failed.len() as f64),
        heading_mae_deg: mean(&|r| r.heading_mae_deg),
        yaw_vs_path_mae_deg: mean(&|r| r.yaw_vs_path_mae_deg),
        virtual_seconds: virt,
        wall_seconds: wall_s,
        speedup: virt / wall_s.max(1e-9),
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
