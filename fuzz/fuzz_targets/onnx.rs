//! The ONNX inspector that checks a model file before tract sees it: never panics.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = tello_yaw::model::onnx::inspect(data);
});
