//! The flight envelope as rows of eq. 12.
//!
//! With `F = m s − f_ut` (the top rows of eq. 20) the closed-form `B⁻¹` of the quadrotor model gives
//! `f̈_t = z_B·F`, `τ1 = −Ix (y_B·F)/f_t`, `τ2 = Iy (x_B·F)/f_t`. With eq. 16
//! (`ṗ = τ1/Ix + (Iy − Iz) q r/Ix`, `q̇ = τ2/Iy + (Iz − Ix) p r/Iy`) every limit below is affine in
//! drone i's snap `s`, i.e. a row `a·s ≥ b` on its three snap columns:
//!
//! * **thrust** `f_min ≤ f_t ≤ f_max`, second order (`h″ + k1 h′ + k0 h ≥ 0`):
//!   upper `a = −m z_B`, `b = −z_B·f_ut + k1 ḟ_t − k0 (f_max − f_t)`;
//!   lower `a = m z_B`,  `b = z_B·f_ut − k1 ḟ_t − k0 (f_t − f_min)`;
//! * **tilt** `c = z_B·e3 ≥ cos θ_max`, second order, with `x3 = x_B·e3`, `y3 = y_B·e3`:
//!   `c′ = q x3 − p y3`, `c″ = (e3 − c z_B)·F/f_t + G_c + r (p x3 + q y3) − (p² + q²) c`,
//!   `G_c = −x3 (Ix − Iz) p r/Iy + y3 (Iz − Iy) q r/Ix`; row `a = m (e3 − c z_B)/f_t`,
//!   `b = (e3 − c z_B)·f_ut/f_t − G_c − r (p x3 + q y3) + (p² + q²) c − k1 c′ − k0 (c − cos θ_max)`.
//!   Near level flight `|a| → 0` (no authority), so the row is a candidate only above
//!   `θ_max − gate`;
//! * **roll/pitch rates** `|p|, |q| ≤ ω_max`, first order (`h′ + k_ω h ≥ 0`): with
//!   `ẇ = c_w·F/f_t + d_w` (`c_p = −y_B`, `d_p = (Iy − Iz) q r/Ix`; `c_q = x_B`,
//!   `d_q = (Iz − Ix) p r/Iy`): upper `a = −m c_w/f_t`, `b = −c_w·f_ut/f_t + d_w − k_ω (ω − w)`;
//!   lower `a = m c_w/f_t`, `b = c_w·f_ut/f_t − d_w − k_ω (w + ω)`.
//!
//! The tilt row and the p and q rows all lie in span(x_B, y_B): at most two of them may be on per
//! drone (three would make the drone's block rank deficient and fight), and not two nearly
//! collinear ones (tilting in pitch makes the tilt row parallel to the q rows); the law keeps the
//! tilt row first, then the most violated rate row that is independent enough.
//!
//! **Rate rows are off by default.** Measured on swap8-safe: with them (6 rad/s) the tracking-only
//! predictor switches them on at the start (the paper's gains ask for ~10³ rad/s²), an active
//! first-order row then *drives* the rate to its limit, and the swap ends with 12 rad/s peaks,
//! closest approach 1.6 m instead of 5.9 m; without them the peak rate is 1.2 rad/s. The tests check every row against finite differences of
//! thrust, tilt and rates along a simulated flight.

use nalgebra::Vector3;
use serde::Deserialize;

use crate::config::Config;
use crate::model::{Kinematics, Params};

use super::safe::{section, SafeConfigError};

/// `[envelope]` as written; defaults in brackets.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawEnvelope {
    /// Thrust limits in units of m g [[0.3, 2.0]]; `thrust = false` disables them.
    pub thrust_mg: Option<[f64; 2]>,
    pub thrust: Option<bool>,
    /// Tilt limit, degrees \[45\]; `tilt = false` disables it.
    pub tilt_max_deg: Option<f64>,
    pub tilt: Option<bool>,
    /// The tilt row is a candidate above `tilt_max_deg − tilt_gate_deg` \[15\].
    pub tilt_gate_deg: Option<f64>,
    /// Roll/pitch rate limit, rad/s \[none: no rate rows\]. One solve does not hold it (see the
    /// module docs); `rates = false` switches the rows off even when a limit is given.
    pub rate_max_rad_s: Option<f64>,
    pub rates: Option<bool>,
    /// (k0, k1) of the thrust rows \[\[100, 20\]\].
    pub thrust_gains: Option<[f64; 2]>,
    /// (k0, k1) of the tilt row \[\[100, 20\]\].
    pub tilt_gains: Option<[f64; 2]>,
    /// k_ω of the rate rows \[20\].
    pub rate_gain: Option<f64>,
    /// Weight over tracking: `α_e = control.alpha / priority` \[1e6\].
    pub priority: Option<f64>,
}

