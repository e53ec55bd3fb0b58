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
//!    (more than [`KktSolver::block_min`] columns: 3 drones by default) a **block** bitmask LDLᵀ over drone nodes:
//!    one `u128` mask per node, minimum degree over nodes, dense 3×3 blocks (block Cholesky:
//!    3×3 pivots, `W = H_ik C⁻ᵀ`), 27-flop kernels instead of scalar entries (measured at
//!    N = 80 in safe mode, one 240-column component: 1.55 ms → 0.13 ms per control step);
//!    a triple component of more than [`KktSolver::block_dense_max`] (128) drones, wherever the
//!    dispatch below would factor it (mixed priorities, or a CG fallback), a **block list**
//!    LDLᵀ (`KktSolver::factor_block_list`): the list LDLᵀ below over drone nodes with 3×3
//!    blocks (node adjacency lists, each off-diagonal block stored once, lazy-heap minimum
//!    degree over nodes, `chol3` pivots, Schur update `H_ij −= W_i W_jᵀ` through a scatter
//!    map; measured on `configs/table1-safe.toml`, control step mean, min of 3 runs, at
//!    N = 160: 2.2 ms → 0.56 ms, at N = 320: 54 ms → 6.3 ms); up to
//!    [`KktSolver::dense_max`] (≤ 128) columns a direct sparse LDLᵀ whose pattern is one `u128` bitmask per column, pivoting in
//!    minimum-degree order (cost Σ deg² on the tree-like graphs of a swarm, not n³); larger
//!    components up to [`KktSolver::direct_max`] (default 256), and any component whose rows
//!    mix priorities (α spread > [`KktSolver::cg_alpha_spread`]: CG stalls on them), a sparse
//!    LDLᵀ on adjacency lists (minimum degree by a lazy heap, fill added as it appears through
//!    a scatter map): exact; the rest preconditioned CG ([`LargeMethod::Cg`] sends every
//!    large component there) to a relative residual of [`KktSolver::cg_tol`], falling back to
//!    the list LDLᵀ if it stalls. The preconditioner ([`KktSolver::cg_precond`]) is symmetric
//!    Gauss–Seidel applied by Eisenstat's trick where the component's `H` is a diagonal plus
//!    Laplacian edges (the paper's rows: half the iterations of Jacobi, each costing about
//!    1.4 products), Jacobi where it holds other rows.
//!    CG applies `H` matrix-free from a compact copy of the component, built in one pass over
//!    the rows for all twins together with their right-hand sides: masses plus one-entry
//!    rows as a diagonal, rows `v ẋ_i − v ẋ_j` as Laplacian edges of weight `v²/α` (the
//!    paper's pair rows) kept as adjacency lists, so that each node gathers its neighbours
//!    (4 bytes per edge end when all weights are equal, as in the paper, else 12), other rows
//!    in CSR. Components of [`KktSolver::reorder_min`] columns or more are first renumbered
//!    breadth first, so that neighbours sit near each other in memory. CG starts from the `ẋ` handed in
//!    (the previous tick's, [`KktSolver::warm_start`]) when that beats the Jacobi guess.
//!    (On the dense 3-D clusters of a crowded swarm the fill of the list LDLᵀ explodes, which
//!    is why CG takes the large single-priority components.)
//! 4. before solving a component, looks for **twins**: components whose columns are its own
//!    shifted by `s ∈ 1..=`[`KktSolver::twin_shifts`] with equal masses, and whose rows are its
//!    rows shifted by `s` with equal α and values equal up to one sign per row. Their `H` is
//!    then bit-for-bit the same (a row's contribution `a aᵀ/α` ignores its sign), so one
//!    factorization serves all of them and only the right-hand sides `f + Aᵀ D⁻¹ b̂` differ;
//!    on the small-component path their right-hand sides are interleaved and solved in one
//!    pass over the packed factor, on the CG path the twins run side by side (up to four
//!    right-hand sides interleaved, one pass over the rows per iteration for all of them;
//!    three twins run in four lanes, one idle, and where the CPU has AVX2 a node's four lanes
//!    are one vector operation, with the scalar loops' bits: [`KktSolver::simd`]).
//!    In the paper's swarm (same pairs on x, y, z, coefficients ±1, one α, M = m on each
//!    axis) every x component has a y and a z twin; anything else (per-axis α or masses,
//!    safe-mode rows spanning axes) fails the O(nnz) check and is solved on its own,
//! 5. recovers `λ_k = (a_k · ẋ − b̂_k) / α_k` row by row.
//!
//! [`KktSolver::control_force`] then gives `f_c = −Aᵀλ` per component: from the rows of the
//! directly solved ones, from `M ẋ − f_nc` for those CG solved (their rows are not read again).
//!
//! Between calls ([`KktSolver::reuse_factors`]): when the rows (all but `b̂`), the masses and the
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

use nalgebra::{DMatrix, DVector};

/// Most nonzeros one [`Row`] can hold.
pub const MAX_ROW_NNZ: usize = 6;

/// One active row `a · ẋ = b̂` of eq. 12 with its own regularization `α` (the `α_k` on the
/// diagonal of the lower-right block; the paper uses one α for every row).
///
/// `C` is the row's capacity: a [`Row`] holds up to [`MAX_ROW_NNZ`] entries (96 bytes), a
/// [`PairRow`] up to two (48 bytes). The solver reads slices of either kind, with the same
/// arithmetic; the smaller one halves the memory its passes stream through when every row is a
/// tracking, collision or obstacle row, as in the paper's swarm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row<const C: usize = MAX_ROW_NNZ> {
    /// Number of used entries in `col`/`val` (at most `C`).
    pub len: u8,
    pub col: [u32; C],
    pub val: [f64; C],
    /// Right-hand side `b̂` (eq. 9: `b` plus the Baumgarte correction).
    pub b_hat: f64,
    /// Regularization α_k > 0 of this row (eq. 12).
    pub alpha: f64,
}

/// A row of at most two entries: `v ẋ_col = b̂` or `v ẋ_i − v ẋ_j = b̂` (the paper's rows).
pub type PairRow = Row<2>;

impl<const C: usize> Row<C> {
    /// A row from `(column, value)` entries; repeated columns are summed. At most `C`
    /// distinct columns.
    pub fn new(entries: &[(usize, f64)], b_hat: f64, alpha: f64) -> Result<Self, KktError> {
        let mut row = Row {
            len: 0,
            col: [0; C],
            val: [0.0; C],
            b_hat,
            alpha,
        };
        for &(c, v) in entries {
            let c32 = u32::try_from(c).map_err(|_| KktError::ColumnTooLarge { col: c })?;
            let n = row.len as usize;
            if let Some(k) = row.col[..n].iter().position(|&x| x == c32) {
                row.val[k] += v;
            } else {
                if n == C {
                    return Err(KktError::TooManyEntries {
                        max: C,
                        got: entries.len(),
                    });
                }
                row.col[n] = c32;
                row.val[n] = v;
                row.len += 1;
            }
        }
        Ok(row)
    }

    /// `v ẋ_col = b̂`: one column (a tracking row of the swarm).
    #[inline]
    pub fn single(col: u32, v: f64, b_hat: f64, alpha: f64) -> Self {
        let mut r = Row {
            len: 1,
            col: [0; C],
            val: [0.0; C],
            b_hat,
            alpha,
        };
        r.col[0] = col;
        r.val[0] = v;
        r
    }

    /// `v ẋ_i − v ẋ_j = b̂`: a pair row (a collision row of the swarm). `i ≠ j` is the caller's
    /// promise (use [`Row::new`] to merge).
    #[inline]
    pub fn pair(i: u32, j: u32, v: f64, b_hat: f64, alpha: f64) -> Self {
        const { assert!(C >= 2, "a pair row needs room for two entries") };
        let mut r = Self::single(i, v, b_hat, alpha);
        r.len = 2;
        r.col[1] = j;
        r.val[1] = -v;
        r
    }

    /// The used entries as `(column, value)`.
    pub fn entries(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        let n = (self.len as usize).min(C);
        self.col[..n]
            .iter()
            .zip(&self.val[..n])
            .map(|(&c, &v)| (c as usize, v))
    }

    /// `a · x` (columns must be in range of `x`).
    #[inline]
    fn dot(&self, x: &[f64]) -> f64 {
        let n = self.len as usize;
        let mut s = 0.0;
        for (&c, &v) in self.col[..n].iter().zip(&self.val[..n]) {
            s += v * x[c as usize];
        }
        s
    }
}

impl From<PairRow> for Row {
    fn from(r: PairRow) -> Row {
        let mut w = Row::single(r.col[0], r.val[0], r.b_hat, r.alpha);
        w.len = r.len;
        w.col[1] = r.col[1];
        w.val[1] = r.val[1];
        w
    }
}

/// What can go wrong in a KKT solve.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KktError {
    #[error("a row has more than {max} distinct columns ({got} entries given)")]
    TooManyEntries { max: usize, got: usize },
    #[error("column {col} does not fit in u32")]
    ColumnTooLarge { col: usize },
    #[error("`{what}` has length {got}, expected {expected}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("row {row}: column {col} out of range (n = {n})")]
    ColumnOutOfRange { row: usize, col: usize, n: usize },
    #[error("row {row}: len {len} > {max}, the row's capacity")]
    BadRowLen { row: usize, len: usize, max: usize },
    #[error("column {col}: mass {value} must be finite and > 0")]
    BadMass { col: usize, value: f64 },
    #[error("row {row}: alpha {value} must be finite and > 0")]
    BadAlpha { row: usize, value: f64 },
    #[error("non-finite value in `{what}` at index {index}")]
    NonFinite { what: &'static str, index: usize },
    #[error("component {component}: Cholesky pivot {pivot} not positive (ill-conditioned rows)")]
    NotPositiveDefinite { component: usize, pivot: f64 },
    #[error("component {component}: CG stopped at relative residual {residual:e} after {iterations} iterations")]
    NotConverged {
        component: usize,
        iterations: usize,
        residual: f64,
    },
}

/// Counters of one [`KktSolver::solve`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SolveStats {
    /// Connected components that carry at least one row.
    pub components: usize,
    /// Columns of the largest such component.
    pub largest_component: usize,
    /// Columns touched by no row (`ẋ = f/m`).
    pub free_columns: usize,
    /// Components solved by the direct small-component LDLᵀ (2 ≤ size ≤ dense_max).
    pub dense_components: usize,
    /// Components solved by CG.
    pub cg_components: usize,
    /// CG iterations summed over the CG groups (twins solved side by side count once).
    pub cg_iterations: usize,
    /// CG components renumbered breadth first ([`KktSolver::reorder_min`]).
    pub reordered_components: usize,
    /// CG components preconditioned by symmetric Gauss–Seidel ([`KktSolver::cg_precond`]);
    /// the other CG components ran Jacobi.
    pub sgs_components: usize,
    /// Components solved by the list sparse LDLᵀ (size > dense_max, [`LargeMethod::Direct`]).
    pub sparse_components: usize,
    /// Off-diagonal entries of `L` summed over the sparse components that were factored.
    pub sparse_factor_nnz: usize,
    /// CG groups that did not converge and were solved by the list LDLᵀ instead.
    pub cg_fallbacks: usize,
    /// Components that reused the factorization of an identical one (counted also in
    /// `dense_components` / `sparse_components`).
    pub twin_components: usize,
    /// Components of complete drone triples solved by the block bitmask LDLᵀ over nodes
    /// (3×3 blocks; safe mode), counted in neither `dense_components` nor `sparse_components`;
    /// includes `block_list_components`.
    pub block_components: usize,
    /// Of `block_components`, those above [`KktSolver::block_dense_max`] drones, solved by the
    /// block LDLᵀ on node adjacency lists (`KktSolver::factor_block_list`).
    pub block_list_components: usize,
    /// Off-diagonal 3×3 blocks of `L` summed over the block-list components that were factored.
    pub block_list_nnz: usize,
    /// The structure equalled the last call's ([`KktSolver::reuse_factors`]): components were
    /// not recomputed, and small and list-LDLᵀ components solved with their stored factors.
    pub reused_structure: bool,
    /// Small or list-LDLᵀ components solved with a stored factor (counted also in
    /// `dense_components` / `sparse_components`).
    pub reused_factors: usize,
}

/// How components larger than [`KktSolver::dense_max`] are solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LargeMethod {
    /// Sparse LDLᵀ in minimum-degree order (exact; the default).
    #[default]
    Direct,
    /// Preconditioned CG ([`KktSolver::cg_precond`]) to [`KktSolver::cg_tol`].
    Cg,
}

/// Preconditioner of CG ([`KktSolver::cg_precond`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CgPrecond {
    /// `diag(H)⁻¹`.
    Jacobi,
    /// Symmetric Gauss–Seidel `M = (D + E) D⁻¹ (D + Eᵀ)` (`H = E + D + Eᵀ`, `E` strictly
    /// lower), applied by Eisenstat's trick: CG runs on `(D + E)⁻¹ H (D + Eᵀ)⁻¹`, whose product
    /// is one backward and one forward sweep over half the edges each: the loads of one `H p`.
    /// Components whose compact `H` holds only a diagonal and Laplacian edges (the paper's
    /// rows); the others run Jacobi. The default.
    #[default]
    SymmetricGaussSeidel,
}

/// Solution of eq. 12.
#[derive(Clone, Debug, PartialEq)]
pub struct KktSolution {
    pub xdot: DVector<f64>,
    pub lambda: DVector<f64>,
}

const NONE: u32 = u32::MAX;

/// Pattern of one column in the small-component LDLᵀ: one bit per local column.
type Mask = u128;
/// Largest component the bitmask LDLᵀ takes.
const MASK_BITS: usize = Mask::BITS as usize;
/// One 3×3 block of `H` (or of the block factor), row-major: `b[3a + c] = H[3i + a][3j + c]`.
type Block = [f64; 9];
/// Cholesky factor `C` of a 3×3 pivot block, lower triangle row by row with the diagonal
/// stored inverted: `[1/c00, c10, 1/c11, c20, c21, 1/c22]`.
type Chol3 = [f64; 6];
/// Default [`KktSolver::block_min`]: triple components above this many columns (from three
/// drones on) take the block LDLᵀ. Measured with `cargo bench --bench kkt -- kkt_block`: the
/// block path wins from 4 drones per component (0.12 vs 0.15 ms per 240-drone solve) and
/// ties the scalar bitmask LDLᵀ within noise at 2.
pub const BLOCK_MIN_COLS: usize = 6;
/// Default [`KktSolver::reorder_min`]: CG components from this many columns on are renumbered
/// breadth first. There a four-lane vector (32 bytes per node) outgrows the 64 KB L1 cache.
/// Measured on the snapshots' graphs (four lanes, one product): no change at 1000 nodes,
/// 0.39 → 0.27 ms at 10 000; the Table I flights at N = 1000 and 3000 did not tell 500 from
/// 2048 from never within the machine's noise.
pub const REORDER_MIN_COLS: usize = 2048;

/// The settings that decide how a structure is split and factored (for
/// [`KktSolver::reuse_factors`]: a changed setting means a fresh analysis).
#[derive(Clone, Copy, Debug, PartialEq)]
struct SettingsKey {
    dense_max: usize,
    large_method: LargeMethod,
    direct_max: usize,
    cg_alpha_spread: f64,
    twin_shifts: usize,
    block_min: usize,
    block_dense_max: usize,
    reorder_min: usize,
}

/// Reusable workspace of the fast diagonal-M solve. See the module doc.
#[derive(Clone, Debug)]
pub struct KktSolver {
    /// Largest component solved by the bitmask LDLᵀ (at most 128, the mask width; default 128);
    /// larger ones go to [`KktSolver::large_method`].
    pub dense_max: usize,
    /// Relative residual `‖f − H ẋ‖ / ‖f‖` at which CG stops (default 1e-11). Enough for `ẋ` and
    /// for the control when the constraint force of CG columns is taken from `M ẋ − f_nc`
    /// ([`KktSolver::control_force`]): both then equal the dense solve to
    /// ~2e-11 on the benchmark swarms (tests/bench_equality.rs); from `λ` the control needed 1e-14.
    pub cg_tol: f64,
    /// CG gives up after `cg_max_iter_factor · size + 100` iterations.
    pub cg_max_iter_factor: usize,
    /// Method for components larger than `dense_max`.
    pub large_method: LargeMethod,
    /// With [`LargeMethod::Direct`], components above this many columns still use CG: on the
    /// dense 3-D clusters of a crowded swarm the fill of a direct factorization grows much faster
    /// than the nonzeros (measured on the Table I set-up: 216 ms vs 4.9 ms per step at N = 1000;
    /// and between 129 and 256 columns CG with x/y/z side by side beats the list LDLᵀ).
    /// Default 256.
    pub direct_max: usize,
    /// Components above `direct_max` whose rows' α span more than this factor (rows of several
    /// priorities, safe mode) are factored exactly instead of by CG. Default 10.
    pub cg_alpha_spread: f64,
    /// Column shifts `1..=twin_shifts` tried when looking for a component with the same `H`
    /// (0 disables the reuse). 3 covers the x/y/z systems of a drone's 4-column block.
    pub twin_shifts: usize,
    /// CG starts from the `ẋ` handed in (the previous tick's solution in a control loop) where
    /// that beats the Jacobi guess. Default `true`; benchmarks that replay one snapshot again and
    /// again switch it off, or every repeat after the first would start at the answer.
    pub warm_start: bool,
    /// CG components of at least this many columns are renumbered breadth first before CG
    /// (`KktSolver::reorder_breadth_first`), so that `H p` reads neighbours from nearby
    /// memory; smaller ones keep the analysis order (their vectors stay in cache anyway).
    /// The order depends only on the rows, so a reused structure gives the same bits.
    /// Default [`REORDER_MIN_COLS`]; `usize::MAX` disables it.
    pub reorder_min: usize,
    /// CG runs its four-lane kernels (three twins and an idle lane, or four twins) as AVX2
    /// vectors where the CPU has AVX2 (detected at run time). Default `true`. The results are
    /// bit for bit those of the scalar loops (the same IEEE operations in the same order, no
    /// FMA); `false` runs the scalar loops.
    pub simd: bool,
    /// Preconditioner of CG. Default [`CgPrecond::SymmetricGaussSeidel`]: on the
    /// benchmark snapshots it halves the iterations of Jacobi (N = 1000: 44 → 22,
    /// N = 10 000: 66 → 30) for about 1.4 times the cost per iteration (the sweeps read what
    /// one product reads, but each node waits on values just computed).
    pub cg_precond: CgPrecond,
    /// Components of complete drone triples (see `KktSolver::factor_block`) with more than
    /// this many columns take a block LDLᵀ over nodes (bitmask up to
    /// [`KktSolver::block_dense_max`] nodes, lists above) before any scalar path; `usize::MAX`
    /// disables both. Default [`BLOCK_MIN_COLS`].
    pub block_min: usize,
    /// Triple components of at most this many drones (at most 128, the mask width; default 128)
    /// take the bitmask block LDLᵀ (`KktSolver::factor_block`); larger ones the block LDLᵀ on
    /// node adjacency lists (`KktSolver::factor_block_list`) wherever the scalar dispatch
    /// would factor them (CG keeps the large single-priority ones). Tests force the list path
    /// with 1.
    pub block_dense_max: usize,
    /// Reuse the last call's components and small-component factors when the rows' structure
    /// (columns, values, α; not `b̂`), the masses and the settings are those of the last call:
    /// `H` then is bit for bit the same, so only the right-hand sides are formed and solved.
    /// In the paper's law the rows' values are ±1 and one α, so `H` depends on the active set
    /// alone (Table I set-up, N = 80: the active set of 81 % of the ticks equals the last
    /// one's). Default `true`; the answer is bit for bit that of a fresh factorization.
    pub reuse_factors: bool,
    /// Systems with more rows than this are never stored for reuse (default 16 384, 1.5 MB):
    /// large active sets hardly repeat (Table I set-up: 8 % of the ticks at N = 1000) and a
    /// copy of the rows per tick would cost time and memory (250 000 rows at N = 10 000).
    pub reuse_max_rows: usize,
    /// Structure of the last call (rows, masses, settings) for `reuse_factors`: the rows as
    /// words ([`push_structure`]), about half the bytes of the rows themselves.
    prev_struct: Vec<u64>,
    prev_m: Vec<f64>,
    prev_settings: Option<SettingsKey>,
    /// Packed small-component factors: per component its first step and first entry in the
    /// step arrays (`NONE`: not packed); per step the pivot's local column, `D`, and the end of
    /// its `L` entries (local row, value) in `sf_idx`/`sf_val`.
    sf_comp: Vec<(u32, u32)>,
    sf_k: Vec<u8>,
    sf_piv: Vec<f64>,
    sf_end: Vec<u32>,
    sf_idx: Vec<u8>,
    sf_val: Vec<f64>,
    /// Stored list-LDLᵀ factors (components above `dense_max`), the same way: per component its
    /// first step in `ss_order`/`ss_piv` and its first entry in `ss_start` (`NONE`: not stored);
    /// `ss_start` holds per component `nc + 1` absolute offsets into `ss_idx`/`ss_val`.
    ss_comp: Vec<(u32, u32)>,
    ss_order: Vec<u32>,
    ss_piv: Vec<f64>,
    ss_start: Vec<u32>,
    ss_idx: Vec<u32>,
    ss_val: Vec<f64>,
    /// Twins found by the last analysis: component `c`'s are `tw_list[tw_span[c].0..tw_span[c].1]`.
    tw_span: Vec<(u32, u32)>,
    tw_list: Vec<u32>,
    parent: Vec<u32>,
    comp_of_col: Vec<u32>,
    local: Vec<u32>,
    col_start: Vec<u32>,
    cols: Vec<u32>,
    row_start: Vec<u32>,
    rows_sorted: Vec<u32>,
    row_comp: Vec<u32>,
    cursor: Vec<u32>,
    dense: Vec<f64>,
    dense_rhs: Vec<f64>,
    adj: Vec<Mask>,
    order: Vec<u8>,
    lmask: Vec<Mask>,
    piv: Vec<f64>,
    cg_x: Vec<f64>,
    cg_d0: Vec<f64>,
    lc_start: Vec<u32>,
    lc_col: Vec<u32>,
    lc_val: Vec<f64>,
    lc_ia: Vec<f64>,
    lc_edge: Vec<[u32; 2]>,
    lc_w: Vec<f64>,
    /// The edges as adjacency lists (CSR) for [`CompactH::apply`]: node `i`'s neighbours are
    /// `lc_nb[lc_nb_start[i]..lc_nb_start[i + 1]]`, their weights (only when they differ)
    /// `lc_nb_w[..]` likewise.
    lc_nb_start: Vec<u32>,
    /// With the lists split ([`KktSolver::build_adjacency`]): node `i`'s lower neighbours
    /// (`j < i`) are `lc_nb[lc_nb_start[i]..lc_nb_mid[i]]`, its upper ones the rest.
    lc_nb_mid: Vec<u32>,
    lc_nb: Vec<u32>,
    lc_nb_w: Vec<f64>,
    lc_cursor: Vec<u32>,
    /// Breadth-first order of a large CG component ([`KktSolver::reorder_min`]): new label →
    /// old, old → new, and scratch for the columns being permuted.
    lc_order: Vec<u32>,
    lc_label: Vec<u32>,
    lc_cols: Vec<u32>,
    /// Twin candidates of the component being solved (component, column shift) and whether
    /// each passed ([`KktSolver::find_twins`]).
    tw_cand: Vec<(u32, u32)>,
    tw_ok: Vec<bool>,
    cg_r: Vec<f64>,
    cg_z: Vec<f64>,
    cg_p: Vec<f64>,
    cg_q: Vec<f64>,
    cg_inv_diag: Vec<f64>,
    /// `diag(H)` and two sweep vectors of the symmetric Gauss–Seidel CG.
    cg_diag: Vec<f64>,
    cg_t: Vec<f64>,
    cg_u: Vec<f64>,
    cg_rhs: Vec<f64>,
    done: Vec<bool>,
    group: Vec<u32>,
    sp_adj: Vec<Vec<(u32, f64)>>,
    sp_diag: Vec<f64>,
    sp_nb: Vec<(u32, f64)>,
    sp_pos: Vec<u32>,
    sp_heap: std::collections::BinaryHeap<std::cmp::Reverse<(u32, u32)>>,
    sp_elim: Vec<bool>,
    sp_order: Vec<u32>,
    l_start: Vec<u32>,
    l_idx: Vec<u32>,
    l_val: Vec<f64>,
    blk: Vec<Block>,
    bchol: Vec<Chol3>,
    brank: Vec<u8>,
    mindeg: MinDegree,
    /// Per component of the last solve: solved by CG.
    comp_cg: Vec<bool>,
    bpanel: Vec<[[f64; 4]; 3]>,
    bpnode: Vec<usize>,
    bl_adj: Vec<Vec<u32>>,
    bl_slot: Vec<Vec<u32>>,
    bl_kslot: Vec<u32>,
    bl_pool: Vec<Block>,
    bl_diag: Vec<Block>,
    bl_ids: Vec<u32>,
    bl_w: Vec<Block>,
    bl_order: Vec<u32>,
    bl_chol: Vec<Chol3>,
    bl_start: Vec<u32>,
    bl_idx: Vec<u32>,
    bl_val: Vec<Block>,
}

