//! Virtual-leader trajectories (eq. 22): position and its first four time derivatives.
//!
//! The tracking rows of eq. 26 are fourth-order Baumgarte dynamics on `p_i - p_L`, so they need
//! the leader's position, velocity, acceleration, jerk and snap, and those must be continuous
//! (a jump in snap is a jump in the commanded thrust second derivative). Every trajectory here is
//! C⁴ in time, including the joins between pieces and the re-planned transitions.
//!
//! # Design
//!
//! A [`Leader`] is a time-ordered list of *pieces* on absolute time (`start_s` already applied),
//! each one of
//!
//! * a degree-9 polynomial per axis in normalized time `τ = (t - t0)/T ∈ [0, 1]`: the rest-to-rest
//!   9th-order smooth step `p0 + (p1 - p0) s(τ)` of the waypoint segments, or the degree-9 Hermite
//!   polynomial of a re-planned transition ([`Leader::goto`], [`Leader::hold_at`]);
//! * the paper's conical spiral (§IV-1).
//!
//! **Every piece ends at rest** (derivatives 1..4 zero), so a gap between two pieces (a waypoint
//! hold) and the time after the last piece are simply "at rest at the end point of the previous
//! piece", and joins are C⁴ by construction. Before the first piece the leader is in the state at
//! the start of the first piece (for configured trajectories that is at rest at the start point).
//!
//! The smooth step `s(τ) = τ⁵(126 - 420τ + 540τ² - 315τ³ + 70τ⁴)` has `s'(τ) = 630 τ⁴(1-τ)⁴`, so
//! its derivatives 1..4 vanish at both ends. Its peaks have closed forms used to time segments:
//! `max s' = s'(1/2) = 630/256` and `max |s''| = 2520 u³ |1-2τ|` at `u = τ(1-τ) = 3/14`, i.e.
//! `max |s''| = 2520 (3/14)³ / √7`. A segment of length `L` and duration `T` has peak speed
//! `L max s'/T` and peak acceleration `L max|s''|/T²`.
//!
//! Re-planning ([`Leader::goto`], [`Leader::hold_at`], [`Leader::with_waypoints`]) starts from
//! this leader's full state at `t_now` (position and four derivatives), so the new trajectory
//! joins the old one C⁴. A transition is either one degree-9 Hermite piece (match the state at
//! `t_now`, rest at the target) or a degree-8 brake followed by a smooth step, whichever is
//! quicker within the speed/acceleration limits; durations are found by sampling the peaks on
//! a 3 % grid of durations going up (`search`: the plain scan's answer, found with few samples). The returned leader describes the motion from `t_now` on; evaluating it
//! before `t_now` returns the (moving) state at `t_now`, so callers should switch to it at
//! `t_now`.
//!
//! All positions are ENU metres in the swarm's common local frame.

use nalgebra::{Complex, Matrix5, Vector3, Vector5};

use crate::config::{LeaderConfig, Trajectory};

mod search;
use search::timed;

/// Leader state: `p[k]` is the k-th time derivative of the position (ENU, m/sᵏ):
/// position, velocity, acceleration, jerk, snap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderState {
    pub p: [Vector3<f64>; 5],
}

impl LeaderState {
    /// At rest at `p`.
    pub fn at_rest(p: Vector3<f64>) -> Self {
        let z = Vector3::zeros();
        LeaderState { p: [p, z, z, z, z] }
    }
    pub fn position(&self) -> Vector3<f64> {
        self.p[0]
    }
    pub fn velocity(&self) -> Vector3<f64> {
        self.p[1]
    }
    pub fn acceleration(&self) -> Vector3<f64> {
        self.p[2]
    }
    /// True when derivatives 1..4 are all below `tol` in norm.
    pub fn is_at_rest(&self, tol: f64) -> bool {
        self.p[1..].iter().all(|d| d.norm() <= tol)
    }
}

