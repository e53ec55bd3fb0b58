//! # One MAVLink 2 UDP link per vehicle, PX4-offboard style
//!
//! The link knows nothing of the control law. It turns a vehicle's MAVLink stream into a
//! [`Snapshot`] in the controller's frames (ENU world, FLU body — converted **once**, here, with
//! [`crate::model::frames`]) and turns the service's requests into MAVLink: body-rate + thrust
//! setpoints ([`LinkHandle::send_attitude_target`]) and acknowledged commands
//! ([`LinkHandle::command_long`] and the PX4 helpers built on it). What differs for an
//! ArduCopter (modes, GUID_OPTIONS, landing) is decided per vehicle in one place, [`Dialect`].
//!
//! ## Tasks and back-pressure
//!
//! [`spawn`] opens the link's own UDP socket (module `wire`) and starts three tokio tasks:
//!
//! * **receiver** — reads datagrams, splits them into CRC-checked frames with rust-mavlink, counts
//!   bad packets (never panics on them), ignores other system ids, records frames to the tlog,
//!   updates the snapshot (a `watch` channel: readers always see the latest state, nobody waits)
//!   and fans COMMAND_ACKs out to waiting commands (a bounded `broadcast`);
//! * **heartbeat** — our own HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) at 1 Hz, so PX4 sees
//!   a live offboard peer;
//! * **setpoints** — sends each new setpoint once. The caller writes into a `watch` slot and
//!   returns at once: latest wins, nothing queues behind a slow link. The link does **not** repeat
//!   setpoints on its own: if the control loop stops, the vehicle must notice (PX4's offboard-loss
//!   failsafe), so streaming is the service's job.
//!
//! Sends are non-blocking `send_to` on a duplicated std socket, so no call on one link can wait on
//! another link, and a dead vehicle costs nothing but its retransmissions. Commands on one link are
//! serialized (PX4 handles one at a time and COMMAND_ACK carries only the command id).
//!
//! ## Endpoints
//!
//! * `udpout:HOST:PORT`: bind an ephemeral port (loopback for a loopback target) and send to
//!   HOST:PORT; the vehicle answers whoever talks to it (swarm-sitl's `bind`, PX4 with a remote
//!   port configured).
//! * `udpin:HOST:PORT`: bind HOST:PORT and reply to the address the vehicle last spoke from (PX4
//!   SITL sends to 14540 + i). Sends before the vehicle has spoken are dropped and counted
//!   ([`LinkStats::no_peer`]). The peer is learned only from CRC-valid frames of the vehicle's
//!   system id, so stray traffic cannot hijack the link.
//! * `tcpout:` / `tcpin:` / `serial:` (and the other spellings of [`Endpoint::parse`]): a byte
//!   stream owned by one more task ([`stream`]), framed by rust-mavlink's stream reader and
//!   reconnected when it breaks; sends while it is down are dropped and counted as `no_peer`.
//!
//! ## Stopping
//!
//! The tasks stop when `shutdown` turns `true` **or its sender is dropped**, or when every
//! [`LinkHandle`] clone is dropped. [`LinkHandle::join`] waits for them; a [`Tlog`] is flushed with
//! [`Tlog::close`] after the links are joined.