impl Default for KktSolver {
    fn default() -> Self {
        Self::new()
    }
}

impl KktSolver {
    pub fn new() -> Self {
        Self {
            dense_max: MASK_BITS,
            cg_tol: 1e-11,
            cg_max_iter_factor: 20,
            large_method: LargeMethod::Direct,
            direct_max: 256,
            cg_alpha_spread: 10.0,
            twin_shifts: 3,
            reorder_min: REORDER_MIN_COLS,
            warm_start: true,
            simd: true,
            cg_precond: CgPrecond::default(),
            block_min: BLOCK_MIN_COLS,
            reuse_factors: true,
            reuse_max_rows: 16_384,
            prev_struct: Vec::new(),
            prev_m: Vec::new(),
            prev_settings: None,
            sf_comp: Vec::new(),
            sf_k: Vec::new(),
            sf_piv: Vec::new(),
            sf_end: Vec::new(),
            sf_idx: Vec::new(),
            sf_val: Vec::new(),
            ss_comp: Vec::new(),
            ss_order: Vec::new(),
            ss_piv: Vec::new(),
            ss_start: Vec::new(),
            ss_idx: Vec::new(),
            ss_val: Vec::new(),
            tw_span: Vec::new(),
            tw_list: Vec::new(),
            parent: Vec::new(),
            comp_of_col: Vec::new(),
            local: Vec::new(),
            col_start: Vec::new(),
            cols: Vec::new(),
            row_start: Vec::new(),
            rows_sorted: Vec::new(),
            row_comp: Vec::new(),
            cursor: Vec::new(),
            dense: Vec::new(),
            dense_rhs: Vec::new(),
            adj: Vec::new(),
            order: Vec::new(),
            lmask: Vec::new(),
            piv: Vec::new(),
            cg_x: Vec::new(),
            cg_d0: Vec::new(),
            lc_start: Vec::new(),
            lc_col: Vec::new(),
            lc_val: Vec::new(),
            lc_ia: Vec::new(),
            lc_edge: Vec::new(),
            lc_w: Vec::new(),
            lc_nb_start: Vec::new(),
            lc_nb_mid: Vec::new(),
            lc_nb: Vec::new(),
            lc_nb_w: Vec::new(),
            lc_cursor: Vec::new(),
            lc_order: Vec::new(),
            lc_label: Vec::new(),
            lc_cols: Vec::new(),
            tw_cand: Vec::new(),
            tw_ok: Vec::new(),
            cg_r: Vec::new(),
            cg_z: Vec::new(),
            cg_p: Vec::new(),
            cg_q: Vec::new(),
            cg_inv_diag: Vec::new(),
            cg_diag: Vec::new(),
            cg_t: Vec::new(),
            cg_u: Vec::new(),
            cg_rhs: Vec::new(),
            done: Vec::new(),
            group: Vec::new(),
            sp_adj: Vec::new(),
            sp_diag: Vec::new(),
            sp_nb: Vec::new(),
            sp_pos: Vec::new(),
            sp_heap: std::collections::BinaryHeap::new(),
            sp_elim: Vec::new(),
            sp_order: Vec::new(),
            l_start: Vec::new(),
            l_idx: Vec::new(),
            l_val: Vec::new(),
            blk: Vec::new(),
            bchol: Vec::new(),
            brank: Vec::new(),
            mindeg: MinDegree::default(),
            comp_cg: Vec::new(),
            bpanel: Vec::new(),
            bpnode: Vec::new(),
            block_dense_max: MASK_BITS,
            bl_adj: Vec::new(),
            bl_slot: Vec::new(),
            bl_kslot: Vec::new(),
            bl_pool: Vec::new(),
            bl_diag: Vec::new(),
            bl_ids: Vec::new(),
            bl_w: Vec::new(),
            bl_order: Vec::new(),
            bl_chol: Vec::new(),
            bl_start: Vec::new(),
            bl_idx: Vec::new(),
            bl_val: Vec::new(),
        }
    }

    /// Same solver with another bitmask/large threshold, clamped to `1..=128` (tests force the
    /// large-component path with 1).
    pub fn with_dense_max(mut self, dense_max: usize) -> Self {
        self.dense_max = dense_max.clamp(1, MASK_BITS);
        self
    }

    /// Same solver with another largest component for the list LDLᵀ ([`KktSolver::direct_max`]).
    pub fn with_direct_max(mut self, direct_max: usize) -> Self {
        self.direct_max = direct_max;
        self
    }

    /// Same solver with another method for components above `dense_max`.
    pub fn with_large_method(mut self, m: LargeMethod) -> Self {
        self.large_method = m;
        self
    }

    /// Same solver with another smallest triple component for the block LDLᵀ
    /// ([`KktSolver::block_min`]; `usize::MAX` disables the block path).
    pub fn with_block_min(mut self, block_min: usize) -> Self {
        self.block_min = block_min;
        self
    }

    /// Same solver with another largest triple component (in drones) for the bitmask block
    /// LDLᵀ ([`KktSolver::block_dense_max`]), clamped to `1..=128`; larger triple components
    /// take the list block LDLᵀ (tests force it with 1).
    pub fn with_block_dense_max(mut self, nodes: usize) -> Self {
        self.block_dense_max = nodes.clamp(1, MASK_BITS);
        self
    }

    /// Same solver with another [`KktSolver::cg_precond`].
    pub fn with_cg_precond(mut self, p: CgPrecond) -> Self {
        self.cg_precond = p;
        self
    }

    /// Same solver with another [`KktSolver::reorder_min`] (0: renumber every CG component).
    pub fn with_reorder_min(mut self, cols: usize) -> Self {
        self.reorder_min = cols;
        self
    }

