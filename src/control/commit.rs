//! What the controller does with a prediction before steering by it: turn commitment and
//! confidence gating. Both are pure functions of the predictions they are fed (heading and the
//! binned head's confidence), so `fly`, `demo` and `sim-eval` share them through the `Flight`.
//!
//! - **Turn commitment**: a memoryless policy at a bend flips between "left" and "right" when
//!   the picture is ambiguous. Once a confident turn is decided, [`TurnCommit`] keeps its side
//!   until the heading error comes back near zero (the turn is done) or the confidence drops,
//!   and holds the last committed heading through a confident one-frame flip to the other side
//!   (at most `max_hold` predictions in a row, so a real change of mind wins).
//! - **Heading memory**: one picture of a wall at close range does not tell which side the way
//!   on is; the drone's yaw (from its state line) does remember where it was. [`HeadingMemory`]
//!   keeps the world direction of the way on from the last confident prediction that saw it
//!   inside the picture, and while the network is unsure steers toward that direction
//!   instead of by the unsure prediction.
//! - **Way memory**: [`WayMemory`] keeps the point where the way on was last seen inside the
//!   picture on the drone's dead reckoning (yaw and speed), and while that point lies beyond
//!   the picture's edge turns the drone to that edge.
//! - **Confidence gating**: below a threshold (chosen on validation data, stored in the
//!   sidecar), [`gate`] stops forward motion and yaws toward the more likely side until the
//!   confidence returns.

use serde::{Deserialize, Serialize};

/// Settings of [`TurnCommit`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CommitConfig {
    /// A turn is decided at this confidence or above.
    pub min_confidence: f32,
    /// ... and at least this heading error, degrees.
    pub min_turn_deg: f32,
    /// The turn is done when the error on the committed side falls below this, degrees.
    pub release_deg: f32,
    /// At most this many predictions in a row are overruled.
    pub max_hold: u32,
}

impl Default for CommitConfig {
    fn default() -> Self {
        Self {
            min_confidence: 0.6,
            min_turn_deg: 15.0,
            release_deg: 5.0,
            max_hold: 15,
        }
    }
}

/// Which way a turn goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Side {
    /// Heading above 90°: the way on is left of centre.
    Left,
    /// Heading below 90°.
    Right,
}

impl Side {
    fn of(heading_deg: f32) -> Option<Side> {
        if heading_deg > 90.0 {
            Some(Side::Left)
        } else if heading_deg < 90.0 {
            Some(Side::Right)
        } else {
            None
        }
    }
}

/// Turn commitment's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TurnCommit {
    cfg: Option<CommitConfig>,
    committed: Option<(Side, f32)>,
    held: u32,
    overruled: u64,
}

impl TurnCommit {
    /// Commitment with `cfg`; `None` passes every heading through (memoryless).
    pub fn new(cfg: Option<CommitConfig>) -> Self {
        Self {
            cfg,
            ..Self::default()
        }
    }

    /// The heading to steer by for a prediction of `heading_deg` with `confidence`.
    pub fn update(&mut self, heading_deg: f32, confidence: Option<f32>) -> f32 {
        let Some(cfg) = self.cfg else {
            return heading_deg;
        };
        let err = (heading_deg - 90.0).abs();
        let confident = confidence.is_some_and(|c| c >= cfg.min_confidence);
        let side = Side::of(heading_deg);
        match self.committed {
            Some((s, last)) if confident && side != Some(s) && err >= cfg.release_deg => {
                // A confident flip to the other side: hold the turn, a few frames at most.
                if self.held < cfg.max_hold {
                    self.held += 1;
                    self.overruled += 1;
                    return last;
                }
                self.committed =
                    (err >= cfg.min_turn_deg).then(|| (side.unwrap_or(s), heading_deg));
                self.held = 0;
                heading_deg
            }
            Some((s, _)) if !confident || err < cfg.release_deg => {
                // Confidence gone or the turn done: memoryless again (and maybe a new turn).
                let _ = s;
                self.committed = None;
                self.held = 0;
                self.maybe_commit(cfg, heading_deg, confident, side, err);
                heading_deg
            }
            Some((s, _)) => {
                self.committed = Some((s, heading_deg));
                self.held = 0;
                heading_deg
            }
            None => {
                self.maybe_commit(cfg, heading_deg, confident, side, err);
                heading_deg
            }
        }
    }

