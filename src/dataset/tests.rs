//! Tests of the dataset layer on generated scenes (no real footage here).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use super::generator::{generate_frame, FrameSource, ViewRenderer};
use super::labels::{label_for_theta, true_heading_offset_deg};
use super::source::{for_each_frame, load_equirect, save_png};
use super::views::{run_views, ViewsArgs};
use super::*;
use crate::model::contract::Normalisation;
use crate::pano::testscene::{room, Door, RoomScene, DOOR_RGB};
use crate::pano::{PanoError, Panorama, RgbImage};

fn tmpdir(name: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "tello-yaw-dataset-{}-{}-{name}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn two_door_scene() -> RoomScene {
    RoomScene {
        doors: vec![Door::at(0.0), Door::at(180.0)],
        ..RoomScene::default()
    }
}

fn src(kind: SourceKind, yaw_offset_deg: f64) -> FrameSource {
    FrameSource {
        index: 0,
        id: Arc::from("s"),
        scenario: Arc::from("room"),
        kind,
        yaw_offset_deg,
    }
}

fn no_aug(mapping: BackMapping) -> GeneratorConfig {
    GeneratorConfig {
        augment: Augment::off(),
        back_mapping: mapping,
        views_per_frame: 40,
        seed: 11,
        ..GeneratorConfig::default()
    }
}

/// Horizontal position of the doorway in a view relative to its centre (px, + = right), if visible.
fn marker_offset(img: &RgbImage) -> Option<f64> {
    let (mut sx, mut n) = (0.0, 0.0);
    for y in 0..img.height() {
        for x in 0..img.width() {
            let p = img.get(x, y)?;
            if p.iter()
                .zip(DOOR_RGB)
                .all(|(a, b)| (i32::from(*a) - i32::from(b)).abs() <= 12)
            {
                sx += x as f64;
                n += 1.0;
            }
        }
    }
    (n > 20.0).then(|| sx / n - (img.width() as f64 - 1.0) / 2.0)
}

#[test]
fn every_label_matches_its_extraction_angle() {
    let mut pano = Panorama::new(room(256, &RoomScene::default()).unwrap()).unwrap();
    for mapping in BackMapping::ALL {
        let cfg = GeneratorConfig {
            augment: Augment::default(),
            back_mapping: mapping,
            ..no_aug(mapping)
        };
        let r = ViewRenderer::new(&cfg).unwrap();
        let offset = 12.5;
        let samples = generate_frame(&mut pano, &src(SourceKind::Drone, offset), 3, &cfg, &r);
        assert_eq!(samples.len(), 80);
        for (i, s) in samples.iter().enumerate() {
            assert_eq!(s.back, i >= 40);
            let theta = f64::from(s.theta_deg);
            let l = label_for_theta(theta, mapping).unwrap();
            assert!((f64::from(s.label_deg) - l.label_deg).abs() < 1e-3);
            assert!((f64::from(s.label_y) - l.y).abs() < 1e-5);
            assert!((f64::from(s.label_y) - (f64::from(s.label_deg) - 90.0) / 60.0).abs() < 1e-5);
            assert!((-1.0..=1.0).contains(&s.label_y));
            assert_eq!(s.flipped, l.flip);
            // The extraction yaw is θ - 90° + the mount offset.
            assert!((f64::from(s.yaw_deg) - (theta - 90.0 + offset)).abs() < 1e-3);
            assert_eq!((s.image.width(), s.image.height()), (101, 101));
        }
    }
    // Manual sources get no back views.
    let cfg = no_aug(BackMapping::Rotate);
    let r = ViewRenderer::new(&cfg).unwrap();
    let m = generate_frame(&mut pano, &src(SourceKind::Manual, 0.0), 0, &cfg, &r);
    assert!(m.len() == 40 && m.iter().all(|s| !s.back));
}

