//! The trainable network of any [`Arch`]: its parameters as plain vectors in channels-last
//! layouts, the forward pass for training and inference on the ops of [`super::ops`] (any
//! kernel, stride and padding; batch norm fused with the activation and pool after it), the
//! backward pass through the same layers in reverse (a [`Tape`] of what each forward kept), and
//! the conversion to/from [`ArchWeights`] (PyTorch layouts, batch norm folded, dropout dropped)
//! for export.
//!
//! Layouts inside: a conv weight is `[k·k·c_in, maps]` with rows `(ky, kx, c)`; a dense weight
//! (and the head's) is `[inputs, units]`, its rows in HWC order when its input is a map stack
//! (the NHWC flatten), which [`ArchNet::to_weights`] permutes to the CHW order of `ArchWeights`.

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::net::{nchw_to_nhwc, BatchNorm, BnStats, BN_EPS, BN_MOMENTUM};
use super::ops::{self, Act, BnSaved, ConvGeom, ConvSaved};
use super::trainer::Grads;
use super::TrainError;
use crate::model::arch::{Arch, ArchWeights, Head, Init, Layer, LayerParams, Shape};
use crate::model::onnx::Activation;

/// One body layer's trainable state.
#[derive(Debug)]
pub enum ArchLayer {
    /// Convolution (+ batch norm) + activation (+ 2x2/2 max-pool).
    Conv {
        /// `[k·k·c_in, maps]`, rows `(ky, kx, c)`.
        w: Vec<f32>,
        /// `[maps]`.
        b: Vec<f32>,
        /// Batch norm between the convolution and the activation.
        bn: Option<BatchNorm>,
        /// Kernel, stride, padding.
        geom: ConvGeom,
        /// Activation.
        act: Act,
        /// 2x2/2 max-pool after the activation.
        pool: bool,
        /// Input channels.
        c_in: usize,
        /// Output maps.
        maps: usize,
    },
    /// Global average pool (mean over height and width).
    GlobalAvgPool,
    /// Dense layer.
    Dense {
        /// `[inputs, units]` (inputs in HWC order after a map stack).
        w: Vec<f32>,
        /// `[units]`.
        b: Vec<f32>,
        /// Activation.
        act: Act,
    },
    /// Dropout (training only).
    Dropout {
        /// Drop probability.
        p: f32,
    },
}

/// The trainable network of an [`Arch`].
#[derive(Debug)]
pub struct ArchNet {
    arch: Arch,
    /// `arch.shapes()`.
    shapes: Vec<Shape>,
    /// The body, one entry per `arch.layers` entry.
    pub layers: Vec<ArchLayer>,
    /// Head weight `[inputs, outputs]`.
    pub head_w: Vec<f32>,
    /// Head bias `[outputs]`.
    pub head_b: Vec<f32>,
}

/// Serialisable [`ArchNet`] state (checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArchNetState {
    /// The architecture.
    pub arch: Arch,
    /// Variables in [`ArchNet::vars`] order, flattened.
    pub vars: Vec<Vec<f32>>,
    /// BN running (mean, var) per batch-normed conv, in layer order.
    pub bn_running: Vec<(Vec<f32>, Vec<f32>)>,
}

fn act_of(a: Activation) -> Act {
    match a {
        Activation::Tanh => Act::Tanh,
        Activation::Relu => Act::Relu,
        Activation::Leaky { alpha } => Act::Leaky(alpha),
    }
}

/// Kaiming's gain of an activation.
fn gain(a: Activation) -> f32 {
    match a {
        Activation::Tanh => 5.0 / 3.0,
        Activation::Relu => std::f32::consts::SQRT_2,
        Activation::Leaky { alpha } => (2.0 / (1.0 + alpha * alpha)).sqrt(),
    }
}

/// Channels of a shape (a flat vector's length).
fn channels(s: Shape) -> usize {
    match s {
        Shape::Maps(c, _, _) => c,
        Shape::Flat(n) => n,
    }
}

/// A PyTorch `[units, inputs]` dense weight (inputs CHW after a map stack) as our
/// `[inputs, units]` (inputs HWC).
fn dense_in(w: &[f32], input: Shape, units: usize) -> Vec<f32> {
    let inputs = input.len();
    let mut m = vec![0f32; inputs * units];
    match input {
        Shape::Maps(c, h, wd) => {
            let hw = h * wd;
            for j in 0..units {
                for ch in 0..c {
                    for p in 0..hw {
                        m[(p * c + ch) * units + j] = w[j * inputs + ch * hw + p];
                    }
                }
            }
        }
        Shape::Flat(_) => {
            for j in 0..units {
                for i in 0..inputs {
                    m[i * units + j] = w[j * inputs + i];
                }
            }
        }
    }
    m
}

/// The inverse of [`dense_in`].
fn dense_out(m: &[f32], input: Shape, units: usize) -> Vec<f32> {
    let inputs = input.len();
    let mut w = vec![0f32; inputs * units];
    match input {
        Shape::Maps(c, h, wd) => {
            let hw = h * wd;
            for j in 0..units {
                for ch in 0..c {
                    for p in 0..hw {
                        w[j * inputs + ch * hw + p] = m[(p * c + ch) * units + j];
                    }
                }
            }
        }
        Shape::Flat(_) => {
            for j in 0..units {
                for i in 0..inputs {
                    w[j * inputs + i] = m[i * units + j];
                }
            }
        }
    }
    w
}

impl ArchNet {
    /// A freshly initialised network: `arch.init` He (Kaiming uniform, bound
    /// `gain·sqrt(3 / fan_in)` with the gain of the layer's activation, 1 for the head; zero
    /// biases) or Giusti (U(-0.05, 0.05) for every weight and bias), drawn from a ChaCha8 stream
    /// seeded with `seed` in layer order; batch norm starts at gamma 1, beta 0.
    pub fn init(arch: &Arch, seed: u64) -> Result<Self, TrainError> {
        let shapes = arch.shapes()?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut draw = |n: usize, fan_in: usize, g: f32, bias: bool| -> Vec<f32> {
            let bound = match arch.init {
                Init::Giusti => 0.05,
                Init::He if bias => return vec![0.0; n],
                Init::He => g * (3.0 / fan_in.max(1) as f32).sqrt(),
            };
            (0..n).map(|_| rng.gen_range(-bound..=bound)).collect()
        };
        let mut prev = Shape::Maps(arch.input.channels(), arch.input.height, arch.input.width);
        let mut layers = Vec::with_capacity(arch.layers.len());
        for (l, s) in arch.layers.iter().zip(&shapes) {
            layers.push(match *l {
                Layer::Conv { k, maps, act, .. } => {
                    let fan = k * k * channels(prev);
                    LayerParams::Conv {
                        weight: draw(fan * maps, fan, gain(act), false),
                        bias: draw(maps, fan, gain(act), true),
                    }
                }
                Layer::Dense { units, act } => LayerParams::Dense {
                    weight: draw(prev.len() * units, prev.len(), gain(act), false),
                    bias: draw(units, prev.len(), gain(act), true),
                },
                Layer::GlobalAvgPool | Layer::Dropout { .. } => LayerParams::None,
            });
            prev = *s;
        }
        let outs = arch.head.outputs();
        let w = ArchWeights {
            layers,
            head_weight: draw(prev.len() * outs, prev.len(), 1.0, false),
            head_bias: draw(outs, prev.len(), 1.0, true),
        };
        Self::from_weights(arch, &w)
    }

