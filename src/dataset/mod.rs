//! The 360° dataset: manifest, frame sources (equirect stills and videos), labels, the streaming
//! view/label generator with augmentation, the `views` extractor and the view benchmark.
//!
//! Layout and conventions: `docs/DATASET.md`. Geometry comes from [`crate::pano`] (the only project
//! module used here).
//!
//! * [`Dataset`] reads `manifest.json` (sources with split, kind, scenario, yaw offset).
//! * [`labels`]: the paper's angle θ (90° = heading, clockwise), front/back ranges, back mappings.
//! * [`SampleStream`]: a worker thread + bounded channel that decodes, projects, augments and yields
//!   [`Sample`]s; [`Batches`] groups them into NCHW f32 tensors in [-1, 1].
//! * Bad sources are skipped and reported ([`Skipped`]), never fatal.

pub mod augment;
pub mod bench;
mod generator;
pub mod labels;
mod manifest;
pub mod source;
pub mod views;

use std::path::PathBuf;

pub use augment::{AffineParams, Augment, Photometric};
pub use generator::{
    Batch, Batches, GeneratorConfig, Sample, SampleStream, StreamReport, Subset, ValSplit,
};
pub use labels::{BackMapping, Label};
pub use manifest::{Dataset, Manifest, SourceEntry, SourceKind, Split};

use crate::pano::PanoError;

/// Errors of the dataset layer. Per-source errors inside a stream become [`Skipped`] entries.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot decode image {path}: {reason}")]
    Image { path: PathBuf, reason: String },
    #[error("cannot decode video {path}: {reason}")]
    Video { path: PathBuf, reason: String },
    #[error("{path}")]
    Pano {
        path: PathBuf,
        #[source]
        source: PanoError,
    },
    #[error("{path}: no frames could be read")]
    NoFrames { path: PathBuf },
    #[error("bad manifest {path}: {reason}")]
    Manifest { path: PathBuf, reason: String },
    #[error("bad configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Geometry(#[from] PanoError),
    #[error("cannot write {path}: {reason}")]
    Write { path: PathBuf, reason: String },
}

/// A source (or one frame of it) that was skipped, with the reason.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Skipped {
    pub path: PathBuf,
    /// The frame index when only one frame was bad; `None` when the whole source was unusable.
    pub frame: Option<u64>,
    pub reason: String,
}

#[cfg(test)]
mod tests;
