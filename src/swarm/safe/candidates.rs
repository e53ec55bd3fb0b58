//! Step 2's cheap pre-filter of the grid's candidate pairs (module docs of [`super`]).
//!
//! The grid reports every pair within one reach for the whole swarm: the candidate distance of
//! the swarm's largest relative speed, acceleration and jerk. In a show transition (drones
//! crossing at 3 m/s in all directions) that is ~20 m, and the exact per-pair test
//! ([`CollisionSettings::candidate`]: a square root, a division per closing component and
//! [`collision::barrier_reach`]'s square root) rejects nearly all of those pairs. This filter
//! rejects most of them first, without a square root or a division, from a copy of the drones'
//! `p, v, a, j` packed per drone. It is a superset of the exact test (proof at
//! [`PairFilter`]), so the exact test still decides; the pairs it keeps are a subsequence of
//! the grid's sequence in the same order, and the pairs it drops are exactly pairs the exact
//! test would drop: the rows, and their order, are bit for bit those of the unfiltered loop.
//!
//! The keep-right sidestep ([`pair_shift`](crate::swarm::sidestep::pair_shift)) acts only on pairs closer than its
//! `reach`; it gets its own subsequence of the grid's pairs, those within that reach (again a
//! superset: `pair_shift` is an exact zero for every pair left out, and adding a zero to a shift
//! that starts at `+0` changes no bit).

// `!(x >= y)` is deliberate: it is true for NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::model::Kinematics;
use crate::swarm::collision::{self, CollisionSettings};
use crate::swarm::sidestep::SidestepSettings;

/// Relative slack of the filter's bound over the exact candidate distance: it covers the
/// round-off of the exact test (a few ulps, ~1e-15) many times over, and costs nothing.
const SLACK: f64 = 1e-6;

/// Slack on a dot product `Δp·x`, relative to `Σ_a |Δp_a x_a|` (its round-off is at most
/// `3u` times that, `u = 2⁻⁵³`): the exact test may see a closing component of a pair whose
/// true dot product is zero or slightly opening.
const DOT_SLACK: f64 = 1e-12;

/// One drone's `p, v, a, j`, packed (the filter reads 96 bytes per drone, not the whole
/// [`Kinematics`]).
pub(super) type Packed = [[f64; 3]; 4];

/// Pack the drones for [`PairFilter::split`] (`out` cleared first).
pub(super) fn pack(drones: &[Kinematics], out: &mut Vec<Packed>) {
    out.clear();
    out.extend(drones.iter().map(|k| {
        [
            [k.p.x, k.p.y, k.p.z],
            [k.v.x, k.v.y, k.v.z],
            [k.a.x, k.a.y, k.a.z],
            [k.j.x, k.j.y, k.j.z],
        ]
    }));
}

/// A conservative, square-root-free version of [`CollisionSettings::candidate`], and the
/// sidestep's distance test.
///
/// **Bound.** Write `d = |Δp|`, `s_x = −Δp·x` for `x = Δv, Δa, Δj`, and `c_x = s_x⁺/d` (the
/// closing components the exact test uses). The exact candidate distance is
/// `D = max(d_act, R(c))` with
/// * `R = d_safe + t c_v` with `braking_time_s = t`, else
/// * `R = M max(root, d_safe + (β1/β0) c_v)` ([`collision::barrier_reach`], `M` =
///   [`collision::REACH_MARGIN`]), `root = (p + √disc⁺)/β0`, `p = β1 c_v + β2 c_a + β3 c_j ≥ 0`,
///   `disc = p² − 2β0β2 c_v² + β0² d_safe²`.
///
/// With β ≥ 0 (the configuration asks for positive gains; other gains switch the filter off):
/// `disc ≤ p² + β0² d_safe² ≤ (p + β0 d_safe)²`, so `root ≤ d_safe + 2p/β0`, and
/// `d_safe + (β1/β0) c_v ≤ d_safe + 2p/β0` as well. Hence `R ≤ B + Σ k_x c_x` with
/// `B = M d_safe`, `k = (2M/β0)(β1, β2, β3)` (or `B = d_safe`, `k = (t, 0, 0)`).
///
/// **Test.** A candidate has `d < D`, so `d < d_act` or `d < B + Σ k_x s_x⁺ / d`, i.e.
/// `d² < B d + S` with `S = Σ k_x s_x⁺ ≥ 0`. The filter rejects a pair only when
/// `d² ≥ d_act²` and `q − S ≥ B √q` (`q = d²`), the latter tested as `q − S ≥ 0` and
/// `(q − S)² ≥ B² q`: no square root, no division.
///
/// **Round-off.** `d_act`, `B` and `k` are raised by [`SLACK`] (relative); the disc's
/// cancellation near zero (an error of `√u` times `√(2β0β2) c_v`) by `M·SLACK·√(2β2/β0)` on
/// `k_v`; each `s_x` by [`DOT_SLACK`]` · Σ_a |Δp_a x_a|`. A NaN distance makes every
/// comparison false: the pair is kept (as by the exact test); a NaN closing component counts as
/// 0, as in the exact test, and an infinite one keeps the pair.
#[derive(Debug, Clone, Copy)]
pub(super) struct PairFilter {
    /// `false`: keep every pair (gains the bound does not cover).
    on: bool,
    /// `(d_act (1 + SLACK))²`.
    act2: f64,
    /// `B²` (with its slack).
    b2: f64,
    /// `k_v, k_a, k_j` (with their slack).
    k: [f64; 3],
    /// The sidestep's `(reach (1 + SLACK))²`; `None`: no sidestep.
    side2: Option<f64>,
}

