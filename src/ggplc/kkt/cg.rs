//! Preconditioned CG on the large single-priority components, twins side by side (up to four
//! right-hand sides interleaved, `v[i·K + g]`), `H` applied matrix-free from its compact copy.

use super::compact::{CompactH, CompactStore};
use super::components::Analysis;
use super::ordering::breadth_first;
use super::precond::{jacobi, Sweeps};
use super::simd::{cg_direction, cg_update, lanes_dot, Avx2, CgStep};
use super::{CgPrecond, KktError, KktSettings, Sys};

/// Iterations of a CG group ([`Cg::solve_group`]) and how many of its components ran
/// symmetric Gauss–Seidel.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct CgRun {
    pub(super) iterations: usize,
    pub(super) sgs_components: usize,
}

/// Whether a CG component of `nc` columns is renumbered breadth first
/// ([`KktSettings::reorder_min`]).
pub(super) fn renumbers(s: &KktSettings, nc: usize) -> bool {
    nc >= s.reorder_min
}

/// The vectors and the compact `H` of CG, `K` lanes interleaved per node.
#[derive(Clone, Debug, Default)]
pub(super) struct Cg {
    pub(super) x: Vec<f64>,
    pub(super) r: Vec<f64>,
    pub(super) z: Vec<f64>,
    pub(super) p: Vec<f64>,
    pub(super) q: Vec<f64>,
    /// `diag(H)` and its inverse (Jacobi, and the sweeps of symmetric Gauss–Seidel).
    pub(super) diag: Vec<f64>,
    pub(super) inv_diag: Vec<f64>,
    /// Two sweep vectors of symmetric Gauss–Seidel.
    pub(super) t: Vec<f64>,
    pub(super) u: Vec<f64>,
    /// The right-hand sides `f + Aᵀ D⁻¹ b̂`, one per lane.
    pub(super) rhs: Vec<f64>,
    pub(super) compact: CompactStore,
    /// Breadth-first order of a large component: new label → old, old → new, and scratch for
    /// the columns being permuted.
    pub(super) order: Vec<u32>,
    pub(super) label: Vec<u32>,
    pub(super) cols: Vec<u32>,
}

/// The vectors one CG run writes.
struct Work<'a> {
    x: &'a mut [f64],
    r: &'a mut [f64],
    z: &'a mut [f64],
    p: &'a mut [f64],
    q: &'a mut [f64],
    t: &'a mut [f64],
    u: &'a mut [f64],
}

/// What one CG run reads: `H` (with the sweeps when symmetric Gauss–Seidel preconditions
/// it), the right-hand sides, `diag(H)⁻¹` and the preconditioner's diagonal.
struct Problem<'a> {
    op: CompactH<'a>,
    sweeps: Option<Sweeps<'a>>,
    rhs: &'a [f64],
    inv_diag: &'a [f64],
    pre: &'a [f64],
    nc: usize,
}

/// The per-lane state of CG between iterations.
struct Lanes<const K: usize> {
    active: [bool; K],
    rz: [f64; K],
    rr: [f64; K],
}

impl Cg {
    /// Solves the components of `group` (one `H`, one right-hand side each: twins) by CG, at
    /// most four at a time; returns the iterations summed over the chunks and the components
    /// that ran symmetric Gauss–Seidel.
    pub(super) fn solve_group<const C: usize>(
        &mut self,
        an: &mut Analysis,
        s: &KktSettings,
        group: &[u32],
        sys: Sys<C>,
        xdot: &mut [f64],
    ) -> Result<CgRun, KktError> {
        let mut total = CgRun::default();
        for chunk in group.chunks(4) {
            let (iterations, sgs) = match chunk.len() {
                1 => self.multi::<1, C>(an, s, chunk, sys, xdot)?,
                2 => self.multi::<2, C>(an, s, chunk, sys, xdot)?,
                // Three twins (the paper's x, y, z) run in four lanes, the fourth idle: whole
                // 4-wide vector operations instead of a 2-wide one and a scalar one.
                _ => self.multi::<4, C>(an, s, chunk, sys, xdot)?,
            };
            total.iterations += iterations;
            if sgs {
                total.sgs_components += chunk.len();
            }
        }
        Ok(total)
    }

