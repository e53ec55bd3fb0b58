//! The bitmask LDLᵀ of a small component (at most 128 columns): the pattern as one `u128` per
//! column, minimum-degree pivots chosen on the fly, values in a dense buffer of which only the
//! pattern is touched; the factors packed per component for the interleaved solve of twins and
//! for reuse by later calls.

use super::components::Analysis;
use super::factor_index::FactorIndex;
use super::ordering::{Mask, MinDegree, MASK_BITS};
use super::{KktError, Row};

/// Workspace and packed factors of the bitmask LDLᵀ.
#[derive(Clone, Debug, Default)]
pub(super) struct SmallLdl {
    /// `nc × nc` values, all zeros between factorizations ([`SmallLdl::pack`] clears what was
    /// touched).
    pub(super) dense: Vec<f64>,
    /// Per local column its neighbours (fill included as it appears).
    pub(super) adj: Vec<Mask>,
    /// The factor of the last [`SmallLdl::factor`]: pivot per step, `L`'s pattern per step,
    /// `D` per step.
    pub(super) order: Vec<u8>,
    pub(super) lmask: Vec<Mask>,
    pub(super) piv: Vec<f64>,
    pub(super) mindeg: MinDegree,
    /// Packed factors: per component its first step and first entry in the step arrays
    /// (`NONE`: not packed); per step the pivot's local column, `D`, and the end of its `L`
    /// entries (local row, value) in `entry_idx`/`entry_val`.
    pub(super) packed: FactorIndex,
    pub(super) step_k: Vec<u8>,
    pub(super) step_piv: Vec<f64>,
    pub(super) step_end: Vec<u32>,
    pub(super) entry_idx: Vec<u8>,
    pub(super) entry_val: Vec<f64>,
}

impl SmallLdl {
    /// Forgets every packed factor; room for `ncomp` components.
    pub(super) fn reset(&mut self, ncomp: usize) {
        self.packed.reset(ncomp);
        self.step_k.clear();
        self.step_piv.clear();
        self.step_end.clear();
        self.entry_idx.clear();
        self.entry_val.clear();
    }

    /// Whether component `comp` has a packed factor.
    pub(super) fn has(&self, comp: usize) -> bool {
        self.packed.has(comp)
    }

    /// Solves small component `comp` (`nc` columns) with its packed factor for the
    /// `rhs.len() / nc` (1 to 4) right-hand sides interleaved in `rhs`.
    pub(super) fn solve_stored(&self, comp: usize, nc: usize, rhs: &mut [f64]) {
        let k = rhs.len() / nc;
        debug_assert!((1..=4).contains(&k) && k * nc == rhs.len());
        let (step, entry) = self.packed.get(comp);
        let steps = step as usize..step as usize + nc;
        let solve = match k {
            1 => ldl_solve_packed::<1>,
            2 => ldl_solve_packed::<2>,
            3 => ldl_solve_packed::<3>,
            _ => ldl_solve_packed::<4>,
        };
        solve(
            &self.step_k[steps.clone()],
            &self.step_piv[steps.clone()],
            &self.step_end[steps],
            entry as usize,
            &self.entry_idx,
            &self.entry_val,
            rhs,
        );
    }

