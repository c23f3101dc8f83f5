//! The simulated Tello, sans IO: replies, quirks, kinematics, battery.
//!
//! It behaves like the real drone as far as a client can tell: nothing happens before `command`;
//! `command` is answered to the sender's address and from then on state lines go to the sender's
//! IP at 10 Hz (port 8890, or the one set by `port`); `takeoff` and `land` reply only when done;
//! `rc` never replies and its values persist until the next `rc`; `emergency` cuts the motors and
//! often gets no reply; flight commands on the ground get `error Motor stop`; unknown commands get
//! `unknown command: X`; 15 s without any command while flying lands it. Time comes in as `now`;
//! the UDP shell is [`super::server`].

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::faults::{FaultSpec, ERROR_REPLIES};
use crate::tello::command::{Command, CommandError, Query};
use crate::tello::{State, STATE_PORT, VIDEO_PORT};

/// Simulator settings. Defaults follow the real drone where it is known.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Time from `takeoff` to its `ok` (real: about 4-6 s).
    pub takeoff_time: Duration,
    /// Time from `land` to its `ok` (real: about 3-4 s).
    pub land_time: Duration,
    /// Without any command for this long while flying, the drone lands by itself (SDK: 15 s).
    pub auto_land_after: Duration,
    /// State line period (real: 100 ms).
    pub state_interval: Duration,
    /// Battery at start, %.
    pub battery_start: f32,
    /// Battery drain while the motors run, % per second (about 13 min of flight).
    pub drain_flying: f32,
    /// Battery drain on the ground, % per second.
    pub drain_idle: f32,
    /// Below this battery % `takeoff` is refused.
    pub min_takeoff_battery: f32,
    /// Send the EDU (mission pad) state format.
    pub edu: bool,
    /// Probability that `emergency` gets an `ok` (EDU drones often stay silent).
    pub emergency_reply_probability: f64,
    /// Seed for every random choice.
    pub seed: u64,
    /// Default state destination port (8890).
    pub state_port: u16,
    /// Default video destination port (11111).
    pub video_port: u16,
    /// Hover height after takeoff, cm.
    pub takeoff_height: f32,
    /// Yaw rate per unit of `rc` d, degrees/s (100 -> 100 °/s).
    pub yaw_rate_per_stick: f32,
    /// Speed per unit of `rc` a/b/c, cm/s (100 -> 100 cm/s).
    pub speed_per_stick: f32,
    /// Time constant of the speed response, s (inertia).
    pub tau: f32,
    /// Rotation rate of `cw`/`ccw`, degrees/s.
    pub rotate_rate: f32,
    /// What to get wrong on purpose (`--faults`; default: nothing).
    pub faults: FaultSpec,
    /// Slow sideways drift while flying, world frame (east, north), cm/s (a real Tello's
    /// optical-flow hold drifts a few cm/s).
    pub drift_cm_s: [f32; 2],
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            takeoff_time: Duration::from_millis(4000),
            land_time: Duration::from_millis(3000),
            auto_land_after: Duration::from_secs(15),
            state_interval: Duration::from_millis(100),
            battery_start: 87.0,
            drain_flying: 0.12,
            drain_idle: 0.005,
            min_takeoff_battery: 10.0,
            edu: false,
            emergency_reply_probability: 0.5,
            seed: 1,
            state_port: STATE_PORT,
            video_port: VIDEO_PORT,
            takeoff_height: 80.0,
            yaw_rate_per_stick: 1.0,
            speed_per_stick: 1.0,
            tau: 0.3,
            rotate_rate: 90.0,
            faults: FaultSpec::default(),
            drift_cm_s: [0.0, 0.0],
        }
    }
}

/// Flight phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Phase {
    /// Motors off.
    Ground,
    /// Taking off; `ok` when done.
    TakingOff,
    /// In the air.
    Flying,
    /// Landing; `ok` (if asked) when done.
    Landing,
}

/// Where the drone is. x east, y north (cm), z up (cm), yaw clockwise from north (degrees).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Pose {
    /// East, cm.
    pub x: f32,
    /// North, cm.
    pub y: f32,
    /// Up, cm.
    pub z: f32,
    /// Heading, degrees clockwise, in (-180, 180].
    pub yaw: f32,
}

/// What the drone sends.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// A reply on the command channel.
    Reply {
        /// Destination.
        to: SocketAddr,
        /// Text.
        text: String,
    },
    /// A state line.
    State {
        /// Destination.
        to: SocketAddr,
        /// The line.
        line: String,
    },
    /// Start the video stream to this address.
    VideoOn {
        /// Destination.
        to: SocketAddr,
    },
    /// Stop the video stream.
    VideoOff,
}

