//! The state line the drone sends to port 8890 at 10 Hz.
//!
//! Standard: `pitch:%d;roll:%d;yaw:%d;vgx:%d;vgy:%d;vgz:%d;templ:%d;temph:%d;tof:%d;h:%d;bat:%d;
//! baro:%.2f;time:%d;agx:%.2f;agy:%.2f;agz:%.2f;\r\n`; EDU adds `mid:%d;x:%d;y:%d;z:%d;mpry:%d,%d,%d;`
//! in front. The parser reads generic `key:value;` pairs: unknown keys are kept aside, missing fields
//! stay `None`, a malformed, non-finite or absurd value is counted and dropped, and no input can
//! make it panic.

use serde::Serialize;

/// One parsed state line. Every field is optional: firmwares differ and datagrams get cut.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct State {
    /// Mission pad id (-1 none, -2 detection off on SDK 3.0).
    pub mid: Option<i32>,
    /// Position relative to the pad, cm.
    pub x: Option<i32>,
    /// Position relative to the pad, cm.
    pub y: Option<i32>,
    /// Position relative to the pad, cm.
    pub z: Option<i32>,
    /// Pad pitch, roll, yaw.
    pub mpry: Option<[i32; 3]>,
    /// Attitude, degrees.
    pub pitch: Option<i32>,
    /// Attitude, degrees.
    pub roll: Option<i32>,
    /// Attitude, degrees (-180..180).
    pub yaw: Option<i32>,
    /// Speed x (dm/s on SDK 3.0).
    pub vgx: Option<i32>,
    /// Speed y.
    pub vgy: Option<i32>,
    /// Speed z.
    pub vgz: Option<i32>,
    /// Lowest board temperature, °C.
    pub templ: Option<i32>,
    /// Highest board temperature, °C.
    pub temph: Option<i32>,
    /// Downward time-of-flight distance, cm.
    pub tof: Option<i32>,
    /// Height above the take-off point, cm.
    pub h: Option<i32>,
    /// Battery, %.
    pub bat: Option<i32>,
    /// Barometer (cm on SDK 2.0, m on SDK 3.0).
    pub baro: Option<f32>,
    /// Motor-on time, s.
    pub time: Option<i32>,
    /// Acceleration x (about mg).
    pub agx: Option<f32>,
    /// Acceleration y.
    pub agy: Option<f32>,
    /// Acceleration z (about -1000 at rest).
    pub agz: Option<f32>,
    /// Keys this parser does not know, with their raw values.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub extra: Vec<(String, String)>,
    /// Fields whose value could not be read (malformed, NaN, out of range).
    #[serde(skip_serializing_if = "is_zero")]
    pub bad_fields: u32,
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

/// Values larger than this are not physical; they are treated as malformed.
const LIMIT: i64 = 1_000_000;

fn int(v: &str) -> Option<i32> {
    let n: i64 = v.trim().parse().ok()?;
    (n.abs() <= LIMIT).then_some(n as i32)
}

fn float(v: &str) -> Option<f32> {
    let f: f64 = v.trim().parse().ok()?;
    (f.is_finite() && f.abs() <= LIMIT as f64).then_some(f as f32)
}

fn triple(v: &str) -> Option<[i32; 3]> {
    let mut it = v.split(',').map(int);
    let t = [it.next()??, it.next()??, it.next()??];
    it.next().is_none().then_some(t)
}

impl State {
    /// Parses a state datagram. Returns `None` only when it holds no `key:value` pair at all
    /// (e.g. `ok`, garbage); otherwise every readable field.
    pub fn parse(bytes: &[u8]) -> Option<State> {
        let mut s = State::default();
        let mut pairs = 0usize;
        for piece in bytes.split(|&b| b == b';') {
            let Ok(piece) = std::str::from_utf8(piece) else {
                s.bad_fields += 1;
                continue;
            };
            let piece = piece.trim_matches(|c: char| c.is_ascii_whitespace() || c == '\0');
            if piece.is_empty() {
                continue;
            }
            let Some((key, value)) = piece.split_once(':') else {
                s.bad_fields += 1;
                continue;
            };
            pairs += 1;
            let key = key.trim();
            let ok = match key {
                "mid" => int(value).map(|v| s.mid = Some(v)),
                "x" => int(value).map(|v| s.x = Some(v)),
                "y" => int(value).map(|v| s.y = Some(v)),
                "z" => int(value).map(|v| s.z = Some(v)),
                "mpry" => triple(value).map(|v| s.mpry = Some(v)),
                "pitch" => int(value).map(|v| s.pitch = Some(v)),
                "roll" => int(value).map(|v| s.roll = Some(v)),
                "yaw" => int(value).map(|v| s.yaw = Some(v)),
                "vgx" => int(value).map(|v| s.vgx = Some(v)),
                "vgy" => int(value).map(|v| s.vgy = Some(v)),
                "vgz" => int(value).map(|v| s.vgz = Some(v)),
                "templ" => int(value).map(|v| s.templ = Some(v)),
                "temph" => int(value).map(|v| s.temph = Some(v)),
                "tof" => int(value).map(|v| s.tof = Some(v)),
                "h" => int(value).map(|v| s.h = Some(v)),
                "bat" => int(value).map(|v| s.bat = Some(v)),
                "baro" => float(value).map(|v| s.baro = Some(v)),
                "time" => int(value).map(|v| s.time = Some(v)),
                "agx" => float(value).map(|v| s.agx = Some(v)),
                "agy" => float(value).map(|v| s.agy = Some(v)),
                "agz" => float(value).map(|v| s.agz = Some(v)),
                _ => {
                    if s.extra.len() < 32 {
                        s.extra.push((
                            key.chars().take(32).collect(),
                            value.chars().take(64).collect(),
                        ));
                    }
                    Some(())
                }
            };
            if ok.is_none() {
                s.bad_fields += 1;
            }
        }
        (pairs > 0).then_some(s)
    }

