//! `summary.json`: the figures of a run, computed online from every tick.
//!
//! [`SummaryAcc`] takes the ticks one at a time ([`SummaryAcc::add`]) and keeps only running
//! minima, maxima and sums, so a flight of any length and size is summarised in memory
//! proportional to the number of drones. The in-memory [`Recorder`](super::Recorder) feeds its
//! samples to the same accumulator.

use std::collections::VecDeque;

use nalgebra::Vector3;
use serde::Serialize;

use super::recorder::Sample;
use super::verdict::Verdict;
use crate::swarm::StepStats;

/// The fixed keys of `summary.json`, plus a few more.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub n: usize,
    /// The config's vehicle names: the order of every per-drone list below, as in the CSV
    /// columns and the plots ([`super::names`]).
    pub drones: Vec<String>,
    pub dt: f64,
    pub steps: usize,
    pub t_end: f64,
    pub min_pair_distance_m: Option<f64>,
    pub t_min_pair_distance_s: Option<f64>,
    pub last_collision_active_s: Option<f64>,
    pub tracking_settled_1cm_s: Option<f64>,
    /// Tracking error and thrust per drone, and the centroid error, at the end of the last
    /// tracking phase: the flight's last tick in the simulator, the last sample of the mission
    /// before the approach to land in a MAVLink flight (not after landing, when the drones sit
    /// on the ground away from their leaders); when and which in the two keys that follow.
    pub final_tracking_error_m: Vec<f64>,
    pub centroid_tracking_error_m: f64,
    pub final_thrust_n: Vec<f64>,
    /// The time of the sample the `final_*` and centroid figures are taken at (s)...
    pub final_figures_at_s: f64,
    /// ... and what it is: `"end of flight"` or `"end of mission, before landing"`.
    pub final_figures_at: &'static str,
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
    // Safe mode.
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
    /// Pass or fail, and why ([`super::verdict`]); absent where the flight was not judged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verdict: Option<Verdict>,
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

/// What a run's summary needs before its first tick.
#[derive(Debug, Clone)]
pub struct SummaryHead {
    pub scenario: String,
    pub n: usize,
    pub dt: f64,
    /// Hover thrust m g of every drone (N).
    pub mg: Vec<f64>,
    pub safe_mode: bool,
    /// The config's vehicle names.
    pub names: Vec<String>,
    /// How many ticks will be added, and the time of the last one (s).
    pub ticks: usize,
    pub t_last: f64,
}

/// The running figures of [`Summary`] over the ticks added so far.
#[derive(Debug, Clone)]
pub struct SummaryAcc {
    head: SummaryHead,
    /// Weight of one tick in the means.
    w: f64,
    min_d: Option<(f64, f64)>,
    last_active: Option<f64>,
    last_unsettled: Option<f64>,
    max_tilt: f64,
    min_f: f64,
    max_f: f64,
    max_rows: usize,
    sum_rows: usize,
    max_rate: f64,
    max_tilt_12: Option<f64>,
    control: f64,
    closest_1s: Option<f64>,
    min_mg: f64,
    max_mg: f64,
    max_pq: f64,
    max_env: usize,
    sum_env: usize,
    mean_cls: RowsByClass,
    max_cls: RowsByClass,
    changes_5: usize,
    second_solves: usize,
    margin: [Option<f64>; 3],
    /// The last sample of the tracking phase, once it ended ([`SummaryAcc::end_tracking`]).
    tracking_end: Option<Sample>,
    /// Set when the number of ticks is not known up front (a flight over MAVLink).
    open: Option<OpenEnded>,
}

/// What an open-ended summary keeps to finish without knowing its length up front: the ticks
/// added, and the active-set changes of the last 5 s (bounded by the record rate).
#[derive(Debug, Clone, Default)]
struct OpenEnded {
    added: usize,
    recent_changes: VecDeque<(f64, usize)>,
}

impl SummaryAcc {
    pub fn new(head: SummaryHead) -> Self {
        SummaryAcc {
            w: 1.0 / head.ticks as f64,
            head,
            min_d: None,
            last_active: None,
            last_unsettled: None,
            max_tilt: 0.0,
            min_f: f64::INFINITY,
            max_f: 0.0,
            max_rows: 0,
            sum_rows: 0,
            max_rate: 0.0,
            max_tilt_12: None,
            control: 0.0,
            closest_1s: None,
            min_mg: f64::INFINITY,
            max_mg: 0.0,
            max_pq: 0.0,
            max_env: 0,
            sum_env: 0,
            mean_cls: RowsByClass::default(),
            max_cls: RowsByClass::default(),
            changes_5: 0,
            second_solves: 0,
            margin: [None; 3],
            tracking_end: None,
            open: None,
        }
    }

