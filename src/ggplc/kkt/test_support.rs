//! Systems and checks shared by the tests of the solver's modules.

use nalgebra::{DMatrix, DVector};
use rand::{seq::SliceRandom, Rng};
use rand_chacha::ChaCha8Rng;

use super::*;

#[derive(Clone)]
pub(super) struct System {
    pub(super) m: Vec<f64>,
    pub(super) f: Vec<f64>,
    pub(super) rows: Vec<Row>,
}

pub(super) fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>();
    (d / n.max(1e-300)).sqrt()
}

/// Columns shuffled and split into blocks of the given sizes (plus `free` untouched columns);
/// each block gets random rows inside it (connected through a chain so it is one component),
/// with duplicates, collinear copies and mixed α.
pub(super) fn block_system(
    rng: &mut ChaCha8Rng,
    sizes: &[usize],
    free: usize,
    extra: f64,
) -> System {
    let n: usize = sizes.iter().sum::<usize>() + free;
    let mut perm: Vec<usize> = (0..n).collect();
    perm.shuffle(rng);
    let m: Vec<f64> = (0..n).map(|_| rng.gen_range(0.5..6.0)).collect();
    let f: Vec<f64> = (0..n).map(|_| rng.gen_range(-50.0..50.0)).collect();
    let mean_m = m.iter().sum::<f64>() / n as f64;
    let mut rows = Vec::new();
    let mut at = 0;
    for &s in sizes {
        let cols = &perm[at..at + s];
        at += s;
        let alpha = |rng: &mut ChaCha8Rng| mean_m * [1e-4, 3e-4, 1e-3][rng.gen_range(0..3)];
        // Chain so the block is connected; lone columns get a single row.
        if s == 1 {
            rows.push(Row::single(
                cols[0] as u32,
                1.0,
                rng.gen_range(-9.0..9.0),
                alpha(rng),
            ));
        }
        for w in cols.windows(2) {
            let (a, b) = (rng.gen_range(0.5..2.0), rng.gen_range(-2.0..-0.5));
            let r = Row::new(
                &[(w[0], a), (w[1], b)],
                rng.gen_range(-9.0..9.0),
                alpha(rng),
            );
            rows.push(r.unwrap());
        }
        let k = (extra * s as f64).round() as usize;
        for _ in 0..k {
            let len = rng.gen_range(1..=s.min(MAX_ROW_NNZ));
            let entries: Vec<(usize, f64)> = cols
                .choose_multiple(rng, len)
                .map(|&c| (c, rng.gen_range(-2.0..2.0)))
                .collect();
            let r = Row::new(&entries, rng.gen_range(-9.0..9.0), alpha(rng)).unwrap();
            rows.push(r);
            match rng.gen_range(0..4) {
                0 => rows.push(r), // exact duplicate
                1 => {
                    // collinear copy, different b̂ and α (inconsistent: regularization decides)
                    let mut c = r;
                    let s = rng.gen_range(-3.0..3.0);
                    c.val.iter_mut().for_each(|v| *v *= s);
                    c.b_hat = rng.gen_range(-9.0..9.0);
                    c.alpha = alpha(rng);
                    rows.push(c);
                }
                _ => {}
            }
        }
    }
    rows.shuffle(rng);
    System { m, f, rows }
}

pub(super) fn dense_ref(s: &System) -> KktSolution {
    let n = s.m.len();
    let (a, b, al) = rows_to_dense(n, &s.rows).unwrap();
    let m = DMatrix::from_diagonal(&DVector::from_vec(s.m.clone()));
    solve_dense(&m, &DVector::from_vec(s.f.clone()), &a, &b, &al).unwrap()
}

pub(super) fn fast(solver: &mut KktSolver, s: &System) -> (Vec<f64>, Vec<f64>, SolveStats) {
    let mut x = vec![f64::NAN; s.m.len()];
    let mut l = vec![f64::NAN; s.rows.len()];
    let st = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
    (x, l, st)
}

pub(super) fn assert_equal(s: &System, solver: &mut KktSolver, tag: &str) -> SolveStats {
    let r = dense_ref(s);
    let (x, l, st) = fast(solver, s);
    let (ex, el) = (rel(&x, r.xdot.as_slice()), rel(&l, r.lambda.as_slice()));
    if std::env::var("KKT_VERBOSE").is_ok() {
        println!("{tag}: rel err xdot {ex:e}, lambda {el:e}, {st:?}");
    }
    assert!(
        ex < 1e-9 && el < 1e-9,
        "{tag}: rel err xdot {ex:e}, lambda {el:e}, {st:?}"
    );
    st
}

