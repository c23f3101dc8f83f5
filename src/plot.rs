//! Plots with labelled axes, drawn with `plotters` into an RGB buffer and saved as PNG: the eval
//! scatter with its β band, the three-class confusion matrix, training curves, trajectories over
//! a world's map with crash marks, and success rates with their confidence intervals.
//!
//! Text uses DejaVu Sans compiled into the binary (the `dejavu` crate), so a plot looks the same
//! on a machine without any font installed.

use std::path::Path;
use std::sync::OnceLock;

use image::RgbImage;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::world::{Cell, World, CELL_CM};

/// A plot that could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// plotters refused (bad ranges, the font).
    #[error("drawing the plot: {0}")]
    Draw(String),
    /// Writing the PNG.
    #[error("writing {path}: {reason}")]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult = Result<(), Box<dyn std::error::Error>>;

const FONT: &str = "sans-serif";
const BLUE_PT: RGBColor = RGBColor(30, 90, 200);
const ORANGE: RGBColor = RGBColor(240, 150, 40);
const ROUTE: RGBColor = RGBColor(60, 90, 220);
const FLIGHT: RGBColor = RGBColor(220, 40, 40);
const WALL: RGBColor = RGBColor(60, 60, 70);
const FLOOR: RGBColor = RGBColor(235, 232, 225);
const EXIT: RGBColor = RGBColor(90, 200, 90);

fn register_font() -> Result<(), PlotError> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::Draw("the built-in font did not load".into()))
    }
}

/// Draws `w` x `h` pixels with `draw` on a white background.
fn render(
    w: u32,
    h: u32,
    draw: impl FnOnce(&Area<'_>) -> DrawResult,
) -> Result<RgbImage, PlotError> {
    register_font()?;
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root).map_err(|e| PlotError::Draw(e.to_string()))?;
        root.present().map_err(|e| PlotError::Draw(e.to_string()))?;
    }
    RgbImage::from_raw(w, h, buf).ok_or_else(|| PlotError::Draw("buffer size".into()))
}

/// Writes `img` as PNG.
pub fn save(img: &RgbImage, path: &Path) -> Result<(), PlotError> {
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| PlotError::Write {
            path: path.into(),
            reason: e.to_string(),
        })
}

/// Predicted against target heading, degrees (30°..150°): the points, the diagonal, and the
/// straight band 90 ± β on both axes (a point inside the band on one axis only is a three-class
/// miss).
pub fn scatter(
    title: &str,
    pred_deg: &[f64],
    target_deg: &[f64],
    beta_deg: f64,
) -> Result<RgbImage, PlotError> {
    render(640, 600, |root| {
        let mut c = ChartBuilder::on(root)
            .caption(title, (FONT, 20))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(52)
            .build_cartesian_2d(30f64..150f64, 30f64..150f64)?;
        c.configure_mesh()
            .x_desc("target heading (°), 90 = straight ahead")
            .y_desc("predicted heading (°)")
            .x_labels(9)
            .y_labels(9)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 15))
            .draw()?;
        let (lo, hi) = (90.0 - beta_deg, 90.0 + beta_deg);
        let band = ORANGE.mix(0.15).filled();
        c.draw_series([
            Rectangle::new([(lo, 30.0), (hi, 150.0)], band),
            Rectangle::new([(30.0, lo), (150.0, hi)], band),
        ])?
        .label(format!("straight band 90 ± {beta_deg:.0}°"))
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 18, y + 5)], band));
        c.draw_series(LineSeries::new(
            [(30.0, 30.0), (150.0, 150.0)],
            BLACK.mix(0.6),
        ))?
        .label("perfect")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK.mix(0.6)));
        let n = pred_deg.len().min(target_deg.len());
        c.draw_series(target_deg.iter().zip(pred_deg).map(|(&t, &p)| {
            Circle::new(
                (t.clamp(30.0, 150.0), p.clamp(30.0, 150.0)),
                2,
                BLUE_PT.mix(0.45).filled(),
            )
        }))?
        .label(format!("{n} pictures"))
        .legend(|(x, y)| Circle::new((x + 9, y), 3, BLUE_PT.filled()));
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()?;
        Ok(())
    })
}

