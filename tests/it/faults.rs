//! The fault matrix: headless flights against a simulator that injects faults (`--faults`),
//! checking what docs/SAFETY.md promises: no panic, hover during outages, no stale non-zero
//! `rc`, recovery, a valid flight log, and the drone on the ground at the end. Every flight runs
//! under tokio's paused clock, deterministic: the faults that need no pictures (reply faults,
//! battery, state blackout, reboot) without video, the video faults with the H.264 test stream
//! (encoding, decoding and inference are blocking tasks, during which virtual time stands still).

use std::path::PathBuf;
use std::time::Duration;

use serde_json::Value;
use tello_yaw::app::{fly_report, FlightSummary, FlyConfig, Mission};
use tello_yaw::control::{ArbiterConfig, ControllerConfig};
use tello_yaw::sim::{FaultSpec, Phase, SimConfig, SimServer};
use tokio_util::sync::CancellationToken;

use crate::flight::{sim_with, sim_without_video};

fn sim_config(faults: &str) -> SimConfig {
    SimConfig {
        takeoff_time: Duration::from_millis(1500),
        land_time: Duration::from_millis(1500),
        seed: 7,
        faults: FaultSpec::parse(faults).unwrap(),
        ..SimConfig::default()
    }
}

/// A simulator with the H.264 test stream.
async fn sim(faults: &str) -> SimServer {
    sim_with(sim_config(faults)).await
}

/// A simulator without video (Auto holds for the missing pictures, as in flight).
async fn sim_paused(faults: &str) -> SimServer {
    sim_without_video(sim_config(faults)).await
}

struct Flight {
    summary: FlightSummary,
    error: Option<String>,
    log: Vec<Value>,
}

/// A headless mission against `sim` (`video`: it streams the test pattern).
async fn fly_with(sim: &SimServer, auto_for: Duration, name: &str, video: bool) -> Flight {
    let dir = std::env::temp_dir().join(format!("tello-yaw-faults-{}-{name}", std::process::id()));
    let log_path = dir.join("flight.jsonl");
    let mut link = crate::flight::paused_link(sim);
    // A lost takeoff/land reply costs this long (20 s on a real drone); keeps CI bounded.
    link.session.timeouts.takeoff_land = Duration::from_secs(6);
    link.connect_attempts = 6;
    let mut cfg = FlyConfig {
        link,
        model: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/yaw-untrained.onnx"),
        controller: ControllerConfig::default(),
        arbiter: ArbiterConfig::default(),
        rc_hz: 30.0,
        steering: Default::default(),
        log_path: Some(log_path.clone()),
        mission: Some(Mission { auto_for }),
        tui: false,
        fast_decode: false,
        panic_after: None,
        headings: None,
    };
    if !video {
        // No pictures: no landing for their lack.
        cfg.arbiter.land_after_no_video = None;
    }
    let (summary, r) = tokio::time::timeout(
        Duration::from_secs(150),
        fly_report(cfg, CancellationToken::new()),
    )
    .await
    .expect("the flight ends by itself")
    .expect("the flight starts");
    // The log is valid JSONL, versioned and complete, whatever happened.
    let log = tello_yaw::flightlog::read(&log_path).expect("a readable flight log");
    assert_eq!(log[0]["type"], "header");
    assert_eq!(
        log.last().unwrap()["type"],
        "summary",
        "log ends with the summary"
    );
    if std::env::var_os("KEEP_FLIGHT_LOGS").is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Flight {
        summary,
        error: r.err().map(|e| format!("{e:#}")),
        log,
    }
}

fn t(l: &Value) -> f64 {
    l["t_us"].as_f64().unwrap_or(0.0) / 1e6
}

fn controls(log: &[Value]) -> impl Iterator<Item = &Value> {
    log.iter().filter(|l| l["type"] == "control")
}

fn is_hover(l: &Value) -> bool {
    l["rc"] == serde_json::json!([0, 0, 0, 0])
}

fn notes(log: &[Value]) -> Vec<String> {
    log.iter()
        .filter(|l| l["type"] == "note")
        .map(|l| l["text"].as_str().unwrap_or_default().to_string())
        .collect()
}

