//! The safe-mode active set: the candidate separation rows that are off, the iteration that
//! releases pulling rows and switches violated off rows on (module docs of [`super`], step 7),
//! and the memory of which rows pushed, pulled or were on, carried to the next tick.

use nalgebra::Vector3;

use crate::ggplc::Row;

use super::{
    env_kind_of, fits_beside, separation_pair_row, snap_of, snap_row, unit, SafeState, K_ENV, K_SEP,
};
use crate::swarm::collision::CollisionSettings;
use crate::swarm::{LawError, SwarmLaw};

/// Number of elements in exactly one of two sorted lists.
fn symmetric_difference(a: &[u64], b: &[u64]) -> usize {
    let (mut i, mut j, mut n) = (0, 0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Equal => {
                i += 1;
                j += 1;
            }
            std::cmp::Ordering::Less => {
                n += 1;
                i += 1;
            }
            std::cmp::Ordering::Greater => {
                n += 1;
                j += 1;
            }
        }
    }
    n + (a.len() - i) + (b.len() - j)
}

/// Membership queries on a sorted key list. The candidate pairs arrive in lexicographic order
/// (their keys increase), so each query walks forward from the previous one: one linear pass per
/// tick instead of a binary search per candidate. A query below the previous one (the hash
/// grid's order for large swarms) falls back to a binary search, so any order gives the same
/// answers as `binary_search(..).is_ok()`.
pub(super) struct KeyCursor<'a> {
    keys: &'a [u64],
    /// Number of keys below the previous query.
    pos: usize,
}

impl<'a> KeyCursor<'a> {
    pub(super) fn new(keys: &'a [u64]) -> Self {
        KeyCursor { keys, pos: 0 }
    }

    #[inline]
    pub(super) fn contains(&mut self, key: u64) -> bool {
        if self.pos > 0 && self.keys[self.pos - 1] >= key {
            self.pos = self.keys.partition_point(|k| *k < key);
        } else {
            while self.pos < self.keys.len() && self.keys[self.pos] < key {
                self.pos += 1;
            }
        }
        self.keys.get(self.pos) == Some(&key)
    }
}

/// A candidate separation row that is off: `n·(s_i − s_j) ≥ b`.
#[derive(Debug, Clone, Copy)]
pub(super) struct OffRow {
    pub(super) i: usize,
    pub(super) j: usize,
    pub(super) n: Vector3<f64>,
    pub(super) b: f64,
    pub(super) key: u64,
}

impl OffRow {
    /// `b − n·(s_i − s_j)` for the command `ẋ` (> 0: violated).
    fn shortfall(&self, xdot: &[f64]) -> f64 {
        self.b - self.n.dot(&(snap_of(xdot, self.i) - snap_of(xdot, self.j)))
    }

    /// Violated by the command `ẋ` ([`violated`]).
    fn violated(&self, xdot: &[f64]) -> bool {
        violated(self.shortfall(xdot), self.b)
    }

    fn row(&self, alpha: f64) -> Row {
        separation_pair_row(self.i, self.j, &self.n, self.b, alpha)
    }

    /// The off row of an on separation row (its first three entries are `n` on i's snap).
    fn of_row(r: &Row, key: u64) -> OffRow {
        OffRow {
            i: r.col[0] as usize / 4,
            j: r.col[3] as usize / 4,
            n: Vector3::new(r.val[0], r.val[1], r.val[2]),
            b: r.b_hat,
            key,
        }
    }
}

/// An envelope row of drone `i` that is off: `a·s_i ≥ b` (thrust, tilt or rate; its key holds
/// the kind).
#[derive(Debug, Clone, Copy)]
pub(super) struct EnvOff {
    pub(super) i: usize,
    pub(super) a: Vector3<f64>,
    pub(super) b: f64,
    pub(super) key: u64,
    /// A tilt or rate row (at most two of them per drone, not nearly collinear).
    pub(super) attitude: bool,
}

