//! Procedural worlds for training data and closed-loop tests, pure (no I/O): a seed gives a
//! floor plan ([`map`]: corridors 1.5-3 m wide, junctions, dead ends, rooms with pillars,
//! doorways, one or more exits), an appearance ([`texture`]: brick, concrete, metal, soot, floor
//! and ceiling, bright to near-dark lighting, optional floor glare, texture-poor walls, several
//! equally open ways), the recovery path from any point to an exit ([`Path`]: cost-weighted
//! shortest path on the grid, smoothed), and CPU renderers ([`render`]: equirectangular panorama
//! and the Tello's perspective camera, RGB24, one ray per column).
//!
//! Conventions are the simulator's: x east, y north (cm), z up, yaw in degrees clockwise from
//! north; a panorama's centre column looks along the yaw.

pub mod family;
pub mod map;
pub mod render;
pub mod texture;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use family::{Condition, Family};
pub use map::{Cell, Grid, PlanParams, CELL_CM};
pub use render::{Camera, TELLO_HFOV_DEG};
use texture::{Material, Style, Tile};

/// Errors of world generation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// The plan has no exit.
    #[error("world {0}: no exit")]
    NoExit(u64),
    /// No start cell reaches an exit.
    #[error("world {0}: no start with a path to an exit")]
    NoPath(u64),
    /// Unusable settings.
    #[error("bad world parameters: {0}")]
    BadParams(String),
}

/// Everything a seed decides.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorldParams {
    /// Floor plan settings.
    pub plan: PlanParams,
    /// Wall (= ceiling) height, cm.
    pub wall_height_cm: f32,
    /// Overall light level: 1 = well lit office, 0.1 = near dark.
    pub brightness: f32,
    /// Specular floor glare under the lamps, 0 = none.
    pub glare: f32,
    /// Plain, almost textureless walls, floor and ceiling.
    pub texture_poor: bool,
    /// Several equally open ways: more loops and two exits.
    pub ambiguous: bool,
    /// Soot on walls, 0..1.
    pub soot: f32,
    /// Smoke or fog: the fraction of a colour kept over 1 m is `exp(-fog_per_m)` (0 = clear).
    #[serde(default)]
    pub fog_per_m: f32,
}

impl WorldParams {
    /// The settings a seed gives: variety in size, lighting and failure modes.
    pub fn from_seed(seed: u64) -> WorldParams {
        let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0x05EE_D0F3_011D);
        let ambiguous = r.gen_bool(0.2);
        let plan = PlanParams {
            nodes_x: r.gen_range(4..=6),
            nodes_y: r.gen_range(4..=6),
            spacing: 20,
            extra_loops: if ambiguous { 4 } else { r.gen_range(0..=1) },
            exits: if ambiguous { 2 } else { 1 },
            room_prob: 0.25,
            door_prob: 0.3,
        };
        let brightness = if r.gen_bool(0.7) {
            r.gen_range(0.6..1.15)
        } else {
            r.gen_range(0.08..0.6)
        };
        WorldParams {
            plan,
            wall_height_cm: r.gen_range(250.0..300.0),
            brightness,
            glare: if r.gen_bool(0.3) {
                r.gen_range(0.5..1.5)
            } else {
                0.0
            },
            texture_poor: r.gen_bool(0.2),
            ambiguous,
            soot: if r.gen_bool(0.4) {
                r.gen_range(0.2..0.8)
            } else {
                0.0
            },
            fog_per_m: 0.0,
        }
    }

    fn validate(&self) -> Result<(), WorldError> {
        let p = &self.plan;
        if !(2..=20).contains(&p.nodes_x) || !(2..=20).contains(&p.nodes_y) {
            return Err(WorldError::BadParams(
                "nodes must be 2..=20 per side".into(),
            ));
        }
        if !(12..=60).contains(&p.spacing) {
            return Err(WorldError::BadParams(
                "spacing must be 12..=60 cells".into(),
            ));
        }
        if !(100.0..=320.0).contains(&self.wall_height_cm) {
            return Err(WorldError::BadParams(
                "wall height must be 100..=320 cm".into(),
            ));
        }
        if !(self.fog_per_m.is_finite() && (0.0..=5.0).contains(&self.fog_per_m)) {
            return Err(WorldError::BadParams(
                "fog must be in 0..=5 per metre".into(),
            ));
        }
        if !(self.brightness.is_finite() && self.brightness > 0.0 && self.brightness < 10.0) {
            return Err(WorldError::BadParams(
                "brightness must be in (0, 10)".into(),
            ));
        }
        Ok(())
    }
}

