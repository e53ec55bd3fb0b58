//! Keep-right sidestep against deadlock.
//!
//! Stiff separation rows alone deadlock a swap: two drones whose goals lie beyond each other push
//! head-on until tracking and separation balance. The sidestep shifts each one's *tracking
//! target* sideways, equal and opposite, always to the same hand:
//!
//! * pair (i, j), `n = (p_i − p_j)/|p_i − p_j|`; i travels along `−n`, so its right is
//!   `(−n) × e3 = e3 × n`, j's right is `−(e3 × n)`;
//! * shift of i: `+ρ · π · w · v̂`, shift of j: the negative, where
//!   `v = side · (e3 × n + ψ(n_z) t)` (`t` the horizontal tie-break axis for vertical head-on
//!   pairs; ψ is odd and zero unless `|n_z| > 0.8`, so horizontal pairs are unaffected),
//!   `v̂ = v / max(|v|, 0.25)`;
//! * `w = 1 − smoothstep((d − d_safe)/(reach − d_safe))` (1 inside d_safe, 0 beyond `reach`);
//! * `π = smoothstep(min(−(ḡ_i − p_j)·n, (ḡ_j − p_i)·n) / d_safe)`: how far *both* goals lie
//!   on the far side of the other drone (0 when either does not need to pass);
//! * never for two drones that track the same leader (they do not pass each other).
//!
//! Every term is odd under swapping i and j, so the two shifts are exactly opposite; the sum of a
//! drone's shifts is capped at ρ. The shift changes the position target only (its derivatives
//! are taken as zero): it is a slowly varying set point, not a trajectory.

// `!(x > y)` is deliberate: it is true for NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::Vector3;
use serde::Deserialize;

use crate::config::Config;

use super::safe::SafeConfigError;

/// Which hand to pass on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Right,
    Left,
}

/// Tie-break axis for vertical head-on pairs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Vertical {
    /// The upper drone moves east, the lower west.
    East,
    /// The upper drone moves north, the lower south.
    North,
    /// No tie-break (vertical pairs get no sidestep).
    None,
}

/// `[collision.sidestep]` as written; defaults in brackets.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSidestep {
    /// [true].
    pub enabled: Option<bool>,
    /// ρ as a fraction of d_safe [0.5].
    pub size: Option<f64>,
    /// `"right"` or `"left"` ["right"].
    pub side: Option<Side>,
    /// `"east"`, `"north"` or `"none"` ["east"].
    pub vertical: Option<Vertical>,
    /// The sidestep starts below `reach · d_safe` [3.0]; must exceed 1.
    pub reach: Option<f64>,
}

/// Validated sidestep.
#[derive(Debug, Clone, PartialEq)]
pub struct SidestepSettings {
    /// ρ (m).
    pub rho: f64,
    /// +1 right, −1 left.
    pub side: f64,
    /// Tie-break axis (zero vector: none).
    pub tie: Vector3<f64>,
    /// Distance below which the sidestep acts (m).
    pub reach: f64,
    pub d_safe: f64,
}

impl SidestepSettings {
    pub fn from_raw(
        c: &Config,
        raw: Option<&RawSidestep>,
        d_safe: f64,
    ) -> Result<Option<SidestepSettings>, SafeConfigError> {
        let default = RawSidestep {
            enabled: None,
            size: None,
            side: None,
            vertical: None,
            reach: None,
        };
        let r = raw.unwrap_or(&default);
        if r.enabled == Some(false) {
            return Ok(None);
        }
        let err = |field: &str, message: String| SafeConfigError::Invalid {
            file: c.file.clone(),
            field: format!("collision.sidestep.{field}"),
            message,
        };
        let size = r.size.unwrap_or(0.5);
        if !(size.is_finite() && (0.0..=2.0).contains(&size)) {
            return Err(err("size", format!("must lie in [0, 2], got {size}")));
        }
        let reach = r.reach.unwrap_or(3.0);
        if !(reach.is_finite() && reach > 1.0) {
            return Err(err(
                "reach",
                format!("must be > 1 (times d_safe), got {reach}"),
            ));
        }
        Ok(Some(SidestepSettings {
            rho: size * d_safe,
            side: match r.side.unwrap_or(Side::Right) {
                Side::Right => 1.0,
                Side::Left => -1.0,
            },
            tie: match r.vertical.unwrap_or(Vertical::East) {
                Vertical::East => Vector3::x(),
                Vertical::North => Vector3::y(),
                Vertical::None => Vector3::zeros(),
            },
            reach: reach * d_safe,
            d_safe,
        }))
    }
}

/// `3x² − 2x³` on [0, 1], clamped outside.
fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Shift of drone i's target caused by drone j (j's shift is exactly the negative).
/// `p_*` are positions, `goal_*` the tracked leader positions.
pub fn pair_shift(
    s: &SidestepSettings,
    p_i: &Vector3<f64>,
    p_j: &Vector3<f64>,
    goal_i: &Vector3<f64>,
    goal_j: &Vector3<f64>,
) -> Vector3<f64> {
    let dp = p_i - p_j;
    let d = dp.norm();
    if !(d > 1e-9) || d >= s.reach {
        return Vector3::zeros();
    }
    let n = dp / d;
    let pass = (-(goal_i - p_j).dot(&n)).min((goal_j - p_i).dot(&n));
    let pi_w = smoothstep(pass / s.d_safe);
    if pi_w == 0.0 {
        return Vector3::zeros();
    }
    let w = 1.0 - smoothstep((d - s.d_safe) / (s.reach - s.d_safe));
    // ψ(n_z): odd, zero for |n_z| ≤ 0.8, ±1 at n_z = ±1.
    let psi = n.z.signum() * smoothstep((n.z.abs() - 0.8) / 0.2);
    let v = (Vector3::z().cross(&n) + s.tie * psi) * s.side;
    let vhat = v / v.norm().max(0.25);
    vhat * (s.rho * pi_w * w)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> SidestepSettings {
        SidestepSettings {
            rho: 3.0,
            side: 1.0,
            tie: Vector3::x(),
            reach: 18.0,
            d_safe: 6.0,
        }
    }

    #[test]
    fn head_on_pair_steps_right() {
        let s = settings();
        // i at +x flying to −x, j at −x flying to +x.
        let (pi, pj) = (Vector3::new(4.0, 0.0, 0.0), Vector3::new(-4.0, 0.0, 0.0));
        let (gi, gj) = (Vector3::new(-10.0, 0.0, 0.0), Vector3::new(10.0, 0.0, 0.0));
        let si = pair_shift(&s, &pi, &pj, &gi, &gj);
        // i heads −x; its right (ENU, z up) is +y.
        assert!(
            si.y > 0.0 && si.x.abs() < 1e-12 && si.z.abs() < 1e-12,
            "{si}"
        );
        // Goals on the near side: no shift.
        assert_eq!(
            pair_shift(&s, &pi, &pj, &Vector3::new(10.0, 0.0, 0.0), &gj),
            Vector3::zeros()
        );
        // Left hand flips it.
        let left = SidestepSettings { side: -1.0, ..s };
        assert!((pair_shift(&left, &pi, &pj, &gi, &gj) + si).norm() < 1e-15);
    }
}
