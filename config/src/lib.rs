//! Flight and service configuration: the serde types of `configs/*.toml`, shared by `swarmctl`
//! (which re-exports this crate as `swarmctl::config`) and `swarm-sitl` (which needs nothing else
//! of the controller).
//!
//! A file is read into a *raw* form that mirrors the TOML one to one ([`RawConfig`], unknown keys
//! are errors so typos do not pass silently; `raw.rs`), then turned into a *validated* [`Config`] in which
//! every vehicle has its physical parameters, its leader index, its endpoint and its start point
//! resolved. Every error names the file and the field (and the vehicle where there is one).
//!
//! All positions in a config are **ENU metres** in the swarm's common local frame (x east, y north,
//! z up), the frame of the controller and of the paper. The SITL converts spawn points to NED
//! itself, with the conventions of swarmctl's `model::frames`.
//!
//! **Networks.** A MAVLink network (one radio, router or endpoint range) addresses at most 255
//! vehicles by system id. A config may spread its vehicles over several: `[[vehicle]] network =
//! "name"` (default `"default"`) or `[swarm] vehicles_per_network = M` (networks `net0`, `net1`,
//! ... of M vehicles each). A sysid is unique within its network and may repeat across networks;
//! each network holds at most 255 vehicles. A 1,000-vehicle fleet is four networks of 250, each
//! with its own endpoint range (or router) and sysids 1..=250 (`networks.rs`).
//!
//! **Pre-flight checks** (`preflight.rs`): listed start points closer than the flight's
//! separation limit are refused at load, naming both vehicles.
//!
//! The `[sitl]` table belongs to the `swarm-sitl` crate: it is carried here as a raw TOML value and
//! parsed (and validated) there, so one file serves both programs.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};

use serde::Serialize;

mod endpoint;
pub mod geo;
mod networks;
pub mod preflight;
mod raw;
mod signing_key;
pub use endpoint::Endpoint;
pub use geo::{Global, Origin};
use networks::SysidSpaces;
pub use networks::{network_name, DEFAULT_NETWORK};
pub use raw::{
    Autopilot, RandomCube, RawConfig, RawControl, RawGains, RawLeader, RawModel, RawSim, RawSwarm,
    RawVehicle, Trajectory,
};
pub use signing_key::{KeyError, SigningKey};

/// What can go wrong when loading a config. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: {source}")]
    Parse {
        file: PathBuf,
        source: Box<toml::de::Error>,
    },
    #[error("{file}: field `{field}`: {message}")]
    Invalid {
        file: PathBuf,
        field: String,
        message: String,
    },
}

// ------------------------------------------------------------------------------------------------
// Validated form
// ------------------------------------------------------------------------------------------------

/// Physical parameters of one vehicle (SI).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Physical {
    pub mass: f64,
    /// [Ix, Iy, Iz].
    pub inertia: [f64; 3],
    pub g: f64,
    pub max_thrust_n: f64,
    pub min_thrust_n: f64,
}

/// Baumgarte gains as written: the coefficients (β0, β1, β2, β3) or two (ω, ζ) pairs, which the
/// law converts to coefficients (`Baumgarte::from_gains` in swarmctl).
#[derive(Debug, Clone, PartialEq)]
pub enum Gains {
    Beta([f64; 4]),
    Pairs { omega: [f64; 2], zeta: [f64; 2] },
}

#[derive(Debug, Clone)]
pub struct LeaderConfig {
    pub name: String,
    pub trajectory: Trajectory,
    pub start_s: f64,
}

#[derive(Debug, Clone)]
pub struct VehicleConfig {
    /// Position in the config's vehicle list (0-based); the column block of this drone.
    pub index: usize,
    pub name: String,
    /// MAVLink network (a sysid space of its own); `"default"` unless the config says otherwise.
    pub network: String,
    /// MAVLink system id, unique within `network`.
    pub sysid: u8,
    /// Start point of the flight (ENU).
    pub position: [f64; 3],
    /// Ground spawn point (ENU).
    pub spawn: [f64; 3],
    /// Index into [`Config::leaders`].
    pub leader: usize,
    pub endpoint: Option<Endpoint>,
    /// Address the SITL binds for this vehicle.
    pub bind: Option<SocketAddr>,
    pub physical: Physical,
    /// `[[vehicle]] signing_key_file`, read: this vehicle's own MAVLink 2 signing key, which
    /// replaces the global one (`[link]` in swarmctl, `[sitl]` in swarm-sitl) for it.
    pub signing_key: Option<SigningKey>,
    /// `[[vehicle]] autopilot` (default PX4).
    pub autopilot: Autopilot,
}

