//! Step 2's pair search with a reach per drone (safe mode, sphere, large swarms).
//!
//! The grid of [`crate::swarm::neighbors`] searches one reach for the whole swarm: the
//! candidate distance of its two most deviating drones. In a show transition that is ~20 m,
//! while most drones' own motion needs a few metres, so the grid hands the filter ~5× more
//! pairs than a reach per drone lets through (1000-drone show, 3 m/s: 81k Chebyshev pairs within
//! the swarm's reach against 15k within the per-drone reach, mean over the flight).
//!
//! **Radii.** For any reference `r`, `|x_i − x_j| ≤ |x_i − r| + |x_j − r|`. With
//! `e_i^x = |x_i − x̄|` (x = v, a, j; `x̄` the swarm's mean), the filter's bound
//! ([`PairFilter`]: a kept pair has `d < max(d_act, B + Σ k_x c_x)` with closing components
//! `c_x ≤ |Δx|`) gives `d < max(d_act, ρ_i + ρ_j)` with `ρ_i = B/2 + Σ k_x e_i^x`. The radius
//! `ρ'_i = max(ρ_i, d_act/2, reach_s/2)·(1 + SLACK)` (`reach_s` the sidestep's) covers both of
//! the filter's tests, with slack for the round-off of the means and norms: **every pair the
//! filter keeps has `|Δp| < ρ'_i + ρ'_j`**.
//!
//! **Search.** Such a pair has `|Δp| < 2 max(ρ'_i, ρ'_j)`, so it is found from the drone of the
//! larger `ρ'` (ties: the larger index): that drone scans the cells of a uniform grid within
//! Chebyshev distance `2ρ'` of it and takes only the drones ranked below it, so each pair is
//! reported once. A few drones with a large reach scan far; the many with a small one scan
//! their own neighbourhood.
//!
//! **Pair list.** The pairs change little from one tick to the next, so the scan runs only now
//! and then: it lists the pairs within radii grown by a skin, `ρ⁺_i = ρ'_i (1 + SKIN)`, and
//! each tick takes from that list the pairs within `ρ'_i + ρ'_j` (a Verlet list). A pair left
//! out of the list had `|Δp⁰| ≥ ρ⁺_i + ρ⁺_j` at the scan, so it is still outside the current
//! radii while every drone has `|p_i − p⁰_i| + ρ'_i ≤ ρ⁺_i` (checked every tick, with margin;
//! else the scan runs again). The pairs taken are exactly those the scan would find now (the
//! same test on the same numbers), in the list's order.
//!
//! **Order.** The law sorts what the filter keeps of them `(i, j)`, `i < j`,
//! lexicographically ([`RadiusSearch::sort`], after the filter: it keeps ~1/10 of them): the
//! order of the all-pairs loop (the law's order up to `BRUTE_FORCE_MAX` drones, `safe.rs`),
//! whatever order the search found them in.
//!
//! It declines (returns `false`, the caller uses the swarm-wide grid) when the filter is off,
//! any entry is not finite, the swarm-wide reach is not much more than the median drone's
//! ([`WORTH`]), or the cells would be crowded (a cluster and a far straggler).

// `!(x < y)` is deliberate: it is true for NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::{dot, sub, Packed, PairFilter};

/// The search runs only where the swarm-wide reach exceeds this many times the median pair's
/// `2ρ'`. Where the radii are all alike (a swarm at rest or flying in formation: the optimal
/// shows, every drone straight up), the swarm-wide grid's half stencil does the same work for
/// less: measured paired on the optimal shows, whole flight, with the search always on, 0.38 →
/// 0.43 ms a tick at N = 1000 and 6.09 → 7.28 ms at N = 10 000.
const WORTH: f64 = 1.25;

/// Relative slack of the radii over the bound (covers the round-off of `e_i^x` many times).
const SLACK: f64 = 1e-6;

/// The grid has at most this many cells per drone (plus [`CELLS_MIN`]) before its cells grow.
const CELLS_PER_DRONE: usize = 4;
const CELLS_MIN: usize = 512;

/// Declined when a drone shares its cell with more than this many others on average
/// (`Σ count² / n`).
const CROWDED: usize = 64;

