//! Every Tello SDK 2.0 / EDU SDK 3.0 command as a typed value.
//!
//! Values are range-checked when they are built ([`Stick::new`], [`Distance::new`], ...), so an
//! out-of-range `rc` or move cannot exist. [`Command::encode`] produces the exact ASCII the drone
//! expects; [`Command::parse`] reads it back (the simulator uses it), and
//! `Command::parse(&c.encode()) == Ok(c)` holds for every command (property-tested).

use std::fmt;

/// Why a command or one of its values was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    /// A numeric value outside the SDK's range.
    #[error("{what} = {value} is out of range {min}..={max}")]
    OutOfRange {
        /// Which value.
        what: &'static str,
        /// The value given.
        value: i64,
        /// Lowest allowed.
        min: i64,
        /// Highest allowed.
        max: i64,
    },
    /// `go`/`curve`/`jump` coordinates may not all lie within -20..=20.
    #[error("x, y and z may not all be within -20..=20 cm")]
    TooClose,
    /// Not a command this SDK knows.
    #[error("unknown command {0:?}")]
    Unknown(String),
    /// Wrong number or form of arguments.
    #[error("bad arguments for {cmd}: {why}")]
    BadArgs {
        /// The command word.
        cmd: String,
        /// What is wrong.
        why: String,
    },
    /// An SSID or password that cannot travel in a space-separated command.
    #[error("{0} must be 1..=64 printable ASCII characters without spaces")]
    BadText(&'static str),
}

macro_rules! ranged {
    ($(#[$m:meta])* $name:ident, $t:ty, $min:expr, $max:expr, $what:expr) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
        pub struct $name($t);
        impl $name {
            /// Lowest allowed value.
            pub const MIN: $t = $min;
            /// Highest allowed value.
            pub const MAX: $t = $max;
            /// Builds the value, or says why it is out of range.
            pub fn new(v: i64) -> Result<Self, CommandError> {
                if (Self::MIN as i64..=Self::MAX as i64).contains(&v) {
                    Ok(Self(v as $t))
                } else {
                    Err(CommandError::OutOfRange { what: $what, value: v, min: Self::MIN as i64, max: Self::MAX as i64 })
                }
            }
            /// The value.
            pub fn get(self) -> $t {
                self.0
            }
        }
        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.fmt(f)
            }
        }
    };
}

ranged!(
    /// One `rc` channel: stick deflection -100..=100.
    Stick, i8, -100, 100, "rc channel"
);
ranged!(
    /// Distance of a straight move, 20..=500 cm.
    Distance, u16, 20, 500, "distance (cm)"
);
ranged!(
    /// Rotation angle, 1..=360 degrees (SDK 2.0/3.0).
    Angle, u16, 1, 360, "angle (deg)"
);
ranged!(
    /// A `go`/`curve`/`jump` coordinate, -500..=500 cm.
    Coord, i16, -500, 500, "coordinate (cm)"
);
ranged!(
    /// Speed of `go`/`jump`, 10..=100 cm/s (also `speed x`).
    Speed, u8, 10, 100, "speed (cm/s)"
);
ranged!(
    /// Speed of `curve`, 10..=60 cm/s.
    CurveSpeed, u8, 10, 60, "curve speed (cm/s)"
);
ranged!(
    /// A UDP port the drone may be told to use, 1025..=65535.
    Port, u16, 1025, 65535, "port"
);
ranged!(
    /// `setbitrate`: 0 = auto, 1..=5 Mbit/s.
    Bitrate, u8, 0, 5, "bitrate"
);
ranged!(
    /// The yaw of `jump`, -360..=360 degrees.
    JumpYaw, i16, -360, 360, "jump yaw (deg)"
);

impl Stick {
    /// Zero deflection.
    pub const ZERO: Stick = Stick(0);
    /// Clamps any value into range (for controllers and keyboards, which must never fail).
    pub fn saturating(v: i32) -> Stick {
        Stick(v.clamp(-100, 100) as i8)
    }
}