#[derive(Debug, Clone)]
pub struct ControlConfig {
    pub rate_hz: f64,
    /// α of eq. 12.
    pub alpha: f64,
    pub tracking: Gains,
    pub collision: Gains,
    pub r: [f64; 3],
    pub yaw_damping: Option<f64>,
}

/// A validated configuration.
#[derive(Debug, Clone)]
pub struct Config {
    pub file: PathBuf,
    pub name: String,
    pub dt: f64,
    pub t_end: f64,
    pub control: ControlConfig,
    pub leaders: Vec<LeaderConfig>,
    /// The MAVLink networks the vehicles are on, in order of first appearance.
    pub networks: Vec<String>,
    pub vehicles: Vec<VehicleConfig>,
    /// `[origin]`: the WGS84 point of the local frame's origin ([`geo`]); none by default.
    pub origin: Option<Origin>,
    /// The raw file, for the sections other modules validate themselves
    /// (`collision`, `envelope`, `safety`, `mission`, `gcs`, `link`, `sitl`).
    pub raw: RawConfig,
}

/// Read and validate a config file.
pub fn load(path: impl AsRef<Path>) -> Result<Config, ConfigError> {
    let file = path.as_ref().to_path_buf();
    let text = std::fs::read_to_string(&file).map_err(|source| ConfigError::Io {
        file: file.clone(),
        source,
    })?;
    from_str(&text, &file)
}

/// Parse and validate config text; `file` is used in messages and for the default name.
pub fn from_str(text: &str, file: &Path) -> Result<Config, ConfigError> {
    let raw: RawConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
        file: file.to_path_buf(),
        source: Box::new(e),
    })?;
    validate(raw, file)
}

struct Ctx<'a> {
    file: &'a Path,
}

impl Ctx<'_> {
    fn err(&self, field: impl Into<String>, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_path_buf(),
            field: field.into(),
            message: message.into(),
        }
    }
    fn positive(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number > 0, got {v}")))
        }
    }
    fn finite3(&self, field: &str, v: [f64; 3]) -> Result<[f64; 3], ConfigError> {
        if v.iter().all(|x| x.is_finite()) {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be finite, got {v:?}")))
        }
    }
    fn gains(
        &self,
        field: &str,
        g: &Option<RawGains>,
        default: [f64; 4],
    ) -> Result<Gains, ConfigError> {
        let Some(g) = g else {
            return Ok(Gains::Beta(default));
        };
        match (g.beta, g.omega, g.zeta) {
            (Some(b), None, None) => {
                for (k, v) in b.iter().enumerate() {
                    self.positive(&format!("{field}.beta[{k}]"), *v)?;
                }
                Ok(Gains::Beta(b))
            }
            (None, Some(w), Some(z)) => {
                for k in 0..2 {
                    self.positive(&format!("{field}.omega[{k}]"), w[k])?;
                    self.positive(&format!("{field}.zeta[{k}]"), z[k])?;
                }
                Ok(Gains::Pairs { omega: w, zeta: z })
            }
            _ => Err(self.err(
                field,
                "give either `beta = [b0, b1, b2, b3]` or both `omega = [w1, w2]` and `zeta = [z1, z2]`",
            )),
        }
    }
}

