//! Recording of a run and its summary (`summary.json`'s fixed keys).

use nalgebra::Vector3;
use serde::Serialize;

use super::{rpy_deg, Scenario, Simulation};
use crate::model::quadrotor::tilt;
use crate::swarm::StepStats;

/// One recorded instant.
#[derive(Debug, Clone)]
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
}

/// The fixed keys of `summary.json` (issue 2), plus a few more.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub n: usize,
    pub dt: f64,
    pub steps: usize,
    pub t_end: f64,
    pub min_pair_distance_m: Option<f64>,
    pub t_min_pair_distance_s: Option<f64>,
    pub last_collision_active_s: Option<f64>,
    pub tracking_settled_1cm_s: Option<f64>,
    pub final_tracking_error_m: Vec<f64>,
    pub centroid_tracking_error_m: f64,
    pub final_thrust_n: Vec<f64>,
    pub max_tilt_deg: f64,
    pub min_thrust_n: f64,
    pub max_thrust_n: f64,
    pub max_active_rows: usize,
    pub mean_active_rows: f64,
    pub control_us_per_step: f64,
    // Extras.
    pub hover_thrust_n: Vec<f64>,
    pub max_final_thrust_error_n: f64,
    pub max_tilt_after_12s_deg: Option<f64>,
    pub max_body_rate_rad_s: f64,
}

fn closest_pair(p: &[Vector3<f64>]) -> (f64, [f64; 3]) {
    let mut best = (f64::NAN, [f64::NAN; 3]);
    if p.len() > 400 {
        return best; // only the benchmark runs such swarms; it does not record distances
    }
    for i in 0..p.len() {
        for j in i + 1..p.len() {
            let d = p[i] - p[j];
            let n = d.norm();
            if !(n >= best.0) {
                best = (n, [d.x.abs(), d.y.abs(), d.z.abs()]);
            }
        }
    }
    best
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
        }
    }

    pub fn record(&mut self, sim: &Simulation, stats: StepStats) {
        let leaders = sim.leader_states();
        let sc = &sim.scenario;
        let p: Vec<Vector3<f64>> = sim.states.iter().map(|s| s.p).collect();
        let (closest, closest_dxyz) = closest_pair(&p);
        let mut active_min = f64::NAN;
        let mut active_min_dxyz = [f64::NAN; 3];
        for &(i, j) in sim.law.pairs() {
            let d = p[i as usize] - p[j as usize];
            let n = d.norm();
            if !(n >= active_min) {
                active_min = n;
            }
            for a in 0..3 {
                if !(d[a].abs() >= active_min_dxyz[a]) {
                    active_min_dxyz[a] = d[a].abs();
                }
            }
        }
        let sample = Sample {
            t: sim.t,
            pos: p.iter().map(|v| [v.x, v.y, v.z]).collect(),
            vel: sim.states.iter().map(|s| [s.v.x, s.v.y, s.v.z]).collect(),
            rpy_deg: sim.states.iter().map(|s| rpy_deg(&s.q)).collect(),
            rates: sim.states.iter().map(|s| [s.w.x, s.w.y, s.w.z]).collect(),
            thrust: sim.states.iter().map(|s| s.ft).collect(),
            tracking_error: sim
                .states
                .iter()
                .zip(&sc.leader_of)
                .map(|(s, &k)| (s.p - leaders[k].p[0]).norm())
                .collect(),
            leaders: leaders
                .iter()
                .map(|l| [l.p[0].x, l.p[0].y, l.p[0].z])
                .collect(),
            stats,
            closest,
            closest_dxyz,
            active_min,
            active_min_dxyz,
            max_tilt_deg: sim
                .states
                .iter()
                .map(|s| tilt(&s.q).to_degrees())
                .fold(0.0, f64::max),
            control_s: sim.last_control_s,
        };
        self.samples.push(sample);
    }

    /// The summary of the run; `leader_of` maps drones to leaders for the centroid error.
    pub fn summary(&self, leader_of: &[usize]) -> Summary {
        let s = &self.samples;
        let last = s
            .last()
            .expect("a run records at least the initial and final state");
        let mut min_d: Option<(f64, f64)> = None;
        let mut last_active = None;
        let mut last_unsettled: Option<f64> = None;
        let (mut max_tilt, mut min_f, mut max_f, mut max_rows, mut sum_rows, mut max_rate) =
            (0.0f64, f64::INFINITY, 0.0f64, 0, 0usize, 0.0f64);
        let mut max_tilt_12: Option<f64> = None;
        let mut control = 0.0;
        for x in s {
            if x.closest.is_finite() && min_d.is_none_or(|(d, _)| x.closest < d) {
                min_d = Some((x.closest, x.t));
            }
            let rows = x.stats.collision_rows;
            if rows > 0 {
                last_active = Some(x.t);
            }
            if x.tracking_error.iter().any(|e| *e > 0.01) {
                last_unsettled = Some(x.t);
            }
            max_tilt = max_tilt.max(x.max_tilt_deg);
            if x.t > 12.0 {
                max_tilt_12 = Some(max_tilt_12.unwrap_or(0.0f64).max(x.max_tilt_deg));
            }
            for &f in &x.thrust {
                min_f = min_f.min(f);
                max_f = max_f.max(f);
            }
            for r in &x.rates {
                max_rate = max_rate.max(r[0].hypot(r[1]).hypot(r[2]));
            }
            max_rows = max_rows.max(rows);
            sum_rows += rows;
            control += x.control_s;
        }
        let settled = match last_unsettled {
            None => Some(0.0),
            Some(t) if t < last.t => Some(t + self.dt),
            Some(_) => None,
        };
        // Centroid error: mean position vs mean of the tracked leaders.
        let n = self.n as f64;
        let mut c = Vector3::zeros();
        let mut cl = Vector3::zeros();
        for (p, &k) in last.pos.iter().zip(leader_of) {
            c += Vector3::from(*p) / n;
            cl += Vector3::from(last.leaders[k]) / n;
        }
        let max_final_thrust_error_n = last
            .thrust
            .iter()
            .zip(&self.mg)
            .map(|(f, mg)| (f - mg).abs())
            .fold(0.0, f64::max);
        Summary {
            scenario: self.name.clone(),
            n: self.n,
            dt: self.dt,
            steps: s.len() - 1,
            t_end: last.t,
            min_pair_distance_m: min_d.map(|x| x.0),
            t_min_pair_distance_s: min_d.map(|x| x.1),
            last_collision_active_s: last_active,
            tracking_settled_1cm_s: settled,
            final_tracking_error_m: last.tracking_error.clone(),
            centroid_tracking_error_m: (c - cl).norm(),
            final_thrust_n: last.thrust.clone(),
            max_tilt_deg: max_tilt,
            min_thrust_n: min_f,
            max_thrust_n: max_f,
            max_active_rows: max_rows,
            mean_active_rows: sum_rows as f64 / s.len() as f64,
            control_us_per_step: 1e6 * control / s.len() as f64,
            hover_thrust_n: self.mg.clone(),
            max_final_thrust_error_n,
            max_tilt_after_12s_deg: max_tilt_12,
            max_body_rate_rad_s: max_rate,
        }
    }
}
