//! One control step (`SwarmLaw::step`: active set, assembly of eq. 12, solve, `u`) on the saved
//! swarm snapshots of `benches/snapshots/` (N = 80, 1000, 10000; written by
//! `swarmctl bench --snapshot-dir benches/snapshots`), so that changes to the law can be compared.
//! The kinematics are computed once outside the timed loop; the law's buffers are warmed by one
//! untimed step, as in the steady state of a simulation.

use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

use swarmctl::bench::{Snapshot, StepInputs, SNAPSHOT_SIZES};

fn snapshot_path(n: usize) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("benches/snapshots")
        .join(Snapshot::file_name(n))
}

fn control_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("control_step");
    for n in SNAPSHOT_SIZES {
        let path = snapshot_path(n);
        let snap = match Snapshot::load(&path) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("skipping N = {n}: {e}");
                continue;
            }
        };
        let mut inputs = StepInputs::from(&snap);
        if let Err(e) = inputs.step() {
            eprintln!("skipping N = {n}: the law failed on the snapshot: {e}");
            continue;
        }
        let stats = inputs.law.stats();
        eprintln!(
            "N = {n}: t = {:.3} s, {} collision rows ({} pairs)",
            snap.header.t, stats.collision_rows, stats.active_pairs
        );
        if n >= 10000 {
            group.sample_size(10);
        } else {
            group.sample_size(100);
        }
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                // Invariant: the same inputs succeeded in the warm-up step above.
                let u = inputs.step().expect("warm-up step succeeded");
                criterion::black_box(u.len())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, control_step);
criterion_main!(benches);