impl EnvOff {
    /// `b − a·s_i` for the command `ẋ` (> 0: violated).
    fn shortfall(&self, xdot: &[f64]) -> f64 {
        self.b - self.a.dot(&snap_of(xdot, self.i))
    }

    /// Violated by the command `ẋ` ([`violated`]).
    fn violated(&self, xdot: &[f64]) -> bool {
        violated(self.shortfall(xdot), self.b)
    }

    /// Whether it may join drone i's attitude rows that are on (the unit directions of up to
    /// two, and how many there are, from [`attitude_rows_on`]): the rule of the first pass,
    /// [`fits_beside`].
    fn fits(&self, (on, count): ([Vector3<f64>; 2], usize)) -> bool {
        fits_beside(&on[..count], &unit(&self.a))
    }
}

/// Whether `key` is an attitude (tilt or rate) envelope row's.
fn is_attitude_key(key: u64) -> bool {
    key >> 60 == K_ENV >> 60 && env_kind_of(key).is_none_or(|k| k.is_attitude())
}

/// The unit directions of drone i's attitude rows that are on (`keys` parallel to `rows`):
/// the first two, and their count capped at 2 (the rule of two never keeps more; a third
/// would not fit either way).
fn attitude_rows_on(keys: &[u64], rows: &[Row], i: usize) -> ([Vector3<f64>; 2], usize) {
    let mut on = [Vector3::zeros(); 2];
    let mut count = 0;
    for (key, r) in keys.iter().zip(rows) {
        if is_attitude_key(*key) && r.col[0] as usize == 4 * i {
            on[count] = unit(&Vector3::new(r.val[0], r.val[1], r.val[2]));
            count += 1;
            if count == 2 {
                break;
            }
        }
    }
    (on, count)
}

/// A row counts as violated when `a·s < b − VIOLATION_TOL (1 + |b|)`.
const VIOLATION_TOL: f64 = 1e-6;

/// Whether a row `a·s ≥ b` whose command falls short by `shortfall = b − a·s` is violated:
/// `shortfall > VIOLATION_TOL (1 + |b|)` (separation and envelope rows alike).
fn violated(shortfall: f64, b: f64) -> bool {
    shortfall > VIOLATION_TOL * (1.0 + b.abs())
}

impl SwarmLaw {
    /// The active-set iteration after the first solve: rows that only a predictor switched on
    /// and that pull (λ > 0) are released, candidate separation rows the command violates are
    /// switched on, and so are the envelope rows it violates (`alpha_e`: their regularization);
    /// eq. 12 is solved again, until nothing changes or `max_solves` solves ran. Returns
    /// (solves, rows released, partial re-solves).
    pub(super) fn iterate_active_set(
        &mut self,
        tracking_rows: usize,
        alpha_c: f64,
        alpha_e: f64,
        col: &CollisionSettings,
    ) -> Result<(usize, usize, usize), LawError> {
        let (mut solves, mut released, mut partial_solves) = (1, 0, 0);
        while col.release_pulling && solves < col.max_solves {
            let st = &mut self.safe;
            let n_off = st.off.len();
            // Release pulling rows (the separation rows among them become off rows again).
            let n_env_off = st.env_off.len();
            let mut w = 0;
            for k in 0..st.keys.len() {
                let r = self.rows[tracking_rows + k];
                if st.pred_on[k] && self.lambda[tracking_rows + k] > 0.0 {
                    st.partial.mark(&r);
                    if st.keys[k] >> 60 == K_SEP >> 60 {
                        // Only the last command may ask for it next tick (as for a row that
                        // pulled when on).
                        st.blocked_next.push(st.keys[k]);
                        st.off.push(OffRow::of_row(&r, st.keys[k]));
                    } else if st.keys[k] >> 60 == K_ENV >> 60 {
                        st.env_off.push(EnvOff::of_row(&r, st.keys[k]));
                    }
                    continue;
                }
                self.rows[tracking_rows + w] = r;
                // The partial re-solve keeps the λ of the rows it does not solve.
                self.lambda[tracking_rows + w] = self.lambda[tracking_rows + k];
                st.keys[w] = st.keys[k];
                st.pred_on[w] = st.pred_on[k];
                w += 1;
            }
            let dropped = st.keys.len() - w;
            released += dropped;
            self.rows.truncate(tracking_rows + w);
            self.lambda.truncate(tracking_rows + w);
            st.keys.truncate(w);
            st.pred_on.truncate(w);
            // Switch on the off rows (of before this pass) that the command violates.
            let mut added = 0;
            let (xdot, rows, keys, pred_on, partial) = (
                &self.xdot,
                &mut self.rows,
                &mut st.keys,
                &mut st.pred_on,
                &mut st.partial,
            );
            let mut idx = 0;
            st.off.retain(|o| {
                idx += 1;
                if idx > n_off || !o.violated(xdot) {
                    return true;
                }
                let r = o.row(alpha_c);
                partial.mark(&r);
                rows.push(r);
                keys.push(o.key);
                pred_on.push(true);
                added += 1;
                false
            });
            added += self.switch_on_envelope(tracking_rows, n_env_off, alpha_e);
            if dropped == 0 && added == 0 {
                break;
            }
            partial_solves += usize::from(self.resolve_kkt()?);
            solves += 1;
        }
        Ok((solves, released, partial_solves))
    }

