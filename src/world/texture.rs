//! Procedural surface textures, baked once per world into small tiles at 1 cm per texel: brick,
//! concrete, corrugated metal, plain paint (texture-poor), doors; floor tiles, wood, concrete;
//! ceiling panels. Soot darkens walls from the floor up. All values come from an integer hash, so a
//! seed gives the same bytes on every machine.

/// Wall tile width, cm (a whole number of bricks, panels and planks).
pub const WALL_TILE_W: usize = 240;
/// Wall tile height, cm (walls are at most this tall).
pub const WALL_TILE_H: usize = 320;
/// Floor and ceiling tile side, cm.
pub const FLAT_TILE: usize = 240;

/// What a surface is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Material {
    /// Bricks 24 x 8 cm with mortar joints.
    Brick,
    /// Cast concrete with formwork lines and pores.
    Concrete,
    /// Corrugated / panelled metal with rivets.
    Metal,
    /// Smooth paint: almost no texture (a failure mode of the paper).
    Plain,
    /// A door frame (wood).
    Door,
    /// 30 cm floor tiles.
    Tiles,
    /// Wooden planks.
    Wood,
    /// Ceiling panels on a 60 cm grid.
    Panels,
}

/// A baked texture: `w` x `h` RGB texels, 1 cm each.
#[derive(Debug, Clone, PartialEq)]
pub struct Tile {
    /// Width, texels.
    pub w: usize,
    /// Height, texels.
    pub h: usize,
    /// Row-major RGB.
    pub data: Vec<[u8; 3]>,
}

impl Tile {
    /// The texel at (u, v) cm, wrapping in both directions.
    #[inline]
    pub fn wrap(&self, u: f32, v: f32) -> [u8; 3] {
        let i = (u as i64).rem_euclid(self.w as i64) as usize;
        let j = (v as i64).rem_euclid(self.h as i64) as usize;
        self.data.get(j * self.w + i).copied().unwrap_or([0; 3])
    }

    /// The texel at (u, v) cm, wrapping in u and clamping v (walls: v = height above the floor).
    #[inline]
    pub fn wall(&self, u: f32, v: f32) -> [u8; 3] {
        let i = (u as i64).rem_euclid(self.w as i64) as usize;
        let j = (v.max(0.0) as usize).min(self.h - 1);
        self.data.get(j * self.w + i).copied().unwrap_or([0; 3])
    }
}

/// 32-bit integer hash of a lattice point and a seed.
#[inline]
pub fn hash(x: i64, y: i64, seed: u64) -> u32 {
    let mut z = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) as u32
}

/// Hash mapped to [0, 1).
#[inline]
pub fn hash01(x: i64, y: i64, seed: u64) -> f32 {
    (hash(x, y, seed) >> 8) as f32 / (1u32 << 24) as f32
}

/// Smooth value noise in [0, 1), period `period` lattice cells in x (0 = none).
fn vnoise(x: f32, y: f32, seed: u64, period: i64) -> f32 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (xi as i64, yi as i64);
    let px = |i: i64| if period > 0 { i.rem_euclid(period) } else { i };
    let h = |i: i64, j: i64| hash01(px(i), j, seed);
    let a = h(xi, yi) + (h(xi + 1, yi) - h(xi, yi)) * sx;
    let b = h(xi, yi + 1) + (h(xi + 1, yi + 1) - h(xi, yi + 1)) * sx;
    a + (b - a) * sy
}

/// Fractal noise in about [0, 1): `oct` octaves, finest first at `scale` cm per lattice cell;
/// periodic over `tile_w` cm in x so that tiles wrap without a seam.
fn fbm(u: f32, v: f32, scale: f32, oct: u32, seed: u64, tile_w: usize) -> f32 {
    let (mut sum, mut amp, mut norm, mut s) = (0.0, 1.0, 0.0, scale);
    for o in 0..oct {
        let period = (tile_w as f32 / s).round() as i64;
        sum += amp * vnoise(u / s, v / s, seed.wrapping_add(u64::from(o)), period.max(1));
        norm += amp;
        amp *= 0.5;
        s *= 0.5;
    }
    sum / norm
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    [c[0] * k, c[1] * k, c[2] * k]
}

fn to_u8(c: [f32; 3]) -> [u8; 3] {
    [
        c[0].clamp(0.0, 255.0) as u8,
        c[1].clamp(0.0, 255.0) as u8,
        c[2].clamp(0.0, 255.0) as u8,
    ]
}

/// Style of one baked texture.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Style {
    /// The material.
    pub material: Material,
    /// Base colour, RGB 0-255.
    pub colour: [f32; 3],
    /// Soot: 0 clean .. 1 black at the bottom.
    pub soot: f32,
    /// Seed of the pattern.
    pub seed: u64,
}