/// Validated `[envelope]`.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvelopeSettings {
    /// (min, max) thrust in units of m g.
    pub thrust_mg: Option<[f64; 2]>,
    /// θ_max (rad).
    pub tilt_max: Option<f64>,
    /// The tilt row is a candidate above θ_max − gate (rad).
    pub tilt_gate: f64,
    pub rate_max: Option<f64>,
    pub thrust_gains: [f64; 2],
    pub tilt_gains: [f64; 2],
    pub rate_gain: f64,
    pub priority: f64,
}

pub const DEFAULT_ENVELOPE_PRIORITY: f64 = 1e6;

impl EnvelopeSettings {
    /// The documented defaults (thrust [0.3, 2] m g, tilt 45°, no rate rows; `rates = true`
    /// alone means 6 rad/s).
    pub fn defaults() -> EnvelopeSettings {
        EnvelopeSettings {
            thrust_mg: Some([0.3, 2.0]),
            tilt_max: Some(45f64.to_radians()),
            tilt_gate: 15f64.to_radians(),
            rate_max: None,
            thrust_gains: [100.0, 20.0],
            tilt_gains: [100.0, 20.0],
            rate_gain: 20.0,
            priority: DEFAULT_ENVELOPE_PRIORITY,
        }
    }

    /// Parse and validate `config.raw.envelope`; `None` when the section is absent.
    pub fn from_config(c: &Config) -> Result<Option<EnvelopeSettings>, SafeConfigError> {
        let Some(v) = &c.raw.envelope else {
            return Ok(None);
        };
        let raw: RawEnvelope = section(c, "envelope", v)?;
        let err = |field: &str, message: String| SafeConfigError::Invalid {
            file: c.file.clone(),
            field: format!("envelope.{field}"),
            message,
        };
        let positive = |field: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(x)
            } else {
                Err(err(field, format!("must be a finite number > 0, got {x}")))
            }
        };
        let d = Self::defaults();
        let thrust_mg = if raw.thrust == Some(false) {
            None
        } else {
            let t = raw.thrust_mg.unwrap_or([0.3, 2.0]);
            if !(t[0].is_finite() && t[1].is_finite() && 0.0 < t[0] && t[0] < 1.0 && t[1] > 1.0) {
                return Err(err(
                    "thrust_mg",
                    format!("needs 0 < min < 1 < max (units of m g), got {t:?}"),
                ));
            }
            for v in &c.vehicles {
                let mg = v.physical.mass * v.physical.g;
                if t[1] * mg > v.physical.max_thrust_n * (1.0 + 1e-12) {
                    return Err(err(
                        "thrust_mg",
                        format!(
                            "max {} m g = {:.2} N exceeds vehicle `{}`'s max_thrust_n = {:.2} N",
                            t[1],
                            t[1] * mg,
                            v.name,
                            v.physical.max_thrust_n
                        ),
                    ));
                }
            }
            Some(t)
        };
        let tilt_max = if raw.tilt == Some(false) {
            None
        } else {
            let deg = raw.tilt_max_deg.unwrap_or(45.0);
            if !(deg.is_finite() && deg > 0.0 && deg < 90.0) {
                return Err(err(
                    "tilt_max_deg",
                    format!("must lie in (0, 90), got {deg}"),
                ));
            }
            Some(deg.to_radians())
        };
        let gate = raw.tilt_gate_deg.unwrap_or(15.0);
        if !(gate.is_finite() && gate >= 0.0) {
            return Err(err("tilt_gate_deg", format!("must be >= 0, got {gate}")));
        }
        let rate_max = match (raw.rates, raw.rate_max_rad_s) {
            (Some(false), _) => None,
            (_, Some(w)) => Some(positive("rate_max_rad_s", w)?),
            (Some(true), None) => Some(6.0),
            (None, None) => None,
        };
        let pair = |field: &str, v: Option<[f64; 2]>, dflt: [f64; 2]| -> Result<[f64; 2], _> {
            let k = v.unwrap_or(dflt);
            positive(&format!("{field}[0]"), k[0])?;
            positive(&format!("{field}[1]"), k[1])?;
            Ok(k)
        };
        Ok(Some(EnvelopeSettings {
            thrust_mg,
            tilt_max,
            tilt_gate: gate.to_radians(),
            rate_max,
            thrust_gains: pair("thrust_gains", raw.thrust_gains, d.thrust_gains)?,
            tilt_gains: pair("tilt_gains", raw.tilt_gains, d.tilt_gains)?,
            rate_gain: positive("rate_gain", raw.rate_gain.unwrap_or(d.rate_gain))?,
            priority: positive("priority", raw.priority.unwrap_or(d.priority))?,
        }))
    }
}

/// Which limit a row enforces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum EnvKind {
    ThrustMax = 0,
    ThrustMin = 1,
    Tilt = 2,
    RollMax = 3,
    RollMin = 4,
    PitchMax = 5,
    PitchMin = 6,
}

