//! `swarmctl sweep --shard K/S` and `swarmctl sweep-merge`: the merged outputs are those of the
//! sweep flown in one piece, seed by seed, histograms included; shards of different sweeps, a
//! missing shard and a repeated one are refused, naming the file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;
use swarmctl::sim::shard::{sha256_hex, Shard};

mod common;

const CONFIG: &str = "configs/swap8-safe.toml";
const SEEDS: &str = "7";

fn swarmctl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_swarmctl"))
        .args(args)
        .current_dir(common::root())
        .output()
        .expect("running swarmctl")
}

fn ok(args: &[&str]) {
    let o = swarmctl(args);
    assert_eq!(
        o.status.code(),
        Some(0),
        "swarmctl {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn json(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("sweep.json")).unwrap()).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The whole sweep and its three shards (7 seeds: 2, 2 and 3 runs), into `dir`.
fn fly(dir: &Path) -> (PathBuf, Vec<PathBuf>) {
    let whole = dir.join("whole");
    ok(&["sweep", CONFIG, "--seeds", SEEDS, "--out", s(&whole)]);
    let shards: Vec<PathBuf> = (1..=3).map(|k| dir.join(format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        let spec = format!("{}/3", k + 1);
        ok(&[
            "sweep",
            CONFIG,
            "--seeds",
            SEEDS,
            "--shard",
            &spec,
            "--out",
            s(d),
        ]);
    }
    (whole, shards)
}

#[test]
fn merged_shards_equal_the_whole_sweep_and_bad_sets_are_refused() {
    let dir = common::scratch("sweep-shards", "merge");
    let (whole, shards) = fly(&dir);

    // Each shard holds its contiguous seed range, and says so.
    let expect = [(0, 2), (2, 4), (4, 7)];
    for (d, (a, b)) in shards.iter().zip(expect) {
        let v = json(d);
        let seeds: Vec<u64> = v["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["seed"].as_u64().unwrap())
            .collect();
        assert_eq!(seeds, (a..b).collect::<Vec<u64>>(), "{}", d.display());
        assert_eq!(v["provenance"]["seed_start"], a);
        assert_eq!(v["provenance"]["seed_end"], b);
        assert_eq!(v["provenance"]["seeds_total"], 7);
    }

    // Merged in any order: the whole sweep's sweep.json but for provenance.merged_shards.
    let merged = dir.join("merged");
    let (s1, s2, s3) = (s(&shards[0]), s(&shards[1]), s(&shards[2]));
    ok(&["sweep-merge", s3, s1, s2, "--out", s(&merged)]);
    let mut w = json(&whole);
    let mut m = json(&merged);
    assert_eq!(w["provenance"]["merged_shards"], 0);
    assert_eq!(m["provenance"]["merged_shards"], 3);
    let runs = w["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 7);
    for (a, b) in runs.iter().zip(m["runs"].as_array().unwrap()) {
        assert_eq!(a, b, "seed {}", a["seed"]);
    }
    assert_eq!(w["summary"], m["summary"]);
    w["provenance"]["merged_shards"] = 0.into();
    m["provenance"]["merged_shards"] = 0.into();
    assert_eq!(w, m);
    let sha = w["provenance"]["config_sha256"].as_str().unwrap();
    assert_eq!(sha.len(), 64, "{sha}");
    for png in ["closest_hist.png", "tilt_hist.png"] {
        let a = std::fs::read(whole.join(png)).unwrap();
        let b = std::fs::read(merged.join(png)).unwrap();
        assert!(a == b, "{png} differs");
    }

    // A missing shard, a repeated one, and a shard of another sweep are errors (exit 2).
    let refused = |args: &[&str], says: &str| {
        let o = swarmctl(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    };
    let out = dir.join("refused");
    refused(
        &["sweep-merge", s1, s3, "--out", s(&out)],
        "shard 2/3 missing",
    );
    refused(
        &["sweep-merge", s1, s2, s2, s3, "--out", s(&out)],
        "shard 2/3 is in both",
    );
    let other = dir.join("other");
    ok(&[
        "sweep",
        CONFIG,
        "--seeds",
        SEEDS,
        "--offset",
        "0.2",
        "--shard",
        "2/3",
        "--out",
        s(&other),
    ]);
    refused(
        &["sweep-merge", s1, s(&other), s3, "--out", s(&out)],
        &format!(
            "{}: provenance.offset_m is 0.2",
            other.join("sweep.json").display()
        ),
    );
    refused(
        &["sweep-merge", s(&whole), "--out", s(&out)],
        "no provenance.shard",
    );
    assert!(!out.exists(), "a refused merge wrote outputs");
}

#[test]
fn bad_shard_values_are_refused_before_any_run() {
    for (spec, says) in [
        ("0/4", "K must be between 1 and S"),
        ("3", "expected K/S"),
        ("8/8", "8 shards of 7 seeds"),
    ] {
        let out = common::scratch("sweep-shards", "bad");
        let o = swarmctl(&[
            "sweep",
            CONFIG,
            "--seeds",
            SEEDS,
            "--shard",
            spec,
            "--out",
            s(&out),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{spec}: {err}");
        assert!(err.contains(says), "{spec}: {err}");
    }
}

#[test]
fn shards_parse_and_cover_the_seeds_in_order_without_overlap() {
    assert_eq!(Shard::parse("2/4").unwrap(), Shard { index: 2, count: 4 });
    for bad in ["", "3", "0/4", "5/4", "1/0", "a/4", "1/b", "-1/4"] {
        let e = Shard::parse(bad).unwrap_err();
        assert!(
            e.to_string().starts_with(&format!("--shard {bad}: ")),
            "{e}"
        );
    }
    for (n, s) in [(40, 4), (7, 3), (10, 10), (101, 8), (1, 1)] {
        let mut next = 0;
        for k in 1..=s {
            let r = Shard { index: k, count: s }.seeds(n).unwrap();
            assert_eq!(r.start, next, "{n} seeds, shard {k}/{s}");
            assert!(r.end > r.start, "{n} seeds, shard {k}/{s} empty");
            next = r.end;
        }
        assert_eq!(next, n as u64);
    }
    assert_eq!(Shard { index: 2, count: 3 }.seeds(7).unwrap(), 2..4);
    let e = Shard { index: 1, count: 5 }.seeds(4).unwrap_err();
    assert!(e.to_string().contains("5 shards of 4 seeds"), "{e}");
}

#[test]
fn sha256_is_the_standard_one() {
    assert_eq!(
        sha256_hex(b"abc"),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
}

#[test]
fn a_failed_runs_nan_figures_read_back_as_written() {
    use swarmctl::record::verdict::{Check, Reason, Verdict};
    use swarmctl::sim::sweep::SweepRun;
    let reason = Reason {
        check: Check::Error,
        who: String::new(),
        t_s: f64::NAN,
        first_t_s: f64::NAN,
        value: f64::NAN,
        limit: f64::NAN,
        unit: String::new(),
        message: "t = 1.000 s: the law failed".into(),
    };
    let run = SweepRun {
        seed: 3,
        closest_m: None,
        closest_after_1s_m: Some(0.1 + 0.2),
        settled: false,
        settle_5cm_s: None,
        max_tilt_deg: f64::NAN,
        min_thrust_mg: f64::NAN,
        max_thrust_mg: 1.0 / 3.0,
        max_rate_rad_s: f64::NAN,
        chatter: 0,
        error: Some("t = 1.000 s: the law failed".into()),
        verdict: Verdict::from_reasons(vec![reason]),
    };
    let text = serde_json::to_string(&run).unwrap();
    assert!(text.contains("\"max_tilt_deg\":null"), "{text}");
    let back: SweepRun = serde_json::from_str(&text).unwrap();
    assert_eq!(serde_json::to_string(&back).unwrap(), text);
    assert!(back.max_tilt_deg.is_nan() && back.verdict.reasons[0].t_s.is_nan());
    assert_eq!(back.max_thrust_mg, 1.0 / 3.0);
    assert_eq!(back.closest_after_1s_m, Some(0.1 + 0.2));
    // A verdict whose result contradicts its reasons is refused.
    let bad = text.replace("\"result\":\"fail\"", "\"result\":\"pass\"");
    let e = serde_json::from_str::<SweepRun>(&bad).unwrap_err();
    assert!(
        e.to_string().contains("does not match its 1 reasons"),
        "{e}"
    );
}
