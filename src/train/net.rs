//! The trainable TrailNet: candle variables in channels-last layouts, the forward pass for training
//! and inference (custom ops from [`super::ops`]), the paper's nine variants plus the 3-class head,
//! and the conversion to/from [`TrailNetWeights`] (PyTorch layouts) for ONNX export, with batch
//! norm folded into the convolutions and dropout dropped (identity at inference).

use candle_core::{DType, Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::ops::{conv_pool_act, conv_rows, pool_act, Act};
use super::TrainError;
use crate::model::onnx::{Activation, TrailNetWeights, CONV_K, CONV_MAPS, FLAT, HIDDEN};
use crate::model::INPUT_SIDE;

/// Batch-norm epsilon (PyTorch's default).
pub const BN_EPS: f32 = 1e-5;
/// Running-statistics momentum (PyTorch's default).
pub const BN_MOMENTUM: f32 = 0.1;

/// The output head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Head {
    /// One output through tanh, in [-1, 1], trained with MSE (the paper's regressor).
    Regression,
    /// Left / straight / right through softmax, trained with cross-entropy (the sanity check).
    Class3,
}

/// A network variant: hidden activation, dropout, batch norm and head.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    /// Activation of the conv blocks and of the dense layer.
    pub activation: Activation,
    /// Dropout probability after the dense layer's activation (0 = none).
    pub dropout: f32,
    /// Batch norm after every convolution (before the activation).
    pub batch_norm: bool,
    /// The head.
    pub head: Head,
}

impl Variant {
    /// The paper's nine variants, by name.
    pub const NAMES: [&'static str; 9] = [
        "tanh",
        "relu",
        "relu-dropout0.2",
        "relu-dropout0.3",
        "relu-dropout0.5",
        "relu-bn",
        "leaky0.01",
        "leaky0.05",
        "leaky0.1",
    ];

    /// Parses a name from [`Self::NAMES`], optionally suffixed `-class3` for the 3-class head.
    pub fn parse(name: &str) -> Result<Self, TrainError> {
        let (base, head) = match name.strip_suffix("-class3") {
            Some(b) => (b, Head::Class3),
            None => (name, Head::Regression),
        };
        let v = |activation, dropout, batch_norm| Variant {
            activation,
            dropout,
            batch_norm,
            head,
        };
        Ok(match base {
            "tanh" => v(Activation::Tanh, 0.0, false),
            "relu" => v(Activation::Relu, 0.0, false),
            "relu-dropout0.2" => v(Activation::Relu, 0.2, false),
            "relu-dropout0.3" => v(Activation::Relu, 0.3, false),
            "relu-dropout0.5" => v(Activation::Relu, 0.5, false),
            "relu-bn" => v(Activation::Relu, 0.0, true),
            "leaky0.01" => v(Activation::Leaky { alpha: 0.01 }, 0.0, false),
            "leaky0.05" => v(Activation::Leaky { alpha: 0.05 }, 0.0, false),
            "leaky0.1" => v(Activation::Leaky { alpha: 0.1 }, 0.0, false),
            _ => {
                return Err(TrainError::Config(format!(
                    "unknown variant {name:?}; known: {} (append -class3 for the 3-class head)",
                    Self::NAMES.join(", ")
                )))
            }
        })
    }

    /// The canonical name (inverse of [`Self::parse`]).
    pub fn name(&self) -> String {
        let mut s = match self.activation {
            Activation::Tanh => "tanh".to_string(),
            Activation::Relu => "relu".to_string(),
            Activation::Leaky { alpha } => format!("leaky{alpha}"),
        };
        if self.dropout > 0.0 {
            s.push_str(&format!("-dropout{}", self.dropout));
        }
        if self.batch_norm {
            s.push_str("-bn");
        }
        if self.head == Head::Class3 {
            s.push_str("-class3");
        }
        s
    }

    /// Number of outputs of the head.
    pub fn outputs(&self) -> usize {
        match self.head {
            Head::Regression => 1,
            Head::Class3 => 3,
        }
    }

