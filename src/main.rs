//! `tello-yaw`: parse the command line, set up diagnostics, run the subcommand, map errors to an
//! exit code ([`tello_yaw::exit`]).

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches};
use tello_yaw::cli::{Cli, Cmd, ModelCmd};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

fn main() -> ExitCode {
    let matches = Cli::command().get_matches();
    let mut cli = match Cli::from_arg_matches(&matches) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    // Settings file below the command line and the environment (bad file: exit 2, like clap).
    if let Err(e) = tello_yaw::commands::apply_settings(&mut cli, &matches) {
        eprintln!("error: {e}");
        return ExitCode::from(tello_yaw::exit::USAGE);
    }
    // `RUST_LOG`, else `--log`, else `info`: a level and `target=level` pairs (no span filters,
    // so the build needs no regex engine).
    let parse = |s: &str| s.parse::<tracing_subscriber::filter::Targets>().ok();
    let filter = std::env::var("RUST_LOG")
        .ok()
        .and_then(|s| parse(&s))
        .or_else(|| parse(&cli.log))
        .unwrap_or_else(|| {
            tracing_subscriber::filter::Targets::new()
                .with_default(tracing_subscriber::filter::LevelFilter::INFO)
        });
    // While the terminal UI owns the screen, diagnostics go to a file.
    let tui = match &cli.command {
        Cmd::Fly(a) => !a.flight.headless,
        Cmd::Demo(a) => !a.flight.headless,
        _ => false,
    };
    if tui {
        let path = cli
            .log_file
            .clone()
            .unwrap_or_else(|| "tello-yaw.log".into());
        match std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
        {
            Ok(f) => {
                let _ = tracing_subscriber::fmt()
                    .with_ansi(false)
                    .with_writer(std::sync::Mutex::new(f))
                    .finish()
                    .with(filter)
                    .try_init();
            }
            Err(e) => eprintln!(
                "warning: cannot open log file {}: {e}; diagnostics are off",
                path.display()
            ),
        }
    } else {
        let _ = tracing_subscriber::fmt()
            .with_writer(std::io::stderr)
            .finish()
            .with(filter)
            .try_init();
    }
    let result = match cli.command {
        Cmd::Sim(a) => tello_yaw::commands::sim(a),
        Cmd::Info(a) => tello_yaw::commands::info(a),
        Cmd::Fly(a) => tello_yaw::commands::fly(a),
        Cmd::Demo(a) => tello_yaw::commands::demo(a),
        Cmd::Replay(a) => tello_yaw::commands::replay(a),
        Cmd::MakeStream(a) => tello_yaw::commands::make_stream(a),
        Cmd::Views(a) => tello_yaw::commands::views(a),
        Cmd::BenchViews(a) => tello_yaw::commands::bench_views(a),
        Cmd::Model(ModelCmd::Check { path, json }) => {
            tello_yaw::commands::model_check(path, json, cli.config.as_deref())
        }
        Cmd::Model(ModelCmd::Presets { json }) => tello_yaw::commands::model_presets(json),
        Cmd::Predict(a) => tello_yaw::commands::predict(a),
        Cmd::Bench(a) => tello_yaw::commands::bench(a),
        Cmd::World(c) => tello_yaw::commands::world(c),
        Cmd::SimEval(a) => tello_yaw::commands::sim_eval(a),
        Cmd::Train(a) => tello_yaw::commands::train(a),
        Cmd::Eval(a) => tello_yaw::commands::eval(a),
        Cmd::Plot(c) => tello_yaw::commands::plot(c),
        Cmd::Completions { shell } => tello_yaw::commands::completions(shell),
        Cmd::Manpage => tello_yaw::commands::manpage(),
        Cmd::Config { json } => tello_yaw::commands::config(cli.config.as_deref(), json),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", tello_yaw::commands::error_text(&e));
            ExitCode::from(tello_yaw::exit::code(&e))
        }
    }
}
