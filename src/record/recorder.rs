//! The in-memory recording of a run: every sample kept (the service's flights, the sweep's
//! small runs); [`Recorder::summary`] runs them through [`SummaryAcc`].

use nalgebra::UnitQuaternion;

use crate::swarm::StepStats;

use super::scenario::Scenario;
use super::summary::{Summary, SummaryAcc, SummaryHead};

/// One recorded instant.
#[derive(Debug, Clone, Default)]
pub struct Sample {
    pub t: f64,
    /// Per drone: position, velocity (ENU), roll/pitch/yaw (deg), body rates (rad/s), thrust (N),
    /// tracking error (m).
    pub pos: Vec<[f64; 3]>,
    pub vel: Vec<[f64; 3]>,
    pub rpy_deg: Vec<[f64; 3]>,
    pub rates: Vec<[f64; 3]>,
    pub thrust: Vec<f64>,
    pub tracking_error: Vec<f64>,
    pub leaders: Vec<[f64; 3]>,
    pub stats: StepStats,
    /// Closest pair over all pairs: distance and |Δx|, |Δy|, |Δz| of that pair (NaN if N < 2).
    pub closest: f64,
    pub closest_dxyz: [f64; 3],
    /// Over the active pairs only (the paper's Fig. 2/4): min distance and min |Δ| per axis;
    /// NaN when no pair is active.
    pub active_min: f64,
    pub active_min_dxyz: [f64; 3],
    pub max_tilt_deg: f64,
    pub control_s: f64,
    /// Largest |p| or |q| over the drones (rad/s).
    pub max_pq_rad_s: f64,
    /// Smallest envelope margins over the drones: thrust (units of m g, to the nearer limit),
    /// tilt (deg), roll/pitch rate (rad/s); NaN without an `[envelope]` or for a limit that is off.
    pub margins: [f64; 3],
}

/// Everything a run produced.
#[derive(Debug, Clone)]
pub struct Recorder {
    pub name: String,
    pub n: usize,
    pub dt: f64,
    pub mg: Vec<f64>,
    pub r: [f64; 3],
    pub samples: Vec<Sample>,
    /// Safe mode is on (`[collision] model = "sphere"` or an `[envelope]`).
    pub safe_mode: bool,
    /// The config's vehicle names, config order ([`super::names`]).
    pub names: Vec<String>,
    /// The sphere rows' `d_safe` (m); `None` with the cuboid rows ([`Scenario::d_safe`]).
    pub d_safe: Option<f64>,
    /// Index of the last sample of the tracking phase, when it ended before the last sample
    /// (a MAVLink flight that went on to land; [`SummaryAcc::end_tracking`]).
    pub tracking_end: Option<usize>,
}

impl Recorder {
    pub fn new(sc: &Scenario) -> Self {
        Recorder {
            name: sc.name.clone(),
            n: sc.n(),
            dt: sc.dt,
            mg: sc.params.iter().map(|p| p.mass * p.g).collect(),
            r: [sc.law.r.x, sc.law.r.y, sc.law.r.z],
            samples: Vec::with_capacity(sc.steps() + 1),
            safe_mode: sc.safe.is_some(),
            names: sc.names.clone(),
            d_safe: sc.d_safe(),
            tracking_end: None,
        }
    }

    /// What the summary of `ticks` samples ending at `t_last` needs up front.
    pub fn summary_head(&self, ticks: usize, t_last: f64) -> SummaryHead {
        SummaryHead {
            scenario: self.name.clone(),
            n: self.n,
            dt: self.dt,
            mg: self.mg.clone(),
            safe_mode: self.safe_mode,
            names: self.names.clone(),
            ticks,
            t_last,
        }
    }

    /// The summary of the run; `leader_of` maps drones to leaders for the centroid error.
    pub fn summary(&self, leader_of: &[usize]) -> Summary {
        let last = self
            .samples
            .last()
            .expect("a run records at least the initial and final state");
        let mut acc = SummaryAcc::new(self.summary_head(self.samples.len(), last.t));
        for (k, x) in self.samples.iter().enumerate() {
            acc.add(x);
            if self.tracking_end == Some(k) {
                acc.end_tracking(x);
            }
        }
        acc.finish(last, leader_of)
    }
}

/// Roll, pitch, yaw in degrees (ZYX, eq. 13).
pub fn rpy_deg(q: &UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = crate::model::quadrotor::euler_zyx(q);
    [r.to_degrees(), p.to_degrees(), y.to_degrees()]
}
