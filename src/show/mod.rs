//! `swarmctl show`: write a drone-show transition config.
//!
//! `n` drones stand on a square grid (`spacing` m, row-major, `ceil(√n)` per row, centred on the
//! origin) at `height` m. Each has a leader of its own (`kind = "waypoints"`, `hold = 0`) from its
//! grid point to a slot of the same grid `rise` m higher, rest to rest within `speed` and `accel`,
//! ending with a vertical `approach` leg into the slot from the start grid's side (by default
//! 3 d_safe = 4.5 m, at most 60 % of the rise): in transit a drone then stays that far below (or
//! above) the slot layer, so it does not push drones that have already arrived. Measured on the
//! 1000-drone random show, the worst drone off its slot at its deadline (1.5 × its arrival + 10 s;
//! 5 cm is late): straight paths (`--approach 0`) left 80 drones late (up to 0.78 m) on seed 0;
//! on seed 1 a 3 m approach left one 0.118 m off, 4.5 m 0.045 m, 6 m 0.032 m. A longer leg
//! squeezes the transit into a thinner layer: at 5 m/s, 100 drones, 6 m let seeds 8 and 9 come
//! to 1.458 and 1.453 m (d_safe 1.5 m); 4.5 m keeps 1.4989 m or more on seeds 0-9.
//! Timing ([`Timing`]): by default (`sync`) each path is its fastest one stretched in time so
//! that every drone arrives with the slowest; with `fastest` the drones with near slots arrive
//! first and wait in the slot layer while the rest cross below, and at 5 m/s in the 1000-drone
//! random show the crossing traffic pushed 4-15 of them per seed 0.67-0.75 m off their slots at
//! their deadlines, where `sync` left none (seeds 0-9).
//!
//! Slots are assigned
//! - `random`: a seeded ChaCha8 shuffle, so a seed always gives the same file;
//! - `optimal`: the least total squared distance (Hungarian method, [`assign::hungarian`]). On a
//!   grid rising in place that is every drone straight up; it is solved, not assumed.
//!
//! The model, gains, `[collision]` (`model = "sphere"`, `d_safe = 1.5`, nothing else) and
//! `[envelope]` (`thrust_mg = [0.3, 2.0]`, `tilt_max_deg = 35`) are those of
//! `configs/sitl-swarm-100.toml`; `dt = 0.005` s and `t_end` = the last leader's arrival + 15 s.
//!
//! `sitl` adds a `udpout` endpoint per drone and the `[mission]`, `[link]` and `[sitl]` tables of
//! `sitl-swarm-100`. Above `per_network` drones the fleet is split into MAVLink networks `net0`,
//! `net1`, ... of `per_network` drones each, sysids 1, 2, ... in each; the drone with sysid `s`
//! on network `j` listens on port `base_port + 1000 j + s − 1`.

pub mod assign;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::config::{network_name, LeaderConfig, Trajectory};
use crate::leader::{Leader, LeaderError};

/// How drones get their slots.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Assign {
    /// A seeded random permutation.
    Random,
    /// The least total squared distance.
    Optimal,
}

/// When the drones arrive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Timing {
    /// Every drone at `speed` and `accel`: the nearest slots are reached first.
    Fastest,
    /// Every drone arrives with the slowest: each path is the fastest one slowed down in time
    /// (speed × s, acceleration × s², s = its own duration / the longest), as show designers
    /// time a transition. Drones that would arrive early do not wait in the slot layer while
    /// the rest of the swarm still crosses below them.
    Sync,
}

