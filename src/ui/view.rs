//! The view-model: plain data describing one screen of the UI.
//!
//! Nothing here knows about the drone, the network or the clock. The app
//! builds a [`View`] from its own state (converting units and ages itself)
//! and hands it to [`crate::ui::render::render`].

/// Default horizontal field of view of the picture, in degrees.
///
/// The Tello camera has roughly 82.6° diagonal; about 70° of it is
/// horizontal. The app should set [`View::view_fov_deg`] to the real value
/// for the picture it passes.
pub const DEFAULT_VIEW_FOV_DEG: f32 = crate::tello::CAMERA_HFOV_DEG as f32;

/// How many log lines the app should keep in [`View::log`]; the renderer
/// shows as many of the newest as fit.
pub const MAX_LOG_LINES: usize = 100;

/// Who is flying.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Mode {
    /// The operator's keys drive the sticks.
    #[default]
    Manual,
    /// The CNN yaw controller drives yaw (and forward speed).
    Auto,
    /// Auto is engaged but paused; sticks are zero. See [`View::hold_reason`].
    Hold,
    /// A landing has been commanded.
    Landing,
    /// Motors were cut.
    Emergency,
}

impl Mode {
    /// Upper-case name shown in the status bar.
    pub fn label(self) -> &'static str {
        match self {
            Mode::Manual => "MANUAL",
            Mode::Auto => "AUTO",
            Mode::Hold => "HOLD",
            Mode::Landing => "LANDING",
            Mode::Emergency => "EMERGENCY",
        }
    }
}

/// Flight phase as the session sees it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FlightPhase {
    /// On the ground, motors off.
    #[default]
    Grounded,
    /// `takeoff` sent, not yet confirmed.
    TakingOff,
    /// In the air.
    Flying,
    /// `land` sent, not yet down.
    Landing,
}

impl FlightPhase {
    /// Short upper-case text for the status bar.
    pub fn label(self) -> &'static str {
        match self {
            FlightPhase::Grounded => "GROUNDED",
            FlightPhase::TakingOff => "TAKING OFF",
            FlightPhase::Flying => "FLYING",
            FlightPhase::Landing => "LANDING",
        }
    }
}

/// Health of the UDP link to the drone.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinkView {
    /// A state datagram arrived recently and the SDK session is up.
    pub connected: bool,
    /// Age of the newest state datagram, if any arrived.
    pub state_age_ms: Option<u32>,
    /// Alarm text when the link is lost or degraded (e.g. "no state for 1.2 s").
    pub alarm: Option<String>,
    /// SDK commands sent.
    pub commands_sent: u64,
    /// Commands that got no reply in time.
    pub timeouts: u64,
    /// Replies that arrived after their command had timed out.
    pub late_replies: u64,
    /// Datagrams from an unexpected source address.
    pub foreign_datagrams: u64,
}

/// Telemetry from the state stream; `None` means "not known yet".
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Telemetry {
    /// Battery, percent.
    pub battery_pct: Option<u8>,
    /// Height above take-off point, cm.
    pub height_cm: Option<i32>,
    /// Time-of-flight (downward distance) sensor, cm.
    pub tof_cm: Option<i32>,
    /// Lowest board temperature, °C.
    pub temp_low_c: Option<i32>,
    /// Highest board temperature, °C.
    pub temp_high_c: Option<i32>,
    /// Motor-on time, seconds.
    pub flight_time_s: Option<u32>,
    /// Yaw attitude, degrees.
    pub yaw_deg: Option<i32>,
    /// Speeds x, y, z as reported (dm/s on the Tello).
    pub speed_x: Option<i32>,
    /// See [`Telemetry::speed_x`].
    pub speed_y: Option<i32>,
    /// See [`Telemetry::speed_x`].
    pub speed_z: Option<i32>,
    /// Wi-Fi signal-to-noise ratio, if it was queried.
    pub wifi_snr: Option<i32>,
}

/// Video pipeline statistics.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VideoStats {
    /// Decoded frames per second.
    pub fps: f32,
    /// Decode time of one frame, ms.
    pub decode_ms: f32,
    /// End-to-end latency (p50 of recent frames), ms.
    pub latency_p50_ms: Option<f32>,
    /// Frames dropped (not decoded or not consumed in time).
    pub drops: u64,
    /// Age of the newest decoded frame, ms; `None` if none yet.
    pub frame_age_ms: Option<u32>,
    /// Frames decoded in total.
    pub frames_decoded: u64,
    /// Decoder errors in total.
    pub decode_errors: u64,
    /// Damaged (concealed) pictures shown and used anyway.
    pub damaged: u64,
    /// Video datagrams the kernel dropped at our socket (full receive buffer).
    pub socket_drops: u64,
}

/// A small RGB picture (e.g. 160x120), row-major, 3 bytes per pixel.
///
/// A short `rgb` buffer is not an error: missing pixels render black.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Picture {
    /// Width in pixels.
    pub width: u16,
    /// Height in pixels.
    pub height: u16,
    /// `width * height * 3` bytes, row-major RGB.
    pub rgb: Vec<u8>,
}

