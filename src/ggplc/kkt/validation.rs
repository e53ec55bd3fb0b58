//! Input checks of a solve: a branch-free acceptance test, and the checks that name the first
//! offender as a [`KktError`] when it fails.

use super::{KktError, Row, NONE};

/// Branch-free acceptance test with exactly the accept set of [`validate`] (which runs only when
/// this one fails, to name the offender; its row rules are [`row_error`]'s).
///
/// `rows[..full.start]` are known valid but for `b̂` (equal to a validated structure): only
/// their `b̂` is checked; so are the masses when `masses_known`. `rows[full.end..]` are not
/// checked here (the caller's analysis checks them, [`row_error`]).
pub(super) fn quick_valid<const C: usize>(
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

pub(super) fn validate<const C: usize>(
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
pub(super) fn row_error<const C: usize>(k: usize, r: &Row<C>, n: usize) -> Option<KktError> {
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

#[cfg(test)]
mod tests {

    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;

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
                    solver.set_settings(solver.settings().with_reuse_max_rows(max_rows));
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
