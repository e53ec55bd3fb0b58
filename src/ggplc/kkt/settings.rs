//! The solver's settings: one `Copy` struct ([`KktSettings`]) with documented defaults, its
//! `with_*` builders, the one place where values are clamped ([`KktSettings::validated`]), and
//! the part of it that decides the structure of a solve ([`SettingsKey`]).

use super::ordering::MASK_BITS;

/// Default [`KktSettings::block_min`]: triple components above this many columns (from three
/// drones on) take the block LDLᵀ. Measured with `cargo bench --bench kkt -- kkt_block`: the
/// block path wins from 4 drones per component (0.12 vs 0.15 ms per 240-drone solve) and
/// ties the scalar bitmask LDLᵀ within noise at 2.
pub const BLOCK_MIN_COLS: usize = 6;
/// Default [`KktSettings::reorder_min`]: CG components from this many columns on are renumbered
/// breadth first. There a four-lane vector (32 bytes per node) outgrows the 64 KB L1 cache.
/// Measured on the snapshots' graphs (four lanes, one product): no change at 1000 nodes,
/// 0.39 → 0.27 ms at 10 000; the Table I flights at N = 1000 and 3000 did not tell 500 from
/// 2048 from never within the machine's noise.
pub const REORDER_MIN_COLS: usize = 2048;

/// How components larger than [`KktSettings::dense_max`] are solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LargeMethod {
    /// Sparse LDLᵀ in minimum-degree order (exact; the default).
    #[default]
    Direct,
    /// Preconditioned CG ([`KktSettings::cg_precond`]) to [`KktSettings::cg_tol`].
    Cg,
}

/// Preconditioner of CG ([`KktSettings::cg_precond`]).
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

/// Settings of a [`KktSolver`](super::KktSolver). Build them from [`KktSettings::default`]
/// with the `with_*` builders and hand them to
/// [`KktSolver::with_settings`](super::KktSolver::with_settings) or
/// [`KktSolver::set_settings`](super::KktSolver::set_settings), which store them
/// [`validated`](KktSettings::validated).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KktSettings {
    /// Largest component solved by the bitmask LDLᵀ (clamped to `1..=128`, the mask width;
    /// default 128); larger ones go to [`KktSettings::large_method`].
    pub dense_max: usize,
    /// Relative residual `‖f − H ẋ‖ / ‖f‖` at which CG stops (default 1e-11). Enough for `ẋ` and
    /// for the control when the constraint force of CG columns is taken from `M ẋ − f_nc`
    /// ([`KktSolver::control_force`](super::KktSolver::control_force)): both then equal the
    /// dense solve to ~2e-11 on the benchmark swarms (tests/bench_equality.rs); from `λ` the
    /// control needed 1e-14.
    pub cg_tol: f64,
    /// CG gives up after `cg_max_iter_factor · size + 100` iterations (default 20).
    pub cg_max_iter_factor: usize,
    /// Method for components larger than `dense_max` (default [`LargeMethod::Direct`]).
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
    /// (0 disables the reuse). Default 3: the x/y/z systems of a drone's 4-column block.
    pub twin_shifts: usize,
    /// CG starts from the `ẋ` handed in (the previous tick's solution in a control loop) where
    /// that beats the Jacobi guess. Default `true`; benchmarks that replay one snapshot again and
    /// again switch it off, or every repeat after the first would start at the answer.
    pub warm_start: bool,
    /// CG components of at least this many columns are renumbered breadth first before CG,
    /// so that `H p` reads neighbours from nearby memory; smaller ones keep the analysis order
    /// (their vectors stay in cache anyway). The order depends only on the rows, so a reused
    /// structure gives the same bits. Default [`REORDER_MIN_COLS`]; 0 renumbers every CG
    /// component, `usize::MAX` none.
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
    /// Components of complete drone triples (their sorted columns are `4i, 4i+1, 4i+2` for
    /// every drone touched) with more than this many columns take a block LDLᵀ over nodes
    /// (bitmask up to [`KktSettings::block_dense_max`] nodes, lists above) before any scalar
    /// path; `usize::MAX` disables both. Default [`BLOCK_MIN_COLS`].
    pub block_min: usize,
    /// Triple components of at most this many drones (clamped to `1..=128`, the mask width;
    /// default 128) take the bitmask block LDLᵀ; larger ones the block LDLᵀ on node adjacency
    /// lists wherever the scalar dispatch would factor them (CG keeps the large
    /// single-priority ones). Tests force the list path with 1.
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
}

