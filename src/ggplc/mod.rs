//! TEMPORARY stand-in with the agreed API (replaced by the real module on merge).
use crate::config::Gains;
use nalgebra::{DMatrix, DVector};

#[derive(Clone, Copy, Debug)]
pub struct Row {
    pub len: u8,
    pub col: [u32; 6],
    pub val: [f64; 6],
    pub b_hat: f64,
    pub alpha: f64,
}
impl Row {
    pub fn new(entries: &[(usize, f64)], b_hat: f64, alpha: f64) -> Row {
        let mut r = Row {
            len: entries.len() as u8,
            col: [0; 6],
            val: [0.0; 6],
            b_hat,
            alpha,
        };
        for (k, (c, v)) in entries.iter().enumerate() {
            r.col[k] = *c as u32;
            r.val[k] = *v;
        }
        r
    }
}
pub mod baumgarte {
    use super::Gains;
    #[derive(Clone, Copy, Debug, PartialEq)]
    pub struct Baumgarte {
        pub beta: [f64; 4],
    }
    impl Baumgarte {
        pub fn from_beta(beta: [f64; 4]) -> Self {
            Baumgarte { beta }
        }
        pub fn from_pairs(omega: [f64; 2], zeta: [f64; 2]) -> Self {
            let (a1, a0) = (2.0 * zeta[0] * omega[0], omega[0] * omega[0]);
            let (b1, b0) = (2.0 * zeta[1] * omega[1], omega[1] * omega[1]);
            Baumgarte {
                beta: [a0 * b0, a1 * b0 + a0 * b1, a0 + b0 + a1 * b1, a1 + b1],
            }
        }
        pub fn from_gains(g: &Gains) -> Self {
            match g {
                Gains::Beta(b) => Self::from_beta(*b),
                Gains::Pairs { omega, zeta } => Self::from_pairs(*omega, *zeta),
            }
        }
        pub fn stabilized(&self, g: [f64; 4], c: f64) -> f64 {
            let b = self.beta;
            -b[3] * g[3] - b[2] * g[2] - b[1] * g[1] - b[0] * (g[0] - c)
        }
    }
}
pub use baumgarte::Baumgarte;
#[derive(Debug)]
pub struct KktError;
#[derive(Default)]
pub struct KktSolver;
impl KktSolver {
    pub fn new() -> Self {
        KktSolver
    }
    pub fn solve(
        &mut self,
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row],
        xdot: &mut [f64],
        lambda: &mut [f64],
    ) -> Result<(), KktError> {
        let n = m_diag.len();
        let mut h = DMatrix::from_diagonal(&DVector::from_column_slice(m_diag));
        let mut rhs = DVector::from_column_slice(f_nc);
        for r in rows {
            for a in 0..r.len as usize {
                rhs[r.col[a] as usize] += r.val[a] * r.b_hat / r.alpha;
                for b in 0..r.len as usize {
                    h[(r.col[a] as usize, r.col[b] as usize)] += r.val[a] * r.val[b] / r.alpha;
                }
            }
        }
        let x = h.cholesky().ok_or(KktError)?.solve(&rhs);
        xdot[..n].copy_from_slice(x.as_slice());
        for (k, r) in rows.iter().enumerate() {
            let ax: f64 = (0..r.len as usize)
                .map(|a| r.val[a] * x[r.col[a] as usize])
                .sum();
            lambda[k] = (ax - r.b_hat) / r.alpha;
        }
        Ok(())
    }
}