/// The four `rc` channels. SDK sign convention: `a` > 0 right, `b` > 0 forward, `c` > 0 up,
/// `d` > 0 clockwise (yaw right).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Rc {
    /// Left/right (roll).
    pub a: Stick,
    /// Forward/backward (pitch).
    pub b: Stick,
    /// Up/down (throttle).
    pub c: Stick,
    /// Yaw, positive = clockwise.
    pub d: Stick,
}

impl Default for Stick {
    fn default() -> Self {
        Stick::ZERO
    }
}

impl Rc {
    /// All sticks centred: the drone hovers.
    pub const HOVER: Rc = Rc {
        a: Stick::ZERO,
        b: Stick::ZERO,
        c: Stick::ZERO,
        d: Stick::ZERO,
    };
    /// Builds an `rc` from clamped values.
    pub fn saturating(a: i32, b: i32, c: i32, d: i32) -> Rc {
        Rc {
            a: Stick::saturating(a),
            b: Stick::saturating(b),
            c: Stick::saturating(c),
            d: Stick::saturating(d),
        }
    }
    /// True when every stick is centred.
    pub fn is_hover(&self) -> bool {
        *self == Rc::HOVER
    }
    /// The channels as plain numbers `[a, b, c, d]`.
    pub fn values(&self) -> [i8; 4] {
        [self.a.get(), self.b.get(), self.c.get(), self.d.get()]
    }
}

impl serde::Serialize for Rc {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.values().serialize(s)
    }
}

impl<'de> serde::Deserialize<'de> for Rc {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Rc, D::Error> {
        let v = <[i64; 4]>::deserialize(d)?;
        let st = |x: i64| Stick::new(x).map_err(serde::de::Error::custom);
        Ok(Rc {
            a: st(v[0])?,
            b: st(v[1])?,
            c: st(v[2])?,
            d: st(v[3])?,
        })
    }
}

/// A point for `go`/`curve`/`jump`: not all coordinates within -20..=20.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Point {
    x: Coord,
    y: Coord,
    z: Coord,
}

impl Point {
    /// Builds a point, refusing ones too close to the origin.
    pub fn new(x: i64, y: i64, z: i64) -> Result<Point, CommandError> {
        let p = Point {
            x: Coord::new(x)?,
            y: Coord::new(y)?,
            z: Coord::new(z)?,
        };
        if [p.x, p.y, p.z]
            .iter()
            .all(|c| (-20..=20).contains(&c.get()))
        {
            return Err(CommandError::TooClose);
        }
        Ok(p)
    }
    /// The coordinates in cm.
    pub fn xyz(&self) -> (i16, i16, i16) {
        (self.x.get(), self.y.get(), self.z.get())
    }
}

impl fmt::Display for Point {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {} {}", self.x, self.y, self.z)
    }
}

/// Flip direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlipDir {
    /// `l`
    Left,
    /// `r`
    Right,
    /// `f`
    Forward,
    /// `b`
    Back,
}

/// A mission pad: `m1`..`m8`, or SDK 3.0's `m-1` (first found) / `m-2` (nearest).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Pad(i8);

impl Pad {
    /// Builds a pad id (1..=8, -1 or -2).
    pub fn new(id: i64) -> Result<Pad, CommandError> {
        if (1..=8).contains(&id) || id == -1 || id == -2 {
            Ok(Pad(id as i8))
        } else {
            Err(CommandError::OutOfRange {
                what: "mission pad",
                value: id,
                min: -2,
                max: 8,
            })
        }
    }
    fn parse(s: &str) -> Result<Pad, CommandError> {
        let n = s
            .strip_prefix('m')
            .and_then(|n| n.parse::<i64>().ok())
            .ok_or_else(|| CommandError::BadArgs {
                cmd: "mission pad".into(),
                why: format!("{s:?} is not m1..m8, m-1 or m-2"),
            })?;
        Pad::new(n)
    }
}

impl fmt::Display for Pad {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "m{}", self.0)
    }
}

/// Mission-pad detection direction (`mdirection`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PadDirection {
    /// 0: downward camera only.
    Down,
    /// 1: forward camera only.
    Forward,
    /// 2: both.
    Both,
}

