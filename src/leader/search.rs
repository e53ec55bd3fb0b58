//! The duration search of one transition piece ([`timed`]): the shortest duration on a
//! geometric grid whose sampled peak speed and acceleration meet the limits, or, when none
//! does, the grid's least-violating duration.
//!
//! The answer is defined by the plain scan: every grid point, going up, sampled at
//! `PEAK_SAMPLES + 1` points (`eval_tau` at `i / PEAK_SAMPLES`); the first point whose peaks
//! meet the limits, else the first point of least violation. This module finds the same piece
//! bit for bit (`a_transition_is_the_one_the_full_grid_search_finds`) with far fewer samples:
//!
//! * a sample needs only the speed and the acceleration, so [`Rates`] evaluates those two
//!   derivatives alone, with the same floating-point operations as `eval_tau` (identical bits);
//! * a point fails the limits as soon as one sample exceeds them, so the search stops there:
//!   it tries first the sample that rejected the previous point (the grid's pieces are alike),
//!   then one sample in ten, then the rest;
//! * the least-violating point is found by branch and bound: every point's violation is at
//!   least that of one sample in ten, so the points are tried in the order of that lower bound,
//!   each abandoned at the first sample above the best so far, until the bound exceeds it.
//!
//! None of these changes which samples' maximum decides a comparison, only how soon a
//! comparison is known, so the result is the scan's (ties go to the shorter duration, as the
//! scan's strict "better than" does).

use nalgebra::Vector3;

use super::{falling, hermite, smooth_step_duration, LeaderState, Limits, Piece, Shape};

/// Number of samples per candidate duration when checking peaks of a Hermite transition.
pub(super) const PEAK_SAMPLES: usize = 400;

/// One sample in `COARSE` bounds a point's violation from below cheaply.
const COARSE: usize = 10;

/// The first two time derivatives of a polynomial piece, ready to sample: the τ-derivative
/// coefficients (`c_k · k`, `c_k · k (k-1)`) and the time scales `1/T`, `1/T²`.
struct Rates {
    d1: [Vector3<f64>; 10],
    d2: [Vector3<f64>; 10],
    inv_t: f64,
    inv_t2: f64,
}

impl Rates {
    /// `None` for a spiral (the search times polynomial pieces only).
    fn of(piece: &Piece) -> Option<Rates> {
        let Shape::Poly { c } = &piece.shape else {
            return None;
        };
        let mut d1 = [Vector3::zeros(); 10];
        let mut d2 = [Vector3::zeros(); 10];
        for (k, ck) in c.iter().enumerate() {
            d1[k] = ck * falling(k, 1);
            d2[k] = ck * falling(k, 2);
        }
        // As `eval_tau`: the scale of derivative m is (1/T)·…·(1/T), m factors, in that order.
        let inv_t = 1.0 / piece.dur;
        Some(Rates {
            d1,
            d2,
            inv_t,
            inv_t2: inv_t * inv_t,
        })
    }

    /// Speed and acceleration (norms) at sample `i`: the bits of `eval_tau(i / PEAK_SAMPLES)`.
    fn at(&self, i: usize) -> (f64, f64) {
        let tau = (i as f64 / PEAK_SAMPLES as f64).clamp(0.0, 1.0);
        let horner = |d: &[Vector3<f64>; 10], m: usize| {
            let mut acc = Vector3::zeros();
            for dk in d.iter().skip(m).rev() {
                acc = acc * tau + dk;
            }
            acc
        };
        let v = horner(&self.d1, 1) * self.inv_t;
        let a = horner(&self.d2, 2) * self.inv_t2;
        (v.norm(), a.norm())
    }
}

/// The limits a piece is judged against, and a search's state.
struct Judge {
    v_lim: f64,
    a_lim: f64,
    /// The sample that last showed a point over its bound: tried first on the next one.
    hint: usize,
}

impl Judge {
    /// `max(v / v_lim, a / a_lim)` of sampled peaks.
    fn violation(&self, (v, a): (f64, f64)) -> f64 {
        (v / self.v_lim).max(a / self.a_lim)
    }

    /// The peaks `(v, a)` of every sample when none is over `bound`, else `None` (stopping at
    /// the first one over it). Division by a positive limit keeps order, so a sample over the
    /// bound means the peaks' violation is over it too.
    fn within(&mut self, r: &Rates, bound: f64) -> Option<(f64, f64)> {
        let (v_lim, a_lim) = (self.v_lim, self.a_lim);
        let over = |(v, a): (f64, f64)| (v / v_lim).max(a / a_lim) > bound;
        if over(r.at(self.hint)) {
            return None;
        }
        let coarse = (0..=PEAK_SAMPLES).step_by(COARSE);
        let fine = (0..=PEAK_SAMPLES).filter(|i| i % COARSE != 0);
        let (mut v, mut a): (f64, f64) = (0.0, 0.0);
        for i in coarse.chain(fine) {
            let s = r.at(i);
            if over(s) {
                self.hint = i;
                return None;
            }
            v = v.max(s.0);
            a = a.max(s.1);
        }
        Some((v, a))
    }

