//! The dynamic view/label generator (paper IV-D/E) and its streaming shell.
//!
//! Per source frame: `views_per_frame` views with θ ~ U[30°, 150°] (label t = θ) and, for drone
//! sources, as many again with θ ~ U[210°, 330°] relabelled by the [`BackMapping`]; each view is
//! projected (level pitch, anti-aliased), flipped if the mapping says so, then augmented.
//! Randomness is derived from `(seed, epoch, source index, frame index)` only, so a run is
//! reproducible whatever the consumer does. The stream runs on one worker thread and hands samples
//! over a bounded channel: memory stays bounded by the channel, the shuffle buffer and one frame.

use crate::model::contract::Normalisation;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::augment::{apply_affine, apply_photometric, sample_affine};
use super::labels::{back_label, front_label, BackMapping, Label, BACK_RANGE, FRONT_RANGE};
use super::source::for_each_frame;
use super::{
    AffineParams, Augment, Dataset, DatasetError, Photometric, Skipped, SourceKind, Split,
};
use crate::pano::{area_resize, Panorama, RayTable, RgbImage, ViewSpec};

/// Which part of the dataset to stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Subset {
    Train,
    Val,
    Test,
}

/// How `train` sources are split into train/val.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ValSplit {
    /// Whole sources are held out (default: neighbouring frames of one video are near duplicates, so
    /// a frame-level split leaks).
    #[default]
    Sources,
    /// Each frame goes to val with probability `val_fraction` (seeded hash), closer to the paper's
    /// 90/10 split of frames.
    Frames,
}

/// Generator settings. `Default` is the paper's setup.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeneratorConfig {
    /// Front views per frame (and back views per drone frame): N = 10.
    pub views_per_frame: usize,
    /// Generate back views for drone sources.
    pub back_views: bool,
    pub back_mapping: BackMapping,
    /// Horizontal FOV of the views in degrees (90).
    pub fov_deg: f64,
    /// Side of the square samples (101).
    pub out_size: usize,
    /// `Some(600)`: extract at 600x600 and area-resize to `out_size` (the paper's route). `None`
    /// (default): sample `out_size` directly from the anti-aliasing pyramid (faster, similar result).
    pub extract_size: Option<usize>,
    /// Keep every N-th video frame (10).
    pub frame_step: u64,
    pub max_frames_per_source: Option<u64>,
    pub augment: Augment,
    pub photometric: Photometric,
    pub seed: u64,
    /// Mixed into every random draw: a new epoch gives new angles and augmentations.
    pub epoch: u64,
    /// Fraction of `train` data used for validation (0.1).
    pub val_fraction: f64,
    pub val_split: ValSplit,
    /// Capacity of the channel between the worker and the consumer, in samples.
    pub channel_capacity: usize,
    /// Samples held in the worker's shuffle buffer (0 = emit in generation order).
    pub shuffle_buffer: usize,
    /// Visit sources in a seeded random order per epoch.
    pub shuffle_sources: bool,
    /// Input normalisation of the batches, from the model contract (trained or evaluated).
    pub norm: Normalisation,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        Self {
            views_per_frame: 10,
            back_views: true,
            back_mapping: BackMapping::Rotate,
            fov_deg: 90.0,
            out_size: 101,
            extract_size: None,
            frame_step: 10,
            max_frames_per_source: None,
            augment: Augment::default(),
            photometric: Photometric::default(),
            seed: 0,
            epoch: 0,
            val_fraction: 0.1,
            val_split: ValSplit::Sources,
            channel_capacity: 256,
            shuffle_buffer: 512,
            norm: Normalisation::PAPER,
            shuffle_sources: true,
        }
    }
}

