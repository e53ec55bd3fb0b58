//! A finished run read back for the view: the positions and tracking errors of every recorded
//! tick, from `timeseries.csv` (up to 100 vehicles) or from the long tables `drones.csv` and
//! `swarm.csv` (larger swarms), as `swarmctl sim`, `run` and `demo` write them (see
//! [`crate::record::output`]).
//!
//! Every recorded tick is one frame, kept in memory as `f32` (10,000 vehicles take 160 kB a
//! frame). [`Replay::snapshot_at`] gives the frame at or before a time, so what the view sends
//! is what the table holds at that time, with no interpolation.

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use super::snapshot::{Closest, Meta, Mode, ReplayRange, Snapshot, VehicleView};

/// Up to this many vehicles the closest pair of every frame is found (all pairs); above, the
/// recorded distance is shown without its pair.
const CLOSEST_PAIR_MAX: usize = 300;

/// A finished run could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{0}: no timeseries.csv, nor drones.csv and swarm.csv (not the output folder of `swarmctl sim`, `run` or `demo`?)")]
    NoTables(PathBuf),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: line {line}: {message}")]
    Bad {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{0}: no recorded tick")]
    Empty(PathBuf),
}

/// One recorded tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub t: f64,
    /// `3n` ENU coordinates.
    pub pos: Vec<f32>,
    pub tracking_error: Vec<f32>,
    /// The recorded closest distance (NaN when none was recorded).
    pub closest_m: f64,
    pub closest_pair: Option<(u32, u32)>,
}

/// A finished run, every recorded tick in time order.
#[derive(Debug, Clone)]
pub struct Replay {
    pub meta: Meta,
    pub frames: Vec<Frame>,
}

impl Replay {
    /// Read the run in `dir`.
    pub fn read(dir: &Path) -> Result<Replay, ReplayError> {
        let wide = dir.join("timeseries.csv");
        let (drones, swarm) = (dir.join("drones.csv"), dir.join("swarm.csv"));
        let (mut meta, mut frames) = if wide.is_file() {
            read_wide(&wide)?
        } else if drones.is_file() {
            read_long(&drones, swarm.is_file().then_some(swarm.as_path()))?
        } else {
            return Err(ReplayError::NoTables(dir.to_path_buf()));
        };
        let (Some(first), Some(last)) = (frames.first(), frames.last()) else {
            return Err(ReplayError::Empty(dir.to_path_buf()));
        };
        meta.replay = Some(ReplayRange {
            t0: first.t,
            t1: last.t,
            frames: frames.len(),
        });
        meta.scenario = scenario_name(dir);
        if meta.names.len() <= CLOSEST_PAIR_MAX {
            for f in &mut frames {
                f.closest_pair = closest_pair(&f.pos);
            }
        }
        Ok(Replay { meta, frames })
    }

    /// Number of vehicles.
    pub fn n(&self) -> usize {
        self.meta.names.len()
    }

    /// Index of the frame at or before `t` (the first one before the start).
    pub fn frame_index(&self, t: f64) -> usize {
        self.frames.partition_point(|f| f.t <= t).saturating_sub(1)
    }

    /// The view of frame `k`.
    pub fn snapshot(&self, k: usize) -> Snapshot {
        let f = &self.frames[k.min(self.frames.len() - 1)];
        let vehicles = (0..self.n())
            .map(|i| VehicleView {
                pos: [f.pos[3 * i], f.pos[3 * i + 1], f.pos[3 * i + 2]],
                target: None,
                mode: Mode::Recorded,
                armed: false,
                link_age_s: f32::NAN,
                tracking_error_m: f.tracking_error[i],
            })
            .collect();
        Snapshot {
            t: f.t,
            phase: "replay".into(),
            vehicles,
            pairs: Vec::new(),
            closest: f.closest_m.is_finite().then_some(Closest {
                pair: f.closest_pair,
                distance_m: f.closest_m,
            }),
            loop_us: f64::NAN,
            missed: 0,
        }
    }

    /// The view at time `t` (the frame at or before it).
    pub fn snapshot_at(&self, t: f64) -> Snapshot {
        self.snapshot(self.frame_index(t))
    }
}

/// The scenario's name from `summary.json`, else the folder's name.
fn scenario_name(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
        .and_then(|v| v["scenario"].as_str().map(str::to_string))
        .unwrap_or_else(|| {
            dir.file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into())
        })
}

