//! Steps 1–2 of a solve: the connected components of the column graph (union–find), with
//! columns and rows counting-sorted into them ([`Analysis`]).

use super::rows::add_row_rhs;
use super::validation::row_error;
use super::{KktError, Row, SolveStats, NONE};

/// The components of the last analysis: component `c` has the columns
/// `cols[col_start[c]..col_start[c + 1]]` (increasing) and the rows
/// `rows_sorted[row_start[c]..row_start[c + 1]]` (in row order); `local[col]` is a column's
/// position in its component, `comp_of_col[col]` its component (`NONE`: free column),
/// `row_comp[k]` row `k`'s.
#[derive(Clone, Debug, Default)]
pub(super) struct Analysis {
    pub(super) parent: Vec<u32>,
    pub(super) comp_of_col: Vec<u32>,
    pub(super) local: Vec<u32>,
    pub(super) col_start: Vec<u32>,
    pub(super) cols: Vec<u32>,
    pub(super) row_start: Vec<u32>,
    pub(super) rows_sorted: Vec<u32>,
    pub(super) row_comp: Vec<u32>,
    pub(super) cursor: Vec<u32>,
}

impl Analysis {
    /// The columns of component `comp` as a range of `cols`.
    #[inline]
    pub(super) fn col_range(&self, comp: usize) -> std::ops::Range<usize> {
        self.col_start[comp] as usize..self.col_start[comp + 1] as usize
    }

    /// The rows of component `comp` as a range of `rows_sorted`.
    #[inline]
    pub(super) fn row_range(&self, comp: usize) -> std::ops::Range<usize> {
        self.row_start[comp] as usize..self.row_start[comp + 1] as usize
    }

