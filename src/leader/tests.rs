use super::*;

fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

fn cfg(trajectory: Trajectory, start_s: f64) -> LeaderConfig {
    LeaderConfig {
        name: "L".into(),
        trajectory,
        start_s,
    }
}

fn paper_spiral() -> Leader {
    Leader::from_config(&cfg(
        Trajectory::Spiral {
            start: [0.0, 0.0, 0.0],
            end: [2.5, -8.5, 8.0],
            turns: 1.5,
            duration: 12.0,
        },
        0.0,
    ))
    .unwrap()
}

/// Central finite difference of derivative k-1 must match derivative k (k = 1..4) at t.
fn check_fd(l: &Leader, t: f64, h: f64, rel: f64) {
    let a = l.eval(t - h);
    let b = l.eval(t + h);
    let c = l.eval(t);
    for k in 1..5 {
        let fd = (b.p[k - 1] - a.p[k - 1]) / (2.0 * h);
        let scale = 1.0 + c.p[k].norm();
        assert!(
            (fd - c.p[k]).norm() <= rel * scale,
            "t={t} k={k}: fd {fd:?} vs analytic {:?}",
            c.p[k]
        );
    }
}

/// C⁴ from the right at a join: `l` at `t` has exactly the state `s0`, and the state at `t + h`
/// matches the degree-(4-k) Taylor expansion of `s0` for derivative k, to within the size of
/// the next term (estimated from the fifth derivative, by a difference of snap).
fn check_taylor(s0: &LeaderState, l: &Leader, t: f64) {
    let j = l.eval(t);
    for k in 0..5 {
        assert!(
            (j.p[k] - s0.p[k]).norm() <= 1e-9 * (1.0 + s0.p[k].norm()),
            "join k={k}: {:?} vs {:?}",
            j.p[k],
            s0.p[k]
        );
    }
    for &h in &[1e-4, 1e-3] {
        let s1 = l.eval(t + h);
        let p5 = ((s1.p[4] - j.p[4]) / h).norm();
        for k in 0..5 {
            let mut pred = Vector3::zeros();
            let mut f = 1.0;
            for jj in 0..(5 - k) {
                pred += s0.p[k + jj] * (h.powi(jj as i32) / f);
                f *= (jj + 1) as f64;
            }
            let next = p5 * h.powi((5 - k) as i32) / f; // f = (5-k)!
            let tol = 3.0 * next + 1e-10 * (1.0 + s0.p[k].norm());
            assert!(
                (pred - s1.p[k]).norm() <= tol,
                "k={k} h={h}: pred {pred:?} vs {:?} (tol {tol})",
                s1.p[k]
            );
        }
    }
}

fn sampled_peaks(l: &Leader, t0: f64, t1: f64, n: usize) -> (f64, f64) {
    let mut pv: f64 = 0.0;
    let mut pa: f64 = 0.0;
    for i in 0..=n {
        let st = l.eval(t0 + (t1 - t0) * i as f64 / n as f64);
        pv = pv.max(st.p[1].norm());
        pa = pa.max(st.p[2].norm());
    }
    (pv, pa)
}

#[test]
fn smooth_step_ends_and_closed_form_peaks() {
    let s0 = smooth_step(0.0);
    let s1 = smooth_step(1.0);
    assert_eq!(s0[0], 0.0);
    assert!((s1[0] - 1.0).abs() < 1e-12);
    for k in 1..5 {
        assert!(s0[k].abs() < 1e-12 && s1[k].abs() < 1e-9, "k={k}");
    }
    // s'(τ) = 630 τ⁴ (1-τ)⁴.
    for &tau in &[0.1, 0.37, 0.5, 0.81] {
        let d = smooth_step(tau);
        let want = 630.0 * (tau * (1.0 - tau)).powi(4);
        assert!((d[1] - want).abs() < 1e-9);
    }
    let n = 200_000;
    let (mut m1, mut m2) = (0.0f64, 0.0f64);
    for i in 0..=n {
        let d = smooth_step(i as f64 / n as f64);
        m1 = m1.max(d[1]);
        m2 = m2.max(d[2].abs());
    }
    assert!((m1 - SMOOTH_STEP_MAX_D1).abs() < 1e-6, "{m1}");
    assert!((m2 - smooth_step_max_d2()).abs() < 1e-6, "{m2}");
}

