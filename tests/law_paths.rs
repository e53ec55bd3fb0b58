//! Paper mode's tick takes the drones no coupling row touches in closed form and can run its
//! per-drone pass on several threads (`swarm::paper`). Both must give the bits of the general
//! path, where every component goes through the KKT solver on one thread: compared here tick by
//! tick over whole closed-loop flights (commands, `ẋ`, `λ`, rows, counters), on a spread-out show
//! (few drones coupled at a time) and on the §IV-3 swarm (which ends crushed into one cluster,
//! solved by CG), with and without the yaw-damping row. Safe mode's active-set iteration
//! re-solves only the drones whose rows changed (`src/swarm/safe/resolve.rs`): compared in the same
//! way against full re-solves.

use std::path::PathBuf;

use swarmctl::bench;
use swarmctl::config;
use swarmctl::ggplc::kkt;
use swarmctl::record::Scenario;
use swarmctl::sim::Simulation;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The 100-drone show of `configs/show100.toml` flown in paper mode (no safe settings).
fn show100_paper(t_end: f64) -> Scenario {
    let cfg = config::load(root().join("configs/show100.toml")).expect("show100.toml is valid");
    let mut sc = bench::scenario_of(&cfg, cfg.vehicles.len(), 0, Some(t_end)).expect("scenario");
    sc.safe = None;
    sc
}

/// The §IV-3 set-up (`configs/table1.toml`) at `n` drones.
fn table1(n: usize, t_end: f64) -> Scenario {
    let cfg = config::load(root().join("configs/table1.toml")).expect("table1.toml is valid");
    bench::scenario(&cfg, n, 3, Some(t_end)).expect("scenario")
}

/// Flies `a` and `b` side by side and asserts every tick equal bit for bit; returns the ticks,
/// those with some drone coupled and those with some drone in closed form.
fn fly_equal(name: &str, mut a: Simulation, mut b: Simulation) -> (usize, usize, usize) {
    let steps = a.scenario.steps();
    let n = a.scenario.initial.len();
    let (mut coupled, mut free) = (0, 0);
    for k in 0..steps {
        let sa = a.control().expect("control a");
        let sb = b.control().expect("control b");
        let t = a.t;
        assert_eq!(sa, sb, "{name}: stats at t = {t}");
        assert_eq!(a.inputs, b.inputs, "{name}: commands at t = {t}");
        assert_eq!(a.law.xdot(), b.law.xdot(), "{name}: ẋ at t = {t}");
        assert_eq!(a.law.lambda(), b.law.lambda(), "{name}: λ at t = {t}");
        assert_eq!(a.law.pairs(), b.law.pairs(), "{name}: pairs at t = {t}");
        if k % 50 == 0 {
            assert_eq!(a.law.rows(), b.law.rows(), "{name}: rows at t = {t}");
            assert_eq!(a.law.system(), b.law.system(), "{name}: M, f at t = {t}");
        }
        let (ca, cb) = (a.law.solve_stats(), b.law.solve_stats());
        assert_eq!(ca.cg_components, cb.cg_components, "{name}: CG at t = {t}");
        assert_eq!(ca.cg_iterations, cb.cg_iterations, "{name}: CG at t = {t}");
        let touched: std::collections::BTreeSet<u32> =
            a.law.pairs().iter().flat_map(|&(i, j)| [i, j]).collect();
        coupled += usize::from(!touched.is_empty());
        free += usize::from(touched.len() < n);
        a.integrate().expect("integrate a");
        b.integrate().expect("integrate b");
    }
    (steps, coupled, free)
}

fn general(sc: Scenario) -> Simulation {
    let mut sim = Simulation::new(sc);
    sim.law.set_general_path(true);
    sim
}

