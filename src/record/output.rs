//! Files of a run: `summary.json`, the tables and the PNG plots.
//!
//! * `timeseries.csv` (swarms of up to [`WIDE_MAX`] drones): one row per recorded tick, one
//!   column group per drone ([`wide_header`]).
//! * `drones.csv` and `swarm.csv` (larger swarms): the long tables, one row per drone per
//!   recorded tick ([`DRONE_COLUMNS`]) and one row per recorded tick for the swarm
//!   ([`SWARM_COLUMNS`]), the shape pandas and polars read directly.

use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;

use super::names::column_names;
use super::plot::{self, DistanceSeries, Separation};
use super::recorder::{Recorder, Sample};
use super::summary::Summary;

/// An output file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct OutputError(pub String);

pub(crate) fn io(e: impl std::fmt::Display, what: &Path) -> OutputError {
    OutputError(format!("{}: {e}", what.display()))
}

/// Largest swarm written as the wide `timeseries.csv`; larger ones get the long tables.
pub const WIDE_MAX: usize = 100;

/// Per-drone columns of `timeseries.csv` (suffixed `_<name>`, the config's vehicle name made
/// safe for a header by [`column_names`]) and of `drones.csv`.
pub const STATE_COLUMNS: [&str; 14] = [
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "roll_deg",
    "pitch_deg",
    "yaw_deg",
    "p",
    "q",
    "r",
    "thrust_n",
    "tracking_error_m",
];

/// The swarm's columns after `t`: in `timeseries.csv` after the drones, and `swarm.csv`.
pub const SWARM_COLUMNS: [&str; 17] = [
    "active_collision_rows",
    "closest_m",
    "closest_dx_m",
    "closest_dy_m",
    "closest_dz_m",
    "active_min_m",
    "active_min_dx_m",
    "active_min_dy_m",
    "active_min_dz_m",
    "active_envelope_rows",
    "active_thrust_rows",
    "active_tilt_rows",
    "active_rate_rows",
    "active_set_changes",
    "min_thrust_margin_mg",
    "min_tilt_margin_deg",
    "min_rate_margin_rad_s",
];

/// `drones.csv`'s columns before [`STATE_COLUMNS`].
pub const DRONE_COLUMNS: [&str; 4] = ["t", "drone", "network", "sysid"];

/// Header of `timeseries.csv`: t, then per drone (suffix `_<name>`: `x_drone1`, with the
/// drones' `names` in config order made safe by [`column_names`]) position, velocity,
/// roll/pitch/yaw in degrees, body rates, thrust and tracking error; then [`SWARM_COLUMNS`]: the
/// active collision rows, the closest pair's distance and |Δx|, |Δy|, |Δz|, the same minima over
/// active pairs only, the active envelope rows in total and per class (thrust, tilt, rate), the
/// rows switched on/off since the last tick, and the smallest envelope margins over the drones
/// (thrust in m g, tilt in degrees, roll/pitch rate in rad/s; NaN without `[envelope]`).
pub fn wide_header(names: &[String]) -> String {
    let mut header = vec!["t".to_string()];
    for name in column_names(names) {
        for c in STATE_COLUMNS {
            header.push(format!("{c}_{name}"));
        }
    }
    header.extend(SWARM_COLUMNS.iter().map(|c| c.to_string()));
    header.join(",")
}

/// Drone `i`'s [`STATE_COLUMNS`], each after a comma.
fn push_state(line: &mut String, s: &Sample, i: usize) {
    for v in s.pos[i]
        .iter()
        .chain(&s.vel[i])
        .chain(&s.rpy_deg[i])
        .chain(&s.rates[i])
    {
        let _ = write!(line, ",{v:.6}");
    }
    let _ = write!(line, ",{:.6},{:.6}", s.thrust[i], s.tracking_error[i]);
}

/// The [`SWARM_COLUMNS`], each after a comma.
fn push_swarm(line: &mut String, s: &Sample) {
    let _ = write!(line, ",{}", s.stats.collision_rows);
    for v in [
        s.closest,
        s.closest_dxyz[0],
        s.closest_dxyz[1],
        s.closest_dxyz[2],
        s.active_min,
    ]
    .iter()
    .chain(&s.active_min_dxyz)
    {
        let _ = write!(line, ",{v:.6}");
    }
    let st = &s.stats;
    let _ = write!(
        line,
        ",{},{},{},{},{}",
        st.envelope_rows, st.thrust_rows, st.tilt_rows, st.rate_rows, st.set_changes
    );
    for v in s.margins {
        let _ = write!(line, ",{v:.6}");
    }
}

