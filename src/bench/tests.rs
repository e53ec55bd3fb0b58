use super::*;

#[test]
fn cube_edge_keeps_density() {
    assert_eq!(cube_edge(5), 7.0);
    assert_eq!(cube_edge(80), 7.0);
    let rho80 = 80.0 / 7.0f64.powi(3);
    for n in [160usize, 1000, 10000] {
        let rho = n as f64 / cube_edge(n).powi(3);
        assert!((rho - rho80).abs() < 1e-12 * rho80, "n = {n}");
    }
}

#[test]
fn paper_figures() {
    assert_eq!(paper_ms(80), Some(0.602));
    assert_eq!(paper_ms(160), None);
}

fn sample() -> Snapshot {
    let q = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
    let states = (0..3)
        .map(|k| State {
            p: Vector3::new(k as f64, 0.5, -1.0 / 3.0),
            v: Vector3::new(0.1, 0.2, 0.3 * k as f64),
            q,
            w: Vector3::new(1e-3, -2.0, 0.7),
            ft: 9.8 + k as f64,
            ftd: -0.01,
        })
        .collect();
    Snapshot {
        header: SnapshotHeader {
            n: 3,
            t: 1.25,
            scenario: "t".into(),
            alpha: 1e-4,
            tracking_beta: [1.0, 2.0, 3.0, 4.0],
            collision_beta: [5.0, 6.0, 7.0, 8.0],
            r: [0.4; 3],
            yaw_damping: None,
            mass: 1.0,
            inertia: [0.1, 0.1, 0.2],
            g: 9.8,
            leaders: vec![[[0.1, 0.2, 0.3]; 5], [[1.0; 3]; 5]],
            layout: String::new(),
            config: Some("configs/table1-safe.toml".into()),
            mode: Some("safe".into()),
        },
        states,
        leader_of: vec![0, 1, 0],
    }
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Repeated flights are the same flight: rows, peak and snapshot do not depend on `repeat`.
#[test]
fn repeated_flights_measure_the_same_flight() {
    let cfg = config::load(root().join("configs/table1.toml")).unwrap();
    let sc = scenario(&cfg, 20, 3, Some(4.0)).unwrap();
    let one = measure(sc.clone(), true, 1).unwrap();
    let three = measure(sc, true, 3).unwrap();
    assert_eq!(one.row.active_rows_mean, three.row.active_rows_mean);
    assert_eq!(one.row.active_rows_peak, three.row.active_rows_peak);
    assert!(one.row.active_rows_peak > 0);
    let (a, b) = (one.snapshot.unwrap(), three.snapshot.unwrap());
    assert_eq!(a.header.t, b.header.t);
    assert_eq!(a.states, b.states);
    for r in [&one.row, &three.row] {
        assert!(
            r.control_us_mean > 0.0 && r.control_us_mean.is_finite(),
            "{r:?}"
        );
        assert!(r.control_us_p99 >= 0.0 && r.step_us_mean > 0.0, "{r:?}");
    }
}

#[test]
fn table_names_the_config_and_the_mode() {
    let paper = config::load(root().join("configs/table1.toml")).unwrap();
    let safe = config::load(root().join("configs/table1-safe.toml")).unwrap();
    assert_eq!(mode_label(&paper).unwrap(), "paper mode");
    let label = mode_label(&safe).unwrap();
    assert!(
        label.starts_with("safe mode (sphere separation, d_safe = 0.4 m"),
        "{label}"
    );
    assert!(label.contains("envelope"), "{label}");
    let row = BenchRow {
        n: 80,
        control_us_mean: 100.0,
        control_us_p99: 200.0,
        active_rows_mean: 3.0,
        active_rows_peak: 4,
        step_us_mean: 110.0,
        peak_rss_mb: 5.0,
        config: None,
    };
    let t = table(
        &[row],
        20.0,
        0.005,
        &[(PathBuf::from("configs/table1-safe.toml"), label.clone())],
    );
    let second = t.lines().nth(1).unwrap();
    assert!(second.contains("configs/table1-safe.toml"), "{t}");
    assert!(second.contains("safe mode"), "{t}");
    // The safe set-up is table1 plus the safe sections: same swarm, law and leader.
    assert_eq!(paper.control.r, safe.control.r);
    assert_eq!(paper.control.alpha, safe.control.alpha);
    assert_eq!(paper.dt, safe.dt);
    assert_eq!(paper.vehicles.len(), safe.vehicles.len());
}

#[test]
fn safe_snapshot_re_reads_its_settings() {
    let mut s = sample();
    let from_file =
        SafeSettings::from_config(&config::load(root().join("configs/table1-safe.toml")).unwrap())
            .unwrap();
    assert!(from_file.is_some());
    assert_eq!(s.safe_settings(root()).unwrap(), from_file);
    let inputs = StepInputs::new(&s, from_file.clone());
    assert_eq!(inputs.law.safe_settings(), from_file.as_ref());
    // Paper snapshots (and older ones without `mode`) replay in paper mode.
    s.header.mode = None;
    assert_eq!(s.safe_settings(root()).unwrap(), None);
    s.header.mode = Some("safe".into());
    s.header.config = None;
    assert!(s.safe_settings(root()).is_err());
    s.header.config = Some("configs/table1.toml".into());
    assert!(
        s.safe_settings(root()).is_err(),
        "paper config for a safe snapshot"
    );
    assert_eq!(Snapshot::file_name_for(80, true), "n80-safe.snap");
    assert_eq!(Snapshot::file_name_for(80, false), Snapshot::file_name(80));
}

#[test]
fn snapshot_round_trips_bit_for_bit() {
    let dir = std::env::temp_dir().join(format!("swarmctl-snap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("s.snap");
    let s = sample();
    s.save(&path).unwrap();
    let back = Snapshot::load(&path).unwrap();
    assert_eq!(back, s);
    assert_eq!(back.targets()[1].p[0], Vector3::new(1.0, 1.0, 1.0));
    // A truncated file is an error, not a panic.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 8]).unwrap();
    assert!(matches!(
        Snapshot::load(&path),
        Err(BenchError::Snapshot { .. })
    ));
    std::fs::write(&path, b"garbage").unwrap();
    assert!(Snapshot::load(&path).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

/// A config without `[swarm] random_cube` is flown as written: its own vehicles, one row.
#[test]
fn configs_without_a_random_cube_fly_as_written() {
    let swap8 = config::load(root().join("configs/swap8.toml")).unwrap();
    let table1 = config::load(root().join("configs/table1.toml")).unwrap();
    assert!(flies_as_written(&swap8) && !flies_as_written(&table1));
    let opts = BenchOptions {
        config: root().join("configs/swap8.toml"),
        sizes: vec![5, 10],
        t_end: Some(0.5),
        seed: 1,
        snapshot_dir: None,
        repeat: 1,
        threads: 1,
    };
    assert_eq!(sizes_of(&swap8, &opts), vec![8]);
    assert_eq!(sizes_of(&table1, &opts), vec![5, 10]);
    let sc = scenario_of(&swap8, 8, 1, Some(0.5)).unwrap();
    let as_written = Scenario::from_config(&swap8).unwrap();
    assert_eq!(sc.initial[3].p, as_written.initial[3].p);
    assert_eq!(sc.steps(), 100);
    let e = scenario_of(&swap8, 9, 1, None).unwrap_err().to_string();
    assert!(e.contains("swap8.toml") && e.contains("8 vehicles"), "{e}");
    let row = run_single(&opts, 8).unwrap();
    assert_eq!(row.n, 8);
    assert!(row
        .config
        .as_deref()
        .unwrap()
        .ends_with("configs/swap8.toml"));
    let t = table(
        &[row],
        0.5,
        0.005,
        &[(opts.config.clone(), "paper mode".into())],
    );
    let line = t.lines().nth(3).unwrap();
    assert!(
        line.contains(" - ") && line.ends_with("configs/swap8.toml"),
        "{t}"
    );
}