/// `setfps` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Fps {
    /// 30 fps
    High,
    /// 15 fps
    Middle,
    /// 5 fps
    Low,
}

/// `setresolution` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Resolution {
    /// 720p
    High,
    /// 480p
    Low,
}

/// SSID or password: printable ASCII without spaces, 1..=64 characters.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Word(String);

impl Word {
    /// Checks the text can travel as one token.
    pub fn new(what: &'static str, s: &str) -> Result<Word, CommandError> {
        if !s.is_empty() && s.len() <= 64 && s.bytes().all(|b| b.is_ascii_graphic()) {
            Ok(Word(s.to_owned()))
        } else {
            Err(CommandError::BadText(what))
        }
    }
    /// The text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// Read commands: the reply is a bare value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Query {
    /// `speed?`
    Speed,
    /// `battery?`
    Battery,
    /// `time?`
    Time,
    /// `wifi?` (SNR)
    Wifi,
    /// `sdk?`
    Sdk,
    /// `sn?`
    Serial,
    /// `height?`
    Height,
    /// `temp?`
    Temp,
    /// `attitude?`
    Attitude,
    /// `baro?`
    Baro,
    /// `acceleration?`
    Acceleration,
    /// `tof?`
    Tof,
    /// `hardware?` (SDK 3.0)
    Hardware,
    /// `wifiversion?` (SDK 3.0)
    WifiVersion,
    /// `ap?` (SDK 3.0)
    Ap,
    /// `ssid?` (SDK 3.0)
    Ssid,
    /// `active?`
    Active,
}

const QUERIES: &[(Query, &str)] = &[
    (Query::Speed, "speed?"),
    (Query::Battery, "battery?"),
    (Query::Time, "time?"),
    (Query::Wifi, "wifi?"),
    (Query::Sdk, "sdk?"),
    (Query::Serial, "sn?"),
    (Query::Height, "height?"),
    (Query::Temp, "temp?"),
    (Query::Attitude, "attitude?"),
    (Query::Baro, "baro?"),
    (Query::Acceleration, "acceleration?"),
    (Query::Tof, "tof?"),
    (Query::Hardware, "hardware?"),
    (Query::WifiVersion, "wifiversion?"),
    (Query::Ap, "ap?"),
    (Query::Ssid, "ssid?"),
    (Query::Active, "active?"),
];

impl Query {
    /// Every query, for tests and the simulator.
    pub fn all() -> impl Iterator<Item = Query> {
        QUERIES.iter().map(|(q, _)| *q)
    }
    /// The wire text, e.g. `battery?`.
    pub fn word(self) -> &'static str {
        QUERIES
            .iter()
            .find(|(q, _)| *q == self)
            .map(|(_, w)| *w)
            .unwrap_or("?")
    }
}

/// A Tello SDK command.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Command {
    /// Enter SDK mode.
    Command,
    /// Take off (reply when airborne).
    Takeoff,
    /// Land (reply when landed).
    Land,
    /// Start the video stream.
    StreamOn,
    /// Stop the video stream.
    StreamOff,
    /// Cut the motors at once.
    Emergency,
    /// Hover in place (SDK 2.0+).
    Stop,
    /// Climb.
    Up(Distance),
    /// Descend.
    Down(Distance),
    /// Fly left.
    Left(Distance),
    /// Fly right.
    Right(Distance),
    /// Fly forward.
    Forward(Distance),
    /// Fly back.
    Back(Distance),
    /// Rotate clockwise.
    Cw(Angle),
    /// Rotate counter-clockwise.
    Ccw(Angle),
    /// Flip.
    Flip(FlipDir),
    /// Fly to a point relative to the drone.
    Go(Point, Speed),
    /// Fly an arc through two points.
    Curve(Point, Point, CurveSpeed),
    /// `go` relative to a mission pad.
    GoPad(Point, Speed, Pad),
    /// `curve` relative to a mission pad.
    CurvePad(Point, Point, CurveSpeed, Pad),
    /// Fly from pad 1 to pad 2.
    Jump(Point, Speed, JumpYaw, Pad, Pad),
    /// Spin motors slowly on the ground (SDK 3.0, cooling).
    MotorOn,
    /// Stop slow motor spin.
    MotorOff,
    /// Launch by throwing (SDK 3.0).
    ThrowFly,
    /// Reboot the drone.
    Reboot,
    /// Set the speed of moves.
    SetSpeed(Speed),
    /// Stick deflections; never replied to.
    Rc(Rc),
    /// Set the drone's own access point.
    Wifi(Word, Word),
    /// Mission pad detection on.
    Mon,
    /// Mission pad detection off.
    Moff,
    /// Mission pad detection direction.
    MDirection(PadDirection),
    /// Join a Wi-Fi network (station mode).
    Ap(Word, Word),
    /// Move the state and video ports (SDK 3.0).
    Port(Port, Port),
    /// Video frame rate (SDK 3.0).
    SetFps(Fps),
    /// Video bitrate (SDK 3.0).
    SetBitrate(Bitrate),
    /// Video resolution (SDK 3.0).
    SetResolution(Resolution),
    /// Forward (false) or downward (true) camera.
    DownVision(bool),
    /// djitellopy's keep-alive word (unverified on hardware).
    Keepalive,
    /// A read command.
    Query(Query),
}