    /// Preconditioned CG on the (at most `K`) components of `chunk`, which share one `H`
    /// (twins), run side by side:
    /// one pass over the rows serves all `K` right-hand sides (the vectors are interleaved,
    /// `v[i·K + g]`). `H` is applied matrix-free from a compact copy of the component's rows in
    /// local numbering (`H p = M p + Aᵀ D⁻¹ (A p)`). The start is the caller's `ẋ` (the previous
    /// tick's solution, [`KktSettings::warm_start`]) when that is a better start than the Jacobi
    /// guess `D_H⁻¹ rhs`. Stops at `‖rhs − H ẋ‖ ≤ cg_tol ‖rhs‖` per right-hand side, checked
    /// against the true residual; returns the iterations and whether symmetric Gauss–Seidel
    /// preconditioned them.
    ///
    /// With symmetric Gauss–Seidel ([`CgPrecond`]; `H = E + D + Eᵀ`, only a diagonal and
    /// edges) CG runs on the swept system `(D + E)⁻¹ H (D + Eᵀ)⁻¹ y = (D + E)⁻¹ rhs`,
    /// `ẋ = (D + Eᵀ)⁻¹ y`, preconditioned by `D` ([`Sweeps`]); that is PCG with
    /// `M = (D + E) D⁻¹ (D + Eᵀ)` on `H`, one pair of sweeps per iteration instead of `H p`.
    /// Its residual is `(D + E)⁻¹` times `H`'s, so it stops at `H`'s tolerance over a bound of
    /// `‖D + E‖₂²`, and `ẋ` is then accepted on `H`'s true residual as with Jacobi.
    ///
    /// `chunk` may hold fewer than `K` components: the lanes past it are idle (zero right-hand
    /// side, zero start, never active, never failing), so the others run exactly as in a run
    /// of `chunk.len()` lanes.
    ///
    /// On x86-64 CPUs with AVX2 the same code runs compiled for AVX2 (detected at run time): the
    /// same IEEE operations in the same order (no FMA contraction), so the same bits.
    fn multi<const K: usize, const C: usize>(
        &mut self,
        an: &mut Analysis,
        s: &KktSettings,
        chunk: &[u32],
        sys: Sys<C>,
        xdot: &mut [f64],
    ) -> Result<(usize, bool), KktError> {
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = Avx2::detect().filter(|_| s.simd) {
            // SAFETY: an `Avx2` exists only on a CPU with AVX2.
            return unsafe { self.multi_avx2::<K, C>(avx2, an, s, chunk, sys, xdot) };
        }
        self.run::<K, C>(None, an, s, chunk, sys, xdot)
    }

