//! Run options: the vehicles to emulate and the `[sitl]` table of plant and link options.
//!
//! Vehicles come from a swarmctl config file (read with `swarm_config::load`, sharing the
//! config types but not the controller's model code) or from the `--count` command line form.
//! Config positions are ENU; they are converted to NED here (`x_n = y_e, y_n = x_e, z_n = −z_e`).
//!
//! The `[sitl]` table (all keys optional, unknown keys are errors):
//!
//! | key | default | meaning |
//! |---|---|---|
//! | `spawn` | `"ground"` | `"ground"` (landed, disarmed) or `"airborne"` (at `position`, armed, HOLD) |
//! | `physics_hz` | 1000 | RK4 physics and rate-loop rate |
//! | `telemetry_hz` | 50 | default rate of the state messages |
//! | `truth_hz` | 50 | rows per second per vehicle in the `--truth` CSV |
//! | `motor_tau_s` | 0.02 | thrust first-order lag |
//! | `rate_kp`, `rate_ki`, `rate_kd`, `rate_ff` | \[20,20,10\], \[5,5,2\], 0, 0 | rate PID + feed-forward (per axis, ×J) |
//! | `rate_i_limit` | \[3,3,3\] | integrator clamp, rad/s² |
//! | `max_rate_radps` | \[25,25,10\] | body-rate setpoints are clamped to this |
//! | `max_torque_nm` | \[0.125,0.125,0.05\]·max_thrust_n | torque saturation |
//! | `offboard_loss_timeout_s` | 1.0 | PX4 COM_OF_LOSS_T |
//! | `failsafe_hold_s` | 5.0 | position hold after offboard loss, then land |
//! | `auto_disarm_s` | 2.0 | disarm this long after touchdown (PX4 COM_DISARM_LAND) |
//! | `takeoff_alt_m` | 2.5 | MAV_CMD_NAV_TAKEOFF default altitude above home |
//! | `land_speed_mps` | 0.7 | descent speed in LAND (PX4 MPC_LAND_SPEED) |
//! | `wind` | \[0,0,0\] | constant force, NED, N |
//! | `gust` | none | `{ std_n = .., tau_s = .. }` Gauss–Markov force per axis |
//! | `mass_scale`, `inertia_scale` | 1.0 | true / nominal mass and inertia |
//! | `noise` | none | `{ pos_m, vel_mps, att_rad, rate_radps }` telemetry noise std devs |
//! | `latency_s` | 0 | extra one-way latency, both directions |
//! | `loss_rate` | 0 | packet drop probability, both directions |
//! | `seed` | 1 | seed of every random process |
//! | `send_to_base_port` | none | vehicle k also sends to 127.0.0.1:(port + k) from start |
//! | `signing_key_file` | none | require MAVLink 2 signing with this key (relative to the config file) |

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::Deserialize;

use crate::SitlError;

/// Where vehicles start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SpawnKind {
    #[default]
    Ground,
    Airborne,
}

/// Gust model: per-axis first-order Gauss–Markov force.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gust {
    /// Stationary standard deviation (N).
    pub std_n: f64,
    /// Correlation time (s).
    pub tau_s: f64,
}

/// Telemetry noise standard deviations.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Noise {
    pub pos_m: f64,
    pub vel_mps: f64,
    pub att_rad: f64,
    pub rate_radps: f64,
}

