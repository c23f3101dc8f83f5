//! What a training run reports while it runs: typed, so a terminal can draw a bar and a log can
//! print lines (`Display`).

/// What a run reports while it trains (`Display`: the line a log shows).
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    /// Something to say once (resuming, a skipped source).
    Note(String),
    /// Within an epoch, every ~2 s.
    Step {
        /// 0-based epoch.
        epoch: usize,
        /// Epochs in the run.
        epochs: usize,
        /// Steps so far in this epoch.
        step: usize,
        /// Mean training loss so far in this epoch.
        loss: f64,
        /// The last validation loss.
        val: Option<f64>,
        /// Training samples per second in this epoch.
        samples_per_s: f64,
        /// Seconds left in the run (known after the first epoch).
        eta_s: Option<f64>,
    },
    /// An epoch finished.
    Epoch {
        /// 0-based epoch.
        epoch: usize,
        /// Epochs in the run.
        epochs: usize,
        /// Its mean training loss.
        train_loss: f64,
        /// Its validation loss, if there was validation data.
        val_loss: Option<f64>,
        /// The learning rate used.
        lr: f32,
        /// Samples trained.
        samples: u64,
        /// Samples per second.
        samples_per_s: f64,
        /// Seconds left in the run.
        eta_s: f64,
    },
}

impl std::fmt::Display for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Progress::Note(s) => f.write_str(s),
            Progress::Step {
                epoch,
                epochs,
                step,
                loss,
                val,
                samples_per_s,
                eta_s,
            } => write!(
                f,
                "epoch {}/{epochs} step {step} loss {loss:.4} | val {} | {samples_per_s:.0} samples/s | ETA {}",
                epoch + 1,
                val.map_or("-".into(), |v| format!("{v:.4}")),
                eta_s.map_or_else(|| "after epoch 1".into(), fmt_secs)
            ),
            Progress::Epoch {
                epoch,
                epochs,
                train_loss,
                val_loss,
                lr,
                samples,
                samples_per_s,
                eta_s,
            } => write!(
                f,
                "epoch {}/{epochs} done: loss {train_loss:.4} val {} lr {lr:.2e} {samples} samples \
                 {samples_per_s:.0}/s, ETA {}",
                epoch + 1,
                val_loss.map_or("- (no val data)".into(), |v| format!("{v:.4}")),
                fmt_secs(*eta_s)
            ),
        }
    }
}

/// Seconds as `1h02m` or `3m04s`.
pub(crate) fn fmt_secs(s: f64) -> String {
    let s = s.max(0.0) as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else {
        format!("{}m{:02}s", s / 60, s % 60)
    }
}