    /// Builds the network from inference weights (PyTorch layouts). Batch norm, folded into
    /// those weights, starts at the identity (gamma 1, beta 0, running mean 0, variance 1), so
    /// the network computes what `w` does up to BN's `1/sqrt(1 + eps)`.
    pub fn from_weights(arch: &Arch, w: &ArchWeights) -> Result<Self, TrainError> {
        let shapes = arch.shapes()?;
        if w.layers.len() != arch.layers.len() {
            return Err(TrainError::Config(format!(
                "{} layers of weights for {} layers",
                w.layers.len(),
                arch.layers.len()
            )));
        }
        let bad = |i: usize, what: &str| {
            Err(TrainError::Config(format!(
                "layer {i}: weights do not fit ({what})"
            )))
        };
        let mut prev = Shape::Maps(arch.input.channels(), arch.input.height, arch.input.width);
        let mut layers = Vec::with_capacity(arch.layers.len());
        for (i, ((l, s), p)) in arch.layers.iter().zip(&shapes).zip(&w.layers).enumerate() {
            layers.push(match (*l, p) {
                (
                    Layer::Conv {
                        k,
                        maps,
                        stride,
                        pad,
                        batch_norm,
                        act,
                        pool,
                    },
                    LayerParams::Conv { weight, bias },
                ) => {
                    let ci = channels(prev);
                    if weight.len() != maps * ci * k * k || bias.len() != maps {
                        return bad(i, "conv");
                    }
                    let mut m = vec![0f32; k * k * ci * maps];
                    for o in 0..maps {
                        for c in 0..ci {
                            for ky in 0..k {
                                for kx in 0..k {
                                    m[((ky * k + kx) * ci + c) * maps + o] =
                                        weight[((o * ci + c) * k + ky) * k + kx];
                                }
                            }
                        }
                    }
                    let bn = if batch_norm {
                        Some(BatchNorm {
                            gamma: vec![1.0; maps],
                            beta: vec![0.0; maps],
                            running_mean: vec![0.0; maps],
                            running_var: vec![1.0; maps],
                        })
                    } else {
                        None
                    };
                    ArchLayer::Conv {
                        w: m,
                        b: bias.clone(),
                        bn,
                        geom: ConvGeom::new(k, stride, pad),
                        act: act_of(act),
                        pool,
                        c_in: ci,
                        maps,
                    }
                }
                (Layer::Dense { units, act }, LayerParams::Dense { weight, bias }) => {
                    if weight.len() != units * prev.len() || bias.len() != units {
                        return bad(i, "dense");
                    }
                    ArchLayer::Dense {
                        w: dense_in(weight, prev, units),
                        b: bias.clone(),
                        act: act_of(act),
                    }
                }
                (Layer::GlobalAvgPool, LayerParams::None) => ArchLayer::GlobalAvgPool,
                (Layer::Dropout { p }, LayerParams::None) => ArchLayer::Dropout { p },
                _ => return bad(i, "wrong kind"),
            });
            prev = *s;
        }
        let outs = arch.head.outputs();
        if w.head_weight.len() != outs * prev.len() || w.head_bias.len() != outs {
            return Err(TrainError::Config(format!(
                "head has {} weights, the arch needs {}",
                w.head_weight.len(),
                outs * prev.len()
            )));
        }
        Ok(Self {
            arch: arch.clone(),
            shapes,
            layers,
            head_w: dense_in(&w.head_weight, prev, outs),
            head_b: w.head_bias.clone(),
        })
    }

    /// The architecture.
    pub fn arch(&self) -> &Arch {
        &self.arch
    }

    /// Number of outputs of the head.
    pub fn outputs(&self) -> usize {
        self.arch.head.outputs()
    }

    /// All trainable variables in a fixed order (checkpoints, gradients and optimisers rely on
    /// it): per layer, conv weight, bias (then BN gamma, beta) or dense weight, bias; then the
    /// head's weight and bias.
    pub fn vars(&self) -> Vec<&[f32]> {
        let mut v: Vec<&[f32]> = Vec::new();
        for l in &self.layers {
            match l {
                ArchLayer::Conv { w, b, bn, .. } => {
                    v.extend([w.as_slice(), b.as_slice()]);
                    if let Some(bn) = bn {
                        v.extend([bn.gamma.as_slice(), bn.beta.as_slice()]);
                    }
                }
                ArchLayer::Dense { w, b, .. } => v.extend([w.as_slice(), b.as_slice()]),
                ArchLayer::GlobalAvgPool | ArchLayer::Dropout { .. } => {}
            }
        }
        v.extend([self.head_w.as_slice(), self.head_b.as_slice()]);
        v
    }

    /// [`Self::vars`], mutable.
    pub fn vars_mut(&mut self) -> Vec<&mut Vec<f32>> {
        let mut v: Vec<&mut Vec<f32>> = Vec::new();
        for l in &mut self.layers {
            match l {
                ArchLayer::Conv { w, b, bn, .. } => {
                    v.extend([w, b]);
                    if let Some(bn) = bn {
                        v.extend([&mut bn.gamma, &mut bn.beta]);
                    }
                }
                ArchLayer::Dense { w, b, .. } => v.extend([w, b]),
                ArchLayer::GlobalAvgPool | ArchLayer::Dropout { .. } => {}
            }
        }
        v.extend([&mut self.head_w, &mut self.head_b]);
        v
    }

    fn batch_norms(&self) -> impl Iterator<Item = &BatchNorm> {
        self.layers.iter().filter_map(|l| match l {
            ArchLayer::Conv { bn: Some(bn), .. } => Some(bn),
            _ => None,
        })
    }

    fn batch_norms_mut(&mut self) -> impl Iterator<Item = &mut BatchNorm> {
        self.layers.iter_mut().filter_map(|l| match l {
            ArchLayer::Conv { bn: Some(bn), .. } => Some(bn),
            _ => None,
        })
    }

