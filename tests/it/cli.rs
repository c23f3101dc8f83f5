//! The binary as a user runs it: `tello-yaw sim` in its own process, a client on loopback.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command as Process, Stdio};
use std::time::Duration;

use tello_yaw::link::{Link, LinkConfig};
use tello_yaw::tello::command::{Command, Query};

struct Killed(std::process::Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `BIN sim --bind 127.0.0.1:0 ARGS...` and reads the address it bound.
fn start_sim(bin: &Path, args: &[&str]) -> (Killed, SocketAddr) {
    let mut child = Process::new(bin)
        .args(["sim", "--bind", "127.0.0.1:0"])
        .args(args)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let child = Killed(child);
    // "simulated Tello on 127.0.0.1:PORT (Ctrl-C to stop)"
    let mut lines = BufReader::new(stderr).lines();
    let addr = lines
        .by_ref()
        .map_while(Result::ok)
        .find_map(|l| {
            l.split("simulated Tello on ")
                .nth(1)
                .and_then(|r| r.split_whitespace().next())
                .map(str::to_owned)
        })
        .unwrap();
    // Keep draining so the child never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    (child, addr.parse().unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_process_answers_and_streams_video() {
    let bin = Path::new(env!("CARGO_BIN_EXE_tello-yaw"));
    let (child, addr) = tokio::task::spawn_blocking(move || start_sim(bin, &["--video", "test"]))
        .await
        .unwrap();
    let link = Link::start(LinkConfig::loopback(addr), None).await.unwrap();
    link.enter_sdk(3).await.unwrap();
    assert!(link
        .send(Command::Query(Query::Battery))
        .await
        .unwrap()
        .int()
        .is_some());
    link.send(Command::StreamOn).await.unwrap();
    let t0 = tokio::time::Instant::now();
    while link.counters().video_datagrams < 50 && t0.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(
        link.counters().video_datagrams >= 50,
        "{:?}",
        link.counters()
    );
    link.close();
    drop(child);
}

/// A scratch directory that sees neither the checkout nor a `models/` directory.
fn bare_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tello-yaw-it-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run_json(bin: &Path, cwd: &Path, args: &[&str]) -> serde_json::Value {
    run_json_env(bin, cwd, args, &[])
}

/// Runs `bin args` in `cwd` with `TELLO_YAW_MODEL` unset and `env` applied (`None` unsets), and
/// parses its stdout as JSON.
fn run_json_env(
    bin: &Path,
    cwd: &Path,
    args: &[&str],
    env: &[(&str, Option<&std::ffi::OsStr>)],
) -> serde_json::Value {
    let mut cmd = Process::new(bin);
    cmd.args(args)
        .current_dir(cwd)
        .env_remove("TELLO_YAW_MODEL");
    for (k, v) in env {
        match v {
            Some(v) => cmd.env(k, v),
            None => cmd.env_remove(k),
        };
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{args:?}: {e}: {}", String::from_utf8_lossy(&out.stdout)))
}

#[test]
fn copied_binary_flies_with_the_built_in_model() {
    let dir = bare_dir("copied");
    let bin = dir.join("tello-yaw");
    std::fs::copy(env!("CARGO_BIN_EXE_tello-yaw"), &bin).unwrap();
    let shipped = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/models/yaw.onnx")).unwrap();
    let sha = tello_yaw::model::contract::sha256_hex(&shipped);

    // Without a models/ directory in sight, `model check` checks the built-in model.
    let check = run_json(&bin, &dir, &["model", "check", "--json"]);
    assert_eq!(check["source"], "built-in", "{check}");
    assert_eq!(check["sha256"], sha.as_str());
    assert_eq!(check["runs"], true);

    // And a headless mission against the simulator flies it.
    let (_sim, addr) = start_sim(&bin, &["--video", "test"]);
    let drone = addr.to_string();
    let fly = run_json(
        &bin,
        &dir,
        &[
            "fly",
            "--drone",
            &drone,
            "--local",
            "127.0.0.1:0",
            "--state-bind",
            "127.0.0.1:0",
            "--video-bind",
            "127.0.0.1:0",
            "--headless",
            "--auto-for",
            "1",
            "--json",
        ],
    );
    assert_eq!(fly["model"], "built-in:yaw.onnx", "{fly}");
    assert_eq!(fly["model_sha256"], sha.as_str());
    assert_eq!(fly["landed"], true, "{fly}");
    assert!(fly["error"].is_null(), "{fly}");

    // In the checkout, ./models/yaw.onnx is a file and wins over the built-in one; the flag
    // wins over both.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let here = run_json(&bin, root, &["model", "check", "--json"]);
    assert_eq!(here["source"], "file", "{here}");
    let named = run_json(
        &bin,
        &dir,
        &[
            "model",
            "check",
            "--json",
            concat!(env!("CARGO_MANIFEST_DIR"), "/models/yaw-untrained.onnx"),
        ],
    );
    assert_eq!(named["source"], "file");
    assert_eq!(named["contract"]["trained"], false);

    // --version names the commit and the built-in model.
    let out = Process::new(&bin).arg("--version").output().unwrap();
    let v = String::from_utf8_lossy(&out.stdout);
    assert!(v.starts_with("tello-yaw 0."), "{v}");
    assert!(v.contains("commit "), "{v}");
    assert!(v.contains(&sha), "{v}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn completions_and_man_page_come_from_the_binary() {
    let bin = env!("CARGO_BIN_EXE_tello-yaw");
    for (shell, marker) in [
        ("bash", "complete -F"),
        ("zsh", "#compdef tello-yaw"),
        ("fish", "complete -c tello-yaw"),
    ] {
        let out = Process::new(bin)
            .args(["completions", shell])
            .output()
            .unwrap();
        assert!(out.status.success());
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains(marker),
            "{shell}: {}",
            &text[..text.len().min(300)]
        );
        assert!(
            text.contains("sim-eval"),
            "{shell} completes the subcommands"
        );
    }
    let out = Process::new(bin).arg("manpage").output().unwrap();
    assert!(out.status.success());
    let man = String::from_utf8_lossy(&out.stdout);
    assert!(
        man.contains(".TH tello-yaw"),
        "{}",
        &man[..man.len().min(300)]
    );
    assert!(
        man.contains(r"sim\-eval"),
        "the man page lists the subcommands"
    );
    assert!(
        Process::new(bin)
            .args(["completions", "tcsh"])
            .output()
            .unwrap()
            .status
            .code()
            == Some(2)
    );
}

/// Runs `cmd` under a pseudo-terminal (util-linux `script`) and returns all it wrote.
fn in_pty(cmd: &str) -> Option<String> {
    let out = Process::new("script")
        .args(["-q", "-e", "-c", cmd, "/dev/null"])
        .stdin(Stdio::null())
        .output()
        .ok()?;
    assert!(
        out.status.success(),
        "{cmd}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn long_commands_show_progress_in_a_terminal_only() {
    let bin = env!("CARGO_BIN_EXE_tello-yaw");
    let cmd = format!("{bin} sim-eval --family hall --worlds 3 --seed 7 --policy oracle");
    let Some(tty) = in_pty(&cmd) else {
        eprintln!("no `script` (util-linux) here: progress bar not checked");
        return;
    };
    assert!(tty.contains("flights ["), "{tty}");
    assert!(tty.contains("/3"), "{tty}");
    // JSON output, or stderr that is not a terminal: no bar.
    let json = in_pty(&format!("{cmd} --json")).unwrap_or_default();
    assert!(!json.contains("flights ["), "{json}");
    let piped = Process::new(bin)
        .args([
            "sim-eval", "--family", "hall", "--worlds", "1", "--seed", "7", "--policy", "oracle",
        ])
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&piped.stderr).contains("flights ["));
    // The 360° recording of the paper's geometry too.
    let dir = bare_dir("record-bar");
    let out = dir.to_str().unwrap();
    let rec =
        format!("{bin} world record --family maze --seed 3 --frames 12 --width 256 --out {out}");
    let tty = in_pty(&rec).unwrap_or_default();
    assert!(tty.contains("frames [") && tty.contains("/18"), "{tty}");
    let piped = Process::new(bin)
        .args(rec.split(' ').skip(1))
        .output()
        .unwrap();
    assert!(piped.status.success());
    assert!(!String::from_utf8_lossy(&piped.stderr).contains("frames ["));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bench --json` prints one JSON document on stdout and nothing else (the test stream it
/// encodes for the end-to-end figure says nothing there).
#[test]
fn bench_json_is_one_json_document() {
    let bin = env!("CARGO_BIN_EXE_tello-yaw");
    let out = Process::new(bin)
        .args(["bench", "--runs", "20", "--json", "--model", "built-in"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    assert!(
        v["inference"]["p50_ms"].as_f64().is_some_and(|p| p > 0.0),
        "{v}"
    );
    assert_eq!(v["end_to_end"]["frames"], 90, "{v}");
}

#[test]
fn settings_come_from_flags_then_environment_then_file() {
    let dir = bare_dir("settings");
    let bin = Path::new(env!("CARGO_BIN_EXE_tello-yaw"));
    std::fs::write(
        dir.join("tello-yaw.toml"),
        "gain = 2.0\nspeed = 25\nmax-yaw = 40\n",
    )
    .unwrap();
    let no_config = dir.join("none");
    let xdg = ("XDG_CONFIG_HOME", Some(no_config.as_os_str()));
    let v = run_json_env(
        bin,
        &dir,
        &["config", "--json"],
        &[
            xdg,
            ("TELLO_YAW_GAIN", Some("1.5".as_ref())),
            ("TELLO_YAW_SPEED", None),
            ("TELLO_YAW_MAX_YAW", None),
        ],
    );
    let get = |k: &str| {
        v["settings"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["key"] == k)
            .cloned()
            .unwrap()
    };
    assert_eq!(get("gain")["value"], "1.5");
    assert_eq!(get("gain")["origin"], "env");
    assert_eq!(get("speed")["value"], "25");
    assert_eq!(get("speed")["origin"], "file");
    assert_eq!(get("max-yaw")["value"], "40");
    // `model check` without a path checks the model the file names, as `fly` would fly it.
    let untrained = concat!(env!("CARGO_MANIFEST_DIR"), "/models/yaw-untrained.onnx");
    std::fs::write(
        dir.join("tello-yaw.toml"),
        format!("model = \"{untrained}\"\n"),
    )
    .unwrap();
    let v = run_json_env(bin, &dir, &["model", "check", "--json"], &[xdg]);
    assert_eq!(v["onnx_path"], untrained);
    assert_eq!(v["contract"]["trained"], false);
    // A bad file stops `fly` before it does anything, naming the key and the line, exit 2.
    std::fs::write(
        dir.join("tello-yaw.toml"),
        "gain = 2.0\n\nspeed = \"fast\"\n",
    )
    .unwrap();
    let out = Process::new(bin)
        .args(["fly", "--drone", "127.0.0.1:9", "--headless"])
        .current_dir(&dir)
        .env("XDG_CONFIG_HOME", &no_config)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 3") && err.contains("speed"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Scripts can tell failures apart by the exit code (README, `src/exit.rs`).
#[test]
fn exit_codes_say_what_failed() {
    let dir = bare_dir("exit-codes");
    let bin = Path::new(env!("CARGO_BIN_EXE_tello-yaw"));
    let code = |args: &[&str]| {
        let out = Process::new(bin)
            .args(args)
            .current_dir(&dir)
            .env("XDG_CONFIG_HOME", dir.join("none"))
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    // Unknown flag and an out-of-range value: 2.
    assert_eq!(code(&["fly", "--no-such-flag"]).0, Some(2));
    let (c, err) = code(&["bench", "--runs", "1"]);
    assert_eq!(c, Some(2), "{err}");
    // A file that is not ONNX: 4; a file that is not there: 5.
    let bogus = dir.join("bogus.onnx");
    std::fs::write(&bogus, b"this is not a protobuf").unwrap();
    let (c, err) = code(&["model", "check", bogus.to_str().unwrap()]);
    assert_eq!(c, Some(4), "{err}");
    let (c, err) = code(&["model", "check", dir.join("missing.onnx").to_str().unwrap()]);
    assert_eq!(c, Some(5), "{err}");
    // Nothing listening on the drone address: 3, after the connection attempts.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let drone = format!("127.0.0.1:{port}");
    let (c, err) = code(&["fly", "--drone", &drone, "--headless", "--auto-for", "1"]);
    assert_eq!(c, Some(3), "{err}");
    assert!(err.contains("no answer from the drone"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The inputs of the exit-code cases in `dir`: a file that is not a model, a path that does not
/// exist, an empty directory, a view set and a raw stream.
fn exit_fixtures(dir: &Path) -> [String; 5] {
    let bin = Path::new(env!("CARGO_BIN_EXE_tello-yaw"));
    let bogus = dir.join("bogus.onnx");
    std::fs::write(&bogus, b"this is not a protobuf").unwrap();
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let views = dir.join("views");
    let stream = dir.join("s.h264");
    let prep = |args: &[&str]| {
        let out = Process::new(bin).args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    prep(&["make-stream", stream.to_str().unwrap(), "--frames", "4"]);
    prep(&[
        "world",
        "record",
        "--geometry",
        "flight",
        "--family",
        "tunnel",
        "--seed",
        "3",
        "--out",
        views.to_str().unwrap(),
    ]);
    [
        bogus,
        dir.join("missing"),
        empty,
        views.join("views-tunnel-3"),
        stream,
    ]
    .map(|p| p.to_str().unwrap().to_owned())
}

/// A controller setting out of range is a bad argument (exit 2) for `fly` as for `sim-eval`,
/// before any packet is sent.
#[test]
fn bad_controller_settings_are_usage_errors() {
    let bin = env!("CARGO_BIN_EXE_tello-yaw");
    for args in [
        &[
            "fly",
            "--slow-turns",
            "0",
            "--drone",
            "127.0.0.1:9",
            "--headless",
        ][..],
        &["sim-eval", "--worlds", "1", "--slow-turns", "500"][..],
    ] {
        let out = Process::new(bin)
            .args(args)
            .env(
                "XDG_CONFIG_HOME",
                std::env::temp_dir().join("tello-yaw-no-config"),
            )
            .env_remove("TELLO_YAW_MODEL")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("slow-turn"), "{args:?}: {err}");
    }
}

/// Every command family exits with the class of what went wrong (README's table: 2 a bad value,
/// 4 a bad model, 5 bad or missing data), and says each cause once. (`world` takes no model;
/// `train` writes its model, it reads none.)
#[test]
fn each_command_family_exits_with_the_code_of_its_failure() {
    let dir = bare_dir("exit-families");
    let bin = Path::new(env!("CARGO_BIN_EXE_tello-yaw"));
    let [bogus, missing, empty, set, stream] = exit_fixtures(&dir);
    let [bogus, missing, empty, set, stream] = [
        bogus.as_str(),
        missing.as_str(),
        empty.as_str(),
        set.as_str(),
        stream.as_str(),
    ];
    let no_drone = "127.0.0.1:9";
    let cases: &[(&str, &[&str], i32)] = &[
        (
            "fly",
            &[
                "fly",
                "--faults",
                "nonsense",
                "--drone",
                no_drone,
                "--headless",
            ],
            2,
        ),
        (
            "fly",
            &["fly", "--model", bogus, "--drone", no_drone, "--headless"],
            4,
        ),
        (
            "fly",
            &["fly", "--model", missing, "--drone", no_drone, "--headless"],
            5,
        ),
        (
            "sim-eval",
            &["sim-eval", "--worlds", "1", "--latency", "5000"],
            2,
        ),
        (
            "sim-eval",
            &["sim-eval", "--worlds", "1", "--target-range", "10"],
            2,
        ),
        (
            "sim-eval",
            &[
                "sim-eval", "--worlds", "1", "--policy", "model", "--model", bogus,
            ],
            4,
        ),
        (
            "sim-eval",
            &["sim-eval", "--worlds", "1", "--collect", "/proc/x/y"],
            5,
        ),
        (
            "train",
            &["train", "--data", set, "--epochs", "0", "--out", empty],
            2,
        ),
        ("train", &["train", "--data", missing, "--out", empty], 5),
        ("train", &["train", "--data", empty, "--out", empty], 5),
        (
            "eval",
            &["eval", "--model", "built-in", "--data", set, "--beta", "-5"],
            2,
        ),
        ("eval", &["eval", "--model", bogus, "--data", set], 4),
        (
            "eval",
            &["eval", "--model", "built-in", "--data", missing],
            5,
        ),
        (
            "world",
            &[
                "world",
                "record",
                "--family",
                "tunnel",
                "--seed",
                "1",
                "--per-station",
                "0",
                "--out",
                empty,
            ],
            2,
        ),
        (
            "world",
            &[
                "world",
                "record",
                "--family",
                "tunnel",
                "--seed",
                "1",
                "--target-range",
                "10",
                "--out",
                empty,
            ],
            2,
        ),
        (
            "world",
            &[
                "world",
                "record",
                "--family",
                "maze",
                "--seed",
                "1",
                "--frames",
                "4",
                "--width",
                "64",
                "--out",
                "/proc/x/y",
            ],
            5,
        ),
        ("replay", &["replay", stream, "--scaler", "nonsense"], 2),
        ("replay", &["replay", stream, "--model", bogus], 4),
        ("replay", &["replay", missing], 5),
    ];
    for (family, args, want) in cases {
        let out = Process::new(bin)
            .args(*args)
            .current_dir(&dir)
            .env("XDG_CONFIG_HOME", dir.join("none"))
            .env_remove("TELLO_YAW_MODEL")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(*want), "{family} {args:?}: {err}");
        // Each cause once: no message of the chain repeats the one after it.
        if let Some(line) = err.lines().find(|l| l.starts_with("error: ")) {
            let parts: Vec<&str> = line["error: ".len()..].split(": ").collect();
            for w in parts.windows(2) {
                assert_ne!(w[0], w[1], "{family} {args:?}: {line}");
            }
            for os in ["No such file or directory", "buffer underflow"] {
                assert!(line.matches(os).count() <= 1, "{family} {args:?}: {line}");
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// JSON values equal but for numbers, which may differ by `tol` (relative, with 1 as the floor).
fn same_within(a: &serde_json::Value, b: &serde_json::Value, tol: f64) -> bool {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => (x - y).abs() <= tol * x.abs().max(y.abs()).max(1.0),
            _ => x == y,
        },
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same_within(x, y, tol))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| same_within(v, w, tol)))
        }
        _ => a == b,
    }
}

/// `TELLO_YAW_KERNELS` forces the project's own kernels down to their fallbacks (`scalar`: the
/// model then runs tract's convolution kernel); the prediction `predict` reports is the same.
/// (The kernel paths themselves agree bit for bit: `kernels::conv::tests`, `kernels::pconv::tests`.)
#[test]
fn forced_kernel_fallbacks_predict_the_same() {
    let dir = bare_dir("kernels");
    let bin = Path::new(env!("CARGO_BIN_EXE_tello-yaw"));
    let img = image::RgbImage::from_fn(320, 240, |x, y| {
        image::Rgb([
            (x * 7 % 256) as u8,
            (y * 13 % 256) as u8,
            ((x ^ y) % 256) as u8,
        ])
    });
    let png = dir.join("frame.png");
    img.save(&png).unwrap();
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/yaw.onnx");
    let args = ["predict", png.to_str().unwrap(), "--model", model, "--json"];
    let auto = run_json_env(bin, &dir, &args, &[("TELLO_YAW_KERNELS", None)]);
    for forced in ["avx512", "avx2", "scalar"] {
        let v = run_json_env(
            bin,
            &dir,
            &args,
            &[("TELLO_YAW_KERNELS", Some(forced.as_ref()))],
        );
        // The same answer, numbers to float rounding: `scalar` runs tract's convolution, whose
        // summation order is not the project's kernel's; the two differ in the last bits of
        // the output (-0.42303118 against -0.42303127 on this picture, in release builds
        // before the network-description work too).
        assert!(
            same_within(&v, &auto, 1e-5),
            "TELLO_YAW_KERNELS={forced}: {v} vs {auto}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `sim-eval` flies `fly`'s own flight state machine in process, with the simulator's faults,
/// and `--stack full` flies the whole UDP + H.264 path in real time (the suite's real-time smoke
/// test of the full stack: the other flights run under paused time); both report the same shape.
#[test]
fn sim_eval_flies_the_flight_core_in_process_with_faults_and_over_the_full_stack() {
    let dir = bare_dir("sim-eval-stack");
    let bin = Path::new(env!("CARGO_BIN_EXE_tello-yaw"));
    let common = [
        "sim-eval", "--family", "hall", "--worlds", "1", "--seed", "7", "--policy", "oracle",
        "--json",
    ];
    let plain = run_json(bin, &dir, &common);
    let keys =
        |v: &serde_json::Value| -> Vec<String> { v.as_object().unwrap().keys().cloned().collect() };
    assert_eq!(plain["success_rate"], 1.0, "{plain}");
    let mut lossy_args = common.to_vec();
    lossy_args.extend(["--faults", "loss=0.2"]);
    let lossy = run_json(bin, &dir, &lossy_args);
    assert_eq!(keys(&lossy), keys(&plain));
    assert_eq!(lossy["flights"], 1);
    let mut full_args = common.to_vec();
    full_args.extend(["--stack", "full"]);
    let full = run_json(bin, &dir, &full_args);
    assert_eq!(keys(&full), keys(&plain));
    assert_eq!(full["success_rate"], 1.0, "{full}");
    // Bad fault specs are a usage error.
    let bad = Process::new(bin)
        .args(["sim-eval", "--worlds", "1", "--faults", "nonsense=1"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
}

/// `train` draws a bar over its epochs in a terminal and writes plain lines to a pipe; `eval`
/// a bar over the pictures.
#[test]
fn train_and_eval_show_bars_in_a_terminal_and_lines_otherwise() {
    let bin = env!("CARGO_BIN_EXE_tello-yaw");
    let dir = bare_dir("train-progress");
    let data = dir.join("data");
    for (seed, split) in [("1", "train"), ("2", "val")] {
        let st = Process::new(bin)
            .args([
                "world", "record", "--family", "tunnel", "--seed", seed, "--split", split,
            ])
            .arg("--out")
            .arg(&data)
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
    }
    let cmd = format!(
        "{bin} train --data {} --epochs 1 --out {}",
        data.display(),
        dir.join("tty").display()
    );
    let Some(tty) = in_pty(&cmd) else {
        eprintln!("no `script` (util-linux) here: progress bar not checked");
        return;
    };
    assert!(tty.contains("epochs ["), "{tty}");
    let piped = Process::new(bin)
        .args(["train", "--epochs", "1", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(dir.join("piped"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&piped.stderr);
    assert!(piped.status.success(), "{err}");
    assert!(!err.contains("epochs ["), "{err}");
    assert!(err.contains("epoch 1/1 done"), "{err}");
    // `eval` counts the pictures of the test views.
    let model = dir.join("piped/yaw.onnx");
    let cmd = format!(
        "{bin} eval --model {} --data {}",
        model.display(),
        data.display()
    );
    let tty = in_pty(&cmd).unwrap_or_default();
    assert!(tty.contains("yaw.onnx: pictures ["), "{tty}");
    plots_come_from_the_run_and_the_reports(bin, &dir, &data);
    let _ = std::fs::remove_dir_all(dir);
}

/// The experiment loop (`scripts/dev-loop.sh`) end to end on a tiny budget: view sets recorded
/// at the network's geometry, a first training, one DAgger round (collection with the network's
/// share of the steps, aggregation of every round's pictures, training continued from the
/// previous round), the offline split and the development flights in its summary.
#[test]
fn the_experiment_loop_runs_end_to_end_on_a_tiny_budget() {
    let bin = env!("CARGO_BIN_EXE_tello-yaw");
    let dir = bare_dir("dev-loop");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/dev-loop.sh");
    // NAME ARCH FAMILIES WORLDS EPOCHS FLIGHTS ROUNDS
    let out = Process::new("bash")
        .args([
            script,
            "tiny",
            "small-bins-full-frame",
            "tunnel",
            "2",
            "1",
            "2",
            "1",
        ])
        .env("TELLO_YAW", bin)
        .env("RUNS", &dir)
        .env("DAGGER_WORLDS", "1")
        .env("TEST_WORLDS", "1")
        .current_dir(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let exp = dir.join("exp/tiny");
    let summary = std::fs::read_to_string(exp.join("summary.txt")).unwrap();
    assert!(summary.starts_with("tiny tunnel: success "), "{summary}");
    assert!(summary.contains(" of 2 flights"), "{summary}");
    assert!(summary.contains("beyond-edge side right"), "{summary}");
    assert!(summary.contains("round-1/yaw.onnx"), "{summary}");
    // Round 1 collected with the network flying every step (one round: beta 1), labelled by
    // the oracle, and trained one more epoch on the recordings and the collection together.
    let col: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(exp.join("collect-1-tunnel.json")).unwrap())
            .unwrap();
    assert!(col["collected"].as_u64().unwrap() > 0, "{col}");
    let ck: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(exp.join("round-1/checkpoint.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        ck["epochs_done"], 2,
        "one epoch in round 0, one more in round 1"
    );
    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(exp.join("round-1/yaw.json")).unwrap())
            .unwrap();
    let data = side["provenance"]["data"].as_str().unwrap();
    assert!(
        data.contains("collect-1-tunnel")
            && data.contains("views/small-bins-full-frame-range75/tunnel"),
        "{data}"
    );
    // Recorded and collected at the default label range, which the sidecar keeps.
    assert_eq!(side["label_target_range_cm"], 75.0);
    let _ = std::fs::remove_dir_all(dir);
}

/// The plots of a finished run: `train`'s own curves, `plot curves` from its summary, `eval
/// --plots` (scatter and confusion matrix), `plot success` from sim-eval reports; a file that is
/// not a report is a data error (exit 5) naming the file.
fn plots_come_from_the_run_and_the_reports(bin: &str, dir: &Path, data: &Path) {
    let size =
        |p: &Path| image::image_dimensions(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert_eq!(size(&dir.join("piped/curves.png")), (720, 480));
    let run = |args: &[&str]| {
        let out = Process::new(bin).args(args).output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let again = dir.join("again.png");
    let (c, _, err) = run(&[
        "plot",
        "curves",
        dir.join("piped").to_str().unwrap(),
        "-o",
        again.to_str().unwrap(),
    ]);
    assert_eq!(c, Some(0), "{err}");
    assert_eq!(size(&again), (720, 480));
    let plots = dir.join("plots");
    let model = dir.join("piped/yaw.onnx");
    let (c, _, err) = run(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--plots",
        plots.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(c, Some(0), "{err}");
    assert_eq!(size(&plots.join("piped-yaw-scatter.png")), (640, 600));
    assert_eq!(size(&plots.join("piped-yaw-confusion.png")), (560, 540));
    let (c, text, err) = run(&[
        "sim-eval", "--family", "hall", "--worlds", "2", "--seed", "7", "--policy", "oracle",
        "--json",
    ]);
    assert_eq!(c, Some(0), "{err}");
    let report = dir.join("hall.json");
    std::fs::write(&report, text.trim()).unwrap();
    let bars = dir.join("success.png");
    let (c, _, err) = run(&[
        "plot",
        "success",
        report.to_str().unwrap(),
        report.to_str().unwrap(),
        "-o",
        bars.to_str().unwrap(),
    ]);
    assert_eq!(c, Some(0), "{err}");
    assert_eq!(size(&bars).1, 480);
    let (c, text, err) = run(&[
        "plot",
        "success",
        model.with_extension("json").to_str().unwrap(),
        "-o",
        bars.to_str().unwrap(),
    ]);
    assert_eq!(c, Some(5), "{err}");
    assert!(
        err.contains("yaw.json is not a sim-eval --json report") && text.is_empty(),
        "{err}"
    );
}
