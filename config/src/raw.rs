//! The raw form of a config file: serde types that mirror the TOML one to one (unknown keys are
//! errors, so typos do not pass silently).

use serde::{Deserialize, Serialize};

/// The file as written. See `configs/` for annotated examples.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    /// Scenario name (default: the file stem).
    pub name: Option<String>,
    #[serde(default)]
    pub sim: RawSim,
    /// Physical defaults for every vehicle (each `[[vehicle]]` may override).
    #[serde(default)]
    pub model: RawModel,
    #[serde(default)]
    pub control: RawControl,
    /// Safe-mode collision settings (parsed by the law); absent = the paper's cuboid rows.
    pub collision: Option<toml::Value>,
    /// Flight-envelope rows (safe mode); absent = none.
    pub envelope: Option<toml::Value>,
    /// Generated swarm: `count` vehicles assigned to one leader, random start positions.
    pub swarm: Option<RawSwarm>,
    #[serde(default, rename = "leader")]
    pub leaders: Vec<RawLeader>,
    #[serde(default, rename = "vehicle")]
    pub vehicles: Vec<RawVehicle>,
    /// Service settings (`swarmctl run`).
    pub safety: Option<toml::Value>,
    pub mission: Option<toml::Value>,
    pub gcs: Option<toml::Value>,
    pub link: Option<toml::Value>,
    /// Plant options of swarm-sitl, parsed by that crate.
    pub sitl: Option<toml::Value>,
    /// WGS84 point of the local frame's origin (`lat`, `lon`, `alt`).
    pub origin: Option<crate::geo::RawOrigin>,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSim {
    /// Integration and control step of `swarmctl sim` (s). Default 0.005.
    pub dt: Option<f64>,
    /// Simulated duration (s). Default 20.
    pub t_end: Option<f64>,
    /// Rows `swarmctl sim` writes to its tables per simulated second (`--record-hz` overrides
    /// it). Default: every tick up to 100,000 drone rows per simulated second, fewer beyond.
    pub record_hz: Option<f64>,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawModel {
    /// kg. Default 5 (the paper).
    pub mass: Option<f64>,
    /// [Ix, Iy, Iz] kg·m². Default [0.5, 0.5, 1].
    pub inertia: Option<[f64; 3]>,
    /// m/s². Default 9.8 (the paper).
    pub g: Option<f64>,
    /// Thrust at normalized thrust 1 (N). Default 2 m g.
    pub max_thrust_n: Option<f64>,
    /// Lowest thrust the law may command (keeps B invertible), N. Default 0.02 max_thrust_n.
    pub min_thrust_n: Option<f64>,
}

/// Baumgarte gains: either the coefficients or two (ω, ζ) pairs (eq. 8-10).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawGains {
    /// (β0, β1, β2, β3).
    pub beta: Option<[f64; 4]>,
    /// (ω1, ω2) rad/s.
    pub omega: Option<[f64; 2]>,
    /// (ζ1, ζ2).
    pub zeta: Option<[f64; 2]>,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawControl {
    /// Control rate of the service (Hz). Default 200.
    pub rate_hz: Option<f64>,
    /// Regularization α of eq. 12. Default mass / 10⁴.
    pub alpha: Option<f64>,
    /// Tracking gains β^t (eq. 26).
    pub tracking: Option<RawGains>,
    /// Collision gains β^c (eq. 26).
    pub collision: Option<RawGains>,
    /// Cuboid edge lengths r (eq. 23), m. Default [2, 2, 2].
    pub r: Option<[f64; 3]>,
    /// Optional yaw-rate damping row `ṙ = -k r` (1/s); absent = yaw free as in the paper.
    pub yaw_damping: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSwarm {
    pub count: usize,
    /// Leader every generated vehicle tracks (default: the first).
    pub leader: Option<String>,
    pub random_cube: RandomCube,
    /// First MAVLink system id (default 1); with `vehicles_per_network`, of every network.
    pub sysid_start: Option<u8>,
    /// Spread the vehicles over MAVLink networks of this many vehicles each (at most 255):
    /// vehicles 0..M are network `net0`, M..2M `net1`, ..., sysids restarting at `sysid_start`
    /// in each. Absent: every vehicle is on network `default`.
    pub vehicles_per_network: Option<usize>,
}

/// Start positions uniform in an axis-aligned cube centred at `center` (default origin).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RandomCube {
    pub edge: f64,
    pub seed: u64,
    pub center: Option<[f64; 3]>,
}

/// A virtual leader (eq. 22).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLeader {
    pub name: String,
    pub trajectory: Trajectory,
    /// Time shift of the trajectory (s): it is evaluated at `t - start_s`.
    pub start_s: Option<f64>,
}

