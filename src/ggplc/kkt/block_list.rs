//! The block LDLᵀ over drone nodes of a triple component of any size: the list LDLᵀ with dense
//! 3×3 blocks for scalars (node adjacency lists, each off-diagonal block stored once, lazy-heap
//! minimum degree over nodes, Schur update through a scatter map).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use super::blocks::{chol3, chol3_backward, chol3_forward, chol3_right_solve, mul_abt};
use super::blocks::{sub_w_z, sub_wt_x, Block, Chol3};
use super::components::Analysis;
use super::{KktError, Row, MAX_ROW_NNZ, NONE};

/// Workspace and factor of the block-list LDLᵀ (one component at a time).
#[derive(Clone, Debug, Default)]
pub(super) struct BlockListLdl {
    /// Per node its neighbours and, at the same positions, the pool slots of their blocks.
    pub(super) adj: Vec<Vec<u32>>,
    pub(super) slot: Vec<Vec<u32>>,
    /// The off-diagonal blocks (`pool[slot] = H_ij` for the pair's smaller node `i`) and the
    /// diagonal ones.
    pub(super) pool: Vec<Block>,
    pub(super) diag: Vec<Block>,
    pub(super) heap: BinaryHeap<Reverse<(u32, u32)>>,
    pub(super) elim: Vec<bool>,
    pub(super) pos: Vec<u32>,
    /// The pivot's neighbours, their slots and `W` blocks, during one elimination step.
    pub(super) ids: Vec<u32>,
    pub(super) kslot: Vec<u32>,
    pub(super) w: Vec<Block>,
    /// The factor: node and pivot Cholesky per step, `W_i` of each step (`l_idx`/`l_val`
    /// from `l_start[s]` to `l_start[s + 1]`).
    pub(super) order: Vec<u32>,
    pub(super) chol: Vec<Chol3>,
    pub(super) l_start: Vec<u32>,
    pub(super) l_idx: Vec<u32>,
    pub(super) l_val: Vec<Block>,
}

impl BlockListLdl {
    /// Block LDLᵀ (block Cholesky) of a large triple component's `H = M + Aᵀ D⁻¹ A` (eq. 12
    /// with λ eliminated) over drone nodes, any number of them: the algorithm of
    /// [`ListLdl::factor`](super::list::ListLdl::factor) with dense 3×3 blocks for scalars. `H` is held as one
    /// adjacency list of nodes per node, each entry with the slot of the pair's block in a
    /// shared pool (`pool[slot] = H_ij` for the pair's smaller node `i`, so every
    /// off-diagonal block is stored and updated once, and stays exactly symmetric), plus the
    /// diagonal blocks; the pivot is the remaining node of least current degree (a lazy binary
    /// heap, ties to the smallest node). Eliminating node `k`: `D_k = C Cᵀ` ([`chol3`]),
    /// `W_i = H_ik C⁻ᵀ` for its neighbours `i`, then the Schur complement `H_ij −= W_i W_jᵀ`
    /// once per pair of neighbours, found through a scatter map of one side's list (fill gets
    /// a new slot and enters both lists). Leaves the factor in `order`, `chol`,
    /// `l_start`/`l_idx`/`l_val` (the `W_i` of each step, by step) for [`BlockListLdl::solve`];
    /// returns the number of off-diagonal blocks of `L`.
    #[inline(never)]
    pub(super) fn factor<const C: usize>(
        &mut self,
        an: &Analysis,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
    ) -> Result<usize, KktError> {
        let nn = an.col_range(comp).len() / 3;
        debug_assert!(3 * nn == an.col_range(comp).len());
        self.assemble(an, comp, m_diag, rows, nn);
        self.eliminate(comp, nn)
    }