/// The pair list's skin: the scan lists the pairs within radii `ρ' (1 + SKIN)`.
const SKIN: f64 = 0.1;

/// Relative margin of the list's validity check over the round-off of the distances.
const LIST_MARGIN: f64 = 1e-9;

/// The search's buffers, kept between ticks (no allocation in the steady state).
#[derive(Debug, Default, Clone)]
pub(in crate::swarm::safe) struct RadiusSearch {
    /// `ρ'` by drone index.
    rho: Vec<f64>,
    /// The pair list (module docs): the pairs within the grown radii at the last scan, and
    /// per drone its position then and its grown radius `ρ⁺`.
    list: Vec<(u32, u32)>,
    listed_at: Vec<[f64; 3]>,
    grown: Vec<f64>,
    /// Scans run (for the tests and the trace).
    pub(in crate::swarm::safe) scans: u64,
    /// Scratch for the median radius.
    scratch: Vec<f64>,
    /// Cell start offsets into the sorted arrays (`cells + 1`).
    start: Vec<u32>,
    cell_of: Vec<u32>,
    /// Drone index of every sorted slot.
    order: Vec<u32>,
    /// Position and `ρ'` of every sorted slot.
    sorted: Vec<[f64; 4]>,
    /// Scratch of [`sort`](Self::sort): the pairs before sorting.
    found: Vec<(u32, u32)>,
    /// Per first index: the end of its pairs in the output.
    cursor: Vec<u32>,
}

/// Geometry of one call's grid.
struct Cells {
    lo: [f64; 3],
    scale: f64,
    dims: [usize; 3],
}

impl Cells {
    /// The cell coordinate of `x` along axis `a` (`x` below the box: 0; above: the last cell).
    #[inline]
    fn coord(&self, a: usize, x: f64) -> usize {
        // A truncating cast saturates: negative → 0.
        (((x - self.lo[a]) * self.scale) as usize).min(self.dims[a] - 1)
    }
}

impl RadiusSearch {
    /// Every pair the filter may keep (and more), as `(i, j)` with `i < j`, in the search's own
    /// (deterministic) order, into `out`; `false` (and `out` unspecified) when the search
    /// declines (module docs). [`sort`](Self::sort) puts them (or what the filter keeps of
    /// them) in the all-pairs loop's order.
    pub(in crate::swarm::safe) fn pairs(
        &mut self,
        filter: &PairFilter,
        packed: &[Packed],
        swarm_reach: f64,
        out: &mut Vec<(u32, u32)>,
    ) -> bool {
        out.clear();
        let n = packed.len();
        let Some(terms) = filter.radius_terms() else {
            return false;
        };
        // Every `ρ'` is at least the floor: a reach within WORTH of it cannot pay (and costs
        // nothing to tell).
        if n < 2 || n >= u32::MAX as usize || !(swarm_reach > WORTH * 2.0 * terms.0) {
            return false;
        }
        if !self.radii(terms, packed) {
            return false;
        }
        let median = self.median_radius();
        if !(swarm_reach > WORTH * 2.0 * median) {
            return false;
        }
        let Some(cells) = self.cells(packed, 2.0 * median) else {
            return false;
        };
        if self.count(packed, &cells) > CROWDED * n {
            return false;
        }
        if !self.list_holds(packed) {
            self.grown.clear();
            self.grown.extend(self.rho.iter().map(|r| r * (1.0 + SKIN)));
            self.listed_at.clear();
            self.listed_at.extend(packed.iter().map(|d| d[0]));
            self.sort_by_cell(packed);
            let mut list = std::mem::take(&mut self.list);
            self.scan(&cells, &mut list);
            self.list = list;
            self.scans += 1;
        }
        self.take_from_list(packed, out);
        true
    }

    /// Whether the pair list still holds every pair within the current radii: every drone has
    /// `|p − p⁰| + ρ' ≤ ρ⁺` (module docs), with margin.
    fn list_holds(&self, packed: &[Packed]) -> bool {
        packed.len() == self.grown.len()
            && packed
                .iter()
                .zip(&self.listed_at)
                .zip(self.grown.iter().zip(&self.rho))
                .all(|((d, p0), (grown, rho))| {
                    let room = grown * (1.0 - LIST_MARGIN) - rho;
                    let e = sub(&d[0], p0);
                    room >= 0.0 && dot(&e, &e) <= room * room
                })
    }

