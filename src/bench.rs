//! `swarmctl bench`: the paper's Table I (§IV-3) and beyond, and the swarm snapshots the criterion
//! benchmarks and the equality tests replay.
//!
//! # Setup
//! The spiral10 scenario (§IV-1) with m, Ix, Iy, Iz, α and r scaled to one fifth
//! (`configs/table1.toml`); N drones uniform in a seeded cube of edge 7 for N ≤ 80 and
//! `7 (N/80)^(1/3)` beyond, so that the density stays that of N = 80 ([`cube_edge`]).
//! `--config` picks another file of the same shape; the bench always overrides the count, the
//! cube edge and the seed. `configs/table1-safe.toml` is the same set-up in **safe mode**
//! (sphere separation rows, envelope rows), so that the two modes are measured on the same
//! swarm; the table's title line names the file and the mode ([`mode_label`]).
//!
//! # Configs flown as written
//! A config without `[swarm] random_cube` (one that lists its own vehicles and leaders, such as
//! a show transition) is flown as written: its vehicles, leaders, `t_end` (or `--t-end`) and
//! seedless start, one row per config ([`flies_as_written`]). `--config` may be given several
//! times; the rows go into one table.
//!
//! # What is measured
//! Every size runs the closed loop of [`crate::sim::Simulation`] for the whole simulated span and
//! records per iteration:
//! * the control computation alone, as [`Simulation::control`] times it (kinematics, active set,
//!   assembly of every term of eq. 12, the solve, `u = −B⁻¹Aᵀλ`): mean and p99;
//! * the active collision rows (3 per active pair, eq. 23-26): mean and peak;
//! * the whole simulation step (control, leader evaluation and the RK4 plant): mean;
//! * the peak resident memory of the process (`VmHWM`).
//!
//! Each size runs in a **child process** of the same binary ([`run_in_child`], the hidden
//! `swarmctl bench --single N`), so the memory high-water mark and the allocator state of one size
//! do not pollute the next. The harness does not allocate per step: the timing buffers are sized
//! up front, and a snapshot copy (into a preallocated buffer) only happens when the active rows
//! reach a new peak, outside the timed regions.
//!
//! # Snapshots
//! With a snapshot folder, every size saves the swarm at the instant of its peak active rows (the
//! solver's worst case) as `n{N}.snap` ([`Snapshot`]): a magic line, one JSON header line (law
//! settings, drone parameters, leader states, time) and the drone states as little-endian `f64`s,
//! 16 per drone (`p`, `ṗ`, quaternion `w i j k`, `ω_B`, `f_t`, `ḟ_t`, leader index). That keeps
//! N = 10,000 at 1.3 MB and replays bit for bit.
//!
//! The header stores the paper's law settings only. A safe-mode run saves `n{N}-safe.snap` and
//! records its config file (`config`, `mode = "safe"`); the safe settings are re-read from that
//! file when the snapshot is replayed ([`Snapshot::safe_settings`], [`StepInputs::new`]). The
//! law's memory between ticks (which rows pushed, the last command) is not part of a snapshot:
//! a replay starts from a cold law, and the criterion bench warms it with a few untimed steps.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::{self, Config, ConfigError};
use crate::ggplc::Baumgarte;
use crate::leader::LeaderState;
use crate::model::{Kinematics, Params, State};
use crate::record::{Scenario, ScenarioError};
use crate::sim::{SimError, Simulation};
use crate::swarm::safe::SafeSettings;
use crate::swarm::{LawSettings, SwarmLaw};

/// The paper's Table I: N and milliseconds per iteration (MATLAB, Xeon E5-2680v3 at 2.5 GHz).
pub const PAPER_TABLE1_MS: [(usize, f64); 5] = [
    (5, 0.0653),
    (10, 0.0690),
    (20, 0.0968),
    (40, 0.250),
    (80, 0.602),
];

/// Sizes `swarmctl bench` runs by default.
pub const DEFAULT_SIZES: [usize; 10] = [5, 10, 20, 40, 80, 160, 320, 1000, 3000, 10000];

/// Sizes whose snapshots are kept in `benches/snapshots/`.
pub const SNAPSHOT_SIZES: [usize; 3] = [80, 1000, 10000];

