//! The verdict of a flight: did it stay safe? Computed online from every tick, like the summary.
//!
//! [`VerdictAcc`] takes the ticks one at a time ([`VerdictAcc::add`]) against the [`Limits`] of the
//! scenario and keeps, per check, only the worst violation seen (its pair or vehicle, time, value
//! and limit, and the first time the limit was crossed), plus one saturation timer per drone: memory
//! proportional to the number of drones, whatever the length of the flight. A flight **fails**
//! when any check is violated:
//!
//! * **separation** (after the first second, so that start transients do not count): with
//!   `[safety] safety_distance_m` set, no pair closer than it. Otherwise the law's own model:
//!   sphere rows (safe mode) — no pair closer than `d_safe · (1 − SEPARATION_TOLERANCE)`, half of
//!   `d_safe` (the rows are weighted against tracking, not hard: the shipped safe flights dip 7 %
//!   inside `d_safe`, and their 20-seed sweeps at ±0.3 m start offsets 25 %, swap8-safe's pairs
//!   4.49 m apart for `d_safe` = 6 m; set `safety_distance_m` for a hard limit); cuboid rows
//!   (paper mode, or safe mode's `paper-cuboid`) — no pair inside the cuboid of edges
//!   `r · (1 − SEPARATION_TOLERANCE)` in all three axes, which is the region the cuboid rows exist
//!   to keep pairs out of;
//! * **tilt**, with an `[envelope]` tilt limit: no drone tilted beyond `tilt_max +
//!   TILT_TOLERANCE_DEG` (5°; the shipped flights' sweeps reach 2.7° beyond);
//! * **thrust beyond the physical limit**: no thrust above `max_thrust_n · (1 + THRUST_TOLERANCE)`;
//! * **thrust saturated**: no drone held within `THRUST_TOLERANCE` of a thrust limit (the
//!   envelope's `thrust_mg`, or the plant's `min_thrust_n` floor, i.e. free fall) for longer than
//!   `SATURATION_TIME_S` without a break;
//! * **non-finite state**: the simulator stopped on a NaN or infinite state ([`VerdictAcc::halt`]);
//! * **divergence**: no drone farther from its leader than its bound
//!   `B + max(DIVERGENCE_LAG_S · v, L)`, with `B = 2 R + DIVERGENCE_MARGIN_M`, where `R` is the
//!   largest distance of a drone from its leader at the start (the first tick), `v` the fastest
//!   its own leader has moved so far and `L` the path its leader has flown since the drone was
//!   last within `B` of it (both from consecutive samples); and no drone faster than
//!   `B + DIVERGENCE_LAG_S · v` per second. The lag terms let a drone held back by the crowd
//!   fall behind a moving leader without counting as a divergence: a drone that stops while its
//!   leader flies on is at most `B + L` from it, so only a drone that moves away from where its
//!   leader went is judged diverged. In the 1000-drone random show at 5 m/s (seed 0) one drone
//!   fell 34 m (about 9 s of its leader's top speed) behind in the crossing traffic, and every
//!   drone was at its slot when the leaders arrived. Being late is not unsafe: whether drones
//!   arrive is judged by the show sweeps' arrival checks, not by this bound.

use nalgebra::Vector3;
use serde::{Deserialize, Deserializer, Serialize};

use super::closest::ClosestPair;
use super::recorder::Sample;
use super::scenario::Scenario;
use crate::config::Config;
use crate::swarm::collision::CollisionModel;
use crate::swarm::neighbors::Grid;

/// Fraction of `d_safe` (sphere rows) or of `r` (cuboid rows) a pair may come inside (the
/// pre-flight check of the start points uses the same).
pub use crate::config::preflight::SEPARATION_TOLERANCE;
/// Degrees beyond the envelope's `tilt_max` a drone may tilt.
pub const TILT_TOLERANCE_DEG: f64 = 5.0;
/// Fraction of a thrust limit that counts as at (or beyond) the limit.
pub const THRUST_TOLERANCE: f64 = 0.01;
/// Longest uninterrupted time at a thrust limit (s).
pub const SATURATION_TIME_S: f64 = 0.5;
/// Separation is judged from this time on (s).
pub const SEPARATION_FROM_S: f64 = 1.0;
/// Added to twice the largest start distance from the leader for the divergence bound (m).
pub const DIVERGENCE_MARGIN_M: f64 = 10.0;
/// Seconds of its leader's top speed a drone may lag behind before it counts as diverged (s).
pub const DIVERGENCE_LAG_S: f64 = 6.0;

