//! Library side of the `model` CLI commands. Each returns a serialisable report; the caller
//! prints it (`Display` for humans, serde for `--json`).

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use super::contract::{self, LoadedContract};
use super::preprocess::{frame_to_input, frame_to_tensor, Crop};
use super::runtime::{Prediction, YawModel};
use super::{onnx, ModelError};

/// `model check PATH`.
#[derive(Debug, Clone)]
pub struct CheckArgs {
    /// The ONNX file (its sidecar is `<stem>.json`).
    pub model: PathBuf,
}

/// What `model check` found.
#[derive(Debug, Clone, Serialize)]
pub struct CheckReport {
    /// The validated contract, sha, graph shapes and warnings.
    #[serde(flatten)]
    pub loaded: LoadedContract,
    /// Whether the model loaded and ran one forward pass in the flight runtime.
    pub runs: bool,
    /// Output of that pass on the all-zero (mid-grey) input.
    pub grey_output: f32,
    /// Rewrites the flight runtime applied.
    pub rewrites: Vec<String>,
}

/// Validates a model: contract, sha, shapes, then one forward pass in the flight runtime.
pub fn model_check(args: &CheckArgs) -> Result<CheckReport, ModelError> {
    let mut model = YawModel::load(&args.model)?;
    let len = model.contract().arch.input.input_len();
    let p = model.predict(&vec![0.0; len])?;
    Ok(CheckReport {
        loaded: model.contract().clone(),
        runs: true,
        grey_output: p.y_raw,
        rewrites: model.applied_rewrites().to_vec(),
    })
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.loaded;
        let c = &l.contract;
        if !c.trained {
            writeln!(
                f,
                "!!! UNTRAINED MODEL: random weights, yaw output is noise. DO NOT FLY. !!!"
            )?;
        }
        writeln!(f, "model      {}", l.onnx_path.display())?;
        writeln!(
            f,
            "source     {}",
            match l.source {
                contract::ModelSource::File => "file",
                contract::ModelSource::BuiltIn => "built-in (compiled into this binary)",
            }
        )?;
        match &l.sidecar_path {
            Some(p) => writeln!(f, "sidecar    {}", p.display())?,
            None => writeln!(f, "sidecar    (none: paper defaults)")?,
        }
        writeln!(f, "sha256     {}", l.sha256)?;
        writeln!(
            f,
            "trained    {}",
            if c.trained { "yes" } else { "NO (UNTRAINED)" }
        )?;
        writeln!(f, "arch       {}", l.arch.summary())?;
        writeln!(f, "input geom {}", l.arch.input.describe())?;
        writeln!(f, "head       {}", head_text(&l.arch.head))?;
        writeln!(
            f,
            "input      {} {:?} {} {}, x/{} - {}",
            l.graph.input_name,
            l.graph.input_shape,
            c.input.layout,
            c.input.channel_order,
            c.input.normalisation.divisor,
            c.input.normalisation.offset
        )?;
        match l.arch.head {
            super::arch::Head::Regression { .. } => writeln!(
                f,
                "output     {} {:?} in [{}, {}], degrees = {} + {}*y",
                l.graph.output_name,
                l.graph.output_shape,
                c.output.range[0],
                c.output.range[1],
                c.output.degrees_offset,
                c.output.degrees_scale
            )?,
            _ => writeln!(
                f,
                "output     {} {:?}: probabilities (softmax), headings within 90 ± {}°",
                l.graph.output_name, l.graph.output_shape, c.output.degrees_scale
            )?,
        }
        writeln!(f, "view fov   {}°", c.view_fov_deg)?;
        if let Some(r) = c.label_target_range_cm {
            writeln!(
                f,
                "labels     the visible target up to {r} cm along the route"
            )?;
        }
        writeln!(
            f,
            "graph      {} nodes, opset {:?}, {} parameters",
            l.graph.nodes, l.graph.opset, l.graph.parameters
        )?;
        let p = &c.provenance;
        writeln!(
            f,
            "provenance data={} recipe={} seed={} commit={} created={}",
            p.data.as_deref().unwrap_or("-"),
            p.recipe.as_deref().unwrap_or("-"),
            p.seed.map_or("-".into(), |s| s.to_string()),
            p.commit.as_deref().unwrap_or("-"),
            p.created.as_deref().unwrap_or("-")
        )?;
        for (k, v) in &c.metrics {
            writeln!(f, "metric     {k} = {v}")?;
        }
        writeln!(
            f,
            "runs       {} (grey input -> {:+.6})",
            self.runs, self.grey_output
        )?;
        for r in &self.rewrites {
            writeln!(f, "rewrite    {r}")?;
        }
        for w in &l.warnings {
            writeln!(f, "WARNING    {w}")?;
        }
        Ok(())
    }
}

