//! CPU renderers, pure and deterministic, RGB24 out. Level flight only (no roll or pitch), so
//! every image column is one vertical plane: one 2-D ray per column through the cell grid (DDA),
//! then per pixel the ray's elevation decides wall (height from the hit distance), ceiling or
//! floor (intersection with the plane, textured by world position). Beyond an exit is daylight.
//!
//! Geometry (as `docs/model-and-geometry.md`): equirect column i looks at longitude
//! `((i + 0.5)/W - 0.5)·2π` right of the yaw, row j at latitude `(0.5 - (j + 0.5)/H)·π`. The
//! perspective camera: `f = (w/2)/tan(FOV/2)`, pixel (x, y) looks along
//! `(x - (w-1)/2, -(y - (h-1)/2), f)` (right, up, forward), square pixels.

use super::map::{Cell, Grid, CELL_CM};
use super::World;

/// [`crate::tello::CAMERA_HFOV_DEG`] as the renderer's f32.
pub const TELLO_HFOV_DEG: f32 = crate::tello::CAMERA_HFOV_DEG as f32;

/// A camera pose: x east, y north, z up (cm), yaw degrees clockwise from north; level.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    /// East, cm.
    pub x: f32,
    /// North, cm.
    pub y: f32,
    /// Height above the floor, cm.
    pub z: f32,
    /// Heading, degrees clockwise from north.
    pub yaw: f32,
}

#[derive(Debug, Clone, Copy)]
struct Hit {
    /// Horizontal distance to the hit, cm.
    dist: f32,
    /// Wall material and position along the face (cm); `None` = left the grid (outdoors).
    wall: Option<(u8, f32)>,
    /// The last free cell before the hit (for its light).
    free: (i64, i64),
}

fn cast(g: &Grid, x: f32, y: f32, dx: f32, dy: f32) -> Hit {
    let (px, py) = (x / CELL_CM, y / CELL_CM);
    let (mut i, mut j) = (px.floor() as i64, py.floor() as i64);
    let mut free = (i, j);
    match g.get(i, j) {
        Some(Cell::Wall(m)) => {
            return Hit {
                dist: 0.0,
                wall: Some((m, 0.0)),
                free,
            }
        }
        None => {
            return Hit {
                dist: 0.0,
                wall: None,
                free,
            }
        }
        _ => {}
    }
    let si = if dx > 0.0 { 1 } else { -1 };
    let sj = if dy > 0.0 { 1 } else { -1 };
    let (tdx, mut tmx) = if dx.abs() > 1e-9 {
        let t = 1.0 / dx.abs();
        let f = if dx > 0.0 {
            i as f32 + 1.0 - px
        } else {
            px - i as f32
        };
        (t, f * t)
    } else {
        (f32::INFINITY, f32::INFINITY)
    };
    let (tdy, mut tmy) = if dy.abs() > 1e-9 {
        let t = 1.0 / dy.abs();
        let f = if dy > 0.0 {
            j as f32 + 1.0 - py
        } else {
            py - j as f32
        };
        (t, f * t)
    } else {
        (f32::INFINITY, f32::INFINITY)
    };
    for _ in 0..(g.w + g.h + 4) {
        let (t, xside) = if tmx < tmy {
            i += si;
            let t = tmx;
            tmx += tdx;
            (t, true)
        } else {
            j += sj;
            let t = tmy;
            tmy += tdy;
            (t, false)
        };
        match g.get(i, j) {
            Some(Cell::Wall(m)) => {
                let u = if xside { py + t * dy } else { px + t * dx } * CELL_CM;
                return Hit {
                    dist: t * CELL_CM,
                    wall: Some((m, u)),
                    free,
                };
            }
            None => {
                return Hit {
                    dist: t * CELL_CM,
                    wall: None,
                    free,
                }
            }
            _ => free = (i, j),
        }
    }
    Hit {
        dist: 1e6,
        wall: None,
        free,
    }
}

#[inline]
fn put(out: &mut [u8], at: usize, c: [f32; 3]) {
    if let Some(p) = out.get_mut(at..at + 3) {
        p[0] = c[0].clamp(0.0, 255.0) as u8;
        p[1] = c[1].clamp(0.0, 255.0) as u8;
        p[2] = c[2].clamp(0.0, 255.0) as u8;
    }
}