    /// Same solver with another twin search width (0: never reuse a factorization).
    pub fn with_twin_shifts(mut self, s: usize) -> Self {
        self.twin_shifts = s;
        self
    }

    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        // Path halving.
        while parent[x as usize] != x {
            let g = parent[parent[x as usize] as usize];
            parent[x as usize] = g;
            x = g;
        }
        x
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
        let n = self.comp_of_col.len();
        for (what, got, expected) in [
            ("m_diag", m_diag.len(), n),
            ("f_nc", f_nc.len(), n),
            ("xdot", xdot.len(), n),
            ("out", out.len(), n),
            ("rows", rows.len(), self.row_comp.len()),
            ("lambda", lambda.len(), self.row_comp.len()),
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
                let (c0, c1) = (self.col_start[comp], self.col_start[comp + 1]);
                for &c in &self.cols[c0 as usize..c1 as usize] {
                    let c = c as usize;
                    out[c] = m_diag[c] * xdot[c] - f_nc[c];
                }
            } else {
                let (r0, r1) = (self.row_start[comp], self.row_start[comp + 1]);
                for &k in &self.rows_sorted[r0 as usize..r1 as usize] {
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
        let settings = self.settings_key();
        let reuse_on = self.reuse_factors && rows.len() <= self.reuse_max_rows;
        // Masses equal to the stored (validated) ones need no check; then the first row (and its
        // word offset) that differs from the stored structure, `None`: all equal, `H` is the
        // last call's.
        let masses_known =
            reuse_on && self.prev_settings == Some(settings) && self.same_masses(m_diag);
        let differs = if masses_known {
            first_difference(&self.prev_struct, rows)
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
            self.store_structure(m_diag, rows, settings, reuse_on, k, word);
        }
        let mut stats = SolveStats {
            reused_structure: reuse,
            ..Default::default()
        };
        let ncomp = if reuse {
            for c in 0..n {
                if self.comp_of_col[c] == NONE {
                    xdot[c] = f_nc[c] / m_diag[c];
                }
            }
            // The stored analysis: `col_start` has one entry per component plus one, `cols`
            // every touched column.
            stats.free_columns = n - self.cols.len();
            self.col_start.len() - 1
        } else {
            let ncomp = self.analyse(m_diag, f_nc, rows, rows_in_analysis, xdot, &mut stats)?;
            self.sf_comp.clear();
            self.sf_comp.resize(ncomp, (NONE, NONE));
            self.tw_span.clear();
            self.tw_span.resize(ncomp, (0, 0));
            self.tw_list.clear();
            self.sf_k.clear();
            self.sf_piv.clear();
            self.sf_end.clear();
            self.sf_idx.clear();
            self.sf_val.clear();
            self.ss_comp.clear();
            self.ss_comp.resize(ncomp, (NONE, NONE));
            self.ss_order.clear();
            self.ss_piv.clear();
            self.ss_start.clear();
            self.ss_idx.clear();
            self.ss_val.clear();
            ncomp
        };

        // 3. Per component.
        stats.components = ncomp;
        if let Err(e) = self.solve_components(reuse, ncomp, m_diag, f_nc, rows, xdot, &mut stats) {
            // A call that stopped part-way leaves stored factors and twins incomplete: the next
            // call analyses afresh.
            self.prev_settings = None;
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
    #[allow(clippy::too_many_arguments)]
    fn solve_components<const C: usize>(
        &mut self,
        reuse: bool,
        ncomp: usize,
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row<C>],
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
            let c0 = self.col_start[comp] as usize;
            let c1 = self.col_start[comp + 1] as usize;
            let r0 = self.row_start[comp] as usize;
            let r1 = self.row_start[comp + 1] as usize;
            let nc = c1 - c0;
            stats.largest_component = stats.largest_component.max(nc);
            if nc == 1 {
                // 3b. Lone column: (m + Σ a²/α) ẋ = f + Σ a b̂/α.
                let c = self.cols[c0] as usize;
                let (mut h, mut rhs) = (m_diag[c], f_nc[c]);
                for &k in &self.rows_sorted[r0..r1] {
                    let r = &rows[k as usize];
                    for e in 0..r.len as usize {
                        let w = r.val[e] / r.alpha;
                        h += w * r.val[e];
                        rhs += w * r.b_hat;
                    }
                }
                xdot[c] = rhs / h;
                continue;
            }
            // Complete drone triples (safe mode: rows span x, y, z of a drone): block LDLᵀ over
            // nodes, ahead of the scalar paths.
            // Up to `block_dense_max` drones the bitmask block LDLᵀ, above it the list block LDLᵀ
            // (unless CG takes the component below).
            let triples = nc > self.block_min && nc >= 2 * 3 && self.is_triples(c0, c1);
            let block = triples && nc <= 3 * self.block_dense_max.min(MASK_BITS);
            let block_list = triples && !block;
            let small = !triples && nc <= self.dense_max.min(MASK_BITS);
            let mut cg =
                !block && !small && (self.large_method == LargeMethod::Cg || nc > self.direct_max);
            if cg && self.large_method == LargeMethod::Direct {
                // Rows of several priorities (safe mode: α spans 10⁶) leave H too ill-conditioned
                // for Jacobi-CG: those components take the exact list LDLᵀ whatever their size.
                let (lo, hi) = self.rows_sorted[r0..r1].iter().fold(
                    (f64::INFINITY, 0.0f64),
                    |(lo, hi), &k| {
                        let a = rows[k as usize].alpha;
                        (lo.min(a), hi.max(a))
                    },
                );
                cg = hi <= self.cg_alpha_spread * lo;
            }
            // 4. Components with the same H (e.g. the x, y, z systems of the paper's swarm):
            // factor once, solve one right-hand side per twin.
            self.group.clear();
            self.group.push(comp as u32);
            if reuse {
                // The same structure has the same twins.
                let (a, b) = self.tw_span[comp];
                for &t in &self.tw_list[a as usize..b as usize] {
                    self.done[t as usize] = true;
                    self.group.push(t);
                }
            } else {
                let first = self.cols[c0] as usize;
                self.tw_cand.clear();
                for s in 1..=self.twin_shifts {
                    let Some(&t) = self.comp_of_col.get(first + s) else {
                        break;
                    };
                    if t != NONE
                        && !self.done[t as usize]
                        && t as usize != comp
                        && self.twin_columns(comp, t as usize, s as u32, m_diag)
                    {
                        self.tw_cand.push((t, s as u32));
                    }
                }
                if !self.tw_cand.is_empty() {
                    self.find_twins(comp, rows);
                }
                for (&(t, _), &ok) in self.tw_cand.iter().zip(&self.tw_ok) {
                    if ok && !self.group.contains(&t) {
                        self.done[t as usize] = true;
                        self.group.push(t);
                    }
                }
                let a = self.tw_list.len() as u32;
                self.tw_list.extend_from_slice(&self.group[1..]);
                self.tw_span[comp] = (a, self.tw_list.len() as u32);
            }
            stats.twin_components += self.group.len() - 1;
            if cg {
                match self.solve_cg_group(m_diag, f_nc, rows, xdot) {
                    Ok(run) => {
                        stats.cg_components += self.group.len();
                        stats.cg_iterations += run.iterations;
                        stats.sgs_components += run.sgs_components;
                        if self.reorders(nc) {
                            stats.reordered_components += self.group.len();
                        }
                        for &t in &self.group {
                            self.comp_cg[t as usize] = true;
                        }
                        continue;
                    }
                    // CG stalled: fall back to the exact factorization below.
                    Err(KktError::NotConverged { .. })
                        if self.large_method == LargeMethod::Direct =>
                    {
                        stats.cg_fallbacks += 1;
                    }
                    Err(e) => return Err(e),
                }
            }
            if block {
                stats.block_components += self.group.len();
                self.factor_block(comp, m_diag, rows)?;
            } else if block_list {
                stats.block_components += self.group.len();
                stats.block_list_components += self.group.len();
                stats.block_list_nnz += self.factor_block_list(comp, m_diag, rows)?;
            } else if small {
                stats.dense_components += self.group.len();
                if reuse && self.sf_comp[comp].0 != NONE {
                    stats.reused_factors += self.group.len();
                } else {
                    self.factor_small(comp, m_diag, rows)?;
                    self.pack_small(comp, nc);
                }
            } else {
                stats.sparse_components += self.group.len();
                if reuse && self.ss_comp[comp].0 != NONE {
                    stats.reused_factors += self.group.len();
                } else {
                    let nnz = self.factor_sparse(comp, m_diag, rows)?;
                    stats.sparse_factor_nnz += nnz;
                    self.pack_sparse(comp);
                }
            }
            if small {
                // A small component and its twins: their right-hand sides interleaved (up to four
                // at a time), one pass over the packed factor for all of them.
                let mut rhs = std::mem::take(&mut self.dense_rhs);
                for chunk in self.group.chunks(4) {
                    let kk = chunk.len();
                    rhs.clear();
                    rhs.resize(nc * kk, 0.0);
                    for (g, &t) in chunk.iter().enumerate() {
                        self.assemble_rhs(t as usize, f_nc, rows, &mut rhs, kk, g);
                    }
                    self.solve_small_stored(comp, nc, &mut rhs);
                    for (g, &t) in chunk.iter().enumerate() {
                        let t0 = self.col_start[t as usize] as usize;
                        for (i, &c) in self.cols[t0..t0 + nc].iter().enumerate() {
                            xdot[c as usize] = rhs[i * kk + g];
                        }
                    }
                }
                self.dense_rhs = rhs;
                continue;
            }
            for g in 0..self.group.len() {
                let t = self.group[g] as usize;
                let mut rhs = std::mem::take(&mut self.dense_rhs);
                rhs.clear();
                rhs.resize(nc, 0.0);
                self.assemble_rhs(t, f_nc, rows, &mut rhs, 1, 0);
                if block {
                    block_solve(
                        &self.blk,
                        nc / 3,
                        &self.order,
                        &self.lmask,
                        &self.bchol,
                        &mut rhs,
                    );
                } else if block_list {
                    block_list_solve(
                        &self.bl_order,
                        &self.bl_chol,
                        &self.bl_start,
                        &self.bl_idx,
                        &self.bl_val,
                        &mut rhs,
                    );
                } else {
                    let (step, start) = self.ss_comp[comp];
                    let (step, start) = (step as usize, start as usize);
                    ldl_solve_lists(
                        &self.ss_order[step..step + nc],
                        &self.ss_start[start..start + nc + 1],
                        &self.ss_idx,
                        &self.ss_val,
                        &self.ss_piv[step..step + nc],
                        &mut rhs,
                    );
                }
                let t0 = self.col_start[t] as usize;
                for (i, &c) in self.cols[t0..t0 + nc].iter().enumerate() {
                    xdot[c as usize] = rhs[i];
                }
                self.dense_rhs = rhs;
            }
        }

        Ok(())
    }

    /// Steps 1–2 of [`solve`](Self::solve): components of the column graph, columns and rows
    /// counting-sorted into them; free columns get `ẋ = f/m`. Returns the number of components.
    fn analyse<const C: usize>(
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

    fn settings_key(&self) -> SettingsKey {
        SettingsKey {
            dense_max: self.dense_max,
            large_method: self.large_method,
            direct_max: self.direct_max,
            cg_alpha_spread: self.cg_alpha_spread,
            twin_shifts: self.twin_shifts,
            block_min: self.block_min,
            block_dense_max: self.block_dense_max,
            reorder_min: self.reorder_min,
        }
    }

    /// Whether the masses are bit for bit the stored ones.
    fn same_masses(&self, m_diag: &[f64]) -> bool {
        self.prev_m.len() == m_diag.len()
            && self
                .prev_m
                .iter()
                .zip(m_diag)
                .fold(true, |ok, (a, b)| ok & (a.to_bits() == b.to_bits()))
    }

    /// Stores a validated structure for the next call ([`KktSolver::reuse_factors`]): the rows
    /// from `k` on (the stored words up to `word` are those of `rows[..k]`); with the reuse off
    /// (or too many rows), forgets it.
    fn store_structure<const C: usize>(
        &mut self,
        m_diag: &[f64],
        rows: &[Row<C>],
        settings: SettingsKey,
        on: bool,
        k: usize,
        word: usize,
    ) {
        if !on {
            self.prev_settings = None;
            return;
        }
        self.prev_struct.truncate(word);
        push_structure(&mut self.prev_struct, &rows[k..]);
        self.prev_m.clear();
        self.prev_m.extend_from_slice(m_diag);
        self.prev_settings = Some(settings);
    }

    /// Whether component `t` may be a twin of component `b` (see [`KktSolver::find_twins`]):
    /// as many columns and rows, its columns `b`'s shifted by `s` (`cols_t[i] = cols_b[i] + s`)
    /// with the same masses. The rows are compared by `find_twins`.
    fn twin_columns(&self, b: usize, t: usize, s: u32, m_diag: &[f64]) -> bool {
        let (b0, b1) = (self.col_start[b] as usize, self.col_start[b + 1] as usize);
        let (t0, t1) = (self.col_start[t] as usize, self.col_start[t + 1] as usize);
        let (rb0, rb1) = (self.row_start[b] as usize, self.row_start[b + 1] as usize);
        let (rt0, rt1) = (self.row_start[t] as usize, self.row_start[t + 1] as usize);
        b1 - b0 == t1 - t0
            && rb1 - rb0 == rt1 - rt0
            && self.cols[b0..b1]
                .iter()
                .zip(&self.cols[t0..t1])
                .all(|(&cb, &ct)| cb + s == ct && m_diag[cb as usize] == m_diag[ct as usize])
    }

    /// The twins of component `b` among the candidates `tw_cand` (component, shift `s`), each
    /// passing [`KktSolver::twin_columns`]: those whose rows, in order, are `b`'s rows with
    /// every column shifted by `s`, the same α and the same values up to one sign per row
    /// (`b̂` may differ). Then the assembled `H` are equal entry for entry (same local
    /// numbering, same summation order) and one factorization serves both. One pass over
    /// `b`'s rows for all candidates (the paper's x, y, z rows of a pair are neighbours in
    /// memory); O(nnz); sets `tw_ok` per candidate.
    fn find_twins<const C: usize>(&mut self, b: usize, rows: &[Row<C>]) {
        let (rb0, rb1) = (self.row_start[b] as usize, self.row_start[b + 1] as usize);
        self.tw_ok.clear();
        self.tw_ok.resize(self.tw_cand.len(), true);
        let mut alive = self.tw_cand.len();
        for (k, &kb) in self.rows_sorted[rb0..rb1].iter().enumerate() {
            if alive == 0 {
                break;
            }
            let rb = &rows[kb as usize];
            let len = rb.len as usize;
            for (&(t, s), ok) in self.tw_cand.iter().zip(self.tw_ok.iter_mut()) {
                if !*ok {
                    continue;
                }
                let kt = self.rows_sorted[self.row_start[t as usize] as usize + k];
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

    /// Right-hand side `f + Aᵀ D⁻¹ b̂` of one component in its local numbering, written to
    /// `rhs[i * stride + off]` for local column `i` (`stride` right-hand sides interleaved).
    fn assemble_rhs<const C: usize>(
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

    /// Solves small component `comp` (`nc` columns) with its packed factor for the
    /// `rhs.len() / nc` (1 to 4) right-hand sides interleaved in `rhs`.
    fn solve_small_stored(&self, comp: usize, nc: usize, rhs: &mut [f64]) {
        let k = rhs.len() / nc;
        debug_assert!((1..=4).contains(&k) && k * nc == rhs.len());
        let (step, entry) = self.sf_comp[comp];
        let steps = step as usize..step as usize + nc;
        let solve = match k {
            1 => ldl_solve_packed::<1>,
            2 => ldl_solve_packed::<2>,
            3 => ldl_solve_packed::<3>,
            _ => ldl_solve_packed::<4>,
        };
        solve(
            &self.sf_k[steps.clone()],
            &self.sf_piv[steps.clone()],
            &self.sf_end[steps],
            entry as usize,
            &self.sf_idx,
            &self.sf_val,
            rhs,
        );
    }

    /// Sparse LDLᵀ of one small component's `H = M + Aᵀ D⁻¹ A` (at most 128 columns): the
    /// pattern is held as one `u128` bitmask per column, the pivot order is minimum degree (chosen
    /// on the fly, fill included), values sit in a dense `nc × nc` buffer of which only the
    /// pattern is touched. On the tree-like graphs of a swarm the cost is Σ deg², not nc³.
    /// Leaves the factor in `dense`, `order`, `lmask`, `piv` for [`KktSolver::pack_small`].
    fn factor_small<const C: usize>(
        &mut self,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
    ) -> Result<(), KktError> {
        let c0 = self.col_start[comp] as usize;
        let c1 = self.col_start[comp + 1] as usize;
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
        for (i, &c) in self.cols[c0..c1].iter().enumerate() {
            h[i * nc + i] = m_diag[c as usize];
        }
        let r0 = self.row_start[comp] as usize;
        let r1 = self.row_start[comp + 1] as usize;
        for &k in &self.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let len = r.len as usize;
            let inv = 1.0 / r.alpha;
            let mut mask: Mask = 0;
            for p in 0..len {
                let li = self.local[r.col[p] as usize] as usize;
                mask |= (1 as Mask) << li;
                let wp = r.val[p] * inv;
                for q in 0..len {
                    let lj = self.local[r.col[q] as usize] as usize;
                    h[li * nc + lj] += wp * r.val[q];
                }
            }
            for p in 0..len {
                let li = self.local[r.col[p] as usize] as usize;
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

    /// Packs the factor [`factor_small`](Self::factor_small) left in `dense`/`order`/`lmask`/
    /// `piv` as component `comp`'s entry of the `sf_*` arrays: per step the pivot, `D` and
    /// the `L` entries in increasing local row, for [`ldl_solve_packed`] now and, while the
    /// structure stays the same, for later calls ([`KktSolver::reuse_factors`]).
    fn pack_small(&mut self, comp: usize, nc: usize) {
        self.sf_comp[comp] = (self.sf_k.len() as u32, self.sf_idx.len() as u32);
        for s in 0..nc {
            let k = self.order[s] as usize;
            self.sf_k.push(k as u8);
            self.sf_piv.push(self.piv[s]);
            let mut it = self.lmask[s];
            while it != 0 {
                let i = it.trailing_zeros() as usize;
                it &= it - 1;
                self.sf_idx.push(i as u8);
                self.sf_val.push(self.dense[i * nc + k]);
            }
            self.sf_end.push(self.sf_idx.len() as u32);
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

    /// Stores the factor [`factor_sparse`](Self::factor_sparse) left in `sp_order`/`l_start`/
    /// `l_idx`/`l_val`/`piv` as component `comp`'s entry of the `ss_*` arrays, solved from there
    /// now and, while the structure stays the same, in later calls
    /// ([`KktSolver::reuse_factors`]; Table I set-up at N = 160: two thirds of the ticks).
    fn pack_sparse(&mut self, comp: usize) {
        self.ss_comp[comp] = (self.ss_order.len() as u32, self.ss_start.len() as u32);
        self.ss_order.extend_from_slice(&self.sp_order);
        self.ss_piv.extend_from_slice(&self.piv);
        let base = self.ss_idx.len() as u32;
        self.ss_start.extend(self.l_start.iter().map(|&e| e + base));
        self.ss_idx.extend_from_slice(&self.l_idx);
        self.ss_val.extend_from_slice(&self.l_val);
    }

    /// Whether the sorted columns `cols[c0..c1]` of a component are complete drone triples:
    /// `4i, 4i+1, 4i+2` for every drone `i` touched, and no `4i+3` (yaw). O(columns). Then the
    /// local column `3t + a` is axis `a` of the component's `t`-th drone (its node `t`).
    fn is_triples(&self, c0: usize, c1: usize) -> bool {
        (c1 - c0).is_multiple_of(3)
            && self.cols[c0..c1]
                .chunks_exact(3)
                .all(|t| t[0].is_multiple_of(4) && t[1] == t[0] + 1 && t[2] == t[0] + 2)
    }

    /// Block LDLᵀ (block Cholesky) of a triple component's `H = M + Aᵀ D⁻¹ A` over drone
    /// nodes (at most 128 nodes = 384 columns; safe mode, where separation rows couple the
    /// x, y, z of two drones): the node pattern is one `u128` mask per node, the pivot order
    /// minimum degree over nodes (chosen on the masks alone, before any value is formed, as
    /// [`KktSolver::factor_small`] would on the fly), the values dense 3×3 blocks in an
    /// `nn × nn` block buffer of which only the pattern (fill included) is zeroed and touched.
    /// Eliminating node `k`: `D_k = C Cᵀ` (3×3 Cholesky), `W_ik = H_ik C⁻ᵀ`, then
    /// `H_ij −= W_ik W_jkᵀ` for the remaining neighbours `i, j` — only in the slot `(i, j)` with
    /// `i` eliminated after `j`, the one that step `j` reads. Algebraically this is the scalar
    /// Cholesky in an order that takes a node's three columns in a row, so it is as stable;
    /// the gain is 3×3 kernels and 128 nodes of mask instead of 128 columns.
    /// Leaves the factor in `blk` (`W_is` in slot `(i, s)`, by step), `bchol`, `order`, `lmask` for
    /// [`block_solve`].
    // Out of line: large, once per component, and visible in profiles.
    #[inline(never)]
    fn factor_block<const C: usize>(
        &mut self,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
    ) -> Result<(), KktError> {
        let c0 = self.col_start[comp] as usize;
        let c1 = self.col_start[comp + 1] as usize;
        let nn = (c1 - c0) / 3;
        debug_assert!((2..=MASK_BITS).contains(&nn) && 3 * nn == c1 - c0);
        let r0 = self.row_start[comp] as usize;
        let r1 = self.row_start[comp + 1] as usize;
        // Symbolic: node adjacency, minimum-degree order with fill.
        let adj = &mut self.adj;
        adj.clear();
        adj.resize(nn, 0);
        for &k in &self.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let mut mask: Mask = 0;
            for p in 0..r.len as usize {
                mask |= (1 as Mask) << (self.local[r.col[p] as usize] / 3);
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
            &mut self.brank,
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
        for (t, &c) in self.cols[c0..c1].iter().enumerate() {
            let p = rank[t / 3] as usize;
            blk[p * (nn + 1)][(t % 3) * 4] += m_diag[c as usize];
        }
        for &k in &self.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let len = r.len as usize;
            let inv = 1.0 / r.alpha;
            // Step and axis of every entry, once per row.
            let (mut node, mut axis) = ([0usize; MAX_ROW_NNZ], [0usize; MAX_ROW_NNZ]);
            for e in 0..len {
                let l = self.local[r.col[e] as usize] as usize;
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
        // Numeric factorization, step by step. Step s's W blocks are also gathered into a
        // small contiguous panel (with their steps) so that the Schur update reads them from
        // L1 instead of from column s of the block buffer, one stride of `nn` blocks apart.
        let (chol, panel, pnode) = (&mut self.bchol, &mut self.bpanel, &mut self.bpnode);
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

    /// Block LDLᵀ (block Cholesky) of a large triple component's `H = M + Aᵀ D⁻¹ A` (eq. 12
    /// with λ eliminated) over drone nodes, any number of them: the algorithm of
    /// [`KktSolver::factor_sparse`] with dense 3×3 blocks for scalars. `H` is held as one
    /// adjacency list of nodes per node, each entry with the slot of the pair's block in a
    /// shared pool (`bl_pool[slot] = H_ij` for the pair's smaller node `i`, so every
    /// off-diagonal block is stored and updated once, and stays exactly symmetric), plus the
    /// diagonal blocks; the pivot is the remaining node of least current degree (a lazy binary
    /// heap, ties to the smallest node). Eliminating node `k`: `D_k = C Cᵀ` ([`chol3`]),
    /// `W_i = H_ik C⁻ᵀ` for its neighbours `i`, then the Schur complement `H_ij −= W_i W_jᵀ`
    /// once per pair of neighbours, found through a scatter map of one side's list (fill gets
    /// a new slot and enters both lists). Leaves the factor in `bl_order`, `bl_chol`,
    /// `bl_start`/`bl_idx`/`bl_val` (the `W_i` of each step, by step) for [`block_list_solve`];
    /// returns the number of off-diagonal blocks of `L`.
    #[inline(never)]
    fn factor_block_list<const C: usize>(
        &mut self,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
    ) -> Result<usize, KktError> {
        let c0 = self.col_start[comp] as usize;
        let c1 = self.col_start[comp + 1] as usize;
        let nn = (c1 - c0) / 3;
        debug_assert!(3 * nn == c1 - c0);
        if self.bl_adj.len() < nn {
            self.bl_adj.resize_with(nn, Vec::new);
            self.bl_slot.resize_with(nn, Vec::new);
        }
        // Node ids and block slots in separate lists: searches and the scatter map walk ids only.
        let adj = &mut self.bl_adj[..nn];
        let slots = &mut self.bl_slot[..nn];
        adj.iter_mut().for_each(Vec::clear);
        slots.iter_mut().for_each(Vec::clear);
        let pool = &mut self.bl_pool;
        pool.clear();
        let diag = &mut self.bl_diag;
        diag.clear();
        diag.resize(nn, [0.0; 9]);
        for (t, &c) in self.cols[c0..c1].iter().enumerate() {
            diag[t / 3][(t % 3) * 4] = m_diag[c as usize];
        }
        // Numeric assembly: a aᵀ/α of every row, block by block (upper blocks only: row node
        // smaller than column node).
        let r0 = self.row_start[comp] as usize;
        let r1 = self.row_start[comp + 1] as usize;
        for &k in &self.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let len = r.len as usize;
            let inv = 1.0 / r.alpha;
            // Distinct nodes of the row (`node`), each entry's slot in it and axis.
            let (mut node, mut nnode) = ([0u32; MAX_ROW_NNZ], 0usize);
            let (mut at, mut axis) = ([0usize; MAX_ROW_NNZ], [0usize; MAX_ROW_NNZ]);
            for e in 0..len {
                let l = self.local[r.col[e] as usize];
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
        let heap = &mut self.sp_heap;
        heap.clear();
        for (i, a) in adj.iter().enumerate() {
            heap.push(std::cmp::Reverse((a.len() as u32, i as u32)));
        }
        let elim = &mut self.sp_elim;
        elim.clear();
        elim.resize(nn, false);
        if self.sp_pos.len() < nn {
            self.sp_pos.resize(nn, NONE);
        }
        let pos = &mut self.sp_pos[..nn];
        let (order, chol, l_start, l_idx, l_val) = (
            &mut self.bl_order,
            &mut self.bl_chol,
            &mut self.bl_start,
            &mut self.bl_idx,
            &mut self.bl_val,
        );
        order.clear();
        chol.clear();
        l_start.clear();
        l_start.push(0);
        l_idx.clear();
        l_val.clear();
        let (ids, kslot, w) = (&mut self.bl_ids, &mut self.bl_kslot, &mut self.bl_w);
        while let Some(std::cmp::Reverse((deg, k))) = heap.pop() {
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
                heap.push(std::cmp::Reverse((adj[i as usize].len() as u32, i)));
            }
            l_idx.extend_from_slice(ids);
            l_val.extend_from_slice(w);
            order.push(k);
            chol.push(c);
            l_start.push(l_idx.len() as u32);
        }
        Ok(l_idx.len())
    }

    /// Sparse LDLᵀ of a large component in minimum-degree order (eq. 12 with λ eliminated): `H`
    /// is held as one adjacency list of `(neighbour, value)` per local column plus its diagonal;
    /// the pivot is the remaining column of least current degree (a lazy binary heap), its
    /// Schur complement update adds the fill to the lists. On the sparse, near-tree graphs of a
    /// swarm the fill is small, so the cost is Σ deg³ over the pivots, far below CG's. Cholesky
    /// needs no pivoting for stability on an SPD matrix, whatever the order. Leaves the factor
    /// in `sp_order`, `l_start`/`l_idx`/`l_val` (L by elimination step) and `piv` for
    /// [`ldl_solve_lists`]; returns the number of off-diagonal entries of `L`.
    fn factor_sparse<const C: usize>(
        &mut self,
        comp: usize,
        m_diag: &[f64],
        rows: &[Row<C>],
    ) -> Result<usize, KktError> {
        let c0 = self.col_start[comp] as usize;
        let c1 = self.col_start[comp + 1] as usize;
        let nc = c1 - c0;
        if self.sp_adj.len() < nc {
            self.sp_adj.resize_with(nc, Vec::new);
        }
        let adj = &mut self.sp_adj[..nc];
        adj.iter_mut().for_each(Vec::clear);
        let diag = &mut self.sp_diag;
        diag.clear();
        diag.extend(self.cols[c0..c1].iter().map(|&c| m_diag[c as usize]));
        let r0 = self.row_start[comp] as usize;
        let r1 = self.row_start[comp + 1] as usize;
        for &k in &self.rows_sorted[r0..r1] {
            let r = &rows[k as usize];
            let len = r.len as usize;
            let inv = 1.0 / r.alpha;
            for p in 0..len {
                let li = self.local[r.col[p] as usize];
                let wp = r.val[p] * inv;
                diag[li as usize] += wp * r.val[p];
                for q in 0..len {
                    let lj = self.local[r.col[q] as usize];
                    if lj != li {
                        add_entry(&mut adj[li as usize], lj, wp * r.val[q]);
                    }
                }
            }
        }
        let heap = &mut self.sp_heap;
        heap.clear();
        for (i, a) in adj.iter().enumerate() {
            heap.push(std::cmp::Reverse((a.len() as u32, i as u32)));
        }
        let elim = &mut self.sp_elim;
        elim.clear();
        elim.resize(nc, false);
        let (order, l_start, l_idx, l_val, piv) = (
            &mut self.sp_order,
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
        let nb = &mut self.sp_nb;
        let pos = &mut self.sp_pos;
        while let Some(std::cmp::Reverse((deg, k))) = heap.pop() {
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
                heap.push(std::cmp::Reverse((adj[i as usize].len() as u32, i)));
            }
            order.push(k);
            l_start.push(l_idx.len() as u32);
            piv.push(d);
        }
        Ok(l_idx.len())
    }

    /// Solves the components of `self.group` (one `H`, one right-hand side each: the twins of
    /// step 4) by CG, at most four at a time; returns the iterations summed over the chunks
    /// and the components that ran symmetric Gauss–Seidel.
    fn solve_cg_group<const C: usize>(
        &mut self,
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row<C>],
        xdot: &mut [f64],
    ) -> Result<CgRun, KktError> {
        let group = std::mem::take(&mut self.group);
        let mut total = CgRun::default();
        let mut out = Ok(());
        for chunk in group.chunks(4) {
            let r = match chunk.len() {
                1 => self.cg_multi::<1, C>(chunk, m_diag, f_nc, rows, xdot),
                2 => self.cg_multi::<2, C>(chunk, m_diag, f_nc, rows, xdot),
                // Three twins (the paper's x, y, z) run in four lanes, the fourth idle: whole
                // 4-wide vector operations instead of a 2-wide one and a scalar one.
                _ => self.cg_multi::<4, C>(chunk, m_diag, f_nc, rows, xdot),
            };
            match r {
                Ok((iterations, sgs)) => {
                    total.iterations += iterations;
                    if sgs {
                        total.sgs_components += chunk.len();
                    }
                }
                Err(e) => {
                    out = Err(e);
                    break;
                }
            }
        }
        self.group = group;
        out.map(|()| total)
    }

    /// Preconditioned CG on the (at most `K`) components of `chunk`, which share one `H`
    /// (twins), run side by side:
    /// one pass over the rows serves all `K` right-hand sides (the vectors are interleaved,
    /// `v[i·K + g]`). `H` is applied matrix-free from a compact copy of the component's rows in
    /// local numbering (`H p = M p + Aᵀ D⁻¹ (A p)`). The start is the caller's `ẋ` (the previous
    /// tick's solution, [`KktSolver::warm_start`]) when that is a better start than the Jacobi
    /// guess `D_H⁻¹ rhs`. Stops at `‖rhs − H ẋ‖ ≤ cg_tol ‖rhs‖` per right-hand side, checked
    /// against the true residual; returns the iterations and whether symmetric Gauss–Seidel
    /// preconditioned them.
    ///
    /// With symmetric Gauss–Seidel ([`CgPrecond`]; `H = E + D + Eᵀ`, only a diagonal and
    /// edges) CG runs on the swept system `(D + E)⁻¹ H (D + Eᵀ)⁻¹ y = (D + E)⁻¹ rhs`,
    /// `ẋ = (D + Eᵀ)⁻¹ y`, preconditioned by `D` ([`Sweeps`]); that is PCG with
    /// `M = (D + E) D⁻¹ (D + Eᵀ)` on `H`, one pair of sweeps per iteration instead of `H p`.
    /// Its residual is `(D + E)⁻¹` times `H`'s, so it stops at `H`'s tolerance over a bound of
    /// `‖D + E‖₂²`, and `ẋ` is then accepted on `H`'s true residual as with Jacobi.
    ///
    /// `chunk` may hold fewer than `K` components: the lanes past it are idle (zero right-hand
    /// side, zero start, never active, never failing), so the others run exactly as in a run
    /// of `chunk.len()` lanes.
    ///
    /// On x86-64 CPUs with AVX2 the same code runs compiled for AVX2 (detected at run time): the
    /// same IEEE operations in the same order (no FMA contraction), so the same bits.
    fn cg_multi<const K: usize, const C: usize>(
        &mut self,
        chunk: &[u32],
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row<C>],
        xdot: &mut [f64],
    ) -> Result<(usize, bool), KktError> {
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = Avx2::detect().filter(|_| self.simd) {
            // SAFETY: an `Avx2` exists only on a CPU with AVX2.
            return unsafe { self.cg_multi_avx2::<K, C>(avx2, chunk, m_diag, f_nc, rows, xdot) };
        }
        self.cg_run::<K, C>(None, chunk, m_diag, f_nc, rows, xdot)
    }

    /// Whether a CG component of `nc` columns is renumbered ([`KktSolver::reorder_min`]).
    fn reorders(&self, nc: usize) -> bool {
        nc >= self.reorder_min
    }

    /// The edges `lc_edge` (weights `lc_w`, copied only `with_weights`) of a component of `nc`
    /// nodes as adjacency lists: each edge appears in the lists of both its ends, in edge
    /// order (a counting sort, two passes over the edges). With `split`, each list holds its
    /// lower neighbours first (up to `lc_nb_mid[i]`), each part in edge order.
    fn build_adjacency(&mut self, nc: usize, with_weights: bool, split: bool) {
        let start = &mut self.lc_nb_start;
        start.clear();
        start.resize(nc + 1, 0);
        let mid = &mut self.lc_nb_mid;
        mid.clear();
        if split {
            mid.resize(nc, 0);
        }
        for &[i, j] in &self.lc_edge {
            start[i as usize + 1] += 1;
            start[j as usize + 1] += 1;
            if split {
                mid[i.max(j) as usize] += 1;
            }
        }
        for i in 0..nc {
            start[i + 1] += start[i];
        }
        let len = 2 * self.lc_edge.len();
        self.lc_nb.clear();
        self.lc_nb.resize(len, 0);
        self.lc_nb_w.clear();
        if with_weights {
            self.lc_nb_w.resize(len, 0.0);
        }
        // Per node: where its next neighbour goes; when split, `cursor[i]` for the lower
        // ones (from `start`) and `cursor[nc + i]` for the upper ones (from `mid`).
        if split {
            for i in 0..nc {
                mid[i] += start[i];
            }
        }
        let cursor = &mut self.lc_cursor;
        cursor.clear();
        cursor.extend_from_slice(&start[..nc]);
        cursor.extend_from_slice(mid);
        for (e, &[i, j]) in self.lc_edge.iter().enumerate() {
            let (i, j) = (i as usize, j as usize);
            // Slots of `j` in `i`'s list and of `i` in `j`'s.
            let (ci, cj) = match (split, i < j) {
                (false, _) => (i, j),
                (true, true) => (nc + i, j),
                (true, false) => (i, nc + j),
            };
            let (si, sj) = (cursor[ci] as usize, cursor[cj] as usize);
            cursor[ci] += 1;
            cursor[cj] += 1;
            self.lc_nb[si] = j as u32;
            self.lc_nb[sj] = i as u32;
            if with_weights {
                self.lc_nb_w[si] = self.lc_w[e];
                self.lc_nb_w[sj] = self.lc_w[e];
            }
        }
    }

    /// Renumbers the nodes of a CG group's components breadth first over the edges of the
    /// first one (all have the same graph), so that a node's neighbours sit near it in the
    /// interleaved vectors: `H p` then gathers from cache lines it has just read (N = 10 000
    /// in one cluster: 0.39 → 0.27 ms per product in a micro-benchmark). Permutes `cols` and
    /// `local` of every component in `chunk` (keeping `local[cols[c0 + i]] = i`) and relabels
    /// the compact `H` built so far (`cg_d0`, `lc_edge`, `lc_col`); edge order is unchanged.
    fn reorder_breadth_first<const K: usize>(&mut self, chunk: &[u32], nc: usize) {
        self.build_adjacency(nc, false, false);
        let (order, label) = (&mut self.lc_order, &mut self.lc_label);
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
                let (s, e) = (
                    self.lc_nb_start[u] as usize,
                    self.lc_nb_start[u + 1] as usize,
                );
                for &v in &self.lc_nb[s..e] {
                    if label[v as usize] == NONE {
                        label[v as usize] = order.len() as u32;
                        order.push(v);
                    }
                }
            }
        }
        for e in self.lc_edge.iter_mut() {
            *e = [label[e[0] as usize], label[e[1] as usize]];
        }
        for c in self.lc_col.iter_mut() {
            *c = label[*c as usize];
        }
        // `cg_inv_diag` is free here (computed from `cg_d0` after the renumbering): scratch.
        let tmp = &mut self.cg_inv_diag;
        tmp.clear();
        tmp.extend_from_slice(&self.cg_d0);
        for (d, &old) in self.cg_d0.iter_mut().zip(order.iter()) {
            *d = tmp[old as usize];
        }
        tmp.clear();
        tmp.extend_from_slice(&self.cg_rhs);
        let (rhs, _) = self.cg_rhs.as_chunks_mut::<K>();
        let (prev, _) = tmp.as_chunks::<K>();
        for (v, &old) in rhs.iter_mut().zip(order.iter()) {
            *v = prev[old as usize];
        }
        for &t in chunk {
            let t0 = self.col_start[t as usize] as usize;
            let cols = &mut self.cols[t0..t0 + nc];
            self.lc_cols.clear();
            self.lc_cols
                .extend(order.iter().map(|&old| cols[old as usize]));
            cols.copy_from_slice(&self.lc_cols);
            for (i, &c) in cols.iter().enumerate() {
                self.local[c as usize] = i as u32;
            }
        }
    }

    /// [`KktSolver::cg_multi`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn cg_multi_avx2<const K: usize, const C: usize>(
        &mut self,
        avx2: Avx2,
        chunk: &[u32],
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row<C>],
        xdot: &mut [f64],
    ) -> Result<(usize, bool), KktError> {
        self.cg_run::<K, C>(Some(avx2), chunk, m_diag, f_nc, rows, xdot)
    }

    /// The body of [`KktSolver::cg_multi`]; with `avx2`, the four-lane kernels use AVX2.
    // `!(x <= y)` is deliberate (true for NaN); the interleaved vectors are indexed `i·K + g`.
    #[inline(always)]
    #[allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]
    fn cg_run<const K: usize, const C: usize>(
        &mut self,
        avx2: Option<Avx2>,
        chunk: &[u32],
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row<C>],
        xdot: &mut [f64],
    ) -> Result<(usize, bool), KktError> {
        let comp = chunk[0] as usize;
        let c0 = self.col_start[comp] as usize;
        let c1 = self.col_start[comp + 1] as usize;
        let nc = c1 - c0;
        // Compact H of the first component (the others have the same H): one-entry rows fold
        // into the diagonal, rows `v ẋ_i − v ẋ_j` become weighted edges `w = v²/α` (a graph
        // Laplacian: the paper's pair rows), anything else stays a general row. In the same
        // pass, the right-hand sides f + Aᵀ D⁻¹ b̂, one per twin, each from its own rows
        // (signs differ).
        let len = nc * K;
        for v in [
            &mut self.cg_rhs,
            &mut self.cg_x,
            &mut self.cg_r,
            &mut self.cg_z,
            &mut self.cg_p,
            &mut self.cg_q,
        ] {
            v.clear();
            v.resize(len, 0.0);
        }
        let mut build = CompactBuild {
            local: &self.local,
            d0: &mut self.cg_d0,
            start: &mut self.lc_start,
            col: &mut self.lc_col,
            val: &mut self.lc_val,
            ia: &mut self.lc_ia,
            edge: &mut self.lc_edge,
            w: &mut self.lc_w,
            rhs: &mut self.cg_rhs,
        };
        build.clear();
        build
            .d0
            .extend(self.cols[c0..c1].iter().map(|&c| m_diag[c as usize]));
        let mut chunk_rows = 0;
        for (g, &t) in chunk.iter().enumerate() {
            let t = t as usize;
            let t0 = self.col_start[t] as usize;
            for (i, &c) in self.cols[t0..t0 + nc].iter().enumerate() {
                build.rhs[i * K + g] = f_nc[c as usize];
            }
            chunk_rows += (self.row_start[t + 1] - self.row_start[t]) as usize;
        }
        if 2 * chunk_rows >= rows.len() {
            // The chunk holds most rows (one big cluster): one pass over the rows in storage
            // order instead of one strided pass per twin (the paper's x, y, z rows of a pair
            // are neighbours). Each component's rows come in the same order as in
            // `rows_sorted`, so the sums are bit for bit those of the per-twin passes.
            for (r, &rc) in rows.iter().zip(&self.row_comp) {
                if let Some(g) = chunk.iter().position(|&t| t == rc) {
                    build.row::<K, C>(r, g);
                }
            }
        } else {
            for (g, &t) in chunk.iter().enumerate() {
                let (a, b) = (self.row_start[t as usize], self.row_start[t as usize + 1]);
                for &k in &self.rows_sorted[a as usize..b as usize] {
                    build.row::<K, C>(&rows[k as usize], g);
                }
            }
        }
        if self.reorders(nc) {
            self.reorder_breadth_first::<K>(chunk, nc);
        }
        for (g, &t) in chunk.iter().enumerate() {
            let t0 = self.col_start[t as usize] as usize;
            for (i, &c) in self.cols[t0..t0 + nc].iter().enumerate() {
                self.cg_x[i * K + g] = xdot[c as usize];
            }
        }
        // diag(H), and its inverse for Jacobi and the sweeps.
        let diag = &mut self.cg_diag;
        diag.clear();
        diag.extend_from_slice(&self.cg_d0);
        for (&[i, j], &w) in self.lc_edge.iter().zip(&self.lc_w) {
            diag[i as usize] += w;
            diag[j as usize] += w;
        }
        for (k, &ia) in self.lc_ia.iter().enumerate() {
            let (s, e) = (self.lc_start[k] as usize, self.lc_start[k + 1] as usize);
            for q in s..e {
                diag[self.lc_col[q] as usize] += self.lc_val[q] * self.lc_val[q] * ia;
            }
        }
        self.cg_inv_diag.clear();
        self.cg_inv_diag.extend(diag.iter().map(|d| 1.0 / d));
        // One weight for every edge (the paper's pair rows: ±1, one α) is not stored per edge.
        let w_one = self
            .lc_w
            .first()
            .copied()
            .filter(|w0| self.lc_w.iter().all(|w| w.to_bits() == w0.to_bits()));
        // Symmetric Gauss–Seidel needs `H = E + D + Eᵀ` entry by entry: a diagonal and edges.
        let sgs = self.cg_precond == CgPrecond::SymmetricGaussSeidel && self.lc_ia.is_empty();
        self.build_adjacency(nc, w_one.is_none(), sgs);
        let op = CompactH {
            d0: &self.cg_d0,
            nb_start: &self.lc_nb_start,
            nb: &self.lc_nb,
            nb_w: &self.lc_nb_w,
            w_one,
            start: &self.lc_start,
            col: &self.lc_col,
            val: &self.lc_val,
            ia: &self.lc_ia,
        };
        let sweeps = sgs.then_some(Sweeps {
            inv_d: &self.cg_inv_diag,
            d: &self.cg_diag,
            start: &self.lc_nb_start,
            mid: &self.lc_nb_mid,
            nb: &self.lc_nb,
            nb_w: &self.lc_nb_w,
            w_one,
        });
        for v in [&mut self.cg_t, &mut self.cg_u] {
            v.clear();
            if sgs {
                v.resize(len, 0.0);
            }
        }
        // CG's preconditioner: `D⁻¹` on `H` (Jacobi), or `D` on the swept operator
        // `(D + E)⁻¹ H (D + Eᵀ)⁻¹` (which makes it `(D + E) D⁻¹ (D + Eᵀ)` on `H`).
        let (inv_diag, rhs) = (&self.cg_inv_diag, &self.cg_rhs);
        let pre = if sgs { &self.cg_diag } else { inv_diag };
        let (x, r, z, p, q, t, u) = (
            &mut self.cg_x,
            &mut self.cg_r,
            &mut self.cg_z,
            &mut self.cg_p,
            &mut self.cg_q,
            &mut self.cg_t,
            &mut self.cg_u,
        );
        let mut bnorm2 = [0.0; K];
        for i in 0..nc {
            for g in 0..K {
                bnorm2[g] += rhs[i * K + g] * rhs[i * K + g];
            }
        }
        let mut tol2 = [0.0; K];
        for g in 0..K {
            tol2[g] = self.cg_tol * self.cg_tol * bnorm2[g];
        }
        // The swept system's residual is `(D + E)⁻¹` times `H`'s: CG stops on `H`'s tolerance
        // over `‖D + E‖₂² ≤ ‖D + E‖₁ ‖D + E‖∞`, so that the true residual meets it too.
        let nu = sweeps.as_ref().map_or(1.0, |sw| sw.norm_bound());
        let mut tol_it2 = [0.0; K];
        for g in 0..K {
            tol_it2[g] = tol2[g] / nu;
        }
        // Start: the warm start where it beats a quarter of ‖rhs‖², else the Jacobi guess.
        let jacobi = |x: &mut [f64], g: usize| {
            for i in 0..nc {
                x[i * K + g] = rhs[i * K + g] * inv_diag[i];
            }
        };
        let mut rr = [0.0; K];
        // `q = H x` is current for the first residual unless a start was replaced.
        let mut q_current = false;
        if self.warm_start {
            op.apply::<K>(x, q);
            q_current = true;
            for g in 0..K {
                let mut s = 0.0;
                for i in 0..nc {
                    let d = rhs[i * K + g] - q[i * K + g];
                    s += d * d;
                }
                if !(s <= 0.25 * bnorm2[g]) {
                    jacobi(x, g);
                    q_current = false;
                }
            }
        } else {
            for g in 0..K {
                jacobi(x, g);
            }
        }
        let max_iter = self.cg_max_iter_factor * nc + 100;
        let mut iters = 0usize;
        for _restart in 0..4 {
            // True residual r = rhs − H x.
            if !q_current {
                op.apply::<K>(x, q);
            }
            q_current = false;
            rr = [0.0; K];
            for i in 0..nc {
                for g in 0..K {
                    let j = i * K + g;
                    r[j] = rhs[j] - q[j];
                    rr[g] += r[j] * r[j];
                }
            }
            let mut active = [false; K];
            for g in 0..K {
                active[g] = rr[g] > tol2[g];
            }
            if !active.contains(&true) {
                break;
            }
            if let Some(sw) = &sweeps {
                // Into the swept system: `y = (D + Eᵀ) x`, residual `(D + E)⁻¹ r`.
                sw.lower_solve::<K>(r);
                sw.upper_mul::<K>(x);
            }
            let mut rz = [0.0; K];
            let mut rr_it = [0.0; K];
            for i in 0..nc {
                for g in 0..K {
                    let j = i * K + g;
                    z[j] = r[j] * pre[i];
                    p[j] = z[j];
                    rr_it[g] += r[j] * r[j];
                    rz[g] += r[j] * z[j];
                }
            }
            rr = rr_it;
            while iters < max_iter && active.contains(&true) {
                iters += 1;
                match &sweeps {
                    Some(sw) => sw.apply::<K>(p, t, u, q),
                    None => op.apply::<K>(p, q),
                }
                let pq = lanes_dot::<K>(avx2, p, q);
                let mut a = [0.0; K];
                for g in 0..K {
                    if active[g] && pq[g] > 0.0 {
                        a[g] = rz[g] / pq[g];
                    } else {
                        active[g] = false;
                    }
                }
                let step = CgStep {
                    x,
                    r,
                    z,
                    p,
                    q,
                    inv_diag: pre,
                };
                let (rz_new, rr_new) = cg_update::<K>(avx2, step, a);
                let mut beta = [0.0; K];
                for g in 0..K {
                    if active[g] {
                        rr[g] = rr_new[g];
                        if rr[g] <= tol_it2[g] {
                            active[g] = false;
                        } else {
                            beta[g] = rz_new[g] / rz[g];
                            rz[g] = rz_new[g];
                        }
                    }
                }
                cg_direction::<K>(avx2, p, z, beta);
            }
            if let Some(sw) = &sweeps {
                // Back from the swept system: `x = (D + Eᵀ)⁻¹ y`.
                sw.upper_solve::<K>(x);
            }
            // Accept on the true residual (the recurrence drifts).
            op.apply::<K>(x, q);
            let mut true_rr = [0.0; K];
            for i in 0..nc {
                for g in 0..K {
                    let d = rhs[i * K + g] - q[i * K + g];
                    true_rr[g] += d * d;
                }
            }
            rr = true_rr;
            if (0..K).all(|g| true_rr[g] <= 4.0 * tol2[g]) || iters >= max_iter {
                break;
            }
        }
        if let Some(g) = (0..K).find(|&g| !(rr[g] <= 4.0 * tol2[g])) {
            return Err(KktError::NotConverged {
                component: chunk[g] as usize,
                iterations: iters,
                residual: (rr[g] / bnorm2[g]).sqrt(),
            });
        }
        for (g, &t) in chunk.iter().enumerate() {
            let t0 = self.col_start[t as usize] as usize;
            for (i, &c) in self.cols[t0..t0 + nc].iter().enumerate() {
                xdot[c as usize] = x[i * K + g];
            }
        }
        Ok((iters, sgs))
    }
}

/// Iterations of a CG group ([`KktSolver::solve_cg_group`]) and how many of its components ran
/// symmetric Gauss–Seidel.
#[derive(Clone, Copy, Debug, Default)]
struct CgRun {
    iterations: usize,
    sgs_components: usize,
}

/// Row `r`'s share `a b̂/α` of a right-hand side `f + Aᵀ D⁻¹ b̂` (λ eliminated from eq. 12),
/// added at `rhs[local[c] * stride + off]` for each of its columns `c`.
#[inline(always)]
fn add_row_rhs<const C: usize>(
    local: &[u32],
    r: &Row<C>,
    rhs: &mut [f64],
    stride: usize,
    off: usize,
) {
    let len = r.len as usize;
    let wb = r.b_hat / r.alpha;
    for (&c, &v) in r.col[..len].iter().zip(&r.val[..len]) {
        rhs[local[c as usize] as usize * stride + off] += v * wb;
    }
}

/// The compact `H` of a CG component ([`CompactH`]) and its twins' right-hand sides, built
/// one row at a time (local numbering through `local`).
struct CompactBuild<'a> {
    local: &'a [u32],
    d0: &'a mut Vec<f64>,
    start: &'a mut Vec<u32>,
    col: &'a mut Vec<u32>,
    val: &'a mut Vec<f64>,
    ia: &'a mut Vec<f64>,
    edge: &'a mut Vec<[u32; 2]>,
    w: &'a mut Vec<f64>,
    /// `K` interleaved right-hand sides `f + Aᵀ D⁻¹ b̂`, already holding `f`.
    rhs: &'a mut [f64],
}

impl CompactBuild<'_> {
    fn clear(&mut self) {
        self.d0.clear();
        self.start.clear();
        self.col.clear();
        self.val.clear();
        self.ia.clear();
        self.edge.clear();
        self.w.clear();
        self.start.push(0);
    }

    /// Row `r` of lane `g`: its share of that lane's right-hand side ([`add_row_rhs`]);
    /// lane 0's rows also make `H`.
    #[inline(always)]
    fn row<const K: usize, const C: usize>(&mut self, r: &Row<C>, g: usize) {
        add_row_rhs(self.local, r, self.rhs, K, g);
        if g != 0 {
            return;
        }
        let ia = 1.0 / r.alpha;
        match r.len {
            1 => {
                let l = self.local[r.col[0] as usize] as usize;
                self.d0[l] += r.val[0] * r.val[0] * ia;
            }
            2 if r.val[1] == -r.val[0] => {
                let li = self.local[r.col[0] as usize];
                let lj = self.local[r.col[1] as usize];
                self.edge.push([li, lj]);
                self.w.push(r.val[0] * r.val[0] * ia);
            }
            _ => {
                for e in 0..r.len as usize {
                    self.col.push(self.local[r.col[e] as usize]);
                    self.val.push(r.val[e]);
                }
                self.ia.push(ia);
                self.start.push(self.col.len() as u32);
            }
        }
    }
}

/// `H = M + Aᵀ D⁻¹ A` of one component in local numbering, as CG applies it:
/// `H = diag(d0) + Σ_edges w (e_i − e_j)(e_i − e_j)ᵀ + Σ_general a aᵀ/α`.
struct CompactH<'a> {
    /// Masses plus the one-entry rows' `v²/α`.
    d0: &'a [f64],
    /// Rows `v ẋ_i − v ẋ_j` as edges of weight `w = v²/α`, stored as adjacency lists: node
    /// `i`'s neighbours are `nb[nb_start[i]..nb_start[i + 1]]` (weights `nb_w`, same layout,
    /// empty when `w_one`).
    nb_start: &'a [u32],
    nb: &'a [u32],
    nb_w: &'a [f64],
    /// `Some(w)` when every edge has the weight `w` (bit for bit).
    w_one: Option<f64>,
    /// General row `k` has entries `start[k]..start[k + 1]` of `col`/`val`.
    start: &'a [u32],
    col: &'a [u32],
    val: &'a [f64],
    /// `1/α_k` of the general rows.
    ia: &'a [f64],
}

impl CompactH<'_> {
    /// `y = H x` for `K` interleaved vectors (`x[i·K + g]`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn apply<const K: usize>(&self, x: &[f64], y: &mut [f64]) {
        // Each node gathers its neighbours (`y_i = d0_i x_i + Σ_j w_ij (x_i − x_j)`): loads
        // only, one store per node, where scattering each edge to both ends chained every
        // update of `y_i` through a store (micro-benchmark on the N = 10 000 snapshot's
        // graph, four lanes: 0.60 → 0.39 ms per product). Two partial sums halve the chain of
        // additions. Whole nodes (`K` values each) are read as chunks.
        let (xn, _) = x.as_chunks::<K>();
        let (yn, _) = y.as_chunks_mut::<K>();
        for (i, ((yi, xi), &d)) in yn.iter_mut().zip(xn).zip(self.d0).enumerate() {
            let (s, e) = (self.nb_start[i] as usize, self.nb_start[i + 1] as usize);
            let (mut a, mut b) = ([0.0; K], [0.0; K]);
            match self.w_one {
                Some(w) => {
                    let mut pairs = self.nb[s..e].chunks_exact(2);
                    for jj in &mut pairs {
                        let (u, v) = (&xn[jj[0] as usize], &xn[jj[1] as usize]);
                        for g in 0..K {
                            a[g] += xi[g] - u[g];
                            b[g] += xi[g] - v[g];
                        }
                    }
                    if let [j] = *pairs.remainder() {
                        let u = &xn[j as usize];
                        for g in 0..K {
                            a[g] += xi[g] - u[g];
                        }
                    }
                    for g in 0..K {
                        yi[g] = d * xi[g] + w * (a[g] + b[g]);
                    }
                }
                None => {
                    let (nb, nw) = (&self.nb[s..e], &self.nb_w[s..e]);
                    let mut pairs = nb.chunks_exact(2).zip(nw.chunks_exact(2));
                    for (jj, ww) in &mut pairs {
                        let (u, v) = (&xn[jj[0] as usize], &xn[jj[1] as usize]);
                        for g in 0..K {
                            a[g] += ww[0] * (xi[g] - u[g]);
                            b[g] += ww[1] * (xi[g] - v[g]);
                        }
                    }
                    if nb.len() % 2 == 1 {
                        let (j, w) = (nb[nb.len() - 1], nw[nb.len() - 1]);
                        let u = &xn[j as usize];
                        for g in 0..K {
                            a[g] += w * (xi[g] - u[g]);
                        }
                    }
                    for g in 0..K {
                        yi[g] = d * xi[g] + (a[g] + b[g]);
                    }
                }
            }
        }
        for (k, &ia) in self.ia.iter().enumerate() {
            let (s, e) = (self.start[k] as usize, self.start[k + 1] as usize);
            let (cols, vals) = (&self.col[s..e], &self.val[s..e]);
            let mut t = [0.0; K];
            for (&c, &v) in cols.iter().zip(vals) {
                let xc = &x[c as usize * K..c as usize * K + K];
                for g in 0..K {
                    t[g] += v * xc[g];
                }
            }
            for g in 0..K {
                t[g] *= ia;
            }
            for (&c, &v) in cols.iter().zip(vals) {
                let yc = &mut y[c as usize * K..c as usize * K + K];
                for g in 0..K {
                    yc[g] += v * t[g];
                }
            }
        }
    }
}

/// The symmetric Gauss–Seidel sweeps of a compact `H` made of a diagonal and Laplacian edges
/// only: `H = E + D + Eᵀ` with `D = diag(H)` and `E_ij = −Σ w` over the edges `ij`, `j < i`
/// (the lists split by [`KktSolver::build_adjacency`]). Eisenstat's trick (Eisenstat 1981):
/// with `U = D + Eᵀ` and `H = (D + E) + U − D`,
/// `(D + E)⁻¹ H U⁻¹ v = t + (D + E)⁻¹ (v − D t)` for `t = U⁻¹ v`, so the swept operator costs
/// one backward and one forward sweep over half the edges each: one `H p`'s loads.
struct Sweeps<'a> {
    d: &'a [f64],
    inv_d: &'a [f64],
    /// Node `i`'s lower neighbours are `nb[start[i]..mid[i]]`, its upper ones
    /// `nb[mid[i]..start[i + 1]]` (weights `nb_w`, empty when `w_one`).
    start: &'a [u32],
    mid: &'a [u32],
    nb: &'a [u32],
    nb_w: &'a [f64],
    w_one: Option<f64>,
}

