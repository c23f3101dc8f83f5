//! Training throughput: samples/s of full steps (forward, backward, optimiser) of TrailNet on random
//! 101x101 inputs, at a given batch size and micro-batch thread count, with the custom ops, and
//! optionally with candle's stock ops for comparison.
//!
//! `RAYON_NUM_THREADS=1 cargo run --release --example train_bench -- [batch] [threads] [steps]`

use std::time::Instant;

use rand::{Rng, SeedableRng};
use tello_yaw::dataset::Batch;
use tello_yaw::train::net::{Net, Variant};
use tello_yaw::train::trainer::{grad_step, OptState};
use tello_yaw::train::Optimiser;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let batch: usize = args.get(1).map_or(Ok(16), |s| s.parse())?;
    let threads: usize = args.get(2).map_or(Ok(2), |s| s.parse())?;
    let steps: usize = args.get(3).map_or(Ok(20), |s| s.parse())?;
    let variant = args.get(4).map_or("leaky0.05", |s| s.as_str());
    let net = Net::init(Variant::parse(variant)?, 1)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let n = batch;
    let b = Batch {
        n,
        c: 3,
        h: 101,
        w: 101,
        data: (0..n * 3 * 101 * 101)
            .map(|_| rng.gen_range(-1.0f32..1.0))
            .collect(),
        labels: (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect(),
        theta_deg: vec![0.0; n],
        source_ids: Vec::new(),
        scenarios: Vec::new(),
    };
    let mut opt = OptState {
        kind: Optimiser::Adam,
        t: 0,
        m: Vec::new(),
        v: Vec::new(),
    };
    for _ in 0..2 {
        let s = grad_step(&net, &b, threads, 0, 15.0)?;
        opt.step(&net, &s.grads, 1e-4)?;
    }
    let t0 = Instant::now();
    for _ in 0..steps {
        let s = grad_step(&net, &b, threads, 0, 15.0)?;
        opt.step(&net, &s.grads, 1e-4)?;
    }
    let s = t0.elapsed().as_secs_f64();
    println!(
        "{variant} batch {batch} threads {threads}: {:.1} samples/s ({:.1} ms/step, {steps} steps, RAYON_NUM_THREADS={})",
        (steps * batch) as f64 / s,
        s * 1e3 / steps as f64,
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into())
    );
    Ok(())
}