/// Cube edge (m) of the paper's §IV-3 set-up at N = 80 and below.
pub const BASE_EDGE: f64 = 7.0;
/// Beyond this size the cube grows to keep the density of N = 80.
pub const BASE_N: usize = 80;

const SNAPSHOT_MAGIC: &str = "swarmctl-snapshot v1";
/// `f64`s per drone in a snapshot body.
const SNAPSHOT_STRIDE: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a valid snapshot: {message}")]
    Snapshot { path: PathBuf, message: String },
    #[error("N = {n}: the child process failed: {message}")]
    Child { n: usize, message: String },
    #[error("{0}")]
    Invalid(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> BenchError + '_ {
    move |source| BenchError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// One line of the table (and of the `--json` output).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchRow {
    pub n: usize,
    /// Mean wall time of the control computation per iteration (µs).
    pub control_us_mean: f64,
    /// 99th percentile of the same (µs).
    pub control_us_p99: f64,
    /// Mean number of active collision rows per iteration.
    pub active_rows_mean: f64,
    /// Peak number of active collision rows.
    pub active_rows_peak: usize,
    /// Mean wall time of a whole simulation step: control + RK4 (µs).
    pub step_us_mean: f64,
    /// Peak resident set of the process that ran this size (MB, from `VmHWM`); 0 if unknown.
    pub peak_rss_mb: f64,
    /// The config flown as written, if the row is one ([`flies_as_written`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<String>,
}

/// The `--json` document.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    pub rows: Vec<BenchRow>,
}

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// The §IV-3 scenario (`configs/table1.toml`).
    pub config: PathBuf,
    pub sizes: Vec<usize>,
    /// Simulated span (s); `None` keeps the config's.
    pub t_end: Option<f64>,
    /// Seed of the random start positions.
    pub seed: u64,
    /// Save each size's peak-rows snapshot there.
    pub snapshot_dir: Option<PathBuf>,
    /// Fly each size this many times (≥ 1) and keep, tick by tick, the least time: the closed
    /// loop is deterministic, so every run does the same work on every tick, and the minimum
    /// strips what other jobs on a shared machine added. 1: one run, the plain figures.
    pub repeat: usize,
    /// Threads of the law's per-drone pass (`SwarmLaw::set_threads`; 1: one core, the
    /// default). The flights are bit for bit the same whatever the count.
    pub threads: usize,
}

/// Edge of the start cube for `n` drones: 7 up to N = 80, then `7 (N/80)^(1/3)` (constant density).
pub fn cube_edge(n: usize) -> f64 {
    if n <= BASE_N {
        BASE_EDGE
    } else {
        BASE_EDGE * (n as f64 / BASE_N as f64).cbrt()
    }
}

/// The paper's figure (ms per iteration) for `n`, when Table I has one.
pub fn paper_ms(n: usize) -> Option<f64> {
    PAPER_TABLE1_MS
        .iter()
        .find(|(k, _)| *k == n)
        .map(|(_, ms)| *ms)
}

/// The §IV-3 scenario with `n` drones: the config's first vehicle (or generated vehicle) is the
/// template of all; start positions from [`config::random_cube`] with [`cube_edge`]`(n)` around
/// the config's `[swarm]` centre. Built directly rather than through `[swarm] count`, which is
/// bounded by MAVLink's 255 system ids.
pub fn scenario(
    base: &Config,
    n: usize,
    seed: u64,
    t_end: Option<f64>,
) -> Result<Scenario, BenchError> {
    if n == 0 {
        return Err(BenchError::Invalid("N must be at least 1".into()));
    }
    let template = base.vehicles.first().cloned().ok_or_else(|| {
        BenchError::Invalid(format!("{}: no vehicle to copy", base.file.display()))
    })?;
    let center = base
        .raw
        .swarm
        .as_ref()
        .and_then(|s| s.random_cube.center)
        .unwrap_or([0.0; 3]);
    let mut cfg = base.clone();
    cfg.vehicles = config::random_cube(n, cube_edge(n), seed)
        .into_iter()
        .enumerate()
        .map(|(k, p)| {
            let position = [p[0] + center[0], p[1] + center[1], p[2] + center[2]];
            let mut v = template.clone();
            v.index = k;
            v.name = format!("drone{}", k + 1);
            // Not flown over MAVLink: the id only has to be well formed.
            v.sysid = (k % 255 + 1) as u8;
            v.position = position;
            v.spawn = [position[0], position[1], 0.0];
            v.endpoint = None;
            v.bind = None;
            v
        })
        .collect();
    if let Some(t) = t_end {
        cfg.t_end = positive_t_end(t)?;
    }
    Ok(Scenario::from_config(&cfg)?)
}

