//! The training loop: per epoch a fresh [`SampleStream`] (new angles and augmentations), steps
//! split into micro-batches over threads with summed gradients and one optimiser step, validation
//! on held-out train sources, resumable JSON checkpoints after every epoch, early stopping, test
//! metrics with the trainer's own forward pass and ONNX export with a filled-in sidecar.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::arch_net::{head_loss, ArchNet, ArchNetState};
use super::net::{nchw_to_nhwc, BnStats};
pub use super::optim::OptState;
pub use super::progress::Progress;
use super::{Recipe, TrainError};
use crate::dataset::{
    Augment, Batch, Dataset, GeneratorConfig, SampleStream, Skipped, SourceKind, Subset,
};
use crate::eval::{class_metrics, class_of, regression_metrics, ClassMetrics, RegressionMetrics};
use crate::model::arch::{Arch, Head, HeadingMap};
use crate::model::contract::{ModelContract, Provenance};

/// Everything a run needs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Dataset directory (with `manifest.json`).
    pub data: PathBuf,
    /// The network.
    pub arch: Arch,
    /// Recipe (epochs may be overridden by the caller before).
    pub recipe: Recipe,
    /// Seed of init, sampling and dropout.
    pub seed: u64,
    /// Output directory (checkpoint, model, metrics).
    pub out: PathBuf,
    /// Continue from `out/checkpoint.json` if it exists.
    pub resume: bool,
    /// Micro-batch threads (1 or 2 on this machine).
    pub threads: usize,
    /// The generator settings (augmentation and epoch are set per epoch from the recipe).
    pub generator: GeneratorConfig,
    /// At most this many validation samples per epoch.
    pub max_val_samples: usize,
    /// At most this many steps per epoch (None: the whole stream). For smoke tests.
    pub max_steps_per_epoch: Option<usize>,
    /// β of the 3-class split, degrees.
    pub beta_deg: f64,
    /// Compute test metrics after training.
    pub test: bool,
    /// More data directories (view sets, e.g. collected in closed loop), read beside `data`.
    pub extra_data: Vec<PathBuf>,
    /// Label-true augmentation of view-set pictures (`recipe.augment` must be on too).
    pub flight_augment: crate::viewset::FlightAugment,
}

impl TrainConfig {
    /// A config with the generator defaults (the paper's 10 views per frame, frame step 10).
    pub fn new(data: PathBuf, arch: Arch, recipe: Recipe, seed: u64, out: PathBuf) -> Self {
        Self {
            data,
            arch,
            recipe,
            seed,
            out,
            resume: false,
            threads: 2,
            generator: GeneratorConfig::default(),
            max_val_samples: 2000,
            max_steps_per_epoch: None,
            beta_deg: 15.0,
            test: true,
            extra_data: Vec::new(),
            flight_augment: crate::viewset::FlightAugment::ON,
        }
    }
}

/// One epoch in the history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 0-based epoch.
    pub epoch: usize,
    /// Learning rate used.
    pub lr: f32,
    /// Mean training loss.
    pub train_loss: f64,
    /// Validation loss (None without validation data).
    pub val_loss: Option<f64>,
    /// Training samples seen.
    pub samples: u64,
    /// Seconds.
    pub seconds: f64,
    /// Training samples per second.
    pub samples_per_s: f64,
}

/// The resumable state of a run (`out/checkpoint.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The run's settings (checked on resume: network, recipe, seed).
    pub arch: Arch,
    /// Recipe.
    pub recipe: Recipe,
    /// Seed.
    pub seed: u64,
    /// Epochs completed.
    pub epochs_done: usize,
    /// Current weights.
    pub net: ArchNetState,
    /// Optimiser.
    pub opt: OptState,
    /// Best weights by validation loss.
    pub best: Option<(f64, ArchNetState)>,
    /// Epochs since the best.
    pub bad_epochs: usize,
    /// History.
    pub history: Vec<EpochRecord>,
    /// Skipped sources/frames reported by the generator.
    pub skipped: Vec<Skipped>,
    /// The epochs `from .. to` of the learning rate's current cosine cycle (see
    /// [`crate::train::Schedule::Cosine`]); absent in checkpoints written before it.
    #[serde(default)]
    pub cycle: Option<(usize, usize)>,
}

