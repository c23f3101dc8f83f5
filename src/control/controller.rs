//! Prediction -> `rc` yaw (pure).
//!
//! The network predicts the heading t of the way out in degrees (30..150, 90 = straight ahead).
//! The yaw error is e = 90 - t; e > 0 means the way out is right of the image centre, so the drone
//! turns clockwise (`rc` d > 0). The steps, each logged as a term:
//! 1. exponential smoothing of e over frames (`smoothing` = weight of the newest frame);
//! 2. deadband: |e| below `deadband_deg` counts as 0 (no hunting around straight ahead);
//! 3. proportional gain, `rc` units per degree;
//! 4. rate limit on the command, `rc` units per second (no jerks from one bad frame);
//! 5. clamp to ±`max_yaw`.
//!
//! Forward speed is constant (`forward`), lateral and vertical are 0, as in the paper's test;
//! with `slow_turn_deg` set it falls with the deadbanded error instead, to 0 at that error (the
//! drone turns in place where the way on lies far to a side).

use crate::time::Micros;

use serde::{Deserialize, Serialize};

use crate::tello::Rc;

/// Controller settings. Defaults and why:
/// - `gain` 1.0: a 30° error gives d = 30, about 30 °/s on a Tello, closing the error in ~1 s;
/// - `deadband_deg` 3°: below the network's typical error on straight corridors;
/// - `smoothing` 0.5: half the weight on the newest frame (~2 frames, 66 ms of memory at 30 fps);
/// - `max_rate` 300 units/s: full swing (−60 -> 60) in 0.4 s;
/// - `max_yaw` 60: keeps the turn rate within what the camera blurs little at;
/// - `forward` 20: slow, constant forward speed (the paper's test flew slowly through a door).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControllerConfig {
    /// `rc` yaw units per degree of error.
    pub gain: f32,
    /// Errors below this many degrees count as 0.
    pub deadband_deg: f32,
    /// Weight of the newest frame in the smoothing, 0 < s <= 1 (1 = no smoothing).
    pub smoothing: f32,
    /// Largest change of the yaw command per second.
    pub max_rate: f32,
    /// Largest |yaw command|.
    pub max_yaw: i8,
    /// Constant forward stick in Auto.
    pub forward: i8,
    /// Largest heading offset from straight ahead the model can express, degrees: headings
    /// are clamped to 90 ± this (the model contract's heading range; 60 for the paper).
    #[serde(default = "default_heading_range")]
    pub heading_range_deg: f32,
    /// Slow down in turns: the forward stick scales by `1 - |e| / slow_turn_deg` (at least 0)
    /// for the deadbanded error e; `None`: constant forward speed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slow_turn_deg: Option<f32>,
}

fn default_heading_range() -> f32 {
    60.0
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            gain: 1.0,
            deadband_deg: 3.0,
            smoothing: 0.5,
            max_rate: 300.0,
            max_yaw: 60,
            forward: 20,
            heading_range_deg: default_heading_range(),
            slow_turn_deg: None,
        }
    }
}

impl ControllerConfig {
    /// Checks the values make sense.
    pub fn validate(&self) -> Result<(), String> {
        let finite = [self.gain, self.deadband_deg, self.smoothing, self.max_rate]
            .iter()
            .all(|v| v.is_finite());
        if !finite {
            return Err("controller parameters must be finite".into());
        }
        if !(0.0..=10.0).contains(&self.gain) {
            return Err(format!("gain {} outside 0..=10", self.gain));
        }
        if !(0.0..=60.0).contains(&self.deadband_deg) {
            return Err(format!(
                "deadband {} outside 0..=60 degrees",
                self.deadband_deg
            ));
        }
        if !(self.smoothing > 0.0 && self.smoothing <= 1.0) {
            return Err(format!("smoothing {} outside (0, 1]", self.smoothing));
        }
        if self.max_rate <= 0.0 {
            return Err("max rate must be positive".into());
        }
        if let Some(d) = self.slow_turn_deg {
            if !(d.is_finite() && d > 0.0 && d <= 180.0) {
                return Err(format!("slow-turn error {d} outside (0, 180] degrees"));
            }
        }
        if !(0..=100).contains(&self.max_yaw) || !(-100..=100).contains(&self.forward) {
            return Err("max yaw must be 0..=100 and forward -100..=100".into());
        }
        Ok(())
    }
}

