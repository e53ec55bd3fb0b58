//! # The ground-station face of swarmctl
//!
//! On the GCS link (`[gcs] endpoint`, default `udpout:127.0.0.1:14550`) swarmctl looks like one
//! MAVLink system, `[link] own_sysid` (default 250), with these components:
//!
//! | component | id (default) | what it is |
//! |---|---|---|
//! | swarmctl | `[gcs] compid` = 191 (MAV_COMP_ID_ONBOARD_COMPUTER) | HEARTBEAT with MAV_TYPE_ONBOARD_CONTROLLER and MAV_AUTOPILOT_INVALID at 1 Hz; swarm commands; NAMED_VALUE_FLOAT status at 1 Hz; STATUSTEXT |
//! | leader k (0-based, config order) | the k-th of MAVLink's private ids from `leader_compid_base` = 25, 68 skipped ([`ids`]) | HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz; LOCAL_POSITION_NED of the leader's reference at 10 Hz; SET_POSITION_TARGET_LOCAL_NED; the mission protocol; MAV_CMD_MISSION_START |
//!
//! Leaders past the private range (74 with the defaults) are not exposed (logged). With `[origin]`
//! each exposed leader also sends GLOBAL_POSITION_INT with its LOCAL_POSITION_NED and
//! HOME_POSITION (the origin) at 1 Hz, so a ground station draws it on its map (`global.rs`).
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
//! * **signing and authorization**: with `[gcs] signing_key_file` every frame sent is signed
//!   (`socket.rs` `send_frame`; relayed frames are signed anew) and a frame received is looked at
//!   only if [`crate::link::signing::Signing::check`] accepts it (`requests.rs` `on_datagram`);
//!   `[gcs] allowed_sysids` drops commands, set-points and mission uploads of other senders there
//!   too. Refusals are counted ([`GcsCounters::not_allowed`], [`GcsLink::signing_stats`]).
//! * **tlog**: with [`GcsSetup::tlog`] every frame sent to the GCS (our components' frames and the
//!   relayed vehicle frames, as sent: signed when the link is) and every frame received from it
//!   (CRC-valid and decodable, before signing and authorization are checked) is recorded, so a
//!   replay of that file shows what the ground station saw, in both directions.
//!

mod commands;
#[cfg(test)]
mod fuzz;
mod global;
mod handle;
pub mod ids;
pub mod item_frame;
mod mission;
#[cfg(test)]
mod mission_tests;
mod relay;
mod requests;
mod socket;

pub use handle::{GcsCounters, GcsLink};
pub use requests::{Limits, Request, SwarmCommand, View, Waypoint};
pub use socket::spawn;

use tokio::sync::mpsc;

use super::settings::Gcs as GcsSettings;
use crate::config::{Endpoint, Origin};
use crate::link::{LinkHandle, Tlog};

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
    /// Every frame that crosses the GCS link, both directions (`gcs.tlog`, [`crate::link::tlog`]).
    pub tlog: Option<Tlog>,
    /// `[origin]`: the leaders also send GLOBAL_POSITION_INT and HOME_POSITION, and mission
    /// items in the global frames are accepted (converted to the local frame through it).
    pub origin: Option<Origin>,
}
