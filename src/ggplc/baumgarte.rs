//! Fourth-order Baumgarte coefficients (eq. 8-10).
//!
//! The stabilized constraint dynamics of order κ = 4 are (eq. 8)
//!
//! ```text
//! g⁗ + β3 g⃛ + β2 g̈ + β1 ġ + β0 (g − c) = 0,
//! ```
//!
//! whose characteristic polynomial is the monic quartic `s⁴ + β3 s³ + β2 s² + β1 s + β0`. The paper
//! prescribes its roots as two pairs `σ, σ̄ = −ζ ω ± ω √(ζ² − 1)` and reads the β off the companion
//! matrix through a Vandermonde similarity (eq. 10). That form is singular whenever two roots
//! coincide (ζ = 1, or two equal pairs), so here the quartic is built as the **product of the two
//! monic quadratic factors** `(s² + 2ζ₁ω₁ s + ω₁²)(s² + 2ζ₂ω₂ s + ω₂²)`, which has the same roots and
//! is defined everywhere.
//!
//! The inverse map, [`Baumgarte::pairs`], factors a Hurwitz quartic back into two (ω, ζ) pairs:
//! companion-matrix eigenvalues (nalgebra's Schur form) give a first factorization into two real
//! quadratics, which Newton's method on the four factor coefficients then polishes so that the
//! product reproduces β to rounding. Complex-conjugate roots give ζ < 1; a pair made of two real
//! roots gives ζ ≥ 1 (real roots are paired with their nearest neighbour, so a double root gives
//! exactly ζ = 1).

use nalgebra::Matrix4;

/// Coefficients (β0, β1, β2, β3) of the order-4 stabilization (eq. 8).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Baumgarte {
    /// β0..β3: `beta[i]` multiplies the i-th derivative of g (β0 multiplies g − c).
    pub beta: [f64; 4],
}

/// Coefficients `(a, b)` of the monic quadratic `s² + a s + b` of one (ω, ζ) pair.
fn quad_of_pair(omega: f64, zeta: f64) -> (f64, f64) {
    (2.0 * zeta * omega, omega * omega)
}

/// Product of `s² + a1 s + b1` and `s² + a2 s + b2` as (β0, β1, β2, β3).
fn product(a1: f64, b1: f64, a2: f64, b2: f64) -> [f64; 4] {
    [b1 * b2, a1 * b2 + a2 * b1, b1 + b2 + a1 * a2, a1 + a2]
}

/// (ω, ζ) of the monic quadratic `s² + a s + b` (b > 0).
fn pair_of_quad(a: f64, b: f64) -> (f64, f64) {
    let omega = b.sqrt();
    (omega, a / (2.0 * omega))
}

impl Baumgarte {
    /// The coefficients as given: (β0, β1, β2, β3).
    pub fn from_beta(beta: [f64; 4]) -> Self {
        Self { beta }
    }

    /// From two (ω, ζ) pairs: the product of the two monic quadratics `s² + 2ζᵢωᵢ s + ωᵢ²`
    /// (eq. 10, in a form that stays regular at ζ = 1 and for equal pairs).
    pub fn from_pairs(omega: [f64; 2], zeta: [f64; 2]) -> Self {
        let (a1, b1) = quad_of_pair(omega[0], zeta[0]);
        let (a2, b2) = quad_of_pair(omega[1], zeta[1]);
        Self {
            beta: product(a1, b1, a2, b2),
        }
    }

    /// The eq. 9 correction of one constraint row: `−β3 g⃛ − β2 g̈ − β1 ġ − β0 (g − c)`, to be added
    /// to `b` to give `b̂`. `g = [g, ġ, g̈, g⃛]`.
    #[inline]
    pub fn stabilized(&self, g: [f64; 4], c: f64) -> f64 {
        let b = &self.beta;
        -b[3] * g[3] - b[2] * g[2] - b[1] * g[1] - b[0] * (g[0] - c)
    }

    /// Companion matrix of eq. 10 (state `[g, ġ, g̈, g⃛]`, last row `−β0 … −β3`).
    pub fn companion(&self) -> Matrix4<f64> {
        let b = &self.beta;
        Matrix4::new(
            0.0, 1.0, 0.0, 0.0, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0, //
            -b[0], -b[1], -b[2], -b[3],
        )
    }

