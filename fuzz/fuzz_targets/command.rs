//! The command parser the simulator uses: never panics; an accepted command round-trips.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tello_yaw::tello::command::Command;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(c) = Command::parse(text) {
        let again = Command::parse(&c.encode());
        assert_eq!(again.as_ref().ok(), Some(&c), "round trip of {text:?}");
    }
});
