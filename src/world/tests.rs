//! Tests of worlds: determinism, renderer geometry, path validity, collisions.

use super::render::{equirect, perspective, planar_from_equirect};
use super::texture::Tile;
use super::*;

fn solid(c: [u8; 3], w: usize, h: usize) -> Tile {
    Tile {
        w,
        h,
        data: vec![c; w * h],
    }
}

#[test]
fn same_seed_same_bytes() {
    let a = World::generate(7).unwrap();
    let b = World::generate(7).unwrap();
    let cam = Camera {
        x: a.start.x,
        y: a.start.y,
        z: 80.0,
        yaw: a.start.yaw,
    };
    assert_eq!(equirect(&a, &cam, 256, 128), equirect(&b, &cam, 256, 128));
    assert_eq!(
        perspective(&a, &cam, 96, 72, 70.0),
        perspective(&b, &cam, 96, 72, 70.0)
    );
    assert_eq!(a.path, b.path);
    let c = World::generate(8).unwrap();
    let cam_c = Camera {
        x: c.start.x,
        y: c.start.y,
        z: 80.0,
        yaw: c.start.yaw,
    };
    assert_ne!(equirect(&a, &cam, 256, 128), equirect(&c, &cam_c, 256, 128));
}

/// A corridor 2 m wide running north, closed by a red wall (material 1).
fn corridor() -> World {
    let mut rows = vec!["#111111111#"];
    rows.extend(std::iter::repeat_n("#.........#", 30));
    rows.push("###########");
    let mut w = World::from_grid(Grid::from_ascii(&rows), vec![], false).unwrap();
    let h = texture::WALL_TILE_H;
    w.appearance.walls[0] = solid([90, 90, 90], 16, h);
    w.appearance.walls[1] = solid([200, 20, 20], 16, h);
    w.appearance.floor = solid([20, 160, 20], 16, 16);
    w.appearance.ceiling = solid([20, 20, 160], 16, 16);
    w
}

#[test]
fn wall_at_known_distance_has_expected_height() {
    let w = corridor();
    let hgt = w.params.wall_height_cm;
    // The red wall's face is at y = 31 cells.
    let face = 31.0 * CELL_CM;
    for (d, width) in [(200.0f32, 161usize), (400.0, 161), (600.0, 321)] {
        let cam = Camera {
            x: 5.5 * CELL_CM,
            y: face - d,
            z: 80.0,
            yaw: 0.0,
        };
        let height = width * 3 / 4;
        let img = perspective(&w, &cam, width, height, 70.0);
        let f = (width as f32 / 2.0) / 35f32.to_radians().tan();
        let col = width / 2;
        let red: Vec<usize> = (0..height)
            .filter(|&r| {
                let p = &img[(r * width + col) * 3..(r * width + col) * 3 + 3];
                p[0] > 20 && p[0] > 3 * p[1] && p[0] > 3 * p[2]
            })
            .collect();
        // Clipped by the frame when near; compare the visible span with the prediction.
        let top = (height as f32 - 1.0) / 2.0 - f * (hgt - 80.0) / d;
        let bottom = (height as f32 - 1.0) / 2.0 + f * 80.0 / d;
        let want = bottom.min(height as f32 - 0.5) - top.max(-0.5);
        let got = red.len() as f32;
        assert!(
            (got - want).abs() <= 2.0,
            "d {d}: {got} rows, want {want:.1}"
        );
        let first = red.first().copied().unwrap_or(0) as f32;
        if top > 0.0 {
            assert!((first - top).abs() <= 1.0, "top row {first}, want {top:.1}");
        }
    }
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(x.abs_diff(*y)))
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn perspective_matches_planar_view_of_equirect() {
    for (seed, poor, tol) in [(3u64, true, 2.5), (5, false, 9.0)] {
        let mut p = WorldParams::from_seed(seed);
        p.texture_poor = poor;
        p.glare = 0.0;
        let w = World::generate_with(seed, p).unwrap();
        let s = w.path.point_at(150.0);
        for yaw_off in [0.0f32, 40.0, -100.0] {
            let cam = Camera {
                x: s[0],
                y: s[1],
                z: 80.0,
                yaw: w.path.heading_at(150.0) + yaw_off,
            };
            let eq = equirect(&w, &Camera { yaw: 0.0, ..cam }, 4096, 2048);
            let persp = perspective(&w, &cam, 160, 120, 70.0);
            let planar = planar_from_equirect(&eq, 4096, 2048, 160, 120, 70.0, cam.yaw);
            let d = mean_abs_diff(&persp, &planar);
            assert!(d < tol, "seed {seed} yaw {yaw_off}: mean |diff| {d:.2}");
        }
    }
}

