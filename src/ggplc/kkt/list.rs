//! The list LDLᵀ of a large component: `H` as one adjacency list of `(neighbour, value)` per
//! column, minimum degree by a lazy heap, fill added through a scatter map as it appears; the
//! factors stored per component for reuse by later calls.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use super::components::Analysis;
use super::factor_index::FactorIndex;
use super::{KktError, Row, NONE};

/// Workspace and stored factors of the list LDLᵀ.
#[derive(Clone, Debug, Default)]
pub(super) struct ListLdl {
    pub(super) adj: Vec<Vec<(u32, f64)>>,
    pub(super) diag: Vec<f64>,
    pub(super) nb: Vec<(u32, f64)>,
    pub(super) pos: Vec<u32>,
    pub(super) heap: BinaryHeap<Reverse<(u32, u32)>>,
    pub(super) elim: Vec<bool>,
    /// The factor of the last [`ListLdl::factor`]: pivot per step, `L` by step
    /// (`l_idx`/`l_val` from `l_start[s]` to `l_start[s + 1]`), `D` per step.
    pub(super) order: Vec<u32>,
    pub(super) l_start: Vec<u32>,
    pub(super) l_idx: Vec<u32>,
    pub(super) l_val: Vec<f64>,
    pub(super) piv: Vec<f64>,
    /// Stored factors, the same way: per component its first step in `s_order`/`s_piv` and its
    /// first entry in `s_start` (`NONE`: not stored); `s_start` holds per component `nc + 1`
    /// absolute offsets into `s_idx`/`s_val`.
    pub(super) stored: FactorIndex,
    pub(super) s_order: Vec<u32>,
    pub(super) s_piv: Vec<f64>,
    pub(super) s_start: Vec<u32>,
    pub(super) s_idx: Vec<u32>,
    pub(super) s_val: Vec<f64>,
}

impl ListLdl {
    /// Forgets every stored factor; room for `ncomp` components.
    pub(super) fn reset(&mut self, ncomp: usize) {
        self.stored.reset(ncomp);
        self.s_order.clear();
        self.s_piv.clear();
        self.s_start.clear();
        self.s_idx.clear();
        self.s_val.clear();
    }

    /// Whether component `comp` has a stored factor.
    pub(super) fn has(&self, comp: usize) -> bool {
        self.stored.has(comp)
    }

    /// Solves component `comp` (`nc` columns) with its stored factor, in place.
    pub(super) fn solve_stored(&self, comp: usize, nc: usize, rhs: &mut [f64]) {
        let (step, start) = self.stored.get(comp);
        let (step, start) = (step as usize, start as usize);
        ldl_solve_lists(
            &self.s_order[step..step + nc],
            &self.s_start[start..start + nc + 1],
            &self.s_idx,
            &self.s_val,
            &self.s_piv[step..step + nc],
            rhs,
        );
    }