pub mod ardupilot;
mod command;
mod dialect;
pub mod error;
#[cfg(test)]
mod fuzz;
pub mod px4;
pub mod signing;
pub mod stream;
pub mod tlog;
mod wire;

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
    HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
};
use nalgebra::{UnitQuaternion, Vector3};
use tokio::sync::{broadcast, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::config::Endpoint;
use crate::model::frames;

pub use dialect::Dialect;
pub use error::{LinkError, LinkId};
pub use mavlink::dialects::common::{MavCmd, MavLandedState, MavResult};
pub use px4::Px4Mode;
pub use tlog::Tlog;

use wire::Shared;
pub(crate) use wire::{local_bind_for, split_datagram};

/// Tunables of a link. Every field has a documented default ([`LinkSettings::default`]).
#[derive(Debug, Clone)]
pub struct LinkSettings {
    /// Our system id. Default 250.
    pub own_sysid: u8,
    /// Our component id. Default 190.
    pub own_compid: u8,
    /// The vehicle's autopilot component (target of commands and setpoints). Default 1.
    pub vehicle_compid: u8,
    /// A heartbeat older than this is stale: [`LinkHandle::wait_heartbeat`] waits for a newer
    /// one, [`LinkHandle::heartbeat_alive`] turns false; also the natural start-up timeout for the
    /// service. Default 3 s (PX4 sends 1 Hz).
    pub heartbeat_timeout: Duration,
    /// A vehicle silent (no valid packet) for longer is lost ([`LinkHandle::is_lost`]).
    /// Default 1 s.
    pub link_loss_timeout: Duration,
    /// Rate requested for LOCAL_POSITION_NED and ATTITUDE_QUATERNION by
    /// [`LinkHandle::request_telemetry`]. Default 100 Hz (what the model-following setpoints need).
    pub telemetry_hz: f32,
    /// Rate requested for EXTENDED_SYS_STATE. Default 2 Hz.
    pub extended_sys_state_hz: f32,
    /// Period of our own HEARTBEAT. Default 1 s.
    pub heartbeat_period: Duration,
    /// Transmissions of one COMMAND_LONG before giving up (confirmation 0, 1, ...). Default 6.
    pub command_attempts: u32,
    /// Wait for COMMAND_ACK before retransmitting. Default 250 ms.
    pub command_retry_interval: Duration,
    /// Arming (and OFFBOARD) attempts while the vehicle answers TEMPORARILY_REJECTED. Default 6.
    pub arm_attempts: u32,
    /// First back-off between arming (and OFFBOARD) attempts, doubled each time up to `arm_backoff_max`.
    /// Default 250 ms.
    pub arm_backoff: Duration,
    /// Default 2 s.
    pub arm_backoff_max: Duration,
    /// Optional tap: every valid frame from the vehicle's system id is copied here unchanged
    /// (bounded; a full tap drops frames rather than slowing the link). The GCS forwarder uses it
    /// to relay telemetry byte for byte, as mavlink-router does. Default none.
    pub tap: Option<tokio::sync::mpsc::Sender<Vec<u8>>>,
    /// MAVLink 2 signing key (`[link] signing_key_file`): sign every frame sent and accept only
    /// correctly signed, fresh frames ([`signing`]). Default none (unsigned).
    pub signing: Option<signing::SigningKey>,
    /// `[[vehicle]] autopilot`: the vehicle's [`Dialect`], or `Auto` to take it from its
    /// HEARTBEAT. Default PX4.
    pub autopilot: crate::config::Autopilot,
}

impl Default for LinkSettings {
    fn default() -> Self {
        LinkSettings {
            own_sysid: px4::DEFAULT_OWN_SYSID,
            own_compid: px4::DEFAULT_OWN_COMPID,
            vehicle_compid: px4::AUTOPILOT_COMPID,
            heartbeat_timeout: Duration::from_secs(3),
            link_loss_timeout: Duration::from_secs(1),
            telemetry_hz: 100.0,
            extended_sys_state_hz: 2.0,
            heartbeat_period: Duration::from_secs(1),
            command_attempts: 6,
            command_retry_interval: Duration::from_millis(250),
            arm_attempts: 6,
            arm_backoff: Duration::from_millis(250),
            arm_backoff_max: Duration::from_secs(2),
            tap: None,
            signing: None,
            autopilot: crate::config::Autopilot::Px4,
        }
    }
}

/// The vehicle a link talks to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VehicleTarget {
    pub name: String,
    pub sysid: u8,
    pub endpoint: Endpoint,
}