impl Sweeps<'_> {
    /// `Σ_j w_ij v_j` over the neighbours `nb[s..e]`, per lane (two partial sums).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn gather<const K: usize>(&self, s: usize, e: usize, v: &[[f64; K]]) -> [f64; K] {
        let (mut a, mut b) = ([0.0; K], [0.0; K]);
        let mut out = [0.0; K];
        match self.w_one {
            Some(w) => {
                let mut pairs = self.nb[s..e].chunks_exact(2);
                for jj in &mut pairs {
                    let (x, y) = (&v[jj[0] as usize], &v[jj[1] as usize]);
                    for g in 0..K {
                        a[g] += x[g];
                        b[g] += y[g];
                    }
                }
                if let [j] = *pairs.remainder() {
                    let x = &v[j as usize];
                    for g in 0..K {
                        a[g] += x[g];
                    }
                }
                for g in 0..K {
                    out[g] = w * (a[g] + b[g]);
                }
            }
            None => {
                let (nb, nw) = (&self.nb[s..e], &self.nb_w[s..e]);
                let mut pairs = nb.chunks_exact(2).zip(nw.chunks_exact(2));
                for (jj, ww) in &mut pairs {
                    let (x, y) = (&v[jj[0] as usize], &v[jj[1] as usize]);
                    for g in 0..K {
                        a[g] += ww[0] * x[g];
                        b[g] += ww[1] * y[g];
                    }
                }
                if nb.len() % 2 == 1 {
                    let (j, w) = (nb[nb.len() - 1], nw[nb.len() - 1]);
                    let x = &v[j as usize];
                    for g in 0..K {
                        a[g] += w * x[g];
                    }
                }
                for g in 0..K {
                    out[g] = a[g] + b[g];
                }
            }
        }
        out
    }

    /// `(v + sum) / D_i` per lane, as one value (stored whole: a node written lane by lane and
    /// read back as a vector by the next node's gather stalls the store forwarding).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn solved<const K: usize>(&self, v: [f64; K], sum: [f64; K], i: usize) -> [f64; K] {
        let mut out = [0.0; K];
        for g in 0..K {
            out[g] = (v[g] + sum[g]) * self.inv_d[i];
        }
        out
    }

    /// Node `i`'s lower (`upper == false`) or upper neighbour range.
    #[inline(always)]
    fn range(&self, i: usize, upper: bool) -> (usize, usize) {
        let m = self.mid[i] as usize;
        if upper {
            (m, self.start[i + 1] as usize)
        } else {
            (self.start[i] as usize, m)
        }
    }

    /// `v ← (D + E)⁻¹ v` (forward: `s_i = (v_i + Σ_{j<i} w_ij s_j) / D_i`), in place.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn lower_solve<const K: usize>(&self, v: &mut [f64]) {
        let (vn, _) = v.as_chunks_mut::<K>();
        for i in 0..vn.len() {
            let (s, e) = self.range(i, false);
            vn[i] = self.solved::<K>(vn[i], self.gather::<K>(s, e, vn), i);
        }
    }

    /// `v ← (D + Eᵀ)⁻¹ v` (backward: `t_i = (v_i + Σ_{j>i} w_ij t_j) / D_i`), in place.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn upper_solve<const K: usize>(&self, v: &mut [f64]) {
        let (vn, _) = v.as_chunks_mut::<K>();
        for i in (0..vn.len()).rev() {
            let (s, e) = self.range(i, true);
            vn[i] = self.solved::<K>(vn[i], self.gather::<K>(s, e, vn), i);
        }
    }

    /// `x ← (D + Eᵀ) x` (`y_i = D_i x_i − Σ_{j>i} w_ij x_j`), in place (ascending: the upper
    /// neighbours are still unchanged).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn upper_mul<const K: usize>(&self, x: &mut [f64]) {
        let (xn, _) = x.as_chunks_mut::<K>();
        for i in 0..xn.len() {
            let (s, e) = self.range(i, true);
            let (sum, xi) = (self.gather::<K>(s, e, xn), xn[i]);
            let mut y = [0.0; K];
            for g in 0..K {
                y[g] = self.d[i] * xi[g] - sum[g];
            }
            xn[i] = y;
        }
    }

    /// `q = (D + E)⁻¹ H (D + Eᵀ)⁻¹ p`, with `t` and `u` as scratch: backward `t = U⁻¹ p`
    /// (keeping `u = p − D t = −Σ_{j>i} w_ij t_j`), then forward `s = (D + E)⁻¹ u` in `u`,
    /// `q = t + s`.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn apply<const K: usize>(&self, p: &[f64], t: &mut [f64], u: &mut [f64], q: &mut [f64]) {
        let (pn, _) = p.as_chunks::<K>();
        let (tn, _) = t.as_chunks_mut::<K>();
        let (un, _) = u.as_chunks_mut::<K>();
        let (qn, _) = q.as_chunks_mut::<K>();
        for i in (0..pn.len()).rev() {
            let (s, e) = self.range(i, true);
            let sum = self.gather::<K>(s, e, tn);
            tn[i] = self.solved::<K>(pn[i], sum, i);
            un[i] = sum.map(|v| -v);
        }
        for i in 0..pn.len() {
            let (s, e) = self.range(i, false);
            let si = self.solved::<K>(un[i], self.gather::<K>(s, e, un), i);
            un[i] = si;
            let (ti, mut qi) = (tn[i], [0.0; K]);
            for g in 0..K {
                qi[g] = ti[g] + si[g];
            }
            qn[i] = qi;
        }
    }

    /// `‖D + E‖₁ ‖D + E‖∞`, a bound on `‖D + E‖₂²` (entries `D_i` and `−w_ij`, `j < i`).
    fn norm_bound(&self) -> f64 {
        let abs_sum = |s: usize, e: usize| match self.w_one {
            Some(w) => w.abs() * (e - s) as f64,
            None => self.nb_w[s..e].iter().map(|w| w.abs()).sum(),
        };
        let (mut row, mut col) = (0.0f64, 0.0f64);
        for i in 0..self.d.len() {
            let (ls, le) = self.range(i, false);
            let (us, ue) = self.range(i, true);
            // Row i of D + E holds its lower neighbours; column i its upper ones.
            row = row.max(self.d[i] + abs_sum(ls, le));
            col = col.max(self.d[i] + abs_sum(us, ue));
        }
        row * col
    }
}