/// The look of a world: baked textures and lights.
#[derive(Debug, Clone)]
pub struct Appearance {
    /// Wall textures; [`Cell::Wall`] values index this.
    pub walls: Vec<Tile>,
    /// Their styles (for reports).
    pub wall_styles: Vec<Style>,
    /// Floor.
    pub floor: Tile,
    /// Ceiling.
    pub ceiling: Tile,
    /// Floor and ceiling styles.
    pub flat_styles: [Style; 2],
}

/// A 2-D pose: x east, y north (cm), yaw degrees clockwise from north.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    /// East, cm.
    pub x: f32,
    /// North, cm.
    pub y: f32,
    /// Heading, degrees clockwise from north.
    pub yaw: f32,
}

/// A polyline resampled every [`Path::STEP`] cm, with arc length.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Path {
    /// Points, cm.
    pub points: Vec<[f32; 2]>,
    cum: Vec<f32>,
}

/// Bearing (degrees clockwise from north) from `a` to `b`.
pub fn bearing(a: [f32; 2], b: [f32; 2]) -> f32 {
    (b[0] - a[0]).atan2(b[1] - a[1]).to_degrees()
}

pub use crate::numeric::wrap_deg;

impl Path {
    /// Point spacing after resampling, cm.
    pub const STEP: f32 = 10.0;

    /// Resamples a polyline every [`Path::STEP`] cm.
    pub fn from_polyline(pts: &[[f32; 2]]) -> Path {
        let mut points: Vec<[f32; 2]> = Vec::new();
        let Some(&first) = pts.first() else {
            return Path {
                points,
                cum: Vec::new(),
            };
        };
        points.push(first);
        let mut carry = 0.0f32;
        for w in pts.windows(2) {
            let (a, b) = (w[0], w[1]);
            let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            let mut s = Path::STEP - carry;
            while s <= len {
                let t = s / len;
                points.push([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]);
                s += Path::STEP;
            }
            carry = len - (s - Path::STEP);
        }
        if let Some(&last) = pts.last() {
            if points.last() != Some(&last) {
                points.push(last);
            }
        }
        let mut cum = Vec::with_capacity(points.len());
        let mut acc = 0.0;
        for (k, p) in points.iter().enumerate() {
            if k > 0 {
                let q = points[k - 1];
                acc += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
            }
            cum.push(acc);
        }
        Path { points, cum }
    }

    /// Length, cm.
    pub fn length(&self) -> f32 {
        self.cum.last().copied().unwrap_or(0.0)
    }

    fn index_at(&self, s: f32) -> usize {
        self.cum
            .partition_point(|&c| c < s)
            .min(self.points.len().saturating_sub(1))
    }

    /// The point at arc length `s` (clamped).
    pub fn point_at(&self, s: f32) -> [f32; 2] {
        let k = self.index_at(s);
        self.points.get(k).copied().unwrap_or([0.0, 0.0])
    }

    /// The path's direction at `s`, degrees clockwise from north (over ±30 cm).
    pub fn heading_at(&self, s: f32) -> f32 {
        let a = self.point_at((s - 30.0).max(0.0));
        let b = self.point_at((s + 30.0).min(self.length()));
        bearing(a, b)
    }

    /// The arc length of the point nearest to (x, y), and the distance to it.
    pub fn nearest(&self, x: f32, y: f32) -> (f32, f32) {
        let mut best = (0.0, f32::INFINITY);
        for (k, p) in self.points.iter().enumerate() {
            let d = (p[0] - x).powi(2) + (p[1] - y).powi(2);
            if d < best.1 {
                best = (self.cum[k], d);
            }
        }
        (best.0, best.1.sqrt())
    }
}

