//! Safe mode in drone-show transitions: N drones on a square grid (3 m spacing, 10 m up), each
//! with its own waypoint leader to a slot of the same grid 10 m higher, with only
//! `[collision] model = "sphere"`, `d_safe` and `[envelope]` set (every other key at its
//! default). What must hold: every pair ≥ 0.99 d_safe after the first second, every drone within
//! 5 cm of its slot by 1.5 × its leader's arrival + 10 s.
//!
//! The CI test flies the N = 100 seed-0 random show of `swarmctl show --timing fastest`
//! (`configs/show100.toml`: 1.125 m closest after the first second with the law before the
//! barrier's reach, for d_safe 1.5 m).
//! The sweep over seeds, assignments and N is `#[ignore]`d (minutes):
//! `SHOW_N=100 cargo test --release --test safe_show -- --ignored --nocapture`; `SHOW_APPROACH`
//! sets the generator's `--approach` (default 4.5 m), `SHOW_TIMING` its `--timing` (`sync`, the
//! default, or `fastest`), `SHOW_DIAG=1` prints every late drone.

use std::path::Path;

use nalgebra::Vector3;
use swarmctl::config;
use swarmctl::record::closest::ClosestPair;
use swarmctl::record::Scenario;
use swarmctl::show::{self, Assign, ShowOptions, Timing};
use swarmctl::sim::Simulation;

const D_SAFE: f64 = 1.5;

/// The show-transition config that `swarmctl show` writes (the model and gains of
/// `configs/sitl-swarm-100.toml`): `seed = None` is the optimal assignment; the timing is the
/// generator's default (`sync`) unless `SHOW_TIMING` says otherwise.
fn show_config(n: usize, seed: Option<u64>, speed: f64, accel: f64) -> String {
    show::generate(&show_options(n, seed, speed, accel), Path::new("show.toml"))
        .expect("show config")
}

fn show_options(n: usize, seed: Option<u64>, speed: f64, accel: f64) -> ShowOptions {
    ShowOptions {
        speed,
        accel,
        seed: seed.unwrap_or(0),
        approach: std::env::var("SHOW_APPROACH")
            .ok()
            .map(|s| s.parse().unwrap()),
        assign: if seed.is_some() {
            Assign::Random
        } else {
            Assign::Optimal
        },
        timing: match std::env::var("SHOW_TIMING").as_deref() {
            Ok("sync") => Timing::Sync,
            Ok("fastest") => Timing::Fastest,
            Err(_) => ShowOptions::DEFAULT.timing,
            Ok(other) => panic!("SHOW_TIMING={other}: fastest or sync"),
        },
        ..ShowOptions::new(n)
    }
}

/// What one show flight measured.
#[derive(Debug)]
struct ShowReport {
    /// Closest pair after the first second (m).
    closest_after_1s: f64,
    /// Drones not within 5 cm of their slot at 1.5 × their leader's arrival + 10 s.
    late: usize,
    /// Largest distance from the slot at that time (m).
    worst_miss: f64,
    /// KKT solves per tick, sorted.
    solves: Vec<usize>,
    /// Largest count of off separation rows violated after a tick's last solve.
    violated_max: usize,
    /// Largest count of off envelope rows violated after a tick's last solve.
    env_violated_max: usize,
    /// Largest shortfall of an on separation row (m/s⁴).
    shortfall_max: f64,
    /// Active-set changes in the last 5 s.
    late_changes: usize,
}

