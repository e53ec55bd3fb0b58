//! Safe-mode separation: Euclidean sphere rows with one-sided activation.
//!
//! The paper's cuboid trio (eq. 23-26) keeps each *component* of `Δp` away from zero only while
//! the pair is inside the cuboid in all three axes, which lets two drones pass 0.27 m apart in the
//! swap. Safe mode replaces it, for pair (i, j), by one row on the squared distance
//!
//! ```text
//! g = |Δp|² ≥ d_safe²,   ġ = 2Δp·Δv,   g̈ = 2(Δv·Δv + Δp·Δa),   g⃛ = 6Δv·Δa + 2Δp·Δj,
//! g⁗ = 2Δp·Δs + 8Δv·Δj + 6Δa·Δa                       (s = snap)
//! ```
//!
//! stabilized with the fourth-order Baumgarte dynamics of eq. 26 (`g⁗ ≥ b̂_g`,
//! `b̂_g = −β3 g⃛ − β2 g̈ − β1 ġ − β0 (g − d_safe²)`). Divided by `2|Δp|` the row is `+nᵀ` on i's
//! snap columns and `−nᵀ` on j's (`n = Δp/|Δp|`) with `b = (b̂_g − 8Δv·Δj − 6Δa·Δa)/(2|Δp|)`.
//! It couples the three axes of the two drones (with the paper's cuboid rows, one axis each,
//! eq. 12 falls apart into per-axis components; with these it does not) but keeps eq. 12
//! sparse and SPD.
//!
//! **Activation (switch on violation).** A pair closer than `d_act` is a *candidate*. Its row is
//! on when the tracking-only command `s⁰` (what eq. 12 would give with the tracking rows alone)
//! would violate it, `n·(s⁰_i − s⁰_j) < b`, or when it was on in the previous tick with a
//! multiplier that pushed the pair apart (`λ < 0`: the force `−Aᵀλ` is `+n` on i). A row therefore
//! never stays on pulling two drones together, and it cannot chatter at a geometric boundary.
//! The law adds a second predictor (the last command), a few memory rules and the release of
//! rows that pull in the solve (a second solve), see [`safe`](super::safe) steps 4 and 7.
//!
//! **Cap.** The law uses [`limited_row`]: `b ≤ max_snap`, and coincident centres get the
//! deterministic direction `e3`. Near `|Δp| → 0`, `b ∝ 1/|Δp|` otherwise blows up.

// `!(x > y)` is deliberate: it is true for NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::Vector3;
use serde::Deserialize;

use crate::config::{Config, RawGains};
use crate::ggplc::Baumgarte;
use crate::model::Kinematics;

use super::safe::{gains_from_raw, section, SafeConfigError};
use super::sidestep::{RawSidestep, SidestepSettings};

/// Which collision rows the law builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum CollisionModel {
    /// The paper's cuboid trio (eq. 23-26), activated by the paper's rule.
    #[serde(rename = "paper-cuboid")]
    PaperCuboid,
    /// One Euclidean row per pair, one-sided activation (this module).
    #[serde(rename = "sphere")]
    Sphere,
}

