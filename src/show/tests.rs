//! Tests of the show generator.

use std::path::Path;

use super::*;
use crate::config;
use crate::record::Scenario;

fn load(o: &ShowOptions) -> config::Config {
    let text = generate(o, Path::new("show.toml")).unwrap();
    config::from_str(&text, Path::new("show.toml")).unwrap()
}

fn total_squared_distance(o: &ShowOptions, slot: &[usize]) -> f64 {
    slot.iter()
        .enumerate()
        .map(|(i, &j)| {
            let (p, q) = (
                grid_point(i, o.n, o.spacing, o.height),
                grid_point(j, o.n, o.spacing, o.height + o.rise),
            );
            (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>()
        })
        .sum()
}

#[test]
fn the_generated_show_loads_and_flies_as_written() {
    let mut o = ShowOptions::new(100);
    let c = load(&o);
    assert_eq!((c.vehicles.len(), c.leaders.len()), (100, 100));
    assert_eq!(c.networks, [config::DEFAULT_NETWORK]);
    assert_eq!(c.dt, 0.005);
    // Every drone starts on its leader's first point and tracks a leader of its own.
    for v in &c.vehicles {
        let config::Trajectory::Waypoints { points, hold, .. } = &c.leaders[v.leader].trajectory
        else {
            panic!("{}: not a waypoint leader", v.name)
        };
        assert_eq!((points[0], *hold), (v.position, 0.0), "{}", v.name);
        assert_eq!(points.last().map(|p| p[2]), Some(20.0));
    }
    assert_eq!(c.vehicles[0].position, [-13.5, -13.5, 10.0]);
    let safe = crate::swarm::safe::SafeSettings::from_config(&c).unwrap();
    assert!(safe.is_some(), "the [collision] table turns safe mode on");
    Scenario::from_config(&c).unwrap();
    // t_end is the last arrival plus the settling time.
    let arrival = c
        .leaders
        .iter()
        .map(|l| Leader::from_config(l).unwrap().end_time())
        .fold(0.0, f64::max);
    assert!(
        (c.t_end - arrival - SETTLE_S).abs() < 0.011,
        "{} vs {arrival}",
        c.t_end
    );

    // SITL form with networks: 600 drones, 250 per network.
    o.n = 600;
    o.sitl = true;
    let c = load(&o);
    assert_eq!(c.networks, ["net0", "net1", "net2"]);
    let v = &c.vehicles[251];
    assert_eq!((v.network.as_str(), v.sysid), ("net1", 2));
    assert_eq!(
        v.endpoint.as_ref().unwrap().to_string(),
        "udpout:127.0.0.1:16002"
    );
    assert!(c.raw.mission.is_some() && c.raw.sitl.is_some() && c.raw.link.is_some());
}

#[test]
fn a_seed_gives_one_file() {
    let o = ShowOptions::new(50);
    let text = generate(&o, Path::new("a.toml")).unwrap();
    assert_eq!(text, generate(&o, Path::new("a.toml")).unwrap());
    let other = ShowOptions { seed: 1, ..o };
    assert_ne!(text, generate(&other, Path::new("a.toml")).unwrap());
}

#[test]
fn the_optimal_assignment_is_no_worse_than_any_random_one() {
    for n in [1, 2, 5, 9, 30] {
        let o = ShowOptions {
            assign: Assign::Optimal,
            ..ShowOptions::new(n)
        };
        let best = assignment(&o).unwrap();
        // On a grid rising in place, straight up is the unique optimum.
        assert_eq!(best, (0..n).collect::<Vec<_>>());
        let least = total_squared_distance(&o, &best);
        for seed in 0..20 {
            let r = ShowOptions {
                assign: Assign::Random,
                seed,
                ..o
            };
            assert!(least <= total_squared_distance(&o, &assignment(&r).unwrap()));
        }
    }
}

#[test]
fn bad_flags_are_named() {
    type Spoil = fn(&mut ShowOptions);
    let cases: [(&str, Spoil); 7] = [
        ("--n", |o| o.n = 0),
        ("--approach", |o| o.approach = Some(-1.0)),
        ("--approach", |o| o.approach = Some(10.0)),
        ("--spacing", |o| o.spacing = -1.0),
        ("--rise", |o| o.rise = 0.0),
        ("--per-network", |o| o.per_network = 256),
        ("--base-port", |o| {
            o.sitl = true;
            o.n = 20_000;
        }),
    ];
    for (flag, spoil) in cases {
        let mut o = ShowOptions::new(10);
        spoil(&mut o);
        let e = generate(&o, Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.starts_with(flag), "{flag}: {e}");
    }
}

/// The shipped show configs are what the generator writes with `--timing fastest` (every drone
/// at 3 m/s: the harder case; regenerate them with the command in their first lines).
#[test]
fn shipped_show_configs_are_up_to_date() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (file, sitl) in [
        ("configs/show100.toml", false),
        ("configs/show100-sitl.toml", true),
    ] {
        let o = ShowOptions {
            sitl,
            timing: Timing::Fastest,
            ..ShowOptions::DEFAULT
        };
        let want = generate(&o, Path::new(file)).unwrap();
        let got = std::fs::read_to_string(root.join(file)).unwrap();
        assert!(
            got == want,
            "{file} differs from `{}`",
            command_line(&o, Path::new(file))
        );
    }
}

