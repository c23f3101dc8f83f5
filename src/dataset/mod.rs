//! 360° dataset (in progress).