/// Errors building or re-planning a leader.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LeaderError {
    /// `Trajectory::Hold` keeps the vehicle's take-off point, which only the service knows:
    /// resolve it with [`Leader::stationary`] or [`Leader::from_config_at`].
    #[error("leader `{name}`: trajectory `hold` needs a position (the take-off point), resolve it at run time")]
    NeedsPosition { name: String },
    #[error("leader `{name}`: {what} must be finite, got {value:?}")]
    NonFinite {
        name: String,
        what: &'static str,
        value: Vec<f64>,
    },
    #[error("leader `{name}`: {what} must be > 0, got {value}")]
    NonPositive {
        name: String,
        what: &'static str,
        value: f64,
    },
    #[error("leader `{name}`: {what} must be >= 0, got {value}")]
    Negative {
        name: String,
        what: &'static str,
        value: f64,
    },
    #[error("leader `{name}`: the waypoint list is empty")]
    NoWaypoints { name: String },
}

/// Speed and acceleration limits used to time segments and re-planned transitions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// m/s.
    pub speed: f64,
    /// m/s².
    pub accel: f64,
}

impl Default for Limits {
    /// 2 m/s and 2 m/s², the config's waypoint defaults.
    fn default() -> Self {
        Limits {
            speed: 2.0,
            accel: 2.0,
        }
    }
}

// ------------------------------------------------------------------------------------------------
// The 9th-order smooth step (paper §IV-1)
// ------------------------------------------------------------------------------------------------

/// Coefficients of `s(τ) = Σ SMOOTH[k] τᵏ` (paper §IV-1).
const SMOOTH: [f64; 10] = [0.0, 0.0, 0.0, 0.0, 0.0, 126.0, -420.0, 540.0, -315.0, 70.0];

/// `max_τ s'(τ) = s'(1/2) = 630/256`.
pub const SMOOTH_STEP_MAX_D1: f64 = 630.0 / 256.0;

/// `max_τ |s''(τ)|`, attained where `τ(1-τ) = 3/14`: `2520 (3/14)³ / √7`.
pub fn smooth_step_max_d2() -> f64 {
    let u: f64 = 3.0 / 14.0;
    2520.0 * u.powi(3) / 7f64.sqrt()
}

/// The smooth step and its derivatives 0..4 with respect to τ, τ clamped to [0, 1].
pub fn smooth_step(tau: f64) -> [f64; 5] {
    let tau = tau.clamp(0.0, 1.0);
    poly_derivs(&SMOOTH, tau)
}

/// Derivatives 0..4 of `Σ c[k] τᵏ` at τ (Horner on each derivative).
fn poly_derivs(c: &[f64; 10], tau: f64) -> [f64; 5] {
    let mut out = [0.0; 5];
    for (m, o) in out.iter_mut().enumerate() {
        let mut acc = 0.0;
        for k in (m..10).rev() {
            acc = acc * tau + c[k] * falling(k, m);
        }
        *o = acc;
    }
    out
}

/// [`poly_derivs`] for vector coefficients.
fn poly_derivs_vec(c: &[Vector3<f64>; 10], tau: f64) -> [Vector3<f64>; 5] {
    let mut out = [Vector3::zeros(); 5];
    for (m, o) in out.iter_mut().enumerate() {
        let mut acc = Vector3::zeros();
        for (k, ck) in c.iter().enumerate().skip(m).rev() {
            acc = acc * tau + ck * falling(k, m);
        }
        *o = acc;
    }
    out
}

/// Falling factorial `k (k-1) … (k-m+1)` (= k!/(k-m)!), 0 when m > k.
fn falling(k: usize, m: usize) -> f64 {
    if m > k {
        return 0.0;
    }
    ((k - m + 1)..=k).map(|x| x as f64).product()
}

/// Duration of a rest-to-rest smooth-step segment of length `len` under the limits:
/// peak speed `len·max s'/T ≤ v`, peak acceleration `len·max|s''|/T² ≤ a`.
pub fn smooth_step_duration(len: f64, limits: Limits) -> f64 {
    if len <= 0.0 {
        return 0.0;
    }
    let tv = len * SMOOTH_STEP_MAX_D1 / limits.speed;
    let ta = (len * smooth_step_max_d2() / limits.accel).sqrt();
    tv.max(ta)
}