impl Default for KktSettings {
    fn default() -> Self {
        Self {
            dense_max: MASK_BITS,
            cg_tol: 1e-11,
            cg_max_iter_factor: 20,
            large_method: LargeMethod::Direct,
            direct_max: 256,
            cg_alpha_spread: 10.0,
            twin_shifts: 3,
            warm_start: true,
            reorder_min: REORDER_MIN_COLS,
            simd: true,
            cg_precond: CgPrecond::SymmetricGaussSeidel,
            block_min: BLOCK_MIN_COLS,
            block_dense_max: MASK_BITS,
            reuse_factors: true,
            reuse_max_rows: 16_384,
        }
    }
}

/// `with_<field>(value)`: the same settings with that field replaced (unclamped until
/// [`KktSettings::validated`]).
macro_rules! builders {
    ($($(#[$doc:meta])* $name:ident: $field:ident: $ty:ty;)*) => {
        impl KktSettings {
            $(
                $(#[$doc])*
                #[must_use]
                pub fn $name(mut self, $field: $ty) -> Self {
                    self.$field = $field;
                    self
                }
            )*
        }
    };
}

builders! {
    /// Another [`KktSettings::dense_max`] (tests force the large-component path with 1).
    with_dense_max: dense_max: usize;
    /// Another [`KktSettings::cg_tol`].
    with_cg_tol: cg_tol: f64;
    /// Another [`KktSettings::cg_max_iter_factor`].
    with_cg_max_iter_factor: cg_max_iter_factor: usize;
    /// Another [`KktSettings::large_method`].
    with_large_method: large_method: LargeMethod;
    /// Another [`KktSettings::direct_max`].
    with_direct_max: direct_max: usize;
    /// Another [`KktSettings::cg_alpha_spread`].
    with_cg_alpha_spread: cg_alpha_spread: f64;
    /// Another [`KktSettings::twin_shifts`] (0: never share a factorization).
    with_twin_shifts: twin_shifts: usize;
    /// Another [`KktSettings::warm_start`].
    with_warm_start: warm_start: bool;
    /// Another [`KktSettings::reorder_min`] (0: renumber every CG component).
    with_reorder_min: reorder_min: usize;
    /// Another [`KktSettings::simd`].
    with_simd: simd: bool;
    /// Another [`KktSettings::cg_precond`].
    with_cg_precond: cg_precond: CgPrecond;
    /// Another [`KktSettings::block_min`] (`usize::MAX` disables the block paths).
    with_block_min: block_min: usize;
    /// Another [`KktSettings::block_dense_max`] (tests force the list block path with 1).
    with_block_dense_max: block_dense_max: usize;
    /// Another [`KktSettings::reuse_factors`].
    with_reuse_factors: reuse_factors: bool;
    /// Another [`KktSettings::reuse_max_rows`].
    with_reuse_max_rows: reuse_max_rows: usize;
}

impl KktSettings {
    /// The settings with every value in its range: [`KktSettings::dense_max`] and
    /// [`KktSettings::block_dense_max`] clamped to `1..=128` (the width of the bitmasks). The
    /// solver stores its settings only through this.
    #[must_use]
    pub fn validated(self) -> Self {
        Self {
            dense_max: self.dense_max.clamp(1, MASK_BITS),
            block_dense_max: self.block_dense_max.clamp(1, MASK_BITS),
            ..self
        }
    }

    /// The settings that decide how a structure is split and factored.
    pub(super) fn key(&self) -> SettingsKey {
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
}

/// The settings that decide how a structure is split and factored (for
/// [`KktSettings::reuse_factors`]: a changed setting means a fresh analysis).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct SettingsKey {
    dense_max: usize,
    large_method: LargeMethod,
    direct_max: usize,
    cg_alpha_spread: f64,
    twin_shifts: usize,
    block_min: usize,
    block_dense_max: usize,
    reorder_min: usize,
}