    /// Forward pass on `n` NHWC pictures (`n·height·width·3` values). Training mode uses batch
    /// statistics (returned, one entry per batch-normed conv in layer order) and dropout masks
    /// drawn from `dropout_seed`; inference uses running statistics and no dropout. Returns
    /// `n·outputs` values: after tanh for a regression head, logits for class3 and bins.
    pub fn forward(
        &self,
        x: &[f32],
        n: usize,
        train: bool,
        dropout_seed: u64,
    ) -> Result<(Vec<f32>, BnStats), TrainError> {
        let (out, stats, _) = self.run(x, n, train, dropout_seed, false, None)?;
        Ok((out, stats))
    }

    /// [`Self::forward`] in training mode, keeping what [`Self::backward`] needs.
    pub fn forward_train(
        &self,
        x: &[f32],
        n: usize,
        dropout_seed: u64,
    ) -> Result<(Vec<f32>, BnStats, Tape), TrainError> {
        let (out, stats, tape) = self.run(x, n, true, dropout_seed, true, None)?;
        let tape = tape.ok_or_else(|| TrainError::Shape("forward kept no tape".into()))?;
        Ok((out, stats, tape))
    }

    /// The forward pass; keeps a [`Tape`] when `keep`, and records the dims after each body
    /// layer into `trace`.
    fn run(
        &self,
        x: &[f32],
        n: usize,
        train: bool,
        dropout_seed: u64,
        keep: bool,
        mut trace: Option<&mut Vec<Vec<usize>>>,
    ) -> Result<(Vec<f32>, BnStats, Option<Tape>), TrainError> {
        let g = &self.arch.input;
        let ch = g.channels();
        if n == 0 || x.len() != n * g.height * g.width * ch {
            return Err(TrainError::Config(format!(
                "{} input values for {n} pictures, the network takes {}x{}x{ch} (NHWC)",
                x.len(),
                g.height,
                g.width
            )));
        }
        let mut h = x.to_vec();
        let mut dims = Dims::Maps([n, g.height, g.width, ch]);
        let mut stats = Vec::new();
        let mut saved = Vec::with_capacity(self.layers.len());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(dropout_seed);
        for l in &self.layers {
            let (next, next_dims, keep_this) = match l {
                ArchLayer::Conv {
                    w,
                    b,
                    bn,
                    geom,
                    act,
                    pool,
                    maps,
                    ..
                } => {
                    let Dims::Maps(d) = dims else {
                        return Err(TrainError::Shape("a convolution after a flat layer".into()));
                    };
                    let (y, conv) = ops::conv_fwd(&h, d, w, b, *geom)?;
                    let (oh, ow) = geom
                        .out(d[1], d[2])
                        .ok_or_else(|| TrainError::Shape("conv does not fit".into()))?;
                    let yd = [n, oh, ow, *maps];
                    let (out, post) = match bn {
                        Some(bn) => {
                            let running = (!train)
                                .then_some((bn.running_mean.as_slice(), bn.running_var.as_slice()));
                            let (out, s, batch) = ops::bn_act_fwd(
                                y, yd, &bn.gamma, &bn.beta, BN_EPS, running, *act, *pool,
                            )?;
                            if let Some((mean, var)) = batch {
                                stats.push((mean, var, n * oh * ow));
                            }
                            (out, Post::Bn(s))
                        }
                        None if *pool => (ops::pool_act_fwd(&y, yd, *act)?, Post::Pool(y)),
                        None => (act.forward(&y), Post::Act(y)),
                    };
                    let od = if *pool {
                        [n, oh / 2, ow / 2, *maps]
                    } else {
                        yd
                    };
                    (out, Dims::Maps(od), Saved::Conv { conv, post })
                }
                ArchLayer::GlobalAvgPool => {
                    let Dims::Maps(d) = dims else {
                        return Err(TrainError::Shape("global pool after a flat layer".into()));
                    };
                    let out = ops::global_avg_pool(&h, d)?;
                    (out, Dims::Flat(n, d[3]), Saved::Gap(d))
                }
                ArchLayer::Dense { w, b, act } => {
                    let z = ops::dense_fwd(&h, n, w, b)?;
                    let out = act.forward(&z);
                    let units = b.len();
                    (out, Dims::Flat(n, units), Saved::Dense { x: h, z })
                }
                ArchLayer::Dropout { p } => {
                    if train && *p > 0.0 {
                        let keep = 1.0 / (1.0 - p);
                        let mask: Vec<f32> = (0..h.len())
                            .map(|_| if rng.gen::<f32>() < *p { 0.0 } else { keep })
                            .collect();
                        let out = h.iter().zip(&mask).map(|(v, m)| v * m).collect();
                        (out, dims, Saved::Dropout(Some(mask)))
                    } else {
                        (h, dims, Saved::Dropout(None))
                    }
                }
            };
            h = next;
            dims = next_dims;
            if keep {
                saved.push(keep_this);
            }
            if let Some(t) = trace.as_deref_mut() {
                t.push(dims.to_vec());
            }
        }
        let z = ops::dense_fwd(&h, n, &self.head_w, &self.head_b)?;
        let out = match self.arch.head {
            Head::Regression { .. } => Act::Tanh.forward(&z),
            Head::Class3 { .. } | Head::Bins { .. } => z,
        };
        let tape = keep.then(|| Tape {
            n,
            layers: saved,
            head_x: h,
            out: out.clone(),
        });
        Ok((out, stats, tape))
    }