#[inline]
fn lit(t: [u8; 3], l: f32) -> [f32; 3] {
    [
        f32::from(t[0]) * l,
        f32::from(t[1]) * l,
        f32::from(t[2]) * l,
    ]
}

/// Shades one column: the ray at `angle` (radians clockwise from north), rows with the given
/// tangents of elevation, written at `out[offset + r * stride]`.
fn shade_column(
    w: &World,
    cam: &Camera,
    angle: f32,
    tans: &[f32],
    out: &mut [u8],
    offset: usize,
    stride: usize,
) {
    let (dx, dy) = (angle.sin(), angle.cos());
    let hit = cast(&w.grid, cam.x, cam.y, dx, dy);
    let h = w.params.wall_height_cm;
    let z = cam.z.clamp(1.0, h - 1.0);
    let ap = &w.appearance;
    let wall_light =
        0.5 * (w.floor_light(hit.free.0, hit.free.1) + w.ceil_light(hit.free.0, hit.free.1));
    let glare = w.params.glare;
    let fog = w.params.fog_per_m / 100.0;
    let fog_colour = [
        150.0 * w.params.brightness.min(1.0),
        150.0 * w.params.brightness.min(1.0),
        145.0 * w.params.brightness.min(1.0),
    ];
    let put = |out: &mut [u8], at: usize, c: [f32; 3], dist: f32| {
        if fog > 0.0 {
            let k = (-fog * dist).exp();
            put(
                out,
                at,
                [
                    c[0] * k + fog_colour[0] * (1.0 - k),
                    c[1] * k + fog_colour[1] * (1.0 - k),
                    c[2] * k + fog_colour[2] * (1.0 - k),
                ],
            );
        } else {
            put(out, at, c);
        }
    };
    for (r, &te) in tans.iter().enumerate() {
        let at = offset + r * stride;
        let slant = (1.0 + te * te).sqrt();
        let zh = z + hit.dist * te;
        if (0.0..=h).contains(&zh) {
            match hit.wall {
                Some((m, u)) => {
                    let tile = ap.walls.get(m as usize).or_else(|| ap.walls.first());
                    let t = tile.map_or([128; 3], |t| t.wall(u, zh));
                    put(out, at, lit(t, wall_light), hit.dist * slant);
                }
                None => {
                    // Daylight through the exit.
                    let c = if te > 0.0 {
                        let k = (te * 1.5).min(1.0);
                        [235.0 - 60.0 * k, 240.0 - 40.0 * k, 248.0 - 10.0 * k]
                    } else {
                        [150.0, 155.0, 140.0]
                    };
                    put(out, at, c, hit.dist * slant);
                }
            }
        } else if te > 0.0 {
            let d = (h - z) / te;
            let (x, y) = (cam.x + dx * d, cam.y + dy * d);
            let (i, j) = Grid::cell_of(x, y);
            if w.is_lamp(i, j) {
                let k = (0.4 + w.params.brightness).min(1.0);
                put(out, at, [255.0 * k, 250.0 * k, 235.0 * k], d * slant);
            } else {
                put(
                    out,
                    at,
                    lit(ap.ceiling.wrap(x, y), w.ceil_light(i, j)),
                    d * slant,
                );
            }
        } else {
            let d = z / -te;
            let (x, y) = (cam.x + dx * d, cam.y + dy * d);
            let (i, j) = Grid::cell_of(x, y);
            let mut c = lit(ap.floor.wrap(x, y), w.floor_light(i, j));
            if glare > 0.0 {
                if let Some(l) = w.nearest_lamp(i, j) {
                    // Mirror reflection of the view ray against the direction to the lamp.
                    let v = [l[0] - x, l[1] - y, h];
                    let rl = (1.0 + te * te).sqrt();
                    let vl = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                    let cos = (dx * v[0] + dy * v[1] - te * v[2]) / (rl * vl);
                    if cos > 0.9 {
                        let s = cos.powi(120) * glare * 320.0 * w.params.brightness.clamp(0.3, 1.0);
                        c = [c[0] + s, c[1] + s, c[2] + s * 0.95];
                    }
                }
            }
            put(out, at, c, d * slant);
        }
    }
}

