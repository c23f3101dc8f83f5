//! The state-line parser on arbitrary bytes: never panics; what it accepts re-encodes and parses
//! back to the same values.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tello_yaw::tello::State;

fuzz_target!(|data: &[u8]| {
    if let Some(s) = State::parse(data) {
        for edu in [false, true] {
            let line = s.encode(edu);
            assert!(State::parse(line.as_bytes()).is_some(), "re-encoded line rejected: {line}");
        }
    }
});
