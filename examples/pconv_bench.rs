//! Times the point-convolution kernel on the small network's six layers, the AVX2 path with
//! and without skipping the taps that read only padding, and with the other loop order
//! (`PointConv::point_major` flipped), interleaved in one process.
//!
//! cargo run --release --example pconv_bench -- [ROUNDS] [PASSES]

use std::time::Instant;

use tello_yaw::kernels::pconv::{Conv2dGeometry, PointConv};
use tello_yaw::kernels::Isa;

fn main() -> anyhow::Result<()> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let rounds = args.first().copied().unwrap_or(9);
    let passes = args.get(1).copied().unwrap_or(300);
    let layers = [
        (32, (3, 101, 101), 2),
        (64, (32, 51, 51), 2),
        (64, (64, 26, 26), 2),
        (128, (64, 13, 13), 2),
        (128, (128, 7, 7), 2),
        (128, (128, 4, 4), 1),
    ];
    let mut rows = Vec::new();
    for (o, input, stride) in layers {
        let geo = Conv2dGeometry {
            input,
            kernel: (3, 3),
            stride,
            pad: (1, 1, 1, 1),
        };
        let k = input.0 * 9;
        let w: Vec<f32> = (0..o * k)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 500.0)
            .collect();
        let b = vec![0.01f32; o];
        let skip = PointConv::conv2d(&w, &b, o, geo, true)?.with_layout(true, true)?;
        let full = skip.clone().skipping_padding(false);
        let flipped = skip.clone().point_major(!skip.is_point_major());
        let x: Vec<f32> = (0..input.0 * input.1 * input.2)
            .map(|i| ((i * 13 % 17) as f32) / 17.0)
            .collect();
        let mut padded = Vec::new();
        skip.pad_into(&x, &mut padded)?;
        let mut y = vec![0.0f32; skip.output_len()];
        let (mut ts, mut tf, mut to) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..rounds {
            for (conv, t) in [(&full, &mut tf), (&skip, &mut ts), (&flipped, &mut to)] {
                let t0 = Instant::now();
                for _ in 0..passes {
                    conv.run_with(Isa::Avx2, &padded, &mut y)?;
                }
                t.push(t0.elapsed().as_secs_f64() * 1e6 / passes as f64);
            }
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (f, s, r) = (med(&mut tf), med(&mut ts), med(&mut to));
        let order = if skip.is_point_major() {
            "point-major"
        } else {
            "channel-major"
        };
        rows.push((format!("{input:?} -> {o}, stride {stride}"), f, s, r, order));
    }
    let (mut sf, mut ss, mut sr) = (0.0, 0.0, 0.0);
    for (name, f, s, r, order) in &rows {
        println!(
            "{name:32} every tap {f:8.1} us  skipping {s:8.1} us ({order}) {:.3}x  \
             other loop order {r:8.1} us {:.3}x",
            s / f,
            r / s
        );
        sf += f;
        ss += s;
        sr += r;
    }
    println!(
        "{:32} every tap {sf:8.1} us  skipping {ss:8.1} us  {:.3}x  other loop order {sr:8.1} us \
         {:.3}x",
        "sum",
        ss / sf,
        sr / ss
    );
    Ok(())
}
