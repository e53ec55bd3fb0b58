//! Preconditioners of CG: Jacobi (`diag(H)⁻¹`, [`jacobi`]) and symmetric Gauss–Seidel applied
//! by Eisenstat's trick ([`Sweeps`]).

/// The symmetric Gauss–Seidel sweeps of a compact `H` made of a diagonal and Laplacian edges
/// only: `H = E + D + Eᵀ` with `D = diag(H)` and `E_ij = −Σ w` over the edges `ij`, `j < i`
/// (the lists split by [`CompactStore::adjacency`](super::compact::CompactStore::adjacency)). Eisenstat's trick (Eisenstat 1981):
/// with `U = D + Eᵀ` and `H = (D + E) + U − D`,
/// `(D + E)⁻¹ H U⁻¹ v = t + (D + E)⁻¹ (v − D t)` for `t = U⁻¹ v`, so the swept operator costs
/// one backward and one forward sweep over half the edges each: one `H p`'s loads.
pub(super) struct Sweeps<'a> {
    pub(super) d: &'a [f64],
    pub(super) inv_d: &'a [f64],
    /// Node `i`'s lower neighbours are `nb[start[i]..mid[i]]`, its upper ones
    /// `nb[mid[i]..start[i + 1]]` (weights `nb_w`, empty when `w_one`).
    pub(super) start: &'a [u32],
    pub(super) mid: &'a [u32],
    pub(super) nb: &'a [u32],
    pub(super) nb_w: &'a [f64],
    pub(super) w_one: Option<f64>,
}

