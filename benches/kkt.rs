//! Criterion bench of the KKT fast path (`ggplc::kkt::KktSolver`) on synthetic swarm-like
//! systems: N drones, 4 columns each (x, y, z snap and yaw acceleration; M = diag(m, m, m, Iz)),
//! three tracking rows per drone and, for every pair of drones whose positions lie within the
//! cuboid |Δp| < r in all three components, three pair rows (one per axis). Positions are uniform
//! in a cube sized so that a drone has on average ~2.5 cuboid neighbours (a crowded swarm).
//!
//! Environment knobs for comparisons: `KKT_DENSE_MAX` (bitmask/large threshold),
//! `KKT_TWIN_SHIFTS=0` (no factorization reuse between identical axes), `KKT_CG` (CG instead of
//! the sparse direct LDLᵀ for large components), `KKT_N=80,1000` (sizes), `KKT_ITERS=k` (no criterion: k solves per N,
//! for `valgrind --tool=callgrind --toggle-collect='*KktSolver::solve'`).
//!
//! Group `kkt_block`: safe-mode-like systems (separation rows over the x, y, z of two drones,
//! 3-entry rows on one drone, tracking rows, α over six decades) split into components of K
//! drones (K = 2..80, 240 drones' worth of components), solved with the block LDLᵀ over drones
//! (`block/K`) and with it disabled (`scalar/K`): where the block path starts to pay
//! (`KktSettings::block_min`).

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use swarmctl::ggplc::kkt::{KktSettings, KktSolver, LargeMethod, Row};

struct Snapshot {
    m: Vec<f64>,
    f: Vec<f64>,
    rows: Vec<Row>,
}

fn snapshot(n: usize, seed: u64) -> Snapshot {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mass, iz, r) = (1.0, 0.2, 1.0);
    let alpha = mass / 1e4;
    let edge = (n as f64 * 8.0 * r * r * r / 2.5).cbrt();
    let p: Vec<[f64; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|_| rng.gen_range(0.0..edge)))
        .collect();
    let mut m = Vec::with_capacity(4 * n);
    for _ in 0..n {
        m.extend_from_slice(&[mass, mass, mass, iz]);
    }
    let f: Vec<f64> = (0..4 * n).map(|_| rng.gen_range(-5.0..5.0)).collect();
    let mut rows = Vec::new();
    for i in 0..n {
        for a in 0..3 {
            rows.push(Row::single(
                (4 * i + a) as u32,
                1.0,
                rng.gen_range(-50.0..50.0),
                alpha,
            ));
        }
    }
    // Uniform grid of cell r for the neighbour search (setup only, not timed).
    let cells = (edge / r).ceil().max(1.0) as usize;
    let cell = |x: f64| ((x / r) as usize).min(cells - 1);
    let mut grid: Vec<Vec<usize>> = vec![Vec::new(); cells * cells * cells];
    let key = |c: [usize; 3]| (c[0] * cells + c[1]) * cells + c[2];
    for (i, q) in p.iter().enumerate() {
        grid[key(q.map(cell))].push(i);
    }
    for (i, q) in p.iter().enumerate() {
        let c = q.map(cell);
        for dx in -1i64..=1 {
            for dy in -1i64..=1 {
                for dz in -1i64..=1 {
                    let nc = [c[0] as i64 + dx, c[1] as i64 + dy, c[2] as i64 + dz];
                    if nc.iter().any(|&v| v < 0 || v >= cells as i64) {
                        continue;
                    }
                    for &j in &grid[key(nc.map(|v| v as usize))] {
                        if j <= i {
                            continue;
                        }
                        let d = [0, 1, 2].map(|a| q[a] - p[j][a]);
                        if d.iter().all(|v| v.abs() < r) {
                            for (a, da) in d.iter().enumerate() {
                                let s = if *da >= 0.0 { 1.0 } else { -1.0 };
                                let bh = rng.gen_range(-80.0..80.0);
                                rows.push(Row::pair(
                                    (4 * i + a) as u32,
                                    (4 * j + a) as u32,
                                    s,
                                    bh,
                                    alpha,
                                ));
                            }
                        }
                    }
                }
            }
        }
    }
    Snapshot { m, f, rows }
}