#[test]
fn equirect_centre_column_looks_along_yaw() {
    let w = corridor();
    let cam = Camera {
        x: 5.5 * CELL_CM,
        y: 10.0 * CELL_CM,
        z: 80.0,
        yaw: 0.0,
    };
    let (ew, eh) = (512usize, 256usize);
    let eq = equirect(&w, &cam, ew, eh);
    let p = &eq[(eh / 2 * ew + ew / 2) * 3..(eh / 2 * ew + ew / 2) * 3 + 3];
    assert!(
        p[0] > 20 && p[0] > 3 * p[1],
        "centre sees the red end wall: {p:?}"
    );
    // Facing south, the centre sees the grey wall behind; the red wall is at the seam.
    let eq = equirect(&w, &Camera { yaw: 180.0, ..cam }, ew, eh);
    let p = &eq[(eh / 2 * ew + ew / 2) * 3..(eh / 2 * ew + ew / 2) * 3 + 3];
    assert!(p[0] < 2 * p[1], "{p:?}");
    let p = &eq[(eh / 2 * ew) * 3..(eh / 2 * ew) * 3 + 3];
    assert!(p[0] > 20 && p[0] > 3 * p[1], "seam sees red: {p:?}");
}

#[test]
fn paths_avoid_walls_and_end_at_an_exit() {
    for seed in 0..25 {
        let w = World::generate(seed).unwrap();
        let pts = &w.path.points;
        assert!(pts.len() > 20, "seed {seed}: path too short");
        let last = *pts.last().unwrap();
        assert!(w.is_out(last[0], last[1]), "seed {seed}: path ends inside");
        for (k, p) in pts.iter().enumerate() {
            if k + 1 < pts.len() {
                assert!(
                    !w.sweep_collides(*p, pts[k + 1], 15.0),
                    "seed {seed}: path touches a wall at {p:?}"
                );
            }
        }
        // From random free cells too.
        let mut n = 0;
        for (k, c) in w.grid.cells().iter().enumerate().step_by(37) {
            if *c != Cell::Free {
                continue;
            }
            let [x, y] = Grid::centre((k % w.grid.w) as i64, (k / w.grid.w) as i64);
            let p = w.path_from(x, y).unwrap();
            let e = *p.points.last().unwrap();
            assert!(w.is_out(e[0], e[1]));
            for s in p.points.windows(2) {
                assert!(!w.sweep_collides(s[0], s[1], 0.0), "seed {seed}");
            }
            n += 1;
        }
        assert!(n > 5);
    }
}

#[test]
fn worlds_are_not_trivial() {
    // The recovery path turns: the total absolute turning is well above a straight corridor's.
    let mut turning = Vec::new();
    for seed in 0..20 {
        let w = World::generate(seed).unwrap();
        let mut t = 0.0;
        let mut s = 0.0;
        while s + 50.0 < w.path.length() {
            t += wrap_deg(w.path.heading_at(s + 50.0) - w.path.heading_at(s)).abs();
            s += 50.0;
        }
        turning.push(t);
    }
    let min = turning.iter().copied().fold(f32::INFINITY, f32::min);
    assert!(min >= 90.0, "{turning:?}");
}

#[test]
fn collision_detection() {
    let g = Grid::from_ascii(&["#####", "#.#.#", "#.#.#", "#...#", "#####"]);
    let w = World::from_grid(g, vec![], false).unwrap();
    let c = CELL_CM;
    // Centre of a free cell, small drone: clear. Near the wall: collides.
    assert!(!w.collides(1.5 * c, 2.5 * c, 10.0));
    assert!(w.collides(1.5 * c + 5.0, 2.5 * c, 10.0));
    // Through the thin wall between two free cells: the sweep catches it.
    assert!(w.sweep_collides([1.5 * c, 3.5 * c], [3.5 * c, 3.5 * c], 0.0));
    assert!(!w.sweep_collides([1.5 * c, 1.5 * c], [3.5 * c, 1.5 * c], 5.0));
    assert!(w.is_out(-1.0, 10.0));
}

#[test]
fn variety_of_appearance() {
    let mut poor = 0;
    let mut dark = 0;
    let mut glare = 0;
    for seed in 0..40 {
        let p = WorldParams::from_seed(seed);
        poor += usize::from(p.texture_poor);
        dark += usize::from(p.brightness < 0.3);
        glare += usize::from(p.glare > 0.0);
    }
    assert!(poor > 2 && dark > 1 && glare > 4, "{poor} {dark} {glare}");
}
