//! The `[origin]` of a config: the WGS84 point (latitude, longitude in degrees, altitude AMSL in
//! metres) at the local frame's (0, 0, 0), and the conversion between local NED metres and
//! latitude/longitude/altitude that swarm-sitl (GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION)
//! and swarmctl use, in this one place.
//!
//! The projection is PX4's `map_projection`: azimuthal equidistant on a sphere of radius
//! [`EARTH_RADIUS_M`], centred on the origin. It is exact on that sphere (distance and bearing
//! from the origin are kept) and round-trips to below a millimetre within tens of kilometres. Against
//! the WGS84 ellipsoid its distances are off by up to about 0.5 % of the distance from the origin
//! (the sphere's radius lies between the ellipsoid's radii of curvature), i.e. up to about 5 m
//! 1 km away: fine for drawing a swarm on a map and for waypoints a few hundred metres out,
//! and the same numbers PX4 computes, so a PX4 vehicle given this origin agrees with it.
//! Altitude is `alt - z` (NED z down), with no geoid model.

use serde::{Deserialize, Serialize};

/// Mean earth radius of PX4's projection (`CONSTANTS_RADIUS_OF_EARTH`), m.
pub const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// `[origin]` as written.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawOrigin {
    /// Degrees north, required.
    pub lat: Option<f64>,
    /// Degrees east, required.
    pub lon: Option<f64>,
    /// Metres above mean sea level of the local frame's z = 0. Default 0.
    pub alt: Option<f64>,
}

/// A validated origin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Origin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

/// A WGS84 position: degrees, degrees, metres AMSL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Global {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

impl RawOrigin {
    /// Validate; the error is `(field, message)` with the field as `origin.lat` etc.
    pub fn validate(&self) -> Result<Origin, (String, String)> {
        let need = |f: &str, v: Option<f64>| {
            v.ok_or_else(|| (format!("origin.{f}"), "is required in [origin]".to_string()))
        };
        let lat = need("lat", self.lat)?;
        let lon = need("lon", self.lon)?;
        let alt = self.alt.unwrap_or(0.0);
        // The projection is singular at the poles.
        if !(lat.is_finite() && lat.abs() < 89.9) {
            return Err((
                "origin.lat".into(),
                format!("{lat} is not a latitude in (-89.9, 89.9) degrees"),
            ));
        }
        if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
            return Err((
                "origin.lon".into(),
                format!("{lon} is not a longitude in [-180, 180] degrees"),
            ));
        }
        if !(alt.is_finite() && (-500.0..=20_000.0).contains(&alt)) {
            return Err((
                "origin.alt".into(),
                format!("{alt} is not an altitude in [-500, 20000] m AMSL"),
            ));
        }
        Ok(Origin {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
        })
    }
}

impl Origin {
    /// Local NED metres (north, east, down) to WGS84 (PX4's `reproject`).
    pub fn to_global(&self, ned: [f64; 3]) -> Global {
        let (lat0, lon0) = (self.lat_deg.to_radians(), self.lon_deg.to_radians());
        let (x, y) = (ned[0] / EARTH_RADIUS_M, ned[1] / EARTH_RADIUS_M);
        let c = (x * x + y * y).sqrt();
        let (lat, lon) = if c > 0.0 {
            let (sin_c, cos_c) = c.sin_cos();
            let lat = (cos_c * lat0.sin() + x * sin_c * lat0.cos() / c).asin();
            let lon = lon0 + (y * sin_c).atan2(c * lat0.cos() * cos_c - x * lat0.sin() * sin_c);
            (lat, lon)
        } else {
            (lat0, lon0)
        };
        Global {
            lat_deg: lat.to_degrees(),
            lon_deg: wrap_lon(lon.to_degrees()),
            alt_m: self.alt_m - ned[2],
        }
    }

    /// WGS84 to local NED metres (PX4's `project`).
    pub fn to_local(&self, g: Global) -> [f64; 3] {
        let (lat0, lon0) = (self.lat_deg.to_radians(), self.lon_deg.to_radians());
        let (lat, lon) = (g.lat_deg.to_radians(), g.lon_deg.to_radians());
        let (sin_lat, cos_lat) = lat.sin_cos();
        let cos_d_lon = (lon - lon0).cos();
        let arg = (lat0.sin() * sin_lat + lat0.cos() * cos_lat * cos_d_lon).clamp(-1.0, 1.0);
        let c = arg.acos();
        let k = if c.abs() > 0.0 { c / c.sin() } else { 1.0 };
        let north = k * (lat0.cos() * sin_lat - lat0.sin() * cos_lat * cos_d_lon) * EARTH_RADIUS_M;
        let east = k * cos_lat * (lon - lon0).sin() * EARTH_RADIUS_M;
        [north, east, self.alt_m - g.alt_m]
    }

    /// MAVLink's degE7 integers of a position.
    pub fn to_e7(g: Global) -> (i32, i32) {
        (
            (g.lat_deg * 1e7).round() as i32,
            (g.lon_deg * 1e7).round() as i32,
        )
    }
}

fn wrap_lon(deg: f64) -> f64 {
    if deg > 180.0 {
        deg - 360.0
    } else if deg < -180.0 {
        deg + 360.0
    } else {
        deg
    }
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
    fn round_trips_and_keeps_distances() {
        for ned in [
            [0.0, 0.0, 0.0],
            [100.0, 0.0, -5.0],
            [0.0, 250.0, 0.0],
            [-3000.0, 4000.0, -120.0],
        ] {
            let g = ZURICH.to_global(ned);
            let back = ZURICH.to_local(g);
            for a in 0..3 {
                assert!(
                    (back[a] - ned[a]).abs() < 1e-6,
                    "{ned:?} -> {g:?} -> {back:?}"
                );
            }
        }
        // 1 km north is 1000 / R radians of latitude on the sphere.
        let g = ZURICH.to_global([1000.0, 0.0, -10.0]);
        let dlat = (g.lat_deg - ZURICH.lat_deg).to_radians() * EARTH_RADIUS_M;
        assert!((dlat - 1000.0).abs() < 1e-6, "{dlat}");
        assert!((g.lon_deg - ZURICH.lon_deg).abs() < 1e-12);
        assert_eq!(g.alt_m, 498.0);
        // 1 km east is 1000 / (R cos lat) radians of longitude, to first order.
        let g = ZURICH.to_global([0.0, 1000.0, 0.0]);
        let dlon = (g.lon_deg - ZURICH.lon_deg).to_radians()
            * EARTH_RADIUS_M
            * ZURICH.lat_deg.to_radians().cos();
        assert!((dlon - 1000.0).abs() < 0.01, "{dlon}");
    }

    #[test]
    fn bad_origins_name_the_field() {
        let raw = |lat, lon, alt| RawOrigin { lat, lon, alt };
        assert_eq!(
            raw(None, Some(8.0), None).validate().unwrap_err().0,
            "origin.lat"
        );
        assert_eq!(
            raw(Some(47.0), None, None).validate().unwrap_err().0,
            "origin.lon"
        );
        assert_eq!(
            raw(Some(90.0), Some(8.0), None).validate().unwrap_err().0,
            "origin.lat"
        );
        assert_eq!(
            raw(Some(47.0), Some(181.0), None).validate().unwrap_err().0,
            "origin.lon"
        );
        assert_eq!(
            raw(Some(47.0), Some(8.0), Some(f64::NAN))
                .validate()
                .unwrap_err()
                .0,
            "origin.alt"
        );
        let o = raw(Some(47.0), Some(8.0), None).validate().unwrap();
        assert_eq!(o.alt_m, 0.0);
    }
}
