//! Headless flights against the simulator, all under tokio's paused clock: with its H.264 test
//! stream (the mission with its prediction coverage and flight log, the sign convention; the
//! encoder, the decoder and the network run as blocking tasks, during which virtual time stands
//! still), and without video (the shutdown order on cancel and on a panic, a whole flight with
//! the rc rate, an override and a state blackout). Deterministic: the same decisions on every
//! run, however loaded the machine.

use std::path::PathBuf;
use std::time::Duration;

use tello_yaw::app::{fly, FlyConfig, Mission};
use tello_yaw::control::{ArbiterConfig, ControllerConfig};
use tello_yaw::link::{LinkConfig, VideoReader};
use tello_yaw::sim::video::test_pattern_source;
use tello_yaw::sim::{Phase, SimConfig, SimServer};
use tokio_util::sync::CancellationToken;

fn model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/yaw-untrained.onnx")
}

async fn sim() -> SimServer {
    sim_with(SimConfig {
        takeoff_time: Duration::from_millis(300),
        land_time: Duration::from_millis(300),
        ..SimConfig::default()
    })
    .await
}

/// A simulator on loopback streaming the test pattern, with `port`-settable client ports.
pub(crate) async fn sim_with(cfg: SimConfig) -> SimServer {
    spawn_sim(cfg, Some(test_pattern_source())).await
}

/// A simulator without video: flights without pictures.
pub(crate) async fn sim_without_video(cfg: SimConfig) -> SimServer {
    spawn_sim(cfg, None).await
}

async fn spawn_sim(cfg: SimConfig, video: Option<tello_yaw::sim::video::VideoSource>) -> SimServer {
    // Nothing may go to the real default ports of this machine from a test.
    let cfg = SimConfig {
        state_port: 1,
        video_port: 1,
        ..cfg
    };
    SimServer::spawn("127.0.0.1:0".parse().unwrap(), cfg, video)
        .await
        .unwrap()
}

/// A link to `sim` whose video is read by a task: under paused time the pictures arrive at the
/// virtual instant they are sent.
pub(crate) fn paused_link(sim: &SimServer) -> LinkConfig {
    LinkConfig {
        video_reader: VideoReader::Task,
        ..LinkConfig::loopback(sim.addr())
    }
}

fn config(sim: &SimServer, auto_for: Duration, log: Option<PathBuf>) -> FlyConfig {
    FlyConfig {
        link: paused_link(sim),
        model: model(),
        controller: ControllerConfig::default(),
        arbiter: ArbiterConfig::default(),
        rc_hz: 30.0,
        steering: Default::default(),
        log_path: log,
        mission: Some(Mission { auto_for }),
        tui: false,
        fast_decode: false,
        panic_after: None,
        headings: None,
    }
}

/// The commands the simulator received after the last `rc` with a non-zero stick.
fn tail_after_motion(sim: &SimServer) -> Vec<String> {
    let h: Vec<String> = sim.with_drone(|d| d.history().map(|(_, c)| c.clone()).collect());
    let last_moving = h
        .iter()
        .rposition(|c| c.starts_with("rc ") && c != "rc 0 0 0 0")
        .unwrap_or(0);
    h[last_moving + 1..].to_vec()
}

#[tokio::test(start_paused = true)]
async fn headless_mission_flies_auto_and_lands() {
    let sim = sim().await;
    let dir = std::env::temp_dir().join(format!("tello-yaw-it-{}", std::process::id()));
    let log = dir.join("flight.jsonl");
    let summary = fly(
        config(&sim, Duration::from_secs(4), Some(log.clone())),
        CancellationToken::new(),
    )
    .await
    .unwrap();
    assert_eq!(summary.ended_by, "mission complete");
    assert!(summary.landed);
    assert_eq!(sim.snapshot().phase, Phase::Ground);
    assert!(summary.frames_decoded >= 60, "{summary:?}");
    assert!(summary.predicted_fraction >= 0.9, "{summary:?}");
    assert!(summary.auto_seconds >= 3.5, "{summary:?}");

    // The log: versioned and complete (the rc rate is checked under paused time, below).
    let lines = tello_yaw::flightlog::read(&log).unwrap();
    assert_eq!(lines[0]["type"], "header");
    assert_eq!(lines[0]["version"], 3);
    assert_eq!(lines.last().unwrap()["type"], "summary");
    let frames = lines.iter().filter(|l| l["type"] == "frame").count() as u64;
    assert!(frames * 10 >= summary.frames_decoded * 9);
    let auto_rows = lines
        .iter()
        .filter(|l| l["type"] == "control" && l["mode"] == "Auto")
        .count();
    assert!(auto_rows > 60);
    assert!(lines.iter().any(|l| l["type"] == "link"
        && l["event"]["kind"] == "reply"
        && l["event"]["command"] == "land"));
    // The log is enough to re-run the flight and get the same decisions.
    let rerun = tello_yaw::flightlog::rerun(&log).unwrap();
    assert!(rerun.decisions > 60 && rerun.commands >= 2, "{rerun:?}");
    assert_eq!(rerun.identical, rerun.decisions, "{rerun:?}");
    let _ = std::fs::remove_dir_all(dir);
    sim.shutdown().await;
}

