//! The compact copy of a CG component's `H = M + Aᵀ D⁻¹ A` that CG applies matrix-free:
//! masses and one-entry rows as a diagonal, pair rows `v ẋ_i − v ẋ_j` as Laplacian edges kept
//! as adjacency lists, other rows in CSR ([`CompactStore`], built by [`CompactBuild`],
//! applied by [`CompactH`]).

use super::precond::Sweeps;
use super::rows::add_row_rhs;
use super::Row;

/// The buffers of a compact `H` in local numbering (see [`CompactH`] for their meaning).
#[derive(Clone, Debug, Default)]
pub(super) struct CompactStore {
    /// Masses plus the one-entry rows' `v²/α`.
    pub(super) d0: Vec<f64>,
    /// General rows in CSR (`start`, `col`, `val`) with their `1/α` (`ia`).
    pub(super) start: Vec<u32>,
    pub(super) col: Vec<u32>,
    pub(super) val: Vec<f64>,
    pub(super) ia: Vec<f64>,
    /// Pair rows as edges `[i, j]` of weight `w`.
    pub(super) edge: Vec<[u32; 2]>,
    pub(super) w: Vec<f64>,
    /// The edges as adjacency lists (CSR) for [`CompactH::apply`]: node `i`'s neighbours are
    /// `nb[nb_start[i]..nb_start[i + 1]]`, their weights (only when they differ) `nb_w[..]`
    /// likewise.
    pub(super) nb_start: Vec<u32>,
    /// With the lists split ([`CompactStore::adjacency`]): node `i`'s lower neighbours
    /// (`j < i`) are `nb[nb_start[i]..nb_mid[i]]`, its upper ones the rest.
    pub(super) nb_mid: Vec<u32>,
    pub(super) nb: Vec<u32>,
    pub(super) nb_w: Vec<f64>,
    cursor: Vec<u32>,
}

impl CompactStore {
    /// A builder that fills this store from the rows of one component (cleared; `d0` empty).
    pub(super) fn builder<'a>(
        &'a mut self,
        local: &'a [u32],
        rhs: &'a mut [f64],
    ) -> CompactBuild<'a> {
        let mut build = CompactBuild {
            local,
            d0: &mut self.d0,
            start: &mut self.start,
            col: &mut self.col,
            val: &mut self.val,
            ia: &mut self.ia,
            edge: &mut self.edge,
            w: &mut self.w,
            rhs,
        };
        build.clear();
        build
    }

    /// `diag(H)`: `d0` plus each edge's weight at both ends plus the general rows' `a²/α`.
    pub(super) fn diagonal(&self, diag: &mut Vec<f64>) {
        diag.clear();
        diag.extend_from_slice(&self.d0);
        for (&[i, j], &w) in self.edge.iter().zip(&self.w) {
            diag[i as usize] += w;
            diag[j as usize] += w;
        }
        for (k, &ia) in self.ia.iter().enumerate() {
            let (s, e) = (self.start[k] as usize, self.start[k + 1] as usize);
            for q in s..e {
                diag[self.col[q] as usize] += self.val[q] * self.val[q] * ia;
            }
        }
    }

    /// The weight every edge has, bit for bit (the paper's pair rows: ±1, one α), if one does.
    pub(super) fn one_weight(&self) -> Option<f64> {
        self.w
            .first()
            .copied()
            .filter(|w0| self.w.iter().all(|w| w.to_bits() == w0.to_bits()))
    }

    /// `H` as CG applies it, from the lists built by [`CompactStore::adjacency`].
    pub(super) fn op(&self, w_one: Option<f64>) -> CompactH<'_> {
        CompactH {
            d0: &self.d0,
            nb_start: &self.nb_start,
            nb: &self.nb,
            nb_w: &self.nb_w,
            w_one,
            start: &self.start,
            col: &self.col,
            val: &self.val,
            ia: &self.ia,
        }
    }

    /// The symmetric Gauss–Seidel sweeps of `H = E + D + Eᵀ` (`d = diag(H)`, `inv_d` its
    /// inverse), from the lists built split by [`CompactStore::adjacency`].
    pub(super) fn sweeps<'a>(
        &'a self,
        d: &'a [f64],
        inv_d: &'a [f64],
        w_one: Option<f64>,
    ) -> Sweeps<'a> {
        Sweeps {
            d,
            inv_d,
            start: &self.nb_start,
            mid: &self.nb_mid,
            nb: &self.nb,
            nb_w: &self.nb_w,
            w_one,
        }
    }

    /// The edges `edge` (weights `w`, copied only `with_weights`) of a component of `nc`
    /// nodes as adjacency lists: each edge appears in the lists of both its ends, in edge
    /// order (a counting sort, two passes over the edges). With `split`, each list holds its
    /// lower neighbours first (up to `nb_mid[i]`), each part in edge order.
    pub(super) fn adjacency(&mut self, nc: usize, with_weights: bool, split: bool) {
        let start = &mut self.nb_start;
        start.clear();
        start.resize(nc + 1, 0);
        let mid = &mut self.nb_mid;
        mid.clear();
        if split {
            mid.resize(nc, 0);
        }
        for &[i, j] in &self.edge {
            start[i as usize + 1] += 1;
            start[j as usize + 1] += 1;
            if split {
                mid[i.max(j) as usize] += 1;
            }
        }
        for i in 0..nc {
            start[i + 1] += start[i];
        }
        let len = 2 * self.edge.len();
        self.nb.clear();
        self.nb.resize(len, 0);
        self.nb_w.clear();
        if with_weights {
            self.nb_w.resize(len, 0.0);
        }
        // Per node: where its next neighbour goes; when split, `cursor[i]` for the lower
        // ones (from `start`) and `cursor[nc + i]` for the upper ones (from `mid`).
        if split {
            for i in 0..nc {
                mid[i] += start[i];
            }
        }
        let cursor = &mut self.cursor;
        cursor.clear();
        cursor.extend_from_slice(&start[..nc]);
        cursor.extend_from_slice(mid);
        for (e, &[i, j]) in self.edge.iter().enumerate() {
            let (i, j) = (i as usize, j as usize);
            // Slots of `j` in `i`'s list and of `i` in `j`'s.
            let (ci, cj) = match (split, i < j) {
                (false, _) => (i, j),
                (true, true) => (nc + i, j),
                (true, false) => (i, nc + j),
            };
            let (si, sj) = (cursor[ci] as usize, cursor[cj] as usize);
            cursor[ci] += 1;
            cursor[cj] += 1;
            self.nb[si] = j as u32;
            self.nb[sj] = i as u32;
            if with_weights {
                self.nb_w[si] = self.w[e];
                self.nb_w[sj] = self.w[e];
            }
        }
    }
}