/// The decoded autopilot HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeartbeatInfo {
    pub base_mode: MavModeFlag,
    pub custom_mode: u32,
    pub system_status: MavState,
    pub mavtype: MavType,
    pub autopilot: MavAutopilot,
    /// `base_mode` has MAV_MODE_FLAG_SAFETY_ARMED.
    pub armed: bool,
    /// PX4 main mode (custom_mode bits 16-23), see [`px4::main_mode`].
    pub px4_main_mode: u8,
    /// PX4 sub mode (bits 24-31), see [`px4::auto_sub_mode`].
    pub px4_sub_mode: u8,
    /// Custom mode enabled and the mode that takes our setpoints: OFFBOARD for PX4, GUIDED or
    /// GUIDED_NOGPS when the autopilot field is ArduPilotMega ([`Dialect::takes_setpoints`]).
    pub offboard: bool,
    pub received: Instant,
}

impl HeartbeatInfo {
    fn from_msg(hb: &HEARTBEAT_DATA, received: Instant) -> HeartbeatInfo {
        let mode = Px4Mode::from_custom_mode(hb.custom_mode);
        let custom = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED);
        HeartbeatInfo {
            base_mode: hb.base_mode,
            custom_mode: hb.custom_mode,
            system_status: hb.system_status,
            mavtype: hb.mavtype,
            autopilot: hb.autopilot,
            armed: hb
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            px4_main_mode: mode.main,
            px4_sub_mode: mode.sub,
            offboard: custom && Dialect::of_heartbeat(hb.autopilot).takes_setpoints(hb.custom_mode),
            received,
        }
    }

    /// The mode's name in the autopilot's own terms ("OFFBOARD", "AUTO.LAND", "GUIDED", ...).
    pub fn mode_name(&self) -> String {
        Dialect::of_heartbeat(self.autopilot).mode_name(self.custom_mode)
    }

    /// The PX4 mode (meaningful when the custom-mode flag is set).
    pub fn px4_mode(&self) -> Px4Mode {
        Px4Mode {
            main: self.px4_main_mode,
            sub: self.px4_sub_mode,
        }
    }
}

/// The latest state of a vehicle, in ENU (world) and FLU (body). Cheap to copy.
///
/// The `Instant`s are tokio (monotonic) times of arrival; before the first sample of a kind they
/// hold the link's start time and the corresponding `Option` is `None`.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    /// Arrival of the newest telemetry sample (position or attitude).
    pub received: Instant,
    /// Vehicle boot time of the newest telemetry sample.
    pub time_boot_ms: u32,
    /// ENU position, m (from LOCAL_POSITION_NED).
    pub position: Option<Vector3<f64>>,
    /// ENU velocity, m/s.
    pub velocity: Option<Vector3<f64>>,
    /// Body FLU → world ENU (from ATTITUDE_QUATERNION).
    pub attitude: Option<UnitQuaternion<f64>>,
    /// Body rates in FLU, rad/s.
    pub rates_flu: Option<Vector3<f64>>,
    /// Arrival of the position/velocity sample.
    pub position_age_ref: Instant,
    /// Vehicle boot time of the position/velocity sample.
    pub position_time_boot_ms: u32,
    /// Arrival of the attitude/rates sample.
    pub attitude_received: Instant,
    /// Vehicle boot time of the attitude/rates sample.
    pub attitude_time_boot_ms: u32,
    pub heartbeat: Option<HeartbeatInfo>,
    pub landed_state: Option<MavLandedState>,
    /// Arrival of the newest valid packet of any kind from the vehicle.
    pub last_heard: Option<Instant>,
    /// Bad packets: datagrams with bytes outside valid frames, undecodable frames, non-finite
    /// telemetry.
    pub bad_packets: u64,
    /// Valid frames from the vehicle's system id.
    pub packets: u64,
    /// Valid frames from other system ids (ignored).
    pub ignored_packets: u64,
    /// Reboots seen: telemetry whose `time_boot_ms` went back by more than
    /// [`REBOOT_BACKSTEP_MS`]. Each clears the vehicle state learnt before it (heartbeat,
    /// landed state, position, attitude), so nothing from the previous boot is acted on.
    pub reboots: u32,
}