/// Every intermediate value of one update, for the flight log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControlTerms {
    /// Predicted heading, degrees.
    pub heading_deg: f32,
    /// Raw error 90 - t.
    pub error_deg: f32,
    /// After smoothing.
    pub smoothed_deg: f32,
    /// After the deadband.
    pub deadbanded_deg: f32,
    /// Gain applied.
    pub p_term: f32,
    /// After rate limit and clamp.
    pub yaw: f32,
}

/// The controller's memory between frames.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    smoothed: Option<f32>,
    out: f32,
    last: Option<Micros>,
}

impl Controller {
    /// A controller at rest.
    pub fn new(cfg: ControllerConfig) -> Controller {
        Controller {
            cfg,
            smoothed: None,
            out: 0.0,
            last: None,
        }
    }

    /// Settings.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Changes the forward stick (speed keys).
    pub fn set_forward(&mut self, forward: i8) {
        self.cfg.forward = forward.clamp(-100, 100);
    }

    /// Forgets history (on leaving Auto, after a stall): the next frame starts from 0.
    pub fn reset(&mut self) {
        self.smoothed = None;
        self.out = 0.0;
        self.last = None;
    }

    /// One prediction (heading in degrees, its frame's time) -> `rc` and the terms.
    pub fn update(&mut self, heading_deg: f32, frame_time: Micros) -> (Rc, ControlTerms) {
        let t = if heading_deg.is_finite() {
            let r = self.cfg.heading_range_deg.clamp(0.0, 180.0);
            heading_deg.clamp(90.0 - r, 90.0 + r)
        } else {
            90.0
        };
        let error = 90.0 - t;
        let s = self.cfg.smoothing.clamp(f32::MIN_POSITIVE, 1.0);
        let smoothed = match self.smoothed {
            Some(prev) => prev + s * (error - prev),
            None => error,
        };
        self.smoothed = Some(smoothed);
        let deadbanded = if smoothed.abs() < self.cfg.deadband_deg {
            0.0
        } else {
            smoothed
        };
        let p = self.cfg.gain * deadbanded;
        let dt = self.last.map_or(0.0, |l| {
            frame_time.saturating_duration_since(l).as_secs_f32()
        });
        // The first frame after a reset may move at most one frame's worth (33 ms).
        let dt = if self.last.is_none() { 1.0 / 30.0 } else { dt };
        self.last = Some(frame_time);
        let step = self.cfg.max_rate * dt;
        let limited = self.out + (p - self.out).clamp(-step, step);
        let max = f32::from(self.cfg.max_yaw);
        self.out = limited.clamp(-max, max);
        let forward = forward_in_turn(self.cfg.forward, deadbanded, self.cfg.slow_turn_deg);
        let rc = Rc::saturating(0, forward, 0, self.out.round() as i32);
        let terms = ControlTerms {
            heading_deg: t,
            error_deg: error,
            smoothed_deg: smoothed,
            deadbanded_deg: deadbanded,
            p_term: p,
            yaw: self.out,
        };
        (rc, terms)
    }
}

