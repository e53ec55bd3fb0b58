//! The wire: one UDP socket per link (or a byte stream, [`super::stream`]), MAVLink 2 framing by
//! rust-mavlink.
//!
//! A UDP link owns its socket rather than using `mavlink::connect("udpin:...")`, whose `udpin`
//! drops sends until a first packet arrives and whose blocking receive cannot be shared with a
//! non-blocking sender. The socket is opened with std, set non-blocking and duplicated: the tokio
//! copy is read by the receiver task, the std copy is written with non-blocking `send_to` from any
//! task or caller, so a send never awaits and never blocks (a full socket buffer drops the frame
//! and counts it).
//!
//! Framing is rust-mavlink's: frames are built by `MAVLinkV2MessageRaw::serialize_message` and
//! datagrams are split into CRC-checked frames by `MavlinkReader` (one reader per datagram, so a
//! truncated frame at the end of one datagram is never glued to the next).
//!
//! Signing (`LinkSettings::signing`) happens here and only here: [`Shared::send`] signs every
//! frame, [`split_datagram`] hands on only frames that pass [`Signing::check`].

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket as StdUdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkReader, Message};
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::error::{LinkError, LinkId};
use super::signing::{self, Signing};
use super::stream;
use super::tlog::{raw_frame_bytes, Tlog};
use super::LinkSettings;
use crate::config::Endpoint;

/// Counters of the sending side (see [`super::LinkStats`]).
#[derive(Debug, Default)]
pub(crate) struct SendCounters {
    pub sent: AtomicU64,
    pub send_errors: AtomicU64,
    pub no_peer: AtomicU64,
    pub setpoints: AtomicU64,
}

/// Where a link's frames go.
enum Tx {
    /// A UDP socket; `peer` is the configured address (udpout, fixed) or the last address the
    /// vehicle spoke from (udpin, learned).
    Udp {
        sock: StdUdpSocket,
        peer: Mutex<Option<SocketAddr>>,
        learn_peer: bool,
    },
    /// The queue of a stream task ([`super::stream`]); `connected` while it has a connection.
    Stream {
        queue: mpsc::Sender<Vec<u8>>,
        connected: Arc<AtomicBool>,
    },
}

/// Where a link's frames come from: UDP datagrams, or one frame at a time from a stream task.
pub(crate) enum Rx {
    Udp(tokio::net::UdpSocket),
    Stream(mpsc::Receiver<Vec<u8>>),
}

impl Rx {
    /// The next datagram (or stream frame) into `buf`: its length and, for UDP, its sender.
    pub async fn recv(&mut self, buf: &mut [u8]) -> std::io::Result<(usize, Option<SocketAddr>)> {
        match self {
            Rx::Udp(sock) => sock.recv_from(buf).await.map(|(n, a)| (n, Some(a))),
            Rx::Stream(rx) => match rx.recv().await {
                Some(frame) => {
                    let n = frame.len().min(buf.len());
                    buf[..n].copy_from_slice(&frame[..n]);
                    Ok((n, None))
                }
                None => std::future::pending().await,
            },
        }
    }
}

/// A stream link's task, to be spawned by [`super::spawn`] with its stop signal.
pub(crate) struct StreamTask {
    pub dialer: stream::Dialer,
    pub connected: Arc<AtomicBool>,
    pub outgoing: mpsc::Receiver<Vec<u8>>,
    pub incoming: mpsc::Sender<Vec<u8>>,
}

/// State shared by a link's tasks and its handles.
pub(crate) struct Shared {
    pub id: LinkId,
    pub settings: LinkSettings,
    /// The link's t = 0 (SET_ATTITUDE_TARGET.time_boot_ms counts from here).
    pub start: Instant,
    /// The bound address (UDP, TCP listener); unspecified for a TCP client or a serial port.
    pub local_addr: SocketAddr,
    tx: Tx,
    seq: AtomicU8,
    pub tlog: Option<Tlog>,
    pub counters: SendCounters,
    /// MAVLink 2 signing (`LinkSettings::signing`): signs what is sent, checks what arrives.
    pub signing: Option<Signing>,
    /// Set when the receiver task has stopped.
    pub closed: AtomicBool,
}

/// What [`Shared::open`] returns besides the shared state.
pub(crate) type Opened = (Shared, Rx, Option<StreamTask>);

