//! The fast path equals the literal eq. 12 on the benchmark swarms.
//!
//! On every saved snapshot with N ≤ 320 (`benches/snapshots/`) and on snapshots taken here from
//! short seeded closed-loop runs of the §IV-3 set-up at N = 5 … 320, one `SwarmLaw::step` gives
//! `ẋ` and `u` equal, to 1e-9 relative (max-norm), to the dense literal solve of
//! `[[M, Aᵀ], [A, −αI]] [ẋ; λ] = [f_nc; b̂]` (`ggplc::kkt::solve_dense`) built from the law's own
//! rows and `(M, f_nc)`, and to `u = −B⁻¹Aᵀλ` by LU of the block-diagonal `B`
//! (`ggplc::kkt::control_dense`, `B_i` from `model::quadrotor::b_matrix`).

use std::path::PathBuf;

use nalgebra::{DMatrix, DVector};

use swarmctl::bench::{self, Snapshot, StepInputs};
use swarmctl::config;
use swarmctl::ggplc::kkt;
use swarmctl::model::quadrotor::b_matrix;
use swarmctl::sim::Simulation;

const TOL: f64 = 1e-9;
/// Largest swarm the dense reference is run on.
const DENSE_MAX_N: usize = 320;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `max |a − b| / max |b|` (max-norm relative error; `b` is the reference).
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    if scale == 0.0 {
        diff
    } else {
        diff / scale
    }
}

/// Step the law once on `snap` and compare with the dense reference. Returns the number of active
/// collision rows of the step.
fn check(label: &str, snap: &Snapshot) -> usize {
    check_with(label, snap, None)
}

/// [`check`] with the law's KKT solver replaced by `solver` (to force a path).
fn check_with(label: &str, snap: &Snapshot, solver: Option<kkt::KktSolver>) -> usize {
    let mut inp = StepInputs::from(snap);
    if let Some(mut s) = solver {
        s.set_settings(s.settings().with_warm_start(false));
        inp.law.set_solver(s);
    }
    let u_fast: Vec<f64> = inp
        .step()
        .unwrap_or_else(|e| panic!("{label}: law failed: {e}"))
        .iter()
        .flat_map(|u| [u.ftdd, u.tau.x, u.tau.y, u.tau.z])
        .collect();
    let law = &inp.law;
    let n = snap.header.n;
    let (m_diag, f_nc) = law.system();
    assert_eq!(m_diag.len(), 4 * n, "{label}: M size");
    let m = DMatrix::from_diagonal(&DVector::from_column_slice(m_diag));
    let f = DVector::from_column_slice(f_nc);
    let (a, b_hat, alpha) = kkt::rows_to_dense(4 * n, &law.rows())
        .unwrap_or_else(|e| panic!("{label}: rows_to_dense: {e:?}"));
    let dense = kkt::solve_dense(&m, &f, &a, &b_hat, &alpha)
        .unwrap_or_else(|| panic!("{label}: dense KKT is singular"));

    let e_x = rel_err(law.xdot(), dense.xdot.as_slice());
    assert!(e_x <= TOL, "{label}: ẋ differs by {e_x:e} relative");

    let mut b = DMatrix::zeros(4 * n, 4 * n);
    for (i, (k, p)) in inp.kinematics.iter().zip(&inp.params).enumerate() {
        b.view_mut((4 * i, 4 * i), (4, 4))
            .copy_from(&b_matrix(k, p));
    }
    let u_dense = kkt::control_dense(&b, &a, &dense.lambda)
        .unwrap_or_else(|| panic!("{label}: B is singular"));
    let e_u = rel_err(&u_fast, u_dense.as_slice());
    assert!(e_u <= TOL, "{label}: u differs by {e_u:e} relative");

    let stats = law.stats();
    println!(
        "{label}: N = {n}, t = {:.3} s, {} rows ({} collision), ẋ rel {e_x:.1e}, u rel {e_u:.1e}",
        snap.header.t,
        law.rows().len(),
        stats.collision_rows
    );
    stats.collision_rows
}

#[test]
fn saved_snapshots_match_the_dense_solve() {
    let dir = root().join("benches/snapshots");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "snap"))
        .collect();
    paths.sort();
    let mut checked = 0;
    for p in &paths {
        let snap = Snapshot::load(p).unwrap_or_else(|e| panic!("{e}"));
        if snap.header.n > DENSE_MAX_N {
            continue;
        }
        let rows = check(&p.display().to_string(), &snap);
        assert!(
            rows > 0,
            "{}: a benchmark snapshot without collision rows",
            p.display()
        );
        checked += 1;
    }
    // The N = 80 snapshot is shipped.
    assert!(
        checked >= 1,
        "no snapshot with N ≤ {DENSE_MAX_N} in {}",
        dir.display()
    );
}

/// Snapshots of short seeded runs of the table1 set-up, at two instants each.
#[test]
fn short_runs_match_the_dense_solve() {
    let cfg = config::load(root().join("configs/table1.toml")).expect("table1.toml is valid");
    let mut collision_checks = 0;
    for (k, n) in [5usize, 10, 20, 40, 80, 160, 320].into_iter().enumerate() {
        let sc = bench::scenario(&cfg, n, 100 + k as u64, Some(1.0)).expect("scenario");
        // Check at t = 0 (random cube) for small N, and where the swarm has gathered.
        let check_steps: &[usize] = if n <= 80 { &[0, 60, 200] } else { &[200] };
        let last = *check_steps.last().expect("non-empty");
        let mut sim = Simulation::new(sc);
        for step in 0..=last {
            if check_steps.contains(&step) {
                let snap = Snapshot::capture(&sim.scenario, &sim.states, sim.t).expect("capture");
                if check(&format!("run N = {n} step {step}"), &snap) > 0 {
                    collision_checks += 1;
                }
            }
            sim.control().expect("control");
            sim.integrate().expect("integrate");
        }
    }
    // The comparison must have exercised the collision rows, not only tracking.
    assert!(
        collision_checks >= 5,
        "only {collision_checks} checks had collision rows"
    );
}