/// The forward stick for a (deadbanded) error: `forward` itself, or with `slow_turn_deg` scaled
/// down linearly to 0 at that error.
fn forward_in_turn(forward: i8, error_deg: f32, slow_turn_deg: Option<f32>) -> i32 {
    let f = i32::from(forward);
    match slow_turn_deg {
        Some(d) if d > 0.0 && error_deg.is_finite() => {
            let k = (1.0 - error_deg.abs() / d).clamp(0.0, 1.0);
            (f as f32 * k).round() as i32
        }
        _ => f,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::time::Duration;

    fn run(c: &mut Controller, t: f32, frames: u32) -> Rc {
        let t0 = Micros::ZERO;
        let mut rc = Rc::HOVER;
        for i in 0..frames {
            rc = c.update(t, t0 + Duration::from_millis(33 * u64::from(i))).0;
        }
        rc
    }

    #[test]
    fn way_out_on_the_right_turns_clockwise() {
        let mut c = Controller::new(ControllerConfig::default());
        // t = 60°: the way out lies 30° right of centre -> positive d.
        let rc = run(&mut c, 60.0, 30);
        assert_eq!(rc.d.get(), 30);
        assert_eq!(rc.b.get(), 20, "constant forward speed");
        assert_eq!((rc.a.get(), rc.c.get()), (0, 0));
        let mut c = Controller::new(ControllerConfig::default());
        assert_eq!(run(&mut c, 130.0, 30).d.get(), -40);
    }

    #[test]
    fn a_target_left_of_the_picture_steers_a_bins_model_left() {
        use crate::model::arch::{HeadingMap, BINS25};
        let map = HeadingMap::new(BINS25);
        // The way on 30° left of the picture's centre (bearing -30°, + = right): the label
        // heading is 90 - (-30) = 120°, and a network that learned it puts its mass there.
        let probs = map.target(90.0 - (-30.0));
        let h = map.decode(&probs).unwrap();
        assert!(h.heading_deg > 115.0, "{h:?}");
        let mut c = Controller::new(ControllerConfig {
            heading_range_deg: 60.0,
            ..ControllerConfig::default()
        });
        assert!(
            run(&mut c, h.heading_deg as f32, 30).d.get() < 0,
            "turn left"
        );
        // And to the right, the other way.
        let h = map.decode(&map.target(90.0 - 30.0)).unwrap();
        let mut c = Controller::new(ControllerConfig::default());
        assert!(
            run(&mut c, h.heading_deg as f32, 30).d.get() > 0,
            "turn right"
        );
    }

    #[test]
    fn a_wider_head_is_not_clipped_at_60_degrees() {
        let mut c = Controller::new(ControllerConfig {
            heading_range_deg: 80.0,
            gain: 1.0,
            max_yaw: 100,
            ..ControllerConfig::default()
        });
        // 80° to the right: with the paper's ±60° clamp this would read as 60°.
        assert_eq!(run(&mut c, 10.0, 60).d.get(), 80);
    }

    #[test]
    fn slow_turns_scale_the_forward_speed_by_the_error() {
        let cfg = ControllerConfig {
            forward: 30,
            slow_turn_deg: Some(60.0),
            ..ControllerConfig::default()
        };
        // Straight on: full speed; 30° off: half; 60° off (the way far to a side): in place.
        assert_eq!(run(&mut Controller::new(cfg), 90.0, 30).b.get(), 30);
        assert_eq!(run(&mut Controller::new(cfg), 60.0, 30).b.get(), 15);
        assert_eq!(run(&mut Controller::new(cfg), 150.0, 30).b.get(), 0);
        // Within the deadband the speed stays whole; without the setting it never changes.
        assert_eq!(run(&mut Controller::new(cfg), 88.0, 30).b.get(), 30);
        let plain = ControllerConfig {
            slow_turn_deg: None,
            ..cfg
        };
        assert_eq!(run(&mut Controller::new(plain), 150.0, 30).b.get(), 30);
        assert!(ControllerConfig {
            slow_turn_deg: Some(0.0),
            ..cfg
        }
        .validate()
        .is_err());
    }

    #[test]
    fn deadband_and_clamp() {
        let mut c = Controller::new(ControllerConfig::default());
        assert_eq!(run(&mut c, 88.0, 30).d.get(), 0);
        let mut c = Controller::new(ControllerConfig {
            gain: 5.0,
            ..ControllerConfig::default()
        });
        assert_eq!(run(&mut c, 30.0, 60).d.get(), 60);
    }

    #[test]
    fn rate_limit_spreads_a_jump() {
        let mut c = Controller::new(ControllerConfig {
            smoothing: 1.0,
            ..ControllerConfig::default()
        });
        let t0 = Micros::ZERO;
        let (rc, _) = c.update(30.0, t0);
        assert!(rc.d.get() <= 10, "first frame moves at most 300/s * 33 ms");
        let (rc, _) = c.update(30.0, t0 + Duration::from_millis(100));
        assert!(rc.d.get() <= 40);
    }

    proptest! {
        #[test]
        fn output_always_in_range(heads in proptest::collection::vec(any::<f32>(), 1..50),
                                  gain in 0.0f32..10.0, fwd in -100i8..=100, max_yaw in 0i8..=100) {
            let cfg = ControllerConfig { gain, forward: fwd, max_yaw, ..ControllerConfig::default() };
            let mut c = Controller::new(cfg);
            let t0 = Micros::ZERO;
            for (i, h) in heads.iter().enumerate() {
                let (rc, terms) = c.update(*h, t0 + Duration::from_millis(33 * i as u64));
                for v in rc.values() {
                    prop_assert!((-100..=100).contains(&v));
                }
                prop_assert!(rc.d.get().unsigned_abs() <= max_yaw.unsigned_abs());
                prop_assert!(terms.yaw.is_finite());
            }
        }
    }
}
