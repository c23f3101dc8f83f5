//! A synthetic 360° dataset for tests and demos: equirect PNG stills of box rooms
//! ([`crate::pano::testscene`]) with a doorway at a random longitude (the way out, recorded as the
//! source's `yaw_offset_deg`) and a second one opposite it (the way back, so that back views are
//! labelled consistently), plus a `manifest.json` in the format [`crate::dataset::Dataset`] reads.

use std::path::Path;

use rand::{Rng, SeedableRng};

use super::TrainError;
use crate::dataset::source::save_png;
use crate::dataset::{Manifest, SourceEntry, SourceKind, Split};
use crate::pano::testscene::{room, Door, RoomScene};

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Train-split sources (a tenth of them become validation in training).
    pub train: usize,
    /// Test-split sources (drone, as in the paper).
    pub test: usize,
    /// Equirect height in pixels (width is twice that).
    pub height: usize,
    /// Seed of door longitudes and room shapes.
    pub seed: u64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            train: 20,
            test: 4,
            height: 256,
            seed: 1,
        }
    }
}

/// Writes `dir/frames/*.png` and `dir/manifest.json`; every third train source is `manual`, the
/// rest `drone`; scenarios `narrow` / `wide` alternate (different room shapes).
pub fn write_synthetic(dir: &Path, cfg: &SynthConfig) -> Result<Manifest, TrainError> {
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).map_err(|e| TrainError::io(&frames, e))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut sources = Vec::new();
    for i in 0..cfg.train + cfg.test {
        let test = i >= cfg.train;
        let lon: f64 = rng.gen_range(-180.0..180.0);
        let wide = i % 2 == 1;
        let scene = RoomScene {
            half_x: if wide { 3.0 } else { 1.5 } + rng.gen_range(0.0..0.5),
            half_z: rng.gen_range(3.0..6.0),
            doors: vec![Door::at(lon), Door::at(lon + 180.0)],
            grid_m: rng.gen_range(0.3..0.8),
        };
        let img = room(cfg.height, &scene).map_err(crate::dataset::DatasetError::from)?;
        let name = format!("room{i:03}.png");
        save_png(&img, &frames.join(&name))?;
        sources.push(SourceEntry {
            path: Path::new("frames").join(&name),
            split: if test { Split::Test } else { Split::Train },
            kind: if !test && i % 3 == 2 {
                SourceKind::Manual
            } else {
                SourceKind::Drone
            },
            scenario: if wide { "wide" } else { "narrow" }.into(),
            yaw_offset_deg: lon,
            id: Some(format!("room{i:03}")),
            frames: None,
            width: None,
            height: None,
        });
    }
    let manifest = Manifest {
        version: 1,
        sources,
    };
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| TrainError::Checkpoint(e.to_string()))?;
    let path = dir.join("manifest.json");
    std::fs::write(&path, text + "\n").map_err(|e| TrainError::io(&path, e))?;
    Ok(manifest)
}
