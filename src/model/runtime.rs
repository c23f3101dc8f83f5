//! The inference engine: the model API over tract (`model/rewrites.rs` and `model/ops.rs` are the
//! other files that import tract).
//!
//! [`YawModel::load`] validates the contract, parses the ONNX bytes that were hashed, fixes the
//! input to the graph's 1x3xHxW f32 (1x3x101x101 for every model the contract accepts today), declutters, applies the load-time rewrites of [`RuntimeMode::Fast`]
//! (see docs/PERFORMANCE.md, section "Inference"), optimises and builds a single-threaded plan.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;
use tract_onnx::prelude::*;

use super::arch::HeadingMap;
use super::contract::{self, LoadedContract};
use super::rewrites::apply_rewrites;
use super::{InputTensor, ModelError, INPUT_SHAPE};

/// How much of the load-time optimisation to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RuntimeMode {
    /// Decluttered graph, no codegen: tract's reference kernels. Slow; the yardstick for
    /// output equality.
    Reference,
    /// tract's own `into_optimized`, no rewrites.
    Stock,
    /// The project's rewrites, then `into_optimized`. The flight default.
    #[default]
    Fast,
}

/// Which rewrites [`RuntimeMode::Fast`] applies (all on by default; switches exist to measure
/// each one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Rewrites {
    /// Move each monotone activation (tanh, relu, leaky relu) after its max-pool.
    pub act_after_pool: bool,
    /// Replace 2x2/stride-2 max-pools by [`MaxPool2x2`](super::ops::MaxPool2x2).
    pub custom_pool: bool,
    /// Build tract's `DirectSpatialConv` for convolutions with at most this many input
    /// channels x kernel taps (0: never). 512 takes conv1 (48) and conv2 (512).
    pub direct_conv_max_k: usize,
    /// Minimum output row width for the forced direct convolution.
    pub direct_conv_min_w: usize,
    /// Run convolutions as one long row over the flattened image (`flat_conv` below): needs the
    /// direct convolution kernel; `direct_conv_max_k` and `direct_conv_min_w` then do not apply.
    pub flat_conv: bool,
    /// With `flat_conv`: cut a convolution followed by a 2x2 pool into row bands when its
    /// output exceeds this many bytes (0: never).
    pub band_bytes: usize,
    /// With `flat_conv`: run the convolutions that are not banded on the project's own
    /// register-blocked kernel ([`crate::kernels::conv`]) where the CPU has one, instead of
    /// tract's direct kernel.
    pub own_conv_kernel: bool,
    /// Run strided or zero-padded convolutions (with the relu after them) on the project's
    /// point kernel ([`crate::kernels::pconv`]) where the CPU has a vector path for them.
    pub point_conv: bool,
    /// Run the graph's tail after its last convolution stage (global average pool, dense
    /// layers, activations, the head's softmax or tanh) as one op of the project's
    /// ([`DenseTailOp`](super::ops::DenseTailOp)).
    pub dense_tail: bool,
}

impl Default for Rewrites {
    fn default() -> Self {
        Self {
            act_after_pool: true,
            custom_pool: true,
            direct_conv_max_k: 512,
            direct_conv_min_w: 40,
            flat_conv: true,
            band_bytes: 0,
            own_conv_kernel: true,
            point_conv: true,
            dense_tail: true,
        }
    }
}

/// One forward pass's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Prediction {
    /// The network's first output as computed (the tanh output of a regression head; the
    /// first probability of a softmax head). `predict --json` shows all of them.
    pub y_raw: f32,
    /// The heading as a normalised offset, `(degrees - 90) / range`, in [-1, 1].
    pub y: f32,
    /// The heading the network points at (the heading map of the contract's head).
    pub degrees: f64,
    /// `90 - degrees`: positive means turn clockwise (the way out is right of centre).
    pub yaw_error_deg: f64,
    /// The probability mass behind the heading (softmax heads); `None` for a regression head,
    /// which gives no confidence.
    pub confidence: Option<f64>,
}

