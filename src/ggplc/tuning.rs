//! Choice of the Baumgarte pairs by eq. 27.
//!
//! When a constraint becomes active it starts at its threshold (`g = c`) with non-zero
//! derivatives. Eq. 27 picks (ω₁, ζ₁, ω₂, ζ₂) within user bounds to minimize the peak over time of
//! `g − c` under the stabilized dynamics of eq. 8, from the paper's reference initial condition
//! `g − c = 0, ġ = 1, g̈ = 2, g⃛ = 3`:
//!
//! ```text
//! min_{ωᵢ, ζᵢ} max_t g(t)   s.t.  ω_i,min ≤ ωᵢ ≤ ω_i,max,  ζ_i,min ≤ ζᵢ ≤ ζ_i,max.   (27)
//! ```
//!
//! * [`peak`] evaluates the objective exactly: the dynamics are linear, `x(t) = exp(C t) x₀` with
//!   `C` the companion matrix of eq. 10, so `x` is propagated on a fine uniform grid by the
//!   one-step transition `exp(C h)` (Padé matrix exponential), and the largest sample is polished
//!   by Newton's method on `ġ(t) = 0` with exact transitions `exp(C τ)`.
//! * [`tune`] is a deterministic global search: a coarse grid over the box (geometric in ω,
//!   uniform in ζ), then Nelder–Mead in box-normalized coordinates (projected onto the box) from
//!   the best few grid points.

use nalgebra::Vector4;

use super::baumgarte::Baumgarte;

/// Reference initial condition of eq. 27: `[g − c, ġ, g̈, g⃛]`.
pub const INITIAL: [f64; 4] = [0.0, 1.0, 2.0, 3.0];

/// Search box of eq. 27 and the time horizon of the peak.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TuningBounds {
    /// (min, max) of ω₁ and ω₂, rad/s, `0 < min ≤ max`.
    pub omega: [(f64, f64); 2],
    /// (min, max) of ζ₁ and ζ₂, `0 < min ≤ max`.
    pub zeta: [(f64, f64); 2],
    /// Horizon over which the peak is taken (s); long enough for the response to have decayed.
    pub horizon_s: f64,
}

/// The optimum found by [`tune`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TuningResult {
    pub baumgarte: Baumgarte,
    pub omega: [f64; 2],
    pub zeta: [f64; 2],
    /// max over `[0, horizon]` of `g − c`.
    pub peak: f64,
}

/// Invalid tuning bounds.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TuningError {
    #[error("bound `{0}` must be finite with 0 < min <= max")]
    BadBound(&'static str),
    #[error("horizon_s must be finite and positive")]
    BadHorizon,
}

impl TuningBounds {
    fn validate(&self) -> Result<(), TuningError> {
        let ok = |(lo, hi): (f64, f64)| lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi;
        let names = [("omega[0]", "zeta[0]"), ("omega[1]", "zeta[1]")];
        for (i, (wn, zn)) in names.into_iter().enumerate() {
            if !ok(self.omega[i]) {
                return Err(TuningError::BadBound(wn));
            }
            if !ok(self.zeta[i]) {
                return Err(TuningError::BadBound(zn));
            }
        }
        if !(self.horizon_s.is_finite() && self.horizon_s > 0.0) {
            return Err(TuningError::BadHorizon);
        }
        Ok(())
    }

    /// Point of the box at normalized coordinates `u ∈ [0, 1]⁴` (clamped): ω geometric, ζ linear.
    fn point(&self, u: &[f64; 4]) -> ([f64; 2], [f64; 2]) {
        let c = |v: f64| v.clamp(0.0, 1.0);
        let geo = |(lo, hi): (f64, f64), t: f64| lo * (hi / lo).powf(c(t));
        let lin = |(lo, hi): (f64, f64), t: f64| lo + (hi - lo) * c(t);
        (
            [geo(self.omega[0], u[0]), geo(self.omega[1], u[2])],
            [lin(self.zeta[0], u[1]), lin(self.zeta[1], u[3])],
        )
    }
}

/// Peak over `t ∈ [0, horizon]` of `g − c` under eq. 8 with coefficients `b`, from [`INITIAL`].
pub fn peak(b: &Baumgarte, horizon: f64) -> f64 {
    peak_from(b, horizon, INITIAL)
}