/// The doorway side in the view must agree with the label: t < 90° <=> heading right of centre.
fn marker_agreement(mapping: BackMapping, offset: f64) -> (usize, usize, usize, usize) {
    let mut pano = Panorama::new(room(512, &two_door_scene()).unwrap()).unwrap();
    let cfg = no_aug(mapping);
    let r = ViewRenderer::new(&cfg).unwrap();
    let (mut front_ok, mut front_n, mut back_ok, mut back_n) = (0, 0, 0, 0);
    for frame in 0..4 {
        for s in generate_frame(&mut pano, &src(SourceKind::Drone, offset), frame, &cfg, &r) {
            let t = f64::from(s.label_deg);
            let truth_deg = 90.0
                - f64::from(if s.back {
                    s.theta_deg - 180.0
                } else {
                    s.theta_deg
                });
            if !(4.0..35.0).contains(&truth_deg.abs()) {
                continue; // heading too close to the centre or out of view
            }
            let Some(dx) = marker_offset(&s.image) else {
                continue;
            };
            let ok = (dx > 0.0) == (t < 90.0);
            if s.back {
                back_n += 1;
                back_ok += usize::from(ok);
            } else {
                front_n += 1;
                front_ok += usize::from(ok);
            }
        }
    }
    (front_ok, front_n, back_ok, back_n)
}

#[test]
fn rotate_and_mirror_labels_agree_with_the_marker_paper_does_not() {
    for mapping in [BackMapping::Rotate, BackMapping::Mirror] {
        let (fo, fnn, bo, bn) = marker_agreement(mapping, 0.0);
        assert!(fnn > 20 && bn > 20, "{fnn} {bn}");
        assert_eq!(
            (fo, bo),
            (fnn, bn),
            "{mapping}: front {fo}/{fnn}, back {bo}/{bn}"
        );
    }
    let (fo, fnn, bo, bn) = marker_agreement(BackMapping::Paper, 0.0);
    assert_eq!(fo, fnn, "front views are fine under every mapping");
    assert!(bn > 20);
    assert_eq!(
        bo, 0,
        "the paper's back labels are mirrored: 0 of {bn} agree"
    );
}

#[test]
fn yaw_offset_tracks_a_rotated_mount() {
    // The heading (doorway) appears at longitude +20° in the frame; with yaw_offset_deg = 20 the
    // labels are consistent again.
    let scene = RoomScene {
        doors: vec![Door::at(20.0)],
        ..RoomScene::default()
    };
    let mut pano = Panorama::new(room(512, &scene).unwrap()).unwrap();
    let cfg = GeneratorConfig {
        back_views: false,
        ..no_aug(BackMapping::Rotate)
    };
    let r = ViewRenderer::new(&cfg).unwrap();
    let mut n = 0;
    for s in generate_frame(&mut pano, &src(SourceKind::Manual, 20.0), 0, &cfg, &r) {
        let l = label_for_theta(f64::from(s.theta_deg), BackMapping::Rotate).unwrap();
        let truth = true_heading_offset_deg(&l);
        if !(4.0..35.0).contains(&truth.abs()) {
            continue;
        }
        let dx = marker_offset(&s.image).unwrap();
        assert_eq!(dx > 0.0, truth > 0.0);
        n += 1;
    }
    assert!(n > 5);
}

fn write_room(dir: &Path, name: &str, h: usize) -> PathBuf {
    let p = dir.join(name);
    save_png(&room(h, &RoomScene::default()).unwrap(), &p).unwrap();
    p
}

