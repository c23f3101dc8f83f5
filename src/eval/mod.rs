//! Evaluation of exported models on a dataset's test split, as in the paper: MSE, RMSE, MAE in
//! normalised units and degrees (x60), R², the three-class accuracy with its confusion matrix
//! (β configurable, default 15°), a per-scenario breakdown, a predicted-vs-target scatter PNG like
//! the paper's Fig. 3 and a Markdown table in the form of its Table II for several models.
//!
//! Models run through the flight runtime ([`crate::model::YawModel`], tract), so what is evaluated
//! is exactly what flies. Needs no trainer: available without the `train` feature.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::dataset::{Batch, Dataset, GeneratorConfig, SampleStream, Skipped, SourceKind, Subset};
use crate::model::YawModel;

/// Errors of the evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The dataset could not be read.
    #[error("dataset")]
    Dataset(#[from] crate::dataset::DatasetError),
    /// The model could not be loaded or run.
    #[error("model")]
    Model(#[from] crate::model::ModelError),
    /// Nothing to evaluate.
    #[error("{0}")]
    Empty(String),
    /// View sets made for another input geometry than the model's.
    #[error("{path}: pictures at {sets} but the model takes {model}; record view sets for it with `world record --geometry flight --arch ...`")]
    Geometry {
        /// The view set.
        path: PathBuf,
        /// The set's geometry.
        sets: String,
        /// The model's.
        model: String,
    },
    /// Drawing or writing a plot failed.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
    /// Creating the plot directory failed.
    #[error("cannot write {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Regression metrics; `_deg` values are 60x the normalised ones (degrees = 90 + 60·y).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegressionMetrics {
    /// Samples.
    pub n: usize,
    /// Mean squared error (normalised units).
    pub mse: f64,
    /// sqrt(MSE).
    pub rmse: f64,
    /// Mean absolute error.
    pub mae: f64,
    /// 1 - SS_res / SS_tot (same in both units).
    pub r2: f64,
    /// RMSE in degrees.
    pub rmse_deg: f64,
    /// MAE in degrees.
    pub mae_deg: f64,
}

/// Degrees per normalised unit.
pub const DEG_PER_UNIT: f64 = 60.0;

impl RegressionMetrics {
    /// Adds the metrics to a sidecar map with a prefix (e.g. `test_rmse_deg`).
    pub fn insert_into(&self, m: &mut BTreeMap<String, f64>, prefix: &str) {
        for (k, v) in [
            ("mse", self.mse),
            ("rmse", self.rmse),
            ("mae", self.mae),
            ("r2", self.r2),
            ("rmse_deg", self.rmse_deg),
            ("mae_deg", self.mae_deg),
            ("n", self.n as f64),
        ] {
            m.insert(format!("{prefix}{k}"), v);
        }
    }
}

/// Metrics of predictions against targets (normalised units).
pub fn regression_metrics(pred: &[f32], target: &[f32]) -> RegressionMetrics {
    let n = pred.len().min(target.len());
    let nf = n.max(1) as f64;
    let mean_t = target[..n].iter().map(|&t| f64::from(t)).sum::<f64>() / nf;
    let (mut se, mut ae, mut tot) = (0.0, 0.0, 0.0);
    for (&p, &t) in pred[..n].iter().zip(&target[..n]) {
        let d = f64::from(p) - f64::from(t);
        se += d * d;
        ae += d.abs();
        tot += (f64::from(t) - mean_t).powi(2);
    }
    let mse = se / nf;
    let mae = ae / nf;
    RegressionMetrics {
        n,
        mse,
        rmse: mse.sqrt(),
        mae,
        r2: if tot > 0.0 { 1.0 - se / tot } else { f64::NAN },
        rmse_deg: mse.sqrt() * DEG_PER_UNIT,
        mae_deg: mae * DEG_PER_UNIT,
    }
}

/// Class names, in index order.
pub const CLASSES: [&str; 3] = ["left", "straight", "right"];

/// The class of a normalised heading y: with t = 90 + 60·y, left if t - 90° < -β, straight if
/// |t - 90°| <= β, right otherwise.
pub fn class_of(y: f32, beta_deg: f64) -> usize {
    let off = f64::from(y) * DEG_PER_UNIT;
    if off < -beta_deg {
        0
    } else if off <= beta_deg {
        1
    } else {
        2
    }
}

/// Three-class accuracy and confusion matrix (`confusion[target][predicted]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassMetrics {
    /// β in degrees.
    pub beta_deg: f64,
    /// Fraction correct.
    pub accuracy: f64,
    /// Rows: target class, columns: predicted class (left, straight, right).
    pub confusion: [[u64; 3]; 3],
}

