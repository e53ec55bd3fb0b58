//! The service's sections of a config: `[mission]`, `[safety]`, `[link]`, `[gcs]`.
//!
//! They are carried raw by [`crate::config::RawConfig`] and validated here, with the same rules:
//! unknown keys are errors, and every error names the file and the field. The pre-flight checks
//! of endpoints and geofence are [`preflight`]'s.

pub mod preflight;

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use crate::config::{Config, ConfigError, SigningKey};

/// `[mission]`: how the swarm is brought up and down around the leaders' flight.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mission {
    /// Climb from the spawn point to the flight's start point: speed (m/s). Default 1.5.
    pub takeoff_speed: f64,
    /// ... and acceleration limit (m/s²). Default 1.5.
    pub takeoff_accel: f64,
    /// The leaders start once every vehicle is within this of its start point (m). Default 0.15.
    pub start_tolerance_m: f64,
    /// ... or at the latest this long after take-off ends (s). Default 10.
    pub start_timeout_s: f64,
    /// How long the leaders fly (s). Default: `[sim] t_end`.
    pub duration_s: Option<f64>,
    /// Land at the end (true) or hold until Ctrl-C (false). Default true.
    pub land: bool,
    /// Descend to this height above the ground before commanding NAV_LAND (m). Default 0.6.
    pub land_approach_height_m: f64,
    /// How long to wait for every vehicle to be landed and disarmed (s). Default 30.
    pub land_timeout_s: f64,
    /// Wait on the ground for the GCS (MAV_CMD_COMPONENT_ARM_DISARM / MAV_CMD_NAV_TAKEOFF) instead
    /// of flying the configured mission; the flight then lasts until MAV_CMD_NAV_LAND (or
    /// Ctrl-C), and `duration_s`/`land` are not used. Every leader starts as a hold at its
    /// vehicle's take-off point. Default false.
    pub wait_for_gcs: bool,
}

impl Default for Mission {
    fn default() -> Self {
        Mission {
            takeoff_speed: 1.5,
            takeoff_accel: 1.5,
            start_tolerance_m: 0.15,
            start_timeout_s: 10.0,
            duration_s: None,
            land: true,
            land_approach_height_m: 0.6,
            land_timeout_s: 30.0,
            wait_for_gcs: false,
        }
    }
}

/// `[safety]`: limits the service enforces on top of the law.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Safety {
    /// ENU box (m) every vehicle must stay in; leaving it lands that vehicle. Default: none.
    pub geofence_min: Option<[f64; 3]>,
    pub geofence_max: Option<[f64; 3]>,
    /// A vehicle silent this long is marked lost (s). Default 0.5.
    pub link_loss_timeout_s: f64,
    /// Tilt above which a warning is logged (deg). Default 70.
    pub warn_tilt_deg: f64,
    /// Minimum separation the flight must keep (m), reported in the summary. Default: none.
    pub safety_distance_m: Option<f64>,
}

impl Default for Safety {
    fn default() -> Self {
        Safety {
            geofence_min: None,
            geofence_max: None,
            link_loss_timeout_s: 0.5,
            warn_tilt_deg: 70.0,
            safety_distance_m: None,
        }
    }
}

/// `[link]`: MAVLink and the vehicles' inner loops.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Link {
    /// swarmctl's own system id. Default 250.
    pub own_sysid: u8,
    /// swarmctl's own component id on vehicle links. Default 190.
    pub own_compid: u8,
    /// Wait this long for each vehicle's first heartbeat (s). Default 5.
    pub heartbeat_timeout_s: f64,
    /// Total limit of one start-up step (heartbeat, first state, OFFBOARD, arm; also NAV_LAND)
    /// for a vehicle that missed its window but still sends valid frames (s). Default 20.
    pub startup_timeout_s: f64,
    /// Position/attitude telemetry rate requested from every vehicle (Hz). Default 100.
    pub telemetry_hz: f64,
    /// Bandwidth of the vehicles' rate loop (rad/s) for the setpoint lead; 0 = rate feed-forward.
    /// Default 25.
    pub rate_bandwidth: f64,
    /// Thrust time constant (s). Default 0.02.
    pub motor_tau_s: f64,
    /// Disturbance-observer bandwidth (rad/s); 0 disables it. Default 3.
    pub observer_bandwidth: f64,
    /// Known one-way link latency added to every sample's age (s). Default 0.
    pub latency_s: f64,
    /// MAVLink 2 signing key of every vehicle link (see [`SigningKey`] for the file format;
    /// relative to the config file's directory). With it, swarmctl signs every frame it sends a
    /// vehicle and accepts only correctly signed, fresh frames. Default none (unsigned).
    pub signing_key_file: Option<PathBuf>,
    /// The key read from `signing_key_file` by [`ServiceSettings::from_config`].
    #[serde(skip)]
    pub signing_key: Option<SigningKey>,
}

