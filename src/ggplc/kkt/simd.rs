//! The vector kernels of CG on `K` interleaved systems, and the AVX2 token ([`Avx2`]) that
//! lets the four-lane ones run as 256-bit vectors where the CPU has AVX2.

/// Proof that this CPU has AVX2: only [`Avx2::detect`] makes one, so code holding one may run
/// AVX2 instructions.
#[derive(Clone, Copy, Debug)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(super) struct Avx2(());

impl Avx2 {
    /// `Some` on an x86-64 CPU with AVX2 (run-time detection, cached by std).
    #[inline]
    pub(super) fn detect() -> Option<Avx2> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Some(Avx2(()));
        }
        None
    }
}

// The vector kernels of CG on `K` interleaved systems (`v[i·K + g]`, lane `g` of node `i`).
// Each is written once for any `K`; for `K = 4` on a CPU with AVX2 the same operations in the
// same order run on whole nodes (one 4-wide multiply or add per node and operation, no FMA), so
// the results are bit for bit those of the loops (LLVM does not vectorize the lane reductions
// itself). `kernels_agree_bit_for_bit` tests this.

/// `Σ_i p_i q_i` per lane.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
pub(super) fn lanes_dot<const K: usize>(avx2: Option<Avx2>, p: &[f64], q: &[f64]) -> [f64; K] {
    if K == 4 && avx2.is_some() {
        #[cfg(target_arch = "x86_64")]
        {
            let mut out = [0.0; K];
            // SAFETY: an `Avx2` exists only on a CPU with AVX2.
            out.copy_from_slice(&unsafe { avx2::dot(p, q) });
            return out;
        }
    }
    lanes_dot_any::<K>(p, q)
}

#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn lanes_dot_any<const K: usize>(p: &[f64], q: &[f64]) -> [f64; K] {
    let mut pq = [0.0; K];
    for (pc, qc) in p.as_chunks::<K>().0.iter().zip(q.as_chunks::<K>().0) {
        for g in 0..K {
            pq[g] += pc[g] * qc[g];
        }
    }
    pq
}

/// The vectors one CG step reads and writes, `K` interleaved lanes per node (`v[i·K + g]`).
pub(super) struct CgStep<'a> {
    pub(super) x: &'a mut [f64],
    pub(super) r: &'a mut [f64],
    pub(super) z: &'a mut [f64],
    pub(super) p: &'a [f64],
    pub(super) q: &'a [f64],
    pub(super) inv_diag: &'a [f64],
}

/// Node `i` of a [`CgStep`]: `(x_i, r_i, z_i, p_i, q_i, D⁻¹_ii)`.
type CgNode<'s, const K: usize> = (
    &'s mut [f64; K],
    &'s mut [f64; K],
    &'s mut [f64; K],
    &'s [f64; K],
    &'s [f64; K],
    f64,
);

impl CgStep<'_> {
    #[inline(always)]
    fn nodes<const K: usize>(&mut self) -> impl Iterator<Item = CgNode<'_, K>> {
        self.x
            .as_chunks_mut::<K>()
            .0
            .iter_mut()
            .zip(self.r.as_chunks_mut::<K>().0.iter_mut())
            .zip(self.z.as_chunks_mut::<K>().0.iter_mut())
            .zip(
                self.p
                    .as_chunks::<K>()
                    .0
                    .iter()
                    .zip(self.q.as_chunks::<K>().0),
            )
            .zip(self.inv_diag)
            .map(|((((x, r), z), (p, q)), &d)| (x, r, z, p, q, d))
    }
}

/// The CG step: `x += a p`, `r −= a q`, `z = D⁻¹ r` per node; returns `(rᵀz, rᵀr)` per lane.
#[inline(always)]
pub(super) fn cg_update<const K: usize>(
    avx2: Option<Avx2>,
    step: CgStep,
    a: [f64; K],
) -> ([f64; K], [f64; K]) {
    if K == 4 && avx2.is_some() {
        #[cfg(target_arch = "x86_64")]
        {
            let (mut rz, mut rr) = ([0.0; K], [0.0; K]);
            // SAFETY: an `Avx2` exists only on a CPU with AVX2.
            let (rz4, rr4) = unsafe { avx2::update(step, [a[0], a[1], a[2], a[3]]) };
            rz.copy_from_slice(&rz4);
            rr.copy_from_slice(&rr4);
            return (rz, rr);
        }
    }
    cg_update_any::<K>(step, a)
}

#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn cg_update_any<const K: usize>(mut step: CgStep, a: [f64; K]) -> ([f64; K], [f64; K]) {
    let mut rz = [0.0; K];
    let mut rr = [0.0; K];
    for (xc, rc, zc, pc, qc, id) in step.nodes::<K>() {
        for g in 0..K {
            xc[g] += a[g] * pc[g];
            rc[g] -= a[g] * qc[g];
            zc[g] = rc[g] * id;
            rz[g] += rc[g] * zc[g];
            rr[g] += rc[g] * rc[g];
        }
    }
    (rz, rr)
}

/// The new search direction `p = z + β p`.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
pub(super) fn cg_direction<const K: usize>(
    avx2: Option<Avx2>,
    p: &mut [f64],
    z: &[f64],
    beta: [f64; K],
) {
    if K == 4 && avx2.is_some() {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: an `Avx2` exists only on a CPU with AVX2.
            unsafe { avx2::direction(p, z, [beta[0], beta[1], beta[2], beta[3]]) };
            return;
        }
    }
    cg_direction_any::<K>(p, z, beta);
}

