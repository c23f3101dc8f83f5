//! Subcommand runners: validated settings from the CLI's raw flags, a runtime, the work, a report.
//! `anyhow` lives here and in `main`, nowhere below.

use std::io::Write as _;
use std::time::Duration;

use anyhow::{bail, Context};
use serde::Serialize;

use crate::cli::{DroneArgs, InfoArgs, SimArgs};
use crate::link::{Link, LinkConfig};
use crate::sim::{SimConfig, SimServer};
use crate::tello::command::{Command, Query};
use tokio_util::sync::CancellationToken;

/// Returns a bad-argument error (exit 2, [`crate::exit::UsageError`]).
macro_rules! usage {
    ($($t:tt)*) => {
        return Err(anyhow::Error::new(crate::exit::UsageError(format!($($t)*))))
    };
}

mod flight;
mod full_stack;
mod learning;
mod model;
mod plots;
mod recordings;

/// The network a command trains or measures: `--arch NAME|FILE.json`, or the paper's
/// `--variant V` (the preset trailnet-V); with neither, `fallback()`.
pub fn resolve_arch(
    variant: Option<&str>,
    arch: Option<&str>,
    fallback: impl FnOnce() -> anyhow::Result<crate::model::arch::Arch>,
) -> anyhow::Result<crate::model::arch::Arch> {
    use crate::model::arch::{Arch, InputGeometry};
    Ok(match (variant, arch) {
        (Some(_), Some(_)) => usage!("--variant and --arch exclude each other"),
        (_, Some(a)) => Arch::from_name_or_file(a)?,
        (Some(v), None) => Arch::paper(v, InputGeometry::centre_square(101))?,
        (None, None) => fallback()?,
    })
}

/// The paper's best variant (leaky0.05) at the centre square: `bench --train`'s default and
/// `train`'s on a 360° dataset.
pub fn paper_default_arch() -> anyhow::Result<crate::model::arch::Arch> {
    use crate::model::arch::{Arch, InputGeometry};
    Ok(Arch::paper("leaky0.05", InputGeometry::centre_square(101))?)
}

/// The default model's architecture (the built-in model's, whatever `--model` says): what
/// `train` trains on view sets when neither `--arch` nor `--variant` is given, so that a view
/// set recorded at the default geometry trains without flags.
pub fn default_arch() -> anyhow::Result<crate::model::arch::Arch> {
    let (_, c) = crate::model::contract::load(&crate::model::contract::built_in_path())?;
    Ok(c.arch)
}

/// Turn commitment and confidence gating from the flags of `fly`, `demo` and `sim-eval`.
pub fn steering(
    commit: bool,
    gate: Option<f32>,
    memory: bool,
    way: bool,
) -> anyhow::Result<crate::control::flight::Steering> {
    if let Some(g) = gate {
        if !(g.is_finite() && (0.0..1.0).contains(&g)) {
            usage!("--gate must be within [0, 1), got {g}");
        }
    }
    Ok(crate::control::flight::Steering {
        commit: commit.then(crate::control::commit::CommitConfig::default),
        gate,
        memory: memory.then(crate::control::commit::MemoryConfig::default),
        way: way.then(crate::control::commit::WayConfig::default),
    })
}

pub use flight::*;
pub use learning::*;
pub use model::*;
pub use plots::plot;
pub use recordings::*;

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Prints a report as pretty JSON or as its human-readable text.
fn emit<T: Serialize + std::fmt::Display>(report: &T, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        println!("{report}");
    }
    Ok(())
}

/// A link configuration from the drone flags.
pub fn link_config(d: &DroneArgs) -> LinkConfig {
    LinkConfig {
        drone: d.drone,
        local: d.local,
        state_bind: d.state_bind,
        video_bind: Some(d.video_bind),
        ..LinkConfig::default()
    }
}

/// An error and its causes on one line (each error says what failed and leaves its cause to
/// `source()`, so nothing needs removing: [`crate::exit::causes`]).
pub fn error_text(e: &anyhow::Error) -> String {
    crate::exit::causes(e.as_ref())
}