#[test]
fn spiral_starts_ends_and_is_stationary() {
    let l = paper_spiral();
    let s = l.eval(0.0);
    assert!(s.p[0].norm() < 1e-12);
    assert!(s.is_at_rest(1e-12));
    let e = l.eval(12.0);
    assert!((e.p[0] - v(2.5, -8.5, 8.0)).norm() < 1e-9, "{:?}", e.p[0]);
    assert!(e.is_at_rest(1e-9), "{e:?}");
    // Just before the end the analytic derivatives are already tiny and continuous.
    let e2 = l.eval(12.0 - 1e-6);
    assert!(e2.is_at_rest(1e-4), "{e2:?}");
    let late = l.eval(30.0);
    assert_eq!(late.p[0], v(2.5, -8.5, 8.0));
    assert!(late.is_at_rest(0.0));
    assert_eq!(l.end_time(), 12.0);
    // Before the start: the start state.
    assert_eq!(l.eval(-3.0), l.eval(0.0));
}

#[test]
fn spiral_shape_matches_the_paper_formula() {
    let l = paper_spiral();
    let r = (2.5f64).hypot(-8.5);
    let theta0 = (-8.5f64).atan2(2.5) - 3.0 * std::f64::consts::PI;
    for &t in &[1.0, 4.5, 7.0, 11.0] {
        let s = smooth_step(t / 12.0)[0];
        let want = v(
            r * s * (theta0 + 3.0 * std::f64::consts::PI * s).cos(),
            r * s * (theta0 + 3.0 * std::f64::consts::PI * s).sin(),
            8.0 * s,
        );
        assert!((l.eval(t).p[0] - want).norm() < 1e-12);
    }
    // It really turns: the horizontal angle sweeps about 1.5 turns (unwrapped).
    let mut total = 0.0;
    let mut prev = f64::NAN;
    for i in 1..=1200 {
        let p = l.eval(i as f64 * 0.01).p[0];
        let a = p.y.atan2(p.x);
        if prev.is_finite() {
            let mut d = a - prev;
            while d > std::f64::consts::PI {
                d -= 2.0 * std::f64::consts::PI;
            }
            while d < -std::f64::consts::PI {
                d += 2.0 * std::f64::consts::PI;
            }
            total += d;
        }
        prev = a;
    }
    assert!(
        (total.abs() - 3.0 * std::f64::consts::PI).abs() < 0.05,
        "{total}"
    );
}

#[test]
fn spiral_derivatives_match_finite_differences() {
    let l = paper_spiral();
    for &t in &[0.3, 1.7, 3.3, 6.0, 8.9, 11.2, 11.95] {
        check_fd(&l, t, 1e-5, 1e-5);
    }
    // Shifted start and non-origin start point.
    let l2 = Leader::from_config(&cfg(
        Trajectory::Spiral {
            start: [1.0, 2.0, 3.0],
            end: [-4.0, 0.5, 1.0],
            turns: 2.25,
            duration: 7.0,
        },
        2.0,
    ))
    .unwrap();
    assert!((l2.eval(2.0).p[0] - v(1.0, 2.0, 3.0)).norm() < 1e-12);
    assert!((l2.eval(9.0).p[0] - v(-4.0, 0.5, 1.0)).norm() < 1e-9);
    for &t in &[2.5, 5.0, 8.7] {
        check_fd(&l2, t, 1e-5, 1e-5);
    }
}

fn waypoints_leader(hold: f64) -> Leader {
    Leader::from_config(&cfg(
        Trajectory::Waypoints {
            points: vec![
                [0.0, 0.0, 1.0],
                [10.0, 0.0, 1.0],
                [10.0, 0.5, 1.0],
                [10.0, 0.5, 1.0],
                [3.0, -4.0, 6.0],
            ],
            speed: 1.5,
            accel: 0.8,
            hold,
        },
        1.0,
    ))
    .unwrap()
}