// ------------------------------------------------------------------------------------------------
// Pieces
// ------------------------------------------------------------------------------------------------

#[derive(Debug, Clone, PartialEq)]
enum Shape {
    /// `p(τ) = Σ c[k] τᵏ`, per axis.
    Poly { c: [Vector3<f64>; 10] },
    /// The conical spiral of §IV-1: relative to `origin`,
    /// `x + i y = R s e^{i(θ0 + ω s)}`, `z = dz s`, `s = s(τ)`.
    Spiral {
        origin: Vector3<f64>,
        radius: f64,
        theta0: f64,
        omega: f64,
        dz: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
struct Piece {
    t0: f64,
    dur: f64,
    /// Position at τ = 1 (where the piece comes to rest).
    end: Vector3<f64>,
    shape: Shape,
}

impl Piece {
    fn poly(t0: f64, dur: f64, c: [Vector3<f64>; 10]) -> Piece {
        let end = c.iter().sum();
        Piece {
            t0,
            dur,
            end,
            shape: Shape::Poly { c },
        }
    }

    /// Rest-to-rest smooth step from `a` to `b`.
    fn smooth(t0: f64, dur: f64, a: Vector3<f64>, b: Vector3<f64>) -> Piece {
        let d = b - a;
        let mut c = [Vector3::zeros(); 10];
        c[0] = a;
        for k in 5..10 {
            c[k] = d * SMOOTH[k];
        }
        let mut p = Piece::poly(t0, dur, c);
        p.end = b;
        p
    }

    /// State at τ ∈ [0, 1] (clamped).
    fn eval_tau(&self, tau: f64) -> LeaderState {
        let tau = tau.clamp(0.0, 1.0);
        let inv_t = 1.0 / self.dur;
        let mut st = LeaderState::at_rest(Vector3::zeros());
        match &self.shape {
            Shape::Poly { c } => {
                let d = poly_derivs_vec(c, tau);
                let mut scale = 1.0;
                for (out, dk) in st.p.iter_mut().zip(d.iter()) {
                    *out = dk * scale; // d^k/dt^k = T^-k d^k/dτ^k
                    scale *= inv_t;
                }
            }
            Shape::Spiral {
                origin,
                radius,
                theta0,
                omega,
                dz,
            } => {
                // Time derivatives of s(t) = s(τ(t)): s_k = s^(k)(τ) / T^k.
                let sd = smooth_step(tau);
                let mut s = [0.0; 5];
                let mut scale = 1.0;
                for k in 0..5 {
                    s[k] = sd[k] * scale;
                    scale *= inv_t;
                }
                // Derivatives of c(s) = R s e^{i(θ0 + ω s)} w.r.t. s (product rule):
                // c^(k)(s) = R e^{iφ} [(iω)^k s + k (iω)^(k-1)].
                let iw = Complex::new(0.0, *omega);
                let e = Complex::from_polar(*radius, theta0 + omega * s[0]);
                let mut cs = [Complex::new(0.0, 0.0); 5];
                let mut pow = Complex::new(1.0, 0.0); // (iω)^k
                let mut pow_prev = Complex::new(0.0, 0.0); // (iω)^(k-1)
                for (k, ck) in cs.iter_mut().enumerate() {
                    *ck = e * (pow * s[0] + pow_prev * k as f64);
                    pow_prev = pow;
                    pow *= iw;
                }
                // Faà di Bruno for c(s(t)) up to the 4th derivative.
                let h = [
                    cs[0],
                    cs[1] * s[1],
                    cs[2] * s[1].powi(2) + cs[1] * s[2],
                    cs[3] * s[1].powi(3) + cs[2] * (3.0 * s[1] * s[2]) + cs[1] * s[3],
                    cs[4] * s[1].powi(4)
                        + cs[3] * (6.0 * s[1].powi(2) * s[2])
                        + cs[2] * (3.0 * s[2].powi(2) + 4.0 * s[1] * s[3])
                        + cs[1] * s[4],
                ];
                for k in 0..5 {
                    st.p[k] = Vector3::new(h[k].re, h[k].im, dz * s[k]);
                }
                st.p[0] += origin;
            }
        }
        st
    }
}

// ------------------------------------------------------------------------------------------------
// Leader
// ------------------------------------------------------------------------------------------------

/// A virtual leader: a C⁴ trajectory on absolute time. See the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct Leader {
    name: String,
    pieces: Vec<Piece>,
    /// Position before any piece when `pieces` is empty (stationary leader).
    rest: Vector3<f64>,
    limits: Limits,
}

impl Leader {
    /// A leader at rest at `p` forever (also how `Trajectory::Hold` is resolved).
    pub fn stationary(p: Vector3<f64>) -> Leader {
        Leader {
            name: "leader".into(),
            pieces: Vec::new(),
            rest: p,
            limits: Limits::default(),
        }
    }

