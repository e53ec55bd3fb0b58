//! The run loop's side of the operator view ([`crate::view`]): a plain [`Snapshot`] of the
//! vehicles, their leaders and the swarm's figures, built from the loop's state when the
//! publisher asks for one (never more than 20 times a second, and only while a page watches).

use nalgebra::Vector3;
use tokio::time::Instant;

use super::actions::Telemetry;
use super::state::{Control, Status};
use crate::config::Config;
use crate::view::{Closest, Meta, Mode, Snapshot, VehicleView};

/// Up to this many vehicles the snapshot names the closest pair (all pairs are scanned);
/// above, the recorded closest distance is shown alone.
const CLOSEST_PAIR_MAX: usize = 300;

fn f32x3(p: &Vector3<f64>) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

/// What the view shows of `cfg` that does not change during the flight.
pub fn view_meta(cfg: &Config) -> Meta {
    let safety = crate::service::settings::safety_of(cfg).ok();
    let geofence = safety
        .as_ref()
        .and_then(|s| s.geofence_min.zip(s.geofence_max))
        .map(|(lo, hi)| [lo, hi]);
    let d_safe = crate::swarm::safe::SafeSettings::from_config(cfg)
        .ok()
        .flatten()
        .map(|s| s.collision.d_safe)
        .or(safety.and_then(|s| s.safety_distance_m));
    Meta {
        scenario: cfg.name.clone(),
        names: cfg.vehicles.iter().map(|v| v.name.clone()).collect(),
        networks: cfg.vehicles.iter().map(|v| v.network.clone()).collect(),
        sysids: cfg.vehicles.iter().map(|v| v.sysid).collect(),
        geofence,
        d_safe_m: d_safe,
        replay: None,
    }
}

impl Control {
    /// The view of the loop at run time `t` (`now` on the same clock as the telemetry).
    pub(super) fn view_snapshot(&self, telemetry: &[Telemetry], t: f64, now: Instant) -> Snapshot {
        let vehicles = self
            .vehicles
            .iter()
            .zip(telemetry)
            .map(|(v, tel)| VehicleView {
                pos: f32x3(&v.last_p),
                target: v.target_now.map(|tg| f32x3(&tg.p[0])),
                mode: match v.status {
                    Status::Streaming if !self.bring_up_started => Mode::Idle,
                    Status::Streaming => Mode::Streaming,
                    Status::Controlled => Mode::Controlled,
                    Status::Landing => Mode::Landing,
                    Status::Lost { .. } => Mode::Lost,
                },
                armed: tel.snap.heartbeat.is_some_and(|h| h.armed),
                link_age_s: tel
                    .snap
                    .last_heard
                    .map_or(f32::NAN, |h| now.saturating_duration_since(h).as_secs_f32()),
                tracking_error_m: v
                    .target_now
                    .map_or(f32::NAN, |tg| (v.last_p - tg.p[0]).norm() as f32),
            })
            .collect();
        // The law's pairs index the vehicles it flew last tick.
        let map = &self.law.prev_map;
        let pairs = self
            .law
            .law
            .pairs()
            .iter()
            .filter_map(|&(a, b)| {
                let (a, b) = (*map.get(a as usize)?, *map.get(b as usize)?);
                Some((a as u32, b as u32))
            })
            .collect();
        Snapshot {
            t,
            phase: self.phase.name().to_string(),
            vehicles,
            pairs,
            closest: self.closest_for_view(),
            loop_us: self.law.loop_us.last().unwrap_or(f64::NAN),
            missed: self.missed,
        }
    }

    fn closest_for_view(&self) -> Option<Closest> {
        let n = self.vehicles.len();
        if n < 2 {
            return None;
        }
        if n > CLOSEST_PAIR_MAX {
            let d = self.record.closest();
            return d.is_finite().then_some(Closest {
                pair: None,
                distance_m: d,
            });
        }
        let mut best = (f64::INFINITY, 0, 1);
        for i in 0..n {
            for j in i + 1..n {
                let d = (self.vehicles[i].last_p - self.vehicles[j].last_p).norm();
                if d < best.0 {
                    best = (d, i, j);
                }
            }
        }
        Some(Closest {
            pair: Some((best.1 as u32, best.2 as u32)),
            distance_m: best.0,
        })
    }
}