impl ClassMetrics {
    /// From class indices.
    pub fn from_classes(pred: &[usize], target: &[usize], beta_deg: f64) -> Self {
        let mut confusion = [[0u64; 3]; 3];
        let mut ok = 0u64;
        for (&p, &t) in pred.iter().zip(target) {
            confusion[t.min(2)][p.min(2)] += 1;
            ok += u64::from(p == t);
        }
        let n = pred.len().min(target.len()).max(1) as f64;
        Self {
            beta_deg,
            accuracy: ok as f64 / n,
            confusion,
        }
    }

    /// The confusion matrix as Markdown.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "| target \\ predicted (β = {}°) | left | straight | right |\n|---|---|---|---|\n",
            self.beta_deg
        );
        for (i, row) in self.confusion.iter().enumerate() {
            s.push_str(&format!(
                "| {} | {} | {} | {} |\n",
                CLASSES[i], row[0], row[1], row[2]
            ));
        }
        s
    }
}

/// Three-class metrics of regression outputs.
pub fn class_metrics(pred: &[f32], target: &[f32], beta_deg: f64) -> ClassMetrics {
    let p: Vec<usize> = pred.iter().map(|&y| class_of(y, beta_deg)).collect();
    let t: Vec<usize> = target.iter().map(|&y| class_of(y, beta_deg)).collect();
    ClassMetrics::from_classes(&p, &t, beta_deg)
}

/// Writes the predicted-vs-target scatter plot (degrees, 30..150, the diagonal and the straight
/// band 90 ± β on both axes) as a PNG.
pub fn scatter_png(
    path: &Path,
    title: &str,
    pred: &[f32],
    target: &[f32],
    beta_deg: f64,
) -> Result<(), EvalError> {
    let deg = |v: &[f32]| -> Vec<f64> {
        v.iter()
            .map(|&y| 90.0 + DEG_PER_UNIT * f64::from(y.clamp(-1.0, 1.0)))
            .collect()
    };
    let img = crate::plot::scatter(title, &deg(pred), &deg(target), beta_deg)?;
    Ok(crate::plot::save(&img, path)?)
}

/// Writes the three-class confusion matrix of `m` as a PNG.
pub fn confusion_png(path: &Path, title: &str, m: &ClassMetrics) -> Result<(), EvalError> {
    let img = crate::plot::confusion(
        &format!(
            "{title}: 3-class (β {}°), accuracy {:.3}",
            m.beta_deg, m.accuracy
        ),
        &m.confusion,
        CLASSES,
    )?;
    Ok(crate::plot::save(&img, path)?)
}

/// Evaluation settings.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    /// β of the three-class split, degrees.
    pub beta_deg: f64,
    /// The generator for the test split (augmentation off, fixed seed by default).
    pub generator: GeneratorConfig,
    /// Also count manual test sources (the paper's test set is drone-only).
    pub include_manual: bool,
    /// Write `<plots>/<model's directory>-<model stem>-scatter.png` (the directory keeps the
    /// plots of several `yaw.onnx` apart).
    pub plots: Option<PathBuf>,
    /// Average each prediction with the mirrored picture's ([`YawModel::set_mirror_average`]).
    pub mirror_average: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            beta_deg: 15.0,
            generator: GeneratorConfig {
                augment: crate::dataset::Augment::off(),
                shuffle_buffer: 0,
                ..GeneratorConfig::default()
            },
            include_manual: false,
            plots: None,
            mirror_average: false,
        }
    }
}