/// Every component above 8 columns through CG (at the default tolerance), on the saved paper-mode
/// snapshots and on short runs: `u` comes from `ẋ` on CG columns (first block row of eq. 12), and
/// must still equal the dense solve to 1e-9.
#[test]
fn cg_path_matches_the_dense_solve() {
    let forced = || {
        let settings = kkt::KktSettings::default()
            .with_dense_max(8)
            .with_direct_max(8)
            .with_large_method(kkt::LargeMethod::Cg);
        kkt::KktSolver::with_settings(settings)
    };
    let snap = Snapshot::load(&root().join("benches/snapshots/n80.snap")).expect("n80.snap");
    check_with("n80.snap via CG", &snap, Some(forced()));
    let cfg = config::load(root().join("configs/table1.toml")).expect("table1.toml is valid");
    let mut cg_steps = 0;
    for (k, n) in [40usize, 80, 160].into_iter().enumerate() {
        let sc = bench::scenario(&cfg, n, 200 + k as u64, Some(1.0)).expect("scenario");
        let mut sim = Simulation::new(sc);
        for step in 0..=400 {
            if step % 100 == 0 && step > 0 {
                let snap = Snapshot::capture(&sim.scenario, &sim.states, sim.t).expect("capture");
                check_with(
                    &format!("CG run N = {n} step {step}"),
                    &snap,
                    Some(forced()),
                );
                let mut inp = StepInputs::from(&snap);
                inp.law.set_solver(forced());
                inp.step().expect("step");
                if inp.law.solve_stats().cg_components > 0 {
                    cg_steps += 1;
                }
            }
            sim.control().expect("control");
            sim.integrate().expect("integrate");
        }
    }
    assert!(
        cg_steps >= 4,
        "only {cg_steps} of 12 checks went through CG"
    );
}

#[test]
fn dense_reference_catches_a_wrong_solution() {
    // The comparison itself can fail: perturb one ẋ entry of a real step by 1e-6 relative.
    let cfg = config::load(root().join("configs/table1.toml")).expect("table1.toml is valid");
    let sc = bench::scenario(&cfg, 20, 7, Some(1.0)).expect("scenario");
    let snap = Snapshot::capture(&sc, &sc.initial, 0.0).expect("capture");
    let mut inp = StepInputs::from(&snap);
    inp.step().expect("step");
    let (m_diag, f_nc) = inp.law.system();
    let m = DMatrix::from_diagonal(&DVector::from_column_slice(m_diag));
    let (a, b_hat, alpha) = kkt::rows_to_dense(m_diag.len(), &inp.law.rows()).expect("dense");
    let dense =
        kkt::solve_dense(&m, &DVector::from_column_slice(f_nc), &a, &b_hat, &alpha).expect("solve");
    let mut x = inp.law.xdot().to_vec();
    assert!(rel_err(&x, dense.xdot.as_slice()) <= TOL);
    let scale = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    x[3] += 1e-6 * scale;
    assert!(rel_err(&x, dense.xdot.as_slice()) > TOL);
}

/// Closed loop with the factors of an unchanged active set reused
/// (`KktSettings::reuse_factors`) and the candidate pairs kept between ticks
/// (`neighbors::PairList`), both the default, against the same loop factoring and searching
/// afresh every tick: the flights are bit for bit the same, most ticks reuse, few search; on
/// snapshots taken along the way the law equals the dense solve, so the reusing one does too.
#[test]
fn reused_factors_and_pair_list_fly_bit_for_bit() {
    let cfg = config::load(root().join("configs/table1.toml")).expect("table1.toml is valid");
    let sc = bench::scenario(&cfg, 80, 1, Some(14.0)).expect("scenario");
    let mut reuse = Simulation::new(sc.clone());
    let mut fresh = Simulation::new(sc);
    fresh.law.set_reuse_factors(false);
    fresh.law.set_pair_list(false);
    let (mut ticks, mut reused) = (0usize, 0usize);
    while reuse.t < 14.0 - 1e-9 {
        reuse.control().expect("control");
        fresh.control().expect("control");
        assert_eq!(reuse.law.pairs(), fresh.law.pairs(), "t = {}", reuse.t);
        assert_eq!(reuse.law.xdot(), fresh.law.xdot(), "t = {}", reuse.t);
        assert_eq!(reuse.inputs, fresh.inputs, "t = {}", reuse.t);
        assert!(!fresh.law.solve_stats().reused_structure);
        ticks += 1;
        reused += reuse.law.solve_stats().reused_structure as usize;
        if ticks % 700 == 0 {
            let snap = Snapshot::capture(&reuse.scenario, &reuse.states, reuse.t).expect("capture");
            check(&format!("reuse run t = {:.2}", reuse.t), &snap);
        }
        reuse.integrate().expect("integrate");
        fresh.integrate().expect("integrate");
    }
    let builds = reuse.law.pair_list_builds() as usize;
    // Measured: 2 092 of 2 800 ticks reused the factors; the pairs were searched on 246.
    println!("{reused} of {ticks} ticks reused the last factors; {builds} pair searches");
    assert!(reused * 2 > ticks, "only {reused} of {ticks} ticks reused");
    assert!(
        builds * 4 < ticks,
        "{builds} pair searches in {ticks} ticks"
    );
    assert_eq!(fresh.law.pair_list_builds(), 0);
}