/// One row of `timeseries.csv` (no newline) into `line` (cleared first).
pub fn wide_line(line: &mut String, s: &Sample) {
    line.clear();
    let _ = write!(line, "{:.4}", s.t);
    for i in 0..s.pos.len() {
        push_state(line, s, i);
    }
    push_swarm(line, s);
}

/// One row of `swarm.csv` (no newline) into `line` (cleared first).
pub fn swarm_line(line: &mut String, s: &Sample) {
    line.clear();
    let _ = write!(line, "{:.4}", s.t);
    push_swarm(line, s);
}

/// Who each drone is, for `drones.csv`.
#[derive(Debug, Clone, Copy)]
pub struct DroneIds<'a> {
    pub names: &'a [String],
    pub networks: &'a [String],
    pub sysids: &'a [u8],
}

/// The rows of `drones.csv` for one tick, each ending in a newline, into `out` (cleared first).
pub fn drone_lines(out: &mut String, s: &Sample, ids: DroneIds) {
    out.clear();
    for i in 0..s.pos.len() {
        let _ = write!(
            out,
            "{:.4},{},{},{}",
            s.t, ids.names[i], ids.networks[i], ids.sysids[i]
        );
        push_state(out, s, i);
        out.push('\n');
    }
}

/// The header of `drones.csv`.
pub fn drones_header() -> String {
    DRONE_COLUMNS
        .iter()
        .chain(&STATE_COLUMNS)
        .copied()
        .collect::<Vec<_>>()
        .join(",")
}

/// The header of `swarm.csv`.
pub fn swarm_header() -> String {
    std::iter::once("t")
        .chain(SWARM_COLUMNS)
        .collect::<Vec<_>>()
        .join(",")
}

/// `timeseries.csv` of every sample of `rec` ([`wide_header`]).
pub fn write_timeseries(rec: &Recorder, path: &Path) -> Result<(), OutputError> {
    let f = std::fs::File::create(path).map_err(|e| io(e, path))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "{}", wide_header(&rec.names)).map_err(|e| io(e, path))?;
    let mut line = String::new();
    for s in &rec.samples {
        wide_line(&mut line, s);
        writeln!(w, "{line}").map_err(|e| io(e, path))?;
    }
    w.flush().map_err(|e| io(e, path))
}

pub fn write_summary(summary: &Summary, path: &Path) -> Result<(), OutputError> {
    let text = serde_json::to_string_pretty(summary).map_err(|e| io(e, path))?;
    std::fs::write(path, text + "\n").map_err(|e| io(e, path))
}

/// Most drones drawn in the trajectory and thrust plots; larger swarms show this many, one from
/// each of as many equal blocks of indices.
pub const PLOT_DRONES: usize = 100;

/// The drones a plot of `n` shows: the `k`-th from block `k`, at offset `k` within the block
/// (so that a swarm numbered row by row on a grid is sampled across its rows and columns).
pub fn plotted_drones(n: usize) -> Vec<usize> {
    if n <= PLOT_DRONES {
        (0..n).collect()
    } else {
        let block = n / PLOT_DRONES;
        (0..PLOT_DRONES).map(|k| k * block + k % block).collect()
    }
}

/// What the plots need, collected tick by tick: every tick, but only the plotted drones
/// ([`plotted_drones`]) and their leaders.
#[derive(Debug, Clone, Default)]
pub struct PlotTrace {
    pub name: String,
    pub n: usize,
    pub r: [f64; 3],
    pub hover_n: Option<f64>,
    /// The sphere rows' `d_safe` (m); `None` with the paper's cuboid rows.
    pub d_safe: Option<f64>,
    /// The config's names of the plotted drones.
    names: Vec<String>,
    drones: Vec<usize>,
    leaders: Vec<usize>,
    t: Vec<f64>,
    pos: Vec<Vec<[f64; 3]>>,
    thrust: Vec<Vec<f64>>,
    leader_pos: Vec<Vec<[f64; 3]>>,
    closest: Vec<f64>,
    active_min: Vec<f64>,
    active_min_dxyz: Vec<[f64; 3]>,
    /// Most samples kept (`None`: every one); see [`PlotTrace::bounded`].
    bound: Option<usize>,
    /// Keep one sample in `stride` (1 until the bound is first reached).
    stride: usize,
    /// Samples seen since the last one kept, and the closest active pair over them.
    skipped: usize,
    skipped_min: (f64, [f64; 3]),
    skipped_closest: f64,
}