/// A loaded, optimised model.
pub struct YawModel {
    plan: Arc<TypedRunnableModel>,
    state: TypedSimpleState,
    contract: LoadedContract,
    mode: RuntimeMode,
    applied: Vec<String>,
    heading: HeadingMap,
    input_shape: [usize; 4],
    outputs: Vec<f32>,
    /// Each prediction also runs on the mirrored picture and averages the two
    /// ([`Self::set_mirror_average`]).
    mirror_average: bool,
    /// The mirrored input, reused.
    mirrored: Vec<f32>,
}

impl std::fmt::Debug for YawModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("YawModel")
            .field("onnx", &self.contract.onnx_path)
            .field("mode", &self.mode)
            .field("rewrites", &self.applied)
            .finish()
    }
}

pub(crate) fn rt(e: impl std::fmt::Display) -> ModelError {
    ModelError::Runtime(format!("{e:#}"))
}

/// Time spent in one node of the plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeTiming {
    /// Node name.
    pub name: String,
    /// Op name.
    pub op: String,
    /// Median over the profiled runs, microseconds.
    pub median_us: f64,
}

/// Runs any ONNX file with one `[1, 3, H, W]` f32 input (the shape read from the graph, see
/// [`graph_input_shape`]) without a contract and returns its whole output: for analysis exports
/// such as the 3-class head or the bins heads, which `fly` does not accept. tract's stock
/// optimisation ([`RuntimeMode::Stock`]).
pub fn run_raw(bytes: &[u8], input: &[f32]) -> Result<Vec<f32>, ModelError> {
    run_raw_with(bytes, input, RuntimeMode::Stock, Rewrites::default()).map(|r| r.output)
}

/// What [`run_raw_with`] returns.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RawRun {
    /// The whole output tensor, flattened.
    pub output: Vec<f32>,
    /// The rewrites that matched ([`RuntimeMode::Fast`] only), one line each.
    pub applied: Vec<String>,
}

/// [`run_raw`] through the plan [`YawModel::load_with`] builds for `mode` and `rewrites` (the
/// same code), without a contract: how the load-time rewrites are checked on graphs the
/// contract does not accept yet (other input sizes, several outputs).
pub fn run_raw_with(
    bytes: &[u8],
    input: &[f32],
    mode: RuntimeMode,
    rewrites: Rewrites,
) -> Result<RawRun, ModelError> {
    let Plan {
        plan,
        applied,
        input_shape,
    } = build_plan(bytes, mode, rewrites)?;
    let out = plan
        .run(tvec!(input_tensor(input, input_shape)?.into_tvalue()))
        .map_err(rt)?;
    let t = out
        .first()
        .ok_or_else(|| rt("the model produced no output"))?;
    let output = t
        .try_as_plain_ram()
        .and_then(|v| v.as_slice::<f32>().map(<[f32]>::to_vec))
        .map_err(rt)?;
    Ok(RawRun { output, applied })
}

/// The input shape of an ONNX graph as `[1, C, H, W]` with C = 3 per picture (3, 6, 9 or 12):
/// a symbolic batch or channel dimension reads as 1 or 3, a graph that leaves H or W symbolic
/// gets the paper's 101x101; anything else is an error.
pub fn graph_input_shape(bytes: &[u8]) -> Result<[usize; 4], ModelError> {
    let g = super::onnx::inspect(bytes).map_err(rt)?;
    let bad = || {
        ModelError::BadInput(format!(
            "the graph's input {} has shape {:?}, not [1, 3, H, W] (or 3 channels per picture \
             of a stack, up to {})",
            g.input_name,
            g.input_shape,
            super::arch::MAX_FRAMES
        ))
    };
    let [n, c, h, w] = g.input_shape.as_slice() else {
        return Err(bad());
    };
    let stack = *c > 0 && c % 3 == 0 && *c <= 3 * super::arch::MAX_FRAMES as i64;
    if !matches!(n, 1 | -1) || !(stack || *c == -1) || *h == 0 || *w == 0 {
        return Err(bad());
    }
    let c = if *c < 0 { 3 } else { *c as usize };
    if *h < 0 || *w < 0 {
        return Ok([1, c, INPUT_SHAPE[2], INPUT_SHAPE[3]]);
    }
    let dim = |d: i64| usize::try_from(d).map_err(|_| bad());
    Ok([1, c, dim(*h)?, dim(*w)?])
}