    /// The gradients of every variable ([`Self::vars`] order) from the gradient `dout` of the
    /// outputs of the forward pass that kept `tape` (w.r.t. the tanh output of a regression
    /// head, the logits of the others).
    pub fn backward(&self, tape: Tape, dout: &[f32]) -> Result<Grads, TrainError> {
        let Tape {
            n,
            layers: saved,
            head_x,
            out,
        } = tape;
        if saved.len() != self.layers.len() || dout.len() != out.len() {
            return Err(TrainError::Shape(
                "backward: tape of another network".into(),
            ));
        }
        let dz = match self.arch.head {
            Head::Regression { .. } => dout
                .iter()
                .zip(&out)
                .map(|(g, t)| g * (1.0 - t * t))
                .collect(),
            Head::Class3 { .. } | Head::Bins { .. } => dout.to_vec(),
        };
        // A layer needs its input gradient when a layer with parameters lies before it.
        let first = self
            .layers
            .iter()
            .position(|l| !matches!(l, ArchLayer::Dropout { .. }));
        let wants_dx = |i: usize| first.is_some_and(|f| i > f);
        let (gx, hw, hb) = ops::dense_bwd(&head_x, n, &self.head_w, &dz, !self.layers.is_empty())?;
        drop(head_x);
        let mut per_layer: Vec<Vec<Vec<f32>>> = Vec::with_capacity(self.layers.len());
        let mut g = gx.unwrap_or_default();
        for (i, (l, s)) in self.layers.iter().zip(saved).enumerate().rev() {
            let (dx, grads) = match (l, s) {
                (
                    ArchLayer::Conv {
                        w,
                        bn,
                        geom,
                        act,
                        pool,
                        maps,
                        ..
                    },
                    Saved::Conv { conv, post },
                ) => {
                    let d = conv.dims();
                    let (oh, ow) = geom
                        .out(d[1], d[2])
                        .ok_or_else(|| TrainError::Shape("conv does not fit".into()))?;
                    let yd = [n, oh, ow, *maps];
                    let (dy, bn_grads) = match (post, bn) {
                        (Post::Bn(s), Some(bn)) => {
                            let (dy, dg, db) = ops::bn_act_bwd(s, &g, yd, &bn.gamma, *act, *pool)?;
                            (dy, Some((dg, db)))
                        }
                        (Post::Pool(y), None) => (ops::pool_act_bwd(&y, &g, yd, *act)?, None),
                        (Post::Act(y), None) => (ops::act_grad(&y, &g, *act)?, None),
                        _ => {
                            return Err(TrainError::Shape("backward: tape of another layer".into()))
                        }
                    };
                    let (dx, gw, gb) = ops::conv_bwd(conv, w, &dy, *geom, wants_dx(i))?;
                    let mut v = vec![gw, gb];
                    if let Some((dg, db)) = bn_grads {
                        v.extend([dg, db]);
                    }
                    (dx, v)
                }
                (ArchLayer::GlobalAvgPool, Saved::Gap(d)) => {
                    (Some(ops::global_avg_pool_bwd(&g, d)?), Vec::new())
                }
                (ArchLayer::Dense { w, act, .. }, Saved::Dense { x, z }) => {
                    let dz = ops::act_grad(&z, &g, *act)?;
                    let (dx, gw, gb) = ops::dense_bwd(&x, n, w, &dz, wants_dx(i))?;
                    (dx, vec![gw, gb])
                }
                (ArchLayer::Dropout { .. }, Saved::Dropout(mask)) => {
                    if let Some(m) = mask {
                        g.iter_mut().zip(&m).for_each(|(v, m)| *v *= m);
                    }
                    (Some(g), Vec::new())
                }
                _ => return Err(TrainError::Shape("backward: tape of another layer".into())),
            };
            per_layer.push(grads);
            g = dx.unwrap_or_default();
        }
        let mut grads: Grads = per_layer.into_iter().rev().flatten().collect();
        grads.extend([hw, hb]);
        Ok(grads)
    }

    /// Inference on an NCHW batch (`n·3·height·width` values): `n·outputs` values (regression:
    /// the tanh output; class3 and bins: softmax probabilities).
    pub fn predict_nchw(&self, data: &[f32], n: usize) -> Result<Vec<f32>, TrainError> {
        let g = &self.arch.input;
        let (h, w, ch) = (g.height, g.width, g.channels());
        if data.len() != n * ch * h * w {
            return Err(TrainError::Config(format!(
                "{} input values for {n} pictures of {ch}x{h}x{w}",
                data.len()
            )));
        }
        let (out, _) = self.forward(&nchw_to_nhwc(data, n, ch, h, w), n, false, 0)?;
        Ok(match self.arch.head {
            Head::Regression { .. } => out,
            Head::Class3 { .. } | Head::Bins { .. } => ops::softmax_rows(&out, self.outputs()),
        })
    }

    /// Folds one training step's batch statistics (micro-batches' [`BnStats`], combined by
    /// their counts) into the running statistics (momentum [`BN_MOMENTUM`], unbiased variance
    /// as PyTorch).
    pub fn update_bn(&mut self, stats: &[BnStats]) {
        for (i, bn) in self.batch_norms_mut().enumerate() {
            let parts: Vec<&(Vec<f32>, Vec<f32>, usize)> =
                stats.iter().filter_map(|s| s.get(i)).collect();
            let total: usize = parts.iter().map(|p| p.2).sum();
            if total < 2 {
                continue;
            }
            for c in 0..bn.running_mean.len() {
                let mean: f32 =
                    parts.iter().map(|p| p.0[c] * p.2 as f32).sum::<f32>() / total as f32;
                let ex2: f32 = parts
                    .iter()
                    .map(|p| (p.1[c] + p.0[c] * p.0[c]) * p.2 as f32)
                    .sum::<f32>()
                    / total as f32;
                let var = (ex2 - mean * mean).max(0.0) * total as f32 / (total - 1) as f32;
                bn.running_mean[c] = (1.0 - BN_MOMENTUM) * bn.running_mean[c] + BN_MOMENTUM * mean;
                bn.running_var[c] = (1.0 - BN_MOMENTUM) * bn.running_var[c] + BN_MOMENTUM * var;
            }
        }
    }

    /// All variables' values in [`Self::vars`] order, plus BN running statistics.
    pub fn state(&self) -> Result<ArchNetState, TrainError> {
        Ok(ArchNetState {
            arch: self.arch.clone(),
            vars: self.vars().into_iter().map(<[f32]>::to_vec).collect(),
            bn_running: self
                .batch_norms()
                .map(|b| (b.running_mean.clone(), b.running_var.clone()))
                .collect(),
        })
    }

    /// Restores [`Self::state`]; the state must be of the same architecture.
    pub fn load_state(&mut self, s: &ArchNetState) -> Result<(), TrainError> {
        if s.arch != self.arch {
            return Err(TrainError::Checkpoint(format!(
                "checkpoint is architecture {:?}, not {:?}",
                s.arch.name, self.arch.name
            )));
        }
        let n_bn = self.batch_norms().count();
        if s.bn_running.len() != n_bn {
            return Err(TrainError::Checkpoint(format!(
                "{} batch-norm statistics for {n_bn} batch norms",
                s.bn_running.len()
            )));
        }
        for (b, (m, v)) in self.batch_norms().zip(&s.bn_running) {
            if m.len() != b.running_mean.len() || v.len() != b.running_var.len() {
                return Err(TrainError::Checkpoint(
                    "batch-norm statistics of the wrong size".into(),
                ));
            }
        }
        {
            let vars = self.vars_mut();
            if vars.len() != s.vars.len() {
                return Err(TrainError::Checkpoint("wrong number of tensors".into()));
            }
            if let Some((i, (v, d))) = vars
                .iter()
                .zip(&s.vars)
                .enumerate()
                .find(|(_, (v, d))| v.len() != d.len())
            {
                return Err(TrainError::Checkpoint(format!(
                    "tensor {i} has {} values, the network's {}",
                    d.len(),
                    v.len()
                )));
            }
            for (v, d) in vars.into_iter().zip(&s.vars) {
                v.copy_from_slice(d);
            }
        }
        for (b, (m, v)) in self.batch_norms_mut().zip(&s.bn_running) {
            b.running_mean = m.clone();
            b.running_var = v.clone();
        }
        Ok(())
    }