/// Leader trajectories; each gives position and four continuous derivatives.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Trajectory {
    /// A fixed point.
    Stationary { position: [f64; 3] },
    /// The paper's conical spiral (§IV-1) from `start` to `end` in `duration` s, `turns` turns.
    Spiral {
        #[serde(default)]
        start: [f64; 3],
        end: [f64; 3],
        #[serde(default = "default_turns")]
        turns: f64,
        #[serde(default = "default_spiral_duration")]
        duration: f64,
    },
    /// Waypoints joined by rest-to-rest segments with 4 continuous derivatives.
    Waypoints {
        points: Vec<[f64; 3]>,
        /// Speed limit (m/s) used to time each segment.
        #[serde(default = "default_speed")]
        speed: f64,
        /// Acceleration limit (m/s²) used to time each segment.
        #[serde(default = "default_accel")]
        accel: f64,
        /// Hold time at each waypoint (s).
        #[serde(default)]
        hold: f64,
    },
    /// Keep the vehicle's take-off point (service only; resolved at run time).
    Hold,
}

fn default_turns() -> f64 {
    1.5
}
fn default_spiral_duration() -> f64 {
    12.0
}
fn default_speed() -> f64 {
    2.0
}
fn default_accel() -> f64 {
    2.0
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawVehicle {
    pub name: Option<String>,
    /// MAVLink network the vehicle is on (default `"default"`): a sysid space of its own.
    pub network: Option<String>,
    /// MAVLink system id, unique within its network (default: 1 + the vehicle's position among
    /// its network's vehicles in this list).
    pub sysid: Option<u8>,
    /// Start point of the flight (ENU, m).
    pub position: [f64; 3],
    /// Where the vehicle stands before take-off (ENU, m); default: `position` with z = 0.
    pub spawn: Option<[f64; 3]>,
    /// Name of the leader it tracks (default: the first leader).
    pub leader: Option<String>,
    /// rust-mavlink address: `udpout:HOST:PORT` (we send to the vehicle) or `udpin:HOST:PORT`.
    pub endpoint: Option<String>,
    /// Address the SITL binds for this vehicle (default: the `udpout` endpoint's address).
    pub bind: Option<String>,
    pub mass: Option<f64>,
    pub inertia: Option<[f64; 3]>,
    pub max_thrust_n: Option<f64>,
    /// This vehicle's MAVLink 2 signing key file (relative to the config; the forms of
    /// [`crate::SigningKey`]): overrides `[link]` and `[sitl] signing_key_file` for it.
    pub signing_key_file: Option<String>,
    /// The vehicle's autopilot, which decides the MAVLink face swarmctl speaks to it (modes,
    /// commands, thrust meaning): `"px4"` (default), `"ardupilot"` (ArduCopter), or `"auto"`
    /// (from the autopilot field of its first HEARTBEAT).
    pub autopilot: Option<Autopilot>,
}

/// `[[vehicle]] autopilot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Autopilot {
    /// PX4: OFFBOARD, AUTO.LAND, normalised thrust.
    #[default]
    Px4,
    /// ArduCopter: GUIDED, LAND, thrust once `GUID_OPTIONS` bit 3 is set.
    Ardupilot,
    /// Whichever the vehicle's first HEARTBEAT names (PX4 or ArduPilotMega).
    Auto,
}

impl Autopilot {
    /// The config spelling.
    pub fn name(self) -> &'static str {
        match self {
            Autopilot::Px4 => "px4",
            Autopilot::Ardupilot => "ardupilot",
            Autopilot::Auto => "auto",
        }
    }
}
