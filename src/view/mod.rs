//! The operator's 3-D view: one page, served over HTTP, that draws the swarm with three.js
//! (vendored, embedded in the binary: it works offline) from frames sent over a WebSocket.
//!
//! It knows nothing of the law nor of MAVLink: it shows [`Snapshot`]s. A live run publishes
//! them through a [`Publisher`] (a `tokio::sync::watch`: the run loop never waits for the
//! view, and a slow page only skips frames); `swarmctl view DIR` reads a finished run back
//! ([`replay`]) and plays it with a time slider. The wire format is in [`snapshot`], the
//! server in [`server`]; the user's guide is `docs/view.md`.

pub mod replay;
pub mod server;
pub mod snapshot;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::watch;

pub use replay::{Replay, ReplayError};
pub use server::{Server, Source, ViewError};
pub use snapshot::{Closest, Meta, Mode, Snapshot, VehicleView};

/// The address `--view` takes when given without one.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";

/// How often a live run publishes a snapshot (20 Hz).
pub const PUBLISH_PERIOD: Duration = Duration::from_millis(50);

/// The run loop's end of a live view: [`Publisher::publish_due`] builds a snapshot only when
/// one is due and a page is connected, and never blocks. Dropping every clone ends the
/// server of its [`Source::Live`].
#[derive(Clone)]
pub struct Publisher {
    tx: Arc<watch::Sender<Arc<Snapshot>>>,
    next: Arc<Mutex<Option<Instant>>>,
    /// Pages connected now (the server counts them).
    watchers: Arc<AtomicUsize>,
}

impl std::fmt::Debug for Publisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Publisher")
            .field("watchers", &self.watchers.load(Ordering::Relaxed))
            .finish()
    }
}

impl Publisher {
    /// A publisher and the live source a [`Server`] serves from it.
    pub fn new(meta: Meta) -> (Publisher, Source) {
        let (tx, rx) = watch::channel(Arc::new(Snapshot::default()));
        let watchers = Arc::new(AtomicUsize::new(0));
        let p = Publisher {
            tx: Arc::new(tx),
            next: Arc::new(Mutex::new(None)),
            watchers: watchers.clone(),
        };
        (p, Source::live(meta, rx, watchers))
    }

    /// Publish `make()` if [`PUBLISH_PERIOD`] has passed since the last one and a page is
    /// watching.
    pub fn publish_due(&self, make: impl FnOnce() -> Snapshot) {
        let now = Instant::now();
        let Ok(mut next) = self.next.lock() else {
            return;
        };
        if next.is_some_and(|t| now < t) || self.watchers.load(Ordering::Relaxed) == 0 {
            return;
        }
        *next = Some(now + PUBLISH_PERIOD);
        self.tx.send_replace(Arc::new(make()));
    }

    /// Publish `s` now (tests, and the last state of a run).
    pub fn publish(&self, s: Snapshot) {
        self.tx.send_replace(Arc::new(s));
    }
}

/// `addr` is not on the loopback: the view has no authentication, so say so.
pub fn warn_if_exposed(addr: std::net::SocketAddr) {
    if !addr.ip().is_loopback() {
        tracing::warn!(
            "view: {addr} is not a loopback address: anyone who reaches it sees the swarm \
             (the view is read-only and has no authentication)"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_is_built_only_when_watched_and_due() {
        let (p, source) = Publisher::new(Meta::default());
        let mut built = 0;
        p.publish_due(|| {
            built += 1;
            Snapshot::default()
        });
        assert_eq!(built, 0, "no page connected: nothing is built");
        let Source::Live { rx, watchers, .. } = &source else {
            panic!("a live source")
        };
        let mut page = rx.clone();
        watchers.fetch_add(1, Ordering::Relaxed);
        let snap = |t| Snapshot {
            t,
            ..Snapshot::default()
        };
        p.publish_due(|| snap(1.0));
        assert!(page.has_changed().unwrap());
        assert_eq!(page.borrow_and_update().t, 1.0);
        p.publish_due(|| snap(2.0));
        assert!(!page.has_changed().unwrap(), "within the period");
        *p.next.lock().unwrap() = Some(Instant::now());
        p.publish_due(|| snap(3.0));
        assert_eq!(page.borrow_and_update().t, 3.0);
        drop(p);
        assert!(
            page.has_changed().is_err(),
            "the publisher gone ends the view"
        );
    }
}