    /// `H` of the component as node lists: the masses and `a aᵀ/α` of every row, block by
    /// block (upper blocks only: row node smaller than column node).
    fn assemble<const C: usize>(
        &mut self,
        an: &Analysis,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
        nn: usize,
    ) {
        let (c0, c1) = (an.col_start[comp] as usize, an.col_start[comp + 1] as usize);
        if self.adj.len() < nn {
            self.adj.resize_with(nn, Vec::new);
            self.slot.resize_with(nn, Vec::new);
        }
        // Node ids and block slots in separate lists: searches and the scatter map walk ids only.
        let adj = &mut self.adj[..nn];
        let slots = &mut self.slot[..nn];
        adj.iter_mut().for_each(Vec::clear);
        slots.iter_mut().for_each(Vec::clear);
        let pool = &mut self.pool;
        pool.clear();
        let diag = &mut self.diag;
        diag.clear();
        diag.resize(nn, [0.0; 9]);
        for (t, &c) in an.cols[c0..c1].iter().enumerate() {
            diag[t / 3][(t % 3) * 4] = m_diag[c as usize];
        }
        // Numeric assembly: a aᵀ/α of every row, block by block (upper blocks only: row node
        // smaller than column node).
        let r0 = an.row_start[comp] as usize;
        let r1 = an.row_start[comp + 1] as usize;
        for &k in &an.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let len = r.len as usize;
            let inv = 1.0 / r.alpha;
            // Distinct nodes of the row (`node`), each entry's slot in it and axis.
            let (mut node, mut nnode) = ([0u32; MAX_ROW_NNZ], 0usize);
            let (mut at, mut axis) = ([0usize; MAX_ROW_NNZ], [0usize; MAX_ROW_NNZ]);
            for e in 0..len {
                let l = an.local[r.col[e] as usize];
                let t = l / 3;
                axis[e] = (l % 3) as usize;
                at[e] = match node[..nnode].iter().position(|&u| u == t) {
                    Some(p) => p,
                    None => {
                        node[nnode] = t;
                        nnode += 1;
                        nnode - 1
                    }
                };
            }
            // Pool slot of the block (node x, node y) for node x < node y (new when absent).
            let mut blk_of = [[0usize; MAX_ROW_NNZ]; MAX_ROW_NNZ];
            for x in 0..nnode {
                for y in 0..nnode {
                    let (nx, ny) = (node[x] as usize, node[y] as usize);
                    if nx < ny {
                        blk_of[x][y] = match adj[nx].iter().position(|&e| e as usize == ny) {
                            Some(p) => slots[nx][p] as usize,
                            None => {
                                let s = pool.len();
                                pool.push([0.0; 9]);
                                adj[nx].push(ny as u32);
                                slots[nx].push(s as u32);
                                adj[ny].push(nx as u32);
                                slots[ny].push(s as u32);
                                s
                            }
                        };
                    }
                }
            }
            for p in 0..len {
                let wp = r.val[p] * inv;
                let (x, ap) = (at[p], 3 * axis[p]);
                for q in 0..len {
                    let (y, v) = (at[q], wp * r.val[q]);
                    if x == y {
                        diag[node[x] as usize][ap + axis[q]] += v;
                    } else if node[x] < node[y] {
                        pool[blk_of[x][y]][ap + axis[q]] += v;
                    }
                }
            }
        }
    }

    /// Eliminates the nodes in minimum-degree order; returns the off-diagonal blocks of `L`.
    fn eliminate(&mut self, comp: usize, nn: usize) -> Result<usize, KktError> {
        let adj = &mut self.adj[..nn];
        let slots = &mut self.slot[..nn];
        let (pool, diag) = (&mut self.pool, &mut self.diag);
        let heap = &mut self.heap;
        heap.clear();
        for (i, a) in adj.iter().enumerate() {
            heap.push(Reverse((a.len() as u32, i as u32)));
        }
        let elim = &mut self.elim;
        elim.clear();
        elim.resize(nn, false);
        if self.pos.len() < nn {
            self.pos.resize(nn, NONE);
        }
        let pos = &mut self.pos[..nn];
        let (order, chol, l_start, l_idx, l_val) = (
            &mut self.order,
            &mut self.chol,
            &mut self.l_start,
            &mut self.l_idx,
            &mut self.l_val,
        );
        order.clear();
        chol.clear();
        l_start.clear();
        l_start.push(0);
        l_idx.clear();
        l_val.clear();
        let (ids, kslot, w) = (&mut self.ids, &mut self.kslot, &mut self.w);
        while let Some(Reverse((deg, k))) = heap.pop() {
            let ku = k as usize;
            if elim[ku] || deg as usize != adj[ku].len() {
                continue; // stale heap entry
            }
            elim[ku] = true;
            let c = chol3(&diag[ku]).map_err(|pivot| KktError::NotPositiveDefinite {
                component: comp,
                pivot,
            })?;
            ids.clear();
            ids.append(&mut adj[ku]);
            kslot.clear();
            kslot.append(&mut slots[ku]);
            // W_i = H_ik C⁻ᵀ (H_ik is the pool block, transposed when k < i; chol3_right_solve).
            // k leaves i's list.
            w.clear();
            for (&i, &sl) in ids.iter().zip(kslot.iter()) {
                let iu = i as usize;
                let b = &pool[sl as usize];
                let h = if iu < ku {
                    *b
                } else {
                    [b[0], b[3], b[6], b[1], b[4], b[7], b[2], b[5], b[8]]
                };
                // The lists are symmetric, so k is in i's list.
                if let Some(p) = adj[iu].iter().position(|&e| e == k) {
                    adj[iu].swap_remove(p);
                    slots[iu].swap_remove(p);
                }
                w.push(chol3_right_solve(&c, &h));
            }
            // Schur complement: H_ii −= W_i W_iᵀ, and H_ij −= W_i W_jᵀ (i the smaller node)
            // once per pair a < b of neighbours, found through a scatter map of b's list.
            for (b, wb) in w.iter().enumerate() {
                let ib = ids[b] as usize;
                let p = mul_abt(wb, wb);
                for (x, y) in diag[ib].iter_mut().zip(&p) {
                    *x -= y;
                }
                for (e, &j) in adj[ib].iter().enumerate() {
                    pos[j as usize] = e as u32;
                }
                for (a, wa) in w[..b].iter().enumerate() {
                    let ia = ids[a] as usize;
                    let v = if ib < ia {
                        mul_abt(wb, wa)
                    } else {
                        mul_abt(wa, wb)
                    };
                    match pos[ia] {
                        NONE => {
                            let s = pool.len() as u32;
                            pool.push(v.map(|x| -x));
                            adj[ib].push(ia as u32);
                            slots[ib].push(s);
                            adj[ia].push(ib as u32);
                            slots[ia].push(s);
                        }
                        e => {
                            let t = &mut pool[slots[ib][e as usize] as usize];
                            for (x, y) in t.iter_mut().zip(&v) {
                                *x -= y;
                            }
                        }
                    }
                }
                for &j in adj[ib].iter() {
                    pos[j as usize] = NONE;
                }
            }
            for &i in ids.iter() {
                heap.push(Reverse((adj[i as usize].len() as u32, i)));
            }
            l_idx.extend_from_slice(ids);
            l_val.extend_from_slice(w);
            order.push(k);
            chol.push(c);
            l_start.push(l_idx.len() as u32);
        }
        Ok(l_idx.len())
    }

    /// `H x = rhs` in place for the last factored component, by [`block_list_solve`].
    pub(super) fn solve(&self, rhs: &mut [f64]) {
        block_list_solve(
            &self.order,
            &self.chol,
            &self.l_start,
            &self.l_idx,
            &self.l_val,
            rhs,
        );
    }
}