/// `[collision]` as written in a config file. Every key is optional; defaults in brackets.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawCollision {
    /// `"paper-cuboid"` or `"sphere"` [`"sphere"` when the section is present].
    pub model: Option<CollisionModel>,
    /// Separation that the sphere rows keep, m [smallest component of `control.r`].
    pub d_safe: Option<f64>,
    /// A pair closer than this is a candidate, m [1.5 d_safe]; must exceed `d_safe`.
    pub d_act: Option<f64>,
    /// Braking time, s [none: the barrier's own reach, [`barrier_reach`]]: when given, a pair
    /// closing at speed `v` is also a candidate while `|Δp| < d_safe + braking_time_s · v`
    /// (an override of the reach the gains and the closing motion imply; 0 switches it off).
    pub braking_time_s: Option<f64>,
    /// Weight of the collision rows over tracking: `α_c = control.alpha / priority` \[1000\].
    pub priority: Option<f64>,
    /// Baumgarte gains of the separation rows \[`control.collision`\].
    pub gains: Option<RawGains>,
    /// Largest relative snap along `n` a separation row may demand, m/s⁴ \[500\]: `b` is
    /// capped there (a pair that starts deep inside `d_safe`, or nearly coincident, otherwise
    /// asks for ~10⁴ m/s⁴ and flips both drones over).
    pub max_snap: Option<f64>,
    /// Contact hysteresis, m/s⁴ \[5\]: a row between two drones of one formation (same leader)
    /// within 2 % of `d_safe` stays on while it pulls by less than this (`α_c λ`); 0 disables.
    pub contact_hysteresis: Option<f64>,
    /// Release pulling rows [true]: a row (separation, obstacle or envelope) that only a
    /// predictor switched on and that pulls (λ > 0) in the solve is dropped, and eq. 12 is
    /// solved again (the active-set iteration, see `max_solves`). `false` keeps strictly one
    /// solve per tick.
    pub release_pulling: Option<bool>,
    /// Most eq. 12 solves per tick of the active-set iteration \[8\]: after each solve, rows
    /// that pull are released and candidate separation rows the command violates are switched
    /// on, until the set is a fixed point or this many solves ran.
    pub max_solves: Option<usize>,
    /// Keep-right sidestep against deadlock [on, see `sidestep`].
    pub sidestep: Option<RawSidestep>,
}

/// Validated `[collision]`.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionSettings {
    pub model: CollisionModel,
    pub d_safe: f64,
    pub d_act: f64,
    /// Braking time (s) of the speed-dependent candidate distance; `None`: the barrier's own
    /// reach ([`barrier_reach`]).
    pub braking_time: Option<f64>,
    /// `α_c / α_t = 1 / priority`.
    pub priority: f64,
    pub gains: Baumgarte,
    /// Cap on the separation rows' `b` (m/s⁴).
    pub max_snap: f64,
    /// Contact hysteresis (m/s⁴), see [`RawCollision::contact_hysteresis`].
    pub contact_hysteresis: f64,
    /// See [`RawCollision::release_pulling`].
    pub release_pulling: bool,
    /// Most solves per tick (1 when `release_pulling` is off).
    pub max_solves: usize,
    pub sidestep: Option<SidestepSettings>,
}

/// Default `priority` of the collision rows (weight 10³ over tracking, as in the study).
pub const DEFAULT_COLLISION_PRIORITY: f64 = 1e3;

/// Default cap on a separation row's `b` (m/s⁴).
pub const DEFAULT_MAX_SNAP: f64 = 500.0;

/// Default contact hysteresis (m/s⁴).
pub const DEFAULT_CONTACT_HYSTERESIS: f64 = 5.0;

/// Default bound on the solves of one tick's active-set iteration. 8 left up to 128 rows violated
/// after the last solve in 100-drone shows at 5 m/s and 1.38 m closest for d_safe 1.5 m; 16 kept
/// those at d_safe, but in 1000-drone shows at 5 m/s left up to 1,441 rows violated and 1.41 m
/// closest; 64 keeps them at d_safe (1.497 m). Most ticks take one solve; only the ticks where a
/// crowd's rows switch on in turn take more. The shipped safe flights never need more than 8 (bit
/// for bit the same).
pub const DEFAULT_MAX_SOLVES: usize = 64;

/// A formation pair counts as in contact within `(1 + CONTACT_BAND) d_safe`.
pub const CONTACT_BAND: f64 = 0.02;

