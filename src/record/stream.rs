//! Streaming a flight to disk in bounded memory.
//!
//! [`Streamer`] takes every tick's [`Sample`]: each one goes into the online summary
//! ([`SummaryAcc`]), the verdict if asked ([`VerdictAcc`]) and the plot trace (the plotted drones only), and every `record_every`-th one
//! (plus the last) is written to the tables at once; nothing grows with the number of ticks but
//! the plot trace of at most [`PLOT_DRONES`](super::output::PLOT_DRONES) drones.
//!
//! The default record rate ([`default_record_every`]) keeps the tables to at most
//! [`ROWS_PER_SIM_SECOND`] drone rows per simulated second: every tick for the shipped flights
//! and up to 1,000 drones at 100 Hz, 10 Hz for 10,000 drones.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::output::{self, io, DroneIds, OutputError, PlotTrace, WIDE_MAX};
use super::recorder::Sample;
use super::scenario::Scenario;
use super::summary::{Summary, SummaryAcc, SummaryHead};
use super::verdict::{Limits, VerdictAcc};

/// Budget of the default record rate: drone rows per simulated second.
pub const ROWS_PER_SIM_SECOND: f64 = 100_000.0;

/// The default record interval (in ticks) of `n` drones at time step `dt`: the smallest that
/// keeps [`ROWS_PER_SIM_SECOND`].
pub fn default_record_every(n: usize, dt: f64) -> usize {
    let every = (n as f64 / (dt * ROWS_PER_SIM_SECOND) - 1e-9).ceil();
    if every.is_finite() && every >= 1.0 {
        every as usize
    } else {
        1
    }
}

/// The record interval (in ticks) for a rate of `hz` at time step `dt`: at least one tick.
pub fn record_every_for_hz(hz: f64, dt: f64) -> Result<usize, OutputError> {
    if !(hz.is_finite() && hz > 0.0) {
        return Err(OutputError(format!(
            "record rate must be a positive number of Hz, got {hz}"
        )));
    }
    Ok(((1.0 / (dt * hz)).round() as usize).max(1))
}

/// Most samples an open-ended flight's plots keep (see [`PlotTrace::bounded`]): memory stays
/// bounded however long it flies, and the plots still have more points than pixels.
pub const OPEN_ENDED_PLOT_SAMPLES: usize = 4096;

/// What [`Streamer`] writes.
#[derive(Debug, Clone, Copy)]
pub struct StreamOptions {
    /// Write every this many ticks to the tables (≥ 1; the last tick is always written).
    pub record_every: usize,
    /// Draw the PNG plots at the end.
    pub plots: bool,
}

/// The open tables of a flight.
enum Tables {
    /// `timeseries.csv`.
    Wide(BufWriter<File>, PathBuf),
    /// `drones.csv` and `swarm.csv`.
    Long {
        drones: BufWriter<File>,
        drones_path: PathBuf,
        swarm: BufWriter<File>,
        swarm_path: PathBuf,
    },
}

fn create(path: PathBuf, header: &str) -> Result<(BufWriter<File>, PathBuf), OutputError> {
    let f = File::create(&path).map_err(|e| io(e, &path))?;
    let mut w = BufWriter::with_capacity(1 << 20, f);
    writeln!(w, "{header}").map_err(|e| io(e, &path))?;
    Ok((w, path))
}

/// A flight being written; see the module docs.
pub struct Streamer {
    dir: PathBuf,
    acc: SummaryAcc,
    verdict: Option<VerdictAcc>,
    trace: Option<PlotTrace>,
    tables: Tables,
    names: Vec<String>,
    networks: Vec<String>,
    sysids: Vec<u8>,
    every: usize,
    tick: usize,
    ticks: usize,
    line: String,
}

impl Streamer {
    /// Open the tables of `sc`'s flight in `dir` (created if needed).
    pub fn create(sc: &Scenario, dir: &Path, opts: StreamOptions) -> Result<Self, OutputError> {
        let ticks = sc.steps() + 1;
        let head = |mg| SummaryHead {
            scenario: sc.name.clone(),
            n: sc.n(),
            dt: sc.dt,
            mg,
            safe_mode: sc.safe.is_some(),
            names: sc.names.clone(),
            ticks,
            t_last: sc.steps() as f64 * sc.dt,
        };
        Self::open(sc, dir, opts, ticks, |mg| SummaryAcc::new(head(mg)))
    }

    /// Like [`Streamer::create`] for a flight whose length is known only at its end (a flight
    /// over MAVLink): `record_dt` is the time between the samples it will be given, every one
    /// of which is written.
    pub fn create_open_ended(
        sc: &Scenario,
        dir: &Path,
        record_dt: f64,
        plots: bool,
    ) -> Result<Self, OutputError> {
        let head = |mg| SummaryHead {
            scenario: sc.name.clone(),
            n: sc.n(),
            dt: record_dt,
            mg,
            safe_mode: sc.safe.is_some(),
            names: sc.names.clone(),
            ticks: 0,
            t_last: f64::INFINITY,
        };
        let opts = StreamOptions {
            record_every: 1,
            plots,
        };
        let mut s = Self::open(sc, dir, opts, usize::MAX, |mg| {
            SummaryAcc::open_ended(head(mg))
        })?;
        s.trace = s.trace.map(|t| t.bounded(OPEN_ENDED_PLOT_SAMPLES));
        Ok(s)
    }