    /// Build from a validated config. `Trajectory::Hold` returns
    /// [`LeaderError::NeedsPosition`]; use [`Leader::from_config_at`] for it.
    pub fn from_config(cfg: &LeaderConfig) -> Result<Leader, LeaderError> {
        Self::build(cfg, None)
    }

    /// Like [`Leader::from_config`], resolving `Trajectory::Hold` to a stationary leader at
    /// `takeoff` (the other kinds ignore it).
    pub fn from_config_at(
        cfg: &LeaderConfig,
        takeoff: Vector3<f64>,
    ) -> Result<Leader, LeaderError> {
        Self::build(cfg, Some(takeoff))
    }

    fn build(cfg: &LeaderConfig, hold: Option<Vector3<f64>>) -> Result<Leader, LeaderError> {
        let name = cfg.name.clone();
        let t0 = cfg.start_s;
        check_finite(&name, "start_s", &[t0])?;
        let mut out = Leader::stationary(Vector3::zeros());
        out.name = name.clone();
        match &cfg.trajectory {
            Trajectory::Stationary { position } => {
                check_finite(&name, "position", position)?;
                out.rest = Vector3::from(*position);
            }
            Trajectory::Hold => match hold {
                Some(p) => {
                    check_finite(&name, "hold position", p.as_slice())?;
                    out.rest = p;
                }
                None => return Err(LeaderError::NeedsPosition { name }),
            },
            Trajectory::Spiral {
                start,
                end,
                turns,
                duration,
            } => {
                check_finite(&name, "spiral start", start)?;
                check_finite(&name, "spiral end", end)?;
                check_finite(&name, "spiral turns", &[*turns])?;
                check_positive(&name, "spiral duration", *duration)?;
                let a = Vector3::from(*start);
                let b = Vector3::from(*end);
                let d = b - a;
                let omega = 2.0 * std::f64::consts::PI * turns; // 3π for 1.5 turns (§IV-1)
                                                                // θ0 such that R e^{i(θ0 + ω)} = (Δx, Δy): the spiral ends exactly at `end`.
                let theta0 = d.y.atan2(d.x) - omega;
                out.rest = a;
                out.pieces.push(Piece {
                    t0,
                    dur: *duration,
                    end: b,
                    shape: Shape::Spiral {
                        origin: a,
                        radius: d.xy().norm(),
                        theta0,
                        omega,
                        dz: d.z,
                    },
                });
            }
            Trajectory::Waypoints {
                points,
                speed,
                accel,
                hold: hold_s,
            } => {
                let limits = Limits {
                    speed: check_positive(&name, "waypoint speed", *speed)?,
                    accel: check_positive(&name, "waypoint accel", *accel)?,
                };
                check_nonneg(&name, "waypoint hold", *hold_s)?;
                let pts = to_points(&name, points)?;
                out.limits = limits;
                out.rest = pts[0];
                out.pieces = segments(t0, &pts, limits, *hold_s);
            }
        }
        Ok(out)
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Rename (for leaders built from code).
    pub fn with_name(mut self, name: impl Into<String>) -> Leader {
        self.name = name.into();
        self
    }

    /// The speed/acceleration limits of this leader (from its waypoint config or re-planning;
    /// 2 m/s, 2 m/s² otherwise). [`Leader::hold_at`] uses them.
    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// Time from which the leader is at rest for good (−∞ for a stationary leader).
    pub fn end_time(&self) -> f64 {
        self.pieces
            .last()
            .map_or(f64::NEG_INFINITY, |p| p.t0 + p.dur)
    }

    /// Where the leader finally rests.
    pub fn final_position(&self) -> Vector3<f64> {
        self.pieces.last().map_or(self.rest, |p| p.end)
    }

    /// `(arrival time, position)` at the end of each moving piece, in order: for a waypoint
    /// leader, when it reaches each waypoint (before its hold).
    pub fn arrivals(&self) -> Vec<(f64, Vector3<f64>)> {
        self.pieces.iter().map(|p| (p.t0 + p.dur, p.end)).collect()
    }

    /// State at absolute time `t` (the config's `start_s` is already applied).
    pub fn eval(&self, t: f64) -> LeaderState {
        let Some(first) = self.pieces.first() else {
            return LeaderState::at_rest(self.rest);
        };
        if t.is_nan() || t <= first.t0 {
            return first.eval_tau(0.0);
        }
        // Last piece starting at or before t.
        let k = self.pieces.partition_point(|p| p.t0 <= t) - 1;
        let p = &self.pieces[k];
        if t >= p.t0 + p.dur {
            return LeaderState::at_rest(p.end); // hold gap or after the end: pieces end at rest
        }
        p.eval_tau((t - p.t0) / p.dur)
    }

    /// Re-plan: from this leader's full state at `t_now` to rest at `target`, C⁴ at the join.
    ///
    /// Per axis a degree-9 Hermite polynomial matches position and derivatives 1..4 at `t_now`
    /// and rest at `target`. Its duration is the shortest one, on a geometric grid going up
    /// from a short time, whose sampled peak speed and acceleration satisfy the limits (a limit
    /// below the current speed/acceleration is raised to it, so a fast start is not an error).
    /// When a brake-then-smooth-step plan (degree-8 stop, then a rest-to-rest segment) is
    /// quicker, or is within the limits when the direct piece cannot be, that plan is used.
    /// From a start whose jerk and snap make every plan overshoot the limits (the paper's spiral
    /// in mid-flight, say) the least-violating plan is returned: the limits are then exceeded
    /// by the unavoidable amount; [`Leader::peaks`] measures it.
    pub fn goto(
        &self,
        t_now: f64,
        target: Vector3<f64>,
        speed: f64,
        accel: f64,
    ) -> Result<Leader, LeaderError> {
        check_finite(&self.name, "t_now", &[t_now])?;
        check_finite(&self.name, "target", target.as_slice())?;
        let limits = Limits {
            speed: check_positive(&self.name, "speed", speed)?,
            accel: check_positive(&self.name, "accel", accel)?,
        };
        let start = self.eval(t_now);
        let pieces = transition(t_now, &start, Some(target), limits);
        Ok(self.successor(pieces, target, limits))
    }

    /// Smooth C⁴ stop near where the leader is at `t_now`: a degree-8 polynomial per axis whose
    /// derivatives 1..4 match at `t_now` and vanish at the end (the stop point is free), as short
    /// as this leader's [`Limits`] allow.
    pub fn hold_at(&self, t_now: f64) -> Result<Leader, LeaderError> {
        check_finite(&self.name, "t_now", &[t_now])?;
        let start = self.eval(t_now);
        let pieces = transition(t_now, &start, None, self.limits);
        let end = pieces.last().map_or(start.p[0], |p| p.end);
        Ok(self.successor(pieces, end, self.limits))
    }

    /// Start a waypoint list from this leader's state at `t_now`: a C⁴ transition to
    /// `points[0]` (as [`Leader::goto`]), then rest-to-rest smooth-step segments through the
    /// others, with `hold` seconds at rest at every waypoint but the last.
    pub fn with_waypoints(
        &self,
        t_now: f64,
        points: &[Vector3<f64>],
        speed: f64,
        accel: f64,
        hold: f64,
    ) -> Result<Leader, LeaderError> {
        check_finite(&self.name, "t_now", &[t_now])?;
        let limits = Limits {
            speed: check_positive(&self.name, "speed", speed)?,
            accel: check_positive(&self.name, "accel", accel)?,
        };
        check_nonneg(&self.name, "hold", hold)?;
        let raw: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let pts = to_points(&self.name, &raw)?;
        let start = self.eval(t_now);
        let mut pieces = transition(t_now, &start, Some(pts[0]), limits);
        let t_first = pieces.last().map_or(t_now, |p| p.t0 + p.dur);
        let t_next = if pts.len() > 1 {
            t_first + hold
        } else {
            t_first
        };
        pieces.extend(segments(t_next, &pts, limits, hold));
        let end = *pts.last().unwrap_or(&pts[0]);
        Ok(self.successor(pieces, end, limits))
    }

    /// Sampled peak speed and acceleration over `[t0, t1]` (`samples` + 1 points).
    pub fn peaks(&self, t0: f64, t1: f64, samples: usize) -> (f64, f64) {
        let n = samples.max(1);
        let mut v: f64 = 0.0;
        let mut a: f64 = 0.0;
        for i in 0..=n {
            let st = self.eval(t0 + (t1 - t0) * i as f64 / n as f64);
            v = v.max(st.p[1].norm());
            a = a.max(st.p[2].norm());
        }
        (v, a)
    }

    fn successor(&self, pieces: Vec<Piece>, rest: Vector3<f64>, limits: Limits) -> Leader {
        Leader {
            name: self.name.clone(),
            pieces,
            rest,
            limits,
        }
    }
}

/// Rest-to-rest smooth-step segments through `pts` from `t0`, holding `hold` s at each
/// intermediate waypoint; zero-length legs are skipped (they only add their hold).
fn segments(t0: f64, pts: &[Vector3<f64>], limits: Limits, hold: f64) -> Vec<Piece> {
    let mut out = Vec::new();
    let mut t = t0;
    for (k, w) in pts.windows(2).enumerate() {
        let dur = smooth_step_duration((w[1] - w[0]).norm(), limits);
        if dur > 0.0 {
            out.push(Piece::smooth(t, dur, w[0], w[1]));
            t += dur;
        }
        if k + 2 < pts.len() {
            t += hold;
        }
    }
    out
}

/// The polynomial coefficients (in τ, duration `dur`) of the transition from `start`.
/// With a target: degree-9 Hermite, rest at the target. Without: degree-8, derivatives 1..4
/// vanish at τ = 1 and the end position is whatever results.
fn hermite(start: &LeaderState, target: Option<Vector3<f64>>, dur: f64) -> [Vector3<f64>; 10] {
    let mut c = [Vector3::zeros(); 10];
    // τ-derivatives at 0: T^k p^(k); c_k = that / k!.
    let mut scale = 1.0;
    let mut fact = 1.0;
    for (k, (ck, pk)) in c.iter_mut().zip(start.p.iter()).enumerate() {
        *ck = pk * (scale / fact);
        scale *= dur;
        fact *= (k + 1) as f64;
    }
    // Conditions at τ = 1 on the unknown coefficients.
    let (m_first, n_unknown) = match target {
        Some(_) => (0usize, 5usize), // p(1) = target, p^(1..4)(1) = 0; unknowns c5..c9
        None => (1, 4),              // p^(1..4)(1) = 0; unknowns c5..c8
    };
    let mut a = Matrix5::<f64>::identity();
    let mut rhs = [Vector5::<f64>::zeros(); 3];
    for row in 0..n_unknown {
        let m = m_first + row;
        for col in 0..n_unknown {
            a[(row, col)] = falling(5 + col, m);
        }
        for (axis, r) in rhs.iter_mut().enumerate() {
            let known: f64 = (m..5).map(|k| c[k][axis] * falling(k, m)).sum();
            let goal = if m == 0 {
                target.map_or(0.0, |t| t[axis])
            } else {
                0.0
            };
            r[row] = goal - known;
        }
    }
    // The matrix is a fixed invertible confluent-Vandermonde block (unit diagonal padding when
    // only 4 unknowns), so the LU solve cannot fail.
    let lu = a.lu();
    for (axis, r) in rhs.iter().enumerate() {
        let x = lu.solve(r).unwrap_or_else(Vector5::zeros);
        for col in 0..n_unknown {
            c[5 + col][axis] = x[col];
        }
    }
    c
}

/// A C⁴ transition from `start` (at `t_now`) to rest at `target` (or, with `None`, a stop
/// wherever the brake ends), as pieces. Empty when already at rest at the goal.
///
/// Two plans are timed and the quicker one that respects the limits is kept (if neither does,
/// the one with the smaller violation): (a) one degree-9 Hermite piece straight to the target;
/// (b) a degree-8 brake to rest, then a rest-to-rest smooth step to the target, which meets
/// the limits by construction (closed-form peaks). (b) covers the starts from which no single
/// Hermite piece stays within the limits (moving away from the target, or a short distance
/// ahead of a fast leader).
fn transition(
    t_now: f64,
    start: &LeaderState,
    target: Option<Vector3<f64>>,
    limits: Limits,
) -> Vec<Piece> {
    let brake = timed(t_now, start, None, limits);
    let Some(target) = target else {
        return brake.map(|(_, p)| vec![p]).unwrap_or_default();
    };
    // Plan (b): brake (if moving), then the smooth step.
    let (viol_b, mut plan_b) = match brake {
        Some((v, p)) => (v, vec![p]),
        None => (0.0, Vec::new()),
    };
    let (t_b, from) = plan_b
        .last()
        .map_or((t_now, start.p[0]), |p| (p.t0 + p.dur, p.end));
    let dur = smooth_step_duration((target - from).norm(), limits);
    if dur > 0.0 {
        plan_b.push(Piece::smooth(t_b, dur, from, target));
    }
    let end_b = t_b + dur;
    // Plan (a): direct.
    match timed(t_now, start, Some(target), limits) {
        Some((viol_a, p)) => {
            let end_a = p.t0 + p.dur;
            let a_ok = viol_a <= 1.0;
            let b_ok = viol_b <= 1.0;
            let take_a = match (a_ok, b_ok) {
                (true, true) => end_a <= end_b,
                (true, false) => true,
                (false, true) => false,
                (false, false) => viol_a < viol_b,
            };
            if take_a {
                vec![p]
            } else {
                plan_b
            }
        }
        None => plan_b,
    }
}

fn check_finite(name: &str, what: &'static str, v: &[f64]) -> Result<(), LeaderError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(LeaderError::NonFinite {
            name: name.into(),
            what,
            value: v.to_vec(),
        })
    }
}

fn check_positive(name: &str, what: &'static str, v: f64) -> Result<f64, LeaderError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(LeaderError::NonPositive {
            name: name.into(),
            what,
            value: v,
        })
    }
}

fn check_nonneg(name: &str, what: &'static str, v: f64) -> Result<f64, LeaderError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(LeaderError::Negative {
            name: name.into(),
            what,
            value: v,
        })
    }
}

fn to_points(name: &str, points: &[[f64; 3]]) -> Result<Vec<Vector3<f64>>, LeaderError> {
    if points.is_empty() {
        return Err(LeaderError::NoWaypoints { name: name.into() });
    }
    points
        .iter()
        .map(|p| {
            check_finite(name, "waypoint", p)?;
            Ok(Vector3::from(*p))
        })
        .collect()
}

#[cfg(test)]
mod tests;