/// What to generate: the flags of `swarmctl show` (defaults [`ShowOptions::DEFAULT`]).
#[derive(Debug, Clone, Copy, PartialEq, clap::Args)]
pub struct ShowOptions {
    /// Number of drones.
    #[arg(long, default_value_t = Self::DEFAULT.n)]
    pub n: usize,
    /// Grid spacing (m).
    #[arg(long, default_value_t = Self::DEFAULT.spacing)]
    pub spacing: f64,
    /// Height of the start grid (m).
    #[arg(long, default_value_t = Self::DEFAULT.height)]
    pub height: f64,
    /// Height of the slot grid above the start grid (m).
    #[arg(long, default_value_t = Self::DEFAULT.rise, allow_hyphen_values = true)]
    pub rise: f64,
    /// Leader speed limit (m/s).
    #[arg(long, default_value_t = Self::DEFAULT.speed)]
    pub speed: f64,
    /// Leader acceleration limit (m/s²).
    #[arg(long, default_value_t = Self::DEFAULT.accel)]
    pub accel: f64,
    /// Final approach (m): each path ends with a vertical leg of this length into its slot, from
    /// the start grid's side, so traffic in transit keeps this far from the slot layer and does not
    /// push drones that have arrived [default: 3 d_safe = 4.5 m, at most 60 % of the rise]. 0 flies
    /// straight to the slot.
    #[arg(long)]
    pub approach: Option<f64>,
    /// Seed of the random assignment.
    #[arg(long, default_value_t = Self::DEFAULT.seed)]
    pub seed: u64,
    /// random: seeded shuffle; optimal: least total squared distance (Hungarian method).
    #[arg(long, value_enum, default_value_t = Self::DEFAULT.assign)]
    pub assign: Assign,
    /// sync: every drone arrives with the slowest (its path slowed in time); fastest: every drone
    /// at --speed/--accel, the nearest slots first.
    #[arg(long, value_enum, default_value_t = Self::DEFAULT.timing)]
    pub timing: Timing,
    /// Add udpout endpoints and the `[mission]`, `[link]` and `[sitl]` tables (for `demo` / `run`).
    #[arg(long)]
    pub sitl: bool,
    /// Drones per MAVLink network (1..=255): above it, networks net0, net1, ... (sysids restart).
    #[arg(long, default_value_t = Self::DEFAULT.per_network)]
    pub per_network: usize,
    /// SITL port of network 0's sysid 1; sysid s of network j gets base + 1000 j + s - 1.
    #[arg(long, default_value_t = Self::DEFAULT.base_port)]
    pub base_port: u16,
}

impl ShowOptions {
    /// The defaults of `swarmctl show`.
    pub const DEFAULT: ShowOptions = ShowOptions {
        n: 100,
        spacing: 3.0,
        height: 10.0,
        rise: 10.0,
        speed: 3.0,
        accel: 1.5,
        approach: None,
        seed: 0,
        assign: Assign::Random,
        timing: Timing::Sync,
        sitl: false,
        per_network: 250,
        base_port: 15001,
    };

    /// The defaults with `n` drones.
    pub fn new(n: usize) -> Self {
        ShowOptions { n, ..Self::DEFAULT }
    }

    /// The approach leg (m): as given, or 3 d_safe capped at 60 % of the rise.
    pub fn approach_m(&self) -> f64 {
        self.approach
            .unwrap_or_else(|| (APPROACH_D_SAFE * D_SAFE).min(APPROACH_MAX_RISE * self.rise.abs()))
    }
}

/// Why a show could not be generated; each names the flag at fault.
#[derive(Debug, thiserror::Error)]
pub enum ShowError {
    #[error("--{flag}: {message}")]
    Invalid { flag: &'static str, message: String },
    #[error(transparent)]
    Leader(#[from] LeaderError),
    #[error("{file}: cannot write: {source}")]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
}

/// Seconds every drone holds its slot after the last leader arrives.
pub const SETTLE_S: f64 = 15.0;

/// `d_safe` of the written `[collision]` (m).
pub const D_SAFE: f64 = 1.5;
/// The default approach leg in units of `d_safe`, and at most this fraction of the rise.
pub const APPROACH_D_SAFE: f64 = 3.0;
pub const APPROACH_MAX_RISE: f64 = 0.6;

/// The gains and model of `configs/sitl-swarm-100.toml`, with its safe-mode sections reduced to
/// what a new user writes.
const MODEL_AND_LAW: &str = r#"[model]
mass = 1.5
g = 9.81
inertia = [0.03, 0.03, 0.05]
max_thrust_n = 36.0

[control]
rate_hz = 100.0
alpha = 1.5e-4
tracking = { omega = [2.0, 2.5], zeta = [1.0, 1.0] }
collision = { omega = [3.0, 3.5], zeta = [1.0, 1.0] }
r = [1.5, 1.5, 1.5]
yaw_damping = 2.0

[collision]
model = "sphere"
d_safe = 1.5

[envelope]
thrust_mg = [0.3, 2.0]
tilt_max_deg = 35.0
"#;

/// The service tables of `configs/sitl-swarm-100.toml`.
const SERVICE: &str = r#"
[mission]
takeoff_speed = 1.0
takeoff_accel = 1.0
land = true

[link]
rate_bandwidth = 20.0
telemetry_hz = 50.0
heartbeat_timeout_s = 10.0

[sitl]
telemetry_hz = 50.0
"#;

fn invalid(flag: &'static str, message: impl Into<String>) -> ShowError {
    ShowError::Invalid {
        flag,
        message: message.into(),
    }
}

fn check(o: &ShowOptions) -> Result<(), ShowError> {
    if o.n == 0 {
        return Err(invalid("n", "must be at least 1"));
    }
    let positive = [
        ("spacing", o.spacing),
        ("height", o.height),
        ("speed", o.speed),
        ("accel", o.accel),
    ];
    for (flag, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(
                flag,
                format!("must be a finite number > 0, got {v}"),
            ));
        }
    }
    if !(o.rise.is_finite() && o.rise != 0.0 && o.height + o.rise > 0.0) {
        return Err(invalid(
            "rise",
            format!(
                "must be finite, non-zero and leave the slots above ground, got {}",
                o.rise
            ),
        ));
    }
    let approach = o.approach_m();
    if !(approach.is_finite() && approach >= 0.0 && approach < o.rise.abs()) {
        return Err(invalid(
            "approach",
            format!(
                "must be finite, >= 0 and shorter than the rise ({} m), got {approach} (0: straight paths)",
                o.rise.abs(),
            ),
        ));
    }
    if !(1..=255).contains(&o.per_network) {
        return Err(invalid(
            "per-network",
            format!(
                "a MAVLink network holds 1..=255 vehicles, got {}",
                o.per_network
            ),
        ));
    }
    let networks = o.n.div_ceil(o.per_network);
    let last_port = o.base_port as usize + 1000 * (networks - 1) + o.per_network - 1;
    if o.sitl && last_port > 65535 {
        return Err(invalid(
            "base-port",
            format!(
                "{networks} networks from port {} need port {last_port} > 65535",
                o.base_port
            ),
        ));
    }
    Ok(())
}

