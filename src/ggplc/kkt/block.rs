//! The block LDLᵀ (block Cholesky) over drone nodes of a component made of complete drone
//! triples, up to 128 nodes: the node pattern as one `u128` mask per node, dense 3×3 blocks.
//! The symbolic analysis (adjacency, minimum-degree order with fill) runs on the masks alone,
//! before any value is formed; the numeric factorization then touches only the pattern.

use super::blocks::{chol3, chol3_backward, chol3_forward, chol3_right_solve, sub_w_z, sub_wt_x};
use super::blocks::{Block, Chol3};
use super::components::Analysis;
use super::ordering::{Mask, MinDegree, MASK_BITS};
use super::{KktError, Row, MAX_ROW_NNZ};

/// Workspace and factor of the block LDLᵀ (one component at a time).
#[derive(Clone, Debug, Default)]
pub(super) struct BlockLdl {
    /// Node adjacency (fill included).
    pub(super) adj: Vec<Mask>,
    /// Node of each elimination step, its later neighbours (by step), and each node's step.
    pub(super) order: Vec<u8>,
    pub(super) lmask: Vec<Mask>,
    pub(super) rank: Vec<u8>,
    pub(super) mindeg: MinDegree,
    /// `nn × nn` blocks: slot `(i, j)`, `i ≥ j` by step, holds `H_ij`, then `W_ij`.
    pub(super) blk: Vec<Block>,
    /// Cholesky factor of each step's pivot block.
    pub(super) chol: Vec<Chol3>,
    /// One step's `W` blocks, transposed and padded, and their steps.
    pub(super) panel: Vec<[[f64; 4]; 3]>,
    pub(super) pnode: Vec<usize>,
}

impl BlockLdl {
    /// Block LDLᵀ (block Cholesky) of a triple component's `H = M + Aᵀ D⁻¹ A` over drone
    /// nodes (at most 128 nodes = 384 columns; safe mode, where separation rows couple the
    /// x, y, z of two drones): the node pattern is one `u128` mask per node, the pivot order
    /// minimum degree over nodes (chosen on the masks alone, before any value is formed, as
    /// [`SmallLdl::factor`](super::small::SmallLdl::factor) would on the fly), the values dense 3×3 blocks in an
    /// `nn × nn` block buffer of which only the pattern (fill included) is zeroed and touched.
    /// Eliminating node `k`: `D_k = C Cᵀ` (3×3 Cholesky), `W_ik = H_ik C⁻ᵀ`, then
    /// `H_ij −= W_ik W_jkᵀ` for the remaining neighbours `i, j` — only in the slot `(i, j)` with
    /// `i` eliminated after `j`, the one that step `j` reads. Algebraically this is the scalar
    /// Cholesky in an order that takes a node's three columns in a row, so it is as stable;
    /// the gain is 3×3 kernels and 128 nodes of mask instead of 128 columns.
    /// Leaves the factor in `blk` (`W_is` in slot `(i, s)`, by step), `chol`, `order`, `lmask` for
    /// [`BlockLdl::solve`].
    // Out of line: large, once per component, and visible in profiles.
    #[inline(never)]
    pub(super) fn factor<const C: usize>(
        &mut self,
        an: &Analysis,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
    ) -> Result<(), KktError> {
        let nn = an.col_range(comp).len() / 3;
        debug_assert!((2..=MASK_BITS).contains(&nn) && 3 * nn == an.col_range(comp).len());
        self.symbolic(an, comp, rows, nn);
        self.assemble(an, comp, m_diag, rows, nn);
        self.numeric(comp, nn)
    }