impl Sweeps<'_> {
    /// `Σ_j w_ij v_j` over the neighbours `nb[s..e]`, per lane (two partial sums).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn gather<const K: usize>(&self, s: usize, e: usize, v: &[[f64; K]]) -> [f64; K] {
        let (mut a, mut b) = ([0.0; K], [0.0; K]);
        let mut out = [0.0; K];
        match self.w_one {
            Some(w) => {
                let mut pairs = self.nb[s..e].chunks_exact(2);
                for jj in &mut pairs {
                    let (x, y) = (&v[jj[0] as usize], &v[jj[1] as usize]);
                    for g in 0..K {
                        a[g] += x[g];
                        b[g] += y[g];
                    }
                }
                if let [j] = *pairs.remainder() {
                    let x = &v[j as usize];
                    for g in 0..K {
                        a[g] += x[g];
                    }
                }
                for g in 0..K {
                    out[g] = w * (a[g] + b[g]);
                }
            }
            None => {
                let (nb, nw) = (&self.nb[s..e], &self.nb_w[s..e]);
                let mut pairs = nb.chunks_exact(2).zip(nw.chunks_exact(2));
                for (jj, ww) in &mut pairs {
                    let (x, y) = (&v[jj[0] as usize], &v[jj[1] as usize]);
                    for g in 0..K {
                        a[g] += ww[0] * x[g];
                        b[g] += ww[1] * y[g];
                    }
                }
                if nb.len() % 2 == 1 {
                    let (j, w) = (nb[nb.len() - 1], nw[nb.len() - 1]);
                    let x = &v[j as usize];
                    for g in 0..K {
                        a[g] += w * x[g];
                    }
                }
                for g in 0..K {
                    out[g] = a[g] + b[g];
                }
            }
        }
        out
    }

    /// `(v + sum) / D_i` per lane, as one value (stored whole: a node written lane by lane and
    /// read back as a vector by the next node's gather stalls the store forwarding).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn solved<const K: usize>(&self, v: [f64; K], sum: [f64; K], i: usize) -> [f64; K] {
        let mut out = [0.0; K];
        for g in 0..K {
            out[g] = (v[g] + sum[g]) * self.inv_d[i];
        }
        out
    }

    /// Node `i`'s lower (`upper == false`) or upper neighbour range.
    #[inline(always)]
    fn range(&self, i: usize, upper: bool) -> (usize, usize) {
        let m = self.mid[i] as usize;
        if upper {
            (m, self.start[i + 1] as usize)
        } else {
            (self.start[i] as usize, m)
        }
    }

    /// `v ← (D + E)⁻¹ v` (forward: `s_i = (v_i + Σ_{j<i} w_ij s_j) / D_i`), in place.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    pub(super) fn lower_solve<const K: usize>(&self, v: &mut [f64]) {
        let (vn, _) = v.as_chunks_mut::<K>();
        for i in 0..vn.len() {
            let (s, e) = self.range(i, false);
            vn[i] = self.solved::<K>(vn[i], self.gather::<K>(s, e, vn), i);
        }
    }

    /// `v ← (D + Eᵀ)⁻¹ v` (backward: `t_i = (v_i + Σ_{j>i} w_ij t_j) / D_i`), in place.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    pub(super) fn upper_solve<const K: usize>(&self, v: &mut [f64]) {
        let (vn, _) = v.as_chunks_mut::<K>();
        for i in (0..vn.len()).rev() {
            let (s, e) = self.range(i, true);
            vn[i] = self.solved::<K>(vn[i], self.gather::<K>(s, e, vn), i);
        }
    }

    /// `x ← (D + Eᵀ) x` (`y_i = D_i x_i − Σ_{j>i} w_ij x_j`), in place (ascending: the upper
    /// neighbours are still unchanged).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    pub(super) fn upper_mul<const K: usize>(&self, x: &mut [f64]) {
        let (xn, _) = x.as_chunks_mut::<K>();
        for i in 0..xn.len() {
            let (s, e) = self.range(i, true);
            let (sum, xi) = (self.gather::<K>(s, e, xn), xn[i]);
            let mut y = [0.0; K];
            for g in 0..K {
                y[g] = self.d[i] * xi[g] - sum[g];
            }
            xn[i] = y;
        }
    }

    /// `q = (D + E)⁻¹ H (D + Eᵀ)⁻¹ p`, with `t` and `u` as scratch: backward `t = U⁻¹ p`
    /// (keeping `u = p − D t = −Σ_{j>i} w_ij t_j`), then forward `s = (D + E)⁻¹ u` in `u`,
    /// `q = t + s`.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    pub(super) fn apply<const K: usize>(
        &self,
        p: &[f64],
        t: &mut [f64],
        u: &mut [f64],
        q: &mut [f64],
    ) {
        let (pn, _) = p.as_chunks::<K>();
        let (tn, _) = t.as_chunks_mut::<K>();
        let (un, _) = u.as_chunks_mut::<K>();
        let (qn, _) = q.as_chunks_mut::<K>();
        for i in (0..pn.len()).rev() {
            let (s, e) = self.range(i, true);
            let sum = self.gather::<K>(s, e, tn);
            tn[i] = self.solved::<K>(pn[i], sum, i);
            un[i] = sum.map(|v| -v);
        }
        for i in 0..pn.len() {
            let (s, e) = self.range(i, false);
            let si = self.solved::<K>(un[i], self.gather::<K>(s, e, un), i);
            un[i] = si;
            let (ti, mut qi) = (tn[i], [0.0; K]);
            for g in 0..K {
                qi[g] = ti[g] + si[g];
            }
            qn[i] = qi;
        }
    }

    /// `‖D + E‖₁ ‖D + E‖∞`, a bound on `‖D + E‖₂²` (entries `D_i` and `−w_ij`, `j < i`).
    pub(super) fn norm_bound(&self) -> f64 {
        let abs_sum = |s: usize, e: usize| match self.w_one {
            Some(w) => w.abs() * (e - s) as f64,
            None => self.nb_w[s..e].iter().map(|w| w.abs()).sum(),
        };
        let (mut row, mut col) = (0.0f64, 0.0f64);
        for i in 0..self.d.len() {
            let (ls, le) = self.range(i, false);
            let (us, ue) = self.range(i, true);
            // Row i of D + E holds its lower neighbours; column i its upper ones.
            row = row.max(self.d[i] + abs_sum(ls, le));
            col = col.max(self.d[i] + abs_sum(us, ue));
        }
        row * col
    }
}

/// The Jacobi guess `x = diag(H)⁻¹ rhs` of lane `g` of `K` interleaved vectors.
#[inline(always)]
pub(super) fn jacobi<const K: usize>(x: &mut [f64], rhs: &[f64], inv_diag: &[f64], g: usize) {
    for (i, &d) in inv_diag.iter().enumerate() {
        x[i * K + g] = rhs[i * K + g] * d;
    }
}

#[cfg(test)]
mod tests {