fn validate(raw: RawConfig, file: &Path) -> Result<Config, ConfigError> {
    let cx = Ctx { file };
    let name = raw.name.clone().unwrap_or_else(|| {
        file.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scenario".into())
    });
    let dt = cx.positive("sim.dt", raw.sim.dt.unwrap_or(0.005))?;
    let t_end = cx.positive("sim.t_end", raw.sim.t_end.unwrap_or(20.0))?;
    if let Some(hz) = raw.sim.record_hz {
        cx.positive("sim.record_hz", hz)?;
    }
    if dt > t_end {
        return Err(cx.err(
            "sim.dt",
            format!("dt = {dt} s is longer than t_end = {t_end} s"),
        ));
    }
    let model = ModelDefaults::new(&cx, &raw.model)?;
    let control = validate_control(&cx, &raw.control, model.mass)?;
    let (leaders, leader_index) = validate_leaders(&cx, &raw.leaders)?;

    // Vehicles: listed, or generated by [swarm].
    let generated;
    let raw_vehicles = match &raw.swarm {
        Some(s) => {
            if !raw.vehicles.is_empty() {
                return Err(cx.err(
                    "swarm",
                    "give either [swarm] or [[vehicle]] entries, not both",
                ));
            }
            generated = generate_swarm(&cx, s)?;
            &generated
        }
        None => &raw.vehicles,
    };
    if raw_vehicles.is_empty() {
        return Err(cx.err(
            "vehicle",
            "at least one [[vehicle]] (or a [swarm] table) is required",
        ));
    }
    let find_leader = |name: &Option<String>, field: &str| -> Result<usize, ConfigError> {
        match name {
            None => Ok(0),
            Some(n) => leader_index.get(n).copied().ok_or_else(|| {
                cx.err(
                    field,
                    format!(
                        "no [[leader]] named `{n}` (known: {:?})",
                        raw.leaders.iter().map(|l| &l.name).collect::<Vec<_>>()
                    ),
                )
            }),
        }
    };
    let mut spaces = SysidSpaces::default();
    let mut vehicles = Vec::with_capacity(raw_vehicles.len());
    for (k, v) in raw_vehicles.iter().enumerate() {
        let name = v.name.clone().unwrap_or_else(|| format!("drone{}", k + 1));
        let field = format!("vehicle[{k}] ({name})");
        let network = v.network.as_deref().unwrap_or(DEFAULT_NETWORK);
        let sysid = spaces.claim(&cx, &field, network, v.sysid, &name)?;
        let leader = find_leader(&v.leader, &format!("{field}.leader"))?;
        vehicles.push(validate_vehicle(
            &cx,
            &field,
            v,
            &model,
            VehicleId {
                index: k,
                name,
                network: network.to_string(),
                sysid,
                leader,
            },
        )?);
    }

    preflight::check_starts(&cx, &raw, control.r, &vehicles)?;

    let origin = match &raw.origin {
        Some(o) => Some(o.validate().map_err(|(f, m)| cx.err(f, m))?),
        None => None,
    };
    Ok(Config {
        origin,
        file: file.to_path_buf(),
        name,
        dt,
        t_end,
        control,
        leaders,
        networks: spaces.order,
        vehicles,
        raw,
    })
}

/// The `[model]` table with its defaults applied; each vehicle's [`Physical`] starts from it.
struct ModelDefaults {
    mass: f64,
    inertia: [f64; 3],
    g: f64,
    max_thrust_n: Option<f64>,
    min_thrust_n: Option<f64>,
}

impl ModelDefaults {
    fn new(cx: &Ctx, m: &RawModel) -> Result<Self, ConfigError> {
        let mass = cx.positive("model.mass", m.mass.unwrap_or(5.0))?;
        let inertia = m.inertia.unwrap_or([0.5, 0.5, 1.0]);
        for (k, v) in inertia.iter().enumerate() {
            cx.positive(&format!("model.inertia[{k}]"), *v)?;
        }
        let g = cx.positive("model.g", m.g.unwrap_or(9.8))?;
        Ok(ModelDefaults {
            mass,
            inertia,
            g,
            max_thrust_n: m.max_thrust_n,
            min_thrust_n: m.min_thrust_n,
        })
    }

    /// The physical parameters of a vehicle of mass `m` and inertia `i` (`max` its own thrust
    /// override); `field` prefixes the names in messages (`vehicle[3] (drone4).`).
    fn physical(
        &self,
        cx: &Ctx,
        m: f64,
        i: [f64; 3],
        max: Option<f64>,
        field: &str,
    ) -> Result<Physical, ConfigError> {
        let g = self.g;
        let max_thrust_n = cx.positive(
            &format!("{field}max_thrust_n"),
            max.or(self.max_thrust_n).unwrap_or(2.0 * m * g),
        )?;
        let min_thrust_n = self.min_thrust_n.unwrap_or(0.02 * max_thrust_n);
        if !(min_thrust_n > 0.0 && min_thrust_n < max_thrust_n) {
            return Err(cx.err(
                "model.min_thrust_n",
                format!("must lie in (0, max_thrust_n = {max_thrust_n}), got {min_thrust_n}"),
            ));
        }
        if max_thrust_n <= m * g {
            return Err(cx.err(
                format!("{field}max_thrust_n"),
                format!("{max_thrust_n} N cannot lift {m} kg (m g = {:.2} N)", m * g),
            ));
        }
        Ok(Physical {
            mass: m,
            inertia: i,
            g,
            max_thrust_n,
            min_thrust_n,
        })
    }
}