    /// A re-solve of the iteration: on the drones whose rows changed where it pays
    /// ([`resolve::Partial`](super::resolve::Partial)), else of the whole system. Returns
    /// whether it was partial.
    fn resolve_kkt(&mut self) -> Result<bool, LawError> {
        self.lambda.resize(self.rows.len(), 0.0);
        let settings = self.solver.settings();
        let (m, f) = (&self.m_diag, &self.f_nc);
        let (x, l) = (&mut self.xdot, &mut self.lambda);
        if self.safe.partial.solve(settings, m, f, &self.rows, x, l) {
            return Ok(true);
        }
        self.solve_full()?;
        Ok(false)
    }

    /// Eq. 12 on the whole system; tells the partial re-solves whether it took CG.
    pub(super) fn solve_full(&mut self) -> Result<(), LawError> {
        self.solve_kkt()?;
        self.safe
            .partial
            .after_full_solve(self.last_solve.cg_components > 0);
        Ok(())
    }

    /// Switch on the off envelope rows (the first `n_env_off`, of before this pass) that the
    /// command violates, attitude rows only where they fit beside the drone's attitude rows that
    /// are on ([`EnvOff::fits`]). Returns how many were switched on.
    fn switch_on_envelope(
        &mut self,
        tracking_rows: usize,
        n_env_off: usize,
        alpha_e: f64,
    ) -> usize {
        let st = &mut self.safe;
        let (xdot, rows, keys, pred_on, partial) = (
            &self.xdot,
            &mut self.rows,
            &mut st.keys,
            &mut st.pred_on,
            &mut st.partial,
        );
        let (mut added, mut idx) = (0, 0);
        st.env_off.retain(|o| {
            idx += 1;
            if idx > n_env_off || !o.violated(xdot) {
                return true;
            }
            if o.attitude && !o.fits(attitude_rows_on(keys, &rows[tracking_rows..], o.i)) {
                return true;
            }
            let r = snap_row(o.i, &o.a, o.b, alpha_e);
            partial.mark(&r);
            rows.push(r);
            keys.push(o.key);
            pred_on.push(true);
            added += 1;
            false
        });
        added
    }

    /// After the last solve: the off envelope rows the command violates (0 at a fixed point,
    /// unless an attitude row did not fit beside two others).
    pub(super) fn envelope_residuals(&self) -> usize {
        let st = &self.safe;
        st.env_off.iter().filter(|o| o.violated(&self.xdot)).count()
    }

