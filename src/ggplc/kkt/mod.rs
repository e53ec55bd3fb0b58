//! The regularized GGPLC KKT system (eq. 12) and its fast solution for diagonal `M`.
//!
//! Eq. 12 reads
//!
//! ```text
//! [ M   Aᵀ ] [ ẋ ]   [ f_nc ]
//! [ A  −D  ] [ λ ] = [ b̂    ],      D = diag(α_k)  (the paper has D = α I),
//! ```
//!
//! and the control is `u = −B⁻¹ Aᵀ λ` (§III-E). [`solve_dense`] builds that block matrix literally
//! and solves it with LU: it is the reference the fast path is tested against.
//!
//! [`KktSolver`] is the fast path for a diagonal `M`. The second block row gives
//! `λ = D⁻¹ (A ẋ − b̂)`; substituted into the first,
//!
//! ```text
//! (M + Aᵀ D⁻¹ A) ẋ = f_nc + Aᵀ D⁻¹ b̂,
//! ```
//!
//! a symmetric positive definite system (M ≻ 0, D ≻ 0) of the size of `ẋ`, whatever the number,
//! rank or duplication of the rows. Its matrix `H` couples two columns only when some row touches
//! both, so it is block diagonal over the connected components of the column graph linked by the
//! rows. The solver
//!
//! 1. unites the columns of every row (union–find, O(nnz)),
//! 2. compresses every path in one forward pass (a root is the smallest column of its
//!    component), numbers the components by their smallest column and counting-sorts columns and
//!    rows into them (no hashing, no sorting by comparison),
//! 3. solves each component by the cheapest exact means: a column touched by no row gets
//!    `ẋ = f/m`; a lone column the scalar closed form; a component made of complete drone
//!    triples (its sorted columns are `4i, 4i+1, 4i+2` for every drone touched, no yaw `4i+3`:
//!    safe mode, whose separation rows span the x, y, z of two drones) of 2..=128 drones
//!    (more than [`KktSettings::block_min`] columns: 3 drones by default) a **block** bitmask LDLᵀ over drone nodes:
//!    one `u128` mask per node, minimum degree over nodes, dense 3×3 blocks (block Cholesky:
//!    3×3 pivots, `W = H_ik C⁻ᵀ`), 27-flop kernels instead of scalar entries (measured at
//!    N = 80 in safe mode, one 240-column component: 1.55 ms → 0.13 ms per control step);
//!    a triple component of more than [`KktSettings::block_dense_max`] (128) drones, wherever the
//!    dispatch below would factor it (mixed priorities, or a CG fallback), a **block list**
//!    LDLᵀ (module `block_list`): the list LDLᵀ below over drone nodes with 3×3
//!    blocks (node adjacency lists, each off-diagonal block stored once, lazy-heap minimum
//!    degree over nodes, `chol3` pivots, Schur update `H_ij −= W_i W_jᵀ` through a scatter
//!    map; measured on `configs/table1-safe.toml`, control step mean, min of 3 runs, at
//!    N = 160: 2.2 ms → 0.56 ms, at N = 320: 54 ms → 6.3 ms); up to
//!    [`KktSettings::dense_max`] (≤ 128) columns a direct sparse LDLᵀ whose pattern is one `u128` bitmask per column, pivoting in
//!    minimum-degree order (cost Σ deg² on the tree-like graphs of a swarm, not n³); larger
//!    components up to [`KktSettings::direct_max`] (default 256), and any component whose rows
//!    mix priorities (α spread > [`KktSettings::cg_alpha_spread`]: CG stalls on them), a sparse
//!    LDLᵀ on adjacency lists (minimum degree by a lazy heap, fill added as it appears through
//!    a scatter map): exact; the rest preconditioned CG ([`LargeMethod::Cg`] sends every
//!    large component there) to a relative residual of [`KktSettings::cg_tol`], falling back to
//!    the list LDLᵀ if it stalls. The preconditioner ([`KktSettings::cg_precond`]) is symmetric
//!    Gauss–Seidel applied by Eisenstat's trick where the component's `H` is a diagonal plus
//!    Laplacian edges (the paper's rows: half the iterations of Jacobi, each costing about
//!    1.4 products), Jacobi where it holds other rows.
//!    CG applies `H` matrix-free from a compact copy of the component, built in one pass over
//!    the rows for all twins together with their right-hand sides: masses plus one-entry
//!    rows as a diagonal, rows `v ẋ_i − v ẋ_j` as Laplacian edges of weight `v²/α` (the
//!    paper's pair rows) kept as adjacency lists, so that each node gathers its neighbours
//!    (4 bytes per edge end when all weights are equal, as in the paper, else 12), other rows
//!    in CSR. Components of [`KktSettings::reorder_min`] columns or more are first renumbered
//!    breadth first, so that neighbours sit near each other in memory. CG starts from the `ẋ` handed in
//!    (the previous tick's, [`KktSettings::warm_start`]) when that beats the Jacobi guess.
//!    (On the dense 3-D clusters of a crowded swarm the fill of the list LDLᵀ explodes, which
//!    is why CG takes the large single-priority components.)
//! 4. before solving a component, looks for **twins**: components whose columns are its own
//!    shifted by `s ∈ 1..=`[`KktSettings::twin_shifts`] with equal masses, and whose rows are its
//!    rows shifted by `s` with equal α and values equal up to one sign per row. Their `H` is
//!    then bit-for-bit the same (a row's contribution `a aᵀ/α` ignores its sign), so one
//!    factorization serves all of them and only the right-hand sides `f + Aᵀ D⁻¹ b̂` differ;
//!    on the small-component path their right-hand sides are interleaved and solved in one
//!    pass over the packed factor, on the CG path the twins run side by side (up to four
//!    right-hand sides interleaved, one pass over the rows per iteration for all of them;
//!    three twins run in four lanes, one idle, and where the CPU has AVX2 a node's four lanes
//!    are one vector operation, with the scalar loops' bits: [`KktSettings::simd`]).
//!    In the paper's swarm (same pairs on x, y, z, coefficients ±1, one α, M = m on each
//!    axis) every x component has a y and a z twin; anything else (per-axis α or masses,
//!    safe-mode rows spanning axes) fails the O(nnz) check and is solved on its own,
//! 5. recovers `λ_k = (a_k · ẋ − b̂_k) / α_k` row by row.
//!
//! [`KktSolver::control_force`] then gives `f_c = −Aᵀλ` per component: from the rows of the
//! directly solved ones, from `M ẋ − f_nc` for those CG solved (their rows are not read again).
//!
//! Between calls ([`KktSettings::reuse_factors`]): when the rows (all but `b̂`), the masses and the
//! settings equal the last call's, `H` is bit for bit the last one, so steps 1–2 are skipped and
//! the small and list-LDLᵀ components are solved with their stored (packed) factors; only the
//! right-hand sides are new. In the paper's law the rows are ±1 with one α, so this holds whenever the active set
//! is unchanged (81 % of the ticks of the Table I set-up at N = 80). The structure is stored as
//! words (`len`, α, then column and value per entry: half the bytes of the rows), compared up
//! to the first differing row; rows before it need no validation but for `b̂`, and only the rows
//! from it on are stored again.
//!
//! All buffers live in the solver and only grow, so a steady-state call does not allocate. Every
//! input is validated (finite, `m > 0`, `α > 0`, columns in range) and failures are values
//! ([`KktError`]); the rows of a system too large to store for reuse are validated in the
//! union–find pass that reads them anyway, each before its columns are used.
//!
//! Rows come as [`Row`]s (up to [`MAX_ROW_NNZ`] entries) or as the half-size [`PairRow`]s that
//! hold the paper's one- and two-entry rows; every pass is generic over the row's capacity and
//! does the same arithmetic on both, so the smaller rows change the memory read, not the bits.
//!
//! The code is laid out by job: `rows` (the input rows), `settings` (one `Copy` struct of
//! settings), `validation`, `components` (steps 1–2), `twins` (step 4), `reuse` (the stored
//! structure), `dispatch` (the method per component), one file per factorization (`small`: the
//! bitmask LDLᵀ, `list`: the list LDLᵀ, `block` and `block_list`: their 3×3-block versions
//! over drone nodes, sharing the kernels of `blocks`), `cg` with its `compact` matrix, its
//! preconditioners (`precond`) and vector kernels (`simd`), `ordering` (minimum degree,
//! breadth-first renumbering), and `dense`, the literal reference.