/// The evaluation of one model.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// The model file.
    pub model: PathBuf,
    /// Its architecture (from the sidecar).
    pub architecture: Option<String>,
    /// The dataset.
    pub data: PathBuf,
    /// Overall metrics.
    pub overall: RegressionMetrics,
    /// Three-class check.
    pub class3: ClassMetrics,
    /// Per scenario.
    pub per_scenario: BTreeMap<String, RegressionMetrics>,
    /// The scatter plot, if written.
    pub scatter: Option<PathBuf>,
    /// The three-class confusion matrix plot, if written.
    pub confusion: Option<PathBuf>,
    /// Sources or frames the generator skipped.
    pub skipped: Vec<Skipped>,
    /// View sets only: the pictures whose target lies inside the picture (|bearing| <= half
    /// the view's FOV).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inside: Option<RegressionMetrics>,
    /// View sets only: the pictures whose target lies beyond the picture's edge.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beyond_edge: Option<BeyondEdge>,
}

/// How a model does where the way on lies beyond the picture's edge: what matters there is
/// the side it turns to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BeyondEdge {
    /// Pictures.
    pub n: usize,
    /// Share of them where the predicted heading lies on the target's side of straight ahead.
    pub side_accuracy: f64,
    /// The regression metrics of these pictures.
    pub metrics: RegressionMetrics,
}

/// Splits predictions by whether the target lies inside the picture (`inside[i]`): the
/// metrics inside, and beyond the edge the metrics and the share with the right side.
pub fn visibility_split(
    pred: &[f32],
    target: &[f32],
    inside: &[bool],
) -> (Option<RegressionMetrics>, Option<BeyondEdge>) {
    let pick = |want: bool| -> (Vec<f32>, Vec<f32>) {
        pred.iter()
            .zip(target)
            .zip(inside)
            .filter(|(_, &i)| i == want)
            .map(|((p, t), _)| (*p, *t))
            .unzip()
    };
    let (pi, ti) = pick(true);
    let (pb, tb) = pick(false);
    let inside_m = (!pi.is_empty()).then(|| regression_metrics(&pi, &ti));
    let beyond = (!pb.is_empty()).then(|| {
        let right = pb
            .iter()
            .zip(&tb)
            .filter(|(p, t)| (**p > 0.0) == (**t > 0.0) && **t != 0.0)
            .count();
        BeyondEdge {
            n: pb.len(),
            side_accuracy: right as f64 / pb.len() as f64,
            metrics: regression_metrics(&pb, &tb),
        }
    });
    (inside_m, beyond)
}

/// `<parent directory>-<stem>` of a model path (just the stem without a parent), for plot names.
fn plot_name(model: &std::path::Path) -> String {
    let stem = model
        .file_stem()
        .map_or("model".into(), |s| s.to_string_lossy().into_owned());
    match model
        .parent()
        .and_then(|p| p.file_name())
        .map(|p| p.to_string_lossy())
    {
        Some(dir) if !dir.is_empty() => format!("{dir}-{stem}"),
        _ => stem,
    }
}

/// Predictions and targets of one evaluation, overall and per scenario.
struct Scored {
    pred: Vec<f32>,
    target: Vec<f32>,
    by_scn: BTreeMap<String, (Vec<f32>, Vec<f32>)>,
    skipped: Vec<Skipped>,
    /// View sets: whether each picture's target lies inside it.
    inside: Option<Vec<bool>>,
}

impl Scored {
    /// The metrics, the scatter plot (when asked for) and the report.
    fn report(
        self,
        cfg: &EvalConfig,
        model: &Path,
        data: &Path,
        architecture: Option<String>,
    ) -> Result<EvalReport, EvalError> {
        let class3 = class_metrics(&self.pred, &self.target, cfg.beta_deg);
        let (scatter, confusion) = write_plots(cfg, model, &self.pred, &self.target, &class3)?;
        let (inside, beyond_edge) = match &self.inside {
            Some(v) => visibility_split(&self.pred, &self.target, v),
            None => (None, None),
        };
        Ok(EvalReport {
            model: model.to_path_buf(),
            architecture,
            data: data.to_path_buf(),
            overall: regression_metrics(&self.pred, &self.target),
            class3,
            per_scenario: self
                .by_scn
                .into_iter()
                .map(|(k, (p, t))| (k, regression_metrics(&p, &t)))
                .collect(),
            scatter,
            confusion,
            skipped: self.skipped,
            inside,
            beyond_edge,
        })
    }
}