impl GeneratorConfig {
    pub fn validate(&self) -> Result<(), DatasetError> {
        let bad = |s: &str| Err(DatasetError::Config(s.to_string()));
        if self.out_size == 0 || self.out_size > 4096 {
            return bad("out_size must be in 1..=4096");
        }
        if self.extract_size.is_some_and(|e| e == 0 || e > 8192) {
            return bad("extract_size must be in 1..=8192");
        }
        if !(self.val_fraction.is_finite() && (0.0..=1.0).contains(&self.val_fraction)) {
            return bad("val_fraction must be in [0, 1]");
        }
        if self.photometric.glare_prob.is_nan() {
            return bad("glare_prob must be a number");
        }
        ViewSpec::level(self.fov_deg, self.out_size).validate()?;
        Ok(())
    }
}

/// One generated training sample.
#[derive(Debug, Clone)]
pub struct Sample {
    /// `out_size x out_size` RGB.
    pub image: RgbImage,
    /// Normalised label y = (t - 90°)/60° ∈ [-1, 1].
    pub label_y: f32,
    /// Label t in degrees.
    pub label_deg: f32,
    /// Extraction angle θ in degrees (90° = heading, clockwise).
    pub theta_deg: f32,
    /// Yaw actually used on the equirect (θ - 90° + the source's yaw offset), degrees.
    pub yaw_deg: f32,
    /// The view was flipped horizontally (mirror mapping).
    pub flipped: bool,
    pub back: bool,
    pub affine: AffineParams,
    pub source_id: Arc<str>,
    pub scenario: Arc<str>,
    pub kind: SourceKind,
    pub frame_index: u64,
}

/// One view to extract: its label and the yaw on the equirect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewPlan {
    pub label: Label,
    pub yaw_deg: f64,
}

/// splitmix64: decorrelates the seed components.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The RNG of one frame.
pub fn frame_rng(seed: u64, epoch: u64, source: usize, frame: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix(mix(mix(seed) ^ epoch) ^ source as u64) ^ mix(frame))
}

/// Draws the views of one frame: N front views, then (drone, `back_views`) N back views.
pub fn plan_views<R: Rng>(
    cfg: &GeneratorConfig,
    kind: SourceKind,
    yaw_offset_deg: f64,
    rng: &mut R,
) -> Vec<ViewPlan> {
    let mut out = Vec::new();
    let yaw = |theta: f64| yaw_offset_deg + theta - 90.0;
    for _ in 0..cfg.views_per_frame {
        let th = rng.gen_range(FRONT_RANGE.0..=FRONT_RANGE.1);
        out.push(ViewPlan {
            label: front_label(th),
            yaw_deg: yaw(th),
        });
    }
    if cfg.back_views && kind == SourceKind::Drone {
        for _ in 0..cfg.views_per_frame {
            let th = rng.gen_range(BACK_RANGE.0..=BACK_RANGE.1);
            out.push(ViewPlan {
                label: back_label(th, cfg.back_mapping),
                yaw_deg: yaw(th),
            });
        }
    }
    out
}

/// Projection settings shared by all frames of a run (one ray table).
#[derive(Debug, Clone)]
pub struct ViewRenderer {
    table: RayTable,
    out_size: usize,
}

impl ViewRenderer {
    pub fn new(cfg: &GeneratorConfig) -> Result<Self, DatasetError> {
        cfg.validate()?;
        let extract = cfg.extract_size.unwrap_or(cfg.out_size);
        let table = RayTable::new(&ViewSpec::level(cfg.fov_deg, extract))?;
        Ok(Self {
            table,
            out_size: cfg.out_size,
        })
    }

    /// Extracts the (anti-aliased) view at `yaw_deg`, area-resized to `out_size` when extracted
    /// larger, and flipped if `flip`.
    pub fn render(&self, pano: &mut Panorama, yaw_deg: f64, flip: bool) -> RgbImage {
        let mut v = pano.view(&self.table, yaw_deg);
        if v.width() != self.out_size {
            // Sizes were validated; on the impossible failure keep the unresized view.
            if let Ok(r) = area_resize(&v, self.out_size, self.out_size) {
                v = r;
            }
        }
        if flip {
            v.flip_horizontal();
        }
        v
    }
}