/// Per axis: N drones, each a tracking row on its column, and pair rows `±(ẋ_i − ẋ_j)`
/// between near neighbours (positions on a line so components can be long).
pub(super) fn swarm_axis(rng: &mut ChaCha8Rng, n: usize, pair_prob: f64) -> System {
    let m = vec![1.0; n];
    let alpha = 1.0 / 1e4;
    let f: Vec<f64> = (0..n).map(|_| rng.gen_range(-10.0..10.0)).collect();
    let mut rows: Vec<Row> = (0..n)
        .map(|i| Row::single(i as u32, 1.0, rng.gen_range(-20.0..20.0), alpha))
        .collect();
    for i in 0..n {
        for j in i + 1..(i + 4).min(n) {
            if rng.gen_bool(pair_prob) {
                let v = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
                rows.push(Row::pair(
                    i as u32,
                    j as u32,
                    v,
                    rng.gen_range(-30.0..30.0),
                    alpha,
                ));
            }
        }
    }
    System { m, f, rows }
}

pub(super) fn addr<T>(v: &[T]) -> usize {
    v.as_ptr() as usize
}

/// The heap addresses of nested buffers, combined.
pub(super) fn addrs<T>(v: &[Vec<T>]) -> usize {
    v.iter().map(|a| addr(a)).fold(0, usize::wrapping_add)
}

/// Solves `s` (once solved with `solver`) three times more factoring afresh, then three
/// times reusing the factors, and asserts that none of the `buffers` moved: the steady state
/// does not allocate.
pub(super) fn assert_buffers_stay(
    solver: &mut KktSolver,
    s: &System,
    tag: &str,
    buffers: impl Fn(&KktSolver) -> Vec<usize>,
) {
    let before = buffers(solver);
    for reuse in [false, true] {
        solver.set_settings(solver.settings().with_reuse_factors(reuse));
        for _ in 0..3 {
            let _ = fast(solver, s);
        }
        assert_eq!(before, buffers(solver), "{tag}, reuse {reuse}");
    }
}

/// The paper's swarm on all axes: drone i owns columns 4i..4i+3 (M = m, m, m, I_z), three
/// tracking rows, and three pair rows per pair within the cuboid `r` (positions uniform in
/// a cube of the given edge). `alpha_axis`/`mass_axis` scale α and m per axis to break the
/// symmetry between the x, y and z systems.
pub(super) fn swarm3(
    rng: &mut ChaCha8Rng,
    n: usize,
    edge: f64,
    alpha_axis: [f64; 3],
    mass_axis: [f64; 3],
) -> System {
    let (alpha, r) = (1e-4, 1.0);
    let p: Vec<[f64; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|_| rng.gen_range(0.0..edge)))
        .collect();
    let mut m = Vec::new();
    for _ in 0..n {
        m.extend_from_slice(&[mass_axis[0], mass_axis[1], mass_axis[2], 0.2]);
    }
    let f: Vec<f64> = (0..4 * n).map(|_| rng.gen_range(-5.0..5.0)).collect();
    let mut rows = Vec::new();
    for i in 0..n {
        for (a, s) in alpha_axis.iter().enumerate() {
            let c = (4 * i + a) as u32;
            let b = rng.gen_range(-50.0..50.0);
            rows.push(Row::single(c, 1.0, b, alpha * s));
        }
    }
    for i in 0..n {
        for j in i + 1..n {
            let d = [0, 1, 2].map(|a| p[i][a] - p[j][a]);
            if d.iter().all(|v| v.abs() < r) {
                for (a, da) in d.iter().enumerate() {
                    let sgn = if *da >= 0.0 { 1.0 } else { -1.0 };
                    rows.push(Row::pair(
                        (4 * i + a) as u32,
                        (4 * j + a) as u32,
                        sgn,
                        rng.gen_range(-80.0..80.0),
                        alpha * alpha_axis[a],
                    ));
                }
            }
        }
    }
    System { m, f, rows }
}