/// A head in words.
pub fn head_text(h: &super::arch::Head) -> String {
    use super::arch::Head;
    match *h {
        Head::Regression { range_deg } => {
            format!("regression (tanh, heading = 90 + {range_deg}*y, no confidence)")
        }
        Head::Class3 { beta_deg } => format!("class3 (softmax, straight within ±{beta_deg}°)"),
        Head::Bins {
            n,
            range_deg,
            sigma_deg,
        } => format!(
            "bins: {n} over ±{range_deg}° (softmax, soft labels σ {sigma_deg}°; heading and \
             confidence from the bins around the most likely)"
        ),
    }
}

/// `predict MODEL IMAGE...`.
#[derive(Debug, Clone)]
pub struct PredictArgs {
    /// The ONNX file.
    pub model: PathBuf,
    /// Image files (PNG or JPEG, any size).
    pub images: Vec<PathBuf>,
    /// How frames are cut to the network's square (as in flight).
    pub crop: Crop,
}

/// Which way the drone should turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Turn {
    /// Yaw error > +0.5°: the way out is right of centre.
    Clockwise,
    /// Yaw error < -0.5°.
    CounterClockwise,
    /// Within ±0.5°.
    Straight,
}

impl Turn {
    /// From a yaw error in degrees (positive = turn clockwise).
    pub fn from_error(deg: f64) -> Self {
        if deg > 0.5 {
            Turn::Clockwise
        } else if deg < -0.5 {
            Turn::CounterClockwise
        } else {
            Turn::Straight
        }
    }
}

/// One image's result.
#[derive(Debug, Clone, Serialize)]
pub struct ImagePrediction {
    /// The image file.
    pub image: PathBuf,
    /// Its size.
    pub width: u32,
    /// Its size.
    pub height: u32,
    /// The network's answer.
    #[serde(flatten)]
    pub prediction: Prediction,
    /// The raw network outputs (the tanh value, or the softmax probabilities).
    pub outputs: Vec<f32>,
    /// Which way to turn.
    pub turn: Turn,
}

/// What `predict` found.
#[derive(Debug, Clone, Serialize)]
pub struct PredictReport {
    /// The model's sha256.
    pub model_sha256: String,
    /// Whether the model is trained.
    pub trained: bool,
    /// Contract warnings.
    pub warnings: Vec<String>,
    /// One entry per image, in order.
    pub predictions: Vec<ImagePrediction>,
}

/// Reads an image file as RGB24.
pub fn read_rgb(path: &Path) -> Result<(Vec<u8>, u32, u32), ModelError> {
    let img = image::ImageReader::open(path)
        .map_err(|e| ModelError::Image {
            path: path.into(),
            reason: e.to_string(),
        })?
        .with_guessed_format()
        .map_err(|e| ModelError::Image {
            path: path.into(),
            reason: e.to_string(),
        })?
        .decode()
        .map_err(|e| ModelError::Image {
            path: path.into(),
            reason: e.to_string(),
        })?
        .into_rgb8();
    let (w, h) = img.dimensions();
    Ok((img.into_raw(), w, h))
}

/// Runs the model on each image with the flight preprocessing. Fails on the first unreadable
/// image (the caller exits non-zero).
pub fn predict(args: &PredictArgs) -> Result<PredictReport, ModelError> {
    let mut model = YawModel::load(&args.model)?;
    let norm = model.contract().contract.input.normalisation;
    let mut predictions = Vec::with_capacity(args.images.len());
    for path in &args.images {
        let (rgb, w, h) = read_rgb(path)?;
        let stacked = model.contract().arch.input;
        // A model that stacks pictures gets each image as a fresh flight does: repeated.
        let g = crate::model::arch::InputGeometry {
            frames: 1,
            ..stacked
        };
        let t = match args.crop {
            // The flight's own picture: the model's crop of the frame (a picture of exactly the
            // model's input size is used as it is).
            Crop::CentreSquare => frame_to_input(&rgb, w as usize, h as usize, &g, norm)?,
            Crop::MatchFov { .. } if (g.width, g.height) == (101, 101) => {
                frame_to_tensor(&rgb, w as usize, h as usize, args.crop, norm)?
            }
            Crop::MatchFov { .. } => {
                return Err(ModelError::BadInput(format!(
                    "a FOV-matching crop needs a 101x101 model; this one takes {}",
                    g.describe()
                )))
            }
        };
        let prediction = if stacked.frames() > 1 {
            model.predict(&t.as_slice().repeat(stacked.frames()))?
        } else {
            model.predict_tensor(&t)?
        };
        predictions.push(ImagePrediction {
            image: path.clone(),
            width: w,
            height: h,
            outputs: model.last_outputs().to_vec(),
            turn: Turn::from_error(prediction.yaw_error_deg),
            prediction,
        });
    }
    let c = model.contract();
    Ok(PredictReport {
        model_sha256: c.sha256.clone(),
        trained: c.contract.trained,
        warnings: c.warnings.clone(),
        predictions,
    })
}

