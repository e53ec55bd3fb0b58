//! Candidate pairs by a uniform grid: O(N) instead of all N²/2 pairs.
//!
//! [`Grid::pairs_within`] reports every pair `(i, j)`, `i < j`, exactly once, with
//! `|p_i − p_j|_a < reach_a` in all three axes `a` (the cuboid of eq. 23 when `reach = r`). The
//! grid is only a filter: the exact test above decides, so the set of pairs is the one of the
//! all-pairs loop, bit for bit.
//!
//! # Design
//!
//! * **Small swarms** (`n <` [`BRUTE_FORCE_BELOW`]): the plain `i < j` double loop. Its output
//!   order (lexicographic in `(i, j)`) is part of the contract for `n < 48`: the paper's 8- and
//!   10-drone flights are reproduced bit for bit and the order of the pairs is the order of the
//!   collision rows.
//! * **Dense grid** (the normal case above the threshold): cells of edge `cell_a ≥ reach_a` per
//!   axis over the bounding box of the positions, one empty layer of padding cells around it so
//!   that no neighbour index needs a bounds check, linear index `(x·Dy + y)·Dz + z`. The drones
//!   are counting-sorted by cell (stable, so within a cell by drone index) and their positions
//!   copied in that order, so the inner loop runs over contiguous memory. Each pair of cells is
//!   visited once with the half stencil (own cell + the 13 "forward" neighbours); since the cells
//!   `z−1, z, z+1` of one `(x, y)` column are contiguous in the sorted array, the stencil is five
//!   contiguous ranges: the own cell followed by cell `z+1`, and the three-cell column segments
//!   of `(x, y+1)`, `(x+1, y−1)`, `(x+1, y)`, `(x+1, y+1)`. They are gathered once per cell into
//!   one contiguous buffer, own cell first, so the `t`-th drone of the cell scans the single range
//!   `t + 1..` of it (fewer, longer loops: −10 % at N = 10000). The inner loop is branch free
//!   (the candidate is written, the length advances by the test's outcome).
//!   When the box has too many cells (`>` [`CELLS_PER_DRONE`]` · n`) the cells are enlarged by a
//!   common factor; still correct, and right for spread swarms.
//! * **Hash fallback**: if enlarged cells would be crowded (a cluster plus a far straggler makes
//!   the box huge), cells of edge `≈ reach` are hashed into `2^k ≥ 2n` buckets instead; each
//!   sorted drone keeps its cell coordinates so that a bucket scan only accepts the drones of the
//!   wanted cell (collisions then cost time, never a duplicate or a miss).
//!
//! Cell indices are `⌊(p_a − min_a)/cell_a⌋` computed as a truncating cast of a non-negative
//! product (no `floor()`). To make "closer than `reach_a` ⇒ cell indices differ by at most one"
//! hold despite rounding, `cell_a` exceeds `reach_a` by a margin `1e-12·reach_a + 1e-14·span_a`,
//! far above the few-ulp error of `(p_a − min_a)·(1/cell_a)`. Non-finite positions fall into some
//! cell and never pass the exact test; a reach `≤ 0` or NaN in any axis gives no pair.
//!
//! # Order (for `n ≥` [`BRUTE_FORCE_BELOW`])
//!
//! Deterministic for given inputs, otherwise unspecified: every pair is written as
//! `(min, max)`; dense grid: cells in increasing linear index, within a cell the drones by index,
//! for each drone the later drones of its own cell, then cell `z+1`, then the four column segments
//! in the order above (within a segment by cell, then by drone index); hash fallback: drones by (bucket, index), candidates by own cell then the 13 forward
//! offsets. Callers must not rely on it.
//!
//! All buffers are kept in the [`Grid`] between calls: no heap allocation in the steady state.
//!
//! # Between ticks
//!
//! [`PairList`] keeps the grid's pairs within a wider reach (a Verlet list) and only re-tests
//! those while the drones' relative displacements stay inside the skin: the same set, exactly
//! (paper mode; safe mode's reach changes every tick, so it calls the grid directly).

use nalgebra::Vector3;

use super::active_set::cuboid_active;

/// Below this many drones the all-pairs loop is used. Measured (benches/neighbors.rs,
/// `NEIGHBORS_THRESHOLD`) on the densest n drones of the N = 1000 snapshot, ~19 pairs per drone:
/// all-pairs 3.1 µs vs grid 5–6 µs at n = 80, 9 vs 11 µs at n = 128, 27 vs 14 µs at n = 160; on
/// the N = 80 snapshot itself 2.8 vs 3.8 µs. Must stay ≥ [`ORDERED_BELOW`].
pub const BRUTE_FORCE_BELOW: usize = 96;

/// Below this many drones the output order is the `i < j` double loop, whatever the threshold
/// (the paper's small flights are reproduced bit for bit).
pub const ORDERED_BELOW: usize = 48;

