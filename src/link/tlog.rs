//! `.tlog` recording: every MAVLink frame sent or received on every link.
//!
//! The format is the one MAVProxy writes and pymavlink's `mavlogdump.py` reads: a flat sequence of
//! records, each an 8-byte **big-endian** count of microseconds since the Unix epoch followed by
//! one raw MAVLink frame (here MAVLink 2, exactly the bytes on the wire).
//!
//! Design: a [`Tlog`] is a cheap, cloneable handle on a bounded channel; one writer thread owns
//! the `BufWriter<File>`. Links record with [`Tlog::record`], which never blocks: if the writer
//! falls behind and the channel is full the record is dropped and counted ([`Tlog::dropped`]), so a
//! slow disk can never stall a link. [`Tlog::flush`] waits until everything queued so far is on
//! disk; [`Tlog::close`] flushes and stops the writer (call it at shutdown). Dropping every handle
//! also flushes and stops it.
//!
//! [`read_file`]/[`parse`] read a tlog back with rust-mavlink's frame parser (used by the tests and
//! available to the service for post-run summaries).

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkReader, MavlinkVersion, Message};
use tokio::sync::{mpsc, oneshot};

/// The tlog of MAVLink network `network` beside `path`: `flight.tlog` → `flight.net1.tlog`.
/// A tlog holds one sysid space, so a run over several networks writes one per network.
pub fn network_path(path: &Path, network: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or("flight".into(), |s| s.to_string_lossy());
    let name = match path.extension() {
        Some(ext) => format!("{stem}.{network}.{}", ext.to_string_lossy()),
        None => format!("{stem}.{network}"),
    };
    path.with_file_name(name)
}

/// The tlog of the GCS link beside the vehicles' `path`: `out/flight.tlog` → `out/gcs.tlog`.
/// The GCS link is a MAVLink network of its own (swarmctl's components and the vehicles'
/// relayed frames, as the ground station sees them), so it gets a file of its own: merged into
/// the vehicles' tlog, the relayed frames would appear twice.
pub fn gcs_path(path: &Path) -> PathBuf {
    path.with_file_name("gcs.tlog")
}

/// Records queued before new ones are dropped (about 20 MB at worst).
pub const DEFAULT_CAPACITY: usize = 65_536;

enum Cmd {
    Packet { t_us: u64, frame: Vec<u8> },
    Flush(oneshot::Sender<io::Result<()>>),
    Close(oneshot::Sender<io::Result<()>>),
}

struct Inner {
    tx: mpsc::Sender<Cmd>,
    dropped: AtomicU64,
    recorded: AtomicU64,
    path: PathBuf,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// A shared `.tlog` writer (cheap to clone; one per run, shared by all links).
#[derive(Clone)]
pub struct Tlog {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Tlog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tlog")
            .field("path", &self.inner.path)
            .finish()
    }
}

/// Microseconds since the Unix epoch, the tlog timestamp.
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

impl Tlog {
    /// Create (truncate) `path` and start the writer thread.
    pub fn create(path: impl AsRef<Path>) -> io::Result<Tlog> {
        Self::with_capacity(path, DEFAULT_CAPACITY)
    }