/// A random graph's system over `nodes` columns: masses, a one-entry row per column, pair
/// rows `v ẋ_i − v ẋ_j` on each pair with probability `p` (all on two nodes; both
/// orientations; `v = 1` when `uniform`), one α. Returns `(m, rows)`.
pub(super) fn graph_system(
    rng: &mut ChaCha8Rng,
    nodes: usize,
    uniform: bool,
    p: f64,
) -> (Vec<f64>, Vec<Row>) {
    let alpha = 1e-3;
    let m: Vec<f64> = (0..nodes).map(|_| rng.gen_range(0.5..2.0)).collect();
    let mut rows = Vec::new();
    for i in 0..nodes {
        rows.push(Row::single(i as u32, rng.gen_range(0.5..2.0), 0.0, alpha));
    }
    for i in 0..nodes {
        for j in 0..i {
            if nodes == 2 || rng.gen_bool(p) {
                let v = if uniform {
                    1.0
                } else {
                    rng.gen_range(0.3..3.0)
                };
                let (a, b) = if rng.gen_bool(0.5) { (i, j) } else { (j, i) };
                rows.push(Row::pair(a as u32, b as u32, v, 0.0, alpha));
            }
        }
    }
    (m, rows)
}

/// `H = M + Aᵀ D⁻¹ A`, dense.
pub(super) fn dense_h(nodes: usize, m: &[f64], rows: &[Row]) -> DMatrix<f64> {
    let (a, _, al) = rows_to_dense(nodes, rows).unwrap();
    let d_inv = DMatrix::from_diagonal(&al.map(|v| 1.0 / v));
    DMatrix::from_diagonal(&DVector::from_vec(m.to_vec())) + a.transpose() * d_inv * &a
}

/// Safe-mode-like system over drones (columns `4i..4i+3` = x, y, z, yaw): drones shuffled
/// into groups of the given sizes; in every group a chain plus random extra 6-entry
/// separation rows (x, y, z of two drones), 3-entry rows on one drone, one tracking row
/// per axis, α over three decades; yaw columns get their own one-entry rows.
pub(super) fn safe_system(rng: &mut ChaCha8Rng, groups: &[usize], extra: f64) -> System {
    let nd: usize = groups.iter().sum();
    let mut perm: Vec<usize> = (0..nd).collect();
    perm.shuffle(rng);
    let m: Vec<f64> = (0..4 * nd).map(|_| rng.gen_range(0.5..3.0)).collect();
    let f: Vec<f64> = (0..4 * nd).map(|_| rng.gen_range(-20.0..20.0)).collect();
    let alpha = |rng: &mut ChaCha8Rng| [1e-4, 1e-3, 1e-1][rng.gen_range(0..3)];
    let mut rows = Vec::new();
    let pair = |rng: &mut ChaCha8Rng, i: usize, j: usize| {
        let mut e = Vec::new();
        for a in 0..3 {
            let v = rng.gen_range(-1.0..1.0);
            e.push((4 * i + a, v));
            e.push((4 * j + a, -v));
        }
        Row::new(&e, rng.gen_range(-5.0..5.0), alpha(rng)).unwrap()
    };
    let mut at = 0;
    for &g in groups {
        let d = &perm[at..at + g];
        at += g;
        for w in d.windows(2) {
            rows.push(pair(rng, w[0], w[1]));
        }
        for _ in 0..(extra * g as f64).round() as usize {
            let (i, j) = (d[rng.gen_range(0..g)], d[rng.gen_range(0..g)]);
            if i != j {
                rows.push(pair(rng, i, j));
            }
            let i = d[rng.gen_range(0..g)];
            let e: Vec<(usize, f64)> = (0..3)
                .map(|a| (4 * i + a, rng.gen_range(-1.0..1.0)))
                .collect();
            rows.push(Row::new(&e, rng.gen_range(-5.0..5.0), alpha(rng)).unwrap());
        }
        for &i in d {
            for a in 0..4 {
                rows.push(Row::single(
                    (4 * i + a) as u32,
                    1.0,
                    rng.gen_range(-9.0..9.0),
                    alpha(rng),
                ));
            }
        }
    }
    rows.shuffle(rng);
    System { m, f, rows }
}

/// The compact `H` of `rows` over `nodes` columns of masses `m`, as CG builds it (identity
/// local numbering); its adjacency lists are not built yet.
pub(super) fn compact_of(nodes: usize, m: &[f64], rows: &[Row]) -> compact::CompactStore {
    let local: Vec<u32> = (0..nodes as u32).collect();
    let mut rhs = vec![0.0; nodes];
    let mut h = compact::CompactStore::default();
    let mut build = h.builder(&local, &mut rhs);
    build.d0.extend_from_slice(m);
    for r in rows {
        build.row::<1, MAX_ROW_NNZ>(r, 0);
    }
    h
}