/// The equirectangular panorama (`width` x `height`, RGB24) seen from `cam`.
pub fn equirect(w: &World, cam: &Camera, width: usize, height: usize) -> Vec<u8> {
    let mut out = vec![0u8; width * height * 3];
    let tans: Vec<f32> = (0..height)
        .map(|j| {
            let lat = (0.5 - (j as f32 + 0.5) / height as f32) * std::f32::consts::PI;
            lat.tan()
        })
        .collect();
    let yaw = cam.yaw.to_radians();
    for i in 0..width {
        let lon = ((i as f32 + 0.5) / width as f32 - 0.5) * std::f32::consts::TAU;
        shade_column(w, cam, yaw + lon, &tans, &mut out, i * 3, width * 3);
    }
    out
}

/// The perspective camera (`width` x `height`, RGB24, horizontal FOV `hfov_deg`, square
/// pixels) seen from `cam`.
pub fn perspective(w: &World, cam: &Camera, width: usize, height: usize, hfov_deg: f32) -> Vec<u8> {
    let f = (width as f32 / 2.0) / (hfov_deg.to_radians() / 2.0).tan();
    perspective_focal(w, cam, width, height, f, f)
}

/// A perspective picture with horizontal FOV `hfov_deg` and vertical FOV `vfov_deg` (pixels
/// are not square when the aspects differ: a squeezed frame).
pub fn perspective_fov(
    w: &World,
    cam: &Camera,
    width: usize,
    height: usize,
    hfov_deg: f32,
    vfov_deg: f32,
) -> Vec<u8> {
    let fx = (width as f32 / 2.0) / (hfov_deg.to_radians() / 2.0).tan();
    let fy = (height as f32 / 2.0) / (vfov_deg.to_radians() / 2.0).tan();
    perspective_focal(w, cam, width, height, fx, fy)
}

/// A perspective picture with focal lengths `f` (horizontal) and `fy` (vertical), pixels.
fn perspective_focal(
    w: &World,
    cam: &Camera,
    width: usize,
    height: usize,
    f: f32,
    fy: f32,
) -> Vec<u8> {
    let mut out = vec![0u8; width * height * 3];
    let squeeze = f / fy;
    let yaw = cam.yaw.to_radians();
    let mut tans = vec![0.0f32; height];
    for i in 0..width {
        let cx = i as f32 - (width as f32 - 1.0) / 2.0;
        let hyp = (cx * cx + f * f).sqrt();
        for (r, t) in tans.iter_mut().enumerate() {
            *t = -(r as f32 - (height as f32 - 1.0) / 2.0) * squeeze / hyp;
        }
        shade_column(w, cam, yaw + cx.atan2(f), &tans, &mut out, i * 3, width * 3);
    }
    out
}

/// The network input a model of geometry `g` gets in flight, rendered directly: the picture
/// the crop names at `ss` times its size, box-filtered down by `ss` (the area resize of the
/// flight's video path).
pub fn input_view(
    w: &World,
    cam: &Camera,
    g: &crate::model::arch::InputGeometry,
    ss: usize,
) -> Vec<u8> {
    let ss = ss.max(1);
    let big = perspective_fov(
        w,
        cam,
        g.width * ss,
        g.height * ss,
        g.view_fov_deg as f32,
        g.view_vfov_deg() as f32,
    );
    downsample(&big, g.width * ss, g.height * ss, ss)
}

/// Horizontal FOV of the centre square (height x height) of a `cam_w` x `cam_h` camera with
/// horizontal FOV `hfov_deg`: 55.3° for the Tello's 720x720 centre of 960x720 at 70°.
pub fn centre_square_fov(hfov_deg: f32, cam_w: f32, cam_h: f32) -> f32 {
    let t = (hfov_deg.to_radians() / 2.0).tan() * cam_h.min(cam_w) / cam_w;
    2.0 * t.atan().to_degrees()
}

/// What the network sees in flight (the centre 720x720 of the 960x720 frame, area-resized to
/// `side`), rendered directly: a `side·ss` square perspective view of the centre square's FOV,
/// box-filtered down by `ss`.
pub fn model_view(w: &World, cam: &Camera, hfov_deg: f32, side: usize, ss: usize) -> Vec<u8> {
    let ss = ss.max(1);
    let fov = centre_square_fov(hfov_deg, 960.0, 720.0);
    let big = perspective(w, cam, side * ss, side * ss, fov);
    downsample(&big, side * ss, side * ss, ss)
}

