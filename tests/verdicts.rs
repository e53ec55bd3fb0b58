//! The verdict of `swarmctl sim` and `sweep` over the shipped configs, and their exit codes.

use std::path::{Path, PathBuf};
use std::process::Command;

use swarmctl::record::verdict::{self, Check};
use swarmctl::{config, record, service, sim};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmctl-verdicts-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The paper's reproductions and the check each fails on: their law is documented (README,
/// "honest facts") to let pairs deep inside its cuboid and thrust above 2 m g.
const PAPER: [(&str, Check); 3] = [
    ("swap8.toml", Check::Separation),
    ("spiral10.toml", Check::ThrustBeyondLimit),
    ("table1.toml", Check::Separation),
];

#[test]
fn every_shipped_config_sim_can_fly_gets_the_expected_verdict() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join("configs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    let mut flown = 0;
    for f in &files {
        let name = f.file_name().unwrap().to_str().unwrap();
        let cfg = config::load(f).unwrap();
        let sc = match record::Scenario::from_config(&cfg) {
            Ok(sc) => sc,
            // `hold` leaders are resolved by `swarmctl run` only.
            Err(e) => {
                assert!(e.to_string().contains("trajectory `hold`"), "{name}: {e}");
                continue;
            }
        };
        let safety = service::settings::safety_of(&cfg).unwrap();
        let lim = record::Limits::new(&cfg, &sc, safety.safety_distance_m);
        let rec = sim::run(sc, sim::RunOptions::default()).unwrap();
        let v = verdict::of_samples(lim, &rec.samples);
        println!("{name}: {}", v.human());
        if let Some((_, check)) = PAPER.iter().find(|p| p.0 == name) {
            assert_eq!(v.result, "fail", "{name}");
            assert!(
                v.reasons.iter().any(|r| r.check == *check),
                "{name}: {v:#?}"
            );
        } else {
            assert_eq!(v.result, "pass", "{name}: {v:#?}");
        }
        flown += 1;
    }
    assert!(flown >= 11, "{flown} configs flown");
}

#[test]
fn sweeps_of_the_safe_configs_pass_with_the_default_offset() {
    for file in ["swap8-safe.toml", "spiral10-safe.toml", "table1-safe.toml"] {
        let cfg = config::load(root().join("configs").join(file)).unwrap();
        let opts = sim::sweep::SweepOptions {
            seeds: 8,
            offset: 0.3,
            safety_distance_m: None,
        };
        let r = sim::sweep::sweep(&cfg, opts);
        print!("{}", sim::sweep::table(&r.summary));
        assert_eq!(r.summary.verdict.result, "pass", "{file}");
        assert!(r.summary.failed_seeds.is_empty());
        assert!(r.runs.iter().all(|x| x.verdict.passed()));
    }
}

fn swarmctl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_swarmctl"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn sim_exits_1_on_a_diverging_step_and_writes_why() {
    let dir = tmp("dt5");
    let text = std::fs::read_to_string(root().join("configs/swap8.toml"))
        .unwrap()
        .replace("dt = 0.005", "dt = 5.0");
    let cfg = dir.join("dt5.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = dir.join("out");
    let o = swarmctl(&[
        "sim",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-plots",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("verdict               FAIL"), "{stdout}");
    assert!(stdout.contains("Divergence: "), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["verdict"]["result"], "fail");
    let checks: Vec<&str> = s["verdict"]["reasons"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["check"].as_str().unwrap())
        .collect();
    assert!(
        checks.contains(&"divergence") && checks.contains(&"thrust_beyond_limit"),
        "{checks:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sim_exits_0_on_a_healthy_flight() {
    let dir = tmp("ok");
    let cfg = root().join("configs/swap8-safe.toml");
    let out = dir.join("out");
    let o = swarmctl(&[
        "sim",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-plots",
        "--t-end",
        "8",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{stdout}");
    assert!(stdout.contains("verdict               PASS"), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["verdict"]["result"], "pass");
    assert_eq!(s["verdict"]["reasons"], serde_json::json!([]));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sweep_warns_on_identical_runs_and_exits_1_on_a_failed_seed() {
    let dir = tmp("sweep");
    let cfg = root().join("configs/swap8.toml");
    let out = dir.join("out");
    let o = swarmctl(&[
        "sweep",
        cfg.to_str().unwrap(),
        "--seeds",
        "2",
        "--offset",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stderr.contains("sweep: warning: --offset 0 and no [swarm] random_cube in ")
            && stderr.contains(": all 2 runs are the same flight"),
        "{stderr}"
    );
    assert_eq!(o.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("failed runs 2 of 2 (seeds [0, 1])"),
        "{stdout}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(s["summary"]["verdict"]["result"], "fail");
    assert_eq!(s["runs"][1]["verdict"]["result"], "fail");
    let msg = s["summary"]["verdict"]["reasons"][0]["message"]
        .as_str()
        .unwrap();
    assert!(msg.starts_with("seed 0: "), "{msg}");
    // The default offset varies the runs: no warning.
    let o = swarmctl(&[
        "sweep",
        cfg.to_str().unwrap(),
        "--seeds",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!String::from_utf8_lossy(&o.stderr).contains("warning"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(s["summary"]["offset_m"], 0.3);
    let _ = std::fs::remove_dir_all(&dir);
}