/// Whether `cfg` is flown as written (it has no `[swarm] random_cube` to resize).
pub fn flies_as_written(cfg: &Config) -> bool {
    cfg.raw.swarm.is_none()
}

/// The scenario of `base` with `n` drones: resized ([`scenario`]) if `base` is a random cube,
/// else as written, where `n` must be its number of vehicles.
pub fn scenario_of(
    base: &Config,
    n: usize,
    seed: u64,
    t_end: Option<f64>,
) -> Result<Scenario, BenchError> {
    if !flies_as_written(base) {
        return scenario(base, n, seed, t_end);
    }
    if n != base.vehicles.len() {
        return Err(BenchError::Invalid(format!(
            "{}: flown as written with its {} vehicles, not N = {n}",
            base.file.display(),
            base.vehicles.len()
        )));
    }
    let mut cfg = base.clone();
    if let Some(t) = t_end {
        cfg.t_end = positive_t_end(t)?;
    }
    Ok(Scenario::from_config(&cfg)?)
}

fn positive_t_end(t: f64) -> Result<f64, BenchError> {
    if t.is_finite() && t > 0.0 {
        Ok(t)
    } else {
        Err(BenchError::Invalid(format!("--t-end must be > 0, got {t}")))
    }
}

/// The sizes `opts` runs of `cfg`: its own vehicle count if it is flown as written.
pub fn sizes_of(cfg: &Config, opts: &BenchOptions) -> Vec<usize> {
    if flies_as_written(cfg) {
        vec![cfg.vehicles.len()]
    } else {
        opts.sizes.clone()
    }
}

/// Peak resident set of this process (MB), from `VmHWM` in `/proc/self/status`.
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Statistics of one closed-loop run, plus the peak-rows snapshot if asked for.
pub struct SingleRun {
    pub row: BenchRow,
    pub snapshot: Option<Snapshot>,
}

/// Run one scenario in this process and measure it. `keep_snapshot` keeps the swarm at its
/// first instant of peak active collision rows. With `repeat > 1` the scenario is flown that many
/// times and each tick's control and step times are the least over the runs (the runs are
/// identical: same inputs, same arithmetic, same active sets).
pub fn measure(
    scenario: Scenario,
    keep_snapshot: bool,
    repeat: usize,
) -> Result<SingleRun, BenchError> {
    measure_threads(scenario, keep_snapshot, repeat, 1)
}

