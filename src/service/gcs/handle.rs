//! The control loop's side of the GCS link: requests in, acks, texts and the view out; never waits.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::{
    MavCmd, MavMessage, MavResult, MavSeverity, COMMAND_ACK_DATA, STATUSTEXT_DATA,
};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

use super::requests::{Request, View};
use crate::link::signing::{Signing, SigningStats};

pub(super) enum Outgoing {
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
    /// Commands, set-points and mission uploads from a sysid not in `[gcs] allowed_sysids`
    /// (ignored).
    pub not_allowed: AtomicU64,
}

/// The loop's side of the GCS link. Dropping it stops the task.
pub struct GcsLink {
    pub(super) requests: mpsc::Receiver<Request>,
    pub(super) out: mpsc::Sender<Outgoing>,
    pub(super) view: watch::Sender<View>,
    pub(super) counters: Arc<GcsCounters>,
    pub(super) local_addr: SocketAddr,
    pub(super) swarm_compid: u8,
    pub(super) leader_compids: Vec<Option<u8>>,
    pub(super) signing: Option<Arc<Signing>>,
    pub(super) task: Option<JoinHandle<()>>,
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

    /// Frames refused by signing (`None`: `[gcs] signing_key_file` is not set).
    pub fn signing_stats(&self) -> Option<SigningStats> {
        self.signing.as_ref().map(|s| s.stats())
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
pub(super) fn statustext(severity: MavSeverity, text: &str) -> Vec<MavMessage> {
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

pub(super) fn name10(s: &str) -> mavlink::types::CharArray<10> {
    let mut a = [0u8; 10];
    let b = s.as_bytes();
    let n = b.len().min(10);
    a[..n].copy_from_slice(&b[..n]);
    a.into()
}

#[cfg(test)]
mod tests {
    use super::*;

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
