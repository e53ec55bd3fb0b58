//! One naming of the drones: the config's vehicle names head the CSV columns, list the per-drone
//! figures of `summary.json` and label the plots, for the wide and the long tables alike.

use std::path::{Path, PathBuf};

use swarmctl::{config, record, sim};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmctl-names-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `configs/swap8-safe.toml` with its vehicles renamed `east-1` … (drone3 keeps its name).
fn named_config() -> (config::Config, Vec<String>) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let file = root.join("configs/swap8-safe.toml");
    let mut text = std::fs::read_to_string(&file).unwrap();
    let mut names = Vec::new();
    for k in 1..=8 {
        let from = format!("name = \"drone{k}\"\n");
        assert!(text.contains(&from), "{from}");
        if k != 3 {
            text = text.replace(&from, &format!("name = \"east-{k}\"\n"));
        }
        names.push(match k {
            3 => "drone3".to_string(),
            _ => format!("east-{k}"),
        });
    }
    let mut cfg = config::from_str(&text, &file).unwrap();
    cfg.t_end = 0.2;
    (cfg, names)
}

#[test]
fn csv_json_and_plots_use_the_configs_names() {
    let (cfg, names) = named_config();
    assert_eq!(names.len(), 8);
    let sc = record::Scenario::from_config(&cfg).unwrap();
    assert_eq!(sc.names, names);
    let out = tmp("wide");
    let stream = record::stream::StreamOptions {
        record_every: 1,
        plots: true,
    };
    let summary = sim::fly(sc, &out, stream, sim::RunOptions::default(), None).unwrap();
    assert_eq!(summary.drones, names);
    let csv = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    for n in &names {
        for c in ["x", "vz", "thrust_n", "tracking_error_m"] {
            let col = format!("{c}_{n}");
            assert!(header.contains(&col.as_str()), "no column {col}");
        }
    }
    // No index-suffixed columns are left.
    assert!(!header
        .iter()
        .any(|h| h.ends_with("_0") || h.ends_with("_7")));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let drones: Vec<&str> = json["drones"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(drones, names);
    assert_eq!(json["final_tracking_error_m"].as_array().unwrap().len(), 8);
    assert_eq!(json["final_figures_at"], "end of flight");
    for p in ["trajectories.png", "min_distance.png", "thrust.png"] {
        assert!(out.join(p).exists(), "{p}");
    }
}

#[test]
fn the_names_header_the_columns_of_the_long_tables_too() {
    let (cfg, names) = named_config();
    let sc = record::Scenario::from_config(&cfg).unwrap();
    // The long table's `drone` column holds the same names.
    let out = tmp("long");
    std::fs::create_dir_all(&out).unwrap();
    let mut rec = record::Recorder::new(&sc);
    let lo = sc.leader_of.clone();
    rec.samples = sim::run(sc.clone(), sim::RunOptions::default())
        .unwrap()
        .samples;
    let ids = record::output::DroneIds {
        names: &sc.names,
        networks: &sc.networks,
        sysids: &sc.sysids,
    };
    let mut lines = String::new();
    record::output::drone_lines(&mut lines, &rec.samples[0], ids);
    let col: Vec<&str> = lines
        .lines()
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert_eq!(col, names);
    assert_eq!(rec.summary(&lo).drones, names);
}