    /// The inference weights in PyTorch layouts (what the ONNX writer takes): batch norm folded
    /// into the convolution before it with the running statistics, conv weights OIHW, dense
    /// weights `[out, in]` with a map stack's inputs in CHW order; dropout has no parameters.
    pub fn to_weights(&self) -> Result<ArchWeights, TrainError> {
        let mut prev = Shape::Maps(
            self.arch.input.channels(),
            self.arch.input.height,
            self.arch.input.width,
        );
        let mut layers = Vec::with_capacity(self.layers.len());
        for (l, s) in self.layers.iter().zip(&self.shapes) {
            layers.push(match l {
                ArchLayer::Conv {
                    w,
                    b,
                    bn,
                    geom,
                    c_in,
                    maps,
                    ..
                } => {
                    let (k, ci, co) = (geom.k, *c_in, *maps);
                    let m = w;
                    let mut bias = b.clone();
                    let mut scale = vec![1.0f32; co];
                    if let Some(bn) = bn {
                        let g = &bn.gamma;
                        let be = &bn.beta;
                        for o in 0..co {
                            scale[o] = g[o] / (bn.running_var[o] + BN_EPS).sqrt();
                            bias[o] = (bias[o] - bn.running_mean[o]) * scale[o] + be[o];
                        }
                    }
                    let mut weight = vec![0f32; m.len()];
                    for o in 0..co {
                        for c in 0..ci {
                            for ky in 0..k {
                                for kx in 0..k {
                                    weight[((o * ci + c) * k + ky) * k + kx] =
                                        m[((ky * k + kx) * ci + c) * co + o] * scale[o];
                                }
                            }
                        }
                    }
                    LayerParams::Conv { weight, bias }
                }
                ArchLayer::Dense { w, b, .. } => {
                    let units = channels(*s);
                    LayerParams::Dense {
                        weight: dense_out(w, prev, units),
                        bias: b.clone(),
                    }
                }
                ArchLayer::GlobalAvgPool | ArchLayer::Dropout { .. } => LayerParams::None,
            });
            prev = *s;
        }
        Ok(ArchWeights {
            layers,
            head_weight: dense_out(&self.head_w, prev, self.outputs()),
            head_bias: self.head_b.clone(),
        })
    }
}

/// The layout of an activation between layers.
#[derive(Debug, Clone, Copy)]
enum Dims {
    /// NHWC maps.
    Maps([usize; 4]),
    /// `n` rows of `k` values.
    Flat(usize, usize),
}

impl Dims {
    fn to_vec(self) -> Vec<usize> {
        match self {
            Dims::Maps(d) => d.to_vec(),
            Dims::Flat(n, k) => vec![n, k],
        }
    }
}

/// What a convolution layer's forward kept after the convolution itself.
#[derive(Debug)]
enum Post {
    /// Batch norm + activation (+ pool).
    Bn(BnSaved),
    /// The convolution output before the fused pool + activation.
    Pool(Vec<f32>),
    /// The convolution output before the activation.
    Act(Vec<f32>),
}

/// What one body layer's forward kept for the backward.
#[derive(Debug)]
enum Saved {
    Conv { conv: ConvSaved, post: Post },
    Gap([usize; 4]),
    Dense { x: Vec<f32>, z: Vec<f32> },
    Dropout(Option<Vec<f32>>),
}

/// What a training forward pass ([`ArchNet::forward_train`]) keeps for [`ArchNet::backward`]:
/// per layer its inputs or intermediate values, the head's input and the outputs.
#[derive(Debug)]
pub struct Tape {
    n: usize,
    layers: Vec<Saved>,
    head_x: Vec<f32>,
    out: Vec<f32>,
}

