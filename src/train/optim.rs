//! The optimiser's update and its state (serialisable, for checkpoints): SGD, or Adam with
//! bias correction.

use serde::{Deserialize, Serialize};

use super::{Optimiser, TrainError};

/// Optimiser state (serialisable, for checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptState {
    /// Which optimiser.
    pub kind: Optimiser,
    /// Steps taken.
    pub t: u64,
    /// Adam first moments.
    pub m: Vec<Vec<f32>>,
    /// Adam second moments.
    pub v: Vec<Vec<f32>>,
}

impl OptState {
    pub(crate) fn new(kind: Optimiser) -> Self {
        Self {
            kind,
            t: 0,
            m: Vec::new(),
            v: Vec::new(),
        }
    }

    /// One update of every variable with its (summed, already averaged) gradient.
    pub fn step(
        &mut self,
        vars: Vec<&mut Vec<f32>>,
        grads: &[Vec<f32>],
        lr: f32,
    ) -> Result<(), TrainError> {
        if self.kind == Optimiser::Adam && self.m.is_empty() {
            self.m = grads.iter().map(|g| vec![0.0; g.len()]).collect();
            self.v = self.m.clone();
        }
        self.t += 1;
        let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-8f32);
        let t = self.t as i32;
        let (c1, c2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        if vars.len() != grads.len() || vars.iter().zip(grads).any(|(v, g)| v.len() != g.len()) {
            return Err(TrainError::Shape("gradients of another network".into()));
        }
        for (i, (w, g)) in vars.into_iter().zip(grads).enumerate() {
            match self.kind {
                Optimiser::Sgd => w.iter_mut().zip(g).for_each(|(w, g)| *w -= lr * g),
                Optimiser::Adam => {
                    let (m, s) = (&mut self.m[i], &mut self.v[i]);
                    for j in 0..w.len() {
                        m[j] = b1 * m[j] + (1.0 - b1) * g[j];
                        s[j] = b2 * s[j] + (1.0 - b2) * g[j] * g[j];
                        w[j] -= lr * (m[j] / c1) / ((s[j] / c2).sqrt() + eps);
                    }
                }
            }
        }
        Ok(())
    }
}
