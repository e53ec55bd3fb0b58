//! One control step (`SwarmLaw::step`: active set, assembly of eq. 12, solve, `u`) on the saved
//! swarm snapshots of `benches/snapshots/`, so that changes to the law can be compared:
//! * group `control_step`: paper mode, N = 80, 1000, 10000 (`n{N}.snap`, written by
//!   `swarmctl bench --snapshot-dir benches/snapshots`);
//! * group `control_step_safe`: safe mode at N = 80 (`n80-safe.snap`, written by
//!   `swarmctl bench --config configs/table1-safe.toml --n 80 --snapshot-dir benches/snapshots`).
//!   The snapshot records its config file; the safe settings are re-read from it.
//!
//! The kinematics are computed once outside the timed loop; the law's buffers (and in safe mode
//! its memory of the previous tick: pushing rows, last command) are warmed by untimed steps, as
//! in the steady state of a simulation.

use std::path::{Path, PathBuf};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

use swarmctl::bench::{Snapshot, StepInputs, SNAPSHOT_SIZES};

/// Untimed warm-up steps in safe mode (the law's memory settles on the repeated input).
const SAFE_WARMUP: usize = 20;

/// Sizes with a safe-mode snapshot.
const SAFE_SIZES: [usize; 1] = [80];

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn snapshot_path(n: usize, safe: bool) -> PathBuf {
    root()
        .join("benches/snapshots")
        .join(Snapshot::file_name_for(n, safe))
}

/// The inputs of one snapshot, warmed up; `None` (with a message) when it cannot run.
fn prepare(n: usize, safe: bool) -> Option<(Snapshot, StepInputs)> {
    let path = snapshot_path(n, safe);
    let snap = match Snapshot::load(&path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("skipping N = {n}: {e}");
            return None;
        }
    };
    let settings = match snap.safe_settings(root()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("skipping N = {n}: {e}");
            return None;
        }
    };
    if safe && settings.is_none() {
        eprintln!(
            "skipping N = {n}: {} is not a safe-mode snapshot",
            path.display()
        );
        return None;
    }
    let mut inputs = StepInputs::new(&snap, settings);
    for _ in 0..if safe { SAFE_WARMUP } else { 1 } {
        if let Err(e) = inputs.step() {
            eprintln!("skipping N = {n}: the law failed on the snapshot: {e}");
            return None;
        }
    }
    let stats = inputs.law.stats();
    eprintln!(
        "N = {n}{}: t = {:.3} s, {} collision rows ({} pairs), {} envelope rows",
        if safe { " (safe)" } else { "" },
        snap.header.t,
        stats.collision_rows,
        stats.active_pairs,
        stats.envelope_rows
    );
    Some((snap, inputs))
}

fn run_group(c: &mut Criterion, name: &str, sizes: &[usize], safe: bool) {
    let mut group = c.benchmark_group(name);
    for &n in sizes {
        let Some((_snap, mut inputs)) = prepare(n, safe) else {
            continue;
        };
        group.sample_size(if n >= 10000 { 10 } else { 100 });
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                // Invariant: the same inputs succeeded in the warm-up steps above.
                let u = inputs.step().expect("warm-up step succeeded");
                criterion::black_box(u.len())
            })
        });
    }
    group.finish();
}

fn control_step(c: &mut Criterion) {
    run_group(c, "control_step", &SNAPSHOT_SIZES, false);
}

fn control_step_safe(c: &mut Criterion) {
    run_group(c, "control_step_safe", &SAFE_SIZES, true);
}

criterion_group!(benches, control_step, control_step_safe);
criterion_main!(benches);