#[test]
fn closed_form_drones_fly_the_general_path_bit_for_bit() {
    let mut no_yaw = show100_paper(12.0);
    no_yaw.law.yaw_damping = None;
    let mut yaw = table1(80, 5.0);
    yaw.law.yaw_damping = Some(2.0);
    for (name, sc) in [
        ("show100 paper", show100_paper(12.0)),
        ("show100 paper, no yaw row", no_yaw),
        ("table1 N = 80", table1(80, 5.0)),
        ("table1 N = 80, yaw row", yaw),
        ("table1 N = 160", table1(160, 3.0)),
    ] {
        let fast = Simulation::new(sc.clone());
        let (ticks, coupled, free) = fly_equal(name, fast, general(sc));
        println!(
            "{name}: {ticks} ticks, {coupled} with coupled drones, {free} with closed-form ones"
        );
        assert!(
            coupled > 0 && free > 0,
            "{name}: {coupled} / {free} of {ticks}"
        );
    }
    // A full system above `reuse_max_rows` (N = 10 000) factors afresh every tick, while its
    // small subsystem reuses: the same bits.
    let sc = table1(80, 5.0);
    let mut fresh = general(sc.clone());
    fresh.law.set_reuse_factors(false);
    fly_equal(
        "table1 N = 80, general without reuse",
        Simulation::new(sc),
        fresh,
    );
}

/// The shipped config `name` as written (safe mode), flown to `t_end`.
fn safe_flight(name: &str, t_end: f64) -> Scenario {
    let path = root().join(format!("configs/{name}.toml"));
    let cfg = config::load(&path).expect("a shipped config is valid");
    let sc = bench::scenario_of(&cfg, cfg.vehicles.len(), 0, Some(t_end)).expect("scenario");
    assert!(sc.safe.is_some(), "{name} is a safe-mode flight");
    sc
}

#[test]
fn partial_re_solves_fly_the_full_re_solves_bit_for_bit() {
    // The show's crossing (the busiest ticks are between 8 and 16 s), the Table I crush (one
    // cluster at the end: the partial re-solve declines there) and the spiral (10 drones in
    // one cluster: it always declines).
    for (name, sc, some_partial) in [
        ("show100", safe_flight("show100", 16.0), true),
        ("table1-safe", safe_flight("table1-safe", 4.0), true),
        ("spiral10-safe", safe_flight("spiral10-safe", 10.0), false),
    ] {
        let mut part = Simulation::new(sc.clone());
        let mut full = Simulation::new(sc);
        full.law.set_partial_resolves(false);
        let (mut partial, mut solves) = (0, 0);
        for _ in 0..part.scenario.steps() {
            let mut sa = part.control().expect("control, partial");
            let sb = full.control().expect("control, full");
            let t = part.t;
            assert_eq!(sb.partial_solves, 0, "{name}: switched off at t = {t}");
            partial += sa.partial_solves;
            solves += sa.solves;
            sa.partial_solves = 0;
            assert_eq!(sa, sb, "{name}: stats at t = {t}");
            assert_eq!(part.inputs, full.inputs, "{name}: commands at t = {t}");
            assert_eq!(part.law.xdot(), full.law.xdot(), "{name}: ẋ at t = {t}");
            assert_eq!(part.law.lambda(), full.law.lambda(), "{name}: λ at t = {t}");
            part.integrate().expect("integrate, partial");
            full.integrate().expect("integrate, full");
        }
        println!("{name}: {partial} of {solves} solves partial");
        assert!(
            solves > part.scenario.steps() && (partial > 0 || !some_partial),
            "{name}: {partial} partial of {solves} solves"
        );
    }
}

#[test]
fn cg_components_keep_their_bits_in_the_subsystem() {
    // Every component above 8 columns through CG (warm-started from the last tick's ẋ, which
    // the subsystem gathers from the full one).
    let forced = || {
        let settings = kkt::KktSettings::default()
            .with_dense_max(8)
            .with_direct_max(8)
            .with_large_method(kkt::LargeMethod::Cg);
        kkt::KktSolver::with_settings(settings)
    };
    let sc = table1(80, 4.0);
    let mut fast = Simulation::new(sc.clone());
    let mut slow = general(sc);
    fast.law.set_solver(forced());
    slow.law.set_solver(forced());
    let mut cg_ticks = 0;
    for _ in 0..fast.scenario.steps() {
        fast.control().expect("control");
        slow.control().expect("control");
        assert_eq!(fast.inputs, slow.inputs, "t = {}", fast.t);
        assert_eq!(fast.law.xdot(), slow.law.xdot(), "t = {}", fast.t);
        let (a, b) = (fast.law.solve_stats(), slow.law.solve_stats());
        assert_eq!(a.cg_iterations, b.cg_iterations, "t = {}", fast.t);
        cg_ticks += usize::from(a.cg_components > 0);
        fast.integrate().expect("integrate");
        slow.integrate().expect("integrate");
    }
    println!("{cg_ticks} of {} ticks through CG", fast.scenario.steps());
    assert!(cg_ticks > 10, "only {cg_ticks} ticks through CG");
}