/// [`measure`] with the law's per-drone pass on `threads` threads (from
/// [`crate::swarm::PARALLEL_MIN_DRONES`] drones on).
pub fn measure_threads(
    scenario: Scenario,
    keep_snapshot: bool,
    repeat: usize,
    threads: usize,
) -> Result<SingleRun, BenchError> {
    let n = scenario.n();
    let steps = scenario.steps().max(1);
    // Preallocated: no allocation in the loop below.
    let mut control_s: Vec<f64> = vec![f64::INFINITY; steps];
    let mut step_s: Vec<f64> = vec![f64::INFINITY; steps];
    let mut snap_states: Vec<State> = Vec::with_capacity(if keep_snapshot { n } else { 0 });
    let mut snap_t = 0.0;
    let mut rows_total: u64 = 0;
    let mut rows_peak: usize = 0;
    for run in 0..repeat.max(1) {
        let mut sim = Simulation::new(scenario.clone());
        sim.law.set_threads(threads, 0);
        let first = run == 0;
        for k in 0..steps {
            let t0 = Instant::now();
            let stats = sim.control()?;
            let t_control = t0.elapsed();
            control_s[k] = control_s[k].min(sim.last_control_s);
            if first {
                rows_total += stats.collision_rows as u64;
                if stats.collision_rows > rows_peak || k == 0 {
                    rows_peak = rows_peak.max(stats.collision_rows);
                    if keep_snapshot {
                        // The states the command was computed from (integrate() has not run yet).
                        snap_states.clear();
                        snap_states.extend_from_slice(&sim.states);
                        snap_t = sim.t;
                    }
                }
            }
            let t1 = Instant::now();
            sim.integrate()?;
            step_s[k] = step_s[k].min((t_control + t1.elapsed()).as_secs_f64());
        }
    }
    let step_s_total: f64 = step_s.iter().sum();
    let count = control_s.len() as f64;
    let control_us_mean = control_s.iter().sum::<f64>() / count * 1e6;
    control_s.sort_unstable_by(f64::total_cmp);
    let p99_index = ((0.99 * count).ceil() as usize).clamp(1, control_s.len()) - 1;
    let row = BenchRow {
        n,
        control_us_mean,
        control_us_p99: control_s[p99_index] * 1e6,
        active_rows_mean: rows_total as f64 / count,
        active_rows_peak: rows_peak,
        step_us_mean: step_s_total / count * 1e6,
        peak_rss_mb: 0.0,
        config: None,
    };
    let snapshot = if keep_snapshot {
        Some(Snapshot::capture(&scenario, &snap_states, snap_t)?)
    } else {
        None
    };
    Ok(SingleRun { row, snapshot })
}

/// The work of one child process: build the scenario of size `n`, run it, save its snapshot, and
/// return its row with the peak memory of this process.
pub fn run_single(opts: &BenchOptions, n: usize) -> Result<BenchRow, BenchError> {
    let base = config::load(&opts.config)?;
    let sc = scenario_of(&base, n, opts.seed, opts.t_end)?;
    let safe = sc.safe.is_some();
    let run = measure_threads(sc, opts.snapshot_dir.is_some(), opts.repeat, opts.threads)?;
    if let (Some(dir), Some(mut snap)) = (&opts.snapshot_dir, run.snapshot) {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        snap.header.config = Some(opts.config.display().to_string());
        snap.header.mode = Some(if safe { "safe" } else { "paper" }.into());
        snap.save(&dir.join(Snapshot::file_name_for(n, safe)))?;
    }
    let mut row = run.row;
    row.peak_rss_mb = peak_rss_mb().unwrap_or(0.0);
    row.config = flies_as_written(&base).then(|| opts.config.display().to_string());
    Ok(row)
}

/// Run size `n` in a child process `exe bench --single n …` and read its JSON row from stdout.
/// The child's stderr (progress, errors) is passed through.
pub fn run_in_child(exe: &Path, opts: &BenchOptions, n: usize) -> Result<BenchRow, BenchError> {
    let mut cmd = Command::new(exe);
    cmd.arg("bench")
        .arg("--single")
        .arg(n.to_string())
        .arg("--config")
        .arg(&opts.config)
        .arg("--seed")
        .arg(opts.seed.to_string());
    if let Some(t) = opts.t_end {
        cmd.arg("--t-end").arg(t.to_string());
    }
    if let Some(d) = &opts.snapshot_dir {
        cmd.arg("--snapshot-dir").arg(d);
    }
    if opts.repeat > 1 {
        cmd.arg("--repeat").arg(opts.repeat.to_string());
    }
    if opts.threads > 1 {
        cmd.arg("--threads").arg(opts.threads.to_string());
    }
    let out = cmd
        .stdin(Stdio::null())
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| BenchError::Child {
            n,
            message: format!("cannot start {}: {e}", exe.display()),
        })?;
    if !out.status.success() {
        return Err(BenchError::Child {
            n,
            message: format!("exited with {}", out.status),
        });
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .ok_or_else(|| BenchError::Child {
            n,
            message: "printed no JSON row".into(),
        })?;
    serde_json::from_str(line).map_err(|e| BenchError::Child {
        n,
        message: format!("bad JSON row `{line}`: {e}"),
    })
}