/// How the session should treat a command's reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplyKind {
    /// No reply ever (`rc`).
    None,
    /// Reply may or may not come; never wait (`emergency`, `reboot`).
    FireAndForget,
    /// A reply is expected.
    Expected,
}

impl Command {
    /// The first word on the wire (what `unknown command: X` echoes).
    pub fn word(&self) -> &'static str {
        use crate::tello::command::Command::*;
        match self {
            Command => "command",
            Takeoff => "takeoff",
            Land => "land",
            StreamOn => "streamon",
            StreamOff => "streamoff",
            Emergency => "emergency",
            Stop => "stop",
            Up(_) => "up",
            Down(_) => "down",
            Left(_) => "left",
            Right(_) => "right",
            Forward(_) => "forward",
            Back(_) => "back",
            Cw(_) => "cw",
            Ccw(_) => "ccw",
            Flip(_) => "flip",
            Go(..) | GoPad(..) => "go",
            Curve(..) | CurvePad(..) => "curve",
            Jump(..) => "jump",
            MotorOn => "motoron",
            MotorOff => "motoroff",
            ThrowFly => "throwfly",
            Reboot => "reboot",
            SetSpeed(_) => "speed",
            Rc(_) => "rc",
            Wifi(..) => "wifi",
            Mon => "mon",
            Moff => "moff",
            MDirection(_) => "mdirection",
            Ap(..) => "ap",
            Port(..) => "port",
            SetFps(_) => "setfps",
            SetBitrate(_) => "setbitrate",
            SetResolution(_) => "setresolution",
            DownVision(_) => "downvision",
            Keepalive => "keepalive",
            Query(q) => q.word(),
        }
    }

    /// Whether a reply is expected.
    pub fn reply_kind(&self) -> ReplyKind {
        match self {
            Command::Rc(_) => ReplyKind::None,
            Command::Emergency | Command::Reboot => ReplyKind::FireAndForget,
            _ => ReplyKind::Expected,
        }
    }

    /// True for commands that move the drone: they are never retried automatically.
    pub fn is_motion(&self) -> bool {
        use crate::tello::command::Command::*;
        matches!(
            self,
            Takeoff
                | Land
                | Up(_)
                | Down(_)
                | Left(_)
                | Right(_)
                | Forward(_)
                | Back(_)
                | Cw(_)
                | Ccw(_)
                | Flip(_)
                | Go(..)
                | GoPad(..)
                | Curve(..)
                | CurvePad(..)
                | Jump(..)
                | ThrowFly
        )
    }

    /// The exact bytes to send.
    pub fn encode(&self) -> String {
        use crate::tello::command::Command::*;
        let w = self.word();
        match self {
            Up(d) | Down(d) | Left(d) | Right(d) | Forward(d) | Back(d) => format!("{w} {d}"),
            Cw(a) | Ccw(a) => format!("{w} {a}"),
            Flip(d) => format!(
                "flip {}",
                match d {
                    FlipDir::Left => 'l',
                    FlipDir::Right => 'r',
                    FlipDir::Forward => 'f',
                    FlipDir::Back => 'b',
                }
            ),
            Go(p, s) => format!("go {p} {s}"),
            GoPad(p, s, m) => format!("go {p} {s} {m}"),
            Curve(p1, p2, s) => format!("curve {p1} {p2} {s}"),
            CurvePad(p1, p2, s, m) => format!("curve {p1} {p2} {s} {m}"),
            Jump(p, s, yaw, m1, m2) => format!("jump {p} {s} {yaw} {m1} {m2}"),
            SetSpeed(s) => format!("speed {s}"),
            Rc(r) => format!("rc {} {} {} {}", r.a, r.b, r.c, r.d),
            Wifi(s, p) | Ap(s, p) => format!("{w} {} {}", s.as_str(), p.as_str()),
            MDirection(d) => format!(
                "mdirection {}",
                match d {
                    PadDirection::Down => 0,
                    PadDirection::Forward => 1,
                    PadDirection::Both => 2,
                }
            ),
            Port(s, v) => format!("port {s} {v}"),
            SetFps(f) => format!(
                "setfps {}",
                match f {
                    Fps::High => "high",
                    Fps::Middle => "middle",
                    Fps::Low => "low",
                }
            ),
            SetBitrate(b) => format!("setbitrate {b}"),
            SetResolution(r) => format!(
                "setresolution {}",
                match r {
                    Resolution::High => "high",
                    Resolution::Low => "low",
                }
            ),
            DownVision(d) => format!("downvision {}", u8::from(*d)),
            Command | Takeoff | Land | StreamOn | StreamOff | Emergency | Stop | MotorOn
            | MotorOff | ThrowFly | Reboot | Mon | Moff | Keepalive | Query(_) => w.to_owned(),
        }
    }

    /// Parses one command as the drone would read it (surrounding white space and a trailing
    /// `\r\n` are tolerated; words are case-sensitive as on the drone).
    pub fn parse(text: &str) -> Result<Command, CommandError> {
        let mut it = text.split_ascii_whitespace();
        let word = it
            .next()
            .ok_or_else(|| CommandError::Unknown(String::new()))?;
        let a = Args {
            word,
            args: it.collect(),
        };
        use Command as C;
        if let Some((_, c)) = BARE.iter().find(|(w, _)| *w == word) {
            return a.want(0).map(|()| c.clone());
        }
        Ok(match word {
            "up" => C::Up(a.dist()?),
            "down" => C::Down(a.dist()?),
            "left" => C::Left(a.dist()?),
            "right" => C::Right(a.dist()?),
            "forward" => C::Forward(a.dist()?),
            "back" => C::Back(a.dist()?),
            "cw" | "ccw" => {
                a.want(1)?;
                let angle = Angle::new(a.int(0)?)?;
                if word == "cw" {
                    C::Cw(angle)
                } else {
                    C::Ccw(angle)
                }
            }
            "flip" => {
                a.want(1)?;
                C::Flip(match a.args[0] {
                    "l" => FlipDir::Left,
                    "r" => FlipDir::Right,
                    "f" => FlipDir::Forward,
                    "b" => FlipDir::Back,
                    _ => return Err(a.bad("direction must be l, r, f or b")),
                })
            }
            "go" => match a.args.len() {
                4 => C::Go(a.point(0)?, Speed::new(a.int(3)?)?),
                5 => C::GoPad(a.point(0)?, Speed::new(a.int(3)?)?, Pad::parse(a.args[4])?),
                n => return Err(a.bad(&format!("expected 4 or 5 arguments, got {n}"))),
            },
            "curve" => match a.args.len() {
                7 => C::Curve(a.point(0)?, a.point(3)?, CurveSpeed::new(a.int(6)?)?),
                8 => C::CurvePad(
                    a.point(0)?,
                    a.point(3)?,
                    CurveSpeed::new(a.int(6)?)?,
                    Pad::parse(a.args[7])?,
                ),
                n => return Err(a.bad(&format!("expected 7 or 8 arguments, got {n}"))),
            },
            "jump" => {
                a.want(7)?;
                C::Jump(
                    a.point(0)?,
                    Speed::new(a.int(3)?)?,
                    JumpYaw::new(a.int(4)?)?,
                    Pad::parse(a.args[5])?,
                    Pad::parse(a.args[6])?,
                )
            }
            "rc" => {
                a.want(4)?;
                C::Rc(Rc {
                    a: Stick::new(a.int(0)?)?,
                    b: Stick::new(a.int(1)?)?,
                    c: Stick::new(a.int(2)?)?,
                    d: Stick::new(a.int(3)?)?,
                })
            }
            q => match QUERIES.iter().find(|(_, w)| *w == q) {
                Some((query, _)) => a.want(0).map(|()| C::Query(*query))?,
                None => parse_setting(&a)?,
            },
        })
    }
}

