//! Fault injection for the simulator (pure): what `tello-yaw sim --faults SPEC` makes go wrong.
//!
//! A spec is a comma-separated list of `key=value` items (or bare flags); percentages are
//! `20%` or `0.2`, durations `3s`, `250ms`, windows `AT+DURATION` measured from the drone's
//! first `takeoff` (faults are about flying; the loss rates apply from the start), and a window
//! key may be repeated:
//!
//! | key | effect |
//! |---|---|
//! | `loss=P` | shorthand: `cmd-loss`, `reply-loss`, `state-loss` and `video-loss` all `P` |
//! | `cmd-loss=P` | datagrams to the command port are dropped before the drone sees them |
//! | `reply-loss=P` | replies are dropped |
//! | `reply-delay=D` | every reply leaves `D` late |
//! | `reply-dup=P` | a reply is sent twice |
//! | `reply-late=P` | a reply leaves `late-by` late (default 8 s: after the client's timeout) |
//! | `late-by=D` | see `reply-late` |
//! | `error-reply=P` | a command that is answered is refused instead, with one of `error Not joystick`, `error No valid imu`, `error Motor stop` (never `command`, `rc`, `emergency`) |
//! | `emergency-silent` | `emergency` is never answered (motors still stop) |
//! | `state-loss=P` | state lines are dropped |
//! | `state-blackout=AT+D` | no state line during the window |
//! | `video-loss=P` | video datagrams are dropped |
//! | `bit-flip=P` | per video datagram, one random bit is flipped |
//! | `truncate=P` | per access unit, its second half of datagrams is not sent |
//! | `video-stall=AT+D` | no video datagram during the window |
//! | `reboot=AT+D` | the drone reboots: silent on every port for `D`, then a fresh drone on the ground, out of SDK mode |
//! | `battery-collapse=AT:PCT` | at `AT` the battery reads `PCT` % |
//! | `foreign=HZ` | datagrams from a foreign address arrive at the client's command, state and video ports `HZ` times a second each (fake replies, a state line claiming 1 % battery, junk H.264) |
//! | `seed=N` | seed of the fault dice (default: the simulator's seed) |

use std::fmt;
use std::time::Duration;

use rand::Rng;

/// A time window after SDK mode was first entered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Start, from the first `takeoff`.
    pub at: Duration,
    /// Length.
    pub len: Duration,
}

impl Window {
    /// Whether `t` (time since the first `takeoff`) is inside.
    pub fn contains(&self, t: Duration) -> bool {
        t >= self.at && t < self.at + self.len
    }

    /// End of the window.
    pub fn end(&self) -> Duration {
        self.at + self.len
    }
}

/// Everything the simulator can be told to get wrong. `Default` is a healthy drone.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaultSpec {
    /// Probability that a datagram to the command port is lost.
    pub cmd_loss: f64,
    /// Probability that a reply is lost.
    pub reply_loss: f64,
    /// Delay added to every reply.
    pub reply_delay: Duration,
    /// Probability that a reply is duplicated.
    pub reply_dup: f64,
    /// Probability that a reply is sent `late_by` late.
    pub reply_late: f64,
    /// How late a late reply is.
    pub late_by: Option<Duration>,
    /// Probability that an answered command is refused with an `error ...` reply.
    pub error_reply: f64,
    /// `emergency` never gets a reply.
    pub emergency_silent: bool,
    /// Probability that a state line is lost.
    pub state_loss: f64,
    /// No state lines in these windows.
    pub state_blackouts: Vec<Window>,
    /// Probability that a video datagram is lost.
    pub video_loss: f64,
    /// Probability that a video datagram gets one bit flipped.
    pub bit_flip: f64,
    /// Probability that an access unit loses its second half.
    pub truncate: f64,
    /// No video in these windows.
    pub video_stalls: Vec<Window>,
    /// Reboots: silent for the window, then a fresh drone.
    pub reboots: Vec<Window>,
    /// At this time the battery collapses to this %.
    pub battery_collapse: Option<(Duration, f32)>,
    /// Rate of foreign datagrams per port, per second.
    pub foreign_hz: f64,
    /// Seed for the fault dice.
    pub seed: Option<u64>,
}

/// The error replies the real drone is known to give.
pub const ERROR_REPLIES: [&str; 3] = [
    "error Not joystick",
    "error No valid imu",
    "error Motor stop",
];

/// Default lateness of a late reply: past the client's 3 s default timeout and its drain window.
pub const DEFAULT_LATE_BY: Duration = Duration::from_secs(8);