    /// The violation of one sample in ten: a lower bound on the point's.
    fn coarse(&self, r: &Rates) -> f64 {
        let (mut v, mut a): (f64, f64) = (0.0, 0.0);
        for i in (0..=PEAK_SAMPLES).step_by(COARSE) {
            let s = r.at(i);
            v = v.max(s.0);
            a = a.max(s.1);
        }
        self.violation((v, a))
    }
}

/// One candidate duration: its piece and sampler.
struct Point {
    piece: Piece,
    rates: Rates,
}

/// One polynomial piece from `start` to rest (at `target`, or free), with the shortest
/// duration on a geometric grid (3 % steps, going up from `speed/accel`) whose sampled peak speed and
/// acceleration satisfy the limits; a limit already exceeded at the start is raised to the
/// start's value. Returns `(violation, piece)` where `violation = max(v/v_lim, a/a_lim)` (≤ 1
/// when the limits hold; otherwise the grid's least-violating duration is returned), or `None`
/// when already at rest at the goal.
pub(super) fn timed(
    t_now: f64,
    start: &LeaderState,
    target: Option<Vector3<f64>>,
    limits: Limits,
) -> Option<(f64, Piece)> {
    let dist = target.map_or(0.0, |t| (t - start.p[0]).norm());
    if dist < 1e-12 && start.is_at_rest(1e-12) {
        return None;
    }
    let mut judge = Judge {
        v_lim: limits.speed.max(start.p[1].norm()),
        a_lim: limits.accel.max(start.p[2].norm()),
        hint: PEAK_SAMPLES / 2,
    };
    // From a short time up to well beyond the rest-to-rest time plus the time to brake.
    let t_rr = smooth_step_duration(dist, limits);
    let t_brake = 4.0 * start.p[1].norm() / limits.accel;
    let t_hi = 4.0 * (t_rr + t_brake) + 2.0;
    // No transition shorter than the limits' time scale v/a: a very short piece would meet the
    // speed/acceleration limits with jerk and snap far beyond what a vehicle can follow.
    let t_floor = (limits.speed / limits.accel).min(t_hi);
    // From rest the Hermite piece is the smooth step, whose peaks fall as it lengthens and meet
    // the limits from `t_rr` on (closed form); the sampled peaks are within 1e-4 of the true
    // ones, so the grid points below 0.9 t_rr fail and need no check. (A take-off plans one
    // such piece per vehicle.)
    let skip_below = if start.is_at_rest(0.0) && target.is_some() {
        0.9 * t_rr
    } else {
        0.0
    };
    let point = |t: f64| {
        let mut piece = Piece::poly(t_now, t, hermite(start, target, t));
        if let Some(goal) = target {
            piece.end = goal; // exact (the coefficient sum equals it to rounding)
        }
        let rates = Rates::of(&piece)?;
        Some(Point { piece, rates })
    };
    let mut grid = Vec::new();
    let mut t = t_floor;
    while t <= t_hi * 1.0001 {
        grid.push(t);
        t *= 1.03;
    }
    // The first grid point that meets the limits.
    for &t in grid.iter().filter(|&&t| t >= skip_below) {
        let p = point(t)?;
        if let Some(peaks) = judge.within(&p.rates, 1.0) {
            return Some((judge.violation(peaks), p.piece));
        }
    }
    least_violating(&grid, skip_below, &mut judge, point)
}

/// No point from `skip_below` on meets the limits: what the scan returns then. The points
/// below were not tried (from rest they cannot meet the limits): the first of them that does,
/// if any; else the least-violating point of the grid, the shortest of equals.
fn least_violating(
    grid: &[f64],
    skip_below: f64,
    judge: &mut Judge,
    point: impl Fn(f64) -> Option<Point>,
) -> Option<(f64, Piece)> {
    let mut points = Vec::with_capacity(grid.len());
    for &t in grid {
        let p = point(t)?;
        if t < skip_below {
            if let Some(peaks) = judge.within(&p.rates, 1.0) {
                return Some((judge.violation(peaks), p.piece));
            }
        }
        points.push(Some(p));
    }
    let mut order: Vec<(f64, usize)> = points
        .iter()
        .enumerate()
        .filter_map(|(k, p)| p.as_ref().map(|p| (judge.coarse(&p.rates), k)))
        .collect();
    order.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    let mut best: Option<(f64, usize)> = None;
    for (lower, k) in order {
        let bound = best.map_or(f64::INFINITY, |(b, _)| b);
        if lower > bound {
            break; // this point and every later one is worse than the best
        }
        let Some(p) = points[k].as_ref() else {
            continue;
        };
        if let Some(peaks) = judge.within(&p.rates, bound) {
            let viol = judge.violation(peaks);
            if best.is_none_or(|(b, bk)| viol < b || (viol == b && k < bk)) {
                best = Some((viol, k));
            }
        }
    }
    let (viol, k) = best?;
    points[k].take().map(|p| (viol, p.piece))
}

#[cfg(test)]
mod tests;
