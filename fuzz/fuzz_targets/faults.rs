//! The `--faults` spec parser: never panics; an accepted spec prints and parses back equal.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tello_yaw::sim::FaultSpec;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(f) = FaultSpec::parse(text) {
        assert_eq!(FaultSpec::parse(&f.to_string()), Ok(f.clone()), "{text:?} -> {f}");
    }
});