impl EnvKind {
    pub fn is_attitude(self) -> bool {
        !matches!(self, EnvKind::ThrustMax | EnvKind::ThrustMin)
    }
    pub fn is_rate(self) -> bool {
        matches!(
            self,
            EnvKind::RollMax | EnvKind::RollMin | EnvKind::PitchMax | EnvKind::PitchMin
        )
    }
    pub fn all() -> [EnvKind; 7] {
        use EnvKind::*;
        [
            ThrustMax, ThrustMin, Tilt, RollMax, RollMin, PitchMax, PitchMin,
        ]
    }
}

/// A row `a·s ≥ b` on one drone's snap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvRow {
    pub kind: EnvKind,
    pub a: Vector3<f64>,
    pub b: f64,
}

/// Thrust rows (upper, lower) for limits `[f_min, f_max]` in N.
pub fn thrust_rows(
    k: &Kinematics,
    par: &Params,
    f_ut: &Vector3<f64>,
    limits: [f64; 2],
    gains: [f64; 2],
) -> [EnvRow; 2] {
    let zb = k.axes[2];
    let [k0, k1] = gains;
    [
        EnvRow {
            kind: EnvKind::ThrustMax,
            a: -zb * par.mass,
            b: -zb.dot(f_ut) + k1 * k.ftd - k0 * (limits[1] - k.ft),
        },
        EnvRow {
            kind: EnvKind::ThrustMin,
            a: zb * par.mass,
            b: zb.dot(f_ut) - k1 * k.ftd - k0 * (k.ft - limits[0]),
        },
    ]
}

/// `c = z_B·e3` and `c′ = q x3 − p y3`.
pub fn tilt_cosine(k: &Kinematics) -> (f64, f64) {
    let [xb, yb, zb] = k.axes;
    (zb.z, k.w.y * xb.z - k.w.x * yb.z)
}

/// The tilt row (always built; the caller gates it).
pub fn tilt_row(
    k: &Kinematics,
    par: &Params,
    f_ut: &Vector3<f64>,
    tilt_max: f64,
    gains: [f64; 2],
) -> EnvRow {
    let [xb, yb, zb] = k.axes;
    let (ix, iy, iz) = (par.inertia.x, par.inertia.y, par.inertia.z);
    let (p, q, r) = (k.w.x, k.w.y, k.w.z);
    let (x3, y3) = (xb.z, yb.z);
    let (c, c1) = tilt_cosine(k);
    let perp = Vector3::z() - zb * c; // e3 − c z_B = x3 x_B + y3 y_B
    let g_c = -x3 * (ix - iz) * p * r / iy + y3 * (iz - iy) * q * r / ix;
    let [k0, k1] = gains;
    EnvRow {
        kind: EnvKind::Tilt,
        a: perp * (par.mass / k.ft),
        b: perp.dot(f_ut) / k.ft - g_c - r * (p * x3 + q * y3) + (p * p + q * q) * c
            - k1 * c1
            - k0 * (c - tilt_max.cos()),
    }
}

/// The four rate rows `p ≤ ω`, `p ≥ −ω`, `q ≤ ω`, `q ≥ −ω`.
pub fn rate_rows(
    k: &Kinematics,
    par: &Params,
    f_ut: &Vector3<f64>,
    omega: f64,
    k_w: f64,
) -> [EnvRow; 4] {
    let [xb, yb, _] = k.axes;
    let (ix, iy, iz) = (par.inertia.x, par.inertia.y, par.inertia.z);
    let (p, q, r) = (k.w.x, k.w.y, k.w.z);
    let mk = |w: f64, c: Vector3<f64>, d: f64, up: EnvKind, lo: EnvKind| {
        let cf = c.dot(f_ut) / k.ft;
        [
            EnvRow {
                kind: up,
                a: -c * (par.mass / k.ft),
                b: -cf + d - k_w * (omega - w),
            },
            EnvRow {
                kind: lo,
                a: c * (par.mass / k.ft),
                b: cf - d - k_w * (w + omega),
            },
        ]
    };
    let [a, b] = mk(
        p,
        -yb,
        (iy - iz) * q * r / ix,
        EnvKind::RollMax,
        EnvKind::RollMin,
    );
    let [c, d] = mk(
        q,
        xb,
        (iz - ix) * p * r / iy,
        EnvKind::PitchMax,
        EnvKind::PitchMin,
    );
    [a, b, c, d]
}

/// Margins of one drone to its limits: thrust (N, the nearer limit), tilt (rad), rates (rad/s).
/// NaN where a limit is off.
pub fn margins(k: &Kinematics, par: &Params, e: &EnvelopeSettings) -> [f64; 3] {
    let mg = par.mass * par.g;
    let thrust = e
        .thrust_mg
        .map_or(f64::NAN, |t| (k.ft - t[0] * mg).min(t[1] * mg - k.ft));
    let tilt = e
        .tilt_max
        .map_or(f64::NAN, |m| m - k.axes[2].z.clamp(-1.0, 1.0).acos());
    let rate = e
        .rate_max
        .map_or(f64::NAN, |w| w - k.w.x.abs().max(k.w.y.abs()));
    [thrust, tilt, rate]
}