impl CollisionSettings {
    /// Parse and validate `config.raw.collision`; `None` when the section is absent.
    pub fn from_config(c: &Config) -> Result<Option<CollisionSettings>, SafeConfigError> {
        let Some(v) = &c.raw.collision else {
            return Ok(None);
        };
        let raw: RawCollision = section(c, "collision", v)?;
        let err = |field: &str, message: String| SafeConfigError::Invalid {
            file: c.file.clone(),
            field: format!("collision.{field}"),
            message,
        };
        let positive = |field: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(x)
            } else {
                Err(err(field, format!("must be a finite number > 0, got {x}")))
            }
        };
        let r_min = c.control.r.iter().copied().fold(f64::INFINITY, f64::min);
        let d_safe = positive("d_safe", raw.d_safe.unwrap_or(r_min))?;
        let d_act = positive("d_act", raw.d_act.unwrap_or(1.5 * d_safe))?;
        if d_act <= d_safe {
            return Err(err(
                "d_act",
                format!("must exceed d_safe = {d_safe} m, got {d_act}"),
            ));
        }
        let braking_time = raw.braking_time_s;
        if let Some(t) = braking_time.filter(|t| !(t.is_finite() && *t >= 0.0)) {
            return Err(err(
                "braking_time_s",
                format!("must be a finite number >= 0, got {t}"),
            ));
        }
        let max_solves = raw.max_solves.unwrap_or(DEFAULT_MAX_SOLVES);
        if !(1..=100).contains(&max_solves) {
            return Err(err(
                "max_solves",
                format!("must lie in 1..=100, got {max_solves}"),
            ));
        }
        let priority = positive(
            "priority",
            raw.priority.unwrap_or(DEFAULT_COLLISION_PRIORITY),
        )?;
        let gains = match &raw.gains {
            Some(g) => gains_from_raw(c, "collision.gains", g)?,
            None => Baumgarte::from_gains(&c.control.collision),
        };
        let max_snap = positive("max_snap", raw.max_snap.unwrap_or(DEFAULT_MAX_SNAP))?;
        let contact_hysteresis = raw.contact_hysteresis.unwrap_or(DEFAULT_CONTACT_HYSTERESIS);
        if !(contact_hysteresis.is_finite() && contact_hysteresis >= 0.0) {
            return Err(err(
                "contact_hysteresis",
                format!("must be a finite number >= 0, got {contact_hysteresis}"),
            ));
        }
        let sidestep = SidestepSettings::from_raw(c, raw.sidestep.as_ref(), d_safe)?;
        Ok(Some(CollisionSettings {
            model: raw.model.unwrap_or(CollisionModel::Sphere),
            d_safe,
            d_act,
            braking_time,
            priority,
            gains,
            max_snap,
            contact_hysteresis,
            release_pulling: raw.release_pulling.unwrap_or(true),
            max_solves,
            sidestep,
        }))
    }
}

/// `[g, ġ, g̈, g⃛]` of `g = |Δp|²` for the relative kinematics `(Δp, Δv, Δa, Δj)`.
pub fn separation_derivatives(d: &[Vector3<f64>; 4]) -> [f64; 4] {
    let [dp, dv, da, dj] = d;
    [
        dp.dot(dp),
        2.0 * dp.dot(dv),
        2.0 * (dv.dot(dv) + dp.dot(da)),
        6.0 * dv.dot(da) + 2.0 * dp.dot(dj),
    ]
}

/// `g⁗ = 2Δp·Δs + 8Δv·Δj + 6Δa·Δa` (for tests and diagnostics).
pub fn separation_fourth(d: &[Vector3<f64>; 4], ds: &Vector3<f64>) -> f64 {
    let [dp, dv, da, dj] = d;
    2.0 * dp.dot(ds) + 8.0 * dv.dot(dj) + 6.0 * da.dot(da)
}

/// A separation row `n·(s_i − s_j) ≥ b` (or `n·s_i ≥ b` against an obstacle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeparationRow {
    /// `Δp/|Δp|`.
    pub n: Vector3<f64>,
    pub b: f64,
    /// `|Δp|`.
    pub dist: f64,
}

/// The separation row of the relative kinematics `d = (Δp, Δv, Δa, Δj)`, `Δ = i − j`:
/// `b = (b̂_g − 8Δv·Δj − 6Δa·Δa) / (2|Δp|)` with `b̂_g` from eq. 26 towards `d_safe²`.
/// `None` for coincident centres (no direction).
pub fn separation_row(
    d: &[Vector3<f64>; 4],
    d_safe: f64,
    gains: &Baumgarte,
) -> Option<SeparationRow> {
    separation_row_at(d, d[0].norm(), d_safe, gains)
}