    /// Routh–Hurwitz test of the quartic: every root strictly in the left half plane.
    pub fn is_hurwitz(&self) -> bool {
        let [b0, b1, b2, b3] = self.beta;
        self.beta.iter().all(|v| v.is_finite() && *v > 0.0)
            && b3 * b2 > b1
            && b3 * b2 * b1 > b1 * b1 + b3 * b3 * b0
    }

    /// Factors a Hurwitz quartic into two (ω, ζ) pairs, sorted by ω ascending, such that
    /// [`Baumgarte::from_pairs`] reproduces `beta` to rounding. `None` if the quartic is not
    /// Hurwitz (a root with non-negative real part) or the coefficients are not finite.
    ///
    /// With four real roots the split into two quadratics is not unique (three ways); this one
    /// pairs neighbouring roots (ζ closest to 1, a double root stays ζ = 1); see
    /// [`Baumgarte::pairings`] for all of them.
    pub fn pairs(&self) -> Option<([f64; 2], [f64; 2])> {
        self.pairings().into_iter().next()
    }

    /// Every factorization of the quartic into two real monic quadratics, as (ω, ζ) pairs sorted
    /// by ω: one when there are complex roots, three with four real roots (neighbours first,
    /// then `(r1 r3)(r2 r4)`, then outer/inner `(r1 r4)(r2 r3)`, roots sorted). Empty when the
    /// quartic is not Hurwitz.
    pub fn pairings(&self) -> Vec<([f64; 2], [f64; 2])> {
        let mut out = Vec::new();
        if !self.is_hurwitz() {
            return out;
        }
        let roots = self.companion().complex_eigenvalues();
        let tiny = 1e-9 * self.root_scale();
        let mut reals: Vec<f64> = Vec::with_capacity(4);
        let mut quads: Vec<(f64, f64)> = Vec::with_capacity(2);
        for r in roots.iter() {
            if !(r.re.is_finite() && r.im.is_finite()) {
                return out;
            }
            if r.im.abs() <= tiny {
                reals.push(r.re);
            } else if r.im > 0.0 {
                quads.push((-2.0 * r.re, r.re * r.re + r.im * r.im));
            }
        }
        reals.sort_by(f64::total_cmp);
        let q = |x: f64, y: f64| (-(x + y), x * y);
        let splits: Vec<[(f64, f64); 2]> = match (reals.len(), quads.len()) {
            (0, 2) => vec![[quads[0], quads[1]]],
            (2, 1) => vec![[quads[0], q(reals[0], reals[1])]],
            (4, 0) => {
                let r = &reals;
                vec![
                    [q(r[0], r[1]), q(r[2], r[3])],
                    [q(r[0], r[2]), q(r[1], r[3])],
                    [q(r[0], r[3]), q(r[1], r[2])],
                ]
            }
            _ => return out,
        };
        for [(mut a1, mut b1), (mut a2, mut b2)] in splits {
            polish(&self.beta, &mut a1, &mut b1, &mut a2, &mut b2);
            if !(b1 > 0.0 && b2 > 0.0 && a1 > 0.0 && a2 > 0.0) {
                continue;
            }
            let (w1, z1) = pair_of_quad(a1, b1);
            let (w2, z2) = pair_of_quad(a2, b2);
            out.push(if w1 <= w2 {
                ([w1, w2], [z1, z2])
            } else {
                ([w2, w1], [z2, z1])
            });
        }
        out
    }

    /// Fujiwara's bound on the root moduli of the quartic (a length scale for tolerances/steps).
    pub fn root_scale(&self) -> f64 {
        let [b0, b1, b2, b3] = self.beta.map(f64::abs);
        2.0 * b3.max(b2.sqrt()).max(b1.cbrt()).max((b0 / 2.0).powf(0.25))
    }
}

