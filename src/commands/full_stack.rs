//! `sim-eval --stack full`: closed-loop flights through everything a real flight runs. The
//! simulator serves UDP with H.264 video rendered from the world at the drone's pose, and `fly`'s
//! own code (link, reassembly, decoding, the crop and area filter, inference or the policy, the
//! flight state machine, the shutdown) flies it in real time. A watcher reads the simulator's
//! pose to end each flight at the exit, the first collision or the time limit.

use std::sync::Arc;
use std::time::Instant;

use super::*;
use crate::app::{FlyConfig, HeadingSource, Mission};
use crate::closedloop::eval::{
    crash_place, limited_oracle, oracle_heading, EvalConfig, FlightRow, Outcome, Policy,
};
use crate::world::World;

/// Flies one flight per world over the full stack; the report has `sim-eval`'s shape.
pub(crate) fn run(
    cfg: &EvalConfig,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<crate::closedloop::eval::EvalReport> {
    let rt = runtime()?;
    let wall = Instant::now();
    let mut rows = Vec::new();
    for k in 0..cfg.worlds {
        let seed = cfg.seed + k as u64;
        let world = Arc::new(
            World::generate_in(cfg.family, cfg.condition, seed)
                .with_context(|| format!("generating world {seed}"))?,
        );
        rows.push(rt.block_on(fly_world(&world, cfg, seed))?);
        bar.set_position(k as u64 + 1);
    }
    Ok(crate::closedloop::eval::summarise(
        cfg,
        rows,
        0,
        wall.elapsed().as_secs_f64(),
    ))
}

async fn fly_world(world: &Arc<World>, cfg: &EvalConfig, seed: u64) -> anyhow::Result<FlightRow> {
    let drift = (seed as f32 * 137.5).to_radians();
    let sim_cfg = SimConfig {
        takeoff_time: std::time::Duration::from_millis(500),
        land_time: std::time::Duration::from_millis(500),
        drift_cm_s: [cfg.drift_cm_s * drift.sin(), cfg.drift_cm_s * drift.cos()],
        faults: cfg.faults.clone(),
        seed,
        ..SimConfig::default()
    };
    let video = crate::closedloop::source::world_source(
        world.clone(),
        crate::closedloop::source::WorldSourceConfig {
            hfov_deg: cfg.hfov_deg,
            ..Default::default()
        },
    );
    let lo = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
    let server = Arc::new(
        SimServer::spawn(lo, sim_cfg, Some(video))
            .await
            .context("starting the simulator")?,
    );
    server.with_drone(|d| {
        d.set_pose(crate::closedloop::start_pose(world));
        d.set_collider(Some(crate::closedloop::world_collider(
            world.clone(),
            cfg.radius_cm,
        )));
    });
    let path_cm = world.path.length();
    let speed = f64::from(cfg.controller.forward.max(5));
    let limit = std::time::Duration::from_secs_f64(2.5 * f64::from(path_cm) / speed + 20.0);
    let headings = match &cfg.policy {
        Policy::Model(_) => None,
        Policy::Oracle | Policy::OracleInView | Policy::OracleEdge => {
            let (s, w, range) = (server.clone(), world.clone(), cfg.target_range_cm);
            let limit = (cfg.policy != Policy::Oracle).then_some((
                (cfg.geometry.view_fov_deg / 2.0) as f32,
                cfg.policy == Policy::OracleEdge,
            ));
            Some(HeadingSource(Arc::new(move || {
                let p = s.snapshot().pose;
                let o = oracle_heading(&w, p.x, p.y, p.yaw, 60.0, range).unwrap_or(90.0);
                limit.map_or(o, |(half, side)| limited_oracle(o, half, side))
            })))
        }
        Policy::Straight => Some(HeadingSource(Arc::new(|| 90.0))),
        Policy::Random => {
            let state = std::sync::atomic::AtomicU64::new(seed | 1);
            Some(HeadingSource(Arc::new(move || {
                // xorshift: a fresh heading in 30..150 per frame.
                let mut x = state.load(std::sync::atomic::Ordering::Relaxed);
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                state.store(x, std::sync::atomic::Ordering::Relaxed);
                30.0 + 120.0 * (x >> 11) as f32 / (1u64 << 53) as f32
            })))
        }
    };
    let model = match &cfg.policy {
        Policy::Model(p) => p.clone(),
        _ => crate::model::contract::BUILT_IN.into(),
    };
    let fly_cfg = FlyConfig {
        link: LinkConfig::loopback(server.addr()),
        model,
        controller: cfg.controller,
        arbiter: cfg.arbiter,
        rc_hz: cfg.hz,
        steering: cfg.steering,
        log_path: None,
        mission: Some(Mission {
            auto_for: limit + std::time::Duration::from_secs(60),
        }),
        tui: false,
        fast_decode: false,
        panic_after: None,
        headings,
    };
    let cancel = CancellationToken::new();
    let flight = tokio::spawn(crate::app::fly_report(fly_cfg, cancel.clone()));
    let start = Instant::now();
    let mut airborne_since = None;
    let mut last = None::<[f32; 2]>;
    let mut dist = 0.0f64;
    let mut bump = None;
    let outcome = loop {
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        let snap = server.snapshot();
        let p = [snap.pose.x, snap.pose.y];
        if let Some(q) = last {
            dist += f64::from(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt());
        }
        last = Some(p);
        if snap.phase == crate::sim::Phase::Flying {
            airborne_since.get_or_insert_with(Instant::now);
        }
        if snap.collisions > 0 {
            bump = Some(p);
            break Outcome::Collision;
        }
        if world.is_out(p[0], p[1]) {
            break Outcome::Exit;
        }
        if flight.is_finished() {
            break Outcome::Landed;
        }
        if start.elapsed() > limit + std::time::Duration::from_secs(30) {
            break Outcome::Timeout;
        }
    };
    let seconds = airborne_since.map_or(0.0, |a| a.elapsed().as_secs_f64());
    // Ends the flight the way Ctrl-C does: hover, land, stream off.
    cancel.cancel();
    let (summary, _) = flight
        .await
        .map_err(|e| anyhow::anyhow!("flight task: {e}"))??;
    if !summary.landed {
        tracing::warn!(world = seed, "the flight did not confirm its landing");
    }
    if let Ok(s) = Arc::try_unwrap(server) {
        s.shutdown().await;
    }
    let end = last.unwrap_or_default();
    Ok(FlightRow {
        world: seed,
        start_s_cm: 0.0,
        path_cm,
        outcome,
        crash_place: bump.map(|b| crash_place(world, b[0], b[1])),
        seconds,
        distance_cm: dist,
        heading_mae_deg: 0.0,
        yaw_vs_path_mae_deg: 0.0,
        mean_confidence: summary.mean_confidence,
        confident_share: None,
        overruled: 0,
        gated: 0,
        recalled: 0,
        bumps: usize::from(bump.is_some()),
        collision_free_cm: dist,
        bump_points: bump.into_iter().collect(),
        trajectory: vec![end],
    })
}
