//! Writes a synthetic 360° dataset (box rooms with a doorway at a random longitude) for trying
//! `tello-yaw train` / `eval` without footage.
//!
//! `cargo run --release --example synth_dataset -- OUT_DIR [train_sources] [test_sources] [height] [seed]`

use tello_yaw::train::synth::{write_synthetic, SynthConfig};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let out = a.get(1).map_or("runs/synth-data", |s| s.as_str());
    let d = SynthConfig::default();
    let cfg = SynthConfig {
        train: a.get(2).map_or(Ok(d.train), |s| s.parse())?,
        test: a.get(3).map_or(Ok(d.test), |s| s.parse())?,
        height: a.get(4).map_or(Ok(d.height), |s| s.parse())?,
        seed: a.get(5).map_or(Ok(d.seed), |s| s.parse())?,
    };
    let m = write_synthetic(std::path::Path::new(out), &cfg)?;
    println!("{out}: {} sources", m.sources.len());
    Ok(())
}