#[test]
fn input_errors_are_clear() {
    let d = tmpdir("errors");
    let wide = d.join("wide.png");
    save_png(&RgbImage::new(300, 100).unwrap(), &wide).unwrap();
    let e = load_equirect(&wide).unwrap_err();
    assert!(
        matches!(
            e,
            DatasetError::Pano {
                source: PanoError::NotTwoToOne { .. },
                ..
            }
        ),
        "{e}"
    );
    assert!(crate::exit::causes(&e).contains("2:1"));

    let empty = d.join("empty.png");
    std::fs::write(&empty, b"").unwrap();
    assert!(matches!(
        load_equirect(&empty),
        Err(DatasetError::Image { .. })
    ));

    let garbage = d.join("garbage.jpg");
    std::fs::write(&garbage, b"definitely not a jpeg").unwrap();
    let e = load_equirect(&garbage).unwrap_err();
    assert!(e.to_string().contains("garbage.jpg"), "{e}");

    let missing = d.join("missing.png");
    assert!(matches!(
        load_equirect(&missing),
        Err(DatasetError::Io { .. })
    ));
    assert!(matches!(
        for_each_frame(&d.join("missing.mp4"), 10, None, |_, _| true),
        Err(DatasetError::Io { .. })
    ));
    let badvid = d.join("bad.mp4");
    std::fs::write(&badvid, b"\0\0\0\x18ftypmp42 but then nothing").unwrap();
    let e = for_each_frame(&badvid, 10, None, |_, _| true).unwrap_err();
    assert!(
        matches!(
            e,
            DatasetError::Video { .. } | DatasetError::NoFrames { .. }
        ),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

fn manifest(dir: &Path, entries: &[(&str, &str, &str)]) -> Dataset {
    let sources: Vec<String> = entries
        .iter()
        .map(|(p, split, kind)| {
            format!(r#"{{"path":"{p}","split":"{split}","kind":"{kind}","scenario":"room"}}"#)
        })
        .collect();
    let json = format!(r#"{{"version":1,"sources":[{}]}}"#, sources.join(","));
    std::fs::write(dir.join("manifest.json"), json).unwrap();
    Dataset::open(dir).unwrap()
}

#[test]
fn a_broken_file_is_skipped_and_reported() {
    let d = tmpdir("broken");
    write_room(&d, "a.png", 128);
    write_room(&d, "b.png", 128);
    std::fs::write(d.join("broken.jpg"), b"oops").unwrap();
    save_png(&RgbImage::new(100, 100).unwrap(), &d.join("square.png")).unwrap();
    let ds = manifest(
        &d,
        &[
            ("a.png", "train", "drone"),
            ("broken.jpg", "train", "manual"),
            ("b.png", "train", "manual"),
            ("square.png", "train", "manual"),
            ("missing.mp4", "train", "drone"),
        ],
    );
    let cfg = GeneratorConfig {
        val_fraction: 0.0,
        views_per_frame: 3,
        ..GeneratorConfig::default()
    };
    let mut stream = SampleStream::spawn(&ds, Subset::Train, &cfg).unwrap();
    let samples: Vec<Sample> = stream.by_ref().collect();
    assert_eq!(samples.len(), 6 + 3); // a: drone, front + back; b: manual
    let rep = stream.report();
    assert!(rep.finished);
    assert_eq!(rep.frames, 2);
    assert_eq!(rep.skipped.len(), 3, "{:?}", rep.skipped);
    let reasons: Vec<String> = rep
        .skipped
        .iter()
        .map(|s| format!("{} {}", s.path.display(), s.reason))
        .collect();
    assert!(reasons.iter().any(|r| r.contains("broken.jpg")));
    assert!(reasons
        .iter()
        .any(|r| r.contains("square.png") && r.contains("2:1")));
    assert!(reasons.iter().any(|r| r.contains("missing.mp4")));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn streams_are_reproducible_and_splits_do_not_mix() {
    let d = tmpdir("splits");
    let mut entries = Vec::new();
    let names: Vec<String> = (0..10).map(|i| format!("r{i}.png")).collect();
    for (i, n) in names.iter().enumerate() {
        write_room(&d, n, 64);
        entries.push((n.as_str(), if i < 2 { "test" } else { "train" }, "drone"));
    }
    let ds = manifest(&d, &entries);
    let cfg = GeneratorConfig {
        views_per_frame: 2,
        seed: 5,
        ..GeneratorConfig::default()
    };
    let run = |subset, cfg: &GeneratorConfig| -> Vec<Sample> {
        SampleStream::spawn(&ds, subset, cfg).unwrap().collect()
    };
    let a = run(Subset::Train, &cfg);
    let b = run(Subset::Train, &cfg);
    assert_eq!(a.len(), b.len());
    assert!(a
        .iter()
        .zip(&b)
        .all(|(x, y)| x.image == y.image && x.label_y == y.label_y));
    let c = run(
        Subset::Train,
        &GeneratorConfig {
            epoch: 1,
            ..cfg.clone()
        },
    );
    assert!(a.iter().zip(&c).any(|(x, y)| x.label_y != y.label_y));
    let ids = |v: &[Sample]| -> std::collections::HashSet<String> {
        v.iter().map(|s| s.source_id.to_string()).collect()
    };
    let (tr, va, te) = (
        ids(&a),
        ids(&run(Subset::Val, &cfg)),
        ids(&run(Subset::Test, &cfg)),
    );
    assert_eq!(
        te,
        ["r0.png", "r1.png"].iter().map(|s| s.to_string()).collect()
    );
    assert_eq!(va.len(), 1); // round(10 % of 8 train sources) = 1
    assert_eq!(tr.len(), 7);
    assert!(tr.is_disjoint(&va) && tr.is_disjoint(&te) && va.is_disjoint(&te));
    // Frame-level split: the val part of train sources never overlaps the train part.
    let fcfg = GeneratorConfig {
        val_split: ValSplit::Frames,
        val_fraction: 0.5,
        ..cfg.clone()
    };
    let ft = run(Subset::Train, &fcfg);
    let fv = run(Subset::Val, &fcfg);
    let keys = |v: &[Sample]| -> std::collections::HashSet<(String, u64)> {
        v.iter()
            .map(|s| (s.source_id.to_string(), s.frame_index))
            .collect()
    };
    assert!(keys(&ft).is_disjoint(&keys(&fv)));
    assert_eq!(keys(&ft).len() + keys(&fv).len(), 8);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn batches_are_nchw_in_minus_one_one() {
    let d = tmpdir("batch");
    write_room(&d, "a.png", 128);
    let ds = manifest(&d, &[("a.png", "train", "drone")]);
    let cfg = GeneratorConfig {
        views_per_frame: 5,
        val_fraction: 0.0,
        ..GeneratorConfig::default()
    };
    let batches: Vec<Batch> = SampleStream::spawn(&ds, Subset::Train, &cfg)
        .unwrap()
        .batches(4, false)
        .collect();
    assert_eq!(
        batches.iter().map(|b| b.n).collect::<Vec<_>>(),
        vec![4, 4, 2]
    );
    let b = &batches[0];
    assert_eq!(b.data.len(), 4 * 3 * 101 * 101);
    assert!(b.data.iter().all(|v| (-1.0..=1.0).contains(v)));
    // Channel planes: the first value of plane 1 is the green of pixel (0, 0).
    let s = Sample {
        ..SampleStream::spawn(&ds, Subset::Train, &cfg)
            .unwrap()
            .next()
            .unwrap()
    };
    let one = Batch::from_samples(std::slice::from_ref(&s), Normalisation::PAPER).unwrap();
    let g = s.image.get(0, 0).unwrap()[1];
    assert!((one.data[101 * 101] - (f32::from(g) / 127.5 - 1.0)).abs() < 1e-6);
    let dropped: Vec<Batch> = SampleStream::spawn(&ds, Subset::Train, &cfg)
        .unwrap()
        .batches(4, true)
        .collect();
    assert_eq!(dropped.len(), 2);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn paper_route_600_to_101_matches_direct_pyramid_sampling() {
    let mut pano = Panorama::new(room(1024, &RoomScene::default()).unwrap()).unwrap();
    let direct = GeneratorConfig {
        views_per_frame: 4,
        ..no_aug(BackMapping::Rotate)
    };
    let paper = GeneratorConfig {
        extract_size: Some(600),
        ..direct.clone()
    };
    let a = generate_frame(
        &mut pano,
        &src(SourceKind::Manual, 0.0),
        0,
        &direct,
        &ViewRenderer::new(&direct).unwrap(),
    );
    let b = generate_frame(
        &mut pano,
        &src(SourceKind::Manual, 0.0),
        0,
        &paper,
        &ViewRenderer::new(&paper).unwrap(),
    );
    for (x, y) in a.iter().zip(&b) {
        let mad: f64 = x
            .image
            .data()
            .iter()
            .zip(y.image.data())
            .map(|(p, q)| (f64::from(*p) - f64::from(*q)).abs())
            .sum::<f64>()
            / x.image.data().len() as f64;
        assert!(mad < 6.0, "mean abs diff {mad}");
    }
}

#[test]
fn views_tool_writes_pngs_and_labels() {
    let d = tmpdir("views");
    let input = write_room(&d, "frame.png", 256);
    let out = d.join("out");
    let args = ViewsArgs {
        inputs: vec![input, d.join("nope.png")],
        out: out.clone(),
        yaws_deg: vec![0.0, -30.0, 150.0, 95.0],
        sample: Some(2),
        back: true,
        size: 64,
        resize: Some(32),
        ..ViewsArgs::default()
    };
    let sum = run_views(&args).unwrap();
    assert_eq!(
        (sum.inputs, sum.inputs_ok, sum.frames, sum.views),
        (2, 1, 1, 8)
    );
    assert_eq!(sum.skipped.len(), 1);
    let csv = std::fs::read_to_string(&sum.labels_csv).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 9);
    // yaw -30 -> θ 60 -> y -0.5; yaw 150 -> θ 240 (back) -> rotate t = 60; yaw 95 -> θ 185: no label.
    assert!(
        lines[2].contains(",60.0000,60.0000,-0.500000,false,false"),
        "{}",
        lines[2]
    );
    assert!(
        lines[3].contains(",240.0000,60.0000,-0.500000,false,true"),
        "{}",
        lines[3]
    );
    assert!(lines[4].ends_with(",185.0000,,,false,"), "{}", lines[4]);
    let first = lines[1].split(',').next().unwrap();
    let img = image::open(out.join(first)).unwrap();
    assert_eq!((img.width(), img.height()), (32, 32));
    assert!(run_views(&ViewsArgs {
        yaws_deg: vec![],
        sample: None,
        ..args.clone()
    })
    .is_err());
    assert!(run_views(&ViewsArgs {
        fov_deg: 200.0,
        ..args.clone()
    })
    .is_err());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn videos_are_decoded_every_nth_frame() {
    // Needs the ffmpeg command line tool to make a test video; skipped without it.
    let d = tmpdir("video");
    for i in 0..12 {
        let scene = RoomScene {
            doors: vec![Door::at(-90.0 + 15.0 * i as f64)],
            ..RoomScene::default()
        };
        save_png(&room(64, &scene).unwrap(), &d.join(format!("f{i:02}.png"))).unwrap();
    }
    let video = d.join("clip.mkv");
    let status = std::process::Command::new("ffmpeg")
        .args(["-loglevel", "error", "-y", "-framerate", "30", "-i"])
        .arg(d.join("f%02d.png"))
        .args(["-c:v", "ffv1"])
        .arg(&video)
        .status();
    if !status.is_ok_and(|s| s.success()) {
        eprintln!("ffmpeg CLI not available: skipping");
        return;
    }
    let mut seen = Vec::new();
    let stats = for_each_frame(&video, 5, None, |i, img| {
        assert_eq!((img.width(), img.height()), (128, 64));
        seen.push(i);
        true
    })
    .unwrap();
    assert_eq!(seen, vec![0, 5, 10]);
    assert_eq!((stats.decoded, stats.kept), (12, 3));
    let mut n = 0;
    for_each_frame(&video, 1, Some(4), |_, _| {
        n += 1;
        true
    })
    .unwrap();
    assert_eq!(n, 4);
    // A 2:1-violating video is rejected before decoding.
    let sq = d.join("square.mkv");
    let ok = std::process::Command::new("ffmpeg")
        .args([
            "-loglevel",
            "error",
            "-y",
            "-f",
            "lavfi",
            "-i",
            "color=c=red:s=64x64:d=0.2",
            "-c:v",
            "ffv1",
        ])
        .arg(&sq)
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        let e = for_each_frame(&sq, 1, None, |_, _| true).unwrap_err();
        assert!(crate::exit::causes(&e).contains("2:1"), "{e}");
    }
    let _ = std::fs::remove_dir_all(&d);
}
