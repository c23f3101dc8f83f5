//! The command port: what each command does, the read commands' answers, the state line.

use super::*;

impl SimDrone {
    /// One datagram on the command port.
    pub fn handle(&mut self, now: Instant, from: SocketAddr, bytes: &[u8]) {
        self.step(now);
        if self.rebooting(now) {
            self.fault_counts.ignored_rebooting += 1;
            return;
        }
        let loss = self.cfg.faults.cmd_loss;
        if loss > 0.0 && self.fault_rng.gen_bool(loss) {
            self.fault_counts.cmd_lost += 1;
            return;
        }
        self.commands += 1;
        let Ok(text) = std::str::from_utf8(bytes) else {
            return;
        };
        let text = text.trim();
        if self.history.len() >= 8192 {
            self.history.pop_front();
        }
        let t = now.saturating_duration_since(self.start).as_secs_f64();
        self.history.push_back((t, text.chars().take(80).collect()));
        if !self.sdk_mode {
            if text == "command" {
                self.sdk_mode = true;
                self.client = Some(from);
                self.next_state = now;
                self.last_cmd = now;
                self.reply(from, "ok");
                self.note(now, format!("SDK mode entered by {from}"));
            }
            // Before `command` the drone speaks only its app protocol: text is ignored.
            return;
        }
        // The drone answers whoever sent the command; state/video follow the newest client.
        self.client = Some(from);
        self.last_cmd = now;
        let cmd = match Command::parse(text) {
            Ok(c) => c,
            Err(CommandError::Unknown(w)) => {
                self.reply(from, format!("unknown command: {w}"));
                return;
            }
            Err(_) => {
                self.reply(from, "error");
                return;
            }
        };
        self.execute(now, from, cmd);
    }

    pub(super) fn execute(&mut self, now: Instant, from: SocketAddr, cmd: Command) {
        use Command as C;
        let flying = self.phase == Phase::Flying;
        let p = self.cfg.faults.error_reply;
        let answered = !matches!(cmd, C::Rc(_) | C::Command | C::Emergency);
        if answered && p > 0.0 && self.fault_rng.gen_bool(p) {
            let i = self.fault_rng.gen_range(0..ERROR_REPLIES.len());
            self.fault_counts.error_replies += 1;
            self.reply(from, ERROR_REPLIES[i]);
            return;
        }
        match cmd {
            C::Command => self.reply(from, "ok"),
            C::Rc(rc) => {
                // No reply, ever. Values persist until the next rc.
                if flying {
                    self.rc = rc.values();
                }
            }
            C::Takeoff => {
                if self.airborne() {
                    self.reply(from, "error");
                } else if self.battery < self.cfg.min_takeoff_battery {
                    self.reply(from, "error Motor stop");
                    self.note(now, "takeoff refused: battery low");
                } else {
                    self.phase = Phase::TakingOff;
                    self.fault_epoch.get_or_insert(now);
                    self.rc = [0; 4];
                    self.phase_done = Some((now + self.cfg.takeoff_time, Some(from)));
                    self.note(now, "takeoff");
                }
            }
            C::Land => {
                if self.phase == Phase::Ground {
                    self.reply(from, "error");
                } else {
                    self.begin_landing(now, Some(from), "land");
                }
            }
            C::Emergency => {
                self.emergencies += 1;
                self.cut_motors(now, "emergency: motors cut");
                if self.cfg.faults.emergency_silent {
                    self.fault_counts.emergencies_silent += 1;
                } else if self
                    .rng
                    .gen_bool(self.cfg.emergency_reply_probability.clamp(0.0, 1.0))
                {
                    self.reply(from, "ok");
                }
            }
            C::Stop => {
                if flying {
                    self.rc = [0; 4];
                    self.maneuver = None;
                    self.reply(from, "ok");
                } else {
                    self.reply(from, "error Motor stop");
                }
            }
            C::StreamOn => {
                self.streaming = true;
                self.out.push_back(Output::VideoOn {
                    to: SocketAddr::new(from.ip(), self.video_port),
                });
                self.reply(from, "ok");
            }
            C::StreamOff => {
                self.streaming = false;
                self.out.push_back(Output::VideoOff);
                self.reply(from, "ok");
            }
            C::Port(s, v) => {
                self.state_port = s.get();
                self.video_port = v.get();
                if self.streaming {
                    self.out.push_back(Output::VideoOn {
                        to: SocketAddr::new(from.ip(), self.video_port),
                    });
                }
                self.reply(from, "ok");
            }
            C::SetSpeed(s) => {
                self.speed = s.get();
                self.reply(from, "ok");
            }
            C::Query(q) => {
                let v = self.query(q);
                self.reply(from, v);
            }
            C::MotorOn | C::MotorOff | C::ThrowFly => {
                if self.airborne() {
                    self.reply(from, "error");
                } else {
                    self.reply(from, "ok");
                }
            }
            C::Reboot => {
                self.note(now, "reboot requested (simulated as a no-op)");
            }
            C::Mon
            | C::Moff
            | C::MDirection(_)
            | C::SetFps(_)
            | C::SetBitrate(_)
            | C::SetResolution(_)
            | C::DownVision(_)
            | C::Wifi(..)
            | C::Ap(..)
            | C::Keepalive => self.reply(from, "ok"),
            motion => {
                if !flying || self.maneuver.is_some() {
                    self.reply(from, if flying { "error" } else { "error Motor stop" });
                    return;
                }
                let (target, secs) = self.maneuver_target(&motion);
                self.rc = [0; 4];
                self.maneuver = Some(Maneuver {
                    done_at: now + Duration::from_secs_f32(secs.max(0.2)),
                    target,
                    reply_to: from,
                });
            }
        }
    }

