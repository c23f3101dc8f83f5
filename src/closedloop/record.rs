//! Recordings and pictures of worlds (file I/O): equirect PNG frames along a world's recovery
//! path with the frame centre on the path heading (what the paper's pilots did), as a `drone`
//! source (80 cm up, small wobble) and a `manual` source (hand-held, 120-160 cm up), listed in the
//! dataset's `manifest.json` (schema in `docs/WORLDS.md`); and top-down map / trajectory plots.

use std::path::{Path as FsPath, PathBuf};

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::world::{render, Camera, World, WorldError};

/// Errors of recording and plotting.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// World generation failed.
    #[error(transparent)]
    World(#[from] WorldError),
    /// A file could not be written or read.
    #[error("{path}: {err}")]
    Io {
        /// The file.
        path: String,
        /// What went wrong.
        err: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("{path}: {err}")]
    Image {
        /// The file.
        path: String,
        /// What went wrong.
        err: String,
    },
    /// A manifest could not be parsed or written.
    #[error("manifest {path}: {err}")]
    Manifest {
        /// The file.
        path: String,
        /// What went wrong.
        err: String,
    },
    /// A view set, manifest or buffer that is not what it should be.
    #[error("{0}")]
    Bad(String),
    /// Unusable settings (a value out of range).
    #[error("{0}")]
    Settings(String),
}

fn io(path: &FsPath) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |err| RecordError::Io {
        path: path.display().to_string(),
        err,
    }
}

/// Writes an RGB24 buffer as PNG.
pub fn save_png(path: &FsPath, rgb: &[u8], w: usize, h: usize) -> Result<(), RecordError> {
    let img = RgbImage::from_raw(w as u32, h as u32, rgb.to_vec())
        .ok_or_else(|| RecordError::Bad(format!("{w}x{h} does not match the buffer")))?;
    img.save(path).map_err(|e| RecordError::Image {
        path: path.display().to_string(),
        err: e.to_string(),
    })
}

/// One source of a dataset manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestSource {
    /// Directory of PNG frames, relative to the manifest.
    pub path: String,
    /// `train`, `val` or `test`.
    pub split: String,
    /// `drone` or `manual`.
    pub kind: String,
    /// Scenario name (one per world).
    pub scenario: String,
    /// Yaw of the frame centre relative to the path heading, degrees (0: aligned).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_offset_deg: Option<f64>,
    /// Number of frames.
    #[serde(default)]
    pub frames: usize,
    /// Frame width, px.
    #[serde(default)]
    pub width: usize,
    /// Frame height, px.
    #[serde(default)]
    pub height: usize,
}

/// A dataset manifest (`manifest.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Schema version (1).
    pub version: u32,
    /// The sources.
    pub sources: Vec<ManifestSource>,
}

/// The pose of one recorded frame (`poses.json` next to the frames).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePose {
    /// PNG file name.
    pub file: String,
    /// Camera pose.
    pub camera: Camera,
    /// Arc length along the recovery path, cm.
    pub path_s_cm: f32,
    /// The recovery path's heading there, degrees clockwise from north (= the frame centre).
    pub path_heading_deg: f32,
}

/// Settings of [`record`].
#[derive(Debug, Clone, PartialEq)]
pub struct RecordConfig {
    /// World seed.
    pub seed: u64,
    /// Dataset directory (manifest.json is created or updated there).
    pub out: PathBuf,
    /// Frames of the drone recording (the manual one gets half).
    pub frames: usize,
    /// Equirect width (height = width / 2).
    pub width: usize,
    /// Split override; default from the seed (80 % train, 10 % val, 10 % test).
    pub split: Option<String>,
    /// Also write a map of the world with its path here.
    pub preview: Option<PathBuf>,
    /// Centre frames on the direction to the path point this far ahead, cm (`None`: on the
    /// path's heading).
    pub lookahead_cm: Option<f32>,
    /// Largest sideways offset of the drone recording from the path, cm (the manual one uses
    /// at least 15).
    pub lateral_cm: f32,
}

/// What [`record`] wrote.
#[derive(Debug, Clone, Serialize)]
pub struct RecordReport {
    /// The sources added to the manifest.
    pub sources: Vec<ManifestSource>,
    /// The manifest.
    pub manifest: String,
    /// Path length, cm.
    pub path_cm: f32,
    /// Seconds spent.
    pub seconds: f64,
}

/// The split a seed falls in by default (test worlds get no manual source, as in the paper's
/// drone-only test set).
pub fn default_split(seed: u64) -> &'static str {
    match crate::world::texture::hash(seed as i64, 17, 0x5917) % 10 {
        0 => "test",
        1 => "val",
        _ => "train",
    }
}

/// The split asked for, or the seed's default; an error names anything but train/val/test.
pub fn split_of(asked: Option<&str>, seed: u64) -> Result<String, RecordError> {
    let split = asked.unwrap_or_else(|| default_split(seed)).to_owned();
    if !["train", "val", "test"].contains(&split.as_str()) {
        return Err(RecordError::Settings(format!(
            "split {split} is not train/val/test"
        )));
    }
    Ok(split)
}