fn parse_prob(key: &str, v: &str) -> Result<f64, String> {
    let (num, scale) = match v.strip_suffix('%') {
        Some(n) => (n, 100.0),
        None => (v, 1.0),
    };
    let p: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{key}: {v:?} is not a probability (use 20% or 0.2)"))?;
    let p = p / scale;
    if !(0.0..=1.0).contains(&p) {
        return Err(format!("{key}: {v} is outside 0..100 %"));
    }
    Ok(p)
}

/// Parses `3s`, `250ms`, `1.5s` or a bare number of seconds.
pub fn parse_duration(key: &str, v: &str) -> Result<Duration, String> {
    let v = v.trim();
    let (num, scale) = if let Some(n) = v.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = v.strip_suffix("ns") {
        (n, 1e-9)
    } else if let Some(n) = v.strip_suffix('s') {
        (n, 1.0)
    } else if let Some(n) = v.strip_suffix("min") {
        (n, 60.0)
    } else {
        (v, 1.0)
    };
    let s: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{key}: {v:?} is not a duration (use 3s or 250ms)"))?;
    let s = s * scale;
    if !s.is_finite() || !(0.0..=86_400.0).contains(&s) {
        return Err(format!("{key}: {v} is outside 0 s..24 h"));
    }
    // Whole nanoseconds, so that the printed form parses back to the same value.
    Ok(Duration::from_nanos((s * 1e9).round() as u64))
}

fn parse_window(key: &str, v: &str) -> Result<Window, String> {
    let (at, len) = v
        .split_once('+')
        .ok_or_else(|| format!("{key}: {v:?} is not a window (use AT+DURATION, e.g. 10s+3s)"))?;
    Ok(Window {
        at: parse_duration(key, at)?,
        len: parse_duration(key, len)?,
    })
}

fn fmt_dur(d: Duration) -> String {
    let ns = d.as_nanos();
    if ns.is_multiple_of(1_000_000_000) {
        format!("{}s", ns / 1_000_000_000)
    } else if ns.is_multiple_of(1_000_000) {
        format!("{}ms", ns / 1_000_000)
    } else {
        format!("{ns}ns")
    }
}