/// The commands that take no argument, by their word.
const BARE: [(&str, Command); 14] = [
    ("command", Command::Command),
    ("takeoff", Command::Takeoff),
    ("land", Command::Land),
    ("streamon", Command::StreamOn),
    ("streamoff", Command::StreamOff),
    ("emergency", Command::Emergency),
    ("stop", Command::Stop),
    ("motoron", Command::MotorOn),
    ("motoroff", Command::MotorOff),
    ("throwfly", Command::ThrowFly),
    ("reboot", Command::Reboot),
    ("mon", Command::Mon),
    ("moff", Command::Moff),
    ("keepalive", Command::Keepalive),
];

/// One command's word and arguments, with the checks every parser shares.
struct Args<'a> {
    word: &'a str,
    args: Vec<&'a str>,
}

impl Args<'_> {
    fn bad(&self, why: &str) -> CommandError {
        CommandError::BadArgs {
            cmd: self.word.to_owned(),
            why: why.to_owned(),
        }
    }

    /// Argument `i` as an integer (the caller has checked the count).
    fn int(&self, i: usize) -> Result<i64, CommandError> {
        let s = self.args[i];
        s.parse::<i64>()
            .map_err(|_| self.bad(&format!("{s:?} is not an integer")))
    }

    fn want(&self, n: usize) -> Result<(), CommandError> {
        if self.args.len() == n {
            Ok(())
        } else {
            Err(self.bad(&format!("expected {n} arguments, got {}", self.args.len())))
        }
    }

    fn dist(&self) -> Result<Distance, CommandError> {
        self.want(1)?;
        Distance::new(self.int(0)?)
    }

    fn point(&self, i: usize) -> Result<Point, CommandError> {
        Point::new(self.int(i)?, self.int(i + 1)?, self.int(i + 2)?)
    }

    /// Argument 0 looked up in `table`, or `why` as the error.
    fn pick<T: Copy>(&self, table: &[(&str, T)], why: &str) -> Result<T, CommandError> {
        self.want(1)?;
        table
            .iter()
            .find(|(w, _)| *w == self.args[0])
            .map(|(_, v)| *v)
            .ok_or_else(|| self.bad(why))
    }
}

