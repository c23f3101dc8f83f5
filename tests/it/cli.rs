//! The binary as a user runs it: `tello-yaw sim` in its own process, a client on loopback.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Command as Process, Stdio};
use std::time::Duration;

use tello_yaw::link::{Link, LinkConfig};
use tello_yaw::tello::command::{Command, Query};

struct Killed(std::process::Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_process_answers_and_streams_video() {
    let mut child = Process::new(env!("CARGO_BIN_EXE_tello-yaw"))
        .args(["sim", "--bind", "127.0.0.1:0", "--video", "test"])
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let child = Killed(child);
    // "simulated Tello on 127.0.0.1:PORT (Ctrl-C to stop)"
    let addr: SocketAddr = tokio::task::spawn_blocking(move || {
        let mut lines = BufReader::new(stderr).lines();
        let addr = lines
            .by_ref()
            .map_while(Result::ok)
            .find_map(|l| {
                l.split("simulated Tello on ")
                    .nth(1)
                    .and_then(|r| r.split_whitespace().next())
                    .map(str::to_owned)
            })
            .unwrap();
        // Keep draining so the child never blocks on a full pipe.
        std::thread::spawn(move || lines.for_each(drop));
        addr
    })
    .await
    .unwrap()
    .parse()
    .unwrap();
    let link = Link::start(LinkConfig::loopback(addr), None).await.unwrap();
    link.enter_sdk(3).await.unwrap();
    assert!(link
        .send(Command::Query(Query::Battery))
        .await
        .unwrap()
        .int()
        .is_some());
    link.send(Command::StreamOn).await.unwrap();
    let t0 = tokio::time::Instant::now();
    while link.counters().video_datagrams < 50 && t0.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(
        link.counters().video_datagrams >= 50,
        "{:?}",
        link.counters()
    );
    link.close();
    drop(child);
}