    pub(super) fn maneuver_target(&self, c: &Command) -> (Pose, f32) {
        use Command as C;
        let p = self.pose;
        let yaw = p.yaw.to_radians();
        let (fx, fy) = (yaw.sin(), yaw.cos());
        let (rx, ry) = (yaw.cos(), -yaw.sin());
        let v = f32::from(self.speed.max(10));
        let mv = |fwd: f32, right: f32, up: f32| {
            let d = (fwd * fwd + right * right + up * up).sqrt();
            (
                Pose {
                    x: p.x + fx * fwd + rx * right,
                    y: p.y + fy * fwd + ry * right,
                    z: (p.z + up).max(20.0),
                    yaw: p.yaw,
                },
                d / v,
            )
        };
        match c {
            C::Forward(d) => mv(f32::from(d.get()), 0.0, 0.0),
            C::Back(d) => mv(-f32::from(d.get()), 0.0, 0.0),
            C::Right(d) => mv(0.0, f32::from(d.get()), 0.0),
            C::Left(d) => mv(0.0, -f32::from(d.get()), 0.0),
            C::Up(d) => mv(0.0, 0.0, f32::from(d.get())),
            C::Down(d) => mv(0.0, 0.0, -f32::from(d.get())),
            C::Cw(a) => (
                Pose {
                    yaw: wrap_deg(p.yaw + f32::from(a.get())),
                    ..p
                },
                f32::from(a.get()) / self.cfg.rotate_rate,
            ),
            C::Ccw(a) => (
                Pose {
                    yaw: wrap_deg(p.yaw - f32::from(a.get())),
                    ..p
                },
                f32::from(a.get()) / self.cfg.rotate_rate,
            ),
            C::Go(pt, s) | C::GoPad(pt, s, _) | C::Jump(pt, s, ..) => {
                let (x, y, z) = pt.xyz();
                let (fwd, left, up) = (f32::from(x), f32::from(y), f32::from(z));
                let (t, _) = mv(fwd, -left, up);
                let d = (fwd * fwd + left * left + up * up).sqrt();
                (t, d / f32::from(s.get()))
            }
            C::Curve(_, pt, s) | C::CurvePad(_, pt, s, _) => {
                let (x, y, z) = pt.xyz();
                let (fwd, left, up) = (f32::from(x), f32::from(y), f32::from(z));
                let (t, _) = mv(fwd, -left, up);
                let d = (fwd * fwd + left * left + up * up).sqrt() * 1.3;
                (t, d / f32::from(s.get()))
            }
            C::Flip(_) => (p, 1.5),
            _ => (p, 0.2),
        }
    }

