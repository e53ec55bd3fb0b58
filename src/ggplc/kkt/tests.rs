//! Tests of the whole solve against the dense reference.

use super::test_support::*;
use super::*;
use nalgebra::{DMatrix, DVector};
use rand::{seq::SliceRandom, Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn fast_equals_dense_on_random_block_systems() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    // 64 / 256: the bitmask, list and CG paths all get components; the default solver
    // (bitmask up to 128 columns) takes every one of these directly.
    let mut solver = KktSolver::with_settings(
        KktSettings::default()
            .with_dense_max(64)
            .with_direct_max(256),
    );
    let mut cg = KktSolver::with_settings(
        KktSettings::default()
            .with_dense_max(64)
            .with_large_method(LargeMethod::Cg),
    );
    let mut default = KktSolver::new();
    let (mut saw_dense, mut saw_sparse, mut saw_cg, mut saw_lone) = (false, false, false, false);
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
        let mut solver = KktSolver::with_settings(
            KktSettings::default()
                .with_dense_max(dense_max)
                .with_large_method(method),
        );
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
fn swarm_like_axis_all_paths() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for (n, p) in [(80, 0.2), (200, 0.5), (300, 0.9)] {
        let s = swarm_axis(&mut rng, n, p);
        let st = assert_equal(&s, &mut KktSolver::new(), &format!("n {n}"));
        assert_equal(
            &s,
            &mut KktSolver::with_settings(KktSettings::default().with_dense_max(1)),
            &format!("sparse n {n}"),
        );
        assert_equal(
            &s,
            &mut KktSolver::with_settings(
                KktSettings::default()
                    .with_dense_max(1)
                    .with_large_method(LargeMethod::Cg),
            ),
            &format!("cg n {n}"),
        );
        assert_equal(
            &s,
            &mut KktSolver::with_settings(KktSettings::default().with_dense_max(64)),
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
    let mut solver =
        KktSolver::with_settings(KktSettings::default().with_large_method(LargeMethod::Cg));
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
        let mut solver = KktSolver::with_settings(KktSettings::default().with_large_method(method));
        let _ = fast(&mut solver, &s);
        assert_buffers_stay(&mut solver, &s, &format!("{method:?}"), |v| {
            vec![
                addr(&v.an.parent),
                addr(&v.an.rows_sorted),
                addr(&v.an.cols),
                addr(&v.small.dense),
                addr(&v.cg.p),
                addr(&v.cg.compact.nb),
                addr(&v.an.local),
                addr(&v.list.adj),
                addr(&v.list.l_idx),
                addr(&v.list.l_val),
                addr(&v.rhs),
                addrs(&v.list.adj),
                addr(&v.cache.words),
                addr(&v.small.entry_val),
                addr(&v.small.entry_idx),
                addr(&v.list.s_val),
                addr(&v.list.s_idx),
            ]
        });
    }
}
