//! The terminal shell of `fly`: a render task that turns the flight's status into a
//! [`crate::ui::view::View`] 15 times a second and draws it, and a keyboard thread. The terminal
//! is restored when the task ends, and on panic (ratatui's hook).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

use super::{Phase, Status};
use crate::control::Mode;
use crate::link::Link;
use crate::time::now;
use crate::ui::keymap::{map_key, Action as Key};
use crate::ui::view::{
    self, FlightPhase, LinkView, LogLine, Picture, Prediction, Telemetry, VideoStats, View,
};
use crate::video::pipeline::FrameSlot;

/// What the UI reads.
pub(crate) struct UiInputs {
    pub link: Link,
    pub slot: Arc<FrameSlot>,
    pub video_stats: crate::video::pipeline::StatsHandle,
    pub status: watch::Receiver<Option<Status>>,
    pub model_trained: bool,
    /// The flight's start: the status gives times as microseconds since it.
    pub t0: Instant,
}

/// The running UI.
pub(crate) struct UiHandle {
    task: tokio::task::JoinHandle<()>,
    keys: Option<std::thread::JoinHandle<()>>,
    stop: Arc<AtomicBool>,
}

impl UiHandle {
    /// Waits for the UI to restore the terminal.
    pub async fn join(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = (&mut self.task).await;
        if let Some(k) = self.keys.take() {
            let _ = tokio::task::spawn_blocking(move || k.join()).await;
        }
    }
}

/// Takes over the terminal and starts drawing.
pub(crate) fn spawn(
    inp: UiInputs,
    keys: mpsc::Sender<Key>,
    cancel: CancellationToken,
) -> std::io::Result<UiHandle> {
    let stop = Arc::new(AtomicBool::new(false));
    let kstop = stop.clone();
    let kcancel = cancel.clone();
    let keys_thread = std::thread::Builder::new()
        .name("keyboard".into())
        .spawn(move || {
            while !kstop.load(Ordering::Relaxed) {
                match crossterm::event::poll(Duration::from_millis(50)) {
                    Ok(true) => {
                        if let Ok(crossterm::event::Event::Key(k)) = crossterm::event::read() {
                            if let Some(a) = map_key(&k) {
                                if keys.blocking_send(a).is_err() {
                                    break;
                                }
                            }
                        }
                    }
                    Ok(false) => {}
                    Err(_) => {
                        kcancel.cancel();
                        break;
                    }
                }
            }
        })?;
    let mut terminal = ratatui::init();
    let tstop = stop.clone();
    let task = tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(66));
        let (mut seq0, mut t0, mut fps) = (0u64, now(), 0.0f32);
        while !tstop.load(Ordering::Relaxed) {
            tick.tick().await;
            let seq = inp.slot.latest().map_or(0, |f| f.seq);
            let dt = t0.elapsed().as_secs_f32();
            if dt >= 1.0 {
                fps = seq.saturating_sub(seq0) as f32 / dt;
                (seq0, t0) = (seq, now());
            }
            let mut v = build_view(&inp);
            v.video.fps = fps;
            if terminal.draw(|f| crate::ui::render::render(f, &v)).is_err() {
                cancel.cancel();
                break;
            }
        }
        ratatui::restore();
    });
    Ok(UiHandle {
        task,
        keys: Some(keys_thread),
        stop,
    })
}

/// tokio's clock, the one the link stamps state lines and frames with.
fn ms(d: Duration) -> u32 {
    d.as_millis().min(u128::from(u32::MAX)) as u32
}

fn build_view(inp: &UiInputs) -> View {
    let now = now();
    let status = inp.status.borrow().clone();
    let st = inp.link.state().borrow().clone();
    let c = inp.link.counters();
    let frame = inp.slot.latest();
    let vs = inp.video_stats.stats();
    let mut v = View {
        model_trained: inp.model_trained,
        ..View::default()
    };
    let age = st.as_ref().map(|s| ms(now.saturating_duration_since(s.at)));
    v.link = LinkView {
        connected: age.is_some_and(|a| a < 1000),
        state_age_ms: age,
        alarm: match age {
            Some(a) if a >= 1000 => Some(format!("no state for {:.1} s", f64::from(a) / 1000.0)),
            None => Some("waiting for state".into()),
            _ => None,
        },
        commands_sent: c.session.commands_sent,
        timeouts: c.session.timeouts,
        late_replies: c.session.late_replies,
        foreign_datagrams: c.foreign,
    };
    if let Some(s) = &st {
        let s = &s.state;
        v.telemetry = Telemetry {
            battery_pct: s.bat.and_then(|b| u8::try_from(b.clamp(0, 100)).ok()),
            height_cm: s.h,
            tof_cm: s.tof,
            temp_low_c: s.templ,
            temp_high_c: s.temph,
            flight_time_s: s.time.and_then(|t| u32::try_from(t).ok()),
            yaw_deg: s.yaw,
            speed_x: s.vgx,
            speed_y: s.vgy,
            speed_z: s.vgz,
            wifi_snr: None,
        };
    }
    if let Some(f) = &frame {
        v.video = VideoStats {
            fps: vs.fps as f32,
            decode_ms: f.decode.as_secs_f32() * 1e3,
            latency_p50_ms: None,
            drops: vs.dropped_queue_full + vs.skipped_until_idr,
            frame_age_ms: Some(ms(now.saturating_duration_since(f.last_arrival))),
            frames_decoded: vs.frames,
            decode_errors: vs.decode_errors,
            damaged: vs.damaged,
            socket_drops: c.video_socket_drops,
        };
        if let Some(p) = &f.preview {
            v.picture = Some(Picture {
                width: u16::try_from(p.width).unwrap_or(0),
                height: u16::try_from(p.height).unwrap_or(0),
                rgb: p.data.clone(),
            });
        }
    }
    if let Some(Status {
        flight: s,
        show_help,
        log,
    }) = status
    {
        v.mode = match s.mode {
            Mode::Manual => view::Mode::Manual,
            Mode::Auto => view::Mode::Auto,
            Mode::Hold => view::Mode::Hold,
            Mode::Landing => view::Mode::Landing,
            Mode::Emergency => view::Mode::Emergency,
        };
        v.hold_reason = s.hold.map(|h| crate::ui::words::hold(h).to_owned());
        v.phase = match s.phase {
            Phase::Grounded => FlightPhase::Grounded,
            Phase::TakingOff => FlightPhase::TakingOff,
            Phase::Flying => FlightPhase::Flying,
            Phase::Landing => FlightPhase::Landing,
        };
        v.airborne = s.phase != Phase::Grounded;
        v.rc = s.rc.values();
        v.forward_speed = s.forward.unsigned_abs();
        v.manual_speed = s.manual_speed.unsigned_abs();
        v.prediction = s
            .prediction
            .map(|(y, degrees, at_us, confidence)| Prediction {
                y,
                degrees,
                age_ms: ms(now.saturating_duration_since(inp.t0 + Duration::from_micros(at_us))),
                confidence,
            });
        v.video.latency_p50_ms = s.latency_p50_ms;
        v.emergency_armed = s.emergency_armed;
        v.show_help = show_help;
        v.log = log
            .into_iter()
            .map(|(level, text)| LogLine { level, text })
            .collect();
    }
    v
}