#[test]
fn two_threads_fly_one_thread_s_flight_bit_for_bit() {
    for (name, sc) in [
        ("show100 paper", show100_paper(12.0)),
        ("table1 N = 160", table1(160, 3.0)),
    ] {
        let mut par = Simulation::new(sc.clone());
        // The threshold lowered so that these swarms take the parallel pass.
        par.law.set_threads(2, 16);
        assert_eq!(par.law.parallel().threads(), 2, "{name}: no pool of 2");
        let mut odd = Simulation::new(sc.clone());
        // Chunks that do not divide the swarm.
        odd.law.set_threads(3, 16);
        let one = Simulation::new(sc.clone());
        let (ticks, coupled, _) = fly_equal(name, par, one);
        assert!(coupled > 0, "{name}: {coupled} of {ticks}");
        fly_equal(name, odd, general(sc));
    }
}

#[test]
fn a_refused_input_gives_the_general_path_s_error() {
    let sc = show100_paper(1.0);
    let mut fast = Simulation::new(sc.clone());
    let mut slow = general(sc);
    for sim in [&mut fast, &mut slow] {
        sim.scenario.params[7].mass = f64::NAN;
    }
    let (ef, es) = (fast.control(), slow.control());
    let text = |e: Result<_, swarmctl::sim::SimError>| format!("{:?}", e.expect_err("refused"));
    let (tf, ts) = (text(ef), text(es));
    assert_eq!(tf, ts);
    assert!(tf.contains("Kkt"), "{tf}");
}

#[test]
fn obstacle_rows_couple_their_drones_bit_for_bit() {
    use nalgebra::Vector3;
    use swarmctl::model::Kinematics;
    use swarmctl::swarm::{Obstacle, SwarmLaw};
    // The show's states along a flight; two lost vehicles (obstacles) parked near drones 5
    // and 40, one drifting through the grid: their rows touch only the live drones' columns.
    let sc = show100_paper(6.0);
    let mut sim = Simulation::new(sc.clone());
    let mut fast = SwarmLaw::new(sc.law.clone());
    let mut slow = SwarmLaw::new(sc.law.clone());
    slow.set_general_path(true);
    let mut obstacle_ticks = 0;
    for k in 0..sc.steps() {
        let kin: Vec<Kinematics> = sim
            .states
            .iter()
            .zip(&sc.params)
            .map(|(s, p)| Kinematics::from_state(s, p, Vector3::zeros()))
            .collect();
        let leaders = sim.leader_states();
        let targets: Vec<_> = sc.leader_of.iter().map(|&l| leaders[l]).collect();
        let drift = Vector3::new(-15.0 + 0.01 * k as f64, -12.0, 10.0);
        let obstacles = [
            Obstacle {
                p: kin[5].p + Vector3::new(0.4, -0.2, 0.1),
                v: Vector3::zeros(),
            },
            Obstacle {
                p: kin[40].p + Vector3::new(-0.3, 0.5, 0.0),
                v: Vector3::new(0.1, 0.0, 0.0),
            },
            Obstacle {
                p: drift,
                v: Vector3::new(2.0, 0.0, 0.0),
            },
        ];
        let a = fast
            .step(&kin, &sc.params, &targets, &obstacles)
            .expect("fast")
            .to_vec();
        let b = slow
            .step(&kin, &sc.params, &targets, &obstacles)
            .expect("general")
            .to_vec();
        assert_eq!(a, b, "commands at tick {k}");
        assert_eq!(fast.stats(), slow.stats(), "stats at tick {k}");
        assert_eq!(fast.xdot(), slow.xdot(), "ẋ at tick {k}");
        assert_eq!(fast.lambda(), slow.lambda(), "λ at tick {k}");
        assert_eq!(fast.rows(), slow.rows(), "rows at tick {k}");
        obstacle_ticks += usize::from(fast.stats().obstacle_rows > 0);
        sim.control().expect("control");
        sim.integrate().expect("integrate");
    }
    assert_eq!(obstacle_ticks, sc.steps(), "ticks without obstacle rows");
}