/// A generated world.
#[derive(Debug, Clone)]
pub struct World {
    /// The seed (0 for hand-made worlds).
    pub seed: u64,
    /// The family of its floor plan.
    pub family: Family,
    /// The settings it was made with.
    pub params: WorldParams,
    /// The cells.
    pub grid: Grid,
    /// The look.
    pub appearance: Appearance,
    /// Ceiling lamps, cm (at the junction nodes).
    pub lamps: Vec<[f32; 2]>,
    /// Exit openings on the outer edge, cm.
    pub exits: Vec<[f32; 2]>,
    /// Where flights start: the free point farthest (by path cost) from any exit, facing along
    /// the path.
    pub start: Pose2,
    /// The recovery path from `start` to an exit.
    pub path: Path,
    clearance: Vec<f32>,
    cost: Vec<f32>,
    next: Vec<u32>,
    light_floor: Vec<f32>,
    light_ceil: Vec<f32>,
    lamp_cell: Vec<bool>,
    nearest_lamp: Vec<u16>,
}

const WALL_COLOURS: [[f32; 3]; 6] = [
    [165.0, 75.0, 55.0],
    [150.0, 150.0, 145.0],
    [120.0, 135.0, 150.0],
    [200.0, 190.0, 160.0],
    [110.0, 125.0, 95.0],
    [185.0, 170.0, 150.0],
];

fn appearance(p: &WorldParams, r: &mut ChaCha8Rng) -> (Vec<Style>, [Style; 2]) {
    let jitter = |r: &mut ChaCha8Rng, c: [f32; 3]| {
        let k = r.gen_range(0.8..1.15);
        [
            c[0] * k * r.gen_range(0.9..1.1),
            c[1] * k * r.gen_range(0.9..1.1),
            c[2] * k * r.gen_range(0.9..1.1),
        ]
    };
    let n_styles = r.gen_range(2..=3);
    let mut walls = Vec::new();
    for _ in 0..n_styles {
        let material = if p.texture_poor {
            Material::Plain
        } else {
            match r.gen_range(0..4) {
                0 => Material::Brick,
                1 => Material::Concrete,
                2 => Material::Metal,
                _ => Material::Plain,
            }
        };
        let colour = match material {
            Material::Brick => [r.gen_range(140.0..190.0), r.gen_range(60.0..100.0), 55.0],
            _ => WALL_COLOURS[r.gen_range(0..WALL_COLOURS.len())],
        };
        walls.push(Style {
            material,
            colour: jitter(r, colour),
            soot: p.soot * r.gen_range(0.5..1.0),
            seed: r.gen(),
        });
    }
    walls.push(Style {
        material: if p.texture_poor {
            Material::Plain
        } else {
            Material::Door
        },
        colour: jitter(r, [120.0, 80.0, 50.0]),
        soot: 0.0,
        seed: r.gen(),
    });
    let floor = Style {
        material: if p.texture_poor {
            Material::Plain
        } else {
            match r.gen_range(0..3) {
                0 => Material::Tiles,
                1 => Material::Wood,
                _ => Material::Concrete,
            }
        },
        colour: jitter(r, [140.0, 130.0, 115.0]),
        soot: p.soot * 0.5,
        seed: r.gen(),
    };
    let ceiling = Style {
        material: if p.texture_poor {
            Material::Plain
        } else if r.gen_bool(0.6) {
            Material::Panels
        } else {
            Material::Concrete
        },
        colour: jitter(r, [205.0, 205.0, 200.0]),
        soot: 0.0,
        seed: r.gen(),
    };
    (walls, [floor, ceiling])
}

/// Light level at a point from the lamps (no shadows): ambient plus inverse-square-ish falloff.
fn lamp_light(lamps: &[[f32; 2]], h: f32, x: f32, y: f32, z: f32) -> f32 {
    let mut l = 0.3;
    for p in lamps {
        let d2 = (p[0] - x).powi(2) + (p[1] - y).powi(2) + (h - z).powi(2);
        if d2 < 1.0e6 {
            l += 0.7 / (1.0 + d2 / (260.0 * 260.0));
        }
    }
    l.min(1.1)
}

