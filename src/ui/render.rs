//! Drawing: a pure function from a [`View`] to a ratatui frame.
//!
//! Layout (80x24 and larger):
//! ```text
//! ┌ status bar: MODE  phase  link  battery  height  ToF  temp  time  SNR  REC ┐
//! │ banners (untrained model, emergency armed, link alarm), one line each     │
//! ├ camera picture + overlays ─────────────────┬ yaw gauges, rc, video, link ─┤
//! ├ log pane ──────────────────────────────────┴──────────────────────────────┤
//! └ key help line ────────────────────────────────────────────────────────────┘
//! ```
//! Below [`MIN_WIDTH`]x[`MIN_HEIGHT`] a compact fallback is drawn instead.
//! Nothing here panics for any terminal size, including 0x0.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, Paragraph, Widget};
use ratatui::Frame;

use super::keymap::{KEYMAP, SUGGESTED_STICK_HOLD_MS};
use super::view::{FlightPhase, LogLevel, Mode, Picture, Prediction, View};

/// Narrowest terminal that gets the full layout.
pub const MIN_WIDTH: u16 = 60;
/// Shortest terminal that gets the full layout.
pub const MIN_HEIGHT: u16 = 16;
/// Battery at or above this is green.
pub const BATTERY_OK_PCT: u8 = 50;
/// Battery at or above this (and below [`BATTERY_OK_PCT`]) is yellow; below is red.
pub const BATTERY_LOW_PCT: u8 = 25;
/// Board temperature at or above this is yellow.
pub const TEMP_WARM_C: i32 = 80;
/// Board temperature at or above this is red.
pub const TEMP_HOT_C: i32 = 90;
/// A prediction older than this is drawn greyed out.
pub const PREDICTION_STALE_MS: u32 = 500;
/// Predicted degrees shown on the heading gauge.
pub const PRED_MIN_DEG: f32 = 30.0;
/// See [`PRED_MIN_DEG`].
pub const PRED_MAX_DEG: f32 = 150.0;

const PANEL_WIDTH: u16 = 34;
const HELP_TEXT_NOTE: &str = "sticks stay held briefly after the last key press";

/// Draw `view` over the whole frame.
pub fn render(frame: &mut Frame, view: &View) {
    let area = frame.area();
    render_to(frame.buffer_mut(), area, view);
}

/// Draw `view` into `area` of `buf` (what [`render`] does for the whole frame).
pub fn render_to(buf: &mut Buffer, area: Rect, view: &View) {
    let area = area.intersection(buf.area);
    if area.is_empty() {
        return;
    }
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
        render_compact(buf, area, view);
        return;
    }
    let banners = banners(view);
    let log_h = (area.height / 4).clamp(4, 12);
    let banner_h = u16::try_from(banners.len()).unwrap_or(u16::MAX);
    let [status_a, banner_a, body_a, log_a, help_a] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(banner_h),
        Constraint::Min(6),
        Constraint::Length(log_h),
        Constraint::Length(1),
    ])
    .areas(area);

    Paragraph::new(status_line(view)).render(status_a, buf);
    Paragraph::new(banners).render(banner_a, buf);

    let panel_w = PANEL_WIDTH.min(body_a.width / 2);
    let [cam_a, panel_a] =
        Layout::horizontal([Constraint::Min(10), Constraint::Length(panel_w)]).areas(body_a);
    render_camera(buf, cam_a, view);
    render_panel(buf, panel_a, view);
    render_log(buf, log_a, view);
    Paragraph::new(help_line()).render(help_a, buf);

    if view.show_help {
        render_help_overlay(buf, area);
    }
}

// ---------------------------------------------------------------- status bar

fn mode_color(mode: Mode) -> Color {
    match mode {
        Mode::Manual => Color::Cyan,
        Mode::Auto => Color::Green,
        Mode::Hold => Color::Yellow,
        Mode::Landing => Color::Magenta,
        Mode::Emergency => Color::Red,
    }
}

fn mode_badge(view: &View) -> Span<'static> {
    let text = match (&view.mode, &view.hold_reason) {
        (Mode::Hold, Some(reason)) => format!(" HOLD: {} ", one_line(reason)),
        (mode, _) => format!(" {} ", mode.label()),
    };
    Span::styled(
        text,
        Style::default()
            .fg(Color::Black)
            .bg(mode_color(view.mode))
            .add_modifier(Modifier::BOLD),
    )
}

fn battery_color(pct: u8) -> Color {
    if pct >= BATTERY_OK_PCT {
        Color::Green
    } else if pct >= BATTERY_LOW_PCT {
        Color::Yellow
    } else {
        Color::Red
    }
}

fn temp_color(c: i32) -> Color {
    if c >= TEMP_HOT_C {
        Color::Red
    } else if c >= TEMP_WARM_C {
        Color::Yellow
    } else {
        Color::Reset
    }
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "--".to_string(), |v| v.to_string())
}