impl PlotTrace {
    /// A trace of the drones of `leader_of`, drawing the leaders of the plotted drones (every
    /// leader when every drone is plotted).
    pub fn new(name: &str, r: [f64; 3], hover_n: Option<f64>, leader_of: &[usize]) -> Self {
        let n = leader_of.len();
        let drones = plotted_drones(n);
        let leaders: Vec<usize> = if drones.len() == n {
            (0..leader_of.iter().map(|k| k + 1).max().unwrap_or(0)).collect()
        } else {
            let mut l: Vec<usize> = drones.iter().map(|&i| leader_of[i]).collect();
            l.sort_unstable();
            l.dedup();
            l
        };
        Self::with(name, r, hover_n, n, drones, leaders)
    }

    fn with(
        name: &str,
        r: [f64; 3],
        hover_n: Option<f64>,
        n: usize,
        drones: Vec<usize>,
        leaders: Vec<usize>,
    ) -> Self {
        PlotTrace {
            name: name.to_string(),
            n,
            r,
            hover_n,
            pos: vec![Vec::new(); drones.len()],
            thrust: vec![Vec::new(); drones.len()],
            leader_pos: vec![Vec::new(); leaders.len()],
            drones,
            leaders,
            stride: 1,
            skipped_min: (f64::NAN, [f64::NAN; 3]),
            skipped_closest: f64::NAN,
            ..Default::default()
        }
    }

    /// Keep at most `max` samples (≥ 2), however long the flight: past it, every other
    /// sample is dropped and from then on one in twice as many is kept. The closest active
    /// pair is kept as the minimum over the samples dropped, so the distance plot still shows
    /// the closest approach.
    ///
    /// The whole bound is allocated and written once here, so a bounded trace takes all its
    /// memory when the flight starts: an open-ended flight's resident memory does not creep
    /// up while the trace fills.
    pub fn bounded(mut self, max: usize) -> Self {
        fn take<T: Copy>(v: &mut Vec<T>, max: usize, fill: T) {
            let len = v.len();
            v.resize(max.max(len), fill);
            v.truncate(len);
        }
        let max = max.max(2);
        self.bound = Some(max);
        take(&mut self.t, max, 0.0);
        take(&mut self.closest, max, 0.0);
        take(&mut self.active_min, max, 0.0);
        take(&mut self.active_min_dxyz, max, [0.0; 3]);
        for v in self.pos.iter_mut().chain(self.leader_pos.iter_mut()) {
            take(v, max, [0.0; 3]);
        }
        for v in &mut self.thrust {
            take(v, max, 0.0);
        }
        self
    }

    /// Name the drones (`names` of every drone, config order) and give the sphere rows'
    /// `d_safe` (`None`: the cuboid rows, drawn against `r`).
    pub fn labelled(mut self, names: &[String], d_safe: Option<f64>) -> Self {
        self.names = self
            .drones
            .iter()
            .map(|&i| {
                names
                    .get(i)
                    .cloned()
                    .unwrap_or_else(|| format!("drone{}", i + 1))
            })
            .collect();
        self.d_safe = d_safe;
        self
    }

    /// Drop every other kept sample (the closest pair of each two stays). In place: the
    /// vectors keep their capacity, so a full bounded trace allocates nothing more.
    fn halve(&mut self) {
        fn every_other<T: Copy>(v: &mut Vec<T>) {
            let kept = v.len().div_ceil(2);
            for k in 0..kept {
                v[k] = v[2 * k];
            }
            v.truncate(kept);
        }
        fn refill<T>(v: &mut Vec<T>, from: impl Iterator<Item = T>) {
            v.clear();
            v.extend(from);
        }
        let mins: Vec<(f64, [f64; 3])> = self
            .active_min
            .chunks(2)
            .zip(self.active_min_dxyz.chunks(2))
            .map(|(d, x)| closer((d[0], x[0]), d.get(1).map(|&d1| (d1, x[1]))))
            .collect();
        refill(&mut self.active_min, mins.iter().map(|m| m.0));
        refill(&mut self.active_min_dxyz, mins.iter().map(|m| m.1));
        let closest: Vec<f64> = self
            .closest
            .chunks(2)
            .map(|c| nan_min(c[0], c.get(1).copied()))
            .collect();
        refill(&mut self.closest, closest.into_iter());
        every_other(&mut self.t);
        self.pos.iter_mut().for_each(every_other);
        self.thrust.iter_mut().for_each(every_other);
        self.leader_pos.iter_mut().for_each(every_other);
        self.stride *= 2;
    }

