//! Subcommand runners: validated settings from the CLI's raw flags, a runtime, the work, a report.
//! `anyhow` lives here and in `main`, nowhere below.

use std::io::Write as _;
use std::time::Duration;

use anyhow::{bail, Context};
use serde::Serialize;

use crate::cli::{DroneArgs, InfoArgs, SimArgs};
use crate::link::{Link, LinkConfig};
use crate::sim::{SimConfig, SimServer};
use crate::tello::command::{Command, Query};
use tokio_util::sync::CancellationToken;

/// Returns a bad-argument error (exit 2, [`crate::exit::UsageError`]).
macro_rules! usage {
    ($($t:tt)*) => {
        return Err(anyhow::Error::new(crate::exit::UsageError(format!($($t)*))))
    };
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Prints a report as pretty JSON or as its human-readable text.
fn emit<T: Serialize + std::fmt::Display>(report: &T, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        println!("{report}");
    }
    Ok(())
}

/// A link configuration from the drone flags.
pub fn link_config(d: &DroneArgs) -> LinkConfig {
    LinkConfig {
        drone: d.drone,
        local: d.local,
        state_bind: d.state_bind,
        video_bind: Some(d.video_bind),
        ..LinkConfig::default()
    }
}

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

fn faults(spec: &str) -> anyhow::Result<crate::sim::FaultSpec> {
    crate::sim::FaultSpec::parse(spec)
        .map_err(anyhow::Error::msg)
        .context("--faults (keys in docs/SAFETY.md)")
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
struct InfoReport {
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

/// An error and its causes on one line, each said once: a cause whose text its wrapper already
/// ends with (`cannot read x: No such file...` over `No such file...`) is not repeated.
pub fn error_text(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let s = cause.to_string();
        if s.is_empty() || out.ends_with(&s) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&s);
    }
    out
}

/// Fills `fly`'s and `demo`'s options from the settings file where neither the command line nor
/// the environment set them (`m`: the whole command line's matches).
pub fn apply_settings(
    cli: &mut crate::cli::Cli,
    m: &clap::ArgMatches,
) -> Result<(), crate::settings::SettingsError> {
    use crate::cli::Cmd;
    use crate::settings;
    if !matches!(cli.command, Cmd::Fly(_) | Cmd::Demo(_)) {
        return Ok(());
    }
    let file = settings::find(
        cli.config.as_deref(),
        std::path::Path::new("."),
        settings::config_dir().as_deref(),
    )?;
    match (&mut cli.command, m.subcommand()) {
        (Cmd::Fly(a), Some(("fly", sub))) => {
            settings::apply(&mut a.flight, Some(&mut a.drone), sub, file.as_ref());
        }
        (Cmd::Demo(a), Some(("demo", sub))) => {
            settings::apply(&mut a.flight, None, sub, file.as_ref());
        }
        _ => {}
    }
    Ok(())
}

/// `tello-yaw config`: the settings `fly` would use with no flags, and where each came from.
pub fn config(config: Option<&std::path::Path>, json: bool) -> anyhow::Result<()> {
    use crate::settings;
    use clap::{CommandFactory, FromArgMatches};
    let file = settings::find(
        config,
        std::path::Path::new("."),
        settings::config_dir().as_deref(),
    )?;
    let m = crate::cli::Cli::command()
        .try_get_matches_from(["tello-yaw", "fly"])
        .context("reading the TELLO_YAW_* environment")?;
    let crate::cli::Cmd::Fly(mut a) = crate::cli::Cli::from_arg_matches(&m)?.command else {
        bail!("internal: `fly` did not parse as fly");
    };
    let sub = m
        .subcommand_matches("fly")
        .context("internal: no fly matches")?;
    let mut eff = settings::apply(&mut a.flight, Some(&mut a.drone), sub, file.as_ref());
    // An unset model is the one the lookup finds.
    for e in eff
        .iter_mut()
        .filter(|e| e.key == "model" && e.value.is_none())
    {
        e.value = Some(resolve_model(&None).display().to_string());
    }
    let file_name = file.as_ref().map(|f| f.path.display().to_string());
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "file": file_name,
                "settings": eff,
            }))?
        );
    } else {
        println!(
            "settings file: {}",
            file_name
                .as_deref()
                .unwrap_or("none (./tello-yaw.toml or the config directory)")
        );
        for e in &eff {
            let origin = match (&e.origin, &e.from) {
                (settings::Origin::Default, _) => "default".to_string(),
                (o, Some(f)) => format!("{} {f}", serde_json::to_value(o)?.as_str().unwrap_or("")),
                (o, None) => serde_json::to_value(o)?.as_str().unwrap_or("").to_string(),
            };
            println!(
                "{:<9} {:<24} {origin}",
                e.key,
                e.value.as_deref().unwrap_or("-")
            );
        }
    }
    Ok(())
}

