//! Transitions planned off the control tick: the take-off and the approach.
//!
//! The approach to the landing slots plans one C⁴ transition per vehicle (`Leader::goto` from a
//! moving leader: a duration search on a grid, a fraction of a ms each). Done inside one tick, a
//! 100-vehicle swarm stalled the loop for 0.74 s. Instead the tick that starts the approach
//! captures each vehicle's inputs in a [`PlanJob`] (cheap: clones of the leaders it joins
//! and the slot goals) and returns it as an action; the driver runs [`PlanJob::run`] on a
//! blocking thread and hands the [`Planned`] transfers back as an event, which the next tick picks
//! up. Meanwhile every vehicle keeps flying what it flew (its leader, or its own transfer), so
//! the loop keeps its deadlines. The take-off is planned the same way (one transition from rest
//! per vehicle, about 16 µs each): the vehicles hold where they are until its join time.
//!
//! Each transition joins what the vehicle flies C⁴ at a join time a little ahead,
//! [`PlanJob::t`] = decision time + [`plan_ahead_s`], and the vehicle switches to it at the
//! first tick at or after that time: following its trajectory until then, it is where the
//! transition starts. A plan that comes back more than [`LATE_S`] after its join time is
//! planned again from the same inputs, twice as far ahead, rather than switched to late (the
//! two agree in position and four derivatives at the join, so they part as O(Δt⁵): 1 mm after
//! 0.25 s on the 100-vehicle show, 0.3 m after 0.75 s).

use nalgebra::Vector3;

use crate::leader::Leader;
use crate::service::mission::Transfer;

/// How far past its join time a plan may still be switched to (s).
pub(super) const LATE_S: f64 = 0.05;

/// How far ahead of the decision the transitions of `n` vehicles join (s): about 15 ms per
/// vehicle (an approach transition costs about 0.2 ms on an idle core, a take-off far less:
/// the margin covers a loaded host), at least 0.2 s.
pub(super) fn plan_ahead_s(n: usize) -> f64 {
    (0.015 * n as f64).max(0.2)
}

/// Where a transition starts.
#[derive(Debug, Clone)]
pub(super) enum Start {
    /// From what the vehicle flies (its leader, or its own transfer's), on a clock `offset`
    /// behind the run clock (its time is `t − offset`): a C⁴ join.
    Flying { leader: Leader, offset: f64 },
    /// From rest at a point (a take-off from where the vehicle holds).
    Rest(Vector3<f64>),
}

/// One vehicle's transition, not yet planned.
#[derive(Debug, Clone)]
pub(super) struct PlanItem {
    /// Index of the vehicle.
    pub vehicle: usize,
    /// Its name, for errors.
    pub name: String,
    pub start: Start,
    pub goal: Vector3<f64>,
}

/// Every vehicle's transition (the take-off, or the approach), joining at run time `t`.
#[derive(Debug, Clone)]
pub(super) struct PlanJob {
    /// Which plan this is: a later plan, or an interrupt, makes an older one stale.
    pub id: u64,
    /// The join time (run clock, s).
    pub t: f64,
    /// How far ahead of its decision it joins (s).
    pub ahead: f64,
    pub speed: f64,
    pub accel: f64,
    pub items: Vec<PlanItem>,
}

/// The result of a [`PlanJob`]: every vehicle's transfer, or what failed as
/// `(vehicle or task, message)`.
#[derive(Debug)]
pub(super) struct Planned {
    pub id: u64,
    pub transfers: Result<Vec<(usize, Transfer)>, (String, String)>,
}

impl Planned {
    /// The planning task itself failed (it panicked or was cancelled).
    pub fn failed(id: u64, e: &dyn std::fmt::Display) -> Planned {
        Planned {
            id,
            transfers: Err(("transition planning".into(), format!("task failed: {e}"))),
        }
    }
}

impl PlanJob {
    /// Plan every transition (the costly part: off the control tick).
    pub fn run(self) -> Planned {
        let (t, speed, accel) = (self.t, self.speed, self.accel);
        let transfers = self
            .items
            .into_iter()
            .map(|it| {
                let tr = match &it.start {
                    Start::Flying { leader, offset } => {
                        Transfer::from_leader(leader, t, *offset, it.goal, speed, accel)
                    }
                    Start::Rest(p) => Transfer::from_rest(t, *p, it.goal, speed, accel),
                };
                tr.map(|tr| (it.vehicle, tr))
                    .map_err(|e| (it.name, e.to_string()))
            })
            .collect();
        Planned {
            id: self.id,
            transfers,
        }
    }
}

/// The transitions being planned: their job (kept to plan again if it comes back late), the
/// mission clock the vehicles that follow their leader keep following until the switch (none
/// for a take-off), and the transfers once they are back.
#[derive(Debug)]
pub(super) struct PendingPlan {
    pub job: PlanJob,
    pub mission_t0: Option<f64>,
    pub ready: Option<Vec<(usize, Transfer)>>,
}
