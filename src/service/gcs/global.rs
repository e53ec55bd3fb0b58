//! The leaders on the map: with `[origin]`, each exposed leader sends GLOBAL_POSITION_INT of its
//! reference (with its LOCAL_POSITION_NED) and HOME_POSITION (1 Hz), so that a ground station
//! draws it beside the vehicles. Every leader's home is the origin itself (the local frame's
//! 0, 0, 0): `relative_alt` is the height above the origin's altitude, the same reference the
//! mission items in MAV_FRAME_GLOBAL_RELATIVE_ALT use ([`super::item_frame`]). The conversion is the
//! config crate's ([`crate::config::geo`]), the one swarm-sitl uses for the vehicles.

use mavlink::dialects::common::{MavMessage, GLOBAL_POSITION_INT_DATA, HOME_POSITION_DATA};
use nalgebra::Vector3;

use crate::config::Origin;
use crate::model::frames;

/// Below this ground speed (m/s) a leader's heading is unknown (UINT16_MAX).
const HEADING_MIN_SPEED: f64 = 0.1;

fn clamp_i16(x: f64) -> i16 {
    x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// degE7 latitude, longitude and mm altitude AMSL of an ENU point.
pub(super) fn lat_lon_alt_mm(origin: &Origin, p_enu: Vector3<f64>) -> (i32, i32, i32) {
    let ned = frames::enu_to_ned(p_enu);
    let g = origin.to_global([ned.x, ned.y, ned.z]);
    let (lat, lon) = Origin::to_e7(g);
    (lat, lon, (g.alt_m * 1000.0).round() as i32)
}

/// GLOBAL_POSITION_INT of a leader's reference (ENU position and velocity); the heading is the
/// direction of motion, unknown when the leader (nearly) stands still.
pub(super) fn global_position_int(
    origin: &Origin,
    time_boot_ms: u32,
    p: Vector3<f64>,
    v: Vector3<f64>,
) -> MavMessage {
    let (lat, lon, alt) = lat_lon_alt_mm(origin, p);
    let v = frames::enu_to_ned(v);
    let hdg = if v.xy().norm() >= HEADING_MIN_SPEED {
        (v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000
    } else {
        u16::MAX
    };
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms,
        lat,
        lon,
        alt,
        relative_alt: (p.z * 1000.0).round() as i32,
        vx: clamp_i16(v.x * 100.0),
        vy: clamp_i16(v.y * 100.0),
        vz: clamp_i16(v.z * 100.0),
        hdg,
    })
}

/// HOME_POSITION of a leader: the origin.
pub(super) fn home_position(origin: &Origin) -> MavMessage {
    let (latitude, longitude, altitude) = lat_lon_alt_mm(origin, Vector3::zeros());
    MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude,
        longitude,
        altitude,
        q: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const ZURICH: Origin = Origin {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };

    #[test]
    fn a_leader_reference_on_the_map() {
        // 100 m east, 50 m north, 5 m up, flying east at 2 m/s.
        let p = Vector3::new(100.0, 50.0, 5.0);
        let MavMessage::GLOBAL_POSITION_INT(g) =
            global_position_int(&ZURICH, 7, p, Vector3::new(2.0, 0.0, 0.0))
        else {
            panic!("not a GLOBAL_POSITION_INT")
        };
        let back = ZURICH.to_local(crate::config::Global {
            lat_deg: g.lat as f64 * 1e-7,
            lon_deg: g.lon as f64 * 1e-7,
            alt_m: g.alt as f64 * 1e-3,
        });
        assert!((back[0] - 50.0).abs() < 0.02, "north {back:?}");
        assert!((back[1] - 100.0).abs() < 0.02, "east {back:?}");
        assert!((back[2] + 5.0).abs() < 1e-3, "down {back:?}");
        assert_eq!(g.alt, 493_000);
        assert_eq!(g.relative_alt, 5_000);
        assert_eq!((g.vx, g.vy, g.vz), (0, 200, 0), "NED cm/s");
        assert_eq!(g.hdg, 9000, "east");
        let MavMessage::GLOBAL_POSITION_INT(still) =
            global_position_int(&ZURICH, 7, p, Vector3::zeros())
        else {
            panic!("not a GLOBAL_POSITION_INT")
        };
        assert_eq!(still.hdg, u16::MAX, "no heading at rest");
        let MavMessage::HOME_POSITION(h) = home_position(&ZURICH) else {
            panic!("not a HOME_POSITION")
        };
        assert_eq!(
            (h.latitude, h.longitude, h.altitude),
            (473977420, 85455940, 488_000)
        );
    }
}