/// The compact `H` of a CG component ([`CompactH`]) and its twins' right-hand sides, built
/// one row at a time (local numbering through `local`).
pub(super) struct CompactBuild<'a> {
    local: &'a [u32],
    pub(super) d0: &'a mut Vec<f64>,
    start: &'a mut Vec<u32>,
    col: &'a mut Vec<u32>,
    val: &'a mut Vec<f64>,
    ia: &'a mut Vec<f64>,
    edge: &'a mut Vec<[u32; 2]>,
    w: &'a mut Vec<f64>,
    /// `K` interleaved right-hand sides `f + Aᵀ D⁻¹ b̂`, already holding `f`.
    pub(super) rhs: &'a mut [f64],
}

impl CompactBuild<'_> {
    fn clear(&mut self) {
        self.d0.clear();
        self.start.clear();
        self.col.clear();
        self.val.clear();
        self.ia.clear();
        self.edge.clear();
        self.w.clear();
        self.start.push(0);
    }

    /// Row `r` of lane `g`: its share of that lane's right-hand side ([`add_row_rhs`]);
    /// lane 0's rows also make `H`.
    #[inline(always)]
    pub(super) fn row<const K: usize, const C: usize>(&mut self, r: &Row<C>, g: usize) {
        add_row_rhs(self.local, r, self.rhs, K, g);
        if g != 0 {
            return;
        }
        let ia = 1.0 / r.alpha;
        match r.len {
            1 => {
                let l = self.local[r.col[0] as usize] as usize;
                self.d0[l] += r.val[0] * r.val[0] * ia;
            }
            2 if r.val[1] == -r.val[0] => {
                let li = self.local[r.col[0] as usize];
                let lj = self.local[r.col[1] as usize];
                self.edge.push([li, lj]);
                self.w.push(r.val[0] * r.val[0] * ia);
            }
            _ => {
                for e in 0..r.len as usize {
                    self.col.push(self.local[r.col[e] as usize]);
                    self.val.push(r.val[e]);
                }
                self.ia.push(ia);
                self.start.push(self.col.len() as u32);
            }
        }
    }
}

/// `H = M + Aᵀ D⁻¹ A` of one component in local numbering, as CG applies it:
/// `H = diag(d0) + Σ_edges w (e_i − e_j)(e_i − e_j)ᵀ + Σ_general a aᵀ/α`.
pub(super) struct CompactH<'a> {
    /// Masses plus the one-entry rows' `v²/α`.
    d0: &'a [f64],
    /// Rows `v ẋ_i − v ẋ_j` as edges of weight `w = v²/α`, stored as adjacency lists: node
    /// `i`'s neighbours are `nb[nb_start[i]..nb_start[i + 1]]` (weights `nb_w`, same layout,
    /// empty when `w_one`).
    nb_start: &'a [u32],
    nb: &'a [u32],
    nb_w: &'a [f64],
    /// `Some(w)` when every edge has the weight `w` (bit for bit).
    w_one: Option<f64>,
    /// General row `k` has entries `start[k]..start[k + 1]` of `col`/`val`.
    start: &'a [u32],
    col: &'a [u32],
    val: &'a [f64],
    /// `1/α_k` of the general rows.
    ia: &'a [f64],
}