/// Fills `fly`'s and `demo`'s options from the settings file where neither the command line nor
/// the environment set them (`m`: the whole command line's matches).
pub fn apply_settings(
    cli: &mut crate::cli::Cli,
    m: &clap::ArgMatches,
) -> Result<(), crate::settings::SettingsError> {
    use crate::cli::Cmd;
    use crate::settings;
    if !matches!(cli.command, Cmd::Fly(_) | Cmd::Demo(_)) {
        return Ok(());
    }
    let file = settings::find(
        cli.config.as_deref(),
        std::path::Path::new("."),
        settings::config_dir().as_deref(),
    )?;
    match (&mut cli.command, m.subcommand()) {
        (Cmd::Fly(a), Some(("fly", sub))) => {
            settings::apply(&mut a.flight, Some(&mut a.drone), sub, file.as_ref());
        }
        (Cmd::Demo(a), Some(("demo", sub))) => {
            settings::apply(&mut a.flight, None, sub, file.as_ref());
        }
        _ => {}
    }
    Ok(())
}

/// `tello-yaw config`: the settings `fly` would use with no flags, and where each came from.
pub fn config(config: Option<&std::path::Path>, json: bool) -> anyhow::Result<()> {
    use crate::settings;
    use clap::{CommandFactory, FromArgMatches};
    let file = settings::find(
        config,
        std::path::Path::new("."),
        settings::config_dir().as_deref(),
    )?;
    let m = crate::cli::Cli::command()
        .try_get_matches_from(["tello-yaw", "fly"])
        .context("reading the TELLO_YAW_* environment")?;
    let crate::cli::Cmd::Fly(mut a) = crate::cli::Cli::from_arg_matches(&m)?.command else {
        bail!("internal: `fly` did not parse as fly");
    };
    let sub = m
        .subcommand_matches("fly")
        .context("internal: no fly matches")?;
    let mut eff = settings::apply(&mut a.flight, Some(&mut a.drone), sub, file.as_ref());
    // An unset model is the one the lookup finds.
    for e in eff
        .iter_mut()
        .filter(|e| e.key == "model" && e.value.is_none())
    {
        e.value = Some(resolve_model(&None).display().to_string());
    }
    let file_name = file.as_ref().map(|f| f.path.display().to_string());
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "file": file_name,
                "settings": eff,
            }))?
        );
    } else {
        println!(
            "settings file: {}",
            file_name
                .as_deref()
                .unwrap_or("none (./tello-yaw.toml or the config directory)")
        );
        for e in &eff {
            let origin = match (&e.origin, &e.from) {
                (settings::Origin::Default, _) => "default".to_string(),
                (o, Some(f)) => format!("{} {f}", serde_json::to_value(o)?.as_str().unwrap_or("")),
                (o, None) => serde_json::to_value(o)?.as_str().unwrap_or("").to_string(),
            };
            println!(
                "{:<9} {:<24} {origin}",
                e.key,
                e.value.as_deref().unwrap_or("-")
            );
        }
    }
    Ok(())
}

/// A progress bar on stderr for `len` steps of `what`; hidden when stderr is not a terminal or
/// the output is JSON.
pub fn progress_bar(len: u64, what: &str, json: bool) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    let target = if json || !std::io::stderr().is_terminal() {
        indicatif::ProgressDrawTarget::hidden()
    } else {
        indicatif::ProgressDrawTarget::stderr()
    };
    let bar = indicatif::ProgressBar::with_draw_target(Some(len), target);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{prefix} [{bar:32}] {pos}/{len} {per_sec} ETA {eta} {msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(what.to_string());
    bar
}

/// The environment variable that names the default model (below `--model`).
pub const MODEL_ENV: &str = "TELLO_YAW_MODEL";

/// The model to use, first match wins: `--model`, then `TELLO_YAW_MODEL`, then
/// `models/yaw.onnx` in the working directory, then the model built into the binary. The
/// untrained placeholder is never picked: it has to be named.
pub fn resolve_model(flag: &Option<std::path::PathBuf>) -> std::path::PathBuf {
    resolve_model_in(
        flag,
        std::env::var_os(MODEL_ENV).as_deref(),
        std::path::Path::new("."),
    )
}

