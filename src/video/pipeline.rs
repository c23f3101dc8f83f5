//! Decode worker thread (in progress).