    use crate::ggplc::kkt::test_support::*;
    use nalgebra::{DMatrix, DVector};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The sweeps of symmetric Gauss–Seidel against dense algebra on `H = E + D + Eᵀ`: the
    /// split lists, both triangular solves, `(D + Eᵀ) x`, Eisenstat's product
    /// `(D + E)⁻¹ H (D + Eᵀ)⁻¹ p` (four interleaved lanes) and the norm bound.
    #[test]
    fn sweeps_equal_dense_triangular_algebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(47);
        for (nodes, uniform) in [(1, true), (2, false), (30, true), (30, false), (120, false)] {
            // Both orientations of the pairs: the lists split by label, not by row.
            let (m, rows) = graph_system(&mut rng, nodes, uniform, 0.2);
            let mut h = compact_of(nodes, &m, &rows);
            assert!(h.ia.is_empty());
            let mut diag = h.d0.clone();
            for (&[i, j], &wt) in h.edge.iter().zip(&h.w) {
                diag[i as usize] += wt;
                diag[j as usize] += wt;
            }
            let inv_d: Vec<f64> = diag.iter().map(|d| 1.0 / d).collect();
            let w_one = h.w.first().copied().filter(|_| uniform);
            h.adjacency(nodes, w_one.is_none(), true);
            for i in 0..nodes {
                let (s0, m0, e0) = (
                    h.nb_start[i] as usize,
                    h.nb_mid[i] as usize,
                    h.nb_start[i + 1] as usize,
                );
                assert!(h.nb[s0..m0].iter().all(|&j| (j as usize) < i));
                assert!(h.nb[m0..e0].iter().all(|&j| (j as usize) > i));
            }
            let sw = h.sweeps(&diag, &inv_d, w_one);
            let h = dense_h(nodes, &m, &rows);
            let lower = DMatrix::from_fn(nodes, nodes, |i, j| if j <= i { h[(i, j)] } else { 0.0 });
            let upper = lower.transpose();
            let dense_d: Vec<f64> = (0..nodes).map(|i| h[(i, i)]).collect();
            assert!(rel(&diag, &dense_d) < 1e-14);
            let lower_inv = lower.clone().try_inverse().unwrap();
            let upper_inv = upper.clone().try_inverse().unwrap();
            let swept = &lower_inv * &h * &upper_inv;
            // Four different vectors in four lanes.
            let lanes: Vec<DVector<f64>> = (0..4)
                .map(|_| DVector::from_fn(nodes, |_, _| rng.gen_range(-1.0..1.0)))
                .collect();
            let interleave = |v: &[DVector<f64>]| -> Vec<f64> {
                (0..nodes * 4).map(|k| v[k % 4][k / 4]).collect()
            };
            let lane =
                |x: &[f64], g: usize| -> Vec<f64> { (0..nodes).map(|i| x[i * 4 + g]).collect() };
            let x0 = interleave(&lanes);
            let check = |got: &[f64], want: &dyn Fn(&DVector<f64>) -> DVector<f64>, what: &str| {
                for (g, v) in lanes.iter().enumerate() {
                    let e = rel(&lane(got, g), want(v).as_slice());
                    assert!(
                        e < 1e-12,
                        "{nodes} nodes, uniform {uniform}, {what}, lane {g}: {e:e}"
                    );
                }
            };
            let mut x = x0.clone();
            sw.lower_solve::<4>(&mut x);
            check(&x, &|v| &lower_inv * v, "lower solve");
            let mut x = x0.clone();
            sw.upper_solve::<4>(&mut x);
            check(&x, &|v| &upper_inv * v, "upper solve");
            let mut x = x0.clone();
            sw.upper_mul::<4>(&mut x);
            check(&x, &|v| &upper * v, "upper product");
            let (mut t, mut u, mut q) = (
                vec![0.0; 4 * nodes],
                vec![0.0; 4 * nodes],
                vec![0.0; 4 * nodes],
            );
            sw.apply::<4>(&x0, &mut t, &mut u, &mut q);
            check(&q, &|v| &swept * v, "swept product");
            let norm2 = lower.singular_values().max().powi(2);
            assert!(
                sw.norm_bound() >= norm2 * (1.0 - 1e-12),
                "{nodes} nodes: bound"
            );
        }
    }
}
