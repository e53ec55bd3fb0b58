//! Candidate-pair search (`swarm::neighbors::Grid::pairs_within`) on the saved swarm snapshots of
//! `benches/snapshots/` (N = 80, 1000, 10000) with the law's cuboid reach `r` of the snapshot.
//! The grid's buffers are warmed by one untimed call, as in the steady state of a simulation.
//!
//! `NEIGHBORS_QUICK=k`: no criterion; k timed calls per N, the median and the minimum printed
//! (a fast comparison harness).

use std::path::PathBuf;
use std::time::Instant;

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use swarmctl::bench::{Snapshot, SNAPSHOT_SIZES};
use swarmctl::swarm::neighbors::Grid;

fn load(n: usize) -> Option<(Vec<Vector3<f64>>, Vector3<f64>)> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("benches/snapshots")
        .join(Snapshot::file_name(n));
    match Snapshot::load(&path) {
        Ok(s) => {
            let p = s.kinematics().iter().map(|k| k.p).collect();
            Some((p, Vector3::from(s.header.r)))
        }
        Err(e) => {
            eprintln!("skipping N = {n}: {e}");
            None
        }
    }
}

fn quick(k: usize) {
    for n in SNAPSHOT_SIZES {
        let Some((p, r)) = load(n) else { continue };
        let (t, pairs) = time(&mut Grid::new(), &p, r, k);
        println!("N = {n:5}: {pairs:6} pairs, pairs_within min {t:9.2} µs");
        if n <= 1000 {
            let (tb, _) = time(
                &mut Grid::with_brute_force_below(usize::MAX),
                &p,
                r,
                k.min(200),
            );
            println!("           all-pairs    min {tb:9.2} µs");
        }
    }
}

/// Best time of `k` calls, cycling through 16 copies of `p` jittered by ±5 mm (so that the branch
/// predictor cannot learn one fixed input, as it would not in a simulation), and the pair count of
/// the first copy.
fn time(g: &mut Grid, p: &[Vector3<f64>], r: Vector3<f64>, k: usize) -> (f64, usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let copies: Vec<Vec<Vector3<f64>>> = (0..16)
        .map(|_| {
            p.iter()
                .map(|q| q + Vector3::from_fn(|_, _| rng.gen_range(-5e-3..5e-3)))
                .collect()
        })
        .collect();
    let mut out = Vec::new();
    g.pairs_within(&copies[0], r, &mut out);
    let pairs = out.len();
    let mut best = f64::INFINITY;
    let cold = std::env::var("NEIGHBORS_COLD").is_ok();
    let mut junk: Vec<u64> = (0..1 << 16).map(|_| rng.gen()).collect();
    for it in 0..k {
        let q = &copies[it % copies.len()];
        if cold {
            pollute(&mut junk);
        }
        let t0 = Instant::now();
        g.pairs_within(black_box(q), black_box(r), &mut out);
        best = best.min(t0.elapsed().as_secs_f64() * 1e6);
    }
    (best, pairs)
}

/// Data-dependent branches over 512 KiB, standing in for the rest of a control step between
/// two calls (`NEIGHBORS_COLD`): caches and branch predictor are not warm for the next call.
fn pollute(junk: &mut [u64]) {
    let mut acc = 0u64;
    for x in junk.iter_mut() {
        if *x & 1 == 1 {
            acc = acc.wrapping_add(*x);
        } else {
            acc ^= *x >> 3;
        }
        *x = x.rotate_left(7) ^ acc;
    }
    black_box(acc);
}

/// All-pairs loop vs grid on the densest `n` drones of the N = 1000 snapshot (nearest to its
/// centroid), for the choice of `BRUTE_FORCE_BELOW`.
fn threshold(k: usize) {
    let Some((p, r)) = load(1000) else { return };
    let c = p.iter().sum::<Vector3<f64>>() / p.len() as f64;
    let mut by_d = p.clone();
    by_d.sort_by(|a, b| (a - c).norm().total_cmp(&(b - c).norm()));
    for n in [48, 64, 80, 100, 128, 160, 200] {
        let q = &by_d[..n];
        let (tb, nb) = time(&mut Grid::with_brute_force_below(usize::MAX), q, r, k);
        let (tg, ng) = time(&mut Grid::with_brute_force_below(0), q, r, k);
        assert_eq!(nb, ng);
        let (tg2, _) = time(&mut Grid::with_brute_force_below(0), q, r, k);
        let tg = tg.min(tg2);
        println!("n = {n:4}: {nb:5} pairs, all-pairs {tb:7.2} µs, grid {tg:7.2} µs (min)");
    }
}

fn neighbors(c: &mut Criterion) {
    if let Some(k) = std::env::var("NEIGHBORS_THRESHOLD")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
    {
        threshold(k.max(1));
        return;
    }
    if let Some(k) = std::env::var("NEIGHBORS_QUICK")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
    {
        quick(k.max(1));
        return;
    }
    let mut group = c.benchmark_group("pairs_within");
    for n in SNAPSHOT_SIZES {
        let Some((p, r)) = load(n) else { continue };
        let mut g = Grid::new();
        let mut out = Vec::new();
        g.pairs_within(&p, r, &mut out);
        group.bench_with_input(BenchmarkId::from_parameter(n), &p, |b, p| {
            b.iter(|| g.pairs_within(black_box(p), black_box(r), &mut out))
        });
    }
    group.finish();
}

criterion_group!(benches, neighbors);
criterion_main!(benches);
