//! Training throughput: samples/s of full steps (forward, backward, optimiser) of TrailNet on random
//! 101x101 inputs, at a given batch size and micro-batch thread count: `tello-yaw bench --train`
//! with positional arguments, for scripts that predate it.
//!
//! `cargo run --release --example train_bench -- [batch] [threads] [steps] [arch]`
//! (`arch`: a preset name, `tello-yaw model presets`, or an Arch JSON file; default leaky0.05).

use tello_yaw::train::bench::{bench_train, TrainBenchConfig};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let cfg = TrainBenchConfig {
        batch: args.get(1).map_or(Ok(16), |s| s.parse())?,
        threads: args.get(2).map_or(Ok(2), |s| s.parse())?,
        steps: args.get(3).map_or(Ok(20), |s| s.parse())?,
        arch: tello_yaw::model::arch::Arch::from_name_or_file(
            args.get(4).map_or("leaky0.05", |s| s.as_str()),
        )?,
    };
    tello_yaw::train::keep_freed_memory();
    let r = bench_train(&cfg)?;
    println!(
        "{} batch {} threads {}: {:.1} samples/s ({:.1} ms/step, {} steps)",
        r.variant, r.batch, r.threads, r.samples_per_s, r.step_p50_ms, r.steps
    );
    Ok(())
}