impl fmt::Display for PredictReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if !self.trained {
            writeln!(f, "!!! UNTRAINED MODEL: these outputs are noise !!!")?;
        }
        for p in &self.predictions {
            let turn = match p.turn {
                Turn::Clockwise => "turn clockwise (right)",
                Turn::CounterClockwise => "turn counter-clockwise (left)",
                Turn::Straight => "straight",
            };
            writeln!(
                f,
                "{} ({}x{}): y = {:+.4}, heading {:.1}°, yaw error {:+.1}°{} -> {turn}",
                p.image.display(),
                p.width,
                p.height,
                p.prediction.y,
                p.prediction.degrees,
                p.prediction.yaw_error_deg,
                p.prediction
                    .confidence
                    .map_or(String::new(), |c| format!(", confidence {c:.2}"))
            )?;
        }
        Ok(())
    }
}

/// `bench MODEL [--runs N]`.
#[derive(Debug, Clone)]
pub struct BenchArgs {
    /// The ONNX file.
    pub model: PathBuf,
    /// Forward passes; the first is a warm-up (the paper: 1001).
    pub runs: usize,
    /// Runtime mode (flight default: fast).
    pub mode: super::RuntimeMode,
}

impl BenchArgs {
    /// The paper's protocol on `model`: 1001 passes, flight runtime.
    pub fn paper(model: PathBuf) -> Self {
        Self {
            model,
            runs: 1001,
            mode: super::RuntimeMode::Fast,
        }
    }
}

/// Timing statistics, the paper's Table III protocol.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// "tract".
    pub runtime: String,
    /// The mode.
    pub mode: super::RuntimeMode,
    /// The model.
    pub model: PathBuf,
    /// Total passes including the warm-up.
    pub runs: usize,
    /// The warm-up pass.
    pub warmup_ms: f64,
    /// Mean over the timed passes.
    pub mean_ms: f64,
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Fastest.
    pub min_ms: f64,
    /// 1000 / mean.
    pub hz: f64,
    /// Threads used.
    pub threads: usize,
    /// The network (`Arch` summary).
    pub arch: String,
    /// The load-time rewrites that matched, one per layer they took (the project's own
    /// kernels or tract's): which path each convolution runs on.
    pub rewrites: Vec<String>,
}

/// Statistics over samples in milliseconds (first one excluded by the caller).
pub fn stats(mut ms: Vec<f64>) -> (f64, f64, f64, f64) {
    if ms.is_empty() {
        return (0.0, 0.0, 0.0, 0.0);
    }
    let mean = ms.iter().sum::<f64>() / ms.len() as f64;
    let p50 = crate::numeric::percentile_of(&mut ms, 0.5).unwrap_or(0.0);
    let p99 = crate::numeric::percentile(&ms, 0.99).unwrap_or(0.0);
    (mean, p50, p99, ms[0])
}

/// 1001 (or `runs`) forward passes on the golden input; the first is a warm-up, statistics over
/// the rest.
pub fn bench(args: &BenchArgs) -> Result<BenchReport, ModelError> {
    if args.runs < 2 {
        return Err(ModelError::BadInput(format!(
            "bench needs at least 2 runs, got {}",
            args.runs
        )));
    }
    let mut model = YawModel::load_with(&args.model, args.mode, Default::default())?;
    let len = model.contract().arch.input.input_len();
    let input = if len == super::INPUT_LEN {
        onnx::golden_input()
    } else {
        // A fixed, non-trivial picture of the model's size.
        (0..len)
            .map(|i| ((i * 37 % 255) as f32 / 127.5) - 1.0)
            .collect()
    };
    let mut ms = Vec::with_capacity(args.runs);
    for _ in 0..args.runs {
        let t = Instant::now();
        let p = model.predict(&input)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(p);
    }
    let warmup_ms = ms.remove(0);
    let (mean_ms, p50_ms, p99_ms, min_ms) = stats(ms);
    Ok(BenchReport {
        runtime: "tract".into(),
        mode: args.mode,
        model: args.model.clone(),
        runs: args.runs,
        warmup_ms,
        mean_ms,
        p50_ms,
        p99_ms,
        min_ms,
        hz: if mean_ms > 0.0 { 1e3 / mean_ms } else { 0.0 },
        threads: 1,
        arch: model.contract().arch.summary(),
        rewrites: model.applied_rewrites().to_vec(),
    })
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} ({:?}, {} thread), {} passes (first = warm-up {:.3} ms): mean {:.3} ms, p50 {:.3} ms, \
             p99 {:.3} ms, min {:.3} ms, {:.0} Hz",
            self.runtime,
            self.mode,
            self.threads,
            self.runs,
            self.warmup_ms,
            self.mean_ms,
            self.p50_ms,
            self.p99_ms,
            self.min_ms,
            self.hz
        )
    }
}