fn percentile(sorted: &[usize], q: f64) -> usize {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

impl ShowReport {
    fn line(&self) -> String {
        let s = &self.solves;
        format!(
            "closest after 1 s {:.4} m; late {} (worst {:.3} m); solves p50/p99/max {}/{}/{}; \
             violated max {} (envelope {}), on-row shortfall max {:.3} m/s⁴; set changes last 5 s {}",
            self.closest_after_1s,
            self.late,
            self.worst_miss,
            percentile(s, 0.5),
            percentile(s, 0.99),
            s[s.len() - 1],
            self.violated_max,
            self.env_violated_max,
            self.shortfall_max,
            self.late_changes
        )
    }
}

/// `SHOW_DIAG`: a drone late at its deadline, and its three nearest neighbours with their own
/// distance from their slots (a large one is a drone in transit pushing it).
fn late_line(
    i: usize,
    t: f64,
    pos: &[Vector3<f64>],
    slot: &[Vector3<f64>],
    start: Vector3<f64>,
) -> String {
    let mut nb: Vec<(f64, usize)> = (0..pos.len())
        .filter(|&j| j != i)
        .map(|j| ((pos[j] - pos[i]).norm(), j))
        .collect();
    nb.sort_by(|a, b| a.0.total_cmp(&b.0));
    let nb: Vec<String> = nb[..nb.len().min(3)]
        .iter()
        .map(|&(d, j)| {
            format!(
                "{j} at {d:.2} m (off its slot {:.2} m)",
                (pos[j] - slot[j]).norm()
            )
        })
        .collect();
    format!(
        "late {i} at t = {t:.1} s: {:.2} m off, at {:.1?}, slot {:.1?}, start {:.1?}; nearest {}",
        (pos[i] - slot[i]).norm(),
        pos[i].as_slice(),
        slot[i].as_slice(),
        start.as_slice(),
        nb.join(", ")
    )
}

/// Fly a show config until 10 s past the last drone's deadline (1.5 × arrival + 10 s).
fn fly(text: &str) -> ShowReport {
    let cfg = config::from_str(text, Path::new("show.toml")).expect("show config loads");
    let mut sc = Scenario::from_config(&cfg).expect("show scenario");
    let deadline: Vec<f64> = sc
        .leader_of
        .iter()
        .map(|&l| 1.5 * sc.leaders[l].end_time() + 10.0)
        .collect();
    let slot: Vec<Vector3<f64>> = sc
        .leader_of
        .iter()
        .map(|&l| sc.leaders[l].final_position())
        .collect();
    let start: Vec<Vector3<f64>> = sc
        .leader_of
        .iter()
        .map(|&l| sc.leaders[l].eval(0.0).position())
        .collect();
    let t_end = deadline.iter().copied().fold(0.0, f64::max) + 10.0;
    sc.t_end = t_end;
    let steps = sc.steps();
    let dt = sc.dt;
    let mut sim = Simulation::new(sc);
    let mut closest = ClosestPair::new();
    let mut rep = ShowReport {
        closest_after_1s: f64::INFINITY,
        late: 0,
        worst_miss: 0.0,
        solves: Vec::with_capacity(steps),
        violated_max: 0,
        env_violated_max: 0,
        shortfall_max: 0.0,
        late_changes: 0,
    };
    let mut checked = vec![false; deadline.len()];
    let mut pos = Vec::new();
    for k in 0..steps {
        let st = sim.control().expect("law step");
        let t = k as f64 * dt;
        rep.solves.push(st.solves);
        rep.violated_max = rep.violated_max.max(st.violated_rows);
        rep.env_violated_max = rep.env_violated_max.max(st.violated_envelope_rows);
        rep.shortfall_max = rep.shortfall_max.max(st.row_shortfall);
        if t > t_end - 5.0 {
            rep.late_changes += st.set_changes;
        }
        pos.clear();
        pos.extend(sim.states.iter().map(|s| s.p));
        if t >= 1.0 {
            let d = closest.find(&pos).map_or(f64::INFINITY, |c| c.distance);
            rep.closest_after_1s = rep.closest_after_1s.min(d);
        }
        for i in 0..pos.len() {
            if !checked[i] && t >= deadline[i] {
                checked[i] = true;
                let miss = (pos[i] - slot[i]).norm();
                if miss > 0.05 && std::env::var("SHOW_DIAG").is_ok() {
                    eprintln!("{}", late_line(i, t, &pos, &slot, start[i]));
                }
                rep.worst_miss = rep.worst_miss.max(miss);
                rep.late += (miss > 0.05) as usize;
            }
        }
        sim.integrate().expect("no divergence");
    }
    rep.solves.sort_unstable();
    rep
}

#[test]
fn show100_seed0_keeps_separation_and_every_drone_arrives() {
    // The fastest timing (`configs/show100.toml`): every drone at 3 m/s, the early ones waiting
    // in the slot layer while the rest cross below; the harder case, and the one the law
    // before the barrier's reach fails.
    let o = ShowOptions {
        timing: Timing::Fastest,
        ..show_options(100, Some(0), 3.0, 1.5)
    };
    let rep = fly(&show::generate(&o, Path::new("show.toml")).expect("show config"));
    println!("N = 100 random seed 0: {}", rep.line());
    assert!(
        rep.closest_after_1s >= 0.99 * D_SAFE,
        "closest after 1 s {} m",
        rep.closest_after_1s
    );
    assert_eq!(rep.late, 0, "worst miss {} m", rep.worst_miss);
}

#[test]
fn plans_the_envelope_cannot_brake_are_refused_at_load() {
    let load = |speed: f64, accel: f64| {
        let text = show_config(100, Some(1), speed, accel);
        Scenario::from_config(&config::from_str(&text, Path::new("show.toml")).unwrap())
            .err()
            .map(|e| e.to_string())
    };
    // 5 m/s fits the 35° envelope (6.87 m/s² braking).
    assert_eq!(load(5.0, 6.0), None);
    // 20 m/s plans (peaks near 10 m/s on the long legs) are refused, naming the file, leader, field and limit.
    let msg = load(20.0, 6.0).expect("too fast");
    println!("{msg}");
    assert!(
        msg.contains("show.toml") && msg.contains("trajectory.speed"),
        "{msg}"
    );
    assert!(msg.contains("leader[") && msg.contains("at most"), "{msg}");
    // A separation row capped at 10 m/s⁴ brakes only about 4 m/s of closing: 3 m/s plans
    // (6 m/s head on) are refused, naming the cap.
    let text = show_config(100, Some(1), 3.0, 1.5)
        .replace("d_safe = 1.5", "d_safe = 1.5\nmax_snap = 10.0");
    let msg = Scenario::from_config(&config::from_str(&text, Path::new("show.toml")).unwrap())
        .err()
        .map(|e| e.to_string())
        .expect("capped snap");
    assert!(
        msg.contains("max_snap = 10 m/s⁴") && msg.contains("trajectory.speed"),
        "{msg}"
    );
    // 8 m/s² is more than a drone can follow inside the envelope.
    let msg = load(20.0, 8.0).expect("too hard");
    assert!(
        msg.contains("trajectory.accel") && msg.contains("6.87 m/s²"),
        "{msg}"
    );
}

/// The sweep of the requirement: seeds 0-9 (`SHOW_SEEDS`), random and optimal, N from `SHOW_N`
/// (100), leader speed and acceleration from `SHOW_SPEED` (3) and `SHOW_ACCEL` (1.5);
/// `SHOW_SEED_FROM` (0) is the first seed, `SHOW_OPTIMAL=0` leaves the optimal show out.
#[test]
#[ignore]
fn show_sweep() {
    let env = |k: &str, d: f64| std::env::var(k).map_or(d, |s| s.parse().unwrap());
    let n = env("SHOW_N", 100.0) as usize;
    let seeds = env("SHOW_SEEDS", 10.0) as u64;
    let from = env("SHOW_SEED_FROM", 0.0) as u64;
    let (speed, accel) = (env("SHOW_SPEED", 3.0), env("SHOW_ACCEL", 1.5));
    let mut bad = 0;
    let mut runs: Vec<(String, Option<u64>)> = (from..from + seeds)
        .map(|s| (format!("random seed {s}"), Some(s)))
        .collect();
    if env("SHOW_OPTIMAL", 1.0) != 0.0 {
        runs.push(("optimal".into(), None));
    }
    for (name, seed) in runs {
        let rep = fly(&show_config(n, seed, speed, accel));
        println!("N = {n} {name}: {}", rep.line());
        bad += (rep.closest_after_1s < 0.99 * D_SAFE || rep.late > 0) as usize;
    }
    assert_eq!(bad, 0);
}
