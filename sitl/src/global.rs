//! The global-frame telemetry a vehicle sends when the config has an `[origin]`
//! (GLOBAL_POSITION_INT, GPS_RAW_INT, and the latitude/longitude of HOME_POSITION), so that a
//! ground station draws it on a map. The local NED → WGS84 conversion is the config crate's
//! ([`swarm_config::geo`]), the same one swarmctl uses.
//!
//! Without an origin none of these streams exist and HOME_POSITION carries zeros as before.

use mavlink::dialects::common::{
    GpsFixType, MavMessage, GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA,
};
use nalgebra::Vector3;
use swarm_config::Origin;

/// Stream ids added with an origin, and their intervals (s): GPS_RAW_INT at 5 Hz,
/// HOME_POSITION at 1 Hz (PX4 also sends it on change; a GCS asks for it). GLOBAL_POSITION_INT
/// (33) streams at `telemetry_hz`, like LOCAL_POSITION_NED.
pub const GLOBAL_STREAMS: [(u32, Option<f64>); 3] = [(33, None), (24, Some(0.2)), (242, Some(1.0))];

fn clamp_i16(x: f64) -> i16 {
    x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// degE7 latitude, longitude and mm altitude AMSL of a NED point.
pub fn lat_lon_alt(origin: &Origin, p: Vector3<f64>) -> (i32, i32, i32) {
    let g = origin.to_global([p.x, p.y, p.z]);
    let (lat, lon) = Origin::to_e7(g);
    (lat, lon, (g.alt_m * 1000.0).round() as i32)
}

/// GLOBAL_POSITION_INT of NED position `p`, velocity `v` and heading `yaw` (rad); `home` gives
/// `relative_alt`.
pub fn global_position_int(
    origin: &Origin,
    ms: u32,
    p: Vector3<f64>,
    v: Vector3<f64>,
    yaw: f64,
    home: Vector3<f64>,
) -> MavMessage {
    let (lat, lon, alt) = lat_lon_alt(origin, p);
    let hdg = (yaw.to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000;
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: ms,
        lat,
        lon,
        alt,
        relative_alt: ((home.z - p.z) * 1000.0).round() as i32,
        vx: clamp_i16(v.x * 100.0),
        vy: clamp_i16(v.y * 100.0),
        vz: clamp_i16(v.z * 100.0),
        hdg,
    })
}

/// GPS_RAW_INT of a perfect 3D fix at NED `p` with velocity `v`.
pub fn gps_raw_int(origin: &Origin, t: f64, p: Vector3<f64>, v: Vector3<f64>) -> MavMessage {
    let (lat, lon, alt) = lat_lon_alt(origin, p);
    let ground = (v.x * v.x + v.y * v.y).sqrt();
    let cog = (v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000;
    MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        time_usec: (t * 1e6) as u64,
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        lat,
        lon,
        alt,
        eph: 100,
        epv: 100,
        vel: (ground * 100.0).round().min(u16::MAX as f64 - 1.0) as u16,
        cog,
        satellites_visible: 12,
    })
}