/// A progress bar on stderr for `len` steps of `what`; hidden when stderr is not a terminal or
/// the output is JSON.
pub fn progress_bar(len: u64, what: &str, json: bool) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    let target = if json || !std::io::stderr().is_terminal() {
        indicatif::ProgressDrawTarget::hidden()
    } else {
        indicatif::ProgressDrawTarget::stderr()
    };
    let bar = indicatif::ProgressBar::with_draw_target(Some(len), target);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{prefix} [{bar:32}] {pos}/{len} {per_sec} ETA {eta} {msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(what.to_string());
    bar
}

/// The environment variable that names the default model (below `--model`).
pub const MODEL_ENV: &str = "TELLO_YAW_MODEL";

/// The model to use, first match wins: `--model`, then `TELLO_YAW_MODEL`, then
/// `models/yaw.onnx` in the working directory, then the model built into the binary. The
/// untrained placeholder is never picked: it has to be named.
pub fn resolve_model(flag: &Option<std::path::PathBuf>) -> std::path::PathBuf {
    resolve_model_in(
        flag,
        std::env::var_os(MODEL_ENV).as_deref(),
        std::path::Path::new("."),
    )
}

/// [`resolve_model`] with its environment and working directory passed in.
pub fn resolve_model_in(
    flag: &Option<std::path::PathBuf>,
    env: Option<&std::ffi::OsStr>,
    cwd: &std::path::Path,
) -> std::path::PathBuf {
    if let Some(p) = flag {
        return p.clone();
    }
    if let Some(v) = env.filter(|v| !v.is_empty()) {
        return v.into();
    }
    let local = cwd.join("models/yaw.onnx");
    if local.exists() {
        return if cwd == std::path::Path::new(".") {
            "models/yaw.onnx".into()
        } else {
            local
        };
    }
    crate::model::contract::built_in_path()
}

/// The world of `--world SEED`, if given.
fn world_for(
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
fn place_in_world(server: &SimServer, w: &std::sync::Arc<crate::world::World>) {
    server.with_drone(|d| {
        d.set_pose(crate::closedloop::start_pose(w));
        d.set_collider(Some(crate::closedloop::world_collider(
            w.clone(),
            crate::closedloop::DRONE_RADIUS_CM,
        )));
    });
}

fn sim_video(spec: &str) -> Option<crate::sim::video::VideoSource> {
    match spec {
        "none" => None,
        "test" => Some(crate::sim::video::test_pattern_source()),
        path => Some(crate::sim::video::file_source(path.into())),
    }
}

fn fly_config(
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
        ..ControllerConfig::default()
    };
    controller.validate().map_err(anyhow::Error::msg)?;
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
        log_path,
        mission: f.headless.then(|| crate::app::Mission {
            auto_for: Duration::from_secs_f64(f.auto_for),
        }),
        tui: !f.headless,
        fast_decode: f.fast_decode,
        panic_after: None,
    })
}

fn print_summary(s: &crate::app::FlightSummary, json: bool) -> anyhow::Result<()> {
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
async fn fly_until_signal(cfg: crate::app::FlyConfig) -> anyhow::Result<Flight> {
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

/// `tello-yaw model check`.
pub fn model_check(
    path: Option<std::path::PathBuf>,
    json: bool,
    config: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    // Without a path: the model `fly` would use, the settings file's `model` included (below
    // TELLO_YAW_MODEL, which `resolve_model` reads).
    let path = match path {
        Some(p) => Some(p),
        None if std::env::var_os(MODEL_ENV).is_some_and(|v| !v.is_empty()) => None,
        None => crate::settings::find(
            config,
            std::path::Path::new("."),
            crate::settings::config_dir().as_deref(),
        )?
        .and_then(|f| f.values.model),
    };
    let r = crate::model::commands::model_check(&crate::model::commands::CheckArgs {
        model: resolve_model(&path),
    })?;
    emit(&r, json)?;
    Ok(())
}

/// `tello-yaw completions SHELL`: the completion script on stdout.
pub fn completions(shell: clap_complete::Shell) -> anyhow::Result<()> {
    use clap::CommandFactory;
    let mut cmd = crate::cli::Cli::command();
    let mut script = Vec::new();
    clap_complete::generate(shell, &mut cmd, "tello-yaw", &mut script);
    write_stdout(&script).context("writing the completion script")
}

/// Writes to stdout; a reader that stops early (`| head`) is not an error.
fn write_stdout(bytes: &[u8]) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(bytes).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r,
    }
}

