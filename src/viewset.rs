//! View sets, the on-disk format of model inputs at the flight camera's geometry with
//! visible-target labels (not to be confused with `dataset::views`, the paper's planar views of
//! 360° frames). `train` and `eval` read them, `world record` and `sim-eval --collect` write them.
//!
//! A view set is a directory with `views.json` (what, where, labels, the input geometry) and
//! `views.rgb` (the RGB24 pictures back to back, in record order). Two producers write the same
//! format:
//! - `world record --geometry flight`: poses along the world's route, across the corridor out to
//!   a wall margin and yawed off the route (recovery data), rendered as the flight pipeline sees
//!   them (the model's input geometry: the whole 70° frame or its centre square, area-resized);
//! - `sim-eval --collect DIR`: the inputs a policy actually saw in closed loop (DAgger).
//!
//! Each record stores the visible target's bearing relative to the picture's centre
//! (`bearing_deg`, + = right). The training label follows the model contract: heading
//! `t = 90 - bearing`, normalised `y = (t - degrees_offset) / degrees_scale`, clipped to the
//! output range; so a target right of centre gives t < 90 and the controller yaws clockwise.

use std::path::{Path as FsPath, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::closedloop::record::{split_of, RecordError};
use crate::model::arch::InputGeometry;
use crate::world::{render, wrap_deg, Camera, Condition, Family, World, TELLO_HFOV_DEG};

/// Format marker of `views.json`.
pub const VIEWS_FORMAT: &str = "tello-yaw-views";
/// How far along the route the visible target may lie, cm, unless `world record` or
/// `sim-eval` are told otherwise (`--target-range`). Near enough that the target stays inside
/// the picture through the turns a flight takes (docs/EXPERIMENTS.md, E12).
pub const TARGET_RANGE_CM: f32 = 75.0;
/// The range of view sets and models written before the range was a setting, cm.
pub const LEGACY_TARGET_RANGE_CM: f32 = 150.0;

fn legacy_target_range() -> f32 {
    LEGACY_TARGET_RANGE_CM
}
/// The disc that must reach the target in a straight line, cm (drone radius plus a margin).
pub const TARGET_RADIUS_CM: f32 = 20.0;

/// One picture's pose and label.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewRecord {
    /// World seed.
    pub world: u64,
    /// Camera east, cm.
    pub x: f32,
    /// Camera north, cm.
    pub y: f32,
    /// Camera heading, degrees clockwise from north.
    pub yaw: f32,
    /// Visible target relative to the picture's centre, degrees, + = right.
    pub bearing_deg: f32,
}

/// The metadata file of a view set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewsMeta {
    /// Always [`VIEWS_FORMAT`].
    pub format: String,
    /// Picture width, px (sets written before input geometries: the side of a square).
    pub side: usize,
    /// Horizontal FOV of the picture, degrees.
    pub view_fov_deg: f32,
    /// The input geometry the pictures were made for (absent in sets written before it: the
    /// centre square at `side` x `side`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometry: Option<InputGeometry>,
    /// Camera horizontal FOV the pictures were made for, degrees.
    pub camera_hfov_deg: f32,
    /// `train`, `val` or `test`.
    pub split: String,
    /// `record` (poses along the route) or `collect` (visited in closed loop).
    pub origin: String,
    /// World family and condition names.
    pub family: String,
    /// See `family`.
    pub condition: String,
    /// How far along the route the labels' visible target may lie, cm (sets written before
    /// it: [`LEGACY_TARGET_RANGE_CM`]).
    #[serde(default = "legacy_target_range")]
    pub target_range_cm: f32,
    /// One per picture, in file order.
    pub records: Vec<ViewRecord>,
}

