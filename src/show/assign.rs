//! Assigning n drones to n slots: at random (seeded) or at least total cost (Hungarian method).

use rand::seq::SliceRandom;
use rand::SeedableRng;

/// A uniformly random permutation of `0..n` from a seeded ChaCha8 stream: `slot[i]` is drone i's
/// slot, and the same seed gives the same permutation on every machine.
pub fn random(n: usize, seed: u64) -> Vec<usize> {
    let mut slot: Vec<usize> = (0..n).collect();
    slot.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
    slot
}

/// The permutation `slot` minimizing `Σ cost(i, slot[i])`, by the Hungarian method in its
/// shortest-augmenting-path form with row and column potentials: drones are added one at a time,
/// each by a Dijkstra search over reduced costs `cost(i, j) − u[i] − v[j]` (never negative).
/// O(n³) in the worst case, O(n²) when each drone's cheapest slot is free (a grid rising in
/// place). `None` if a cost is not finite.
///
/// Costs are evaluated on demand, so memory is O(n) whatever n.
pub fn hungarian(n: usize, cost: impl Fn(usize, usize) -> f64) -> Option<Vec<usize>> {
    // Index 0 is a virtual column that roots each search; drones and slots are 1-based here.
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; n + 1];
    // owner[j]: the drone holding slot j (0 = free); via[j]: the previous slot on the path to j.
    let mut owner = vec![0usize; n + 1];
    let mut via = vec![0usize; n + 1];
    let mut min_to = vec![f64::INFINITY; n + 1];
    let mut done = vec![false; n + 1];
    for i in 1..=n {
        owner[0] = i;
        let mut j0 = 0;
        min_to.fill(f64::INFINITY);
        done.fill(false);
        loop {
            done[j0] = true;
            let i0 = owner[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=n {
                if done[j] {
                    continue;
                }
                let reduced = cost(i0 - 1, j - 1) - u[i0] - v[j];
                if reduced < min_to[j] {
                    min_to[j] = reduced;
                    via[j] = j0;
                }
                if min_to[j] < delta {
                    delta = min_to[j];
                    j1 = j;
                }
            }
            if j1 == 0 || !delta.is_finite() {
                return None;
            }
            for j in 0..=n {
                if done[j] {
                    u[owner[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_to[j] -= delta;
                }
            }
            j0 = j1;
            if owner[j0] == 0 {
                break;
            }
        }
        // Flip the augmenting path back to the root.
        while j0 != 0 {
            let j1 = via[j0];
            owner[j0] = owner[j1];
            j0 = j1;
        }
    }
    let mut slot = vec![0; n];
    for j in 1..=n {
        slot[owner[j] - 1] = j - 1;
    }
    Some(slot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn total(slot: &[usize], cost: &[Vec<f64>]) -> f64 {
        slot.iter().enumerate().map(|(i, &j)| cost[i][j]).sum()
    }

    /// The least total over all n! permutations (Heap's algorithm).
    fn brute_force(cost: &[Vec<f64>]) -> f64 {
        let n = cost.len();
        let mut p: Vec<usize> = (0..n).collect();
        let mut c = vec![0; n];
        let mut best = total(&p, cost);
        let mut k = 0;
        while k < n {
            if c[k] < k {
                p.swap(if k % 2 == 0 { 0 } else { c[k] }, k);
                best = best.min(total(&p, cost));
                c[k] += 1;
                k = 0;
            } else {
                c[k] = 0;
                k += 1;
            }
        }
        best
    }

    fn is_permutation(slot: &[usize]) -> bool {
        let mut seen = vec![false; slot.len()];
        slot.iter()
            .all(|&j| j < seen.len() && !std::mem::replace(&mut seen[j], true))
    }

    #[test]
    fn hungarian_equals_brute_force_on_small_instances() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for trial in 0..200 {
            let n = 1 + trial % 7;
            // Squared distances between random points (the generator's costs), and every
            // fifth instance small integers, full of ties.
            let cost: Vec<Vec<f64>> = if trial % 5 == 4 {
                (0..n)
                    .map(|_| (0..n).map(|_| rng.gen_range(0..4) as f64).collect())
                    .collect()
            } else {
                let pts = |rng: &mut rand_chacha::ChaCha8Rng| -> Vec<[f64; 3]> {
                    (0..n)
                        .map(|_| [rng.gen(), rng.gen(), rng.gen::<f64>() * 0.1])
                        .collect()
                };
                let (a, b) = (pts(&mut rng), pts(&mut rng));
                a.iter()
                    .map(|p| {
                        b.iter()
                            .map(|q| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum())
                            .collect()
                    })
                    .collect()
            };
            let slot = hungarian(n, |i, j| cost[i][j]).unwrap();
            assert!(is_permutation(&slot), "{slot:?}");
            let (got, want) = (total(&slot, &cost), brute_force(&cost));
            assert!(
                (got - want).abs() <= 1e-12 * (1.0 + want),
                "n {n}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn hungarian_refuses_non_finite_costs_and_handles_empty() {
        assert_eq!(hungarian(0, |_, _| 0.0), Some(vec![]));
        assert_eq!(hungarian(3, |_, _| f64::NAN), None);
    }

    #[test]
    fn random_assignment_is_a_seeded_permutation() {
        let a = random(100, 0);
        assert!(is_permutation(&a));
        assert_eq!(a, random(100, 0));
        assert_ne!(a, random(100, 1));
    }
}