/// The three-class confusion matrix (`m[target][predicted]`, classes in `names` order), each
/// cell shaded by its share of its row and labelled with its count and that share.
pub fn confusion(title: &str, m: &[[u64; 3]; 3], names: [&str; 3]) -> Result<RgbImage, PlotError> {
    render(560, 540, |root| {
        let (x0, y0, cell) = (150i32, 100i32, 120i32);
        root.draw(&Text::new(title.to_string(), (20, 18), (FONT, 20)))?;
        root.draw(&Text::new(
            "predicted",
            (x0 + cell * 3 / 2 - 32, y0 - 50),
            (FONT, 16),
        ))?;
        let ylab = (
            "target",
            (FONT, 16).into_font().transform(FontTransform::Rotate270),
        );
        root.draw(&Text::new(ylab.0, (18, y0 + cell * 3 / 2 + 25), ylab.1))?;
        for (i, name) in names.iter().enumerate() {
            let i = i as i32;
            root.draw(&Text::new(
                name.to_string(),
                (x0 + i * cell + 30, y0 - 24),
                (FONT, 15),
            ))?;
            root.draw(&Text::new(
                name.to_string(),
                (x0 - 85, y0 + i * cell + cell / 2 - 8),
                (FONT, 15),
            ))?;
        }
        for (t, row) in m.iter().enumerate() {
            let total: u64 = row.iter().sum();
            for (p, &k) in row.iter().enumerate() {
                let share = if total == 0 {
                    0.0
                } else {
                    k as f64 / total as f64
                };
                let (cx, cy) = (x0 + p as i32 * cell, y0 + t as i32 * cell);
                let shade = (255.0 - share * 190.0) as u8;
                root.draw(&Rectangle::new(
                    [(cx, cy), (cx + cell, cy + cell)],
                    RGBColor(shade, shade, 255).filled(),
                ))?;
                root.draw(&Rectangle::new(
                    [(cx, cy), (cx + cell, cy + cell)],
                    BLACK.mix(0.5),
                ))?;
                let ink = if share > 0.55 { WHITE } else { BLACK };
                root.draw(&Text::new(
                    format!("{k}"),
                    (cx + 14, cy + cell / 2 - 20),
                    (FONT, 20).into_font().color(&ink),
                ))?;
                root.draw(&Text::new(
                    format!("{:.0} % of row", share * 100.0),
                    (cx + 14, cy + cell / 2 + 6),
                    (FONT, 13).into_font().color(&ink),
                ))?;
            }
        }
        Ok(())
    })
}

/// Writes the loss curves of a `variant`'s run to `path` from `(0-based epoch, training loss,
/// validation loss)` rows: what `train` redraws after every epoch and `plot curves` draws from a
/// run's files.
pub fn write_training_curves(
    path: &Path,
    variant: &str,
    epochs: impl IntoIterator<Item = (usize, f64, Option<f64>)>,
) -> Result<(), PlotError> {
    let epochs: Vec<EpochLoss> = epochs
        .into_iter()
        .map(|(epoch, train, val)| EpochLoss {
            epoch: epoch + 1,
            train,
            val,
        })
        .collect();
    let img = training_curves(&format!("training {variant}: loss by epoch"), &epochs)?;
    save(&img, path)
}

/// One epoch of a training run, for [`training_curves`].
#[derive(Debug, Clone, Copy)]
pub struct EpochLoss {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean training loss.
    pub train: f64,
    /// Validation loss, when there was validation data.
    pub val: Option<f64>,
}

