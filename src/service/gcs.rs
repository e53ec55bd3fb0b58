//! # The ground-station face of swarmctl
//!
//! On the GCS link (`[gcs] endpoint`, default `udpout:127.0.0.1:14550`) swarmctl looks like one
//! MAVLink system, `[link] own_sysid` (default 250), with these components:
//!
//! | component | id (default) | what it is |
//! |---|---|---|
//! | swarmctl | `[gcs] compid` = 191 (MAV_COMP_ID_ONBOARD_COMPUTER) | HEARTBEAT with MAV_TYPE_ONBOARD_CONTROLLER and MAV_AUTOPILOT_INVALID at 1 Hz; swarm commands; NAMED_VALUE_FLOAT status at 1 Hz; STATUSTEXT |
//! | leader k (0-based, config order) | `leader_compid_base + k` = 100 + k | HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz; LOCAL_POSITION_NED of the leader's reference at 10 Hz; SET_POSITION_TARGET_LOCAL_NED; the mission protocol; MAV_CMD_MISSION_START |
//!
//! Leaders whose id would pass 255 or hit swarmctl's own component are not exposed (logged).
//! Every vehicle's HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE_QUATERNION and EXTENDED_SYS_STATE are
//! forwarded with the vehicle's own system id and component 1, so a GCS sees each vehicle as if
//! it were connected through mavlink-router.
//!
//! ## Design
//!
//! One tokio task owns the GCS socket. It never touches the control loop's state:
//!
//! * **GCS → loop**: incoming frames are CRC-checked and decoded by rust-mavlink; anything with a
//!   target other than swarmctl's system and one of its components is ignored; set-points,
//!   commands and mission items are validated *here* (finite, local NED frame, position bits
//!   used, inside `[gcs]` range / height limits and the geofence), so a rejected set-point never
//!   reaches the loop, let alone a vehicle. What passes becomes a [`Request`] on a bounded
//!   channel that the loop drains with `try_recv` each tick; if it is full the command is
//!   answered MAV_RESULT_TEMPORARILY_REJECTED. The mission upload handshake
//!   (MISSION_COUNT → MISSION_REQUEST_INT … → MISSION_ACK) runs entirely in this task, which
//!   keeps the uploaded missions; MAV_CMD_MISSION_START hands the loop the waypoints.
//! * **loop → GCS**: the loop publishes a [`View`] (leader references, status figures) into a
//!   `watch` slot (latest wins) and queues acks and texts on a bounded channel with
//!   `try_send` (dropped and counted when full). Neither ever waits.
//! * **vehicles → GCS**: every valid frame a vehicle sends reaches the task unchanged through the
//!   links' bounded tap (`LinkSettings::tap`) and is relayed byte for byte, as mavlink-router
//!   would, with the vehicle's own sysid, component and sequence numbers. Without a tap the task
//!   falls back to re-encoding each link's newest snapshot at `[gcs] forward_hz` (HEARTBEAT,
//!   LOCAL_POSITION_NED, ATTITUDE_QUATERNION, EXTENDED_SYS_STATE) through [`crate::model::frames`].
//!
//! Sends use `try_send_to` on a non-blocking socket: a GCS that is gone costs nothing.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavMissionResult, MavModeFlag, MavResult,
    MavSeverity, MavState, MavType, MavVtolState, PositionTargetTypemask, ATTITUDE_QUATERNION_DATA,
    COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
    NAMED_VALUE_FLOAT_DATA, STATUSTEXT_DATA,
};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkReader, Message};
use nalgebra::Vector3;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tokio::time::{Instant, MissedTickBehavior};
use tracing::{info, warn};

use super::settings::Gcs as GcsSettings;
use crate::config::Endpoint;
use crate::link::LinkHandle;
use crate::model::frames;

/// The magic `param2` of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in flight.
pub const FORCE_DISARM_MAGIC: f32 = 21196.0;