    /// Sparse LDLᵀ of one small component's `H = M + Aᵀ D⁻¹ A` (at most 128 columns): the
    /// pattern is held as one `u128` bitmask per column, the pivot order is minimum degree (chosen
    /// on the fly, fill included), values sit in a dense `nc × nc` buffer of which only the
    /// pattern is touched. On the tree-like graphs of a swarm the cost is Σ deg², not nc³.
    /// Leaves the factor in `dense`, `order`, `lmask`, `piv` for [`SmallLdl::pack`].
    pub(super) fn factor<const C: usize>(
        &mut self,
        an: &Analysis,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
    ) -> Result<(), KktError> {
        let c0 = an.col_start[comp] as usize;
        let c1 = an.col_start[comp + 1] as usize;
        let nc = c1 - c0;
        debug_assert!(nc <= MASK_BITS);
        // `dense` is all zeros between calls (`pack_small` clears what was touched): only the
        // pattern is written, not nc² entries (44 KB at nc = 74).
        let h = &mut self.dense;
        if h.len() < nc * nc {
            h.resize(nc * nc, 0.0);
        }
        debug_assert!(
            h[..nc * nc].iter().all(|&x| x == 0.0),
            "dense buffer left dirty"
        );
        let adj = &mut self.adj;
        adj.clear();
        adj.resize(nc, 0);
        for (i, &c) in an.cols[c0..c1].iter().enumerate() {
            h[i * nc + i] = m_diag[c as usize];
        }
        let r0 = an.row_start[comp] as usize;
        let r1 = an.row_start[comp + 1] as usize;
        for &k in &an.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let len = r.len as usize;
            let inv = 1.0 / r.alpha;
            let mut mask: Mask = 0;
            for p in 0..len {
                let li = an.local[r.col[p] as usize] as usize;
                mask |= (1 as Mask) << li;
                let wp = r.val[p] * inv;
                for q in 0..len {
                    let lj = an.local[r.col[q] as usize] as usize;
                    h[li * nc + lj] += wp * r.val[q];
                }
            }
            for p in 0..len {
                let li = an.local[r.col[p] as usize] as usize;
                adj[li] |= mask & !((1 as Mask) << li);
            }
        }
        // Right-looking LDLᵀ in minimum-degree order. L's column k is stored in H[i][k] (i in
        // the neighbour mask of step s), D in `piv`.
        let order = &mut self.order;
        order.clear();
        let lmask = &mut self.lmask;
        lmask.clear();
        let piv = &mut self.piv;
        piv.clear();
        let md = &mut self.mindeg;
        md.start(adj);
        for _ in 0..nc {
            let k = md.pop();
            let remaining = md.remaining;
            let nb = adj[k] & remaining;
            let d = h[k * nc + k];
            if d.is_nan() || d <= 0.0 {
                h[..nc * nc].fill(0.0);
                return Err(KktError::NotPositiveDefinite {
                    component: comp,
                    pivot: d,
                });
            }
            let inv_d = 1.0 / d;
            // Schur complement update on the neighbours, then L = H[., k] / d.
            let mut it = nb;
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                let hik = h[i * nc + k];
                let lik = hik * inv_d;
                let mut jt = nb;
                while jt != 0 {
                    let j = jt.trailing_zeros() as usize;
                    jt &= jt - 1;
                    h[i * nc + j] -= lik * h[j * nc + k];
                }
                let new = nb & !adj[i] & !((1 as Mask) << i);
                adj[i] |= new;
                md.add_fill(i, new);
                debug_assert_eq!(md.deg[i] as u32, (adj[i] & remaining).count_ones());
            }
            let mut it = nb;
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                h[i * nc + k] *= inv_d;
            }
            order.push(k as u8);
            lmask.push(nb);
            piv.push(d);
        }
        Ok(())
    }

    /// Packs the factor [`factor`](Self::factor) left in `dense`/`order`/`lmask`/
    /// `piv` as component `comp`'s entry of the packed arrays: per step the pivot, `D` and
    /// the `L` entries in increasing local row, for [`ldl_solve_packed`] now and, while the
    /// structure stays the same, for later calls ([`KktSettings::reuse_factors`](super::KktSettings::reuse_factors)).
    pub(super) fn pack(&mut self, comp: usize, nc: usize) {
        self.packed
            .set(comp, self.step_k.len(), self.entry_idx.len());
        for s in 0..nc {
            let k = self.order[s] as usize;
            self.step_k.push(k as u8);
            self.step_piv.push(self.piv[s]);
            let mut it = self.lmask[s];
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                self.entry_idx.push(i as u8);
                self.entry_val.push(self.dense[i * nc + k]);
            }
            self.step_end.push(self.entry_idx.len() as u32);
        }
        // Back to zeros: every entry the factorization wrote lies in the final (filled)
        // pattern `adj` or on the diagonal.
        for (i, &a) in self.adj[..nc].iter().enumerate() {
            let row = &mut self.dense[i * nc..(i + 1) * nc];
            row[i] = 0.0;
            let mut it = a;
            while it != 0 {
                row[it.trailing_zeros() as usize] = 0.0;
                it &= it - 1;
            }
        }
    }
}