/// Writes the drone and manual recordings of a world and updates the manifest; `progress`
/// gets `(frames written, frames in all)` after each frame.
pub fn record(
    cfg: &RecordConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<RecordReport, RecordError> {
    let t0 = std::time::Instant::now();
    if cfg.frames == 0 || cfg.frames > 100_000 {
        return Err(RecordError::Settings("frames must be 1..=100000".into()));
    }
    if cfg
        .lookahead_cm
        .is_some_and(|l| !(l.is_finite() && (0.0..=2000.0).contains(&l)))
    {
        return Err(RecordError::Settings(
            "lookahead must be 0..=2000 cm".into(),
        ));
    }
    if !(cfg.lateral_cm.is_finite() && (0.0..=200.0).contains(&cfg.lateral_cm)) {
        return Err(RecordError::Settings("lateral must be 0..=200 cm".into()));
    }
    if cfg.width < 16 || cfg.width > 8192 || !cfg.width.is_multiple_of(2) {
        return Err(RecordError::Settings(
            "width must be even, 16..=8192".into(),
        ));
    }
    let split = split_of(cfg.split.as_deref(), cfg.seed)?;
    let world = World::generate(cfg.seed)?;
    std::fs::create_dir_all(&cfg.out).map_err(io(&cfg.out))?;
    let scenario = format!("world-{}", cfg.seed);
    let (w, h) = (cfg.width, cfg.width / 2);
    let mut kinds = vec![("drone", cfg.frames)];
    if split != "test" {
        kinds.push(("manual", (cfg.frames / 2).max(1)));
    }
    let total: usize = kinds.iter().map(|(_, n)| n).sum();
    let mut done = 0;
    let mut sources = Vec::new();
    for (kind, n) in kinds {
        let name = format!("{scenario}-{kind}");
        let dir = cfg.out.join(&name);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ if kind == "drone" { 1 } else { 2 });
        let len = world.path.length();
        let mut poses = Vec::new();
        for k in 0..n {
            // Stop a little before the opening so the frame is still inside.
            let s = (len - 40.0).max(0.0) * k as f32 / n.max(2).saturating_sub(1).max(1) as f32;
            let p = world.path.point_at(s);
            let heading = world.path.heading_at(s);
            let lmax = if kind == "drone" {
                cfg.lateral_cm
            } else {
                cfg.lateral_cm.max(15.0)
            };
            let u: f32 = rng.gen_range(-1.0..=1.0);
            let z: f32 = if kind == "drone" {
                80.0 + rng.gen_range(-5.0..5.0)
            } else {
                rng.gen_range(120.0..160.0)
            };
            // Perpendicular to the heading (x east, y north; heading clockwise from north),
            // halved until the camera keeps 30 cm from walls.
            let r = heading.to_radians();
            let mut lat = u * lmax;
            let (mut x, mut y) = (p[0], p[1]);
            for _ in 0..8 {
                let (cx, cy) = (p[0] + r.cos() * lat, p[1] - r.sin() * lat);
                if world.clearance(cx, cy) >= 30.0 {
                    (x, y) = (cx, cy);
                    break;
                }
                lat *= 0.5;
            }
            let yaw = match cfg.lookahead_cm {
                Some(l) => crate::world::bearing([x, y], world.path.point_at((s + l).min(len))),
                None => heading,
            };
            let cam = Camera {
                x,
                y,
                z: z.min(world.params.wall_height_cm - 20.0),
                yaw,
            };
            let rgb = render::equirect(&world, &cam, w, h);
            let file = format!("frame-{k:05}.png");
            save_png(&dir.join(&file), &rgb, w, h)?;
            done += 1;
            progress(done, total);
            poses.push(FramePose {
                file,
                camera: cam,
                path_s_cm: s,
                path_heading_deg: heading,
            });
        }
        let pj = dir.join("poses.json");
        let text = serde_json::to_string_pretty(&poses).map_err(|e| RecordError::Manifest {
            path: pj.display().to_string(),
            err: e.to_string(),
        })?;
        std::fs::write(&pj, text).map_err(io(&pj))?;
        sources.push(ManifestSource {
            path: name,
            split: split.clone(),
            kind: kind.to_owned(),
            scenario: scenario.clone(),
            yaw_offset_deg: Some(0.0),
            frames: n,
            width: w,
            height: h,
        });
    }
    let mpath = cfg.out.join("manifest.json");
    update_manifest(&mpath, &sources)?;
    if let Some(p) = &cfg.preview {
        map_plot(&world, &[], 4, "")
            .and_then(|img| crate::plot::save(&img, p))
            .map_err(|e| RecordError::Image {
                path: p.display().to_string(),
                err: e.to_string(),
            })?;
    }
    Ok(RecordReport {
        sources,
        manifest: mpath.display().to_string(),
        path_cm: world.path.length(),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Adds (or replaces, by path) sources in a manifest, creating it if needed.
pub fn update_manifest(path: &FsPath, add: &[ManifestSource]) -> Result<Manifest, RecordError> {
    let mut m = if path.exists() {
        let text = std::fs::read_to_string(path).map_err(io(path))?;
        serde_json::from_str::<Manifest>(&text).map_err(|e| RecordError::Manifest {
            path: path.display().to_string(),
            err: e.to_string(),
        })?
    } else {
        Manifest {
            version: 1,
            sources: Vec::new(),
        }
    };
    for s in add {
        m.sources.retain(|o| o.path != s.path);
        m.sources.push(s.clone());
    }
    m.sources.sort_by(|a, b| a.path.cmp(&b.path));
    let text = serde_json::to_string_pretty(&m).map_err(|e| RecordError::Manifest {
        path: path.display().to_string(),
        err: e.to_string(),
    })?;
    std::fs::write(path, text).map_err(io(path))?;
    Ok(m)
}

/// The map of `world` with `flights` over it, titled with the world's seed and family (see
/// [`crate::plot::trajectories`]).
pub fn map_plot(
    world: &World,
    flights: &[crate::plot::Track],
    px: u32,
    what: &str,
) -> Result<RgbImage, crate::plot::PlotError> {
    let title = format!("world {} ({}){what}", world.seed, world.family);
    crate::plot::trajectories(&title, world, flights, px)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_writes_frames_and_manifest() {
        let dir = std::env::temp_dir().join(format!("tello-yaw-rec-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = RecordConfig {
            seed: 4,
            out: dir.clone(),
            frames: 3,
            width: 64,
            split: Some("train".into()),
            preview: Some(dir.join("map.png")),
            lookahead_cm: None,
            lateral_cm: 8.0,
        };
        let mut calls = Vec::new();
        let r = record(&cfg, &mut |done, total| calls.push((done, total))).unwrap();
        assert_eq!(r.sources.len(), 2);
        // 3 drone frames and 1 manual one, counted frame by frame.
        assert_eq!(calls, vec![(1, 4), (2, 4), (3, 4), (4, 4)]);
        let m: Manifest =
            serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap())
                .unwrap();
        assert_eq!(m.sources.len(), 2);
        assert!(dir.join("world-4-drone/frame-00002.png").exists());
        assert!(dir.join("world-4-manual/frame-00000.png").exists());
        assert!(dir.join("map.png").exists());
        // Recording again replaces, not duplicates.
        record(&cfg, &mut |_, _| {}).unwrap();
        let m: Manifest =
            serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap())
                .unwrap();
        assert_eq!(m.sources.len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn lookahead_centres_frames_on_the_point_ahead() {
        let dir = std::env::temp_dir().join(format!("tello-yaw-rec-la-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = RecordConfig {
            seed: 5,
            out: dir.clone(),
            frames: 12,
            width: 32,
            split: Some("test".into()),
            preview: None,
            lookahead_cm: Some(150.0),
            lateral_cm: 8.0,
        };
        record(&cfg, &mut |_, _| {}).unwrap();
        let poses: Vec<FramePose> = serde_json::from_str(
            &std::fs::read_to_string(dir.join("world-5-drone/poses.json")).unwrap(),
        )
        .unwrap();
        let world = World::generate(5).unwrap();
        let mut differs = 0;
        for p in &poses {
            let ahead = world
                .path
                .point_at((p.path_s_cm + 150.0).min(world.path.length()));
            let want = crate::world::bearing([p.camera.x, p.camera.y], ahead);
            assert!(crate::sim::drone::wrap_deg(p.camera.yaw - want).abs() < 1e-3);
            if crate::sim::drone::wrap_deg(p.camera.yaw - p.path_heading_deg).abs() > 2.0 {
                differs += 1;
            }
        }
        assert!(
            differs > 0,
            "some frames are in turns, where the two differ"
        );
        let bad = RecordConfig {
            lookahead_cm: Some(f32::NAN),
            ..cfg.clone()
        };
        assert!(record(&bad, &mut |_, _| {}).is_err());
        let bad = RecordConfig {
            lateral_cm: -1.0,
            ..cfg.clone()
        };
        assert!(record(&bad, &mut |_, _| {}).is_err());
        // Wide lateral offsets: the frames spread sideways but keep 30 cm from the walls, and
        // the point-ahead label turns back towards the path.
        let wide = RecordConfig {
            lateral_cm: 60.0,
            ..cfg
        };
        record(&wide, &mut |_, _| {}).unwrap();
        let poses: Vec<FramePose> = serde_json::from_str(
            &std::fs::read_to_string(dir.join("world-5-drone/poses.json")).unwrap(),
        )
        .unwrap();
        let mut far = 0;
        for p in &poses {
            assert!(
                world.clearance(p.camera.x, p.camera.y) >= 30.0 || {
                    let q = world.path.point_at(p.path_s_cm);
                    q == [p.camera.x, p.camera.y]
                }
            );
            let q = world.path.point_at(p.path_s_cm);
            let off = ((p.camera.x - q[0]).powi(2) + (p.camera.y - q[1]).powi(2)).sqrt();
            if off > 15.0 {
                far += 1;
            }
        }
        assert!(
            far >= 3,
            "only {far} of {} frames off by > 15 cm",
            poses.len()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
