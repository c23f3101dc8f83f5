//! The model sidecar parser on arbitrary text: never panics.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tello_yaw::model::contract::ModelContract;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let _ = ModelContract::from_json(std::path::Path::new("fuzz.json"), &text);
});