#[test]
fn waypoints_visit_in_order_within_limits() {
    let l = waypoints_leader(2.0);
    let arr = l.arrivals();
    // The duplicate point is a zero-length leg: 3 moving segments.
    assert_eq!(arr.len(), 3);
    assert!((arr[0].1 - v(10.0, 0.0, 1.0)).norm() < 1e-12);
    assert!((arr[2].1 - v(3.0, -4.0, 6.0)).norm() < 1e-12);
    for (t, p) in &arr {
        let s = l.eval(*t);
        assert!((s.p[0] - p).norm() < 1e-9);
        assert!(s.is_at_rest(1e-9));
    }
    // Hold: at rest at the first waypoint for 2 s after arriving.
    let (ta, pa) = arr[0];
    for dt in [0.1, 1.0, 1.99] {
        let s = l.eval(ta + dt);
        assert_eq!(s.p[0], pa);
        assert!(s.is_at_rest(0.0));
    }
    assert!(l.eval(ta + 2.01).p[1].norm() > 0.0);
    // Limits, and each of them is tight on some segment (the timing is not just conservative).
    let (pv, pa_) = sampled_peaks(&l, 0.0, l.end_time(), 200_000);
    assert!(pv <= 1.5 * (1.0 + 1e-9), "{pv}");
    assert!(pa_ <= 0.8 * (1.0 + 1e-9), "{pa_}");
    assert!(pv > 1.5 * 0.999, "speed limit not reached: {pv}");
    assert!(pa_ > 0.8 * 0.999, "accel limit not reached: {pa_}");
    // Before the start: at the first point.
    assert_eq!(l.eval(0.0).p[0], v(0.0, 0.0, 1.0));
    assert_eq!(l.final_position(), v(3.0, -4.0, 6.0));
}

#[test]
fn waypoints_are_c4_across_joins() {
    for hold in [0.0, 1.5] {
        let l = waypoints_leader(hold);
        for (t, _) in l.arrivals() {
            // Across the arrival (and, with hold 0, the start of the next segment).
            // (Snap is continuous but kinks at a join, so the FD of jerk is only O(h) there.)
            for &dt in &[-0.01, 0.0, 0.01] {
                check_fd(&l, t + dt, 1e-5, 1e-3);
            }
        }
        // Continuity of snap itself right across the join.
        for (t, _) in l.arrivals() {
            let a = l.eval(t - 1e-7);
            let b = l.eval(t + 1e-7);
            for k in 0..5 {
                assert!((a.p[k] - b.p[k]).norm() < 1e-4, "k={k}");
            }
        }
    }
}

#[test]
fn goto_from_mid_spiral_is_c4_and_rests_at_target() {
    let l = paper_spiral();
    let t_now = 6.0;
    let s0 = l.eval(t_now);
    assert!(s0.p[1].norm() > 1.0, "spiral should be moving at 6 s");
    let target = v(-3.0, 4.0, 2.0);
    let (speed, accel) = (3.0, 2.5);
    let g = l.goto(t_now, target, speed, accel).unwrap();
    // Same full state at the join.
    let j = g.eval(t_now);
    for k in 0..5 {
        assert!(
            (j.p[k] - s0.p[k]).norm() < 1e-9 * (1.0 + s0.p[k].norm()),
            "k={k}"
        );
    }
    check_taylor(&s0, &g, t_now);
    for &dt in &[0.01, 0.5, 2.0] {
        check_fd(&g, t_now + dt, 1e-5, 1e-4);
    }
    let t_end = g.end_time();
    assert!(t_end > t_now);
    let e = g.eval(t_end);
    assert!((e.p[0] - target).norm() < 1e-9, "{:?}", e.p[0]);
    assert!(e.is_at_rest(1e-9));
    assert_eq!(g.eval(t_end + 10.0).p[0], target);
    // From the spiral at 6 s (8.9 m/s, 18 m/s², jerk 40, snap 96) no plan stays within the
    // (raised) limits; the least-violating one overshoots them by a few per cent.
    let v_lim = speed.max(s0.p[1].norm());
    let a_lim = accel.max(s0.p[2].norm());
    let (pv, pa) = sampled_peaks(&g, t_now, t_end, 20_000);
    let viol = (pv / v_lim).max(pa / a_lim);
    assert!(viol < 1.10, "{pv} vs {v_lim}, {pa} vs {a_lim}");
    assert_eq!(g.limits().speed, speed);
}