impl Default for Link {
    fn default() -> Self {
        Link {
            own_sysid: 250,
            own_compid: 190,
            heartbeat_timeout_s: 5.0,
            startup_timeout_s: 20.0,
            telemetry_hz: 100.0,
            rate_bandwidth: 25.0,
            motor_tau_s: 0.02,
            observer_bandwidth: 3.0,
            latency_s: 0.0,
            signing_key_file: None,
            signing_key: None,
        }
    }
}

impl Link {
    pub fn heartbeat_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.heartbeat_timeout_s)
    }

    pub fn startup_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.startup_timeout_s)
    }
}

/// `[gcs]`: the ground-station face (see [`crate::service::gcs`]).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Gcs {
    /// Open the GCS endpoint at all. Default true.
    pub enabled: bool,
    /// `udpout:HOST:PORT` (send to a listening GCS, the default `udpout:127.0.0.1:14550`) or
    /// `udpin:HOST:PORT` (listen; answer whoever spoke last).
    pub endpoint: String,
    /// Component id of swarmctl itself (swarm commands, status). Default 191
    /// (MAV_COMP_ID_ONBOARD_COMPUTER). The system id is `[link] own_sysid`.
    pub compid: u8,
    /// Leader k is the k-th of MAVLink's private component ids (25..=99, 68 skipped) from this
    /// one on ([`crate::service::gcs::ids`]). Default 25.
    pub leader_compid_base: u8,
    /// Rate at which each vehicle's telemetry is forwarded (Hz, at most one sample of each kind
    /// per period: the newest). 0 = every sample as it arrives. Default 25.
    pub forward_hz: f64,
    /// Rate of each leader's LOCAL_POSITION_NED (Hz). Default 10.
    pub leader_position_hz: f64,
    /// Speed and acceleration limits of the transitions planned for GCS set-points and
    /// waypoints (m/s, m/s²). Defaults 2.0 and 1.5.
    pub speed: f64,
    pub accel: f64,
    /// Set-points and waypoints lower than this above the leader's vehicles' ground (spawn)
    /// height are rejected (m). Default 0.5.
    pub min_height_m: f64,
    /// Set-points farther than this from the origin are rejected (m); the geofence, when
    /// configured, applies too. Default 1000.
    pub max_range_m: f64,
    /// Most waypoints of one uploaded mission. Default 500.
    pub max_mission_items: u16,
    /// MAVLink 2 signing key of the GCS link (as `[link] signing_key_file`). With it, swarmctl
    /// signs every frame it sends the GCS (relayed telemetry included) and acts only on correctly
    /// signed, fresh frames. Default none (unsigned).
    pub signing_key_file: Option<PathBuf>,
    /// The key read from `signing_key_file` by [`ServiceSettings::from_config`].
    #[serde(skip)]
    pub signing_key: Option<SigningKey>,
    /// System ids that may command the swarm (commands, set-points, mission uploads); frames
    /// of others are ignored and counted. Mission downloads stay open. Default: every sysid.
    pub allowed_sysids: Option<Vec<u8>>,
}

impl Default for Gcs {
    fn default() -> Self {
        Gcs {
            enabled: true,
            endpoint: "udpout:127.0.0.1:14550".into(),
            compid: 191,
            leader_compid_base: crate::service::gcs::ids::PRIVATE_FIRST,
            forward_hz: 25.0,
            leader_position_hz: 10.0,
            speed: 2.0,
            accel: 1.5,
            min_height_m: 0.5,
            max_range_m: 1000.0,
            max_mission_items: 500,
            signing_key_file: None,
            signing_key: None,
            allowed_sysids: None,
        }
    }
}

/// All service settings of one config.
#[derive(Debug, Clone)]
pub struct ServiceSettings {
    pub mission: Mission,
    pub safety: Safety,
    pub link: Link,
    pub gcs: Gcs,
    /// `[gcs] endpoint`, parsed.
    pub gcs_endpoint: crate::config::Endpoint,
}