impl ViewsMeta {
    /// The pictures' geometry (sets written before geometries: the centre square of the
    /// camera at `side` x `side`, with their FOV).
    pub fn geometry(&self) -> InputGeometry {
        self.geometry.unwrap_or(InputGeometry {
            view_fov_deg: f64::from(self.view_fov_deg),
            ..InputGeometry::centre_square(self.side)
        })
    }

    /// Bytes of one picture (of a stack of pictures per input: all of them).
    pub fn picture_len(&self) -> usize {
        self.geometry().rgb_len()
    }
}

/// A view set in memory.
#[derive(Debug, Clone)]
pub struct ViewSet {
    /// Metadata and labels.
    pub meta: ViewsMeta,
    /// `records.len() * side * side * 3` bytes.
    pub pixels: Vec<u8>,
}

impl ViewSet {
    /// An empty set of pictures of geometry `g`.
    pub fn new(
        g: InputGeometry,
        split: &str,
        origin: &str,
        family: &str,
        condition: &str,
    ) -> ViewSet {
        ViewSet {
            meta: ViewsMeta {
                format: VIEWS_FORMAT.into(),
                side: g.width,
                view_fov_deg: g.view_fov_deg as f32,
                geometry: Some(g),
                camera_hfov_deg: TELLO_HFOV_DEG,
                split: split.into(),
                origin: origin.into(),
                family: family.into(),
                condition: condition.into(),
                target_range_cm: TARGET_RANGE_CM,
                records: Vec::new(),
            },
            pixels: Vec::new(),
        }
    }

    /// Bytes of one picture.
    pub fn picture_len(&self) -> usize {
        self.meta.picture_len()
    }

    /// Number of pictures.
    pub fn len(&self) -> usize {
        self.meta.records.len()
    }

    /// True without pictures.
    pub fn is_empty(&self) -> bool {
        self.meta.records.is_empty()
    }

    /// Picture `k`.
    pub fn picture(&self, k: usize) -> Option<&[u8]> {
        let n = self.picture_len();
        self.pixels.get(k * n..(k + 1) * n)
    }

    /// Adds one picture.
    pub fn push(&mut self, rec: ViewRecord, rgb: &[u8]) -> Result<(), RecordError> {
        if rgb.len() != self.picture_len() {
            return Err(RecordError::Bad(format!(
                "picture of {} bytes, the set holds {} RGB",
                rgb.len(),
                self.meta.geometry().describe()
            )));
        }
        self.meta.records.push(rec);
        self.pixels.extend_from_slice(rgb);
        Ok(())
    }

    /// Writes `dir/views.json` and `dir/views.rgb`.
    pub fn save(&self, dir: &FsPath) -> Result<(), RecordError> {
        std::fs::create_dir_all(dir).map_err(|e| RecordError::Io {
            path: dir.display().to_string(),
            err: e,
        })?;
        let write = |name: &str, bytes: &[u8]| {
            let p = dir.join(name);
            std::fs::write(&p, bytes).map_err(|e| RecordError::Io {
                path: p.display().to_string(),
                err: e,
            })
        };
        write("views.rgb", &self.pixels)?;
        let text =
            serde_json::to_string(&self.meta).map_err(|e| RecordError::Bad(e.to_string()))?;
        write("views.json", text.as_bytes())
    }

    /// Reads a set written by [`ViewSet::save`].
    pub fn load(dir: &FsPath) -> Result<ViewSet, RecordError> {
        let read = |name: &str| {
            let p = dir.join(name);
            std::fs::read(&p).map_err(|e| RecordError::Io {
                path: p.display().to_string(),
                err: e,
            })
        };
        let meta: ViewsMeta = serde_json::from_slice(&read("views.json")?)
            .map_err(|e| RecordError::Bad(format!("{}: {e}", dir.join("views.json").display())))?;
        let g = meta.geometry();
        if meta.format != VIEWS_FORMAT
            || g.width == 0
            || g.height == 0
            || g.width > 4096
            || g.height > 4096
        {
            return Err(RecordError::Bad(format!(
                "{}: not a {VIEWS_FORMAT} set",
                dir.display()
            )));
        }
        let pixels = read("views.rgb")?;
        if pixels.len() != meta.records.len() * meta.picture_len() {
            return Err(RecordError::Bad(format!(
                "{}: views.rgb holds {} bytes for {} pictures",
                dir.display(),
                pixels.len(),
                meta.records.len()
            )));
        }
        Ok(ViewSet { meta, pixels })
    }
}