/// Training and validation loss by epoch, the best validation epoch marked.
pub fn training_curves(title: &str, epochs: &[EpochLoss]) -> Result<RgbImage, PlotError> {
    render(720, 480, |root| {
        let last = epochs.iter().map(|e| e.epoch).max().unwrap_or(1).max(2);
        let values = epochs
            .iter()
            .flat_map(|e| std::iter::once(e.train).chain(e.val))
            .filter(|v| v.is_finite());
        let top = values.fold(0.0f64, f64::max).max(1e-6) * 1.1;
        let mut c = ChartBuilder::on(root)
            .caption(title, (FONT, 20))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(60)
            .build_cartesian_2d(1f64..last as f64, 0f64..top)?;
        c.configure_mesh()
            .x_desc("epoch")
            .y_desc("loss")
            .x_labels(last.min(20))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 15))
            .draw()?;
        let train: Vec<(f64, f64)> = epochs.iter().map(|e| (e.epoch as f64, e.train)).collect();
        c.draw_series(LineSeries::new(train.clone(), BLUE_PT.stroke_width(2)))?
            .label("training")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLUE_PT.stroke_width(2)));
        c.draw_series(train.iter().map(|&p| Circle::new(p, 3, BLUE_PT.filled())))?;
        let val: Vec<(f64, f64)> = epochs
            .iter()
            .filter_map(|e| Some((e.epoch as f64, e.val?)))
            .collect();
        if !val.is_empty() {
            c.draw_series(LineSeries::new(val.clone(), ORANGE.stroke_width(2)))?
                .label("validation")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], ORANGE.stroke_width(2)));
            c.draw_series(val.iter().map(|&p| Circle::new(p, 3, ORANGE.filled())))?;
            if let Some(&best) = val.iter().min_by(|a, b| a.1.total_cmp(&b.1)) {
                c.draw_series(std::iter::once(Circle::new(best, 7, BLACK.stroke_width(2))))?
                    .label(format!("best validation (epoch {:.0})", best.0))
                    .legend(|(x, y)| Circle::new((x + 9, y), 5, BLACK.stroke_width(2)));
            }
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()?;
        Ok(())
    })
}

/// One flight over a map: its positions (cm) and whether it ended in a collision.
pub type Track = (Vec<[f32; 2]>, bool);

/// A top-down map in metres (north up, `px` pixels per 25 cm cell): walls dark, floor light,
/// exits green, the route blue with the start as a dot, each flight in red from a dot, a black
/// cross where it ended in a collision.
pub fn trajectories(
    title: &str,
    world: &World,
    flights: &[Track],
    px: u32,
) -> Result<RgbImage, PlotError> {
    let g = &world.grid;
    let (mw, mh) = (g.w as u32 * px, g.h as u32 * px);
    let (left, bottom, top, right) = (70u32, 44u32, 36u32, 16u32);
    let legend_w = 150u32;
    let width = (left + mw + right + legend_w).max(520);
    render(width, top + mh + bottom + 8, |root| {
        let cell_m = f64::from(CELL_CM) / 100.0;
        let (wm, hm) = (g.w as f64 * cell_m, g.h as f64 * cell_m);
        let body = root.titled(title, (FONT, 18))?;
        let (map_area, legend_area) = body.split_horizontally(left + mw + right);
        let mut c = ChartBuilder::on(&map_area)
            .margin_top(8)
            .margin_left(4)
            .margin_right(right)
            .x_label_area_size(bottom)
            .y_label_area_size(left - 4)
            .build_cartesian_2d(0f64..wm, 0f64..hm)?;
        let metres = |v: &f64| {
            if v.fract() == 0.0 {
                format!("{v:.0}")
            } else {
                format!("{v:.1}")
            }
        };
        c.configure_mesh()
            .disable_mesh()
            .x_desc("east (m)")
            .y_desc("north (m)")
            .x_labels((mw / 50).max(2) as usize)
            .y_labels((mh / 40).max(2) as usize)
            .x_label_formatter(&metres)
            .y_label_formatter(&metres)
            .label_style((FONT, 12))
            .axis_desc_style((FONT, 14))
            .draw()?;
        // The cells, one rectangle per run of equal cells along a row.
        let kind = |i: usize, j: usize| match g.get(i as i64, j as i64) {
            Some(Cell::Wall(_)) => 1u8,
            Some(Cell::Exit) => 2,
            _ => 0,
        };
        let mut cells = Vec::new();
        for j in 0..g.h {
            let mut i = 0;
            while i < g.w {
                let k = kind(i, j);
                let start = i;
                while i < g.w && kind(i, j) == k {
                    i += 1;
                }
                let color = [FLOOR, WALL, EXIT][usize::from(k)];
                cells.push(Rectangle::new(
                    [
                        (start as f64 * cell_m, j as f64 * cell_m),
                        (i as f64 * cell_m, (j + 1) as f64 * cell_m),
                    ],
                    color.filled(),
                ));
            }
        }
        c.draw_series(cells)?;
        let m = |p: [f32; 2]| (f64::from(p[0]) / 100.0, f64::from(p[1]) / 100.0);
        c.draw_series(LineSeries::new(
            world.path.points.iter().map(|&p| m(p)),
            ROUTE.stroke_width(2),
        ))?;
        c.draw_series(std::iter::once(Circle::new(
            m([world.start.x, world.start.y]),
            5,
            ROUTE.filled(),
        )))?;
        for (track, crashed) in flights {
            c.draw_series(LineSeries::new(
                track.iter().map(|&p| m(p)),
                FLIGHT.stroke_width(1),
            ))?;
            if let Some(&first) = track.first() {
                c.draw_series(std::iter::once(Circle::new(m(first), 3, FLIGHT.filled())))?;
            }
            if let (true, Some(&last)) = (*crashed, track.last()) {
                c.draw_series(std::iter::once(Cross::new(
                    m(last),
                    6,
                    BLACK.stroke_width(2),
                )))?;
            }
        }
        // The legend beside the map.
        let crashes = flights.iter().filter(|f| f.1).count();
        let mut y = 18;
        let rows: [(&str, RGBColor); 6] = [
            ("wall", WALL),
            ("exit", EXIT),
            ("route", ROUTE),
            ("start", ROUTE),
            ("flight", FLIGHT),
            ("collision", BLACK),
        ];
        for (k, (name, color)) in rows.into_iter().enumerate() {
            let label = match k {
                4 => format!("flights ({})", flights.len()),
                5 => format!("collisions ({crashes})"),
                _ => name.to_string(),
            };
            match k {
                0 | 1 => {
                    legend_area.draw(&Rectangle::new([(4, y - 6), (22, y + 6)], color.filled()))?
                }
                2 | 4 => {
                    legend_area.draw(&PathElement::new([(4, y), (22, y)], color.stroke_width(2)))?
                }
                3 => legend_area.draw(&Circle::new((13, y), 5, color.filled()))?,
                _ => legend_area.draw(&Cross::new((13, y), 6, color.stroke_width(2)))?,
            }
            legend_area.draw(&Text::new(label, (30, y - 7), (FONT, 13)))?;
            y += 24;
        }
        Ok(())
    })
}

