//! What the trainable networks share: batch-norm parameters and running statistics, their
//! constants, the per-step batch statistics, and the NCHW -> NHWC transpose of a batch. The
//! networks themselves are [`super::arch_net::ArchNet`], built from a [`crate::model::arch::Arch`].

/// Batch-norm epsilon (PyTorch's default).
pub const BN_EPS: f32 = 1e-5;
/// Running-statistics momentum (PyTorch's default).
pub const BN_MOMENTUM: f32 = 0.1;

/// Batch-norm parameters and running statistics of one conv layer.
#[derive(Debug)]
pub struct BatchNorm {
    /// Scale, one per map.
    pub gamma: Vec<f32>,
    /// Shift, one per map.
    pub beta: Vec<f32>,
    /// Running mean (not trained by gradient).
    pub running_mean: Vec<f32>,
    /// Running variance (unbiased, as PyTorch).
    pub running_var: Vec<f32>,
}

/// Per-conv batch statistics of one forward pass in training mode: (mean, biased var, count).
pub type BnStats = Vec<(Vec<f32>, Vec<f32>, usize)>;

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