/// [`peak`] from an arbitrary initial state `[g − c, ġ, g̈, g⃛]`.
pub fn peak_from(b: &Baumgarte, horizon: f64, x0: [f64; 4]) -> f64 {
    let x0 = Vector4::from(x0);
    if !horizon.is_finite() || horizon <= 0.0 || !b.beta.iter().all(|v| v.is_finite()) {
        return x0[0];
    }
    let c = b.companion();
    // ~40 samples per fastest time constant, at least 400 over the horizon.
    let scale = b.root_scale().max(1e-6);
    let n = ((horizon * scale * 40.0).ceil() as usize).clamp(400, 2_000_000);
    let h = horizon / n as f64;
    let phi = (c * h).exp();
    let mut x = x0;
    let (mut best, mut best_k, mut best_x) = (x0[0], 0usize, x0);
    for k in 1..=n {
        x = phi * x;
        if x[0] > best {
            best = x[0];
            best_k = k;
            best_x = x;
        }
    }
    if best_k == 0 || best_k == n {
        return best;
    }
    // Newton on ġ(τ) = 0 around the best sample, with exact transitions, τ ∈ [−h, h].
    let at = |tau: f64| -> Vector4<f64> { (c * tau).exp() * best_x };
    let mut tau = 0.0;
    let mut y = best_x;
    for _ in 0..6 {
        if y[2] >= 0.0 {
            break; // not concave here: keep the sample
        }
        let next = (tau - y[1] / y[2]).clamp(-h, h);
        if (next - tau).abs() <= 1e-15 * h.max(1e-300) {
            break;
        }
        tau = next;
        y = at(tau);
    }
    best.max(y[0])
}

/// Solves eq. 27 over `bounds` (deterministic: grid, then projected Nelder–Mead).
pub fn tune(bounds: &TuningBounds) -> Result<TuningResult, TuningError> {
    bounds.validate()?;
    let horizon = bounds.horizon_s;
    let eval = |u: &[f64; 4]| -> f64 {
        let (w, z) = bounds.point(u);
        peak(&Baumgarte::from_pairs(w, z), horizon)
    };

    // Coarse grid; the two pairs are interchangeable when their boxes are equal, so only the
    // ordered half of the grid is needed then.
    const G: usize = 7;
    let symmetric = bounds.omega[0] == bounds.omega[1] && bounds.zeta[0] == bounds.zeta[1];
    let node = |i: usize| i as f64 / (G - 1) as f64;
    let mut scored: Vec<(f64, [f64; 4])> = Vec::with_capacity(G.pow(4));
    for i0 in 0..G {
        for i1 in 0..G {
            for i2 in 0..G {
                for i3 in 0..G {
                    if symmetric && (i2, i3) < (i0, i1) {
                        continue;
                    }
                    let u = [node(i0), node(i1), node(i2), node(i3)];
                    scored.push((eval(&u), u));
                }
            }
        }
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));

    let mut best = scored[0];
    for start in scored.iter().take(4) {
        let cand = nelder_mead(&eval, start.1, 0.5 / (G - 1) as f64, 600);
        if cand.0 < best.0 {
            best = cand;
        }
    }
    let (omega, zeta) = bounds.point(&best.1);
    let baumgarte = Baumgarte::from_pairs(omega, zeta);
    Ok(TuningResult {
        baumgarte,
        omega,
        zeta,
        peak: peak(&baumgarte, horizon),
    })
}