/// [`resolve_model`] with its environment and working directory passed in.
pub fn resolve_model_in(
    flag: &Option<std::path::PathBuf>,
    env: Option<&std::ffi::OsStr>,
    cwd: &std::path::Path,
) -> std::path::PathBuf {
    if let Some(p) = flag {
        return p.clone();
    }
    if let Some(v) = env.filter(|v| !v.is_empty()) {
        return v.into();
    }
    let local = cwd.join("models/yaw.onnx");
    if local.exists() {
        return if cwd == std::path::Path::new(".") {
            "models/yaw.onnx".into()
        } else {
            local
        };
    }
    crate::model::contract::built_in_path()
}

/// `tello-yaw completions SHELL`: the completion script on stdout.
pub fn completions(shell: clap_complete::Shell) -> anyhow::Result<()> {
    use clap::CommandFactory;
    let mut cmd = crate::cli::Cli::command();
    let mut script = Vec::new();
    clap_complete::generate(shell, &mut cmd, "tello-yaw", &mut script);
    write_stdout(&script).context("writing the completion script")
}

/// Writes to stdout; a reader that stops early (`| head`) is not an error.
fn write_stdout(bytes: &[u8]) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(bytes).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r,
    }
}

/// `tello-yaw manpage`: the man page (roff) on stdout.
pub fn manpage() -> anyhow::Result<()> {
    use clap::CommandFactory;
    let mut page = Vec::new();
    clap_mangen::Man::new(crate::cli::Cli::command())
        .render(&mut page)
        .context("rendering the man page")?;
    write_stdout(&page).context("writing the man page")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::{Path, PathBuf};

    #[test]
    fn errors_say_each_cause_once() {
        let missing = std::fs::read("/nonexistent/tello-yaw").unwrap_err();
        let os = missing.to_string();
        let e = anyhow::Error::new(crate::model::ModelError::io(
            Path::new("/nonexistent/tello-yaw"),
            missing,
        ));
        let text = error_text(&e);
        assert_eq!(text.matches(&os).count(), 1, "{text}");
        assert!(text.contains("/nonexistent/tello-yaw"), "{text}");
        // A context that adds something keeps the whole chain.
        let e = e.context("loading model x");
        let text = error_text(&e);
        assert!(text.starts_with("loading model x: "), "{text}");
        assert_eq!(text.matches(&os).count(), 1, "{text}");
    }

    #[test]
    fn model_lookup_order_is_flag_env_working_directory_built_in() {
        let empty = std::env::temp_dir().join(format!("tello-yaw-lookup-{}", std::process::id()));
        let with_models = empty.join("with");
        std::fs::create_dir_all(with_models.join("models")).unwrap();
        std::fs::write(with_models.join("models/yaw.onnx"), b"x").unwrap();
        let flag = Some(PathBuf::from("mine.onnx"));
        let env = Some(std::ffi::OsStr::new("env.onnx"));
        // The flag beats everything.
        assert_eq!(
            resolve_model_in(&flag, env, &with_models),
            PathBuf::from("mine.onnx")
        );
        // Then the environment.
        assert_eq!(
            resolve_model_in(&None, env, &with_models),
            PathBuf::from("env.onnx")
        );
        // An empty variable counts as unset.
        let blank = Some(std::ffi::OsStr::new(""));
        assert_eq!(
            resolve_model_in(&None, blank, &with_models),
            with_models.join("models/yaw.onnx")
        );
        // Then ./models/yaw.onnx.
        assert_eq!(
            resolve_model_in(&None, None, &with_models),
            with_models.join("models/yaw.onnx")
        );
        // Then the built-in model, never the untrained placeholder.
        let bare = empty.join("bare");
        std::fs::create_dir_all(&bare).unwrap();
        std::fs::write(bare.join("yaw-untrained.onnx"), b"x").unwrap();
        let p = resolve_model_in(&None, None, &bare);
        assert!(crate::model::contract::is_built_in(&p), "{}", p.display());
        assert!(crate::model::contract::is_built_in(Path::new(
            &resolve_model_in(&Some("built-in".into()), None, &bare)
        )));
        let _ = std::fs::remove_dir_all(&empty);
    }
}
