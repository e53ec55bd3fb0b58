use rand::{Rng, SeedableRng};

use super::super::{Leader, Trajectory};
use super::*;
use crate::config::LeaderConfig;

fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

/// Peak speed and acceleration of a piece on every `stride`-th sample, by `eval_tau`.
fn sampled(piece: &Piece, stride: usize) -> (f64, f64) {
    let (mut v, mut a): (f64, f64) = (0.0, 0.0);
    for i in (0..=PEAK_SAMPLES).step_by(stride) {
        let st = piece.eval_tau(i as f64 / PEAK_SAMPLES as f64);
        v = v.max(st.p[1].norm());
        a = a.max(st.p[2].norm());
    }
    (v, a)
}

/// The grid of `timed` and its candidate pieces, limits and rest-start cut-off.
struct Scan {
    grid: Vec<f64>,
    v_lim: f64,
    a_lim: f64,
    skip_below: f64,
}

fn scan_of(start: &LeaderState, target: Option<Vector3<f64>>, limits: Limits) -> Option<Scan> {
    let dist = target.map_or(0.0, |t| (t - start.p[0]).norm());
    if dist < 1e-12 && start.is_at_rest(1e-12) {
        return None;
    }
    let t_rr = smooth_step_duration(dist, limits);
    let t_hi = 4.0 * (t_rr + 4.0 * start.p[1].norm() / limits.accel) + 2.0;
    let mut grid = Vec::new();
    let mut t = (limits.speed / limits.accel).min(t_hi);
    while t <= t_hi * 1.0001 {
        grid.push(t);
        t *= 1.03;
    }
    let rest_start = start.is_at_rest(0.0) && target.is_some();
    Some(Scan {
        grid,
        v_lim: limits.speed.max(start.p[1].norm()),
        a_lim: limits.accel.max(start.p[2].norm()),
        skip_below: if rest_start { 0.9 * t_rr } else { 0.0 },
    })
}

fn piece(start: &LeaderState, target: Option<Vector3<f64>>, t: f64) -> Piece {
    let mut p = Piece::poly(0.0, t, hermite(start, target, t));
    if let Some(goal) = target {
        p.end = goal;
    }
    p
}

/// The definition of `timed`: every grid point, going up, on every sample; the first that
/// meets the limits, else the first of least violation.
fn full_scan(
    start: &LeaderState,
    target: Option<Vector3<f64>>,
    limits: Limits,
) -> Option<(f64, Piece)> {
    let s = scan_of(start, target, limits)?;
    let mut best: Option<(f64, Piece)> = None;
    for &t in &s.grid {
        let p = piece(start, target, t);
        let (pv, pa) = sampled(&p, 1);
        let viol = (pv / s.v_lim).max(pa / s.a_lim);
        if viol <= 1.0 {
            return Some((viol, p));
        }
        if best.as_ref().is_none_or(|(b, _)| viol < *b) {
            best = Some((viol, p));
        }
    }
    best
}

/// The search as it was before this module (one sample in ten rejects a point in the first
/// pass; the least-violating pass samples every point in full): the "before" of the timing.
fn previous(
    start: &LeaderState,
    target: Option<Vector3<f64>>,
    limits: Limits,
) -> Option<(f64, Piece)> {
    let s = scan_of(start, target, limits)?;
    let viol = |p: &Piece, stride| {
        let (pv, pa) = sampled(p, stride);
        (pv / s.v_lim).max(pa / s.a_lim)
    };
    for &t in s.grid.iter().filter(|&&t| t >= s.skip_below) {
        let p = piece(start, target, t);
        if viol(&p, 10) <= 1.0 && viol(&p, 1) <= 1.0 {
            return Some((viol(&p, 1), p));
        }
    }
    full_scan(start, target, limits)
}

fn state(p: [Vector3<f64>; 5]) -> LeaderState {
    LeaderState { p }
}

/// `timed` against the plain scan, toward `target` and braking; which of the two branches
/// (first fit, least violation) the scan took, as `(fits, least)`.
fn check(start: &LeaderState, target: Vector3<f64>, limits: Limits) -> (usize, usize) {
    let (mut fits, mut least) = (0, 0);
    for goal in [Some(target), None] {
        let want = full_scan(start, goal, limits);
        assert_eq!(
            timed(0.0, start, goal, limits),
            want,
            "{start:?} to {goal:?} at {limits:?}"
        );
        match want {
            Some((viol, _)) if viol <= 1.0 => fits += 1,
            Some(_) => least += 1,
            None => {}
        }
    }
    (fits, least)
}