    fn maybe_commit(
        &mut self,
        cfg: CommitConfig,
        heading_deg: f32,
        confident: bool,
        side: Option<Side>,
        err: f32,
    ) {
        if let (true, Some(s)) = (confident && err >= cfg.min_turn_deg, side) {
            self.committed = Some((s, heading_deg));
        }
    }

    /// The side committed to, if any.
    pub fn committed(&self) -> Option<Side> {
        self.committed.map(|c| c.0)
    }

    /// Predictions overruled so far.
    pub fn overruled(&self) -> u64 {
        self.overruled
    }
}

/// Settings of [`HeadingMemory`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MemoryConfig {
    /// A prediction is remembered at this confidence or above ...
    pub remember_confidence: f32,
    /// ... with the way on at most this far from the picture's centre, degrees.
    pub remember_within_deg: f32,
    /// Below this confidence the memory steers.
    pub recall_below: f32,
    /// A memory older than this is forgotten, microseconds.
    pub max_age_us: u64,
}

impl Default for MemoryConfig {
    fn default() -> Self {
        Self {
            remember_confidence: 0.85,
            remember_within_deg: 30.0,
            recall_below: 0.6,
            max_age_us: 5_000_000,
        }
    }
}

/// The heading memory's state: the world direction of the way on (degrees, the drone's yaw
/// frame: clockwise positive) and when it was seen.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadingMemory {
    cfg: Option<MemoryConfig>,
    way: Option<(f32, u64)>,
    recalled: u64,
}

impl HeadingMemory {
    /// Memory with `cfg`; `None` passes every heading through (memoryless).
    pub fn new(cfg: Option<MemoryConfig>) -> Self {
        Self {
            cfg,
            ..Self::default()
        }
    }

    /// The heading to steer by for a prediction of `heading_deg` (90 = straight on, above 90
    /// = left) with `confidence`, the drone at `yaw_deg` at `now_us`. Without a yaw or a
    /// confidence the prediction passes through.
    pub fn update(
        &mut self,
        heading_deg: f32,
        confidence: Option<f32>,
        yaw_deg: Option<f32>,
        now_us: u64,
    ) -> f32 {
        let (Some(cfg), Some(c), Some(yaw)) = (self.cfg, confidence, yaw_deg) else {
            return heading_deg;
        };
        // Right of the picture's centre is clockwise, as the yaw counts.
        let bearing = 90.0 - heading_deg;
        if c >= cfg.remember_confidence && bearing.abs() <= cfg.remember_within_deg {
            self.way = Some((crate::numeric::wrap_deg(yaw + bearing), now_us));
            return heading_deg;
        }
        match self.way {
            Some((way, at))
                if c < cfg.recall_below && now_us.saturating_sub(at) <= cfg.max_age_us =>
            {
                self.recalled += 1;
                90.0 - crate::numeric::wrap_deg(way - yaw).clamp(-60.0, 60.0)
            }
            _ => heading_deg,
        }
    }

    /// Predictions the memory steered instead of.
    pub fn recalled(&self) -> u64 {
        self.recalled
    }
}

/// Settings of [`WayMemory`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WayConfig {
    /// A prediction is remembered at this confidence or above ...
    pub remember_confidence: f32,
    /// ... with the way on at most this far from the picture's centre, degrees.
    pub remember_within_deg: f32,
    /// How far ahead the remembered point lies, cm (the labels' target range).
    pub range_cm: f32,
    /// The picture's half field of view, degrees: beyond it the memory steers, to it.
    pub edge_deg: f32,
    /// A point older than this is forgotten, microseconds.
    pub max_age_us: u64,
    /// A point closer than this is passed and forgotten, cm.
    pub min_dist_cm: f32,
}

impl WayConfig {
    /// The memory for a model whose labels aim `range_cm` ahead and whose picture spans
    /// `view_fov_deg` across: the point where the labels' target lies, the edge at the
    /// picture's.
    pub fn for_view(self, range_cm: f32, view_fov_deg: f64) -> Self {
        Self {
            range_cm,
            edge_deg: (view_fov_deg / 2.0) as f32,
            ..self
        }
    }
}

