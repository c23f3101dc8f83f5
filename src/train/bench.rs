//! `tello-yaw bench --train`: training throughput, samples per second of full steps (forward,
//! the head's loss, backward, Adam update) at a given batch on synthetic input of the network's
//! size, the number `scripts/bench-train-pytorch.py` prints for PyTorch.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use serde::Serialize;

use super::arch_net::ArchNet;
use super::trainer::{grad_step, OptState};
use super::{Optimiser, TrainError};
use crate::dataset::Batch;
use crate::model::arch::Arch;

/// What to measure.
#[derive(Debug, Clone)]
pub struct TrainBenchConfig {
    /// The network.
    pub arch: Arch,
    /// Samples per step.
    pub batch: usize,
    /// Micro-batch threads (the cores the step may use; each matrix product runs on its thread).
    pub threads: usize,
    /// Timed steps, after two warm-up steps.
    pub steps: usize,
}

/// The measurement.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBenchReport {
    /// The network trained (its name).
    pub variant: String,
    /// Its description.
    pub arch: Arch,
    /// Samples per step.
    pub batch: usize,
    /// Micro-batch threads.
    pub threads: usize,
    /// Timed steps.
    pub steps: usize,
    /// `steps * batch / total time`: the PyTorch script's figure.
    pub samples_per_s: f64,
    /// Median step time.
    pub step_p50_ms: f64,
    /// Fastest step.
    pub step_min_ms: f64,
    /// Whether gemm (the training ops' matrix products) may pick its AVX-512
    /// kernels (the `avx512` cargo feature; it still needs a CPU that has them).
    pub gemm_avx512_enabled: bool,
    /// Whether this CPU has AVX-512F.
    pub cpu_avx512f: bool,
    /// The project's own kernels' path ([`crate::kernels::Isa::selected`]).
    pub kernels: &'static str,
}

impl std::fmt::Display for TrainBenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "train {} batch {} threads {}: {:.1} samples/s ({} steps, step p50 {:.1} ms, min {:.1} ms; \
             gemm AVX-512 {}, CPU AVX-512F {})",
            self.variant,
            self.batch,
            self.threads,
            self.samples_per_s,
            self.steps,
            self.step_p50_ms,
            self.step_min_ms,
            if self.gemm_avx512_enabled { "enabled" } else { "disabled at build" },
            if self.cpu_avx512f { "yes" } else { "no" },
        )
    }
}

/// Runs the benchmark: `threads` micro-batch threads, each matrix product on its own thread, so
/// `threads` is the number of cores used.
pub fn bench_train(cfg: &TrainBenchConfig) -> Result<TrainBenchReport, TrainError> {
    if cfg.batch == 0 || cfg.steps == 0 || cfg.threads == 0 {
        return Err(TrainError::Config(format!(
            "batch, steps and threads must be at least 1 (got {}, {}, {})",
            cfg.batch, cfg.steps, cfg.threads
        )));
    }
    let mut net = ArchNet::init(&cfg.arch, 1)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let n = cfg.batch;
    let (h, w) = (cfg.arch.input.height, cfg.arch.input.width);
    let batch = Batch {
        n,
        c: 3,
        h,
        w,
        data: (0..n * 3 * h * w)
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
    let mut step = || -> Result<(), TrainError> {
        let s = grad_step(&net, &batch, cfg.threads, 0, 1.0)?;
        opt.step(net.vars_mut(), &s.grads, 1e-4)
    };
    step()?;
    step()?;
    let mut ms = Vec::with_capacity(cfg.steps);
    let t0 = Instant::now();
    for _ in 0..cfg.steps {
        let t = Instant::now();
        step()?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let total = t0.elapsed().as_secs_f64();
    let step_p50_ms = crate::numeric::percentile_of(&mut ms, 0.5).unwrap_or(0.0);
    Ok(TrainBenchReport {
        variant: cfg.arch.name.clone(),
        arch: cfg.arch.clone(),
        batch: n,
        threads: cfg.threads,
        steps: cfg.steps,
        samples_per_s: (cfg.steps * n) as f64 / total,
        step_p50_ms,
        step_min_ms: ms[0],
        gemm_avx512_enabled: cfg!(feature = "avx512"),
        cpu_avx512f: cpu_avx512f(),
        kernels: crate::kernels::Isa::selected().name(),
    })
}

fn cpu_avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_measures_real_steps_and_rejects_zero() {
        let leaky = || Arch::preset("leaky0.05").unwrap();
        let r = bench_train(&TrainBenchConfig {
            arch: leaky(),
            batch: 2,
            threads: 2,
            steps: 2,
        })
        .unwrap();
        assert!(r.samples_per_s > 0.0 && r.samples_per_s.is_finite());
        assert!(r.step_min_ms > 0.0 && r.step_min_ms <= r.step_p50_ms);
        assert!(bench_train(&TrainBenchConfig {
            steps: 0,
            ..TrainBenchConfig {
                arch: leaky(),
                batch: 2,
                threads: 1,
                steps: 1
            }
        })
        .is_err());
        // Any description trains: the small network on a non-square full frame.
        let mut small = Arch::preset("small-bins-full-frame").unwrap();
        small.input = crate::model::arch::InputGeometry::full_frame(64, 48);
        let r = bench_train(&TrainBenchConfig {
            arch: small,
            batch: 2,
            threads: 1,
            steps: 1,
        })
        .unwrap();
        assert_eq!(r.arch.input.width, 64);
    }
}