/// The closest pair of `3n` coordinates (all pairs).
fn closest_pair(pos: &[f32]) -> Option<(u32, u32)> {
    let n = pos.len() / 3;
    let mut best: Option<(f32, u32, u32)> = None;
    for i in 0..n {
        for j in i + 1..n {
            let d: f32 = (0..3)
                .map(|a| (pos[3 * i + a] - pos[3 * j + a]).powi(2))
                .sum();
            if best.is_none_or(|(b, _, _)| d < b) {
                best = Some((d, i as u32, j as u32));
            }
        }
    }
    best.map(|(_, i, j)| (i, j))
}

/// The lines of a CSV file after its header, with their line numbers.
struct Csv {
    path: PathBuf,
    header: Vec<String>,
    lines: std::io::Lines<BufReader<std::fs::File>>,
    line: usize,
}

impl Csv {
    fn open(path: &Path) -> Result<Csv, ReplayError> {
        let io = |source| ReplayError::Io {
            path: path.to_path_buf(),
            source,
        };
        let f = std::fs::File::open(path).map_err(io)?;
        let mut lines = BufReader::with_capacity(1 << 20, f).lines();
        let header = match lines.next() {
            Some(h) => h.map_err(io)?,
            None => return Err(ReplayError::Empty(path.to_path_buf())),
        };
        Ok(Csv {
            path: path.to_path_buf(),
            header: header.split(',').map(str::to_string).collect(),
            lines,
            line: 1,
        })
    }

    fn column(&self, name: &str) -> Result<usize, ReplayError> {
        self.header
            .iter()
            .position(|c| c == name)
            .ok_or_else(|| self.bad(format!("no column `{name}`")))
    }

    fn bad(&self, message: String) -> ReplayError {
        ReplayError::Bad {
            path: self.path.clone(),
            line: self.line,
            message,
        }
    }

    /// The next row, split at the commas.
    fn next_row(&mut self, row: &mut Vec<String>) -> Result<bool, ReplayError> {
        let Some(l) = self.lines.next() else {
            return Ok(false);
        };
        self.line += 1;
        let l = l.map_err(|source| ReplayError::Io {
            path: self.path.clone(),
            source,
        })?;
        row.clear();
        row.extend(l.split(',').map(str::to_string));
        if row.len() != self.header.len() {
            return Err(self.bad(format!(
                "{} fields, the header has {}",
                row.len(),
                self.header.len()
            )));
        }
        Ok(true)
    }

    fn num(&self, row: &[String], k: usize) -> Result<f64, ReplayError> {
        row[k].parse::<f64>().map_err(|_| {
            self.bad(format!(
                "`{}`: `{}` is not a number",
                self.header[k], row[k]
            ))
        })
    }
}

/// `timeseries.csv`: one row per tick, `x_<v>`, `y_<v>`, `z_<v>`, `tracking_error_m_<v>` per
/// vehicle, `<v>` its name as the header writes it (the `x_` columns give the vehicles in order).
fn read_wide(path: &Path) -> Result<(Meta, Vec<Frame>), ReplayError> {
    let mut csv = Csv::open(path)?;
    let vehicles: Vec<String> = csv
        .header
        .iter()
        .filter_map(|c| c.strip_prefix("x_"))
        .map(str::to_string)
        .collect();
    let n = vehicles.len();
    let t_col = csv.column("t")?;
    let closest_col = csv.column("closest_m")?;
    let mut cols = Vec::with_capacity(4 * n);
    for v in &vehicles {
        for c in ["x", "y", "z", "tracking_error_m"] {
            cols.push(csv.column(&format!("{c}_{v}"))?);
        }
    }
    let mut frames = Vec::new();
    let mut row = Vec::new();
    while csv.next_row(&mut row)? {
        let mut f = Frame {
            t: csv.num(&row, t_col)?,
            pos: Vec::with_capacity(3 * n),
            tracking_error: Vec::with_capacity(n),
            closest_m: csv.num(&row, closest_col)?,
            closest_pair: None,
        };
        for c in cols.chunks(4) {
            for &k in &c[..3] {
                f.pos.push(csv.num(&row, k)? as f32);
            }
            f.tracking_error.push(csv.num(&row, c[3])? as f32);
        }
        frames.push(f);
    }
    let meta = Meta {
        names: vehicles,
        networks: vec![String::new(); n],
        sysids: vec![0; n],
        ..Meta::default()
    };
    Ok((meta, frames))
}

