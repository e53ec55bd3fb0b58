//! The dense literal reference: eq. 12 built as one block matrix and solved by LU, the
//! control `u = −B⁻¹ Aᵀ λ`, and `f_c = −Aᵀ λ` row by row. The fast path is tested against it.

use nalgebra::{DMatrix, DVector};

use super::{KktError, Row};

/// Solution of eq. 12.
#[derive(Clone, Debug, PartialEq)]
pub struct KktSolution {
    pub xdot: DVector<f64>,
    pub lambda: DVector<f64>,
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
