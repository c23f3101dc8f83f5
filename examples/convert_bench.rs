//! Conversion cost per 960x720 frame to the model input (centre square -> 101x101 RGB) for each
//! scaler, on frames of a recording, medians over all frames (`docs/PERFORMANCE.md`, Video).
//!
//! `cargo run --release --example convert_bench -- STREAM.h264 [FRAMES]`

use std::time::Instant;

use tello_yaw::video::decode::{Converter, H264Decoder, PixelFormat, Rect, ScaleAlgorithm, Target};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .get(1)
        .ok_or_else(|| anyhow::anyhow!("usage: convert_bench STREAM.h264 [FRAMES]"))?;
    let frames: usize = args.get(2).map_or(Ok(300), |s| s.parse())?;
    let warm: usize = args.get(3).map_or(Ok(200), |s| s.parse())?;
    let units = tello_yaw::video::record::read_recording(path)?.units;
    let target = Target {
        width: 101,
        height: 101,
        format: PixelFormat::Rgb24,
        crop: Some(Rect::centre_square(960, 720)),
    };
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
