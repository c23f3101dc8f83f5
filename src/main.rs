//! `tello-yaw`: parse the command line, set up diagnostics, run the subcommand, map errors to an
//! exit code.

use std::process::ExitCode;

use clap::Parser;
use tello_yaw::cli::{Cli, Cmd, ModelCmd};

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .or_else(|_| tracing_subscriber::EnvFilter::try_new(&cli.log))
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
    let result = match cli.command {
        Cmd::Sim(a) => tello_yaw::commands::sim(a),
        Cmd::Info(a) => tello_yaw::commands::info(a),
        Cmd::Fly(a) => tello_yaw::commands::fly(a),
        Cmd::Demo(a) => tello_yaw::commands::demo(a),
        Cmd::Model(ModelCmd::Check { path, json }) => tello_yaw::commands::model_check(path, json),
        Cmd::Predict(a) => tello_yaw::commands::predict(a),
        Cmd::Bench(a) => tello_yaw::commands::bench(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
