//! Training any network description ([`crate::model::arch::Arch`]: the paper's nine TrailNet
//! variants, the 3-class and binned heads, the newer presets) on the CPU (feature `train`, on by
//! default) with no tensor library: the trainable network and its backward pass ([`arch_net`]),
//! its layers on plain slices ([`ops`]), the paper's
//! and a fast recipe with resumable checkpoints, micro-batch parallelism and early stopping
//! ([`trainer`]), ONNX export through [`crate::model::arch_onnx::write_arch_model`] with a filled-in sidecar,
//! and a synthetic 360° dataset writer for tests and demos ([`synth`]).
//!
//! Data comes from [`crate::dataset::SampleStream`] (a manifest directory); metrics from
//! [`crate::eval`]. See `docs/TRAINING.md`.

pub mod arch_net;
pub mod bench;
pub mod net;
pub mod ops;
pub mod optim;
pub mod progress;
pub mod synth;
pub mod trainer;
pub mod views;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Tells glibc's allocator to keep the memory a training step frees for the next step instead
/// of returning it to the kernel, which then page-faults it back in: the step's buffers (im2col
/// matrices up to ~35 MB, gradients) are freed and allocated again every step. Measured on
/// `bench --train` (1 thread): 50 -> ~110 samples/s, what `MALLOC_MMAP_THRESHOLD_=1000000000`
/// gave when set by hand (docs/PERFORMANCE.md). Costs up to ~1 GB of resident memory that is
/// not handed back while the process runs. Call before the worker threads start. A no-op
/// outside glibc, and when the user set any `MALLOC_*_` variable (their choice wins).
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let user_set = std::env::vars_os().any(|(k, _)| {
            k.to_str()
                .is_some_and(|k| k.starts_with("MALLOC_") && k.ends_with('_'))
        });
        if user_set {
            return false;
        }
        // SAFETY: `mallopt` only sets allocator parameters (no pointers; invalid values are
        // refused with 0, not undefined behaviour). It is called before the training threads
        // start, so no allocation runs concurrently on another thread of ours.
        #[allow(unsafe_code)]
        unsafe {
            let big = 1_000_000_000;
            libc::mallopt(libc::M_MMAP_THRESHOLD, big) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, big) == 1
                && libc::mallopt(libc::M_TOP_PAD, 256 << 20) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
pub use trainer::{grad_step, train, Progress, RunSummary, StepOutput, TrainConfig};

/// Errors of the trainer.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A bad option or combination of options.
    #[error("bad training configuration: {0}")]
    Config(String),
    /// The dataset could not be opened or yielded nothing usable.
    #[error("dataset")]
    Dataset(#[from] crate::dataset::DatasetError),
    /// A layer got arrays of the wrong size (a bug, not the user's input).
    #[error("tensor shapes: {0}")]
    Shape(String),
    /// Export failed.
    #[error("export")]
    Model(#[from] crate::model::ModelError),
    /// Reading or writing a file failed.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint is unreadable or does not match the run.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A view set could not be read.
    #[error("view set {path}")]
    Views {
        /// The view set's directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: crate::closedloop::record::RecordError,
    },
    /// Evaluation failed.
    #[error("evaluation")]
    Eval(#[from] crate::eval::EvalError),
}

impl TrainError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

const PAPER_AUGMENT: &str = "paper (±10% shift, ±15° rotation, ±10% scale)";

/// The optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Optimiser {
    /// Plain SGD (the paper).
    Sgd,
    /// Adam (β = 0.9, 0.999, ε = 1e-8).
    Adam,
}

/// How the learning rate moves during a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// The recipe's factor per epoch (`lr_decay`).
    #[default]
    Exponential,
    /// Half a cosine from the recipe's rate to 0, step by step, over the epochs of one call
    /// (a call that continues a run to more epochs, as a DAgger round does, starts a new
    /// cycle; a resumed interrupted call keeps its cycle).
    Cosine,
}