/// [`separation_row`] with `dist = |Δp|` already known (`d[0].norm()`, bit for bit).
#[inline]
pub(crate) fn separation_row_at(
    d: &[Vector3<f64>; 4],
    dist: f64,
    d_safe: f64,
    gains: &Baumgarte,
) -> Option<SeparationRow> {
    let [dp, dv, da, dj] = d;
    if !(dist > 1e-9) {
        return None;
    }
    let g = separation_derivatives(d);
    let b_g = gains.stabilized(g, d_safe * d_safe); // eq. 26 on g = |Δp|²
    let b = (b_g - 8.0 * dv.dot(dj) - 6.0 * da.dot(da)) / (2.0 * dist);
    Some(SeparationRow {
        n: dp / dist,
        b,
        dist,
    })
}

/// Below this distance (m) two centres count as coincident: the row takes the deterministic
/// direction `n = e3` (i, the lower index, upwards).
pub const COINCIDENT_M: f64 = 1e-6;

/// The row the law uses: [`separation_row`] with `b` capped at `max_snap`, and for (nearly)
/// coincident centres the deterministic direction `n = e3` with `b = max_snap`. Near `|Δp| → 0`
/// the exact row's `b ∝ 1/|Δp|` blows up (two random starts 0.39 m apart with d_safe = 2 m ask
/// for 7700 m/s⁴, flip both drones and diverge within 0.14 s); the cap keeps the demand within
/// what the envelope can deliver, and the pair still separates at `max_snap`.
pub fn limited_row(
    d: &[Vector3<f64>; 4],
    d_safe: f64,
    gains: &Baumgarte,
    max_snap: f64,
) -> SeparationRow {
    limited_row_at(d, d[0].norm(), d_safe, gains, max_snap)
}

/// [`limited_row`] with `dist = |Δp|` already known (`d[0].norm()`, bit for bit).
#[inline]
pub(crate) fn limited_row_at(
    d: &[Vector3<f64>; 4],
    dist: f64,
    d_safe: f64,
    gains: &Baumgarte,
    max_snap: f64,
) -> SeparationRow {
    match separation_row_at(d, dist, d_safe, gains) {
        Some(r) if dist > COINCIDENT_M => SeparationRow {
            b: r.b.min(max_snap),
            ..r
        },
        _ => SeparationRow {
            n: Vector3::z(),
            b: max_snap,
            dist,
        },
    }
}

impl CollisionSettings {
    /// Candidate distance of a pair with relative kinematics `d`: `d_act`, or more when the pair
    /// closes ([`barrier_reach`] of its closing speed, acceleration and jerk, or
    /// `d_safe + braking_time · closing speed` when `braking_time_s` is given).
    pub fn candidate_distance(&self, d: &[Vector3<f64>; 4]) -> f64 {
        self.candidate_distance_at(d, d[0].norm())
    }

    /// [`candidate_distance`](Self::candidate_distance) with `dist = |Δp|` already known
    /// (`Δp.norm()`, bit for bit).
    #[inline]
    fn candidate_distance_at(&self, d: &[Vector3<f64>; 4], dist: f64) -> f64 {
        // Closing components along −n (n = Δp/|Δp|): −n·Δv, −n·Δa, −n·Δj.
        let closing = |x: &Vector3<f64>| {
            if dist > 0.0 {
                (-d[0].dot(x) / dist).max(0.0)
            } else {
                0.0
            }
        };
        let reach = match self.braking_time {
            Some(t) => self.d_safe + t * closing(&d[1]),
            None => barrier_reach(
                &self.gains,
                self.d_safe,
                [closing(&d[1]), closing(&d[2]), closing(&d[3])],
            ),
        };
        self.d_act.max(reach)
    }

    /// Largest candidate distance of any pair whose closing speed, acceleration and jerk are
    /// at most `bound` (the law's neighbour search reach).
    pub fn reach_bound(&self, bound: [f64; 3]) -> f64 {
        let reach = match self.braking_time {
            Some(t) => self.d_safe + t * bound[0],
            None => barrier_reach(&self.gains, self.d_safe, bound),
        };
        self.d_act.max(reach)
    }

    /// The candidate test `!(|Δp| >= candidate_distance)` for the relative position and
    /// velocity, with `|Δp|` computed once: `Some(|Δp|)` for a candidate (a NaN distance is
    /// one). Measured: an early rejection of far pairs on `|Δp|²` before the square root made
    /// the law's candidate loop slower (one more unpredictable branch), so there is none.
    #[inline]
    pub(crate) fn candidate(&self, d: &[Vector3<f64>; 4]) -> Option<f64> {
        let dist = d[0].norm();
        (!(dist >= self.candidate_distance_at(d, dist))).then_some(dist)
    }
}

