//! Safe mode: every row formula against finite differences along a simulated flight,
//! the activation rule, the sidestep's symmetry, priorities, and the safe flights.

use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use swarmctl::config;
use swarmctl::ggplc::Baumgarte;
use swarmctl::leader::Leader;
use swarmctl::model::quadrotor::{f_nc, rk4_step, xdot_eq20};
use swarmctl::model::{Input, Kinematics, Params, State};
use swarmctl::swarm::collision::{self, CollisionModel, CollisionSettings};
use swarmctl::swarm::envelope::{self, EnvKind};
use swarmctl::swarm::safe::SafeSettings;
use swarmctl::swarm::sidestep::{pair_shift, SidestepSettings};
use swarmctl::swarm::{LawSettings, SwarmLaw};
use swarmctl::{record, sim};

fn params() -> Params {
    Params {
        mass: 5.0,
        inertia: Vector3::new(0.5, 0.6, 1.0),
        g: 9.8,
    }
}

fn v3(rng: &mut impl Rng, s: f64) -> Vector3<f64> {
    Vector3::new(
        rng.gen_range(-s..s),
        rng.gen_range(-s..s),
        rng.gen_range(-s..s),
    )
}

fn random_state(rng: &mut impl Rng) -> State {
    State {
        p: v3(rng, 3.0),
        v: v3(rng, 2.0),
        q: UnitQuaternion::from_scaled_axis(v3(rng, 0.9)),
        w: v3(rng, 2.0),
        ft: rng.gen_range(30.0..80.0),
        ftd: rng.gen_range(-10.0..10.0),
    }
}

fn random_input(rng: &mut impl Rng) -> Input {
    Input {
        ftdd: rng.gen_range(-50.0..50.0),
        tau: v3(rng, 3.0),
    }
}

/// States at t − h and t + h of a flight under a held input (fine RK4 steps).
fn around(s: &State, u: &Input, par: &Params, h: f64) -> (State, State) {
    let go = |dt: f64| (0..20).fold(*s, |acc, _| rk4_step(&acc, u, par, dt / 20.0));
    (go(-h), go(h))
}

fn kin(s: &State, par: &Params) -> Kinematics {
    Kinematics::from_state(s, par, Vector3::zeros())
}

fn snap(k: &Kinematics, u: &Input, par: &Params) -> Vector3<f64> {
    xdot_eq20(k, u, par).fixed_rows::<3>(0).into_owned()
}

#[test]
fn separation_row_matches_finite_differences_of_squared_distance() {
    let par = params();
    let gains = Baumgarte::from_beta([97.409, 117.49, 55.057, 11.904]);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let h = 1e-4;
    for _ in 0..30 {
        let (si, sj) = (random_state(&mut rng), random_state(&mut rng));
        let (ui, uj) = (random_input(&mut rng), random_input(&mut rng));
        let (im, ip) = around(&si, &ui, &par, h);
        let (jm, jp) = around(&sj, &uj, &par, h);
        let g = |a: &State, b: &State| {
            collision::separation_derivatives(&collision::relative(&kin(a, &par), &kin(b, &par)))
        };
        let (g0, gm, gp) = (g(&si, &sj), g(&im, &jm), g(&ip, &jp));
        // Each derivative is the time derivative of the one before along the flight.
        for k in 0..3 {
            let fd = (gp[k] - gm[k]) / (2.0 * h);
            assert!(
                (fd - g0[k + 1]).abs() < 1e-5 * (1.0 + g0[k + 1].abs()),
                "g^({}) {fd} vs {}",
                k + 1,
                g0[k + 1]
            );
        }
        let (ki, kj) = (kin(&si, &par), kin(&sj, &par));
        let d = collision::relative(&ki, &kj);
        let ds = snap(&ki, &ui, &par) - snap(&kj, &uj, &par);
        let g4 = collision::separation_fourth(&d, &ds);
        let fd4 = (gp[3] - gm[3]) / (2.0 * h);
        assert!(
            (fd4 - g4).abs() < 1e-4 * (1.0 + g4.abs()),
            "g⁗ {fd4} vs {g4}"
        );
        // The row: n·Δs − b = (g⁗ − b̂_g) / (2|Δp|).
        let d_safe = 1.5;
        let r = collision::separation_row(&d, d_safe, &gains).unwrap();
        let lhs = r.n.dot(&ds) - r.b;
        let rhs = (fd4 - gains.stabilized(g0, d_safe * d_safe)) / (2.0 * d[0].norm());
        assert!(
            (lhs - rhs).abs() < 1e-4 * (1.0 + rhs.abs()),
            "{lhs} vs {rhs}"
        );
    }
}

