//! The network: `model check`, `model presets`, `predict`, `bench` (inference, training steps, views).

use super::*;

/// `tello-yaw model check`.
pub fn model_check(
    path: Option<std::path::PathBuf>,
    json: bool,
    config: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    // Without a path: the model `fly` would use, the settings file's `model` included (below
    // TELLO_YAW_MODEL, which `resolve_model` reads).
    let path = match path {
        Some(p) => Some(p),
        None if std::env::var_os(MODEL_ENV).is_some_and(|v| !v.is_empty()) => None,
        None => crate::settings::find(
            config,
            std::path::Path::new("."),
            crate::settings::config_dir().as_deref(),
        )?
        .and_then(|f| f.values.model),
    };
    let r = crate::model::commands::model_check(&crate::model::commands::CheckArgs {
        model: resolve_model(&path),
    })?;
    emit(&r, json)?;
    Ok(())
}

/// `tello-yaw predict`.
pub fn predict(a: crate::cli::PredictArgs) -> anyhow::Result<()> {
    let r = crate::model::commands::predict(&crate::model::commands::PredictArgs {
        model: resolve_model(&a.model.model),
        images: a.images,
        crop: crate::model::preprocess::Crop::default(),
    })?;
    emit(&r, a.json)?;
    Ok(())
}

/// End-to-end figures per frame of `bench`: decode + conversion + inference on a stream.
#[derive(Debug, Serialize)]
pub(crate) struct EndToEnd {
    stream: String,
    frames: u64,
    decode_p50_ms: f64,
    convert_p50_ms: f64,
    inference_p50_ms: f64,
    sum_p50_ms: f64,
    pipelined_fps: f64,
}

/// `tello-yaw bench`: the paper's protocol on the model, then decode + preprocess + inference per
/// frame on a stream (`--stream`, or 90 generated frames shaped like the drone's).
/// `tello-yaw model presets [--json]`.
pub fn model_presets(json: bool) -> anyhow::Result<()> {
    use crate::model::arch::Arch;
    let presets = Arch::preset_names()
        .iter()
        .map(|n| Arch::preset(n))
        .collect::<Result<Vec<_>, _>>()?;
    if json {
        println!("{}", serde_json::to_string_pretty(&presets)?);
        return Ok(());
    }
    for a in &presets {
        println!(
            "{:<28} {:<34} {:>8} params  {}",
            a.name,
            a.input.describe(),
            a.param_count()?,
            crate::model::commands::head_text(&a.head)
        );
    }
    println!(
        "\n`--variant V` (train, bench) is the paper preset trailnet-V; `train --arch NAME|FILE.json` \
         takes any of these or an Arch description (`model presets --json` prints them)."
    );
    Ok(())
}

pub fn bench(a: crate::cli::BenchArgs) -> anyhow::Result<()> {
    if a.train {
        return bench_train(&a);
    }
    if a.runs < 2 {
        usage!("--runs must be at least 2 (the first is a warm-up)");
    }
    let model = resolve_model(&a.model.model);
    let mut args = crate::model::commands::BenchArgs::paper(model.clone());
    args.runs = a.runs;
    let r = crate::model::commands::bench(&args)?;
    let (stream, temp) = match &a.stream {
        Some(p) => (p.clone(), None),
        None => {
            let p =
                std::env::temp_dir().join(format!("tello-yaw-bench-{}.h264", std::process::id()));
            make_stream(crate::cli::MakeStreamArgs {
                out: p.clone(),
                frames: 90,
                preset: "veryfast".into(),
                bitrate: 2500,
                quiet: true,
            })?;
            (p.clone(), Some(p))
        }
    };
    let rep = crate::replay::replay(&crate::replay::ReplayConfig {
        file: stream.clone(),
        model: Some(model),
        realtime: false,
        rows: None,
        fast_decode: false,
        scaler: None,
        decode_threads: 1,
    });
    if let Some(t) = temp {
        let _ = std::fs::remove_file(t);
    }
    let rep = rep?;
    let inf = rep.inference.map_or(0.0, |i| i.p50_ms);
    let e2e = EndToEnd {
        stream: stream.display().to_string(),
        frames: rep.frames_decoded,
        decode_p50_ms: rep.decode.p50_ms,
        convert_p50_ms: rep.convert.p50_ms,
        inference_p50_ms: inf,
        sum_p50_ms: rep.decode.p50_ms + rep.convert.p50_ms + inf,
        pipelined_fps: rep.fps,
    };
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "inference": r, "end_to_end": e2e })
            )?
        );
    } else {
        println!("{r}");
        println!(
            "end to end per frame ({} frames of {}): decode {:.2} + convert {:.2} + inference {:.2} = {:.2} ms (p50s); {:.0} frames/s pipelined",
            e2e.frames, e2e.stream, e2e.decode_p50_ms, e2e.convert_p50_ms, e2e.inference_p50_ms, e2e.sum_p50_ms, e2e.pipelined_fps
        );
    }
    Ok(())
}

/// `tello-yaw bench-views`: prints a JSON report.
#[cfg(feature = "train")]
pub(crate) fn bench_train(a: &crate::cli::BenchArgs) -> anyhow::Result<()> {
    let threads = a.threads.map_or_else(
        || std::thread::available_parallelism().map_or(1, usize::from),
        usize::from,
    );
    crate::train::keep_freed_memory();
    let r = crate::train::bench::bench_train(&crate::train::bench::TrainBenchConfig {
        arch: resolve_arch(a.variant.as_deref(), a.arch.as_deref(), paper_default_arch)?,
        batch: usize::from(a.batch),
        threads,
        steps: a.steps as usize,
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("{r}");
    }
    Ok(())
}

#[cfg(not(feature = "train"))]
pub(crate) fn bench_train(_a: &crate::cli::BenchArgs) -> anyhow::Result<()> {
    bail!("this build has no training (built without the `train` feature)")
}

pub fn bench_views(_a: crate::cli::BenchViewsArgs) -> anyhow::Result<()> {
    let r = crate::dataset::bench::bench_views(&crate::dataset::bench::BenchConfig::default())?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}