impl World {
    /// The world a seed gives.
    pub fn generate(seed: u64) -> Result<World, WorldError> {
        World::generate_with(seed, WorldParams::from_seed(seed))
    }

    /// A world from explicit settings.
    pub fn generate_with(seed: u64, params: WorldParams) -> Result<World, WorldError> {
        params.validate()?;
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let (walls, flats) = appearance(&params, &mut r);
        let door = (walls.len() - 1) as u8;
        let plan = map::generate_plan(&params.plan, &mut r, door);
        if plan.exits.is_empty() {
            return Err(WorldError::NoExit(seed));
        }
        let mut grid = plan.grid;
        // Wall styles by region: the node a wall cell is nearest to.
        let regions = door as usize;
        let s = plan.spacing as i64;
        for j in 0..grid.h as i64 {
            for i in 0..grid.w as i64 {
                if grid.get(i, j) == Some(Cell::Wall(0)) {
                    let k = texture::hash((i - 2).div_euclid(s), (j - 2).div_euclid(s), seed)
                        as usize
                        % regions.max(1);
                    grid.set(i, j, Cell::Wall(k as u8));
                }
            }
        }
        World::assemble(seed, params, grid, plan.nodes, plan.exits, walls, flats)
    }

    /// A hand-made world (tests): the grid, lamps, and plain or textured styles.
    pub fn from_grid(
        grid: Grid,
        lamps: Vec<[f32; 2]>,
        textured: bool,
    ) -> Result<World, WorldError> {
        let params = WorldParams {
            plan: PlanParams::default(),
            wall_height_cm: 250.0,
            brightness: 1.0,
            glare: 0.0,
            texture_poor: !textured,
            ambiguous: false,
            soot: 0.0,
            fog_per_m: 0.0,
        };
        let mut r = ChaCha8Rng::seed_from_u64(0);
        let (mut walls, flats) = appearance(&params, &mut r);
        while walls.len() < 10 {
            let w = walls[walls.len() - 1];
            walls.push(w);
        }
        let mut exits = Vec::new();
        for j in 0..grid.h as i64 {
            for i in 0..grid.w as i64 {
                if grid.get(i, j) == Some(Cell::Exit) {
                    exits.push(Grid::centre(i, j));
                }
            }
        }
        World::assemble(0, params, grid, lamps, exits, walls, flats)
    }

    fn assemble(
        seed: u64,
        params: WorldParams,
        grid: Grid,
        lamps: Vec<[f32; 2]>,
        exits: Vec<[f32; 2]>,
        wall_styles: Vec<Style>,
        flats: [Style; 2],
    ) -> Result<World, WorldError> {
        let clearance = map::clearance_field(&grid, 8);
        let (cost, next) = map::exit_field(&grid, &clearance);
        let h = params.wall_height_cm;
        let mut light_floor = vec![0.0; grid.w * grid.h];
        let mut light_ceil = vec![0.0; grid.w * grid.h];
        for j in 0..grid.h as i64 {
            for i in 0..grid.w as i64 {
                let [x, y] = Grid::centre(i, j);
                let k = j as usize * grid.w + i as usize;
                light_floor[k] = lamp_light(&lamps, h, x, y, 0.0) * params.brightness;
                light_ceil[k] = lamp_light(&lamps, h, x, y, h - 60.0) * params.brightness * 0.8;
            }
        }
        let mut lamp_cell = vec![false; grid.w * grid.h];
        let mut nearest_lamp = vec![u16::MAX; grid.w * grid.h];
        for j in 0..grid.h as i64 {
            for i in 0..grid.w as i64 {
                let [x, y] = Grid::centre(i, j);
                let k = j as usize * grid.w + i as usize;
                let mut best = f32::INFINITY;
                for (n, l) in lamps.iter().enumerate() {
                    let (dx, dy) = ((l[0] - x).abs(), (l[1] - y).abs());
                    if dx < 20.0 && dy < 20.0 {
                        lamp_cell[k] = true;
                    }
                    if dx * dx + dy * dy < best {
                        best = dx * dx + dy * dy;
                        nearest_lamp[k] = n as u16;
                    }
                }
            }
        }
        let appearance = Appearance {
            walls: wall_styles.iter().map(texture::bake_wall).collect(),
            wall_styles,
            floor: texture::bake_flat(&flats[0]),
            ceiling: texture::bake_flat(&flats[1]),
            flat_styles: flats,
        };
        let mut w = World {
            seed,
            family: Family::Maze,
            params,
            grid,
            appearance,
            lamps,
            exits,
            start: Pose2::default(),
            path: Path::from_polyline(&[]),
            clearance,
            cost,
            next,
            light_floor,
            light_ceil,
            lamp_cell,
            nearest_lamp,
        };
        // Start: the roomiest of the farthest cells.
        let mut best: Option<(f32, usize)> = None;
        for (k, &c) in w.cost.iter().enumerate() {
            if c.is_finite() && w.clearance[k] >= 45.0 && best.is_none_or(|b| c > b.0) {
                best = Some((c, k));
            }
        }
        let Some((_, k)) = best else {
            if seed == 0 {
                // Hand-made worlds may have no exit: start in the first free cell.
                if let Some(k) = w.grid.cells().iter().position(|c| *c == Cell::Free) {
                    let [x, y] = Grid::centre((k % w.grid.w) as i64, (k / w.grid.w) as i64);
                    w.start = Pose2 { x, y, yaw: 0.0 };
                }
                return Ok(w);
            }
            return Err(WorldError::NoPath(seed));
        };
        let [x, y] = Grid::centre((k % w.grid.w) as i64, (k / w.grid.w) as i64);
        let path = w.path_from(x, y).ok_or(WorldError::NoPath(seed))?;
        w.start = Pose2 {
            x,
            y,
            yaw: path.heading_at(40.0),
        };
        w.path = path;
        Ok(w)
    }

