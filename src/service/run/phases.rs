//! The phase machine: bring-up → take-off → mission → approach → landing → done, each step a
//! function of the state and the run clock; plus the transfers and re-plans it starts.

use mavlink::dialects::common::{
    MavFrame, MavMessage, MavSeverity, PositionTargetTypemask, MISSION_CURRENT_DATA,
    MISSION_ITEM_REACHED_DATA, POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::Vector3;
use tracing::{info, warn};

use super::actions::Action;
use super::plan::{plan_ahead_s, PendingPlan, PlanItem, PlanJob, Planned, Start, LATE_S};
use super::state::{Control, Status, Vehicle};
use super::ServiceError;
use crate::leader::Leader;
use crate::link::{MavCmd, MavResult};
use crate::model::frames;
use crate::service::mission::{assign_slots, Phase, Transfer};
use crate::service::settings::Gcs;

/// How long a vehicle may take to reach its landing slot after its approach trajectory ended.
const APPROACH_GRACE_S: f64 = 8.0;

/// How long past the planned arrival a waypoint may take to be reached before moving on.
const WAYPOINT_GRACE_S: f64 = 15.0;

/// Bring-up starts this long after the loop (setpoints stream first, as PX4 requires).
const BRING_UP_AFTER_S: f64 = 1.2;

fn transfer_error(v: &Vehicle) -> impl FnOnce(crate::leader::LeaderError) -> ServiceError + '_ {
    move |e| ServiceError::Leader(v.cfg.name.clone(), e.to_string())
}

impl Control {
    /// One step of the phase machine at run time `t`.
    pub(super) fn advance_phase(&mut self, t: f64) -> Result<(), ServiceError> {
        match self.phase {
            Phase::Idle | Phase::Ready | Phase::Done => {}
            Phase::BringUp => self.bring_up(t)?,
            Phase::Takeoff { t0 } => self.takeoff(t, t0)?,
            Phase::Mission { t0 } => {
                self.run_missions(t, t0);
                let m = &self.settings.mission;
                if !m.wait_for_gcs && m.land && t - t0 >= self.duration {
                    info!(t_s = t, "mission over: approach to the landing slots");
                    self.start_approach(t, t0)?;
                    self.phase = Phase::Approach { t0: t };
                }
            }
            Phase::Approach { .. } => self.approach(t),
            Phase::Landing => self.landing(t),
        }
        if self.phase.name() != self.last_phase {
            self.last_phase = self.phase.name();
            let text = format!("swarm: {}", self.last_phase);
            self.out.say(MavSeverity::MAV_SEVERITY_INFO, text);
        }
        Ok(())
    }

    fn bring_up(&mut self, t: f64) -> Result<(), ServiceError> {
        if !self.bring_up_started && t > BRING_UP_AFTER_S && self.aborting == 0 {
            self.bring_up_started = true;
            for i in 0..self.vehicles.len() {
                self.out.push(Action::BringUp(i));
            }
        }
        if self.brought_up < self.vehicles.len() {
            return Ok(());
        }
        if self.pending.arm {
            self.pending.arm = false;
            let cmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
            self.out.ack(cmd, MavResult::MAV_RESULT_ACCEPTED);
        }
        if self.settings.mission.wait_for_gcs && self.takeoff_height.is_none() {
            info!("all vehicles armed in OFFBOARD: waiting for take-off");
            self.phase = Phase::Ready;
        } else {
            info!("all vehicles armed in OFFBOARD: take-off");
            self.start_takeoff(t)?;
            self.phase = Phase::Takeoff { t0: t };
        }
        Ok(())
    }

    fn takeoff(&mut self, t: f64, t0: f64) -> Result<(), ServiceError> {
        if self.pending_plan(t) {
            return Ok(()); // the vehicles hold where they are until the switch
        }
        let m = &self.settings.mission;
        let flying = || {
            self.vehicles
                .iter()
                .filter(|v| v.status == Status::Controlled)
                .map(|v| (v, v.transfer.as_ref().expect("take-off sets a transfer")))
        };
        let planned = |tr: &Transfer| (tr.eval(t).p[0] - tr.goal).norm() < 1e-3;
        let arrived = flying()
            .all(|(v, tr)| planned(tr) && (v.last_p - tr.goal).norm() < m.start_tolerance_m);
        if flying().all(|(_, tr)| planned(tr)) && self.transfers_done_at.is_none() {
            self.transfers_done_at = Some(t);
        }
        let late = self
            .transfers_done_at
            .is_some_and(|t1| t - t1 > m.start_timeout_s);
        if late && !arrived {
            warn!(
                t_s = t,
                t_takeoff = t - t0,
                "not every vehicle reached its start point: starting anyway"
            );
        }
        if arrived || late {
            self.start_mission(t)?;
        }
        Ok(())
    }

