//! Pre-flight check of the leader plans against what safe mode can brake.
//!
//! Safe mode keeps two drones apart with the separation row of [`super::collision`]: once on,
//! the squared distance `h = |Δp|² − d_safe²` follows at least the zero-input response of the
//! fourth-order Baumgarte dynamics (gains β of `[collision]`), started where the row switches on
//! ([`super::collision::barrier_reach`]: the pair closing at speed `v`). That response brakes
//! the pair to rest at `d_safe` without crossing it; the relative deceleration it asks for
//! grows with `v` (about `0.5 v` per second with the show gains `ω = 3, 3.5`). The envelope gives
//! each drone a braking acceleration ([`braking_accel`]); when the response asks for more than
//! that, the envelope rows (which rank above separation) win and the pair comes closer than
//! `d_safe`. So a plan is refused at load when
//! * two drones of different leaders can close faster than the barrier can brake inside the
//!   envelope: for leader `k` the closing speed is its peak speed plus the fastest other
//!   leader's (head on), or
//! * a leader accelerates harder than the envelope lets a drone follow.
//!
//! Drones sharing one leader fly in formation: their closing speed does not follow from the
//! plan, and a single-leader swarm is not checked (the paper's spiral asks 19.9 m/s² at its
//! start, which its formation lags behind without any pair closing). Hold leaders (resolved at run time) are not
//! checked either.

use crate::config::{Config, Trajectory};
use crate::ggplc::Baumgarte;
use crate::leader::Leader;

use super::envelope::EnvelopeSettings;
use super::safe::SafeConfigError;

/// Braking acceleration (m/s²) a drone has in any direction inside the envelope: horizontally
/// `g tan θ` at the tilt that still holds altitude (`θ ≤ θ_max`, `f_t cos θ = m g` within the
/// thrust limit), vertically `g (f_max/mg − 1)` (braking a descent) and `g (1 − f_min/mg)`
/// (braking a climb); the smallest of the three. `None` without any envelope limit.
pub fn braking_accel(env: &EnvelopeSettings, g: f64) -> Option<f64> {
    let (lo, hi) = match env.thrust_mg {
        Some([lo, hi]) => (lo, hi),
        None => (0.0, f64::INFINITY),
    };
    let hold_tilt = if hi > 1.0 { (1.0 / hi).acos() } else { 0.0 };
    let tilt = env.tilt_max.map_or(hold_tilt, |t| t.min(hold_tilt));
    let a = (g * tilt.tan()).min(g * (hi - 1.0)).min(g * (1.0 - lo));
    (a.is_finite() && (env.thrust_mg.is_some() || env.tilt_max.is_some())).then_some(a.max(0.0))
}

/// What the barrier's zero-input response asks of a pair ([`barrier_response`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarrierResponse {
    /// Peak relative deceleration along the line of centres (m/s²).
    pub peak_decel: f64,
    /// Smallest `h = D² − d_safe²` on the way (≥ 0 up to round-off: it does not cross `d_safe`).
    pub h_min: f64,
    /// Peak relative snap `|D⁗|` (m/s⁴): what the separation row asks, against `max_snap`.
    pub peak_snap: f64,
}

/// Peak relative deceleration (m/s²) along the barrier's zero-input response for a pair that
/// switches on closing at `v` m/s (its cruise switch-on distance, no margin), and the smallest
/// `h` on the way (≥ 0 up to round-off: the response does not cross `d_safe`).
pub fn barrier_peak_decel(gains: &Baumgarte, d_safe: f64, v: f64) -> (f64, f64) {
    let r = barrier_response(gains, d_safe, v);
    (r.peak_decel, r.h_min)
}