/// A notable event in the simulator's own log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimLog {
    /// Seconds since the simulator started.
    pub t: f64,
    /// What happened.
    pub what: String,
}

/// A snapshot for tests, the TUI of `demo` and the logs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimSnapshot {
    /// Phase.
    pub phase: Phase,
    /// Pose.
    pub pose: Pose,
    /// The `rc` values in force.
    pub rc: [i8; 4],
    /// Battery, %.
    pub battery: f32,
    /// In SDK mode.
    pub sdk_mode: bool,
    /// Video on.
    pub streaming: bool,
    /// Datagrams received on the command port.
    pub commands: u64,
    /// Times the drone landed by itself after 15 s without a command.
    pub auto_lands: u64,
    /// Emergency stops.
    pub emergencies: u64,
    /// Times it was stopped by a wall (worlds).
    pub collisions: u64,
    /// What the injected faults did so far.
    pub faults: FaultCounts,
}

/// Counts of injected faults (all zero for a healthy drone).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FaultCounts {
    /// Datagrams to the command port dropped.
    pub cmd_lost: u64,
    /// Replies dropped.
    pub replies_lost: u64,
    /// Replies sent twice.
    pub replies_duplicated: u64,
    /// Replies sent after `late-by`.
    pub replies_late: u64,
    /// Commands refused with an injected `error ...`.
    pub error_replies: u64,
    /// Emergencies left unanswered on purpose.
    pub emergencies_silent: u64,
    /// State lines dropped at random.
    pub state_lost: u64,
    /// State lines not sent during a blackout.
    pub state_blacked_out: u64,
    /// Reboots.
    pub reboots: u64,
    /// Datagrams ignored while rebooting.
    pub ignored_rebooting: u64,
    /// Battery collapses.
    pub battery_collapses: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Maneuver {
    done_at: Instant,
    target: Pose,
    reply_to: SocketAddr,
}

/// Decides whether a move from one pose to the next hits something (worlds give one). Kept as a
/// plain predicate so that [`SimDrone`] stays free of any world code.
pub struct Collider(pub Box<dyn Fn(Pose, Pose) -> bool + Send>);

impl std::fmt::Debug for Collider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Collider(..)")
    }
}

/// The simulated drone.
#[derive(Debug)]
pub struct SimDrone {
    cfg: SimConfig,
    rng: ChaCha8Rng,
    start: Instant,
    last_step: Instant,
    sdk_mode: bool,
    client: Option<SocketAddr>,
    phase: Phase,
    phase_done: Option<(Instant, Option<SocketAddr>)>,
    maneuver: Option<Maneuver>,
    pose: Pose,
    vel: [f32; 3],
    yaw_rate: f32,
    rc: [i8; 4],
    battery: f32,
    motor_time: f32,
    last_cmd: Instant,
    streaming: bool,
    state_port: u16,
    video_port: u16,
    speed: u8,
    next_state: Instant,
    out: VecDeque<Output>,
    log: Vec<SimLog>,
    commands: u64,
    history: VecDeque<(f64, String)>,
    auto_lands: u64,
    emergencies: u64,
    collisions: u64,
    collider: Option<Collider>,
    fault_rng: ChaCha8Rng,
    fault_epoch: Option<Instant>,
    fault_counts: FaultCounts,
    reboots_done: usize,
    /// Outputs waiting for their (possibly delayed) send time, in time order.
    pending: VecDeque<(Instant, Output)>,
}

/// At most this many delayed outputs are kept (a bounded queue even under absurd delays).
const MAX_PENDING: usize = 1024;

pub use crate::numeric::wrap_deg;