/// What a finished run produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    /// The network's name.
    pub variant: String,
    /// The network.
    pub arch: Arch,
    /// Seed.
    pub seed: u64,
    /// Recipe.
    pub recipe: Recipe,
    /// Per-epoch history.
    pub history: Vec<EpochRecord>,
    /// Best validation loss.
    pub best_val_loss: Option<f64>,
    /// Early stopping ended the run.
    pub early_stopped: bool,
    /// Test metrics (regression and bins heads: the decoded heading), trainer's forward.
    pub test: Option<RegressionMetrics>,
    /// Three-class metrics on the test split (either head).
    pub test_class3: Option<ClassMetrics>,
    /// The exported ONNX file with its sidecar (`yaw.onnx`).
    pub model: Option<PathBuf>,
    /// The inference weights (`ArchWeights`) as JSON.
    pub weights: PathBuf,
    /// Skipped sources/frames.
    pub skipped: Vec<Skipped>,
}

/// Per-variable gradients in [`ArchNet::vars`] order, flattened.
pub type Grads = Vec<Vec<f32>>;

/// What [`grad_step`] returns.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// Mean loss of the batch.
    pub loss: f64,
    /// Summed micro-batch gradients (= the full batch's gradient).
    pub grads: Grads,
    /// BN batch statistics per micro-batch.
    pub bn: Vec<BnStats>,
}

type Part = (f64, Grads, BnStats);

/// The loss targets of a batch's labels for `map`'s head: the regression value, the one-hot
/// class (β from the head), or the soft bins; `outputs` values per sample.
pub fn batch_targets(map: &HeadingMap, labels: &[f32]) -> Vec<f32> {
    match map.head() {
        Head::Regression { .. } => labels.to_vec(),
        _ => labels
            .iter()
            .flat_map(|&y| map.target(map.heading_of_target(y)))
            .collect(),
    }
}

/// Scales the targets of the pictures whose label lies beyond the picture's edge (|bearing| above
/// `half_fov_deg`) by `weight`, `targets` holding `map.outputs()` values per label. The class and
/// bins heads' cross-entropy is linear in the target (its gradient is `softmax * mass - target`),
/// so this weighs those pictures' loss and gradient by `weight`; a regression target is a value,
/// not a mass, and is left alone (`train` refuses the weight for that head).
pub fn weigh_beyond_edge(
    map: &HeadingMap,
    half_fov_deg: f64,
    labels: &[f32],
    targets: &mut [f32],
    weight: f32,
) {
    let outs = map.outputs();
    if weight == 1.0 || matches!(map.head(), Head::Regression { .. }) || outs == 0 {
        return;
    }
    for (&y, t) in labels.iter().zip(targets.chunks_exact_mut(outs)) {
        if (map.heading_of_target(y) - 90.0).abs() > half_fov_deg {
            t.iter_mut().for_each(|v| *v *= weight);
        }
    }
}

/// Forward + backward of one batch, split into `threads` micro-batches run in parallel; returns the
/// batch's mean loss, the summed gradients (in [`ArchNet::vars`] order) and the BN batch statistics.
/// The loss follows the head: MSE on the tanh output (regression), cross-entropy against the
/// one-hot class (class3) or the Gaussian soft labels (bins); with `beyond_edge_weight` other
/// than 1, the pictures whose target lies beyond the edge weigh that much ([`weigh_beyond_edge`]).
pub fn grad_step(
    net: &ArchNet,
    batch: &Batch,
    threads: usize,
    dropout_seed: u64,
    beyond_edge_weight: f32,
) -> Result<StepOutput, TrainError> {
    let n = batch.n;
    let g = net.arch().input;
    let (h, w, ch) = (g.height, g.width, g.channels());
    if batch.c != ch || batch.h != h || batch.w != w {
        return Err(TrainError::Config(format!(
            "samples are {}x{}x{}, the network needs {ch}x{h}x{w}",
            batch.c, batch.h, batch.w
        )));
    }
    let x = nchw_to_nhwc(&batch.data, n, ch, h, w);
    let per = h * w * ch;
    let map = net.arch().heading_map();
    let outs = map.outputs();
    let mut targets = batch_targets(&map, &batch.labels);
    weigh_beyond_edge(
        &map,
        g.view_fov_deg / 2.0,
        &batch.labels,
        &mut targets,
        beyond_edge_weight,
    );
    let chunks = threads.clamp(1, n.max(1));
    let size = n.div_ceil(chunks);
    let run = |k: usize| -> Result<Part, TrainError> {
        let (a, b) = (k * size, ((k + 1) * size).min(n));
        let m = b - a;
        let seed = dropout_seed ^ (k as u64).wrapping_mul(0x9e37);
        let (out, stats, tape) = net.forward_train(&x[a * per..b * per], m, seed)?;
        let t = &targets[a * outs..b * outs];
        let (value, dout) = head_loss(&map.head(), &out, t, outs, n)?;
        let g = net.backward(tape, &dout)?;
        Ok((value, g, stats))
    };
    let results: Vec<Result<Part, TrainError>> = if chunks == 1 {
        vec![run(0)]
    } else {
        std::thread::scope(|sc| {
            let hs: Vec<_> = (0..chunks)
                .filter(|k| k * size < n)
                .map(|k| sc.spawn(move || run(k)))
                .collect();
            hs.into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(TrainError::Config("a worker panicked".into())))
                })
                .collect()
        })
    };
    let mut loss = 0.0;
    let mut sum: Vec<Vec<f32>> = Vec::new();
    let mut stats = Vec::new();
    for r in results {
        let (l, g, s) = r?;
        loss += l;
        if sum.is_empty() {
            sum = g;
        } else {
            for (a, b) in sum.iter_mut().zip(&g) {
                a.iter_mut().zip(b).for_each(|(a, b)| *a += b);
            }
        }
        stats.push(s);
    }
    Ok(StepOutput {
        loss,
        grads: sum,
        bn: stats,
    })
}

