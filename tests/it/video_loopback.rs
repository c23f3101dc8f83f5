//! The simulator streams its H.264 test scene over loopback; the client reassembles and decodes
//! at least 95 % of the frames sent, and the pixels show the right frames in order. Under tokio's
//! paused clock: encoding and decoding run as blocking tasks, during which virtual time stands
//! still, so the stream keeps its 30 fps in virtual time however slow the machine is.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tello_yaw::link::{Link, VideoSink};
use tello_yaw::sim::video::test_pattern_source;
use tello_yaw::sim::{SimConfig, SimServer};
use tello_yaw::tello::command::Command;
use tello_yaw::video::annexb::{Reassembler, ReassemblerConfig};
use tello_yaw::video::decode::Rect;
use tello_yaw::video::encode::read_test_pattern;
use tello_yaw::video::pipeline::{DecodeWorker, PipelineConfig};

#[tokio::test(start_paused = true)]
async fn simulator_stream_decodes_with_the_right_pictures() {
    let cfg = SimConfig {
        state_port: 1,
        video_port: 1,
        ..SimConfig::default()
    };
    let sim = SimServer::spawn(
        "127.0.0.1:0".parse().unwrap(),
        cfg,
        Some(test_pattern_source()),
    )
    .await
    .unwrap();
    let worker = DecodeWorker::spawn(PipelineConfig::default()).unwrap();
    let sender = worker.sender();
    let mut reasm = Reassembler::new(ReassemblerConfig::default());
    let mut aus = Vec::new();
    let sink: VideoSink = Box::new(move |t: Instant, d: &[u8]| {
        reasm.push(t, d, &mut aus);
        for au in aus.drain(..) {
            let _ = sender.submit(au);
        }
    });
    let link = Link::start(crate::flight::paused_link(&sim), Some(sink))
        .await
        .unwrap();
    link.enter_sdk(3).await.unwrap();

    // Read every published frame's index from its pixels (model-size 101x101 of the centre square).
    let slot = worker.slot();
    let seen = Arc::new(Mutex::new(Vec::<u16>::new()));
    let s2 = seen.clone();
    let reader = tokio::spawn(async move {
        let mut last = 0;
        while let Some(f) = slot.newer(last).await {
            last = f.seq;
            let idx = read_test_pattern(
                &f.model.data,
                101,
                101,
                960,
                720,
                Some(Rect::centre_square(960, 720)),
            );
            s2.lock().unwrap().push(idx.unwrap_or(u16::MAX));
        }
    });
    link.send(Command::StreamOn).await.unwrap();
    tokio::time::sleep(Duration::from_secs(4)).await;
    link.send(Command::StreamOff).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let stats = worker.shutdown().await.unwrap();
    reader.await.unwrap();
    let seen = seen.lock().unwrap().clone();
    assert!(!seen.is_empty());
    assert!(
        seen.iter().all(|&i| i != u16::MAX),
        "every decoded picture carries a readable index: {seen:?}"
    );
    assert!(
        seen.windows(2).all(|w| w[1] > w[0]),
        "frames come in order, each once: {seen:?}"
    );
    let sent = u64::from(*seen.last().unwrap()) + 1; // indices count from 0 at streamon
    assert!(
        stats.frames * 100 >= sent * 95,
        "decoded {} of {sent} frames sent",
        stats.frames
    );
    assert_eq!(stats.decode_errors, 0);
    link.close();
    sim.shutdown().await;
}
