//! Client <-> simulated drone over loopback: the SDK handshake, state, takeoff, rc, land,
//! the 15 s auto-land, foreign datagrams.

use std::net::SocketAddr;
use std::time::Duration;

use tello_yaw::link::{Link, LinkConfig, LinkError};
use tello_yaw::sim::{Phase, SimConfig, SimServer};
use tello_yaw::tello::command::{Command, Query};
use tello_yaw::tello::Rc;

fn lo() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

fn fast_sim() -> SimConfig {
    SimConfig {
        takeoff_time: Duration::from_millis(300),
        land_time: Duration::from_millis(300),
        // Nothing may go to the real default ports of this machine from a test.
        state_port: 1,
        video_port: 1,
        ..SimConfig::default()
    }
}

async fn connect(sim: &SimServer) -> Link {
    let link = Link::start(LinkConfig::loopback(sim.addr()), None)
        .await
        .unwrap();
    tokio::time::timeout(Duration::from_secs(5), link.enter_sdk(3))
        .await
        .unwrap()
        .unwrap();
    link
}

async fn wait_until(mut f: impl FnMut() -> bool, secs: u64) -> bool {
    let end = tokio::time::Instant::now() + Duration::from_secs(secs);
    while tokio::time::Instant::now() < end {
        if f() {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    f()
}

#[tokio::test]
async fn command_state_takeoff_rc_turns_land() {
    let sim = SimServer::spawn(lo(), fast_sim(), None).await.unwrap();
    let link = connect(&sim).await;

    // State flows at ~10 Hz after `command` (+ `port`).
    let mut st = link.state();
    tokio::time::timeout(
        Duration::from_secs(2),
        st.wait_for(|s| s.as_ref().is_some_and(|s| s.seq >= 5)),
    )
    .await
    .expect("state lines arrive")
    .unwrap();
    let battery = link.send(Command::Query(Query::Battery)).await.unwrap();
    assert!(
        battery.int().is_some_and(|b| (1..=100).contains(&b)),
        "battery? -> {battery:?}"
    );

    link.send(Command::Takeoff).await.unwrap();
    assert_eq!(sim.snapshot().phase, Phase::Flying);
    let yaw0 = sim.snapshot().pose.yaw;

    // rc d > 0 turns clockwise; rc is never answered, so the link does not wait.
    for _ in 0..30 {
        link.rc(Rc::saturating(0, 0, 0, 60)).unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    link.rc(Rc::HOVER).unwrap();
    let turned = sim.snapshot().pose.yaw - yaw0;
    assert!(
        turned > 40.0,
        "simulated yaw should have grown clockwise, turned {turned}"
    );
    // The state line reflects it.
    assert!(
        wait_until(
            || st
                .borrow()
                .as_ref()
                .and_then(|s| s.state.yaw)
                .is_some_and(|y| y as f32 > yaw0 + 40.0),
            2
        )
        .await
    );

    link.send(Command::Land).await.unwrap();
    assert_eq!(sim.snapshot().phase, Phase::Ground);
    let c = link.counters();
    assert_eq!(c.session.timeouts, 0);
    assert!(c.session.rc_sent >= 31);
    link.close();
    sim.shutdown().await;
}

#[tokio::test]
async fn drone_lands_itself_after_15_s_of_silence() {
    let sim = SimServer::spawn(lo(), fast_sim(), None).await.unwrap();
    let link = connect(&sim).await;
    link.send(Command::Takeoff).await.unwrap();
    let t0 = tokio::time::Instant::now();
    // The client goes silent (not in control: no keepalive).
    assert!(wait_until(|| sim.snapshot().phase != Phase::Flying, 20).await);
    let silent = t0.elapsed();
    assert!(
        silent >= Duration::from_millis(14_500),
        "landed too early: {silent:?}"
    );
    assert!(wait_until(|| sim.snapshot().phase == Phase::Ground, 2).await);
    assert_eq!(sim.snapshot().auto_lands, 1);
    link.close();
    sim.shutdown().await;
}

#[tokio::test]
async fn keepalive_prevents_auto_land_while_in_control() {
    let sim = SimServer::spawn(lo(), fast_sim(), None).await.unwrap();
    let link = connect(&sim).await;
    link.send(Command::Takeoff).await.unwrap();
    link.set_in_control(true).await;
    tokio::time::sleep(Duration::from_secs(17)).await;
    assert_eq!(
        sim.snapshot().phase,
        Phase::Flying,
        "keepalive kept it flying"
    );
    assert!(link.counters().session.keepalives >= 2);
    link.send(Command::Land).await.unwrap();
    link.close();
    sim.shutdown().await;
}

#[tokio::test]
async fn errors_and_foreign_datagrams() {
    let sim = SimServer::spawn(lo(), fast_sim(), None).await.unwrap();
    let link = connect(&sim).await;
    // A flight command on the ground is refused with the drone's text.
    match link.send(Command::parse("forward 50").unwrap()).await {
        Err(LinkError::Refused { reply, .. }) => assert!(reply.starts_with("error"), "{reply}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
    // A stranger sends to our state port: ignored and counted.
    let stranger = tokio::net::UdpSocket::bind("127.0.0.2:0").await.unwrap();
    let to: SocketAddr = format!("127.0.0.1:{}", link.state_port()).parse().unwrap();
    let mut st = link.state();
    tokio::time::timeout(Duration::from_secs(2), st.wait_for(|s| s.is_some()))
        .await
        .unwrap()
        .unwrap();
    let seq_before = st.borrow().as_ref().map_or(0, |s| s.seq);
    for _ in 0..5 {
        stranger.send_to(b"bat:1;h:999;", to).await.unwrap();
    }
    assert!(wait_until(|| link.counters().foreign >= 5, 2).await);
    tokio::time::sleep(Duration::from_millis(250)).await;
    let latest = st.borrow().clone().unwrap();
    assert!(
        latest.seq > seq_before,
        "the drone's own state keeps flowing"
    );
    assert_ne!(
        latest.state.bat,
        Some(1),
        "a foreign state line must never be taken"
    );
    link.close();
    sim.shutdown().await;
}

/// A silent "drone" on loopback: the link's timeout table and keepalive, in paused (virtual)
/// time, so 20 s of protocol time take milliseconds.
#[tokio::test(start_paused = true)]
async fn timeouts_and_keepalive_in_paused_time() {
    let drone = tokio::net::UdpSocket::bind(lo()).await.unwrap();
    let link = Link::start(LinkConfig::loopback(drone.local_addr().unwrap()), None).await.unwrap();
    let t0 = tokio::time::Instant::now();
    let r = link.send(Command::Query(Query::Battery)).await;
    assert!(matches!(r, Err(LinkError::Timeout(_))), "{r:?}");
    let waited = t0.elapsed();
    assert!(waited >= Duration::from_secs(3) && waited < Duration::from_secs(4), "read timeout is 3 s, waited {waited:?}");
    let mut buf = [0u8; 64];
    let (n, _) = drone.recv_from(&mut buf).await.unwrap();
    assert_eq!(&buf[..n], b"battery?");

    // In control and idle: the last rc goes out again every 5 s, never 15 s of silence.
    link.rc(Rc::saturating(0, 0, 0, 0)).unwrap();
    link.set_in_control(true).await;
    let start = tokio::time::Instant::now();
    let mut stamps = Vec::new();
    while start.elapsed() < Duration::from_secs(31) {
        match tokio::time::timeout(Duration::from_secs(16), drone.recv_from(&mut buf)).await {
            Ok(Ok((n, _))) => {
                assert_eq!(&buf[..n], b"rc 0 0 0 0");
                stamps.push(start.elapsed());
            }
            other => panic!("15 s without a command: {other:?}"),
        }
    }
    assert!(stamps.len() >= 6, "{stamps:?}");
    assert!(stamps.windows(2).all(|w| w[1] - w[0] <= Duration::from_millis(5100)), "{stamps:?}");
    assert!(link.counters().session.keepalives >= 5);
    link.close();
}
