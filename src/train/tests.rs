//! Trainer tests: export parity through tract, variants, and a short training smoke test on
//! generated rooms.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::{Rng, SeedableRng};

use super::arch_net::ArchNet;
use super::synth::{write_synthetic, SynthConfig};
use super::trainer::{grad_step, OptState};
use super::*;
use crate::dataset::{Batch, Dataset, GeneratorConfig, SampleStream, Subset};
use crate::model::arch::{Arch, Head};
use crate::model::arch_onnx::write_arch_model;
use crate::model::contract::ModelContract;
use crate::model::{YawModel, INPUT_LEN};

fn tmpdir(name: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "tello-yaw-train-{}-{}-{name}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn random_inputs(n: usize, seed: u64) -> Vec<f32> {
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n * INPUT_LEN)
        .map(|_| r.gen_range(-1.0f32..1.0))
        .collect()
}

#[test]
fn paper_variants_are_presets_and_unknown_names_are_errors() {
    for name in crate::model::arch::PAPER_VARIANTS {
        let a = Arch::preset(name).unwrap();
        assert_eq!(a.name, format!("trailnet-{name}"));
        let c = Arch::preset(&format!("{name}-class3")).unwrap();
        assert!(matches!(c.head, Head::Class3 { .. }));
    }
    assert!(Arch::preset("sigmoid").is_err());
}