/// `H x = rhs` in place from the list block factor of [`BlockListLdl::factor`]
/// (`H = L Lᵀ`: step s eliminates node `order[s]`, which owns `rhs[3·order[s]..][..3]`, with
/// diagonal block `C_s` and off-diagonal blocks `W_i` for the nodes `i` of
/// `idx[start[s]..start[s + 1]]`): forward `z_s = C_s⁻¹ y_s, y_i −= W_i z_s` in step order,
/// then backward `x_s = C_s⁻ᵀ (z_s − Σ_i W_iᵀ x_i)` in reverse order.
fn block_list_solve(
    order: &[u32],
    chol: &[Chol3],
    start: &[u32],
    idx: &[u32],
    val: &[Block],
    rhs: &mut [f64],
) {
    for (s, (&node, c)) in order.iter().zip(chol).enumerate() {
        let k = 3 * node as usize;
        let z = chol3_forward(c, [rhs[k], rhs[k + 1], rhs[k + 2]]);
        rhs[k..k + 3].copy_from_slice(&z);
        let (e0, e1) = (start[s] as usize, start[s + 1] as usize);
        for (&i, w) in idx[e0..e1].iter().zip(&val[e0..e1]) {
            let p = 3 * i as usize;
            sub_w_z(&mut rhs[p..p + 3], w, &z);
        }
    }
    for (s, (&node, c)) in order.iter().zip(chol).enumerate().rev() {
        let k = 3 * node as usize;
        let mut y = [rhs[k], rhs[k + 1], rhs[k + 2]];
        let (e0, e1) = (start[s] as usize, start[s + 1] as usize);
        for (&i, w) in idx[e0..e1].iter().zip(&val[e0..e1]) {
            let p = 3 * i as usize;
            sub_wt_x(&mut y, w, &rhs[p..p + 3]);
        }
        let x = chol3_backward(c, y);
        rhs[k..k + 3].copy_from_slice(&x);
    }
}

#[cfg(test)]
mod tests {

    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Triple components above 128 drones take the list block LDLᵀ by default and equal the
    /// dense eq. 12; other components beside them keep their paths.
    #[test]
    fn block_list_path_equals_dense_on_large_triples() {
        let mut rng = ChaCha8Rng::seed_from_u64(53);
        for (groups, extra, lists, bitmask) in [
            (vec![130], 0.8, 1, 0),
            (vec![160], 1.2, 1, 0),
            (vec![200], 1.0, 1, 0),
            (vec![140, 10, 1, 3], 1.5, 1, 2),
        ] {
            let s = safe_system(&mut rng, &groups, extra);
            let tag = format!("groups {groups:?}");
            let st = assert_equal(&s, &mut KktSolver::new(), &tag);
            assert_eq!(st.block_list_components, lists, "{tag}: {st:?}");
            assert_eq!(st.block_components, lists + bitmask, "{tag}: {st:?}");
            assert_eq!(
                (st.sparse_components, st.cg_components),
                (0, 0),
                "{tag}: {st:?}"
            );
            assert!(st.block_list_nnz >= groups[0] - 1, "{tag}: {st:?}");
        }
    }