/// The `[sitl]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SitlParams {
    pub spawn: SpawnKind,
    pub physics_hz: f64,
    pub telemetry_hz: f64,
    pub truth_hz: f64,
    pub motor_tau_s: f64,
    pub rate_kp: [f64; 3],
    pub rate_ki: [f64; 3],
    pub rate_kd: [f64; 3],
    pub rate_ff: [f64; 3],
    pub rate_i_limit: [f64; 3],
    pub max_rate_radps: [f64; 3],
    pub max_torque_nm: Option<[f64; 3]>,
    pub offboard_loss_timeout_s: f64,
    pub failsafe_hold_s: f64,
    pub auto_disarm_s: f64,
    pub takeoff_alt_m: f64,
    pub land_speed_mps: f64,
    pub wind: [f64; 3],
    pub gust: Option<Gust>,
    pub mass_scale: f64,
    pub inertia_scale: f64,
    pub noise: Option<Noise>,
    pub latency_s: f64,
    pub loss_rate: f64,
    pub seed: u64,
    pub send_to_base_port: Option<u16>,
    /// Every vehicle signs what it sends and accepts only correctly signed, fresh frames.
    pub signing_key_file: Option<PathBuf>,
    /// The autopilot every vehicle plays (`"px4"` or `"ardupilot"`), unless its own
    /// `[[vehicle]] autopilot` says `"ardupilot"`. Default PX4.
    pub autopilot: crate::ardupilot::Face,
}

impl Default for SitlParams {
    fn default() -> Self {
        SitlParams {
            spawn: SpawnKind::Ground,
            physics_hz: 1000.0,
            telemetry_hz: 50.0,
            truth_hz: 50.0,
            motor_tau_s: 0.02,
            rate_kp: [20.0, 20.0, 10.0],
            rate_ki: [5.0, 5.0, 2.0],
            rate_kd: [0.0; 3],
            rate_ff: [0.0; 3],
            rate_i_limit: [3.0; 3],
            max_rate_radps: [25.0, 25.0, 10.0],
            max_torque_nm: None,
            offboard_loss_timeout_s: 1.0,
            failsafe_hold_s: 5.0,
            auto_disarm_s: 2.0,
            takeoff_alt_m: 2.5,
            land_speed_mps: 0.7,
            wind: [0.0; 3],
            gust: None,
            mass_scale: 1.0,
            inertia_scale: 1.0,
            noise: None,
            latency_s: 0.0,
            loss_rate: 0.0,
            seed: 1,
            send_to_base_port: None,
            signing_key_file: None,
            autopilot: crate::ardupilot::Face::Px4,
        }
    }
}

impl SitlParams {
    /// Parse the raw `[sitl]` value of a config file; errors name the file and the field.
    pub fn from_toml(value: Option<&toml::Value>, file: &Path) -> Result<Self, SitlError> {
        let params = match value {
            None => SitlParams::default(),
            Some(v) => v
                .clone()
                .try_into::<SitlParams>()
                .map_err(|e| SitlError::Sitl {
                    file: file.to_path_buf(),
                    field: "sitl".into(),
                    message: e.message().trim().to_string(),
                })?,
        };
        params.validate(file)?;
        Ok(params)
    }