/// Grid point `k` of `n` (row-major, `ceil(√n)` per row, centred on the origin) at height `z`.
pub fn grid_point(k: usize, n: usize, spacing: f64, z: f64) -> [f64; 3] {
    let side = (1..=n).find(|s| s * s >= n).unwrap_or(1);
    let half = (side - 1) as f64 / 2.0;
    let (col, row) = (k % side, k / side);
    [
        (col as f64 - half) * spacing,
        (row as f64 - half) * spacing,
        z,
    ]
}

/// `slot[i]`: the slot drone `i` flies to.
pub fn assignment(o: &ShowOptions) -> Result<Vec<usize>, ShowError> {
    match o.assign {
        Assign::Random => Ok(assign::random(o.n, o.seed)),
        Assign::Optimal => {
            let start: Vec<_> = (0..o.n)
                .map(|k| grid_point(k, o.n, o.spacing, o.height))
                .collect();
            let slot: Vec<_> = (0..o.n)
                .map(|k| grid_point(k, o.n, o.spacing, o.height + o.rise))
                .collect();
            let cost = |i: usize, j: usize| -> f64 {
                (0..3).map(|a| (start[i][a] - slot[j][a]).powi(2)).sum()
            };
            assign::hungarian(o.n, cost)
                .ok_or_else(|| invalid("assign", "a squared distance is not finite"))
        }
    }
}

/// The name clap parses for `v` (the flag value as written on the command line).
fn flag_value(v: impl clap::ValueEnum) -> String {
    v.to_possible_value()
        .map_or_else(String::new, |p| p.get_name().to_string())
}

/// The command line that writes this show to `out`.
pub fn command_line(o: &ShowOptions, out: &Path) -> String {
    let mut s = format!(
        "swarmctl show --n {} --spacing {} --height {} --rise {} --speed {} --accel {} --seed {} \
         --assign {}",
        o.n,
        o.spacing,
        o.height,
        o.rise,
        o.speed,
        o.accel,
        o.seed,
        flag_value(o.assign)
    );
    if let Some(a) = o.approach {
        let _ = write!(s, " --approach {a}");
    }
    let _ = write!(s, " --timing {}", flag_value(o.timing));
    if o.sitl {
        let _ = write!(s, " --sitl --base-port {}", o.base_port);
    }
    if o.n > o.per_network {
        let _ = write!(s, " --per-network {}", o.per_network);
    }
    let _ = write!(s, " --out {}", out.display());
    s
}

/// Drone `i`'s waypoints to `slot`: its grid point, then (with an approach leg) the point
/// `approach` m short of the slot on the start grid's side, then the slot.
fn path(o: &ShowOptions, slot: usize, i: usize) -> Vec<[f64; 3]> {
    let from = grid_point(i, o.n, o.spacing, o.height);
    let to = grid_point(slot, o.n, o.spacing, o.height + o.rise);
    let approach = o.approach_m();
    if approach > 0.0 {
        let short = [to[0], to[1], to[2] - approach * o.rise.signum()];
        vec![from, short, to]
    } else {
        vec![from, to]
    }
}

/// The leader of drone `i` along `path` at `speed` and `accel`.
fn leader(i: usize, path: &[[f64; 3]], speed: f64, accel: f64) -> Result<Leader, ShowError> {
    let config = LeaderConfig {
        name: format!("path{}", i + 1),
        trajectory: Trajectory::Waypoints {
            points: path.to_vec(),
            speed,
            accel,
            hold: 0.0,
        },
        start_s: 0.0,
    };
    Ok(Leader::from_config(&config)?)
}

