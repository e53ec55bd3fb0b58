//! The paper's two flights (§IV-1, §IV-2) in the in-process simulator, paper mode.

use std::path::Path;

use swarmctl::{config, record, sim};

fn fly(file: &str) -> (record::Recorder, record::Summary) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(file);
    let cfg = config::load(&path).expect("shipped config is valid");
    let sc = record::Scenario::from_config(&cfg).expect("scenario");
    let leader_of = sc.leader_of.clone();
    let rec = sim::run(sc, sim::RunOptions::default()).expect("flight completes");
    let s = rec.summary(&leader_of);
    (rec, s)
}

#[test]
fn swap8_reproduces_the_paper() {
    let (rec, s) = fly("swap8.toml");
    println!("{}", record::output::human(&s));
    // Collision rows stop being active near t = 5.4 s (paper, Fig. 4).
    let last = s
        .last_collision_active_s
        .expect("collision rows were active");
    assert!(
        (5.0..=5.8).contains(&last),
        "last collision activity at {last} s"
    );
    // Every drone within 1 cm of its goal by about 15 s.
    let settled = s.tracking_settled_1cm_s.expect("tracking settles");
    assert!(settled <= 15.5, "settled at {settled} s");
    // Final thrust within 0.01 N of m g and tilt below 0.5° after 12 s.
    for (f, mg) in s.final_thrust_n.iter().zip(&s.hover_thrust_n) {
        assert!((f - mg).abs() < 0.01, "final thrust {f} vs m g {mg}");
    }
    let tilt = rec
        .samples
        .iter()
        .filter(|x| x.t > 12.0)
        .map(|x| x.max_tilt_deg)
        .fold(0.0, f64::max);
    assert!(tilt < 0.5, "tilt after 12 s: {tilt}°");
    // Reported, not hidden: the paper's law lets the swap pass far inside the 6 m cuboid.
    assert!(s.min_pair_distance_m.unwrap() < 6.0);
}

#[test]
fn spiral10_holds_formation_and_centroid() {
    let (rec, s) = fly("spiral10.toml");
    println!("{}", record::output::human(&s));
    assert!(
        s.centroid_tracking_error_m < 1e-3,
        "centroid error {}",
        s.centroid_tracking_error_m
    );
    for (f, mg) in s.final_thrust_n.iter().zip(&s.hover_thrust_n) {
        assert!((f - mg).abs() < 0.01, "final thrust {f} vs m g {mg}");
    }
    // A stable formation after 5 s: relative positions drift slowly, all speeds bounded.
    let at = |t: f64| rec.samples.iter().find(|x| x.t >= t).unwrap();
    let end = rec.samples.last().unwrap();
    let rel = |x: &record::Sample, i: usize| {
        let c: [f64; 3] = (0..3)
            .map(|a| x.pos.iter().map(|p| p[a]).sum::<f64>() / x.pos.len() as f64)
            .collect::<Vec<_>>()
            .try_into()
            .unwrap();
        [x.pos[i][0] - c[0], x.pos[i][1] - c[1], x.pos[i][2] - c[2]]
    };
    for i in 0..s.n {
        let a = rel(at(16.0), i);
        let b = rel(end, i);
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        assert!(
            d < 0.05,
            "drone {i} still moves within the formation: {d} m in 4 s"
        );
    }
    assert!(
        end.vel.iter().all(|v| v.iter().all(|x| x.abs() < 0.05)),
        "swarm at rest at the end"
    );
}