impl PairFilter {
    pub(super) fn new(col: &CollisionSettings, side: Option<&SidestepSettings>) -> PairFilter {
        let up = 1.0 + SLACK;
        let m = collision::REACH_MARGIN;
        let (b, k, on) = match col.braking_time {
            Some(t) => (
                col.d_safe * up,
                [t * up, 0.0, 0.0],
                t.is_finite() && t >= 0.0,
            ),
            None => {
                let [b0, b1, b2, b3] = col.gains.beta;
                let ok = b0.is_finite()
                    && b0 > 0.0
                    && [b1, b2, b3].iter().all(|x| x.is_finite() && *x >= 0.0);
                let f = 2.0 * m / b0;
                let k_v = f * b1 * up + m * SLACK * (2.0 * b2 / b0).sqrt();
                (m * col.d_safe * up, [k_v, f * b2 * up, f * b3 * up], ok)
            }
        };
        let act = col.d_act * up;
        let on = on && b.is_finite() && act.is_finite() && k.iter().all(|x| x.is_finite());
        PairFilter {
            on,
            act2: act * act,
            b2: b * b,
            k,
            side2: side.map(|s| (s.reach * up) * (s.reach * up)),
        }
    }

    /// Whether pair `(p, q)` may be a candidate ([`CollisionSettings::candidate`] can only accept
    /// pairs this accepts). Branch free: the closing components' signs are as good as random,
    /// and a branch on each cost more than the arithmetic.
    #[inline]
    pub(super) fn maybe_candidate(&self, p: &Packed, q: &Packed) -> bool {
        let dp = sub(&p[0], &q[0]);
        let d2 = dot(&dp, &dp);
        let mut s = 0.0;
        for x in 1..4 {
            let dx = sub(&p[x], &q[x]);
            // `max` reads NaN as 0, as the exact test's closing components do.
            let closing = -dot(&dp, &dx) + DOT_SLACK * abs_dot(&dp, &dx);
            s += self.k[x - 1] * closing.max(0.0);
        }
        let r = d2 - s;
        let far = (d2 >= self.act2) & (r >= 0.0) & (r * r >= self.b2 * d2);
        !self.on | !far
    }

    /// Whether pair `(p, q)` may be within the sidestep's reach (`pair_shift` is an exact zero
    /// for every pair this rejects); `false` without a sidestep.
    #[inline]
    pub(super) fn maybe_sidestep(&self, p: &Packed, q: &Packed) -> bool {
        match self.side2 {
            Some(r2) => {
                let dp = sub(&p[0], &q[0]);
                !(dot(&dp, &dp) >= r2)
            }
            None => false,
        }
    }

    /// The terms of [`search`]'s radius `max(B/2 + Σ k_x e_x, floor)`: `(floor, B/2, k)`, with
    /// `floor = max(d_act, reach_s)/2` (with their slack); `None` when the filter is off.
    pub(super) fn radius_terms(&self) -> Option<(f64, f64, [f64; 3])> {
        let floor = 0.5 * self.act2.sqrt().max(self.side2.map_or(0.0, f64::sqrt));
        self.on.then_some((floor, 0.5 * self.b2.sqrt(), self.k))
    }

    /// Split the grid's `pairs` (in place: the pairs that may be candidates, same order) and
    /// write the pairs that may be within the sidestep's reach to `side` (same order).
    pub(super) fn split(
        &self,
        packed: &[Packed],
        pairs: &mut Vec<(u32, u32)>,
        side: &mut Vec<(u32, u32)>,
    ) {
        side.clear();
        if self.side2.is_some() {
            side.resize(pairs.len(), (0, 0));
        }
        let (mut w, mut ws) = (0, 0);
        for r in 0..pairs.len() {
            let (i, j) = pairs[r];
            let (p, q) = (&packed[i as usize], &packed[j as usize]);
            // Written, then kept by advancing the length (no branch).
            if self.side2.is_some() {
                side[ws] = (i, j);
                ws += self.maybe_sidestep(p, q) as usize;
            }
            pairs[w] = (i, j);
            w += self.maybe_candidate(p, q) as usize;
        }
        pairs.truncate(w);
        side.truncate(ws);
    }
}

#[inline(always)]
fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline(always)]
fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
fn abs_dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (a[0] * b[0]).abs() + (a[1] * b[1]).abs() + (a[2] * b[2]).abs()
}

pub(super) mod search;

#[cfg(test)]
pub(super) mod tests;
