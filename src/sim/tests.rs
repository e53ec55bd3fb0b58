//! The streamed flight against the in-memory one, and the online summary against a computation
//! over all samples.

use std::path::{Path, PathBuf};

use super::*;
use crate::record::output::WIDE_MAX;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmctl-sim-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn scenario(file: &str, t_end: f64) -> Scenario {
    let mut cfg = crate::config::load(root().join(file)).unwrap();
    cfg.t_end = t_end;
    Scenario::from_config(&cfg).unwrap()
}

/// The summary as JSON without the wall-clock figure.
fn json(s: &Summary) -> serde_json::Value {
    let mut v = serde_json::to_value(s).unwrap();
    v.as_object_mut().unwrap().remove("control_us_per_step");
    v
}

fn min_of(v: impl Iterator<Item = f64>) -> Option<f64> {
    v.filter(|x| x.is_finite()).reduce(f64::min)
}

fn max_of(v: impl Iterator<Item = f64>) -> f64 {
    v.fold(0.0, f64::max)
}

/// The summary's figures straight from every sample (each figure its own pass over the run).
fn check_against_all_samples(all: &[Sample], s: &Summary) {
    let last = all.last().unwrap();
    let closest = min_of(all.iter().map(|x| x.closest));
    assert_eq!(s.min_pair_distance_m, closest);
    let at = all.iter().find(|x| Some(x.closest) == closest).map(|x| x.t);
    assert_eq!(s.t_min_pair_distance_s, at);
    let after = min_of(all.iter().filter(|x| x.t >= 1.0).map(|x| x.closest));
    assert_eq!(s.closest_after_1s_m, after);
    let active = all.iter().rev().find(|x| x.stats.collision_rows > 0);
    assert_eq!(s.last_collision_active_s, active.map(|x| x.t));
    let rows: Vec<usize> = all.iter().map(|x| x.stats.collision_rows).collect();
    assert_eq!(s.max_active_rows, *rows.iter().max().unwrap());
    let mean = rows.iter().sum::<usize>() as f64 / all.len() as f64;
    assert_eq!(s.mean_active_rows, mean);
    assert_eq!(s.max_tilt_deg, max_of(all.iter().map(|x| x.max_tilt_deg)));
    let thrust = || all.iter().flat_map(|x| x.thrust.iter().copied());
    assert_eq!(s.min_thrust_n, thrust().fold(f64::INFINITY, f64::min));
    assert_eq!(s.max_thrust_n, max_of(thrust()));
    let rate = all
        .iter()
        .flat_map(|x| x.rates.iter().map(|r| r[0].hypot(r[1]).hypot(r[2])));
    assert_eq!(s.max_body_rate_rad_s, max_of(rate));
    assert_eq!(s.final_thrust_n, last.thrust);
    assert_eq!(s.final_tracking_error_m, last.tracking_error);
    let unsettled = all
        .iter()
        .rev()
        .find(|x| x.tracking_error.iter().any(|e| *e > 0.01));
    let settled = match unsettled {
        None => Some(0.0),
        Some(x) if x.t < last.t => Some(x.t + s.dt),
        Some(_) => None,
    };
    assert_eq!(s.tracking_settled_1cm_s, settled);
    let changes: usize = all
        .iter()
        .filter(|x| x.t > last.t - 5.0)
        .map(|x| x.stats.set_changes)
        .sum();
    assert_eq!(s.active_set_changes_last_5s, changes);
    assert_eq!(s.steps + 1, all.len());
}