/// Every size of `opts` ([`sizes_of`] its config), each in its own child process of `exe`.
pub fn run_all(
    exe: &Path,
    opts: &BenchOptions,
    mut progress: impl FnMut(&BenchRow),
) -> Result<Vec<BenchRow>, BenchError> {
    let sizes = sizes_of(&config::load(&opts.config)?, opts);
    let mut rows = Vec::with_capacity(sizes.len());
    let pb = crate::progress::bar(sizes.len() as u64, "bench");
    for &n in &sizes {
        pb.set_message(format!("N = {n}"));
        let row = run_in_child(exe, opts, n);
        // The caller's line goes above the bar, not through it.
        let row = pb.suspend(|| row.inspect(|r| progress(r)))?;
        pb.inc(1);
        rows.push(row);
    }
    pb.finish_and_clear();
    Ok(rows)
}

/// Which law a config runs, for the table's title: `"paper mode"` or
/// `"safe mode (sphere separation, d_safe = 0.4 m, envelope)"`.
pub fn mode_label(cfg: &Config) -> Result<String, BenchError> {
    let safe = SafeSettings::from_config(cfg).map_err(|e| BenchError::Invalid(e.to_string()))?;
    Ok(match safe {
        None => "paper mode".into(),
        Some(s) => {
            let model = match s.collision.model {
                crate::swarm::collision::CollisionModel::Sphere => "sphere",
                crate::swarm::collision::CollisionModel::PaperCuboid => "cuboid",
            };
            format!(
                "safe mode ({model} separation, d_safe = {} m{})",
                s.collision.d_safe,
                if s.envelope.is_some() {
                    ", envelope"
                } else {
                    ""
                }
            )
        }
    })
}

/// Table I with the paper's figures beside ours. `sources` name what ran in the title line: each
/// config file and its mode ([`mode_label`]). Rows of configs flown as written have no cube edge
/// and end with their config file.
pub fn table(rows: &[BenchRow], t_end: f64, dt: f64, sources: &[(PathBuf, String)]) -> String {
    table_threads(rows, t_end, dt, sources, 1)
}

/// [`table`] for a run whose law used `threads` threads (the title says so).
pub fn table_threads(
    rows: &[BenchRow],
    t_end: f64,
    dt: f64,
    sources: &[(PathBuf, String)],
    threads: usize,
) -> String {
    let mut s = String::new();
    let cores = if threads > 1 {
        format!(
            "{threads} threads from {} drones on",
            crate::swarm::PARALLEL_MIN_DRONES
        )
    } else {
        "one core".to_string()
    };
    s.push_str(&format!(
        "Table I (paper §IV-3): control computation per iteration, {t_end} s at dt = {dt} s, {cores}\n"
    ));
    match sources {
        [(config, mode)] => s.push_str(&format!("config {}: {mode}\n", config.display())),
        _ => {
            let list: Vec<String> = sources
                .iter()
                .map(|(c, m)| format!("{} ({m})", c.display()))
                .collect();
            s.push_str(&format!("configs {}\n", list.join(", ")));
        }
    }
    if sources.iter().any(|(_, m)| m.starts_with("safe")) {
        s.push_str(
            "(rows = separation rows, one per active pair; the paper's figures are paper mode)\n",
        );
    }
    s.push_str(&format!(
        "{:>6} {:>7} {:>11} {:>12} {:>12} {:>9} {:>11} {:>10} {:>11} {:>9}\n",
        "N",
        "edge m",
        "paper ms",
        "ours µs mean",
        "ours µs p99",
        "speed-up",
        "rows mean",
        "rows peak",
        "step µs",
        "RSS MB"
    ));
    for r in rows {
        let (paper, speedup) = match paper_ms(r.n).filter(|_| r.config.is_none()) {
            Some(ms) => (
                format!("{ms}"),
                format!("{:.1}×", ms * 1e3 / r.control_us_mean),
            ),
            None => ("-".into(), "-".into()),
        };
        let edge = match r.config {
            None => format!("{:.2}", cube_edge(r.n)),
            Some(_) => "-".into(),
        };
        s.push_str(&format!(
            "{:>6} {:>7} {:>11} {:>12.2} {:>12.2} {:>9} {:>11.1} {:>10} {:>11.1} {:>9.1}{}\n",
            r.n,
            edge,
            paper,
            r.control_us_mean,
            r.control_us_p99,
            speedup,
            r.active_rows_mean,
            r.active_rows_peak,
            r.step_us_mean,
            r.peak_rss_mb,
            r.config
                .as_ref()
                .map_or(String::new(), |c| format!("  {c}"))
        ));
    }
    let find = |n: usize| rows.iter().find(|r| r.n == n);
    if let (Some(a), Some(b)) = (find(1000), find(10000)) {
        s.push_str(&format!(
            "growth: time(10000) / time(1000) = {:.2} (control), {:.2} (whole step)\n",
            b.control_us_mean / a.control_us_mean,
            b.step_us_mean / a.step_us_mean
        ));
    }
    s
}