/// Box filter by an integer factor `k`.
pub fn downsample(rgb: &[u8], width: usize, height: usize, k: usize) -> Vec<u8> {
    let k = k.max(1);
    if k == 1 {
        return rgb.to_vec();
    }
    let (ow, oh) = (width / k, height / k);
    let mut out = vec![0u8; ow * oh * 3];
    let n = (k * k) as u32;
    for y in 0..oh {
        for x in 0..ow {
            let mut acc = [0u32; 3];
            for yy in 0..k {
                let row = (y * k + yy) * width;
                for xx in 0..k {
                    let p = (row + x * k + xx) * 3;
                    for (c, a) in acc.iter_mut().enumerate() {
                        *a += u32::from(rgb.get(p + c).copied().unwrap_or(0));
                    }
                }
            }
            let o = (y * ow + x) * 3;
            for (c, a) in acc.iter().enumerate() {
                if let Some(v) = out.get_mut(o + c) {
                    *v = ((a + n / 2) / n) as u8;
                }
            }
        }
    }
    out
}

/// Nearest-neighbour enlargement by an integer factor `k`.
pub fn upscale(rgb: &[u8], width: usize, height: usize, k: usize) -> Vec<u8> {
    let k = k.max(1);
    let ow = width * k;
    let mut out = vec![0u8; ow * height * k * 3];
    for y in 0..height {
        let src = &rgb[y * width * 3..(y + 1) * width * 3];
        let row = &mut out[y * k * ow * 3..(y * k + 1) * ow * 3];
        for (x, px) in src.chunks_exact(3).enumerate() {
            for xx in 0..k {
                let o = (x * k + xx) * 3;
                row[o..o + 3].copy_from_slice(px);
            }
        }
        for yy in 1..k {
            let (done, rest) = out.split_at_mut((y * k + yy) * ow * 3);
            let first = &done[y * k * ow * 3..(y * k + 1) * ow * 3];
            rest[..ow * 3].copy_from_slice(first);
        }
    }
    out
}

/// A planar view sampled from an equirect image (bilinear, columns wrap, rows clamp), exactly
/// the doc's formula with pitch 0: used to check the perspective renderer against the panorama.
pub fn planar_from_equirect(
    eq: &[u8],
    ew: usize,
    eh: usize,
    width: usize,
    height: usize,
    hfov_deg: f32,
    yaw_deg: f32,
) -> Vec<u8> {
    let mut out = vec![0u8; width * height * 3];
    let f = (width as f64 / 2.0) / (f64::from(hfov_deg).to_radians() / 2.0).tan();
    let yaw = f64::from(yaw_deg).to_radians();
    let (sy, cy) = yaw.sin_cos();
    let px = |x: i64, y: i64, c: usize| -> f64 {
        let x = x.rem_euclid(ew as i64) as usize;
        let y = y.clamp(0, eh as i64 - 1) as usize;
        f64::from(eq.get((y * ew + x) * 3 + c).copied().unwrap_or(0))
    };
    for y in 0..height {
        for x in 0..width {
            let c = [
                x as f64 - (width as f64 - 1.0) / 2.0,
                -(y as f64 - (height as f64 - 1.0) / 2.0),
                f,
            ];
            // R_y(yaw): + yaw turns right.
            let d = [c[0] * cy + c[2] * sy, c[1], -c[0] * sy + c[2] * cy];
            let lon = d[0].atan2(d[2]);
            let lat = d[1].atan2(d[0].hypot(d[2]));
            let u = (lon / std::f64::consts::TAU + 0.5) * ew as f64 - 0.5;
            let v = (0.5 - lat / std::f64::consts::PI) * eh as f64 - 0.5;
            let (u0, v0) = (u.floor(), v.floor());
            let (fu, fv) = (u - u0, v - v0);
            let (u0, v0) = (u0 as i64, v0 as i64);
            for ch in 0..3 {
                let a = px(u0, v0, ch) * (1.0 - fu) + px(u0 + 1, v0, ch) * fu;
                let b = px(u0, v0 + 1, ch) * (1.0 - fu) + px(u0 + 1, v0 + 1, ch) * fu;
                out[(y * width + x) * 3 + ch] =
                    (a * (1.0 - fv) + b * fv).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}