/// No control row outside Auto ever carries a non-zero stick (no operator keys in a mission).
fn assert_no_stale_sticks(log: &[Value]) {
    for l in controls(log) {
        if l["mode"] != "Auto" {
            assert!(is_hover(l), "non-zero rc outside Auto: {l}");
        }
    }
}

fn assert_down(sim: &SimServer, f: &Flight) {
    assert_eq!(sim.snapshot().phase, Phase::Ground, "{:?}", f.summary);
    assert!(f.summary.landed, "{:?}", f.summary);
}

/// The flight the issue names: 20 % datagram loss on every channel (both directions), a 3 s
/// state blackout and a 2 s video stall while in Auto, plus foreign traffic on every port.
#[tokio::test(start_paused = true)]
async fn lossy_flight_hovers_through_outages_resumes_auto_and_lands() {
    let sim = sim("loss=20%,state-blackout=8s+3s,video-stall=15s+2s,foreign=5hz,seed=3").await;
    let f = fly_with(&sim, Duration::from_secs(20), "lossy", true).await;
    assert_eq!(f.error, None, "{:?}", f.summary);
    assert_eq!(f.summary.ended_by, "mission complete");
    assert_down(&sim, &f);
    assert_no_stale_sticks(&f.log);
    let snap = sim.snapshot();
    assert!(snap.faults.cmd_lost > 50, "{:?}", snap.faults);
    assert!(snap.faults.state_blacked_out >= 25, "{:?}", snap.faults);
    assert!(
        f.summary.link.foreign > 20,
        "foreign datagrams counted and ignored"
    );
    assert!(
        !notes(&f.log).iter().any(|n| n.contains("battery")),
        "the foreign state line (1 %) must not trigger a landing"
    );

    // Fault windows start at the sim's first accepted `takeoff`; the flight log's clock starts
    // a little after the simulator's (the model loads first), so allow a second of slack.
    let tk = sim
        .log()
        .iter()
        .find(|l| l.what == "takeoff")
        .map(|l| l.t)
        .expect("the drone took off");
    let rows: Vec<&Value> = controls(&f.log).collect();
    let timeline: Vec<String> = f
        .log
        .iter()
        .filter(|l| l["type"] == "note" || l["event"]["kind"] == "timeout")
        .map(|l| format!("{:.1} {}", t(l), l))
        .collect();
    let count = |mode: &str, hold: &str, from: f64, to: f64| {
        rows.iter()
            .filter(|l| l["mode"] == mode && l["hold"] == hold)
            .filter(|l| (tk + from - 1.0..tk + to + 0.5).contains(&t(l)))
            .count()
    };
    let first_auto = rows.iter().find(|l| l["mode"] == "Auto").map(|l| t(l));
    let first_auto = first_auto.expect("Auto was engaged");
    assert!(
        first_auto < tk + 7.0,
        "Auto before the blackout (takeoff {tk:.1} s, Auto {first_auto:.1} s): {timeline:#?}"
    );
    // The 3 s blackout at 8 s: about 2 s of link-lost hold (after the 1 s timeout).
    let in_blackout = count("Hold", "LinkLost", 8.0, 11.0);
    assert!(
        in_blackout >= 40,
        "{in_blackout} hold rows in the blackout: {timeline:#?}"
    );
    // The 2 s stall at 15 s: held for lack of video.
    let in_stall = count("Hold", "NoVideo", 15.0, 17.0);
    assert!(
        in_stall >= 30,
        "{in_stall} no-video hold rows in the stall: {timeline:#?}"
    );
    // Auto came back after each.
    let auto_after = |from: f64| rows.iter().any(|l| l["mode"] == "Auto" && t(l) > tk + from);
    assert!(
        auto_after(11.5) && auto_after(17.5),
        "Auto resumes after the outages"
    );
    assert!(f.summary.frames_decoded > 200, "{:?}", f.summary);
    sim.shutdown().await;
}