    /// Sparse LDLᵀ of a large component in minimum-degree order (eq. 12 with λ eliminated): `H`
    /// is held as one adjacency list of `(neighbour, value)` per local column plus its diagonal;
    /// the pivot is the remaining column of least current degree (a lazy binary heap), its
    /// Schur complement update adds the fill to the lists. On the sparse, near-tree graphs of a
    /// swarm the fill is small, so the cost is Σ deg³ over the pivots, far below CG's. Cholesky
    /// needs no pivoting for stability on an SPD matrix, whatever the order. Leaves the factor
    /// in `order`, `l_start`/`l_idx`/`l_val` (L by elimination step) and `piv` for
    /// [`ldl_solve_lists`]; returns the number of off-diagonal entries of `L`.
    pub(super) fn factor<const C: usize>(
        &mut self,
        an: &Analysis,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
    ) -> Result<usize, KktError> {
        let c0 = an.col_start[comp] as usize;
        let c1 = an.col_start[comp + 1] as usize;
        let nc = c1 - c0;
        if self.adj.len() < nc {
            self.adj.resize_with(nc, Vec::new);
        }
        let adj = &mut self.adj[..nc];
        adj.iter_mut().for_each(Vec::clear);
        let diag = &mut self.diag;
        diag.clear();
        diag.extend(an.cols[c0..c1].iter().map(|&c| m_diag[c as usize]));
        let r0 = an.row_start[comp] as usize;
        let r1 = an.row_start[comp + 1] as usize;
        for &k in &an.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let len = r.len as usize;
            let inv = 1.0 / r.alpha;
            for p in 0..len {
                let li = an.local[r.col[p] as usize];
                let wp = r.val[p] * inv;
                diag[li as usize] += wp * r.val[p];
                for q in 0..len {
                    let lj = an.local[r.col[q] as usize];
                    if lj != li {
                        add_entry(&mut adj[li as usize], lj, wp * r.val[q]);
                    }
                }
            }
        }
        let heap = &mut self.heap;
        heap.clear();
        for (i, a) in adj.iter().enumerate() {
            heap.push(Reverse((a.len() as u32, i as u32)));
        }
        let elim = &mut self.elim;
        elim.clear();
        elim.resize(nc, false);
        let (order, l_start, l_idx, l_val, piv) = (
            &mut self.order,
            &mut self.l_start,
            &mut self.l_idx,
            &mut self.l_val,
            &mut self.piv,
        );
        order.clear();
        l_start.clear();
        l_start.push(0);
        l_idx.clear();
        l_val.clear();
        piv.clear();
        let nb = &mut self.nb;
        let pos = &mut self.pos;
        while let Some(Reverse((deg, k))) = heap.pop() {
            let ku = k as usize;
            if elim[ku] || deg as usize != adj[ku].len() {
                continue; // stale heap entry
            }
            elim[ku] = true;
            let d = diag[ku];
            if d.is_nan() || d <= 0.0 {
                return Err(KktError::NotPositiveDefinite {
                    component: comp,
                    pivot: d,
                });
            }
            let inv_d = 1.0 / d;
            nb.clear();
            nb.append(&mut adj[ku]);
            for &(i, _) in nb.iter() {
                let ai = &mut adj[i as usize];
                if let Some(p) = ai.iter().position(|&(j, _)| j == k) {
                    ai.swap_remove(p);
                }
            }
            // Schur complement H_ij −= H_ik H_jk / d on the remaining neighbours, one list at a
            // time through a scatter map of its positions (O(1) lookup instead of a search),
            // each value formed as −(H_ak / d) H_bk with a the earlier neighbour (symmetric).
            if pos.len() < nc {
                pos.resize(nc, NONE);
            }
            for (b, &(i, hik)) in nb.iter().enumerate() {
                let ai = &mut adj[i as usize];
                for (e, &(j, _)) in ai.iter().enumerate() {
                    pos[j as usize] = e as u32;
                }
                for (a, &(j, hjk)) in nb.iter().enumerate() {
                    if a == b {
                        continue;
                    }
                    let v = if a < b {
                        -(hjk * inv_d) * hik
                    } else {
                        -(hik * inv_d) * hjk
                    };
                    match pos[j as usize] {
                        NONE => ai.push((j, v)),
                        e => ai[e as usize].1 += v,
                    }
                }
                for &(j, _) in ai.iter() {
                    pos[j as usize] = NONE;
                }
            }
            for &(i, hik) in nb.iter() {
                let lik = hik * inv_d;
                diag[i as usize] -= lik * hik;
                l_idx.push(i);
                l_val.push(lik);
            }
            for &(i, _) in nb.iter() {
                heap.push(Reverse((adj[i as usize].len() as u32, i)));
            }
            order.push(k);
            l_start.push(l_idx.len() as u32);
            piv.push(d);
        }
        Ok(l_idx.len())
    }

    /// Stores the factor [`factor`](Self::factor) left in `order`/`l_start`/
    /// `l_idx`/`l_val`/`piv` as component `comp`'s stored entry, solved from there
    /// now and, while the structure stays the same, in later calls
    /// ([`KktSettings::reuse_factors`](super::KktSettings::reuse_factors); Table I set-up at N = 160: two thirds of the ticks).
    pub(super) fn pack(&mut self, comp: usize) {
        self.stored
            .set(comp, self.s_order.len(), self.s_start.len());
        self.s_order.extend_from_slice(&self.order);
        self.s_piv.extend_from_slice(&self.piv);
        let base = self.s_idx.len() as u32;
        self.s_start.extend(self.l_start.iter().map(|&e| e + base));
        self.s_idx.extend_from_slice(&self.l_idx);
        self.s_val.extend_from_slice(&self.l_val);
    }
}

/// `list[j] += v`, appending `(j, v)` when `j` is new (the lists are short: node degrees).
#[inline]
fn add_entry(list: &mut Vec<(u32, f64)>, j: u32, v: f64) {
    if let Some(e) = list.iter_mut().find(|e| e.0 == j) {
        e.1 += v;
    } else {
        list.push((j, v));
    }
}

/// `H x = rhs` in place from the list LDLᵀ of [`ListLdl::factor`].
fn ldl_solve_lists(
    order: &[u32],
    l_start: &[u32],
    l_idx: &[u32],
    l_val: &[f64],
    piv: &[f64],
    rhs: &mut [f64],
) {
    for (s, &k) in order.iter().enumerate() {
        let k = k as usize;
        let yk = rhs[k];
        let (e0, e1) = (l_start[s] as usize, l_start[s + 1] as usize);
        for (&i, &l) in l_idx[e0..e1].iter().zip(&l_val[e0..e1]) {
            rhs[i as usize] -= l * yk;
        }
        rhs[k] = yk / piv[s];
    }
    for (s, &k) in order.iter().enumerate().rev() {
        let k = k as usize;
        let (e0, e1) = (l_start[s] as usize, l_start[s + 1] as usize);
        let mut xk = rhs[k];
        for (&i, &l) in l_idx[e0..e1].iter().zip(&l_val[e0..e1]) {
            xk -= l * rhs[i as usize];
        }
        rhs[k] = xk;
    }
}

#[cfg(test)]
mod tests {

    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn sparse_direct_path_equals_dense() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut solver = KktSolver::with_settings(
            KktSettings::default()
                .with_dense_max(1)
                .with_direct_max(256),
        );
        for case in 0..15 {
            // Up to ~250 columns with rows of up to 6 entries: heavy fill for the lists.
            let sizes = [rng.gen_range(2..30), rng.gen_range(65..250), 1];
            let extra = rng.gen_range(0.0..3.0);
            let s = block_system(&mut rng, &sizes, 2, extra);
            let st = assert_equal(&s, &mut solver, &format!("case {case}"));
            assert_eq!((st.sparse_components, st.cg_components), (2, 0));
            assert!(st.sparse_factor_nnz >= sizes[0] + sizes[1] - 2, "{st:?}");
        }
    }
}