/// A telemetry `time_boot_ms` this far behind the newest one means the autopilot restarted
/// (reordering on a radio link is far smaller).
pub const REBOOT_BACKSTEP_MS: u32 = 2000;

impl Snapshot {
    fn empty(start: Instant) -> Snapshot {
        Snapshot {
            received: start,
            time_boot_ms: 0,
            position: None,
            velocity: None,
            attitude: None,
            rates_flu: None,
            position_age_ref: start,
            position_time_boot_ms: 0,
            attitude_received: start,
            attitude_time_boot_ms: 0,
            heartbeat: None,
            landed_state: None,
            last_heard: None,
            bad_packets: 0,
            packets: 0,
            ignored_packets: 0,
            reboots: 0,
        }
    }
}

/// A body-rate + thrust setpoint in PX4's convention.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateSetpoint {
    /// Body rates (roll, pitch, yaw) in FRD, rad/s.
    pub rates_frd: [f32; 3],
    /// Normalized collective thrust, clamped to [0, 1].
    pub thrust: f32,
}

/// Sending-side counters of a link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames sent.
    pub sent: u64,
    /// Frames the socket refused (buffer full, unreachable).
    pub send_errors: u64,
    /// Frames dropped because a udpin link has not heard the vehicle yet.
    pub no_peer: u64,
    /// SET_ATTITUDE_TARGET frames sent.
    pub setpoints: u64,
}

/// A COMMAND_ACK as seen by the receiver.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ack {
    pub command: MavCmd,
    pub result: MavResult,
}

/// Handle on a running link. Cheap to clone; the link stops when the last clone is dropped or
/// on shutdown.
#[derive(Clone)]
pub struct LinkHandle {
    inner: Arc<HandleInner>,
}

struct HandleInner {
    shared: Arc<Shared>,
    target: VehicleTarget,
    snapshot: watch::Receiver<Snapshot>,
    setpoint: watch::Sender<Option<RateSetpoint>>,
    acks: broadcast::Sender<Ack>,
    /// PARAM_VALUEs from the vehicle ([`ardupilot`]'s parameter calls wait on them).
    params: broadcast::Sender<ardupilot::ParamValue>,
    command_lock: tokio::sync::Mutex<()>,
    tasks: Mutex<Vec<JoinHandle<()>>>,
    /// Dropped with the last handle: tells the tasks to stop.
    _alive: watch::Sender<()>,
}

impl std::fmt::Debug for LinkHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinkHandle")
            .field("link", &self.inner.shared.id)
            .finish()
    }
}

/// Open the link to `vehicle` and start its tasks (must be called inside a tokio runtime).
pub fn spawn(
    vehicle: VehicleTarget,
    settings: LinkSettings,
    tlog: Option<Tlog>,
    shutdown: watch::Receiver<bool>,
) -> Result<LinkHandle, LinkError> {
    let id = LinkId {
        name: vehicle.name.clone(),
        sysid: vehicle.sysid,
        endpoint: vehicle.endpoint.clone().into(),
    };
    let (shared, rx, stream_task) = Shared::open(id, settings, tlog)?;
    let shared = Arc::new(shared);
    let (snap_tx, snap_rx) = watch::channel(Snapshot::empty(shared.start));
    let (sp_tx, sp_rx) = watch::channel(None);
    let (ack_tx, _) = broadcast::channel(32);
    let (param_tx, _) = broadcast::channel(32);
    let (alive_tx, alive_rx) = watch::channel(());

    let stop = || stop_signal(shutdown.clone(), alive_rx.clone());
    let mut tasks = vec![
        tokio::spawn(receiver_task(
            shared.clone(),
            vehicle.sysid,
            rx,
            snap_tx,
            (ack_tx.clone(), param_tx.clone()),
            stop(),
        )),
        tokio::spawn(heartbeat_task(shared.clone(), stop())),
        tokio::spawn(setpoint_task(shared.clone(), vehicle.sysid, sp_rx, stop())),
    ];
    if let Some(t) = stream_task {
        tasks.push(tokio::spawn(stream::run(
            shared.id.clone(),
            t.dialer,
            t.connected,
            t.outgoing,
            t.incoming,
            stop(),
        )));
    }
    tracing::debug!(link = %shared.id, local = %shared.local_addr, "link started");
    Ok(LinkHandle {
        inner: Arc::new(HandleInner {
            shared,
            target: vehicle,
            snapshot: snap_rx,
            setpoint: sp_tx,
            acks: ack_tx,
            params: param_tx,
            command_lock: tokio::sync::Mutex::new(()),
            tasks: Mutex::new(tasks),
            _alive: alive_tx,
        }),
    })
}