/// The z axis is cut into cells of `cell / Z_SPLIT` (the stencil then spans `±Z_SPLIT` cells
/// in z, still contiguous), which trims the candidates outside the cuboid. Measured on the
/// snapshots (N = 1000, 10000): 2 and 4 are no faster than 1 once the stencil is gathered (fewer
/// drones per cell to share a gather), so 1.
const Z_SPLIT: usize = 1;

/// The dense grid may have up to this many cells (padding included) per drone, plus
/// `CELLS_MIN`, before the cells are enlarged.
pub const CELLS_PER_DRONE: usize = 8;
const CELLS_MIN: usize = 512;

/// If the cells had to be enlarged, the dense grid is kept only while a drone shares its cell
/// with fewer than this many others on average (`Σ count² / n`); else the hash fallback runs.
const CROWDED: usize = 12;

#[derive(Debug, Clone)]
pub struct Grid {
    brute_force_below: usize,
    /// Cell (or bucket) start offsets into the sorted arrays; `len = cells + 1`.
    start: Vec<u32>,
    /// Cell (or bucket) of every drone, by drone index.
    cell_of: Vec<u32>,
    /// Drone index of every sorted slot.
    order: Vec<u32>,
    /// Positions in sorted order.
    sorted: Vec<[f64; 3]>,
    /// Hash fallback: integer cell coordinates, by drone index then (sorted) by slot.
    coords_of: Vec<[u64; 3]>,
    coords: Vec<[u64; 3]>,
    /// Dense grid: the candidates of one cell's stencil, gathered contiguously.
    gather_p: Vec<[f64; 3]>,
    gather_id: Vec<u32>,
}

impl Default for Grid {
    fn default() -> Self {
        Self::new()
    }
}

/// Which path a call took (for tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    Brute,
    Dense,
    Hash,
    Empty,
}

/// Per-axis geometry of a call: lower corner, `1/cell`, and cell counts (unpadded).
struct Frame {
    lo: [f64; 3],
    scale: [f64; 3],
    dims: [usize; 3],
}

impl Grid {
    pub fn new() -> Self {
        Self::with_brute_force_below(BRUTE_FORCE_BELOW)
    }

    /// A grid that uses the all-pairs loop below `max(n, ORDERED_BELOW)` drones (for
    /// measurements; [`ORDERED_BELOW`] keeps the order of the small flights).
    pub fn with_brute_force_below(n: usize) -> Self {
        Grid {
            brute_force_below: n.max(ORDERED_BELOW),
            start: Vec::new(),
            cell_of: Vec::new(),
            order: Vec::new(),
            sorted: Vec::new(),
            coords_of: Vec::new(),
            coords: Vec::new(),
            gather_p: Vec::new(),
            gather_id: Vec::new(),
        }
    }

    /// Every pair `(i, j)`, `i < j`, with `|p_i − p_j|_a < reach_a` in all three axes, written
    /// to `out` (cleared first). Order: see the module doc (`i < j` lexicographic for `n < 48`).
    pub fn pairs_within(
        &mut self,
        p: &[Vector3<f64>],
        reach: Vector3<f64>,
        out: &mut Vec<(u32, u32)>,
    ) {
        self.pairs_within_path(p, reach, out);
    }