// ------------------------------------------------------------------------------------------------
// Snapshots
// ------------------------------------------------------------------------------------------------

/// The JSON header of a snapshot file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SnapshotHeader {
    pub n: usize,
    /// Simulated time of the instant (s).
    pub t: f64,
    pub scenario: String,
    /// α of eq. 12.
    pub alpha: f64,
    /// β^t and β^c of eq. 26.
    pub tracking_beta: [f64; 4],
    pub collision_beta: [f64; 4],
    /// Cuboid edges of eq. 23.
    pub r: [f64; 3],
    pub yaw_damping: Option<f64>,
    /// Mass, (Ix, Iy, Iz), g: shared by every drone.
    pub mass: f64,
    pub inertia: [f64; 3],
    pub g: f64,
    /// Leader states at `t`: `p, ṗ, p̈, p⃛, p⁽⁴⁾`, one entry per leader.
    pub leaders: Vec<[[f64; 3]; 5]>,
    /// What the body holds.
    pub layout: String,
    /// The config file the run came from (safe settings are re-read from it), if recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<String>,
    /// `"paper"` or `"safe"`, if recorded (older snapshots: paper).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
}

/// One instant of a swarm: everything `SwarmLaw::step` needs, replayable bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub header: SnapshotHeader,
    pub states: Vec<State>,
    /// Leader index of every drone.
    pub leader_of: Vec<usize>,
}

impl Snapshot {
    /// File name of the snapshot of size `n` (`n80.snap`).
    pub fn file_name(n: usize) -> String {
        format!("n{n}.snap")
    }

    /// File name of the snapshot of size `n` in paper (`n80.snap`) or safe mode (`n80-safe.snap`).
    pub fn file_name_for(n: usize, safe: bool) -> String {
        if safe {
            format!("n{n}-safe.snap")
        } else {
            Self::file_name(n)
        }
    }

    /// Whether the snapshot was taken in safe mode.
    pub fn is_safe(&self) -> bool {
        self.header.mode.as_deref() == Some("safe")
    }

    /// The safe-mode settings of the run, re-read from its recorded config file (relative paths
    /// are taken from `root`); `None` for a paper-mode snapshot.
    pub fn safe_settings(&self, root: &Path) -> Result<Option<SafeSettings>, BenchError> {
        if !self.is_safe() {
            return Ok(None);
        }
        let file = self.header.config.as_deref().ok_or_else(|| {
            BenchError::Invalid("a safe-mode snapshot without its config file".into())
        })?;
        let path = root.join(file);
        let cfg = config::load(&path)?;
        let safe = SafeSettings::from_config(&cfg)
            .map_err(|e| BenchError::Invalid(e.to_string()))?
            .ok_or_else(|| {
                BenchError::Invalid(format!(
                    "{}: has no safe-mode section, but the snapshot was taken in safe mode",
                    path.display()
                ))
            })?;
        Ok(Some(safe))
    }

