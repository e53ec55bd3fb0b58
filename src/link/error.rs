//! Link errors. Every message names the vehicle (name and system id) and its endpoint, so that a
//! log line from a swarm of a hundred links says which one failed and where it was reached.

use std::time::Duration;

use mavlink::dialects::common::{MavCmd, MavResult};

use super::signing::SigningStats;

use crate::config::Endpoint;

/// Which link: vehicle name, system id and endpoint. Displays as
/// `vehicle "x3" (sysid 3) at udpout:127.0.0.1:14543`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkId {
    pub name: String,
    pub sysid: u8,
    /// Shared, so that the errors that carry a `LinkId` stay small.
    pub endpoint: std::sync::Arc<Endpoint>,
}

impl std::fmt::Display for LinkId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "vehicle \"{}\" (sysid {}) at {}",
            self.name, self.sysid, self.endpoint
        )
    }
}

/// Errors of [`crate::link`].
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The transport (UDP socket, TCP listener, ...) could not be opened.
    #[error("{link}: cannot open the link ({action}): {source}")]
    Socket {
        link: LinkId,
        action: String,
        #[source]
        source: std::io::Error,
    },

    /// No HEARTBEAT from the vehicle's autopilot within the timeout.
    #[error(
        "{link}: no HEARTBEAT from the autopilot within {timeout:?} ({packets} valid packets \
         received from it, {bad} bad) — is the vehicle running, with this system id, at this \
         address?{}",
        if *signing { SILENT_SIGNING_HINT } else { "" }
    )]
    NoHeartbeat {
        link: LinkId,
        timeout: Duration,
        packets: u64,
        bad: u64,
        /// The link signs (`[link] signing_key_file`).
        signing: bool,
    },

    /// No accepted HEARTBEAT, but the vehicle did send frames that signing refused: the keys or
    /// the signing settings of the two ends do not match.
    #[error(
        "{link}: no correctly signed HEARTBEAT within {timeout:?}: {} unsigned, {} wrongly \
         signed and {} replayed frames refused — {hint}",
        stats.unsigned,
        stats.bad_signature,
        stats.replayed
    )]
    SigningRefused {
        link: LinkId,
        timeout: Duration,
        stats: SigningStats,
        hint: &'static str,
    },

    /// A COMMAND_LONG was never acknowledged.
    #[error(
        "{link}: no COMMAND_ACK for {command:?} after {attempts} transmissions over {waited:?}"
    )]
    CommandTimeout {
        link: LinkId,
        command: MavCmd,
        attempts: u32,
        waited: Duration,
    },

    /// The vehicle answered a command with something other than ACCEPTED.
    #[error("{link}: {command:?} answered {result:?} after {attempts} attempt(s): {hint}")]
    CommandRejected {
        link: LinkId,
        command: MavCmd,
        result: MavResult,
        attempts: u32,
        hint: String,
    },

    /// A setpoint was rejected before it left (non-finite values).
    #[error("{link}: setpoint not sent: {reason}")]
    InvalidSetpoint { link: LinkId, reason: String },

    /// An argument to a link call was out of range.
    #[error("{link}: invalid argument: {reason}")]
    InvalidArgument { link: LinkId, reason: String },

    /// The link's tasks have stopped (shutdown or every handle dropped).
    #[error("{link}: the link is closed")]
    Closed { link: LinkId },

    /// `[[vehicle]] autopilot` names another autopilot than the vehicle's HEARTBEAT.
    #[error(
        "{link}: `[[vehicle]] autopilot = \"{configured}\"` but its HEARTBEAT says {heard}; \
         set `autopilot` to what flies it (or to \"auto\"); nothing was armed"
    )]
    AutopilotMismatch {
        link: LinkId,
        configured: &'static str,
        heard: String,
    },

    /// A parameter could not be read or set as the flight needs it.
    #[error("{link}: parameter {param}: {reason}")]
    Param {
        link: LinkId,
        param: String,
        reason: String,
    },
}

impl LinkError {
    /// The link the error is about.
    pub fn link(&self) -> &LinkId {
        match self {
            LinkError::Socket { link, .. }
            | LinkError::NoHeartbeat { link, .. }
            | LinkError::SigningRefused { link, .. }
            | LinkError::CommandTimeout { link, .. }
            | LinkError::CommandRejected { link, .. }
            | LinkError::InvalidSetpoint { link, .. }
            | LinkError::InvalidArgument { link, .. }
            | LinkError::AutopilotMismatch { link, .. }
            | LinkError::Param { link, .. }
            | LinkError::Closed { link } => link,
        }
    }
}

/// A vehicle that requires signing with another key drops every frame of ours, so it may never
/// learn where to send and stay silent.
const SILENT_SIGNING_HINT: &str = " Signing is on: a vehicle that requires another key ignores \
    every frame of ours and may never answer — check that `[link] signing_key_file` holds the \
    vehicle's key.";

impl LinkError {
    /// The error of a heartbeat wait that timed out: [`LinkError::SigningRefused`] if signing
    /// refused frames from the vehicle (the likely cause), else [`LinkError::NoHeartbeat`].
    pub(crate) fn no_heartbeat(
        link: LinkId,
        timeout: Duration,
        (packets, bad): (u64, u64),
        signing: Option<SigningStats>,
    ) -> LinkError {
        let Some(stats) = signing.filter(|s| s.total() > 0) else {
            return LinkError::NoHeartbeat {
                link,
                timeout,
                packets,
                bad,
                signing: signing.is_some(),
            };
        };
        let hint = if stats.bad_signature >= stats.unsigned.max(stats.replayed) {
            "the vehicle signs with another key: check `[link] signing_key_file` against the \
             vehicle's key"
        } else if stats.unsigned >= stats.replayed {
            "the vehicle does not sign: give it the key (swarm-sitl `[sitl] signing_key_file`, \
             the autopilot's MAVLink signing) or remove `[link] signing_key_file`"
        } else {
            "the vehicle's signing timestamps are older than ones already seen: check its clock"
        };
        LinkError::SigningRefused {
            link,
            timeout,
            stats,
            hint,
        }
    }
}