#[derive(Debug, thiserror::Error)]
pub enum GcsError {
    #[error("GCS endpoint {endpoint}: cannot {action}: {source}")]
    Socket {
        endpoint: Endpoint,
        action: &'static str,
        source: std::io::Error,
    },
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

enum Outgoing {
    /// A message from one of our components.
    From(u8, MavMessage),
}

/// Counters of the GCS task.
#[derive(Debug, Default)]
pub struct GcsCounters {
    pub received: AtomicU64,
    pub bad: AtomicU64,
    /// Frames with a target that is not ours.
    pub wrong_target: AtomicU64,
    pub rejected: AtomicU64,
    pub sent: AtomicU64,
    pub dropped: AtomicU64,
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

/// Everything the GCS task needs at start.
pub struct GcsSetup {
    pub settings: GcsSettings,
    pub endpoint: Endpoint,
    pub own_sysid: u8,
    pub leader_names: Vec<String>,
    pub limits: Limits,
    /// Vehicle links whose telemetry is forwarded.
    pub links: Vec<LinkHandle>,
    /// Raw frames of every vehicle (the links' tap): forwarded unchanged. Without it, telemetry is
    /// re-encoded from the links' snapshots.
    pub tap: Option<mpsc::Receiver<Vec<u8>>>,
}

/// The loop's side of the GCS link. Dropping it stops the task.
pub struct GcsLink {
    requests: mpsc::Receiver<Request>,
    out: mpsc::Sender<Outgoing>,
    view: watch::Sender<View>,
    counters: Arc<GcsCounters>,
    local_addr: SocketAddr,
    swarm_compid: u8,
    leader_compids: Vec<Option<u8>>,
    task: Option<JoinHandle<()>>,
}

impl GcsLink {
    /// The next pending request, if any (never waits).
    pub fn try_recv(&mut self) -> Option<Request> {
        self.requests.try_recv().ok()
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    pub fn swarm_compid(&self) -> u8 {
        self.swarm_compid
    }

    /// Component id of leader `k` (None: not exposed).
    pub fn leader_compid(&self, k: usize) -> Option<u8> {
        self.leader_compids.get(k).copied().flatten()
    }

    pub fn counters(&self) -> &GcsCounters {
        &self.counters
    }

    fn queue(&self, compid: u8, msg: MavMessage) {
        if self.out.try_send(Outgoing::From(compid, msg)).is_err() {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// COMMAND_ACK from component `compid`.
    pub fn ack(&self, compid: u8, command: MavCmd, result: MavResult) {
        self.queue(
            compid,
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }),
        );
    }

    /// COMMAND_ACK from swarmctl's component.
    pub fn ack_swarm(&self, command: MavCmd, result: MavResult) {
        self.ack(self.swarm_compid, command, result);
    }

    /// STATUSTEXT from swarmctl's component (split into 50-byte chunks).
    pub fn text(&self, severity: MavSeverity, text: &str) {
        self.text_from(self.swarm_compid, severity, text);
    }

    /// STATUSTEXT from component `compid`.
    pub fn text_from(&self, compid: u8, severity: MavSeverity, text: &str) {
        for m in statustext(severity, text) {
            self.queue(compid, m);
        }
    }

    /// A message from leader `k`'s component (dropped if the leader is not exposed).
    pub fn leader_msg(&self, k: usize, msg: MavMessage) {
        if let Some(c) = self.leader_compid(k) {
            self.queue(c, msg);
        }
    }

    /// Publish the loop's latest view (never waits).
    pub fn publish(&self, view: View) {
        self.view.send_replace(view);
    }

    /// Let queued messages out, then stop the task (bounded wait).
    pub async fn close(mut self) {
        tokio::time::sleep(Duration::from_millis(150)).await;
        if let Some(t) = self.task.take() {
            t.abort();
            let _ = t.await;
        }
    }
}

impl Drop for GcsLink {
    fn drop(&mut self) {
        if let Some(t) = self.task.take() {
            t.abort();
        }
    }
}

/// STATUSTEXT messages for `text` (50-byte chunks, at most 4).
fn statustext(severity: MavSeverity, text: &str) -> Vec<MavMessage> {
    let bytes = text.as_bytes();
    bytes
        .chunks(50)
        .take(4)
        .map(|c| {
            let mut a = [0u8; 50];
            a[..c.len()].copy_from_slice(c);
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: a.into(),
            })
        })
        .collect()
}

fn name10(s: &str) -> mavlink::types::CharArray<10> {
    let mut a = [0u8; 10];
    let b = s.as_bytes();
    let n = b.len().min(10);
    a[..n].copy_from_slice(&b[..n]);
    a.into()
}

/// Open the GCS endpoint and start its task (inside a tokio runtime).
pub fn spawn(setup: GcsSetup) -> Result<GcsLink, GcsError> {
    let endpoint = setup.endpoint;
    let sock_err = |action: &'static str, source: std::io::Error| GcsError::Socket {
        endpoint,
        action,
        source,
    };
    let (bind, peer) = match endpoint {
        Endpoint::UdpOut(target) => (local_bind_for(target), Some(target)),
        Endpoint::UdpIn(listen) => (listen, None),
    };
    let std_sock = std::net::UdpSocket::bind(bind).map_err(|e| sock_err("bind", e))?;
    std_sock
        .set_nonblocking(true)
        .map_err(|e| sock_err("set non-blocking", e))?;
    let local_addr = std_sock
        .local_addr()
        .map_err(|e| sock_err("read the local address", e))?;
    let sock = UdpSocket::from_std(std_sock).map_err(|e| sock_err("register with tokio", e))?;