/// Proof that this CPU has AVX2: only [`Avx2::detect`] makes one, so code holding one may run
/// AVX2 instructions.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
struct Avx2(());

impl Avx2 {
    /// `Some` on an x86-64 CPU with AVX2 (run-time detection, cached by std).
    #[inline]
    fn detect() -> Option<Avx2> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Some(Avx2(()));
        }
        None
    }
}

// The vector kernels of CG on `K` interleaved systems (`v[i·K + g]`, lane `g` of node `i`).
// Each is written once for any `K`; for `K = 4` on a CPU with AVX2 the same operations in the
// same order run on whole nodes (one 4-wide multiply or add per node and operation, no FMA), so
// the results are bit for bit those of the loops (LLVM does not vectorize the lane reductions
// itself). `kernels_agree_bit_for_bit` tests this.

/// `Σ_i p_i q_i` per lane.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn lanes_dot<const K: usize>(avx2: Option<Avx2>, p: &[f64], q: &[f64]) -> [f64; K] {
    if K == 4 && avx2.is_some() {
        #[cfg(target_arch = "x86_64")]
        {
            let mut out = [0.0; K];
            // SAFETY: an `Avx2` exists only on a CPU with AVX2.
            out.copy_from_slice(&unsafe { avx2::dot(p, q) });
            return out;
        }
    }
    lanes_dot_any::<K>(p, q)
}

#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn lanes_dot_any<const K: usize>(p: &[f64], q: &[f64]) -> [f64; K] {
    let mut pq = [0.0; K];
    for (pc, qc) in p.as_chunks::<K>().0.iter().zip(q.as_chunks::<K>().0) {
        for g in 0..K {
            pq[g] += pc[g] * qc[g];
        }
    }
    pq
}

/// The vectors one CG step reads and writes, `K` interleaved lanes per node (`v[i·K + g]`).
struct CgStep<'a> {
    x: &'a mut [f64],
    r: &'a mut [f64],
    z: &'a mut [f64],
    p: &'a [f64],
    q: &'a [f64],
    inv_diag: &'a [f64],
}

/// Node `i` of a [`CgStep`]: `(x_i, r_i, z_i, p_i, q_i, D⁻¹_ii)`.
type CgNode<'s, const K: usize> = (
    &'s mut [f64; K],
    &'s mut [f64; K],
    &'s mut [f64; K],
    &'s [f64; K],
    &'s [f64; K],
    f64,
);

impl CgStep<'_> {
    #[inline(always)]
    fn nodes<const K: usize>(&mut self) -> impl Iterator<Item = CgNode<'_, K>> {
        self.x
            .as_chunks_mut::<K>()
            .0
            .iter_mut()
            .zip(self.r.as_chunks_mut::<K>().0.iter_mut())
            .zip(self.z.as_chunks_mut::<K>().0.iter_mut())
            .zip(
                self.p
                    .as_chunks::<K>()
                    .0
                    .iter()
                    .zip(self.q.as_chunks::<K>().0),
            )
            .zip(self.inv_diag)
            .map(|((((x, r), z), (p, q)), &d)| (x, r, z, p, q, d))
    }
}

/// The CG step: `x += a p`, `r −= a q`, `z = D⁻¹ r` per node; returns `(rᵀz, rᵀr)` per lane.
#[inline(always)]
fn cg_update<const K: usize>(
    avx2: Option<Avx2>,
    step: CgStep,
    a: [f64; K],
) -> ([f64; K], [f64; K]) {
    if K == 4 && avx2.is_some() {
        #[cfg(target_arch = "x86_64")]
        {
            let (mut rz, mut rr) = ([0.0; K], [0.0; K]);
            // SAFETY: an `Avx2` exists only on a CPU with AVX2.
            let (rz4, rr4) = unsafe { avx2::update(step, [a[0], a[1], a[2], a[3]]) };
            rz.copy_from_slice(&rz4);
            rr.copy_from_slice(&rr4);
            return (rz, rr);
        }
    }
    cg_update_any::<K>(step, a)
}

#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn cg_update_any<const K: usize>(mut step: CgStep, a: [f64; K]) -> ([f64; K], [f64; K]) {
    let mut rz = [0.0; K];
    let mut rr = [0.0; K];
    for (xc, rc, zc, pc, qc, id) in step.nodes::<K>() {
        for g in 0..K {
            xc[g] += a[g] * pc[g];
            rc[g] -= a[g] * qc[g];
            zc[g] = rc[g] * id;
            rz[g] += rc[g] * zc[g];
            rr[g] += rc[g] * rc[g];
        }
    }
    (rz, rr)
}

/// The new search direction `p = z + β p`.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn cg_direction<const K: usize>(avx2: Option<Avx2>, p: &mut [f64], z: &[f64], beta: [f64; K]) {
    if K == 4 && avx2.is_some() {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: an `Avx2` exists only on a CPU with AVX2.
            unsafe { avx2::direction(p, z, [beta[0], beta[1], beta[2], beta[3]]) };
            return;
        }
    }
    cg_direction_any::<K>(p, z, beta);
}

#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn cg_direction_any<const K: usize>(p: &mut [f64], z: &[f64], beta: [f64; K]) {
    for (pc, zc) in p
        .as_chunks_mut::<K>()
        .0
        .iter_mut()
        .zip(z.as_chunks::<K>().0)
    {
        for g in 0..K {
            pc[g] = zc[g] + beta[g] * pc[g];
        }
    }
}

