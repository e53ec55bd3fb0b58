//! What a KKT solve reports: its errors ([`KktError`]) and its counters ([`SolveStats`]).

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

/// Counters of one [`KktSolver::solve`](super::KktSolver::solve).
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
    /// CG components renumbered breadth first ([`KktSettings::reorder_min`](super::KktSettings::reorder_min)).
    pub reordered_components: usize,
    /// CG components preconditioned by symmetric Gauss–Seidel ([`KktSettings::cg_precond`](super::KktSettings::cg_precond));
    /// the other CG components ran Jacobi.
    pub sgs_components: usize,
    /// Components solved by the list sparse LDLᵀ (size > dense_max, [`LargeMethod::Direct`](super::LargeMethod::Direct)).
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
    /// Of `block_components`, those above [`KktSettings::block_dense_max`](super::KktSettings::block_dense_max) drones, solved by the
    /// block LDLᵀ on node adjacency lists (module `block_list`).
    pub block_list_components: usize,
    /// Off-diagonal 3×3 blocks of `L` summed over the block-list components that were factored.
    pub block_list_nnz: usize,
    /// The structure equalled the last call's ([`KktSettings::reuse_factors`](super::KktSettings::reuse_factors)): components were
    /// not recomputed, and small and list-LDLᵀ components solved with their stored factors.
    pub reused_structure: bool,
    /// Small or list-LDLᵀ components solved with a stored factor (counted also in
    /// `dense_components` / `sparse_components`).
    pub reused_factors: usize,
}