/// What [`build_plan`] makes.
struct Plan {
    plan: Arc<TypedRunnableModel>,
    /// The rewrites applied, one line each.
    applied: Vec<String>,
    /// The graph's input shape, as fixed.
    input_shape: [usize; 4],
}

/// The plan of `bytes` for `mode`: decluttered with the input fixed to the graph's
/// `[1, 3, H, W]`, the rewrites of [`RuntimeMode::Fast`], optimised, single-threaded.
fn build_plan(bytes: &[u8], mode: RuntimeMode, rewrites: Rewrites) -> Result<Plan, ModelError> {
    let shape = graph_input_shape(bytes)?;
    let decluttered = decluttered(bytes, shape)?;
    let (model, applied) = match mode {
        RuntimeMode::Reference => (decluttered, vec![]),
        RuntimeMode::Stock => (decluttered.into_optimized().map_err(rt)?, vec![]),
        RuntimeMode::Fast => {
            let mut m = decluttered;
            let applied = apply_rewrites(&mut m, rewrites)?;
            (m.into_optimized().map_err(rt)?, applied)
        }
    };
    let options = RunOptions {
        executor: Some(tract_onnx::tract_core::tract_linalg::multithread::Executor::SingleThread),
        ..Default::default()
    };
    let plan = model.into_runnable_with_options(&options).map_err(rt)?;
    Ok(Plan {
        plan,
        applied,
        input_shape: shape,
    })
}