    /// [`Cg::multi`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn multi_avx2<const K: usize, const C: usize>(
        &mut self,
        avx2: Avx2,
        an: &mut Analysis,
        s: &KktSettings,
        chunk: &[u32],
        sys: Sys<C>,
        xdot: &mut [f64],
    ) -> Result<(usize, bool), KktError> {
        self.run::<K, C>(Some(avx2), an, s, chunk, sys, xdot)
    }

    /// The body of [`Cg::multi`]; with `avx2`, the four-lane kernels use AVX2.
    #[inline(always)]
    fn run<const K: usize, const C: usize>(
        &mut self,
        avx2: Option<Avx2>,
        an: &mut Analysis,
        s: &KktSettings,
        chunk: &[u32],
        sys: Sys<C>,
        xdot: &mut [f64],
    ) -> Result<(usize, bool), KktError> {
        let nc = an.col_range(chunk[0] as usize).len();
        self.load::<K, C>(an, chunk, sys, nc);
        if renumbers(s, nc) {
            self.renumber::<K>(an, chunk, nc);
        }
        for (g, &t) in chunk.iter().enumerate() {
            let t0 = an.col_start[t as usize] as usize;
            for (i, &c) in an.cols[t0..t0 + nc].iter().enumerate() {
                self.x[i * K + g] = xdot[c as usize];
            }
        }
        let (w_one, sgs) = self.precondition::<K>(s.cg_precond, nc);
        let pb = Problem {
            op: self.compact.op(w_one),
            sweeps: sgs.then(|| self.compact.sweeps(&self.diag, &self.inv_diag, w_one)),
            rhs: &self.rhs,
            inv_diag: &self.inv_diag,
            // CG's preconditioner: `D⁻¹` on `H` (Jacobi), or `D` on the swept operator
            // `(D + E)⁻¹ H (D + Eᵀ)⁻¹` (which makes it `(D + E) D⁻¹ (D + Eᵀ)` on `H`).
            pre: if sgs { &self.diag } else { &self.inv_diag },
            nc,
        };
        let mut w = Work {
            x: &mut self.x,
            r: &mut self.r,
            z: &mut self.z,
            p: &mut self.p,
            q: &mut self.q,
            t: &mut self.t,
            u: &mut self.u,
        };
        let iters = solve_lanes::<K>(avx2, &pb, &mut w, s, chunk)?;
        for (g, &t) in chunk.iter().enumerate() {
            let t0 = an.col_start[t as usize] as usize;
            for (i, &c) in an.cols[t0..t0 + nc].iter().enumerate() {
                xdot[c as usize] = w.x[i * K + g];
            }
        }
        Ok((iters, sgs))
    }

    /// Compact `H` of the first component of `chunk` (the others have the same `H`): one-entry
    /// rows fold into the diagonal, rows `v ẋ_i − v ẋ_j` become weighted edges `w = v²/α` (a
    /// graph Laplacian: the paper's pair rows), anything else stays a general row. In the same
    /// pass, the right-hand sides `f + Aᵀ D⁻¹ b̂`, one per twin, each from its own rows (signs
    /// differ). The CG vectors are sized and zeroed.
    #[inline(always)]
    fn load<const K: usize, const C: usize>(
        &mut self,
        an: &Analysis,
        chunk: &[u32],
        sys: Sys<C>,
        nc: usize,
    ) {
        let len = nc * K;
        for v in [
            &mut self.rhs,
            &mut self.x,
            &mut self.r,
            &mut self.z,
            &mut self.p,
            &mut self.q,
        ] {
            v.clear();
            v.resize(len, 0.0);
        }
        let rows = sys.rows;
        let mut build = self.compact.builder(&an.local, &mut self.rhs);
        let c = an.col_range(chunk[0] as usize);
        build
            .d0
            .extend(an.cols[c].iter().map(|&c| sys.m_diag[c as usize]));
        let mut chunk_rows = 0;
        for (g, &t) in chunk.iter().enumerate() {
            let t = t as usize;
            let t0 = an.col_start[t] as usize;
            for (i, &c) in an.cols[t0..t0 + nc].iter().enumerate() {
                build.rhs[i * K + g] = sys.f_nc[c as usize];
            }
            chunk_rows += an.row_range(t).len();
        }
        if 2 * chunk_rows >= rows.len() {
            // The chunk holds most rows (one big cluster): one pass over the rows in storage
            // order instead of one strided pass per twin (the paper's x, y, z rows of a pair
            // are neighbours). Each component's rows come in the same order as in
            // `rows_sorted`, so the sums are bit for bit those of the per-twin passes.
            for (r, &rc) in rows.iter().zip(&an.row_comp) {
                if let Some(g) = chunk.iter().position(|&t| t == rc) {
                    build.row::<K, C>(r, g);
                }
            }
        } else {
            for (g, &t) in chunk.iter().enumerate() {
                for &k in &an.rows_sorted[an.row_range(t as usize)] {
                    build.row::<K, C>(&rows[k as usize], g);
                }
            }
        }
    }

    /// Renumbers the nodes of a CG group's components breadth first over the edges of the
    /// first one (all have the same graph), so that a node's neighbours sit near it in the
    /// interleaved vectors: `H p` then gathers from cache lines it has just read (N = 10 000
    /// in one cluster: 0.39 → 0.27 ms per product in a micro-benchmark). Permutes `cols` and
    /// `local` of every component in `chunk` (keeping `local[cols[c0 + i]] = i`) and relabels
    /// the compact `H` built so far and the right-hand sides; edge order is unchanged.
    #[inline(always)]
    fn renumber<const K: usize>(&mut self, an: &mut Analysis, chunk: &[u32], nc: usize) {
        let h = &mut self.compact;
        h.adjacency(nc, false, false);
        let (order, label) = (&mut self.order, &mut self.label);
        breadth_first(&h.nb_start, &h.nb, nc, order, label);
        for e in h.edge.iter_mut() {
            *e = [label[e[0] as usize], label[e[1] as usize]];
        }
        for c in h.col.iter_mut() {
            *c = label[*c as usize];
        }
        // `inv_diag` is free here (computed from `d0` after the renumbering): scratch.
        let tmp = &mut self.inv_diag;
        tmp.clear();
        tmp.extend_from_slice(&h.d0);
        for (d, &old) in h.d0.iter_mut().zip(order.iter()) {
            *d = tmp[old as usize];
        }
        tmp.clear();
        tmp.extend_from_slice(&self.rhs);
        let (rhs, _) = self.rhs.as_chunks_mut::<K>();
        let (prev, _) = tmp.as_chunks::<K>();
        for (v, &old) in rhs.iter_mut().zip(order.iter()) {
            *v = prev[old as usize];
        }
        for &t in chunk {
            let t0 = an.col_start[t as usize] as usize;
            let cols = &mut an.cols[t0..t0 + nc];
            self.cols.clear();
            self.cols
                .extend(order.iter().map(|&old| cols[old as usize]));
            cols.copy_from_slice(&self.cols);
            for (i, &c) in cols.iter().enumerate() {
                an.local[c as usize] = i as u32;
            }
        }
    }

    /// `diag(H)` and its inverse, the adjacency lists of the edges (split for the sweeps);
    /// returns the one weight of every edge if they share one (then not stored per edge) and
    /// whether symmetric Gauss–Seidel runs (it needs `H = E + D + Eᵀ` entry by entry: a
    /// diagonal and edges only).
    #[inline(always)]
    fn precondition<const K: usize>(&mut self, p: CgPrecond, nc: usize) -> (Option<f64>, bool) {
        self.compact.diagonal(&mut self.diag);
        self.inv_diag.clear();
        self.inv_diag.extend(self.diag.iter().map(|d| 1.0 / d));
        let w_one = self.compact.one_weight();
        let sgs = p == CgPrecond::SymmetricGaussSeidel && self.compact.ia.is_empty();
        self.compact.adjacency(nc, w_one.is_none(), sgs);
        for v in [&mut self.t, &mut self.u] {
            v.clear();
            if sgs {
                v.resize(nc * K, 0.0);
            }
        }
        (w_one, sgs)
    }
}

