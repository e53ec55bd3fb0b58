//! swarm-sitl: N nonlinear quadrotors that speak MAVLink 2 over UDP like PX4.
//!
//! Layers, each testable alone:
//! - [`plant`]: the rigid body in NED/FRD (eq. 15-16), RK4, rate loop, motor lag, ground;
//! - [`ardupilot`]: the ArduCopter face of a vehicle (`--autopilot ardupilot`);
//! - [`vehicle`]: one PX4-like vehicle (modes, arming, offboard rules, failsafe, position
//!   controller, message handling and telemetry) driven by an explicit sim time;
//! - [`runner`]: sockets and the real-time loop: one physics thread steps every vehicle at
//!   `physics_hz`, per-vehicle tokio tasks receive datagrams into inboxes; shutdown is a future
//!   broadcast to every task;
//! - [`options`]: vehicles from a swarmctl config or from `--count`, and the `[sitl]` table;
//! - [`signing`]: MAVLink 2 signing required by every vehicle (`[sitl] signing_key_file`).

pub mod ardupilot;
pub mod global;
pub mod options;
pub mod plant;
pub mod runner;
pub mod signing;
pub mod vehicle;

use std::path::PathBuf;

pub use options::{Options, SitlParams, SpawnKind, VehicleSpec};
pub use runner::{run, run_with_ready, Summary};

/// Errors of swarm-sitl.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    #[error(transparent)]
    Config(#[from] swarm_config::ConfigError),
    #[error("{file}: field `{field}`: {message}")]
    Sitl {
        file: PathBuf,
        field: String,
        message: String,
    },
    #[error("bad arguments: {0}")]
    Args(String),
    #[error("vehicle sysid {sysid}: cannot bind {addr}: {source}")]
    Bind {
        sysid: u8,
        addr: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("truth log {file}: {source}")]
    Truth {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Key(#[from] swarm_config::KeyError),
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("physics thread panicked")]
    Thread,
}
