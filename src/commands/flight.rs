//! The drone and the simulator: `sim`, `info`, `fly`, `demo`.

use super::*;

/// A simulator configuration from its flags.
pub fn sim_config(a: &SimArgs) -> anyhow::Result<SimConfig> {
    let secs = |what: &str, s: f32| -> anyhow::Result<Duration> {
        if !(0.0..=120.0).contains(&s) {
            usage!("{what} must be within 0..=120 s, got {s}");
        }
        Ok(Duration::from_secs_f32(s))
    };
    if !(0.0..=10.0).contains(&a.drain) {
        usage!(
            "--drain must be within 0..=10 % per second, got {}",
            a.drain
        );
    }
    if !(0.0..=100.0).contains(&a.battery) {
        usage!("--battery must be within 0..=100, got {}", a.battery);
    }
    if !(0.0..=1.0).contains(&a.emergency_reply) {
        usage!(
            "--emergency-reply must be a probability in 0..=1, got {}",
            a.emergency_reply
        );
    }
    Ok(SimConfig {
        edu: a.edu,
        battery_start: a.battery,
        drain_flying: a.drain,
        takeoff_time: secs("--takeoff-secs", a.takeoff_secs)?,
        land_time: secs("--land-secs", a.land_secs)?,
        emergency_reply_probability: a.emergency_reply,
        seed: a.seed,
        faults: faults(&a.faults)?,
        ..SimConfig::default()
    })
}

pub(crate) fn faults(spec: &str) -> anyhow::Result<crate::sim::FaultSpec> {
    crate::sim::FaultSpec::parse(spec).map_err(|e| {
        anyhow::Error::new(crate::exit::UsageError(format!(
            "--faults: {e} (keys in docs/SAFETY.md)"
        )))
    })
}

/// `tello-yaw sim`: serve until Ctrl-C.
pub fn sim(a: SimArgs) -> anyhow::Result<()> {
    let cfg = sim_config(&a)?;
    let cfg_faults = cfg.faults.clone();
    let world = world_for(a.world, a.family, a.condition)?;
    let video = match &world {
        Some(w) => Some(crate::closedloop::source::world_source(
            w.clone(),
            crate::closedloop::source::WorldSourceConfig::default(),
        )),
        None => sim_video(&a.video),
    };
    let rt = runtime()?;
    rt.block_on(async move {
        let server = SimServer::spawn(a.bind, cfg, video)
            .await
            .with_context(|| format!("binding {}", a.bind))?;
        if let Some(w) = &world {
            place_in_world(&server, w);
            eprintln!(
                "world {}: start x {:.0} y {:.0} cm yaw {:.0}°, recovery path {:.1} m, {} exit(s)",
                w.seed,
                w.start.x,
                w.start.y,
                w.start.yaw,
                w.path.length() / 100.0,
                w.exits.len()
            );
        }
        if !cfg_faults.is_healthy() {
            eprintln!("injecting faults: {cfg_faults}");
        }
        eprintln!("simulated Tello on {} (Ctrl-C to stop)", server.addr());
        tokio::signal::ctrl_c()
            .await
            .context("waiting for Ctrl-C")?;
        let snap = server.snapshot();
        let log = server.log();
        server.shutdown().await;
        for l in log.iter().filter(|l| l.what.contains("collision")) {
            eprintln!("  {:8.2} s  {}", l.t, l.what);
        }
        for l in log.iter().filter(|l| l.what.starts_with("fault")) {
            eprintln!("  {:8.2} s  {}", l.t, l.what);
        }
        eprintln!(
            "stopped: {} datagrams received, battery {:.0} %, {} collision(s)",
            snap.commands, snap.battery, snap.collisions
        );
        if !cfg_faults.is_healthy() {
            eprintln!(
                "faults: {}",
                serde_json::to_string(&snap.faults).unwrap_or_default()
            );
        }
        Ok(())
    })
}

#[derive(Debug, Serialize)]
pub(crate) struct InfoReport {
    drone: String,
    battery: Option<i64>,
    sdk: Option<String>,
    serial: Option<String>,
    state: Option<crate::tello::State>,
    link: crate::link::LinkSnapshot,
}

