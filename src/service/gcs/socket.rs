//! The task that owns the GCS socket: sends our components' frames, heartbeats and status, and
//! drives the relay, the request decoding and the mission protocol.

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavSeverity, MavState, MavType, HEARTBEAT_DATA,
    NAMED_VALUE_FLOAT_DATA,
};
use mavlink::MavHeader;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};
use tokio::time::{Instant, MissedTickBehavior};
use tracing::{info, warn};

use super::global::{global_position_int, home_position};
use super::handle::{name10, statustext, GcsCounters, GcsLink, Outgoing};
use super::ids;
use super::mission::Upload;
use super::relay::{local_position_ned, recv_tap, Forwarded};
use super::requests::{Limits, Request, View, Waypoint};
use super::{GcsError, GcsSettings, GcsSetup};
use crate::config::{Endpoint, Origin};
use crate::link::signing::{self, Signing, SigningStats};
use crate::link::{self, LinkHandle, Tlog};

/// Open the GCS endpoint and start its task (inside a tokio runtime).
pub fn spawn(setup: GcsSetup) -> Result<GcsLink, GcsError> {
    let endpoint = setup.endpoint;
    let sock_err = |action: &'static str, source: std::io::Error| GcsError::Socket {
        endpoint: endpoint.clone(),
        action,
        source,
    };
    let (bind, peer) = match &endpoint {
        Endpoint::UdpOut(target) => (link::local_bind_for(*target), Some(*target)),
        Endpoint::UdpIn(listen) => (*listen, None),
        // Refused at load (`gcs.endpoint`); kept as an error rather than a panic.
        _ => {
            return Err(sock_err(
                "open",
                std::io::Error::other("the GCS face speaks UDP only"),
            ))
        }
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
    let leader_compids =
        ids::leader_compids(setup.leader_names.len(), s.leader_compid_base, s.compid);
    let hidden = leader_compids.iter().filter(|c| c.is_none()).count();
    if hidden > 0 {
        warn!(
            hidden,
            exposed = leader_compids.len() - hidden,
            "leaders without a GCS component id: MAVLink's private ids {}..={} from [gcs] \
             leader_compid_base = {} are used up (their vehicles still fly and are relayed)",
            ids::PRIVATE_FIRST,
            ids::PRIVATE_LAST,
            s.leader_compid_base,
        );
    }
    let (req_tx, req_rx) = mpsc::channel(64);
    let (out_tx, out_rx) = mpsc::channel(1024);
    let (view_tx, view_rx) = watch::channel(View::default());
    let counters = Arc::new(GcsCounters::default());
    info!(endpoint = %endpoint, local = %local_addr, sysid = setup.own_sysid, compid = s.compid, "GCS link open");
    let swarm_compid = s.compid;
    let n_vehicles = setup.links.len();
    let signing = s.signing_key.as_ref().map(|k| Arc::new(Signing::new(k)));
    if signing.is_some() {
        info!(endpoint = %endpoint, "GCS link signed: unsigned or wrongly signed frames are ignored");
    }
    let task = Task {
        signing: signing.clone(),
        allowed: s.allowed_sysids.clone(),
        refused_logged: Refused::default(),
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
        tlog: setup.tlog,
        origin: setup.origin,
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
        signing,
        task: Some(handle),
    })
}

pub(super) struct Task {
    pub(super) sock: UdpSocket,
    pub(super) peer: Option<SocketAddr>,
    pub(super) learn_peer: bool,
    pub(super) own_sysid: u8,
    pub(super) swarm_compid: u8,
    pub(super) leader_compids: Vec<Option<u8>>,
    pub(super) leader_names: Vec<String>,
    pub(super) limits: Limits,
    pub(super) settings: GcsSettings,
    pub(super) links: Vec<LinkHandle>,
    pub(super) tap: Option<mpsc::Receiver<Vec<u8>>>,
    /// Where every frame sent and received is recorded (`gcs.tlog`), if anywhere.
    pub(super) tlog: Option<Tlog>,
    /// `[origin]`: leaders on the map, global-frame mission items.
    pub(super) origin: Option<Origin>,
    pub(super) req_tx: mpsc::Sender<Request>,
    pub(super) counters: Arc<GcsCounters>,
    pub(super) start: Instant,
    pub(super) seq_own: [u8; 256],
    pub(super) seq_vehicle: Vec<u8>,
    pub(super) fwd: Vec<Forwarded>,
    pub(super) missions: Vec<Option<Vec<Waypoint>>>,
    pub(super) uploads: Vec<Option<Upload>>,
    pub(super) last_bad_text: Option<Instant>,
    /// `[gcs] signing_key_file`: signs every frame sent, checks every frame received.
    pub(super) signing: Option<Arc<Signing>>,
    /// `[gcs] allowed_sysids` (None: everyone may command).
    pub(super) allowed: Option<Vec<u8>>,
    /// The refusal counts last logged.
    pub(super) refused_logged: Refused,
}