/// Nelder–Mead on `[0,1]⁴` (points clamped into the box before evaluation).
fn nelder_mead(
    f: &dyn Fn(&[f64; 4]) -> f64,
    start: [f64; 4],
    step: f64,
    max_iter: usize,
) -> (f64, [f64; 4]) {
    let clamp = |p: [f64; 4]| p.map(|v| v.clamp(0.0, 1.0));
    let mut simplex: Vec<(f64, [f64; 4])> = Vec::with_capacity(5);
    let s0 = clamp(start);
    simplex.push((f(&s0), s0));
    for d in 0..4 {
        let mut p = s0;
        p[d] = if p[d] + step <= 1.0 {
            p[d] + step
        } else {
            p[d] - step
        };
        simplex.push((f(&p), p));
    }
    let lin = |a: &[f64; 4], b: &[f64; 4], t: f64| -> [f64; 4] {
        let mut r = [0.0; 4];
        for i in 0..4 {
            r[i] = a[i] + t * (b[i] - a[i]);
        }
        clamp(r)
    };
    for _ in 0..max_iter {
        simplex.sort_by(|a, b| a.0.total_cmp(&b.0));
        let spread = simplex[4].0 - simplex[0].0;
        let size = (1..5)
            .map(|k| {
                (0..4)
                    .map(|i| (simplex[k].1[i] - simplex[0].1[i]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        if size < 1e-10 || spread <= 1e-15 * simplex[0].0.abs() && size < 1e-6 {
            break;
        }
        let mut centroid = [0.0; 4];
        for p in simplex.iter().take(4) {
            for (c, v) in centroid.iter_mut().zip(p.1) {
                *c += v / 4.0;
            }
        }
        let worst = simplex[4];
        let refl = lin(&centroid, &worst.1, -1.0);
        let fr = f(&refl);
        if fr < simplex[0].0 {
            let exp = lin(&centroid, &worst.1, -2.0);
            let fe = f(&exp);
            simplex[4] = if fe < fr { (fe, exp) } else { (fr, refl) };
        } else if fr < simplex[3].0 {
            simplex[4] = (fr, refl);
        } else {
            let (t, fref) = if fr < worst.0 {
                (-0.5, fr)
            } else {
                (0.5, worst.0)
            };
            let con = lin(&centroid, &worst.1, t);
            let fc = f(&con);
            if fc < fref {
                simplex[4] = (fc, con);
            } else {
                let b = simplex[0].1;
                for p in simplex.iter_mut().skip(1) {
                    let q = lin(&b, &p.1, 0.5);
                    *p = (f(&q), q);
                }
            }
        }
    }
    simplex.sort_by(|a, b| a.0.total_cmp(&b.0));
    simplex[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent peak: classic RK4 on the ODE with a small step plus sample maximum.
    fn peak_rk4(b: &Baumgarte, horizon: f64, h: f64) -> f64 {
        let f = |x: &[f64; 4]| -> [f64; 4] {
            let bb = &b.beta;
            [
                x[1],
                x[2],
                x[3],
                -bb[3] * x[3] - bb[2] * x[2] - bb[1] * x[1] - bb[0] * x[0],
            ]
        };
        let add = |x: &[f64; 4], k: &[f64; 4], s: f64| {
            let mut r = *x;
            for i in 0..4 {
                r[i] += s * k[i];
            }
            r
        };
        let mut x = INITIAL;
        let mut best = x[0];
        let n = (horizon / h).ceil() as usize;
        for _ in 0..n {
            let k1 = f(&x);
            let k2 = f(&add(&x, &k1, h / 2.0));
            let k3 = f(&add(&x, &k2, h / 2.0));
            let k4 = f(&add(&x, &k3, h));
            for i in 0..4 {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            best = best.max(x[0]);
        }
        best
    }

    #[test]
    fn peak_matches_rk4() {
        for beta in [
            [97.409, 125.02, 59.851, 12.667],
            [1558.5, 982.3, 233.73, 24.882],
            [492.9803, 999.0483, 399.5673, 44.9958],
        ] {
            let b = Baumgarte::from_beta(beta);
            let p = peak(&b, 10.0);
            let q = peak_rk4(&b, 10.0, 1e-5);
            assert!((p - q).abs() < 1e-8 * p.abs().max(1e-3), "{p} vs {q}");
        }
    }

    #[test]
    fn peak_of_quadruple_root_matches_closed_form() {
        // All four roots at −w: g = e^{−wt} (h1 t + h2 t²/2 + h3 t³/6), with h from x0.
        let w = 2.5;
        let (h1, h2) = (1.0, 2.0 + 2.0 * w);
        let h3 = 3.0 + 3.0 * w * h2 - 3.0 * w * w * h1;
        let g = |t: f64| (-w * t).exp() * (h1 * t + h2 * t * t / 2.0 + h3 * t.powi(3) / 6.0);
        // Maximize on a dense grid, then golden-section on the best bracket.
        let n = 200_000;
        let dt = 10.0 / n as f64;
        let k = (0..=n)
            .max_by(|a, b| g(*a as f64 * dt).total_cmp(&g(*b as f64 * dt)))
            .unwrap();
        let (mut a, mut b) = ((k as f64 - 1.0) * dt, (k as f64 + 1.0) * dt);
        let r = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..100 {
            let (c, d) = (b - r * (b - a), a + r * (b - a));
            if g(c) > g(d) {
                b = d
            } else {
                a = c
            }
        }
        let exact = g((a + b) / 2.0);
        let p = peak(&Baumgarte::from_pairs([w, w], [1.0, 1.0]), 10.0);
        assert!((p - exact).abs() < 1e-12 * exact, "{p} vs {exact}");
    }

    fn paper_bounds(w: [f64; 2], z: [f64; 2]) -> TuningBounds {
        TuningBounds {
            omega: [(0.7 * w[0], 1.3 * w[0]), (0.7 * w[1], 1.3 * w[1])],
            zeta: [
                (0.7 * z[0], (1.3 * z[0]).min(1.5)),
                (0.7 * z[1], (1.3 * z[1]).min(1.5)),
            ],
            horizon_s: 15.0,
        }
    }

    #[test]
    fn tune_stays_in_bounds_and_beats_grid() {
        let bounds = TuningBounds {
            omega: [(1.0, 4.0), (2.0, 8.0)],
            zeta: [(0.5, 1.2), (0.4, 1.0)],
            horizon_s: 15.0,
        };
        let r = tune(&bounds).unwrap();
        for i in 0..2 {
            assert!(r.omega[i] >= bounds.omega[i].0 && r.omega[i] <= bounds.omega[i].1);
            assert!(r.zeta[i] >= bounds.zeta[i].0 && r.zeta[i] <= bounds.zeta[i].1);
        }
        assert_eq!(r.baumgarte, Baumgarte::from_pairs(r.omega, r.zeta));
        // An independent grid (5⁴ points, linear in ω, not tune's own).
        let mut grid_min = f64::INFINITY;
        let lin = |(lo, hi): (f64, f64), k: usize| lo + (hi - lo) * k as f64 / 4.0;
        for a in 0..5 {
            for b in 0..5 {
                for c in 0..5 {
                    for d in 0..5 {
                        let w = [lin(bounds.omega[0], a), lin(bounds.omega[1], c)];
                        let z = [lin(bounds.zeta[0], b), lin(bounds.zeta[1], d)];
                        grid_min = grid_min.min(peak(&Baumgarte::from_pairs(w, z), 15.0));
                    }
                }
            }
        }
        println!("tuned {r:?}, independent grid min {grid_min}");
        assert!(r.peak <= grid_min + 1e-12, "{} > {grid_min}", r.peak);
    }

    #[test]
    fn tune_no_worse_than_paper_sets() {
        for beta in [
            [97.409, 125.02, 59.851, 12.667],
            [1558.5, 982.3, 233.73, 24.882],
            [97.409, 117.49, 55.057, 11.904],
        ] {
            let b = Baumgarte::from_beta(beta);
            let (w, z) = b.pairs().unwrap();
            let bounds = paper_bounds(w, z);
            let r = tune(&bounds).unwrap();
            let p_paper = peak(&b, bounds.horizon_s);
            println!(
                "paper {beta:?}: pairs {w:?} {z:?} peak {p_paper:.5}; tuned {:?} {:?} peak {:.5}",
                r.omega, r.zeta, r.peak
            );
            assert!(r.peak <= p_paper + 1e-12, "{} > {p_paper}", r.peak);
        }
    }

    #[test]
    fn tune_matches_brute_force_in_two_dimensions() {
        // Fix both ω (degenerate intervals): the search is over (ζ1, ζ2) only, which a 201×201
        // brute-force scan covers.
        let bounds = TuningBounds {
            omega: [(2.0, 2.0), (5.0, 5.0)],
            zeta: [(0.3, 1.5), (0.3, 1.5)],
            horizon_s: 20.0,
        };
        let r = tune(&bounds).unwrap();
        let mut brute = f64::INFINITY;
        for a in 0..=200 {
            for b in 0..=200 {
                let z = [0.3 + 1.2 * a as f64 / 200.0, 0.3 + 1.2 * b as f64 / 200.0];
                brute = brute.min(peak(&Baumgarte::from_pairs([2.0, 5.0], z), 20.0));
            }
        }
        assert_eq!(r.omega, [2.0, 5.0]);
        assert!(r.peak <= brute + 1e-9, "{} vs brute {brute}", r.peak);
        assert!(
            r.peak >= brute - 1e-3 * brute,
            "{} vs brute {brute}",
            r.peak
        );
    }

    #[test]
    fn bad_bounds_are_errors() {
        let mut b = TuningBounds {
            omega: [(1.0, 2.0), (1.0, 2.0)],
            zeta: [(0.5, 1.0), (0.5, 1.0)],
            horizon_s: 10.0,
        };
        b.omega[1] = (3.0, 2.0);
        assert_eq!(tune(&b), Err(TuningError::BadBound("omega[1]")));
        b.omega[1] = (1.0, 2.0);
        b.zeta[0] = (0.0, 1.0);
        assert_eq!(tune(&b), Err(TuningError::BadBound("zeta[0]")));
        b.zeta[0] = (0.5, 1.0);
        b.horizon_s = f64::NAN;
        assert_eq!(tune(&b), Err(TuningError::BadHorizon));
    }
}