impl Default for ServiceSettings {
    fn default() -> Self {
        let gcs = Gcs::default();
        let gcs_endpoint =
            crate::config::Endpoint::parse(&gcs.endpoint).expect("the default GCS endpoint parses");
        ServiceSettings {
            mission: Mission::default(),
            safety: Safety::default(),
            link: Link::default(),
            gcs,
            gcs_endpoint,
        }
    }
}

fn section<T: for<'de> Deserialize<'de> + Default>(
    file: &Path,
    name: &str,
    v: &Option<toml::Value>,
) -> Result<T, ConfigError> {
    match v {
        None => Ok(T::default()),
        Some(v) => v
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Invalid {
                file: file.to_path_buf(),
                field: name.to_string(),
                message: e.message().to_string(),
            }),
    }
}

/// `[safety]` of `c` alone, validated: what `swarmctl sim` and `sweep` judge a flight by (they
/// need no endpoints, unlike [`ServiceSettings::from_config`]).
pub fn safety_of(c: &Config) -> Result<Safety, ConfigError> {
    let bad = |field: &str, message: String| ConfigError::Invalid {
        file: c.file.clone(),
        field: field.into(),
        message,
    };
    let s: Safety = section(&c.file, "safety", &c.raw.safety)?;
    if !(s.link_loss_timeout_s.is_finite() && s.link_loss_timeout_s > 0.0) {
        return Err(bad(
            "safety.link_loss_timeout_s",
            format!("must be > 0, got {}", s.link_loss_timeout_s),
        ));
    }
    if let Some(d) = s.safety_distance_m.filter(|d| !(d.is_finite() && *d > 0.0)) {
        return Err(bad(
            "safety.safety_distance_m",
            format!("must be > 0, got {d}"),
        ));
    }
    if let (Some(lo), Some(hi)) = (s.geofence_min, s.geofence_max) {
        if (0..3).any(|a| lo[a] >= hi[a]) {
            return Err(bad(
                "safety.geofence_min",
                format!("{lo:?} is not below geofence_max {hi:?}"),
            ));
        }
    }
    Ok(s)
}

/// Read the key file of `field` (relative to the config file's directory); the message names
/// the key file, and the field names the config key.
fn load_key(
    config_file: &Path,
    field: &str,
    file: &Option<PathBuf>,
) -> Result<Option<SigningKey>, ConfigError> {
    let Some(file) = file else {
        return Ok(None);
    };
    let dir = config_file.parent().unwrap_or(Path::new(""));
    SigningKey::load(&dir.join(file))
        .map(Some)
        .map_err(|e| ConfigError::Invalid {
            file: config_file.to_path_buf(),
            field: field.into(),
            message: e.to_string(),
        })
}

/// `allowed_sysids`: not empty (that would lock every GCS out), no broadcast id.
fn check_sysid_list(ids: &Option<Vec<u8>>) -> Result<(), String> {
    match ids {
        Some(v) if v.is_empty() => {
            Err("an empty list would refuse every GCS; leave the key out to allow all".into())
        }
        Some(v) if v.contains(&0) => Err("0 is the broadcast id, not a sender".into()),
        _ => Ok(()),
    }
}

