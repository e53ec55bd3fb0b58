//! Orderings: the minimum-degree pivot choice of the bitmask factorizations ([`MinDegree`])
//! and the breadth-first numbering of large CG components ([`breadth_first`]).

use super::NONE;

/// Pattern of one column in the small-component LDLᵀ: one bit per local column.
pub(super) type Mask = u128;
/// Largest component the bitmask LDLᵀ takes.
pub(super) const MASK_BITS: usize = Mask::BITS as usize;

/// Minimum-degree pivot choice over at most [`MASK_BITS`] nodes whose adjacency is one [`Mask`]
/// per node: the remaining nodes sit in one bucket mask per current degree, so a pivot is a
/// `trailing_zeros` and a degree change two mask operations (a scan over the remaining nodes
/// per pivot was 14 % of a paper-mode control step at N = 80). The choice is the rule the
/// factorizations always used: the smallest node of degree ≤ 1 if there is one, else the
/// smallest node of least degree.
#[derive(Clone, Debug, Default)]
pub(super) struct MinDegree {
    /// `bucket[d]`: the remaining nodes of current degree `d`.
    bucket: Vec<Mask>,
    pub(super) deg: Vec<u8>,
    /// Nodes not yet eliminated.
    pub(super) remaining: Mask,
}

impl MinDegree {
    /// Start over on nodes `0..adj.len()` with degrees `|adj[i]|` (`adj[i]` excludes `i`).
    pub(super) fn start(&mut self, adj: &[Mask]) {
        let n = adj.len();
        debug_assert!(n <= MASK_BITS);
        self.bucket.clear();
        self.bucket.resize(MASK_BITS, 0);
        self.deg.clear();
        for (i, a) in adj.iter().enumerate() {
            let d = a.count_ones() as u8;
            self.deg.push(d);
            self.bucket[d as usize] |= (1 as Mask) << i;
        }
        self.remaining = if n == MASK_BITS {
            Mask::MAX
        } else {
            ((1 as Mask) << n) - 1
        };
    }

    /// Take the next pivot off the remaining nodes (at least one must remain).
    #[inline]
    pub(super) fn pop(&mut self) -> usize {
        debug_assert!(self.remaining != 0);
        let low = self.bucket[0] | self.bucket[1];
        let k = if low != 0 {
            low.trailing_zeros() as usize
        } else {
            // A remaining node has degree < MASK_BITS, so some bucket is nonempty.
            let d = self.bucket[2..]
                .iter()
                .position(|&b| b != 0)
                .map_or(0, |p| p + 2);
            self.bucket[d].trailing_zeros() as usize
        };
        let bit = (1 as Mask) << k;
        self.bucket[self.deg[k] as usize] &= !bit;
        self.remaining &= !bit;
        k
    }

    /// Remaining node `i`, a neighbour of the pivot just taken, gained the fill edges `new`
    /// (remaining nodes it was not adjacent to): its degree loses the pivot and gains `new`,
    /// counted bit by bit (fill is sparse; `count_ones` on a `u128` is a software popcount on
    /// the x86-64 baseline).
    #[inline]
    pub(super) fn add_fill(&mut self, i: usize, mut new: Mask) {
        let mut d = self.deg[i] as u32 - 1;
        while new != 0 {
            new &= new - 1;
            d += 1;
        }
        self.set_degree(i, d);
    }

    /// Remaining node `i` now has degree `d`.
    #[inline]
    pub(super) fn set_degree(&mut self, i: usize, d: u32) {
        let bit = (1 as Mask) << i;
        self.bucket[self.deg[i] as usize] &= !bit;
        self.bucket[d as usize] |= bit;
        self.deg[i] = d as u8;
    }
}

/// Breadth-first numbering of the nodes `0..nc` of a graph given as adjacency lists (node
/// `u`'s neighbours are `nb[start[u]..start[u + 1]]`): each node not yet reached, in
/// increasing label, roots the next tree. Writes `order` (new label → old) and `label`
/// (old → new). It depends only on the graph, so a reused structure gets the same numbering.
pub(super) fn breadth_first(
    start: &[u32],
    nb: &[u32],
    nc: usize,
    order: &mut Vec<u32>,
    label: &mut Vec<u32>,
) {
    order.clear();
    label.clear();
    label.resize(nc, NONE);
    for root in 0..nc {
        if label[root] != NONE {
            continue;
        }
        label[root] = order.len() as u32;
        order.push(root as u32);
        let mut head = order.len() - 1;
        while head < order.len() {
            let u = order[head] as usize;
            head += 1;
            let (s, e) = (start[u] as usize, start[u + 1] as usize);
            for &v in &nb[s..e] {
                if label[v as usize] == NONE {
                    label[v as usize] = order.len() as u32;
                    order.push(v);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The bucketed [`MinDegree`] picks exactly the pivots of the plain rule (scan the remaining
    /// nodes in order, take the first of degree ≤ 1, else the first of least degree), fill
    /// included, on random graphs up to 128 nodes.
    #[test]
    fn min_degree_buckets_equal_the_plain_scan() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for trial in 0..200 {
            let n = 1 + (trial * 7) % MASK_BITS;
            let p = rng.gen_range(0.0..0.3);
            let mut adj: Vec<Mask> = vec![0; n];
            for i in 0..n {
                for j in 0..i {
                    if rng.gen_bool(p) {
                        adj[i] |= 1 << j;
                        adj[j] |= 1 << i;
                    }
                }
            }
            // Plain scan.
            let mut a = adj.clone();
            let mut remaining: Mask = if n == MASK_BITS {
                Mask::MAX
            } else {
                (1 << n) - 1
            };
            let mut plain = Vec::new();
            for _ in 0..n {
                let (mut best, mut best_deg) = (usize::MAX, u32::MAX);
                for i in (0..n).filter(|&i| remaining >> i & 1 == 1) {
                    let d = (a[i] & remaining).count_ones();
                    if d < best_deg {
                        (best, best_deg) = (i, d);
                        if d <= 1 {
                            break;
                        }
                    }
                }
                remaining &= !(1 << best);
                let nb = a[best] & remaining;
                for i in (0..n).filter(|&i| nb >> i & 1 == 1) {
                    a[i] |= nb & !(1 << i);
                }
                plain.push(best);
            }
            // Buckets.
            let mut a = adj.clone();
            let mut md = MinDegree::default();
            md.start(&a);
            let mut bucketed = Vec::new();
            for _ in 0..n {
                let k = md.pop();
                let nb = a[k] & md.remaining;
                for i in (0..n).filter(|&i| nb >> i & 1 == 1) {
                    a[i] |= nb & !(1 << i);
                    md.set_degree(i, (a[i] & md.remaining).count_ones());
                }
                bucketed.push(k);
            }
            assert_eq!(plain, bucketed, "trial {trial}, n = {n}");
        }
    }
}
