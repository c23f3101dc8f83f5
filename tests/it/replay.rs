//! `replay` on a drone-shaped recording: complete decode, a recording that starts mid-GOP, and
//! garbage rejected with an error.

use std::io::Write;
use std::path::PathBuf;

use tello_yaw::replay::{replay, sniff, FileKind, ReplayConfig, ReplayError};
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
        scaler: None,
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
    // GOP-parallel decoding starts at the same IDR and loses nothing after it.
    let r2 = replay(&ReplayConfig {
        decode_threads: 3,
        ..cfg(p.clone())
    })
    .unwrap();
    assert_eq!(
        (r2.frames_decoded, r2.decode_errors, r2.skipped_before_idr),
        (45, 0, r.skipped_before_idr)
    );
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
            matches!(e, ReplayError::Record(_) | ReplayError::NothingDecoded(..)),
            "{e}"
        );
        let _ = std::fs::remove_file(p);
    }
    assert!(replay(&cfg("/nonexistent/x.h264".into())).is_err());
}

#[test]
fn fragment_without_parameter_sets_is_named_as_such() {
    // Frames 5..25 of a GOP of 30: P slices only, no SPS, PPS or IDR.
    let p = write("ponly.h264", &stream(25, 5));
    let e = replay(&cfg(p.clone())).unwrap_err();
    let text = e.to_string();
    assert!(text.contains("H.264 without parameter sets"), "{text}");
    assert!(!text.contains("not an H.264 stream"), "{text}");
    let _ = std::fs::remove_file(p);
}

/// Per-frame predictions from a replay's rows file, by frame index.
fn predictions(rows: &std::path::Path) -> std::collections::BTreeMap<u64, f64> {
    std::fs::read_to_string(rows)
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (v["i"].as_u64().unwrap(), v["y"].as_f64().unwrap())
        })
        .collect()
}

#[test]
fn frame_threaded_replay_sees_the_same_pictures() {
    // Two decode threads hand YUV pictures to the consumer, which converts them: the model must
    // see exactly what the one-thread (flight) path gives it, frame by frame.
    let p = write("threads.h264", &stream(45, 0));
    let model = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/yaw.onnx");
    let mut got = Vec::new();
    for threads in [1, 2] {
        let rows = std::env::temp_dir().join(format!(
            "tello-yaw-it-{}-rows-{threads}.jsonl",
            std::process::id()
        ));
        let r = replay(&ReplayConfig {
            model: Some(model.clone()),
            rows: Some(rows.clone()),
            decode_threads: threads,
            ..cfg(p.clone())
        })
        .unwrap();
        assert_eq!(
            (r.frames_decoded, r.predictions),
            (45, 45),
            "{threads}: {r:?}"
        );
        got.push(predictions(&rows));
        let _ = std::fs::remove_file(rows);
    }
    assert_eq!(got[0].len(), 45);
    assert_eq!(got[0], got[1]);
    let distinct: std::collections::BTreeSet<u64> = got[0].values().map(|y| y.to_bits()).collect();
    assert!(
        distinct.len() > 5,
        "the pictures differ, so must the predictions"
    );
    let _ = std::fs::remove_file(p);
}

#[test]
fn files_are_told_apart_by_their_contents_not_their_names() {
    let header = format!(
        "{{\"type\":\"header\",\"format\":\"{}\",\"version\":3}}\n{{\"type\":\"state\"}}\n",
        tello_yaw::flightlog::FORMAT
    );
    let cases = [
        // A flight log under a recording's name is still a flight log, and the other way round.
        ("log.h264", header.into_bytes(), FileKind::FlightLog),
        ("stream.jsonl", stream(2, 0), FileKind::RawH264),
        (
            "times.h264.jsonl",
            b"{\"t_us\":0,\"len\":10}\n".to_vec(),
            FileKind::OtherJson,
        ),
        (
            "clip.mp4",
            b"\0\0\0\x20ftypisom".to_vec(),
            FileKind::Container,
        ),
    ];
    for (name, bytes, kind) in cases {
        let p = write(name, &bytes);
        assert_eq!(sniff(&p).unwrap(), kind, "{name}");
        if kind == FileKind::OtherJson {
            let e = replay(&cfg(p.clone())).unwrap_err();
            assert!(matches!(e, ReplayError::NotVideo(_)), "{e}");
            assert!(e.to_string().contains("not a tello-yaw flight log"), "{e}");
        }
        let _ = std::fs::remove_file(p);
    }
}