impl YawModel {
    /// Loads `path` (+ sidecar) in the flight configuration ([`RuntimeMode::Fast`]).
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        Self::load_with(path, RuntimeMode::Fast, Rewrites::default())
    }

    /// Loads with an explicit mode and rewrite set.
    pub fn load_with(
        path: &Path,
        mode: RuntimeMode,
        rewrites: Rewrites,
    ) -> Result<Self, ModelError> {
        let (bytes, contract) = contract::load(path)?;
        let heading = contract.arch.heading_map();
        let Plan {
            plan,
            applied,
            input_shape,
        } = build_plan(&bytes, mode, rewrites)?;
        let state = TypedSimpleState::new(&plan).map_err(rt)?;
        Ok(Self {
            plan,
            state,
            contract,
            mode,
            applied,
            heading,
            input_shape,
            outputs: Vec::new(),
            mirror_average: false,
            mirrored: Vec::new(),
        })
    }

    /// The validated contract (with warnings).
    pub fn contract(&self) -> &LoadedContract {
        &self.contract
    }

    /// The mode it was loaded with.
    pub fn mode(&self) -> RuntimeMode {
        self.mode
    }

    /// The rewrites that matched, one line each.
    pub fn applied_rewrites(&self) -> &[String] {
        &self.applied
    }

    /// The plan's nodes, `name: op`, in evaluation order.
    pub fn plan_summary(&self) -> Vec<String> {
        let m = self.plan.model();
        self.plan
            .order_without_consts()
            .iter()
            .map(|&i| format!("{}: {}", m.nodes[i].name, m.nodes[i].op.name()))
            .collect()
    }

    /// One forward pass on a 1x3xHxW NCHW tensor (the contract's and the graph's input shape);
    /// with [`Self::set_mirror_average`], two.
    pub fn predict(&mut self, input: &[f32]) -> Result<Prediction, ModelError> {
        self.outputs = self.run_once(input)?;
        if self.mirror_average {
            let w = self.input_shape[3].max(1);
            let mut mirrored = std::mem::take(&mut self.mirrored);
            mirrored.clear();
            for row in input.chunks(w) {
                mirrored.extend(row.iter().rev());
            }
            let other = self.run_once(&mirrored);
            self.mirrored = mirrored;
            let mut other = other?;
            self.heading.unmirror(&mut other);
            for (a, b) in self.outputs.iter_mut().zip(&other) {
                *a = 0.5 * (*a + b);
            }
        }
        self.interpret(&self.outputs)
    }

    fn run_once(&mut self, input: &[f32]) -> Result<Vec<f32>, ModelError> {
        let t = input_tensor(input, self.input_shape)?;
        let out = self.state.run(tvec!(t.into_tvalue())).map_err(rt)?;
        all_f32(&out)
    }

    /// With `on`, [`Self::predict`] also runs the network on the picture mirrored left to right
    /// and averages the two outputs, the mirrored one mapped back ([`HeadingMap::unmirror`]):
    /// probabilities for the bins and class heads, the value for regression. Twice the
    /// inference time.
    pub fn set_mirror_average(&mut self, on: bool) {
        self.mirror_average = on;
    }

    /// Whether [`Self::predict`] averages with the mirrored picture.
    pub fn mirror_average(&self) -> bool {
        self.mirror_average
    }

    /// [`Self::predict`] on an [`InputTensor`].
    pub fn predict_tensor(&mut self, input: &InputTensor) -> Result<Prediction, ModelError> {
        self.predict(input.as_slice())
    }

    /// The raw outputs of the last [`Self::predict`] (tanh value or probabilities).
    pub fn last_outputs(&self) -> &[f32] {
        &self.outputs
    }

    /// The input shape the model takes, `[1, 3, height, width]`.
    pub fn input_shape(&self) -> [usize; 4] {
        self.input_shape
    }

    /// The heading map of the model's head.
    pub fn heading_map(&self) -> HeadingMap {
        self.heading
    }

    /// Maps raw outputs through the contract's heading map.
    pub fn interpret(&self, outputs: &[f32]) -> Result<Prediction, ModelError> {
        let h = self.heading.decode(outputs).ok_or_else(|| {
            rt(format!(
                "the model's {} outputs do not decode to a heading (want {} finite values)",
                outputs.len(),
                self.heading.outputs()
            ))
        })?;
        Ok(Prediction {
            y_raw: outputs.first().copied().unwrap_or(0.0),
            y: self.heading.regression_target(h.heading_deg),
            degrees: h.heading_deg,
            yaw_error_deg: 90.0 - h.heading_deg,
            confidence: h.confidence,
        })
    }

    /// Median time per plan node over `runs` passes on `input` (after one warm-up).
    pub fn profile(&mut self, input: &[f32], runs: usize) -> Result<Vec<NodeTiming>, ModelError> {
        let t = input_tensor(input, self.input_shape)?.into_tvalue();
        let n = self.plan.model().nodes.len();
        let mut samples: Vec<Vec<f64>> = vec![Vec::new(); n];
        for r in 0..runs.max(1) + 1 {
            let samples = &mut samples;
            self.state
                .run_plan_with_eval(tvec!(t.clone()), |ctx, state, node, inputs| {
                    let start = Instant::now();
                    let res = tract_onnx::tract_core::plan::eval(ctx, state, node, inputs);
                    if r > 0 {
                        if let Some(s) = samples.get_mut(node.id) {
                            s.push(start.elapsed().as_secs_f64() * 1e6);
                        }
                    }
                    res
                })
                .map_err(rt)?;
        }
        let m = self.plan.model();
        let mut out = Vec::new();
        for &i in self.plan.order_without_consts() {
            let s = &mut samples[i];
            if s.is_empty() {
                continue;
            }
            s.sort_by(f64::total_cmp);
            out.push(NodeTiming {
                name: m.nodes[i].name.clone(),
                op: m.nodes[i].op.name().to_string(),
                median_us: s[s.len() / 2],
            });
        }
        Ok(out)
    }
}