/// One bar of [`success_rates`]: a label, the rate (0..1) and its 95 % interval.
#[derive(Debug, Clone)]
pub struct Rate {
    /// Under the bar (e.g. `tunnel, model`).
    pub label: String,
    /// Success rate, 0..1.
    pub rate: f64,
    /// Its 95 % interval, 0..1.
    pub ci95: [f64; 2],
    /// Flights behind it.
    pub n: usize,
}

/// Success rates as bars with their 95 % intervals as error bars, the flight count on each.
pub fn success_rates(title: &str, rates: &[Rate]) -> Result<RgbImage, PlotError> {
    let n = rates.len().max(1);
    let w = (160 + 110 * n as u32).max(420);
    render(w, 480, |root| {
        let mut c = ChartBuilder::on(root)
            .caption(title, (FONT, 20))
            .margin(12)
            .x_label_area_size(60)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..n as f64, 0f64..100f64)?;
        c.configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("success (%), bars: 95 % interval")
            .y_labels(11)
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 15))
            .draw()?;
        for (i, r) in rates.iter().enumerate() {
            let x = i as f64;
            let (lo, hi) = (r.ci95[0] * 100.0, r.ci95[1] * 100.0);
            c.draw_series([Rectangle::new(
                [(x + 0.2, 0.0), (x + 0.8, r.rate * 100.0)],
                BLUE_PT.mix(0.7).filled(),
            )])?;
            c.draw_series([
                PathElement::new([(x + 0.5, lo), (x + 0.5, hi)], BLACK.stroke_width(2)),
                PathElement::new([(x + 0.4, lo), (x + 0.6, lo)], BLACK.stroke_width(2)),
                PathElement::new([(x + 0.4, hi), (x + 0.6, hi)], BLACK.stroke_width(2)),
            ])?;
            let (px, py) = c.backend_coord(&(x + 0.5, 0.0));
            let below: TextStyle = (FONT, 13).into();
            let (tw, _) = root.estimate_text_size(&r.label, &below)?;
            root.draw(&Text::new(
                r.label.clone(),
                (px - tw as i32 / 2, py + 8),
                below.clone(),
            ))?;
            let info = format!("{:.0} % of {}", r.rate * 100.0, r.n);
            let (iw, _) = root.estimate_text_size(&info, &below)?;
            root.draw(&Text::new(info, (px - iw as i32 / 2, py + 26), below))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pixels of a colour close to `c`.
    fn count(img: &RgbImage, c: RGBColor) -> usize {
        img.pixels()
            .filter(|p| {
                (i32::from(p[0]) - i32::from(c.0)).abs() < 12
                    && (i32::from(p[1]) - i32::from(c.1)).abs() < 12
                    && (i32::from(p[2]) - i32::from(c.2)).abs() < 12
            })
            .count()
    }

    /// Dark pixels (text, axes) in a horizontal band of rows.
    fn ink_in_rows(img: &RgbImage, rows: std::ops::Range<u32>) -> usize {
        rows.flat_map(|y| (0..img.width()).map(move |x| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0.iter().all(|&v| v < 90))
            .count()
    }

    #[test]
    fn the_scatter_has_axes_text_band_and_points() {
        let t: Vec<f64> = (0..200).map(|i| 30.0 + f64::from(i) * 0.6).collect();
        let p: Vec<f64> = t.iter().map(|v| v + 5.0).collect();
        let img = scatter("test scatter", &p, &t, 15.0).unwrap();
        assert_eq!(img.dimensions(), (640, 600));
        // Caption and the x axis description are drawn (text is dark ink).
        assert!(ink_in_rows(&img, 0..30) > 50, "no caption");
        assert!(ink_in_rows(&img, 560..600) > 50, "no x axis description");
        // The points (blue over white) and the band (orange at 15 % over white: 253, 237, 223).
        assert!(img.pixels().filter(|q| q[2] > 150 && q[0] < 150).count() > 200);
        assert!(count(&img, RGBColor(253, 237, 223)) > 5000);
        // An empty scatter draws too.
        scatter("empty", &[], &[], 15.0).unwrap();
    }

    #[test]
    fn the_confusion_matrix_shades_by_row_share() {
        let img = confusion(
            "c",
            &[[90, 10, 0], [0, 50, 50], [0, 0, 0]],
            ["left", "straight", "right"],
        )
        .unwrap();
        // The 90 % cell is darker than the 10 % one of the same row; an empty row stays white.
        let at = |x: u32, y: u32| img.get_pixel(x, y).0[0];
        assert!(at(150 + 100, 100 + 5) < at(150 + 120 + 100, 100 + 5));
        assert_eq!(at(150 + 100, 100 + 240 + 5), 255);
    }

    #[test]
    fn curves_and_rates_and_maps_draw() {
        let e: Vec<EpochLoss> = (1..=6)
            .map(|k| EpochLoss {
                epoch: k,
                train: 1.0 / k as f64,
                val: (k != 3).then(|| 1.2 / k as f64),
            })
            .collect();
        let img = training_curves("curves", &e).unwrap();
        assert!(count(&img, ORANGE) > 50 && count(&img, BLUE_PT) > 50);
        training_curves("one epoch", &e[..1]).unwrap();
        let r = success_rates(
            "rates",
            &[
                Rate {
                    label: "tunnel".into(),
                    rate: 0.3,
                    ci95: [0.2, 0.4],
                    n: 100,
                },
                Rate {
                    label: "hall".into(),
                    rate: 1.0,
                    ci95: [0.96, 1.0],
                    n: 100,
                },
            ],
        )
        .unwrap();
        // Two bars of the bar colour over white: many bluish pixels.
        assert!(r.pixels().filter(|q| q[2] > 150 && q[0] < 120).count() > 1000);
        let w = World::generate(4).unwrap();
        let p = [w.start.x, w.start.y];
        let img = trajectories("map", &w, &[(vec![p, [p[0] + 100.0, p[1]]], true)], 3).unwrap();
        assert!(count(&img, WALL) > 1000 && count(&img, FLIGHT) > 5);
    }

    #[test]
    fn a_bad_path_is_a_write_error() {
        let img = RgbImage::new(2, 2);
        let e = save(&img, Path::new("/nonexistent-dir/x.png")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent-dir/x.png"), "{e}");
    }
}
