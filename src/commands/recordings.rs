//! Recordings and pictures: `replay` (a recording through the flight's video path and the model, or
//! a flight log re-run), `make-stream`, `views` (the paper's planar views of 360° frames).

use super::*;

/// `tello-yaw replay`.
pub fn replay(a: crate::cli::ReplayArgs) -> anyhow::Result<()> {
    if crate::replay::file_kind(&a.file)? == crate::replay::FileKind::FlightLog {
        // A flight log: re-run the flight state machine on its inputs and compare decisions.
        let r = crate::flightlog::rerun(&a.file)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&r)?);
        } else {
            println!(
                "{}: {} inputs re-run; {} decisions ({} rc, {} commands), {} identical to the flight's",
                a.file.display(),
                r.inputs,
                r.decisions,
                r.rc,
                r.commands,
                r.identical
            );
            if r.dropped_records > 0 {
                println!(
                    "  the flight's log writer lost {} records: a re-run may differ",
                    r.dropped_records
                );
            }
            if let Some(m) = &r.first_mismatch {
                println!(
                    "  first difference at {:.3} s, input {}:\n    logged {}\n    re-run {}",
                    m.t_us as f64 / 1e6,
                    m.input,
                    m.logged,
                    m.rerun
                );
            }
        }
        if r.identical != r.decisions {
            bail!("the re-run differs from the flight");
        }
        return Ok(());
    }
    let model = (!a.no_model).then(|| resolve_model(&a.model.model));
    if let Some(m) = &model {
        // A recording is the Tello's camera: say when the model's views do not match it.
        if let Ok((_, c)) = crate::model::contract::load(m) {
            for w in c
                .warnings
                .iter()
                .filter(|w| w.starts_with("camera mismatch"))
            {
                eprintln!("warning: {w}");
            }
        }
    }
    let cfg = crate::replay::ReplayConfig {
        model,
        file: a.file,
        realtime: a.realtime,
        rows: a.rows,
        fast_decode: a.fast_decode,
        scaler: a.scaler,
        decode_threads: a
            .decode_threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get().min(4)))
            .clamp(1, 16),
    };
    let r = crate::replay::replay(&cfg)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "{}: {} access units, {} decoded, {} decode errors, {} skipped before the first IDR",
            r.file, r.frames_read, r.frames_decoded, r.decode_errors, r.skipped_before_idr
        );
        println!(
            "  {}x{}, decode p50 {:.2} ms p99 {:.2} ms, convert p50 {:.3} ms, to model input p50 \
             {:.2} ms, {:.0} frames/s",
            r.width,
            r.height,
            r.decode.p50_ms,
            r.decode.p99_ms,
            r.convert.p50_ms,
            r.to_input.p50_ms,
            r.fps
        );
        if let Some(i) = r.inference {
            println!(
                "  inference p50 {:.2} ms p99 {:.2} ms, {} predictions, mean heading {:.1}°{}",
                i.p50_ms,
                i.p99_ms,
                r.predictions,
                r.mean_heading_deg.unwrap_or(f64::NAN),
                if r.model_trained == Some(false) {
                    " (UNTRAINED model: meaningless)"
                } else {
                    ""
                }
            );
        }
    }
    Ok(())
}

/// `tello-yaw make-stream`.
pub fn make_stream(a: crate::cli::MakeStreamArgs) -> anyhow::Result<()> {
    use crate::video::encode::{test_pattern, EncoderConfig, H264Encoder};
    use std::io::Write;
    if a.frames == 0 || a.frames > 100_000 {
        usage!("--frames must be within 1..=100000");
    }
    let cfg = EncoderConfig {
        preset: a.preset.clone(),
        bitrate_kbps: a.bitrate,
        ..EncoderConfig::default()
    };
    let (w, h) = (cfg.width, cfg.height);
    let mut enc = H264Encoder::new(cfg).context("opening libx264")?;
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&a.out).with_context(|| format!("creating {}", a.out.display()))?,
    );
    let mut bytes = 0usize;
    for i in 0..a.frames {
        let au = enc.encode_rgb(&test_pattern(i, w, h), w, h)?;
        bytes += au.len();
        out.write_all(&au)?;
    }
    out.flush()?;
    let kbps = bytes as f64 * 8.0 / (a.frames as f64 / 30.0) / 1000.0;
    if !a.quiet {
        println!(
            "{}: {} frames, {} bytes, {:.0} kbit/s at 30 fps",
            a.out.display(),
            a.frames,
            bytes,
            kbps
        );
    }
    Ok(())
}

/// `tello-yaw views`.
pub fn views(a: crate::cli::ViewsArgs) -> anyhow::Result<()> {
    let back_mapping: crate::dataset::labels::BackMapping = a
        .back_mapping
        .parse()
        .map_err(|e| anyhow::anyhow!("--back-mapping: {e}"))?;
    if a.yaws.is_empty() && a.sample.is_none() {
        usage!("give at least one --yaw DEG or --sample N");
    }
    let args = crate::dataset::views::ViewsArgs {
        inputs: a.inputs,
        out: a.out,
        yaws_deg: a.yaws,
        sample: a.sample,
        back: a.back,
        back_mapping,
        pitch_deg: a.pitch,
        fov_deg: a.fov,
        size: a.size,
        resize: a.resize,
        frame_step: a.frame_step,
        max_frames: a.max_frames,
        seed: a.seed,
        ..crate::dataset::views::ViewsArgs::default()
    };
    let bar = super::progress_bar(0, "inputs", a.json);
    let mut progress = |p: &crate::dataset::views::ViewsProgress| {
        bar.set_length(p.inputs_total as u64);
        bar.set_position(p.inputs_done as u64);
        bar.set_message(format!("{} frames, {} views", p.frames, p.views));
    };
    let r = crate::dataset::views::run_views_with_progress(&args, &mut progress);
    bar.finish_and_clear();
    let r = r?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "{} views from {} frames of {}/{} inputs -> {} (labels: {})",
            r.views,
            r.frames,
            r.inputs_ok,
            r.inputs,
            r.out_dir.display(),
            r.labels_csv.display()
        );
        for s in &r.skipped {
            println!("  skipped {}: {}", s.path.display(), s.reason);
        }
    }
    if r.inputs_ok == 0 {
        bail!("no input could be read");
    }
    Ok(())
}