fn status_line(view: &View) -> Line<'static> {
    let t = &view.telemetry;
    let dim = Style::default().fg(Color::DarkGray);
    let mut spans = vec![mode_badge(view), Span::raw(" ")];
    let phase_style = match view.phase {
        FlightPhase::Grounded => Style::default(),
        _ => Style::default().add_modifier(Modifier::BOLD),
    };
    spans.push(Span::styled(view.phase.label(), phase_style));
    spans.push(Span::raw("  "));
    if view.recording.is_some() {
        spans.push(Span::styled(
            "● REC",
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        ));
        spans.push(Span::raw("  "));
    }
    if view.link.connected {
        let age = view
            .link
            .state_age_ms
            .map_or(String::new(), |a| format!(" {a}ms"));
        spans.push(Span::styled(
            format!("LINK{age}"),
            Style::default().fg(Color::Green),
        ));
    } else {
        spans.push(Span::styled(
            "NO LINK",
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        ));
    }
    spans.push(Span::raw("  "));
    match t.battery_pct {
        Some(b) => spans.push(Span::styled(
            format!("BAT {b}%"),
            Style::default()
                .fg(battery_color(b))
                .add_modifier(Modifier::BOLD),
        )),
        None => spans.push(Span::styled("BAT --%", dim)),
    }
    spans.push(Span::raw(format!(
        "  H {}cm  ToF {}cm",
        opt(t.height_cm),
        opt(t.tof_cm)
    )));
    spans.push(Span::raw("  T "));
    match (t.temp_low_c, t.temp_high_c) {
        (None, None) => spans.push(Span::raw("--°C")),
        (lo, hi) => {
            let hottest = hi.or(lo).unwrap_or_default();
            spans.push(Span::styled(
                format!("{}-{}°C", opt(lo), opt(hi)),
                Style::default().fg(temp_color(hottest)),
            ));
        }
    }
    spans.push(Span::raw(format!("  {}s", opt(t.flight_time_s))));
    if let Some(snr) = t.wifi_snr {
        spans.push(Span::raw(format!("  SNR {snr}")));
    }
    Line::from(spans)
}

fn banners(view: &View) -> Vec<Line<'static>> {
    let mut out = Vec::new();
    if view.emergency_armed {
        out.push(banner(
            "EMERGENCY ARMED: press ! again to cut motors",
            Color::White,
            Color::Red,
        ));
    }
    if let Some(alarm) = &view.link.alarm {
        let (label, bg) = if view.link.connected {
            ("LINK", Color::Yellow)
        } else {
            ("LINK LOST", Color::Red)
        };
        let fg = if view.link.connected {
            Color::Black
        } else {
            Color::White
        };
        out.push(banner(&format!("{label}: {}", one_line(alarm)), fg, bg));
    }
    if !view.model_trained {
        out.push(banner(
            "UNTRAINED MODEL: predictions are meaningless",
            Color::Black,
            Color::Yellow,
        ));
    }
    out
}

fn banner(text: &str, fg: Color, bg: Color) -> Line<'static> {
    Line::from(format!(" {text} "))
        .style(Style::default().fg(fg).bg(bg).add_modifier(Modifier::BOLD))
        .centered()
}

fn one_line(s: &str) -> String {
    s.replace(['\n', '\r', '\t'], " ")
}

// -------------------------------------------------------------------- camera

fn render_camera(buf: &mut Buffer, area: Rect, view: &View) {
    let title = match &view.picture {
        Some(p) => format!(" Camera {}x{} ", p.width, p.height),
        None => " Camera ".to_string(),
    };
    let block = Block::bordered().title(title);
    let inner = block.inner(area);
    block.render(area, buf);
    if inner.is_empty() {
        return;
    }
    let pic_rect = match view.picture.as_ref().and_then(|p| fit(p, inner)) {
        Some((p, rect, out_h)) => {
            draw_picture(buf, rect, p, out_h);
            rect
        }
        None => {
            let msg = "no video";
            let y = inner.y + inner.height / 2;
            let w = u16::try_from(msg.len()).unwrap_or(0);
            let x = inner.x + inner.width.saturating_sub(w) / 2;
            put(buf, inner, x, y, msg, Style::default().fg(Color::DarkGray));
            inner
        }
    };
    if let Some(pred) = &view.prediction {
        draw_heading_marker(buf, pic_rect, pred, view.effective_fov_deg());
    }
    draw_yaw_overlay(buf, pic_rect, view.rc[3]);
}

/// The cell rectangle the picture occupies inside `inner` (aspect kept,
/// centred), and its height in pixels (two pixels per cell row).
fn fit(p: &Picture, inner: Rect) -> Option<(&Picture, Rect, u32)> {
    let (pw, ph) = (u64::from(p.width), u64::from(p.height));
    let (aw, ah) = (u64::from(inner.width), u64::from(inner.height) * 2);
    if pw == 0 || ph == 0 || aw == 0 || ah == 0 {
        return None;
    }
    let (out_w, out_h) = if pw * ah <= ph * aw {
        // height-limited
        (((pw * ah + ph / 2) / ph).clamp(1, aw), ah)
    } else {
        (aw, ((ph * aw + pw / 2) / pw).clamp(1, ah))
    };
    let w = u16::try_from(out_w).ok()?;
    let h = u16::try_from(out_h.div_ceil(2)).ok()?;
    let x = inner.x + (inner.width - w) / 2;
    let y = inner.y + (inner.height - h) / 2;
    Some((p, Rect::new(x, y, w, h), u32::try_from(out_h).ok()?))
}

