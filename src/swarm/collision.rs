//! Safe-mode separation: Euclidean sphere rows with one-sided activation (issue 7).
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
//! It couples the three axes of the two drones (the per-axis split of DESIGN.md §5 no longer
//! holds) but keeps eq. 12 sparse and SPD.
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
    /// Braking time, s [1.0]: a pair closing at speed `v` is also a candidate while
    /// `|Δp| < d_safe + braking_time_s · v` (fast pairs must start braking earlier than `d_act`).
    /// 0 switches it off.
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
    /// solved once more — at most two solves per tick. `false` keeps strictly one solve.
    pub release_pulling: Option<bool>,
    /// Keep-right sidestep against deadlock [on, see `sidestep`].
    pub sidestep: Option<RawSidestep>,
}

/// Validated `[collision]`.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionSettings {
    pub model: CollisionModel,
    pub d_safe: f64,
    pub d_act: f64,
    /// Braking time (s) of the speed-dependent candidate distance.
    pub braking_time: f64,
    /// `α_c / α_t = 1 / priority`.
    pub priority: f64,
    pub gains: Baumgarte,
    /// Cap on the separation rows' `b` (m/s⁴).
    pub max_snap: f64,
    /// Contact hysteresis (m/s⁴), see [`RawCollision::contact_hysteresis`].
    pub contact_hysteresis: f64,
    /// See [`RawCollision::release_pulling`].
    pub release_pulling: bool,
    pub sidestep: Option<SidestepSettings>,
}

/// Default `priority` of the collision rows (weight 10³ over tracking, as in the study).
pub const DEFAULT_COLLISION_PRIORITY: f64 = 1e3;

/// Default cap on a separation row's `b` (m/s⁴).
pub const DEFAULT_MAX_SNAP: f64 = 500.0;

/// Default contact hysteresis (m/s⁴).
pub const DEFAULT_CONTACT_HYSTERESIS: f64 = 5.0;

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
        let braking_time = raw.braking_time_s.unwrap_or(1.0);
        if !(braking_time.is_finite() && braking_time >= 0.0) {
            return Err(err(
                "braking_time_s",
                format!("must be a finite number >= 0, got {braking_time}"),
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
    /// closes fast (`d_safe + braking_time · closing speed`).
    pub fn candidate_distance(&self, d: &[Vector3<f64>; 4]) -> f64 {
        self.candidate_distance_at(&d[0], &d[1], d[0].norm())
    }

    /// [`candidate_distance`](Self::candidate_distance) of `(Δp, Δv)` with `dist = |Δp|`
    /// already known (`Δp.norm()`, bit for bit).
    #[inline]
    fn candidate_distance_at(&self, dp: &Vector3<f64>, dv: &Vector3<f64>, dist: f64) -> f64 {
        let closing = if dist > 0.0 {
            (-dp.dot(dv) / dist).max(0.0)
        } else {
            0.0
        };
        self.d_act.max(self.d_safe + self.braking_time * closing)
    }

    /// The candidate test `!(|Δp| >= candidate_distance)` for the relative position and
    /// velocity, with `|Δp|` computed once: `Some(|Δp|)` for a candidate (a NaN distance is
    /// one). Measured: an early rejection of far pairs on `|Δp|²` before the square root made
    /// the law's candidate loop slower (one more unpredictable branch), so there is none.
    #[inline]
    pub(crate) fn candidate(&self, dp: &Vector3<f64>, dv: &Vector3<f64>) -> Option<f64> {
        let dist = dp.norm();
        (!(dist >= self.candidate_distance_at(dp, dv, dist))).then_some(dist)
    }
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
            braking_time: 1.0,
            priority: 1e3,
            gains: gains(),
            max_snap: DEFAULT_MAX_SNAP,
            contact_hysteresis: DEFAULT_CONTACT_HYSTERESIS,
            release_pulling: true,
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
            let fast = col.candidate(&dp, &dv);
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
        assert!(col.candidate(&nan, &z).is_some(), "as `!(NaN >= x)`");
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