/// `tello-yaw info`: SDK mode, a few reads, one state line.
pub fn info(a: InfoArgs) -> anyhow::Result<()> {
    let rt = runtime()?;
    rt.block_on(async move {
        let link = Link::start(link_config(&a.drone), None).await?;
        link.enter_sdk(3)
            .await
            .with_context(|| format!("no answer to `command` from {}", a.drone.drone))?;
        let battery = link
            .send(Command::Query(Query::Battery))
            .await
            .ok()
            .and_then(|r| r.int());
        let sdk = link
            .send(Command::Query(Query::Sdk))
            .await
            .ok()
            .map(|r| r.to_string());
        let serial = link
            .send(Command::Query(Query::Serial))
            .await
            .ok()
            .map(|r| r.to_string());
        let mut st = link.state();
        let _ = tokio::time::timeout(Duration::from_secs(2), st.wait_for(|s| s.is_some())).await;
        let state = st.borrow().as_ref().map(|s| s.state.clone());
        let report = InfoReport {
            drone: a.drone.drone.to_string(),
            battery,
            sdk,
            serial,
            state,
            link: link.counters(),
        };
        link.close();
        if a.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            println!("drone    {}", report.drone);
            println!(
                "battery  {}",
                report.battery.map_or("?".into(), |b| format!("{b} %"))
            );
            println!("sdk      {}", report.sdk.as_deref().unwrap_or("?"));
            println!("serial   {}", report.serial.as_deref().unwrap_or("?"));
            match &report.state {
                Some(s) => println!("state    {}", s.encode(s.mid.is_some()).trim_end()),
                None => println!("state    none received (is UDP 8890 blocked by a firewall?)"),
            }
        }
        Ok(())
    })
}

/// The world of `--world SEED`, if given.
pub(crate) fn world_for(
    seed: Option<u64>,
    family: crate::world::Family,
    condition: Option<crate::world::Condition>,
) -> anyhow::Result<Option<std::sync::Arc<crate::world::World>>> {
    seed.map(|s| {
        crate::world::World::generate_in(family, condition, s)
            .map(std::sync::Arc::new)
            .with_context(|| format!("generating world {s}"))
    })
    .transpose()
}

/// Puts the simulated drone at the world's start and lets its walls stop it.
pub(crate) fn place_in_world(server: &SimServer, w: &std::sync::Arc<crate::world::World>) {
    server.with_drone(|d| {
        d.set_pose(crate::closedloop::start_pose(w));
        d.set_collider(Some(crate::closedloop::world_collider(
            w.clone(),
            crate::closedloop::DRONE_RADIUS_CM,
        )));
    });
}

pub(crate) fn sim_video(spec: &str) -> Option<crate::sim::video::VideoSource> {
    match spec {
        "none" => None,
        "test" => Some(crate::sim::video::test_pattern_source()),
        path => Some(crate::sim::video::file_source(path.into())),
    }
}

pub(crate) fn fly_config(
    f: &crate::cli::FlightArgs,
    link: LinkConfig,
) -> anyhow::Result<crate::app::FlyConfig> {
    use crate::control::{ArbiterConfig, ControllerConfig};
    if !(0..=100).contains(&f.speed) {
        usage!("--speed must be within 0..=100, got {}", f.speed);
    }
    if !(0..=100).contains(&f.max_yaw) {
        usage!("--max-yaw must be within 0..=100, got {}", f.max_yaw);
    }
    if !(f.auto_for.is_finite() && f.auto_for > 0.0 && f.auto_for <= 3600.0) {
        usage!(
            "--auto-for must be within (0, 3600] seconds, got {}",
            f.auto_for
        );
    }
    let max_flight = match f.max_flight {
        Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
        Some(s) => usage!("--max-flight must be a positive number of seconds, got {s}"),
        None => None,
    };
    let controller = ControllerConfig {
        gain: f.gain,
        deadband_deg: f.deadband,
        max_yaw: f.max_yaw,
        forward: f.speed,
        slow_turn_deg: f.slow_turns,
        ..ControllerConfig::default()
    };
    if let Err(e) = controller.validate() {
        usage!("{e}");
    }
    let log_path = f.record.as_ref().map(|d| {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        d.join(format!("flight-{stamp}.jsonl"))
    });
    Ok(crate::app::FlyConfig {
        link,
        model: resolve_model(&f.model.model),
        controller,
        arbiter: ArbiterConfig {
            max_flight,
            ..ArbiterConfig::default()
        },
        rc_hz: f.rc_hz,
        steering: steering(f.commit_turns, f.gate, f.heading_memory, f.way_memory)?,
        log_path,
        mission: f.headless.then(|| crate::app::Mission {
            auto_for: Duration::from_secs_f64(f.auto_for),
        }),
        tui: !f.headless,
        fast_decode: f.fast_decode,
        panic_after: None,
        headings: None,
    })
}

