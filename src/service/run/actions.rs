//! What a tick asks for, and what comes back: the loop never talks to a vehicle or the GCS
//! itself; it returns [`Action`]s that the driver hands to the links (setpoints, latest wins),
//! to spawned command tasks (mode, arm, land, disarm: they wait for ACKs) and to the GCS
//! queues. Command tasks report back as [`Event`]s.

use mavlink::dialects::common::{MavMessage, MavSeverity};

use super::plan::{PlanJob, Planned};
use crate::link::{LinkError, MavCmd, MavResult, RateSetpoint, Snapshot};
use crate::service::gcs::View;

/// The latest telemetry of one vehicle, as the tick sees it.
#[derive(Debug, Clone, Copy)]
pub(super) struct Telemetry {
    pub snap: Snapshot,
    /// Silent longer than the link-loss timeout.
    pub lost: bool,
}

/// A command task's answer.
#[derive(Debug)]
pub(super) enum Event {
    BroughtUp(usize, Result<(), LinkError>),
    LandSent(usize, Result<(), LinkError>),
    /// A disarm sweep ([`Action::AbortBringUp`]) is over.
    Aborted,
    /// The transitions of an [`Action::Plan`], planned off the tick.
    Planned(Planned),
}

/// Which of swarmctl's GCS components speaks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum From {
    /// swarmctl's own component.
    Swarm,
    /// Leader `k`'s component (swarmctl's if the leader is not exposed).
    Leader(usize),
    /// This component id.
    Comp(u8),
}

#[derive(Debug, Clone)]
pub(super) enum Action {
    /// The newest rate setpoint of vehicle `i` (latest wins).
    Setpoint(usize, RateSetpoint),
    /// OFFBOARD, then arm; answered by [`Event::BroughtUp`].
    BringUp(usize),
    /// NAV_LAND; answered by [`Event::LandSent`].
    Land(usize),
    /// Disarm (forced with the magic value); nobody waits for it.
    Disarm {
        vehicle: usize,
        force: bool,
    },
    /// Disarm every armed vehicle; answered by [`Event::Aborted`], and finished before shutdown.
    AbortBringUp,
    Ack {
        from: From,
        cmd: MavCmd,
        result: MavResult,
    },
    Text {
        from: From,
        severity: MavSeverity,
        text: String,
    },
    /// A message from leader `k`'s component.
    LeaderMsg(usize, Box<MavMessage>),
    View(View),
    /// Plan these transitions on a blocking thread; answered by [`Event::Planned`].
    Plan(Box<PlanJob>),
}

/// The actions of one tick, in order.
#[derive(Debug, Default)]
pub(super) struct Actions(pub Vec<Action>);

impl Actions {
    pub fn push(&mut self, a: Action) {
        self.0.push(a);
    }

    /// STATUSTEXT from swarmctl's component.
    pub fn say(&mut self, severity: MavSeverity, text: impl Into<String>) {
        self.text(From::Swarm, severity, text);
    }

    pub fn text(&mut self, from: From, severity: MavSeverity, text: impl Into<String>) {
        self.push(Action::Text {
            from,
            severity,
            text: text.into(),
        });
    }

    /// COMMAND_ACK from swarmctl's component.
    pub fn ack(&mut self, cmd: MavCmd, result: MavResult) {
        self.push(Action::Ack {
            from: From::Swarm,
            cmd,
            result,
        });
    }

    pub fn take(&mut self) -> Vec<Action> {
        std::mem::take(&mut self.0)
    }
}