    /// After the last solve: the off candidate separation rows the command violates (0 at a
    /// fixed point), and the largest shortfall `b − n·Δs` of an on separation row (m/s⁴; the
    /// rows are regularized by `α_c`, so an on row falls short by `α_c |λ|`).
    pub(super) fn separation_residuals(&self, tracking_rows: usize) -> (usize, f64) {
        let st = &self.safe;
        let off = st.off.iter().filter(|o| o.violated(&self.xdot)).count();
        let on = st
            .keys
            .iter()
            .enumerate()
            .filter(|(_, key)| **key >> 60 == K_SEP >> 60)
            .map(|(k, key)| {
                OffRow::of_row(&self.rows[tracking_rows + k], *key).shortfall(&self.xdot)
            })
            .fold(0.0, f64::max);
        (off, on)
    }
}

impl EnvOff {
    /// Drone i's envelope row `r` under `key`, off.
    pub(super) fn of_env(i: usize, r: &crate::swarm::envelope::EnvRow, key: u64) -> EnvOff {
        EnvOff {
            i,
            a: r.a,
            b: r.b,
            key,
            attitude: r.kind.is_attitude(),
        }
    }

    /// The off row of an on envelope row (its first three entries are `a` on i's snap).
    fn of_row(r: &Row, key: u64) -> EnvOff {
        EnvOff {
            i: r.col[0] as usize / 4,
            a: Vector3::new(r.val[0], r.val[1], r.val[2]),
            b: r.b_hat,
            key,
            attitude: is_attitude_key(key),
        }
    }
}

impl SafeState {
    /// Memory for the next tick, from the multipliers `lambda` of this tick's non-tracking rows
    /// (parallel to `keys`): rows that pushed (λ < 0: −Aᵀλ acts along +a), and separation rows
    /// that pulled (blocked from the s⁰ test until the last command asks for them; the weak ones,
    /// `α_c λ < contact_hysteresis`, for the contact hysteresis). Returns the number of rows
    /// that switched on or off since the last tick.
    pub(super) fn remember(
        &mut self,
        lambda: &[f64],
        alpha_c: f64,
        contact_hysteresis: f64,
        n: usize,
    ) -> usize {
        self.pushing.clear();
        self.weak.clear();
        for (key, l) in self.keys.iter().zip(lambda) {
            if *l < 0.0 {
                self.pushing.push(*key);
            } else if *l > 0.0 && key >> 60 == K_SEP >> 60 {
                self.blocked_next.push(*key);
                if *l * alpha_c < contact_hysteresis {
                    self.weak.push(*key);
                }
            }
        }
        self.pushing.sort_unstable();
        self.weak.sort_unstable();
        self.blocked_next.sort_unstable();
        std::mem::swap(&mut self.blocked, &mut self.blocked_next);
        self.blocked_next.clear();
        self.active.clear();
        self.active.extend_from_slice(&self.keys);
        self.active.sort_unstable();
        let set_changes = symmetric_difference(&self.active, &self.active_prev);
        std::mem::swap(&mut self.active, &mut self.active_prev);
        self.prev_n = n;
        set_changes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symmetric_difference_counts() {
        assert_eq!(symmetric_difference(&[1, 2, 3], &[2, 3, 4, 5]), 3);
        assert_eq!(symmetric_difference(&[], &[7]), 1);
        assert_eq!(symmetric_difference(&[1, 9], &[1, 9]), 0);
    }

    #[test]
    fn key_cursor_answers_as_binary_search_in_any_order() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut keys: Vec<u64> = (0..300).map(|_| rng.gen_range(0..1000)).collect();
        keys.sort_unstable();
        keys.dedup();
        // Increasing queries (the candidate order), then random ones (the grid's order).
        let mut queries: Vec<u64> = (0..1000).collect();
        queries.extend((0..2000).map(|_| rng.gen_range(0..1100)));
        let mut c = KeyCursor::new(&keys);
        let mut hits = 0;
        for q in queries {
            let want = keys.binary_search(&q).is_ok();
            assert_eq!(c.contains(q), want, "query {q}");
            hits += want as usize;
        }
        assert!(hits > 300);
        assert!(!KeyCursor::new(&[]).contains(3));
    }
}