impl ServiceSettings {
    pub fn from_config(c: &Config) -> Result<Self, ConfigError> {
        let bad = |field: &str, message: String| ConfigError::Invalid {
            file: c.file.clone(),
            field: field.into(),
            message,
        };
        let mut gcs: Gcs = section(&c.file, "gcs", &c.raw.gcs)?;
        let gcs_endpoint =
            crate::config::Endpoint::parse(&gcs.endpoint).map_err(|m| bad("gcs.endpoint", m))?;
        if !gcs_endpoint.is_udp() {
            let m = format!("`{gcs_endpoint}`: the GCS face speaks UDP only (udpin: or udpout:)");
            return Err(bad("gcs.endpoint", m));
        }
        let mut link: Link = section(&c.file, "link", &c.raw.link)?;
        gcs.signing_key = load_key(&c.file, "gcs.signing_key_file", &gcs.signing_key_file)?;
        link.signing_key = load_key(&c.file, "link.signing_key_file", &link.signing_key_file)?;
        check_sysid_list(&gcs.allowed_sysids).map_err(|m| bad("gcs.allowed_sysids", m))?;
        let s = ServiceSettings {
            mission: section(&c.file, "mission", &c.raw.mission)?,
            safety: safety_of(c)?,
            link,
            gcs,
            gcs_endpoint,
        };
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be > 0, got {v}")))
            }
        };
        pos("mission.takeoff_speed", s.mission.takeoff_speed)?;
        pos("mission.takeoff_accel", s.mission.takeoff_accel)?;
        pos("mission.start_tolerance_m", s.mission.start_tolerance_m)?;
        pos("mission.land_timeout_s", s.mission.land_timeout_s)?;
        pos("link.heartbeat_timeout_s", s.link.heartbeat_timeout_s)?;
        if !(s.link.startup_timeout_s.is_finite()
            && s.link.startup_timeout_s >= s.link.heartbeat_timeout_s)
        {
            return Err(bad(
                "link.startup_timeout_s",
                format!(
                    "must be >= link.heartbeat_timeout_s ({}), got {}",
                    s.link.heartbeat_timeout_s, s.link.startup_timeout_s
                ),
            ));
        }
        pos("link.telemetry_hz", s.link.telemetry_hz)?;
        pos("gcs.speed", s.gcs.speed)?;
        pos("gcs.accel", s.gcs.accel)?;
        pos("gcs.max_range_m", s.gcs.max_range_m)?;
        pos("gcs.leader_position_hz", s.gcs.leader_position_hz)?;
        if !(s.gcs.forward_hz.is_finite() && s.gcs.forward_hz >= 0.0) {
            return Err(bad(
                "gcs.forward_hz",
                format!("must be >= 0, got {}", s.gcs.forward_hz),
            ));
        }
        if !s.gcs.min_height_m.is_finite() {
            return Err(bad("gcs.min_height_m", "must be finite".into()));
        }
        if s.gcs.compid == 0 {
            return Err(bad("gcs.compid", "0 is the broadcast id".into()));
        }
        crate::service::gcs::ids::check_base(s.gcs.leader_compid_base)
            .map_err(|m| bad("gcs.leader_compid_base", m))?;
        if s.link.own_sysid == 0 {
            return Err(bad("link.own_sysid", "0 is the broadcast id".into()));
        }
        if let Some(v) = c.vehicles.iter().find(|v| v.sysid == s.link.own_sysid) {
            return Err(bad(
                "link.own_sysid",
                format!("{} is also vehicle `{}`'s sysid", s.link.own_sysid, v.name),
            ));
        }
        if let Some(v) = c.vehicles.iter().find(|v| v.endpoint.is_none()) {
            return Err(bad(
                &format!("vehicle[{}] ({}).endpoint", v.index, v.name),
                "`swarmctl run` needs an endpoint for every vehicle".into(),
            ));
        }
        preflight::check_endpoints(c)?;
        if let (Some(lo), Some(hi)) = (s.safety.geofence_min, s.safety.geofence_max) {
            preflight::check_geofence(c, lo, hi)?;
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// missions-sitl.toml with `lines` added to its `[gcs]` table, as if it lived in `dir`.
    fn with_gcs(dir: &Path, lines: &str) -> Result<ServiceSettings, ConfigError> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("configs/missions-sitl.toml")).unwrap();
        let text = text.replacen("[gcs]\n", &format!("[gcs]\n{lines}"), 1);
        let cfg = crate::config::from_str(&text, &dir.join("c.toml")).unwrap();
        ServiceSettings::from_config(&cfg)
    }

    #[test]
    fn signing_keys_are_read_relative_to_the_config_and_errors_name_both_files() {
        let dir = std::env::temp_dir().join(format!("swarm-settings-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let key = dir.join("k.hex");
        std::fs::write(&key, "ab".repeat(32)).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        let s = with_gcs(&dir, "signing_key_file = \"k.hex\"\n").unwrap();
        assert_eq!(s.gcs.signing_key.unwrap().secret(), [0xab; 32]);
        assert!(s.link.signing_key.is_none());

        let e = with_gcs(&dir, "signing_key_file = \"nope.key\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c.toml") && e.contains("gcs.signing_key_file") && e.contains("nope.key"),
            "{e}"
        );
    }

    #[test]
    fn allowed_sysids_must_name_senders() {
        let dir = std::env::temp_dir();
        let s = with_gcs(&dir, "allowed_sysids = [255, 7]\n").unwrap();
        assert_eq!(s.gcs.allowed_sysids, Some(vec![255, 7]));
        assert_eq!(with_gcs(&dir, "").unwrap().gcs.allowed_sysids, None);
        for bad in ["allowed_sysids = []\n", "allowed_sysids = [0, 255]\n"] {
            let e = with_gcs(&dir, bad).unwrap_err().to_string();
            assert!(e.contains("gcs.allowed_sysids"), "{e}");
        }
    }
}