fn draw_picture(buf: &mut Buffer, rect: Rect, p: &Picture, out_h: u32) {
    if rect.is_empty() || out_h == 0 {
        return;
    }
    let out_w = u64::from(rect.width);
    let (pw, ph) = (u64::from(p.width), u64::from(p.height));
    let sample = |cx: u32, py: u32| -> Color {
        let sx = u16::try_from(u64::from(cx) * pw / out_w).unwrap_or(u16::MAX);
        let sy = u16::try_from(u64::from(py) * ph / u64::from(out_h)).unwrap_or(u16::MAX);
        match p.pixel(sx, sy) {
            Some([r, g, b]) => Color::Rgb(r, g, b),
            None => Color::Black,
        }
    };
    for cy in 0..rect.height {
        for cx in 0..rect.width {
            let upper_py = u32::from(cy) * 2;
            let fg = sample(u32::from(cx), upper_py);
            let bg = if upper_py + 1 < out_h {
                sample(u32::from(cx), upper_py + 1)
            } else {
                Color::Reset
            };
            if let Some(cell) = buf.cell_mut((rect.x + cx, rect.y + cy)) {
                cell.set_symbol("▀").set_fg(fg).set_bg(bg);
            }
        }
    }
}

/// Column (relative to `rect.x`, may be out of range) where the predicted
/// way-out lies: centre is 90°, `t < 90` is to the right.
fn heading_column(width: u16, degrees: f32, fov_deg: f32) -> i32 {
    let w = f32::from(width);
    let px_per_degree = w / fov_deg;
    let x = w / 2.0 + (90.0 - degrees) * px_per_degree;
    // float -> int `as` saturates; NaN becomes 0
    x.floor() as i32
}

fn draw_heading_marker(buf: &mut Buffer, rect: Rect, pred: &Prediction, fov_deg: f32) {
    if rect.is_empty() {
        return;
    }
    let stale = pred.age_ms > PREDICTION_STALE_MS;
    let color = if stale {
        Color::DarkGray
    } else {
        Color::Yellow
    };
    let style = Style::default().fg(color).add_modifier(Modifier::BOLD);
    let col = heading_column(rect.width, pred.degrees, fov_deg);
    let last = i32::from(rect.width) - 1;
    let mid_y = rect.y + rect.height / 2;
    let label = format!("{:.0}°", pred.degrees);
    let label_w = i32::try_from(label.chars().count()).unwrap_or(0);
    let label_col;
    if col < 0 {
        put(buf, rect, rect.x, mid_y, "◀", style);
        label_col = 0;
    } else if col > last {
        put(buf, rect, rect.x + rect.width - 1, mid_y, "▶", style);
        label_col = last - label_w + 1;
    } else {
        let x = rect.x + u16::try_from(col).unwrap_or(0);
        for y in rect.top()..rect.bottom() {
            if let Some(cell) = buf.cell_mut((x, y)) {
                cell.set_symbol("┃").set_fg(color);
            }
        }
        label_col = col + 1;
        if label_col + label_w > last + 1 {
            // no room on the right: put it on the left of the marker
            let left = col - label_w;
            put_col(buf, rect, left, rect.bottom() - 1, &label, style);
            return;
        }
    }
    put_col(buf, rect, label_col, rect.bottom() - 1, &label, style);
}

fn draw_yaw_overlay(buf: &mut Buffer, rect: Rect, yaw: i8) {
    let text = match yaw {
        0 => "yaw 0".to_string(),
        d if d < 0 => format!("← yaw {}", d.unsigned_abs()),
        d => format!("yaw {d} →"),
    };
    let w = u16::try_from(text.chars().count()).unwrap_or(0);
    let x = rect.x + rect.width.saturating_sub(w) / 2;
    let style = Style::default()
        .fg(Color::White)
        .bg(Color::Black)
        .add_modifier(Modifier::BOLD);
    put(buf, rect, x, rect.y, &text, style);
}

/// Write `text` at column `col` (relative to `clip.x`, may be negative) of row `y`.
fn put_col(buf: &mut Buffer, clip: Rect, col: i32, y: u16, text: &str, style: Style) {
    let col = col.max(0);
    let x = u16::try_from(col).map_or(u16::MAX, |c| clip.x.saturating_add(c));
    put(buf, clip, x, y, text, style);
}

/// Write `text` at (`x`, `y`), clipped to `clip` and the buffer; never panics.
fn put(buf: &mut Buffer, clip: Rect, x: u16, y: u16, text: &str, style: Style) {
    let clip = clip.intersection(buf.area);
    if y < clip.top() || y >= clip.bottom() || x < clip.left() || x >= clip.right() {
        return;
    }
    let max = usize::from(clip.right() - x);
    buf.set_stringn(x, y, text, max, style);
}

// --------------------------------------------------------------- side panel