    fn pairs_within_path(
        &mut self,
        p: &[Vector3<f64>],
        reach: Vector3<f64>,
        out: &mut Vec<(u32, u32)>,
    ) -> Path {
        out.clear();
        let n = p.len();
        // `!(r > 0)` also catches NaN: no pair can pass `|d| < r`.
        if n < 2 || reach.iter().any(|r| !(*r > 0.0)) {
            return Path::Empty;
        }
        if n < self.brute_force_below {
            all_pairs(p, reach, out);
            return Path::Brute;
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for q in p {
            for a in 0..3 {
                lo[a] = lo[a].min(q[a]);
                hi[a] = hi[a].max(q[a]);
            }
        }
        let fine = frame(lo, hi, reach, 1.0);
        let limit = CELLS_PER_DRONE * n + CELLS_MIN;
        if let Some(f) = fine.as_ref().filter(|f| padded_cells(f) <= limit) {
            self.count_dense(p, f);
            self.dense(p, reach, f, out);
            return Path::Dense;
        }
        // Too many (or non-finite) cells: enlarge them by a common factor.
        let mut factor = match &fine {
            Some(f) => (padded_cells(f) as f64 / limit as f64).cbrt().max(1.0),
            None => f64::INFINITY,
        };
        for _ in 0..64 {
            if !factor.is_finite() {
                break;
            }
            if let Some(f) = frame(lo, hi, reach, factor).filter(|f| padded_cells(f) <= limit) {
                if self.count_dense(p, &f) <= CROWDED * n {
                    self.dense(p, reach, &f, out);
                    return Path::Dense;
                }
                break;
            }
            factor *= 1.25;
        }
        self.hashed(p, reach, lo, hi, out);
        Path::Hash
    }

    /// Counting pass of the dense grid; returns `Σ count²` (the work of the pair loop, ×2).
    fn count_dense(&mut self, p: &[Vector3<f64>], f: &Frame) -> usize {
        let n = p.len();
        let [_, dy, dz] = padded(f);
        let cells = padded_cells(f);
        self.start.clear();
        self.start.resize(cells + 2, 0);
        self.cell_of.resize(n, 0);
        for (i, q) in p.iter().enumerate() {
            // Non-negative products: the truncating cast is ⌊·⌋ (NaN → 0).
            let c =
                [0, 1, 2].map(|a| (((q[a] - f.lo[a]) * f.scale[a]) as usize).min(f.dims[a] - 1));
            let l = ((c[0] + 1) * dy + c[1] + 1) * dz + c[2] + Z_SPLIT;
            self.cell_of[i] = l as u32;
            self.start[l + 1] += 1;
        }
        self.start
            .iter()
            .map(|&c| (c as usize) * (c as usize))
            .sum()
    }

    /// The pair loop of the dense grid; `count_dense(p, f)` must have run just before.
    fn dense(
        &mut self,
        p: &[Vector3<f64>],
        reach: Vector3<f64>,
        f: &Frame,
        out: &mut Vec<(u32, u32)>,
    ) {
        let [dx, dy, dz] = padded(f);
        const M: usize = Z_SPLIT;
        self.sort_by_cell(p);
        let r = [reach.x, reach.y, reach.z];
        let Grid {
            start,
            sorted,
            order,
            gather_p,
            gather_id,
            ..
        } = self;
        let mut len = 0usize;
        let plane = dy * dz;
        for x in 1..dx - 1 {
            for y in 1..dy - 1 {
                let column = x * plane + y * dz;
                for z in M..dz - M {
                    let l = column + z;
                    let (a, b) = (start[l] as usize, start[l + 1] as usize);
                    if a == b {
                        continue;
                    }
                    // The five contiguous ranges of the half stencil.
                    let own_end = start[l + M + 1] as usize;
                    let seg = |m: usize| (start[m - M] as usize, start[m + M + 1] as usize);
                    let ranges = [
                        seg(l + dz),
                        seg(l + plane - dz),
                        seg(l + plane),
                        seg(l + plane + dz),
                    ];
                    // Gathered: own cell, the z-forward cells, then the four segments; drone
                    // `t` of the cell then scans the single range `t + 1..`.
                    gather_p.clear();
                    gather_id.clear();
                    gather_p.extend_from_slice(&sorted[a..own_end]);
                    gather_id.extend_from_slice(&order[a..own_end]);
                    for &(s, e) in &ranges {
                        gather_p.extend_from_slice(&sorted[s..e]);
                        gather_id.extend_from_slice(&order[s..e]);
                    }
                    let cnt = gather_p.len();
                    for t in 0..b - a {
                        let need = len + cnt - t - 1;
                        if out.len() < need {
                            out.resize(need, (0, 0));
                        }
                        let (pk, ok) = (gather_p[t], gather_id[t]);
                        len = scan(gather_p, gather_id, t + 1, cnt, pk, ok, r, out, len);
                    }
                }
            }
        }
        out.truncate(len);
    }

    /// Stable counting sort of the drones by `cell_of` (counts already in `start[c + 1]`).
    fn sort_by_cell(&mut self, p: &[Vector3<f64>]) {
        let n = p.len();
        // Prefix sums: start[c] = first slot of cell c; start[c + 1] used as the moving cursor.
        let mut acc = 0u32;
        for s in self.start.iter_mut() {
            acc += *s;
            *s = acc;
        }
        // Now start[c + 1] = end of cell c = start of c + 1 ... shift by placing with start[c].
        self.order.resize(n, 0);
        self.sorted.resize(n, [0.0; 3]);
        for (i, q) in p.iter().enumerate() {
            let c = self.cell_of[i] as usize;
            let slot = self.start[c] as usize;
            self.start[c] += 1;
            self.order[slot] = i as u32;
            self.sorted[slot] = [q.x, q.y, q.z];
        }
        // Every start[c] advanced to the end of cell c = the start of cell c + 1: shift back.
        for c in (1..self.start.len()).rev() {
            self.start[c] = self.start[c - 1];
        }
        self.start[0] = 0;
    }

    /// Hash fallback with cells of edge ≈ `reach` (see the module doc).
    fn hashed(
        &mut self,
        p: &[Vector3<f64>],
        reach: Vector3<f64>,
        lo: [f64; 3],
        hi: [f64; 3],
        out: &mut Vec<(u32, u32)>,
    ) {
        let n = p.len();
        let scale = [0, 1, 2].map(|a| 1.0 / cell_edge(reach[a], hi[a] - lo[a]));
        let nb = (2 * n).next_power_of_two();
        let mask = nb - 1;
        self.start.clear();
        self.start.resize(nb + 1, 0);
        self.cell_of.resize(n, 0);
        self.coords_of.resize(n, [0; 3]);
        for (i, q) in p.iter().enumerate() {
            // Saturating casts: a clamp is monotone, so close drones stay in adjacent cells.
            let c = [0, 1, 2].map(|a| ((q[a] - lo[a]) * scale[a]) as u64);
            let b = hash(c, mask);
            self.coords_of[i] = c;
            self.cell_of[i] = b as u32;
            self.start[b + 1] += 1;
        }
        self.sort_by_cell(p);
        self.coords.resize(n, [0; 3]);
        for (slot, &i) in self.order.iter().enumerate() {
            self.coords[slot] = self.coords_of[i as usize];
        }
        let r = [reach.x, reach.y, reach.z];
        let mut len = 0usize;
        for k in 0..n {
            let (pk, ok, ck) = (self.sorted[k], self.order[k], self.coords[k]);
            let b = self.cell_of[ok as usize] as usize;
            let own_end = self.start[b + 1] as usize;
            len = self.scan_cell(k + 1, own_end, ck, pk, ok, r, out, len);
            for o in FORWARD {
                let t = [0, 1, 2].map(|a| ck[a].wrapping_add_signed(o[a]));
                let b = hash(t, mask);
                let (s, e) = (self.start[b] as usize, self.start[b + 1] as usize);
                len = self.scan_cell(s, e, t, pk, ok, r, out, len);
            }
        }
        out.truncate(len);
    }

    /// Hash fallback: the drones of slots `s..e` that lie in cell `t` and pass the exact test.
    #[allow(clippy::too_many_arguments)]
    fn scan_cell(
        &self,
        s: usize,
        e: usize,
        t: [u64; 3],
        pk: [f64; 3],
        ok: u32,
        r: [f64; 3],
        out: &mut Vec<(u32, u32)>,
        mut len: usize,
    ) -> usize {
        if s >= e {
            return len;
        }
        if out.len() < len + (e - s) {
            out.resize(len + (e - s), (0, 0));
        }
        for j in s..e {
            let q = self.sorted[j];
            let hit = self.coords[j] == t
                && (q[0] - pk[0]).abs() < r[0]
                && (q[1] - pk[1]).abs() < r[1]
                && (q[2] - pk[2]).abs() < r[2];
            let oj = self.order[j];
            out[len] = (ok.min(oj), ok.max(oj));
            len += hit as usize;
        }
        len
    }
}

/// The 13 forward neighbour offsets (lexicographically positive).
const FORWARD: [[i64; 3]; 13] = [
    [0, 0, 1],
    [0, 1, -1],
    [0, 1, 0],
    [0, 1, 1],
    [1, -1, -1],
    [1, -1, 0],
    [1, -1, 1],
    [1, 0, -1],
    [1, 0, 0],
    [1, 0, 1],
    [1, 1, -1],
    [1, 1, 0],
    [1, 1, 1],
];

/// Dense grid inner loop: candidates in slots `s..e` against drone `ok` at `pk`. `out` must hold
/// at least `len + (e − s)` entries; returns the new length.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn scan(
    sorted: &[[f64; 3]],
    order: &[u32],
    s: usize,
    e: usize,
    pk: [f64; 3],
    ok: u32,
    r: [f64; 3],
    out: &mut [(u32, u32)],
    mut len: usize,
) -> usize {
    if s >= e {
        return len;
    }
    let w = &mut out[len..len + (e - s)];
    let mut m = 0;
    for (q, &oj) in sorted[s..e].iter().zip(&order[s..e]) {
        let hit = ((q[0] - pk[0]).abs() < r[0])
            & ((q[1] - pk[1]).abs() < r[1])
            & ((q[2] - pk[2]).abs() < r[2]);
        w[m] = (ok.min(oj), ok.max(oj));
        m += hit as usize;
    }
    len += m;
    len
}

