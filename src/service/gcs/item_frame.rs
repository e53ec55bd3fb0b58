//! Where a mission item is: its MAVLink frame and coordinates to a local ENU point.
//!
//! - MAV_FRAME_LOCAL_NED: x north, y east, z down, metres from the local frame's origin.
//! - MAV_FRAME_GLOBAL(_INT): latitude, longitude (degrees) and altitude AMSL (m), converted to
//!   the local frame through `[origin]` ([`crate::config::geo`], PX4's map projection).
//! - MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT): the same with the altitude above home, and home is the
//!   origin (the local frame's z = 0, altitude `[origin] alt`), as every leader reports it.
//! - MAV_FRAME_GLOBAL_TERRAIN_ALT(_INT): refused, swarmctl has no terrain model.
//!
//! Without `[origin]` the global frames are refused with a message saying it is needed. The GCS
//! mission protocol (`mission.rs`) and the `.plan` loader ([`crate::service::plan`]) share this.

// The *_INT frames are deprecated by MAVLink (synonyms of the plain ones in MISSION_ITEM_INT) but
// QGroundControl and older ground stations still send them, so they are accepted by name.
#![allow(deprecated)]

use mavlink::dialects::common::{MavFrame, MavMissionResult};
use nalgebra::Vector3;

use crate::config::{Global, Origin};
use crate::model::frames;

/// Why an item's position cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("frame {0:?} needs [origin] in the config (the latitude, longitude and altitude of the local frame's 0, 0, 0)")]
    NeedsOrigin(MavFrame),
    #[error("frame {0:?}: altitude above terrain is not supported (no terrain model); use GLOBAL_RELATIVE_ALT or GLOBAL")]
    Terrain(MavFrame),
    #[error("frame {0:?} is not supported (use LOCAL_NED, GLOBAL or GLOBAL_RELATIVE_ALT)")]
    Unsupported(MavFrame),
    #[error("latitude {0} is not in [-90, 90] degrees")]
    Latitude(f64),
    #[error("longitude {0} is not in [-180, 180] degrees")]
    Longitude(f64),
    #[error("non-finite coordinates ({0}, {1}, {2})")]
    NonFinite(f64, f64, f64),
}

impl FrameError {
    /// The MISSION_ACK result that says so.
    pub fn mission_result(&self) -> MavMissionResult {
        match self {
            FrameError::NeedsOrigin(_) | FrameError::Terrain(_) | FrameError::Unsupported(_) => {
                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME
            }
            FrameError::Latitude(_) => MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
            FrameError::Longitude(_) => MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y,
            FrameError::NonFinite(..) => MavMissionResult::MAV_MISSION_INVALID,
        }
    }
}

/// Whether `frame` gives latitude and longitude (its x and y are degrees, or degE7 in
/// MISSION_ITEM_INT).
pub fn is_global(frame: MavFrame) -> bool {
    use MavFrame::*;
    matches!(
        frame,
        MAV_FRAME_GLOBAL
            | MAV_FRAME_GLOBAL_INT
            | MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

/// The ENU point of an item in `frame` with coordinates `(x, y, z)`: metres (north, east, down)
/// in LOCAL_NED, else latitude and longitude in degrees and the altitude in metres.
pub fn to_enu(
    frame: MavFrame,
    x: f64,
    y: f64,
    z: f64,
    origin: Option<&Origin>,
) -> Result<Vector3<f64>, FrameError> {
    use MavFrame::*;
    if !(x.is_finite() && y.is_finite() && z.is_finite()) {
        return Err(FrameError::NonFinite(x, y, z));
    }
    // The item's altitude AMSL, from its z.
    let amsl: fn(&Origin, f64) -> f64 = match frame {
        MAV_FRAME_LOCAL_NED => return Ok(frames::ned_to_enu(Vector3::new(x, y, z))),
        MAV_FRAME_GLOBAL | MAV_FRAME_GLOBAL_INT => |_, z| z,
        MAV_FRAME_GLOBAL_RELATIVE_ALT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => |o, z| o.alt_m + z,
        MAV_FRAME_GLOBAL_TERRAIN_ALT | MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => {
            return Err(FrameError::Terrain(frame))
        }
        _ => return Err(FrameError::Unsupported(frame)),
    };
    let o = origin.ok_or(FrameError::NeedsOrigin(frame))?;
    if x.abs() > 90.0 {
        return Err(FrameError::Latitude(x));
    }
    if y.abs() > 180.0 {
        return Err(FrameError::Longitude(y));
    }
    let ned = o.to_local(Global {
        lat_deg: x,
        lon_deg: y,
        alt_m: amsl(o, z),
    });
    Ok(frames::ned_to_enu(Vector3::from(ned)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use MavFrame::*;

    const ZURICH: Origin = Origin {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };

    #[test]
    fn global_items_go_through_the_origin() {
        let g = ZURICH.to_global([30.0, -20.0, -4.0]); // NED
        let want = Vector3::new(-20.0, 30.0, 4.0); // ENU
        let rel = to_enu(
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            g.lat_deg,
            g.lon_deg,
            4.0,
            Some(&ZURICH),
        )
        .unwrap();
        assert!((rel - want).norm() < 1e-6, "{rel}");
        let amsl = to_enu(MAV_FRAME_GLOBAL, g.lat_deg, g.lon_deg, 492.0, Some(&ZURICH)).unwrap();
        assert!((amsl - want).norm() < 1e-6, "{amsl}");
        let local = to_enu(MAV_FRAME_LOCAL_NED, 30.0, -20.0, -4.0, None).unwrap();
        assert_eq!(local, want);
    }

    #[test]
    fn refusals_say_why() {
        let e = to_enu(MAV_FRAME_GLOBAL_RELATIVE_ALT, 47.0, 8.0, 5.0, None).unwrap_err();
        assert_eq!(e, FrameError::NeedsOrigin(MAV_FRAME_GLOBAL_RELATIVE_ALT));
        assert!(e.to_string().contains("[origin]"), "{e}");
        assert_eq!(
            e.mission_result(),
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME
        );
        let e = to_enu(
            MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
            47.0,
            8.0,
            5.0,
            Some(&ZURICH),
        );
        assert!(matches!(e, Err(FrameError::Terrain(_))), "{e:?}");
        let e = to_enu(MAV_FRAME_BODY_FRD, 1.0, 0.0, 0.0, Some(&ZURICH));
        assert!(matches!(e, Err(FrameError::Unsupported(_))), "{e:?}");
        let e = to_enu(MAV_FRAME_GLOBAL, 91.0, 8.0, 5.0, Some(&ZURICH)).unwrap_err();
        assert_eq!(
            e.mission_result(),
            MavMissionResult::MAV_MISSION_INVALID_PARAM5_X
        );
        let e = to_enu(MAV_FRAME_GLOBAL, 47.0, f64::NAN, 5.0, Some(&ZURICH));
        assert!(matches!(e, Err(FrameError::NonFinite(..))), "{e:?}");
    }
}
