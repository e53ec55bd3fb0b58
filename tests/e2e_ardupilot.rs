//! End to end against swarm-sitl's ArduCopter face (`swarm-sitl --autopilot ardupilot`) over
//! real UDP on loopback, judged from the SITL's ground truth: the same swap as `e2e_sitl`'s PX4
//! flight, flown through GUIDED, GUID_OPTIONS and LAND instead of OFFBOARD and NAV_LAND.

use std::path::Path;
use std::sync::Mutex;

use swarmctl::config::{self, Config};
use swarmctl::service::demo::{demo, SitlProcess};
use swarmctl::service::run::{run, RunOptions, ServiceError};

mod common;
use common::{root, rt, scratch, sitl_bin};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Separation bound of the safe-mode swap, as in `e2e_sitl`.
const SAFE_MIN_SEPARATION_M: f64 = 1.0;

fn ardupilot_face() -> Vec<String> {
    vec!["--autopilot".into(), "ardupilot".into()]
}

/// `configs/swap8-sitl.toml` with `autopilot = "…"` on every vehicle, written to `dir`.
fn swap8_with_autopilot(dir: &Path, autopilot: Option<&str>) -> Config {
    let text = std::fs::read_to_string(root().join("configs/swap8-sitl.toml")).unwrap();
    let text = match autopilot {
        Some(a) => text
            .lines()
            .map(|l| match l.starts_with("endpoint = ") {
                true => format!("{l}\nautopilot = \"{a}\"\n"),
                false => format!("{l}\n"),
            })
            .collect(),
        None => text,
    };
    let path = dir.join("swap8-ardupilot.toml");
    std::fs::write(&path, text).unwrap();
    config::load(&path).expect("edited config is valid")
}

/// The `mode` column's values of the truth log, in order of first appearance.
fn modes_seen(truth_csv: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(truth_csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let cm = header.iter().position(|h| *h == "mode").unwrap();
    let mut out: Vec<String> = Vec::new();
    for l in lines {
        let m = l.split(',').nth(cm).unwrap_or("").to_string();
        if !out.contains(&m) {
            out.push(m);
        }
    }
    out
}

fn armed_at_end(truth_csv: &Path) -> Vec<bool> {
    let text = std::fs::read_to_string(truth_csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let ca = header.iter().position(|h| *h == "armed").unwrap();
    let mut last = std::collections::BTreeMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        last.insert(f[1].to_string(), f[ca] == "1");
    }
    last.into_values().collect()
}

#[test]
fn swap8_against_the_ardupilot_face_takes_off_swaps_lands_and_disarms() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e-ardupilot", "swap8");
    // "auto": swarmctl takes the dialect from each vehicle's HEARTBEAT (ArduPilotMega).
    let cfg = swap8_with_autopilot(&out, Some("auto"));
    let r = rt()
        .block_on(demo(
            cfg,
            &out,
            &sitl_bin(),
            &ardupilot_face(),
            std::future::pending(),
        ))
        .expect("demo runs");
    let s = &r.summary;
    println!("{}", swarmctl::service::demo::human(s));
    assert!(
        s.success,
        "every vehicle flew, landed and disarmed: {:?}",
        s.outcomes
    );
    let truth = s.truth.min_pair_distance_m.unwrap();
    assert!(
        truth >= SAFE_MIN_SEPARATION_M,
        "ground-truth closest approach {truth:.3} m"
    );
    assert_eq!(s.truth_goal_error_m.len(), 8);
    for (id, e) in &s.truth_goal_error_m {
        assert!(
            *e < 0.10,
            "vehicle {id} came within {e:.3} m of its goal only"
        );
    }
    let truth_csv = out.join("truth.csv");
    let armed = armed_at_end(&truth_csv);
    assert!(
        armed.len() == 8 && armed.iter().all(|a| !a),
        "all disarmed: {armed:?}"
    );
    // The vehicles flew the ArduCopter way: STABILIZE at boot, GUIDED, then LAND.
    let modes = modes_seen(&truth_csv);
    assert_eq!(modes, ["STABILIZE", "GUIDED", "LAND"], "{modes:?}");
}

#[test]
fn a_px4_config_against_an_ardupilot_vehicle_is_refused_before_arming() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e-ardupilot", "mismatch");
    let mut cfg = swap8_with_autopilot(&out, None);
    let truth_csv = out.join("truth.csv");
    let err = rt().block_on(async {
        let log = out.join("sitl.log");
        let sitl = SitlProcess::start(
            &sitl_bin(),
            &cfg.file,
            Some(&truth_csv),
            &ardupilot_face(),
            &log,
        )
        .await
        .unwrap();
        sitl.wire(&mut cfg).unwrap();
        let r = run(&cfg, RunOptions::default(), std::future::pending()).await;
        sitl.stop().await;
        r.expect_err("a PX4 config must not fly an ArduCopter")
    });
    let ServiceError::Link(e) = &err else {
        panic!("{err}");
    };
    let msg = e.to_string();
    assert!(
        msg.contains("autopilot = \"px4\"")
            && msg.contains("ARDUPILOTMEGA")
            && msg.contains("drone"),
        "{msg}"
    );
    assert!(armed_at_end(&truth_csv).iter().all(|a| !a), "nothing armed");
}