/// Validates a model file's contract without running it (no tract).
pub fn contract_only(path: &Path) -> Result<LoadedContract, ModelError> {
    contract::load(path).map(|(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::runtime::tests::{scratch, shipped};

    #[test]
    fn check_says_untrained_loudly() {
        let r = model_check(&CheckArgs { model: shipped() }).unwrap();
        let text = r.to_string();
        assert!(text.starts_with("!!! UNTRAINED MODEL"), "{text}");
        assert!(text.contains(&r.loaded.sha256));
        assert!(text.contains("[1, 3, 101, 101]"));
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["contract"]["trained"], false);
    }

    #[test]
    fn predict_reads_any_size_and_fails_clearly_on_bad_images() {
        let dir = scratch("predict");
        let png = dir.join("frame.png");
        image::RgbImage::from_fn(960, 720, |x, y| {
            image::Rgb([(x % 256) as u8, (y % 256) as u8, 90])
        })
        .save(&png)
        .unwrap();
        let small = dir.join("small.png");
        image::RgbImage::from_pixel(37, 20, image::Rgb([10, 200, 30]))
            .save(&small)
            .unwrap();
        let args = PredictArgs {
            model: shipped(),
            images: vec![png.clone(), small],
            crop: Crop::CentreSquare,
        };
        let r = predict(&args).unwrap();
        assert_eq!(r.predictions.len(), 2);
        assert_eq!(
            (r.predictions[0].width, r.predictions[0].height),
            (960, 720)
        );
        for p in &r.predictions {
            assert!((-1.0..=1.0).contains(&p.prediction.y));
            assert_eq!(p.turn, Turn::from_error(p.prediction.yaw_error_deg));
        }
        assert!(r.to_string().contains("UNTRAINED"));
        // Same preprocessing as flight: same numbers as doing it by hand.
        let (rgb, w, h) = read_rgb(&png).unwrap();
        let t = frame_to_tensor(
            &rgb,
            w as usize,
            h as usize,
            Crop::CentreSquare,
            Default::default(),
        );
        let mut m = YawModel::load(&shipped()).unwrap();
        let by_hand = m.predict_tensor(&t.unwrap()).unwrap();
        assert_eq!(by_hand.y_raw, r.predictions[0].prediction.y_raw);

        let junk = dir.join("junk.png");
        std::fs::write(&junk, b"not an image").unwrap();
        for bad in [junk, dir.join("missing.jpg")] {
            let e = predict(&PredictArgs {
                images: vec![png.clone(), bad.clone()],
                ..args.clone()
            })
            .unwrap_err();
            assert!(matches!(e, ModelError::Image { .. }), "{e}");
            assert!(e.to_string().contains(&bad.display().to_string()));
        }
    }

    #[test]
    fn bench_follows_the_protocol() {
        let r = bench(&BenchArgs {
            runs: 21,
            ..BenchArgs::paper(shipped())
        })
        .unwrap();
        assert_eq!(r.runs, 21);
        assert!(r.min_ms <= r.p50_ms && r.p50_ms <= r.p99_ms && r.hz > 0.0);
        assert!(bench(&BenchArgs {
            runs: 1,
            ..BenchArgs::paper(shipped())
        })
        .is_err());
        assert_eq!(stats(vec![3.0, 1.0, 2.0]), (2.0, 2.0, 3.0, 1.0));
    }

    #[test]
    fn turn_direction_follows_the_sign_convention() {
        // y < 0: heading < 90°, the way out is right of centre: turn clockwise.
        assert_eq!(Turn::from_error(30.0), Turn::Clockwise);
        assert_eq!(Turn::from_error(-30.0), Turn::CounterClockwise);
        assert_eq!(Turn::from_error(0.2), Turn::Straight);
    }
}
