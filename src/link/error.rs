//! Link errors. Every message names the vehicle (name and system id) and its endpoint, so that a
//! log line from a swarm of a hundred links says which one failed and where it was reached.

use std::time::Duration;

use mavlink::dialects::common::{MavCmd, MavResult};

use crate::config::Endpoint;

/// Which link: vehicle name, system id and endpoint. Displays as
/// `vehicle "x3" (sysid 3) at udpout:127.0.0.1:14543`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkId {
    pub name: String,
    pub sysid: u8,
    pub endpoint: Endpoint,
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
    /// The UDP socket could not be opened.
    #[error("{link}: cannot open the UDP socket ({action}): {source}")]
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
         address?"
    )]
    NoHeartbeat {
        link: LinkId,
        timeout: Duration,
        packets: u64,
        bad: u64,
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
}

impl LinkError {
    /// The link the error is about.
    pub fn link(&self) -> &LinkId {
        match self {
            LinkError::Socket { link, .. }
            | LinkError::NoHeartbeat { link, .. }
            | LinkError::CommandTimeout { link, .. }
            | LinkError::CommandRejected { link, .. }
            | LinkError::InvalidSetpoint { link, .. }
            | LinkError::InvalidArgument { link, .. }
            | LinkError::Closed { link } => link,
        }
    }
}
