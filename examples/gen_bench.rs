//! `cargo run --release --example gen_bench -- DATASET_DIR [SAMPLES] [VIEWS_PER_FRAME] [FOV]`:
//! how fast the on-the-fly generator (one worker thread: frame decode, pyramid, views,
//! augmentation) supplies training samples, as JSON. Compare with the trainer's samples/s.
use std::time::Instant;

use tello_yaw::dataset::{Dataset, GeneratorConfig, SampleStream, Subset};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: gen_bench DATASET_DIR [N] [VIEWS] [FOV]"))?;
    let n: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(2000);
    let views: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(2);
    let fov: f64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(90.0);
    let ds = Dataset::open(std::path::Path::new(&dir))?;
    let cfg = GeneratorConfig {
        views_per_frame: views,
        fov_deg: fov,
        frame_step: 1,
        ..GeneratorConfig::default()
    };
    let t = Instant::now();
    let stream = SampleStream::spawn(&ds, Subset::Train, &cfg)?;
    let mut got = 0usize;
    let mut sink = 0f32;
    for s in stream.take(n) {
        sink += s.label_y;
        got += 1;
    }
    let secs = t.elapsed().as_secs_f64();
    std::hint::black_box(sink);
    println!(
        "{}",
        serde_json::json!({"samples": got, "seconds": secs, "samples_per_s": got as f64 / secs,
            "views_per_frame": views, "fov_deg": fov})
    );
    Ok(())
}