    /// The swarm of `scenario` in `states` at time `t`. All drones must share one parameter set.
    pub fn capture(scenario: &Scenario, states: &[State], t: f64) -> Result<Snapshot, BenchError> {
        let n = states.len();
        if n != scenario.n() || n == 0 {
            return Err(BenchError::Invalid(format!(
                "snapshot of {n} states for a scenario of {} drones",
                scenario.n()
            )));
        }
        let p0 = scenario.params[0];
        if scenario.params.iter().any(|p| *p != p0) {
            return Err(BenchError::Invalid(
                "snapshots need one parameter set shared by every drone".into(),
            ));
        }
        let law = &scenario.law;
        let v3 = |v: &Vector3<f64>| [v.x, v.y, v.z];
        let leaders = scenario
            .leaders
            .iter()
            .map(|l| {
                let s = l.eval(t);
                [
                    v3(&s.p[0]),
                    v3(&s.p[1]),
                    v3(&s.p[2]),
                    v3(&s.p[3]),
                    v3(&s.p[4]),
                ]
            })
            .collect();
        Ok(Snapshot {
            header: SnapshotHeader {
                n,
                t,
                scenario: scenario.name.clone(),
                alpha: law.alpha,
                tracking_beta: law.tracking.beta,
                collision_beta: law.collision.beta,
                r: v3(&law.r),
                yaw_damping: law.yaw_damping,
                mass: p0.mass,
                inertia: v3(&p0.inertia),
                g: p0.g,
                leaders,
                layout: format!(
                    "{SNAPSHOT_STRIDE} little-endian f64 per drone: p(3) v(3) q(w,i,j,k) w_body(3) ft ftd leader"
                ),
                config: None,
                mode: Some(if scenario.safe.is_some() { "safe" } else { "paper" }.into()),
            },
            states: states.to_vec(),
            leader_of: scenario.leader_of.clone(),
        })
    }