/// Resolves when `shutdown` is (or turns) true or its sender is dropped, or when `alive`'s sender
/// (held by the handles) is dropped.
async fn stop_signal(mut shutdown: watch::Receiver<bool>, mut alive: watch::Receiver<()>) {
    loop {
        if *shutdown.borrow_and_update() {
            return;
        }
        tokio::select! {
            r = shutdown.changed() => if r.is_err() { return },
            r = alive.changed() => if r.is_err() { return },
        }
    }
}

async fn receiver_task(
    shared: Arc<Shared>,
    sysid: u8,
    mut rx: wire::Rx,
    snap_tx: watch::Sender<Snapshot>,
    (acks, params): (
        broadcast::Sender<Ack>,
        broadcast::Sender<ardupilot::ParamValue>,
    ),
    stop: impl std::future::Future<Output = ()>,
) {
    tokio::pin!(stop);
    let mut buf = vec![0u8; 65_536];
    let mut recv_errors = 0u64;
    let mut frames: Vec<(MavMessage, u8)> = Vec::with_capacity(8);
    loop {
        let (n, from) = tokio::select! {
            _ = &mut stop => break,
            r = rx.recv(&mut buf) => match r {
                Ok(x) => x,
                Err(e) => {
                    recv_errors += 1;
                    if recv_errors.is_power_of_two() {
                        tracing::warn!(link = %shared.id, error = %e, errors = recv_errors, "receive error");
                    }
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                }
            },
        };
        let now = Instant::now();
        frames.clear();
        let mut ignored = 0u64;
        let bad = split_datagram(&buf[..n], shared.signing.as_ref(), |f| {
            if let Some(tlog) = &shared.tlog {
                tlog.record(f.bytes);
            }
            if f.header.system_id == sysid as u32 {
                if let Some(tap) = &shared.settings.tap {
                    let _ = tap.try_send(f.bytes.to_vec());
                }
                frames.push((f.message, f.header.component_id));
            } else {
                ignored += 1;
            }
        });
        if let Some(from) = from.filter(|&f| !frames.is_empty() && shared.note_sender(f)) {
            tracing::info!(link = %shared.id, peer = %from, "vehicle speaks from this address");
        }
        let mut first_heartbeat = None;
        let mut rebooted = false;
        snap_tx.send_modify(|s| {
            s.bad_packets += bad;
            s.ignored_packets += ignored;
            if frames.is_empty() {
                return;
            }
            s.packets += frames.len() as u64;
            s.last_heard = Some(now);
            let had_heartbeat = s.heartbeat.is_some();
            let reboots = s.reboots;
            for (msg, _compid) in frames.iter() {
                apply(s, msg, now);
            }
            if !had_heartbeat {
                first_heartbeat = s.heartbeat;
            }
            rebooted = s.reboots > reboots;
        });
        if rebooted {
            tracing::warn!(link = %shared.id, "vehicle rebooted (time_boot_ms went back): its previous state is forgotten");
        }
        if let Some(hb) = first_heartbeat {
            tracing::info!(
                link = %shared.id,
                mode = %hb.mode_name(),
                armed = hb.armed,
                "first autopilot heartbeat"
            );
        }
        for (msg, _) in frames.iter() {
            if let MavMessage::COMMAND_ACK(a) = msg {
                // No receiver waiting is fine.
                let _ = acks.send(Ack {
                    command: a.command,
                    result: a.result,
                });
            } else if let Some(v) = ardupilot::ParamValue::of(msg) {
                let _ = params.send(v);
            }
        }
    }
    shared.closed.store(true, Ordering::Release);
    tracing::debug!(link = %shared.id, "receiver stopped");
}