/// `Σ_i (rhs_i − q_i)²` per lane.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn residual2<const K: usize>(rhs: &[f64], q: &[f64], nc: usize) -> [f64; K] {
    let mut rr = [0.0; K];
    for i in 0..nc {
        for g in 0..K {
            let d = rhs[i * K + g] - q[i * K + g];
            rr[g] += d * d;
        }
    }
    rr
}

/// CG on the `K` lanes of `pb` from the start in `w.x` to [`KktSettings::cg_tol`], restarted
/// from the true residual up to four times; returns the iterations, or which lane of `chunk`
/// did not converge.
// `!(x <= y)` is deliberate (true for NaN); the interleaved vectors are indexed `i·K + g`.
#[inline(always)]
#[allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]
fn solve_lanes<const K: usize>(
    avx2: Option<Avx2>,
    pb: &Problem,
    w: &mut Work,
    s: &KktSettings,
    chunk: &[u32],
) -> Result<usize, KktError> {
    let (nc, rhs) = (pb.nc, pb.rhs);
    let mut bnorm2 = [0.0; K];
    for i in 0..nc {
        for g in 0..K {
            bnorm2[g] += rhs[i * K + g] * rhs[i * K + g];
        }
    }
    let mut tol2 = [0.0; K];
    for g in 0..K {
        tol2[g] = s.cg_tol * s.cg_tol * bnorm2[g];
    }
    // The swept system's residual is `(D + E)⁻¹` times `H`'s: CG stops on `H`'s tolerance
    // over `‖D + E‖₂² ≤ ‖D + E‖₁ ‖D + E‖∞`, so that the true residual meets it too.
    let nu = pb.sweeps.as_ref().map_or(1.0, |sw| sw.norm_bound());
    let mut tol_it2 = [0.0; K];
    for g in 0..K {
        tol_it2[g] = tol2[g] / nu;
    }
    let mut q_current = start::<K>(pb, w, s.warm_start, &bnorm2);
    let mut rr = [0.0; K];
    let max_iter = s.cg_max_iter_factor * nc + 100;
    let mut iters = 0usize;
    for _restart in 0..4 {
        // True residual r = rhs − H x.
        if !q_current {
            pb.op.apply::<K>(w.x, w.q);
        }
        q_current = false;
        rr = [0.0; K];
        for i in 0..nc {
            for g in 0..K {
                let j = i * K + g;
                w.r[j] = rhs[j] - w.q[j];
                rr[g] += w.r[j] * w.r[j];
            }
        }
        let mut active = [false; K];
        for g in 0..K {
            active[g] = rr[g] > tol2[g];
        }
        if !active.contains(&true) {
            break;
        }
        if let Some(sw) = &pb.sweeps {
            // Into the swept system: `y = (D + Eᵀ) x`, residual `(D + E)⁻¹ r`.
            sw.lower_solve::<K>(w.r);
            sw.upper_mul::<K>(w.x);
        }
        let mut lanes = Lanes {
            active,
            rz: [0.0; K],
            rr: [0.0; K],
        };
        for i in 0..nc {
            for g in 0..K {
                let j = i * K + g;
                w.z[j] = w.r[j] * pb.pre[i];
                w.p[j] = w.z[j];
                lanes.rr[g] += w.r[j] * w.r[j];
                lanes.rz[g] += w.r[j] * w.z[j];
            }
        }
        iterate::<K>(avx2, pb, w, &mut lanes, &tol_it2, &mut iters, max_iter);
        if let Some(sw) = &pb.sweeps {
            // Back from the swept system: `x = (D + Eᵀ)⁻¹ y`.
            sw.upper_solve::<K>(w.x);
        }
        // Accept on the true residual (the recurrence drifts).
        pb.op.apply::<K>(w.x, w.q);
        let true_rr = residual2::<K>(rhs, w.q, nc);
        rr = true_rr;
        if (0..K).all(|g| true_rr[g] <= 4.0 * tol2[g]) || iters >= max_iter {
            break;
        }
    }
    if let Some(g) = (0..K).find(|&g| !(rr[g] <= 4.0 * tol2[g])) {
        return Err(KktError::NotConverged {
            component: chunk[g] as usize,
            iterations: iters,
            residual: (rr[g] / bnorm2[g]).sqrt(),
        });
    }
    Ok(iters)
}