/// Predictions and targets of `net` over batches (inference mode).
fn evaluate_batches(
    net: &ArchNet,
    batches: impl Iterator<Item = Batch>,
) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
    let mut preds = Vec::new();
    let mut targets = Vec::new();
    for b in batches {
        preds.extend(net.predict_nchw(&b.data, b.n)?);
        targets.extend(b.labels);
    }
    Ok((preds, targets))
}

/// Predictions, targets and skipped files of one evaluation stream.
type Evaluated = (Vec<f32>, Vec<f32>, Vec<Skipped>);

/// Loss and predictions of `net` on a stream (inference mode), batch 32.
fn evaluate_stream(
    net: &ArchNet,
    mut stream: SampleStream,
    max: usize,
    drone_only: bool,
) -> Result<Evaluated, TrainError> {
    let norm = stream.norm();
    let mut preds = Vec::new();
    let mut targets = Vec::new();
    let mut buf = Vec::new();
    let outs = net.arch().head.outputs();
    let mut flush = |buf: &mut Vec<crate::dataset::Sample>| -> Result<(), TrainError> {
        if buf.is_empty() {
            return Ok(());
        }
        let b = Batch::from_samples(buf, norm)?;
        let p = net.predict_nchw(&b.data, b.n)?;
        debug_assert_eq!(p.len(), b.n * outs);
        preds.extend(p);
        targets.extend(b.labels);
        buf.clear();
        Ok(())
    };
    for s in stream.by_ref().take(max) {
        if drone_only && s.kind != SourceKind::Drone {
            continue;
        }
        buf.push(s);
        if buf.len() == 32 {
            flush(&mut buf)?;
        }
    }
    flush(&mut buf)?;
    let skipped = stream.report().skipped;
    Ok((preds, targets, skipped))
}

/// Records newly skipped sources/frames and reports them.
fn note_skipped(known: &mut Vec<Skipped>, new: &[Skipped], progress: &mut dyn FnMut(&Progress)) {
    for s in new {
        if !known.contains(s) {
            progress(&Progress::Note(format!(
                "skipped {}{}: {}",
                s.path.display(),
                s.frame.map(|f| format!(" frame {f}")).unwrap_or_default(),
                s.reason
            )));
            known.push(s.clone());
        }
    }
}

/// The loss of predictions (tanh outputs or probabilities, `outputs` per sample) against the
/// labels, as the training step computes it.
fn loss_of(map: &HeadingMap, preds: &[f32], labels: &[f32]) -> Option<f64> {
    if labels.is_empty() {
        return None;
    }
    let n = labels.len() as f64;
    let targets = batch_targets(map, labels);
    Some(match map.head() {
        Head::Regression { .. } => {
            preds
                .iter()
                .zip(&targets)
                .map(|(p, t)| f64::from(p - t).powi(2))
                .sum::<f64>()
                / n
        }
        Head::Class3 { .. } | Head::Bins { .. } => {
            preds
                .iter()
                .zip(&targets)
                .map(|(p, t)| -f64::from(*t) * f64::from(p.max(1e-12)).ln())
                .sum::<f64>()
                / n
        }
    })
}

/// The normalised heading (`(t - 90) / range`) of each sample's outputs, through the heading map.
fn decoded_y(map: &HeadingMap, preds: &[f32]) -> Vec<f32> {
    preds
        .chunks(map.outputs().max(1))
        .map(|p| {
            map.decode(p)
                .map_or(0.0, |h| map.regression_target(h.heading_deg))
        })
        .collect()
}