/// The scatter plot and the confusion matrix of `cfg.plots`, if asked for.
fn write_plots(
    cfg: &EvalConfig,
    model: &Path,
    pred: &[f32],
    target: &[f32],
    class3: &ClassMetrics,
) -> Result<(Option<PathBuf>, Option<PathBuf>), EvalError> {
    let Some(dir) = &cfg.plots else {
        return Ok((None, None));
    };
    std::fs::create_dir_all(dir).map_err(|e| EvalError::Write {
        path: dir.clone(),
        reason: e.to_string(),
    })?;
    let name = plot_name(model);
    let scatter = dir.join(format!("{name}-scatter.png"));
    let title = format!("{name}: predicted vs target");
    scatter_png(&scatter, &title, pred, target, cfg.beta_deg)?;
    let confusion = dir.join(format!("{name}-confusion.png"));
    confusion_png(&confusion, &name, class3)?;
    Ok((Some(scatter), Some(confusion)))
}

/// Runs `model` over the test-split view sets in `data` (all sets when none is marked test):
/// pictures at the flight geometry, labels from the visible target through the model's own
/// contract (`y = -bearing / degrees_scale`, clipped to the output range).
fn evaluate_views(
    model: &Path,
    data: &Path,
    cfg: &EvalConfig,
    progress: &dyn Fn(u64, Option<u64>),
) -> Result<EvalReport, EvalError> {
    use crate::viewset::{find_view_sets, ViewSet};
    let mut m = YawModel::load(model)?;
    m.set_mirror_average(cfg.mirror_average);
    let c = m.contract().contract.clone();
    let arch = m.contract().arch.clone();
    let map = arch.heading_map();
    let mut sets = Vec::new();
    for p in find_view_sets(data) {
        let s = ViewSet::load(&p).map_err(|e| EvalError::Empty(e.to_string()))?;
        sets.push((p, s));
    }
    if sets.iter().any(|(_, s)| s.meta.split == "test") {
        sets.retain(|(_, s)| s.meta.split == "test");
    }
    let (mut pred, mut target) = (Vec::new(), Vec::new());
    let mut inside = Vec::new();
    let mut by_scn: BTreeMap<String, (Vec<f32>, Vec<f32>)> = BTreeMap::new();
    let skipped = Vec::new();
    let total: u64 = sets.iter().map(|(_, s)| s.len() as u64).sum();
    let mut done = 0u64;
    for (path, s) in &sets {
        let g = s.meta.geometry();
        if !g.same_picture(&arch.input) {
            return Err(EvalError::Geometry {
                path: path.clone(),
                sets: g.describe(),
                model: arch.input.describe(),
            });
        }
        let scn = format!(
            "{}-{}",
            s.meta.family,
            s.meta.records.first().map_or(0, |r| r.world)
        );
        for (k, rec) in s.meta.records.iter().enumerate() {
            let Some(px) = s.picture(k) else { continue };
            let x = crate::model::preprocess::stack_to_values(px, &g, c.input.normalisation)?;
            let p = m.predict(&x)?.y;
            let t = map.regression_target(90.0 - f64::from(rec.bearing_deg));
            inside.push(f64::from(rec.bearing_deg.abs()) <= g.view_fov_deg / 2.0);
            pred.push(p);
            target.push(t);
            let e = by_scn.entry(scn.clone()).or_default();
            e.0.push(p);
            e.1.push(t);
            done += 1;
            progress(done, Some(total));
        }
    }
    if pred.is_empty() {
        return Err(EvalError::Empty(format!(
            "{}: no usable view sets at the model's geometry",
            data.display()
        )));
    }
    let scored = Scored {
        pred,
        target,
        by_scn,
        skipped,
        inside: Some(inside),
    };
    scored.report(cfg, model, data, Some(arch.name.clone()))
}