    /// The symbolic analysis: node adjacency of the component's rows, minimum-degree order
    /// with fill, and each step's later neighbours as a mask of steps.
    fn symbolic<const C: usize>(&mut self, an: &Analysis, comp: usize, rows: &[Row<C>], nn: usize) {
        let (r0, r1) = (an.row_start[comp] as usize, an.row_start[comp + 1] as usize);
        // Symbolic: node adjacency, minimum-degree order with fill.
        let adj = &mut self.adj;
        adj.clear();
        adj.resize(nn, 0);
        for &k in &an.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let mut mask: Mask = 0;
            for p in 0..r.len as usize {
                mask |= (1 as Mask) << (an.local[r.col[p] as usize] / 3);
            }
            let mut it = mask;
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                adj[i] |= mask & !((1 as Mask) << i);
            }
        }
        let (order, lmask, rank, md) = (
            &mut self.order,
            &mut self.lmask,
            &mut self.rank,
            &mut self.mindeg,
        );
        order.clear();
        lmask.clear();
        rank.clear();
        rank.resize(nn, 0);
        md.start(adj);
        for s in 0..nn {
            let k = md.pop();
            let remaining = md.remaining;
            let nb = adj[k] & remaining;
            let mut it = nb;
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                let new = nb & !adj[i] & !((1 as Mask) << i);
                adj[i] |= new;
                md.add_fill(i, new);
                debug_assert_eq!(md.deg[i] as u32, (adj[i] & remaining).count_ones());
            }
            order.push(k as u8);
            lmask.push(nb);
            rank[k] = s as u8;
        }
        // From here on nodes go by elimination step (`rank`): step s's neighbours are all
        // later steps, the factor is lower block triangular in that numbering, and slot
        // (i, j), i ≥ j, of the `nn × nn` block buffer holds H_ij (then W_ij).
        for m in lmask.iter_mut() {
            let mut r: Mask = 0;
            let mut it = *m;
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                r |= (1 as Mask) << rank[i];
            }
            *m = r;
        }
    }

    /// The values of `H` in the pattern: its blocks zeroed, then the masses and `a aᵀ/α` of
    /// every row added (lower slots).
    fn assemble<const C: usize>(
        &mut self,
        an: &Analysis,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
        nn: usize,
    ) {
        let (c0, c1) = (an.col_start[comp] as usize, an.col_start[comp + 1] as usize);
        let (r0, r1) = (an.row_start[comp] as usize, an.row_start[comp + 1] as usize);
        let (lmask, rank) = (&self.lmask, &self.rank);
        // Zero the pattern's blocks: the diagonal and (i, s) for i ∈ nb(s) (the Schur updates
        // land there too, since the fill was added above).
        let blk = &mut self.blk;
        if blk.len() < nn * nn {
            blk.resize(nn * nn, [0.0; 9]);
        }
        for (s, &nb) in lmask.iter().enumerate() {
            blk[s * nn + s] = [0.0; 9];
            let mut it = nb;
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                blk[i * nn + s] = [0.0; 9];
            }
        }
        // Numeric assembly: masses on the diagonal blocks, a aᵀ/α of every row (lower slots).
        for (t, &c) in an.cols[c0..c1].iter().enumerate() {
            let p = rank[t / 3] as usize;
            blk[p * (nn + 1)][(t % 3) * 4] += m_diag[c as usize];
        }
        for &k in &an.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let len = r.len as usize;
            let inv = 1.0 / r.alpha;
            // Step and axis of every entry, once per row.
            let (mut node, mut axis) = ([0usize; MAX_ROW_NNZ], [0usize; MAX_ROW_NNZ]);
            for e in 0..len {
                let l = an.local[r.col[e] as usize] as usize;
                node[e] = rank[l / 3] as usize;
                axis[e] = l % 3;
            }
            for p in 0..len {
                let wp = r.val[p] * inv;
                let (np, ap) = (node[p], 3 * axis[p]);
                for q in 0..len {
                    if np >= node[q] {
                        blk[np * nn + node[q]][ap + axis[q]] += wp * r.val[q];
                    }
                }
            }
        }
    }

    /// The numeric factorization, step by step, in place in `blk`.
    fn numeric(&mut self, comp: usize, nn: usize) -> Result<(), KktError> {
        let (blk, lmask) = (&mut self.blk, &self.lmask);
        // Numeric factorization, step by step. Step s's W blocks are also gathered into a
        // small contiguous panel (with their steps) so that the Schur update reads them from
        // L1 instead of from column s of the block buffer, one stride of `nn` blocks apart.
        let (chol, panel, pnode) = (&mut self.chol, &mut self.panel, &mut self.pnode);
        chol.clear();
        for (s, &nb) in lmask.iter().enumerate() {
            let c = chol3(&blk[s * nn + s]).map_err(|pivot| KktError::NotPositiveDefinite {
                component: comp,
                pivot,
            })?;
            chol.push(c);
            // W_is = H_is C⁻ᵀ (chol3_right_solve).
            panel.clear();
            pnode.clear();
            let mut it = nb;
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                let h = &mut blk[i * nn + s];
                *h = chol3_right_solve(&c, h);
                // Transposed and padded (`[c][b]`, b < 4): the update below then runs over
                // b in whole vector lanes.
                panel.push([
                    [h[0], h[3], h[6], 0.0],
                    [h[1], h[4], h[7], 0.0],
                    [h[2], h[5], h[8], 0.0],
                ]);
                pnode.push(i);
            }
            // Schur complement H_ij −= W_is W_jsᵀ for neighbours j ≤ i (lower slots; the
            // panel is in increasing step order).
            for (p, (wi, &i)) in panel.iter().zip(pnode.iter()).enumerate() {
                let row = &mut blk[i * nn..i * nn + i + 1];
                for (wj, &j) in panel[..=p].iter().zip(pnode.iter()) {
                    let t = &mut row[j];
                    // t[a][b] −= Σ_c W_i[a][c] W_j[b][c], summed in c order as before.
                    for a in 0..3 {
                        let (x0, x1, x2) = (wi[0][a], wi[1][a], wi[2][a]);
                        let mut acc = [0.0; 4];
                        for b in 0..4 {
                            acc[b] = x0 * wj[0][b] + x1 * wj[1][b] + x2 * wj[2][b];
                        }
                        for b in 0..3 {
                            t[3 * a + b] -= acc[b];
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// `H x = rhs` in place for the last factored component (`nn` nodes), by [`block_solve`].
    pub(super) fn solve(&self, nn: usize, rhs: &mut [f64]) {
        block_solve(&self.blk, nn, &self.order, &self.lmask, &self.chol, rhs);
    }
}

/// `H x = rhs` in place from the block factor of [`BlockLdl::factor`] (`H = L Lᵀ` in
/// step numbering: L's diagonal blocks `C_s`, off-diagonal `W_is` in `blk[i·nn + s]`, step s
/// is node `order[s]`, which owns `rhs[3·order[s]..][..3]`): forward
/// `z_s = C_s⁻¹ y_s, y_i −= W_is z_s` in step order, then backward
/// `x_s = C_s⁻ᵀ (z_s − Σ_i W_isᵀ x_i)` in reverse order.
fn block_solve(
    blk: &[Block],
    nn: usize,
    order: &[u8],
    lmask: &[Mask],
    chol: &[Chol3],
    rhs: &mut [f64],
) {
    let at = |s: usize| 3 * order[s] as usize;
    for s in 0..nn {
        let k = at(s);
        let z = chol3_forward(&chol[s], [rhs[k], rhs[k + 1], rhs[k + 2]]);
        rhs[k..k + 3].copy_from_slice(&z);
        let mut it = lmask[s];
        while it != 0 {
            let i = it.trailing_zeros() as usize;
            it &= it - 1;
            let p = at(i);
            sub_w_z(&mut rhs[p..p + 3], &blk[i * nn + s], &z);
        }
    }
    for s in (0..nn).rev() {
        let k = at(s);
        let mut y = [rhs[k], rhs[k + 1], rhs[k + 2]];
        let mut it = lmask[s];
        while it != 0 {
            let i = it.trailing_zeros() as usize;
            it &= it - 1;
            let p = at(i);
            sub_wt_x(&mut y, &blk[i * nn + s], &rhs[p..p + 3]);
        }
        let x = chol3_backward(&chol[s], y);
        rhs[k..k + 3].copy_from_slice(&x);
    }
}

#[cfg(test)]
mod tests {

    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn block_path_equals_dense_on_drone_triples() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        for (groups, extra, blocks) in [
            (vec![2], 1.0, 1),
            (vec![10], 1.5, 1),
            (vec![80], 1.0, 1),
            (vec![128], 0.8, 1),
            (vec![10, 2, 1, 80, 5], 1.2, 4),
            (vec![129], 0.8, 1),
        ] {
            let s = safe_system(&mut rng, &groups, extra);
            let tag = format!("groups {groups:?}");
            let st = assert_equal(
                &s,
                &mut KktSolver::with_settings(KktSettings::default().with_block_min(0)),
                &tag,
            );
            assert_eq!(st.block_components, blocks, "{tag}: {st:?}");
            // The scalar paths give the same answer (and never the block path when disabled).
            let off = assert_equal(
                &s,
                &mut KktSolver::with_settings(KktSettings::default().with_block_min(usize::MAX)),
                &format!("{tag} scalar"),
            );
            assert_eq!(off.block_components, 0);
            assert_eq!(off.components, st.components);
            if groups == [129] {
                // Above 128 drones: the list block LDLᵀ; the scalar dispatch factors it by lists.
                assert_eq!(st.largest_component, 387, "{st:?}");
                assert_eq!(st.block_list_components, 1, "{st:?}");
                assert!(st.sparse_components + st.cg_components == 0, "{st:?}");
                assert_eq!(
                    (off.sparse_components, off.cg_components),
                    (1, 0),
                    "{off:?}"
                );
            } else {
                assert_eq!(st.block_list_components, 0, "{st:?}");
            }
        }
        // The default threshold sends the 2-drone component (6 columns) to the scalar bitmask.
        let s = safe_system(&mut rng, &[2, 40], 1.0);
        let st = assert_equal(&s, &mut KktSolver::new(), "default threshold");
        assert_eq!((st.block_components, st.dense_components), (1, 1), "{st:?}");
    }

    #[test]
    fn non_triple_components_skip_the_block_path() {
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        // Drone 3's z column leaves the rows (its entries dropped): that component misses one
        // axis column.
        let mut s = safe_system(&mut rng, &[10], 1.0);
        s.rows = s
            .rows
            .iter()
            .filter(|r| !(r.len == 1 && r.col[0] == 14))
            .map(|r| {
                let e: Vec<(usize, f64)> = r.entries().filter(|&(c, _)| c != 14).collect();
                Row::new(&e, r.b_hat, r.alpha).unwrap()
            })
            .collect();
        let st = assert_equal(
            &s,
            &mut KktSolver::with_settings(KktSettings::default().with_block_min(0)),
            "missing z",
        );
        assert_eq!((st.block_components, st.dense_components), (0, 1), "{st:?}");
        assert_eq!(st.largest_component, 29, "{st:?}");
        // A row tying drone 5's yaw to its x: the component holds a yaw column.
        let mut s = safe_system(&mut rng, &[10], 1.0);
        s.rows
            .push(Row::new(&[(20, 1.0), (23, -0.5)], 0.3, 1e-3).unwrap());
        let st = assert_equal(
            &s,
            &mut KktSolver::with_settings(KktSettings::default().with_block_min(0)),
            "with yaw",
        );
        assert_eq!((st.block_components, st.dense_components), (0, 1), "{st:?}");
        assert_eq!(st.largest_component, 31, "{st:?}");
        // Complete triples that are not 4-aligned drone blocks (columns 1, 2, 3 of drone 0).
        let m = vec![1.0; 8];
        let f = vec![1.0; 8];
        let rows = vec![
            Row::new(&[(1, 1.0), (2, 1.0), (3, 1.0)], 0.0, 1e-3).unwrap(),
            Row::new(&[(3, 1.0), (5, 1.0), (6, 1.0)], 0.0, 1e-3).unwrap(),
            Row::new(&[(6, 1.0), (7, -1.0)], 0.0, 1e-3).unwrap(),
        ];
        let s = System { m, f, rows };
        let st = assert_equal(
            &s,
            &mut KktSolver::with_settings(KktSettings::default().with_block_min(0)),
            "unaligned",
        );
        assert_eq!(st.block_components, 0, "{st:?}");
    }

    #[test]
    fn block_path_reports_not_positive_definite() {
        let mut rng = ChaCha8Rng::seed_from_u64(47);
        let mut s = safe_system(&mut rng, &[10], 1.0);
        // Entries whose squares overflow: H holds ±inf, the 3×3 pivot turns NaN.
        let k = s.rows.iter().position(|r| r.len == 6).unwrap();
        s.rows[k]
            .val
            .iter_mut()
            .for_each(|v| *v = v.signum() * 1e200);
        let mut x = vec![0.0; s.m.len()];
        let mut l = vec![0.0; s.rows.len()];
        let mut solver = KktSolver::with_settings(KktSettings::default().with_block_min(0));
        let r = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l);
        assert!(
            matches!(r, Err(KktError::NotPositiveDefinite { .. })),
            "{r:?}"
        );
        // The solver stays usable.
        s.rows[k].val.iter_mut().for_each(|v| *v *= 1e-200);
        let st = assert_equal(&s, &mut solver, "after failure");
        assert_eq!(st.block_components, 1);
    }
}
