//! The reply parser on arbitrary bytes: never panics, and its text form is printable.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tello_yaw::tello::response::Reply;

fuzz_target!(|data: &[u8]| {
    let r = Reply::parse(data);
    let _ = r.to_string();
});
