//! Recording and replay (in progress).
