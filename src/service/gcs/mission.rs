//! The mission protocol on each leader's component: upload (MISSION_COUNT → MISSION_REQUEST_INT
//! … → MISSION_ACK, with retries), download, clear. The task keeps the uploaded missions;
//! MAV_CMD_MISSION_START hands them to the loop.

use std::sync::atomic::Ordering;

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MISSION_ACK_DATA, MISSION_COUNT_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
};
use tokio::time::{Duration, Instant};
use tracing::info;

use super::item_frame;
use super::requests::Waypoint;
use super::socket::Task;
use crate::model::frames;

/// A mission upload in progress (one per leader).
#[derive(Debug, Clone)]
pub(super) struct Upload {
    pub(super) count: u16,
    pub(super) items: Vec<Waypoint>,
    pub(super) last_request: Instant,
    pub(super) retries: u32,
}

const UPLOAD_RETRY: Duration = Duration::from_millis(1000);
const UPLOAD_RETRIES: u32 = 5;

impl Task {
    /// The mission messages addressed to a leader's component (`from_sys`/`from_comp`: the GCS).
    // MISSION_ITEM / MISSION_REQUEST are deprecated but still sent by older clients.
    #[allow(deprecated)]
    pub(super) fn on_mission_message(&mut self, from_sys: u8, from_comp: u8, m: MavMessage) {
        match m {
            MavMessage::MISSION_COUNT(mc) => {
                let Some(Some(k)) = self.addressee(mc.target_system, mc.target_component) else {
                    return self.wrong_target();
                };
                let compid = mc.target_component;
                if mc.count == 0 {
                    self.missions[k] = None;
                    self.uploads[k] = None;
                    return self.mission_ack(compid, MavMissionResult::MAV_MISSION_ACCEPTED);
                }
                if mc.count > self.settings.max_mission_items {
                    return self.mission_ack(compid, MavMissionResult::MAV_MISSION_NO_SPACE);
                }
                self.uploads[k] = Some(Upload {
                    count: mc.count,
                    items: Vec::with_capacity(mc.count as usize),
                    last_request: Instant::now(),
                    retries: 0,
                });
                self.request_item(compid, 0);
            }
            MavMessage::MISSION_ITEM_INT(it) => {
                let Some(Some(k)) = self.addressee(it.target_system, it.target_component) else {
                    return self.wrong_target();
                };
                // Local frames: x, y are metres * 1e4; global frames: degrees * 1e7.
                let scale = if item_frame::is_global(it.frame) {
                    1e-7
                } else {
                    1e-4
                };
                let xy = (it.x as f64 * scale, it.y as f64 * scale);
                self.on_item(k, it.target_component, &it, xy);
            }
            MavMessage::MISSION_ITEM(it) => {
                let Some(Some(k)) = self.addressee(it.target_system, it.target_component) else {
                    return self.wrong_target();
                };
                let as_int = MISSION_ITEM_INT_DATA {
                    param1: it.param1,
                    param2: it.param2,
                    param3: it.param3,
                    param4: it.param4,
                    x: 0,
                    y: 0,
                    z: it.z,
                    seq: it.seq,
                    command: it.command,
                    target_system: it.target_system,
                    target_component: it.target_component,
                    frame: it.frame,
                    current: it.current,
                    autocontinue: it.autocontinue,
                };
                self.on_item(k, it.target_component, &as_int, (it.x as f64, it.y as f64));
            }
            MavMessage::MISSION_REQUEST_LIST(r) => {
                let Some(Some(k)) = self.addressee(r.target_system, r.target_component) else {
                    return self.wrong_target();
                };
                let n = self.missions[k].as_ref().map_or(0, |m| m.len()) as u16;
                self.send_own(
                    r.target_component,
                    &MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                        count: n,
                        target_system: from_sys,
                        target_component: from_comp,
                    }),
                );
            }
            MavMessage::MISSION_REQUEST_INT(r) => {
                let Some(Some(k)) = self.addressee(r.target_system, r.target_component) else {
                    return self.wrong_target();
                };
                self.send_item(k, r.target_component, r.seq, from_sys, from_comp);
            }
            MavMessage::MISSION_REQUEST(r) => {
                let Some(Some(k)) = self.addressee(r.target_system, r.target_component) else {
                    return self.wrong_target();
                };
                self.send_item(k, r.target_component, r.seq, from_sys, from_comp);
            }
            MavMessage::MISSION_CLEAR_ALL(r) => {
                let Some(Some(k)) = self.addressee(r.target_system, r.target_component) else {
                    return self.wrong_target();
                };
                self.missions[k] = None;
                self.uploads[k] = None;
                self.mission_ack(r.target_component, MavMissionResult::MAV_MISSION_ACCEPTED);
            }
            _ => {}
        }
    }

    fn send_item(&mut self, k: usize, compid: u8, seq: u16, to_sys: u8, to_comp: u8) {
        let Some(w) = self.missions[k]
            .as_ref()
            .and_then(|m| m.get(seq as usize))
            .copied()
        else {
            return self.mission_ack(compid, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
        };
        let ned = frames::enu_to_ned(w.p);
        let item = MISSION_ITEM_INT_DATA {
            param1: w.hold_s as f32,
            param2: w.accept_m as f32,
            param3: 0.0,
            param4: f32::NAN,
            x: (ned.x * 1e4).round() as i32,
            y: (ned.y * 1e4).round() as i32,
            z: ned.z as f32,
            seq,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: to_sys,
            target_component: to_comp,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            current: u8::from(seq == 0),
            autocontinue: 1,
        };
        self.send_own(compid, &MavMessage::MISSION_ITEM_INT(item));
    }

    pub(super) fn mission_ack(&mut self, compid: u8, r: MavMissionResult) {
        if r != MavMissionResult::MAV_MISSION_ACCEPTED {
            self.counters.rejected.fetch_add(1, Ordering::Relaxed);
        }
        self.send_own(
            compid,
            &MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: 0,
                target_component: 0,
                mavtype: r,
            }),
        );
    }

    fn request_item(&mut self, compid: u8, seq: u16) {
        self.send_own(
            compid,
            &MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 0,
                target_component: 0,
            }),
        );
    }

    pub(super) fn upload_retries(&mut self) {
        let now = Instant::now();
        for k in 0..self.uploads.len() {
            let Some(c) = self.leader_compids[k] else {
                continue;
            };
            let Some(u) = self.uploads[k].as_mut() else {
                continue;
            };
            if now.duration_since(u.last_request) < UPLOAD_RETRY {
                continue;
            }
            if u.retries >= UPLOAD_RETRIES {
                self.uploads[k] = None;
                self.mission_ack(c, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED);
                let name = self.leader_names[k].clone();
                self.reject(c, &format!("{name}: mission upload timed out"));
                continue;
            }
            u.retries += 1;
            u.last_request = now;
            let seq = u.items.len() as u16;
            self.request_item(c, seq);
        }
    }

    fn on_item(&mut self, k: usize, compid: u8, it: &MISSION_ITEM_INT_DATA, xy: (f64, f64)) {
        let Some(u) = self.uploads[k].as_ref() else {
            return; // no upload in progress: ignore stray items
        };
        let next = u.items.len() as u16;
        if it.seq != next {
            // Out of order: ask again for the one we need.
            return self.request_item(compid, next);
        }
        let name = self.leader_names[k].clone();
        let fail = |t: &mut Task, r: MavMissionResult, why: String| {
            t.uploads[k] = None;
            t.mission_ack(compid, r);
            t.reject(
                compid,
                &format!("{name}: mission item {} rejected: {why}", it.seq),
            );
        };
        if it.command != MavCmd::MAV_CMD_NAV_WAYPOINT {
            return fail(
                self,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
                format!("{:?} (only NAV_WAYPOINT)", it.command),
            );
        }
        let hold = it.param1 as f64;
        if !(hold.is_finite() && (0.0..=3600.0).contains(&hold)) {
            return fail(
                self,
                MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                format!("hold time {hold}"),
            );
        }
        let acc = it.param2 as f64;
        if !(acc.is_finite() && acc >= 0.0) {
            return fail(
                self,
                MavMissionResult::MAV_MISSION_INVALID_PARAM2,
                format!("acceptance radius {acc}"),
            );
        }
        // Local NED, or a global frame through `[origin]` (refused without one).
        let z = it.z as f64;
        let p = match item_frame::to_enu(it.frame, xy.0, xy.1, z, self.origin.as_ref()) {
            Ok(p) => p,
            Err(e) if !z.is_finite() => {
                return fail(
                    self,
                    MavMissionResult::MAV_MISSION_INVALID_PARAM7,
                    e.to_string(),
                )
            }
            Err(e) => return fail(self, e.mission_result(), e.to_string()),
        };
        if let Err(e) = self.limits.check(k, p) {
            return fail(self, MavMissionResult::MAV_MISSION_INVALID, e);
        }
        let w = Waypoint {
            p,
            hold_s: hold,
            accept_m: if acc > 0.0 { acc } else { 0.1 },
        };
        let u = self.uploads[k].as_mut().expect("checked above");
        u.items.push(w);
        u.retries = 0;
        u.last_request = Instant::now();
        if u.items.len() as u16 == u.count {
            let items = std::mem::take(&mut u.items);
            self.uploads[k] = None;
            info!(leader = %name, items = items.len(), "mission uploaded");
            self.missions[k] = Some(items);
            self.mission_ack(compid, MavMissionResult::MAV_MISSION_ACCEPTED);
        } else {
            self.request_item(compid, next + 1);
        }
    }
}