/// `drones.csv` (one row per vehicle per tick, the ticks in order, the vehicles in the same
/// order in each) and the closest distance of each tick from `swarm.csv`.
fn read_long(path: &Path, swarm: Option<&Path>) -> Result<(Meta, Vec<Frame>), ReplayError> {
    let mut csv = Csv::open(path)?;
    let [t, name, network, sysid, x, y, z, te] = [
        "t",
        "drone",
        "network",
        "sysid",
        "x",
        "y",
        "z",
        "tracking_error_m",
    ]
    .map(|c| csv.column(c));
    let (t, name, network, sysid, te) = (t?, name?, network?, sysid?, te?);
    let xyz = [x?, y?, z?];
    let mut meta = Meta::default();
    let mut frames: Vec<Frame> = Vec::new();
    let mut row = Vec::new();
    while csv.next_row(&mut row)? {
        let tk = csv.num(&row, t)?;
        let new_tick = frames.last().is_none_or(|f| row[t] != format_t(f.t));
        if new_tick {
            if let Some(f) = frames.last() {
                if f.tracking_error.len() != meta.names.len() {
                    return Err(csv.bad(format!(
                        "the tick at t = {} has {} vehicles, the first has {}",
                        f.t,
                        f.tracking_error.len(),
                        meta.names.len()
                    )));
                }
            }
            frames.push(Frame {
                t: tk,
                pos: Vec::with_capacity(3 * meta.names.len()),
                tracking_error: Vec::with_capacity(meta.names.len()),
                closest_m: f64::NAN,
                closest_pair: None,
            });
        }
        if frames.len() == 1 {
            meta.names.push(row[name].clone());
            meta.networks.push(row[network].clone());
            meta.sysids
                .push(csv.num(&row, sysid)?.clamp(0.0, 255.0) as u8);
        }
        let f = frames.last_mut().expect("pushed above");
        for &k in &xyz {
            let v = csv.num(&row, k)? as f32;
            f.pos.push(v);
        }
        let e = csv.num(&row, te)? as f32;
        f.tracking_error.push(e);
    }
    if let Some(f) = frames.last() {
        if f.tracking_error.len() != meta.names.len() {
            return Err(csv.bad(format!("the last tick is cut short (t = {})", f.t)));
        }
    }
    if let Some(swarm) = swarm {
        closest_of_swarm(swarm, &mut frames)?;
    }
    Ok((meta, frames))
}

/// `t` as the tables write it (the long table's ticks are told apart by this text).
fn format_t(t: f64) -> String {
    format!("{t:.4}")
}

