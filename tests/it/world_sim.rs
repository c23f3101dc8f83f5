//! The simulator in a world over loopback UDP: the rendered, encoded front camera streams at
//! 30 fps in real time, and flying into a wall crashes the drone and is logged.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tello_yaw::closedloop::{self, source};
use tello_yaw::sim::{SimConfig, SimServer};
use tello_yaw::world::World;
use tokio::net::UdpSocket;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn world_video_is_real_time_and_walls_stop_the_drone() {
    let world = Arc::new(World::generate(1).unwrap());
    let cfg = SimConfig {
        takeoff_time: Duration::from_millis(300),
        ..SimConfig::default()
    };
    let video = source::world_source(world.clone(), source::WorldSourceConfig::default());
    let server = SimServer::spawn("127.0.0.1:0".parse().unwrap(), cfg, Some(video))
        .await
        .unwrap();
    server.with_drone(|d| {
        d.set_pose(closedloop::start_pose(&world));
        d.set_collider(Some(closedloop::world_collider(
            world.clone(),
            closedloop::DRONE_RADIUS_CM,
        )));
    });
    let cmd = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let vid = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let st = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let to = server.addr();
    let mut buf = vec![0u8; 4096];
    for c in [
        "command".to_owned(),
        format!(
            "port {} {}",
            st.local_addr().unwrap().port(),
            vid.local_addr().unwrap().port()
        ),
        "streamon".to_owned(),
    ] {
        cmd.send_to(c.as_bytes(), to).await.unwrap();
        let (n, _) = tokio::time::timeout(Duration::from_secs(2), cmd.recv_from(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(&buf[..n], b"ok", "{c}");
    }
    // Count frames: a frame's last datagram is shorter than the 1460-byte cut.
    let t0 = Instant::now();
    let (mut frames, mut datagrams, mut first) = (0u64, 0u64, None);
    while t0.elapsed() < Duration::from_secs(5) {
        if let Ok(Ok((n, _))) =
            tokio::time::timeout(Duration::from_millis(200), vid.recv_from(&mut buf)).await
        {
            datagrams += 1;
            if n < 1460 {
                frames += 1;
                first.get_or_insert_with(Instant::now);
            }
        }
    }
    let secs = first.map_or(1.0, |f| f.elapsed().as_secs_f64());
    let fps = frames as f64 / secs;
    eprintln!("world video: {frames} frames, {datagrams} datagrams in {secs:.2} s = {fps:.1} fps");
    assert!(fps > 27.0, "{fps:.1} fps");
    // Fly forward at full stick: the start faces along the path, which turns before long.
    cmd.send_to(b"takeoff", to).await.unwrap();
    tokio::time::sleep(Duration::from_millis(800)).await;
    let deadline = Instant::now() + Duration::from_secs(60);
    while server.snapshot().collisions == 0 && Instant::now() < deadline {
        cmd.send_to(b"rc 0 100 0 0", to).await.unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let snap = server.snapshot();
    assert_eq!(snap.collisions, 1);
    assert!(!world.collides(snap.pose.x, snap.pose.y, closedloop::DRONE_RADIUS_CM - 0.5));
    assert!(server.log().iter().any(|l| l.what.contains("collision")));
    server.shutdown().await;
}
