//! Pre-flight checks of the start points, at load: a flight whose vehicles start too close
//! together is refused before anything flies.
//!
//! Two listed vehicles (`[[vehicle]]`) may not start closer than the flight's separation limit,
//! the same rule the verdict of `swarmctl sim`/`sweep` judges a flight by after its first second:
//! `[safety] safety_distance_m` when set; else, with sphere rows (`[collision]`, model `sphere`),
//! `d_safe · (1 − SEPARATION_TOLERANCE)`; else (the paper's cuboid rows) no pair inside the
//! cuboid of edges `r · (1 − SEPARATION_TOLERANCE)` in all three axes.
//!
//! Starts drawn by `[swarm] random_cube` are not checked: the cube is the paper's Table I set-up,
//! whose uniform draws put pairs arbitrarily close by design (the law caps the rows such a pair
//! asks for), and `swarmctl sweep` re-draws them per seed.

use crate::{ConfigError, Ctx, RawConfig, VehicleConfig};

/// Fraction of `d_safe` (sphere rows) or of `r` (cuboid rows) a pair may come inside before the
/// flight counts as unsafe; shared with the verdict of `swarmctl sim` and `sweep`.
pub const SEPARATION_TOLERANCE: f64 = 0.5;

/// The separation a flight must keep (module docs).
#[derive(Debug, Clone, PartialEq)]
pub enum SeparationRule {
    /// No pair closer than `limit_m`; `source` says where the number comes from.
    Distance { limit_m: f64, source: String },
    /// No pair inside this cuboid (edges, m) in all three axes.
    Cuboid { edges: [f64; 3] },
}

fn number(v: Option<&toml::Value>) -> Option<f64> {
    v.and_then(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
}

/// The separation rule of a config from its raw sections (`r` = `[control] r`), before the
/// sections themselves are validated (a bad `d_safe` is reported by `[collision]`'s own checks).
pub fn separation_rule(raw: &RawConfig, r: [f64; 3]) -> SeparationRule {
    let shrink = 1.0 - SEPARATION_TOLERANCE;
    let safety = number(raw.safety.as_ref().and_then(|s| s.get("safety_distance_m")));
    if let Some(d) = safety {
        return SeparationRule::Distance {
            limit_m: d,
            source: "[safety] safety_distance_m".into(),
        };
    }
    let sphere = raw.collision.as_ref().is_some_and(|c| {
        c.get("model")
            .and_then(|m| m.as_str())
            .is_none_or(|m| m == "sphere")
    });
    if sphere {
        let r_min = r.iter().copied().fold(f64::INFINITY, f64::min);
        let d = number(raw.collision.as_ref().and_then(|c| c.get("d_safe"))).unwrap_or(r_min);
        return SeparationRule::Distance {
            limit_m: d * shrink,
            source: format!(
                "[collision] d_safe = {d} m less the {:.0} % tolerance",
                100.0 * SEPARATION_TOLERANCE
            ),
        };
    }
    SeparationRule::Cuboid {
        edges: r.map(|x| x * shrink),
    }
}

/// Whether two start points break `rule`.
fn too_close(rule: &SeparationRule, a: [f64; 3], b: [f64; 3]) -> bool {
    match rule {
        SeparationRule::Distance { limit_m, .. } => dist(a, b) < *limit_m,
        SeparationRule::Cuboid { edges } => (0..3).all(|k| (a[k] - b[k]).abs() < edges[k]),
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The reach along x within which a pair can break `rule`.
fn reach_x(rule: &SeparationRule) -> f64 {
    match rule {
        SeparationRule::Distance { limit_m, .. } => *limit_m,
        SeparationRule::Cuboid { edges } => edges[0],
    }
}

/// The closest pair `(i, j)` of listed start points that breaks `rule` (by distance, then
/// `(i, j)` order), found by a sweep along x: O(N log N) for spread-out starts.
fn closest_offender(rule: &SeparationRule, v: &[VehicleConfig]) -> Option<(usize, usize)> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].position[0].total_cmp(&v[b].position[0]));
    let reach = reach_x(rule);
    let mut best: Option<(f64, usize, usize)> = None;
    for (k, &a) in order.iter().enumerate() {
        for &b in &order[k + 1..] {
            if v[b].position[0] - v[a].position[0] >= reach {
                break;
            }
            if !too_close(rule, v[a].position, v[b].position) {
                continue;
            }
            let (i, j) = (a.min(b), a.max(b));
            let d = dist(v[i].position, v[j].position);
            if best.is_none_or(|(bd, bi, bj)| (d, i, j) < (bd, bi, bj)) {
                best = Some((d, i, j));
            }
        }
    }
    best.map(|(_, i, j)| (i, j))
}