/// Every path ends with a vertical leg of `approach` m into its slot from the start grid's side,
/// and before it the drone stays `approach` m short of the slot layer; descents mirror it.
#[test]
fn paths_approach_their_slot_vertically_from_the_start_side() {
    for rise in [10.0, -6.0] {
        let o = ShowOptions {
            rise,
            ..ShowOptions::new(49)
        };
        let slot = assignment(&o).unwrap();
        for (i, &s) in slot.iter().enumerate() {
            let p = path(&o, s, i);
            assert_eq!(p.len(), 3);
            let to = grid_point(s, o.n, o.spacing, o.height + rise);
            assert_eq!((p[2], [p[1][0], p[1][1]]), (to, [to[0], to[1]]));
            assert_eq!((to[2] - p[1][2]) * rise.signum(), o.approach_m());
            // The straight first leg never comes nearer the slot layer than its end point.
            assert!((to[2] - p[0][2]).abs() >= o.approach_m());
        }
    }
    let straight = ShowOptions {
        approach: Some(0.0),
        ..ShowOptions::new(4)
    };
    assert_eq!(path(&straight, 3, 0).len(), 2);
    // The default: 3 d_safe = 4.5 m on the default 10 m rise, 60 % of a short rise.
    assert_eq!(ShowOptions::new(4).approach_m(), 4.5);
    let short = ShowOptions {
        rise: -5.0,
        ..ShowOptions::new(4)
    };
    assert_eq!(short.approach_m(), 3.0);
}

#[test]
fn sync_timing_lands_every_drone_with_the_slowest_within_the_limits() {
    let sync = ShowOptions::new(64);
    assert_eq!(sync.timing, Timing::Sync, "the default");
    let fastest = ShowOptions {
        timing: Timing::Fastest,
        ..sync
    };
    let arrivals = |o: &ShowOptions| -> Vec<(f64, f64, f64)> {
        load(o)
            .leaders
            .iter()
            .map(|l| {
                let config::Trajectory::Waypoints { speed, accel, .. } = l.trajectory else {
                    panic!("{}: not a waypoint leader", l.name)
                };
                (Leader::from_config(l).unwrap().end_time(), speed, accel)
            })
            .collect()
    };
    let (f, s) = (arrivals(&fastest), arrivals(&sync));
    let last = f.iter().map(|a| a.0).fold(0.0, f64::max);
    let first = f.iter().map(|a| a.0).fold(f64::INFINITY, f64::min);
    assert!(first < 0.6 * last, "the fastest show's arrivals spread");
    for (k, (f, s)) in f.iter().zip(&s).enumerate() {
        assert!(
            (s.0 - last).abs() < 1e-9 * last,
            "leader {k}: {} vs {last}",
            s.0
        );
        assert!(
            s.1 <= fastest.speed && s.2 <= fastest.accel,
            "leader {k}: {s:?}"
        );
        // The same path stretched in time: speed × s, acceleration × s².
        let stretch = f.0 / last;
        assert!((s.1 - fastest.speed * stretch).abs() < 1e-12, "leader {k}");
        assert!(
            (s.2 - fastest.accel * stretch * stretch).abs() < 1e-12,
            "leader {k}"
        );
    }
    let text = generate(&sync, Path::new("s.toml")).unwrap();
    assert!(
        text.contains("--timing sync"),
        "the header's command line says so"
    );
}