    let s = &setup.settings;
    let leader_compids: Vec<Option<u8>> = (0..setup.leader_names.len())
        .map(|k| {
            let c = s.leader_compid_base as usize + k;
            (c <= 255 && c != s.compid as usize).then_some(c as u8)
        })
        .collect();
    let hidden = leader_compids.iter().filter(|c| c.is_none()).count();
    if hidden > 0 {
        warn!(
            hidden,
            "leaders without a GCS component id (base {} + index passes 255 or hits compid {})",
            s.leader_compid_base,
            s.compid
        );
    }
    let (req_tx, req_rx) = mpsc::channel(64);
    let (out_tx, out_rx) = mpsc::channel(1024);
    let (view_tx, view_rx) = watch::channel(View::default());
    let counters = Arc::new(GcsCounters::default());
    info!(endpoint = %endpoint, local = %local_addr, sysid = setup.own_sysid, compid = s.compid, "GCS link open");
    let swarm_compid = s.compid;
    let n_vehicles = setup.links.len();
    let task = Task {
        sock,
        peer,
        learn_peer: peer.is_none(),
        own_sysid: setup.own_sysid,
        swarm_compid,
        leader_compids: leader_compids.clone(),
        leader_names: setup.leader_names.clone(),
        limits: setup.limits,
        settings: setup.settings,
        links: setup.links,
        tap: setup.tap,
        req_tx,
        counters: counters.clone(),
        start: Instant::now(),
        seq_own: [0u8; 256],
        seq_vehicle: vec![0u8; n_vehicles],
        fwd: vec![Forwarded::default(); n_vehicles],
        missions: vec![None; leader_compids.len()],
        uploads: vec![None; leader_compids.len()],
        last_bad_text: None,
    };
    let handle = tokio::spawn(task.run(out_rx, view_rx));
    Ok(GcsLink {
        requests: req_rx,
        out: out_tx,
        view: view_tx,
        counters,
        local_addr,
        swarm_compid,
        leader_compids,
        task: Some(handle),
    })
}

fn local_bind_for(target: SocketAddr) -> SocketAddr {
    let ip: IpAddr = match (target.ip(), target.ip().is_loopback()) {
        (IpAddr::V4(_), true) => Ipv4Addr::LOCALHOST.into(),
        (IpAddr::V4(_), false) => Ipv4Addr::UNSPECIFIED.into(),
        (IpAddr::V6(_), true) => Ipv6Addr::LOCALHOST.into(),
        (IpAddr::V6(_), false) => Ipv6Addr::UNSPECIFIED.into(),
    };
    SocketAddr::new(ip, 0)
}

/// What was last forwarded of one vehicle (arrival times of the samples).
#[derive(Debug, Clone, Copy, Default)]
struct Forwarded {
    position: Option<Instant>,
    attitude: Option<Instant>,
    heartbeat: Option<Instant>,
    landed_sent: Option<Instant>,
}

/// A mission upload in progress (one per leader).
#[derive(Debug, Clone)]
struct Upload {
    count: u16,
    items: Vec<Waypoint>,
    last_request: Instant,
    retries: u32,
}

const UPLOAD_RETRY: Duration = Duration::from_millis(1000);
const UPLOAD_RETRIES: u32 = 5;

struct Task {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    learn_peer: bool,
    own_sysid: u8,
    swarm_compid: u8,
    leader_compids: Vec<Option<u8>>,
    leader_names: Vec<String>,
    limits: Limits,
    settings: GcsSettings,
    links: Vec<LinkHandle>,
    tap: Option<mpsc::Receiver<Vec<u8>>>,
    req_tx: mpsc::Sender<Request>,
    counters: Arc<GcsCounters>,
    start: Instant,
    seq_own: [u8; 256],
    seq_vehicle: Vec<u8>,
    fwd: Vec<Forwarded>,
    missions: Vec<Option<Vec<Waypoint>>>,
    uploads: Vec<Option<Upload>>,
    last_bad_text: Option<Instant>,
}