/// Each path's (speed, acceleration) limits and the last leader's arrival (s). With
/// [`Timing::Sync`] a path of duration `T` at full limits is slowed by `s = T / T_max` (speed ×
/// s, acceleration × s²: the same rest-to-rest profile stretched in time), so every leader
/// arrives at `T_max`; the arrival is then taken from the stretched leaders themselves (equal
/// to `T_max` up to round-off, and exactly what `t_end` must cover).
fn limits(o: &ShowOptions, paths: &[Vec<[f64; 3]>]) -> Result<(Vec<(f64, f64)>, f64), ShowError> {
    let mut durations = Vec::with_capacity(paths.len());
    for (i, path) in paths.iter().enumerate() {
        durations.push(leader(i, path, o.speed, o.accel)?.end_time());
    }
    let last = durations.iter().copied().fold(0.0f64, f64::max);
    if o.timing == Timing::Fastest {
        return Ok((vec![(o.speed, o.accel); paths.len()], last));
    }
    let mut limits = Vec::with_capacity(paths.len());
    let mut arrival = last;
    for (i, (path, &t)) in paths.iter().zip(&durations).enumerate() {
        let (speed, accel) = if t > 0.0 && last > 0.0 {
            let s = t / last;
            (o.speed * s, o.accel * s * s)
        } else {
            (o.speed, o.accel)
        };
        arrival = arrival.max(leader(i, path, speed, accel)?.end_time());
        limits.push((speed, accel));
    }
    Ok((limits, arrival))
}

/// The config text of the show; `out` goes into the header's command line, its stem is the name.
pub fn generate(o: &ShowOptions, out: &Path) -> Result<String, ShowError> {
    check(o)?;
    let slot = assignment(o)?;
    let paths: Vec<Vec<[f64; 3]>> = (0..o.n).map(|i| path(o, slot[i], i)).collect();
    let (limits, arrival) = limits(o, &paths)?;
    let networked = o.n > o.per_network;
    let mut s = String::new();
    let _ = writeln!(s, "# Drone-show transition, written by");
    let _ = writeln!(s, "#   {}", command_line(o, out));
    let _ = writeln!(
        s,
        "# {} drones on a {spacing} m grid at {} m fly to a {} slot of the same grid {} m higher;\n\
         # the last leader arrives at {arrival:.2} s, t_end holds the slots {SETTLE_S} s more.",
        o.n,
        o.height,
        match o.assign {
            Assign::Random => format!("random (seed {})", o.seed),
            Assign::Optimal => "least-squared-distance".into(),
        },
        o.rise,
        spacing = o.spacing,
    );
    let name = out
        .file_stem()
        .map_or_else(|| "show".into(), |s| s.to_string_lossy());
    let _ = writeln!(s, "name = \"{name}\"\n");
    let t_end = ((arrival + SETTLE_S) * 100.0).ceil() / 100.0;
    let _ = writeln!(s, "[sim]\ndt = 0.005\nt_end = {t_end:?}\n");
    s.push_str(MODEL_AND_LAW);
    if o.sitl {
        s.push_str(SERVICE);
    }
    for (i, (path, &(speed, accel))) in paths.iter().zip(&limits).enumerate() {
        let points: Vec<String> = path.iter().map(|&p| fmt3(p)).collect();
        let _ = write!(
            s,
            "\n[[leader]]\nname = \"path{}\"\ntrajectory = {{ kind = \"waypoints\", points = [{}], \
             speed = {:?}, accel = {:?}, hold = 0.0 }}\n",
            i + 1,
            points.join(", "),
            speed,
            accel
        );
    }
    for (i, path) in paths.iter().enumerate() {
        let start = path[0];
        let (net, sysid) = (i / o.per_network, i % o.per_network + 1);
        let _ = write!(s, "\n[[vehicle]]\nname = \"drone{}\"\n", i + 1);
        if networked {
            let _ = writeln!(s, "network = \"{}\"", network_name(net));
        }
        let _ = write!(
            s,
            "sysid = {sysid}\nposition = {}\nleader = \"path{}\"\n",
            fmt3(start),
            i + 1
        );
        if o.sitl {
            let port = o.base_port as usize + 1000 * net + sysid - 1;
            let _ = writeln!(s, "endpoint = \"udpout:127.0.0.1:{port}\"");
        }
    }
    Ok(s)
}

/// Generate the show and write it to `out`.
pub fn write(o: &ShowOptions, out: &Path) -> Result<(), ShowError> {
    let text = generate(o, out)?;
    let io = |source| ShowError::Io {
        file: out.to_path_buf(),
        source,
    };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    std::fs::write(out, text).map_err(io)
}

fn fmt3(p: [f64; 3]) -> String {
    format!("[{:?}, {:?}, {:?}]", p[0], p[1], p[2])
}

#[cfg(test)]
mod tests;
