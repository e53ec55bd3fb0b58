//! Candidate pairs by spatial hashing: O(N) instead of all N²/2 pairs (DESIGN.md §5).
//!
//! Space is cut into cubic cells of edge `cell` (≥ the largest interaction distance in any axis).
//! Two drones closer than `cell` in every axis lie in the same or in adjacent cells. Cells are
//! hashed into a table of `2^k ≥ 2N` buckets and the drones counting-sorted by bucket; a pair is
//! reported once, for `i < j`, when `|Δp_a| < reach_a` holds in every axis. Hash collisions only
//! add candidates that the exact test rejects. All buffers are kept between calls.

use nalgebra::Vector3;

/// Below this many drones the all-pairs loop is faster than hashing.
const BRUTE_FORCE_BELOW: usize = 48;

#[derive(Debug, Default, Clone)]
pub struct Grid {
    start: Vec<u32>,
    items: Vec<u32>,
    bucket_of: Vec<u32>,
    cells: Vec<[i64; 3]>,
}

fn hash(c: [i64; 3], mask: usize) -> usize {
    let h = (c[0].wrapping_mul(73_856_093))
        ^ (c[1].wrapping_mul(19_349_663))
        ^ (c[2].wrapping_mul(83_492_791));
    (h as u64 as usize) & mask
}

impl Grid {
    pub fn new() -> Self {
        Self::default()
    }

    /// Every pair `(i, j)`, `i < j`, with `|p_i − p_j|_a < reach_a` in all three axes, appended to
    /// `out` (cleared first).
    pub fn pairs_within(
        &mut self,
        p: &[Vector3<f64>],
        reach: Vector3<f64>,
        out: &mut Vec<(u32, u32)>,
    ) {
        out.clear();
        let n = p.len();
        let inside = |i: usize, j: usize| {
            let d = p[i] - p[j];
            d.x.abs() < reach.x && d.y.abs() < reach.y && d.z.abs() < reach.z
        };
        if n < BRUTE_FORCE_BELOW {
            for i in 0..n {
                for j in i + 1..n {
                    if inside(i, j) {
                        out.push((i as u32, j as u32));
                    }
                }
            }
            return;
        }
        let cell = reach.x.max(reach.y).max(reach.z);
        let nb = (2 * n).next_power_of_two();
        let mask = nb - 1;
        self.start.clear();
        self.start.resize(nb + 1, 0);
        self.bucket_of.resize(n, 0);
        self.cells.resize(n, [0; 3]);
        for (i, q) in p.iter().enumerate() {
            let c = [
                (q.x / cell).floor() as i64,
                (q.y / cell).floor() as i64,
                (q.z / cell).floor() as i64,
            ];
            self.cells[i] = c;
            let b = hash(c, mask);
            self.bucket_of[i] = b as u32;
            self.start[b + 1] += 1;
        }
        for b in 0..nb {
            self.start[b + 1] += self.start[b];
        }
        self.items.resize(n, 0);
        // Fill buckets in order of drone index (stable), using `start` as a moving cursor.
        for i in 0..n {
            let b = self.bucket_of[i] as usize;
            self.items[self.start[b] as usize] = i as u32;
            self.start[b] += 1;
        }
        // Restore bucket starts.
        for b in (1..=nb).rev() {
            self.start[b] = self.start[b - 1];
        }
        self.start[0] = 0;
        let mut seen = [0usize; 27];
        for i in 0..n {
            let c = self.cells[i];
            let mut k = 0;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let b = hash([c[0] + dx, c[1] + dy, c[2] + dz], mask);
                        if seen[..k].contains(&b) {
                            continue;
                        }
                        seen[k] = b;
                        k += 1;
                        for &j in &self.items[self.start[b] as usize..self.start[b + 1] as usize] {
                            let j = j as usize;
                            if j > i && inside(i, j) {
                                out.push((i as u32, j as u32));
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::random_cube;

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
    fn grid_equals_all_pairs() {
        let mut g = Grid::new();
        let mut out = vec![];
        for (n, edge, seed) in [(10, 7.0, 1), (200, 7.0, 2), (1000, 20.0, 3), (3000, 5.0, 4)] {
            let p: Vec<_> = random_cube(n, edge, seed)
                .into_iter()
                .map(Vector3::from)
                .collect();
            let r = Vector3::new(0.4, 0.6, 0.5);
            g.pairs_within(&p, r, &mut out);
            let mut got = out.clone();
            got.sort_unstable();
            assert_eq!(got, brute(&p, r), "n = {n}");
        }
    }
}