/// Newton's method on `product(a1, b1, a2, b2) = beta` (4 equations, 4 unknowns), keeping a step
/// only when it lowers the residual (the Jacobian is singular when the two factors share a root;
/// then the eigenvalue estimate is kept as it is).
fn polish(beta: &[f64; 4], a1: &mut f64, b1: &mut f64, a2: &mut f64, b2: &mut f64) {
    let resid = |a1: f64, b1: f64, a2: f64, b2: f64| {
        let p = product(a1, b1, a2, b2);
        let mut r = [0.0; 4];
        for i in 0..4 {
            r[i] = p[i] - beta[i];
        }
        r
    };
    let norm = |r: &[f64; 4]| {
        r.iter()
            .zip(beta.iter())
            .map(|(ri, bi)| (ri / bi.abs().max(1e-300)).powi(2))
            .sum::<f64>()
    };
    let mut r = resid(*a1, *b1, *a2, *b2);
    let mut n = norm(&r);
    for _ in 0..20 {
        if n == 0.0 {
            break;
        }
        // Rows: d(β0, β1, β2, β3) / d(a1, b1, a2, b2).
        let j = Matrix4::new(
            0.0, *b2, 0.0, *b1, //
            *b2, *a2, *b1, *a1, //
            *a2, 1.0, *a1, 1.0, //
            1.0, 0.0, 1.0, 0.0,
        );
        let rhs = nalgebra::Vector4::new(r[0], r[1], r[2], r[3]);
        let Some(d) = j.lu().solve(&rhs) else { break };
        let (na1, nb1, na2, nb2) = (*a1 - d[0], *b1 - d[1], *a2 - d[2], *b2 - d[3]);
        let nr = resid(na1, nb1, na2, nb2);
        let nn = norm(&nr);
        if nn.is_nan() || nn >= n {
            break;
        }
        (*a1, *b1, *a2, *b2) = (na1, nb1, na2, nb2);
        r = nr;
        n = nn;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The four coefficient sets of the paper (§IV): (name, β0..β3).
    pub(crate) const PAPER: [(&str, [f64; 4]); 4] = [
        ("tracking spiral", [97.409, 125.02, 59.851, 12.667]),
        ("collision spiral", [1558.5, 982.3, 233.73, 24.882]),
        ("tracking swap", [492.9803, 999.0483, 399.5673, 44.9958]),
        ("collision swap", [97.409, 117.49, 55.057, 11.904]),
    ];

    fn rel(a: &[f64; 4], b: &[f64; 4]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| ((x - y) / y.abs()).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn paper_sets_factor_into_pairs_that_reproduce_them() {
        for (name, beta) in PAPER {
            let b = Baumgarte::from_beta(beta);
            assert!(b.is_hurwitz(), "{name}");
            let (w, z) = b.pairs().unwrap_or_else(|| panic!("{name}: no pairs"));
            let back = Baumgarte::from_pairs(w, z);
            println!(
                "{name}: omega = {w:?}, zeta = {z:?}, back = {:?}",
                back.beta
            );
            assert!(rel(&back.beta, &beta) < 1e-12, "{name}: {:?}", back.beta);
            assert!(w[0] > 0.0 && w[0] <= w[1] && z[0] > 0.0 && z[1] > 0.0);
        }
    }

    #[test]
    fn paper_pairs_are_near_round_numbers() {
        // Every factorization of every paper set reproduces it, and one of them lies within
        // rounding of round pairs: the 5-digit β of the paper are roundings of ω = π, 2π or
        // 4.712 ≈ 1.5π with ζ near 1. The near-quadruple roots make the factors sensitive to the
        // rounding of β (a 1e-5 relative change moves a double root by ~3e-3), hence the 2 %.
        let pi = std::f64::consts::PI;
        let expected: [([f64; 2], [f64; 2]); 4] = [
            ([pi, pi], [1.0, 1.016]),
            ([2.0 * pi, 2.0 * pi], [0.99, 0.99]),
            ([4.712, 4.712], [1.083, 3.691]),
            ([pi, pi], [0.8944, 1.0]),
        ];
        for ((name, beta), (w, z)) in PAPER.iter().zip(expected) {
            let all = Baumgarte::from_beta(*beta).pairings();
            println!("{name}: {all:?}");
            for (fw, fz) in &all {
                let back = Baumgarte::from_pairs(*fw, *fz);
                assert!(rel(&back.beta, beta) < 1e-12, "{name}: {back:?}");
            }
            let near = |(fw, fz): &([f64; 2], [f64; 2])| {
                let mut pf = [(fw[0], fz[0]), (fw[1], fz[1])];
                let mut pe = [(w[0], z[0]), (w[1], z[1])];
                pf.sort_by(|a, b| a.1.total_cmp(&b.1));
                pe.sort_by(|a, b| a.1.total_cmp(&b.1));
                pf.iter()
                    .zip(&pe)
                    .all(|(f, e)| (f.0 - e.0).abs() < 0.02 * e.0 && (f.1 - e.1).abs() < 0.02)
            };
            assert!(all.iter().any(near), "{name}: {all:?} vs {w:?} {z:?}");
        }
    }

    #[test]
    fn product_form_round_trips() {
        let cases = [
            ([2.0, 5.0], [0.5, 0.8]),
            ([3.0, 3.0], [1.0, 1.0]), // quadruple root: Vandermonde form singular
            ([1.5, 4.0], [1.0, 0.3]),
            ([2.0, 7.0], [1.7, 0.6]), // one overdamped pair
            ([0.7, 9.0], [2.5, 1.3]), // two overdamped pairs: four real roots
            ([4.0, 4.0], [0.4, 0.4]), // equal complex pairs
            ([1.0, 30.0], [0.05, 0.9]),
        ];
        for (w, z) in cases {
            let b = Baumgarte::from_pairs(w, z);
            let (fw, fz) = b.pairs().unwrap();
            let back = Baumgarte::from_pairs(fw, fz);
            assert!(
                rel(&back.beta, &b.beta) < 1e-10,
                "{w:?} {z:?}: {back:?} vs {b:?}"
            );
            // The factors themselves come back when the split is unambiguous.
            let all_real = z.iter().all(|z| *z >= 1.0);
            if !all_real {
                let mut want: Vec<(f64, f64)> = vec![(w[0], z[0]), (w[1], z[1])];
                want.sort_by(|a, b| a.0.total_cmp(&b.0));
                for i in 0..2 {
                    assert!(
                        (fw[i] - want[i].0).abs() < 1e-6 * want[i].0,
                        "{fw:?} {want:?}"
                    );
                    assert!((fz[i] - want[i].1).abs() < 1e-6, "{fz:?} {want:?}");
                }
            }
        }
    }

    #[test]
    fn product_form_matches_expanded_roots() {
        // Independent check: expand (s − r1)(s − r2)(s − r3)(s − r4) from explicit roots.
        let (w, z) = ([2.0, 5.0], [0.5, 1.6]);
        let c = |w: f64, z: f64| -> [(f64, f64); 2] {
            if z < 1.0 {
                let im = w * (1.0 - z * z).sqrt();
                [(-z * w, im), (-z * w, -im)]
            } else {
                let d = w * (z * z - 1.0).sqrt();
                [(-z * w + d, 0.0), (-z * w - d, 0.0)]
            }
        };
        let roots: Vec<(f64, f64)> = c(w[0], z[0]).into_iter().chain(c(w[1], z[1])).collect();
        // Complex polynomial multiplication.
        let mut p: Vec<(f64, f64)> = vec![(1.0, 0.0)];
        for (rr, ri) in roots {
            let mut q = vec![(0.0, 0.0); p.len() + 1];
            for (k, (pr, pi)) in p.iter().enumerate() {
                q[k + 1].0 += pr;
                q[k + 1].1 += pi;
                q[k].0 -= pr * rr - pi * ri;
                q[k].1 -= pr * ri + pi * rr;
            }
            p = q;
        }
        let b = Baumgarte::from_pairs(w, z);
        for (pi, bi) in p.iter().zip(b.beta) {
            assert!((pi.0 - bi).abs() < 1e-12 * bi.abs().max(1.0));
            assert!(pi.1.abs() < 1e-12);
        }
    }

    #[test]
    fn non_hurwitz_has_no_pairs() {
        assert!(Baumgarte::from_beta([1.0, 0.0, 2.0, 0.0]).pairs().is_none());
        assert!(Baumgarte::from_beta([1.0, 1.0, 1.0, -1.0])
            .pairs()
            .is_none());
        assert!(Baumgarte::from_beta([f64::NAN, 1.0, 1.0, 1.0])
            .pairs()
            .is_none());
        // s⁴ + s³ + s² + s + 1 has roots on the right half plane.
        assert!(Baumgarte::from_beta([1.0; 4]).pairs().is_none());
    }

    #[test]
    fn stabilized_is_eq9() {
        let b = Baumgarte::from_beta([1.0, 2.0, 3.0, 4.0]);
        let v = b.stabilized([5.0, 6.0, 7.0, 8.0], 1.5);
        assert_eq!(v, -(4.0 * 8.0) - 3.0 * 7.0 - 2.0 * 6.0 - (5.0 - 1.5));
    }
}
