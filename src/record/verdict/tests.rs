//! Each verdict reason from a flight that earns it, and the pass of a healthy one.

use std::path::{Path, PathBuf};

use super::*;
use crate::sim::{run, RunOptions, SimError};

fn shipped(file: &str) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(file);
    std::fs::read_to_string(p).unwrap()
}

/// Fly config text `text` and judge it.
fn judge(text: &str) -> Verdict {
    let cfg = crate::config::from_str(text, Path::new("verdict-test.toml")).unwrap();
    let sc = Scenario::from_config(&cfg).unwrap();
    let safety = crate::service::settings::safety_of(&cfg).unwrap();
    let lim = Limits::new(&cfg, &sc, safety.safety_distance_m);
    match run(sc, RunOptions::default()) {
        Ok(rec) => of_samples(lim, &rec.samples),
        Err(SimError::Diverged { t, drone }) => {
            let mut acc = VerdictAcc::new(lim);
            acc.halt(t, drone);
            acc.finish()
        }
        Err(e) => panic!("{e}"),
    }
}

fn reason_of(v: &Verdict, c: Check) -> &Reason {
    v.reasons
        .iter()
        .find(|r| r.check == c)
        .unwrap_or_else(|| panic!("no {c:?} in {v:#?}"))
}

/// `text` with `[sim]`'s `t_end` replaced (the shipped flights are 20 s).
fn with_t_end(text: &str, t: f64) -> String {
    text.replace("t_end = 20.0", &format!("t_end = {t}"))
}

#[test]
fn a_healthy_safe_flight_passes() {
    let v = judge(&with_t_end(&shipped("swap8-safe.toml"), 10.0));
    assert_eq!(v.result, "pass", "{v:#?}");
    assert!(v.reasons.is_empty());
}

#[test]
fn the_paper_swap_fails_inside_its_cuboid() {
    let v = judge(&with_t_end(&shipped("swap8.toml"), 6.0));
    assert_eq!(v.result, "fail");
    let r = reason_of(&v, Check::Separation);
    // 0.33 m apart on a 6 m cuboid, the shrunk one 3 m: every |Δ| below 10 % of its edge.
    assert!(r.value < 0.1 && r.limit == 1.0, "{r:?}");
    assert!(r.who.contains("drone") && r.who.contains('–'), "{r:?}");
    assert!(
        r.message.contains("inside the collision cuboid at t = ")
            && r.message.contains("m = r less the tolerance"),
        "{}",
        r.message
    );
    assert!(r.first_t_s >= SEPARATION_FROM_S && r.first_t_s <= r.t_s);
}

#[test]
fn safety_distance_replaces_d_safe() {
    // The safe swap keeps about 5.9 m; a 7 m safety distance fails it.
    let text = format!(
        "{}\n[safety]\nsafety_distance_m = 7.0\n",
        with_t_end(&shipped("swap8-safe.toml"), 10.0)
    );
    let v = judge(&text);
    let r = reason_of(&v, Check::Separation);
    assert_eq!(r.limit, 7.0);
    assert!(r.value < 7.0 && r.value > 5.0, "{r:?}");
    assert!(
        r.message
            .ends_with("limit 7.000 m ([safety] safety_distance_m)"),
        "{}",
        r.message
    );
}

#[test]
fn a_pair_inside_d_safe_fails() {
    // Collision rows a thousandth as heavy as tracking: the swap goes through d_safe = 6 m.
    let text = with_t_end(&shipped("swap8-safe.toml"), 10.0)
        .replace("priority = 1e3 ", "priority = 1e-3 ");
    assert!(text.contains("priority = 1e-3"));
    let v = judge(&text);
    let r = reason_of(&v, Check::Separation);
    assert!((r.limit - 6.0 * (1.0 - SEPARATION_TOLERANCE)).abs() < 1e-12);
    assert!(r.value < r.limit, "{r:?}");
    assert!(
        r.message.contains("(d_safe less the tolerance)"),
        "{}",
        r.message
    );
}

#[test]
fn tilt_beyond_the_envelope_fails() {
    // A 3° tilt limit with rows a thousandth as heavy as tracking: the swap tilts further.
    let text = with_t_end(&shipped("swap8-safe.toml"), 10.0)
        .replace("tilt_max_deg = 45.0", "tilt_max_deg = 3.0")
        .replace("priority = 1e6 ", "priority = 1e-3 ");
    assert!(text.contains("priority = 1e-3 "));
    let v = judge(&text);
    let r = reason_of(&v, Check::Tilt);
    assert_eq!(r.limit, 3.0 + TILT_TOLERANCE_DEG);
    assert!(r.value > r.limit, "{r:?}");
    assert!(r.message.contains("(tilt_max + 5°)"), "{}", r.message);
}