    fn open(
        sc: &Scenario,
        dir: &Path,
        opts: StreamOptions,
        ticks: usize,
        acc: impl FnOnce(Vec<f64>) -> SummaryAcc,
    ) -> Result<Self, OutputError> {
        std::fs::create_dir_all(dir).map_err(|e| io(e, dir))?;
        let n = sc.n();
        let tables = if n <= WIDE_MAX {
            let (w, p) = create(dir.join("timeseries.csv"), &output::wide_header(&sc.names))?;
            Tables::Wide(w, p)
        } else {
            let (drones, drones_path) = create(dir.join("drones.csv"), &output::drones_header())?;
            let (swarm, swarm_path) = create(dir.join("swarm.csv"), &output::swarm_header())?;
            Tables::Long {
                drones,
                drones_path,
                swarm,
                swarm_path,
            }
        };
        let mg: Vec<f64> = sc.params.iter().map(|p| p.mass * p.g).collect();
        let r = [sc.law.r.x, sc.law.r.y, sc.law.r.z];
        let trace = opts.plots.then(|| {
            PlotTrace::new(&sc.name, r, mg.first().copied(), &sc.leader_of)
                .labelled(&sc.names, sc.d_safe())
        });
        Ok(Streamer {
            dir: dir.to_path_buf(),
            acc: acc(mg),
            verdict: None,
            trace,
            tables,
            names: sc.names.clone(),
            networks: sc.networks.clone(),
            sysids: sc.sysids.clone(),
            every: opts.record_every.max(1),
            tick: 0,
            ticks,
            line: String::new(),
        })
    }

    /// Judge the flight against `limits` too: the summary gets a verdict.
    pub fn with_verdict(mut self, limits: Limits) -> Self {
        self.verdict = Some(VerdictAcc::new(limits));
        self
    }

    /// The flight stopped at `t` on a non-finite state of drone `drone` (a verdict reason).
    pub fn halt(&mut self, t: f64, drone: usize) {
        if let Some(v) = &mut self.verdict {
            v.halt(t, drone);
        }
    }

    /// Take one tick: into the summary, the verdict and the plot trace, and into the tables if
    /// it is due.
    pub fn tick(&mut self, s: &Sample) -> Result<(), OutputError> {
        self.acc.add(s);
        if let Some(v) = &mut self.verdict {
            v.add(s);
        }
        if let Some(tr) = &mut self.trace {
            tr.push(s);
        }
        if self.tick.is_multiple_of(self.every) || self.tick + 1 == self.ticks {
            self.write(s)?;
        }
        self.tick += 1;
        Ok(())
    }

    fn write(&mut self, s: &Sample) -> Result<(), OutputError> {
        let line = &mut self.line;
        match &mut self.tables {
            Tables::Wide(w, path) => {
                output::wide_line(line, s);
                writeln!(w, "{line}").map_err(|e| io(e, path))
            }
            Tables::Long {
                drones,
                drones_path,
                swarm,
                swarm_path,
            } => {
                let ids = DroneIds {
                    names: &self.names,
                    networks: &self.networks,
                    sysids: &self.sysids,
                };
                output::drone_lines(line, s, ids);
                drones
                    .write_all(line.as_bytes())
                    .map_err(|e| io(e, drones_path))?;
                output::swarm_line(line, s);
                writeln!(swarm, "{line}").map_err(|e| io(e, swarm_path))
            }
        }
    }

    /// The tracking phase ended with `last`, the last tick taken in it
    /// ([`SummaryAcc::end_tracking`]): the summary's final figures are taken there.
    pub fn end_tracking(&mut self, last: &Sample) {
        self.acc.end_tracking(last);
    }

    /// Close the tables, write `summary.json` (and the plots) and return the summary; `last` is
    /// the last tick taken, `leader_of` maps drones to leaders for the centroid error.
    pub fn finish(self, last: &Sample, leader_of: &[usize]) -> Result<Summary, OutputError> {
        match self.tables {
            Tables::Wide(mut w, path) => w.flush().map_err(|e| io(e, &path))?,
            Tables::Long {
                mut drones,
                drones_path,
                mut swarm,
                swarm_path,
            } => {
                drones.flush().map_err(|e| io(e, &drones_path))?;
                swarm.flush().map_err(|e| io(e, &swarm_path))?;
            }
        }
        let mut summary = self.acc.finish(last, leader_of);
        summary.verdict = self.verdict.map(VerdictAcc::finish);
        output::write_summary(&summary, &self.dir.join("summary.json"))?;
        if let Some(tr) = &self.trace {
            output::write_plots(tr, &self.dir)?;
        }
        Ok(summary)
    }
}
