//! The collision active set of the paper (§III-B/C, eq. 23-26).
//!
//! A pair {i, j} is active when its centres are inside the cuboid of edge lengths `r`, i.e.
//! `|Δp_a| < r_a` in **all three** components; then all three components are active, each on the
//! branch given by the sign of `Δp_a = p_i,a − p_j,a`: stabilized towards `+r_a` if `Δp_a ≥ 0`
//! (the lower branch, eq. 25) and towards `−r_a` if `Δp_a < 0` (the upper branch, eq. 24).
//! The set is recomputed from scratch every tick.

use nalgebra::Vector3;

use crate::ggplc::Baumgarte;
use crate::model::Kinematics;

/// Target of the stabilized collision constraint on one axis (eq. 26): `+r` if `Δp ≥ 0`, else `−r`.
pub fn branch_target(dp: f64, r: f64) -> f64 {
    if dp >= 0.0 {
        r
    } else {
        -r
    }
}

/// The paper's activation rule for one pair.
pub fn cuboid_active(dp: &Vector3<f64>, r: &Vector3<f64>) -> bool {
    dp.x.abs() < r.x && dp.y.abs() < r.y && dp.z.abs() < r.z
}

/// The active set's rows over the candidate pairs (eq. 23-26): every active pair is pushed to
/// `pairs`, and for each of its three axes `emit(i, j, axis, b̂)` receives the right-hand side
/// stabilized by `gains` towards the pair's branch. Paper mode and safe mode's cuboid model
/// build their rows from it.
pub fn cuboid_rows(
    candidates: &[(u32, u32)],
    positions: &[Vector3<f64>],
    drones: &[Kinematics],
    r: &Vector3<f64>,
    gains: &Baumgarte,
    pairs: &mut Vec<(u32, u32)>,
    mut emit: impl FnMut(u32, u32, usize, f64),
) {
    for &(i, j) in candidates {
        // The test reads the packed positions (24 bytes a drone, not the 208 of its
        // kinematics): most candidates are not active.
        let dp = positions[i as usize] - positions[j as usize];
        if !cuboid_active(&dp, r) {
            continue;
        }
        let (di, dj) = (&drones[i as usize], &drones[j as usize]);
        pairs.push((i, j));
        let (dv, da, dj3) = (di.v - dj.v, di.a - dj.a, di.j - dj.j);
        for a in 0..3 {
            let c = branch_target(dp[a], r[a]);
            emit(i, j, a, gains.stabilized([dp[a], dv[a], da[a], dj3[a]], c));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_made_pairs() {
        let r = Vector3::new(2.0, 2.0, 2.0);
        assert!(cuboid_active(&Vector3::new(1.9, -1.9, 0.0), &r));
        assert!(
            !cuboid_active(&Vector3::new(2.0, 0.0, 0.0), &r),
            "on the boundary: inactive"
        );
        assert!(
            !cuboid_active(&Vector3::new(0.1, 0.1, -2.5), &r),
            "outside in one axis only"
        );
        assert_eq!(branch_target(0.0, 2.0), 2.0, "Δp = 0 goes to +r");
        assert_eq!(branch_target(-1e-12, 2.0), -2.0);
        assert_eq!(branch_target(1.0, 2.0), 2.0);
    }
}