/// The separation a flight must keep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Separation {
    /// No pair closer than this (m).
    Distance { limit_m: f64, source: &'static str },
    /// No pair inside this cuboid in all three axes (edges, m).
    Cuboid { edges: [f64; 3] },
}

/// What [`VerdictAcc`] checks a flight against (module docs).
#[derive(Debug, Clone)]
pub struct Limits {
    pub separation: Separation,
    /// Envelope tilt limit plus tolerance (deg), if the envelope limits tilt.
    pub tilt_max_deg: Option<f64>,
    /// Per drone: physical thrust limit (N), and the thrust band `[lo, hi]` (N) whose edges count
    /// as saturation.
    pub max_thrust_n: Vec<f64>,
    pub thrust_band_n: Vec<[f64; 2]>,
    /// Vehicle names, for the reasons.
    pub names: Vec<String>,
}

impl Limits {
    /// The limits of `sc` (built from `cfg`); `safety_distance_m` is `[safety]
    /// safety_distance_m`, which replaces the law's separation when given.
    pub fn new(cfg: &Config, sc: &Scenario, safety_distance_m: Option<f64>) -> Limits {
        let shrink = 1.0 - SEPARATION_TOLERANCE;
        let cuboid = Separation::Cuboid {
            edges: [sc.law.r.x, sc.law.r.y, sc.law.r.z].map(|r| r * shrink),
        };
        let separation = match (safety_distance_m, &sc.safe) {
            (Some(d), _) => Separation::Distance {
                limit_m: d,
                source: "[safety] safety_distance_m",
            },
            (None, Some(s)) if s.collision.model == CollisionModel::Sphere => {
                Separation::Distance {
                    limit_m: s.collision.d_safe * shrink,
                    source: "d_safe less the tolerance",
                }
            }
            _ => cuboid,
        };
        let envelope = sc.safe.as_ref().and_then(|s| s.envelope.as_ref());
        let tilt_max_deg = envelope
            .and_then(|e| e.tilt_max)
            .map(|t| t.to_degrees() + TILT_TOLERANCE_DEG);
        let thrust_band_n = sc
            .params
            .iter()
            .zip(&sc.min_thrust)
            .zip(&cfg.vehicles)
            .map(|((p, &floor), v)| {
                let mg = p.mass * p.g;
                match envelope.and_then(|e| e.thrust_mg) {
                    Some([lo, hi]) => [(lo * mg).max(floor), hi * mg],
                    None => [floor, v.physical.max_thrust_n],
                }
            })
            .collect();
        Limits {
            separation,
            tilt_max_deg,
            max_thrust_n: cfg
                .vehicles
                .iter()
                .map(|v| v.physical.max_thrust_n)
                .collect(),
            thrust_band_n,
            names: sc.names.clone(),
        }
    }
}

impl Limits {
    /// Limits that nothing violates, for the verdict of a flight that could not be flown.
    pub fn unjudged(names: Vec<String>) -> Limits {
        let n = names.len();
        Limits {
            separation: Separation::Distance {
                limit_m: 0.0,
                source: "none",
            },
            tilt_max_deg: None,
            max_thrust_n: vec![f64::INFINITY; n],
            thrust_band_n: vec![[f64::NEG_INFINITY, f64::INFINITY]; n],
            names,
        }
    }

    /// These limits without the thrust checks, for a real flight (`swarmctl run`): its samples
    /// carry the thrust swarmctl commanded, which the autopilot clamps, not a measured one.
    pub fn without_thrust(mut self) -> Limits {
        self.max_thrust_n.fill(f64::INFINITY);
        self.thrust_band_n.fill([f64::NEG_INFINITY, f64::INFINITY]);
        self
    }
}