fn validate_control(cx: &Ctx, c: &RawControl, mass: f64) -> Result<ControlConfig, ConfigError> {
    Ok(ControlConfig {
        rate_hz: cx.positive("control.rate_hz", c.rate_hz.unwrap_or(200.0))?,
        alpha: cx.positive("control.alpha", c.alpha.unwrap_or(mass / 1e4))?,
        tracking: cx.gains(
            "control.tracking",
            &c.tracking,
            [97.409, 125.02, 59.851, 12.667],
        )?,
        collision: cx.gains(
            "control.collision",
            &c.collision,
            [1558.5, 982.3, 233.73, 24.882],
        )?,
        r: {
            let r = c.r.unwrap_or([2.0, 2.0, 2.0]);
            for (k, v) in r.iter().enumerate() {
                cx.positive(&format!("control.r[{k}]"), *v)?;
            }
            r
        },
        yaw_damping: match c.yaw_damping {
            Some(k) => Some(cx.positive("control.yaw_damping", k)?),
            None => None,
        },
    })
}

/// The leaders and their index by name (names are unique).
fn validate_leaders(
    cx: &Ctx,
    raw: &[RawLeader],
) -> Result<(Vec<LeaderConfig>, HashMap<String, usize>), ConfigError> {
    if raw.is_empty() {
        return Err(cx.err("leader", "at least one [[leader]] is required"));
    }
    let mut index = HashMap::new();
    let mut leaders = Vec::with_capacity(raw.len());
    for (k, l) in raw.iter().enumerate() {
        let field = format!("leader[{k}] ({})", l.name);
        if index.insert(l.name.clone(), k).is_some() {
            return Err(cx.err(field, "duplicate leader name"));
        }
        validate_trajectory(cx, &field, &l.trajectory)?;
        let start_s = l.start_s.unwrap_or(0.0);
        if !start_s.is_finite() {
            return Err(cx.err(format!("{field}.start_s"), "must be finite"));
        }
        leaders.push(LeaderConfig {
            name: l.name.clone(),
            trajectory: l.trajectory.clone(),
            start_s,
        });
    }
    Ok((leaders, index))
}

/// The vehicles a `[swarm]` table stands for: `count` random starts in the cube, sysids from
/// `sysid_start`; with `vehicles_per_network = M` the k-th block of M vehicles is network `net{k}`
/// and its sysids start again at `sysid_start`.
fn generate_swarm(cx: &Ctx, s: &RawSwarm) -> Result<Vec<RawVehicle>, ConfigError> {
    if s.count == 0 {
        return Err(cx.err("swarm.count", "must be at least 1"));
    }
    let edge = cx.positive("swarm.random_cube.edge", s.random_cube.edge)?;
    let center = cx.finite3(
        "swarm.random_cube.center",
        s.random_cube.center.unwrap_or([0.0; 3]),
    )?;
    let first = s.sysid_start.unwrap_or(1) as usize;
    if first == 0 {
        return Err(cx.err("swarm.sysid_start", "0 is the broadcast id; use 1..=255"));
    }
    let per_network = match s.vehicles_per_network {
        None => s.count,
        Some(m) if m >= 1 && first + m - 1 <= 255 => m,
        Some(m) => {
            return Err(cx.err(
                "swarm.vehicles_per_network",
                format!(
                    "{m} vehicles from sysid {first} do not fit in 1..=255 (and 0 is no network)"
                ),
            ))
        }
    };
    if first + per_network - 1 > 255 {
        return Err(cx.err(
            "swarm.count",
            format!(
                "{} vehicles from sysid {first} exceed sysid 255; set `vehicles_per_network` \
                 to spread them over MAVLink networks net0, net1, ...",
                s.count
            ),
        ));
    }
    let points = random_cube(s.count, edge, s.random_cube.seed);
    Ok(points
        .into_iter()
        .enumerate()
        .map(|(k, p)| RawVehicle {
            name: None,
            network: s
                .vehicles_per_network
                .map(|_| network_name(k / per_network)),
            sysid: Some((first + k % per_network) as u8),
            position: [p[0] + center[0], p[1] + center[1], p[2] + center[2]],
            spawn: None,
            leader: s.leader.clone(),
            endpoint: None,
            bind: None,
            mass: None,
            inertia: None,
            max_thrust_n: None,
            signing_key_file: None,
            autopilot: None,
        })
        .collect())
}