/// Meta data of the source a frame comes from.
#[derive(Debug, Clone)]
pub struct FrameSource {
    pub index: usize,
    pub id: Arc<str>,
    pub scenario: Arc<str>,
    pub kind: SourceKind,
    pub yaw_offset_deg: f64,
}

/// All samples of one frame (pure and deterministic in `(cfg.seed, cfg.epoch, source, frame)`).
pub fn generate_frame(
    pano: &mut Panorama,
    src: &FrameSource,
    frame_index: u64,
    cfg: &GeneratorConfig,
    renderer: &ViewRenderer,
) -> Vec<Sample> {
    let mut rng = frame_rng(cfg.seed, cfg.epoch, src.index, frame_index);
    let plans = plan_views(cfg, src.kind, src.yaw_offset_deg, &mut rng);
    plans
        .into_iter()
        .map(|p| {
            let view = renderer.render(pano, p.yaw_deg, p.label.flip);
            let affine = sample_affine(&cfg.augment, cfg.out_size, &mut rng);
            let mut image = apply_affine(&view, &affine);
            apply_photometric(&mut image, &cfg.photometric, &mut rng);
            Sample {
                image,
                label_y: p.label.y as f32,
                label_deg: p.label.label_deg as f32,
                theta_deg: p.label.theta_deg as f32,
                yaw_deg: p.yaw_deg as f32,
                flipped: p.label.flip,
                back: p.label.back,
                affine,
                source_id: src.id.clone(),
                scenario: src.scenario.clone(),
                kind: src.kind,
                frame_index,
            }
        })
        .collect()
}

/// Counters of a stream, readable while it runs and after it ends.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StreamReport {
    pub sources_total: usize,
    pub sources_done: usize,
    pub frames: u64,
    pub samples: u64,
    /// Frames FFmpeg failed on inside otherwise readable videos.
    pub frame_errors: u64,
    pub skipped: Vec<Skipped>,
    /// The worker finished (all sources visited, or the consumer hung up).
    pub finished: bool,
}

/// Streaming samples of one subset: `Iterator<Item = Sample>`. Dropping it stops the worker.
pub struct SampleStream {
    norm: Normalisation,
    rx: Option<Receiver<Sample>>,
    handle: Option<JoinHandle<()>>,
    report: Arc<Mutex<StreamReport>>,
}

impl std::fmt::Debug for SampleStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SampleStream")
            .field("report", &self.report())
            .finish_non_exhaustive()
    }
}

impl Iterator for SampleStream {
    type Item = Sample;
    fn next(&mut self) -> Option<Sample> {
        self.rx.as_ref()?.recv().ok()
    }
}