    /// A summary of a flight whose length is known only at its end: `head.ticks` and
    /// `head.t_last` are ignored; the means are taken over the ticks added.
    pub fn open_ended(head: SummaryHead) -> Self {
        let mut acc = SummaryAcc::new(SummaryHead {
            ticks: 1,
            t_last: f64::INFINITY,
            ..head
        });
        acc.open = Some(OpenEnded::default());
        acc
    }

    /// Take one tick into the figures.
    pub fn add(&mut self, x: &Sample) {
        if x.t >= 1.0 && x.closest.is_finite() {
            self.closest_1s = Some(self.closest_1s.map_or(x.closest, |d| d.min(x.closest)));
        }
        for (f, mg) in x.thrust.iter().zip(&self.head.mg) {
            self.min_mg = self.min_mg.min(f / mg);
            self.max_mg = self.max_mg.max(f / mg);
        }
        self.max_pq = self.max_pq.max(x.max_pq_rad_s);
        self.max_env = self.max_env.max(x.stats.envelope_rows);
        self.sum_env += x.stats.envelope_rows;
        let c = RowsByClass::of(&x.stats);
        self.mean_cls = self.mean_cls.add(c, self.w);
        self.max_cls = self.max_cls.max(c);
        self.second_solves += (x.stats.released_rows > 0) as usize;
        if x.t > self.head.t_last - 5.0 {
            self.changes_5 += x.stats.set_changes;
        }
        if let Some(o) = &mut self.open {
            o.added += 1;
            o.recent_changes.push_back((x.t, x.stats.set_changes));
            while o
                .recent_changes
                .front()
                .is_some_and(|&(t, _)| t <= x.t - 5.0)
            {
                o.recent_changes.pop_front();
            }
        }
        for (m, v) in self.margin.iter_mut().zip(x.margins) {
            if v.is_finite() {
                *m = Some(m.map_or(v, |o: f64| o.min(v)));
            }
        }
        if x.closest.is_finite() && self.min_d.is_none_or(|(d, _)| x.closest < d) {
            self.min_d = Some((x.closest, x.t));
        }
        let rows = x.stats.collision_rows;
        if rows > 0 {
            self.last_active = Some(x.t);
        }
        if self.tracking_end.is_none() && x.tracking_error.iter().any(|e| *e > 0.01) {
            self.last_unsettled = Some(x.t);
        }
        self.max_tilt = self.max_tilt.max(x.max_tilt_deg);
        if x.t > 12.0 {
            self.max_tilt_12 = Some(self.max_tilt_12.unwrap_or(0.0f64).max(x.max_tilt_deg));
        }
        for &f in &x.thrust {
            self.min_f = self.min_f.min(f);
            self.max_f = self.max_f.max(f);
        }
        for r in &x.rates {
            self.max_rate = self.max_rate.max(r[0].hypot(r[1]).hypot(r[2]));
        }
        self.max_rows = self.max_rows.max(rows);
        self.sum_rows += rows;
        self.control += x.control_s;
    }

    /// The tracking phase ended with `last` (the last sample added in it): the `final_*`
    /// figures are taken there, and settling is judged up to it. Later calls are ignored.
    pub fn end_tracking(&mut self, last: &Sample) {
        if self.tracking_end.is_none() {
            self.tracking_end = Some(last.clone());
        }
    }

