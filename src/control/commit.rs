//! What the controller does with a prediction before steering by it: turn commitment and
//! confidence gating. Both are pure functions of the predictions they are fed (heading and the
//! binned head's confidence), so `fly`, `demo` and `sim-eval` share them through the `Flight`.
//!
//! - **Turn commitment**: a memoryless policy at a bend flips between "left" and "right" when
//!   the picture is ambiguous. Once a confident turn is decided, [`TurnCommit`] keeps its side
//!   until the heading error comes back near zero (the turn is done) or the confidence drops,
//!   and holds the last committed heading through a confident one-frame flip to the other side
//!   (at most `max_hold` predictions in a row, so a real change of mind wins).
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
