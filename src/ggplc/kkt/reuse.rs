//! Structure reuse between calls ([`KktSettings::reuse_factors`](super::KktSettings::reuse_factors)):
//! the last call's rows (all but `b̂`), masses and settings, so that a call whose `H` is bit
//! for bit the last one skips the analysis and solves with the stored factors.

use super::settings::SettingsKey;
use super::Row;

/// Structure of the last call: the rows as words ([`push_structure`]), about half the bytes
/// of the rows themselves, the masses and the settings; `settings == None` means nothing is
/// stored (the next call analyses afresh).
#[derive(Clone, Debug, Default)]
pub(super) struct StructureCache {
    pub(super) words: Vec<u64>,
    pub(super) masses: Vec<f64>,
    pub(super) settings: Option<SettingsKey>,
}

impl StructureCache {
    /// Whether the masses are bit for bit the stored ones.
    pub(super) fn same_masses(&self, m_diag: &[f64]) -> bool {
        self.masses.len() == m_diag.len()
            && self
                .masses
                .iter()
                .zip(m_diag)
                .fold(true, |ok, (a, b)| ok & (a.to_bits() == b.to_bits()))
    }

    /// Stores a validated structure for the next call: the rows from `k` on (the stored words
    /// up to `word` are those of `rows[..k]`); with the reuse off (or too many rows), forgets
    /// it.
    pub(super) fn store<const C: usize>(
        &mut self,
        m_diag: &[f64],
        rows: &[Row<C>],
        settings: SettingsKey,
        on: bool,
        k: usize,
        word: usize,
    ) {
        if !on {
            self.settings = None;
            return;
        }
        self.words.truncate(word);
        push_structure(&mut self.words, &rows[k..]);
        self.masses.clear();
        self.masses.extend_from_slice(m_diag);
        self.settings = Some(settings);
    }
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
pub(super) fn first_difference<const C: usize>(
    words: &[u64],
    rows: &[Row<C>],
) -> Option<(usize, usize)> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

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
            fresh.set_settings(fresh.settings().with_reuse_factors(false));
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
            assert_eq!(solver.cache.words, w, "{tag}: stored structure");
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
        solver.set_settings(solver.settings().with_dense_max(64));
        let (x, _, st) = fast(&mut solver, &t);
        assert!(!st.reused_structure);
        let mut fresh = KktSolver::with_settings(KktSettings::default().with_dense_max(64));
        fresh.set_settings(fresh.settings().with_reuse_factors(false));
        assert_eq!(x, fast(&mut fresh, &t).0, "setting");
        // Above `reuse_max_rows`: never stored, never reused.
        let (_, _, st) = fast(&mut solver, &t);
        assert!(st.reused_structure);
        solver.set_settings(solver.settings().with_reuse_max_rows(t.rows.len() - 1));
        for _ in 0..2 {
            let (_, _, st) = fast(&mut solver, &t);
            assert!(!st.reused_structure && st.reused_factors == 0);
        }
        solver.set_settings(solver.settings().with_reuse_max_rows(t.rows.len()));
        // A call that fails part-way (CG cannot meet a zero tolerance) stores nothing for reuse.
        let mut cg = KktSolver::with_settings(
            KktSettings::default()
                .with_dense_max(1)
                .with_large_method(LargeMethod::Cg),
        );
        cg.set_settings(cg.settings().with_cg_tol(0.0));
        let (mut x, mut l) = (vec![0.0; t.m.len()], vec![0.0; t.rows.len()]);
        let e = cg.solve(&t.m, &t.f, &t.rows, &mut x, &mut l);
        assert!(matches!(e, Err(KktError::NotConverged { .. })), "{e:?}");
        cg.set_settings(cg.settings().with_cg_tol(1e-11));
        let (_, _, st) = fast(&mut cg, &t);
        assert!(!st.reused_structure && st.cg_components > 0, "{st:?}");
        assert!(fast(&mut cg, &t).2.reused_structure);
        // Off: never reused.
        solver.set_settings(solver.settings().with_reuse_factors(false));
        let (_, _, st) = fast(&mut solver, &t);
        assert!(!st.reused_structure && st.reused_factors == 0);
    }

    /// List-LDLᵀ components (above `dense_max`) keep their factors too: on the same structure
    /// they are reused, and the answer is bit for bit a fresh factorization's.
    #[test]
    fn reused_list_factors_equal_a_fresh_factorization() {
        let mut rng = ChaCha8Rng::seed_from_u64(37);
        let base = swarm3(&mut rng, 120, 6.0, [1.0; 3], [1.0; 3]);
        let mut solver = KktSolver::with_settings(KktSettings::default().with_dense_max(6));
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
        let mut fresh = KktSolver::with_settings(KktSettings::default().with_dense_max(6));
        fresh.set_settings(fresh.settings().with_reuse_factors(false));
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
}