#[test]
fn held_thrust_limit_fails() {
    // The spiral climbs at up to 1.9 m g; capped at 1.2 m g it rides the cap.
    let text =
        shipped("spiral10-safe.toml").replace("thrust_mg = [0.3, 2.0]", "thrust_mg = [0.3, 1.2]");
    assert!(text.contains("[0.3, 1.2]"));
    let v = judge(&text);
    let r = reason_of(&v, Check::ThrustSaturated);
    assert_eq!(r.limit, SATURATION_TIME_S);
    assert!(r.value > SATURATION_TIME_S && r.first_t_s < r.t_s, "{r:?}");
}

#[test]
fn a_five_second_step_diverges_beyond_the_thrust_limit() {
    let v = judge(&shipped("swap8.toml").replace("dt = 0.005", "dt = 5.0"));
    assert_eq!(v.result, "fail");
    let d = reason_of(&v, Check::Divergence);
    assert!(d.value > d.limit, "{d:?}");
    assert!(d.message.contains(" diverged at t = "), "{}", d.message);
    let f = reason_of(&v, Check::ThrustBeyondLimit);
    // max_thrust_n defaults to 2 m g = 98 N.
    assert!(
        (f.limit - 98.0 * 1.01).abs() < 1e-9 && f.value > 1e3,
        "{f:?}"
    );
}

#[test]
fn a_non_finite_state_fails_and_names_the_drone() {
    let mut acc = VerdictAcc::new(Limits::unjudged(vec!["a".into(), "b".into()]));
    acc.halt(2.5, 1);
    let v = acc.finish();
    assert_eq!(v.result, "fail");
    assert_eq!(
        v.reasons[0].message,
        "b: non-finite state at t = 2.500 s (flight stopped)"
    );
    assert!(v.reasons[0].check.is_divergence());
}

/// One drone and its leader at time `t`: the leader at `lead` (x, m), the drone `behind` m behind
/// it, both moving at `v` m/s along x.
fn trailing(t: f64, lead: f64, behind: f64, v: f64) -> Sample {
    Sample {
        t,
        pos: vec![[lead - behind, 0.0, 0.0]],
        vel: vec![[v, 0.0, 0.0]],
        tracking_error: vec![behind],
        leaders: vec![[lead, 0.0, 0.0]],
        ..Sample::default()
    }
}

/// The samples of a leader that starts with its drone on it, then flies at `v` m/s for 10 s
/// while the drone falls back to `behind` m by 5 s and stays there.
fn lagging_flight(v: f64, behind: f64) -> Vec<Sample> {
    (0..=100)
        .map(|k| {
            let t = k as f64 * 0.1;
            trailing(t, v * t, behind * (t / 5.0).min(1.0), v)
        })
        .collect()
}

#[test]
fn a_drone_held_back_behind_a_fast_leader_is_not_a_divergence() {
    // 28 m behind a 5 m/s leader: the bound is 10 m + 6 s × 5 m/s = 40 m.
    let v = of_samples(
        Limits::unjudged(vec!["d".into()]),
        &lagging_flight(5.0, 28.0),
    );
    assert_eq!(v.result, "pass", "{v:#?}");
    // 41 m behind the same leader by 5 s, when it has flown 25 m, is: the drone flew away
    // from where its leader went.
    let v = of_samples(
        Limits::unjudged(vec!["d".into()]),
        &lagging_flight(5.0, 41.0),
    );
    let d = reason_of(&v, Check::Divergence);
    assert!((d.limit - 40.0).abs() < 1e-6, "{d:?}");
    assert!(d.message.contains("top speed 5.00 m/s"), "{}", d.message);
}

#[test]
fn a_drone_held_back_for_long_is_not_a_divergence() {
    // A leader flies at 5 m/s for 16 s while its drone creeps at 1 m/s: 64 m behind at the end,
    // beyond 10 m + 6 s × 5 m/s = 40 m, but never farther than the leader flew since the drone
    // was last within 10 m of it (77.5 m by the end).
    let samples: Vec<Sample> = (0..=160)
        .map(|k| {
            let t = k as f64 * 0.1;
            trailing(t, 5.0 * t, 4.0 * t, 1.0)
        })
        .collect();
    let v = of_samples(Limits::unjudged(vec!["d".into()]), &samples);
    assert_eq!(v.result, "pass", "{v:#?}");
    // The same drone flying backwards at 1 m/s moves away from where its leader went.
    let samples: Vec<Sample> = (0..=160)
        .map(|k| {
            let t = k as f64 * 0.1;
            trailing(t, 5.0 * t, 6.0 * t, -1.0)
        })
        .collect();
    let v = of_samples(Limits::unjudged(vec!["d".into()]), &samples);
    let d = reason_of(&v, Check::Divergence);
    assert!(d.value > d.limit, "{d:?}");
    assert!(d.message.contains("its leader flew since"), "{}", d.message);
}

#[test]
fn a_drone_far_from_a_slow_leader_diverges() {
    // 14 m behind a 0.5 m/s leader: the bound is 10 m + 3 m.
    let v = of_samples(
        Limits::unjudged(vec!["d".into()]),
        &lagging_flight(0.5, 14.0),
    );
    let d = reason_of(&v, Check::Divergence);
    assert!((d.limit - 13.0).abs() < 1e-6 && d.value > d.limit, "{d:?}");
}