    /// `with_block_dense_max(1)` forces the list block LDLᵀ on every triple component from two
    /// drones on: equal to the dense eq. 12, and counted.
    #[test]
    fn block_list_path_forced_on_small_triples() {
        let mut rng = ChaCha8Rng::seed_from_u64(59);
        let mut solver = KktSolver::with_settings(
            KktSettings::default()
                .with_block_min(0)
                .with_block_dense_max(1),
        );
        for (groups, extra, lists) in [
            (vec![2], 1.0, 1),
            (vec![3], 3.0, 1),
            (vec![10], 1.5, 1),
            (vec![60], 1.0, 1),
            (vec![10, 2, 1, 80, 5], 1.2, 4),
        ] {
            let s = safe_system(&mut rng, &groups, extra);
            let tag = format!("groups {groups:?}");
            let st = assert_equal(&s, &mut solver, &tag);
            assert_eq!(
                (st.block_list_components, st.block_components),
                (lists, lists),
                "{tag}: {st:?}"
            );
            // A lone drone (3 columns) is below the block paths' two drones.
            let lone = groups.iter().filter(|&&g| g == 1).count();
            assert_eq!(
                (st.dense_components, st.sparse_components),
                (lone, 0),
                "{tag}: {st:?}"
            );
        }
    }

    /// Rows of three priorities (α 1, 1e-3, 1e-6: tracking, separation, envelope of safe mode),
    /// large and forced-small triple components.
    #[test]
    fn block_list_path_mixed_priorities() {
        let mut rng = ChaCha8Rng::seed_from_u64(61);
        for (groups, block_dense_max) in [(vec![150], 128), (vec![20, 7], 1), (vec![180], 128)] {
            let mut s = safe_system(&mut rng, &groups, 1.0);
            for r in s.rows.iter_mut() {
                r.alpha = [1.0, 1e-3, 1e-6][rng.gen_range(0..3)];
            }
            let tag = format!("mixed {groups:?}");
            let mut solver = KktSolver::with_settings(
                KktSettings::default().with_block_dense_max(block_dense_max),
            );
            let st = assert_equal(&s, &mut solver, &tag);
            assert_eq!(st.block_list_components, groups.len(), "{tag}: {st:?}");
            assert_eq!(st.cg_components, 0, "{tag}: {st:?}");
        }
    }

    #[test]
    fn block_list_path_reports_not_positive_definite() {
        let mut rng = ChaCha8Rng::seed_from_u64(67);
        for groups in [vec![10], vec![135]] {
            let mut s = safe_system(&mut rng, &groups, 1.0);
            // Entries whose squares overflow: H holds ±inf, a 3×3 pivot turns NaN.
            let k = s.rows.iter().position(|r| r.len == 6).unwrap();
            s.rows[k]
                .val
                .iter_mut()
                .for_each(|v| *v = v.signum() * 1e200);
            let mut x = vec![0.0; s.m.len()];
            let mut l = vec![0.0; s.rows.len()];
            let mut solver =
                KktSolver::with_settings(KktSettings::default().with_block_dense_max(1));
            let r = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l);
            assert!(
                matches!(r, Err(KktError::NotPositiveDefinite { component: 0, .. })),
                "{groups:?}: {r:?}"
            );
            // The solver stays usable.
            s.rows[k].val.iter_mut().for_each(|v| *v *= 1e-200);
            let st = assert_equal(&s, &mut solver, "after failure");
            assert_eq!(st.block_list_components, 1);
        }
    }

    /// Repeated solves of one large triple system reuse the list block LDLᵀ's buffers.
    #[test]
    fn block_list_steady_state_does_not_grow_buffers() {
        let mut rng = ChaCha8Rng::seed_from_u64(71);
        let s = safe_system(&mut rng, &[140, 5], 1.0);
        let mut solver = KktSolver::new();
        let st = fast(&mut solver, &s).2;
        assert_eq!(st.block_list_components, 1, "{st:?}");
        assert_buffers_stay(&mut solver, &s, "block list", |v| {
            vec![
                addr(&v.block_list.adj),
                addr(&v.block_list.diag),
                addr(&v.block_list.w),
                addr(&v.block_list.l_val),
                addr(&v.block_list.l_idx),
                addr(&v.block_list.chol),
                addrs(&v.block_list.adj),
                addr(&v.block_list.pool),
                addrs(&v.block_list.slot),
            ]
        });
    }
}