    /// The listed pairs within the current radii, `|Δp|² < (ρ'_i + ρ'_j)²` (the scan's test),
    /// into `out`, in the list's order.
    fn take_from_list(&self, packed: &[Packed], out: &mut Vec<(u32, u32)>) {
        out.clear();
        out.resize(self.list.len(), (0, 0));
        let mut len = 0;
        for &(i, j) in &self.list {
            let (p, q) = (&packed[i as usize][0], &packed[j as usize][0]);
            let (ex, ey, ez) = (q[0] - p[0], q[1] - p[1], q[2] - p[2]);
            let r = self.rho[i as usize] + self.rho[j as usize];
            out[len] = (i, j);
            len += (ex * ex + ey * ey + ez * ez < r * r) as usize;
        }
        out.truncate(len);
    }

    /// `ρ'` of every drone (module docs) from the filter's
    /// [`radius_terms`](PairFilter::radius_terms); `false` when an entry is not finite.
    fn radii(&mut self, (floor, half_b, k): (f64, f64, [f64; 3]), packed: &[Packed]) -> bool {
        let n = packed.len() as f64;
        let mut mean = [[0.0; 3]; 4];
        for d in packed {
            for x in 1..4 {
                for a in 0..3 {
                    mean[x][a] += d[x][a];
                }
            }
        }
        for m in &mut mean {
            for v in m.iter_mut() {
                *v /= n;
            }
        }
        self.rho.clear();
        let mut finite = true;
        for d in packed {
            let mut r = half_b;
            for x in 1..4 {
                let e = sub(&d[x], &mean[x]);
                r += k[x - 1] * dot(&e, &e).sqrt();
            }
            // Checked before the `max`, which would read a NaN as `floor`.
            finite &= r.is_finite() && d[0].iter().all(|p| p.is_finite());
            let r = r.max(floor) * (1.0 + SLACK);
            self.rho.push(r);
        }
        finite
    }

    /// The median `ρ'`.
    fn median_radius(&mut self) -> f64 {
        self.scratch.clear();
        self.scratch.extend_from_slice(&self.rho);
        let mid = self.scratch.len() / 2;
        *self.scratch.select_nth_unstable_by(mid, f64::total_cmp).1
    }

    /// The grid over the positions' box: cells of edge `edge` (twice the median `ρ'`), grown
    /// while there are too many.
    fn cells(&mut self, packed: &[Packed], mut edge: f64) -> Option<Cells> {
        let n = packed.len();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for d in packed {
            for a in 0..3 {
                lo[a] = lo[a].min(d[0][a]);
                hi[a] = hi[a].max(d[0][a]);
            }
        }
        let limit = (CELLS_PER_DRONE * n + CELLS_MIN) as f64;
        for _ in 0..64 {
            if !(edge > 0.0) || !edge.is_finite() {
                return None;
            }
            let dims = [0, 1, 2].map(|a| ((hi[a] - lo[a]) / edge) as usize + 1);
            if (dims[0] as f64) * (dims[1] as f64) * (dims[2] as f64) <= limit {
                return Some(Cells {
                    lo,
                    scale: 1.0 / edge,
                    dims,
                });
            }
            edge *= 1.25;
        }
        None
    }

    /// Counting pass: the cell of every drone and the counts; returns `Σ count²`.
    fn count(&mut self, packed: &[Packed], c: &Cells) -> usize {
        let [_, dy, dz] = c.dims;
        self.start.clear();
        self.start.resize(c.dims.iter().product::<usize>() + 1, 0);
        self.cell_of.clear();
        for d in packed {
            let [x, y, z] = [0, 1, 2].map(|a| c.coord(a, d[0][a]));
            let l = (x * dy + y) * dz + z;
            self.cell_of.push(l as u32);
            self.start[l + 1] += 1;
        }
        self.start.iter().map(|&k| k as usize * k as usize).sum()
    }