#[test]
fn envelope_rows_match_finite_differences() {
    let par = params();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let h = 1e-3;
    let (fmin, fmax) = (20.0, 90.0);
    let (k0, k1, kw, tmax, wmax) = (100.0, 20.0, 20.0, 0.7, 6.0);
    for _ in 0..30 {
        let s0 = random_state(&mut rng);
        let u = random_input(&mut rng);
        let (sm, sp) = around(&s0, &u, &par, h);
        let k = kin(&s0, &par);
        let (f_ut, _) = f_nc(&k, &par);
        let s = snap(&k, &u, &par);
        let d1 = |f: &dyn Fn(&State) -> f64| (f(&sp) - f(&sm)) / (2.0 * h);
        let d2 = |f: &dyn Fn(&State) -> f64| (f(&sp) - 2.0 * f(&s0) + f(&sm)) / (h * h);
        let check = |name: &str, got: f64, want: f64| {
            assert!(
                (got - want).abs() < 1e-3 * (1.0 + want.abs()),
                "{name}: row {got} vs finite differences {want}"
            );
        };
        // Thrust (second order).
        let [up, lo] = envelope::thrust_rows(&k, &par, &f_ut, [fmin, fmax], [k0, k1]);
        let hu = |x: &State| fmax - x.ft;
        let hl = |x: &State| x.ft - fmin;
        check(
            "thrust max",
            up.a.dot(&s) - up.b,
            d2(&hu) + k1 * d1(&hu) + k0 * hu(&s0),
        );
        check(
            "thrust min",
            lo.a.dot(&s) - lo.b,
            d2(&hl) + k1 * d1(&hl) + k0 * hl(&s0),
        );
        // Tilt (second order on c = z_B·e3).
        let t = envelope::tilt_row(&k, &par, &f_ut, tmax, [k0, k1]);
        let c = |x: &State| (x.q * Vector3::z()).z - tmax.cos();
        check(
            "tilt",
            t.a.dot(&s) - t.b,
            d2(&c) + k1 * d1(&c) + k0 * c(&s0),
        );
        let (cc, c1) = envelope::tilt_cosine(&k);
        assert!((cc - tmax.cos() - c(&s0)).abs() < 1e-12);
        check("tilt c'", c1, d1(&c));
        // Rates (first order).
        for r in envelope::rate_rows(&k, &par, &f_ut, wmax, kw) {
            let hr: Box<dyn Fn(&State) -> f64> = match r.kind {
                EnvKind::RollMax => Box::new(|x: &State| wmax - x.w.x),
                EnvKind::RollMin => Box::new(|x: &State| x.w.x + wmax),
                EnvKind::PitchMax => Box::new(|x: &State| wmax - x.w.y),
                EnvKind::PitchMin => Box::new(|x: &State| x.w.y + wmax),
                other => panic!("unexpected {other:?}"),
            };
            check(
                &format!("{:?}", r.kind),
                r.a.dot(&s) - r.b,
                d1(&*hr) + kw * hr(&s0),
            );
        }
    }
}