    /// Formats a state line exactly as the drone does (`edu` adds the mission-pad prefix).
    pub fn encode(&self, edu: bool) -> String {
        let i = |v: Option<i32>| v.unwrap_or(0);
        let f = |v: Option<f32>| v.unwrap_or(0.0);
        let mut out = String::with_capacity(192);
        if edu {
            let m = self.mpry.unwrap_or([-1, -1, -1]);
            out.push_str(&format!(
                "mid:{};x:{};y:{};z:{};mpry:{},{},{};",
                self.mid.unwrap_or(-1),
                self.x.unwrap_or(-100),
                self.y.unwrap_or(-100),
                self.z.unwrap_or(-100),
                m[0],
                m[1],
                m[2]
            ));
        }
        out.push_str(&format!(
            "pitch:{};roll:{};yaw:{};vgx:{};vgy:{};vgz:{};templ:{};temph:{};tof:{};h:{};bat:{};baro:{:.2};time:{};agx:{:.2};agy:{:.2};agz:{:.2};\r\n",
            i(self.pitch),
            i(self.roll),
            i(self.yaw),
            i(self.vgx),
            i(self.vgy),
            i(self.vgz),
            i(self.templ),
            i(self.temph),
            i(self.tof),
            i(self.h),
            i(self.bat),
            f(self.baro),
            i(self.time),
            f(self.agx),
            f(self.agy),
            f(self.agz)
        ));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const STANDARD: &[u8] = b"pitch:0;roll:0;yaw:29;vgx:0;vgy:0;vgz:0;templ:62;temph:65;tof:72;h:-10;bat:67;baro:235.23;time:38;agx:-22.00;agy:-15.00;agz:-1059.00;\r\n";
    const EDU: &[u8] = b"mid:-1;x:-100;y:-100;z:-100;mpry:-1,-1,-1;pitch:0;roll:0;yaw:-3;vgx:0;vgy:0;vgz:1;templ:58;temph:60;tof:71;h:50;bat:82;baro:-57.14;time:14;agx:17.00;agy:-4.00;agz:-956.00;";

    #[test]
    fn standard_line() {
        let s = State::parse(STANDARD).unwrap();
        assert_eq!(s.yaw, Some(29));
        assert_eq!(s.h, Some(-10));
        assert_eq!(s.bat, Some(67));
        assert_eq!(s.baro, Some(235.23));
        assert_eq!(s.agz, Some(-1059.0));
        assert_eq!(s.mid, None);
        assert_eq!(s.bad_fields, 0);
        assert!(s.extra.is_empty());
    }

    #[test]
    fn edu_line_with_mpry_and_negative_floats() {
        assert!(
            EDU.len() > 150,
            "the EDU line is longer than the 150-byte buffers some clients use"
        );
        let s = State::parse(EDU).unwrap();
        assert_eq!(s.mid, Some(-1));
        assert_eq!(s.x, Some(-100));
        assert_eq!(s.mpry, Some([-1, -1, -1]));
        assert_eq!(s.yaw, Some(-3));
        assert_eq!(s.baro, Some(-57.14));
        assert_eq!(s.bad_fields, 0);
    }

    #[test]
    fn tolerant_of_unknown_missing_and_bad() {
        let s = State::parse(b"yaw:10;newkey:7;bat:nan;h:99999999999;vgx:abc;tof:30").unwrap();
        assert_eq!(s.yaw, Some(10));
        assert_eq!(s.tof, Some(30));
        assert_eq!(s.bat, None);
        assert_eq!(s.h, None);
        assert_eq!(s.bad_fields, 3);
        assert_eq!(s.extra, vec![("newkey".to_string(), "7".to_string())]);
        let nan = State::parse(b"baro:NaN;agx:inf;").unwrap();
        assert_eq!((nan.baro, nan.agx, nan.bad_fields), (None, None, 2));
        assert_eq!(State::parse(b"ok"), None);
        assert_eq!(State::parse(b""), None);
    }

    #[test]
    fn encode_parses_back() {
        for edu in [false, true] {
            let s = State::parse(if edu { EDU } else { STANDARD }).unwrap();
            let line = s.encode(edu);
            assert!(line.ends_with(";\r\n"));
            assert_eq!(State::parse(line.as_bytes()).unwrap(), s);
        }
        assert_eq!(
            State::parse(STANDARD).unwrap().encode(false).as_bytes(),
            STANDARD
        );
    }

    proptest! {
        #[test]
        fn never_panics_on_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = State::parse(&bytes);
        }

        #[test]
        fn never_panics_on_near_valid(s in "([a-z]{1,6}:[-0-9.,naif]{0,12};){0,30}") {
            let _ = State::parse(s.as_bytes());
        }
    }
}