mod block;
mod block_list;
mod blocks;
mod cg;
mod compact;
mod components;
mod dense;
mod dispatch;
mod factor_index;
mod list;
mod ordering;
mod precond;
mod report;
mod reuse;
mod rows;
mod settings;
mod simd;
mod small;
#[cfg(test)]
mod test_support;
#[cfg(test)]
mod tests;
mod twins;
mod validation;

pub use dense::{
    constraint_force, control_dense, rows_to_dense, solve_dense, DenseRows, KktSolution,
};
pub use report::{KktError, SolveStats};
pub use rows::{PairRow, Row, MAX_ROW_NNZ};
pub use settings::{CgPrecond, KktSettings, LargeMethod, BLOCK_MIN_COLS, REORDER_MIN_COLS};

use block::BlockLdl;
use block_list::BlockListLdl;
use cg::Cg;
use components::Analysis;
use dispatch::Factor;
use list::ListLdl;
use reuse::{first_difference, StructureCache};
use small::SmallLdl;
use twins::Twins;
use validation::{quick_valid, validate};

/// "No index" in the `u32` index arrays.
const NONE: u32 = u32::MAX;

/// The system of one solve: `M = diag(m_diag)`, `f_nc` and the rows (validated).
#[derive(Clone, Copy)]
struct Sys<'a, const C: usize> {
    m_diag: &'a [f64],
    f_nc: &'a [f64],
    rows: &'a [Row<C>],
}

