//! The swarm's flight plan around the leaders' trajectories: take-off from the spawn points to
//! the start points, the leaders' flight, the approach above the landing points.
//!
//! Each vehicle tracks its own [`Leader`] during take-off and approach (a smooth C⁴ transfer,
//! `Leader::goto`), and the configured leader in between.

use nalgebra::Vector3;

use crate::leader::{Leader, LeaderError, LeaderState};

/// Where the swarm is in its flight.
///
/// With `[mission] wait_for_gcs` the flight starts in [`Phase::Idle`]: MAV_CMD_COMPONENT_ARM_DISARM
/// leads through [`Phase::BringUp`] to [`Phase::Ready`], MAV_CMD_NAV_TAKEOFF (from either) to
/// [`Phase::Takeoff`] and then [`Phase::Mission`], which lasts until MAV_CMD_NAV_LAND.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// On the ground, disarmed, waiting for the GCS.
    Idle,
    /// Armed in OFFBOARD on the ground, waiting for MAV_CMD_NAV_TAKEOFF.
    Ready,
    /// Streaming setpoints, switching to OFFBOARD and arming.
    BringUp,
    /// Climbing to the start points since `t0`.
    Takeoff {
        t0: f64,
    },
    /// The leaders fly; their clock started at `t0`.
    Mission {
        t0: f64,
    },
    /// Descending to the landing approach points since `t0`.
    Approach {
        t0: f64,
    },
    /// NAV_LAND sent; waiting for landed + disarmed.
    Landing,
    Done,
}

impl Phase {
    pub fn name(&self) -> &'static str {
        match self {
            Phase::Idle => "idle",
            Phase::Ready => "ready",
            Phase::BringUp => "bring-up",
            Phase::Takeoff { .. } => "take-off",
            Phase::Mission { .. } => "mission",
            Phase::Approach { .. } => "approach",
            Phase::Landing => "landing",
            Phase::Done => "done",
        }
    }
}

/// A vehicle's own transfer trajectory (take-off, approach) or none (follow its leader).
#[derive(Debug, Clone)]
pub struct Transfer {
    pub leader: Leader,
    pub goal: Vector3<f64>,
    /// The transfer's clock is `t − offset` (the clock of the leader it joins).
    pub offset: f64,
}

impl Transfer {
    /// From rest at `from` (at time `t`) to rest at `goal`.
    pub fn from_rest(
        t: f64,
        from: Vector3<f64>,
        goal: Vector3<f64>,
        speed: f64,
        accel: f64,
    ) -> Result<Transfer, LeaderError> {
        if (goal - from).norm() < 1e-9 {
            return Ok(Transfer {
                leader: Leader::stationary(goal),
                goal,
                offset: 0.0,
            });
        }
        Ok(Transfer {
            leader: Leader::stationary(from).goto(t, goal, speed, accel)?,
            goal,
            offset: 0.0,
        })
    }

    /// From a moving leader (C⁴ join) to rest at `goal`; `offset` is the leader's clock offset
    /// (its time is `t − offset`).
    pub fn from_leader(
        now: &Leader,
        t: f64,
        offset: f64,
        goal: Vector3<f64>,
        speed: f64,
        accel: f64,
    ) -> Result<Transfer, LeaderError> {
        Ok(Transfer {
            leader: now.goto(t - offset, goal, speed, accel)?,
            goal,
            offset,
        })
    }

    pub fn eval(&self, t: f64) -> LeaderState {
        self.leader.eval(t - self.offset)
    }
}

/// Landing slots: each vehicle gets one of `slots` (the spawn points, known to be clear of each
/// other), nearest pairs first, so that a swarm that ended in a tight 3-D formation does not try
/// to land in one spot. Returns the slot index of every vehicle.
pub fn assign_slots(positions: &[Vector3<f64>], slots: &[Vector3<f64>]) -> Vec<usize> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::with_capacity(positions.len() * slots.len());
    for (i, p) in positions.iter().enumerate() {
        for (k, s) in slots.iter().enumerate() {
            let d = (p.xy() - s.xy()).norm();
            pairs.push((d, i, k));
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut out = vec![usize::MAX; positions.len()];
    let mut used = vec![false; slots.len()];
    for (_, i, k) in pairs {
        if out[i] == usize::MAX && !used[k] {
            out[i] = k;
            used[k] = true;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_are_distinct_and_nearest() {
        let slots: Vec<_> = (0..4)
            .map(|k| Vector3::new(3.0 * k as f64, 0.0, 0.0))
            .collect();
        // Swapped order, and two vehicles stacked above slot 1.
        let pos = vec![
            Vector3::new(9.1, 0.2, 5.0),
            Vector3::new(3.0, 0.0, 7.0),
            Vector3::new(3.2, 0.1, 5.0),
            Vector3::new(-0.4, 0.0, 5.0),
        ];
        let a = assign_slots(&pos, &slots);
        assert_eq!(a[0], 3);
        assert_eq!(a[3], 0);
        assert_eq!(
            a[1], 1,
            "the nearest of the stacked pair takes the slot below"
        );
        assert_eq!(a[2], 2, "the other gets the next free slot");
    }
}