#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn cg_direction_any<const K: usize>(p: &mut [f64], z: &[f64], beta: [f64; K]) {
    for (pc, zc) in p
        .as_chunks_mut::<K>()
        .0
        .iter_mut()
        .zip(z.as_chunks::<K>().0)
    {
        for g in 0..K {
            pc[g] = zc[g] + beta[g] * pc[g];
        }
    }
}

/// The `K = 4` kernels on whole nodes: a node is one 256-bit vector.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::CgStep;
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_set1_pd, _mm256_setzero_pd,
        _mm256_storeu_pd, _mm256_sub_pd,
    };

    #[inline]
    #[target_feature(enable = "avx2")]
    fn load(v: &[f64; 4]) -> __m256d {
        // SAFETY: `v` is four readable f64 (an unaligned load).
        unsafe { _mm256_loadu_pd(v.as_ptr()) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn store(v: &mut [f64; 4], x: __m256d) {
        // SAFETY: `v` is four writable f64 (an unaligned store).
        unsafe { _mm256_storeu_pd(v.as_mut_ptr(), x) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn lanes(x: __m256d) -> [f64; 4] {
        let mut out = [0.0; 4];
        store(&mut out, x);
        out
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn dot(p: &[f64], q: &[f64]) -> [f64; 4] {
        let mut acc = _mm256_setzero_pd();
        for (pc, qc) in p.as_chunks::<4>().0.iter().zip(q.as_chunks::<4>().0) {
            acc = _mm256_add_pd(acc, _mm256_mul_pd(load(pc), load(qc)));
        }
        lanes(acc)
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn update(mut step: CgStep, a: [f64; 4]) -> ([f64; 4], [f64; 4]) {
        let a = load(&a);
        let (mut rz, mut rr) = (_mm256_setzero_pd(), _mm256_setzero_pd());
        for (xc, rc, zc, pc, qc, id) in step.nodes::<4>() {
            let xv = _mm256_add_pd(load(xc), _mm256_mul_pd(a, load(pc)));
            let rv = _mm256_sub_pd(load(rc), _mm256_mul_pd(a, load(qc)));
            let zv = _mm256_mul_pd(rv, _mm256_set1_pd(id));
            rz = _mm256_add_pd(rz, _mm256_mul_pd(rv, zv));
            rr = _mm256_add_pd(rr, _mm256_mul_pd(rv, rv));
            store(xc, xv);
            store(rc, rv);
            store(zc, zv);
        }
        (lanes(rz), lanes(rr))
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn direction(p: &mut [f64], z: &[f64], beta: [f64; 4]) {
        let b = load(&beta);
        for (pc, zc) in p
            .as_chunks_mut::<4>()
            .0
            .iter_mut()
            .zip(z.as_chunks::<4>().0)
        {
            store(pc, _mm256_add_pd(load(zc), _mm256_mul_pd(b, load(pc))));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn kernels_agree_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        {
            let Some(avx2) = Avx2::detect() else {
                eprintln!("no AVX2 on this CPU: only the scalar kernels run");
                return;
            };
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            for nodes in [0, 1, 7, 64, 301] {
                // Values over many magnitudes, so that any change of order or fusion shows.
                let mut v = || -> Vec<f64> {
                    (0..4 * nodes)
                        .map(|_| rng.gen_range(-1.0..1.0) * 10f64.powi(rng.gen_range(-8..9)))
                        .collect()
                };
                let (x, r, z, p, q) = (v(), v(), v(), v(), v());
                let inv_diag: Vec<f64> = (0..nodes).map(|_| rng.gen_range(0.1..3.0)).collect();
                let (a, beta) = ([0.3, -1.7e-3, 0.0, 12.5], [0.9, 0.0, 1e-6, 3.1]);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();

                let d1 = lanes_dot::<4>(Some(avx2), &p, &q);
                let d0 = lanes_dot_any::<4>(&p, &q);
                assert_eq!(bits(&d1), bits(&d0), "dot, {nodes} nodes");

                let (mut x1, mut r1, mut z1) = (x.clone(), r.clone(), z.clone());
                let (mut x0, mut r0, mut z0) = (x.clone(), r.clone(), z.clone());
                let step = |x, r, z| CgStep {
                    x,
                    r,
                    z,
                    p: &p,
                    q: &q,
                    inv_diag: &inv_diag,
                };
                let s1 = cg_update::<4>(Some(avx2), step(&mut x1, &mut r1, &mut z1), a);
                let s0 = cg_update_any::<4>(step(&mut x0, &mut r0, &mut z0), a);
                assert_eq!(bits(&s1.0), bits(&s0.0), "rᵀz, {nodes} nodes");
                assert_eq!(bits(&s1.1), bits(&s0.1), "rᵀr, {nodes} nodes");
                for (w1, w0, what) in [(&x1, &x0, "x"), (&r1, &r0, "r"), (&z1, &z0, "z")] {
                    assert_eq!(bits(w1), bits(w0), "{what}, {nodes} nodes");
                }
                if nodes > 0 {
                    assert_ne!(bits(&x1), bits(&x), "the update changed x");
                }

                let (mut p1, mut p0) = (p.clone(), p.clone());
                cg_direction::<4>(Some(avx2), &mut p1, &z, beta);
                cg_direction_any::<4>(&mut p0, &z, beta);
                assert_eq!(bits(&p1), bits(&p0), "direction, {nodes} nodes");
            }
        }
    }
}