/// Runs `model` over the test split of `data`.
pub fn evaluate_model(
    model: &Path,
    data: &Path,
    cfg: &EvalConfig,
) -> Result<EvalReport, EvalError> {
    evaluate_model_with_progress(model, data, cfg, &|_, _| {})
}

/// [`evaluate_model`], calling `progress(pictures done, total if known)` after each picture.
pub fn evaluate_model_with_progress(
    model: &Path,
    data: &Path,
    cfg: &EvalConfig,
    progress: &dyn Fn(u64, Option<u64>),
) -> Result<EvalReport, EvalError> {
    if crate::viewset::has_view_sets(data) {
        return evaluate_views(model, data, cfg, progress);
    }
    let ds = Dataset::open(data)?;
    let mut m = YawModel::load(model)?;
    m.set_mirror_average(cfg.mirror_average);
    // Test views at the FOV the model was trained on (its sidecar's `view_fov_deg`).
    let mut gen = cfg.generator.clone();
    gen.fov_deg = m.contract().contract.view_fov_deg;
    // The same normalisation as in flight: the contract's.
    gen.norm = m.contract().contract.input.normalisation;
    let norm = gen.norm;
    let stream = SampleStream::spawn(&ds, Subset::Test, &gen)?;
    let (mut pred, mut target) = (Vec::new(), Vec::new());
    let mut by_scn: BTreeMap<String, (Vec<f32>, Vec<f32>)> = BTreeMap::new();
    let mut stream = stream;
    for s in stream.by_ref() {
        if !cfg.include_manual && s.kind != SourceKind::Drone {
            continue;
        }
        let b = Batch::from_samples(std::slice::from_ref(&s), norm)?;
        let p = m.predict(&b.data)?.y_raw;
        pred.push(p);
        target.push(s.label_y);
        let e = by_scn.entry(s.scenario.to_string()).or_default();
        e.0.push(p);
        e.1.push(s.label_y);
        progress(pred.len() as u64, None);
    }
    let skipped = stream.report().skipped;
    if pred.is_empty() {
        return Err(EvalError::Empty(format!(
            "{}: the test split yielded no {}samples (mark sources \"split\": \"test\")",
            data.display(),
            if cfg.include_manual { "" } else { "drone " }
        )));
    }
    let scored = Scored {
        pred,
        target,
        by_scn,
        skipped,
        inside: None,
    };
    scored.report(cfg, model, data, Some(m.contract().arch.name.clone()))
}

/// One model's report as Markdown.
pub fn report_markdown(r: &EvalReport) -> String {
    let o = &r.overall;
    let mut s = format!(
        "## {} ({})\n\n{} test samples from {}\n\n| metric | normalised | degrees |\n|---|---|---|\n\
         | MSE | {:.4} | {:.1} |\n| RMSE | {:.4} | {:.2} |\n| MAE | {:.4} | {:.2} |\n| R² | {:.4} | {:.4} |\n\n\
         Three-class accuracy: {:.4}\n\n{}\n| scenario | n | RMSE° | MAE° | R² |\n|---|---|---|---|---|\n",
        r.model.display(),
        r.architecture.as_deref().unwrap_or("?"),
        o.n,
        r.data.display(),
        o.mse,
        o.mse * DEG_PER_UNIT * DEG_PER_UNIT,
        o.rmse,
        o.rmse_deg,
        o.mae,
        o.mae_deg,
        o.r2,
        o.r2,
        r.class3.accuracy,
        r.class3.markdown()
    );
    for (k, m) in &r.per_scenario {
        s.push_str(&format!(
            "| {} | {} | {:.2} | {:.2} | {:.4} |\n",
            if k.is_empty() { "(none)" } else { k },
            m.n,
            m.rmse_deg,
            m.mae_deg,
            m.r2
        ));
    }
    if let Some(m) = &r.inside {
        s.push_str(&format!(
            "\nTarget inside the picture: {} pictures, RMSE {:.2}°, R² {:.4}\n",
            m.n, m.rmse_deg, m.r2
        ));
    }
    if let Some(b) = &r.beyond_edge {
        s.push_str(&format!(
            "Target beyond the picture's edge: {} pictures, side right {:.1} %, RMSE {:.2}°\n",
            b.n,
            100.0 * b.side_accuracy,
            b.metrics.rmse_deg
        ));
    }
    if let Some(p) = &r.scatter {
        s.push_str(&format!("\nScatter: {}\n", p.display()));
    }
    for k in &r.skipped {
        s.push_str(&format!("\nskipped {}: {}", k.path.display(), k.reason));
    }
    s
}

