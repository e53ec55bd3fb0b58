//! The global output flags: `-v`/`-q` set the log level (RUST_LOG, when set, wins) and
//! `--log-format json` writes one JSON object per log line on stderr. Each case flies a tenth of
//! a second of `configs/swap8-safe.toml` in `swarmctl sim`, whose start is logged at info level;
//! the logging set-up itself logs at debug level.

use std::path::PathBuf;
use std::process::Command;

const INFO: &str = "sim: flying";
const DEBUG: &str = "logging to stderr";

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmctl-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// stderr of `swarmctl ARGS sim swap8-safe --t-end 0.1 --no-plots`, with RUST_LOG as given.
fn sim_stderr(name: &str, args: &[&str], rust_log: Option<&str>) -> String {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_swarmctl"));
    cmd.args(args)
        .arg("sim")
        .arg(root.join("configs/swap8-safe.toml"))
        .args(["--t-end", "0.1", "--no-plots", "--out"])
        .arg(out_dir(name))
        .env_remove("RUST_LOG");
    if let Some(v) = rust_log {
        cmd.env("RUST_LOG", v);
    }
    let out = cmd.output().expect("run swarmctl");
    assert!(out.status.success(), "{name}: {out:?}");
    String::from_utf8(out.stderr).expect("utf-8 stderr")
}

#[test]
fn v_and_q_set_the_level() {
    let plain = sim_stderr("plain", &[], None);
    assert!(plain.contains(INFO) && !plain.contains(DEBUG), "{plain}");
    let v = sim_stderr("v", &["-v"], None);
    assert!(v.contains(INFO) && v.contains(DEBUG), "{v}");
    let q = sim_stderr("q", &["-q"], None);
    assert!(!q.contains(INFO) && !q.contains(DEBUG), "{q}");
    // A flag after the subcommand works too (the flags are global).
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO_BIN_EXE_swarmctl"))
        .arg("sim")
        .arg(root.join("configs/swap8-safe.toml"))
        .args(["--t-end", "0.1", "--no-plots", "-q", "--out"])
        .arg(out_dir("q-after"))
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(!String::from_utf8_lossy(&out.stderr).contains(INFO));
    // -v and -q together are refused (exit 2, clap's usage error).
    let both = Command::new(env!("CARGO_BIN_EXE_swarmctl"))
        .args(["-v", "-q", "sim", "x.toml"])
        .output()
        .unwrap();
    assert_eq!(both.status.code(), Some(2));
}

#[test]
fn rust_log_wins_over_the_flags() {
    let s = sim_stderr("env-warn", &["-v"], Some("warn"));
    assert!(!s.contains(INFO) && !s.contains(DEBUG), "{s}");
    let s = sim_stderr("env-debug", &["-q"], Some("debug"));
    assert!(s.contains(INFO) && s.contains(DEBUG), "{s}");
}

#[test]
fn json_log_lines_parse() {
    let s = sim_stderr("json", &["-v", "--log-format", "json"], None);
    let lines: Vec<serde_json::Value> = s
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    let msg = |v: &serde_json::Value| v["fields"]["message"].as_str().unwrap_or("").to_string();
    let info = lines
        .iter()
        .find(|v| msg(v) == INFO)
        .unwrap_or_else(|| panic!("no `{INFO}` line in {s}"));
    assert_eq!(info["level"], "INFO");
    assert_eq!(info["fields"]["scenario"], "swap8-safe");
    assert_eq!(info["fields"]["drones"], 8);
    assert!(lines
        .iter()
        .any(|v| msg(v) == DEBUG && v["level"] == "DEBUG"));
}