fn input_tensor(input: &[f32], shape: [usize; 4]) -> Result<Tensor, ModelError> {
    let len: usize = shape.iter().product();
    if input.len() != len {
        return Err(ModelError::BadInput(format!(
            "input tensor needs {len} values ({}x{}x{}x{}), got {}",
            shape[0],
            shape[1],
            shape[2],
            shape[3],
            input.len()
        )));
    }
    // Whole chunks without an early exit vectorise (a fifth of the time of a `position`
    // scan, ~2 % of a pass of the small network); the position only when one is bad.
    if !input
        .chunks(64)
        .all(|c| c.iter().fold(true, |ok, v| ok & v.is_finite()))
    {
        let i = input.iter().position(|v| !v.is_finite()).unwrap_or(0);
        return Err(ModelError::BadInput(format!(
            "input value {i} is not finite"
        )));
    }
    Tensor::from_shape::<f32>(&shape, input).map_err(rt)
}

fn all_f32(out: &TVec<TValue>) -> Result<Vec<f32>, ModelError> {
    let t = out
        .first()
        .ok_or_else(|| rt("the model produced no output"))?;
    let v = t
        .try_as_plain_ram()
        .and_then(|v| v.as_slice::<f32>().map(<[f32]>::to_vec))
        .map_err(rt)?;
    if v.is_empty() {
        return Err(rt("the model's output is empty"));
    }
    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
        return Err(rt(format!("the model's output is not finite ({x})")));
    }
    Ok(v)
}