/// Whether reason `a` is worse than `b` of the same check: a closer pair, an earlier stop, or
/// a larger excess over the limit.
pub fn worse(a: &Reason, b: &Reason) -> bool {
    match a.check {
        Check::Separation => a.value < b.value,
        Check::NonFinite | Check::Error => a.t_s < b.t_s,
        Check::VehicleLost
        | Check::Released
        | Check::Geofence
        | Check::SlotNotReached
        | Check::NotDown => a.t_s < b.t_s,
        _ => a.value / a.limit > b.value / b.limit,
    }
}

/// The checks, as named in `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Check {
    Separation,
    Tilt,
    ThrustBeyondLimit,
    ThrustSaturated,
    NonFinite,
    Divergence,
    /// The simulator stopped on an error of the law (the message says which).
    Error,
    /// A real flight (`swarmctl run`, `demo`) only: a vehicle's link was lost.
    VehicleLost,
    /// A real flight only: a vehicle left OFFBOARD (pilot or failsafe) or rebooted, and was
    /// released to its autopilot.
    Released,
    /// A real flight only: a vehicle left the geofence and was landed where it was.
    Geofence,
    /// A real flight only: a vehicle did not reach its landing slot and landed where it was.
    SlotNotReached,
    /// A real flight only: a vehicle did not report landed and disarmed at the end.
    NotDown,
}

impl Check {
    /// Whether the check means the flight diverged.
    pub fn is_divergence(self) -> bool {
        matches!(self, Check::NonFinite | Check::Divergence)
    }
}

/// One violated check: the worst instance of it over the flight. Read back (`sweep-merge`), a
/// `null` figure is NaN again: JSON has no NaN and serde writes it as `null`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reason {
    pub check: Check,
    /// The vehicle, or the pair `a–b`.
    pub who: String,
    /// Time of the worst instance and first time the limit was crossed (s).
    #[serde(deserialize_with = "null_as_nan")]
    pub t_s: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub first_t_s: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub value: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub limit: f64,
    pub unit: String,
    pub message: String,
}

/// `"pass"` or `"fail"` and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    pub result: &'static str,
    pub reasons: Vec<Reason>,
}

/// A figure written as `null` (NaN or infinite when written) reads back as NaN.
pub fn null_as_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Read back from `sweep.json`: the result follows from the reasons, and must agree with them.
impl<'de> Deserialize<'de> for Verdict {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Verdict, D::Error> {
        #[derive(Deserialize)]
        struct Raw {
            result: String,
            reasons: Vec<Reason>,
        }
        let raw = Raw::deserialize(d)?;
        let v = Verdict::from_reasons(raw.reasons);
        if v.result != raw.result {
            return Err(serde::de::Error::custom(format!(
                "verdict result `{}` does not match its {} reasons",
                raw.result,
                v.reasons.len()
            )));
        }
        Ok(v)
    }
}

impl Verdict {
    pub fn from_reasons(mut reasons: Vec<Reason>) -> Verdict {
        reasons.sort_by_key(|r| r.check);
        Verdict {
            result: if reasons.is_empty() { "pass" } else { "fail" },
            reasons,
        }
    }
    pub fn passed(&self) -> bool {
        self.reasons.is_empty()
    }
    /// One line per reason, for the console.
    pub fn human(&self) -> String {
        let mut s = format!("verdict               {}", self.result.to_uppercase());
        for r in &self.reasons {
            s.push_str(&format!("\n  {:?}: {}", r.check, r.message));
        }
        s
    }
}

/// A running worst: larger `badness` is worse.
#[derive(Debug, Clone)]
struct Worst {
    badness: f64,
    reason: Reason,
}