#[test]
fn a_sample_has_the_bits_of_eval_tau() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for _ in 0..50 {
        let mut c = [Vector3::zeros(); 10];
        for ck in c.iter_mut() {
            *ck = v(rng.gen_range(-9.0..9.0), rng.gen_range(-9.0..9.0), 0.3);
        }
        let p = Piece::poly(0.0, rng.gen_range(0.2..30.0), c);
        let r = Rates::of(&p).expect("a polynomial");
        for i in 0..=PEAK_SAMPLES {
            let st = p.eval_tau(i as f64 / PEAK_SAMPLES as f64);
            assert_eq!(r.at(i), (st.p[1].norm(), st.p[2].norm()), "sample {i}");
        }
    }
}

#[test]
fn a_transition_is_the_one_the_full_grid_search_finds() {
    let mut seen = (0, 0);
    let mut add = |f: (usize, usize)| seen = (seen.0 + f.0, seen.1 + f.1);
    for (dist, speed, accel, vel, acc, jerk, snap) in [
        (0.3, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0),
        (2.0, 2.0, 1.5, 0.0, 0.0, 0.0, 0.0),
        (10.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0),
        (25.0, 3.0, 1.5, 0.0, 0.0, 0.0, 0.0),
        (400.0, 5.0, 0.5, 0.0, 0.0, 0.0, 0.0),
        // Moving starts: towards, across and away from the target, and one that cannot meet
        // the limits in one piece (the least-violating point).
        (10.0, 3.0, 1.5, 2.5, 0.3, 0.0, 0.0),
        (4.0, 2.0, 1.5, -1.8, 0.0, 0.0, 0.0),
        (30.0, 3.0, 1.5, 3.0, -1.0, 0.0, 0.0),
        (0.5, 1.0, 1.0, 4.0, 2.0, 0.0, 0.0),
        // Mid-flight starts, with jerk and snap (a leader between waypoints, a spiral).
        (10.0, 3.0, 1.5, 2.0, 0.8, 1.5, -3.0),
        (1.0, 1.0, 1.0, 1.5, -1.2, 4.0, 9.0),
        (50.0, 2.0, 1.0, -2.0, 1.0, -2.0, 6.0),
        (0.0, 2.0, 2.0, 0.5, 0.5, 0.5, 0.5),
    ] {
        let p0 = v(1.0, -2.0, 0.5);
        let dir = v(0.6, -0.8, 0.0);
        let start = state([
            p0,
            v(vel * 0.6, vel * 0.2, 0.1 * vel),
            v(0.0, acc, 0.0),
            v(jerk, 0.0, -0.5 * jerk),
            v(0.3 * snap, -snap, 0.0),
        ]);
        add(check(&start, p0 + dir * dist, Limits { speed, accel }));
    }
    // Exactly at rest at the goal: nothing to plan.
    let rest = LeaderState::at_rest(v(1.0, 2.0, 3.0));
    assert_eq!(timed(0.0, &rest, Some(rest.p[0]), Limits::default()), None);
    assert_eq!(timed(0.0, &rest, None, Limits::default()), None);
    assert!(seen.0 > 0 && seen.1 > 0, "both branches: {seen:?}");
}

#[test]
fn random_moving_starts_give_the_full_grid_search_s_piece() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let mut seen = (0, 0);
    for _ in 0..120 {
        let mut r3 = |s: f64| {
            v(
                rng.gen_range(-s..s),
                rng.gen_range(-s..s),
                rng.gen_range(-s..s),
            )
        };
        let start = state([r3(20.0), r3(3.0), r3(2.0), r3(3.0), r3(6.0)]);
        let target = r3(30.0);
        let limits = Limits {
            speed: rng.gen_range(0.5..5.0),
            accel: rng.gen_range(0.5..3.0),
        };
        let f = check(&start, target, limits);
        seen = (seen.0 + f.0, seen.1 + f.1);
    }
    assert!(seen.0 > 20 && seen.1 > 20, "both branches: {seen:?}");
}