#[test]
fn streamed_summary_equals_the_all_samples_one() {
    for (file, t_end) in [
        ("configs/swap8.toml", 6.0),
        ("configs/spiral10-safe.toml", 3.0),
    ] {
        let sc = scenario(file, t_end);
        let leader_of = sc.leader_of.clone();
        let rec = run(sc.clone(), RunOptions::default()).unwrap();
        let all = rec.summary(&leader_of);
        check_against_all_samples(&rec.samples, &all);
        // Recorded every 7th tick: the summary still takes every tick.
        let dir = out_dir(&format!("stream-{}", sc.name));
        let stream = StreamOptions {
            record_every: 7,
            plots: false,
        };
        let streamed = fly(sc, &dir, stream, RunOptions::default(), None).unwrap();
        assert_eq!(json(&streamed), json(&all), "{file}");
        let on_disk: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(
            on_disk["min_pair_distance_m"],
            json(&all)["min_pair_distance_m"]
        );
        // Header, every 7th tick from the first, and the last.
        let ticks = rec.samples.len();
        let lines = std::fs::read_to_string(dir.join("timeseries.csv"))
            .unwrap()
            .lines()
            .count();
        assert_eq!(lines, 1 + (ticks - 1).div_ceil(7) + 1, "{file}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn large_swarms_get_the_long_tables() {
    let cfg = crate::config::load(root().join("configs/table1.toml")).unwrap();
    let n = WIDE_MAX + 20;
    let sc = crate::bench::scenario(&cfg, n, 1, Some(0.05)).unwrap();
    let ticks = sc.steps() + 1;
    let dir = out_dir("long");
    let stream = StreamOptions {
        record_every: 4,
        plots: true,
    };
    let s = fly(sc, &dir, stream, RunOptions::default(), None).unwrap();
    assert!(s.min_pair_distance_m.is_some_and(|d| d > 0.0), "{s:?}");
    assert!(!dir.join("timeseries.csv").exists());
    let drones = std::fs::read_to_string(dir.join("drones.csv")).unwrap();
    let swarm = std::fs::read_to_string(dir.join("swarm.csv")).unwrap();
    let recorded = (ticks - 1).div_ceil(4) + 1;
    assert_eq!(drones.lines().count(), 1 + recorded * n);
    assert_eq!(swarm.lines().count(), 1 + recorded);
    let header: Vec<&str> = drones.lines().next().unwrap().split(',').collect();
    assert_eq!(header[..4], ["t", "drone", "network", "sysid"]);
    let row: Vec<&str> = drones.lines().nth(2).unwrap().split(',').collect();
    assert_eq!(row.len(), header.len());
    assert_eq!(row[1], "drone2");
    let first: Vec<&str> = swarm.lines().nth(1).unwrap().split(',').collect();
    // The closest pair of the first tick, to the table's six decimals.
    let closest: f64 = first[2].parse().unwrap();
    assert!(
        closest >= s.min_pair_distance_m.unwrap() - 1e-6,
        "{closest}"
    );
    for png in ["trajectories.png", "min_distance.png", "thrust.png"] {
        assert!(dir.join(png).exists(), "{png}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn default_record_rate_keeps_the_row_budget() {
    use crate::record::stream::{default_record_every, record_every_for_hz};
    assert_eq!(default_record_every(8, 0.005), 1);
    assert_eq!(default_record_every(80, 0.005), 1);
    assert_eq!(default_record_every(1000, 0.01), 1);
    assert_eq!(default_record_every(10_000, 0.01), 10);
    assert_eq!(default_record_every(10_000, 0.005), 20);
    assert_eq!(record_every_for_hz(10.0, 0.01).unwrap(), 10);
    assert_eq!(record_every_for_hz(1e6, 0.01).unwrap(), 1);
    assert!(record_every_for_hz(0.0, 0.01).is_err());
    assert!(record_every_for_hz(f64::NAN, 0.01).is_err());
}

#[test]
fn streamed_verdict_equals_the_all_samples_one_and_lands_in_summary_json() {
    let cfg = crate::config::load(root().join("configs/swap8.toml")).unwrap();
    let sc = scenario("configs/swap8.toml", 4.0);
    let limits = crate::record::Limits::new(&cfg, &sc, None);
    let rec = run(sc.clone(), RunOptions::default()).unwrap();
    let all = crate::record::verdict::of_samples(limits.clone(), &rec.samples);
    assert_eq!(
        all.result, "fail",
        "the paper swap passes inside its cuboid"
    );
    let dir = out_dir("verdict");
    let stream = StreamOptions {
        record_every: 10,
        plots: false,
    };
    let s = fly(sc, &dir, stream, RunOptions::default(), Some(limits)).unwrap();
    assert_eq!(s.verdict.as_ref(), Some(&all));
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(on_disk["verdict"]["result"], "fail");
    assert_eq!(on_disk["verdict"]["reasons"][0]["check"], "separation");
    let _ = std::fs::remove_dir_all(&dir);
}