    fn act(&self) -> Act {
        match self.activation {
            Activation::Tanh => Act::Tanh,
            Activation::Relu => Act::Relu,
            Activation::Leaky { alpha } => Act::Leaky(alpha),
        }
    }
}

/// Batch-norm parameters and running statistics of one conv layer.
#[derive(Debug)]
pub struct BatchNorm {
    /// Scale, `[32]`.
    pub gamma: Var,
    /// Shift, `[32]`.
    pub beta: Var,
    /// Running mean (not trained by gradient).
    pub running_mean: Vec<f32>,
    /// Running variance (unbiased, as PyTorch).
    pub running_var: Vec<f32>,
}

/// The trainable network. Conv weights are `[k·k·c_in, 32]` (rows `(ky, kx, c)`), dense-1 is
/// `[288, 200]` with rows in HWC order, the head `[200, outputs]`.
#[derive(Debug)]
pub struct Net {
    /// The variant.
    pub variant: Variant,
    /// Conv weights.
    pub conv_w: Vec<Var>,
    /// Conv biases.
    pub conv_b: Vec<Var>,
    /// Batch norm of each conv (empty without BN).
    pub bn: Vec<BatchNorm>,
    /// Dense-1 weight.
    pub fc1_w: Var,
    /// Dense-1 bias.
    pub fc1_b: Var,
    /// Head weight.
    pub fc2_w: Var,
    /// Head bias.
    pub fc2_b: Var,
}

/// Per-conv batch statistics of one forward pass in training mode: (mean, biased var, count).
pub type BnStats = Vec<(Vec<f32>, Vec<f32>, usize)>;

fn conv_in(i: usize) -> usize {
    if i == 0 {
        3
    } else {
        CONV_MAPS
    }
}

/// NCHW f32 (as [`crate::dataset::Batch`] holds it) -> NHWC.
pub fn nchw_to_nhwc(data: &[f32], n: usize, c: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; data.len()];
    for b in 0..n {
        for ch in 0..c {
            let src = &data[(b * c + ch) * h * w..(b * c + ch + 1) * h * w];
            for (p, v) in src.iter().enumerate() {
                out[(b * h * w + p) * c + ch] = *v;
            }
        }
    }
    out
}

fn var(data: Vec<f32>, shape: &[usize]) -> Result<Var, TrainError> {
    Ok(Var::from_vec(data, shape, &Device::Cpu)?)
}

fn vec_of(v: &Var) -> Result<Vec<f32>, TrainError> {
    Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?)
}