    /// At the start points: the leaders start.
    fn start_mission(&mut self, t: f64) -> Result<(), ServiceError> {
        info!(t_s = t, "at the start points: the leaders start");
        let wait_for_gcs = self.settings.mission.wait_for_gcs;
        // A leader flown by one vehicle that holds (a hold leader, or every leader under GCS
        // control) becomes a stationary leader at that vehicle's point, so the GCS can re-plan
        // it; a hold leader shared by several vehicles keeps one hold per vehicle.
        for (k, l) in self.leaders.iter_mut().enumerate() {
            let mine: Vec<&Vehicle> = self.vehicles.iter().filter(|v| v.cfg.leader == k).collect();
            if mine.len() == 1 && (wait_for_gcs || self.hold_leader[k]) {
                let v = mine[0];
                let p = match (&v.transfer, wait_for_gcs) {
                    (Some(tr), true) => tr.goal,
                    _ => v.last_p,
                };
                *l = Leader::stationary(p).with_name(self.cfg.leaders[k].name.clone());
            }
        }
        let shared: Vec<bool> = (0..self.leaders.len())
            .map(|k| self.hold_leader[k] && self.vehicles_of(k) > 1)
            .collect();
        for v in self.vehicles.iter_mut() {
            v.transfer = None;
            if shared[v.cfg.leader] {
                let tr = Transfer::from_rest(t, v.last_p, v.last_p, 1.0, 1.0);
                v.transfer = Some(tr.map_err(transfer_error(v))?);
            }
        }
        if self.pending.takeoff {
            self.pending.takeoff = false;
            let cmd = MavCmd::MAV_CMD_NAV_TAKEOFF;
            self.out.ack(cmd, MavResult::MAV_RESULT_ACCEPTED);
        }
        self.phase = Phase::Mission { t0: t };
        self.mission_started_at = Some(t);
        Ok(())
    }

    fn vehicles_of(&self, k: usize) -> usize {
        self.cfg.vehicles.iter().filter(|w| w.leader == k).count()
    }

    fn approach(&mut self, t: f64) {
        if self.pending_plan(t) {
            return; // the vehicles fly on as they flew until the switch
        }
        for i in 0..self.vehicles.len() {
            let v = &mut self.vehicles[i];
            if v.status != Status::Controlled {
                continue;
            }
            let tr = v.transfer.as_ref().expect("approach sets a transfer");
            let planned = (tr.eval(t).p[0] - tr.goal).norm() < 1e-3;
            let there = (v.last_p - tr.goal).norm() < 0.3;
            if planned && v.approach_done_at.is_none() {
                v.approach_done_at = Some(t);
            }
            if planned && there {
                self.land(i, "approach reached");
            } else if v
                .approach_done_at
                .is_some_and(|t1| t - t1 > APPROACH_GRACE_S)
            {
                warn!(vehicle = %v.cfg.name, "landing slot not reached: landing where it is");
                self.land(i, "approach timeout");
            }
        }
        if self.flying() == 0 {
            self.phase = Phase::Landing;
            self.landing_since = Some(t);
        }
    }