impl Picture {
    /// The pixel at (`x`, `y`), or `None` outside the picture or the buffer.
    pub fn pixel(&self, x: u16, y: u16) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (usize::from(y) * usize::from(self.width) + usize::from(x)) * 3;
        match self.rgb.get(i..i + 3) {
            Some([r, g, b]) => Some([*r, *g, *b]),
            _ => None,
        }
    }
}

/// The CNN's latest prediction.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Prediction {
    /// Raw network output.
    pub y: f32,
    /// Way-out direction in degrees, 30..150; 90 is straight ahead,
    /// below 90 is to the right, above 90 to the left.
    pub degrees: f32,
    /// Age of the frame the prediction was made on, ms.
    pub age_ms: u32,
    /// The probability mass behind the heading (softmax heads); none for regression.
    pub confidence: Option<f32>,
}

/// Severity of a log line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum LogLevel {
    /// Something failed.
    Error,
    /// Something is off.
    Warn,
    /// Normal event.
    #[default]
    Info,
    /// Detail.
    Debug,
}

impl LogLevel {
    /// Fixed-width tag for the log pane.
    pub fn tag(self) -> &'static str {
        match self {
            LogLevel::Error => "ERR ",
            LogLevel::Warn => "WARN",
            LogLevel::Info => "INFO",
            LogLevel::Debug => "DBG ",
        }
    }
}

/// One line of the log pane.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LogLine {
    /// Severity.
    pub level: LogLevel,
    /// Message text (one line; newlines are shown as spaces).
    pub text: String,
}

impl LogLine {
    /// Convenience constructor.
    pub fn new(level: LogLevel, text: impl Into<String>) -> Self {
        Self {
            level,
            text: text.into(),
        }
    }
}

/// Everything one frame of the UI shows.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    /// Who is flying.
    pub mode: Mode,
    /// Why the mode is [`Mode::Hold`] (e.g. "stale prediction", "no video", "link lost").
    pub hold_reason: Option<String>,
    /// Flight phase.
    pub phase: FlightPhase,
    /// The drone is (believed to be) in the air.
    pub airborne: bool,
    /// Link health.
    pub link: LinkView,
    /// Telemetry.
    pub telemetry: Telemetry,
    /// Video statistics.
    pub video: VideoStats,
    /// The newest camera picture, already downscaled.
    pub picture: Option<Picture>,
    /// Horizontal field of view of [`View::picture`], degrees; sets where the
    /// predicted heading is drawn. Non-positive or non-finite values fall back
    /// to [`DEFAULT_VIEW_FOV_DEG`].
    pub view_fov_deg: f32,
    /// The latest prediction.
    pub prediction: Option<Prediction>,
    /// Commanded rc sticks `[a, b, c, d]`: a left/right, b forward/back,
    /// c up/down, d yaw (negative = yaw left), each -100..=100.
    pub rc: [i8; 4],
    /// Forward speed used in Auto, percent of stick.
    pub forward_speed: u8,
    /// Stick deflection used for manual keys, percent.
    pub manual_speed: u8,
    /// Path of the recording in progress.
    pub recording: Option<String>,
    /// Recent log lines, oldest first.
    pub log: Vec<LogLine>,
    /// The emergency key was pressed once; a second press cuts the motors.
    pub emergency_armed: bool,
    /// The model was trained; `false` shows a warning banner.
    pub model_trained: bool,
    /// Show the key-help overlay.
    pub show_help: bool,
}

impl Default for View {
    fn default() -> Self {
        Self {
            mode: Mode::default(),
            hold_reason: None,
            phase: FlightPhase::default(),
            airborne: false,
            link: LinkView::default(),
            telemetry: Telemetry::default(),
            video: VideoStats::default(),
            picture: None,
            view_fov_deg: DEFAULT_VIEW_FOV_DEG,
            prediction: None,
            rc: [0; 4],
            forward_speed: 0,
            manual_speed: 0,
            recording: None,
            log: Vec::new(),
            emergency_armed: false,
            model_trained: false,
            show_help: false,
        }
    }
}

impl View {
    /// The field of view to use: [`View::view_fov_deg`] if it is sane, else the default.
    pub fn effective_fov_deg(&self) -> f32 {
        if self.view_fov_deg.is_finite() && self.view_fov_deg > 1.0 {
            self.view_fov_deg.min(360.0)
        } else {
            DEFAULT_VIEW_FOV_DEG
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_bounds() {
        let p = Picture {
            width: 2,
            height: 1,
            rgb: vec![1, 2, 3, 4, 5],
        };
        assert_eq!(p.pixel(0, 0), Some([1, 2, 3]));
        assert_eq!(p.pixel(1, 0), None, "short buffer");
        assert_eq!(p.pixel(2, 0), None);
        assert_eq!(p.pixel(0, 1), None);
    }

    #[test]
    fn fov_fallback() {
        let mut v = View::default();
        assert_eq!(v.effective_fov_deg(), DEFAULT_VIEW_FOV_DEG);
        v.view_fov_deg = f32::NAN;
        assert_eq!(v.effective_fov_deg(), DEFAULT_VIEW_FOV_DEG);
        v.view_fov_deg = 90.0;
        assert_eq!(v.effective_fov_deg(), 90.0);
    }
}
