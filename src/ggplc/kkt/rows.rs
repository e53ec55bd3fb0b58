//! The rows of eq. 12 as the solver takes them: [`Row`] (up to [`MAX_ROW_NNZ`] entries) and
//! the half-size [`PairRow`].

use super::KktError;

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
    pub(super) fn dot(&self, x: &[f64]) -> f64 {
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

/// Row `r`'s share `a b̂/α` of a right-hand side `f + Aᵀ D⁻¹ b̂` (λ eliminated from eq. 12),
/// added at `rhs[local[c] * stride + off]` for each of its columns `c`.
#[inline(always)]
pub(super) fn add_row_rhs<const C: usize>(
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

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
            fused.set_settings(fused.settings().with_reuse_max_rows(0));
            [
                KktSolver::new(),
                KktSolver::with_settings(KktSettings::default().with_dense_max(1)),
                KktSolver::with_settings(KktSettings::default().with_dense_max(64)),
                KktSolver::with_settings(
                    KktSettings::default()
                        .with_dense_max(1)
                        .with_large_method(LargeMethod::Cg),
                ),
                KktSolver::with_settings(
                    KktSettings::default()
                        .with_dense_max(1)
                        .with_large_method(LargeMethod::Cg)
                        .with_cg_precond(CgPrecond::Jacobi),
                ),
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
}
