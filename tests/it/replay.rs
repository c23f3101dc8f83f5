//! `replay` on a drone-shaped recording: complete decode, a recording that starts mid-GOP, and
//! garbage rejected with an error.

use std::io::Write;
use std::path::PathBuf;

use tello_yaw::replay::{replay, ReplayConfig, ReplayError};
use tello_yaw::video::encode::{test_pattern, EncoderConfig, H264Encoder};

fn stream(frames: u64, skip: usize) -> Vec<u8> {
    let cfg = EncoderConfig::default(); // 960x720 Main, GOP 30, SPS+PPS before every IDR
    let mut enc = H264Encoder::new(cfg).unwrap();
    let mut out = Vec::new();
    for i in 0..frames {
        let au = enc
            .encode_rgb(&test_pattern(i, 960, 720), 960, 720)
            .unwrap();
        if i as usize >= skip {
            out.extend_from_slice(&au);
        }
    }
    out
}

fn write(name: &str, bytes: &[u8]) -> PathBuf {
    let p = std::env::temp_dir().join(format!("tello-yaw-it-{}-{name}", std::process::id()));
    std::fs::File::create(&p).unwrap().write_all(bytes).unwrap();
    p
}

fn cfg(file: PathBuf) -> ReplayConfig {
    ReplayConfig {
        file,
        model: None,
        realtime: false,
        rows: None,
        fast_decode: false,
        decode_threads: 1,
    }
}

#[test]
fn decodes_every_frame_of_a_recording() {
    let p = write("full.h264", &stream(60, 0));
    let r = replay(&cfg(p.clone())).unwrap();
    assert_eq!(
        (r.frames_read, r.frames_decoded, r.decode_errors),
        (60, 60, 0)
    );
    assert_eq!((r.width, r.height), (960, 720));
    // Frame-threaded decoding (replay throughput) loses nothing either, the tail included.
    let r2 = replay(&ReplayConfig {
        decode_threads: 2,
        ..cfg(p.clone())
    })
    .unwrap();
    assert_eq!((r2.frames_decoded, r2.decode_errors), (60, 0));
    let _ = std::fs::remove_file(p);
}

#[test]
fn recording_that_starts_mid_gop_decodes_from_the_next_idr() {
    // Frames 10..75: the first 20 reference an IDR that is not in the file.
    let p = write("midgop.h264", &stream(75, 10));
    let r = replay(&cfg(p.clone())).unwrap();
    assert_eq!(
        r.decode_errors, 0,
        "nothing before the first IDR reaches the decoder"
    );
    assert_eq!(r.frames_decoded, 45, "{r:?}");
    let _ = std::fs::remove_file(p);
}

#[test]
fn garbage_and_empty_files_are_errors() {
    let mut junk = vec![0u8; 4096];
    for (i, b) in junk.iter_mut().enumerate() {
        *b = (i * 7919 % 251) as u8;
    }
    for (name, bytes) in [("junk.h264", junk), ("empty.h264", Vec::new())] {
        let p = write(name, &bytes);
        let e = replay(&cfg(p.clone())).unwrap_err();
        assert!(
            matches!(e, ReplayError::Record(_) | ReplayError::NothingDecoded(_)),
            "{e}"
        );
        let _ = std::fs::remove_file(p);
    }
    assert!(replay(&cfg("/nonexistent/x.h264".into())).is_err());
}