    /// The trace of every sample of `rec`, with every leader.
    pub fn of(rec: &Recorder) -> Self {
        let n_leaders = rec.samples.first().map_or(0, |s| s.leaders.len());
        let mut tr = PlotTrace::with(
            &rec.name,
            rec.r,
            rec.mg.first().copied(),
            rec.n,
            plotted_drones(rec.n),
            (0..n_leaders).collect(),
        )
        .labelled(&rec.names, rec.d_safe);
        for s in &rec.samples {
            tr.push(s);
        }
        tr
    }

    pub fn push(&mut self, s: &Sample) {
        let mut active = (s.active_min, s.active_min_dxyz);
        let mut closest = s.closest;
        if self.stride > 1 {
            self.skipped_min = closer(self.skipped_min, Some(active));
            self.skipped_closest = nan_min(self.skipped_closest, Some(closest));
            self.skipped += 1;
            if self.skipped < self.stride {
                return;
            }
            active = std::mem::replace(&mut self.skipped_min, (f64::NAN, [f64::NAN; 3]));
            closest = std::mem::replace(&mut self.skipped_closest, f64::NAN);
            self.skipped = 0;
        }
        self.t.push(s.t);
        for (k, &i) in self.drones.iter().enumerate() {
            self.pos[k].push(s.pos[i]);
            self.thrust[k].push(s.thrust[i]);
        }
        for (k, &l) in self.leaders.iter().enumerate() {
            self.leader_pos[k].push(s.leaders[l]);
        }
        self.closest.push(closest);
        self.active_min.push(active.0);
        self.active_min_dxyz.push(active.1);
        if self.bound.is_some_and(|m| self.t.len() >= m) {
            self.halve();
        }
    }

    /// `" (100 of 10000 drones)"` when not every drone is drawn.
    fn subset(&self) -> String {
        if self.drones.len() < self.n {
            format!(" ({} of {} drones)", self.drones.len(), self.n)
        } else {
            String::new()
        }
    }
}

/// The closer of two (distance, |Δ| per axis) pairs; NaN (no active pair) loses.
fn closer(a: (f64, [f64; 3]), b: Option<(f64, [f64; 3])>) -> (f64, [f64; 3]) {
    match b {
        Some(b) if a.0.is_nan() || b.0 < a.0 => b,
        _ => a,
    }
}

/// The smaller of two distances; NaN (none) loses.
fn nan_min(a: f64, b: Option<f64>) -> f64 {
    match b {
        Some(b) if a.is_nan() || b < a => b,
        _ => a,
    }
}

/// `trajectories.png`, `min_distance.png`, `thrust.png`.
pub fn write_plots(tr: &PlotTrace, dir: &Path) -> Result<(), OutputError> {
    let p = dir.join("trajectories.png");
    plot::trajectories_png(
        &p,
        &format!("{}: trajectories{}", tr.name, tr.subset()),
        &tr.pos,
        &tr.names,
        &tr.leader_pos,
    )
    .map_err(|e| io(e, &p))?;
    let p = dir.join("min_distance.png");
    let sep = match tr.d_safe {
        Some(d_safe) => Separation::Sphere { d_safe },
        None => Separation::Cuboid { r: tr.r },
    };
    let series = DistanceSeries {
        t: &tr.t,
        closest: &tr.closest,
        active: &tr.active_min,
        active_dxyz: &tr.active_min_dxyz,
    };
    plot::min_distance_png(
        &p,
        &format!("{}: closest pair", tr.name),
        &series,
        Some(sep),
    )
    .map_err(|e| io(e, &p))?;
    let p = dir.join("thrust.png");
    plot::thrust_png(
        &p,
        &format!("{}: thrust{}", tr.name, tr.subset()),
        &tr.t,
        &tr.thrust,
        &tr.names,
        tr.hover_n,
    )
    .map_err(|e| io(e, &p))?;
    Ok(())
}

/// Write every output of an in-memory run into `dir` (created if needed).
pub fn write_all(rec: &Recorder, summary: &Summary, dir: &Path) -> Result<(), OutputError> {
    std::fs::create_dir_all(dir).map_err(|e| io(e, dir))?;
    write_summary(summary, &dir.join("summary.json"))?;
    write_timeseries(rec, &dir.join("timeseries.csv"))?;
    write_plots(&PlotTrace::of(rec), dir)
}