/// Parses ONNX bytes into a decluttered typed model with the input fixed to `shape` f32.
fn decluttered(bytes: &[u8], shape: [usize; 4]) -> Result<TypedModel, ModelError> {
    let mut read = bytes;
    tract_onnx::onnx()
        .model_for_read(&mut read)
        .and_then(|m| m.with_input_fact(0, f32::fact(shape).into()))
        .and_then(|m| m.into_typed())
        .and_then(|m| m.into_decluttered())
        .map_err(rt)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::model::onnx::{self, Activation, GoldenPair, TrailNetWeights};
    use crate::model::INPUT_LEN;
    use rand::{Rng, SeedableRng};
    use std::path::PathBuf;

    /// A fresh scratch directory under the system temp dir, removed when dropped.
    pub(crate) struct Scratch(PathBuf);

    impl std::ops::Deref for Scratch {
        type Target = Path;
        fn deref(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    pub(crate) fn scratch(name: &str) -> Scratch {
        let d = std::env::temp_dir().join(format!("tello-yaw-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }

    pub(crate) fn shipped() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/yaw-untrained.onnx")
    }

    fn random_input(seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..INPUT_LEN)
            .map(|_| rng.gen_range(-1.0f32..=1.0))
            .collect()
    }

    #[test]
    fn golden_pair_reproduces_in_every_mode() {
        let golden: GoldenPair = serde_json::from_str(
            &std::fs::read_to_string(shipped().with_extension("golden.json")).unwrap(),
        )
        .unwrap();
        for mode in [
            RuntimeMode::Reference,
            RuntimeMode::Stock,
            RuntimeMode::Fast,
        ] {
            let mut m = YawModel::load_with(&shipped(), mode, Rewrites::default()).unwrap();
            assert_eq!(m.contract().sha256, golden.model_sha256);
            let p = m.predict(&golden.input).unwrap();
            assert!(
                (p.y_raw - golden.output).abs() <= 1e-5,
                "{mode:?}: {} vs {}",
                p.y_raw,
                golden.output
            );
        }
    }

    #[test]
    fn rewrites_preserve_outputs_for_every_activation() {
        let dir = scratch("rewrites");
        for (i, act) in [
            Activation::Tanh,
            Activation::Relu,
            Activation::Leaky { alpha: 0.05 },
        ]
        .into_iter()
        .enumerate()
        {
            // A wider init than the shipped model's so every layer's activation matters.
            let w = TrailNetWeights::seeded_uniform(act, 100 + i as u64, 0.15);
            let path = dir.join(format!("m{i}.onnx"));
            let mut c = crate::model::ModelContract::paper_defaults("");
            c.trained = true;
            onnx::write_model(&path, &w, c).unwrap();
            let mut reference =
                YawModel::load_with(&path, RuntimeMode::Reference, Rewrites::default()).unwrap();
            let mut fast = YawModel::load(&path).unwrap();
            let applied = fast.applied_rewrites().join("\n");
            assert_eq!(
                applied.matches("act-after-pool").count(),
                4,
                "{act:?}\n{applied}"
            );
            assert_eq!(applied.matches("maxpool-2x2").count(), 4, "{applied}");
            assert_eq!(applied.matches("flat-conv: ").count(), 4, "{applied}");
            // Dense 200 with its activation, dense 1 and the tanh: one op.
            assert_eq!(applied.matches("dense-tail: ").count(), 1, "{applied}");
            // The own kernel, fused with its pool, wherever the CPU has a vector path for it.
            let own = if crate::kernels::Isa::selected() == crate::kernels::Isa::Scalar {
                0
            } else {
                4
            };
            assert_eq!(
                applied.matches("flat-conv-rows: ").count(),
                own,
                "{applied}"
            );
            let pools_done = applied.matches("flat-rows-pool-act:").count()
                + applied.matches("flat-conv-banded").count();
            assert_eq!(pools_done, 4, "{applied}");
            let mut spread = Vec::new();
            for seed in 0..4 {
                let x = random_input(seed);
                let a = reference.predict(&x).unwrap().y_raw;
                let b = fast.predict(&x).unwrap().y_raw;
                let r = w.forward_reference(&x).unwrap();
                assert!(
                    (a - b).abs() <= 1e-5,
                    "{act:?} seed {seed}: reference {a} fast {b}"
                );
                assert!(
                    (a - r).abs() <= 1e-5,
                    "{act:?} seed {seed}: tract {a} rust {r}"
                );
                spread.push(a);
            }
            // The test means something only if outputs differ between inputs.
            let lo = spread.iter().cloned().fold(f32::MAX, f32::min);
            let hi = spread.iter().cloned().fold(f32::MIN, f32::max);
            assert!(
                hi - lo > 1e-4,
                "{act:?}: outputs do not depend on input: {spread:?}"
            );
        }
    }

    #[test]
    fn each_rewrite_alone_preserves_outputs() {
        let dir = scratch("rewrites-alone");
        let w = TrailNetWeights::seeded_uniform(Activation::Leaky { alpha: 0.05 }, 5, 0.15);
        let path = dir.join("m.onnx");
        onnx::write_model(&path, &w, crate::model::ModelContract::paper_defaults("")).unwrap();
        let off = Rewrites {
            act_after_pool: false,
            custom_pool: false,
            direct_conv_max_k: 0,
            direct_conv_min_w: 40,
            flat_conv: false,
            band_bytes: 0,
            own_conv_kernel: false,
            point_conv: false,
            dense_tail: false,
        };
        let x = random_input(9);
        let want = w.forward_reference(&x).unwrap();
        for rw in [
            Rewrites {
                act_after_pool: true,
                ..off
            },
            Rewrites {
                custom_pool: true,
                ..off
            },
            Rewrites {
                direct_conv_max_k: 512,
                ..off
            },
            Rewrites {
                flat_conv: true,
                ..off
            },
            Rewrites {
                flat_conv: true,
                custom_pool: true,
                ..off
            },
            Rewrites {
                flat_conv: true,
                own_conv_kernel: true,
                ..off
            },
            Rewrites {
                flat_conv: true,
                custom_pool: true,
                band_bytes: 64 * 1024,
                ..off
            },
            Rewrites {
                flat_conv: true,
                custom_pool: true,
                act_after_pool: true,
                band_bytes: 64 * 1024,
                ..off
            },
            Rewrites {
                dense_tail: true,
                ..off
            },
        ] {
            let mut m = YawModel::load_with(&path, RuntimeMode::Fast, rw).unwrap();
            let got = m.predict(&x).unwrap().y_raw;
            assert!((got - want).abs() <= 1e-5, "{rw:?}: {got} vs {want}");
        }
    }

    /// With the mirror average, the network is exactly symmetric: a picture and its mirror get
    /// headings mirrored about 90° and the same confidence; the raw outputs are the average of
    /// the two passes, the mirrored one mapped back. For the default model (bins) and the
    /// untrained TrailNet (regression).
    #[test]
    fn the_mirror_average_is_symmetric_and_averages_the_two_passes() {
        let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        for name in ["yaw.onnx", "yaw-untrained.onnx"] {
            let mut m = YawModel::load(&models.join(name)).unwrap();
            let [_, c, h, w] = m.input_shape();
            let x: Vec<f32> = (0..c * h * w)
                .map(|i| {
                    ((i * 7919 % 1000) as f32 / 500.0 - 1.0) * (1.0 + (i % w) as f32 / w as f32)
                })
                .collect();
            let xm: Vec<f32> = x.chunks(w).flat_map(|r| r.iter().rev().copied()).collect();
            let plain = m.predict(&x).unwrap();
            let plain_out = m.last_outputs().to_vec();
            m.predict(&xm).unwrap();
            let mut mirrored_out = m.last_outputs().to_vec();
            m.heading_map().unmirror(&mut mirrored_out);
            assert!(!m.mirror_average());
            m.set_mirror_average(true);
            assert!(m.mirror_average());
            let a = m.predict(&x).unwrap();
            let out = m.last_outputs().to_vec();
            let b = m.predict(&xm).unwrap();
            assert!(
                (a.degrees + b.degrees - 180.0).abs() < 1e-4,
                "{name}: {a:?} {b:?}"
            );
            match (a.confidence, b.confidence) {
                (Some(ca), Some(cb)) => assert!((ca - cb).abs() < 1e-5, "{name}: {ca} {cb}"),
                (None, None) => {}
                other => panic!("{name}: {other:?}"),
            }
            for ((o, p), q) in out.iter().zip(&plain_out).zip(&mirrored_out) {
                assert!((o - 0.5 * (p + q)).abs() < 1e-6, "{name}: {o} {p} {q}");
            }
            // The plain network is not exactly symmetric on this picture (else the test is empty).
            assert!((plain.degrees - a.degrees).abs() > 1e-6, "{name}");
        }
    }

    #[test]
    fn predict_rejects_bad_tensors() {
        let mut m = YawModel::load(&shipped()).unwrap();
        assert!(matches!(
            m.predict(&[0.0; 10]),
            Err(ModelError::BadInput(_))
        ));
        let mut x = vec![0.0; INPUT_LEN];
        x[17] = f32::NAN;
        assert!(
            matches!(m.predict(&x), Err(ModelError::BadInput(e)) if e.contains("value 17 ")),
            "the first bad value is named"
        );
        // The last value, in the scan's short last chunk.
        let mut x = vec![0.0; INPUT_LEN];
        x[INPUT_LEN - 1] = f32::NEG_INFINITY;
        let last = format!("value {} ", INPUT_LEN - 1);
        assert!(matches!(m.predict(&x), Err(ModelError::BadInput(e)) if e.contains(&last)));
    }

    #[test]
    fn prediction_follows_the_contract() {
        let m = YawModel::load(&shipped()).unwrap();
        let p = m.interpret(&[-0.5]).unwrap();
        assert_eq!((p.degrees, p.yaw_error_deg), (60.0, 30.0)); // way out right: turn clockwise
        let p = m.interpret(&[1.7]).unwrap();
        assert_eq!((p.y, p.degrees, p.yaw_error_deg), (1.0, 150.0, -60.0));
        assert_eq!(p.confidence, None, "a regression head gives no confidence");
        assert!(m.interpret(&[0.1, 0.2]).is_err(), "wrong number of outputs");
        assert!(m.interpret(&[f32::NAN]).is_err());
    }
}
