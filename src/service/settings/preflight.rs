//! Pre-flight checks of what `swarmctl run` (and `demo`) use and `sim` does not: the vehicles'
//! endpoints and the geofence. Each error names the file, the field and the vehicle or leader.
//!
//! * **Endpoints**: port 0 is refused (a `udpout` vehicle cannot be reached there and a `udpin`
//!   one would listen on a port nobody knows), and two vehicles may not share an address, whatever
//!   their networks or transports (one socket cannot be two vehicles' links).
//! * **Geofence** (`[safety] geofence_min` and `geofence_max`, both given): every start point and
//!   spawn point inside, and every leader's path: stationary points and each waypoint (the
//!   segments between them are straight, so the box holds them when it holds their ends) exactly,
//!   and every path (spirals included) sampled at [`PATH_SAMPLES`] instants over its whole
//!   duration. `hold` leaders keep their vehicle's take-off point, which the start and spawn
//!   checks cover.

use std::collections::HashMap;
use std::net::SocketAddr;

use nalgebra::Vector3;

use crate::config::{Config, ConfigError, Endpoint};
use crate::leader::Leader;

/// Instants at which each leader's path is checked against the geofence.
pub const PATH_SAMPLES: usize = 4096;

fn invalid(c: &Config, field: String, message: String) -> ConfigError {
    ConfigError::Invalid {
        file: c.file.clone(),
        field,
        message,
    }
}

/// Port 0 and shared addresses (module docs).
pub fn check_endpoints(c: &Config) -> Result<(), ConfigError> {
    // A network endpoint is its socket address, a serial port its device path.
    let mut seen: HashMap<Result<SocketAddr, &str>, usize> = HashMap::new();
    for v in &c.vehicles {
        let Some(e) = &v.endpoint else { continue };
        let field = format!("vehicle[{}] ({}).endpoint", v.index, v.name);
        let key = match e {
            Endpoint::Serial { path, .. } => Err(&**path),
            _ => e.addr().ok_or(""),
        };
        if key.is_ok_and(|a| a.port() == 0) {
            return Err(invalid(
                c,
                field,
                format!("`{e}`: port 0 is no fixed address; give the vehicle's port"),
            ));
        }
        if let Some(&k) = seen.get(&key) {
            let o = &c.vehicles[k];
            return Err(invalid(
                c,
                field,
                format!(
                    "`{e}` is also the endpoint of vehicle[{k}] ({}) (network `{}`): one \
                     address cannot be two vehicles",
                    o.name, o.network
                ),
            ));
        }
        seen.insert(key, v.index);
    }
    Ok(())
}

