//! Twins: components whose `H` is bit for bit another's (its columns shifted by
//! `s ∈ 1..=twin_shifts` with equal masses, its rows shifted by `s` with equal α and values
//! equal up to one sign per row), so that one factorization serves them all.

use super::components::Analysis;
use super::{Row, NONE};

/// The twins found by the last analysis, and the scratch of the search.
#[derive(Clone, Debug, Default)]
pub(super) struct Twins {
    /// Component `c`'s twins are `list[span[c].0..span[c].1]`.
    span: Vec<(u32, u32)>,
    list: Vec<u32>,
    /// Candidates of the component being solved (component, column shift) and whether each
    /// passed ([`Twins::find`]).
    cand: Vec<(u32, u32)>,
    ok: Vec<bool>,
}

impl Twins {
    /// Forgets the twins; room for `ncomp` components.
    pub(super) fn reset(&mut self, ncomp: usize) {
        self.span.clear();
        self.span.resize(ncomp, (0, 0));
        self.list.clear();
    }

    /// `group = [comp, its twins…]`, each twin marked `done`: with `reuse` the stored twins of
    /// the same structure, else those found now among the components at column shifts
    /// `1..=shifts` not yet done (and stored for reuse).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn gather<const C: usize>(
        &mut self,
        reuse: bool,
        an: &Analysis,
        comp: usize,
        shifts: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
        done: &mut [bool],
        group: &mut Vec<u32>,
    ) {
        group.clear();
        group.push(comp as u32);
        if reuse {
            let (a, b) = self.span[comp];
            for &t in &self.list[a as usize..b as usize] {
                done[t as usize] = true;
                group.push(t);
            }
            return;
        }
        let first = an.cols[an.col_start[comp] as usize] as usize;
        self.cand.clear();
        for s in 1..=shifts {
            let Some(&t) = an.comp_of_col.get(first + s) else {
                break;
            };
            if t != NONE
                && !done[t as usize]
                && t as usize != comp
                && Self::columns(an, comp, t as usize, s as u32, m_diag)
            {
                self.cand.push((t, s as u32));
            }
        }
        if !self.cand.is_empty() {
            self.find(an, comp, rows);
        }
        for (&(t, _), &ok) in self.cand.iter().zip(&self.ok) {
            if ok && !group.contains(&t) {
                done[t as usize] = true;
                group.push(t);
            }
        }
        let a = self.list.len() as u32;
        self.list.extend_from_slice(&group[1..]);
        self.span[comp] = (a, self.list.len() as u32);
    }

    /// Whether component `t` may be a twin of component `b` (see [`Twins::find`]):
    /// as many columns and rows, its columns `b`'s shifted by `s` (`cols_t[i] = cols_b[i] + s`)
    /// with the same masses. The rows are compared by [`Twins::find`].
    fn columns(an: &Analysis, b: usize, t: usize, s: u32, m_diag: &[f64]) -> bool {
        let (b0, b1) = (an.col_start[b] as usize, an.col_start[b + 1] as usize);
        let (t0, t1) = (an.col_start[t] as usize, an.col_start[t + 1] as usize);
        let (rb0, rb1) = (an.row_start[b] as usize, an.row_start[b + 1] as usize);
        let (rt0, rt1) = (an.row_start[t] as usize, an.row_start[t + 1] as usize);
        b1 - b0 == t1 - t0
            && rb1 - rb0 == rt1 - rt0
            && an.cols[b0..b1]
                .iter()
                .zip(&an.cols[t0..t1])
                .all(|(&cb, &ct)| cb + s == ct && m_diag[cb as usize] == m_diag[ct as usize])
    }

    /// The twins of component `b` among the candidates `cand` (component, shift `s`), each
    /// passing [`Twins::columns`]: those whose rows, in order, are `b`'s rows with
    /// every column shifted by `s`, the same α and the same values up to one sign per row
    /// (`b̂` may differ). Then the assembled `H` are equal entry for entry (same local
    /// numbering, same summation order) and one factorization serves both. One pass over
    /// `b`'s rows for all candidates (the paper's x, y, z rows of a pair are neighbours in
    /// memory); O(nnz); sets `ok` per candidate.
    fn find<const C: usize>(&mut self, an: &Analysis, b: usize, rows: &[Row<C>]) {
        let (rb0, rb1) = (an.row_start[b] as usize, an.row_start[b + 1] as usize);
        self.ok.clear();
        self.ok.resize(self.cand.len(), true);
        let mut alive = self.cand.len();
        for (k, &kb) in an.rows_sorted[rb0..rb1].iter().enumerate() {
            if alive == 0 {
                break;
            }
            let rb = &rows[kb as usize];
            let len = rb.len as usize;
            for (&(t, s), ok) in self.cand.iter().zip(self.ok.iter_mut()) {
                if !*ok {
                    continue;
                }
                let kt = an.rows_sorted[an.row_start[t as usize] as usize + k];
                let rt = &rows[kt as usize];
                // A row may also be negated (σ = −1: the collision branch differs per axis):
                // its contribution a aᵀ/α to H is the same, bit for bit (negation is exact).
                let neg = len > 0 && rt.val[0] == -rb.val[0] && rb.val[0] != 0.0;
                let same = rb.len == rt.len
                    && rb.alpha == rt.alpha
                    && (0..len).all(|e| {
                        let v = if neg { -rb.val[e] } else { rb.val[e] };
                        rb.col[e] + s == rt.col[e] && v == rt.val[e]
                    });
                if !same {
                    *ok = false;
                    alive -= 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {

    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn identical_axes_share_one_factorization() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for (n, edge, dense_max) in [(80, 5.0, 64), (200, 6.0, 64), (200, 5.0, 1)] {
            let s = swarm3(&mut rng, n, edge, [1.0; 3], [1.0; 3]);
            let st = assert_equal(
                &s,
                &mut KktSolver::with_settings(KktSettings::default().with_dense_max(dense_max)),
                &format!("twins n {n}"),
            );
            let st0 = assert_equal(
                &s,
                &mut KktSolver::with_settings(
                    KktSettings::default()
                        .with_dense_max(dense_max)
                        .with_twin_shifts(0),
                ),
                &format!("no twins n {n}"),
            );
            // Every non-lone x component has a y and a z twin (on every path: bitmask, list,
            // CG side by side).
            let multi = st.dense_components + st.sparse_components + st.cg_components;
            assert!(multi >= 3 && 3 * (multi / 3) == multi, "{st:?}");
            assert_eq!(st.twin_components, 2 * multi / 3, "{st:?}");
            assert_eq!(st0.twin_components, 0);
            assert_eq!(
                multi,
                st0.dense_components + st0.sparse_components + st0.cg_components
            );
            if dense_max == 1 {
                assert!(st.sparse_components + st.cg_components > 0, "{st:?}");
            }
        }
    }

    #[test]
    fn twins_rejected_when_axes_differ() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        // α differs on z: only x/y twins. Mass differs on y: only x/z twins. Both: none.
        for (alpha_axis, mass_axis, twins_per_triple) in [
            ([1.0, 1.0, 3.0], [1.0; 3], 1),
            ([1.0; 3], [1.0, 2.0, 1.0], 1),
            ([1.0, 2.0, 3.0], [1.0; 3], 0),
            ([1.0; 3], [1.0, 2.0, 3.0], 0),
        ] {
            for dense_max in [64, 1] {
                let s = swarm3(&mut rng, 120, 5.0, alpha_axis, mass_axis);
                let st = assert_equal(
                    &s,
                    &mut KktSolver::with_settings(KktSettings::default().with_dense_max(dense_max)),
                    &format!("{alpha_axis:?} {mass_axis:?} dm {dense_max}"),
                );
                let multi = st.dense_components + st.sparse_components;
                assert!(multi >= 3);
                assert_eq!(st.twin_components, twins_per_triple * multi / 3, "{st:?}");
            }
        }
        // One pair row with another value on y only: that triple loses its y twin, and the
        // solution still equals the dense one.
        let mut s = swarm3(&mut rng, 120, 5.0, [1.0; 3], [1.0; 3]);
        let st_ref = fast(&mut KktSolver::new(), &s).2;
        let k = s
            .rows
            .iter()
            .position(|r| r.len == 2 && r.col[0] % 4 == 1)
            .unwrap();
        s.rows[k].val[1] *= 1.5;
        let st = assert_equal(&s, &mut KktSolver::new(), "one changed y value");
        assert_eq!(st.twin_components + 1, st_ref.twin_components, "{st:?}");
    }
}