    /// The root of `x`, halving the path on the way.
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        // Path halving.
        while parent[x as usize] != x {
            let g = parent[parent[x as usize] as usize];
            parent[x as usize] = g;
            x = g;
        }
        x
    }

    /// Steps 1–2 of a solve: components of the column graph, columns and rows
    /// counting-sorted into them; free columns get `ẋ = f/m`. Returns the number of components.
    pub(super) fn analyse<const C: usize>(
        &mut self,
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row<C>],
        check_rows: bool,
        xdot: &mut [f64],
        stats: &mut SolveStats,
    ) -> Result<usize, KktError> {
        let n = m_diag.len();
        // 1. Union–find over the columns of every row; `comp_of_col` marks touched columns.
        self.parent.clear();
        self.parent.extend(0..n as u32);
        self.comp_of_col.clear();
        self.comp_of_col.resize(n, NONE);
        // `row_comp` holds each row's first column until the components are numbered (the rows
        // are read once here, not again below).
        self.row_comp.clear();
        self.row_comp.resize(rows.len(), NONE);
        for (ri, (r, first)) in rows.iter().zip(self.row_comp.iter_mut()).enumerate() {
            // With `check_rows`, each row is validated before its columns are used.
            if check_rows {
                if let Some(e) = row_error(ri, r, n) {
                    return Err(e);
                }
            }
            let len = r.len as usize;
            if len == 0 {
                continue; // 0 · ẋ = b̂: touches nothing, λ = −b̂/α
            }
            *first = r.col[0];
            self.comp_of_col[r.col[0] as usize] = 0;
            if len < 2 {
                continue;
            }
            let mut a = Self::find(&mut self.parent, r.col[0]);
            for k in 1..len {
                self.comp_of_col[r.col[k] as usize] = 0;
                let b = Self::find(&mut self.parent, r.col[k]);
                if a != b {
                    // Link the larger index under the smaller one: parent[x] ≤ x always.
                    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                    self.parent[hi as usize] = lo;
                    a = lo;
                }
            }
        }

        // 2. Columns in increasing order: since parent[c] ≤ c, one forward pass compresses every
        // path fully (parent[c]'s root is already final) and the root — the smallest column of
        // its component — is met first, so components are numbered by their smallest column.
        self.col_start.clear();
        self.col_start.push(0);
        let mut ncomp = 0usize;
        for c in 0..n {
            let root = self.parent[self.parent[c] as usize];
            self.parent[c] = root;
            if self.comp_of_col[c] == NONE {
                // 3a. Free column (eq. 12 with no row): ẋ = f / m.
                xdot[c] = f_nc[c] / m_diag[c];
                stats.free_columns += 1;
                continue;
            }
            let comp = if root as usize == c {
                self.col_start.push(0);
                ncomp += 1;
                ncomp - 1
            } else {
                self.comp_of_col[root as usize] as usize
            };
            self.comp_of_col[c] = comp as u32;
            self.col_start[comp + 1] += 1;
        }
        // Rows: component of each, counts.
        self.row_start.clear();
        self.row_start.resize(ncomp + 1, 0);
        for rc in self.row_comp.iter_mut() {
            if *rc == NONE {
                continue;
            }
            let comp = self.comp_of_col[*rc as usize];
            *rc = comp;
            self.row_start[comp as usize + 1] += 1;
        }
        for k in 0..ncomp {
            self.col_start[k + 1] += self.col_start[k];
            self.row_start[k + 1] += self.row_start[k];
        }
        // Counting sort of columns.
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.col_start[..ncomp]);
        self.cols.clear();
        self.cols.resize(n - stats.free_columns, 0);
        self.local.clear();
        self.local.resize(n, 0);
        for c in 0..n {
            let comp = self.comp_of_col[c];
            if comp != NONE {
                let pos = self.cursor[comp as usize];
                self.cols[pos as usize] = c as u32;
                self.local[c] = pos - self.col_start[comp as usize];
                self.cursor[comp as usize] = pos + 1;
            }
        }
        // Counting sort of rows by component tag.
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.row_start[..ncomp]);
        self.rows_sorted.clear();
        self.rows_sorted.resize(self.row_start[ncomp] as usize, 0);
        for (k, &comp) in self.row_comp.iter().enumerate() {
            if comp != NONE {
                let pos = self.cursor[comp as usize];
                self.rows_sorted[pos as usize] = k as u32;
                self.cursor[comp as usize] = pos + 1;
            }
        }

        Ok(ncomp)
    }

    /// Right-hand side `f + Aᵀ D⁻¹ b̂` of one component in its local numbering, written to
    /// `rhs[i * stride + off]` for local column `i` (`stride` right-hand sides interleaved).
    pub(super) fn assemble_rhs<const C: usize>(
        &self,
        comp: usize,
        f_nc: &[f64],
        rows: &[Row<C>],
        rhs: &mut [f64],
        stride: usize,
        off: usize,
    ) {
        let c0 = self.col_start[comp] as usize;
        let c1 = self.col_start[comp + 1] as usize;
        for (i, &c) in self.cols[c0..c1].iter().enumerate() {
            rhs[i * stride + off] = f_nc[c as usize];
        }
        let r0 = self.row_start[comp] as usize;
        let r1 = self.row_start[comp + 1] as usize;
        for &k in &self.rows_sorted[r0..r1] {
            add_row_rhs(&self.local, &rows[k as usize], rhs, stride, off);
        }
    }

    /// Whether the sorted columns `cols[c0..c1]` of a component are complete drone triples:
    /// `4i, 4i+1, 4i+2` for every drone `i` touched, and no `4i+3` (yaw). O(columns). Then the
    /// local column `3t + a` is axis `a` of the component's `t`-th drone (its node `t`).
    pub(super) fn is_triples(&self, c0: usize, c1: usize) -> bool {
        (c1 - c0).is_multiple_of(3)
            && self.cols[c0..c1]
                .chunks_exact(3)
                .all(|t| t[0].is_multiple_of(4) && t[1] == t[0] + 1 && t[2] == t[0] + 2)
    }
}