    /// Clearance of the cell containing (x, y), cm (0 in walls and outside).
    pub fn clearance(&self, x: f32, y: f32) -> f32 {
        let (i, j) = Grid::cell_of(x, y);
        if i < 0 || j < 0 || i as usize >= self.grid.w || j as usize >= self.grid.h {
            return 0.0;
        }
        self.clearance
            .get(j as usize * self.grid.w + i as usize)
            .copied()
            .unwrap_or(0.0)
    }

    /// True when (x, y) is in an exit cell or beyond the outer edge: the flight is out.
    pub fn is_out(&self, x: f32, y: f32) -> bool {
        let (i, j) = Grid::cell_of(x, y);
        matches!(self.grid.get(i, j), Some(Cell::Exit) | None)
    }

    /// True when a drone of `radius` cm at (x, y) touches a wall.
    pub fn collides(&self, x: f32, y: f32, radius: f32) -> bool {
        self.grid.disc_hits_wall(x, y, radius)
    }

    /// True when a drone of `radius` cm moving straight from `a` to `b` touches a wall.
    pub fn sweep_collides(&self, a: [f32; 2], b: [f32; 2], radius: f32) -> bool {
        let d = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let n = (d / 5.0).ceil().max(1.0) as usize;
        (0..=n).any(|k| {
            let t = k as f32 / n as f32;
            self.collides(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, radius)
        })
    }

    /// The recovery path from (x, y) to the nearest exit (by cost), smoothed and resampled; `None`
    /// from a wall cell or a cell without a way out.
    pub fn path_from(&self, x: f32, y: f32) -> Option<Path> {
        let (i, j) = Grid::cell_of(x, y);
        if self.grid.get(i, j).is_none_or(Cell::is_wall) {
            return None;
        }
        let w = self.grid.w;
        let mut k = j as usize * w + i as usize;
        if !self.cost.get(k).is_some_and(|c| c.is_finite()) {
            return None;
        }
        let mut raw = vec![[x, y]];
        let mut guard = 0;
        while self.grid.cells().get(k) != Some(&Cell::Exit) && guard < w * self.grid.h {
            let n = *self.next.get(k)?;
            if n == u32::MAX {
                return None;
            }
            k = n as usize;
            raw.push(Grid::centre((k % w) as i64, (k / w) as i64));
            guard += 1;
        }
        // Smooth: repeated 5-point moving average, endpoints fixed; points that would come too
        // close to a wall keep their grid position.
        let mut p = raw.clone();
        for _ in 0..6 {
            let q = p.clone();
            for m in 2..q.len().saturating_sub(2) {
                let s = [
                    (q[m - 2][0] + q[m - 1][0] + q[m][0] + q[m + 1][0] + q[m + 2][0]) / 5.0,
                    (q[m - 2][1] + q[m - 1][1] + q[m][1] + q[m + 1][1] + q[m + 2][1]) / 5.0,
                ];
                if self.grid.clearance_at(s[0], s[1], 3) >= 30.0 {
                    p[m] = s;
                }
            }
        }
        Some(Path::from_polyline(&p))
    }