/// Refuse listed start points that break the separation rule (module docs); the error names both
/// vehicles and their distance.
pub(crate) fn check_starts(
    cx: &Ctx,
    raw: &RawConfig,
    r: [f64; 3],
    vehicles: &[VehicleConfig],
) -> Result<(), ConfigError> {
    if raw.swarm.is_some() {
        return Ok(());
    }
    let rule = separation_rule(raw, r);
    let Some((i, j)) = closest_offender(&rule, vehicles) else {
        return Ok(());
    };
    let (a, b) = (&vehicles[i], &vehicles[j]);
    let d = dist(a.position, b.position);
    let limit = match &rule {
        SeparationRule::Distance { limit_m, source } => {
            format!("closer than {limit_m} m ({source})")
        }
        SeparationRule::Cuboid { edges } => format!(
            "inside the cuboid of edges {edges:?} m ([control] r less the {:.0} % tolerance)",
            100.0 * SEPARATION_TOLERANCE
        ),
    };
    Err(cx.err(
        format!("vehicle[{j}] ({}).position", b.name),
        format!("starts {d:.3} m from vehicle[{i}] ({}), {limit}", a.name),
    ))
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use crate::{from_str, load};

    const LEADER: &str =
        "[[leader]]\nname = \"l\"\ntrajectory = { kind = \"stationary\", position = [0, 0, 1] }\n";

    fn two_at(a: [f64; 3], b: [f64; 3], extra: &str) -> String {
        format!(
            "{LEADER}{extra}\n[[vehicle]]\nname = \"a\"\nposition = {a:?}\n\
             [[vehicle]]\nname = \"b\"\nposition = {b:?}\n"
        )
    }

    fn err(text: &str) -> String {
        from_str(text, Path::new("pre.toml"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn starts_inside_d_safe_are_refused_naming_both_vehicles() {
        let t = two_at(
            [0.0, 0.0, 1.0],
            [0.1, 0.0, 1.0],
            "[collision]\nmodel = \"sphere\"\nd_safe = 2.0\n",
        );
        assert_eq!(
            err(&t),
            "pre.toml: field `vehicle[1] (b).position`: starts 0.100 m from vehicle[0] (a), \
             closer than 1 m ([collision] d_safe = 2 m less the 50 % tolerance)"
        );
        // 1.2 m apart: inside d_safe but within the tolerance the verdict allows too.
        let ok = two_at(
            [0.0, 0.0, 1.0],
            [1.2, 0.0, 1.0],
            "[collision]\nmodel = \"sphere\"\nd_safe = 2.0\n",
        );
        from_str(&ok, Path::new("pre.toml")).unwrap();
    }

    #[test]
    fn the_safety_distance_replaces_d_safe() {
        let t = two_at(
            [0.0, 0.0, 1.0],
            [0.0, 2.5, 1.0],
            "[collision]\nd_safe = 2.0\n[safety]\nsafety_distance_m = 3.0\n",
        );
        assert_eq!(
            err(&t),
            "pre.toml: field `vehicle[1] (b).position`: starts 2.500 m from vehicle[0] (a), \
             closer than 3 m ([safety] safety_distance_m)"
        );
    }

    #[test]
    fn paper_mode_refuses_starts_inside_the_half_cuboid() {
        // Default r = [2, 2, 2]: a pair within 1 m in every axis.
        let t = two_at([0.0, 0.0, 1.0], [0.5, -0.5, 1.9], "");
        assert_eq!(
            err(&t),
            "pre.toml: field `vehicle[1] (b).position`: starts 1.145 m from vehicle[0] (a), \
             inside the cuboid of edges [1.0, 1.0, 1.0] m ([control] r less the 50 % tolerance)"
        );
        // 0.5 m apart but 1 m in z: outside the cuboid in one axis.
        from_str(
            &two_at([0.0, 0.0, 1.0], [0.0, 0.0, 2.0], ""),
            Path::new("pre.toml"),
        )
        .unwrap();
    }

    #[test]
    fn the_closest_offending_pair_is_named_among_many() {
        let mut t = String::from(LEADER);
        for k in 0..50 {
            let x = 3.0 * k as f64 + if k == 31 { -2.3 } else { 0.0 };
            t.push_str(&format!("[[vehicle]]\nposition = [{x}, 0, 1]\n"));
        }
        // drone32 at 90.7 m is 0.7 m from drone31 at 90 m; every other pair is 3 m apart.
        assert_eq!(
            err(&t),
            "pre.toml: field `vehicle[31] (drone32).position`: starts 0.700 m from vehicle[30] \
             (drone31), inside the cuboid of edges [1.0, 1.0, 1.0] m ([control] r less the 50 % \
             tolerance)"
        );
    }

    #[test]
    fn random_cube_starts_are_not_checked() {
        // 80 drones in a 1 m cube: pairs far closer than d_safe, as in the paper's Table I.
        let t = format!(
            "{LEADER}[collision]\nd_safe = 2.0\n[swarm]\ncount = 80\n\
             random_cube = {{ edge = 1.0, seed = 3 }}\n"
        );
        from_str(&t, Path::new("pre.toml")).unwrap();
    }

    #[test]
    fn every_shipped_config_passes_the_pre_flight_checks() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                load(&p).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 12, "{n} configs");
    }
}
