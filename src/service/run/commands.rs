//! The GCS's requests as transitions of the loop's state: each takes the state and one request,
//! changes the phase or the plans, and queues the acks, texts and vehicle commands that follow.
//! Nothing here waits.

use mavlink::dialects::common::{MavMessage, MavSeverity, MISSION_CURRENT_DATA};
use nalgebra::Vector3;
use tracing::{info, warn};

use super::actions::{Action, From};
use super::phases::{position_target, replan};
use super::state::{Control, LeaderCtl, MissionRun, Status};
use super::ServiceError;
use crate::link::{MavCmd, MavResult};
use crate::service::gcs::{Request, SwarmCommand, Waypoint};
use crate::service::mission::Phase;

use MavResult::*;

impl Control {
    /// One GCS request at run time `t`.
    pub(super) fn on_request(&mut self, req: Request, t: f64) -> Result<(), ServiceError> {
        match req {
            Request::Swarm(c) => self.on_swarm_command(c, t)?,
            Request::Goto { leader, p } => self.on_goto(leader, p, t),
            Request::StartMission {
                compid,
                first,
                missions,
            } => self.on_start_mission(compid, first, missions, t),
        }
        Ok(())
    }

    /// A swarm command: a transition of the phase machine, answered with COMMAND_ACK.
    pub(super) fn on_swarm_command(&mut self, c: SwarmCommand, t: f64) -> Result<(), ServiceError> {
        let result = match c {
            SwarmCommand::Arm => self.on_arm(),
            SwarmCommand::Takeoff { height } => self.on_takeoff(height, t)?,
            SwarmCommand::Land => self.on_land(t)?,
            SwarmCommand::Disarm { force } => self.on_disarm(force, t),
            SwarmCommand::Pause => self.on_pause(t),
            SwarmCommand::Continue => self.on_continue(t),
        };
        self.out.ack(c.mav_cmd(), result);
        Ok(())
    }

    fn on_arm(&mut self) -> MavResult {
        match self.phase {
            Phase::Idle | Phase::BringUp => {
                self.phase = Phase::BringUp;
                self.pending.arm = true;
                MAV_RESULT_IN_PROGRESS
            }
            Phase::Ready | Phase::Takeoff { .. } | Phase::Mission { .. } => MAV_RESULT_ACCEPTED,
            _ => MAV_RESULT_DENIED,
        }
    }

    fn on_takeoff(&mut self, height: f64, t: f64) -> Result<MavResult, ServiceError> {
        Ok(match self.phase {
            Phase::Idle | Phase::BringUp => {
                self.takeoff_height = Some(height);
                self.phase = Phase::BringUp;
                self.pending.takeoff = true;
                MAV_RESULT_IN_PROGRESS
            }
            Phase::Ready => {
                self.takeoff_height = Some(height);
                self.start_takeoff(t)?;
                self.phase = Phase::Takeoff { t0: t };
                self.pending.takeoff = true;
                MAV_RESULT_IN_PROGRESS
            }
            Phase::Mission { t0 } => self.retarget_heights(height, t - t0),
            _ => MAV_RESULT_TEMPORARILY_REJECTED,
        })
    }

    /// NAV_TAKEOFF in the mission: every leader to `height` above its ground, where it is.
    fn retarget_heights(&mut self, height: f64, tm: f64) -> MavResult {
        let mut ok = true;
        for k in 0..self.leaders.len() {
            let p = self.leaders[k].eval(tm).p[0];
            let goal = Vector3::new(p.x, p.y, self.ground_z[k] + height);
            if let Err(e) = replan(&mut self.leaders, k, tm, goal, &self.settings.gcs) {
                ok = false;
                self.out.say(MavSeverity::MAV_SEVERITY_WARNING, e);
            }
            self.ctl[k] = LeaderCtl {
                goal: Some(goal),
                ..LeaderCtl::default()
            };
        }
        if ok {
            MAV_RESULT_ACCEPTED
        } else {
            MAV_RESULT_FAILED
        }
    }

    fn on_land(&mut self, t: f64) -> Result<MavResult, ServiceError> {
        Ok(match self.phase {
            Phase::Idle | Phase::Done => {
                self.phase = Phase::Done;
                MAV_RESULT_ACCEPTED
            }
            Phase::BringUp | Phase::Ready => {
                self.abort_bring_up();
                self.phase = Phase::Done;
                MAV_RESULT_ACCEPTED
            }
            Phase::Takeoff { .. } | Phase::Mission { .. } => {
                let t0 = self.mission_t0().unwrap_or(t);
                self.start_approach(t, t0)?;
                self.phase = Phase::Approach { t0: t };
                self.pending.land = true;
                MAV_RESULT_IN_PROGRESS
            }
            Phase::Approach { .. } | Phase::Landing => {
                self.pending.land = true;
                MAV_RESULT_IN_PROGRESS
            }
        })
    }

    /// Disarm every armed vehicle in the background; the bring-up waits until it is over.
    pub(super) fn abort_bring_up(&mut self) {
        self.aborting += 1;
        self.out.push(Action::AbortBringUp);
    }