/// Default skin of a [`PairList`], as a fraction of the reach per axis.
pub const PAIR_LIST_SKIN: f64 = 0.25;

/// Candidate pairs kept from tick to tick (a Verlet list): the pairs within `reach · (1 + skin)`
/// are found by the [`Grid`] once, and each call only tests those against `reach`, until the
/// drones have moved too far relative to each other.
///
/// Exact, not approximate: a pair left out of the list was at least `skin · reach_a` beyond
/// `reach_a` in some axis `a` when the list was built. If the displacements since then
/// (`p_i − p0_i`) spread over at most `skin · reach_a / 2` in every axis, no pair can have
/// closed that gap, so the list holds every pair within `reach`, and the exact test decides as in
/// [`Grid::pairs_within`]: the same set. The order is the list's, that of the grid at the
/// build; below the grid's all-pairs threshold that is lexicographic, as the grid's own.
/// A common translation of the swarm costs no rebuild (only the spread counts). The list is
/// built again when that spread is exceeded, when the number of drones or the reach changes, or
/// when a position is not finite or beyond `1e9` (where round-off could eat the margin).
///
/// Measured on the Table I set-up at N = 80: 246 searches in 2 800 ticks (14 s), and 7 % fewer
/// instructions for the whole 20 s flight (callgrind); a skin of 0.1 or 1.0 costs 1–2 % more
/// than 0.25 or 0.5.
#[derive(Debug, Clone)]
pub struct PairList {
    grid: Grid,
    /// Skin as a fraction of the reach per axis; `0`: off (every call is the grid's).
    skin: f64,
    /// Pairs within `reach0 · (1 + skin)` at the build, in the grid's order.
    list: Vec<(u32, u32)>,
    /// Positions at the build.
    p0: Vec<Vector3<f64>>,
    /// The reach the list was built for; `None`: no list.
    reach0: Option<Vector3<f64>>,
    /// Builds so far.
    builds: u64,
}