    /// The oracle's heading: bearing (degrees clockwise from north) from (x, y) to the point
    /// `lookahead` cm along the recovery path from there.
    pub fn oracle_bearing(&self, x: f32, y: f32, lookahead: f32) -> Option<f32> {
        let p = self.path_from(x, y)?;
        let t = p.point_at(lookahead.min(p.length()));
        if (t[0] - x).abs() + (t[1] - y).abs() < 1e-3 {
            return Some(p.heading_at(0.0));
        }
        Some(bearing([x, y], t))
    }

    /// The visible target from (x, y): the farthest point of the recovery path from there, at
    /// most `range` cm along it, that a disc of `radius` cm reaches in a straight line without
    /// touching a wall (the radius shrinks to the pose's own clearance when that is smaller).
    /// `None` where there is no path.
    pub fn visible_target(&self, x: f32, y: f32, range: f32, radius: f32) -> Option<[f32; 2]> {
        let p = self.path_from(x, y)?;
        let r = radius.min(self.grid.clearance_at(x, y, 4) - 1.0).max(0.5);
        let mut s = range.min(p.length());
        while s > Path::STEP {
            let t = p.point_at(s);
            if !self.sweep_collides([x, y], t, r) {
                return Some(t);
            }
            s -= Path::STEP;
        }
        Some(p.point_at(Path::STEP.min(p.length())))
    }

    /// Bearing of the visible target relative to a camera at (x, y) looking along `yaw`,
    /// degrees, positive = to the right (clockwise), in -180..180.
    pub fn target_bearing(&self, x: f32, y: f32, yaw: f32, range: f32, radius: f32) -> Option<f32> {
        let t = self.visible_target(x, y, range, radius)?;
        if (t[0] - x).abs() + (t[1] - y).abs() < 1e-3 {
            return Some(0.0);
        }
        Some(wrap_deg(bearing([x, y], t) - yaw))
    }

    /// Floor light level of the cell at (x, y).
    #[inline]
    pub(crate) fn floor_light(&self, i: i64, j: i64) -> f32 {
        self.light_index(i, j)
            .and_then(|k| self.light_floor.get(k).copied())
            .unwrap_or(self.params.brightness * 0.25)
    }

    /// Ceiling light level of the cell at (x, y).
    #[inline]
    pub(crate) fn ceil_light(&self, i: i64, j: i64) -> f32 {
        self.light_index(i, j)
            .and_then(|k| self.light_ceil.get(k).copied())
            .unwrap_or(self.params.brightness * 0.2)
    }

    /// True when the ceiling over cell (i, j) holds a lamp.
    #[inline]
    pub(crate) fn is_lamp(&self, i: i64, j: i64) -> bool {
        self.light_index(i, j)
            .and_then(|k| self.lamp_cell.get(k).copied())
            .unwrap_or(false)
    }

    /// The lamp nearest to cell (i, j).
    #[inline]
    pub(crate) fn nearest_lamp(&self, i: i64, j: i64) -> Option<[f32; 2]> {
        let k = self.light_index(i, j)?;
        let n = *self.nearest_lamp.get(k)?;
        self.lamps.get(usize::from(n)).copied()
    }

    #[inline]
    fn light_index(&self, i: i64, j: i64) -> Option<usize> {
        if i < 0 || j < 0 || i as usize >= self.grid.w || j as usize >= self.grid.h {
            return None;
        }
        Some(j as usize * self.grid.w + i as usize)
    }
}

#[cfg(test)]
mod tests;