impl Default for WayConfig {
    fn default() -> Self {
        Self {
            remember_confidence: 0.6,
            remember_within_deg: 30.0,
            range_cm: 75.0,
            edge_deg: 35.0,
            max_age_us: 3_000_000,
            min_dist_cm: 15.0,
        }
    }
}

/// Where the way on was last seen, as a point on the drone's own dead reckoning (its yaw and
/// its forward and sideways speed from the state line): a drone flying past a door in a side
/// wall sees the door's bearing grow beyond the picture's edge with no turn at all, which a
/// remembered direction ([`HeadingMemory`]) cannot follow. While the point lies beyond the
/// edge the drone turns to the edge on its side, whatever the network says; once the point is
/// back inside the picture (or passed, or old) the network steers again.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WayMemory {
    cfg: Option<WayConfig>,
    /// The dead-reckoned position, cm (x along yaw 90°, y along yaw 0°), and when.
    at: Option<([f32; 2], u64)>,
    /// The remembered point and when it was seen.
    point: Option<([f32; 2], u64)>,
    recalled: u64,
}

/// The unit vector of a yaw (degrees, clockwise from the y axis), as the simulator moves.
fn along(yaw_deg: f32) -> [f32; 2] {
    let r = yaw_deg.to_radians();
    [r.sin(), r.cos()]
}

impl WayMemory {
    /// Memory with `cfg`; `None` passes every heading through.
    pub fn new(cfg: Option<WayConfig>) -> Self {
        Self {
            cfg,
            ..Self::default()
        }
    }

    /// The heading to steer by for a prediction of `heading_deg` (90 = straight on, above 90 =
    /// left) with `confidence`, the drone at `yaw_deg` moving at `speed_cm_s` (forward,
    /// rightward) at `now_us`. Without a yaw or a speed the prediction passes through.
    pub fn update(
        &mut self,
        heading_deg: f32,
        confidence: Option<f32>,
        yaw_deg: Option<f32>,
        speed_cm_s: Option<(f32, f32)>,
        now_us: u64,
    ) -> f32 {
        let (Some(cfg), Some(yaw), Some((fwd, right))) = (self.cfg, yaw_deg, speed_cm_s) else {
            return heading_deg;
        };
        let (f, r) = (along(yaw), along(yaw + 90.0));
        let pos = match self.at {
            Some((p, t)) => {
                let dt = (now_us.saturating_sub(t) as f32 / 1e6).min(0.5);
                [
                    p[0] + (f[0] * fwd + r[0] * right) * dt,
                    p[1] + (f[1] * fwd + r[1] * right) * dt,
                ]
            }
            None => [0.0, 0.0],
        };
        self.at = Some((pos, now_us));
        if let Some((w, seen)) = self.point {
            let d = [w[0] - pos[0], w[1] - pos[1]];
            let far = d[0].hypot(d[1]) >= cfg.min_dist_cm;
            if !far || now_us.saturating_sub(seen) > cfg.max_age_us {
                self.point = None;
            } else {
                // Clockwise from the drone's nose, as the yaw counts: right is positive.
                let rb = crate::numeric::wrap_deg(d[0].atan2(d[1]).to_degrees() - yaw);
                if rb.abs() > cfg.edge_deg {
                    self.recalled += 1;
                    return 90.0 - cfg.edge_deg.copysign(rb);
                }
            }
        }
        let bearing = 90.0 - heading_deg;
        if confidence.is_some_and(|c| c >= cfg.remember_confidence)
            && bearing.abs() <= cfg.remember_within_deg
        {
            let u = along(yaw + bearing);
            self.point = Some((
                [pos[0] + u[0] * cfg.range_cm, pos[1] + u[1] * cfg.range_cm],
                now_us,
            ));
        }
        heading_deg
    }

    /// Predictions the memory steered instead of.
    pub fn recalled(&self) -> u64 {
        self.recalled
    }
}

/// What the gate decides for one prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gated {
    /// The heading to steer by.
    pub heading_deg: f32,
    /// Whether forward motion stops (confidence below the threshold).
    pub hold_forward: bool,
}