/// The next raw frame of the tap; pending forever without one.
async fn recv_tap(tap: &mut Option<mpsc::Receiver<Vec<u8>>>) -> Option<Vec<u8>> {
    match tap {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

fn interval(period: Duration) -> tokio::time::Interval {
    let mut i = tokio::time::interval(period);
    i.set_missed_tick_behavior(MissedTickBehavior::Skip);
    i
}

impl Task {
    async fn run(mut self, mut out_rx: mpsc::Receiver<Outgoing>, view_rx: watch::Receiver<View>) {
        let mut buf = vec![0u8; 65_536];
        let mut hb = interval(Duration::from_secs(1));
        let mut leader_tick = interval(Duration::from_secs_f64(
            1.0 / self.settings.leader_position_hz,
        ));
        let fwd_period = if self.settings.forward_hz > 0.0 {
            Duration::from_secs_f64(1.0 / self.settings.forward_hz)
        } else {
            Duration::from_millis(5)
        };
        let mut fwd_tick = interval(fwd_period);
        loop {
            tokio::select! {
                r = self.sock.recv_from(&mut buf) => match r {
                    Ok((n, from)) => {
                        let d = buf[..n].to_vec();
                        self.on_datagram(&d, from);
                    }
                    Err(_) => tokio::time::sleep(Duration::from_millis(5)).await,
                },
                m = out_rx.recv() => match m {
                    Some(Outgoing::From(c, msg)) => self.send_own(c, &msg),
                    None => break,
                },
                _ = hb.tick() => {
                    let v = view_rx.borrow().clone();
                    self.heartbeats(&v);
                    self.status(&v);
                }
                _ = leader_tick.tick() => {
                    let v = view_rx.borrow().clone();
                    self.leader_positions(&v);
                    self.upload_retries();
                }
                f = recv_tap(&mut self.tap) => match f {
                    Some(bytes) => self.send_raw(&bytes),
                    None => self.tap = None,
                },
                _ = fwd_tick.tick(), if self.tap.is_none() => self.forward(),
            }
        }
    }

    fn time_boot_ms(&self) -> u32 {
        self.start.elapsed().as_millis() as u32
    }

    /// A vehicle's frame, relayed byte for byte.
    fn send_raw(&self, bytes: &[u8]) {
        let Some(peer) = self.peer else {
            return;
        };
        match self.sock.try_send_to(bytes, peer) {
            Ok(_) => self.counters.sent.fetch_add(1, Ordering::Relaxed),
            Err(_) => self.counters.dropped.fetch_add(1, Ordering::Relaxed),
        };
    }

    fn send_frame(&self, header: MavHeader, msg: &MavMessage) {
        let Some(peer) = self.peer else {
            return;
        };
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        match self.sock.try_send_to(raw.raw_bytes(), peer) {
            Ok(_) => self.counters.sent.fetch_add(1, Ordering::Relaxed),
            Err(_) => self.counters.dropped.fetch_add(1, Ordering::Relaxed),
        };
    }

    fn send_own(&mut self, compid: u8, msg: &MavMessage) {
        let seq = &mut self.seq_own[compid as usize];
        let header = MavHeader {
            system_id: self.own_sysid as u32,
            component_id: compid,
            sequence: *seq,
        };
        *seq = seq.wrapping_add(1);
        self.send_frame(header, msg);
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

    fn text(&mut self, compid: u8, severity: MavSeverity, text: &str) {
        for m in statustext(severity, text) {
            self.send_own(compid, &m);
        }
    }

    fn heartbeats(&mut self, v: &View) {
        let status = if v.active {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: status,
            mavlink_version: 3,
        });
        self.send_own(self.swarm_compid, &msg);
        for c in self.leader_compids.clone().into_iter().flatten() {
            self.send_own(c, &msg);
        }
    }

    fn status(&mut self, v: &View) {
        let t = self.time_boot_ms();
        let values = [
            ("closest_m", v.closest_m),
            ("coll_rows", v.collision_rows as f64),
            ("loop_ms", v.loop_ms),
            ("flying", v.flying as f64),
        ];
        for (name, value) in values {
            let msg = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms: t,
                value: value as f32,
                name: name10(name),
            });
            self.send_own(self.swarm_compid, &msg);
        }
    }

    fn leader_positions(&mut self, v: &View) {
        let t = self.time_boot_ms();
        for (k, c) in self.leader_compids.clone().into_iter().enumerate() {
            let (Some(c), Some(Some((p, vel)))) = (c, v.leaders.get(k)) else {
                continue;
            };
            let p = frames::enu_to_ned(*p);
            let vel = frames::enu_to_ned(*vel);
            let msg = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                vx: vel.x as f32,
                vy: vel.y as f32,
                vz: vel.z as f32,
            });
            self.send_own(c, &msg);
        }
    }

    /// Forward every vehicle's newest telemetry not yet sent.
    fn forward(&mut self) {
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
                    let p = frames::enu_to_ned(p);
                    let v = frames::enu_to_ned(v);
                    let msg = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                        time_boot_ms: s.position_time_boot_ms,
                        x: p.x as f32,
                        y: p.y as f32,
                        z: p.z as f32,
                        vx: v.x as f32,
                        vy: v.y as f32,
                        vz: v.z as f32,
                    });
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

    fn on_datagram(&mut self, d: &[u8], from: SocketAddr) {
        let mut reader = MavlinkReader::with_capacity(d.len(), d);
        let mut consumed = 0usize;
        let mut msgs = Vec::new();
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            consumed += raw_len(&raw);
            match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                Ok(m) => msgs.push((raw.system_id() as u8, raw.component_id(), m)),
                Err(_) => {
                    self.counters.bad.fetch_add(1, Ordering::Relaxed);
                    self.note_bad(raw.system_id() as u8, raw.message_id());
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
            if self.learn_peer && self.peer != Some(from) {
                info!(peer = %from, "GCS speaks from this address");
                self.peer = Some(from);
            }
            self.on_message(sysid, compid, m);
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
    fn addressee(&self, sys: u8, comp: u8) -> Option<Option<usize>> {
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

    fn wrong_target(&self) {
        self.counters.wrong_target.fetch_add(1, Ordering::Relaxed);
    }

    fn reject(&mut self, compid: u8, text: &str) {
        self.counters.rejected.fetch_add(1, Ordering::Relaxed);
        warn!("GCS: {text}");
        self.text(compid, MavSeverity::MAV_SEVERITY_WARNING, text);
    }

    fn ack(&mut self, compid: u8, command: MavCmd, result: MavResult) {
        self.send_own(
            compid,
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }),
        );
    }

    fn request(&mut self, compid: u8, command: Option<MavCmd>, r: Request) {
        if self.req_tx.try_send(r).is_err() {
            match command {
                Some(c) => self.ack(compid, c, MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
                None => self.reject(compid, "busy: set-point dropped"),
            }
        }
    }

    // MISSION_ITEM / MISSION_REQUEST are deprecated but still sent by older clients.
    #[allow(deprecated)]
    fn on_message(&mut self, _sysid: u8, _compid: u8, m: MavMessage) {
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
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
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
                // Local frames: x, y are metres * 1e4.
                let xy = (it.x as f64 * 1e-4, it.y as f64 * 1e-4);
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
                        target_system: _sysid,
                        target_component: _compid,
                    }),
                );
            }
            MavMessage::MISSION_REQUEST_INT(r) => {
                let Some(Some(k)) = self.addressee(r.target_system, r.target_component) else {
                    return self.wrong_target();
                };
                self.send_item(k, r.target_component, r.seq, _sysid, _compid);
            }
            MavMessage::MISSION_REQUEST(r) => {
                let Some(Some(k)) = self.addressee(r.target_system, r.target_component) else {
                    return self.wrong_target();
                };
                self.send_item(k, r.target_component, r.seq, _sysid, _compid);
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

    fn mission_ack(&mut self, compid: u8, r: MavMissionResult) {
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

    fn upload_retries(&mut self) {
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
        if it.frame != MavFrame::MAV_FRAME_LOCAL_NED {
            return fail(
                self,
                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
                format!("frame {:?} (use LOCAL_NED)", it.frame),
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
        let p = frames::ned_to_enu(Vector3::new(xy.0, xy.1, it.z as f64));
        if let Err(e) = self.limits.check(k, p) {
            let r = if !(it.z as f64).is_finite() {
                MavMissionResult::MAV_MISSION_INVALID_PARAM7
            } else {
                MavMissionResult::MAV_MISSION_INVALID
            };
            return fail(self, r, e);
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

    fn on_command(&mut self, sys: u8, comp: u8, cmd: MavCmd, p: [f32; 7]) {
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

fn raw_len(raw: &MAVLinkMessageRaw) -> usize {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes().len(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes().len(),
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

    #[test]
    fn statustext_chunks() {
        let long = "x".repeat(120);
        let m = statustext(MavSeverity::MAV_SEVERITY_INFO, &long);
        assert_eq!(m.len(), 3);
        let MavMessage::STATUSTEXT(s) = &m[2] else {
            panic!("not a STATUSTEXT")
        };
        assert_eq!(s.text.to_str().unwrap(), "x".repeat(20));
    }
}