/// The running verdict over the ticks added so far (module docs).
pub struct VerdictAcc {
    lim: Limits,
    worst: Vec<Worst>,
    /// Divergence bound without the speed term (m), set by the first tick.
    bound_m: Option<f64>,
    /// Per drone: the fastest its leader has moved so far (m/s), and the last sample's time and
    /// leader positions it is measured from.
    lead_speed: Vec<f64>,
    last_leaders: Option<(f64, Vec<[f64; 3]>)>,
    /// Per drone: the path its leader has flown so far (m), and that path when the drone was
    /// last within the bound `B` of its leader (module docs).
    lead_path: Vec<f64>,
    path_on_track: Vec<f64>,
    /// Per drone: since when it has been at a thrust limit.
    saturated_since: Vec<Option<f64>>,
    closest: ClosestPair,
    grid: Grid,
    pairs: Vec<(u32, u32)>,
    p: Vec<Vector3<f64>>,
}

impl VerdictAcc {
    pub fn new(lim: Limits) -> Self {
        VerdictAcc {
            saturated_since: vec![None; lim.names.len()],
            lim,
            worst: Vec::new(),
            bound_m: None,
            lead_speed: Vec::new(),
            last_leaders: None,
            lead_path: Vec::new(),
            path_on_track: Vec::new(),
            closest: ClosestPair::new(),
            grid: Grid::default(),
            pairs: Vec::new(),
            p: Vec::new(),
        }
    }

    /// Record a violation; `badness` orders instances of one check (larger is worse).
    fn note(&mut self, badness: f64, reason: Reason) {
        match self
            .worst
            .iter_mut()
            .find(|w| w.reason.check == reason.check)
        {
            Some(w) => {
                if badness > w.badness {
                    let first = w.reason.first_t_s;
                    *w = Worst { badness, reason };
                    w.reason.first_t_s = first;
                }
            }
            None => self.worst.push(Worst { badness, reason }),
        }
    }

    fn worst_of(&self, c: Check) -> Option<f64> {
        self.worst
            .iter()
            .find(|w| w.reason.check == c)
            .map(|w| w.badness)
    }

    fn pair_name(&self, i: usize, j: usize) -> String {
        format!("{}–{}", self.lim.names[i], self.lim.names[j])
    }

    /// Take one tick.
    pub fn add(&mut self, x: &Sample) {
        if x.t >= SEPARATION_FROM_S {
            self.separation(x);
        }
        self.tilt(x);
        self.thrust(x);
        self.divergence(x);
    }

    /// The flight stopped at `t` (s) on a non-finite state of drone `drone`.
    pub fn halt(&mut self, t: f64, drone: usize) {
        let who = self.lim.names.get(drone).cloned().unwrap_or_default();
        self.note(
            f64::INFINITY,
            Reason {
                check: Check::NonFinite,
                message: format!("{who}: non-finite state at t = {t:.3} s (flight stopped)"),
                who,
                t_s: t,
                first_t_s: t,
                value: f64::NAN,
                limit: f64::NAN,
                unit: String::new(),
            },
        );
    }

    fn separation(&mut self, x: &Sample) {
        match self.lim.separation {
            Separation::Distance { limit_m, source } => {
                let d = x.closest;
                let worse = self.worst_of(Check::Separation).is_none_or(|b| -d > b);
                let inside = d < limit_m;
                if !inside || !worse {
                    return;
                }
                self.p.clear();
                self.p.extend(x.pos.iter().map(|q| Vector3::from(*q)));
                let Some(c) = self.closest.find(&self.p) else {
                    return;
                };
                let who = self.pair_name(c.i, c.j);
                let message = format!(
                    "{who} {d:.3} m apart at t = {t:.3} s, limit {limit_m:.3} m ({source})",
                    t = x.t
                );
                self.note(
                    -d,
                    reason(Check::Separation, who, x.t, d, limit_m, "m", message),
                );
            }
            Separation::Cuboid { edges } => self.cuboid(x, edges),
        }
    }