fn outside(p: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> bool {
    (0..3).any(|a| !(p[a] >= lo[a] && p[a] <= hi[a]))
}

/// Start points, spawn points and leader paths inside the box `[lo, hi]` (module docs).
pub fn check_geofence(c: &Config, lo: [f64; 3], hi: [f64; 3]) -> Result<(), ConfigError> {
    let fence = format!("the geofence {lo:?} .. {hi:?} ([safety] geofence_min/max)");
    for v in &c.vehicles {
        for (what, p) in [("position", v.position), ("spawn", v.spawn)] {
            if outside(p, lo, hi) {
                return Err(invalid(
                    c,
                    format!("vehicle[{}] ({}).{what}", v.index, v.name),
                    format!("{p:?} is outside {fence}"),
                ));
            }
        }
    }
    for (k, l) in c.leaders.iter().enumerate() {
        // `hold` leaders: their vehicles' take-off points, checked above.
        let Ok(leader) = Leader::from_config(l) else {
            continue;
        };
        if let Some((t, p)) = first_outside(&leader, l.start_s, lo, hi) {
            return Err(invalid(
                c,
                format!("leader[{k}] ({}).trajectory", l.name),
                format!(
                    "leaves {fence}: at t = {t:.3} s it is at [{:.3}, {:.3}, {:.3}]",
                    p.x, p.y, p.z
                ),
            ));
        }
    }
    Ok(())
}

/// The first instant (and point) at which `leader` is outside `[lo, hi]`: its start, each
/// arrival (waypoints exactly), then [`PATH_SAMPLES`] instants from `start_s` to its end.
fn first_outside(
    leader: &Leader,
    start_s: f64,
    lo: [f64; 3],
    hi: [f64; 3],
) -> Option<(f64, Vector3<f64>)> {
    let out = |p: &Vector3<f64>| outside([p.x, p.y, p.z], lo, hi);
    let p0 = leader.eval(start_s).p[0];
    if out(&p0) {
        return Some((start_s, p0));
    }
    let arrivals = leader.arrivals();
    if let Some((t, p)) = arrivals.iter().find(|(_, p)| out(p)) {
        return Some((*t, *p));
    }
    let end = leader.end_time();
    if end <= start_s {
        return None;
    }
    (0..=PATH_SAMPLES)
        .map(|k| start_s + (end - start_s) * k as f64 / PATH_SAMPLES as f64)
        .map(|t| (t, leader.eval(t).p[0]))
        .find(|(_, p)| out(p))
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use crate::config::from_str;
    use crate::service::settings::ServiceSettings;

    const LEADER: &str =
        "[[leader]]\nname = \"l\"\ntrajectory = { kind = \"stationary\", position = [0, 0, 1] }\n";

    fn vehicles(eps: &[&str]) -> String {
        let mut t = String::from(LEADER);
        for (k, e) in eps.iter().enumerate() {
            t.push_str(&format!(
                "[[vehicle]]\nposition = [{}, 0, 1]\nendpoint = \"{e}\"\n",
                3 * k
            ));
        }
        t
    }

    fn err(text: &str) -> String {
        let c = from_str(text, Path::new("pre.toml")).unwrap();
        ServiceSettings::from_config(&c).unwrap_err().to_string()
    }

    #[test]
    fn two_vehicles_on_one_endpoint_are_refused() {
        let t = vehicles(&["udpout:127.0.0.1:14541", "udpin:127.0.0.1:14541"]);
        assert_eq!(
            err(&t),
            "pre.toml: field `vehicle[1] (drone2).endpoint`: `udpin:127.0.0.1:14541` is also \
             the endpoint of vehicle[0] (drone1) (network `default`): one address cannot be two \
             vehicles"
        );
        // Other networks share no sockets either.
        let t = t.replace("endpoint = \"udpin", "network = \"b\"\nendpoint = \"udpin");
        assert!(err(&t).contains("is also the endpoint of vehicle[0] (drone1)"));
    }

    #[test]
    fn port_0_is_refused() {
        let t = vehicles(&["udpout:127.0.0.1:14541", "udpout:127.0.0.1:0"]);
        assert_eq!(
            err(&t),
            "pre.toml: field `vehicle[1] (drone2).endpoint`: `udpout:127.0.0.1:0`: port 0 is \
             no fixed address; give the vehicle's port"
        );
    }

    const FENCE: &str = "[safety]\ngeofence_min = [-10, -10, -1]\ngeofence_max = [10, 10, 10]\n";

    #[test]
    fn a_start_or_spawn_point_outside_the_geofence_is_refused() {
        let t = format!(
            "{FENCE}{}",
            vehicles(&["udpout:127.0.0.1:14541", "udpout:127.0.0.1:14542"])
        )
        .replace("position = [3, 0, 1]", "position = [3, 0, 12]");
        assert_eq!(
            err(&t),
            "pre.toml: field `vehicle[1] (drone2).position`: [3.0, 0.0, 12.0] is outside the \
             geofence [-10.0, -10.0, -1.0] .. [10.0, 10.0, 10.0] ([safety] geofence_min/max)"
        );
        let t = format!("{FENCE}{}", vehicles(&["udpout:127.0.0.1:14541"])).replace(
            "position = [0, 0, 1]\nendpoint",
            "position = [0, 0, 1]\nspawn = [0, -11, 0]\nendpoint",
        );
        assert_eq!(
            err(&t),
            "pre.toml: field `vehicle[0] (drone1).spawn`: [0.0, -11.0, 0.0] is outside the \
             geofence [-10.0, -10.0, -1.0] .. [10.0, 10.0, 10.0] ([safety] geofence_min/max)"
        );
    }

    #[test]
    fn a_leader_leaving_the_geofence_is_refused() {
        let base = format!("{FENCE}{}", vehicles(&["udpout:127.0.0.1:14541"]));
        let wp = base.replace(
            "{ kind = \"stationary\", position = [0, 0, 1] }",
            "{ kind = \"waypoints\", points = [[0, 0, 1], [9, 0, 1], [9, 12, 1]] }",
        );
        let e = err(&wp);
        assert!(
            e.starts_with(
                "pre.toml: field `leader[0] (l).trajectory`: leaves the geofence [-10.0, -10.0, \
                 -1.0] .. [10.0, 10.0, 10.0] ([safety] geofence_min/max): at t = "
            ) && e.ends_with(" s it is at [9.000, 12.000, 1.000]"),
            "{e}"
        );
        // A spiral whose ends are inside but whose loop is not: only the samples see it.
        let spiral = base.replace(
            "{ kind = \"stationary\", position = [0, 0, 1] }",
            "{ kind = \"spiral\", start = [-5, 0, 1], end = [3, 0, 5], turns = 1.5, duration = 12 }",
        );
        let e = err(&spiral);
        assert!(
            e.contains("leader[0] (l).trajectory`: leaves the geofence"),
            "{e}"
        );
        let inside = base.replace(
            "{ kind = \"stationary\", position = [0, 0, 1] }",
            "{ kind = \"spiral\", start = [0, 0, 1], end = [4, 0, 5], turns = 1.5, duration = 12 }",
        );
        ServiceSettings::from_config(&from_str(&inside, Path::new("pre.toml")).unwrap()).unwrap();
    }

    #[test]
    fn every_shipped_service_config_passes() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.ends_with("-sitl.toml") || name == "sitl-swarm-100.toml" {
                let c = crate::config::load(&p).unwrap();
                ServiceSettings::from_config(&c).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 5, "{n} service configs");
    }
}