    /// Check ranges; `file` is only used in messages.
    pub fn validate(&self, file: &Path) -> Result<(), SitlError> {
        let err = |field: &str, message: String| SitlError::Sitl {
            file: file.to_path_buf(),
            field: format!("sitl.{field}"),
            message,
        };
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(err(field, format!("must be a finite number > 0, got {v}")))
            }
        };
        let nonneg = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(err(field, format!("must be a finite number >= 0, got {v}")))
            }
        };
        pos("physics_hz", self.physics_hz)?;
        pos("telemetry_hz", self.telemetry_hz)?;
        pos("truth_hz", self.truth_hz)?;
        if self.physics_hz > 20_000.0 {
            return Err(err("physics_hz", "must be <= 20000".into()));
        }
        pos("motor_tau_s", self.motor_tau_s)?;
        for (name, arr) in [
            ("rate_kp", self.rate_kp),
            ("rate_ki", self.rate_ki),
            ("rate_kd", self.rate_kd),
            ("rate_ff", self.rate_ff),
            ("rate_i_limit", self.rate_i_limit),
        ] {
            for (k, v) in arr.iter().enumerate() {
                nonneg(&format!("{name}[{k}]"), *v)?;
            }
        }
        for (k, v) in self.max_rate_radps.iter().enumerate() {
            pos(&format!("max_rate_radps[{k}]"), *v)?;
        }
        if let Some(t) = self.max_torque_nm {
            for (k, v) in t.iter().enumerate() {
                pos(&format!("max_torque_nm[{k}]"), *v)?;
            }
        }
        pos("offboard_loss_timeout_s", self.offboard_loss_timeout_s)?;
        nonneg("failsafe_hold_s", self.failsafe_hold_s)?;
        nonneg("auto_disarm_s", self.auto_disarm_s)?;
        pos("takeoff_alt_m", self.takeoff_alt_m)?;
        pos("land_speed_mps", self.land_speed_mps)?;
        for (k, v) in self.wind.iter().enumerate() {
            if !v.is_finite() {
                return Err(err(
                    &format!("wind[{k}]"),
                    format!("must be finite, got {v}"),
                ));
            }
        }
        if let Some(g) = self.gust {
            nonneg("gust.std_n", g.std_n)?;
            pos("gust.tau_s", g.tau_s)?;
        }
        pos("mass_scale", self.mass_scale)?;
        pos("inertia_scale", self.inertia_scale)?;
        if let Some(n) = self.noise {
            nonneg("noise.pos_m", n.pos_m)?;
            nonneg("noise.vel_mps", n.vel_mps)?;
            nonneg("noise.att_rad", n.att_rad)?;
            nonneg("noise.rate_radps", n.rate_radps)?;
        }
        nonneg("latency_s", self.latency_s)?;
        if self.latency_s > 10.0 {
            return Err(err("latency_s", "must be <= 10 s".into()));
        }
        if !(0.0..1.0).contains(&self.loss_rate) {
            return Err(err(
                "loss_rate",
                format!("must lie in [0, 1), got {}", self.loss_rate),
            ));
        }
        Ok(())
    }
}

/// Nominal physics of one vehicle (what its controller believes; the SITL scales them by
/// `mass_scale` / `inertia_scale` for the true plant).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Physics {
    pub mass: f64,
    pub inertia: [f64; 3],
    pub g: f64,
    pub max_thrust_n: f64,
}

/// One vehicle to emulate (NED).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSpec {
    pub sysid: u8,
    /// Ground spawn point (NED; its z is the ground).
    pub spawn_ned: Vector3<f64>,
    /// Start of the flight (NED), used by the airborne spawn.
    pub start_ned: Vector3<f64>,
    pub bind: SocketAddr,
    /// Optional address telemetry is sent to from the start.
    pub send_to: Option<SocketAddr>,
    pub physics: Physics,
    /// `[origin]`: send GLOBAL_POSITION_INT, GPS_RAW_INT and HOME_POSITION's lat/lon
    /// ([`crate::global`]). None: local frame only.
    pub origin: Option<swarm_config::Origin>,
    /// The autopilot it plays.
    pub autopilot: crate::ardupilot::Face,
}

/// Everything [`crate::run`] needs.
#[derive(Debug, Clone)]
pub struct Options {
    pub vehicles: Vec<VehicleSpec>,
    pub sitl: SitlParams,
    /// Ground-truth CSV path.
    pub truth: Option<PathBuf>,
    /// Print a STATS line to stderr every this many seconds.
    pub stats_every_s: Option<f64>,
    /// The key of `[sitl] signing_key_file` (or `--signing-key-file`): every vehicle requires
    /// signing. None: unsigned, like PX4 by default.
    pub signing_key: Option<swarm_config::SigningKey>,
    /// Per vehicle (in `vehicles` order; empty for none), its own key
    /// (`[[vehicle]] signing_key_file`), which replaces `signing_key` for it.
    pub vehicle_keys: Vec<Option<swarm_config::SigningKey>>,
}

impl Options {
    /// The key vehicle `k` requires, if any: its own, else the SITL's.
    pub fn key_of(&self, k: usize) -> Option<&swarm_config::SigningKey> {
        let own = self.vehicle_keys.get(k).and_then(|key| key.as_ref());
        own.or(self.signing_key.as_ref())
    }
}