impl FaultSpec {
    /// Parses a spec (module docs). The empty string is a healthy drone.
    pub fn parse(spec: &str) -> Result<FaultSpec, String> {
        let mut f = FaultSpec::default();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (key, v) = match item.split_once('=') {
                Some((k, v)) => (k.trim(), v.trim()),
                None => (item, ""),
            };
            match key {
                "loss" => {
                    let p = parse_prob(key, v)?;
                    f.cmd_loss = p;
                    f.reply_loss = p;
                    f.state_loss = p;
                    f.video_loss = p;
                }
                "cmd-loss" => f.cmd_loss = parse_prob(key, v)?,
                "reply-loss" => f.reply_loss = parse_prob(key, v)?,
                "reply-delay" => f.reply_delay = parse_duration(key, v)?,
                "reply-dup" => f.reply_dup = parse_prob(key, v)?,
                "reply-late" => f.reply_late = parse_prob(key, v)?,
                "late-by" => f.late_by = Some(parse_duration(key, v)?),
                "error-reply" => f.error_reply = parse_prob(key, v)?,
                "emergency-silent" => {
                    if !v.is_empty() {
                        return Err("emergency-silent takes no value".into());
                    }
                    f.emergency_silent = true;
                }
                "state-loss" => f.state_loss = parse_prob(key, v)?,
                "state-blackout" => f.state_blackouts.push(parse_window(key, v)?),
                "video-loss" => f.video_loss = parse_prob(key, v)?,
                "bit-flip" => f.bit_flip = parse_prob(key, v)?,
                "truncate" => f.truncate = parse_prob(key, v)?,
                "video-stall" => f.video_stalls.push(parse_window(key, v)?),
                "reboot" => f.reboots.push(parse_window(key, v)?),
                "battery-collapse" => {
                    let (at, pct) = v.split_once(':').ok_or_else(|| {
                        format!("battery-collapse: {v:?} is not AT:PERCENT (e.g. 30s:5)")
                    })?;
                    let pct: f32 = pct
                        .trim()
                        .trim_end_matches('%')
                        .parse()
                        .map_err(|_| format!("battery-collapse: {pct:?} is not a percentage"))?;
                    if !(0.0..=100.0).contains(&pct) {
                        return Err(format!("battery-collapse: {pct} is outside 0..100"));
                    }
                    f.battery_collapse = Some((parse_duration(key, at)?, pct));
                }
                "foreign" => {
                    let hz: f64 = v
                        .trim_end_matches("hz")
                        .trim_end_matches("Hz")
                        .parse()
                        .map_err(|_| format!("foreign: {v:?} is not a rate (e.g. 5hz)"))?;
                    if !(0.0..=1000.0).contains(&hz) {
                        return Err(format!("foreign: {hz} is outside 0..1000 Hz"));
                    }
                    f.foreign_hz = hz;
                }
                "seed" => {
                    f.seed = Some(
                        v.parse()
                            .map_err(|_| format!("seed: {v:?} is not an integer"))?,
                    )
                }
                other => {
                    return Err(format!(
                        "unknown fault {other:?} (known: loss, cmd-loss, reply-loss, reply-delay, \
                         reply-dup, reply-late, late-by, error-reply, emergency-silent, state-loss, \
                         state-blackout, video-loss, bit-flip, truncate, video-stall, reboot, \
                         battery-collapse, foreign, seed)"
                    ))
                }
            }
        }
        Ok(f)
    }

    /// Whether anything is injected at all.
    pub fn is_healthy(&self) -> bool {
        *self == FaultSpec::default()
    }

    /// Lateness of a late reply.
    pub fn late_by(&self) -> Duration {
        self.late_by.unwrap_or(DEFAULT_LATE_BY)
    }

    /// Whether the drone is rebooting (silent) at `t` since the first `takeoff`.
    pub fn rebooting(&self, t: Option<Duration>) -> bool {
        t.is_some_and(|t| self.reboots.iter().any(|w| w.contains(t)))
    }

    /// Whether state lines are blacked out at `t`.
    pub fn state_blacked_out(&self, t: Option<Duration>) -> bool {
        t.is_some_and(|t| self.state_blackouts.iter().any(|w| w.contains(t)))
    }

    /// Whether video is stalled at `t`.
    pub fn video_stalled(&self, t: Option<Duration>) -> bool {
        t.is_some_and(|t| self.video_stalls.iter().any(|w| w.contains(t)))
    }

    /// Whether any video fault is configured.
    pub fn has_video_faults(&self) -> bool {
        self.video_loss > 0.0
            || self.bit_flip > 0.0
            || self.truncate > 0.0
            || !self.video_stalls.is_empty()
            || !self.reboots.is_empty()
    }

    /// Applies the video faults to one access unit's datagrams; `t` is the time since the first
    /// `takeoff`. Returns what is sent and counts what was done in `counts`.
    pub fn apply_video<R: Rng>(
        &self,
        rng: &mut R,
        t: Option<Duration>,
        mut datagrams: Vec<Vec<u8>>,
        counts: &mut VideoFaultCounts,
    ) -> Vec<Vec<u8>> {
        if self.video_stalled(t) || self.rebooting(t) {
            counts.stalled += datagrams.len() as u64;
            return Vec::new();
        }
        if self.truncate > 0.0 && datagrams.len() > 1 && rng.gen_bool(self.truncate) {
            let keep = datagrams.len() / 2;
            counts.truncated += (datagrams.len() - keep) as u64;
            datagrams.truncate(keep);
        }
        let mut out = Vec::with_capacity(datagrams.len());
        for mut d in datagrams {
            if self.video_loss > 0.0 && rng.gen_bool(self.video_loss) {
                counts.lost += 1;
                continue;
            }
            if self.bit_flip > 0.0 && !d.is_empty() && rng.gen_bool(self.bit_flip) {
                let i = rng.gen_range(0..d.len());
                let bit = rng.gen_range(0..8u32);
                if let Some(b) = d.get_mut(i) {
                    *b ^= 1 << bit;
                }
                counts.flipped += 1;
            }
            out.push(d);
        }
        out
    }
}

/// What the video faults did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct VideoFaultCounts {
    /// Datagrams dropped by `video-loss`.
    pub lost: u64,
    /// Datagrams with a bit flipped.
    pub flipped: u64,
    /// Datagrams cut by `truncate`.
    pub truncated: u64,
    /// Datagrams not sent during a stall or reboot.
    pub stalled: u64,
}