#[test]
fn goto_from_rest_is_the_smooth_step() {
    let l = Leader::stationary(v(1.0, 1.0, 1.0));
    let g = l.goto(0.0, v(5.0, 1.0, 1.0), 1.0, 1.0).unwrap();
    // Rest-to-rest degree-9 Hermite = smooth step along the line.
    let t_end = g.end_time();
    for &f in &[0.2, 0.5, 0.7] {
        let p = g.eval(f * t_end).p[0];
        let want = 1.0 + 4.0 * smooth_step(f)[0];
        assert!((p.x - want).abs() < 1e-9 && (p.y - 1.0).abs() < 1e-12);
    }
    // Timed by the grid search: no shorter than the closed-form rest-to-rest time, not much
    // longer (3 % grid).
    let t_rr = smooth_step_duration(
        4.0,
        Limits {
            speed: 1.0,
            accel: 1.0,
        },
    );
    assert!(
        t_end >= t_rr * 0.999 && t_end <= t_rr * 1.04,
        "{t_end} vs {t_rr}"
    );
    // Already there: stationary.
    let same = l.goto(3.0, v(1.0, 1.0, 1.0), 1.0, 1.0).unwrap();
    assert_eq!(same.eval(10.0), LeaderState::at_rest(v(1.0, 1.0, 1.0)));
}

#[test]
fn hold_at_stops_smoothly_nearby() {
    let l = paper_spiral();
    let t_now = 5.0;
    let s0 = l.eval(t_now);
    let h = l.hold_at(t_now).unwrap();
    check_taylor(&s0, &h, t_now);
    let t_end = h.end_time();
    assert!(t_end > t_now && t_end - t_now < 10.0, "{t_end}");
    let e = h.eval(t_end);
    assert!(e.is_at_rest(1e-9));
    // It stops ahead of where it was, not far: under speed × duration.
    let d = (e.p[0] - s0.p[0]).norm();
    assert!(d > 0.0 && d <= s0.p[1].norm() * (t_end - t_now), "{d}");
    assert!((e.p[0] - s0.p[0]).dot(&s0.p[1]) > 0.0);
    let lim = l.limits();
    let (pv, pa) = sampled_peaks(&h, t_now, t_end, 20_000);
    let viol = (pv / lim.speed.max(s0.p[1].norm())).max(pa / lim.accel.max(s0.p[2].norm()));
    assert!(viol < 1.2, "{pv} {pa}");
    // From a state within the limits the stop respects them.
    let w = waypoints_leader(0.0);
    let hw = w.hold_at(7.0).unwrap();
    let (pv, pa) = hw.peaks(7.0, hw.end_time(), 20_000);
    assert!(pv <= 1.5 * 1.001 && pa <= 0.8 * 1.001, "{pv} {pa}");
    assert!(hw.eval(hw.end_time()).is_at_rest(1e-9));
    check_fd(&h, t_now + 0.3, 1e-5, 1e-4);
    // Holding a leader that is at rest changes nothing.
    let still = Leader::stationary(v(0.0, 0.0, 2.0)).hold_at(1.0).unwrap();
    assert_eq!(still.eval(5.0), LeaderState::at_rest(v(0.0, 0.0, 2.0)));
}

#[test]
fn with_waypoints_from_motion() {
    let l = paper_spiral();
    let t_now = 3.0;
    let s0 = l.eval(t_now);
    let pts = [v(0.0, 0.0, 3.0), v(2.0, 2.0, 3.0), v(-1.0, 2.0, 1.0)];
    let w = l.with_waypoints(t_now, &pts, 1.0, 1.0, 0.5).unwrap();
    check_taylor(&s0, &w, t_now);
    // The first leg may be a brake then a step: the last three arrivals are the waypoints.
    let all = w.arrivals();
    assert!(all.len() == 3 || all.len() == 4, "{all:?}");
    let arr = &all[all.len() - 3..];
    for (k, (t, p)) in arr.iter().enumerate() {
        assert!((p - pts[k]).norm() < 1e-12);
        assert!((w.eval(*t).p[0] - pts[k]).norm() < 1e-9);
    }
    // Hold of 0.5 s between arrival and the next departure.
    assert!((w.eval(arr[0].0 + 0.49).p[0] - pts[0]).norm() < 1e-12);
    assert_eq!(w.final_position(), pts[2]);
}

