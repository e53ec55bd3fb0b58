//! Vehicles → GCS: every vehicle frame relayed byte for byte (the links' tap), or without a tap
//! each link's newest snapshot re-encoded with the vehicle's own sysid and component 1.

use mavlink::dialects::common::{
    MavMessage, MavVtolState, ATTITUDE_QUATERNION_DATA, EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA,
};
use mavlink::MavHeader;
use nalgebra::Vector3;
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::socket::Task;
use crate::link::split_datagram;
use crate::model::frames;

/// What was last forwarded of one vehicle (arrival times of the samples).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Forwarded {
    position: Option<Instant>,
    attitude: Option<Instant>,
    heartbeat: Option<Instant>,
    landed_sent: Option<Instant>,
}

/// The next raw frame of the tap; pending forever without one.
pub(super) async fn recv_tap(tap: &mut Option<mpsc::Receiver<Vec<u8>>>) -> Option<Vec<u8>> {
    match tap {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

/// LOCAL_POSITION_NED of an ENU position and velocity (a vehicle's, or a leader's reference).
pub(super) fn local_position_ned(
    time_boot_ms: u32,
    p: Vector3<f64>,
    v: Vector3<f64>,
) -> MavMessage {
    let p = frames::enu_to_ned(p);
    let v = frames::enu_to_ned(v);
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        vx: v.x as f32,
        vy: v.y as f32,
        vz: v.z as f32,
    })
}

impl Task {
    /// A vehicle's frame, relayed byte for byte; on a signed GCS link it is signed anew with the
    /// GCS key (same sysid, component, sequence and payload).
    pub(super) fn send_raw(&self, bytes: &[u8]) {
        let Some(peer) = self.peer else {
            return;
        };
        if self.signing.is_some() {
            // The tap holds exactly one valid frame; nothing to sign if it somehow does not.
            split_datagram(bytes, None, |f| self.send_frame(f.header, &f.message));
            return;
        }
        self.send_bytes(bytes, peer);
    }

    fn send_vehicle(&mut self, k: usize, sysid: u8, msg: &MavMessage) {
        let seq = &mut self.seq_vehicle[k];
        let header = MavHeader {
            system_id: sysid as u32,
            component_id: 1,
            sequence: *seq,
        };
        *seq = seq.wrapping_add(1);
        self.send_frame(header, msg);
    }

    /// Forward every vehicle's newest telemetry not yet sent.
    pub(super) fn forward(&mut self) {
        for k in 0..self.links.len() {
            let s = self.links[k].snapshot();
            let sysid = self.links[k].target().sysid;
            let mut f = self.fwd[k];
            if let Some(h) = s.heartbeat {
                if f.heartbeat != Some(h.received) {
                    f.heartbeat = Some(h.received);
                    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                        custom_mode: h.custom_mode,
                        mavtype: h.mavtype,
                        autopilot: h.autopilot,
                        base_mode: h.base_mode,
                        system_status: h.system_status,
                        mavlink_version: 3,
                    });
                    self.send_vehicle(k, sysid, &msg);
                    // EXTENDED_SYS_STATE once a second, with the heartbeat.
                    if let Some(ls) = s.landed_state {
                        f.landed_sent = Some(h.received);
                        let msg = MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                            landed_state: ls,
                        });
                        self.send_vehicle(k, sysid, &msg);
                    }
                }
            }
            if let (Some(p), Some(v)) = (s.position, s.velocity) {
                if f.position != Some(s.position_age_ref) {
                    f.position = Some(s.position_age_ref);
                    let msg = local_position_ned(s.position_time_boot_ms, p, v);
                    self.send_vehicle(k, sysid, &msg);
                }
            }
            if let (Some(q), Some(w)) = (s.attitude, s.rates_flu) {
                if f.attitude != Some(s.attitude_received) {
                    f.attitude = Some(s.attitude_received);
                    let q = frames::quat_to_wxyz(&frames::attitude_enu_flu_to_ned_frd(&q));
                    let w = frames::flu_to_frd(w);
                    let msg = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                        time_boot_ms: s.attitude_time_boot_ms,
                        q1: q[0],
                        q2: q[1],
                        q3: q[2],
                        q4: q[3],
                        rollspeed: w.x as f32,
                        pitchspeed: w.y as f32,
                        yawspeed: w.z as f32,
                    });
                    self.send_vehicle(k, sysid, &msg);
                }
            }
            self.fwd[k] = f;
        }
    }
}