/// What identifies a vehicle once its network and sysid are resolved.
struct VehicleId {
    index: usize,
    name: String,
    network: String,
    sysid: u8,
    leader: usize,
}

fn validate_vehicle(
    cx: &Ctx,
    field: &str,
    v: &RawVehicle,
    model: &ModelDefaults,
    id: VehicleId,
) -> Result<VehicleConfig, ConfigError> {
    let position = cx.finite3(&format!("{field}.position"), v.position)?;
    let spawn = cx.finite3(
        &format!("{field}.spawn"),
        v.spawn.unwrap_or([position[0], position[1], 0.0]),
    )?;
    let endpoint = match &v.endpoint {
        Some(s) => Some(Endpoint::parse(s).map_err(|m| cx.err(format!("{field}.endpoint"), m))?),
        None => None,
    };
    let bind = match (&v.bind, &endpoint) {
        (Some(s), _) => Some(
            s.parse()
                .map_err(|e| cx.err(format!("{field}.bind"), format!("`{s}`: {e}")))?,
        ),
        (None, Some(Endpoint::UdpOut(a))) => Some(*a),
        _ => None,
    };
    let m = cx.positive(&format!("{field}.mass"), v.mass.unwrap_or(model.mass))?;
    let i = v.inertia.unwrap_or(model.inertia);
    for (kk, x) in i.iter().enumerate() {
        cx.positive(&format!("{field}.inertia[{kk}]"), *x)?;
    }
    let physical = model.physical(cx, m, i, v.max_thrust_n, &format!("{field}."))?;
    let signing_key = match &v.signing_key_file {
        Some(f) => {
            let dir = cx.file.parent().unwrap_or(Path::new(""));
            let key = SigningKey::load(&dir.join(f))
                .map_err(|e| cx.err(format!("{field}.signing_key_file"), e.to_string()))?;
            Some(key)
        }
        None => None,
    };
    Ok(VehicleConfig {
        index: id.index,
        name: id.name,
        network: id.network,
        sysid: id.sysid,
        position,
        spawn,
        leader: id.leader,
        endpoint,
        bind,
        physical,
        signing_key,
        autopilot: v.autopilot.unwrap_or_default(),
    })
}

fn validate_trajectory(cx: &Ctx, field: &str, t: &Trajectory) -> Result<(), ConfigError> {
    match t {
        Trajectory::Stationary { position } => {
            cx.finite3(&format!("{field}.trajectory.position"), *position)?;
        }
        Trajectory::Spiral {
            start,
            end,
            turns,
            duration,
        } => {
            cx.finite3(&format!("{field}.trajectory.start"), *start)?;
            cx.finite3(&format!("{field}.trajectory.end"), *end)?;
            if !turns.is_finite() {
                return Err(cx.err(format!("{field}.trajectory.turns"), "must be finite"));
            }
            cx.positive(&format!("{field}.trajectory.duration"), *duration)?;
        }
        Trajectory::Waypoints {
            points,
            speed,
            accel,
            hold,
        } => {
            if points.is_empty() {
                return Err(cx.err(
                    format!("{field}.trajectory.points"),
                    "needs at least one point",
                ));
            }
            for (k, p) in points.iter().enumerate() {
                cx.finite3(&format!("{field}.trajectory.points[{k}]"), *p)?;
            }
            cx.positive(&format!("{field}.trajectory.speed"), *speed)?;
            cx.positive(&format!("{field}.trajectory.accel"), *accel)?;
            if !(hold.is_finite() && *hold >= 0.0) {
                return Err(cx.err(format!("{field}.trajectory.hold"), "must be >= 0"));
            }
        }
        Trajectory::Hold => {}
    }
    Ok(())
}

/// `n` points uniform in a cube of edge `edge` centred at the origin, from a seeded ChaCha8 stream.
pub fn random_cube(n: usize, edge: f64, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut p = [0.0; 3];
            for x in &mut p {
                *x = (rng.gen::<f64>() - 0.5) * edge;
            }
            p
        })
        .collect()
}

#[cfg(test)]
mod tests;