impl Default for PairList {
    fn default() -> Self {
        Self::new(PAIR_LIST_SKIN)
    }
}

impl PairList {
    /// A list with the given skin (fraction of the reach; `0` switches it off).
    pub fn new(skin: f64) -> Self {
        PairList {
            grid: Grid::new(),
            skin: if skin > 0.0 && skin.is_finite() {
                skin
            } else {
                0.0
            },
            list: Vec::new(),
            p0: Vec::new(),
            reach0: None,
            builds: 0,
        }
    }

    /// Keep the list between calls (`true`, the default) or find the pairs afresh on every call
    /// (a replay of one snapshot must, or every repeat after the first skips the search).
    pub fn set_enabled(&mut self, on: bool) {
        self.skin = if on { PAIR_LIST_SKIN } else { 0.0 };
        self.reach0 = None;
    }

    /// How many times the list was built (each one a full search by the grid).
    pub fn builds(&self) -> u64 {
        self.builds
    }

    /// Every pair `(i, j)`, `i < j`, with `|p_i − p_j|_a < reach_a` in all three axes, written
    /// to `out` (cleared first): the set of [`Grid::pairs_within`].
    pub fn pairs_within(
        &mut self,
        p: &[Vector3<f64>],
        reach: Vector3<f64>,
        out: &mut Vec<(u32, u32)>,
    ) {
        if self.skin == 0.0 {
            self.grid.pairs_within(p, reach, out);
            return;
        }
        if !self.still_valid(p, reach) {
            let wide = reach * (1.0 + self.skin);
            self.grid.pairs_within(p, wide, &mut self.list);
            self.p0.clear();
            self.p0.extend_from_slice(p);
            self.reach0 = Some(reach);
            self.builds += 1;
        }
        out.clear();
        for &(i, j) in &self.list {
            let d = p[i as usize] - p[j as usize];
            if cuboid_active(&d, &reach) {
                out.push((i, j));
            }
        }
    }