#[test]
fn sidestep_is_equal_opposite_and_breaks_vertical_ties() {
    let s = SidestepSettings {
        rho: 3.0,
        side: 1.0,
        tie: Vector3::x(),
        reach: 18.0,
        d_safe: 6.0,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut nonzero = 0;
    for _ in 0..500 {
        let (pi, pj) = (v3(&mut rng, 8.0), v3(&mut rng, 8.0));
        // Goals beyond each other half the time.
        let (gi, gj) = if rng.gen_bool(0.5) {
            (pj + (pj - pi) * 0.8, pi + (pi - pj) * 0.8)
        } else {
            (v3(&mut rng, 10.0), v3(&mut rng, 10.0))
        };
        let a = pair_shift(&s, &pi, &pj, &gi, &gj);
        let b = pair_shift(&s, &pj, &pi, &gj, &gi);
        assert!((a + b).norm() < 1e-12, "{a} vs {b}");
        assert!(a.norm() <= s.rho + 1e-12);
        if a.norm() > 0.0 {
            nonzero += 1;
            // Perpendicular to the line of centres for non-vertical pairs.
            let n = (pi - pj).normalize();
            if n.z.abs() < 0.8 {
                assert!(a.dot(&n).abs() < 1e-9 * a.norm());
            }
        }
    }
    assert!(nonzero > 100, "the sidestep acted in {nonzero} cases only");
    // Vertical head-on pair: upper drone moves east, lower west.
    let (pi, pj) = (Vector3::new(0.0, 0.0, 3.0), Vector3::new(0.0, 0.0, -3.0));
    let a = pair_shift(
        &s,
        &pi,
        &pj,
        &Vector3::new(0.0, 0.0, -9.0),
        &Vector3::new(0.0, 0.0, 9.0),
    );
    assert!(a.x > 1.0 && a.y.abs() < 1e-12 && a.z.abs() < 1e-12, "{a}");
}

fn sphere_law(priority: f64, d_safe: f64) -> SwarmLaw {
    let law = LawSettings {
        alpha: 5e-4,
        tracking: Baumgarte::from_beta([97.409, 125.02, 59.851, 12.667]),
        collision: Baumgarte::from_beta([1558.5, 982.3, 233.73, 24.882]),
        r: Vector3::repeat(d_safe),
        yaw_damping: None,
    };
    SwarmLaw::new(law).with_safe(Some(SafeSettings {
        collision: CollisionSettings {
            model: CollisionModel::Sphere,
            d_safe,
            d_act: 1.5 * d_safe,
            braking_time: Some(1.0),
            priority,
            gains: Baumgarte::from_beta([1558.5, 982.3, 233.73, 24.882]),
            max_snap: collision::DEFAULT_MAX_SNAP,
            contact_hysteresis: collision::DEFAULT_CONTACT_HYSTERESIS,
            release_pulling: true,
            max_solves: swarmctl::swarm::collision::DEFAULT_MAX_SOLVES,
            sidestep: None,
        },
        envelope: None,
    }))
}

/// Four drones squeezed together, each tracking a point on the far side.
fn squeezed(par: &Params) -> (Vec<Kinematics>, Vec<swarmctl::leader::LeaderState>) {
    let pos = [
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(1.2, 0.1, 0.0),
        Vector3::new(0.2, 1.3, 0.3),
        Vector3::new(-1.1, 0.4, -0.5),
    ];
    let k: Vec<Kinematics> = pos
        .iter()
        .map(|p| kin(&State::hover(*p, par), par))
        .collect();
    let t: Vec<_> = pos
        .iter()
        .map(|p| Leader::stationary(-p * 3.0).eval(0.0))
        .collect();
    (k, t)
}

#[test]
fn activation_on_hand_made_pairs() {
    let par = params();
    let mut law = sphere_law(1e3, 2.0);
    let pars = vec![par; 2];
    let at = |p: Vector3<f64>, v: Vector3<f64>| {
        let mut k = kin(&State::hover(p, &par), &par);
        k.v = v;
        k
    };
    let stay = |p: Vector3<f64>| Leader::stationary(p).eval(0.0);
    let z = Vector3::zeros();
    // Too close, at rest, holding position: the row is on.
    let d = [at(z, z), at(Vector3::new(1.0, 0.0, 0.0), z)];
    law.step(&d, &pars, &[stay(d[0].p), stay(d[1].p)], &[])
        .unwrap();
    assert_eq!(law.stats().collision_rows, 1);
    // Inside d_act but beyond d_safe at rest, tracking holds them: off (never pulls together).
    let d = [at(z, z), at(Vector3::new(2.5, 0.0, 0.0), z)];
    let mut law = sphere_law(1e3, 2.0);
    law.step(&d, &pars, &[stay(d[0].p), stay(d[1].p)], &[])
        .unwrap();
    assert_eq!(law.stats().collision_rows, 0);
    // Same distance, tracking pulls them past each other gently (swap 2.5 m): the stabilized
    // row still admits that snap, so it stays off...
    let mut law = sphere_law(1e3, 2.0);
    law.step(&d, &pars, &[stay(d[1].p), stay(d[0].p)], &[])
        .unwrap();
    assert_eq!(law.stats().collision_rows, 0);
    // ... but hard (goals 10 m beyond each other): on.
    let mut law = sphere_law(1e3, 2.0);
    let far = [
        stay(Vector3::new(10.0, 0.0, 0.0)),
        stay(Vector3::new(-7.5, 0.0, 0.0)),
    ];
    law.step(&d, &pars, &far, &[]).unwrap();
    assert_eq!(law.stats().collision_rows, 1);
    // It stays on next tick only while its multiplier pushed apart.
    let pushed = law.lambda()[law.stats().tracking_rows] < 0.0;
    assert!(pushed, "an on separation row pushes the pair apart");
    // Beyond d_act but closing at 4 m/s: a braking-time candidate, and on.
    let d = [
        at(z, Vector3::new(2.0, 0.0, 0.0)),
        at(Vector3::new(4.0, 0.0, 0.0), Vector3::new(-2.0, 0.0, 0.0)),
    ];
    let mut law = sphere_law(1e3, 2.0);
    law.step(&d, &pars, &[stay(d[0].p), stay(d[1].p)], &[])
        .unwrap();
    assert_eq!(law.stats().collision_rows, 1);
    // Same place, separating at 4 m/s: off.
    let d = [
        at(z, Vector3::new(-2.0, 0.0, 0.0)),
        at(Vector3::new(4.0, 0.0, 0.0), Vector3::new(2.0, 0.0, 0.0)),
    ];
    let mut law = sphere_law(1e3, 2.0);
    law.step(&d, &pars, &[stay(d[0].p), stay(d[1].p)], &[])
        .unwrap();
    assert_eq!(law.stats().collision_rows, 0);
}

#[test]
fn separation_rows_are_met_exactly_as_collision_alpha_goes_to_zero() {
    let par = params();
    let (k, t) = squeezed(&par);
    let pars = vec![par; k.len()];
    let residual = |priority: f64| {
        let mut law = sphere_law(priority, 2.0);
        law.step(&k, &pars, &t, &[]).unwrap();
        let st = law.stats();
        assert!(st.collision_rows >= 4, "rows on: {}", st.collision_rows);
        let x = law.xdot();
        law.rows()[st.tracking_rows..]
            .iter()
            .map(|r| {
                let ax: f64 = (0..r.len as usize)
                    .map(|e| r.val[e] * x[r.col[e] as usize])
                    .sum();
                (ax - r.b_hat).abs() / r.b_hat.abs().max(1.0)
            })
            .fold(0.0, f64::max)
    };
    let (r1, r3, r9) = (residual(1.0), residual(1e3), residual(1e9));
    println!("relative residuals: priority 1: {r1:.2e}, 1e3: {r3:.2e}, 1e9: {r9:.2e}");
    assert!(
        r1 > 1e-2,
        "equal α must trade separation for tracking ({r1})"
    );
    assert!(r3 < r1 && r9 < r3);
    assert!(r9 < 1e-6, "α_c → 0 must meet the rows: {r9}");
}

fn load(file: &str) -> config::Config {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(file);
    config::load(&path).expect("shipped config is valid")
}

/// `swarmctl sweep <file> --seeds <seeds> --offset <offset>` on a shipped config: its table is
/// printed, its summary returned.
fn sweep(file: &str, seeds: usize, offset: f64) -> sim::sweep::SweepSummary {
    let report = sim::sweep::sweep(
        &load(file),
        sim::sweep::SweepOptions {
            seeds,
            offset,
            safety_distance_m: None,
        },
    );
    print!("{}", sim::sweep::table(&report.summary));
    report.summary
}

#[test]
fn swap8_safe_nominal_flight() {
    let cfg = load("swap8-safe.toml");
    let sc = record::Scenario::from_config(&cfg).unwrap();
    assert!(sc.safe.is_some());
    let leader_of = sc.leader_of.clone();
    let rec = sim::run(sc, sim::RunOptions::default()).unwrap();
    let s = rec.summary(&leader_of);
    println!("{}", record::output::human(&s));
    assert!(
        s.min_pair_distance_m.unwrap() >= 1.0,
        "closest {:?}",
        s.min_pair_distance_m
    );
    for (i, e) in s.final_tracking_error_m.iter().enumerate() {
        assert!(*e < 0.05, "drone {i} is {e} m from its goal at 20 s");
    }
    assert!(s.max_tilt_deg <= 51.0, "tilt {}", s.max_tilt_deg);
    assert!(
        s.min_thrust_mg >= 0.3 - 1e-3 && s.max_thrust_mg <= 2.0 + 1e-3,
        "thrust [{}, {}] m g",
        s.min_thrust_mg,
        s.max_thrust_mg
    );
    let (settle, ok) = sim::sweep::settle_time(&rec, &leader_of);
    assert!(ok && settle.unwrap() <= 20.0);
}

#[test]
fn swap8_safe_with_offsets_never_deadlocks() {
    let s = &sweep("swap8-safe.toml", 8, 0.3);
    assert_eq!(s.diverged, 0);
    assert_eq!(s.deadlocks, 0);
    assert!(s.closest_m.as_ref().unwrap().min >= 1.0);
    // Thrust stays inside [0.3, 2.0] m g in every run.
    assert!(s.min_thrust_mg.as_ref().unwrap().min >= 0.3 - 1e-2);
    assert!(s.max_thrust_mg.as_ref().unwrap().max <= 2.0 + 1e-2);
}

#[test]
fn spiral10_safe_over_seeds() {
    // 20 re-drawn start sets: none may diverge, deadlock or come closer than 1 m.
    let s = &sweep("spiral10-safe.toml", 20, 0.0);
    assert_eq!(s.diverged, 0);
    assert_eq!(s.deadlocks, 0, "every drone at rest in its formation place");
    assert!(s.closest_after_1s_m.as_ref().unwrap().min >= 1.0);
    assert!(
        s.chatter_runs <= 1,
        "{} seeds still switch rows",
        s.chatter_runs
    );
    assert!(
        s.max_tilt_deg.as_ref().unwrap().max <= 51.0,
        "tilt {:?}",
        s.max_tilt_deg
    );
}

/// Regression: random starts 0.39 m apart (d_safe = 2 m) made the exact row ask for 7700 m/s⁴;
/// seeds 34 and 78 of the spiral diverged within 0.14 s. `b` is now capped at `max_snap`.
#[test]
fn near_coincident_starts_do_not_diverge() {
    let cfg = load("spiral10-safe.toml");
    for seed in [34, 78] {
        let r = sim::sweep::run_one(&cfg, seed, 0.0, None);
        println!("{r:?}");
        assert!(r.error.is_none(), "seed {seed}: {:?}", r.error);
        assert!(r.settled, "seed {seed}");
        assert!(r.closest_after_1s_m.unwrap() >= 1.0, "seed {seed}");
        assert!(
            r.max_tilt_deg <= 51.0,
            "seed {seed}: tilt {}",
            r.max_tilt_deg
        );
    }
    // The row itself: at rest 0.39 m apart the exact b exceeds the cap, the law's row holds it;
    // coincident centres get the deterministic direction e3.
    let gains = Baumgarte::from_beta([1558.5, 982.3, 233.73, 24.882]);
    let z = Vector3::zeros();
    let d = [Vector3::new(0.39, 0.0, 0.0), z, z, z];
    let exact = collision::separation_row(&d, 2.0, &gains).unwrap();
    let cap = collision::DEFAULT_MAX_SNAP;
    assert!(exact.b > 10.0 * cap, "{}", exact.b);
    let lim = collision::limited_row(&d, 2.0, &gains, cap);
    assert_eq!((lim.n, lim.b), (exact.n, cap));
    let far = [Vector3::new(2.5, 0.0, 0.0), z, z, z];
    assert_eq!(
        collision::limited_row(&far, 2.0, &gains, cap),
        collision::separation_row(&far, 2.0, &gains).unwrap()
    );
    let same = collision::limited_row(&[z, z, z, z], 2.0, &gains, cap);
    assert_eq!((same.n, same.b), (Vector3::z(), cap));
}

/// Regression: in the swap crowd the tracking-only predictor missed a pair that the other rows
/// pushed together (seed 83: 0.6 m apart, then diverged at 6.4 s), and switched on rows that
/// then pulled pairs together as soft equalities (seed 41: a drone flipped to 72° at
/// 17000 m/s⁴). Separation rows now also test the last command, and rows that pulled are kept
/// from the s⁰ test.
#[test]
fn swap_crowd_seeds_hold_separation_and_tilt() {
    let cfg = load("swap8-safe.toml");
    for seed in [41, 83] {
        let r = sim::sweep::run_one(&cfg, seed, 0.3, None);
        println!("{r:?}");
        assert!(r.error.is_none(), "seed {seed}: {:?}", r.error);
        assert!(r.settled, "seed {seed}");
        assert!(
            r.closest_m.unwrap() >= 3.0,
            "seed {seed}: {:?}",
            r.closest_m
        );
        assert!(
            r.max_tilt_deg <= 51.0,
            "seed {seed}: tilt {}",
            r.max_tilt_deg
        );
        assert_eq!(r.chatter, 0, "seed {seed}");
    }
}

/// Regression: the last command as a predictor for a row that was already on latched pulling
/// rows on (their own soft-equality solution violates them as soon as `b` grows): the swap ring
/// ended 0.9 m short of its goals with 7 rows pulling, in every seed. The last command is now a
/// predictor only for rows that were off.
#[test]
fn pulling_rows_do_not_latch_at_the_goals() {
    let cfg = load("swap8-safe.toml");
    let sc = sim::sweep::scenario_for_seed(&cfg, 0, 0.3).unwrap();
    let leader_of = sc.leader_of.clone();
    let rec = sim::run(sc, sim::RunOptions::default()).unwrap();
    let s = rec.summary(&leader_of);
    for (i, e) in s.final_tracking_error_m.iter().enumerate() {
        assert!(*e < 0.05, "drone {i} is {e} m from its goal at 20 s");
    }
    assert_eq!(s.active_set_changes_last_5s, 0);
}

#[test]
fn paper_configs_stay_in_paper_mode_and_safe_sections_are_validated() {
    let cfg = load("swap8.toml");
    assert!(record::Scenario::from_config(&cfg).unwrap().safe.is_none());
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/swap8-safe.toml"),
    )
    .unwrap();
    let bad = |from: &str, to: &str, expect: &str| {
        let text = base.replace(from, to);
        assert_ne!(text, base);
        let cfg = config::from_str(&text, Path::new("bad.toml")).unwrap();
        let e = record::Scenario::from_config(&cfg).unwrap_err().to_string();
        assert!(e.contains("bad.toml") && e.contains(expect), "{e}");
    };
    bad("d_act = 9.0", "d_act = 5.0", "collision.d_act");
    bad(
        "tilt_max_deg = 45.0",
        "tilt_max_deg = 95.0",
        "envelope.tilt_max_deg",
    );
    bad(
        "thrust_mg = [0.3, 2.0]",
        "thrust_mg = [0.3, 2.5]",
        "envelope.thrust_mg",
    );
    bad("priority = 1e6", "prority = 1e6", "prority");
    bad("side = \"right\"", "side = \"up\"", "collision");
}