/// Max |tract(exported ONNX) - trainer forward| on random inputs of the preset's size, and
/// the reference forward, for every output.
fn export_parity(preset: &str) -> f32 {
    let arch = Arch::preset(preset).unwrap();
    let mut net = ArchNet::init(&arch, 5).unwrap();
    // Non-trivial BN statistics, so the fold into the convolutions is exercised.
    let n_bn = net.state().unwrap().bn_running.len();
    let mut st = net.state().unwrap();
    for (i, (m, v)) in st.bn_running.iter_mut().enumerate() {
        for c in 0..m.len() {
            m[c] = 0.01 * (c as f32 - 16.0) * (i as f32 + 1.0);
            v[c] = 0.002 + 0.0005 * c as f32;
        }
    }
    assert_eq!(st.bn_running.len(), n_bn);
    net.load_state(&st).unwrap();
    let dir = tmpdir("parity");
    let path = dir.join("yaw.onnx");
    let w = net.to_weights().unwrap();
    let mut c = ModelContract::for_arch(&arch, String::new());
    c.trained = true;
    write_arch_model(&path, &arch, &w, c).unwrap();
    let mut m = YawModel::load(&path).unwrap();
    let len = arch.input.input_len();
    let outs = arch.head.outputs();
    let n = 3;
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let x: Vec<f32> = (0..n * len).map(|_| r.gen_range(-1.0f32..1.0)).collect();
    let ours = net.predict_nchw(&x, n).unwrap();
    let mut worst = 0f32;
    for i in 0..n {
        let input = &x[i * len..(i + 1) * len];
        m.predict(input).unwrap();
        let t = m.last_outputs().to_vec();
        let rf = crate::model::arch_onnx::forward_reference(&arch, &w, input).unwrap();
        for k in 0..outs {
            let o = ours[i * outs + k];
            worst = worst.max((t[k] - o).abs()).max((rf[k] - o).abs());
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    worst
}

#[test]
fn every_head_and_geometry_exports_and_flies_the_same_numbers() {
    // The regression, class3 and bins heads, the centre square and the full frame: the
    // trainer's forward, tract on the exported file and the reference forward agree.
    for p in [
        "leaky0.05",
        "relu-bn",
        "relu-dropout0.5",
        "leaky0.05-class3",
        "trailnet-bins-full-frame",
        "small-bins-full-frame",
        "small-bins-centre-square",
    ] {
        let d = export_parity(p);
        eprintln!("{p}: max |tract - trainer| = {d:e}");
        assert!(d <= 1e-4, "{p}: {d}");
    }
}

#[test]
fn micro_batches_sum_to_the_full_batch_gradient() {
    let net = ArchNet::init(&Arch::preset("leaky0.05").unwrap(), 3).unwrap();
    let n = 3;
    let batch = Batch {
        n,
        c: 3,
        h: 101,
        w: 101,
        data: random_inputs(n, 4),
        labels: vec![0.3, -0.7, 0.1],
        theta_deg: vec![0.0; n],
        source_ids: Vec::new(),
        scenarios: Vec::new(),
    };
    let s1 = grad_step(&net, &batch, 1, 0, 1.0).unwrap();
    let (l1, g1) = (s1.loss, s1.grads);
    let s2 = grad_step(&net, &batch, 2, 0, 1.0).unwrap();
    let (l2, g2) = (s2.loss, s2.grads);
    assert!((l1 - l2).abs() < 1e-6 * l1.abs().max(1.0));
    for (a, b) in g1.iter().zip(&g2) {
        let scale = a.iter().fold(1e-12f32, |m, v| m.max(v.abs()));
        let d = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(d / scale < 1e-4, "{d} / {scale}");
    }
}

/// The beyond-edge weight scales exactly the loss and gradient of the pictures whose target lies
/// beyond the picture's edge: the loss and every gradient are linear in the weight, a batch with
/// every target inside does not move, and a regression head refuses the weight.
#[test]
fn the_beyond_edge_weight_weighs_only_the_pictures_beyond_the_edge() {
    let arch = Arch::preset("small-bins-full-frame").unwrap();
    let half = arch.input.view_fov_deg / 2.0;
    assert!(half > 20.0 && half < 50.0, "{half}");
    let net = ArchNet::init(&arch, 5).unwrap();
    let map = arch.heading_map();
    let (lo, hi) = map.heading_range();
    // Labels of a bearing: heading 90 - bearing on the head's range.
    let y = |bearing: f64| (-bearing / ((hi - lo) / 2.0)) as f32;
    let batch = |labels: Vec<f32>| Batch {
        n: labels.len(),
        c: 3,
        h: arch.input.height,
        w: arch.input.width,
        data: random_inputs(labels.len(), 6),
        labels,
        theta_deg: vec![0.0; 2],
        source_ids: Vec::new(),
        scenarios: Vec::new(),
    };
    let mixed = batch(vec![y(10.0), y(half + 15.0)]);
    let step = |b: &Batch, w: f32| grad_step(&net, b, 1, 0, w).unwrap();
    let (s1, s2, s3) = (step(&mixed, 1.0), step(&mixed, 2.0), step(&mixed, 3.0));
    assert!(
        s3.loss > s2.loss && s2.loss > s1.loss,
        "{} {} {}",
        s1.loss,
        s2.loss,
        s3.loss
    );
    let lin = (s3.loss - s1.loss) - 2.0 * (s2.loss - s1.loss);
    assert!(
        lin.abs() < 1e-5 * s3.loss,
        "loss not linear in the weight: {lin}"
    );
    // Only one of the two pictures is weighed: weighing both would triple the loss.
    assert!(s3.loss < 2.9 * s1.loss, "{} {}", s1.loss, s3.loss);
    // Against the largest gradient (a conv bias before batch norm has a gradient of ~0 whose
    // rounding is all there is to it).
    let scale = s3
        .grads
        .iter()
        .flatten()
        .fold(1e-12f32, |m, v| m.max(v.abs()));
    for ((g1, g2), g3) in s1.grads.iter().zip(&s2.grads).zip(&s3.grads) {
        for ((a, b), c) in g1.iter().zip(g2).zip(g3) {
            assert!(
                ((c - a) - 2.0 * (b - a)).abs() <= 1e-3 * scale,
                "{a} {b} {c}"
            );
        }
    }
    let inside = batch(vec![y(10.0), y(-(half - 5.0))]);
    assert_eq!(step(&inside, 1.0).loss, step(&inside, 3.0).loss);

    let mut cfg = TrainConfig::new(
        tmpdir("beyond-edge-regression"),
        Arch::preset("leaky0.05").unwrap(),
        Recipe::fast(),
        1,
        tmpdir("beyond-edge-regression-out"),
    );
    cfg.recipe.beyond_edge_weight = 2.0;
    let err = train(&cfg, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("beyond-edge weight"), "{err}");
    cfg.recipe.beyond_edge_weight = 0.0;
    let err = train(&cfg, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("must be positive"), "{err}");
}

/// A few Adam steps on one small batch of generated room views: the loss must go down; then one
/// short `train` run end to end (checkpoint, export, sidecar, resume).
#[test]
fn smoke_training_reduces_loss_and_exports() {
    let dir = tmpdir("smoke");
    let data = dir.join("data");
    write_synthetic(
        &data,
        &SynthConfig {
            train: 3,
            test: 1,
            height: 64,
            seed: 3,
        },
    )
    .unwrap();
    // One corrupt frame: skipped and reported, never fatal.
    std::fs::write(data.join("frames/broken.png"), b"not a png").unwrap();
    let mut manifest: crate::dataset::Manifest =
        serde_json::from_str(&std::fs::read_to_string(data.join("manifest.json")).unwrap())
            .unwrap();
    let mut broken = manifest.sources[0].clone();
    broken.path = "frames/broken.png".into();
    broken.id = Some("broken".into());
    manifest.sources.push(broken);
    std::fs::write(
        data.join("manifest.json"),
        serde_json::to_string(&manifest).unwrap(),
    )
    .unwrap();
    let ds = Dataset::open(&data).unwrap();
    let gen = GeneratorConfig {
        views_per_frame: 3,
        val_fraction: 0.0,
        ..GeneratorConfig::default()
    };
    let batch = SampleStream::spawn(&ds, Subset::Train, &gen)
        .unwrap()
        .batches(6, false)
        .next()
        .unwrap();
    // The 360° dataset's square views (pano geometry) for the paper's network.
    let mut arch = Arch::preset("leaky0.05").unwrap();
    arch.input = crate::model::arch::InputGeometry::pano(101, 90.0);
    let mut net = ArchNet::init(&arch, 1).unwrap();
    let mut opt = OptState {
        kind: Optimiser::Adam,
        t: 0,
        m: Vec::new(),
        v: Vec::new(),
    };
    let mut losses = Vec::new();
    for _ in 0..8 {
        let s = grad_step(&net, &batch, 2, 0, 1.0).unwrap();
        losses.push(s.loss);
        opt.step(net.vars_mut(), &s.grads, 1e-3).unwrap();
    }
    eprintln!("smoke losses: {losses:?}");
    assert!(
        losses[losses.len() - 1] < 0.5 * losses[0],
        "loss did not go down: {losses:?}"
    );

    let mut recipe = Recipe::fast();
    recipe.epochs = 1;
    recipe.batch = 4;
    let v = Arch::preset("relu-bn").unwrap();
    let mut cfg = TrainConfig::new(data.clone(), v, recipe.clone(), 2, dir.join("out"));
    cfg.generator.views_per_frame = 2;
    cfg.max_steps_per_epoch = Some(2);
    let mut lines = Vec::new();
    let s = train(&cfg, &mut |l| lines.push(l.to_string())).unwrap();
    assert_eq!(s.history.len(), 1);
    assert!(
        lines
            .iter()
            .any(|l| l.contains("skipped") && l.contains("broken.png")),
        "{lines:?}"
    );
    assert_eq!(s.skipped.len(), 1);
    let model = s.model.unwrap();
    let m = YawModel::load(&model).unwrap();
    let c = &m.contract().contract;
    assert!(c.trained);
    assert_eq!(c.provenance.seed, Some(2));
    assert!(c.provenance.recipe.as_deref().unwrap().contains("fast"));
    assert!(c.metrics.contains_key("test_rmse_deg"), "{:?}", c.metrics);
    // Resume: one more epoch continues from the checkpoint.
    cfg.recipe.epochs = 2;
    cfg.resume = true;
    let s2 = train(&cfg, &mut |l| lines.push(l.to_string())).unwrap();
    assert_eq!(s2.history.len(), 2);
    assert!(lines.iter().any(|l| l.contains("resuming")), "{lines:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_dataset_dirs_are_clear_errors() {
    let dir = tmpdir("bad");
    let v = Arch::preset("tanh").unwrap();
    let cfg = TrainConfig::new(
        dir.join("nope"),
        v.clone(),
        Recipe::fast(),
        1,
        dir.join("o"),
    );
    let e = train(&cfg, &mut |_| {}).unwrap_err();
    assert!(
        matches!(
            &e,
            TrainError::Dataset(crate::dataset::DatasetError::Io { .. })
        ),
        "{e:?}"
    );
    let e = crate::exit::causes(&e);
    assert!(e.contains("nope") && e.contains("No such file"), "{e}");
    let cfg = TrainConfig::new(dir.clone(), v, Recipe::fast(), 1, dir.join("o"));
    let e = crate::exit::causes(&train(&cfg, &mut |_| {}).unwrap_err());
    assert!(e.contains("manifest.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run resumed on more data validates on other pictures than its checkpoint's run: the best
/// weights so far are measured again on them, so the new epoch is compared on the same
/// pictures (not with a loss from other ones, which kept stale weights in DAgger rounds).
/// A rooms view set of world `seed` at the network's geometry in `dir`, one picture per
/// station 150 cm apart, yawed up to `yaw` degrees off the route.
fn record_rooms(dir: &std::path::Path, arch: &Arch, seed: u64, split: &str, yaw: f32) {
    use crate::viewset::{record_views, set_dir_name, ViewRecordConfig};
    use crate::world::Family;
    let set = record_views(&ViewRecordConfig {
        seed,
        family: Family::Rooms,
        split: Some(split.into()),
        spacing_cm: 150.0,
        per_station: 1,
        max_yaw_off_deg: yaw,
        geometry: arch.input,
        ..ViewRecordConfig::default()
    })
    .unwrap();
    set.save(&dir.join(set_dir_name(Family::Rooms, seed)))
        .unwrap();
}

#[test]
fn resuming_on_other_data_remeasures_the_best_on_the_new_validation_set() {
    let dir = tmpdir("remeasure");
    let arch = Arch::preset("small-bins-full-frame").unwrap();
    let record = |sub: &str, seed: u64, split: &str, yaw: f32| {
        record_rooms(&dir.join(sub), &arch, seed, split, yaw);
    };
    record("a", 7, "train", 45.0);
    record("a", 8, "val", 45.0);
    record("b", 11, "val", 180.0);
    let mut recipe = Recipe::fast();
    recipe.epochs = 1;
    recipe.batch = 8;
    let mut cfg = TrainConfig::new(dir.join("a"), arch.clone(), recipe, 1, dir.join("out"));
    cfg.max_steps_per_epoch = Some(2);
    train(&cfg, &mut |_| {}).unwrap();
    // One more epoch on the same data: the best measures the same again, nothing to say.
    cfg.resume = true;
    cfg.recipe.epochs = 2;
    let mut notes = Vec::new();
    train(&cfg, &mut |p| {
        if let Progress::Note(n) = p {
            notes.push(n.clone());
        }
    })
    .unwrap();
    assert!(
        !notes.iter().any(|n| n.starts_with("best weights so far")),
        "{notes:?}"
    );
    // One more epoch with another validation set.
    cfg.recipe.epochs = 3;
    cfg.extra_data = vec![dir.join("b")];
    let mut notes = Vec::new();
    let s = train(&cfg, &mut |p| {
        if let Progress::Note(n) = p {
            notes.push(n.clone());
        }
    })
    .unwrap();
    let note = notes
        .iter()
        .find(|n| n.starts_with("best weights so far"))
        .unwrap_or_else(|| panic!("{notes:?}"));
    let remeasured: f64 = note
        .split_whitespace()
        .nth(6)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{note}"));
    let last = s.history.last().unwrap().val_loss.unwrap();
    let best = s.best_val_loss.unwrap();
    // The best is one of the two figures on the new validation set, whichever is lower.
    assert!(
        (best - remeasured.min(last)).abs() < 1e-3,
        "{best} {remeasured} {last}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_cosine_schedule_runs_per_call_and_a_longer_call_starts_a_new_cycle() {
    use crate::train::Schedule;
    let mut recipe = Recipe::fast();
    // The exponential schedule is the recipe's factor per epoch, whatever the cycle.
    assert_eq!(
        recipe.lr_at(3, 0.7, (0, 9)),
        recipe.lr * recipe.lr_decay.powi(3)
    );
    recipe.schedule = Schedule::Cosine;
    assert_eq!(recipe.lr_at(0, 0.0, (0, 2)), recipe.lr);
    assert!((recipe.lr_at(1, 0.0, (0, 2)) - recipe.lr / 2.0).abs() < 1e-9);
    assert!(recipe.lr_at(1, 1.0, (0, 2)).abs() < 1e-9);
    assert!(recipe.lr_at(1, 0.5, (0, 2)) < recipe.lr_at(1, 0.25, (0, 2)));
    let dir = tmpdir("cosine");
    let arch = Arch::preset("small-bins-full-frame").unwrap();
    for (seed, split) in [(7, "train"), (8, "val")] {
        record_rooms(&dir, &arch, seed, split, 45.0);
    }
    recipe.epochs = 2;
    recipe.batch = 8;
    recipe.patience = None;
    let mut cfg = TrainConfig::new(dir.clone(), arch, recipe, 1, dir.join("out"));
    cfg.max_steps_per_epoch = Some(2);
    cfg.resume = true;
    let lrs = |s: &RunSummary| s.history.iter().map(|h| h.lr).collect::<Vec<_>>();
    let s = train(&cfg, &mut |_| {}).unwrap();
    let base = cfg.recipe.lr;
    assert_eq!(
        lrs(&s),
        [base, base / 2.0],
        "one cycle over the call's two epochs"
    );
    // Continued to a third epoch (a DAgger round): a new cycle from the full rate.
    cfg.recipe.epochs = 3;
    let s = train(&cfg, &mut |_| {}).unwrap();
    assert_eq!(lrs(&s), [base, base / 2.0, base]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn collected_views_round_trip_into_train_and_eval() {
    use crate::closedloop::eval::{run, EvalConfig, Policy};
    use crate::viewset::{record_views, set_dir_name, ViewRecordConfig, ViewSet};
    use crate::world::Family;
    let dir = tmpdir("collect");
    // A recorded set (train) and a test set, then the oracle's flights collected (DAgger),
    // all with labels whose target lies at most 75 cm along the route (not the default).
    let record = |seed: u64, split: &str, range: f32, sub: &str| {
        let set = record_views(&ViewRecordConfig {
            seed,
            family: Family::Tunnel,
            split: Some(split.into()),
            spacing_cm: 200.0,
            per_station: 1,
            target_range_cm: range,
            ..ViewRecordConfig::default()
        })
        .unwrap();
        set.save(&dir.join(sub).join(set_dir_name(Family::Tunnel, seed)))
            .unwrap();
    };
    record(7, "train", 75.0, "rec");
    record(8, "test", 75.0, "rec");
    let col = dir.join("collect");
    let r = run(&EvalConfig {
        worlds: 1,
        seed: 9,
        family: Family::Tunnel,
        policy: Policy::Oracle,
        collect: Some(col.clone()),
        collect_every: 30,
        target_range_cm: 75.0,
        ..EvalConfig::default()
    })
    .unwrap();
    assert!(r.collected > 5, "{}", r.collected);
    let set = ViewSet::load(&col).unwrap();
    assert_eq!(set.len(), r.collected);
    assert_eq!(set.meta.origin, "collect");
    assert_eq!(set.meta.target_range_cm, 75.0);
    // The oracle's labels agree with the visible target at the recorded pose.
    let w = crate::world::World::generate_in(Family::Tunnel, None, 9).unwrap();
    for rec in set.meta.records.iter().take(5) {
        let b = w
            .target_bearing(
                rec.x,
                rec.y,
                rec.yaw,
                75.0,
                crate::viewset::TARGET_RADIUS_CM,
            )
            .unwrap();
        assert!(
            (b.clamp(-60.0, 60.0) - rec.bearing_deg).abs() < 1e-3,
            "{b} vs {}",
            rec.bearing_deg
        );
    }
    let mut recipe = Recipe::fast();
    recipe.epochs = 1;
    recipe.batch = 8;
    let v = Arch::preset("leaky0.05").unwrap();
    let mut cfg = TrainConfig::new(dir.join("rec"), v, recipe, 1, dir.join("out"));
    cfg.extra_data = vec![col.clone()];
    cfg.max_steps_per_epoch = Some(3);
    let s = train(&cfg, &mut |_| {}).unwrap();
    let model = s.model.unwrap();
    let m = YawModel::load(&model).unwrap();
    let c = &m.contract().contract;
    // The sidecar keeps the labels' range, for sim-eval's oracle and collection.
    assert_eq!(c.label_target_range_cm, Some(75.0));
    // A set labelled with another range is refused, not mixed in.
    record(10, "train", 150.0, "other");
    let mut mixed = cfg.clone();
    mixed.extra_data = vec![col, dir.join("other")];
    mixed.out = dir.join("out-mixed");
    let e = train(&mixed, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("150 cm") && e.contains("75 cm"), "{e}");
    assert!((c.view_fov_deg - 55.4).abs() < 0.2, "{}", c.view_fov_deg);
    assert!(c.provenance.data.as_deref().unwrap().contains("collect"));
    assert!(c.metrics.contains_key("test_rmse_deg"), "{:?}", c.metrics);
    assert!(!m
        .contract()
        .warnings
        .iter()
        .any(|w| w.contains("camera mismatch")));
    // eval reads the same sets at the model's geometry.
    let e = crate::eval::evaluate_model(
        &model,
        &dir.join("rec"),
        &crate::eval::EvalConfig::default(),
    )
    .unwrap();
    assert!(e.overall.n > 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn view_sets_of_another_geometry_are_refused_by_train_and_eval() {
    use crate::model::arch::InputGeometry;
    use crate::viewset::{record_views, set_dir_name, ViewRecordConfig};
    use crate::world::Family;
    let dir = tmpdir("geometry");
    // Centre-square pictures (the default geometry) ...
    let set = record_views(&ViewRecordConfig {
        seed: 7,
        family: Family::Tunnel,
        split: Some("train".into()),
        spacing_cm: 200.0,
        per_station: 1,
        ..ViewRecordConfig::default()
    })
    .unwrap();
    assert_eq!(set.meta.geometry(), InputGeometry::centre_square(101));
    let rec = dir.join("rec");
    set.save(&rec.join(set_dir_name(Family::Tunnel, 7)))
        .unwrap();
    // ... are not a full-frame network's input.
    let full = Arch::preset("small-bins-full-frame").unwrap();
    let cfg = TrainConfig::new(rec.clone(), full.clone(), Recipe::fast(), 1, dir.join("o"));
    let e = train(&cfg, &mut |_| {}).unwrap_err().to_string();
    assert!(
        e.contains("full-frame") && e.contains("centre-square"),
        "{e}"
    );
    // A full-frame model is refused by eval on them too.
    let model = dir.join("ff.onnx");
    let w = crate::model::arch_onnx::seeded_weights(&full, 1).unwrap();
    let mut c = ModelContract::for_arch(&full, String::new());
    c.trained = true;
    write_arch_model(&model, &full, &w, c).unwrap();
    let e = crate::eval::evaluate_model(&model, &rec, &crate::eval::EvalConfig::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("the model takes full-frame"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Each head (regression, class3, bins) at each crop (centre square, whole frame; one of them
/// not square) and a stack of two pictures: view sets recorded at the network's geometry, a few
/// training steps, the export loaded by the flight runtime, and one `sim-eval` flight with it.
#[test]
fn every_head_and_geometry_trains_exports_and_flies_one_sim_eval_flight() {
    use crate::closedloop::eval::{run, EvalConfig, Policy};
    use crate::model::arch::InputGeometry;
    use crate::viewset::{record_views, set_dir_name, ViewRecordConfig};
    use crate::world::Family;
    let square = InputGeometry::centre_square(101);
    let cases = [
        ("leaky0.05", square),
        ("leaky0.05", InputGeometry::full_frame(101, 101)),
        ("leaky0.05-class3", square),
        ("leaky0.05-class3", InputGeometry::full_frame(101, 101)),
        ("small-bins-centre-square", square),
        ("small-bins-full-frame", InputGeometry::full_frame(128, 96)),
        (
            "small-bins-full-frame-2x1s",
            InputGeometry {
                frames: 2,
                frame_gap_s: 1.0,
                ..InputGeometry::full_frame(64, 48)
            },
        ),
    ];
    for (preset, geometry) in cases {
        let dir = tmpdir("head-geometry");
        let mut arch = Arch::preset(preset).unwrap();
        arch.input = geometry;
        for (seed, split) in [(21u64, "train"), (22, "val")] {
            let set = record_views(&ViewRecordConfig {
                seed,
                family: Family::Hall,
                split: Some(split.into()),
                spacing_cm: 300.0,
                per_station: 1,
                geometry,
                ..ViewRecordConfig::default()
            })
            .unwrap();
            assert_eq!(
                set.picture_len(),
                geometry.width * geometry.height * 3 * geometry.frames()
            );
            set.save(&dir.join("views").join(set_dir_name(Family::Hall, seed)))
                .unwrap();
        }
        let mut recipe = Recipe::fast();
        recipe.epochs = 1;
        recipe.batch = 4;
        let mut cfg = TrainConfig::new(dir.join("views"), arch.clone(), recipe, 1, dir.join("o"));
        cfg.max_steps_per_epoch = Some(2);
        cfg.threads = 1;
        let s = train(&cfg, &mut |_| {}).unwrap();
        let model = s.model.unwrap();
        let m = YawModel::load(&model).unwrap();
        assert_eq!(m.contract().arch, arch, "{preset}");
        assert_eq!(
            m.input_shape(),
            [1, geometry.channels(), geometry.height, geometry.width]
        );
        let r = run(&EvalConfig {
            worlds: 1,
            seed: 7,
            family: Family::Hall,
            policy: Policy::Model(model.clone()),
            threads: 1,
            ..EvalConfig::default()
        })
        .unwrap();
        assert_eq!(r.flights, 1, "{preset} at {}", geometry.describe());
        assert!(r.rows[0].path_cm > 0.0);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
