//! Where the pictures of a view set were taken, for comparing recorded and collected sets.
//!
//! `cargo run --release --example pose_stats -- DIR FAMILY [check] [heights=72:80:90 OUT]`
//! prints one CSV row per picture: the clearance at the pose, its distance to the route, its
//! yaw off the route's heading, the largest heading change of the route over the next 200 cm,
//! the stored label and the label recomputed at the pose (with the set's target range).
//! `check` re-renders every 50th picture at heights 70-95 cm and prints the best height and
//! the mean absolute pixel difference (0 when the picture is the renderer's at that pose);
//! `heights=...` renders every 5th pose again at each height into `OUT/heights-H.rgb` (same
//! layout as `views.rgb`).
//! `cargo run --release --example pose_stats -- --map SEED FAMILY OUT.txt` writes a world's
//! floor plan (`#` wall, `E` exit, `.` free; 25 cm cells) and then its route's points (x y, cm).
use std::collections::HashMap;
use std::io::Write;

use tello_yaw::viewset::{flight_picture, ViewsMeta, TARGET_RADIUS_CM};
use tello_yaw::world::{wrap_deg, Cell, Family, World};

fn floor_plan(seed: u64, family: Family, out: &str) -> anyhow::Result<()> {
    let w = World::generate_in(family, None, seed)?;
    let mut s = format!("{} {}\n", w.grid.w, w.grid.h);
    for j in 0..w.grid.h as i64 {
        for i in 0..w.grid.w as i64 {
            s.push(match w.grid.get(i, j) {
                Some(Cell::Wall(_)) => '#',
                Some(Cell::Exit) => 'E',
                _ => '.',
            });
        }
        s.push('\n');
    }
    for p in &w.path.points {
        s.push_str(&format!("{} {}\n", p[0], p[1]));
    }
    std::fs::write(out, s)?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 3 {
        anyhow::bail!(
            "usage: pose_stats DIR FAMILY [check] [heights=H:H.. OUT] | --map SEED FAMILY OUT"
        );
    }
    if a[1] == "--map" && a.len() >= 5 {
        let family: Family = a[3].parse().map_err(anyhow::Error::msg)?;
        return floor_plan(a[2].parse()?, family, &a[4]);
    }
    let meta: ViewsMeta = serde_json::from_slice(&std::fs::read(format!("{}/views.json", a[1]))?)?;
    let family: Family = a[2].parse().map_err(anyhow::Error::msg)?;
    let g = meta.geometry();
    let check = a.iter().any(|s| s == "check");
    let heights: Vec<f32> = match a.iter().position(|s| s.starts_with("heights=")) {
        Some(k) => a[k]["heights=".len()..]
            .split(':')
            .map(str::parse)
            .collect::<Result<_, _>>()?,
        None => Vec::new(),
    };
    let heights_out = a
        .iter()
        .position(|s| s.starts_with("heights="))
        .and_then(|k| a.get(k + 1))
        .cloned();
    let mut height_files = Vec::new();
    if let Some(dir) = &heights_out {
        std::fs::create_dir_all(dir)?;
        for h in &heights {
            height_files.push(std::fs::File::create(format!("{dir}/heights-{h}.rgb"))?);
        }
    }
    let rgb = if check {
        std::fs::read(format!("{}/views.rgb", a[1]))?
    } else {
        Vec::new()
    };
    // A record's bytes (a stack: all its pictures); the current picture comes first.
    let n = g.rgb_len();
    let mut worlds: HashMap<u64, World> = HashMap::new();
    println!("i,world,clearance,route_dist,yaw_off,bend200,bearing,rebearing,best_z,best_mae");
    for (i, r) in meta.records.iter().enumerate() {
        let w = match worlds.entry(r.world) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(World::generate_in(family, None, r.world)?)
            }
        };
        let w = &*w;
        let (s, d) = w.path.nearest(r.x, r.y);
        let h = w.path.heading_at(s);
        let mut bend = 0.0f32;
        let mut t = s;
        while t < s + 200.0 {
            bend = bend.max(wrap_deg(w.path.heading_at(t) - h).abs());
            t += 10.0;
        }
        if i % 5 == 0 {
            for (z, f) in heights.iter().zip(height_files.iter_mut()) {
                f.write_all(&flight_picture(&g, w, r.x, r.y, *z, r.yaw))?;
            }
        }
        let rb = w
            .target_bearing(r.x, r.y, r.yaw, meta.target_range_cm, TARGET_RADIUS_CM)
            .unwrap_or(f32::NAN);
        let (mut best_z, mut best_mae) = (0.0f32, f64::INFINITY);
        if check && i % 50 == 0 && rgb.len() >= (i + 1) * n {
            let stored = &rgb[i * n..i * n + g.width * g.height * 3];
            for z in [70.0f32, 75.0, 80.0, 85.0, 90.0, 95.0] {
                let pic = flight_picture(&g, w, r.x, r.y, z, r.yaw);
                let sum: f64 = pic
                    .iter()
                    .zip(stored)
                    .map(|(p, q)| (f64::from(*p) - f64::from(*q)).abs())
                    .sum();
                if sum / (n as f64) < best_mae {
                    (best_z, best_mae) = (z, sum / n as f64);
                }
            }
        }
        println!(
            "{i},{},{:.1},{d:.1},{:.1},{bend:.1},{:.1},{rb:.1},{best_z},{best_mae:.2}",
            r.world,
            w.clearance(r.x, r.y),
            wrap_deg(r.yaw - h),
            r.bearing_deg
        );
    }
    Ok(())
}
