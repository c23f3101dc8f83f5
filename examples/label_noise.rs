//! How much the labels move when the pose moves a little (a diagnosis of label noise).
//!
//! `cargo run --release --example label_noise -- FAMILY SEED0 WORLDS [RANGE_CM]` samples poses
//! along each world's route (lateral offsets up to 40 cm, yaw offsets up to 25°), computes the
//! visible target's bearing there and at 8 poses 4 cm away (same yaw), and prints the share of
//! those neighbours whose label differs by more than 5°, 10° and 20°, split by whether the
//! label lies inside the 35° half FOV.
use rand::{Rng, SeedableRng};
use tello_yaw::viewset::TARGET_RADIUS_CM;
use tello_yaw::world::{wrap_deg, Family, World};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        anyhow::bail!("usage: label_noise FAMILY SEED0 WORLDS [RANGE_CM]");
    }
    let family: Family = a[1].parse().map_err(|e| anyhow::anyhow!("{e}"))?;
    let seed0: u64 = a[2].parse()?;
    let n: u64 = a[3].parse()?;
    let range: f32 = a.get(4).map_or(Ok(75.0), |s| s.parse())?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut d_in = Vec::new();
    let mut d_out = Vec::new();
    for seed in seed0..seed0 + n {
        let w = World::generate_in(family, None, seed)?;
        let len = w.path.length();
        let mut s = 0.0;
        while s < len {
            let p = w.path.point_at(s);
            let h = w.path.heading_at(s);
            let lat: f32 = rng.gen_range(-40.0..40.0);
            let (sx, cy) = ((h + 90.0).to_radians().sin(), (h + 90.0).to_radians().cos());
            let (x, y) = (p[0] + lat * sx, p[1] + lat * cy);
            let yaw = h + rng.gen_range(-25.0..25.0);
            s += 20.0;
            if w.collides(x, y, TARGET_RADIUS_CM) {
                continue;
            }
            let Some(b0) = w.target_bearing(x, y, yaw, range, TARGET_RADIUS_CM) else {
                continue;
            };
            for k in 0..8 {
                let t = (k as f32 * 45.0).to_radians();
                let (xx, yy) = (x + 4.0 * t.sin(), y + 4.0 * t.cos());
                if let Some(b) = w.target_bearing(xx, yy, yaw, range, TARGET_RADIUS_CM) {
                    let d = wrap_deg(b - b0).abs();
                    if b0.abs() <= 35.0 {
                        d_in.push(d);
                    } else {
                        d_out.push(d);
                    }
                }
            }
        }
    }
    for (name, d) in [("inside", &mut d_in), ("beyond", &mut d_out)] {
        d.sort_by(f32::total_cmp);
        let share = |t: f32| d.iter().filter(|&&x| x > t).count() as f32 / d.len().max(1) as f32;
        let q = |f: f32| {
            d.get(((d.len() as f32 - 1.0) * f) as usize)
                .copied()
                .unwrap_or(0.0)
        };
        println!(
            "{family:?} {name}: {} pairs, median {:.2}°, p90 {:.2}°, p99 {:.2}°, >5° {:.1} %, >10° {:.1} %, >20° {:.1} %",
            d.len(),
            q(0.5),
            q(0.9),
            q(0.99),
            100.0 * share(5.0),
            100.0 * share(10.0),
            100.0 * share(20.0)
        );
    }
    Ok(())
}