    /// The deepest pair inside the cuboid: the smallest `max_a |Δ_a| / r_a` (1 = on a face).
    fn cuboid(&mut self, x: &Sample, edges: [f64; 3]) {
        self.p.clear();
        self.p.extend(x.pos.iter().map(|q| Vector3::from(*q)));
        if self.p.iter().any(|q| !q.iter().all(|v| v.is_finite())) {
            return;
        }
        let r = Vector3::from(edges);
        self.grid.pairs_within(&self.p, r, &mut self.pairs);
        let mut deepest: Option<(f64, usize, usize)> = None;
        for &(i, j) in &self.pairs {
            let d = (self.p[i as usize] - self.p[j as usize]).abs();
            let depth = (0..3).map(|a| d[a] / r[a]).fold(0.0, f64::max);
            if deepest.is_none_or(|(b, _, _)| depth < b) {
                deepest = Some((depth, i as usize, j as usize));
            }
        }
        let Some((depth, i, j)) = deepest else {
            return;
        };
        if self
            .worst_of(Check::Separation)
            .is_some_and(|b| -depth <= b)
        {
            return;
        }
        let who = self.pair_name(i, j);
        let dist = (self.p[i] - self.p[j]).norm();
        let message = format!(
            "{who} inside the collision cuboid at t = {t:.3} s ({dist:.3} m apart; largest \
             |Δ|/edge {depth:.3}, limit 1 on the cuboid of edges {edges:.3?} m = r less the \
             tolerance)",
            t = x.t
        );
        self.note(
            -depth,
            reason(Check::Separation, who, x.t, depth, 1.0, "|Δ|/r", message),
        );
    }

    fn tilt(&mut self, x: &Sample) {
        let Some(limit) = self.lim.tilt_max_deg else {
            return;
        };
        if x.max_tilt_deg.is_nan() || x.max_tilt_deg <= limit {
            return;
        }
        // The tilt of each drone from roll and pitch: cos(tilt) = cos(roll) cos(pitch).
        let (i, tilt) = x
            .rpy_deg
            .iter()
            .map(|r| {
                let c = r[0].to_radians().cos() * r[1].to_radians().cos();
                c.clamp(-1.0, 1.0).acos().to_degrees()
            })
            .enumerate()
            .fold(
                (0, f64::NEG_INFINITY),
                |b, (i, t)| if t > b.1 { (i, t) } else { b },
            );
        let who = self.lim.names[i].clone();
        let message = format!(
            "{who} tilted {tilt:.2}° at t = {t:.3} s, limit {limit:.2}° (tilt_max + {TILT_TOLERANCE_DEG}°)",
            t = x.t
        );
        self.note(
            tilt,
            reason(Check::Tilt, who, x.t, tilt, limit, "deg", message),
        );
    }

    fn thrust(&mut self, x: &Sample) {
        let n = x.thrust.len().min(self.lim.max_thrust_n.len());
        for i in 0..n {
            let f = x.thrust[i];
            let max = self.lim.max_thrust_n[i] * (1.0 + THRUST_TOLERANCE);
            if f > max || !f.is_finite() {
                let who = self.lim.names[i].clone();
                let message = format!(
                    "{who} thrust {f:.3} N at t = {t:.3} s, beyond the physical limit \
                     {max:.3} N (max_thrust_n + {p}%)",
                    t = x.t,
                    p = 100.0 * THRUST_TOLERANCE
                );
                let r = reason(Check::ThrustBeyondLimit, who, x.t, f, max, "N", message);
                self.note(f / max, r);
            }
            self.saturation(i, f, x.t);
        }
    }

    /// Drone `i`'s thrust `f` at `t` against its band: how long it has been held at a limit.
    fn saturation(&mut self, i: usize, f: f64, t: f64) {
        let [lo, hi] = self.lim.thrust_band_n[i];
        let at_limit = f <= lo * (1.0 + THRUST_TOLERANCE) || f >= hi * (1.0 - THRUST_TOLERANCE);
        if !at_limit {
            self.saturated_since[i] = None;
            return;
        }
        let since = *self.saturated_since[i].get_or_insert(t);
        let held = t - since;
        if held > SATURATION_TIME_S {
            let who = self.lim.names[i].clone();
            let message = format!(
                "{who} thrust {f:.3} N held at a limit of [{lo:.3}, {hi:.3}] N for {held:.3} s \
                 from t = {since:.3} s, limit {SATURATION_TIME_S} s"
            );
            let check = Check::ThrustSaturated;
            let mut r = reason(check, who, t, held, SATURATION_TIME_S, "s", message);
            r.first_t_s = since;
            self.note(held, r);
        }
    }