/// The Table I crush (80 drones from a 7 m cube onto one leader, d_safe = 0.4 m) over the 20
/// seeds of `swarmctl sweep configs/table1-safe.toml`. With strictly one solve per tick
/// (`release_pulling = false`) 3 of these 20 seeds diverged (seed 3 at t = 12.685 s: a separation
/// row that pulled was switched back on every other tick while its neighbours and the envelope
/// rows switched too, multipliers reached 1e10 and the snap of one drone went 5e2 → 3.5e5 m/s⁴
/// in 15 ms) and 7 still switched rows in the last 5 s. The release of pulling rows with one more
/// solve (`safe` step 7) is what holds it.
#[test]
fn table1_safe_crush_does_not_diverge() {
    let s = &sweep("table1-safe.toml", 20, 0.0);
    assert_eq!(s.diverged, 0);
    assert_eq!(s.chatter_runs, 0, "the active set comes to rest");
    // Measured 0.376 m (0.372 m over 100 seeds) against d_safe = 0.4 m.
    let closest = s.closest_after_1s_m.as_ref().unwrap().min;
    assert!(closest >= 0.9 * 0.4, "closest after 1 s {closest} m");
    let tilt = s.max_tilt_deg.as_ref().unwrap().max;
    assert!(tilt <= 51.0, "tilt {tilt}°");
}