/// The loss of `n` outputs of a head (`outs` per sample) against their targets and its
/// gradient w.r.t. those outputs, both divided by `n_total` (the whole batch's size, so that
/// micro-batches add up): the squared error of the tanh output (regression), the cross-entropy
/// `-Σ t·log softmax(z)` of the logits against the one-hot or soft targets (class3, bins).
pub fn head_loss(
    head: &Head,
    out: &[f32],
    targets: &[f32],
    outs: usize,
    n_total: usize,
) -> Result<(f64, Vec<f32>), TrainError> {
    if out.len() != targets.len() || outs == 0 || !out.len().is_multiple_of(outs) {
        return Err(TrainError::Shape(format!(
            "{} outputs for {} targets",
            out.len(),
            targets.len()
        )));
    }
    let k = 1.0 / n_total.max(1) as f32;
    match head {
        Head::Regression { .. } => {
            let loss = out
                .iter()
                .zip(targets)
                .map(|(o, t)| f64::from(o - t).powi(2))
                .sum::<f64>();
            let grad = out
                .iter()
                .zip(targets)
                .map(|(o, t)| 2.0 * (o - t) * k)
                .collect();
            Ok((loss * f64::from(k), grad))
        }
        Head::Class3 { .. } | Head::Bins { .. } => {
            let lsm = ops::log_softmax_rows(out, outs);
            let mut loss = 0f64;
            let mut grad = Vec::with_capacity(out.len());
            for (l, t) in lsm.chunks_exact(outs).zip(targets.chunks_exact(outs)) {
                let mass: f32 = t.iter().sum();
                loss -= l.iter().zip(t).map(|(l, t)| f64::from(l * t)).sum::<f64>();
                grad.extend(l.iter().zip(t).map(|(l, t)| (l.exp() * mass - t) * k));
            }
            Ok((loss * f64::from(k), grad))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::arch::InputGeometry;

    fn rnd(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| r.gen_range(lo..hi)).collect()
    }

    /// A non-square input and every layer kind: a strided, padded conv fused with its pool
    /// (no BN), a padded conv with BN and no pool, a valid conv fused with a pool of an odd
    /// output, a strided 1x1 conv with BN, dense from a map stack, dropout, dense, class3.
    fn custom_arch() -> Arch {
        let conv = |k, maps, stride, pad, batch_norm, act, pool| Layer::Conv {
            k,
            maps,
            stride,
            pad,
            batch_norm,
            act,
            pool,
        };
        Arch {
            name: "test-64x48".into(),
            input: InputGeometry::full_frame(64, 48),
            layers: vec![
                conv(5, 8, 2, 2, false, Activation::Leaky { alpha: 0.1 }, true),
                conv(3, 12, 1, 1, true, Activation::Tanh, false),
                conv(3, 6, 1, 0, false, Activation::Relu, true),
                conv(1, 5, 2, 0, true, Activation::Relu, false),
                Layer::Dense {
                    units: 10,
                    act: Activation::Relu,
                },
                Layer::Dropout { p: 0.3 },
                Layer::Dense {
                    units: 7,
                    act: Activation::Tanh,
                },
            ],
            head: Head::Class3 { beta_deg: 15.0 },
            init: Init::Giusti,
        }
    }

    fn archs() -> Vec<Arch> {
        let mut v: Vec<Arch> = [
            "small-bins-full-frame",
            "trailnet-bins-full-frame",
            "leaky0.05",
        ]
        .iter()
        .map(|n| Arch::preset(n).unwrap())
        .collect();
        v.push(custom_arch());
        v
    }

    fn input(arch: &Arch, n: usize, seed: u64) -> Vec<f32> {
        rnd(n * arch.input.input_len(), seed, -1.0, 1.0)
    }

    fn nhwc(arch: &Arch, data: &[f32], n: usize) -> Vec<f32> {
        let (h, w) = (arch.input.height, arch.input.width);
        nchw_to_nhwc(data, n, arch.input.channels(), h, w)
    }

    /// A plain NCHW forward of one picture from the inference weights (the definition: conv
    /// with zero padding, activation, then the 2x2 max-pool; CHW flatten; softmax heads).
    fn reference(arch: &Arch, w: &ArchWeights, x: &[f32]) -> Vec<f32> {
        let (mut c, mut h, mut wd) = (arch.input.channels(), arch.input.height, arch.input.width);
        let mut v = x.to_vec();
        for (l, p) in arch.layers.iter().zip(&w.layers) {
            match (*l, p) {
                (
                    Layer::Conv {
                        k,
                        maps,
                        stride,
                        pad,
                        act,
                        pool,
                        ..
                    },
                    LayerParams::Conv { weight, bias },
                ) => {
                    let oh = (h + 2 * pad - k) / stride + 1;
                    let ow = (wd + 2 * pad - k) / stride + 1;
                    let mut y = vec![0f32; maps * oh * ow];
                    for o in 0..maps {
                        for oy in 0..oh {
                            for ox in 0..ow {
                                let mut s = f64::from(bias[o]);
                                for ci in 0..c {
                                    for ky in 0..k {
                                        for kx in 0..k {
                                            let iy = (oy * stride + ky) as isize - pad as isize;
                                            let ix = (ox * stride + kx) as isize - pad as isize;
                                            if iy < 0
                                                || ix < 0
                                                || iy >= h as isize
                                                || ix >= wd as isize
                                            {
                                                continue;
                                            }
                                            let (iy, ix) = (iy as usize, ix as usize);
                                            s +=
                                                f64::from(weight[((o * c + ci) * k + ky) * k + kx])
                                                    * f64::from(v[(ci * h + iy) * wd + ix]);
                                        }
                                    }
                                }
                                y[(o * oh + oy) * ow + ox] = act.apply(s as f32);
                            }
                        }
                    }
                    (c, h, wd, v) = (maps, oh, ow, y);
                    if pool {
                        let (ph, pw) = (h / 2, wd / 2);
                        let mut z = vec![0f32; c * ph * pw];
                        for ch in 0..c {
                            for py in 0..ph {
                                for px in 0..pw {
                                    let at = |dy: usize, dx: usize| {
                                        v[(ch * h + 2 * py + dy) * wd + 2 * px + dx]
                                    };
                                    z[(ch * ph + py) * pw + px] =
                                        at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
                                }
                            }
                        }
                        (h, wd, v) = (ph, pw, z);
                    }
                }
                (Layer::GlobalAvgPool, LayerParams::None) => {
                    v = (0..c)
                        .map(|ch| {
                            v[ch * h * wd..(ch + 1) * h * wd].iter().sum::<f32>() / (h * wd) as f32
                        })
                        .collect();
                    (h, wd) = (1, 1);
                }
                (Layer::Dense { units, act }, LayerParams::Dense { weight, bias }) => {
                    v = linear(weight, bias, &v, units)
                        .into_iter()
                        .map(|z| act.apply(z))
                        .collect();
                    (c, h, wd) = (units, 1, 1);
                }
                (Layer::Dropout { .. }, LayerParams::None) => {}
                other => panic!("layer and weights differ: {other:?}"),
            }
        }
        let z = linear(&w.head_weight, &w.head_bias, &v, arch.head.outputs());
        match arch.head {
            Head::Regression { .. } => z.iter().map(|v| v.tanh()).collect(),
            _ => {
                let m = z.iter().fold(f32::MIN, |a, b| a.max(*b));
                let e: Vec<f32> = z.iter().map(|v| (v - m).exp()).collect();
                let s: f32 = e.iter().sum();
                e.iter().map(|v| v / s).collect()
            }
        }
    }

    fn linear(w: &[f32], b: &[f32], x: &[f32], units: usize) -> Vec<f32> {
        (0..units)
            .map(|j| {
                let row = &w[j * x.len()..(j + 1) * x.len()];
                (f64::from(b[j])
                    + row
                        .iter()
                        .zip(x)
                        .map(|(a, v)| f64::from(*a) * f64::from(*v))
                        .sum::<f64>()) as f32
            })
            .collect()
    }

    /// Non-trivial batch norm: gamma, beta random; running statistics near one batch's.
    fn perturb_bn(net: &mut ArchNet, seed: u64) {
        let x = nhwc(net.arch(), &input(net.arch(), 3, seed), 3);
        let (_, stats) = net.forward(&x, 3, true, 0).unwrap();
        for (i, (bn, (m, v, _))) in net.batch_norms_mut().zip(stats).enumerate() {
            let n = m.len();
            let s = seed + 10 * i as u64;
            bn.gamma = rnd(n, s, 0.5, 1.5);
            bn.beta = rnd(n, s + 1, -0.2, 0.2);
            let dm = rnd(n, s + 2, -0.1, 0.1);
            let fv = rnd(n, s + 3, 0.8, 1.2);
            bn.running_mean = m.iter().zip(&dm).map(|(a, b)| a + b).collect();
            bn.running_var = v.iter().zip(&fv).map(|(a, b)| a * b).collect();
        }
    }

    fn targets(arch: &Arch, headings: &[f64]) -> Vec<f32> {
        let m = arch.heading_map();
        headings.iter().flat_map(|h| m.target(*h)).collect()
    }

    /// The mean loss of a training forward of `n` pictures, and its gradients.
    fn loss_and_grads(net: &ArchNet, x: &[f32], n: usize, t: &[f32]) -> (f64, Grads, BnStats) {
        let (out, stats, tape) = net.forward_train(x, n, 7).unwrap();
        let (l, dout) = head_loss(&net.arch().head, &out, t, net.outputs(), n).unwrap();
        (l, net.backward(tape, &dout).unwrap(), stats)
    }

    fn sgd_step(net: &mut ArchNet, x: &[f32], n: usize, t: &[f32], lr: f32) -> (f64, BnStats) {
        let (l, g, stats) = loss_and_grads(net, x, n, t);
        for (v, g) in net.vars_mut().into_iter().zip(&g) {
            v.iter_mut().zip(g).for_each(|(v, g)| *v -= lr * g);
        }
        (l, stats)
    }

    /// The backward pass against central differences of the loss along a random direction of
    /// all parameters at once (training mode: batch statistics, a fixed dropout mask), for
    /// every head, every conv kind (fused pool, batch norm with and without pool, plain), the
    /// global pool, dense layers and dropout; the gradients have the variables' sizes.
    #[test]
    fn gradients_match_finite_differences_of_the_loss() {
        let mut plain = custom_arch();
        plain.name = "test-plain".into();
        plain.layers = vec![
            Layer::Conv {
                k: 3,
                maps: 4,
                stride: 2,
                pad: 1,
                batch_norm: false,
                act: Activation::Tanh,
                pool: false,
            },
            Layer::Conv {
                k: 3,
                maps: 6,
                stride: 1,
                pad: 1,
                batch_norm: true,
                act: Activation::Tanh,
                pool: true,
            },
            Layer::GlobalAvgPool,
            Layer::Dropout { p: 0.2 },
        ];
        plain.head = Head::Regression { range_deg: 60.0 };
        let mut all = archs();
        all.push(plain);
        for (i, arch) in all.iter().enumerate() {
            let net = ArchNet::init(arch, 100 + i as u64).unwrap();
            let n = 3;
            let x = nhwc(arch, &input(arch, n, 200 + i as u64), n);
            let t = targets(arch, &[60.0, 95.0, 130.0]);
            let (_, g, _) = loss_and_grads(&net, &x, n, &t);
            let sizes: Vec<usize> = net.vars().iter().map(|v| v.len()).collect();
            assert_eq!(
                g.iter().map(Vec::len).collect::<Vec<_>>(),
                sizes,
                "{}",
                arch.name
            );
            let dir: Vec<Vec<f32>> = sizes
                .iter()
                .enumerate()
                .map(|(k, &len)| rnd(len, 300 + k as u64, -1.0, 1.0))
                .collect();
            let along: f64 = g
                .iter()
                .zip(&dir)
                .flat_map(|(g, d)| g.iter().zip(d))
                .map(|(g, d)| f64::from(*g) * f64::from(*d))
                .sum();
            // Small enough that few ReLU, max-pool or batch-norm kinks are crossed (the figures
            // converge as it shrinks: TrailNet-bins -16.6, -15.7, -14.6 at 1e-3, 3e-4, 1e-4
            // against -14.57), large enough for f32.
            let eps = 1e-4f32;
            let at = |e: f32| {
                let mut moved = ArchNet::init(arch, 100 + i as u64).unwrap();
                for (v, d) in moved.vars_mut().into_iter().zip(&dir) {
                    v.iter_mut().zip(d).for_each(|(v, d)| *v += e * d);
                }
                loss_and_grads(&moved, &x, n, &t).0
            };
            let numeric = (at(eps) - at(-eps)) / (2.0 * f64::from(eps));
            assert!(
                (numeric - along).abs() <= 0.03 * numeric.abs().max(along.abs()) + 1e-4,
                "{}: finite differences {numeric}, backward {along}",
                arch.name
            );
            assert!(
                along.abs() > 1e-3,
                "{}: a vanishing gradient {along}",
                arch.name
            );
        }
    }

    #[test]
    fn forward_shapes_follow_the_arch() {
        for arch in archs() {
            let net = ArchNet::init(&arch, 1).unwrap();
            let n = 2;
            let x = nhwc(&arch, &input(&arch, n, 2), n);
            for train in [true, false] {
                let mut trace = Vec::new();
                let (out, stats, _) = net.run(&x, n, train, 3, false, Some(&mut trace)).unwrap();
                let want: Vec<Vec<usize>> = arch
                    .shapes()
                    .unwrap()
                    .iter()
                    .take(arch.layers.len())
                    .map(|s| match *s {
                        Shape::Maps(c, h, w) => vec![n, h, w, c],
                        Shape::Flat(k) => vec![n, k],
                    })
                    .collect();
                assert_eq!(trace, want, "{}", arch.name);
                assert_eq!(out.len(), n * arch.head.outputs(), "{}", arch.name);
                let n_bn = arch
                    .layers
                    .iter()
                    .filter(|l| {
                        matches!(
                            l,
                            Layer::Conv {
                                batch_norm: true,
                                ..
                            }
                        )
                    })
                    .count();
                assert_eq!(stats.len(), if train { n_bn } else { 0 });
            }
            let params: usize = net.vars().iter().map(|v| v.len()).sum();
            assert_eq!(params, arch.param_count().unwrap(), "{}", arch.name);
            assert!(net.forward(&x[..x.len() - 3], n, false, 0).is_err());
        }
    }

    #[test]
    fn to_weights_matches_a_plain_nchw_reference() {
        for (i, arch) in archs().into_iter().enumerate() {
            let mut net = ArchNet::init(&arch, 10 + i as u64).unwrap();
            perturb_bn(&mut net, 20 + i as u64);
            let w = net.to_weights().unwrap();
            let n = 2;
            let x = input(&arch, n, 30 + i as u64);
            let got = net.predict_nchw(&x, n).unwrap();
            let len = arch.input.input_len();
            let want: Vec<f32> = (0..n)
                .flat_map(|b| reference(&arch, &w, &x[b * len..(b + 1) * len]))
                .collect();
            assert_eq!(got.len(), want.len());
            let err = got
                .iter()
                .zip(&want)
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(err < 1e-4, "{}: {err} ({got:?} vs {want:?})", arch.name);
            // The outputs are not trivially equal (all zeros or one-hot).
            let spread = want.iter().fold(0f32, |m, v| m.max(v.abs()))
                - want.iter().fold(f32::MAX, |m, v| m.min(v.abs()));
            assert!(spread > 1e-4, "{}: {want:?}", arch.name);

            // Back from the weights: exact without batch norm.
            let back = ArchNet::from_weights(&arch, &w).unwrap();
            let has_bn = net.batch_norms().count() > 0;
            if !has_bn {
                assert_eq!(back.to_weights().unwrap(), w, "{}", arch.name);
                assert_eq!(back.predict_nchw(&x, n).unwrap(), got, "{}", arch.name);
            }
        }
        let arch = custom_arch();
        let mut w = ArchNet::init(&arch, 1).unwrap().to_weights().unwrap();
        w.head_bias.push(0.0);
        assert!(ArchNet::from_weights(&arch, &w).is_err());
    }

    #[test]
    fn init_follows_the_arch_init() {
        let he = ArchNet::init(&Arch::preset("small-bins-full-frame").unwrap(), 1).unwrap();
        let w = he.to_weights().unwrap();
        let LayerParams::Conv { weight, bias } = &w.layers[1] else {
            panic!("conv");
        };
        // Kaiming uniform for ReLU, fan-in 3·3·32: bound sqrt(2)·sqrt(3/288) = 0.144.
        let max = weight.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(max > 0.13 && max <= 0.1444, "{max}");
        // BN folded with identity statistics: zero conv bias stays zero.
        assert!(bias.iter().all(|b| *b == 0.0));
        let gi = ArchNet::init(&Arch::preset("leaky0.05").unwrap(), 1).unwrap();
        for v in gi.vars() {
            let d = v;
            let max = d.iter().fold(0f32, |m, v| m.max(v.abs()));
            assert!(max <= 0.05 && (d.len() < 10 || max > 0.03), "{max}");
        }
        let a = ArchNet::init(&custom_arch(), 5).unwrap().state().unwrap();
        let b = ArchNet::init(&custom_arch(), 5).unwrap().state().unwrap();
        let c = ArchNet::init(&custom_arch(), 6).unwrap().state().unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn sgd_steps_reduce_the_loss_on_a_fixed_batch() {
        for (i, arch) in archs().into_iter().enumerate() {
            let mut net = ArchNet::init(&arch, 40 + i as u64).unwrap();
            let n = 4;
            let x = nhwc(&arch, &input(&arch, n, 50 + i as u64), n);
            let t = targets(&arch, &[55.0, 80.0, 100.0, 135.0]);
            let mut losses = Vec::new();
            for _ in 0..6 {
                let (l, stats) = sgd_step(&mut net, &x, n, &t, 0.02);
                net.update_bn(&[stats]);
                losses.push(l);
            }
            assert!(
                losses.iter().all(|l| l.is_finite()),
                "{}: {losses:?}",
                arch.name
            );
            assert!(
                losses[5] < losses[0],
                "{}: the loss did not fall: {losses:?}",
                arch.name
            );
        }
    }

    #[test]
    fn update_bn_moves_the_running_statistics() {
        let arch = custom_arch();
        let mut net = ArchNet::init(&arch, 1).unwrap();
        let x = nhwc(&arch, &input(&arch, 3, 2), 3);
        let (_, stats) = net.forward(&x, 3, true, 0).unwrap();
        assert_eq!(stats.len(), 2);
        net.update_bn(std::slice::from_ref(&stats));
        let bn: Vec<&BatchNorm> = net.batch_norms().collect();
        for (b, (m, v, count)) in bn.iter().zip(&stats) {
            for c in 0..m.len() {
                assert!((b.running_mean[c] - 0.1 * m[c]).abs() < 1e-6);
                let unbiased = v[c] * *count as f32 / (*count - 1) as f32;
                assert!((b.running_var[c] - (0.9 + 0.1 * unbiased)).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn state_round_trips_and_checks_the_arch() {
        for (i, arch) in archs().into_iter().enumerate() {
            let mut net = ArchNet::init(&arch, 60 + i as u64).unwrap();
            let x = nhwc(&arch, &input(&arch, 2, 70), 2);
            let t = targets(&arch, &[70.0, 110.0]);
            let (_, stats) = sgd_step(&mut net, &x, 2, &t, 0.01);
            net.update_bn(&[stats]);
            let s = net.state().unwrap();
            let json = serde_json::to_string(&s).unwrap();
            let s2: ArchNetState = serde_json::from_str(&json).unwrap();
            assert_eq!(s2, s);
            let mut other = ArchNet::init(&arch, 99).unwrap();
            other.load_state(&s2).unwrap();
            assert_eq!(other.state().unwrap(), s, "{}", arch.name);
            let pic = input(&arch, 1, 80);
            assert_eq!(
                other.predict_nchw(&pic, 1).unwrap(),
                net.predict_nchw(&pic, 1).unwrap()
            );
        }
        let s = ArchNet::init(&custom_arch(), 1).unwrap().state().unwrap();
        let mut leaky = ArchNet::init(&Arch::preset("leaky0.05").unwrap(), 1).unwrap();
        assert!(leaky.load_state(&s).is_err());
        let mut bad = s.clone();
        bad.vars.pop();
        assert!(ArchNet::init(&custom_arch(), 1)
            .unwrap()
            .load_state(&bad)
            .is_err());
    }

    /// Samples/s of a training step (forward in training mode, loss, backward, SGD update) at
    /// batch 16 on one thread, for ArchNet's presets. `cargo test --release --lib arch_net_bench --
    /// --ignored --nocapture`.
    #[test]
    #[ignore = "benchmark"]
    fn arch_net_bench() {
        super::super::keep_freed_memory();
        let n = 16;
        let steps: usize = std::env::var("ARCH_BENCH_STEPS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(10);
        fn time(n: usize, steps: usize, mut step: impl FnMut()) -> f64 {
            step();
            step();
            let t0 = std::time::Instant::now();
            for _ in 0..steps {
                step();
            }
            (steps * n) as f64 / t0.elapsed().as_secs_f64()
        }
        for name in [
            "small-bins-full-frame",
            "trailnet-bins-full-frame",
            "leaky0.05",
        ] {
            let arch = Arch::preset(name).unwrap();
            let mut net = ArchNet::init(&arch, 1).unwrap();
            let x = nhwc(&arch, &input(&arch, n, 2), n);
            let headings: Vec<f64> = (0..n).map(|i| 40.0 + 6.0 * i as f64).collect();
            let t = targets(&arch, &headings);
            let sps = time(n, steps, || {
                let (_, stats) = sgd_step(&mut net, &x, n, &t, 1e-4);
                net.update_bn(&[stats]);
            });
            println!("ArchNet {name}: batch {n}, {sps:.1} samples/s");
        }
    }
}