/// A short human summary.
pub fn human(summary: &Summary) -> String {
    let f =
        |o: Option<f64>, unit: &str| o.map_or("never".to_string(), |v| format!("{v:.3} {unit}"));
    format!(
        "{name}: {n} drones, {steps} steps of {dt} s ({t:.1} s)\n\
         closest approach      {dmin} at t = {tmin}\n\
         collision rows        last active {last}, peak {peak}, mean {mean:.1}\n\
         tracking settled 1 cm {settled}; centroid error {cerr:.2e} m\n\
         max tilt {tilt:.1}°, thrust range [{fmin:.2}, {fmax:.2}] N, final thrust error ≤ {ferr:.2e} N\n\
         control step          {us:.1} µs mean{safe}",
        name = summary.scenario,
        n = summary.n,
        steps = summary.steps,
        dt = summary.dt,
        t = summary.t_end,
        dmin = f(summary.min_pair_distance_m, "m"),
        tmin = f(summary.t_min_pair_distance_s, "s"),
        last = f(summary.last_collision_active_s, "s"),
        peak = summary.max_active_rows,
        mean = summary.mean_active_rows,
        settled = f(summary.tracking_settled_1cm_s, "s"),
        cerr = summary.centroid_tracking_error_m,
        tilt = summary.max_tilt_deg,
        fmin = summary.min_thrust_n,
        fmax = summary.max_thrust_n,
        ferr = summary.max_final_thrust_error_n,
        us = summary.control_us_per_step,
        safe = if summary.safe_mode {
            format!(
                "\nsafe mode             closest after 1 s {c1}; thrust [{a:.2}, {b:.2}] m g; \
                 max |p|,|q| {pq:.2} rad/s; envelope rows peak {pe}, mean {me:.2}; \
                 set changes in last 5 s {ch}; second solves on {ss} ticks",
                c1 = f(summary.closest_after_1s_m, "m"),
                a = summary.min_thrust_mg,
                b = summary.max_thrust_mg,
                pq = summary.max_roll_pitch_rate_rad_s,
                pe = summary.max_envelope_rows,
                me = summary.mean_envelope_rows,
                ch = summary.active_set_changes_last_5s,
                ss = summary.second_solve_ticks,
            )
        } else {
            String::new()
        },
    )
}

#[cfg(test)]
mod trace_tests {
    use super::*;

    fn sample(t: f64, d: f64) -> Sample {
        Sample {
            t,
            pos: vec![[t, 0.0, 0.0]; 2],
            thrust: vec![1.0; 2],
            leaders: vec![[0.0; 3]],
            active_min: d,
            active_min_dxyz: [d; 3],
            ..Default::default()
        }
    }

    #[test]
    fn a_bounded_trace_stays_bounded_spans_the_flight_and_keeps_the_closest_pair() {
        let mut tr = PlotTrace::new("t", [1.0; 3], None, &[0, 0]).bounded(64);
        let n = 10_000;
        let caps = |tr: &PlotTrace| {
            [
                tr.t.capacity(),
                tr.pos[0].capacity(),
                tr.active_min.capacity(),
            ]
        };
        let mut full = None;
        for k in 0..n {
            // It takes its whole bound at the start and allocates no more.
            match k {
                0 => {
                    full = Some(caps(&tr));
                    assert!(caps(&tr).iter().all(|&c| c >= 64), "{:?}", caps(&tr));
                }
                _ => assert_eq!(Some(caps(&tr)), full, "sample {k}"),
            }
            // The closest approach is one sample in the middle of the flight.
            let d = if k == 5_002 {
                0.25
            } else {
                2.0 + (k % 7) as f64
            };
            tr.push(&sample(k as f64, if k % 3 == 0 { f64::NAN } else { d }));
        }
        assert!(
            tr.t.len() < 64 && tr.t.len() >= 32,
            "{} samples kept",
            tr.t.len()
        );
        assert_eq!(tr.t[0], 0.0);
        assert!(*tr.t.last().unwrap() > 0.95 * n as f64);
        assert_eq!(tr.pos[0].len(), tr.t.len());
        assert_eq!(tr.active_min.len(), tr.t.len());
        let closest = tr.active_min.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(closest, 0.25);
        // An unbounded trace keeps every sample.
        let mut all = PlotTrace::new("t", [1.0; 3], None, &[0, 0]);
        for k in 0..100 {
            all.push(&sample(k as f64, 1.0));
        }
        assert_eq!(all.t.len(), 100);
    }
}