/// A bar of `width` cells for `value` in `-range..=range`, filled from the centre.
fn signed_bar(value: i32, range: i32, width: u16, color: Color) -> Vec<Span<'static>> {
    let w = i32::from(width);
    if w <= 0 || range <= 0 {
        return Vec::new();
    }
    let centre = w / 2;
    let v = value.clamp(-range, range);
    let pos = centre + (v * centre) / range;
    let mut spans = Vec::with_capacity(usize::from(width));
    for i in 0..w {
        let filled = (v < 0 && i >= pos && i < centre) || (v > 0 && i > centre && i <= pos);
        let (sym, style) = if i == centre {
            ("┼", Style::default())
        } else if filled {
            ("█", Style::default().fg(color))
        } else {
            ("─", Style::default().fg(Color::DarkGray))
        };
        spans.push(Span::styled(sym, style));
    }
    spans
}

/// A scale of `width` cells from [`PRED_MAX_DEG`] (left) to [`PRED_MIN_DEG`]
/// (right) with a marker at `degrees`, matching the picture's direction.
fn heading_scale(degrees: Option<f32>, width: u16, color: Color) -> Vec<Span<'static>> {
    let w = i32::from(width);
    if w <= 0 {
        return Vec::new();
    }
    let centre = w / 2;
    let marker = degrees.filter(|d| d.is_finite()).map(|d| {
        let d = d.clamp(PRED_MIN_DEG, PRED_MAX_DEG);
        let frac = (PRED_MAX_DEG - d) / (PRED_MAX_DEG - PRED_MIN_DEG);
        ((frac * (w - 1) as f32).round() as i32).clamp(0, w - 1)
    });
    (0..w)
        .map(|i| {
            if Some(i) == marker {
                Span::styled("●", Style::default().fg(color).add_modifier(Modifier::BOLD))
            } else if i == centre {
                Span::raw("┼")
            } else {
                Span::styled("─", Style::default().fg(Color::DarkGray))
            }
        })
        .collect()
}

fn with_ends(mut bar: Vec<Span<'static>>) -> Line<'static> {
    bar.insert(0, Span::raw("L "));
    bar.push(Span::raw(" R"));
    Line::from(bar)
}

fn label(s: &str) -> Span<'static> {
    Span::styled(
        s.to_string(),
        Style::default()
            .fg(Color::Cyan)
            .add_modifier(Modifier::BOLD),
    )
}

fn render_panel(buf: &mut Buffer, area: Rect, view: &View) {
    let block = Block::bordered().title(" Control ");
    let inner = block.inner(area);
    block.render(area, buf);
    if inner.is_empty() {
        return;
    }
    let bar_w = inner.width.saturating_sub(4);
    let yaw = view.rc[3];
    let arrow = match yaw {
        d if d < 0 => " ←",
        d if d > 0 => " →",
        _ => "",
    };
    let mut lines = vec![
        Line::from(vec![
            label("Yaw cmd "),
            Span::raw(format!("{yaw:>4}{arrow}")),
        ]),
        with_ends(signed_bar(i32::from(yaw), 100, bar_w, Color::Green)),
    ];
    let (pred_color, pred_text) = match &view.prediction {
        Some(p) => {
            let stale = p.age_ms > PREDICTION_STALE_MS;
            let color = if stale {
                Color::DarkGray
            } else {
                Color::Yellow
            };
            let stale_txt = if stale { " stale" } else { "" };
            let conf = p
                .confidence
                .map_or(String::new(), |c| format!(" p{:.2}", c.clamp(0.0, 1.0)));
            (
                color,
                format!(
                    "{:>3.0}° y{:+.2}{conf} {}ms{stale_txt}",
                    p.degrees, p.y, p.age_ms
                ),
            )
        }
        None => (Color::DarkGray, "  --".to_string()),
    };
    lines.push(Line::from(vec![label("Heading "), Span::raw(pred_text)]));
    lines.push(with_ends(heading_scale(
        view.prediction.map(|p| p.degrees),
        bar_w,
        pred_color,
    )));
    let [a, b, c, d] = view.rc;
    lines.push(Line::from(vec![
        label("rc "),
        Span::raw(format!("a{a:>4} b{b:>4} c{c:>4} d{d:>4}")),
    ]));
    lines.push(Line::from(vec![
        label("speed "),
        Span::raw(format!(
            "auto fwd {} manual {}",
            view.forward_speed, view.manual_speed
        )),
    ]));
    let t = &view.telemetry;
    lines.push(Line::from(vec![
        label("att "),
        Span::raw(format!(
            "yaw {}° v {}/{}/{}",
            opt(t.yaw_deg),
            opt(t.speed_x),
            opt(t.speed_y),
            opt(t.speed_z)
        )),
    ]));
    let v = &view.video;
    lines.push(Line::from(vec![
        label("video "),
        Span::raw(format!("{:.1} fps  dec {:.1} ms", v.fps, v.decode_ms)),
    ]));
    let lat = v
        .latency_p50_ms
        .map_or_else(|| "--".to_string(), |l| format!("{l:.0}"));
    lines.push(Line::raw(format!(
        "  lat {lat} ms  age {} ms  drop {}",
        opt(v.frame_age_ms),
        v.drops
    )));
    lines.push(Line::raw(format!(
        "  frames {} err {} dmg {} lost {}",
        v.frames_decoded, v.decode_errors, v.damaged, v.socket_drops
    )));
    let l = &view.link;
    lines.push(Line::from(vec![
        label("link "),
        Span::raw(format!(
            "sent {}  timeouts {}  late {}",
            l.commands_sent, l.timeouts, l.late_replies
        )),
    ]));
    lines.push(Line::raw(format!(
        "  foreign {}  state age {} ms",
        l.foreign_datagrams,
        opt(l.state_age_ms)
    )));
    Paragraph::new(lines).render(inner, buf);
}

