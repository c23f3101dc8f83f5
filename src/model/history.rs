//! The pictures of the last seconds, for a model whose input stacks several
//! ([`InputGeometry::frames`] > 1): each new picture is pushed with its time, and the input is
//! the newest picture with, below it, the one taken `k * frame_gap_s` before for each further
//! k (pure; the flight pipeline, `replay` and `sim-eval` keep one each).
//!
//! The k-th earlier picture is the newest one taken at or before `now - k * gap`; until the
//! history reaches that far back (the first second of a flight) it is the oldest one held, so
//! a fresh history gives the current picture repeated.

use std::collections::VecDeque;

use super::arch::InputGeometry;

/// Timed pictures of one geometry, as much of the past as its stack needs.
#[derive(Debug, Clone)]
pub struct PictureHistory {
    geometry: InputGeometry,
    /// (time in µs, one picture's RGB24), oldest first.
    held: VecDeque<(u64, Vec<u8>)>,
}

impl PictureHistory {
    /// An empty history for inputs of geometry `g`.
    pub fn new(g: InputGeometry) -> Self {
        Self {
            geometry: g,
            held: VecDeque::new(),
        }
    }

    /// Bytes of one picture (not the stack).
    pub fn picture_len(&self) -> usize {
        self.geometry.width * self.geometry.height * 3
    }

    /// How far back the stack reaches, µs.
    fn span_us(&self) -> u64 {
        let g = &self.geometry;
        let s = g.frame_gap_s.max(0.0) * (g.frames().saturating_sub(1)) as f64;
        (s * 1e6) as u64
    }

    /// Adds the picture taken at `t_us` (times must not go back: an older one than the newest
    /// held starts the history again) and returns the input for it: `frames` pictures stacked
    /// as rows, this one first (a one-picture geometry: the picture itself, not copied).
    /// `None` if `rgb` is not one picture of the geometry.
    pub fn push(&mut self, t_us: u64, rgb: Vec<u8>) -> Option<Vec<u8>> {
        if rgb.len() != self.picture_len() {
            return None;
        }
        if self.geometry.frames() == 1 {
            return Some(rgb);
        }
        if self.held.back().is_some_and(|(t, _)| *t > t_us) {
            self.held.clear();
        }
        let mut out = Vec::with_capacity(self.geometry.rgb_len());
        out.extend_from_slice(&rgb);
        self.held.push_back((t_us, rgb));
        // Keep the newest picture at or before the stack's reach, and everything after it.
        let reach = t_us.saturating_sub(self.span_us());
        while self.held.len() > 1 && self.held[1].0 <= reach {
            self.held.pop_front();
        }
        let gap = (self.geometry.frame_gap_s.max(0.0) * 1e6) as u64;
        for k in 1..self.geometry.frames() {
            let at = t_us.saturating_sub(gap.saturating_mul(k as u64));
            // Newest at or before `at`, else the oldest held (never empty: this one is in it).
            let pick = self
                .held
                .iter()
                .rev()
                .find(|(t, _)| *t <= at)
                .or_else(|| self.held.front());
            if let Some((_, p)) = pick {
                out.extend_from_slice(p);
            }
        }
        Some(out)
    }

    /// Forgets every picture (a new flight, a gap in the video).
    pub fn clear(&mut self) {
        self.held.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry(frames: usize, gap: f64) -> InputGeometry {
        InputGeometry {
            frames,
            frame_gap_s: gap,
            ..InputGeometry::full_frame(2, 1)
        }
    }

    /// A 2x1 picture whose bytes are all `v`.
    fn pic(v: u8) -> Vec<u8> {
        vec![v; 6]
    }

    #[test]
    fn the_stack_holds_the_picture_a_gap_before() {
        let mut h = PictureHistory::new(geometry(2, 1.0));
        // 10 pictures a second, valued by their time in tenths.
        let mut last = Vec::new();
        for k in 0..30u8 {
            last = h.push(u64::from(k) * 100_000, pic(k)).unwrap();
        }
        // At 2.9 s: the current picture, then the one of 1.9 s.
        assert_eq!(last, [pic(29), pic(19)].concat());
        // Only what the stack needs is held: 1.9 s to 2.9 s.
        assert!(h.held.len() <= 12, "{}", h.held.len());
    }

    #[test]
    fn a_fresh_history_repeats_the_oldest_picture() {
        let mut h = PictureHistory::new(geometry(3, 0.5));
        assert_eq!(
            h.push(0, pic(1)).unwrap(),
            [pic(1), pic(1), pic(1)].concat()
        );
        assert_eq!(
            h.push(600_000, pic(2)).unwrap(),
            [pic(2), pic(1), pic(1)].concat()
        );
        // Time going back (a new flight, a replay from the start) starts again.
        assert_eq!(
            h.push(0, pic(3)).unwrap(),
            [pic(3), pic(3), pic(3)].concat()
        );
    }

    #[test]
    fn one_frame_passes_through_and_bad_pictures_are_refused() {
        let mut h = PictureHistory::new(geometry(1, 0.0));
        assert_eq!(h.push(5, pic(7)).unwrap(), pic(7));
        assert!(h.push(6, vec![0u8; 5]).is_none());
    }
}