/// Fold one message from the vehicle into the snapshot; frames are converted here, once.
fn apply(s: &mut Snapshot, msg: &MavMessage, now: Instant) {
    let boot_ms = match msg {
        MavMessage::LOCAL_POSITION_NED(p) => Some(p.time_boot_ms),
        MavMessage::ATTITUDE_QUATERNION(a) => Some(a.time_boot_ms),
        _ => None,
    };
    if let Some(ms) = boot_ms {
        if ms.saturating_add(REBOOT_BACKSTEP_MS) < s.time_boot_ms {
            forget_previous_boot(s);
        }
    }
    match msg {
        MavMessage::LOCAL_POSITION_NED(p) => {
            let pos = Vector3::new(p.x as f64, p.y as f64, p.z as f64);
            let vel = Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64);
            if !(pos.iter().all(|v| v.is_finite()) && vel.iter().all(|v| v.is_finite())) {
                s.bad_packets += 1;
                return;
            }
            s.position = Some(frames::ned_to_enu(pos));
            s.velocity = Some(frames::ned_to_enu(vel));
            s.position_age_ref = now;
            s.position_time_boot_ms = p.time_boot_ms;
            s.received = now;
            s.time_boot_ms = p.time_boot_ms;
        }
        MavMessage::ATTITUDE_QUATERNION(a) => {
            let rates = Vector3::new(a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64);
            let Some(q) = frames::quat_from_wxyz([a.q1, a.q2, a.q3, a.q4]) else {
                s.bad_packets += 1;
                return;
            };
            if !rates.iter().all(|v| v.is_finite()) {
                s.bad_packets += 1;
                return;
            }
            s.attitude = Some(frames::attitude_ned_frd_to_enu_flu(&q));
            s.rates_flu = Some(frames::frd_to_flu(rates));
            s.attitude_received = now;
            s.attitude_time_boot_ms = a.time_boot_ms;
            s.received = now;
            s.time_boot_ms = a.time_boot_ms;
        }
        // Only the autopilot's heartbeat describes the vehicle (not a camera or a GCS that
        // shares its system id).
        MavMessage::HEARTBEAT(hb) if hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID => {
            s.heartbeat = Some(HeartbeatInfo::from_msg(hb, now));
        }
        MavMessage::EXTENDED_SYS_STATE(e) => {
            s.landed_state = Some(e.landed_state);
        }
        _ => {}
    }
}

/// The vehicle restarted: drop what it said before, so it must announce its mode, arming and
/// state afresh before anything is decided from them.
fn forget_previous_boot(s: &mut Snapshot) {
    s.reboots += 1;
    s.heartbeat = None;
    s.landed_state = None;
    s.position = None;
    s.velocity = None;
    s.attitude = None;
    s.rates_flu = None;
    s.time_boot_ms = 0;
}

