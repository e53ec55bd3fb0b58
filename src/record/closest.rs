//! The closest pair of a swarm, exact at any size, from the law's neighbour grid.
//!
//! [`ClosestPair::find`] asks [`Grid::pairs_within`] for the pairs inside a cube of half-edge `h`
//! and keeps the nearest. Any pair closer than `h` lies inside that cube in every axis, so once
//! the nearest candidate is closer than `h` it is the closest pair of the swarm; otherwise `h`
//! doubles and the search repeats. `h` starts from the last answer (the closest distance moves
//! little between ticks), so a tick costs one grid pass over a few pairs per drone.
//!
//! Ties are broken as the all-pairs loop `for i { for j > i }` with a strict `<` breaks them (the
//! first pair in `(i, j)` order), so the result is that loop's, bit for bit.

use nalgebra::Vector3;

use crate::swarm::neighbors::Grid;

/// A closest pair: drone indices `i < j`, distance and `|Δx|, |Δy|, |Δz|`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    pub i: usize,
    pub j: usize,
    pub distance: f64,
    pub dxyz: [f64; 3],
}

/// The search's memory between ticks: the grid's buffers and the last distance.
#[derive(Debug, Clone, Default)]
pub struct ClosestPair {
    grid: Grid,
    pairs: Vec<(u32, u32)>,
    last: f64,
}

/// The pair `(i, j)` as the all-pairs loop measures it.
fn pair(p: &[Vector3<f64>], i: usize, j: usize) -> Pair {
    let d = p[i] - p[j];
    Pair {
        i,
        j,
        distance: d.norm(),
        dxyz: [d.x.abs(), d.y.abs(), d.z.abs()],
    }
}

/// Whether `a` comes before `b`: nearer, or as near and first in `(i, j)` order.
fn before(a: &Pair, b: &Pair) -> bool {
    a.distance < b.distance || (a.distance == b.distance && (a.i, a.j) < (b.i, b.j))
}

impl ClosestPair {
    pub fn new() -> Self {
        Self::default()
    }

    /// The closest pair of `p`; `None` below two drones or for non-finite positions.
    pub fn find(&mut self, p: &[Vector3<f64>]) -> Option<Pair> {
        if p.len() < 2 || p.iter().any(|q| !q.iter().all(|x| x.is_finite())) {
            return None;
        }
        let (mut lo, mut hi) = (p[0], p[0]);
        for q in p {
            lo = lo.inf(q);
            hi = hi.sup(q);
        }
        let diagonal = (hi - lo).norm();
        // Every pair is within `diagonal`: a cube of that half-edge holds them all.
        let all = diagonal * 1.001 + f64::MIN_POSITIVE;
        let mut h = if self.last > 0.0 && self.last.is_finite() {
            (self.last * 1.25).min(all)
        } else {
            (diagonal / (p.len() as f64).cbrt()).max(f64::MIN_POSITIVE)
        };
        loop {
            self.grid
                .pairs_within(p, Vector3::repeat(h), &mut self.pairs);
            let mut best: Option<Pair> = None;
            for &(a, b) in &self.pairs {
                let c = pair(p, a as usize, b as usize);
                if best.as_ref().is_none_or(|b| before(&c, b)) {
                    best = Some(c);
                }
            }
            match best {
                Some(b) if b.distance < h || h >= all => {
                    self.last = b.distance;
                    return Some(b);
                }
                // All drones at one point: no pair passes `|Δ| < h` for h = 0.
                None if h >= all => return Some(pair(p, 0, 1)),
                _ => h = (2.0 * h).min(all),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The reference: every pair, first strict minimum in `(i, j)` order.
    fn all_pairs(p: &[Vector3<f64>]) -> Option<Pair> {
        let mut best: Option<Pair> = None;
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let c = pair(p, i, j);
                if best.as_ref().is_none_or(|b| c.distance < b.distance) {
                    best = Some(c);
                }
            }
        }
        best
    }

    fn cloud(n: usize, edge: f64, seed: u64) -> Vec<Vector3<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Vector3::new(
                    rng.gen_range(0.0..edge),
                    rng.gen_range(0.0..edge),
                    rng.gen_range(0.0..edge) * 0.1,
                )
            })
            .collect()
    }

    #[test]
    fn equals_all_pairs_up_to_400_drones_over_moving_ticks() {
        for (n, seed) in [(2, 1), (3, 2), (47, 3), (96, 4), (200, 5), (400, 6)] {
            let mut search = ClosestPair::new();
            let mut p = cloud(n, 30.0, seed);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 100);
            for tick in 0..20 {
                assert_eq!(search.find(&p), all_pairs(&p), "n = {n}, tick {tick}");
                // Spread out, then contract: the remembered reach is both too small and too big.
                let scale = if tick < 10 { 1.3 } else { 0.6 };
                for q in &mut p {
                    *q = *q * scale + Vector3::new(rng.gen_range(-0.1..0.1), 0.0, 0.0);
                }
            }
        }
    }

    #[test]
    fn ties_go_to_the_first_pair_and_degenerate_swarms_are_handled() {
        // A 3 m grid: many pairs at exactly 3 m.
        let grid: Vec<Vector3<f64>> = (0..150)
            .map(|k| Vector3::new(3.0 * (k % 12) as f64, 3.0 * (k / 12) as f64, 10.0))
            .collect();
        let got = ClosestPair::new().find(&grid).unwrap();
        assert_eq!(Some(got), all_pairs(&grid));
        assert_eq!((got.i, got.j, got.distance), (0, 1, 3.0));
        let same = vec![Vector3::new(1.0, 2.0, 3.0); 120];
        assert_eq!(ClosestPair::new().find(&same).unwrap().distance, 0.0);
        assert_eq!(ClosestPair::new().find(&grid[..1]), None);
        let mut bad = grid.clone();
        bad[7].x = f64::NAN;
        assert_eq!(ClosestPair::new().find(&bad), None);
    }
}