    /// Write the file: magic line, JSON header line, binary body.
    pub fn save(&self, path: &Path) -> Result<(), BenchError> {
        let header = serde_json::to_string(&self.header)
            .map_err(|e| BenchError::Invalid(format!("snapshot header: {e}")))?;
        let mut buf =
            Vec::with_capacity(header.len() + 64 + self.states.len() * SNAPSHOT_STRIDE * 8);
        buf.extend_from_slice(SNAPSHOT_MAGIC.as_bytes());
        buf.push(b'\n');
        buf.extend_from_slice(header.as_bytes());
        buf.push(b'\n');
        for (s, &l) in self.states.iter().zip(&self.leader_of) {
            let q = s.q.quaternion();
            let vals: [f64; SNAPSHOT_STRIDE] = [
                s.p.x, s.p.y, s.p.z, s.v.x, s.v.y, s.v.z, q.w, q.i, q.j, q.k, s.w.x, s.w.y, s.w.z,
                s.ft, s.ftd, l as f64,
            ];
            for v in vals {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        let mut f = std::fs::File::create(path).map_err(io_err(path))?;
        f.write_all(&buf).map_err(io_err(path))
    }

    /// Read a file written by [`Snapshot::save`], checking its shape.
    pub fn load(path: &Path) -> Result<Snapshot, BenchError> {
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        let bad = |message: String| BenchError::Snapshot {
            path: path.to_path_buf(),
            message,
        };
        let mut parts = bytes.splitn(3, |&b| b == b'\n');
        let magic = parts.next().unwrap_or_default();
        if magic != SNAPSHOT_MAGIC.as_bytes() {
            return Err(bad(format!("does not start with `{SNAPSHOT_MAGIC}`")));
        }
        let header_bytes = parts.next().ok_or_else(|| bad("no header line".into()))?;
        let header: SnapshotHeader =
            serde_json::from_slice(header_bytes).map_err(|e| bad(format!("header: {e}")))?;
        let body = parts.next().unwrap_or_default();
        let want = header.n * SNAPSHOT_STRIDE * 8;
        if body.len() != want {
            return Err(bad(format!(
                "body has {} bytes, {} drones need {want}",
                body.len(),
                header.n
            )));
        }
        let mut states = Vec::with_capacity(header.n);
        let mut leader_of = Vec::with_capacity(header.n);
        for chunk in body.chunks_exact(SNAPSHOT_STRIDE * 8) {
            let mut v = [0.0; SNAPSHOT_STRIDE];
            for (x, b) in v.iter_mut().zip(chunk.chunks_exact(8)) {
                // Invariant: chunks_exact(8) yields 8-byte slices.
                *x = f64::from_le_bytes(b.try_into().expect("8-byte chunk"));
            }
            if !v.iter().all(|x| x.is_finite()) {
                return Err(bad(format!(
                    "drone {} has a non-finite value",
                    states.len()
                )));
            }
            let l = v[15];
            if l < 0.0 || l.fract() != 0.0 || l as usize >= header.leaders.len() {
                return Err(bad(format!(
                    "drone {}: leader index {l} out of range",
                    states.len()
                )));
            }
            let q = Quaternion::new(v[6], v[7], v[8], v[9]);
            states.push(State {
                p: Vector3::new(v[0], v[1], v[2]),
                v: Vector3::new(v[3], v[4], v[5]),
                // Stored normalized; new_unchecked keeps the bits as saved.
                q: UnitQuaternion::new_unchecked(q),
                w: Vector3::new(v[10], v[11], v[12]),
                ft: v[13],
                ftd: v[14],
            });
            leader_of.push(l as usize);
        }
        Ok(Snapshot {
            header,
            states,
            leader_of,
        })
    }

    /// The law settings of the snapshot's scenario.
    pub fn law_settings(&self) -> LawSettings {
        let h = &self.header;
        LawSettings {
            alpha: h.alpha,
            tracking: Baumgarte::from_beta(h.tracking_beta),
            collision: Baumgarte::from_beta(h.collision_beta),
            r: Vector3::from(h.r),
            yaw_damping: h.yaw_damping,
        }
    }

    /// A law ready to step on this snapshot.
    pub fn law(&self) -> SwarmLaw {
        SwarmLaw::new(self.law_settings())
    }

    pub fn params(&self) -> Vec<Params> {
        let h = &self.header;
        vec![
            Params {
                mass: h.mass,
                inertia: Vector3::from(h.inertia),
                g: h.g,
            };
            h.n
        ]
    }

    /// The law's inputs: kinematics of every drone (eq. 15, 17; ideal plant, no offset).
    pub fn kinematics(&self) -> Vec<Kinematics> {
        let par = self.params();
        self.states
            .iter()
            .zip(&par)
            .map(|(s, p)| Kinematics::from_state(s, p, Vector3::zeros()))
            .collect()
    }

    /// The leader state every drone tracks.
    pub fn targets(&self) -> Vec<LeaderState> {
        let leaders: Vec<LeaderState> = self
            .header
            .leaders
            .iter()
            .map(|l| LeaderState {
                p: l.map(Vector3::from),
            })
            .collect();
        self.leader_of.iter().map(|&k| leaders[k]).collect()
    }
}

/// Everything one `SwarmLaw::step` needs, built from a snapshot.
pub struct StepInputs {
    pub law: SwarmLaw,
    pub kinematics: Vec<Kinematics>,
    pub params: Vec<Params>,
    pub targets: Vec<LeaderState>,
}

impl From<&Snapshot> for StepInputs {
    /// The law starts CG cold, factors afresh and searches the pairs afresh on every step: a
    /// replay of one snapshot would otherwise start each repeat at the last answer, with the
    /// last factors and the last pair list (a closed loop only has the previous tick's).
    fn from(s: &Snapshot) -> Self {
        let mut law = s.law();
        law.set_warm_start(false);
        law.set_reuse_factors(false);
        law.set_pair_list(false);
        StepInputs {
            law,
            kinematics: s.kinematics(),
            params: s.params(),
            targets: s.targets(),
        }
    }
}

impl StepInputs {
    /// The inputs of `s` with the law in safe mode when `safe` is given (from
    /// [`Snapshot::safe_settings`]); the leader groups of the snapshot are handed to the law.
    pub fn new(s: &Snapshot, safe: Option<SafeSettings>) -> Self {
        let mut inputs = StepInputs::from(s);
        if safe.is_some() {
            inputs.law.set_safe(safe);
            inputs.law.set_leader_groups(&s.leader_of);
        }
        inputs
    }

    /// One control tick on the snapshot.
    pub fn step(&mut self) -> Result<&[crate::model::Input], crate::swarm::LawError> {
        self.law
            .step(&self.kinematics, &self.params, &self.targets, &[])
    }
}

#[cfg(test)]
mod tests;