/// What the GCS face refused: signing's counts and commands from sysids not allowed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(super) struct Refused {
    signing: SigningStats,
    not_allowed: u64,
}

pub(super) fn interval(period: Duration) -> tokio::time::Interval {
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
                    self.log_refused();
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

    pub(super) fn time_boot_ms(&self) -> u32 {
        self.start.elapsed().as_millis() as u32
    }

    pub(super) fn send_frame(&self, header: MavHeader, msg: &MavMessage) {
        let Some(peer) = self.peer else {
            return;
        };
        let raw = signing::frame(self.signing.as_deref(), header, msg);
        self.send_bytes(raw.raw_bytes(), peer);
    }

    /// Send one frame to the GCS, counted, and record it in the tlog if it left.
    pub(super) fn send_bytes(&self, frame: &[u8], peer: SocketAddr) {
        match self.sock.try_send_to(frame, peer) {
            Ok(_) => {
                self.counters.sent.fetch_add(1, Ordering::Relaxed);
                if let Some(t) = &self.tlog {
                    t.record(frame);
                }
            }
            Err(_) => {
                self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    pub(super) fn send_own(&mut self, compid: u8, msg: &MavMessage) {
        let seq = &mut self.seq_own[compid as usize];
        let header = MavHeader {
            system_id: self.own_sysid as u32,
            component_id: compid,
            sequence: *seq,
        };
        *seq = seq.wrapping_add(1);
        self.send_frame(header, msg);
    }

    pub(super) fn text(&mut self, compid: u8, severity: MavSeverity, text: &str) {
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
        let home = self.origin.as_ref().map(home_position);
        for c in self.leader_compids.clone().into_iter().flatten() {
            self.send_own(c, &msg);
            if let Some(h) = &home {
                self.send_own(c, h);
            }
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
        let mut values = values.to_vec();
        if let Some(s) = &self.signing {
            let s = s.stats();
            values.push(("unsigned", s.unsigned as f64));
            values.push(("bad_sig", s.bad_signature as f64));
            values.push(("replayed", s.replayed as f64));
        }
        if self.allowed.is_some() {
            let n = self.counters.not_allowed.load(Ordering::Relaxed);
            values.push(("sysid_deny", n as f64));
        }
        for (name, value) in values {
            let msg = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms: t,
                value: value as f32,
                name: name10(name),
            });
            self.send_own(self.swarm_compid, &msg);
        }
    }

    /// Once a second at most: log what was refused since the last line, if anything.
    fn log_refused(&mut self) {
        let now = Refused {
            signing: self.signing.as_ref().map(|s| s.stats()).unwrap_or_default(),
            not_allowed: self.counters.not_allowed.load(Ordering::Relaxed),
        };
        if now == self.refused_logged {
            return;
        }
        self.refused_logged = now;
        warn!(
            unsigned = now.signing.unsigned,
            bad_signature = now.signing.bad_signature,
            replayed = now.signing.replayed,
            sysid_not_allowed = now.not_allowed,
            "GCS: frames refused so far (ignored, never acted on)"
        );
    }

    fn leader_positions(&mut self, v: &View) {
        let t = self.time_boot_ms();
        for (k, c) in self.leader_compids.clone().into_iter().enumerate() {
            let (Some(c), Some(Some((p, vel)))) = (c, v.leaders.get(k)) else {
                continue;
            };
            self.send_own(c, &local_position_ned(t, *p, *vel));
            if let Some(o) = self.origin {
                self.send_own(c, &global_position_int(&o, t, *p, *vel));
            }
        }
    }
}