/// True when `dir` is a view set or holds view sets one level down.
pub fn has_view_sets(dir: &FsPath) -> bool {
    !find_view_sets(dir).is_empty()
}

/// `dir` itself when it is a view set, else its subdirectories that are, sorted.
pub fn find_view_sets(dir: &FsPath) -> Vec<PathBuf> {
    if dir.join("views.json").is_file() {
        return vec![dir.to_path_buf()];
    }
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("views.json").is_file())
        .collect();
    out.sort();
    out
}

/// Settings of [`record_views`].
#[derive(Debug, Clone)]
pub struct ViewRecordConfig {
    /// World seed.
    pub seed: u64,
    /// Family and condition.
    pub family: Family,
    /// `None`: the family's default.
    pub condition: Option<Condition>,
    /// Output directory (the set goes into `out/views-<family>-<seed>`).
    pub out: PathBuf,
    /// Split (`None`: by seed hash).
    pub split: Option<String>,
    /// Distance between stations along the route, cm.
    pub spacing_cm: f32,
    /// Poses per station.
    pub per_station: usize,
    /// Largest yaw away from the route, degrees.
    pub max_yaw_off_deg: f32,
    /// Keep this far from the walls, cm.
    pub wall_margin_cm: f32,
    /// How far along the route the labels' visible target may lie, cm.
    pub target_range_cm: f32,
    /// The pictures' geometry (the model's input).
    pub geometry: InputGeometry,
    /// How the earlier pictures of a stack are posed.
    pub earlier: Earlier,
}

/// How `world record` poses the earlier pictures of a stack ([`EarlierMotion`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Earlier {
    /// Flown forward at a random speed and turn rate.
    #[default]
    Free,
    /// Half free, half along the route (at the pose's offset across it, facing along it ±10°).
    Route,
}

impl Default for ViewRecordConfig {
    fn default() -> Self {
        ViewRecordConfig {
            seed: 1,
            family: Family::Tunnel,
            condition: None,
            out: PathBuf::from("data/views"),
            split: None,
            spacing_cm: 25.0,
            per_station: 2,
            max_yaw_off_deg: 45.0,
            wall_margin_cm: 25.0,
            target_range_cm: TARGET_RANGE_CM,
            geometry: InputGeometry::centre_square(101),
            earlier: Earlier::Free,
        }
    }
}

/// The flight camera's picture at a pose, as a model of geometry `g` gets it.
pub fn flight_picture(
    g: &InputGeometry,
    world: &World,
    x: f32,
    y: f32,
    z: f32,
    yaw: f32,
) -> Vec<u8> {
    render::input_view(world, &Camera { x, y, z, yaw }, g, 2)
}

/// Poses along the world's route, across the corridor and yawed off it, with visible-target
/// labels; returns the set (not yet saved).
pub fn record_views(cfg: &ViewRecordConfig) -> Result<ViewSet, RecordError> {
    record_views_with_progress(cfg, &|_, _| {})
}