// ----------------------------------------------------------------- log, help

fn level_style(level: LogLevel) -> Style {
    match level {
        LogLevel::Error => Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        LogLevel::Warn => Style::default().fg(Color::Yellow),
        LogLevel::Info => Style::default().fg(Color::Green),
        LogLevel::Debug => Style::default().fg(Color::DarkGray),
    }
}

fn render_log(buf: &mut Buffer, area: Rect, view: &View) {
    let title = match &view.recording {
        Some(path) => format!(" Log | recording to {} ", one_line(path)),
        None => " Log ".to_string(),
    };
    let block = Block::bordered().title(title);
    let inner = block.inner(area);
    block.render(area, buf);
    let n = usize::from(inner.height);
    let skip = view.log.len().saturating_sub(n);
    let lines: Vec<Line> = view.log[skip..]
        .iter()
        .map(|l| {
            Line::from(vec![
                Span::styled(l.level.tag(), level_style(l.level)),
                Span::raw(" "),
                Span::raw(one_line(&l.text)),
            ])
        })
        .collect();
    Paragraph::new(lines).render(inner, buf);
}

fn compact(s: &str) -> String {
    s.replace(" / ", "/")
}

/// The one-line key help, built from [`KEYMAP`].
pub fn help_line() -> Line<'static> {
    let mut spans = Vec::new();
    for (i, (keys, desc)) in KEYMAP.iter().enumerate() {
        if i > 0 {
            spans.push(Span::raw("  "));
        }
        spans.push(Span::styled(
            compact(keys),
            Style::default()
                .fg(Color::Cyan)
                .add_modifier(Modifier::BOLD),
        ));
        spans.push(Span::raw(format!(" {}", compact(desc))));
    }
    Line::from(spans)
}

fn render_help_overlay(buf: &mut Buffer, area: Rect) {
    let key_w = KEYMAP
        .iter()
        .map(|(k, _)| k.chars().count())
        .max()
        .unwrap_or(0);
    let mut lines: Vec<Line> = KEYMAP
        .iter()
        .map(|(k, d)| {
            Line::from(vec![
                Span::styled(
                    format!(" {k:<key_w$}  "),
                    Style::default()
                        .fg(Color::Cyan)
                        .add_modifier(Modifier::BOLD),
                ),
                Span::raw(*d),
            ])
        })
        .collect();
    lines.push(Line::raw(""));
    lines.push(Line::raw(format!(
        " {HELP_TEXT_NOTE} (~{SUGGESTED_STICK_HOLD_MS} ms)"
    )));
    let want_h = u16::try_from(lines.len() + 2).unwrap_or(u16::MAX);
    let want_w = lines
        .iter()
        .map(|l| u16::try_from(l.width()).unwrap_or(u16::MAX))
        .max()
        .unwrap_or(0)
        .saturating_add(3);
    let w = want_w.min(area.width);
    let h = want_h.min(area.height);
    let popup = Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    );
    Clear.render(popup, buf);
    Paragraph::new(lines)
        .block(Block::bordered().title(" Keys (? closes) "))
        .render(popup, buf);
}

// ------------------------------------------------------------------- compact