impl Shared {
    /// Open the transport of `id.endpoint`: returns the shared state, the receiving side and, for
    /// a stream, the task that owns the connection.
    pub fn open(
        id: LinkId,
        settings: LinkSettings,
        tlog: Option<Tlog>,
    ) -> Result<Opened, LinkError> {
        let sock_err = |action: String, source: std::io::Error| LinkError::Socket {
            link: id.clone(),
            action,
            source,
        };
        if tokio::runtime::Handle::try_current().is_err() {
            return Err(sock_err(
                "register with tokio".into(),
                std::io::Error::other("link::spawn must be called inside a tokio runtime"),
            ));
        }
        let (local_addr, tx, rx, task) = match stream::Dialer::open(&id.endpoint) {
            Ok(Some(dialer)) => {
                let local = dialer
                    .local_addr()
                    .unwrap_or(SocketAddr::from(([0, 0, 0, 0], 0)));
                let (out_tx, out_rx) = mpsc::channel(stream::WRITE_QUEUE);
                let (in_tx, in_rx) = mpsc::channel(1024);
                let connected = Arc::new(AtomicBool::new(false));
                let tx = Tx::Stream {
                    queue: out_tx,
                    connected: connected.clone(),
                };
                let task = StreamTask {
                    dialer,
                    connected,
                    outgoing: out_rx,
                    incoming: in_tx,
                };
                (local, tx, Rx::Stream(in_rx), Some(task))
            }
            Ok(None) => {
                let (local, tx, sock) = open_udp(&id.endpoint, &sock_err)?;
                (local, tx, Rx::Udp(sock), None)
            }
            Err(e) => return Err(sock_err(format!("open {}", id.endpoint), e)),
        };
        let signing = settings.signing.as_ref().map(Signing::new);
        let shared = Shared {
            signing,
            id,
            settings,
            start: Instant::now(),
            local_addr,
            tx,
            seq: AtomicU8::new(0),
            tlog,
            counters: SendCounters::default(),
            closed: AtomicBool::new(false),
        };
        Ok((shared, rx, task))
    }

    /// Milliseconds since the link started (wrapping like a u32 boot time).
    pub fn time_boot_ms(&self) -> u32 {
        self.start.elapsed().as_millis() as u32
    }

    /// Where UDP frames go now; a stream's configured address while it is connected.
    pub fn peer(&self) -> Option<SocketAddr> {
        match &self.tx {
            Tx::Udp { peer, .. } => peer.lock().map(|p| *p).unwrap_or(None),
            Tx::Stream { connected, .. } => connected
                .load(Ordering::Acquire)
                .then(|| self.id.endpoint.addr())
                .flatten(),
        }
    }

    /// udpin: remember where the vehicle speaks from. Returns true if the address changed.
    pub fn note_sender(&self, from: SocketAddr) -> bool {
        let Tx::Udp {
            peer,
            learn_peer: true,
            ..
        } = &self.tx
        else {
            return false;
        };
        match peer.lock() {
            Ok(mut p) if *p != Some(from) => {
                *p = Some(from);
                true
            }
            _ => false,
        }
    }

    /// Frame and send one message. Never blocks; returns whether it left (for a stream: whether
    /// it was queued on a live connection).
    pub fn send(&self, msg: &MavMessage) -> bool {
        let result = match &self.tx {
            Tx::Udp { sock, .. } => {
                let Some(peer) = self.peer() else {
                    self.counters.no_peer.fetch_add(1, Ordering::Relaxed);
                    return false;
                };
                let raw = self.frame(msg);
                sock.send_to(raw.raw_bytes(), peer)
                    .map(|_| raw)
                    .map_err(|e| e.to_string())
            }
            Tx::Stream { queue, connected } => {
                if !connected.load(Ordering::Acquire) {
                    self.counters.no_peer.fetch_add(1, Ordering::Relaxed);
                    return false;
                }
                let raw = self.frame(msg);
                queue
                    .try_send(raw.raw_bytes().to_vec())
                    .map(|_| raw)
                    .map_err(|e| format!("stream queue: {e}"))
            }
        };
        match result {
            Ok(raw) => {
                self.counters.sent.fetch_add(1, Ordering::Relaxed);
                if let Some(tlog) = &self.tlog {
                    tlog.record(raw.raw_bytes());
                }
                true
            }
            Err(e) => {
                let n = self.counters.send_errors.fetch_add(1, Ordering::Relaxed);
                if n == 0 || n.is_power_of_two() {
                    tracing::warn!(link = %self.id, error = %e, errors = n + 1, "MAVLink send failed");
                }
                false
            }
        }
    }

    fn frame(&self, msg: &MavMessage) -> mavlink::MAVLinkV2MessageRaw {
        let header = MavHeader {
            system_id: self.settings.own_sysid as u32,
            component_id: self.settings.own_compid,
            sequence: self.seq.fetch_add(1, Ordering::Relaxed),
        };
        signing::frame(self.signing.as_ref(), header, msg)
    }
}