/// The `K = 4` kernels on whole nodes: a node is one 256-bit vector.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::CgStep;
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_set1_pd, _mm256_setzero_pd,
        _mm256_storeu_pd, _mm256_sub_pd,
    };

    #[inline]
    #[target_feature(enable = "avx2")]
    fn load(v: &[f64; 4]) -> __m256d {
        // SAFETY: `v` is four readable f64 (an unaligned load).
        unsafe { _mm256_loadu_pd(v.as_ptr()) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn store(v: &mut [f64; 4], x: __m256d) {
        // SAFETY: `v` is four writable f64 (an unaligned store).
        unsafe { _mm256_storeu_pd(v.as_mut_ptr(), x) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn lanes(x: __m256d) -> [f64; 4] {
        let mut out = [0.0; 4];
        store(&mut out, x);
        out
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn dot(p: &[f64], q: &[f64]) -> [f64; 4] {
        let mut acc = _mm256_setzero_pd();
        for (pc, qc) in p.as_chunks::<4>().0.iter().zip(q.as_chunks::<4>().0) {
            acc = _mm256_add_pd(acc, _mm256_mul_pd(load(pc), load(qc)));
        }
        lanes(acc)
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn update(mut step: CgStep, a: [f64; 4]) -> ([f64; 4], [f64; 4]) {
        let a = load(&a);
        let (mut rz, mut rr) = (_mm256_setzero_pd(), _mm256_setzero_pd());
        for (xc, rc, zc, pc, qc, id) in step.nodes::<4>() {
            let xv = _mm256_add_pd(load(xc), _mm256_mul_pd(a, load(pc)));
            let rv = _mm256_sub_pd(load(rc), _mm256_mul_pd(a, load(qc)));
            let zv = _mm256_mul_pd(rv, _mm256_set1_pd(id));
            rz = _mm256_add_pd(rz, _mm256_mul_pd(rv, zv));
            rr = _mm256_add_pd(rr, _mm256_mul_pd(rv, rv));
            store(xc, xv);
            store(rc, rv);
            store(zc, zv);
        }
        (lanes(rz), lanes(rr))
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn direction(p: &mut [f64], z: &[f64], beta: [f64; 4]) {
        let b = load(&beta);
        for (pc, zc) in p
            .as_chunks_mut::<4>()
            .0
            .iter_mut()
            .zip(z.as_chunks::<4>().0)
        {
            store(pc, _mm256_add_pd(load(zc), _mm256_mul_pd(b, load(pc))));
        }
    }
}

/// Minimum-degree pivot choice over at most [`MASK_BITS`] nodes whose adjacency is one [`Mask`]
/// per node: the remaining nodes sit in one bucket mask per current degree, so a pivot is a
/// `trailing_zeros` and a degree change two mask operations (a scan over the remaining nodes
/// per pivot was 14 % of a paper-mode control step at N = 80). The choice is the rule the
/// factorizations always used: the smallest node of degree ≤ 1 if there is one, else the
/// smallest node of least degree.
#[derive(Clone, Debug, Default)]
struct MinDegree {
    /// `bucket[d]`: the remaining nodes of current degree `d`.
    bucket: Vec<Mask>,
    deg: Vec<u8>,
    /// Nodes not yet eliminated.
    remaining: Mask,
}

impl MinDegree {
    /// Start over on nodes `0..adj.len()` with degrees `|adj[i]|` (`adj[i]` excludes `i`).
    fn start(&mut self, adj: &[Mask]) {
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
    fn pop(&mut self) -> usize {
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
    fn add_fill(&mut self, i: usize, mut new: Mask) {
        let mut d = self.deg[i] as u32 - 1;
        while new != 0 {
            new &= new - 1;
            d += 1;
        }
        self.set_degree(i, d);
    }

    /// Remaining node `i` now has degree `d`.
    #[inline]
    fn set_degree(&mut self, i: usize, d: u32) {
        let bit = (1 as Mask) << i;
        self.bucket[self.deg[i] as usize] &= !bit;
        self.bucket[d as usize] |= bit;
        self.deg[i] = d as u8;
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

/// `H x = rhs` in place from the bitmask LDLᵀ of [`KktSolver::factor_small`], packed by
/// [`KktSolver::pack_small`], for `K` right-hand sides interleaved (`rhs[i * K + g]`: twins share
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

/// Cholesky `A = C Cᵀ` of a symmetric 3×3 block (its lower triangle is read), packed as
/// [`Chol3`]; the offending pivot when `A` is not numerically positive definite.
#[inline]
fn chol3(a: &Block) -> Result<Chol3, f64> {
    let ok = |d: f64| {
        if d.is_nan() || d <= 0.0 {
            Err(d)
        } else {
            Ok(d)
        }
    };
    let d0 = ok(a[0])?;
    let i0 = 1.0 / d0.sqrt();
    let (c10, c20) = (a[3] * i0, a[6] * i0);
    let d1 = ok(a[4] - c10 * c10)?;
    let i1 = 1.0 / d1.sqrt();
    let c21 = (a[7] - c20 * c10) * i1;
    let d2 = ok(a[8] - c20 * c20 - c21 * c21)?;
    Ok([i0, c10, i1, c20, c21, 1.0 / d2.sqrt()])
}

/// `z = C⁻¹ y` for a [`Chol3`] factor (forward substitution).
#[inline]
fn chol3_forward(c: &Chol3, y: [f64; 3]) -> [f64; 3] {
    let z0 = y[0] * c[0];
    let z1 = (y[1] - c[1] * z0) * c[2];
    let z2 = (y[2] - c[3] * z0 - c[4] * z1) * c[5];
    [z0, z1, z2]
}

/// `x = C⁻ᵀ y` for a [`Chol3`] factor (back substitution).
#[inline]
fn chol3_backward(c: &Chol3, y: [f64; 3]) -> [f64; 3] {
    let x2 = y[2] * c[5];
    let x1 = (y[1] - c[4] * x2) * c[2];
    let x0 = (y[0] - c[1] * x1 - c[3] * x2) * c[0];
    [x0, x1, x2]
}

/// `W = H C⁻ᵀ` for a 3×3 block `H` (row-major): each row `w` of `W` solves `C wᵀ = hᵀ`.
#[inline]
fn chol3_right_solve(c: &Chol3, h: &Block) -> Block {
    let mut w = [0.0; 9];
    for a in 0..3 {
        let r = chol3_forward(c, [h[3 * a], h[3 * a + 1], h[3 * a + 2]]);
        w[3 * a..3 * a + 3].copy_from_slice(&r);
    }
    w
}

/// `y −= W z` (the forward sweep's update of a later node).
#[inline]
fn sub_w_z(y: &mut [f64], w: &Block, z: &[f64; 3]) {
    for a in 0..3 {
        y[a] -= w[3 * a] * z[0] + w[3 * a + 1] * z[1] + w[3 * a + 2] * z[2];
    }
}

/// `y −= Wᵀ x` (the backward sweep's update from a later node).
#[inline]
fn sub_wt_x(y: &mut [f64; 3], w: &Block, x: &[f64]) {
    for (b, yb) in y.iter_mut().enumerate() {
        *yb -= w[b] * x[0] + w[3 + b] * x[1] + w[6 + b] * x[2];
    }
}

/// `H x = rhs` in place from the block factor of [`KktSolver::factor_block`] (`H = L Lᵀ` in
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

/// `P = X Yᵀ` of two 3×3 blocks (row-major), each entry summed in index order.
#[inline]
fn mul_abt(x: &Block, y: &Block) -> Block {
    let mut p = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            p[3 * r + c] =
                x[3 * r] * y[3 * c] + x[3 * r + 1] * y[3 * c + 1] + x[3 * r + 2] * y[3 * c + 2];
        }
    }
    p
}

/// `H x = rhs` in place from the list block factor of [`KktSolver::factor_block_list`]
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

/// `H x = rhs` in place from the list LDLᵀ of [`KktSolver::factor_sparse`].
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

/// Branch-free acceptance test with exactly the accept set of [`validate`] (which runs only when
/// this one fails, to name the offender; its row rules are [`row_error`]'s).
///
/// `rows[..full.start]` are known valid but for `b̂` (equal to a validated structure): only
/// their `b̂` is checked; so are the masses when `masses_known`. `rows[full.end..]` are not
/// checked here (the caller's analysis checks them, [`row_error`]).
fn quick_valid<const C: usize>(
    m_diag: &[f64],
    f_nc: &[f64],
    rows: &[Row<C>],
    full: std::ops::Range<usize>,
    masses_known: bool,
    xdot: &[f64],
    lambda: &[f64],
) -> bool {
    let n = m_diag.len();
    if f_nc.len() != n || xdot.len() != n || lambda.len() != rows.len() || n >= NONE as usize {
        return false;
    }
    let ok_m = masses_known || m_diag.iter().all(|&m| m > 0.0 && m <= f64::MAX);
    let ok_f = f_nc.iter().fold(true, |ok, &f| ok & f.is_finite());
    let ok_b = rows[..full.start]
        .iter()
        .fold(true, |ok, r| ok & r.b_hat.is_finite());
    let ok_r = rows[full].iter().fold(true, |ok, r| {
        let len = r.len as usize;
        let mut o = ok & (len <= C) & r.alpha.is_finite() & (r.alpha > 0.0);
        o &= r.b_hat.is_finite();
        for e in 0..len.min(C) {
            o &= ((r.col[e] as usize) < n) & r.val[e].is_finite();
        }
        o
    });
    ok_m & ok_f & ok_b & ok_r
}

/// Appends the structure of validated `rows` (all but `b̂`) to `out`, row after row: `len`,
/// α's bits, then per entry its column and its value's bits.
fn push_structure<const C: usize>(out: &mut Vec<u64>, rows: &[Row<C>]) {
    for r in rows {
        out.push(u64::from(r.len));
        out.push(r.alpha.to_bits());
        for e in 0..r.len as usize {
            out.push(u64::from(r.col[e]));
            out.push(r.val[e].to_bits());
        }
    }
}

/// The first row of `rows` whose structure is not the one stored in `words` by
/// [`push_structure`], with its word offset; `None` if every row (and their number) is equal,
/// bit for bit. Rows past the stored ones, or fewer of them, differ.
fn first_difference<const C: usize>(words: &[u64], rows: &[Row<C>]) -> Option<(usize, usize)> {
    let mut o = 0;
    for (k, r) in rows.iter().enumerate() {
        let len = r.len as usize;
        let Some(w) = words.get(o..o + 2 + 2 * len) else {
            return Some((k, o));
        };
        // A stored row has len ≤ its capacity, so a longer one differs here, before its
        // entries are read.
        if (w[0] ^ u64::from(r.len)) | (w[1] ^ r.alpha.to_bits()) != 0 {
            return Some((k, o));
        }
        let mut d = 0;
        for e in 0..len {
            d |= (w[2 + 2 * e] ^ u64::from(r.col[e])) | (w[3 + 2 * e] ^ r.val[e].to_bits());
        }
        if d != 0 {
            return Some((k, o));
        }
        o += 2 + 2 * len;
    }
    (o != words.len()).then_some((rows.len(), o))
}

fn validate<const C: usize>(
    m_diag: &[f64],
    f_nc: &[f64],
    rows: &[Row<C>],
    xdot: &[f64],
    lambda: &[f64],
) -> Result<(), KktError> {
    let n = m_diag.len();
    let dim = |what, expected, got| {
        if expected == got {
            Ok(())
        } else {
            Err(KktError::Dimension {
                what,
                expected,
                got,
            })
        }
    };
    dim("f_nc", n, f_nc.len())?;
    dim("xdot", n, xdot.len())?;
    dim("lambda", rows.len(), lambda.len())?;
    if n >= NONE as usize {
        return Err(KktError::ColumnTooLarge { col: n });
    }
    for (c, &m) in m_diag.iter().enumerate() {
        if !(m.is_finite() && m > 0.0) {
            return Err(KktError::BadMass { col: c, value: m });
        }
    }
    if let Some(i) = f_nc.iter().position(|v| !v.is_finite()) {
        return Err(KktError::NonFinite {
            what: "f_nc",
            index: i,
        });
    }
    for (k, r) in rows.iter().enumerate() {
        if let Some(e) = row_error(k, r, n) {
            return Err(e);
        }
    }
    Ok(())
}

/// The first rule row `k` breaks (in the order [`validate`] reports them), `None` if it is
/// valid. [`quick_valid`] checks the same rules without branches.
fn row_error<const C: usize>(k: usize, r: &Row<C>, n: usize) -> Option<KktError> {
    let len = r.len as usize;
    if len > C {
        return Some(KktError::BadRowLen {
            row: k,
            len,
            max: C,
        });
    }
    if !(r.alpha.is_finite() && r.alpha > 0.0) {
        return Some(KktError::BadAlpha {
            row: k,
            value: r.alpha,
        });
    }
    if !r.b_hat.is_finite() {
        return Some(KktError::NonFinite {
            what: "b_hat",
            index: k,
        });
    }
    for e in 0..len {
        if r.col[e] as usize >= n {
            return Some(KktError::ColumnOutOfRange {
                row: k,
                col: r.col[e] as usize,
                n,
            });
        }
        if !r.val[e].is_finite() {
            return Some(KktError::NonFinite {
                what: "row value",
                index: k,
            });
        }
    }
    None
}

/// The generalized control force `f_c = −Aᵀ λ` (eq. 6) accumulated into `out` (length n).
pub fn constraint_force<const C: usize>(
    rows: &[Row<C>],
    lambda: &[f64],
    out: &mut [f64],
) -> Result<(), KktError> {
    if lambda.len() != rows.len() {
        return Err(KktError::Dimension {
            what: "lambda",
            expected: rows.len(),
            got: lambda.len(),
        });
    }
    out.iter_mut().for_each(|v| *v = 0.0);
    for (k, r) in rows.iter().enumerate() {
        for (c, v) in r.entries() {
            let slot = out.get_mut(c).ok_or(KktError::ColumnOutOfRange {
                row: k,
                col: c,
                n: lambda.len(),
            })?;
            *slot -= v * lambda[k];
        }
    }
    Ok(())
}

// ------------------------------------------------------------------------------------------------
// Dense literal reference
// ------------------------------------------------------------------------------------------------

/// Dense `(A, b̂, α)` of a row set.
pub type DenseRows = (DMatrix<f64>, DVector<f64>, DVector<f64>);

/// The rows as dense `A` (C × n_cols), `b̂` and `α`.
pub fn rows_to_dense<const C: usize>(
    n_cols: usize,
    rows: &[Row<C>],
) -> Result<DenseRows, KktError> {
    let mut a = DMatrix::zeros(rows.len(), n_cols);
    let mut b = DVector::zeros(rows.len());
    let mut al = DVector::zeros(rows.len());
    for (k, r) in rows.iter().enumerate() {
        for (c, v) in r.entries() {
            if c >= n_cols {
                return Err(KktError::ColumnOutOfRange {
                    row: k,
                    col: c,
                    n: n_cols,
                });
            }
            a[(k, c)] += v;
        }
        b[k] = r.b_hat;
        al[k] = r.alpha;
    }
    Ok((a, b, al))
}

/// Literal eq. 12: builds `[[M, Aᵀ], [A, −diag(α)]]` and solves it by LU. `None` on mismatched
/// dimensions or a singular matrix.
pub fn solve_dense(
    m: &DMatrix<f64>,
    f_nc: &DVector<f64>,
    a: &DMatrix<f64>,
    b_hat: &DVector<f64>,
    alpha: &DVector<f64>,
) -> Option<KktSolution> {
    let n = m.nrows();
    let c = a.nrows();
    if m.ncols() != n || f_nc.len() != n || a.ncols() != n || b_hat.len() != c || alpha.len() != c {
        return None;
    }
    let mut k = DMatrix::zeros(n + c, n + c);
    k.view_mut((0, 0), (n, n)).copy_from(m);
    k.view_mut((0, n), (n, c)).copy_from(&a.transpose());
    k.view_mut((n, 0), (c, n)).copy_from(a);
    for i in 0..c {
        k[(n + i, n + i)] = -alpha[i];
    }
    let mut rhs = DVector::zeros(n + c);
    rhs.rows_mut(0, n).copy_from(f_nc);
    rhs.rows_mut(n, c).copy_from(b_hat);
    let sol = k.lu().solve(&rhs)?;
    if !sol.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(KktSolution {
        xdot: sol.rows(0, n).into_owned(),
        lambda: sol.rows(n, c).into_owned(),
    })
}

/// `u = −B⁻¹ Aᵀ λ` (§III-E) by LU of `B`; `None` if `B` is singular or dimensions differ.
pub fn control_dense(
    b: &DMatrix<f64>,
    a: &DMatrix<f64>,
    lambda: &DVector<f64>,
) -> Option<DVector<f64>> {
    if !b.is_square() || b.nrows() != a.ncols() || a.nrows() != lambda.len() {
        return None;
    }
    let rhs = -(a.transpose() * lambda);
    let u = b.clone().lu().solve(&rhs)?;
    u.iter().all(|v| v.is_finite()).then_some(u)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{seq::SliceRandom, Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[derive(Clone)]
    struct System {
        m: Vec<f64>,
        f: Vec<f64>,
        rows: Vec<Row>,
    }

    fn rel(a: &[f64], b: &[f64]) -> f64 {
        let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
        let n: f64 = b.iter().map(|y| y * y).sum::<f64>();
        (d / n.max(1e-300)).sqrt()
    }

    /// Columns shuffled and split into blocks of the given sizes (plus `free` untouched columns);
    /// each block gets random rows inside it (connected through a chain so it is one component),
    /// with duplicates, collinear copies and mixed α.
    fn block_system(rng: &mut ChaCha8Rng, sizes: &[usize], free: usize, extra: f64) -> System {
        let n: usize = sizes.iter().sum::<usize>() + free;
        let mut perm: Vec<usize> = (0..n).collect();
        perm.shuffle(rng);
        let m: Vec<f64> = (0..n).map(|_| rng.gen_range(0.5..6.0)).collect();
        let f: Vec<f64> = (0..n).map(|_| rng.gen_range(-50.0..50.0)).collect();
        let mean_m = m.iter().sum::<f64>() / n as f64;
        let mut rows = Vec::new();
        let mut at = 0;
        for &s in sizes {
            let cols = &perm[at..at + s];
            at += s;
            let alpha = |rng: &mut ChaCha8Rng| mean_m * [1e-4, 3e-4, 1e-3][rng.gen_range(0..3)];
            // Chain so the block is connected; lone columns get a single row.
            if s == 1 {
                rows.push(Row::single(
                    cols[0] as u32,
                    1.0,
                    rng.gen_range(-9.0..9.0),
                    alpha(rng),
                ));
            }
            for w in cols.windows(2) {
                let (a, b) = (rng.gen_range(0.5..2.0), rng.gen_range(-2.0..-0.5));
                let r = Row::new(
                    &[(w[0], a), (w[1], b)],
                    rng.gen_range(-9.0..9.0),
                    alpha(rng),
                );
                rows.push(r.unwrap());
            }
            let k = (extra * s as f64).round() as usize;
            for _ in 0..k {
                let len = rng.gen_range(1..=s.min(MAX_ROW_NNZ));
                let entries: Vec<(usize, f64)> = cols
                    .choose_multiple(rng, len)
                    .map(|&c| (c, rng.gen_range(-2.0..2.0)))
                    .collect();
                let r = Row::new(&entries, rng.gen_range(-9.0..9.0), alpha(rng)).unwrap();
                rows.push(r);
                match rng.gen_range(0..4) {
                    0 => rows.push(r), // exact duplicate
                    1 => {
                        // collinear copy, different b̂ and α (inconsistent: regularization decides)
                        let mut c = r;
                        let s = rng.gen_range(-3.0..3.0);
                        c.val.iter_mut().for_each(|v| *v *= s);
                        c.b_hat = rng.gen_range(-9.0..9.0);
                        c.alpha = alpha(rng);
                        rows.push(c);
                    }
                    _ => {}
                }
            }
        }
        rows.shuffle(rng);
        System { m, f, rows }
    }

    fn dense_ref(s: &System) -> KktSolution {
        let n = s.m.len();
        let (a, b, al) = rows_to_dense(n, &s.rows).unwrap();
        let m = DMatrix::from_diagonal(&DVector::from_vec(s.m.clone()));
        solve_dense(&m, &DVector::from_vec(s.f.clone()), &a, &b, &al).unwrap()
    }

    fn fast(solver: &mut KktSolver, s: &System) -> (Vec<f64>, Vec<f64>, SolveStats) {
        let mut x = vec![f64::NAN; s.m.len()];
        let mut l = vec![f64::NAN; s.rows.len()];
        let st = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        (x, l, st)
    }

    fn assert_equal(s: &System, solver: &mut KktSolver, tag: &str) -> SolveStats {
        let r = dense_ref(s);
        let (x, l, st) = fast(solver, s);
        let (ex, el) = (rel(&x, r.xdot.as_slice()), rel(&l, r.lambda.as_slice()));
        if std::env::var("KKT_VERBOSE").is_ok() {
            println!("{tag}: rel err xdot {ex:e}, lambda {el:e}, {st:?}");
        }
        assert!(
            ex < 1e-9 && el < 1e-9,
            "{tag}: rel err xdot {ex:e}, lambda {el:e}, {st:?}"
        );
        st
    }

    #[test]
    fn fast_equals_dense_on_random_block_systems() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // 64 / 256: the bitmask, list and CG paths all get components; the default solver
        // (bitmask up to 128 columns) takes every one of these directly.
        let mut solver = KktSolver::new().with_dense_max(64).with_direct_max(256);
        let mut cg = KktSolver::new()
            .with_dense_max(64)
            .with_large_method(LargeMethod::Cg);
        let mut default = KktSolver::new();
        let (mut saw_dense, mut saw_sparse, mut saw_cg, mut saw_lone) =
            (false, false, false, false);
        for case in 0..40 {
            let mut sizes: Vec<usize> = (0..rng.gen_range(1..8))
                .map(|_| match rng.gen_range(0..4) {
                    0 => 1,
                    1 => rng.gen_range(2..6),
                    2 => rng.gen_range(6..40),
                    _ => rng.gen_range(49..90), // > dense_max: CG
                })
                .collect();
            sizes.shuffle(&mut rng);
            let free = rng.gen_range(0..5);
            let extra = rng.gen_range(0.0..2.5);
            let s = block_system(&mut rng, &sizes, free, extra);
            let st = assert_equal(&s, &mut solver, &format!("case {case} sizes {sizes:?}"));
            assert_eq!(st.components, sizes.len());
            assert_eq!(st.free_columns, free);
            assert_eq!(st.largest_component, *sizes.iter().max().unwrap());
            assert_eq!(st.cg_components, 0);
            let big = sizes.iter().filter(|&&s| s > 64).count();
            assert_eq!(st.sparse_components, big);
            let st_cg = assert_equal(&s, &mut cg, &format!("cg case {case} sizes {sizes:?}"));
            assert_eq!(st_cg.cg_components, big);
            let st_def = assert_equal(&s, &mut default, &format!("default case {case}"));
            let multi = sizes.iter().filter(|&&s| s > 1).count();
            assert_eq!(
                (
                    st_def.dense_components,
                    st_def.sparse_components,
                    st_def.cg_components
                ),
                (multi, 0, 0)
            );
            saw_dense |= st.dense_components > 0;
            saw_sparse |= st.sparse_components > 0;
            saw_cg |= st_cg.cg_components > 0;
            saw_lone |= sizes.contains(&1);
        }
        assert!(saw_dense && saw_sparse && saw_cg && saw_lone);
    }

    #[test]
    fn tall_rank_deficient_rows_both_paths() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (dense_max, method) in [
            (48, LargeMethod::Direct),
            (1, LargeMethod::Cg),
            (1, LargeMethod::Direct),
        ] {
            let mut solver = KktSolver::new()
                .with_dense_max(dense_max)
                .with_large_method(method);
            for case in 0..10 {
                // 3-5 columns, ~6 rows per column with duplicates and collinear copies.
                let sz = rng.gen_range(3..6);
                let s = block_system(&mut rng, &[sz], 0, 6.0);
                let n = s.m.len();
                assert!(
                    s.rows.len() > 2 * n,
                    "tall: {} rows, {n} cols",
                    s.rows.len()
                );
                let st = assert_equal(&s, &mut solver, &format!("dm {dense_max} case {case}"));
                let large = dense_max == 1;
                assert_eq!(st.cg_components > 0, large && method == LargeMethod::Cg);
                assert_eq!(
                    st.sparse_components > 0,
                    large && method == LargeMethod::Direct
                );
            }
        }
    }

    #[test]
    fn cg_path_equals_dense() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut solver = KktSolver::new()
            .with_dense_max(1)
            .with_large_method(LargeMethod::Cg);
        for case in 0..15 {
            let sizes = [rng.gen_range(2..30), rng.gen_range(2..120), 1];
            let extra = rng.gen_range(0.0..3.0);
            let s = block_system(&mut rng, &sizes, 2, extra);
            let st = assert_equal(&s, &mut solver, &format!("case {case}"));
            assert_eq!(st.cg_components, 2);
            assert!(st.cg_iterations > 0);
        }
    }

    /// CG from the previous solution (a control loop's next tick: `b̂` moved a little) and
    /// from garbage: both equal the dense solve; the near start needs fewer iterations.
    #[test]
    fn cg_warm_start_equals_dense() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut s = swarm3(&mut rng, 100, 4.0, [1.0; 3], [1.0; 3]);
        let mut solver = KktSolver::new()
            .with_dense_max(1)
            .with_large_method(LargeMethod::Cg);
        let mut x = vec![f64::NAN; s.m.len()];
        let mut l = vec![0.0; s.rows.len()];
        let cold = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        assert!(cold.cg_components > 0, "{cold:?}");
        for r in s.rows.iter_mut() {
            r.b_hat *= 1.0 + 1e-3 * rng.gen_range(-1.0..1.0);
        }
        let reference = dense_ref(&s);
        let warm = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        assert!(rel(&x, reference.xdot.as_slice()) < 1e-9);
        assert!(rel(&l, reference.lambda.as_slice()) < 1e-9);
        assert!(
            warm.cg_iterations < cold.cg_iterations,
            "warm {warm:?} cold {cold:?}"
        );
        x.iter_mut().for_each(|v| *v = 1e6);
        let garbage = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        assert!(rel(&x, reference.xdot.as_slice()) < 1e-9, "{garbage:?}");
        solver.warm_start = false;
        x.iter_mut().for_each(|v| *v = 1e6);
        solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        assert!(rel(&x, reference.xdot.as_slice()) < 1e-9);
    }

    /// A large component whose rows mix priorities (α spread 10⁶, safe mode) is factored, not
    /// handed to CG; with a single priority the same component takes CG.
    #[test]
    fn mixed_priorities_take_the_direct_path() {
        let mut rng = ChaCha8Rng::seed_from_u64(37);
        let mut s = swarm_axis(&mut rng, 300, 0.9);
        let single = assert_equal(&s, &mut KktSolver::new(), "one priority");
        assert!(
            single.cg_components > 0 && single.sparse_components == 0,
            "{single:?}"
        );
        for r in s.rows.iter_mut().filter(|r| r.len == 2).step_by(3) {
            r.alpha *= 1e-6;
        }
        let mixed = assert_equal(&s, &mut KktSolver::new(), "mixed priorities");
        assert!(
            mixed.cg_components == 0 && mixed.sparse_components > 0,
            "{mixed:?}"
        );
    }

    #[test]
    fn sparse_direct_path_equals_dense() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut solver = KktSolver::new().with_dense_max(1).with_direct_max(256);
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

    /// Per axis: N drones, each a tracking row on its column, and pair rows `±(ẋ_i − ẋ_j)`
    /// between near neighbours (positions on a line so components can be long).
    fn swarm_axis(rng: &mut ChaCha8Rng, n: usize, pair_prob: f64) -> System {
        let m = vec![1.0; n];
        let alpha = 1.0 / 1e4;
        let f: Vec<f64> = (0..n).map(|_| rng.gen_range(-10.0..10.0)).collect();
        let mut rows: Vec<Row> = (0..n)
            .map(|i| Row::single(i as u32, 1.0, rng.gen_range(-20.0..20.0), alpha))
            .collect();
        for i in 0..n {
            for j in i + 1..(i + 4).min(n) {
                if rng.gen_bool(pair_prob) {
                    let v = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
                    rows.push(Row::pair(
                        i as u32,
                        j as u32,
                        v,
                        rng.gen_range(-30.0..30.0),
                        alpha,
                    ));
                }
            }
        }
        System { m, f, rows }
    }

    #[test]
    fn swarm_like_axis_all_paths() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (n, p) in [(80, 0.2), (200, 0.5), (300, 0.9)] {
            let s = swarm_axis(&mut rng, n, p);
            let st = assert_equal(&s, &mut KktSolver::new(), &format!("n {n}"));
            assert_equal(
                &s,
                &mut KktSolver::new().with_dense_max(1),
                &format!("sparse n {n}"),
            );
            assert_equal(
                &s,
                &mut KktSolver::new()
                    .with_dense_max(1)
                    .with_large_method(LargeMethod::Cg),
                &format!("cg n {n}"),
            );
            assert_equal(
                &s,
                &mut KktSolver::new().with_dense_max(64),
                &format!("dn n {n}"),
            );
            println!("swarm axis n={n} p={p}: {st:?}");
        }
    }

    #[test]
    fn rows_met_as_alpha_goes_to_zero() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut solver = KktSolver::new();
        for case in 0..10 {
            let n = 12;
            let x_star: Vec<f64> = (0..n).map(|_| rng.gen_range(-5.0..5.0)).collect();
            let m: Vec<f64> = (0..n).map(|_| rng.gen_range(0.5..6.0)).collect();
            let f: Vec<f64> = (0..n).map(|_| rng.gen_range(-50.0..50.0)).collect();
            // Consistent rows, tall and with duplicates: b̂ = a · x*.
            let mut rows = Vec::new();
            for _ in 0..20 {
                let len = rng.gen_range(1..=4);
                let e: Vec<(usize, f64)> = (0..len)
                    .map(|_| (rng.gen_range(0..n), rng.gen_range(-2.0..2.0)))
                    .collect();
                let mut r = Row::new(&e, 0.0, 1e-11).unwrap();
                r.b_hat = r.dot(&x_star);
                rows.push(r);
                if rng.gen_bool(0.3) {
                    rows.push(r);
                }
            }
            let mut x = vec![0.0; n];
            let mut l = vec![0.0; rows.len()];
            solver.solve(&m, &f, &rows, &mut x, &mut l).unwrap();
            let bn = rows.iter().map(|r| r.b_hat.abs()).fold(1.0, f64::max);
            for (k, r) in rows.iter().enumerate() {
                let v = r.dot(&x) - r.b_hat;
                assert!(v.abs() < 1e-7 * bn, "case {case} row {k}: residual {v}");
            }
            // With small α the KKT solution is the constrained minimizer: the force on the free
            // part vanishes (M ẋ − f = −Aᵀλ lies in the row space), checked via the dense path.
            let s = System { m, f, rows };
            let r = dense_ref(&s);
            assert!(rel(&x, r.xdot.as_slice()) < 1e-6);
        }
    }

    #[test]
    fn control_from_fast_lambda_equals_dense_control() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let s = block_system(&mut rng, &[1, 3, 7, 60], 3, 1.5);
        let n = s.m.len();
        let mut b = DMatrix::<f64>::from_fn(n, n, |_, _| rng.gen_range(-1.0..1.0));
        for i in 0..n {
            b[(i, i)] += 4.0; // diagonally dominant: invertible
        }
        let r = dense_ref(&s);
        let (a, _, _) = rows_to_dense(n, &s.rows).unwrap();
        let u_ref = control_dense(&b, &a, &r.lambda).unwrap();
        let (_, l, _) = fast(&mut KktSolver::new(), &s);
        let mut fc = vec![0.0; n];
        constraint_force(&s.rows, &l, &mut fc).unwrap();
        let u = b.clone().lu().solve(&DVector::from_vec(fc)).unwrap();
        assert!(rel(u.as_slice(), u_ref.as_slice()) < 1e-9);
        // B u = −Aᵀλ holds for the reference itself.
        let res = &b * &u_ref + a.transpose() * &r.lambda;
        assert!(res.norm() < 1e-9 * u_ref.norm());
        assert!(control_dense(&DMatrix::zeros(n, n), &a, &r.lambda).is_none());
    }

    #[test]
    fn control_force_is_minus_a_transpose_lambda() {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        // Direct paths only: bit for bit `constraint_force`, also on a reused structure.
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let s = block_system(&mut rng, &[1, 3, 7, 60], 3, 1.5);
        let mut solver = KktSolver::new();
        for _ in 0..2 {
            let (x, l, _) = fast(&mut solver, &s);
            let (mut fc, mut fc_ref) = (vec![f64::NAN; s.m.len()], vec![0.0; s.m.len()]);
            solver
                .control_force(&s.m, &s.f, &s.rows, &x, &l, &mut fc)
                .unwrap();
            constraint_force(&s.rows, &l, &mut fc_ref).unwrap();
            assert_eq!(bits(&fc), bits(&fc_ref));
        }
        // A crowded swarm with a CG component: its columns take M ẋ − f_nc, the others (small
        // components of yaw columns tied in pairs) the rows.
        let mut s = swarm3(&mut rng, 200, 5.0, [1.0; 3], [1.0; 3]);
        for i in 0..10u32 {
            let b = rng.gen_range(-3.0..3.0);
            s.rows.push(Row::pair(8 * i + 3, 8 * i + 7, 1.0, b, 1e-4));
        }
        let mut solver = KktSolver::new().with_large_method(LargeMethod::Cg);
        let (x, l, st) = fast(&mut solver, &s);
        assert!(st.cg_components >= 3 && st.dense_components > 0, "{st:?}");
        let n = s.m.len();
        let mut fc = vec![f64::NAN; n];
        solver
            .control_force(&s.m, &s.f, &s.rows, &x, &l, &mut fc)
            .unwrap();
        let mut from_rows = vec![0.0; n];
        constraint_force(&s.rows, &l, &mut from_rows).unwrap();
        let (mut from_m, mut from_r) = (0, 0);
        for c in 0..n {
            let first_row = s.m[c] * x[c] - s.f[c];
            if fc[c].to_bits() == first_row.to_bits() && fc[c] != from_rows[c] {
                from_m += 1;
            } else {
                assert_eq!(fc[c].to_bits(), from_rows[c].to_bits(), "column {c}");
                from_r += 1;
            }
        }
        assert!(from_m > 0 && from_r > 0, "{from_m} {from_r}");
        // The same force either way, up to CG's residual amplified by 1/α in λ (the dense
        // comparison of the control is tests/bench_equality.rs).
        assert!(rel(&fc, &from_rows) < 1e-6, "{}", rel(&fc, &from_rows));
        // Sizes that do not match the last solve are an error, not a panic.
        let err = solver.control_force(&s.m, &s.f, &s.rows, &x, &l[1..], &mut fc);
        assert!(
            matches!(err, Err(KktError::Dimension { what: "lambda", .. })),
            "{err:?}"
        );
    }

    #[test]
    fn steady_state_does_not_grow_buffers() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let s = block_system(&mut rng, &[1, 2, 5, 70, 30], 4, 1.0);
        for method in [LargeMethod::Direct, LargeMethod::Cg] {
            let mut solver = KktSolver::new().with_large_method(method);
            let _ = fast(&mut solver, &s);
            assert_buffers_stay(&mut solver, &s, &format!("{method:?}"), |v| {
                vec![
                    addr(&v.parent),
                    addr(&v.rows_sorted),
                    addr(&v.cols),
                    addr(&v.dense),
                    addr(&v.cg_p),
                    addr(&v.lc_nb),
                    addr(&v.local),
                    addr(&v.sp_adj),
                    addr(&v.l_idx),
                    addr(&v.l_val),
                    addr(&v.dense_rhs),
                    addrs(&v.sp_adj),
                    addr(&v.prev_struct),
                    addr(&v.sf_val),
                    addr(&v.sf_idx),
                    addr(&v.ss_val),
                    addr(&v.ss_idx),
                ]
            });
        }
    }

    fn addr<T>(v: &[T]) -> usize {
        v.as_ptr() as usize
    }

    /// The heap addresses of nested buffers, combined.
    fn addrs<T>(v: &[Vec<T>]) -> usize {
        v.iter().map(|a| addr(a)).fold(0, usize::wrapping_add)
    }

    /// Solves `s` (once solved with `solver`) three times more factoring afresh, then three
    /// times reusing the factors, and asserts that none of the `buffers` moved: the steady state
    /// does not allocate.
    fn assert_buffers_stay(
        solver: &mut KktSolver,
        s: &System,
        tag: &str,
        buffers: impl Fn(&KktSolver) -> Vec<usize>,
    ) {
        let before = buffers(solver);
        for reuse in [false, true] {
            solver.reuse_factors = reuse;
            for _ in 0..3 {
                let _ = fast(solver, s);
            }
            assert_eq!(before, buffers(solver), "{tag}, reuse {reuse}");
        }
    }

    /// The paper's swarm on all axes: drone i owns columns 4i..4i+3 (M = m, m, m, I_z), three
    /// tracking rows, and three pair rows per pair within the cuboid `r` (positions uniform in
    /// a cube of the given edge). `alpha_axis`/`mass_axis` scale α and m per axis to break the
    /// symmetry between the x, y and z systems.
    fn swarm3(
        rng: &mut ChaCha8Rng,
        n: usize,
        edge: f64,
        alpha_axis: [f64; 3],
        mass_axis: [f64; 3],
    ) -> System {
        let (alpha, r) = (1e-4, 1.0);
        let p: Vec<[f64; 3]> = (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.gen_range(0.0..edge)))
            .collect();
        let mut m = Vec::new();
        for _ in 0..n {
            m.extend_from_slice(&[mass_axis[0], mass_axis[1], mass_axis[2], 0.2]);
        }
        let f: Vec<f64> = (0..4 * n).map(|_| rng.gen_range(-5.0..5.0)).collect();
        let mut rows = Vec::new();
        for i in 0..n {
            for (a, s) in alpha_axis.iter().enumerate() {
                let c = (4 * i + a) as u32;
                let b = rng.gen_range(-50.0..50.0);
                rows.push(Row::single(c, 1.0, b, alpha * s));
            }
        }
        for i in 0..n {
            for j in i + 1..n {
                let d = [0, 1, 2].map(|a| p[i][a] - p[j][a]);
                if d.iter().all(|v| v.abs() < r) {
                    for (a, da) in d.iter().enumerate() {
                        let sgn = if *da >= 0.0 { 1.0 } else { -1.0 };
                        rows.push(Row::pair(
                            (4 * i + a) as u32,
                            (4 * j + a) as u32,
                            sgn,
                            rng.gen_range(-80.0..80.0),
                            alpha * alpha_axis[a],
                        ));
                    }
                }
            }
        }
        System { m, f, rows }
    }

    #[test]
    fn kernels_agree_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        {
            let Some(avx2) = Avx2::detect() else {
                eprintln!("no AVX2 on this CPU: only the scalar kernels run");
                return;
            };
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            for nodes in [0, 1, 7, 64, 301] {
                // Values over many magnitudes, so that any change of order or fusion shows.
                let mut v = || -> Vec<f64> {
                    (0..4 * nodes)
                        .map(|_| rng.gen_range(-1.0..1.0) * 10f64.powi(rng.gen_range(-8..9)))
                        .collect()
                };
                let (x, r, z, p, q) = (v(), v(), v(), v(), v());
                let inv_diag: Vec<f64> = (0..nodes).map(|_| rng.gen_range(0.1..3.0)).collect();
                let (a, beta) = ([0.3, -1.7e-3, 0.0, 12.5], [0.9, 0.0, 1e-6, 3.1]);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();

                let d1 = lanes_dot::<4>(Some(avx2), &p, &q);
                let d0 = lanes_dot_any::<4>(&p, &q);
                assert_eq!(bits(&d1), bits(&d0), "dot, {nodes} nodes");

                let (mut x1, mut r1, mut z1) = (x.clone(), r.clone(), z.clone());
                let (mut x0, mut r0, mut z0) = (x.clone(), r.clone(), z.clone());
                let step = |x, r, z| CgStep {
                    x,
                    r,
                    z,
                    p: &p,
                    q: &q,
                    inv_diag: &inv_diag,
                };
                let s1 = cg_update::<4>(Some(avx2), step(&mut x1, &mut r1, &mut z1), a);
                let s0 = cg_update_any::<4>(step(&mut x0, &mut r0, &mut z0), a);
                assert_eq!(bits(&s1.0), bits(&s0.0), "rᵀz, {nodes} nodes");
                assert_eq!(bits(&s1.1), bits(&s0.1), "rᵀr, {nodes} nodes");
                for (w1, w0, what) in [(&x1, &x0, "x"), (&r1, &r0, "r"), (&z1, &z0, "z")] {
                    assert_eq!(bits(w1), bits(w0), "{what}, {nodes} nodes");
                }
                if nodes > 0 {
                    assert_ne!(bits(&x1), bits(&x), "the update changed x");
                }

                let (mut p1, mut p0) = (p.clone(), p.clone());
                cg_direction::<4>(Some(avx2), &mut p1, &z, beta);
                cg_direction_any::<4>(&mut p0, &z, beta);
                assert_eq!(bits(&p1), bits(&p0), "direction, {nodes} nodes");
            }
        }
    }

    #[test]
    fn simd_cg_equals_scalar_cg_bit_for_bit() {
        // A crowded swarm whose x, y, z components go to CG together (three twins in four
        // lanes), and one without twins (one lane); on a CPU without AVX2 both runs are scalar.
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        let s = swarm3(&mut rng, 200, 5.0, [1.0; 3], [1.0; 3]);
        for twin_shifts in [3, 0] {
            let solve = |simd: bool| {
                let mut solver = KktSolver::new()
                    .with_large_method(LargeMethod::Cg)
                    .with_twin_shifts(twin_shifts);
                solver.simd = simd;
                fast(&mut solver, &s)
            };
            let (x1, l1, st1) = solve(true);
            let (x0, l0, st0) = solve(false);
            assert!(st1.cg_components >= 3, "{st1:?}");
            assert_eq!(st1.twin_components > 0, twin_shifts > 0, "{st1:?}");
            assert_eq!(st1.cg_iterations, st0.cg_iterations);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&x1), bits(&x0), "ẋ, twin_shifts {twin_shifts}");
            assert_eq!(bits(&l1), bits(&l0), "λ, twin_shifts {twin_shifts}");
        }
    }

    /// The compact `H` of `rows` over `nodes` columns of masses `m`, as `cg_run` builds it
    /// (identity local numbering), with the edges and weights handed to `solver` for
    /// [`KktSolver::build_adjacency`]. Returns `(d0, start, col, val, ia)`.
    #[allow(clippy::type_complexity)]
    fn compact_of(
        solver: &mut KktSolver,
        nodes: usize,
        m: &[f64],
        rows: &[Row],
    ) -> (Vec<f64>, Vec<u32>, Vec<u32>, Vec<f64>, Vec<f64>) {
        let local: Vec<u32> = (0..nodes as u32).collect();
        let mut rhs = vec![0.0; nodes];
        let mut d0 = Vec::new();
        let (mut start, mut col, mut val, mut ia) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut edge, mut w) = (Vec::new(), Vec::new());
        let mut build = CompactBuild {
            local: &local,
            d0: &mut d0,
            start: &mut start,
            col: &mut col,
            val: &mut val,
            ia: &mut ia,
            edge: &mut edge,
            w: &mut w,
            rhs: &mut rhs,
        };
        build.clear();
        build.d0.extend_from_slice(m);
        for r in rows {
            build.row::<1, MAX_ROW_NNZ>(r, 0);
        }
        solver.lc_edge = edge;
        solver.lc_w = w;
        (d0, start, col, val, ia)
    }

    /// A random graph's system over `nodes` columns: masses, a one-entry row per column, pair
    /// rows `v ẋ_i − v ẋ_j` on each pair with probability `p` (all on two nodes; both
    /// orientations; `v = 1` when `uniform`), one α. Returns `(m, rows)`.
    fn graph_system(
        rng: &mut ChaCha8Rng,
        nodes: usize,
        uniform: bool,
        p: f64,
    ) -> (Vec<f64>, Vec<Row>) {
        let alpha = 1e-3;
        let m: Vec<f64> = (0..nodes).map(|_| rng.gen_range(0.5..2.0)).collect();
        let mut rows = Vec::new();
        for i in 0..nodes {
            rows.push(Row::single(i as u32, rng.gen_range(0.5..2.0), 0.0, alpha));
        }
        for i in 0..nodes {
            for j in 0..i {
                if nodes == 2 || rng.gen_bool(p) {
                    let v = if uniform {
                        1.0
                    } else {
                        rng.gen_range(0.3..3.0)
                    };
                    let (a, b) = if rng.gen_bool(0.5) { (i, j) } else { (j, i) };
                    rows.push(Row::pair(a as u32, b as u32, v, 0.0, alpha));
                }
            }
        }
        (m, rows)
    }

    /// `H = M + Aᵀ D⁻¹ A`, dense.
    fn dense_h(nodes: usize, m: &[f64], rows: &[Row]) -> DMatrix<f64> {
        let (a, _, al) = rows_to_dense(nodes, rows).unwrap();
        let d_inv = DMatrix::from_diagonal(&al.map(|v| 1.0 / v));
        DMatrix::from_diagonal(&DVector::from_vec(m.to_vec())) + a.transpose() * d_inv * &a
    }

    /// `H x` from the adjacency lists (uniform weight and per-edge weights, odd and even
    /// degrees, general rows) equals the dense `(M + Aᵀ D⁻¹ A) x` of the same rows.
    #[test]
    fn compact_h_product_equals_dense_product() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        for (nodes, uniform) in [(1, true), (9, true), (40, false), (120, true), (120, false)] {
            let alpha = 1e-3;
            let (m, mut rows) = graph_system(&mut rng, nodes, uniform, 0.15);
            if nodes >= 3 {
                let e = [(0, 0.7), (nodes / 2, -1.3), (nodes - 1, 0.4)];
                rows.push(Row::new(&e, 0.0, 2.0 * alpha).unwrap());
            }
            let mut solver = KktSolver::new();
            let (d0, start, col, val, ia) = compact_of(&mut solver, nodes, &m, &rows);
            let w_one = solver.lc_w.first().copied().filter(|_| uniform);
            solver.build_adjacency(nodes, w_one.is_none(), false);
            let op = CompactH {
                d0: &d0,
                nb_start: &solver.lc_nb_start,
                nb: &solver.lc_nb,
                nb_w: &solver.lc_nb_w,
                w_one,
                start: &start,
                col: &col,
                val: &val,
                ia: &ia,
            };
            let x: Vec<f64> = (0..nodes).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut y = vec![f64::NAN; nodes];
            op.apply::<1>(&x, &mut y);
            let h = dense_h(nodes, &m, &rows);
            let want = &h * DVector::from_vec(x.clone());
            let e = rel(&y, want.as_slice());
            assert!(e < 1e-13, "{nodes} nodes, uniform {uniform}: rel err {e:e}");
        }
    }

    /// The sweeps of symmetric Gauss–Seidel against dense algebra on `H = E + D + Eᵀ`: the
    /// split lists, both triangular solves, `(D + Eᵀ) x`, Eisenstat's product
    /// `(D + E)⁻¹ H (D + Eᵀ)⁻¹ p` (four interleaved lanes) and the norm bound.
    #[test]
    fn sweeps_equal_dense_triangular_algebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(47);
        for (nodes, uniform) in [(1, true), (2, false), (30, true), (30, false), (120, false)] {
            // Both orientations of the pairs: the lists split by label, not by row.
            let (m, rows) = graph_system(&mut rng, nodes, uniform, 0.2);
            let mut solver = KktSolver::new();
            let (d0, _, _, _, ia) = compact_of(&mut solver, nodes, &m, &rows);
            assert!(ia.is_empty());
            let mut diag = d0.clone();
            for (&[i, j], &wt) in solver.lc_edge.iter().zip(&solver.lc_w) {
                diag[i as usize] += wt;
                diag[j as usize] += wt;
            }
            let inv_d: Vec<f64> = diag.iter().map(|d| 1.0 / d).collect();
            let w_one = solver.lc_w.first().copied().filter(|_| uniform);
            solver.build_adjacency(nodes, w_one.is_none(), true);
            for i in 0..nodes {
                let (s0, m0, e0) = (
                    solver.lc_nb_start[i] as usize,
                    solver.lc_nb_mid[i] as usize,
                    solver.lc_nb_start[i + 1] as usize,
                );
                assert!(solver.lc_nb[s0..m0].iter().all(|&j| (j as usize) < i));
                assert!(solver.lc_nb[m0..e0].iter().all(|&j| (j as usize) > i));
            }
            let sw = Sweeps {
                d: &diag,
                inv_d: &inv_d,
                start: &solver.lc_nb_start,
                mid: &solver.lc_nb_mid,
                nb: &solver.lc_nb,
                nb_w: &solver.lc_nb_w,
                w_one,
            };
            let h = dense_h(nodes, &m, &rows);
            let lower = DMatrix::from_fn(nodes, nodes, |i, j| if j <= i { h[(i, j)] } else { 0.0 });
            let upper = lower.transpose();
            let dense_d: Vec<f64> = (0..nodes).map(|i| h[(i, i)]).collect();
            assert!(rel(&diag, &dense_d) < 1e-14);
            let lower_inv = lower.clone().try_inverse().unwrap();
            let upper_inv = upper.clone().try_inverse().unwrap();
            let swept = &lower_inv * &h * &upper_inv;
            // Four different vectors in four lanes.
            let lanes: Vec<DVector<f64>> = (0..4)
                .map(|_| DVector::from_fn(nodes, |_, _| rng.gen_range(-1.0..1.0)))
                .collect();
            let interleave = |v: &[DVector<f64>]| -> Vec<f64> {
                (0..nodes * 4).map(|k| v[k % 4][k / 4]).collect()
            };
            let lane =
                |x: &[f64], g: usize| -> Vec<f64> { (0..nodes).map(|i| x[i * 4 + g]).collect() };
            let x0 = interleave(&lanes);
            let check = |got: &[f64], want: &dyn Fn(&DVector<f64>) -> DVector<f64>, what: &str| {
                for (g, v) in lanes.iter().enumerate() {
                    let e = rel(&lane(got, g), want(v).as_slice());
                    assert!(
                        e < 1e-12,
                        "{nodes} nodes, uniform {uniform}, {what}, lane {g}: {e:e}"
                    );
                }
            };
            let mut x = x0.clone();
            sw.lower_solve::<4>(&mut x);
            check(&x, &|v| &lower_inv * v, "lower solve");
            let mut x = x0.clone();
            sw.upper_solve::<4>(&mut x);
            check(&x, &|v| &upper_inv * v, "upper solve");
            let mut x = x0.clone();
            sw.upper_mul::<4>(&mut x);
            check(&x, &|v| &upper * v, "upper product");
            let (mut t, mut u, mut q) = (
                vec![0.0; 4 * nodes],
                vec![0.0; 4 * nodes],
                vec![0.0; 4 * nodes],
            );
            sw.apply::<4>(&x0, &mut t, &mut u, &mut q);
            check(&q, &|v| &swept * v, "swept product");
            let norm2 = lower.singular_values().max().powi(2);
            assert!(
                sw.norm_bound() >= norm2 * (1.0 - 1e-12),
                "{nodes} nodes: bound"
            );
        }
    }

    /// CG preconditioned by symmetric Gauss–Seidel equals the dense solve, as Jacobi does, on
    /// crowded swarms (three twins in four lanes; renumbered; per-pair weights, which leave
    /// one component per axis), in fewer iterations; a component with a general row runs
    /// Jacobi.
    #[test]
    fn sgs_cg_equals_dense_in_fewer_iterations() {
        let mut rng = ChaCha8Rng::seed_from_u64(53);
        let cg = || {
            KktSolver::new()
                .with_dense_max(1)
                .with_large_method(LargeMethod::Cg)
        };
        let crowd = swarm3(&mut rng, 100, 3.2, [1.0; 3], [1.0; 3]);
        let mut weighted = swarm3(&mut rng, 80, 3.0, [1.0; 3], [1.0; 3]);
        for r in weighted.rows.iter_mut().filter(|r| r.len == 2) {
            let k = rng.gen_range(0.5..2.0);
            r.val[0] *= k;
            r.val[1] *= k;
        }
        for (tag, s, reorders) in [
            ("twins", &crowd, [usize::MAX, 1]),
            ("per-pair weights", &weighted, [usize::MAX, usize::MAX]),
        ] {
            let want = dense_ref(s);
            for reorder in reorders {
                let run = |p: CgPrecond| {
                    let (x, l, st) =
                        fast(&mut cg().with_reorder_min(reorder).with_cg_precond(p), s);
                    let (ex, el) = (
                        rel(&x, want.xdot.as_slice()),
                        rel(&l, want.lambda.as_slice()),
                    );
                    assert!(ex < 1e-9 && el < 1e-9, "{tag} {p:?}: {ex:e} {el:e} {st:?}");
                    st
                };
                let sgs = run(CgPrecond::SymmetricGaussSeidel);
                let jac = run(CgPrecond::Jacobi);
                assert!(sgs.cg_components > 0, "{tag}: {sgs:?}");
                assert_eq!(sgs.sgs_components, sgs.cg_components, "{tag}: {sgs:?}");
                assert_eq!(jac.sgs_components, 0, "{tag}: {jac:?}");
                assert_eq!(sgs.reordered_components > 0, reorder == 1, "{tag}: {sgs:?}");
                assert!(
                    sgs.cg_iterations < jac.cg_iterations,
                    "{tag}: sgs {sgs:?} jacobi {jac:?}"
                );
            }
        }
        // One row over three columns in the crowd: its component keeps Jacobi.
        let mut general = crowd.clone();
        let e = [(0, 0.7), (4 * 50, -1.3), (4 * 99, 0.4)];
        general.rows.push(Row::new(&e, 3.0, 1e-4).unwrap());
        let st = assert_equal(&general, &mut cg(), "general row");
        assert!(
            st.cg_components > 0 && st.sgs_components < st.cg_components,
            "{st:?}"
        );
    }

    /// The breadth-first renumbering of large CG components changes only the rounding: with
    /// and without it the solve equals the dense one; and a reused structure (whose columns
    /// were renumbered by the last call) gives the bits of a fresh analysis.
    #[test]
    fn breadth_first_renumbering_keeps_the_solution() {
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        let cg = || {
            let mut solver = KktSolver::new()
                .with_dense_max(1)
                .with_large_method(LargeMethod::Cg);
            solver.warm_start = false;
            solver.reuse_max_rows = usize::MAX;
            solver
        };
        for case in 0..6 {
            let sizes = [rng.gen_range(2..30), rng.gen_range(2..120), 1];
            let extra = rng.gen_range(0.0..3.0);
            let s = block_system(&mut rng, &sizes, 2, extra);
            let st = assert_equal(&s, &mut cg().with_reorder_min(0), &format!("case {case}"));
            assert_eq!(st.reordered_components, st.cg_components, "{st:?}");
            assert!(st.cg_components >= 2, "{st:?}");
            let st = assert_equal(&s, &mut cg(), &format!("case {case}, default"));
            assert_eq!(st.reordered_components, 0, "{st:?}");
        }
        // A crowded swarm: x, y, z twins renumbered together; the reused structure (columns
        // renumbered by the last call) gives the bits of a fresh analysis.
        let s = swarm3(&mut rng, 150, 4.0, [1.0; 3], [1.0; 3]);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut on = cg().with_reorder_min(0);
        let (x0, l0, st0) = fast(&mut on, &s);
        assert!(st0.reordered_components >= 3, "{st0:?}");
        let (x1, l1, st1) = fast(&mut on, &s);
        assert!(st1.reused_structure, "{st1:?}");
        assert_eq!(bits(&x1), bits(&x0), "ẋ after reuse");
        assert_eq!(bits(&l1), bits(&l0), "λ after reuse");
        let (x2, _, _) = fast(&mut cg().with_reorder_min(usize::MAX), &s);
        assert!(rel(&x2, &x0) < 1e-10, "{:e}", rel(&x2, &x0));
        assert_ne!(
            bits(&x2),
            bits(&x0),
            "renumbering ran (the rounding differs)"
        );
    }

    /// A CG group holding most rows is built in one pass over the rows in storage order; with
    /// many other rows it is built per twin from `rows_sorted`. Same bits.
    #[test]
    fn one_pass_build_equals_per_twin_build() {
        let mut rng = ChaCha8Rng::seed_from_u64(47);
        let s = swarm3(&mut rng, 300, 7.0, [1.0; 3], [1.0; 3]);
        // Padding: drones far away, each with many duplicate one-entry rows of its own.
        let mut padded = s.clone();
        let n0 = s.m.len();
        for d in 0..100 {
            padded.m.extend_from_slice(&[1.0; 4]);
            padded.f.extend_from_slice(&[0.5; 4]);
            for _ in 0..s.rows.len() / 50 + 1 {
                let c = (n0 + 4 * d) as u32;
                padded
                    .rows
                    .push(Row::single(c, 1.0, rng.gen_range(-1.0..1.0), 1e-4));
            }
        }
        assert!(2 * s.rows.len() < padded.rows.len());
        let solve = |sys: &System| {
            let mut solver = KktSolver::new().with_large_method(LargeMethod::Cg);
            fast(&mut solver, sys)
        };
        let (x0, l0, st0) = solve(&s);
        let (x1, l1, st1) = solve(&padded);
        assert!(st0.cg_components >= 3, "{st0:?}");
        assert_eq!(st0.cg_iterations, st1.cg_iterations);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&x0), bits(&x1[..n0]), "ẋ");
        assert_eq!(bits(&l0), bits(&l1[..s.rows.len()]), "λ");
    }

    #[test]
    fn identical_axes_share_one_factorization() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for (n, edge, dense_max) in [(80, 5.0, 64), (200, 6.0, 64), (200, 5.0, 1)] {
            let s = swarm3(&mut rng, n, edge, [1.0; 3], [1.0; 3]);
            let st = assert_equal(
                &s,
                &mut KktSolver::new().with_dense_max(dense_max),
                &format!("twins n {n}"),
            );
            let st0 = assert_equal(
                &s,
                &mut KktSolver::new()
                    .with_dense_max(dense_max)
                    .with_twin_shifts(0),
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
    fn reused_factors_equal_a_fresh_factorization() {
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        let base = swarm3(&mut rng, 80, 5.0, [1.0; 3], [1.0; 3]);
        let mut solver = KktSolver::new();
        let (_, _, st) = fast(&mut solver, &base);
        assert!(!st.reused_structure && st.reused_factors == 0);
        // New right-hand sides on the same structure: reused, and bit for bit a fresh solve.
        let mut s = base.clone();
        for f in &mut s.f {
            *f = rng.gen_range(-5.0..5.0);
        }
        for r in &mut s.rows {
            r.b_hat = rng.gen_range(-50.0..50.0);
        }
        let check = |solver: &mut KktSolver, s: &System, reused: bool, tag: &str| {
            let (x, l, st) = fast(solver, s);
            let mut fresh = KktSolver::new();
            fresh.reuse_factors = false;
            let (x0, l0, st0) = fast(&mut fresh, s);
            assert_eq!((x, l), (x0, l0), "{tag}");
            assert!(!st0.reused_structure, "{tag}");
            assert_eq!(st.reused_structure, reused, "{tag}: {st:?}");
            assert_eq!(st.reused_factors > 0, reused, "{tag}: {st:?}");
            assert_eq!(st.dense_components, st0.dense_components, "{tag}");
            st
        };
        let st = check(&mut solver, &s, true, "same structure");
        assert_eq!(st.reused_factors, st.dense_components, "{st:?}");
        assert_equal(&s, &mut solver, "reused vs dense");
        // Any structural change is a fresh analysis: one α, one mass, one value, one row
        // fewer, a setting.
        let mut t = s.clone();
        t.rows[5].alpha *= 2.0;
        check(&mut solver, &t, false, "alpha");
        check(&mut solver, &t, true, "alpha again");
        t.m[3] *= 1.5;
        check(&mut solver, &t, false, "mass");
        let k = t.rows.iter().position(|r| r.len == 2).unwrap();
        t.rows[k].val[1] = -t.rows[k].val[1];
        check(&mut solver, &t, false, "value");
        t.rows.pop();
        check(&mut solver, &t, false, "row count");
        // Only the rows from the first difference on are stored again; the stored words are
        // always those of the whole current system.
        let stored_is = |solver: &KktSolver, t: &System, tag: &str| {
            let mut w = Vec::new();
            push_structure(&mut w, &t.rows);
            assert_eq!(solver.prev_struct, w, "{tag}: stored structure");
        };
        stored_is(&solver, &t, "row count");
        let last = t.rows.len() - 1;
        t.rows[last].val[0] *= 1.25;
        check(&mut solver, &t, false, "last value");
        stored_is(&solver, &t, "last value");
        t.rows.remove(last / 2);
        check(&mut solver, &t, false, "middle row removed");
        stored_is(&solver, &t, "middle row removed");
        t.rows.push(Row::pair(0, 4, 1.0, 0.5, 1e-3));
        check(&mut solver, &t, false, "row appended");
        stored_is(&solver, &t, "row appended");
        // Entries past a row's `len` are not part of it.
        t.rows[last / 3].val[MAX_ROW_NNZ - 1] = 7.0;
        check(&mut solver, &t, true, "past len");
        // A rejected system leaves the stored one as it was.
        let mut bad = t.clone();
        bad.rows[last].val[0] = f64::NAN;
        let (mut x, mut l) = (vec![0.0; bad.m.len()], vec![0.0; bad.rows.len()]);
        let e = solver.solve(&bad.m, &bad.f, &bad.rows, &mut x, &mut l);
        assert!(matches!(e, Err(KktError::NonFinite { .. })), "{e:?}");
        check(&mut solver, &t, true, "after a rejected system");
        solver.dense_max = 64;
        let (x, _, st) = fast(&mut solver, &t);
        assert!(!st.reused_structure);
        let mut fresh = KktSolver::new().with_dense_max(64);
        fresh.reuse_factors = false;
        assert_eq!(x, fast(&mut fresh, &t).0, "setting");
        // Above `reuse_max_rows`: never stored, never reused.
        let (_, _, st) = fast(&mut solver, &t);
        assert!(st.reused_structure);
        solver.reuse_max_rows = t.rows.len() - 1;
        for _ in 0..2 {
            let (_, _, st) = fast(&mut solver, &t);
            assert!(!st.reused_structure && st.reused_factors == 0);
        }
        solver.reuse_max_rows = t.rows.len();
        // A call that fails part-way (CG cannot meet a zero tolerance) stores nothing for reuse.
        let mut cg = KktSolver::new()
            .with_dense_max(1)
            .with_large_method(LargeMethod::Cg);
        cg.cg_tol = 0.0;
        let (mut x, mut l) = (vec![0.0; t.m.len()], vec![0.0; t.rows.len()]);
        let e = cg.solve(&t.m, &t.f, &t.rows, &mut x, &mut l);
        assert!(matches!(e, Err(KktError::NotConverged { .. })), "{e:?}");
        cg.cg_tol = 1e-11;
        let (_, _, st) = fast(&mut cg, &t);
        assert!(!st.reused_structure && st.cg_components > 0, "{st:?}");
        assert!(fast(&mut cg, &t).2.reused_structure);
        // Off: never reused.
        solver.reuse_factors = false;
        let (_, _, st) = fast(&mut solver, &t);
        assert!(!st.reused_structure && st.reused_factors == 0);
    }

    /// List-LDLᵀ components (above `dense_max`) keep their factors too: on the same structure
    /// they are reused, and the answer is bit for bit a fresh factorization's.
    #[test]
    fn reused_list_factors_equal_a_fresh_factorization() {
        let mut rng = ChaCha8Rng::seed_from_u64(37);
        let base = swarm3(&mut rng, 120, 6.0, [1.0; 3], [1.0; 3]);
        let mut solver = KktSolver::new().with_dense_max(6);
        let (_, _, st) = fast(&mut solver, &base);
        assert!(st.sparse_components > 0 && st.reused_factors == 0, "{st:?}");
        let mut s = base.clone();
        for f in &mut s.f {
            *f = rng.gen_range(-5.0..5.0);
        }
        for r in &mut s.rows {
            r.b_hat = rng.gen_range(-50.0..50.0);
        }
        let (x, l, st) = fast(&mut solver, &s);
        assert!(st.reused_structure, "{st:?}");
        assert_eq!(
            st.reused_factors,
            st.dense_components + st.sparse_components,
            "{st:?}"
        );
        let mut fresh = KktSolver::new().with_dense_max(6);
        fresh.reuse_factors = false;
        let (x0, l0, st0) = fast(&mut fresh, &s);
        assert!(!st0.reused_structure && st0.sparse_components == st.sparse_components);
        assert_eq!((x, l), (x0, l0), "reused list factors");
        assert_equal(&s, &mut solver, "reused list factors vs dense");
        // One value changed: factored afresh, still equal.
        let k = s.rows.iter().position(|r| r.len == 2).unwrap();
        s.rows[k].val[0] *= 1.5;
        let (x, _, st) = fast(&mut solver, &s);
        assert!(!st.reused_structure && st.reused_factors == 0, "{st:?}");
        assert_eq!(x, fast(&mut fresh, &s).0);
    }

    /// The interleaved solve of K right-hand sides is, bit for bit, K solves of one.
    #[test]
    fn packed_solve_on_several_right_hand_sides_is_each_single_solve() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let s = swarm3(&mut rng, 60, 5.0, [1.0; 3], [1.0; 3]);
        let mut solver = KktSolver::new();
        fast(&mut solver, &s);
        // The largest packed component's factor.
        let comp = (0..solver.sf_comp.len())
            .filter(|&c| solver.sf_comp[c].0 != NONE)
            .max_by_key(|&c| solver.col_start[c + 1] - solver.col_start[c])
            .unwrap();
        let nc = (solver.col_start[comp + 1] - solver.col_start[comp]) as usize;
        assert!(nc > 10, "{nc}");
        let rhs: Vec<Vec<f64>> = (0..4)
            .map(|_| (0..nc).map(|_| rng.gen_range(-9.0..9.0)).collect())
            .collect();
        let single: Vec<Vec<f64>> = rhs
            .iter()
            .map(|b| {
                let mut b = b.clone();
                solver.solve_small_stored(comp, nc, &mut b);
                b
            })
            .collect();
        let multi = |k: usize| {
            let mut b: Vec<f64> = (0..nc * k).map(|q| rhs[q % k][q / k]).collect();
            solver.solve_small_stored(comp, nc, &mut b);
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
                    &mut KktSolver::new().with_dense_max(dense_max),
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

    /// Safe-mode-like system over drones (columns `4i..4i+3` = x, y, z, yaw): drones shuffled
    /// into groups of the given sizes; in every group a chain plus random extra 6-entry
    /// separation rows (x, y, z of two drones), 3-entry rows on one drone, one tracking row
    /// per axis, α over three decades; yaw columns get their own one-entry rows.
    fn safe_system(rng: &mut ChaCha8Rng, groups: &[usize], extra: f64) -> System {
        let nd: usize = groups.iter().sum();
        let mut perm: Vec<usize> = (0..nd).collect();
        perm.shuffle(rng);
        let m: Vec<f64> = (0..4 * nd).map(|_| rng.gen_range(0.5..3.0)).collect();
        let f: Vec<f64> = (0..4 * nd).map(|_| rng.gen_range(-20.0..20.0)).collect();
        let alpha = |rng: &mut ChaCha8Rng| [1e-4, 1e-3, 1e-1][rng.gen_range(0..3)];
        let mut rows = Vec::new();
        let pair = |rng: &mut ChaCha8Rng, i: usize, j: usize| {
            let mut e = Vec::new();
            for a in 0..3 {
                let v = rng.gen_range(-1.0..1.0);
                e.push((4 * i + a, v));
                e.push((4 * j + a, -v));
            }
            Row::new(&e, rng.gen_range(-5.0..5.0), alpha(rng)).unwrap()
        };
        let mut at = 0;
        for &g in groups {
            let d = &perm[at..at + g];
            at += g;
            for w in d.windows(2) {
                rows.push(pair(rng, w[0], w[1]));
            }
            for _ in 0..(extra * g as f64).round() as usize {
                let (i, j) = (d[rng.gen_range(0..g)], d[rng.gen_range(0..g)]);
                if i != j {
                    rows.push(pair(rng, i, j));
                }
                let i = d[rng.gen_range(0..g)];
                let e: Vec<(usize, f64)> = (0..3)
                    .map(|a| (4 * i + a, rng.gen_range(-1.0..1.0)))
                    .collect();
                rows.push(Row::new(&e, rng.gen_range(-5.0..5.0), alpha(rng)).unwrap());
            }
            for &i in d {
                for a in 0..4 {
                    rows.push(Row::single(
                        (4 * i + a) as u32,
                        1.0,
                        rng.gen_range(-9.0..9.0),
                        alpha(rng),
                    ));
                }
            }
        }
        rows.shuffle(rng);
        System { m, f, rows }
    }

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
            let st = assert_equal(&s, &mut KktSolver::new().with_block_min(0), &tag);
            assert_eq!(st.block_components, blocks, "{tag}: {st:?}");
            // The scalar paths give the same answer (and never the block path when disabled).
            let off = assert_equal(
                &s,
                &mut KktSolver::new().with_block_min(usize::MAX),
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
        let mut solver = KktSolver::new().with_block_min(0).with_block_dense_max(1);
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
            let mut solver = KktSolver::new().with_block_dense_max(block_dense_max);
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
            let mut solver = KktSolver::new().with_block_dense_max(1);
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
                addr(&v.bl_adj),
                addr(&v.bl_diag),
                addr(&v.bl_w),
                addr(&v.bl_val),
                addr(&v.bl_idx),
                addr(&v.bl_chol),
                addrs(&v.bl_adj),
                addr(&v.bl_pool),
                addrs(&v.bl_slot),
            ]
        });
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
        let st = assert_equal(&s, &mut KktSolver::new().with_block_min(0), "missing z");
        assert_eq!((st.block_components, st.dense_components), (0, 1), "{st:?}");
        assert_eq!(st.largest_component, 29, "{st:?}");
        // A row tying drone 5's yaw to its x: the component holds a yaw column.
        let mut s = safe_system(&mut rng, &[10], 1.0);
        s.rows
            .push(Row::new(&[(20, 1.0), (23, -0.5)], 0.3, 1e-3).unwrap());
        let st = assert_equal(&s, &mut KktSolver::new().with_block_min(0), "with yaw");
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
        let st = assert_equal(&s, &mut KktSolver::new().with_block_min(0), "unaligned");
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
        let mut solver = KktSolver::new().with_block_min(0);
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

    /// Large systems (not stored for reuse) have their rows checked inside the analysis: the
    /// same error values, in the same order of precedence, as the checks before it; and a
    /// failed call leaves a solver that solves the next system right.
    #[test]
    fn bad_rows_give_the_same_error_when_checked_in_the_analysis() {
        let m = [1.0, 2.0, 3.0];
        let f = [0.0, 1.0, -1.0];
        let good = [
            Row::pair(0, 1, 1.0, 0.5, 1e-3),
            Row::single(2, 1.0, 0.25, 1e-3),
        ];
        let mut too_long = Row::pair(0, 2, 1.0, 0.0, 1e-3);
        too_long.len = 7;
        let bad_rows = [
            Row::pair(0, 3, 1.0, 0.0, 1e-3),
            Row::single(1, 1.0, 0.0, 0.0),
            Row::single(1, 1.0, f64::NAN, 1e-3),
            Row::pair(1, 2, f64::INFINITY, 0.0, 1e-3),
            too_long,
        ];
        for bad in bad_rows {
            for masses in [&m[..], &[1.0, -2.0, 3.0][..]] {
                let rows = [good[0], good[1], bad];
                let mut err = Vec::new();
                for max_rows in [usize::MAX, 0] {
                    let mut solver = KktSolver::new();
                    solver.reuse_max_rows = max_rows;
                    let (mut x, mut l) = ([0.0; 3], [0.0; 3]);
                    err.push(solver.solve(masses, &f, &rows, &mut x, &mut l).unwrap_err());
                    // The next, valid call.
                    let (mut x2, mut l2) = ([0.0; 3], [0.0; 2]);
                    solver.solve(&m, &f, &good, &mut x2, &mut l2).unwrap();
                    let want = dense_ref(&System {
                        m: m.to_vec(),
                        f: f.to_vec(),
                        rows: good.to_vec(),
                    });
                    assert!(rel(&x2, want.xdot.as_slice()) < 1e-12);
                }
                assert_eq!(err[0], err[1], "{bad:?}");
                if masses[1] < 0.0 {
                    assert!(matches!(err[0], KktError::BadMass { col: 1, .. }));
                } else {
                    assert!(!matches!(err[0], KktError::BadMass { .. }), "{:?}", err[0]);
                }
            }
        }
    }

    /// The paper's rows as 48-byte `PairRow`s solve bit for bit as the 96-byte `Row`s on every
    /// path (small dense, block, list LDLᵀ, sparse, CG with either preconditioner, the fused
    /// validation of systems too large to store, structure reuse on the second call), with the
    /// same statistics and control force; a row longer than its capacity is refused.
    #[test]
    fn pair_rows_solve_bit_for_bit_as_rows() {
        let narrow = |rows: &[Row]| -> Vec<PairRow> {
            rows.iter()
                .map(|r| {
                    let e: Vec<(usize, f64)> = r.entries().collect();
                    PairRow::new(&e, r.b_hat, r.alpha).expect("at most two entries")
                })
                .collect()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let systems = [
            swarm3(&mut rng, 150, 4.0, [1.0; 3], [1.0; 3]),
            swarm3(&mut rng, 200, 5.0, [1.0, 2.0, 1.0], [1.0, 1.0, 3.0]),
            swarm_axis(&mut rng, 300, 0.9),
            swarm_axis(&mut rng, 80, 0.2),
        ];
        let solvers = || {
            let mut fused = KktSolver::new();
            fused.reuse_max_rows = 0;
            [
                KktSolver::new(),
                KktSolver::new().with_dense_max(1),
                KktSolver::new().with_dense_max(64),
                KktSolver::new()
                    .with_dense_max(1)
                    .with_large_method(LargeMethod::Cg),
                KktSolver::new()
                    .with_dense_max(1)
                    .with_large_method(LargeMethod::Cg)
                    .with_cg_precond(CgPrecond::Jacobi),
                fused,
            ]
        };
        let mut cg_runs = 0;
        for (k, s) in systems.iter().enumerate() {
            let pairs = narrow(&s.rows);
            for (mut wide, mut slim) in solvers().into_iter().zip(solvers()) {
                let n = s.m.len();
                for call in 0..2 {
                    let (mut xw, mut lw) = (vec![0.0; n], vec![0.0; s.rows.len()]);
                    let (mut xs, mut ls) = (xw.clone(), lw.clone());
                    let sw = wide.solve(&s.m, &s.f, &s.rows, &mut xw, &mut lw).unwrap();
                    let ss = slim.solve(&s.m, &s.f, &pairs, &mut xs, &mut ls).unwrap();
                    let tag = format!("system {k} call {call}: {sw:?}");
                    assert_eq!(sw, ss, "{tag}");
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&xw), bits(&xs), "{tag}");
                    assert_eq!(bits(&lw), bits(&ls), "{tag}");
                    let (mut fw, mut fs) = (vec![0.0; n], vec![0.0; n]);
                    wide.control_force(&s.m, &s.f, &s.rows, &xw, &lw, &mut fw)
                        .unwrap();
                    slim.control_force(&s.m, &s.f, &pairs, &xs, &ls, &mut fs)
                        .unwrap();
                    assert_eq!(bits(&fw), bits(&fs), "{tag}");
                    cg_runs += usize::from(sw.cg_components > 0);
                }
            }
        }
        assert!(cg_runs > 0, "no system reached CG");
        // Capacity: three entries do not fit a pair row, and a longer `len` is refused.
        assert_eq!(
            PairRow::new(&[(0, 1.0), (1, 1.0), (2, 1.0)], 0.0, 1.0),
            Err(KktError::TooManyEntries { max: 2, got: 3 })
        );
        let mut bad = PairRow::pair(0, 1, 1.0, 0.0, 1.0);
        bad.len = 3;
        let (mut x, mut l) = ([0.0; 2], [0.0; 1]);
        assert_eq!(
            KktSolver::new().solve(&[1.0; 2], &[0.0; 2], &[bad], &mut x, &mut l),
            Err(KktError::BadRowLen {
                row: 0,
                len: 3,
                max: 2
            })
        );
        // Widening keeps the row.
        let wide: Row = PairRow::pair(4, 9, -2.0, 0.5, 1e-3).into();
        assert_eq!(wide, Row::pair(4, 9, -2.0, 0.5, 1e-3));
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut solver = KktSolver::new();
        let m = [1.0, 2.0];
        let f = [0.0, 1.0];
        let mut x = [0.0; 2];
        let mut l = [0.0; 1];
        let ok: Row = Row::pair(0, 1, 1.0, 0.5, 1e-3);
        assert!(solver.solve(&m, &f, &[ok], &mut x, &mut l).is_ok());
        let bad: Row = Row::single(2, 1.0, 0.0, 1e-3);
        assert!(matches!(
            solver.solve(&m, &f, &[bad], &mut x, &mut l),
            Err(KktError::ColumnOutOfRange {
                row: 0,
                col: 2,
                n: 2
            })
        ));
        let bad: Row = Row::single(0, 1.0, 0.0, 0.0);
        assert!(matches!(
            solver.solve(&m, &f, &[bad], &mut x, &mut l),
            Err(KktError::BadAlpha { row: 0, .. })
        ));
        assert!(matches!(
            solver.solve(&[1.0, -1.0], &f, &[ok], &mut x, &mut l),
            Err(KktError::BadMass { col: 1, .. })
        ));
        assert!(matches!(
            solver.solve(&m, &f, &[ok, ok], &mut x, &mut l),
            Err(KktError::Dimension { what: "lambda", .. })
        ));
        assert!(matches!(
            solver.solve(&m, &[f64::NAN, 0.0], &[ok], &mut x, &mut l),
            Err(KktError::NonFinite { what: "f_nc", .. })
        ));
        let seven: Vec<(usize, f64)> = (0..7).map(|c| (c, 1.0)).collect();
        assert!(Row::<6>::new(&seven, 0.0, 1.0).is_err());
        // Repeated columns merge; an empty row is allowed (λ = −b̂/α).
        let r: Row = Row::new(&[(3, 1.0), (3, 2.0), (1, 1.0)], 0.0, 1.0).unwrap();
        assert_eq!((r.len, r.col[0], r.val[0]), (2, 3, 3.0));
        let empty: Row = Row::new(&[], 2.0, 0.5).unwrap();
        solver.solve(&m, &f, &[empty], &mut x, &mut l).unwrap();
        assert_eq!(l[0], -4.0);
        assert_eq!(x, [0.0, 0.5]);
    }
}