/// The release happens where it should and is a setting: in the crush (seed 3) some ticks drop
/// pulling rows and solve again; with `release_pulling = false` no tick does, and the commands
/// differ. The iteration also switches on the envelope rows a solve violates: with it no tick
/// ends with one violated, without it some do.
#[test]
fn release_of_pulling_rows_is_a_second_solve_and_a_setting() {
    let on = load("table1-safe.toml");
    let text = std::fs::read_to_string(&on.file).unwrap();
    let text_off = text.replace("release_pulling = true", "release_pulling = false");
    assert_ne!(text, text_off);
    let off = config::from_str(&text_off, Path::new("off.toml")).unwrap();
    let fly = |cfg: &config::Config| {
        let sc = swarmctl::bench::scenario(cfg, 80, 3, Some(6.0)).expect("scenario");
        let mut sim = sim::Simulation::new(sc);
        let (mut ticks, mut released, mut snap_sum) = (0usize, 0usize, 0.0f64);
        let mut env_violated = 0usize;
        while sim.t < 6.0 - 1e-9 {
            let stats = sim.control().expect("control");
            ticks += (stats.released_rows > 0) as usize;
            env_violated += (stats.violated_envelope_rows > 0) as usize;
            released += stats.released_rows;
            let x = sim.law.xdot();
            for i in 0..x.len() / 4 {
                snap_sum += Vector3::new(x[4 * i], x[4 * i + 1], x[4 * i + 2]).norm();
            }
            sim.integrate().expect("integrate");
        }
        (ticks, released, snap_sum, env_violated)
    };
    let (ticks_on, released_on, snap_on, env_on) = fly(&on);
    let (ticks_off, released_off, snap_off, env_off) = fly(&off);
    println!(
        "release on: {ticks_on} ticks, {released_on} rows, sum |snap| {snap_on:.1}, \
         {env_on} ticks end with an envelope row violated"
    );
    println!(
        "release off: {ticks_off} ticks, {released_off} rows, sum |snap| {snap_off:.1}, \
         {env_off} ticks end with an envelope row violated"
    );
    assert_eq!(env_on, 0);
    assert!(env_off > 0);
    assert!(ticks_on > 0 && released_on >= ticks_on);
    assert_eq!((ticks_off, released_off), (0, 0));
    assert_ne!(snap_on, snap_off);
}