/// The UDP socket of `endpoint`, opened with std, non-blocking and duplicated (module docs).
fn open_udp(
    endpoint: &Endpoint,
    sock_err: &dyn Fn(String, std::io::Error) -> LinkError,
) -> Result<(SocketAddr, Tx, tokio::net::UdpSocket), LinkError> {
    let (bind, peer, learn_peer) = match endpoint {
        Endpoint::UdpOut(target) => (local_bind_for(*target), Some(*target), false),
        Endpoint::UdpIn(listen) => (*listen, None, true),
        other => {
            let e = std::io::Error::other("not a UDP endpoint");
            return Err(sock_err(format!("open {other}"), e));
        }
    };
    let std_sock = StdUdpSocket::bind(bind).map_err(|e| sock_err(format!("bind {bind}"), e))?;
    std_sock
        .set_nonblocking(true)
        .map_err(|e| sock_err("set non-blocking".into(), e))?;
    let local_addr = std_sock
        .local_addr()
        .map_err(|e| sock_err("local address".into(), e))?;
    let send_sock = std_sock
        .try_clone()
        .map_err(|e| sock_err("duplicate the socket".into(), e))?;
    let recv_sock = tokio::net::UdpSocket::from_std(std_sock)
        .map_err(|e| sock_err("register with tokio".into(), e))?;
    let tx = Tx::Udp {
        sock: send_sock,
        peer: Mutex::new(peer),
        learn_peer,
    };
    Ok((local_addr, tx, recv_sock))
}

/// udpout binds an ephemeral port on loopback for a loopback target (so nothing listens on the
/// outside), else on the unspecified address of the target's family.
pub(crate) fn local_bind_for(target: SocketAddr) -> SocketAddr {
    let ip: IpAddr = match (target.ip(), target.ip().is_loopback()) {
        (IpAddr::V4(_), true) => Ipv4Addr::LOCALHOST.into(),
        (IpAddr::V4(_), false) => Ipv4Addr::UNSPECIFIED.into(),
        (IpAddr::V6(_), true) => Ipv6Addr::LOCALHOST.into(),
        (IpAddr::V6(_), false) => Ipv6Addr::UNSPECIFIED.into(),
    };
    SocketAddr::new(ip, 0)
}

/// One CRC-valid, decodable frame of a datagram.
pub(crate) struct Frame<'a> {
    pub header: MavHeader,
    pub message: MavMessage,
    pub bytes: &'a [u8],
}

/// Split a datagram into frames with rust-mavlink's reader. Calls `on_frame` for every valid frame
/// and returns how many bad packets the datagram held: one if any byte of it was not part of a
/// valid frame (garbage, bad CRC, truncated or oversized frames, unknown message ids), plus one per
/// CRC-valid frame whose payload did not decode (e.g. an invalid enum value).
///
/// With `signing`, a frame that fails [`Signing::check`] (unsigned, wrong signature, replayed) is
/// not handed on; it is counted there, not as bad.
pub(crate) fn split_datagram(
    datagram: &[u8],
    signing: Option<&Signing>,
    mut on_frame: impl FnMut(Frame<'_>),
) -> u64 {
    let mut reader = MavlinkReader::with_capacity(datagram.len(), datagram);
    let mut consumed = 0usize;
    let mut bad = 0u64;
    // A slice source only ends with EOF, which ends the loop.
    while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
        let bytes = raw_frame_bytes(&raw);
        consumed += bytes.len();
        if signing.is_some_and(|s| s.check(&raw) != signing::Verdict::Accepted) {
            continue;
        }
        match decode(&raw) {
            Some(message) => {
                let header = MavHeader {
                    system_id: raw.system_id(),
                    component_id: raw.component_id(),
                    sequence: raw.sequence(),
                };
                on_frame(Frame {
                    header,
                    message,
                    bytes,
                });
            }
            None => bad += 1,
        }
    }
    if consumed < datagram.len() {
        bad += 1;
    }
    bad
}

fn decode(raw: &MAVLinkMessageRaw) -> Option<MavMessage> {
    MavMessage::parse(raw.version(), raw.message_id(), raw.payload()).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, TIMESYNC_DATA};
    use mavlink::MAVLinkV2MessageRaw;

    fn frame(sysid: u8, msg: &MavMessage) -> Vec<u8> {
        let mut raw = MAVLinkV2MessageRaw::new();
        let header = MavHeader {
            system_id: sysid as u32,
            component_id: 1,
            sequence: 7,
        };
        raw.serialize_message(header, msg);
        raw.raw_bytes().to_vec()
    }

    #[test]
    fn splits_adjacent_frames_and_counts_garbage() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let ping = MavMessage::TIMESYNC(TIMESYNC_DATA::default());
        let mut d = frame(3, &hb);
        d.extend(frame(4, &ping));
        let mut seen = vec![];
        assert_eq!(
            split_datagram(&d, None, |f| seen.push(f.header.system_id)),
            0
        );
        assert_eq!(seen, vec![3, 4]);

        // Garbage in front, a corrupted CRC and a truncated frame behind.
        let mut g = vec![0xde, 0xad, 0xfd, 0x01];
        g.extend(frame(5, &hb));
        let mut bad_crc = frame(6, &hb);
        let n = bad_crc.len();
        bad_crc[n - 1] ^= 0xff;
        g.extend(bad_crc);
        let t = frame(7, &hb);
        g.extend(&t[..t.len() - 3]);
        let mut seen = vec![];
        assert_eq!(
            split_datagram(&g, None, |f| seen.push(f.header.system_id)),
            1
        );
        assert_eq!(seen, vec![5]);

        assert_eq!(split_datagram(&[0u8; 40], None, |_| panic!("no frame")), 1);
    }
}