    /// Update each drone's fastest leader speed and its leader's path from the last sample to
    /// `x`.
    fn leader_motion(&mut self, x: &Sample) {
        let n = x.leaders.len();
        self.lead_speed.resize(n, 0.0);
        self.lead_path.resize(n, 0.0);
        self.path_on_track.resize(n, 0.0);
        if let Some((t0, l0)) = &self.last_leaders {
            let dt = x.t - t0;
            if dt > 0.0 && l0.len() == n {
                let motion = self.lead_speed.iter_mut().zip(&mut self.lead_path);
                for ((s, path), (a, b)) in motion.zip(l0.iter().zip(&x.leaders)) {
                    let step = (Vector3::from(*b) - Vector3::from(*a)).norm();
                    if step.is_finite() {
                        *s = s.max(step / dt);
                        *path += step;
                    }
                }
            }
        }
        self.last_leaders = Some((x.t, x.leaders.clone()));
    }

    fn divergence(&mut self, x: &Sample) {
        let base = *self.bound_m.get_or_insert_with(|| {
            let r = x.tracking_error.iter().copied().fold(0.0, f64::max);
            2.0 * r + DIVERGENCE_MARGIN_M
        });
        self.leader_motion(x);
        for (i, (&e, v)) in x.tracking_error.iter().zip(&x.vel).enumerate() {
            let lead = self.lead_speed.get(i).copied().unwrap_or(0.0);
            let lag = match (self.lead_path.get(i), self.path_on_track.get_mut(i)) {
                (Some(&path), Some(on_track)) => {
                    if e <= base {
                        *on_track = path;
                    }
                    path - *on_track
                }
                _ => 0.0,
            };
            let bound = base + DIVERGENCE_LAG_S * lead;
            let far = base + (DIVERGENCE_LAG_S * lead).max(lag);
            let speed = Vector3::from(*v).norm();
            let (from_leader, too_fast) = (e > far, speed > bound);
            if !from_leader && !too_fast {
                continue;
            }
            let (t, who) = (x.t, self.lim.names[i].clone());
            let base_terms =
                format!("2 × the largest start distance from a leader + {DIVERGENCE_MARGIN_M} m");
            let (value, limit, unit, why) = if from_leader {
                let why = format!(
                    "{e:.3} m from its leader, bound {far:.3} m ({base_terms} + the larger of \
                     {DIVERGENCE_LAG_S} s × its leader's top speed {lead:.2} m/s and the \
                     {lag:.3} m its leader flew since the drone was last within {base:.3} m of it)"
                );
                (e, far, "m", why)
            } else {
                let why = format!(
                    "{speed:.3} m/s speed, bound {bound:.3} m/s ({base_terms} + \
                     {DIVERGENCE_LAG_S} s × its leader's top speed {lead:.2} m/s, per s)"
                );
                (speed, bound, "m/s", why)
            };
            let message = format!("{who} diverged at t = {t:.3} s: {why}");
            let r = reason(Check::Divergence, who, x.t, value, limit, unit, message);
            self.note(value / limit, r);
        }
    }

    /// The verdict over the ticks taken.
    pub fn finish(self) -> Verdict {
        Verdict::from_reasons(self.worst.into_iter().map(|w| w.reason).collect())
    }
}

fn reason(
    check: Check,
    who: String,
    t: f64,
    value: f64,
    limit: f64,
    unit: &str,
    message: String,
) -> Reason {
    Reason {
        check,
        who,
        t_s: t,
        first_t_s: t,
        value,
        limit,
        unit: unit.into(),
        message,
    }
}

/// The verdict of a recorded flight (every sample in memory).
pub fn of_samples(lim: Limits, samples: &[Sample]) -> Verdict {
    let mut acc = VerdictAcc::new(lim);
    for x in samples {
        acc.add(x);
    }
    acc.finish()
}

#[cfg(test)]
mod tests;