/// Reply faults: delays, duplicates, replies after the client gave up, injected `error` replies.
#[tokio::test(start_paused = true)]
async fn reply_faults_and_error_replies_do_not_derail_the_mission() {
    let spec = "reply-delay=200ms,reply-dup=30%,reply-late=15%,late-by=7s,error-reply=25%";
    let sim = sim_paused(spec).await;
    let f = fly_with(&sim, Duration::from_secs(5), "replies", false).await;
    assert_eq!(f.error, None, "{:?}", f.summary);
    assert_down(&sim, &f);
    assert_no_stale_sticks(&f.log);
    let s = f.summary.link.session;
    assert!(s.replies > 0);
    // Every duplicate or late reply was drained or counted, never matched to a later command.
    assert!(
        s.late_replies + s.unsolicited >= sim.snapshot().faults.replies_duplicated,
        "{s:?} {:?}",
        sim.snapshot().faults
    );
    sim.shutdown().await;
}

/// Video faults: bit flips, truncated access units, lost datagrams.
#[tokio::test(start_paused = true)]
async fn corrupt_video_is_counted_and_survived() {
    let sim = sim("bit-flip=5%,truncate=10%,video-loss=5%").await;
    let f = fly_with(&sim, Duration::from_secs(5), "video", true).await;
    assert_eq!(f.error, None, "{:?}", f.summary);
    assert_down(&sim, &f);
    assert_no_stale_sticks(&f.log);
    assert!(f.summary.frames_decoded > 50, "{:?}", f.summary);
    assert!(
        f.summary.frames_damaged + f.summary.decode_errors > 0,
        "damage shows in the counters: {:?}",
        f.summary
    );
    sim.shutdown().await;
}

/// A battery collapse in the air: the arbiter lands, the mission ends as a safety landing.
#[tokio::test(start_paused = true)]
async fn battery_collapse_lands() {
    let sim = sim_paused("battery-collapse=6s:5").await;
    let f = fly_with(&sim, Duration::from_secs(20), "battery", false).await;
    assert_eq!(f.error, None, "{:?}", f.summary);
    assert_eq!(
        f.summary.ended_by,
        "safety landing: battery below the landing threshold"
    );
    assert_down(&sim, &f);
    sim.shutdown().await;
}

/// State gone for good while commands still arrive: hover, then land after 10 s.
#[tokio::test(start_paused = true)]
async fn long_state_blackout_hovers_then_lands() {
    let sim = sim_paused("state-blackout=6s+60s").await;
    let f = fly_with(&sim, Duration::from_secs(40), "blackout", false).await;
    // Landed safely, but the link is gone: reported as a link failure (exit code 3).
    assert_eq!(
        f.error.as_deref(),
        Some("safety landing: link lost for too long"),
        "{:?}",
        f.summary
    );
    assert_eq!(f.summary.ended_by, "safety landing: link lost for too long");
    assert_down(&sim, &f);
    assert_no_stale_sticks(&f.log);
    let holds: Vec<f64> = controls(&f.log)
        .filter(|l| l["hold"] == "LinkLost" && l["mode"] == "Hold")
        .map(t)
        .collect();
    let span = holds.last().unwrap() - holds.first().unwrap();
    assert!(
        (9.0..11.0).contains(&span),
        "hovered {span:.1} s before landing"
    );
    sim.shutdown().await;
}

/// The drone reboots in the air: silence, then a fresh drone on the ground. The client hovers,
/// re-enters SDK mode, sees the drone down and ends the mission with an error, not a panic.
#[tokio::test(start_paused = true)]
async fn reboot_in_flight_is_detected_and_reported() {
    let sim = sim_paused("reboot=6s+3s").await;
    let f = fly_with(&sim, Duration::from_secs(20), "reboot", false).await;
    let e = f.error.clone().expect("a mission cut short is an error");
    assert!(e.contains("came down"), "{e}");
    assert_eq!(sim.snapshot().faults.reboots, 1);
    assert!(
        sim.snapshot().sdk_mode,
        "the client brought the drone back into SDK mode"
    );
    assert!(notes(&f.log)
        .iter()
        .any(|n| n.contains("reports it is on the ground")));
    assert_no_stale_sticks(&f.log);
    sim.shutdown().await;
}
