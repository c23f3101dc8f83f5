//! View-extraction benchmark (`bench_views`) and the documentation figure (`overview_figure`).
//!
//! The benchmark renders the synthetic room at the paper's 5760x2880, then times, on the calling
//! thread only: the ray table, the pyramid a fresh frame needs, one view (anti-aliased), the same view
//! without anti-aliasing, and the paper's route (600x600 then area-resize to 101x101).

use std::time::Instant;

use super::labels::{label_for_theta, yaw_to_theta, BackMapping};
use super::DatasetError;
use crate::pano::testscene::{room, Door, RoomScene};
use crate::pano::{area_resize, Panorama, RayTable, RgbImage, ViewSpec};

/// py360convert 1.0.4 `e2p` on these machines (5760x2880 source): ms per 101x101 and 600x600 view.
pub const PY360_MS: [(usize, f64); 2] = [(101, 50.0), (600, 130.0)];

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchConfig {
    /// Equirect height (width = 2x): 2880 for the paper's footage.
    pub height: usize,
    pub sizes: Vec<usize>,
    pub fov_deg: f64,
    /// Views timed per size.
    pub views: usize,
    /// Views per frame over which the pyramid cost is amortised (the generator's 20 per drone frame).
    pub views_per_frame: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            height: 2880,
            sizes: vec![101, 600],
            fov_deg: 90.0,
            views: 200,
            views_per_frame: 20,
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchCase {
    pub size: usize,
    pub pyramid_level: usize,
    pub table_ms: f64,
    /// Building the pyramid levels this view size needs, once per frame.
    pub pyramid_ms: f64,
    /// One anti-aliased view, pyramid already built.
    pub view_ms: f64,
    pub views_per_s: f64,
    /// Views per second with the pyramid cost spread over `views_per_frame` views.
    pub views_per_s_amortised: f64,
    /// One view straight from the source (aliases for small views).
    pub unfiltered_view_ms: f64,
    /// py360convert ms per view / our amortised ms per view (if a reference figure is known).
    pub speedup_vs_py360: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchReport {
    pub width: usize,
    pub height: usize,
    pub scene_render_ms: f64,
    pub cases: Vec<BenchCase>,
    /// The paper's route: a 600x600 view area-resized to 101x101, ms per sample (pyramid built).
    pub paper_route_600_to_101_ms: f64,
    pub threads: usize,
}

/// Timing rounds per figure (the median is reported).
pub const ROUNDS: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Runs the benchmark on the calling thread. Keeps the views' checksum alive so nothing is optimised
/// away.
pub fn bench_views(cfg: &BenchConfig) -> Result<BenchReport, DatasetError> {
    if cfg.views == 0 || cfg.sizes.is_empty() || cfg.views_per_frame == 0 {
        return Err(DatasetError::Config(
            "views, sizes and views_per_frame must be non-empty".into(),
        ));
    }
    let t = Instant::now();
    let img = room(cfg.height, &RoomScene::default())?;
    let scene_render_ms = ms(t);
    let base = Panorama::new(img)?;
    let mut sink = 0u64;
    let mut cases = Vec::new();
    let yaw = |i: usize| -> f64 { -60.0 + 120.0 * ((i * 37) % 101) as f64 / 100.0 };
    for &size in &cfg.sizes {
        let t = Instant::now();
        let table = RayTable::new(&ViewSpec::level(cfg.fov_deg, size))?;
        let table_ms = ms(t);
        // Other processes share these machines: every figure is the median of `ROUNDS` rounds.
        let level = base.level_for(&table);
        let mut pyramid = Vec::new();
        let mut pano = base.clone();
        let mut got = 0;
        for _ in 0..ROUNDS {
            let mut fresh = base.clone();
            let t = Instant::now();
            got = fresh.ensure_level(level);
            pyramid.push(ms(t));
            pano = fresh;
        }
        let per_round = cfg.views.div_ceil(ROUNDS).max(1);
        let (mut views, mut unfiltered) = (Vec::new(), Vec::new());
        for r in 0..ROUNDS {
            let t = Instant::now();
            for i in 0..per_round {
                let v = pano.view_at_level(&table, yaw(r * per_round + i), got);
                sink = sink.wrapping_add(u64::from(v.data()[v.data().len() / 2]));
            }
            views.push(ms(t) / per_round as f64);
            let n_raw = per_round.min(20);
            let t = Instant::now();
            for i in 0..n_raw {
                let v = pano.view_unfiltered(&table, yaw(i));
                sink = sink.wrapping_add(u64::from(v.data()[0]));
            }
            unfiltered.push(ms(t) / n_raw as f64);
        }
        let (pyramid_ms, view_ms, unfiltered_view_ms) =
            (median(pyramid), median(views), median(unfiltered));
        let amortised = view_ms + pyramid_ms / cfg.views_per_frame as f64;
        cases.push(BenchCase {
            size,
            pyramid_level: got,
            table_ms,
            pyramid_ms,
            view_ms,
            views_per_s: 1e3 / view_ms,
            views_per_s_amortised: 1e3 / amortised,
            unfiltered_view_ms,
            speedup_vs_py360: PY360_MS
                .iter()
                .find(|(s, _)| *s == size)
                .map(|(_, r)| r / amortised),
        });
    }
    let table = RayTable::new(&ViewSpec::level(cfg.fov_deg, 600))?;
    let mut pano = base;
    let l = pano.ensure_level(pano.level_for(&table));
    let n = cfg.views.div_ceil(ROUNDS).clamp(1, 20);
    let mut paper = Vec::new();
    for _ in 0..ROUNDS {
        let t = Instant::now();
        for i in 0..n {
            let v = pano.view_at_level(&table, yaw(i), l);
            let s = area_resize(&v, 101, 101)?;
            sink = sink.wrapping_add(u64::from(s.data()[0]));
        }
        paper.push(ms(t) / n as f64);
    }
    let paper_route_600_to_101_ms = median(paper);
    std::hint::black_box(sink);
    Ok(BenchReport {
        width: 2 * cfg.height,
        height: cfg.height,
        scene_render_ms,
        cases,
        paper_route_600_to_101_ms,
        threads: 1,
    })
}

fn blend(img: &mut RgbImage, x: usize, y: usize, c: [u8; 3]) {
    img.put(x, y, c);
}

/// The figure of `docs/DATASET.md`: on top the equirect test room (doorways at the heading, lon 0,
/// and straight back, lon 180°), rows outside the horizontal band of a 90° square view darkened,
/// with the outlines of four views; below the four views: θ = 60°, 120° (front), θ = 240° with the
/// `rotate` mapping (as extracted, t = 60°) and with `mirror` (flipped, t = 120°).
/// Returns the image and a caption line per view.
pub fn overview_figure(width: usize) -> Result<(RgbImage, Vec<String>), DatasetError> {
    let w = width.max(64) / 4 * 4;
    let h = w / 2;
    let tile = w / 4;
    let scene = RoomScene {
        doors: vec![Door::at(0.0), Door::at(180.0)],
        ..RoomScene::default()
    };
    let mut pano = Panorama::new(room(h, &scene)?)?;
    let spec = ViewSpec::level(90.0, tile);
    let table = RayTable::new(&spec)?;
    let band = spec.band_half_height_deg();
    let mut fig = RgbImage::new(w, h + tile + 4)?;
    for y in 0..h {
        let lat = (0.5 - (y as f64 + 0.5) / h as f64) * 180.0;
        for x in 0..w {
            let mut p = pano.source().get(x, y).unwrap_or_default();
            if lat.abs() > band {
                p = p.map(|c| c / 3);
            }
            fig.put(x, y, p);
        }
    }
    let views: [(f64, BackMapping, [u8; 3]); 4] = [
        (60.0, BackMapping::Rotate, [255, 0, 255]),
        (120.0, BackMapping::Rotate, [0, 255, 255]),
        (240.0, BackMapping::Rotate, [255, 128, 0]),
        (240.0, BackMapping::Mirror, [255, 255, 0]),
    ];
    let mut captions = Vec::new();
    for (k, (theta, mapping, colour)) in views.iter().enumerate() {
        let yaw = theta - 90.0;
        // Outline: the border pixels of the view mapped onto the equirect.
        for i in 0..tile {
            for (x, y) in [(i, 0), (i, tile - 1), (0, i), (tile - 1, i)] {
                if let Some((lon, lat)) = table.ray(x, y) {
                    let lon_d = (lon.to_degrees() + yaw + 180.0).rem_euclid(360.0);
                    let u = (lon_d / 360.0 * w as f64) as usize;
                    let v = ((0.5 - lat.to_degrees() / 180.0) * h as f64) as usize;
                    blend(&mut fig, u.min(w - 1), v.min(h - 1), *colour);
                }
            }
        }
        let label = label_for_theta(yaw_to_theta(yaw), *mapping);
        let mut v = pano.view(&table, yaw);
        if label.is_some_and(|l| l.flip) {
            v.flip_horizontal();
        }
        let x0 = k * tile;
        for y in 0..tile {
            for x in 0..tile {
                let p = if y < 3 {
                    *colour
                } else {
                    v.get(x, y).unwrap_or_default()
                };
                fig.put(x0 + x, h + 4 + y, p);
            }
        }
        if let Some(l) = label {
            captions.push(format!(
                "view {}: θ = {theta}° (yaw {yaw:+}°), mapping {mapping}{}: t = {}°, y = {:+.2}",
                k + 1,
                if l.flip { " (flipped)" } else { "" },
                l.label_deg,
                l.y
            ));
        }
    }
    Ok((fig, captions))
}