    /// Whether the stored list still holds every pair within `reach` of `p` (see the type).
    fn still_valid(&self, p: &[Vector3<f64>], reach: Vector3<f64>) -> bool {
        let same_reach = self.reach0.is_some_and(|r| {
            r.iter()
                .zip(reach.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits())
        });
        if !same_reach || self.p0.len() != p.len() {
            return false;
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let mut bounded = true;
        for (q, q0) in p.iter().zip(&self.p0) {
            for a in 0..3 {
                let d = q[a] - q0[a];
                lo[a] = lo[a].min(d);
                hi[a] = hi[a].max(d);
                // False for NaN, now or at the build (`min`/`max` would skip it).
                bounded &= (q[a].abs() <= 1e9) & (d.abs() <= 1e9);
            }
        }
        bounded && (0..3).all(|a| hi[a] - lo[a] <= 0.5 * self.skin * reach[a])
    }
}

/// The all-pairs loop: every pair `(i, j)`, `i < j`, with `|p_i − p_j|_a < reach_a` in all three
/// axes, appended to `out` in lexicographic order (the grid's test; safe mode uses it directly
/// for small swarms). A branch-free variant measured slower.
pub fn all_pairs(p: &[Vector3<f64>], reach: Vector3<f64>, out: &mut Vec<(u32, u32)>) {
    for i in 0..p.len() {
        let pi = p[i];
        for (j, q) in p.iter().enumerate().skip(i + 1) {
            if cuboid_active(&(pi - q), &reach) {
                out.push((i as u32, j as u32));
            }
        }
    }
}

/// A cell edge that exceeds `reach` by far more than the rounding of `(p − lo)/cell` over a box
/// of `span` (see the module doc).
fn cell_edge(reach: f64, span: f64) -> f64 {
    let span = if span.is_finite() { span } else { 0.0 };
    reach + reach * 1e-12 + span * 1e-14
}

/// The grid geometry with cells `factor` times the minimal edge; `None` if not finite.
fn frame(lo: [f64; 3], hi: [f64; 3], reach: Vector3<f64>, factor: f64) -> Option<Frame> {
    let mut scale = [0.0; 3];
    let mut dims = [0usize; 3];
    for a in 0..3 {
        let span = hi[a] - lo[a];
        if !span.is_finite() {
            return None;
        }
        // reach = ∞ → scale 0: a single cell along that axis.
        let split = if a == 2 { Z_SPLIT as f64 } else { 1.0 };
        scale[a] = split / (cell_edge(reach[a], span) * factor);
        let top = span * scale[a];
        if !(top < 1e9) {
            return None;
        }
        dims[a] = top as usize + 1;
    }
    Some(Frame { lo, scale, dims })
}

/// Cell counts with the padding: one layer in x and y, `Z_SPLIT` layers in z, on each side.
fn padded(f: &Frame) -> [usize; 3] {
    [f.dims[0] + 2, f.dims[1] + 2, f.dims[2] + 2 * Z_SPLIT]
}

fn padded_cells(f: &Frame) -> usize {
    padded(f)
        .iter()
        .fold(1usize, |acc, &d| acc.saturating_mul(d))
}

fn hash(c: [u64; 3], mask: usize) -> usize {
    let h = c[0].wrapping_mul(73_856_093)
        ^ c[1].wrapping_mul(19_349_663)
        ^ c[2].wrapping_mul(83_492_791);
    // Mix the high bits down so that large coordinates spread too.
    let h = h ^ (h >> 29);
    (h as usize) & mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::random_cube;
    use rand::{Rng, SeedableRng};

    fn brute(p: &[Vector3<f64>], r: Vector3<f64>) -> Vec<(u32, u32)> {
        let mut v = vec![];
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let d = p[i] - p[j];
                if d.x.abs() < r.x && d.y.abs() < r.y && d.z.abs() < r.z {
                    v.push((i as u32, j as u32));
                }
            }
        }
        v
    }

    #[test]
    fn all_pairs_is_the_lexicographic_loop_and_the_grid_set() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let p: Vec<Vector3<f64>> = (0..200)
            .map(|_| Vector3::from_fn(|_, _| rng.gen_range(0.0..5.0)))
            .collect();
        for r in [0.3, 1.0, 7.0] {
            let reach = Vector3::repeat(r);
            let mut a = vec![(9, 9)];
            a.clear();
            all_pairs(&p, reach, &mut a);
            assert_eq!(a, brute(&p, reach), "reach {r}: order and set");
            let (g, _) = grid_pairs(&mut Grid::with_brute_force_below(0), &p, reach);
            assert_eq!(a, g, "reach {r}: grid");
            assert!(!a.is_empty());
        }
    }

    /// A pair list along random walks (small relative moves, common translations, jumps, a
    /// NaN, a new reach, a new count) gives the all-pairs set on every call, in the all-pairs
    /// order below the grid's threshold, and is rebuilt only when needed.
    #[test]
    fn pair_list_is_the_all_pairs_set_along_a_walk() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for n in [2usize, 40, 80, 150, 400] {
            let edge = 0.8 * (n as f64).cbrt();
            let mut p = cube(n, edge, n as u64);
            let mut list = PairList::default();
            let mut reach = Vector3::new(0.4, 0.3, 0.5);
            let mut out = vec![(5, 5)];
            let steps = 300;
            for step in 0..steps {
                match step {
                    100 => p[n / 2].x += 3.0,
                    150 => p
                        .iter_mut()
                        .for_each(|q| *q += Vector3::new(5.0, -2.0, 1.0)),
                    200 => reach.y = 0.35,
                    250 => p[0].z = f64::NAN,
                    251 => p[0].z = 0.0,
                    _ => {
                        for q in p.iter_mut() {
                            *q += Vector3::from_fn(|_, _| rng.gen_range(-0.004..0.004));
                        }
                    }
                }
                let before = list.builds();
                list.pairs_within(&p, reach, &mut out);
                let want = brute(&p, reach);
                if n < BRUTE_FORCE_BELOW {
                    assert_eq!(out, want, "n = {n}, step {step}: set and order");
                } else {
                    let mut got = out.clone();
                    got.sort_unstable();
                    assert_eq!(got, want, "n = {n}, step {step}: set");
                }
                let built = list.builds() > before;
                // A common translation keeps the list; a jump, a new reach, a NaN (and the
                // call after it) rebuild it.
                if step == 150 {
                    assert!(!built, "n = {n}: a translation rebuilt the list");
                }
                if [100, 200, 250, 251].contains(&step) && n > 2 {
                    assert!(built, "n = {n}, step {step}: not rebuilt");
                }
            }
            assert!(
                list.builds() < steps as u64 / 4,
                "n = {n}: {} builds",
                list.builds()
            );
            // Fewer drones: rebuilt, still right.
            p.truncate(n - 1);
            list.pairs_within(&p, reach, &mut out);
            out.sort_unstable();
            assert_eq!(out, brute(&p, reach), "n = {n} - 1");
        }
        // Off: every call searches, nothing is counted.
        let p = cube(50, 3.0, 2);
        let mut list = PairList::new(0.0);
        list.pairs_within(&p, Vector3::repeat(0.5), &mut vec![]);
        assert_eq!(list.builds(), 0);
    }

    /// The grid's pairs, checked to be unique and `i < j`, and sorted.
    fn grid_pairs(g: &mut Grid, p: &[Vector3<f64>], r: Vector3<f64>) -> (Vec<(u32, u32)>, Path) {
        let mut out = vec![(7, 7); 3];
        let path = g.pairs_within_path(p, r, &mut out);
        assert!(out.iter().all(|(i, j)| i < j), "i < j");
        let mut got = out.clone();
        got.sort_unstable();
        got.dedup();
        assert_eq!(got.len(), out.len(), "no duplicates");
        (got, path)
    }

    fn check(g: &mut Grid, p: &[Vector3<f64>], r: Vector3<f64>, what: &str) -> Path {
        let (got, path) = grid_pairs(g, p, r);
        assert_eq!(got, brute(p, r), "{what}: n = {}, path {path:?}", p.len());
        path
    }

    fn cube(n: usize, edge: f64, seed: u64) -> Vec<Vector3<f64>> {
        random_cube(n, edge, seed)
            .into_iter()
            .map(Vector3::from)
            .collect()
    }

    #[test]
    fn grid_equals_all_pairs() {
        let mut g = Grid::new();
        for (n, edge, seed) in [(10, 7.0, 1), (200, 7.0, 2), (1000, 20.0, 3), (3000, 5.0, 4)] {
            let p = cube(n, edge, seed);
            check(&mut g, &p, Vector3::new(0.4, 0.6, 0.5), "cube");
        }
    }

    #[test]
    fn small_swarms_keep_the_double_loop_order() {
        let mut g = Grid::new();
        let mut out = vec![];
        for n in [8, 10, 30, 47] {
            let p = cube(n, 1.0, n as u64);
            let r = Vector3::new(0.4, 0.4, 0.4);
            g.pairs_within(&p, r, &mut out);
            assert!(!out.is_empty());
            assert_eq!(out, brute(&p, r), "n = {n}: exact order");
        }
    }

    #[test]
    fn clustered_and_spread_around_the_threshold() {
        let mut g = Grid::new();
        let r = Vector3::new(0.4, 0.4, 0.4);
        for n in [46, 47, 48, 49, 50, 64, 80, 95, 96, 97, 128, 500, 2000] {
            // Clustered (about 10 pairs per drone, as in Table I) and spread.
            let edge = (n as f64 * 0.512 / 20.0).cbrt();
            let a = check(&mut g, &cube(n, edge, 10 + n as u64), r, "clustered");
            let b = check(&mut g, &cube(n, 10.0 * edge, 20 + n as u64), r, "spread");
            let want = if n < BRUTE_FORCE_BELOW {
                Path::Brute
            } else {
                Path::Dense
            };
            assert_eq!((a, b), (want, want), "n = {n}");
        }
    }

    #[test]
    fn grid_path_below_the_threshold() {
        // The grid itself (not the all-pairs loop) from the ordered limit up.
        let mut g = Grid::with_brute_force_below(0);
        let r = Vector3::new(0.4, 0.5, 0.3);
        for n in [47, 48, 49, 60, 80, 95] {
            let edge = (n as f64 * 0.5 / 20.0).cbrt();
            let want = if n < ORDERED_BELOW {
                Path::Brute
            } else {
                Path::Dense
            };
            assert_eq!(
                check(&mut g, &cube(n, edge, 80 + n as u64), r, "grid"),
                want
            );
            assert_eq!(check(&mut g, &cube(n, 8.0, 90 + n as u64), r, "grid"), want);
        }
    }

    #[test]
    fn anisotropic_reach_and_offset_boxes() {
        let mut g = Grid::new();
        for (k, (shift, r)) in [
            (-1e3, Vector3::new(0.4, 0.6, 0.5)),
            (1e6, Vector3::new(0.4, 0.4, 0.4)),
            (-1e6, Vector3::new(0.05, 2.0, 0.3)),
            (123.456, Vector3::new(5.0, 0.1, 0.1)),
        ]
        .into_iter()
        .enumerate()
        {
            let p: Vec<_> = cube(700, 6.0, 30 + k as u64)
                .into_iter()
                .map(|q| q.add_scalar(shift))
                .collect();
            check(&mut g, &p, r, "shifted");
        }
    }

    #[test]
    fn points_on_cell_boundaries_and_duplicates() {
        let mut g = Grid::new();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for r in [0.4, 0.25, 1.0 / 3.0] {
            // Coordinates on multiples of r (and r/2): many differences are exactly r, which must
            // be rejected, and many points sit on cell faces; many duplicates.
            let p: Vec<_> = (0..600)
                .map(|_| {
                    Vector3::from([0, 1, 2].map(|_| {
                        (rng.gen_range(-6i32..6) as f64) * r * 0.5 - rng.gen_range(0..2) as f64
                    }))
                })
                .collect();
            let path = check(&mut g, &p, Vector3::repeat(r), "lattice");
            assert_eq!(path, Path::Dense);
            let mut q = p.clone();
            q.extend_from_slice(&p[..200]);
            check(&mut g, &q, Vector3::repeat(r), "duplicates");
        }
        // All drones at one point: every pair.
        let p = vec![Vector3::new(-3.0, 1e6, 0.1); 60];
        let (got, _) = grid_pairs(&mut g, &p, Vector3::repeat(0.4));
        assert_eq!(got.len(), 60 * 59 / 2);
    }

    #[test]
    fn rounding_at_cell_faces_is_covered_by_the_margin() {
        // 3.6 − 3.2 < 0.4 exactly, yet ⌊3.2·2.5⌋ = 7 and ⌊3.6·2.5⌋ = 9 in floating point (with
        // min x = 0): cells of edge exactly `reach` would miss this pair.
        let (a, b) = (3.1999999999999997, 3.5999999999999996);
        assert!(b - a < 0.4);
        let mut p = cube(120, 1.0, 95)
            .into_iter()
            .map(|q| q + Vector3::new(1.8, 1.0, 1.0))
            .collect::<Vec<_>>();
        p[0] = Vector3::new(0.0, 1.0, 1.0);
        p[5] = Vector3::new(a, 1.0, 1.0);
        p[9] = Vector3::new(b, 1.0, 1.0);
        let mut g = Grid::new();
        assert_eq!(
            check(&mut g, &p, Vector3::repeat(0.4), "faces"),
            Path::Dense
        );
        // (Fine cells, not enlarged: the box is 3.6 × 1 × 1 m.)
        let f = frame([0.0, 0.5, 0.5], [b, 1.5, 1.5], Vector3::repeat(0.4), 1.0).unwrap();
        assert!(padded_cells(&f) <= CELLS_PER_DRONE * p.len() + CELLS_MIN);
        let mut out = vec![];
        g.pairs_within(&p, Vector3::repeat(0.4), &mut out);
        assert!(out.contains(&(5, 9)));
    }

    #[test]
    fn huge_coordinates() {
        let mut g = Grid::new();
        // A dense cluster far from the origin.
        let p: Vec<_> = cube(1000, 3.0, 40)
            .into_iter()
            .map(|q| q + Vector3::new(1e6, -1e6, 1e6))
            .collect();
        assert_eq!(check(&mut g, &p, Vector3::repeat(0.4), "far"), Path::Dense);
        // Spread over ±1e6: cells enlarged (or hashed), still exact; add close pairs.
        let mut p = cube(1000, 2e6, 41);
        for i in 0..300 {
            p.push(p[i] + Vector3::new(0.3, -0.2, 0.1));
        }
        check(&mut g, &p, Vector3::repeat(0.4), "wide");
    }

    #[test]
    fn cluster_with_far_stragglers_uses_the_hash() {
        let mut g = Grid::new();
        let mut p = cube(2000, 4.0, 50);
        p.push(Vector3::new(1e5, 0.0, 0.0));
        p.push(Vector3::new(0.0, -1e5, 3e4));
        p.push(Vector3::new(1e5 + 0.1, 0.0, 0.0));
        let path = check(&mut g, &p, Vector3::repeat(0.4), "stragglers");
        assert_eq!(path, Path::Hash);
        // Saturated cell coordinates: a tiny reach over a huge box.
        let mut p = cube(500, 1e12, 51);
        p.push(p[0] + Vector3::repeat(1e-9));
        let path = check(&mut g, &p, Vector3::repeat(1e-8), "tiny reach");
        assert_eq!(path, Path::Hash);
    }

    #[test]
    fn degenerate_reach_and_positions() {
        let mut g = Grid::new();
        let p = cube(300, 2.0, 60);
        for r in [
            Vector3::new(0.0, 0.4, 0.4),
            Vector3::new(-1.0, 0.4, 0.4),
            Vector3::new(f64::NAN, 0.4, 0.4),
        ] {
            let (got, path) = grid_pairs(&mut g, &p, r);
            assert!(got.is_empty());
            assert_eq!(path, Path::Empty);
        }
        // Infinite reach in one axis: a slab test.
        check(
            &mut g,
            &p,
            Vector3::new(f64::INFINITY, 0.3, 0.2),
            "infinite reach",
        );
        // Huge reach: one cell.
        check(&mut g, &p, Vector3::repeat(1e300), "huge reach");
        // Non-finite positions never pair, and do not disturb the others.
        let mut q = p.clone();
        q[3] = Vector3::new(f64::INFINITY, 0.0, 0.0);
        q[7] = Vector3::new(f64::NAN, 0.0, 0.0);
        q[9] = Vector3::new(0.0, f64::NEG_INFINITY, 0.0);
        check(&mut g, &q, Vector3::repeat(0.4), "non-finite");
        // All in a plane (flat box).
        let q: Vec<_> = p.iter().map(|v| Vector3::new(v.x, v.y, 2.5)).collect();
        check(&mut g, &q, Vector3::repeat(0.2), "flat");
    }

    #[test]
    fn buffers_are_reused() {
        let mut g = Grid::new();
        let r = Vector3::repeat(0.4);
        let big = cube(3000, 5.0, 70);
        let small = cube(100, 2.0, 71);
        check(&mut g, &big, r, "big");
        check(&mut g, &small, r, "small after big");
        check(&mut g, &big, r, "big again");
    }
}
