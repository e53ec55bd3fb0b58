//! COMMAND_LONG / COMMAND_INT to swarmctl's or a leader's component: checked here, handed to the
//! loop as a [`Request`], or answered at once (denied, unsupported, busy).

use mavlink::dialects::common::{MavCmd, MavResult};
use nalgebra::Vector3;

use super::requests::{Request, SwarmCommand};
use super::socket::Task;
use super::FORCE_DISARM_MAGIC;

impl Task {
    pub(super) fn on_command(&mut self, sys: u8, comp: u8, cmd: MavCmd, p: [f32; 7]) {
        let Some(who) = self.addressee(sys, comp) else {
            return self.wrong_target();
        };
        let reply = match who {
            None => self.swarm_compid,
            Some(k) => self.leader_compids[k].expect("addressee returns exposed leaders"),
        };
        let denied = |t: &mut Task, why: String| {
            t.reject(reply, &why);
            t.ack(reply, cmd, MavResult::MAV_RESULT_DENIED);
        };
        match (who, cmd) {
            (_, MavCmd::MAV_CMD_MISSION_START) => {
                let first = p[0];
                if !(first.is_finite() && first >= 0.0) {
                    return denied(self, format!("MISSION_START: first item {first}"));
                }
                let first = first as usize;
                let leaders: Vec<usize> = match who {
                    Some(k) => vec![k],
                    None => (0..self.missions.len())
                        .filter(|k| self.missions[*k].is_some())
                        .collect(),
                };
                let mut missions = Vec::new();
                for k in leaders {
                    match &self.missions[k] {
                        Some(m) if first < m.len() => missions.push((k, m[first..].to_vec())),
                        Some(m) => {
                            return denied(
                                self,
                                format!(
                                    "{}: MISSION_START item {first} of {}",
                                    self.leader_names[k],
                                    m.len()
                                ),
                            )
                        }
                        None => {
                            return denied(
                                self,
                                format!("{}: no mission uploaded", self.leader_names[k]),
                            )
                        }
                    }
                }
                if missions.is_empty() {
                    return denied(self, "MISSION_START: no mission uploaded".into());
                }
                self.request(
                    reply,
                    Some(cmd),
                    Request::StartMission {
                        compid: reply,
                        first,
                        missions,
                    },
                );
            }
            (None, MavCmd::MAV_CMD_NAV_TAKEOFF) => {
                let h = p[6] as f64;
                let bad = !h.is_finite()
                    || h < self.limits.min_height_m
                    || (0..self.limits.ground_z.len()).any(|k| {
                        let g = self.limits.ground_z[k];
                        self.limits.check(k, Vector3::new(0.0, 0.0, g + h)).is_err()
                    });
                if bad {
                    return denied(self, format!("NAV_TAKEOFF: height {h} out of range"));
                }
                self.request(
                    reply,
                    Some(cmd),
                    Request::Swarm(SwarmCommand::Takeoff { height: h }),
                );
            }
            (None, MavCmd::MAV_CMD_NAV_LAND) => {
                self.request(reply, Some(cmd), Request::Swarm(SwarmCommand::Land));
            }
            (None, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) => {
                let c = if p[0] == 1.0 {
                    SwarmCommand::Arm
                } else if p[0] == 0.0 {
                    SwarmCommand::Disarm {
                        force: p[1] == FORCE_DISARM_MAGIC,
                    }
                } else {
                    return denied(self, format!("ARM_DISARM: param1 {}", p[0]));
                };
                self.request(reply, Some(cmd), Request::Swarm(c));
            }
            (None, MavCmd::MAV_CMD_DO_PAUSE_CONTINUE) => {
                let c = if p[0] == 0.0 {
                    SwarmCommand::Pause
                } else if p[0] == 1.0 {
                    SwarmCommand::Continue
                } else {
                    return denied(self, format!("PAUSE_CONTINUE: param1 {}", p[0]));
                };
                self.request(reply, Some(cmd), Request::Swarm(c));
            }
            _ => self.ack(reply, cmd, MavResult::MAV_RESULT_UNSUPPORTED),
        }
    }
}