    /// Stable counting sort of the drones, with their grown radii, by cell (counts in
    /// `start[c + 1]`).
    fn sort_by_cell(&mut self, packed: &[Packed]) {
        let mut acc = 0;
        for s in self.start.iter_mut() {
            acc += *s;
            *s = acc;
        }
        // start[c + 1] is now the end of cell c; place each drone at the end of its cell,
        // walking backwards (stable), which leaves start[c] = the first slot of cell c.
        let n = packed.len();
        self.order.resize(n, 0);
        self.sorted.resize(n, [0.0; 4]);
        for i in (0..n).rev() {
            let c = self.cell_of[i] as usize + 1;
            self.start[c] -= 1;
            let slot = self.start[c] as usize;
            self.order[slot] = i as u32;
            let p = packed[i][0];
            self.sorted[slot] = [p[0], p[1], p[2], self.grown[i]];
        }
        // Every start[c + 1] moved back to the first slot of cell c: shift by one.
        self.start.rotate_left(1);
        let last = self.start.len() - 1;
        self.start[last] = n as u32;
    }

    /// Every drone scans its window for the drones ranked below it (module docs).
    fn scan(&self, c: &Cells, found: &mut Vec<(u32, u32)>) {
        let [_, dy, dz] = c.dims;
        let RadiusSearch {
            start,
            order,
            sorted,
            ..
        } = self;
        found.clear();
        let mut len = 0;
        for (&i, &[px, py, pz, ri]) in order.iter().zip(sorted.iter()) {
            // Widened by far more than the round-off of `p ± w` and of the cell coordinates.
            let w = 2.0 * ri * (1.0 + 1e-9) + 1e-9;
            let p = [px, py, pz];
            let lo = [0, 1, 2].map(|a| c.coord(a, p[a] - w));
            let hi = [0, 1, 2].map(|a| c.coord(a, p[a] + w));
            for x in lo[0]..=hi[0] {
                for y in lo[1]..=hi[1] {
                    let column = (x * dy + y) * dz;
                    let (s, e) = (
                        start[column + lo[2]] as usize,
                        start[column + hi[2] + 1] as usize,
                    );
                    if found.len() < len + (e - s) {
                        found.resize(len + (e - s), (0, 0));
                    }
                    for t in s..e {
                        let [qx, qy, qz, rj] = sorted[t];
                        let j = order[t];
                        let below = rj < ri || (rj == ri && j < i);
                        let (ex, ey, ez) = (qx - px, qy - py, qz - pz);
                        let r = ri + rj;
                        let hit = below & (ex * ex + ey * ey + ez * ez < r * r);
                        found[len] = (i.min(j), i.max(j));
                        len += hit as usize;
                    }
                }
            }
        }
        found.truncate(len);
    }

    /// Sort `pairs` (each `(min, max)` of `n` drones) lexicographically: a counting sort by the
    /// first index, then each drone's few partners by insertion.
    pub(in crate::swarm::safe) fn sort(&mut self, n: usize, pairs: &mut Vec<(u32, u32)>) {
        let RadiusSearch { found, cursor, .. } = self;
        std::mem::swap(found, pairs);
        cursor.clear();
        cursor.resize(n + 1, 0);
        for &(a, _) in found.iter() {
            cursor[a as usize + 1] += 1;
        }
        for a in 0..n {
            cursor[a + 1] += cursor[a];
        }
        pairs.clear();
        pairs.resize(found.len(), (0, 0));
        for &(a, b) in found.iter() {
            let c = &mut cursor[a as usize];
            pairs[*c as usize] = (a, b);
            *c += 1;
        }
        // cursor[a] is now the end of drone a's pairs, and the start of drone a + 1's.
        let mut s = 0;
        for &e in &cursor[..n] {
            insertion_sort(&mut pairs[s..e as usize]);
            s = e as usize;
        }
    }
}

/// Sort a drone's few partners (same first index) by the second.
fn insertion_sort(x: &mut [(u32, u32)]) {
    for k in 1..x.len() {
        let v = x[k];
        let mut t = k;
        while t > 0 && x[t - 1].1 > v.1 {
            x[t] = x[t - 1];
            t -= 1;
        }
        x[t] = v;
    }
}

#[cfg(test)]
mod tests;
