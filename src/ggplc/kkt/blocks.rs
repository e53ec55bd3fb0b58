//! Kernels on 3×3 blocks (a drone's x, y, z) shared by the two block factorizations: the
//! pivot Cholesky, its triangular solves and the products of the Schur update.

/// One 3×3 block of `H` (or of the block factor), row-major: `b[3a + c] = H[3i + a][3j + c]`.
pub(super) type Block = [f64; 9];
/// Cholesky factor `C` of a 3×3 pivot block, lower triangle row by row with the diagonal
/// stored inverted: `[1/c00, c10, 1/c11, c20, c21, 1/c22]`.
pub(super) type Chol3 = [f64; 6];

/// Cholesky `A = C Cᵀ` of a symmetric 3×3 block (its lower triangle is read), packed as
/// [`Chol3`]; the offending pivot when `A` is not numerically positive definite.
#[inline]
pub(super) fn chol3(a: &Block) -> Result<Chol3, f64> {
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
pub(super) fn chol3_forward(c: &Chol3, y: [f64; 3]) -> [f64; 3] {
    let z0 = y[0] * c[0];
    let z1 = (y[1] - c[1] * z0) * c[2];
    let z2 = (y[2] - c[3] * z0 - c[4] * z1) * c[5];
    [z0, z1, z2]
}

/// `x = C⁻ᵀ y` for a [`Chol3`] factor (back substitution).
#[inline]
pub(super) fn chol3_backward(c: &Chol3, y: [f64; 3]) -> [f64; 3] {
    let x2 = y[2] * c[5];
    let x1 = (y[1] - c[4] * x2) * c[2];
    let x0 = (y[0] - c[1] * x1 - c[3] * x2) * c[0];
    [x0, x1, x2]
}

/// `W = H C⁻ᵀ` for a 3×3 block `H` (row-major): each row `w` of `W` solves `C wᵀ = hᵀ`.
#[inline]
pub(super) fn chol3_right_solve(c: &Chol3, h: &Block) -> Block {
    let mut w = [0.0; 9];
    for a in 0..3 {
        let r = chol3_forward(c, [h[3 * a], h[3 * a + 1], h[3 * a + 2]]);
        w[3 * a..3 * a + 3].copy_from_slice(&r);
    }
    w
}

/// `y −= W z` (the forward sweep's update of a later node).
#[inline]
pub(super) fn sub_w_z(y: &mut [f64], w: &Block, z: &[f64; 3]) {
    for a in 0..3 {
        y[a] -= w[3 * a] * z[0] + w[3 * a + 1] * z[1] + w[3 * a + 2] * z[2];
    }
}

/// `y −= Wᵀ x` (the backward sweep's update from a later node).
#[inline]
pub(super) fn sub_wt_x(y: &mut [f64; 3], w: &Block, x: &[f64]) {
    for (b, yb) in y.iter_mut().enumerate() {
        *yb -= w[b] * x[0] + w[3 + b] * x[1] + w[6 + b] * x[2];
    }
}

/// `P = X Yᵀ` of two 3×3 blocks (row-major), each entry summed in index order.
#[inline]
pub(super) fn mul_abt(x: &Block, y: &Block) -> Block {
    let mut p = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            p[3 * r + c] =
                x[3 * r] * y[3 * c] + x[3 * r + 1] * y[3 * c + 1] + x[3 * r + 2] * y[3 * c + 2];
        }
    }
    p
}