#[test]
fn errors_are_values() {
    let e = Leader::from_config(&cfg(Trajectory::Hold, 0.0)).unwrap_err();
    assert!(matches!(e, LeaderError::NeedsPosition { .. }));
    assert!(e.to_string().contains("needs a position"));
    let h = Leader::from_config_at(&cfg(Trajectory::Hold, 0.0), v(1.0, 2.0, 0.0)).unwrap();
    assert_eq!(h.eval(3.0).p[0], v(1.0, 2.0, 0.0));
    let e = Leader::from_config(&cfg(
        Trajectory::Waypoints {
            points: vec![],
            speed: 1.0,
            accel: 1.0,
            hold: 0.0,
        },
        0.0,
    ))
    .unwrap_err();
    assert!(matches!(e, LeaderError::NoWaypoints { .. }));
    let e = Leader::from_config(&cfg(
        Trajectory::Spiral {
            start: [0.0; 3],
            end: [1.0, 1.0, 1.0],
            turns: 1.0,
            duration: 0.0,
        },
        0.0,
    ))
    .unwrap_err();
    assert!(matches!(e, LeaderError::NonPositive { .. }));
    let l = Leader::stationary(Vector3::zeros());
    assert!(l.goto(0.0, v(f64::NAN, 0.0, 0.0), 1.0, 1.0).is_err());
    assert!(l.goto(0.0, v(1.0, 0.0, 0.0), -1.0, 1.0).is_err());
    assert!(l.with_waypoints(0.0, &[], 1.0, 1.0, 0.0).is_err());
    assert!(l
        .with_waypoints(0.0, &[v(1.0, 0.0, 0.0)], 1.0, 1.0, -1.0)
        .is_err());
    // NaN time does not panic.
    let _ = paper_spiral().eval(f64::NAN);
}

#[test]
fn goto_from_moving_waypoint_states_respects_limits() {
    // Starts inside the limits (a waypoint leader mid-segment), targets ahead, behind, far and
    // just ahead of a moving leader: the limits hold, the join is C⁴, it rests at the target.
    let l = waypoints_leader(0.0);
    let (speed, accel) = (1.5, 0.8);
    let mut worst: f64 = 0.0;
    let mut two_piece = 0;
    for i in 0..20 {
        let t_now = 1.3 + i as f64 * 0.9;
        let s0 = l.eval(t_now);
        for target in [
            v(-3.0, 4.0, 2.0),
            v(12.0, 0.0, 1.0),
            s0.p[0] + s0.p[1] * 0.3,
            s0.p[0] - s0.p[1],
        ] {
            let g = l.goto(t_now, target, speed, accel).unwrap();
            check_taylor(&s0, &g, t_now);
            let t_end = g.end_time();
            let e = g.eval(t_end);
            assert!((e.p[0] - target).norm() < 1e-9 && e.is_at_rest(1e-9));
            let (pv, pa) = g.peaks(t_now, t_end, 4000);
            worst = worst.max(pv / speed).max(pa / accel);
            if g.arrivals().len() == 2 {
                two_piece += 1;
                // The brake-then-step plan is C⁴ at its inner join too.
                // Both sides of it are at rest at the same point.
                let (tj, pj) = g.arrivals()[0];
                for side in [tj - 1e-9, tj + 1e-9] {
                    let st = g.eval(side);
                    assert!(
                        (st.p[0] - pj).norm() < 1e-9 && st.is_at_rest(1e-5),
                        "{st:?}"
                    );
                }
            }
        }
    }
    assert!(worst <= 1.001, "limits exceeded by {worst}");
    assert!(worst > 0.99, "limits never reached: {worst}");
    assert!(two_piece > 0, "the brake-then-step plan was never needed");
}