/// ENU (config) → NED vector.
pub fn enu_to_ned(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[1], p[0], -p[2])
}

fn localhost(port: u16) -> SocketAddr {
    SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::LOCALHOST, port))
}

/// Default port of vehicle `index` when nothing else is given (PX4 SITL's 14580 + index style).
pub const DEFAULT_BASE_PORT: u16 = 14581;

impl Options {
    /// Vehicles of a swarmctl config file; a vehicle without `bind` gets 127.0.0.1:(base_port +
    /// index). `any_port` binds every vehicle to 127.0.0.1:0;
    /// `airborne` forces the airborne spawn.
    pub fn from_config(
        cfg: &swarm_config::Config,
        base_port: u16,
        any_port: bool,
        airborne: bool,
    ) -> Result<Self, SitlError> {
        let mut sitl = SitlParams::from_toml(cfg.raw.sitl.as_ref(), &cfg.file)?;
        if airborne {
            sitl.spawn = SpawnKind::Airborne;
        }
        let mut vehicles = Vec::with_capacity(cfg.vehicles.len());
        for v in &cfg.vehicles {
            let bind = if any_port {
                localhost(0)
            } else {
                v.bind
                    .unwrap_or_else(|| localhost(base_port.saturating_add(v.index as u16)))
            };
            let send_to = sitl
                .send_to_base_port
                .map(|p| localhost(p.saturating_add(v.index as u16)));
            vehicles.push(VehicleSpec {
                sysid: v.sysid,
                spawn_ned: enu_to_ned(v.spawn),
                start_ned: enu_to_ned(v.position),
                bind,
                send_to,
                origin: cfg.origin,
                autopilot: crate::ardupilot::Face::of_vehicle(v.autopilot, sitl.autopilot),
                physics: Physics {
                    mass: v.physical.mass,
                    inertia: v.physical.inertia,
                    g: v.physical.g,
                    max_thrust_n: v.physical.max_thrust_n,
                },
            });
        }
        let signing_key = match &sitl.signing_key_file {
            Some(f) => {
                let dir = cfg.file.parent().unwrap_or(Path::new(""));
                Some(swarm_config::SigningKey::load(&dir.join(f))?)
            }
            None => None,
        };
        Ok(Options {
            vehicles,
            sitl,
            truth: None,
            stats_every_s: None,
            signing_key,
            vehicle_keys: cfg.vehicles.iter().map(|v| v.signing_key.clone()).collect(),
        })
    }

