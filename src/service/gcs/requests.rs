//! What comes in from the GCS: the requests the loop receives, the range limits every set-point
//! and waypoint must pass, and the decoding of incoming datagrams into messages for us.

use std::net::SocketAddr;
use std::sync::atomic::Ordering;

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavResult, MavSeverity, PositionTargetTypemask, COMMAND_ACK_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::{MavlinkReader, Message};
use nalgebra::Vector3;
use tokio::time::{Duration, Instant};
use tracing::{info, warn};

use super::socket::Task;
use crate::link::signing::Verdict;
use crate::link::tlog::raw_frame_bytes;
use crate::model::frames;

/// Messages that command: every COMMAND_LONG / COMMAND_INT, set-points, and the messages that
/// upload or clear a mission. Reads (mission download, heartbeats, acks) stay open to everyone.
#[allow(deprecated)] // MISSION_ITEM is still accepted (mission.rs), so it is gated too.
pub(super) fn commands(m: &MavMessage) -> bool {
    matches!(
        m,
        MavMessage::COMMAND_LONG(_)
            | MavMessage::COMMAND_INT(_)
            | MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)
            | MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_CLEAR_ALL(_)
    )
}

/// Whether `sysid` may command under `[gcs] allowed_sysids` (`None`: everyone).
pub(super) fn may_command(allowed: Option<&[u8]>, sysid: u8) -> bool {
    allowed.is_none_or(|a| a.contains(&sysid))
}

/// A swarm command (to swarmctl's own component).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SwarmCommand {
    /// MAV_CMD_NAV_TAKEOFF: every vehicle to `height` m above its spawn point.
    Takeoff { height: f64 },
    /// MAV_CMD_NAV_LAND.
    Land,
    /// MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1.
    Arm,
    /// ... param1 = 0; `force` with param2 = 21196.
    Disarm { force: bool },
    /// MAV_CMD_DO_PAUSE_CONTINUE, param1 = 0.
    Pause,
    /// ... param1 = 1.
    Continue,
}

impl SwarmCommand {
    pub fn mav_cmd(&self) -> MavCmd {
        match self {
            SwarmCommand::Takeoff { .. } => MavCmd::MAV_CMD_NAV_TAKEOFF,
            SwarmCommand::Land => MavCmd::MAV_CMD_NAV_LAND,
            SwarmCommand::Arm | SwarmCommand::Disarm { .. } => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            SwarmCommand::Pause | SwarmCommand::Continue => MavCmd::MAV_CMD_DO_PAUSE_CONTINUE,
        }
    }
}

/// One validated waypoint, ENU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    pub p: Vector3<f64>,
    /// MAV_CMD_NAV_WAYPOINT param1: hold at the waypoint (s).
    pub hold_s: f64,
    /// param2: acceptance radius (m) the leader's vehicles must be within.
    pub accept_m: f64,
}

/// What the GCS asks of the control loop (already validated).
#[derive(Debug, Clone)]
pub enum Request {
    Swarm(SwarmCommand),
    /// Leader `leader` to go to `p` (ENU).
    Goto {
        leader: usize,
        p: Vector3<f64>,
    },
    /// MAV_CMD_MISSION_START received by component `compid`: run these missions (leader,
    /// waypoints from the start item on).
    StartMission {
        compid: u8,
        /// Sequence number of the first waypoint of each list.
        first: usize,
        missions: Vec<(usize, Vec<Waypoint>)>,
    },
}

/// What the loop publishes for the GCS each tick (latest wins).
#[derive(Debug, Clone, Default)]
pub struct View {
    pub phase: &'static str,
    /// Each leader's current reference (ENU position, velocity), if it has one.
    pub leaders: Vec<Option<(Vector3<f64>, Vector3<f64>)>>,
    pub closest_m: f64,
    pub collision_rows: usize,
    pub loop_ms: f64,
    pub flying: usize,
    /// Loop state is MAV_STATE_ACTIVE (true) or MAV_STATE_STANDBY.
    pub active: bool,
}

/// Range checks for set-points and waypoints.
#[derive(Debug, Clone)]
pub struct Limits {
    pub geofence: Option<([f64; 3], [f64; 3])>,
    /// Ground height (ENU z) under each leader: the lowest spawn point of its vehicles.
    pub ground_z: Vec<f64>,
    pub min_height_m: f64,
    pub max_range_m: f64,
}