    /// The summary, given the last tick added; `leader_of` maps drones to leaders for the
    /// centroid error.
    pub fn finish(mut self, last: &Sample, leader_of: &[usize]) -> Summary {
        if let Some(o) = self.open.take() {
            // The sums were taken with weight 1: now the length is known.
            let n = o.added.max(1);
            self.head.ticks = n;
            self.head.t_last = last.t;
            self.w = 1.0 / n as f64;
            self.mean_cls = RowsByClass::default().add(self.mean_cls, self.w);
            self.changes_5 = o
                .recent_changes
                .iter()
                .filter(|&&(t, _)| t > last.t - 5.0)
                .map(|&(_, c)| c)
                .sum();
        }
        let h = self.head;
        let count = h.ticks as f64;
        let (at, at_what) = match &self.tracking_end {
            Some(s) => (s, "end of mission, before landing"),
            None => (last, "end of flight"),
        };
        let settled = match self.last_unsettled {
            None => Some(0.0),
            Some(t) if t < at.t => Some(t + h.dt),
            Some(_) => None,
        };
        // Centroid error: mean position vs mean of the tracked leaders.
        let n = h.n as f64;
        let mut c = Vector3::zeros();
        let mut cl = Vector3::zeros();
        for (p, &k) in at.pos.iter().zip(leader_of) {
            c += Vector3::from(*p) / n;
            cl += Vector3::from(at.leaders[k]) / n;
        }
        let max_final_thrust_error_n = at
            .thrust
            .iter()
            .zip(&h.mg)
            .map(|(f, mg)| (f - mg).abs())
            .fold(0.0, f64::max);
        Summary {
            scenario: h.scenario,
            n: h.n,
            drones: h.names,
            dt: h.dt,
            steps: h.ticks - 1,
            t_end: last.t,
            min_pair_distance_m: self.min_d.map(|x| x.0),
            t_min_pair_distance_s: self.min_d.map(|x| x.1),
            last_collision_active_s: self.last_active,
            tracking_settled_1cm_s: settled,
            final_tracking_error_m: at.tracking_error.clone(),
            centroid_tracking_error_m: (c - cl).norm(),
            final_thrust_n: at.thrust.clone(),
            final_figures_at_s: at.t,
            final_figures_at: at_what,
            max_tilt_deg: self.max_tilt,
            min_thrust_n: self.min_f,
            max_thrust_n: self.max_f,
            max_active_rows: self.max_rows,
            mean_active_rows: self.sum_rows as f64 / count,
            control_us_per_step: 1e6 * self.control / count,
            hover_thrust_n: h.mg,
            max_final_thrust_error_n,
            max_tilt_after_12s_deg: self.max_tilt_12,
            max_body_rate_rad_s: self.max_rate,
            safe_mode: h.safe_mode,
            closest_after_1s_m: self.closest_1s,
            min_thrust_mg: self.min_mg,
            max_thrust_mg: self.max_mg,
            max_roll_pitch_rate_rad_s: self.max_pq,
            max_envelope_rows: self.max_env,
            mean_envelope_rows: self.sum_env as f64 * self.w,
            mean_rows_by_class: self.mean_cls,
            max_rows_by_class: self.max_cls,
            active_set_changes_last_5s: self.changes_5,
            second_solve_ticks: self.second_solves,
            min_thrust_margin_mg: self.margin[0],
            min_tilt_margin_deg: self.margin[1],
            min_rate_margin_rad_s: self.margin[2],
            verdict: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every number of `a` and `b` agrees to a relative 1e-9 (the means are summed in another
    /// order), everything else exactly.
    fn assert_close(a: &serde_json::Value, b: &serde_json::Value, path: &str) {
        use serde_json::Value;
        match (a, b) {
            (Value::Number(x), Value::Number(y)) => {
                let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                assert!(
                    (x - y).abs() <= 1e-9 * x.abs().max(1.0),
                    "{path}: {x} vs {y}"
                );
            }
            (Value::Array(x), Value::Array(y)) => {
                assert_eq!(x.len(), y.len(), "{path}");
                for (k, (x, y)) in x.iter().zip(y).enumerate() {
                    assert_close(x, y, &format!("{path}[{k}]"));
                }
            }
            (Value::Object(x), Value::Object(y)) => {
                assert_eq!(x.len(), y.len(), "{path}");
                for (k, xv) in x {
                    assert_close(xv, &y[k], &format!("{path}.{k}"));
                }
            }
            _ => assert_eq!(a, b, "{path}"),
        }
    }

    #[test]
    fn an_open_ended_summary_equals_the_one_that_knew_its_length() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let cfg = crate::config::load(root.join("configs/swap8-safe.toml")).unwrap();
        let sc = crate::record::Scenario::from_config(&cfg).unwrap();
        let lo = sc.leader_of.clone();
        let rec = crate::sim::run(sc, crate::sim::RunOptions::default()).unwrap();
        let known = rec.summary(&lo);
        let last = rec.samples.last().unwrap();
        let mut open = SummaryAcc::open_ended(rec.summary_head(0, f64::INFINITY));
        for s in &rec.samples {
            open.add(s);
        }
        let open = open.finish(last, &lo);
        assert!(known.active_set_changes_last_5s > 0 || known.mean_active_rows > 0.0);
        let a = serde_json::to_value(&known).unwrap();
        let b = serde_json::to_value(&open).unwrap();
        assert_close(&a, &b, "summary");
    }
}