async fn heartbeat_task(shared: Arc<Shared>, stop: impl std::future::Future<Output = ()>) {
    tokio::pin!(stop);
    let mut tick = tokio::time::interval(shared.settings.heartbeat_period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    loop {
        tokio::select! {
            _ = &mut stop => break,
            _ = tick.tick() => { shared.send(&msg); }
        }
    }
}

async fn setpoint_task(
    shared: Arc<Shared>,
    sysid: u8,
    mut rx: watch::Receiver<Option<RateSetpoint>>,
    stop: impl std::future::Future<Output = ()>,
) {
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            r = rx.changed() => {
                if r.is_err() {
                    break;
                }
                let sp = *rx.borrow_and_update();
                if let Some(sp) = sp {
                    let msg = attitude_target_msg(&shared, sysid, sp);
                    if shared.send(&msg) {
                        shared.counters.setpoints.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
    }
}

/// SET_ATTITUDE_TARGET for a body-rate + thrust setpoint: attitude ignored (type_mask bit 7),
/// identity quaternion in the ignored field, FRD rates, thrust clamped to [0, 1].
fn attitude_target_msg(shared: &Shared, sysid: u8, sp: RateSetpoint) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: shared.time_boot_ms(),
        q: [1.0, 0.0, 0.0, 0.0],
        body_roll_rate: sp.rates_frd[0],
        body_pitch_rate: sp.rates_frd[1],
        body_yaw_rate: sp.rates_frd[2],
        thrust: sp.thrust.clamp(0.0, 1.0),
        target_system: sysid,
        target_component: shared.settings.vehicle_compid,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
    })
}

impl LinkHandle {
    /// Which link this is (for messages).
    pub fn id(&self) -> &LinkId {
        &self.inner.shared.id
    }

    pub fn target(&self) -> &VehicleTarget {
        &self.inner.target
    }

    pub fn settings(&self) -> &LinkSettings {
        &self.inner.shared.settings
    }