/// The paper's Table II for several models (normalised units, plus degrees and 3-class).
pub fn table_ii(reports: &[EvalReport]) -> String {
    let mut s = String::from(
        "| model | MSE | RMSE | MAE | R² | RMSE° | MAE° | 3-class |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in reports {
        let o = &r.overall;
        s.push_str(&format!(
            "| {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.2} | {:.2} | {:.4} |\n",
            r.architecture
                .clone()
                .unwrap_or_else(|| r.model.display().to_string()),
            o.mse,
            o.rmse,
            o.mae,
            o.r2,
            o.rmse_deg,
            o.mae_deg,
            r.class3.accuracy
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_visibility_split_scores_inside_and_the_side_beyond_the_edge() {
        // Two pictures inside (one exact, one off by 0.1), three beyond the edge: two on the
        // right side, one on the wrong one.
        let pred = [0.2, -0.3, 0.9, -0.8, 0.4];
        let target = [0.2, -0.2, 1.0, -1.0, -0.9];
        let inside = [true, true, false, false, false];
        let (i, b) = visibility_split(&pred, &target, &inside);
        let i = i.unwrap();
        assert_eq!(i.n, 2);
        assert!((i.rmse - (0.01f64 / 2.0).sqrt()).abs() < 1e-6, "{i:?}");
        let b = b.unwrap();
        assert_eq!(b.n, 3);
        assert!((b.side_accuracy - 2.0 / 3.0).abs() < 1e-12);
        let (none, _) = visibility_split(&pred, &target, &[false; 5]);
        assert!(none.is_none());
    }

    #[test]
    fn metrics_match_hand_computation() {
        let m = regression_metrics(&[0.0, 0.5, -0.5], &[0.0, 1.0, -1.0]);
        assert!((m.mse - 0.5 / 3.0).abs() < 1e-9);
        assert!((m.mae - 1.0 / 3.0).abs() < 1e-9);
        assert!((m.rmse_deg - 60.0 * (0.5f64 / 3.0).sqrt()).abs() < 1e-9);
        assert!((m.r2 - (1.0 - 0.5 / 2.0)).abs() < 1e-9);
        assert_eq!(class_of(-0.3, 15.0), 0);
        assert_eq!(class_of(0.25, 15.0), 1);
        assert_eq!(class_of(0.26, 15.0), 2);
        let c = class_metrics(&[-0.5, 0.0, 0.5, 0.5], &[-0.5, 0.0, 0.5, 0.0], 15.0);
        assert_eq!(c.accuracy, 0.75);
        assert_eq!(c.confusion[1][2], 1);
    }

    #[test]
    fn scatter_and_confusion_are_pngs() {
        let p = std::env::temp_dir().join(format!("tello-yaw-scatter-{}.png", std::process::id()));
        scatter_png(&p, "t", &[0.1, -0.4], &[0.0, -0.5], 15.0).unwrap();
        let img = image::open(&p).unwrap();
        assert_eq!(img.width(), 640);
        let c = class_metrics(&[0.1, -0.4], &[0.0, -0.5], 15.0);
        confusion_png(&p, "t", &c).unwrap();
        assert_eq!(image::open(&p).unwrap().width(), 560);
        let _ = std::fs::remove_file(&p);
        // A directory that cannot be written names the file.
        let bad = Path::new("/proc/tello-yaw-no/x.png");
        let e = scatter_png(bad, "t", &[0.0], &[0.0], 15.0).unwrap_err();
        assert!(e.to_string().contains("/proc/tello-yaw-no/x.png"), "{e}");
    }
}