/// Reusable workspace of the fast diagonal-M solve (see the module doc): its settings, the
/// analysis of the last call and each method's own buffers. All buffers only grow, so a
/// steady-state call does not allocate.
#[derive(Clone, Debug, Default)]
pub struct KktSolver {
    settings: KktSettings,
    /// Structure of the last call, for [`KktSettings::reuse_factors`].
    cache: StructureCache,
    an: Analysis,
    twins: Twins,
    small: SmallLdl,
    list: ListLdl,
    block: BlockLdl,
    block_list: BlockListLdl,
    cg: Cg,
    /// Per component of the last solve: solved already (as a twin), solved by CG.
    done: Vec<bool>,
    comp_cg: Vec<bool>,
    /// The component being solved and its twins.
    group: Vec<u32>,
    /// Right-hand sides of the direct paths.
    rhs: Vec<f64>,
}

impl KktSolver {
    /// A solver with the default settings.
    pub fn new() -> Self {
        Self::default()
    }

    /// A solver with `settings` ([`KktSettings::validated`]).
    pub fn with_settings(settings: KktSettings) -> Self {
        let mut s = Self::default();
        s.set_settings(settings);
        s
    }

    /// The settings in force (validated).
    pub fn settings(&self) -> KktSettings {
        self.settings
    }

    /// Replaces the settings by `settings` ([`KktSettings::validated`]); a change of those that
    /// decide the structure makes the next call analyse afresh.
    pub fn set_settings(&mut self, settings: KktSettings) {
        self.settings = settings.validated();
    }