    fn on_disarm(&mut self, force: bool, t: f64) -> MavResult {
        match self.phase {
            Phase::Idle => MAV_RESULT_ACCEPTED,
            Phase::BringUp => MAV_RESULT_TEMPORARILY_REJECTED,
            Phase::Ready => {
                self.abort_bring_up();
                for v in self.vehicles.iter_mut() {
                    if v.status == Status::Controlled {
                        v.status = Status::Streaming;
                    }
                }
                self.bring_up_started = false;
                self.brought_up = 0;
                self.takeoff_height = None;
                self.phase = Phase::Idle;
                MAV_RESULT_ACCEPTED
            }
            _ if force || self.vehicles.iter().all(|v| v.outcome.landed) => {
                self.disarm_all(force, t);
                MAV_RESULT_ACCEPTED
            }
            _ => {
                self.out.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "disarm refused in flight (param2 21196 forces it)",
                );
                MAV_RESULT_DENIED
            }
        }
    }

    fn disarm_all(&mut self, force: bool, t: f64) {
        warn!(force, "GCS: disarm every vehicle");
        for (i, v) in self.vehicles.iter_mut().enumerate() {
            self.out.push(Action::Disarm { vehicle: i, force });
            if !matches!(v.status, Status::Lost { .. }) {
                v.status = Status::Landing;
            }
            v.outcome
                .events
                .push(format!("disarmed by the GCS (force {force})"));
        }
        if self.phase != Phase::Landing {
            self.phase = Phase::Landing;
            self.landing_since = Some(t);
        }
    }

    fn on_pause(&mut self, t: f64) -> MavResult {
        let Phase::Mission { t0 } = self.phase else {
            return self.not_in_mission();
        };
        for (k, c) in self.ctl.iter_mut().enumerate() {
            match self.leaders[k].hold_at(t - t0) {
                Ok(l) => self.leaders[k] = l,
                Err(e) => warn!("pause: {e}"),
            }
            c.paused = true;
        }
        self.out
            .say(MavSeverity::MAV_SEVERITY_INFO, "paused: leaders hold");
        MAV_RESULT_ACCEPTED
    }

    fn on_continue(&mut self, t: f64) -> MavResult {
        let Phase::Mission { t0 } = self.phase else {
            return self.not_in_mission();
        };
        for (k, c) in self.ctl.iter_mut().enumerate() {
            if !c.paused {
                continue;
            }
            c.paused = false;
            let goal = match c.mission.as_mut() {
                Some(m) => {
                    m.reached_at = None;
                    Some(m.items[m.idx].p)
                }
                None => c.goal,
            };
            if let Some(g) = goal {
                if let Err(e) = replan(&mut self.leaders, k, t - t0, g, &self.settings.gcs) {
                    self.out.say(MavSeverity::MAV_SEVERITY_WARNING, e);
                }
            }
        }
        self.out.say(MavSeverity::MAV_SEVERITY_INFO, "continue");
        MAV_RESULT_ACCEPTED
    }

    fn not_in_mission(&mut self) -> MavResult {
        let text = format!(
            "pause/continue only in the mission (now {})",
            self.phase.name()
        );
        self.out.say(MavSeverity::MAV_SEVERITY_WARNING, text);
        MAV_RESULT_DENIED
    }

    /// A leader set-point: re-plans the leader in the mission, ignored (with a text) otherwise.
    fn on_goto(&mut self, k: usize, p: Vector3<f64>, t: f64) {
        let name = self.cfg.leaders[k].name.clone();
        let Phase::Mission { t0 } = self.phase else {
            let text = format!("{name}: set-point ignored, swarm is {}", self.phase.name());
            return self
                .out
                .text(From::Leader(k), MavSeverity::MAV_SEVERITY_WARNING, text);
        };
        match replan(&mut self.leaders, k, t - t0, p, &self.settings.gcs) {
            Ok(()) => {
                info!(leader = %name, goal = ?p, "GCS set-point");
                self.ctl[k] = LeaderCtl {
                    goal: Some(p),
                    ..LeaderCtl::default()
                };
                self.out
                    .push(Action::LeaderMsg(k, Box::new(position_target(p, t))));
            }
            Err(e) => self
                .out
                .text(From::Leader(k), MavSeverity::MAV_SEVERITY_WARNING, e),
        }
    }

    /// MAV_CMD_MISSION_START (received by component `compid`): the leaders fly their missions.
    fn on_start_mission(
        &mut self,
        compid: u8,
        first: usize,
        missions: Vec<(usize, Vec<Waypoint>)>,
        t: f64,
    ) {
        let from = From::Comp(compid);
        let cmd = MavCmd::MAV_CMD_MISSION_START;
        let Phase::Mission { t0 } = self.phase else {
            let text = format!(
                "MISSION_START: swarm is {}, take off first",
                self.phase.name()
            );
            self.out.text(from, MavSeverity::MAV_SEVERITY_WARNING, text);
            let result = MAV_RESULT_TEMPORARILY_REJECTED;
            return self.out.push(Action::Ack { from, cmd, result });
        };
        let mut ok = true;
        for (k, items) in missions {
            if let Err(e) = replan(&mut self.leaders, k, t - t0, items[0].p, &self.settings.gcs) {
                ok = false;
                self.out.text(from, MavSeverity::MAV_SEVERITY_WARNING, e);
                continue;
            }
            info!(leader = %self.cfg.leaders[k].name, items = items.len(), "mission start");
            let seq = first as u16;
            let msg = MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq });
            self.out.push(Action::LeaderMsg(k, Box::new(msg)));
            self.ctl[k] = LeaderCtl {
                goal: None,
                mission: Some(MissionRun {
                    items,
                    seq0: first,
                    idx: 0,
                    reached_at: None,
                }),
                paused: false,
            };
        }
        let result = if ok {
            MAV_RESULT_ACCEPTED
        } else {
            MAV_RESULT_FAILED
        };
        self.out.push(Action::Ack { from, cmd, result });
    }
}