    pub(super) fn query(&mut self, q: Query) -> String {
        match q {
            Query::Speed => format!("{}.0", self.speed),
            Query::Battery => format!("{}", self.battery.round() as i32),
            Query::Time => format!("{}s", self.motor_time as i32),
            Query::Wifi => "90".into(),
            Query::Sdk => {
                if self.cfg.edu {
                    "30".into()
                } else {
                    "unknown command: sdk?".into()
                }
            }
            Query::Serial => "0TQZSIMULATED01".into(),
            Query::Height => format!("{}dm", (self.pose.z / 10.0).round() as i32),
            Query::Temp => {
                let (l, h) = self.temps();
                format!("{l}~{h}C")
            }
            Query::Attitude => {
                format!(
                    "pitch:{};roll:{};yaw:{};",
                    self.pitch(),
                    self.roll(),
                    self.pose.yaw.round() as i32
                )
            }
            Query::Baro => format!("{:.2}", self.pose.z / 100.0),
            Query::Acceleration => format!("agx:{:.2};agy:{:.2};agz:{:.2};", 0.0, 0.0, -1000.0),
            Query::Tof => format!("{}mm", (self.tof() * 10.0) as i32),
            Query::Hardware => "TELLO".into(),
            Query::WifiVersion => "01.00.00.00".into(),
            Query::Ap => "unknown command: ap?".into(),
            Query::Ssid => "TELLO-SIM".into(),
            Query::Active => "ok".into(),
        }
    }

    pub(super) fn temps(&self) -> (i32, i32) {
        let base = 55.0 + (self.motor_time / 30.0).min(30.0);
        (base as i32, base as i32 + 3)
    }

    pub(super) fn pitch(&self) -> i32 {
        (-(self.vel[0]) / 10.0).round() as i32
    }

    pub(super) fn roll(&self) -> i32 {
        (self.vel[1] / 10.0).round() as i32
    }

    pub(super) fn tof(&self) -> f32 {
        if self.airborne() {
            self.pose.z + 10.0
        } else {
            10.0
        }
    }

    /// The state line as the drone would send it now.
    pub fn state_line(&self) -> String {
        let (templ, temph) = self.temps();
        let s = State {
            mid: self.cfg.edu.then_some(-1),
            x: self.cfg.edu.then_some(-100),
            y: self.cfg.edu.then_some(-100),
            z: self.cfg.edu.then_some(-100),
            mpry: self.cfg.edu.then_some([-1, -1, -1]),
            pitch: Some(self.pitch()),
            roll: Some(self.roll()),
            yaw: Some(self.pose.yaw.round() as i32),
            vgx: Some((self.vel[0] / 10.0).round() as i32),
            vgy: Some((self.vel[1] / 10.0).round() as i32),
            vgz: Some((self.vel[2] / 10.0).round() as i32),
            templ: Some(templ),
            temph: Some(temph),
            tof: Some(self.tof().round() as i32),
            h: Some(self.pose.z.round() as i32),
            bat: Some(self.battery.round() as i32),
            baro: Some(self.pose.z / 100.0 + 100.0),
            time: Some(self.motor_time as i32),
            agx: Some(0.0),
            agy: Some(0.0),
            agz: Some(-1000.0),
            ..State::default()
        };
        s.encode(self.cfg.edu)
    }
}
