//! Settings of `fly` and `demo` from a file and the environment, below the command line.
//!
//! Precedence: command line > `TELLO_YAW_*` environment variables > `tello-yaw.toml` >
//! built-in defaults. The file is `--config PATH`, else `./tello-yaw.toml`, else
//! `tello-yaw/tello-yaw.toml` in the platform's config directory; its keys are the long option
//! names at top level (`gain = 1.5`, `max-yaw = 40`, `drone = "192.168.10.1:8889"`).
//! clap applies the environment (each option's `env`); [`apply`] fills in from the file what
//! neither the command line nor the environment set, and says where each value came from.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use clap::parser::ValueSource;
use clap::ArgMatches;
use serde::{Deserialize, Serialize};

use crate::cli::{DroneArgs, FlightArgs};

/// The file looked for in the working directory and the config directory.
pub const FILE_NAME: &str = "tello-yaw.toml";

/// The settings a file may hold (all optional).
#[derive(Debug, Default, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct FileSettings {
    /// `--gain`.
    pub gain: Option<f32>,
    /// `--deadband`.
    pub deadband: Option<f32>,
    /// `--max-yaw`.
    pub max_yaw: Option<i8>,
    /// `--speed` (the Auto forward stick).
    pub speed: Option<i8>,
    /// `--rc-hz`.
    pub rc_hz: Option<f64>,
    /// `--drone`.
    pub drone: Option<SocketAddr>,
    /// `--model`.
    pub model: Option<PathBuf>,
    /// `--record`.
    pub record: Option<PathBuf>,
}

/// A settings file as read.
#[derive(Debug, Clone, PartialEq)]
pub struct SettingsFile {
    /// Where it is.
    pub path: PathBuf,
    /// What it says.
    pub values: FileSettings,
}