    /// `--count N --base-port P --sysid-start S --spawn circle:R`: N vehicles on a circle of
    /// radius R (ENU, ground), physics defaults of the config (m 5 kg, J [0.5,0.5,1], g 9.8,
    /// max thrust 2 m g); airborne vehicles start `altitude` m above their spawn point.
    pub fn from_count(
        count: usize,
        base_port: u16,
        sysid_start: u8,
        radius: f64,
        altitude: f64,
        any_port: bool,
        airborne: bool,
    ) -> Result<Self, SitlError> {
        let bad = |m: String| SitlError::Args(m);
        if count == 0 {
            return Err(bad("--count must be at least 1".into()));
        }
        if sysid_start == 0 || sysid_start as usize + count - 1 > 255 {
            return Err(bad(format!(
                "--sysid-start {sysid_start} with --count {count} leaves 1..=255"
            )));
        }
        if !(radius.is_finite() && radius >= 0.0 && altitude.is_finite() && altitude > 0.0) {
            return Err(bad("circle radius must be >= 0 and altitude > 0".into()));
        }
        if !any_port && base_port as usize + count - 1 > 65535 {
            return Err(bad("--base-port + --count exceeds 65535".into()));
        }
        // Physics defaults are taken from the shared config code, so both programs agree.
        let text = format!(
            "[[leader]]\nname = \"l\"\ntrajectory = {{ kind = \"stationary\", position = [0, 0, 0] }}\n\
             [[vehicle]]\nposition = [0, 0, {altitude}]\n"
        );
        let cfg = swarm_config::from_str(&text, Path::new("<--count>"))?;
        let ph = cfg.vehicles[0].physical;
        let mut sitl = SitlParams::default();
        if airborne {
            sitl.spawn = SpawnKind::Airborne;
        }
        let vehicles = (0..count)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / count as f64;
                let ground = [radius * a.cos(), radius * a.sin(), 0.0];
                VehicleSpec {
                    sysid: sysid_start + k as u8,
                    spawn_ned: enu_to_ned(ground),
                    start_ned: enu_to_ned([ground[0], ground[1], altitude]),
                    bind: localhost(if any_port { 0 } else { base_port + k as u16 }),
                    send_to: None,
                    origin: None,
                    autopilot: sitl.autopilot,
                    physics: Physics {
                        mass: ph.mass,
                        inertia: ph.inertia,
                        g: ph.g,
                        max_thrust_n: ph.max_thrust_n,
                    },
                }
            })
            .collect();
        Ok(Options {
            vehicles,
            sitl,
            truth: None,
            stats_every_s: None,
            signing_key: None,
            vehicle_keys: Vec::new(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_sitl_key_names_file_and_field() {
        let v: toml::Value = toml::from_str("physics_hz = 500\nbogus_key = 1").unwrap();
        let e = SitlParams::from_toml(Some(&v), Path::new("x.toml")).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("x.toml") && s.contains("bogus_key"), "{s}");
    }

    #[test]
    fn bad_range_names_field() {
        let v: toml::Value = toml::from_str("loss_rate = 1.5").unwrap();
        let e = SitlParams::from_toml(Some(&v), Path::new("y.toml")).unwrap_err();
        assert!(e.to_string().contains("sitl.loss_rate"), "{e}");
    }

    #[test]
    fn the_face_comes_from_the_vehicle_else_from_the_sitl_table() {
        let text = "[[leader]]\nname = \"l\"\ntrajectory = { kind = \"stationary\", position = [0, 0, 3] }\n\
                    [[vehicle]]\nposition = [0, 0, 3]\nautopilot = \"ardupilot\"\n\
                    [[vehicle]]\nposition = [5, 0, 3]\nautopilot = \"auto\"\n";
        let cfg = swarm_config::from_str(text, Path::new("f.toml")).unwrap();
        let o = Options::from_config(&cfg, 15000, true, false).unwrap();
        use crate::ardupilot::Face;
        assert_eq!(
            (o.vehicles[0].autopilot, o.vehicles[1].autopilot),
            (Face::Ardupilot, Face::Px4)
        );
        let with_table = format!("{text}[sitl]\nautopilot = \"ardupilot\"\n");
        let cfg = swarm_config::from_str(&with_table, Path::new("f.toml")).unwrap();
        let o = Options::from_config(&cfg, 15000, true, false).unwrap();
        assert_eq!(o.vehicles[1].autopilot, Face::Ardupilot);
    }

    #[test]
    fn enu_to_ned_swaps_and_negates() {
        assert_eq!(enu_to_ned([1.0, 2.0, 3.0]), Vector3::new(2.0, 1.0, -3.0));
    }

    #[test]
    fn count_form_uses_config_defaults() {
        let o = Options::from_count(4, 15000, 3, 10.0, 2.0, true, true).unwrap();
        assert_eq!(o.vehicles.len(), 4);
        assert_eq!(o.vehicles[1].sysid, 4);
        assert_eq!(o.vehicles[0].physics.mass, 5.0);
        assert!((o.vehicles[0].physics.max_thrust_n - 98.0).abs() < 1e-9);
        // Vehicle 0 at ENU (10, 0): NED (0, 10).
        assert!((o.vehicles[0].spawn_ned - Vector3::new(0.0, 10.0, 0.0)).norm() < 1e-9);
        assert!((o.vehicles[0].start_ned.z + 2.0).abs() < 1e-12);
        assert_eq!(o.vehicles[0].bind.port(), 0);
    }
}