/// Safety factor on [`barrier_reach`]'s cruise distance: it covers the terms the bound drops
/// (tangential speed, `Δv·Δa`, `Δv·Δj`, `|Δa|²`) and one tick of travel.
pub const REACH_MARGIN: f64 = 1.25;

/// The barrier's own reach: the distance below which the separation row of a pair can switch
/// on, for a pair closing at speed `v`, acceleration `a` and jerk `j` (`closing = [v, a, j]`,
/// each ≥ 0, along the line of centres), times [`REACH_MARGIN`].
///
/// With zero relative snap the row `g⁗ ≥ b̂_g` of `g = |Δp|² = D²` (eq. 26, gains β) is
/// violated when `0 < b̂_g = −β3 g⃛ − β2 g̈ − β1 ġ − β0 (D² − d²)`. For a pair at distance `D`
/// closing at `(v, a, j)`: `ġ = −2Dv`, `g̈ ≥ 2(v² − Da)`, `g⃛ ≈ −2Dj`, so it is violated inside
/// the larger root of `β0 D² − 2(β1 v + β2 a + β3 j) D + 2β2 v² − β0 d² = 0`. Beyond it the
/// tracking command does not switch the row on, so a pair need not be a candidate; inside it
/// the row is on early enough that the barrier's own (stable, real-pole) response brakes the
/// pair to rest outside `d_safe`: from that switch-on state the zero-input response of the
/// fourth-order Baumgarte dynamics decays to `d_safe` without crossing it, and every solution
/// of `g⁗ ≥ b̂_g` stays above it (the impulse response of real poles is positive). That this
/// braking fits inside the envelope is [`super::feasibility`]'s check of the leader plans.
/// With `β1² < 2β0β2` the quadratic may have no root at high speed (the row never switches on
/// in cruise); the bound falls back to `d_safe + (β1/β0) v` (`β1/β0` = the sum of the poles'
/// time constants).
pub fn barrier_reach(gains: &Baumgarte, d_safe: f64, closing: [f64; 3]) -> f64 {
    let [b0, b1, b2, b3] = gains.beta;
    let [v, a, j] = closing.map(|x| x.max(0.0));
    let p = b1 * v + b2 * a + b3 * j;
    let disc = p * p - b0 * (2.0 * b2 * v * v - b0 * d_safe * d_safe);
    let root = (p + disc.max(0.0).sqrt()) / b0;
    REACH_MARGIN * root.max(d_safe + b1 / b0 * v)
}

/// Relative kinematics `i − j`.
pub fn relative(i: &Kinematics, j: &Kinematics) -> [Vector3<f64>; 4] {
    [i.p - j.p, i.v - j.v, i.a - j.a, i.j - j.j]
}