/// The settings (speed, Wi-Fi, mission-pad direction, ports, video): every word `parse` did not
/// know, or `CommandError::Unknown`.
fn parse_setting(a: &Args<'_>) -> Result<Command, CommandError> {
    use Command as C;
    Ok(match a.word {
        "speed" => {
            a.want(1)?;
            C::SetSpeed(Speed::new(a.int(0)?)?)
        }
        "wifi" | "ap" => {
            a.want(2)?;
            let (s, p) = (
                Word::new("ssid", a.args[0])?,
                Word::new("password", a.args[1])?,
            );
            if a.word == "wifi" {
                C::Wifi(s, p)
            } else {
                C::Ap(s, p)
            }
        }
        "mdirection" => C::MDirection(a.pick(
            &[
                ("0", PadDirection::Down),
                ("1", PadDirection::Forward),
                ("2", PadDirection::Both),
            ],
            "direction must be 0, 1 or 2",
        )?),
        "port" => {
            a.want(2)?;
            C::Port(Port::new(a.int(0)?)?, Port::new(a.int(1)?)?)
        }
        "setfps" => C::SetFps(a.pick(
            &[
                ("high", Fps::High),
                ("middle", Fps::Middle),
                ("low", Fps::Low),
            ],
            "fps must be high, middle or low",
        )?),
        "setbitrate" => {
            a.want(1)?;
            C::SetBitrate(Bitrate::new(a.int(0)?)?)
        }
        "setresolution" => C::SetResolution(a.pick(
            &[("high", Resolution::High), ("low", Resolution::Low)],
            "resolution must be high or low",
        )?),
        "downvision" => {
            C::DownVision(a.pick(&[("0", false), ("1", true)], "downvision takes 0 or 1")?)
        }
        q => return Err(CommandError::Unknown(q.to_owned())),
    })
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.encode())
    }
}

