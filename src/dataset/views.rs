//! The library side of `tello-yaw views INPUT... --out DIR`: extract planar views from equirect stills
//! or videos to PNG files plus `labels.csv`, at explicit yaws or sampled as the generator does.
//!
//! `yaw` is measured from the equirect centre, + = right, so θ = 90° + yaw; `pitch` + = up; `fov` is
//! horizontal in degrees; `size` the square output side; `resize` an optional smaller side reached
//! by area filtering. Inputs that cannot be read are skipped and listed in the summary.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rand::Rng;

use super::generator::frame_rng;
use super::labels::{label_for_theta, yaw_to_theta, BackMapping, BACK_RANGE, FRONT_RANGE};
use super::source::{for_each_frame, save_png};
use super::{DatasetError, Skipped};
use crate::pano::{area_resize, FocalConvention, Panorama, RayTable, ViewSpec};

/// Arguments of [`run_views`] (the CLI maps its flags 1:1 onto these).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewsArgs {
    /// Equirect stills (jpg/png) or videos.
    pub inputs: Vec<PathBuf>,
    /// Output directory (created if missing).
    pub out: PathBuf,
    /// Explicit yaws in degrees from the equirect centre (+ = right).
    pub yaws_deg: Vec<f64>,
    /// Additionally sample this many views per frame as the generator does (θ ~ U[30°, 150°], plus as
    /// many back views θ ~ U[210°, 330°] when `back` is set).
    pub sample: Option<usize>,
    pub back: bool,
    pub back_mapping: BackMapping,
    pub pitch_deg: f64,
    pub fov_deg: f64,
    pub size: usize,
    pub resize: Option<usize>,
    pub focal: FocalConvention,
    /// Sample from the anti-aliasing pyramid (default true); false = straight from the source.
    pub prefilter: bool,
    /// Keep every N-th video frame.
    pub frame_step: u64,
    pub max_frames: Option<u64>,
    pub seed: u64,
}

impl Default for ViewsArgs {
    fn default() -> Self {
        Self {
            inputs: Vec::new(),
            out: PathBuf::from("views"),
            yaws_deg: Vec::new(),
            sample: None,
            back: false,
            back_mapping: BackMapping::Rotate,
            pitch_deg: 0.0,
            fov_deg: 90.0,
            size: 600,
            resize: None,
            focal: FocalConvention::PixelEdges,
            prefilter: true,
            frame_step: 10,
            max_frames: None,
            seed: 0,
        }
    }
}

/// What [`run_views`] did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewsSummary {
    pub inputs: usize,
    pub inputs_ok: usize,
    pub frames: u64,
    pub views: u64,
    pub out_dir: PathBuf,
    pub labels_csv: PathBuf,
    pub skipped: Vec<Skipped>,
}

/// Progress callback payload.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ViewsProgress {
    pub inputs_done: usize,
    pub inputs_total: usize,
    pub frames: u64,
    pub views: u64,
}

/// Extracts the views; see [`ViewsArgs`].
pub fn run_views(args: &ViewsArgs) -> Result<ViewsSummary, DatasetError> {
    run_views_with_progress(args, &mut |_| {})
}