/// Under paused time a flight with video is a function of its inputs: the same mission flown
/// twice against fresh simulators sends the same `rc` at the same virtual times, for the same
/// frames, with the same controller terms.
#[tokio::test(start_paused = true)]
async fn a_video_flight_repeats_exactly() {
    let dir = std::env::temp_dir().join(format!("tello-yaw-repeat-{}", std::process::id()));
    let mut runs = Vec::new();
    for run in 0..2 {
        let sim = sim().await;
        let log = dir.join(format!("flight-{run}.jsonl"));
        let summary = fly(
            config(&sim, Duration::from_secs(3), Some(log.clone())),
            CancellationToken::new(),
        )
        .await
        .unwrap();
        assert!(summary.frames_decoded >= 60, "{summary:?}");
        let controls: Vec<serde_json::Value> = tello_yaw::flightlog::read(&log)
            .unwrap()
            .into_iter()
            .filter(|l| l["type"] == "control")
            .collect();
        assert!(
            controls
                .iter()
                .filter(|l| !l["frame_seq"].is_null())
                .count()
                > 60,
            "rc sent for predictions"
        );
        runs.push(controls);
        sim.shutdown().await;
    }
    assert_eq!(runs[0].len(), runs[1].len());
    for (a, b) in runs[0].iter().zip(&runs[1]) {
        assert_eq!(a, b);
    }
    let _ = std::fs::remove_dir_all(dir);
}

async fn sim_paused() -> SimServer {
    sim_without_video(SimConfig {
        takeoff_time: Duration::from_millis(300),
        land_time: Duration::from_millis(300),
        ..SimConfig::default()
    })
    .await
}

/// [`config`] for a flight without pictures: no landing for their lack.
fn config_paused(sim: &SimServer, auto_for: Duration) -> FlyConfig {
    let mut cfg = config(sim, auto_for, None);
    cfg.arbiter.land_after_no_video = None;
    cfg
}

#[tokio::test(start_paused = true)]
async fn cancel_sends_hover_then_land() {
    let sim = sim_paused().await;
    let cancel = CancellationToken::new();
    let c = cancel.clone();
    let flight = tokio::spawn(fly(config_paused(&sim, Duration::from_secs(60)), c));
    // Wait for Auto in the air, then pull the plug (what Ctrl-C does).
    let t0 = tokio::time::Instant::now();
    while sim.snapshot().phase != Phase::Flying && t0.elapsed() < Duration::from_secs(10) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    cancel.cancel();
    let summary = flight.await.unwrap().unwrap();
    assert_eq!(summary.ended_by, "cancelled");
    let tail = tail_after_motion(&sim);
    let hover = tail
        .iter()
        .position(|c| c == "rc 0 0 0 0")
        .expect("rc 0 0 0 0 after the last motion");
    let land = tail
        .iter()
        .position(|c| c == "land")
        .expect("land after it");
    assert!(hover < land, "{tail:?}");
    assert_eq!(sim.snapshot().phase, Phase::Ground);
    sim.shutdown().await;
}

#[tokio::test(start_paused = true)]
async fn panic_in_control_loop_still_lands() {
    let sim = sim_paused().await;
    let mut cfg = config_paused(&sim, Duration::from_secs(60));
    cfg.panic_after = Some(Duration::from_secs(3));
    let r = fly(cfg, CancellationToken::new()).await;
    assert!(r.is_err(), "a panicking flight reports an error");
    let tail = tail_after_motion(&sim);
    let hover = tail
        .iter()
        .position(|c| c == "rc 0 0 0 0")
        .expect("rc 0 0 0 0");
    let land = tail.iter().position(|c| c == "land").expect("land");
    assert!(hover < land, "{tail:?}");
    assert_eq!(sim.snapshot().phase, Phase::Ground);
    sim.shutdown().await;
}

/// A network that always answers heading `t`: all weights 0, the head's bias atanh((t - 90)/60).
fn constant_model(dir: &std::path::Path, t: f32) -> PathBuf {
    use tello_yaw::model::contract::ModelContract;
    use tello_yaw::model::onnx::{write_model, Activation, TrailNetWeights};
    let mut w = TrailNetWeights::seeded_uniform(Activation::Tanh, 1, 0.0);
    w.fc2_bias = vec![((t - 90.0) / 60.0).atanh()];
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join(format!("constant-{t}.onnx"));
    write_model(&path, &w, ModelContract::paper_defaults("")).unwrap();
    path
}