impl Limits {
    /// Whether leader `leader` may be sent to `p` (ENU).
    pub fn check(&self, leader: usize, p: Vector3<f64>) -> Result<(), String> {
        if !p.iter().all(|x| x.is_finite()) {
            return Err("non-finite position".into());
        }
        if p.norm() > self.max_range_m {
            return Err(format!(
                "{:.1} m from the origin (limit {:.0} m)",
                p.norm(),
                self.max_range_m
            ));
        }
        let ground = self.ground_z.get(leader).copied().unwrap_or(0.0);
        if p.z < ground + self.min_height_m {
            return Err(format!(
                "height {:.2} m is below the minimum {:.2} m above ground",
                p.z - ground,
                self.min_height_m
            ));
        }
        if let Some((lo, hi)) = self.geofence {
            if (0..3).any(|a| p[a] < lo[a] || p[a] > hi[a]) {
                return Err("outside the geofence".into());
            }
        }
        Ok(())
    }
}

impl Task {
    pub(super) fn on_datagram(&mut self, d: &[u8], from: SocketAddr) {
        let mut reader = MavlinkReader::with_capacity(d.len(), d);
        let mut consumed = 0usize;
        let mut msgs = Vec::new();
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            consumed += raw_frame_bytes(&raw).len();
            // The tlog keeps what arrived (decodable frames, refused ones included), so a
            // replay shows what the GCS sent whatever became of it.
            if let Some(t) = &self.tlog {
                if MavMessage::parse(raw.version(), raw.message_id(), raw.payload()).is_ok() {
                    t.record(raw_frame_bytes(&raw));
                }
            }
            // Signing refuses (and counts) before anything is decoded or learned from the frame.
            if self
                .signing
                .as_ref()
                .is_some_and(|s| s.check(&raw) != Verdict::Accepted)
            {
                continue;
            }
            // A MAVLink 2 32-bit sender id is no GCS of ours: cut to 8 bits it could pass for
            // an allowed one, so the frame counts as bad.
            let Ok(sysid) = u8::try_from(raw.system_id()) else {
                self.counters.bad.fetch_add(1, Ordering::Relaxed);
                continue;
            };
            match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                Ok(m) => msgs.push((sysid, raw.component_id(), m)),
                Err(_) => {
                    self.counters.bad.fetch_add(1, Ordering::Relaxed);
                    self.note_bad(sysid, raw.message_id());
                }
            }
        }
        if consumed < d.len() {
            self.counters.bad.fetch_add(1, Ordering::Relaxed);
        }
        for (sysid, compid, m) in msgs {
            if sysid == self.own_sysid {
                continue;
            }
            self.counters.received.fetch_add(1, Ordering::Relaxed);
            let allowed = may_command(self.allowed.as_deref(), sysid);
            if commands(&m) && !allowed {
                self.not_allowed(sysid, &m);
                continue;
            }
            // With `allowed_sysids`, only an allowed GCS moves the peer (replies go there).
            if self.learn_peer && self.peer != Some(from) && allowed {
                info!(peer = %from, "GCS speaks from this address");
                self.peer = Some(from);
            }
            self.on_message(sysid, compid, m);
        }
    }

    /// A command, set-point or mission upload from a sysid outside `allowed_sysids`: ignored,
    /// counted, logged at most on powers of two.
    fn not_allowed(&mut self, sysid: u8, m: &MavMessage) {
        let n = self.counters.not_allowed.fetch_add(1, Ordering::Relaxed) + 1;
        if n.is_power_of_two() {
            warn!(
                sysid,
                msgid = m.message_id(),
                refused = n,
                "GCS: sysid not in [gcs] allowed_sysids: message ignored"
            );
        }
    }

    /// A CRC-valid frame whose payload does not decode (e.g. an out-of-range enum): tell the GCS,
    /// at most once a second.
    fn note_bad(&mut self, sysid: u8, msgid: u32) {
        let now = Instant::now();
        if self
            .last_bad_text
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(1))
        {
            return;
        }
        self.last_bad_text = Some(now);
        let c = self.swarm_compid;
        self.text(
            c,
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("malformed msg {msgid} from sys {sysid} dropped"),
        );
    }

    /// Who a targeted message is for: `Some(None)` swarmctl, `Some(Some(k))` leader k, `None`
    /// not us.
    pub(super) fn addressee(&self, sys: u8, comp: u8) -> Option<Option<usize>> {
        if sys != self.own_sysid {
            return None;
        }
        if comp == self.swarm_compid || comp == 0 {
            return Some(None);
        }
        self.leader_compids
            .iter()
            .position(|c| *c == Some(comp))
            .map(Some)
    }

    pub(super) fn wrong_target(&self) {
        self.counters.wrong_target.fetch_add(1, Ordering::Relaxed);
    }

    pub(super) fn reject(&mut self, compid: u8, text: &str) {
        self.counters.rejected.fetch_add(1, Ordering::Relaxed);
        warn!("GCS: {text}");
        self.text(compid, MavSeverity::MAV_SEVERITY_WARNING, text);
    }

    pub(super) fn ack(&mut self, compid: u8, command: MavCmd, result: MavResult) {
        self.send_own(
            compid,
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }),
        );
    }

    pub(super) fn request(&mut self, compid: u8, command: Option<MavCmd>, r: Request) {
        if self.req_tx.try_send(r).is_err() {
            match command {
                Some(c) => self.ack(compid, c, MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
                None => self.reject(compid, "busy: set-point dropped"),
            }
        }
    }

    fn on_message(&mut self, sysid: u8, compid: u8, m: MavMessage) {
        match m {
            MavMessage::COMMAND_LONG(c) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                self.on_command(c.target_system, c.target_component, c.command, p);
            }
            MavMessage::COMMAND_INT(c) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                self.on_command(c.target_system, c.target_component, c.command, p);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => self.on_setpoint(&sp),
            m => self.on_mission_message(sysid, compid, m),
        }
    }

    /// A leader set-point: local NED, position bits used, inside the limits.
    fn on_setpoint(&mut self, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let Some(Some(k)) = self.addressee(sp.target_system, sp.target_component) else {
            return self.wrong_target();
        };
        let compid = sp.target_component;
        let name = self.leader_names[k].clone();
        let pos_bits = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE;
        if sp.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
            return self.reject(
                compid,
                &format!(
                    "{name}: set-point rejected: frame {:?} (use LOCAL_NED)",
                    sp.coordinate_frame
                ),
            );
        }
        if sp.type_mask.intersects(pos_bits) {
            return self.reject(
                compid,
                &format!("{name}: set-point rejected: position ignored in type_mask"),
            );
        }
        let ned = Vector3::new(sp.x as f64, sp.y as f64, sp.z as f64);
        let p = frames::ned_to_enu(ned);
        if let Err(e) = self.limits.check(k, p) {
            return self.reject(compid, &format!("{name}: set-point rejected: {e}"));
        }
        self.request(compid, None, Request::Goto { leader: k, p });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            geofence: Some(([-20.0, -20.0, -1.0], [20.0, 20.0, 15.0])),
            ground_z: vec![0.0, 1.0],
            min_height_m: 0.5,
            max_range_m: 100.0,
        }
    }

    #[test]
    fn allowed_sysids_gate_commands_not_reads() {
        use mavlink::dialects::common::{
            COMMAND_LONG_DATA, HEARTBEAT_DATA, MISSION_COUNT_DATA, MISSION_REQUEST_LIST_DATA,
        };
        assert!(may_command(None, 7), "no list: everyone");
        assert!(may_command(Some(&[255, 7]), 7));
        assert!(!may_command(Some(&[255]), 7));
        let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA::default());
        let sp = MavMessage::SET_POSITION_TARGET_LOCAL_NED(Default::default());
        let upload = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA::default());
        let clear = MavMessage::MISSION_CLEAR_ALL(Default::default());
        let item = MavMessage::MISSION_ITEM_INT(Default::default());
        for m in [&cmd, &sp, &upload, &clear, &item] {
            assert!(commands(m), "{m:?}");
        }
        let read = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA::default());
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert!(!commands(&read) && !commands(&hb));
    }

    #[test]
    fn limits_reject_bad_points() {
        let l = limits();
        assert!(l.check(0, Vector3::new(1.0, 2.0, 3.0)).is_ok());
        assert!(l.check(0, Vector3::new(f64::NAN, 2.0, 3.0)).is_err());
        assert!(l.check(0, Vector3::new(1.0, 2.0, 0.2)).is_err(), "too low");
        assert!(
            l.check(1, Vector3::new(1.0, 2.0, 1.2)).is_err(),
            "low over raised ground"
        );
        assert!(
            l.check(0, Vector3::new(30.0, 0.0, 3.0)).is_err(),
            "geofence"
        );
        let mut no_fence = l.clone();
        no_fence.geofence = None;
        assert!(no_fence.check(0, Vector3::new(30.0, 0.0, 3.0)).is_ok());
        assert!(
            no_fence.check(0, Vector3::new(300.0, 0.0, 3.0)).is_err(),
            "range"
        );
    }
}