impl CompactH<'_> {
    /// `y = H x` for `K` interleaved vectors (`x[i·K + g]`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    pub(super) fn apply<const K: usize>(&self, x: &[f64], y: &mut [f64]) {
        // Each node gathers its neighbours (`y_i = d0_i x_i + Σ_j w_ij (x_i − x_j)`): loads
        // only, one store per node, where scattering each edge to both ends chained every
        // update of `y_i` through a store (micro-benchmark on the N = 10 000 snapshot's
        // graph, four lanes: 0.60 → 0.39 ms per product). Two partial sums halve the chain of
        // additions. Whole nodes (`K` values each) are read as chunks.
        let (xn, _) = x.as_chunks::<K>();
        let (yn, _) = y.as_chunks_mut::<K>();
        for (i, ((yi, xi), &d)) in yn.iter_mut().zip(xn).zip(self.d0).enumerate() {
            let (s, e) = (self.nb_start[i] as usize, self.nb_start[i + 1] as usize);
            let (mut a, mut b) = ([0.0; K], [0.0; K]);
            match self.w_one {
                Some(w) => {
                    let mut pairs = self.nb[s..e].chunks_exact(2);
                    for jj in &mut pairs {
                        let (u, v) = (&xn[jj[0] as usize], &xn[jj[1] as usize]);
                        for g in 0..K {
                            a[g] += xi[g] - u[g];
                            b[g] += xi[g] - v[g];
                        }
                    }
                    if let [j] = *pairs.remainder() {
                        let u = &xn[j as usize];
                        for g in 0..K {
                            a[g] += xi[g] - u[g];
                        }
                    }
                    for g in 0..K {
                        yi[g] = d * xi[g] + w * (a[g] + b[g]);
                    }
                }
                None => {
                    let (nb, nw) = (&self.nb[s..e], &self.nb_w[s..e]);
                    let mut pairs = nb.chunks_exact(2).zip(nw.chunks_exact(2));
                    for (jj, ww) in &mut pairs {
                        let (u, v) = (&xn[jj[0] as usize], &xn[jj[1] as usize]);
                        for g in 0..K {
                            a[g] += ww[0] * (xi[g] - u[g]);
                            b[g] += ww[1] * (xi[g] - v[g]);
                        }
                    }
                    if nb.len() % 2 == 1 {
                        let (j, w) = (nb[nb.len() - 1], nw[nb.len() - 1]);
                        let u = &xn[j as usize];
                        for g in 0..K {
                            a[g] += w * (xi[g] - u[g]);
                        }
                    }
                    for g in 0..K {
                        yi[g] = d * xi[g] + (a[g] + b[g]);
                    }
                }
            }
        }
        for (k, &ia) in self.ia.iter().enumerate() {
            let (s, e) = (self.start[k] as usize, self.start[k + 1] as usize);
            let (cols, vals) = (&self.col[s..e], &self.val[s..e]);
            let mut t = [0.0; K];
            for (&c, &v) in cols.iter().zip(vals) {
                let xc = &x[c as usize * K..c as usize * K + K];
                for g in 0..K {
                    t[g] += v * xc[g];
                }
            }
            for g in 0..K {
                t[g] *= ia;
            }
            for (&c, &v) in cols.iter().zip(vals) {
                let yc = &mut y[c as usize * K..c as usize * K + K];
                for g in 0..K {
                    yc[g] += v * t[g];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ggplc::kkt::test_support::*;
    use nalgebra::DVector;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `H x` from the adjacency lists (uniform weight and per-edge weights, odd and even
    /// degrees, general rows) equals the dense `(M + Aᵀ D⁻¹ A) x` of the same rows.
    #[test]
    fn compact_h_product_equals_dense_product() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        for (nodes, uniform) in [(1, true), (9, true), (40, false), (120, true), (120, false)] {
            let alpha = 1e-3;
            let (m, mut rows) = graph_system(&mut rng, nodes, uniform, 0.15);
            if nodes >= 3 {
                let e = [(0, 0.7), (nodes / 2, -1.3), (nodes - 1, 0.4)];
                rows.push(Row::new(&e, 0.0, 2.0 * alpha).unwrap());
            }
            let mut h = compact_of(nodes, &m, &rows);
            let w_one = h.w.first().copied().filter(|_| uniform);
            h.adjacency(nodes, w_one.is_none(), false);
            let op = h.op(w_one);
            let x: Vec<f64> = (0..nodes).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut y = vec![f64::NAN; nodes];
            op.apply::<1>(&x, &mut y);
            let h = dense_h(nodes, &m, &rows);
            let want = &h * DVector::from_vec(x.clone());
            let e = rel(&y, want.as_slice());
            assert!(e < 1e-13, "{nodes} nodes, uniform {uniform}: rel err {e:e}");
        }
    }
}
