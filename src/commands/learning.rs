//! Worlds and learning: `world`, `sim-eval`, `train`, `eval`.

use super::*;

/// The default model's input geometry (the built-in model's, whatever `--model` says).
fn default_geometry() -> anyhow::Result<crate::model::arch::InputGeometry> {
    Ok(default_arch()?.input)
}

/// `world record --geometry flight`: a view set, with a bar over the route.
fn record_flight_views(cfg: crate::viewset::ViewRecordConfig) -> anyhow::Result<()> {
    use crate::viewset;
    let t0 = std::time::Instant::now();
    let bar = progress_bar(0, "route cm", false);
    let set = viewset::record_views_with_progress(&cfg, &|done, total| {
        bar.set_length(total);
        bar.set_position(done);
    });
    bar.finish_and_clear();
    let set = set?;
    let dir = cfg.out.join(viewset::set_dir_name(
        cfg.family.resolve(cfg.seed),
        cfg.seed,
    ));
    set.save(&dir)?;
    println!(
        "{}: {} views at {} ({} / {}, {} {}), {:.1} s",
        dir.display(),
        set.len(),
        set.meta.geometry().describe(),
        set.meta.origin,
        set.meta.split,
        set.meta.family,
        set.meta.condition,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `tello-yaw world ...`.
pub fn world(c: crate::cli::WorldCmd) -> anyhow::Result<()> {
    use crate::cli::WorldCmd;
    use crate::closedloop::record;
    use crate::world::{render, Camera, World};
    match c {
        WorldCmd::Record {
            seed,
            family,
            condition,
            geometry,
            arch,
            per_station,
            max_yaw_off,
            target_range,
            earlier,
            out,
            frames,
            width,
            split,
            preview,
            lookahead,
            lateral,
        } => {
            let geometry = geometry.unwrap_or_else(|| {
                if family == crate::world::Family::Maze {
                    "paper".into()
                } else {
                    "flight".into()
                }
            });
            if geometry == "flight" {
                let input = match &arch {
                    Some(a) => crate::model::arch::Arch::from_name_or_file(a)?.input,
                    None => default_geometry()?,
                };
                return record_flight_views(crate::viewset::ViewRecordConfig {
                    seed,
                    family,
                    condition,
                    out,
                    split,
                    per_station,
                    max_yaw_off_deg: max_yaw_off,
                    target_range_cm: target_range,
                    geometry: input,
                    earlier,
                    ..crate::viewset::ViewRecordConfig::default()
                });
            }
            if geometry != "paper" {
                usage!("--geometry must be paper or flight, got {geometry}");
            }
            if family != crate::world::Family::Maze || condition.is_some() {
                usage!(
                    "--geometry paper records the maze family only (its recovery paths and \
                     manifest layout); use --geometry flight for tunnel, rooms and hall"
                );
            }
            let bar = super::progress_bar(frames as u64, "frames", false);
            let r = record::record(
                &record::RecordConfig {
                    seed,
                    out,
                    frames,
                    width,
                    split,
                    preview,
                    lookahead_cm: lookahead,
                    lateral_cm: lateral,
                },
                &mut |done, total| {
                    bar.set_length(total as u64);
                    bar.set_position(done as u64);
                },
            );
            bar.finish_and_clear();
            let r = r?;
            for s in &r.sources {
                println!(
                    "{}: {} frames {}x{}, {} / {}",
                    s.path, s.frames, s.width, s.height, s.kind, s.split
                );
            }
            println!(
                "manifest {} (path {:.1} m, {:.1} s)",
                r.manifest,
                r.path_cm / 100.0,
                r.seconds
            );
        }
        WorldCmd::Render {
            seed,
            family,
            condition,
            kind,
            out,
            at,
            width,
        } => {
            let w = World::generate_in(family, condition, seed)
                .with_context(|| format!("generating world {seed}"))?;
            let p = w.path.point_at(at);
            let cam = Camera {
                x: p[0],
                y: p[1],
                z: crate::closedloop::FLIGHT_HEIGHT_CM,
                yaw: w.path.heading_at(at),
            };
            use crate::cli::RenderKind;
            match kind {
                RenderKind::Equirect => {
                    let ew = width.unwrap_or(1024);
                    record::save_png(&out, &render::equirect(&w, &cam, ew, ew / 2), ew, ew / 2)?;
                }
                RenderKind::Front => {
                    let fw = width.unwrap_or(960);
                    let fh = fw * 3 / 4;
                    let img = render::perspective(&w, &cam, fw, fh, crate::world::TELLO_HFOV_DEG);
                    record::save_png(&out, &img, fw, fh)?;
                }
                RenderKind::Map => {
                    crate::plot::save(&record::map_plot(&w, &[], 4, "")?, &out)?;
                }
            }
            println!("{}", out.display());
        }
        WorldCmd::Bench { seed, frames, json } => {
            let r = crate::closedloop::bench(seed, frames.max(1))?;
            emit(&r, json)?;
        }
    }
    Ok(())
}

/// `sim-eval`'s policy and what it flies beyond the picture's edge.
fn sim_eval_policy(
    a: &crate::cli::SimEvalArgs,
) -> anyhow::Result<(
    crate::closedloop::eval::Policy,
    crate::closedloop::eval::BeyondEdge,
)> {
    use crate::cli::{BeyondEdgeKind, PolicyKind, StackKind};
    use crate::closedloop::eval::{BeyondEdge, Policy};
    let policy = match a.policy {
        PolicyKind::Model => Policy::Model(resolve_model(&a.model.model)),
        PolicyKind::Straight => Policy::Straight,
        PolicyKind::Oracle => Policy::Oracle,
        PolicyKind::Random => Policy::Random,
        PolicyKind::OracleInView => Policy::OracleInView,
        PolicyKind::OracleEdge => Policy::OracleEdge,
    };
    let beyond_edge = match a.beyond_edge {
        BeyondEdgeKind::Network => BeyondEdge::Network,
        BeyondEdgeKind::Straight => BeyondEdge::Straight,
        BeyondEdgeKind::Oracle => BeyondEdge::Oracle,
        BeyondEdgeKind::PastView => BeyondEdge::PastView,
    };
    if beyond_edge != BeyondEdge::Network
        && (!matches!(policy, Policy::Model(_)) || a.stack != StackKind::InProcess)
    {
        usage!("--beyond-edge needs --policy model in process (it reads the oracle's target)");
    }
    Ok((policy, beyond_edge))
}

/// `tello-yaw sim-eval`.
pub fn sim_eval(a: crate::cli::SimEvalArgs) -> anyhow::Result<()> {
    use crate::closedloop::eval::{run_with_progress, EvalConfig, Outcome, Policy};
    let (policy, beyond_edge) = sim_eval_policy(&a)?;
    if !(0.0..=1.0).contains(&a.network_share) {
        usage!(
            "--network-share must be within [0, 1], got {}",
            a.network_share
        );
    }
    if let Some(r) = a.target_range {
        if !(r.is_finite() && (25.0..=1000.0).contains(&r)) {
            usage!("--target-range must be within [25, 1000] cm, got {r}");
        }
    }
    if !(a.hfov > 10.0 && a.hfov < 170.0) {
        usage!("--hfov must be within (10, 170) degrees, got {}", a.hfov);
    }
    let mut cfg = EvalConfig {
        worlds: a.worlds,
        seed: a.seed,
        starts: a.starts,
        policy,
        hfov_deg: a.hfov,
        keep_trajectories: a.plots.is_some(),
        family: a.family,
        condition: a.condition,
        latency_ms: a.latency,
        drift_cm_s: a.drift,
        threads: a.threads,
        collect: a.collect.clone(),
        network_share: a.network_share,
        target_range_cm: a.target_range.unwrap_or(crate::viewset::TARGET_RANGE_CM),
        steering: steering(a.commit_turns, a.gate, a.heading_memory, a.way_memory)?,
        continue_after_bump: a.continue_after_bump,
        faults: faults(&a.faults)?,
        beyond_edge,
        mirror_average: a.mirror_average,
        ..EvalConfig::default()
    };
    cfg.controller.forward = a.speed;
    cfg.controller.gain = a.gain;
    cfg.controller.slow_turn_deg = a.slow_turns;
    if let Err(e) = cfg.controller.validate() {
        usage!("{e}");
    }
    if !matches!(cfg.policy, Policy::Model(_)) {
        // Collected views (--collect) are made for the default model's input.
        cfg.geometry = default_geometry()?;
    }
    if let Policy::Model(p) = &cfg.policy {
        let (_, c) = crate::model::contract::load(p)
            .with_context(|| format!("loading model {}", p.display()))?;
        if let Some(w) = crate::model::contract::camera_mismatch(&c.contract, f64::from(a.hfov)) {
            eprintln!("warning: {w}");
        }
        // The oracle's labels (--collect, heading errors) as the model's training labels.
        if a.target_range.is_none() {
            cfg.target_range_cm = c
                .contract
                .label_target_range_cm
                .unwrap_or(crate::viewset::LEGACY_TARGET_RANGE_CM);
        }
        // The way memory's point lies where the labels' target does, its edge at the model's.
        if let Some(w) = cfg.steering.way.as_mut() {
            *w = w.for_view(cfg.target_range_cm, c.arch.input.view_fov_deg);
        }
    }
    let bar = progress_bar(
        (a.worlds as u64).saturating_mul(a.starts as u64),
        "flights",
        a.json,
    );
    let r = match a.stack {
        crate::cli::StackKind::InProcess => {
            run_with_progress(&cfg, &|done, _| bar.set_position(done as u64)).map_err(Into::into)
        }
        crate::cli::StackKind::Full => {
            if a.starts != 1 || a.collect.is_some() || a.continue_after_bump {
                usage!("--stack full flies one flight per world: no --starts, --collect or --continue-after-bump");
            }
            super::full_stack::run(&cfg, &bar)
        }
    };
    bar.finish_and_clear();
    let r: crate::closedloop::eval::EvalReport = r?;
    if let Some(dir) = &a.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for k in 0..a.worlds {
            let seed = a.seed + k as u64;
            let flights: Vec<(Vec<[f32; 2]>, bool)> = r
                .rows
                .iter()
                .filter(|row| row.world == seed)
                .map(|row| (row.trajectory.clone(), row.outcome == Outcome::Collision))
                .collect();
            let w = crate::world::World::generate_in(a.family, a.condition, seed)?;
            let path = dir.join(format!("world-{seed}-{}.png", r.policy));
            let crashes = flights.iter().filter(|f| f.1).count();
            let plural =
                |n: usize, what: &str| format!("{n} {what}{}", if n == 1 { "" } else { "s" });
            let what = format!(
                ": {}, {}, {}",
                r.policy,
                plural(flights.len(), "flight"),
                plural(crashes, "collision")
            );
            let img = crate::closedloop::record::map_plot(&w, &flights, 3, &what)?;
            crate::plot::save(&img, &path)?;
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("world  start_m  path_m  outcome    secs  flown_m  head_mae  yaw_mae");
        for row in &r.rows {
            println!(
                "{:5}  {:7.1}  {:6.1}  {:9}  {:5.1}  {:7.1}  {:8.1}  {:7.1}",
                row.world,
                row.start_s_cm / 100.0,
                row.path_cm / 100.0,
                format!("{:?}", row.outcome).to_lowercase(),
                row.seconds,
                row.distance_cm / 100.0,
                row.heading_mae_deg,
                row.yaw_vs_path_mae_deg
            );
        }
        println!(
            "policy {} ({} / {}): {} flights in {} worlds, success {:.1} % (95 % CI {:.1}-{:.1}), \
             collisions {}, timeouts {}, mean distance before failure {}, heading MAE {:.1}°, \
             yaw-vs-path MAE {:.1}°",
            r.policy,
            r.family,
            r.condition,
            r.flights,
            r.worlds,
            100.0 * r.success_rate,
            100.0 * r.success_ci95[0],
            100.0 * r.success_ci95[1],
            r.collisions,
            r.timeouts,
            r.mean_distance_before_failure_cm
                .map_or("-".into(), |d| format!("{:.1} m", d / 100.0)),
            r.heading_mae_deg,
            r.yaw_vs_path_mae_deg
        );
        println!(
            "  {:.0} virtual s in {:.1} wall s ({:.0}x real time)",
            r.virtual_seconds, r.wall_seconds, r.speedup
        );
    }
    Ok(())
}

/// `tello-yaw train`: one run per seed, each in `OUT/seed-N` when several.
pub fn train(a: crate::cli::TrainArgs) -> anyhow::Result<()> {
    #[cfg(not(feature = "train"))]
    {
        let _ = a;
        bail!("this binary was built without the `train` feature (rebuild with default features)");
    }
    #[cfg(feature = "train")]
    {
        use crate::train::{Recipe, TrainConfig};
        crate::train::keep_freed_memory();
        // Neither flag: the paper's network on a 360° dataset, the default model's on view sets.
        let arch = resolve_arch(a.variant.as_deref(), a.arch.as_deref(), || {
            match a.data.first() {
                Some(d) if d.join("manifest.json").exists() => paper_default_arch(),
                _ => default_arch(),
            }
        })?;
        let mut recipe = Recipe::by_name(&a.recipe)?;
        if let Some(e) = a.epochs {
            recipe.epochs = e;
        }
        if let Some(b) = a.batch {
            recipe.batch = b;
        }
        if let Some(lr) = a.lr {
            recipe.lr = lr;
        }
        recipe.beyond_edge_weight = a.beyond_edge_weight;
        recipe.schedule = match a.schedule {
            crate::cli::LrSchedule::Exponential => crate::train::Schedule::Exponential,
            crate::cli::LrSchedule::Cosine => crate::train::Schedule::Cosine,
        };
        let back = crate::dataset::BackMapping::ALL
            .into_iter()
            .find(|m| m.as_str() == a.back_mapping)
            .with_context(|| {
                format!(
                    "unknown back mapping {:?} (rotate, mirror, paper)",
                    a.back_mapping
                )
            })?;
        let mut summaries = Vec::new();
        for k in 0..a.seeds.max(1) {
            let seed = a.seed + k;
            let out = if a.seeds > 1 {
                a.out.join(format!("seed-{seed}"))
            } else {
                a.out.clone()
            };
            let first = a.data.first().cloned().context("--data is required")?;
            let mut cfg = TrainConfig::new(first, arch.clone(), recipe.clone(), seed, out);
            cfg.extra_data = a.data.iter().skip(1).cloned().collect();
            cfg.resume = a.resume;
            cfg.threads = a.threads.max(1);
            cfg.beta_deg = a.beta;
            cfg.generator.back_mapping = back;
            if let Some(v) = a.views_per_frame {
                cfg.generator.views_per_frame = v;
            }
            if let Some(f) = a.frame_step {
                cfg.generator.frame_step = f;
            }
            if let Some(f) = a.fov {
                cfg.generator.fov_deg = f;
            }
            eprintln!(
                "training {} seed {seed}: {}",
                arch.summary(),
                recipe.describe_for(crate::viewset::has_view_sets(&cfg.data))
            );
            // In a terminal: a bar over the epochs, the step line as its message, each finished
            // epoch and note above it. Otherwise (a log file, CI): the lines as they come.
            let bar = progress_bar(cfg.recipe.epochs as u64, "epochs", false);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{prefix} [{bar:24}] {pos}/{len} {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            let s = crate::train::train(&cfg, &mut |p| {
                use crate::train::Progress;
                if bar.is_hidden() {
                    eprintln!("{p}");
                    return;
                }
                match p {
                    Progress::Step {
                        epoch,
                        step,
                        samples_per_s,
                        eta_s,
                        loss,
                        ..
                    } => {
                        bar.set_position(*epoch as u64);
                        bar.set_message(format!(
                            "step {step}, loss {loss:.4}, {samples_per_s:.0} samples/s{}",
                            eta_s.map_or(String::new(), |e| format!(", {e:.0} s left"))
                        ));
                    }
                    Progress::Epoch { epoch, .. } => {
                        bar.set_position(*epoch as u64 + 1);
                        bar.println(p.to_string());
                    }
                    Progress::Note(_) => bar.println(p.to_string()),
                }
            });
            bar.finish_and_clear();
            let s = s.with_context(|| format!("training {} seed {seed}", arch.name))?;
            if let Some(t) = &s.test {
                println!(
                    "seed {seed}: test RMSE {:.4} ({:.2}°) MAE {:.4} ({:.2}°) R² {:.4}",
                    t.rmse, t.rmse_deg, t.mae, t.mae_deg, t.r2
                );
            }
            if let Some(c) = &s.test_class3 {
                println!(
                    "seed {seed}: test 3-class accuracy {:.4} (β {}°)",
                    c.accuracy, c.beta_deg
                );
            }
            match &s.model {
                Some(m) => println!("model: {}", m.display()),
                None => println!("weights: {}", s.weights.display()),
            }
            summaries.push(s);
        }
        if summaries.len() > 1 {
            let p = a.out.join("runs.json");
            std::fs::write(&p, serde_json::to_string_pretty(&summaries)? + "\n")
                .with_context(|| format!("writing {}", p.display()))?;
            println!("all runs: {}", p.display());
        }
        Ok(())
    }
}

/// `tello-yaw eval`.
pub fn eval(a: crate::cli::EvalArgs) -> anyhow::Result<()> {
    let mut cfg = crate::eval::EvalConfig {
        beta_deg: a.beta,
        include_manual: a.include_manual,
        mirror_average: a.mirror_average,
        plots: a.plots.clone(),
        ..Default::default()
    };
    if let Some(v) = a.views_per_frame {
        cfg.generator.views_per_frame = v;
    }
    let mut reports = Vec::new();
    for m in &a.models {
        let name = m.file_name().map_or_else(
            || m.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        let bar = progress_bar(0, &format!("{name}: pictures"), a.json);
        let r = crate::eval::evaluate_model_with_progress(m, &a.data, &cfg, &|done, total| {
            // A 360° dataset streams its test views: the count so far is all there is to show.
            bar.set_length(total.unwrap_or(done));
            bar.set_position(done);
        });
        bar.finish_and_clear();
        reports.push(r.with_context(|| format!("evaluating {}", m.display()))?);
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        for r in &reports {
            println!("{}\n", crate::eval::report_markdown(r));
        }
        if reports.len() > 1 {
            println!("## Table II\n\n{}", crate::eval::table_ii(&reports));
        }
    }
    Ok(())
}