#[cfg(test)]
pub(crate) mod strategies {
    //! proptest strategies that generate every command.
    use super::*;
    use proptest::prelude::*;

    fn point() -> impl Strategy<Value = Point> {
        (-500i64..=500, -500i64..=500, -500i64..=500)
            .prop_filter_map("too close", |(x, y, z)| Point::new(x, y, z).ok())
    }
    fn pad() -> impl Strategy<Value = Pad> {
        prop_oneof![1i64..=8, Just(-1i64), Just(-2i64)].prop_map(|n| Pad::new(n).unwrap())
    }
    fn dist() -> impl Strategy<Value = Distance> {
        (20i64..=500).prop_map(|d| Distance::new(d).unwrap())
    }
    fn stick() -> impl Strategy<Value = Stick> {
        (-100i64..=100).prop_map(|d| Stick::new(d).unwrap())
    }
    fn speed() -> impl Strategy<Value = Speed> {
        (10i64..=100).prop_map(|d| Speed::new(d).unwrap())
    }
    fn cspeed() -> impl Strategy<Value = CurveSpeed> {
        (10i64..=60).prop_map(|d| CurveSpeed::new(d).unwrap())
    }
    fn word() -> impl Strategy<Value = Word> {
        "[!-~]{1,64}".prop_map(|s| Word::new("w", &s).unwrap())
    }
    fn port() -> impl Strategy<Value = Port> {
        (1025i64..=65535).prop_map(|p| Port::new(p).unwrap())
    }

