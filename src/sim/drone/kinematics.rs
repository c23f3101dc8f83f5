//! Motion: integration of `rc` and maneuvers, landing, motor cut-off, crashes, the collider.

use super::*;

impl SimDrone {
    pub(super) fn begin_landing(&mut self, now: Instant, reply_to: Option<SocketAddr>, why: &str) {
        self.phase = Phase::Landing;
        self.rc = [0; 4];
        self.maneuver = None;
        self.phase_done = Some((now + self.cfg.land_time, reply_to));
        self.note(now, why.to_owned());
    }

    pub(super) fn cut_motors(&mut self, now: Instant, why: &str) {
        self.phase = Phase::Ground;
        self.phase_done = None;
        self.maneuver = None;
        self.rc = [0; 4];
        self.vel = [0.0; 3];
        self.yaw_rate = 0.0;
        self.pose.z = 0.0;
        self.note(now, why.to_owned());
    }

    /// A wall stopped the drone: it falls, as a real one would.
    pub fn crash(&mut self, now: Instant, why: &str) {
        self.collisions += 1;
        self.cut_motors(now, why);
    }

    /// Advances physics and timed events to `now`.
    pub fn step(&mut self, now: Instant) {
        self.timed_faults(now);
        let dt = now.saturating_duration_since(self.last_step).as_secs_f32();
        if dt <= 0.0 {
            return;
        }
        self.last_step = now;
        let motors = self.phase != Phase::Ground;
        self.battery = (self.battery
            - dt * if motors {
                self.cfg.drain_flying
            } else {
                self.cfg.drain_idle
            })
        .max(0.0);
        if motors {
            self.motor_time += dt;
        }
        if let Some((at, to)) = self.phase_done {
            if now >= at {
                self.phase_done = None;
                match self.phase {
                    Phase::TakingOff => {
                        self.phase = Phase::Flying;
                        self.pose.z = self.cfg.takeoff_height;
                        self.last_cmd = now;
                    }
                    Phase::Landing => {
                        self.phase = Phase::Ground;
                        self.pose.z = 0.0;
                        self.vel = [0.0; 3];
                        self.yaw_rate = 0.0;
                        self.note(now, "landed");
                    }
                    _ => {}
                }
                if let Some(to) = to {
                    self.reply(to, "ok");
                }
            }
        }
        if let Some(m) = self.maneuver {
            if now >= m.done_at {
                self.maneuver = None;
                if self.hits(self.pose, m.target) {
                    self.crash(now, "collision with a wall during a manoeuvre");
                    return;
                }
                self.pose = m.target;
                self.last_cmd = now;
                self.reply(m.reply_to, "ok");
            }
        }
        if self.phase == Phase::Flying {
            let before = self.pose;
            self.integrate(dt);
            if self.hits(before, self.pose) {
                let at = self.pose;
                self.pose = before;
                self.crash(
                    now,
                    &format!(
                        "collision with a wall at x {:.0} y {:.0} cm, yaw {:.0}°: motors cut",
                        at.x, at.y, at.yaw
                    ),
                );
                return;
            }
            if self.maneuver.is_none()
                && now.saturating_duration_since(self.last_cmd) >= self.cfg.auto_land_after
            {
                self.auto_lands += 1;
                self.begin_landing(now, None, "auto-land: 15 s without a command");
            }
            if self.battery <= 0.0 {
                self.begin_landing(now, None, "battery empty: landing");
            }
        }
    }

    pub(super) fn hits(&self, a: Pose, b: Pose) -> bool {
        self.collider.as_ref().is_some_and(|c| (c.0)(a, b))
    }

    /// First-order response to the sticks, then integration of the pose.
    pub(super) fn integrate(&mut self, dt: f32) {
        let k = 1.0 - (-dt / self.cfg.tau.max(1e-3)).exp();
        let target = [
            f32::from(self.rc[1]) * self.cfg.speed_per_stick,
            f32::from(self.rc[0]) * self.cfg.speed_per_stick,
            f32::from(self.rc[2]) * self.cfg.speed_per_stick,
        ];
        for (v, t) in self.vel.iter_mut().zip(target) {
            *v += (t - *v) * k;
        }
        let target_rate = f32::from(self.rc[3]) * self.cfg.yaw_rate_per_stick;
        let ky = 1.0 - (-dt / (self.cfg.tau * 0.5).max(1e-3)).exp();
        self.yaw_rate += (target_rate - self.yaw_rate) * ky;
        self.pose.yaw = wrap_deg(self.pose.yaw + self.yaw_rate * dt);
        let yaw = self.pose.yaw.to_radians();
        let (fwd, right, up) = (self.vel[0], self.vel[1], self.vel[2]);
        self.pose.x += (yaw.sin() * fwd + yaw.cos() * right) * dt;
        self.pose.y += (yaw.cos() * fwd - yaw.sin() * right) * dt;
        self.pose.x += self.cfg.drift_cm_s[0] * dt;
        self.pose.y += self.cfg.drift_cm_s[1] * dt;
        self.pose.z = (self.pose.z + up * dt).clamp(20.0, 1000.0);
    }
}