/// A training recipe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Recipe {
    /// `paper` or `fast`.
    pub name: String,
    /// The optimiser.
    pub optimiser: Optimiser,
    /// Initial learning rate.
    pub lr: f32,
    /// Learning-rate factor per epoch (the exponential schedule).
    pub lr_decay: f32,
    /// How the learning rate moves during the run.
    #[serde(default)]
    pub schedule: Schedule,
    /// Samples per step.
    pub batch: usize,
    /// Epochs.
    pub epochs: usize,
    /// Fraction of the train sources held out for validation.
    pub val_fraction: f64,
    /// Stop after this many epochs without a better validation loss (None: never).
    pub patience: Option<usize>,
    /// The paper's augmentations (translation ±10 %, rotation ±15°, scale ±10 %).
    pub augment: bool,
    /// The loss of a picture whose target lies beyond the picture's edge (|bearing| above half
    /// the view's FOV) counts this many times (1: as every other; class and bins heads only).
    #[serde(default = "one")]
    pub beyond_edge_weight: f32,
}

fn one() -> f32 {
    1.0
}

impl Recipe {
    /// The paper: SGD lr 5e-3 ×0.95 per epoch, batch 3, 100 epochs, 90/10 split, MSE, augmentation.
    pub fn paper() -> Self {
        Self {
            name: "paper".into(),
            optimiser: Optimiser::Sgd,
            lr: 5e-3,
            lr_decay: 0.95,
            schedule: Schedule::Exponential,
            batch: 3,
            epochs: 100,
            val_fraction: 0.1,
            patience: None,
            augment: true,
            beyond_edge_weight: 1.0,
        }
    }

    /// Practical for small data: Adam 1e-3 ×0.97 per epoch, batch 16, 30 epochs, early stopping
    /// after 5 epochs without improvement, same augmentation and split.
    pub fn fast() -> Self {
        Self {
            name: "fast".into(),
            optimiser: Optimiser::Adam,
            lr: 1e-3,
            lr_decay: 0.97,
            schedule: Schedule::Exponential,
            batch: 16,
            epochs: 30,
            val_fraction: 0.1,
            patience: Some(5),
            augment: true,
            beyond_edge_weight: 1.0,
        }
    }

    /// `paper` or `fast`.
    pub fn by_name(name: &str) -> Result<Self, TrainError> {
        match name {
            "paper" => Ok(Self::paper()),
            "fast" => Ok(Self::fast()),
            _ => Err(TrainError::Config(format!(
                "unknown recipe {name:?} (paper, fast)"
            ))),
        }
    }

    /// The learning rate at `epoch` (0-based) plus `frac` of it, for a cosine cycle over the
    /// epochs `cycle.0 .. cycle.1`: `lr x lr_decay^epoch` on the exponential schedule,
    /// `lr (1 + cos(pi p)) / 2` with `p` the cycle's elapsed fraction on the cosine one.
    pub fn lr_at(&self, epoch: usize, frac: f64, cycle: (usize, usize)) -> f32 {
        match self.schedule {
            Schedule::Exponential => self.lr * self.lr_decay.powi(epoch as i32),
            Schedule::Cosine => {
                let span = cycle.1.saturating_sub(cycle.0).max(1) as f64;
                let p = ((epoch.saturating_sub(cycle.0)) as f64 + frac.clamp(0.0, 1.0)) / span;
                (f64::from(self.lr) * 0.5 * (1.0 + (std::f64::consts::PI * p.min(1.0)).cos()))
                    as f32
            }
        }
    }

    /// One line for the sidecar.
    pub fn describe(&self) -> String {
        let lr = match self.schedule {
            Schedule::Exponential => format!("lr {} x{}/epoch", self.lr, self.lr_decay),
            Schedule::Cosine => format!("lr {} cosine to 0 per cycle of epochs", self.lr),
        };
        let weight = if self.beyond_edge_weight == 1.0 {
            String::new()
        } else {
            format!(
                ", beyond-edge pictures weighted x{}",
                self.beyond_edge_weight
            )
        };
        format!(
            "{}: {:?} {lr}, batch {}, {} epochs, val {:.0}% of train sources, {}, \
             augmentation {}{weight}",
            self.name,
            self.optimiser,
            self.batch,
            self.epochs,
            self.val_fraction * 100.0,
            match self.patience {
                Some(p) => format!("early stopping patience {p}"),
                None => "no early stopping".into(),
            },
            if self.augment { PAPER_AUGMENT } else { "off" }
        )
    }

    /// [`Recipe::describe`] for a run on view sets, whose augmentation is the label-true one.
    pub fn describe_for(&self, view_sets: bool) -> String {
        if view_sets {
            self.describe().replace(
                PAPER_AUGMENT,
                "label-true (mirror with the bearing negated; brightness, contrast, gamma, tint, \
                 glare blob, noise, blur)",
            )
        } else {
            self.describe()
        }
    }
}

#[cfg(test)]
mod tests;