/// The start of each lane: the warm start (the `ẋ` in `w.x`) where it beats a quarter of
/// `‖rhs‖²`, else the Jacobi guess. Returns whether `w.q = H x` is current.
#[inline(always)]
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn start<const K: usize>(pb: &Problem, w: &mut Work, warm: bool, bnorm2: &[f64; K]) -> bool {
    if !warm {
        for g in 0..K {
            jacobi::<K>(w.x, pb.rhs, pb.inv_diag, g);
        }
        return false;
    }
    pb.op.apply::<K>(w.x, w.q);
    let mut q_current = true;
    let rr = residual2::<K>(pb.rhs, w.q, pb.nc);
    for g in 0..K {
        if !(rr[g] <= 0.25 * bnorm2[g]) {
            jacobi::<K>(w.x, pb.rhs, pb.inv_diag, g);
            q_current = false;
        }
    }
    q_current
}

/// CG iterations on the active lanes until each meets `tol_it2` or `iters` reaches
/// `max_iter`.
#[inline(always)]
fn iterate<const K: usize>(
    avx2: Option<Avx2>,
    pb: &Problem,
    w: &mut Work,
    l: &mut Lanes<K>,
    tol_it2: &[f64; K],
    iters: &mut usize,
    max_iter: usize,
) {
    while *iters < max_iter && l.active.contains(&true) {
        *iters += 1;
        match &pb.sweeps {
            Some(sw) => sw.apply::<K>(w.p, w.t, w.u, w.q),
            None => pb.op.apply::<K>(w.p, w.q),
        }
        let pq = lanes_dot::<K>(avx2, w.p, w.q);
        let mut a = [0.0; K];
        for g in 0..K {
            if l.active[g] && pq[g] > 0.0 {
                a[g] = l.rz[g] / pq[g];
            } else {
                l.active[g] = false;
            }
        }
        let step = CgStep {
            x: w.x,
            r: w.r,
            z: w.z,
            p: w.p,
            q: w.q,
            inv_diag: pb.pre,
        };
        let (rz_new, rr_new) = cg_update::<K>(avx2, step, a);
        let mut beta = [0.0; K];
        for g in 0..K {
            if l.active[g] {
                l.rr[g] = rr_new[g];
                if l.rr[g] <= tol_it2[g] {
                    l.active[g] = false;
                } else {
                    beta[g] = rz_new[g] / l.rz[g];
                    l.rz[g] = rz_new[g];
                }
            }
        }
        cg_direction::<K>(avx2, w.p, w.z, beta);
    }
}