/// [`record_views`], telling `progress(done, total)` (centimetres of route) at every station.
pub fn record_views_with_progress(
    cfg: &ViewRecordConfig,
    progress: &dyn Fn(u64, u64),
) -> Result<ViewSet, RecordError> {
    if !(cfg.spacing_cm.is_finite() && (5.0..=500.0).contains(&cfg.spacing_cm)) {
        return Err(RecordError::Settings("spacing must be 5..=500 cm".into()));
    }
    if cfg.per_station == 0 || cfg.per_station > 64 {
        return Err(RecordError::Settings(
            "poses per station must be 1..=64".into(),
        ));
    }
    if !(cfg.max_yaw_off_deg.is_finite() && (0.0..=180.0).contains(&cfg.max_yaw_off_deg)) {
        return Err(RecordError::Settings(
            "yaw offset must be 0..=180 degrees".into(),
        ));
    }
    if !(cfg.target_range_cm.is_finite() && (25.0..=1000.0).contains(&cfg.target_range_cm)) {
        return Err(RecordError::Settings(
            "target range must be 25..=1000 cm".into(),
        ));
    }
    let split = split_of(cfg.split.as_deref(), cfg.seed)?;
    let world = World::generate_in(cfg.family, cfg.condition, cfg.seed)?;
    let cond = cfg.condition.map_or("default".to_owned(), |c| {
        c.resolve(cfg.seed).name().to_owned()
    });
    let mut set = ViewSet::new(cfg.geometry, &split, "record", world.family.name(), &cond);
    set.meta.target_range_cm = cfg.target_range_cm;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x0F1E_57A7);
    // The earlier pictures of a stack draw from their own stream, so the stations and poses
    // are those of a one-picture set of the same world.
    let mut motion_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x0EA7_11E5);
    let len = world.path.length();
    let mut s = 0.0;
    let total = (len - 50.0).max(0.0) as u64;
    while s < len - 50.0 {
        progress(s as u64, total);
        let p = world.path.point_at(s);
        let h = world.path.heading_at(s);
        let (rx, ry) = (h.to_radians().cos(), -h.to_radians().sin());
        for _ in 0..cfg.per_station {
            // Across the corridor: as far as the wall margin allows on each side.
            let mut off = 0.0f32;
            for _try in 0..6 {
                let o = rng.gen_range(-120.0..120.0f32);
                let (x, y) = (p[0] + rx * o, p[1] + ry * o);
                if world.grid.clearance_at(x, y, 8) >= cfg.wall_margin_cm
                    && !world.sweep_collides(p, [x, y], 10.0)
                {
                    off = o;
                    break;
                }
            }
            let (x, y) = (p[0] + rx * off, p[1] + ry * off);
            let dyaw = if rng.gen_bool(0.5) {
                rng.gen_range(-cfg.max_yaw_off_deg..=cfg.max_yaw_off_deg)
            } else {
                rng.gen_range(-15.0..=15.0f32)
            };
            let yaw = wrap_deg(h + dyaw);
            let Some(b) = world.target_bearing(x, y, yaw, cfg.target_range_cm, TARGET_RADIUS_CM)
            else {
                continue;
            };
            let z = rng.gen_range(70.0..95.0f32);
            let mut rgb = flight_picture(&cfg.geometry, &world, x, y, z, yaw);
            if cfg.geometry.frames() > 1 {
                let motion = EarlierMotion::draw(&mut motion_rng);
                let along = cfg.earlier == Earlier::Route && motion_rng.gen_bool(0.5);
                let noise = motion_rng.gen_range(-10.0..10.0f32);
                for k in 1..cfg.geometry.frames() {
                    let ago = (cfg.geometry.frame_gap_s * k as f64) as f32;
                    let back = along
                        .then(|| route_pose_before(&world, s, off, motion.speed_cm_s * ago, noise))
                        .flatten();
                    let (px, py, pyaw) =
                        back.unwrap_or_else(|| motion.pose_before(&world, [x, y], yaw, ago));
                    rgb.extend(flight_picture(&cfg.geometry, &world, px, py, z, pyaw));
                }
            }
            set.push(
                ViewRecord {
                    world: cfg.seed,
                    x,
                    y,
                    yaw,
                    bearing_deg: b,
                },
                &rgb,
            )?;
        }
        s += cfg.spacing_cm;
    }
    progress(total, total);
    Ok(set)
}