/// The commit of the code: `git rev-parse HEAD` in the source tree this binary was built from
/// (falling back to the working directory), when git and the checkout are there.
pub fn git_commit() -> Option<String> {
    let src = env!("CARGO_MANIFEST_DIR");
    rev_parse(Some(src)).or_else(|| rev_parse(None))
}

fn rev_parse(dir: Option<&str>) -> Option<String> {
    let mut cmd = std::process::Command::new("git");
    if let Some(d) = dir {
        cmd.args(["-C", d]);
    }
    let out = cmd.args(["rev-parse", "HEAD"]).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<(), TrainError> {
    let text = serde_json::to_string(v)
        .map_err(|e| TrainError::Checkpoint(format!("cannot serialise: {e}")))?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(|e| TrainError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| TrainError::io(path, e))
}

/// What a run trains on: a 360° dataset (the paper's planar views, made per epoch) or view sets
/// recorded at the flight geometry.
enum Data {
    Stream(Dataset),
    Views(super::views::ViewData),
}

/// One epoch's training figures.
struct EpochRun {
    loss: f64,
    seen: u64,
    seconds: f64,
}

/// Trains one run; `progress` receives its progress, skipped files and notes.
pub fn train(
    cfg: &TrainConfig,
    progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, TrainError> {
    let r = &cfg.recipe;
    if r.batch == 0 || r.epochs == 0 || !(r.lr.is_finite() && r.lr > 0.0) {
        return Err(TrainError::Config(
            "batch, epochs and lr must be positive".into(),
        ));
    }
    if !(r.beyond_edge_weight.is_finite() && r.beyond_edge_weight > 0.0) {
        return Err(TrainError::Config(format!(
            "the beyond-edge weight must be positive, got {}",
            r.beyond_edge_weight
        )));
    }
    if r.beyond_edge_weight != 1.0 && matches!(cfg.arch.head, Head::Regression { .. }) {
        return Err(TrainError::Config(
            "a beyond-edge weight needs a class3 or bins head (the regression head's target \
             is a value, not a mass to weigh)"
                .into(),
        ));
    }
    let contract0 = ModelContract::paper_defaults(String::new());
    cfg.arch.validate()?;
    let mut arch = cfg.arch.clone();
    let data = open_data(cfg, &mut arch, contract0.input.normalisation)?;
    std::fs::create_dir_all(&cfg.out).map_err(|e| TrainError::io(&cfg.out, e))?;
    let ckpt_path = cfg.out.join("checkpoint.json");

    let map = arch.heading_map();
    let mut net = ArchNet::init(&arch, cfg.seed)?;
    let mut ck = start_checkpoint(cfg, &arch, &mut net, &ckpt_path, progress)?;

    let mut gen = cfg.generator.clone();
    gen.seed = cfg.seed;
    gen.out_size = arch.input.width;
    // Batches normalised as the exported contract will tell the flight runtime to.
    gen.norm = contract0.input.normalisation;
    gen.val_fraction = r.val_fraction;
    if ck.epochs_done < r.epochs {
        remeasure_best(cfg, &arch, &data, &gen, &mut ck, progress)?;
    }
    let mut early_stopped = false;
    let mut samples_per_epoch: Option<u64> = ck.history.last().map(|h| h.samples);
    let mut step_seed = cfg.seed.wrapping_mul(0x2545_f491_4f6c_dd1d);
    // A call to more epochs than the checkpoint's cycle starts a new cycle where it stands.
    let cycle = match ck.cycle {
        Some((from, to)) if to == r.epochs && from <= ck.epochs_done => (from, to),
        _ => (ck.epochs_done, r.epochs),
    };
    ck.cycle = Some(cycle);
    for epoch in ck.epochs_done..r.epochs {
        if r.patience.is_some_and(|p| ck.bad_epochs >= p) {
            early_stopped = true;
            break;
        }
        let lr = r.lr_at(epoch, 0.0, cycle);
        let run = train_epoch(
            cfg,
            &data,
            &gen,
            (epoch, cycle, samples_per_epoch),
            (&mut net, &mut ck, &mut step_seed),
            progress,
        )?;
        samples_per_epoch = Some(run.seen);
        let val_loss = validate(cfg, &data, &gen, &net, &map, &mut ck, progress)?;
        end_epoch(
            cfg,
            &arch,
            &net,
            &mut ck,
            EpochRecord {
                epoch,
                lr,
                train_loss: run.loss,
                val_loss,
                samples: run.seen,
                seconds: run.seconds,
                samples_per_s: run.seen as f64 / run.seconds.max(1e-9),
            },
            progress,
        )?;
    }
    if !early_stopped {
        early_stopped = r.patience.is_some_and(|p| ck.bad_epochs >= p) && ck.epochs_done < r.epochs;
    }
    if let Some((_, best)) = &ck.best {
        net.load_state(best)?;
    }
    let (test, test_class3) = test_metrics(cfg, &net, &data, &gen, &mut ck, progress)?;
    let described = describe_data(cfg, &data, &gen);
    let label_range = match &data {
        Data::Views(v) => Some(v.target_range_cm),
        Data::Stream(_) => None,
    };
    export(
        cfg,
        &net,
        &ck,
        (described, label_range),
        early_stopped,
        (test, test_class3),
    )
}

/// Opens the training data: view sets when `cfg.data` holds them (every `--data` then must),
/// else the 360° dataset, whose square planar views set the input geometry to `pano`.
fn open_data(
    cfg: &TrainConfig,
    arch: &mut Arch,
    norm: crate::model::contract::Normalisation,
) -> Result<Data, TrainError> {
    for dir in std::iter::once(&cfg.data).chain(&cfg.extra_data) {
        if let Err(source) = std::fs::metadata(dir) {
            return Err(crate::dataset::DatasetError::Io {
                path: dir.clone(),
                source,
            }
            .into());
        }
    }
    if crate::viewset::has_view_sets(&cfg.data) {
        let mut dirs = vec![cfg.data.clone()];
        dirs.extend(cfg.extra_data.iter().cloned());
        return Ok(Data::Views(super::views::ViewData::load(
            &dirs,
            arch.heading_map(),
            arch.input,
            norm,
        )?));
    }
    let manifest = if cfg.data.is_dir() {
        cfg.data.join("manifest.json")
    } else {
        cfg.data.clone()
    };
    if !manifest.exists() {
        return Err(crate::dataset::DatasetError::Manifest {
            path: cfg.data.clone(),
            reason: "it holds neither manifest.json nor view sets (see docs/DATASET.md for \
                     the layout)"
                .into(),
        }
        .into());
    }
    if !cfg.extra_data.is_empty() {
        return Err(TrainError::Config(
            "more than one --data needs view sets (world record --geometry flight, sim-eval --collect)".into(),
        ));
    }
    let ds = Dataset::open(&cfg.data)?;
    // A 360° dataset makes the paper's square planar views: the network takes those.
    if arch.input.width != arch.input.height {
        return Err(TrainError::Config(format!(
            "a 360° dataset makes square views; the network takes {}",
            arch.input.describe()
        )));
    }
    arch.input = crate::model::arch::InputGeometry::pano(arch.input.width, cfg.generator.fov_deg);
    Ok(Data::Stream(ds))
}

/// The validation loss of `net`: held-out train sources (and val sources), no augmentation,
/// fixed angles.
fn validate(
    cfg: &TrainConfig,
    data: &Data,
    gen: &GeneratorConfig,
    net: &ArchNet,
    map: &HeadingMap,
    ck: &mut Checkpoint,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Option<f64>, TrainError> {
    let mut vg = gen.clone();
    vg.augment = Augment::off();
    vg.epoch = 0;
    vg.shuffle_buffer = 0;
    let (vp, vt, vskip) = match data {
        Data::Stream(ds) => evaluate_stream(
            net,
            SampleStream::spawn(ds, Subset::Val, &vg)?,
            cfg.max_val_samples,
            false,
        )?,
        Data::Views(v) => {
            let (p, t) = evaluate_batches(net, v.fixed(&v.val, cfg.max_val_samples))?;
            (p, t, Vec::new())
        }
    };
    note_skipped(&mut ck.skipped, &vskip, progress);
    Ok(loss_of(map, &vp, &vt))
}

/// A resumed run may validate on other data than the run that wrote its checkpoint (more
/// view sets, a DAgger round's collection): the best weights so far are measured again on
/// this run's validation set, so that the epochs to come are compared with them on the same
/// pictures, not with a loss from other ones (which would keep stale weights, or drop good
/// ones). On the same data this gives the same loss again.
fn remeasure_best(
    cfg: &TrainConfig,
    arch: &Arch,
    data: &Data,
    gen: &GeneratorConfig,
    ck: &mut Checkpoint,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(), TrainError> {
    let Some((old, state)) = ck.best.take() else {
        return Ok(());
    };
    let mut best = ArchNet::init(arch, cfg.seed)?;
    best.load_state(&state)?;
    let now = validate(cfg, data, gen, &best, &arch.heading_map(), ck, progress)?;
    // Without validation data the criterion is the training loss of the epoch it came from.
    let loss = now.unwrap_or(old);
    if (loss - old).abs() > 1e-9 * old.abs().max(1.0) {
        progress(&Progress::Note(format!(
            "best weights so far: validation loss {loss:.4} on this run's validation set ({old:.4} on the checkpoint's)"
        )));
    }
    ck.best = Some((loss, state));
    Ok(())
}

/// A fresh checkpoint, or with `--resume` the one in the output directory (which must be for
/// this network, seed and recipe; its weights are loaded into `net`).
fn start_checkpoint(
    cfg: &TrainConfig,
    arch: &Arch,
    net: &mut ArchNet,
    ckpt_path: &Path,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Checkpoint, TrainError> {
    let r = &cfg.recipe;
    if !(cfg.resume && ckpt_path.exists()) {
        return Ok(Checkpoint {
            arch: arch.clone(),
            recipe: r.clone(),
            seed: cfg.seed,
            epochs_done: 0,
            net: net.state()?,
            opt: OptState::new(r.optimiser),
            best: None,
            bad_epochs: 0,
            history: Vec::new(),
            skipped: Vec::new(),
            cycle: None,
        });
    }
    let text = std::fs::read_to_string(ckpt_path).map_err(|e| TrainError::io(ckpt_path, e))?;
    let old: Checkpoint = serde_json::from_str(&text)
        .map_err(|e| TrainError::Checkpoint(format!("{}: {e}", ckpt_path.display())))?;
    if old.arch != *arch || old.seed != cfg.seed || old.recipe.name != r.name {
        return Err(TrainError::Checkpoint(format!(
            "{} is for network {} seed {} recipe {}, not this run",
            ckpt_path.display(),
            old.arch.name,
            old.seed,
            old.recipe.name
        )));
    }
    net.load_state(&old.net)?;
    progress(&Progress::Note(format!(
        "resuming {} after epoch {}",
        ckpt_path.display(),
        old.epochs_done
    )));
    Ok(Checkpoint {
        recipe: r.clone(),
        ..old
    })
}

/// One epoch of optimiser steps over a fresh pass of the data (new angles and augmentations).
fn train_epoch(
    cfg: &TrainConfig,
    data: &Data,
    gen: &GeneratorConfig,
    (epoch, cycle, samples_per_epoch): (usize, (usize, usize), Option<u64>),
    (net, ck, step_seed): (&mut ArchNet, &mut Checkpoint, &mut u64),
    progress: &mut dyn FnMut(&Progress),
) -> Result<EpochRun, TrainError> {
    let r = &cfg.recipe;
    // The epoch's length in samples, for the step-by-step schedule.
    let epoch_len = match data {
        Data::Views(v) => {
            let n = v.train.len() as u64;
            Some(
                cfg.max_steps_per_epoch
                    .map_or(n, |m| n.min((m * r.batch) as u64)),
            )
        }
        Data::Stream(_) => samples_per_epoch,
    };
    let mut g = gen.clone();
    g.epoch = epoch as u64;
    g.augment = if r.augment {
        Augment::default()
    } else {
        Augment::off()
    };
    let mut stream_batches = None;
    let mut batches: Box<dyn Iterator<Item = Batch> + '_> = match data {
        Data::Stream(ds) => {
            let b = stream_batches
                .insert(SampleStream::spawn(ds, Subset::Train, &g)?.batches(r.batch, false));
            Box::new(b.by_ref())
        }
        Data::Views(v) => {
            let aug = if r.augment {
                cfg.flight_augment
            } else {
                crate::viewset::FlightAugment::OFF
            };
            Box::new(v.epoch(cfg.seed, epoch as u64, r.batch, aug))
        }
    };
    let t0 = Instant::now();
    let (mut loss_sum, mut seen, mut steps) = (0.0f64, 0u64, 0usize);
    let mut last_print = Instant::now();
    let last_val = ck.history.last().and_then(|h| h.val_loss);
    for batch in batches.by_ref() {
        if cfg.max_steps_per_epoch.is_some_and(|m| steps >= m) {
            break;
        }
        *step_seed = step_seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let StepOutput {
            loss,
            grads,
            bn: stats,
        } = grad_step(net, &batch, cfg.threads, *step_seed, r.beyond_edge_weight)?;
        if !loss.is_finite() {
            return Err(TrainError::Config(format!(
                "the loss diverged (epoch {epoch}, step {steps}); lower the learning rate"
            )));
        }
        let frac = epoch_len.map_or(0.0, |n| seen as f64 / n.max(1) as f64);
        ck.opt
            .step(net.vars_mut(), &grads, r.lr_at(epoch, frac, cycle))?;
        net.update_bn(&stats);
        loss_sum += loss * batch.n as f64;
        seen += batch.n as u64;
        steps += 1;
        if last_print.elapsed().as_secs_f64() >= 2.0 {
            last_print = Instant::now();
            let rate = seen as f64 / t0.elapsed().as_secs_f64().max(1e-9);
            let eta_s = samples_per_epoch.map(|spe| {
                let left = spe.saturating_sub(seen) + spe * (r.epochs - epoch - 1) as u64;
                left as f64 / rate.max(1e-9)
            });
            progress(&Progress::Step {
                epoch,
                epochs: r.epochs,
                step: steps,
                loss: loss_sum / seen.max(1) as f64,
                val: last_val,
                samples_per_s: rate,
                eta_s,
            });
        }
    }
    drop(batches);
    if let Some(b) = &stream_batches {
        note_skipped(&mut ck.skipped, &b.report().skipped, progress);
    }
    if seen == 0 {
        return Err(TrainError::Config(format!(
            "{} yielded no training samples (no usable train sources?)",
            cfg.data.display()
        )));
    }
    Ok(EpochRun {
        loss: loss_sum / seen as f64,
        seen,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Records an epoch: its figures, the best weights so far (by validation loss, else training
/// loss), the checkpoint on disk and the training curves.
fn end_epoch(
    cfg: &TrainConfig,
    arch: &Arch,
    net: &ArchNet,
    ck: &mut Checkpoint,
    rec: EpochRecord,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(), TrainError> {
    let r = &cfg.recipe;
    let (epoch, lr, train_loss, val_loss, seen, secs) = (
        rec.epoch,
        rec.lr,
        rec.train_loss,
        rec.val_loss,
        rec.samples,
        rec.seconds,
    );
    ck.history.push(rec);
    let crit = val_loss.unwrap_or(train_loss);
    if ck.best.as_ref().is_none_or(|(b, _)| crit < *b) {
        ck.best = Some((crit, net.state()?));
        ck.bad_epochs = 0;
    } else {
        ck.bad_epochs += 1;
    }
    ck.epochs_done = epoch + 1;
    ck.net = net.state()?;
    write_json(&cfg.out.join("checkpoint.json"), ck)?;
    if let Err(e) = crate::plot::write_training_curves(
        &cfg.out.join("curves.png"),
        &arch.name,
        ck.history
            .iter()
            .map(|h| (h.epoch, h.train_loss, h.val_loss)),
    ) {
        progress(&Progress::Note(format!("training curves not drawn: {e}")));
    }
    let left = (r.epochs - epoch - 1) as f64 * secs;
    progress(&Progress::Epoch {
        epoch,
        epochs: r.epochs,
        train_loss,
        val_loss,
        lr,
        samples: seen,
        samples_per_s: seen as f64 / secs.max(1e-9),
        eta_s: left,
    });
    Ok(())
}

/// Test metrics with the trainer's own forward (drone-only test sources, no augmentation), when
/// asked for and the data has a test split.
fn test_metrics(
    cfg: &TrainConfig,
    net: &ArchNet,
    data: &Data,
    gen: &GeneratorConfig,
    ck: &mut Checkpoint,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(Option<RegressionMetrics>, Option<ClassMetrics>), TrainError> {
    let has_test = match data {
        Data::Stream(ds) => ds
            .sources()
            .iter()
            .any(|s| s.split == crate::dataset::Split::Test),
        Data::Views(v) => !v.test.is_empty(),
    };
    if !(cfg.test && has_test) {
        return Ok((None, None));
    }
    let mut tg = gen.clone();
    tg.augment = Augment::off();
    tg.epoch = 0;
    // The same test samples as `tello-yaw eval` (seed 0), whatever the training seed.
    tg.seed = crate::eval::EvalConfig::default().generator.seed;
    tg.shuffle_buffer = 0;
    let (p, t, tskip) = match data {
        Data::Stream(ds) => evaluate_stream(
            net,
            SampleStream::spawn(ds, Subset::Test, &tg)?,
            usize::MAX,
            true,
        )?,
        Data::Views(v) => {
            let (p, t) = evaluate_batches(net, v.fixed(&v.test, usize::MAX))?;
            (p, t, Vec::new())
        }
    };
    note_skipped(&mut ck.skipped, &tskip, progress);
    if t.is_empty() {
        return Ok((None, None));
    }
    let map = net.arch().heading_map();
    Ok(match map.head() {
        Head::Class3 { beta_deg } => {
            let pred_class: Vec<usize> = p
                .chunks(3)
                .map(|c| (0..3).max_by(|&a, &b| c[a].total_cmp(&c[b])).unwrap_or(1))
                .collect();
            let classes = ClassMetrics::from_classes(
                &pred_class,
                &t.iter().map(|y| class_of(*y, beta_deg)).collect::<Vec<_>>(),
                beta_deg,
            );
            (None, Some(classes))
        }
        Head::Regression { .. } | Head::Bins { .. } => {
            let y = decoded_y(&map, &p);
            (
                Some(regression_metrics(&y, &t)),
                Some(class_metrics(&y, &t, cfg.beta_deg)),
            )
        }
    })
}

/// The training data as the sidecar's provenance tells it.
fn describe_data(cfg: &TrainConfig, data: &Data, gen: &GeneratorConfig) -> String {
    match data {
        Data::Stream(ds) => format!(
            "{} ({} sources; generator: {} views/frame, back views {}, back mapping {}, \
             frame step {})",
            cfg.data.display(),
            ds.sources().len(),
            gen.views_per_frame,
            gen.back_views,
            gen.back_mapping.as_str(),
            gen.frame_step
        ),
        Data::Views(v) => format!(
            "view sets at the flight geometry ({}, visible-target labels): {}{} ({} sets, {} \
             train / {} val / {} test pictures; augmentation {:?})",
            v.geometry.describe(),
            cfg.data.display(),
            cfg.extra_data
                .iter()
                .map(|d| format!(" + {}", d.display()))
                .collect::<String>(),
            v.sets(),
            v.train.len(),
            v.val.len(),
            v.test.len(),
            cfg.flight_augment
        ),
    }
}

/// Writes the weights, the ONNX model with its filled-in sidecar (data described as given;
/// `label_range`: trained on view sets whose labels' target lay this far along the route),
/// and the run's summary.
fn export(
    cfg: &TrainConfig,
    net: &ArchNet,
    ck: &Checkpoint,
    (described, label_range): (String, Option<f32>),
    early_stopped: bool,
    (test, test_class3): (Option<RegressionMetrics>, Option<ClassMetrics>),
) -> Result<RunSummary, TrainError> {
    let r = &cfg.recipe;
    let arch = net.arch();
    let weights = net.to_weights()?;
    let weights_path = cfg.out.join("weights.json");
    write_json(&weights_path, &weights)?;
    let path = cfg.out.join("yaw.onnx");
    let mut c = ModelContract::for_arch(arch, String::new());
    c.input.normalisation = ModelContract::paper_defaults(String::new())
        .input
        .normalisation;
    c.trained = true;
    c.label_target_range_cm = label_range;
    let views = label_range.is_some();
    c.provenance = Provenance {
        data: Some(described),
        recipe: Some(format!(
            "{}; network {}; {} epochs run{}",
            r.describe_for(views),
            arch.name,
            ck.epochs_done,
            if early_stopped { " (early stop)" } else { "" }
        )),
        seed: Some(cfg.seed),
        commit: git_commit(),
        created: Some("tello-yaw train".into()),
    };
    if let Some((b, _)) = &ck.best {
        c.metrics.insert("val_loss".into(), *b);
    }
    if let Some(m) = &test {
        m.insert_into(&mut c.metrics, "test_");
    }
    if let Some(m) = &test_class3 {
        c.metrics.insert("test_class3_accuracy".into(), m.accuracy);
    }
    crate::model::arch_onnx::write_arch_model(&path, arch, &weights, c)?;
    let summary = RunSummary {
        variant: arch.name.clone(),
        arch: arch.clone(),
        seed: cfg.seed,
        recipe: r.clone(),
        history: ck.history.clone(),
        best_val_loss: ck.best.as_ref().map(|b| b.0),
        early_stopped,
        test,
        test_class3,
        model: Some(path),
        weights: weights_path,
        skipped: ck.skipped.clone(),
    };
    let sum_path = cfg.out.join("summary.json");
    let text = serde_json::to_string_pretty(&summary)
        .map_err(|e| TrainError::Checkpoint(e.to_string()))?;
    std::fs::write(&sum_path, text + "\n").map_err(|e| TrainError::io(&sum_path, e))?;
    Ok(summary)
}
