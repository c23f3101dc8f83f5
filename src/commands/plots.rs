//! `tello-yaw plot`: plots drawn from the files `train` and `sim-eval --json` write.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::Deserialize;

use crate::cli::PlotCmd;

/// The part of a `summary.json` / `checkpoint.json` a curve needs.
#[derive(Deserialize)]
struct Run {
    #[serde(default)]
    variant: serde_json::Value,
    history: Vec<Epoch>,
}

#[derive(Deserialize)]
struct Epoch {
    epoch: usize,
    train_loss: f64,
    val_loss: Option<f64>,
}

/// The part of a sim-eval report a success bar needs.
#[derive(Deserialize)]
struct SimEval {
    policy: String,
    family: String,
    condition: String,
    flights: usize,
    success_rate: f64,
    success_ci95: [f64; 2],
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not {what}", path.display()))
}

/// `tello-yaw plot curves|success`.
pub fn plot(c: PlotCmd) -> anyhow::Result<()> {
    let out = match c {
        PlotCmd::Curves { run, out } => {
            let (file, dir) = if run.is_dir() {
                let s = run.join("summary.json");
                let f = if s.exists() {
                    s
                } else {
                    run.join("checkpoint.json")
                };
                (f, run.clone())
            } else {
                let dir = run
                    .parent()
                    .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
                (run.clone(), dir)
            };
            let r: Run = read_json(&file, "a training summary or checkpoint (no `history`)")?;
            if r.history.is_empty() {
                return Err(crate::exit::UsageError(format!(
                    "{} holds no finished epoch yet",
                    file.display()
                ))
                .into());
            }
            let variant = match &r.variant {
                serde_json::Value::String(s) => s.clone(),
                serde_json::Value::Null => "run".into(),
                v => v
                    .get("name")
                    .and_then(|n| n.as_str())
                    .unwrap_or("run")
                    .to_string(),
            };
            let out = out.unwrap_or_else(|| dir.join("curves.png"));
            crate::plot::write_training_curves(
                &out,
                &variant,
                r.history
                    .iter()
                    .map(|e| (e.epoch, e.train_loss, e.val_loss)),
            )?;
            out
        }
        PlotCmd::Success {
            reports,
            out,
            title,
        } => {
            let mut rates = Vec::new();
            for p in &reports {
                let r: SimEval = read_json(p, "a sim-eval --json report")?;
                let cond = if r.condition == "default" {
                    String::new()
                } else {
                    format!(" ({})", r.condition)
                };
                rates.push(crate::plot::Rate {
                    label: format!("{}{cond}, {}", r.family, r.policy),
                    rate: r.success_rate,
                    ci95: r.success_ci95,
                    n: r.flights,
                });
            }
            let img = crate::plot::success_rates(&title, &rates)?;
            crate::plot::save(&img, &out)?;
            out
        }
    };
    println!("{}", out.display());
    Ok(())
}