/// Starts taken from real leaders in flight: the paper's spiral and a waypoint loop.
fn leaders_in_flight() -> Vec<(LeaderState, Vector3<f64>)> {
    let spiral = Leader::from_config(&LeaderConfig {
        name: "S".into(),
        trajectory: Trajectory::Spiral {
            start: [0.0, 0.0, 0.0],
            end: [2.5, -8.5, 8.0],
            turns: 1.5,
            duration: 12.0,
        },
        start_s: 0.0,
    })
    .expect("the paper's spiral");
    let square = |k: usize| {
        let s = 10.0 + k as f64;
        Leader::from_config(&LeaderConfig {
            name: format!("W{k}"),
            trajectory: Trajectory::Waypoints {
                points: vec![[0.0, 0.0, 5.0], [s, 0.0, 5.0], [s, s, 6.0], [0.0, s, 5.0]],
                speed: 2.0,
                accel: 1.0,
                hold: 0.0,
            },
            start_s: 0.0,
        })
        .expect("a waypoint leader")
    };
    (0..100)
        .map(|k| {
            let t = 0.37 * k as f64 + 0.5;
            let l = if k % 4 == 0 {
                spiral.clone()
            } else {
                square(k)
            };
            let start = l.eval(t % l.end_time().max(1.0));
            let slot = v((k % 10) as f64 * 3.0, (k / 10) as f64 * 3.0, 2.0);
            (start, slot)
        })
        .collect()
}

#[test]
fn starts_from_leaders_in_flight_give_the_full_grid_search_s_piece() {
    for (start, slot) in leaders_in_flight().into_iter().step_by(7) {
        check(&start, slot, Limits::default());
    }
}

/// This thread's time on a CPU (ns), from Linux's `/proc/thread-self/schedstat`: unlike the
/// wall clock, not inflated by other processes on a loaded host. 0 where it is not readable.
fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// Wall and CPU time of one call of `f` (ms), over `reps` calls (the CPU clock moves in
/// steps of a few ms).
fn timing(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let (t0, c0) = (std::time::Instant::now(), cpu_ns());
    for _ in 0..reps {
        f();
    }
    let cpu = (cpu_ns() - c0) as f64 * 1e-6;
    let n = reps as f64;
    (t0.elapsed().as_secs_f64() * 1e3 / n, cpu / n)
}

/// The cost of 100 approach transitions (a brake and a direct piece each, as `transition`
/// times them), before and after, paired: alternating runs in one process; and of a 100-vehicle
/// take-off. A measurement, not a check (wall and CPU ms, sorted):
/// `cargo test --release --lib leader::search -- --ignored --nocapture`.
#[test]
#[ignore]
fn approach_planning_time() {
    let inputs = leaders_in_flight();
    let limits = Limits::default();
    type Search = dyn Fn(&LeaderState, Option<Vector3<f64>>, Limits) -> Option<(f64, Piece)>;
    let run = |f: &Search, reps: usize| {
        timing(reps, || {
            for (start, slot) in &inputs {
                std::hint::black_box(f(start, None, limits));
                std::hint::black_box(f(start, Some(*slot), limits));
            }
        })
    };
    let (mut before, mut after) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        before.push(run(&previous, 1));
        after.push(run(&|s, g, l| timed(0.0, s, g, l), 10));
    }
    before.sort_by(|x, y| x.1.total_cmp(&y.1));
    after.sort_by(|x, y| x.1.total_cmp(&y.1));
    println!("100 approach transitions, ms: before {before:.1?}, after {after:.1?}");
    // The take-off as the service plans it (`Transfer::from_rest`): 100 vehicles from the
    // ground to 10 m, at the take-off limits' defaults.
    let (speed, accel) = (1.0, 1.0);
    let mut takeoff = Vec::new();
    for _ in 0..5 {
        takeoff.push(timing(200, || {
            for (_, slot) in &inputs {
                let l = Leader::stationary(*slot - v(0.0, 0.0, 2.0));
                std::hint::black_box(l.goto(0.0, *slot + v(0.0, 0.0, 8.0), speed, accel).ok());
            }
        }));
    }
    takeoff.sort_by(|x, y| x.1.total_cmp(&y.1));
    println!("100 take-off transitions, ms: {takeoff:.3?}");
}