/// `tello-yaw manpage`: the man page (roff) on stdout.
pub fn manpage() -> anyhow::Result<()> {
    use clap::CommandFactory;
    let mut page = Vec::new();
    clap_mangen::Man::new(crate::cli::Cli::command())
        .render(&mut page)
        .context("rendering the man page")?;
    write_stdout(&page).context("writing the man page")
}

/// `tello-yaw predict`.
pub fn predict(a: crate::cli::PredictArgs) -> anyhow::Result<()> {
    let r = crate::model::commands::predict(&crate::model::commands::PredictArgs {
        model: resolve_model(&a.model.model),
        images: a.images,
        crop: crate::model::preprocess::Crop::default(),
    })?;
    emit(&r, a.json)?;
    Ok(())
}

/// End-to-end figures per frame of `bench`: decode + conversion + inference on a stream.
#[derive(Debug, Serialize)]
struct EndToEnd {
    stream: String,
    frames: u64,
    decode_p50_ms: f64,
    convert_p50_ms: f64,
    inference_p50_ms: f64,
    sum_p50_ms: f64,
    pipelined_fps: f64,
}

/// `tello-yaw bench`: the paper's protocol on the model, then decode + preprocess + inference per
/// frame on a stream (`--stream`, or 90 generated frames shaped like the drone's).
pub fn bench(a: crate::cli::BenchArgs) -> anyhow::Result<()> {
    if a.train {
        return bench_train(&a);
    }
    if a.runs < 2 {
        usage!("--runs must be at least 2 (the first is a warm-up)");
    }
    let model = resolve_model(&a.model.model);
    let mut args = crate::model::commands::BenchArgs::paper(model.clone());
    args.runs = a.runs;
    let r = crate::model::commands::bench(&args)?;
    let (stream, temp) = match &a.stream {
        Some(p) => (p.clone(), None),
        None => {
            let p =
                std::env::temp_dir().join(format!("tello-yaw-bench-{}.h264", std::process::id()));
            make_stream(crate::cli::MakeStreamArgs {
                out: p.clone(),
                frames: 90,
                preset: "veryfast".into(),
                bitrate: 2500,
                quiet: true,
            })?;
            (p.clone(), Some(p))
        }
    };
    let rep = crate::replay::replay(&crate::replay::ReplayConfig {
        file: stream.clone(),
        model: Some(model),
        realtime: false,
        rows: None,
        fast_decode: false,
        scaler: None,
        decode_threads: 1,
    });
    if let Some(t) = temp {
        let _ = std::fs::remove_file(t);
    }
    let rep = rep?;
    let inf = rep.inference.map_or(0.0, |i| i.p50_ms);
    let e2e = EndToEnd {
        stream: stream.display().to_string(),
        frames: rep.frames_decoded,
        decode_p50_ms: rep.decode.p50_ms,
        convert_p50_ms: rep.convert.p50_ms,
        inference_p50_ms: inf,
        sum_p50_ms: rep.decode.p50_ms + rep.convert.p50_ms + inf,
        pipelined_fps: rep.fps,
    };
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "inference": r, "end_to_end": e2e })
            )?
        );
    } else {
        println!("{r}");
        println!(
            "end to end per frame ({} frames of {}): decode {:.2} + convert {:.2} + inference {:.2} = {:.2} ms (p50s); {:.0} frames/s pipelined",
            e2e.frames, e2e.stream, e2e.decode_p50_ms, e2e.convert_p50_ms, e2e.inference_p50_ms, e2e.sum_p50_ms, e2e.pipelined_fps
        );
    }
    Ok(())
}

