//! The generic GGPLC law (paper §II), independent of quadrotors.
//!
//! A controlled higher-order system `M ẋ = f_nc + B u` (each ODE linear in its highest derivative,
//! collected in `ẋ`) must obey a time-varying set of active constraints `g = c`. Each active row
//! is differentiated κ = 4 times until it is linear in `ẋ`, `A ẋ = b` (eq. 7), and stabilized by
//! fourth-order Baumgarte dynamics (eq. 8), which turns `b` into `b̂` (eq. 9). Gauss's principle
//! (eq. 5) then gives `ẋ` and the multipliers `λ` from one regularized KKT system (eq. 12)
//!
//! ```text
//! [ M   Aᵀ      ] [ ẋ ]   [ f_nc ]
//! [ A  −diag(α) ] [ λ ] = [ b̂    ]
//! ```
//!
//! and the control from `B u = −Aᵀ λ` (§III-E). The regularization `α > 0` (here per row, the
//! paper's single α being the special case) keeps the matrix regular when `A` is tall or its rows
//! are dependent, as happens whenever collision rows pile up.
//!
//! * [`baumgarte`]: the coefficients β0..β3 from β or from two (ω, ζ) pairs, built as the product
//!   of the two monic quadratics (regular at ζ = 1, unlike eq. 10's Vandermonde form), the
//!   inverse factorization, and the eq. 9 correction of one row.
//! * [`tuning`]: eq. 27, the choice of (ω, ζ) within bounds minimizing the peak of `g − c` from
//!   `ġ = 1, g̈ = 2, g⃛ = 3`, with an exact (matrix-exponential) peak evaluation.
//! * [`kkt`]: the literal dense solve of eq. 12 (reference) and the fast solver for diagonal `M`
//!   used in the control loop: λ eliminated to the SPD system `(M + Aᵀ D⁻¹ A) ẋ = f + Aᵀ D⁻¹ b̂`,
//!   split into the connected components of the column graph (union–find + counting sort), each
//!   solved in closed form, by a bitmask sparse LDLᵀ (≤ 128 columns), by a list sparse LDLᵀ in
//!   minimum-degree order (≤ 256 columns, and rows of mixed priority) or by preconditioned CG
//!   (large single-priority components, warm-started, the x/y/z twins side by side), with reused
//!   buffers so the steady state does not allocate. For the swarm (M = diag(m, m, m, I_z) per drone, rows touching one axis) the
//!   components are automatically per axis, and components with an identical matrix (the x, y
//!   and z systems of the paper's swarm) share one factorization, verified exactly.

pub mod baumgarte;
pub mod kkt;
pub mod tuning;

pub use baumgarte::Baumgarte;
pub use kkt::{
    CgPrecond, KktError, KktSettings, KktSolution, KktSolver, LargeMethod, PairRow, Row, SolveStats,
};
pub use tuning::{peak, tune, TuningBounds, TuningError, TuningResult};