/// How a recorded pose is taken to have been reached, for the earlier pictures of a stack:
/// flying forward at `speed_cm_s` while turning at `turn_deg_s` (clockwise +).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EarlierMotion {
    /// Forward speed, cm/s (the flights' 20-30 and around).
    pub speed_cm_s: f32,
    /// Turn rate, degrees per second.
    pub turn_deg_s: f32,
}

impl EarlierMotion {
    /// A motion as flights make them: 15-35 cm/s, half of them nearly straight (±10 °/s), the
    /// others turning at up to 45 °/s.
    pub fn draw<R: Rng>(r: &mut R) -> Self {
        let speed_cm_s = r.gen_range(15.0..35.0f32);
        let turn_deg_s = if r.gen_bool(0.5) {
            r.gen_range(-10.0..10.0f32)
        } else {
            r.gen_range(-45.0..45.0f32)
        };
        Self {
            speed_cm_s,
            turn_deg_s,
        }
    }

    /// The pose `ago_s` seconds before the drone stood at `at` facing `yaw`: back along the
    /// chord of the arc flown, shortened (down to turning on the spot) where that would put
    /// the drone in or through a wall.
    pub fn pose_before(
        &self,
        world: &World,
        at: [f32; 2],
        yaw: f32,
        ago_s: f32,
    ) -> (f32, f32, f32) {
        let turned = self.turn_deg_s * ago_s;
        let then = wrap_deg(yaw - turned);
        let chord = (yaw - turned / 2.0).to_radians();
        let mut d = self.speed_cm_s * ago_s;
        while d >= 5.0 {
            // Back along the chord: heading h points (sin h, cos h) in (east, north).
            let p = [at[0] - d * chord.sin(), at[1] - d * chord.cos()];
            if world.grid.clearance_at(p[0], p[1], 4) >= 10.0 && !world.sweep_collides(at, p, 10.0)
            {
                return (p[0], p[1], then);
            }
            d /= 2.0;
        }
        (at[0], at[1], then)
    }
}

/// The pose `back_cm` before route position `s` along the route, `off` across it (as the
/// station's offset) and facing along it (+ `noise_deg`); `None` where that lies in or behind
/// a wall.
fn route_pose_before(
    world: &World,
    s: f32,
    off: f32,
    back_cm: f32,
    noise_deg: f32,
) -> Option<(f32, f32, f32)> {
    let s0 = (s - back_cm).max(0.0);
    let p = world.path.point_at(s0);
    let h = world.path.heading_at(s0);
    let (rx, ry) = (h.to_radians().cos(), -h.to_radians().sin());
    let q = [p[0] + rx * off, p[1] + ry * off];
    (world.grid.clearance_at(q[0], q[1], 4) >= 10.0 && !world.sweep_collides(p, q, 10.0))
        .then_some((q[0], q[1], wrap_deg(h + noise_deg)))
}

/// The directory name of a recorded set.
pub fn set_dir_name(family: Family, seed: u64) -> String {
    format!("views-{}-{seed}", family.name())
}

/// The label heading of a bearing: `t = 90 - bearing`, degrees.
pub fn heading_of_bearing(bearing_deg: f32) -> f32 {
    90.0 - bearing_deg
}

/// Label-true augmentation of flight-geometry pictures: a horizontal mirror (the label's
/// bearing changes sign) and photometric changes (brightness, contrast, gamma, a glare blob,
/// sensor noise, blur), which leave the label as it is. No shift, rotation or scaling: at the
/// flight geometry each of those would move the target without moving the label.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlightAugment {
    /// Mirror half of the pictures (and negate their bearing).
    pub mirror: bool,
    /// Photometric changes.
    pub photometric: bool,
}

impl FlightAugment {
    /// Everything on.
    pub const ON: FlightAugment = FlightAugment {
        mirror: true,
        photometric: true,
    };
    /// Everything off.
    pub const OFF: FlightAugment = FlightAugment {
        mirror: false,
        photometric: false,
    };