/// `tello-yaw replay`.
pub fn replay(a: crate::cli::ReplayArgs) -> anyhow::Result<()> {
    let name = a
        .file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    if name.ends_with(".jsonl") && !name.ends_with(".h264.jsonl") {
        // A flight log: re-run the controller on its predictions and compare the decisions.
        let r = crate::flightlog::rerun_controller(&a.file)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&r)?);
        } else {
            println!(
                "{}: {} Auto decisions re-run, {} identical to the flight's",
                a.file.display(),
                r.decisions,
                r.identical
            );
            if let Some((seq, logged, now)) = r.first_mismatch {
                println!("  first difference at frame {seq}: logged rc {logged:?}, re-run {now:?}");
            }
        }
        if r.identical != r.decisions {
            bail!("the re-run differs from the flight");
        }
        return Ok(());
    }
    let model = (!a.no_model).then(|| resolve_model(&a.model.model));
    if let Some(m) = &model {
        // A recording is the Tello's camera: say when the model's views do not match it.
        if let Ok((_, c)) = crate::model::contract::load(m) {
            for w in c
                .warnings
                .iter()
                .filter(|w| w.starts_with("camera mismatch"))
            {
                eprintln!("warning: {w}");
            }
        }
    }
    let cfg = crate::replay::ReplayConfig {
        model,
        file: a.file,
        realtime: a.realtime,
        rows: a.rows,
        fast_decode: a.fast_decode,
        scaler: a.scaler,
        decode_threads: a
            .decode_threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get().min(4)))
            .clamp(1, 16),
    };
    let r = crate::replay::replay(&cfg)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "{}: {} access units, {} decoded, {} decode errors, {} skipped before the first IDR",
            r.file, r.frames_read, r.frames_decoded, r.decode_errors, r.skipped_before_idr
        );
        println!(
            "  {}x{}, decode p50 {:.2} ms p99 {:.2} ms, convert p50 {:.3} ms, to model input p50 \
             {:.2} ms, {:.0} frames/s",
            r.width,
            r.height,
            r.decode.p50_ms,
            r.decode.p99_ms,
            r.convert.p50_ms,
            r.to_input.p50_ms,
            r.fps
        );
        if let Some(i) = r.inference {
            println!(
                "  inference p50 {:.2} ms p99 {:.2} ms, {} predictions, mean heading {:.1}°{}",
                i.p50_ms,
                i.p99_ms,
                r.predictions,
                r.mean_heading_deg.unwrap_or(f64::NAN),
                if r.model_trained == Some(false) {
                    " (UNTRAINED model: meaningless)"
                } else {
                    ""
                }
            );
        }
    }
    Ok(())
}

/// `tello-yaw make-stream`.
pub fn make_stream(a: crate::cli::MakeStreamArgs) -> anyhow::Result<()> {
    use crate::video::encode::{test_pattern, EncoderConfig, H264Encoder};
    use std::io::Write;
    if a.frames == 0 || a.frames > 100_000 {
        usage!("--frames must be within 1..=100000");
    }
    let cfg = EncoderConfig {
        preset: a.preset.clone(),
        bitrate_kbps: a.bitrate,
        ..EncoderConfig::default()
    };
    let (w, h) = (cfg.width, cfg.height);
    let mut enc = H264Encoder::new(cfg).context("opening libx264")?;
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&a.out).with_context(|| format!("creating {}", a.out.display()))?,
    );
    let mut bytes = 0usize;
    for i in 0..a.frames {
        let au = enc.encode_rgb(&test_pattern(i, w, h), w, h)?;
        bytes += au.len();
        out.write_all(&au)?;
    }
    out.flush()?;
    let kbps = bytes as f64 * 8.0 / (a.frames as f64 / 30.0) / 1000.0;
    println!(
        "{}: {} frames, {} bytes, {:.0} kbit/s at 30 fps",
        a.out.display(),
        a.frames,
        bytes,
        kbps
    );
    Ok(())
}