    /// The local address of the link's socket (the bound address for udpin, useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.inner.shared.local_addr
    }

    /// Where frames go now (`None` for a udpin link that has not heard the vehicle yet).
    pub fn peer(&self) -> Option<SocketAddr> {
        self.inner.shared.peer()
    }

    /// The link's t = 0 (SET_ATTITUDE_TARGET.time_boot_ms counts from it).
    pub fn started(&self) -> Instant {
        self.inner.shared.start
    }

    /// The latest snapshot (a copy; never waits).
    pub fn snapshot(&self) -> Snapshot {
        *self.inner.snapshot.borrow()
    }

    /// A receiver that can `.changed().await` on new telemetry.
    pub fn subscribe(&self) -> watch::Receiver<Snapshot> {
        self.inner.snapshot.clone()
    }

    /// Sending-side counters.
    pub fn stats(&self) -> LinkStats {
        let c = &self.inner.shared.counters;
        LinkStats {
            sent: c.sent.load(Ordering::Relaxed),
            send_errors: c.send_errors.load(Ordering::Relaxed),
            no_peer: c.no_peer.load(Ordering::Relaxed),
            setpoints: c.setpoints.load(Ordering::Relaxed),
        }
    }

    /// Frames refused by signing (`None`: the link does not sign).
    pub fn signing_stats(&self) -> Option<signing::SigningStats> {
        self.inner.shared.signing.as_ref().map(|s| s.stats())
    }

    /// No valid packet from the vehicle for longer than `link_loss_timeout` at `now` (counted
    /// from the link's start before the first packet).
    pub fn is_lost(&self, now: Instant) -> bool {
        let last = self
            .snapshot()
            .last_heard
            .unwrap_or(self.inner.shared.start);
        now.saturating_duration_since(last) > self.inner.shared.settings.link_loss_timeout
    }

    /// An autopilot heartbeat arrived within `heartbeat_timeout` of `now`.
    pub fn heartbeat_alive(&self, now: Instant) -> bool {
        self.snapshot().heartbeat.is_some_and(|h| {
            now.saturating_duration_since(h.received)
                <= self.inner.shared.settings.heartbeat_timeout
        })
    }

    /// Whether the link's receiver has stopped.
    pub fn is_closed(&self) -> bool {
        self.inner.shared.closed.load(Ordering::Acquire)
    }

    /// Hand the latest body-rate + thrust setpoint to the link. Never blocks: the setpoint task
    /// sends it as SET_ATTITUDE_TARGET, and a newer setpoint replaces one not yet sent. Thrust is
    /// clamped to [0, 1]; non-finite rates or thrust are refused (nothing is sent).
    pub fn send_attitude_target(&self, sp: RateSetpoint) -> Result<(), LinkError> {
        if !(sp.rates_frd.iter().all(|v| v.is_finite()) && sp.thrust.is_finite()) {
            return Err(LinkError::InvalidSetpoint {
                link: self.id().clone(),
                reason: format!(
                    "non-finite body rates {:?} or thrust {}",
                    sp.rates_frd, sp.thrust
                ),
            });
        }
        if self.is_closed() {
            return Err(LinkError::Closed {
                link: self.id().clone(),
            });
        }
        self.inner
            .setpoint
            .send(Some(sp))
            .map_err(|_| LinkError::Closed {
                link: self.id().clone(),
            })
    }

    /// Send any other message to the vehicle now, framed with our ids (an escape hatch; the
    /// setpoint and command paths above are the normal ones). Never blocks; returns whether the
    /// frame left (false before a udpin link has heard the vehicle, or on a socket error).
    pub fn send_message(&self, msg: &MavMessage) -> bool {
        self.inner.shared.send(msg)
    }

    /// Wait for a fresh (younger than `heartbeat_timeout`) autopilot HEARTBEAT, up to `timeout`.
    pub async fn wait_heartbeat(&self, timeout: Duration) -> Result<HeartbeatInfo, LinkError> {
        let stale_before = Instant::now()
            .checked_sub(self.inner.shared.settings.heartbeat_timeout)
            .unwrap_or(self.inner.shared.start);
        let mut rx = self.inner.snapshot.clone();
        let fresh = |s: &Snapshot| s.heartbeat.filter(|h| h.received >= stale_before);
        let waited = tokio::time::timeout(timeout, rx.wait_for(|s| fresh(s).is_some())).await;
        match waited {
            Ok(Ok(s)) => fresh(&s).ok_or_else(|| LinkError::Closed {
                link: self.id().clone(),
            }),
            Ok(Err(_)) => Err(LinkError::Closed {
                link: self.id().clone(),
            }),
            Err(_) => {
                let s = self.snapshot();
                Err(LinkError::no_heartbeat(
                    self.id().clone(),
                    timeout,
                    (s.packets, s.bad_packets),
                    self.signing_stats(),
                ))
            }
        }
    }

    /// Wait until the link's tasks have stopped (after shutdown or when the other handles are
    /// dropped). Only the first caller actually joins.
    pub async fn join(&self) {
        let tasks: Vec<JoinHandle<()>> = self
            .inner
            .tasks
            .lock()
            .map(|mut t| std::mem::take(&mut *t))
            .unwrap_or_default();
        for t in tasks {
            let _ = t.await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA};

    fn position(time_boot_ms: u32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms,
            z: -10.0,
            ..Default::default()
        })
    }

    #[test]
    fn a_telemetry_clock_that_goes_back_is_a_reboot_that_forgets_the_old_state() {
        let now = Instant::now();
        let mut s = Snapshot::empty(now);
        let hb = HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            ..Default::default()
        };
        apply(&mut s, &MavMessage::HEARTBEAT(hb), now);
        apply(&mut s, &position(120_000), now);
        // Reordering by less than the threshold is not a reboot.
        apply(&mut s, &position(120_000 - REBOOT_BACKSTEP_MS + 1), now);
        assert_eq!(s.reboots, 0);
        assert!(s.heartbeat.is_some());
        apply(&mut s, &position(800), now);
        assert_eq!(s.reboots, 1);
        assert!(
            s.heartbeat.is_none(),
            "the previous boot's mode and arming are forgotten"
        );
        assert_eq!(s.time_boot_ms, 800);
        assert!(s.position.is_some(), "the new boot's sample is kept");
        apply(&mut s, &position(900), now);
        assert_eq!(s.reboots, 1);
    }
}