    /// Like [`Tlog::create`] with a given queue capacity (records).
    pub fn with_capacity(path: impl AsRef<Path>, capacity: usize) -> io::Result<Tlog> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!("cannot create tlog {}: {e}", path.display()),
            )
        })?;
        let (tx, rx) = mpsc::channel(capacity.max(1));
        let thread = std::thread::Builder::new()
            .name("tlog-writer".into())
            .spawn(move || writer_loop(BufWriter::with_capacity(1 << 16, file), rx))?;
        Ok(Tlog {
            inner: Arc::new(Inner {
                tx,
                dropped: AtomicU64::new(0),
                recorded: AtomicU64::new(0),
                path,
                thread: Mutex::new(Some(thread)),
            }),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.inner.path
    }

    /// Queue one raw frame with the current time. Never blocks; drops (and counts) when full or
    /// closed.
    pub fn record(&self, frame: &[u8]) {
        self.record_at(now_us(), frame);
    }

    /// Queue one raw frame with an explicit timestamp (µs since the Unix epoch).
    pub fn record_at(&self, t_us: u64, frame: &[u8]) {
        let cmd = Cmd::Packet {
            t_us,
            frame: frame.to_vec(),
        };
        match self.inner.tx.try_send(cmd) {
            Ok(()) => {
                self.inner.recorded.fetch_add(1, Ordering::Relaxed);
            }
            Err(_) => {
                self.inner.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Records dropped because the writer was behind (or closed).
    pub fn dropped(&self) -> u64 {
        self.inner.dropped.load(Ordering::Relaxed)
    }

    /// Records queued successfully.
    pub fn recorded(&self) -> u64 {
        self.inner.recorded.load(Ordering::Relaxed)
    }

    /// Wait until every record queued before this call is written and flushed to the file.
    pub async fn flush(&self) -> io::Result<()> {
        let (tx, rx) = oneshot::channel();
        self.inner
            .tx
            .send(Cmd::Flush(tx))
            .await
            .map_err(|_| closed_error())?;
        rx.await.map_err(|_| closed_error())?
    }

    /// Flush and stop the writer; later records are dropped. Idempotent.
    pub async fn close(&self) -> io::Result<()> {
        let (tx, rx) = oneshot::channel();
        let result = if self.inner.tx.send(Cmd::Close(tx)).await.is_ok() {
            rx.await.unwrap_or(Ok(()))
        } else {
            Ok(())
        };
        let thread = self.inner.thread.lock().ok().and_then(|mut t| t.take());
        if let Some(thread) = thread {
            // The writer has answered Close, so it is about to return: joining is immediate.
            let _ = tokio::task::spawn_blocking(move || thread.join()).await;
        }
        result
    }
}

fn closed_error() -> io::Error {
    io::Error::new(io::ErrorKind::BrokenPipe, "tlog writer is closed")
}

fn writer_loop(mut w: BufWriter<File>, mut rx: mpsc::Receiver<Cmd>) {
    let mut error: Option<io::Error> = None;
    while let Some(cmd) = rx.blocking_recv() {
        match cmd {
            Cmd::Packet { t_us, frame } => {
                if error.is_none() {
                    let r = w
                        .write_all(&t_us.to_be_bytes())
                        .and_then(|_| w.write_all(&frame));
                    if let Err(e) = r {
                        error = Some(e);
                    }
                }
            }
            Cmd::Flush(reply) => {
                let _ = reply.send(flush_result(&mut w, &error));
            }
            Cmd::Close(reply) => {
                let _ = reply.send(flush_result(&mut w, &error));
                rx.close();
                return;
            }
        }
    }
    // Every handle dropped: flush what is buffered.
    let _ = w.flush();
}

fn flush_result(w: &mut BufWriter<File>, error: &Option<io::Error>) -> io::Result<()> {
    if let Some(e) = error {
        return Err(io::Error::new(e.kind(), format!("tlog write failed: {e}")));
    }
    w.flush()
}

/// One record of a tlog, decoded.
#[derive(Debug, Clone)]
pub struct TlogRecord {
    /// Microseconds since the Unix epoch.
    pub t_us: u64,
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub message: MavMessage,
    /// The raw frame bytes.
    pub frame: Vec<u8>,
}

/// Why a tlog could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum TlogParseError {
    #[error("cannot read tlog {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("tlog record at byte {offset}: {reason}")]
    Corrupt { offset: usize, reason: String },
}

/// Read and decode a whole tlog file.
pub fn read_file(path: impl AsRef<Path>) -> Result<Vec<TlogRecord>, TlogParseError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| TlogParseError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&bytes)
}

/// Decode a tlog held in memory. Strict: every record must be a timestamp immediately followed by
/// a CRC-valid frame of the common dialect.
pub fn parse(bytes: &[u8]) -> Result<Vec<TlogRecord>, TlogParseError> {
    let mut out = Vec::new();
    let mut offset = 0usize;
    while offset < bytes.len() {
        let corrupt = |reason: String| TlogParseError::Corrupt { offset, reason };
        let Some(ts) = bytes.get(offset..offset + 8) else {
            return Err(corrupt("truncated timestamp".into()));
        };
        let mut ts_arr = [0u8; 8];
        ts_arr.copy_from_slice(ts);
        let t_us = u64::from_be_bytes(ts_arr);
        let rest = &bytes[offset + 8..];
        let mut reader = MavlinkReader::new(rest);
        let raw = reader
            .read_any_raw_message::<MavMessage>()
            .map_err(|e| corrupt(format!("no valid MAVLink frame: {e}")))?;
        let frame = raw_frame_bytes(&raw);
        if !rest.starts_with(frame) {
            return Err(corrupt(
                "bytes between the timestamp and the next valid frame".into(),
            ));
        }
        let message = MavMessage::parse(raw.version(), raw.message_id(), raw.payload())
            .map_err(|e| corrupt(format!("undecodable message {}: {e}", raw.message_id())))?;
        out.push(TlogRecord {
            t_us,
            header: MavHeader {
                system_id: raw.system_id(),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
            },
            version: raw.version(),
            message,
            frame: frame.to_vec(),
        });
        offset += 8 + frame.len();
    }
    Ok(out)
}

/// The wire bytes of a raw frame of either version.
pub(crate) fn raw_frame_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_network_has_its_own_tlog_beside_the_first() {
        let p = Path::new("out/flight.tlog");
        assert_eq!(network_path(p, "net1"), Path::new("out/flight.net1.tlog"));
        assert_eq!(network_path(Path::new("log"), "b"), Path::new("log.b"));
        assert_eq!(gcs_path(p), Path::new("out/gcs.tlog"));
    }
}