impl SimDrone {
    /// A drone on the ground, switched on at `now`.
    pub fn new(cfg: SimConfig, now: Instant) -> SimDrone {
        let fault_seed = cfg.faults.seed.unwrap_or(cfg.seed ^ 0x5eed_fa17);
        SimDrone {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            battery: cfg.battery_start,
            state_port: cfg.state_port,
            video_port: cfg.video_port,
            cfg,
            start: now,
            last_step: now,
            sdk_mode: false,
            client: None,
            phase: Phase::Ground,
            phase_done: None,
            maneuver: None,
            pose: Pose::default(),
            vel: [0.0; 3],
            yaw_rate: 0.0,
            rc: [0; 4],
            motor_time: 0.0,
            last_cmd: now,
            streaming: false,
            speed: 100,
            next_state: now,
            out: VecDeque::new(),
            log: Vec::new(),
            commands: 0,
            history: VecDeque::new(),
            auto_lands: 0,
            emergencies: 0,
            collisions: 0,
            collider: None,
            fault_rng: ChaCha8Rng::seed_from_u64(fault_seed),
            fault_epoch: None,
            fault_counts: FaultCounts::default(),
            reboots_done: 0,
            pending: VecDeque::new(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Current state for inspection.
    pub fn snapshot(&self) -> SimSnapshot {
        SimSnapshot {
            phase: self.phase,
            pose: self.pose,
            rc: self.rc,
            battery: self.battery,
            sdk_mode: self.sdk_mode,
            streaming: self.streaming,
            commands: self.commands,
            auto_lands: self.auto_lands,
            emergencies: self.emergencies,
            collisions: self.collisions,
            faults: self.fault_counts,
        }
    }

    /// The last 8192 command texts received, with seconds since start.
    pub fn history(&self) -> impl Iterator<Item = &(f64, String)> {
        self.history.iter()
    }

    /// Notable events so far.
    pub fn log(&self) -> &[SimLog] {
        &self.log
    }

    /// The pose (for renderers).
    pub fn pose(&self) -> Pose {
        self.pose
    }

    /// Places the drone (worlds put it at a start pose).
    pub fn set_pose(&mut self, pose: Pose) {
        self.pose = pose;
    }

    /// Installs (or removes) the wall check run on every move while flying: a move that hits
    /// is undone and the drone crashes ([`SimDrone::crash`]).
    pub fn set_collider(&mut self, collider: Option<Collider>) {
        self.collider = collider;
    }

    /// Time since the drone's first takeoff: the clock of the fault windows.
    pub fn fault_time(&self, now: Instant) -> Option<Duration> {
        self.fault_epoch.map(|e| now.saturating_duration_since(e))
    }

    /// The injected faults.
    pub fn faults(&self) -> &FaultSpec {
        &self.cfg.faults
    }

    /// The client the drone answers (state and video go to its IP).
    pub fn client(&self) -> Option<SocketAddr> {
        self.client
    }

    /// The ports state lines and video go to.
    pub fn client_ports(&self) -> (u16, u16) {
        (self.state_port, self.video_port)
    }

    /// Whether the drone is rebooting (silent on every port) at `now`.
    pub fn rebooting(&self, now: Instant) -> bool {
        self.cfg.faults.rebooting(self.fault_time(now))
    }

    /// Sets the battery level (fault injection: battery collapse).
    pub fn set_battery(&mut self, pct: f32) {
        self.battery = pct.clamp(0.0, 100.0);
    }

    fn note(&mut self, now: Instant, what: impl Into<String>) {
        let t = now.saturating_duration_since(self.start).as_secs_f64();
        self.log.push(SimLog {
            t,
            what: what.into(),
        });
    }

    fn reply(&mut self, to: SocketAddr, text: impl Into<String>) {
        self.out.push_back(Output::Reply {
            to,
            text: text.into(),
        });
    }

    fn airborne(&self) -> bool {
        matches!(
            self.phase,
            Phase::Flying | Phase::TakingOff | Phase::Landing
        )
    }
}

mod kinematics;
mod outputs;
mod protocol;

#[cfg(test)]
mod tests {
    use super::*;

    fn addr() -> SocketAddr {
        "127.0.0.1:9000".parse().unwrap()
    }

    fn drain(d: &mut SimDrone, now: Instant) -> Vec<Output> {
        std::iter::from_fn(|| d.poll_output(now)).collect()
    }

    fn replies(out: &[Output]) -> Vec<String> {
        out.iter()
            .filter_map(|o| match o {
                Output::Reply { text, .. } => Some(text.clone()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn ignores_text_before_command_then_streams_state_to_sender_ip() {
        let t0 = Instant::now();
        let mut d = SimDrone::new(SimConfig::default(), t0);
        d.handle(t0, addr(), b"battery?");
        assert!(drain(&mut d, t0).is_empty());
        d.handle(t0, addr(), b"command");
        let out = drain(&mut d, t0);
        assert!(out.contains(&Output::Reply {
            to: addr(),
            text: "ok".into()
        }));
        let state_to: SocketAddr = "127.0.0.1:8890".parse().unwrap();
        assert!(out.iter().any(|o| matches!(o, Output::State { to, line } if *to == state_to && line.ends_with(";\r\n"))));
        // 10 Hz.
        let n: usize = (1..=10)
            .map(|i| {
                drain(&mut d, t0 + Duration::from_millis(100 * i))
                    .iter()
                    .filter(|o| matches!(o, Output::State { .. }))
                    .count()
            })
            .sum();
        assert_eq!(n, 10);
    }

    #[test]
    fn takeoff_replies_when_done_and_rc_turns() {
        let t0 = Instant::now();
        let cfg = SimConfig::default();
        let mut d = SimDrone::new(cfg.clone(), t0);
        d.handle(t0, addr(), b"command");
        d.handle(t0, addr(), b"forward 50");
        assert!(replies(&drain(&mut d, t0)).contains(&"error Motor stop".to_string()));
        d.handle(t0, addr(), b"takeoff");
        assert!(!replies(&drain(&mut d, t0 + cfg.takeoff_time / 2)).contains(&"ok".to_string()));
        let t1 = t0 + cfg.takeoff_time;
        assert_eq!(replies(&drain(&mut d, t1)), vec!["ok"]);
        assert_eq!(d.snapshot().phase, Phase::Flying);
        d.handle(t1, addr(), b"rc 0 0 0 50");
        assert!(
            replies(&drain(&mut d, t1)).is_empty(),
            "rc is never answered"
        );
        let mut t = t1;
        for _ in 0..20 {
            t += Duration::from_millis(100);
            d.step(t);
        }
        let yaw = d.snapshot().pose.yaw;
        assert!(
            (70.0..100.0).contains(&yaw),
            "rc d=50 for 2 s turns clockwise ~90°, got {yaw}"
        );
        assert_eq!(d.snapshot().rc, [0, 0, 0, 50], "rc persists");
    }

    #[test]
    fn auto_lands_after_15_s_without_commands() {
        let t0 = Instant::now();
        let cfg = SimConfig::default();
        let mut d = SimDrone::new(cfg.clone(), t0);
        d.handle(t0, addr(), b"command");
        d.handle(t0, addr(), b"takeoff");
        let t1 = t0 + cfg.takeoff_time;
        d.step(t1);
        d.step(t1 + Duration::from_secs(14));
        assert_eq!(d.snapshot().phase, Phase::Flying);
        d.step(t1 + Duration::from_secs(15));
        assert_eq!(d.snapshot().phase, Phase::Landing);
        d.step(t1 + Duration::from_secs(15) + cfg.land_time);
        assert_eq!(d.snapshot().phase, Phase::Ground);
        assert_eq!(d.snapshot().auto_lands, 1);
    }

    #[test]
    fn unknown_and_bad_commands() {
        let t0 = Instant::now();
        let mut d = SimDrone::new(SimConfig::default(), t0);
        d.handle(t0, addr(), b"command");
        d.handle(t0, addr(), b"setbitrat 3");
        d.handle(t0, addr(), b"rc 0 0 0 500");
        d.handle(t0, addr(), &[0xff, 0xfe]);
        let r = replies(&drain(&mut d, t0));
        assert_eq!(r, vec!["ok", "unknown command: setbitrat", "error"]);
    }

    #[test]
    fn port_moves_state_destination() {
        let t0 = Instant::now();
        let mut d = SimDrone::new(SimConfig::default(), t0);
        d.handle(t0, addr(), b"command");
        drain(&mut d, t0);
        d.handle(t0, addr(), b"port 40000 40001");
        d.handle(t0, addr(), b"streamon");
        let out = drain(&mut d, t0 + Duration::from_millis(100));
        assert!(out
            .iter()
            .any(|o| matches!(o, Output::State { to, .. } if to.port() == 40000)));
        assert!(out
            .iter()
            .any(|o| matches!(o, Output::VideoOn { to } if to.port() == 40001)));
    }

    #[test]
    fn collider_stops_the_drone_at_the_wall() {
        let t0 = Instant::now();
        let cfg = SimConfig {
            takeoff_time: Duration::from_millis(100),
            ..SimConfig::default()
        };
        let mut d = SimDrone::new(cfg, t0);
        d.set_collider(Some(Collider(Box::new(|_a, b| b.y > 100.0))));
        d.handle(t0, addr(), b"command");
        d.handle(t0, addr(), b"takeoff");
        let mut t = t0;
        for _ in 0..10 {
            t += Duration::from_millis(20);
            d.step(t);
        }
        d.handle(t, addr(), b"rc 0 100 0 0");
        for _ in 0..300 {
            t += Duration::from_millis(20);
            d.step(t);
        }
        let s = d.snapshot();
        assert_eq!(s.collisions, 1);
        assert_eq!(s.phase, Phase::Ground);
        assert!(s.pose.y <= 100.0 && s.pose.y > 80.0, "{:?}", s.pose);
        assert!(d.log().iter().any(|l| l.what.contains("collision")));
    }
}