fn texel(st: &Style, u: f32, v: f32, tile_w: usize) -> [f32; 3] {
    let s = st.seed;
    let base = st.colour;
    let n = fbm(u, v, 16.0, 3, s, tile_w);
    match st.material {
        Material::Brick => {
            let row = (v / 8.0).floor() as i64;
            let off = if row % 2 == 0 { 0.0 } else { 12.0 };
            let col = ((u + off) / 24.0).floor() as i64;
            let bu = (u + off).rem_euclid(24.0);
            let bv = v.rem_euclid(8.0);
            if bu < 1.2 || bv < 1.2 {
                scale([200.0, 195.0, 185.0], 0.75 + 0.2 * n)
            } else {
                let k = 0.7 + 0.5 * hash01(col.rem_euclid((tile_w / 24) as i64), row, s);
                scale(base, k * (0.85 + 0.3 * n))
            }
        }
        Material::Concrete => {
            let pore = if hash01(u as i64, v as i64, s ^ 7) > 0.985 {
                0.6
            } else {
                1.0
            };
            let line = if v.rem_euclid(60.0) < 0.8 || u.rem_euclid(120.0) < 0.8 {
                0.8
            } else {
                1.0
            };
            scale(base, (0.7 + 0.5 * n) * pore * line)
        }
        Material::Metal => {
            let ridge = 0.85 + 0.15 * ((u / 8.0) * std::f32::consts::TAU).cos();
            let panel = if u.rem_euclid(120.0) < 1.0 || v.rem_euclid(100.0) < 1.0 {
                0.5
            } else {
                1.0
            };
            let rivet = {
                let (ru, rv) = (u.rem_euclid(30.0) - 15.0, v.rem_euclid(100.0) - 4.0);
                if ru * ru + rv * rv < 2.0 {
                    1.35
                } else {
                    1.0
                }
            };
            let streak = 0.9 + 0.2 * vnoise(u / 2.0, v / 60.0, s, (tile_w / 2) as i64);
            scale(base, ridge * panel * rivet * streak * (0.9 + 0.2 * n))
        }
        Material::Plain => scale(base, 0.98 + 0.04 * n),
        Material::Door => {
            let frame = u.rem_euclid(120.0);
            let k = if !(8.0..=112.0).contains(&frame) {
                0.55
            } else {
                0.8 + 0.3 * vnoise(u / 1.5, v / 40.0, s, (tile_w as f32 / 1.5) as i64)
            };
            scale(base, k)
        }
        Material::Tiles => {
            let (a, b) = ((u / 30.0).floor() as i64, (v / 30.0).floor() as i64);
            if u.rem_euclid(30.0) < 0.8 || v.rem_euclid(30.0) < 0.8 {
                scale(base, 0.45)
            } else {
                let k = if (a + b) % 2 == 0 { 1.0 } else { 0.8 };
                scale(base, k * (0.9 + 0.15 * n))
            }
        }
        Material::Wood => {
            let plank = (v / 15.0).floor() as i64;
            let shift = hash01(plank, 0, s) * 120.0;
            let edge = v.rem_euclid(15.0) < 0.6 || (u + shift).rem_euclid(120.0) < 0.6;
            let grain = 0.85 + 0.25 * vnoise(u / 12.0, v / 1.2, s ^ plank as u64, 20);
            let k = 0.8 + 0.4 * hash01(plank, 1, s);
            scale(base, if edge { 0.4 } else { k * grain })
        }
        Material::Panels => {
            if u.rem_euclid(60.0) < 1.5 || v.rem_euclid(60.0) < 1.5 {
                scale(base, 0.6)
            } else {
                let dots = if hash01(u as i64, v as i64, s) > 0.97 {
                    0.85
                } else {
                    1.0
                };
                scale(base, (0.93 + 0.1 * n) * dots)
            }
        }
    }
}

/// Bakes a wall tile (v = 0 at the floor; soot strongest there).
pub fn bake_wall(st: &Style) -> Tile {
    let (w, h) = (WALL_TILE_W, WALL_TILE_H);
    let mut data = Vec::with_capacity(w * h);
    for j in 0..h {
        for i in 0..w {
            let (u, v) = (i as f32 + 0.5, j as f32 + 0.5);
            let mut c = texel(st, u, v, w);
            if st.soot > 0.0 {
                let rise = (1.0 - v / 180.0).max(0.0);
                let blot = fbm(u, v, 40.0, 3, st.seed ^ 0x50, w);
                let drip = vnoise(u / 6.0, v / 80.0, st.seed ^ 0x51, (w / 6) as i64);
                let k = (st.soot * (rise * 0.8 + 0.5 * blot * blot + 0.3 * drip * rise)).min(0.92);
                c = mix(c, [15.0, 12.0, 10.0], k);
            }
            data.push(to_u8(c));
        }
    }
    Tile { w, h, data }
}

/// Bakes a floor or ceiling tile.
pub fn bake_flat(st: &Style) -> Tile {
    let n = FLAT_TILE;
    let mut data = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            let (u, v) = (i as f32 + 0.5, j as f32 + 0.5);
            let mut c = texel(st, u, v, n);
            if st.soot > 0.0 {
                let blot = fbm(u, v, 50.0, 2, st.seed ^ 0x52, n);
                c = mix(c, [20.0, 18.0, 15.0], (st.soot * 0.6 * blot).min(0.8));
            }
            data.push(to_u8(c));
        }
    }
    Tile { w: n, h: n, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_are_deterministic_and_varied() {
        let st = Style {
            material: Material::Brick,
            colour: [170.0, 80.0, 60.0],
            soot: 0.3,
            seed: 5,
        };
        let a = bake_wall(&st);
        let b = bake_wall(&st);
        assert_eq!(a, b);
        let lum: Vec<f32> = a
            .data
            .iter()
            .map(|p| f32::from(p[0]) + f32::from(p[1]) + f32::from(p[2]))
            .collect();
        let mean = lum.iter().sum::<f32>() / lum.len() as f32;
        let var = lum.iter().map(|l| (l - mean).powi(2)).sum::<f32>() / lum.len() as f32;
        assert!(var.sqrt() > 20.0, "brick has contrast");
        let plain = bake_wall(&Style {
            material: Material::Plain,
            soot: 0.0,
            ..st
        });
        let lp: Vec<f32> = plain.data.iter().map(|p| f32::from(p[0])).collect();
        let mp = lp.iter().sum::<f32>() / lp.len() as f32;
        let vp = lp.iter().map(|l| (l - mp).powi(2)).sum::<f32>() / lp.len() as f32;
        assert!(vp.sqrt() < 3.0, "plain is texture-poor");
    }
}
