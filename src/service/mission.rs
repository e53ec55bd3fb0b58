//! The swarm's flight plan around the leaders' trajectories: take-off from the spawn points to
//! the start points, the leaders' flight, the approach above the landing points.
//!
//! Each vehicle tracks its own [`Leader`] during take-off and approach (a smooth C⁴ transfer,
//! `Leader::goto`), and the configured leader in between.

use nalgebra::Vector3;

use crate::leader::{Leader, LeaderError, LeaderState};

/// Where the swarm is in its flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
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