    /// Any command.
    pub fn command() -> impl Strategy<Value = Command> {
        use Command as C;
        let simple = prop_oneof![
            Just(C::Command),
            Just(C::Takeoff),
            Just(C::Land),
            Just(C::StreamOn),
            Just(C::StreamOff),
            Just(C::Emergency),
            Just(C::Stop),
            Just(C::MotorOn),
            Just(C::MotorOff),
            Just(C::ThrowFly),
            Just(C::Reboot),
            Just(C::Mon),
            Just(C::Moff),
            Just(C::Keepalive),
            proptest::sample::select(Query::all().collect::<Vec<_>>()).prop_map(C::Query),
        ];
        let moves =
            prop_oneof![
                dist().prop_map(C::Up),
                dist().prop_map(C::Down),
                dist().prop_map(C::Left),
                dist().prop_map(C::Right),
                dist().prop_map(C::Forward),
                dist().prop_map(C::Back),
                (1i64..=360).prop_map(|a| C::Cw(Angle::new(a).unwrap())),
                (1i64..=360).prop_map(|a| C::Ccw(Angle::new(a).unwrap())),
                proptest::sample::select(vec![
                    FlipDir::Left,
                    FlipDir::Right,
                    FlipDir::Forward,
                    FlipDir::Back
                ])
                .prop_map(C::Flip),
                (point(), speed()).prop_map(|(p, s)| C::Go(p, s)),
                (point(), speed(), pad()).prop_map(|(p, s, m)| C::GoPad(p, s, m)),
                (point(), point(), cspeed()).prop_map(|(a, b, s)| C::Curve(a, b, s)),
                (point(), point(), cspeed(), pad())
                    .prop_map(|(a, b, s, m)| C::CurvePad(a, b, s, m)),
                (point(), speed(), -360i64..=360, pad(), pad())
                    .prop_map(|(p, s, y, m1, m2)| C::Jump(p, s, JumpYaw::new(y).unwrap(), m1, m2)),
            ];
        let sets = prop_oneof![
            speed().prop_map(C::SetSpeed),
            (stick(), stick(), stick(), stick()).prop_map(|(a, b, c, d)| C::Rc(Rc { a, b, c, d })),
            (word(), word()).prop_map(|(s, p)| C::Wifi(s, p)),
            (word(), word()).prop_map(|(s, p)| C::Ap(s, p)),
            proptest::sample::select(vec![
                PadDirection::Down,
                PadDirection::Forward,
                PadDirection::Both
            ])
            .prop_map(C::MDirection),
            (port(), port()).prop_map(|(s, v)| C::Port(s, v)),
            proptest::sample::select(vec![Fps::High, Fps::Middle, Fps::Low]).prop_map(C::SetFps),
            (0i64..=5).prop_map(|b| C::SetBitrate(Bitrate::new(b).unwrap())),
            proptest::sample::select(vec![Resolution::High, Resolution::Low])
                .prop_map(C::SetResolution),
            any::<bool>().prop_map(C::DownVision),
        ];
        prop_oneof![simple, moves, sets]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn parse_inverts_encode(c in strategies::command()) {
            let text = c.encode();
            prop_assert!(text.is_ascii());
            prop_assert_eq!(Command::parse(&text), Ok(c.clone()));
            // The drone tolerates a trailing newline; so do we.
            prop_assert_eq!(Command::parse(&format!("{text}\r\n")), Ok(c));
        }

        #[test]
        fn parse_never_panics(s in "\\PC{0,80}") {
            let _ = Command::parse(&s);
        }

        #[test]
        fn stick_range_is_enforced(v in -1000i64..1000) {
            prop_assert_eq!(Stick::new(v).is_ok(), (-100..=100).contains(&v));
            prop_assert!((-100..=100).contains(&(Stick::saturating(v as i32).get() as i64)));
        }
    }

    #[test]
    fn golden_encodings() {
        assert_eq!(
            Command::Rc(Rc::saturating(0, 30, 0, -250)).encode(),
            "rc 0 30 0 -100"
        );
        assert_eq!(Command::Cw(Angle::new(90).unwrap()).encode(), "cw 90");
        assert_eq!(Command::Query(Query::Battery).encode(), "battery?");
        assert_eq!(
            Command::Go(Point::new(100, -50, 0).unwrap(), Speed::new(60).unwrap()).encode(),
            "go 100 -50 0 60"
        );
        assert_eq!(
            Command::Port(Port::new(8890).unwrap(), Port::new(11111).unwrap()).encode(),
            "port 8890 11111"
        );
    }

    #[test]
    fn out_of_range_values_cannot_be_built() {
        assert!(Command::parse("rc 0 0 0 101").is_err());
        assert!(Command::parse("forward 19").is_err());
        assert!(Command::parse("cw 361").is_err());
        assert!(
            Command::parse("go 10 10 10 50").is_err(),
            "all within ±20 is refused"
        );
        assert!(Command::parse("curve 100 0 0 200 0 0 61").is_err());
        assert!(matches!(
            Command::parse("rc 0 0 0"),
            Err(CommandError::BadArgs { .. })
        ));
        assert!(matches!(
            Command::parse("fly"),
            Err(CommandError::Unknown(_))
        ));
    }

    #[test]
    fn reply_kinds() {
        assert_eq!(Command::Rc(Rc::HOVER).reply_kind(), ReplyKind::None);
        assert_eq!(Command::Emergency.reply_kind(), ReplyKind::FireAndForget);
        assert_eq!(Command::Takeoff.reply_kind(), ReplyKind::Expected);
        assert!(Command::Forward(Distance::new(50).unwrap()).is_motion());
        assert!(!Command::Query(Query::Battery).is_motion());
    }
}
