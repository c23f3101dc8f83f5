//! `manifest.json`: the list of sources of a dataset directory.

use std::path::{Path, PathBuf};

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::DatasetError;

/// Where a source is used. `train` sources are further split 90/10 into train/val
/// (see [`super::ValSplit`]); `test` sources are never mixed into training or validation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

/// How a source was recorded. Only drone sources get back views (the paper).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    Drone,
    Manual,
}

/// One source: an equirect still (`.jpg`, `.jpeg`, `.png`), a directory of stills (frames in
/// file-name order, as `tello-yaw world record` writes them) or a video (anything else FFmpeg
/// reads). Unknown fields are errors (typos must not pass silently); `frames`, `width` and `height`
/// are informative only.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceEntry {
    /// Path relative to the manifest's directory (or absolute).
    pub path: PathBuf,
    pub split: Split,
    pub kind: SourceKind,
    #[serde(default)]
    pub scenario: String,
    /// Longitude (degrees, + = right of the equirect centre) at which the recovery heading appears in
    /// this source's frames: a fixed camera mount offset. Views are extracted at
    /// `yaw = yaw_offset_deg + (θ - 90°)`.
    #[serde(default)]
    pub yaw_offset_deg: f64,
    /// Stable identifier; defaults to the path.
    #[serde(default)]
    pub id: Option<String>,
    /// Informative: frames in the source (recordings write it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<u64>,
    /// Informative: frame width.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    /// Informative: frame height.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
}

impl SourceEntry {
    pub fn id(&self) -> String {
        self.id
            .clone()
            .unwrap_or_else(|| self.path.display().to_string())
    }
}

/// The parsed `manifest.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    #[serde(default = "default_version")]
    pub version: u32,
    pub sources: Vec<SourceEntry>,
}

fn default_version() -> u32 {
    1
}

/// A dataset directory: the manifest and the directory its paths are relative to.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    manifest_path: PathBuf,
    manifest: Manifest,
}

impl Dataset {
    /// Opens `path`: a directory containing `manifest.json`, or the manifest file itself.
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        let manifest_path = if path.is_dir() {
            path.join("manifest.json")
        } else {
            path.to_path_buf()
        };
        let text = std::fs::read_to_string(&manifest_path).map_err(|source| DatasetError::Io {
            path: manifest_path.clone(),
            source,
        })?;
        let root = manifest_path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        Self::from_json(&text, &root, &manifest_path)
    }

    /// Parses a manifest held in memory; `root` is the directory its relative paths start from.
    pub fn from_json(text: &str, root: &Path, manifest_path: &Path) -> Result<Self, DatasetError> {
        let bad = |reason: String| DatasetError::Manifest {
            path: manifest_path.to_path_buf(),
            reason,
        };
        let manifest: Manifest = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        if manifest.version != 1 {
            return Err(bad(format!("unsupported version {}", manifest.version)));
        }
        if manifest.sources.is_empty() {
            return Err(bad("lists no sources".into()));
        }
        let mut ids = std::collections::HashSet::new();
        for s in &manifest.sources {
            if !s.yaw_offset_deg.is_finite() {
                return Err(bad(format!("{}: yaw_offset_deg must be finite", s.id())));
            }
            if !ids.insert(s.id()) {
                return Err(bad(format!("duplicate source id {:?}", s.id())));
            }
        }
        Ok(Self {
            root: root.to_path_buf(),
            manifest_path: manifest_path.to_path_buf(),
            manifest,
        })
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn manifest_path(&self) -> &Path {
        &self.manifest_path
    }

    pub fn sources(&self) -> &[SourceEntry] {
        &self.manifest.sources
    }

    /// The file a source refers to.
    pub fn resolve(&self, entry: &SourceEntry) -> PathBuf {
        if entry.path.is_absolute() {
            entry.path.clone()
        } else {
            self.root.join(&entry.path)
        }
    }

    /// Indices of the `train`-split sources held out for validation when splitting by source: a seeded
    /// shuffle, `round(val_fraction·n)` of them (at least one when there are two or more and the
    /// fraction is positive).
    pub fn val_holdout(&self, seed: u64, val_fraction: f64) -> Vec<usize> {
        let mut train: Vec<usize> = (0..self.manifest.sources.len())
            .filter(|&i| self.manifest.sources[i].split == Split::Train)
            .collect();
        let n = train.len();
        let frac = if val_fraction.is_finite() {
            val_fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mut k = (frac * n as f64).round() as usize;
        if k == 0 && frac > 0.0 && n >= 2 {
            k = 1;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7661_6c5f_7370_6c74);
        train.shuffle(&mut rng);
        let mut out: Vec<usize> = train.into_iter().take(k.min(n.saturating_sub(1))).collect();
        out.sort_unstable();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ds(json: &str) -> Result<Dataset, DatasetError> {
        Dataset::from_json(json, Path::new("/data"), Path::new("/data/manifest.json"))
    }

    #[test]
    fn parses_and_resolves() {
        let d = ds(r#"{"sources":[
            {"path":"a.mp4","split":"train","kind":"drone","scenario":"mine","yaw_offset_deg":3.5},
            {"path":"/abs/b.jpg","split":"test","kind":"manual"}]}"#)
        .unwrap();
        assert_eq!(d.sources().len(), 2);
        assert_eq!(d.resolve(&d.sources()[0]), PathBuf::from("/data/a.mp4"));
        assert_eq!(d.resolve(&d.sources()[1]), PathBuf::from("/abs/b.jpg"));
        assert_eq!(d.sources()[0].yaw_offset_deg, 3.5);
    }

    #[test]
    fn rejects_bad_manifests() {
        assert!(ds("not json").is_err());
        assert!(ds(r#"{"sources":[]}"#).is_err());
        assert!(ds(r#"{"sources":[{"path":"a","split":"training","kind":"drone"}]}"#).is_err());
        assert!(
            ds(r#"{"sources":[{"path":"a","split":"train","kind":"drone","typo":1}]}"#).is_err()
        );
        assert!(
            ds(r#"{"sources":[{"path":"a","split":"train","kind":"drone"},
                                  {"path":"a","split":"test","kind":"drone"}]}"#)
            .is_err()
        );
    }

    #[test]
    fn holdout_takes_ten_percent_of_train_sources_only() {
        let mut s = String::from(r#"{"sources":["#);
        for i in 0..20 {
            let split = if i < 5 { "test" } else { "train" };
            s.push_str(&format!(
                r#"{{"path":"{i}.png","split":"{split}","kind":"drone"}},"#
            ));
        }
        s.pop();
        s.push_str("]}");
        let d = ds(&s).unwrap();
        let h = d.val_holdout(7, 0.1);
        assert_eq!(h.len(), 2); // round(0.1 * 15)
        assert!(h.iter().all(|&i| i >= 5));
        assert_eq!(h, d.val_holdout(7, 0.1));
    }
}
