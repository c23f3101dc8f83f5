//! What leaves the drone and when: state lines, the send queue with the reply faults, timed
//! faults (reboots, battery collapse), the next deadline.

use super::*;

impl SimDrone {
    /// Reboots and battery collapses whose time has come.
    pub(super) fn timed_faults(&mut self, now: Instant) {
        let Some(t) = self.fault_time(now) else {
            return;
        };
        if let Some((at, pct)) = self.cfg.faults.battery_collapse {
            if t >= at && self.fault_counts.battery_collapses == 0 {
                self.fault_counts.battery_collapses += 1;
                self.battery = pct;
                self.note(now, format!("fault: battery collapsed to {pct} %"));
            }
        }
        while let Some(w) = self.cfg.faults.reboots.get(self.reboots_done).copied() {
            if t < w.at {
                break;
            }
            self.reboots_done += 1;
            self.fault_counts.reboots += 1;
            // Whatever was in the air falls; the fresh drone knows nothing of the client.
            self.cut_motors(
                now,
                &format!("fault: reboot, silent for {:.1} s", w.len.as_secs_f64()),
            );
            self.sdk_mode = false;
            self.client = None;
            self.streaming = false;
            self.state_port = self.cfg.state_port;
            self.video_port = self.cfg.video_port;
            self.out.clear();
            self.pending.clear();
            self.out.push_back(Output::VideoOff);
        }
    }

    /// Emits the state line when due, then everything queued.
    pub fn poll_output(&mut self, now: Instant) -> Option<Output> {
        self.step(now);
        if let (true, Some(c)) = (self.sdk_mode, self.client) {
            if now >= self.next_state {
                self.next_state = now.max(self.next_state + self.cfg.state_interval);
                if self.next_state <= now {
                    self.next_state = now + self.cfg.state_interval;
                }
                let t = self.fault_time(now);
                let loss = self.cfg.faults.state_loss;
                if self.cfg.faults.state_blacked_out(t) {
                    self.fault_counts.state_blacked_out += 1;
                } else if loss > 0.0 && self.fault_rng.gen_bool(loss) {
                    self.fault_counts.state_lost += 1;
                } else {
                    return Some(Output::State {
                        to: SocketAddr::new(c.ip(), self.state_port),
                        line: self.state_line(),
                    });
                }
            }
        }
        while let Some(o) = self.out.pop_front() {
            self.schedule(now, o);
        }
        match self.pending.front() {
            Some((at, _)) if *at <= now => self.pending.pop_front().map(|(_, o)| o),
            _ => None,
        }
    }

    /// Puts an output in the send queue at the time the reply faults give it.
    pub(super) fn schedule(&mut self, now: Instant, o: Output) {
        let f = &self.cfg.faults;
        let mut at = now;
        let mut copies = 1;
        if let Output::Reply { .. } = o {
            let (loss, dup, late, delay, late_by) = (
                f.reply_loss,
                f.reply_dup,
                f.reply_late,
                f.reply_delay,
                f.late_by(),
            );
            if loss > 0.0 && self.fault_rng.gen_bool(loss) {
                self.fault_counts.replies_lost += 1;
                return;
            }
            at += delay;
            if late > 0.0 && self.fault_rng.gen_bool(late) {
                self.fault_counts.replies_late += 1;
                at += late_by;
            }
            if dup > 0.0 && self.fault_rng.gen_bool(dup) {
                self.fault_counts.replies_duplicated += 1;
                copies = 2;
            }
        }
        for _ in 0..copies {
            if self.pending.len() >= MAX_PENDING {
                self.pending.pop_front();
            }
            let i = self.pending.partition_point(|(t, _)| *t <= at);
            self.pending.insert(i, (at, o.clone()));
        }
    }

    /// When [`SimDrone::poll_output`] should be called next.
    pub fn next_deadline(&self, now: Instant) -> Instant {
        let mut t = now + Duration::from_millis(50);
        if self.sdk_mode {
            t = t.min(self.next_state);
        }
        if let Some((at, _)) = self.phase_done {
            t = t.min(at);
        }
        if let Some(m) = self.maneuver {
            t = t.min(m.done_at);
        }
        if let Some((at, _)) = self.pending.front() {
            t = t.min(*at);
        }
        if let Some(e) = self.fault_epoch {
            let f = &self.cfg.faults;
            let events = f
                .reboots
                .iter()
                .flat_map(|w| [w.at, w.end()])
                .chain(f.battery_collapse.map(|(at, _)| at));
            for ev in events {
                let at = e + ev;
                if at > now {
                    t = t.min(at);
                }
            }
        }
        t.max(now)
    }
}