fn render_compact(buf: &mut Buffer, area: Rect, view: &View) {
    let mut lines = vec![Line::from(mode_badge(view))];
    if view.emergency_armed {
        lines.push(Line::styled(
            "EMERGENCY ARMED: press ! again",
            Style::default().fg(Color::White).bg(Color::Red),
        ));
    }
    let bat = view
        .telemetry
        .battery_pct
        .map_or_else(|| "BAT --%".to_string(), |b| format!("BAT {b}%"));
    let link = if view.link.connected {
        "LINK"
    } else {
        "NO LINK"
    };
    lines.push(Line::raw(format!("{} {bat} {link}", view.phase.label())));
    if !view.model_trained {
        lines.push(Line::styled(
            "UNTRAINED MODEL",
            Style::default().fg(Color::Black).bg(Color::Yellow),
        ));
    }
    lines.push(Line::styled(
        format!("too small: need {MIN_WIDTH}x{MIN_HEIGHT}"),
        Style::default().fg(Color::DarkGray),
    ));
    Paragraph::new(lines).render(area, buf);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ui::view::{LinkView, LogLine, Telemetry, VideoStats};
    use proptest::prelude::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn draw(view: &View, w: u16, h: u16) -> TestBackend {
        let mut term = Terminal::new(TestBackend::new(w, h)).unwrap();
        term.draw(|f| render(f, view)).unwrap();
        term.backend().clone()
    }

    fn gradient(w: u16, h: u16) -> Picture {
        let mut rgb = Vec::with_capacity(usize::from(w) * usize::from(h) * 3);
        for y in 0..h {
            for x in 0..w {
                rgb.extend([
                    (u32::from(x) * 255 / u32::from(w)) as u8,
                    (u32::from(y) * 255 / u32::from(h)) as u8,
                    128,
                ]);
            }
        }
        Picture {
            width: w,
            height: h,
            rgb,
        }
    }

    fn grounded_manual() -> View {
        View {
            model_trained: true,
            link: LinkView {
                connected: true,
                state_age_ms: Some(12),
                alarm: None,
                commands_sent: 3,
                timeouts: 0,
                late_replies: 0,
                foreign_datagrams: 0,
            },
            telemetry: Telemetry {
                battery_pct: Some(87),
                height_cm: Some(0),
                tof_cm: Some(10),
                temp_low_c: Some(52),
                temp_high_c: Some(55),
                flight_time_s: Some(0),
                yaw_deg: Some(-3),
                speed_x: Some(0),
                speed_y: Some(0),
                speed_z: Some(0),
                wifi_snr: Some(90),
            },
            manual_speed: 50,
            forward_speed: 20,
            log: vec![
                LogLine::new(LogLevel::Info, "connected to 127.100.10.1:8889"),
                LogLine::new(LogLevel::Info, "SDK mode entered"),
            ],
            ..View::default()
        }
    }

    fn auto_with_picture() -> View {
        let mut v = grounded_manual();
        v.mode = Mode::Auto;
        v.phase = FlightPhase::Flying;
        v.airborne = true;
        v.picture = Some(gradient(160, 120));
        v.prediction = Some(Prediction {
            confidence: None,
            y: -0.4,
            degrees: 70.0,
            age_ms: 80,
        });
        v.rc = [0, 20, 0, 35];
        v.telemetry.height_cm = Some(110);
        v.telemetry.tof_cm = Some(105);
        v.telemetry.flight_time_s = Some(42);
        v.telemetry.battery_pct = Some(41);
        v.video = VideoStats {
            fps: 29.7,
            decode_ms: 4.2,
            latency_p50_ms: Some(182.0),
            drops: 3,
            frame_age_ms: Some(35),
            frames_decoded: 1234,
            decode_errors: 1,
            damaged: 0,
            socket_drops: 0,
        };
        v.recording = Some("rec/2024-flight.jsonl".into());
        v.log.push(LogLine::new(LogLevel::Info, "auto engaged"));
        v
    }

    fn hold_link_lost() -> View {
        let mut v = auto_with_picture();
        v.mode = Mode::Hold;
        v.hold_reason = Some("link lost".into());
        v.link.connected = false;
        v.link.state_age_ms = Some(1800);
        v.link.alarm = Some("no state for 1.8 s".into());
        v.link.timeouts = 4;
        v.prediction = Some(Prediction {
            confidence: None,
            y: 0.1,
            degrees: 95.0,
            age_ms: 1900,
        });
        v.rc = [0; 4];
        v.telemetry.battery_pct = Some(18);
        v.telemetry.temp_high_c = Some(91);
        v.emergency_armed = true;
        v.log
            .push(LogLine::new(LogLevel::Error, "command timed out: rc"));
        v
    }

    #[test]
    fn snapshot_grounded_manual() {
        insta::assert_snapshot!(draw(&grounded_manual(), 80, 24));
    }

    #[test]
    fn snapshot_auto_with_picture() {
        insta::assert_snapshot!(draw(&auto_with_picture(), 80, 24));
    }

    #[test]
    fn snapshot_auto_large() {
        insta::assert_snapshot!(draw(&auto_with_picture(), 120, 40));
    }

    #[test]
    fn snapshot_hold_link_lost() {
        insta::assert_snapshot!(draw(&hold_link_lost(), 80, 24));
    }

    #[test]
    fn snapshot_untrained_model() {
        let mut v = auto_with_picture();
        v.model_trained = false;
        insta::assert_snapshot!(draw(&v, 80, 24));
    }

    #[test]
    fn snapshot_tiny_terminal() {
        insta::assert_snapshot!(draw(&hold_link_lost(), 30, 6));
    }

    #[test]
    fn snapshot_help_overlay() {
        let mut v = grounded_manual();
        v.show_help = true;
        insta::assert_snapshot!(draw(&v, 80, 24));
    }

    fn text(b: &TestBackend) -> String {
        b.to_string()
    }

    #[test]
    fn banners_appear_only_when_needed() {
        let t = text(&draw(&grounded_manual(), 80, 24));
        assert!(!t.contains("UNTRAINED"));
        assert!(!t.contains("EMERGENCY ARMED"));
        assert!(!t.contains("LINK LOST"));
        let t = text(&draw(&hold_link_lost(), 80, 24));
        assert!(!t.contains("UNTRAINED"));
        assert!(t.contains("EMERGENCY ARMED: press ! again to cut motors"));
        assert!(t.contains("LINK LOST: no state for 1.8 s"));
        assert!(t.contains("HOLD: link lost"));
        let mut v = grounded_manual();
        v.model_trained = false;
        assert!(text(&draw(&v, 80, 24)).contains("UNTRAINED MODEL: predictions are meaningless"));
    }

    #[test]
    fn mode_and_battery_colours() {
        let b = draw(&hold_link_lost(), 80, 24);
        let buf = b.buffer();
        // the badge starts at the top-left corner
        assert_eq!(buf[(1, 0)].symbol(), "H");
        assert_eq!(buf[(1, 0)].bg, Color::Yellow);
        let row0: Vec<&str> = (0..80u16).map(|x| buf[(x, 0)].symbol()).collect();
        let col = row0.windows(3).position(|w| w == ["B", "A", "T"]).unwrap();
        assert_eq!(buf[(u16::try_from(col).unwrap(), 0)].fg, Color::Red);
        assert_eq!(battery_color(87), Color::Green);
        assert_eq!(battery_color(BATTERY_OK_PCT - 1), Color::Yellow);
        assert_eq!(battery_color(BATTERY_LOW_PCT - 1), Color::Red);
    }

    #[test]
    fn half_blocks_carry_upper_and_lower_pixels() {
        // 2x4 picture into a 2x2-cell area: exact fit, one pixel per half-cell
        let mut rgb = Vec::new();
        for i in 0..8u8 {
            rgb.extend([i * 10, 0, 0]);
        }
        let p = Picture {
            width: 2,
            height: 4,
            rgb,
        };
        let inner = Rect::new(3, 1, 2, 2);
        let (p, rect, out_h) = fit(&p, inner).unwrap();
        assert_eq!(rect, inner);
        assert_eq!(out_h, 4);
        let mut buf = Buffer::empty(Rect::new(0, 0, 8, 4));
        draw_picture(&mut buf, rect, p, out_h);
        let c = &buf[(4, 2)];
        assert_eq!(c.symbol(), "▀");
        assert_eq!(c.fg, Color::Rgb(50, 0, 0), "pixel (1,2)");
        assert_eq!(c.bg, Color::Rgb(70, 0, 0), "pixel (1,3)");
        assert_eq!(buf[(3, 1)].fg, Color::Rgb(0, 0, 0));
        assert_eq!(buf[(3, 1)].bg, Color::Rgb(20, 0, 0));
    }

    #[test]
    fn fit_keeps_aspect_and_centres() {
        let p = gradient(160, 120);
        // 60x20 cells = 60x40 px: height-limited, 4:3 -> 53x40 px (53x20 cells)
        let (_, rect, out_h) = fit(&p, Rect::new(0, 0, 60, 20)).unwrap();
        assert_eq!((rect.width, rect.height, out_h), (53, 20, 40));
        assert_eq!(rect.x, 3);
        // 20x40 cells = 20x80 px: width-limited -> 20x15 px (8 cells)
        let (_, rect, out_h) = fit(&p, Rect::new(0, 0, 20, 40)).unwrap();
        assert_eq!((rect.width, rect.height, out_h), (20, 8, 15));
        assert_eq!(rect.y, 16);
        assert!(fit(&gradient(0, 10), Rect::new(0, 0, 5, 5)).is_none());
    }

    #[test]
    fn heading_direction_and_scale() {
        // centre is 90°
        assert_eq!(heading_column(100, 90.0, 70.0), 50);
        // way out to the right when t < 90
        assert!(heading_column(100, 70.0, 70.0) > 50);
        assert!(heading_column(100, 110.0, 70.0) < 50);
        // half the field of view reaches the edge
        assert_eq!(heading_column(100, 55.0, 70.0), 100);
        assert_eq!(heading_column(100, 125.0, 70.0), 0);
        // 20° at 1 px/deg
        assert_eq!(heading_column(70, 70.0, 70.0), 35 + 20);
        // nonsense does not panic
        let _ = heading_column(10, f32::NAN, 70.0);
        let _ = heading_column(10, f32::INFINITY, 70.0);
    }

    #[test]
    fn heading_marker_drawn_on_the_right_column() {
        let mut v = auto_with_picture();
        v.view_fov_deg = 60.0;
        let b = draw(&v, 80, 24);
        let buf = b.buffer();
        // find the picture: first row containing a half block
        let (y, x0, x1) = (0..24u16)
            .find_map(|y| {
                let xs: Vec<u16> = (0..80u16)
                    .filter(|&x| matches!(buf[(x, y)].symbol(), "▀" | "┃"))
                    .collect();
                (!xs.is_empty()).then(|| (y, xs[0], *xs.last().unwrap()))
            })
            .unwrap();
        let w = x1 - x0 + 1;
        let expected = x0 + u16::try_from(heading_column(w, 70.0, 60.0)).unwrap();
        assert_eq!(buf[(expected, y + 1)].symbol(), "┃");
        assert!(expected > x0 + w / 2);
    }

    #[test]
    fn out_of_view_prediction_gets_an_edge_arrow() {
        let mut v = auto_with_picture();
        v.prediction = Some(Prediction {
            confidence: None,
            y: 1.0,
            degrees: 30.0,
            age_ms: 0,
        });
        let t = text(&draw(&v, 80, 24));
        assert!(t.contains('▶'));
        assert!(!t.contains('┃'));
        assert!(t.contains("30°"));
    }

    #[test]
    fn yaw_overlay_direction() {
        let mut v = auto_with_picture();
        v.rc[3] = -40;
        assert!(text(&draw(&v, 80, 24)).contains("← yaw 40"));
        v.rc[3] = 40;
        assert!(text(&draw(&v, 80, 24)).contains("yaw 40 →"));
    }

    #[test]
    fn signed_bar_fills_from_centre() {
        let syms = |v| -> String {
            signed_bar(v, 100, 11, Color::Green)
                .iter()
                .map(|s| s.content.to_string())
                .collect()
        };
        assert_eq!(syms(0), "─────┼─────");
        assert_eq!(syms(100), "─────┼█████");
        assert_eq!(syms(-100), "█████┼─────");
        assert_eq!(syms(-40), "───██┼─────");
        assert_eq!(syms(500), syms(100));
    }

    #[test]
    fn heading_scale_matches_picture_direction() {
        let syms = |d| -> String {
            heading_scale(d, 13, Color::Yellow)
                .iter()
                .map(|s| s.content.to_string())
                .collect()
        };
        assert_eq!(syms(None), "──────┼──────");
        assert_eq!(syms(Some(150.0)), "●─────┼──────");
        assert_eq!(syms(Some(30.0)), "──────┼─────●");
        assert_eq!(syms(Some(90.0)), "──────●──────");
        assert_eq!(syms(Some(f32::NAN)), syms(None));
    }

    #[test]
    fn log_shows_newest_lines() {
        let mut v = grounded_manual();
        v.log = (0..50)
            .map(|i| LogLine::new(LogLevel::Warn, format!("line {i}\nmore")))
            .collect();
        let t = text(&draw(&v, 80, 24));
        assert!(t.contains("WARN line 49 more"));
        assert!(!t.contains("line 40 "));
    }

    #[test]
    fn help_line_lists_the_keymap() {
        let l = help_line();
        let s: String = l.spans.iter().map(|s| s.content.to_string()).collect();
        for (k, _) in KEYMAP {
            assert!(s.contains(&compact(k)), "{k}");
        }
        assert!(s.starts_with("q quit  ? help  ! EMERGENCY"));
    }

    fn arb_view() -> impl Strategy<Value = View> {
        (
            0usize..5,
            proptest::option::of((0u16..300, 0u16..300, any::<bool>())),
            proptest::option::of((any::<f32>(), any::<u32>())),
            any::<[i8; 4]>(),
            any::<f32>(),
            ".{0,200}",
            proptest::collection::vec(".{0,120}", 0..30),
            (any::<bool>(), any::<bool>(), any::<bool>(), any::<bool>()),
            proptest::option::of(any::<u8>()),
        )
            .prop_map(
                |(mode, pic, pred, rc, fov, s, log, (armed, trained, help, conn), bat)| {
                    let mode = [
                        Mode::Manual,
                        Mode::Auto,
                        Mode::Hold,
                        Mode::Landing,
                        Mode::Emergency,
                    ][mode];
                    View {
                        mode,
                        hold_reason: Some(s.clone()),
                        picture: pic.map(|(w, h, short)| {
                            let n = usize::from(w) * usize::from(h) * 3;
                            Picture {
                                width: w,
                                height: h,
                                rgb: vec![200; if short { n / 2 } else { n }],
                            }
                        }),
                        prediction: pred.map(|(degrees, age_ms)| Prediction {
                            y: degrees,
                            degrees,
                            age_ms,
                            confidence: None,
                        }),
                        rc,
                        view_fov_deg: fov,
                        recording: Some(s.clone()),
                        log: log
                            .into_iter()
                            .map(|t| LogLine::new(LogLevel::Error, t))
                            .collect(),
                        emergency_armed: armed,
                        model_trained: trained,
                        show_help: help,
                        link: LinkView {
                            connected: conn,
                            alarm: Some(s),
                            ..LinkView::default()
                        },
                        telemetry: Telemetry {
                            battery_pct: bat,
                            temp_high_c: Some(i32::MAX),
                            temp_low_c: Some(i32::MIN),
                            ..Telemetry::default()
                        },
                        video: VideoStats {
                            fps: f32::NAN,
                            decode_ms: f32::INFINITY,
                            latency_p50_ms: Some(f32::NEG_INFINITY),
                            ..VideoStats::default()
                        },
                        ..View::default()
                    }
                },
            )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        #[test]
        fn never_panics_at_any_size(w in 0u16..140, h in 0u16..60, x in 0u16..5, y in 0u16..5, view in arb_view()) {
            let area = Rect::new(x, y, w, h);
            let mut buf = Buffer::empty(area);
            render_to(&mut buf, area, &view);
            // also into a sub-area of a larger buffer, and via a real Frame
            let mut big = Buffer::empty(Rect::new(0, 0, w.saturating_add(10), h.saturating_add(10)));
            render_to(&mut big, area, &view);
            let _ = draw(&view, w, h);
        }
    }

    #[test]
    fn tiny_sizes() {
        let v = hold_link_lost();
        for (w, h) in [
            (0, 0),
            (1, 1),
            (10, 5),
            (0, 10),
            (10, 0),
            (59, 24),
            (80, 15),
        ] {
            let _ = draw(&v, w, h);
        }
    }
}