fn bench_kkt(c: &mut Criterion) {
    let mut group = c.benchmark_group("kkt_solve");
    let sizes: Vec<usize> = match std::env::var("KKT_N") {
        Ok(v) => v.split(',').filter_map(|x| x.trim().parse().ok()).collect(),
        Err(_) => vec![80, 1000, 10000],
    };
    for n in sizes {
        let s = snapshot(n, 42 + n as u64);
        // Every repeat solves the same system: a warm start would begin at the answer, and the
        // factors of the last repeat would be reused.
        let mut settings = KktSettings::default()
            .with_warm_start(false)
            .with_reuse_factors(false);
        if let Ok(v) = std::env::var("KKT_DENSE_MAX") {
            settings.dense_max = v.parse().expect("KKT_DENSE_MAX");
        }
        if let Ok(v) = std::env::var("KKT_TWIN_SHIFTS") {
            settings.twin_shifts = v.parse().expect("KKT_TWIN_SHIFTS");
        }
        if std::env::var("KKT_CG").is_ok() {
            settings.large_method = LargeMethod::Cg;
        }
        let mut solver = KktSolver::with_settings(settings);
        let mut x = vec![0.0; s.m.len()];
        let mut l = vec![0.0; s.rows.len()];
        let st = solver
            .solve(&s.m, &s.f, &s.rows, &mut x, &mut l)
            .expect("solve");
        eprintln!(
            "N={n}: {} columns, {} rows ({} pair rows), {st:?}",
            s.m.len(),
            s.rows.len(),
            s.rows.len() - 3 * n
        );
        if let Some(iters) = std::env::var("KKT_ITERS")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
        {
            // Fixed-count mode for instruction counting (`valgrind --tool=callgrind`).
            for _ in 0..iters {
                let st = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l);
                black_box(st.expect("solve"));
            }
            continue;
        }
        bench_solve(&mut group, BenchmarkId::from_parameter(n), &mut solver, &s);
    }
    group.finish();
}

/// `groups` components of `k` drones each (columns `4i..4i+3`): a chain plus `k` random extra
/// separation rows `Σ_a v_a (ẋ_ia − ẋ_ja)` per component, one 3-entry row per drone, one
/// tracking row per axis; separation rows at α = 1e-6 (safe-mode priorities), the rest 1e-2.
fn safe_snapshot(k: usize, groups: usize, seed: u64) -> Snapshot {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = k * groups;
    let m: Vec<f64> = (0..n).flat_map(|_| [1.0, 1.0, 1.0, 0.2]).collect();
    let f: Vec<f64> = (0..4 * n).map(|_| rng.gen_range(-5.0..5.0)).collect();
    let mut rows = Vec::new();
    let sep = |rng: &mut ChaCha8Rng, i: usize, j: usize, rows: &mut Vec<Row>| {
        let v: [f64; 3] = [0, 1, 2].map(|_| rng.gen_range(-1.0..1.0));
        let e: Vec<(usize, f64)> = (0..3)
            .flat_map(|a| [(4 * i + a, v[a]), (4 * j + a, -v[a])])
            .collect();
        rows.push(Row::new(&e, rng.gen_range(-1.0..1.0), 1e-6).expect("row"));
    };
    for g in 0..groups {
        let d0 = g * k;
        for i in d0 + 1..d0 + k {
            sep(&mut rng, i - 1, i, &mut rows);
        }
        for _ in 0..k {
            let (i, j) = (d0 + rng.gen_range(0..k), d0 + rng.gen_range(0..k));
            if i != j {
                sep(&mut rng, i, j, &mut rows);
            }
        }
        for i in d0..d0 + k {
            let e: Vec<(usize, f64)> = (0..3)
                .map(|a| (4 * i + a, rng.gen_range(-1.0..1.0)))
                .collect();
            rows.push(Row::new(&e, rng.gen_range(-1.0..1.0), 1e-4).expect("row"));
            for a in 0..4 {
                rows.push(Row::single(
                    (4 * i + a) as u32,
                    1.0,
                    rng.gen_range(-9.0..9.0),
                    1e-2,
                ));
            }
        }
    }
    Snapshot { m, f, rows }
}

fn bench_block(c: &mut Criterion) {
    let mut group = c.benchmark_group("kkt_block");
    for k in [2usize, 4, 6, 8, 12, 16, 32, 80] {
        let s = safe_snapshot(k, 240 / k, 7 + k as u64);
        for (name, block_min) in [("block", 0), ("scalar", usize::MAX)] {
            let settings = KktSettings::default()
                .with_block_min(block_min)
                .with_warm_start(false)
                .with_reuse_factors(false);
            let mut solver = KktSolver::with_settings(settings);
            let mut x = vec![0.0; s.m.len()];
            let mut l = vec![0.0; s.rows.len()];
            let st = solver
                .solve(&s.m, &s.f, &s.rows, &mut x, &mut l)
                .expect("solve");
            eprintln!("{name} K={k}: {st:?}");
            bench_solve(&mut group, BenchmarkId::new(name, k), &mut solver, &s);
        }
    }
    group.finish();
}

/// One criterion measurement of `solver.solve` on snapshot `s`.
fn bench_solve(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    id: BenchmarkId,
    solver: &mut KktSolver,
    s: &Snapshot,
) {
    let mut x = vec![0.0; s.m.len()];
    let mut l = vec![0.0; s.rows.len()];
    group.bench_function(id, |b| {
        b.iter(|| {
            let st = solver
                .solve(
                    black_box(&s.m),
                    black_box(&s.f),
                    black_box(&s.rows),
                    &mut x,
                    &mut l,
                )
                .expect("solve");
            black_box(st)
        })
    });
}

criterion_group!(benches, bench_kkt, bench_block);
criterion_main!(benches);