impl fmt::Display for FaultSpec {
    /// The canonical spec text (parses back to the same value).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut items: Vec<String> = Vec::new();
        let mut p = |k: &str, v: f64| {
            if v > 0.0 {
                // As a fraction: f64's shortest form parses back exactly.
                items.push(format!("{k}={v}"));
            }
        };
        p("cmd-loss", self.cmd_loss);
        p("reply-loss", self.reply_loss);
        p("reply-dup", self.reply_dup);
        p("reply-late", self.reply_late);
        p("error-reply", self.error_reply);
        p("state-loss", self.state_loss);
        p("video-loss", self.video_loss);
        p("bit-flip", self.bit_flip);
        p("truncate", self.truncate);
        if !self.reply_delay.is_zero() {
            items.push(format!("reply-delay={}", fmt_dur(self.reply_delay)));
        }
        if let Some(l) = self.late_by {
            items.push(format!("late-by={}", fmt_dur(l)));
        }
        if self.emergency_silent {
            items.push("emergency-silent".into());
        }
        for (k, ws) in [
            ("state-blackout", &self.state_blackouts),
            ("video-stall", &self.video_stalls),
            ("reboot", &self.reboots),
        ] {
            for w in ws {
                items.push(format!("{k}={}+{}", fmt_dur(w.at), fmt_dur(w.len)));
            }
        }
        if let Some((at, pct)) = self.battery_collapse {
            items.push(format!("battery-collapse={}:{pct}", fmt_dur(at)));
        }
        if self.foreign_hz > 0.0 {
            items.push(format!("foreign={}hz", self.foreign_hz));
        }
        if let Some(s) = self.seed {
            items.push(format!("seed={s}"));
        }
        write!(f, "{}", items.join(","))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn parses_the_documented_spec() {
        let f = FaultSpec::parse(
            "loss=20%,reply-delay=250ms,state-blackout=10s+3s,video-stall=20s+2s,\
             reboot=40s+5s,battery-collapse=30s:5,foreign=5hz,emergency-silent,error-reply=0.1",
        )
        .unwrap();
        assert_eq!(f.cmd_loss, 0.2);
        assert_eq!(f.video_loss, 0.2);
        assert_eq!(f.reply_delay, Duration::from_millis(250));
        assert_eq!(
            f.state_blackouts,
            vec![Window {
                at: Duration::from_secs(10),
                len: Duration::from_secs(3)
            }]
        );
        assert!(f.state_blacked_out(Some(Duration::from_millis(12_999))));
        assert!(!f.state_blacked_out(Some(Duration::from_secs(13))));
        assert!(!f.state_blacked_out(None));
        assert_eq!(f.battery_collapse, Some((Duration::from_secs(30), 5.0)));
        assert!(f.emergency_silent);
        assert_eq!(f.error_reply, 0.1);
        assert!(FaultSpec::parse("").unwrap().is_healthy());
    }

    #[test]
    fn bad_specs_are_clear_errors() {
        for (spec, needle) in [
            ("loss=120%", "outside"),
            ("loss=lots", "not a probability"),
            ("state-blackout=10s", "AT+DURATION"),
            ("reboot=-1s+2s", "outside"),
            ("warp=9", "unknown fault"),
            ("battery-collapse=10s", "AT:PERCENT"),
            ("foreign=NaN", "outside"),
        ] {
            let e = FaultSpec::parse(spec).unwrap_err();
            assert!(e.contains(needle), "{spec}: {e}");
        }
    }

    #[test]
    fn video_faults_do_what_they_say() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let au: Vec<Vec<u8>> = (0..10).map(|i| vec![i as u8; 1460]).collect();
        let mut c = VideoFaultCounts::default();
        let stall = FaultSpec::parse("video-stall=1s+1s").unwrap();
        let t = Some(Duration::from_millis(1500));
        assert!(stall
            .apply_video(&mut rng, t, au.clone(), &mut c)
            .is_empty());
        assert_eq!(c.stalled, 10);
        let out = stall.apply_video(&mut rng, Some(Duration::from_secs(2)), au.clone(), &mut c);
        assert_eq!(out, au);
        let cut = FaultSpec::parse("truncate=100%").unwrap();
        assert_eq!(cut.apply_video(&mut rng, t, au.clone(), &mut c).len(), 5);
        let flip = FaultSpec::parse("bit-flip=100%").unwrap();
        let out = flip.apply_video(&mut rng, t, au.clone(), &mut c);
        for (a, b) in out.iter().zip(&au) {
            let bits: u32 = a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones()).sum();
            assert_eq!(bits, 1);
        }
        let lossy = FaultSpec::parse("video-loss=30%").unwrap();
        let mut sent = 0;
        for _ in 0..1000 {
            sent += lossy.apply_video(&mut rng, t, au.clone(), &mut c).len();
        }
        let frac = 1.0 - sent as f64 / 10_000.0;
        assert!((0.27..0.33).contains(&frac), "loss {frac}");
    }

    proptest! {
        #[test]
        fn parse_never_panics(s in ".{0,80}") {
            let _ = FaultSpec::parse(&s);
        }

        #[test]
        fn display_round_trips(p in 0u32..=100, ms in 0u64..20_000, at in 0u64..600, hz in 0u32..50) {
            let spec = format!(
                "reply-loss={p}%,state-blackout={at}s+{ms}ms,reply-delay={ms}ms,foreign={hz}hz,seed=3"
            );
            let f = FaultSpec::parse(&spec).unwrap();
            let again = FaultSpec::parse(&f.to_string()).unwrap();
            prop_assert_eq!(f, again);
        }
    }
}