    fn landing(&mut self, t: f64) {
        let down = self.vehicles.iter().all(|v| {
            matches!(v.status, Status::Lost { .. }) || (v.outcome.landed && v.outcome.disarmed)
        });
        let timeout = t - self.landing_since.unwrap_or(t) > self.settings.mission.land_timeout_s;
        if !(down || timeout) {
            return;
        }
        if !down {
            warn!("land timeout: not every vehicle reported landed and disarmed");
            self.out.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                "land timeout: not every vehicle landed and disarmed",
            );
        }
        if self.pending.land {
            self.pending.land = false;
            let result = if down {
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                MavResult::MAV_RESULT_FAILED
            };
            self.out.ack(MavCmd::MAV_CMD_NAV_LAND, result);
        }
        self.phase = Phase::Done;
    }

    /// NAV_LAND vehicle `i`; the law no longer flies it.
    pub(super) fn land(&mut self, i: usize, why: &str) {
        let v = &mut self.vehicles[i];
        info!(vehicle = %v.cfg.name, why, "NAV_LAND");
        v.outcome.events.push(format!("land ({why})"));
        v.status = Status::Landing;
        self.out.push(Action::Land(i));
    }

    /// Take-off transfers: from where each vehicle holds to its start point, or (GCS take-off)
    /// to the take-off height above its spawn point. Planned off the tick as the approach is
    /// ([`super::plan`]): this queues the job, and [`Phase::Takeoff`] waits for its join time,
    /// every vehicle holding where it is (or flying the transfer it holds on) until then.
    pub(super) fn start_takeoff(&mut self, t: f64) -> Result<(), ServiceError> {
        let items = self
            .vehicles
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let from = v.transfer.as_ref().map_or(v.last_p, |tr| tr.goal);
                let s = v.cfg.spawn;
                let goal = match self.takeoff_height {
                    Some(h) => Vector3::new(s[0], s[1], s[2] + h),
                    None => Vector3::from(v.cfg.position),
                };
                PlanItem {
                    vehicle: i,
                    name: v.cfg.name.clone(),
                    start: Start::Rest(from),
                    goal,
                }
            })
            .collect();
        self.queue_plan(t, items, None);
        Ok(())
    }

    /// Queue the transitions `items`, decided at `t`, for planning off the tick; the vehicles
    /// that follow their leader keep following it on the mission clock `mission_t0` (if any)
    /// until the switch.
    fn queue_plan(&mut self, t: f64, items: Vec<PlanItem>, mission_t0: Option<f64>) {
        let m = &self.settings.mission;
        let ahead = plan_ahead_s(items.len());
        self.plan_seq += 1;
        let job = PlanJob {
            id: self.plan_seq,
            t: t + ahead,
            ahead,
            speed: m.takeoff_speed,
            accel: m.takeoff_accel,
            items,
        };
        self.out.push(Action::Plan(Box::new(job.clone())));
        self.planning = Some(PendingPlan {
            job,
            mission_t0,
            ready: None,
        });
    }

    /// Approach transfers to the landing slots (the spawn points, assigned nearest first),
    /// planned off the tick ([`super::plan`]): this queues the [`PlanJob`]
    /// ([`Action::Plan`]); the vehicles switch to its transfers at its join time, once they are
    /// back. Until then every vehicle flies on as it flew, and [`Phase::Approach`] waits.
    pub(super) fn start_approach(&mut self, t: f64, t0: f64) -> Result<(), ServiceError> {
        // The mission's tracking ends here: the summary's final figures are taken now.
        self.record.end_tracking();
        let m = &self.settings.mission;
        let slots: Vec<Vector3<f64>> = self
            .vehicles
            .iter()
            .map(|v| Vector3::from(v.cfg.spawn))
            .collect();
        let here: Vec<Vector3<f64>> = self.vehicles.iter().map(|v| v.last_p).collect();
        let slot_of = assign_slots(&here, &slots);
        let mission_t0 = self.mission_t0();
        let mut items = Vec::with_capacity(self.vehicles.len());
        for (i, v) in self.vehicles.iter_mut().enumerate() {
            // A vehicle without a transfer follows its leader in the mission, and holds where
            // it is before (a landing while the take-off is still being planned).
            let start = match (&v.transfer, mission_t0) {
                (Some(tr), _) => Start::Flying {
                    leader: tr.leader.clone(),
                    offset: tr.offset,
                },
                (None, Some(_)) => Start::Flying {
                    leader: self.leaders[v.cfg.leader].clone(),
                    offset: t0,
                },
                (None, None) => Start::Rest(v.last_p),
            };
            let s = slots[slot_of[i]];
            let goal = Vector3::new(s.x, s.y, s.z + m.land_approach_height_m);
            v.approach_done_at = None;
            let name = v.cfg.name.clone();
            items.push(PlanItem {
                vehicle: i,
                name,
                start,
                goal,
            });
        }
        self.queue_plan(t, items, mission_t0);
        Ok(())
    }

    /// The planned approach is back ([`Event::Planned`](super::actions::Event::Planned)): kept
    /// for the switch at its join time. A stale plan (an interrupt landed the swarm, or it was
    /// planned again) is dropped; a failed one fails the flight, naming the vehicle.
    pub(super) fn pick_up_plan(&mut self, planned: Planned) -> Result<(), ServiceError> {
        let Some(p) = self.planning.as_mut().filter(|p| p.job.id == planned.id) else {
            return Ok(());
        };
        let transfers = planned
            .transfers
            .map_err(|(who, e)| ServiceError::Leader(who, e))?;
        p.ready = Some(transfers);
        Ok(())
    }

    /// While transitions are planned: switch to them at the first tick at or after their join
    /// time, or plan them again further ahead if they came back too late. True while pending.
    fn pending_plan(&mut self, t: f64) -> bool {
        let Some(p) = self.planning.as_mut() else {
            return false;
        };
        let Some(ready) = p.ready.take_if(|_| t >= p.job.t) else {
            return true;
        };
        if t > p.job.t + LATE_S {
            self.plan_seq += 1;
            p.job.id = self.plan_seq;
            p.job.ahead *= 2.0;
            p.job.t = t + p.job.ahead;
            let ahead_s = p.job.ahead;
            warn!(
                t_s = t,
                ahead_s, "transitions planned too late: planning them again"
            );
            self.out.push(Action::Plan(Box::new(p.job.clone())));
            return true;
        }
        for (i, tr) in ready {
            self.vehicles[i].transfer = Some(tr);
        }
        self.planning = None;
        false
    }

    /// Advance every running waypoint mission: a waypoint is reached once the leader's plan has
    /// arrived and every controlled vehicle of the leader is within the acceptance radius (or
    /// [`WAYPOINT_GRACE_S`] later, with a warning); after its hold the leader goes on to the
    /// next.
    fn run_missions(&mut self, t: f64, t0: f64) {
        for k in 0..self.ctl.len() {
            let c = &self.ctl[k];
            let Some(run) = c.mission.as_ref().filter(|_| !c.paused) else {
                continue;
            };
            match run.reached_at {
                None => self.check_waypoint(k, t, t0),
                Some(t1) if t - t1 >= run.items[run.idx].hold_s => self.next_waypoint(k, t, t0),
                Some(_) => {}
            }
        }
    }

    fn check_waypoint(&mut self, k: usize, t: f64, t0: f64) {
        let tm = t - t0;
        let end = self.leaders[k].end_time();
        let name = self.cfg.leaders[k].name.clone();
        let run = self.ctl[k].mission.as_mut().expect("a running mission");
        let wp = run.items[run.idx];
        let seq = (run.seq0 + run.idx) as u16;
        if tm < end {
            return;
        }
        let near = self
            .vehicles
            .iter()
            .filter(|v| v.cfg.leader == k && v.status == Status::Controlled)
            .all(|v| (v.last_p - wp.p).norm() <= wp.accept_m);
        let late = tm - end > WAYPOINT_GRACE_S;
        if !(near || late) {
            return;
        }
        run.reached_at = Some(t);
        if !near {
            let text = format!("{name}: waypoint {seq} not reached, going on");
            self.out.say(MavSeverity::MAV_SEVERITY_WARNING, text);
        }
        info!(leader = %name, seq, "waypoint reached");
        let msg = MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq });
        self.out.push(Action::LeaderMsg(k, Box::new(msg)));
    }

    fn next_waypoint(&mut self, k: usize, t: f64, t0: f64) {
        let name = self.cfg.leaders[k].name.clone();
        let c = &mut self.ctl[k];
        let run = c.mission.as_mut().expect("a running mission");
        let wp = run.items[run.idx];
        let seq = (run.seq0 + run.idx) as u16;
        run.idx += 1;
        if run.idx == run.items.len() {
            info!(leader = %name, "mission complete");
            let text = format!("{name}: mission complete");
            self.out.say(MavSeverity::MAV_SEVERITY_INFO, text);
            c.goal = Some(wp.p);
            c.mission = None;
            return;
        }
        run.reached_at = None;
        let next = run.items[run.idx].p;
        if let Err(e) = replan(&mut self.leaders, k, t - t0, next, &self.settings.gcs) {
            self.out.say(MavSeverity::MAV_SEVERITY_WARNING, e);
            self.ctl[k].mission = None;
            return;
        }
        let msg = MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq: seq + 1 });
        self.out.push(Action::LeaderMsg(k, Box::new(msg)));
    }
}

/// Re-plan leader `k` (mission clock `tm`) to rest at `p` with the GCS limits, C⁴ from its
/// current state (`Leader::goto`).
pub(super) fn replan(
    leaders: &mut [Leader],
    k: usize,
    tm: f64,
    p: Vector3<f64>,
    g: &Gcs,
) -> Result<(), String> {
    let now = leaders[k].eval(tm);
    if (now.p[0] - p).norm() < 1e-6 && now.is_at_rest(1e-9) {
        return Ok(());
    }
    leaders[k] = leaders[k]
        .goto(tm, p, g.speed, g.accel)
        .map_err(|e| format!("{}: re-plan failed: {e}", leaders[k].name()))?;
    Ok(())
}

/// POSITION_TARGET_LOCAL_NED echoing an accepted set-point (position only).
pub(super) fn position_target(p: Vector3<f64>, t: f64) -> MavMessage {
    let ned = frames::enu_to_ned(p);
    type M = PositionTargetTypemask;
    MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: (t * 1e3) as u32,
        x: ned.x as f32,
        y: ned.y as f32,
        z: ned.z as f32,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: M::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}