impl Net {
    /// Giusti's init: U(-0.05, 0.05) from a seeded ChaCha8 stream (the same draws as
    /// [`TrailNetWeights::seeded_uniform`]); BN starts at gamma 1, beta 0.
    pub fn init(variant: Variant, seed: u64) -> Result<Self, TrainError> {
        let mut w = TrailNetWeights::seeded_uniform(variant.activation, seed, 0.05);
        if variant.head == Head::Class3 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xc1a5_5e53);
            w.fc2_weight = (0..3 * HIDDEN)
                .map(|_| rng.gen_range(-0.05f32..=0.05))
                .collect();
            w.fc2_bias = (0..3).map(|_| rng.gen_range(-0.05f32..=0.05)).collect();
        }
        Self::from_weights(variant, &w)
    }

    /// Builds the network from PyTorch-layout weights (BN, if any, starts at identity).
    pub fn from_weights(variant: Variant, w: &TrailNetWeights) -> Result<Self, TrainError> {
        let k = CONV_K;
        let mut conv_w = Vec::new();
        let mut conv_b = Vec::new();
        for i in 0..4 {
            let ci = conv_in(i);
            let src = &w.conv_weight[i];
            let mut m = vec![0f32; k * k * ci * CONV_MAPS];
            for o in 0..CONV_MAPS {
                for c in 0..ci {
                    for ky in 0..k {
                        for kx in 0..k {
                            m[((ky * k + kx) * ci + c) * CONV_MAPS + o] =
                                src[((o * ci + c) * k + ky) * k + kx];
                        }
                    }
                }
            }
            conv_w.push(var(m, &[k * k * ci, CONV_MAPS])?);
            conv_b.push(var(w.conv_bias[i].clone(), &[CONV_MAPS])?);
        }
        let mut fc1 = vec![0f32; FLAT * HIDDEN];
        for j in 0..HIDDEN {
            for c in 0..CONV_MAPS {
                for p in 0..9 {
                    fc1[(p * CONV_MAPS + c) * HIDDEN + j] = w.fc1_weight[j * FLAT + c * 9 + p];
                }
            }
        }
        let outs = variant.outputs();
        if w.fc2_weight.len() != outs * HIDDEN || w.fc2_bias.len() != outs {
            return Err(TrainError::Config(format!(
                "head has {} weights, the variant needs {}",
                w.fc2_weight.len(),
                outs * HIDDEN
            )));
        }
        let mut fc2 = vec![0f32; HIDDEN * outs];
        for o in 0..outs {
            for j in 0..HIDDEN {
                fc2[j * outs + o] = w.fc2_weight[o * HIDDEN + j];
            }
        }
        let bn = if variant.batch_norm {
            (0..4)
                .map(|_| {
                    Ok(BatchNorm {
                        gamma: var(vec![1.0; CONV_MAPS], &[CONV_MAPS])?,
                        beta: var(vec![0.0; CONV_MAPS], &[CONV_MAPS])?,
                        running_mean: vec![0.0; CONV_MAPS],
                        running_var: vec![1.0; CONV_MAPS],
                    })
                })
                .collect::<Result<Vec<_>, TrainError>>()?
        } else {
            Vec::new()
        };
        Ok(Self {
            variant,
            conv_w,
            conv_b,
            bn,
            fc1_w: var(fc1, &[FLAT, HIDDEN])?,
            fc1_b: var(w.fc1_bias.clone(), &[HIDDEN])?,
            fc2_w: var(fc2, &[HIDDEN, outs])?,
            fc2_b: var(w.fc2_bias.clone(), &[outs])?,
        })
    }

    /// All trainable variables in a fixed order (checkpoints and optimisers rely on it).
    pub fn vars(&self) -> Vec<&Var> {
        let mut v: Vec<&Var> = Vec::new();
        for i in 0..4 {
            v.push(&self.conv_w[i]);
            v.push(&self.conv_b[i]);
        }
        for b in &self.bn {
            v.push(&b.gamma);
            v.push(&b.beta);
        }
        v.extend([&self.fc1_w, &self.fc1_b, &self.fc2_w, &self.fc2_b]);
        v
    }

    /// Forward pass on NHWC input `[n, 101, 101, 3]`. Training mode uses batch statistics (returned)
    /// and the dropout mask drawn from `dropout_seed`; inference uses running statistics and no
    /// dropout. Returns the head output: `[n, 1]` after tanh, or `[n, 3]` logits.
    pub fn forward(
        &self,
        x: &Tensor,
        train: bool,
        dropout_seed: u64,
    ) -> Result<(Tensor, BnStats), TrainError> {
        let act = self.variant.act();
        let mut h = x.clone();
        let mut stats = Vec::new();
        for i in 0..4 {
            if self.bn.get(i).is_none() {
                // Convolution, pool and activation in one op (no batch norm in between).
                h = conv_pool_act(
                    &h,
                    self.conv_w[i].as_tensor(),
                    self.conv_b[i].as_tensor(),
                    CONV_K,
                    i > 0,
                    act,
                )?;
                continue;
            }
            let (mut rows, [n, oh, ow]) = conv_rows(
                &h,
                self.conv_w[i].as_tensor(),
                self.conv_b[i].as_tensor(),
                CONV_K,
                i > 0,
            )?;
            if let Some(bn) = self.bn.get(i) {
                let (mean, var_t) = if train {
                    let mean = rows.mean_keepdim(0)?;
                    let centred = rows.broadcast_sub(&mean)?;
                    let var_t = centred.sqr()?.mean_keepdim(0)?;
                    stats.push((
                        mean.flatten_all()?.to_vec1::<f32>()?,
                        var_t.flatten_all()?.to_vec1::<f32>()?,
                        n * oh * ow,
                    ));
                    (mean, var_t)
                } else {
                    (
                        Tensor::from_slice(&bn.running_mean, (1, CONV_MAPS), &Device::Cpu)?,
                        Tensor::from_slice(&bn.running_var, (1, CONV_MAPS), &Device::Cpu)?,
                    )
                };
                let inv = (var_t + f64::from(BN_EPS))?.sqrt()?.recip()?;
                rows = rows
                    .broadcast_sub(&mean)?
                    .broadcast_mul(&inv)?
                    .broadcast_mul(bn.gamma.as_tensor())?
                    .broadcast_add(bn.beta.as_tensor())?;
            }
            h = pool_act(&rows.reshape((n, oh, ow, CONV_MAPS))?, act)?;
        }
        let n = h.dim(0)?;
        let flat = h.reshape((n, FLAT))?;
        let mut z = act.apply(
            &flat
                .matmul(self.fc1_w.as_tensor())?
                .broadcast_add(self.fc1_b.as_tensor())?,
        )?;
        let p = self.variant.dropout;
        if train && p > 0.0 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(dropout_seed);
            let keep = 1.0 / (1.0 - p);
            let mask: Vec<f32> = (0..n * HIDDEN)
                .map(|_| if rng.gen::<f32>() < p { 0.0 } else { keep })
                .collect();
            z = (z * Tensor::from_vec(mask, (n, HIDDEN), &Device::Cpu)?)?;
        }
        let out = z
            .matmul(self.fc2_w.as_tensor())?
            .broadcast_add(self.fc2_b.as_tensor())?;
        let out = match self.variant.head {
            Head::Regression => out.tanh()?,
            Head::Class3 => out,
        };
        Ok((out, stats))
    }

    /// Inference on an NCHW batch (`n·3·101·101` values): `n·outputs` values (regression: tanh
    /// output; class3: softmax probabilities).
    pub fn predict_nchw(&self, data: &[f32], n: usize) -> Result<Vec<f32>, TrainError> {
        let s = INPUT_SIDE;
        let x = Tensor::from_vec(nchw_to_nhwc(data, n, 3, s, s), (n, s, s, 3), &Device::Cpu)?;
        let (out, _) = self.forward(&x, false, 0)?;
        let out = match self.variant.head {
            Head::Regression => out,
            Head::Class3 => candle_nn::ops::softmax(&out, 1)?,
        };
        Ok(out.flatten_all()?.to_vec1::<f32>()?)
    }

    /// Folds BN into the convolutions and permutes everything into PyTorch layouts (what the ONNX
    /// writer takes). Dropout is the identity at inference and disappears.
    pub fn to_weights(&self) -> Result<TrailNetWeights, TrainError> {
        let k = CONV_K;
        let mut conv_weight: [Vec<f32>; 4] = Default::default();
        let mut conv_bias: [Vec<f32>; 4] = Default::default();
        for i in 0..4 {
            let ci = conv_in(i);
            let m = vec_of(&self.conv_w[i])?;
            let mut b = vec_of(&self.conv_b[i])?;
            let mut scale = [1.0f32; CONV_MAPS];
            if let Some(bn) = self.bn.get(i) {
                let g = vec_of(&bn.gamma)?;
                let be = vec_of(&bn.beta)?;
                for o in 0..CONV_MAPS {
                    scale[o] = g[o] / (bn.running_var[o] + BN_EPS).sqrt();
                    b[o] = (b[o] - bn.running_mean[o]) * scale[o] + be[o];
                }
            }
            let mut w = vec![0f32; m.len()];
            for o in 0..CONV_MAPS {
                for c in 0..ci {
                    for ky in 0..k {
                        for kx in 0..k {
                            w[((o * ci + c) * k + ky) * k + kx] =
                                m[((ky * k + kx) * ci + c) * CONV_MAPS + o] * scale[o];
                        }
                    }
                }
            }
            conv_weight[i] = w;
            conv_bias[i] = b;
        }
        let f1 = vec_of(&self.fc1_w)?;
        let mut fc1_weight = vec![0f32; FLAT * HIDDEN];
        for j in 0..HIDDEN {
            for c in 0..CONV_MAPS {
                for p in 0..9 {
                    fc1_weight[j * FLAT + c * 9 + p] = f1[(p * CONV_MAPS + c) * HIDDEN + j];
                }
            }
        }
        let outs = self.variant.outputs();
        let f2 = vec_of(&self.fc2_w)?;
        let mut fc2_weight = vec![0f32; HIDDEN * outs];
        for o in 0..outs {
            for j in 0..HIDDEN {
                fc2_weight[o * HIDDEN + j] = f2[j * outs + o];
            }
        }
        Ok(TrailNetWeights {
            activation: self.variant.activation,
            conv_weight,
            conv_bias,
            fc1_weight,
            fc1_bias: vec_of(&self.fc1_b)?,
            fc2_weight,
            fc2_bias: vec_of(&self.fc2_b)?,
        })
    }

    /// All variables' values in [`Self::vars`] order, plus BN running statistics (checkpoints).
    pub fn state(&self) -> Result<NetState, TrainError> {
        Ok(NetState {
            variant: self.variant,
            vars: self
                .vars()
                .into_iter()
                .map(vec_of)
                .collect::<Result<_, _>>()?,
            bn_running: self
                .bn
                .iter()
                .map(|b| (b.running_mean.clone(), b.running_var.clone()))
                .collect(),
        })
    }

    /// Restores [`Self::state`].
    pub fn load_state(&mut self, s: &NetState) -> Result<(), TrainError> {
        if s.variant != self.variant {
            return Err(TrainError::Checkpoint(format!(
                "checkpoint is variant {}, not {}",
                s.variant.name(),
                self.variant.name()
            )));
        }
        let vars = self.vars();
        if vars.len() != s.vars.len() {
            return Err(TrainError::Checkpoint("wrong number of tensors".into()));
        }
        for (v, data) in vars.iter().zip(&s.vars) {
            let t = Tensor::from_slice(data, v.as_tensor().shape(), &Device::Cpu)
                .map_err(|e| TrainError::Checkpoint(format!("tensor shape: {e}")))?;
            v.set(&t)?;
        }
        for (b, (m, v)) in self.bn.iter_mut().zip(&s.bn_running) {
            b.running_mean = m.clone();
            b.running_var = v.clone();
        }
        Ok(())
    }

    /// Folds one training step's batch statistics (averaged over micro-batches) into the running
    /// statistics.
    pub fn update_bn(&mut self, stats: &[BnStats]) {
        for (i, bn) in self.bn.iter_mut().enumerate() {
            let parts: Vec<&(Vec<f32>, Vec<f32>, usize)> =
                stats.iter().filter_map(|s| s.get(i)).collect();
            let total: usize = parts.iter().map(|p| p.2).sum();
            if total < 2 {
                continue;
            }
            for c in 0..CONV_MAPS {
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
}

/// Serializable network state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetState {
    /// The variant.
    pub variant: Variant,
    /// Variables in [`Net::vars`] order, flattened.
    pub vars: Vec<Vec<f32>>,
    /// BN running (mean, var) per conv.
    pub bn_running: Vec<(Vec<f32>, Vec<f32>)>,
}

/// An all-zero f32 tensor like `t` (for gradients candle did not produce).
pub fn zeros_like(t: &Tensor) -> Result<Tensor, TrainError> {
    Ok(Tensor::zeros(t.shape(), DType::F32, &Device::Cpu)?)
}