/// The barrier's zero-input response for a pair that switches on closing head on at `v` m/s
/// (its cruise switch-on distance, no margin): peak deceleration, smallest `h`, peak snap.
pub fn barrier_response(gains: &Baumgarte, d_safe: f64, v: f64) -> BarrierResponse {
    let [b0, b1, b2, b3] = gains.beta;
    let d = super::collision::barrier_reach(gains, d_safe, [v, 0.0, 0.0])
        / super::collision::REACH_MARGIN;
    // State (h, h', h'', h''') in cruise at distance d.
    let mut x = [d * d - d_safe * d_safe, -2.0 * d * v, 2.0 * v * v, 0.0];
    let f = |x: &[f64; 4]| {
        [
            x[1],
            x[2],
            x[3],
            -b3 * x[3] - b2 * x[2] - b1 * x[1] - b0 * x[0],
        ]
    };
    // RK4 over 12 time constants of the slowest-looking part (β1/β0 = Σ 1/pole).
    let horizon = 12.0 * b1 / b0;
    let steps = 4000;
    let dt = horizon / steps as f64;
    let (mut peak, mut h_min, mut snap) = (0.0f64, x[0], 0.0f64);
    for _ in 0..steps {
        let add = |x: &[f64; 4], k: &[f64; 4], s: f64| std::array::from_fn(|i| x[i] + s * k[i]);
        let k1 = f(&x);
        let k2 = f(&add(&x, &k1, dt / 2.0));
        let k3 = f(&add(&x, &k2, dt / 2.0));
        let k4 = f(&add(&x, &k3, dt));
        x = std::array::from_fn(|i| x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        // D = √(h + d²): D' = h'/(2D), D'' = (h'' − 2D'²)/(2D).
        let dist = (x[0] + d_safe * d_safe).max(1e-12).sqrt();
        let d1 = x[1] / (2.0 * dist);
        let d2 = (x[2] - 2.0 * d1 * d1) / (2.0 * dist);
        // h‴ = 6 D′D″ + 2 D D‴, h⁗ = 6 D″² + 8 D′D‴ + 2 D D⁗ (head on: D⁗ is the relative snap).
        let d3 = (x[3] - 6.0 * d1 * d2) / (2.0 * dist);
        let d4 = (f(&x)[3] - 6.0 * d2 * d2 - 8.0 * d1 * d3) / (2.0 * dist);
        peak = peak.max(d2.abs());
        snap = snap.max(d4.abs());
        h_min = h_min.min(x[0]);
    }
    BarrierResponse {
        peak_decel: peak,
        h_min,
        peak_snap: snap,
    }
}

/// Largest closing speed (m/s) whose barrier braking fits in `a_brake` (bisection on the
/// nearly linear [`barrier_peak_decel`]).
pub fn max_closing_speed(gains: &Baumgarte, d_safe: f64, a_brake: f64) -> f64 {
    largest_fitting(|v| barrier_peak_decel(gains, d_safe, v).0 <= a_brake)
}

/// Largest closing speed (m/s) whose barrier response asks at most `max_snap` m/s⁴ (the cap of
/// the separation row's demand).
pub fn max_closing_speed_for_snap(gains: &Baumgarte, d_safe: f64, max_snap: f64) -> f64 {
    largest_fitting(|v| barrier_response(gains, d_safe, v).peak_snap <= max_snap)
}

/// The largest `v ≥ 0` with `fits(v)`, for a predicate that holds below some speed (bisection).
fn largest_fitting(fits: impl Fn(f64) -> bool) -> f64 {
    let mut hi = 1.0;
    while fits(hi) && hi < 1e4 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if fits(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// Refuse leader plans the barrier cannot brake inside the envelope (module docs).
pub fn check_plans(
    c: &Config,
    gains: &Baumgarte,
    d_safe: f64,
    max_snap: f64,
    env: &EnvelopeSettings,
) -> Result<(), SafeConfigError> {
    let g = c.vehicles.first().map_or(9.81, |v| v.physical.g);
    let Some(a_brake) = braking_accel(env, g) else {
        return Ok(());
    };
    // Peak speed and acceleration of every checked leader (sampled: 20 per second).
    let peaks: Vec<Option<(f64, f64)>> = c
        .leaders
        .iter()
        .map(|l| {
            if matches!(l.trajectory, Trajectory::Hold) {
                return None;
            }
            let leader = Leader::from_config(l).ok()?;
            let t1 = leader.end_time().max(0.0) + l.start_s.max(0.0);
            Some(leader.peaks(0.0, t1, (20.0 * t1).ceil() as usize + 1))
        })
        .collect();
    let field = |k: usize, key: &str| {
        format!(
            "leader[{k}] ({}).trajectory.{key}",
            c.leaders[k].name.as_str()
        )
    };
    let err = |field: String, message: String| SafeConfigError::Invalid {
        file: c.file.clone(),
        field,
        message,
    };
    if c.leaders.len() < 2 {
        return Ok(());
    }
    for (k, p) in peaks.iter().enumerate() {
        if let Some((_, a)) = p.filter(|(_, a)| *a > a_brake) {
            return Err(err(
                field(k, "accel"),
                format!(
                    "the plan accelerates at {a:.2} m/s², more than the {a_brake:.2} m/s² the \
                     envelope lets a drone follow"
                ),
            ));
        }
    }
    let v_env = max_closing_speed(gains, d_safe, a_brake);
    let v_snap = max_closing_speed_for_snap(gains, d_safe, max_snap);
    let v_max = v_env.min(v_snap);
    let limit = if v_snap < v_env {
        format!("with its demand capped at [collision] max_snap = {max_snap} m/s⁴")
    } else {
        format!("inside the envelope ({a_brake:.2} m/s² braking)")
    };
    for (k, p) in peaks.iter().enumerate() {
        let Some((v, _)) = p else { continue };
        let other = peaks
            .iter()
            .enumerate()
            .filter(|(m, _)| *m != k)
            .filter_map(|(_, q)| q.map(|q| q.0))
            .fold(0.0, f64::max);
        if v + other > v_max * (1.0 + 1e-9) {
            return Err(err(
                field(k, "speed"),
                format!(
                    "peak speed {v:.2} m/s: with the fastest other leader ({other:.2} m/s) drones \
                     close at {:.2} m/s, but the separation barrier brakes pairs closing at most \
                     {v_max:.2} m/s {limit}; slow the plans to at most {:.2} m/s each, or raise \
                     [envelope] tilt/thrust limits (or max_snap)",
                    v + other,
                    v_max / 2.0
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn show_gains() -> Baumgarte {
        Baumgarte::from_pairs([3.0, 3.5], [1.0, 1.0])
    }

    #[test]
    fn braking_accel_of_the_show_envelope() {
        let env = EnvelopeSettings {
            tilt_max: Some(35f64.to_radians()),
            ..EnvelopeSettings::defaults()
        };
        let a = braking_accel(&env, 9.81).unwrap();
        // Braking a climb binds: (1 − 0.3) g = 6.867, just below g tan 35° = 6.869 (thrust
        // 2 m g would allow 60° of tilt; braking a descent 1 g).
        assert!((a - 0.7 * 9.81).abs() < 1e-12, "{a}");
        assert!(9.81 * 35f64.to_radians().tan() > a);
    }

    #[test]
    fn barrier_response_stops_outside_d_safe_and_scales_with_speed() {
        let (p3, h3) = barrier_peak_decel(&show_gains(), 1.5, 3.0);
        let (p6, h6) = barrier_peak_decel(&show_gains(), 1.5, 6.0);
        assert!(h3 > -1e-6 && h6 > -1e-6, "{h3} {h6}");
        assert!(p6 > 1.5 * p3 && p6 < 2.5 * p3, "{p3} {p6}");
        let v = max_closing_speed(&show_gains(), 1.5, 6.87);
        assert!((barrier_peak_decel(&show_gains(), 1.5, v).0 - 6.87).abs() < 1e-3);
        // 5 m/s plans (10 m/s closing) fit the 35° envelope, 8 m/s ones do not.
        assert!(v > 10.0 && v < 16.0, "{v}");
    }

    #[test]
    fn the_snap_cap_limits_the_closing_speed() {
        // The show gains ask 7.9 m/s⁴ at 3 m/s closing, 22.6 at 10 and 31.3 at 14: the default
        // cap (500) never binds; a cap of 15 m/s⁴ allows a little over 6 m/s.
        let r = |v| barrier_response(&show_gains(), 1.5, v).peak_snap;
        assert!(r(3.0) < r(10.0) && r(10.0) < r(14.0) && r(14.0) < 40.0);
        let v = max_closing_speed_for_snap(&show_gains(), 1.5, 15.0);
        assert!((r(v) - 15.0).abs() < 1e-3 && v > 6.0 && v < 7.0, "{v}");
        assert!(max_closing_speed_for_snap(&show_gains(), 1.5, 500.0) > 100.0);
    }
}