/// `tello-yaw views`.
pub fn views(a: crate::cli::ViewsArgs) -> anyhow::Result<()> {
    use std::io::IsTerminal;
    let back_mapping: crate::dataset::labels::BackMapping = a
        .back_mapping
        .parse()
        .map_err(|e| anyhow::anyhow!("--back-mapping: {e}"))?;
    if a.yaws.is_empty() && a.sample.is_none() {
        usage!("give at least one --yaw DEG or --sample N");
    }
    let args = crate::dataset::views::ViewsArgs {
        inputs: a.inputs,
        out: a.out,
        yaws_deg: a.yaws,
        sample: a.sample,
        back: a.back,
        back_mapping,
        pitch_deg: a.pitch,
        fov_deg: a.fov,
        size: a.size,
        resize: a.resize,
        frame_step: a.frame_step,
        max_frames: a.max_frames,
        seed: a.seed,
        ..crate::dataset::views::ViewsArgs::default()
    };
    let show = !a.json && std::io::stderr().is_terminal();
    let mut progress = |p: &crate::dataset::views::ViewsProgress| {
        if show {
            let done = p.inputs_done as f64 / p.inputs_total.max(1) as f64;
            let bar = "#".repeat((done * 30.0) as usize);
            eprint!(
                "\r[{bar:<30}] {}/{} inputs, {} frames, {} views",
                p.inputs_done, p.inputs_total, p.frames, p.views
            );
        }
    };
    let r = crate::dataset::views::run_views_with_progress(&args, &mut progress)?;
    if show {
        eprintln!();
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "{} views from {} frames of {}/{} inputs -> {} (labels: {})",
            r.views,
            r.frames,
            r.inputs_ok,
            r.inputs,
            r.out_dir.display(),
            r.labels_csv.display()
        );
        for s in &r.skipped {
            println!("  skipped {}: {}", s.path.display(), s.reason);
        }
    }
    if r.inputs_ok == 0 {
        bail!("no input could be read");
    }
    Ok(())
}

/// `tello-yaw world ...`.
pub fn world(c: crate::cli::WorldCmd) -> anyhow::Result<()> {
    use crate::cli::WorldCmd;
    use crate::closedloop::record;
    use crate::world::{render, Camera, World};
    match c {
        WorldCmd::Record {
            seed,
            family,
            condition,
            geometry,
            per_station,
            out,
            frames,
            width,
            split,
            preview,
            lookahead,
            lateral,
        } => {
            let geometry = geometry.unwrap_or_else(|| {
                if family == crate::world::Family::Maze {
                    "paper".into()
                } else {
                    "flight".into()
                }
            });
            if geometry == "flight" {
                use crate::closedloop::views;
                let t0 = std::time::Instant::now();
                let bar = progress_bar(0, "route cm", false);
                let set = views::record_views_with_progress(
                    &views::ViewRecordConfig {
                        seed,
                        family,
                        condition,
                        out: out.clone(),
                        split,
                        per_station,
                        ..views::ViewRecordConfig::default()
                    },
                    &|done, total| {
                        bar.set_length(total);
                        bar.set_position(done);
                    },
                );
                bar.finish_and_clear();
                let set = set?;
                let dir = out.join(views::set_dir_name(family.resolve(seed), seed));
                set.save(&dir)?;
                println!(
                    "{}: {} views at {:.1}° ({} / {}, {} {}), {:.1} s",
                    dir.display(),
                    set.len(),
                    set.meta.view_fov_deg,
                    set.meta.origin,
                    set.meta.split,
                    set.meta.family,
                    set.meta.condition,
                    t0.elapsed().as_secs_f64()
                );
                return Ok(());
            }
            if geometry != "paper" {
                usage!("--geometry must be paper or flight, got {geometry}");
            }
            if family != crate::world::Family::Maze || condition.is_some() {
                usage!(
                    "--geometry paper records the maze family only (its recovery paths and \
                     manifest layout); use --geometry flight for tunnel, rooms and hall"
                );
            }
            let r = record::record(&record::RecordConfig {
                seed,
                out,
                frames,
                width,
                split,
                preview,
                lookahead_cm: lookahead,
                lateral_cm: lateral,
            })?;
            for s in &r.sources {
                println!(
                    "{}: {} frames {}x{}, {} / {}",
                    s.path, s.frames, s.width, s.height, s.kind, s.split
                );
            }
            println!(
                "manifest {} (path {:.1} m, {:.1} s)",
                r.manifest,
                r.path_cm / 100.0,
                r.seconds
            );
        }
        WorldCmd::Render {
            seed,
            family,
            condition,
            kind,
            out,
            at,
            width,
        } => {
            let w = World::generate_in(family, condition, seed)
                .with_context(|| format!("generating world {seed}"))?;
            let p = w.path.point_at(at);
            let cam = Camera {
                x: p[0],
                y: p[1],
                z: crate::closedloop::FLIGHT_HEIGHT_CM,
                yaw: w.path.heading_at(at),
            };
            match kind.as_str() {
                "equirect" => {
                    let ew = width.unwrap_or(1024);
                    record::save_png(&out, &render::equirect(&w, &cam, ew, ew / 2), ew, ew / 2)?;
                }
                "front" => {
                    let fw = width.unwrap_or(960);
                    let fh = fw * 3 / 4;
                    let img = render::perspective(&w, &cam, fw, fh, crate::world::TELLO_HFOV_DEG);
                    record::save_png(&out, &img, fw, fh)?;
                }
                "map" => {
                    record::trajectory_plot(&w, &[], 4)
                        .save(&out)
                        .with_context(|| format!("writing {}", out.display()))?;
                }
                k => usage!("--kind must be equirect, front or map, got {k}"),
            }
            println!("{}", out.display());
        }
        WorldCmd::Bench { seed, frames, json } => {
            let r = crate::closedloop::bench(seed, frames.max(1))?;
            emit(&r, json)?;
        }
    }
    Ok(())
}