/// A bad settings file.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// It could not be read.
    #[error("cannot read settings file {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// It is not valid TOML for these keys (the message names the line and the key).
    #[error("bad settings file {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// toml's message, with line, column and the offending text.
        message: String,
    },
    /// A value out of its range.
    #[error("bad settings file {path}, line {line}: `{key}` {reason}")]
    Range {
        /// The file.
        path: PathBuf,
        /// 1-based line of the key.
        line: usize,
        /// The key.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// The platform's per-user config directory (`$XDG_CONFIG_HOME` or `~/.config`; on macOS
/// `~/Library/Application Support`).
pub fn config_dir() -> Option<PathBuf> {
    if cfg!(target_os = "macos") {
        return std::env::var_os("HOME")
            .map(|h| PathBuf::from(h).join("Library/Application Support"));
    }
    std::env::var_os("XDG_CONFIG_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".config")))
}

/// The settings file in effect: `explicit` (which must exist), else `cwd/tello-yaw.toml`, else
/// the one in `config_dir/tello-yaw/`, else none.
pub fn find(
    explicit: Option<&Path>,
    cwd: &Path,
    config_dir: Option<&Path>,
) -> Result<Option<SettingsFile>, SettingsError> {
    let candidates: Vec<PathBuf> = match explicit {
        Some(p) => return read(p).map(Some),
        None => std::iter::once(cwd.join(FILE_NAME))
            .chain(config_dir.map(|d| d.join("tello-yaw").join(FILE_NAME)))
            .collect(),
    };
    for p in candidates {
        if p.is_file() {
            return read(&p).map(Some);
        }
    }
    Ok(None)
}

/// Reads and checks one file.
pub fn read(path: &Path) -> Result<SettingsFile, SettingsError> {
    let text = std::fs::read_to_string(path).map_err(|source| SettingsError::Read {
        path: path.into(),
        source,
    })?;
    Ok(SettingsFile {
        path: path.into(),
        values: parse(path, &text)?,
    })
}

/// Parses and range-checks a file's text.
pub fn parse(path: &Path, text: &str) -> Result<FileSettings, SettingsError> {
    let v: FileSettings = toml::from_str(text).map_err(|e| SettingsError::Parse {
        path: path.into(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let bad = |key: &'static str, reason: String| SettingsError::Range {
        path: path.into(),
        line: line_of(text, key),
        key,
        reason,
    };
    if let Some(s) = v.speed.filter(|s| !(0..=100).contains(s)) {
        return Err(bad("speed", format!("= {s}: must be within 0..=100")));
    }
    if let Some(s) = v.max_yaw.filter(|s| !(0..=100).contains(s)) {
        return Err(bad("max-yaw", format!("= {s}: must be within 0..=100")));
    }
    if let Some(g) = v.gain.filter(|g| !(g.is_finite() && *g > 0.0)) {
        return Err(bad("gain", format!("= {g}: must be a positive number")));
    }
    if let Some(d) = v
        .deadband
        .filter(|d| !(d.is_finite() && *d >= 0.0 && *d < 90.0))
    {
        return Err(bad(
            "deadband",
            format!("= {d}: must be within [0, 90) degrees"),
        ));
    }
    if let Some(r) = v.rc_hz.filter(|r| !(1.0..=100.0).contains(r)) {
        return Err(bad("rc-hz", format!("= {r}: must be within 1..=100")));
    }
    Ok(v)
}

/// The 1-based line on which `key` is set (1 if it cannot be found).
fn line_of(text: &str, key: &str) -> usize {
    text.lines()
        .position(|l| {
            l.trim_start()
                .strip_prefix(key)
                .is_some_and(|rest| rest.trim_start().starts_with('='))
        })
        .map_or(1, |i| i + 1)
}

/// Where a setting's value came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Origin {
    /// The built-in default (or unset).
    Default,
    /// A settings file.
    File,
    /// An environment variable.
    Env,
    /// The command line.
    CommandLine,
}

/// One effective setting.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Effective {
    /// The long option name (also the file key).
    pub key: &'static str,
    /// Its value as text (`null` when unset).
    pub value: Option<String>,
    /// Where it came from.
    pub origin: Origin,
    /// The file or variable it came from.
    pub from: Option<String>,
}

/// The environment variable of a key: `max-yaw` -> `TELLO_YAW_MAX_YAW`.
pub fn env_name(key: &str) -> String {
    format!("TELLO_YAW_{}", key.replace('-', "_").to_uppercase())
}

/// Fills into `flight` (and `drone`) what the file sets and neither the command line nor the
/// environment did (as `m`, the subcommand's matches, tells), and returns every setting with
/// its origin.
pub fn apply(
    flight: &mut FlightArgs,
    drone: Option<&mut DroneArgs>,
    m: &ArgMatches,
    file: Option<&SettingsFile>,
) -> Vec<Effective> {
    let f = file.map(|f| f.values.clone()).unwrap_or_default();
    let text = |v: &dyn std::fmt::Display| Some(v.to_string());
    let path = |v: &Option<PathBuf>| v.as_ref().map(|p| p.display().to_string());
    let mut out = vec![
        pick(m, file, "gain", &mut flight.gain, f.gain, |v| text(v)),
        pick(m, file, "deadband", &mut flight.deadband, f.deadband, |v| {
            text(v)
        }),
        pick(m, file, "max-yaw", &mut flight.max_yaw, f.max_yaw, |v| {
            text(v)
        }),
        pick(m, file, "speed", &mut flight.speed, f.speed, |v| text(v)),
        pick(m, file, "rc-hz", &mut flight.rc_hz, f.rc_hz, |v| text(v)),
        pick(
            m,
            file,
            "model",
            &mut flight.model.model,
            f.model.map(Some),
            path,
        ),
        pick(
            m,
            file,
            "record",
            &mut flight.record,
            f.record.map(Some),
            path,
        ),
    ];
    if let Some(d) = drone {
        out.push(pick(m, file, "drone", &mut d.drone, f.drone, |v| text(v)));
    }
    out
}

/// One setting: the command line or the environment if they set it, else the file, else the
/// default already in `field`.
fn pick<T>(
    m: &ArgMatches,
    file: Option<&SettingsFile>,
    key: &'static str,
    field: &mut T,
    from_file: Option<T>,
    show: impl Fn(&T) -> Option<String>,
) -> Effective {
    let id = key.replace('-', "_");
    let origin = match m.value_source(&id) {
        Some(ValueSource::CommandLine) => Origin::CommandLine,
        Some(ValueSource::EnvVariable) => Origin::Env,
        _ => match from_file {
            Some(v) => {
                *field = v;
                Origin::File
            }
            None => Origin::Default,
        },
    };
    let from = match origin {
        Origin::File => file.map(|f| f.path.display().to_string()),
        Origin::Env => Some(env_name(key)),
        _ => None,
    };
    Effective {
        key,
        value: show(field),
        origin,
        from,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Cmd};
    use clap::{CommandFactory, FromArgMatches};

    fn scratch(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("tello-yaw-settings-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn file_keys_are_the_long_option_names() {
        let v = parse(
            Path::new("t.toml"),
            "# flight\ngain = 1.5\nmax-yaw = 40\nspeed = 25\nrc-hz = 20.0\ndeadband = 2.0\n\
             drone = \"127.0.0.1:9000\"\nmodel = \"m.onnx\"\nrecord = \"flights\"\n",
        )
        .unwrap();
        assert_eq!(v.gain, Some(1.5));
        assert_eq!(v.max_yaw, Some(40));
        assert_eq!(v.speed, Some(25));
        assert_eq!(v.drone, Some("127.0.0.1:9000".parse().unwrap()));
        assert_eq!(v.model, Some(PathBuf::from("m.onnx")));
    }

    #[test]
    fn bad_files_name_the_key_and_the_line() {
        let p = Path::new("/etc/tello-yaw.toml");
        let e = parse(p, "gain = 1.5\nspeed = \"fast\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("/etc/tello-yaw.toml"), "{e}");
        assert!(e.contains("line 2"), "{e}");
        assert!(e.contains("speed"), "{e}");
        let e = parse(p, "gain = 1.5\n\nspeeed = 20\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("speeed"), "{e}");
        let e = parse(p, "# c\nspeed = 120\n").unwrap_err().to_string();
        assert!(
            e.contains("line 2") && e.contains("`speed`") && e.contains("0..=100"),
            "{e}"
        );
        let e = parse(p, "gain = -1.0\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("`gain`"), "{e}");
        let e = parse(p, "drone = \"127.0.0.1\"\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("drone"), "{e}");
        assert!(parse(p, "gain = [\n").is_err());
        assert_eq!(parse(p, "").unwrap(), FileSettings::default());
    }

    #[test]
    fn file_is_found_flag_then_working_directory_then_config_dir() {
        let d = scratch("find");
        let cwd = d.join("cwd");
        let cfg = d.join("cfg");
        std::fs::create_dir_all(&cwd).unwrap();
        std::fs::create_dir_all(cfg.join("tello-yaw")).unwrap();
        assert_eq!(find(None, &cwd, Some(&cfg)).unwrap(), None);
        std::fs::write(cfg.join("tello-yaw").join(FILE_NAME), "speed = 10\n").unwrap();
        let f = find(None, &cwd, Some(&cfg)).unwrap().unwrap();
        assert_eq!(f.values.speed, Some(10));
        std::fs::write(cwd.join(FILE_NAME), "speed = 20\n").unwrap();
        let f = find(None, &cwd, Some(&cfg)).unwrap().unwrap();
        assert_eq!((f.values.speed, f.path), (Some(20), cwd.join(FILE_NAME)));
        let mine = d.join("mine.toml");
        std::fs::write(&mine, "speed = 30\n").unwrap();
        let f = find(Some(&mine), &cwd, Some(&cfg)).unwrap().unwrap();
        assert_eq!(f.values.speed, Some(30));
        // A named file that is not there is an error, not a silent default.
        assert!(matches!(
            find(Some(&d.join("missing.toml")), &cwd, Some(&cfg)),
            Err(SettingsError::Read { .. })
        ));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn command_line_beats_file_beats_default() {
        let file = SettingsFile {
            path: "t.toml".into(),
            values: parse(
                Path::new("t.toml"),
                "gain = 2.0\nspeed = 25\ndrone = \"127.0.0.1:9\"\n",
            )
            .unwrap(),
        };
        let m = Cli::command()
            .try_get_matches_from(["tello-yaw", "fly", "--gain", "3"])
            .unwrap();
        let Cmd::Fly(mut a) = Cli::from_arg_matches(&m).unwrap().command else {
            panic!("not fly")
        };
        let sub = m.subcommand_matches("fly").unwrap();
        let eff = apply(&mut a.flight, Some(&mut a.drone), sub, Some(&file));
        let get = |k: &str| eff.iter().find(|e| e.key == k).unwrap().clone();
        // Whatever TELLO_YAW_* the developer has set, the command line wins...
        assert_eq!(a.flight.gain, 3.0);
        assert_eq!(get("gain").origin, Origin::CommandLine);
        // ...and the file fills what the environment did not set.
        if std::env::var_os(env_name("speed")).is_none() {
            assert_eq!(a.flight.speed, 25);
            assert_eq!(get("speed").origin, Origin::File);
            assert_eq!(get("speed").from.as_deref(), Some("t.toml"));
        }
        if std::env::var_os(env_name("drone")).is_none() {
            assert_eq!(a.drone.drone, "127.0.0.1:9".parse::<SocketAddr>().unwrap());
        }
        if std::env::var_os(env_name("deadband")).is_none() {
            assert_eq!(get("deadband").origin, Origin::Default);
            assert_eq!(a.flight.deadband, 3.0);
        }
        assert_eq!(env_name("max-yaw"), "TELLO_YAW_MAX_YAW");
    }
}