    /// Augments one RGB picture `width` pixels wide in place; returns the new bearing.
    pub fn apply<R: Rng>(&self, rgb: &mut [u8], width: usize, bearing_deg: f32, r: &mut R) -> f32 {
        let side = width.max(1);
        let height = rgb.len() / (3 * side);
        let mut b = bearing_deg;
        if self.mirror && r.gen_bool(0.5) {
            for row in rgb.chunks_exact_mut(side * 3) {
                for x in 0..side / 2 {
                    for c in 0..3 {
                        row.swap(x * 3 + c, (side - 1 - x) * 3 + c);
                    }
                }
            }
            b = -b;
        }
        if self.photometric && r.gen_bool(0.8) {
            let gain = r.gen_range(0.5..1.4f32);
            let contrast = r.gen_range(0.7..1.3f32);
            let gamma = r.gen_range(0.7..1.5f32);
            let noise = if r.gen_bool(0.5) {
                r.gen_range(0.0..6.0f32)
            } else {
                0.0
            };
            let tint = [r.gen_range(0.9..1.1f32), 1.0, r.gen_range(0.9..1.1f32)];
            let glare = r.gen_bool(0.15).then(|| {
                (
                    r.gen_range(0.0..side as f32),
                    r.gen_range(0.0..height.max(1) as f32),
                    r.gen_range(8.0..30.0f32),
                    r.gen_range(80.0..220.0f32),
                )
            });
            let mean = rgb.iter().map(|&v| f32::from(v)).sum::<f32>() / rgb.len().max(1) as f32;
            let mut lcg = r.gen::<u32>() | 1;
            for (k, v) in rgb.iter_mut().enumerate() {
                let mut x = f32::from(*v);
                x = mean + (x - mean) * contrast;
                x = 255.0 * (x.max(0.0) / 255.0).powf(gamma) * gain * tint[k % 3];
                if let Some((gx, gy, gr, gs)) = glare {
                    let (px, py) = (((k / 3) % side) as f32, ((k / 3) / side) as f32);
                    let d2 = (px - gx).powi(2) + (py - gy).powi(2);
                    x += gs * (-d2 / (gr * gr)).exp();
                }
                if noise > 0.0 {
                    lcg = lcg.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    x += noise * ((lcg >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * 3.46;
                }
                *v = x.clamp(0.0, 255.0) as u8;
            }
            if r.gen_bool(0.2) {
                box_blur3(rgb, side, height);
            }
        }
        b
    }
}

fn box_blur3(rgb: &mut [u8], side: usize, height: usize) {
    let src = rgb.to_vec();
    for y in 0..height {
        for x in 0..side {
            for c in 0..3 {
                let (mut s, mut n) = (0u32, 0u32);
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                        if xx >= 0 && yy >= 0 && (xx as usize) < side && (yy as usize) < height {
                            s += u32::from(src[(yy as usize * side + xx as usize) * 3 + c]);
                            n += 1;
                        }
                    }
                }
                rgb[(y * side + x) * 3 + c] = (s / n.max(1)) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{Controller, ControllerConfig};
    use crate::world::Grid;

    /// A 1.5 m wide corridor running north, with the exit at the top.
    fn corridor() -> World {
        let mut rows = vec!["###E###"; 1];
        rows.extend(std::iter::repeat_n("#.....#", 40));
        rows.push("#######");
        World::from_grid(Grid::from_ascii(&rows), vec![], false).unwrap()
    }

    #[test]
    fn target_bearing_front_yawed_and_off_path() {
        let w = corridor();
        let x = 3.5 * 25.0;
        // On the centre line facing the way on: straight ahead.
        let b = w
            .target_bearing(x, 200.0, 0.0, TARGET_RANGE_CM, TARGET_RADIUS_CM)
            .unwrap();
        assert!(b.abs() < 3.0, "{b}");
        // Yawed 30° right of the route: the target is 30° left.
        let b = w
            .target_bearing(x, 200.0, 30.0, TARGET_RANGE_CM, TARGET_RADIUS_CM)
            .unwrap();
        assert!((b + 30.0).abs() < 4.0, "{b}");
        // Off the line to the east (right), facing north: the target is to the left.
        let b = w
            .target_bearing(x + 40.0, 200.0, 0.0, TARGET_RANGE_CM, TARGET_RADIUS_CM)
            .unwrap();
        assert!(b < -3.0, "{b}");
        // Facing back (south): the target is behind, about ±180.
        let b = w
            .target_bearing(x, 200.0, 180.0, TARGET_RANGE_CM, TARGET_RADIUS_CM)
            .unwrap();
        assert!(b.abs() > 170.0, "{b}");
    }

    #[test]
    fn target_is_visible_around_a_bend() {
        // All along a tunnel's route, bends included, the target is never behind a wall.
        let w = World::generate_in(Family::Tunnel, None, 3).unwrap();
        let mut s = 0.0;
        while s < w.path.length() {
            let p = w.path.point_at(s);
            let t = w
                .visible_target(p[0], p[1], TARGET_RANGE_CM, TARGET_RADIUS_CM)
                .unwrap();
            let r = TARGET_RADIUS_CM
                .min(w.grid.clearance_at(p[0], p[1], 4) - 1.0)
                .max(0.5);
            assert!(!w.sweep_collides(p, t, r), "at {s}: target behind a wall");
            s += 50.0;
        }
    }

    #[test]
    fn sign_convention_end_to_end() {
        // A target left of the view centre gives a label heading t > 90 (normalised y > 0),
        // and the controller yaws left (rc d < 0).
        let w = corridor();
        let x = 3.5 * 25.0;
        let b = w
            .target_bearing(x, 200.0, 25.0, TARGET_RANGE_CM, TARGET_RADIUS_CM)
            .unwrap();
        assert!(b < 0.0, "target should be left: {b}");
        let t = heading_of_bearing(b);
        assert!(t > 90.0);
        let mut c = Controller::new(ControllerConfig::default());
        let (rc, _) = c.update(t, crate::time::Micros::ZERO);
        assert!(rc.values()[3] < 0, "{:?}", rc.values());
        // And the oracle steers by the same target.
        let o = crate::closedloop::eval::oracle_heading(&w, x, 200.0, 25.0, 60.0, TARGET_RANGE_CM)
            .unwrap();
        assert!((o - t.clamp(30.0, 150.0)).abs() < 1e-3);
    }

    #[test]
    fn recorded_views_round_trip_and_cover_recovery_poses() {
        let dir = std::env::temp_dir().join(format!("tello-yaw-views-{}", std::process::id()));
        let cfg = ViewRecordConfig {
            seed: 4,
            family: Family::Tunnel,
            out: dir.clone(),
            spacing_cm: 100.0,
            ..ViewRecordConfig::default()
        };
        let set = record_views(&cfg).unwrap();
        assert!(set.len() > 20);
        assert_eq!(set.pixels.len(), set.len() * 101 * 101 * 3);
        let spread = set
            .meta
            .records
            .iter()
            .map(|r| r.bearing_deg.abs())
            .fold(0.0, f32::max);
        assert!(spread > 30.0, "no recovery poses: max |bearing| {spread}");
        let w = World::generate_in(Family::Tunnel, None, 4).unwrap();
        let off = set
            .meta
            .records
            .iter()
            .map(|r| w.path.nearest(r.x, r.y).1)
            .fold(0.0, f32::max);
        assert!(off > 30.0, "all poses on the centre line: {off}");
        let d = dir.join("set");
        set.save(&d).unwrap();
        let back = ViewSet::load(&d).unwrap();
        assert_eq!(back.meta, set.meta);
        assert_eq!(back.pixels, set.pixels);
        // A truncated picture file is refused with a clear message.
        std::fs::write(d.join("views.rgb"), [0u8; 10]).unwrap();
        let e = ViewSet::load(&d).unwrap_err().to_string();
        assert!(e.contains("views.rgb holds 10 bytes"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_stacked_set_holds_each_pose_and_the_picture_a_second_before() {
        let one = InputGeometry::full_frame(32, 24);
        let two = InputGeometry {
            frames: 2,
            frame_gap_s: 1.0,
            ..one
        };
        let cfg = |g| ViewRecordConfig {
            seed: 4,
            family: Family::Rooms,
            spacing_cm: 150.0,
            geometry: g,
            ..ViewRecordConfig::default()
        };
        let (a, b) = (
            record_views(&cfg(one)).unwrap(),
            record_views(&cfg(two)).unwrap(),
        );
        // The same stations and poses as the one-picture set, each with two pictures.
        assert_eq!(a.meta.records, b.meta.records);
        assert_eq!(b.picture_len(), 2 * a.picture_len());
        let n = a.picture_len();
        let (mut same_top, mut differ) = (0, 0);
        for k in 0..a.len() {
            let (pa, pb) = (a.picture(k).unwrap(), b.picture(k).unwrap());
            same_top += usize::from(pa == &pb[..n]);
            differ += usize::from(pb[..n] != pb[n..]);
        }
        assert_eq!(
            same_top,
            a.len(),
            "the current picture on top, as rendered alone"
        );
        assert!(
            differ * 10 >= a.len() * 8,
            "the earlier picture is another view: {differ}/{}",
            a.len()
        );
        // Every earlier pose lies in free space, at most 35 cm back.
        let w = World::generate_in(Family::Rooms, None, 4).unwrap();
        let mut r = ChaCha8Rng::seed_from_u64(1);
        for rec in &a.meta.records {
            let m = EarlierMotion::draw(&mut r);
            let (x, y, yaw) = m.pose_before(&w, [rec.x, rec.y], rec.yaw, 1.0);
            assert!(((x - rec.x).powi(2) + (y - rec.y).powi(2)).sqrt() <= 35.0 + 1e-3);
            assert!(w.grid.clearance_at(x, y, 4) >= 10.0 || (x, y) == (rec.x, rec.y));
            assert!(wrap_deg(rec.yaw - yaw).abs() <= 45.0 + 1e-3);
        }
    }

    #[test]
    fn augmentation_keeps_labels_true() {
        let mut r = ChaCha8Rng::seed_from_u64(3);
        let side = 5;
        let img: Vec<u8> = (0..side * side * 3).map(|v| (v * 3 % 256) as u8).collect();
        // Mirror only: the picture flips exactly and the bearing changes sign.
        let aug = FlightAugment {
            mirror: true,
            photometric: false,
        };
        let mut seen_flip = false;
        for _ in 0..20 {
            let mut a = img.clone();
            let b = aug.apply(&mut a, side, 12.5, &mut r);
            if b < 0.0 {
                seen_flip = true;
                assert_eq!(b, -12.5);
                for y in 0..side {
                    for x in 0..side {
                        for c in 0..3 {
                            assert_eq!(
                                a[(y * side + x) * 3 + c],
                                img[(y * side + side - 1 - x) * 3 + c]
                            );
                        }
                    }
                }
            } else {
                assert_eq!(b, 12.5);
                assert_eq!(a, img);
            }
        }
        assert!(seen_flip);
        // Photometric only: the label never changes.
        let aug = FlightAugment {
            mirror: false,
            photometric: true,
        };
        for _ in 0..20 {
            let mut a = img.clone();
            assert_eq!(aug.apply(&mut a, side, -7.0, &mut r), -7.0);
        }
    }
}
