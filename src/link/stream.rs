//! Byte-stream transports of a link: TCP (client or one accepted connection) and serial ports.
//!
//! A stream has no datagrams, so one task per link owns the connection: it splits the incoming
//! bytes into CRC-checked frames with rust-mavlink's [`AsyncMavlinkReader`] and hands each frame
//! on as one chunk (the receiver then treats it like a one-frame datagram), and it writes the
//! frames the link queues (a bounded queue: the link's send never waits; a full
//! queue drops the frame and counts it as a send error).
//!
//! The connection is made again when it breaks: a TCP client reconnects (and a serial port is
//! reopened) every [`RETRY`]; a TCP listener takes the next connection. While there is no
//! connection, sends are dropped and counted as `no_peer`, as on a `udpin` link that has not heard
//! its vehicle. Garbage between frames is skipped by the reader and not counted as bad packets
//! (a stream has no datagram boundaries to count it by).

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::AsyncMavlinkReader;
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;

use super::error::LinkId;
use super::tlog::raw_frame_bytes;
use crate::config::Endpoint;

/// Pause between attempts to (re)connect a TCP client or (re)open a serial port.
pub const RETRY: Duration = Duration::from_secs(1);

/// Frames waiting to be written; more are dropped (the stream is slower than the link).
pub const WRITE_QUEUE: usize = 256;

/// Where the stream task gets its connections.
pub(crate) enum Dialer {
    Tcp(SocketAddr),
    Listen(TcpListener),
    Serial { path: String, baud: u32 },
}

impl Dialer {
    /// Bind a TCP listener now (so its port is known and a busy port fails at once).
    pub fn open(endpoint: &Endpoint) -> std::io::Result<Option<Dialer>> {
        Ok(match endpoint {
            Endpoint::TcpOut(a) => Some(Dialer::Tcp(*a)),
            Endpoint::TcpIn(a) => {
                let l = std::net::TcpListener::bind(a)?;
                l.set_nonblocking(true)?;
                Some(Dialer::Listen(TcpListener::from_std(l)?))
            }
            Endpoint::Serial { path, baud } => Some(Dialer::Serial {
                path: path.to_string(),
                baud: *baud,
            }),
            Endpoint::UdpOut(_) | Endpoint::UdpIn(_) => None,
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        match self {
            Dialer::Listen(l) => l.local_addr().ok(),
            _ => None,
        }
    }

    async fn connect(&self) -> std::io::Result<Box<dyn Conn>> {
        match self {
            Dialer::Tcp(a) => {
                let s = TcpStream::connect(a).await?;
                s.set_nodelay(true)?;
                Ok(Box::new(s))
            }
            Dialer::Listen(l) => {
                let (s, _) = l.accept().await?;
                s.set_nodelay(true)?;
                Ok(Box::new(s))
            }
            Dialer::Serial { path, baud } => Ok(Box::new(open_serial(path, *baud)?)),
        }
    }
}

/// 8N1 without flow control, as rust-mavlink's own serial connection opens a port.
fn open_serial(path: &str, baud: u32) -> std::io::Result<tokio_serial::SerialStream> {
    use tokio_serial::{SerialPort, SerialPortBuilderExt};
    let mut port = tokio_serial::new(path, baud).open_native_async()?;
    port.set_data_bits(tokio_serial::DataBits::Eight)?;
    port.set_parity(tokio_serial::Parity::None)?;
    port.set_stop_bits(tokio_serial::StopBits::One)?;
    port.set_flow_control(tokio_serial::FlowControl::None)?;
    Ok(port)
}

trait Conn: AsyncRead + AsyncWrite + Unpin + Send {}
impl<T: AsyncRead + AsyncWrite + Unpin + Send> Conn for T {}

/// Run the stream of one link until `stop`: connect, then move frames both ways; reconnect when
/// the connection breaks. `connected` tells the sender whether queued frames can leave.
pub(crate) async fn run(
    id: LinkId,
    dialer: Dialer,
    connected: Arc<AtomicBool>,
    mut outgoing: mpsc::Receiver<Vec<u8>>,
    incoming: mpsc::Sender<Vec<u8>>,
    stop: impl std::future::Future<Output = ()>,
) {
    tokio::pin!(stop);
    let mut failures = 0u64;
    loop {
        let conn = tokio::select! {
            _ = &mut stop => return,
            c = dialer.connect() => c,
        };
        let conn = match conn {
            Ok(c) => c,
            Err(e) => {
                failures += 1;
                if failures.is_power_of_two() {
                    tracing::warn!(link = %id, error = %e, attempts = failures, "cannot connect");
                }
                tokio::select! {
                    _ = &mut stop => return,
                    _ = tokio::time::sleep(RETRY) => continue,
                }
            }
        };
        tracing::info!(link = %id, "stream connected");
        while outgoing.try_recv().is_ok() {} // frames queued for a previous connection
        connected.store(true, Ordering::Release);
        let (rd, mut wr) = tokio::io::split(conn);
        let mut reader = AsyncMavlinkReader::new(rd);
        let ended = loop {
            tokio::select! {
                _ = &mut stop => return,
                r = reader.read_any_raw_message::<MavMessage>() => match r {
                    Ok(raw) => { let _ = incoming.try_send(raw_frame_bytes(&raw).to_vec()); }
                    Err(MessageReadError::Io(e)) => break e.to_string(),
                    Err(_) => {} // a CRC-valid frame that does not parse: skipped
                },
                f = outgoing.recv() => match f {
                    Some(bytes) => if let Err(e) = wr.write_all(&bytes).await { break e.to_string() },
                    None => return,
                },
            }
        };
        connected.store(false, Ordering::Release);
        tracing::warn!(link = %id, reason = %ended, "stream lost; reconnecting");
        tokio::select! {
            _ = &mut stop => return,
            _ = tokio::time::sleep(RETRY) => {}
        }
    }
}