impl Drop for SampleStream {
    fn drop(&mut self) {
        self.rx.take(); // the worker's next send fails and it stops
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl SampleStream {
    /// Starts the worker for `subset` of `dataset`.
    pub fn spawn(
        dataset: &Dataset,
        subset: Subset,
        cfg: &GeneratorConfig,
    ) -> Result<Self, DatasetError> {
        let renderer = ViewRenderer::new(cfg)?;
        let holdout = dataset.val_holdout(cfg.seed, cfg.val_fraction);
        let mut picked = Vec::new();
        for (i, s) in dataset.sources().iter().enumerate() {
            let use_it = match (subset, s.split) {
                (Subset::Test, Split::Test) => true,
                (Subset::Val, Split::Val) => true,
                (Subset::Val, Split::Train) => match cfg.val_split {
                    ValSplit::Sources => holdout.contains(&i),
                    ValSplit::Frames => true,
                },
                (Subset::Train, Split::Train) => match cfg.val_split {
                    ValSplit::Sources => !holdout.contains(&i),
                    ValSplit::Frames => true,
                },
                _ => false,
            };
            if use_it {
                picked.push(i);
            }
        }
        let report = Arc::new(Mutex::new(StreamReport {
            sources_total: picked.len(),
            ..StreamReport::default()
        }));
        let (tx, rx) = sync_channel(cfg.channel_capacity.max(1));
        let ds = dataset.clone();
        let norm = cfg.norm;
        let cfg = cfg.clone();
        let rep = report.clone();
        let handle = std::thread::Builder::new()
            .name("dataset-gen".into())
            .spawn(move || worker(&ds, picked, subset, &cfg, &renderer, &tx, &rep))
            .map_err(|e| DatasetError::Config(format!("cannot start the generator thread: {e}")))?;
        Ok(Self {
            rx: Some(rx),
            norm,
            handle: Some(handle),
            report,
        })
    }

    /// A snapshot of the counters and the skipped sources.
    pub fn report(&self) -> StreamReport {
        self.report.lock().map(|r| r.clone()).unwrap_or_default()
    }

    /// Groups the samples into batches of `size` (the last one may be smaller unless `drop_last`).
    /// The normalisation its batches use ([`GeneratorConfig::norm`]).
    pub fn norm(&self) -> Normalisation {
        self.norm
    }

    pub fn batches(self, size: usize, drop_last: bool) -> Batches {
        Batches {
            stream: self,
            size: size.max(1),
            drop_last,
        }
    }
}

/// Is frame `(source, frame)` in the validation part under a frame-level split?
fn frame_is_val(seed: u64, source: usize, frame: u64, frac: f64) -> bool {
    let h = mix(mix(seed ^ 0x0056_414c) ^ source as u64) ^ mix(frame.wrapping_add(1));
    (mix(h) >> 11) as f64 / (1u64 << 53) as f64 <= frac && frac > 0.0
}

fn worker(
    ds: &Dataset,
    mut picked: Vec<usize>,
    subset: Subset,
    cfg: &GeneratorConfig,
    renderer: &ViewRenderer,
    tx: &SyncSender<Sample>,
    report: &Mutex<StreamReport>,
) {
    let update = |f: &mut dyn FnMut(&mut StreamReport)| {
        if let Ok(mut r) = report.lock() {
            f(&mut r);
        }
    };
    let mut shuf = ChaCha8Rng::seed_from_u64(mix(cfg.seed ^ 0x5348_5546) ^ mix(cfg.epoch));
    if cfg.shuffle_sources {
        picked.shuffle(&mut shuf);
    }
    let mut buffer: Vec<Sample> = Vec::new();
    let mut alive = true;
    for si in picked {
        let Some(entry) = ds.sources().get(si) else {
            continue;
        };
        let path = ds.resolve(entry);
        let src = FrameSource {
            index: si,
            id: Arc::from(entry.id()),
            scenario: Arc::from(entry.scenario.as_str()),
            kind: entry.kind,
            yaw_offset_deg: entry.yaw_offset_deg,
        };
        let frame_filter = |fi: u64| -> bool {
            if cfg.val_split != ValSplit::Frames || entry.split != Split::Train {
                return true;
            }
            let is_val = frame_is_val(cfg.seed, si, fi, cfg.val_fraction);
            match subset {
                Subset::Val => is_val,
                _ => !is_val,
            }
        };
        let res = for_each_frame(
            &path,
            cfg.frame_step,
            cfg.max_frames_per_source,
            |fi, img| {
                if !frame_filter(fi) {
                    return true;
                }
                let mut pano = match Panorama::new(img) {
                    Ok(p) => p,
                    Err(e) => {
                        update(&mut |r| {
                            r.skipped.push(Skipped {
                                path: path.clone(),
                                frame: Some(fi),
                                reason: crate::exit::causes(&e),
                            })
                        });
                        return true;
                    }
                };
                let samples = generate_frame(&mut pano, &src, fi, cfg, renderer);
                let n = samples.len() as u64;
                for s in samples {
                    let out = if cfg.shuffle_buffer > 0 {
                        buffer.push(s);
                        if buffer.len() > cfg.shuffle_buffer {
                            let k = shuf.gen_range(0..buffer.len());
                            Some(buffer.swap_remove(k))
                        } else {
                            None
                        }
                    } else {
                        Some(s)
                    };
                    if let Some(s) = out {
                        if tx.send(s).is_err() {
                            alive = false;
                            return false;
                        }
                    }
                }
                update(&mut |r| {
                    r.frames += 1;
                    r.samples += n;
                });
                true
            },
        );
        match res {
            Ok(stats) => update(&mut |r| {
                r.frame_errors += stats.errors;
                r.sources_done += 1;
            }),
            Err(e) => update(&mut |r| {
                r.sources_done += 1;
                r.skipped.push(Skipped {
                    path: path.clone(),
                    frame: None,
                    reason: crate::exit::causes(&e),
                })
            }),
        }
        if !alive {
            break;
        }
    }
    if alive {
        buffer.shuffle(&mut shuf);
        for s in buffer {
            if tx.send(s).is_err() {
                break;
            }
        }
    }
    update(&mut |r| r.finished = true);
}

/// A batch as the network wants it: f32 NCHW normalised as the model contract says (the
/// paper's `x/127.5 - 1`, in [-1, 1]), labels y.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub n: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    /// `n·c·h·w` values, NCHW.
    pub data: Vec<f32>,
    pub labels: Vec<f32>,
    pub theta_deg: Vec<f32>,
    pub source_ids: Vec<Arc<str>>,
    pub scenarios: Vec<Arc<str>>,
}

/// Appends `img` as CHW f32, normalised by `norm`, to `out`.
pub fn image_to_chw(img: &RgbImage, norm: Normalisation, out: &mut Vec<f32>) {
    let px = img.data();
    for c in 0..3 {
        out.extend(
            px.iter()
                .skip(c)
                .step_by(3)
                .map(|&v| norm.apply(f32::from(v))),
        );
    }
}

impl Batch {
    /// Stacks samples of equal size, normalised by `norm` (the model contract's).
    pub fn from_samples(samples: &[Sample], norm: Normalisation) -> Result<Self, DatasetError> {
        let Some(first) = samples.first() else {
            return Err(DatasetError::Config("empty batch".into()));
        };
        let (h, w) = (first.image.height(), first.image.width());
        let mut data = Vec::with_capacity(samples.len() * 3 * h * w);
        for s in samples {
            if s.image.width() != w || s.image.height() != h {
                return Err(DatasetError::Config(
                    "samples of different sizes in one batch".into(),
                ));
            }
            image_to_chw(&s.image, norm, &mut data);
        }
        Ok(Self {
            n: samples.len(),
            c: 3,
            h,
            w,
            data,
            labels: samples.iter().map(|s| s.label_y).collect(),
            theta_deg: samples.iter().map(|s| s.theta_deg).collect(),
            source_ids: samples.iter().map(|s| s.source_id.clone()).collect(),
            scenarios: samples.iter().map(|s| s.scenario.clone()).collect(),
        })
    }
}

/// Batches over a [`SampleStream`].
#[derive(Debug)]
pub struct Batches {
    stream: SampleStream,
    size: usize,
    drop_last: bool,
}

impl Batches {
    pub fn report(&self) -> StreamReport {
        self.stream.report()
    }
}

impl Iterator for Batches {
    type Item = Batch;
    fn next(&mut self) -> Option<Batch> {
        let chunk: Vec<Sample> = self.stream.by_ref().take(self.size).collect();
        if chunk.is_empty() || (self.drop_last && chunk.len() < self.size) {
            return None;
        }
        Batch::from_samples(&chunk, self.stream.norm).ok()
    }
}