pub(crate) fn print_summary(s: &crate::app::FlightSummary, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(s)?);
    } else {
        println!("flight ended: {}", s.ended_by);
        println!("  model {} (sha256 {:.12})", s.model, s.model_sha256);
        if let Some(e) = &s.error {
            println!("  error: {e}");
        }
        println!(
            "  frames decoded {}, with a prediction {} ({:.1} %)",
            s.frames_decoded,
            s.frames_predicted,
            100.0 * s.predicted_fraction
        );
        println!(
            "  rc sent {} ({:.1} Hz), {:.1} s in Auto",
            s.rc_sent, s.rc_rate_hz, s.auto_seconds
        );
        if let (Some(p50), Some(p99)) = (s.latency_p50_ms, s.latency_p99_ms) {
            println!(
                "  frame -> rc latency p50 {p50:.2} ms, p99 {p99:.2} ms ({} frames)",
                s.latency_samples
            );
        }
        println!(
            "  landed: {}; shutdown: {}",
            s.landed,
            s.shutdown.join(", ")
        );
        println!(
            "  video datagrams {}, lost in the socket {} (receive buffer {} kB), damaged frames {}",
            s.link.video_datagrams,
            s.video_socket_drops,
            s.video_socket.map_or(0, |v| v.rcvbuf_granted / 1024),
            s.frames_damaged
        );
        if let Some(l) = &s.log {
            println!("  flight log: {l}");
        }
        if let Some(r) = &s.recording {
            println!("  video: {r}");
        }
    }
    Ok(())
}

type Flight = (crate::app::FlightSummary, anyhow::Result<()>);

/// Flies until the flight ends or Ctrl-C; a flight ended by Ctrl-C (after its safe landing)
/// returns [`crate::exit::Interrupted`] unless it failed otherwise.
pub(crate) async fn fly_until_signal(cfg: crate::app::FlyConfig) -> anyhow::Result<Flight> {
    let cancel = CancellationToken::new();
    let c = cancel.clone();
    let interrupted = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = interrupted.clone();
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            flag.store(true, std::sync::atomic::Ordering::SeqCst);
            c.cancel();
        }
    });
    let (s, r) = crate::app::fly_report(cfg, cancel).await?;
    let r = match r {
        Ok(()) if interrupted.load(std::sync::atomic::Ordering::SeqCst) => {
            Err(anyhow::Error::new(crate::exit::Interrupted))
        }
        r => r,
    };
    Ok((s, r))
}

/// `tello-yaw fly`.
pub fn fly(a: crate::cli::FlyArgs) -> anyhow::Result<()> {
    let cfg = fly_config(&a.flight, link_config(&a.drone))?;
    let rt = runtime()?;
    let (s, r) = rt.block_on(fly_until_signal(cfg))?;
    print_summary(&s, a.flight.json)?;
    r
}

/// `tello-yaw demo`: the simulator on loopback and `fly` against it, in one process.
pub fn demo(a: crate::cli::DemoArgs) -> anyhow::Result<()> {
    let rt = runtime()?;
    rt.block_on(async move {
        let sim_cfg = SimConfig {
            takeoff_time: Duration::from_millis(2500),
            land_time: Duration::from_millis(2000),
            faults: faults(&a.faults)?,
            ..SimConfig::default()
        };
        let lo = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
        let world = world_for(Some(a.world), a.family, a.condition)?;
        let video = match (&world, a.video.as_str()) {
            (Some(w), "world") => Some(crate::closedloop::source::world_source(
                w.clone(),
                crate::closedloop::source::WorldSourceConfig::default(),
            )),
            (_, spec) => sim_video(spec),
        };
        let server = SimServer::spawn(lo, sim_cfg, video)
            .await
            .context("starting the simulator")?;
        if let Some(w) = &world {
            place_in_world(&server, w);
        }
        let cfg = fly_config(&a.flight, LinkConfig::loopback(server.addr()))?;
        let s = fly_until_signal(cfg).await;
        let snap = server.snapshot();
        server.shutdown().await;
        let (s, r) = s?;
        print_summary(&s, a.flight.json)?;
        if !a.flight.json {
            println!(
                "  simulator: phase {:?}, yaw {:.0}°, battery {:.0} %, world {} collisions {}",
                snap.phase, snap.pose.yaw, snap.battery, a.world, snap.collisions
            );
        }
        r
    })
}