/// Each frame's closest distance from `swarm.csv`, matched by time.
fn closest_of_swarm(path: &Path, frames: &mut [Frame]) -> Result<(), ReplayError> {
    let mut csv = Csv::open(path)?;
    let (t, closest) = (csv.column("t")?, csv.column("closest_m")?);
    let at: HashMap<String, usize> = frames
        .iter()
        .enumerate()
        .map(|(k, f)| (format_t(f.t), k))
        .collect();
    let mut row = Vec::new();
    while csv.next_row(&mut row)? {
        if let Some(&k) = at.get(&row[t]) {
            frames[k].closest_m = csv.num(&row, closest)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::output::{self, DroneIds};
    use crate::record::Sample;

    fn sample(t: f64, n: usize) -> Sample {
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|i| [i as f64 * 2.0 + t, -(i as f64), 1.0 + 0.5 * t])
            .collect();
        Sample {
            t,
            vel: vec![[0.0; 3]; n],
            rpy_deg: vec![[0.0; 3]; n],
            rates: vec![[0.0; 3]; n],
            thrust: vec![5.0; n],
            tracking_error: (0..n).map(|i| 0.01 * i as f64 + t).collect(),
            leaders: vec![],
            closest: 2.0 + t,
            pos,
            ..Sample::default()
        }
    }

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("swarmctl-view-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// The tables as the recorder writes them, `ticks` ticks of `n` drones.
    fn write_tables(d: &Path, n: usize, ticks: usize, wide: bool) {
        let mut line = String::new();
        let names: Vec<String> = (0..n).map(|i| format!("v{i}")).collect();
        if wide {
            let mut text = output::wide_header(&names) + "\n";
            for k in 0..ticks {
                output::wide_line(&mut line, &sample(k as f64 * 0.1, n));
                text += &line;
                text.push('\n');
            }
            std::fs::write(d.join("timeseries.csv"), text).unwrap();
            return;
        }
        let networks = vec!["net".to_string(); n];
        let sysids: Vec<u8> = (0..n).map(|i| (i % 250 + 1) as u8).collect();
        let ids = DroneIds {
            names: &names,
            networks: &networks,
            sysids: &sysids,
        };
        let mut drones = output::drones_header() + "\n";
        let mut swarm = output::swarm_header() + "\n";
        for k in 0..ticks {
            let s = sample(k as f64 * 0.1, n);
            output::drone_lines(&mut line, &s, ids);
            drones += &line;
            output::swarm_line(&mut line, &s);
            swarm += &line;
            swarm.push('\n');
        }
        std::fs::write(d.join("drones.csv"), drones).unwrap();
        std::fs::write(d.join("swarm.csv"), swarm).unwrap();
    }

    fn check(r: &Replay, n: usize, ticks: usize) {
        assert_eq!(r.n(), n);
        assert_eq!(r.frames.len(), ticks);
        let range = r.meta.replay.unwrap();
        assert_eq!((range.t0, range.frames), (0.0, ticks));
        assert!((range.t1 - (ticks - 1) as f64 * 0.1).abs() < 1e-9);
        for (k, f) in r.frames.iter().enumerate() {
            let s = sample(k as f64 * 0.1, n);
            assert!((f.t - s.t).abs() < 1e-9);
            for i in 0..n {
                for a in 0..3 {
                    // f32: 7 significant digits.
                    let x = s.pos[i][a];
                    assert!((f.pos[3 * i + a] as f64 - x).abs() <= 1e-6 * (1.0 + x.abs()));
                }
                assert!((f.tracking_error[i] as f64 - s.tracking_error[i]).abs() < 1e-5);
            }
            assert!((f.closest_m - s.closest).abs() < 1e-6);
        }
    }

    #[test]
    fn the_wide_table_reads_back_every_tick_and_vehicle() {
        let d = dir("wide");
        write_tables(&d, 4, 7, true);
        let r = Replay::read(&d).unwrap();
        check(&r, 4, 7);
        // Neighbours along x 2 m apart: the first pair is the closest.
        assert_eq!(r.frames[3].closest_pair, Some((0, 1)));
        // The frame at or before a time; the first before the start, the last after the end.
        assert_eq!(r.frame_index(0.25), 2);
        assert_eq!(r.frame_index(-1.0), 0);
        assert_eq!(r.frame_index(99.0), 6);
        let s = r.snapshot_at(0.31);
        assert!((s.t - 0.3).abs() < 1e-9);
        assert_eq!(s.vehicles[2].pos, [4.3, -2.0, 1.15]);
        assert_eq!(s.closest.unwrap().pair, Some((0, 1)));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn the_long_tables_read_back_names_networks_and_the_closest_distance() {
        let d = dir("long");
        write_tables(&d, 301, 5, false);
        let r = Replay::read(&d).unwrap();
        check(&r, 301, 5);
        assert_eq!(r.meta.names[7], "v7");
        assert_eq!(r.meta.networks[7], "net");
        assert_eq!(r.meta.sysids[300], 51);
        assert_eq!(r.frames[0].closest_pair, None, "above CLOSEST_PAIR_MAX");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_bad_table_is_an_error_naming_the_file_and_line() {
        let d = dir("bad");
        assert!(matches!(Replay::read(&d), Err(ReplayError::NoTables(_))));
        write_tables(&d, 3, 3, true);
        let p = d.join("timeseries.csv");
        let text = std::fs::read_to_string(&p).unwrap();
        let cut: Vec<&str> = text.lines().collect();
        std::fs::write(&p, format!("{}\n{}\n1,2\n", cut[0], cut[1])).unwrap();
        let e = Replay::read(&d).unwrap_err().to_string();
        assert!(e.contains("timeseries.csv: line 3"), "{e}");
        std::fs::write(&p, format!("{}\n", cut[0])).unwrap();
        assert!(matches!(Replay::read(&d), Err(ReplayError::Empty(_))));
        std::fs::remove_dir_all(&d).unwrap();
    }
}