/// The one-sided activation rule: candidate pairs switch on when the tracking-only predictor
/// `s⁰` violates the row (`n·(s⁰_i − s⁰_j) < b`), and stay on while the last multiplier pushed
/// apart (`pushing_before`). `pred_rel = s⁰_i − s⁰_j` (or `s⁰_i` against an obstacle).
pub fn switch_on(row: &SeparationRow, pred_rel: &Vector3<f64>, pushing_before: bool) -> bool {
    row.n.dot(pred_rel) < row.b || pushing_before
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gains() -> Baumgarte {
        Baumgarte::from_beta([97.409, 117.49, 55.057, 11.904])
    }

    #[test]
    fn row_at_rest_pushes_when_too_close_only() {
        let z = Vector3::zeros();
        // At rest, 1 m apart with d_safe = 2: b > 0 (needs separating snap).
        let r = separation_row(&[Vector3::new(1.0, 0.0, 0.0), z, z, z], 2.0, &gains()).unwrap();
        assert!(r.b > 0.0 && (r.n - Vector3::x()).norm() < 1e-15);
        // At rest beyond d_safe: b < 0, a zero predictor satisfies it: not switched on.
        let r = separation_row(&[Vector3::new(0.0, 3.0, 0.0), z, z, z], 2.0, &gains()).unwrap();
        assert!(r.b < 0.0);
        assert!(!switch_on(&r, &z, false));
        assert!(switch_on(&r, &z, true), "kept on while it pushed apart");
        // A predictor that drives them together hard violates it.
        assert!(switch_on(&r, &Vector3::new(0.0, -1e4, 0.0), false));
        assert!(separation_row(&[z, z, z, z], 2.0, &gains()).is_none());
    }

    #[test]
    fn candidate_test_matches_candidate_distance() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let z = Vector3::zeros();
        let col = CollisionSettings {
            model: CollisionModel::Sphere,
            d_safe: 0.4,
            d_act: 0.6,
            braking_time: Some(1.0),
            priority: 1e3,
            gains: gains(),
            max_snap: DEFAULT_MAX_SNAP,
            contact_hysteresis: DEFAULT_CONTACT_HYSTERESIS,
            release_pulling: true,
            max_solves: DEFAULT_MAX_SOLVES,
            sidestep: None,
        };
        let (mut near, mut far) = (0, 0);
        for k in 0..20_000 {
            let u = Vector3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0f64),
            );
            // Half the pairs right at the d_act sphere, where round-off decides.
            let dp = if k % 2 == 0 {
                u * (0.6 / u.norm()) * (1.0 + rng.gen_range(-4.0..4.0) * f64::EPSILON)
            } else {
                u * 1.5
            };
            let dv = Vector3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
            );
            let d = [dp, dv, z, z];
            let exact = !(d[0].norm() >= col.candidate_distance(&d));
            let fast = col.candidate(&d);
            assert_eq!(fast.is_some(), exact, "{dp:?} {dv:?}");
            match fast {
                Some(dist) => {
                    assert_eq!(dist.to_bits(), dp.norm().to_bits());
                    near += 1;
                }
                None => far += 1,
            }
        }
        assert!(near > 1000 && far > 1000, "{near} {far}");
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        assert!(col.candidate(&[nan, z, z, z]).is_some(), "as `!(NaN >= x)`");
    }

    #[test]
    fn barrier_reach_is_where_a_cruising_pair_switches_on() {
        let g = Baumgarte::from_pairs([3.0, 3.5], [1.0, 1.0]);
        let z = Vector3::zeros();
        for v in [0.5, 1.0, 3.0, 6.0] {
            let d = barrier_reach(&g, 1.5, [v, 0.0, 0.0]) / REACH_MARGIN;
            let b_at = |dist: f64| {
                let rel = [
                    Vector3::new(dist, 0.0, 0.0),
                    Vector3::new(-v, 0.0, 0.0),
                    z,
                    z,
                ];
                separation_row(&rel, 1.5, &g).unwrap().b
            };
            // Zero relative snap satisfies the row just outside, violates it just inside.
            assert!(
                b_at(d * 1.001) < 0.0 && b_at(d * 0.999) > 0.0,
                "v = {v}: {d}"
            );
        }
        // The former fixed reach at 6 m/s closing (1.5 + 1 s · 6 = 7.5 m) is far inside it.
        assert!(barrier_reach(&g, 1.5, [6.0, 0.0, 0.0]) / REACH_MARGIN > 11.0);
        // Closing acceleration and jerk only widen it.
        let base = barrier_reach(&g, 1.5, [3.0, 0.0, 0.0]);
        assert!(barrier_reach(&g, 1.5, [3.0, 1.0, 0.0]) > base);
        assert!(barrier_reach(&g, 1.5, [3.0, 0.0, 1.0]) > base);
    }

    #[test]
    fn rows_with_a_known_distance_are_the_same_rows() {
        let d = [
            Vector3::new(0.3, -0.1, 0.2),
            Vector3::new(-1.0, 0.5, 0.1),
            Vector3::new(0.2, 0.0, -3.0),
            Vector3::new(4.0, 1.0, 0.5),
        ];
        let dist = d[0].norm();
        assert_eq!(
            limited_row(&d, 0.4, &gains(), 500.0),
            limited_row_at(&d, dist, 0.4, &gains(), 500.0)
        );
        assert_eq!(
            separation_row(&d, 0.4, &gains()),
            separation_row_at(&d, dist, 0.4, &gains())
        );
    }
}