#[cfg(test)]
mod tests {

    use crate::ggplc::kkt::test_support::*;
    use crate::ggplc::kkt::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn cg_path_equals_dense() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut solver = KktSolver::with_settings(
            KktSettings::default()
                .with_dense_max(1)
                .with_large_method(LargeMethod::Cg),
        );
        for case in 0..15 {
            let sizes = [rng.gen_range(2..30), rng.gen_range(2..120), 1];
            let extra = rng.gen_range(0.0..3.0);
            let s = block_system(&mut rng, &sizes, 2, extra);
            let st = assert_equal(&s, &mut solver, &format!("case {case}"));
            assert_eq!(st.cg_components, 2);
            assert!(st.cg_iterations > 0);
        }
    }

    /// CG from the previous solution (a control loop's next tick: `b̂` moved a little) and
    /// from garbage: both equal the dense solve; the near start needs fewer iterations.
    #[test]
    fn cg_warm_start_equals_dense() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut s = swarm3(&mut rng, 100, 4.0, [1.0; 3], [1.0; 3]);
        let mut solver = KktSolver::with_settings(
            KktSettings::default()
                .with_dense_max(1)
                .with_large_method(LargeMethod::Cg),
        );
        let mut x = vec![f64::NAN; s.m.len()];
        let mut l = vec![0.0; s.rows.len()];
        let cold = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        assert!(cold.cg_components > 0, "{cold:?}");
        for r in s.rows.iter_mut() {
            r.b_hat *= 1.0 + 1e-3 * rng.gen_range(-1.0..1.0);
        }
        let reference = dense_ref(&s);
        let warm = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        assert!(rel(&x, reference.xdot.as_slice()) < 1e-9);
        assert!(rel(&l, reference.lambda.as_slice()) < 1e-9);
        assert!(
            warm.cg_iterations < cold.cg_iterations,
            "warm {warm:?} cold {cold:?}"
        );
        x.iter_mut().for_each(|v| *v = 1e6);
        let garbage = solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        assert!(rel(&x, reference.xdot.as_slice()) < 1e-9, "{garbage:?}");
        solver.set_settings(solver.settings().with_warm_start(false));
        x.iter_mut().for_each(|v| *v = 1e6);
        solver.solve(&s.m, &s.f, &s.rows, &mut x, &mut l).unwrap();
        assert!(rel(&x, reference.xdot.as_slice()) < 1e-9);
    }

    #[test]
    fn simd_cg_equals_scalar_cg_bit_for_bit() {
        // A crowded swarm whose x, y, z components go to CG together (three twins in four
        // lanes), and one without twins (one lane); on a CPU without AVX2 both runs are scalar.
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        let s = swarm3(&mut rng, 200, 5.0, [1.0; 3], [1.0; 3]);
        for twin_shifts in [3, 0] {
            let solve = |simd: bool| {
                let mut solver = KktSolver::with_settings(
                    KktSettings::default()
                        .with_large_method(LargeMethod::Cg)
                        .with_twin_shifts(twin_shifts),
                );
                solver.set_settings(solver.settings().with_simd(simd));
                fast(&mut solver, &s)
            };
            let (x1, l1, st1) = solve(true);
            let (x0, l0, st0) = solve(false);
            assert!(st1.cg_components >= 3, "{st1:?}");
            assert_eq!(st1.twin_components > 0, twin_shifts > 0, "{st1:?}");
            assert_eq!(st1.cg_iterations, st0.cg_iterations);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&x1), bits(&x0), "ẋ, twin_shifts {twin_shifts}");
            assert_eq!(bits(&l1), bits(&l0), "λ, twin_shifts {twin_shifts}");
        }
    }

    /// CG preconditioned by symmetric Gauss–Seidel equals the dense solve, as Jacobi does, on
    /// crowded swarms (three twins in four lanes; renumbered; per-pair weights, which leave
    /// one component per axis), in fewer iterations; a component with a general row runs
    /// Jacobi.
    #[test]
    fn sgs_cg_equals_dense_in_fewer_iterations() {
        let mut rng = ChaCha8Rng::seed_from_u64(53);
        let cg = || {
            KktSettings::default()
                .with_dense_max(1)
                .with_large_method(LargeMethod::Cg)
        };
        let crowd = swarm3(&mut rng, 100, 3.2, [1.0; 3], [1.0; 3]);
        let mut weighted = swarm3(&mut rng, 80, 3.0, [1.0; 3], [1.0; 3]);
        for r in weighted.rows.iter_mut().filter(|r| r.len == 2) {
            let k = rng.gen_range(0.5..2.0);
            r.val[0] *= k;
            r.val[1] *= k;
        }
        for (tag, s, reorders) in [
            ("twins", &crowd, [usize::MAX, 1]),
            ("per-pair weights", &weighted, [usize::MAX, usize::MAX]),
        ] {
            let want = dense_ref(s);
            for reorder in reorders {
                let run = |p: CgPrecond| {
                    let (x, l, st) = fast(
                        &mut KktSolver::with_settings(
                            cg().with_reorder_min(reorder).with_cg_precond(p),
                        ),
                        s,
                    );
                    let (ex, el) = (
                        rel(&x, want.xdot.as_slice()),
                        rel(&l, want.lambda.as_slice()),
                    );
                    assert!(ex < 1e-9 && el < 1e-9, "{tag} {p:?}: {ex:e} {el:e} {st:?}");
                    st
                };
                let sgs = run(CgPrecond::SymmetricGaussSeidel);
                let jac = run(CgPrecond::Jacobi);
                assert!(sgs.cg_components > 0, "{tag}: {sgs:?}");
                assert_eq!(sgs.sgs_components, sgs.cg_components, "{tag}: {sgs:?}");
                assert_eq!(jac.sgs_components, 0, "{tag}: {jac:?}");
                assert_eq!(sgs.reordered_components > 0, reorder == 1, "{tag}: {sgs:?}");
                assert!(
                    sgs.cg_iterations < jac.cg_iterations,
                    "{tag}: sgs {sgs:?} jacobi {jac:?}"
                );
            }
        }
        // One row over three columns in the crowd: its component keeps Jacobi.
        let mut general = crowd.clone();
        let e = [(0, 0.7), (4 * 50, -1.3), (4 * 99, 0.4)];
        general.rows.push(Row::new(&e, 3.0, 1e-4).unwrap());
        let st = assert_equal(&general, &mut KktSolver::with_settings(cg()), "general row");
        assert!(
            st.cg_components > 0 && st.sgs_components < st.cg_components,
            "{st:?}"
        );
    }

    /// The breadth-first renumbering of large CG components changes only the rounding: with
    /// and without it the solve equals the dense one; and a reused structure (whose columns
    /// were renumbered by the last call) gives the bits of a fresh analysis.
    #[test]
    fn breadth_first_renumbering_keeps_the_solution() {
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        let cg = || {
            KktSettings::default()
                .with_dense_max(1)
                .with_large_method(LargeMethod::Cg)
                .with_warm_start(false)
                .with_reuse_max_rows(usize::MAX)
        };
        for case in 0..6 {
            let sizes = [rng.gen_range(2..30), rng.gen_range(2..120), 1];
            let extra = rng.gen_range(0.0..3.0);
            let s = block_system(&mut rng, &sizes, 2, extra);
            let st = assert_equal(
                &s,
                &mut KktSolver::with_settings(cg().with_reorder_min(0)),
                &format!("case {case}"),
            );
            assert_eq!(st.reordered_components, st.cg_components, "{st:?}");
            assert!(st.cg_components >= 2, "{st:?}");
            let st = assert_equal(
                &s,
                &mut KktSolver::with_settings(cg()),
                &format!("case {case}, default"),
            );
            assert_eq!(st.reordered_components, 0, "{st:?}");
        }
        // A crowded swarm: x, y, z twins renumbered together; the reused structure (columns
        // renumbered by the last call) gives the bits of a fresh analysis.
        let s = swarm3(&mut rng, 150, 4.0, [1.0; 3], [1.0; 3]);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut on = KktSolver::with_settings(cg().with_reorder_min(0));
        let (x0, l0, st0) = fast(&mut on, &s);
        assert!(st0.reordered_components >= 3, "{st0:?}");
        let (x1, l1, st1) = fast(&mut on, &s);
        assert!(st1.reused_structure, "{st1:?}");
        assert_eq!(bits(&x1), bits(&x0), "ẋ after reuse");
        assert_eq!(bits(&l1), bits(&l0), "λ after reuse");
        let (x2, _, _) = fast(
            &mut KktSolver::with_settings(cg().with_reorder_min(usize::MAX)),
            &s,
        );
        assert!(rel(&x2, &x0) < 1e-10, "{:e}", rel(&x2, &x0));
        assert_ne!(
            bits(&x2),
            bits(&x0),
            "renumbering ran (the rounding differs)"
        );
    }

    /// A CG group holding most rows is built in one pass over the rows in storage order; with
    /// many other rows it is built per twin from `rows_sorted`. Same bits.
    #[test]
    fn one_pass_build_equals_per_twin_build() {
        let mut rng = ChaCha8Rng::seed_from_u64(47);
        let s = swarm3(&mut rng, 300, 7.0, [1.0; 3], [1.0; 3]);
        // Padding: drones far away, each with many duplicate one-entry rows of its own.
        let mut padded = s.clone();
        let n0 = s.m.len();
        for d in 0..100 {
            padded.m.extend_from_slice(&[1.0; 4]);
            padded.f.extend_from_slice(&[0.5; 4]);
            for _ in 0..s.rows.len() / 50 + 1 {
                let c = (n0 + 4 * d) as u32;
                padded
                    .rows
                    .push(Row::single(c, 1.0, rng.gen_range(-1.0..1.0), 1e-4));
            }
        }
        assert!(2 * s.rows.len() < padded.rows.len());
        let solve = |sys: &System| {
            let mut solver =
                KktSolver::with_settings(KktSettings::default().with_large_method(LargeMethod::Cg));
            fast(&mut solver, sys)
        };
        let (x0, l0, st0) = solve(&s);
        let (x1, l1, st1) = solve(&padded);
        assert!(st0.cg_components >= 3, "{st0:?}");
        assert_eq!(st0.cg_iterations, st1.cg_iterations);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&x0), bits(&x1[..n0]), "ẋ");
        assert_eq!(bits(&l0), bits(&l1[..s.rows.len()]), "λ");
    }
}
