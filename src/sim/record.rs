//! Recording of a run and its summary (`summary.json`'s fixed keys).

// `!(x > y)` is deliberate: it is true for NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::Vector3;
use serde::Serialize;

use super::{rpy_deg, Scenario, Simulation};
use crate::model::quadrotor::tilt;
use crate::model::{Kinematics, Params};
use crate::swarm::envelope::{self, EnvelopeSettings};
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
    pub envelope: Option<EnvelopeSettings>,
    params: Vec<Params>,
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
    // Safe mode (issue 7).
    pub safe_mode: bool,
    /// Closest pair after the first second (start transients excluded).
    pub closest_after_1s_m: Option<f64>,
    /// Thrust range over all drones and samples in units of m g.
    pub min_thrust_mg: f64,
    pub max_thrust_mg: f64,
    /// Largest |p| or |q| (the rates the envelope limits), rad/s.
    pub max_roll_pitch_rate_rad_s: f64,
    pub max_envelope_rows: usize,
    pub mean_envelope_rows: f64,
    /// Mean active rows per class: tracking, collision (separation or cuboid), thrust, tilt, rate.
    pub mean_rows_by_class: RowsByClass,
    pub max_rows_by_class: RowsByClass,
    /// Rows switched on/off during the last 5 s (0 = the active set has come to rest).
    pub active_set_changes_last_5s: usize,
    /// Ticks on which pulling rows were released and eq. 12 was solved a second time.
    pub second_solve_ticks: usize,
    /// Smallest envelope margins over the run (null without that limit); negative = exceeded.
    pub min_thrust_margin_mg: Option<f64>,
    pub min_tilt_margin_deg: Option<f64>,
    pub min_rate_margin_rad_s: Option<f64>,
}

/// Row counts per priority class.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct RowsByClass {
    pub tracking: f64,
    pub collision: f64,
    pub thrust: f64,
    pub tilt: f64,
    pub rate: f64,
}

impl RowsByClass {
    fn of(s: &StepStats) -> Self {
        RowsByClass {
            tracking: s.tracking_rows as f64,
            collision: s.collision_rows as f64,
            thrust: s.thrust_rows as f64,
            tilt: s.tilt_rows as f64,
            rate: s.rate_rows as f64,
        }
    }
    fn max(self, o: Self) -> Self {
        RowsByClass {
            tracking: self.tracking.max(o.tracking),
            collision: self.collision.max(o.collision),
            thrust: self.thrust.max(o.thrust),
            tilt: self.tilt.max(o.tilt),
            rate: self.rate.max(o.rate),
        }
    }
    fn add(self, o: Self, w: f64) -> Self {
        RowsByClass {
            tracking: self.tracking + w * o.tracking,
            collision: self.collision + w * o.collision,
            thrust: self.thrust + w * o.thrust,
            tilt: self.tilt + w * o.tilt,
            rate: self.rate + w * o.rate,
        }
    }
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
            safe_mode: sc.safe.is_some(),
            envelope: sc.safe.as_ref().and_then(|s| s.envelope.clone()),
            params: sc.params.clone(),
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
            max_pq_rad_s: sim
                .states
                .iter()
                .map(|s| s.w.x.abs().max(s.w.y.abs()))
                .fold(0.0, f64::max),
            margins: match &self.envelope {
                None => [f64::NAN; 3],
                Some(e) => {
                    let mut m = [f64::INFINITY; 3];
                    for (s, par) in sim.states.iter().zip(&self.params) {
                        let k = Kinematics::from_state(s, par, Vector3::zeros());
                        let x = envelope::margins(&k, par, e);
                        m[0] = m[0].min(x[0] / (par.mass * par.g));
                        m[1] = m[1].min(x[1].to_degrees());
                        m[2] = m[2].min(x[2]);
                    }
                    m.map(|v| if v.is_finite() { v } else { f64::NAN })
                }
            },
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
        let mut closest_1s: Option<f64> = None;
        let (mut min_mg, mut max_mg, mut max_pq) = (f64::INFINITY, 0.0f64, 0.0f64);
        let (mut max_env, mut sum_env) = (0usize, 0usize);
        let (mut mean_cls, mut max_cls) = (RowsByClass::default(), RowsByClass::default());
        let mut changes_5 = 0usize;
        let mut second_solves = 0usize;
        let mut margin: [Option<f64>; 3] = [None; 3];
        let w = 1.0 / s.len() as f64;
        for x in s {
            if x.t >= 1.0 && x.closest.is_finite() {
                closest_1s = Some(closest_1s.map_or(x.closest, |d: f64| d.min(x.closest)));
            }
            for (f, mg) in x.thrust.iter().zip(&self.mg) {
                min_mg = min_mg.min(f / mg);
                max_mg = max_mg.max(f / mg);
            }
            max_pq = max_pq.max(x.max_pq_rad_s);
            max_env = max_env.max(x.stats.envelope_rows);
            sum_env += x.stats.envelope_rows;
            let c = RowsByClass::of(&x.stats);
            mean_cls = mean_cls.add(c, w);
            max_cls = max_cls.max(c);
            second_solves += (x.stats.released_rows > 0) as usize;
            if x.t > last.t - 5.0 {
                changes_5 += x.stats.set_changes;
            }
            for (m, v) in margin.iter_mut().zip(x.margins) {
                if v.is_finite() {
                    *m = Some(m.map_or(v, |o: f64| o.min(v)));
                }
            }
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
            safe_mode: self.safe_mode,
            closest_after_1s_m: closest_1s,
            min_thrust_mg: min_mg,
            max_thrust_mg: max_mg,
            max_roll_pitch_rate_rad_s: max_pq,
            max_envelope_rows: max_env,
            mean_envelope_rows: sum_env as f64 * w,
            mean_rows_by_class: mean_cls,
            max_rows_by_class: max_cls,
            active_set_changes_last_5s: changes_5,
            second_solve_ticks: second_solves,
            min_thrust_margin_mg: margin[0],
            min_tilt_margin_deg: margin[1],
            min_rate_margin_rad_s: margin[2],
        }
    }
}