/// `tello-yaw bench-views`: prints a JSON report.
#[cfg(feature = "train")]
fn bench_train(a: &crate::cli::BenchArgs) -> anyhow::Result<()> {
    // Candle's matrix products read this on every call; one thread each, so that --threads is
    // the number of cores the step uses (what `train` does too).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let threads = a.threads.map_or_else(
        || std::thread::available_parallelism().map_or(1, usize::from),
        usize::from,
    );
    crate::train::keep_freed_memory();
    let r = crate::train::bench::bench_train(&crate::train::bench::TrainBenchConfig {
        variant: a.variant.clone(),
        batch: usize::from(a.batch),
        threads,
        steps: a.steps as usize,
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("{r}");
    }
    Ok(())
}

#[cfg(not(feature = "train"))]
fn bench_train(_a: &crate::cli::BenchArgs) -> anyhow::Result<()> {
    bail!("this build has no training (built without the `train` feature)")
}

pub fn bench_views(_a: crate::cli::BenchViewsArgs) -> anyhow::Result<()> {
    let r = crate::dataset::bench::bench_views(&crate::dataset::bench::BenchConfig::default())?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

/// `tello-yaw sim-eval`.
pub fn sim_eval(a: crate::cli::SimEvalArgs) -> anyhow::Result<()> {
    use crate::closedloop::eval::{run_with_progress, EvalConfig, Outcome, Policy};
    let policy = match a.policy.as_str() {
        "model" => Policy::Model(resolve_model(&a.model.model)),
        "straight" => Policy::Straight,
        "oracle" => Policy::Oracle,
        "random" => Policy::Random,
        p => usage!("--policy must be model, straight, oracle or random, got {p}"),
    };
    if !(1..=100).contains(&a.speed) {
        usage!("--speed must be within 1..=100, got {}", a.speed);
    }
    if !(a.hfov > 10.0 && a.hfov < 170.0) {
        usage!("--hfov must be within (10, 170) degrees, got {}", a.hfov);
    }
    let mut cfg = EvalConfig {
        worlds: a.worlds,
        seed: a.seed,
        starts: a.starts,
        policy,
        hfov_deg: a.hfov,
        keep_trajectories: a.plots.is_some(),
        family: a.family,
        condition: a.condition,
        latency_ms: a.latency,
        drift_cm_s: a.drift,
        threads: a.threads,
        collect: a.collect.clone(),
        continue_after_bump: a.continue_after_bump,
        ..EvalConfig::default()
    };
    cfg.controller.forward = a.speed;
    cfg.controller.gain = a.gain;
    if let Policy::Model(p) = &cfg.policy {
        let (_, c) = crate::model::contract::load(p)
            .with_context(|| format!("loading model {}", p.display()))?;
        if let Some(w) = crate::model::contract::camera_mismatch(&c.contract, f64::from(a.hfov)) {
            eprintln!("warning: {w}");
        }
    }
    let bar = progress_bar(
        (a.worlds as u64).saturating_mul(a.starts as u64),
        "flights",
        a.json,
    );
    let r = run_with_progress(&cfg, &|done, _| bar.set_position(done as u64));
    bar.finish_and_clear();
    let r = r?;
    if let Some(dir) = &a.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for k in 0..a.worlds {
            let seed = a.seed + k as u64;
            let flights: Vec<(Vec<[f32; 2]>, bool)> = r
                .rows
                .iter()
                .filter(|row| row.world == seed)
                .map(|row| (row.trajectory.clone(), row.outcome == Outcome::Collision))
                .collect();
            let w = crate::world::World::generate_in(a.family, a.condition, seed)?;
            let path = dir.join(format!("world-{seed}-{}.png", r.policy));
            crate::closedloop::record::trajectory_plot(&w, &flights, 3)
                .save(&path)
                .with_context(|| format!("writing {}", path.display()))?;
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("world  start_m  path_m  outcome    secs  flown_m  head_mae  yaw_mae");
        for row in &r.rows {
            println!(
                "{:5}  {:7.1}  {:6.1}  {:9}  {:5.1}  {:7.1}  {:8.1}  {:7.1}",
                row.world,
                row.start_s_cm / 100.0,
                row.path_cm / 100.0,
                format!("{:?}", row.outcome).to_lowercase(),
                row.seconds,
                row.distance_cm / 100.0,
                row.heading_mae_deg,
                row.yaw_vs_path_mae_deg
            );
        }
        println!(
            "policy {} ({} / {}): {} flights in {} worlds, success {:.1} % (95 % CI {:.1}-{:.1}), \
             collisions {}, timeouts {}, mean distance before failure {}, heading MAE {:.1}°, \
             yaw-vs-path MAE {:.1}°",
            r.policy,
            r.family,
            r.condition,
            r.flights,
            r.worlds,
            100.0 * r.success_rate,
            100.0 * r.success_ci95[0],
            100.0 * r.success_ci95[1],
            r.collisions,
            r.timeouts,
            r.mean_distance_before_failure_cm
                .map_or("-".into(), |d| format!("{:.1} m", d / 100.0)),
            r.heading_mae_deg,
            r.yaw_vs_path_mae_deg
        );
        println!(
            "  {:.0} virtual s in {:.1} wall s ({:.0}x real time)",
            r.virtual_seconds, r.wall_seconds, r.speedup
        );
    }
    Ok(())
}

/// `tello-yaw train`: one run per seed, each in `OUT/seed-N` when several.
pub fn train(a: crate::cli::TrainArgs) -> anyhow::Result<()> {
    #[cfg(not(feature = "train"))]
    {
        let _ = a;
        bail!("this binary was built without the `train` feature (rebuild with default features)");
    }
    #[cfg(feature = "train")]
    {
        use crate::train::{Recipe, TrainConfig, Variant};
        crate::train::keep_freed_memory();
        let variant = Variant::parse(&a.variant)?;
        let mut recipe = Recipe::by_name(&a.recipe)?;
        if let Some(e) = a.epochs {
            recipe.epochs = e;
        }
        if let Some(b) = a.batch {
            recipe.batch = b;
        }
        if let Some(lr) = a.lr {
            recipe.lr = lr;
        }
        let back = crate::dataset::BackMapping::ALL
            .into_iter()
            .find(|m| m.as_str() == a.back_mapping)
            .with_context(|| {
                format!(
                    "unknown back mapping {:?} (rotate, mirror, paper)",
                    a.back_mapping
                )
            })?;
        if a.threads > 1 && std::env::var_os("RAYON_NUM_THREADS").is_none() {
            // Parallelism comes from micro-batches; keep candle's matmuls single-threaded.
            std::env::set_var("RAYON_NUM_THREADS", "1");
        }
        let mut summaries = Vec::new();
        for k in 0..a.seeds.max(1) {
            let seed = a.seed + k;
            let out = if a.seeds > 1 {
                a.out.join(format!("seed-{seed}"))
            } else {
                a.out.clone()
            };
            let first = a.data.first().cloned().context("--data is required")?;
            let mut cfg = TrainConfig::new(first, variant, recipe.clone(), seed, out);
            cfg.extra_data = a.data.iter().skip(1).cloned().collect();
            cfg.resume = a.resume;
            cfg.threads = a.threads.max(1);
            cfg.beta_deg = a.beta;
            cfg.generator.back_mapping = back;
            if let Some(v) = a.views_per_frame {
                cfg.generator.views_per_frame = v;
            }
            if let Some(f) = a.frame_step {
                cfg.generator.frame_step = f;
            }
            if let Some(f) = a.fov {
                cfg.generator.fov_deg = f;
            }
            eprintln!(
                "training {} seed {seed}: {}",
                variant.name(),
                recipe.describe_for(crate::closedloop::views::has_view_sets(&cfg.data))
            );
            let s = crate::train::train(&cfg, &mut |line| eprintln!("{line}"))
                .with_context(|| format!("training {} seed {seed}", variant.name()))?;
            if let Some(t) = &s.test {
                println!(
                    "seed {seed}: test RMSE {:.4} ({:.2}°) MAE {:.4} ({:.2}°) R² {:.4}",
                    t.rmse, t.rmse_deg, t.mae, t.mae_deg, t.r2
                );
            }
            if let Some(c) = &s.test_class3 {
                println!(
                    "seed {seed}: test 3-class accuracy {:.4} (β {}°)",
                    c.accuracy, c.beta_deg
                );
            }
            match &s.model {
                Some(m) => println!("model: {}", m.display()),
                None => println!("weights: {}", s.weights.display()),
            }
            summaries.push(s);
        }
        if summaries.len() > 1 {
            let p = a.out.join("runs.json");
            std::fs::write(&p, serde_json::to_string_pretty(&summaries)? + "\n")
                .with_context(|| format!("writing {}", p.display()))?;
            println!("all runs: {}", p.display());
        }
        Ok(())
    }
}

/// `tello-yaw eval`.
pub fn eval(a: crate::cli::EvalArgs) -> anyhow::Result<()> {
    let mut cfg = crate::eval::EvalConfig {
        beta_deg: a.beta,
        include_manual: a.include_manual,
        plots: a.plots.clone(),
        ..Default::default()
    };
    if let Some(v) = a.views_per_frame {
        cfg.generator.views_per_frame = v;
    }
    let mut reports = Vec::new();
    for m in &a.models {
        reports.push(
            crate::eval::evaluate_model(m, &a.data, &cfg)
                .with_context(|| format!("evaluating {}", m.display()))?,
        );
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        for r in &reports {
            println!("{}\n", crate::eval::report_markdown(r));
        }
        if reports.len() > 1 {
            println!("## Table II\n\n{}", crate::eval::table_ii(&reports));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::{Path, PathBuf};

    #[test]
    fn errors_say_each_cause_once() {
        let missing = std::fs::read("/nonexistent/tello-yaw").unwrap_err();
        let os = missing.to_string();
        let e = anyhow::Error::new(crate::model::ModelError::io(
            Path::new("/nonexistent/tello-yaw"),
            missing,
        ));
        let text = error_text(&e);
        assert_eq!(text.matches(&os).count(), 1, "{text}");
        assert!(text.contains("/nonexistent/tello-yaw"), "{text}");
        // A context that adds something keeps the whole chain.
        let e = e.context("loading model x");
        let text = error_text(&e);
        assert!(text.starts_with("loading model x: "), "{text}");
        assert_eq!(text.matches(&os).count(), 1, "{text}");
    }

    #[test]
    fn model_lookup_order_is_flag_env_working_directory_built_in() {
        let empty = std::env::temp_dir().join(format!("tello-yaw-lookup-{}", std::process::id()));
        let with_models = empty.join("with");
        std::fs::create_dir_all(with_models.join("models")).unwrap();
        std::fs::write(with_models.join("models/yaw.onnx"), b"x").unwrap();
        let flag = Some(PathBuf::from("mine.onnx"));
        let env = Some(std::ffi::OsStr::new("env.onnx"));
        // The flag beats everything.
        assert_eq!(
            resolve_model_in(&flag, env, &with_models),
            PathBuf::from("mine.onnx")
        );
        // Then the environment.
        assert_eq!(
            resolve_model_in(&None, env, &with_models),
            PathBuf::from("env.onnx")
        );
        // An empty variable counts as unset.
        let blank = Some(std::ffi::OsStr::new(""));
        assert_eq!(
            resolve_model_in(&None, blank, &with_models),
            with_models.join("models/yaw.onnx")
        );
        // Then ./models/yaw.onnx.
        assert_eq!(
            resolve_model_in(&None, None, &with_models),
            with_models.join("models/yaw.onnx")
        );
        // Then the built-in model, never the untrained placeholder.
        let bare = empty.join("bare");
        std::fs::create_dir_all(&bare).unwrap();
        std::fs::write(bare.join("yaw-untrained.onnx"), b"x").unwrap();
        let p = resolve_model_in(&None, None, &bare);
        assert!(crate::model::contract::is_built_in(&p), "{}", p.display());
        assert!(crate::model::contract::is_built_in(Path::new(
            &resolve_model_in(&Some("built-in".into()), None, &bare)
        )));
        let _ = std::fs::remove_dir_all(&empty);
    }
}
