//! Conversion cost per 960x720 frame to the model input (centre square -> 101x101 RGB) for each
//! scaler, on frames of a recording, medians over all frames (`docs/PERFORMANCE.md`, Video).
//!
//! `cargo run --release --example convert_bench -- STREAM.h264 [FRAMES] [WARM_REPEATS]`
//!
//! With `latency` as the third argument: what the flight's decode thread does per frame, on one
//! thread and nothing else (decode, then the default conversion), as JSON: decode, conversion
//! and their per-frame sum, p50 in ms, the figure to compare with the Python pipeline's
//! `total_p50_ms` (`scripts/bench-video-python.py`). `latency-fast`: the same with
//! `--fast-decode` (no deblocking, fast bilinear).

use std::time::Instant;

use tello_yaw::video::decode::{Converter, H264Decoder, PixelFormat, Rect, ScaleAlgorithm, Target};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .get(1)
        .ok_or_else(|| anyhow::anyhow!("usage: convert_bench STREAM.h264 [FRAMES]"))?;
    let frames: usize = args.get(2).map_or(Ok(300), |s| s.parse())?;
    let mode_latency = args.get(3).is_some_and(|a| a.starts_with("latency"));
    let fast = args.get(3).is_some_and(|a| a == "latency-fast");
    let warm: usize = match args.get(3) {
        Some(s) if !mode_latency => s.parse()?,
        _ => 200,
    };
    let units = tello_yaw::video::record::read_recording(path)?.units;
    let target = Target {
        width: 101,
        height: 101,
        format: PixelFormat::Rgb24,
        crop: Some(Rect::centre_square(960, 720)),
    };
    if mode_latency {
        return latency(&units, frames, &target, fast);
    }
    let algs = [
        ScaleAlgorithm::Area,
        ScaleAlgorithm::SwsArea,
        ScaleAlgorithm::FastBilinear,
    ];
    let mut convs: Vec<Converter> = algs.iter().map(|&a| Converter::new(a)).collect();
    let mut times = vec![Vec::new(); algs.len()];
    let mut dec = H264Decoder::new()?;
    for au in units.iter().take(frames) {
        if dec.decode(&au.data).is_err() {
            continue;
        }
        let Some(frame) = dec.last_frame() else {
            continue;
        };
        // Interleave the scalers frame by frame; each sees the frame straight after decoding
        // once (cold) in rotation, then everything is measured warm as well.
        for (c, t) in convs.iter_mut().zip(times.iter_mut()) {
            let t0 = Instant::now();
            let _ = c.convert(frame, &target)?;
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    // Warm: the same frame again, now in cache.
    if let Some(frame) = dec.last_frame() {
        for (a, c) in algs.iter().zip(convs.iter_mut()) {
            let mut t: Vec<f64> = (0..warm)
                .map(|_| {
                    let t0 = Instant::now();
                    let _ = c.convert(frame, &target);
                    t0.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            t.sort_by(f64::total_cmp);
            println!(
                "{a:?} warm (same frame, in cache): p50 {:.3} ms",
                t[t.len() / 2]
            );
        }
    }
    for (a, mut t) in algs.iter().zip(times) {
        t.sort_by(f64::total_cmp);
        println!(
            "{a:?}: p50 {:.3} ms, p10 {:.3} ms over {} frames",
            t[t.len() / 2],
            t[t.len() / 10],
            t.len()
        );
    }
    Ok(())
}

fn latency(
    units: &[tello_yaw::video::annexb::AccessUnit<std::time::Duration>],
    frames: usize,
    target: &Target,
    fast: bool,
) -> anyhow::Result<()> {
    let mut dec = if fast {
        H264Decoder::with_options(ScaleAlgorithm::FastBilinear, true)?
    } else {
        H264Decoder::new()?
    };
    let (mut d, mut c, mut t) = (Vec::new(), Vec::new(), Vec::new());
    for au in units.iter().take(frames) {
        let t0 = Instant::now();
        if dec.decode(&au.data).is_err() {
            continue;
        }
        let t1 = Instant::now();
        dec.convert(target)?;
        let t2 = Instant::now();
        d.push((t1 - t0).as_secs_f64() * 1e3);
        c.push((t2 - t1).as_secs_f64() * 1e3);
        t.push((t2 - t0).as_secs_f64() * 1e3);
    }
    let p50 = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    println!(
        "{{\"frames\": {}, \"decode_p50_ms\": {:.4}, \"convert_p50_ms\": {:.4}, \"total_p50_ms\": {:.4}}}",
        t.len(),
        p50(d),
        p50(c),
        p50(t)
    );
    Ok(())
}