/// `H x = rhs` in place from the bitmask LDLᵀ of [`SmallLdl::factor`], packed by
/// [`SmallLdl::pack`], for `K` right-hand sides interleaved (`rhs[i * K + g]`: twins share
/// the factor, and one pass over it serves them all): `L y = rhs; y /= D; Lᵀ x = y` in elimination
/// order. Step `s` pivots on local column `k[s]` with `D = piv[s]`; its `L` entries (column
/// `k[s]`) are `(idx[q], val[q])` for `q` from the previous step's `end` (`first` for step 0) to
/// `end[s]`. Each right-hand side sees the same arithmetic in the same order whatever `K`.
fn ldl_solve_packed<const K: usize>(
    k: &[u8],
    piv: &[f64],
    end: &[u32],
    first: usize,
    idx: &[u8],
    val: &[f64],
    rhs: &mut [f64],
) {
    let mut q0 = first;
    for s in 0..k.len() {
        let kk = k[s] as usize * K;
        let mut y = [0.0; K];
        y.copy_from_slice(&rhs[kk..kk + K]);
        let q1 = end[s] as usize;
        for (&i, &l) in idx[q0..q1].iter().zip(&val[q0..q1]) {
            let r = &mut rhs[i as usize * K..i as usize * K + K];
            for g in 0..K {
                r[g] -= l * y[g];
            }
        }
        for g in 0..K {
            rhs[kk + g] = y[g] / piv[s];
        }
        q0 = q1;
    }
    for s in (0..k.len()).rev() {
        let kk = k[s] as usize * K;
        let q0 = if s == 0 { first } else { end[s - 1] as usize };
        let mut x = [0.0; K];
        x.copy_from_slice(&rhs[kk..kk + K]);
        let q1 = end[s] as usize;
        for (&i, &l) in idx[q0..q1].iter().zip(&val[q0..q1]) {
            let r = &rhs[i as usize * K..i as usize * K + K];
            for g in 0..K {
                x[g] -= l * r[g];
            }
        }
        rhs[kk..kk + K].copy_from_slice(&x);
    }
}

#[cfg(test)]
mod tests {
    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The interleaved solve of K right-hand sides is, bit for bit, K solves of one.
    #[test]
    fn packed_solve_on_several_right_hand_sides_is_each_single_solve() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let s = swarm3(&mut rng, 60, 5.0, [1.0; 3], [1.0; 3]);
        let mut solver = KktSolver::new();
        fast(&mut solver, &s);
        // The largest packed component's factor.
        let comp = (0..solver.small.packed.len())
            .filter(|&c| solver.small.has(c))
            .max_by_key(|&c| solver.an.col_start[c + 1] - solver.an.col_start[c])
            .unwrap();
        let nc = (solver.an.col_start[comp + 1] - solver.an.col_start[comp]) as usize;
        assert!(nc > 10, "{nc}");
        let rhs: Vec<Vec<f64>> = (0..4)
            .map(|_| (0..nc).map(|_| rng.gen_range(-9.0..9.0)).collect())
            .collect();
        let single: Vec<Vec<f64>> = rhs
            .iter()
            .map(|b| {
                let mut b = b.clone();
                solver.small.solve_stored(comp, nc, &mut b);
                b
            })
            .collect();
        let multi = |k: usize| {
            let mut b: Vec<f64> = (0..nc * k).map(|q| rhs[q % k][q / k]).collect();
            solver.small.solve_stored(comp, nc, &mut b);
            b
        };
        for k in 2..=4 {
            let b = multi(k);
            for g in 0..k {
                let got: Vec<f64> = (0..nc).map(|i| b[i * k + g]).collect();
                assert_eq!(got, single[g], "K = {k}, right-hand side {g}");
            }
        }
    }
}