fn file_stem(p: &Path) -> String {
    let s = p.file_stem().and_then(|s| s.to_str()).unwrap_or("input");
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// [`run_views`] with a progress callback (called after every frame and every input).
pub fn run_views_with_progress(
    args: &ViewsArgs,
    progress: &mut dyn FnMut(&ViewsProgress),
) -> Result<ViewsSummary, DatasetError> {
    if args.inputs.is_empty() {
        return Err(DatasetError::Config("no inputs given".into()));
    }
    if args.yaws_deg.is_empty() && args.sample.unwrap_or(0) == 0 {
        return Err(DatasetError::Config(
            "give explicit yaws or a number of views to sample".into(),
        ));
    }
    if let Some(y) = args.yaws_deg.iter().find(|y| !y.is_finite()) {
        return Err(DatasetError::Config(format!("yaw must be finite, got {y}")));
    }
    if let Some(r) = args.resize {
        if r == 0 || r > args.size {
            return Err(DatasetError::Config(format!(
                "resize must be in 1..={} (the view size), got {r}",
                args.size
            )));
        }
    }
    let spec = ViewSpec {
        fov_deg: args.fov_deg,
        width: args.size,
        height: args.size,
        pitch_deg: args.pitch_deg,
        roll_deg: 0.0,
        focal: args.focal,
    };
    let table = RayTable::new(&spec)?;
    std::fs::create_dir_all(&args.out).map_err(|e| DatasetError::Write {
        path: args.out.clone(),
        reason: crate::exit::causes(&e),
    })?;
    let labels_csv = args.out.join("labels.csv");
    let mut csv = String::from(
        "file,input,frame,yaw_deg,pitch_deg,fov_deg,theta_deg,label_deg,label_y,flipped,back\n",
    );
    let mut prog = ViewsProgress {
        inputs_done: 0,
        inputs_total: args.inputs.len(),
        ..Default::default()
    };
    let mut skipped = Vec::new();
    let mut inputs_ok = 0;
    let mut write_err: Option<DatasetError> = None;
    for (ii, input) in args.inputs.iter().enumerate() {
        let stem = file_stem(input);
        let res = for_each_frame(input, args.frame_step, args.max_frames, |fi, img| {
            let mut pano = match Panorama::new(img) {
                Ok(p) => p,
                Err(e) => {
                    skipped.push(Skipped {
                        path: input.clone(),
                        frame: Some(fi),
                        reason: crate::exit::causes(&e),
                    });
                    return true;
                }
            };
            // (yaw, theta, label) per view: explicit first, then sampled.
            let mut views: Vec<(f64, f64)> = args
                .yaws_deg
                .iter()
                .map(|&y| (y, yaw_to_theta(y)))
                .collect();
            if let Some(n) = args.sample {
                let mut rng = frame_rng(args.seed, 0, ii, fi);
                for _ in 0..n {
                    let th = rng.gen_range(FRONT_RANGE.0..=FRONT_RANGE.1);
                    views.push((th - 90.0, th));
                }
                if args.back {
                    for _ in 0..n {
                        let th = rng.gen_range(BACK_RANGE.0..=BACK_RANGE.1);
                        views.push((th - 90.0, th));
                    }
                }
            }
            for (k, (yaw, theta)) in views.into_iter().enumerate() {
                let label = label_for_theta(theta, args.back_mapping);
                let mut v = if args.prefilter {
                    pano.view(&table, yaw)
                } else {
                    pano.view_unfiltered(&table, yaw)
                };
                if let Some(r) = args.resize {
                    if let Ok(small) = area_resize(&v, r, r) {
                        v = small;
                    }
                }
                let flip = label.is_some_and(|l| l.flip);
                if flip {
                    v.flip_horizontal();
                }
                let name = format!("{ii:03}_{stem}_f{fi:06}_v{k:02}.png");
                if let Err(e) = save_png(&v, &args.out.join(&name)) {
                    write_err = Some(e);
                    return false;
                }
                let (ld, ly, back) = match label {
                    Some(l) => (
                        format!("{:.4}", l.label_deg),
                        format!("{:.6}", l.y),
                        l.back.to_string(),
                    ),
                    None => (String::new(), String::new(), String::new()),
                };
                let _ = writeln!(
                    csv,
                    "{name},{},{fi},{yaw:.4},{:.4},{:.4},{theta:.4},{ld},{ly},{flip},{back}",
                    csv_field(&input.display().to_string()),
                    args.pitch_deg,
                    args.fov_deg
                );
                prog.views += 1;
            }
            prog.frames += 1;
            progress(&prog);
            true
        });
        if let Some(e) = write_err.take() {
            return Err(e);
        }
        match res {
            Ok(_) => inputs_ok += 1,
            Err(e) => skipped.push(Skipped {
                path: input.clone(),
                frame: None,
                reason: crate::exit::causes(&e),
            }),
        }
        prog.inputs_done += 1;
        progress(&prog);
    }
    std::fs::write(&labels_csv, csv).map_err(|e| DatasetError::Write {
        path: labels_csv.clone(),
        reason: crate::exit::causes(&e),
    })?;
    Ok(ViewsSummary {
        inputs: args.inputs.len(),
        inputs_ok,
        frames: prog.frames,
        views: prog.views,
        out_dir: args.out.clone(),
        labels_csv,
        skipped,
    })
}