    /// `f_c = −Aᵀλ` (eq. 6) of the last successful [`solve`](Self::solve) on these `rows`,
    /// written to `out` (length n), per component of that solve:
    /// - a component solved by CG takes the first block row of eq. 12, `−Aᵀλ = M ẋ − f_nc`,
    ///   which CG meets to its tolerance (its `λ = (A ẋ − b̂)/α` carries the CG residual
    ///   amplified by `1/α`); its rows are not read;
    /// - a directly solved component sums `−a_k λ_k` over its rows in row order, bit for bit
    ///   [`constraint_force`];
    /// - a column no row touches gets 0.
    pub fn control_force<const C: usize>(
        &self,
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row<C>],
        xdot: &[f64],
        lambda: &[f64],
        out: &mut [f64],
    ) -> Result<(), KktError> {
        let n = self.an.comp_of_col.len();
        for (what, got, expected) in [
            ("m_diag", m_diag.len(), n),
            ("f_nc", f_nc.len(), n),
            ("xdot", xdot.len(), n),
            ("out", out.len(), n),
            ("rows", rows.len(), self.an.row_comp.len()),
            ("lambda", lambda.len(), self.an.row_comp.len()),
        ] {
            if got != expected {
                return Err(KktError::Dimension {
                    what,
                    expected,
                    got,
                });
            }
        }
        out.fill(0.0);
        if !self.comp_cg.contains(&true) {
            // The same sums in the same order (a column's rows are its component's, in row
            // order), without the indirection.
            for (r, &l) in rows.iter().zip(lambda) {
                for e in 0..r.len as usize {
                    out[r.col[e] as usize] -= r.val[e] * l;
                }
            }
            return Ok(());
        }
        for (comp, &cg) in self.comp_cg.iter().enumerate() {
            if cg {
                let (c0, c1) = (self.an.col_start[comp], self.an.col_start[comp + 1]);
                for &c in &self.an.cols[c0 as usize..c1 as usize] {
                    let c = c as usize;
                    out[c] = m_diag[c] * xdot[c] - f_nc[c];
                }
            } else {
                let (r0, r1) = (self.an.row_start[comp], self.an.row_start[comp + 1]);
                for &k in &self.an.rows_sorted[r0 as usize..r1 as usize] {
                    let (r, l) = (&rows[k as usize], lambda[k as usize]);
                    for e in 0..r.len as usize {
                        out[r.col[e] as usize] -= r.val[e] * l;
                    }
                }
            }
        }
        Ok(())
    }
    /// Solves eq. 12 for diagonal `M = diag(m_diag)`: writes `ẋ` (length n = `m_diag.len()`) and
    /// `λ` (one per row). The rows are [`Row`]s or [`PairRow`]s (any capacity from 1 to
    /// [`MAX_ROW_NNZ`]); both give the same bits.
    pub fn solve<const C: usize>(
        &mut self,
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row<C>],
        xdot: &mut [f64],
        lambda: &mut [f64],
    ) -> Result<SolveStats, KktError> {
        // The block paths keep a row's entries in arrays of `MAX_ROW_NNZ`.
        const {
            assert!(
                C >= 1 && C <= MAX_ROW_NNZ,
                "a row holds 1 to MAX_ROW_NNZ entries"
            )
        };
        let n = m_diag.len();
        let key = self.settings.key();
        let reuse_on = self.settings.reuse_factors && rows.len() <= self.settings.reuse_max_rows;
        // Masses equal to the stored (validated) ones need no check; then the first row (and its
        // word offset) that differs from the stored structure, `None`: all equal, `H` is the
        // last call's.
        let masses_known =
            reuse_on && self.cache.settings == Some(key) && self.cache.same_masses(m_diag);
        let differs = if masses_known {
            first_difference(&self.cache.words, rows)
        } else {
            Some((0, 0))
        };
        let reuse = differs.is_none();
        // The quick branch-free check; when it fails, `validate` finds the first offender for
        // the error value. Rows equal to the stored (validated) structure need only their `b̂`
        // checked. Systems too large to store are analysed afresh, and their rows are checked
        // in the analysis' own pass over them (one pass fewer over the rows, which are read at
        // memory speed there), before any of their columns is used.
        let from = differs.map_or(rows.len(), |(k, _)| k);
        let rows_in_analysis = !reuse_on;
        let to = if rows_in_analysis { from } else { rows.len() };
        if !quick_valid(m_diag, f_nc, rows, from..to, masses_known, xdot, lambda) {
            validate(m_diag, f_nc, rows, xdot, lambda)?;
        }
        if let Some((k, word)) = differs {
            self.cache.store(m_diag, rows, key, reuse_on, k, word);
        }
        let mut stats = SolveStats {
            reused_structure: reuse,
            ..Default::default()
        };
        let ncomp = if reuse {
            for c in 0..n {
                if self.an.comp_of_col[c] == NONE {
                    xdot[c] = f_nc[c] / m_diag[c];
                }
            }
            // The stored analysis: `col_start` has one entry per component plus one, `cols`
            // every touched column.
            stats.free_columns = n - self.an.cols.len();
            self.an.col_start.len() - 1
        } else {
            let ncomp = self
                .an
                .analyse(m_diag, f_nc, rows, rows_in_analysis, xdot, &mut stats)?;
            self.small.reset(ncomp);
            self.list.reset(ncomp);
            self.twins.reset(ncomp);
            ncomp
        };

        // 3. Per component.
        stats.components = ncomp;
        let sys = Sys { m_diag, f_nc, rows };
        if let Err(e) = self.solve_components(reuse, ncomp, sys, xdot, &mut stats) {
            // A call that stopped part-way leaves stored factors and twins incomplete: the next
            // call analyses afresh.
            self.cache.settings = None;
            return Err(e);
        }

        // 5. λ = D⁻¹ (A ẋ − b̂)  (second block row of eq. 12).
        for (k, r) in rows.iter().enumerate() {
            lambda[k] = (r.dot(xdot) - r.b_hat) / r.alpha;
        }
        Ok(stats)
    }

    /// Step 3–4 of [`solve`](Self::solve): every component of the current analysis, by its
    /// path; with `reuse`, twins and small factors come from the stored ones.
    fn solve_components<const C: usize>(
        &mut self,
        reuse: bool,
        ncomp: usize,
        sys: Sys<C>,
        xdot: &mut [f64],
        stats: &mut SolveStats,
    ) -> Result<(), KktError> {
        self.done.clear();
        self.done.resize(ncomp, false);
        self.comp_cg.clear();
        self.comp_cg.resize(ncomp, false);
        for comp in 0..ncomp {
            if self.done[comp] {
                continue;
            }
            let nc = self.an.col_range(comp).len();
            stats.largest_component = stats.largest_component.max(nc);
            if nc == 1 {
                self.solve_lone(comp, sys, xdot);
            } else {
                self.solve_component(reuse, comp, nc, sys, xdot, stats)?;
            }
        }
        Ok(())
    }

    /// 3b. A lone column: `(m + Σ a²/α) ẋ = f + Σ a b̂/α`.
    fn solve_lone<const C: usize>(&self, comp: usize, sys: Sys<C>, xdot: &mut [f64]) {
        let c = self.an.cols[self.an.col_start[comp] as usize] as usize;
        let (mut h, mut rhs) = (sys.m_diag[c], sys.f_nc[c]);
        for &k in &self.an.rows_sorted[self.an.row_range(comp)] {
            let r = &sys.rows[k as usize];
            for e in 0..r.len as usize {
                let w = r.val[e] / r.alpha;
                h += w * r.val[e];
                rhs += w * r.b_hat;
            }
        }
        xdot[c] = rhs / h;
    }

    /// Component `comp` of `nc ≥ 2` columns and its twins, by the method of
    /// [`dispatch::plan`].
    fn solve_component<const C: usize>(
        &mut self,
        reuse: bool,
        comp: usize,
        nc: usize,
        sys: Sys<C>,
        xdot: &mut [f64],
        stats: &mut SolveStats,
    ) -> Result<(), KktError> {
        let an = &self.an;
        let (cols, comp_rows) = (an.col_range(comp), &an.rows_sorted[an.row_range(comp)]);
        let plan = dispatch::plan(
            &self.settings,
            nc,
            || an.is_triples(cols.start, cols.end),
            || {
                comp_rows
                    .iter()
                    .fold((f64::INFINITY, 0.0f64), |(lo, hi), &k| {
                        let a = sys.rows[k as usize].alpha;
                        (lo.min(a), hi.max(a))
                    })
            },
        );
        // 4. Components with the same H (e.g. the x, y, z systems of the paper's swarm):
        // factor once, solve one right-hand side per twin.
        let shifts = self.settings.twin_shifts;
        self.twins.gather(
            reuse,
            &self.an,
            comp,
            shifts,
            sys.m_diag,
            sys.rows,
            &mut self.done,
            &mut self.group,
        );
        let g = self.group.len();
        stats.twin_components += g - 1;
        if plan.cg {
            match self
                .cg
                .solve_group(&mut self.an, &self.settings, &self.group, sys, xdot)
            {
                Ok(run) => {
                    stats.cg_components += g;
                    stats.cg_iterations += run.iterations;
                    stats.sgs_components += run.sgs_components;
                    if cg::renumbers(&self.settings, nc) {
                        stats.reordered_components += g;
                    }
                    for &t in &self.group {
                        self.comp_cg[t as usize] = true;
                    }
                    return Ok(());
                }
                // CG stalled: fall back to the exact factorization below.
                Err(KktError::NotConverged { .. })
                    if self.settings.large_method == LargeMethod::Direct =>
                {
                    stats.cg_fallbacks += 1;
                }
                Err(e) => return Err(e),
            }
        }
        self.factor(plan.factor, reuse, comp, nc, sys, stats)?;
        self.solve_group(plan.factor, comp, nc, sys, xdot);
        Ok(())
    }

    /// Factors component `comp` (`nc` columns) by `f`, or finds its stored factor with
    /// `reuse`; counts its group in `stats`.
    fn factor<const C: usize>(
        &mut self,
        f: Factor,
        reuse: bool,
        comp: usize,
        nc: usize,
        sys: Sys<C>,
        stats: &mut SolveStats,
    ) -> Result<(), KktError> {
        let (an, g) = (&self.an, self.group.len());
        match f {
            Factor::Block => {
                stats.block_components += g;
                self.block.factor(an, comp, sys.m_diag, sys.rows)?;
            }
            Factor::BlockList => {
                stats.block_components += g;
                stats.block_list_components += g;
                stats.block_list_nnz += self.block_list.factor(an, comp, sys.m_diag, sys.rows)?;
            }
            Factor::Small => {
                stats.dense_components += g;
                if reuse && self.small.has(comp) {
                    stats.reused_factors += g;
                } else {
                    self.small.factor(an, comp, sys.m_diag, sys.rows)?;
                    self.small.pack(comp, nc);
                }
            }
            Factor::List => {
                stats.sparse_components += g;
                if reuse && self.list.has(comp) {
                    stats.reused_factors += g;
                } else {
                    stats.sparse_factor_nnz += self.list.factor(an, comp, sys.m_diag, sys.rows)?;
                    self.list.pack(comp);
                }
            }
        }
        Ok(())
    }

    /// `ẋ` of every component of the group from the factor of `comp` (`nc` columns) made by
    /// `f`: one right-hand side per twin; on the small path up to four interleaved, one pass
    /// over the packed factor for all of them.
    fn solve_group<const C: usize>(
        &mut self,
        f: Factor,
        comp: usize,
        nc: usize,
        sys: Sys<C>,
        xdot: &mut [f64],
    ) {
        let (an, rhs) = (&self.an, &mut self.rhs);
        if f == Factor::Small {
            for chunk in self.group.chunks(4) {
                let kk = chunk.len();
                rhs.clear();
                rhs.resize(nc * kk, 0.0);
                for (g, &t) in chunk.iter().enumerate() {
                    an.assemble_rhs(t as usize, sys.f_nc, sys.rows, rhs, kk, g);
                }
                self.small.solve_stored(comp, nc, rhs);
                for (g, &t) in chunk.iter().enumerate() {
                    let t0 = an.col_start[t as usize] as usize;
                    for (i, &c) in an.cols[t0..t0 + nc].iter().enumerate() {
                        xdot[c as usize] = rhs[i * kk + g];
                    }
                }
            }
            return;
        }
        for &t in &self.group {
            rhs.clear();
            rhs.resize(nc, 0.0);
            an.assemble_rhs(t as usize, sys.f_nc, sys.rows, rhs, 1, 0);
            match f {
                Factor::Block => self.block.solve(nc / 3, rhs),
                Factor::BlockList => self.block_list.solve(rhs),
                _ => self.list.solve_stored(comp, nc, rhs),
            }
            let t0 = an.col_start[t as usize] as usize;
            for (i, &c) in an.cols[t0..t0 + nc].iter().enumerate() {
                xdot[c as usize] = rhs[i];
            }
        }
    }
}
