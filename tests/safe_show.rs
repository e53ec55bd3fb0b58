//! Safe mode in drone-show transitions: N drones on a square grid (3 m spacing, 10 m up), each
//! with its own waypoint leader to a slot of the same grid 10 m higher, with only
//! `[collision] model = "sphere"`, `d_safe` and `[envelope]` set (every other key at its
//! default). What must hold: every pair ≥ 0.99 d_safe after the first second, every drone within
//! 5 cm of its slot by 1.5 × its leader's arrival + 10 s.
//!
//! The CI test flies the N = 100 seed-0 random show (0.63 m closest with the former defaults).
//! The sweep over seeds, assignments and N is `#[ignore]`d (minutes):
//! `SHOW_N=100 cargo test --release --test safe_show -- --ignored --nocapture`.

use std::path::Path;

use nalgebra::Vector3;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use swarmctl::config;
use swarmctl::record::Scenario;
use swarmctl::sim::Simulation;
use swarmctl::swarm::neighbors;

const D_SAFE: f64 = 1.5;

/// Slot assignment of a show transition.
#[derive(Debug, Clone, Copy)]
enum Assign {
    /// A seeded random permutation.
    Random(u64),
    /// Minimum total squared distance: onto the same grid 10 m higher, every drone's own grid
    /// point (any other permutation adds horizontal distance).
    Optimal,
}

/// The show-transition config (the model and gains of `configs/sitl-swarm-100.toml`).
fn show_config(n: usize, assign: Assign, speed: f64, accel: f64, t_end: f64) -> String {
    let side = (n as f64).sqrt().round() as usize;
    assert_eq!(side * side, n, "a square grid");
    let c = (side as f64 - 1.0) / 2.0;
    let pts: Vec<(f64, f64)> = (0..n)
        .map(|k| ((k / side) as f64 - c, (k % side) as f64 - c))
        .map(|(x, y)| (3.0 * x, 3.0 * y))
        .collect();
    let mut slot: Vec<usize> = (0..n).collect();
    if let Assign::Random(seed) = assign {
        slot.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
    }
    let mut s = format!(
        "name = \"show{n}\"\n[sim]\ndt = 0.005\nt_end = {t_end}\n\
         [model]\nmass = 1.5\ng = 9.81\ninertia = [0.03, 0.03, 0.05]\nmax_thrust_n = 36.0\n\
         [control]\nalpha = 1.5e-4\n\
         tracking = {{ omega = [2.0, 2.5], zeta = [1.0, 1.0] }}\n\
         collision = {{ omega = [3.0, 3.5], zeta = [1.0, 1.0] }}\n\
         r = [1.5, 1.5, 1.5]\nyaw_damping = 2.0\n\
         [collision]\nmodel = \"sphere\"\nd_safe = {D_SAFE}\n\
         [envelope]\nthrust_mg = [0.3, 2.0]\ntilt_max_deg = 35.0\n"
    );
    for (k, &(x, y)) in pts.iter().enumerate() {
        let (tx, ty) = pts[slot[k]];
        s += &format!(
            "[[leader]]\nname = \"g{k}\"\ntrajectory = {{ kind = \"waypoints\", points = \
             [[{x}, {y}, 10.0], [{tx}, {ty}, 20.0]], speed = {speed}, accel = {accel}, hold = 0.0 }}\n"
        );
    }
    for (k, &(x, y)) in pts.iter().enumerate() {
        // MAVLink networks of 250 vehicles (one sysid space each).
        let net = k / 250;
        s += &format!(
            "[[vehicle]]\nname = \"d{k}\"\nnetwork = \"net{net}\"\n\
             position = [{x}, {y}, 10.0]\nleader = \"g{k}\"\n"
        );
    }
    s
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
             violated max {}, on-row shortfall max {:.3} m/s⁴; set changes last 5 s {}",
            self.closest_after_1s,
            self.late,
            self.worst_miss,
            percentile(s, 0.5),
            percentile(s, 0.99),
            s[s.len() - 1],
            self.violated_max,
            self.shortfall_max,
            self.late_changes
        )
    }
}

/// Closest pair of `p` if any pair is within `reach` (Chebyshev), else `reach`.
fn closest(p: &[Vector3<f64>], grid: &mut neighbors::Grid, pairs: &mut Vec<(u32, u32)>) -> f64 {
    let reach = 2.0 * D_SAFE;
    grid.pairs_within(p, Vector3::repeat(reach), pairs);
    pairs
        .iter()
        .map(|&(i, j)| (p[i as usize] - p[j as usize]).norm())
        .fold(reach, f64::min)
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
    let t_end = deadline.iter().copied().fold(0.0, f64::max) + 10.0;
    sc.t_end = t_end;
    let steps = sc.steps();
    let dt = sc.dt;
    let mut sim = Simulation::new(sc);
    let (mut grid, mut pairs) = (neighbors::Grid::new(), Vec::new());
    let mut rep = ShowReport {
        closest_after_1s: f64::INFINITY,
        late: 0,
        worst_miss: 0.0,
        solves: Vec::with_capacity(steps),
        violated_max: 0,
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
        rep.shortfall_max = rep.shortfall_max.max(st.row_shortfall);
        if t > t_end - 5.0 {
            rep.late_changes += st.set_changes;
        }
        pos.clear();
        pos.extend(sim.states.iter().map(|s| s.p));
        if t >= 1.0 {
            rep.closest_after_1s = rep
                .closest_after_1s
                .min(closest(&pos, &mut grid, &mut pairs));
        }
        for i in 0..pos.len() {
            if !checked[i] && t >= deadline[i] {
                checked[i] = true;
                let miss = (pos[i] - slot[i]).norm();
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
    let rep = fly(&show_config(100, Assign::Random(0), 3.0, 1.5, 40.0));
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
        let text = show_config(100, Assign::Random(1), speed, accel, 1.0);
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
    // 8 m/s² is more than a drone can follow inside the envelope.
    let msg = load(20.0, 8.0).expect("too hard");
    assert!(
        msg.contains("trajectory.accel") && msg.contains("6.87 m/s²"),
        "{msg}"
    );
}

/// The sweep of the requirement: seeds 0-9 (`SHOW_SEEDS`), random and optimal, N from `SHOW_N`
/// (100), leader speed and acceleration from `SHOW_SPEED` (3) and `SHOW_ACCEL` (1.5).
#[test]
#[ignore]
fn show_sweep() {
    let env = |k: &str, d: f64| std::env::var(k).map_or(d, |s| s.parse().unwrap());
    let n = env("SHOW_N", 100.0) as usize;
    let seeds = env("SHOW_SEEDS", 10.0) as u64;
    let (speed, accel) = (env("SHOW_SPEED", 3.0), env("SHOW_ACCEL", 1.5));
    let mut bad = 0;
    let mut runs: Vec<(String, Assign)> = (0..seeds)
        .map(|s| (format!("random seed {s}"), Assign::Random(s)))
        .collect();
    runs.push(("optimal".into(), Assign::Optimal));
    for (name, assign) in runs {
        let rep = fly(&show_config(n, assign, speed, accel, 40.0));
        println!("N = {n} {name}: {}", rep.line());
        bad += (rep.closest_after_1s < 0.99 * D_SAFE || rep.late > 0) as usize;
    }
    assert_eq!(bad, 0);
}