/// The whole chain's sign convention, in the simulator: a way out on the right (t < 90) must turn
/// the drone clockwise (yaw grows), on the left counter-clockwise.
#[tokio::test(start_paused = true)]
async fn direction_convention_end_to_end() {
    let dir = std::env::temp_dir().join(format!("tello-yaw-dir-{}", std::process::id()));
    for (t, clockwise) in [(60.0f32, true), (120.0, false)] {
        let sim = sim().await;
        let log = dir.join(format!("flight-{t}.jsonl"));
        let mut cfg = config(&sim, Duration::from_secs(3), Some(log.clone()));
        cfg.model = constant_model(&dir, t);
        let summary = fly(cfg, CancellationToken::new()).await.unwrap();
        // The rate-limited ramp depends on frame times: the re-run from the log must match it.
        let rerun = tello_yaw::flightlog::rerun(&log).unwrap();
        assert!(
            rerun.decisions > 40 && rerun.identical == rerun.decisions,
            "{rerun:?}"
        );
        assert!(summary.auto_seconds >= 2.5, "{summary:?}");
        let yaw = sim.snapshot().pose.yaw;
        if clockwise {
            assert!(yaw > 30.0, "t = {t}: expected a clockwise turn, yaw {yaw}");
        } else {
            assert!(
                yaw < -30.0,
                "t = {t}: expected a counter-clockwise turn, yaw {yaw}"
            );
        }
        sim.shutdown().await;
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// A whole flight, `fly`'s own code against the UDP simulator, under tokio's paused clock: the
/// link, the control loop, the flight state machine and the simulated drone all keep virtual
/// time, so 25 s of flight take a fraction of that and the same decisions come out every run.
/// Takeoff, Auto, a stick override, Auto again, a 3 s state blackout (hover, then back), land.
/// No video (frame decoding runs in real time on its own threads): Auto holds for it, which is
/// what the arbiter does in flight without pictures.
#[tokio::test(start_paused = true)]
async fn a_whole_flight_under_paused_time() {
    use tello_yaw::control::{Operator, Stick};
    use tello_yaw::ui::keymap::Action as Key;
    let faults = tello_yaw::sim::FaultSpec::parse("state-blackout=8s+3s").unwrap();
    let sim = SimServer::spawn(
        "127.0.0.1:0".parse().unwrap(),
        SimConfig {
            takeoff_time: Duration::from_secs(2),
            land_time: Duration::from_secs(2),
            faults,
            ..SimConfig::default()
        },
        None,
    )
    .await
    .unwrap();
    let dir = std::env::temp_dir().join(format!("tello-yaw-paused-{}", std::process::id()));
    let log = dir.join("flight.jsonl");
    let mut cfg = config(&sim, Duration::from_secs(20), Some(log.clone()));
    cfg.arbiter.land_after_no_video = None;
    let (keys, rx) = tokio::sync::mpsc::channel(8);
    let start = tokio::time::Instant::now();
    let wall = std::time::Instant::now();
    let flight = tokio::spawn(tello_yaw::app::fly_report_with_keys(
        cfg,
        CancellationToken::new(),
        Some(rx),
    ));
    tokio::time::sleep(Duration::from_secs(5)).await;
    keys.send(Key::Fly(Operator::Manual(Stick::YawLeft)))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_secs(1)).await;
    keys.send(Key::Fly(Operator::ToggleAuto)).await.unwrap();
    let (summary, result) = flight.await.unwrap().unwrap();
    result.unwrap();
    assert_eq!(summary.ended_by, "mission complete", "{summary:?}");
    assert!(summary.landed);
    assert_eq!(sim.snapshot().phase, Phase::Ground);
    assert!(tokio::time::Instant::now() - start >= Duration::from_secs(22));
    // Virtual time: far less wall time than flight time (a loose bound, not a rate).
    assert!(
        wall.elapsed() < Duration::from_secs(20),
        "{:?}",
        wall.elapsed()
    );
    let lines = tello_yaw::flightlog::read(&log).unwrap();
    let notes: Vec<&str> = lines
        .iter()
        .filter(|l| l["type"] == "note")
        .filter_map(|l| l["text"].as_str())
        .collect();
    for want in [
        "override",
        "LINK LOST",
        "link back",
        "phase: Landing -> Grounded",
    ] {
        assert!(notes.iter().any(|n| n.contains(want)), "{want}: {notes:?}");
    }
    // Without pictures the rc goes out at the configured 30 Hz throughout; on virtual time the
    // rate is exact up to the timer's millisecond.
    let t: Vec<f64> = lines
        .iter()
        .filter(|l| l["type"] == "control")
        .map(|l| l["t_us"].as_f64().unwrap() / 1e6)
        .collect();
    let rate = (t.len() - 1) as f64 / (t[t.len() - 1] - t[0]);
    assert!((29.0..=31.0).contains(&rate), "rc rate {rate:.2} Hz vs 30");
    let rerun = tello_yaw::flightlog::rerun(&log).unwrap();
    assert!(rerun.decisions > 100, "{rerun:?}");
    assert_eq!(rerun.identical, rerun.decisions, "{rerun:?}");
    let _ = std::fs::remove_dir_all(dir);
    sim.shutdown().await;
}