/// Confidence gating: below `threshold`, stop forward motion and turn toward the more likely
/// side at `search_deg` from straight ahead; at or above it (or without a confidence, as from a
/// regression head), pass the heading through.
pub fn gate(
    heading_deg: f32,
    confidence: Option<f32>,
    threshold: Option<f32>,
    search_deg: f32,
) -> Gated {
    match (confidence, threshold) {
        (Some(c), Some(t)) if c < t => {
            let dir = if heading_deg >= 90.0 { 1.0 } else { -1.0 };
            Gated {
                heading_deg: 90.0 + dir * search_deg,
                hold_forward: true,
            }
        }
        _ => Gated {
            heading_deg,
            hold_forward: false,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drone flying straight on (yaw 0) at 30 cm/s, fed a prediction every 100 ms.
    fn fly_past(m: &mut WayMemory, from_s: f32, to_s: f32, heading: f32, c: f32) -> Vec<f32> {
        let mut out = Vec::new();
        let mut t = from_s;
        while t < to_s - 1e-3 {
            out.push(m.update(
                heading,
                Some(c),
                Some(0.0),
                Some((30.0, 0.0)),
                (t * 1e6) as u64,
            ));
            t += 0.1;
        }
        out
    }

    #[test]
    fn the_way_memory_turns_to_the_edge_once_the_way_seen_lies_beyond_it() {
        let mut m = WayMemory::new(Some(WayConfig::default()));
        // Seen 20° to the left (heading 110), confidently: passes through.
        assert_eq!(fly_past(&mut m, 0.0, 0.1, 110.0, 0.9), vec![110.0]);
        // Then an unsure "straight on": the point (75 cm at 20° left) drifts to the left
        // edge as the drone flies on; beyond 35° (after ~1.1 s) the drone turns to the edge.
        let h = fly_past(&mut m, 0.1, 2.0, 90.0, 0.3);
        assert!(h[..9].iter().all(|&h| h == 90.0), "{h:?}");
        assert!(h[12..].iter().all(|&h| h == 125.0), "{h:?}");
        assert!(m.recalled() >= 7);
        // Passed (closer than 15 cm) or old, the point is forgotten.
        let h = fly_past(&mut m, 2.0, 6.0, 90.0, 0.3);
        assert_eq!(h.last(), Some(&90.0));
    }

    #[test]
    fn the_way_memory_follows_the_latest_confident_view_and_needs_a_speed() {
        let mut m = WayMemory::new(Some(WayConfig::default()));
        fly_past(&mut m, 0.0, 0.1, 110.0, 0.9);
        // A confident straight on replaces the point: nothing to recall.
        let h = fly_past(&mut m, 0.1, 2.0, 90.0, 0.9);
        assert!(h.iter().all(|&h| h == 90.0), "{h:?}");
        assert_eq!(m.recalled(), 0);
        // Without a speed (or a yaw, or settings) every prediction passes through.
        let mut m = WayMemory::new(Some(WayConfig::default()));
        assert_eq!(m.update(110.0, Some(0.9), Some(0.0), None, 0), 110.0);
        assert_eq!(
            WayMemory::new(None).update(50.0, Some(0.9), Some(0.0), Some((30.0, 0.0)), 0),
            50.0
        );
        // Right of the nose is clockwise: a way seen 20° right turns the drone right.
        let mut m = WayMemory::new(Some(WayConfig::default()));
        fly_past(&mut m, 0.0, 0.1, 70.0, 0.9);
        let h = fly_past(&mut m, 0.1, 2.0, 90.0, 0.3);
        assert_eq!(h.last(), Some(&55.0));
    }

    #[test]
    fn heading_memory_steers_back_to_the_way_last_seen_while_the_network_is_unsure() {
        let mut m = HeadingMemory::new(Some(MemoryConfig::default()));
        // Off, without a yaw or a confidence: pass through.
        assert_eq!(
            HeadingMemory::new(None).update(150.0, Some(0.1), Some(0.0), 0),
            150.0
        );
        assert_eq!(m.update(150.0, Some(0.1), None, 0), 150.0);
        // Facing yaw 10°, the way on 20° right of centre (heading 70): remembered at yaw 30°.
        assert_eq!(m.update(70.0, Some(0.9), Some(10.0), 0), 70.0);
        // Confident turns pass through, the memory stays.
        assert_eq!(m.update(140.0, Some(0.8), Some(-40.0), 1_000_000), 140.0);
        assert_eq!(m.recalled(), 0);
        // Now at yaw -40° and unsure (it says far left): the way is 70° right, steer right at
        // the range's edge (60° right: heading 30).
        assert_eq!(m.update(150.0, Some(0.4), Some(-40.0), 2_000_000), 30.0);
        // At yaw 20°: the way is 10° right, heading 80.
        let h = m.update(150.0, Some(0.4), Some(20.0), 2_500_000);
        assert!((h - 80.0).abs() < 1e-4, "{h}");
        assert_eq!(m.recalled(), 2);
        // Across the ±180° seam: remembered at 170°, the drone at -170° (20° clockwise of it),
        // the way is 20° to the left.
        let mut m = HeadingMemory::new(Some(MemoryConfig::default()));
        m.update(90.0, Some(0.95), Some(170.0), 0);
        let h = m.update(40.0, Some(0.3), Some(-170.0), 100_000);
        assert!((h - 110.0).abs() < 1e-3, "{h}");
        // Too old: forgotten.
        assert_eq!(m.update(40.0, Some(0.3), Some(-170.0), 6_000_000), 40.0);
    }

    #[test]
    fn memoryless_without_a_config() {
        let mut c = TurnCommit::new(None);
        assert_eq!(c.update(140.0, Some(0.9)), 140.0);
        assert_eq!(c.update(40.0, Some(0.9)), 40.0);
    }

    #[test]
    fn a_confident_turn_survives_a_one_frame_flip_and_ends_when_the_error_crosses_zero() {
        let mut c = TurnCommit::new(Some(CommitConfig::default()));
        assert_eq!(c.update(130.0, Some(0.8)), 130.0);
        assert_eq!(c.committed(), Some(Side::Left));
        // One confident frame to the right: overruled, the last left heading is kept.
        assert_eq!(c.update(50.0, Some(0.7)), 130.0);
        assert_eq!(c.overruled(), 1);
        // Back left, the turn goes on and winds down.
        assert_eq!(c.update(110.0, Some(0.8)), 110.0);
        assert_eq!(c.update(93.0, Some(0.8)), 93.0);
        assert_eq!(c.committed(), None, "error below 5°: the turn is done");
        // Now a right turn is free to start.
        assert_eq!(c.update(60.0, Some(0.8)), 60.0);
        assert_eq!(c.committed(), Some(Side::Right));
    }

    #[test]
    fn low_confidence_releases_and_a_persistent_flip_wins_after_max_hold() {
        let mut c = TurnCommit::new(Some(CommitConfig {
            max_hold: 3,
            ..CommitConfig::default()
        }));
        c.update(130.0, Some(0.8));
        assert_eq!(c.update(60.0, Some(0.3)), 60.0, "unsure: not overruled");
        assert_eq!(c.committed(), None);
        c.update(130.0, Some(0.8));
        for _ in 0..3 {
            assert_eq!(c.update(50.0, Some(0.9)), 130.0);
        }
        assert_eq!(c.update(50.0, Some(0.9)), 50.0, "the network insists");
        assert_eq!(c.committed(), Some(Side::Right));
        // A regression head (no confidence) never commits.
        let mut r = TurnCommit::new(Some(CommitConfig::default()));
        r.update(140.0, None);
        assert_eq!(r.committed(), None);
    }

    #[test]
    fn the_gate_stops_and_searches_toward_the_likelier_side() {
        let g = gate(100.0, Some(0.2), Some(0.4), 30.0);
        assert!(g.hold_forward);
        assert_eq!(g.heading_deg, 120.0);
        let g = gate(70.0, Some(0.2), Some(0.4), 30.0);
        assert_eq!(g.heading_deg, 60.0);
        let g = gate(70.0, Some(0.5), Some(0.4), 30.0);
        assert_eq!((g.heading_deg, g.hold_forward), (70.0, false));
        assert!(!gate(70.0, None, Some(0.4), 30.0).hold_forward);
        assert!(!gate(70.0, Some(0.1), None, 30.0).hold_forward);
    }
}
