//! Small numeric helpers used across the crate, written once: percentiles of timing samples and
//! angle wrapping.

/// The `p`-quantile (0..=1) of ascending `sorted` samples, nearest rank (`round((n-1) p)`, the
/// convention of every figure in docs/PERFORMANCE.md); `None` when empty.
pub fn percentile<T: Copy + Into<f64>>(sorted: &[T], p: f64) -> Option<f64> {
    rank(sorted.len(), p).map(|i| sorted[i].into())
}

/// The index of the `p`-quantile among `len` ascending samples (the rule of [`percentile`]), for
/// samples that are not `f64` (microsecond counts); `None` when `len` is 0.
pub fn rank(len: usize, p: f64) -> Option<usize> {
    (len > 0).then(|| ((len - 1) as f64 * p.clamp(0.0, 1.0)).round() as usize)
}

/// Sorts `v` ascending (floats by total order) and returns its `p`-quantile.
pub fn percentile_of(v: &mut [f64], p: f64) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    percentile(v, p)
}

/// Wraps degrees into (-180, 180].
pub fn wrap_deg(d: f32) -> f32 {
    let mut d = d % 360.0;
    if d <= -180.0 {
        d += 360.0;
    }
    if d > 180.0 {
        d -= 360.0;
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let v = [1u32, 2, 3, 4, 5, 6, 7, 8, 9, 10];
        assert_eq!(percentile(&v, 0.5), Some(6.0)); // round(4.5) = 5 -> 6 (ties away from zero)
        assert_eq!(percentile(&v, 0.0), Some(1.0));
        assert_eq!(percentile(&v, 1.0), Some(10.0));
        assert_eq!(percentile(&v, 0.99), Some(10.0));
        assert_eq!(percentile::<f64>(&[], 0.5), None);
        assert_eq!((rank(10, 0.5), rank(0, 0.5)), (Some(5), None));
        let mut f = vec![3.0, 1.0, 2.0];
        assert_eq!(percentile_of(&mut f, 0.5), Some(2.0));
    }

    #[test]
    fn angles_wrap_into_the_half_open_range() {
        for (d, w) in [
            (0.0, 0.0),
            (180.0, 180.0),
            (-180.0, 180.0),
            (190.0, -170.0),
            (-190.0, 170.0),
            (720.0, 0.0),
            (540.0, 180.0),
        ] {
            assert!(
                (wrap_deg(d) - w).abs() < 1e-4,
                "{d} -> {} (want {w})",
                wrap_deg(d)
            );
        }
    }
}
