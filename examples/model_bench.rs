//! Measures the model runtime the way the paper's Table III does (1001 passes, first = warm-up)
//! and optionally profiles it per node.
//!
//! cargo run --release --example model_bench -- [MODEL] [stock|fast|reference] [--profile]
//!     [--no-act-after-pool] [--no-custom-pool] [--no-flat-conv] [--no-own-kernel] [--no-point-conv] [--no-dense-tail] [--direct-k N] [--direct-w N]
//!     [--band-bytes N]
//!     [--runs N] [--json]

use std::path::PathBuf;
use std::time::Instant;

use tello_yaw::model::commands::{bench, stats, BenchArgs};
use tello_yaw::model::onnx::golden_input;
use tello_yaw::model::runtime::Rewrites;
use tello_yaw::model::{RuntimeMode, YawModel};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let model = args
        .iter()
        .find(|a| a.ends_with(".onnx"))
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("models/yaw-untrained.onnx"));
    let mode = if args.iter().any(|a| a == "stock") {
        RuntimeMode::Stock
    } else if args.iter().any(|a| a == "reference") {
        RuntimeMode::Reference
    } else {
        RuntimeMode::Fast
    };
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
    };
    let mut rw = Rewrites {
        act_after_pool: !args.iter().any(|a| a == "--no-act-after-pool"),
        custom_pool: !args.iter().any(|a| a == "--no-custom-pool"),
        flat_conv: !args.iter().any(|a| a == "--no-flat-conv"),
        own_conv_kernel: !args.iter().any(|a| a == "--no-own-kernel"),
        point_conv: !args.iter().any(|a| a == "--no-point-conv"),
        dense_tail: !args.iter().any(|a| a == "--no-dense-tail"),
        ..Rewrites::default()
    };
    if let Some(k) = value("--direct-k") {
        rw.direct_conv_max_k = k;
    }
    if let Some(b) = value("--band-bytes") {
        rw.band_bytes = b;
    }
    if let Some(w) = value("--direct-w") {
        rw.direct_conv_min_w = w;
    }
    let runs = value("--runs").unwrap_or(1001);
    if rw == Rewrites::default() {
        let report = bench(&BenchArgs {
            model: model.clone(),
            runs,
            mode,
        })?;
        if args.iter().any(|a| a == "--json") {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print!("{report}");
        }
    } else {
        let mut m = YawModel::load_with(&model, mode, rw)?;
        let x = golden_input();
        let mut ms = Vec::new();
        for _ in 0..runs {
            let t = Instant::now();
            std::hint::black_box(m.predict(&x)?);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms.remove(0);
        let (mean, p50, p99, min) = stats(ms);
        println!("tract {mode:?} {rw:?}: mean {mean:.3} p50 {p50:.3} p99 {p99:.3} min {min:.3} ms");
    }
    if args.iter().any(|a| a == "--profile") {
        let mut m = YawModel::load_with(&model, mode, rw)?;
        for r in m.applied_rewrites() {
            println!("rewrite: {r}");
        }
        let prof = m.profile(&golden_input(), 300)?;
        let total: f64 = prof.iter().map(|n| n.median_us).sum();
        for n in &prof {
            println!("{:>9.1} us  {:<28} {}", n.median_us, n.op, n.name);
        }
        println!("{total:>9.1} us  total of node medians");
    }
    Ok(())
}
